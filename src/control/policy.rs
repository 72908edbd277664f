//! The grasping policy of Baghbahari & Behal as a pure, allocation-free state machine.

use firmware_sim::util::spatial::Twist;
use firmware_sim::util::spatial::Wrench;
use nalgebra::{Vector3, Vector6};
use serde::{Deserialize, Serialize};

/// One of the six tool-frame axes a twist or wrench has, in the order `[x y z | rx ry rz]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum PolicyAxis {
    /// Linear x (lateral, no force feedback in eq. 22).
    X,
    /// Linear y (the movement direction of eq. 22).
    Y,
    /// Linear z (the approach direction).
    Z,
    /// Rotation about x.
    Rx,
    /// Rotation about y.
    Ry,
    /// Rotation about z (no feedback in eq. 22).
    Rz,
}

impl PolicyAxis {
    /// All six axes in vector order.
    pub const ALL: [PolicyAxis; 6] = [
        PolicyAxis::X,
        PolicyAxis::Y,
        PolicyAxis::Z,
        PolicyAxis::Rx,
        PolicyAxis::Ry,
        PolicyAxis::Rz,
    ];

    /// Index of the axis in a `[x y z | rx ry rz]` vector.
    pub fn index(self) -> usize {
        match self {
            PolicyAxis::X => 0,
            PolicyAxis::Y => 1,
            PolicyAxis::Z => 2,
            PolicyAxis::Rx => 3,
            PolicyAxis::Ry => 4,
            PolicyAxis::Rz => 5,
        }
    }

    /// Short name: `x`, `y`, `z`, `rx`, `ry`, `rz`.
    pub fn name(self) -> &'static str {
        ["x", "y", "z", "rx", "ry", "rz"][self.index()]
    }

    /// True for the three rotational axes.
    pub fn is_angular(self) -> bool {
        self.index() >= 3
    }
}

impl core::fmt::Display for PolicyAxis {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// Invalid policy parameters, reported once by [`GraspPolicy::new`] / [`PolicyParams::validate`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PolicyError {
    /// A parameter is not finite or lies outside its bounds.
    #[error(
        "policy parameter `{name}` = {value} is invalid: expected {expected}; \
         fix it in the policy section of the scenario (see the PolicyParams docs for defaults)"
    )]
    InvalidParameter {
        /// Field name as written in the configuration, with the array index where there is one.
        name: &'static str,
        /// The rejected value.
        value: f64,
        /// The accepted range and unit, in words.
        expected: &'static str,
    },
}

/// Why an update produced the flagged zero twist instead of a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum PolicyFault {
    /// A component of the measured wrench was NaN or infinite.
    NonFiniteWrench,
    /// The step `dt_s` was NaN, infinite, zero or negative.
    InvalidDt,
}

/// Largest measured force (N) or torque (N m) magnitude the policy takes at face value.
///
/// Finite readings beyond it are clamped to it before any arithmetic, so no product or difference
/// inside the policy can overflow to infinity. Real sensors saturate orders of magnitude below.
pub const WRENCH_CLAMP: f64 = 1.0e6;

/// Fraction of the free-motion drive the lateral gate is meant to let through once `|F_y| >= 3 F_s`
/// (see [`PolicyParams::gate_leak_fraction`]).
pub const GATE_LEAK_TARGET: f64 = 0.01;

/// Parameters of the grasping policy (eq. 14 and 22 of the paper, see [`GraspPolicy`]).
///
/// Arrays are per axis in the tool frame, linear `[x, y, z]` or angular `[rx, ry, rz]`; together they
/// are the diagonals of the paper's `M_d`, `B_d` and `B_f`. The defaults are for a Kinova Mico pressing
/// a water bottle (the paper's Section 4 experiment: pure alignment, `alpha = 0`, no lateral drive).
/// They were tuned in closed loop against the bench's virtual rig (velocity-mode arm with a 50 ms
/// joint lag and a 10 ms DSP cycle, physical contact at 3000 N/m, 35 mm plate): a bottle approached
/// 12 degrees off is touched after about 1 s and aligned to under 1 degree less than 2 s later, and
/// the gains stay below the stable bounds of [`GainCheck`](crate::control::gains::GainCheck)'s default model by a
/// factor of at least 1.7 on every axis (with its one-tick transport delays each way: 1.75 on rx and
/// ry, 3.0 on z and on y against the lateral spring, 3.7 on y against the default LuGre bristles).
/// All values are checked by [`PolicyParams::validate`], which [`GraspPolicy::new`] calls.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicyParams {
    /// Desired inertia `M_d` for `[x, y, z]` (kg). Default `[0.25, 0.25, 0.25]`; each in `[0.001, 100]`.
    /// With `b_d_linear_nspm` it sets the policy's own time constant `M_d / B_d` (default 25 ms).
    pub m_d_linear_kg: [f64; 3],
    /// Desired inertia `M_d` for `[rx, ry, rz]` (kg m^2). Default `[0.01; 3]`; each in `[1e-5, 10]`.
    /// With `b_d_angular_nmsprad` it sets the rotational time constant (default 20 ms); a shorter lag
    /// admits a larger stable torque gain.
    pub m_d_angular_kgm2: [f64; 3],
    /// Desired damping `B_d` for `[x, y, z]` (N s/m). Default `[10, 10, 10]`; each in `[0.01, 1e4]`.
    pub b_d_linear_nspm: [f64; 3],
    /// Desired damping `B_d` for `[rx, ry, rz]` (N m s/rad). Default `[0.5; 3]`; each in `[1e-4, 1e3]`.
    pub b_d_angular_nmsprad: [f64; 3],
    /// Force-error gain `B_f` for `[x, y, z]` (dimensionless: it scales a force error in N into the
    /// force that drives `M_d a`). Default `[0.04, 0.04, 0.04]`; each in `[0, 100]`. The steady
    /// velocity is `B_f e / B_d`: 4 mm/s per newton of error along z and y (2 cm/s when approaching
    /// with the default 5 N target, 1.2 cm/s free sliding for `F_dy = 3 N`). The x entry is unused
    /// (`e_x = 0`).
    pub b_f_linear: [f64; 3],
    /// Torque gain `B_f` for `[rx, ry, rz]` (dimensionless, N m of drive per N m measured).
    /// Default `[2, 2, 2]`; each in `[0, 100]`. With the default damping a misalignment torque of
    /// 0.05 N m turns the tool at 0.2 rad/s. On a convex object the plate rolls as it aligns and the
    /// restoring moment per radian is only about `F_e R` (`R` the object's radius), which is why this
    /// gain is high. The rz entry is unused (`e_rz = 0`).
    pub b_f_angular: [f64; 3],
    /// Desired lateral contact force `F_dy` along tool +y (N): with no lateral resistance the tool
    /// slides along +y at `B_f,y F_dy / B_d,y` (1.2 cm/s for 3 N with the default gains). Default 0
    /// (bottle scenario, no sliding); in `[-50, 50]`.
    pub f_dy_n: f64,
    /// Desired normal contact force `F_dz` the tool presses with along +z (N). Default 5; in `[0, 50]`.
    pub f_dz_n: f64,
    /// Gate strength `alpha` of eq. 22 (dimensionless). 0 disables the gate, 1 closes the lateral
    /// drive completely under a large lateral force. Default 0 (the paper's bottle run); in `[0, 1]`.
    pub alpha: f64,
    /// Gate force scale `F_s` (N): the gate is `1 - alpha tanh(|F_y| / F_s)`. Default 1; in
    /// `[0.001, 100]`. For a gate that leaks under 1 % of the drive once `|F_y| >= 3 F_s` use
    /// `alpha = 1` and `F_s <= |F_dy| / 3` (see [`PolicyParams::gate_leak_fraction`]).
    pub f_s_n: f64,
    /// Saturation of the commanded linear speed, the Euclidean norm of `[vx, vy, vz]` (m/s).
    /// Default 0.05; in `(0, 0.2]` (0.2 m/s is the Kinova Cartesian translation limit).
    pub max_linear_mps: f64,
    /// Saturation of the commanded angular speed, the norm of `[wx, wy, wz]` (rad/s).
    /// Default 0.3; in `(0, 1.07]` (about the Kinova Cartesian orientation limit).
    pub max_angular_radps: f64,
    /// Cutoff of the first-order low-pass on the measured wrench (Hz); 0 turns the filter off.
    /// Default 0 (the policy's own `M_d / B_d` lag already smooths sensor noise); in `[0, 1000]`.
    pub filter_cutoff_hz: f64,
    /// Cutoff of the first-order low-pass on the lateral force the gate reads (Hz), after the
    /// wrench filter; 0 feeds the gate the (wrench-filtered) `F_y` directly, as eq. 22 does.
    /// Default 10; in `[0, 1000]`. A deviation from the paper, for a gate that does not
    /// chatter: the gate is steepest near `F_y = 0` (slope `alpha / F_s`), so the raw sensor
    /// noise (0.1 N) swings it by tenths and it toggles on noise; 10 Hz leaves 0.18 of the
    /// noise at 1 kHz and reacts to a real change of `F_y` within about 16 ms (`1 / (2 pi f_c)`).
    pub gate_filter_cutoff_hz: f64,
}

impl Default for PolicyParams {
    fn default() -> Self {
        PolicyParams {
            m_d_linear_kg: [0.25; 3],
            m_d_angular_kgm2: [0.01; 3],
            b_d_linear_nspm: [10.0; 3],
            b_d_angular_nmsprad: [0.5; 3],
            b_f_linear: [0.04; 3],
            b_f_angular: [2.0; 3],
            f_dy_n: 0.0,
            f_dz_n: 5.0,
            alpha: 0.0,
            f_s_n: 1.0,
            max_linear_mps: 0.05,
            max_angular_radps: 0.3,
            filter_cutoff_hz: 0.0,
            gate_filter_cutoff_hz: 10.0,
        }
    }
}

/// Names of array entries, so that errors can point at one element.
const M_D_LIN: [&str; 3] = ["m_d_linear_kg[0]", "m_d_linear_kg[1]", "m_d_linear_kg[2]"];
const M_D_ANG: [&str; 3] = [
    "m_d_angular_kgm2[0]",
    "m_d_angular_kgm2[1]",
    "m_d_angular_kgm2[2]",
];
const B_D_LIN: [&str; 3] = [
    "b_d_linear_nspm[0]",
    "b_d_linear_nspm[1]",
    "b_d_linear_nspm[2]",
];
const B_D_ANG: [&str; 3] = [
    "b_d_angular_nmsprad[0]",
    "b_d_angular_nmsprad[1]",
    "b_d_angular_nmsprad[2]",
];
const B_F_LIN: [&str; 3] = ["b_f_linear[0]", "b_f_linear[1]", "b_f_linear[2]"];
const B_F_ANG: [&str; 3] = ["b_f_angular[0]", "b_f_angular[1]", "b_f_angular[2]"];

/// Bounds of a parameter: `lo <= value <= hi` (`lo < value` when `lo_open`), never NaN or
/// infinite, and how an error words them.
struct Bounds {
    lo: f64,
    lo_open: bool,
    hi: f64,
    expected: &'static str,
}

impl Bounds {
    /// `[lo, hi]`.
    const fn closed(lo: f64, hi: f64, expected: &'static str) -> Self {
        Bounds {
            lo,
            lo_open: false,
            hi,
            expected,
        }
    }

    /// `(lo, hi]`.
    const fn open_below(lo: f64, hi: f64, expected: &'static str) -> Self {
        Bounds {
            lo_open: true,
            ..Self::closed(lo, hi, expected)
        }
    }

    /// `Ok` when `value` is within, else the error naming the parameter `name`.
    fn check(&self, name: &'static str, value: f64) -> Result<(), PolicyError> {
        let above = if self.lo_open {
            value > self.lo
        } else {
            value >= self.lo
        };
        if value.is_finite() && above && value <= self.hi {
            Ok(())
        } else {
            Err(PolicyError::InvalidParameter {
                name,
                value,
                expected: self.expected,
            })
        }
    }
}

const MASS: Bounds = Bounds::closed(1e-3, 100.0, "a mass in [0.001, 100] kg");
const INERTIA: Bounds = Bounds::closed(1e-5, 10.0, "an inertia in [1e-5, 10] kg m^2");
const LINEAR_DAMPING: Bounds = Bounds::closed(1e-2, 1e4, "a damping in [0.01, 1e4] N s/m");
const ANGULAR_DAMPING: Bounds = Bounds::closed(1e-4, 1e3, "a damping in [1e-4, 1e3] N m s/rad");
const FORCE_GAIN: Bounds = Bounds::closed(0.0, 100.0, "a dimensionless gain in [0, 100]");

/// The entry of `axis` in a pair of per-axis arrays, linear x, y, z and angular x, y, z.
fn on_axis<'a, T>(linear: &'a [T; 3], angular: &'a [T; 3], axis: PolicyAxis) -> &'a T {
    let i = axis.index();
    if i < 3 { &linear[i] } else { &angular[i - 3] }
}

impl PolicyParams {
    /// Checks every field against its documented bounds; the error names the first bad field.
    pub fn validate(&self) -> Result<(), PolicyError> {
        for i in 0..3 {
            MASS.check(M_D_LIN[i], self.m_d_linear_kg[i])?;
            INERTIA.check(M_D_ANG[i], self.m_d_angular_kgm2[i])?;
            LINEAR_DAMPING.check(B_D_LIN[i], self.b_d_linear_nspm[i])?;
            ANGULAR_DAMPING.check(B_D_ANG[i], self.b_d_angular_nmsprad[i])?;
            FORCE_GAIN.check(B_F_LIN[i], self.b_f_linear[i])?;
            FORCE_GAIN.check(B_F_ANG[i], self.b_f_angular[i])?;
        }
        let scalars = [
            (
                "f_dy_n",
                self.f_dy_n,
                Bounds::closed(-50.0, 50.0, "a force in [-50, 50] N"),
            ),
            (
                "f_dz_n",
                self.f_dz_n,
                Bounds::closed(0.0, 50.0, "a force in [0, 50] N"),
            ),
            (
                "alpha",
                self.alpha,
                Bounds::closed(0.0, 1.0, "a dimensionless gate strength in [0, 1]"),
            ),
            (
                "f_s_n",
                self.f_s_n,
                Bounds::closed(1e-3, 100.0, "a force scale in [0.001, 100] N"),
            ),
            (
                "max_linear_mps",
                self.max_linear_mps,
                Bounds::open_below(0.0, 0.2, "a speed in (0, 0.2] m/s"),
            ),
            (
                "max_angular_radps",
                self.max_angular_radps,
                Bounds::open_below(0.0, 1.07, "an angular speed in (0, 1.07] rad/s"),
            ),
            (
                "filter_cutoff_hz",
                self.filter_cutoff_hz,
                Bounds::closed(0.0, 1000.0, "a cutoff in [0, 1000] Hz (0 = filter off)"),
            ),
            (
                "gate_filter_cutoff_hz",
                self.gate_filter_cutoff_hz,
                Bounds::closed(0.0, 1000.0, "a cutoff in [0, 1000] Hz (0 = filter off)"),
            ),
        ];
        for (name, value, bounds) in scalars {
            bounds.check(name, value)?;
        }
        Ok(())
    }

    /// These parameters with a lateral drive `f_dy_n` along +y and the gate fully on: `alpha = 1`,
    /// `F_s = |F_dy| / 3`, which meets [`GATE_LEAK_TARGET`]. A zero `f_dy_n` only sets `f_dy_n`.
    pub fn with_lateral_drive(mut self, f_dy_n: f64) -> Self {
        self.f_dy_n = f_dy_n;
        if f_dy_n != 0.0 {
            self.alpha = 1.0;
            self.f_s_n = f_dy_n.abs() / 3.0;
        }
        self
    }

    /// Worst-case fraction of the free-motion drive `|F_dy|` that the gated lateral error `e_y` can
    /// still carry once the measured lateral force reaches `|F_y| >= 3 F_s`.
    ///
    /// `None` when `F_dy = 0` (there is no drive to gate). With `alpha < 1` the gate never closes and
    /// `e_y` grows with `|F_y|`, so the fraction is infinite. With `alpha = 1`,
    /// `h(F) = (1 - tanh(F/F_s)) (|F_dy| + F)` bounds `|e_y|` for `|F_y| = F`, and
    /// `h'(F) = (1 - tanh u) [1 - (1 + tanh u)(|F_dy| + F)/F_s] < 0` for `F >= 3 F_s`
    /// (`u = F/F_s`), so the supremum sits at `F = 3 F_s`:
    /// `(1 - tanh 3)(|F_dy| + 3 F_s) / |F_dy|`. That is below 1 % exactly when
    /// `F_s <= (0.01 / (1 - tanh 3) - 1) |F_dy| / 3 = 0.3407 |F_dy|`; the rule of thumb
    /// `F_s <= |F_dy| / 3` gives 0.989 %. Since `v_y` settles at `B_f,y e_y / B_d,y`, the same
    /// fraction bounds the settled `|v_y|` relative to the free-motion speed. The policy does not
    /// reject other settings (they are legitimate with `alpha < 1`); a caller that wants the guarantee
    /// compares this with [`GATE_LEAK_TARGET`] and warns.
    pub fn gate_leak_fraction(&self) -> Option<f64> {
        let drive = self.f_dy_n.abs();
        if drive == 0.0 {
            None
        } else if self.alpha < 1.0 {
            Some(f64::INFINITY)
        } else {
            Some((1.0 - 3.0_f64.tanh()) * (drive + 3.0 * self.f_s_n) / drive)
        }
    }

    /// Free-motion speed along y, `B_f,y F_dy / B_d,y` (m/s): the settled `v_y` with no lateral force.
    pub fn free_motion_speed_mps(&self) -> f64 {
        self.b_f_linear[1] * self.f_dy_n / self.b_d_linear_nspm[1]
    }

    /// `M_d` of an axis (kg or kg m^2).
    pub fn m_d(&self, axis: PolicyAxis) -> f64 {
        *on_axis(&self.m_d_linear_kg, &self.m_d_angular_kgm2, axis)
    }

    /// `B_d` of an axis (N s/m or N m s/rad).
    pub fn b_d(&self, axis: PolicyAxis) -> f64 {
        *on_axis(&self.b_d_linear_nspm, &self.b_d_angular_nmsprad, axis)
    }

    /// `B_f` of an axis (dimensionless).
    pub fn b_f(&self, axis: PolicyAxis) -> f64 {
        *on_axis(&self.b_f_linear, &self.b_f_angular, axis)
    }

    /// Sets `B_f` of an axis (not validated here).
    pub fn set_b_f(&mut self, axis: PolicyAxis, value: f64) {
        let i = axis.index();
        if i < 3 {
            self.b_f_linear[i] = value;
        } else {
            self.b_f_angular[i - 3] = value;
        }
    }

    /// Configuration name of the `B_f` entry of an axis, e.g. `b_f_linear[2]`.
    pub fn b_f_field(axis: PolicyAxis) -> &'static str {
        on_axis::<&str>(&B_F_LIN, &B_F_ANG, axis)
    }
}

/// What one [`GraspPolicy::update`] produced: the command plus the terms behind it, for recording.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct PolicyOutput {
    /// Commanded twist in the tool frame (m/s, rad/s), already saturated. Zero when `fault` is set.
    pub twist_tool: Twist,
    /// Lateral gate `g = 1 - alpha tanh(|F_y| / F_s)`, in `[0, 1]`.
    pub gate: f64,
    /// Gated lateral force error `e_y = g (F_dy - f_c,y)` (N).
    pub error_y_n: f64,
    /// Normal force error `e_z = F_dz - f_c,z` (N); positive means "press harder".
    pub error_z_n: f64,
    /// Measured torques `[tau_x, tau_y]` used as `e_rx`, `e_ry` (N m, environment on tool).
    pub torque_used_nm: [f64; 2],
    /// The measured wrench after clamping and low-pass filtering (tool frame, environment on tool).
    pub wrench_filtered: Wrench,
    /// True when the linear or the angular part of the twist was scaled down to its limit.
    pub saturated: bool,
    /// Set when the input was rejected; the twist is then zero and the other terms are zero.
    pub fault: Option<PolicyFault>,
}

/// The real-time grasping policy (Baghbahari & Behal, Section 3), in velocity mode (Section 4).
///
/// # The law
///
/// Every update integrates the decoupled tool-frame admittance of eq. (14)/(15) with `v_d = 0`:
///
/// ```text
/// a^e = M_d^-1 ( -B_d v + B_f e )        v <- v + a dt   (commanded as the tool-frame twist)
/// ```
///
/// with the force vector of eq. (22) written in the bench's sign convention. The sensor reports the
/// wrench of the environment on the tool; the contact force the tool applies is `f_c = -f_measured`
/// (pressing into a surface gives `f_c,z > 0`). Then
///
/// ```text
/// e = [ 0,
///       g (F_dy - f_c,y),           g = 1 - alpha tanh(|F_y| / F_s)
///       F_dz - f_c,z,
///       tau_x,  tau_y,              measured (environment on tool)
///       0 ]
/// ```
///
/// so the tool approaches (+z) until it presses with `F_dz`, slides along +y while the lateral
/// resistance is below `F_dy`, and turns along the measured contact moment, which is the direction
/// in which a compliant tool would yield and therefore the one that aligns the tool face with the
/// surface. In steady state `v = B_f e / B_d` per axis.
///
/// # Deviations from the paper, and why
///
/// - **Signs (eq. 14, 15, 22).** Eq. (14) prints `+B_d (v - v_d)`, which is unstable, and eq. (15)
///   drops the minus sign on `B_f`. We take the stable reading `M_d a = -B_d v + B_f e`, where `e` is
///   minus the eq. (22) vector evaluated with the paper's force (`F` of eq. (3), the wrench the tool
///   exerts on the object), i.e. `-B_f (F_e - F_de)` as eq. (14) writes it. In our convention that
///   is `F_d - f_c` for y and z and `+tau_measured` for the moments (the tool-on-object moment is
///   minus the measured one). A positive `F_dy` therefore drives +y, and a resisting force
///   (environment pushing the tool toward -y, measured `F_y < 0`, `f_c,y > 0`) reduces the drive.
/// - **Gate (eq. 22).** The paper writes `1 - alpha tanh(F_ye)`: for a negative force that exceeds 1
///   and amplifies instead of gating, and `tanh` of a force needs a force scale. We use
///   `1 - alpha tanh(|F_y| / F_s)` with the measured (filtered) lateral force. The paper's form is
///   the special case `F_s = 1 N` for `F_y >= 0`. See [`PolicyParams::gate_leak_fraction`] for how
///   small `F_s` must be for the gate to close.
/// - **Gate filter.** The gate reads `F_y` through its own first-order low-pass
///   (`gate_filter_cutoff_hz`, default 10 Hz, same discretisation as the wrench filter, primed
///   with the first sample), while the error `F_dy - f_c,y` it multiplies uses the wrench as the
///   rest of the law does. Fed the raw reading, the gate swings by tenths on the sensor's noise
///   (its slope is `alpha / F_s` at `F_y = 0`) and toggles between gated and open hundreds of
///   times a run; filtered, it follows the contact, not the noise. The linearised loop the gain
///   check uses is unchanged: at the lateral equilibrium the gate's slope multiplies a zero
///   error.
/// - **Desired velocity (eq. 14).** `v_d = 0` and `dv_d/dt = 0`: all motion comes from the force
///   errors, as in the paper's experiment.
/// - **Diagonal, per-axis gains.** `M_d`, `B_d`, `B_f` are diagonal with one entry per tool axis
///   (the paper leaves them as matrices). The x and rz entries of `B_f` have no effect (`e = 0`),
///   so those velocities decay to zero with time constant `M_d / B_d`.
/// - **Velocity mode (Section 4).** The paper's torque law (eq. 8) is not used: the Mico's own
///   velocity loop replaces it, and the integrated `v` is sent as the twist. The integration over a
///   step is the exact solution of the linear ODE with `e` held over `dt`:
///   `v <- v_ss + (v - v_ss) exp(-B_d dt / M_d)`, `v_ss = B_f e / B_d`. It equals `v += a dt` to
///   first order in `dt` and stays stable for any step length (explicit Euler needs
///   `dt < 2 M_d / B_d`).
/// - **Saturation.** The linear and angular parts of the twist are each scaled down, keeping their
///   direction, to `max_linear_mps` / `max_angular_radps`, and the internal state is set to what was
///   commanded (no wind-up behind the saturation).
/// - **Filter (Section 4).** The paper low-passes its noisy data; we offer an optional first-order
///   low-pass on the measured wrench (`filter_cutoff_hz`, exact discretisation
///   `w <- w + (1 - exp(-2 pi f_c dt)) (x - w)`), primed with the first sample after `new`/`reset`.
/// - **Input guard.** Finite readings are clamped to `±WRENCH_CLAMP` so nothing can overflow.
///   A NaN or infinite reading, or a `dt_s` that is not finite and positive, returns a zero twist with
///   [`PolicyOutput::fault`] set. The velocity state is then set to zero (matching the zero command,
///   so a later good sample starts from rest) and the filter state is left untouched; the
///   controller's supervisor is expected to fault on the flag.
///
/// The struct does no I/O, reads no clock and never allocates.
#[derive(Debug, Clone)]
pub struct GraspPolicy {
    params: PolicyParams,
    /// Policy velocity state `v` (tool frame), equal to the last command.
    velocity: Vector6<f64>,
    /// Low-pass state (tool frame, environment on tool).
    filtered: Wrench,
    /// Whether `filtered` holds a sample since `new`/`reset`.
    primed: bool,
    /// The lateral force the gate reads (N, low-passed `filtered.force_n.y`).
    gate_fy_n: f64,
    /// `1 - exp(-2 pi f_gate dt)` (1 when the gate filter is off).
    gate_filter_gain: f64,
    /// Step the coefficients below were computed for (`NaN` = none yet).
    coeff_dt_s: f64,
    /// `exp(-B_d dt / M_d)` per axis.
    decay: [f64; 6],
    /// `1 - exp(-2 pi f_c dt)` (1 when the filter is off).
    filter_gain: f64,
}

impl GraspPolicy {
    /// Validates `params` and builds a policy at rest.
    pub fn new(params: PolicyParams) -> Result<Self, PolicyError> {
        params.validate()?;
        Ok(GraspPolicy {
            params,
            velocity: Vector6::zeros(),
            filtered: Wrench::zero(),
            primed: false,
            gate_fy_n: 0.0,
            gate_filter_gain: 1.0,
            coeff_dt_s: f64::NAN,
            decay: [0.0; 6],
            filter_gain: 1.0,
        })
    }

    /// The parameters the policy was built with.
    pub fn params(&self) -> &PolicyParams {
        &self.params
    }

    /// The velocity state `v` (tool frame), i.e. the last command.
    pub fn velocity_tool(&self) -> Twist {
        Twist::from_vector(&self.velocity)
    }

    /// Back to rest: zero velocity, filter unprimed.
    pub fn reset(&mut self) {
        self.velocity = Vector6::zeros();
        self.filtered = Wrench::zero();
        self.primed = false;
    }

    /// One policy step: takes the measured wrench (environment on tool, tool frame, moments about the
    /// sensor origin) and the time since the previous step, returns the twist to command.
    pub fn update(&mut self, wrench_tool: &Wrench, dt_s: f64) -> PolicyOutput {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return self.faulted(PolicyFault::InvalidDt);
        }
        if !wrench_tool.is_finite() {
            return self.faulted(PolicyFault::NonFiniteWrench);
        }
        self.refresh_coefficients(dt_s);
        let p = &self.params;

        let clamped = clamp_wrench(wrench_tool);
        if self.primed {
            let k = self.filter_gain;
            self.filtered.force_n += (clamped.force_n - self.filtered.force_n) * k;
            self.filtered.torque_nm += (clamped.torque_nm - self.filtered.torque_nm) * k;
            self.gate_fy_n += (self.filtered.force_n.y - self.gate_fy_n) * self.gate_filter_gain;
        } else {
            self.filtered = clamped;
            self.gate_fy_n = clamped.force_n.y;
            self.primed = true;
        }
        let w = self.filtered;

        // Eq. (22) in the bench convention (see the type docs), the gate on its filtered F_y.
        let contact_force_n: Vector3<f64> = -w.force_n;
        let gate = 1.0 - p.alpha * (self.gate_fy_n.abs() / p.f_s_n).tanh();
        let error_y_n = gate * (p.f_dy_n - contact_force_n.y);
        let error_z_n = p.f_dz_n - contact_force_n.z;
        let error = [0.0, error_y_n, error_z_n, w.torque_nm.x, w.torque_nm.y, 0.0];

        // Eq. (14) with v_d = 0, integrated exactly over dt with e held.
        for axis in PolicyAxis::ALL {
            let i = axis.index();
            let v_ss = p.b_f(axis) * error[i] / p.b_d(axis);
            self.velocity[i] = v_ss + (self.velocity[i] - v_ss) * self.decay[i];
        }

        let mut saturated = false;
        let lin = self.velocity.fixed_rows::<3>(0).norm();
        if lin > p.max_linear_mps {
            let s = p.max_linear_mps / lin;
            self.velocity.fixed_rows_mut::<3>(0).scale_mut(s);
            saturated = true;
        }
        let ang = self.velocity.fixed_rows::<3>(3).norm();
        if ang > p.max_angular_radps {
            let s = p.max_angular_radps / ang;
            self.velocity.fixed_rows_mut::<3>(3).scale_mut(s);
            saturated = true;
        }

        PolicyOutput::command(
            Twist::from_vector(&self.velocity),
            gate,
            [error_y_n, error_z_n],
            w,
            saturated,
        )
    }

    /// The flagged zero output; the velocity state follows the zero command.
    fn faulted(&mut self, fault: PolicyFault) -> PolicyOutput {
        self.velocity = Vector6::zeros();
        PolicyOutput {
            wrench_filtered: self.filtered,
            fault: Some(fault),
            ..PolicyOutput::default()
        }
    }

    /// Recomputes the per-step coefficients when `dt_s` changed (no allocation, a few `exp`).
    fn refresh_coefficients(&mut self, dt_s: f64) {
        if dt_s == self.coeff_dt_s {
            return;
        }
        for axis in PolicyAxis::ALL {
            self.decay[axis.index()] =
                (-self.params.b_d(axis) * dt_s / self.params.m_d(axis)).exp();
        }
        self.filter_gain = filter_gain(self.params.filter_cutoff_hz, dt_s);
        self.gate_filter_gain = filter_gain(self.params.gate_filter_cutoff_hz, dt_s);
        self.coeff_dt_s = dt_s;
    }
}

/// A finite reading clamped to `±WRENCH_CLAMP` on every axis, so nothing downstream can
/// overflow.
pub(crate) fn clamp_wrench(w: &Wrench) -> Wrench {
    Wrench {
        force_n: w.force_n.map(|x| x.clamp(-WRENCH_CLAMP, WRENCH_CLAMP)),
        torque_nm: w.torque_nm.map(|x| x.clamp(-WRENCH_CLAMP, WRENCH_CLAMP)),
    }
}

impl PolicyOutput {
    /// A command (no fault): the twist, the gate, the force errors `[e_y, e_z]`, the wrench
    /// the law used (whose x and y torques are the ones it commanded), and whether the
    /// twist was saturated.
    pub fn command(
        twist_tool: Twist,
        gate: f64,
        [error_y_n, error_z_n]: [f64; 2],
        wrench_used: Wrench,
        saturated: bool,
    ) -> Self {
        PolicyOutput {
            twist_tool,
            gate,
            error_y_n,
            error_z_n,
            torque_used_nm: [wrench_used.torque_nm.x, wrench_used.torque_nm.y],
            wrench_filtered: wrench_used,
            saturated,
            fault: None,
        }
    }
}

/// Gain of the discretised first-order low-pass for one step (1 = pass-through when off).
pub(crate) fn filter_gain(cutoff_hz: f64, dt_s: f64) -> f64 {
    if cutoff_hz > 0.0 {
        1.0 - (-2.0 * core::f64::consts::PI * cutoff_hz * dt_s).exp()
    } else {
        1.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pressing(f_z: f64) -> Wrench {
        Wrench {
            force_n: Vector3::new(0.0, 0.0, f_z),
            torque_nm: Vector3::zeros(),
        }
    }

    #[test]
    fn defaults_validate() {
        assert_eq!(PolicyParams::default().validate(), Ok(()));
    }

    #[test]
    fn invalid_parameters_are_rejected_with_their_name() {
        type Edit = fn(&mut PolicyParams);
        let table: &[(&str, Edit)] = &[
            ("m_d_linear_kg[0]", |p| p.m_d_linear_kg[0] = f64::NAN),
            ("m_d_linear_kg[1]", |p| p.m_d_linear_kg[1] = 0.0),
            ("m_d_linear_kg[2]", |p| p.m_d_linear_kg[2] = -1.0),
            ("m_d_angular_kgm2[1]", |p| p.m_d_angular_kgm2[1] = 11.0),
            ("b_d_linear_nspm[2]", |p| p.b_d_linear_nspm[2] = -10.0),
            ("b_d_linear_nspm[0]", |p| {
                p.b_d_linear_nspm[0] = f64::INFINITY
            }),
            ("b_d_angular_nmsprad[2]", |p| p.b_d_angular_nmsprad[2] = 0.0),
            ("b_f_linear[2]", |p| p.b_f_linear[2] = -0.01),
            ("b_f_linear[1]", |p| p.b_f_linear[1] = 1000.0),
            ("b_f_angular[0]", |p| p.b_f_angular[0] = f64::NAN),
            ("f_dy_n", |p| p.f_dy_n = 51.0),
            ("f_dy_n", |p| p.f_dy_n = f64::NEG_INFINITY),
            ("f_dz_n", |p| p.f_dz_n = -5.0),
            ("f_dz_n", |p| p.f_dz_n = f64::NAN),
            ("alpha", |p| p.alpha = 1.5),
            ("alpha", |p| p.alpha = -0.1),
            ("f_s_n", |p| p.f_s_n = 0.0),
            ("f_s_n", |p| p.f_s_n = f64::NAN),
            ("max_linear_mps", |p| p.max_linear_mps = 0.0),
            ("max_linear_mps", |p| p.max_linear_mps = 0.5),
            ("max_angular_radps", |p| p.max_angular_radps = -0.3),
            ("filter_cutoff_hz", |p| p.filter_cutoff_hz = -1.0),
            ("filter_cutoff_hz", |p| p.filter_cutoff_hz = f64::NAN),
            ("gate_filter_cutoff_hz", |p| p.gate_filter_cutoff_hz = -1.0),
            ("gate_filter_cutoff_hz", |p| {
                p.gate_filter_cutoff_hz = 2000.0
            }),
        ];
        for (name, edit) in table {
            let mut p = PolicyParams::default();
            edit(&mut p);
            let err = GraspPolicy::new(p).expect_err(name);
            let PolicyError::InvalidParameter { name: got, .. } = &err;
            assert_eq!(got, name, "wrong field blamed");
            assert!(err.to_string().contains(name), "message {err} lacks {name}");
        }
    }

    #[test]
    fn parameters_deserialize_with_defaults_and_reject_unknown_fields() {
        let p: PolicyParams = toml::from_str("f_dz_n = 4.0").expect("partial config");
        assert_eq!(p.f_dz_n, 4.0);
        assert_eq!(p.b_d_linear_nspm, PolicyParams::default().b_d_linear_nspm);
        assert!(toml::from_str::<PolicyParams>("f_dz = 4.0").is_err());
    }

    #[test]
    fn pressing_less_than_target_approaches_and_more_retracts() {
        let mut policy = GraspPolicy::new(PolicyParams::default()).expect("defaults");
        let out = policy.update(&pressing(-1.0), 1e-3);
        assert!(out.error_z_n > 0.0 && out.twist_tool.linear_mps.z > 0.0);
        policy.reset();
        let out = policy.update(&pressing(-9.0), 1e-3);
        assert!(out.error_z_n < 0.0 && out.twist_tool.linear_mps.z < 0.0);
    }

    #[test]
    fn one_step_matches_explicit_euler_to_first_order() {
        let p = PolicyParams::default();
        let mut policy = GraspPolicy::new(p.clone()).expect("defaults");
        // The relative difference is about dt B_d / (2 M_d), 2e-4 here.
        let dt = 1e-5;
        let out = policy.update(&pressing(0.0), dt);
        let euler = dt / p.m_d_linear_kg[2] * p.b_f_linear[2] * p.f_dz_n;
        let rel = (out.twist_tool.linear_mps.z - euler).abs() / euler;
        assert!(rel < 1e-3, "exact step differs from Euler by {rel}");
    }

    #[test]
    fn settles_at_b_f_error_over_b_d() {
        let p = PolicyParams::default();
        let mut policy = GraspPolicy::new(p.clone()).expect("defaults");
        let w = Wrench {
            force_n: Vector3::new(0.0, 0.0, -3.0),
            torque_nm: Vector3::new(0.05, -0.02, 0.0),
        };
        let mut out = PolicyOutput::default();
        for _ in 0..2000 {
            out = policy.update(&w, 1e-3);
        }
        let v = out.twist_tool;
        let ratio = |a: PolicyAxis| p.b_f(a) / p.b_d(a);
        assert!((v.linear_mps.z - ratio(PolicyAxis::Z) * 2.0).abs() < 1e-9);
        assert!((v.angular_radps.x - ratio(PolicyAxis::Rx) * 0.05).abs() < 1e-9);
        assert!((v.angular_radps.y + ratio(PolicyAxis::Ry) * 0.02).abs() < 1e-9);
        assert_eq!(out.torque_used_nm, [0.05, -0.02]);
        assert!(!out.saturated);
    }

    #[test]
    fn filter_is_primed_by_the_first_sample_and_lags_a_step() {
        let p = PolicyParams {
            filter_cutoff_hz: 10.0,
            ..PolicyParams::default()
        };
        let mut policy = GraspPolicy::new(p).expect("valid");
        let out = policy.update(&pressing(-2.0), 1e-3);
        assert_eq!(out.wrench_filtered.force_n.z, -2.0);
        let out = policy.update(&pressing(-4.0), 1e-3);
        let k = 1.0 - (-2.0 * core::f64::consts::PI * 10.0 * 1e-3_f64).exp();
        assert!((out.wrench_filtered.force_n.z - (-2.0 - 2.0 * k)).abs() < 1e-12);
    }

    #[test]
    fn bad_dt_and_nan_give_flagged_zero_and_reset_velocity() {
        let mut policy = GraspPolicy::new(PolicyParams::default()).expect("defaults");
        policy.update(&pressing(0.0), 1e-3);
        assert!(policy.velocity_tool().linear_mps.z > 0.0);
        for dt in [0.0, -1e-3, f64::NAN, f64::INFINITY] {
            let out = policy.update(&pressing(0.0), dt);
            assert_eq!(out.fault, Some(PolicyFault::InvalidDt));
            assert_eq!(out.twist_tool, Twist::zero());
        }
        let mut nan = pressing(0.0);
        nan.torque_nm.y = f64::NAN;
        let out = policy.update(&nan, 1e-3);
        assert_eq!(out.fault, Some(PolicyFault::NonFiniteWrench));
        assert_eq!(policy.velocity_tool(), Twist::zero());
        let out = policy.update(&pressing(0.0), 1e-3);
        assert_eq!(out.fault, None);
        assert!(out.twist_tool.is_finite());
    }

    #[test]
    fn gate_leak_fraction_meets_target_with_the_lateral_preset() {
        let p = PolicyParams::default().with_lateral_drive(3.0);
        let leak = p.gate_leak_fraction().expect("drive set");
        assert!(leak < GATE_LEAK_TARGET && leak > 0.009, "leak {leak}");
        assert_eq!(PolicyParams::default().gate_leak_fraction(), None);
        let weak = PolicyParams {
            alpha: 0.9,
            ..p.clone()
        };
        assert_eq!(weak.gate_leak_fraction(), Some(f64::INFINITY));
        let wide = PolicyParams { f_s_n: 1.2, ..p };
        assert!(wide.gate_leak_fraction().expect("drive") > GATE_LEAK_TARGET);
    }
}
