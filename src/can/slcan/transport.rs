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
//!
//! ## One host at a time
//!
//! A USB-CAN adapter has one host: the program that holds its serial port. The TCP server
//! behaves the same way, and makes sure that one host cannot keep the adapter from the next:
//!
//! - **A second host is refused.** While a host is connected, every further connection is
//!   accepted, sent [`SERVER_BUSY`] (BEL, the SLCAN error byte, then one line of text
//!   for a person at `nc`) and closed: its write side at once, the rest once the host closes
//!   too (at most 0.5 s later), so the host reads the line before the close. The listener is
//!   never left waiting, so its backlog does not fill however many hosts knock. This bench's
//!   client reports the refusal as such ([`TransportError::Connect`] saying the server is
//!   busy).
//! - **A host stuck in a half line is dropped**: one that sends the first byte of a line and
//!   no CR or BEL within [`ServerConfig::line_timeout_ms`] (default 1 s; a real host
//!   writes a whole command at once).
//! - **An idle host is dropped**: one that sends nothing for
//!   [`ServerConfig::idle_timeout_ms`] (default 10 s) *while its channel is closed*, i.e.
//!   a connection nobody uses. A host with the channel open is never idle by silence: a
//!   listen-only viewer sends nothing for hours and is legitimate. Whether such a host is
//!   still there shows when the device writes to it: a host that stops reading is dropped
//!   when a write makes no progress for 1 s.
//! - **Each host gets a fresh adapter**, as a re-plugged dongle: channel closed, no bit rate,
//!   no timestamps, nothing queued; frames the device sent while no host had the channel open
//!   are dropped (and counted as `tx_dropped`).
//!
//! Every host served, refused or dropped is counted in [`ServerCounters`]
//! ([`Server::host_counters`]), and the reason for the last drop is the link's
//! `last_error`. A host that resets its connection has hung up, not caused an I/O error:
//! hosts that close without reading the answer to their last `C` do that.
//!
//! The pty server has none of this: a pty has no second host to refuse, and no connection
//! to drop.

use std::io;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use firmware_sim::util::frame::CanFrame;
use firmware_sim::util::time::SimTime;
use serde::{Deserialize, Serialize};
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::time::Instant;
use tokio_serial::{SerialPort, SerialPortBuilderExt};

use crate::can::bridge::{
    CanBusState, IoConfig, IoSide, LinkState, Mirror, Ready, RingBus, TransportError, add,
    spawn_bridge,
};
use crate::can::slcan::{
    ADAPTER_REPLY_QUEUE, Adapter, AdapterConfig, AdapterState, CLIENT_TX_QUEUE, Client,
    ClientConfig, ClientState, Error, MAX_FRAME_LEN, StatusFlags,
};
use crate::can::{BusError, CanBus, Received};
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

/// The I/O thread's task for one adapter: opens the channel (answering `ready`), then moves
/// frames both ways until stopped or the connection fails, and closes the channel.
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
    let mut buf = vec![0u8; READ_BUF];
    let opened = open_client(
        &mut io,
        &mut stream,
        &mut client,
        &mut buf,
        &config,
        &endpoint,
    );
    if let Err(e) = opened.await {
        return ready.send(Err(e));
    }
    let mut mirrors = Mirrors::default();
    sync_client(&io, &client, &mut mirrors);
    add(&io.counters().connections, 1);
    io.shared.set_state(LinkState::Up);
    ready.send(Ok(()));

    let served = serve_client(
        &mut io,
        &mut stream,
        &mut client,
        &mut buf,
        &mut mirrors,
        &config,
    );
    if let Some(e) = served.await {
        add(&io.counters().io_errors, 1);
        io.shared.note_error(format!("{endpoint}: {e}"));
        io.shared.set_state(LinkState::Down);
    }
    // Closing the channel is a courtesy to the adapter; ignore failures on the way out.
    if client.close().is_ok() {
        let _ = flush_client(&mut stream, &mut client).await;
    }
}

/// Runs the open sequence within the configured time; the error names `endpoint`.
async fn open_client<S: AsyncRead + AsyncWrite + Unpin>(
    io: &mut IoSide,
    stream: &mut S,
    client: &mut Client,
    buf: &mut [u8],
    config: &BusConfig,
    endpoint: &str,
) -> Result<(), TransportError> {
    let timeout = Duration::from_millis(u64::from(config.open_timeout_ms));
    let endpoint = endpoint.to_string();
    match tokio::time::timeout(timeout, open_sequence(io, stream, client, buf)).await {
        Ok(Ok(true)) => Ok(()),
        Ok(Ok(false)) => Err(TransportError::OpenRefused { endpoint }),
        Ok(Err(source)) => Err(TransportError::Connect {
            what: "the SLCAN adapter",
            addr: endpoint,
            source,
        }),
        Err(_) => Err(TransportError::OpenTimeout {
            endpoint,
            timeout_ms: config.open_timeout_ms,
        }),
    }
}

/// Open sequence: C, S, (Z1), O; waits for the answer to O. True when the channel opened,
/// false when the adapter refused it.
async fn open_sequence<S: AsyncRead + AsyncWrite + Unpin>(
    io: &mut IoSide,
    stream: &mut S,
    client: &mut Client,
    buf: &mut [u8],
) -> io::Result<bool> {
    client.open().map_err(|e| io::Error::other(e.to_string()))?;
    flush_client(stream, client).await?;
    // The first bytes, to tell a busy server's refusal from an adapter that hung up.
    let mut head = BusyMatch::default();
    loop {
        let n = stream.read(buf).await?;
        if n == 0 {
            if head.matched() {
                return Err(busy_error());
            }
            return Err(io::Error::new(
                io::ErrorKind::UnexpectedEof,
                "the port closed during the open sequence",
            ));
        }
        head.feed(&buf[..n]);
        if head.matched() {
            return Err(busy_error());
        }
        let now = monotonic_ns();
        client.handle_bytes(SimTime::from_nanos(now), &buf[..n]);
        take_frames(io, client, now);
        match client.state() {
            ClientState::Open => return Ok(true),
            ClientState::Closed => return Ok(false),
            ClientState::Opening => {}
        }
    }
}

/// Moves frames both ways over an open channel, asking for the flags when configured
/// (`flags_poll_ms`), until the bench stops (`None`) or the connection fails (the error).
async fn serve_client<S: AsyncRead + AsyncWrite + Unpin>(
    io: &mut IoSide,
    stream: &mut S,
    client: &mut Client,
    buf: &mut [u8],
    mirrors: &mut Mirrors,
    config: &BusConfig,
) -> Option<io::Error> {
    let poll_flags = config.flags_poll_ms > 0;
    let mut flags_tick = tokio::time::interval(Duration::from_millis(u64::from(
        config.flags_poll_ms.max(10),
    )));
    flags_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        if io.stopping() {
            return None;
        }
        tokio::select! {
            r = stream.read(buf) => match r {
                Ok(0) => return Some(io::Error::new(
                    io::ErrorKind::UnexpectedEof,
                    "the adapter closed the connection (unplugged?)",
                )),
                Ok(n) => {
                    let now = monotonic_ns();
                    client.handle_bytes(SimTime::from_nanos(now), &buf[..n]);
                    // Counters first: a frame seen on the real-time side implies them.
                    sync_client(io, client, mirrors);
                    take_frames(io, client, now);
                }
                Err(e) => return Some(e),
            },
            r = io.kicked() => if let Err(e) = r { return Some(e) },
            _ = flags_tick.tick(), if poll_flags => {
                // Only a full queue refuses, and the pump below drains it.
                let _ = client.request_flags();
            }
        }
        if let Err(e) = pump_client_tx(io, stream, client).await {
            return Some(e);
        }
    }
}

/// Watches the first bytes from an adapter for [`SERVER_BUSY`].
#[derive(Debug)]
struct BusyMatch {
    /// Bytes of the busy line matched so far; `None` once a byte differed.
    len: Option<usize>,
}

impl Default for BusyMatch {
    fn default() -> Self {
        BusyMatch { len: Some(0) }
    }
}

impl BusyMatch {
    fn feed(&mut self, bytes: &[u8]) {
        if let Some(len) = self.len {
            let take = bytes.len().min(SERVER_BUSY.len() - len);
            self.len = (bytes[..take] == SERVER_BUSY[len..len + take]).then_some(len + take);
        }
    }

    fn matched(&self) -> bool {
        self.len == Some(SERVER_BUSY.len())
    }
}

fn busy_error() -> io::Error {
    io::Error::new(
        io::ErrorKind::ConnectionRefused,
        "it is serving another host and refused this one (busy); stop the other host, or wait \
         until it disconnects or times out, then retry",
    )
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

/// What the TCP server sends a host it refuses because another host is connected, just
/// before it closes that connection: BEL (the SLCAN error byte, which python-can, the Linux
/// driver and this bench's client all read as a refusal or skip) and one line of text for a
/// person, ended by CR (python-can and the Linux driver skip a line that starts with no
/// frame letter).
pub const SERVER_BUSY: &[u8] =
    b"\x07SLCAN adapter busy: another host is connected; retry after it disconnects\r";

/// Configuration of an [`Server`]: the emulated adapter and, for TCP, how long a host
/// may keep it without using it (see the module docs for the policy).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServerConfig {
    /// The emulated adapter (versions, serial number, acknowledgement style). Default
    /// [`AdapterConfig::default`].
    pub adapter: AdapterConfig,
    /// TCP: a host that sends nothing for this long while its channel is closed is
    /// disconnected, in milliseconds. Default 10 000 (python-can waits 2 s after connecting
    /// before its first command); 0 turns it off; bounds 0 or 100..=3 600 000. A host with
    /// the channel open is not subject to it.
    pub idle_timeout_ms: u32,
    /// TCP: a host that starts a line and sends no CR or BEL within this long of the
    /// line's first byte is disconnected, in milliseconds. Default 1000 (hosts write a
    /// command in one go: a line still unfinished after a second is not coming); bounds
    /// 10..=60 000.
    pub line_timeout_ms: u32,
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            adapter: AdapterConfig::default(),
            idle_timeout_ms: 10_000,
            line_timeout_ms: 1_000,
        }
    }
}

impl ServerConfig {
    /// Checks every field against its bounds.
    pub fn validate(&self) -> Result<(), TransportError> {
        self.adapter.validate()?;
        if self.idle_timeout_ms != 0 && !(100..=3_600_000).contains(&self.idle_timeout_ms) {
            return Err(TransportError::InvalidConfig {
                field: "idle_timeout_ms",
                value: self.idle_timeout_ms.to_string(),
                reason: "must be 0 (off) or 100..=3600000 ms",
            });
        }
        if !(10..=60_000).contains(&self.line_timeout_ms) {
            return Err(TransportError::InvalidConfig {
                field: "line_timeout_ms",
                value: self.line_timeout_ms.to_string(),
                reason: "must be 10..=60000 ms",
            });
        }
        Ok(())
    }
}

/// What became of the hosts that connected to a TCP [`Server`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct ServerCounters {
    /// Hosts accepted and served (also the link's `connections`).
    pub hosts_served: u64,
    /// Hosts refused with [`SERVER_BUSY`] because another host was connected.
    pub hosts_refused: u64,
    /// Hosts disconnected for sending nothing for
    /// [`idle_timeout_ms`](ServerConfig::idle_timeout_ms) with the channel closed.
    pub idle_timeouts: u64,
    /// Hosts disconnected for leaving a line unfinished for
    /// [`line_timeout_ms`](ServerConfig::line_timeout_ms).
    pub line_timeouts: u64,
    /// Hosts disconnected because a write to them made no progress for 1 s (not reading).
    pub write_timeouts: u64,
}

/// The shared form of [`ServerCounters`], written by the I/O thread.
#[derive(Debug, Default)]
struct HostCounters {
    served: AtomicU64,
    refused: AtomicU64,
    idle_timeouts: AtomicU64,
    line_timeouts: AtomicU64,
    write_timeouts: AtomicU64,
}

impl HostCounters {
    fn snapshot(&self) -> ServerCounters {
        ServerCounters {
            hosts_served: self.served.load(Ordering::Relaxed),
            hosts_refused: self.refused.load(Ordering::Relaxed),
            idle_timeouts: self.idle_timeouts.load(Ordering::Relaxed),
            line_timeouts: self.line_timeouts.load(Ordering::Relaxed),
            write_timeouts: self.write_timeouts.load(Ordering::Relaxed),
        }
    }
}

/// An emulated SLCAN adapter: presents a device-side [`CanBus`] endpoint to SLCAN hosts
/// (this bench's client, python-can, `slcand`) on a pseudo-terminal or a TCP listener.
///
/// The emulator uses the server as its bus: frames it transmits go to the host as
/// `t`/`T`/`r`/`R` lines (when the host has opened the channel; dropped and counted as
/// `tx_dropped` otherwise), frames the host sends come out of `receive`, stamped on arrival.
/// The host's commands are answered by an [`Adapter`]. A TCP server serves one host at
/// a time, each with a fresh (closed) adapter, refuses the others and drops hosts that hold
/// it without using it (see the module docs); a pty keeps its adapter while hosts come and
/// go.
#[derive(Debug)]
pub struct Server {
    bus: RingBus,
    endpoint: Endpoint,
    hosts: Option<Arc<HostCounters>>,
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
            hosts: None,
        })
    }

    /// Listens for SLCAN hosts on TCP `port` (0 picks a free one) of 127.0.0.1, or of every
    /// interface when `allow_remote`, with the default timeouts of [`ServerConfig`].
    pub fn tcp(
        port: u16,
        allow_remote: bool,
        adapter: &AdapterConfig,
        io: &IoConfig,
        origin_ns: u64,
    ) -> Result<Self, TransportError> {
        let config = ServerConfig {
            adapter: adapter.clone(),
            ..ServerConfig::default()
        };
        Self::tcp_with(port, allow_remote, &config, io, origin_ns)
    }

    /// Listens for SLCAN hosts on TCP `port` (0 picks a free one) of 127.0.0.1, or of every
    /// interface when `allow_remote`, with `config`'s adapter and timeouts.
    pub fn tcp_with(
        port: u16,
        allow_remote: bool,
        config: &ServerConfig,
        io: &IoConfig,
        origin_ns: u64,
    ) -> Result<Self, TransportError> {
        config.validate()?;
        let config = config.clone();
        let ip = if allow_remote {
            IpAddr::V4(Ipv4Addr::UNSPECIFIED)
        } else {
            IpAddr::V4(Ipv4Addr::LOCALHOST)
        };
        let bind = SocketAddr::new(ip, port);
        let hosts = Arc::new(HostCounters::default());
        let thread_hosts = Arc::clone(&hosts);
        let (bus, addr) = spawn_bridge(
            format!("slcan-server:tcp:{bind}"),
            io,
            origin_ns,
            false,
            move |io, ready| async move {
                let listener = match TcpListener::bind(bind).await {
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
                TcpServer {
                    io,
                    listener,
                    config,
                    hosts: thread_hosts,
                    host: None,
                    closing: tokio::task::JoinSet::new(),
                    accept_after: None,
                    buf: vec![0u8; READ_BUF],
                }
                .run()
                .await;
            },
        )?;
        Ok(Server {
            bus,
            endpoint: Endpoint::Tcp { addr },
            hosts: Some(hosts),
        })
    }

    /// What became of the hosts that connected to a TCP server (served, refused, timed
    /// out); `None` for a pty, which has no connections.
    pub fn host_counters(&self) -> Option<ServerCounters> {
        self.hosts.as_ref().map(|h| h.snapshot())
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

/// Serves a pty's hosts until the stream fails (or a host hangs up, `Ok`), writing inline.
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

// ------------------------------------------------------------------------------------------
// The TCP server: one host at a time
// ------------------------------------------------------------------------------------------

/// Most bytes queued for a host beyond what its socket took. A device frame that does not
/// fit is dropped (counted as `tx_dropped`) and the adapter raises `RX_OVERFLOW`, as a
/// dongle does when the host does not empty its USB buffer.
const HOST_OUT_CAP: usize = 64 * 1024;

/// How long a refused connection is kept open after the busy line, reading and dropping what
/// its host had sent, so that it closes with a FIN rather than a reset (a reset can destroy
/// the busy line before the host reads it).
const REFUSED_LINGER: Duration = Duration::from_millis(500);

/// Most refused connections lingering at once; beyond it they are closed at once.
const REFUSED_LINGERING_MAX: usize = 64;

/// Pause after a failed accept (e.g. out of file descriptors) before accepting again.
const ACCEPT_RETRY: Duration = Duration::from_millis(20);

/// Why a host's session ended.
#[derive(Debug)]
enum HostEnd {
    /// The host closed the connection, or reset it: a host that closes with replies or
    /// frames still unread (the `\r` answering its last `C`, the device's stream) makes its
    /// kernel answer them with a reset. Neither is an error of the server's.
    HungUp,
    /// Reading or writing failed otherwise.
    Failed(io::Error),
    /// Nothing from the host for `idle_timeout_ms` with the channel closed.
    Idle,
    /// A line unfinished for `line_timeout_ms`.
    StuckLine,
    /// A write made no progress for [`WRITE_TIMEOUT`], or the output queue overflowed.
    NotReading,
}

/// The host being served.
#[derive(Debug)]
struct Host {
    stream: TcpStream,
    peer: SocketAddr,
    adapter: Adapter,
    mirrors: Mirrors,
    /// Bytes for the host; `out[sent..]` are not written yet.
    out: Vec<u8>,
    sent: usize,
    /// When the host last sent a byte, or connected.
    last_rx: Instant,
    /// When the line the host has not finished began.
    line_since: Option<Instant>,
    /// When a write last made progress, or output began waiting.
    write_since: Instant,
}

impl Host {
    fn new(stream: TcpStream, peer: SocketAddr, adapter: Adapter) -> Self {
        let now = Instant::now();
        Host {
            stream,
            peer,
            adapter,
            mirrors: Mirrors::default(),
            out: Vec::with_capacity(HOST_OUT_CAP),
            sent: 0,
            last_rx: now,
            line_since: None,
            write_since: now,
        }
    }

    fn has_output(&self) -> bool {
        self.sent < self.out.len()
    }

    /// Queues bytes for the host; false when they do not fit.
    fn queue(&mut self, bytes: &[u8]) -> bool {
        if self.out.len() + bytes.len() > HOST_OUT_CAP {
            self.out.drain(..self.sent);
            self.sent = 0;
            if self.out.len() + bytes.len() > HOST_OUT_CAP {
                return false;
            }
        }
        if !self.has_output() {
            self.write_since = Instant::now();
        }
        self.out.extend_from_slice(bytes);
        true
    }

    /// Writes what the socket takes without waiting.
    fn flush(&mut self) -> Result<(), HostEnd> {
        while self.has_output() {
            match self.stream.try_write(&self.out[self.sent..]) {
                Ok(0) => {
                    return Err(HostEnd::Failed(io::ErrorKind::WriteZero.into()));
                }
                Ok(n) => {
                    self.sent += n;
                    self.write_since = Instant::now();
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return Ok(()),
                Err(e) => return Err(host_end(e)),
            }
        }
        self.out.clear();
        self.sent = 0;
        Ok(())
    }

    /// Takes one read's worth of what the host sent, without waiting: runs it through the
    /// adapter, delivers its frames and queues the replies. `Ok(false)` when nothing was
    /// there.
    fn read(&mut self, io: &mut IoSide, buf: &mut [u8]) -> Result<bool, HostEnd> {
        let n = match self.stream.try_read(buf) {
            Ok(0) => return Err(HostEnd::HungUp),
            Ok(n) => n,
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => return Ok(false),
            Err(e) => return Err(host_end(e)),
        };
        let now_ns = monotonic_ns();
        let now = Instant::now();
        let lines_before = self.adapter.status().lines;
        self.adapter
            .handle_bytes(SimTime::from_nanos(now_ns), &buf[..n]);
        // Counters first: a frame seen on the real-time side implies them.
        sync_adapter(io, &self.adapter, &mut self.mirrors);
        while let Some(f) = self.adapter.poll_frame() {
            io.deliver(f, now_ns);
        }
        // Replies before newer device frames, so the host sees them in order.
        let mut reply = [0u8; ADAPTER_REPLY_QUEUE];
        loop {
            let k = self.adapter.poll_reply(&mut reply);
            if k == 0 {
                break;
            }
            if !self.queue(&reply[..k]) {
                return Err(HostEnd::NotReading);
            }
        }
        self.last_rx = now;
        self.line_since = if !self.adapter.line_in_progress() {
            None
        } else if self.adapter.status().lines != lines_before {
            // A line ended in these bytes and the unfinished one began after it.
            Some(now)
        } else {
            Some(self.line_since.unwrap_or(now))
        };
        Ok(true)
    }

    /// The earliest limit this host is under, and what passing it means.
    fn due(&self, config: &ServerConfig) -> Option<(Instant, HostEnd)> {
        let ms = |v: u32| Duration::from_millis(u64::from(v));
        let line = self
            .line_since
            .map(|t| (t + ms(config.line_timeout_ms), HostEnd::StuckLine));
        let write = self
            .has_output()
            .then(|| (self.write_since + WRITE_TIMEOUT, HostEnd::NotReading));
        let idle = (config.idle_timeout_ms > 0 && self.adapter.state() == AdapterState::Closed)
            .then(|| (self.last_rx + ms(config.idle_timeout_ms), HostEnd::Idle));
        [line, write, idle]
            .into_iter()
            .flatten()
            .min_by_key(|(at, _)| *at)
    }
}

/// What woke the server.
#[derive(Debug)]
enum Event {
    Readable(io::Result<()>),
    Writable(io::Result<()>),
    Kicked(io::Result<()>),
    Accepted(io::Result<(TcpStream, SocketAddr)>),
    Timer,
    RefusedClosed,
}

/// The TCP server's I/O task: the listener, the host being served, refused connections on
/// their way out. Nothing in it waits on one host: every socket operation is non-blocking
/// and the listener is always polled, so other hosts are refused promptly.
#[derive(Debug)]
struct TcpServer {
    io: IoSide,
    listener: TcpListener,
    config: ServerConfig,
    hosts: Arc<HostCounters>,
    host: Option<Host>,
    closing: tokio::task::JoinSet<()>,
    accept_after: Option<Instant>,
    buf: Vec<u8>,
}

impl TcpServer {
    async fn run(mut self) {
        while !self.io.stopping() {
            let due = self
                .host
                .as_ref()
                .and_then(|h| h.due(&self.config))
                .map(|(at, _)| at);
            let wake = match (due, self.accept_after) {
                (Some(a), Some(b)) => Some(a.min(b)),
                (a, b) => a.or(b),
            };
            let accepting = self.accept_after.is_none();
            let writing = self.host.as_ref().is_some_and(Host::has_output);
            let lingering = !self.closing.is_empty();
            // Biased: the served host's bytes (its hang-up among them) before a new
            // connection, so a host that reconnects is not refused by its own old session.
            let event = tokio::select! {
                biased;
                r = host_readable(self.host.as_ref()) => Event::Readable(r),
                r = host_writable(self.host.as_ref()), if writing => Event::Writable(r),
                r = self.io.kicked() => Event::Kicked(r),
                r = self.listener.accept(), if accepting => Event::Accepted(r),
                () = sleep_until_opt(wake) => Event::Timer,
                Some(_) = self.closing.join_next(), if lingering => Event::RefusedClosed,
            };
            match event {
                Event::Readable(Ok(())) => self.read_host(1),
                Event::Readable(Err(e)) | Event::Writable(Err(e)) => {
                    self.end_host(HostEnd::Failed(e));
                }
                Event::Writable(Ok(())) => {}
                Event::Kicked(Ok(())) => {}
                Event::Kicked(Err(e)) => {
                    add(&self.io.counters().io_errors, 1);
                    self.io
                        .shared
                        .note_error(format!("wake-up descriptor: {e}"));
                    break;
                }
                Event::Accepted(Ok((stream, peer))) => self.accept(stream, peer),
                Event::Accepted(Err(e)) => {
                    add(&self.io.counters().io_errors, 1);
                    self.io.shared.note_error(format!("accept: {e}"));
                    self.accept_after = Some(Instant::now() + ACCEPT_RETRY);
                }
                Event::Timer | Event::RefusedClosed => {}
            }
            self.pump_tx();
            if let Some(h) = self.host.as_mut() {
                if let Err(end) = h.flush() {
                    self.end_host(end);
                }
            }
            let now = Instant::now();
            if self.accept_after.is_some_and(|t| now >= t) {
                self.accept_after = None;
            }
            if let Some((at, end)) = self.host.as_ref().and_then(|h| h.due(&self.config)) {
                if now >= at {
                    self.end_host(end);
                }
            }
        }
    }

    /// Takes up to `reads` reads of what the served host sent, ending it if it hung up.
    fn read_host(&mut self, reads: usize) {
        let Some(h) = self.host.as_mut() else {
            return;
        };
        for _ in 0..reads {
            match h.read(&mut self.io, &mut self.buf) {
                Ok(true) => {}
                Ok(false) => return,
                Err(end) => return self.end_host(end),
            }
        }
    }

    fn accept(&mut self, stream: TcpStream, peer: SocketAddr) {
        // The served host may have hung up just before: take what it sent, up to its
        // hang-up, before deciding whether the adapter is free.
        self.read_host(16);
        if self.host.is_some() {
            return self.refuse(stream, peer);
        }
        let adapter = match Adapter::new(&self.config.adapter) {
            Ok(a) => a,
            Err(e) => {
                // Validated at construction; should it fail anyway, say so and refuse.
                self.io.shared.note_error(format!("adapter: {e}"));
                return self.refuse(stream, peer);
            }
        };
        let _ = stream.set_nodelay(true);
        add(&self.hosts.served, 1);
        add(&self.io.counters().connections, 1);
        // A new host gets a fresh adapter, as if plugged in anew: nothing queued before it.
        self.io.discard_tx();
        self.host = Some(Host::new(stream, peer, adapter));
        self.io.shared.set_state(LinkState::Up);
    }

    fn refuse(&mut self, stream: TcpStream, peer: SocketAddr) {
        add(&self.hosts.refused, 1);
        let served = self.host.as_ref().map(|h| h.peer);
        self.io.shared.note_error(match served {
            Some(p) => format!("host {peer} refused (busy): host {p} is connected"),
            None => format!("host {peer} refused"),
        });
        let _ = stream.set_nodelay(true);
        // A fresh socket's send buffer is empty: the short busy line fits without waiting.
        let _ = stream.try_write(SERVER_BUSY);
        if self.closing.len() < REFUSED_LINGERING_MAX {
            self.closing.spawn(close_refused(stream));
        }
    }

    fn end_host(&mut self, end: HostEnd) {
        let Some(host) = self.host.take() else {
            return;
        };
        let peer = host.peer;
        let c = &self.config;
        let why = match end {
            HostEnd::HungUp => None,
            HostEnd::Failed(e) => {
                add(&self.io.counters().io_errors, 1);
                Some(format!("host {peer}: {e}"))
            }
            HostEnd::Idle => {
                add(&self.hosts.idle_timeouts, 1);
                Some(format!(
                    "host {peer} sent nothing for {} ms with the channel closed: disconnected \
                     (idle_timeout_ms)",
                    c.idle_timeout_ms
                ))
            }
            HostEnd::StuckLine => {
                add(&self.hosts.line_timeouts, 1);
                Some(format!(
                    "host {peer} left a line unfinished for {} ms: disconnected \
                     (line_timeout_ms)",
                    c.line_timeout_ms
                ))
            }
            HostEnd::NotReading => {
                add(&self.hosts.write_timeouts, 1);
                Some(format!(
                    "host {peer} did not read what the adapter sent for {} ms: disconnected",
                    WRITE_TIMEOUT.as_millis()
                ))
            }
        };
        if let Some(why) = why {
            self.io.shared.note_error(why);
        }
        // Counted before the close, so whoever sees the close sees the count.
        drop(host);
        self.io.shared.set_state(LinkState::Listening);
    }

    /// Device frames to the host (dropped, counted, when there is none).
    fn pump_tx(&mut self) {
        let Some(h) = self.host.as_mut() else {
            self.io.discard_tx();
            return;
        };
        let now = SimTime::from_nanos(monotonic_ns());
        let mut line = [0u8; MAX_FRAME_LEN];
        while let Some(f) = self.io.pop_tx() {
            let n = h.adapter.encode_rx_frame(now, &f, &mut line);
            if n > 0 && h.queue(&line[..n]) {
                add(&self.io.counters().frames_sent, 1);
            } else {
                if n > 0 {
                    h.adapter.raise_flags(StatusFlags::RX_OVERFLOW);
                }
                add(&self.io.counters().tx_dropped, 1);
            }
        }
    }
}

/// What an error on the host's socket means: a reset or a broken pipe is the host gone.
fn host_end(e: io::Error) -> HostEnd {
    match e.kind() {
        io::ErrorKind::ConnectionReset | io::ErrorKind::BrokenPipe => HostEnd::HungUp,
        _ => HostEnd::Failed(e),
    }
}

async fn host_readable(host: Option<&Host>) -> io::Result<()> {
    match host {
        Some(h) => h.stream.readable().await,
        None => std::future::pending().await,
    }
}

async fn host_writable(host: Option<&Host>) -> io::Result<()> {
    match host {
        Some(h) => h.stream.writable().await,
        None => std::future::pending().await,
    }
}

async fn sleep_until_opt(at: Option<Instant>) {
    match at {
        Some(t) => tokio::time::sleep_until(t).await,
        None => std::future::pending().await,
    }
}

/// Closes a refused connection after its busy line: FIN first, then whatever the host sends
/// is read and dropped until it closes too (or [`REFUSED_LINGER`] passes).
async fn close_refused(mut stream: TcpStream) {
    let _ = stream.shutdown().await;
    let mut sink = [0u8; 256];
    let drain = async {
        while let Ok(n) = stream.read(&mut sink).await {
            if n == 0 {
                break;
            }
        }
    };
    let _ = tokio::time::timeout(REFUSED_LINGER, drain).await;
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

    #[test]
    fn invalid_slcan_server_config_names_the_field() {
        let with = |idle_timeout_ms, line_timeout_ms| ServerConfig {
            idle_timeout_ms,
            line_timeout_ms,
            ..ServerConfig::default()
        };
        let cases: &[(ServerConfig, &str)] = &[
            (with(99, 1000), "idle_timeout_ms"),
            (with(3_600_001, 1000), "idle_timeout_ms"),
            (with(10_000, 9), "line_timeout_ms"),
            (with(10_000, 60_001), "line_timeout_ms"),
        ];
        for (cfg, field) in cases {
            match cfg.validate() {
                Err(TransportError::InvalidConfig { field: f, .. }) => assert_eq!(f, *field),
                other => panic!("{field}: {other:?}"),
            }
        }
        for ok in [with(0, 10), with(100, 60_000), with(3_600_000, 1000)] {
            assert!(ok.validate().is_ok(), "{ok:?}");
        }
        let bad_serial = ServerConfig {
            adapter: AdapterConfig {
                serial_number: "TOO LONG".into(),
                ..AdapterConfig::default()
            },
            ..ServerConfig::default()
        };
        assert!(matches!(
            bad_serial.validate(),
            Err(TransportError::Slcan(_))
        ));
        assert!(ServerConfig::default().validate().is_ok());
    }

    #[test]
    fn the_busy_line_is_recognised_however_it_is_split() {
        for split in 0..=SERVER_BUSY.len() {
            let mut m = BusyMatch::default();
            let (a, b) = SERVER_BUSY.split_at(split);
            m.feed(a);
            m.feed(b);
            assert!(m.matched(), "split at {split}");
            // What follows the busy line changes nothing.
            m.feed(b"\r");
            assert!(m.matched());
        }
        // An adapter's ordinary replies are not it, nor is a BEL alone.
        for head in [&b"\r\r\r"[..], b"\x07\r", b"\x07SLCAN adapter"] {
            let mut m = BusyMatch::default();
            m.feed(head);
            assert!(!m.matched(), "{head:?}");
        }
        let mut m = BusyMatch::default();
        m.feed(b"\r");
        m.feed(SERVER_BUSY);
        assert!(!m.matched(), "only the first bytes count");
    }
}
