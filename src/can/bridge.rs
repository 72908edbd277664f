//! The bridge between the real-time thread and the I/O thread of a real bus backend.
//!
//! ```text
//!  real-time thread                        I/O thread (tokio, current-thread runtime)
//!  ----------------                        ------------------------------------------
//!  RingBus::transmit --push--> [tx ring] --pop--> codec --> serial port / TCP / UDP
//!  RingBus::receive  <--pop--- [rx ring] <-push-- codec <-- (stamped with CLOCK_MONOTONIC)
//! ```
//!
//! Serial, TCP and UDP transports run on a tokio current-thread runtime on a thread of their
//! own (pinned to a core when [`IoConfig::cpu`] asks). The real-time side holds a [`RingBus`],
//! which implements [`CanBus`] by pushing to and popping from two wait-free single-producer
//! single-consumer rings (`rtrb`): it never allocates, never takes a lock and never waits.
//!
//! Frames sent by the real-time side reach the I/O thread in one of two ways
//! ([`TxWake`]): by default (`notify`) the first transmit after the I/O thread last drained
//! the ring writes 8 bytes to an `eventfd` (one non-blocking system call, skipped while a
//! wake-up is already pending), or (`poll`) the I/O thread looks at the ring every
//! [`IoConfig::poll_period_us`] and the real-time side makes no system call at all, at the
//! price of up to one period of extra latency and a periodic wake-up of the I/O thread.
//!
//! Receive timestamps are taken on the I/O thread with [`monotonic_ns`] as soon as the bytes
//! arrive and carried through the ring as raw `CLOCK_MONOTONIC` nanoseconds; the
//! [`RingBus`] turns them into run time by subtracting the run origin the caller provides
//! ([`RingBus::set_origin_ns`], [`RingBus::align_to`]), the same origin the executor's
//! [`RealClock`](crate::runtime::clock::RealClock) counts from, so `Received::timestamp` and the clock's
//! `now` are comparable.

use std::future::Future;
use std::io;
use std::os::fd::{AsFd, OwnedFd};
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::thread::JoinHandle;

use firmware_sim::util::frame::CanFrame;
use firmware_sim::util::time::SimTime;
use rtrb::{Consumer, Producer, RingBuffer};
use rustix::event::{EventfdFlags, eventfd};
use rustix::time::{
    Itimerspec, TimerfdClockId, TimerfdFlags, TimerfdTimerFlags, timerfd_create, timerfd_settime,
};
use serde::{Deserialize, Serialize};
use tokio::io::unix::AsyncFd;

use crate::can::BusError;
use crate::can::CanBus;
use crate::can::Received;
use crate::runtime::clock::RtSetup;
use crate::runtime::clock::monotonic_ns;
use crate::runtime::clock::timespec_from_ns;

/// How the I/O thread learns that the real-time side queued frames to send.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TxWake {
    /// The real-time side writes an `eventfd` when the ring goes from drained to non-empty
    /// (at most one non-blocking `write(2)` per batch). Lowest latency.
    #[default]
    Notify,
    /// The I/O thread checks the ring every [`IoConfig::poll_period_us`]; the real-time side
    /// only touches the ring.
    Poll,
}

/// Configuration of the I/O thread and rings of a bridged backend.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IoConfig {
    /// CPU core to pin the I/O thread to, e.g. the core the real-time thread does not use.
    /// Default none (the scheduler decides); bounds 0..1024. A refused pin is reported in
    /// [`LinkStatus::io_thread_warning`], not an error.
    pub cpu: Option<usize>,
    /// Capacity of each ring (one per direction), in frames. Default 1024 (about a second of
    /// traffic at this bench's rates); bounds 8..=65536.
    pub ring_frames: usize,
    /// How transmits reach the I/O thread. Default `notify`.
    pub tx_wake: TxWake,
    /// Period at which the I/O thread checks the transmit ring in `poll` mode, in
    /// microseconds. Default 200; bounds 20..=100000. Ignored in `notify` mode.
    pub poll_period_us: u32,
}

impl Default for IoConfig {
    fn default() -> Self {
        IoConfig {
            cpu: None,
            ring_frames: 1024,
            tx_wake: TxWake::Notify,
            poll_period_us: 200,
        }
    }
}

impl IoConfig {
    /// Rejects out-of-bounds values, naming the field.
    pub fn validate(&self) -> Result<(), TransportError> {
        if let Some(cpu) = self.cpu {
            if cpu >= RtSetup::MAX_CPUS {
                return Err(TransportError::InvalidConfig {
                    field: "cpu",
                    value: cpu.to_string(),
                    reason: "must be below 1024 (CPU_SETSIZE)",
                });
            }
        }
        if !(8..=65_536).contains(&self.ring_frames) {
            return Err(TransportError::InvalidConfig {
                field: "ring_frames",
                value: self.ring_frames.to_string(),
                reason: "must be 8..=65536 frames",
            });
        }
        if !(20..=100_000).contains(&self.poll_period_us) {
            return Err(TransportError::InvalidConfig {
                field: "poll_period_us",
                value: self.poll_period_us.to_string(),
                reason: "must be 20..=100000 us",
            });
        }
        Ok(())
    }
}

/// Errors of opening a real bus backend (the operating-system boundary).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TransportError {
    /// A configuration field is out of its bounds.
    #[error("invalid bus configuration: `{field}` = {value}: {reason}")]
    InvalidConfig {
        /// Name of the offending field, as spelled in the configuration file.
        field: &'static str,
        /// The rejected value, printed.
        value: String,
        /// What the bounds are.
        reason: &'static str,
    },
    /// The SLCAN configuration does not validate.
    #[error("invalid SLCAN configuration: {0}")]
    Slcan(#[from] crate::can::slcan::ConfigError),
    /// The cannelloni configuration does not validate.
    #[error("invalid cannelloni configuration: {0}")]
    Cannelloni(#[from] crate::can::cannelloni::ConfigError),
    /// A SocketCAN interface could not be opened or configured.
    #[error("cannot open SocketCAN interface `{iface}`: {source}; {hint}")]
    SocketCan {
        /// The interface name.
        iface: String,
        /// What the kernel said.
        source: io::Error,
        /// What to do about it.
        hint: &'static str,
    },
    /// A serial port could not be opened.
    #[error(
        "cannot open serial port `{port}` at {baud} baud: {source}; check that the adapter is \
         plugged in and the path is right (ls /dev/ttyACM* /dev/ttyUSB* /dev/serial/by-id/), \
         that no other program holds it, and that you may open it (group dialout)"
    )]
    Serial {
        /// The port path.
        port: String,
        /// The line rate asked for.
        baud: u32,
        /// What the operating system said.
        source: io::Error,
    },
    /// A host name did not resolve.
    #[error("cannot resolve `{host}`: {source}; check the spelling or use an IP address")]
    Resolve {
        /// The host as given.
        host: String,
        /// What the resolver said.
        source: io::Error,
    },
    /// A TCP connection could not be made.
    #[error(
        "cannot connect to {what} at {addr}: {source}; check that the server is running and \
         listening on that address"
    )]
    Connect {
        /// What was being connected to.
        what: &'static str,
        /// The address.
        addr: String,
        /// What the operating system said.
        source: io::Error,
    },
    /// A local socket could not be bound.
    #[error(
        "cannot bind {what} to {addr}: {source}; pick another port or stop the program using it"
    )]
    Bind {
        /// What was being bound.
        what: &'static str,
        /// The local address.
        addr: String,
        /// What the operating system said.
        source: io::Error,
    },
    /// A pseudo-terminal could not be created.
    #[error("cannot create a pseudo-terminal: {0}; check that /dev/ptmx and /dev/pts exist")]
    Pty(io::Error),
    /// The SLCAN adapter did not confirm the open sequence in time.
    #[error(
        "the SLCAN adapter on `{endpoint}` did not confirm opening the channel within \
         {timeout_ms} ms: check the line rate (`@BAUD`) and that the device speaks SLCAN"
    )]
    OpenTimeout {
        /// The port or address.
        endpoint: String,
        /// How long was waited, in milliseconds.
        timeout_ms: u32,
    },
    /// The SLCAN adapter refused the open sequence.
    #[error(
        "the SLCAN adapter on `{endpoint}` refused to open the channel (BEL): check the CAN \
         bit rate, or close it with another program first"
    )]
    OpenRefused {
        /// The port or address.
        endpoint: String,
    },
    /// The spec names the in-process bus, which has no backend to open.
    #[error("`virtual` is the in-process bus: build a VirtualBus instead of opening a backend")]
    NotABackend,
    /// The I/O thread or its runtime could not be started, or it stopped while starting.
    #[error("the bus I/O thread failed to start: {0}")]
    IoThread(io::Error),
}

/// State of the link to the transport, as the I/O thread sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LinkState {
    /// Opening.
    Starting,
    /// Open and exchanging frames.
    Up,
    /// A server waiting for (or between) clients.
    Listening,
    /// The transport closed or failed (port unplugged, peer closed the connection); frames
    /// sent now are dropped. See [`LinkStatus::last_error`].
    Down,
}

impl LinkState {
    fn from_u8(v: u8) -> Self {
        match v {
            0 => LinkState::Starting,
            1 => LinkState::Up,
            2 => LinkState::Listening,
            _ => LinkState::Down,
        }
    }
}

/// The CAN controller's error state, where the backend can know it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CanBusState {
    /// Not reported by this backend (UDP tunnels, adapters without status).
    Unknown,
    /// Error active: the normal state.
    ErrorActive,
    /// An error counter reached the warning level (96).
    ErrorWarning,
    /// An error counter reached 128: the controller only sends passive error flags.
    ErrorPassive,
    /// The transmit error counter passed 255: the controller is off the bus until restarted.
    BusOff,
}

impl CanBusState {
    fn from_u8(v: u8) -> Self {
        match v {
            1 => CanBusState::ErrorActive,
            2 => CanBusState::ErrorWarning,
            3 => CanBusState::ErrorPassive,
            4 => CanBusState::BusOff,
            _ => CanBusState::Unknown,
        }
    }

    fn to_u8(self) -> u8 {
        match self {
            CanBusState::Unknown => 0,
            CanBusState::ErrorActive => 1,
            CanBusState::ErrorWarning => 2,
            CanBusState::ErrorPassive => 3,
            CanBusState::BusOff => 4,
        }
    }
}

macro_rules! link_counters {
    ($( $(#[$doc:meta])* $name:ident ),* $(,)?) => {
        /// Counters of a real bus backend. Each backend fills the ones that apply to it; the
        /// others stay 0.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
        pub struct LinkCounters {
            $( $(#[$doc])* pub $name: u64, )*
        }

        #[derive(Debug, Default)]
        pub(crate) struct AtomicCounters {
            $( pub(crate) $name: AtomicU64, )*
        }

        impl AtomicCounters {
            fn snapshot(&self) -> LinkCounters {
                LinkCounters { $( $name: self.$name.load(Ordering::Relaxed), )* }
            }
        }
    };
}

link_counters! {
    /// Frames handed to the transport.
    frames_sent,
    /// Frames taken from the transport and delivered to the receive ring.
    frames_received,
    /// Transmits refused because the transmit ring was full (the caller got `QueueFull`).
    tx_ring_full,
    /// Received frames dropped because the receive ring was full (the real-time side did not
    /// drain it).
    rx_ring_overflows,
    /// Frames taken off the transmit ring but not sent (link down, channel closed, codec
    /// queue full).
    tx_dropped,
    /// Bytes on a serial line or TCP stream that belonged to no valid line (SLCAN).
    garbage_bytes,
    /// Lines not understood (SLCAN).
    bad_lines,
    /// Commands or sends the peer refused with BEL (SLCAN).
    bel_replies,
    /// Datagrams sent (cannelloni).
    packets_sent,
    /// Datagrams received from the peer (cannelloni), bad ones included.
    packets_received,
    /// Datagrams dropped for their header, cut short, or frames inside them skipped
    /// (cannelloni).
    bad_packets,
    /// Datagrams dropped because they came from another address than the peer's
    /// (cannelloni's peer check).
    foreign_packets,
    /// Datagrams missing by sequence number (cannelloni; reordering also counts).
    seq_gaps,
    /// CAN error frames received (SocketCAN).
    error_frames,
    /// Read or write errors of the transport.
    io_errors,
    /// Connections accepted (servers) or opened (clients).
    connections,
}

/// A snapshot of a real backend's health, for a supervisor thread or the run report.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct LinkStatus {
    /// The backend, as its spec (e.g. `slcan:/dev/ttyACM0@115200`).
    pub name: String,
    /// The link state.
    pub state: LinkState,
    /// The CAN controller's error state, where known.
    pub bus_state: CanBusState,
    /// The counters.
    pub counters: LinkCounters,
    /// The last transport error, one line.
    pub last_error: Option<String>,
    /// Why the I/O thread could not be pinned as asked, if it could not.
    pub io_thread_warning: Option<String>,
}

/// State shared between the real-time side, the I/O thread and supervisors. Only atomics are
/// touched by the real-time side; the mutexes are for the I/O thread and supervisors.
#[derive(Debug)]
pub(crate) struct Shared {
    name: String,
    stop: AtomicBool,
    wake_pending: AtomicBool,
    notify_fd: Option<OwnedFd>,
    state: AtomicU8,
    bus_state: AtomicU8,
    pub(crate) counters: AtomicCounters,
    last_error: Mutex<Option<String>>,
    io_thread_warning: Mutex<Option<String>>,
}

impl Shared {
    pub(crate) fn new(name: String, notify_fd: Option<OwnedFd>) -> Self {
        Shared {
            name,
            stop: AtomicBool::new(false),
            wake_pending: AtomicBool::new(false),
            notify_fd,
            state: AtomicU8::new(0),
            bus_state: AtomicU8::new(CanBusState::Unknown.to_u8()),
            counters: AtomicCounters::default(),
            last_error: Mutex::new(None),
            io_thread_warning: Mutex::new(None),
        }
    }

    pub(crate) fn state(&self) -> LinkState {
        LinkState::from_u8(self.state.load(Ordering::Acquire))
    }

    pub(crate) fn set_state(&self, s: LinkState) {
        let v = match s {
            LinkState::Starting => 0,
            LinkState::Up => 1,
            LinkState::Listening => 2,
            LinkState::Down => 3,
        };
        self.state.store(v, Ordering::Release);
    }

    pub(crate) fn bus_state(&self) -> CanBusState {
        CanBusState::from_u8(self.bus_state.load(Ordering::Acquire))
    }

    pub(crate) fn set_bus_state(&self, s: CanBusState) {
        self.bus_state.store(s.to_u8(), Ordering::Release);
    }

    /// Records a transport error (one line); not for the real-time side.
    pub(crate) fn note_error(&self, msg: String) {
        if let Ok(mut g) = self.last_error.lock() {
            *g = Some(msg);
        }
    }

    fn note_warning(&self, msg: String) {
        if let Ok(mut g) = self.io_thread_warning.lock() {
            *g = Some(msg);
        }
    }

    pub(crate) fn snapshot(&self) -> LinkStatus {
        LinkStatus {
            name: self.name.clone(),
            state: self.state(),
            bus_state: self.bus_state(),
            counters: self.counters.snapshot(),
            last_error: self.last_error.lock().ok().and_then(|g| g.clone()),
            io_thread_warning: self.io_thread_warning.lock().ok().and_then(|g| g.clone()),
        }
    }

    /// Wakes the I/O thread (notify mode); wait-free apart from one `write(2)`.
    fn notify(&self) {
        if let Some(fd) = &self.notify_fd {
            if !self.wake_pending.swap(true, Ordering::SeqCst) {
                signal_eventfd(fd);
            }
        }
    }
}

/// Adds `n` to a counter (relaxed; counters are statistics).
pub(crate) fn add(counter: &AtomicU64, n: u64) {
    counter.fetch_add(n, Ordering::Relaxed);
}

/// Mirrors a monotonically growing counter of a sans-IO codec into a shared counter: adds
/// what grew since the last call.
#[derive(Debug, Default, Clone, Copy)]
pub(crate) struct Mirror(u64);

impl Mirror {
    pub(crate) fn sync(&mut self, counter: &AtomicU64, now: u64) {
        if now > self.0 {
            add(counter, now - self.0);
        }
        self.0 = now;
    }
}

/// A cloneable handle a supervisor thread can read a backend's [`LinkStatus`] through.
#[derive(Debug, Clone)]
pub struct LinkStatusHandle(Arc<Shared>);

impl LinkStatusHandle {
    pub(crate) fn new(shared: Arc<Shared>) -> Self {
        LinkStatusHandle(shared)
    }

    /// The current status.
    pub fn snapshot(&self) -> LinkStatus {
        self.0.snapshot()
    }

    /// The link state alone: two atomic loads, no allocation (for the real-time thread).
    pub fn link_state(&self) -> LinkState {
        self.0.state()
    }

    /// The CAN controller's error state alone: an atomic load, no allocation.
    pub fn bus_state(&self) -> CanBusState {
        self.0.bus_state()
    }
}

/// A frame with the `CLOCK_MONOTONIC` time it arrived at the I/O thread.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Stamped {
    pub(crate) frame: CanFrame,
    pub(crate) mono_ns: u64,
}

// ------------------------------------------------------------------------------------------
// File-descriptor helpers (eventfd, timerfd), through rustix
// ------------------------------------------------------------------------------------------

/// A non-blocking eventfd and a second descriptor of it: one end signals, the other (on an I/O
/// thread's reactor, see [`FdSignal::from_fd`]) waits.
pub(crate) fn eventfd_pair() -> io::Result<(OwnedFd, OwnedFd)> {
    let fd = eventfd(0, EventfdFlags::NONBLOCK | EventfdFlags::CLOEXEC)?;
    let dup = fd.try_clone()?;
    Ok((fd, dup))
}

/// Signals an eventfd: one non-blocking `write(2)`. A full counter (`EAGAIN`) still leaves it
/// readable, so the wake-up is not lost; no other error is possible on a valid eventfd.
pub(crate) fn signal_eventfd(fd: &OwnedFd) {
    let _ = rustix::io::write(fd, &1u64.to_ne_bytes());
}

/// A non-blocking timerfd on `CLOCK_MONOTONIC`, disarmed.
fn new_timerfd() -> io::Result<OwnedFd> {
    let flags = TimerfdFlags::NONBLOCK | TimerfdFlags::CLOEXEC;
    Ok(timerfd_create(TimerfdClockId::Monotonic, flags)?)
}

/// Arms a timerfd to fire at the absolute `CLOCK_MONOTONIC` time `first_ns` (0 disarms), then
/// every `period_ns` (0 for one shot).
fn timerfd_arm(fd: impl AsFd, first_ns: u64, period_ns: u64) -> io::Result<()> {
    let spec = Itimerspec {
        it_interval: timespec_from_ns(period_ns),
        it_value: timespec_from_ns(first_ns),
    };
    timerfd_settime(fd, TimerfdTimerFlags::ABSTIME, &spec)?;
    Ok(())
}

/// Reads the 8-byte counter of an eventfd or timerfd (which resets it).
fn read_u64(fd: impl AsFd) -> io::Result<u64> {
    let mut bytes = [0u8; 8];
    rustix::io::read(fd, &mut bytes[..])?;
    Ok(u64::from_ne_bytes(bytes))
}

/// A readable-when-signalled descriptor (eventfd or timerfd) on the I/O thread's reactor.
#[derive(Debug)]
pub(crate) struct FdSignal {
    fd: AsyncFd<OwnedFd>,
}

impl FdSignal {
    /// Registers `fd` (an eventfd or timerfd) with the current tokio reactor.
    pub(crate) fn from_fd(fd: OwnedFd) -> io::Result<Self> {
        Self::new(fd)
    }

    fn new(fd: OwnedFd) -> io::Result<Self> {
        // SAFETY: `fd` is an open descriptor owned by the OwnedFd the AsyncFd takes; it stays
        // open and unchanged until the AsyncFd is dropped.
        let fd = unsafe { AsyncFd::register_with_interest(fd, tokio::io::Interest::READABLE) }?;
        Ok(FdSignal { fd })
    }

    /// A disarmed one-shot timer on `CLOCK_MONOTONIC`; must be called on the I/O thread.
    pub(crate) fn timer() -> io::Result<Self> {
        Self::new(new_timerfd()?)
    }

    /// Arms this timer (see [`FdSignal::timer`]) for the absolute monotonic time `at_ns`.
    pub(crate) fn arm_at(&self, at_ns: u64) -> io::Result<()> {
        timerfd_arm(self.fd.get_ref(), at_ns.max(1), 0)
    }

    /// Disarms this timer.
    pub(crate) fn disarm(&self) -> io::Result<()> {
        timerfd_arm(self.fd.get_ref(), 0, 0)
    }

    /// Waits until the descriptor is signalled and consumes the signal.
    pub(crate) async fn wait(&self) -> io::Result<()> {
        loop {
            let mut guard = self.fd.readable().await?;
            match guard.try_io(|inner| read_u64(inner.get_ref())) {
                Ok(Ok(_)) => return Ok(()),
                Ok(Err(e)) => return Err(e),
                Err(_would_block) => continue,
            }
        }
    }
}

// ------------------------------------------------------------------------------------------
// The I/O side
// ------------------------------------------------------------------------------------------

/// What the I/O task of a backend holds: the far ends of the rings and the shared state.
#[derive(Debug)]
pub(crate) struct IoSide {
    tx: Consumer<CanFrame>,
    rx: Producer<Stamped>,
    pub(crate) shared: Arc<Shared>,
    kick: FdSignal,
    notify_mode: bool,
}

impl IoSide {
    /// Waits until the real-time side may have queued frames (or the bridge is stopping).
    pub(crate) async fn kicked(&self) -> io::Result<()> {
        self.kick.wait().await?;
        if self.notify_mode {
            self.shared.wake_pending.store(false, Ordering::SeqCst);
        }
        Ok(())
    }

    /// The next frame the real-time side queued.
    pub(crate) fn pop_tx(&mut self) -> Option<CanFrame> {
        self.tx.pop().ok()
    }

    /// Hands a received frame to the real-time side, counting it or its loss.
    pub(crate) fn deliver(&mut self, frame: CanFrame, mono_ns: u64) {
        match self.rx.push(Stamped { frame, mono_ns }) {
            Ok(()) => add(&self.shared.counters.frames_received, 1),
            Err(_) => add(&self.shared.counters.rx_ring_overflows, 1),
        }
    }

    /// True once the [`RingBus`] was dropped.
    pub(crate) fn stopping(&self) -> bool {
        self.shared.stop.load(Ordering::Acquire)
    }

    /// The shared counters.
    pub(crate) fn counters(&self) -> &AtomicCounters {
        &self.shared.counters
    }

    /// Drops everything queued for sending (e.g. while the link is down), counting it.
    pub(crate) fn discard_tx(&mut self) {
        while self.tx.pop().is_ok() {
            add(&self.shared.counters.tx_dropped, 1);
        }
    }
}

/// The I/O task's way to report that its transport is open (with a value for the opener,
/// e.g. the pty path), or why it could not be opened.
#[derive(Debug)]
pub(crate) struct Ready<T>(mpsc::SyncSender<Result<T, TransportError>>);

impl<T> Ready<T> {
    pub(crate) fn send(self, r: Result<T, TransportError>) {
        // The opener waits for this; if it has gone, nobody needs the answer.
        let _ = self.0.send(r);
    }
}

/// Starts an I/O thread running `task` on a current-thread runtime and returns the
/// real-time side once `task` reported through its [`Ready`].
pub(crate) fn spawn_bridge<T, F, Fut>(
    name: String,
    config: &IoConfig,
    origin_ns: u64,
    report_down: bool,
    task: F,
) -> Result<(RingBus, T), TransportError>
where
    T: Send + 'static,
    F: FnOnce(IoSide, Ready<T>) -> Fut + Send + 'static,
    Fut: Future<Output = ()> + 'static,
{
    config.validate()?;
    let notify_mode = config.tx_wake == TxWake::Notify;
    let (notify_fd, kick_fd) = kick_descriptors(config).map_err(TransportError::IoThread)?;
    let shared = Arc::new(Shared::new(name.clone(), notify_fd));
    let (tx_prod, tx_cons) = RingBuffer::<CanFrame>::new(config.ring_frames);
    let (rx_prod, rx_cons) = RingBuffer::<Stamped>::new(config.ring_frames);
    let (ready_tx, ready_rx) = mpsc::sync_channel(1);

    let parts = IoParts {
        tx: tx_cons,
        rx: rx_prod,
        shared: Arc::clone(&shared),
        kick_fd,
        notify_mode,
    };
    let cpu = config.cpu;
    let thread = std::thread::Builder::new()
        .name(format!("bus-io {name}"))
        .spawn(move || io_thread_main(cpu, parts, Ready(ready_tx), task))
        .map_err(TransportError::IoThread)?;

    let bus = RingBus {
        tx: tx_prod,
        rx: rx_cons,
        shared,
        origin_ns,
        tx_capacity: config.ring_frames,
        report_down,
        thread: Some(thread),
    };
    wait_until_open(bus, &ready_rx)
}

/// The descriptors that wake the I/O thread: in `notify` mode an eventfd pair (the first for
/// the real-time side), in `poll` mode no signalling end and a periodic timerfd.
fn kick_descriptors(config: &IoConfig) -> io::Result<(Option<OwnedFd>, OwnedFd)> {
    if config.tx_wake == TxWake::Notify {
        let (fd, dup) = eventfd_pair()?;
        Ok((Some(fd), dup))
    } else {
        let fd = new_timerfd()?;
        let period_ns = u64::from(config.poll_period_us) * 1_000;
        timerfd_arm(&fd, monotonic_ns() + period_ns, period_ns)?;
        Ok((None, fd))
    }
}

/// What [`spawn_bridge`] hands the I/O thread to build its [`IoSide`] from.
#[derive(Debug)]
struct IoParts {
    tx: Consumer<CanFrame>,
    rx: Producer<Stamped>,
    shared: Arc<Shared>,
    kick_fd: OwnedFd,
    notify_mode: bool,
}

/// Body of the I/O thread: pin it when asked, start the runtime, register the wake-up
/// descriptor and run `task` to its end.
fn io_thread_main<T, F, Fut>(cpu: Option<usize>, parts: IoParts, ready: Ready<T>, task: F)
where
    F: FnOnce(IoSide, Ready<T>) -> Fut,
    Fut: Future<Output = ()>,
{
    if let Some(cpu) = cpu {
        pin_io_thread(cpu, &parts.shared);
    }
    let rt = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => return ready.send(Err(TransportError::IoThread(e))),
    };
    rt.block_on(async move {
        let kick = match FdSignal::new(parts.kick_fd) {
            Ok(k) => k,
            Err(e) => return ready.send(Err(TransportError::IoThread(e))),
        };
        let io = IoSide {
            tx: parts.tx,
            rx: parts.rx,
            shared: parts.shared,
            kick,
            notify_mode: parts.notify_mode,
        };
        task(io, ready).await;
    });
}

/// Pins the calling (I/O) thread to `cpu`; a refusal becomes the link's I/O-thread warning.
fn pin_io_thread(cpu: usize, shared: &Shared) {
    match RtSetup::new().cpu(cpu).apply() {
        Ok(session) => {
            if let Some(w) = session.report().warnings.first() {
                shared.note_warning(w.clone());
            }
        }
        Err(e) => shared.note_warning(e.to_string()),
    }
}

/// Waits for the I/O task's word on opening its transport; on failure stops the thread.
fn wait_until_open<T>(
    mut bus: RingBus,
    ready_rx: &mpsc::Receiver<Result<T, TransportError>>,
) -> Result<(RingBus, T), TransportError> {
    match ready_rx.recv() {
        Ok(Ok(value)) => Ok((bus, value)),
        Ok(Err(e)) => {
            bus.stop();
            Err(e)
        }
        Err(_) => {
            bus.stop();
            Err(TransportError::IoThread(io::Error::other(
                "the I/O thread ended before reporting whether the transport opened",
            )))
        }
    }
}

/// The methods every real backend ([`RingBus`], [`socketcan::Bus`](crate::can::socketcan::Bus))
/// has for its run origin and status, written once. The type needs an `origin_ns: u64` field
/// (the run origin in `CLOCK_MONOTONIC` nanoseconds) and a `shared: Arc<Shared>` one.
macro_rules! origin_and_status_methods {
    () => {
        /// The run origin, in `CLOCK_MONOTONIC` nanoseconds
        /// ([`monotonic_ns`]($crate::runtime::clock::monotonic_ns)); receive timestamps count
        /// from it.
        pub fn origin_ns(&self) -> u64 {
            self.origin_ns
        }

        /// Sets the run origin, in `CLOCK_MONOTONIC` nanoseconds. Frames already queued are
        /// stamped against the new origin too (they carry monotonic times until taken).
        pub fn set_origin_ns(&mut self, origin_ns: u64) {
            self.origin_ns = origin_ns;
        }

        /// Sets the run origin so that this instant is `now` on the run's timeline: call it
        /// with the executor clock's `now` (e.g. in the first tick) to make receive timestamps
        /// comparable with that clock.
        pub fn align_to(&mut self, now: firmware_sim::util::time::SimTime) {
            self.origin_ns = $crate::runtime::clock::monotonic_ns().saturating_sub(now.as_nanos());
        }

        /// The backend's current status (link and bus state, counters).
        pub fn status(&self) -> $crate::can::bridge::LinkStatus {
            self.shared.snapshot()
        }

        /// A handle a supervisor thread can read the status through.
        pub fn status_handle(&self) -> $crate::can::bridge::LinkStatusHandle {
            $crate::can::bridge::LinkStatusHandle::new(std::sync::Arc::clone(&self.shared))
        }
    };
}
pub(crate) use origin_and_status_methods;

// ------------------------------------------------------------------------------------------
// The real-time side
// ------------------------------------------------------------------------------------------

/// The real-time side of a bridged backend (SLCAN, cannelloni): a [`CanBus`] over two
/// wait-free rings, with the transport's I/O on a thread of its own.
///
/// `transmit` pushes to the transmit ring (and, in [`TxWake::Notify`] mode, may write an
/// eventfd); `receive` pops the receive ring. Neither allocates, locks or waits. A full
/// transmit ring gives [`BusError::QueueFull`]. For a client backend whose link went down
/// (port unplugged, connection closed) `receive` returns
/// `BusError::Io` of kind `NotConnected` once the frames already received were taken, and
/// `transmit` the same at once; the cause is in [`RingBus::status`]. Servers report no such
/// error: their clients may come and go.
///
/// Dropping it stops the I/O thread and joins it.
#[derive(Debug)]
pub struct RingBus {
    tx: Producer<CanFrame>,
    rx: Consumer<Stamped>,
    shared: Arc<Shared>,
    origin_ns: u64,
    tx_capacity: usize,
    report_down: bool,
    thread: Option<JoinHandle<()>>,
}

impl RingBus {
    origin_and_status_methods!();

    /// The backend, as its spec.
    pub fn name(&self) -> &str {
        &self.shared.name
    }

    /// Frames waiting in the receive ring.
    pub fn rx_pending(&self) -> usize {
        self.rx.slots()
    }

    /// Frames in the transmit ring the I/O thread has not taken yet.
    pub fn tx_pending(&self) -> usize {
        self.tx.buffer().capacity() - self.tx.slots()
    }

    /// Waits, sleeping, until the I/O thread has taken every queued frame (plus a few
    /// milliseconds for its last write), `timeout` passed or the link went down; true when the
    /// ring emptied. For the end of a run, off the tick: dropping the bus stops the I/O
    /// thread, and frames still queued then (the last zero-velocity commands, on a loaded
    /// machine) would never leave.
    pub fn drain_tx(&self, timeout: std::time::Duration) -> bool {
        let start = std::time::Instant::now();
        while self.tx_pending() > 0 {
            // A link that went down sends nothing more: what is queued stays there.
            if self.down() || start.elapsed() >= timeout {
                return false;
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
        true
    }

    fn stop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        if let Some(fd) = &self.shared.notify_fd {
            signal_eventfd(fd);
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }

    fn down(&self) -> bool {
        self.report_down && self.shared.state() == LinkState::Down
    }
}

impl CanBus for RingBus {
    fn transmit(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        if self.down() {
            return Err(BusError::Io(io::ErrorKind::NotConnected.into()));
        }
        match self.tx.push(*frame) {
            Ok(()) => {
                self.shared.notify();
                Ok(())
            }
            Err(_) => {
                add(&self.shared.counters.tx_ring_full, 1);
                Err(BusError::QueueFull {
                    capacity: self.tx_capacity,
                })
            }
        }
    }

    fn receive(&mut self) -> Result<Option<Received>, BusError> {
        match self.rx.pop() {
            Ok(s) => Ok(Some(Received {
                frame: s.frame,
                timestamp: SimTime::from_nanos(s.mono_ns.saturating_sub(self.origin_ns)),
            })),
            Err(_) if self.down() => Err(BusError::Io(io::ErrorKind::NotConnected.into())),
            Err(_) => Ok(None),
        }
    }
}

impl Drop for RingBus {
    fn drop(&mut self) {
        self.stop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(id: u16) -> CanFrame {
        CanFrame::standard(id, &[1, 2, 3]).unwrap()
    }

    /// An echo backend: every frame sent comes back, stamped.
    fn echo(config: &IoConfig) -> RingBus {
        let (bus, ()) = spawn_bridge("echo".into(), config, 0, true, |mut io, ready| async move {
            io.shared.set_state(LinkState::Up);
            ready.send(Ok(()));
            while !io.stopping() {
                if io.kicked().await.is_err() {
                    break;
                }
                while let Some(f) = io.pop_tx() {
                    add(&io.counters().frames_sent, 1);
                    io.deliver(f, monotonic_ns());
                }
            }
        })
        .unwrap();
        bus
    }

    fn wait_for(bus: &mut RingBus, n: usize) -> Vec<Received> {
        let mut out = Vec::new();
        for _ in 0..20_000 {
            while let Some(r) = bus.receive().unwrap() {
                out.push(r);
            }
            if out.len() >= n {
                break;
            }
            std::thread::sleep(std::time::Duration::from_micros(100));
        }
        out
    }

    #[test]
    fn drain_waits_until_the_io_thread_took_every_queued_frame() {
        // An I/O thread that takes a frame only every 2 ms: 50 frames take about 100 ms.
        let (bus, ()) = spawn_bridge(
            "slow".into(),
            &IoConfig::default(),
            0,
            true,
            |mut io, ready| async move {
                io.shared.set_state(LinkState::Up);
                ready.send(Ok(()));
                while !io.stopping() {
                    match io.pop_tx() {
                        Some(_) => add(&io.counters().frames_sent, 1),
                        None => {
                            if io.kicked().await.is_err() {
                                break;
                            }
                            continue;
                        }
                    }
                    std::thread::sleep(std::time::Duration::from_millis(2));
                }
            },
        )
        .unwrap();
        let mut bus = bus;
        for id in 0x100..0x132 {
            bus.transmit(&frame(id)).unwrap();
        }
        assert!(
            bus.tx_pending() > 0,
            "the slow thread cannot have taken 50 frames yet"
        );
        assert!(bus.drain_tx(std::time::Duration::from_secs(10)));
        assert_eq!(bus.tx_pending(), 0);
        assert_eq!(bus.status().counters.frames_sent, 50);
        // With nothing queued it returns at once, whatever the timeout.
        assert!(bus.drain_tx(std::time::Duration::ZERO));
    }

    #[test]
    fn frames_cross_the_bridge_in_order_in_both_wake_modes() {
        for tx_wake in [TxWake::Notify, TxWake::Poll] {
            let mut bus = echo(&IoConfig {
                tx_wake,
                ..IoConfig::default()
            });
            let start = monotonic_ns();
            bus.set_origin_ns(start);
            for id in 0x100..0x140 {
                bus.transmit(&frame(id)).unwrap();
            }
            let got = wait_for(&mut bus, 64);
            let ids: Vec<u16> = got.iter().filter_map(|r| r.frame.standard_id()).collect();
            assert_eq!(ids, (0x100..0x140).collect::<Vec<_>>(), "{tx_wake:?}");
            let end = monotonic_ns() - start;
            assert!(got.iter().all(|r| r.timestamp.as_nanos() <= end));
            let s = bus.status();
            assert_eq!(s.counters.frames_sent, 64);
            assert_eq!(s.counters.frames_received, 64);
            assert_eq!(s.state, LinkState::Up);
        }
    }

    #[test]
    fn a_full_transmit_ring_is_refused_and_counted() {
        // Poll mode with a long period: the I/O thread does not drain in between.
        let mut bus = echo(&IoConfig {
            tx_wake: TxWake::Poll,
            poll_period_us: 100_000,
            ring_frames: 8,
            ..IoConfig::default()
        });
        let mut refused = 0;
        for _ in 0..9 {
            if let Err(BusError::QueueFull { capacity }) = bus.transmit(&frame(0x101)) {
                assert_eq!(capacity, 8);
                refused += 1;
            }
        }
        assert!(refused >= 1);
        assert_eq!(bus.status().counters.tx_ring_full, refused);
    }

    #[test]
    fn a_down_client_link_errors_after_its_frames_are_taken() {
        let (mut bus, ()) = spawn_bridge(
            "down".into(),
            &IoConfig::default(),
            0,
            true,
            |mut io, ready| async move {
                io.deliver(frame(0x181), 5);
                io.shared.note_error("port vanished".into());
                io.shared.set_state(LinkState::Down);
                ready.send(Ok(()));
            },
        )
        .unwrap();
        let r = bus.receive().unwrap().unwrap();
        assert_eq!(r.timestamp, SimTime::from_nanos(5));
        assert!(
            matches!(bus.receive(), Err(BusError::Io(e)) if e.kind() == io::ErrorKind::NotConnected)
        );
        assert!(matches!(bus.transmit(&frame(0x101)), Err(BusError::Io(_))));
        assert_eq!(bus.status().last_error.as_deref(), Some("port vanished"));
    }

    #[test]
    fn an_open_failure_is_returned_not_panicked() {
        let r = spawn_bridge::<(), _, _>(
            "x".into(),
            &IoConfig::default(),
            0,
            true,
            |_io, ready| async move {
                ready.send(Err(TransportError::NotABackend));
            },
        );
        assert!(matches!(r, Err(TransportError::NotABackend)));
    }

    #[test]
    fn invalid_io_config_names_the_field() {
        let cases: &[(IoConfig, &str)] = &[
            (
                IoConfig {
                    cpu: Some(1024),
                    ..IoConfig::default()
                },
                "cpu",
            ),
            (
                IoConfig {
                    ring_frames: 7,
                    ..IoConfig::default()
                },
                "ring_frames",
            ),
            (
                IoConfig {
                    ring_frames: 65_537,
                    ..IoConfig::default()
                },
                "ring_frames",
            ),
            (
                IoConfig {
                    poll_period_us: 19,
                    ..IoConfig::default()
                },
                "poll_period_us",
            ),
            (
                IoConfig {
                    poll_period_us: 100_001,
                    ..IoConfig::default()
                },
                "poll_period_us",
            ),
        ];
        for (cfg, field) in cases {
            match cfg.validate() {
                Err(TransportError::InvalidConfig { field: f, .. }) => assert_eq!(f, *field),
                other => panic!("{field}: {other:?}"),
            }
        }
        assert!(IoConfig::default().validate().is_ok());
    }
}
