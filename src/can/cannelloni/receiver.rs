//! Receiving packets with counters: lost, reordered, duplicated and malformed ones.

use super::Error;
use super::packet::Packet;
use firmware_sim::util::frame::CanFrame;

/// Counters of a [`Receiver`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RxStatus {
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
    pub last_error: Option<Error>,
}

impl RxStatus {
    fn count(&mut self, e: Error) {
        match e {
            Error::FdFrame { .. } => self.fd_frames += 1,
            Error::ErrorFrame { .. } => self.error_frames += 1,
            Error::BadLength { .. } | Error::IdOutOfRange { .. } => {
                self.bad_frames += 1;
            }
            Error::TrailingBytes { .. } => self.trailing_bytes_packets += 1,
            Error::WrongVersion { .. }
            | Error::WrongOpCode { .. }
            | Error::Truncated { what: "header", .. } => self.bad_headers += 1,
            _ => self.truncated_packets += 1,
        }
        self.last_error = Some(e);
    }
}

/// Reads UDP packets, hands out their classic frames and counts everything else.
#[derive(Debug, Clone, Default)]
pub struct Receiver {
    last_seq: Option<u8>,
    status: RxStatus,
}

impl Receiver {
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
    ) -> Result<u16, Error> {
        let packet = match Packet::parse(bytes) {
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
    pub fn status(&self) -> RxStatus {
        self.status
    }
}
