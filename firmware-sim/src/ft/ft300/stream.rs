//! Stream mode: the 16-byte frames the FT300 sends once streaming, and a decoder that finds
//! them in a byte stream.

use nalgebra::Vector3;

use crate::Wrench;

use super::modbus::{check_crc, put_crc};
use super::{Error, STREAM_FRAME_LEN, STREAM_HEADER};

/// The wire counts of a wrench: forces x 100, moments x 1000, rounded and clipped to int16;
/// the flag is true when any axis clipped or was not finite (which encodes as 0).
pub fn counts_from_wrench(wrench: &Wrench) -> ([i16; 6], bool) {
    let v = wrench.to_vector();
    let mut out = [0i16; 6];
    let mut clipped = false;
    for i in 0..6 {
        let scale = if i < 3 { 100.0 } else { 1000.0 };
        let x = (v[i] * scale).round();
        if !x.is_finite() {
            clipped = true;
            continue;
        }
        let c = x.clamp(f64::from(i16::MIN), f64::from(i16::MAX));
        clipped |= c != x;
        out[i] = c as i16;
    }
    (out, clipped)
}

/// The wrench of wire counts: forces / 100 (N), moments / 1000 (N m).
pub fn wrench_from_counts(counts: &[i16; 6]) -> Wrench {
    let f = |i: usize| f64::from(counts[i]);
    Wrench {
        force_n: Vector3::new(f(0) / 100.0, f(1) / 100.0, f(2) / 100.0),
        torque_nm: Vector3::new(f(3) / 1000.0, f(4) / 1000.0, f(5) / 1000.0),
    }
}

/// A 16-byte stream frame for `counts` (see the module docs).
pub fn encode_stream_frame(counts: &[i16; 6]) -> [u8; STREAM_FRAME_LEN] {
    let mut f = [0u8; STREAM_FRAME_LEN];
    f[..2].copy_from_slice(&STREAM_HEADER);
    for (i, c) in counts.iter().enumerate() {
        f[2 + 2 * i..4 + 2 * i].copy_from_slice(&c.to_le_bytes());
    }
    put_crc(&mut f);
    f
}

/// Decodes one 16-byte stream frame into its counts.
pub fn decode_stream_frame(frame: &[u8; STREAM_FRAME_LEN]) -> Result<[i16; 6], Error> {
    if frame[..2] != STREAM_HEADER {
        return Err(Error::BadHeader);
    }
    check_crc(frame)?;
    Ok(core::array::from_fn(|i| {
        i16::from_le_bytes([frame[2 + 2 * i], frame[3 + 2 * i]])
    }))
}

/// Host-side decoder of the FT 300 byte stream: push bytes as they arrive, get frames.
///
/// It hunts for `20 4E`, collects 16 bytes and checks the CRC. On a CRC failure it counts a
/// bad frame, drops the first byte of the candidate and re-scans the other 15 for a header,
/// so it locks back on within one frame after garbage or a lost byte. Bytes discarded while
/// hunting are counted as garbage. Fixed 16-byte buffer, no allocation.
#[derive(Debug, Clone, Default)]
pub struct StreamDecoder {
    buf: [u8; STREAM_FRAME_LEN],
    len: usize,
    frames: u64,
    bad_crc_frames: u64,
    garbage_bytes: u64,
}

impl StreamDecoder {
    /// An empty decoder.
    pub fn new() -> Self {
        Self::default()
    }

    /// Feeds one byte; returns the counts of a frame completed by it.
    pub fn push(&mut self, byte: u8) -> Option<[i16; 6]> {
        self.accept(byte);
        if self.len < STREAM_FRAME_LEN {
            return None;
        }
        match decode_stream_frame(&self.buf) {
            Ok(counts) => {
                self.frames += 1;
                self.len = 0;
                Some(counts)
            }
            Err(_) => {
                self.bad_crc_frames += 1;
                let rest = self.buf;
                self.len = 0;
                for &b in &rest[1..] {
                    self.accept(b);
                }
                None
            }
        }
    }

    /// Appends `byte` to the candidate, or discards it while no header is in sight.
    fn accept(&mut self, byte: u8) {
        match self.len {
            0 if byte != STREAM_HEADER[0] => self.garbage_bytes += 1,
            1 if byte != STREAM_HEADER[1] => {
                // The lone 0x20 was garbage; this byte may start a new header.
                self.garbage_bytes += 1;
                if byte == STREAM_HEADER[0] {
                    self.buf[0] = byte;
                } else {
                    self.garbage_bytes += 1;
                    self.len = 0;
                }
            }
            _ => {
                self.buf[self.len] = byte;
                self.len += 1;
            }
        }
    }

    /// Frames decoded with a good CRC.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Header-aligned 16-byte candidates whose CRC failed.
    pub fn bad_crc_frames(&self) -> u64 {
        self.bad_crc_frames
    }

    /// Bytes discarded while hunting for a header.
    pub fn garbage_bytes(&self) -> u64 {
        self.garbage_bytes
    }

    /// Bytes of a partial frame currently held.
    pub fn pending(&self) -> usize {
        self.len
    }
}
