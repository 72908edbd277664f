//! The Kinova Mico arm: the URDF and its kinematic chain, forward kinematics and the damped
//! least-squares inverse, the arm's CAN protocol, and the velocity-mode firmware.
//!
//! May use: [`crate::util`] and the [`crate::Device`] trait. Knows nothing of surfaces,
//! contact or the F/T sensors.

pub mod chain;
pub mod firmware;
pub mod kinematics;
pub mod plant;
pub mod proto;
