//! cannelloni 2.x (CAN over UDP and TCP), sans-IO: packet and stream codecs, a batching
//! helper, and a receiver that counts what it drops.
//!
//! ## Wire format (all integers big-endian)
//!
//! A UDP datagram (format version 2) is a 5-byte header followed by `count` frames:
//!
//! ```text
//! header: version=02  op_code=00 (DATA; 01 ACK, 02 NACK are never sent)  seq:u8  count:u16
//! frame:  can_id:u32  len:u8  [flags:u8 if len & 0x80]  data[len & 0x7F] (absent for RTR)
//! ```
//!
//! `can_id` is the Linux `canid_t`: the 11- or 29-bit identifier plus `0x80000000` for an
//! extended id, `0x40000000` for a remote frame, `0x20000000` for an error frame. A set high bit
//! in `len` marks a CAN FD frame (up to 64 data bytes) and announces the FD flags byte (BRS
//! `0x01`, ESI `0x02`). Remote frames keep their DLC in `len` but carry no data bytes. The
//! sequence number goes up by one per datagram and wraps after 255. A receiver drops packets
//! of the wrong version or op code and silently ignores packets with `count = 0`.
//!
//! cannelloni batches frames until a packet is full or a buffer timeout passes (its default is
//! 100 ms; this bench defaults to 1 ms to keep the control loop's latency down). The packet
//! size follows from the MTU: 1500 - 20 (IPv4) - 8 (UDP) = 1472 payload bytes (1452 over IPv6).
//! Both ends default to port 20000, and cannelloni drops datagrams whose source address is not
//! its configured remote unless started with `-p`.
//!
//! In TCP mode each peer first sends the 12 bytes `CANNELLONIv1` (no terminator); after that
//! frames follow back to back in the same encoding, with no header and no delimiter.
//!
//! Only classic frames map onto [`CanFrame`](firmware_sim::util::frame::CanFrame): FD and error frames are recognised, skipped and
//! reported as errors so a receiver can count them.

pub mod transport;

mod batch;
mod frame;
mod packet;
mod receiver;
mod stream;

pub use batch::{Batcher, Config, Flush};
pub use frame::{can_id, encode_frame, frame_len};
pub use packet::{Encoder, Frames, Packet, encode_packet};
pub use receiver::{Receiver, RxStatus};
pub use stream::{StreamDecoder, StreamStatus};

/// Packet format version in the header.
pub const VERSION: u8 = 2;
/// Op code of a data packet (the only kind sent).
pub const OP_DATA: u8 = 0;
/// Header length in bytes.
pub const HEADER_LEN: usize = 5;
/// Default UDP port of both peers.
pub const DEFAULT_PORT: u16 = 20_000;
/// The TCP handshake each peer sends first.
pub const TCP_HANDSHAKE: &[u8; 12] = b"CANNELLONIv1";
/// `can_id` flag: 29-bit identifier.
pub const EFF_FLAG: u32 = 0x8000_0000;
/// `can_id` flag: remote frame.
pub const RTR_FLAG: u32 = 0x4000_0000;
/// `can_id` flag: error frame.
pub const ERR_FLAG: u32 = 0x2000_0000;
/// `len` flag: CAN FD frame (a flags byte follows).
pub const FD_FLAG: u8 = 0x80;
/// Largest CAN FD payload.
pub const FD_MAX_LEN: usize = 64;
/// Largest encoded classic frame: id, len and 8 data bytes.
pub const MAX_CLASSIC_FRAME_LEN: usize = 13;
/// Largest UDP payload over IPv4.
pub const MAX_UDP_PAYLOAD: usize = 65_507;

const MAX_WIRE_FRAME: usize = 4 + 1 + 1 + FD_MAX_LEN;
const ID_MASK: u32 = 0x1FFF_FFFF;

/// UDP payload bytes for an MTU: MTU minus the IP header (20 bytes IPv4, 40 bytes IPv6) minus
/// the 8-byte UDP header, at most [`MAX_UDP_PAYLOAD`].
pub fn udp_payload_len(mtu_bytes: u16, ipv6: bool) -> usize {
    let ip = if ipv6 { 40 } else { 20 };
    usize::from(mtu_bytes)
        .saturating_sub(ip + 8)
        .min(MAX_UDP_PAYLOAD)
}

/// What was wrong with a cannelloni packet, stream or request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The bytes end inside a field.
    #[error(
        "cannelloni data truncated in the {what} of frame {frame} at byte {offset}: {needed} bytes needed, {available} left"
    )]
    Truncated {
        /// The field cut short (`"header"`, `"can_id"`, `"len"`, `"CAN FD flags"`, `"data"`).
        what: &'static str,
        /// Index of the frame (0-based, in the packet or since the stream started).
        frame: u64,
        /// Byte offset of the field in the packet or stream.
        offset: u64,
        /// Bytes the field needs.
        needed: usize,
        /// Bytes that were left.
        available: usize,
    },
    /// The header's version is not 2.
    #[error("cannelloni packet has format version {got}, this codec speaks version 2")]
    WrongVersion {
        /// The version byte.
        got: u8,
    },
    /// The header's op code is not DATA.
    #[error("cannelloni packet has op code {got}; only DATA (0) packets carry frames")]
    WrongOpCode {
        /// The op code byte.
        got: u8,
    },
    /// A CAN FD frame, which [`CanFrame`](firmware_sim::util::frame::CanFrame) cannot hold; it was skipped.
    #[error(
        "cannelloni frame {frame} (id {can_id:#010X}) is CAN FD with {len} bytes, flags {flags:#04x}; only classic frames are supported, it was skipped"
    )]
    FdFrame {
        /// Index of the frame.
        frame: u64,
        /// Its `can_id` with flags.
        can_id: u32,
        /// Its payload length.
        len: u8,
        /// Its FD flags byte.
        flags: u8,
    },
    /// A Linux error frame (`CAN_ERR_FLAG`); it was skipped.
    #[error("cannelloni frame {frame} is an error frame (can_id {can_id:#010X}); it was skipped")]
    ErrorFrame {
        /// Index of the frame.
        frame: u64,
        /// Its `can_id` with flags.
        can_id: u32,
    },
    /// A classic frame claiming more than 8 bytes; it was skipped.
    #[error("cannelloni classic frame {frame} has length {len}, more than 8; it was skipped")]
    BadLength {
        /// Index of the frame.
        frame: u64,
        /// The length byte.
        len: u8,
    },
    /// A length above 64: framing cannot be trusted past this point.
    #[error(
        "cannelloni frame {frame} at byte {offset} has length {len}, more than 64; the rest of the data cannot be framed"
    )]
    LengthTooLarge {
        /// Index of the frame.
        frame: u64,
        /// Byte offset of the frame.
        offset: u64,
        /// The length (flag bit removed).
        len: u8,
    },
    /// An 11-bit frame whose id has bits above 0x7FF; it was skipped.
    #[error("cannelloni frame {frame} has 11-bit id {can_id:#X} above 0x7FF; it was skipped")]
    IdOutOfRange {
        /// Index of the frame.
        frame: u64,
        /// Its `can_id`.
        can_id: u32,
    },
    /// Bytes after the last of `count` frames (the frames were delivered).
    #[error(
        "cannelloni packet has {extra} bytes after its last frame at byte {offset}; the header count may be wrong"
    )]
    TrailingBytes {
        /// Where they start.
        offset: u64,
        /// How many.
        extra: usize,
    },
    /// The output buffer is too small.
    #[error("output buffer of {got} bytes too small: {needed} bytes needed")]
    BufferTooSmall {
        /// Bytes needed.
        needed: usize,
        /// Bytes available.
        got: usize,
    },
    /// More frames than a 16-bit count can hold.
    #[error("{count} frames do not fit one cannelloni packet (at most 65535)")]
    TooManyFrames {
        /// Frames given.
        count: usize,
    },
    /// A packet payload size outside the usable range.
    #[error(
        "cannelloni payload size {got} bytes out of range {min}..={max}; it must hold the header and one classic frame and fit a UDP datagram"
    )]
    PayloadSize {
        /// Size given.
        got: usize,
        /// Smallest usable.
        min: usize,
        /// Largest usable.
        max: usize,
    },
    /// A push into a batch that had already asked to be flushed.
    #[error(
        "cannelloni batch is full ({frames} frames, {len} bytes) and the frame was dropped; flush when push or poll says Now"
    )]
    PacketFull {
        /// Frames in the batch.
        frames: u16,
        /// Bytes in the batch.
        len: usize,
    },
    /// The TCP peer did not open with `CANNELLONIv1`.
    #[error(
        "cannelloni TCP peer sent {got:?} instead of the handshake \"CANNELLONIv1\"; close the connection"
    )]
    BadHandshake {
        /// The 12 bytes received.
        got: [u8; 12],
    },
}

impl Error {
    /// True for errors after which the following frames can still be read (a skipped FD,
    /// error, over-long or out-of-range frame); false when the data cannot be framed further.
    pub fn is_skipped_frame(&self) -> bool {
        matches!(
            self,
            Error::FdFrame { .. }
                | Error::ErrorFrame { .. }
                | Error::BadLength { .. }
                | Error::IdOutOfRange { .. }
        )
    }
}

/// What was wrong with a cannelloni configuration.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// A number outside its bounds.
    #[error("cannelloni config `{field}` = {value} is out of range; allowed {min}..={max}")]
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
}

#[cfg(test)]
mod tests;
