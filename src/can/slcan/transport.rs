//! SLCAN backends: the bench as an SLCAN *client* of a USB-CAN adapter (serial port or TCP),
//! and an SLCAN *server* that makes an emulated device look like such an adapter (on a
//! pseudo-terminal or a TCP listener).
//!
//! Both are thin shells around the sans-IO [`Client`] and [`Adapter`]: bytes come
//! off the port on the bridge's I/O thread, go through the codec, and frames cross to the
//! real-time side through a [`RingBus`] (see [`bridge`](crate::can::bridge::RingBus) for the threading).
//!
//! ## Serial line rate
//!
//! `slcan:PORT` opens the port at 115 200 baud unless `@BAUD` says otherwise. USB-CDC adapters
//! (CANable, CANtact, USBtin) ignore the line rate entirely, so any value works for them;
//! UART adapters (Lawicel CAN232, an FTDI cable to a microcontroller) need the rate their
//! firmware was built for, often 115 200 or 921 600. The CAN bit rate is a different thing:
//! it is sent as the SLCAN `Sn` command from [`ClientConfig::bitrate_bps`].
//!
//! ## TCP
//!
//! `slcan-tcp:HOST:PORT` speaks the same byte stream over TCP, as python-can does for a
//! `socket://HOST:PORT` channel; [`Server::tcp`] is the matching server, so
//! `python -m can.viewer -i slcan -c socket://127.0.0.1:PORT` can watch an emulated device.

use std::io;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::path::{Path, PathBuf};
use std::time::Duration;

use firmware_sim::util::frame::CanFrame;
use firmware_sim::util::time::SimTime;
use serde::{Deserialize, Serialize};
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio_serial::{SerialPort, SerialPortBuilderExt};

use crate::can::BusError;
use crate::can::CanBus;
use crate::can::Received;
use crate::can::bridge::CanBusState;
use crate::can::bridge::IoConfig;
use crate::can::bridge::IoSide;
use crate::can::bridge::LinkState;
use crate::can::bridge::Mirror;
use crate::can::bridge::Ready;
use crate::can::bridge::RingBus;
use crate::can::bridge::TransportError;
use crate::can::bridge::add;
use crate::can::bridge::spawn_bridge;
use crate::can::slcan::Adapter;
use crate::can::slcan::AdapterConfig;
use crate::can::slcan::CLIENT_TX_QUEUE;
use crate::can::slcan::Client;
use crate::can::slcan::ClientConfig;
use crate::can::slcan::ClientState;
use crate::can::slcan::Error;
use crate::can::slcan::MAX_FRAME_LEN;
use crate::can::slcan::StatusFlags;
use crate::runtime::clock::monotonic_ns;

/// Longest time one write to the port may take before the link is declared down.
const WRITE_TIMEOUT: Duration = Duration::from_secs(1);

/// Read buffer size of the I/O task, in bytes.
const READ_BUF: usize = 4096;

/// Configuration of an SLCAN client backend (`slcan:` and `slcan-tcp:` specs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BusConfig {
    /// The channel settings sent on open: CAN bit rate, timestamps, listen-only. Default: 500
    /// kbit/s, no timestamps, normal mode.
    pub channel: ClientConfig,
    /// How long to wait for a TCP connection, and for the adapter to confirm the open
    /// sequence, in milliseconds (each).
    /// Default 2000 (python-can sleeps 2 s after opening a port, for adapters that reset on
    /// open); bounds 10..=30000.
    pub open_timeout_ms: u32,
    /// Period of `F` status-flag queries, in milliseconds, whose answers set
    /// [`LinkStatus::bus_state`](crate::can::bridge::LinkStatus). Default 0 (never: CANable 1 firmware
    /// refuses `F`); bounds 0 or 10..=60000.
    pub flags_poll_ms: u32,
}

impl Default for BusConfig {
    fn default() -> Self {
        BusConfig {
            channel: ClientConfig::default(),
            open_timeout_ms: 2000,
            flags_poll_ms: 0,
        }
    }
}

impl BusConfig {
    /// Checks every field against its bounds.
    pub fn validate(&self) -> Result<(), TransportError> {
        self.channel.validate()?;
        if !(10..=30_000).contains(&self.open_timeout_ms) {
            return Err(TransportError::InvalidConfig {
                field: "open_timeout_ms",
                value: self.open_timeout_ms.to_string(),
                reason: "must be 10..=30000 ms",
            });
        }
        if self.flags_poll_ms != 0 && !(10..=60_000).contains(&self.flags_poll_ms) {
            return Err(TransportError::InvalidConfig {
                field: "flags_poll_ms",
                value: self.flags_poll_ms.to_string(),
                reason: "must be 0 (off) or 10..=60000 ms",
            });
        }
        Ok(())
    }
}

/// Opens an SLCAN adapter on a serial port (`slcan:PORT@BAUD`), sends the open sequence and
/// waits for the adapter to confirm it.
///
/// `origin_ns` is the run origin in `CLOCK_MONOTONIC` nanoseconds (see
/// [`RingBus::set_origin_ns`]). A missing or busy port is a [`TransportError::Serial`] naming
/// the port.
pub fn open_serial(
    port: &str,
    baud: u32,
    config: &BusConfig,
    io: &IoConfig,
    origin_ns: u64,
) -> Result<RingBus, TransportError> {
    config.validate()?;
    let name = format!("slcan:{port}@{baud}");
    let port = port.to_owned();
    let config = *config;
    let endpoint = name.clone();
    spawn_bridge(name, io, origin_ns, true, move |io, ready| async move {
        let stream = match tokio_serial::new(&port, baud).open_native_async() {
            Ok(s) => s,
            Err(e) => {
                return ready.send(Err(TransportError::Serial {
                    port,
                    baud,
                    source: io::Error::from(e),
                }));
            }
        };
        run_client(io, ready, stream, config, endpoint).await;
    })
    .map(|(bus, ())| bus)
}

/// Opens an SLCAN adapter behind a TCP socket (`slcan-tcp:HOST:PORT`), sends the open
/// sequence and waits for the adapter to confirm it.
pub fn open_tcp(
    host: &str,
    port: u16,
    config: &BusConfig,
    io: &IoConfig,
    origin_ns: u64,
) -> Result<RingBus, TransportError> {
    config.validate()?;
    let name = if host.contains(':') {
        format!("slcan-tcp:[{host}]:{port}")
    } else {
        format!("slcan-tcp:{host}:{port}")
    };
    let host = host.to_owned();
    let config = *config;
    let endpoint = name.clone();
    spawn_bridge(name, io, origin_ns, true, move |io, ready| async move {
        let addr = format!("{host}:{port}");
        let connect = tokio::net::TcpStream::connect((host.as_str(), port));
        let timeout = Duration::from_millis(u64::from(config.open_timeout_ms));
        let connected = match tokio::time::timeout(timeout, connect).await {
            Ok(r) => r,
            Err(_) => Err(io::Error::new(
                io::ErrorKind::TimedOut,
                format!("no answer within {} ms", config.open_timeout_ms),
            )),
        };
        let stream = match connected {
            Ok(s) => s,
            Err(source) => {
                return ready.send(Err(TransportError::Connect {
                    what: "the SLCAN server",
                    addr,
                    source,
                }));
            }
        };
        let _ = stream.set_nodelay(true);
        run_client(io, ready, stream, config, endpoint).await;
    })
    .map(|(bus, ())| bus)
}

async fn write_timeout<S: AsyncWrite + Unpin>(s: &mut S, bytes: &[u8]) -> io::Result<()> {
    if bytes.is_empty() {
        return Ok(());
    }
    match tokio::time::timeout(WRITE_TIMEOUT, s.write_all(bytes)).await {
        Ok(r) => r,
        Err(_) => Err(io::Error::new(
            io::ErrorKind::TimedOut,
            "a write did not complete within 1 s: the peer is not reading",
        )),
    }
}

/// Writes everything the client has queued.
async fn flush_client<S: AsyncWrite + Unpin>(s: &mut S, client: &mut Client) -> io::Result<()> {
    let mut out = [0u8; CLIENT_TX_QUEUE];
    loop {
        let n = client.poll_transmit(&mut out);
        if n == 0 {
            return Ok(());
        }
        write_timeout(s, &out[..n]).await?;
    }
}

/// Counter mirrors of a sans-IO codec's status.
#[derive(Debug, Default)]
struct Mirrors {
    garbage: Mirror,
    bad_lines: Mirror,
    bel: Mirror,
}

fn sync_client(io: &IoSide, client: &Client, m: &mut Mirrors) {
    let s = client.status();
    let c = io.counters();
    m.garbage.sync(&c.garbage_bytes, s.garbage_bytes);
    m.bad_lines.sync(&c.bad_lines, s.bad_lines);
    m.bel.sync(&c.bel_replies, s.bel_replies);
    if let Some(flags) = client.flags() {
        io.shared.set_bus_state(bus_state_from_flags(flags));
    }
}

/// The bus state an `F` answer implies (Lawicel bit layout).
fn bus_state_from_flags(flags: StatusFlags) -> CanBusState {
    if flags.contains(StatusFlags::ERROR_PASSIVE) {
        CanBusState::ErrorPassive
    } else if flags.contains(StatusFlags::ERROR_WARNING) {
        CanBusState::ErrorWarning
    } else {
        CanBusState::ErrorActive
    }
}

fn take_frames(io: &mut IoSide, client: &mut Client, now_ns: u64) {
    while let Some(rx) = client.poll_frame() {
        io.deliver(rx.frame, now_ns);
    }
}

async fn run_client<S: AsyncRead + AsyncWrite + Unpin>(
    mut io: IoSide,
    ready: Ready<()>,
    mut stream: S,
    config: BusConfig,
    endpoint: String,
) {
    let mut client = match Client::new(&config.channel) {
        Ok(c) => c,
        Err(e) => return ready.send(Err(e.into())),
    };
    let mut mirrors = Mirrors::default();
    let mut buf = vec![0u8; READ_BUF];

    // Open sequence: C, S, (Z1), O; wait for the answer to O.
    let opened = async {
        client.open().map_err(|e| io::Error::other(e.to_string()))?;
        flush_client(&mut stream, &mut client).await?;
        loop {
            let n = stream.read(&mut buf).await?;
            if n == 0 {
                return Err(io::Error::new(
                    io::ErrorKind::UnexpectedEof,
                    "the port closed during the open sequence",
                ));
            }
            let now = monotonic_ns();
            client.handle_bytes(SimTime::from_nanos(now), &buf[..n]);
            take_frames(&mut io, &mut client, now);
            match client.state() {
                ClientState::Open => return Ok(true),
                ClientState::Closed => return Ok(false),
                ClientState::Opening => {}
            }
        }
    };
    let timeout = Duration::from_millis(u64::from(config.open_timeout_ms));
    match tokio::time::timeout(timeout, opened).await {
        Ok(Ok(true)) => {}
        Ok(Ok(false)) => return ready.send(Err(TransportError::OpenRefused { endpoint })),
        Ok(Err(source)) => {
            return ready.send(Err(TransportError::Connect {
                what: "the SLCAN adapter",
                addr: endpoint,
                source,
            }));
        }
        Err(_) => {
            return ready.send(Err(TransportError::OpenTimeout {
                endpoint,
                timeout_ms: config.open_timeout_ms,
            }));
        }
    }
    sync_client(&io, &client, &mut mirrors);
    add(&io.counters().connections, 1);
    io.shared.set_state(LinkState::Up);
    ready.send(Ok(()));

    let poll_flags = config.flags_poll_ms > 0;
    let mut flags_tick = tokio::time::interval(Duration::from_millis(u64::from(
        config.flags_poll_ms.max(10),
    )));
    flags_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);

    let failure = loop {
        if io.stopping() {
            break None;
        }
        tokio::select! {
            r = stream.read(&mut buf) => match r {
                Ok(0) => break Some(io::Error::new(
                    io::ErrorKind::UnexpectedEof,
                    "the adapter closed the connection (unplugged?)",
                )),
                Ok(n) => {
                    let now = monotonic_ns();
                    client.handle_bytes(SimTime::from_nanos(now), &buf[..n]);
                    // Counters first: a frame seen on the real-time side implies them.
                    sync_client(&io, &client, &mut mirrors);
                    take_frames(&mut io, &mut client, now);
                }
                Err(e) => break Some(e),
            },
            r = io.kicked() => if let Err(e) = r { break Some(e) },
            _ = flags_tick.tick(), if poll_flags => {
                // Only a full queue refuses, and the pump below drains it.
                let _ = client.request_flags();
            }
        }
        if let Err(e) = pump_client_tx(&mut io, &mut stream, &mut client).await {
            break Some(e);
        }
    };
    if let Some(e) = failure {
        add(&io.counters().io_errors, 1);
        io.shared.note_error(format!("{endpoint}: {e}"));
        io.shared.set_state(LinkState::Down);
    }
    // Closing the channel is a courtesy to the adapter; ignore failures on the way out.
    if client.close().is_ok() {
        let _ = flush_client(&mut stream, &mut client).await;
    }
}

/// Moves frames from the transmit ring into the client and writes them out.
async fn pump_client_tx<S: AsyncWrite + Unpin>(
    io: &mut IoSide,
    stream: &mut S,
    client: &mut Client,
) -> io::Result<()> {
    while let Some(frame) = io.pop_tx() {
        match client.send(&frame) {
            Ok(()) => add(&io.counters().frames_sent, 1),
            Err(Error::TxQueueFull { .. }) => {
                flush_client(stream, client).await?;
                match client.send(&frame) {
                    Ok(()) => add(&io.counters().frames_sent, 1),
                    Err(_) => add(&io.counters().tx_dropped, 1),
                }
            }
            Err(_) => add(&io.counters().tx_dropped, 1),
        }
    }
    flush_client(stream, client).await
}

// ------------------------------------------------------------------------------------------
// Server (adapter) side
// ------------------------------------------------------------------------------------------

/// Where an [`Server`] can be reached.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    /// A pseudo-terminal: open the slave path as a serial port (`slcan:PATH`).
    Pty {
        /// The slave path, e.g. `/dev/pts/7`.
        path: PathBuf,
    },
    /// A TCP listener (`slcan-tcp:ADDR`).
    Tcp {
        /// The bound address (with the real port when 0 was asked for).
        addr: SocketAddr,
    },
}

impl Endpoint {
    /// The bus spec a client would open this endpoint with.
    pub fn client_spec(&self) -> String {
        match self {
            Endpoint::Pty { path } => format!("slcan:{}", path.display()),
            Endpoint::Tcp { addr } => format!("slcan-tcp:{addr}"),
        }
    }
}

/// An emulated SLCAN adapter: presents a device-side [`CanBus`] endpoint to SLCAN hosts
/// (this bench's client, python-can, `slcand`) on a pseudo-terminal or a TCP listener.
///
/// The emulator uses the server as its bus: frames it transmits go to the host as
/// `t`/`T`/`r`/`R` lines (when the host has opened the channel; dropped and counted as
/// `tx_dropped` otherwise), frames the host sends come out of `receive`, stamped on arrival.
/// The host's commands are answered by an [`Adapter`]. A TCP server serves one client at
/// a time, each with a fresh (closed) adapter; a pty keeps its adapter while hosts come and
/// go.
#[derive(Debug)]
pub struct Server {
    bus: RingBus,
    endpoint: Endpoint,
}

impl Server {
    /// Creates a pseudo-terminal pair and serves SLCAN on its master side; hosts open
    /// [`Server::endpoint`]'s slave path.
    pub fn pty(
        adapter: &AdapterConfig,
        io: &IoConfig,
        origin_ns: u64,
    ) -> Result<Self, TransportError> {
        adapter.validate()?;
        let adapter = adapter.clone();
        let (bus, path) = spawn_bridge(
            "slcan-server:pty".into(),
            io,
            origin_ns,
            false,
            move |io, ready| async move {
                let (master, slave) = match tokio_serial::SerialStream::pair() {
                    Ok(p) => p,
                    Err(e) => return ready.send(Err(TransportError::Pty(io::Error::from(e)))),
                };
                let Some(path) = slave.name() else {
                    return ready.send(Err(TransportError::Pty(io::Error::other(
                        "the pseudo-terminal has no slave path",
                    ))));
                };
                io.shared.set_state(LinkState::Listening);
                ready.send(Ok(PathBuf::from(path)));
                // Hold the slave open so the master never sees a hang-up between hosts.
                let _slave = slave;
                let mut master = master;
                let mut io = io;
                let result = serve(&mut io, &mut master, &adapter, &mut Mirrors::default()).await;
                finish_serving(&io, result);
            },
        )?;
        Ok(Server {
            bus,
            endpoint: Endpoint::Pty { path },
        })
    }

    /// Listens for SLCAN hosts on TCP `port` (0 picks a free one) of 127.0.0.1, or of every
    /// interface when `allow_remote`.
    pub fn tcp(
        port: u16,
        allow_remote: bool,
        adapter: &AdapterConfig,
        io: &IoConfig,
        origin_ns: u64,
    ) -> Result<Self, TransportError> {
        adapter.validate()?;
        let adapter = adapter.clone();
        let ip = if allow_remote {
            IpAddr::V4(Ipv4Addr::UNSPECIFIED)
        } else {
            IpAddr::V4(Ipv4Addr::LOCALHOST)
        };
        let bind = SocketAddr::new(ip, port);
        let (bus, addr) = spawn_bridge(
            format!("slcan-server:tcp:{bind}"),
            io,
            origin_ns,
            false,
            move |mut io, ready| async move {
                let listener = match tokio::net::TcpListener::bind(bind).await {
                    Ok(l) => l,
                    Err(source) => {
                        return ready.send(Err(TransportError::Bind {
                            what: "the SLCAN server",
                            addr: bind.to_string(),
                            source,
                        }));
                    }
                };
                let addr = match listener.local_addr() {
                    Ok(a) => a,
                    Err(e) => return ready.send(Err(TransportError::IoThread(e))),
                };
                io.shared.set_state(LinkState::Listening);
                ready.send(Ok(addr));
                while !io.stopping() {
                    tokio::select! {
                        r = listener.accept() => match r {
                            Ok((mut stream, peer)) => {
                                let _ = stream.set_nodelay(true);
                                add(&io.counters().connections, 1);
                                // A new host gets a fresh adapter, as if plugged in anew.
                                let mut mirrors = Mirrors::default();
                                let result = serve(&mut io, &mut stream, &adapter, &mut mirrors).await;
                                if let Err(e) = result {
                                    add(&io.counters().io_errors, 1);
                                    io.shared.note_error(format!("client {peer}: {e}"));
                                }
                                io.shared.set_state(LinkState::Listening);
                            }
                            Err(e) => {
                                add(&io.counters().io_errors, 1);
                                io.shared.note_error(format!("accept: {e}"));
                            }
                        },
                        r = io.kicked() => {
                            if r.is_err() {
                                break;
                            }
                            // No host: what the device sends goes nowhere.
                            io.discard_tx();
                        }
                    }
                }
            },
        )?;
        Ok(Server {
            bus,
            endpoint: Endpoint::Tcp { addr },
        })
    }

    /// Where hosts reach this server.
    pub fn endpoint(&self) -> &Endpoint {
        &self.endpoint
    }

    /// The slave path of a pty server, `None` for TCP.
    pub fn pty_path(&self) -> Option<&Path> {
        match &self.endpoint {
            Endpoint::Pty { path } => Some(path),
            Endpoint::Tcp { .. } => None,
        }
    }

    /// The device-side bus (status, origin).
    pub fn bus(&mut self) -> &mut RingBus {
        &mut self.bus
    }

    /// The device-side bus, giving up the endpoint information.
    pub fn into_bus(self) -> RingBus {
        self.bus
    }
}

impl CanBus for Server {
    fn transmit(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        self.bus.transmit(frame)
    }

    fn receive(&mut self) -> Result<Option<Received>, BusError> {
        self.bus.receive()
    }
}

fn finish_serving(io: &IoSide, result: io::Result<()>) {
    if let Err(e) = result {
        add(&io.counters().io_errors, 1);
        io.shared.note_error(e.to_string());
        io.shared.set_state(LinkState::Down);
    }
}

fn sync_adapter(io: &IoSide, adapter: &Adapter, m: &mut Mirrors) {
    let s = adapter.status();
    let c = io.counters();
    m.garbage.sync(&c.garbage_bytes, s.garbage_bytes);
    m.bad_lines.sync(&c.bad_lines, s.bad_frame_lines);
    m.bel.sync(&c.bel_replies, s.bel_replies);
}

/// Serves one host until it hangs up (`Ok`) or the stream fails.
async fn serve<S: AsyncRead + AsyncWrite + Unpin>(
    io: &mut IoSide,
    stream: &mut S,
    config: &AdapterConfig,
    mirrors: &mut Mirrors,
) -> io::Result<()> {
    let mut adapter = Adapter::new(config).map_err(|e| io::Error::other(e.to_string()))?;
    let mut buf = vec![0u8; READ_BUF];
    let mut out = vec![0u8; READ_BUF];
    io.shared.set_state(LinkState::Up);
    loop {
        if io.stopping() {
            return Ok(());
        }
        tokio::select! {
            r = stream.read(&mut buf) => match r {
                Ok(0) => return Ok(()),
                Ok(n) => {
                    let now = monotonic_ns();
                    adapter.handle_bytes(SimTime::from_nanos(now), &buf[..n]);
                    // Counters first: a frame seen on the real-time side implies them.
                    sync_adapter(io, &adapter, mirrors);
                    while let Some(f) = adapter.poll_frame() {
                        io.deliver(f, now);
                    }
                    // Replies first, so the host sees them before newer frames.
                    loop {
                        let n = adapter.poll_reply(&mut out);
                        if n == 0 {
                            break;
                        }
                        write_timeout(stream, &out[..n]).await?;
                    }
                }
                Err(e) => return Err(e),
            },
            r = io.kicked() => r?,
        }
        // Device frames to the host.
        let mut len = 0;
        let now = SimTime::from_nanos(monotonic_ns());
        while let Some(f) = io.pop_tx() {
            if out.len() - len < MAX_FRAME_LEN {
                write_timeout(stream, &out[..len]).await?;
                len = 0;
            }
            let n = adapter.encode_rx_frame(now, &f, &mut out[len..]);
            if n == 0 {
                add(&io.counters().tx_dropped, 1);
            } else {
                add(&io.counters().frames_sent, 1);
                len += n;
            }
        }
        write_timeout(stream, &out[..len]).await?;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_map_to_bus_states() {
        let cases = [
            (StatusFlags::empty(), CanBusState::ErrorActive),
            (StatusFlags::BUS_ERROR, CanBusState::ErrorActive),
            (StatusFlags::ERROR_WARNING, CanBusState::ErrorWarning),
            (StatusFlags::ERROR_PASSIVE, CanBusState::ErrorPassive),
            (
                StatusFlags::ERROR_PASSIVE | StatusFlags::ERROR_WARNING,
                CanBusState::ErrorPassive,
            ),
        ];
        for (flags, want) in cases {
            assert_eq!(bus_state_from_flags(flags), want, "{flags:?}");
        }
    }

    #[test]
    fn invalid_slcan_bus_config_names_the_field() {
        let cases: &[(BusConfig, &str)] = &[
            (
                BusConfig {
                    open_timeout_ms: 9,
                    ..BusConfig::default()
                },
                "open_timeout_ms",
            ),
            (
                BusConfig {
                    open_timeout_ms: 30_001,
                    ..BusConfig::default()
                },
                "open_timeout_ms",
            ),
            (
                BusConfig {
                    flags_poll_ms: 5,
                    ..BusConfig::default()
                },
                "flags_poll_ms",
            ),
            (
                BusConfig {
                    flags_poll_ms: 60_001,
                    ..BusConfig::default()
                },
                "flags_poll_ms",
            ),
        ];
        for (cfg, field) in cases {
            match cfg.validate() {
                Err(TransportError::InvalidConfig { field: f, .. }) => assert_eq!(f, *field),
                other => panic!("{field}: {other:?}"),
            }
        }
        let bad_rate = BusConfig {
            channel: ClientConfig {
                bitrate_bps: 123_456,
                ..ClientConfig::default()
            },
            ..BusConfig::default()
        };
        assert!(matches!(bad_rate.validate(), Err(TransportError::Slcan(_))));
        assert!(BusConfig::default().validate().is_ok());
    }
}
