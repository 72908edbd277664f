//! An open-loop command source: a fixed schedule of twist steps, whatever the sensor says.
//!
//! The paper identifies the arm's velocity response by commanding "just step function in
//! each direction of end-effector" and comparing the command with the velocity the arm
//! executed (its Fig. 2). [`OpenLoop`] is that experiment as a [`ControlLaw`]: a list of
//! [`Step`]s, each one twist component held at a value for a while, and zero everywhere
//! else. It ignores the measured wrench; the controller still runs the F/T client, the
//! safety supervisor and the arm client around it, so every safety path stays in force
//! (an overload or a stale sensor still latches a fault and a zero command).
//!
//! A scenario selects it with `[controller] law = "open_loop"` and lists the steps in
//! `[[open_loop.steps]]` tables (`axis`, `start_s`, `duration_s`, `value`); the built-in
//! `step` scenario steps every axis in turn in free space.
//!
//! The schedule is on the run's clock: inside the controller the law is driven through
//! [`ControlLaw::update_at`] with the tick's time, so a step that starts at `start_s = 0.5`
//! is commanded from the first tick at or after 0.5 s into the run (the arm client then sends
//! it on its next 10 ms grid point). Driven through [`ControlLaw::update`] alone, the law keeps
//! its own time as the sum of the `dt_s` it was given.

use firmware_sim::util::spatial::{Twist, Wrench};
use firmware_sim::util::time::SimTime;
use nalgebra::Vector6;
use serde::{Deserialize, Serialize};

use crate::control::law::ControlLaw;
use crate::control::policy::{PolicyFault, PolicyOutput, clamp_wrench};

/// Most steps one schedule may hold.
pub const MAX_STEPS: usize = 256;

/// One component of a twist, in the frame the arm client commands (the tool frame by
/// default).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Axis {
    /// Linear velocity along x (m/s).
    Vx,
    /// Linear velocity along y (m/s).
    Vy,
    /// Linear velocity along z (m/s).
    Vz,
    /// Angular velocity about x (rad/s).
    Wx,
    /// Angular velocity about y (rad/s).
    Wy,
    /// Angular velocity about z (rad/s).
    Wz,
}

impl Axis {
    /// Every axis, in twist-vector order (linear x y z, then angular x y z).
    pub const ALL: [Axis; 6] = [Axis::Vx, Axis::Vy, Axis::Vz, Axis::Wx, Axis::Wy, Axis::Wz];

    /// Position in the twist vector `[vx vy vz wx wy wz]`.
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The name scenarios write (`vx` ... `wz`).
    pub const fn name(self) -> &'static str {
        match self {
            Axis::Vx => "vx",
            Axis::Vy => "vy",
            Axis::Vz => "vz",
            Axis::Wx => "wx",
            Axis::Wy => "wy",
            Axis::Wz => "wz",
        }
    }

    /// True for the three linear components.
    pub const fn is_linear(self) -> bool {
        (self as usize) < 3
    }

    /// The SI unit of a value on this axis: `m/s` or `rad/s`.
    pub const fn unit(self) -> &'static str {
        if self.is_linear() { "m/s" } else { "rad/s" }
    }
}

impl std::fmt::Display for Axis {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// One step of the schedule: `axis` is commanded at `value` from `start_s` for `duration_s`,
/// then back to zero (unless another step on the same axis follows at once).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Step {
    /// The twist component stepped: `vx`, `vy`, `vz` (m/s) or `wx`, `wy`, `wz` (rad/s).
    pub axis: Axis,
    /// When the step starts, from the start of the run (s). At least 0, and before the end of
    /// the run.
    pub start_s: f64,
    /// How long the value is held (s). Above 0; the step must end by the end of the run.
    pub duration_s: f64,
    /// The commanded value (m/s for `vx`..`vz`, rad/s for `wx`..`wz`). Finite, and no larger
    /// in magnitude than the arm's Cartesian speed limit for its kind (`arm.linear_speed_limit_mps`,
    /// `arm.angular_speed_limit_radps`): a larger command would be clamped by the arm and its
    /// response would not be the arm's dynamics.
    pub value: f64,
}

/// The schedule of an open-loop run: the scenario's `[open_loop]` table.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OpenLoopConfig {
    /// The steps, in any order; at most [`MAX_STEPS`]. Steps on different axes may overlap
    /// (their components add up to one twist); two steps on the same axis may not. Default
    /// none.
    pub steps: Vec<Step>,
}

/// What is wrong with a schedule: the step (its index in `steps`), the field and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum OpenLoopError {
    /// More than [`MAX_STEPS`] steps.
    #[error("{count} steps, more than the {max} one schedule may hold; split the run")]
    TooManySteps {
        /// Steps given.
        count: usize,
        /// [`MAX_STEPS`].
        max: usize,
    },
    /// A field of one step is out of its bounds.
    #[error("step {index}: {field} = {value} {reason}")]
    OutOfBounds {
        /// The step's index in `steps`.
        index: usize,
        /// `start_s`, `duration_s` or `value`.
        field: &'static str,
        /// The value given.
        value: f64,
        /// What is allowed.
        reason: String,
    },
    /// Two steps on the same axis overlap in time.
    #[error(
        "step {index} ({axis} from {start_s} s) starts before step {other} on the same axis \
         ends at {other_end_s} s; move it later, or put both values into one step"
    )]
    Overlap {
        /// The later step's index.
        index: usize,
        /// The earlier step's index.
        other: usize,
        /// Their axis.
        axis: Axis,
        /// The later step's start (s).
        start_s: f64,
        /// The end of the earlier one (s).
        other_end_s: f64,
    },
}

/// The limits a schedule is checked against.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScheduleLimits {
    /// The run's length (s): every step must end by then.
    pub run_s: f64,
    /// Largest linear value (m/s).
    pub linear_mps: f64,
    /// Largest angular value (rad/s).
    pub angular_radps: f64,
}

impl OpenLoopConfig {
    /// Checks every step against `limits` and that no two steps on one axis overlap; the
    /// first problem is returned.
    pub fn validate(&self, limits: &ScheduleLimits) -> Result<(), OpenLoopError> {
        if self.steps.len() > MAX_STEPS {
            return Err(OpenLoopError::TooManySteps {
                count: self.steps.len(),
                max: MAX_STEPS,
            });
        }
        for (index, s) in self.steps.iter().enumerate() {
            let bad = |field, value: f64, reason: String| {
                Err(OpenLoopError::OutOfBounds {
                    index,
                    field,
                    value,
                    reason,
                })
            };
            if !(s.start_s.is_finite() && s.start_s >= 0.0 && s.start_s < limits.run_s) {
                return bad(
                    "start_s",
                    s.start_s,
                    format!(
                        "is out of bounds: expected a time in [0, {}) s, within the run \
                         (duration_s)",
                        limits.run_s
                    ),
                );
            }
            let room = limits.run_s - s.start_s;
            if !(s.duration_s.is_finite() && s.duration_s > 0.0 && s.duration_s <= room + 1e-9) {
                return bad(
                    "duration_s",
                    s.duration_s,
                    format!(
                        "is out of bounds: expected a time in (0, {room}] s, so the step ends \
                         by the end of the run (duration_s = {})",
                        limits.run_s
                    ),
                );
            }
            let (max, key) = if s.axis.is_linear() {
                (limits.linear_mps, "arm.linear_speed_limit_mps")
            } else {
                (limits.angular_radps, "arm.angular_speed_limit_radps")
            };
            if !(s.value.is_finite() && s.value.abs() <= max) {
                return bad(
                    "value",
                    s.value,
                    format!(
                        "is out of bounds: expected {} in [-{max}, {max}] (the arm's {key}); \
                         a larger command is clamped by the arm",
                        s.axis.unit()
                    ),
                );
            }
        }
        self.check_overlaps()
    }

    /// Two steps on one axis may not overlap (the later one in start order is named).
    fn check_overlaps(&self) -> Result<(), OpenLoopError> {
        let mut order: Vec<usize> = (0..self.steps.len()).collect();
        order.sort_by(|&a, &b| {
            let (sa, sb) = (&self.steps[a], &self.steps[b]);
            (sa.axis, sa.start_s, a)
                .partial_cmp(&(sb.axis, sb.start_s, b))
                .unwrap_or(std::cmp::Ordering::Equal)
        });
        for pair in order.windows(2) {
            let (first, second) = (&self.steps[pair[0]], &self.steps[pair[1]]);
            let end = first.start_s + first.duration_s;
            if first.axis == second.axis && second.start_s < end - 1e-12 {
                return Err(OpenLoopError::Overlap {
                    index: pair[1],
                    other: pair[0],
                    axis: second.axis,
                    start_s: second.start_s,
                    other_end_s: end,
                });
            }
        }
        Ok(())
    }
}

/// One step in nanoseconds of run time, for exact comparisons with the tick's time.
#[derive(Debug, Clone, Copy, PartialEq)]
struct TimedStep {
    axis: usize,
    start_ns: u64,
    end_ns: u64,
    value: f64,
}

/// The open-loop law: the schedule's twist at the run's time. See the module docs.
#[derive(Debug, Clone)]
pub struct OpenLoop {
    steps: Vec<TimedStep>,
    /// The law's time (ns): the tick's time under [`ControlLaw::update_at`], else the sum of
    /// the steps given to [`ControlLaw::update`].
    now_ns: u64,
}

/// Seconds to whole nanoseconds (the run's clock), rounded.
fn to_ns(s: f64) -> u64 {
    (s * 1e9).round() as u64
}

impl OpenLoop {
    /// The law of `config`'s steps. Checks the count only: the bounds of each step are the
    /// scenario's to check (see [`OpenLoopConfig::validate`]); a non-finite value is still
    /// never commanded (its step is dropped).
    pub fn new(config: &OpenLoopConfig) -> Result<Self, OpenLoopError> {
        if config.steps.len() > MAX_STEPS {
            return Err(OpenLoopError::TooManySteps {
                count: config.steps.len(),
                max: MAX_STEPS,
            });
        }
        let steps = config
            .steps
            .iter()
            .filter(|s| s.value.is_finite() && s.start_s.is_finite() && s.duration_s.is_finite())
            .map(|s| TimedStep {
                axis: s.axis.index(),
                start_ns: to_ns(s.start_s.max(0.0)),
                end_ns: to_ns((s.start_s + s.duration_s).max(0.0)),
                value: s.value,
            })
            .collect();
        Ok(OpenLoop { steps, now_ns: 0 })
    }

    /// The twist the schedule commands at `t` (run time): the sum of the steps active then
    /// (a step is active from its start, inclusive, to its end, exclusive).
    pub fn command_at(&self, t: SimTime) -> Twist {
        let t = t.as_nanos();
        let mut v = Vector6::zeros();
        for s in &self.steps {
            if (s.start_ns..s.end_ns).contains(&t) {
                v[s.axis] += s.value;
            }
        }
        Twist::from_vector(&v)
    }

    fn output(&self, wrench_tool: &Wrench, dt_s: f64) -> PolicyOutput {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return PolicyOutput {
                fault: Some(PolicyFault::InvalidDt),
                ..PolicyOutput::default()
            };
        }
        // The wrench is not used; it is passed on (clamped, as the other laws record it) so
        // the recording's terms show what the sensor read.
        let w = if wrench_tool.is_finite() {
            clamp_wrench(wrench_tool)
        } else {
            Wrench::default()
        };
        PolicyOutput::command(
            self.command_at(SimTime::from_nanos(self.now_ns)),
            1.0,
            [0.0, 0.0],
            w,
            false,
        )
    }
}

impl ControlLaw for OpenLoop {
    fn update(&mut self, wrench_tool: &Wrench, dt_s: f64) -> PolicyOutput {
        if dt_s.is_finite() && dt_s > 0.0 {
            self.now_ns = self.now_ns.saturating_add(to_ns(dt_s));
        }
        self.output(wrench_tool, dt_s)
    }

    fn update_at(&mut self, now: SimTime, wrench_tool: &Wrench, dt_s: f64) -> PolicyOutput {
        self.now_ns = now.as_nanos();
        self.output(wrench_tool, dt_s)
    }

    fn reset(&mut self) {
        self.now_ns = 0;
    }

    fn name(&self) -> &'static str {
        "open_loop"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(axis: Axis, start_s: f64, duration_s: f64, value: f64) -> Step {
        Step {
            axis,
            start_s,
            duration_s,
            value,
        }
    }

    const LIMITS: ScheduleLimits = ScheduleLimits {
        run_s: 5.0,
        linear_mps: 0.2,
        angular_radps: 1.0,
    };

    #[test]
    fn the_schedule_commands_each_step_from_its_start_to_its_end() {
        let cfg = OpenLoopConfig {
            steps: vec![
                step(Axis::Vx, 0.5, 0.25, 0.02),
                step(Axis::Wz, 1.0, 0.5, -0.3),
            ],
        };
        cfg.validate(&LIMITS).unwrap();
        let mut law = OpenLoop::new(&cfg).unwrap();
        let at = |law: &mut OpenLoop, ms: u64| {
            law.update_at(SimTime::from_millis(ms), &Wrench::default(), 1e-3)
                .twist_tool
                .to_vector()
        };
        assert_eq!(at(&mut law, 499), Vector6::zeros());
        assert_eq!(at(&mut law, 500)[0], 0.02);
        assert_eq!(at(&mut law, 749)[0], 0.02);
        assert_eq!(at(&mut law, 750), Vector6::zeros());
        let v = at(&mut law, 1200);
        assert_eq!((v[0], v[5]), (0.0, -0.3));
        assert_eq!(at(&mut law, 1500), Vector6::zeros());
    }

    #[test]
    fn without_the_run_time_the_law_keeps_its_own_from_the_steps_it_is_given() {
        let cfg = OpenLoopConfig {
            steps: vec![step(Axis::Vy, 0.01, 0.01, 0.05)],
        };
        let mut law = OpenLoop::new(&cfg).unwrap();
        let ys: Vec<f64> = (0..25)
            .map(|_| law.update(&Wrench::default(), 1e-3).twist_tool.linear_mps.y)
            .collect();
        // t = 1 ms .. 25 ms: on from the 10th update (t = 10 ms) to the 19th (t = 19 ms).
        let on: Vec<usize> = (0..25).filter(|&i| ys[i] != 0.0).collect();
        assert_eq!(on, (9..19).collect::<Vec<_>>());
        let out = law.update(&Wrench::default(), 0.0);
        assert_eq!(out.fault, Some(PolicyFault::InvalidDt));
    }

    #[test]
    fn the_measured_wrench_does_not_change_the_command() {
        let cfg = OpenLoopConfig {
            steps: vec![step(Axis::Vz, 0.0, 1.0, 0.01)],
        };
        let mut law = OpenLoop::new(&cfg).unwrap();
        let mut pressing = Wrench::default();
        pressing.force_n.z = -40.0;
        pressing.torque_nm.y = 0.5;
        let a = law.update_at(SimTime::from_millis(3), &Wrench::default(), 1e-3);
        let b = law.update_at(SimTime::from_millis(3), &pressing, 1e-3);
        assert_eq!(a.twist_tool, b.twist_tool);
        let nan = Wrench {
            force_n: nalgebra::Vector3::new(f64::NAN, 0.0, 0.0),
            ..Wrench::default()
        };
        let c = law.update_at(SimTime::from_millis(3), &nan, 1e-3);
        assert_eq!((c.twist_tool, c.fault), (a.twist_tool, None));
    }

    #[test]
    fn bad_steps_are_refused_naming_the_step_and_the_field() {
        type Case = (Step, &'static str);
        let cases: [Case; 7] = [
            (step(Axis::Vx, -0.1, 0.5, 0.01), "start_s"),
            (step(Axis::Vx, 5.0, 0.5, 0.01), "start_s"),
            (step(Axis::Vx, 1.0, 0.0, 0.01), "duration_s"),
            (step(Axis::Vx, 4.8, 0.5, 0.01), "duration_s"),
            (step(Axis::Vx, 1.0, 0.5, 0.3), "value"),
            (step(Axis::Wy, 1.0, 0.5, -1.5), "value"),
            (step(Axis::Wy, 1.0, 0.5, f64::NAN), "value"),
        ];
        for (s, field) in cases {
            let cfg = OpenLoopConfig {
                steps: vec![step(Axis::Vz, 0.0, 0.5, 0.01), s],
            };
            match cfg.validate(&LIMITS) {
                Err(OpenLoopError::OutOfBounds {
                    index, field: f, ..
                }) => {
                    assert_eq!((index, f), (1, field), "{s:?}")
                }
                other => panic!("{s:?}: {other:?}"),
            }
        }
    }

    #[test]
    fn overlapping_steps_on_one_axis_are_refused_and_on_two_axes_allowed() {
        let cfg = OpenLoopConfig {
            steps: vec![
                step(Axis::Vx, 1.0, 1.0, 0.01),
                step(Axis::Vy, 1.5, 1.0, 0.01),
                step(Axis::Vx, 2.0, 0.5, 0.02),
            ],
        };
        cfg.validate(&LIMITS).unwrap();
        let mut bad = cfg.clone();
        bad.steps.push(step(Axis::Vx, 2.2, 0.5, 0.01));
        match bad.validate(&LIMITS) {
            Err(e @ OpenLoopError::Overlap { index, other, .. }) => {
                assert_eq!((index, other), (3, 2));
                assert!(e.to_string().contains("same axis"), "{e}");
            }
            other => panic!("{other:?}"),
        }
        let many = OpenLoopConfig {
            steps: vec![step(Axis::Vx, 0.0, 0.001, 0.0); MAX_STEPS + 1],
        };
        assert!(matches!(
            OpenLoop::new(&many),
            Err(OpenLoopError::TooManySteps { .. })
        ));
    }
}
