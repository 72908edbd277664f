//! The executor's timing statistics: what it measures each tick (wake-up latency, per-task
//! run counts and execution times, overruns), kept without allocating after start, and the
//! [`TimingReport`] built from them after the run.
//!
//! The report types are re-exported by [`crate::runtime::exec`], beside the executor that fills
//! them.

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

use crate::runtime::exec::{MAX_TASKS, Schedule};

/// Lowest value the histograms resolve, in ns (smaller values land in the lowest bucket).
const HIST_LOW_NS: u64 = 1;
/// Highest value the histograms track, in ns (1 s); larger values are saturated to it.
const HIST_HIGH_NS: u64 = 1_000_000_000;
/// Significant decimal digits of the histograms.
const HIST_SIGFIG: u8 = 3;

/// Summary of a histogram, in ns. All zero when nothing was recorded.
///
/// `count`, `min_ns` and `max_ns` are exact; the percentiles come from an HdrHistogram with
/// 3 significant digits, so they are the upper edge of a bucket no wider than 0.1 % of the
/// value. Samples above 1 s are counted as 1 s in the percentiles.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Percentiles {
    /// Number of samples.
    pub count: u64,
    /// Smallest sample.
    pub min_ns: u64,
    /// Median.
    pub p50_ns: u64,
    /// 90th percentile.
    pub p90_ns: u64,
    /// 99th percentile.
    pub p99_ns: u64,
    /// 99.9th percentile.
    pub p999_ns: u64,
    /// Largest sample.
    pub max_ns: u64,
}

/// Per-task figures on the executor's clock.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct TaskClockReport {
    /// Task name.
    pub name: &'static str,
    /// How many times it ran.
    pub runs: u64,
    /// Longest execution time on the executor's clock, ns.
    pub max_exec_ns: u64,
}

/// Figures measured on the executor's clock; bit-exact on a simulated clock.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ClockReport {
    /// Base period, ns.
    pub period_ns: u64,
    /// Ticks completed (including a tick that halted on overrun or task error).
    pub ticks: u64,
    /// Ticks that overran, grace period included.
    pub overruns: u64,
    /// Of those, ticks in the grace period.
    pub overruns_in_grace: u64,
    /// Longest run of consecutive overruns.
    pub max_consecutive_overruns: u64,
    /// Wake-up latency (wake - deadline).
    pub wake_latency: Percentiles,
    /// Per task, in declaration order.
    pub tasks: Vec<TaskClockReport>,
    /// `Some(tick)` when the executor halted (overrun policy or task error).
    pub halted_at_tick: Option<u64>,
}

/// Per-task wall-clock figures.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct TaskWallReport {
    /// Task name.
    pub name: &'static str,
    /// Execution time measured with `CLOCK_MONOTONIC`.
    pub exec: Percentiles,
}

/// Figures measured with the real `CLOCK_MONOTONIC`; differ between runs.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct WallReport {
    /// Per task, in declaration order.
    pub tasks: Vec<TaskWallReport>,
}

/// The run's timing, from [`Executor::report`](crate::runtime::exec::Executor::report).
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct TimingReport {
    /// Whether the executor's clock was simulated (then `clock` is reproducible).
    pub simulated_clock: bool,
    /// On the executor's clock.
    pub clock: ClockReport,
    /// On the wall clock.
    pub wall: WallReport,
}

/// The one histogram set-up of the bench: samples in ns from 1 ns to 1 s (larger ones are
/// counted as 1 s), 3 significant digits.
pub(crate) fn new_histogram() -> Histogram<u64> {
    // The bounds are constants that hdrhistogram accepts (low >= 1, high >= 2 * low,
    // sigfig <= 5), so this cannot fail.
    Histogram::new_with_bounds(HIST_LOW_NS, HIST_HIGH_NS, HIST_SIGFIG)
        .expect("constant histogram bounds are valid")
}

/// Samples in ns: a histogram for the percentiles and the exact smallest and largest sample
/// (which the histogram only keeps to 3 digits). Allocated when made; recording does not
/// allocate.
#[derive(Debug)]
pub(crate) struct Distribution {
    histogram: Histogram<u64>,
    min_ns: u64,
    max_ns: u64,
}

impl Distribution {
    /// No samples yet.
    pub(crate) fn new() -> Self {
        Distribution {
            histogram: new_histogram(),
            min_ns: u64::MAX,
            max_ns: 0,
        }
    }

    /// Adds one sample.
    pub(crate) fn record(&mut self, ns: u64) {
        self.histogram.saturating_record(ns);
        self.min_ns = self.min_ns.min(ns);
        self.max_ns = self.max_ns.max(ns);
    }

    /// The histogram of the samples.
    pub(crate) fn histogram(&self) -> &Histogram<u64> {
        &self.histogram
    }

    /// The summary; all zero when nothing was recorded.
    pub(crate) fn percentiles(&self) -> Percentiles {
        let h = &self.histogram;
        if h.is_empty() {
            return Percentiles::default();
        }
        Percentiles {
            count: h.len(),
            min_ns: self.min_ns,
            p50_ns: h.value_at_quantile(0.5),
            p90_ns: h.value_at_quantile(0.9),
            p99_ns: h.value_at_quantile(0.99),
            p999_ns: h.value_at_quantile(0.999),
            max_ns: self.max_ns,
        }
    }
}

/// What an executor has measured so far, apart from its own stepping state.
#[derive(Debug)]
pub(crate) struct TimingStats {
    overruns: u64,
    overruns_in_grace: u64,
    max_consecutive: u64,
    task_runs: [u64; MAX_TASKS],
    task_max_clock_ns: [u64; MAX_TASKS],
    wake_latency: Distribution,
    task_wall: Vec<Distribution>,
}

/// The executor's figures that [`TimingStats::report`] puts beside the measurements.
#[derive(Debug, Clone, Copy)]
pub(crate) struct RunFigures {
    /// Whether the executor's clock is simulated.
    pub(crate) simulated_clock: bool,
    /// Base period, ns.
    pub(crate) period_ns: u64,
    /// Ticks completed.
    pub(crate) ticks: u64,
    /// The tick the executor halted at, if it did.
    pub(crate) halted_at_tick: Option<u64>,
}

impl TimingStats {
    /// Nothing measured yet, for `tasks` tasks; allocates every histogram now.
    pub(crate) fn new(tasks: usize) -> Self {
        TimingStats {
            overruns: 0,
            overruns_in_grace: 0,
            max_consecutive: 0,
            task_runs: [0; MAX_TASKS],
            task_max_clock_ns: [0; MAX_TASKS],
            wake_latency: Distribution::new(),
            task_wall: (0..tasks).map(|_| Distribution::new()).collect(),
        }
    }

    /// A tick woke `ns` after its deadline.
    pub(crate) fn record_wake(&mut self, ns: u64) {
        self.wake_latency.record(ns);
    }

    /// Task `i` ran for `clock_ns` on the executor's clock and `wall_ns` on the wall clock
    /// (`None`: not timed there).
    pub(crate) fn record_task(&mut self, i: usize, clock_ns: u64, wall_ns: Option<u64>) {
        self.task_runs[i] += 1;
        self.task_max_clock_ns[i] = self.task_max_clock_ns[i].max(clock_ns);
        if let (Some(d), Some(ns)) = (self.task_wall.get_mut(i), wall_ns) {
            d.record(ns);
        }
    }

    /// A tick overran, the `consecutive`-th in a row; `in_grace` when in the grace period.
    pub(crate) fn record_overrun(&mut self, consecutive: u64, in_grace: bool) {
        self.overruns += 1;
        self.max_consecutive = self.max_consecutive.max(consecutive);
        if in_grace {
            self.overruns_in_grace += 1;
        }
    }

    /// The wake-up latency histogram (ns).
    pub(crate) fn wake_latency_histogram(&self) -> &Histogram<u64> {
        self.wake_latency.histogram()
    }

    /// The wall-clock execution-time histogram (ns) of task `i`.
    pub(crate) fn task_wall_histogram(&self, i: usize) -> Option<&Histogram<u64>> {
        self.task_wall.get(i).map(Distribution::histogram)
    }

    /// The report of a run of `schedule`. Allocates (call it after the run).
    pub(crate) fn report(&self, schedule: &Schedule, run: RunFigures) -> TimingReport {
        let names = schedule.tasks().iter().map(|t| t.name);
        TimingReport {
            simulated_clock: run.simulated_clock,
            clock: ClockReport {
                period_ns: run.period_ns,
                ticks: run.ticks,
                overruns: self.overruns,
                overruns_in_grace: self.overruns_in_grace,
                max_consecutive_overruns: self.max_consecutive,
                wake_latency: self.wake_latency.percentiles(),
                tasks: names
                    .clone()
                    .enumerate()
                    .map(|(i, name)| TaskClockReport {
                        name,
                        runs: self.task_runs[i],
                        max_exec_ns: self.task_max_clock_ns[i],
                    })
                    .collect(),
                halted_at_tick: run.halted_at_tick,
            },
            wall: WallReport {
                tasks: names
                    .zip(&self.task_wall)
                    .map(|(name, d)| TaskWallReport {
                        name,
                        exec: d.percentiles(),
                    })
                    .collect(),
            },
        }
    }
}
