//! Constraint surfaces: the object the tool touches, as an implicit function (paper eq. 16-18).
//!
//! An object is the set `phi(X) <= 0` of an implicit function placed in the arm's base frame:
//! `phi > 0` outside, `phi < 0` inside, `phi = 0` on the surface (paper eq. 16, with the object
//! parameters theta of the paper being the [`Shape`] fields). The paper's constraint Jacobian
//! (eq. 18) is the row vector `dphi/dX`; [`Surface::gradient`] returns it as a base-frame vector.
//! Along a motion that stays on the surface `gradient . Xdot = 0` (eq. 17).
//!
//! | shape | local geometry | `phi` |
//! |---|---|---|
//! | plane | the half-space `z <= 0`, outward normal local `+z` | exact signed distance |
//! | sphere | centred at the local origin | exact signed distance |
//! | cylinder | axis local `z`, flat caps at `z = +-half_height_m` (a bottle) | exact signed distance, side, caps and rim edge |
//! | superquadric | half-extents `a, b, c` along local `x, y, z`, exponents `e1` (along `z`), `e2` (around `z`) | scaled inside-outside function, see below |
//!
//! ## Superquadric
//!
//! The inside-outside function is
//! `F = (|x/a|^(2/e2) + |y/b|^(2/e2))^(e2/e1) + |z/c|^(2/e1)`, `F < 1` inside. It is
//! rewritten as `G = F^(e1/2)`, which is homogeneous of degree one (`G(lambda X) = lambda G(X)`
//! in local coordinates), and `phi = s (G - 1)` with `s = min(a, b, c)`, so `phi` is in metres
//! and equals the exact signed distance for a sphere (`a = b = c`, `e1 = e2 = 1`). For other
//! superquadrics `phi` has the right sign and zero set but is only distance-like. `e = 1` gives
//! ellipsoid sections, `e -> 0.1` box-like shapes with rounded edges; `1 < e <= 2` pinched shapes
//! (`e = 2` is an octahedron-like solid with sharp creases). Exponents are accepted in
//! [`Shape::EXPONENT_RANGE`]. Evaluation first divides the scaled coordinates by their largest
//! magnitude (homogeneity), so large exponents (up to 20) never overflow.
//!
//! Depth and closest point of a superquadric have no closed form. [`Surface::query`] starts at
//! the radial projection `X / G(X)` (always exactly on the surface) and iterates
//! "foot of the normal line through X, radially re-projected" until the closest point stops
//! moving; it converges when the distance is small against the local radius of curvature
//! (contact penetrations of a few millimetres) and stops at its best estimate otherwise, always
//! returning a point on the surface. [`Surface::query_fast`] and [`Surface::penetration`] (the
//! latter used by the contact model per quadrature point) take
//! the cheaper first-order estimate `depth = (1 - G) / |grad G|` with the normal at the query
//! point, whose error is second order in the depth (tested: within 10 % of the iterated depth
//! for depths up to 2 % of the smallest half-extent, `e1, e2 <= 1`). Pinched shapes (`e > 1`)
//! have sharp creases where the solid is thinner than a few millimetres; near those both
//! estimates are only rough (the point nearest a crease may lie on the far face).
//!
//! ## Cost
//!
//! Plane, sphere and cylinder are a handful of flops and one square root; nothing allocates.
//! The superquadric costs five `powf` per evaluation (fewer when an exponent is 1 or 2).

use nalgebra::{Isometry3, Matrix3, Point3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::util::bounds;

/// Errors in a surface description.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A shape parameter is outside its accepted range.
    #[error(
        "surface parameter `{field}` = {value} is outside [{min}, {max}]; set it to a finite value in that range"
    )]
    OutOfRange {
        /// The offending field, e.g. `shape.radius_m`.
        field: &'static str,
        /// The value given.
        value: f64,
        /// Smallest accepted value.
        min: f64,
        /// Largest accepted value.
        max: f64,
    },
    /// The pose has a NaN or infinite component.
    #[error(
        "surface pose `{field}` = {value} is not finite; give a finite position and orientation"
    )]
    NonFinitePose {
        /// The offending field, e.g. `pose.position_m[2]`.
        field: &'static str,
        /// The value given.
        value: f64,
    },
}

bounds::out_of_range_variant!(Error);

/// The geometry of an object in its own (local) frame.
///
/// Serde form (e.g. TOML): `type = "sphere"`, `radius_m = 0.04`. Unknown fields are rejected.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum Shape {
    /// The half-space `z <= 0` of the local frame; outward normal local `+z` (a table top).
    #[default]
    Plane,
    /// A ball centred at the local origin.
    Sphere {
        /// Radius (m), in [`Shape::SIZE_RANGE_M`].
        radius_m: f64,
    },
    /// A finite cylinder with flat caps, axis along local `z`, centred at the local origin
    /// (a water bottle).
    Cylinder {
        /// Radius (m), in [`Shape::SIZE_RANGE_M`].
        radius_m: f64,
        /// Half the length along the axis (m), in [`Shape::SIZE_RANGE_M`].
        half_height_m: f64,
    },
    /// A superquadric centred at the local origin (rounded boxes, ellipsoids, cushions).
    Superquadric {
        /// Half-extents `[a, b, c]` along local `x, y, z` (m), each in [`Shape::SIZE_RANGE_M`].
        half_extents_m: [f64; 3],
        /// Roundness along `z` (dimensionless), in [`Shape::EXPONENT_RANGE`]; 1 = round,
        /// 0.1 = nearly square.
        e1: f64,
        /// Roundness around `z`, in the `x-y` plane (dimensionless), in
        /// [`Shape::EXPONENT_RANGE`].
        e2: f64,
    },
}

impl Shape {
    /// Accepted range of every size (m): 0.1 mm to 10 m.
    pub const SIZE_RANGE_M: (f64, f64) = (1e-4, 10.0);
    /// Accepted range of the superquadric exponents `e1`, `e2`.
    pub const EXPONENT_RANGE: (f64, f64) = (0.1, 2.0);

    /// Checks every parameter against its range.
    pub fn validate(&self) -> Result<(), Error> {
        let (lo, hi) = Self::SIZE_RANGE_M;
        match *self {
            Shape::Plane => Ok(()),
            Shape::Sphere { radius_m } => check("shape.radius_m", radius_m, lo, hi),
            Shape::Cylinder {
                radius_m,
                half_height_m,
            } => {
                check("shape.radius_m", radius_m, lo, hi)?;
                check("shape.half_height_m", half_height_m, lo, hi)
            }
            Shape::Superquadric {
                half_extents_m,
                e1,
                e2,
            } => {
                const NAMES: [&str; 3] = [
                    "shape.half_extents_m[0]",
                    "shape.half_extents_m[1]",
                    "shape.half_extents_m[2]",
                ];
                for (name, v) in NAMES.iter().zip(half_extents_m) {
                    check(name, v, lo, hi)?;
                }
                let (elo, ehi) = Self::EXPONENT_RANGE;
                check("shape.e1", e1, elo, ehi)?;
                check("shape.e2", e2, elo, ehi)
            }
        }
    }
}

fn check(field: &'static str, value: f64, min: f64, max: f64) -> Result<(), Error> {
    bounds::check(field, value, min, max)
}

/// A pose in configuration files: position and roll-pitch-yaw.
///
/// The rotation is `Rz(yaw) * Ry(pitch) * Rx(roll)` (fixed-axis x-y-z, the URDF `rpy`
/// convention, nalgebra's `from_euler_angles(roll, pitch, yaw)`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PoseConfig {
    /// Position `[x, y, z]` (m) of the local origin in the parent frame; default `[0, 0, 0]`;
    /// finite.
    pub position_m: [f64; 3],
    /// Orientation `[roll, pitch, yaw]` (rad); default `[0, 0, 0]`; finite.
    pub rpy_rad: [f64; 3],
}

impl PoseConfig {
    /// The pose as an isometry, or an error naming a non-finite component.
    pub fn to_isometry(&self) -> Result<Isometry3<f64>, Error> {
        const P: [&str; 3] = [
            "pose.position_m[0]",
            "pose.position_m[1]",
            "pose.position_m[2]",
        ];
        const R: [&str; 3] = ["pose.rpy_rad[0]", "pose.rpy_rad[1]", "pose.rpy_rad[2]"];
        for (name, v) in P
            .iter()
            .zip(self.position_m)
            .chain(R.iter().zip(self.rpy_rad))
        {
            if !v.is_finite() {
                return Err(Error::NonFinitePose {
                    field: name,
                    value: v,
                });
            }
        }
        let [x, y, z] = self.position_m;
        let [r, p, yaw] = self.rpy_rad;
        Ok(Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(r, p, yaw),
        ))
    }

    /// The configuration form of an isometry (roll-pitch-yaw recovered from the rotation).
    pub fn from_isometry(pose: &Isometry3<f64>) -> Self {
        let (r, p, y) = pose.rotation.euler_angles();
        let t = pose.translation.vector;
        PoseConfig {
            position_m: [t.x, t.y, t.z],
            rpy_rad: [r, p, y],
        }
    }
}

/// Serde form of a [`Surface`]: a shape and where it sits in the base frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// The geometry; default a plane.
    pub shape: Shape,
    /// Pose of the shape's local frame in the base frame; default identity.
    pub pose: PoseConfig,
}

/// What a surface knows about one point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Query {
    /// Signed distance from the surface (m): positive outside, negative inside (approximate for
    /// superquadrics, see the module docs).
    pub signed_distance_m: f64,
    /// Penetration depth (m): `-signed_distance_m` inside, 0 outside; never negative.
    pub depth_m: f64,
    /// Outward unit normal at the closest point, base frame.
    pub normal_base: Vector3<f64>,
    /// Closest point on the surface, base frame. Inside,
    /// `point = closest_point_base - depth_m * normal_base`.
    pub closest_point_base: Point3<f64>,
}

/// Precomputed superquadric constants.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Superquadric {
    inv_extent: [f64; 3],
    /// 2 / e2
    p_xy: f64,
    /// e2 / e1
    q_xy: f64,
    /// 2 / e1
    p_z: f64,
    /// e1 / 2
    g_exp: f64,
    /// min(a, b, c): metres per unit of G.
    scale_m: f64,
    /// An upper bound on |grad phi|, so |phi| / lipschitz is a lower bound on the distance.
    lipschitz: f64,
    /// Half-extent along z, for the degenerate query at the centre.
    c_m: f64,
}

/// `x^k` for `x >= 0`, cheap when `k` is 1, 2 or 1/2 (ellipsoids need no `powf`).
#[inline]
fn pow_nonneg(x: f64, k: f64) -> f64 {
    if k == 1.0 {
        x
    } else if k == 2.0 {
        x * x
    } else if k == 0.5 {
        x.sqrt()
    } else {
        x.powf(k)
    }
}

impl Superquadric {
    fn new(half_extents_m: [f64; 3], e1: f64, e2: f64) -> Self {
        let [a, b, c] = half_extents_m;
        let scale_m = a.min(b).min(c);
        // Both stages of the nested norm are p-norms with p = 2/e >= 1. For p >= 2 a p-norm is
        // 1-Lipschitz in the Euclidean norm; for 1 <= p < 2 a two-argument p-norm is at most
        // sqrt(2)-Lipschitz, so the nested function is at most 2-Lipschitz (scaled coordinates).
        let lipschitz = if e1 > 1.0 || e2 > 1.0 { 2.0 } else { 1.0 };
        Superquadric {
            inv_extent: [1.0 / a, 1.0 / b, 1.0 / c],
            p_xy: 2.0 / e2,
            q_xy: e2 / e1,
            p_z: 2.0 / e1,
            g_exp: e1 / 2.0,
            scale_m,
            lipschitz,
            c_m: c,
        }
    }

    /// `G` at a local point (homogeneous of degree one). NaN for non-finite input.
    #[inline]
    fn g(&self, p: &Vector3<f64>) -> f64 {
        self.g_grad_impl(p, false).0
    }

    /// `G` and `dG/dp` (local frame, 1/m). At the centre the gradient is returned as zero.
    #[inline]
    fn g_grad(&self, p: &Vector3<f64>) -> (f64, Vector3<f64>) {
        self.g_grad_impl(p, true)
    }

    #[inline]
    fn g_grad_impl(&self, p: &Vector3<f64>, want_grad: bool) -> (f64, Vector3<f64>) {
        let y = [
            p.x * self.inv_extent[0],
            p.y * self.inv_extent[1],
            p.z * self.inv_extent[2],
        ];
        if !(y[0].is_finite() && y[1].is_finite() && y[2].is_finite()) {
            return (f64::NAN, Vector3::repeat(f64::NAN));
        }
        let u = [y[0].abs(), y[1].abs(), y[2].abs()];
        let m = u[0].max(u[1]).max(u[2]);
        if m == 0.0 {
            return (0.0, Vector3::zeros());
        }
        // Normalised scaled coordinates in [0, 1], the largest exactly 1, so every power below
        // stays in [0, 3] and nothing overflows however large the exponents.
        let a = u[0] / m;
        let b = u[1] / m;
        let c = u[2] / m;
        let ap = pow_nonneg(a, self.p_xy);
        let bp = pow_nonneg(b, self.p_xy);
        let big_a = ap + bp;
        let aq = if big_a > 0.0 {
            pow_nonneg(big_a, self.q_xy)
        } else {
            0.0
        };
        let cp = pow_nonneg(c, self.p_z);
        let f = aq + cp; // >= 1 since one normalised coordinate is 1
        let gn = pow_nonneg(f, self.g_exp);
        let g = m * gn;
        if !want_grad {
            return (g, Vector3::zeros());
        }
        // dG/dy_x = F^(e1/2-1) A^(e2/e1-1) a^(2/e2-1) sgn(x), evaluated at the normalised point
        // (the gradient is homogeneous of degree zero), written with ratios to save powf.
        let gf = gn / f;
        let gxy = if big_a > 0.0 { gf * aq / big_a } else { 0.0 };
        let dx = if a > 0.0 { gxy * ap / a } else { 0.0 };
        let dy = if b > 0.0 { gxy * bp / b } else { 0.0 };
        let dz = if c > 0.0 { gf * cp / c } else { 0.0 };
        let grad = Vector3::new(
            dx.copysign(y[0]) * self.inv_extent[0],
            dy.copysign(y[1]) * self.inv_extent[1],
            dz.copysign(y[2]) * self.inv_extent[2],
        );
        (g, grad)
    }

    /// Radial projection onto the surface; the local `+z` pole for the centre.
    #[inline]
    fn radial(&self, p: &Vector3<f64>, g: f64) -> Vector3<f64> {
        if g > 0.0 {
            p / g
        } else {
            Vector3::new(0.0, 0.0, self.c_m)
        }
    }

    /// First-order estimate `(signed distance, outward unit normal, closest point)`, local:
    /// one Newton step along the gradient at `p`. Exact for a sphere; the sign always agrees
    /// with `G - 1`.
    #[inline]
    fn first_order(&self, p: &Vector3<f64>) -> (f64, Vector3<f64>, Vector3<f64>) {
        let (g, grad) = self.g_grad(p);
        let gn = grad.norm();
        if gn > 0.0 {
            let signed = (g - 1.0) / gn;
            let n = grad / gn;
            (signed, n, p - n * signed)
        } else if g.is_nan() {
            let nan = Vector3::repeat(f64::NAN);
            (f64::NAN, nan, nan)
        } else {
            // The centre: the +z pole is a nearest-enough surface point.
            (-self.c_m, Vector3::z(), Vector3::new(0.0, 0.0, self.c_m))
        }
    }

    /// Closest point by the iteration described in the module docs, returning
    /// `(signed distance, outward unit normal, closest point)` in local coordinates.
    fn closest(&self, p: &Vector3<f64>) -> (f64, Vector3<f64>, Vector3<f64>) {
        const MAX_ITERS: usize = 24;
        let g0 = self.g(p);
        if g0.is_nan() {
            let nan = Vector3::repeat(f64::NAN);
            return (f64::NAN, nan, nan);
        }
        let mut c = self.radial(p, g0);
        let (_, grad) = self.g_grad(&c);
        let mut n = unit_or_z(&grad);
        let mut residual = tangential(&(p - c), &n).norm();
        let tol = 1e-13 * self.scale_m;
        for _ in 0..MAX_ITERS {
            if residual <= tol {
                break;
            }
            // Foot of the normal line through p nearest to c, pulled back onto the surface.
            let q = p + n * (c - p).dot(&n);
            let gq = self.g(&q);
            if gq.is_nan() || gq <= 0.0 {
                break;
            }
            let c_new = q / gq;
            let (_, grad_new) = self.g_grad(&c_new);
            let n_new = unit_or_z(&grad_new);
            let r_new = tangential(&(p - c_new), &n_new).norm();
            if r_new.is_nan() || r_new >= residual {
                break; // not converging here: keep the best point found
            }
            c = c_new;
            n = n_new;
            residual = r_new;
        }
        let dist = (p - c).dot(&n).abs();
        let signed = if g0 < 1.0 { -dist } else { dist };
        (signed, n, c)
    }
}

#[inline]
fn unit_or_z(v: &Vector3<f64>) -> Vector3<f64> {
    let n2 = v.norm_squared();
    if n2 > 0.0 && n2.is_finite() {
        v / n2.sqrt()
    } else if n2.is_nan() {
        Vector3::repeat(f64::NAN)
    } else {
        Vector3::z()
    }
}

#[inline]
fn tangential(v: &Vector3<f64>, n: &Vector3<f64>) -> Vector3<f64> {
    v - n * v.dot(n)
}

/// Exact signed distance of a capped cylinder: `(phi, outward normal, closest point)`, local.
#[inline]
fn cylinder_sdf(p: &Vector3<f64>, radius: f64, half_h: f64) -> (f64, Vector3<f64>, Vector3<f64>) {
    let rho = (p.x * p.x + p.y * p.y).sqrt();
    let (rx, ry) = if rho > 0.0 {
        (p.x / rho, p.y / rho)
    } else {
        (1.0, 0.0)
    };
    let sz = if p.z >= 0.0 { 1.0 } else { -1.0 };
    let dr = rho - radius;
    let dz = p.z.abs() - half_h;
    let side = Vector3::new(rx, ry, 0.0);
    let cap = Vector3::new(0.0, 0.0, sz);
    if dr > 0.0 && dz > 0.0 {
        // Beyond the rim edge: distance to the edge circle.
        let d = (dr * dr + dz * dz).sqrt();
        let n = Vector3::new(dr * rx / d, dr * ry / d, dz * sz / d);
        (d, n, Vector3::new(radius * rx, radius * ry, sz * half_h))
    } else if dr > dz {
        // Nearest feature is the side (outside beside it, or inside nearer to it than a cap).
        (dr, side, Vector3::new(radius * rx, radius * ry, p.z))
    } else {
        (dz, cap, Vector3::new(p.x, p.y, sz * half_h))
    }
}

/// Exact signed distance of the plane `z = 0`: `(phi, outward normal, closest point)`, local.
#[inline(always)]
fn plane_sdf(p: &Vector3<f64>) -> (f64, Vector3<f64>, Vector3<f64>) {
    (p.z, Vector3::z(), Vector3::new(p.x, p.y, 0.0))
}

/// Exact signed distance of a sphere about the origin, local.
#[inline(always)]
fn sphere_sdf(p: &Vector3<f64>, radius_m: f64) -> (f64, Vector3<f64>, Vector3<f64>) {
    let n = unit_or_z(p);
    (p.norm() - radius_m, n, n * radius_m)
}

/// `(depth, normal, closest point)` for a point strictly inside (`phi < 0`), `None` otherwise
/// (including NaN).
#[inline(always)]
fn inside(
    (signed, n, c): (f64, Vector3<f64>, Vector3<f64>),
) -> Option<(f64, Vector3<f64>, Vector3<f64>)> {
    if signed < 0.0 {
        Some((-signed, n, c))
    } else {
        None
    }
}

/// A computation over points in a surface's local frame that needs the shape's penetration
/// test, `p -> Option<(depth, outward normal, closest point)>` (see
/// [`Surface::with_local_penetration`]).
pub(crate) trait LocalPenetrationQuery {
    /// What the query returns.
    type Output;
    /// Runs the query with the shape's penetration test.
    fn run<P>(self, penetration_local: P) -> Self::Output
    where
        P: Fn(&Vector3<f64>) -> Option<(f64, Vector3<f64>, Vector3<f64>)>;
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Kernel {
    Plane,
    Sphere { radius_m: f64 },
    Cylinder { radius_m: f64, half_height_m: f64 },
    Superquadric(Superquadric),
}

/// An object surface placed in the arm's base frame.
///
/// Built by [`Surface::new`] (validated), or deserialised from a [`Config`]. All queries
/// take and return base-frame quantities and allocate nothing. Non-finite points give NaN
/// results, never a panic.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "Config", into = "Config")]
pub struct Surface {
    shape: Shape,
    pose_base: Isometry3<f64>,
    /// Local-to-base rotation as a matrix (cheaper to apply than the quaternion).
    rot: Matrix3<f64>,
    origin: Vector3<f64>,
    kernel: Kernel,
}

impl TryFrom<Config> for Surface {
    type Error = Error;
    fn try_from(cfg: Config) -> Result<Self, Error> {
        Surface::from_config(&cfg)
    }
}

impl From<Surface> for Config {
    fn from(s: Surface) -> Self {
        s.config()
    }
}

impl Surface {
    /// A validated surface with the given shape and pose of its local frame in the base frame.
    pub fn new(shape: Shape, pose_base: Isometry3<f64>) -> Result<Self, Error> {
        shape.validate()?;
        let t = pose_base.translation.vector;
        let q = pose_base.rotation.coords;
        for (name, v) in [
            "pose.position_m[0]",
            "pose.position_m[1]",
            "pose.position_m[2]",
        ]
        .into_iter()
        .zip(t.iter())
        .chain(["pose.rotation"; 4].into_iter().zip(q.iter()))
        {
            if !v.is_finite() {
                return Err(Error::NonFinitePose {
                    field: name,
                    value: *v,
                });
            }
        }
        let kernel = match shape {
            Shape::Plane => Kernel::Plane,
            Shape::Sphere { radius_m } => Kernel::Sphere { radius_m },
            Shape::Cylinder {
                radius_m,
                half_height_m,
            } => Kernel::Cylinder {
                radius_m,
                half_height_m,
            },
            Shape::Superquadric {
                half_extents_m,
                e1,
                e2,
            } => Kernel::Superquadric(Superquadric::new(half_extents_m, e1, e2)),
        };
        Ok(Surface {
            shape,
            pose_base,
            rot: pose_base.rotation.to_rotation_matrix().into_inner(),
            origin: t,
            kernel,
        })
    }

    /// A validated surface from its configuration form.
    pub fn from_config(cfg: &Config) -> Result<Self, Error> {
        Surface::new(cfg.shape, cfg.pose.to_isometry()?)
    }

    /// The configuration form of this surface.
    pub fn config(&self) -> Config {
        Config {
            shape: self.shape,
            pose: PoseConfig::from_isometry(&self.pose_base),
        }
    }

    /// The shape in its local frame.
    pub fn shape(&self) -> &Shape {
        &self.shape
    }

    /// Pose of the local frame in the base frame.
    pub fn pose_base(&self) -> &Isometry3<f64> {
        &self.pose_base
    }

    #[inline]
    fn to_local(&self, p: &Point3<f64>) -> Vector3<f64> {
        self.rot.tr_mul(&(p.coords - self.origin))
    }

    #[inline]
    fn to_base_point(&self, c: &Vector3<f64>) -> Point3<f64> {
        Point3::from(self.rot * c + self.origin)
    }

    /// The implicit function `phi` (m for plane, sphere and cylinder, where it is the exact
    /// signed distance; distance-like for a superquadric): `> 0` outside, `< 0` inside
    /// (paper eq. 16).
    #[inline]
    pub fn phi(&self, point_base: &Point3<f64>) -> f64 {
        let p = self.to_local(point_base);
        match self.kernel {
            Kernel::Plane => p.z,
            Kernel::Sphere { radius_m } => p.norm() - radius_m,
            Kernel::Cylinder {
                radius_m,
                half_height_m,
            } => cylinder_sdf(&p, radius_m, half_height_m).0,
            Kernel::Superquadric(sq) => sq.scale_m * (sq.g(&p) - 1.0),
        }
    }

    /// The constraint Jacobian `dphi/dX` (paper eq. 18) as a base-frame vector.
    ///
    /// Unit length for plane, sphere and cylinder. Where `phi` has a kink the gradient of one
    /// side is returned: the sphere's centre and the cylinder's axis (local `+z` / local `+x`
    /// radial direction), the cylinder's inner ridge where side and cap are equally near (the
    /// cap), and the superquadric's centre (zero).
    #[inline]
    pub fn gradient(&self, point_base: &Point3<f64>) -> Vector3<f64> {
        let p = self.to_local(point_base);
        let g = match self.kernel {
            Kernel::Plane => Vector3::z(),
            Kernel::Sphere { .. } => unit_or_z(&p),
            Kernel::Cylinder {
                radius_m,
                half_height_m,
            } => cylinder_sdf(&p, radius_m, half_height_m).1,
            Kernel::Superquadric(sq) => sq.g_grad(&p).1 * sq.scale_m,
        };
        self.rot * g
    }

    /// Signed distance, depth, normal and closest point for a base-frame point.
    ///
    /// Exact for plane, sphere and cylinder; the iterative projection of the module docs for a
    /// superquadric.
    pub fn query(&self, point_base: &Point3<f64>) -> Query {
        let p = self.to_local(point_base);
        let (signed, n, c) = match self.kernel {
            Kernel::Superquadric(sq) => sq.closest(&p),
            _ => self.sdf_local(&p),
        };
        self.finish(signed, &n, &c)
    }

    /// Like [`Surface::query`], but cheap for every shape: identical to `query` for plane,
    /// sphere and cylinder; for a superquadric the first-order estimate of the module docs
    /// (signed distance `(G - 1) / |grad G|`, normal taken at the point itself, closest point
    /// `point - signed distance * normal`: one evaluation), accurate near the surface. The
    /// estimated closest point is only approximately on the surface.
    #[inline]
    pub fn query_fast(&self, point_base: &Point3<f64>) -> Query {
        let p = self.to_local(point_base);
        let (signed, n, c) = match self.kernel {
            Kernel::Superquadric(sq) => sq.first_order(&p),
            _ => self.sdf_local(&p),
        };
        self.finish(signed, &n, &c)
    }

    /// [`Surface::query_fast`] for a point strictly inside (`phi < 0`), `None` otherwise
    /// (including NaN). This is what the contact model calls per quadrature point.
    #[inline]
    pub fn penetration(&self, point_base: &Point3<f64>) -> Option<Query> {
        let p = self.to_local(point_base);
        let (signed, n, c) = match self.kernel {
            Kernel::Superquadric(sq) => sq.first_order(&p),
            _ => self.sdf_local(&p),
        };
        if signed.is_nan() || signed >= 0.0 {
            return None;
        }
        Some(self.finish(signed, &n, &c))
    }

    /// Local-to-base rotation matrix of the shape frame (crate-internal fast path).
    #[inline]
    pub(crate) fn rotation_matrix(&self) -> &Matrix3<f64> {
        &self.rot
    }

    /// Origin of the shape frame in the base frame (crate-internal fast path).
    #[inline]
    pub(crate) fn origin_base(&self) -> &Vector3<f64> {
        &self.origin
    }

    /// Runs `query` with this shape's penetration test for points already in the shape's
    /// local frame, `p -> Some((depth, outward normal, closest point))` when `p` is strictly
    /// inside (as [`Surface::penetration`], local coordinates), as a concrete closure: the
    /// contact model transforms the plate once instead of every quadrature point, the shape
    /// is dispatched once instead of at every point, and the query's loop is compiled (and
    /// inlined) for each shape.
    #[inline]
    pub(crate) fn with_local_penetration<Q: LocalPenetrationQuery>(&self, query: Q) -> Q::Output {
        match self.kernel {
            Kernel::Plane => query.run(|p| inside(plane_sdf(p))),
            Kernel::Sphere { radius_m } => query.run(move |p| inside(sphere_sdf(p, radius_m))),
            Kernel::Cylinder {
                radius_m,
                half_height_m,
            } => query.run(move |p| inside(cylinder_sdf(p, radius_m, half_height_m))),
            Kernel::Superquadric(sq) => query.run(move |p| inside(sq.first_order(p))),
        }
    }

    /// A lower bound on the distance from a point to the surface when it is outside
    /// (positive), negative inside. Equal to `phi` for plane, sphere and cylinder; `phi`
    /// divided by a Lipschitz bound of `phi` (1 or 2) for a superquadric. Used for the
    /// contact model's early-out.
    #[inline]
    pub fn clearance_lower_bound_m(&self, point_base: &Point3<f64>) -> f64 {
        let phi = self.phi(point_base);
        match self.kernel {
            Kernel::Superquadric(sq) => phi / sq.lipschitz,
            _ => phi,
        }
    }

    #[inline]
    fn sdf_local(&self, p: &Vector3<f64>) -> (f64, Vector3<f64>, Vector3<f64>) {
        match self.kernel {
            Kernel::Plane => plane_sdf(p),
            Kernel::Sphere { radius_m } => sphere_sdf(p, radius_m),
            Kernel::Cylinder {
                radius_m,
                half_height_m,
            } => cylinder_sdf(p, radius_m, half_height_m),
            // Not reached: superquadrics are handled by the callers.
            Kernel::Superquadric(sq) => sq.closest(p),
        }
    }

    #[inline]
    fn finish(&self, signed: f64, n_local: &Vector3<f64>, c_local: &Vector3<f64>) -> Query {
        Query {
            signed_distance_m: signed,
            depth_m: if signed < 0.0 { -signed } else { 0.0 },
            normal_base: self.rot * n_local,
            closest_point_base: self.to_base_point(c_local),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at_origin(shape: Shape) -> Surface {
        Surface::new(shape, Isometry3::identity()).expect("valid shape")
    }

    #[test]
    fn invalid_shape_parameters_are_rejected_with_the_field_name() {
        let cases: &[(Shape, &str)] = &[
            (Shape::Sphere { radius_m: 0.0 }, "shape.radius_m"),
            (Shape::Sphere { radius_m: -1.0 }, "shape.radius_m"),
            (Shape::Sphere { radius_m: f64::NAN }, "shape.radius_m"),
            (Shape::Sphere { radius_m: 11.0 }, "shape.radius_m"),
            (
                Shape::Cylinder {
                    radius_m: 0.03,
                    half_height_m: 0.0,
                },
                "shape.half_height_m",
            ),
            (
                Shape::Cylinder {
                    radius_m: f64::INFINITY,
                    half_height_m: 0.1,
                },
                "shape.radius_m",
            ),
            (
                Shape::Superquadric {
                    half_extents_m: [0.1, -0.1, 0.1],
                    e1: 1.0,
                    e2: 1.0,
                },
                "shape.half_extents_m[1]",
            ),
            (
                Shape::Superquadric {
                    half_extents_m: [0.1, 0.1, 0.1],
                    e1: 0.05,
                    e2: 1.0,
                },
                "shape.e1",
            ),
            (
                Shape::Superquadric {
                    half_extents_m: [0.1, 0.1, 0.1],
                    e1: 1.0,
                    e2: 2.5,
                },
                "shape.e2",
            ),
        ];
        for (shape, field) in cases {
            match Surface::new(*shape, Isometry3::identity()) {
                Err(Error::OutOfRange { field: f, .. }) => {
                    assert_eq!(f, *field, "{shape:?}")
                }
                other => panic!("{shape:?} gave {other:?}"),
            }
        }
        let bad_pose = PoseConfig {
            position_m: [0.0, f64::NAN, 0.0],
            rpy_rad: [0.0; 3],
        };
        assert!(matches!(
            bad_pose.to_isometry(),
            Err(Error::NonFinitePose {
                field: "pose.position_m[1]",
                ..
            })
        ));
    }

    #[test]
    fn sphere_shaped_superquadric_matches_the_sphere() {
        let sphere = at_origin(Shape::Sphere { radius_m: 0.05 });
        let sq = at_origin(Shape::Superquadric {
            half_extents_m: [0.05; 3],
            e1: 1.0,
            e2: 1.0,
        });
        for p in [
            Point3::new(0.01, 0.02, 0.03),
            Point3::new(0.2, -0.1, 0.05),
            Point3::new(0.0, 0.0, 0.049),
        ] {
            assert!((sphere.phi(&p) - sq.phi(&p)).abs() < 1e-12);
            assert!((sphere.gradient(&p) - sq.gradient(&p)).norm() < 1e-12);
            let (a, b) = (sphere.query(&p), sq.query(&p));
            assert!((a.depth_m - b.depth_m).abs() < 1e-12);
            assert!((a.closest_point_base - b.closest_point_base).norm() < 1e-12);
        }
    }

    #[test]
    fn cylinder_distances_on_side_cap_and_edge() {
        let cyl = at_origin(Shape::Cylinder {
            radius_m: 0.03,
            half_height_m: 0.1,
        });
        // Beside the side.
        assert!((cyl.phi(&Point3::new(0.05, 0.0, 0.0)) - 0.02).abs() < 1e-15);
        // Above the cap.
        assert!((cyl.phi(&Point3::new(0.0, 0.01, 0.13)) - 0.03).abs() < 1e-15);
        // Beyond the rim edge: 3-4-5 triangle.
        let q = cyl.query(&Point3::new(0.06, 0.0, 0.14));
        assert!((q.signed_distance_m - 0.05).abs() < 1e-15);
        assert!((q.normal_base - Vector3::new(0.6, 0.0, 0.8)).norm() < 1e-12);
        // Inside, nearer the cap than the side.
        let q = cyl.query(&Point3::new(0.0, 0.0, 0.095));
        assert!((q.depth_m - 0.005).abs() < 1e-15);
        assert_eq!(q.normal_base, Vector3::z());
        // Inside, nearer the side.
        let q = cyl.query(&Point3::new(0.0, -0.025, -0.05));
        assert!((q.depth_m - 0.005).abs() < 1e-15);
        assert!((q.normal_base + Vector3::y()).norm() < 1e-15);
    }

    #[test]
    fn boxy_superquadric_is_nearly_a_box() {
        let sq = at_origin(Shape::Superquadric {
            half_extents_m: [0.1, 0.05, 0.02],
            e1: 0.1,
            e2: 0.1,
        });
        // Face centres are on the surface; a point near a corner of the box is inside.
        for p in [
            Point3::new(0.1, 0.0, 0.0),
            Point3::new(0.0, 0.05, 0.0),
            Point3::new(0.0, 0.0, -0.02),
        ] {
            assert!(sq.phi(&p).abs() < 1e-12, "{p:?}");
        }
        assert!(sq.phi(&Point3::new(0.09, 0.045, 0.018)) < 0.0);
        assert!(sq.phi(&Point3::new(0.11, 0.0, 0.0)) > 0.0);
        // Large coordinates do not overflow despite the exponent 20.
        let far = sq.phi(&Point3::new(1e6, 1e6, 1e6));
        assert!(far.is_finite() && far > 0.0);
    }

    #[test]
    fn non_finite_points_give_nan_not_a_panic() {
        for shape in [
            Shape::Plane,
            Shape::Sphere { radius_m: 0.1 },
            Shape::Cylinder {
                radius_m: 0.1,
                half_height_m: 0.1,
            },
            Shape::Superquadric {
                half_extents_m: [0.1; 3],
                e1: 0.5,
                e2: 0.5,
            },
        ] {
            let s = at_origin(shape);
            let p = Point3::new(f64::NAN, 0.0, 0.0);
            assert!(s.phi(&p).is_nan());
            let q = s.query(&p);
            assert!(q.depth_m.is_nan() || q.depth_m == 0.0);
            assert!(s.penetration(&p).is_none());
        }
    }

    #[test]
    fn config_round_trips_through_toml() {
        let text = r#"
            shape = { type = "cylinder", radius_m = 0.033, half_height_m = 0.1 }
            pose = { position_m = [0.4, 0.0, 0.1], rpy_rad = [0.0, 0.0, 0.5] }
        "#;
        let s: Surface = toml::from_str(text).expect("valid surface");
        assert_eq!(
            *s.shape(),
            Shape::Cylinder {
                radius_m: 0.033,
                half_height_m: 0.1
            }
        );
        let back: Surface =
            toml::from_str(&toml::to_string(&s).expect("serialise")).expect("parse");
        assert!(
            (back.pose_base().translation.vector - s.pose_base().translation.vector).norm() < 1e-15
        );
        assert!(back.pose_base().rotation.angle_to(&s.pose_base().rotation) < 1e-12);

        for bad in [
            r#"shape = { type = "sphere", radius_m = 0.1, colour = "red" }"#,
            r#"shape = { type = "torus", radius_m = 0.1 }"#,
            r#"shape = { type = "sphere", radius_m = -0.1 }"#,
            r#"shape = { type = "plane" }
               pose = { position_m = [0, 0, 0], rpy_deg = [0, 0, 0] }"#,
        ] {
            assert!(toml::from_str::<Surface>(bad).is_err(), "{bad}");
        }
    }
}
