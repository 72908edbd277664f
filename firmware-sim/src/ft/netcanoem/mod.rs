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

/// The base id the board uses out of the box (ids 0x200..=0x20F).
pub const DEFAULT_BASE_ID: u8 = 0x20;

/// The largest base id (7 bits).
pub const MAX_BASE_ID: u8 = 0x7F;

mod calibration;
mod firmware;
mod proto;
#[cfg(test)]
mod tests;

pub use calibration::{Calibration, wrench_from_gauges};
pub use firmware::{Config, NetCanOem, Status};
pub use proto::{Error, Opcode, Request, Response, SgReading, StatusWord, can_id};
