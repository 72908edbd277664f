//! The adapter (device) side: what a USB-CAN adapter does with the host's command lines.

use super::codec::{Frame, decode_frame, encode_frame, parse_hex, timestamp_ms};
use super::line::{LineEnd, LineReader};
use super::timing::{BitrateCode, CustomTiming, S7, StatusFlags, Timing};
use super::{BEL, CR, ConfigError, HEX_UPPER};
use firmware_sim::util::frame::CanFrame;
use firmware_sim::util::ring::Ring;
use firmware_sim::util::time::SimTime;
use serde::{Deserialize, Serialize};

/// How the adapter acknowledges a frame the host sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AckStyle {
    /// `z\r` for 11-bit, `Z\r` for 29-bit frames (Lawicel, USBtin, CANable 2).
    #[default]
    Lawicel,
    /// A bare `\r` (CANable 1 firmware).
    Canable1,
}

/// Configuration of an [`Adapter`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdapterConfig {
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
    pub ack_style: AckStyle,
    /// How [`Adapter::bitrate_bps`] reads `S7`. Default `lawicel800k`.
    pub s7: S7,
}

impl Default for AdapterConfig {
    fn default() -> Self {
        AdapterConfig {
            hardware_version: 10,
            software_version: 13,
            firmware_major: 1,
            firmware_minor: 0,
            serial_number: "A123".to_owned(),
            ack_style: AckStyle::Lawicel,
            s7: S7::Lawicel800k,
        }
    }
}

impl AdapterConfig {
    /// Checks every field against its bounds.
    pub fn validate(&self) -> Result<(), ConfigError> {
        for (field, value) in [
            ("hardware_version", self.hardware_version),
            ("software_version", self.software_version),
            ("firmware_major", self.firmware_major),
            ("firmware_minor", self.firmware_minor),
        ] {
            if value > 99 {
                return Err(ConfigError::OutOfRange {
                    field,
                    value: u64::from(value),
                    min: 0,
                    max: 99,
                });
            }
        }
        let s = self.serial_number.as_bytes();
        if s.len() != 4 || !s.iter().all(u8::is_ascii_alphanumeric) {
            return Err(ConfigError::SerialNumber {
                value: self.serial_number.clone(),
            });
        }
        Ok(())
    }
}

/// The adapter's channel state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum AdapterState {
    /// Closed: configuration commands allowed, no traffic.
    #[default]
    Closed,
    /// Open (`O`): sends and receives.
    Open,
    /// Open listen-only (`L`): receives; sends are refused.
    ListenOnly,
}

/// Counters of an [`Adapter`]. Every terminated line is answered exactly once, so
/// `ok_replies + bel_replies == lines`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct AdapterStatus {
    /// Lines terminated by CR or BEL, overlong ones included.
    pub lines: u64,
    /// Lines answered with CR, `z`/`Z` or a text reply.
    pub ok_replies: u64,
    /// Lines refused with BEL.
    pub bel_replies: u64,
    /// Lines discarded for exceeding [`LINE_CAPACITY`](super::LINE_CAPACITY) (refused with BEL).
    pub overlong_lines: u64,
    /// LF/NUL bytes and bytes of discarded lines.
    pub garbage_bytes: u64,
    /// `t`/`T`/`r`/`R` lines that did not decode (refused with BEL).
    pub bad_frame_lines: u64,
    /// Frames the host sent that were queued for the bus.
    pub frames_from_host: u64,
    /// Host sends refused because the bus queue was full.
    pub tx_queue_overflows: u64,
    /// Replies dropped because [`Adapter::poll_reply`] was not drained.
    pub reply_overflows: u64,
    /// Bus frames encoded for the host.
    pub frames_to_host: u64,
    /// Bus frames not encoded because the channel was closed.
    pub frames_dropped_closed: u64,
    /// Bus frames not encoded because the caller's buffer was too small.
    pub frames_dropped_buffer: u64,
}

/// Capacity of the host-to-bus frame queue.
pub const ADAPTER_TX_QUEUE: usize = 32;
/// Capacity of the reply byte queue.
pub const ADAPTER_REPLY_QUEUE: usize = 256;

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
pub struct Adapter {
    hw_version: u8,
    sw_version: u8,
    fw_major: u8,
    fw_minor: u8,
    serial: [u8; 4],
    ack_style: AckStyle,
    s7: S7,
    reader: LineReader,
    state: AdapterState,
    timing: Option<Timing>,
    timestamps: bool,
    opened_at: SimTime,
    flags: StatusFlags,
    acceptance_code: u32,
    acceptance_mask: u32,
    replies: Ring<u8, ADAPTER_REPLY_QUEUE>,
    to_bus: Ring<CanFrame, ADAPTER_TX_QUEUE>,
    status: AdapterStatus,
}

impl Adapter {
    /// A closed adapter; fails when `config` does not validate.
    pub fn new(config: &AdapterConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        let mut serial = [0u8; 4];
        serial.copy_from_slice(config.serial_number.as_bytes());
        Ok(Adapter {
            hw_version: config.hardware_version,
            sw_version: config.software_version,
            fw_major: config.firmware_major,
            fw_minor: config.firmware_minor,
            serial,
            ack_style: config.ack_style,
            s7: config.s7,
            reader: LineReader::new(),
            state: AdapterState::Closed,
            timing: None,
            timestamps: false,
            opened_at: SimTime::ZERO,
            flags: StatusFlags::empty(),
            acceptance_code: 0,
            acceptance_mask: 0xFFFF_FFFF,
            replies: Ring::new(),
            to_bus: Ring::new(),
            status: AdapterStatus::default(),
        })
    }

    /// Takes bytes the host wrote; every completed line is executed and answered.
    pub fn handle_bytes(&mut self, now: SimTime, bytes: &[u8]) {
        let mut reader = core::mem::take(&mut self.reader);
        reader.feed(bytes, |end, line| {
            let reply = match end {
                LineEnd::Overlong => Reply::bel(),
                LineEnd::Cr | LineEnd::Bel => self.execute(now, line),
            };
            self.status.lines += 1;
            if reply.ok {
                self.status.ok_replies += 1;
            } else {
                self.status.bel_replies += 1;
            }
            if !self.replies.push_all(&reply.buf[..reply.len]) {
                self.status.reply_overflows += 1;
                self.flags |= StatusFlags::RX_OVERFLOW;
            }
        });
        self.reader = reader;
    }

    fn closed(&self) -> bool {
        self.state == AdapterState::Closed
    }

    fn execute(&mut self, now: SimTime, line: &[u8]) -> Reply {
        let Some((&cmd, args)) = line.split_first() else {
            return Reply::ok(); // python-can's empty "data bit rate" line
        };
        match (cmd, args) {
            (b'S', &[d]) if self.closed() && (b'0'..=b'8').contains(&d) => {
                self.timing = BitrateCode::new(d - b'0').map(Timing::Standard);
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
                match CustomTiming::new(&regs[..hex.len() / 2]) {
                    Some(t) => {
                        self.timing = Some(Timing::Custom(t));
                        Reply::ok()
                    }
                    None => Reply::bel(),
                }
            }
            (b'O', []) => self.open(now, AdapterState::Open),
            (b'L', []) => self.open(now, AdapterState::ListenOnly),
            (b'C', []) => {
                self.state = AdapterState::Closed;
                Reply::ok()
            }
            (b't' | b'T' | b'r' | b'R', _) => self.host_send(line),
            (b'F', []) => {
                let f = self.flags.0;
                self.flags = StatusFlags::empty();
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

    fn open(&mut self, now: SimTime, mode: AdapterState) -> Reply {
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
        if self.state != AdapterState::Open {
            return Reply::bel();
        }
        let decoded = match decode_frame(line) {
            Ok(Frame {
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
            self.flags |= StatusFlags::TX_OVERFLOW;
            return Reply::bel();
        }
        self.status.frames_from_host += 1;
        match (self.ack_style, decoded.is_extended()) {
            (AckStyle::Canable1, _) => Reply::ok(),
            (AckStyle::Lawicel, false) => Reply::bytes(b"z\r", true),
            (AckStyle::Lawicel, true) => Reply::bytes(b"Z\r", true),
        }
    }

    /// Copies pending reply bytes into `out`; returns how many.
    pub fn poll_reply(&mut self, out: &mut [u8]) -> usize {
        self.replies.pop_into(out)
    }

    /// The next frame the host asked to transmit on the bus.
    pub fn poll_frame(&mut self) -> Option<CanFrame> {
        self.to_bus.pop()
    }

    /// Encodes a frame received from the bus for the host, with a timestamp when `Z1` is in
    /// force. Returns the bytes written; 0 when the channel is closed (the frame is dropped)
    /// or `out` is shorter than the line (the frame is dropped and the `RX_OVERFLOW` flag
    /// set). [`MAX_FRAME_LEN`](super::MAX_FRAME_LEN) bytes always suffice.
    pub fn encode_rx_frame(&mut self, now: SimTime, frame: &CanFrame, out: &mut [u8]) -> usize {
        if self.closed() {
            self.status.frames_dropped_closed += 1;
            return 0;
        }
        let ts = self
            .timestamps
            .then(|| timestamp_ms(now.saturating_since(self.opened_at)));
        match encode_frame(frame, ts, out) {
            Ok(n) => {
                self.status.frames_to_host += 1;
                n
            }
            Err(_) => {
                self.status.frames_dropped_buffer += 1;
                self.flags |= StatusFlags::RX_OVERFLOW;
                0
            }
        }
    }

    /// Sets status flags from the bus side (error warning, passive, bus error, overrun); the
    /// host reads and clears them with `F`.
    pub fn raise_flags(&mut self, flags: StatusFlags) {
        self.flags |= flags;
    }

    /// The flags the next `F` will report (not cleared by this call).
    pub fn flags(&self) -> StatusFlags {
        self.flags
    }

    /// The channel state.
    pub fn state(&self) -> AdapterState {
        self.state
    }

    /// True while the host has started a line and not ended it (see
    /// [`LineReader::in_line`]): a server times out a host stuck there.
    pub fn line_in_progress(&self) -> bool {
        self.reader.in_line()
    }

    /// The timing the host selected, `None` before any `S`/`s`.
    pub fn timing(&self) -> Option<Timing> {
        self.timing
    }

    /// The standard bit rate selected, read under the configured S7 convention; `None`
    /// before any `S` or after a custom `s` timing.
    pub fn bitrate_bps(&self) -> Option<u32> {
        match self.timing {
            Some(Timing::Standard(c)) => Some(c.bitrate_bps(self.s7)),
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
    pub fn status(&self) -> AdapterStatus {
        AdapterStatus {
            overlong_lines: self.reader.overlong_lines(),
            garbage_bytes: self.reader.garbage_bytes(),
            ..self.status
        }
    }
}
