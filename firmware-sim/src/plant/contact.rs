//! Contact between the sensor plate and a [`surface::Surface`]: the wrench the F/T sensor measures
//! (paper eq. 19-21, and a physical extension of them).
//!
//! The sensor plate is a disc of radius `r` in the tool `x-y` plane, centred at the tool origin,
//! facing along the tool approach axis `+z_e`. The result is the wrench exerted by the
//! environment on the tool, in the sensor (= tool) frame, moments about the sensor origin:
//! pressing straight into a surface reads `F_z < 0`.
//!
//! ## Paper mode ([`ModelKind::Paper`])
//!
//! * Force, eq. 19 and 21: `F_e = K d`, with `d` the penetration depth of the plate centre (the
//!   paper's `|X - X0|`, `X0` being the point where the centre met the surface). It acts along
//!   the approach axis only, `f_e = [0, 0, F_e]` (eq. 21); the sensor reads `F_z = -F_e`,
//!   `F_x = F_y = 0`.
//! * Moment, eq. 20: `m_e = r (z_e x n_in) F_e`, magnitude `r F_e |z_e x n|`, with `n_in = -n`
//!   the inward unit normal at the centre's closest point, expressed in the sensor frame.
//!   Deviation: the paper writes `J_e`, the surface gradient, which points outward and is not
//!   normalised; with the outward gradient the moment would point away from alignment, so the
//!   inward unit normal is used. With it the moment has the direction of the physical
//!   mode's moment (the moment the contact exerts on the tool) and turns a compliant tool
//!   toward alignment. The magnitude grows as `sin` of the misalignment, whereas the physical
//!   moment is nearly `r F` as soon as only the rim touches.
//! * No damping and no friction; contact is decided by the centre alone, so a tilted plate whose
//!   rim touches but whose centre does not reads zero.
//!
//! ## Physical mode ([`ModelKind::Physical`], the default)
//!
//! The plate is sampled at [`Model::QUADRATURE_POINTS`] fixed points: the centre, a ring
//! of 8 at `r/2` and a ring of 8 on the rim at `r` (the rings offset by 22.5 degrees). Each point
//! stands for an area of the disc (centre: the disc of radius `r/4`; middle ring: the annulus
//! `r/4..3r/4`; rim: `3r/4..r`), so the weights are 1/16, 8 x 1/16 and 8 x 7/128 and sum to 1.
//! Each point `i` that is inside the surface is a penalty spring along the local surface normal
//! `n_i` at its closest point:
//!
//! * normal force `f_n,i = max(0, w_i (K d_i + c ddot_i))`, with `d_i` the point's depth and
//!   `ddot_i = -v_i . n_i` its penetration rate; the clamp keeps a point from pulling;
//! * a tangential friction force `f_t,i` opposing the slip velocity
//!   `v_t,i = v_i - (v_i . n_i) n_i`, by one of two laws ([`FrictionModel`], section Friction below):
//!   LuGre bristles (the default) or Coulomb friction regularised viscously;
//! * `v_i = v + w x l_i` is the velocity of the plate point, `l_i` its lever from the tool
//!   origin; the moment is `sum l_i x (f_n,i n_i + f_t,i)`.
//!
//! Consequences: a flat, aligned plate pressed by `d` into a plane reads exactly `K d` with zero
//! moment, as in paper mode. A tilted plate touches first with its rim, so the result tends to
//! "contact at the lowest point of the rim, moment = lever x force", a moment that lifts the low
//! rim point, i.e. turns the tool toward alignment. Because each point pushes along its own
//! surface normal, a misaligned tool (the normal is no longer along `z_e`) or a plate pressed
//! across an edge (points near a cylinder's rim are pushed out through the nearer face) also
//! reads lateral `F_x`, `F_y`, as the real sensor does when a gripper meets a bottle off-centre.
//!
//! Cost: a bounding-sphere test first (if the plate centre's clearance is at least `r`, no
//! point can touch: no further work, and every bristle is relaxed). Otherwise the plate and its
//! velocity are transformed once into the surface's own frame and the 17 points are evaluated
//! there, each a few dozen flops and two square roots for plane, sphere and cylinder (a
//! superquadric adds up to five `powf` per point), plus one `exp` and one `expm1` per touching
//! point for the LuGre step (one more `exp` with a Stribeck peak); the sums are rotated back
//! once. Nothing allocates: the bristle
//! state is a fixed array.
//!
//! ## Friction ([`FrictionModel`])
//!
//! **LuGre** ([`FrictionModel::Lugre`], the default), after Canudas de Wit, Olsson, Astrom and
//! Lischinsky, "A new model for control of systems with friction", IEEE TAC 40(3):419-425, 1995,
//! written here in vector form, one bristle per quadrature point. The state of point `i` is the
//! mean deflection `z_i` of the bristles between plate and surface (m, a 3-vector in the
//! surface's local frame, kept in the point's current tangent plane: it is projected onto it
//! at every step). With the plate-level parameters `sigma0` (bristle or pre-sliding stiffness,
//! N/m), `sigma1` (bristle damping, N s/m), `sigma2` (viscous friction, N s/m) shared out by the
//! same weights `w_i` as the normal spring:
//!
//! ```text
//! g_i(v)   = f_n,i (mu + (mu_s - mu) exp(-(|v| / v_s)^2))        Stribeck level (N)
//! dz_i/dt  = v_t,i - (w_i sigma0) |v_t,i| z_i / g_i(v_t,i)
//! f_t,i    = -(w_i sigma0 z_i + w_i sigma1 dz_i/dt + w_i sigma2 v_t,i)
//! ```
//!
//! Near rest `z` follows the displacement, so a stuck plate is a spring of stiffness `sigma0`
//! (summed over the plate): the force is proportional to the displacement, and a constant
//! force below break-away is held with no creep. Under steady sliding `z` settles at
//! `z_ss = g_i / (w_i sigma0)` along the slip, and the force is the static map
//! `g_i(v) + w_i sigma2 |v|`: the Coulomb level `mu f_n,i` (with `mu_s > mu`, a Stribeck peak
//! `mu_s f_n,i` at low slip). For a motion that starts from rest and keeps its direction the
//! force follows Dahl's curve `g (1 - exp(-x / z_ss))` of the travel `x`; reversals trace a
//! hysteresis loop. Dahl's model (P. R. Dahl, "Solid friction damping of mechanical
//! vibrations", AIAA J. 14(12), 1976) is the special case `sigma1 = sigma2 = 0`, `mu_s = mu`.
//!
//! Integration at the rig's step (1 ms, and larger): over a step of length `dt` the slip
//! velocity is held, so the `z` equation is linear, `dz/dt = v - c z` with
//! `c = |v| / z_ss >= 0`, and is integrated exactly:
//! `z+ = z e^{-x} + v dt (1 - e^{-x}) / x`, `x = c dt` (the slip over the step in units of
//! `z_ss`; the second factor taken as 1 for `x -> 0`). Explicit Euler would need `dt < 2 / c`,
//! which stiff bristles in fast sliding break at 1 ms; the exact update is stable for any
//! step, never overshoots `z_ss` and agrees between 1 ms and 0.1 ms steps. The damping term uses
//! `dz/dt = (z+ - z) / dt`, consistent with the update. `|z|` is clamped to `g_i / (w_i sigma0)`
//! before the step (the bristles slip at once when the normal load drops) and after it (a guard),
//! and `z_i = 0` whenever point `i` is out of contact.
//!
//! The bristle deflections are the model's state ([`State`]): [`Model::step`] advances them
//! and is what the [`Rig`](crate::rig::Rig) calls every tick, with `dt` the time since its
//! previous tick. [`Model::evaluate`] is stateless: it gives the wrench with every bristle at
//! its steady-sliding deflection for the given twist, i.e. the static friction map
//! `-(g_i(v) v_t,i / |v_t,i| + w_i sigma2 v_t,i)` (zero friction at exactly zero slip). That is
//! the wrench after a long steady motion at that twist: right for sliding, and for the
//! geometry, normal force and moments of a still tool; it is not a stuck contact.
//!
//! Passivity: with a Stribeck peak (`mu_s > mu`) the map from slip velocity to friction force
//! is dissipative if `sigma1 <= sigma2 mu / (mu_s - mu)` (Astrom and Canudas-de-Wit,
//! "Revisiting the LuGre friction model", IEEE Control Systems 28(6):101-114, 2008, eq. 7);
//! [`Params::validate`] requires it. Without the peak the bound is void.
//!
//! **Regularised Coulomb** ([`FrictionModel::Regularised`]): memoryless,
//! `f_t,i = -mu f_n,i v_t,i / sqrt(|v_t,i|^2 + v_reg^2)`. Its magnitude is below `mu f_n,i`,
//! grows linearly through zero slip and is within 0.5 % of `mu f_n,i` at 10 `v_reg`. Kept for
//! comparison, and as the law that reproduces a lateral limit cycle: below `v_reg` it is a
//! viscous slope `b = mu F_n / v_reg` (1500 N s/m for 5 N, `mu = 0.3`, `v_reg = 1 mm/s`). A force
//! loop closed through it (F_y -> commanded v_y -> arm -> slip -> F_y) has the flat loop gain
//! `K_policy b` up to the arm's bandwidth, and with the grasping policy's 4 mm/s per N, its 25 ms
//! admittance pole, the 100 Hz command hold, the arm's 50 ms lag and a tick of transport delay
//! each way, `K b = 6` is past the stable limit (`K b = 5.7`, i.e. `v_reg` >= 1.06 mm/s, by the
//! bench's lifted gain check): the bench's bottle run oscillated at 9.5 Hz, 1 N peak to peak in
//! F_y. It also cannot hold a force without sliding: it creeps at about `v = F / b`. LuGre's stuck plate instead
//! presents a stiffness, which adds an integrator to the loop: its gain falls with frequency.
//!
//! Defaults and why: `sigma0` = 2400 N/m, 0.8 of the normal stiffness `K` = 3000 N/m, the
//! elastic ratio of tangential to normal contact stiffness `k_t / k_n = 2 (1 - nu) / (2 - nu)`
//! of Mindlin (R. D. Mindlin, "Compliance of elastic bodies in contact", J. Appl. Mech. 16,
//! 1949) for Poisson's ratio `nu ~ 0.3` (0.82); break-away then takes `mu F_n / sigma0` =
//! 0.6 mm of travel at 5 N. With the grasping policy's default gains the tangential loop has
//! `K_policy sigma0` = 9.6 1/s against a stable limit of about 33 1/s (about 8 kN/m, from the
//! bench's exact lifted gain check with the 1 ms transport delays each way), a gain margin of
//! about 3.4. `sigma1` = 8 N s/m gives the bristles the normal spring's relaxation time
//! `c / K` = 3.3 ms. `sigma2` = 0 and `mu_s = mu`: no viscous friction, no Stribeck dip (and
//! so no passivity constraint).

use nalgebra::{Isometry3, Matrix3, Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::plant::surface;
use crate::plant::surface::LocalPenetrationQuery;
use crate::util::bounds;
use crate::{Twist, Wrench};

/// Errors in contact parameters.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A parameter is outside its accepted range.
    #[error(
        "contact parameter `{field}` = {value} is outside [{min}, {max}]; set it to a finite value in that range"
    )]
    OutOfRange {
        /// The offending field, e.g. `stiffness_n_per_m`.
        field: &'static str,
        /// The value given.
        value: f64,
        /// Smallest accepted value.
        min: f64,
        /// Largest accepted value.
        max: f64,
    },
    /// LuGre with a Stribeck peak (`static_friction_coefficient` above
    /// `friction_coefficient`) and more bristle damping than the passivity condition allows.
    #[error(
        "contact parameter `{field}` = {value} is too large: with static_friction_coefficient = \
         {mu_s} above friction_coefficient = {mu} the LuGre friction is passive only for \
         sigma1 <= sigma2 mu / (mu_s - mu) = {bound} N s/m (Astrom & Canudas-de-Wit 2008, eq. 7), \
         sigma2 = viscous_friction_n_s_per_m; lower it to at most {bound}, raise \
         viscous_friction_n_s_per_m, or leave out static_friction_coefficient (no Stribeck peak)"
    )]
    NotPassive {
        /// The offending field, `bristle_damping_n_s_per_m`.
        field: &'static str,
        /// The bristle damping given (N s/m).
        value: f64,
        /// Largest passive bristle damping (N s/m).
        bound: f64,
        /// Static friction coefficient `mu_s`.
        mu_s: f64,
        /// Coulomb friction coefficient `mu`.
        mu: f64,
    },
}

bounds::out_of_range_variant!(Error);

/// Which contact law [`Model`] evaluates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    /// The paper's law (eq. 19-21): force along the approach axis from the centre's depth,
    /// moment `r F_e |z_e x n|` toward alignment. No damping, no friction.
    Paper,
    /// A quadrature of penalty springs over the plate with damping and friction (module docs).
    #[default]
    Physical,
}

/// The tangential friction law of [`ModelKind::Physical`] (module docs, section Friction).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FrictionModel {
    /// LuGre bristles (Canudas de Wit et al. 1995): a stuck contact is a tangential spring of
    /// stiffness `tangential_stiffness_n_per_m`, sliding is at the Coulomb level. Stateful:
    /// [`Model::step`] advances the bristles.
    #[default]
    Lugre,
    /// Coulomb friction made linear below `friction_regularisation_mps` (memoryless). Its
    /// viscous slope at low slip can close an unstable lateral force loop; kept for comparison.
    Regularised,
}

/// Parameters of the contact law, validated by [`Params::validate`] /
/// [`Model::new`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Params {
    /// Contact law; default `physical`.
    pub model: ModelKind,
    /// Contact stiffness `K` (N/m), the paper's elasticity in eq. 19: force per metre of
    /// penetration of a flat plate. Default 3000; bounds [1, 1e6].
    pub stiffness_n_per_m: f64,
    /// Contact damping `c` (N s/m) on the penetration rate, physical mode only. Default 10;
    /// bounds [0, 1e4].
    pub damping_n_s_per_m: f64,
    /// Coulomb (sliding) friction coefficient `mu` (dimensionless), physical mode only. Default
    /// 0.3; bounds [0, 2].
    pub friction_coefficient: f64,
    /// Friction law, physical mode only: `"lugre"` (default) or `"regularised"`.
    pub friction_model: FrictionModel,
    /// Slip speed `v_reg` (m/s) below which regularised friction fades out linearly,
    /// `friction_model = "regularised"` only. Default 0.001; bounds [1e-6, 1].
    pub friction_regularisation_mps: f64,
    /// LuGre bristle (pre-sliding, tangential) stiffness `sigma0` of the whole plate (N/m):
    /// the tangential force per metre of displacement of a stuck plate. Default 2400 (0.8 of the
    /// default normal stiffness, Mindlin's elastic ratio, module docs); bounds [1, 1e7].
    pub tangential_stiffness_n_per_m: f64,
    /// LuGre bristle damping `sigma1` of the whole plate (N s/m), on the rate of bristle
    /// deflection. Default 8 (the normal spring's relaxation time `c / K` = 3.3 ms at the
    /// default `sigma0`); bounds [0, 1e4].
    pub bristle_damping_n_s_per_m: f64,
    /// LuGre viscous friction `sigma2` of the whole plate (N s/m), on the slip velocity.
    /// Default 0; bounds [0, 1e4].
    pub viscous_friction_n_s_per_m: f64,
    /// LuGre static (break-away) friction coefficient `mu_s` (dimensionless): the Stribeck
    /// level at zero slip. Default: leave it out, `mu_s = friction_coefficient` (no Stribeck
    /// peak); bounds [`friction_coefficient`, 2]. Above `mu` the passivity condition
    /// `sigma1 <= sigma2 mu / (mu_s - mu)` must hold (module docs).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub static_friction_coefficient: Option<f64>,
    /// LuGre Stribeck velocity `v_s` (m/s): the static level decays to the Coulomb level as
    /// `exp(-(v / v_s)^2)`. Unused when `mu_s = mu`. Default 0.001; bounds [1e-6, 1].
    pub stribeck_velocity_mps: f64,
    /// Radius `r` of the sensor plate (m), the paper's wrist radius in eq. 20. Default 0.035;
    /// bounds [0.001, 0.5].
    pub plate_radius_m: f64,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            model: ModelKind::Physical,
            stiffness_n_per_m: 3000.0,
            damping_n_s_per_m: 10.0,
            friction_coefficient: 0.3,
            friction_model: FrictionModel::Lugre,
            friction_regularisation_mps: 1e-3,
            tangential_stiffness_n_per_m: 2400.0,
            bristle_damping_n_s_per_m: 8.0,
            viscous_friction_n_s_per_m: 0.0,
            static_friction_coefficient: None,
            stribeck_velocity_mps: 1e-3,
            plate_radius_m: 0.035,
        }
    }
}

impl Params {
    /// Checks every field against its bounds; the error names the first offending field.
    pub fn validate(&self) -> Result<(), Error> {
        let check = bounds::check::<Error>;
        check("stiffness_n_per_m", self.stiffness_n_per_m, 1.0, 1e6)?;
        check("damping_n_s_per_m", self.damping_n_s_per_m, 0.0, 1e4)?;
        check("friction_coefficient", self.friction_coefficient, 0.0, 2.0)?;
        check(
            "friction_regularisation_mps",
            self.friction_regularisation_mps,
            1e-6,
            1.0,
        )?;
        check(
            "tangential_stiffness_n_per_m",
            self.tangential_stiffness_n_per_m,
            1.0,
            1e7,
        )?;
        check(
            "bristle_damping_n_s_per_m",
            self.bristle_damping_n_s_per_m,
            0.0,
            1e4,
        )?;
        check(
            "viscous_friction_n_s_per_m",
            self.viscous_friction_n_s_per_m,
            0.0,
            1e4,
        )?;
        if let Some(mu_s) = self.static_friction_coefficient {
            check(
                "static_friction_coefficient",
                mu_s,
                self.friction_coefficient,
                2.0,
            )?;
        }
        check(
            "stribeck_velocity_mps",
            self.stribeck_velocity_mps,
            1e-6,
            1.0,
        )?;
        check("plate_radius_m", self.plate_radius_m, 1e-3, 0.5)?;
        let (mu, mu_s) = (self.friction_coefficient, self.static_coefficient());
        if self.friction_model == FrictionModel::Lugre && mu_s > mu {
            let bound = self.viscous_friction_n_s_per_m * mu / (mu_s - mu);
            if self.bristle_damping_n_s_per_m > bound {
                return Err(Error::NotPassive {
                    field: "bristle_damping_n_s_per_m",
                    value: self.bristle_damping_n_s_per_m,
                    bound,
                    mu_s,
                    mu,
                });
            }
        }
        Ok(())
    }

    /// The static friction coefficient `mu_s` in use: `static_friction_coefficient`, or the
    /// Coulomb coefficient when it is left out.
    pub fn static_coefficient(&self) -> f64 {
        self.static_friction_coefficient
            .unwrap_or(self.friction_coefficient)
    }
}

/// Result of one contact evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Output {
    /// Wrench of the environment on the tool, sensor frame, moment about the sensor origin
    /// (what an ideal sensor reads). Zero without contact. Always finite.
    pub wrench_sensor: Wrench,
    /// The same wrench with base-frame axes (moment still about the tool origin).
    pub wrench_base: Wrench,
    /// True when the plate touches the surface (physical: any quadrature point inside; paper:
    /// the centre inside).
    pub in_contact: bool,
    /// Number of quadrature points inside the surface (paper mode: 1 or 0).
    pub points_in_contact: u8,
    /// Largest penetration depth (m) over the points evaluated; 0 without contact.
    pub depth_m: f64,
    /// Outward unit surface normal at the contact, base frame: the stiffness-weighted mean of
    /// the touching points' normals; without contact, the normal at the surface point closest
    /// to the plate centre (from [`surface::Surface::query_fast`]: exact for plane, sphere and
    /// cylinder, a first-order estimate for a superquadric).
    pub normal_base: Vector3<f64>,
    /// Contact point on the surface, base frame: the stiffness-weighted centre of the touching
    /// points' closest surface points (centre of pressure); without contact, the surface point
    /// closest to the plate centre (from [`surface::Surface::query_fast`]).
    pub contact_point_base: Point3<f64>,
    /// Angle (rad) between the tool approach axis `+z_e` and the inward normal `-normal_base`;
    /// 0 when the plate lies flat on the surface, in [0, pi]. On a curved surface in physical
    /// mode this is the local angle at the centre of pressure, which follows the patch as it
    /// slides around the curve; the angle to the normal at the point nearest the plate centre
    /// (paper mode's normal) can be larger.
    pub misalignment_rad: f64,
    /// True when the pose or twist was not finite (or the result overflowed). Then every other
    /// field is zero (`in_contact` false, normal and contact point zero vectors).
    pub invalid_input: bool,
}

impl Output {
    /// Everything zero: no contact, zero normal and contact point.
    fn zero() -> Self {
        Output {
            wrench_sensor: Wrench::zero(),
            wrench_base: Wrench::zero(),
            in_contact: false,
            points_in_contact: 0,
            depth_m: 0.0,
            normal_base: Vector3::zeros(),
            contact_point_base: Point3::origin(),
            misalignment_rad: 0.0,
            invalid_input: false,
        }
    }

    fn invalid() -> Self {
        Output {
            invalid_input: true,
            ..Output::zero()
        }
    }
}

const N_POINTS: usize = 17;

/// The friction state of a contact: one LuGre bristle deflection per quadrature point (module
/// docs, section Friction), advanced by [`Model::step`].
///
/// A new state is relaxed (every deflection zero); so is a state after [`State::reset`], after
/// a step without contact, and after a step with invalid input. The regularised law and paper
/// mode keep it relaxed. Fixed size, no allocation.
#[derive(Debug, Clone, PartialEq)]
pub struct State {
    /// Bristle deflection of each quadrature point (m), in the surface's local frame.
    bristles_m: [Vector3<f64>; N_POINTS],
}

impl Default for State {
    fn default() -> Self {
        State::new()
    }
}

impl State {
    /// A relaxed state: no bristle deflected.
    pub fn new() -> Self {
        State {
            bristles_m: [Vector3::zeros(); N_POINTS],
        }
    }

    /// Relaxes every bristle (a new contact starts from here).
    pub fn reset(&mut self) {
        self.bristles_m = [Vector3::zeros(); N_POINTS];
    }

    /// Bristle deflection of each quadrature point (m), in the surface's local frame, in the
    /// order of the points (centre, middle ring, rim).
    pub fn bristles_m(&self) -> &[Vector3<f64>; N_POINTS] {
        &self.bristles_m
    }

    /// The largest bristle deflection over the points (m); 0 when relaxed.
    pub fn max_deflection_m(&self) -> f64 {
        self.bristles_m.iter().map(|z| z.norm()).fold(0.0, f64::max)
    }

    /// True when no bristle is deflected.
    pub fn is_relaxed(&self) -> bool {
        self.bristles_m.iter().all(|z| *z == Vector3::zeros())
    }
}

/// How [`PlateQuadrature`] treats LuGre bristles.
enum Bristles<'a> {
    /// Every bristle at its steady-sliding deflection for the given twist ([`Model::evaluate`]).
    Steady,
    /// Advance the bristles over `dt_s` ([`Model::step`]).
    Step {
        state: &'a mut [Vector3<f64>; N_POINTS],
        dt_s: f64,
    },
}

/// The sensor-plate contact law (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct Model {
    params: Params,
    /// Quadrature point offsets in the tool x-y plane (m).
    offsets_m: [[f64; 2]; N_POINTS],
    weights: [f64; N_POINTS],
    /// `weights * stiffness_n_per_m` (N/m per point).
    stiffness_w: [f64; N_POINTS],
    /// `weights * damping_n_s_per_m` (N s/m per point).
    damping_w: [f64; N_POINTS],
    /// `weights * tangential_stiffness_n_per_m`, LuGre `sigma0` per point (N/m).
    sigma0_w: [f64; N_POINTS],
    /// `weights * bristle_damping_n_s_per_m`, LuGre `sigma1` per point (N s/m).
    sigma1_w: [f64; N_POINTS],
    /// `weights * viscous_friction_n_s_per_m`, LuGre `sigma2` per point (N s/m).
    sigma2_w: [f64; N_POINTS],
    /// `mu_s - mu`, the Stribeck peak above the Coulomb coefficient.
    stribeck_excess: f64,
}

impl Model {
    /// Number of plate quadrature points in physical mode (1 centre + 8 at `r/2` + 8 on the rim).
    pub const QUADRATURE_POINTS: usize = N_POINTS;

    /// A contact model with validated parameters.
    pub fn new(params: Params) -> Result<Self, Error> {
        params.validate()?;
        let r = params.plate_radius_m;
        let mut offsets_m = [[0.0; 2]; N_POINTS];
        let mut weights = [0.0; N_POINTS];
        weights[0] = 1.0 / 16.0;
        for k in 0..8 {
            let mid = (k as f64 + 0.5) * std::f64::consts::FRAC_PI_4;
            let rim = k as f64 * std::f64::consts::FRAC_PI_4;
            offsets_m[1 + k] = [0.5 * r * mid.cos(), 0.5 * r * mid.sin()];
            weights[1 + k] = 1.0 / 16.0;
            offsets_m[9 + k] = [r * rim.cos(), r * rim.sin()];
            weights[9 + k] = 7.0 / 128.0;
        }
        Ok(Model {
            params,
            offsets_m,
            weights,
            stiffness_w: weights.map(|w| w * params.stiffness_n_per_m),
            damping_w: weights.map(|w| w * params.damping_n_s_per_m),
            sigma0_w: weights.map(|w| w * params.tangential_stiffness_n_per_m),
            sigma1_w: weights.map(|w| w * params.bristle_damping_n_s_per_m),
            sigma2_w: weights.map(|w| w * params.viscous_friction_n_s_per_m),
            stribeck_excess: params.static_coefficient() - params.friction_coefficient,
        })
    }

    /// The parameters in use.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// The wrench on the tool at `pose_base` (tool pose in the base frame) moving with
    /// `twist_base` (linear velocity of the tool origin and angular velocity, base frame)
    /// against `surface`, without friction state.
    ///
    /// With LuGre friction every bristle is taken at its steady-sliding deflection for this
    /// twist: the friction is the static map `g(v) + sigma2 v` against each point's slip, and
    /// zero at exactly zero slip (module docs, section Friction). That is the contact after a
    /// long steady motion at `twist_base`: right for sliding and for a still tool's geometry,
    /// normal force and moments, but it is not a stuck contact (that needs [`Model::step`]).
    /// The regularised law and paper mode have no state: this is their exact wrench.
    ///
    /// Non-finite pose or twist returns [`Output`] with `invalid_input` set and a zero
    /// wrench; it never panics and never returns a NaN wrench.
    pub fn evaluate(
        &self,
        surface: &surface::Surface,
        pose_base: &Isometry3<f64>,
        twist_base: &Twist,
    ) -> Output {
        self.evaluate_with(surface, pose_base, twist_base, Bristles::Steady)
    }

    /// The wrench as [`Model::evaluate`], with the LuGre bristles in `state` advanced over the
    /// `dt_s` seconds since the previous step (the slip velocity of `twist_base` held over
    /// them, module docs): what the [`Rig`](crate::rig::Rig) calls every tick.
    ///
    /// `dt_s = 0` (a first evaluation, or two at the same time) leaves the bristles as they
    /// are; a `dt_s` that is negative or not finite counts as 0. Points out of contact relax
    /// their bristles, so does every point when the plate leaves the surface, and so does the
    /// whole state when the input is not finite (the output is then invalid, as from
    /// [`Model::evaluate`]). Deterministic; allocates nothing.
    pub fn step(
        &self,
        state: &mut State,
        surface: &surface::Surface,
        pose_base: &Isometry3<f64>,
        twist_base: &Twist,
        dt_s: f64,
    ) -> Output {
        let dt_s = if dt_s.is_finite() && dt_s > 0.0 {
            dt_s
        } else {
            0.0
        };
        let lugre = self.params.model == ModelKind::Physical
            && self.params.friction_model == FrictionModel::Lugre;
        if !lugre {
            state.reset();
            return self.evaluate(surface, pose_base, twist_base);
        }
        let out = self.evaluate_with(
            surface,
            pose_base,
            twist_base,
            Bristles::Step {
                state: &mut state.bristles_m,
                dt_s,
            },
        );
        if out.invalid_input || !out.in_contact {
            state.reset();
        }
        out
    }

    fn evaluate_with(
        &self,
        surface: &surface::Surface,
        pose_base: &Isometry3<f64>,
        twist_base: &Twist,
        bristles: Bristles<'_>,
    ) -> Output {
        let finite_pose = pose_base.translation.vector.iter().all(|x| x.is_finite())
            && pose_base.rotation.coords.iter().all(|x| x.is_finite());
        if !finite_pose || !twist_base.is_finite() {
            return Output::invalid();
        }
        let rot = pose_base.rotation.to_rotation_matrix().into_inner();
        let origin = Point3::from(pose_base.translation.vector);
        let out = match self.params.model {
            ModelKind::Paper => self.paper(surface, &rot, &origin),
            ModelKind::Physical => self.physical(surface, &rot, &origin, twist_base, bristles),
        };
        let finite = out.wrench_base.is_finite()
            && out.wrench_sensor.is_finite()
            && out.depth_m.is_finite()
            && out.normal_base.iter().all(|x| x.is_finite())
            && out.contact_point_base.iter().all(|x| x.is_finite())
            && out.misalignment_rad.is_finite();
        if finite { out } else { Output::invalid() }
    }

    /// Output without contact: zero wrench, the geometry of the point nearest the centre.
    fn no_contact(surface: &surface::Surface, rot: &Matrix3<f64>, origin: &Point3<f64>) -> Output {
        Self::no_contact_at(&surface.query_fast(origin), rot)
    }

    /// Output without contact at the surface point `q`.
    fn no_contact_at(q: &surface::Query, rot: &Matrix3<f64>) -> Output {
        Output {
            normal_base: q.normal_base,
            contact_point_base: q.closest_point_base,
            misalignment_rad: misalignment(&rot.column(2).into_owned(), &q.normal_base),
            ..Output::zero()
        }
    }

    /// Paper eq. 19-21 (with the inward normal in eq. 20, see the module docs).
    fn paper(
        &self,
        surface: &surface::Surface,
        rot: &Matrix3<f64>,
        origin: &Point3<f64>,
    ) -> Output {
        let Some(q) = surface.penetration(origin) else {
            return Self::no_contact(surface, rot, origin);
        };
        let f_e = self.params.stiffness_n_per_m * q.depth_m; // eq. 19
        let n_sensor = rot.tr_mul(&q.normal_base);
        // eq. 21: f_e = [0 0 F_e] is the push of the tool; the environment pushes back.
        let force_sensor = Vector3::new(0.0, 0.0, -f_e);
        // eq. 20 with J_e -> -n: r (z_e x -n) F_e = r F_e (n x z_e), z_e = [0 0 1].
        let torque_sensor =
            Vector3::new(n_sensor.y, -n_sensor.x, 0.0) * (self.params.plate_radius_m * f_e);
        let wrench_sensor = Wrench {
            force_n: force_sensor,
            torque_nm: torque_sensor,
        };
        Output {
            wrench_sensor,
            wrench_base: Wrench {
                force_n: rot * force_sensor,
                torque_nm: rot * torque_sensor,
            },
            in_contact: true,
            points_in_contact: 1,
            depth_m: q.depth_m,
            ..Self::no_contact_at(&q, rot)
        }
    }

    /// The quadrature of penalty springs with damping and friction.
    fn physical(
        &self,
        surface: &surface::Surface,
        rot: &Matrix3<f64>,
        origin: &Point3<f64>,
        twist: &Twist,
        bristles: Bristles<'_>,
    ) -> Output {
        let p = &self.params;
        // Bounding sphere: every plate point is within r of the centre.
        let clearance_m = surface.clearance_lower_bound_m(origin);
        if clearance_m.is_nan() || clearance_m >= p.plate_radius_m {
            return Self::no_contact(surface, rot, origin);
        }
        // Everything below runs in the surface's local frame: the plate is transformed once,
        // and the sums are rotated back once at the end (cross products commute with rotations).
        let rs = surface.rotation_matrix();
        let centre_l = rs.tr_mul(&(origin.coords - surface.origin_base()));
        let ex_l = rs.tr_mul(&rot.column(0));
        let ey_l = rs.tr_mul(&rot.column(1));
        let v_l = rs.tr_mul(&twist.linear_mps);
        let w_l = rs.tr_mul(&twist.angular_radps);
        let QuadratureSums {
            force,
            torque,
            spring_sum,
            normal_sum,
            point_sum,
            depth_max,
            touching,
        } = surface.with_local_penetration(PlateQuadrature {
            model: self,
            centre_l,
            ex_l,
            ey_l,
            v_l,
            w_l,
            bristles,
        });
        if touching == 0 || spring_sum.is_nan() || spring_sum <= 0.0 {
            return Self::no_contact(surface, rot, origin);
        }
        let force_base = rs * force;
        let torque_base = rs * torque;
        let normal_base = rs * normal_sum.normalize();
        let contact_point_base =
            Point3::from(rs * (point_sum / spring_sum) + surface.origin_base());
        Output {
            wrench_sensor: Wrench {
                force_n: rot.tr_mul(&force_base),
                torque_nm: rot.tr_mul(&torque_base),
            },
            wrench_base: Wrench {
                force_n: force_base,
                torque_nm: torque_base,
            },
            in_contact: true,
            points_in_contact: touching,
            depth_m: depth_max,
            normal_base,
            contact_point_base,
            misalignment_rad: misalignment(&rot.column(2).into_owned(), &normal_base),
            invalid_input: false,
        }
    }
}

/// The plate and its motion in the surface's local frame, for [`Model::physical`].
struct PlateQuadrature<'a> {
    model: &'a Model,
    centre_l: Vector3<f64>,
    ex_l: Vector3<f64>,
    ey_l: Vector3<f64>,
    v_l: Vector3<f64>,
    w_l: Vector3<f64>,
    bristles: Bristles<'a>,
}

/// Sums over the touching quadrature points, local frame.
struct QuadratureSums {
    force: Vector3<f64>,
    torque: Vector3<f64>,
    spring_sum: f64,
    normal_sum: Vector3<f64>,
    point_sum: Vector3<f64>,
    depth_max: f64,
    touching: u8,
}

impl LocalPenetrationQuery for PlateQuadrature<'_> {
    type Output = QuadratureSums;

    /// The quadrature loop, compiled once per surface shape.
    #[inline]
    fn run<P>(mut self, penetration_local: P) -> QuadratureSums
    where
        P: Fn(&Vector3<f64>) -> Option<(f64, Vector3<f64>, Vector3<f64>)>,
    {
        let m = self.model;
        let mut sums = QuadratureSums {
            force: Vector3::zeros(),
            torque: Vector3::zeros(),
            spring_sum: 0.0,
            normal_sum: Vector3::zeros(),
            point_sum: Vector3::zeros(),
            depth_max: 0.0,
            touching: 0,
        };
        for i in 0..N_POINTS {
            let off = m.offsets_m[i];
            let lever = self.ex_l * off[0] + self.ey_l * off[1];
            let Some((depth, n, closest)) = penetration_local(&(self.centre_l + lever)) else {
                if let Bristles::Step { state, .. } = &mut self.bristles {
                    state[i] = Vector3::zeros();
                }
                continue;
            };
            sums.touching += 1;
            let v = self.v_l + self.w_l.cross(&lever);
            let v_n = v.dot(&n);
            let spring = m.stiffness_w[i] * depth;
            let f_n = (spring - m.damping_w[i] * v_n).max(0.0);
            let v_t = v - n * v_n;
            let f_t = m.friction(i, f_n, &v_t, &n, &mut self.bristles);
            let f = n * f_n + f_t;
            sums.force += f;
            sums.torque += lever.cross(&f);
            sums.spring_sum += spring;
            sums.normal_sum += n * spring;
            sums.point_sum += closest * spring;
            sums.depth_max = sums.depth_max.max(depth);
        }
        sums
    }
}

impl Model {
    /// The friction force on the tool at touching point `i` with normal force `f_n`, slip
    /// velocity `v_t` and outward normal `n` (local frame), by the configured law; advances
    /// the point's bristle when `bristles` says so (module docs, section Friction).
    #[inline]
    fn friction(
        &self,
        i: usize,
        f_n: f64,
        v_t: &Vector3<f64>,
        n: &Vector3<f64>,
        bristles: &mut Bristles<'_>,
    ) -> Vector3<f64> {
        let p = &self.params;
        let mu = p.friction_coefficient;
        if p.friction_model == FrictionModel::Regularised {
            let v_reg = p.friction_regularisation_mps;
            return v_t * (-mu * f_n / (v_t.norm_squared() + v_reg * v_reg).sqrt());
        }
        let slip = v_t.norm();
        let stribeck = if self.stribeck_excess > 0.0 {
            let r = slip / p.stribeck_velocity_mps;
            self.stribeck_excess * (-r * r).exp()
        } else {
            0.0
        };
        // The point's Stribeck level g (N) and the deflection it holds, z_ss = g / sigma0.
        let g = f_n * (mu + stribeck);
        let z_ss = g / self.sigma0_w[i];
        match bristles {
            Bristles::Steady => {
                if slip > 0.0 {
                    -(v_t * (g / slip + self.sigma2_w[i]))
                } else {
                    Vector3::zeros()
                }
            }
            Bristles::Step { state, dt_s } => {
                let dt = *dt_s;
                let z0 = clamp_norm(state[i] - n * n.dot(&state[i]), z_ss);
                let z1 = if z_ss > 0.0 {
                    // Exact over the step with v held: dz/dt = v - (|v| / z_ss) z.
                    let x = slip * dt / z_ss;
                    let relaxed = if x > 1e-12 { -(-x).exp_m1() / x } else { 1.0 };
                    clamp_norm(z0 * (-x).exp() + v_t * (dt * relaxed), z_ss)
                } else {
                    Vector3::zeros()
                };
                let z_dot = if dt > 0.0 {
                    (z1 - z0) / dt
                } else {
                    Vector3::zeros()
                };
                state[i] = z1;
                -(z1 * self.sigma0_w[i] + z_dot * self.sigma1_w[i] + v_t * self.sigma2_w[i])
            }
        }
    }
}

/// `z` shortened to length `max` when longer (zero when `max` is not positive).
#[inline]
fn clamp_norm(z: Vector3<f64>, max: f64) -> Vector3<f64> {
    if max.is_nan() || max <= 0.0 {
        return Vector3::zeros();
    }
    let len = z.norm();
    if len > max { z * (max / len) } else { z }
}

/// Angle between the approach axis `z_e` and the inward normal `-n` (both unit).
#[inline]
fn misalignment(z_e: &Vector3<f64>, n: &Vector3<f64>) -> f64 {
    z_e.cross(n).norm().atan2(-z_e.dot(n))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn invalid_parameters_are_rejected_with_the_field_name() {
        type Edit = fn(&mut Params);
        let cases: &[(Edit, &str)] = &[
            (|p| p.stiffness_n_per_m = 0.0, "stiffness_n_per_m"),
            (|p| p.stiffness_n_per_m = f64::NAN, "stiffness_n_per_m"),
            (|p| p.stiffness_n_per_m = 2e6, "stiffness_n_per_m"),
            (|p| p.damping_n_s_per_m = -1.0, "damping_n_s_per_m"),
            (|p| p.friction_coefficient = -0.1, "friction_coefficient"),
            (
                |p| p.friction_coefficient = f64::INFINITY,
                "friction_coefficient",
            ),
            (
                |p| p.friction_regularisation_mps = 0.0,
                "friction_regularisation_mps",
            ),
            (|p| p.plate_radius_m = 0.0, "plate_radius_m"),
            (|p| p.plate_radius_m = 1.0, "plate_radius_m"),
            (
                |p| p.tangential_stiffness_n_per_m = 0.5,
                "tangential_stiffness_n_per_m",
            ),
            (
                |p| p.tangential_stiffness_n_per_m = f64::NAN,
                "tangential_stiffness_n_per_m",
            ),
            (
                |p| p.bristle_damping_n_s_per_m = -1.0,
                "bristle_damping_n_s_per_m",
            ),
            (
                |p| p.viscous_friction_n_s_per_m = 2e4,
                "viscous_friction_n_s_per_m",
            ),
            // mu_s below the Coulomb coefficient, above 2, or NaN.
            (
                |p| p.static_friction_coefficient = Some(0.2),
                "static_friction_coefficient",
            ),
            (
                |p| p.static_friction_coefficient = Some(2.5),
                "static_friction_coefficient",
            ),
            (
                |p| p.static_friction_coefficient = Some(f64::NAN),
                "static_friction_coefficient",
            ),
            (|p| p.stribeck_velocity_mps = 0.0, "stribeck_velocity_mps"),
        ];
        for (edit, field) in cases {
            let mut p = Params::default();
            edit(&mut p);
            match Model::new(p) {
                Err(Error::OutOfRange { field: f, .. }) => assert_eq!(f, *field),
                other => panic!("{field}: {other:?}"),
            }
        }
        assert!(Model::new(Params::default()).is_ok());
    }

    #[test]
    fn a_stribeck_peak_needs_the_passivity_condition() {
        // (mu_s, sigma1, sigma2, friction model, accepted)
        let cases = [
            // No peak: no condition, any bristle damping.
            (None, 8.0, 0.0, FrictionModel::Lugre, true),
            (Some(0.3), 1e4, 0.0, FrictionModel::Lugre, true),
            // Peak 0.5 over 0.3: sigma1 <= sigma2 0.3 / 0.2 = 1.5 sigma2.
            (Some(0.5), 8.0, 0.0, FrictionModel::Lugre, false),
            (Some(0.5), 0.0, 0.0, FrictionModel::Lugre, true),
            (Some(0.5), 15.0, 10.0, FrictionModel::Lugre, true),
            (Some(0.5), 15.1, 10.0, FrictionModel::Lugre, false),
            // The regularised law does not use the LuGre parameters.
            (Some(0.5), 8.0, 0.0, FrictionModel::Regularised, true),
        ];
        for (mu_s, sigma1, sigma2, friction_model, accepted) in cases {
            let p = Params {
                static_friction_coefficient: mu_s,
                bristle_damping_n_s_per_m: sigma1,
                viscous_friction_n_s_per_m: sigma2,
                friction_model,
                ..Params::default()
            };
            let what = format!("mu_s {mu_s:?}, sigma1 {sigma1}, sigma2 {sigma2}");
            match (p.validate(), accepted) {
                (Ok(()), true) => {}
                (Err(e @ Error::NotPassive { field, bound, .. }), false) => {
                    assert_eq!(field, "bristle_damping_n_s_per_m", "{what}");
                    assert!((bound - 1.5 * sigma2).abs() < 1e-12, "{what}: {bound}");
                    let msg = e.to_string();
                    for needle in ["bristle_damping_n_s_per_m", "passive", "eq. 7"] {
                        assert!(msg.contains(needle), "{what}: `{needle}` not in {msg}");
                    }
                }
                (other, _) => panic!("{what}: {other:?}"),
            }
        }
    }

    #[test]
    fn quadrature_weights_sum_to_one_and_are_centred() {
        let m = Model::new(Params::default()).expect("defaults are valid");
        let sum: f64 = m.weights.iter().sum();
        assert!((sum - 1.0).abs() < 1e-15);
        let (mut mx, mut my) = (0.0, 0.0);
        for (o, w) in m.offsets_m.iter().zip(m.weights) {
            mx += w * o[0];
            my += w * o[1];
        }
        assert!(mx.abs() < 1e-17 && my.abs() < 1e-17);
        // The rim is sampled at the plate radius.
        let r = m.offsets_m[9][0].hypot(m.offsets_m[9][1]);
        assert!((r - 0.035).abs() < 1e-15);
    }

    #[test]
    fn params_parse_from_toml_and_reject_unknown_fields() {
        let p: Params =
            toml::from_str("model = \"paper\"\nstiffness_n_per_m = 5000.0").expect("valid");
        assert_eq!(p.model, ModelKind::Paper);
        assert_eq!(p.stiffness_n_per_m, 5000.0);
        assert_eq!(p.plate_radius_m, 0.035);
        assert!(toml::from_str::<Params>("stiffness = 1.0").is_err());
        assert!(toml::from_str::<Params>("model = \"soft\"").is_err());
        // The friction keys, with their defaults when left out.
        assert_eq!(p.friction_model, FrictionModel::Lugre);
        assert_eq!(p.tangential_stiffness_n_per_m, 2400.0);
        assert_eq!(p.static_friction_coefficient, None);
        let p: Params = toml::from_str(
            "friction_model = \"regularised\"\ntangential_stiffness_n_per_m = 5000.0\n\
             bristle_damping_n_s_per_m = 1.5\nviscous_friction_n_s_per_m = 2.0\n\
             static_friction_coefficient = 0.4\nstribeck_velocity_mps = 0.002\n",
        )
        .expect("valid");
        assert_eq!(p.friction_model, FrictionModel::Regularised);
        assert_eq!(p.tangential_stiffness_n_per_m, 5000.0);
        assert_eq!(p.bristle_damping_n_s_per_m, 1.5);
        assert_eq!(p.viscous_friction_n_s_per_m, 2.0);
        assert_eq!(p.static_friction_coefficient, Some(0.4));
        assert_eq!(p.static_coefficient(), 0.4);
        assert_eq!(p.stribeck_velocity_mps, 0.002);
        let lugre: Params = toml::from_str("friction_model = \"lugre\"").expect("valid");
        assert_eq!(lugre.friction_model, FrictionModel::Lugre);
        assert!(toml::from_str::<Params>("friction_model = \"coulomb\"").is_err());
        assert!(toml::from_str::<Params>("bristle_stiffness = 1.0").is_err());
        // Written back, the default leaves mu_s out and reads back the same.
        let text = toml::to_string(&Params::default()).expect("serialises");
        assert!(!text.contains("static_friction_coefficient"), "{text}");
        assert_eq!(
            toml::from_str::<Params>(&text).expect("reads back"),
            Params::default()
        );
    }

    // --- friction -------------------------------------------------------------------------

    use crate::plant::surface::{Shape, Surface};
    use nalgebra::{Translation3, UnitQuaternion};

    /// Normal force of the friction tests (N): 5 N on the plate, as in the bottle scenario.
    const F_N: f64 = 5.0;

    fn table() -> Surface {
        Surface::new(Shape::Plane, Isometry3::identity()).expect("plane")
    }

    /// The plate flat on the table, pressed in by `depth` m, its centre at `x` along base x.
    fn pressed(x: f64, depth: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(x, 0.0, -depth),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
        )
    }

    fn moving(v: [f64; 3]) -> Twist {
        Twist {
            linear_mps: Vector3::new(v[0], v[1], v[2]),
            angular_radps: Vector3::zeros(),
        }
    }

    fn lugre(edit: impl FnOnce(&mut Params)) -> Model {
        let mut p = Params::default();
        edit(&mut p);
        Model::new(p).expect("valid")
    }

    /// Depth that gives the normal force `f_n` on a flat plate with the default stiffness.
    fn depth_for(f_n: f64) -> f64 {
        f_n / Params::default().stiffness_n_per_m
    }

    /// Drives the plate along base x through the positions `x(t)` at steps of `dt_s` for
    /// `duration_s`, the velocity over each step being its displacement over `dt_s`; returns
    /// `(t, x, F_x)` after every step, `F_x` the friction on the tool (base frame).
    fn drive(
        m: &Model,
        state: &mut State,
        x: impl Fn(f64) -> f64,
        dt_s: f64,
        duration_s: f64,
    ) -> Vec<(f64, f64, f64)> {
        let depth = depth_for(F_N);
        let steps = (duration_s / dt_s).round() as usize;
        (1..=steps)
            .map(|k| {
                let t = k as f64 * dt_s;
                let (x0, x1) = (x(t - dt_s), x(t));
                let v = (x1 - x0) / dt_s;
                let out = m.step(
                    state,
                    &table(),
                    &pressed(x1, depth),
                    &moving([v, 0.0, 0.0]),
                    dt_s,
                );
                assert!(out.in_contact && !out.invalid_input);
                (t, x1, out.wrench_base.force_n.x)
            })
            .collect()
    }

    #[test]
    fn a_stuck_plate_is_a_spring_of_the_tangential_stiffness_and_holds_without_creep() {
        let m = lugre(|_| {});
        let p = *m.params();
        let coulomb = p.friction_coefficient * F_N;
        let z_ss = coulomb / p.tangential_stiffness_n_per_m;
        let mut state = State::new();
        // Push slowly (0.1 mm/s) by a twentieth of the break-away travel.
        let travel = 0.05 * z_ss;
        let v = 1e-4;
        let trace = drive(&m, &mut state, |t| (v * t).min(travel), 1e-3, travel / v);
        let (_, x, f) = *trace.last().expect("steps");
        assert!((x - travel).abs() < 1e-12);
        // Proportional to the displacement (Dahl's curve, 2.5 % below linear at this travel).
        assert!(f < 0.0, "friction opposes the push: {f}");
        assert!(
            (f.abs() / (p.tangential_stiffness_n_per_m * travel) - 1.0).abs() < 0.03,
            "F = {f} N for {travel} m"
        );
        // All along, the force is Dahl's curve of the travel plus the bristle damping.
        for &(_, x, f) in &trace {
            let dahl = coulomb * (1.0 - (-x / z_ss).exp());
            assert!((f.abs() - dahl).abs() < p.bristle_damping_n_s_per_m * v + 1e-6);
        }
        // Held still for 10 s: the force stays, to the last bit, and the bristles do not move.
        let held = state.clone();
        let still = drive(&m, &mut state, |_| travel, 1e-3, 10.0);
        let f_held = p.tangential_stiffness_n_per_m * held.bristles_m()[0].x.abs();
        for &(_, _, f_now) in &still {
            assert!((f_now.abs() - f_held).abs() < 1e-12, "{f_now} vs {f_held}");
        }
        assert_eq!(state, held);
    }

    /// A mass `m_kg` on the table pushed by a constant force `f_ext` along x: returns its
    /// position after each step of `dt_s` (semi-implicit Euler on the mass).
    fn pushed_mass(model: &Model, f_ext: f64, m_kg: f64, dt_s: f64, duration_s: f64) -> Vec<f64> {
        let depth = depth_for(F_N);
        let mut state = State::new();
        let (mut x, mut v) = (0.0, 0.0);
        let steps = (duration_s / dt_s).round() as usize;
        (0..steps)
            .map(|_| {
                x += v * dt_s;
                let out = model.step(
                    &mut state,
                    &table(),
                    &pressed(x, depth),
                    &moving([v, 0.0, 0.0]),
                    dt_s,
                );
                v += (f_ext + out.wrench_base.force_n.x) / m_kg * dt_s;
                x
            })
            .collect()
    }

    #[test]
    fn a_constant_force_below_break_away_is_held_with_no_creep_where_regularised_friction_creeps() {
        // 1 N against the 1.5 N break-away, on a 50 g mass, 0.1 ms steps, 3 s.
        let dt = 1e-4;
        let at = |xs: &[f64], t: f64| xs[(t / dt).round() as usize - 1];
        let xs = pushed_mass(&lugre(|_| {}), 1.0, 0.05, dt, 3.0);
        let creep = at(&xs, 3.0) - at(&xs, 1.0);
        assert!(creep.abs() < 1e-9, "LuGre crept {creep} m in 2 s");
        // At rest the bristles carry the push (where it rests depends on the overshoot: the
        // bristles' hysteresis).
        let depth = depth_for(F_N);
        let mut state = State::new();
        let mut v = 0.0;
        let mut x = 0.0;
        let model = lugre(|_| {});
        let mut f = 0.0;
        for _ in 0..30_000 {
            x += v * dt;
            let out = model.step(
                &mut state,
                &table(),
                &pressed(x, depth),
                &moving([v, 0.0, 0.0]),
                dt,
            );
            f = out.wrench_base.force_n.x;
            v += (1.0 + f) / 0.05 * dt;
        }
        assert!(
            (f + 1.0).abs() < 1e-9 && v.abs() < 1e-9,
            "F {f} N, v {v} m/s"
        );
        // The regularised law holds 1 N only by sliding: about 1 mm/s here.
        let xs = pushed_mass(
            &lugre(|p| p.friction_model = FrictionModel::Regularised),
            1.0,
            0.05,
            dt,
            3.0,
        );
        // mu F_n v / sqrt(v^2 + v_reg^2) = 1 N at v = 0.894 v_reg.
        let v_creep = 1e-3 * (2.0 / 3.0) / (1.0f64 - 4.0 / 9.0).sqrt();
        let creep = at(&xs, 3.0) - at(&xs, 1.0);
        assert!(
            (creep - 2.0 * v_creep).abs() < 0.01 * 2.0 * v_creep,
            "regularised crept {creep} m"
        );
    }

    #[test]
    fn friction_breaks_away_at_mu_fn_and_slides_at_the_coulomb_level() {
        let m = lugre(|_| {});
        let coulomb = m.params().friction_coefficient * F_N;
        let sigma1 = m.params().bristle_damping_n_s_per_m;
        let mut state = State::new();
        // From rest at 10 mm/s for 1 s: 10 mm, 16 break-away travels.
        let v = 0.01;
        let trace = drive(&m, &mut state, |t| v * t, 1e-3, 1.0);
        let peak = trace.iter().map(|t| t.2.abs()).fold(0.0, f64::max);
        assert!(peak <= coulomb + sigma1 * v, "peak {peak}");
        let (_, _, f_end) = *trace.last().expect("steps");
        // Dahl's curve after 16 break-away travels: e^-16 below the Coulomb level.
        assert!(
            (f_end + coulomb).abs() < 1e-6 * coulomb,
            "sliding at {f_end} N, not -{coulomb}"
        );
        // The stateless evaluation is the same steady sliding.
        let out = m.evaluate(
            &table(),
            &pressed(0.0, depth_for(F_N)),
            &moving([v, 0.0, 0.0]),
        );
        assert!((out.wrench_base.force_n.x + coulomb).abs() < 1e-9);
        // With a Stribeck peak (mu_s = 0.5, stiff bristles): a slow push breaks away near
        // mu_s F_n, fast sliding is at mu F_n.
        let m = lugre(|p| {
            p.static_friction_coefficient = Some(0.5);
            p.bristle_damping_n_s_per_m = 0.0;
            p.tangential_stiffness_n_per_m = 1e5;
        });
        let mut state = State::new();
        // 0.1 mm/s (a tenth of the Stribeck velocity) over 8 break-away travels of 25 um.
        let slow = drive(&m, &mut state, |t| 1e-4 * t, 1e-3, 2.0);
        let peak = slow.iter().map(|t| t.2.abs()).fold(0.0, f64::max);
        let f_s = 0.5 * F_N;
        assert!(
            peak > 0.95 * f_s && peak <= f_s * (1.0 + 1e-12),
            "peak {peak}"
        );
        let fast = drive(&m, &mut state, |t| 0.1 * t, 1e-3, 0.1);
        let (_, _, f_end) = *fast.last().expect("steps");
        assert!((f_end + coulomb).abs() < 1e-9, "fast sliding at {f_end} N");
    }

    #[test]
    fn a_sine_displacement_traces_a_hysteresis_loop() {
        let m = lugre(|_| {});
        let coulomb = m.params().friction_coefficient * F_N;
        let z_ss = coulomb / m.params().tangential_stiffness_n_per_m;
        let a = 2.0 * z_ss;
        let w = std::f64::consts::TAU;
        let mut state = State::new();
        let trace = drive(&m, &mut state, |t| a * (w * t).sin(), 1e-3, 2.0);
        // The second cycle: the work done against friction is positive (a loop, not a line),
        // and below that of a Coulomb rectangle 4 mu F_n A.
        let cycle = &trace[999..];
        let work: f64 = cycle
            .windows(2)
            .map(|p| -0.5 * (p[0].2 + p[1].2) * (p[1].1 - p[0].1))
            .sum();
        assert!(
            work > 0.5 * 4.0 * coulomb * a && work < 4.0 * coulomb * a,
            "work {work} J"
        );
        // Through x = 0 the force differs with the direction of motion, by sign.
        let near_zero = |up: bool| {
            cycle
                .windows(2)
                .find(|p| (p[1].1 - p[0].1 > 0.0) == up && p[0].1 * p[1].1 <= 0.0)
                .map(|p| p[1].2)
                .expect("crossing")
        };
        let (f_up, f_down) = (near_zero(true), near_zero(false));
        assert!(
            f_up < -0.5 * coulomb && f_down > 0.5 * coulomb,
            "{f_up} / {f_down}"
        );
        assert!(
            (f_up + f_down).abs() < 0.02 * coulomb,
            "symmetric: {f_up} / {f_down}"
        );
    }

    #[test]
    fn bristles_relax_when_the_plate_leaves_contact_and_slip_at_once_when_the_load_drops() {
        let m = lugre(|_| {});
        let mut state = State::new();
        drive(&m, &mut state, |t| 1e-3 * t, 1e-3, 1.0);
        // Half the normal force: the bristles hold at most half the deflection at once.
        let before = state.max_deflection_m();
        let half = m.step(
            &mut state,
            &table(),
            &pressed(1e-3, depth_for(F_N / 2.0)),
            &moving([0.0; 3]),
            1e-3,
        );
        let z_half = 0.3 * F_N / 2.0 / 2400.0;
        assert!(state.max_deflection_m() <= z_half * (1.0 + 1e-12) && before > z_half);
        assert!(half.wrench_base.force_n.x.abs() <= 0.3 * F_N / 2.0 * (1.0 + 1e-9));
        // Lifted off: relaxed, zero wrench.
        let off = m.step(
            &mut state,
            &table(),
            &pressed(1e-3, -0.01),
            &moving([0.0; 3]),
            1e-3,
        );
        assert!(!off.in_contact && state.is_relaxed());
        // Pressed again at rest: no tangential force.
        let again = m.step(
            &mut state,
            &table(),
            &pressed(1e-3, depth_for(F_N)),
            &moving([0.0; 3]),
            1e-3,
        );
        assert!(again.in_contact && again.wrench_base.force_n.xy().norm() == 0.0);
        // A point that leaves while others stay: a tilted plate keeps only its touching points'
        // bristles.
        drive(&m, &mut state, |t| 1e-3 * t, 1e-3, 0.3);
        let tilted = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 0.0055),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI + 0.2, 0.0, 0.0),
        );
        let out = m.step(&mut state, &table(), &tilted, &moving([0.0; 3]), 1e-3);
        assert_eq!(out.points_in_contact, 1);
        let deflected = state.bristles_m().iter().filter(|z| z.norm() > 0.0).count();
        assert!(deflected <= 1, "{deflected} points keep a deflection");
    }

    #[test]
    fn one_millisecond_and_a_tenth_of_a_millisecond_steps_agree() {
        for sigma0 in [2400.0, 1e5] {
            let m = lugre(|p| p.tangential_stiffness_n_per_m = sigma0);
            let coulomb = m.params().friction_coefficient * F_N;
            // Reversing motion: 1 mm amplitude at 1 Hz, from rest.
            let x = |t: f64| 1e-3 * (std::f64::consts::TAU * t).sin();
            let coarse = drive(&m, &mut State::new(), x, 1e-3, 2.0);
            let fine = drive(&m, &mut State::new(), x, 1e-4, 2.0);
            let worst = coarse
                .iter()
                .enumerate()
                .map(|(k, c)| (c.2 - fine[10 * k + 9].2).abs())
                .fold(0.0, f64::max);
            assert!(
                worst < 0.02 * coulomb,
                "sigma0 {sigma0}: differ by {worst} N"
            );
            // Even 20 ms steps stay bounded (no numerical oscillation beyond the Coulomb level
            // and the bristle damping of one reversal).
            let huge = drive(&m, &mut State::new(), x, 20e-3, 2.0);
            let bound =
                coulomb + m.params().bristle_damping_n_s_per_m * 2.0 * coulomb / sigma0 / 20e-3;
            assert!(huge.iter().all(|t| t.2.abs() <= bound * (1.0 + 1e-9)));
        }
    }

    #[test]
    fn regularised_friction_and_paper_mode_step_as_they_evaluate() {
        let depth = depth_for(F_N);
        for edit in [
            (|p: &mut Params| p.friction_model = FrictionModel::Regularised) as fn(&mut Params),
            |p| p.model = ModelKind::Paper,
        ] {
            let m = lugre(edit);
            let mut state = State::new();
            for v in [0.0, 1e-4, 1e-3, 0.05] {
                let twist = moving([v, -v, 0.0]);
                let a = m.step(&mut state, &table(), &pressed(0.0, depth), &twist, 1e-3);
                let b = m.evaluate(&table(), &pressed(0.0, depth), &twist);
                assert_eq!(a, b);
                assert!(state.is_relaxed());
            }
        }
    }

    #[test]
    fn non_finite_input_gives_an_invalid_output_and_relaxes_the_bristles() {
        let m = lugre(|_| {});
        let mut state = State::new();
        drive(&m, &mut state, |t| 1e-3 * t, 1e-3, 0.3);
        assert!(!state.is_relaxed());
        let depth = depth_for(F_N);
        let out = m.step(
            &mut state,
            &table(),
            &pressed(0.0, depth),
            &moving([f64::NAN, 0.0, 0.0]),
            1e-3,
        );
        assert!(out.invalid_input && out.wrench_base.is_finite() && out.wrench_sensor.is_finite());
        assert!(state.is_relaxed());
        let mut bad_pose = pressed(0.0, depth);
        bad_pose.translation.vector.x = f64::INFINITY;
        assert!(
            m.step(&mut state, &table(), &bad_pose, &moving([0.0; 3]), 1e-3)
                .invalid_input
        );
        // A bad step length counts as no time: the bristles hold, no NaN.
        drive(&m, &mut state, |t| 1e-3 * t, 1e-3, 0.1);
        let held = state.clone();
        for dt in [f64::NAN, -1.0, f64::INFINITY, 0.0] {
            let out = m.step(
                &mut state,
                &table(),
                &pressed(1e-4, depth),
                &moving([1e-3, 0.0, 0.0]),
                dt,
            );
            assert!(out.wrench_base.is_finite() && !out.invalid_input, "dt {dt}");
            assert_eq!(state, held, "dt {dt}");
        }
        // And the next good step is a normal one.
        let out = m.step(
            &mut state,
            &table(),
            &pressed(1e-4, depth),
            &moving([1e-3, 0.0, 0.0]),
            1e-3,
        );
        assert!(out.in_contact && out.wrench_base.force_n.x < 0.0);
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]

        /// However the plate slides, spins, presses and lifts, at whatever step, every
        /// bristle stays within its Stribeck level `mu_s f_n,i / (w_i sigma0)` and the wrench
        /// stays finite.
        #[test]
        fn bristles_stay_within_their_stribeck_level(
            moves in proptest::collection::vec(
                (
                    proptest::array::uniform2(-0.05f64..0.05),
                    -2.0f64..2.0,
                    0.0f64..0.004,
                    proptest::prop_oneof![1e-4f64..2e-3, 2e-3f64..0.05],
                ),
                1..200,
            ),
            mu_s in 0.3f64..0.8,
            sigma0 in 100.0f64..1e6,
        ) {
            let m = lugre(|p| {
                p.static_friction_coefficient = Some(mu_s);
                p.tangential_stiffness_n_per_m = sigma0;
                p.bristle_damping_n_s_per_m = 0.0;
            });
            let k = m.params().stiffness_n_per_m;
            let mut state = State::new();
            let mut x = [0.0, 0.0];
            for (v, spin, depth, dt) in moves {
                x[0] += v[0] * dt;
                x[1] += v[1] * dt;
                let pose = pressed(x[0], depth) * Translation3::new(0.0, x[1], 0.0);
                let twist = Twist {
                    linear_mps: Vector3::new(v[0], v[1], 0.0),
                    angular_radps: Vector3::new(0.0, 0.0, spin),
                };
                let out = m.step(&mut state, &table(), &pose, &twist, dt);
                proptest::prop_assert!(out.wrench_base.is_finite());
                // Flat on a plane, no normal motion: f_n,i / w_i = K d at every point.
                let z_max = mu_s * k * depth / sigma0;
                proptest::prop_assert!(state.max_deflection_m() <= z_max * (1.0 + 1e-12) + 1e-300,
                    "{} > {}", state.max_deflection_m(), z_max);
                // Every bristle lies in the plane's tangent plane.
                proptest::prop_assert!(state.bristles_m().iter().all(|z| z.z == 0.0));
            }
        }
    }
}
