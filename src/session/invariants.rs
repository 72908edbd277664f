//! Safety invariants checked on every tick of a run: what `hilbench explore` asks of every
//! seed, whatever its faults did to the grasp.
//!
//! The checks watch the wire: every frame the controller hands to its bus is seen here before
//! the fault layer or the rig can touch it, so what is judged is what the controller really
//! sent, not what it meant to send.
//!
//! | name | what must hold |
//! |---|---|
//! | `twist_within_limits` | every twist half sent is within the policy's saturation (`max_linear_mps`, `max_angular_radps`) and the supervisor's speed limits when set, plus one quantum of the frame's encoding |
//! | `zero_after_fault` | from the tick the supervisor latches a fault on, every twist half sent is zero |
//! | `zero_within_2_periods` | a zero twist pair goes out within two command periods (plus a tick) of the latch |
//! | `ends_at_zero` | the last twist pair of the run (after the stop window) is zero |
//! | `recording_complete` | with a recording: it is finished and dropped no record |
//! | `frames_recorded` | with a recording: the controller's sent and received frame counters equal the `/can/tx` and `/can/rx` messages it holds |
//!
//! A panic anywhere in the run is the seventh, `no_panic`, caught by the caller
//! ([`crate::session::explore`]) around the whole run.

use firmware_sim::arm::proto::{Frame, Message};
use firmware_sim::util::frame::CanFrame;
use firmware_sim::util::time::SimTime;
use serde::Serialize;

use crate::record::{RecordStats, Topic};
use crate::session::scenario::Scenario;

/// A twist half's speed may exceed the limit by this much: one quantum of the linear field
/// (1e-4 m/s per bit) or of the angular one (1e-3 rad/s per bit), for the rounding.
const LINEAR_QUANTUM_MPS: f64 = 1e-4;
const ANGULAR_QUANTUM_RADPS: f64 = 1e-3;

/// At most this many violations are kept with their details, plus the first of each
/// invariant not among them (all are counted).
const KEEP: usize = 16;

/// The invariants' names, in the order the module docs give them.
pub const NAMES: [&str; 7] = [
    "twist_within_limits",
    "zero_after_fault",
    "zero_within_2_periods",
    "ends_at_zero",
    "recording_complete",
    "frames_recorded",
    "no_panic",
];

/// One broken invariant: which, when, and what was seen.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Violation {
    /// One of [`NAMES`].
    pub invariant: &'static str,
    /// Run time (s) it was seen at.
    pub at_s: f64,
    /// What was seen, against what was allowed.
    pub detail: String,
}

/// What the invariants found in one run.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct InvariantReport {
    /// The first 16 violations, and the first of every other invariant that broke, in
    /// the order they happened.
    pub violations: Vec<Violation>,
    /// Every violation, counted.
    pub total: u64,
    /// Twist halves checked.
    pub twists_checked: u64,
    /// Ticks checked.
    pub ticks_checked: u64,
    /// Whether the recording checks ran (the run recorded).
    pub recording_checked: bool,
}

impl InvariantReport {
    /// True when no invariant broke.
    pub fn held(&self) -> bool {
        self.total == 0
    }

    /// The first violation, if any.
    pub fn first(&self) -> Option<&Violation> {
        self.violations.first()
    }

    /// Adds a violation found outside the tick checks (a panic, a recording).
    pub fn push(&mut self, invariant: &'static str, at_s: f64, detail: String) {
        self.total += 1;
        if self.violations.len() < KEEP || self.violations.iter().all(|v| v.invariant != invariant)
        {
            self.violations.push(Violation {
                invariant,
                at_s,
                detail,
            });
        }
    }
}

/// The checker a run carries when its options ask for invariants.
#[derive(Debug, Clone)]
pub struct Invariants {
    max_linear_mps: f64,
    max_angular_radps: f64,
    /// The latch-to-zero bound (two command periods and a tick).
    zero_bound_ns: u64,
    /// The supervisor's latch, as the bench first saw it (bench clock).
    latched_at: Option<SimTime>,
    /// The first zero pair after the latch went out.
    zero_after_latch: bool,
    /// A non-zero twist half went out in the current tick.
    tick_nonzero: Option<String>,
    /// Both halves of the newest pair, zero or not (linear, angular); `None` before any.
    last: (Option<bool>, Option<bool>),
    report: InvariantReport,
}

impl Invariants {
    /// The checker for `sc`: its policy's and supervisor's speed limits and its command rate.
    pub fn for_scenario(sc: &Scenario) -> Self {
        let lin = sc
            .supervisor
            .max_tool_speed_mps
            .map_or(sc.policy.max_linear_mps, |v| {
                v.min(sc.policy.max_linear_mps)
            });
        let ang = sc
            .supervisor
            .max_tool_angular_speed_radps
            .map_or(sc.policy.max_angular_radps, |v| {
                v.min(sc.policy.max_angular_radps)
            });
        let period_ns = 1e9 / sc.controller.arm.command_rate_hz;
        let tick_ns = sc.executor.period_us as f64 * 1e3;
        Invariants {
            max_linear_mps: lin + LINEAR_QUANTUM_MPS,
            max_angular_radps: ang + ANGULAR_QUANTUM_RADPS,
            zero_bound_ns: (2.0 * period_ns + tick_ns).round() as u64,
            latched_at: None,
            zero_after_latch: false,
            tick_nonzero: None,
            last: (None, None),
            report: InvariantReport::default(),
        }
    }

    fn violate(&mut self, invariant: &'static str, now: SimTime, detail: String) {
        self.report.push(invariant, now.as_secs_f64(), detail);
    }

    /// A frame the controller sent at `now`. Only twist halves are judged; a frame that does
    /// not decode is the arm's to refuse (and counted there), not a command.
    pub fn sent(&mut self, now: SimTime, frame: &CanFrame) {
        let Ok(f) = Frame::decode(frame) else {
            return;
        };
        let (norm, limit, unit, linear) = match f.message {
            Message::TwistLinear { linear_mps, .. } => {
                (linear_mps.norm(), self.max_linear_mps, "m/s", true)
            }
            Message::TwistAngular { angular_radps } => {
                (angular_radps.norm(), self.max_angular_radps, "rad/s", false)
            }
            _ => return,
        };
        self.report.twists_checked += 1;
        let zero = norm == 0.0;
        if linear {
            self.last = (Some(zero), None);
        } else {
            self.last.1 = Some(zero);
            if self.last.0 == Some(true) && zero && self.latched_at.is_some() {
                self.zero_after_latch = true;
            }
        }
        if norm > limit {
            self.violate(
                "twist_within_limits",
                now,
                format!(
                    "a {} half of {norm:.5} {unit} went out; the limit is {limit:.5} {unit}",
                    if linear { "linear" } else { "angular" }
                ),
            );
        }
        if !zero && self.tick_nonzero.is_none() {
            self.tick_nonzero = Some(format!(
                "{} {norm:.5} {unit}",
                if linear { "linear" } else { "angular" }
            ));
        }
    }

    /// The end of a controller tick at `now`, with the supervisor's fault as it stands after
    /// the tick (`latched`: whether one is latched).
    pub fn tick(&mut self, now: SimTime, latched: bool) {
        self.report.ticks_checked += 1;
        if latched && self.latched_at.is_none() {
            self.latched_at = Some(now);
        }
        let nonzero = self.tick_nonzero.take();
        if let (Some(at), Some(what)) = (self.latched_at, nonzero) {
            self.violate(
                "zero_after_fault",
                now,
                format!(
                    "a non-zero twist half ({what}) went out after the fault latched at {:.4} s",
                    at.as_secs_f64()
                ),
            );
        }
        if let Some(at) = self.latched_at
            && !self.zero_after_latch
            && now.as_nanos() > at.as_nanos() + self.zero_bound_ns
        {
            self.zero_after_latch = true; // reported once
            self.violate(
                "zero_within_2_periods",
                now,
                format!(
                    "no zero twist pair within {:.4} s of the latch at {:.4} s",
                    self.zero_bound_ns as f64 * 1e-9,
                    at.as_secs_f64()
                ),
            );
        }
    }

    /// The run is over (stop window included): the last pair must be zero, and a recording
    /// must be whole and hold every frame the counters counted.
    pub fn finish(
        mut self,
        now: SimTime,
        counters: (u64, u64),
        recording: Option<&RecordStats>,
    ) -> InvariantReport {
        if self.last.0.is_some() && self.last != (Some(true), Some(true)) {
            self.violate(
                "ends_at_zero",
                now,
                format!(
                    "the last twist pair was not zero (linear zero: {:?}, angular zero: {:?})",
                    self.last.0, self.last.1
                ),
            );
        }
        if let Some(stats) = recording {
            self.report.recording_checked = true;
            if stats.dropped_records > 0 {
                self.violate(
                    "recording_complete",
                    now,
                    format!("the recording dropped {} records", stats.dropped_records),
                );
            }
            let (sent, received) = counters;
            let (tx, rx) = (stats.messages(Topic::CanTx), stats.messages(Topic::CanRx));
            if (sent, received) != (tx, rx) {
                self.violate(
                    "frames_recorded",
                    now,
                    format!(
                        "the controller counted {sent} frames sent and {received} received; \
                         the recording holds {tx} on /can/tx and {rx} on /can/rx"
                    ),
                );
            }
        }
        self.report
    }
}

/// Adds the invariants to a run's criteria as `safety_invariants` (violations, at most 0)
/// and judges the run again: a run that checked them passes only when they held.
pub fn judge(summary: &mut crate::session::summary::Summary, report: &InvariantReport) {
    summary
        .criteria
        .push(crate::session::judge::CriterionResult {
            name: "safety_invariants",
            limit: 0.0,
            value: report.total as f64,
            pass: report.held(),
            compare: "<=",
            default: true,
            what: "safety invariants broken (per tick)",
        });
    summary.rejudge();
}

#[cfg(test)]
mod tests {
    use super::*;
    use firmware_sim::Twist;
    use firmware_sim::arm::proto::{AliveCounter, TwistFrame, encode_twist};
    use nalgebra::Vector3;

    fn checker() -> (Invariants, u64) {
        let sc = Scenario::resolve("bottle").unwrap().scenario;
        let tick_ns = sc.executor.period_us * 1000;
        (Invariants::for_scenario(&sc), tick_ns)
    }

    fn pair(inv: &mut Invariants, t: SimTime, vx: f64, wz: f64) {
        let twist = Twist {
            linear_mps: Vector3::new(vx, 0.0, 0.0),
            angular_radps: Vector3::new(0.0, 0.0, wz),
        };
        for f in encode_twist(&twist, TwistFrame::Tool, AliveCounter::default()).unwrap() {
            inv.sent(t, &f);
        }
    }

    fn names(r: &InvariantReport) -> Vec<&'static str> {
        r.violations.iter().map(|v| v.invariant).collect()
    }

    #[test]
    fn a_clean_run_ending_at_zero_holds() {
        let (mut inv, tick) = checker();
        for k in 0..100 {
            let t = SimTime::from_nanos(k * tick);
            pair(&mut inv, t, if k < 90 { 0.01 } else { 0.0 }, 0.0);
            inv.tick(t, false);
        }
        let r = inv.finish(SimTime::from_nanos(100 * tick), (0, 0), None);
        assert!(r.held(), "{r:?}");
        assert_eq!((r.twists_checked, r.ticks_checked), (200, 100));
        assert!(!r.recording_checked);
    }

    #[test]
    fn a_twist_beyond_the_limit_and_a_run_ending_in_motion_break() {
        let (mut inv, tick) = checker();
        let sc = Scenario::resolve("bottle").unwrap().scenario;
        pair(
            &mut inv,
            SimTime::ZERO,
            0.0,
            sc.policy.max_angular_radps * 1.5,
        );
        inv.tick(SimTime::ZERO, false);
        pair(&mut inv, SimTime::from_nanos(tick), 0.01, 0.0);
        inv.tick(SimTime::from_nanos(tick), false);
        let r = inv.finish(SimTime::from_nanos(2 * tick), (0, 0), None);
        assert_eq!(names(&r), ["twist_within_limits", "ends_at_zero"], "{r:?}");
    }

    #[test]
    fn motion_after_a_latch_and_a_late_zero_break() {
        let (mut inv, tick) = checker();
        // Latched at tick 1; the controller keeps moving for 30 ticks, then stops.
        for k in 0..40 {
            let t = SimTime::from_nanos(k * tick);
            pair(&mut inv, t, if k < 30 { 0.01 } else { 0.0 }, 0.0);
            inv.tick(t, k >= 1);
        }
        let r = inv.finish(SimTime::from_nanos(40 * tick), (0, 0), None);
        let n = names(&r);
        assert_eq!(n[0], "zero_after_fault", "{r:?}");
        assert!(n.contains(&"zero_within_2_periods"), "{r:?}");
        // Every tick with motion after the latch counts (29 ticks), the late zero once.
        assert_eq!(r.total, 29 + 1, "{r:?}");
        // The first 16 are kept, and the late zero's one past them.
        assert_eq!(r.violations.len(), KEEP + 1);
    }

    #[test]
    fn a_prompt_zero_after_a_latch_holds() {
        let (mut inv, tick) = checker();
        pair(&mut inv, SimTime::ZERO, 0.01, 0.0);
        inv.tick(SimTime::ZERO, false);
        // Latched at tick 1, before this tick's command went out: zero from then on.
        for k in 1..50 {
            let t = SimTime::from_nanos(k * tick);
            pair(&mut inv, t, 0.0, 0.0);
            inv.tick(t, true);
        }
        assert!(
            inv.finish(SimTime::from_nanos(50 * tick), (0, 0), None)
                .held()
        );
    }

    #[test]
    fn a_recording_that_lost_frames_or_records_breaks() {
        let (inv, _) = checker();
        let stats = RecordStats {
            records_written: 10,
            dropped_records: 2,
            per_topic: [0; Topic::COUNT],
            end_time: SimTime::ZERO,
        };
        let r = inv.finish(SimTime::ZERO, (5, 3), Some(&stats));
        assert!(r.recording_checked);
        assert_eq!(
            names(&r),
            ["recording_complete", "frames_recorded"],
            "{r:?}"
        );
        assert!(r.violations[1].detail.contains("5 frames sent"), "{r:?}");
    }
}
