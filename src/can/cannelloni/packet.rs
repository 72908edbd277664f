//! UDP packets: the 5-byte header and the frames after it, encoded and decoded.

use super::frame::{Parsed, encode_frame, frame_len, parse_frame};
use super::{Error, HEADER_LEN, MAX_CLASSIC_FRAME_LEN, MAX_UDP_PAYLOAD, OP_DATA, VERSION};
use firmware_sim::util::frame::CanFrame;

/// A data packet whose header checked out; iterate its frames with
/// [`frames`](Self::frames).
#[derive(Debug, Clone, Copy)]
pub struct Packet<'a> {
    bytes: &'a [u8],
    seq: u8,
    count: u16,
}

impl<'a> Packet<'a> {
    /// Checks the header: length, version 2, op code DATA.
    ///
    /// ```
    /// # use hilbench::can::cannelloni::Packet;
    /// let p = Packet::parse(&[2, 0, 7, 0, 1, 0, 0, 1, 0x23, 1, 0xAB]).unwrap();
    /// let frames: Vec<_> = p.frames().collect();
    /// assert_eq!(frames.len(), 1);
    /// assert_eq!(frames[0].unwrap().data(), &[0xAB]);
    /// ```
    pub fn parse(bytes: &'a [u8]) -> Result<Self, Error> {
        if bytes.len() < HEADER_LEN {
            return Err(Error::Truncated {
                what: "header",
                frame: 0,
                offset: 0,
                needed: HEADER_LEN,
                available: bytes.len(),
            });
        }
        if bytes[0] != VERSION {
            return Err(Error::WrongVersion { got: bytes[0] });
        }
        if bytes[1] != OP_DATA {
            return Err(Error::WrongOpCode { got: bytes[1] });
        }
        Ok(Packet {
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
    /// after the last frame yield a final [`Error::TrailingBytes`]. A packet with
    /// count 0 yields nothing, whatever follows its header.
    pub fn frames(&self) -> Frames<'a> {
        Frames {
            bytes: self.bytes,
            pos: HEADER_LEN,
            index: 0,
            count: self.count,
            done: self.count == 0,
        }
    }
}

/// Iterator over the frames of a [`Packet`].
#[derive(Debug, Clone)]
pub struct Frames<'a> {
    bytes: &'a [u8],
    pos: usize,
    index: u16,
    count: u16,
    done: bool,
}

impl Iterator for Frames<'_> {
    type Item = Result<CanFrame, Error>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        if self.index == self.count {
            self.done = true;
            let extra = self.bytes.len() - self.pos;
            return (extra > 0).then_some(Err(Error::TrailingBytes {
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
pub fn encode_packet(seq: u8, frames: &[CanFrame], out: &mut [u8]) -> Result<usize, Error> {
    let count = u16::try_from(frames.len()).map_err(|_| Error::TooManyFrames {
        count: frames.len(),
    })?;
    let needed = HEADER_LEN + frames.iter().map(frame_len).sum::<usize>();
    if out.len() < needed {
        return Err(Error::BufferTooSmall {
            needed,
            got: out.len(),
        });
    }
    write_header(out, seq, count);
    let mut n = HEADER_LEN;
    for f in frames {
        n += encode_frame(f, &mut out[n..])?;
    }
    Ok(n)
}

fn write_header(out: &mut [u8], seq: u8, count: u16) {
    let c = count.to_be_bytes();
    out[..HEADER_LEN].copy_from_slice(&[VERSION, OP_DATA, seq, c[0], c[1]]);
}

/// Packs frames into one packet buffer of a fixed payload size, allocated once.
#[derive(Debug, Clone)]
pub struct Encoder {
    buf: Box<[u8]>,
    len: usize,
    count: u16,
    seq: u8,
}

impl Encoder {
    /// Smallest usable payload: the header and one classic frame.
    pub const MIN_PAYLOAD: usize = HEADER_LEN + MAX_CLASSIC_FRAME_LEN;

    /// An empty encoder for packets of at most `max_payload_bytes` (1472 for a 1500-byte
    /// IPv4 MTU, see [`udp_payload_len`](super::udp_payload_len)); the first packet has sequence number 0.
    pub fn new(max_payload_bytes: usize) -> Result<Self, Error> {
        if !(Self::MIN_PAYLOAD..=MAX_UDP_PAYLOAD).contains(&max_payload_bytes) {
            return Err(Error::PayloadSize {
                got: max_payload_bytes,
                min: Self::MIN_PAYLOAD,
                max: MAX_UDP_PAYLOAD,
            });
        }
        Ok(Encoder {
            buf: vec![0u8; max_payload_bytes].into_boxed_slice(),
            len: HEADER_LEN,
            count: 0,
            seq: 0,
        })
    }

    /// True when `frame` fits in the current packet.
    pub fn has_room_for(&self, frame: &CanFrame) -> bool {
        self.count < u16::MAX && self.len + frame_len(frame) <= self.buf.len()
    }

    /// True when not even a full 8-byte classic frame fits any more.
    pub fn is_full(&self) -> bool {
        self.count == u16::MAX || self.len + MAX_CLASSIC_FRAME_LEN > self.buf.len()
    }

    /// Appends `frame`; false (and nothing changes) when it does not fit: finish the packet
    /// and push again.
    pub fn push(&mut self, frame: &CanFrame) -> bool {
        if !self.has_room_for(frame) {
            return false;
        }
        // Cannot fail: room was checked above.
        match encode_frame(frame, &mut self.buf[self.len..]) {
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
        self.len = HEADER_LEN;
        self.count = 0;
        Some(&self.buf[..n])
    }
}
