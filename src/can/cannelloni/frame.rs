//! One CAN frame on the cannelloni wire: its id word, length byte and data.

use super::{EFF_FLAG, ERR_FLAG, Error, FD_FLAG, FD_MAX_LEN, ID_MASK, RTR_FLAG};
use firmware_sim::util::frame::CanFrame;
use firmware_sim::util::frame::ExtendedId;
use firmware_sim::util::frame::StandardId;

/// The Linux `canid_t` of `frame`: identifier plus EFF and RTR flags.
pub fn can_id(frame: &CanFrame) -> u32 {
    let mut id = frame.raw_id();
    if frame.is_extended() {
        id |= EFF_FLAG;
    }
    if frame.is_remote() {
        id |= RTR_FLAG;
    }
    id
}

/// Bytes [`encode_frame`] writes for `frame`: 5 plus the data (none for RTR).
pub fn frame_len(frame: &CanFrame) -> usize {
    5 + frame.data().len()
}

/// Encodes one classic frame (`can_id_be32 len data`) into `out`; returns the bytes written.
/// This is also the TCP stream encoding.
pub fn encode_frame(frame: &CanFrame, out: &mut [u8]) -> Result<usize, Error> {
    let needed = frame_len(frame);
    if out.len() < needed {
        return Err(Error::BufferTooSmall {
            needed,
            got: out.len(),
        });
    }
    out[..4].copy_from_slice(&can_id(frame).to_be_bytes());
    out[4] = frame.dlc().min(8) as u8;
    let data = frame.data();
    out[5..5 + data.len()].copy_from_slice(data);
    Ok(needed)
}

/// The outcome of reading one frame.
pub(super) enum Parsed {
    /// A frame or a skippable error, and the bytes it took.
    Frame(Result<CanFrame, Error>, usize),
    /// Framing is lost.
    Fatal(Error),
}

/// Bytes a frame occupies given its first 5 bytes (and whether its length is sane).
pub(super) fn wire_len(head: &[u8; 5]) -> Result<usize, u8> {
    let can_id = u32::from_be_bytes([head[0], head[1], head[2], head[3]]);
    let len = head[4];
    let dlen = len & !FD_FLAG;
    if usize::from(dlen) > FD_MAX_LEN {
        return Err(dlen);
    }
    let flags = usize::from(len & FD_FLAG != 0);
    let data = if can_id & RTR_FLAG != 0 {
        0
    } else {
        usize::from(dlen)
    };
    Ok(5 + flags + data)
}

/// Reads the frame starting at `bytes[0]`, which sits at `offset` in the packet or stream.
pub(super) fn parse_frame(bytes: &[u8], offset: u64, index: u64) -> Parsed {
    let truncated = |what, at: usize, needed: usize| {
        Parsed::Fatal(Error::Truncated {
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
            return Parsed::Fatal(Error::LengthTooLarge {
                frame: index,
                offset,
                len: dlen,
            });
        }
    };
    let fd = len & FD_FLAG != 0;
    let data_at = 5 + usize::from(fd);
    if fd && bytes.len() < data_at {
        return truncated("CAN FD flags", 5, 1);
    }
    if bytes.len() < total {
        return truncated("data", data_at, total - data_at);
    }
    let dlen = len & !FD_FLAG;
    let result = if fd {
        Err(Error::FdFrame {
            frame: index,
            can_id,
            len: dlen,
            flags: bytes[5],
        })
    } else if can_id & ERR_FLAG != 0 {
        Err(Error::ErrorFrame {
            frame: index,
            can_id,
        })
    } else if dlen > 8 {
        Err(Error::BadLength {
            frame: index,
            len: dlen,
        })
    } else {
        let raw = can_id & ID_MASK;
        let rtr = can_id & RTR_FLAG != 0;
        let data = &bytes[data_at..total];
        let dlc = usize::from(dlen);
        let frame = if can_id & EFF_FLAG != 0 {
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
        frame.ok_or(Error::IdOutOfRange {
            frame: index,
            can_id,
        })
    };
    Parsed::Frame(result, total)
}
