//! The cannelloni backend: CAN frames tunnelled over UDP to a cannelloni 2.x peer
//! (`cannelloni:LOCALPORT@HOST:PORT`), wire compatible with `cannelloni -I vcan0 -R HOST`.
//!
//! A thin shell over the sans-IO codec in [`cannelloni`](crate::can::cannelloni::Batcher): frames the
//! real-time side sends are batched by a [`Batcher`] (a packet goes out when it is
//! full or its oldest frame has waited [`Config::flush_timeout_us`], 200 µs by
//! default, timed by a `timerfd` so the wait is not rounded to tokio's millisecond timer);
//! each packet carries the next sequence number. Received datagrams go through a
//! [`Receiver`], which counts what it cannot use instead of failing: a truncated
//! or malformed datagram only bumps `bad_packets`.
//!
//! ## Addresses and peer checking
//!
//! The socket binds 127.0.0.1 (or ::1 for an IPv6 peer) unless
//! [`BusConfig::allow_remote`] is set, so a bench does not accept CAN traffic from
//! the network by accident; a non-loopback peer without `allow_remote` is refused at open.
//! Like cannelloni (without its `-p`), datagrams whose source address is not the peer's are
//! dropped and counted (`foreign_packets`); as in cannelloni only the address is compared,
//! not the port.

use std::io;
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};

use firmware_sim::util::time::SimTime;
use serde::{Deserialize, Serialize};

use crate::can::bridge::FdSignal;
use crate::can::bridge::IoConfig;
use crate::can::bridge::IoSide;
use crate::can::bridge::LinkState;
use crate::can::bridge::Mirror;
use crate::can::bridge::RingBus;
use crate::can::bridge::TransportError;
use crate::can::bridge::add;
use crate::can::bridge::spawn_bridge;
use crate::can::cannelloni::Batcher;
use crate::can::cannelloni::Config;
use crate::can::cannelloni::Flush;
use crate::can::cannelloni::MAX_UDP_PAYLOAD;
use crate::can::cannelloni::Receiver;
use crate::runtime::clock::monotonic_ns;

/// Configuration of a cannelloni backend.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BusConfig {
    /// Batching: MTU, flush timeout (default 200 us), frames per packet.
    pub batch: Config,
    /// Bind every interface instead of loopback only, and accept a non-loopback peer.
    /// Default false.
    pub allow_remote: bool,
    /// Drop datagrams whose source address is not the peer's, as cannelloni does. Default
    /// true (cannelloni's `-p` turns it off).
    pub peer_check: bool,
}

impl Default for BusConfig {
    fn default() -> Self {
        BusConfig {
            batch: Config::default(),
            allow_remote: false,
            peer_check: true,
        }
    }
}

impl BusConfig {
    /// Checks every field against its bounds.
    pub fn validate(&self) -> Result<(), TransportError> {
        self.batch.validate()?;
        Ok(())
    }
}

/// Opens a cannelloni endpoint on UDP `local_port` (0 picks a free one) talking to
/// `remote_host:remote_port`. Returns the real-time side and the bound local address.
///
/// `origin_ns` is the run origin in `CLOCK_MONOTONIC` nanoseconds (see
/// [`RingBus::set_origin_ns`]). UDP has no connection, so the link is `up` from the start
/// and never goes down; a peer that is not running shows as `io_errors` (ICMP port
/// unreachable) and no received frames.
pub fn open(
    local_port: u16,
    remote_host: &str,
    remote_port: u16,
    config: &BusConfig,
    io: &IoConfig,
    origin_ns: u64,
) -> Result<(RingBus, SocketAddr), TransportError> {
    config.validate()?;
    let host_text = if remote_host.contains(':') {
        format!("[{remote_host}]")
    } else {
        remote_host.to_owned()
    };
    let name = format!("cannelloni:{local_port}@{host_text}:{remote_port}");
    let host = remote_host.to_owned();
    let config = *config;
    spawn_bridge(name, io, origin_ns, false, move |io, ready| async move {
        let resolved = tokio::net::lookup_host((host.as_str(), remote_port))
            .await
            .and_then(|mut addrs| {
                addrs
                    .next()
                    .ok_or_else(|| io::Error::new(io::ErrorKind::NotFound, "no address found"))
            });
        let remote = match resolved {
            Ok(a) => a,
            Err(source) => return ready.send(Err(TransportError::Resolve { host, source })),
        };
        if !config.allow_remote && !remote.ip().is_loopback() {
            return ready.send(Err(TransportError::InvalidConfig {
                field: "allow_remote",
                value: "false".into(),
                reason: "the peer is not a loopback address; set allow_remote = true to bind \
                         every interface and talk to it",
            }));
        }
        let ip = match (remote.ip(), config.allow_remote) {
            (IpAddr::V4(_), false) => IpAddr::V4(Ipv4Addr::LOCALHOST),
            (IpAddr::V4(_), true) => IpAddr::V4(Ipv4Addr::UNSPECIFIED),
            (IpAddr::V6(_), false) => IpAddr::V6(Ipv6Addr::LOCALHOST),
            (IpAddr::V6(_), true) => IpAddr::V6(Ipv6Addr::UNSPECIFIED),
        };
        let bind = SocketAddr::new(ip, local_port);
        let socket = match tokio::net::UdpSocket::bind(bind).await {
            Ok(s) => s,
            Err(source) => {
                return ready.send(Err(TransportError::Bind {
                    what: "the cannelloni socket",
                    addr: bind.to_string(),
                    source,
                }));
            }
        };
        let local = match socket.local_addr() {
            Ok(a) => a,
            Err(e) => return ready.send(Err(TransportError::IoThread(e))),
        };
        let timer = match FdSignal::timer() {
            Ok(t) => t,
            Err(e) => return ready.send(Err(TransportError::IoThread(e))),
        };
        let batcher = match Batcher::new(&config.batch) {
            Ok(b) => b,
            Err(e) => return ready.send(Err(e.into())),
        };
        io.shared.set_state(LinkState::Up);
        ready.send(Ok(local));
        run(io, socket, remote, config.peer_check, batcher, timer).await;
    })
}

#[derive(Debug, Default)]
struct RxMirrors {
    bad: Mirror,
    gaps: Mirror,
}

async fn run(
    mut io: IoSide,
    socket: tokio::net::UdpSocket,
    remote: SocketAddr,
    peer_check: bool,
    mut batcher: Batcher,
    timer: FdSignal,
) {
    let mut receiver = Receiver::new();
    let mut mirrors = RxMirrors::default();
    let mut buf = vec![0u8; MAX_UDP_PAYLOAD];
    while !io.stopping() {
        tokio::select! {
            r = socket.recv_from(&mut buf) => match r {
                Ok((n, from)) => {
                    let now = monotonic_ns();
                    add(&io.counters().packets_received, 1);
                    if peer_check && from.ip() != remote.ip() {
                        add(&io.counters().foreign_packets, 1);
                    } else {
                        // Header faults come back as the error; faults inside the packet
                        // are counted by the receiver. Both show in its status.
                        let _ = receiver.handle_packet(&buf[..n], |f| io.deliver(f, now));
                        let s = receiver.status();
                        let bad = s.bad_headers
                            + s.truncated_packets
                            + s.trailing_bytes_packets
                            + s.fd_frames
                            + s.error_frames
                            + s.bad_frames;
                        mirrors.bad.sync(&io.counters().bad_packets, bad);
                        mirrors.gaps.sync(&io.counters().seq_gaps, s.seq_gaps);
                    }
                }
                Err(e) => {
                    // ICMP errors (peer not running) surface here; UDP goes on.
                    add(&io.counters().io_errors, 1);
                    io.shared.note_error(format!("receive: {e}"));
                }
            },
            r = io.kicked() => if r.is_err() { break },
            r = timer.wait() => if r.is_err() { break },
        }
        // Batch what the real-time side queued; send what is due.
        while let Some(frame) = io.pop_tx() {
            let now = SimTime::from_nanos(monotonic_ns());
            match batcher.push(now, &frame) {
                Ok(Flush::Later) => {}
                Ok(Flush::Now) => send(&io, &socket, remote, &mut batcher).await,
                Err(_) => {
                    // Only after an ignored `Now`, which this loop never does; send what
                    // there is so the next frame fits.
                    add(&io.counters().tx_dropped, 1);
                    send(&io, &socket, remote, &mut batcher).await;
                }
            }
        }
        let now = SimTime::from_nanos(monotonic_ns());
        if batcher.poll(now) == Flush::Now {
            send(&io, &socket, remote, &mut batcher).await;
        }
        let armed = match batcher.deadline() {
            Some(d) => timer.arm_at(d.as_nanos()),
            None => timer.disarm(),
        };
        if let Err(e) = armed {
            io.shared.note_error(format!("batch timer: {e}"));
            break;
        }
    }
    // Flush what is left on the way out.
    send(&io, &socket, remote, &mut batcher).await;
}

async fn send(
    io: &IoSide,
    socket: &tokio::net::UdpSocket,
    remote: SocketAddr,
    batcher: &mut Batcher,
) {
    let frames = u64::from(batcher.pending_frames());
    let Some(packet) = batcher.flush() else {
        return;
    };
    match socket.send_to(packet, remote).await {
        Ok(_) => {
            add(&io.counters().packets_sent, 1);
            add(&io.counters().frames_sent, frames);
        }
        Err(e) => {
            add(&io.counters().io_errors, 1);
            add(&io.counters().tx_dropped, frames);
            io.shared.note_error(format!("send to {remote}: {e}"));
        }
    }
}
