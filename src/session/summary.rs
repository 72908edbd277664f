//! The run summary: the figures a bench engineer reads after a run, and the verdict of each
//! acceptance criterion.

use nalgebra::{Isometry3, Vector3};
use serde::Serialize;

pub use crate::session::judge::CriterionResult;

/// Gate values below this count as "gated".
pub const GATED_BELOW: f64 = 0.1;
/// Gate values above this count as "open" (the gate toggles between the two thresholds, so
/// noise around one threshold is not counted as toggling).
pub const GATE_OPEN_ABOVE: f64 = 0.3;
/// Length of the final window the "final" figures average over (s).
pub const FINAL_WINDOW_S: f64 = 0.5;
/// Length of the blocks of the hold window the `stays_low` torque is averaged over (s).
pub const HOLD_BLOCK_S: f64 = 0.25;
/// Length of the blocks the *settled* force figure averages the samples over before it looks
/// for oscillation (s): the command period of 100 Hz, so an oscillation the controller can
/// drive (below 50 Hz) passes almost whole (9.5 Hz keeps 98.5 %) while the white noise of a
/// 1 kHz sensor falls tenfold in variance.
pub const SETTLE_BLOCK_S: f64 = 0.01;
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
    /// Measured force (environment on tool, tool frame, N): pressing reads `F_z < 0`.
    pub force_n: [f64; 3],
    /// The policy's gate value.
    pub gate: f64,
    /// The commanded tool-frame twist `[v (m/s); w (rad/s)]`.
    pub cmd_twist: [f64; 6],
    /// Tool pose in the base frame.
    pub pose_base: Isometry3<f64>,
    /// True when the F/T measurement is a new sample this tick (not one held from before).
    pub fresh_sample: bool,
    /// Age of the F/T measurement the torques and force come from (s; infinite when there is
    /// none yet). Samples older than [`SummaryBuilder::stale_after`] do not enter the final
    /// figures.
    pub ft_age_s: f64,
}

/// The variance white sensor noise alone gives each signal the *settled* criterion looks at
/// (see [`crate::session::judge`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct NoiseFloor {
    /// Variance of the measured F_x, F_y, F_z (N^2).
    pub force_var_n2: [f64; 3],
    /// Variance of each axis of the commanded twist ((m/s)^2, (rad/s)^2).
    pub twist_var: [f64; 6],
}

impl NoiseFloor {
    /// The floor of a sensor with white noise `noise_std_force_n`, `noise_std_torque_nm` per
    /// axis read by `policy` every `dt_s`. A twist axis is the policy's first-order response
    /// (pole `a = exp(-B_d dt / M_d)`, gain `B_f / B_d`) to the error, after its wrench
    /// low-pass (pole `b = 1 - l`); for white input of variance `n^2` the cascade's output
    /// variance is `n^2 (g (1 - a) l)^2 (1 + a b) / ((1 - a^2)(1 - b^2)(1 - a b))`. The gate
    /// is taken fully open for the direct term and the loop open (in contact the loop lowers
    /// it further). With a gate (`alpha > 0`, `F_dy != 0`) the noise also reaches `v_y`
    /// through the gate: its filtered `F_y` noise times the gate's steepest slope `alpha / F_s`
    /// times the drive `F_dy`, through the gate filter and the policy's pole (the same
    /// formula with the gate filter's pole). The floor is an upper bound of what noise alone
    /// does.
    pub fn of(
        noise_std_force_n: [f64; 3],
        noise_std_torque_nm: [f64; 3],
        policy: &crate::control::policy::PolicyParams,
        dt_s: f64,
    ) -> Self {
        use crate::control::policy::PolicyAxis;
        let l = crate::control::policy::filter_gain(policy.filter_cutoff_hz, dt_s);
        let b = 1.0 - l;
        let mut twist_var = [0.0; 6];
        for axis in PolicyAxis::ALL {
            let i = axis.index();
            let input = match i {
                1 | 2 => noise_std_force_n[i],
                3 | 4 => noise_std_torque_nm[i - 3],
                _ => 0.0,
            };
            let a = (-policy.b_d(axis) * dt_s / policy.m_d(axis)).exp();
            let g = policy.b_f(axis) / policy.b_d(axis);
            let gain = g * (1.0 - a) * l;
            twist_var[i] = input * input * gain * gain * cascade_sum_sq(a, b);
            if i == 1 && policy.alpha > 0.0 && policy.f_dy_n != 0.0 {
                let lg = crate::control::policy::filter_gain(policy.gate_filter_cutoff_hz, dt_s);
                let slope = policy.alpha / policy.f_s_n * policy.f_dy_n.abs();
                let gain = g * (1.0 - a) * lg * slope;
                twist_var[i] += input * input * gain * gain * cascade_sum_sq(a, 1.0 - lg);
            }
        }
        NoiseFloor {
            force_var_n2: noise_std_force_n.map(|s| s * s),
            twist_var,
        }
    }
}

/// Sum of the squared impulse response of two first-order poles `a`, `b` in cascade,
/// `1 / ((1 - a z^-1)(1 - b z^-1))`: `(1 + a b) / ((1 - a^2)(1 - b^2)(1 - a b))`.
fn cascade_sum_sq(a: f64, b: f64) -> f64 {
    (1.0 + a * b) / ((1.0 - a * a) * (1.0 - b * b) * (1.0 - a * b))
}

/// Sums for a least-squares line through samples `(t, x)`: additive, so the sums of blocks of
/// a window add up to the window's. What is left around the line is the signal's oscillation
/// (plus noise). Values are taken about a fixed reference (the first value of the signal) for
/// precision.
#[derive(Debug, Clone, Copy, Default)]
struct LineSums {
    n: f64,
    st: f64,
    stt: f64,
    sx: f64,
    sxx: f64,
    stx: f64,
}

impl LineSums {
    fn add(&mut self, t: f64, x: f64) {
        self.n += 1.0;
        self.st += t;
        self.stt += t * t;
        self.sx += x;
        self.sxx += x * x;
        self.stx += t * x;
    }

    fn merge(&mut self, o: &LineSums) {
        self.n += o.n;
        self.st += o.st;
        self.stt += o.stt;
        self.sx += o.sx;
        self.sxx += o.sxx;
        self.stx += o.stx;
    }

    /// Variance of the residual around the line (NaN with fewer than 3 samples).
    fn residual_var(&self) -> f64 {
        if self.n < 3.0 {
            return f64::NAN;
        }
        let n = self.n;
        let ctt = self.stt - self.st * self.st / n;
        let cxx = self.sxx - self.sx * self.sx / n;
        let ctx = self.stx - self.st * self.sx / n;
        let explained = if ctt > 0.0 { ctx * ctx / ctt } else { 0.0 };
        ((cxx - explained) / n).max(0.0)
    }

    /// Peak-to-peak of the sinusoid that adds the variance above `floor_var` (module docs of
    /// [`crate::session::judge`]).
    fn excess_pp(&self, floor_var: f64) -> f64 {
        2.0 * std::f64::consts::SQRT_2 * (self.residual_var() - floor_var).max(0.0).sqrt()
    }
}

/// One [`HOLD_BLOCK_S`] block of the hold figures' statistics.
#[derive(Debug, Clone, Copy)]
struct HoldBlock {
    /// Block number (`floor(t / HOLD_BLOCK_S)`); -1 for an empty slot.
    index: i64,
    /// Lines through the [`SETTLE_BLOCK_S`] means of F_y and F_z.
    force: [LineSums; 2],
    /// Sum over those means of `1 / n` (the noise floor of a mean of `n` samples, per unit
    /// noise variance).
    force_inv_n: f64,
    twist: [LineSums; 6],
    max_misalignment_rad: f64,
    tau_sum: [f64; 2],
    tau_n: f64,
    min_gate: f64,
}

impl HoldBlock {
    const EMPTY: HoldBlock = HoldBlock {
        index: -1,
        force: [LineSums {
            n: 0.0,
            st: 0.0,
            stt: 0.0,
            sx: 0.0,
            sxx: 0.0,
            stx: 0.0,
        }; 2],
        force_inv_n: 0.0,
        twist: [LineSums {
            n: 0.0,
            st: 0.0,
            stt: 0.0,
            sx: 0.0,
            sxx: 0.0,
            stx: 0.0,
        }; 6],
        max_misalignment_rad: f64::NAN,
        tau_sum: [0.0; 2],
        tau_n: 0.0,
        min_gate: f64::NAN,
    };
}

/// The running mean of one force axis over the current [`SETTLE_BLOCK_S`] block.
#[derive(Debug, Clone, Copy, Default)]
struct SettleBlock {
    index: i64,
    n: f64,
    t_sum: f64,
    x_sum: [f64; 2],
}

/// Streams the statistics of the last `hold_window_s` of the run in a ring of
/// [`HOLD_BLOCK_S`] blocks allocated once, so the hold window is the end of what actually
/// ran: a run stopped early (a signal, a fault) is judged on its own last seconds.
#[derive(Debug, Clone)]
struct HoldBuilder {
    /// Length of the window (s).
    hold_s: f64,
    blocks: Vec<HoldBlock>,
    settle: SettleBlock,
    /// Reference the force sums are taken about (the first F_y, F_z seen).
    force_ref: Option<[f64; 2]>,
    last_block: i64,
}

impl HoldBuilder {
    fn new(hold_s: f64) -> Self {
        let n = (hold_s / HOLD_BLOCK_S).ceil().max(1.0) as usize + 1;
        HoldBuilder {
            hold_s,
            blocks: vec![HoldBlock::EMPTY; n],
            settle: SettleBlock {
                index: -1,
                ..SettleBlock::default()
            },
            force_ref: None,
            last_block: -1,
        }
    }

    /// The ring slot of block `index`, emptied when it last held an older block.
    fn block(&mut self, index: i64) -> &mut HoldBlock {
        let n = self.blocks.len() as i64;
        let slot = &mut self.blocks[index.rem_euclid(n) as usize];
        if slot.index != index {
            *slot = HoldBlock {
                index,
                ..HoldBlock::EMPTY
            };
        }
        slot
    }

    fn observe(&mut self, o: &Observation, fresh: bool) {
        if !o.t_s.is_finite() || o.t_s < 0.0 {
            return;
        }
        let index = (o.t_s / HOLD_BLOCK_S + 1e-9).floor() as i64;
        self.last_block = self.last_block.max(index);
        let b = self.block(index);
        for (k, line) in b.twist.iter_mut().enumerate() {
            if o.cmd_twist[k].is_finite() {
                line.add(o.t_s, o.cmd_twist[k]);
            }
        }
        b.min_gate = b.min_gate.min(o.gate);
        if let Some(m) = o.misalignment_rad {
            b.max_misalignment_rad = b.max_misalignment_rad.max(m);
        }
        if !fresh {
            return;
        }
        let tau = [o.tau_xy_nm[0].abs(), o.tau_xy_nm[1].abs()];
        if tau.iter().all(|x| x.is_finite()) {
            b.tau_sum[0] += tau[0];
            b.tau_sum[1] += tau[1];
            b.tau_n += 1.0;
        }
        let f = [o.force_n[1], o.force_n[2]];
        if o.fresh_sample && f.iter().all(|x| x.is_finite()) {
            let settle = (o.t_s / SETTLE_BLOCK_S + 1e-6).floor() as i64;
            if settle != self.settle.index {
                self.close_settle();
                self.settle.index = settle;
            }
            let r = *self.force_ref.get_or_insert(f);
            self.settle.n += 1.0;
            self.settle.t_sum += o.t_s;
            self.settle.x_sum[0] += f[0] - r[0];
            self.settle.x_sum[1] += f[1] - r[1];
        }
    }

    /// Adds the mean of the current settle block to the hold block it started in.
    fn close_settle(&mut self) {
        let s = self.settle;
        self.settle = SettleBlock {
            index: -1,
            ..SettleBlock::default()
        };
        if s.n == 0.0 {
            return;
        }
        let index = (s.index as f64 * SETTLE_BLOCK_S / HOLD_BLOCK_S + 1e-9).floor() as i64;
        let b = self.block(index);
        let t = s.t_sum / s.n;
        b.force[0].add(t, s.x_sum[0] / s.n);
        b.force[1].add(t, s.x_sum[1] / s.n);
        b.force_inv_n += 1.0 / s.n;
    }

    /// The figures over the last `hold_s` of what ran, up to `end_s`.
    fn finish(&self, end_s: f64, floor: &NoiseFloor) -> HoldFigures {
        let mut done = self.clone();
        done.close_settle();
        let last = ((end_s / HOLD_BLOCK_S) - 1e-9).ceil() as i64 - 1;
        let first = last + 1 - (self.hold_s / HOLD_BLOCK_S).round().max(1.0) as i64;
        let mut force = [LineSums::default(); 2];
        let mut force_inv_n = 0.0;
        let mut twist = [LineSums::default(); 6];
        let (mut mis, mut gate, mut block_tau) = (f64::NAN, f64::NAN, f64::NAN);
        for b in done
            .blocks
            .iter()
            .filter(|b| (first..=last).contains(&b.index))
        {
            for (sum, block) in force.iter_mut().zip(&b.force) {
                sum.merge(block);
            }
            force_inv_n += b.force_inv_n;
            for (sum, block) in twist.iter_mut().zip(&b.twist) {
                sum.merge(block);
            }
            mis = mis.max(b.max_misalignment_rad);
            gate = gate.min(b.min_gate);
            if b.tau_n > 0.0 {
                block_tau = block_tau.max(b.tau_sum[0].max(b.tau_sum[1]) / b.tau_n);
            }
        }
        let blocks = force[0].n;
        let force_floor = |axis: usize| {
            if blocks > 0.0 {
                floor.force_var_n2[axis] * force_inv_n / blocks
            } else {
                f64::NAN
            }
        };
        HoldFigures {
            from_s: first.max(0) as f64 * HOLD_BLOCK_S,
            force_pp_n: [
                force[0].excess_pp(force_floor(1)),
                force[1].excess_pp(force_floor(2)),
            ],
            twist_pp: std::array::from_fn(|k| twist[k].excess_pp(floor.twist_var[k])),
            max_misalignment_deg: mis.to_degrees(),
            max_block_tau_nm: block_tau,
            min_gate: gate,
        }
    }
}

/// Figures over the hold window (the last part of the run the *settled* and *stays*
/// criteria judge).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HoldFigures {
    /// Start of the window (s).
    pub from_s: f64,
    /// Sustained oscillation of the measured F_y and F_z, noise taken out (N peak to peak;
    /// NaN without data).
    pub force_pp_n: [f64; 2],
    /// Sustained oscillation of each axis of the commanded twist, noise taken out (m/s,
    /// rad/s peak to peak).
    pub twist_pp: [f64; 6],
    /// Largest true misalignment in the window (deg; NaN without ground truth or data).
    pub max_misalignment_deg: f64,
    /// Largest mean of |tau_x| or |tau_y| over a [`HOLD_BLOCK_S`] block of the window (N m).
    pub max_block_tau_nm: f64,
    /// Smallest gate value in the window.
    pub min_gate: f64,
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
    hold: HoldBuilder,
    floor: NoiseFloor,
    /// The gate's state between the two thresholds: true once below [`GATED_BELOW`], false
    /// again once above [`GATE_OPEN_ABOVE`].
    gate_closed_now: bool,
    gate_closed_ever: bool,
    gate_toggles: u32,
    /// Net travel along tool y since the gate last reopened (m).
    y_travel_since_reopen_m: f64,
}

impl SummaryBuilder {
    /// A builder for a run of `duration_s`; "aligned" means a misalignment below
    /// `aligned_below_deg`. The hold window is the last [`crate::session::judge::DEFAULT_HOLD_WINDOW_S`]
    /// (at most half the run) until [`SummaryBuilder::hold_window`] says otherwise.
    pub fn new(duration_s: f64, aligned_below_deg: f64) -> Self {
        let hold_s = crate::session::judge::DEFAULT_HOLD_WINDOW_S.min(0.5 * duration_s);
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
            hold: HoldBuilder::new(hold_s),
            floor: NoiseFloor::default(),
            gate_closed_now: false,
            gate_closed_ever: false,
            gate_toggles: 0,
            y_travel_since_reopen_m: 0.0,
        }
    }

    /// The builder a scenario's run uses: its duration, alignment threshold, hold window,
    /// the F/T staleness limit and the noise floor of its sensor and policy at the
    /// controller period `dt_s`.
    pub fn for_scenario(
        sc: &crate::session::scenario::Scenario,
        duration_s: f64,
        dt_s: f64,
    ) -> Self {
        let a = &sc.acceptance;
        SummaryBuilder::new(duration_s, a.aligned_below_deg)
            .hold_window(a.hold_window_s(duration_s))
            .stale_after(sc.supervisor.ft_timeout_s)
            .noise_floor(NoiseFloor::of(
                sc.sensor.noise_std_force_n,
                sc.sensor.noise_std_torque_nm,
                &sc.policy,
                dt_s,
            ))
    }

    /// Measurements older than `limit_s` (the supervisor's F/T staleness limit) are stale:
    /// the final torque and force figures then leave them out, and are unavailable (NaN,
    /// `null` in JSON, failing their criteria) when the final window has no fresh sample.
    pub fn stale_after(mut self, limit_s: f64) -> Self {
        self.stale_after_s = limit_s;
        self
    }

    /// The hold window is the last `hold_s` of the run.
    pub fn hold_window(mut self, hold_s: f64) -> Self {
        self.hold = HoldBuilder::new(hold_s);
        self
    }

    /// The variance noise alone gives the signals the *settled* figures look at.
    pub fn noise_floor(mut self, floor: NoiseFloor) -> Self {
        self.floor = floor;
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
            self.max_vy_gated_mps = self.max_vy_gated_mps.max(o.cmd_twist[1].abs());
        }
        if gated && !self.gate_closed_now {
            self.gate_closed_now = true;
            self.gate_closed_ever = true;
            self.gate_toggles += 1;
        } else if o.gate > GATE_OPEN_ABOVE && self.gate_closed_now {
            self.gate_closed_now = false;
            self.gate_toggles += 1;
            self.y_travel_since_reopen_m = 0.0;
        }
        if let Some(last) = self.last_pose {
            let dp: Vector3<f64> = o.pose_base.translation.vector - last.translation.vector;
            let y_axis = o.pose_base.rotation * Vector3::y();
            let dy = dp.dot(&y_axis);
            if dy.is_finite() {
                self.y_travel_total_m += dy;
                self.y_travel_since_reopen_m += dy;
                if gated {
                    self.y_travel_gated_m += dy.abs();
                }
            }
        }
        self.last_pose = Some(o.pose_base);
        let fresh = o.ft_age_s <= self.stale_after_s;
        if o.t_s <= self.duration_s + 1e-9 {
            self.hold.observe(o, fresh);
        }
        if !fresh {
            // A held value is not data: it stays out of the final figures.
            return;
        }
        let sample = [
            o.t_s,
            o.tau_xy_nm[0].abs(),
            o.tau_xy_nm[1].abs(),
            -o.force_n[2],
        ];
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
            gate_closed: self.gate_closed_ever,
            y_travel_after_reopen_m: if self.gate_closed_ever && !self.gate_closed_now {
                self.y_travel_since_reopen_m
            } else {
                f64::NAN
            },
            gate_toggles: self.gate_toggles,
            hold: self
                .hold
                .finish(self.last_t_s.min(self.duration_s), &self.floor),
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
    /// True when the gate closed (below [`GATED_BELOW`]) at some point.
    pub gate_closed: bool,
    /// Net tool travel along its y axis after the gate last reopened (m); NaN when it never
    /// closed or is still closed at the end.
    pub y_travel_after_reopen_m: f64,
    /// Times the gate went from open (above [`GATE_OPEN_ABOVE`]) to closed (below
    /// [`GATED_BELOW`]) or back.
    pub gate_toggles: u32,
    /// Figures over the hold window.
    pub hold: HoldFigures,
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
    /// Sets `passed` and the verdict again from the criteria, after a later judge (the
    /// fault expectations, the safety invariants) changed them. An interrupted run stays
    /// interrupted.
    pub fn rejudge(&mut self) {
        self.passed =
            self.criteria.iter().all(|c| c.pass) && self.verdict != RunVerdict::Interrupted;
        if self.verdict != RunVerdict::Interrupted {
            self.verdict = if self.passed {
                RunVerdict::Pass
            } else {
                RunVerdict::Fail
            };
        }
    }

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::session::judge::Acceptance;

    fn obs(t: f64, contact: bool, mis_deg: f64, gate: f64, y: f64) -> Observation {
        Observation {
            t_s: t,
            in_contact: contact,
            misalignment_rad: Some(mis_deg.to_radians()),
            tau_xy_nm: [0.01, -0.02],
            force_n: [0.0, 0.0, -5.2],
            gate,
            cmd_twist: [0.0, 0.001 * (1.0 - gate), 0.0, 0.0, 0.0, 0.0],
            pose_base: Isometry3::translation(0.0, y, 0.0),
            fresh_sample: true,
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
        let mut b = SummaryBuilder::new(2.0, 1.0).hold_window(0.5);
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
            final_torque_below_nm: Some(0.05),
            hold_window_s: Some(0.5),
            ..Acceptance::default()
        };
        s.judge(&a);
        assert!(s.passed, "{:?}", s.criteria);
        a.aligned_within_s = Some(1.2);
        s.judge(&a);
        assert!(!s.passed);
        let failed: Vec<_> = s
            .criteria
            .iter()
            .filter(|c| !c.pass)
            .map(|c| c.name)
            .collect();
        assert_eq!(failed, ["aligned_within_s"]);
    }

    #[test]
    fn a_run_stopped_early_reports_the_end_of_what_ran() {
        let mut b = SummaryBuilder::new(10.0, 1.0);
        for k in 0..=3000 {
            let mut o = obs(k as f64 * 1e-3, true, 0.5, 1.0, 0.0);
            o.force_n[2] = if k >= 2500 { -4.0 } else { -1.0 };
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
