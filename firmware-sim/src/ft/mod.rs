//! The force-torque sensors: the sensor model (noise, bias, drift, saturation, sample clock)
//! and the two firmwares built on it, the ATI NETCANOEM board on CAN and the Robotiq FT300 on
//! a serial line, each with its pure wire codecs.
//!
//! May use: [`crate::util`] and the [`crate::Device`] trait. Knows nothing of the arm, the
//! surfaces or contact: the true wrench comes in as an argument.

pub mod ft300;
pub mod netcanoem;
pub mod sensor;
