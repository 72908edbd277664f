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
//! instead ([`SlcanAckStyle`]). Linux's slcan line discipline and python-can both ignore these
//! acknowledgements, so either style works with them.
//!
//! ## Bit-rate codes and the S7 conflict
//!
//! `S0`..`S8` select 10k, 20k, 50k, 100k, 125k, 250k, 500k, *S7*, 1M bit/s. What S7 means is
//! disputed: Lawicel, CanHacker, USBtin, the Nakakiyo CANable 2 firmware and the Linux kernel
//! read it as 800 kbit/s; the CANable 1 firmware and python-can (`750000: "S7"`) as 750 kbit/s.
//! Both readings send the same bytes, so the adapter accepts `S7`, records the code, and
//! reports the rate under the convention it was configured with ([`SlcanS7`]). python-can's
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

use core::time::Duration;

use firmware_sim::{CanFrame, ExtendedId, SimTime, StandardId};
use serde::{Deserialize, Serialize};

/// The longest line [`SlcanLineReader`] keeps, terminator excluded. The longest valid classic
/// line, `T1111222281122334455667788EA5F`, is 30 bytes; the slack leaves room for the custom
/// timing and filter commands and for vendor extensions to be refused cleanly.
pub const SLCAN_LINE_CAPACITY: usize = 64;

/// The longest encoded frame, terminator and timestamp included (31 bytes).
pub const SLCAN_MAX_FRAME_LEN: usize = 31;

/// The millisecond timestamp counter wraps to zero here (the largest value is `0xEA5F`).
pub const SLCAN_TIMESTAMP_WRAP_MS: u16 = 60_000;

const CR: u8 = b'\r';
const BEL: u8 = 0x07;
const HEX_UPPER: &[u8; 16] = b"0123456789ABCDEF";

/// What was wrong with an SLCAN line or request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum SlcanError {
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
pub enum SlcanConfigError {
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
        s7: SlcanS7,
        /// What S7 means under it.
        s7_bps: u32,
    },
}

// ------------------------------------------------------------------------------------------
// Frame codec
// ------------------------------------------------------------------------------------------

/// A frame decoded from a line, with the adapter's timestamp when the line carried one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SlcanFrame {
    /// The frame.
    pub frame: CanFrame,
    /// The adapter's millisecond counter (0..=0xEA5F by the spec; any 4 hex digits are
    /// accepted), `None` when the line had no timestamp.
    pub timestamp_ms: Option<u16>,
}

/// The SLCAN timestamp for `elapsed`: whole milliseconds modulo 60 000.
pub fn slcan_timestamp_ms(elapsed: Duration) -> u16 {
    // The remainder is < 60000, so the cast is exact.
    (elapsed.as_millis() % u128::from(SLCAN_TIMESTAMP_WRAP_MS)) as u16
}

/// The number of bytes [`slcan_encode_frame`] writes for `frame`, CR included.
pub fn slcan_encoded_len(frame: &CanFrame, with_timestamp: bool) -> usize {
    let id_digits = if frame.is_extended() { 8 } else { 3 };
    1 + id_digits + 1 + 2 * frame.data().len() + if with_timestamp { 4 } else { 0 } + 1
}

fn write_hex(out: &mut [u8], value: u32) {
    let n = out.len();
    for (i, b) in out.iter_mut().enumerate() {
        let shift = 4 * (n - 1 - i);
        *b = HEX_UPPER[((value >> shift) & 0xF) as usize];
    }
}

fn hex_value(b: u8) -> Option<u8> {
    match b {
        b'0'..=b'9' => Some(b - b'0'),
        b'A'..=b'F' => Some(b - b'A' + 10),
        b'a'..=b'f' => Some(b - b'a' + 10),
        _ => None,
    }
}

/// Parses up to 8 hex digits; on failure, the offset of the first bad digit within `digits`.
fn parse_hex(digits: &[u8]) -> Result<u32, usize> {
    let mut v = 0u32;
    for (i, &b) in digits.iter().enumerate() {
        let d = hex_value(b).ok_or(i)?;
        v = (v << 4) | u32::from(d);
    }
    Ok(v)
}

/// Encodes `frame` as an SLCAN line into `out`: `t%03X%d..`, `T%08X%d..`, `r%03X%d` or
/// `R%08X%d`, upper-case hex, the optional 4-digit millisecond timestamp (reduced modulo
/// 60 000), and a CR. Returns the number of bytes written.
///
/// ```
/// # use hilbench::slcan_encode_frame;
/// # use hilbench::firmware_sim::CanFrame;
/// let mut buf = [0u8; 32];
/// let f = CanFrame::standard(0x456, &[0x11, 0x22, 0x33]).unwrap();
/// let n = slcan_encode_frame(&f, None, &mut buf).unwrap();
/// assert_eq!(&buf[..n], b"t4563112233\r");
/// ```
pub fn slcan_encode_frame(
    frame: &CanFrame,
    timestamp_ms: Option<u16>,
    out: &mut [u8],
) -> Result<usize, SlcanError> {
    let needed = slcan_encoded_len(frame, timestamp_ms.is_some());
    if out.len() < needed {
        return Err(SlcanError::BufferTooSmall {
            needed,
            got: out.len(),
        });
    }
    let (letter, id_digits) = match (frame.is_extended(), frame.is_remote()) {
        (false, false) => (b't', 3),
        (true, false) => (b'T', 8),
        (false, true) => (b'r', 3),
        (true, true) => (b'R', 8),
    };
    out[0] = letter;
    let mut n = 1;
    write_hex(&mut out[n..n + id_digits], frame.raw_id());
    n += id_digits;
    // dlc() is at most 8 by construction of CanFrame.
    out[n] = b'0' + frame.dlc().min(8) as u8;
    n += 1;
    for &b in frame.data() {
        out[n] = HEX_UPPER[usize::from(b >> 4)];
        out[n + 1] = HEX_UPPER[usize::from(b & 0xF)];
        n += 2;
    }
    if let Some(ts) = timestamp_ms {
        write_hex(&mut out[n..n + 4], u32::from(ts % SLCAN_TIMESTAMP_WRAP_MS));
        n += 4;
    }
    out[n] = CR;
    Ok(n + 1)
}

/// Decodes one received line (`t`/`T`/`r`/`R`, with or without a trailing 4-digit timestamp)
/// into a frame. A single trailing CR is allowed and ignored. Hex may be upper or lower case;
/// the DLC must be `0`-`8` and exactly `2 * DLC` data digits must follow it (none for remote
/// frames).
///
/// ```
/// # use hilbench::slcan_decode_frame;
/// let f = slcan_decode_frame(b"T12ABCDEF2AA55").unwrap();
/// assert_eq!(f.frame.raw_id(), 0x12AB_CDEF);
/// assert_eq!(f.frame.data(), &[0xAA, 0x55]);
/// assert_eq!(f.timestamp_ms, None);
/// ```
pub fn slcan_decode_frame(line: &[u8]) -> Result<SlcanFrame, SlcanError> {
    let line = line.strip_suffix(&[CR]).unwrap_or(line);
    let &letter = line.first().ok_or(SlcanError::Empty)?;
    let (extended, remote) = match letter {
        b't' => (false, false),
        b'T' => (true, false),
        b'r' => (false, true),
        b'R' => (true, true),
        _ => return Err(SlcanError::NotAFrame { letter }),
    };
    let id_digits = if extended { 8 } else { 3 };
    let id_end = 1 + id_digits;
    if line.len() < id_end {
        return Err(SlcanError::Truncated {
            field: "identifier",
            needed: id_end,
            got: line.len(),
        });
    }
    let id = parse_hex(&line[1..id_end]).map_err(|i| SlcanError::InvalidHex {
        field: "identifier",
        position: 1 + i,
        byte: line[1 + i],
    })?;
    let max = if extended { 0x1FFF_FFFF } else { 0x7FF };
    if id > max {
        return Err(SlcanError::IdOutOfRange { id, max });
    }
    let &dlc_byte = line.get(id_end).ok_or(SlcanError::Truncated {
        field: "DLC",
        needed: id_end + 1,
        got: line.len(),
    })?;
    if !(b'0'..=b'8').contains(&dlc_byte) {
        return Err(SlcanError::BadDlc { byte: dlc_byte });
    }
    let dlc = usize::from(dlc_byte - b'0');
    let data_start = id_end + 1;
    let data_end = if remote {
        data_start
    } else {
        data_start + 2 * dlc
    };
    if line.len() < data_end {
        return Err(SlcanError::Truncated {
            field: "data",
            needed: data_end,
            got: line.len(),
        });
    }
    let mut data = [0u8; 8];
    for (k, pair) in line[data_start..data_end].chunks_exact(2).enumerate() {
        data[k] = parse_hex(pair).map_err(|i| SlcanError::InvalidHex {
            field: "data",
            position: data_start + 2 * k + i,
            byte: pair[i],
        })? as u8;
    }
    let rest = &line[data_end..];
    let timestamp_ms = match rest.len() {
        0 => None,
        4 => Some(parse_hex(rest).map_err(|i| SlcanError::InvalidHex {
            field: "timestamp",
            position: data_end + i,
            byte: rest[i],
        })? as u16),
        count => {
            return Err(SlcanError::TrailingBytes {
                position: data_end,
                count,
            });
        }
    };
    // The id was range-checked above, so these constructors succeed; map to an error anyway
    // rather than unwrap.
    let out_of_range = SlcanError::IdOutOfRange { id, max };
    let frame = match (extended, remote) {
        (false, false) => StandardId::new(id as u16).and_then(|s| CanFrame::new(s, &data[..dlc])),
        (true, false) => ExtendedId::new(id).and_then(|e| CanFrame::new(e, &data[..dlc])),
        (false, true) => StandardId::new(id as u16).and_then(|s| CanFrame::new_remote(s, dlc)),
        (true, true) => ExtendedId::new(id).and_then(|e| CanFrame::new_remote(e, dlc)),
    }
    .ok_or(out_of_range)?;
    Ok(SlcanFrame {
        frame,
        timestamp_ms,
    })
}

// ------------------------------------------------------------------------------------------
// Line splitter
// ------------------------------------------------------------------------------------------

/// How a line pushed into [`SlcanLineReader`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SlcanLineEnd {
    /// Ended by CR; the line is in [`SlcanLineReader::line`].
    Cr,
    /// Ended by BEL (an adapter's "refused"); whatever preceded it is in
    /// [`SlcanLineReader::line`] (normally nothing).
    Bel,
    /// A line longer than [`SLCAN_LINE_CAPACITY`] ended; its bytes were discarded.
    Overlong,
}

/// Splits a byte stream into SLCAN lines on CR and BEL, without allocating.
///
/// Lines longer than [`SLCAN_LINE_CAPACITY`] are discarded up to their terminator and
/// counted. LF and NUL bytes (terminal line endings, serial noise) are skipped and counted as
/// garbage, as are the bytes of discarded lines.
#[derive(Debug, Clone)]
pub struct SlcanLineReader {
    buf: [u8; SLCAN_LINE_CAPACITY],
    len: usize,
    overflowed: bool,
    complete: bool,
    lines: u64,
    overlong_lines: u64,
    garbage_bytes: u64,
}

impl Default for SlcanLineReader {
    fn default() -> Self {
        Self::new()
    }
}

impl SlcanLineReader {
    /// An empty reader.
    pub const fn new() -> Self {
        SlcanLineReader {
            buf: [0; SLCAN_LINE_CAPACITY],
            len: 0,
            overflowed: false,
            complete: false,
            lines: 0,
            overlong_lines: 0,
            garbage_bytes: 0,
        }
    }

    /// Takes one byte; returns how the line ended when `byte` was a terminator. After
    /// `Some(Cr | Bel)` the line (terminator excluded) is in [`line`](Self::line) until the
    /// next push.
    pub fn push(&mut self, byte: u8) -> Option<SlcanLineEnd> {
        if self.complete {
            self.complete = false;
            self.len = 0;
        }
        match byte {
            CR | BEL => {
                self.lines += 1;
                if self.overflowed {
                    self.overflowed = false;
                    self.len = 0;
                    self.overlong_lines += 1;
                    self.garbage_bytes += 1;
                    return Some(SlcanLineEnd::Overlong);
                }
                self.complete = true;
                Some(if byte == CR {
                    SlcanLineEnd::Cr
                } else {
                    SlcanLineEnd::Bel
                })
            }
            b'\n' | 0 => {
                self.garbage_bytes += 1;
                None
            }
            _ if self.overflowed => {
                self.garbage_bytes += 1;
                None
            }
            _ if self.len == SLCAN_LINE_CAPACITY => {
                self.overflowed = true;
                self.garbage_bytes += self.len as u64 + 1;
                self.len = 0;
                None
            }
            _ => {
                self.buf[self.len] = byte;
                self.len += 1;
                None
            }
        }
    }

    /// The line completed by the last [`push`](Self::push), terminator excluded; empty when
    /// the last push did not complete a line.
    pub fn line(&self) -> &[u8] {
        if self.complete {
            &self.buf[..self.len]
        } else {
            &[]
        }
    }

    /// Bytes of the unfinished line held so far.
    pub fn pending(&self) -> usize {
        if self.complete { 0 } else { self.len }
    }

    /// True while a line has started and not ended: bytes are held, or an overlong line is
    /// being discarded up to its terminator. LF and NUL between lines start none.
    pub fn in_line(&self) -> bool {
        !self.complete && (self.len > 0 || self.overflowed)
    }

    /// Forgets the unfinished line (counters are kept).
    pub fn clear(&mut self) {
        self.len = 0;
        self.overflowed = false;
        self.complete = false;
    }

    /// Lines terminated so far, overlong ones included.
    pub fn lines(&self) -> u64 {
        self.lines
    }

    /// Lines discarded for exceeding [`SLCAN_LINE_CAPACITY`].
    pub fn overlong_lines(&self) -> u64 {
        self.overlong_lines
    }

    /// Bytes skipped: LF, NUL, and the bytes of discarded lines.
    pub fn garbage_bytes(&self) -> u64 {
        self.garbage_bytes
    }

    /// Feeds `bytes`, copying each completed line into a stack buffer and handing it to `f`.
    fn feed(&mut self, bytes: &[u8], mut f: impl FnMut(SlcanLineEnd, &[u8])) {
        for &b in bytes {
            if let Some(end) = self.push(b) {
                let mut copy = [0u8; SLCAN_LINE_CAPACITY];
                let line = self.line();
                copy[..line.len()].copy_from_slice(line);
                f(end, &copy[..line.len()]);
            }
        }
    }
}

// ------------------------------------------------------------------------------------------
// Fixed-size queue
// ------------------------------------------------------------------------------------------

/// A fixed-capacity FIFO; `Option` slots avoid needing a filler value.
#[derive(Debug, Clone)]
struct Ring<T: Copy, const N: usize> {
    buf: [Option<T>; N],
    head: usize,
    len: usize,
}

impl<T: Copy, const N: usize> Ring<T, N> {
    fn new() -> Self {
        Ring {
            buf: [None; N],
            head: 0,
            len: 0,
        }
    }

    fn free(&self) -> usize {
        N - self.len
    }

    fn push(&mut self, v: T) -> bool {
        if self.len == N {
            return false;
        }
        self.buf[(self.head + self.len) % N] = Some(v);
        self.len += 1;
        true
    }

    fn pop(&mut self) -> Option<T> {
        if self.len == 0 {
            return None;
        }
        let v = self.buf[self.head].take();
        self.head = (self.head + 1) % N;
        self.len -= 1;
        v
    }

    /// Pushes all of `items` or none of them.
    fn push_all(&mut self, items: &[T]) -> bool {
        if items.len() > self.free() {
            return false;
        }
        for &v in items {
            self.push(v);
        }
        true
    }

    fn clear(&mut self) {
        while self.pop().is_some() {}
    }
}

impl<const N: usize> Ring<u8, N> {
    fn drain_into(&mut self, out: &mut [u8]) -> usize {
        let mut n = 0;
        while n < out.len() {
            match self.pop() {
                Some(b) => {
                    out[n] = b;
                    n += 1;
                }
                None => break,
            }
        }
        n
    }
}

// ------------------------------------------------------------------------------------------
// Bit rates, timing, flags
// ------------------------------------------------------------------------------------------

/// What `S7` means; see the module docs for who uses which.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SlcanS7 {
    /// 800 kbit/s: Lawicel, CanHacker, USBtin, CANable 2 (Nakakiyo), Linux kernel slcan.
    #[default]
    Lawicel800k,
    /// 750 kbit/s: CANable 1 firmware, python-can.
    Canable750k,
}

impl SlcanS7 {
    /// The bit rate S7 stands for under this convention.
    pub fn bitrate_bps(self) -> u32 {
        match self {
            SlcanS7::Lawicel800k => 800_000,
            SlcanS7::Canable750k => 750_000,
        }
    }
}

const BITRATES_BPS: [u32; 9] = [
    10_000, 20_000, 50_000, 100_000, 125_000, 250_000, 500_000, 0, 1_000_000,
];

/// A standard bit-rate code `S0`..`S8`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct SlcanBitrateCode(u8);

impl SlcanBitrateCode {
    /// The code `n` (0..=8), `None` above 8.
    pub fn new(n: u8) -> Option<Self> {
        (n <= 8).then_some(SlcanBitrateCode(n))
    }

    /// The code for `bitrate_bps` under `s7`, `None` when no code has that rate.
    pub fn from_bitrate_bps(bitrate_bps: u32, s7: SlcanS7) -> Option<Self> {
        (0u8..=8)
            .map(SlcanBitrateCode)
            .find(|c| c.bitrate_bps(s7) == bitrate_bps)
    }

    /// The digit `n` of `Sn`.
    pub fn code(self) -> u8 {
        self.0
    }

    /// The bit rate in bit/s under `s7`.
    pub fn bitrate_bps(self, s7: SlcanS7) -> u32 {
        if self.0 == 7 {
            s7.bitrate_bps()
        } else {
            BITRATES_BPS[usize::from(self.0.min(8))]
        }
    }

    /// The command bytes `Sn\r`.
    pub fn command(self) -> [u8; 3] {
        [b'S', b'0' + self.0, CR]
    }
}

/// Custom bit timing from an `s` command: its hex digits as register bytes. The layout is
/// device-specific (SJA1000 `BTR0 BTR1` for Lawicel and python-can, MCP2515 `CNF1..3` for
/// USBtin, prescaler/seg1/seg2/sjw for CANable 2), so it is stored, not interpreted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct SlcanCustomTiming {
    regs: [u8; 4],
    len: u8,
}

impl SlcanCustomTiming {
    /// From 2, 3 or 4 register bytes; `None` otherwise.
    pub fn new(registers: &[u8]) -> Option<Self> {
        if !(2..=4).contains(&registers.len()) {
            return None;
        }
        let mut regs = [0u8; 4];
        regs[..registers.len()].copy_from_slice(registers);
        Some(SlcanCustomTiming {
            regs,
            len: registers.len() as u8,
        })
    }

    /// The register bytes in command order.
    pub fn registers(&self) -> &[u8] {
        &self.regs[..usize::from(self.len)]
    }
}

/// The bit timing the host selected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SlcanTiming {
    /// `Sn`.
    Standard(SlcanBitrateCode),
    /// `s` with register values.
    Custom(SlcanCustomTiming),
}

/// The status byte an `F` command reads (Lawicel layout as the CANable 2 firmware implements
/// it). The adapter clears it after each `F`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub struct SlcanStatusFlags(pub u8);

impl SlcanStatusFlags {
    /// Bit 0: host-to-bus queue overflow (a send was dropped).
    pub const TX_OVERFLOW: SlcanStatusFlags = SlcanStatusFlags(0x01);
    /// Bit 1: bus-to-host overflow (a received frame or a reply was dropped).
    pub const RX_OVERFLOW: SlcanStatusFlags = SlcanStatusFlags(0x02);
    /// Bit 2: error warning (an error counter reached 96).
    pub const ERROR_WARNING: SlcanStatusFlags = SlcanStatusFlags(0x04);
    /// Bit 3: data overrun (a frame was lost by the controller).
    pub const DATA_OVERRUN: SlcanStatusFlags = SlcanStatusFlags(0x08);
    /// Bit 5: error passive (an error counter reached 128).
    pub const ERROR_PASSIVE: SlcanStatusFlags = SlcanStatusFlags(0x20);
    /// Bit 6: arbitration lost.
    pub const ARBITRATION_LOST: SlcanStatusFlags = SlcanStatusFlags(0x40);
    /// Bit 7: bus error (an error counter incremented).
    pub const BUS_ERROR: SlcanStatusFlags = SlcanStatusFlags(0x80);

    /// No flag set.
    pub const fn empty() -> Self {
        SlcanStatusFlags(0)
    }

    /// True when every bit of `other` is set here.
    pub fn contains(self, other: SlcanStatusFlags) -> bool {
        self.0 & other.0 == other.0
    }

    /// True when no bit is set.
    pub fn is_empty(self) -> bool {
        self.0 == 0
    }
}

impl core::ops::BitOr for SlcanStatusFlags {
    type Output = SlcanStatusFlags;
    fn bitor(self, rhs: Self) -> Self {
        SlcanStatusFlags(self.0 | rhs.0)
    }
}

impl core::ops::BitOrAssign for SlcanStatusFlags {
    fn bitor_assign(&mut self, rhs: Self) {
        self.0 |= rhs.0;
    }
}

// ------------------------------------------------------------------------------------------
// Adapter (device) side
// ------------------------------------------------------------------------------------------

/// How the adapter acknowledges a frame the host sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SlcanAckStyle {
    /// `z\r` for 11-bit, `Z\r` for 29-bit frames (Lawicel, USBtin, CANable 2).
    #[default]
    Lawicel,
    /// A bare `\r` (CANable 1 firmware).
    Canable1,
}

/// Configuration of an [`SlcanAdapter`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SlcanAdapterConfig {
    /// Hardware version reported by `V` as two decimal digits. Default 10, bounds 0..=99.
    pub hardware_version: u8,
    /// Software version reported by `V` as two decimal digits. Default 13, bounds 0..=99.
    /// With the defaults `V` answers `V1013\r` (python-can reads it as `(10, 13)`).
    pub software_version: u8,
    /// Firmware major version reported by `v` as two decimal digits. Default 1, bounds 0..=99.
    pub firmware_major: u8,
    /// Firmware minor version reported by `v` as two decimal digits. Default 0, bounds 0..=99.
    pub firmware_minor: u8,
    /// Serial number reported by `N`: exactly 4 ASCII letters or digits. Default `"A123"`.
    pub serial_number: String,
    /// Acknowledgement of host sends. Default `lawicel` (`z\r` / `Z\r`).
    pub ack_style: SlcanAckStyle,
    /// How [`SlcanAdapter::bitrate_bps`] reads `S7`. Default `lawicel800k`.
    pub s7: SlcanS7,
}

impl Default for SlcanAdapterConfig {
    fn default() -> Self {
        SlcanAdapterConfig {
            hardware_version: 10,
            software_version: 13,
            firmware_major: 1,
            firmware_minor: 0,
            serial_number: "A123".to_owned(),
            ack_style: SlcanAckStyle::Lawicel,
            s7: SlcanS7::Lawicel800k,
        }
    }
}

impl SlcanAdapterConfig {
    /// Checks every field against its bounds.
    pub fn validate(&self) -> Result<(), SlcanConfigError> {
        for (field, value) in [
            ("hardware_version", self.hardware_version),
            ("software_version", self.software_version),
            ("firmware_major", self.firmware_major),
            ("firmware_minor", self.firmware_minor),
        ] {
            if value > 99 {
                return Err(SlcanConfigError::OutOfRange {
                    field,
                    value: u64::from(value),
                    min: 0,
                    max: 99,
                });
            }
        }
        let s = self.serial_number.as_bytes();
        if s.len() != 4 || !s.iter().all(u8::is_ascii_alphanumeric) {
            return Err(SlcanConfigError::SerialNumber {
                value: self.serial_number.clone(),
            });
        }
        Ok(())
    }
}

/// The adapter's channel state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SlcanAdapterState {
    /// Closed: configuration commands allowed, no traffic.
    #[default]
    Closed,
    /// Open (`O`): sends and receives.
    Open,
    /// Open listen-only (`L`): receives; sends are refused.
    ListenOnly,
}

/// Counters of an [`SlcanAdapter`]. Every terminated line is answered exactly once, so
/// `ok_replies + bel_replies == lines`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SlcanAdapterStatus {
    /// Lines terminated by CR or BEL, overlong ones included.
    pub lines: u64,
    /// Lines answered with CR, `z`/`Z` or a text reply.
    pub ok_replies: u64,
    /// Lines refused with BEL.
    pub bel_replies: u64,
    /// Lines discarded for exceeding [`SLCAN_LINE_CAPACITY`] (refused with BEL).
    pub overlong_lines: u64,
    /// LF/NUL bytes and bytes of discarded lines.
    pub garbage_bytes: u64,
    /// `t`/`T`/`r`/`R` lines that did not decode (refused with BEL).
    pub bad_frame_lines: u64,
    /// Frames the host sent that were queued for the bus.
    pub frames_from_host: u64,
    /// Host sends refused because the bus queue was full.
    pub tx_queue_overflows: u64,
    /// Replies dropped because [`SlcanAdapter::poll_reply`] was not drained.
    pub reply_overflows: u64,
    /// Bus frames encoded for the host.
    pub frames_to_host: u64,
    /// Bus frames not encoded because the channel was closed.
    pub frames_dropped_closed: u64,
    /// Bus frames not encoded because the caller's buffer was too small.
    pub frames_dropped_buffer: u64,
}

/// Capacity of the host-to-bus frame queue.
pub const SLCAN_ADAPTER_TX_QUEUE: usize = 32;
/// Capacity of the reply byte queue.
pub const SLCAN_ADAPTER_REPLY_QUEUE: usize = 256;

/// One reply, at most `Nxxxx\r` / `Vhhss\r` long.
#[derive(Clone, Copy)]
struct Reply {
    buf: [u8; 8],
    len: usize,
    ok: bool,
}

impl Reply {
    fn bytes(b: &[u8], ok: bool) -> Self {
        let mut buf = [0u8; 8];
        let len = b.len().min(8);
        buf[..len].copy_from_slice(&b[..len]);
        Reply { buf, len, ok }
    }
    fn ok() -> Self {
        Reply::bytes(&[CR], true)
    }
    fn bel() -> Self {
        Reply::bytes(&[BEL], false)
    }
    fn decimal(letter: u8, a: u8, b: u8) -> Self {
        Reply::bytes(
            &[
                letter,
                b'0' + a / 10 % 10,
                b'0' + a % 10,
                b'0' + b / 10 % 10,
                b'0' + b % 10,
                CR,
            ],
            true,
        )
    }
}

/// The adapter (device) side of SLCAN: what a USB-CAN dongle does with the host's commands.
///
/// Feed the host's bytes to [`handle_bytes`](Self::handle_bytes); write
/// [`poll_reply`](Self::poll_reply) back to the host; put [`poll_frame`](Self::poll_frame)
/// on the bus; encode bus frames for the host with
/// [`encode_rx_frame`](Self::encode_rx_frame). Write pending replies before newly encoded
/// frames to keep the host's view in order.
///
/// Commands: `S0`-`S8`, `s` + 4/6/8 hex digits, `Z0`/`Z1`, `M`/`m` + 8 hex digits (all only
/// while closed), `O`, `L`, `C`, `F`, `V`, `v`, `N`, and `t`/`T`/`r`/`R` sends (only while
/// open, not listen-only). An empty line, a repeated `O`/`L` in the same mode and a `C` while
/// closed are answered with CR (see the module docs for why). Anything else rings BEL. The
/// acceptance code and mask are stored and reported but not applied: every bus frame reaches
/// the host. Timestamps (after `Z1`) count milliseconds since the channel was opened.
#[derive(Debug, Clone)]
pub struct SlcanAdapter {
    hw_version: u8,
    sw_version: u8,
    fw_major: u8,
    fw_minor: u8,
    serial: [u8; 4],
    ack_style: SlcanAckStyle,
    s7: SlcanS7,
    reader: SlcanLineReader,
    state: SlcanAdapterState,
    timing: Option<SlcanTiming>,
    timestamps: bool,
    opened_at: SimTime,
    flags: SlcanStatusFlags,
    acceptance_code: u32,
    acceptance_mask: u32,
    replies: Ring<u8, SLCAN_ADAPTER_REPLY_QUEUE>,
    to_bus: Ring<CanFrame, SLCAN_ADAPTER_TX_QUEUE>,
    status: SlcanAdapterStatus,
}

impl SlcanAdapter {
    /// A closed adapter; fails when `config` does not validate.
    pub fn new(config: &SlcanAdapterConfig) -> Result<Self, SlcanConfigError> {
        config.validate()?;
        let mut serial = [0u8; 4];
        serial.copy_from_slice(config.serial_number.as_bytes());
        Ok(SlcanAdapter {
            hw_version: config.hardware_version,
            sw_version: config.software_version,
            fw_major: config.firmware_major,
            fw_minor: config.firmware_minor,
            serial,
            ack_style: config.ack_style,
            s7: config.s7,
            reader: SlcanLineReader::new(),
            state: SlcanAdapterState::Closed,
            timing: None,
            timestamps: false,
            opened_at: SimTime::ZERO,
            flags: SlcanStatusFlags::empty(),
            acceptance_code: 0,
            acceptance_mask: 0xFFFF_FFFF,
            replies: Ring::new(),
            to_bus: Ring::new(),
            status: SlcanAdapterStatus::default(),
        })
    }

    /// Takes bytes the host wrote; every completed line is executed and answered.
    pub fn handle_bytes(&mut self, now: SimTime, bytes: &[u8]) {
        let mut reader = core::mem::take(&mut self.reader);
        reader.feed(bytes, |end, line| {
            let reply = match end {
                SlcanLineEnd::Overlong => Reply::bel(),
                SlcanLineEnd::Cr | SlcanLineEnd::Bel => self.execute(now, line),
            };
            self.status.lines += 1;
            if reply.ok {
                self.status.ok_replies += 1;
            } else {
                self.status.bel_replies += 1;
            }
            if !self.replies.push_all(&reply.buf[..reply.len]) {
                self.status.reply_overflows += 1;
                self.flags |= SlcanStatusFlags::RX_OVERFLOW;
            }
        });
        self.reader = reader;
    }

    fn closed(&self) -> bool {
        self.state == SlcanAdapterState::Closed
    }

    fn execute(&mut self, now: SimTime, line: &[u8]) -> Reply {
        let Some((&cmd, args)) = line.split_first() else {
            return Reply::ok(); // python-can's empty "data bit rate" line
        };
        match (cmd, args) {
            (b'S', &[d]) if self.closed() && (b'0'..=b'8').contains(&d) => {
                self.timing = SlcanBitrateCode::new(d - b'0').map(SlcanTiming::Standard);
                Reply::ok()
            }
            (b's', hex) if self.closed() && matches!(hex.len(), 4 | 6 | 8) => {
                let mut regs = [0u8; 4];
                for (k, pair) in hex.chunks_exact(2).enumerate() {
                    match parse_hex(pair) {
                        Ok(v) => regs[k] = v as u8,
                        Err(_) => return Reply::bel(),
                    }
                }
                match SlcanCustomTiming::new(&regs[..hex.len() / 2]) {
                    Some(t) => {
                        self.timing = Some(SlcanTiming::Custom(t));
                        Reply::ok()
                    }
                    None => Reply::bel(),
                }
            }
            (b'O', []) => self.open(now, SlcanAdapterState::Open),
            (b'L', []) => self.open(now, SlcanAdapterState::ListenOnly),
            (b'C', []) => {
                self.state = SlcanAdapterState::Closed;
                Reply::ok()
            }
            (b't' | b'T' | b'r' | b'R', _) => self.host_send(line),
            (b'F', []) => {
                let f = self.flags.0;
                self.flags = SlcanStatusFlags::empty();
                Reply::bytes(
                    &[
                        b'F',
                        HEX_UPPER[usize::from(f >> 4)],
                        HEX_UPPER[usize::from(f & 0xF)],
                        CR,
                    ],
                    true,
                )
            }
            (b'Z', &[d]) if self.closed() && (d == b'0' || d == b'1') => {
                self.timestamps = d == b'1';
                Reply::ok()
            }
            (b'V', []) => Reply::decimal(b'V', self.hw_version, self.sw_version),
            (b'v', []) => Reply::decimal(b'v', self.fw_major, self.fw_minor),
            (b'N', []) => {
                let s = self.serial;
                Reply::bytes(&[b'N', s[0], s[1], s[2], s[3], CR], true)
            }
            (b'M' | b'm', hex) if self.closed() && hex.len() == 8 => match parse_hex(hex) {
                Ok(v) => {
                    if cmd == b'M' {
                        self.acceptance_code = v;
                    } else {
                        self.acceptance_mask = v;
                    }
                    Reply::ok()
                }
                Err(_) => Reply::bel(),
            },
            _ => Reply::bel(),
        }
    }

    fn open(&mut self, now: SimTime, mode: SlcanAdapterState) -> Reply {
        if self.state == mode {
            Reply::ok() // python-can opens twice
        } else if self.closed() {
            self.state = mode;
            self.opened_at = now;
            Reply::ok()
        } else {
            Reply::bel() // switching between O and L needs a C first
        }
    }

    fn host_send(&mut self, line: &[u8]) -> Reply {
        if self.state != SlcanAdapterState::Open {
            return Reply::bel();
        }
        let decoded = match slcan_decode_frame(line) {
            Ok(SlcanFrame {
                timestamp_ms: Some(_),
                ..
            })
            | Err(_) => {
                self.status.bad_frame_lines += 1;
                return Reply::bel();
            }
            Ok(d) => d.frame,
        };
        if !self.to_bus.push(decoded) {
            self.status.tx_queue_overflows += 1;
            self.flags |= SlcanStatusFlags::TX_OVERFLOW;
            return Reply::bel();
        }
        self.status.frames_from_host += 1;
        match (self.ack_style, decoded.is_extended()) {
            (SlcanAckStyle::Canable1, _) => Reply::ok(),
            (SlcanAckStyle::Lawicel, false) => Reply::bytes(b"z\r", true),
            (SlcanAckStyle::Lawicel, true) => Reply::bytes(b"Z\r", true),
        }
    }

    /// Copies pending reply bytes into `out`; returns how many.
    pub fn poll_reply(&mut self, out: &mut [u8]) -> usize {
        self.replies.drain_into(out)
    }

    /// The next frame the host asked to transmit on the bus.
    pub fn poll_frame(&mut self) -> Option<CanFrame> {
        self.to_bus.pop()
    }

    /// Encodes a frame received from the bus for the host, with a timestamp when `Z1` is in
    /// force. Returns the bytes written; 0 when the channel is closed (the frame is dropped)
    /// or `out` is shorter than the line (the frame is dropped and the `RX_OVERFLOW` flag
    /// set). [`SLCAN_MAX_FRAME_LEN`] bytes always suffice.
    pub fn encode_rx_frame(&mut self, now: SimTime, frame: &CanFrame, out: &mut [u8]) -> usize {
        if self.closed() {
            self.status.frames_dropped_closed += 1;
            return 0;
        }
        let ts = self
            .timestamps
            .then(|| slcan_timestamp_ms(now.saturating_since(self.opened_at)));
        match slcan_encode_frame(frame, ts, out) {
            Ok(n) => {
                self.status.frames_to_host += 1;
                n
            }
            Err(_) => {
                self.status.frames_dropped_buffer += 1;
                self.flags |= SlcanStatusFlags::RX_OVERFLOW;
                0
            }
        }
    }

    /// Sets status flags from the bus side (error warning, passive, bus error, overrun); the
    /// host reads and clears them with `F`.
    pub fn raise_flags(&mut self, flags: SlcanStatusFlags) {
        self.flags |= flags;
    }

    /// The flags the next `F` will report (not cleared by this call).
    pub fn flags(&self) -> SlcanStatusFlags {
        self.flags
    }

    /// The channel state.
    pub fn state(&self) -> SlcanAdapterState {
        self.state
    }

    /// True while the host has started a line and not ended it (see
    /// [`SlcanLineReader::in_line`]): a server times out a host stuck there.
    pub fn line_in_progress(&self) -> bool {
        self.reader.in_line()
    }

    /// The timing the host selected, `None` before any `S`/`s`.
    pub fn timing(&self) -> Option<SlcanTiming> {
        self.timing
    }

    /// The standard bit rate selected, read under the configured S7 convention; `None`
    /// before any `S` or after a custom `s` timing.
    pub fn bitrate_bps(&self) -> Option<u32> {
        match self.timing {
            Some(SlcanTiming::Standard(c)) => Some(c.bitrate_bps(self.s7)),
            _ => None,
        }
    }

    /// True after `Z1`.
    pub fn timestamps_enabled(&self) -> bool {
        self.timestamps
    }

    /// The acceptance code set by `M` (default 0; stored, not applied).
    pub fn acceptance_code(&self) -> u32 {
        self.acceptance_code
    }

    /// The acceptance mask set by `m` (default 0xFFFFFFFF; stored, not applied).
    pub fn acceptance_mask(&self) -> u32 {
        self.acceptance_mask
    }

    /// The counters.
    pub fn status(&self) -> SlcanAdapterStatus {
        SlcanAdapterStatus {
            overlong_lines: self.reader.overlong_lines(),
            garbage_bytes: self.reader.garbage_bytes(),
            ..self.status
        }
    }
}

// ------------------------------------------------------------------------------------------
// Client (host) side
// ------------------------------------------------------------------------------------------

/// Configuration of an [`SlcanClient`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SlcanClientConfig {
    /// CAN bit rate in bit/s sent as `Sn` on open; 0 sends no `S` and keeps the adapter's
    /// stored rate. Default 500 000. Must be 0 or one of the `S0`-`S8` rates under `s7`.
    pub bitrate_bps: u32,
    /// What the adapter takes `S7` to mean. Default `lawicel800k`.
    pub s7: SlcanS7,
    /// Send `Z1` on open so received frames carry the adapter's millisecond timestamp.
    /// Default false (no `Z` command is sent).
    pub timestamps: bool,
    /// Open with `L` (listen-only) instead of `O`. Default false.
    pub listen_only: bool,
}

impl Default for SlcanClientConfig {
    fn default() -> Self {
        SlcanClientConfig {
            bitrate_bps: 500_000,
            s7: SlcanS7::Lawicel800k,
            timestamps: false,
            listen_only: false,
        }
    }
}

impl SlcanClientConfig {
    /// Checks every field; returns the `S` code to send (`None` for `bitrate_bps = 0`).
    pub fn validate(&self) -> Result<Option<SlcanBitrateCode>, SlcanConfigError> {
        if self.bitrate_bps == 0 {
            return Ok(None);
        }
        SlcanBitrateCode::from_bitrate_bps(self.bitrate_bps, self.s7)
            .map(Some)
            .ok_or(SlcanConfigError::Bitrate {
                bitrate_bps: self.bitrate_bps,
                s7: self.s7,
                s7_bps: self.s7.bitrate_bps(),
            })
    }
}

/// The client's view of the channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SlcanClientState {
    /// Closed (initially, after `close`, or after the adapter refused to open).
    #[default]
    Closed,
    /// The open sequence is queued; waiting for the adapter's answer to `O`/`L`.
    Opening,
    /// The adapter confirmed `O`/`L`.
    Open,
}

/// A frame received from the adapter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SlcanReceived {
    /// When the line was handed to [`SlcanClient::handle_bytes`].
    pub at: SimTime,
    /// The frame.
    pub frame: CanFrame,
    /// The adapter's millisecond timestamp, when the line carried one.
    pub timestamp_ms: Option<u16>,
}

/// Counters of an [`SlcanClient`]. Every terminated line is either handled or bad:
/// `lines == lines_handled + bad_lines`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SlcanClientStatus {
    /// Lines terminated by CR or BEL, overlong ones included.
    pub lines: u64,
    /// Lines understood (replies, frames, status/version/serial answers).
    pub lines_handled: u64,
    /// Lines not understood, overlong or undecodable frames included.
    pub bad_lines: u64,
    /// Replies that confirmed a command or send (CR, `z`, `Z`).
    pub ok_replies: u64,
    /// BEL replies: the adapter refused a command or send.
    pub bel_replies: u64,
    /// Replies that did not match the oldest outstanding command, or came with none
    /// outstanding.
    pub unexpected_replies: u64,
    /// Outstanding commands forgotten because too many were in flight without replies.
    pub missing_replies: u64,
    /// Frames received and queued.
    pub frames_received: u64,
    /// Frames received but dropped because [`SlcanClient::poll_frame`] was not drained.
    pub rx_overflows: u64,
    /// Frames queued for sending.
    pub frames_sent: u64,
    /// Times the adapter refused `O`/`L`.
    pub open_failures: u64,
    /// Lines discarded for exceeding [`SLCAN_LINE_CAPACITY`].
    pub overlong_lines: u64,
    /// LF/NUL bytes and bytes of discarded lines.
    pub garbage_bytes: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Expect {
    Command,
    Open,
    Send,
    Flags,
    Version,
    Serial,
}

/// Replies up to this long are kept for [`SlcanClient::version`] and
/// [`SlcanClient::serial_number`]; longer ones are cut.
const INFO_LEN: usize = 24;

#[derive(Debug, Clone, Copy)]
struct Info {
    buf: [u8; INFO_LEN],
    len: usize,
}

impl Info {
    fn new(b: &[u8]) -> Self {
        let len = b.len().min(INFO_LEN);
        let mut buf = [0u8; INFO_LEN];
        buf[..len].copy_from_slice(&b[..len]);
        Info { buf, len }
    }
    fn text(&self) -> &[u8] {
        &self.buf[..self.len]
    }
}

/// Capacity of the client's transmit byte queue.
pub const SLCAN_CLIENT_TX_QUEUE: usize = 512;
/// Capacity of the client's received-frame queue.
pub const SLCAN_CLIENT_RX_QUEUE: usize = 64;
const CLIENT_IN_FLIGHT: usize = 64;

/// The client (host) side of SLCAN, for driving a real USB-CAN adapter.
///
/// [`open`](Self::open) queues `C\r`, `Sn\r` (when a bit rate is configured), `Z1\r` (when
/// timestamps are wanted) and `O\r` (or `L\r`); write [`poll_transmit`](Self::poll_transmit)
/// to the port, feed what comes back to [`handle_bytes`](Self::handle_bytes) and wait for
/// [`is_open`](Self::is_open). Replies are matched in order to the commands sent: CR, `z` or
/// `Z` confirm, BEL refuses (a BEL to the initial `C` of an adapter that was already closed is
/// harmless; a BEL to `Z1` from an adapter without timestamps, such as CANable 1, only means
/// frames arrive without them; a BEL to `O`/`L` returns the client to `Closed`). Received
/// frames come out of [`poll_frame`](Self::poll_frame). Received lines may carry a timestamp
/// or not, whatever was asked: Lawicel adapters keep `Z` across power cycles.
#[derive(Debug, Clone)]
pub struct SlcanClient {
    code: Option<SlcanBitrateCode>,
    timestamps: bool,
    listen_only: bool,
    reader: SlcanLineReader,
    state: SlcanClientState,
    tx: Ring<u8, SLCAN_CLIENT_TX_QUEUE>,
    expect: Ring<Expect, CLIENT_IN_FLIGHT>,
    rx: Ring<SlcanReceived, SLCAN_CLIENT_RX_QUEUE>,
    flags: Option<SlcanStatusFlags>,
    version: Option<Info>,
    serial: Option<Info>,
    status: SlcanClientStatus,
}

impl SlcanClient {
    /// A closed client; fails when `config` does not validate.
    pub fn new(config: &SlcanClientConfig) -> Result<Self, SlcanConfigError> {
        let code = config.validate()?;
        Ok(SlcanClient {
            code,
            timestamps: config.timestamps,
            listen_only: config.listen_only,
            reader: SlcanLineReader::new(),
            state: SlcanClientState::Closed,
            tx: Ring::new(),
            expect: Ring::new(),
            rx: Ring::new(),
            flags: None,
            version: None,
            serial: None,
            status: SlcanClientStatus::default(),
        })
    }

    fn queue(&mut self, cmds: &[(&[u8], Expect)]) -> Result<(), SlcanError> {
        let needed: usize = cmds.iter().map(|(b, _)| b.len()).sum();
        if needed > self.tx.free() {
            return Err(SlcanError::TxQueueFull {
                needed,
                free: self.tx.free(),
            });
        }
        for &(bytes, expect) in cmds {
            self.tx.push_all(bytes);
            if !self.expect.push(expect) {
                self.expect.pop();
                self.status.missing_replies += 1;
                self.expect.push(expect);
            }
        }
        Ok(())
    }

    /// Queues the open sequence and moves to [`SlcanClientState::Opening`].
    pub fn open(&mut self) -> Result<(), SlcanError> {
        let s = self.code.map(SlcanBitrateCode::command);
        let mut cmds: [(&[u8], Expect); 4] = [(b"C\r", Expect::Command); 4];
        let mut n = 1;
        if let Some(s) = &s {
            cmds[n] = (&s[..], Expect::Command);
            n += 1;
        }
        if self.timestamps {
            cmds[n] = (b"Z1\r", Expect::Command);
            n += 1;
        }
        let open: &[u8] = if self.listen_only { b"L\r" } else { b"O\r" };
        cmds[n] = (open, Expect::Open);
        n += 1;
        self.queue(&cmds[..n])?;
        self.state = SlcanClientState::Opening;
        Ok(())
    }

    /// Queues `C\r` and moves to [`SlcanClientState::Closed`].
    pub fn close(&mut self) -> Result<(), SlcanError> {
        self.queue(&[(b"C\r", Expect::Command)])?;
        self.state = SlcanClientState::Closed;
        Ok(())
    }

    /// Queues `frame` for sending; only while open and not listen-only.
    pub fn send(&mut self, frame: &CanFrame) -> Result<(), SlcanError> {
        if self.state != SlcanClientState::Open {
            return Err(SlcanError::ChannelNotOpen);
        }
        if self.listen_only {
            return Err(SlcanError::ListenOnly);
        }
        let mut buf = [0u8; SLCAN_MAX_FRAME_LEN];
        let n = slcan_encode_frame(frame, None, &mut buf)?;
        self.queue(&[(&buf[..n], Expect::Send)])?;
        self.status.frames_sent += 1;
        Ok(())
    }

    /// Queues `F\r`; the answer shows up in [`flags`](Self::flags).
    pub fn request_flags(&mut self) -> Result<(), SlcanError> {
        self.queue(&[(b"F\r", Expect::Flags)])
    }

    /// Queues `V\r`; the answer shows up in [`version`](Self::version).
    pub fn request_version(&mut self) -> Result<(), SlcanError> {
        self.queue(&[(b"V\r", Expect::Version)])
    }

    /// Queues `N\r`; the answer shows up in [`serial_number`](Self::serial_number).
    pub fn request_serial_number(&mut self) -> Result<(), SlcanError> {
        self.queue(&[(b"N\r", Expect::Serial)])
    }

    /// Copies queued bytes for the adapter into `out`; returns how many.
    pub fn poll_transmit(&mut self, out: &mut [u8]) -> usize {
        self.tx.drain_into(out)
    }

    /// Takes bytes read from the adapter.
    pub fn handle_bytes(&mut self, now: SimTime, bytes: &[u8]) {
        let mut reader = core::mem::take(&mut self.reader);
        reader.feed(bytes, |end, line| {
            self.status.lines += 1;
            if self.handle_line(now, end, line) {
                self.status.lines_handled += 1;
            } else {
                self.status.bad_lines += 1;
            }
        });
        self.reader = reader;
    }

    /// Matches a reply to the oldest outstanding command; `Some` when it was one of `wanted`.
    fn reply(&mut self, wanted: &[Expect]) -> Option<Expect> {
        match self.expect.pop() {
            Some(e) if wanted.contains(&e) => Some(e),
            _ => {
                self.status.unexpected_replies += 1;
                None
            }
        }
    }

    fn handle_line(&mut self, now: SimTime, end: SlcanLineEnd, line: &[u8]) -> bool {
        match end {
            SlcanLineEnd::Overlong => false,
            SlcanLineEnd::Bel => {
                self.status.bel_replies += 1;
                if let Some(Expect::Open) = self.expect.pop() {
                    self.status.open_failures += 1;
                    if self.state == SlcanClientState::Opening {
                        self.state = SlcanClientState::Closed;
                    }
                }
                true
            }
            SlcanLineEnd::Cr => match line {
                [] => {
                    if let Some(e) = self.reply(&[Expect::Command, Expect::Open, Expect::Send]) {
                        self.status.ok_replies += 1;
                        if e == Expect::Open && self.state == SlcanClientState::Opening {
                            self.state = SlcanClientState::Open;
                        }
                    }
                    true
                }
                [b'z'] | [b'Z'] => {
                    if self.reply(&[Expect::Send]).is_some() {
                        self.status.ok_replies += 1;
                    }
                    true
                }
                [b't' | b'T' | b'r' | b'R', ..] => match slcan_decode_frame(line) {
                    Ok(f) => {
                        let rx = SlcanReceived {
                            at: now,
                            frame: f.frame,
                            timestamp_ms: f.timestamp_ms,
                        };
                        if self.rx.push(rx) {
                            self.status.frames_received += 1;
                        } else {
                            self.status.rx_overflows += 1;
                        }
                        true
                    }
                    Err(_) => false,
                },
                [b'F', hi, lo] => match (hex_value(*hi), hex_value(*lo)) {
                    (Some(h), Some(l)) => {
                        self.reply(&[Expect::Flags]);
                        self.flags = Some(SlcanStatusFlags((h << 4) | l));
                        true
                    }
                    _ => false,
                },
                [b'V', rest @ ..] => {
                    self.reply(&[Expect::Version]);
                    self.version = Some(Info::new(rest));
                    true
                }
                [b'N', rest @ ..] => {
                    self.reply(&[Expect::Serial]);
                    self.serial = Some(Info::new(rest));
                    true
                }
                _ => false,
            },
        }
    }

    /// The next received frame.
    pub fn poll_frame(&mut self) -> Option<SlcanReceived> {
        self.rx.pop()
    }

    /// The channel state.
    pub fn state(&self) -> SlcanClientState {
        self.state
    }

    /// True once the adapter confirmed `O`/`L`.
    pub fn is_open(&self) -> bool {
        self.state == SlcanClientState::Open
    }

    /// The flags from the last `Fxx` answer.
    pub fn flags(&self) -> Option<SlcanStatusFlags> {
        self.flags
    }

    /// The text after `V` in the last version answer (e.g. `b"1013"`).
    pub fn version(&self) -> Option<&[u8]> {
        self.version.as_ref().map(Info::text)
    }

    /// The version read as python-can does: two 2-digit decimal numbers (`V1013` ->
    /// `(10, 13)`); `None` when the answer is not in that form.
    pub fn version_decimal(&self) -> Option<(u8, u8)> {
        let t = self.version()?;
        let dec = |p: &[u8]| -> Option<u8> {
            match p {
                [a @ b'0'..=b'9', b @ b'0'..=b'9'] => Some((a - b'0') * 10 + (b - b'0')),
                _ => None,
            }
        };
        Some((dec(t.get(0..2)?)?, dec(t.get(2..4)?)?))
    }

    /// The text after `N` in the last serial-number answer (e.g. `b"A123"`).
    pub fn serial_number(&self) -> Option<&[u8]> {
        self.serial.as_ref().map(Info::text)
    }

    /// Commands sent whose replies have not arrived yet.
    pub fn replies_outstanding(&self) -> usize {
        self.expect.len
    }

    /// Forgets unsent bytes and outstanding replies (e.g. after the port was reopened).
    pub fn reset(&mut self) {
        self.tx.clear();
        self.expect.clear();
        self.reader.clear();
        self.state = SlcanClientState::Closed;
    }

    /// The counters.
    pub fn status(&self) -> SlcanClientStatus {
        SlcanClientStatus {
            overlong_lines: self.reader.overlong_lines(),
            garbage_bytes: self.reader.garbage_bytes(),
            ..self.status
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn std(id: u16, data: &[u8]) -> CanFrame {
        CanFrame::standard(id, data).unwrap()
    }

    fn encode(f: &CanFrame, ts: Option<u16>) -> Vec<u8> {
        let mut buf = [0u8; SLCAN_MAX_FRAME_LEN];
        let n = slcan_encode_frame(f, ts, &mut buf).unwrap();
        buf[..n].to_vec()
    }

    fn adapter() -> SlcanAdapter {
        SlcanAdapter::new(&SlcanAdapterConfig::default()).unwrap()
    }

    fn replies(a: &mut SlcanAdapter) -> Vec<u8> {
        let mut buf = [0u8; 512];
        let n = a.poll_reply(&mut buf);
        buf[..n].to_vec()
    }

    fn ms(m: u64) -> SimTime {
        SimTime::from_millis(m)
    }

    #[test]
    fn encodes_the_kernel_examples() {
        assert_eq!(encode(&std(0x123, &[]), None), b"t1230\r");
        assert_eq!(
            encode(&std(0x456, &[0x11, 0x22, 0x33]), None),
            b"t4563112233\r"
        );
        let ext = CanFrame::extended(0x12AB_CDEF, &[0xAA, 0x55]).unwrap();
        assert_eq!(encode(&ext, None), b"T12ABCDEF2AA55\r");
        let rtr = CanFrame::new_remote(StandardId::new(0x123).unwrap(), 0).unwrap();
        assert_eq!(encode(&rtr, None), b"r1230\r");
        let ertr = CanFrame::new_remote(ExtendedId::new(0x1F).unwrap(), 8).unwrap();
        assert_eq!(encode(&ertr, None), b"R0000001F8\r");
    }

    #[test]
    fn decodes_the_kernel_examples() {
        let f = slcan_decode_frame(b"t1230").unwrap().frame;
        assert_eq!(
            (f.standard_id(), f.dlc(), f.is_remote()),
            (Some(0x123), 0, false)
        );
        let f = slcan_decode_frame(b"t4563112233\r").unwrap().frame;
        assert_eq!(f, std(0x456, &[0x11, 0x22, 0x33]));
        let f = slcan_decode_frame(b"T12ABCDEF2AA55").unwrap().frame;
        assert_eq!(f, CanFrame::extended(0x12AB_CDEF, &[0xAA, 0x55]).unwrap());
        let f = slcan_decode_frame(b"r1230").unwrap().frame;
        assert!(f.is_remote() && f.dlc() == 0 && f.standard_id() == Some(0x123));
        let f = slcan_decode_frame(b"R123456783").unwrap().frame;
        assert!(f.is_remote() && f.is_extended() && f.dlc() == 3 && f.data().is_empty());
    }

    #[test]
    fn timestamp_is_four_upper_hex_digits_and_wraps_at_60000_ms() {
        let f = std(0x7FF, &[0xAB]);
        assert_eq!(encode(&f, Some(0)), b"t7FF1AB0000\r");
        assert_eq!(encode(&f, Some(59_999)), b"t7FF1ABEA5F\r");
        assert_eq!(encode(&f, Some(60_000)), b"t7FF1AB0000\r");
        assert_eq!(slcan_timestamp_ms(Duration::from_millis(59_999)), 0xEA5F);
        assert_eq!(slcan_timestamp_ms(Duration::from_millis(60_000)), 0);
        assert_eq!(slcan_timestamp_ms(Duration::from_micros(120_001_999)), 1);
        let d = slcan_decode_frame(b"t7FF1ABEA5F").unwrap();
        assert_eq!((d.frame, d.timestamp_ms), (f, Some(0xEA5F)));
        let d = slcan_decode_frame(b"r12380001").unwrap();
        assert_eq!(d.timestamp_ms, Some(1));
    }

    #[test]
    fn decode_tolerates_lowercase_hex() {
        let d = slcan_decode_frame(b"T12abcdef2aa55ea5f").unwrap();
        assert_eq!(
            d.frame,
            CanFrame::extended(0x12AB_CDEF, &[0xAA, 0x55]).unwrap()
        );
        assert_eq!(d.timestamp_ms, Some(0xEA5F));
    }

    #[test]
    fn decode_errors_say_what_is_wrong() {
        use SlcanError::*;
        let cases: &[(&[u8], SlcanError)] = &[
            (b"", Empty),
            (b"\r", Empty),
            (b"x1230", NotAFrame { letter: b'x' }),
            (b"z", NotAFrame { letter: b'z' }),
            (
                b"t12",
                Truncated {
                    field: "identifier",
                    needed: 4,
                    got: 3,
                },
            ),
            (
                b"T1234",
                Truncated {
                    field: "identifier",
                    needed: 9,
                    got: 5,
                },
            ),
            (
                b"t123",
                Truncated {
                    field: "DLC",
                    needed: 5,
                    got: 4,
                },
            ),
            (
                b"t1G30",
                InvalidHex {
                    field: "identifier",
                    position: 2,
                    byte: b'G',
                },
            ),
            (
                b"t8000",
                IdOutOfRange {
                    id: 0x800,
                    max: 0x7FF,
                },
            ),
            (
                b"T200000000",
                IdOutOfRange {
                    id: 0x2000_0000,
                    max: 0x1FFF_FFFF,
                },
            ),
            (b"t1239", BadDlc { byte: b'9' }),
            (b"t123A", BadDlc { byte: b'A' }),
            (
                b"t1232AA",
                Truncated {
                    field: "data",
                    needed: 9,
                    got: 7,
                },
            ),
            (
                b"t1232AAXB",
                InvalidHex {
                    field: "data",
                    position: 7,
                    byte: b'X',
                },
            ),
            (
                b"t1231AABB",
                TrailingBytes {
                    position: 7,
                    count: 2,
                },
            ),
            (
                b"t1231AA12345",
                TrailingBytes {
                    position: 7,
                    count: 5,
                },
            ),
            (
                b"t1231AA12G4",
                InvalidHex {
                    field: "timestamp",
                    position: 9,
                    byte: b'G',
                },
            ),
            (
                b"t1230\r\r",
                TrailingBytes {
                    position: 5,
                    count: 1,
                },
            ),
        ];
        for (line, want) in cases {
            assert_eq!(
                slcan_decode_frame(line),
                Err(*want),
                "line {:?}",
                String::from_utf8_lossy(line)
            );
        }
        let msg = slcan_decode_frame(b"t1239").unwrap_err().to_string();
        assert!(msg.contains("0-8"), "{msg}");
    }

    #[test]
    fn encode_refuses_a_short_buffer() {
        let mut buf = [0u8; 5];
        assert_eq!(
            slcan_encode_frame(&std(0x123, &[1]), None, &mut buf),
            Err(SlcanError::BufferTooSmall { needed: 8, got: 5 })
        );
        let max = CanFrame::extended(0x1FFF_FFFF, &[0xFF; 8]).unwrap();
        assert_eq!(slcan_encoded_len(&max, true), SLCAN_MAX_FRAME_LEN);
    }

    #[test]
    fn line_reader_splits_on_cr_and_bel() {
        let mut r = SlcanLineReader::new();
        let mut got = Vec::new();
        for &b in b"z\r\x07t1230\r\n\rV1013\r" {
            if let Some(end) = r.push(b) {
                got.push((end, r.line().to_vec()));
            }
        }
        assert_eq!(
            got,
            vec![
                (SlcanLineEnd::Cr, b"z".to_vec()),
                (SlcanLineEnd::Bel, vec![]),
                (SlcanLineEnd::Cr, b"t1230".to_vec()),
                (SlcanLineEnd::Cr, vec![]),
                (SlcanLineEnd::Cr, b"V1013".to_vec()),
            ]
        );
        assert_eq!(r.lines(), 5);
        assert_eq!(r.garbage_bytes(), 1, "the LF");
        assert_eq!(r.line(), b"V1013");
        r.push(b'x');
        assert_eq!(r.line(), b"");
        assert_eq!(r.pending(), 1);
    }

    #[test]
    fn line_reader_knows_when_a_line_is_unfinished() {
        let mut r = SlcanLineReader::new();
        assert!(!r.in_line());
        // LF and NUL between lines start none.
        for &b in b"\n\0" {
            r.push(b);
        }
        assert!(!r.in_line());
        r.push(b't');
        assert!(r.in_line());
        r.push(b'\r');
        assert!(!r.in_line(), "a terminated line is finished");
        // An overlong line being discarded is still unfinished until its terminator.
        for _ in 0..SLCAN_LINE_CAPACITY + 1 {
            r.push(b'A');
        }
        assert_eq!(r.pending(), 0);
        assert!(r.in_line());
        r.push(b'\x07');
        assert!(!r.in_line());
        let mut a = adapter();
        a.handle_bytes(SimTime::ZERO, b"O\rt12");
        assert!(a.line_in_progress());
        a.handle_bytes(SimTime::ZERO, b"30\r");
        assert!(!a.line_in_progress());
    }

    #[test]
    fn line_reader_discards_and_counts_overlong_lines() {
        let mut r = SlcanLineReader::new();
        let long = [b'A'; SLCAN_LINE_CAPACITY + 10];
        let mut ends = Vec::new();
        for &b in long.iter().chain(b"\rt1230\r") {
            if let Some(e) = r.push(b) {
                ends.push((e, r.line().to_vec()));
            }
        }
        assert_eq!(
            ends,
            vec![
                (SlcanLineEnd::Overlong, vec![]),
                (SlcanLineEnd::Cr, b"t1230".to_vec())
            ]
        );
        assert_eq!(r.overlong_lines(), 1);
        assert_eq!(r.garbage_bytes(), SLCAN_LINE_CAPACITY as u64 + 11);
        // Exactly the capacity is still a line.
        let mut r = SlcanLineReader::new();
        let fit = [b'B'; SLCAN_LINE_CAPACITY];
        let mut last = None;
        for &b in fit.iter().chain(b"\r") {
            last = r.push(b);
        }
        assert_eq!(last, Some(SlcanLineEnd::Cr));
        assert_eq!(r.line().len(), SLCAN_LINE_CAPACITY);
    }

    #[test]
    fn adapter_accepts_python_can_open_sequence_for_500k() {
        let mut a = adapter();
        a.handle_bytes(ms(0), b"C\rS6\r\rO\rO\r");
        assert_eq!(replies(&mut a), b"\r\r\r\r\r");
        assert_eq!(a.state(), SlcanAdapterState::Open);
        assert_eq!(a.bitrate_bps(), Some(500_000));
        let s = a.status();
        assert_eq!((s.lines, s.ok_replies, s.bel_replies), (5, 5, 0));
        a.handle_bytes(ms(1), b"t1230\rT12ABCDEF2AA55\r");
        assert_eq!(replies(&mut a), b"z\rZ\r");
        assert_eq!(a.poll_frame(), Some(std(0x123, &[])));
        assert_eq!(
            a.poll_frame(),
            Some(CanFrame::extended(0x12AB_CDEF, &[0xAA, 0x55]).unwrap())
        );
        assert_eq!(a.poll_frame(), None);
        a.handle_bytes(ms(2), b"C\r");
        assert_eq!(replies(&mut a), b"\r");
        assert_eq!(a.state(), SlcanAdapterState::Closed);
    }

    #[test]
    fn adapter_accepts_slcand_sequence_with_f_while_closed() {
        let mut a = adapter();
        a.raise_flags(SlcanStatusFlags::ERROR_PASSIVE | SlcanStatusFlags::BUS_ERROR);
        a.handle_bytes(ms(0), b"C\rS8\rF\rO\rF\r");
        assert_eq!(replies(&mut a), b"\r\rFA0\r\rF00\r");
        assert_eq!(a.bitrate_bps(), Some(1_000_000));
    }

    #[test]
    fn adapter_python_can_timing_and_listen_only_sequences() {
        let mut a = adapter();
        a.handle_bytes(ms(0), b"C\rs011C\rL\rL\r");
        assert_eq!(replies(&mut a), b"\r\r\r\r");
        assert_eq!(a.state(), SlcanAdapterState::ListenOnly);
        assert_eq!(a.bitrate_bps(), None);
        match a.timing() {
            Some(SlcanTiming::Custom(t)) => assert_eq!(t.registers(), &[0x01, 0x1C]),
            other => panic!("timing {other:?}"),
        }
        a.handle_bytes(ms(1), b"t1230\rO\r");
        assert_eq!(
            replies(&mut a),
            b"\x07\x07",
            "listen-only refuses sends and O"
        );
        assert_eq!(a.poll_frame(), None);
        let mut buf = [0u8; SLCAN_MAX_FRAME_LEN];
        let n = a.encode_rx_frame(ms(2), &std(0x20, &[1, 2]), &mut buf);
        assert_eq!(&buf[..n], b"t02020102\r", "listen-only still receives");
    }

    #[test]
    fn adapter_s7_is_recorded_under_either_convention() {
        for (s7, bps) in [
            (SlcanS7::Lawicel800k, 800_000),
            (SlcanS7::Canable750k, 750_000),
        ] {
            let mut a = SlcanAdapter::new(&SlcanAdapterConfig {
                s7,
                ..Default::default()
            })
            .unwrap();
            a.handle_bytes(ms(0), b"S7\r");
            assert_eq!(replies(&mut a), b"\r");
            assert_eq!(
                a.timing(),
                Some(SlcanTiming::Standard(SlcanBitrateCode::new(7).unwrap()))
            );
            assert_eq!(a.bitrate_bps(), Some(bps));
        }
        assert_eq!(
            SlcanBitrateCode::from_bitrate_bps(750_000, SlcanS7::Canable750k).map(|c| c.code()),
            Some(7)
        );
        assert_eq!(
            SlcanBitrateCode::from_bitrate_bps(750_000, SlcanS7::Lawicel800k),
            None
        );
    }

    #[test]
    fn adapter_refuses_what_it_cannot_do() {
        let mut a = adapter();
        // Sends while closed, S9, Z2, unknown commands, FD frames, bad arguments.
        a.handle_bytes(ms(0), b"t1230\rS9\rZ2\rX\rd1230\rS\rS66\rM123\rs12G4\rO1\r");
        assert_eq!(replies(&mut a), [BEL; 10]);
        a.handle_bytes(ms(0), b"O\r");
        assert_eq!(replies(&mut a), b"\r");
        // Configuration is refused while open; so are malformed and timestamped sends.
        a.handle_bytes(ms(0), b"S6\rZ1\rM00000000\rL\rt12\rt1231\rt12300001\r");
        assert_eq!(replies(&mut a), [BEL; 7]);
        let s = a.status();
        assert_eq!(s.bad_frame_lines, 3);
        assert_eq!(s.lines, s.ok_replies + s.bel_replies);
        assert_eq!(a.poll_frame(), None);
    }

    #[test]
    fn adapter_answers_version_serial_and_detail() {
        let mut a = adapter();
        a.handle_bytes(ms(0), b"V\rN\rv\r");
        assert_eq!(replies(&mut a), b"V1013\rNA123\rv0100\r");
        let mut a = SlcanAdapter::new(&SlcanAdapterConfig {
            hardware_version: 2,
            software_version: 99,
            serial_number: "zz09".into(),
            ..Default::default()
        })
        .unwrap();
        a.handle_bytes(ms(0), b"V\rN\r");
        assert_eq!(replies(&mut a), b"V0299\rNzz09\r");
    }

    #[test]
    fn adapter_canable1_ack_style_answers_cr() {
        let mut a = SlcanAdapter::new(&SlcanAdapterConfig {
            ack_style: SlcanAckStyle::Canable1,
            ..Default::default()
        })
        .unwrap();
        a.handle_bytes(ms(0), b"O\rt1230\rT000000010\r");
        assert_eq!(replies(&mut a), b"\r\r\r");
    }

    #[test]
    fn adapter_flags_are_cleared_after_read() {
        let mut a = adapter();
        a.raise_flags(SlcanStatusFlags::ERROR_WARNING | SlcanStatusFlags::DATA_OVERRUN);
        assert!(a.flags().contains(SlcanStatusFlags::ERROR_WARNING));
        a.handle_bytes(ms(0), b"F\rF\r");
        assert_eq!(replies(&mut a), b"F0C\rF00\r");
        assert!(a.flags().is_empty());
    }

    #[test]
    fn adapter_full_bus_queue_rings_bel_and_sets_tx_overflow() {
        let mut a = adapter();
        a.handle_bytes(ms(0), b"O\r");
        replies(&mut a);
        for _ in 0..SLCAN_ADAPTER_TX_QUEUE {
            a.handle_bytes(ms(0), b"t1230\r");
        }
        assert_eq!(replies(&mut a), b"z\r".repeat(SLCAN_ADAPTER_TX_QUEUE));
        a.handle_bytes(ms(0), b"t1230\rF\rF\r");
        assert_eq!(replies(&mut a), b"\x07F01\rF00\r");
        assert_eq!(a.status().tx_queue_overflows, 1);
        assert_eq!(a.status().frames_from_host, SLCAN_ADAPTER_TX_QUEUE as u64);
    }

    #[test]
    fn adapter_undrained_replies_are_dropped_and_counted() {
        let mut a = adapter();
        let many = b"V\r".repeat(SLCAN_ADAPTER_REPLY_QUEUE / 6 + 1);
        a.handle_bytes(ms(0), &many);
        let s = a.status();
        assert_eq!(s.reply_overflows, 1);
        assert_eq!(replies(&mut a).len(), SLCAN_ADAPTER_REPLY_QUEUE / 6 * 6);
        assert!(a.flags().contains(SlcanStatusFlags::RX_OVERFLOW));
    }

    #[test]
    fn adapter_rx_frames_only_while_open_with_timestamps_after_z1() {
        let mut a = adapter();
        let f = std(0x456, &[0x11, 0x22, 0x33]);
        let mut buf = [0u8; SLCAN_MAX_FRAME_LEN];
        assert_eq!(a.encode_rx_frame(ms(0), &f, &mut buf), 0);
        assert_eq!(a.status().frames_dropped_closed, 1);
        a.handle_bytes(ms(1_000), b"Z1\rO\r");
        assert_eq!(replies(&mut a), b"\r\r");
        assert!(a.timestamps_enabled());
        let mut line = |t| {
            let n = a.encode_rx_frame(ms(t), &f, &mut buf);
            buf[..n].to_vec()
        };
        assert_eq!(line(1_000), b"t45631122330000\r");
        assert_eq!(line(1_000 + 59_999), b"t4563112233EA5F\r");
        assert_eq!(line(1_000 + 60_000), b"t45631122330000\r");
        assert_eq!(line(1_000 + 60_001), b"t45631122330001\r");
        // A short buffer drops the frame and flags it.
        let mut short = [0u8; 4];
        assert_eq!(a.encode_rx_frame(ms(2_000), &f, &mut short), 0);
        assert_eq!(a.status().frames_dropped_buffer, 1);
        a.handle_bytes(ms(3_000), b"F\r");
        assert_eq!(replies(&mut a), b"F02\r");
    }

    #[test]
    fn adapter_stores_acceptance_code_and_mask() {
        let mut a = adapter();
        assert_eq!(a.acceptance_mask(), 0xFFFF_FFFF);
        a.handle_bytes(ms(0), b"M12345678\rm000007ff\r");
        assert_eq!(replies(&mut a), b"\r\r");
        assert_eq!(
            (a.acceptance_code(), a.acceptance_mask()),
            (0x1234_5678, 0x7FF)
        );
    }

    #[test]
    fn adapter_overlong_line_rings_bel() {
        let mut a = adapter();
        let mut bytes = vec![b'S'; SLCAN_LINE_CAPACITY + 1];
        bytes.extend_from_slice(b"\rV\r");
        a.handle_bytes(ms(0), &bytes);
        assert_eq!(replies(&mut a), b"\x07V1013\r");
        assert_eq!(a.status().overlong_lines, 1);
    }

    #[test]
    fn adapter_config_rejects_invalid_values() {
        let base = SlcanAdapterConfig::default();
        let cases: Vec<(SlcanAdapterConfig, &str)> = vec![
            (
                SlcanAdapterConfig {
                    hardware_version: 100,
                    ..base.clone()
                },
                "hardware_version",
            ),
            (
                SlcanAdapterConfig {
                    software_version: 255,
                    ..base.clone()
                },
                "software_version",
            ),
            (
                SlcanAdapterConfig {
                    firmware_major: 100,
                    ..base.clone()
                },
                "firmware_major",
            ),
            (
                SlcanAdapterConfig {
                    firmware_minor: 100,
                    ..base.clone()
                },
                "firmware_minor",
            ),
            (
                SlcanAdapterConfig {
                    serial_number: "A12".into(),
                    ..base.clone()
                },
                "serial_number",
            ),
            (
                SlcanAdapterConfig {
                    serial_number: "A1234".into(),
                    ..base.clone()
                },
                "serial_number",
            ),
            (
                SlcanAdapterConfig {
                    serial_number: "A 12".into(),
                    ..base.clone()
                },
                "serial_number",
            ),
            (
                SlcanAdapterConfig {
                    serial_number: "A12é".into(),
                    ..base.clone()
                },
                "serial_number",
            ),
        ];
        for (cfg, field) in cases {
            let err = SlcanAdapter::new(&cfg).unwrap_err();
            assert!(err.to_string().contains(field), "{field}: {err}");
        }
        assert!(base.validate().is_ok());
    }

    #[test]
    fn adapter_config_reads_toml_and_rejects_unknown_fields() {
        let cfg: SlcanAdapterConfig = toml::from_str(
            "serial_number = \"B777\"\ns7 = \"canable750k\"\nack_style = \"canable1\"",
        )
        .unwrap();
        assert_eq!(cfg.serial_number, "B777");
        assert_eq!(cfg.s7, SlcanS7::Canable750k);
        assert_eq!(cfg.ack_style, SlcanAckStyle::Canable1);
        assert_eq!(cfg.hardware_version, 10);
        assert!(toml::from_str::<SlcanAdapterConfig>("serial = \"B777\"").is_err());
        assert!(toml::from_str::<SlcanClientConfig>("bitrate = 1").is_err());
    }

    #[test]
    fn client_config_rejects_bitrates_without_a_code() {
        let cases = [
            (
                SlcanClientConfig {
                    bitrate_bps: 1,
                    ..Default::default()
                },
                1,
            ),
            (
                SlcanClientConfig {
                    bitrate_bps: 83_333,
                    ..Default::default()
                },
                83_333,
            ),
            (
                SlcanClientConfig {
                    bitrate_bps: 750_000,
                    ..Default::default()
                },
                750_000,
            ),
            (
                SlcanClientConfig {
                    bitrate_bps: 800_000,
                    s7: SlcanS7::Canable750k,
                    ..Default::default()
                },
                800_000,
            ),
        ];
        for (cfg, bps) in cases {
            let err = SlcanClient::new(&cfg).unwrap_err();
            assert!(
                matches!(err, SlcanConfigError::Bitrate { bitrate_bps, .. } if bitrate_bps == bps)
            );
            assert!(err.to_string().contains("bitrate_bps"));
        }
        assert_eq!(
            SlcanClientConfig::default()
                .validate()
                .unwrap()
                .map(|c| c.code()),
            Some(6)
        );
        let keep = SlcanClientConfig {
            bitrate_bps: 0,
            ..Default::default()
        };
        assert_eq!(keep.validate().unwrap(), None);
    }

    fn client(cfg: SlcanClientConfig) -> SlcanClient {
        SlcanClient::new(&cfg).unwrap()
    }

    fn transmit(c: &mut SlcanClient) -> Vec<u8> {
        let mut buf = [0u8; 1024];
        let n = c.poll_transmit(&mut buf);
        buf[..n].to_vec()
    }

    #[test]
    fn client_open_sequence_bytes() {
        let mut c = client(SlcanClientConfig::default());
        c.open().unwrap();
        assert_eq!(transmit(&mut c), b"C\rS6\rO\r");
        assert_eq!(c.state(), SlcanClientState::Opening);
        let mut c = client(SlcanClientConfig {
            bitrate_bps: 1_000_000,
            timestamps: true,
            listen_only: true,
            ..Default::default()
        });
        c.open().unwrap();
        assert_eq!(transmit(&mut c), b"C\rS8\rZ1\rL\r");
        let mut c = client(SlcanClientConfig {
            bitrate_bps: 0,
            ..Default::default()
        });
        c.open().unwrap();
        assert_eq!(transmit(&mut c), b"C\rO\r");
        c.close().unwrap();
        assert_eq!(transmit(&mut c), b"C\r");
        assert_eq!(c.state(), SlcanClientState::Closed);
    }

    #[test]
    fn client_opens_on_cr_and_sends_with_z_acks() {
        let mut c = client(SlcanClientConfig::default());
        assert_eq!(c.send(&std(1, &[])), Err(SlcanError::ChannelNotOpen));
        c.open().unwrap();
        transmit(&mut c);
        // The adapter was already closed: BEL to C is harmless.
        c.handle_bytes(ms(0), b"\x07\r\r");
        assert!(c.is_open());
        c.send(&std(0x456, &[0x11, 0x22, 0x33])).unwrap();
        c.send(&CanFrame::extended(0x12AB_CDEF, &[0xAA, 0x55]).unwrap())
            .unwrap();
        assert_eq!(transmit(&mut c), b"t4563112233\rT12ABCDEF2AA55\r");
        assert_eq!(c.replies_outstanding(), 2);
        c.handle_bytes(ms(1), b"z\rt1230\rZ\r");
        let s = c.status();
        assert_eq!(
            (s.ok_replies, s.bel_replies, s.unexpected_replies),
            (4, 1, 0)
        );
        assert_eq!(s.open_failures, 0);
        assert_eq!(c.replies_outstanding(), 0);
        let rx = c.poll_frame().unwrap();
        assert_eq!(
            (rx.at, rx.frame, rx.timestamp_ms),
            (ms(1), std(0x123, &[]), None)
        );
    }

    #[test]
    fn client_open_refused_returns_to_closed() {
        let mut c = client(SlcanClientConfig::default());
        c.open().unwrap();
        c.handle_bytes(ms(0), b"\r\r\x07");
        assert_eq!(c.state(), SlcanClientState::Closed);
        assert_eq!(c.status().open_failures, 1);
    }

    #[test]
    fn client_listen_only_refuses_to_send() {
        let mut c = client(SlcanClientConfig {
            listen_only: true,
            ..Default::default()
        });
        c.open().unwrap();
        c.handle_bytes(ms(0), b"\r\r\r");
        assert!(c.is_open());
        assert_eq!(c.send(&std(1, &[])), Err(SlcanError::ListenOnly));
    }

    #[test]
    fn client_reads_version_serial_and_flags() {
        let mut c = client(SlcanClientConfig::default());
        c.request_version().unwrap();
        c.request_serial_number().unwrap();
        c.request_flags().unwrap();
        assert_eq!(transmit(&mut c), b"V\rN\rF\r");
        c.handle_bytes(ms(0), b"V1013\rNA123\rFA4\r");
        assert_eq!(c.version(), Some(&b"1013"[..]));
        assert_eq!(c.version_decimal(), Some((10, 13)));
        assert_eq!(c.serial_number(), Some(&b"A123"[..]));
        assert_eq!(c.flags(), Some(SlcanStatusFlags(0xA4)));
        assert_eq!(c.status().unexpected_replies, 0);
        c.handle_bytes(ms(0), b"V1A13\r");
        assert_eq!(c.version_decimal(), None);
        assert_eq!(c.status().unexpected_replies, 1, "no V was outstanding");
    }

    #[test]
    fn client_counts_bad_lines_and_bels() {
        let mut c = client(SlcanClientConfig::default());
        c.handle_bytes(ms(0), b"t12\rX\r\x07\rt1239\r");
        let s = c.status();
        assert_eq!(s.lines, 5);
        assert_eq!(s.bad_lines, 3);
        assert_eq!(s.bel_replies, 1);
        assert_eq!(s.unexpected_replies, 1);
        assert_eq!(s.lines, s.lines_handled + s.bad_lines);
    }

    #[test]
    fn client_forgets_unanswered_commands_and_reports_a_full_queue() {
        let mut c = client(SlcanClientConfig::default());
        c.open().unwrap();
        c.handle_bytes(ms(0), b"\r\r\r");
        transmit(&mut c);
        let f = CanFrame::extended(0x1FFF_FFFF, &[0xFF; 8]).unwrap();
        for _ in 0..=CLIENT_IN_FLIGHT {
            c.send(&f).unwrap();
            transmit(&mut c);
        }
        assert_eq!(c.status().missing_replies, 1);
        assert_eq!(c.replies_outstanding(), CLIENT_IN_FLIGHT);
        // Without draining, the transmit queue fills.
        let per = slcan_encoded_len(&f, false);
        for _ in 0..SLCAN_CLIENT_TX_QUEUE / per {
            c.send(&f).unwrap();
        }
        let free = SLCAN_CLIENT_TX_QUEUE % per;
        assert_eq!(
            c.send(&f),
            Err(SlcanError::TxQueueFull { needed: per, free })
        );
    }

    /// Runs the client against the adapter until neither has bytes to move.
    fn pump(c: &mut SlcanClient, a: &mut SlcanAdapter, now: SimTime) {
        let mut buf = [0u8; 1024];
        loop {
            let n = c.poll_transmit(&mut buf);
            a.handle_bytes(now, &buf[..n]);
            let m = a.poll_reply(&mut buf);
            c.handle_bytes(now, &buf[..m]);
            if n == 0 && m == 0 {
                break;
            }
        }
    }

    #[test]
    fn client_and_adapter_talk_to_each_other() {
        let mut a = adapter();
        let mut c = client(SlcanClientConfig {
            timestamps: true,
            ..Default::default()
        });
        c.open().unwrap();
        pump(&mut c, &mut a, ms(10));
        assert!(c.is_open());
        assert_eq!(a.state(), SlcanAdapterState::Open);
        assert_eq!(a.bitrate_bps(), Some(500_000));
        let cmd = std(0x100, &[1, 2, 3, 4, 5, 6, 7, 8]);
        c.send(&cmd).unwrap();
        pump(&mut c, &mut a, ms(11));
        assert_eq!(a.poll_frame(), Some(cmd));
        let reply = std(0x200, &[9]);
        let mut buf = [0u8; SLCAN_MAX_FRAME_LEN];
        let n = a.encode_rx_frame(ms(12), &reply, &mut buf);
        c.handle_bytes(ms(12), &buf[..n]);
        let rx = c.poll_frame().unwrap();
        assert_eq!((rx.frame, rx.timestamp_ms), (reply, Some(2)));
        let s = c.status();
        assert_eq!(
            (s.bel_replies, s.unexpected_replies, s.bad_lines),
            (0, 0, 0)
        );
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
                    ExtendedId::new(id & 0x1FFF_FFFF).unwrap().into()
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
        #![proptest_config(ProptestConfig::with_cases(256))]

        #[test]
        fn decode_inverts_encode(f in any_frame(), ts in proptest::option::of(0u16..60_000)) {
            let line = encode(&f, ts);
            prop_assert_eq!(line.len(), slcan_encoded_len(&f, ts.is_some()));
            let d = slcan_decode_frame(&line).unwrap();
            prop_assert_eq!(d.frame, f);
            prop_assert_eq!(d.timestamp_ms, ts);
            // Lower-casing everything after the frame letter decodes to the same frame.
            let mut lower = line.clone();
            lower[1..].make_ascii_lowercase();
            prop_assert_eq!(slcan_decode_frame(&lower).unwrap(), d);
        }

        #[test]
        fn decode_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..40)) {
            let _ = slcan_decode_frame(&bytes);
        }

        #[test]
        fn adapter_answers_every_line_of_random_bytes(
            chunks in proptest::collection::vec(
                proptest::collection::vec(
                    prop_oneof![
                        4 => any::<u8>(),
                        2 => Just(b'\r'),
                        1 => proptest::sample::select(b"tTrRSsOLCFZVvNMm0123456789ABCDEF".to_vec()),
                    ],
                    0..80,
                ),
                0..8,
            )
        ) {
            let mut a = adapter();
            let mut terminators = 0u64;
            for (i, chunk) in chunks.iter().enumerate() {
                terminators += chunk.iter().filter(|&&b| b == CR || b == BEL).count() as u64;
                a.handle_bytes(ms(i as u64), chunk);
                let r = replies(&mut a);
                for b in r {
                    prop_assert!(b == CR || b == BEL || b.is_ascii_alphanumeric());
                }
                let mut buf = [0u8; SLCAN_MAX_FRAME_LEN];
                let _ = a.encode_rx_frame(ms(i as u64), &std(0x7FF, &[0xFF; 8]), &mut buf);
                while a.poll_frame().is_some() {}
            }
            let s = a.status();
            prop_assert_eq!(s.lines, terminators);
            prop_assert_eq!(s.ok_replies + s.bel_replies, s.lines);
        }

        #[test]
        fn client_handles_or_counts_every_line_of_random_bytes(
            bytes in proptest::collection::vec(
                prop_oneof![
                    4 => any::<u8>(),
                    2 => Just(b'\r'),
                    1 => Just(BEL),
                    1 => proptest::sample::select(b"tTrRzZFVN0123456789ABCDEF".to_vec()),
                ],
                0..300,
            )
        ) {
            let mut c = client(SlcanClientConfig { timestamps: true, ..Default::default() });
            c.open().unwrap();
            let terminators = bytes.iter().filter(|&&b| b == CR || b == BEL).count() as u64;
            for chunk in bytes.chunks(17) {
                c.handle_bytes(ms(0), chunk);
                let _ = c.send(&std(0x100, &[1]));
                let _ = transmit(&mut c);
            }
            let s = c.status();
            prop_assert_eq!(s.lines, terminators);
            prop_assert_eq!(s.lines_handled + s.bad_lines, s.lines);
            prop_assert!(s.frames_received + s.rx_overflows <= s.lines_handled);
        }
    }
}
