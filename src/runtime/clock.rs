//! Clocks for the executor, and the real-time setup of the thread that runs the loop.

use std::fs::File;
use std::io::{self, Write};
use std::num::NonZeroU64;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use firmware_sim::util::time::SimTime;
use rustix::io::Errno;
use rustix::mm::{MlockAllFlags, mlockall};
use rustix::thread::{
    CpuSet, clock_nanosleep_absolute, current_timer_slack, sched_getaffinity, sched_setaffinity,
    set_current_timer_slack,
};
use rustix::time::{ClockId, Timespec, clock_gettime};
use serde::{Deserialize, Serialize};

/// Errors of the clock and real-time setup boundary.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ClockError {
    /// A configuration field is out of its bounds.
    #[error("invalid clock configuration: `{field}` = {value}: {reason}")]
    InvalidConfig {
        /// Name of the offending field, as spelled in the configuration file.
        field: &'static str,
        /// The rejected value, printed.
        value: String,
        /// What the bounds are, and what to do.
        reason: &'static str,
    },
    /// A real-time request was refused by the kernel and [`RtSetup::strict`] was set.
    #[error(
        "real-time setup: {what} was not granted ({source}); run as root or with \
         CAP_SYS_NICE / CAP_IPC_LOCK, or turn off `strict` to continue with a warning"
    )]
    NotGranted {
        /// What was asked for, e.g. `SCHED_FIFO priority 80`.
        what: String,
        /// The error the kernel returned.
        #[source]
        source: io::Error,
    },
}

/// A source of time for the executor.
///
/// One [`Clock`] interface, two implementations:
///
/// - [`SimClock`]: lockstep simulated time. `sleep_until(deadline)` jumps straight to the
///   deadline, so a run takes no wall time and is bit-exact. It is created as a pair with a
///   [`SimClockHandle`] that can move time forward from anywhere (a test task can "take"
///   simulated time to force an overrun), after copper-rs' `RobotClock::mock()`.
/// - [`RealClock`]: `CLOCK_MONOTONIC` read through rustix (the vDSO), waiting with
///   `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)` (absolute deadlines, so sleep errors do
///   not accumulate), optionally busy-spinning for the last microseconds before a deadline.
///
/// Both report [`SimTime`] since the start of the run.
///
/// Implementations must be monotonic: `now()` never goes backwards and `sleep_until` never
/// returns a time earlier than the previous `now()`.
pub trait Clock {
    /// Time since the start of the run.
    fn now(&self) -> SimTime;

    /// Wait until `deadline` (return at once when it has already passed) and return the time
    /// of waking, which is `>= deadline` unless the clock could not wait.
    fn sleep_until(&mut self, deadline: SimTime) -> SimTime;

    /// Called by the executor once, before its first tick. A real clock re-zeroes its origin
    /// here so that tick 0 is due "now"; the default does nothing.
    fn start_run(&mut self) {}

    /// `true` when readings are simulated and therefore reproducible bit for bit.
    fn is_simulated(&self) -> bool;
}

/// Lockstep simulated clock; see [`Clock`].
///
/// Cloning gives another reader of the same timeline.
#[derive(Debug, Clone)]
pub struct SimClock {
    now_ns: Arc<AtomicU64>,
}

/// Moves a [`SimClock`]'s time forward, from a test or from inside a task.
///
/// Cheap to clone; all clones and the clock share one timeline. Time never goes backwards:
/// requests to move it back are ignored.
#[derive(Debug, Clone)]
pub struct SimClockHandle {
    now_ns: Arc<AtomicU64>,
}

impl SimClock {
    /// A clock at [`SimTime::ZERO`] and the handle that moves it.
    pub fn mock() -> (SimClock, SimClockHandle) {
        Self::starting_at(SimTime::ZERO)
    }

    /// A clock at `start` and the handle that moves it.
    pub fn starting_at(start: SimTime) -> (SimClock, SimClockHandle) {
        let now_ns = Arc::new(AtomicU64::new(start.as_nanos()));
        (
            SimClock {
                now_ns: Arc::clone(&now_ns),
            },
            SimClockHandle { now_ns },
        )
    }
}

impl Clock for SimClock {
    fn now(&self) -> SimTime {
        SimTime(self.now_ns.load(Ordering::Acquire))
    }

    /// Jumps to `deadline`, or stays where it is when time is already past it.
    fn sleep_until(&mut self, deadline: SimTime) -> SimTime {
        let before = self.now_ns.fetch_max(deadline.as_nanos(), Ordering::AcqRel);
        SimTime(before.max(deadline.as_nanos()))
    }

    fn is_simulated(&self) -> bool {
        true
    }
}

impl SimClockHandle {
    /// The current simulated time.
    pub fn now(&self) -> SimTime {
        SimTime(self.now_ns.load(Ordering::Acquire))
    }

    /// Move time forward by `d` (saturating at `u64::MAX` ns); returns the new time.
    pub fn advance(&self, d: Duration) -> SimTime {
        let d_ns = u64::try_from(d.as_nanos()).unwrap_or(u64::MAX);
        let mut current = self.now_ns.load(Ordering::Acquire);
        loop {
            let next = current.saturating_add(d_ns);
            match self.now_ns.compare_exchange_weak(
                current,
                next,
                Ordering::AcqRel,
                Ordering::Acquire,
            ) {
                Ok(_) => return SimTime(next),
                Err(seen) => current = seen,
            }
        }
    }

    /// Move time forward to `t`; does nothing when time is already at or past `t`. Returns
    /// the new time.
    pub fn advance_to(&self, t: SimTime) -> SimTime {
        let before = self.now_ns.fetch_max(t.as_nanos(), Ordering::AcqRel);
        SimTime(before.max(t.as_nanos()))
    }
}

/// Raw `CLOCK_MONOTONIC` in nanoseconds (arbitrary origin, typically boot).
///
/// The executor uses this for wall-clock execution times whatever its [`Clock`] is.
pub fn monotonic_ns() -> u64 {
    let ts = clock_gettime(ClockId::Monotonic);
    // tv_sec and tv_nsec are non-negative for CLOCK_MONOTONIC.
    (ts.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(ts.tv_nsec as u64)
}

/// `ns` nanoseconds as a `timespec` (for absolute `CLOCK_MONOTONIC` times and periods).
pub(crate) fn timespec_from_ns(ns: u64) -> Timespec {
    Timespec {
        tv_sec: (ns / 1_000_000_000) as i64,
        tv_nsec: (ns % 1_000_000_000) as i64,
    }
}

/// How [`RealClock::sleep_until`] waits for a deadline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WaitMode {
    /// `clock_nanosleep` to the deadline. Uses no CPU while waiting; the wake-up latency is
    /// the kernel's.
    #[default]
    Sleep,
    /// `clock_nanosleep` to `spin_us` before the deadline, then busy-spin on the clock. Trades
    /// `spin_us` of CPU per tick for a lower and tighter latency.
    Hybrid,
    /// Busy-spin on the clock the whole time. Burns a core; only for a dedicated, isolated CPU.
    Spin,
}

impl std::str::FromStr for WaitMode {
    type Err = ClockError;

    /// `sleep`, `hybrid` or `spin`.
    fn from_str(text: &str) -> Result<Self, ClockError> {
        match text.trim() {
            "sleep" => Ok(WaitMode::Sleep),
            "hybrid" => Ok(WaitMode::Hybrid),
            "spin" => Ok(WaitMode::Spin),
            other => Err(ClockError::InvalidConfig {
                field: "mode",
                value: other.to_string(),
                reason: "expected sleep, hybrid or spin",
            }),
        }
    }
}

impl std::fmt::Display for WaitMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            WaitMode::Sleep => "sleep",
            WaitMode::Hybrid => "hybrid",
            WaitMode::Spin => "spin",
        })
    }
}

/// Configuration of a [`RealClock`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RealClockConfig {
    /// How to wait for a deadline. Default `sleep`.
    pub mode: WaitMode,
    /// In `hybrid` mode, how long before the deadline to stop sleeping and start spinning, in
    /// microseconds. Default 50 (about the p99 wake-up latency under `SCHED_FIFO` here);
    /// bounds 0..=1000. Ignored by the other modes.
    pub spin_us: u32,
}

impl Default for RealClockConfig {
    fn default() -> Self {
        RealClockConfig {
            mode: WaitMode::Sleep,
            spin_us: 50,
        }
    }
}

impl RealClockConfig {
    /// Upper bound of [`RealClockConfig::spin_us`].
    pub const MAX_SPIN_US: u32 = 1000;

    /// Reject out-of-bounds values, naming the field.
    pub fn validate(&self) -> Result<(), ClockError> {
        if self.spin_us > Self::MAX_SPIN_US {
            return Err(ClockError::InvalidConfig {
                field: "spin_us",
                value: self.spin_us.to_string(),
                reason: "must be at most 1000 us (one 1 kHz period); use mode = \"spin\" to spin always",
            });
        }
        Ok(())
    }
}

/// `CLOCK_MONOTONIC` relative to the start of the run; see [`Clock`].
#[derive(Debug)]
pub struct RealClock {
    origin_ns: u64,
    mode: WaitMode,
    spin_ns: u64,
    sleep_errors: u64,
}

impl RealClock {
    /// A clock whose zero is now (and again when the executor calls
    /// [`Clock::start_run`]).
    pub fn new(config: &RealClockConfig) -> Result<Self, ClockError> {
        config.validate()?;
        Ok(RealClock {
            origin_ns: monotonic_ns(),
            mode: config.mode,
            spin_ns: u64::from(config.spin_us) * 1_000,
            sleep_errors: 0,
        })
    }

    /// How many times `clock_nanosleep` failed with something other than `EINTR` (the clock
    /// then returned early instead of blocking). Expected to stay zero.
    pub fn sleep_errors(&self) -> u64 {
        self.sleep_errors
    }

    /// The configured wait mode.
    pub fn mode(&self) -> WaitMode {
        self.mode
    }

    /// Sleep until the absolute `CLOCK_MONOTONIC` time `target_ns`, retrying on `EINTR`.
    fn nanosleep_abs(&mut self, target_ns: u64) {
        let ts = timespec_from_ns(target_ns);
        loop {
            match clock_nanosleep_absolute(ClockId::Monotonic, &ts) {
                Ok(()) => return,
                Err(Errno::INTR) => continue,
                Err(_) => {
                    self.sleep_errors += 1;
                    return;
                }
            }
        }
    }

    fn spin_until_abs(target_ns: u64) {
        while monotonic_ns() < target_ns {
            std::hint::spin_loop();
        }
    }
}

impl Clock for RealClock {
    fn now(&self) -> SimTime {
        SimTime(monotonic_ns().saturating_sub(self.origin_ns))
    }

    fn sleep_until(&mut self, deadline: SimTime) -> SimTime {
        let target_ns = self.origin_ns.saturating_add(deadline.as_nanos());
        match self.mode {
            WaitMode::Sleep => self.nanosleep_abs(target_ns),
            WaitMode::Hybrid => {
                let sleep_to = target_ns.saturating_sub(self.spin_ns);
                if sleep_to > monotonic_ns() {
                    self.nanosleep_abs(sleep_to);
                }
                Self::spin_until_abs(target_ns);
            }
            WaitMode::Spin => Self::spin_until_abs(target_ns),
        }
        self.now()
    }

    fn start_run(&mut self) {
        self.origin_ns = monotonic_ns();
    }

    fn is_simulated(&self) -> bool {
        false
    }
}

/// A scheduling policy as reported by `sched_getscheduler`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SchedPolicy {
    /// `SCHED_OTHER`, the default time-sharing policy.
    Other,
    /// `SCHED_FIFO`, fixed-priority real-time.
    Fifo,
    /// `SCHED_RR`, round-robin real-time.
    RoundRobin,
    /// `SCHED_BATCH`.
    Batch,
    /// `SCHED_IDLE`.
    Idle,
    /// Anything else (or the query failed: -1).
    Unknown(i32),
}

impl std::fmt::Display for SchedPolicy {
    /// The kernel's name: `SCHED_FIFO`, `SCHED_OTHER`, ...
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SchedPolicy::Other => f.write_str("SCHED_OTHER"),
            SchedPolicy::Fifo => f.write_str("SCHED_FIFO"),
            SchedPolicy::RoundRobin => f.write_str("SCHED_RR"),
            SchedPolicy::Batch => f.write_str("SCHED_BATCH"),
            SchedPolicy::Idle => f.write_str("SCHED_IDLE"),
            SchedPolicy::Unknown(raw) => write!(f, "policy {raw}"),
        }
    }
}

impl SchedPolicy {
    fn to_raw(self) -> libc::c_int {
        match self {
            SchedPolicy::Other => libc::SCHED_OTHER,
            SchedPolicy::Fifo => libc::SCHED_FIFO,
            SchedPolicy::RoundRobin => libc::SCHED_RR,
            SchedPolicy::Batch => libc::SCHED_BATCH,
            SchedPolicy::Idle => libc::SCHED_IDLE,
            SchedPolicy::Unknown(raw) => raw,
        }
    }

    fn from_raw(raw: libc::c_int) -> Self {
        match raw {
            libc::SCHED_OTHER => SchedPolicy::Other,
            libc::SCHED_FIFO => SchedPolicy::Fifo,
            libc::SCHED_RR => SchedPolicy::RoundRobin,
            libc::SCHED_BATCH => SchedPolicy::Batch,
            libc::SCHED_IDLE => SchedPolicy::Idle,
            other => SchedPolicy::Unknown(other),
        }
    }
}

/// What real-time treatment to request for the calling thread; see [`RtSetup::apply`].
///
/// It prepares the calling thread for a real-time run (CPU pinning, `SCHED_FIFO`,
/// `mlockall`, `/dev/cpu_dma_latency`, timer slack) and reports in an [`RtReport`] what the
/// kernel actually granted, read back after the fact rather than assumed.
///
/// Figures measured on this project's kind of machine (2-vCPU KVM guest, kernel without
/// `PREEMPT_RT`, 1 kHz loop): `SCHED_FIFO` plus pinning brings the median wake-up latency from
/// about 70 us down to about 20 us, and holding `/dev/cpu_dma_latency` at 0 roughly halves the
/// median and divides p99 by three versus not holding it. The default timer slack of a
/// `SCHED_OTHER` thread is 50 us. Multi-millisecond stalls from outside the guest happen in
/// every run, so no test may assert a maximum latency.
///
/// The default requests nothing (safe on a shared machine and in tests);
/// [`RtSetup::recommended`] requests everything that measurably helps on this kind of machine.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RtSetup {
    /// CPU core to pin the calling thread to (`sched_setaffinity`). Default none (leave the
    /// affinity alone); bounds 0..1024 (`CPU_SETSIZE`). A core that does not exist is refused
    /// by the kernel and reported as a warning.
    pub cpu: Option<usize>,
    /// `SCHED_FIFO` priority for the calling thread (`sched_setscheduler`). Default none (stay
    /// `SCHED_OTHER`); bounds 1..=99. 80 matches cyclictest's usual setting and stays below
    /// the kernel's own threads at 99. When refused, the thread stays `SCHED_OTHER` with a
    /// warning.
    pub fifo_priority: Option<u8>,
    /// Lock all current and future pages in RAM (`mlockall(MCL_CURRENT | MCL_FUTURE)`), so the
    /// loop never takes a page fault to disk. Process-wide. Default false.
    pub mlock_all: bool,
    /// Hold `/dev/cpu_dma_latency` open with the value 0 for as long as the returned
    /// [`RtSession`] lives, keeping CPUs out of deep idle states. Machine-wide. Default false.
    pub hold_dma_latency: bool,
    /// Timer slack of the calling thread in nanoseconds (`prctl(PR_SET_TIMERSLACK)`); the
    /// kernel may defer a timer wake-up by up to this much to batch wake-ups. Default none
    /// (leave it, 50 us for `SCHED_OTHER`); bounds 1..=50_000_000. Use 1. Recent kernels
    /// give `SCHED_FIFO` threads no slack at all, and then report 0 whatever was set.
    pub timer_slack_ns: Option<u64>,
    /// When true, any request the kernel refuses is an error ([`ClockError::NotGranted`])
    /// instead of a warning. Default false.
    pub strict: bool,
}

/// What [`RtSetup::apply`] actually got, read back from the kernel after applying.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RtReport {
    /// Scheduling policy of the calling thread.
    pub policy: SchedPolicy,
    /// Its static priority (0 for `SCHED_OTHER`, 1..=99 for `SCHED_FIFO`; -1 if the query failed).
    pub priority: i32,
    /// The single CPU the thread may run on, or `None` when its affinity allows several.
    pub cpu: Option<usize>,
    /// Whether `mlockall` succeeded (false when not requested).
    pub mlocked: bool,
    /// Whether `/dev/cpu_dma_latency` is held at 0 by the session.
    pub dma_latency_held: bool,
    /// Timer slack of the thread in nanoseconds (`prctl(PR_GET_TIMERSLACK)`; 0 if the query failed).
    pub timer_slack_ns: u64,
    /// One line per request that was not granted: what, why, and what to do.
    pub warnings: Vec<String>,
}

/// Keeps `/dev/cpu_dma_latency` open with a requested latency of 0 us; the kernel drops the
/// request when the file is closed, i.e. when this guard is dropped.
#[derive(Debug)]
pub struct DmaLatencyGuard {
    _file: File,
}

impl DmaLatencyGuard {
    /// The PM QoS device.
    pub const PATH: &'static str = "/dev/cpu_dma_latency";

    /// Open the device and write a 0 us latency request (a binary `i32`, as cyclictest does).
    pub fn open() -> io::Result<Self> {
        let mut file = std::fs::OpenOptions::new().write(true).open(Self::PATH)?;
        file.write_all(&0i32.to_ne_bytes())?;
        Ok(DmaLatencyGuard { _file: file })
    }
}

/// The result of [`RtSetup::apply`]: the report, and the resources that must live for the run.
///
/// Keep it alive until the loop ends; dropping it releases `/dev/cpu_dma_latency`. The thread
/// policy, affinity, memory locks and timer slack stay as applied.
#[derive(Debug)]
pub struct RtSession {
    report: RtReport,
    _dma: Option<DmaLatencyGuard>,
}

impl RtSession {
    /// What was actually granted.
    pub fn report(&self) -> &RtReport {
        &self.report
    }
}

impl RtSetup {
    /// Largest CPU index `sched_setaffinity` can address with a `cpu_set_t`.
    pub const MAX_CPUS: usize = 1024;
    /// Largest accepted timer slack, 50 ms.
    pub const MAX_TIMER_SLACK_NS: u64 = 50_000_000;

    /// Request nothing.
    pub fn new() -> Self {
        Self::default()
    }

    /// Everything that measurably helps on a 2-vCPU guest: core 1, `SCHED_FIFO` 80,
    /// `mlockall`, `/dev/cpu_dma_latency` held at 0, timer slack 1 ns. Not strict.
    pub fn recommended() -> Self {
        RtSetup {
            cpu: Some(1),
            fifo_priority: Some(80),
            mlock_all: true,
            hold_dma_latency: true,
            timer_slack_ns: Some(1),
            strict: false,
        }
    }

    /// Pin to `cpu`.
    pub fn cpu(mut self, cpu: usize) -> Self {
        self.cpu = Some(cpu);
        self
    }

    /// Request `SCHED_FIFO` at `priority`.
    pub fn fifo_priority(mut self, priority: u8) -> Self {
        self.fifo_priority = Some(priority);
        self
    }

    /// Request (or not) `mlockall(MCL_CURRENT | MCL_FUTURE)`.
    pub fn mlock_all(mut self, on: bool) -> Self {
        self.mlock_all = on;
        self
    }

    /// Request (or not) holding `/dev/cpu_dma_latency` at 0.
    pub fn hold_dma_latency(mut self, on: bool) -> Self {
        self.hold_dma_latency = on;
        self
    }

    /// Request a timer slack of `ns` nanoseconds.
    pub fn timer_slack_ns(mut self, ns: u64) -> Self {
        self.timer_slack_ns = Some(ns);
        self
    }

    /// Make refused requests errors instead of warnings.
    pub fn strict(mut self, on: bool) -> Self {
        self.strict = on;
        self
    }

    /// Reject out-of-bounds values, naming the field.
    pub fn validate(&self) -> Result<(), ClockError> {
        if let Some(cpu) = self.cpu.filter(|&cpu| cpu >= Self::MAX_CPUS) {
            return Err(ClockError::InvalidConfig {
                field: "cpu",
                value: cpu.to_string(),
                reason: "must be below 1024; pick a core index as listed by `nproc`/lscpu",
            });
        }
        if let Some(p) = self.fifo_priority.filter(|p| !(1..=99).contains(p)) {
            return Err(ClockError::InvalidConfig {
                field: "fifo_priority",
                value: p.to_string(),
                reason: "SCHED_FIFO priorities are 1..=99; 80 is a good choice",
            });
        }
        if let Some(ns) = self
            .timer_slack_ns
            .filter(|ns| !(1..=Self::MAX_TIMER_SLACK_NS).contains(ns))
        {
            return Err(ClockError::InvalidConfig {
                field: "timer_slack_ns",
                value: ns.to_string(),
                reason: "must be 1..=50000000 ns; use 1 for the tightest wake-ups",
            });
        }
        Ok(())
    }

    /// Apply the requests to the calling thread (and process, for `mlock_all`), then read
    /// back what the kernel granted.
    ///
    /// Call it from the thread that will run the executor. A refused request is a warning in
    /// the report (or an error when [`RtSetup::strict`]); a `SCHED_FIFO` refusal leaves the
    /// thread on `SCHED_OTHER`.
    pub fn apply(&self) -> Result<RtSession, ClockError> {
        self.validate()?;
        let mut grants = Grants {
            strict: self.strict,
            warnings: Vec::new(),
        };
        let mut mlocked = false;
        if self.mlock_all {
            mlocked = grants
                .check(
                    "mlockall(MCL_CURRENT | MCL_FUTURE)",
                    mlockall(MlockAllFlags::CURRENT | MlockAllFlags::FUTURE).map_err(io::Error::from),
                    "pages may fault during the run; run as root, give CAP_IPC_LOCK or raise `ulimit -l`",
                )?
                .is_some();
        }
        if let Some(cpu) = self.cpu {
            grants.check(
                format!("pinning to CPU {cpu}"),
                pin_to_cpu(cpu),
                "the thread may migrate between cores; check the core exists (`nproc`)",
            )?;
        }
        if let Some(priority) = self.fifo_priority {
            grants.check(
                format!("SCHED_FIFO priority {priority}"),
                set_thread_policy(SchedPolicy::Fifo, i32::from(priority)),
                "falling back to SCHED_OTHER (expect ~3x the wake-up latency); run as root, \
                 `setcap cap_sys_nice+ep` the binary or raise `ulimit -r`",
            )?;
        }
        if let Some(ns) = self.timer_slack_ns {
            grants.check(
                format!("timer slack {ns} ns"),
                set_current_timer_slack(NonZeroU64::new(ns)).map_err(io::Error::from),
                "wake-ups may be deferred by the default slack (50 us)",
            )?;
        }
        let dma = if self.hold_dma_latency {
            grants.check(
                format!("holding {} at 0", DmaLatencyGuard::PATH),
                DmaLatencyGuard::open(),
                "CPUs may enter deep idle states (about 2x median latency here); run as root",
            )?
        } else {
            None
        };
        Ok(RtSession {
            report: RtReport::read_back(mlocked, dma.is_some(), grants.warnings),
            _dma: dma,
        })
    }
}

/// The refusals collected while [`RtSetup::apply`] makes its requests.
struct Grants {
    strict: bool,
    warnings: Vec<String>,
}

impl Grants {
    /// The value of a granted request; for a refused one, an error when strict, else a
    /// warning line (what, why, what to do) and `None`.
    fn check<V>(
        &mut self,
        what: impl Into<String>,
        result: io::Result<V>,
        advice: &str,
    ) -> Result<Option<V>, ClockError> {
        match result {
            Ok(value) => Ok(Some(value)),
            Err(source) => {
                let what = what.into();
                if self.strict {
                    return Err(ClockError::NotGranted { what, source });
                }
                self.warnings
                    .push(format!("{what} not granted ({source}); {advice}"));
                Ok(None)
            }
        }
    }
}

impl RtReport {
    /// What the kernel reports for the calling thread now, with what `apply` did itself.
    fn read_back(mlocked: bool, dma_latency_held: bool, warnings: Vec<String>) -> Self {
        let (policy, priority) = current_policy();
        RtReport {
            policy,
            priority,
            cpu: current_single_cpu(),
            mlocked,
            dma_latency_held,
            timer_slack_ns: current_timer_slack().unwrap_or(0),
            warnings,
        }
    }
}

/// Pins the calling thread to `cpu` (below [`RtSetup::MAX_CPUS`], `CPU_SETSIZE`).
fn pin_to_cpu(cpu: usize) -> io::Result<()> {
    let mut set = CpuSet::new();
    set.set(cpu);
    Ok(sched_setaffinity(None, &set)?)
}

/// Puts the calling thread on `policy` at static `priority` (`sched_setscheduler`).
///
/// Neither rustix nor nix wraps `sched_setscheduler` (rustix lists it as not implemented), so
/// this is one of the few libc calls left.
pub(crate) fn set_thread_policy(policy: SchedPolicy, priority: i32) -> io::Result<()> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: `param` is a valid sched_param that outlives the call; pid 0 is the calling
    // thread; the policy is a plain integer the kernel checks.
    let rc = unsafe { libc::sched_setscheduler(0, policy.to_raw(), &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// Policy and priority of the calling thread, as the kernel reports them.
///
/// libc, for want of a `sched_getscheduler` / `sched_getparam` wrapper in rustix and nix.
fn current_policy() -> (SchedPolicy, i32) {
    // SAFETY: sched_getscheduler takes only a pid (0 = calling thread).
    let raw = unsafe { libc::sched_getscheduler(0) };
    let mut param = libc::sched_param { sched_priority: -1 };
    // SAFETY: `param` is a valid, writable sched_param for the duration of the call.
    let rc = unsafe { libc::sched_getparam(0, &mut param) };
    let priority = if rc == 0 { param.sched_priority } else { -1 };
    (SchedPolicy::from_raw(raw), priority)
}

/// CPUs the calling thread may run on, in increasing order (empty if the query failed).
pub(crate) fn allowed_cpus() -> Vec<usize> {
    match sched_getaffinity(None) {
        Ok(set) => (0..RtSetup::MAX_CPUS).filter(|&c| set.is_set(c)).collect(),
        Err(_) => Vec::new(),
    }
}

/// The only CPU in the calling thread's affinity mask, if there is exactly one.
fn current_single_cpu() -> Option<usize> {
    match allowed_cpus()[..] {
        [cpu] => Some(cpu),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_clock_sleep_jumps_to_deadline_exactly() {
        let (mut clock, _handle) = SimClock::mock();
        assert_eq!(clock.now(), SimTime::ZERO);
        let woke = clock.sleep_until(SimTime::from_nanos(1_234_567));
        assert_eq!(woke, SimTime::from_nanos(1_234_567));
        assert_eq!(clock.now(), woke);
    }

    #[test]
    fn sim_clock_never_goes_backwards() {
        let (mut clock, handle) = SimClock::starting_at(SimTime::from_millis(5));
        assert_eq!(
            clock.sleep_until(SimTime::from_millis(2)),
            SimTime::from_millis(5)
        );
        assert_eq!(
            handle.advance_to(SimTime::from_millis(1)),
            SimTime::from_millis(5)
        );
        assert_eq!(clock.now(), SimTime::from_millis(5));
    }

    #[test]
    fn sim_clock_handle_moves_the_shared_timeline() {
        let (clock, handle) = SimClock::mock();
        let reader = clock.clone();
        handle.advance(Duration::from_micros(300));
        handle.clone().advance(Duration::from_micros(200));
        assert_eq!(clock.now(), SimTime::from_micros(500));
        assert_eq!(reader.now(), SimTime::from_micros(500));
        assert_eq!(handle.advance(Duration::MAX), SimTime(u64::MAX));
    }

    #[test]
    fn real_clock_is_monotonic_and_sleeps_at_least_to_the_deadline() {
        for mode in [WaitMode::Sleep, WaitMode::Hybrid, WaitMode::Spin] {
            let mut clock = RealClock::new(&RealClockConfig { mode, spin_us: 20 }).unwrap();
            clock.start_run();
            let mut last = clock.now();
            for k in 1..=5u64 {
                let deadline = SimTime::from_micros(200 * k);
                let woke = clock.sleep_until(deadline);
                assert!(
                    woke >= deadline,
                    "{mode:?}: woke at {woke} before {deadline}"
                );
                assert!(woke >= last);
                last = woke;
            }
            assert_eq!(clock.sleep_errors(), 0);
            assert!(!clock.is_simulated());
        }
    }

    #[test]
    fn real_clock_config_rejects_out_of_bounds_values() {
        let cases = [(
            RealClockConfig {
                mode: WaitMode::Hybrid,
                spin_us: 1001,
            },
            "spin_us",
        )];
        for (config, field) in cases {
            match config.validate() {
                Err(ClockError::InvalidConfig { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{config:?}: expected InvalidConfig({field}), got {other:?}"),
            }
        }
        assert!(RealClockConfig::default().validate().is_ok());
        assert!(
            RealClockConfig {
                mode: WaitMode::Hybrid,
                spin_us: 1000
            }
            .validate()
            .is_ok()
        );
    }

    #[test]
    fn wait_modes_parse_and_print_alike() {
        for mode in [WaitMode::Sleep, WaitMode::Hybrid, WaitMode::Spin] {
            assert_eq!(mode.to_string().parse::<WaitMode>().unwrap(), mode);
        }
        assert!(matches!(
            "busy".parse::<WaitMode>(),
            Err(ClockError::InvalidConfig { field: "mode", .. })
        ));
    }

    #[test]
    fn real_clock_config_parses_from_toml_and_rejects_unknown_fields() {
        let c: RealClockConfig = toml::from_str("mode = \"hybrid\"\nspin_us = 30").unwrap();
        assert_eq!(
            c,
            RealClockConfig {
                mode: WaitMode::Hybrid,
                spin_us: 30
            }
        );
        assert!(toml::from_str::<RealClockConfig>("spin = 3").is_err());
    }

    #[test]
    fn rt_setup_rejects_out_of_bounds_values() {
        let cases = [
            (RtSetup::new().cpu(1024), "cpu"),
            (RtSetup::new().fifo_priority(0), "fifo_priority"),
            (RtSetup::new().fifo_priority(100), "fifo_priority"),
            (RtSetup::new().timer_slack_ns(0), "timer_slack_ns"),
            (RtSetup::new().timer_slack_ns(50_000_001), "timer_slack_ns"),
        ];
        for (setup, field) in cases {
            match setup.apply() {
                Err(ClockError::InvalidConfig { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{setup:?}: expected InvalidConfig({field}), got {other:?}"),
            }
        }
        assert!(RtSetup::recommended().validate().is_ok());
    }

    #[test]
    fn rt_setup_requesting_nothing_reports_the_current_state_without_warnings() {
        let session = std::thread::spawn(|| RtSetup::new().apply().unwrap())
            .join()
            .unwrap();
        let r = session.report();
        assert_eq!(r.policy, SchedPolicy::Other);
        assert_eq!(r.priority, 0);
        assert!(!r.mlocked && !r.dma_latency_held);
        assert!(r.warnings.is_empty(), "{:?}", r.warnings);
    }

    /// Runs on its own short-lived thread so the test harness threads keep their policy.
    /// Whether FIFO is permitted depends on the machine; the report must be consistent with
    /// whichever happened.
    #[test]
    fn rt_setup_reports_what_the_kernel_granted_or_warns() {
        let session = std::thread::spawn(|| {
            RtSetup::new()
                .cpu(0)
                .fifo_priority(10)
                .timer_slack_ns(1)
                .apply()
                .unwrap()
        })
        .join()
        .unwrap();
        let r = session.report();
        let fifo_granted = r.policy == SchedPolicy::Fifo && r.priority == 10;
        let fifo_warned = r.warnings.iter().any(|w| w.contains("SCHED_FIFO"));
        assert!(fifo_granted != fifo_warned, "{r:?}");
        let pinned = r.cpu == Some(0);
        let pin_warned = r.warnings.iter().any(|w| w.contains("CPU 0"));
        assert!(pinned != pin_warned, "{r:?}");
        // Recent kernels give real-time threads no timer slack at all (reported as 0).
        let expected_slack = if fifo_granted { 0..=1 } else { 1..=1 };
        assert!(expected_slack.contains(&r.timer_slack_ns), "{r:?}");
        let json = serde_json::to_string(r).unwrap();
        assert!(json.contains("\"warnings\""));
    }

    #[test]
    fn rt_setup_sets_the_timer_slack_of_a_normal_thread() {
        let session = std::thread::spawn(|| RtSetup::new().timer_slack_ns(1).apply().unwrap())
            .join()
            .unwrap();
        assert_eq!(session.report().timer_slack_ns, 1, "{:?}", session.report());
    }

    #[test]
    fn rt_setup_dma_latency_is_held_for_the_session_or_warned() {
        let session = RtSetup::new().hold_dma_latency(true).apply().unwrap();
        let r = session.report();
        let warned = r.warnings.iter().any(|w| w.contains("cpu_dma_latency"));
        assert!(r.dma_latency_held != warned, "{r:?}");
        drop(session);
    }

    #[test]
    fn rt_setup_strict_turns_a_refusal_into_an_error() {
        // CPU 1023 does not exist on any machine this runs on, so the kernel refuses it.
        let result = std::thread::spawn(|| RtSetup::new().cpu(1023).strict(true).apply())
            .join()
            .unwrap();
        assert!(
            matches!(result, Err(ClockError::NotGranted { .. })),
            "{result:?}"
        );
        let lenient = std::thread::spawn(|| RtSetup::new().cpu(1023).apply().unwrap())
            .join()
            .unwrap();
        assert_eq!(lenient.report().warnings.len(), 1);
    }
}
