//! Load-time stability check of the policy gains against a linear model of the contact loop.

use core::fmt;

use nalgebra::{Matrix6, Schur, Vector6};
use serde::{Deserialize, Serialize};

use crate::control::policy::PolicyAxis;
use crate::control::policy::PolicyError;
use crate::control::policy::PolicyParams;
use crate::control::policy::filter_gain;

/// Linear model of the loop the policy closes, used to check gains before a run.
///
/// Per axis with force feedback (y, z, rx, ry) the loop is, one controller tick `dt` at a time:
///
/// 1. the sensor samples the contact: `f = k p` (`p` the tool displacement into the contact,
///    `k` the stiffness of that axis), and the optional low-pass updates `w <- w + l (f - w)`;
/// 2. the policy steps its velocity exactly as [`GraspPolicy`](crate::control::policy::GraspPolicy) does:
///    `v <- a v - (1 - a) (B_f / B_d) w`, `a = exp(-B_d dt / M_d)` (the force error is `-w` plus a
///    constant, which does not affect stability);
/// 3. every `command_every_ticks` ticks the controller sends `v`, which the arm holds as `u`;
/// 4. at each of its DSP cycles (every `arm_dsp_period_s`) the arm latches the last received `u` as
///    its set-point `c` (sample and hold);
/// 5. the arm's velocity `s` follows `c` with first-order lag `arm_tau_s`, and `p` integrates `s`;
///    both are integrated exactly over the tick with `c` held.
///
/// The six states `[p, s, c, u, v, w]` evolve linearly, with one of four tick matrices depending on
/// whether a command is sent and whether the arm latches. Their product over one hyperperiod
/// (`lcm(command_every_ticks, DSP ticks)`) is the monodromy matrix; the loop is stable when its
/// spectral radius is below 1. The phase between the two schedules matters modulo their gcd, so all
/// those phases are checked and the worst one counts.
///
/// Linearisation: along z the error slope is `-1` (`e_z = F_dz - f_c,z`) with the normal stiffness;
/// along rx, ry it is `-k_rot` (a misalignment angle `theta` gives a restoring measured moment
/// `-k_rot theta`); along y the slope is `-g`, and the check uses the gate fully open, `g = 1`, which
/// bounds the slope at the lateral equilibrium `f_c,y = F_dy` (there `g = 1 - alpha tanh(|F_dy|/F_s)`).
/// During a transient that crosses `F_y = 0` with `alpha > 0` the local slope of the gated error
/// reaches `1 + alpha |F_dy| / F_s`; that is a non-linear effect this check does not cover. x and rz
/// have no force feedback (`e = 0`), their velocity only decays, and they are always stable.
/// Saturation is ignored (small-signal model).
///
/// A rotational stiffness estimate: with the contact force `F_e` acting on a sensor plate of radius
/// `r`, eq. (20) gives a moment `r F_e sin(theta)`, i.e. `k_rot ~ r F_e`; if the plate edge also
/// compresses the surface, `k_rot ~ r^2 K`. The default, 5 N m/rad, is `r^2 K` for `r = 4 cm`,
/// `K = 3000 N/m`, and is the larger (more conservative) of the two for a 5 N contact.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GainCheck {
    /// Normal contact stiffness `K` along tool z (N/m). Default 3000; in `[0, 1e7]`; 0 skips z.
    pub contact_stiffness_npm: f64,
    /// Lateral stiffness along tool y, met when the tool pushes sideways into the object (N/m).
    /// Default 3000 (the normal stiffness, worst case); in `[0, 1e7]`; 0 skips y.
    pub lateral_stiffness_npm: f64,
    /// Rotational contact stiffness for rx and ry (N m/rad), see the type docs. Default 5; in
    /// `[0, 1e5]`; 0 skips rx and ry.
    pub rotational_stiffness_nmprad: f64,
    /// Controller tick `dt` (s). Default 0.001; in `[1e-5, 0.1]`.
    pub controller_period_s: f64,
    /// The controller sends the twist every this many ticks. Default 10 (100 Hz); in `[1, 1000]`.
    pub command_every_ticks: u32,
    /// First-order time constant of the arm's velocity response (s). Default 0.05; in `[1e-4, 10]`.
    pub arm_tau_s: f64,
    /// Period at which the arm applies a new command (s); must be a whole number of controller
    /// ticks. Default 0.01 (the Mico DSP loops every 10 ms); in `[controller_period_s, 1]`.
    pub arm_dsp_period_s: f64,
}

impl Default for GainCheck {
    fn default() -> Self {
        GainCheck {
            contact_stiffness_npm: 3000.0,
            lateral_stiffness_npm: 3000.0,
            rotational_stiffness_nmprad: 5.0,
            controller_period_s: 1e-3,
            command_every_ticks: 10,
            arm_tau_s: 0.05,
            arm_dsp_period_s: 0.01,
        }
    }
}

/// Spectral radius of the linearised loop per axis, from [`GainCheck::check`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GainReport {
    /// Indexed by [`PolicyAxis::index`]; `None` where the axis has no force loop (x, rz, a zero
    /// stiffness or a zero `B_f`).
    pub spectral_radius: [Option<f64>; 6],
}

/// Why a gain set was refused at load.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum GainError {
    /// The policy parameters themselves are invalid.
    #[error(transparent)]
    Policy(#[from] PolicyError),
    /// A setting of the loop model is out of bounds.
    #[error("gain check setting `{field}` = {value} is invalid: expected {expected}")]
    InvalidSetting {
        /// Field name.
        field: &'static str,
        /// The rejected value.
        value: f64,
        /// Accepted range and unit, in words.
        expected: &'static str,
    },
    /// The linearised loop of one axis is unstable with the given `B_f`.
    #[error(
        "B_f {axis} = {} is unstable with {} = {} {}, dt = {} ms, command every {command_every_ticks} \
         tick(s), arm tau = {} s, arm DSP period = {} ms (spectral radius {} per {hyperperiod_ticks}-tick \
         hyperperiod); stable for B_f {axis} < {}: lower `{field}` below that (keep a margin, e.g. half) \
         or raise B_d {axis}",
        Sig(*value), stiffness_symbol(*axis), Sig(*stiffness), stiffness_unit(*axis), Sig(dt_s * 1e3),
        Sig(*arm_tau_s), Sig(arm_dsp_period_s * 1e3), Sig(*spectral_radius), Sig(floor_4_digits(*bound))
    )]
    Unstable {
        /// The axis whose loop is unstable.
        axis: PolicyAxis,
        /// Configuration name of the offending gain, e.g. `b_f_linear[2]`.
        field: &'static str,
        /// Its value.
        value: f64,
        /// Largest stable `B_f` of that axis with everything else unchanged (bisection, relative
        /// precision 1e-9).
        bound: f64,
        /// Spectral radius of the hyperperiod matrix at `value`.
        spectral_radius: f64,
        /// Stiffness used for the axis (N/m or N m/rad).
        stiffness: f64,
        /// Controller tick (s).
        dt_s: f64,
        /// Command decimation.
        command_every_ticks: u32,
        /// Arm lag (s).
        arm_tau_s: f64,
        /// Arm DSP period (s).
        arm_dsp_period_s: f64,
        /// Length of the hyperperiod (ticks).
        hyperperiod_ticks: u64,
    },
    /// The eigenvalue solver did not converge (should not happen for finite settings).
    #[error(
        "eigenvalues of the {axis} loop matrix did not converge; check the gain check settings"
    )]
    NoConvergence {
        /// The axis being checked.
        axis: PolicyAxis,
    },
}

fn stiffness_symbol(axis: PolicyAxis) -> &'static str {
    match axis {
        PolicyAxis::Y => "K_lateral",
        PolicyAxis::Rx | PolicyAxis::Ry | PolicyAxis::Rz => "k_rot",
        PolicyAxis::X | PolicyAxis::Z => "K",
    }
}

fn stiffness_unit(axis: PolicyAxis) -> &'static str {
    if axis.is_angular() { "N m/rad" } else { "N/m" }
}

/// Formats a number with at most four significant digits, trailing zeros trimmed (messages only).
struct Sig(f64);

impl fmt::Display for Sig {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let x = self.0;
        if x == 0.0 || !x.is_finite() {
            return write!(f, "{x}");
        }
        let digits = 3 - x.abs().log10().floor() as i32;
        if !(0..=6).contains(&digits) {
            return write!(f, "{x:.3e}");
        }
        let text = format!("{:.*}", digits as usize, x);
        let text = if text.contains('.') {
            text.trim_end_matches('0').trim_end_matches('.')
        } else {
            &text
        };
        f.write_str(text)
    }
}

/// Rounds down to four significant digits, so a printed bound is never above the true one.
fn floor_4_digits(x: f64) -> f64 {
    if x > 0.0 && x.is_finite() {
        let scale = 10f64.powi(3 - x.log10().floor() as i32);
        (x * scale).floor() / scale
    } else {
        x
    }
}

/// Largest hyperperiod the check accepts (ticks).
const MAX_HYPERPERIOD_TICKS: u64 = 100_000;

/// Per-axis coefficients of the linear loop, for one tick.
#[derive(Debug, Clone, Copy)]
struct AxisLoop {
    /// Stiffness times error slope (N/m or N m/rad).
    k: f64,
    /// Filter gain per tick.
    l: f64,
    /// Policy decay per tick.
    a: f64,
    /// Policy steady gain `B_f / B_d`.
    g: f64,
    /// Arm decay per tick `exp(-dt/tau)`.
    b: f64,
    dt: f64,
    tau: f64,
}

impl AxisLoop {
    /// One tick applied to the state `[p, s, c, u, v, w]`.
    fn tick(&self, x: &Vector6<f64>, send: bool, latch: bool) -> Vector6<f64> {
        let (p, s, c, u, v, w) = (x[0], x[1], x[2], x[3], x[4], x[5]);
        let w1 = w + self.l * (self.k * p - w);
        let v1 = self.a * v - (1.0 - self.a) * self.g * w1;
        let u1 = if send { v1 } else { u };
        let c1 = if latch { u1 } else { c };
        let s1 = self.b * s + (1.0 - self.b) * c1;
        let lag = self.tau * (1.0 - self.b);
        let p1 = p + lag * s + (self.dt - lag) * c1;
        Vector6::new(p1, s1, c1, u1, v1, w1)
    }
}

fn gcd(a: u64, b: u64) -> u64 {
    if b == 0 { a } else { gcd(b, a % b) }
}

impl GainCheck {
    /// Checks the settings against their documented bounds.
    pub fn validate(&self) -> Result<(), GainError> {
        let bad = |field, value, expected| {
            Err(GainError::InvalidSetting {
                field,
                value,
                expected,
            })
        };
        let ticks = f64::from(self.command_every_ticks);
        let bounds = [
            (
                "contact_stiffness_npm",
                self.contact_stiffness_npm,
                (0.0, 1e7),
                "a stiffness in [0, 1e7] N/m",
            ),
            (
                "lateral_stiffness_npm",
                self.lateral_stiffness_npm,
                (0.0, 1e7),
                "a stiffness in [0, 1e7] N/m",
            ),
            (
                "rotational_stiffness_nmprad",
                self.rotational_stiffness_nmprad,
                (0.0, 1e5),
                "a stiffness in [0, 1e5] N m/rad",
            ),
            (
                "controller_period_s",
                self.controller_period_s,
                (1e-5, 0.1),
                "a period in [1e-5, 0.1] s",
            ),
            (
                "command_every_ticks",
                ticks,
                (1.0, 1000.0),
                "a whole number of ticks in [1, 1000]",
            ),
            (
                "arm_tau_s",
                self.arm_tau_s,
                (1e-4, 10.0),
                "a time constant in [1e-4, 10] s",
            ),
            (
                "arm_dsp_period_s",
                self.arm_dsp_period_s,
                (self.controller_period_s, 1.0),
                "a period in [controller_period_s, 1] s",
            ),
        ];
        for (field, value, (lo, hi), expected) in bounds {
            if !(value.is_finite() && value >= lo && value <= hi) {
                return bad(field, value, expected);
            }
        }
        let ratio = self.arm_dsp_period_s / self.controller_period_s;
        if (ratio - ratio.round()).abs() > 1e-6 * ratio {
            return bad(
                "arm_dsp_period_s",
                self.arm_dsp_period_s,
                "a whole multiple of controller_period_s",
            );
        }
        if self.schedule().1 > MAX_HYPERPERIOD_TICKS {
            return bad(
                "command_every_ticks",
                ticks,
                "a decimation whose hyperperiod with the DSP period is at most 100000 ticks",
            );
        }
        Ok(())
    }

    /// The DSP period in ticks and the hyperperiod in ticks (settings assumed valid).
    fn schedule(&self) -> (u64, u64) {
        let dsp = (self.arm_dsp_period_s / self.controller_period_s).round() as u64;
        let n = u64::from(self.command_every_ticks);
        (dsp, n / gcd(n, dsp) * dsp)
    }

    /// Stiffness times error slope of an axis; `None` when the axis has no force loop.
    fn loop_stiffness(&self, axis: PolicyAxis) -> Option<f64> {
        let k = match axis {
            PolicyAxis::X | PolicyAxis::Rz => 0.0,
            PolicyAxis::Y => self.lateral_stiffness_npm,
            PolicyAxis::Z => self.contact_stiffness_npm,
            PolicyAxis::Rx | PolicyAxis::Ry => self.rotational_stiffness_nmprad,
        };
        (k > 0.0).then_some(k)
    }

    /// [`GainCheck::loop_stiffness`] of `axis`, once both the settings and `params` are valid.
    fn validated_loop(
        &self,
        params: &PolicyParams,
        axis: PolicyAxis,
    ) -> Result<Option<f64>, GainError> {
        self.validate()?;
        params.validate()?;
        Ok(self.loop_stiffness(axis))
    }

    /// Spectral radius with `B_f` of `axis` replaced by `b_f`, worst over schedule phases.
    fn radius_with(
        &self,
        params: &PolicyParams,
        axis: PolicyAxis,
        k: f64,
        b_f: f64,
    ) -> Result<f64, GainError> {
        let dt = self.controller_period_s;
        let lp = AxisLoop {
            k,
            l: filter_gain(params.filter_cutoff_hz, dt),
            a: (-params.b_d(axis) * dt / params.m_d(axis)).exp(),
            g: b_f / params.b_d(axis),
            b: (-dt / self.arm_tau_s).exp(),
            dt,
            tau: self.arm_tau_s,
        };
        let (dsp, hyper) = self.schedule();
        let n = u64::from(self.command_every_ticks);
        let mut worst: f64 = 0.0;
        for phase in 0..gcd(n, dsp) {
            let mut m = Matrix6::<f64>::identity();
            for col in 0..6 {
                let mut x = m.column(col).into_owned();
                for t in 0..hyper {
                    x = lp.tick(&x, t % n == 0, (t + phase) % dsp == 0);
                }
                m.set_column(col, &x);
            }
            let schur = Schur::try_new(m, f64::EPSILON, 100_000)
                .ok_or(GainError::NoConvergence { axis })?;
            let rho = schur
                .complex_eigenvalues()
                .iter()
                .map(|z| z.norm())
                .fold(0.0, f64::max);
            if !rho.is_finite() {
                return Err(GainError::NoConvergence { axis });
            }
            worst = worst.max(rho);
        }
        Ok(worst)
    }

    /// Spectral radius of the hyperperiod matrix of `axis` with the gains in `params`; `None` when
    /// the axis has no force loop (x, rz, zero stiffness or zero `B_f`).
    pub fn spectral_radius(
        &self,
        params: &PolicyParams,
        axis: PolicyAxis,
    ) -> Result<Option<f64>, GainError> {
        let k = self.validated_loop(params, axis)?;
        let b_f = params.b_f(axis);
        match k {
            Some(k) if b_f > 0.0 => self.radius_with(params, axis, k, b_f).map(Some),
            _ => Ok(None),
        }
    }

    /// Largest stable `B_f` of `axis` with all other gains as in `params` (bisection to a relative
    /// precision of 1e-9, searching up to 1e6); `None` when the axis has no force loop and
    /// `Some(f64::INFINITY)` when no unstable value was found.
    pub fn force_gain_bound(
        &self,
        params: &PolicyParams,
        axis: PolicyAxis,
    ) -> Result<Option<f64>, GainError> {
        let Some(k) = self.validated_loop(params, axis)? else {
            return Ok(None);
        };
        let stable = |b_f: f64| self.radius_with(params, axis, k, b_f).map(|r| r < 1.0);
        // Bracket: lo stable (0 is the open loop), hi unstable.
        let mut lo = 0.0;
        let mut hi = params.b_f(axis).max(1e-6);
        while stable(hi)? {
            lo = hi;
            hi *= 2.0;
            if hi > 1e6 {
                return Ok(Some(f64::INFINITY));
            }
        }
        while hi - lo > 1e-9 * hi {
            let mid = 0.5 * (lo + hi);
            if stable(mid)? {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        Ok(Some(0.5 * (lo + hi)))
    }

    /// Checks every axis; the first unstable one is reported with its stable bound.
    pub fn check(&self, params: &PolicyParams) -> Result<GainReport, GainError> {
        self.validate()?;
        params.validate()?;
        let mut report = GainReport {
            spectral_radius: [None; 6],
        };
        let (_, hyper) = self.schedule();
        for axis in PolicyAxis::ALL {
            let rho = self.spectral_radius(params, axis)?;
            if let (Some(rho), Some(k)) = (rho, self.loop_stiffness(axis)) {
                if rho < 1.0 {
                    report.spectral_radius[axis.index()] = Some(rho);
                    continue;
                }
                let bound = self
                    .force_gain_bound(params, axis)?
                    .unwrap_or(f64::INFINITY);
                return Err(GainError::Unstable {
                    axis,
                    field: PolicyParams::b_f_field(axis),
                    value: params.b_f(axis),
                    bound,
                    spectral_radius: rho,
                    stiffness: k,
                    dt_s: self.controller_period_s,
                    command_every_ticks: self.command_every_ticks,
                    arm_tau_s: self.arm_tau_s,
                    arm_dsp_period_s: self.arm_dsp_period_s,
                    hyperperiod_ticks: hyper,
                });
            }
        }
        Ok(report)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_gains_are_stable() {
        let report = GainCheck::default()
            .check(&PolicyParams::default())
            .expect("defaults stable");
        for axis in [PolicyAxis::Y, PolicyAxis::Z, PolicyAxis::Rx, PolicyAxis::Ry] {
            let rho = report.spectral_radius[axis.index()].expect("loop");
            assert!(rho < 1.0, "{axis}: {rho}");
        }
        assert_eq!(report.spectral_radius[PolicyAxis::X.index()], None);
        assert_eq!(report.spectral_radius[PolicyAxis::Rz.index()], None);
    }

    #[test]
    fn wrench_filter_lag_lowers_the_stable_bound() {
        let check = GainCheck::default();
        let plain = PolicyParams::default();
        let filtered = PolicyParams {
            filter_cutoff_hz: 2.0,
            ..PolicyParams::default()
        };
        let b_plain = check.force_gain_bound(&plain, PolicyAxis::Z).expect("ok");
        let b_filtered = check
            .force_gain_bound(&filtered, PolicyAxis::Z)
            .expect("ok");
        assert!(b_filtered.expect("loop") < b_plain.expect("loop"));
    }

    #[test]
    fn axes_without_feedback_have_no_bound() {
        let check = GainCheck {
            contact_stiffness_npm: 0.0,
            ..GainCheck::default()
        };
        let p = PolicyParams::default();
        assert_eq!(check.force_gain_bound(&p, PolicyAxis::X), Ok(None));
        assert_eq!(check.force_gain_bound(&p, PolicyAxis::Z), Ok(None));
        assert_eq!(check.spectral_radius(&p, PolicyAxis::Rz), Ok(None));
    }

    #[test]
    fn invalid_settings_are_rejected_with_their_name() {
        type Edit = fn(&mut GainCheck);
        let table: &[(&str, Edit)] = &[
            ("contact_stiffness_npm", |g| g.contact_stiffness_npm = -1.0),
            ("lateral_stiffness_npm", |g| {
                g.lateral_stiffness_npm = f64::NAN
            }),
            ("rotational_stiffness_nmprad", |g| {
                g.rotational_stiffness_nmprad = f64::INFINITY
            }),
            ("controller_period_s", |g| g.controller_period_s = 0.0),
            ("command_every_ticks", |g| g.command_every_ticks = 0),
            ("arm_tau_s", |g| g.arm_tau_s = 0.0),
            ("arm_dsp_period_s", |g| g.arm_dsp_period_s = 0.0105),
            ("arm_dsp_period_s", |g| g.arm_dsp_period_s = 1e-4),
        ];
        for (name, edit) in table {
            let mut g = GainCheck::default();
            edit(&mut g);
            match g.validate() {
                Err(GainError::InvalidSetting { field, .. }) => assert_eq!(field, *name),
                other => panic!("{name}: expected InvalidSetting, got {other:?}"),
            }
        }
    }

    #[test]
    fn sig_prints_four_significant_digits() {
        assert_eq!(Sig(0.012346).to_string(), "0.01235");
        assert_eq!(Sig(3000.0).to_string(), "3000");
        assert_eq!(Sig(1.0).to_string(), "1");
        assert_eq!(Sig(0.05).to_string(), "0.05");
        assert_eq!(Sig(-1.23456e-9).to_string(), "-1.235e-9");
    }
}
