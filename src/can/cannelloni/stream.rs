//! The TCP stream variant: a handshake, then frames back to back with no packet header.

use super::frame::{Parsed, parse_frame, wire_len};
use super::{Error, MAX_WIRE_FRAME, TCP_HANDSHAKE};
use firmware_sim::util::frame::CanFrame;

/// Counters of a [`StreamDecoder`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StreamStatus {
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
pub struct StreamDecoder {
    state: StreamState,
    buf: [u8; MAX_WIRE_FRAME],
    len: usize,
    need: usize,
    frame_index: u64,
    frame_offset: u64,
    status: StreamStatus,
}

impl Default for StreamDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl StreamDecoder {
    /// A decoder that expects the handshake first.
    pub fn new() -> Self {
        StreamDecoder {
            state: StreamState::Handshake,
            buf: [0; MAX_WIRE_FRAME],
            len: 0,
            need: TCP_HANDSHAKE.len(),
            frame_index: 0,
            frame_offset: TCP_HANDSHAKE.len() as u64,
            status: StreamStatus::default(),
        }
    }

    /// A decoder for a stream whose handshake was already consumed.
    pub fn without_handshake() -> Self {
        StreamDecoder {
            state: StreamState::Frames,
            need: 5,
            frame_offset: 0,
            ..Self::new()
        }
    }

    /// Takes one byte; returns a frame or an error when `byte` completed one.
    pub fn push(&mut self, byte: u8) -> Option<Result<CanFrame, Error>> {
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
                if &self.buf[..12] == TCP_HANDSHAKE {
                    self.state = StreamState::Frames;
                    None
                } else {
                    self.state = StreamState::Failed;
                    let mut got = [0u8; 12];
                    got.copy_from_slice(&self.buf[..12]);
                    Some(Err(Error::BadHandshake { got }))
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
                        Some(Err(Error::LengthTooLarge {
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

    fn complete(&mut self) -> Option<Result<CanFrame, Error>> {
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
            Err(Error::FdFrame { .. }) => self.status.fd_frames += 1,
            Err(Error::ErrorFrame { .. }) => self.status.error_frames += 1,
            Err(_) => self.status.bad_frames += 1,
        }
        Some(result)
    }

    /// Feeds `bytes`, handing each completed frame or error to `f`.
    pub fn feed(&mut self, bytes: &[u8], mut f: impl FnMut(Result<CanFrame, Error>)) {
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
    pub fn status(&self) -> StreamStatus {
        self.status
    }
}
