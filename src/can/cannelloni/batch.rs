//! Batching frames into packets: by count, by size and by a flush timeout.

use super::packet::Encoder;
use super::{ConfigError, Error, udp_payload_len};
use core::time::Duration;
use firmware_sim::util::frame::CanFrame;
use firmware_sim::util::time::SimTime;
use serde::{Deserialize, Serialize};

/// Configuration of a [`Batcher`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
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

impl Default for Config {
    fn default() -> Self {
        Config {
            mtu_bytes: 1500,
            ipv6: false,
            flush_timeout_us: 200,
            max_frames_per_packet: u16::MAX,
        }
    }
}

impl Config {
    /// Checks every field against its bounds.
    pub fn validate(&self) -> Result<(), ConfigError> {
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
                return Err(ConfigError::OutOfRange {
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
        udp_payload_len(self.mtu_bytes, self.ipv6)
    }
}

/// Whether a batch should be sent now.
#[must_use]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flush {
    /// Keep collecting.
    Later,
    /// Call [`Batcher::flush`] and send the packet.
    Now,
}

/// Decides when to send: a batch is due when it is full (no room for another 8-byte frame),
/// holds `max_frames_per_packet` frames, or its oldest frame has waited `flush_timeout_us`.
///
/// Call [`push`](Self::push) per frame and [`poll`](Self::poll) on each tick (or at
/// [`deadline`](Self::deadline)); on [`Flush::Now`] call [`flush`](Self::flush) and
/// send the bytes. Because a batch is declared due while one more classic frame still fits,
/// a push after `Later` never fails.
#[derive(Debug, Clone)]
pub struct Batcher {
    encoder: Encoder,
    max_frames: u16,
    timeout: Duration,
    first_at: Option<SimTime>,
    dropped: u64,
}

impl Batcher {
    /// A batcher for `config`; fails when it does not validate.
    pub fn new(config: &Config) -> Result<Self, ConfigError> {
        config.validate()?;
        let payload = config.payload_bytes();
        let encoder = Encoder::new(payload).map_err(|_| ConfigError::OutOfRange {
            field: "mtu_bytes",
            value: u64::from(config.mtu_bytes),
            min: 576,
            max: 65_535,
        })?;
        Ok(Batcher {
            encoder,
            max_frames: config.max_frames_per_packet,
            timeout: Duration::from_micros(u64::from(config.flush_timeout_us)),
            first_at: None,
            dropped: 0,
        })
    }

    /// Adds `frame` received at `now`. Fails (and counts the frame as dropped) only when the
    /// caller ignored an earlier `Now`.
    pub fn push(&mut self, now: SimTime, frame: &CanFrame) -> Result<Flush, Error> {
        if !self.encoder.push(frame) {
            self.dropped += 1;
            return Err(Error::PacketFull {
                frames: self.encoder.frames(),
                len: self.encoder.len(),
            });
        }
        self.first_at.get_or_insert(now);
        Ok(self.poll(now))
    }

    /// Whether the batch is due at `now`.
    pub fn poll(&self, now: SimTime) -> Flush {
        let due = !self.encoder.is_empty()
            && (self.encoder.is_full()
                || self.encoder.frames() >= self.max_frames
                || self.deadline().is_some_and(|d| now >= d));
        if due { Flush::Now } else { Flush::Later }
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
