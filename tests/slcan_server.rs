//! The SLCAN TCP server's one-host policy, against raw loopback sockets, this bench's own
//! client and the `hilbench emulate` binary: a second host is refused with the busy line, a
//! host stuck mid-line or idle with the channel closed is dropped and the next one served,
//! hundreds of connections are each answered, and every one of them is counted.
//!
//! Only 127.0.0.1. No timing is asserted: every wait has a generous guard (a 10 s read
//! timeout, a bounded number of attempts) that fails the test when the server keeps a host
//! waiting instead of answering it.

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

use hilbench::CanBus;
use hilbench::can::bridge::IoConfig;
use hilbench::can::bridge::LinkState;
use hilbench::can::bridge::TransportError;
use hilbench::can::slcan;
use hilbench::firmware_sim::CanFrame;
use hilbench::runtime::clock::monotonic_ns;

/// The longest any single wait may take before the test calls the server stuck.
const GUARD: Duration = Duration::from_secs(10);

fn start(config: &slcan::transport::ServerConfig) -> (slcan::transport::Server, SocketAddr) {
    let server =
        slcan::transport::Server::tcp_with(0, false, config, &IoConfig::default(), monotonic_ns())
            .expect("the server listens on 127.0.0.1");
    let addr = match server.endpoint() {
        slcan::transport::Endpoint::Tcp { addr } => *addr,
        other => panic!("a TCP endpoint, got {other:?}"),
    };
    (server, addr)
}

fn connect(addr: SocketAddr) -> TcpStream {
    let s = TcpStream::connect_timeout(&addr, GUARD)
        .unwrap_or_else(|e| panic!("connect to {addr}: {e} (the listener's backlog is full?)"));
    s.set_read_timeout(Some(GUARD)).unwrap();
    s.set_nodelay(true).unwrap();
    s
}

fn stuck(what: &str) -> ! {
    panic!("{what}: nothing within {GUARD:?}: the server keeps this host waiting")
}

/// One SLCAN line from the server, terminator (CR or BEL) included; empty at a close.
fn read_line(s: &mut TcpStream) -> Vec<u8> {
    let mut line = Vec::new();
    let mut b = [0u8; 1];
    loop {
        match s.read(&mut b) {
            Ok(0) => return line,
            Ok(_) => {
                line.push(b[0]);
                if b[0] == b'\r' || b[0] == 0x07 {
                    return line;
                }
            }
            Err(e) if e.kind() == ErrorKind::ConnectionReset => return line,
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                stuck("reading a line")
            }
            Err(e) => panic!("read: {e}"),
        }
    }
}

/// Everything the server sends until it closes the connection.
fn read_to_close(s: &mut TcpStream) -> Vec<u8> {
    let mut all = Vec::new();
    let mut buf = [0u8; 256];
    loop {
        match s.read(&mut buf) {
            Ok(0) => return all,
            Ok(n) => all.extend_from_slice(&buf[..n]),
            Err(e) if e.kind() == ErrorKind::ConnectionReset => return all,
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                stuck("waiting for the close")
            }
            Err(e) => panic!("read: {e}"),
        }
    }
}

/// Sends `cmd` and returns the reply line.
fn ask(s: &mut TcpStream, cmd: &[u8]) -> Vec<u8> {
    s.write_all(cmd).unwrap();
    read_line(s)
}

/// A host that opened the channel and got the answer: it is the one being served.
fn open_host(addr: SocketAddr) -> TcpStream {
    let mut s = connect(addr);
    assert_eq!(ask(&mut s, b"O\r"), b"\r", "the first host is served");
    s
}

/// Waits until `cond` holds; false after [`GUARD`].
fn eventually(mut cond: impl FnMut() -> bool) -> bool {
    let start = Instant::now();
    while start.elapsed() < GUARD {
        if cond() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    false
}

fn counters(server: &slcan::transport::Server) -> slcan::transport::ServerCounters {
    server
        .host_counters()
        .expect("a TCP server counts its hosts")
}

#[test]
fn a_second_host_is_refused_with_the_busy_line_while_one_is_connected() {
    let (mut server, addr) = start(&slcan::transport::ServerConfig::default());
    let mut first = open_host(addr);

    // A raw second host gets the busy line and a close, not silence.
    let mut second = connect(addr);
    assert_eq!(read_to_close(&mut second), slcan::transport::SERVER_BUSY);

    // This bench's client names the refusal.
    let io = IoConfig::default();
    let cfg = slcan::transport::BusConfig::default();
    match slcan::transport::open_tcp("127.0.0.1", addr.port(), &cfg, &io, monotonic_ns()) {
        Err(e @ TransportError::Connect { .. }) => {
            assert!(e.to_string().contains("busy"), "{e}");
        }
        Err(e) => panic!("a busy server is a Connect error, got {e}"),
        Ok(_) => panic!("a second client was served while the first is connected"),
    }

    // The first host was not disturbed.
    assert_eq!(ask(&mut first, b"V\r"), b"V1013\r");
    assert_eq!(
        counters(&server),
        slcan::transport::ServerCounters {
            hosts_served: 1,
            hosts_refused: 2,
            ..slcan::transport::ServerCounters::default()
        }
    );

    // Once the first host is gone the next one is served (a connect that races the first
    // host's close may still be refused; a bounded number of attempts).
    drop(first);
    let mut refused_after = 0;
    let mut host = loop {
        match slcan::transport::open_tcp("127.0.0.1", addr.port(), &cfg, &io, monotonic_ns()) {
            Ok(h) => break h,
            Err(e) if e.to_string().contains("busy") && refused_after < 100 => refused_after += 1,
            Err(e) => panic!("the next client is not served after the first left: {e}"),
        }
    };
    let f = CanFrame::standard(0x181, &[1, 2, 3]).unwrap();
    server.transmit(&f).unwrap();
    let start = Instant::now();
    let got = loop {
        if let Some(r) = host.receive().unwrap() {
            break r.frame;
        }
        assert!(start.elapsed() < GUARD, "the served client gets no frames");
        std::thread::sleep(Duration::from_millis(1));
    };
    assert_eq!(got, f);
    let c = counters(&server);
    assert_eq!(c.hosts_served, 2);
    assert_eq!(c.hosts_refused, 2 + refused_after);
}

#[test]
fn a_host_stuck_in_a_half_line_is_dropped_and_the_next_host_is_served() {
    let config = slcan::transport::ServerConfig {
        line_timeout_ms: 300,
        ..slcan::transport::ServerConfig::default()
    };
    let (mut server, addr) = start(&config);
    // The reproduction from the issue: open the channel, then half a frame line, then hold.
    let mut stuck_host = connect(addr);
    stuck_host.write_all(b"O\rt12").unwrap();
    assert_eq!(read_line(&mut stuck_host), b"\r", "the open is answered");

    // A well-behaved host keeps trying: it is refused while the stuck one holds the adapter
    // and served once the stuck one is dropped. Bounded attempts; without the timeout it
    // would be refused every time.
    let mut refused = 0u64;
    let mut host = loop {
        let mut h = connect(addr);
        h.write_all(b"O\r").unwrap();
        match read_line(&mut h).as_slice() {
            b"\r" => break h,
            [0x07] => {
                let rest = read_to_close(&mut h);
                assert_eq!(
                    rest,
                    slcan::transport::SERVER_BUSY[1..],
                    "the busy line, then a close"
                );
                refused += 1;
                assert!(refused < 1000, "the stuck host is never dropped");
                std::thread::sleep(Duration::from_millis(5));
            }
            other => panic!("neither served nor refused: {other:?}"),
        }
    };
    // The stuck host was disconnected, with nothing more said.
    assert_eq!(read_to_close(&mut stuck_host), b"");
    assert_eq!(
        counters(&server),
        slcan::transport::ServerCounters {
            hosts_served: 2,
            hosts_refused: refused,
            line_timeouts: 1,
            ..slcan::transport::ServerCounters::default()
        }
    );
    let why = server.bus().status().last_error.unwrap_or_default();
    assert!(why.contains("line_timeout_ms"), "{why}");

    // The new host's frames reach the device.
    assert_eq!(ask(&mut host, b"t1232AABB\r"), b"z\r");
    let start = Instant::now();
    let got = loop {
        if let Some(r) = server.receive().unwrap() {
            break r.frame;
        }
        assert!(start.elapsed() < GUARD, "the device gets nothing");
        std::thread::sleep(Duration::from_millis(1));
    };
    assert_eq!(got, CanFrame::standard(0x123, &[0xAA, 0xBB]).unwrap());
}

#[test]
fn three_hundred_connect_close_cycles_are_each_answered_and_counted() {
    let (mut server, addr) = start(&slcan::transport::ServerConfig::default());
    let mut holder = open_host(addr);

    // Hosts that wait for an answer get the busy line and a close, every one.
    for i in 0..300 {
        let mut s = connect(addr);
        assert_eq!(
            read_to_close(&mut s),
            slcan::transport::SERVER_BUSY,
            "cycle {i}"
        );
    }
    // Hosts that connect and hang up at once: the backlog must not fill with them.
    for _ in 0..300 {
        drop(connect(addr));
    }
    let mut s = connect(addr);
    assert_eq!(
        read_to_close(&mut s),
        slcan::transport::SERVER_BUSY,
        "after 600 refusals"
    );
    assert!(
        eventually(|| counters(&server).hosts_refused == 601),
        "{:?}",
        counters(&server)
    );
    assert_eq!(
        ask(&mut holder, b"V\r"),
        b"V1013\r",
        "the holder is still served"
    );
    drop(holder);

    // With the adapter free, each of 300 hosts in turn is served (or, racing the previous
    // host's close, refused) and hangs up.
    let (mut served, mut refused) = (0u64, 0u64);
    for i in 0..300 {
        let mut s = connect(addr);
        match ask(&mut s, b"V\r").as_slice() {
            b"V1013\r" => served += 1,
            [0x07] => {
                assert_eq!(
                    read_to_close(&mut s),
                    slcan::transport::SERVER_BUSY[1..],
                    "cycle {i}"
                );
                refused += 1;
            }
            other => panic!("cycle {i}: neither served nor refused: {other:?}"),
        }
    }
    assert!(served > 0, "a free adapter served nobody");
    let want = slcan::transport::ServerCounters {
        hosts_served: 1 + served,
        hosts_refused: 601 + refused,
        ..slcan::transport::ServerCounters::default()
    };
    assert!(eventually(|| counters(&server) == want), "{want:?}");
    assert_eq!(server.bus().status().counters.connections, 1 + served);
}

#[test]
fn an_idle_host_with_the_channel_closed_is_dropped_but_a_quiet_open_one_is_not() {
    let config = slcan::transport::ServerConfig {
        idle_timeout_ms: 200,
        ..slcan::transport::ServerConfig::default()
    };
    let (mut server, addr) = start(&config);
    // Connected, never says anything: dropped.
    let mut idle = connect(addr);
    assert_eq!(read_to_close(&mut idle), b"");
    assert_eq!(counters(&server).idle_timeouts, 1);
    let why = server.bus().status().last_error.unwrap_or_default();
    assert!(why.contains("idle_timeout_ms"), "{why}");

    // A listen-only viewer: opens the channel, then only reads, for several idle timeouts.
    assert!(eventually(
        || server.bus().status().state == LinkState::Listening
    ));
    let mut viewer = open_host(addr);
    for i in 0..20u8 {
        let f = CanFrame::standard(0x180, &[i]).unwrap();
        server.transmit(&f).unwrap();
        let want = format!("t1801{i:02X}\r");
        assert_eq!(read_line(&mut viewer), want.as_bytes(), "frame {i}");
        std::thread::sleep(Duration::from_millis(30));
    }
    assert_eq!(
        ask(&mut viewer, b"V\r"),
        b"V1013\r",
        "the viewer is still served"
    );
    let c = counters(&server);
    assert_eq!(c.idle_timeouts, 1, "{c:?}");
    assert_eq!(c.hosts_served, 2, "{c:?}");
}

#[test]
fn a_new_host_finds_the_adapter_reset_and_no_stale_frames() {
    let (mut server, addr) = start(&slcan::transport::ServerConfig::default());
    let mut first = connect(addr);
    for cmd in [&b"S4\r"[..], b"Z1\r", b"O\r"] {
        assert_eq!(ask(&mut first, cmd), b"\r", "{cmd:?}");
    }
    drop(first);
    assert!(eventually(
        || server.bus().status().state == LinkState::Listening
    ));
    // Frames the device sends while nobody holds the adapter go nowhere.
    for id in 0x200..0x205 {
        server
            .transmit(&CanFrame::standard(id, &[0xEE]).unwrap())
            .unwrap();
    }
    assert!(eventually(|| server.bus().status().counters.tx_dropped >= 5));

    let mut second = connect(addr);
    // Closed, as a re-plugged adapter: a send is refused until the host opens the channel.
    assert_eq!(ask(&mut second, b"t1230\r"), [0x07]);
    assert_eq!(ask(&mut second, b"O\r"), b"\r");
    server
        .transmit(&CanFrame::standard(0x555, &[]).unwrap())
        .unwrap();
    // The first frame the new host sees is the new one, without the old host's timestamps.
    assert_eq!(read_line(&mut second), b"t5550\r");
}

#[test]
fn a_host_that_hangs_up_with_replies_unread_is_no_io_error() {
    let (mut server, addr) = start(&slcan::transport::ServerConfig::default());
    for round in 0..5u64 {
        let mut host = open_host(addr);
        // Device frames the host never reads, then its `C`, then it closes: its kernel
        // answers what arrives after the close with a reset.
        for id in 0x300..0x310 {
            server
                .transmit(&CanFrame::standard(id, &[0x11; 8]).unwrap())
                .unwrap();
        }
        assert!(eventually(
            || server.bus().status().counters.frames_sent >= 16 * (round + 1)
        ));
        host.write_all(b"C\r").unwrap();
        drop(host);
        assert!(eventually(
            || server.bus().status().state == LinkState::Listening
        ));
    }
    let s = server.bus().status();
    assert_eq!(s.counters.io_errors, 0, "{:?}", s.last_error);
    assert_eq!(counters(&server).hosts_served, 5);
}
