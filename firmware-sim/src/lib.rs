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
// one is re-exported here from its new place, hidden from the docs, as `NewName as OLD_NAME`
// (or just the name where it did not change). Delete this block once the bench crate uses the
// new paths.
#[doc(hidden)]
pub use arm::chain::{
    Chain, Error as KinematicsError, IkOptions, JointLimit, MICO_BASE_LINK, MICO_READY_Q,
    MICO_TIP_LINK, MICO_URDF,
};
#[doc(hidden)]
pub use arm::firmware::{
    Config as ArmConfig, ConfigError as ArmConfigError, Counters as ArmCounters,
    DspCycle as ArmDspCycle, Firmware as ArmFirmware,
    JOINT_SPEED_MAX_RADPS as ARM_JOINT_SPEED_MAX_RADPS, MAX_COUNTER_STEP as ARM_MAX_COUNTER_STEP,
    TX_CAPACITY as ARM_TX_CAPACITY,
};
#[doc(hidden)]
pub use arm::kinematics::{DlsSolution, Kinematics, dls};
#[doc(hidden)]
pub use arm::proto::{
    AliveCounter, COMMAND_ID_FIRST as ARM_COMMAND_ID_FIRST, COMMAND_ID_LAST as ARM_COMMAND_ID_LAST,
    ControlRequest, Error as ArmProtoError, Faults as ArmFaults, Flags as ArmFlags,
    Frame as ArmFrame, INVALID_I16 as ARM_INVALID_I16, INVALID_U16 as ARM_INVALID_U16, JointGroup,
    Message as ArmMessage, MessageKind as ArmMessageKind, Mode as ArmMode,
    STATUS_ID_FIRST as ARM_STATUS_ID_FIRST, STATUS_ID_LAST as ARM_STATUS_ID_LAST,
    Status as ArmStatus, TwistFrame, encode_control, encode_twist, frame_crc as arm_frame_crc,
    is_arm_id, rotation_from_rpy,
};
#[doc(hidden)]
pub use ft::ft300::{
    Config as Ft300Config, Error as Ft300Error, Ft300, MODBUS_ILLEGAL_DATA_ADDRESS,
    MODBUS_ILLEGAL_DATA_VALUE, MODBUS_ILLEGAL_FUNCTION, MODBUS_RTU_MAX_FRAME, Mode as Ft300Mode,
    REG_ACCELERATION as FT300_REG_ACCELERATION, REG_FIRMWARE_VERSION as FT300_REG_FIRMWARE_VERSION,
    REG_FORCE_TORQUE as FT300_REG_FORCE_TORQUE, REG_PRODUCTION_YEAR as FT300_REG_PRODUCTION_YEAR,
    REG_SELECT_OUTPUT as FT300_REG_SELECT_OUTPUT, REG_SERIAL_NUMBER as FT300_REG_SERIAL_NUMBER,
    SLAVE_ID as FT300_SLAVE_ID, START_STREAM as FT300_START_STREAM,
    STREAM_FRAME_LEN as FT300_STREAM_FRAME_LEN, STREAM_HEADER as FT300_STREAM_HEADER,
    Status as Ft300Status, StreamDecoder as Ft300StreamDecoder,
    counts_from_wrench as ft300_counts_from_wrench,
    decode_fc03_response as ft300_decode_fc03_response, decode_fc16_echo as ft300_decode_fc16_echo,
    decode_stream_frame as ft300_decode_stream_frame,
    encode_stream_frame as ft300_encode_stream_frame,
    exception_response as ft300_exception_response, fc03_request as ft300_fc03_request,
    fc03_response as ft300_fc03_response, fc16_echo as ft300_fc16_echo,
    fc16_request as ft300_fc16_request, wrench_from_counts as ft300_wrench_from_counts,
};
#[doc(hidden)]
pub use ft::netcanoem::{
    Calibration as NetCanOemCalibration, Config as NetCanOemConfig,
    DEFAULT_BASE_ID as NETCANOEM_DEFAULT_BASE_ID, Error as NetCanOemError,
    MAX_BASE_ID as NETCANOEM_MAX_BASE_ID, NetCanOem, Opcode as NetCanOemOpcode,
    Request as NetCanOemRequest, Response as NetCanOemResponse, SgReading as NetCanOemSgReading,
    Status as NetCanOemStatus, StatusWord as NetCanOemStatusWord, can_id as netcanoem_id,
    wrench_from_gauges as netcanoem_wrench_from_gauges,
};
#[doc(hidden)]
pub use ft::sensor::{
    Config as SensorConfig, ConfigError as SensorConfigError, Model as SensorModel,
    Sample as SensorSample,
};
#[doc(hidden)]
pub use plant::contact::{
    Error as ContactError, Model as ContactModel, ModelKind as ContactModelKind,
    Output as ContactOutput, Params as ContactParams,
};
#[doc(hidden)]
pub use plant::surface::{
    Config as SurfaceConfig, Error as SurfaceError, PoseConfig, Query as SurfaceQuery, Shape,
    Surface,
};
#[doc(hidden)]
pub use rig::{Counters as RigCounters, Error as RigError, Truth as RigTruth};
#[doc(hidden)]
pub use util::crc::{
    j1850 as crc8_j1850, j1850_update as crc8_j1850_update, modbus as crc16_modbus,
};
#[doc(hidden)]
pub use util::frame::{ExtendedId, StandardId};
#[doc(hidden)]
pub use util::ring::FrameQueue;
// --- end of compatibility block -------------------------------------------------------------
