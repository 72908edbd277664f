//! The real bus backends that run on any Linux kernel: SLCAN over a pseudo-terminal and over
//! TCP loopback (client against server), cannelloni over loopback UDP, and their failure
//! modes. SocketCAN needs a kernel with CAN and lives in `tests/vcan.rs`.
//!
//! The transport latency report is an ignored test:
//!
//! ```text
//! cargo test --test transport -- --ignored --nocapture transport_latency
//! ```

use std::io::{Read, Write};
use std::net::{TcpListener, UdpSocket};
use std::time::{Duration, Instant};

use hilbench::BusError;
use hilbench::BusSpec;
use hilbench::CanBus;
use hilbench::Received;
use hilbench::can::bridge::IoConfig;
use hilbench::can::bridge::LinkState;
use hilbench::can::bridge::RingBus;
use hilbench::can::bridge::TransportError;
use hilbench::can::bridge::TxWake;
use hilbench::can::cannelloni;
use hilbench::can::serial;
use hilbench::can::serial::ByteIo;
use hilbench::can::slcan;
use hilbench::can::spec::BusOptions;
use hilbench::firmware_sim::util::frame::CanFrame;
use hilbench::open_bus;
use hilbench::runtime::clock::monotonic_ns;

const WAIT: Duration = Duration::from_secs(5);

fn frame(id: u16, data: &[u8]) -> CanFrame {
    CanFrame::standard(id, data).unwrap()
}

/// Spins (yielding) until `bus` delivers a frame or `WAIT` passes.
fn next<B: CanBus>(bus: &mut B) -> Option<Received> {
    let start = Instant::now();
    loop {
        if let Some(r) = bus.receive().expect("receive") {
            return Some(r);
        }
        if start.elapsed() > WAIT {
            return None;
        }
        std::thread::yield_now();
    }
}

/// Waits until `cond` holds or `WAIT` passes.
fn eventually(mut cond: impl FnMut() -> bool) -> bool {
    let start = Instant::now();
    while start.elapsed() < WAIT {
        if cond() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    false
}

/// Sends frames each way between a host-side and a device-side bus and checks they arrive
/// intact, in order, stamped no later than their arrival was observed.
fn exchange<H: CanBus, D: CanBus>(host: &mut H, device: &mut D, origin_ns: u64) {
    for i in 0..20u8 {
        let f = frame(0x100 + u16::from(i % 16), &[i, 0xA5, 0x5A, i]);
        host.transmit(&f).unwrap();
        let r = next(device).expect("device receives the host's frame");
        assert_eq!(r.frame, f);
        assert!(r.timestamp.as_nanos() <= monotonic_ns() - origin_ns);

        let g = frame(0x180 + u16::from(i % 16), &[0xFF - i; 8]);
        device.transmit(&g).unwrap();
        let r = next(host).expect("host receives the device's frame");
        assert_eq!(r.frame, g);
        assert!(r.timestamp.as_nanos() <= monotonic_ns() - origin_ns);
    }
    let remote = CanFrame::new_remote(
        hilbench::firmware_sim::util::frame::StandardId::new(0x1A0).unwrap(),
        4,
    )
    .unwrap();
    host.transmit(&remote).unwrap();
    assert_eq!(next(device).map(|r| r.frame), Some(remote));
}

fn fast_open() -> slcan::transport::BusConfig {
    slcan::transport::BusConfig {
        open_timeout_ms: 2000,
        ..slcan::transport::BusConfig::default()
    }
}

#[test]
fn slcan_frames_flow_both_ways_over_a_pty() {
    let origin = monotonic_ns();
    let mut server = slcan::transport::Server::pty(
        &slcan::AdapterConfig::default(),
        &IoConfig::default(),
        origin,
    )
    .expect("pty server");
    let path = server.pty_path().unwrap().to_str().unwrap().to_owned();
    let mut host =
        slcan::transport::open_serial(&path, 115_200, &fast_open(), &IoConfig::default(), origin)
            .expect("client opens the pty");
    assert_eq!(host.status().state, LinkState::Up);
    exchange(&mut host, &mut server, origin);
    let s = server.bus().status();
    assert_eq!(s.counters.frames_received, 21);
    assert_eq!(s.counters.frames_sent, 20);
    assert_eq!(s.counters.bel_replies, 0);
    let h = host.status();
    assert_eq!(h.counters.frames_received, 20);
    assert_eq!(h.counters.frames_sent, 21);
    assert_eq!(h.counters.garbage_bytes, 0);
    assert_eq!(h.counters.bad_lines, 0);
}

#[test]
fn slcan_frames_flow_both_ways_over_tcp_loopback() {
    let origin = monotonic_ns();
    for tx_wake in [TxWake::Notify, TxWake::Poll] {
        let io = IoConfig {
            tx_wake,
            ..IoConfig::default()
        };
        let mut server =
            slcan::transport::Server::tcp(0, false, &slcan::AdapterConfig::default(), &io, origin)
                .unwrap();
        let spec: BusSpec = server.endpoint().client_spec().parse().unwrap();
        assert!(spec.to_string().starts_with("slcan-tcp:127.0.0.1:"));
        let options = BusOptions {
            io,
            slcan: fast_open(),
            ..BusOptions::default()
        };
        let mut host = open_bus(&spec, &options, origin).expect("client connects");
        exchange(&mut host, &mut server, origin);
        assert_eq!(server.bus().status().counters.connections, 1);
        assert_eq!(host.status().counters.frames_received, 20);
    }
}

#[test]
fn a_second_tcp_host_gets_a_fresh_adapter() {
    let origin = monotonic_ns();
    let io = IoConfig::default();
    let mut server =
        slcan::transport::Server::tcp(0, false, &slcan::AdapterConfig::default(), &io, origin)
            .unwrap();
    let addr = match server.endpoint() {
        hilbench::can::slcan::transport::Endpoint::Tcp { addr } => *addr,
        other => panic!("{other:?}"),
    };
    {
        let mut first =
            slcan::transport::open_tcp("127.0.0.1", addr.port(), &fast_open(), &io, origin)
                .unwrap();
        exchange(&mut first, &mut server, origin);
    }
    // The first host is gone; a second one opens the channel again and traffic flows.
    let mut second =
        slcan::transport::open_tcp("127.0.0.1", addr.port(), &fast_open(), &io, origin).unwrap();
    exchange(&mut second, &mut server, origin);
    assert!(eventually(
        || server.bus().status().counters.connections == 2
    ));
}

#[test]
fn garbage_bytes_from_a_host_are_counted_by_the_server() {
    let origin = monotonic_ns();
    let mut server = slcan::transport::Server::pty(
        &slcan::AdapterConfig::default(),
        &IoConfig::default(),
        origin,
    )
    .unwrap();
    let path = server.pty_path().unwrap().to_owned();
    let mut tty = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(&path)
        .unwrap();
    // Raw mode was set by the server's pair; write garbage, a bad frame, then a valid open
    // and frame.
    tty.write_all(b"\n\0\0\nxyz\rO\rt12\rt1012AABB\r").unwrap();
    let r = next(&mut server).expect("the valid frame still gets through");
    assert_eq!(r.frame, frame(0x101, &[0xAA, 0xBB]));
    let s = server.bus().status();
    assert!(s.counters.garbage_bytes >= 4, "{s:?}");
    assert!(s.counters.bad_lines >= 1, "{s:?}");
    assert!(s.counters.bel_replies >= 2, "{s:?}");
}

/// A scripted adapter on a pty pair: answers every command with CR, then sends `tail` once
/// the host opened the channel. Returns the slave path.
fn scripted_adapter(tail: &'static [u8]) -> String {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        use tokio_serial::SerialPort;
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(async move {
            let (mut master, slave) = tokio_serial::SerialStream::pair().unwrap();
            tx.send(slave.name().unwrap()).unwrap();
            let mut buf = [0u8; 256];
            let mut sent_tail = false;
            loop {
                let Ok(n) =
                    tokio::time::timeout(WAIT, AsyncReadExt::read(&mut master, &mut buf)).await
                else {
                    return;
                };
                let Ok(n) = n else { return };
                for &b in &buf[..n] {
                    if b == b'\r' && AsyncWriteExt::write_all(&mut master, b"\r").await.is_err() {
                        return;
                    }
                    if b == b'O' && !sent_tail {
                        sent_tail = true;
                    }
                }
                if sent_tail && AsyncWriteExt::write_all(&mut master, tail).await.is_err() {
                    return;
                }
                if sent_tail {
                    // Keep the pty open until the test is done with it.
                    tokio::time::sleep(WAIT).await;
                    drop(slave);
                    return;
                }
            }
        });
    });
    rx.recv().unwrap()
}

#[test]
fn garbage_bytes_on_the_serial_line_are_counted_by_the_client() {
    let origin = monotonic_ns();
    let path = scripted_adapter(b"\n\0\0noise\r\x7f\x7f\rt1813112233\r");
    let mut host =
        slcan::transport::open_serial(&path, 115_200, &fast_open(), &IoConfig::default(), origin)
            .unwrap();
    let r = next(&mut host).expect("the valid frame still gets through");
    assert_eq!(r.frame, frame(0x181, &[0x11, 0x22, 0x33]));
    let s = host.status();
    assert!(s.counters.garbage_bytes >= 3, "{s:?}");
    assert!(s.counters.bad_lines >= 2, "{s:?}");
    assert_eq!(s.counters.frames_received, 1);
}

#[test]
fn a_missing_serial_port_is_a_clear_error_naming_it() {
    let port = "/dev/ttyACM-hilbench-missing";
    let e = slcan::transport::open_serial(port, 115_200, &fast_open(), &IoConfig::default(), 0)
        .expect_err("no such port");
    assert!(matches!(e, TransportError::Serial { .. }), "{e:?}");
    let msg = e.to_string();
    assert!(msg.contains(port), "{msg}");
    assert!(msg.contains("plugged in"), "{msg}");
    let spec: BusSpec = format!("slcan:{port}@921600").parse().unwrap();
    let e = open_bus(&spec, &BusOptions::default(), 0).expect_err("no such port");
    assert!(e.to_string().contains("921600 baud"), "{e}");
}

#[test]
fn a_refused_tcp_connection_names_the_address() {
    // Bind then drop a listener: its port is (almost certainly) closed now.
    let port = TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let e = slcan::transport::open_tcp("127.0.0.1", port, &fast_open(), &IoConfig::default(), 0)
        .expect_err("nothing listens");
    let msg = e.to_string();
    assert!(msg.contains(&format!("127.0.0.1:{port}")), "{msg}");
}

#[test]
fn an_adapter_that_never_answers_times_out_with_a_hint() {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let silent = std::thread::spawn(move || {
        let (mut s, _) = listener.accept().unwrap();
        let mut buf = [0u8; 64];
        // Read the open sequence, answer nothing, hold the connection a while.
        let _ = s.set_read_timeout(Some(Duration::from_millis(500)));
        let _ = s.read(&mut buf);
        std::thread::sleep(Duration::from_millis(300));
    });
    let cfg = slcan::transport::BusConfig {
        open_timeout_ms: 100,
        ..slcan::transport::BusConfig::default()
    };
    let e = slcan::transport::open_tcp("127.0.0.1", port, &cfg, &IoConfig::default(), 0)
        .expect_err("no answer");
    assert!(
        matches!(
            e,
            TransportError::OpenTimeout {
                timeout_ms: 100,
                ..
            }
        ),
        "{e:?}"
    );
    assert!(e.to_string().contains("line rate"), "{e}");
    silent.join().unwrap();
}

#[test]
fn an_adapter_that_goes_away_mid_run_turns_into_a_not_connected_error() {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let (hang_up_tx, hang_up_rx) = std::sync::mpsc::channel::<()>();
    let adapter = std::thread::spawn(move || {
        let (mut s, _) = listener.accept().unwrap();
        let mut buf = [0u8; 64];
        let mut seen = Vec::new();
        // Answer CR to every command until the open, then send one frame.
        while !seen.windows(2).any(|w| w == b"O\r") {
            let n = s.read(&mut buf).unwrap();
            seen.extend_from_slice(&buf[..n]);
            for _ in buf[..n].iter().filter(|&&b| b == b'\r') {
                s.write_all(b"\r").unwrap();
            }
        }
        s.write_all(b"t1810\r").unwrap();
        hang_up_rx.recv().unwrap();
        // Dropping the stream is the unplug.
    });
    let mut host =
        slcan::transport::open_tcp("127.0.0.1", port, &fast_open(), &IoConfig::default(), 0)
            .unwrap();
    assert_eq!(next(&mut host).map(|r| r.frame), Some(frame(0x181, &[])));
    hang_up_tx.send(()).unwrap();
    adapter.join().unwrap();
    assert!(eventually(|| host.status().state == LinkState::Down));
    match host.receive() {
        Err(BusError::Io(e)) => assert_eq!(e.kind(), std::io::ErrorKind::NotConnected),
        other => panic!("{other:?}"),
    }
    assert!(matches!(
        host.transmit(&frame(0x101, &[])),
        Err(BusError::Io(_))
    ));
    let s = host.status();
    assert!(
        s.last_error.as_deref().unwrap_or("").contains("closed"),
        "{s:?}"
    );
}

/// Two free UDP ports on loopback (bound and released; fine for tests).
fn free_udp_ports() -> (u16, u16) {
    let a = UdpSocket::bind("127.0.0.1:0").unwrap();
    let b = UdpSocket::bind("127.0.0.1:0").unwrap();
    (
        a.local_addr().unwrap().port(),
        b.local_addr().unwrap().port(),
    )
}

fn cannelloni_pair(config: &cannelloni::transport::BusConfig, origin: u64) -> (RingBus, RingBus) {
    let (pa, pb) = free_udp_ports();
    let io = IoConfig::default();
    let (a, _) = cannelloni::transport::open(pa, "127.0.0.1", pb, config, &io, origin).unwrap();
    let (b, _) = cannelloni::transport::open(pb, "127.0.0.1", pa, config, &io, origin).unwrap();
    (a, b)
}

#[test]
fn cannelloni_endpoints_exchange_frames_over_loopback_udp() {
    let origin = monotonic_ns();
    let (mut a, mut b) = cannelloni_pair(&cannelloni::transport::BusConfig::default(), origin);
    exchange(&mut a, &mut b, origin);
    // The sender's I/O thread counts a packet after `send` returns, which can be after the
    // receiver already delivered it: let the counters settle.
    assert!(eventually(|| a.status().counters.frames_sent == 21
        && a.status().counters.packets_sent
            == b.status().counters.packets_received));
    let (sa, sb) = (a.status(), b.status());
    assert_eq!(sa.counters.frames_sent, 21);
    assert_eq!(sb.counters.frames_received, 21);
    assert_eq!(sa.counters.frames_received, 20);
    assert!(sa.counters.packets_sent >= 1 && sa.counters.packets_sent <= 21);
    assert_eq!(sb.counters.packets_received, sa.counters.packets_sent);
    assert_eq!(sb.counters.seq_gaps, 0);
    assert_eq!(sb.counters.bad_packets + sb.counters.foreign_packets, 0);
}

#[test]
fn cannelloni_batches_a_burst_into_few_packets() {
    let origin = monotonic_ns();
    let cfg = cannelloni::transport::BusConfig {
        batch: hilbench::can::cannelloni::Config {
            flush_timeout_us: 20_000,
            ..hilbench::can::cannelloni::Config::default()
        },
        ..cannelloni::transport::BusConfig::default()
    };
    let (mut a, mut b) = cannelloni_pair(&cfg, origin);
    for i in 0..50u16 {
        a.transmit(&frame(0x100 + (i % 16), &i.to_be_bytes()))
            .unwrap();
    }
    for i in 0..50u16 {
        let r = next(&mut b).expect("frame");
        assert_eq!(r.frame, frame(0x100 + (i % 16), &i.to_be_bytes()));
    }
    // 50 frames pushed well within the 20 ms window go out in a handful of datagrams.
    assert!(a.status().counters.packets_sent < 10, "{:?}", a.status());
}

#[test]
fn a_truncated_cannelloni_packet_is_counted_not_fatal() {
    let origin = monotonic_ns();
    let peer = UdpSocket::bind("127.0.0.1:0").unwrap();
    let peer_port = peer.local_addr().unwrap().port();
    let (mut bus, local) = cannelloni::transport::open(
        0,
        "127.0.0.1",
        peer_port,
        &cannelloni::transport::BusConfig::default(),
        &IoConfig::default(),
        origin,
    )
    .unwrap();
    // count 1, frame 0x123 with 3 data bytes announced, only one present.
    peer.send_to(&[2, 0, 0, 0, 1, 0, 0, 1, 0x23, 3, 0x11], local)
        .unwrap();
    // A short header, a wrong version.
    peer.send_to(&[2, 0], local).unwrap();
    peer.send_to(&[9, 0, 1, 0, 0], local).unwrap();
    // Then a good one: seq 3, 0x181 [01 02].
    peer.send_to(&[2, 0, 3, 0, 1, 0, 0, 1, 0x81, 2, 1, 2], local)
        .unwrap();
    let r = next(&mut bus).expect("the good packet's frame");
    assert_eq!(r.frame, frame(0x181, &[1, 2]));
    assert!(eventually(|| bus.status().counters.bad_packets == 3));
    let s = bus.status();
    assert_eq!(s.counters.packets_received, 4);
    assert_eq!(s.counters.frames_received, 1);
    assert_eq!(s.state, LinkState::Up);
    // And the link still sends.
    bus.transmit(&frame(0x101, &[7])).unwrap();
    peer.set_read_timeout(Some(WAIT)).unwrap();
    let mut buf = [0u8; 64];
    let (n, _) = peer.recv_from(&mut buf).unwrap();
    assert_eq!(&buf[..n], &[2, 0, 0, 0, 1, 0, 0, 1, 0x01, 1, 7]);
}

#[test]
fn cannelloni_drops_datagrams_from_other_addresses() {
    let origin = monotonic_ns();
    let peer = UdpSocket::bind("127.0.0.1:0").unwrap();
    let peer_port = peer.local_addr().unwrap().port();
    // 127.0.0.2 is loopback too on Linux, but not the peer's address.
    let stranger = UdpSocket::bind("127.0.0.2:0").unwrap();
    let (mut bus, local) = cannelloni::transport::open(
        0,
        "127.0.0.1",
        peer_port,
        &cannelloni::transport::BusConfig::default(),
        &IoConfig::default(),
        origin,
    )
    .unwrap();
    let packet = [2, 0, 0, 0, 1, 0, 0, 1, 0x81, 1, 0xEE];
    stranger.send_to(&packet, local).unwrap();
    assert!(eventually(|| bus.status().counters.foreign_packets == 1));
    assert_eq!(bus.receive().unwrap(), None);
    // Another port on the peer's address passes (cannelloni compares addresses only).
    let peer2 = UdpSocket::bind("127.0.0.1:0").unwrap();
    peer2.send_to(&packet, local).unwrap();
    assert_eq!(next(&mut bus).map(|r| r.frame), Some(frame(0x181, &[0xEE])));
}

#[test]
fn cannelloni_refuses_a_remote_peer_unless_allowed() {
    let e = cannelloni::transport::open(
        0,
        "192.0.2.1",
        20000,
        &cannelloni::transport::BusConfig::default(),
        &IoConfig::default(),
        0,
    )
    .expect_err("not loopback");
    assert!(
        matches!(
            e,
            TransportError::InvalidConfig {
                field: "allow_remote",
                ..
            }
        ),
        "{e:?}"
    );
    let e = cannelloni::transport::open(
        0,
        "no-such-host.invalid",
        20000,
        &cannelloni::transport::BusConfig::default(),
        &IoConfig::default(),
        0,
    )
    .expect_err("does not resolve");
    assert!(e.to_string().contains("no-such-host.invalid"), "{e}");
}

#[test]
fn virtual_is_not_a_backend() {
    let e = open_bus(&BusSpec::Virtual, &BusOptions::default(), 0).expect_err("virtual");
    assert!(matches!(e, TransportError::NotABackend));
}

// ------------------------------------------------------------------------------------------
// Latency report
// ------------------------------------------------------------------------------------------

fn percentile(sorted: &[u64], p: f64) -> u64 {
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// Round trips host -> device -> host of `n` frames, in microseconds (sorted).
fn round_trips<H: CanBus, D: CanBus>(host: &mut H, device: &mut D, n: usize) -> Vec<u64> {
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let f = frame(0x100 + (i % 16) as u16, &(i as u32).to_le_bytes());
        let t0 = monotonic_ns();
        host.transmit(&f).unwrap();
        let r = next(device).expect("device side");
        device.transmit(&r.frame).unwrap();
        let back = next(host).expect("host side");
        let t1 = monotonic_ns();
        assert_eq!(back.frame, f);
        out.push((t1 - t0) / 1_000);
    }
    out.sort_unstable();
    out
}

fn report(name: &str, rt: &[u64]) {
    println!(
        "{name:<44} n={:<5} median {:>6} us  p99 {:>6} us  max {:>6} us",
        rt.len(),
        percentile(rt, 0.5),
        percentile(rt, 0.99),
        rt[rt.len() - 1]
    );
}

#[test]
#[ignore = "reports transport latency; run with --ignored --nocapture"]
fn transport_latency() {
    let n: usize = std::env::var("HILBENCH_LATENCY_FRAMES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2000);
    let origin = monotonic_ns();
    println!("frame round trip host -> device -> host through the backend pair ({n} frames)");
    for tx_wake in [TxWake::Notify, TxWake::Poll] {
        let io = IoConfig {
            tx_wake,
            ..IoConfig::default()
        };
        let tag = match tx_wake {
            TxWake::Notify => "notify",
            TxWake::Poll => "poll 200us",
        };
        {
            let mut server =
                slcan::transport::Server::pty(&slcan::AdapterConfig::default(), &io, origin)
                    .unwrap();
            let path = server.pty_path().unwrap().to_str().unwrap().to_owned();
            let mut host =
                slcan::transport::open_serial(&path, 115_200, &fast_open(), &io, origin).unwrap();
            report(
                &format!("slcan pty ({tag})"),
                &round_trips(&mut host, &mut server, n),
            );
        }
        {
            let mut server = slcan::transport::Server::tcp(
                0,
                false,
                &slcan::AdapterConfig::default(),
                &io,
                origin,
            )
            .unwrap();
            let spec: BusSpec = server.endpoint().client_spec().parse().unwrap();
            let opts = BusOptions {
                io,
                ..BusOptions::default()
            };
            let mut host = open_bus(&spec, &opts, origin).unwrap();
            report(
                &format!("slcan-tcp loopback ({tag})"),
                &round_trips(&mut host, &mut server, n),
            );
        }
        for flush_timeout_us in [0u32, 200, 1000] {
            let cfg = cannelloni::transport::BusConfig {
                batch: hilbench::can::cannelloni::Config {
                    flush_timeout_us,
                    ..hilbench::can::cannelloni::Config::default()
                },
                ..cannelloni::transport::BusConfig::default()
            };
            let (pa, pb) = free_udp_ports();
            let (mut a, _) =
                cannelloni::transport::open(pa, "127.0.0.1", pb, &cfg, &io, origin).unwrap();
            let (mut b, _) =
                cannelloni::transport::open(pb, "127.0.0.1", pa, &cfg, &io, origin).unwrap();
            report(
                &format!("cannelloni udp, batch {flush_timeout_us} us ({tag})"),
                &round_trips(&mut a, &mut b, n),
            );
        }
    }
    // The FT 300's serial link: one 16-byte stream frame there and back over a pty.
    let mut device = serial::Link::open(&serial::Target::Pty).unwrap();
    let path = device.pty_path().unwrap().to_string_lossy().into_owned();
    let mut host = serial::Link::open(&serial::Target::Port {
        path,
        baud: hilbench::session::split::FT300_BAUD,
    })
    .unwrap();
    let mut rt = Vec::with_capacity(n);
    let mut buf = [0u8; 64];
    // Spin (with yields) rather than sleep between polls, so the figure is the link's.
    let read_exact = |link: &mut serial::Link, buf: &mut [u8], len: usize| {
        let (mut got, start) = (0, Instant::now());
        while got < len {
            got += link.read(&mut buf[got..len]);
            assert!(start.elapsed() < WAIT, "serial bytes lost");
            std::thread::yield_now();
        }
    };
    for i in 0..n {
        let frame = [i as u8; 16];
        let t0 = monotonic_ns();
        assert_eq!(host.write(&frame), 16);
        read_exact(&mut device, &mut buf, 16);
        assert_eq!(device.write(&buf[..16]), 16);
        read_exact(&mut host, &mut buf, 16);
        rt.push((monotonic_ns() - t0) / 1_000);
        assert_eq!(buf[..16], frame);
    }
    rt.sort_unstable();
    report("ft300 serial pty, 16-byte frame", &rt);
}
