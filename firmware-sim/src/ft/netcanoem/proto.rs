//! The board's CAN protocol: identifiers, opcodes, requests and responses as frames, the
//! strain-gauge reading and the status word.

use super::MAX_BASE_ID;
use crate::CanFrame;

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
pub(super) fn gauge_count(x: f64) -> (i16, bool) {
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
