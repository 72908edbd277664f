//! The bench side of each device protocol, sans-IO: the arm client (twists out, status in),
//! the ATI NETCANOEM client on CAN and the Robotiq FT 300 client on a serial byte link, and
//! what the two force-torque clients share.
//!
//! Clients use `firmware_sim`'s codecs and the [`can`](crate::can) layer's frame types only.

pub mod arm;
pub mod ft;
pub mod ft300;
pub mod netcanoem;
