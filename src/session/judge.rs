//! The oracle: one judging step that turns what a run recorded into its verdict.
//!
//! Every command that runs a scenario (`run`, `control`, the property tests) ends in
//! [`Summary::judge`], which checks the run's [`Summary`] against the scenario's
//! [`Acceptance`]. Each criterion has a name (its scenario key), a default and a key to relax
//! it; a scenario that says nothing gets the defaults, so no run passes vacuously. The
//! criteria fall in four groups:
//!
//! * **reaching the goal**: contact, alignment, the final torques and pressing force;
//! * **holding it**: over the *hold window* (the last `hold_window_s` seconds of the run,
//!   before the stop window) the force and the commanded twist show no sustained oscillation
//!   ([`settled`](#settled)), the misalignment stays below its limit and the torques stay low
//!   the whole time, not only at the end;
//! * **the gate**: once it has closed it reopens (it is open through the hold window) and it
//!   toggles at most `max_gate_toggles` times;
//! * **nothing lost**: frames rejected or dropped, records dropped and executor overruns each
//!   fail the run by name unless the scenario allows a number of them; a supervisor fault and
//!   an error on the way always fail it.
//!
//! # Settled
//!
//! The samples of a force axis over the hold window are first averaged over
//! [`SETTLE_BLOCK_S`](crate::session::summary::SETTLE_BLOCK_S) blocks (the 10 ms command
//! period: an oscillation the controller can drive passes almost whole, white noise falls with
//! the number of samples in a block). The block means are detrended (least-squares line) and
//! their residual variance `s^2` is compared with the variance `n^2` the sensor model's white
//! noise alone gives them (the scenario's `[sensor]` noise over the samples per block). What
//! is left, `A = 2 sqrt(2) sqrt(max(s^2 - n^2, 0))`, is the peak-to-peak of the sinusoid that
//! would add that much variance: the size of a sustained oscillation, whatever its frequency,
//! with the noise taken out. A decaying transient still in progress counts too (it is not
//! settled yet); a slow drift does not (the line takes it). For the commanded twist, `n^2` is
//! the variance the policy's own filters give the sensor noise, and on `v_y` also what the
//! gate's slope makes of it ([`NoiseFloor::of`](crate::session::summary::NoiseFloor::of)).
//!
//! Why not the raw peak-to-peak: with the default 0.1 N force noise, 2000 samples already
//! span about 0.7 N, so a 1 N oscillation would only add a few tenths. The variance estimate
//! scatters by about `n^2 sqrt(2 / N)` for `N` blocks, so noise alone leaves a few hundredths
//! of a newton of `A` (0.045 N for the built-in bottle), while the bottle's old 9.5 Hz limit
//! cycle leaves 0.86 N (`tests/oracle.rs`).

use serde::{Deserialize, Serialize};

use crate::session::summary::{RunVerdict, Summary};

/// Default length of the hold window (s).
pub const DEFAULT_HOLD_WINDOW_S: f64 = 2.0;
/// Default bound on the sustained oscillation of F_y and F_z (N peak to peak).
pub const DEFAULT_SETTLED_FORCE_PP_N: f64 = 0.3;
/// Default bound on the sustained oscillation of the commanded linear velocity (m/s peak to
/// peak, each axis).
pub const DEFAULT_SETTLED_LINEAR_PP_MPS: f64 = 1e-3;
/// Default bound on the sustained oscillation of the commanded angular velocity (rad/s peak
/// to peak, each axis).
pub const DEFAULT_SETTLED_ANGULAR_PP_RADPS: f64 = 0.02;
/// Default final torque bound (N m, mean |tau_x|, |tau_y| over the last 0.5 s).
pub const DEFAULT_FINAL_TORQUE_BELOW_NM: f64 = 0.01;
/// Default final force error bound (fraction of F_dz).
pub const DEFAULT_FINAL_FZ_ERROR_BELOW: f64 = 0.1;
/// Default largest number of gate toggles (closed to open or open to closed).
pub const DEFAULT_MAX_GATE_TOGGLES: u32 = 6;

/// What a run must achieve to pass. Every criterion has a default; a key relaxes or tightens
/// it. `None` in an optional field means "the default".
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Acceptance {
    /// The tool is meant to touch the surface. Default true. `false` (free-space scenarios
    /// such as `step`) replaces every contact criterion by `no_contact`: touching fails.
    pub expect_contact: bool,
    /// First contact no later than this (s). Default: the start of the hold window.
    pub contact_within_s: Option<f64>,
    /// The misalignment falls below `aligned_below_deg` and stays there, no later than this
    /// (s). Default: the start of the hold window.
    pub aligned_within_s: Option<f64>,
    /// Threshold for "aligned" (deg). Default 1. The misalignment must also stay below it
    /// through the hold window (`stays_aligned`).
    pub aligned_below_deg: f64,
    /// Mean of |tau_x| and of |tau_y| (measured) over the last 0.5 s below this (N m), and
    /// over every quarter second of the hold window (`stays_low`). Default 0.01.
    pub final_torque_below_nm: Option<f64>,
    /// |F_z - F_dz| / F_dz (measured contact force) over the last 0.5 s below this.
    /// Default 0.1.
    pub final_fz_error_below: Option<f64>,
    /// Length of the hold window (s): the last part of the run the `settled`, `stays_*` and
    /// gate criteria look at, in whole quarter seconds (rounded), ending where the run ended
    /// (a run stopped early is judged on its own last seconds). Default 2 (at most half the
    /// run); in [0.25, duration_s), at most 600.
    pub hold_window_s: Option<f64>,
    /// Sustained oscillation of the measured F_y and F_z over the hold window, noise taken
    /// out (N peak to peak, module docs). Default 0.3.
    pub settled_force_pp_n: Option<f64>,
    /// The same for each axis of the commanded linear velocity (m/s). Default 0.001.
    pub settled_linear_pp_mps: Option<f64>,
    /// The same for each axis of the commanded angular velocity (rad/s). Default 0.02.
    pub settled_angular_pp_radps: Option<f64>,
    /// Once the gate has closed (below 0.1) it must be open (above 0.3) through the hold
    /// window. Default true.
    pub gate_reopens: bool,
    /// Largest number of gate toggles over the run. Default 6.
    pub max_gate_toggles: Option<u32>,
    /// Largest commanded |v_y| while the gate is below 0.1 (m/s). Default: not checked.
    pub max_vy_while_gated_mps: Option<f64>,
    /// Largest travel of the tool along its y axis while the gate is below 0.1 (m). Default:
    /// not checked.
    pub max_y_travel_while_gated_m: Option<f64>,
    /// The tool must travel at least this far along its y axis over the run (m). Default:
    /// not checked.
    pub min_y_travel_m: Option<f64>,
    /// The tool must travel at least this far along its y axis after the gate last reopened
    /// (m): the slide resumes once the tool is aligned. Default: not checked.
    pub min_y_travel_after_reopen_m: Option<f64>,
    /// No supervisor fault during the run. Default true.
    pub no_faults: bool,
    /// Frames refused anywhere (controller clients, arm and sensor firmware) the run may
    /// have. Default 0.
    pub max_frames_rejected: Option<u64>,
    /// Frames lost to full queues or failed sends the run may have. Default 0.
    pub max_frames_dropped: Option<u64>,
    /// Records the recorder may drop. Default 0.
    pub max_dropped_records: Option<u64>,
    /// Executor deadline overruns the run may have (they only count under the `log_only`
    /// overrun policy: `halt` stops the run at the first). Default 0.
    pub max_overruns: Option<u64>,
}

impl Default for Acceptance {
    fn default() -> Self {
        Acceptance {
            expect_contact: true,
            contact_within_s: None,
            aligned_within_s: None,
            aligned_below_deg: 1.0,
            final_torque_below_nm: None,
            final_fz_error_below: None,
            hold_window_s: None,
            settled_force_pp_n: None,
            settled_linear_pp_mps: None,
            settled_angular_pp_radps: None,
            gate_reopens: true,
            max_gate_toggles: None,
            max_vy_while_gated_mps: None,
            max_y_travel_while_gated_m: None,
            min_y_travel_m: None,
            min_y_travel_after_reopen_m: None,
            no_faults: true,
            max_frames_rejected: None,
            max_frames_dropped: None,
            max_dropped_records: None,
            max_overruns: None,
        }
    }
}

impl Acceptance {
    /// The hold window (s) of a run of `duration_s`: the scenario's, or the default capped at
    /// half the run.
    pub fn hold_window_s(&self, duration_s: f64) -> f64 {
        self.hold_window_s
            .unwrap_or_else(|| DEFAULT_HOLD_WINDOW_S.min(0.5 * duration_s))
    }
}

impl Acceptance {
    /// The optional criteria keys at their defaults, as TOML comments for the end of an
    /// `[acceptance]` table (`hilbench scenarios --template`): keys left out of a scenario
    /// do not appear in its serialised TOML.
    pub fn template_comments() -> String {
        let rows: [(&str, String, &str); 15] = [
            (
                "contact_within_s",
                "6.0".into(),
                "first contact (s); default: the hold window's start",
            ),
            (
                "aligned_within_s",
                "6.0".into(),
                "aligned for good from (s); default: the hold window's start",
            ),
            (
                "final_torque_below_nm",
                DEFAULT_FINAL_TORQUE_BELOW_NM.to_string(),
                "also judged over the hold window (stays_low)",
            ),
            (
                "final_fz_error_below",
                DEFAULT_FINAL_FZ_ERROR_BELOW.to_string(),
                "|F_z - F_dz| / F_dz over the last 0.5 s",
            ),
            (
                "hold_window_s",
                DEFAULT_HOLD_WINDOW_S.to_string(),
                "default 2 s, at most half the run",
            ),
            (
                "settled_force_pp_n",
                DEFAULT_SETTLED_FORCE_PP_N.to_string(),
                "sustained F_y, F_z oscillation, noise taken out",
            ),
            (
                "settled_linear_pp_mps",
                DEFAULT_SETTLED_LINEAR_PP_MPS.to_string(),
                "the same, commanded v per axis",
            ),
            (
                "settled_angular_pp_radps",
                DEFAULT_SETTLED_ANGULAR_PP_RADPS.to_string(),
                "the same, commanded w per axis",
            ),
            (
                "max_gate_toggles",
                DEFAULT_MAX_GATE_TOGGLES.to_string(),
                "closed (< 0.1) to open (> 0.3) or back",
            ),
            ("max_frames_rejected", "0".into(), "frames refused anywhere"),
            ("max_frames_dropped", "0".into(), "frames lost"),
            (
                "max_dropped_records",
                "0".into(),
                "records the recorder dropped",
            ),
            (
                "max_overruns",
                "0".into(),
                "executor overruns (counted under overrun = \"log_only\")",
            ),
            (
                "max_vy_while_gated_mps",
                "0.0025".into(),
                "not checked unless set (example value)",
            ),
            (
                "min_y_travel_after_reopen_m",
                "0.01".into(),
                "not checked unless set (example value); also max_y_travel_while_gated_m, min_y_travel_m",
            ),
        ];
        let mut out = String::from(
            "# Optional criteria, at their defaults for an 8 s run (uncomment to set; \
             hil/scenarios/README.md lists them all):\n",
        );
        for (key, value, what) in rows {
            out.push_str(&format!("# {key} = {value}  # {what}\n"));
        }
        out
    }
}

/// One acceptance criterion's verdict.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct CriterionResult {
    /// Criterion name (the scenario key that sets its limit).
    pub name: &'static str,
    /// The limit.
    pub limit: f64,
    /// The measured value (NaN when it never happened, e.g. no contact).
    pub value: f64,
    /// Whether it passed.
    pub pass: bool,
    /// How the value must compare with the limit: `"<="`, `">="`, or `"never"` (the event
    /// must not happen: the value is NaN when it did not).
    pub compare: &'static str,
    /// True when the limit is the default (the scenario does not set the key).
    pub default: bool,
    /// What the value is, in a few words (for the summary table).
    pub what: &'static str,
}

/// Collects criteria in order.
struct Judge {
    out: Vec<CriterionResult>,
}

impl Judge {
    /// `value <= limit` (NaN fails).
    fn at_most(&mut self, name: &'static str, what: &'static str, limit: (f64, bool), v: f64) {
        self.out.push(CriterionResult {
            name,
            limit: limit.0,
            value: v,
            pass: v.is_finite() && v <= limit.0,
            compare: "<=",
            default: limit.1,
            what,
        });
    }

    /// `value >= limit` (NaN fails).
    fn at_least(&mut self, name: &'static str, what: &'static str, limit: (f64, bool), v: f64) {
        self.out.push(CriterionResult {
            name,
            limit: limit.0,
            value: v,
            pass: v.is_finite() && v >= limit.0,
            compare: ">=",
            default: limit.1,
            what,
        });
    }

    /// A count that may not exceed its allowance (`None`: the default, none allowed).
    fn count(&mut self, name: &'static str, what: &'static str, allowed: Option<u64>, n: u64) {
        let limit = allowed.unwrap_or(0);
        self.out.push(CriterionResult {
            name,
            limit: limit as f64,
            value: n as f64,
            pass: n <= limit,
            compare: "<=",
            default: allowed.is_none(),
            what,
        });
    }
}

/// The scenario's value or the default, with whether it was the default.
fn or_default(v: Option<f64>, default: f64) -> (f64, bool) {
    v.map_or((default, true), |v| (v, false))
}

fn opt(v: Option<f64>) -> f64 {
    v.unwrap_or(f64::NAN)
}

impl Summary {
    /// Judges the summary against the scenario's criteria (module docs): fills `criteria`,
    /// `passed` and `verdict`.
    pub fn judge(&mut self, a: &Acceptance) {
        let mut j = Judge { out: Vec::new() };
        let hold_from = self.hold.from_s;
        if a.expect_contact {
            self.judge_contact(a, hold_from, &mut j);
        } else {
            j.out.push(CriterionResult {
                name: "expect_contact",
                limit: 0.0,
                value: opt(self.time_to_contact_s),
                pass: self.time_to_contact_s.is_none(),
                compare: "never",
                default: false,
                what: "first contact (s); none expected",
            });
        }
        self.judge_settled(a, &mut j);
        self.judge_gate(a, &mut j);
        self.judge_slide(a, &mut j);
        self.judge_counts(a, &mut j);
        self.passed = j.out.iter().all(|r| r.pass);
        self.verdict = if self.passed {
            RunVerdict::Pass
        } else {
            RunVerdict::Fail
        };
        self.criteria = j.out;
    }

    fn judge_contact(&self, a: &Acceptance, hold_from: f64, j: &mut Judge) {
        j.at_most(
            "contact_within_s",
            "first contact (s)",
            or_default(a.contact_within_s, hold_from),
            opt(self.time_to_contact_s),
        );
        j.at_most(
            "aligned_within_s",
            "aligned for good from (s)",
            or_default(a.aligned_within_s, hold_from),
            opt(self.time_to_alignment_s),
        );
        if self.final_misalignment_deg.is_some() {
            j.at_most(
                "stays_aligned",
                "largest misalignment in the hold window (deg)",
                (a.aligned_below_deg, false),
                self.hold.max_misalignment_deg,
            );
        }
        let torque = or_default(a.final_torque_below_nm, DEFAULT_FINAL_TORQUE_BELOW_NM);
        j.at_most(
            "final_torque_below_nm",
            "mean |tau| over the last 0.5 s (N m)",
            torque,
            self.final_abs_tau_x_nm.max(self.final_abs_tau_y_nm),
        );
        j.at_most(
            "stays_low",
            "largest quarter-second mean |tau| in the hold window (N m)",
            torque,
            self.hold.max_block_tau_nm,
        );
        j.at_most(
            "final_fz_error_below",
            "|F_z - F_dz| / F_dz over the last 0.5 s",
            or_default(a.final_fz_error_below, DEFAULT_FINAL_FZ_ERROR_BELOW),
            self.final_fz_error,
        );
        j.at_most(
            "settled_force_pp_n",
            "sustained F_y, F_z oscillation (N p-p)",
            or_default(a.settled_force_pp_n, DEFAULT_SETTLED_FORCE_PP_N),
            self.hold.force_pp_n[0].max(self.hold.force_pp_n[1]),
        );
    }

    fn judge_settled(&self, a: &Acceptance, j: &mut Judge) {
        let t = &self.hold.twist_pp;
        j.at_most(
            "settled_linear_pp_mps",
            "sustained commanded v oscillation (m/s p-p)",
            or_default(a.settled_linear_pp_mps, DEFAULT_SETTLED_LINEAR_PP_MPS),
            t[0].max(t[1]).max(t[2]),
        );
        j.at_most(
            "settled_angular_pp_radps",
            "sustained commanded w oscillation (rad/s p-p)",
            or_default(a.settled_angular_pp_radps, DEFAULT_SETTLED_ANGULAR_PP_RADPS),
            t[3].max(t[4]).max(t[5]),
        );
    }

    fn judge_gate(&self, a: &Acceptance, j: &mut Judge) {
        if a.gate_reopens && self.gate_closed {
            j.at_least(
                "gate_reopens",
                "smallest gate in the hold window, after it closed",
                (crate::session::summary::GATE_OPEN_ABOVE, true),
                self.hold.min_gate,
            );
        }
        j.at_most(
            "max_gate_toggles",
            "gate toggles",
            a.max_gate_toggles
                .map_or((f64::from(DEFAULT_MAX_GATE_TOGGLES), true), |k| {
                    (f64::from(k), false)
                }),
            self.gate_toggles as f64,
        );
        if let Some(limit) = a.max_vy_while_gated_mps {
            j.at_most(
                "max_vy_while_gated_mps",
                "largest commanded |v_y| while gated (m/s)",
                (limit, false),
                self.max_vy_while_gated_mps,
            );
        }
        if let Some(limit) = a.max_y_travel_while_gated_m {
            j.at_most(
                "max_y_travel_while_gated_m",
                "tool travel along y while gated (m)",
                (limit, false),
                self.y_travel_while_gated_m,
            );
        }
        if let Some(limit) = a.min_y_travel_m {
            j.at_least(
                "min_y_travel_m",
                "net tool travel along y (m)",
                (limit, false),
                self.y_travel_total_m.abs(),
            );
        }
    }

    fn judge_slide(&self, a: &Acceptance, j: &mut Judge) {
        if let Some(limit) = a.min_y_travel_after_reopen_m {
            j.at_least(
                "min_y_travel_after_reopen_m",
                "net tool travel along y after the gate reopened (m)",
                (limit, false),
                self.y_travel_after_reopen_m.abs(),
            );
        }
    }

    fn judge_counts(&self, a: &Acceptance, j: &mut Judge) {
        let c = self.counts;
        j.count(
            "max_frames_rejected",
            "frames rejected",
            a.max_frames_rejected,
            c.frames_rejected,
        );
        j.count(
            "max_frames_dropped",
            "frames dropped",
            a.max_frames_dropped,
            c.frames_dropped,
        );
        j.count(
            "max_dropped_records",
            "records dropped",
            a.max_dropped_records,
            c.dropped_records,
        );
        j.count(
            "max_overruns",
            "executor overruns",
            a.max_overruns,
            c.overruns,
        );
        if a.no_faults {
            j.count("no_faults", "supervisor faults", None, c.faults);
        }
        // Not a scenario key: an error on the way or on the stop path always fails a run.
        j.count("no_errors", "errors", None, c.errors);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::session::summary::{NoiseFloor, Observation, RunCounts, SummaryBuilder};
    use firmware_sim::util::rng::Rng;
    use nalgebra::Isometry3;

    /// A 4 s run, in contact and aligned from 0.5 s, pressing 5 N; `f_y(t)` and `v_y(t)` give
    /// the lateral force and command, `gate(t)` the gate; F_z and F_y carry white noise of
    /// `noise_n` (1 kHz samples, deterministic).
    fn run(
        noise_n: f64,
        f_y: impl Fn(f64) -> f64,
        v_y: impl Fn(f64) -> f64,
        gate: impl Fn(f64) -> f64,
    ) -> Summary {
        let floor = NoiseFloor {
            force_var_n2: [noise_n * noise_n; 3],
            twist_var: [0.0; 6],
        };
        let mut b = SummaryBuilder::new(4.0, 1.0).noise_floor(floor);
        let mut rng = Rng::seed_from_u64(7);
        for k in 0..=4000 {
            let t = k as f64 * 1e-3;
            b.observe(&Observation {
                t_s: t,
                in_contact: t >= 0.5,
                misalignment_rad: Some(0.2f64.to_radians()),
                tau_xy_nm: [0.002, 0.002],
                force_n: [
                    0.0,
                    f_y(t) + noise_n * rng.normal(),
                    -5.0 + noise_n * rng.normal(),
                ],
                gate: gate(t),
                cmd_twist: [0.0, v_y(t), 0.0, 0.0, 0.0, 0.0],
                pose_base: Isometry3::identity(),
                fresh_sample: true,
                ft_age_s: 0.0,
            });
        }
        let mut s = b.finish(5.0, RunCounts::default());
        s.judge(&Acceptance::default());
        s
    }

    fn criterion<'a>(s: &'a Summary, name: &str) -> &'a CriterionResult {
        s.criteria
            .iter()
            .find(|c| c.name == name)
            .unwrap_or_else(|| panic!("no criterion {name} in {:?}", s.criteria))
    }

    #[test]
    fn settled_fails_a_lateral_limit_cycle_by_a_wide_margin() {
        // The bottle's old limit cycle: 9.5 Hz, 1 N peak to peak on F_y, +-1 mm/s on v_y, on
        // top of the default 0.1 N sensor noise.
        let w = 2.0 * std::f64::consts::PI * 9.5;
        let s = run(
            0.1,
            |t| 0.5 * (w * t).sin(),
            |t| 1e-3 * (w * t).cos(),
            |_| 1.0,
        );
        let f = criterion(&s, "settled_force_pp_n");
        assert!(!f.pass && f.value > 3.0 * f.limit, "{f:?}");
        assert!(
            (f.value - 1.0).abs() < 0.15,
            "the oscillation's size: {f:?}"
        );
        let v = criterion(&s, "settled_linear_pp_mps");
        assert!(!v.pass && v.value > 1.5 * v.limit, "{v:?}");
        assert_eq!(s.verdict, RunVerdict::Fail);
    }

    #[test]
    fn settled_passes_sensor_noise_by_a_wide_margin() {
        for seed_noise in [0.1, 0.3] {
            let s = run(seed_noise, |_| 0.0, |_| 0.0, |_| 1.0);
            let f = criterion(&s, "settled_force_pp_n");
            assert!(f.pass && f.value < f.limit / 3.0, "{seed_noise} N: {f:?}");
        }
        // A slow drift is not an oscillation: the line takes it.
        let s = run(0.1, |t| 0.2 * t, |t| 1e-4 * t, |_| 1.0);
        assert!(criterion(&s, "settled_force_pp_n").pass, "{:?}", s.criteria);
        assert!(criterion(&s, "settled_linear_pp_mps").pass);
        assert!(s.passed, "{:?}", s.criteria);
    }

    #[test]
    fn a_gate_that_chatters_or_stays_shut_fails_by_name() {
        // Closed at 1 s, reopened at 1.5 s: passes.
        let once = run(
            0.0,
            |_| 0.0,
            |_| 0.0,
            |t| if (1.0..1.5).contains(&t) { 0.0 } else { 1.0 },
        );
        assert!(criterion(&once, "gate_reopens").pass);
        assert_eq!(criterion(&once, "max_gate_toggles").value, 2.0);
        assert!(once.passed, "{:?}", once.criteria);
        // Toggling on noise, every 50 ms.
        let chatter = run(
            0.0,
            |_| 0.0,
            |_| 0.0,
            |t| {
                if (t * 20.0) as u64 % 2 == 0 {
                    0.05
                } else {
                    0.9
                }
            },
        );
        let c = criterion(&chatter, "max_gate_toggles");
        assert!(!c.pass && c.value > 50.0, "{c:?}");
        // Noise around one threshold is not a toggle (hysteresis between 0.1 and 0.3).
        let dither = run(
            0.0,
            |_| 0.0,
            |_| 0.0,
            |t| {
                if t < 1.0 {
                    1.0
                } else if (t * 1000.0) as u64 % 2 == 0 {
                    0.09
                } else {
                    0.25
                }
            },
        );
        assert_eq!(criterion(&dither, "max_gate_toggles").value, 1.0);
        // Closed and never reopened.
        let shut = run(0.0, |_| 0.0, |_| 0.0, |t| if t < 1.0 { 1.0 } else { 0.0 });
        let r = criterion(&shut, "gate_reopens");
        assert!(!r.pass && r.value == 0.0, "{r:?}");
    }

    #[test]
    fn a_run_stopped_early_is_judged_on_its_own_last_seconds() {
        // Planned for an hour, stopped at 4 s: the hold window is 2-4 s, not the last 2 s of
        // the hour (which never ran).
        let mut b = SummaryBuilder::new(3600.0, 1.0);
        for k in 0..=4000 {
            let t = k as f64 * 1e-3;
            b.observe(&Observation {
                t_s: t,
                in_contact: t >= 0.5,
                misalignment_rad: Some(0.01),
                tau_xy_nm: [0.002; 2],
                force_n: [0.0, 0.0, -5.0],
                gate: 1.0,
                cmd_twist: [0.0; 6],
                pose_base: Isometry3::identity(),
                fresh_sample: true,
                ft_age_s: 0.0,
            });
        }
        let mut s = b.finish(5.0, RunCounts::default());
        assert_eq!(s.hold.from_s, 2.0);
        assert!(s.hold.force_pp_n.iter().all(|x| x.is_finite()));
        s.judge(&Acceptance::default());
        assert!(s.passed, "{:?}", s.criteria);
    }

    #[test]
    fn the_template_comments_parse_as_acceptance_keys_once_uncommented() {
        let text: String = Acceptance::template_comments()
            .lines()
            .skip(1)
            .map(|l| format!("{}\n", l.trim_start_matches("# ")))
            .collect();
        let a: Acceptance = toml::from_str(&text).expect("every key is a real one");
        assert_eq!(a.settled_force_pp_n, Some(DEFAULT_SETTLED_FORCE_PP_N));
        assert_eq!(a.max_overruns, Some(0));
    }

    #[test]
    fn anything_counted_is_judged_unless_allowed() {
        let counts = RunCounts {
            frames_rejected: 2,
            frames_dropped: 1,
            dropped_records: 3,
            overruns: 4,
            ..RunCounts::default()
        };
        let mut s = run(0.0, |_| 0.0, |_| 0.0, |_| 1.0);
        s.counts = counts;
        s.judge(&Acceptance::default());
        let failed: Vec<_> = s
            .criteria
            .iter()
            .filter(|c| !c.pass)
            .map(|c| c.name)
            .collect();
        assert_eq!(
            failed,
            [
                "max_frames_rejected",
                "max_frames_dropped",
                "max_dropped_records",
                "max_overruns"
            ]
        );
        s.judge(&Acceptance {
            max_frames_rejected: Some(2),
            max_frames_dropped: Some(1),
            max_dropped_records: Some(3),
            max_overruns: Some(4),
            ..Acceptance::default()
        });
        assert!(s.passed, "allowed explicitly: {:?}", s.criteria);
        assert!(
            s.criteria
                .iter()
                .all(|c| !c.name.starts_with("max_o") || !c.default)
        );
    }

    #[test]
    fn a_scenario_without_criteria_gets_the_defaults_and_never_passes_vacuously() {
        let s = run(0.0, |_| 0.0, |_| 0.0, |_| 1.0);
        let names: Vec<_> = s.criteria.iter().map(|c| c.name).collect();
        for want in [
            "contact_within_s",
            "aligned_within_s",
            "stays_aligned",
            "final_torque_below_nm",
            "stays_low",
            "final_fz_error_below",
            "settled_force_pp_n",
            "settled_linear_pp_mps",
            "settled_angular_pp_radps",
            "max_gate_toggles",
            "max_frames_rejected",
            "no_faults",
            "no_errors",
        ] {
            assert!(names.contains(&want), "{want} missing from {names:?}");
        }
        assert!(s.passed, "{:?}", s.criteria);
        assert_eq!(
            criterion(&s, "contact_within_s").limit,
            2.0,
            "hold window start"
        );
        // A run that never touches fails the defaults.
        let mut b = SummaryBuilder::new(4.0, 1.0);
        for k in 0..400 {
            b.observe(&Observation {
                t_s: k as f64 * 0.01,
                in_contact: false,
                misalignment_rad: Some(0.3),
                tau_xy_nm: [0.0; 2],
                force_n: [0.0; 3],
                gate: 1.0,
                cmd_twist: [0.0; 6],
                pose_base: Isometry3::identity(),
                fresh_sample: true,
                ft_age_s: 0.0,
            });
        }
        let mut free = b.finish(5.0, RunCounts::default());
        free.judge(&Acceptance::default());
        assert!(!free.passed);
        assert!(!criterion(&free, "contact_within_s").pass);
        // ... unless the scenario says it is a free-space run, and then touching fails.
        free.judge(&Acceptance {
            expect_contact: false,
            ..Acceptance::default()
        });
        assert!(free.passed, "{:?}", free.criteria);
        let mut touched = s.clone();
        touched.judge(&Acceptance {
            expect_contact: false,
            ..Acceptance::default()
        });
        assert!(!criterion(&touched, "expect_contact").pass);
    }
}
