//! The SLCAN frame codec: one CAN frame to and from one ASCII line.

use super::{CR, Error, HEX_UPPER, TIMESTAMP_WRAP_MS};
use core::time::Duration;
use firmware_sim::util::frame::CanFrame;
use firmware_sim::util::frame::ExtendedId;
use firmware_sim::util::frame::StandardId;

/// A frame decoded from a line, with the adapter's timestamp when the line carried one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame {
    /// The frame.
    pub frame: CanFrame,
    /// The adapter's millisecond counter (0..=0xEA5F by the spec; any 4 hex digits are
    /// accepted), `None` when the line had no timestamp.
    pub timestamp_ms: Option<u16>,
}

/// The SLCAN timestamp for `elapsed`: whole milliseconds modulo 60 000.
pub fn timestamp_ms(elapsed: Duration) -> u16 {
    // The remainder is < 60000, so the cast is exact.
    (elapsed.as_millis() % u128::from(TIMESTAMP_WRAP_MS)) as u16
}

/// The number of bytes [`encode_frame`] writes for `frame`, CR included.
pub fn encoded_len(frame: &CanFrame, with_timestamp: bool) -> usize {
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

pub(super) fn hex_value(b: u8) -> Option<u8> {
    match b {
        b'0'..=b'9' => Some(b - b'0'),
        b'A'..=b'F' => Some(b - b'A' + 10),
        b'a'..=b'f' => Some(b - b'a' + 10),
        _ => None,
    }
}

/// Parses up to 8 hex digits; on failure, the offset of the first bad digit within `digits`.
pub(super) fn parse_hex(digits: &[u8]) -> Result<u32, usize> {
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
/// # use hilbench::can::slcan::encode_frame;
/// # use hilbench::firmware_sim::util::frame::CanFrame;
/// let mut buf = [0u8; 32];
/// let f = CanFrame::standard(0x456, &[0x11, 0x22, 0x33]).unwrap();
/// let n = encode_frame(&f, None, &mut buf).unwrap();
/// assert_eq!(&buf[..n], b"t4563112233\r");
/// ```
pub fn encode_frame(
    frame: &CanFrame,
    timestamp_ms: Option<u16>,
    out: &mut [u8],
) -> Result<usize, Error> {
    let needed = encoded_len(frame, timestamp_ms.is_some());
    if out.len() < needed {
        return Err(Error::BufferTooSmall {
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
        write_hex(&mut out[n..n + 4], u32::from(ts % TIMESTAMP_WRAP_MS));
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
/// # use hilbench::can::slcan::decode_frame;
/// let f = decode_frame(b"T12ABCDEF2AA55").unwrap();
/// assert_eq!(f.frame.raw_id(), 0x12AB_CDEF);
/// assert_eq!(f.frame.data(), &[0xAA, 0x55]);
/// assert_eq!(f.timestamp_ms, None);
/// ```
pub fn decode_frame(line: &[u8]) -> Result<Frame, Error> {
    let line = line.strip_suffix(&[CR]).unwrap_or(line);
    let &letter = line.first().ok_or(Error::Empty)?;
    let (extended, remote) = match letter {
        b't' => (false, false),
        b'T' => (true, false),
        b'r' => (false, true),
        b'R' => (true, true),
        _ => return Err(Error::NotAFrame { letter }),
    };
    let id_digits = if extended { 8 } else { 3 };
    let id_end = 1 + id_digits;
    if line.len() < id_end {
        return Err(Error::Truncated {
            field: "identifier",
            needed: id_end,
            got: line.len(),
        });
    }
    let id = parse_hex(&line[1..id_end]).map_err(|i| Error::InvalidHex {
        field: "identifier",
        position: 1 + i,
        byte: line[1 + i],
    })?;
    let max = if extended { 0x1FFF_FFFF } else { 0x7FF };
    if id > max {
        return Err(Error::IdOutOfRange { id, max });
    }
    let &dlc_byte = line.get(id_end).ok_or(Error::Truncated {
        field: "DLC",
        needed: id_end + 1,
        got: line.len(),
    })?;
    if !(b'0'..=b'8').contains(&dlc_byte) {
        return Err(Error::BadDlc { byte: dlc_byte });
    }
    let dlc = usize::from(dlc_byte - b'0');
    let data_start = id_end + 1;
    let data_end = if remote {
        data_start
    } else {
        data_start + 2 * dlc
    };
    if line.len() < data_end {
        return Err(Error::Truncated {
            field: "data",
            needed: data_end,
            got: line.len(),
        });
    }
    let mut data = [0u8; 8];
    for (k, pair) in line[data_start..data_end].chunks_exact(2).enumerate() {
        data[k] = parse_hex(pair).map_err(|i| Error::InvalidHex {
            field: "data",
            position: data_start + 2 * k + i,
            byte: pair[i],
        })? as u8;
    }
    let rest = &line[data_end..];
    let timestamp_ms = match rest.len() {
        0 => None,
        4 => Some(parse_hex(rest).map_err(|i| Error::InvalidHex {
            field: "timestamp",
            position: data_end + i,
            byte: rest[i],
        })? as u16),
        count => {
            return Err(Error::TrailingBytes {
                position: data_end,
                count,
            });
        }
    };
    // The id was range-checked above, so these constructors succeed; map to an error anyway
    // rather than unwrap.
    let out_of_range = Error::IdOutOfRange { id, max };
    let frame = match (extended, remote) {
        (false, false) => StandardId::new(id as u16).and_then(|s| CanFrame::new(s, &data[..dlc])),
        (true, false) => ExtendedId::new(id).and_then(|e| CanFrame::new(e, &data[..dlc])),
        (false, true) => StandardId::new(id as u16).and_then(|s| CanFrame::new_remote(s, dlc)),
        (true, true) => ExtendedId::new(id).and_then(|e| CanFrame::new_remote(e, dlc)),
    }
    .ok_or(out_of_range)?;
    Ok(Frame {
        frame,
        timestamp_ms,
    })
}
