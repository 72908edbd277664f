//! ATI NETCANOEM force-torque interface board: its CAN protocol (pure codecs) and an
//! emulated firmware.
//!
//! # The protocol
//!
//! The board is polled; it never sends on its own. Every frame is a classic data frame with
//! an 11-bit identifier `(base << 4) | opcode`: a 7-bit base id (default 0x20, so the board
//! owns ids 0x200..=0x20F) and a 4-bit opcode. A reply comes back on the ids of the
//! *reply* opcodes, which share the block with the requests. Multi-byte fields are
//! big-endian; floats are IEEE-754 binary32.
//!
//! | Request (opcode, DLC, payload)  | Reply frames (opcode: DLC payload)                              |
//! |---------------------------------|-----------------------------------------------------------------|
//! | 0x0 READ_SG, 0, –               | 0x0: 8 `status u16, SG0, SG2, SG4`; 0x1: 6 `SG1, SG3, SG5` (i16) |
//! | 0x2 READ_MATRIX, 1, row 0..=5   | 0x2, 0x3, 0x4: 8 each, two f32: columns 0-1, 2-3, 4-5 of the row |
//! | 0x5 READ_SERIAL_NUMBER, 0, –    | 0x5: 8 ASCII characters                                          |
//! | 0x6 SET_ACTIVE_CALIBRATION, 1, index 0..=15 | 0x6: 1 the index                                     |
//! | 0x7 READ_COUNTS_PER_UNIT, 0, –  | 0x7: 8 `u32 counts per force unit, u32 counts per torque unit`   |
//! | 0x8 READ_UNIT_CODES, 0, –       | 0x8: 2 `force unit code, torque unit code`                       |
//! | 0x9 READ_ADC_VOLTAGE, 1, index 0..=7 | 0x9: 2 `u16` raw ADC reading                                |
//! | 0xC RESET, 0, –                 | none                                                             |
//! | 0xD SET_BASE_ID, 1, base 0..=0x7F | 0xD: 1 the new base (takes effect at the next reset)           |
//! | 0xE SET_BAUD_RATE, 1, divisor   | 0xE: 1 the divisor (bit rate 2 Mbit/s / (divisor + 1))           |
//! | 0xF READ_FIRMWARE_VERSION, 0, – | 0xF: 4 `major u8, minor u8, build u16`                           |
//!
//! Note the gauge order of the READ_SG reply: the first frame carries the even gauges, the
//! second the odd ones. Opcodes 0x1, 0x3, 0x4, 0xA and 0xB are not requests.
//!
//! # Units
//!
//! A row of the 6x6 calibration matrix `C` (rows Fx Fy Fz Tx Ty Tz, columns SG0..SG5) maps
//! gauge readings to output counts; dividing by the counts per unit gives the wrench:
//! `[F*cpf; T*cpt] = C * (sg - bias)`, where `bias` is the host's tare reading of the
//! gauges. See [`wrench_from_gauges`].
//!
//! # Status word
//!
//! The first READ_SG frame starts with a status word. This emulation sets these bits (the
//! numbering follows the Toyota Research Institute driver; the two saturation bits are
//! otherwise unused there and are this emulation's choice):
//!
//! | Bit | Meaning |
//! |-----|---------|
//! | 0   | watchdog reset: the board restarted (RESET); cleared once reported in a READ_SG reply |
//! | 6   | bad active calibration: the selected calibration slot is empty (only slot 0 holds one) |
//! | 9   | gauge saturated: a gauge reading of the latest sample is clipped at the int16 rail |
//! | 10  | range exceeded: the load of the latest sample exceeded the sensing range |
//! | 14  | CAN bus error: a reply was dropped because the transmit queue was full (latched until reset) |
//! | 15  | any error: set when any of bits 1..=14 is set |

use nalgebra::{Matrix6, Vector6};

use crate::ft::sensor;
use crate::ft::sensor::SampleClock;
use crate::util::ring::Ring;
use crate::{CanFrame, Device, Rng, SimTime, Wrench};

/// The base id the board uses out of the box (ids 0x200..=0x20F).
pub const DEFAULT_BASE_ID: u8 = 0x20;

/// The largest base id (7 bits).
pub const MAX_BASE_ID: u8 = 0x7F;

/// The 4-bit opcode in the low bits of a NETCANOEM identifier.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Opcode {
    /// READ_SG request; first reply frame (status, SG0, SG2, SG4).
    ReadSgA = 0x0,
    /// Second READ_SG reply frame (SG1, SG3, SG5).
    ReadSgB = 0x1,
    /// READ_MATRIX request; first reply frame (columns 0, 1).
    ReadMatrixA = 0x2,
    /// Second READ_MATRIX reply frame (columns 2, 3).
    ReadMatrixB = 0x3,
    /// Third READ_MATRIX reply frame (columns 4, 5).
    ReadMatrixC = 0x4,
    /// READ_SERIAL_NUMBER request and reply.
    ReadSerialNumber = 0x5,
    /// SET_ACTIVE_CALIBRATION request and reply.
    SetActiveCalibration = 0x6,
    /// READ_COUNTS_PER_UNIT request and reply.
    ReadCountsPerUnit = 0x7,
    /// READ_UNIT_CODES request and reply.
    ReadUnitCodes = 0x8,
    /// READ_ADC_VOLTAGE request and reply.
    ReadAdcVoltage = 0x9,
    /// RESET request (no reply).
    Reset = 0xC,
    /// SET_BASE_ID request and reply.
    SetBaseId = 0xD,
    /// SET_BAUD_RATE request and reply.
    SetBaudRate = 0xE,
    /// READ_FIRMWARE_VERSION request and reply.
    ReadFirmwareVersion = 0xF,
}

impl Opcode {
    /// The opcode for the low 4 bits of `raw`, or `None` for the unassigned 0xA and 0xB.
    pub fn from_bits(raw: u8) -> Option<Self> {
        use Opcode::*;
        Some(match raw & 0xF {
            0x0 => ReadSgA,
            0x1 => ReadSgB,
            0x2 => ReadMatrixA,
            0x3 => ReadMatrixB,
            0x4 => ReadMatrixC,
            0x5 => ReadSerialNumber,
            0x6 => SetActiveCalibration,
            0x7 => ReadCountsPerUnit,
            0x8 => ReadUnitCodes,
            0x9 => ReadAdcVoltage,
            0xC => Reset,
            0xD => SetBaseId,
            0xE => SetBaudRate,
            0xF => ReadFirmwareVersion,
            _ => return None,
        })
    }
}

/// The 11-bit identifier `(base << 4) | opcode`; `base` is masked to 7 bits.
pub fn can_id(base: u8, opcode: Opcode) -> u16 {
    (u16::from(base & MAX_BASE_ID) << 4) | opcode as u16
}

/// Why a NETCANOEM frame or conversion was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The frame's length does not match its opcode.
    #[error(
        "NETCANOEM opcode {opcode:#x}: DLC {dlc} where {expected} is required; send the documented payload length"
    )]
    WrongDlc {
        /// The opcode bits of the identifier.
        opcode: u8,
        /// The frame's DLC.
        dlc: u8,
        /// The DLC the opcode requires.
        expected: u8,
    },
    /// The opcode is not a request (or, when decoding a reply, not a reply).
    #[error("NETCANOEM opcode {opcode:#x} is not valid in this direction; see the opcode table")]
    UnknownOpcode {
        /// The opcode bits of the identifier.
        opcode: u8,
    },
    /// READ_MATRIX asked for a row outside 0..=5.
    #[error("NETCANOEM READ_MATRIX row {row} is out of range: rows are 0 (Fx) to 5 (Tz)")]
    RowOutOfRange {
        /// The requested row.
        row: u8,
    },
    /// A one-byte argument is out of range (calibration index > 15, base id > 0x7F, ADC
    /// index > 7).
    #[error(
        "NETCANOEM opcode {opcode:#x}: argument {value} is out of range; see the opcode table for the bounds"
    )]
    ArgumentOutOfRange {
        /// The opcode bits of the identifier.
        opcode: u8,
        /// The rejected argument.
        value: u8,
    },
    /// A remote (RTR) frame on one of the board's ids: the board only answers data frames.
    #[error("NETCANOEM ids take data frames only; a remote (RTR) frame was received")]
    RemoteFrame,
    /// A 29-bit identifier whose value lies in the board's id block: the board uses 11-bit ids.
    #[error(
        "NETCANOEM uses 11-bit identifiers; an extended (29-bit) frame was received on its id block"
    )]
    ExtendedId,
    /// A counts-per-unit divisor of zero makes the conversion meaningless.
    #[error("NETCANOEM counts per unit must be > 0; read them with READ_COUNTS_PER_UNIT first")]
    ZeroCountsPerUnit,
    /// The two frames given as a READ_SG reply are not one (wrong ids, order or lengths).
    #[error("frames are not a READ_SG reply pair (opcode 0x0 DLC 8, then opcode 0x1 DLC 6)")]
    NotAnSgReply,
}

/// Where a frame stands relative to one board's id block.
fn classify(base: u8, frame: &CanFrame) -> Result<Option<u8>, Error> {
    let block = u32::from(base & MAX_BASE_ID);
    let raw = frame.raw_id();
    if raw > 0x7FF || raw >> 4 != block {
        return Ok(None);
    }
    if frame.is_extended() {
        return Err(Error::ExtendedId);
    }
    if frame.is_remote() {
        return Err(Error::RemoteFrame);
    }
    Ok(Some((raw & 0xF) as u8))
}

fn check_dlc(opcode: u8, frame: &CanFrame, expected: u8) -> Result<(), Error> {
    if frame.dlc() == usize::from(expected) {
        Ok(())
    } else {
        Err(Error::WrongDlc {
            opcode,
            dlc: frame.dlc() as u8,
            expected,
        })
    }
}

fn frame(base: u8, opcode: Opcode, data: &[u8]) -> CanFrame {
    // Ids are at most 0x7FF and payloads at most 8 bytes by construction.
    CanFrame::standard(can_id(base, opcode), data)
        .unwrap_or_else(|| unreachable!("NETCANOEM ids fit 11 bits and payloads fit 8 bytes"))
}

/// A request from the host to the board.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Request {
    /// Read the status word and the six gauges.
    ReadSg,
    /// Read one row (0 = Fx .. 5 = Tz) of the active calibration matrix.
    ReadMatrix {
        /// Row 0..=5.
        row: u8,
    },
    /// Read the 8-character serial number.
    ReadSerialNumber,
    /// Select calibration slot 0..=15.
    SetActiveCalibration {
        /// Slot 0..=15.
        index: u8,
    },
    /// Read the counts per force and per torque unit.
    ReadCountsPerUnit,
    /// Read the force and torque unit codes.
    ReadUnitCodes,
    /// Read one diagnostic ADC channel 0..=7.
    ReadAdcVoltage {
        /// Channel 0..=7.
        index: u8,
    },
    /// Restart the board (no reply).
    Reset,
    /// Store a new base id 0..=0x7F, used from the next reset.
    SetBaseId {
        /// New base id.
        base: u8,
    },
    /// Set the CAN bit-rate divisor (2 Mbit/s / (divisor + 1)).
    SetBaudRate {
        /// Divisor.
        divisor: u8,
    },
    /// Read the firmware version.
    ReadFirmwareVersion,
}

impl Request {
    /// The request's opcode.
    pub fn opcode(&self) -> Opcode {
        use Opcode as O;
        match self {
            Request::ReadSg => O::ReadSgA,
            Request::ReadMatrix { .. } => O::ReadMatrixA,
            Request::ReadSerialNumber => O::ReadSerialNumber,
            Request::SetActiveCalibration { .. } => O::SetActiveCalibration,
            Request::ReadCountsPerUnit => O::ReadCountsPerUnit,
            Request::ReadUnitCodes => O::ReadUnitCodes,
            Request::ReadAdcVoltage { .. } => O::ReadAdcVoltage,
            Request::Reset => O::Reset,
            Request::SetBaseId { .. } => O::SetBaseId,
            Request::SetBaudRate { .. } => O::SetBaudRate,
            Request::ReadFirmwareVersion => O::ReadFirmwareVersion,
        }
    }

    /// Encodes the request for the board at `base`. Arguments are sent as given, so a
    /// test can build out-of-range requests.
    pub fn to_frame(&self, base: u8) -> CanFrame {
        let op = self.opcode();
        match *self {
            Request::ReadMatrix { row: b }
            | Request::SetActiveCalibration { index: b }
            | Request::ReadAdcVoltage { index: b }
            | Request::SetBaseId { base: b }
            | Request::SetBaudRate { divisor: b } => frame(base, op, &[b]),
            _ => frame(base, op, &[]),
        }
    }

    /// Decodes a frame as a request to the board at `base`: `Ok(None)` when the frame is
    /// not on the board's id block, an error when it is but is not a valid request.
    pub fn from_frame(base: u8, frame: &CanFrame) -> Result<Option<Self>, Error> {
        let Some(op_bits) = classify(base, frame)? else {
            return Ok(None);
        };
        use Opcode as O;
        let Some(op) = Opcode::from_bits(op_bits) else {
            return Err(Error::UnknownOpcode { opcode: op_bits });
        };
        let arg = |max: u8| -> Result<u8, Error> {
            check_dlc(op_bits, frame, 1)?;
            let v = frame.data()[0];
            if v > max {
                Err(Error::ArgumentOutOfRange {
                    opcode: op_bits,
                    value: v,
                })
            } else {
                Ok(v)
            }
        };
        let req = match op {
            O::ReadSgA => {
                check_dlc(op_bits, frame, 0)?;
                Request::ReadSg
            }
            O::ReadMatrixA => {
                check_dlc(op_bits, frame, 1)?;
                let row = frame.data()[0];
                if row > 5 {
                    return Err(Error::RowOutOfRange { row });
                }
                Request::ReadMatrix { row }
            }
            O::ReadSerialNumber => {
                check_dlc(op_bits, frame, 0)?;
                Request::ReadSerialNumber
            }
            O::SetActiveCalibration => Request::SetActiveCalibration { index: arg(15)? },
            O::ReadCountsPerUnit => {
                check_dlc(op_bits, frame, 0)?;
                Request::ReadCountsPerUnit
            }
            O::ReadUnitCodes => {
                check_dlc(op_bits, frame, 0)?;
                Request::ReadUnitCodes
            }
            O::ReadAdcVoltage => Request::ReadAdcVoltage { index: arg(7)? },
            O::Reset => {
                check_dlc(op_bits, frame, 0)?;
                Request::Reset
            }
            O::SetBaseId => Request::SetBaseId {
                base: arg(MAX_BASE_ID)?,
            },
            O::SetBaudRate => Request::SetBaudRate { divisor: arg(255)? },
            O::ReadFirmwareVersion => {
                check_dlc(op_bits, frame, 0)?;
                Request::ReadFirmwareVersion
            }
            O::ReadSgB | O::ReadMatrixB | O::ReadMatrixC => {
                return Err(Error::UnknownOpcode { opcode: op_bits });
            }
        };
        Ok(Some(req))
    }
}

/// One reply frame from the board.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Response {
    /// First READ_SG frame: status word and gauges 0, 2, 4.
    SgA {
        /// Status word (see the module docs).
        status: u16,
        /// Gauges `[SG0, SG2, SG4]`.
        even_gauges: [i16; 3],
    },
    /// Second READ_SG frame: gauges 1, 3, 5.
    SgB {
        /// Gauges `[SG1, SG3, SG5]`.
        odd_gauges: [i16; 3],
    },
    /// One third of a calibration-matrix row.
    MatrixPart {
        /// 0, 1 or 2: columns `2*part` and `2*part + 1`.
        part: u8,
        /// The two coefficients.
        coefficients: [f32; 2],
    },
    /// The serial number.
    SerialNumber([u8; 8]),
    /// The active calibration slot.
    ActiveCalibration {
        /// Slot 0..=15.
        index: u8,
    },
    /// Counts per unit.
    CountsPerUnit {
        /// Output counts per force unit.
        counts_per_force: u32,
        /// Output counts per torque unit.
        counts_per_torque: u32,
    },
    /// Unit codes.
    UnitCodes {
        /// Force unit code.
        force: u8,
        /// Torque unit code.
        torque: u8,
    },
    /// A diagnostic ADC reading.
    AdcVoltage {
        /// Raw 12-bit reading.
        value: u16,
    },
    /// The stored base id.
    BaseId {
        /// Base id 0..=0x7F.
        base: u8,
    },
    /// The stored bit-rate divisor.
    BaudRate {
        /// Divisor.
        divisor: u8,
    },
    /// The firmware version.
    FirmwareVersion {
        /// Major version.
        major: u8,
        /// Minor version.
        minor: u8,
        /// Build number.
        build: u16,
    },
}

/// A gauge reading rounded to the nearest count (halves away from zero) and saturated to
/// `i16`, and whether it had to be clipped (out of range, or NaN, which reads 0). The same as
/// `x.round().clamp(-32768, 32767)`, without the library `round` call (x86-64's baseline has
/// no rounding instruction): in range, `x` truncated by an integer conversion is exact and
/// so is the fraction left over.
#[inline]
fn gauge_count(x: f64) -> (i16, bool) {
    if x >= 32767.5 {
        (i16::MAX, true)
    } else if x <= -32768.5 {
        (i16::MIN, true)
    } else if x.is_nan() {
        (0, true)
    } else {
        let t = x as i32;
        let frac = x - f64::from(t);
        let r = if frac >= 0.5 {
            t + 1
        } else if frac <= -0.5 {
            t - 1
        } else {
            t
        };
        // -32768 <= r <= 32767 here.
        (r as i16, false)
    }
}

fn be_i16(d: &[u8], at: usize) -> i16 {
    i16::from_be_bytes([d[at], d[at + 1]])
}

fn be_u32(d: &[u8], at: usize) -> u32 {
    u32::from_be_bytes([d[at], d[at + 1], d[at + 2], d[at + 3]])
}

impl Response {
    /// Encodes the reply for the board at `base`.
    pub fn to_frame(&self, base: u8) -> CanFrame {
        use Opcode as O;
        match *self {
            Response::SgA {
                status,
                even_gauges: g,
            } => {
                let mut d = [0u8; 8];
                d[0..2].copy_from_slice(&status.to_be_bytes());
                for (i, v) in g.iter().enumerate() {
                    d[2 + 2 * i..4 + 2 * i].copy_from_slice(&v.to_be_bytes());
                }
                frame(base, O::ReadSgA, &d)
            }
            Response::SgB { odd_gauges: g } => {
                let mut d = [0u8; 6];
                for (i, v) in g.iter().enumerate() {
                    d[2 * i..2 + 2 * i].copy_from_slice(&v.to_be_bytes());
                }
                frame(base, O::ReadSgB, &d)
            }
            Response::MatrixPart { part, coefficients } => {
                let op = match part {
                    0 => O::ReadMatrixA,
                    1 => O::ReadMatrixB,
                    _ => O::ReadMatrixC,
                };
                let mut d = [0u8; 8];
                d[0..4].copy_from_slice(&coefficients[0].to_be_bytes());
                d[4..8].copy_from_slice(&coefficients[1].to_be_bytes());
                frame(base, op, &d)
            }
            Response::SerialNumber(s) => frame(base, O::ReadSerialNumber, &s),
            Response::ActiveCalibration { index } => frame(base, O::SetActiveCalibration, &[index]),
            Response::CountsPerUnit {
                counts_per_force,
                counts_per_torque,
            } => {
                let mut d = [0u8; 8];
                d[0..4].copy_from_slice(&counts_per_force.to_be_bytes());
                d[4..8].copy_from_slice(&counts_per_torque.to_be_bytes());
                frame(base, O::ReadCountsPerUnit, &d)
            }
            Response::UnitCodes { force, torque } => {
                frame(base, O::ReadUnitCodes, &[force, torque])
            }
            Response::AdcVoltage { value } => frame(base, O::ReadAdcVoltage, &value.to_be_bytes()),
            Response::BaseId { base: b } => frame(base, O::SetBaseId, &[b]),
            Response::BaudRate { divisor } => frame(base, O::SetBaudRate, &[divisor]),
            Response::FirmwareVersion {
                major,
                minor,
                build,
            } => {
                let b = build.to_be_bytes();
                frame(base, O::ReadFirmwareVersion, &[major, minor, b[0], b[1]])
            }
        }
    }

    /// Decodes a frame as a reply from the board at `base`: `Ok(None)` when the frame is not
    /// on the board's id block, an error when it is but is not a valid reply (requests,
    /// which share the ids, fail with [`Error::WrongDlc`]).
    pub fn from_frame(base: u8, frame: &CanFrame) -> Result<Option<Self>, Error> {
        let Some(op_bits) = classify(base, frame)? else {
            return Ok(None);
        };
        use Opcode as O;
        let Some(op) = Opcode::from_bits(op_bits) else {
            return Err(Error::UnknownOpcode { opcode: op_bits });
        };
        let d = frame.data();
        let r = match op {
            O::ReadSgA => {
                check_dlc(op_bits, frame, 8)?;
                Response::SgA {
                    status: u16::from_be_bytes([d[0], d[1]]),
                    even_gauges: [be_i16(d, 2), be_i16(d, 4), be_i16(d, 6)],
                }
            }
            O::ReadSgB => {
                check_dlc(op_bits, frame, 6)?;
                Response::SgB {
                    odd_gauges: [be_i16(d, 0), be_i16(d, 2), be_i16(d, 4)],
                }
            }
            O::ReadMatrixA | O::ReadMatrixB | O::ReadMatrixC => {
                check_dlc(op_bits, frame, 8)?;
                Response::MatrixPart {
                    part: op_bits - 2,
                    coefficients: [f32::from_bits(be_u32(d, 0)), f32::from_bits(be_u32(d, 4))],
                }
            }
            O::ReadSerialNumber => {
                check_dlc(op_bits, frame, 8)?;
                let mut s = [0u8; 8];
                s.copy_from_slice(d);
                Response::SerialNumber(s)
            }
            O::SetActiveCalibration => {
                check_dlc(op_bits, frame, 1)?;
                Response::ActiveCalibration { index: d[0] }
            }
            O::ReadCountsPerUnit => {
                check_dlc(op_bits, frame, 8)?;
                Response::CountsPerUnit {
                    counts_per_force: be_u32(d, 0),
                    counts_per_torque: be_u32(d, 4),
                }
            }
            O::ReadUnitCodes => {
                check_dlc(op_bits, frame, 2)?;
                Response::UnitCodes {
                    force: d[0],
                    torque: d[1],
                }
            }
            O::ReadAdcVoltage => {
                check_dlc(op_bits, frame, 2)?;
                Response::AdcVoltage {
                    value: u16::from_be_bytes([d[0], d[1]]),
                }
            }
            O::SetBaseId => {
                check_dlc(op_bits, frame, 1)?;
                Response::BaseId { base: d[0] }
            }
            O::SetBaudRate => {
                check_dlc(op_bits, frame, 1)?;
                Response::BaudRate { divisor: d[0] }
            }
            O::ReadFirmwareVersion => {
                check_dlc(op_bits, frame, 4)?;
                Response::FirmwareVersion {
                    major: d[0],
                    minor: d[1],
                    build: u16::from_be_bytes([d[2], d[3]]),
                }
            }
            O::Reset => return Err(Error::UnknownOpcode { opcode: op_bits }),
        };
        Ok(Some(r))
    }
}

/// A complete READ_SG reading: the status word and gauges SG0..SG5 in natural order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SgReading {
    /// Status word (see [`StatusWord`]).
    pub status: u16,
    /// Gauges `[SG0 .. SG5]`.
    pub gauges: [i16; 6],
}

impl SgReading {
    /// The two reply frames, in the order the board sends them.
    pub fn to_frames(&self, base: u8) -> [CanFrame; 2] {
        let g = self.gauges;
        [
            Response::SgA {
                status: self.status,
                even_gauges: [g[0], g[2], g[4]],
            }
            .to_frame(base),
            Response::SgB {
                odd_gauges: [g[1], g[3], g[5]],
            }
            .to_frame(base),
        ]
    }

    /// Rebuilds a reading from the two reply frames (first the opcode-0 frame, then the
    /// opcode-1 frame).
    pub fn from_frames(base: u8, a: &CanFrame, b: &CanFrame) -> Result<Self, Error> {
        match (
            Response::from_frame(base, a)?,
            Response::from_frame(base, b)?,
        ) {
            (
                Some(Response::SgA {
                    status,
                    even_gauges: e,
                }),
                Some(Response::SgB { odd_gauges: o }),
            ) => Ok(SgReading {
                status,
                gauges: [e[0], o[0], e[1], o[1], e[2], o[2]],
            }),
            _ => Err(Error::NotAnSgReply),
        }
    }
}

/// The status word of a READ_SG reply, with the bits this emulation sets (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StatusWord(pub u16);

impl StatusWord {
    /// Bit 0: the board restarted since the last READ_SG reply.
    pub const WATCHDOG_RESET: u16 = 1 << 0;
    /// Bit 6: the active calibration slot is empty.
    pub const BAD_ACTIVE_CALIBRATION: u16 = 1 << 6;
    /// Bit 9: a gauge of the latest sample is clipped at the int16 rail.
    pub const GAUGE_SATURATED: u16 = 1 << 9;
    /// Bit 10: the latest sample exceeded the sensing range.
    pub const RANGE_EXCEEDED: u16 = 1 << 10;
    /// Bit 14: a reply was dropped (transmit queue full); latched until reset.
    pub const CAN_BUS_ERROR: u16 = 1 << 14;
    /// Bit 15: any of bits 1..=14.
    pub const ANY_ERROR: u16 = 1 << 15;

    /// True when every bit of `mask` is set.
    pub fn contains(self, mask: u16) -> bool {
        self.0 & mask == mask
    }
}

/// One calibration: the 6x6 matrix and the counts per unit (see the module docs).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Calibration {
    /// Rows Fx Fy Fz Tx Ty Tz, columns SG0..SG5: output counts per gauge count. Default: a
    /// diagonally dominant matrix with 10000 on the force and 1000 on the torque diagonal
    /// and up to 2 % cross-coupling, so ±30000 gauge counts span about ±300 N and ±30 N m.
    /// Bounds: every entry finite with magnitude `<= 1e9`; the matrix must have full rank
    /// (smallest/largest singular value `> 1e-6`).
    pub matrix: [[f32; 6]; 6],
    /// Output counts per newton. Default 1_000_000. Bounds: `1..=u32::MAX`.
    pub counts_per_force: u32,
    /// Output counts per newton-metre. Default 1_000_000. Bounds: `1..=u32::MAX`.
    pub counts_per_torque: u32,
}

impl Default for Calibration {
    fn default() -> Self {
        Calibration {
            matrix: [
                [10000.0, 120.0, -85.0, 40.0, -210.0, 15.0],
                [-95.0, 10050.0, 60.0, 180.0, -30.0, -70.0],
                [35.0, -40.0, 9900.0, -25.0, 55.0, 90.0],
                [4.0, -12.0, 3.0, 1000.0, 9.0, -6.0],
                [11.0, 2.5, -7.0, -8.0, 1010.0, 5.0],
                [-3.0, 6.0, 8.5, 4.0, -2.0, 995.0],
            ],
            counts_per_force: 1_000_000,
            counts_per_torque: 1_000_000,
        }
    }
}

impl Calibration {
    /// The matrix in `f64`.
    pub fn matrix_f64(&self) -> Matrix6<f64> {
        Matrix6::from_fn(|r, c| f64::from(self.matrix[r][c]))
    }

    /// Checks the documented bounds; returns the inverse of the matrix.
    pub fn validate(&self) -> Result<Matrix6<f64>, sensor::ConfigError> {
        if self
            .matrix
            .iter()
            .flatten()
            .any(|x| !x.is_finite() || x.abs() > 1e9)
        {
            return Err(sensor::ConfigError::out_of_bounds(
                "calibration.matrix",
                self.matrix,
                "every entry finite with magnitude <= 1e9",
            ));
        }
        if self.counts_per_force == 0 {
            return Err(sensor::ConfigError::out_of_bounds(
                "calibration.counts_per_force",
                self.counts_per_force,
                "1..=4294967295",
            ));
        }
        if self.counts_per_torque == 0 {
            return Err(sensor::ConfigError::out_of_bounds(
                "calibration.counts_per_torque",
                self.counts_per_torque,
                "1..=4294967295",
            ));
        }
        let m = self.matrix_f64();
        let sv = m.singular_values();
        let (lo, hi) = sv.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), &s| {
            (lo.min(s), hi.max(s))
        });
        let ratio = if hi > 0.0 { lo / hi } else { 0.0 };
        match m.try_inverse() {
            Some(inv) if ratio > 1e-6 => Ok(inv),
            _ => Err(sensor::ConfigError::CalibrationNotInvertible { ratio }),
        }
    }
}

/// Host-side conversion of a gauge reading to a wrench:
/// `[F*cpf; T*cpt] = C * (gauges - gauge_bias)`, forces divided by `counts_per_force`,
/// moments by `counts_per_torque`. `gauge_bias` is the host's tare reading (zeros for none).
/// Pure; errors only when a counts-per-unit value is zero.
pub fn wrench_from_gauges(
    gauges: &[i16; 6],
    gauge_bias: &[f64; 6],
    calibration: &Calibration,
) -> Result<Wrench, Error> {
    if calibration.counts_per_force == 0 || calibration.counts_per_torque == 0 {
        return Err(Error::ZeroCountsPerUnit);
    }
    let sg = Vector6::from_fn(|i, _| f64::from(gauges[i]) - gauge_bias[i]);
    let mut counts = calibration.matrix_f64() * sg;
    let cpf = f64::from(calibration.counts_per_force);
    let cpt = f64::from(calibration.counts_per_torque);
    for i in 0..3 {
        counts[i] /= cpf;
        counts[i + 3] /= cpt;
    }
    Ok(Wrench::from_vector(&counts))
}

/// Configuration of the emulated NETCANOEM board.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Base id at power-up. Default 0x20 (ids 0x200..=0x20F). Bounds: `0..=0x7F`.
    pub base_id: u8,
    /// Serial number. Default `"FT012345"`. Bounds: exactly 8 printable ASCII characters.
    pub serial_number: String,
    /// Firmware major version. Default 2. Any value.
    pub firmware_major: u8,
    /// Firmware minor version. Default 1. Any value.
    pub firmware_minor: u8,
    /// Firmware build number. Default 300. Any value.
    pub firmware_build: u16,
    /// Force unit code of READ_UNIT_CODES. Default 2 (newton in ATI's 1-based list 1 lbf,
    /// 2 N, 3 klbf, 4 kN, 5 kgf, 6 gf; whether the board counts from 0 or 1 is not
    /// documented publicly). Bounds: `0..=6`.
    pub force_unit_code: u8,
    /// Torque unit code. Default 3 (newton-metre in the 1-based list 1 lbf-in, 2 lbf-ft,
    /// 3 N m, 4 N mm, 5 kgf cm, 6 kN m). Bounds: `0..=6`.
    pub torque_unit_code: u8,
    /// The calibration in slot 0 (the other 15 slots are empty).
    pub calibration: Calibration,
    /// Time after a RESET during which the board ignores frames while it reboots (ms).
    /// Default 10. Bounds: `0..=5000`.
    pub reset_time_ms: u32,
    /// The sensor imperfections and the internal sample rate (default 1 kHz).
    pub sensor: sensor::Config,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            base_id: DEFAULT_BASE_ID,
            serial_number: "FT012345".into(),
            firmware_major: 2,
            firmware_minor: 1,
            firmware_build: 300,
            force_unit_code: 2,
            torque_unit_code: 3,
            calibration: Calibration::default(),
            reset_time_ms: 10,
            sensor: sensor::Config::default(),
        }
    }
}

impl Config {
    /// Checks every field against its documented bounds.
    pub fn validate(&self) -> Result<(), sensor::ConfigError> {
        self.checked().map(|_| ())
    }

    fn checked(&self) -> Result<([u8; 8], Matrix6<f64>), sensor::ConfigError> {
        if self.base_id > MAX_BASE_ID {
            return Err(sensor::ConfigError::out_of_bounds(
                "base_id",
                self.base_id,
                "0..=0x7F",
            ));
        }
        let s = self.serial_number.as_bytes();
        if s.len() != 8 || !s.iter().all(|c| (0x20..=0x7E).contains(c)) {
            return Err(sensor::ConfigError::out_of_bounds(
                "serial_number",
                &self.serial_number,
                "exactly 8 printable ASCII characters",
            ));
        }
        if self.force_unit_code > 6 {
            return Err(sensor::ConfigError::out_of_bounds(
                "force_unit_code",
                self.force_unit_code,
                "0..=6",
            ));
        }
        if self.torque_unit_code > 6 {
            return Err(sensor::ConfigError::out_of_bounds(
                "torque_unit_code",
                self.torque_unit_code,
                "0..=6",
            ));
        }
        if self.reset_time_ms > 5000 {
            return Err(sensor::ConfigError::out_of_bounds(
                "reset_time_ms",
                self.reset_time_ms,
                "0..=5000 ms",
            ));
        }
        self.sensor.validate()?;
        let inv = self.calibration.validate()?;
        let mut serial = [0u8; 8];
        serial.copy_from_slice(s);
        Ok((serial, inv))
    }
}

/// Counters of the emulated board, readable by the host at any time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Status {
    /// Frames on the board's ids with a DLC that does not fit the opcode.
    pub wrong_dlc: u64,
    /// Frames on the board's ids whose opcode is not a request.
    pub unknown_opcode: u64,
    /// READ_MATRIX requests for a row outside 0..=5.
    pub row_out_of_range: u64,
    /// Requests with an out-of-range argument (calibration slot, base id, ADC channel).
    pub argument_out_of_range: u64,
    /// Remote (RTR) frames on the board's ids.
    pub remote_frames: u64,
    /// Extended-id frames whose 29-bit value lies in the board's id block.
    pub extended_ids: u64,
    /// Frames on the board's ids that arrived while it was rebooting after a RESET.
    pub dropped_while_resetting: u64,
    /// Replies dropped because the transmit queue was full.
    pub tx_overflows: u64,
    /// Valid requests handled (RESET included).
    pub requests_served: u64,
    /// RESET requests handled.
    pub resets: u64,
    /// Sensor samples taken.
    pub samples: u64,
    /// Samples skipped because time jumped far ahead between calls.
    pub skipped_samples: u64,
    /// Samples in which at least one gauge clipped at the int16 rail.
    pub gauge_saturations: u64,
    /// Samples in which the load exceeded the sensing range.
    pub range_exceedances: u64,
}

impl Status {
    /// Total invalid frames on the board's ids (every kind above `dropped_while_resetting`).
    pub fn invalid_frames(&self) -> u64 {
        self.wrong_dlc
            + self.unknown_opcode
            + self.row_out_of_range
            + self.argument_out_of_range
            + self.remote_frames
            + self.extended_ids
    }
}

/// Capacity of the board's transmit queue, in frames.
const TX_CAPACITY: usize = 16;

/// The emulated NETCANOEM board: a [`Device`] on the CAN bus.
///
/// Feed it the true wrench with [`NetCanOem::set_load`]. At its sample rate it samples the
/// [`sensor::Model`], turns the measured wrench into gauge readings through the inverse of
/// its calibration matrix, rounds them to int16 and clips them at the rails. A READ_SG
/// request is answered with the latest sample: samples due up to the request's `now` are
/// taken first. Replies go into a 16-frame queue drained by [`Device::poll_transmit`]; a
/// reply that does not fit is dropped whole and counted.
#[derive(Debug, Clone)]
pub struct NetCanOem {
    config: Config,
    serial: [u8; 8],
    cal_inverse: Matrix6<f64>,
    base_id: u8,
    pending_base_id: u8,
    baud_divisor: u8,
    active_calibration: u8,
    model: sensor::Model,
    clock: SampleClock,
    load: Wrench,
    latest_sample: sensor::Sample,
    gauges: [i16; 6],
    gauge_saturated: bool,
    watchdog_reset: bool,
    can_error: bool,
    rebooting_until: Option<SimTime>,
    tx: Ring<CanFrame, TX_CAPACITY>,
    status: Status,
}

impl NetCanOem {
    /// A board configured by `config`, drawing noise from `rng`. Fails when the config is
    /// out of bounds.
    pub fn new(config: &Config, rng: Rng) -> Result<Self, sensor::ConfigError> {
        let (serial, cal_inverse) = config.checked()?;
        let model = sensor::Model::new(&config.sensor, rng)?;
        let clock = SampleClock::new(model.sample_period_ns());
        Ok(NetCanOem {
            config: config.clone(),
            serial,
            cal_inverse,
            base_id: config.base_id,
            pending_base_id: config.base_id,
            baud_divisor: 0,
            active_calibration: 0,
            model,
            clock,
            load: Wrench::zero(),
            latest_sample: sensor::Sample::default(),
            gauges: [0; 6],
            gauge_saturated: false,
            watchdog_reset: false,
            can_error: false,
            rebooting_until: None,
            tx: Ring::new(),
            status: Status::default(),
        })
    }

    /// Sets the true wrench (environment on tool, sensor frame, N and N m) the next samples
    /// measure. Non-finite components are read as zero and flagged (range exceeded).
    pub fn set_load(&mut self, wrench_sensor: &Wrench) {
        self.load = *wrench_sensor;
    }

    /// The counters.
    pub fn status(&self) -> &Status {
        &self.status
    }

    /// The status word the next READ_SG reply would carry.
    pub fn status_word(&self) -> StatusWord {
        let mut w = 0u16;
        if self.watchdog_reset {
            w |= StatusWord::WATCHDOG_RESET;
        }
        if self.active_calibration != 0 {
            w |= StatusWord::BAD_ACTIVE_CALIBRATION;
        }
        if self.gauge_saturated {
            w |= StatusWord::GAUGE_SATURATED;
        }
        if self.latest_sample.any_saturated() {
            w |= StatusWord::RANGE_EXCEEDED;
        }
        if self.can_error {
            w |= StatusWord::CAN_BUS_ERROR;
        }
        if w & 0x7FFE != 0 {
            w |= StatusWord::ANY_ERROR;
        }
        StatusWord(w)
    }

    /// The gauges and status word a READ_SG request would return now.
    pub fn latest_reading(&self) -> SgReading {
        SgReading {
            status: self.status_word().0,
            gauges: self.gauges,
        }
    }

    /// The latest sensor sample before conversion to gauges (for recording ground truth).
    pub fn latest_sample(&self) -> &sensor::Sample {
        &self.latest_sample
    }

    /// The base id in use (changed by SET_BASE_ID only after a RESET).
    pub fn base_id(&self) -> u8 {
        self.base_id
    }

    /// The bit-rate divisor last set by SET_BAUD_RATE (informational; the bus decides).
    pub fn baud_divisor(&self) -> u8 {
        self.baud_divisor
    }

    /// The active calibration slot.
    pub fn active_calibration(&self) -> u8 {
        self.active_calibration
    }

    /// The configuration the board was built from.
    pub fn config(&self) -> &Config {
        &self.config
    }

    fn advance_to(&mut self, now: SimTime) {
        let due = self.clock.due(now);
        self.status.skipped_samples = self.clock.skipped();
        for _ in 0..due {
            self.take_sample();
        }
    }

    fn take_sample(&mut self) {
        let s = self.model.sample(&self.load);
        self.status.samples += 1;
        if s.any_saturated() {
            self.status.range_exceedances += 1;
        }
        let mut counts = s.wrench.to_vector();
        let cpf = f64::from(self.config.calibration.counts_per_force);
        let cpt = f64::from(self.config.calibration.counts_per_torque);
        for i in 0..3 {
            counts[i] *= cpf;
            counts[i + 3] *= cpt;
        }
        let sg = self.cal_inverse * counts;
        let mut clipped = false;
        for (g, &x) in self.gauges.iter_mut().zip(sg.iter()) {
            let (count, clip) = gauge_count(x);
            *g = count;
            clipped |= clip;
        }
        if clipped {
            self.status.gauge_saturations += 1;
        }
        self.gauge_saturated = clipped;
        self.latest_sample = s;
    }

    fn reply(&mut self, frames: &[CanFrame]) {
        if !self.tx.push_all(frames) {
            self.status.tx_overflows += 1;
            self.can_error = true;
        }
    }

    fn count_error(&mut self, e: Error) {
        let s = &mut self.status;
        match e {
            Error::WrongDlc { .. } => s.wrong_dlc += 1,
            Error::UnknownOpcode { .. } => s.unknown_opcode += 1,
            Error::RowOutOfRange { .. } => s.row_out_of_range += 1,
            Error::ArgumentOutOfRange { .. } => s.argument_out_of_range += 1,
            Error::RemoteFrame => s.remote_frames += 1,
            Error::ExtendedId => s.extended_ids += 1,
            // Not produced by request decoding; counted as an unknown opcode to stay total.
            Error::ZeroCountsPerUnit | Error::NotAnSgReply => s.unknown_opcode += 1,
        }
    }

    fn serve(&mut self, now: SimTime, req: Request) {
        self.status.requests_served += 1;
        let base = self.base_id;
        match req {
            Request::ReadSg => {
                let reading = self.latest_reading();
                let frames = reading.to_frames(base);
                let before = self.status.tx_overflows;
                self.reply(&frames);
                if self.status.tx_overflows == before {
                    self.watchdog_reset = false;
                }
            }
            Request::ReadMatrix { row } => {
                let r = if self.active_calibration == 0 {
                    self.config.calibration.matrix[usize::from(row)]
                } else {
                    [0.0; 6]
                };
                let frames: [CanFrame; 3] = core::array::from_fn(|part| {
                    Response::MatrixPart {
                        part: part as u8,
                        coefficients: [r[2 * part], r[2 * part + 1]],
                    }
                    .to_frame(base)
                });
                self.reply(&frames);
            }
            Request::ReadSerialNumber => {
                self.reply(&[Response::SerialNumber(self.serial).to_frame(base)]);
            }
            Request::SetActiveCalibration { index } => {
                self.active_calibration = index;
                self.reply(&[Response::ActiveCalibration { index }.to_frame(base)]);
            }
            Request::ReadCountsPerUnit => {
                let c = &self.config.calibration;
                let f = Response::CountsPerUnit {
                    counts_per_force: c.counts_per_force,
                    counts_per_torque: c.counts_per_torque,
                }
                .to_frame(base);
                self.reply(&[f]);
            }
            Request::ReadUnitCodes => {
                let f = Response::UnitCodes {
                    force: self.config.force_unit_code,
                    torque: self.config.torque_unit_code,
                }
                .to_frame(base);
                self.reply(&[f]);
            }
            Request::ReadAdcVoltage { index } => {
                // Healthy mid-scale readings of a 12-bit ADC, one fixed value per channel.
                const ADC: [u16; 8] = [2048, 2050, 2046, 2049, 2047, 2051, 2045, 2048];
                let value = ADC[usize::from(index & 7)];
                self.reply(&[Response::AdcVoltage { value }.to_frame(base)]);
            }
            Request::Reset => {
                self.status.resets += 1;
                self.tx.clear();
                self.base_id = self.pending_base_id;
                self.active_calibration = 0;
                self.can_error = false;
                self.watchdog_reset = true;
                let boot = core::time::Duration::from_millis(u64::from(self.config.reset_time_ms));
                self.rebooting_until = Some(now + boot);
            }
            Request::SetBaseId { base: new } => {
                self.pending_base_id = new;
                self.reply(&[Response::BaseId { base: new }.to_frame(base)]);
            }
            Request::SetBaudRate { divisor } => {
                self.baud_divisor = divisor;
                self.reply(&[Response::BaudRate { divisor }.to_frame(base)]);
            }
            Request::ReadFirmwareVersion => {
                let f = Response::FirmwareVersion {
                    major: self.config.firmware_major,
                    minor: self.config.firmware_minor,
                    build: self.config.firmware_build,
                }
                .to_frame(base);
                self.reply(&[f]);
            }
        }
    }
}

impl Device for NetCanOem {
    fn handle_frame(&mut self, now: SimTime, frame: &CanFrame) {
        self.advance_to(now);
        let rebooting = matches!(self.rebooting_until, Some(t) if now < t);
        match Request::from_frame(self.base_id, frame) {
            Ok(None) => {}
            _ if rebooting => self.status.dropped_while_resetting += 1,
            Ok(Some(req)) => self.serve(now, req),
            Err(e) => self.count_error(e),
        }
    }

    fn handle_tick(&mut self, now: SimTime) {
        self.advance_to(now);
        if matches!(self.rebooting_until, Some(t) if now >= t) {
            self.rebooting_until = None;
        }
    }

    fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.tx.pop()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gauge_count_is_round_then_saturate() {
        let reference = |x: f64| {
            let r = x.round();
            let c = r.clamp(f64::from(i16::MIN), f64::from(i16::MAX));
            (c as i16, c != r || !r.is_finite())
        };
        let mut xs = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.5,
            -1.5,
            2.5,
            0.49999999999999994,
            -0.49999999999999994,
            32766.5,
            32767.0,
            32767.49999999999,
            32767.5,
            32768.0,
            -32767.5,
            -32768.0,
            -32768.49999999999,
            -32768.5,
            -32769.0,
            1e300,
            -1e300,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
        ];
        let mut rng = crate::Rng::seed_from_u64(4);
        for _ in 0..100_000 {
            xs.push(rng.uniform_range(-40_000.0, 40_000.0));
            // exact halves and their neighbours one ulp away
            let h = (rng.uniform_range(-33_000.0, 33_000.0)).floor() + 0.5;
            let b = h.to_bits();
            xs.extend([h, f64::from_bits(b + 1), f64::from_bits(b - 1)]);
        }
        for x in xs {
            assert_eq!(gauge_count(x), reference(x), "x = {x:e}");
        }
    }
    use crate::Rng;
    use nalgebra::Vector3;
    use proptest::prelude::*;

    fn std(raw: u16, data: &[u8]) -> CanFrame {
        CanFrame::standard(raw, data).unwrap()
    }

    fn wrench(f: [f64; 3], t: [f64; 3]) -> Wrench {
        Wrench {
            force_n: Vector3::from(f),
            torque_nm: Vector3::from(t),
        }
    }

    fn ideal_config() -> Config {
        Config {
            sensor: sensor::Config::ideal(),
            ..Config::default()
        }
    }

    fn drain(dev: &mut NetCanOem) -> Vec<CanFrame> {
        core::iter::from_fn(|| dev.poll_transmit()).collect()
    }

    // ---- codec: byte literals derived by hand from the documented layout ----

    #[test]
    fn ids_are_base_shifted_by_four_or_opcode() {
        assert_eq!(can_id(0x20, Opcode::ReadSgA), 0x200);
        assert_eq!(can_id(0x20, Opcode::ReadFirmwareVersion), 0x20F);
        assert_eq!(can_id(0x7F, Opcode::ReadFirmwareVersion), 0x7FF);
        assert_eq!(can_id(0x0A, Opcode::Reset), 0x0AC);
    }

    #[test]
    fn requests_encode_to_documented_frames() {
        use Request as R;
        let cases: [(R, u16, &[u8]); 11] = [
            (R::ReadSg, 0x200, &[]),
            (R::ReadMatrix { row: 2 }, 0x202, &[0x02]),
            (R::ReadSerialNumber, 0x205, &[]),
            (R::SetActiveCalibration { index: 3 }, 0x206, &[0x03]),
            (R::ReadCountsPerUnit, 0x207, &[]),
            (R::ReadUnitCodes, 0x208, &[]),
            (R::ReadAdcVoltage { index: 4 }, 0x209, &[0x04]),
            (R::Reset, 0x20C, &[]),
            (R::SetBaseId { base: 0x11 }, 0x20D, &[0x11]),
            (R::SetBaudRate { divisor: 1 }, 0x20E, &[0x01]),
            (R::ReadFirmwareVersion, 0x20F, &[]),
        ];
        for (req, id, data) in cases {
            let f = req.to_frame(0x20);
            assert_eq!(f, std(id, data), "{req:?}");
            assert_eq!(Request::from_frame(0x20, &f), Ok(Some(req)));
        }
    }

    #[test]
    fn sg_reply_interleaves_even_and_odd_gauges_big_endian() {
        let r = SgReading {
            status: 0x8001,
            gauges: [100, -2, 30000, -30000, 0x1234, -1],
        };
        let [a, b] = r.to_frames(0x20);
        // status 80 01, SG0 = 100, SG2 = 30000 = 0x7530, SG4 = 0x1234
        assert_eq!(
            a,
            std(0x200, &[0x80, 0x01, 0x00, 0x64, 0x75, 0x30, 0x12, 0x34])
        );
        // SG1 = -2 = 0xFFFE, SG3 = -30000 = 0x8AD0, SG5 = -1 = 0xFFFF
        assert_eq!(b, std(0x201, &[0xFF, 0xFE, 0x8A, 0xD0, 0xFF, 0xFF]));
        assert_eq!(SgReading::from_frames(0x20, &a, &b), Ok(r));
        assert_eq!(
            SgReading::from_frames(0x20, &b, &a),
            Err(Error::NotAnSgReply)
        );
    }

    #[test]
    fn matrix_parts_are_big_endian_binary32_on_ops_2_3_4() {
        // 10000.0 = 1.220703125 * 2^13 -> 0x461C4000; 120.0 = 1.875 * 2^6 -> 0x42F00000;
        // -85.0 = -1.328125 * 2^6 -> 0xC2AA0000; 0.5 -> 0x3F000000; 1.0 -> 0x3F800000.
        let cases: [(u8, [f32; 2], u16, [u8; 8]); 3] = [
            (
                0,
                [10000.0, 120.0],
                0x202,
                [0x46, 0x1C, 0x40, 0x00, 0x42, 0xF0, 0x00, 0x00],
            ),
            (
                1,
                [-85.0, 0.5],
                0x203,
                [0xC2, 0xAA, 0x00, 0x00, 0x3F, 0x00, 0x00, 0x00],
            ),
            (
                2,
                [1.0, 0.0],
                0x204,
                [0x3F, 0x80, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00],
            ),
        ];
        for (part, coefficients, id, bytes) in cases {
            let r = Response::MatrixPart { part, coefficients };
            let f = r.to_frame(0x20);
            assert_eq!(f, std(id, &bytes));
            assert_eq!(Response::from_frame(0x20, &f), Ok(Some(r)));
        }
    }

    #[test]
    fn small_replies_encode_to_documented_bytes() {
        use Response as P;
        let cases: [(P, u16, &[u8]); 7] = [
            (P::SerialNumber(*b"FT012345"), 0x205, b"FT012345"),
            (P::ActiveCalibration { index: 3 }, 0x206, &[0x03]),
            (
                // 1_000_000 = 0x000F4240, 2_500 = 0x000009C4
                P::CountsPerUnit {
                    counts_per_force: 1_000_000,
                    counts_per_torque: 2_500,
                },
                0x207,
                &[0x00, 0x0F, 0x42, 0x40, 0x00, 0x00, 0x09, 0xC4],
            ),
            (
                P::UnitCodes {
                    force: 2,
                    torque: 3,
                },
                0x208,
                &[0x02, 0x03],
            ),
            (P::AdcVoltage { value: 0x0800 }, 0x209, &[0x08, 0x00]),
            (P::BaseId { base: 0x11 }, 0x20D, &[0x11]),
            // build 300 = 0x012C
            (
                P::FirmwareVersion {
                    major: 2,
                    minor: 1,
                    build: 300,
                },
                0x20F,
                &[0x02, 0x01, 0x01, 0x2C],
            ),
        ];
        for (resp, id, data) in cases {
            let f = resp.to_frame(0x20);
            assert_eq!(f, std(id, data), "{resp:?}");
            assert_eq!(Response::from_frame(0x20, &f), Ok(Some(resp)));
        }
    }

    #[test]
    fn malformed_requests_are_classified_by_kind() {
        use Error as E;
        let ext = CanFrame::extended(0x200, &[]).unwrap();
        let rtr =
            CanFrame::new_remote(crate::util::frame::StandardId::new(0x200).unwrap(), 0).unwrap();
        let cases: [(CanFrame, E); 9] = [
            (
                std(0x200, &[0]),
                E::WrongDlc {
                    opcode: 0,
                    dlc: 1,
                    expected: 0,
                },
            ),
            (
                std(0x202, &[]),
                E::WrongDlc {
                    opcode: 2,
                    dlc: 0,
                    expected: 1,
                },
            ),
            (std(0x201, &[]), E::UnknownOpcode { opcode: 1 }),
            (std(0x20A, &[]), E::UnknownOpcode { opcode: 0xA }),
            (std(0x202, &[6]), E::RowOutOfRange { row: 6 }),
            (
                std(0x206, &[16]),
                E::ArgumentOutOfRange {
                    opcode: 6,
                    value: 16,
                },
            ),
            (
                std(0x20D, &[0x80]),
                E::ArgumentOutOfRange {
                    opcode: 0xD,
                    value: 0x80,
                },
            ),
            (ext, E::ExtendedId),
            (rtr, E::RemoteFrame),
        ];
        for (f, e) in cases {
            assert_eq!(Request::from_frame(0x20, &f), Err(e), "{f:?}");
        }
        assert_eq!(Request::from_frame(0x20, &std(0x210, &[])), Ok(None));
        assert_eq!(Request::from_frame(0x20, &std(0x1FF, &[])), Ok(None));
        let far_ext = CanFrame::extended(0x1234_5200, &[]).unwrap();
        assert_eq!(Request::from_frame(0x20, &far_ext), Ok(None));
    }

    #[test]
    fn wrench_from_gauges_applies_bias_matrix_and_counts() {
        let mut cal = Calibration {
            matrix: [[0.0; 6]; 6],
            ..Default::default()
        };
        for (i, row) in cal.matrix.iter_mut().enumerate() {
            row[i] = 2.0;
        }
        cal.counts_per_force = 4;
        cal.counts_per_torque = 8;
        let w = wrench_from_gauges(
            &[10, 20, 30, 40, 50, 60],
            &[0.0, 0.0, 0.0, 0.0, 0.0, 4.0],
            &cal,
        )
        .unwrap();
        assert_eq!(w, wrench([5.0, 10.0, 15.0], [10.0, 12.5, 14.0]));
        cal.counts_per_torque = 0;
        assert_eq!(
            wrench_from_gauges(&[0; 6], &[0.0; 6], &cal),
            Err(Error::ZeroCountsPerUnit)
        );
    }

    // ---- config ----

    #[test]
    fn invalid_configs_are_rejected_naming_the_field() {
        let d = Config::default;
        let mut singular = Calibration::default();
        singular.matrix[5] = singular.matrix[4];
        let mut nan = Calibration::default();
        nan.matrix[0][0] = f32::NAN;
        let zero_cpf = Calibration {
            counts_per_force: 0,
            ..Default::default()
        };
        let zero_cpt = Calibration {
            counts_per_torque: 0,
            ..Default::default()
        };
        let bad_sensor = sensor::Config {
            sample_rate_hz: -1.0,
            ..Default::default()
        };
        let cases: Vec<(Config, &str)> = vec![
            (
                Config {
                    base_id: 0x80,
                    ..d()
                },
                "base_id",
            ),
            (
                Config {
                    serial_number: "SHORT".into(),
                    ..d()
                },
                "serial_number",
            ),
            (
                Config {
                    serial_number: "FT01234\u{7}".into(),
                    ..d()
                },
                "serial_number",
            ),
            (
                Config {
                    force_unit_code: 7,
                    ..d()
                },
                "force_unit_code",
            ),
            (
                Config {
                    torque_unit_code: 200,
                    ..d()
                },
                "torque_unit_code",
            ),
            (
                Config {
                    reset_time_ms: 5001,
                    ..d()
                },
                "reset_time_ms",
            ),
            (
                Config {
                    calibration: nan,
                    ..d()
                },
                "calibration.matrix",
            ),
            (
                Config {
                    calibration: zero_cpf,
                    ..d()
                },
                "calibration.counts_per_force",
            ),
            (
                Config {
                    calibration: zero_cpt,
                    ..d()
                },
                "calibration.counts_per_torque",
            ),
            (
                Config {
                    sensor: bad_sensor,
                    ..d()
                },
                "sensor.sample_rate_hz",
            ),
        ];
        for (cfg, field) in cases {
            match cfg.validate() {
                Err(sensor::ConfigError::OutOfBounds { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{field}: expected OutOfBounds, got {other:?}"),
            }
            assert!(NetCanOem::new(&cfg, Rng::seed_from_u64(0)).is_err());
        }
        let cfg = Config {
            calibration: singular,
            ..d()
        };
        assert!(matches!(
            cfg.validate(),
            Err(sensor::ConfigError::CalibrationNotInvertible { .. })
        ));
        assert!(d().validate().is_ok());
    }

    #[test]
    fn default_calibration_spans_about_300_n_and_30_nm_in_int16() {
        let cal = Calibration::default();
        let inv = cal.validate().unwrap();
        for axis in 0..6 {
            let mut counts = Vector6::zeros();
            counts[axis] = if axis < 3 { 300.0 } else { 30.0 } * 1e6;
            let sg = inv * counts;
            let peak = sg.amax();
            assert!(
                (28_000.0..32_000.0).contains(&peak),
                "axis {axis}: peak gauge {peak}"
            );
        }
    }

    // ---- firmware ----

    /// Reads the calibration over the bus as a host would.
    fn read_calibration(dev: &mut NetCanOem, now: SimTime) -> Calibration {
        let mut cal = Calibration {
            matrix: [[0.0; 6]; 6],
            ..Default::default()
        };
        for row in 0..6u8 {
            dev.handle_frame(now, &Request::ReadMatrix { row }.to_frame(0x20));
            for f in drain(dev) {
                match Response::from_frame(0x20, &f) {
                    Ok(Some(Response::MatrixPart { part, coefficients })) => {
                        let p = usize::from(part);
                        cal.matrix[usize::from(row)][2 * p..2 * p + 2]
                            .copy_from_slice(&coefficients);
                    }
                    other => panic!("unexpected {other:?}"),
                }
            }
        }
        dev.handle_frame(now, &Request::ReadCountsPerUnit.to_frame(0x20));
        match Response::from_frame(0x20, &dev.poll_transmit().unwrap()) {
            Ok(Some(Response::CountsPerUnit {
                counts_per_force,
                counts_per_torque,
            })) => {
                cal.counts_per_force = counts_per_force;
                cal.counts_per_torque = counts_per_torque;
            }
            other => panic!("unexpected {other:?}"),
        }
        cal
    }

    fn read_sg(dev: &mut NetCanOem, now: SimTime) -> SgReading {
        dev.handle_frame(now, &Request::ReadSg.to_frame(dev.base_id()));
        let frames = drain(dev);
        assert_eq!(frames.len(), 2, "{frames:?}");
        SgReading::from_frames(dev.base_id(), &frames[0], &frames[1]).unwrap()
    }

    #[test]
    fn host_decode_recovers_the_true_wrench_within_quantisation() {
        let mut dev = NetCanOem::new(&ideal_config(), Rng::seed_from_u64(1)).unwrap();
        let cal = read_calibration(&mut dev, SimTime::ZERO);
        assert_eq!(cal, Config::default().calibration);
        // Quantisation bound per axis: half a gauge count through the row, in units.
        let bound: [f64; 6] = core::array::from_fn(|r| {
            let row: f64 = cal.matrix[r].iter().map(|c| f64::from(c.abs())).sum();
            let cpu = if r < 3 {
                cal.counts_per_force
            } else {
                cal.counts_per_torque
            };
            0.5 * row / f64::from(cpu) + 1e-9
        });
        let loads = [
            wrench([0.0; 3], [0.0; 3]),
            wrench([1.0, -2.5, 10.0], [0.1, -0.05, 0.001]),
            wrench([-250.0, 120.0, -290.0], [25.0, -12.0, 3.3]),
        ];
        for (k, load) in loads.iter().enumerate() {
            dev.set_load(load);
            let now = SimTime::from_millis(10 * (k as u64 + 1));
            dev.handle_tick(now);
            let r = read_sg(&mut dev, now);
            assert_eq!(r.status, 0, "status word");
            let w = wrench_from_gauges(&r.gauges, &[0.0; 6], &cal).unwrap();
            let err = w.to_vector() - load.to_vector();
            for i in 0..6 {
                assert!(
                    err[i].abs() <= bound[i],
                    "load {k} axis {i}: err {} > {}",
                    err[i],
                    bound[i]
                );
            }
        }
    }

    #[test]
    fn read_sg_returns_the_latest_sample_at_the_request_time() {
        let mut dev = NetCanOem::new(&ideal_config(), Rng::seed_from_u64(1)).unwrap();
        dev.handle_tick(SimTime::ZERO);
        dev.set_load(&wrench([0.0, 0.0, -20.0], [0.0; 3]));
        // No tick in between: the request itself advances the board to t = 1 ms.
        let cal = Calibration::default();
        let r = read_sg(&mut dev, SimTime::from_millis(1));
        let w = wrench_from_gauges(&r.gauges, &[0.0; 6], &cal).unwrap();
        assert!((w.force_n.z + 20.0).abs() < 0.01, "{w:?}");
        assert_eq!(dev.status().samples, 2);
    }

    #[test]
    fn range_exceeded_and_gauge_saturation_set_status_bits() {
        let mut dev = NetCanOem::new(&ideal_config(), Rng::seed_from_u64(1)).unwrap();
        dev.set_load(&wrench([0.0, 0.0, -1000.0], [0.0; 3]));
        let r = read_sg(&mut dev, SimTime::ZERO);
        let w = StatusWord(r.status);
        assert!(w.contains(StatusWord::RANGE_EXCEEDED | StatusWord::ANY_ERROR));
        assert!(
            !w.contains(StatusWord::GAUGE_SATURATED),
            "300 N fits the gauges"
        );

        // A sensing range wider than the gauges: the gauges clip instead.
        let mut cfg = ideal_config();
        cfg.sensor.saturation_force_n = [2000.0; 3];
        let mut dev = NetCanOem::new(&cfg, Rng::seed_from_u64(1)).unwrap();
        dev.set_load(&wrench([0.0, 0.0, -1000.0], [0.0; 3]));
        let r = read_sg(&mut dev, SimTime::ZERO);
        let w = StatusWord(r.status);
        assert!(w.contains(StatusWord::GAUGE_SATURATED | StatusWord::ANY_ERROR));
        assert!(!w.contains(StatusWord::RANGE_EXCEEDED));
        assert_eq!(r.gauges[2], i16::MIN);
        assert_eq!(dev.status().gauge_saturations, 1);

        // Back in range: the bits clear with the next sample.
        dev.set_load(&Wrench::zero());
        let r = read_sg(&mut dev, SimTime::from_millis(1));
        assert_eq!(r.status, 0);
    }

    #[test]
    fn reset_reboots_silently_then_reports_watchdog_once() {
        let mut dev = NetCanOem::new(&ideal_config(), Rng::seed_from_u64(1)).unwrap();
        let t0 = SimTime::from_millis(5);
        dev.handle_frame(
            t0,
            &Request::SetActiveCalibration { index: 4 }.to_frame(0x20),
        );
        dev.handle_frame(t0, &Request::SetBaseId { base: 0x11 }.to_frame(0x20));
        let replies = drain(&mut dev);
        assert_eq!(replies, vec![std(0x206, &[4]), std(0x20D, &[0x11])]);
        assert!(
            dev.status_word()
                .contains(StatusWord::BAD_ACTIVE_CALIBRATION)
        );
        assert_eq!(dev.base_id(), 0x20, "new base applies only after reset");

        // A queued reply is discarded by the reset.
        dev.handle_frame(t0, &Request::ReadSerialNumber.to_frame(0x20));
        dev.handle_frame(t0, &Request::Reset.to_frame(0x20));
        assert_eq!(dev.poll_transmit(), None, "RESET has no reply");
        assert_eq!(dev.base_id(), 0x11);
        assert_eq!(dev.active_calibration(), 0);

        // Rebooting for 10 ms: requests are dropped.
        let during = SimTime::from_millis(14);
        dev.handle_tick(during);
        dev.handle_frame(during, &Request::ReadSg.to_frame(0x11));
        assert_eq!(dev.poll_transmit(), None);
        assert_eq!(dev.status().dropped_while_resetting, 1);

        // Afterwards: answers on the new base, watchdog bit reported once.
        let after = SimTime::from_millis(15);
        dev.handle_tick(after);
        let r = read_sg(&mut dev, after);
        assert_eq!(r.status, StatusWord::WATCHDOG_RESET);
        let r = read_sg(&mut dev, after);
        assert_eq!(r.status, 0);
        dev.handle_frame(after, &Request::ReadSg.to_frame(0x20));
        assert_eq!(dev.poll_transmit(), None, "old base no longer answered");
        assert_eq!(dev.status().resets, 1);
        assert_eq!(dev.status().invalid_frames(), 0);
    }

    #[test]
    fn empty_calibration_slot_reads_zero_matrix() {
        let mut dev = NetCanOem::new(&ideal_config(), Rng::seed_from_u64(1)).unwrap();
        dev.handle_frame(
            SimTime::ZERO,
            &Request::SetActiveCalibration { index: 1 }.to_frame(0x20),
        );
        drain(&mut dev);
        dev.handle_frame(
            SimTime::ZERO,
            &Request::ReadMatrix { row: 0 }.to_frame(0x20),
        );
        let frames = drain(&mut dev);
        assert_eq!(frames.len(), 3);
        assert!(frames.iter().all(|f| f.data() == [0u8; 8]));
    }

    #[test]
    fn identification_requests_answer_with_the_configured_values() {
        let mut dev = NetCanOem::new(&Config::default(), Rng::seed_from_u64(1)).unwrap();
        let t = SimTime::ZERO;
        for req in [
            Request::ReadSerialNumber,
            Request::ReadFirmwareVersion,
            Request::ReadUnitCodes,
            Request::ReadAdcVoltage { index: 0 },
            Request::SetBaudRate { divisor: 3 },
        ] {
            dev.handle_frame(t, &req.to_frame(0x20));
        }
        let got: Vec<_> = drain(&mut dev)
            .iter()
            .map(|f| Response::from_frame(0x20, f).unwrap().unwrap())
            .collect();
        assert_eq!(
            got,
            vec![
                Response::SerialNumber(*b"FT012345"),
                Response::FirmwareVersion {
                    major: 2,
                    minor: 1,
                    build: 300
                },
                Response::UnitCodes {
                    force: 2,
                    torque: 3
                },
                Response::AdcVoltage { value: 2048 },
                Response::BaudRate { divisor: 3 },
            ]
        );
        assert_eq!(dev.baud_divisor(), 3);
    }

    #[test]
    fn full_transmit_queue_drops_whole_replies_and_sets_can_error() {
        let mut dev = NetCanOem::new(&ideal_config(), Rng::seed_from_u64(1)).unwrap();
        for _ in 0..9 {
            dev.handle_frame(SimTime::ZERO, &Request::ReadSg.to_frame(0x20));
        }
        assert_eq!(
            dev.status().tx_overflows,
            1,
            "8 replies of 2 frames fill 16 slots"
        );
        assert!(
            dev.status_word()
                .contains(StatusWord::CAN_BUS_ERROR | StatusWord::ANY_ERROR)
        );
        assert_eq!(drain(&mut dev).len(), 16);
    }

    #[test]
    fn noisy_board_is_deterministic_for_a_seed() {
        let run = |seed| {
            let mut dev = NetCanOem::new(&Config::default(), Rng::seed_from_u64(seed)).unwrap();
            dev.set_load(&wrench([1.0, 2.0, -3.0], [0.1, 0.2, 0.3]));
            (0..20)
                .map(|k| read_sg(&mut dev, SimTime::from_millis(k)).gauges)
                .collect::<Vec<_>>()
        };
        assert_eq!(run(4), run(4));
        assert_ne!(run(4), run(5));
    }

    /// Independent oracle: is `f` an invalid frame for a board at `base`, and does it change
    /// the base (SET_BASE_ID then RESET)?
    fn oracle_invalid(base: u8, f: &CanFrame) -> Option<bool> {
        let raw = f.raw_id();
        if raw > 0x7FF || (raw >> 4) as u8 != base {
            return None; // not ours
        }
        if f.is_extended() || f.is_remote() {
            return Some(true);
        }
        let d = f.data();
        let ok = match raw & 0xF {
            0x0 | 0x5 | 0x7 | 0x8 | 0xC | 0xF => d.is_empty(),
            0x2 => d.len() == 1 && d[0] <= 5,
            0x6 => d.len() == 1 && d[0] <= 15,
            0x9 => d.len() == 1 && d[0] <= 7,
            0xD => d.len() == 1 && d[0] <= 0x7F,
            0xE => d.len() == 1,
            _ => false,
        };
        Some(!ok)
    }

    fn arb_frame() -> impl Strategy<Value = CanFrame> {
        (
            0x1F8u32..0x218,
            0u8..4,
            proptest::collection::vec(any::<u8>(), 0..=8),
            0usize..=8,
        )
            .prop_map(|(id, kind, data, dlc)| match kind {
                0 | 1 => CanFrame::standard(id as u16, &data).unwrap(),
                2 => CanFrame::extended(id, &data).unwrap(),
                _ => CanFrame::new_remote(
                    crate::util::frame::StandardId::new(id as u16).unwrap(),
                    dlc,
                )
                .unwrap(),
            })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(128))]

        #[test]
        fn any_frame_sequence_is_counted_never_panics(
            frames in proptest::collection::vec((arb_frame(), 0u64..3_000_000, any::<bool>()), 0..120)
        ) {
            let cfg = Config { reset_time_ms: 0, ..Config::default() };
            let mut dev = NetCanOem::new(&cfg, Rng::seed_from_u64(2)).unwrap();
            let (mut base, mut pending) = (0x20u8, 0x20u8);
            let mut expected_invalid = 0u64;
            let mut now = SimTime::ZERO;
            for (f, dt_ns, drain_now) in &frames {
                now = SimTime(now.as_nanos() + dt_ns);
                let before = dev.status().invalid_frames();
                dev.handle_frame(now, f);
                dev.handle_tick(now);
                if *drain_now { while dev.poll_transmit().is_some() {} }
                let delta = dev.status().invalid_frames() - before;
                match oracle_invalid(base, f) {
                    Some(true) => { expected_invalid += 1; prop_assert_eq!(delta, 1, "{:?}", f); }
                    Some(false) => {
                        prop_assert_eq!(delta, 0, "{:?}", f);
                        match f.raw_id() & 0xF {
                            0xD => pending = f.data()[0],
                            0xC => base = pending,
                            _ => {}
                        }
                    }
                    None => prop_assert_eq!(delta, 0, "{:?}", f),
                }
                prop_assert_eq!(dev.base_id(), base);
            }
            prop_assert_eq!(dev.status().invalid_frames(), expected_invalid);
        }
    }
}
