//! Robotiq FT 300 force-torque sensor on its USB/RS-485 serial link: the wire codecs (pure
//! functions over byte slices) and an emulated firmware.
//!
//! # The link
//!
//! 19200 bit/s, 8 data bits, no parity, 1 stop bit, no flow control; the sensor is Modbus
//! RTU slave 9. It has two modes:
//!
//! * **Modbus RTU**: the host reads holding registers with function 03 and writes them with
//!   function 16. Every frame ends with a CRC-16/MODBUS sent low byte first; register
//!   words are big-endian.
//! * **Stream**: after the host writes 0x0200 to register 410, the sensor sends a 16-byte
//!   frame at 100 Hz: `20 4E`, then Fx Fy Fz Mx My Mz as little-endian int16 (forces in
//!   0.01 N, moments in 0.001 N m), then the CRC-16/MODBUS of the first 14 bytes (header
//!   included), low byte first. The host stops the stream by "jamming" the line with a run
//!   of 0xFF bytes (Robotiq's driver sends 50 back to back).
//!
//! | Register | Content |
//! |----------|---------|
//! | 180..=185 | Fx Fy Fz (int16, N x 100), Mx My Mz (int16, N m x 1000) |
//! | 190..=192 | acceleration x y z (int16, g x 1000) |
//! | 410 | select output: write 0x0200 to start the stream (reads 0 in Modbus mode) |
//! | 500..=502 | firmware version: three ASCII characters then three bytes, `"%c%c%c-%u.%u.%u"` |
//! | 510..=513 | serial: three ASCII characters (510 high, 510 low, 511 high), then a u32 whose low word is 512 and high word 513 |
//! | 514 | production year |
//!
//! Robotiq's driver accepts the device only when the first character of register 500 is
//! `'F'`.

/// The sensor's Modbus slave id.
pub const SLAVE_ID: u8 = 9;
/// Length of a stream frame in bytes.
pub const STREAM_FRAME_LEN: usize = 16;
/// The two bytes every stream frame starts with.
pub const STREAM_HEADER: [u8; 2] = [0x20, 0x4E];
/// First live force-torque register (Fx); Fy..Mz follow.
pub const REG_FORCE_TORQUE: u16 = 180;
/// First acceleration register (x); y, z follow.
pub const REG_ACCELERATION: u16 = 190;
/// The "select output" register; writing [`START_STREAM`] starts the stream.
pub const REG_SELECT_OUTPUT: u16 = 410;
/// The value written to [`REG_SELECT_OUTPUT`] to start the stream.
pub const START_STREAM: u16 = 0x0200;
/// First firmware-version register (3 registers).
pub const REG_FIRMWARE_VERSION: u16 = 500;
/// First serial-number register (4 registers).
pub const REG_SERIAL_NUMBER: u16 = 510;
/// Production-year register.
pub const REG_PRODUCTION_YEAR: u16 = 514;
/// Largest Modbus RTU frame (address + PDU + CRC).
pub const MODBUS_RTU_MAX_FRAME: usize = 256;

/// Modbus exception code: function not supported.
pub const MODBUS_ILLEGAL_FUNCTION: u8 = 0x01;
/// Modbus exception code: register address not mapped.
pub const MODBUS_ILLEGAL_DATA_ADDRESS: u8 = 0x02;
/// Modbus exception code: quantity or value not accepted.
pub const MODBUS_ILLEGAL_DATA_VALUE: u8 = 0x03;

/// Why an FT 300 frame could not be encoded or decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// Not enough bytes yet for the frame.
    #[error("FT300 frame incomplete: {needed} bytes needed, {got} available; read more bytes")]
    Incomplete {
        /// Bytes the frame needs in total.
        needed: usize,
        /// Bytes available.
        got: usize,
    },
    /// The CRC does not match the bytes.
    #[error(
        "FT300 CRC mismatch: computed {computed:#06x}, frame carries {received:#06x}; the frame is corrupt, drop it"
    )]
    BadCrc {
        /// CRC computed over the frame.
        computed: u16,
        /// CRC carried by the frame.
        received: u16,
    },
    /// A stream frame does not start with `20 4E`.
    #[error("FT300 stream frame does not start with 20 4E; resynchronise")]
    BadHeader,
    /// The frame is from another slave.
    #[error("Modbus frame from slave {got}, expected {expected}")]
    WrongSlave {
        /// Slave id in the frame.
        got: u8,
        /// Slave id expected.
        expected: u8,
    },
    /// The frame carries another function code.
    #[error("Modbus function {got:#04x} where {expected:#04x} was expected")]
    WrongFunction {
        /// Function code in the frame.
        got: u8,
        /// Function code expected.
        expected: u8,
    },
    /// The slave answered with an exception.
    #[error(
        "Modbus exception {code:#04x} for function {function:#04x} (1 illegal function, 2 illegal address, 3 illegal value)"
    )]
    Exception {
        /// The function that failed.
        function: u8,
        /// The exception code.
        code: u8,
    },
    /// A register count outside what one frame can carry (FC03: 1..=125, FC16: 1..=123), or
    /// a byte count that does not match it.
    #[error(
        "Modbus register count {count} is not allowed in one frame (FC03 1..=125, FC16 1..=123)"
    )]
    BadRegisterCount {
        /// The offending count.
        count: usize,
    },
    /// The output buffer is too small for the frame.
    #[error("output buffer of {got} bytes too small: the frame needs {needed}")]
    OutputTooSmall {
        /// Bytes needed.
        needed: usize,
        /// Bytes available.
        got: usize,
    },
}

mod firmware;
mod modbus;
mod stream;
#[cfg(test)]
mod tests;

pub use firmware::{Config, Ft300, Mode, Status};
pub use modbus::{
    decode_fc03_response, decode_fc16_echo, exception_response, fc03_request, fc03_response,
    fc16_echo, fc16_request,
};
pub use stream::{
    StreamDecoder, counts_from_wrench, decode_stream_frame, encode_stream_frame, wrench_from_counts,
};
