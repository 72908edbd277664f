//! Wrenches and twists with their units in the field names.

use nalgebra::{Vector3, Vector6};

/// Force and moment, in newtons and newton-metres, in a frame named by the holder.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Wrench {
    /// Force (N).
    pub force_n: Vector3<f64>,
    /// Moment about the frame origin (N m).
    pub torque_nm: Vector3<f64>,
}

impl Wrench {
    /// The zero wrench.
    pub fn zero() -> Self {
        Self::default()
    }

    /// From `[fx, fy, fz, tx, ty, tz]`.
    pub fn from_vector(v: &Vector6<f64>) -> Self {
        Wrench {
            force_n: Vector3::new(v[0], v[1], v[2]),
            torque_nm: Vector3::new(v[3], v[4], v[5]),
        }
    }

    /// As `[fx, fy, fz, tx, ty, tz]`.
    pub fn to_vector(&self) -> Vector6<f64> {
        Vector6::new(
            self.force_n.x,
            self.force_n.y,
            self.force_n.z,
            self.torque_nm.x,
            self.torque_nm.y,
            self.torque_nm.z,
        )
    }

    /// True when every component is finite.
    pub fn is_finite(&self) -> bool {
        self.force_n
            .iter()
            .chain(self.torque_nm.iter())
            .all(|x| x.is_finite())
    }
}

/// Linear and angular velocity, in m/s and rad/s, in a frame named by the holder.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Twist {
    /// Linear velocity (m/s).
    pub linear_mps: Vector3<f64>,
    /// Angular velocity (rad/s).
    pub angular_radps: Vector3<f64>,
}

impl Twist {
    /// The zero twist.
    pub fn zero() -> Self {
        Self::default()
    }

    /// From `[vx, vy, vz, wx, wy, wz]`.
    pub fn from_vector(v: &Vector6<f64>) -> Self {
        Twist {
            linear_mps: Vector3::new(v[0], v[1], v[2]),
            angular_radps: Vector3::new(v[3], v[4], v[5]),
        }
    }

    /// As `[vx, vy, vz, wx, wy, wz]`.
    pub fn to_vector(&self) -> Vector6<f64> {
        Vector6::new(
            self.linear_mps.x,
            self.linear_mps.y,
            self.linear_mps.z,
            self.angular_radps.x,
            self.angular_radps.y,
            self.angular_radps.z,
        )
    }

    /// True when every component is finite.
    pub fn is_finite(&self) -> bool {
        self.linear_mps
            .iter()
            .chain(self.angular_radps.iter())
            .all(|x| x.is_finite())
    }
}
