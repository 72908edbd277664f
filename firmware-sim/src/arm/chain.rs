//! A serial chain of six revolute joints, loaded from a URDF, with a fast combined forward
//! kinematics and geometric Jacobian.
//!
//! # The Kinova Mico frames
//!
//! The bundled model ([`MICO_URDF`], loaded by [`Chain::mico`]) is the Kinova Mico 6-DOF arm with
//! the non-spherical 60 degree wrist (model m1n6s300), reduced to its kinematics.
//!
//! - **Base frame** (`base`, identical to `root`): origin on the mounting surface at the centre of
//!   the base, z up along the first joint axis. Every pose and twist in this crate is expressed in
//!   this frame unless its name says otherwise.
//! - **Tool frame** (`end_effector`): 0.16 m beyond the wrist along the last joint axis. Its +z is
//!   the approach direction, pointing out of the tool face toward the object; the force-torque
//!   sensor frame coincides with it.
//! - **Joint angles**: the URDF joint value is the angle the Kinova API reports, converted from
//!   degrees to radians, with no offset and the same sign. Joints 1, 4, 5, 6 turn endlessly;
//!   joint 2 (shoulder) is limited to 50..310 deg and joint 3 (elbow) to 35..325 deg, so the
//!   arm's "straight up" pose is `q = [180, 180, 180, 0, 0, 0]` deg, which puts the tool origin
//!   at about (0, -0.067, 0.977) m.
//! - **Joint speeds**: at most 36 deg/s for the three large actuators (joints 1-3) and 48 deg/s
//!   for the three small ones (joints 4-6).
//!
//! The same arm is also described by Kinova's Denavit-Hartenberg table (the one its firmware
//! uses). That table rounds two link lengths differently (0.1233 m and 0.0070 m where the URDF
//! has 0.1231 m and 0.0086 m), so the two models agree to a few tenths of a millimetre, and its
//! last frame has the same orientation as the URDF `end_effector` frame: no constant frame
//! offset is needed between them. The integration tests check both facts.
//!
//! # How the chain is evaluated
//!
//! Loading walks the URDF from the tip link up to the base link, folds every fixed joint into
//! the transform of the next movable joint, and turns every joint axis into the local z axis by a
//! constant change of frame. A query then costs six `sin_cos` (an inlined polynomial, not the
//! library call), six 3x3 products for the fixed transforms and six cheap rotations about z; the
//! geometric Jacobian falls out of the same pass (paper eq. 1, `J(q) q_dot = x_dot`): column i is `[z_i x (p_tool - p_i); z_i]`, where `z_i`
//! is joint i's axis and `p_i` a point on it, both in the base frame. Nothing is allocated.
//!
//! # Inverse kinematics
//!
//! [`Chain::inverse_kinematics`] finds joint angles for a tool pose, for scenario start poses and
//! other set-up work (not per tick). It is a damped Newton (Levenberg-Marquardt) iteration on the
//! 6-D pose error, started from a seed configuration; see that method for the details and
//! [`IkOptions`] for the tolerances.

use nalgebra::{
    Isometry3, Matrix3, Matrix6, Rotation3, Translation3, Unit, UnitQuaternion, Vector3, Vector6,
};
use serde::{Deserialize, Serialize};

use crate::arm::kinematics;
use crate::arm::kinematics::Kinematics;

/// The Kinova Mico 6-DOF (m1n6s300) kinematic model, as URDF text (this crate's `urdf/mico.urdf`; `hil/urdf/mico.urdf` links to it).
pub const MICO_URDF: &str = include_str!("../../urdf/mico.urdf");

/// Name of the Mico base link in [`MICO_URDF`]: the base frame, z up.
pub const MICO_BASE_LINK: &str = "base";

/// Name of the Mico tool link in [`MICO_URDF`]: the tool frame, +z is the approach direction.
pub const MICO_TIP_LINK: &str = "end_effector";

/// A well-conditioned start configuration of the Mico (rad, Kinova API angles; in degrees about
/// `[262.3, 220.4, 130.1, 324.9, 109.1, 317.2]`): the tool points straight down (tool +z = base
/// -z) 0.40 m in front of the base (along base -y, the side the arm faces in Kinova's home pose)
/// at a height of 0.25 m, with tool x along base +x and tool y along base -y.
///
/// Forward kinematics puts the tool origin at (0.000, -0.400, 0.250) m, exact to well below a
/// micrometre. The elbow is bent 50 deg away from straight. The 60 degree wrist has two
/// singularities on joint 5: near 0 the axes of joints 4 and 6 line up, and near 180 deg the wrist
/// is folded as far as it goes (the tool axis at its largest angle, 120 deg, to the forearm) and
/// cannot tilt the tool further; joint 5 here is 109 deg from the first and 71 deg from the second.
/// The smallest singular value of the geometric Jacobian (rows in m/s and rad/s) is about 0.067
/// and its condition number about 26 (the other three inverse-kinematics solutions of this pose
/// are conditioned the same; closer to the base and lower, e.g. 0.35 m out at 0.20 m, it improves
/// to about 0.096). Joints 2 and 3 are at least 89 deg inside their limits. Increasing joint 1
/// turns the whole pose clockwise about the base z axis, seen from above (the joint 1 axis points
/// down).
///
/// Tilt envelope (tool frame, `target = ready * Rx(rx) * Ry(ry)`): `ry` reaches +-30 deg and `rx`
/// reaches -30 deg (tool axis swinging away from the base), but positive `rx` (tool axis swinging
/// back under the arm, toward the base) folds the wrist: near +12 deg joint 5 reaches 180 deg and
/// beyond about +13 deg the orientation is out of the Mico's reach on all four solution branches.
/// With the tool origin also moved by up to 1 cm along each base axis, `rx` in -30..+8 deg and
/// `ry` in -30..+30 deg are all reachable from this configuration by
/// [`Chain::inverse_kinematics`] (the tests check it).
pub const MICO_READY_Q: [f64; 6] = [
    4.577940567545581,
    3.8468168302647947,
    2.2711548728508304,
    5.671133627808488,
    1.9037605183661697,
    5.536685214969381,
];

/// Position and velocity limits of one joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimit {
    /// Lower position limit (rad); `None` for a continuous joint.
    pub lower_rad: Option<f64>,
    /// Upper position limit (rad); `None` for a continuous joint.
    pub upper_rad: Option<f64>,
    /// Largest joint speed in either direction (rad/s, > 0).
    pub velocity_radps: f64,
    /// Largest joint torque in either direction (N m, >= 0; as declared in the URDF).
    pub effort_nm: f64,
}

impl JointLimit {
    /// True for a joint without position limits.
    pub fn is_continuous(&self) -> bool {
        self.lower_rad.is_none() && self.upper_rad.is_none()
    }

    /// True when `q_rad` is a finite position inside the limits (any finite position for a
    /// continuous joint).
    pub fn contains(&self, q_rad: f64) -> bool {
        q_rad.is_finite()
            && self.lower_rad.is_none_or(|lo| q_rad >= lo)
            && self.upper_rad.is_none_or(|hi| q_rad <= hi)
    }
}

/// Why a URDF could not be turned into a [`Chain`], or why inverse kinematics found no answer.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The text is not a URDF urdf-rs can read.
    #[error(
        "could not parse the URDF: {message}; check that it is well-formed XML with a <robot> \
         root and <link>/<joint> elements"
    )]
    Parse {
        /// What the URDF reader reported.
        message: String,
    },
    /// The base or tip link named by the caller is not in the URDF.
    #[error(
        "the {role} link '{link}' is not in the URDF; check the link name (known links: {known})"
    )]
    MissingLink {
        /// `"base"` or `"tip"`.
        role: &'static str,
        /// The link that was asked for.
        link: String,
        /// The link names the URDF does declare, comma separated.
        known: String,
    },
    /// Walking from the tip toward the base reached a link without a parent joint.
    #[error(
        "no joint has '{link}' as its child, so the tip '{tip}' is not below the base '{base}'; \
         check the base and tip names or add the missing joint"
    )]
    NoPath {
        /// The base link asked for.
        base: String,
        /// The tip link asked for.
        tip: String,
        /// The link the walk got stuck at.
        link: String,
    },
    /// A link is the child of more than one joint, or the joints form a loop.
    #[error(
        "the joint tree is not a tree at link '{link}' (several parents or a loop); fix the URDF"
    )]
    NotATree {
        /// The offending link.
        link: String,
    },
    /// A joint on the path is neither fixed, revolute nor continuous.
    #[error(
        "joint '{joint}' is of type {kind}; only fixed, revolute and continuous joints are supported"
    )]
    UnsupportedJoint {
        /// The joint's name.
        joint: String,
        /// Its URDF type.
        kind: String,
    },
    /// The path does not have exactly six movable joints.
    #[error(
        "the chain from '{base}' to '{tip}' has {found} movable joints, this model needs exactly 6"
    )]
    JointCount {
        /// The base link asked for.
        base: String,
        /// The tip link asked for.
        tip: String,
        /// Movable (revolute or continuous) joints found on the path.
        found: usize,
    },
    /// A joint's origin or axis is not finite, or its axis is zero.
    #[error(
        "joint '{joint}' has an invalid {what}; origin values must be finite and the axis non-zero"
    )]
    InvalidGeometry {
        /// The joint's name.
        joint: String,
        /// `"origin"` or `"axis"`.
        what: &'static str,
    },
    /// A joint's limits are unusable.
    #[error("joint '{joint}' has an invalid limit: {reason}; fix its <limit> element")]
    InvalidLimit {
        /// The joint's name.
        joint: String,
        /// What is wrong with it.
        reason: String,
    },
    /// An [`IkOptions`] field is out of its bounds.
    #[error("inverse-kinematics option `{field}` is invalid: {reason}")]
    InvalidIkOptions {
        /// The field's name.
        field: &'static str,
        /// What is wrong with it and what is allowed.
        reason: String,
    },
    /// The target pose handed to inverse kinematics is not a usable pose.
    #[error("the inverse-kinematics target pose is invalid: {reason}; pass a finite pose")]
    InvalidIkTarget {
        /// What is wrong with it.
        reason: &'static str,
    },
    /// The seed configuration handed to inverse kinematics has a non-finite joint angle.
    #[error(
        "the inverse-kinematics seed has a non-finite angle at joint index {joint}; pass finite \
         joint angles (rad)"
    )]
    InvalidIkSeed {
        /// Index (0-based, chain order) of the first bad joint.
        joint: usize,
    },
    /// Inverse kinematics stopped without reaching the target within the tolerances.
    #[error(
        "inverse kinematics did not converge after {iterations} iterations: the tool is still \
         {position_error_m:.3e} m and {orientation_error_rad:.3e} rad from the target \
         (tolerances {position_tolerance_m:.1e} m, {orientation_tolerance_rad:.1e} rad); the pose \
         may be out of reach or need a joint beyond its limits; move the target or try another seed"
    )]
    IkNotConverged {
        /// Iterations run.
        iterations: u32,
        /// Distance from the reached tool origin to the target's (m), at the best iterate.
        position_error_m: f64,
        /// Angle of the rotation from the reached tool orientation to the target's (rad), at the
        /// best iterate.
        orientation_error_rad: f64,
        /// The position tolerance that was asked for (m).
        position_tolerance_m: f64,
        /// The orientation tolerance that was asked for (rad).
        orientation_tolerance_rad: f64,
    },
}

/// Settings of [`Chain::inverse_kinematics`].
///
/// Every field has a default (see [`IkOptions::default`]), so a configuration file only names
/// the ones it changes. [`IkOptions::validate`] checks the bounds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IkOptions {
    /// Largest accepted distance between the reached and the target tool origin (m).
    /// Default 1e-6; finite, in (0, 0.1].
    pub position_tolerance_m: f64,
    /// Largest accepted angle between the reached and the target tool orientation (rad).
    /// Default 1e-6; finite, in (0, 0.1].
    pub orientation_tolerance_rad: f64,
    /// Most Newton iterations before giving up. Default 200; in 1..=100000.
    pub max_iterations: u32,
    /// Largest change of any one joint in one iteration (rad); a longer step is scaled down as a
    /// whole, keeping its direction. Default 0.2; finite, in (0, pi].
    pub max_step_rad: f64,
    /// Constant part of the damping (same units as the Jacobian entries: m or rad per rad): the
    /// damping squared is `|e|^2 + damping_bias^2`, where `e` is the current 6-D pose error, so
    /// the step stays bounded at a singularity and becomes a plain Newton step near the answer.
    /// Default 0.01; finite, in [0, 1].
    pub damping_bias: f64,
}

impl Default for IkOptions {
    fn default() -> Self {
        Self {
            position_tolerance_m: 1e-6,
            orientation_tolerance_rad: 1e-6,
            max_iterations: 200,
            max_step_rad: 0.2,
            damping_bias: 0.01,
        }
    }
}

impl IkOptions {
    /// Checks every field against its bounds.
    ///
    /// # Errors
    /// [`Error::InvalidIkOptions`] naming the first field out of bounds.
    pub fn validate(&self) -> Result<(), Error> {
        let bad =
            |field: &'static str, reason: String| Err(Error::InvalidIkOptions { field, reason });
        let in_range = |v: f64, lo_open: bool, lo: f64, hi: f64| {
            v.is_finite() && (if lo_open { v > lo } else { v >= lo }) && v <= hi
        };
        if !in_range(self.position_tolerance_m, true, 0.0, 0.1) {
            return bad(
                "position_tolerance_m",
                format!("must be in (0, 0.1] m, got {}", self.position_tolerance_m),
            );
        }
        if !in_range(self.orientation_tolerance_rad, true, 0.0, 0.1) {
            return bad(
                "orientation_tolerance_rad",
                format!(
                    "must be in (0, 0.1] rad, got {}",
                    self.orientation_tolerance_rad
                ),
            );
        }
        if !(1..=100_000).contains(&self.max_iterations) {
            return bad(
                "max_iterations",
                format!("must be in 1..=100000, got {}", self.max_iterations),
            );
        }
        if !in_range(self.max_step_rad, true, 0.0, std::f64::consts::PI) {
            return bad(
                "max_step_rad",
                format!("must be in (0, pi] rad, got {}", self.max_step_rad),
            );
        }
        if !in_range(self.damping_bias, false, 0.0, 1.0) {
            return bad(
                "damping_bias",
                format!("must be in [0, 1], got {}", self.damping_bias),
            );
        }
        Ok(())
    }
}

/// Distance (m) and rotation angle (rad) from `pose` to `target`, and the 6-D error
/// `[p_target - p; log(R_target R^T)]` in the base frame, the twist that closes the gap in unit
/// time.
fn pose_error(target: &Isometry3<f64>, pose: &Isometry3<f64>) -> (f64, f64, Vector6<f64>) {
    let dp = target.translation.vector - pose.translation.vector;
    let dr = (target.rotation * pose.rotation.inverse()).scaled_axis();
    let mut e = Vector6::zeros();
    e.fixed_rows_mut::<3>(0).copy_from(&dp);
    e.fixed_rows_mut::<3>(3).copy_from(&dr);
    (dp.norm(), dr.norm(), e)
}

/// A rigid transform kept as a rotation matrix and a translation, the form the hot loop wants.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Frame {
    rot: Matrix3<f64>,
    pos: Vector3<f64>,
}

impl Frame {
    fn identity() -> Self {
        Self {
            rot: Matrix3::identity(),
            pos: Vector3::zeros(),
        }
    }

    /// `self * other`.
    fn then(&self, other: &Frame) -> Frame {
        Frame {
            rot: self.rot * other.rot,
            pos: self.pos + self.rot * other.pos,
        }
    }
}

/// A serial chain of six revolute joints from a base link to a tip link.
///
/// Build one with [`Chain::from_urdf_str`] or [`Chain::mico`]; evaluate it through
/// [`kinematics::Kinematics`]. Joint `i` of `q` is the i-th movable joint counted from the base.
#[derive(Debug, Clone, PartialEq)]
pub struct Chain {
    /// Transform from joint i-1's rotated frame (the base for i = 0) to joint i's frame, whose z
    /// axis is the joint axis.
    joints: [Frame; 6],
    /// Transform from the last joint's rotated frame to the tip link.
    tip: Frame,
    names: [String; 6],
    limits: [JointLimit; 6],
    base_link: String,
    tip_link: String,
}

/// One movable joint found on the path, before it is packed into the chain.
struct MovableJoint {
    offset: Frame,
    name: String,
    limit: JointLimit,
}

fn frame_of_origin(joint: &urdf_rs::Joint) -> Result<Frame, Error> {
    let xyz = joint.origin.xyz.0;
    let rpy = joint.origin.rpy.0;
    if xyz.iter().chain(rpy.iter()).any(|v| !v.is_finite()) {
        return Err(Error::InvalidGeometry {
            joint: joint.name.clone(),
            what: "origin",
        });
    }
    Ok(Frame {
        rot: Rotation3::from_euler_angles(rpy[0], rpy[1], rpy[2]).into_inner(),
        pos: Vector3::new(xyz[0], xyz[1], xyz[2]),
    })
}

/// A constant rotation whose z axis is the joint axis, so the joint turns about local z.
fn axis_alignment(joint: &urdf_rs::Joint) -> Result<Matrix3<f64>, Error> {
    let a = Vector3::from(joint.axis.xyz.0);
    let norm = a.norm();
    if !norm.is_finite() || norm < 1e-9 {
        return Err(Error::InvalidGeometry {
            joint: joint.name.clone(),
            what: "axis",
        });
    }
    let a = a / norm;
    let z = Vector3::z();
    if (a - z).norm() < 1e-12 {
        return Ok(Matrix3::identity());
    }
    let rot = Rotation3::rotation_between(&z, &a).unwrap_or_else(|| {
        // antiparallel: half a turn about x
        Rotation3::from_axis_angle(&Unit::new_unchecked(Vector3::x()), std::f64::consts::PI)
    });
    Ok(rot.into_inner())
}

fn limit_of(joint: &urdf_rs::Joint) -> Result<JointLimit, Error> {
    let l = &joint.limit;
    let bad = |reason: String| Error::InvalidLimit {
        joint: joint.name.clone(),
        reason,
    };
    if !(l.velocity.is_finite() && l.velocity > 0.0) {
        return Err(bad(format!(
            "velocity must be finite and > 0 rad/s, got {}",
            l.velocity
        )));
    }
    if !(l.effort.is_finite() && l.effort >= 0.0) {
        return Err(bad(format!(
            "effort must be finite and >= 0 N m, got {}",
            l.effort
        )));
    }
    let (lower_rad, upper_rad) = if joint.joint_type == urdf_rs::JointType::Revolute {
        if !(l.lower.is_finite() && l.upper.is_finite() && l.lower <= l.upper) {
            return Err(bad(format!(
                "a revolute joint needs finite lower <= upper, got {} .. {}",
                l.lower, l.upper
            )));
        }
        (Some(l.lower), Some(l.upper))
    } else {
        (None, None)
    };
    Ok(JointLimit {
        lower_rad,
        upper_rad,
        velocity_radps: l.velocity,
        effort_nm: l.effort,
    })
}

impl Chain {
    /// Loads the chain from `base_link` to `tip_link` out of URDF text.
    ///
    /// Fixed joints on the path are folded into their neighbours; revolute and continuous joints
    /// become the chain's joints, in order from the base. Joints off the path are ignored.
    ///
    /// # Errors
    /// [`Error`] when the text is not a URDF, a link is missing, the tip is not below
    /// the base, a joint on the path has another type or bad numbers, or the path does not have
    /// exactly six movable joints.
    pub fn from_urdf_str(urdf: &str, base_link: &str, tip_link: &str) -> Result<Chain, Error> {
        let robot = urdf_rs::read_from_string(urdf).map_err(|e| Error::Parse {
            message: e.to_string(),
        })?;
        for (role, link) in [("base", base_link), ("tip", tip_link)] {
            if !robot.links.iter().any(|l| l.name == link) {
                return Err(Error::MissingLink {
                    role,
                    link: link.to_owned(),
                    known: if robot.links.is_empty() {
                        "none".to_owned()
                    } else {
                        robot
                            .links
                            .iter()
                            .map(|l| l.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    },
                });
            }
        }

        // Walk up from the tip; a tree path never has more joints than the URDF does.
        let mut path: Vec<&urdf_rs::Joint> = Vec::new();
        let mut link = tip_link;
        while link != base_link {
            let mut parents = robot.joints.iter().filter(|j| j.child.link == link);
            let Some(joint) = parents.next() else {
                return Err(Error::NoPath {
                    base: base_link.to_owned(),
                    tip: tip_link.to_owned(),
                    link: link.to_owned(),
                });
            };
            if parents.next().is_some() || path.len() >= robot.joints.len() {
                return Err(Error::NotATree {
                    link: link.to_owned(),
                });
            }
            path.push(joint);
            link = &joint.parent.link;
        }
        path.reverse();

        // Fold the path into movable joints whose axis is local z.
        let mut pending = Frame::identity();
        let mut movable: Vec<MovableJoint> = Vec::new();
        for joint in path {
            let origin = frame_of_origin(joint)?;
            match joint.joint_type {
                urdf_rs::JointType::Fixed => pending = pending.then(&origin),
                urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => {
                    let align = axis_alignment(joint)?;
                    let limit = limit_of(joint)?;
                    let offset = pending.then(&origin).then(&Frame {
                        rot: align,
                        pos: Vector3::zeros(),
                    });
                    movable.push(MovableJoint {
                        offset,
                        name: joint.name.clone(),
                        limit,
                    });
                    pending = Frame {
                        rot: align.transpose(),
                        pos: Vector3::zeros(),
                    };
                }
                ref other => {
                    return Err(Error::UnsupportedJoint {
                        joint: joint.name.clone(),
                        kind: format!("{other:?}").to_lowercase(),
                    });
                }
            }
        }
        let found = movable.len();
        let Ok(movable): Result<[MovableJoint; 6], _> = movable.try_into() else {
            return Err(Error::JointCount {
                base: base_link.to_owned(),
                tip: tip_link.to_owned(),
                found,
            });
        };
        let [j0, j1, j2, j3, j4, j5] = movable;
        let joints = [&j0, &j1, &j2, &j3, &j4, &j5].map(|j| j.offset);
        let limits = [&j0, &j1, &j2, &j3, &j4, &j5].map(|j| j.limit);
        let names = [j0.name, j1.name, j2.name, j3.name, j4.name, j5.name];
        Ok(Chain {
            joints,
            tip: pending,
            names,
            limits,
            base_link: base_link.to_owned(),
            tip_link: tip_link.to_owned(),
        })
    }

    /// The Kinova Mico 6-DOF (m1n6s300) from [`MICO_URDF`], base link [`MICO_BASE_LINK`] to tip
    /// link [`MICO_TIP_LINK`].
    ///
    /// The first call in a process parses the embedded URDF; later calls clone that chain (a
    /// few small allocations), so loading a scenario and building its rig parse it once.
    /// Build the chain at start-up and keep it, not once per tick.
    pub fn mico() -> Chain {
        static MICO: std::sync::OnceLock<Chain> = std::sync::OnceLock::new();
        MICO.get_or_init(
            || match Chain::from_urdf_str(MICO_URDF, MICO_BASE_LINK, MICO_TIP_LINK) {
                Ok(chain) => chain,
                // The embedded text is fixed at compile time and covered by the tests.
                Err(e) => unreachable!("the embedded Mico URDF does not load: {e}"),
            },
        )
        .clone()
    }

    /// Position and velocity limits of the six joints, in chain order.
    pub fn joint_limits(&self) -> [JointLimit; 6] {
        self.limits
    }

    /// URDF names of the six movable joints, in chain order.
    pub fn joint_names(&self) -> [&str; 6] {
        [
            self.names[0].as_str(),
            self.names[1].as_str(),
            self.names[2].as_str(),
            self.names[3].as_str(),
            self.names[4].as_str(),
            self.names[5].as_str(),
        ]
    }

    /// Name of the base link the chain starts at (its poses are in this frame).
    pub fn base_link(&self) -> &str {
        &self.base_link
    }

    /// Name of the tip link the chain ends at (the tool frame).
    pub fn tip_link(&self) -> &str {
        &self.tip_link
    }

    /// True when every joint of `q` is finite and inside its position limits.
    pub fn within_limits(&self, q: &Vector6<f64>) -> bool {
        self.limits
            .iter()
            .zip(q.iter())
            .all(|(l, &qi)| l.contains(qi))
    }

    /// Tool pose in the base frame (`pose_base`), without the Jacobian.
    pub fn fk(&self, q: &Vector6<f64>) -> Isometry3<f64> {
        let sc = sin_cos6(q);
        let mut rot = self.joints[0].rot;
        let mut pos = self.joints[0].pos;
        rotate_about_z(&mut rot, sc[0]);
        for (off, &sc_i) in self.joints.iter().zip(sc.iter()).skip(1) {
            pos += rot * off.pos;
            rot *= off.rot;
            rotate_about_z(&mut rot, sc_i);
        }
        pos += rot * self.tip.pos;
        rot *= self.tip.rot;
        to_isometry(&rot, &pos)
    }

    /// Joint angles (rad) that put the tool at `target_base` (tool pose in the base frame),
    /// found by iterating from `seed`.
    ///
    /// Each iteration evaluates the pose and geometric Jacobian at `q`, forms the 6-D error
    /// `e = [p_target - p; log(R_target R^T)]` (both halves in the base frame, matching the
    /// Jacobian's rows), takes the Levenberg-Marquardt step
    /// `dq = (J^T J + lambda^2 I)^-1 J^T e` with the error-dependent damping
    /// `lambda^2 = |e|^2 + damping_bias^2` (Sugihara's choice: heavy damping far from the target
    /// keeps the steps sane and bounded at singularities, and as `e -> 0` it becomes a Newton
    /// step, so convergence is fast once close), scales `dq` down so no joint moves more than
    /// [`IkOptions::max_step_rad`], and steps. It stops with `Ok` as soon as both the distance
    /// and the rotation angle to the target are within the tolerances.
    ///
    /// Joint limits: a seed outside the limits is first clamped into them, and after every step
    /// each limited joint is clamped back to its range and the iteration continues from there
    /// (the other joints compensate if they can). A returned configuration is therefore always
    /// inside the limits; a target that needs a joint beyond them ends in
    /// [`Error::IkNotConverged`]. Continuous joints are not wrapped: they end near the
    /// seed, which also picks which of the arm's several solutions is found.
    ///
    /// Reach: on the Mico the non-spherical wrist bounds how far the tool can tilt; see
    /// [`MICO_READY_Q`] for the envelope around the ready pose. A solution may lie close to a
    /// singularity; check the Jacobian's conditioning if that matters for what follows.
    ///
    /// Not for the 1 ms tick: a solve runs up to [`IkOptions::max_iterations`] 6x6 Cholesky
    /// solves (tens of microseconds in all for a typical start pose; it allocates nothing).
    ///
    /// # Errors
    /// - [`Error::InvalidIkOptions`] when `opts` fails [`IkOptions::validate`];
    /// - [`Error::InvalidIkTarget`] when the target has a non-finite or non-unit part;
    /// - [`Error::InvalidIkSeed`] when a seed angle is not finite;
    /// - [`Error::IkNotConverged`] with the smallest residual seen, when the target is
    ///   not reached within the iteration budget (out of reach, beyond the joint limits, or a
    ///   seed too far away).
    pub fn inverse_kinematics(
        &self,
        target_base: &Isometry3<f64>,
        seed: &Vector6<f64>,
        opts: &IkOptions,
    ) -> Result<Vector6<f64>, Error> {
        opts.validate()?;
        if !target_base.translation.vector.iter().all(|v| v.is_finite()) {
            return Err(Error::InvalidIkTarget {
                reason: "the translation is not finite",
            });
        }
        let quat = target_base.rotation.quaternion();
        if !quat.coords.iter().all(|v| v.is_finite()) {
            return Err(Error::InvalidIkTarget {
                reason: "the rotation is not finite",
            });
        }
        if (quat.norm() - 1.0).abs() > 1e-6 {
            return Err(Error::InvalidIkTarget {
                reason: "the rotation quaternion is not of unit length",
            });
        }
        if let Some(joint) = seed.iter().position(|v| !v.is_finite()) {
            return Err(Error::InvalidIkSeed { joint });
        }

        let mut q = *seed;
        self.clamp_to_limits(&mut q);
        let mut best = (f64::INFINITY, f64::INFINITY);
        let mut best_score = f64::INFINITY;
        let mut iterations = 0;
        while iterations < opts.max_iterations {
            let (pose, jac) = self.fk_jacobian(&q);
            let (dist_m, angle_rad, err) = pose_error(target_base, &pose);
            if dist_m <= opts.position_tolerance_m && angle_rad <= opts.orientation_tolerance_rad {
                return Ok(q);
            }
            let score =
                dist_m / opts.position_tolerance_m + angle_rad / opts.orientation_tolerance_rad;
            if score < best_score {
                best_score = score;
                best = (dist_m, angle_rad);
            }
            let lambda2 = err.norm_squared() + opts.damping_bias * opts.damping_bias;
            let a = jac.transpose() * jac + Matrix6::identity() * lambda2;
            let Some(chol) = a.cholesky() else { break };
            let mut dq = chol.solve(&(jac.transpose() * err));
            let largest = dq.amax();
            if !largest.is_finite() {
                break;
            }
            if largest > opts.max_step_rad {
                dq *= opts.max_step_rad / largest;
            }
            q += dq;
            self.clamp_to_limits(&mut q);
            iterations += 1;
        }
        // the last step may have landed inside the tolerances
        let (dist_m, angle_rad, _) = pose_error(target_base, &self.fk(&q));
        if dist_m <= opts.position_tolerance_m && angle_rad <= opts.orientation_tolerance_rad {
            return Ok(q);
        }
        let score = dist_m / opts.position_tolerance_m + angle_rad / opts.orientation_tolerance_rad;
        if score < best_score {
            best = (dist_m, angle_rad);
        }
        Err(Error::IkNotConverged {
            iterations,
            position_error_m: best.0,
            orientation_error_rad: best.1,
            position_tolerance_m: opts.position_tolerance_m,
            orientation_tolerance_rad: opts.orientation_tolerance_rad,
        })
    }

    /// Clamps every limited joint of `q` into its range.
    fn clamp_to_limits(&self, q: &mut Vector6<f64>) {
        for (qi, l) in q.iter_mut().zip(self.limits.iter()) {
            if let Some(lo) = l.lower_rad {
                *qi = qi.max(lo);
            }
            if let Some(hi) = l.upper_rad {
                *qi = qi.min(hi);
            }
        }
    }
}

/// `rot = rot * Rz(angle)`, given `(sin, cos)` of the angle: only the first two columns change.
#[inline(always)]
fn rotate_about_z(rot: &mut Matrix3<f64>, (s, c): (f64, f64)) {
    for r in 0..3 {
        let x = rot[(r, 0)];
        let y = rot[(r, 1)];
        rot[(r, 0)] = c * x + s * y;
        rot[(r, 1)] = c * y - s * x;
    }
}

/// `(sin, cos)` of all six joint angles, through [`fast_sin_cos`].
#[inline(always)]
fn sin_cos6(q: &Vector6<f64>) -> [(f64, f64); 6] {
    [0, 1, 2, 3, 4, 5].map(|i| fast_sin_cos(q[i]))
}

/// `x.sin_cos()` for joint angles, inlined and about three times cheaper than the library call,
/// which was half the cost of [`Chain::fk`].
///
/// The argument is reduced to `r` in [-pi/4, pi/4] by the nearest multiple `k` of pi/2, with
/// pi/2 split in two parts (Cody and Waite) so that `k * P1` is exact for `|k| < 2^20`; `sin r`
/// and `cos r` are the minimax polynomials of fdlibm's `__kernel_sin` / `__kernel_cos` (error
/// under one ulp on that interval); the quadrant `k mod 4` swaps and negates them. The result
/// is within a few 1e-16 of the library's. Angles of magnitude 1e5 rad or more, and NaN and
/// infinities, go to the library call.
#[inline(always)]
#[allow(clippy::excessive_precision)] // fdlibm's constants, digits as published
fn fast_sin_cos(x: f64) -> (f64, f64) {
    const INV_PIO2: f64 = std::f64::consts::FRAC_2_PI;
    const PIO2_1: f64 = 1.570_796_326_734_125_614_17e0; // first 33 bits of pi/2
    const PIO2_1T: f64 = 6.077_100_506_506_192_249_32e-11; // pi/2 - PIO2_1
    // adding and subtracting 1.5 * 2^52 rounds to the nearest integer (|v| < 2^51)
    const ROUND: f64 = 6_755_399_441_055_744.0;
    const S1: f64 = -1.666_666_666_666_663_243_48e-1;
    const S2: f64 = 8.333_333_333_322_489_461_24e-3;
    const S3: f64 = -1.984_126_982_985_794_931_34e-4;
    const S4: f64 = 2.755_731_370_707_006_767_89e-6;
    const S5: f64 = -2.505_076_025_340_686_341_95e-8;
    const S6: f64 = 1.589_690_995_211_550_102_21e-10;
    const C1: f64 = 4.166_666_666_666_660_190_37e-2;
    const C2: f64 = -1.388_888_888_887_410_957_49e-3;
    const C3: f64 = 2.480_158_728_947_672_941_78e-5;
    const C4: f64 = -2.755_731_435_139_066_330_35e-7;
    const C5: f64 = 2.087_572_321_298_174_827_90e-9;
    const C6: f64 = -1.135_964_755_778_819_482_65e-11;

    if x.is_nan() || x.abs() >= 1e5 {
        return x.sin_cos();
    }
    let k = (x * INV_PIO2 + ROUND) - ROUND;
    let r = (x - k * PIO2_1) - k * PIO2_1T;
    let z = r * r;
    let sin_r = {
        let v = z * r;
        let p = S2 + z * (S3 + z * (S4 + z * (S5 + z * S6)));
        r + v * (S1 + z * p)
    };
    let cos_r = {
        let w = z * z;
        let p = z * (C1 + z * (C2 + z * C3)) + w * w * (C4 + z * (C5 + z * C6));
        let hz = 0.5 * z;
        let one_minus_hz = 1.0 - hz;
        one_minus_hz + (((1.0 - one_minus_hz) - hz) + z * p)
    };
    // |k| < 1e5, so the conversion is exact
    match (k as i64) & 3 {
        0 => (sin_r, cos_r),
        1 => (cos_r, -sin_r),
        2 => (-sin_r, -cos_r),
        _ => (-cos_r, sin_r),
    }
}

#[inline(always)]
fn to_isometry(rot: &Matrix3<f64>, pos: &Vector3<f64>) -> Isometry3<f64> {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*rot));
    Isometry3::from_parts(Translation3::from(*pos), q)
}

impl kinematics::Kinematics for Chain {
    fn fk_jacobian(&self, q: &Vector6<f64>) -> (Isometry3<f64>, Matrix6<f64>) {
        let sc = sin_cos6(q);
        let mut axes = [Vector3::zeros(); 6];
        let mut points = [Vector3::zeros(); 6];
        let mut rot = self.joints[0].rot;
        let mut pos = self.joints[0].pos;
        axes[0] = rot.column(2).into_owned();
        points[0] = pos;
        rotate_about_z(&mut rot, sc[0]);
        for i in 1..6 {
            let off = &self.joints[i];
            pos += rot * off.pos;
            rot *= off.rot;
            // the joint axis is this frame's z, which its own rotation leaves unchanged
            axes[i] = rot.column(2).into_owned();
            points[i] = pos;
            rotate_about_z(&mut rot, sc[i]);
        }
        pos += rot * self.tip.pos;
        rot *= self.tip.rot;

        let mut jac = Matrix6::zeros();
        for i in 0..6 {
            let z = &axes[i];
            let v = z.cross(&(pos - points[i]));
            jac.fixed_view_mut::<3, 1>(0, i).copy_from(&v);
            jac.fixed_view_mut::<3, 1>(3, i).copy_from(z);
        }
        (to_isometry(&rot, &pos), jac)
    }

    fn fk(&self, q: &Vector6<f64>) -> Isometry3<f64> {
        Chain::fk(self, q)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mico_loads_six_named_joints_with_the_published_limits() {
        let chain = Chain::mico();
        assert_eq!(
            chain.joint_names(),
            [
                "joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6"
            ]
        );
        let lim = chain.joint_limits();
        for i in [0, 3, 4, 5] {
            assert!(
                lim[i].is_continuous(),
                "joint {} should be continuous",
                i + 1
            );
        }
        let deg = std::f64::consts::PI / 180.0;
        assert!((lim[1].lower_rad.unwrap_or(f64::NAN) - 50.0 * deg).abs() < 1e-12);
        assert!((lim[1].upper_rad.unwrap_or(f64::NAN) - 310.0 * deg).abs() < 1e-12);
        assert!((lim[2].lower_rad.unwrap_or(f64::NAN) - 35.0 * deg).abs() < 1e-12);
        assert!((lim[2].upper_rad.unwrap_or(f64::NAN) - 325.0 * deg).abs() < 1e-12);
        for (i, l) in lim.iter().enumerate() {
            let expect = if i < 3 { 36.0 } else { 48.0 } * deg;
            assert!((l.velocity_radps - expect).abs() < 1e-12, "joint {}", i + 1);
        }
        assert_eq!(chain.base_link(), MICO_BASE_LINK);
        assert_eq!(chain.tip_link(), MICO_TIP_LINK);
    }

    #[test]
    fn joint_limit_contains_respects_bounds_and_rejects_nan() {
        let l = JointLimit {
            lower_rad: Some(-1.0),
            upper_rad: Some(1.0),
            velocity_radps: 1.0,
            effort_nm: 1.0,
        };
        assert!(l.contains(0.5));
        assert!(!l.contains(1.5));
        assert!(!l.contains(f64::NAN));
        let c = JointLimit {
            lower_rad: None,
            upper_rad: None,
            ..l
        };
        assert!(c.contains(100.0));
        assert!(!c.contains(f64::INFINITY));
    }

    #[test]
    fn fk_alone_equals_the_pose_from_fk_jacobian() {
        let chain = Chain::mico();
        let q = Vector6::new(0.3, 2.5, 1.9, -0.7, 1.1, 2.2);
        let a = chain.fk(&q);
        let (b, _) = chain.fk_jacobian(&q);
        assert!((a.translation.vector - b.translation.vector).norm() < 1e-15);
        assert!(a.rotation.angle_to(&b.rotation) < 1e-12);
    }

    #[test]
    fn a_tilted_axis_is_turned_into_local_z_without_changing_the_motion() {
        // One joint about an arbitrary axis, the others about z: compare with the direct formula.
        let axis = Vector3::new(0.3, -0.5, 0.8).normalize();
        let mut urdf = String::from("<robot name=\"t\"><link name=\"l0\"/>");
        for i in 1..=6 {
            let a = if i == 3 {
                format!("{} {} {}", axis.x, axis.y, axis.z)
            } else if i == 5 {
                "0 0 -1".to_owned()
            } else {
                "0 0 1".to_owned()
            };
            urdf += &format!(
                "<link name=\"l{i}\"/><joint name=\"j{i}\" type=\"continuous\"><parent link=\"l{p}\"/>\
                 <child link=\"l{i}\"/><origin xyz=\"0.1 0.02 0.05\" rpy=\"0.1 0.2 0.3\"/>\
                 <axis xyz=\"{a}\"/><limit effort=\"1\" velocity=\"1\"/></joint>",
                p = i - 1
            );
        }
        urdf += "</robot>";
        let chain = Chain::from_urdf_str(&urdf, "l0", "l6").expect("test URDF loads");
        let q = [0.4, -0.3, 1.2, 0.7, -0.9, 0.25];
        let origin = Isometry3::from_parts(
            Translation3::new(0.1, 0.02, 0.05),
            UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3),
        );
        let mut expect = Isometry3::identity();
        for (i, qi) in q.iter().enumerate() {
            let a = match i {
                2 => axis,
                4 => -Vector3::z(),
                _ => Vector3::z(),
            };
            expect = expect
                * origin
                * Isometry3::from_parts(
                    Translation3::identity(),
                    UnitQuaternion::from_axis_angle(&Unit::new_normalize(a), *qi),
                );
        }
        let got = chain.fk(&Vector6::from(q));
        assert!((got.translation.vector - expect.translation.vector).norm() < 1e-12);
        assert!(got.rotation.angle_to(&expect.rotation) < 1e-12);
    }

    #[test]
    fn ik_options_validate_rejects_each_out_of_bounds_field_by_name() {
        let d = IkOptions::default();
        assert_eq!(d.validate(), Ok(()));
        let cases: &[(&str, IkOptions)] = &[
            (
                "position_tolerance_m",
                IkOptions {
                    position_tolerance_m: 0.0,
                    ..d
                },
            ),
            (
                "position_tolerance_m",
                IkOptions {
                    position_tolerance_m: -1e-6,
                    ..d
                },
            ),
            (
                "position_tolerance_m",
                IkOptions {
                    position_tolerance_m: 0.2,
                    ..d
                },
            ),
            (
                "position_tolerance_m",
                IkOptions {
                    position_tolerance_m: f64::NAN,
                    ..d
                },
            ),
            (
                "orientation_tolerance_rad",
                IkOptions {
                    orientation_tolerance_rad: 0.0,
                    ..d
                },
            ),
            (
                "orientation_tolerance_rad",
                IkOptions {
                    orientation_tolerance_rad: f64::INFINITY,
                    ..d
                },
            ),
            (
                "max_iterations",
                IkOptions {
                    max_iterations: 0,
                    ..d
                },
            ),
            (
                "max_iterations",
                IkOptions {
                    max_iterations: 100_001,
                    ..d
                },
            ),
            (
                "max_step_rad",
                IkOptions {
                    max_step_rad: 0.0,
                    ..d
                },
            ),
            (
                "max_step_rad",
                IkOptions {
                    max_step_rad: 3.5,
                    ..d
                },
            ),
            (
                "max_step_rad",
                IkOptions {
                    max_step_rad: f64::NAN,
                    ..d
                },
            ),
            (
                "damping_bias",
                IkOptions {
                    damping_bias: -0.01,
                    ..d
                },
            ),
            (
                "damping_bias",
                IkOptions {
                    damping_bias: 1.5,
                    ..d
                },
            ),
            (
                "damping_bias",
                IkOptions {
                    damping_bias: f64::NAN,
                    ..d
                },
            ),
        ];
        for (field, opts) in cases {
            match opts.validate() {
                Err(Error::InvalidIkOptions { field: f, .. }) => {
                    assert_eq!(f, *field, "{opts:?}")
                }
                other => panic!("{opts:?}: expected an error on {field}, got {other:?}"),
            }
        }
        // the bounds themselves are allowed
        let edge = IkOptions {
            position_tolerance_m: 0.1,
            orientation_tolerance_rad: 0.1,
            max_iterations: 1,
            max_step_rad: std::f64::consts::PI,
            damping_bias: 0.0,
        };
        assert_eq!(edge.validate(), Ok(()));
    }

    #[test]
    fn ik_options_deserialize_with_defaults_and_reject_unknown_fields() {
        let opts: IkOptions = toml::from_str("max_iterations = 50").expect("a known field parses");
        assert_eq!(
            opts,
            IkOptions {
                max_iterations: 50,
                ..IkOptions::default()
            }
        );
        assert!(toml::from_str::<IkOptions>("max_iteration = 50").is_err());
    }

    #[test]
    fn fast_sin_cos_matches_the_library_to_a_few_ulp() {
        let mut worst = 0.0f64;
        // dense near the quadrant boundaries and zero, then spread out to the fallback
        let mut xs: Vec<f64> = (-4000..=4000).map(|i| f64::from(i) * 0.00785).collect();
        for k in -40..=40 {
            let b = f64::from(k) * std::f64::consts::FRAC_PI_2;
            xs.extend([b, b + 1e-12, b - 1e-12, b.next_up(), b.next_down()]);
        }
        xs.extend([
            1e-300,
            -0.0,
            1234.5678,
            -98765.4321,
            99_999.9,
            1e5,
            3e7,
            -1e300,
        ]);
        for x in xs {
            let (s, c) = fast_sin_cos(x);
            let (s0, c0) = x.sin_cos();
            worst = worst.max((s - s0).abs()).max((c - c0).abs());
        }
        assert!(worst <= 4.5e-16, "largest difference {worst:e}");
        let (s, c) = fast_sin_cos(f64::NAN);
        assert!(s.is_nan() && c.is_nan());
        let (s, c) = fast_sin_cos(f64::INFINITY);
        assert!(s.is_nan() && c.is_nan());
    }
}
