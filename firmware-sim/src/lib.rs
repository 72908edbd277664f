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
//!
//! The crate root re-exports only what nearly every user needs: [`CanFrame`], [`Id`],
//! [`SimTime`], [`Rng`], [`Wrench`], [`Twist`], [`Device`], [`Rig`] and [`RigConfig`].
#![warn(missing_docs)]

pub mod arm;
pub mod device;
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

// --- compatibility: the old flat root names -------------------------------------------------
//
// The bench crate still uses the names this crate had at its root before the module tree. Each
// one is re-exported here from its new place, hidden from the docs: every line reads
// `pub use new::path::Name as OLD_NAME`. Delete this block once the bench crate uses the new
// paths.
#[doc(hidden)]
pub use arm::chain::Chain;
#[doc(hidden)]
pub use arm::chain::Error as KinematicsError;
#[doc(hidden)]
pub use arm::chain::IkOptions;
#[doc(hidden)]
pub use arm::chain::JointLimit;
#[doc(hidden)]
pub use arm::chain::MICO_BASE_LINK;
#[doc(hidden)]
pub use arm::chain::MICO_READY_Q;
#[doc(hidden)]
pub use arm::chain::MICO_TIP_LINK;
#[doc(hidden)]
pub use arm::chain::MICO_URDF;
#[doc(hidden)]
pub use arm::firmware::Config as ArmConfig;
#[doc(hidden)]
pub use arm::firmware::ConfigError as ArmConfigError;
#[doc(hidden)]
pub use arm::firmware::Counters as ArmCounters;
#[doc(hidden)]
pub use arm::firmware::DspCycle as ArmDspCycle;
#[doc(hidden)]
pub use arm::firmware::Firmware as ArmFirmware;
#[doc(hidden)]
pub use arm::firmware::JOINT_SPEED_MAX_RADPS as ARM_JOINT_SPEED_MAX_RADPS;
#[doc(hidden)]
pub use arm::firmware::MAX_COUNTER_STEP as ARM_MAX_COUNTER_STEP;
#[doc(hidden)]
pub use arm::firmware::TX_CAPACITY as ARM_TX_CAPACITY;
#[doc(hidden)]
pub use arm::kinematics::DlsSolution;
#[doc(hidden)]
pub use arm::kinematics::Kinematics;
#[doc(hidden)]
pub use arm::kinematics::dls;
#[doc(hidden)]
pub use arm::proto::AliveCounter;
#[doc(hidden)]
pub use arm::proto::COMMAND_ID_FIRST as ARM_COMMAND_ID_FIRST;
#[doc(hidden)]
pub use arm::proto::COMMAND_ID_LAST as ARM_COMMAND_ID_LAST;
#[doc(hidden)]
pub use arm::proto::ControlRequest;
#[doc(hidden)]
pub use arm::proto::Error as ArmProtoError;
#[doc(hidden)]
pub use arm::proto::Faults as ArmFaults;
#[doc(hidden)]
pub use arm::proto::Flags as ArmFlags;
#[doc(hidden)]
pub use arm::proto::Frame as ArmFrame;
#[doc(hidden)]
pub use arm::proto::INVALID_I16 as ARM_INVALID_I16;
#[doc(hidden)]
pub use arm::proto::INVALID_U16 as ARM_INVALID_U16;
#[doc(hidden)]
pub use arm::proto::JointGroup;
#[doc(hidden)]
pub use arm::proto::Message as ArmMessage;
#[doc(hidden)]
pub use arm::proto::MessageKind as ArmMessageKind;
#[doc(hidden)]
pub use arm::proto::Mode as ArmMode;
#[doc(hidden)]
pub use arm::proto::STATUS_ID_FIRST as ARM_STATUS_ID_FIRST;
#[doc(hidden)]
pub use arm::proto::STATUS_ID_LAST as ARM_STATUS_ID_LAST;
#[doc(hidden)]
pub use arm::proto::Status as ArmStatus;
#[doc(hidden)]
pub use arm::proto::TwistFrame;
#[doc(hidden)]
pub use arm::proto::encode_control;
#[doc(hidden)]
pub use arm::proto::encode_twist;
#[doc(hidden)]
pub use arm::proto::frame_crc as arm_frame_crc;
#[doc(hidden)]
pub use arm::proto::is_arm_id;
#[doc(hidden)]
pub use arm::proto::rotation_from_rpy;
#[doc(hidden)]
pub use ft::ft300::Config as Ft300Config;
#[doc(hidden)]
pub use ft::ft300::Error as Ft300Error;
#[doc(hidden)]
pub use ft::ft300::Ft300;
#[doc(hidden)]
pub use ft::ft300::MODBUS_ILLEGAL_DATA_ADDRESS;
#[doc(hidden)]
pub use ft::ft300::MODBUS_ILLEGAL_DATA_VALUE;
#[doc(hidden)]
pub use ft::ft300::MODBUS_ILLEGAL_FUNCTION;
#[doc(hidden)]
pub use ft::ft300::MODBUS_RTU_MAX_FRAME;
#[doc(hidden)]
pub use ft::ft300::Mode as Ft300Mode;
#[doc(hidden)]
pub use ft::ft300::REG_ACCELERATION as FT300_REG_ACCELERATION;
#[doc(hidden)]
pub use ft::ft300::REG_FIRMWARE_VERSION as FT300_REG_FIRMWARE_VERSION;
#[doc(hidden)]
pub use ft::ft300::REG_FORCE_TORQUE as FT300_REG_FORCE_TORQUE;
#[doc(hidden)]
pub use ft::ft300::REG_PRODUCTION_YEAR as FT300_REG_PRODUCTION_YEAR;
#[doc(hidden)]
pub use ft::ft300::REG_SELECT_OUTPUT as FT300_REG_SELECT_OUTPUT;
#[doc(hidden)]
pub use ft::ft300::REG_SERIAL_NUMBER as FT300_REG_SERIAL_NUMBER;
#[doc(hidden)]
pub use ft::ft300::SLAVE_ID as FT300_SLAVE_ID;
#[doc(hidden)]
pub use ft::ft300::START_STREAM as FT300_START_STREAM;
#[doc(hidden)]
pub use ft::ft300::STREAM_FRAME_LEN as FT300_STREAM_FRAME_LEN;
#[doc(hidden)]
pub use ft::ft300::STREAM_HEADER as FT300_STREAM_HEADER;
#[doc(hidden)]
pub use ft::ft300::Status as Ft300Status;
#[doc(hidden)]
pub use ft::ft300::StreamDecoder as Ft300StreamDecoder;
#[doc(hidden)]
pub use ft::ft300::counts_from_wrench as ft300_counts_from_wrench;
#[doc(hidden)]
pub use ft::ft300::decode_fc03_response as ft300_decode_fc03_response;
#[doc(hidden)]
pub use ft::ft300::decode_fc16_echo as ft300_decode_fc16_echo;
#[doc(hidden)]
pub use ft::ft300::decode_stream_frame as ft300_decode_stream_frame;
#[doc(hidden)]
pub use ft::ft300::encode_stream_frame as ft300_encode_stream_frame;
#[doc(hidden)]
pub use ft::ft300::exception_response as ft300_exception_response;
#[doc(hidden)]
pub use ft::ft300::fc03_request as ft300_fc03_request;
#[doc(hidden)]
pub use ft::ft300::fc03_response as ft300_fc03_response;
#[doc(hidden)]
pub use ft::ft300::fc16_echo as ft300_fc16_echo;
#[doc(hidden)]
pub use ft::ft300::fc16_request as ft300_fc16_request;
#[doc(hidden)]
pub use ft::ft300::wrench_from_counts as ft300_wrench_from_counts;
#[doc(hidden)]
pub use ft::netcanoem::Calibration as NetCanOemCalibration;
#[doc(hidden)]
pub use ft::netcanoem::Config as NetCanOemConfig;
#[doc(hidden)]
pub use ft::netcanoem::DEFAULT_BASE_ID as NETCANOEM_DEFAULT_BASE_ID;
#[doc(hidden)]
pub use ft::netcanoem::Error as NetCanOemError;
#[doc(hidden)]
pub use ft::netcanoem::MAX_BASE_ID as NETCANOEM_MAX_BASE_ID;
#[doc(hidden)]
pub use ft::netcanoem::NetCanOem;
#[doc(hidden)]
pub use ft::netcanoem::Opcode as NetCanOemOpcode;
#[doc(hidden)]
pub use ft::netcanoem::Request as NetCanOemRequest;
#[doc(hidden)]
pub use ft::netcanoem::Response as NetCanOemResponse;
#[doc(hidden)]
pub use ft::netcanoem::SgReading as NetCanOemSgReading;
#[doc(hidden)]
pub use ft::netcanoem::Status as NetCanOemStatus;
#[doc(hidden)]
pub use ft::netcanoem::StatusWord as NetCanOemStatusWord;
#[doc(hidden)]
pub use ft::netcanoem::can_id as netcanoem_id;
#[doc(hidden)]
pub use ft::netcanoem::wrench_from_gauges as netcanoem_wrench_from_gauges;
#[doc(hidden)]
pub use ft::sensor::Config as SensorConfig;
#[doc(hidden)]
pub use ft::sensor::ConfigError as SensorConfigError;
#[doc(hidden)]
pub use ft::sensor::Model as SensorModel;
#[doc(hidden)]
pub use ft::sensor::Sample as SensorSample;
#[doc(hidden)]
pub use plant::contact::Error as ContactError;
#[doc(hidden)]
pub use plant::contact::Model as ContactModel;
#[doc(hidden)]
pub use plant::contact::ModelKind as ContactModelKind;
#[doc(hidden)]
pub use plant::contact::Output as ContactOutput;
#[doc(hidden)]
pub use plant::contact::Params as ContactParams;
#[doc(hidden)]
pub use plant::surface::Config as SurfaceConfig;
#[doc(hidden)]
pub use plant::surface::Error as SurfaceError;
#[doc(hidden)]
pub use plant::surface::PoseConfig;
#[doc(hidden)]
pub use plant::surface::Query as SurfaceQuery;
#[doc(hidden)]
pub use plant::surface::Shape;
#[doc(hidden)]
pub use plant::surface::Surface;
#[doc(hidden)]
pub use rig::Counters as RigCounters;
#[doc(hidden)]
pub use rig::Error as RigError;
#[doc(hidden)]
pub use rig::Truth as RigTruth;
#[doc(hidden)]
pub use util::crc::j1850 as crc8_j1850;
#[doc(hidden)]
pub use util::crc::j1850_update as crc8_j1850_update;
#[doc(hidden)]
pub use util::crc::modbus as crc16_modbus;
#[doc(hidden)]
pub use util::frame::ExtendedId;
#[doc(hidden)]
pub use util::frame::StandardId;
#[doc(hidden)]
pub use util::ring::FrameQueue;
// --- end of compatibility block -------------------------------------------------------------
