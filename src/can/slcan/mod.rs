//! SLCAN (the Lawicel CAN232/CANUSB ASCII protocol), sans-IO: the frame codec, a bounded line
//! splitter, the adapter (device) side and the client (host) side.
//!
//! ## The protocol in brief
//!
//! Every command and every reply is a short ASCII line. The host ends its commands with CR
//! (`0x0D`); the adapter answers CR for "done" and BEL (`0x07`) for "refused", and a BEL reply
//! carries no CR. Hex digits are upper case on the wire. Frames travel as
//!
//! ```text
//! t iii L dd..      11-bit data frame      e.g. t4563112233  = 0x456, 3 bytes 11 22 33
//! T iiiiiiii L dd.. 29-bit data frame      e.g. T12ABCDEF2AA55 = 0x12ABCDEF, 2 bytes AA 55
//! r iii L           11-bit remote frame    e.g. r1230 (no data bytes, whatever the DLC)
//! R iiiiiiii L      29-bit remote frame
//! ```
//!
//! with `L` one decimal digit `0`-`8`, two hex digits per data byte and, when the host enabled
//! timestamps with `Z1`, four more hex digits: a millisecond counter that runs from `0000` to
//! `EA5F` (59 999 ms) and wraps to zero at 60 000 ms.
//!
//! The adapter acknowledges a frame the host sends with `z\r` (11-bit) or `Z\r` (29-bit), as
//! Lawicel, USBtin and the CANable 2 firmwares do; the CANable 1 firmware answers a bare `\r`
//! instead ([`AckStyle`]). Linux's slcan line discipline and python-can both ignore these
//! acknowledgements, so either style works with them.
//!
//! ## Bit-rate codes and the S7 conflict
//!
//! `S0`..`S8` select 10k, 20k, 50k, 100k, 125k, 250k, 500k, *S7*, 1M bit/s. What S7 means is
//! disputed: Lawicel, CanHacker, USBtin, the Nakakiyo CANable 2 firmware and the Linux kernel
//! read it as 800 kbit/s; the CANable 1 firmware and python-can (`750000: "S7"`) as 750 kbit/s.
//! Both readings send the same bytes, so the adapter accepts `S7`, records the code, and
//! reports the rate under the convention it was configured with ([`S7`]). python-can's
//! extra `S9` (83.3 kbit/s) is not a Lawicel code and is refused.
//!
//! ## What hosts actually send
//!
//! * python-can with `bitrate=500000` writes `C\r S6\r \r O\r O\r`: the empty line is its
//!   "no data bit rate" code and the second `O` comes from its constructor opening again. It
//!   never reads the answers. The adapter therefore answers an empty line with `\r`, a repeated
//!   `O` while open with `\r`, and a `C` while already closed with `\r` (USBtin would ring BEL
//!   for the last two; nothing is gained by refusing).
//! * Linux `slcand -s6 -f -o` writes `C\r S6\r F\r O\r`, so `F` must work while closed.
//! * Both parse received frames only; lines they do not recognise (`\r`, `\a`, `z\r`, `F..\r`)
//!   are skipped.
//!
//! Everything here works on caller-provided byte slices and fixed-size internal queues: nothing
//! allocates per byte, per line or per frame.

pub mod transport;

mod adapter;
mod client;
mod codec;
mod line;
mod timing;

pub use adapter::{
    ADAPTER_REPLY_QUEUE, ADAPTER_TX_QUEUE, AckStyle, Adapter, AdapterConfig, AdapterState,
    AdapterStatus,
};
#[cfg(test)]
use client::CLIENT_IN_FLIGHT;
pub use client::{
    CLIENT_RX_QUEUE, CLIENT_TX_QUEUE, Client, ClientConfig, ClientState, ClientStatus, Received,
};
pub use codec::{Frame, decode_frame, encode_frame, encoded_len, timestamp_ms};
pub use line::{LineEnd, LineReader};
pub use timing::{BitrateCode, CustomTiming, S7, StatusFlags, Timing};

/// The longest line [`LineReader`] keeps, terminator excluded. The longest valid classic
/// line, `T1111222281122334455667788EA5F`, is 30 bytes; the slack leaves room for the custom
/// timing and filter commands and for vendor extensions to be refused cleanly.
pub const LINE_CAPACITY: usize = 64;

/// The longest encoded frame, terminator and timestamp included (31 bytes).
pub const MAX_FRAME_LEN: usize = 31;

/// The millisecond timestamp counter wraps to zero here (the largest value is `0xEA5F`).
pub const TIMESTAMP_WRAP_MS: u16 = 60_000;

const CR: u8 = b'\r';
const BEL: u8 = 0x07;
const HEX_UPPER: &[u8; 16] = b"0123456789ABCDEF";

/// What was wrong with an SLCAN line or request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// An empty line where a frame was expected.
    #[error("SLCAN line is empty where a frame was expected")]
    Empty,
    /// The line does not start with one of the frame letters `t`, `T`, `r`, `R`.
    #[error(
        "SLCAN line starts with byte {letter:#04x}, not a frame letter; frames start with t, T, r or R"
    )]
    NotAFrame {
        /// The first byte of the line.
        letter: u8,
    },
    /// The line ends before a field is complete.
    #[error(
        "SLCAN line truncated in the {field}: it needs {needed} bytes up to there, the line has {got}"
    )]
    Truncated {
        /// Which field is incomplete (`"identifier"`, `"DLC"`, `"data"`).
        field: &'static str,
        /// Line length needed to complete the field.
        needed: usize,
        /// Line length present.
        got: usize,
    },
    /// A byte that is not a hex digit inside a hex field.
    #[error(
        "SLCAN line has byte {byte:#04x} at offset {position} in the {field}; that field is hex digits 0-9, A-F"
    )]
    InvalidHex {
        /// Which field (`"identifier"`, `"data"`, `"timestamp"`).
        field: &'static str,
        /// Byte offset in the line (0 = the frame letter).
        position: usize,
        /// The offending byte.
        byte: u8,
    },
    /// An identifier too large for its kind (an 11-bit id above 0x7FF, a 29-bit id above
    /// 0x1FFFFFFF).
    #[error("SLCAN identifier {id:#X} exceeds the largest {max:#X} for this frame kind")]
    IdOutOfRange {
        /// The identifier read.
        id: u32,
        /// The largest legal identifier.
        max: u32,
    },
    /// The DLC byte is not `0`-`8` (CAN FD and vendor DLCs are not classic frames).
    #[error(
        "SLCAN DLC byte {byte:#04x} is not a decimal digit 0-8; classic frames carry at most 8 bytes"
    )]
    BadDlc {
        /// The DLC byte read.
        byte: u8,
    },
    /// Bytes after the data that are not a 4-digit timestamp.
    #[error(
        "SLCAN line has {count} unexpected bytes at offset {position}; after the data only a 4-digit timestamp may follow"
    )]
    TrailingBytes {
        /// Byte offset where they start.
        position: usize,
        /// How many there are.
        count: usize,
    },
    /// A host send carried a timestamp, which only adapters append.
    #[error("SLCAN frame sent by the host carries a timestamp; hosts send frames without one")]
    TimestampFromHost,
    /// The output buffer is too small.
    #[error("output buffer of {got} bytes too small: {needed} bytes needed")]
    BufferTooSmall {
        /// Bytes needed.
        needed: usize,
        /// Bytes available.
        got: usize,
    },
    /// The client's channel is not open (call `open` and wait for `is_open`).
    #[error("SLCAN channel is not open; open it and wait for the adapter to confirm first")]
    ChannelNotOpen,
    /// The client opened the channel listen-only, which cannot send.
    #[error("SLCAN channel is open listen-only and cannot send; open it without listen_only")]
    ListenOnly,
    /// The client's transmit queue is full (drain it with `poll_transmit`).
    #[error(
        "SLCAN transmit queue full: {needed} bytes needed, {free} free; write out poll_transmit first"
    )]
    TxQueueFull {
        /// Bytes needed.
        needed: usize,
        /// Bytes free.
        free: usize,
    },
}

/// What was wrong with an SLCAN configuration.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// A number outside its bounds.
    #[error("SLCAN config `{field}` = {value} is out of range; allowed {min}..={max}")]
    OutOfRange {
        /// The field name.
        field: &'static str,
        /// The value given.
        value: u64,
        /// Smallest allowed.
        min: u64,
        /// Largest allowed.
        max: u64,
    },
    /// The serial number is not 4 ASCII letters or digits.
    #[error(
        "SLCAN config `serial_number` = {value:?} must be exactly 4 ASCII letters or digits (e.g. \"A123\")"
    )]
    SerialNumber {
        /// The value given.
        value: String,
    },
    /// A bit rate with no `S` code under the chosen S7 convention.
    #[error(
        "SLCAN config `bitrate_bps` = {bitrate_bps} has no S code under {s7:?}; use 0 (keep the adapter's rate) or one of 10000, 20000, 50000, 100000, 125000, 250000, 500000, {s7_bps}, 1000000"
    )]
    Bitrate {
        /// The value given.
        bitrate_bps: u32,
        /// The convention in force.
        s7: S7,
        /// What S7 means under it.
        s7_bps: u32,
    },
}

// ------------------------------------------------------------------------------------------

#[cfg(test)]
mod tests;
