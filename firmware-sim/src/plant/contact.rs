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
//! * Coulomb friction opposing the slip velocity `v_t,i = v_i - (v_i . n_i) n_i`,
//!   regularised viscously: `f_t,i = -mu f_n,i v_t,i / sqrt(|v_t,i|^2 + v_reg^2)`, so its
//!   magnitude `mu f_n,i |v_t| / sqrt(|v_t|^2 + v_reg^2)` is below `mu f_n,i`, grows linearly
//!   through zero slip (no chatter) and is within 0.5 % of `mu f_n,i` at 10 `v_reg`;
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
//! point can touch: no further work). Otherwise the plate and its velocity are transformed once
//! into the surface's own frame and the 17 points are evaluated there, each a few dozen flops
//! and two square roots for plane, sphere and cylinder (a superquadric adds up to five `powf`
//! per point); the sums are rotated back once. Nothing allocates.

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
}

bounds::out_of_range_variant!(Error);

/// Which contact law [`Model`] evaluates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    /// The paper's law (eq. 19-21): force along the approach axis from the centre's depth,
    /// moment `r F_e |z_e x n|` toward alignment. No damping, no friction.
    Paper,
    /// A quadrature of penalty springs over the plate with damping and regularised Coulomb
    /// friction (module docs).
    #[default]
    Physical,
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
    /// Coulomb friction coefficient `mu` (dimensionless), physical mode only. Default 0.3;
    /// bounds [0, 2].
    pub friction_coefficient: f64,
    /// Slip speed `v_reg` (m/s) below which friction fades out linearly (viscous
    /// regularisation of Coulomb friction), physical mode only. Default 0.001; bounds
    /// [1e-6, 1].
    pub friction_regularisation_mps: f64,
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
            friction_regularisation_mps: 1e-3,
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
        check("plate_radius_m", self.plate_radius_m, 1e-3, 0.5)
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
        })
    }

    /// The parameters in use.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// The wrench on the tool at `pose_base` (tool pose in the base frame) moving with
    /// `twist_base` (linear velocity of the tool origin and angular velocity, base frame)
    /// against `surface`.
    ///
    /// Non-finite pose or twist returns [`Output`] with `invalid_input` set and a zero
    /// wrench; it never panics and never returns a NaN wrench.
    pub fn evaluate(
        &self,
        surface: &surface::Surface,
        pose_base: &Isometry3<f64>,
        twist_base: &Twist,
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
            ModelKind::Physical => self.physical(surface, &rot, &origin, twist_base),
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
    fn run<P>(self, penetration_local: P) -> QuadratureSums
    where
        P: Fn(&Vector3<f64>) -> Option<(f64, Vector3<f64>, Vector3<f64>)>,
    {
        let m = self.model;
        let p = &m.params;
        let v_reg2 = p.friction_regularisation_mps * p.friction_regularisation_mps;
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
                continue;
            };
            sums.touching += 1;
            let v = self.v_l + self.w_l.cross(&lever);
            let v_n = v.dot(&n);
            let spring = m.stiffness_w[i] * depth;
            let f_n = (spring - m.damping_w[i] * v_n).max(0.0);
            let v_t = v - n * v_n;
            let f_t = v_t * (-p.friction_coefficient * f_n / (v_t.norm_squared() + v_reg2).sqrt());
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
    }
}
