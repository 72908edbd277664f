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
//!  bus  ---> | handle_frame: arm commands -> ArmFirmware   F/T requests -> sensor firmware |
//!            | handle_tick:  ArmFirmware integrates the joints -> tool pose + twist       |
//!            |               contact model (surface, pose, twist) -> true wrench          |
//!            |               sensor model (noise, bias, drift, saturation) -> gauges      |
//!  bus  <--- | poll_transmit: arm status frames, F/T reply frames                         |
//!            +-----------------------------------------------------------------------------+
//! ```
//!
//! The bench (crate `hilbench`) owns the clock and the bus; this crate never depends on it.
#![warn(missing_docs)]

mod arm;
mod device;
mod ft;
mod plant;
mod rig;
mod util;

pub use device::Device;
pub use util::crc::{crc8_j1850, crc8_j1850_update, crc16_modbus};
pub use util::frame::{CanFrame, ExtendedId, Id, StandardId};
pub use util::rng::Rng;
pub use util::spatial::{Twist, Wrench};
pub use util::time::SimTime;

// --- surfaces and contact ---
pub use plant::contact::{
    ContactError, ContactModel, ContactModelKind, ContactOutput, ContactParams,
};
pub use plant::surface::{PoseConfig, Shape, Surface, SurfaceConfig, SurfaceError, SurfaceQuery};

// --- kinematics ---
pub use arm::chain::{
    Chain, IkOptions, JointLimit, KinematicsError, MICO_BASE_LINK, MICO_READY_Q, MICO_TIP_LINK,
    MICO_URDF,
};
pub use arm::kinematics::{DlsSolution, Kinematics, dls};
pub use util::ring::FrameQueue;

// --- arm protocol and firmware ---
pub use arm::firmware::{
    ARM_JOINT_SPEED_MAX_RADPS, ARM_MAX_COUNTER_STEP, ARM_TX_CAPACITY, ArmConfig, ArmConfigError,
    ArmCounters, ArmDspCycle, ArmFirmware,
};
pub use arm::proto::{
    ARM_COMMAND_ID_FIRST, ARM_COMMAND_ID_LAST, ARM_INVALID_I16, ARM_INVALID_U16,
    ARM_STATUS_ID_FIRST, ARM_STATUS_ID_LAST, AliveCounter, ArmFaults, ArmFlags, ArmFrame,
    ArmMessage, ArmMessageKind, ArmMode, ArmProtoError, ArmStatus, ControlRequest, JointGroup,
    TwistFrame, arm_frame_crc, encode_control, encode_twist, is_arm_id, rotation_from_rpy,
};

// --- force-torque sensor firmwares ---
pub use ft::ft300::{
    FT300_REG_ACCELERATION, FT300_REG_FIRMWARE_VERSION, FT300_REG_FORCE_TORQUE,
    FT300_REG_PRODUCTION_YEAR, FT300_REG_SELECT_OUTPUT, FT300_REG_SERIAL_NUMBER, FT300_SLAVE_ID,
    FT300_START_STREAM, FT300_STREAM_FRAME_LEN, FT300_STREAM_HEADER, Ft300, Ft300Config,
    Ft300Error, Ft300Mode, Ft300Status, Ft300StreamDecoder, MODBUS_ILLEGAL_DATA_ADDRESS,
    MODBUS_ILLEGAL_DATA_VALUE, MODBUS_ILLEGAL_FUNCTION, MODBUS_RTU_MAX_FRAME,
    ft300_counts_from_wrench, ft300_decode_fc03_response, ft300_decode_fc16_echo,
    ft300_decode_stream_frame, ft300_encode_stream_frame, ft300_exception_response,
    ft300_fc03_request, ft300_fc03_response, ft300_fc16_echo, ft300_fc16_request,
    ft300_wrench_from_counts,
};
pub use ft::netcanoem::{
    NETCANOEM_DEFAULT_BASE_ID, NETCANOEM_MAX_BASE_ID, NetCanOem, NetCanOemCalibration,
    NetCanOemConfig, NetCanOemError, NetCanOemOpcode, NetCanOemRequest, NetCanOemResponse,
    NetCanOemSgReading, NetCanOemStatus, NetCanOemStatusWord, netcanoem_id,
    netcanoem_wrench_from_gauges,
};
pub use ft::sensor::{SensorConfig, SensorConfigError, SensorModel, SensorSample};

// --- rig ---
pub use rig::{Rig, RigConfig, RigCounters, RigError, RigTruth};

// end of re-exports
