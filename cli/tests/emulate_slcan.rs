//! `hilbench emulate --can slcan-tcp:...` as a user runs it: one stuck host, one refused, and
//! the end-of-run summary counts them (the server's policy itself is tested in the library's
//! `tests/slcan_server.rs`).
#![allow(unused_imports)]

use hilbench::CanBus;
use hilbench::can::bridge::IoConfig;
use hilbench::can::bridge::LinkState;
use hilbench::can::bridge::TransportError;
use hilbench::can::slcan;
use hilbench::firmware_sim::CanFrame;
use hilbench::runtime::clock::monotonic_ns;
use std::io::{BufRead, BufReader, ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The longest any single wait may take before the test calls the server stuck.
const GUARD: Duration = Duration::from_secs(10);

fn connect(addr: SocketAddr) -> TcpStream {
    let s = TcpStream::connect_timeout(&addr, GUARD)
        .unwrap_or_else(|e| panic!("connect to {addr}: {e} (the listener's backlog is full?)"));
    s.set_read_timeout(Some(GUARD)).unwrap();
    s.set_nodelay(true).unwrap();
    s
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

#[test]
fn emulate_prints_the_slcan_host_counters() {
    // The command line wants a real port: take a free one from the kernel.
    let free = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let spec = format!("slcan-tcp:{}", free.local_addr().unwrap());
    drop(free);
    let mut child = Command::new(env!("CARGO_BIN_EXE_hilbench"))
        .args([
            "emulate",
            "--can",
            &spec,
            "--duration",
            "6",
            "--slcan-line-timeout-ms",
            "2000",
            "--cpu",
            "any",
            "--priority",
            "0",
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("hilbench emulate starts");
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    let stdout = child.stdout.take().unwrap();
    let reader = std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let mut lines = Vec::new();
    let port: u16 = loop {
        let line = rx.recv_timeout(GUARD).unwrap_or_else(|_| {
            let _ = child.kill();
            panic!("no endpoint line from emulate: {lines:?}")
        });
        let port = line
            .split("--can slcan-tcp:127.0.0.1:")
            .nth(1)
            .and_then(|rest| rest.trim_end_matches(')').parse().ok());
        lines.push(line);
        if let Some(p) = port {
            break p;
        }
    };
    let addr = SocketAddr::from(([127, 0, 0, 1], port));
    let mut stuck_host = connect(addr);
    stuck_host.write_all(b"O\rt12").unwrap();
    assert_eq!(read_line(&mut stuck_host), b"\r");
    let mut second = connect(addr);
    assert_eq!(read_to_close(&mut second), slcan::transport::SERVER_BUSY);
    // Dropped after the line timeout; the emulator ends by its duration.
    read_to_close(&mut stuck_host);
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > Duration::from_secs(30) {
            let _ = child.kill();
            panic!("emulate did not end after its duration");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    reader.join().unwrap();
    lines.extend(rx.try_iter());
    let summary = lines
        .iter()
        .find(|l| l.contains("SLCAN hosts:"))
        .unwrap_or_else(|| panic!("no SLCAN hosts line in {lines:#?}"));
    assert!(
        summary.contains("1 served, 1 refused (busy), disconnected 0 idle, 1 mid-line"),
        "{summary}"
    );
}

fn stuck(what: &str) -> ! {
    panic!("{what}: nothing within {GUARD:?}: the server keeps this host waiting")
}
