//! Byte links for serial devices (the Robotiq FT 300): the real-time side reads and writes
//! bytes through [`ByteIo`], never blocking.
//!
//! Two implementations:
//! - [`Link`]: a serial port (or a pseudo-terminal it creates) served by a tokio
//!   current-thread runtime on an I/O thread of its own, bridged to the real-time side by two
//!   wait-free SPSC byte rings (`rtrb`). A write from the real-time side wakes the I/O thread
//!   through an eventfd (one non-blocking `write(2)`, skipped while a wake-up is pending), which
//!   writes the bytes to the port at once; received bytes are pushed as soon as they arrive.
//! - [`BytePipe`]: an in-process pair of byte queues, for the simulated clock and tests.
//!
//! Errors of the port after it opened (a USB adapter unplugged, the other end of a pty gone)
//! do not reach the real-time side as errors: the link goes [`LinkState::Down`], the
//! bytes stop, and the device client's own timeout (the FT 300's 160 ms stream watchdog)
//! raises the safety stop. The state and counters are readable at any time.

use std::collections::VecDeque;
use std::io;
use std::ops::ControlFlow;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::thread::JoinHandle;
use std::time::Duration;

use rtrb::{Consumer, Producer, RingBuffer};
use rustix::io::Errno;
use serde::Serialize;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio_serial::{SerialPort, SerialPortBuilderExt, SerialStream};

use crate::can::bridge::TransportError;

/// How often [`Link::flush`] looks whether the I/O thread has taken every queued byte
/// (µs).
pub const TX_POLL_US: u64 = 500;

/// Capacity of each byte ring (bytes): about a second of an FT 300 stream at 19 200 baud.
pub const RING_BYTES: usize = 4096;

/// A non-blocking byte stream as the real-time side sees it.
pub trait ByteIo {
    /// Copies up to `buf.len()` received bytes into `buf`; returns how many (0: none now).
    fn read(&mut self, buf: &mut [u8]) -> usize;
    /// Queues `bytes` for sending; returns how many were taken (fewer when the queue is full;
    /// the rest is the caller's to count or retry).
    fn write(&mut self, bytes: &[u8]) -> usize;
}

/// Where a serial link goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Target {
    /// Open this existing port (e.g. `/dev/ttyUSB0`, or the slave side of another program's
    /// pty) at the given baud rate, 8N1.
    Port {
        /// The device path.
        path: String,
        /// Line rate (baud).
        baud: u32,
    },
    /// Create a pseudo-terminal pair and serve its master side; the other program opens the
    /// slave path ([`Link::pty_path`]).
    Pty,
}

/// The state of a [`Link`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LinkState {
    /// Open and moving bytes.
    Up,
    /// The port failed or closed; no more bytes move.
    Down,
}

/// What a [`Link`] moved, since it opened.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct LinkCounters {
    /// Bytes received from the port.
    pub rx_bytes: u64,
    /// Bytes written to the port.
    pub tx_bytes: u64,
    /// Received bytes lost because the real-time side did not read them in time.
    pub rx_overflow_bytes: u64,
    /// Bytes the real-time side queued while the transmit ring was full (not sent).
    pub tx_overflow_bytes: u64,
    /// Read or write errors of the port.
    pub io_errors: u64,
}

#[derive(Debug, Default)]
struct Shared {
    /// A wake-up of the I/O thread is pending (set by the writer, cleared by the I/O thread).
    wake_pending: AtomicBool,
    down: AtomicBool,
    stop: AtomicBool,
    rx_bytes: AtomicU64,
    tx_bytes: AtomicU64,
    rx_overflow: AtomicU64,
    io_errors: AtomicU64,
    last_error: Mutex<Option<String>>,
}

impl Shared {
    fn fail(&self, what: String) {
        self.io_errors.fetch_add(1, Ordering::Relaxed);
        if let Ok(mut e) = self.last_error.lock() {
            *e = Some(what);
        }
        self.down.store(true, Ordering::Release);
    }
}

/// A serial port (or a pty it made) behind wait-free byte rings and an I/O thread.
pub struct Link {
    name: String,
    pty_path: Option<PathBuf>,
    tx: Producer<u8>,
    rx: Consumer<u8>,
    shared: Arc<Shared>,
    wake: std::os::fd::OwnedFd,
    tx_overflow: u64,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for Link {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Link")
            .field("name", &self.name)
            .field("pty_path", &self.pty_path)
            .field("state", &self.state())
            .finish()
    }
}

impl Link {
    /// Opens `target`. A port that cannot be opened is an error naming it; a pty reports its
    /// slave path through [`Link::pty_path`].
    pub fn open(target: &Target) -> Result<Link, TransportError> {
        let (tx_prod, tx_cons) = RingBuffer::<u8>::new(RING_BYTES);
        let (rx_prod, rx_cons) = RingBuffer::<u8>::new(RING_BYTES);
        let shared = Arc::new(Shared::default());
        let (ready_tx, ready_rx) = mpsc::sync_channel::<Result<Option<PathBuf>, TransportError>>(1);
        let name = match target {
            Target::Port { path, baud } => format!("{path}@{baud}"),
            Target::Pty => "pty".to_string(),
        };
        let thread_shared = Arc::clone(&shared);
        let target = target.clone();
        let (wake, wake_io) =
            crate::can::bridge::eventfd_pair().map_err(TransportError::IoThread)?;
        let thread = std::thread::Builder::new()
            .name(format!("serial-io {name}"))
            .spawn(move || {
                let rt = match tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                {
                    Ok(rt) => rt,
                    Err(e) => {
                        let _ = ready_tx.send(Err(TransportError::IoThread(e)));
                        return;
                    }
                };
                rt.block_on(serve(
                    target,
                    tx_cons,
                    rx_prod,
                    thread_shared,
                    wake_io,
                    ready_tx,
                ));
            })
            .map_err(TransportError::IoThread)?;
        let pty_path = match ready_rx.recv() {
            Ok(Ok(p)) => p,
            Ok(Err(e)) => {
                let _ = thread.join();
                return Err(e);
            }
            Err(_) => {
                let _ = thread.join();
                return Err(TransportError::IoThread(io::Error::other(
                    "the serial I/O thread ended before the port opened",
                )));
            }
        };
        Ok(Link {
            name,
            pty_path,
            tx: tx_prod,
            rx: rx_cons,
            shared,
            wake,
            tx_overflow: 0,
            thread: Some(thread),
        })
    }

    /// The slave path of a pty link (`None` for a port).
    pub fn pty_path(&self) -> Option<&std::path::Path> {
        self.pty_path.as_deref()
    }

    /// The port's name as given (`PATH@BAUD` or `pty`).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Up, or down after an I/O error or hang-up.
    pub fn state(&self) -> LinkState {
        if self.shared.down.load(Ordering::Acquire) {
            LinkState::Down
        } else {
            LinkState::Up
        }
    }

    /// The last I/O error, if any.
    pub fn last_error(&self) -> Option<String> {
        self.shared.last_error.lock().ok().and_then(|e| e.clone())
    }

    /// Byte counters.
    pub fn counters(&self) -> LinkCounters {
        LinkCounters {
            rx_bytes: self.shared.rx_bytes.load(Ordering::Relaxed),
            tx_bytes: self.shared.tx_bytes.load(Ordering::Relaxed),
            rx_overflow_bytes: self.shared.rx_overflow.load(Ordering::Relaxed),
            tx_overflow_bytes: self.tx_overflow,
            io_errors: self.shared.io_errors.load(Ordering::Relaxed),
        }
    }

    /// Waits (up to `timeout`) until every queued byte reached the port, e.g. the FT 300's
    /// stop jam before closing. Not for the real-time thread.
    pub fn flush(&self, timeout: Duration) -> bool {
        let until = std::time::Instant::now() + timeout;
        while self.tx.slots() < RING_BYTES {
            if self.state() == LinkState::Down || std::time::Instant::now() >= until {
                return false;
            }
            std::thread::sleep(Duration::from_micros(TX_POLL_US));
        }
        // One more poll period so the I/O thread's write completes.
        std::thread::sleep(Duration::from_micros(2 * TX_POLL_US));
        true
    }
}

impl ByteIo for Link {
    fn read(&mut self, buf: &mut [u8]) -> usize {
        let n = buf.len().min(self.rx.slots());
        let Ok(chunk) = self.rx.read_chunk(n) else {
            return 0;
        };
        let (a, b) = chunk.as_slices();
        buf[..a.len()].copy_from_slice(a);
        buf[a.len()..a.len() + b.len()].copy_from_slice(b);
        chunk.commit_all();
        n
    }

    fn write(&mut self, bytes: &[u8]) -> usize {
        let mut taken = bytes.len();
        for (i, &b) in bytes.iter().enumerate() {
            if self.tx.push(b).is_err() {
                self.tx_overflow += (bytes.len() - i) as u64;
                taken = i;
                break;
            }
        }
        if taken > 0 && !self.shared.wake_pending.swap(true, Ordering::AcqRel) {
            crate::can::bridge::signal_eventfd(&self.wake);
        }
        taken
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        crate::can::bridge::signal_eventfd(&self.wake);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The I/O thread: opens the target, then moves bytes both ways until stopped or failed.
async fn serve(
    target: Target,
    tx: Consumer<u8>,
    rx: Producer<u8>,
    shared: Arc<Shared>,
    wake: std::os::fd::OwnedFd,
    ready: mpsc::SyncSender<Result<Option<PathBuf>, TransportError>>,
) {
    let wake = match crate::can::bridge::FdSignal::from_fd(wake) {
        Ok(w) => w,
        Err(e) => {
            let _ = ready.send(Err(TransportError::IoThread(e)));
            return;
        }
    };
    // `_slave` keeps a pty's slave side open so the master never sees a hang-up while the
    // other program reopens it.
    let (port, _slave, path) = match open_target(&target) {
        Ok(opened) => opened,
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    if ready.send(Ok(path)).is_err() {
        return;
    }
    let pty = target == Target::Pty;
    pump(port, pty, tx, rx, &shared, &wake).await;
}

/// A port opened 8N1 without flow control, or a new pty: the stream to serve, the pty's
/// slave side to hold open, and its path.
type Opened = (SerialStream, Option<SerialStream>, Option<PathBuf>);

/// Opens `target`; an error names the port.
fn open_target(target: &Target) -> Result<Opened, TransportError> {
    match target {
        Target::Port { path, baud } => tokio_serial::new(path, *baud)
            .data_bits(tokio_serial::DataBits::Eight)
            .parity(tokio_serial::Parity::None)
            .stop_bits(tokio_serial::StopBits::One)
            .flow_control(tokio_serial::FlowControl::None)
            .open_native_async()
            .map(|p| (p, None, None))
            .map_err(|e| TransportError::Serial {
                port: path.clone(),
                baud: *baud,
                source: io::Error::from(e),
            }),
        Target::Pty => {
            let (master, slave) =
                SerialStream::pair().map_err(|e| TransportError::Pty(io::Error::from(e)))?;
            match slave.name() {
                Some(p) => Ok((master, Some(slave), Some(PathBuf::from(p)))),
                None => Err(TransportError::Pty(io::Error::other(
                    "the pseudo-terminal has no slave path",
                ))),
            }
        }
    }
}

/// Moves bytes both ways until the link is stopped (then flushes the port) or fails (then
/// the link is down and the port is left as it is).
async fn pump(
    mut port: SerialStream,
    pty: bool,
    mut tx: Consumer<u8>,
    mut rx: Producer<u8>,
    shared: &Shared,
    wake: &crate::can::bridge::FdSignal,
) {
    let mut rbuf = [0u8; 512];
    let mut wbuf: VecDeque<u8> = VecDeque::with_capacity(RING_BYTES);
    while !shared.stop.load(Ordering::Acquire) {
        let step = tokio::select! {
            r = port.read(&mut rbuf) => on_read(r, &rbuf, pty, &mut rx, shared).await,
            r = wake.wait() => on_wake(r, &mut port, &mut tx, &mut wbuf, shared).await,
        };
        if step.is_break() {
            return;
        }
    }
    let _ = port.flush().await;
}

/// Hands what one read of the port returned to the real-time side.
async fn on_read(
    r: io::Result<usize>,
    rbuf: &[u8],
    pty: bool,
    rx: &mut Producer<u8>,
    shared: &Shared,
) -> ControlFlow<()> {
    match r {
        Ok(0) => {
            // A pty master reads 0 / EIO while no program holds the slave; wait.
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        Ok(n) => {
            shared.rx_bytes.fetch_add(n as u64, Ordering::Relaxed);
            for &b in &rbuf[..n] {
                if rx.push(b).is_err() {
                    shared.rx_overflow.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
        Err(e) if pty && Errno::from_io_error(&e) == Some(Errno::IO) => {
            // The slave side has no opener right now (the host closed it).
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        Err(e) => {
            shared.fail(format!("read: {e}"));
            return ControlFlow::Break(());
        }
    }
    ControlFlow::Continue(())
}

/// After a wake-up: takes what the real-time side queued and writes it to the port.
async fn on_wake(
    r: io::Result<()>,
    port: &mut SerialStream,
    tx: &mut Consumer<u8>,
    wbuf: &mut VecDeque<u8>,
    shared: &Shared,
) -> ControlFlow<()> {
    if r.is_err() {
        shared.fail("wake-up descriptor failed".into());
        return ControlFlow::Break(());
    }
    shared.wake_pending.store(false, Ordering::Release);
    while let Ok(b) = tx.pop() {
        wbuf.push_back(b);
    }
    if !wbuf.is_empty() {
        let (a, _) = wbuf.as_slices();
        let chunk = a.to_vec();
        match port.write_all(&chunk).await {
            Ok(()) => {
                shared
                    .tx_bytes
                    .fetch_add(chunk.len() as u64, Ordering::Relaxed);
                wbuf.drain(..chunk.len());
            }
            Err(e) => {
                shared.fail(format!("write: {e}"));
                return ControlFlow::Break(());
            }
        }
    }
    ControlFlow::Continue(())
}

/// One end of an in-process byte pipe ([`BytePipe::pair`]).
#[derive(Debug, Clone)]
pub struct BytePipe {
    rx: Arc<Mutex<VecDeque<u8>>>,
    tx: Arc<Mutex<VecDeque<u8>>>,
    capacity: usize,
}

impl BytePipe {
    /// Two connected ends, each direction holding up to `capacity` bytes (the rest of a write
    /// is refused, as a full UART FIFO would).
    pub fn pair(capacity: usize) -> (BytePipe, BytePipe) {
        let a = Arc::new(Mutex::new(VecDeque::with_capacity(capacity)));
        let b = Arc::new(Mutex::new(VecDeque::with_capacity(capacity)));
        (
            BytePipe {
                rx: Arc::clone(&a),
                tx: Arc::clone(&b),
                capacity,
            },
            BytePipe {
                rx: b,
                tx: a,
                capacity,
            },
        )
    }
}

impl ByteIo for BytePipe {
    fn read(&mut self, buf: &mut [u8]) -> usize {
        let Ok(mut q) = self.rx.lock() else {
            return 0;
        };
        let n = buf.len().min(q.len());
        for (dst, src) in buf.iter_mut().zip(q.drain(..n)) {
            *dst = src;
        }
        n
    }

    fn write(&mut self, bytes: &[u8]) -> usize {
        let Ok(mut q) = self.tx.lock() else {
            return 0;
        };
        let n = bytes.len().min(self.capacity - q.len());
        q.extend(&bytes[..n]);
        n
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pipe_moves_bytes_both_ways_and_refuses_beyond_capacity() {
        let (mut a, mut b) = BytePipe::pair(4);
        assert_eq!(a.write(b"hello"), 4);
        let mut buf = [0u8; 8];
        assert_eq!(b.read(&mut buf), 4);
        assert_eq!(&buf[..4], b"hell");
        assert_eq!(b.write(b"ok"), 2);
        assert_eq!(a.read(&mut buf), 2);
        assert_eq!(&buf[..2], b"ok");
        assert_eq!(a.read(&mut buf), 0);
    }

    #[test]
    fn a_missing_port_is_an_error_naming_it() {
        let e = Link::open(&Target::Port {
            path: "/dev/hilbench-no-such-port".into(),
            baud: 19_200,
        })
        .unwrap_err();
        assert!(e.to_string().contains("/dev/hilbench-no-such-port"), "{e}");
    }

    #[test]
    fn pty_link_carries_bytes_to_a_port_opened_on_its_slave_path() {
        let mut server = Link::open(&Target::Pty).unwrap();
        let path = server.pty_path().unwrap().to_string_lossy().into_owned();
        let mut client = Link::open(&Target::Port {
            path: path.clone(),
            baud: 19_200,
        })
        .unwrap();
        assert_eq!(client.write(b"\x09\x03\x01\xf4\x00\x01"), 6);
        let mut got = Vec::new();
        let mut buf = [0u8; 64];
        for _ in 0..2000 {
            let n = server.read(&mut buf);
            got.extend_from_slice(&buf[..n]);
            if got.len() >= 6 {
                break;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        assert_eq!(got, b"\x09\x03\x01\xf4\x00\x01", "via {path}");
        assert_eq!(server.write(b"back"), 4);
        let mut back = Vec::new();
        for _ in 0..2000 {
            let n = client.read(&mut buf);
            back.extend_from_slice(&buf[..n]);
            if back.len() >= 4 {
                break;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        assert_eq!(back, b"back");
        assert_eq!(server.state(), LinkState::Up);
        assert!(client.counters().tx_bytes >= 6);
    }
}
