//! The one stop path: how every run ends, whatever ended it.
//!
//! `stop` owns the end of a run for the in-process bench, `hilbench control` and `hilbench
//! emulate`, in this order:
//!
//! 1. the controller switches to zero velocity (from then on every tick commands zero) and
//!    `run_end` goes on `/events` with what ended the run;
//! 2. the loop keeps ticking for the stop window, so the zero command is delivered and the
//!    arm executes it; when the executor has halted (an overrun policy) and refuses ticks,
//!    the tasks run by hand instead, one period apart on the real-time clock;
//! 3. the links drain (the FT 300's stream is stopped, the CAN transmit ring empties);
//! 4. the timing report is taken and the recording finished with its trailer.
//!
//! Nothing on this path is dropped: every error (a bus error in the stop window, a link that
//! did not drain, a recording that could not be finished) becomes one line of the report's
//! `errors`, which the summary prints and the `no_errors` criterion judges.

use std::ops::ControlFlow;
use std::time::{Duration, Instant};

use firmware_sim::util::time::SimTime;

use crate::can::BusError;
use crate::record::RecordSink;
use crate::record::RecordStats;
use crate::record::RecorderHandle;
use crate::runtime::clock::Clock;
use crate::runtime::exec::Executor;
use crate::runtime::exec::StopWhen;
use crate::runtime::exec::System;
use crate::runtime::exec::TaskId;
use crate::runtime::exec::TickTiming;
use crate::runtime::exec::TimingReport;
use crate::session::bench::finish_recording;
use crate::session::bench::record_run_end;

/// What a session's loop gives the stop path.
pub(crate) trait Stoppable: System<Error = BusError> {
    /// The loop's stop flag (once set, every controller tick commands zero velocity) and its
    /// recording sink; `None` for a loop with neither (the emulator).
    fn stop_parts(&mut self) -> Option<(&mut bool, &mut Option<RecordSink>)>;
    /// Records one tick's timing.
    fn record_tick(&mut self, t: &TickTiming);
    /// After the stop window: lets the links drain. What could not be done goes into
    /// `problems`.
    fn drain(&mut self, _now: SimTime, _problems: &mut Vec<String>) {}

    /// From now on every controller tick commands zero velocity.
    fn begin_stop(&mut self) {
        if let Some((stopping, _)) = self.stop_parts() {
            *stopping = true;
        }
    }
    /// The recording sink, while the run records.
    fn sink(&mut self) -> Option<&mut RecordSink> {
        self.stop_parts().and_then(|(_, sink)| sink.as_mut())
    }
    /// Takes the sink (it must be dropped before the recording is finished).
    fn take_sink(&mut self) -> Option<RecordSink> {
        self.stop_parts().and_then(|(_, sink)| sink.take())
    }
}

/// What the stop path leaves for the report.
#[derive(Debug)]
pub(crate) struct Stopped {
    /// The executor's timing report, stop window included.
    pub timing: TimingReport,
    /// Records written and dropped, when the run recorded and the file was finished.
    pub record_stats: Option<RecordStats>,
    /// Everything that went wrong while stopping, one line each; empty for a clean stop.
    pub problems: Vec<String>,
}

/// Ends a run: zero velocity, the stop window (`window_s`, 0 for a loop with no arm to
/// stop), the links drained, the recording finished. See the module docs.
pub(crate) fn stop<C: Clock, S: Stoppable>(
    exec: &mut Executor<C>,
    sys: &mut S,
    handle: Option<RecorderHandle>,
    tasks: &[TaskId],
    ended_by: &'static str,
    window_s: f64,
) -> Stopped {
    let mut problems = Vec::new();
    sys.begin_stop();
    record_run_end(sys.sink(), exec.deadline(exec.next_tick()), ended_by);
    let period_ns = exec.config().period_ns();
    let window_ticks = (window_s * 1e9 / period_ns as f64).ceil() as u64;
    let mut by_hand = window_ticks;
    if exec.halted_at().is_none() && window_ticks > 0 {
        let first = exec.next_tick();
        let ran = exec.run_until(sys, StopWhen::ticks(window_ticks), |s, t| {
            s.record_tick(t);
            ControlFlow::Continue(())
        });
        let done = exec.next_tick() - first;
        by_hand = window_ticks.saturating_sub(done);
        if let Err(e) = ran {
            problems.push(format!("stop window, tick {}: {e}", exec.next_tick()));
        }
    }
    if by_hand > 0 {
        run_by_hand(exec, sys, tasks, by_hand, &mut problems);
    }
    sys.drain(exec.deadline(exec.next_tick()), &mut problems);
    let timing = exec.report();
    let sink = sys.take_sink();
    // A writer that failed during the run was reported by the session when it stopped the
    // run; finishing it fails with the same error, which would only repeat it.
    let failed_before = sink.as_ref().is_some_and(RecordSink::writer_failed);
    let record_stats = match finish_recording(handle, sink, &timing, exec, tasks) {
        Ok(stats) => stats,
        Err(_) if failed_before => None,
        Err(e) => {
            problems.push(format!("recording not finished: {e}"));
            None
        }
    };
    Stopped {
        timing,
        record_stats,
        problems,
    }
}

/// The executor refuses ticks after a halt (or failed in the stop window): run the tasks by
/// hand for `ticks` periods, paced on the real-time clock so the arm gets the time to stop.
fn run_by_hand<C: Clock, S: Stoppable>(
    exec: &Executor<C>,
    sys: &mut S,
    tasks: &[TaskId],
    ticks: u64,
    problems: &mut Vec<String>,
) {
    let period_ns = exec.config().period_ns();
    let start = exec.deadline(exec.next_tick());
    let paced = !exec.report().simulated_clock;
    let t0 = Instant::now();
    let (mut failed, mut first_error) = (0u64, None);
    for k in 0..ticks {
        let now = SimTime::from_nanos(start.as_nanos() + k * period_ns);
        for &task in tasks {
            if let Err(e) = sys.run_task(task, now, 0) {
                failed += 1;
                first_error.get_or_insert_with(|| e.to_string());
            }
        }
        if paced {
            let due = Duration::from_nanos((k + 1) * period_ns);
            if let Some(wait) = due.checked_sub(t0.elapsed()) {
                std::thread::sleep(wait);
            }
        }
    }
    if let Some(e) = first_error {
        problems.push(format!(
            "stop window run by hand: {failed} task runs failed, the first with: {e}"
        ));
    }
}
