//! The arm's CAN protocol: a bench-defined velocity-mode interface to the Kinova Mico.
//!
//! The Mico has no public CAN protocol (its actuators talk RS-485 internally and the host link
//! is USB or Ethernet), so hilbench defines its own, in the style of an automotive signal
//! database protected the AUTOSAR E2E way. `hil/can/hilbench.dbc` describes the same frames;
//! a test checks the two agree bit for bit.
//!
//! # Common rules (every arm frame)
//!
//! - Classic CAN data frame, 11-bit identifier, **DLC 8**. Remote frames are refused.
//! - Commands (host -> arm) use ids `0x100..=0x10F`, status (arm -> host) `0x180..=0x18F`.
//! - Multi-byte integers are **little-endian** (Intel, `@1` in the DBC); signed ones are two's
//!   complement.
//! - Byte 6, bits 0-3: a 4-bit **alive counter** (0..=15, wraps). Bits 4-7 of byte 6 are
//!   message-specific (reserved, and sent as zero, unless the table below says otherwise).
//! - Byte 7: **CRC-8/SAE-J1850** (poly 0x1D, init 0xFF, final xor 0xFF) over nine bytes: the
//!   *data id* = the 11-bit CAN id as two bytes, low byte first (`id & 0xFF`, `id >> 8`),
//!   followed by payload bytes 0..=6. Because the id is inside the CRC, a frame replayed on
//!   another id fails the check. Example: the data id of 0x101 is `01 01`.
//! - Reserved bits must be zero; a frame with a reserved bit set is refused.
//! - In 16-bit signals the raw value `-32768` (`0x8000`) for signed and `0xFFFF` for unsigned
//!   signals is the **invalid marker**: a sender uses it for "no valid value" and a decoder
//!   refuses it. Raw values outside a signal's documented range are refused the same way.
//!
//! # Frame layouts (byte: content)
//!
//! | id | name | bytes 0-1 | bytes 2-3 | bytes 4-5 | byte 6 bits 4-7 |
//! |---|---|---|---|---|---|
//! | 0x100 | `ARM_TWIST_LIN` | vx i16 | vy i16 | vz i16 | bits 4-5 frame (0 base, 1 tool), bits 6-7 reserved |
//! | 0x101 | `ARM_TWIST_ANG` | wx i16 | wy i16 | wz i16 | reserved |
//! | 0x104 | `ARM_CONTROL` | byte 0 request u8, bytes 1-5 reserved | | | reserved |
//! | 0x180 | `ARM_STATUS` | b0 mode u8, b1 fault bits | b2 flag bits, b3 rejected-CRC u8 | b4 rejected-counter u8, b5 rejected-format u8 | reserved |
//! | 0x181 | `ARM_JOINT_POS_A` | q1 u16 | q2 u16 | q3 u16 | reserved |
//! | 0x182 | `ARM_JOINT_POS_B` | q4 u16 | q5 u16 | q6 u16 | reserved |
//! | 0x183 | `ARM_JOINT_VEL_A` | qd1 i16 | qd2 i16 | qd3 i16 | reserved |
//! | 0x184 | `ARM_JOINT_VEL_B` | qd4 i16 | qd5 i16 | qd6 i16 | reserved |
//! | 0x185 | `ARM_TOOL_POS` | x i16 | y i16 | z i16 | reserved |
//! | 0x186 | `ARM_TOOL_ORIENT` | roll i16 | pitch i16 | yaw i16 | reserved |
//!
//! Resolutions and ranges:
//!
//! - Twist linear (vx, vy, vz): 0.1 mm/s per bit, ±3.2767 m/s, in the frame named by the frame
//!   select (base or tool, paper eq. 9).
//! - Twist angular (wx, wy, wz): 1 mrad/s per bit, ±32.767 rad/s, same frame as the linear half.
//! - Joint positions: 0.01 deg per bit, **unsigned**, `0..=35999` (0 to 359.99 deg, the angle
//!   wrapped into [0, 360) deg as the Kinova API reports it; the Mico's joint 2 and 3 ranges,
//!   50-310 deg and 35-325 deg, never cross the wrap). `36000..=65535` is invalid.
//! - Joint velocities: 0.01 deg/s per bit, ±327.67 deg/s.
//! - Tool position (tool origin in the base frame): 0.1 mm per bit, ±3.2767 m.
//! - Tool orientation: roll-pitch-yaw at 0.1 mrad per bit with `R = Rz(yaw) Ry(pitch) Rx(roll)`
//!   (the rotation of the tool frame in the base frame); roll and yaw in `-31416..=31416`
//!   (±π), pitch in `-15708..=15708` (±π/2). Reconstruction error of the rotation is below
//!   0.2 mrad everywhere, gimbal lock included.
//! - `ARM_CONTROL` request: 1 enable, 2 disable, 3 clear fault, 4 stop (empty the FIFO and halt);
//!   0 and 5..=255 are invalid.
//! - `ARM_STATUS` mode: 0 disabled, 1 ready, 2 fault. Fault bits ([`Faults`]), flag bits
//!   ([`Flags`]); the three rejection counters saturate at 255.
//!
//! A twist is sent as the pair `ARM_TWIST_LIN` + `ARM_TWIST_ANG` carrying the **same** alive
//! counter value, in either order; the arm applies it once both halves of one counter value
//! have arrived. All status frames of one report carry the same counter, so a host can tell a
//! coherent snapshot.
//!
//! ```
//! use firmware_sim::Twist;
//! use firmware_sim::arm::proto::{AliveCounter, Frame, Message, TwistFrame, encode_twist};
//! use nalgebra::Vector3;
//!
//! let twist = Twist { linear_mps: Vector3::new(0.1, 0.0, 0.0), angular_radps: Vector3::zeros() };
//! let [lin, ang] = encode_twist(&twist, TwistFrame::Tool, AliveCounter::default()).unwrap();
//! assert_eq!(format!("{lin:?}"), "100#E8030000000010E6");
//! let decoded = Frame::decode(&ang).unwrap();
//! assert_eq!(decoded.message, Message::TwistAngular { angular_radps: Vector3::zeros() });
//! ```

use nalgebra::{UnitQuaternion, Vector3};

use crate::util::crc;
use crate::{CanFrame, Twist};

/// Lowest command id (host -> arm).
pub const COMMAND_ID_FIRST: u16 = 0x100;
/// Highest id of the command range.
pub const COMMAND_ID_LAST: u16 = 0x10F;
/// Lowest status id (arm -> host).
pub const STATUS_ID_FIRST: u16 = 0x180;
/// Highest id of the status range.
pub const STATUS_ID_LAST: u16 = 0x18F;

/// True when `id` lies in the arm's command or status range (assigned or not).
pub fn is_arm_id(id: u16) -> bool {
    (COMMAND_ID_FIRST..=COMMAND_ID_LAST).contains(&id)
        || (STATUS_ID_FIRST..=STATUS_ID_LAST).contains(&id)
}

const TWIST_LIN_MPS_PER_BIT: f64 = 1e-4;
const TWIST_ANG_RADPS_PER_BIT: f64 = 1e-3;
const JOINT_POS_DEG_PER_BIT: f64 = 0.01;
const JOINT_VEL_DEGPS_PER_BIT: f64 = 0.01;
const TOOL_POS_M_PER_BIT: f64 = 1e-4;
const TOOL_RPY_RAD_PER_BIT: f64 = 1e-4;
const JOINT_POS_RAW_MAX: u16 = 35_999;
const RPY_RAW_PI: i16 = 31_416;
const RPY_RAW_HALF_PI: i16 = 15_708;
/// Raw value of a signed 16-bit signal that means "invalid".
pub const INVALID_I16: i16 = i16::MIN;
/// Raw value of an unsigned 16-bit signal that means "invalid".
pub const INVALID_U16: u16 = u16::MAX;

/// Error of the arm codec, on either side of the wire.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The id is not one of the arm's assigned ids (or the frame has a 29-bit id).
    #[error(
        "CAN id {id:#X}{} is not an arm frame (commands 0x100, 0x101, 0x104; status 0x180-0x186); check the sender's id table",
        if *.extended { " (29-bit)" } else { "" }
    )]
    UnknownId {
        /// The raw identifier.
        id: u32,
        /// True for a 29-bit identifier.
        extended: bool,
    },
    /// A remote (RTR) frame on an arm id.
    #[error("remote (RTR) frame on arm id {id:#05X}; the arm protocol uses data frames only")]
    RemoteFrame {
        /// The 11-bit id.
        id: u16,
    },
    /// Data length other than 8.
    #[error("arm frame {id:#05X} has DLC {dlc}; every arm frame carries exactly 8 bytes")]
    WrongDlc {
        /// The 11-bit id.
        id: u16,
        /// The DLC received.
        dlc: usize,
    },
    /// CRC mismatch: corrupted, or sent on another id than it was built for.
    #[error(
        "arm frame {id:#05X} fails its CRC-8/SAE-J1850 check (byte 7 is {got:#04X}, expected {expected:#04X}): the frame is corrupted or was built for another id"
    )]
    BadCrc {
        /// The 11-bit id.
        id: u16,
        /// CRC computed over the data id and bytes 0..=6.
        expected: u8,
        /// CRC found in byte 7.
        got: u8,
    },
    /// A signal holds its invalid marker or a raw value outside its range.
    #[error(
        "arm frame {id:#05X}: signal {signal} has raw value {raw}, the invalid marker or outside its range; the sender must not transmit it"
    )]
    InvalidValue {
        /// The 11-bit id.
        id: u16,
        /// DBC signal name.
        signal: &'static str,
        /// Raw value found.
        raw: i64,
    },
    /// Reserved bits are set.
    #[error(
        "arm frame {id:#05X}: reserved bits {bits:#04X} set in byte {byte}; reserved bits must be sent as zero"
    )]
    ReservedBits {
        /// The 11-bit id.
        id: u16,
        /// Byte index (0..=6).
        byte: u8,
        /// The offending bits, in place.
        bits: u8,
    },
    /// A value cannot be put on the wire (non-finite or out of the signal's range).
    #[error(
        "{signal} = {value} cannot be encoded: it must be finite and within {min}..={max} {unit}"
    )]
    Unencodable {
        /// DBC signal name.
        signal: &'static str,
        /// The value given (in the codec's SI unit).
        value: f64,
        /// Smallest encodable value (SI unit).
        min: f64,
        /// Largest encodable value (SI unit).
        max: f64,
        /// The SI unit of `value`, `min` and `max`.
        unit: &'static str,
    },
}

/// The 4-bit alive counter every arm frame carries (0..=15, wrapping).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, PartialOrd, Ord)]
pub struct AliveCounter(u8);

impl AliveCounter {
    /// A counter value; `None` above 15.
    pub const fn new(value: u8) -> Option<Self> {
        if value <= 0x0F {
            Some(AliveCounter(value))
        } else {
            None
        }
    }

    /// The low nibble of `byte`.
    pub const fn from_low_nibble(byte: u8) -> Self {
        AliveCounter(byte & 0x0F)
    }

    /// The value, 0..=15.
    pub const fn get(self) -> u8 {
        self.0
    }

    /// The next value (15 wraps to 0).
    pub const fn next(self) -> Self {
        AliveCounter((self.0 + 1) & 0x0F)
    }

    /// `(self - earlier) mod 16`: how far this counter is ahead of `earlier`.
    pub const fn delta_since(self, earlier: AliveCounter) -> u8 {
        self.0.wrapping_sub(earlier.0) & 0x0F
    }
}

/// The frame a commanded twist is expressed in (`ARM_TWIST_LIN` byte 6 bits 4-5). In
/// configuration files it is written `"base"` or `"tool"`.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum TwistFrame {
    /// The arm base frame (raw 0).
    #[default]
    Base,
    /// The tool frame (raw 1); the firmware maps it to the base frame with the current tool
    /// rotation, paper eq. 9.
    Tool,
}

impl TwistFrame {
    /// Wire code.
    pub const fn raw(self) -> u8 {
        match self {
            TwistFrame::Base => 0,
            TwistFrame::Tool => 1,
        }
    }

    /// From the wire code; `None` for 2 and 3 (invalid).
    pub const fn from_raw(raw: u8) -> Option<Self> {
        match raw {
            0 => Some(TwistFrame::Base),
            1 => Some(TwistFrame::Tool),
            _ => None,
        }
    }
}

/// A request in `ARM_CONTROL` (byte 0).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ControlRequest {
    /// 1: leave `Disabled` for `Ready` (accept twists).
    Enable,
    /// 2: halt, empty the FIFO and go to `Disabled` (twists are refused).
    Disable,
    /// 3: leave `Fault` for `Ready`.
    ClearFault,
    /// 4: empty the FIFO and halt; stay in the current mode.
    Stop,
}

impl ControlRequest {
    /// Wire code.
    pub const fn raw(self) -> u8 {
        match self {
            ControlRequest::Enable => 1,
            ControlRequest::Disable => 2,
            ControlRequest::ClearFault => 3,
            ControlRequest::Stop => 4,
        }
    }

    /// From the wire code; `None` for 0 and 5..=255.
    pub const fn from_raw(raw: u8) -> Option<Self> {
        match raw {
            1 => Some(ControlRequest::Enable),
            2 => Some(ControlRequest::Disable),
            3 => Some(ControlRequest::ClearFault),
            4 => Some(ControlRequest::Stop),
            _ => None,
        }
    }
}

/// Operating mode of the arm (`ARM_STATUS` byte 0).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Mode {
    /// 0: powered and holding still; twists are refused (counted) until `Enable`.
    Disabled,
    /// 1: velocity mode; twists go into the FIFO and are executed.
    #[default]
    Ready,
    /// 2: an internal error stopped the arm; see the fault bits, send `ClearFault`.
    Fault,
}

impl Mode {
    /// Wire code.
    pub const fn raw(self) -> u8 {
        match self {
            Mode::Disabled => 0,
            Mode::Ready => 1,
            Mode::Fault => 2,
        }
    }

    /// From the wire code; `None` for 3..=255.
    pub const fn from_raw(raw: u8) -> Option<Self> {
        match raw {
            0 => Some(Mode::Disabled),
            1 => Some(Mode::Ready),
            2 => Some(Mode::Fault),
            _ => None,
        }
    }
}

macro_rules! bitset {
    ($(#[$m:meta])* $name:ident, reserved = $reserved:expr, { $($(#[$fm:meta])* $flag:ident = $bit:expr),* $(,)? }) => {
        $(#[$m])*
        #[derive(Clone, Copy, PartialEq, Eq, Hash, Default)]
        pub struct $name(u8);

        impl $name {
            $($(#[$fm])* pub const $flag: $name = $name(1 << $bit);)*
            /// Bits that must be zero on the wire.
            pub const RESERVED_MASK: u8 = $reserved;

            /// No bit set.
            pub const fn empty() -> Self {
                $name(0)
            }

            /// The raw byte.
            pub const fn bits(self) -> u8 {
                self.0
            }

            /// From a raw byte; `None` when a reserved bit is set.
            pub const fn from_bits(bits: u8) -> Option<Self> {
                if bits & Self::RESERVED_MASK != 0 {
                    None
                } else {
                    Some($name(bits))
                }
            }

            /// From a raw byte with the reserved bits cleared.
            pub const fn from_bits_truncate(bits: u8) -> Self {
                $name(bits & !Self::RESERVED_MASK)
            }

            /// True when every bit of `other` is set in `self`.
            pub const fn contains(self, other: Self) -> bool {
                self.0 & other.0 == other.0
            }

            /// True when no bit is set.
            pub const fn is_empty(self) -> bool {
                self.0 == 0
            }

            /// Sets or clears the bits of `other`.
            pub fn set(&mut self, other: Self, on: bool) {
                if on {
                    self.0 |= other.0;
                } else {
                    self.0 &= !other.0;
                }
            }
        }

        impl core::ops::BitOr for $name {
            type Output = $name;
            fn bitor(self, rhs: $name) -> $name {
                $name(self.0 | rhs.0)
            }
        }

        impl core::fmt::Debug for $name {
            fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                write!(f, "{}(", stringify!($name))?;
                let mut first = true;
                $(
                    if self.contains($name::$flag) {
                        if !first {
                            write!(f, " | ")?;
                        }
                        write!(f, "{}", stringify!($flag))?;
                        first = false;
                    }
                )*
                let _ = first;
                write!(f, ")")
            }
        }
    };
}

bitset!(
    /// Fault bits (`ARM_STATUS` byte 1). Set together with mode `Fault`, cleared by
    /// `ClearFault`.
    Faults, reserved = 0xF0, {
        /// Bit 0: forward kinematics, Jacobian or its inverse produced a non-finite number.
        KINEMATICS = 0,
        /// Bit 1: the joint state became non-finite.
        STATE = 1,
        /// Bit 2: a joint's drive reports a fault (over-current, encoder or temperature on the
        /// real arm); the arm halts.
        JOINT = 2,
        /// Bit 3: the emergency stop was pressed; the arm halts.
        ESTOP = 3,
    }
);

bitset!(
    /// Condition flags (`ARM_STATUS` byte 2).
    Flags, reserved = 0x80, {
        /// Bit 0: the command watchdog tripped (latched until the next complete twist).
        WATCHDOG = 0,
        /// Bit 1: the last DSP cycle found the Jacobian near singular and damped its inverse.
        NEAR_SINGULAR = 1,
        /// Bit 2: a joint position limit zeroed a joint velocity in the last DSP cycle, or a
        /// joint sits on its limit stop.
        JOINT_LIMIT = 2,
        /// Bit 3: the last DSP cycle scaled the joint velocities down to their limits.
        JOINT_SPEED_CLAMPED = 3,
        /// Bit 4: the last DSP cycle clamped the commanded Cartesian speed.
        CARTESIAN_SPEED_CLAMPED = 4,
        /// Bit 5: a twist was dropped because the FIFO was full, since the previous report.
        FIFO_OVERFLOW = 5,
        /// Bit 6: the last DSP cycle found the command FIFO empty.
        FIFO_EMPTY = 6,
    }
);

/// Content of `ARM_STATUS` (0x180).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Status {
    /// Operating mode (byte 0).
    pub mode: Mode,
    /// Fault bits (byte 1).
    pub faults: Faults,
    /// Condition flags (byte 2).
    pub flags: Flags,
    /// Frames refused for a bad CRC since start, saturating at 255 (byte 3).
    pub rejected_crc: u8,
    /// Frames refused for a repeated or stale alive counter since start, saturating (byte 4).
    pub rejected_counter: u8,
    /// Frames refused for wrong DLC, remote frame, unknown id in the arm's ranges, invalid
    /// value or reserved bits since start, saturating (byte 5).
    pub rejected_format: u8,
}

/// Which three joints a joint frame carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum JointGroup {
    /// Joints 1-3 (frames 0x181, 0x183).
    Joints1To3,
    /// Joints 4-6 (frames 0x182, 0x184).
    Joints4To6,
}

impl JointGroup {
    /// Index of the group's first joint in a 6-vector (0 or 3).
    pub const fn first_index(self) -> usize {
        match self {
            JointGroup::Joints1To3 => 0,
            JointGroup::Joints4To6 => 3,
        }
    }
}

/// The kinds of arm frame, one per assigned id.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MessageKind {
    /// 0x100 `ARM_TWIST_LIN`.
    TwistLinear,
    /// 0x101 `ARM_TWIST_ANG`.
    TwistAngular,
    /// 0x104 `ARM_CONTROL`.
    Control,
    /// 0x180 `ARM_STATUS`.
    Status,
    /// 0x181 / 0x182 `ARM_JOINT_POS_A` / `_B`.
    JointPositions(JointGroup),
    /// 0x183 / 0x184 `ARM_JOINT_VEL_A` / `_B`.
    JointVelocities(JointGroup),
    /// 0x185 `ARM_TOOL_POS`.
    ToolPosition,
    /// 0x186 `ARM_TOOL_ORIENT`.
    ToolOrientation,
}

impl MessageKind {
    /// Every kind, in id order.
    pub const ALL: [MessageKind; 10] = [
        MessageKind::TwistLinear,
        MessageKind::TwistAngular,
        MessageKind::Control,
        MessageKind::Status,
        MessageKind::JointPositions(JointGroup::Joints1To3),
        MessageKind::JointPositions(JointGroup::Joints4To6),
        MessageKind::JointVelocities(JointGroup::Joints1To3),
        MessageKind::JointVelocities(JointGroup::Joints4To6),
        MessageKind::ToolPosition,
        MessageKind::ToolOrientation,
    ];

    /// The 11-bit CAN id.
    pub const fn id(self) -> u16 {
        match self {
            MessageKind::TwistLinear => 0x100,
            MessageKind::TwistAngular => 0x101,
            MessageKind::Control => 0x104,
            MessageKind::Status => 0x180,
            MessageKind::JointPositions(JointGroup::Joints1To3) => 0x181,
            MessageKind::JointPositions(JointGroup::Joints4To6) => 0x182,
            MessageKind::JointVelocities(JointGroup::Joints1To3) => 0x183,
            MessageKind::JointVelocities(JointGroup::Joints4To6) => 0x184,
            MessageKind::ToolPosition => 0x185,
            MessageKind::ToolOrientation => 0x186,
        }
    }

    /// The kind assigned to `id`, if any.
    pub fn from_id(id: u16) -> Option<Self> {
        MessageKind::ALL.into_iter().find(|k| k.id() == id)
    }

    /// The message name in `hilbench.dbc`.
    pub const fn dbc_name(self) -> &'static str {
        match self {
            MessageKind::TwistLinear => "ARM_TWIST_LIN",
            MessageKind::TwistAngular => "ARM_TWIST_ANG",
            MessageKind::Control => "ARM_CONTROL",
            MessageKind::Status => "ARM_STATUS",
            MessageKind::JointPositions(JointGroup::Joints1To3) => "ARM_JOINT_POS_A",
            MessageKind::JointPositions(JointGroup::Joints4To6) => "ARM_JOINT_POS_B",
            MessageKind::JointVelocities(JointGroup::Joints1To3) => "ARM_JOINT_VEL_A",
            MessageKind::JointVelocities(JointGroup::Joints4To6) => "ARM_JOINT_VEL_B",
            MessageKind::ToolPosition => "ARM_TOOL_POS",
            MessageKind::ToolOrientation => "ARM_TOOL_ORIENT",
        }
    }

    /// True for host -> arm commands.
    pub const fn is_command(self) -> bool {
        matches!(
            self,
            MessageKind::TwistLinear | MessageKind::TwistAngular | MessageKind::Control
        )
    }
}

/// The content of one arm frame (without its alive counter), in SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Message {
    /// 0x100: linear half of a twist.
    TwistLinear {
        /// Linear velocity (m/s) in `frame`.
        linear_mps: Vector3<f64>,
        /// Frame of the whole twist (both halves).
        frame: TwistFrame,
    },
    /// 0x101: angular half of a twist.
    TwistAngular {
        /// Angular velocity (rad/s), in the frame named by the linear half.
        angular_radps: Vector3<f64>,
    },
    /// 0x104: a mode request.
    Control(ControlRequest),
    /// 0x180: mode, faults, flags, rejection counters.
    Status(Status),
    /// 0x181 / 0x182: three joint angles (rad). Decoded angles lie in [0, 2π).
    JointPositions {
        /// Which joints.
        group: JointGroup,
        /// Joint angles (rad); any finite value encodes, wrapped into [0, 2π).
        position_rad: Vector3<f64>,
    },
    /// 0x183 / 0x184: three joint velocities (rad/s).
    JointVelocities {
        /// Which joints.
        group: JointGroup,
        /// Joint velocities (rad/s).
        velocity_radps: Vector3<f64>,
    },
    /// 0x185: tool origin in the base frame (m).
    ToolPosition {
        /// Position (m).
        position_m: Vector3<f64>,
    },
    /// 0x186: tool orientation in the base frame as roll, pitch, yaw (rad),
    /// `R = Rz(yaw) Ry(pitch) Rx(roll)`.
    ToolOrientation {
        /// `[roll, pitch, yaw]` (rad).
        rpy_rad: Vector3<f64>,
    },
}

impl Message {
    /// The message kind (and so the id).
    pub const fn kind(&self) -> MessageKind {
        match self {
            Message::TwistLinear { .. } => MessageKind::TwistLinear,
            Message::TwistAngular { .. } => MessageKind::TwistAngular,
            Message::Control(_) => MessageKind::Control,
            Message::Status(_) => MessageKind::Status,
            Message::JointPositions { group, .. } => MessageKind::JointPositions(*group),
            Message::JointVelocities { group, .. } => MessageKind::JointVelocities(*group),
            Message::ToolPosition { .. } => MessageKind::ToolPosition,
            Message::ToolOrientation { .. } => MessageKind::ToolOrientation,
        }
    }

    /// A `ToolOrientation` message for rotation `r` (roll, pitch, yaw via nalgebra's
    /// `euler_angles`, which matches the wire convention).
    pub fn tool_orientation(r: &UnitQuaternion<f64>) -> Self {
        let (roll, pitch, yaw) = r.euler_angles();
        Message::ToolOrientation {
            rpy_rad: Vector3::new(roll, pitch, yaw),
        }
    }
}

/// Rotation from roll, pitch, yaw (rad) in the wire convention `Rz(yaw) Ry(pitch) Rx(roll)`.
pub fn rotation_from_rpy(rpy_rad: &Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_euler_angles(rpy_rad.x, rpy_rad.y, rpy_rad.z)
}

/// One arm frame: a message and its alive counter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    /// The content.
    pub message: Message,
    /// Alive counter (byte 6 bits 0-3).
    pub counter: AliveCounter,
}

/// The CRC an arm frame carries in byte 7: CRC-8/SAE-J1850 over the data id (`id & 0xFF`,
/// `id >> 8`) followed by `payload[0..7]`. Bytes of `payload` past index 6 are ignored; a
/// shorter `payload` is used as is.
pub fn frame_crc(id: u16, payload: &[u8]) -> u8 {
    let [lo, hi] = id.to_le_bytes();
    let reg = crc::j1850_update(0xFF, &[lo, hi]);
    let n = payload.len().min(7);
    crc::j1850_update(reg, &payload[..n]) ^ 0xFF
}

fn enc_i16(
    signal: &'static str,
    value: f64,
    per_bit: f64,
    unit: &'static str,
) -> Result<i16, Error> {
    let raw = (value / per_bit).round();
    if raw.is_finite() && (-32767.0..=32767.0).contains(&raw) {
        Ok(raw as i16)
    } else {
        Err(Error::Unencodable {
            signal,
            value,
            min: -32767.0 * per_bit,
            max: 32767.0 * per_bit,
            unit,
        })
    }
}

fn enc_rpy(signal: &'static str, value: f64, raw_limit: i16) -> Result<i16, Error> {
    let raw = (value / TOOL_RPY_RAD_PER_BIT).round();
    let lim = f64::from(raw_limit);
    if raw.is_finite() && (-lim..=lim).contains(&raw) {
        Ok(raw as i16)
    } else {
        Err(Error::Unencodable {
            signal,
            value,
            min: -lim * TOOL_RPY_RAD_PER_BIT,
            max: lim * TOOL_RPY_RAD_PER_BIT,
            unit: "rad",
        })
    }
}

fn enc_joint_angle(signal: &'static str, value_rad: f64) -> Result<u16, Error> {
    if !value_rad.is_finite() {
        return Err(Error::Unencodable {
            signal,
            value: value_rad,
            min: f64::NEG_INFINITY,
            max: f64::INFINITY,
            unit: "rad (any finite angle; wrapped)",
        });
    }
    let deg = value_rad.to_degrees().rem_euclid(360.0);
    let raw = (deg / JOINT_POS_DEG_PER_BIT).round();
    // `rem_euclid` can return 360 - tiny, which rounds to 36000: that is 0 deg again.
    let raw = if raw >= 36_000.0 { 0.0 } else { raw };
    Ok(raw as u16)
}

fn get_i16(d: &[u8; 8], at: usize) -> i16 {
    i16::from_le_bytes([d[at], d[at + 1]])
}

fn get_u16(d: &[u8; 8], at: usize) -> u16 {
    u16::from_le_bytes([d[at], d[at + 1]])
}

fn dec_i16(id: u16, d: &[u8; 8], at: usize, signal: &'static str) -> Result<i16, Error> {
    let raw = get_i16(d, at);
    if raw == INVALID_I16 {
        Err(Error::InvalidValue {
            id,
            signal,
            raw: i64::from(raw),
        })
    } else {
        Ok(raw)
    }
}

fn dec_rpy(
    id: u16,
    d: &[u8; 8],
    at: usize,
    signal: &'static str,
    limit: i16,
) -> Result<f64, Error> {
    let raw = get_i16(d, at);
    if raw < -limit || raw > limit {
        Err(Error::InvalidValue {
            id,
            signal,
            raw: i64::from(raw),
        })
    } else {
        Ok(f64::from(raw) * TOOL_RPY_RAD_PER_BIT)
    }
}

fn dec_joint_angle(id: u16, d: &[u8; 8], at: usize, signal: &'static str) -> Result<f64, Error> {
    let raw = get_u16(d, at);
    if raw > JOINT_POS_RAW_MAX {
        Err(Error::InvalidValue {
            id,
            signal,
            raw: i64::from(raw),
        })
    } else {
        Ok((f64::from(raw) * JOINT_POS_DEG_PER_BIT).to_radians())
    }
}

fn put3_i16(buf: &mut [u8; 8], raws: [i16; 3]) {
    for (i, r) in raws.into_iter().enumerate() {
        buf[2 * i..2 * i + 2].copy_from_slice(&r.to_le_bytes());
    }
}

fn check_reserved(id: u16, byte: u8, value: u8, mask: u8) -> Result<(), Error> {
    if value & mask != 0 {
        Err(Error::ReservedBits {
            id,
            byte,
            bits: value & mask,
        })
    } else {
        Ok(())
    }
}

/// DBC signal names of the three 16-bit signals of a frame kind (bytes 0-1, 2-3, 4-5).
const fn triple_names(kind: MessageKind) -> [&'static str; 3] {
    match kind {
        MessageKind::TwistLinear => ["VX", "VY", "VZ"],
        MessageKind::TwistAngular => ["WX", "WY", "WZ"],
        MessageKind::JointPositions(JointGroup::Joints1To3) => ["Q1", "Q2", "Q3"],
        MessageKind::JointPositions(JointGroup::Joints4To6) => ["Q4", "Q5", "Q6"],
        MessageKind::JointVelocities(JointGroup::Joints1To3) => ["QD1", "QD2", "QD3"],
        MessageKind::JointVelocities(JointGroup::Joints4To6) => ["QD4", "QD5", "QD6"],
        MessageKind::ToolPosition => ["X", "Y", "Z"],
        MessageKind::ToolOrientation => ["ROLL", "PITCH", "YAW"],
        MessageKind::Control | MessageKind::Status => ["", "", ""],
    }
}

fn enc3(
    kind: MessageKind,
    v: &Vector3<f64>,
    per_bit: f64,
    unit: &'static str,
) -> Result<[i16; 3], Error> {
    let n = triple_names(kind);
    Ok([
        enc_i16(n[0], v.x, per_bit, unit)?,
        enc_i16(n[1], v.y, per_bit, unit)?,
        enc_i16(n[2], v.z, per_bit, unit)?,
    ])
}

fn dec3(kind: MessageKind, d: &[u8; 8], per_bit: f64) -> Result<Vector3<f64>, Error> {
    let n = triple_names(kind);
    let id = kind.id();
    Ok(Vector3::new(
        f64::from(dec_i16(id, d, 0, n[0])?) * per_bit,
        f64::from(dec_i16(id, d, 2, n[1])?) * per_bit,
        f64::from(dec_i16(id, d, 4, n[2])?) * per_bit,
    ))
}

impl Frame {
    /// A frame of `message` with `counter`.
    pub const fn new(message: Message, counter: AliveCounter) -> Self {
        Frame { message, counter }
    }

    /// The 8 payload bytes, CRC included.
    pub fn encode_payload(&self) -> Result<[u8; 8], Error> {
        let kind = self.message.kind();
        let mut b = [0u8; 8];
        let mut hi_nibble = 0u8;
        match &self.message {
            Message::TwistLinear { linear_mps, frame } => {
                put3_i16(
                    &mut b,
                    enc3(kind, linear_mps, TWIST_LIN_MPS_PER_BIT, "m/s")?,
                );
                hi_nibble = frame.raw();
            }
            Message::TwistAngular { angular_radps } => {
                put3_i16(
                    &mut b,
                    enc3(kind, angular_radps, TWIST_ANG_RADPS_PER_BIT, "rad/s")?,
                );
            }
            Message::Control(req) => b[0] = req.raw(),
            Message::Status(s) => {
                b[0] = s.mode.raw();
                b[1] = s.faults.bits();
                b[2] = s.flags.bits();
                b[3] = s.rejected_crc;
                b[4] = s.rejected_counter;
                b[5] = s.rejected_format;
            }
            Message::JointPositions { position_rad, .. } => {
                let n = triple_names(kind);
                for i in 0..3 {
                    let raw = enc_joint_angle(n[i], position_rad[i])?;
                    b[2 * i..2 * i + 2].copy_from_slice(&raw.to_le_bytes());
                }
            }
            Message::JointVelocities { velocity_radps, .. } => {
                let n = triple_names(kind);
                let mut raws = [0i16; 3];
                for i in 0..3 {
                    raws[i] = enc_i16(
                        n[i],
                        velocity_radps[i].to_degrees(),
                        JOINT_VEL_DEGPS_PER_BIT,
                        "deg/s",
                    )
                    .map_err(|e| match e {
                        Error::Unencodable {
                            signal, min, max, ..
                        } => Error::Unencodable {
                            signal,
                            value: velocity_radps[i],
                            min: min.to_radians(),
                            max: max.to_radians(),
                            unit: "rad/s",
                        },
                        other => other,
                    })?;
                }
                put3_i16(&mut b, raws);
            }
            Message::ToolPosition { position_m } => {
                put3_i16(&mut b, enc3(kind, position_m, TOOL_POS_M_PER_BIT, "m")?);
            }
            Message::ToolOrientation { rpy_rad } => {
                put3_i16(
                    &mut b,
                    [
                        enc_rpy("ROLL", rpy_rad.x, RPY_RAW_PI)?,
                        enc_rpy("PITCH", rpy_rad.y, RPY_RAW_HALF_PI)?,
                        enc_rpy("YAW", rpy_rad.z, RPY_RAW_PI)?,
                    ],
                );
            }
        }
        b[6] = self.counter.get() | (hi_nibble << 4);
        b[7] = frame_crc(kind.id(), &b[..7]);
        Ok(b)
    }

    /// The CAN frame.
    pub fn encode(&self) -> Result<CanFrame, Error> {
        let payload = self.encode_payload()?;
        let id = self.message.kind().id();
        CanFrame::standard(id, &payload).ok_or(Error::UnknownId {
            id: u32::from(id),
            extended: false,
        })
    }

    /// Decodes an arm frame. Checks, in order: assigned id, data frame, DLC 8, CRC, reserved
    /// bits and values. It does not judge the alive counter: that needs the receiver's history.
    pub fn decode(frame: &CanFrame) -> Result<Frame, Error> {
        let Some(id) = frame.standard_id() else {
            return Err(Error::UnknownId {
                id: frame.raw_id(),
                extended: true,
            });
        };
        if MessageKind::from_id(id).is_none() {
            return Err(Error::UnknownId {
                id: u32::from(id),
                extended: false,
            });
        }
        if frame.is_remote() {
            return Err(Error::RemoteFrame { id });
        }
        let d: [u8; 8] = frame.data().try_into().map_err(|_| Error::WrongDlc {
            id,
            dlc: frame.dlc(),
        })?;
        Frame::decode_payload(id, &d)
    }

    /// Decodes the 8 payload bytes of a frame received on `id` (see [`Frame::decode`]).
    pub fn decode_payload(id: u16, d: &[u8; 8]) -> Result<Frame, Error> {
        let Some(kind) = MessageKind::from_id(id) else {
            return Err(Error::UnknownId {
                id: u32::from(id),
                extended: false,
            });
        };
        let expected = frame_crc(id, &d[..7]);
        if expected != d[7] {
            return Err(Error::BadCrc {
                id,
                expected,
                got: d[7],
            });
        }
        let counter = AliveCounter::from_low_nibble(d[6]);
        let message = decode_message(kind, id, d)?;
        Ok(Frame { message, counter })
    }
}

/// The message of a payload whose id and CRC have been checked.
fn decode_message(kind: MessageKind, id: u16, d: &[u8; 8]) -> Result<Message, Error> {
    let hi = d[6] & 0xF0;
    Ok(match kind {
        MessageKind::TwistLinear => {
            check_reserved(id, 6, hi, 0xC0)?;
            let frame_raw = (hi >> 4) & 0x03;
            let frame = TwistFrame::from_raw(frame_raw).ok_or(Error::InvalidValue {
                id,
                signal: "FRAME",
                raw: i64::from(frame_raw),
            })?;
            Message::TwistLinear {
                linear_mps: dec3(kind, d, TWIST_LIN_MPS_PER_BIT)?,
                frame,
            }
        }
        MessageKind::TwistAngular => {
            check_reserved(id, 6, hi, 0xF0)?;
            Message::TwistAngular {
                angular_radps: dec3(kind, d, TWIST_ANG_RADPS_PER_BIT)?,
            }
        }
        MessageKind::Control => decode_control(id, d)?,
        MessageKind::Status => decode_status(id, d)?,
        MessageKind::JointPositions(group) => {
            check_reserved(id, 6, hi, 0xF0)?;
            let n = triple_names(kind);
            Message::JointPositions {
                group,
                position_rad: Vector3::new(
                    dec_joint_angle(id, d, 0, n[0])?,
                    dec_joint_angle(id, d, 2, n[1])?,
                    dec_joint_angle(id, d, 4, n[2])?,
                ),
            }
        }
        MessageKind::JointVelocities(group) => {
            check_reserved(id, 6, hi, 0xF0)?;
            Message::JointVelocities {
                group,
                velocity_radps: dec3(kind, d, JOINT_VEL_DEGPS_PER_BIT)?.map(f64::to_radians),
            }
        }
        MessageKind::ToolPosition => {
            check_reserved(id, 6, hi, 0xF0)?;
            Message::ToolPosition {
                position_m: dec3(kind, d, TOOL_POS_M_PER_BIT)?,
            }
        }
        MessageKind::ToolOrientation => {
            check_reserved(id, 6, hi, 0xF0)?;
            Message::ToolOrientation {
                rpy_rad: Vector3::new(
                    dec_rpy(id, d, 0, "ROLL", RPY_RAW_PI)?,
                    dec_rpy(id, d, 2, "PITCH", RPY_RAW_HALF_PI)?,
                    dec_rpy(id, d, 4, "YAW", RPY_RAW_PI)?,
                ),
            }
        }
    })
}

fn decode_control(id: u16, d: &[u8; 8]) -> Result<Message, Error> {
    for (i, &byte) in d.iter().enumerate().take(6).skip(1) {
        check_reserved(id, i as u8, byte, 0xFF)?;
    }
    check_reserved(id, 6, d[6] & 0xF0, 0xF0)?;
    let req = ControlRequest::from_raw(d[0]).ok_or(Error::InvalidValue {
        id,
        signal: "REQUEST",
        raw: i64::from(d[0]),
    })?;
    Ok(Message::Control(req))
}

fn decode_status(id: u16, d: &[u8; 8]) -> Result<Message, Error> {
    check_reserved(id, 6, d[6] & 0xF0, 0xF0)?;
    let mode = Mode::from_raw(d[0]).ok_or(Error::InvalidValue {
        id,
        signal: "MODE",
        raw: i64::from(d[0]),
    })?;
    check_reserved(id, 1, d[1], Faults::RESERVED_MASK)?;
    check_reserved(id, 2, d[2], Flags::RESERVED_MASK)?;
    Ok(Message::Status(Status {
        mode,
        faults: Faults(d[1]),
        flags: Flags(d[2]),
        rejected_crc: d[3],
        rejected_counter: d[4],
        rejected_format: d[5],
    }))
}

/// The two frames of one twist command (`ARM_TWIST_LIN`, then `ARM_TWIST_ANG`), both with
/// `counter`. Fails when a component is non-finite or beyond the wire range.
pub fn encode_twist(
    twist: &Twist,
    frame: TwistFrame,
    counter: AliveCounter,
) -> Result<[CanFrame; 2], Error> {
    let lin = Frame::new(
        Message::TwistLinear {
            linear_mps: twist.linear_mps,
            frame,
        },
        counter,
    )
    .encode()?;
    let ang = Frame::new(
        Message::TwistAngular {
            angular_radps: twist.angular_radps,
        },
        counter,
    )
    .encode()?;
    Ok([lin, ang])
}

/// An `ARM_CONTROL` frame.
pub fn encode_control(request: ControlRequest, counter: AliveCounter) -> Result<CanFrame, Error> {
    Frame::new(Message::Control(request), counter).encode()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn c(v: u8) -> AliveCounter {
        AliveCounter::new(v).unwrap()
    }

    fn frame(id: u16, d: [u8; 8]) -> CanFrame {
        CanFrame::standard(id, &d).unwrap()
    }

    fn roundtrip_bytes(f: Frame, id: u16, bytes: [u8; 8]) {
        let enc = f.encode().unwrap();
        assert_eq!(enc.standard_id(), Some(id));
        assert_eq!(enc.data(), &bytes, "encode of {f:?}");
        let dec = Frame::decode(&frame(id, bytes)).unwrap();
        assert_eq!(dec.counter, f.counter);
        assert_eq!(dec.message.kind(), f.message.kind());
    }

    // The CRC bytes below were computed independently of this crate (a bit-wise CRC-8/SAE-J1850
    // in Python over the data id bytes and payload bytes 0..=6 as documented).

    #[test]
    fn twist_linear_frame_matches_hand_written_bytes() {
        // vx = +0.1 m/s = 1000 = E8 03, vy = -0.0001 m/s = -1 = FF FF, vz = 3.2767 m/s = 7F FF
        // byte 6: tool frame (1 << 4) | counter 5 = 0x15.
        let f = Frame::new(
            Message::TwistLinear {
                linear_mps: Vector3::new(0.1, -0.0001, 3.2767),
                frame: TwistFrame::Tool,
            },
            c(5),
        );
        let bytes = [0xE8, 0x03, 0xFF, 0xFF, 0xFF, 0x7F, 0x15, 0x40];
        roundtrip_bytes(f, 0x100, bytes);
        let Message::TwistLinear { linear_mps, frame } =
            Frame::decode(&super::tests::frame(0x100, bytes))
                .unwrap()
                .message
        else {
            panic!("wrong kind")
        };
        assert_eq!(frame, TwistFrame::Tool);
        assert!((linear_mps - Vector3::new(0.1, -0.0001, 3.2767)).norm() < 1e-12);
    }

    #[test]
    fn twist_angular_frame_matches_hand_written_bytes() {
        // wx = -0.5 rad/s = -500 = 0C FE, wy = 0, wz = 1.234 rad/s = 1234 = D2 04, counter 15.
        let f = Frame::new(
            Message::TwistAngular {
                angular_radps: Vector3::new(-0.5, 0.0, 1.234),
            },
            c(15),
        );
        let bytes = [0x0C, 0xFE, 0x00, 0x00, 0xD2, 0x04, 0x0F, 0x9F];
        roundtrip_bytes(f, 0x101, bytes);
        let Message::TwistAngular { angular_radps } =
            Frame::decode(&frame(0x101, bytes)).unwrap().message
        else {
            panic!("wrong kind")
        };
        assert!((angular_radps - Vector3::new(-0.5, 0.0, 1.234)).norm() < 1e-12);
    }

    #[test]
    fn control_frame_matches_hand_written_bytes() {
        let bytes = [0x03, 0, 0, 0, 0, 0, 0x02, 0x77];
        roundtrip_bytes(
            Frame::new(Message::Control(ControlRequest::ClearFault), c(2)),
            0x104,
            bytes,
        );
        assert_eq!(
            Frame::decode(&frame(0x104, bytes)).unwrap().message,
            Message::Control(ControlRequest::ClearFault)
        );
    }

    #[test]
    fn status_frame_matches_hand_written_bytes() {
        // mode ready, no faults, flags WATCHDOG|FIFO_EMPTY = 0x41, counters 3, 255, 0, counter 9.
        let s = Status {
            mode: Mode::Ready,
            faults: Faults::empty(),
            flags: Flags::WATCHDOG | Flags::FIFO_EMPTY,
            rejected_crc: 3,
            rejected_counter: 255,
            rejected_format: 0,
        };
        let bytes = [0x01, 0x00, 0x41, 0x03, 0xFF, 0x00, 0x09, 0x3A];
        roundtrip_bytes(Frame::new(Message::Status(s), c(9)), 0x180, bytes);
        assert_eq!(
            Frame::decode(&frame(0x180, bytes)).unwrap().message,
            Message::Status(s)
        );
    }

    #[test]
    fn joint_position_frame_wraps_angles_into_0_to_360_degrees() {
        // q4 = 90 deg = 9000 = 28 23, q5 = -90 deg -> 270 deg = 27000 = 78 69,
        // q6 = 359.99 deg = 35999 = 9F 8C; counter 0.
        let q = Vector3::new(
            90f64.to_radians(),
            (-90f64).to_radians(),
            359.99f64.to_radians(),
        );
        let bytes = [0x28, 0x23, 0x78, 0x69, 0x9F, 0x8C, 0x00, 0xBE];
        roundtrip_bytes(
            Frame::new(
                Message::JointPositions {
                    group: JointGroup::Joints4To6,
                    position_rad: q,
                },
                c(0),
            ),
            0x182,
            bytes,
        );
        let Message::JointPositions {
            group,
            position_rad,
        } = Frame::decode(&frame(0x182, bytes)).unwrap().message
        else {
            panic!("wrong kind")
        };
        assert_eq!(group, JointGroup::Joints4To6);
        assert!((position_rad.y - 270f64.to_radians()).abs() < 1e-12);
    }

    #[test]
    fn joint_velocity_frame_matches_hand_written_bytes() {
        // qd1 = 10 deg/s = 1000 = E8 03, qd2 = -36 deg/s = -3600 = F0 F1, qd3 = 0; counter 7.
        let qd = Vector3::new(10f64.to_radians(), (-36f64).to_radians(), 0.0);
        let bytes = [0xE8, 0x03, 0xF0, 0xF1, 0x00, 0x00, 0x07, 0xE7];
        roundtrip_bytes(
            Frame::new(
                Message::JointVelocities {
                    group: JointGroup::Joints1To3,
                    velocity_radps: qd,
                },
                c(7),
            ),
            0x183,
            bytes,
        );
    }

    #[test]
    fn tool_pose_frames_match_hand_written_bytes() {
        // x = 0.3 m = 3000 = B8 0B, y = -0.25 m = -2500 = 3C F6, z = 1.0 m = 10000 = 10 27.
        let bytes = [0xB8, 0x0B, 0x3C, 0xF6, 0x10, 0x27, 0x0A, 0x56];
        roundtrip_bytes(
            Frame::new(
                Message::ToolPosition {
                    position_m: Vector3::new(0.3, -0.25, 1.0),
                },
                c(10),
            ),
            0x185,
            bytes,
        );
        // roll = pi -> 31416 = B8 7A, pitch = -pi/2 -> -15708 = A4 C2, yaw = 0.0001 = 01 00.
        let bytes = [0xB8, 0x7A, 0xA4, 0xC2, 0x01, 0x00, 0x0A, 0x53];
        roundtrip_bytes(
            Frame::new(
                Message::ToolOrientation {
                    rpy_rad: Vector3::new(
                        core::f64::consts::PI,
                        -core::f64::consts::FRAC_PI_2,
                        0.0001,
                    ),
                },
                c(10),
            ),
            0x186,
            bytes,
        );
    }

    #[test]
    fn a_frame_replayed_on_another_id_fails_its_crc() {
        let [lin, _] = encode_twist(
            &Twist::from_vector(&nalgebra::Vector6::new(0.01, 0.0, 0.0, 0.0, 0.0, 0.0)),
            TwistFrame::Base,
            c(1),
        )
        .unwrap();
        let moved = CanFrame::standard(0x101, lin.data()).unwrap();
        assert!(matches!(
            Frame::decode(&moved),
            Err(Error::BadCrc { id: 0x101, .. })
        ));
    }

    #[test]
    fn decoder_refuses_invalid_markers_reserved_bits_and_bad_shapes() {
        let twist_with = |b: [u8; 7]| {
            let mut d = [0u8; 8];
            d[..7].copy_from_slice(&b);
            d[7] = frame_crc(0x100, &d[..7]);
            Frame::decode(&frame(0x100, d))
        };
        assert!(matches!(
            twist_with([0x00, 0x80, 0, 0, 0, 0, 0]),
            Err(Error::InvalidValue { signal: "VX", .. })
        ));
        assert!(matches!(
            twist_with([0, 0, 0, 0, 0, 0, 0x20]),
            Err(Error::InvalidValue {
                signal: "FRAME",
                raw: 2,
                ..
            })
        ));
        assert!(matches!(
            twist_with([0, 0, 0, 0, 0, 0, 0x40]),
            Err(Error::ReservedBits { byte: 6, .. })
        ));
        let short = CanFrame::standard(0x100, &[0; 7]).unwrap();
        assert!(matches!(
            Frame::decode(&short),
            Err(Error::WrongDlc { dlc: 7, .. })
        ));
        let rtr =
            CanFrame::new_remote(crate::util::frame::StandardId::new(0x100).unwrap(), 8).unwrap();
        assert!(matches!(
            Frame::decode(&rtr),
            Err(Error::RemoteFrame { .. })
        ));
        let ext = CanFrame::extended(0x100, &[0; 8]).unwrap();
        assert!(matches!(
            Frame::decode(&ext),
            Err(Error::UnknownId { extended: true, .. })
        ));
        assert!(matches!(
            Frame::decode(&frame(0x102, [0; 8])),
            Err(Error::UnknownId { id: 0x102, .. })
        ));
        // Joint angle 36000 (A0 8C) is out of range.
        let mut d = [0xA0, 0x8C, 0, 0, 0, 0, 0, 0];
        d[7] = frame_crc(0x181, &d[..7]);
        assert!(matches!(
            Frame::decode(&frame(0x181, d)),
            Err(Error::InvalidValue {
                signal: "Q1",
                raw: 36000,
                ..
            })
        ));
        // Control request 0 is invalid.
        let mut d = [0u8; 8];
        d[7] = frame_crc(0x104, &d[..7]);
        assert!(matches!(
            Frame::decode(&frame(0x104, d)),
            Err(Error::InvalidValue {
                signal: "REQUEST",
                ..
            })
        ));
    }

    #[test]
    fn encoder_refuses_non_finite_and_out_of_range_values() {
        let t = |v: f64| {
            encode_twist(
                &Twist::from_vector(&nalgebra::Vector6::new(v, 0.0, 0.0, 0.0, 0.0, 0.0)),
                TwistFrame::Base,
                c(0),
            )
        };
        assert!(t(3.2767).is_ok());
        assert!(matches!(
            t(3.2768),
            Err(Error::Unencodable { signal: "VX", .. })
        ));
        assert!(t(f64::NAN).is_err());
        assert!(t(f64::NEG_INFINITY).is_err());
        let jp = Frame::new(
            Message::JointPositions {
                group: JointGroup::Joints1To3,
                position_rad: Vector3::new(0.0, f64::NAN, 0.0),
            },
            c(0),
        );
        assert!(matches!(
            jp.encode(),
            Err(Error::Unencodable { signal: "Q2", .. })
        ));
        let jv = Frame::new(
            Message::JointVelocities {
                group: JointGroup::Joints4To6,
                velocity_radps: Vector3::new(0.0, 0.0, 6.0),
            },
            c(0),
        );
        assert!(matches!(
            jv.encode(),
            Err(Error::Unencodable {
                signal: "QD6",
                unit: "rad/s",
                ..
            })
        ));
        let ori = Frame::new(
            Message::ToolOrientation {
                rpy_rad: Vector3::new(0.0, 1.6, 0.0),
            },
            c(0),
        );
        assert!(ori.encode().is_err());
    }

    #[test]
    fn alive_counter_wraps_and_measures_deltas() {
        assert_eq!(c(15).next(), c(0));
        assert_eq!(c(1).delta_since(c(15)), 2);
        assert_eq!(c(3).delta_since(c(3)), 0);
        assert_eq!(c(2).delta_since(c(3)), 15);
        assert!(AliveCounter::new(16).is_none());
    }

    fn vec3(r: f64) -> impl Strategy<Value = Vector3<f64>> {
        (-r..=r, -r..=r, -r..=r).prop_map(|(a, b, c)| Vector3::new(a, b, c))
    }

    fn any_message() -> impl Strategy<Value = Message> {
        let group = prop_oneof![Just(JointGroup::Joints1To3), Just(JointGroup::Joints4To6)];
        prop_oneof![
            (vec3(3.2767), any::<bool>()).prop_map(|(v, tool)| Message::TwistLinear {
                linear_mps: v,
                frame: if tool {
                    TwistFrame::Tool
                } else {
                    TwistFrame::Base
                },
            }),
            vec3(32.767).prop_map(|v| Message::TwistAngular { angular_radps: v }),
            (1u8..=4).prop_map(|r| Message::Control(ControlRequest::from_raw(r).unwrap())),
            (0u8..=2, 0u8..4, 0u8..0x80, any::<[u8; 3]>()).prop_map(|(m, f, fl, r)| {
                Message::Status(Status {
                    mode: Mode::from_raw(m).unwrap(),
                    faults: Faults::from_bits(f).unwrap(),
                    flags: Flags::from_bits(fl).unwrap(),
                    rejected_crc: r[0],
                    rejected_counter: r[1],
                    rejected_format: r[2],
                })
            }),
            (group.clone(), vec3(100.0)).prop_map(|(g, v)| Message::JointPositions {
                group: g,
                position_rad: v,
            }),
            (group, vec3(5.7)).prop_map(|(g, v)| Message::JointVelocities {
                group: g,
                velocity_radps: v,
            }),
            vec3(3.2767).prop_map(|v| Message::ToolPosition { position_m: v }),
            (
                -core::f64::consts::PI..=core::f64::consts::PI,
                -core::f64::consts::FRAC_PI_2..=core::f64::consts::FRAC_PI_2,
                -core::f64::consts::PI..=core::f64::consts::PI
            )
                .prop_map(|(r, p, y)| Message::ToolOrientation {
                    rpy_rad: Vector3::new(r, p, y)
                }),
        ]
    }

    fn wrap_diff(a: f64, b: f64) -> f64 {
        let d = (a - b).rem_euclid(core::f64::consts::TAU);
        d.min(core::f64::consts::TAU - d)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(512))]

        #[test]
        fn decode_of_encode_is_identity_within_resolution(msg in any_message(), n in 0u8..16) {
            let f = Frame::new(msg, c(n));
            let dec = Frame::decode(&f.encode().unwrap()).unwrap();
            prop_assert_eq!(dec.counter, f.counter);
            let close = |a: &Vector3<f64>, b: &Vector3<f64>, tol: f64| (a - b).amax() <= tol;
            match (msg, dec.message) {
                (Message::TwistLinear { linear_mps: a, frame: fa },
                 Message::TwistLinear { linear_mps: b, frame: fb }) => {
                    prop_assert!(close(&a, &b, 0.5e-4 + 1e-12));
                    prop_assert_eq!(fa, fb);
                }
                (Message::TwistAngular { angular_radps: a },
                 Message::TwistAngular { angular_radps: b }) => {
                    prop_assert!(close(&a, &b, 0.5e-3 + 1e-12));
                }
                (Message::JointPositions { group: ga, position_rad: a },
                 Message::JointPositions { group: gb, position_rad: b }) => {
                    prop_assert_eq!(ga, gb);
                    for i in 0..3 {
                        prop_assert!(wrap_diff(a[i], b[i]) <= 0.005f64.to_radians() + 1e-9);
                        prop_assert!((0.0..core::f64::consts::TAU).contains(&b[i]));
                    }
                }
                (Message::JointVelocities { group: ga, velocity_radps: a },
                 Message::JointVelocities { group: gb, velocity_radps: b }) => {
                    prop_assert_eq!(ga, gb);
                    prop_assert!(close(&a, &b, 0.005f64.to_radians() + 1e-12));
                }
                (Message::ToolPosition { position_m: a },
                 Message::ToolPosition { position_m: b }) => {
                    prop_assert!(close(&a, &b, 0.5e-4 + 1e-12));
                }
                (Message::ToolOrientation { rpy_rad: a },
                 Message::ToolOrientation { rpy_rad: b }) => {
                    prop_assert!(close(&a, &b, 0.5e-4 + 1e-12));
                    let angle = rotation_from_rpy(&a).angle_to(&rotation_from_rpy(&b));
                    prop_assert!(angle < 2e-4, "rotation error {}", angle);
                }
                (a, b) => prop_assert_eq!(a, b),
            }
        }

        #[test]
        fn tool_orientation_of_any_rotation_round_trips(
            axis in vec3(1.0), angle in -3.2f64..3.2
        ) {
            let r = match nalgebra::Unit::try_new(axis, 1e-6) {
                Some(ax) => UnitQuaternion::from_axis_angle(&ax, angle),
                None => UnitQuaternion::identity(),
            };
            let f = Frame::new(Message::tool_orientation(&r), c(0));
            let dec = Frame::decode(&f.encode().unwrap()).unwrap();
            let Message::ToolOrientation { rpy_rad } = dec.message else {
                return Err(TestCaseError::fail("wrong kind"));
            };
            prop_assert!(rotation_from_rpy(&rpy_rad).angle_to(&r) < 2e-4);
        }

        #[test]
        fn any_bytes_decode_to_an_error_or_a_value_that_re_encodes_identically(
            idx in 0usize..10, mut d in any::<[u8; 8]>(), fix_crc in any::<bool>()
        ) {
            let id = MessageKind::ALL[idx].id();
            if fix_crc {
                d[7] = frame_crc(id, &d[..7]);
            }
            if let Ok(f) = Frame::decode(&frame(id, d)) {
                prop_assert_eq!(f.encode_payload().unwrap(), d);
            }
        }

        #[test]
        fn any_frame_shape_decodes_without_panicking(
            id in 0u16..0x800, len in 0usize..=8, d in any::<[u8; 8]>(), rtr in any::<bool>()
        ) {
            let f = if rtr {
                CanFrame::new_remote(crate::util::frame::StandardId::new(id).unwrap(), len).unwrap()
            } else {
                CanFrame::standard(id, &d[..len]).unwrap()
            };
            let r = Frame::decode(&f);
            if MessageKind::from_id(id).is_none() {
                let is_unknown = matches!(r, Err(Error::UnknownId { .. }));
                prop_assert!(is_unknown);
            }
        }
    }
}
