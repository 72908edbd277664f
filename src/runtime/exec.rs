//! The deterministic fixed-step executor: schedule, clock, overrun policy and stepping. What it
//! measures is kept and reported by [`crate::runtime::stats`]; the report types are re-exported
//! here.

use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, Ordering};

use firmware_sim::util::time::SimTime;
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

use crate::runtime::clock::Clock;
use crate::runtime::clock::monotonic_ns;
pub use crate::runtime::stats::{
    ClockReport, Percentiles, TaskClockReport, TaskWallReport, TimingReport, WallReport,
};
use crate::runtime::stats::{RunFigures, TimingStats};

/// Most tasks a [`Schedule`] can hold (size of the per-tick arrays).
pub const MAX_TASKS: usize = 16;

/// Errors building a [`Schedule`] or validating an [`ExecConfig`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ExecConfigError {
    /// A configuration field is out of its bounds.
    #[error("invalid executor configuration: `{field}` = {value}: {reason}")]
    InvalidConfig {
        /// Name of the offending field, as spelled in the configuration file.
        field: &'static str,
        /// The rejected value, printed.
        value: String,
        /// What the bounds are.
        reason: &'static str,
    },
    /// A task declaration is invalid.
    #[error("invalid task `{name}`: {reason}")]
    InvalidTask {
        /// The task's name.
        name: &'static str,
        /// What was wrong and what to do.
        reason: String,
    },
}

/// Errors while running ticks.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExecError<E: std::error::Error + 'static> {
    /// A task returned an error; the executor halted after that task (later tasks of the tick
    /// did not run).
    #[error("task `{name}` failed at tick {tick}: {source}")]
    Task {
        /// The failing task.
        task: TaskId,
        /// Its name.
        name: &'static str,
        /// The tick it failed in.
        tick: u64,
        /// The task's error.
        #[source]
        source: E,
    },
    /// The overrun policy halted the run after this tick.
    #[error(
        "halted by the overrun policy {policy:?} at tick {tick} after {consecutive} consecutive \
         overrun(s); lengthen the period, lighten the tasks, or relax `overrun`"
    )]
    Overrun {
        /// The tick that overran last.
        tick: u64,
        /// Consecutive overruns up to and including that tick.
        consecutive: u64,
        /// The policy that halted.
        policy: OverrunPolicy,
    },
    /// The executor had already halted; build a new one to run again.
    #[error("the executor halted at tick {tick}; build a new executor to run again")]
    Halted {
        /// The tick the executor halted in.
        tick: u64,
    },
}

/// What to do when a tick's work finishes after the next tick's deadline.
///
/// In a configuration file: `overrun = "halt_on_first"`, `overrun = "log_only"` or
/// `overrun = { tolerate_consecutive = 5 }`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OverrunPolicy {
    /// Halt on the first overrun after the grace period.
    HaltOnFirst,
    /// Halt when more than N ticks in a row overran (N overruns in a row are tolerated).
    /// N >= 1; use `halt_on_first` for zero.
    TolerateConsecutive(u32),
    /// Never halt; count and report overruns.
    LogOnly,
}

impl Default for OverrunPolicy {
    /// Tolerate 20 in a row: this kind of virtual machine stalls for 4-10 ms a few times per
    /// 20 s from outside the guest, which a catch-up of that many ticks absorbs.
    fn default() -> Self {
        OverrunPolicy::TolerateConsecutive(20)
    }
}

impl core::fmt::Display for OverrunPolicy {
    /// The command-line form [`OverrunPolicy::from_str`](core::str::FromStr) reads back.
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            OverrunPolicy::HaltOnFirst => f.write_str("halt_on_first"),
            OverrunPolicy::TolerateConsecutive(n) => write!(f, "tolerate:{n}"),
            OverrunPolicy::LogOnly => f.write_str("log_only"),
        }
    }
}

impl core::str::FromStr for OverrunPolicy {
    type Err = String;

    /// `halt_on_first`, `log_only` or `tolerate:N` (N consecutive overruns tolerated,
    /// 1..=1000000), as `--overrun` takes them.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "halt_on_first" => Ok(OverrunPolicy::HaltOnFirst),
            "log_only" => Ok(OverrunPolicy::LogOnly),
            _ => {
                let bad = || {
                    format!("`{s}`: expected halt_on_first, log_only or tolerate:N (N 1..=1000000)")
                };
                let n: u32 = s
                    .strip_prefix("tolerate:")
                    .ok_or_else(bad)?
                    .parse()
                    .map_err(|_| bad())?;
                if (1..=1_000_000).contains(&n) {
                    Ok(OverrunPolicy::TolerateConsecutive(n))
                } else {
                    Err(bad())
                }
            }
        }
    }
}

/// Executor configuration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExecConfig {
    /// Base period (one tick) in microseconds. Default 1000 (1 kHz); bounds 10..=1_000_000.
    pub period_us: u64,
    /// Overrun policy. Default `{ tolerate_consecutive = 20 }`; N of `tolerate_consecutive`
    /// is 1..=1_000_000.
    pub overrun: OverrunPolicy,
    /// Start-up grace period in ticks: overruns in ticks `0..grace_ticks` are counted (also
    /// separately, see [`ClockReport::overruns_in_grace`]) but never halt, while caches and
    /// page tables warm up. A run of consecutive overruns that starts in the grace period
    /// still counts toward `tolerate_consecutive` once it has ended. Default 100; bounds
    /// 0..=10_000_000.
    pub grace_ticks: u64,
}

impl Default for ExecConfig {
    fn default() -> Self {
        ExecConfig {
            period_us: 1000,
            overrun: OverrunPolicy::default(),
            grace_ticks: 100,
        }
    }
}

impl ExecConfig {
    /// Reject out-of-bounds values, naming the field.
    pub fn validate(&self) -> Result<(), ExecConfigError> {
        if !(10..=1_000_000).contains(&self.period_us) {
            return Err(ExecConfigError::InvalidConfig {
                field: "period_us",
                value: self.period_us.to_string(),
                reason: "must be 10..=1000000 us (100 kHz down to 1 Hz)",
            });
        }
        if let OverrunPolicy::TolerateConsecutive(n) = self.overrun {
            if !(1..=1_000_000).contains(&n) {
                return Err(ExecConfigError::InvalidConfig {
                    field: "overrun",
                    value: format!("tolerate_consecutive = {n}"),
                    reason: "N must be 1..=1000000; use \"halt_on_first\" for 0",
                });
            }
        }
        if self.grace_ticks > 10_000_000 {
            return Err(ExecConfigError::InvalidConfig {
                field: "grace_ticks",
                value: self.grace_ticks.to_string(),
                reason: "must be at most 10000000 ticks",
            });
        }
        Ok(())
    }

    /// The base period in nanoseconds.
    pub fn period_ns(&self) -> u64 {
        self.period_us * 1_000
    }
}

/// Index of a task in its [`Schedule`], in declaration order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct TaskId(u8);

impl TaskId {
    /// Position in declaration order (0-based), also the index into per-task arrays.
    pub fn index(self) -> usize {
        usize::from(self.0)
    }
}

/// One declared task.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct TaskSpec {
    /// Name, unique within the schedule; used in reports and errors.
    pub name: &'static str,
    /// Period in base ticks, >= 1.
    pub period_ticks: u32,
    /// Phase in base ticks, `< period_ticks`: the task runs in ticks `k` with
    /// `k % period_ticks == phase_ticks`.
    pub phase_ticks: u32,
}

impl TaskSpec {
    /// Whether the task runs in tick `tick`.
    pub fn is_due(&self, tick: u64) -> bool {
        tick % u64::from(self.period_ticks) == u64::from(self.phase_ticks)
    }
}

/// The tasks, in the order they run within a tick.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Schedule {
    tasks: Vec<TaskSpec>,
}

impl Schedule {
    /// An empty schedule.
    pub fn new() -> Self {
        Self::default()
    }

    /// Declare a task that runs every `period_ticks` base ticks, in ticks where
    /// `tick % period_ticks == phase_ticks`; it runs after every task declared before it.
    ///
    /// Errors when the period is 0, the phase is not below the period, the name is empty or
    /// taken, or there are already [`MAX_TASKS`] tasks.
    pub fn add(
        &mut self,
        name: &'static str,
        period_ticks: u32,
        phase_ticks: u32,
    ) -> Result<TaskId, ExecConfigError> {
        let invalid = |reason: String| ExecConfigError::InvalidTask { name, reason };
        if name.is_empty() {
            return Err(invalid("the name is empty; give every task a name".into()));
        }
        if self.tasks.iter().any(|t| t.name == name) {
            return Err(invalid(
                "the name is already taken; names must be unique".into(),
            ));
        }
        if period_ticks == 0 {
            return Err(invalid("period_ticks is 0; it must be at least 1".into()));
        }
        if phase_ticks >= period_ticks {
            return Err(invalid(format!(
                "phase_ticks {phase_ticks} must be below period_ticks {period_ticks}"
            )));
        }
        if self.tasks.len() >= MAX_TASKS {
            return Err(invalid(format!(
                "a schedule holds at most {MAX_TASKS} tasks; merge some"
            )));
        }
        let id = TaskId(self.tasks.len() as u8);
        self.tasks.push(TaskSpec {
            name,
            period_ticks,
            phase_ticks,
        });
        Ok(id)
    }

    /// Builder form of [`Schedule::add`], for schedules whose ids are known constants.
    pub fn with(
        mut self,
        name: &'static str,
        period_ticks: u32,
        phase_ticks: u32,
    ) -> Result<Self, ExecConfigError> {
        self.add(name, period_ticks, phase_ticks)?;
        Ok(self)
    }

    /// The tasks in declaration (= run) order.
    pub fn tasks(&self) -> &[TaskSpec] {
        &self.tasks
    }

    /// The task with this id, if it belongs to this schedule.
    pub fn task(&self, id: TaskId) -> Option<&TaskSpec> {
        self.tasks.get(id.index())
    }

    /// The id of the task named `name`.
    pub fn id(&self, name: &str) -> Option<TaskId> {
        self.tasks
            .iter()
            .position(|t| t.name == name)
            .map(|i| TaskId(i as u8))
    }

    /// Number of tasks.
    pub fn len(&self) -> usize {
        self.tasks.len()
    }

    /// Whether there are no tasks.
    pub fn is_empty(&self) -> bool {
        self.tasks.is_empty()
    }
}

/// The bench's state, driven by the executor.
///
/// One struct owns everything (controller, bus, device, recorder rings); the executor calls
/// `run_task` for each due task in declaration order.
pub trait System {
    /// The error a task can fail with; `std::convert::Infallible` if none.
    type Error: std::error::Error + 'static;

    /// Run `task` for tick `tick`. `now` is the tick's nominal time, its deadline
    /// `start + tick * period` on the executor's clock: exact multiples of the period, the
    /// same on a simulated and a real clock. The actual wake-up time is in the tick's
    /// [`TickTiming`].
    fn run_task(&mut self, task: TaskId, now: SimTime, tick: u64) -> Result<(), Self::Error>;
}

/// Per-tick timing measured on the executor's clock; bit-exact on a simulated clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct ClockTick {
    /// Tick index, from 0.
    pub tick: u64,
    /// Absolute deadline of the tick (its nominal time).
    pub deadline: SimTime,
    /// When the executor woke for it.
    pub wake: SimTime,
    /// `wake - deadline` in ns.
    pub wake_latency_ns: u64,
    /// When the tick's last task returned.
    pub finish: SimTime,
    /// Whether `finish` is after the next tick's deadline.
    pub overrun: bool,
    /// Consecutive overruns up to and including this tick (0 when this tick did not overrun).
    pub consecutive_overruns: u64,
    /// Bit `i` set when task `i` ran in this tick.
    pub ran_mask: u32,
    /// Execution time of each task on the executor's clock in ns, by task index (0 when it
    /// did not run). On a simulated clock this is the simulated time the task advanced.
    pub exec_ns: [u64; MAX_TASKS],
}

impl ClockTick {
    /// Whether `task` ran in this tick.
    pub fn ran(&self, task: TaskId) -> bool {
        task.index() < MAX_TASKS && self.ran_mask & (1 << task.index()) != 0
    }
}

/// Per-tick execution times measured with the real `CLOCK_MONOTONIC`; never deterministic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct WallTick {
    /// Wall-clock execution time of each task in ns, by task index (0 when it did not run).
    pub exec_ns: [u64; MAX_TASKS],
}

/// Everything measured about one tick, handed back by [`Executor::step`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct TickTiming {
    /// Measured on the executor's clock: deterministic on a simulated clock.
    pub clock: ClockTick,
    /// Measured on the wall clock: differs between runs.
    pub wall: WallTick,
}

/// When [`Executor::run_until`] stops (whichever comes first).
#[derive(Debug, Clone, Copy, Default)]
pub struct StopWhen<'a> {
    ticks: Option<u64>,
    before: Option<SimTime>,
    flag: Option<&'a AtomicBool>,
}

impl<'a> StopWhen<'a> {
    /// Never stop on its own (only on a flag, the callback or an error).
    pub fn never() -> Self {
        Self::default()
    }

    /// Stop after `n` ticks run by this call.
    pub fn ticks(n: u64) -> Self {
        Self::default().or_ticks(n)
    }

    /// Stop before the first tick whose deadline is at or after `t` (so `before(1 s)` from a
    /// fresh executor at 1 ms runs ticks 0..1000).
    pub fn before(t: SimTime) -> Self {
        Self::default().or_before(t)
    }

    /// Also stop after `n` ticks.
    pub fn or_ticks(mut self, n: u64) -> Self {
        self.ticks = Some(n);
        self
    }

    /// Also stop before the first tick due at or after `t`.
    pub fn or_before(mut self, t: SimTime) -> Self {
        self.before = Some(t);
        self
    }

    /// Also stop, before the next tick, once `flag` is true (e.g. set by a Ctrl-C handler).
    pub fn or_flag(mut self, flag: &'a AtomicBool) -> Self {
        self.flag = Some(flag);
        self
    }
}

/// Why [`Executor::run_until`] returned normally.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// The tick count was reached.
    Ticks,
    /// The next tick would have been due at or after the stop time.
    Time,
    /// The external stop flag was set.
    Flag,
    /// The per-tick callback returned `ControlFlow::Break`.
    Callback,
}

/// The fixed-step executor.
///
/// Time is cut into ticks of one base period (1 ms by default). Tick `k` is due at
/// `start + k * period` on the executor's [`Clock`]. For each tick the executor
///
/// 1. sleeps until the tick's absolute deadline and measures the wake-up latency
///    (actual wake minus deadline),
/// 2. runs every task that is due in this tick, in the fixed order of their declaration in the
///    [`Schedule`], measuring each one's execution time,
/// 3. detects an overrun: the tick's work finished after the *next* tick's deadline,
/// 4. applies the [`OverrunPolicy`] and hands back a [`TickTiming`] for the caller to record.
///
/// A late tick is never skipped: the following ticks are run back to back until the loop has
/// caught up, so tick `k` always means nominal time `k * period`: a task sees exact multiples
/// of its period as its time whatever the jitter, and a run has as many ticks as its span
/// holds periods.
///
/// The bench's state lives in one user struct implementing [`System`]; the executor calls
/// [`System::run_task`] with the task's [`TaskId`]. The tick path allocates nothing and uses
/// no trait objects: histograms are allocated when the executor is built and per-tick figures
/// live in fixed-size arrays of [`MAX_TASKS`] entries.
///
/// # Two kinds of timing
///
/// Everything in [`ClockTick`] and [`ClockReport`] is measured on the executor's clock: on a
/// [`SimClock`](crate::runtime::clock::SimClock) it is simulated time and reproducible bit for bit (a task
/// "takes" time only if it moves the clock). Task execution times measured with the real
/// `CLOCK_MONOTONIC` are in [`WallTick`] and [`WallReport`], kept apart because they differ from
/// run to run whatever the clock.
///
/// # Example
///
/// ```
/// use std::ops::ControlFlow;
/// use hilbench::firmware_sim::{CanFrame, SimTime};
/// use hilbench::can::CanBus;
/// use hilbench::can::virtual_bus::{EndpointId, VirtualBus, VirtualBusConfig};
/// use hilbench::runtime::clock::SimClock;
/// use hilbench::runtime::exec::{ExecConfig, Executor, Schedule, StopWhen, System, TaskId};
///
/// struct Bench {
///     bus: VirtualBus,
///     replies: u64,
/// }
///
/// impl System for Bench {
///     type Error = std::convert::Infallible;
///     fn run_task(&mut self, task: TaskId, now: SimTime, tick: u64) -> Result<(), Self::Error> {
///         match task.index() {
///             0 => self.bus.advance(now),
///             1 => {
///                 // the controller, every 2nd tick: count replies, send a request
///                 let mut ep = self.bus.endpoint(EndpointId::CONTROLLER);
///                 while let Ok(Some(_reply)) = ep.receive() {
///                     self.replies += 1;
///                 }
///                 let request = CanFrame::standard(0x100, &[tick as u8]).unwrap();
///                 let _ = ep.transmit(&request);
///             }
///             _ => {
///                 // the device: answer every request
///                 let mut ep = self.bus.endpoint(EndpointId::DEVICE);
///                 while let Ok(Some(rx)) = ep.receive() {
///                     let reply = CanFrame::standard(0x180, rx.frame.data()).unwrap();
///                     let _ = ep.transmit(&reply);
///                 }
///             }
///         }
///         Ok(())
///     }
/// }
///
/// let schedule = Schedule::new()
///     .with("bus", 1, 0)
///     .and_then(|s| s.with("controller", 2, 0))
///     .and_then(|s| s.with("device", 1, 0))
///     .unwrap();
/// let bus = VirtualBus::new(&VirtualBusConfig { latency_ticks: 1, ..Default::default() }).unwrap();
/// let mut bench = Bench { bus, replies: 0 };
/// let (clock, _handle) = SimClock::mock();
/// let mut exec = Executor::new(clock, schedule, ExecConfig::default()).unwrap();
/// exec.run_until(&mut bench, StopWhen::before(SimTime::from_millis(100)), |_, tick| {
///     assert!(!tick.clock.overrun);
///     ControlFlow::Continue(())
/// })
/// .unwrap();
/// let report = exec.report();
/// assert_eq!(report.clock.ticks, 100);
/// assert_eq!(report.clock.tasks[1].runs, 50);
/// // request at tick 2k, seen by the device at 2k+1, reply seen by the controller at 2k+2
/// assert_eq!(bench.replies, 49);
/// ```
#[derive(Debug)]
pub struct Executor<C: Clock> {
    clock: C,
    schedule: Schedule,
    config: ExecConfig,
    period_ns: u64,
    start: SimTime,
    started: bool,
    next_tick: u64,
    halted_at: Option<u64>,
    /// Overruns in a row up to the last tick, for the [`OverrunPolicy`].
    consecutive: u64,
    stats: TimingStats,
    last: Option<TickTiming>,
    /// Whether each task's run is also timed on the wall clock (two clock reads a task).
    wall_timing: bool,
}

impl<C: Clock> Executor<C> {
    /// An executor over `clock` running `schedule`; allocates all histograms now.
    pub fn new(clock: C, schedule: Schedule, config: ExecConfig) -> Result<Self, ExecConfigError> {
        config.validate()?;
        Ok(Executor {
            stats: TimingStats::new(schedule.len()),
            clock,
            period_ns: config.period_ns(),
            schedule,
            config,
            start: SimTime::ZERO,
            started: false,
            next_tick: 0,
            halted_at: None,
            consecutive: 0,
            last: None,
            wall_timing: true,
        })
    }

    /// Turns timing each task on the wall clock off (`false`) or on (the default). Off, a
    /// task's wall time is 0 in [`TickTiming`] and the report's wall figures hold no samples;
    /// the executor's own clock figures (overruns, execution times on its clock) are
    /// unchanged. For batches of simulated runs, where nobody reads a task's wall time and
    /// its two clock reads a task are a few per cent of a tick.
    pub fn set_wall_timing(&mut self, on: bool) {
        self.wall_timing = on;
    }

    /// The clock.
    pub fn clock(&self) -> &C {
        &self.clock
    }

    /// The schedule.
    pub fn schedule(&self) -> &Schedule {
        &self.schedule
    }

    /// The configuration.
    pub fn config(&self) -> &ExecConfig {
        &self.config
    }

    /// Index of the next tick to run (= ticks completed so far).
    pub fn next_tick(&self) -> u64 {
        self.next_tick
    }

    /// Deadline of tick `tick`: `start + tick * period`, where `start` is the clock's time
    /// when the first tick ran (or now, before that). Saturates at `u64::MAX` ns.
    pub fn deadline(&self, tick: u64) -> SimTime {
        let start = if self.started {
            self.start
        } else {
            self.clock.now()
        };
        SimTime(
            start
                .as_nanos()
                .saturating_add(tick.saturating_mul(self.period_ns)),
        )
    }

    /// The last tick's timing, also when it ended in an error (then it holds what was measured
    /// up to the error).
    pub fn last_tick(&self) -> Option<&TickTiming> {
        self.last.as_ref()
    }

    /// `Some(tick)` once the executor has halted.
    pub fn halted_at(&self) -> Option<u64> {
        self.halted_at
    }

    /// Run one tick: wait for its deadline, run the due tasks, check for an overrun.
    ///
    /// Returns the tick's timing, or an error when a task failed or the overrun policy halted
    /// (the timing is then in [`Executor::last_tick`]). After an error every call returns
    /// [`ExecError::Halted`]. Does not allocate.
    pub fn step<S: System>(&mut self, sys: &mut S) -> Result<TickTiming, ExecError<S::Error>> {
        if let Some(tick) = self.halted_at {
            return Err(ExecError::Halted { tick });
        }
        if !self.started {
            self.clock.start_run();
            self.start = self.clock.now();
            self.started = true;
        }
        let mut timing = self.wake(self.next_tick);
        if let Err(e) = self.run_due_tasks(sys, &mut timing) {
            timing.clock.finish = self.clock.now();
            self.last = Some(timing);
            self.next_tick = timing.clock.tick + 1;
            self.halted_at = Some(timing.clock.tick);
            return Err(e);
        }
        self.finish_tick(timing)
    }

    /// Sleeps until the deadline of `tick` and records how late it woke; the tick's timing
    /// so far.
    fn wake(&mut self, tick: u64) -> TickTiming {
        let deadline = self.deadline(tick);
        let wake = self.clock.sleep_until(deadline);
        let wake_latency_ns = wake.as_nanos().saturating_sub(deadline.as_nanos());
        self.stats.record_wake(wake_latency_ns);
        TickTiming {
            clock: ClockTick {
                tick,
                deadline,
                wake,
                wake_latency_ns,
                finish: wake,
                overrun: false,
                consecutive_overruns: 0,
                ran_mask: 0,
                exec_ns: [0; MAX_TASKS],
            },
            wall: WallTick::default(),
        }
    }

    /// Runs the tasks due in the tick, in declaration order, measuring each; stops at the
    /// first that fails.
    fn run_due_tasks<S: System>(
        &mut self,
        sys: &mut S,
        timing: &mut TickTiming,
    ) -> Result<(), ExecError<S::Error>> {
        let (tick, deadline) = (timing.clock.tick, timing.clock.deadline);
        for (i, spec) in self.schedule.tasks.iter().enumerate() {
            if !spec.is_due(tick) {
                continue;
            }
            let id = TaskId(i as u8);
            let clock_before = self.clock.now();
            let wall_before = self.wall_timing.then(monotonic_ns);
            let result = sys.run_task(id, deadline, tick);
            let wall_ns = wall_before.map(|t| monotonic_ns().saturating_sub(t));
            let clock_ns = self
                .clock
                .now()
                .as_nanos()
                .saturating_sub(clock_before.as_nanos());
            timing.clock.ran_mask |= 1 << i;
            timing.clock.exec_ns[i] = clock_ns;
            timing.wall.exec_ns[i] = wall_ns.unwrap_or(0);
            self.stats.record_task(i, clock_ns, wall_ns);
            result.map_err(|source| ExecError::Task {
                task: id,
                name: spec.name,
                tick,
                source,
            })?;
        }
        Ok(())
    }

    /// Ends a tick whose tasks all ran: detects an overrun and applies the overrun policy.
    fn finish_tick<E: std::error::Error + 'static>(
        &mut self,
        mut timing: TickTiming,
    ) -> Result<TickTiming, ExecError<E>> {
        let tick = timing.clock.tick;
        let finish = self.clock.now();
        let next_deadline = timing
            .clock
            .deadline
            .as_nanos()
            .saturating_add(self.period_ns);
        let overrun = finish.as_nanos() > next_deadline;
        let in_grace = tick < self.config.grace_ticks;
        if overrun {
            self.consecutive += 1;
            self.stats.record_overrun(self.consecutive, in_grace);
        } else {
            self.consecutive = 0;
        }
        timing.clock.finish = finish;
        timing.clock.overrun = overrun;
        timing.clock.consecutive_overruns = self.consecutive;
        self.last = Some(timing);
        self.next_tick = tick + 1;
        if overrun && !in_grace && self.policy_halts() {
            self.halted_at = Some(tick);
            return Err(ExecError::Overrun {
                tick,
                consecutive: self.consecutive,
                policy: self.config.overrun,
            });
        }
        Ok(timing)
    }

    /// Whether the overrun policy halts after an overrun outside the grace period, given the
    /// overruns in a row so far.
    fn policy_halts(&self) -> bool {
        match self.config.overrun {
            OverrunPolicy::HaltOnFirst => true,
            OverrunPolicy::TolerateConsecutive(n) => self.consecutive > u64::from(n),
            OverrunPolicy::LogOnly => false,
        }
    }

    /// Run ticks until `stop` says so, `on_tick` returns `ControlFlow::Break(())`, or an error.
    ///
    /// `on_tick` gets the system and each completed tick's timing (to record it, or to stop on
    /// a condition). Stop conditions are checked before each tick. Does not allocate beyond
    /// what `on_tick` does.
    pub fn run_until<S, F>(
        &mut self,
        sys: &mut S,
        stop: StopWhen<'_>,
        mut on_tick: F,
    ) -> Result<StopReason, ExecError<S::Error>>
    where
        S: System,
        F: FnMut(&mut S, &TickTiming) -> ControlFlow<()>,
    {
        let mut ran: u64 = 0;
        loop {
            if stop.ticks.is_some_and(|n| ran >= n) {
                return Ok(StopReason::Ticks);
            }
            if stop
                .before
                .is_some_and(|t| self.deadline(self.next_tick) >= t)
            {
                return Ok(StopReason::Time);
            }
            if stop.flag.is_some_and(|f| f.load(Ordering::Relaxed)) {
                return Ok(StopReason::Flag);
            }
            let timing = self.step(sys)?;
            ran += 1;
            if on_tick(sys, &timing).is_break() {
                return Ok(StopReason::Callback);
            }
        }
    }

    /// The timing so far. Allocates (call it after the run).
    pub fn report(&self) -> TimingReport {
        let run = RunFigures {
            simulated_clock: self.clock.is_simulated(),
            period_ns: self.period_ns,
            ticks: self.next_tick,
            halted_at_tick: self.halted_at,
        };
        self.stats.report(&self.schedule, run)
    }

    /// The wake-up latency histogram (ns), for callers that want more than [`Percentiles`].
    pub fn wake_latency_histogram(&self) -> &Histogram<u64> {
        self.stats.wake_latency_histogram()
    }

    /// The wall-clock execution-time histogram (ns) of `task`.
    pub fn task_wall_histogram(&self, task: TaskId) -> Option<&Histogram<u64>> {
        self.stats.task_wall_histogram(task.index())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runtime::clock::RealClock;
    use crate::runtime::clock::RealClockConfig;
    use crate::runtime::clock::SimClock;
    use crate::runtime::clock::SimClockHandle;
    use std::convert::Infallible;
    use std::time::Duration;

    /// Records (tick, task, now) for every call; optionally "takes" simulated time.
    struct Tracer {
        trace: Vec<(u64, usize, SimTime)>,
        handle: Option<SimClockHandle>,
        /// Simulated time each task takes, by task index, for ticks in `slow_ticks`.
        cost: [Duration; MAX_TASKS],
        slow_ticks: std::ops::Range<u64>,
    }

    impl Tracer {
        fn new() -> Self {
            Tracer {
                trace: Vec::new(),
                handle: None,
                cost: [Duration::ZERO; MAX_TASKS],
                slow_ticks: 0..0,
            }
        }

        /// Task 0 takes `cost` of simulated time in `ticks`.
        fn slow(handle: SimClockHandle, cost: Duration, ticks: std::ops::Range<u64>) -> Self {
            let mut t = Tracer::new();
            t.handle = Some(handle);
            t.cost[0] = cost;
            t.slow_ticks = ticks;
            t
        }
    }

    impl System for Tracer {
        type Error = Infallible;
        fn run_task(&mut self, task: TaskId, now: SimTime, tick: u64) -> Result<(), Infallible> {
            self.trace.push((tick, task.index(), now));
            if let Some(h) = &self.handle {
                if self.slow_ticks.contains(&tick) {
                    h.advance(self.cost[task.index()]);
                }
            }
            Ok(())
        }
    }

    /// Runs `n` ticks (fewer on an error).
    fn run_ticks<C: Clock, S: System>(
        exec: &mut Executor<C>,
        sys: &mut S,
        n: u64,
    ) -> Result<StopReason, ExecError<S::Error>> {
        exec.run_until(sys, StopWhen::ticks(n), |_, _| ControlFlow::Continue(()))
    }

    fn three_tasks() -> Schedule {
        Schedule::new()
            .with("every", 1, 0)
            .and_then(|s| s.with("odd", 2, 1))
            .and_then(|s| s.with("third", 3, 0))
            .unwrap()
    }

    fn cfg(overrun: OverrunPolicy, grace_ticks: u64) -> ExecConfig {
        ExecConfig {
            period_us: 1000,
            overrun,
            grace_ticks,
        }
    }

    #[test]
    fn tasks_run_at_their_period_and_phase_in_declaration_order() {
        let (clock, _h) = SimClock::mock();
        let mut exec = Executor::new(clock, three_tasks(), ExecConfig::default()).unwrap();
        let mut sys = Tracer::new();
        for _ in 0..6 {
            exec.step(&mut sys).unwrap();
        }
        let ms = SimTime::from_millis;
        let expected = vec![
            (0, 0, ms(0)),
            (0, 2, ms(0)),
            (1, 0, ms(1)),
            (1, 1, ms(1)),
            (2, 0, ms(2)),
            (3, 0, ms(3)),
            (3, 1, ms(3)),
            (3, 2, ms(3)),
            (4, 0, ms(4)),
            (5, 0, ms(5)),
            (5, 1, ms(5)),
        ];
        assert_eq!(sys.trace, expected);
    }

    #[test]
    fn sim_clock_run_is_reproducible_and_takes_no_simulated_slack() {
        let run = || {
            let (clock, handle) = SimClock::mock();
            let mut exec =
                Executor::new(clock, three_tasks(), cfg(OverrunPolicy::LogOnly, 0)).unwrap();
            let mut sys = Tracer::slow(handle, Duration::from_micros(1500), 10..12);
            let mut ticks = Vec::new();
            let reason = exec
                .run_until(
                    &mut sys,
                    StopWhen::before(SimTime::from_millis(100)),
                    |_, t| {
                        ticks.push(t.clock);
                        ControlFlow::Continue(())
                    },
                )
                .unwrap();
            assert_eq!(reason, StopReason::Time);
            (ticks, sys.trace, exec.report().clock)
        };
        let a = run();
        let b = run();
        assert_eq!(a, b);
        assert_eq!(a.0.len(), 100);
        assert!(a.2.overruns > 0, "the slow ticks must show up");
    }

    /// Not a speed measurement: 10 simulated seconds must not be slept through. The bound is
    /// half the simulated span, so it only fails if the simulated clock really waits.
    #[test]
    fn sim_clock_reaches_the_end_without_sleeping() {
        // The simulated clock jumps to each deadline: after the run its time is exactly the
        // last deadline, whatever the wall clock did (no wall-clock assertion).
        let (clock, _h) = SimClock::mock();
        let config = ExecConfig {
            period_us: 100_000,
            ..ExecConfig::default()
        };
        let mut exec = Executor::new(clock, three_tasks(), config).unwrap();
        exec.run_until(
            &mut Tracer::new(),
            StopWhen::before(SimTime::from_millis(10_000)),
            |_, _| ControlFlow::Continue(()),
        )
        .unwrap();
        assert_eq!(exec.next_tick(), 100);
        assert_eq!(exec.clock().now(), SimTime::from_millis(9_900));
        assert_eq!(exec.report().clock.wake_latency.max_ns, 0);
    }

    #[test]
    fn halt_on_first_halts_at_the_first_overrun_after_grace() {
        let (clock, handle) = SimClock::mock();
        let mut exec =
            Executor::new(clock, three_tasks(), cfg(OverrunPolicy::HaltOnFirst, 0)).unwrap();
        let mut sys = Tracer::slow(handle, Duration::from_micros(1001), 5..6);
        let err = run_ticks(&mut exec, &mut sys, 100).unwrap_err();
        assert!(
            matches!(
                err,
                ExecError::Overrun {
                    tick: 5,
                    consecutive: 1,
                    ..
                }
            ),
            "{err:?}"
        );
        assert_eq!(exec.halted_at(), Some(5));
        assert!(exec.last_tick().unwrap().clock.overrun);
        assert!(matches!(
            exec.step(&mut sys),
            Err(ExecError::Halted { tick: 5 })
        ));
        let r = exec.report().clock;
        assert_eq!((r.ticks, r.overruns, r.halted_at_tick), (6, 1, Some(5)));
    }

    #[test]
    fn finishing_exactly_at_the_next_deadline_is_not_an_overrun() {
        let (clock, handle) = SimClock::mock();
        let mut exec =
            Executor::new(clock, three_tasks(), cfg(OverrunPolicy::HaltOnFirst, 0)).unwrap();
        let mut sys = Tracer::slow(handle, Duration::from_micros(1000), 0..50);
        run_ticks(&mut exec, &mut sys, 50).unwrap();
        assert_eq!(exec.report().clock.overruns, 0);
    }

    #[test]
    fn tolerate_consecutive_halts_only_on_the_n_plus_first_in_a_row() {
        // Each slow tick takes 2 ms, so during the slow window every tick overruns; afterwards
        // the loop catches up within a few ticks.
        let (clock, handle) = SimClock::mock();
        let policy = OverrunPolicy::TolerateConsecutive(3);
        let mut exec = Executor::new(clock, three_tasks(), cfg(policy, 0)).unwrap();
        // Two slow ticks: 10 finishes at 12 ms (> 11), 11 wakes at 12 and finishes at 14
        // (> 12), 12 wakes and finishes at 14 (> 13), 13 finishes at 14 = its next deadline.
        // Three in a row, tolerated.
        let mut sys = Tracer::slow(handle.clone(), Duration::from_millis(2), 10..12);
        run_ticks(&mut exec, &mut sys, 40).unwrap();
        let r = exec.report().clock;
        assert_eq!((r.overruns, r.max_consecutive_overruns), (3, 3));

        // Three slow ticks: 12 finishes at 16 ms, so 13 (finishing at 16 > 14) is the fourth
        // in a row, one more than tolerated.
        let (clock, handle) = SimClock::mock();
        let mut exec = Executor::new(clock, three_tasks(), cfg(policy, 0)).unwrap();
        let mut sys = Tracer::slow(handle, Duration::from_millis(2), 10..13);
        let err = run_ticks(&mut exec, &mut sys, 40).unwrap_err();
        assert!(
            matches!(
                err,
                ExecError::Overrun {
                    tick: 13,
                    consecutive: 4,
                    ..
                }
            ),
            "{err:?}"
        );
    }

    #[test]
    fn log_only_never_halts_and_counts_every_overrun() {
        let (clock, handle) = SimClock::mock();
        let mut exec = Executor::new(clock, three_tasks(), cfg(OverrunPolicy::LogOnly, 0)).unwrap();
        let mut sys = Tracer::slow(handle, Duration::from_millis(2), 10..20);
        let mut flagged = 0;
        exec.run_until(&mut sys, StopWhen::ticks(100), |_, t| {
            flagged += u64::from(t.clock.overrun);
            ControlFlow::Continue(())
        })
        .unwrap();
        let r = exec.report().clock;
        assert_eq!(r.ticks, 100);
        assert_eq!(r.overruns, flagged);
        // 10 slow ticks of 2 ms (10..=19) end at 30 ms; ticks 20..=28 then wake at 30 ms and
        // finish after their next deadline; tick 29 finishes exactly on it.
        assert_eq!(r.overruns, 19);
        assert_eq!(r.max_consecutive_overruns, 19);
        assert_eq!(r.wake_latency.max_ns, 10_000_000);
    }

    #[test]
    fn grace_period_counts_overruns_but_never_halts() {
        let (clock, handle) = SimClock::mock();
        let mut exec =
            Executor::new(clock, three_tasks(), cfg(OverrunPolicy::HaltOnFirst, 50)).unwrap();
        let mut sys = Tracer::slow(handle.clone(), Duration::from_millis(2), 0..3);
        run_ticks(&mut exec, &mut sys, 50).unwrap();
        // Ticks 0..3 end at 6 ms; ticks 0..=4 finish after their next deadline.
        let r = exec.report().clock;
        assert_eq!(r.overruns, 5);
        assert_eq!(r.overruns_in_grace, 5);
        assert_eq!(r.halted_at_tick, None);

        // The same overrun after the grace period halts.
        sys.slow_ticks = 60..61;
        let err = run_ticks(&mut exec, &mut sys, 50).unwrap_err();
        assert!(
            matches!(err, ExecError::Overrun { tick: 60, .. }),
            "{err:?}"
        );
        assert_eq!(exec.report().clock.overruns_in_grace, 5);
    }

    #[test]
    fn histograms_and_counters_agree_with_the_ticks_run() {
        let (clock, handle) = SimClock::mock();
        let mut exec = Executor::new(clock, three_tasks(), cfg(OverrunPolicy::LogOnly, 0)).unwrap();
        let mut sys = Tracer::slow(handle, Duration::from_micros(700), 0..30);
        let mut exec_sum = [0u64; MAX_TASKS];
        exec.run_until(&mut sys, StopWhen::ticks(30), |_, t| {
            for (i, ns) in t.clock.exec_ns.iter().enumerate() {
                exec_sum[i] += ns;
            }
            ControlFlow::Continue(())
        })
        .unwrap();
        let report = exec.report();
        assert!(report.simulated_clock);
        let r = &report.clock;
        assert_eq!(r.ticks, 30);
        assert_eq!(r.wake_latency.count, 30);
        let runs: Vec<u64> = r.tasks.iter().map(|t| t.runs).collect();
        assert_eq!(runs, vec![30, 15, 10]);
        let wall_counts: Vec<u64> = report.wall.tasks.iter().map(|t| t.exec.count).collect();
        assert_eq!(wall_counts, runs);
        assert_eq!(r.tasks[0].max_exec_ns, 700_000);
        assert_eq!(r.tasks[1].max_exec_ns, 0);
        assert_eq!(exec_sum[0], 30 * 700_000);
        assert_eq!(r.overruns, 0);
        let json = serde_json::to_string(&report).unwrap();
        assert!(json.contains("\"p999_ns\"") && json.contains("\"third\""));
    }

    #[test]
    fn wall_timing_off_leaves_the_wall_figures_empty_and_the_clock_figures_as_they_were() {
        let run = |wall: bool| {
            let (clock, handle) = SimClock::mock();
            let mut exec =
                Executor::new(clock, three_tasks(), cfg(OverrunPolicy::LogOnly, 0)).unwrap();
            exec.set_wall_timing(wall);
            let mut sys = Tracer::slow(handle, Duration::from_micros(700), 0..30);
            let mut wall_sum = 0u64;
            exec.run_until(&mut sys, StopWhen::ticks(30), |_, t| {
                wall_sum += t.wall.exec_ns.iter().sum::<u64>();
                ControlFlow::Continue(())
            })
            .unwrap();
            (exec.report(), wall_sum)
        };
        let (on, on_sum) = run(true);
        let (off, off_sum) = run(false);
        assert!(
            on_sum > 0,
            "timed on the wall clock: the tasks took some time"
        );
        assert_eq!(off_sum, 0);
        let counts =
            |r: &TimingReport| -> Vec<u64> { r.wall.tasks.iter().map(|t| t.exec.count).collect() };
        assert_eq!(counts(&on), vec![30, 15, 10]);
        assert_eq!(counts(&off), vec![0, 0, 0]);
        assert_eq!(
            serde_json::to_value(&on.clock).unwrap(),
            serde_json::to_value(&off.clock).unwrap()
        );
    }

    #[test]
    fn run_until_stops_on_flag_and_on_callback() {
        let (clock, _h) = SimClock::mock();
        let mut exec = Executor::new(clock, three_tasks(), ExecConfig::default()).unwrap();
        let mut sys = Tracer::new();
        let flag = AtomicBool::new(false);
        let reason = exec
            .run_until(&mut sys, StopWhen::never().or_flag(&flag), |_, t| {
                if t.clock.tick == 9 {
                    flag.store(true, Ordering::Relaxed);
                }
                ControlFlow::Continue(())
            })
            .unwrap();
        assert_eq!((reason, exec.next_tick()), (StopReason::Flag, 10));
        let reason = exec
            .run_until(&mut sys, StopWhen::ticks(100), |sys, _| {
                if sys.trace.len() >= 40 {
                    ControlFlow::Break(())
                } else {
                    ControlFlow::Continue(())
                }
            })
            .unwrap();
        assert_eq!(reason, StopReason::Callback);
        assert!(exec.next_tick() < 110);
    }

    #[derive(Debug, thiserror::Error)]
    #[error("sensor frame missing")]
    struct Missing;

    struct FailsAt(u64);
    impl System for FailsAt {
        type Error = Missing;
        fn run_task(&mut self, task: TaskId, _now: SimTime, tick: u64) -> Result<(), Missing> {
            if tick == self.0 && task.index() == 1 {
                Err(Missing)
            } else {
                Ok(())
            }
        }
    }

    #[test]
    fn a_task_error_halts_the_executor_and_names_the_task() {
        let (clock, _h) = SimClock::mock();
        let mut exec = Executor::new(clock, three_tasks(), ExecConfig::default()).unwrap();
        let err = run_ticks(&mut exec, &mut FailsAt(3), 10).unwrap_err();
        assert!(
            matches!(
                err,
                ExecError::Task {
                    name: "odd",
                    tick: 3,
                    ..
                }
            ),
            "{err:?}"
        );
        assert!(err.to_string().contains("sensor frame missing"));
        // Task 2 ("third", due at tick 3) did not run after the failure.
        let last = exec.last_tick().unwrap().clock;
        assert_eq!(last.ran_mask, 0b011);
        assert!(matches!(
            exec.step(&mut FailsAt(99)),
            Err(ExecError::Halted { tick: 3 })
        ));
    }

    #[test]
    fn schedule_rejects_invalid_tasks() {
        let full = (0..MAX_TASKS).fold(Schedule::new(), |mut s, i| {
            let names = [
                "a", "b", "c", "d", "e", "f", "g", "h", "i", "j", "k", "l", "m", "n", "o", "p",
            ];
            s.add(names[i], 1, 0).unwrap();
            s
        });
        let cases: [(Schedule, &'static str, u32, u32); 5] = [
            (Schedule::new(), "zero", 0, 0),
            (Schedule::new(), "phase", 4, 4),
            (Schedule::new(), "", 1, 0),
            (Schedule::new().with("dup", 1, 0).unwrap(), "dup", 2, 0),
            (full, "q", 1, 0),
        ];
        for (mut schedule, name, period, phase) in cases {
            let err = schedule.add(name, period, phase).unwrap_err();
            assert!(
                matches!(err, ExecConfigError::InvalidTask { .. }),
                "{name}: {err:?}"
            );
        }
        let s = three_tasks();
        assert_eq!(s.id("odd").map(TaskId::index), Some(1));
        assert_eq!(s.task(TaskId(2)).map(|t| t.period_ticks), Some(3));
    }

    #[test]
    fn exec_config_rejects_out_of_bounds_values() {
        let d = ExecConfig::default();
        let cases = [
            (ExecConfig { period_us: 9, ..d }, "period_us"),
            (
                ExecConfig {
                    period_us: 1_000_001,
                    ..d
                },
                "period_us",
            ),
            (
                ExecConfig {
                    overrun: OverrunPolicy::TolerateConsecutive(0),
                    ..d
                },
                "overrun",
            ),
            (
                ExecConfig {
                    overrun: OverrunPolicy::TolerateConsecutive(1_000_001),
                    ..d
                },
                "overrun",
            ),
            (
                ExecConfig {
                    grace_ticks: 10_000_001,
                    ..d
                },
                "grace_ticks",
            ),
        ];
        for (config, field) in cases {
            match Executor::new(SimClock::mock().0, Schedule::new(), config) {
                Err(ExecConfigError::InvalidConfig { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{config:?}: expected InvalidConfig({field}), got {other:?}"),
            }
        }
        assert!(d.validate().is_ok());
    }

    #[test]
    fn exec_config_parses_from_toml() {
        let c: ExecConfig =
            toml::from_str("period_us = 500\noverrun = { tolerate_consecutive = 5 }").unwrap();
        assert_eq!(c.period_us, 500);
        assert_eq!(c.overrun, OverrunPolicy::TolerateConsecutive(5));
        assert_eq!(c.grace_ticks, ExecConfig::default().grace_ticks);
        let c: ExecConfig = toml::from_str("overrun = \"halt_on_first\"").unwrap();
        assert_eq!(c.overrun, OverrunPolicy::HaltOnFirst);
        assert!(toml::from_str::<ExecConfig>("period_ms = 1").is_err());
    }

    /// Smoke test on the real clock: counts only, no timing assertions.
    #[test]
    fn real_clock_runs_fifty_ticks_and_counts_them() {
        let clock = RealClock::new(&RealClockConfig::default()).unwrap();
        let mut exec = Executor::new(clock, three_tasks(), cfg(OverrunPolicy::LogOnly, 0)).unwrap();
        let mut sys = Tracer::new();
        let mut seen = 0u64;
        exec.run_until(&mut sys, StopWhen::ticks(50), |_, t| {
            assert_eq!(t.clock.tick, seen);
            assert!(t.clock.wake >= t.clock.deadline);
            seen += 1;
            ControlFlow::Continue(())
        })
        .unwrap();
        let report = exec.report();
        assert!(!report.simulated_clock);
        assert_eq!(report.clock.ticks, 50);
        assert_eq!(report.clock.wake_latency.count, 50);
        let runs: Vec<u64> = report.clock.tasks.iter().map(|t| t.runs).collect();
        assert_eq!(runs, vec![50, 25, 17]);
        let wall: Vec<u64> = report.wall.tasks.iter().map(|t| t.exec.count).collect();
        assert_eq!(wall, runs);
        assert_eq!(sys.trace.len(), 92);
        assert_eq!(exec.wake_latency_histogram().len(), 50);
    }

    #[test]
    fn overrun_policies_read_back_what_they_print() {
        for p in [
            OverrunPolicy::HaltOnFirst,
            OverrunPolicy::LogOnly,
            OverrunPolicy::TolerateConsecutive(1),
            OverrunPolicy::TolerateConsecutive(1_000_000),
        ] {
            assert_eq!(p.to_string().parse::<OverrunPolicy>(), Ok(p));
        }
        for bad in [
            "",
            "tolerate:0",
            "tolerate:1000001",
            "tolerate:",
            "tolerate:x",
            "halt",
        ] {
            let e = bad.parse::<OverrunPolicy>().unwrap_err();
            assert!(e.contains("log_only") && e.contains(bad), "{bad}: {e}");
        }
    }
}
