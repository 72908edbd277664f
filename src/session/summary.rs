//! The run summary: the figures a bench engineer reads after a run, and the verdict of each
//! acceptance criterion.

use nalgebra::{Isometry3, Vector3};
use serde::Serialize;

use crate::session::scenario::Acceptance;

/// Gate values below this count as "gated".
pub const GATED_BELOW: f64 = 0.1;
/// Length of the final window the "final" figures average over (s).
pub const FINAL_WINDOW_S: f64 = 0.5;
/// Samples kept for the final window (enough for 0.5 s at 8 kHz).
const TAIL_CAPACITY: usize = 4096;

/// What the summary needs from one controller tick.
#[derive(Debug, Clone, Copy)]
pub struct Observation {
    /// Time (s).
    pub t_s: f64,
    /// Contact as the ground truth sees it (simulation), or as the controller process
    /// estimates it (`hilbench control`: the scenario's model at the reported pose, or a
    /// measured pressing force above a threshold).
    pub in_contact: bool,
    /// True misalignment angle (rad), when a ground truth exists.
    pub misalignment_rad: Option<f64>,
    /// Measured torques about the tool x and y axes (N m).
    pub tau_xy_nm: [f64; 2],
    /// Measured contact force along the approach axis (N, positive when pressing).
    pub contact_force_z_n: f64,
    /// The policy's gate value.
    pub gate: f64,
    /// Commanded tool-frame linear velocity along y (m/s).
    pub cmd_vy_mps: f64,
    /// Tool pose in the base frame.
    pub pose_base: Isometry3<f64>,
    /// Age of the F/T measurement the torques and force come from (s; infinite when there is
    /// none yet). Samples older than [`SummaryBuilder::stale_after`] do not enter the final
    /// figures.
    pub ft_age_s: f64,
}

/// Accumulates observations into the summary figures, without allocating per tick.
#[derive(Debug, Clone)]
pub struct SummaryBuilder {
    window_s: f64,
    duration_s: f64,
    first_contact_s: Option<f64>,
    aligned_since_s: Option<f64>,
    aligned_below_rad: f64,
    last_pose: Option<Isometry3<f64>>,
    y_travel_gated_m: f64,
    y_travel_total_m: f64,
    max_vy_gated_mps: f64,
    /// The last samples (t, |tau_x|, |tau_y|, F_z), a ring allocated once: the "final"
    /// figures average the ones in the last [`FINAL_WINDOW_S`] of what actually ran, so a run
    /// stopped early still reports its own end.
    tail: Vec<[f64; 4]>,
    tail_next: usize,
    /// Measurements older than this (s) are stale: held values, not data.
    stale_after_s: f64,
    last_t_s: f64,
    gated_s: f64,
    final_misalignment_rad: Option<f64>,
}

impl SummaryBuilder {
    /// A builder for a run of `duration_s`; "aligned" means a misalignment below
    /// `aligned_below_deg`.
    pub fn new(duration_s: f64, aligned_below_deg: f64) -> Self {
        SummaryBuilder {
            window_s: FINAL_WINDOW_S.min(duration_s),
            duration_s,
            first_contact_s: None,
            aligned_since_s: None,
            aligned_below_rad: aligned_below_deg.to_radians(),
            last_pose: None,
            y_travel_gated_m: 0.0,
            y_travel_total_m: 0.0,
            max_vy_gated_mps: 0.0,
            tail: Vec::with_capacity(TAIL_CAPACITY),
            tail_next: 0,
            stale_after_s: f64::INFINITY,
            last_t_s: 0.0,
            gated_s: 0.0,
            final_misalignment_rad: None,
        }
    }

    /// Measurements older than `limit_s` (the supervisor's F/T staleness limit) are stale:
    /// the final torque and force figures then leave them out, and are unavailable (NaN,
    /// `null` in JSON, failing their criteria) when the final window has no fresh sample.
    pub fn stale_after(mut self, limit_s: f64) -> Self {
        self.stale_after_s = limit_s;
        self
    }

    /// Adds one tick.
    pub fn observe(&mut self, o: &Observation) {
        let dt = (o.t_s - self.last_t_s).max(0.0);
        self.last_t_s = o.t_s;
        if o.in_contact && self.first_contact_s.is_none() {
            self.first_contact_s = Some(o.t_s);
        }
        if let Some(m) = o.misalignment_rad {
            self.final_misalignment_rad = Some(m);
            let aligned = o.in_contact && m < self.aligned_below_rad;
            match (aligned, self.aligned_since_s) {
                (true, None) => self.aligned_since_s = Some(o.t_s),
                (false, Some(_)) => self.aligned_since_s = None,
                _ => {}
            }
        }
        let gated = o.gate < GATED_BELOW;
        if gated {
            self.gated_s += dt;
            self.max_vy_gated_mps = self.max_vy_gated_mps.max(o.cmd_vy_mps.abs());
        }
        if let Some(last) = self.last_pose {
            let dp: Vector3<f64> = o.pose_base.translation.vector - last.translation.vector;
            let y_axis = o.pose_base.rotation * Vector3::y();
            let dy = dp.dot(&y_axis);
            if dy.is_finite() {
                self.y_travel_total_m += dy;
                if gated {
                    self.y_travel_gated_m += dy.abs();
                }
            }
        }
        self.last_pose = Some(o.pose_base);
        let sample = [
            o.t_s,
            o.tau_xy_nm[0].abs(),
            o.tau_xy_nm[1].abs(),
            o.contact_force_z_n,
        ];
        if o.ft_age_s > self.stale_after_s {
            // A held value is not data: it stays out of the final figures.
            return;
        }
        if self.tail.len() < TAIL_CAPACITY {
            self.tail.push(sample);
        } else {
            self.tail[self.tail_next] = sample;
        }
        self.tail_next = (self.tail_next + 1) % TAIL_CAPACITY;
    }

    /// The figures so far; `f_dz_n` is the policy's force target.
    pub fn finish(&self, f_dz_n: f64, counts: RunCounts) -> Summary {
        let from = self.last_t_s.min(self.duration_s) - self.window_s;
        let (mut n, mut tau, mut fz) = (0.0, [0.0; 2], 0.0);
        for [t, tx, ty, f] in &self.tail {
            if *t >= from - 1e-9 && *t <= self.duration_s + 1e-9 {
                n += 1.0;
                tau[0] += tx;
                tau[1] += ty;
                fz += f;
            }
        }
        // No fresh measurement in the final window: the figures are unavailable, not zero
        // and not the last held value.
        let n = if n > 0.0 { n } else { f64::NAN };
        let fz = fz / n;
        Summary {
            duration_s: self.last_t_s,
            time_to_contact_s: self.first_contact_s,
            time_to_alignment_s: self.aligned_since_s,
            final_misalignment_deg: self.final_misalignment_rad.map(f64::to_degrees),
            final_abs_tau_x_nm: tau[0] / n,
            final_abs_tau_y_nm: tau[1] / n,
            final_fz_n: fz,
            final_fz_error: if f_dz_n > 0.0 {
                (fz - f_dz_n).abs() / f_dz_n
            } else {
                f64::NAN
            },
            max_vy_while_gated_mps: self.max_vy_gated_mps,
            y_travel_while_gated_m: self.y_travel_gated_m,
            y_travel_total_m: self.y_travel_total_m,
            gated_s: self.gated_s,
            counts,
            criteria: Vec::new(),
            passed: false,
            verdict: RunVerdict::Fail,
        }
    }
}

/// Frame and timing counters of a run.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq, Eq)]
pub struct RunCounts {
    /// Frames the controller sent.
    pub frames_sent: u64,
    /// Frames the controller received.
    pub frames_received: u64,
    /// Frames refused anywhere (controller's clients, arm firmware, sensor firmware).
    pub frames_rejected: u64,
    /// Frames lost to full queues.
    pub frames_dropped: u64,
    /// Executor deadline overruns.
    pub overruns: u64,
    /// Supervisor faults (0 or 1: faults latch).
    pub faults: u64,
    /// Records the recorder could not keep (0 on the simulated clock).
    pub dropped_records: u64,
    /// Errors while the run went or while it stopped (a bus error in the stop window, a
    /// recording that could not be finished, the executor stopping on an error); the report's
    /// `errors` lists them.
    pub errors: u64,
}

/// One acceptance criterion's verdict.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct CriterionResult {
    /// Criterion name (the scenario key).
    pub name: &'static str,
    /// The limit.
    pub limit: f64,
    /// The measured value (NaN when it never happened, e.g. no contact).
    pub value: f64,
    /// Whether it passed.
    pub pass: bool,
}

/// Everything a run reports.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Summary {
    /// Simulated (or real) time covered (s).
    pub duration_s: f64,
    /// First contact (s).
    pub time_to_contact_s: Option<f64>,
    /// Start of the final period of alignment (s).
    pub time_to_alignment_s: Option<f64>,
    /// True misalignment at the end (deg), when a ground truth exists.
    pub final_misalignment_deg: Option<f64>,
    /// Mean |tau_x| over the final window (N m, measured).
    pub final_abs_tau_x_nm: f64,
    /// Mean |tau_y| over the final window (N m, measured).
    pub final_abs_tau_y_nm: f64,
    /// Mean contact force along the approach axis over the final window (N, measured).
    pub final_fz_n: f64,
    /// |final F_z - F_dz| / F_dz.
    pub final_fz_error: f64,
    /// Largest commanded |v_y| while gated (m/s).
    pub max_vy_while_gated_mps: f64,
    /// Tool travel along its y axis while gated (m, sum of |steps|).
    pub y_travel_while_gated_m: f64,
    /// Net tool travel along its y axis over the run (m).
    pub y_travel_total_m: f64,
    /// Time spent gated (s).
    pub gated_s: f64,
    /// Frames, overruns, faults.
    pub counts: RunCounts,
    /// Each acceptance criterion checked.
    pub criteria: Vec<CriterionResult>,
    /// True when every criterion passed and the run was not interrupted.
    pub passed: bool,
    /// The run's verdict: PASS, FAIL, or INTERRUPTED (stopped by a signal before its end:
    /// whatever its criteria say, it is not a pass).
    pub verdict: RunVerdict,
}

impl Summary {
    /// Marks the run as stopped before its end: never a pass, whatever its criteria say.
    pub fn mark_interrupted(&mut self) {
        self.passed = false;
        self.verdict = RunVerdict::Interrupted;
    }
}

/// The verdict of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "UPPERCASE")]
pub enum RunVerdict {
    /// Every criterion passed over the whole run.
    Pass,
    /// At least one criterion failed.
    #[default]
    Fail,
    /// The run was stopped (Ctrl-C, SIGTERM, SIGHUP, SIGQUIT) before its end; the criteria
    /// judged what it recorded up to then.
    Interrupted,
}

impl std::fmt::Display for RunVerdict {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            RunVerdict::Pass => "PASS",
            RunVerdict::Fail => "FAIL",
            RunVerdict::Interrupted => "INTERRUPTED",
        })
    }
}

impl Summary {
    /// Judges the summary against the scenario's criteria.
    pub fn judge(&mut self, a: &Acceptance) {
        let mut c = Vec::new();
        let opt = |v: Option<f64>| v.unwrap_or(f64::NAN);
        let mut below = |name: &'static str, limit: Option<f64>, value: f64| {
            if let Some(limit) = limit {
                c.push(CriterionResult {
                    name,
                    limit,
                    value,
                    pass: value.is_finite() && value <= limit,
                });
            }
        };
        below(
            "contact_within_s",
            a.contact_within_s,
            opt(self.time_to_contact_s),
        );
        below(
            "aligned_within_s",
            a.aligned_within_s,
            opt(self.time_to_alignment_s),
        );
        below(
            "final_torque_below_nm",
            a.final_torque_below_nm,
            self.final_abs_tau_x_nm.max(self.final_abs_tau_y_nm),
        );
        below(
            "final_fz_error_below",
            a.final_fz_error_below,
            self.final_fz_error,
        );
        below(
            "max_vy_while_gated_mps",
            a.max_vy_while_gated_mps,
            self.max_vy_while_gated_mps,
        );
        below(
            "max_y_travel_while_gated_m",
            a.max_y_travel_while_gated_m,
            self.y_travel_while_gated_m,
        );
        if let Some(limit) = a.min_y_travel_m {
            let v = self.y_travel_total_m.abs();
            c.push(CriterionResult {
                name: "min_y_travel_m",
                limit,
                value: v,
                pass: v >= limit,
            });
        }
        if a.no_faults {
            let v = self.counts.faults as f64;
            c.push(CriterionResult {
                name: "no_faults",
                limit: 0.0,
                value: v,
                pass: self.counts.faults == 0,
            });
        }
        // Not a scenario key: an error on the way or on the stop path always fails a run.
        c.push(CriterionResult {
            name: "no_errors",
            limit: 0.0,
            value: self.counts.errors as f64,
            pass: self.counts.errors == 0,
        });
        self.passed = c.iter().all(|r| r.pass);
        self.verdict = if self.passed {
            RunVerdict::Pass
        } else {
            RunVerdict::Fail
        };
        self.criteria = c;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs(t: f64, contact: bool, mis_deg: f64, gate: f64, y: f64) -> Observation {
        Observation {
            t_s: t,
            in_contact: contact,
            misalignment_rad: Some(mis_deg.to_radians()),
            tau_xy_nm: [0.01, -0.02],
            contact_force_z_n: 5.2,
            gate,
            cmd_vy_mps: 0.001 * (1.0 - gate),
            pose_base: Isometry3::translation(0.0, y, 0.0),
            ft_age_s: 0.0,
        }
    }

    #[test]
    fn final_figures_from_stale_data_are_unavailable_not_the_held_value() {
        // The sensor's last sample (F_z 5.2 N, tau 0.01/-0.02) is held from 1 s on while the
        // run goes to 2 s; the supervisor calls data older than 0.05 s stale.
        let mut b = SummaryBuilder::new(2.0, 1.0).stale_after(0.05);
        for k in 0..=2000 {
            let t = k as f64 * 1e-3;
            let mut o = obs(t, true, 0.5, 1.0, 0.0);
            o.ft_age_s = (t - 1.0).max(0.0);
            b.observe(&o);
        }
        let mut s = b.finish(5.0, RunCounts::default());
        assert!(s.final_fz_n.is_nan(), "{}", s.final_fz_n);
        assert!(s.final_fz_error.is_nan());
        assert!(s.final_abs_tau_x_nm.is_nan() && s.final_abs_tau_y_nm.is_nan());
        s.judge(&Acceptance {
            final_fz_error_below: Some(0.1),
            ..Acceptance::default()
        });
        let fz = s
            .criteria
            .iter()
            .find(|c| c.name == "final_fz_error_below")
            .unwrap();
        assert!(!fz.pass, "no data is no pass");
        // The same run with fresh data all along reports the held figures as data.
        let mut b = SummaryBuilder::new(2.0, 1.0).stale_after(0.05);
        for k in 0..=2000 {
            b.observe(&obs(k as f64 * 1e-3, true, 0.5, 1.0, 0.0));
        }
        let s = b.finish(5.0, RunCounts::default());
        assert!((s.final_fz_n - 5.2).abs() < 1e-12);
    }

    #[test]
    fn figures_follow_the_observations_and_criteria_judge_them() {
        let mut b = SummaryBuilder::new(2.0, 1.0);
        for k in 0..=2000 {
            let t = k as f64 * 1e-3;
            let contact = t >= 0.5;
            let mis = if t < 1.0 {
                5.0
            } else if t < 1.2 {
                0.5
            } else if t < 1.3 {
                2.0
            } else {
                0.3
            };
            let gate = if t < 1.0 { 0.0 } else { 1.0 };
            b.observe(&obs(t, contact, mis, gate, t * 0.01));
        }
        let mut s = b.finish(5.0, RunCounts::default());
        assert_eq!(s.time_to_contact_s, Some(0.5));
        assert!(
            (s.time_to_alignment_s.unwrap() - 1.3).abs() < 1e-9,
            "the last entry into alignment counts"
        );
        assert!((s.final_abs_tau_y_nm - 0.02).abs() < 1e-12);
        assert!((s.final_fz_error - 0.04).abs() < 1e-9);
        assert!((s.y_travel_total_m - 0.02).abs() < 1e-9);
        assert!((s.y_travel_while_gated_m - 0.01).abs() < 1e-4);
        assert!((s.max_vy_while_gated_mps - 0.001).abs() < 1e-12);
        assert!(
            (s.gated_s - 1.0).abs() < 2e-3,
            "gated for the first second: {}",
            s.gated_s
        );
        let mut a = Acceptance {
            contact_within_s: Some(1.0),
            aligned_within_s: Some(1.5),
            final_fz_error_below: Some(0.1),
            ..Acceptance::default()
        };
        s.judge(&a);
        assert!(s.passed, "{:?}", s.criteria);
        a.aligned_within_s = Some(1.2);
        s.judge(&a);
        assert!(!s.passed);
        assert_eq!(s.criteria.iter().filter(|c| !c.pass).count(), 1);
    }

    #[test]
    fn a_run_stopped_early_reports_the_end_of_what_ran() {
        let mut b = SummaryBuilder::new(10.0, 1.0);
        for k in 0..=3000 {
            let mut o = obs(k as f64 * 1e-3, true, 0.5, 1.0, 0.0);
            o.contact_force_z_n = if k >= 2500 { 4.0 } else { 1.0 };
            b.observe(&o);
        }
        let s = b.finish(5.0, RunCounts::default());
        assert!(
            (s.final_fz_n - 4.0).abs() < 1e-9,
            "the last 0.5 s of the 3 s that ran: {}",
            s.final_fz_n
        );
    }

    #[test]
    fn a_run_without_contact_fails_the_contact_criterion() {
        let mut b = SummaryBuilder::new(1.0, 1.0);
        for k in 0..100 {
            b.observe(&obs(k as f64 * 0.01, false, 10.0, 1.0, 0.0));
        }
        let mut s = b.finish(5.0, RunCounts::default());
        s.judge(&Acceptance {
            contact_within_s: Some(5.0),
            ..Acceptance::default()
        });
        assert!(!s.passed);
        assert!(s.criteria[0].value.is_nan());
    }
}
