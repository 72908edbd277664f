//! The control layer: the control-law trait and its two laws (the grasping policy, with its
//! load-time gain check, and a plain admittance), the safety
//! supervisor, the device clients (arm, NETCANOEM, FT 300) and the controller that wires
//! them together behind one [`CanBus`](crate::can::CanBus).
//!
//! It may use the [`can`](crate::can) and [`runtime`](crate::runtime) layers and
//! `firmware_sim`'s codecs; it never touches a recording or a scenario file.

pub mod clients;
pub mod controller;
pub mod gains;
pub mod law;
pub mod policy;
pub mod supervisor;
