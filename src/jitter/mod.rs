//! The jitter bench: how precisely the real executor keeps time on this machine.
//!
//! [`run`] runs the same [`Executor`] on the same [`RealClock`] with the same
//! [`RtSetup`] as a real-time bench run, for a fixed span, and reports the wake-up latency
//! (actual wake minus the tick's deadline, what cyclictest measures) and the per-tick
//! execution time as percentiles and as a histogram, with the real-time set-up the kernel
//! actually granted, so a figure cannot silently come from a degraded set-up.
//!
//! What runs in each tick is a [`Workload`]: [`EmptyLoad`] (one task that does nothing: the
//! executor's own overhead) or any [`System`] that can name its schedule, such as the bench
//! loop, passed to [`run_with`].
//!
//! Optionally a CPU hog ([`Hog`]) busy-loops on the other core or on the measured core for the
//! length of the run, as `stress-ng --cpu 1` would.
//!
//! Threads: the measured loop runs on a thread of its own (so the caller's scheduling policy
//! and affinity are left alone); the caller's thread waits, builds the progress figures from a
//! wait-free ring the loop feeds one latency per tick, and calls the progress callback about
//! four times a second. The loop thread's tick path allocates nothing and never blocks but in
//! the clock's sleep.
//!
//! Figures on this project's kind of machine (2-vCPU KVM guest, non-`PREEMPT_RT` kernel, HZ
//! 250), for orientation only: cyclictest at 1 kHz, `SCHED_FIFO` 80 pinned to core 1, sees a
//! median of about 20 us and a p99 of 30-75 us; every run, loaded or not, has a few stalls of
//! several milliseconds from outside the guest. Compare medians, p99 and overrun counts; treat
//! p99.9 and the maximum as data, never as a pass/fail limit.

#[cfg(feature = "plot")]
pub mod plot;

use std::fmt;
use std::ops::ControlFlow;
use std::path::Path;
use std::str::FromStr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread;
use std::time::Duration;

use firmware_sim::util::time::SimTime;
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

use crate::runtime::clock::ClockError;
use crate::runtime::clock::RealClock;
use crate::runtime::clock::RealClockConfig;
use crate::runtime::clock::RtReport;
use crate::runtime::clock::RtSetup;
use crate::runtime::clock::SchedPolicy;
use crate::runtime::clock::WaitMode;
use crate::runtime::clock::allowed_cpus;
use crate::runtime::clock::monotonic_ns;
use crate::runtime::clock::set_thread_policy;
use crate::runtime::exec::ExecConfig;
use crate::runtime::exec::ExecConfigError;
use crate::runtime::exec::Executor;
use crate::runtime::exec::OverrunPolicy;
use crate::runtime::exec::Percentiles;
use crate::runtime::exec::Schedule;
use crate::runtime::exec::StopReason;
use crate::runtime::exec::StopWhen;
use crate::runtime::exec::System;
use crate::runtime::exec::TaskId;
use crate::runtime::exec::TaskWallReport;
use crate::runtime::exec::TickTiming;

/// Lowest value the jitter histograms resolve, ns.
const HIST_LOW_NS: u64 = 1;
/// Highest value they track (1 s); larger values count as 1 s.
const HIST_HIGH_NS: u64 = 1_000_000_000;
/// Significant digits.
const HIST_SIGFIG: u8 = 3;
/// Lower edge of the first logarithmic plotting bucket above zero, ns.
const BUCKET_FIRST_NS: f64 = 10.0;
/// Plotting buckets per decade.
const BUCKETS_PER_DECADE: u32 = 20;
/// Decades covered by the plotting buckets (10 ns .. 1 s).
const BUCKET_DECADES: u32 = 8;
/// Capacity of the per-tick latency ring feeding the progress figures (65 s at 1 kHz; the
/// caller drains it every 50 ms, and a full ring only makes the progress figures approximate).
const PROGRESS_RING: usize = 1 << 16;
/// How often the progress callback is called.
const PROGRESS_EVERY: Duration = Duration::from_millis(250);
/// How long the caller's thread sleeps between looks at the loop thread.
const POLL_EVERY: Duration = Duration::from_millis(50);
/// Longest wait for a hog thread to start spinning before the run starts anyway.
const HOG_START_TIMEOUT: Duration = Duration::from_secs(2);
/// A hog stops on its own this long after the run's nominal end, even if nobody stops it.
const HOG_SAFETY_MARGIN: Duration = Duration::from_secs(30);

/// Errors of the jitter bench.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// An option is out of its bounds.
    #[error("invalid jitter option `{field}` = {value}: {reason}")]
    InvalidOption {
        /// The option's name, as spelled in [`Options`] (and, with dashes, on the
        /// command line).
        field: &'static str,
        /// The rejected value, printed.
        value: String,
        /// The bounds, and what to do.
        reason: &'static str,
    },
    /// A command-line value could not be parsed.
    #[error("cannot parse {what} from `{text}`: expected {expected}")]
    Parse {
        /// What was being parsed.
        what: &'static str,
        /// The text given.
        text: String,
        /// What is accepted.
        expected: &'static str,
    },
    /// The real-time set-up or the clock failed (only with `strict`, or an invalid request).
    #[error("real-time set-up: {0}")]
    Setup(#[from] ClockError),
    /// The executor rejected its configuration or the load's schedule.
    #[error("executor: {0}")]
    Exec(#[from] ExecConfigError),
    /// `tasks = control` was asked of [`run`], which only has the empty load.
    #[error(
        "`tasks = control` needs the bench loop: call `run_with` with a constructor of \
         the loop, or use `tasks = none`"
    )]
    NoControlLoop,
    /// The load could not be built.
    #[error("building the load: {0}")]
    Load(String),
    /// A task of the load failed; the run stopped at that tick.
    #[error("load task failed: {0}")]
    Task(String),
    /// A thread could not be started, or panicked.
    #[error("{what}: {reason}")]
    Thread {
        /// Which thread.
        what: &'static str,
        /// What happened.
        reason: String,
    },
    /// Writing the JSON report or the plot failed.
    #[error("writing {path}: {reason}")]
    Output {
        /// The file.
        path: String,
        /// What went wrong.
        reason: String,
    },
}

/// Which CPU hog runs alongside the measured loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Load {
    /// No hog.
    #[default]
    None,
    /// One busy-looping `SCHED_OTHER` thread pinned to a core other than the measured one
    /// (the lowest-numbered other core the process may use).
    OtherCore,
    /// One busy-looping `SCHED_OTHER` thread pinned to the measured core: it runs whenever the
    /// `SCHED_FIFO` loop sleeps, so every wake-up has to preempt it.
    SameCore,
}

/// What runs in each tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Tasks {
    /// One empty task ([`EmptyLoad`]): the executor's own overhead.
    #[default]
    None,
    /// The full control loop (controller and rig on the in-process bus), passed in by the
    /// caller of [`run_with`].
    Control,
}

macro_rules! keyword_enum {
    ($ty:ty, $what:literal, $expected:literal, { $($text:literal => $value:expr),+ $(,)? }) => {
        impl FromStr for $ty {
            type Err = Error;
            fn from_str(text: &str) -> Result<Self, Error> {
                match text.trim() {
                    $($text => Ok($value),)+
                    _ => Err(Error::Parse { what: $what, text: text.to_string(), expected: $expected }),
                }
            }
        }
    };
}

keyword_enum!(Load, "a load", "none, other-core or same-core", {
    "none" => Load::None, "other-core" => Load::OtherCore, "same-core" => Load::SameCore,
});
keyword_enum!(Tasks, "a task set", "none or control", {
    "none" => Tasks::None, "control" => Tasks::Control,
});

impl fmt::Display for Load {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Load::None => "none",
            Load::OtherCore => "other-core",
            Load::SameCore => "same-core",
        })
    }
}

impl fmt::Display for Tasks {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Tasks::None => "none",
            Tasks::Control => "control",
        })
    }
}

/// Parse a duration with units, as [`humantime`] reads it: `50us` (or `50µs`), `1ms`, `1.5ms`,
/// `20s`, `3 s`, `1m 30s`.
///
/// A unit is required (only `0` may go without), so that `1000` cannot be mistaken for
/// microseconds or seconds. A fraction finer than a nanosecond is cut off (`ns` takes none).
pub fn parse_duration(text: &str) -> Result<Duration, Error> {
    humantime::parse_duration(text).map_err(|_| Error::Parse {
        what: "a duration",
        text: text.to_string(),
        expected: "a number with a unit: ns, us, ms, s, m or h (e.g. 50us, 1.5ms, 20s, 1m 30s)",
    })
}

/// Format a duration as [`humantime`] writes it (`1ms`, `20s`, `1ms 500us`), which
/// [`parse_duration`] reads back.
pub fn format_duration(d: Duration) -> String {
    humantime::format_duration(d).to_string()
}

/// Serde for a [`Duration`] written as text with a unit (`"1ms"`).
mod duration_text {
    use super::{format_duration, parse_duration};
    use serde::{Deserialize, Deserializer, Serializer};
    use std::time::Duration;

    pub fn serialize<S: Serializer>(d: &Duration, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&format_duration(*d))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Duration, D::Error> {
        let text = String::deserialize(d)?;
        parse_duration(&text).map_err(serde::de::Error::custom)
    }
}

/// Options of a jitter run.
///
/// In a file (TOML or JSON) durations are text with a unit: `period = "1ms"`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Options {
    /// Tick period. Default 1 ms (1 kHz); bounds 10 us..=1 s in whole microseconds (the
    /// executor's resolution).
    #[serde(with = "duration_text")]
    pub period: Duration,
    /// How long to run; the run has `ceil(duration / period)` ticks. Default 20 s; bounds
    /// one period..=1 h.
    #[serde(with = "duration_text")]
    pub duration: Duration,
    /// CPU core to pin the loop to. Default `Some(1)`; `None` leaves the affinity alone;
    /// bounds 0..1024. A core that does not exist is reported as a warning.
    pub cpu: Option<usize>,
    /// `SCHED_FIFO` priority of the loop. Default 80; bounds 0..=99, where 0 keeps the loop on
    /// `SCHED_OTHER` (to measure what an unprivileged run gets).
    pub priority: u8,
    /// How the clock waits for a deadline. Default `sleep`. `spin` under `SCHED_FIFO` is
    /// throttled by the kernel (95 % of each second by default): expect a ~50 ms stall a second.
    pub mode: WaitMode,
    /// In `hybrid` mode, how long before the deadline to start spinning, us. Default 50;
    /// bounds 0..=1000.
    pub spin_us: u32,
    /// CPU hog alongside the loop. Default `none`. `other-core` and `same-core` need `cpu`.
    pub load: Load,
    /// What runs in each tick. Default `none` (an empty task).
    pub tasks: Tasks,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)` for the process. Default true.
    pub mlock_all: bool,
    /// Hold `/dev/cpu_dma_latency` at 0 for the run (machine-wide; cyclictest does the same by
    /// default). Default true. Without it the median latency here is about twice as high.
    pub hold_dma_latency: bool,
    /// Refuse to run when a real-time request is not granted, instead of reporting a warning.
    /// Default false.
    pub strict: bool,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            period: Duration::from_millis(1),
            duration: Duration::from_secs(20),
            cpu: Some(1),
            priority: 80,
            mode: WaitMode::Sleep,
            spin_us: 50,
            load: Load::None,
            tasks: Tasks::None,
            mlock_all: true,
            hold_dma_latency: true,
            strict: false,
        }
    }
}

impl Options {
    /// Shortest period, 10 us.
    pub const MIN_PERIOD: Duration = Duration::from_micros(10);
    /// Longest period, 1 s.
    pub const MAX_PERIOD: Duration = Duration::from_secs(1);
    /// Longest run, 1 h.
    pub const MAX_DURATION: Duration = Duration::from_secs(3600);

    /// Reject out-of-bounds values, naming the field.
    pub fn validate(&self) -> Result<(), Error> {
        let bad = |field, value: String, reason| {
            Err(Error::InvalidOption {
                field,
                value,
                reason,
            })
        };
        let period = self.period;
        if !(Self::MIN_PERIOD..=Self::MAX_PERIOD).contains(&period) {
            return bad(
                "period",
                format_duration(period),
                "must be 10us..=1s (1ms is the bench's rate)",
            );
        }
        if period.subsec_nanos() % 1_000 != 0 {
            return bad(
                "period",
                format_duration(period),
                "must be a whole number of microseconds",
            );
        }
        if self.duration < period || self.duration > Self::MAX_DURATION {
            return bad(
                "duration",
                format_duration(self.duration),
                "must be at least one period and at most 1 h (3600s)",
            );
        }
        if let Some(cpu) = self.cpu.filter(|&c| c >= RtSetup::MAX_CPUS) {
            return bad(
                "cpu",
                cpu.to_string(),
                "must be below 1024; pick a core listed by `nproc`",
            );
        }
        if self.priority > 99 {
            return bad(
                "priority",
                self.priority.to_string(),
                "SCHED_FIFO priorities are 1..=99 (0 = stay SCHED_OTHER); 80 is usual",
            );
        }
        if self.spin_us > RealClockConfig::MAX_SPIN_US {
            return bad(
                "spin_us",
                self.spin_us.to_string(),
                "must be at most 1000 us; use mode = spin to spin always",
            );
        }
        if self.load != Load::None && self.cpu.is_none() {
            return bad(
                "load",
                self.load.to_string(),
                "a hog on the other or the same core needs the loop pinned: set `cpu`",
            );
        }
        Ok(())
    }

    /// The real-time set-up the run requests: pinning, `SCHED_FIFO` (unless `priority` is 0),
    /// `mlockall`, `cpu_dma_latency` and a 1 ns timer slack.
    pub fn rt_setup(&self) -> RtSetup {
        RtSetup {
            cpu: self.cpu,
            fifo_priority: (self.priority > 0).then_some(self.priority),
            mlock_all: self.mlock_all,
            hold_dma_latency: self.hold_dma_latency,
            timer_slack_ns: Some(1),
            strict: self.strict,
        }
    }

    /// The clock configuration of the run.
    pub fn clock_config(&self) -> RealClockConfig {
        RealClockConfig {
            mode: self.mode,
            spin_us: self.spin_us,
        }
    }

    /// The executor configuration of the run: no grace period, never halt on overruns (they
    /// are counted).
    pub fn exec_config(&self) -> ExecConfig {
        ExecConfig {
            period_us: u64::try_from(self.period.as_micros()).unwrap_or(u64::MAX),
            overrun: OverrunPolicy::LogOnly,
            grace_ticks: 0,
        }
    }

    /// Ticks a full run has: `ceil(duration / period)`.
    pub fn expected_ticks(&self) -> u64 {
        let p = self.period.as_nanos().max(1);
        u64::try_from(self.duration.as_nanos().div_ceil(p)).unwrap_or(u64::MAX)
    }
}

/// Something the jitter bench can run every tick: a [`System`] that names its tasks.
///
/// The bench loop implements it by returning the schedule it was built with; [`EmptyLoad`]
/// has a single empty task.
pub trait Workload: System {
    /// The tasks to run, in order; their [`TaskId`]s must be the ones the system expects.
    fn schedule(&self) -> Result<Schedule, ExecConfigError>;
}

/// One task that does nothing: what is left is the executor's own overhead (two clock reads
/// around the task, the bookkeeping and the histograms).
#[derive(Debug, Default, Clone, Copy)]
pub struct EmptyLoad;

impl System for EmptyLoad {
    type Error = std::convert::Infallible;

    fn run_task(&mut self, _task: TaskId, now: SimTime, tick: u64) -> Result<(), Self::Error> {
        std::hint::black_box((now, tick));
        Ok(())
    }
}

impl Workload for EmptyLoad {
    fn schedule(&self) -> Result<Schedule, ExecConfigError> {
        Schedule::new().with("empty", 1, 0)
    }
}

/// A progress snapshot, handed to the progress callback about four times a second.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Progress {
    /// Nominal time covered so far (`ticks * period`).
    pub elapsed: Duration,
    /// The run's nominal length.
    pub duration: Duration,
    /// Ticks completed.
    pub ticks: u64,
    /// p99 wake-up latency so far, ns (approximate: from the progress ring).
    pub p99_ns: u64,
    /// Largest wake-up latency so far, ns.
    pub max_ns: u64,
    /// Overruns so far.
    pub overruns: u64,
}

/// One bar of a histogram: samples in `lower_ns..upper_ns`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct HistogramBucket {
    /// Lower edge (inclusive), ns.
    pub lower_ns: u64,
    /// Upper edge (exclusive), ns.
    pub upper_ns: u64,
    /// Samples in the bucket.
    pub count: u64,
}

/// A tick that woke late.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct LateTick {
    /// Tick index (its deadline is `tick * period` from the start).
    pub tick: u64,
    /// Its wake-up latency, ns.
    pub wake_latency_ns: u64,
}

/// How many of the latest wake-ups a report keeps.
const WORST_TICKS: usize = 10;

/// Keeps the `WORST_TICKS` latest wake-ups without allocating.
#[derive(Debug)]
struct WorstTicks {
    ticks: [LateTick; WORST_TICKS],
    len: usize,
}

impl WorstTicks {
    fn new() -> Self {
        WorstTicks {
            ticks: [LateTick::default(); WORST_TICKS],
            len: 0,
        }
    }

    fn offer(&mut self, tick: u64, wake_latency_ns: u64) {
        let t = LateTick {
            tick,
            wake_latency_ns,
        };
        if self.len < WORST_TICKS {
            self.ticks[self.len] = t;
            self.len += 1;
            return;
        }
        // replace the smallest kept one when this one is later
        if let Some(min) = (0..WORST_TICKS).min_by_key(|&i| self.ticks[i].wake_latency_ns)
            && self.ticks[min].wake_latency_ns < wake_latency_ns
        {
            self.ticks[min] = t;
        }
    }

    fn sorted(&self) -> Vec<LateTick> {
        let mut v = self.ticks[..self.len].to_vec();
        v.sort_by(|a, b| {
            b.wake_latency_ns
                .cmp(&a.wake_latency_ns)
                .then(a.tick.cmp(&b.tick))
        });
        v
    }
}

/// What the CPU hog did.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct HogReport {
    /// Which hog.
    pub load: Load,
    /// The CPU it was pinned to, read back (`None`: not pinned to a single CPU).
    pub cpu: Option<usize>,
    /// Its scheduling policy, read back.
    pub policy: SchedPolicy,
    /// Busy-loop rounds it completed (about a microsecond of work each): it really ran.
    pub rounds: u64,
    /// Requests that were not granted.
    pub warnings: Vec<String>,
}

/// Everything a jitter run measured. Read back from its JSON (`hilbench jitter --json`) it is
/// whole but for [`Report::tasks`], which stays empty.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// The options the run was started with.
    pub options: Options,
    /// The real-time set-up the loop thread actually got, read back from the kernel.
    pub setup: RtReport,
    /// Whether the set-up fell short of what was asked (a refused request, a wrong policy or
    /// CPU). Figures from a degraded set-up are not comparable with cyclictest's.
    pub degraded: bool,
    /// Further caveats about the figures (spin-mode throttling, a hog that could not be
    /// pinned or never ran).
    pub warnings: Vec<String>,
    /// The hog, when one ran.
    pub hog: Option<HogReport>,
    /// Ticks run.
    pub ticks: u64,
    /// Ticks whose work finished after the next deadline.
    pub overruns: u64,
    /// Longest run of consecutive overruns.
    pub max_consecutive_overruns: u64,
    /// Whether the run was stopped early by the stop flag.
    pub stopped_early: bool,
    /// Wall-clock length of the measured loop, s.
    pub wall_s: f64,
    /// Wake-up latency (wake minus deadline), ns.
    pub wake_latency: Percentiles,
    /// Mean wake-up latency, ns.
    pub wake_latency_mean_ns: f64,
    /// Ticks that woke more than 1 ms late.
    pub wake_latency_over_1ms: u64,
    /// Ticks run in catch-up: their deadline had passed before the previous tick finished
    /// (the previous tick overran), so they ran back to back without sleeping. The executor
    /// never skips a tick, so one stall of n periods shows as about n late ticks here.
    pub catch_up_ticks: u64,
    /// Wake-up latency of the other ticks, the ones that slept to their deadline, ns. This is
    /// what cyclictest measures: it skips the periods a stall missed and takes one sample for
    /// the stall, so compare its figures with these.
    pub wake_latency_no_catch_up: Percentiles,
    /// Wall-clock execution time of each tick (all its tasks), ns.
    pub exec: Percentiles,
    /// Mean execution time per tick, ns.
    pub exec_mean_ns: f64,
    /// Per-task wall-clock execution time (not read back from JSON: the task names are the
    /// program's own).
    #[serde(skip_deserializing)]
    pub tasks: Vec<TaskWallReport>,
    /// Wake-up latency histogram: logarithmic buckets (20 per decade from 10 ns; the first
    /// starts at 0), from the first to the last non-empty one. The counts add up to `ticks`.
    pub histogram: Vec<HistogramBucket>,
    /// Per-tick execution time histogram, same buckets.
    pub exec_histogram: Vec<HistogramBucket>,
    /// The ticks that woke latest, latest first (at most 10): when in the run the stalls
    /// happened.
    pub worst_ticks: Vec<LateTick>,
}

fn new_histogram() -> Histogram<u64> {
    // Constant bounds that hdrhistogram accepts (low >= 1, high >= 2 * low, sigfig <= 5).
    Histogram::new_with_bounds(HIST_LOW_NS, HIST_HIGH_NS, HIST_SIGFIG)
        .expect("constant histogram bounds are valid")
}

/// Upper edges of the plotting buckets, ns: 10 ns then 20 per decade up to 1 s.
fn bucket_edges() -> Vec<u64> {
    let n = BUCKETS_PER_DECADE * BUCKET_DECADES;
    (0..=n)
        .map(|k| {
            (BUCKET_FIRST_NS * 10f64.powf(f64::from(k) / f64::from(BUCKETS_PER_DECADE))).round()
                as u64
        })
        .collect()
}

/// Logarithmic buckets of `h`, trimmed to the non-empty range. Counts add up to `h.len()`.
fn buckets_of(h: &Histogram<u64>) -> Vec<HistogramBucket> {
    let edges = bucket_edges();
    // bucket 0 is [0, edges[0]); bucket i is [edges[i-1], edges[i]); the last one is open.
    let mut counts = vec![0u64; edges.len() + 1];
    for v in h.iter_recorded() {
        let value = h.lowest_equivalent(v.value_iterated_to());
        let i = edges.partition_point(|&e| e <= value);
        counts[i] += v.count_at_value();
    }
    let (Some(first), Some(last)) = (
        counts.iter().position(|&c| c > 0),
        counts.iter().rposition(|&c| c > 0),
    ) else {
        return Vec::new();
    };
    (first..=last)
        .map(|i| HistogramBucket {
            lower_ns: if i == 0 { 0 } else { edges[i - 1] },
            upper_ns: edges.get(i).copied().unwrap_or(u64::MAX),
            count: counts[i],
        })
        .collect()
}

fn percentiles_of(h: &Histogram<u64>, min_ns: u64, max_ns: u64) -> Percentiles {
    if h.is_empty() {
        return Percentiles::default();
    }
    Percentiles {
        count: h.len(),
        min_ns,
        p50_ns: h.value_at_quantile(0.5),
        p90_ns: h.value_at_quantile(0.9),
        p99_ns: h.value_at_quantile(0.99),
        p999_ns: h.value_at_quantile(0.999),
        max_ns,
    }
}

/// Run the jitter bench with the empty load (`tasks = none`).
///
/// Blocks for the run's duration; `progress` is called on the calling thread about four times
/// a second. Returns [`Error::NoControlLoop`] for `tasks = control`: use
/// [`run_with`] and pass the bench loop.
pub fn run(opts: &Options, progress: impl FnMut(&Progress)) -> Result<Report, Error> {
    if opts.tasks == Tasks::Control {
        return Err(Error::NoControlLoop);
    }
    run_with(opts, || Ok(EmptyLoad), None, progress)
}

/// Run the jitter bench with any load, built by `make_load` on the loop thread after the
/// real-time set-up (so its memory is locked and it need not be `Send`).
///
/// `stop` ends the run early, before the next tick (e.g. from a Ctrl-C handler); the report
/// then says `stopped_early`. Blocks for the run's duration; `progress` is called on the
/// calling thread about four times a second. The hog, if any, is started before the loop and
/// joined after it.
pub fn run_with<L, F>(
    opts: &Options,
    make_load: F,
    stop: Option<&AtomicBool>,
    mut progress: impl FnMut(&Progress),
) -> Result<Report, Error>
where
    L: Workload,
    F: FnOnce() -> Result<L, String> + Send,
{
    opts.validate()?;
    let mut warnings = Vec::new();
    let hog = start_hog(opts, &mut warnings)?;
    let outcome = run_loop_thread(opts, make_load, stop, &mut progress);
    let hog_report = match hog {
        Some(h) => Some(h.stop()?),
        None => None,
    };
    let mut report = outcome?;
    if let Some(h) = &hog_report {
        warnings.extend(hog_warnings(h));
    }
    warnings.append(&mut report.warnings);
    report.warnings = warnings;
    report.hog = hog_report;
    Ok(report)
}

/// Starts the run's hog, if it has one, and waits for it to spin; one that does not in time
/// is a warning.
fn start_hog(opts: &Options, warnings: &mut Vec<String>) -> Result<Option<Hog>, Error> {
    let hog = Hog::start(
        opts.load,
        opts.cpu,
        opts.duration.saturating_add(HOG_SAFETY_MARGIN),
    )?;
    if let Some(h) = &hog
        && !h.wait_running(HOG_START_TIMEOUT)
    {
        warnings.push(format!(
            "the {} hog had not started spinning after {} s; it may not load the run",
            opts.load,
            HOG_START_TIMEOUT.as_secs()
        ));
    }
    Ok(hog)
}

/// What a finished hog's report says against the figures.
fn hog_warnings(h: &HogReport) -> Vec<String> {
    let mut warnings = Vec::new();
    if h.rounds == 0 {
        warnings.push(format!("the {} hog never ran", h.load));
    }
    if h.cpu.is_none() || !h.warnings.is_empty() {
        warnings.push(format!(
            "the {} hog could not be pinned as asked: {}",
            h.load,
            h.warnings.join("; ")
        ));
    }
    warnings
}

/// Runs [`measure`] on a thread of its own and feeds `progress` on the calling thread until
/// that thread ends.
fn run_loop_thread<L, F>(
    opts: &Options,
    make_load: F,
    stop: Option<&AtomicBool>,
    progress: &mut impl FnMut(&Progress),
) -> Result<Report, Error>
where
    L: Workload,
    F: FnOnce() -> Result<L, String> + Send,
{
    let (producer, consumer) = rtrb::RingBuffer::<u64>::new(PROGRESS_RING);
    let counters = LoopCounters::default();
    thread::scope(|scope| {
        let loop_counters = &counters;
        let handle = thread::Builder::new()
            .name("hilbench-jitter".into())
            .spawn_scoped(scope, move || {
                measure(opts, make_load, stop, producer, loop_counters)
            })
            .map_err(|e| Error::Thread {
                what: "starting the loop thread",
                reason: e.to_string(),
            })?;
        let mut feed = ProgressFeed::new(consumer);
        loop {
            let finished = handle.is_finished();
            feed.poll(opts, &counters, finished, progress);
            if finished {
                break;
            }
            thread::sleep(POLL_EVERY);
        }
        handle.join().map_err(|_| Error::Thread {
            what: "the loop thread",
            reason: "panicked".into(),
        })?
    })
}

/// Counters the loop thread publishes for the progress line.
#[derive(Debug, Default)]
struct LoopCounters {
    ticks: AtomicU64,
    overruns: AtomicU64,
}

/// The calling thread's side of the progress figures: the latencies drained from the loop's
/// ring, and when the callback was last called.
struct ProgressFeed {
    ring: rtrb::Consumer<u64>,
    hist: Histogram<u64>,
    max_ns: u64,
    last_ns: u64,
}

impl ProgressFeed {
    fn new(ring: rtrb::Consumer<u64>) -> Self {
        ProgressFeed {
            ring,
            hist: new_histogram(),
            max_ns: 0,
            last_ns: monotonic_ns(),
        }
    }

    /// Drains the ring, then calls `progress` when [`PROGRESS_EVERY`] has passed since the
    /// last call, or when the loop `finished`.
    fn poll(
        &mut self,
        opts: &Options,
        counters: &LoopCounters,
        finished: bool,
        progress: &mut impl FnMut(&Progress),
    ) {
        while let Ok(ns) = self.ring.pop() {
            self.hist.saturating_record(ns);
            self.max_ns = self.max_ns.max(ns);
        }
        let now = monotonic_ns();
        if !finished && now.saturating_sub(self.last_ns) < PROGRESS_EVERY.as_nanos() as u64 {
            return;
        }
        self.last_ns = now;
        let ticks = counters.ticks.load(Ordering::Relaxed);
        progress(&Progress {
            elapsed: opts
                .period
                .saturating_mul(u32::try_from(ticks).unwrap_or(u32::MAX)),
            duration: opts.duration,
            ticks,
            p99_ns: if self.hist.is_empty() {
                0
            } else {
                self.hist.value_at_quantile(0.99)
            },
            max_ns: self.max_ns,
            overruns: counters.overruns.load(Ordering::Relaxed),
        });
    }
}

/// The loop thread: set up, build the load, run the executor, summarise.
fn measure<L, F>(
    opts: &Options,
    make_load: F,
    stop: Option<&AtomicBool>,
    mut ring: rtrb::Producer<u64>,
    counters: &LoopCounters,
) -> Result<Report, Error>
where
    L: Workload,
    F: FnOnce() -> Result<L, String>,
{
    let session = opts.rt_setup().apply()?;
    let setup = session.report().clone();
    let clock = RealClock::new(&opts.clock_config())?;
    let mut load = make_load().map_err(Error::Load)?;
    let schedule = load.schedule()?;
    let mut exec = Executor::new(clock, schedule, opts.exec_config())?;

    let mut stats = TickStats::new();
    let mut when = StopWhen::before(SimTime::from_nanos(
        u64::try_from(opts.duration.as_nanos()).unwrap_or(u64::MAX),
    ));
    if let Some(flag) = stop {
        when = when.or_flag(flag);
    }
    let started_ns = monotonic_ns();
    let result = exec.run_until(&mut load, when, |_, t| {
        stats.record(t);
        let _ = ring.push(t.clock.wake_latency_ns);
        counters.ticks.store(t.clock.tick + 1, Ordering::Relaxed);
        if t.clock.overrun {
            counters.overruns.fetch_add(1, Ordering::Relaxed);
        }
        ControlFlow::Continue(())
    });
    let wall_s = monotonic_ns().saturating_sub(started_ns) as f64 * 1e-9;
    let stopped_early = match result {
        Ok(StopReason::Flag) => true,
        Ok(_) => false,
        Err(e) => return Err(Error::Task(e.to_string())),
    };
    drop(session);
    Ok(stats.into_report(opts, setup, &exec, wall_s, stopped_early))
}

/// What the loop thread gathers per tick beyond the executor's own figures. Recording
/// allocates nothing: the histograms are sized at creation.
struct TickStats {
    exec_hist: Histogram<u64>,
    exec_min: u64,
    exec_max: u64,
    worst: WorstTicks,
    /// Wake-up latencies of the ticks that slept to their deadline (no catch-up).
    first_hist: Histogram<u64>,
    first_min: u64,
    first_max: u64,
    previous_overran: bool,
    catch_up_ticks: u64,
}

impl TickStats {
    fn new() -> Self {
        TickStats {
            exec_hist: new_histogram(),
            exec_min: u64::MAX,
            exec_max: 0,
            worst: WorstTicks::new(),
            first_hist: new_histogram(),
            first_min: u64::MAX,
            first_max: 0,
            previous_overran: false,
            catch_up_ticks: 0,
        }
    }

    fn record(&mut self, t: &TickTiming) {
        let total: u64 = t.wall.exec_ns.iter().sum();
        self.exec_hist.saturating_record(total);
        self.exec_min = self.exec_min.min(total);
        self.exec_max = self.exec_max.max(total);
        let latency = t.clock.wake_latency_ns;
        self.worst.offer(t.clock.tick, latency);
        if self.previous_overran {
            self.catch_up_ticks += 1;
        } else {
            self.first_hist.saturating_record(latency);
            self.first_min = self.first_min.min(latency);
            self.first_max = self.first_max.max(latency);
        }
        self.previous_overran = t.clock.overrun;
    }

    /// The run's report from these figures and the executor's.
    fn into_report(
        self,
        opts: &Options,
        setup: RtReport,
        exec: &Executor<RealClock>,
        wall_s: f64,
        stopped_early: bool,
    ) -> Report {
        let timing = exec.report();
        let wake = exec.wake_latency_histogram();
        let degraded = is_degraded(opts, &setup);
        let warnings = spin_throttle_warning(opts, &setup).into_iter().collect();
        Report {
            options: opts.clone(),
            setup,
            degraded,
            warnings,
            hog: None,
            ticks: timing.clock.ticks,
            overruns: timing.clock.overruns,
            max_consecutive_overruns: timing.clock.max_consecutive_overruns,
            stopped_early,
            wall_s,
            wake_latency: timing.clock.wake_latency,
            wake_latency_mean_ns: if wake.is_empty() { 0.0 } else { wake.mean() },
            wake_latency_over_1ms: wake.count_between(1_000_001, HIST_HIGH_NS),
            catch_up_ticks: self.catch_up_ticks,
            wake_latency_no_catch_up: percentiles_of(
                &self.first_hist,
                self.first_min,
                self.first_max,
            ),
            exec: percentiles_of(&self.exec_hist, self.exec_min, self.exec_max),
            exec_mean_ns: if self.exec_hist.is_empty() {
                0.0
            } else {
                self.exec_hist.mean()
            },
            tasks: timing.wall.tasks,
            histogram: buckets_of(wake),
            exec_histogram: buckets_of(&self.exec_hist),
            worst_ticks: self.worst.sorted(),
        }
    }
}

/// The caveat of spin mode under `SCHED_FIFO` while the kernel's real-time throttle is on.
fn spin_throttle_warning(opts: &Options, setup: &RtReport) -> Option<String> {
    if opts.mode != WaitMode::Spin || setup.policy != SchedPolicy::Fifo {
        return None;
    }
    let (runtime_us, period_us) = rt_throttle()?;
    Some(format!(
        "spin mode under SCHED_FIFO is throttled by the kernel ({runtime_us} us of every \
         {period_us} us, kernel.sched_rt_runtime_us): expect a stall of about {} ms a second",
        period_us.saturating_sub(runtime_us) / 1000
    ))
}

/// Whether the granted set-up falls short of the requested one.
fn is_degraded(opts: &Options, got: &RtReport) -> bool {
    let policy_ok = if opts.priority > 0 {
        got.policy == SchedPolicy::Fifo && got.priority == i32::from(opts.priority)
    } else {
        true
    };
    let cpu_ok = opts.cpu.is_none() || got.cpu == opts.cpu;
    !got.warnings.is_empty()
        || !policy_ok
        || !cpu_ok
        || (opts.mlock_all && !got.mlocked)
        || (opts.hold_dma_latency && !got.dma_latency_held)
}

/// The kernel's real-time throttle (runtime, period) in us, when it is on.
fn rt_throttle() -> Option<(u64, u64)> {
    let read = |name: &str| -> Option<i64> {
        std::fs::read_to_string(Path::new("/proc/sys/kernel").join(name))
            .ok()?
            .trim()
            .parse()
            .ok()
    };
    let runtime = read("sched_rt_runtime_us")?;
    let period = read("sched_rt_period_us")?;
    (runtime >= 0 && runtime < period).then_some((runtime as u64, period as u64))
}

/// A bounded CPU hog: one `SCHED_OTHER` thread busy-looping on a chosen core until stopped.
///
/// It stops when [`Hog::stop`] is called, when it is dropped, or on its own after the
/// `max_run` given to [`Hog::start`], whichever comes first, so it can never outlive a run by
/// much.
#[derive(Debug)]
pub struct Hog {
    load: Load,
    stop: Arc<AtomicBool>,
    rounds: Arc<AtomicU64>,
    handle: Option<thread::JoinHandle<HogReport>>,
}

impl Hog {
    /// Start the hog for `load` next to a loop pinned to `loop_cpu`: on the lowest other CPU
    /// this thread may use (`other-core`) or on `loop_cpu` itself (`same-core`). `Ok(None)`
    /// for [`Load::None`]. Without a `loop_cpu`, or without another CPU, the hog runs unpinned
    /// and says so in its report's warnings.
    pub fn start(
        load: Load,
        loop_cpu: Option<usize>,
        max_run: Duration,
    ) -> Result<Option<Hog>, Error> {
        let target = match (load, loop_cpu) {
            (Load::None, _) => return Ok(None),
            (_, None) => None,
            (Load::SameCore, Some(c)) => Some(c),
            (Load::OtherCore, Some(c)) => allowed_cpus().into_iter().find(|&o| o != c),
        };
        let stop = Arc::new(AtomicBool::new(false));
        let rounds = Arc::new(AtomicU64::new(0));
        let (thread_stop, thread_rounds) = (Arc::clone(&stop), Arc::clone(&rounds));
        let handle = thread::Builder::new()
            .name("hilbench-hog".into())
            .spawn(move || hog_main(load, target, max_run, &thread_stop, &thread_rounds))
            .map_err(|e| Error::Thread {
                what: "starting the hog thread",
                reason: e.to_string(),
            })?;
        Ok(Some(Hog {
            load,
            stop,
            rounds,
            handle: Some(handle),
        }))
    }

    /// Busy-loop rounds completed so far.
    pub fn rounds(&self) -> u64 {
        self.rounds.load(Ordering::Relaxed)
    }

    /// Wait (sleeping, up to `timeout`) until the hog has completed a round; `false` if it
    /// has not by then.
    pub fn wait_running(&self, timeout: Duration) -> bool {
        let until = monotonic_ns().saturating_add(timeout.as_nanos() as u64);
        while self.rounds() == 0 {
            if monotonic_ns() >= until {
                return false;
            }
            thread::sleep(Duration::from_millis(1));
        }
        true
    }

    /// Whether the hog's thread has ended (stopped, or past its `max_run`).
    pub fn is_finished(&self) -> bool {
        self.handle.as_ref().is_none_or(|h| h.is_finished())
    }

    /// Stop the hog, join its thread and report what it did.
    pub fn stop(mut self) -> Result<HogReport, Error> {
        self.stop.store(true, Ordering::Relaxed);
        let load = self.load;
        match self.handle.take() {
            Some(h) => h.join().map_err(|_| Error::Thread {
                what: "the hog thread",
                reason: format!("the {load} hog panicked"),
            }),
            None => Err(Error::Thread {
                what: "the hog thread",
                reason: "already joined".into(),
            }),
        }
    }
}

impl Drop for Hog {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// Body of the hog thread.
fn hog_main(
    load: Load,
    target: Option<usize>,
    max_run: Duration,
    stop: &AtomicBool,
    rounds: &AtomicU64,
) -> HogReport {
    let mut warnings = Vec::new();
    // A hog must never compete as real-time.
    if let Err(e) = set_thread_policy(SchedPolicy::Other, 0) {
        warnings.push(format!("SCHED_OTHER not granted ({e})"));
    }
    let (cpu, policy) = match target {
        Some(c) => match RtSetup::new().cpu(c).apply() {
            Ok(s) => {
                warnings.extend(s.report().warnings.iter().cloned());
                (s.report().cpu, s.report().policy)
            }
            Err(e) => {
                warnings.push(e.to_string());
                (None, SchedPolicy::Unknown(-1))
            }
        },
        None => {
            warnings.push("no CPU to pin to (loop not pinned, or no other core)".into());
            let report = RtSetup::new().apply().map(|s| s.report().policy);
            (None, report.unwrap_or(SchedPolicy::Unknown(-1)))
        }
    };
    let until =
        monotonic_ns().saturating_add(u64::try_from(max_run.as_nanos()).unwrap_or(u64::MAX));
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    while !stop.load(Ordering::Relaxed) && monotonic_ns() < until {
        // About a microsecond of integer work per round (xorshift), kept by black_box.
        for _ in 0..256 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
        }
        std::hint::black_box(x);
        rounds.fetch_add(1, Ordering::Relaxed);
    }
    HogReport {
        load,
        cpu,
        policy,
        rounds: rounds.load(Ordering::Relaxed),
        warnings,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_parse_with_units_and_reject_the_rest() {
        let ok = [
            ("1ms", Duration::from_millis(1)),
            ("50us", Duration::from_micros(50)),
            ("50µs", Duration::from_micros(50)),
            ("20s", Duration::from_secs(20)),
            ("0.2s", Duration::from_millis(200)),
            ("1.5ms", Duration::from_micros(1500)),
            (" 3 s ", Duration::from_secs(3)),
            ("0.001s", Duration::from_millis(1)),
            ("0us", Duration::ZERO),
            ("1m 30s", Duration::from_secs(90)),
            ("1h", Duration::from_secs(3600)),
        ];
        for (text, want) in ok {
            assert_eq!(parse_duration(text).unwrap(), want, "{text:?}");
        }
        let bad = [
            "",
            "ms",
            "10",
            "-1ms",
            "3 fortnights",
            "1e3us",
            "1..2ms",
            ".ms",
            "nan s",
            "1 m s",
            "1.5ns",
        ];
        for text in bad {
            assert!(
                matches!(parse_duration(text), Err(Error::Parse { .. })),
                "{text:?} parsed"
            );
        }
    }

    #[test]
    fn formatted_durations_read_back() {
        for d in [
            Duration::from_millis(1),
            Duration::from_micros(1500),
            Duration::from_secs(20),
            Duration::from_micros(37),
            Duration::from_secs(3600),
            Duration::from_nanos(1_000_000_007),
        ] {
            assert_eq!(parse_duration(&format_duration(d)).unwrap(), d);
        }
        assert_eq!(format_duration(Duration::from_micros(1500)), "1ms 500us");
        assert_eq!(format_duration(Duration::from_secs(3)), "3s");
        assert_eq!(format_duration(Duration::ZERO), "0s");
    }

    #[test]
    fn keywords_parse_and_print_alike() {
        for load in [Load::None, Load::OtherCore, Load::SameCore] {
            assert_eq!(load.to_string().parse::<Load>().unwrap(), load);
        }
        for tasks in [Tasks::None, Tasks::Control] {
            assert_eq!(tasks.to_string().parse::<Tasks>().unwrap(), tasks);
        }
        assert!("other".parse::<Load>().is_err());
        assert!("all".parse::<Tasks>().is_err());
    }

    #[test]
    fn options_reject_out_of_bounds_values() {
        let d = Options::default;
        let cases = [
            (
                Options {
                    period: Duration::ZERO,
                    ..d()
                },
                "period",
            ),
            (
                Options {
                    period: Duration::from_micros(9),
                    ..d()
                },
                "period",
            ),
            (
                Options {
                    period: Duration::from_nanos(1_000_500),
                    ..d()
                },
                "period",
            ),
            (
                Options {
                    period: Duration::from_millis(1001),
                    ..d()
                },
                "period",
            ),
            (
                Options {
                    duration: Duration::from_micros(999),
                    ..d()
                },
                "duration",
            ),
            (
                Options {
                    duration: Duration::from_secs(3601),
                    ..d()
                },
                "duration",
            ),
            (
                Options {
                    cpu: Some(1024),
                    ..d()
                },
                "cpu",
            ),
            (
                Options {
                    priority: 100,
                    ..d()
                },
                "priority",
            ),
            (
                Options {
                    spin_us: 1001,
                    ..d()
                },
                "spin_us",
            ),
            (
                Options {
                    cpu: None,
                    load: Load::OtherCore,
                    ..d()
                },
                "load",
            ),
            (
                Options {
                    cpu: None,
                    load: Load::SameCore,
                    ..d()
                },
                "load",
            ),
        ];
        for (opts, field) in cases {
            match opts.validate() {
                Err(Error::InvalidOption { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{opts:?}: expected InvalidOption({field}), got {other:?}"),
            }
        }
        assert!(d().validate().is_ok());
        assert!(
            Options {
                priority: 0,
                cpu: None,
                ..d()
            }
            .validate()
            .is_ok()
        );
    }

    #[test]
    fn options_read_from_toml_with_durations_as_text() {
        let o: Options = toml::from_str(
            "period = \"500us\"\nduration = \"3s\"\nmode = \"hybrid\"\nload = \"other-core\"",
        )
        .unwrap();
        assert_eq!(o.period, Duration::from_micros(500));
        assert_eq!(o.duration, Duration::from_secs(3));
        assert_eq!(o.mode, WaitMode::Hybrid);
        assert_eq!(o.load, Load::OtherCore);
        assert_eq!(o.expected_ticks(), 6000);
        assert!(toml::from_str::<Options>("period = \"1\"").is_err());
        assert!(toml::from_str::<Options>("perod = \"1ms\"").is_err());
        let back: Options = serde_json::from_str(&serde_json::to_string(&o).unwrap()).unwrap();
        assert_eq!(back, o);
    }

    #[test]
    fn options_map_to_the_setup_clock_and_executor() {
        let o = Options {
            priority: 0,
            spin_us: 20,
            mode: WaitMode::Hybrid,
            ..Default::default()
        };
        assert_eq!(o.rt_setup().fifo_priority, None);
        assert_eq!(o.rt_setup().cpu, Some(1));
        assert_eq!(
            o.clock_config(),
            RealClockConfig {
                mode: WaitMode::Hybrid,
                spin_us: 20
            }
        );
        let e = o.exec_config();
        assert_eq!(
            (e.period_us, e.overrun, e.grace_ticks),
            (1000, OverrunPolicy::LogOnly, 0)
        );
        assert_eq!(Options::default().rt_setup().fifo_priority, Some(80));
    }

    #[test]
    fn buckets_cover_every_sample_once_in_increasing_order() {
        let mut h = new_histogram();
        for v in [
            0u64,
            1,
            9,
            10,
            11,
            999,
            1000,
            20_000,
            20_000,
            5_000_000,
            2_000_000_000,
        ] {
            h.saturating_record(v);
        }
        let b = buckets_of(&h);
        assert_eq!(b.iter().map(|b| b.count).sum::<u64>(), h.len());
        assert_eq!(b[0].lower_ns, 0);
        assert!(b.windows(2).all(|w| w[0].upper_ns == w[1].lower_ns));
        assert!(b.iter().all(|b| b.lower_ns < b.upper_ns));
        let at = |ns: u64| {
            b.iter()
                .find(|b| (b.lower_ns..b.upper_ns).contains(&ns))
                .unwrap()
                .count
        };
        assert_eq!(at(20_000), 2);
        assert_eq!(at(5), 3); // 0, 1 and 9 below the first edge
        assert!(buckets_of(&new_histogram()).is_empty());
    }

    #[test]
    fn worst_ticks_keeps_the_latest_wake_ups_in_order() {
        let mut w = WorstTicks::new();
        for tick in 0..100u64 {
            w.offer(tick, (tick * 37) % 101);
        }
        let got = w.sorted();
        assert_eq!(got.len(), WORST_TICKS);
        let mut all: Vec<u64> = (0..100u64).map(|t| (t * 37) % 101).collect();
        all.sort_unstable_by(|a, b| b.cmp(a));
        let lat: Vec<u64> = got.iter().map(|t| t.wake_latency_ns).collect();
        assert_eq!(lat, all[..WORST_TICKS]);
        assert!(got.iter().all(|t| (t.tick * 37) % 101 == t.wake_latency_ns));
        let mut few = WorstTicks::new();
        few.offer(3, 5);
        assert_eq!(
            few.sorted(),
            vec![LateTick {
                tick: 3,
                wake_latency_ns: 5
            }]
        );
    }

    /// Ticks, histogram and percentiles agree. No timing assertion: only counts and order.
    #[test]
    fn a_short_real_clock_run_reports_consistent_figures_and_its_setup() {
        let opts = Options {
            duration: Duration::from_millis(200),
            mlock_all: false,
            ..Options::default()
        };
        let mut calls = 0;
        let r = run(&opts, |p| {
            calls += 1;
            assert!(p.ticks <= opts.expected_ticks());
        })
        .unwrap();
        assert_eq!(r.ticks, 200);
        assert!(!r.stopped_early);
        assert!(calls >= 1);
        for p in [&r.wake_latency, &r.exec] {
            assert_eq!(p.count, r.ticks);
            assert!(p.min_ns <= p.p50_ns && p.p50_ns <= p.p90_ns && p.p90_ns <= p.p99_ns);
            assert!(p.p99_ns <= p.p999_ns);
            // the percentiles are bucket edges (0.1 %) and may exceed the exact maximum by that
            assert!(p.p999_ns <= p.max_ns + p.max_ns / 500 + 1, "{p:?}");
        }
        assert_eq!(r.histogram.iter().map(|b| b.count).sum::<u64>(), r.ticks);
        assert_eq!(
            r.exec_histogram.iter().map(|b| b.count).sum::<u64>(),
            r.ticks
        );
        assert_eq!(r.tasks.len(), 1);
        assert_eq!(r.tasks[0].exec.count, r.ticks);
        assert!(r.wake_latency_over_1ms <= r.ticks);
        // the set-up is reported, and a shortfall is flagged, never hidden
        let fifo = r.setup.policy == SchedPolicy::Fifo && r.setup.priority == 80;
        assert!(fifo || r.degraded, "{:?}", r.setup);
        assert!(r.setup.warnings.is_empty() || r.degraded);
        assert!(r.hog.is_none());
        assert_eq!(r.wake_latency_no_catch_up.count + r.catch_up_ticks, r.ticks);
        assert!(r.catch_up_ticks <= r.overruns);
        assert!(r.wake_latency_no_catch_up.max_ns <= r.wake_latency.max_ns);
        assert_eq!(r.worst_ticks.len(), 10);
        assert_eq!(r.worst_ticks[0].wake_latency_ns, r.wake_latency.max_ns);
        let json = serde_json::to_value(&r).unwrap();
        assert_eq!(json["options"]["period"], "1ms");
        assert!(json["histogram"].as_array().is_some_and(|a| !a.is_empty()));
    }

    #[test]
    fn a_run_stops_early_on_the_flag() {
        let opts = Options {
            duration: Duration::from_secs(3600),
            priority: 0,
            cpu: None,
            mlock_all: false,
            hold_dma_latency: false,
            ..Options::default()
        };
        let stop = AtomicBool::new(true);
        let r = run_with(&opts, || Ok(EmptyLoad), Some(&stop), |_| {}).unwrap();
        assert!(r.stopped_early);
        assert_eq!(r.ticks, 0);
        assert!(r.histogram.is_empty());
        assert!(!r.degraded, "{:?}", r.setup);
    }

    #[test]
    fn control_tasks_need_a_load_and_a_failing_load_is_reported() {
        let opts = Options {
            tasks: Tasks::Control,
            ..Options::default()
        };
        assert!(matches!(run(&opts, |_| {}), Err(Error::NoControlLoop)));
        let opts = Options {
            priority: 0,
            cpu: None,
            mlock_all: false,
            ..Options::default()
        };
        let r = run_with(
            &opts,
            || Err::<EmptyLoad, _>("no scenario".into()),
            None,
            |_| {},
        );
        assert!(matches!(r, Err(Error::Load(m)) if m == "no scenario"));
    }

    #[test]
    fn a_hog_starts_runs_where_asked_and_stops() {
        assert!(
            Hog::start(Load::None, Some(0), Duration::from_secs(10))
                .unwrap()
                .is_none()
        );
        let cpus = allowed_cpus();
        let loop_cpu = cpus[0];
        for load in [Load::SameCore, Load::OtherCore] {
            let hog = Hog::start(load, Some(loop_cpu), Duration::from_secs(60))
                .unwrap()
                .unwrap();
            assert!(
                hog.wait_running(Duration::from_secs(10)),
                "{load} hog never ran"
            );
            let r = hog.stop().unwrap();
            assert!(r.rounds > 0);
            assert_eq!(r.policy, SchedPolicy::Other);
            match (load, cpus.get(1)) {
                (Load::SameCore, _) => assert_eq!(r.cpu, Some(loop_cpu), "{r:?}"),
                (_, Some(&other)) => assert_eq!(r.cpu, Some(other), "{r:?}"),
                (_, None) => assert!(!r.warnings.is_empty(), "{r:?}"),
            }
        }
    }

    #[test]
    fn a_hog_stops_on_its_own_after_its_bound_and_when_dropped() {
        let hog = Hog::start(
            Load::SameCore,
            Some(allowed_cpus()[0]),
            Duration::from_millis(20),
        )
        .unwrap()
        .unwrap();
        // nobody stops it: it must end by itself (polled for up to 10 s)
        let mut waited_ms = 0;
        while !hog.is_finished() && waited_ms < 10_000 {
            thread::sleep(Duration::from_millis(5));
            waited_ms += 5;
        }
        assert!(hog.is_finished(), "the hog ran past its bound");
        assert_eq!(hog.stop().unwrap().load, Load::SameCore);
        let hog = Hog::start(Load::OtherCore, Some(0), Duration::from_secs(60))
            .unwrap()
            .unwrap();
        assert!(hog.wait_running(Duration::from_secs(10)));
        drop(hog); // joins: the test would hang for 60 s otherwise, not forever
    }
}
