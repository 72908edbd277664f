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
//! Only classic frames map onto [`CanFrame`]: FD and error frames are recognised, skipped and
//! reported as errors so a receiver can count them.

pub mod transport;

use core::time::Duration;

use firmware_sim::{CanFrame, ExtendedId, SimTime, StandardId};
use serde::{Deserialize, Serialize};

/// Packet format version in the header.
pub const CANNELLONI_VERSION: u8 = 2;
/// Op code of a data packet (the only kind sent).
pub const CANNELLONI_OP_DATA: u8 = 0;
/// Header length in bytes.
pub const CANNELLONI_HEADER_LEN: usize = 5;
/// Default UDP port of both peers.
pub const CANNELLONI_DEFAULT_PORT: u16 = 20_000;
/// The TCP handshake each peer sends first.
pub const CANNELLONI_TCP_HANDSHAKE: &[u8; 12] = b"CANNELLONIv1";
/// `can_id` flag: 29-bit identifier.
pub const CANNELLONI_EFF_FLAG: u32 = 0x8000_0000;
/// `can_id` flag: remote frame.
pub const CANNELLONI_RTR_FLAG: u32 = 0x4000_0000;
/// `can_id` flag: error frame.
pub const CANNELLONI_ERR_FLAG: u32 = 0x2000_0000;
/// `len` flag: CAN FD frame (a flags byte follows).
pub const CANNELLONI_FD_FLAG: u8 = 0x80;
/// Largest CAN FD payload.
pub const CANNELLONI_FD_MAX_LEN: usize = 64;
/// Largest encoded classic frame: id, len and 8 data bytes.
pub const CANNELLONI_MAX_CLASSIC_FRAME_LEN: usize = 13;
/// Largest UDP payload over IPv4.
pub const CANNELLONI_MAX_UDP_PAYLOAD: usize = 65_507;

const MAX_WIRE_FRAME: usize = 4 + 1 + 1 + CANNELLONI_FD_MAX_LEN;
const ID_MASK: u32 = 0x1FFF_FFFF;

/// UDP payload bytes for an MTU: MTU minus the IP header (20 bytes IPv4, 40 bytes IPv6) minus
/// the 8-byte UDP header, at most [`CANNELLONI_MAX_UDP_PAYLOAD`].
pub fn cannelloni_udp_payload_len(mtu_bytes: u16, ipv6: bool) -> usize {
    let ip = if ipv6 { 40 } else { 20 };
    usize::from(mtu_bytes)
        .saturating_sub(ip + 8)
        .min(CANNELLONI_MAX_UDP_PAYLOAD)
}

/// What was wrong with a cannelloni packet, stream or request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum CannelloniError {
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
    /// A CAN FD frame, which [`CanFrame`] cannot hold; it was skipped.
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

impl CannelloniError {
    /// True for errors after which the following frames can still be read (a skipped FD,
    /// error, over-long or out-of-range frame); false when the data cannot be framed further.
    pub fn is_skipped_frame(&self) -> bool {
        matches!(
            self,
            CannelloniError::FdFrame { .. }
                | CannelloniError::ErrorFrame { .. }
                | CannelloniError::BadLength { .. }
                | CannelloniError::IdOutOfRange { .. }
        )
    }
}

/// What was wrong with a cannelloni configuration.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum CannelloniConfigError {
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

// ------------------------------------------------------------------------------------------
// Frames
// ------------------------------------------------------------------------------------------

/// The Linux `canid_t` of `frame`: identifier plus EFF and RTR flags.
pub fn cannelloni_can_id(frame: &CanFrame) -> u32 {
    let mut id = frame.raw_id();
    if frame.is_extended() {
        id |= CANNELLONI_EFF_FLAG;
    }
    if frame.is_remote() {
        id |= CANNELLONI_RTR_FLAG;
    }
    id
}

/// Bytes [`cannelloni_encode_frame`] writes for `frame`: 5 plus the data (none for RTR).
pub fn cannelloni_frame_len(frame: &CanFrame) -> usize {
    5 + frame.data().len()
}

/// Encodes one classic frame (`can_id_be32 len data`) into `out`; returns the bytes written.
/// This is also the TCP stream encoding.
pub fn cannelloni_encode_frame(frame: &CanFrame, out: &mut [u8]) -> Result<usize, CannelloniError> {
    let needed = cannelloni_frame_len(frame);
    if out.len() < needed {
        return Err(CannelloniError::BufferTooSmall {
            needed,
            got: out.len(),
        });
    }
    out[..4].copy_from_slice(&cannelloni_can_id(frame).to_be_bytes());
    out[4] = frame.dlc().min(8) as u8;
    let data = frame.data();
    out[5..5 + data.len()].copy_from_slice(data);
    Ok(needed)
}

/// The outcome of reading one frame.
enum Parsed {
    /// A frame or a skippable error, and the bytes it took.
    Frame(Result<CanFrame, CannelloniError>, usize),
    /// Framing is lost.
    Fatal(CannelloniError),
}

/// Bytes a frame occupies given its first 5 bytes (and whether its length is sane).
fn wire_len(head: &[u8; 5]) -> Result<usize, u8> {
    let can_id = u32::from_be_bytes([head[0], head[1], head[2], head[3]]);
    let len = head[4];
    let dlen = len & !CANNELLONI_FD_FLAG;
    if usize::from(dlen) > CANNELLONI_FD_MAX_LEN {
        return Err(dlen);
    }
    let flags = usize::from(len & CANNELLONI_FD_FLAG != 0);
    let data = if can_id & CANNELLONI_RTR_FLAG != 0 {
        0
    } else {
        usize::from(dlen)
    };
    Ok(5 + flags + data)
}

/// Reads the frame starting at `bytes[0]`, which sits at `offset` in the packet or stream.
fn parse_frame(bytes: &[u8], offset: u64, index: u64) -> Parsed {
    let truncated = |what, at: usize, needed: usize| {
        Parsed::Fatal(CannelloniError::Truncated {
            what,
            frame: index,
            offset: offset + at as u64,
            needed,
            available: bytes.len().saturating_sub(at),
        })
    };
    if bytes.len() < 4 {
        return truncated("can_id", 0, 4);
    }
    if bytes.len() < 5 {
        return truncated("len", 4, 1);
    }
    let head = [bytes[0], bytes[1], bytes[2], bytes[3], bytes[4]];
    let can_id = u32::from_be_bytes([head[0], head[1], head[2], head[3]]);
    let len = head[4];
    let total = match wire_len(&head) {
        Ok(n) => n,
        Err(dlen) => {
            return Parsed::Fatal(CannelloniError::LengthTooLarge {
                frame: index,
                offset,
                len: dlen,
            });
        }
    };
    let fd = len & CANNELLONI_FD_FLAG != 0;
    let data_at = 5 + usize::from(fd);
    if fd && bytes.len() < data_at {
        return truncated("CAN FD flags", 5, 1);
    }
    if bytes.len() < total {
        return truncated("data", data_at, total - data_at);
    }
    let dlen = len & !CANNELLONI_FD_FLAG;
    let result = if fd {
        Err(CannelloniError::FdFrame {
            frame: index,
            can_id,
            len: dlen,
            flags: bytes[5],
        })
    } else if can_id & CANNELLONI_ERR_FLAG != 0 {
        Err(CannelloniError::ErrorFrame {
            frame: index,
            can_id,
        })
    } else if dlen > 8 {
        Err(CannelloniError::BadLength {
            frame: index,
            len: dlen,
        })
    } else {
        let raw = can_id & ID_MASK;
        let rtr = can_id & CANNELLONI_RTR_FLAG != 0;
        let data = &bytes[data_at..total];
        let dlc = usize::from(dlen);
        let frame = if can_id & CANNELLONI_EFF_FLAG != 0 {
            ExtendedId::new(raw).and_then(|id| {
                if rtr {
                    CanFrame::new_remote(id, dlc)
                } else {
                    CanFrame::new(id, data)
                }
            })
        } else {
            u16::try_from(raw)
                .ok()
                .and_then(StandardId::new)
                .and_then(|id| {
                    if rtr {
                        CanFrame::new_remote(id, dlc)
                    } else {
                        CanFrame::new(id, data)
                    }
                })
        };
        frame.ok_or(CannelloniError::IdOutOfRange {
            frame: index,
            can_id,
        })
    };
    Parsed::Frame(result, total)
}

// ------------------------------------------------------------------------------------------
// UDP packets
// ------------------------------------------------------------------------------------------

/// A data packet whose header checked out; iterate its frames with
/// [`frames`](Self::frames).
#[derive(Debug, Clone, Copy)]
pub struct CannelloniPacket<'a> {
    bytes: &'a [u8],
    seq: u8,
    count: u16,
}

impl<'a> CannelloniPacket<'a> {
    /// Checks the header: length, version 2, op code DATA.
    ///
    /// ```
    /// # use hilbench::CannelloniPacket;
    /// let p = CannelloniPacket::parse(&[2, 0, 7, 0, 1, 0, 0, 1, 0x23, 1, 0xAB]).unwrap();
    /// let frames: Vec<_> = p.frames().collect();
    /// assert_eq!(frames.len(), 1);
    /// assert_eq!(frames[0].unwrap().data(), &[0xAB]);
    /// ```
    pub fn parse(bytes: &'a [u8]) -> Result<Self, CannelloniError> {
        if bytes.len() < CANNELLONI_HEADER_LEN {
            return Err(CannelloniError::Truncated {
                what: "header",
                frame: 0,
                offset: 0,
                needed: CANNELLONI_HEADER_LEN,
                available: bytes.len(),
            });
        }
        if bytes[0] != CANNELLONI_VERSION {
            return Err(CannelloniError::WrongVersion { got: bytes[0] });
        }
        if bytes[1] != CANNELLONI_OP_DATA {
            return Err(CannelloniError::WrongOpCode { got: bytes[1] });
        }
        Ok(CannelloniPacket {
            bytes,
            seq: bytes[2],
            count: u16::from_be_bytes([bytes[3], bytes[4]]),
        })
    }

    /// The sequence number.
    pub fn seq(&self) -> u8 {
        self.seq
    }

    /// The frame count from the header.
    pub fn count(&self) -> u16 {
        self.count
    }

    /// The frames in order. A skipped frame (FD, error, bad length, bad id) yields an `Err`
    /// and iteration continues; truncation or an impossible length yields a last `Err`; bytes
    /// after the last frame yield a final [`CannelloniError::TrailingBytes`]. A packet with
    /// count 0 yields nothing, whatever follows its header.
    pub fn frames(&self) -> CannelloniFrames<'a> {
        CannelloniFrames {
            bytes: self.bytes,
            pos: CANNELLONI_HEADER_LEN,
            index: 0,
            count: self.count,
            done: self.count == 0,
        }
    }
}

/// Iterator over the frames of a [`CannelloniPacket`].
#[derive(Debug, Clone)]
pub struct CannelloniFrames<'a> {
    bytes: &'a [u8],
    pos: usize,
    index: u16,
    count: u16,
    done: bool,
}

impl Iterator for CannelloniFrames<'_> {
    type Item = Result<CanFrame, CannelloniError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        if self.index == self.count {
            self.done = true;
            let extra = self.bytes.len() - self.pos;
            return (extra > 0).then_some(Err(CannelloniError::TrailingBytes {
                offset: self.pos as u64,
                extra,
            }));
        }
        let index = u64::from(self.index);
        match parse_frame(&self.bytes[self.pos..], self.pos as u64, index) {
            Parsed::Frame(result, used) => {
                self.pos += used;
                self.index += 1;
                Some(result)
            }
            Parsed::Fatal(e) => {
                self.done = true;
                Some(Err(e))
            }
        }
    }
}

/// Encodes a whole packet (header with `seq` and the count, then `frames`) into `out`;
/// returns the bytes written.
pub fn cannelloni_encode_packet(
    seq: u8,
    frames: &[CanFrame],
    out: &mut [u8],
) -> Result<usize, CannelloniError> {
    let count = u16::try_from(frames.len()).map_err(|_| CannelloniError::TooManyFrames {
        count: frames.len(),
    })?;
    let needed = CANNELLONI_HEADER_LEN + frames.iter().map(cannelloni_frame_len).sum::<usize>();
    if out.len() < needed {
        return Err(CannelloniError::BufferTooSmall {
            needed,
            got: out.len(),
        });
    }
    write_header(out, seq, count);
    let mut n = CANNELLONI_HEADER_LEN;
    for f in frames {
        n += cannelloni_encode_frame(f, &mut out[n..])?;
    }
    Ok(n)
}

fn write_header(out: &mut [u8], seq: u8, count: u16) {
    let c = count.to_be_bytes();
    out[..CANNELLONI_HEADER_LEN].copy_from_slice(&[
        CANNELLONI_VERSION,
        CANNELLONI_OP_DATA,
        seq,
        c[0],
        c[1],
    ]);
}

/// Packs frames into one packet buffer of a fixed payload size, allocated once.
#[derive(Debug, Clone)]
pub struct CannelloniEncoder {
    buf: Box<[u8]>,
    len: usize,
    count: u16,
    seq: u8,
}

impl CannelloniEncoder {
    /// Smallest usable payload: the header and one classic frame.
    pub const MIN_PAYLOAD: usize = CANNELLONI_HEADER_LEN + CANNELLONI_MAX_CLASSIC_FRAME_LEN;

    /// An empty encoder for packets of at most `max_payload_bytes` (1472 for a 1500-byte
    /// IPv4 MTU, see [`cannelloni_udp_payload_len`]); the first packet has sequence number 0.
    pub fn new(max_payload_bytes: usize) -> Result<Self, CannelloniError> {
        if !(Self::MIN_PAYLOAD..=CANNELLONI_MAX_UDP_PAYLOAD).contains(&max_payload_bytes) {
            return Err(CannelloniError::PayloadSize {
                got: max_payload_bytes,
                min: Self::MIN_PAYLOAD,
                max: CANNELLONI_MAX_UDP_PAYLOAD,
            });
        }
        Ok(CannelloniEncoder {
            buf: vec![0u8; max_payload_bytes].into_boxed_slice(),
            len: CANNELLONI_HEADER_LEN,
            count: 0,
            seq: 0,
        })
    }

    /// True when `frame` fits in the current packet.
    pub fn has_room_for(&self, frame: &CanFrame) -> bool {
        self.count < u16::MAX && self.len + cannelloni_frame_len(frame) <= self.buf.len()
    }

    /// True when not even a full 8-byte classic frame fits any more.
    pub fn is_full(&self) -> bool {
        self.count == u16::MAX || self.len + CANNELLONI_MAX_CLASSIC_FRAME_LEN > self.buf.len()
    }

    /// Appends `frame`; false (and nothing changes) when it does not fit: finish the packet
    /// and push again.
    pub fn push(&mut self, frame: &CanFrame) -> bool {
        if !self.has_room_for(frame) {
            return false;
        }
        // Cannot fail: room was checked above.
        match cannelloni_encode_frame(frame, &mut self.buf[self.len..]) {
            Ok(n) => {
                self.len += n;
                self.count += 1;
                true
            }
            Err(_) => false,
        }
    }

    /// Frames in the current packet.
    pub fn frames(&self) -> u16 {
        self.count
    }

    /// Bytes of the current packet, header included.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when the current packet has no frame.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// The payload size limit.
    pub fn max_payload_bytes(&self) -> usize {
        self.buf.len()
    }

    /// The sequence number the next finished packet gets.
    pub fn next_seq(&self) -> u8 {
        self.seq
    }

    /// Sets the sequence number of the next finished packet.
    pub fn set_next_seq(&mut self, seq: u8) {
        self.seq = seq;
    }

    /// Completes the packet: writes the header, advances the sequence number (wrapping after
    /// 255) and returns the bytes to send; `None` when there is no frame. The encoder starts
    /// a new packet with the next push.
    pub fn finish(&mut self) -> Option<&[u8]> {
        if self.count == 0 {
            return None;
        }
        let n = self.len;
        write_header(&mut self.buf, self.seq, self.count);
        self.seq = self.seq.wrapping_add(1);
        self.len = CANNELLONI_HEADER_LEN;
        self.count = 0;
        Some(&self.buf[..n])
    }
}

// ------------------------------------------------------------------------------------------
// Batching
// ------------------------------------------------------------------------------------------

/// Configuration of a [`CannelloniBatcher`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CannelloniConfig {
    /// Link MTU in bytes; the packet payload is the MTU minus IP and UDP headers. Default
    /// 1500 (1472 payload bytes over IPv4), bounds 576..=65535.
    pub mtu_bytes: u16,
    /// The peers talk IPv6 (40-byte IP header instead of 20). Default false.
    pub ipv6: bool,
    /// Longest time a frame waits in a batch before the batch is due, in microseconds.
    /// Default 200 (cannelloni itself defaults to 100 000): long enough to carry the burst a
    /// 1 kHz control tick sends in one packet, short enough that a request and its reply still
    /// meet within a tick or two. Bounds 0..=10 000 000; 0 makes every frame due at once.
    pub flush_timeout_us: u32,
    /// Frames per packet at which a batch is due regardless of size. Default 65535 (only the
    /// size limits), bounds 1..=65535.
    pub max_frames_per_packet: u16,
}

impl Default for CannelloniConfig {
    fn default() -> Self {
        CannelloniConfig {
            mtu_bytes: 1500,
            ipv6: false,
            flush_timeout_us: 200,
            max_frames_per_packet: u16::MAX,
        }
    }
}

impl CannelloniConfig {
    /// Checks every field against its bounds.
    pub fn validate(&self) -> Result<(), CannelloniConfigError> {
        let checks = [
            ("mtu_bytes", u64::from(self.mtu_bytes), 576, 65_535),
            (
                "flush_timeout_us",
                u64::from(self.flush_timeout_us),
                0,
                10_000_000,
            ),
            (
                "max_frames_per_packet",
                u64::from(self.max_frames_per_packet),
                1,
                65_535,
            ),
        ];
        for (field, value, min, max) in checks {
            if !(min..=max).contains(&value) {
                return Err(CannelloniConfigError::OutOfRange {
                    field,
                    value,
                    min,
                    max,
                });
            }
        }
        Ok(())
    }

    /// The UDP payload bytes per packet.
    pub fn payload_bytes(&self) -> usize {
        cannelloni_udp_payload_len(self.mtu_bytes, self.ipv6)
    }
}

/// Whether a batch should be sent now.
#[must_use]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CannelloniFlush {
    /// Keep collecting.
    Later,
    /// Call [`CannelloniBatcher::flush`] and send the packet.
    Now,
}

/// Decides when to send: a batch is due when it is full (no room for another 8-byte frame),
/// holds `max_frames_per_packet` frames, or its oldest frame has waited `flush_timeout_us`.
///
/// Call [`push`](Self::push) per frame and [`poll`](Self::poll) on each tick (or at
/// [`deadline`](Self::deadline)); on [`CannelloniFlush::Now`] call [`flush`](Self::flush) and
/// send the bytes. Because a batch is declared due while one more classic frame still fits,
/// a push after `Later` never fails.
#[derive(Debug, Clone)]
pub struct CannelloniBatcher {
    encoder: CannelloniEncoder,
    max_frames: u16,
    timeout: Duration,
    first_at: Option<SimTime>,
    dropped: u64,
}

impl CannelloniBatcher {
    /// A batcher for `config`; fails when it does not validate.
    pub fn new(config: &CannelloniConfig) -> Result<Self, CannelloniConfigError> {
        config.validate()?;
        let payload = config.payload_bytes();
        let encoder =
            CannelloniEncoder::new(payload).map_err(|_| CannelloniConfigError::OutOfRange {
                field: "mtu_bytes",
                value: u64::from(config.mtu_bytes),
                min: 576,
                max: 65_535,
            })?;
        Ok(CannelloniBatcher {
            encoder,
            max_frames: config.max_frames_per_packet,
            timeout: Duration::from_micros(u64::from(config.flush_timeout_us)),
            first_at: None,
            dropped: 0,
        })
    }

    /// Adds `frame` received at `now`. Fails (and counts the frame as dropped) only when the
    /// caller ignored an earlier `Now`.
    pub fn push(
        &mut self,
        now: SimTime,
        frame: &CanFrame,
    ) -> Result<CannelloniFlush, CannelloniError> {
        if !self.encoder.push(frame) {
            self.dropped += 1;
            return Err(CannelloniError::PacketFull {
                frames: self.encoder.frames(),
                len: self.encoder.len(),
            });
        }
        self.first_at.get_or_insert(now);
        Ok(self.poll(now))
    }

    /// Whether the batch is due at `now`.
    pub fn poll(&self, now: SimTime) -> CannelloniFlush {
        let due = !self.encoder.is_empty()
            && (self.encoder.is_full()
                || self.encoder.frames() >= self.max_frames
                || self.deadline().is_some_and(|d| now >= d));
        if due {
            CannelloniFlush::Now
        } else {
            CannelloniFlush::Later
        }
    }

    /// When the current batch becomes due by time; `None` when empty.
    pub fn deadline(&self) -> Option<SimTime> {
        self.first_at.map(|t| t + self.timeout)
    }

    /// Completes the batch and returns the packet to send; `None` when empty.
    pub fn flush(&mut self) -> Option<&[u8]> {
        self.first_at = None;
        self.encoder.finish()
    }

    /// Frames in the current batch.
    pub fn pending_frames(&self) -> u16 {
        self.encoder.frames()
    }

    /// Frames dropped by pushes into a due batch.
    pub fn dropped_frames(&self) -> u64 {
        self.dropped
    }

    /// The sequence number of the next packet.
    pub fn next_seq(&self) -> u8 {
        self.encoder.next_seq()
    }
}

// ------------------------------------------------------------------------------------------
// Receiving with counters
// ------------------------------------------------------------------------------------------

/// Counters of a [`CannelloniReceiver`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CannelloniRxStatus {
    /// Packets with a valid header (empty ones included).
    pub packets: u64,
    /// Packets with count 0 (ignored).
    pub empty_packets: u64,
    /// Packets rejected for their header (short, wrong version, wrong op code).
    pub bad_headers: u64,
    /// Packets cut short or with an impossible length (frames before the fault delivered).
    pub truncated_packets: u64,
    /// Packets with bytes after their last frame (all frames delivered).
    pub trailing_bytes_packets: u64,
    /// Classic frames delivered.
    pub frames: u64,
    /// CAN FD frames skipped.
    pub fd_frames: u64,
    /// Error frames skipped.
    pub error_frames: u64,
    /// Frames skipped for a bad length or id.
    pub bad_frames: u64,
    /// Packets missing by sequence number (`seq` not one more than the last; reordering also
    /// counts, so this is an estimate).
    pub seq_gaps: u64,
    /// The last error seen.
    pub last_error: Option<CannelloniError>,
}

impl CannelloniRxStatus {
    fn count(&mut self, e: CannelloniError) {
        match e {
            CannelloniError::FdFrame { .. } => self.fd_frames += 1,
            CannelloniError::ErrorFrame { .. } => self.error_frames += 1,
            CannelloniError::BadLength { .. } | CannelloniError::IdOutOfRange { .. } => {
                self.bad_frames += 1;
            }
            CannelloniError::TrailingBytes { .. } => self.trailing_bytes_packets += 1,
            CannelloniError::WrongVersion { .. }
            | CannelloniError::WrongOpCode { .. }
            | CannelloniError::Truncated { what: "header", .. } => self.bad_headers += 1,
            _ => self.truncated_packets += 1,
        }
        self.last_error = Some(e);
    }
}

/// Reads UDP packets, hands out their classic frames and counts everything else.
#[derive(Debug, Clone, Default)]
pub struct CannelloniReceiver {
    last_seq: Option<u8>,
    status: CannelloniRxStatus,
}

impl CannelloniReceiver {
    /// A receiver that has seen nothing.
    pub fn new() -> Self {
        Self::default()
    }

    /// Reads one datagram, calling `on_frame` for each classic frame; returns how many were
    /// delivered. A bad header is returned as the error (nothing delivered); faults inside the
    /// packet are counted in [`status`](Self::status) and the frames around them still
    /// delivered where they can be framed.
    pub fn handle_packet(
        &mut self,
        bytes: &[u8],
        mut on_frame: impl FnMut(CanFrame),
    ) -> Result<u16, CannelloniError> {
        let packet = match CannelloniPacket::parse(bytes) {
            Ok(p) => p,
            Err(e) => {
                self.status.count(e);
                return Err(e);
            }
        };
        self.status.packets += 1;
        if let Some(last) = self.last_seq {
            let expected = last.wrapping_add(1);
            self.status.seq_gaps += u64::from(packet.seq().wrapping_sub(expected));
        }
        self.last_seq = Some(packet.seq());
        if packet.count() == 0 {
            self.status.empty_packets += 1;
            return Ok(0);
        }
        let mut delivered = 0u16;
        for item in packet.frames() {
            match item {
                Ok(f) => {
                    self.status.frames += 1;
                    delivered += 1;
                    on_frame(f);
                }
                Err(e) => self.status.count(e),
            }
        }
        Ok(delivered)
    }

    /// The counters.
    pub fn status(&self) -> CannelloniRxStatus {
        self.status
    }
}

// ------------------------------------------------------------------------------------------
// TCP stream
// ------------------------------------------------------------------------------------------

/// Counters of a [`CannelloniStreamDecoder`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CannelloniStreamStatus {
    /// Bytes taken in.
    pub bytes: u64,
    /// Classic frames delivered.
    pub frames: u64,
    /// CAN FD frames skipped.
    pub fd_frames: u64,
    /// Error frames skipped.
    pub error_frames: u64,
    /// Frames skipped for a bad length or id.
    pub bad_frames: u64,
    /// Bytes ignored after the stream failed.
    pub bytes_after_failure: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum StreamState {
    Handshake,
    Frames,
    Failed,
}

/// Incremental decoder for a cannelloni TCP stream: the 12-byte handshake, then frames back
/// to back. Bytes may arrive split anywhere. A wrong handshake or an impossible length fails
/// the stream for good (there is no delimiter to resynchronise on): close the connection.
#[derive(Debug, Clone)]
pub struct CannelloniStreamDecoder {
    state: StreamState,
    buf: [u8; MAX_WIRE_FRAME],
    len: usize,
    need: usize,
    frame_index: u64,
    frame_offset: u64,
    status: CannelloniStreamStatus,
}

impl Default for CannelloniStreamDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl CannelloniStreamDecoder {
    /// A decoder that expects the handshake first.
    pub fn new() -> Self {
        CannelloniStreamDecoder {
            state: StreamState::Handshake,
            buf: [0; MAX_WIRE_FRAME],
            len: 0,
            need: CANNELLONI_TCP_HANDSHAKE.len(),
            frame_index: 0,
            frame_offset: CANNELLONI_TCP_HANDSHAKE.len() as u64,
            status: CannelloniStreamStatus::default(),
        }
    }

    /// A decoder for a stream whose handshake was already consumed.
    pub fn without_handshake() -> Self {
        CannelloniStreamDecoder {
            state: StreamState::Frames,
            need: 5,
            frame_offset: 0,
            ..Self::new()
        }
    }

    /// Takes one byte; returns a frame or an error when `byte` completed one.
    pub fn push(&mut self, byte: u8) -> Option<Result<CanFrame, CannelloniError>> {
        self.status.bytes += 1;
        if self.state == StreamState::Failed {
            self.status.bytes_after_failure += 1;
            return None;
        }
        self.buf[self.len] = byte;
        self.len += 1;
        if self.len < self.need {
            return None;
        }
        match self.state {
            StreamState::Handshake => {
                self.len = 0;
                self.need = 5;
                if &self.buf[..12] == CANNELLONI_TCP_HANDSHAKE {
                    self.state = StreamState::Frames;
                    None
                } else {
                    self.state = StreamState::Failed;
                    let mut got = [0u8; 12];
                    got.copy_from_slice(&self.buf[..12]);
                    Some(Err(CannelloniError::BadHandshake { got }))
                }
            }
            StreamState::Frames if self.len == 5 => {
                let head = [
                    self.buf[0],
                    self.buf[1],
                    self.buf[2],
                    self.buf[3],
                    self.buf[4],
                ];
                match wire_len(&head) {
                    Ok(total) if total > 5 => {
                        self.need = total;
                        None
                    }
                    Ok(_) => self.complete(),
                    Err(len) => {
                        self.state = StreamState::Failed;
                        Some(Err(CannelloniError::LengthTooLarge {
                            frame: self.frame_index,
                            offset: self.frame_offset,
                            len,
                        }))
                    }
                }
            }
            StreamState::Frames => self.complete(),
            StreamState::Failed => None,
        }
    }

    fn complete(&mut self) -> Option<Result<CanFrame, CannelloniError>> {
        let n = self.len;
        let parsed = parse_frame(&self.buf[..n], self.frame_offset, self.frame_index);
        self.frame_index += 1;
        self.frame_offset += n as u64;
        self.len = 0;
        self.need = 5;
        let result = match parsed {
            Parsed::Frame(r, _) => r,
            Parsed::Fatal(e) => {
                self.state = StreamState::Failed;
                Err(e)
            }
        };
        match &result {
            Ok(_) => self.status.frames += 1,
            Err(CannelloniError::FdFrame { .. }) => self.status.fd_frames += 1,
            Err(CannelloniError::ErrorFrame { .. }) => self.status.error_frames += 1,
            Err(_) => self.status.bad_frames += 1,
        }
        Some(result)
    }

    /// Feeds `bytes`, handing each completed frame or error to `f`.
    pub fn feed(&mut self, bytes: &[u8], mut f: impl FnMut(Result<CanFrame, CannelloniError>)) {
        for &b in bytes {
            if let Some(r) = self.push(b) {
                f(r);
            }
        }
    }

    /// True once the handshake was received.
    pub fn handshake_done(&self) -> bool {
        self.state != StreamState::Handshake
    }

    /// True after a bad handshake or an impossible length; the connection should be closed.
    pub fn is_failed(&self) -> bool {
        self.state == StreamState::Failed
    }

    /// Bytes of an unfinished frame (or handshake) held.
    pub fn pending(&self) -> usize {
        self.len
    }

    /// The counters.
    pub fn status(&self) -> CannelloniStreamStatus {
        self.status
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// protocols.md §3.1 computed example: seq 7; std 0x123 `11 22 33`; ext 0x12345678 `AA`;
    /// FD std 0x456, 12 bytes, BRS.
    const EXAMPLE: &[u8] = &[
        0x02, 0x00, 0x07, 0x00, 0x03, // header
        0x00, 0x00, 0x01, 0x23, 0x03, 0x11, 0x22, 0x33, // std
        0x92, 0x34, 0x56, 0x78, 0x01, 0xAA, // ext
        0x00, 0x00, 0x04, 0x56, 0x8C, 0x01, 0x00, 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08,
        0x09, 0x0A, 0x0B, // FD
    ];

    fn classic_pair() -> [CanFrame; 2] {
        [
            CanFrame::standard(0x123, &[0x11, 0x22, 0x33]).unwrap(),
            CanFrame::extended(0x1234_5678, &[0xAA]).unwrap(),
        ]
    }

    #[test]
    fn decodes_the_documented_example_and_reports_the_fd_frame() {
        let p = CannelloniPacket::parse(EXAMPLE).unwrap();
        assert_eq!((p.seq(), p.count()), (7, 3));
        let items: Vec<_> = p.frames().collect();
        let [a, b] = classic_pair();
        assert_eq!(
            items,
            vec![
                Ok(a),
                Ok(b),
                Err(CannelloniError::FdFrame {
                    frame: 2,
                    can_id: 0x456,
                    len: 12,
                    flags: 0x01
                })
            ]
        );
        assert!(items[2].unwrap_err().is_skipped_frame());
        assert!(items[2].unwrap_err().to_string().contains("CAN FD"));
        let mut rx = CannelloniReceiver::new();
        let mut got = Vec::new();
        assert_eq!(rx.handle_packet(EXAMPLE, |f| got.push(f)), Ok(2));
        assert_eq!(got, classic_pair());
        let s = rx.status();
        assert_eq!(
            (s.packets, s.frames, s.fd_frames, s.truncated_packets),
            (1, 2, 1, 0)
        );
    }

    #[test]
    fn encodes_the_documented_classic_frames() {
        let mut out = [0u8; 64];
        let n = cannelloni_encode_packet(7, &classic_pair(), &mut out).unwrap();
        let mut want = EXAMPLE[..19].to_vec();
        want[4] = 2; // two frames instead of three
        assert_eq!(&out[..n], &want[..]);
        let mut e = CannelloniEncoder::new(1472).unwrap();
        e.set_next_seq(7);
        for f in classic_pair() {
            assert!(e.push(&f));
        }
        assert_eq!(e.finish(), Some(&want[..]));
        assert_eq!(e.next_seq(), 8);
        assert_eq!(e.finish(), None, "nothing pushed since");
    }

    #[test]
    fn remote_frames_keep_the_dlc_and_omit_data() {
        let r = CanFrame::new_remote(ExtendedId::new(0x1ABC).unwrap(), 4).unwrap();
        let mut out = [0u8; 16];
        let n = cannelloni_encode_frame(&r, &mut out).unwrap();
        assert_eq!(&out[..n], &[0xC0, 0x00, 0x1A, 0xBC, 0x04]);
        let mut pkt = vec![2, 0, 0, 0, 1];
        pkt.extend_from_slice(&out[..n]);
        let got: Vec<_> = CannelloniPacket::parse(&pkt).unwrap().frames().collect();
        assert_eq!(got, vec![Ok(r)]);
    }

    #[test]
    fn truncation_names_the_field_and_offset() {
        let cut = |n: usize| -> Vec<Result<CanFrame, CannelloniError>> {
            CannelloniPacket::parse(&EXAMPLE[..n])
                .unwrap()
                .frames()
                .collect()
        };
        // Inside the first frame's data.
        assert_eq!(
            cut(11),
            vec![Err(CannelloniError::Truncated {
                what: "data",
                frame: 0,
                offset: 10,
                needed: 3,
                available: 1
            })]
        );
        // Inside the second frame's id: the first frame is still delivered.
        let items = cut(15);
        assert_eq!(items[0], Ok(classic_pair()[0]));
        assert_eq!(
            items[1],
            Err(CannelloniError::Truncated {
                what: "can_id",
                frame: 1,
                offset: 13,
                needed: 4,
                available: 2
            })
        );
        // Missing the FD flags byte and the len byte.
        assert!(matches!(
            cut(24).last(),
            Some(Err(CannelloniError::Truncated {
                what: "CAN FD flags",
                offset: 24,
                ..
            }))
        ));
        assert!(matches!(
            cut(23).last(),
            Some(Err(CannelloniError::Truncated {
                what: "len",
                offset: 23,
                ..
            }))
        ));
        assert_eq!(
            CannelloniPacket::parse(&EXAMPLE[..4]).unwrap_err(),
            CannelloniError::Truncated {
                what: "header",
                frame: 0,
                offset: 0,
                needed: 5,
                available: 4
            }
        );
        let msg = cut(11)[0].unwrap_err().to_string();
        assert!(
            msg.contains("data") && msg.contains("frame 0") && msg.contains("byte 10"),
            "{msg}"
        );
        let mut rx = CannelloniReceiver::new();
        assert_eq!(rx.handle_packet(&EXAMPLE[..15], |_| {}), Ok(1));
        assert_eq!(rx.status().truncated_packets, 1);
    }

    #[test]
    fn wrong_version_and_op_code_are_rejected() {
        let mut p = EXAMPLE.to_vec();
        p[0] = 1;
        assert_eq!(
            CannelloniPacket::parse(&p).unwrap_err(),
            CannelloniError::WrongVersion { got: 1 }
        );
        p[0] = 2;
        p[1] = 1; // ACK
        assert_eq!(
            CannelloniPacket::parse(&p).unwrap_err(),
            CannelloniError::WrongOpCode { got: 1 }
        );
        let mut rx = CannelloniReceiver::new();
        let mut n = 0;
        assert!(rx.handle_packet(&p, |_| n += 1).is_err());
        assert_eq!((n, rx.status().bad_headers, rx.status().packets), (0, 1, 0));
    }

    #[test]
    fn count_zero_is_ignored_whatever_follows() {
        let p = [2, 0, 9, 0, 0, 0xFF, 0xFF];
        assert_eq!(CannelloniPacket::parse(&p).unwrap().frames().count(), 0);
        let mut rx = CannelloniReceiver::new();
        assert_eq!(rx.handle_packet(&p, |_| panic!("no frame expected")), Ok(0));
        assert_eq!(rx.status().empty_packets, 1);
        assert_eq!(rx.status().last_error, None);
    }

    #[test]
    fn skipped_and_trailing_frames_are_reported() {
        let mut p = vec![2, 0, 0, 0, 4];
        p.extend_from_slice(&[0x20, 0, 0, 0x04, 8, 0, 0, 0, 0, 0, 0, 0, 0]); // error frame
        p.extend_from_slice(&[0, 0, 0x08, 0x00, 0]); // 11-bit id 0x800
        p.extend_from_slice(&[0, 0, 0, 1, 9, 0, 0, 0, 0, 0, 0, 0, 0, 0]); // classic len 9
        p.extend_from_slice(&[0, 0, 0, 2, 1, 0x42]); // good
        p.extend_from_slice(&[0xEE, 0xEE]); // trailing
        let items: Vec<_> = CannelloniPacket::parse(&p).unwrap().frames().collect();
        assert_eq!(
            items,
            vec![
                Err(CannelloniError::ErrorFrame {
                    frame: 0,
                    can_id: 0x2000_0004
                }),
                Err(CannelloniError::IdOutOfRange {
                    frame: 1,
                    can_id: 0x800
                }),
                Err(CannelloniError::BadLength { frame: 2, len: 9 }),
                Ok(CanFrame::standard(2, &[0x42]).unwrap()),
                Err(CannelloniError::TrailingBytes {
                    offset: 43,
                    extra: 2
                }),
            ]
        );
        // A length above 64 stops the packet.
        let p = [2, 0, 0, 0, 2, 0, 0, 0, 1, 0xC1, 0, 0, 0, 0];
        let items: Vec<_> = CannelloniPacket::parse(&p).unwrap().frames().collect();
        assert_eq!(
            items,
            vec![Err(CannelloniError::LengthTooLarge {
                frame: 0,
                offset: 5,
                len: 65
            })]
        );
    }

    #[test]
    fn receiver_counts_sequence_gaps_across_the_wrap() {
        let mut rx = CannelloniReceiver::new();
        for seq in [254u8, 255, 0, 2] {
            let mut out = [0u8; 32];
            let n = cannelloni_encode_packet(seq, &classic_pair()[..1], &mut out).unwrap();
            rx.handle_packet(&out[..n], |_| {}).unwrap();
        }
        assert_eq!(rx.status().seq_gaps, 1);
        assert_eq!(rx.status().frames, 4);
    }

    #[test]
    fn encoder_fills_to_the_mtu_payload_and_wraps_seq() {
        assert_eq!(cannelloni_udp_payload_len(1500, false), 1472);
        assert_eq!(cannelloni_udp_payload_len(1500, true), 1452);
        let mut e = CannelloniEncoder::new(1472).unwrap();
        let f = CanFrame::standard(0x7FF, &[0xFF; 8]).unwrap();
        let mut n = 0;
        while e.push(&f) {
            n += 1;
        }
        assert_eq!(n, (1472 - 5) / 13);
        assert!(e.is_full());
        assert!(
            e.push(&CanFrame::standard(1, &[]).unwrap()),
            "a 5-byte frame still fits"
        );
        assert!(e.len() <= 1472);
        e.set_next_seq(255);
        assert_eq!(
            e.finish().map(|p| (p[2], p.len())),
            Some((255, 5 + n * 13 + 5))
        );
        assert_eq!(e.next_seq(), 0);
        assert!(e.is_empty());
        assert!(matches!(
            CannelloniEncoder::new(17),
            Err(CannelloniError::PayloadSize { got: 17, .. })
        ));
        assert!(CannelloniEncoder::new(18).is_ok());
        assert!(CannelloniEncoder::new(65_508).is_err());
    }

    fn ms(m: u64) -> SimTime {
        SimTime::from_millis(m)
    }

    #[test]
    fn batcher_flushes_on_timeout() {
        let cfg = CannelloniConfig {
            flush_timeout_us: 1000,
            ..CannelloniConfig::default()
        };
        let mut b = CannelloniBatcher::new(&cfg).unwrap();
        let f = classic_pair()[0];
        assert_eq!(b.poll(ms(0)), CannelloniFlush::Later);
        assert_eq!(b.deadline(), None);
        assert_eq!(
            b.push(SimTime::from_micros(100), &f),
            Ok(CannelloniFlush::Later)
        );
        assert_eq!(
            b.push(SimTime::from_micros(900), &f),
            Ok(CannelloniFlush::Later)
        );
        assert_eq!(b.deadline(), Some(SimTime::from_micros(1_100)));
        assert_eq!(b.poll(SimTime::from_micros(1_099)), CannelloniFlush::Later);
        assert_eq!(b.poll(SimTime::from_micros(1_100)), CannelloniFlush::Now);
        let pkt = b.flush().unwrap().to_vec();
        let got: Vec<_> = CannelloniPacket::parse(&pkt).unwrap().frames().collect();
        assert_eq!(got, vec![Ok(f), Ok(f)]);
        assert_eq!(b.deadline(), None);
        assert_eq!(b.flush(), None);
        assert_eq!(b.next_seq(), 1);
    }

    #[test]
    fn batcher_flushes_on_count_and_size() {
        let cfg = CannelloniConfig {
            max_frames_per_packet: 3,
            ..Default::default()
        };
        let mut b = CannelloniBatcher::new(&cfg).unwrap();
        let f = classic_pair()[1];
        assert_eq!(b.push(ms(0), &f), Ok(CannelloniFlush::Later));
        assert_eq!(b.push(ms(0), &f), Ok(CannelloniFlush::Later));
        assert_eq!(b.push(ms(0), &f), Ok(CannelloniFlush::Now));
        assert_eq!(b.flush().map(|p| p[4]), Some(3));
        // By size: a 576-byte MTU holds (548 - 5) / 13 = 41 full frames.
        let cfg = CannelloniConfig {
            mtu_bytes: 576,
            flush_timeout_us: 10_000_000,
            ..Default::default()
        };
        let mut b = CannelloniBatcher::new(&cfg).unwrap();
        let full = CanFrame::extended(1, &[0; 8]).unwrap();
        for _ in 0..40 {
            assert_eq!(b.push(ms(0), &full), Ok(CannelloniFlush::Later));
        }
        assert_eq!(b.push(ms(0), &full), Ok(CannelloniFlush::Now));
        // Ignoring Now until the frame no longer fits drops it.
        let mut dropped = 0;
        for _ in 0..2 {
            if b.push(ms(0), &full).is_err() {
                dropped += 1;
            }
        }
        assert_eq!((dropped, b.dropped_frames()), (2, 2));
        let pkt = b.flush().unwrap();
        assert!(pkt.len() <= 548);
        assert_eq!(u16::from_be_bytes([pkt[3], pkt[4]]), 41);
    }

    #[test]
    fn batcher_with_zero_timeout_is_due_at_once() {
        let cfg = CannelloniConfig {
            flush_timeout_us: 0,
            ..Default::default()
        };
        let mut b = CannelloniBatcher::new(&cfg).unwrap();
        assert_eq!(b.push(ms(5), &classic_pair()[0]), Ok(CannelloniFlush::Now));
    }

    #[test]
    fn config_rejects_invalid_values() {
        let cases = [
            (
                CannelloniConfig {
                    mtu_bytes: 575,
                    ..Default::default()
                },
                "mtu_bytes",
            ),
            (
                CannelloniConfig {
                    mtu_bytes: 0,
                    ..Default::default()
                },
                "mtu_bytes",
            ),
            (
                CannelloniConfig {
                    flush_timeout_us: 10_000_001,
                    ..Default::default()
                },
                "flush_timeout_us",
            ),
            (
                CannelloniConfig {
                    max_frames_per_packet: 0,
                    ..Default::default()
                },
                "max_frames_per_packet",
            ),
        ];
        for (cfg, field) in cases {
            let err = CannelloniBatcher::new(&cfg).unwrap_err();
            assert!(err.to_string().contains(field), "{field}: {err}");
        }
        let cfg: CannelloniConfig = toml::from_str("mtu_bytes = 9000\nipv6 = true").unwrap();
        assert_eq!(cfg.payload_bytes(), 8952);
        assert_eq!(cfg.flush_timeout_us, 200);
        assert!(toml::from_str::<CannelloniConfig>("mtu = 1500").is_err());
    }

    #[test]
    fn tcp_stream_decodes_across_arbitrary_splits() {
        let mut stream = CANNELLONI_TCP_HANDSHAKE.to_vec();
        stream.extend_from_slice(&EXAMPLE[5..]);
        for split in 1..stream.len() {
            let mut d = CannelloniStreamDecoder::new();
            let mut got = Vec::new();
            d.feed(&stream[..split], |r| got.push(r));
            d.feed(&stream[split..], |r| got.push(r));
            let [a, b] = classic_pair();
            assert_eq!(got.len(), 3, "split {split}");
            assert_eq!((got[0], got[1]), (Ok(a), Ok(b)));
            assert!(matches!(
                got[2],
                Err(CannelloniError::FdFrame {
                    frame: 2,
                    len: 12,
                    ..
                })
            ));
            assert!(d.handshake_done() && !d.is_failed());
            assert_eq!(d.pending(), 0);
            assert_eq!((d.status().frames, d.status().fd_frames), (2, 1));
        }
    }

    #[test]
    fn tcp_stream_fails_on_a_bad_handshake_or_length() {
        let mut d = CannelloniStreamDecoder::new();
        let mut got = Vec::new();
        d.feed(b"CANNELLONIv2\x00\x00\x00\x01\x00", |r| got.push(r));
        assert_eq!(
            got,
            vec![Err(CannelloniError::BadHandshake {
                got: *b"CANNELLONIv2"
            })]
        );
        assert!(d.is_failed());
        assert_eq!(d.status().bytes_after_failure, 5);
        let mut d = CannelloniStreamDecoder::without_handshake();
        let mut got = Vec::new();
        d.feed(&[0, 0, 0, 1, 1, 0x55, 0, 0, 0, 2, 0x7F, 0, 0], |r| {
            got.push(r)
        });
        assert_eq!(
            got,
            vec![
                Ok(CanFrame::standard(1, &[0x55]).unwrap()),
                Err(CannelloniError::LengthTooLarge {
                    frame: 1,
                    offset: 6,
                    len: 127
                })
            ]
        );
        assert!(d.is_failed());
    }

    fn any_frame() -> impl Strategy<Value = CanFrame> {
        (
            any::<bool>(),
            any::<bool>(),
            any::<u32>(),
            proptest::collection::vec(any::<u8>(), 0..=8),
        )
            .prop_map(|(ext, rtr, id, data)| {
                let id: firmware_sim::Id = if ext {
                    ExtendedId::new(id & ID_MASK).unwrap().into()
                } else {
                    StandardId::new((id & 0x7FF) as u16).unwrap().into()
                };
                if rtr {
                    CanFrame::new_remote(id, data.len()).unwrap()
                } else {
                    CanFrame::new(id, &data).unwrap()
                }
            })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(128))]

        #[test]
        fn packet_round_trip(seq in any::<u8>(), frames in proptest::collection::vec(any_frame(), 0..40)) {
            let mut out = vec![0u8; 1024];
            let n = cannelloni_encode_packet(seq, &frames, &mut out).unwrap();
            let p = CannelloniPacket::parse(&out[..n]).unwrap();
            prop_assert_eq!(p.seq(), seq);
            prop_assert_eq!(usize::from(p.count()), frames.len());
            let got: Result<Vec<_>, _> = p.frames().collect();
            prop_assert_eq!(got.unwrap(), frames.clone());
            // The same frames through the TCP stream decoder.
            let mut d = CannelloniStreamDecoder::without_handshake();
            let mut streamed = Vec::new();
            d.feed(&out[CANNELLONI_HEADER_LEN..n], |r| streamed.push(r.unwrap()));
            prop_assert_eq!(streamed, frames);
        }

        #[test]
        fn encoder_never_exceeds_its_payload(
            payload in 18usize..400,
            frames in proptest::collection::vec(any_frame(), 0..80),
        ) {
            let mut e = CannelloniEncoder::new(payload).unwrap();
            let mut sent = Vec::new();
            let mut decoded = Vec::new();
            for f in &frames {
                if !e.push(f) {
                    let pkt = e.finish().unwrap();
                    prop_assert!(pkt.len() <= payload);
                    decoded.extend(CannelloniPacket::parse(pkt).unwrap().frames().map(Result::unwrap));
                    prop_assert!(e.push(f));
                }
                sent.push(*f);
            }
            if let Some(pkt) = e.finish() {
                prop_assert!(pkt.len() <= payload);
                decoded.extend(CannelloniPacket::parse(pkt).unwrap().frames().map(Result::unwrap));
            }
            prop_assert_eq!(decoded, sent);
        }

        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..200), header in any::<bool>()) {
            let mut bytes = bytes;
            if header && bytes.len() >= 2 {
                bytes[0] = 2;
                bytes[1] = 0;
            }
            let mut rx = CannelloniReceiver::new();
            let _ = rx.handle_packet(&bytes, |_| {});
            if let Ok(p) = CannelloniPacket::parse(&bytes) {
                prop_assert!(p.frames().count() <= usize::from(p.count()) + 1);
            }
            let mut d = CannelloniStreamDecoder::new();
            d.feed(&bytes, |_| {});
            let mut d = CannelloniStreamDecoder::without_handshake();
            d.feed(&bytes, |_| {});
            prop_assert_eq!(d.status().bytes, bytes.len() as u64);
            prop_assert!(d.pending() < MAX_WIRE_FRAME);
        }
    }
}
