//! The control layer: the control-law trait and its laws (the grasping policy, with its
//! load-time gain check, a plain admittance, and an open-loop step schedule), the
//! identification of the arm's velocity response from such steps, the safety
//! supervisor, the device clients (arm, NETCANOEM, FT 300) and the controller that wires
//! them together behind one [`CanBus`](crate::can::CanBus).
//!
//! It may use the [`can`](crate::can) and [`runtime`](crate::runtime) layers and
//! `firmware_sim`'s codecs; it never touches a recording or a scenario file.

pub mod clients;
pub mod controller;
pub mod gains;
pub mod identify;
pub mod law;
pub mod open_loop;
pub mod policy;
pub mod supervisor;
