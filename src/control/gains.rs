//! Load-time stability check of the policy gains against a linear model of the contact loop.

use core::fmt;

use nalgebra::{DMatrix, Schur};
use serde::{Deserialize, Serialize};

use crate::control::policy::PolicyAxis;
use crate::control::policy::PolicyError;
use crate::control::policy::PolicyParams;
use crate::control::policy::filter_gain;

/// Linear model of the loop the policy closes, used to check gains before a run.
///
/// Per axis with force feedback (y, z, rx, ry) and per way the contact loads that axis (a
/// [`ContactLoop`]), the loop is, one controller tick `dt` at a time:
///
/// 1. the contact responds to the tool's displacement `p` into it and its velocity `s`:
///    `f = k p + c s` (a stiffness `k` and a damping `c`, see below); the rig's sensor samples
///    it every tick;
/// 2. the policy sees that sample `measurement_delay_ticks` ticks later, and its optional
///    low-pass updates `w <- w + l (f - w)`;
/// 3. the policy steps its velocity exactly as [`GraspPolicy`](crate::control::policy::GraspPolicy) does:
///    `v <- a v - (1 - a) (B_f / B_d) w`, `a = exp(-B_d dt / M_d)` (the force error is `-w` plus a
///    constant, which does not affect stability);
/// 4. every `command_every_ticks` ticks the controller sends `v` as `u`, which reaches the arm
///    `command_delay_ticks` ticks later;
/// 5. at each of its DSP cycles (every `arm_dsp_period_s`) the arm latches the last `u` it
///    received as its set-point `c` (sample and hold);
/// 6. the arm's velocity `s` follows `c` with first-order lag `arm_tau_s`, and `p` integrates `s`;
///    both are integrated exactly over the tick with `c` held.
///
/// The states `[p, s, c, u, v, w]`, plus one per tick of each delay, evolve linearly, with one of
/// four tick matrices depending on whether a command is sent and whether the arm latches. Their
/// product over one hyperperiod (`lcm(command_every_ticks, DSP ticks)`) is the monodromy matrix;
/// the loop is stable when its spectral radius is below 1. The phase between the two schedules
/// matters modulo their gcd, so all those phases are checked and the worst one counts. With
/// `k = 0` (a purely viscous load) the displacement `p` feeds nothing back: its eigenvalue 1 is
/// left out, and the loop is judged on the others.
///
/// **Transport delays.** In the bench's in-process loop (virtual bus, no latency) the F/T
/// reading the policy uses in a tick was sampled in the previous device tick, and a twist sent
/// in a tick reaches the arm's command queue in the next one: one tick each way, the defaults.
/// Each tick of bus latency adds one to the measurement path; the command path takes
/// `max(1, latency)` ticks (the device reads the bus at the start of the next tick in any case).
/// They matter near the boundary: without them the model put the regularised-friction bottle
/// loop below (spectral radius 0.987) the bench that oscillated at 9.5 Hz; with them it is at
/// 1.010, and the boundary (regularisation speed 1.06 mm/s) lies between the 1.0 mm/s that
/// oscillated on the bench and 1.1 mm/s that did not.
///
/// **What loads each axis** ([`GainCheck::plants`]):
/// * z ([`ContactLoop::Normal`]): the normal penalty spring, `k = K`, `c` = its damping;
/// * y, every way the contact can load it: the normal spring met when the tool pushes sideways
///   into an object ([`ContactLoop::Lateral`], `k = K`, `c` = the normal damping); the LuGre
///   bristles of a stuck contact ([`ContactLoop::Tangential`], `k = sigma0`,
///   `c = sigma1 + sigma2`); and, with regularised Coulomb friction, its viscous slope below
///   `v_reg` ([`ContactLoop::FrictionSlope`], `k = 0`, `c = mu F_dz / v_reg`, `F_dz` the policy's
///   normal force target). Each is checked on its own, and the axis is stable when all are;
/// * rx, ry ([`ContactLoop::Rotational`]): `k = k_rot`, no damping.
///
/// A sliding LuGre contact does not load y: at steady sliding the friction does not change with
/// the slip speed (without viscous friction), so it closes no loop.
///
/// Linearisation: along z the error slope is `-1` (`e_z = F_dz - f_c,z`); along rx, ry it is
/// `-k_rot` (a misalignment angle `theta` gives a restoring measured moment `-k_rot theta`); along
/// y the slope is `-g`, and the check uses the gate fully open, `g = 1`, which bounds the slope at
/// the lateral equilibrium `f_c,y = F_dy` (there `g = 1 - alpha tanh(|F_dy|/F_s)`). During a
/// transient that crosses `F_y = 0` with `alpha > 0` the local slope of the gated error reaches
/// `1 + alpha |F_dy| / F_s`; that is a non-linear effect this check does not cover. x and rz have
/// no force feedback in the policy (eq. 22 has none: `B_f x`, `b_f_linear[0]`, and `B_f rz` are
/// not used), so their velocity only decays and they are always stable, although the contact
/// loads x as it loads y. Saturation is ignored (small-signal model).
///
/// A rotational stiffness estimate: with the contact force `F_e` acting on a sensor plate of radius
/// `r`, eq. (20) gives a moment `r F_e sin(theta)`, i.e. `k_rot ~ r F_e` (the paper contact law's
/// value); if the plate edge also compresses the surface, `k_rot ~ r^2 K`. The default,
/// 5 N m/rad, is `r^2 K` for `r = 4 cm`, `K = 3000 N/m`, and is the larger (more conservative) of
/// the two for a 5 N contact.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GainCheck {
    /// Normal contact stiffness `K` along tool z (N/m). Default 3000; in `[0, 1e7]`; 0 skips z.
    pub contact_stiffness_npm: f64,
    /// Damping of the normal contact on the penetration rate (N s/m), with `K` along z. Default
    /// 10; in `[0, 1e5]`.
    pub contact_damping_nspm: f64,
    /// Lateral stiffness along tool y, met when the tool pushes sideways into the object (N/m).
    /// Default 3000 (the normal stiffness, worst case); in `[0, 1e7]`; 0 skips that loop.
    pub lateral_stiffness_npm: f64,
    /// Damping of that lateral load (N s/m). Default 10 (the normal damping); in `[0, 1e5]`.
    pub lateral_damping_nspm: f64,
    /// Tangential (bristle, pre-sliding) stiffness `sigma0` of a stuck LuGre contact along tool y
    /// (N/m). Default 2400 (the contact model's default); in `[0, 1e7]`; 0 skips that loop
    /// (no LuGre friction).
    pub tangential_stiffness_npm: f64,
    /// Damping of the stuck contact along y, `sigma1 + sigma2` (N s/m). Default 8; in `[0, 1e5]`.
    pub tangential_damping_nspm: f64,
    /// Sliding friction force `mu F_dz` of a regularised Coulomb contact (N): with
    /// `friction_regularisation_mps` it sets the viscous slope `mu F_dz / v_reg` below `v_reg`.
    /// Default 0 (no regularised friction); in `[0, 1e4]`; 0 skips that loop.
    pub friction_force_n: f64,
    /// Regularisation speed `v_reg` of that friction (m/s). Default 0.001; in `[1e-6, 1]`.
    pub friction_regularisation_mps: f64,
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
    /// Age of the F/T reading the policy uses, in ticks (see the type docs). Default 1; in
    /// `[0, 100]`.
    pub measurement_delay_ticks: u32,
    /// Ticks from sending a twist to its arrival at the arm (see the type docs). Default 1; in
    /// `[0, 100]`.
    pub command_delay_ticks: u32,
}

impl Default for GainCheck {
    fn default() -> Self {
        GainCheck {
            contact_stiffness_npm: 3000.0,
            contact_damping_nspm: 10.0,
            lateral_stiffness_npm: 3000.0,
            lateral_damping_nspm: 10.0,
            tangential_stiffness_npm: 2400.0,
            tangential_damping_nspm: 8.0,
            friction_force_n: 0.0,
            friction_regularisation_mps: 1e-3,
            rotational_stiffness_nmprad: 5.0,
            controller_period_s: 1e-3,
            command_every_ticks: 10,
            arm_tau_s: 0.05,
            arm_dsp_period_s: 0.01,
            measurement_delay_ticks: 1,
            command_delay_ticks: 1,
        }
    }
}

/// A way the contact loads an axis in [`GainCheck`]'s model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[non_exhaustive]
pub enum ContactLoop {
    /// z: the normal penalty spring `K` and its damping.
    Normal,
    /// y: the normal spring `K` (and damping) met when the tool pushes sideways into an object.
    Lateral,
    /// y: the bristles of a stuck LuGre contact, `sigma0` and `sigma1 + sigma2`.
    Tangential,
    /// y: regularised Coulomb friction below `v_reg`, a viscous slope `mu F_dz / v_reg`.
    FrictionSlope,
    /// rx, ry: the rotational stiffness of the plate on the surface.
    Rotational,
}

impl ContactLoop {
    /// The loop in words, for messages.
    pub fn describe(self) -> &'static str {
        match self {
            ContactLoop::Normal => "the normal contact",
            ContactLoop::Lateral => "the lateral contact (the normal spring, pushed sideways)",
            ContactLoop::Tangential => "the tangential bristles of a stuck LuGre contact",
            ContactLoop::FrictionSlope => "the viscous slope of regularised friction",
            ContactLoop::Rotational => "the rotational contact stiffness",
        }
    }

    /// Symbols of the stiffness and the damping, for messages.
    fn symbols(self) -> (&'static str, &'static str) {
        match self {
            ContactLoop::Normal => ("K", "c"),
            ContactLoop::Lateral => ("K_lateral", "c"),
            ContactLoop::Tangential => ("sigma0", "sigma1 + sigma2"),
            ContactLoop::FrictionSlope => ("k", "mu F_dz / v_reg"),
            ContactLoop::Rotational => ("k_rot", "c_rot"),
        }
    }
}

/// One load of an axis: `f = k p + c s` ([`GainCheck`] type docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisPlant {
    /// Which way the contact loads the axis.
    pub contact: ContactLoop,
    /// Stiffness `k` (N/m, or N m/rad for rx, ry).
    pub stiffness: f64,
    /// Damping `c` on the velocity (N s/m, or N m s/rad).
    pub damping: f64,
}

/// A contact parameter's stable limit, reported with an unstable loop where one is useful.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum ContactBound {
    /// Largest stable tangential stiffness `sigma0` (N/m) with everything else unchanged
    /// (bisection, relative precision 1e-6, printed rounded down).
    TangentialStiffness(f64),
    /// Smallest stable regularisation speed `v_reg` (m/s) with everything else unchanged
    /// (bisection on the slope, relative precision 1e-6, printed rounded up).
    FrictionRegularisation(f64),
}

/// Spectral radius of the linearised loop per axis, from [`GainCheck::check`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GainReport {
    /// Indexed by [`PolicyAxis::index`]: the largest radius over the axis's loads; `None` where
    /// the axis has no force loop (x, rz, zero stiffness and damping, or a zero `B_f`).
    pub spectral_radius: [Option<f64>; 6],
    /// The load with that largest radius, per axis.
    pub worst_loop: [Option<ContactLoop>; 6],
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
        "B_f {axis} = {} is unstable against {} ({}), dt = {} ms, command every \
         {command_every_ticks} tick(s), arm tau = {} s, arm DSP period = {} ms, transport delay \
         {measurement_delay_ticks} tick(s) to the policy and {command_delay_ticks} to the arm \
         (spectral radius {} per {hyperperiod_ticks}-tick hyperperiod); stable for B_f {axis} < {}: \
         lower `{field}` below that (keep a margin, e.g. half) or raise B_d {axis}{}",
        Sig(*value), contact.describe(), plant_text(*axis, *contact, *stiffness, *damping),
        Sig(dt_s * 1e3), Sig(*arm_tau_s), Sig(arm_dsp_period_s * 1e3), Sig(*spectral_radius),
        Sig(floor_4_digits(*bound)), contact_hint(*contact_bound)
    )]
    Unstable {
        /// The axis whose loop is unstable.
        axis: PolicyAxis,
        /// Configuration name of the offending gain, e.g. `b_f_linear[2]`.
        field: &'static str,
        /// Its value.
        value: f64,
        /// Largest `B_f` of that axis stable against every load of the axis, everything else
        /// unchanged (bisection, relative precision 1e-9).
        bound: f64,
        /// Spectral radius of the hyperperiod matrix at `value`, of the worst load.
        spectral_radius: f64,
        /// The worst load of the axis.
        contact: ContactLoop,
        /// Its stiffness (N/m or N m/rad).
        stiffness: f64,
        /// Its damping (N s/m or N m s/rad).
        damping: f64,
        /// The contact parameter's stable limit for that load, where the model gives one:
        /// the tangential stiffness of a stuck LuGre contact, the regularisation speed of
        /// regularised friction.
        contact_bound: Option<ContactBound>,
        /// Controller tick (s).
        dt_s: f64,
        /// Command decimation.
        command_every_ticks: u32,
        /// Arm lag (s).
        arm_tau_s: f64,
        /// Arm DSP period (s).
        arm_dsp_period_s: f64,
        /// Measurement delay (ticks).
        measurement_delay_ticks: u32,
        /// Command delay (ticks).
        command_delay_ticks: u32,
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

/// The load's stiffness and damping in words, e.g. `K = 3000 N/m, c = 10 N s/m`.
fn plant_text(axis: PolicyAxis, contact: ContactLoop, k: f64, c: f64) -> String {
    let (k_sym, c_sym) = contact.symbols();
    let (k_unit, c_unit) = if axis.is_angular() {
        ("N m/rad", "N m s/rad")
    } else {
        ("N/m", "N s/m")
    };
    if contact == ContactLoop::Rotational && c == 0.0 {
        format!("{k_sym} = {} {k_unit}", Sig(k))
    } else {
        format!(
            "{k_sym} = {} {k_unit}, {c_sym} = {} {c_unit}",
            Sig(k),
            Sig(c)
        )
    }
}

/// What to change in the contact, when the model gives a bound for it.
fn contact_hint(bound: Option<ContactBound>) -> String {
    match bound {
        Some(ContactBound::TangentialStiffness(k)) => format!(
            "; or lower `contact.tangential_stiffness_n_per_m` below {} N/m, the largest stable \
             tangential stiffness with these gains",
            Sig(floor_4_digits(k))
        ),
        Some(ContactBound::FrictionRegularisation(v)) => format!(
            "; or raise `contact.friction_regularisation_mps` above {} m/s (the slope \
             mu F_dz / v_reg falls as it grows), or set `contact.friction_model = \"lugre\"`, \
             whose stuck contact is a spring instead of a viscous slope",
            Sig(ceil_4_digits(v))
        ),
        None => String::new(),
    }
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
        if (-3..0).contains(&digits) {
            // 1e4 up to 1e7: a whole number, rounded to four significant digits.
            let scale = 10f64.powi(-digits);
            return write!(f, "{}", (x / scale).round() * scale);
        }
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

/// Rounds down to four significant digits, so a printed upper bound is never above the true one.
fn floor_4_digits(x: f64) -> f64 {
    if x > 0.0 && x.is_finite() {
        let scale = 10f64.powi(3 - x.log10().floor() as i32);
        (x * scale).floor() / scale
    } else {
        x
    }
}

/// Rounds up to four significant digits, so a printed lower bound is never below the true one.
fn ceil_4_digits(x: f64) -> f64 {
    if x > 0.0 && x.is_finite() {
        let scale = 10f64.powi(3 - x.log10().floor() as i32);
        (x * scale).ceil() / scale
    } else {
        x
    }
}

/// Largest hyperperiod the check accepts (ticks).
const MAX_HYPERPERIOD_TICKS: u64 = 100_000;

/// Largest transport delay the check accepts (ticks).
const MAX_DELAY_TICKS: u32 = 100;

/// Number of leading states `[p, s, c, u, v, w]`; the delay lines follow.
const CORE_STATES: usize = 6;

/// Per-axis coefficients of the linear loop, for one tick.
#[derive(Debug, Clone, Copy)]
struct AxisLoop {
    /// Stiffness times error slope (N/m or N m/rad).
    k: f64,
    /// Damping times error slope (N s/m or N m s/rad).
    c: f64,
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
    /// Measurement delay (ticks).
    dm: usize,
    /// Command delay (ticks).
    dc: usize,
}

impl AxisLoop {
    /// Number of states: `[p, s, c, u, v, w]`, the `dm` delayed samples (newest first), the
    /// `dc` commands in flight (newest first).
    fn dim(&self) -> usize {
        CORE_STATES + self.dm + self.dc
    }

    /// One tick from the state `x` to `out` (both of length [`AxisLoop::dim`]).
    fn tick(&self, x: &[f64], out: &mut [f64], send: bool, latch: bool) {
        let (p, s, c, u, v, w) = (x[0], x[1], x[2], x[3], x[4], x[5]);
        let f_now = self.k * p + self.c * s;
        let meas = CORE_STATES;
        let f_used = if self.dm > 0 {
            out[meas..meas + self.dm].copy_from_slice(&x[meas..meas + self.dm]);
            out.copy_within(meas..meas + self.dm - 1, meas + 1);
            out[meas] = f_now;
            x[meas + self.dm - 1]
        } else {
            f_now
        };
        let w1 = w + self.l * (f_used - w);
        let v1 = self.a * v - (1.0 - self.a) * self.g * w1;
        let u1 = if send { v1 } else { u };
        let cmd = meas + self.dm;
        let u_arm = if self.dc > 0 {
            out[cmd..cmd + self.dc].copy_from_slice(&x[cmd..cmd + self.dc]);
            out.copy_within(cmd..cmd + self.dc - 1, cmd + 1);
            out[cmd] = u1;
            x[cmd + self.dc - 1]
        } else {
            u1
        };
        let c1 = if latch { u_arm } else { c };
        let s1 = self.b * s + (1.0 - self.b) * c1;
        let lag = self.tau * (1.0 - self.b);
        let p1 = p + lag * s + (self.dt - lag) * c1;
        out[..CORE_STATES].copy_from_slice(&[p1, s1, c1, u1, v1, w1]);
    }
}

fn gcd(a: u64, b: u64) -> u64 {
    if b == 0 { a } else { gcd(b, a % b) }
}

/// The supremum of `{x >= 0 : stable(x)}`, assumed an interval `[0, x*)` with `stable(0)`,
/// searched from `start` up to `max` (bisection to relative precision `rel`); `INFINITY` when
/// `max` is still stable.
fn largest_stable(
    mut stable: impl FnMut(f64) -> Result<bool, GainError>,
    start: f64,
    max: f64,
    rel: f64,
) -> Result<f64, GainError> {
    let mut lo = 0.0;
    let mut hi = start;
    while stable(hi)? {
        lo = hi;
        hi *= 2.0;
        if hi > max {
            return Ok(f64::INFINITY);
        }
    }
    while hi - lo > rel * hi {
        let mid = 0.5 * (lo + hi);
        if stable(mid)? {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Ok(0.5 * (lo + hi))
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
        let stiffness = (0.0, 1e7);
        let damping = (0.0, 1e5);
        let delay = (0.0, f64::from(MAX_DELAY_TICKS));
        let bounds = [
            (
                "contact_stiffness_npm",
                self.contact_stiffness_npm,
                stiffness,
                "a stiffness in [0, 1e7] N/m",
            ),
            (
                "contact_damping_nspm",
                self.contact_damping_nspm,
                damping,
                "a damping in [0, 1e5] N s/m",
            ),
            (
                "lateral_stiffness_npm",
                self.lateral_stiffness_npm,
                stiffness,
                "a stiffness in [0, 1e7] N/m",
            ),
            (
                "lateral_damping_nspm",
                self.lateral_damping_nspm,
                damping,
                "a damping in [0, 1e5] N s/m",
            ),
            (
                "tangential_stiffness_npm",
                self.tangential_stiffness_npm,
                stiffness,
                "a stiffness in [0, 1e7] N/m",
            ),
            (
                "tangential_damping_nspm",
                self.tangential_damping_nspm,
                damping,
                "a damping in [0, 1e5] N s/m",
            ),
            (
                "friction_force_n",
                self.friction_force_n,
                (0.0, 1e4),
                "a force in [0, 1e4] N",
            ),
            (
                "friction_regularisation_mps",
                self.friction_regularisation_mps,
                (1e-6, 1.0),
                "a speed in [1e-6, 1] m/s",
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
            (
                "measurement_delay_ticks",
                f64::from(self.measurement_delay_ticks),
                delay,
                "a whole number of ticks in [0, 100]",
            ),
            (
                "command_delay_ticks",
                f64::from(self.command_delay_ticks),
                delay,
                "a whole number of ticks in [0, 100]",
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

    /// The loads of `axis` in the model (see the type docs); none for x and rz, and a load with
    /// zero stiffness and zero damping is left out.
    pub fn plants(&self, axis: PolicyAxis) -> impl Iterator<Item = AxisPlant> + use<> {
        let plant = |contact, stiffness, damping| AxisPlant {
            contact,
            stiffness,
            damping,
        };
        let loads: [Option<AxisPlant>; 3] = match axis {
            PolicyAxis::X | PolicyAxis::Rz => [None; 3],
            PolicyAxis::Z => [
                Some(plant(
                    ContactLoop::Normal,
                    self.contact_stiffness_npm,
                    self.contact_damping_nspm,
                )),
                None,
                None,
            ],
            PolicyAxis::Y => [
                Some(plant(
                    ContactLoop::Tangential,
                    self.tangential_stiffness_npm,
                    self.tangential_damping_nspm,
                )),
                Some(plant(
                    ContactLoop::FrictionSlope,
                    0.0,
                    self.friction_force_n / self.friction_regularisation_mps,
                )),
                Some(plant(
                    ContactLoop::Lateral,
                    self.lateral_stiffness_npm,
                    self.lateral_damping_nspm,
                )),
            ],
            PolicyAxis::Rx | PolicyAxis::Ry => [
                Some(plant(
                    ContactLoop::Rotational,
                    self.rotational_stiffness_nmprad,
                    0.0,
                )),
                None,
                None,
            ],
        };
        // A tangential damping without bristles is not a load: no LuGre friction at all.
        loads.into_iter().flatten().filter(|p| {
            p.stiffness > 0.0 || (p.damping > 0.0 && p.contact == ContactLoop::FrictionSlope)
        })
    }

    /// Checks the settings and `params`.
    fn validate_all(&self, params: &PolicyParams) -> Result<(), GainError> {
        self.validate()?;
        params.validate()?;
        Ok(())
    }

    /// Spectral radius of `plant` on `axis` with `B_f` of `axis` replaced by `b_f`, worst over
    /// schedule phases (settings and params assumed valid).
    fn radius_with(
        &self,
        params: &PolicyParams,
        axis: PolicyAxis,
        plant: &AxisPlant,
        b_f: f64,
    ) -> Result<f64, GainError> {
        let dt = self.controller_period_s;
        let lp = AxisLoop {
            k: plant.stiffness,
            c: plant.damping,
            l: filter_gain(params.filter_cutoff_hz, dt),
            a: (-params.b_d(axis) * dt / params.m_d(axis)).exp(),
            g: b_f / params.b_d(axis),
            b: (-dt / self.arm_tau_s).exp(),
            dt,
            tau: self.arm_tau_s,
            dm: self.measurement_delay_ticks as usize,
            dc: self.command_delay_ticks as usize,
        };
        let (dsp, hyper) = self.schedule();
        let n = u64::from(self.command_every_ticks);
        let dim = lp.dim();
        // Without stiffness, p feeds nothing back: leave out its eigenvalue 1.
        let skip = usize::from(lp.k == 0.0);
        let mut x = vec![0.0; dim];
        let mut next = vec![0.0; dim];
        let mut worst: f64 = 0.0;
        for phase in 0..gcd(n, dsp) {
            let mut m = DMatrix::<f64>::zeros(dim, dim);
            for col in 0..dim {
                x.fill(0.0);
                x[col] = 1.0;
                for t in 0..hyper {
                    lp.tick(&x, &mut next, t % n == 0, (t + phase) % dsp == 0);
                    core::mem::swap(&mut x, &mut next);
                }
                m.column_mut(col).copy_from_slice(&x);
            }
            let m = m.view((skip, skip), (dim - skip, dim - skip)).into_owned();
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

    /// Spectral radius of the loop `axis` closes through `plant` with the gains in `params`;
    /// `None` when `B_f` of the axis is zero.
    pub fn plant_radius(
        &self,
        params: &PolicyParams,
        axis: PolicyAxis,
        plant: &AxisPlant,
    ) -> Result<Option<f64>, GainError> {
        self.validate_all(params)?;
        let b_f = params.b_f(axis);
        if b_f > 0.0 && !matches!(axis, PolicyAxis::X | PolicyAxis::Rz) {
            self.radius_with(params, axis, plant, b_f).map(Some)
        } else {
            Ok(None)
        }
    }

    /// The largest spectral radius over the loads of `axis` with the gains in `params`, and
    /// that load; `None` when the axis has no force loop (x, rz, no load or zero `B_f`).
    fn worst(
        &self,
        params: &PolicyParams,
        axis: PolicyAxis,
    ) -> Result<Option<(f64, AxisPlant)>, GainError> {
        let mut worst: Option<(f64, AxisPlant)> = None;
        for plant in self.plants(axis) {
            let Some(rho) = self.plant_radius(params, axis, &plant)? else {
                continue;
            };
            if worst.is_none_or(|(w, _)| rho > w) {
                worst = Some((rho, plant));
            }
        }
        Ok(worst)
    }

    /// Spectral radius of the hyperperiod matrix of `axis` with the gains in `params`, the
    /// largest over the axis's loads; `None` when the axis has no force loop (x, rz, no load or
    /// zero `B_f`).
    pub fn spectral_radius(
        &self,
        params: &PolicyParams,
        axis: PolicyAxis,
    ) -> Result<Option<f64>, GainError> {
        self.validate_all(params)?;
        Ok(self.worst(params, axis)?.map(|(rho, _)| rho))
    }

    /// Largest `B_f` of `axis` stable against `plant`, with all other gains as in `params`
    /// (bisection to a relative precision of 1e-9, searching up to 1e6); `f64::INFINITY` when
    /// no unstable value was found, `None` for x and rz.
    pub fn plant_force_gain_bound(
        &self,
        params: &PolicyParams,
        axis: PolicyAxis,
        plant: &AxisPlant,
    ) -> Result<Option<f64>, GainError> {
        self.validate_all(params)?;
        if matches!(axis, PolicyAxis::X | PolicyAxis::Rz) {
            return Ok(None);
        }
        let stable = |b_f: f64| self.radius_with(params, axis, plant, b_f).map(|r| r < 1.0);
        largest_stable(stable, params.b_f(axis).max(1e-6), 1e6, 1e-9).map(Some)
    }

    /// Largest `B_f` of `axis` stable against every load of the axis, with all other gains as in
    /// `params` (bisection to a relative precision of 1e-9, searching up to 1e6); `None` when the
    /// axis has no force loop and `Some(f64::INFINITY)` when no unstable value was found.
    pub fn force_gain_bound(
        &self,
        params: &PolicyParams,
        axis: PolicyAxis,
    ) -> Result<Option<f64>, GainError> {
        self.validate_all(params)?;
        let mut bound: Option<f64> = None;
        for plant in self.plants(axis) {
            if let Some(b) = self.plant_force_gain_bound(params, axis, &plant)? {
                bound = Some(bound.map_or(b, |x| x.min(b)));
            }
        }
        Ok(bound)
    }

    /// Largest tangential stiffness `sigma0` (N/m) of a stuck contact the y loop is stable
    /// against, with the tangential damping and the gains as they are (bisection to a relative
    /// precision of 1e-6, up to 1e7); `None` when `B_f y` is zero or the damping alone is
    /// already unstable, `Some(f64::INFINITY)` when no unstable stiffness was found.
    pub fn tangential_stiffness_bound(
        &self,
        params: &PolicyParams,
    ) -> Result<Option<f64>, GainError> {
        self.validate_all(params)?;
        let b_f = params.b_f(PolicyAxis::Y);
        if b_f <= 0.0 {
            return Ok(None);
        }
        let stable = |k: f64| {
            let plant = AxisPlant {
                contact: ContactLoop::Tangential,
                stiffness: k,
                damping: self.tangential_damping_nspm,
            };
            self.radius_with(params, PolicyAxis::Y, &plant, b_f)
                .map(|r| r < 1.0)
        };
        if !stable(1e-9 * self.tangential_stiffness_npm.max(1.0))? {
            return Ok(None);
        }
        let start = self.tangential_stiffness_npm.max(1.0);
        largest_stable(stable, start, 1e7, 1e-6).map(Some)
    }

    /// Smallest regularisation speed `v_reg` (m/s) of regularised friction the y loop is
    /// stable against, i.e. `friction_force_n` over the largest stable viscous slope, with the
    /// gains as they are (bisection to a relative precision of 1e-6); `None` when there is no
    /// regularised friction or `B_f y` is zero, `Some(0.0)` when no slope up to 1e9 N s/m is
    /// unstable.
    pub fn friction_regularisation_bound(
        &self,
        params: &PolicyParams,
    ) -> Result<Option<f64>, GainError> {
        self.validate_all(params)?;
        let b_f = params.b_f(PolicyAxis::Y);
        if b_f <= 0.0 || self.friction_force_n <= 0.0 {
            return Ok(None);
        }
        let stable = |c: f64| {
            let plant = AxisPlant {
                contact: ContactLoop::FrictionSlope,
                stiffness: 0.0,
                damping: c,
            };
            self.radius_with(params, PolicyAxis::Y, &plant, b_f)
                .map(|r| r < 1.0)
        };
        let start = self.friction_force_n / self.friction_regularisation_mps;
        let slope = largest_stable(stable, start, 1e9, 1e-6)?;
        Ok(Some(self.friction_force_n / slope))
    }

    /// Checks every axis; the first unstable one is reported with its stable bound, the load
    /// that makes it unstable and, for a friction load, the contact parameter's stable limit.
    pub fn check(&self, params: &PolicyParams) -> Result<GainReport, GainError> {
        self.validate_all(params)?;
        let mut report = GainReport {
            spectral_radius: [None; 6],
            worst_loop: [None; 6],
        };
        let (_, hyper) = self.schedule();
        for axis in PolicyAxis::ALL {
            let Some((rho, plant)) = self.worst(params, axis)? else {
                continue;
            };
            if rho < 1.0 {
                report.spectral_radius[axis.index()] = Some(rho);
                report.worst_loop[axis.index()] = Some(plant.contact);
                continue;
            }
            let bound = self
                .force_gain_bound(params, axis)?
                .unwrap_or(f64::INFINITY);
            let contact_bound = match plant.contact {
                ContactLoop::Tangential => self
                    .tangential_stiffness_bound(params)?
                    .map(ContactBound::TangentialStiffness),
                ContactLoop::FrictionSlope => self
                    .friction_regularisation_bound(params)?
                    .map(ContactBound::FrictionRegularisation),
                _ => None,
            };
            return Err(GainError::Unstable {
                axis,
                field: PolicyParams::b_f_field(axis),
                value: params.b_f(axis),
                bound,
                spectral_radius: rho,
                contact: plant.contact,
                stiffness: plant.stiffness,
                damping: plant.damping,
                contact_bound,
                dt_s: self.controller_period_s,
                command_every_ticks: self.command_every_ticks,
                arm_tau_s: self.arm_tau_s,
                arm_dsp_period_s: self.arm_dsp_period_s,
                measurement_delay_ticks: self.measurement_delay_ticks,
                command_delay_ticks: self.command_delay_ticks,
                hyperperiod_ticks: hyper,
            });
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
    fn transport_delays_lower_the_stable_bound() {
        let p = PolicyParams::default();
        let bound = |dm, dc| {
            GainCheck {
                measurement_delay_ticks: dm,
                command_delay_ticks: dc,
                ..GainCheck::default()
            }
            .force_gain_bound(&p, PolicyAxis::Z)
            .expect("valid")
            .expect("loop")
        };
        let none = bound(0, 0);
        assert!(bound(1, 0) < none && bound(0, 1) < none);
        assert!(bound(1, 1) < bound(1, 0) && bound(5, 1) < bound(1, 1));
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
        // B_f x is set but unused: x is never checked, however stiff the contact.
        let stiff = GainCheck {
            lateral_stiffness_npm: 1e7,
            ..GainCheck::default()
        };
        let p = PolicyParams {
            b_f_linear: [100.0, 0.0, 0.04],
            ..PolicyParams::default()
        };
        assert_eq!(stiff.spectral_radius(&p, PolicyAxis::X), Ok(None));
        assert_eq!(stiff.spectral_radius(&p, PolicyAxis::Y), Ok(None));
        assert!(stiff.check(&p).is_ok());
    }

    #[test]
    fn y_is_loaded_by_every_contact_that_can_push_it() {
        let loads = |g: &GainCheck| {
            g.plants(PolicyAxis::Y)
                .map(|p| p.contact)
                .collect::<Vec<_>>()
        };
        assert_eq!(
            loads(&GainCheck::default()),
            [ContactLoop::Tangential, ContactLoop::Lateral]
        );
        let regularised = GainCheck {
            tangential_stiffness_npm: 0.0,
            friction_force_n: 1.5,
            ..GainCheck::default()
        };
        assert_eq!(
            loads(&regularised),
            [ContactLoop::FrictionSlope, ContactLoop::Lateral]
        );
        let slope = regularised.plants(PolicyAxis::Y).next().expect("slope");
        assert_eq!((slope.stiffness, slope.damping), (0.0, 1500.0));
        let paper = GainCheck {
            lateral_stiffness_npm: 0.0,
            tangential_stiffness_npm: 0.0,
            ..GainCheck::default()
        };
        assert!(loads(&paper).is_empty());
        assert_eq!(
            paper.spectral_radius(&PolicyParams::default(), PolicyAxis::Y),
            Ok(None)
        );
    }

    #[test]
    fn a_viscous_load_is_judged_without_the_free_displacement() {
        // The slope alone: p's eigenvalue 1 is left out, so a small slope is stable, and a
        // larger one less so.
        let check = GainCheck::default();
        let p = PolicyParams::default();
        let radius = |c: f64| {
            let plant = AxisPlant {
                contact: ContactLoop::FrictionSlope,
                stiffness: 0.0,
                damping: c,
            };
            check
                .plant_radius(&p, PolicyAxis::Y, &plant)
                .expect("valid")
                .expect("loop")
        };
        assert!(radius(10.0) < 1.0);
        assert!(radius(10.0) < radius(1000.0));
        assert!(radius(3000.0) > 1.0);
    }

    #[test]
    fn invalid_settings_are_rejected_with_their_name() {
        type Edit = fn(&mut GainCheck);
        let table: &[(&str, Edit)] = &[
            ("contact_stiffness_npm", |g| g.contact_stiffness_npm = -1.0),
            ("contact_damping_nspm", |g| {
                g.contact_damping_nspm = f64::NAN
            }),
            ("lateral_stiffness_npm", |g| {
                g.lateral_stiffness_npm = f64::NAN
            }),
            ("lateral_damping_nspm", |g| g.lateral_damping_nspm = -1.0),
            ("tangential_stiffness_npm", |g| {
                g.tangential_stiffness_npm = 2e7
            }),
            ("tangential_damping_nspm", |g| {
                g.tangential_damping_nspm = f64::INFINITY
            }),
            ("friction_force_n", |g| g.friction_force_n = -0.1),
            ("friction_regularisation_mps", |g| {
                g.friction_regularisation_mps = 0.0
            }),
            ("rotational_stiffness_nmprad", |g| {
                g.rotational_stiffness_nmprad = f64::INFINITY
            }),
            ("controller_period_s", |g| g.controller_period_s = 0.0),
            ("command_every_ticks", |g| g.command_every_ticks = 0),
            ("arm_tau_s", |g| g.arm_tau_s = 0.0),
            ("arm_dsp_period_s", |g| g.arm_dsp_period_s = 0.0105),
            ("arm_dsp_period_s", |g| g.arm_dsp_period_s = 1e-4),
            ("measurement_delay_ticks", |g| {
                g.measurement_delay_ticks = 101
            }),
            ("command_delay_ticks", |g| g.command_delay_ticks = 1000),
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
        assert_eq!(Sig(20000.0).to_string(), "20000");
        assert_eq!(Sig(123456.0).to_string(), "123500");
        assert_eq!(Sig(1.5e7).to_string(), "1.500e7");
        assert_eq!(floor_4_digits(0.0010571), 0.001057);
        assert_eq!(ceil_4_digits(0.0010571), 0.001058);
    }
}
