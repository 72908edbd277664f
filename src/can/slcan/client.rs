//! The client (host) side: opening the adapter, sending frames, parsing what it sends back.

use super::codec::{decode_frame, encode_frame, hex_value};
use super::line::{LineEnd, LineReader};
use super::timing::{BitrateCode, S7, StatusFlags};
use super::{ConfigError, Error, MAX_FRAME_LEN};
use firmware_sim::util::frame::CanFrame;
use firmware_sim::util::ring::Ring;
use firmware_sim::util::time::SimTime;
use serde::{Deserialize, Serialize};

/// Configuration of an [`Client`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClientConfig {
    /// CAN bit rate in bit/s sent as `Sn` on open; 0 sends no `S` and keeps the adapter's
    /// stored rate. Default 500 000. Must be 0 or one of the `S0`-`S8` rates under `s7`.
    pub bitrate_bps: u32,
    /// What the adapter takes `S7` to mean. Default `lawicel800k`.
    pub s7: S7,
    /// Send `Z1` on open so received frames carry the adapter's millisecond timestamp.
    /// Default false (no `Z` command is sent).
    pub timestamps: bool,
    /// Open with `L` (listen-only) instead of `O`. Default false.
    pub listen_only: bool,
}

impl Default for ClientConfig {
    fn default() -> Self {
        ClientConfig {
            bitrate_bps: 500_000,
            s7: S7::Lawicel800k,
            timestamps: false,
            listen_only: false,
        }
    }
}

impl ClientConfig {
    /// Checks every field; returns the `S` code to send (`None` for `bitrate_bps = 0`).
    pub fn validate(&self) -> Result<Option<BitrateCode>, ConfigError> {
        if self.bitrate_bps == 0 {
            return Ok(None);
        }
        BitrateCode::from_bitrate_bps(self.bitrate_bps, self.s7)
            .map(Some)
            .ok_or(ConfigError::Bitrate {
                bitrate_bps: self.bitrate_bps,
                s7: self.s7,
                s7_bps: self.s7.bitrate_bps(),
            })
    }
}

/// The client's view of the channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ClientState {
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
pub struct Received {
    /// When the line was handed to [`Client::handle_bytes`].
    pub at: SimTime,
    /// The frame.
    pub frame: CanFrame,
    /// The adapter's millisecond timestamp, when the line carried one.
    pub timestamp_ms: Option<u16>,
}

/// Counters of an [`Client`]. Every terminated line is either handled or bad:
/// `lines == lines_handled + bad_lines`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ClientStatus {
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
    /// Frames received but dropped because [`Client::poll_frame`] was not drained.
    pub rx_overflows: u64,
    /// Frames queued for sending.
    pub frames_sent: u64,
    /// Times the adapter refused `O`/`L`.
    pub open_failures: u64,
    /// Lines discarded for exceeding [`LINE_CAPACITY`](super::LINE_CAPACITY).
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

/// Replies up to this long are kept for [`Client::version`] and
/// [`Client::serial_number`]; longer ones are cut.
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
pub const CLIENT_TX_QUEUE: usize = 512;
/// Capacity of the client's received-frame queue.
pub const CLIENT_RX_QUEUE: usize = 64;
pub(super) const CLIENT_IN_FLIGHT: usize = 64;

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
pub struct Client {
    code: Option<BitrateCode>,
    timestamps: bool,
    listen_only: bool,
    reader: LineReader,
    state: ClientState,
    tx: Ring<u8, CLIENT_TX_QUEUE>,
    expect: Ring<Expect, CLIENT_IN_FLIGHT>,
    rx: Ring<Received, CLIENT_RX_QUEUE>,
    flags: Option<StatusFlags>,
    version: Option<Info>,
    serial: Option<Info>,
    status: ClientStatus,
}

impl Client {
    /// A closed client; fails when `config` does not validate.
    pub fn new(config: &ClientConfig) -> Result<Self, ConfigError> {
        let code = config.validate()?;
        Ok(Client {
            code,
            timestamps: config.timestamps,
            listen_only: config.listen_only,
            reader: LineReader::new(),
            state: ClientState::Closed,
            tx: Ring::new(),
            expect: Ring::new(),
            rx: Ring::new(),
            flags: None,
            version: None,
            serial: None,
            status: ClientStatus::default(),
        })
    }

    fn queue(&mut self, cmds: &[(&[u8], Expect)]) -> Result<(), Error> {
        let needed: usize = cmds.iter().map(|(b, _)| b.len()).sum();
        if needed > self.tx.free() {
            return Err(Error::TxQueueFull {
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

    /// Queues the open sequence and moves to [`ClientState::Opening`].
    pub fn open(&mut self) -> Result<(), Error> {
        let s = self.code.map(BitrateCode::command);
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
        self.state = ClientState::Opening;
        Ok(())
    }

    /// Queues `C\r` and moves to [`ClientState::Closed`].
    pub fn close(&mut self) -> Result<(), Error> {
        self.queue(&[(b"C\r", Expect::Command)])?;
        self.state = ClientState::Closed;
        Ok(())
    }

    /// Queues `frame` for sending; only while open and not listen-only.
    pub fn send(&mut self, frame: &CanFrame) -> Result<(), Error> {
        if self.state != ClientState::Open {
            return Err(Error::ChannelNotOpen);
        }
        if self.listen_only {
            return Err(Error::ListenOnly);
        }
        let mut buf = [0u8; MAX_FRAME_LEN];
        let n = encode_frame(frame, None, &mut buf)?;
        self.queue(&[(&buf[..n], Expect::Send)])?;
        self.status.frames_sent += 1;
        Ok(())
    }

    /// Queues `F\r`; the answer shows up in [`flags`](Self::flags).
    pub fn request_flags(&mut self) -> Result<(), Error> {
        self.queue(&[(b"F\r", Expect::Flags)])
    }

    /// Queues `V\r`; the answer shows up in [`version`](Self::version).
    pub fn request_version(&mut self) -> Result<(), Error> {
        self.queue(&[(b"V\r", Expect::Version)])
    }

    /// Queues `N\r`; the answer shows up in [`serial_number`](Self::serial_number).
    pub fn request_serial_number(&mut self) -> Result<(), Error> {
        self.queue(&[(b"N\r", Expect::Serial)])
    }

    /// Copies queued bytes for the adapter into `out`; returns how many.
    pub fn poll_transmit(&mut self, out: &mut [u8]) -> usize {
        self.tx.pop_into(out)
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

    fn handle_line(&mut self, now: SimTime, end: LineEnd, line: &[u8]) -> bool {
        match end {
            LineEnd::Overlong => false,
            LineEnd::Bel => {
                self.status.bel_replies += 1;
                if let Some(Expect::Open) = self.expect.pop() {
                    self.status.open_failures += 1;
                    if self.state == ClientState::Opening {
                        self.state = ClientState::Closed;
                    }
                }
                true
            }
            LineEnd::Cr => match line {
                [] => {
                    if let Some(e) = self.reply(&[Expect::Command, Expect::Open, Expect::Send]) {
                        self.status.ok_replies += 1;
                        if e == Expect::Open && self.state == ClientState::Opening {
                            self.state = ClientState::Open;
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
                [b't' | b'T' | b'r' | b'R', ..] => match decode_frame(line) {
                    Ok(f) => {
                        let rx = Received {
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
                        self.flags = Some(StatusFlags((h << 4) | l));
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
    pub fn poll_frame(&mut self) -> Option<Received> {
        self.rx.pop()
    }

    /// The channel state.
    pub fn state(&self) -> ClientState {
        self.state
    }

    /// True once the adapter confirmed `O`/`L`.
    pub fn is_open(&self) -> bool {
        self.state == ClientState::Open
    }

    /// The flags from the last `Fxx` answer.
    pub fn flags(&self) -> Option<StatusFlags> {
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
        self.expect.len()
    }

    /// Forgets unsent bytes and outstanding replies (e.g. after the port was reopened).
    pub fn reset(&mut self) {
        self.tx.clear();
        self.expect.clear();
        self.reader.clear();
        self.state = ClientState::Closed;
    }

    /// The counters.
    pub fn status(&self) -> ClientStatus {
        ClientStatus {
            overlong_lines: self.reader.overlong_lines(),
            garbage_bytes: self.reader.garbage_bytes(),
            ..self.status
        }
    }
}
