//! # firmware-sim
//!
//! The device side of hilbench, sans-IO: everything a real force-torque sensor, a real Kinova
//! Mico arm and the object they touch would do, written as deterministic state machines that
//! speak the real wire protocols. No I/O, no clock, no threads, no global RNG: time comes in as
//! a [`SimTime`] argument and randomness from a seeded [`Rng`]. The same inputs give the same
//! outputs, bit for bit.
//!
//! ## A primer
//!
//! A 6-axis force-torque (F/T) sensor sits between the arm's wrist and the tool. It reports the
//! wrench (three forces, three moments) the environment exerts on the tool. Here the sensor
//! face is a disc of radius `r` at the tool origin, and the tool frame's +z is the approach
//! direction. **Sign convention, used everywhere:** the sensor reports the wrench exerted *by
//! the environment on the tool*, in the sensor frame, moments about the sensor origin. Pressing
//! the tool straight into a surface therefore reads `F_z < 0`.
//!
//! The object is a *constraint surface* `phi(X) = 0` (positive outside, negative inside; eq. 16
//! of Baghbahari & Behal) with an analytic gradient (eq. 18). The contact model turns the
//! tool's penetration into a wrench, either as the paper does (eq. 19-21) or with a physical
//! penalty-and-friction model that also produces the lateral force a misaligned tool feels.
//!
//! The arm is a Kinova Mico (6 joints) in velocity mode: it takes Cartesian twists, consumes
//! one per 10 ms DSP cycle, maps them to joint speeds with a damped least-squares inverse of
//! its Jacobian, and stops when commands stop.
//!
//! ## Data flow in one tick
//!
//! ```text
//!            +-------------------------------- Rig (one virtual CAN device) --------------+
//!  bus  ---> | handle_frame: arm commands -> arm firmware  F/T requests -> sensor firmware |
//!            | handle_tick:  joint plant integrates the joints -> tool pose + twist       |
//!            |               contact model (surface, pose, twist) -> true wrench          |
//!            |               sensor model (noise, bias, drift, saturation) -> gauges      |
//!  bus  <--- | poll_transmit: arm status frames, F/T reply frames                         |
//!            +-----------------------------------------------------------------------------+
//! ```
//!
//! The bench (crate `hilbench`) owns the clock and the bus; this crate never depends on it.
//!
//! ## The module tree
//!
//! One folder per layer; each uses only the layers above it in this list:
//!
//! - [`util`]: CAN frames, [`SimTime`], the seeded [`Rng`], checksums, the fixed-capacity
//!   [`util::ring::Ring`], [`Wrench`] and [`Twist`].
//! - [`device`]: the sans-IO [`Device`] interface every CAN firmware implements.
//! - [`plant`]: [`plant::surface`] (constraint surfaces) and [`plant::contact`] (the wrench
//!   they exert on the tool).
//! - [`arm`]: [`arm::chain`] (the Mico URDF as a kinematic chain), [`arm::kinematics`] (the
//!   kinematics interface and the damped least-squares inverse), [`arm::proto`] (the CAN
//!   protocol) and [`arm::firmware`] (the velocity-mode firmware).
//! - [`ft`]: [`ft::sensor`] (the sensor model), [`ft::netcanoem`] (ATI NETCANOEM on CAN) and
//!   [`ft::ft300`] (Robotiq FT300 on a serial line).
//! - [`rig`]: the [`Rig`], which puts them together as one virtual CAN device.
//! - [`fault`]: the fault layer between the rig and its bus (`[[faults]]` of a scenario).
//!
//! The crate root re-exports only what nearly every user needs: [`CanFrame`], [`Id`],
//! [`SimTime`], [`Rng`], [`Wrench`], [`Twist`], [`Device`], [`Rig`] and [`RigConfig`].
#![warn(missing_docs)]

pub mod arm;
pub mod device;
pub mod fault;
pub mod ft;
pub mod plant;
pub mod rig;
pub mod util;

pub use device::Device;
pub use rig::{Config as RigConfig, Rig};
pub use util::frame::{CanFrame, Id};
pub use util::rng::Rng;
pub use util::spatial::{Twist, Wrench};
pub use util::time::SimTime;
