//! Host side of the Robotiq FT 300 on its serial link, done the way Robotiq's own driver
//! does it, as a sans-IO byte state machine.
//!
//! Bytes from the port go into [`Client::handle_rx`], bytes for the port come out of
//! [`Client::poll_tx`], and [`Client::handle_tick`] runs the timers; time is
//! always an argument. Nothing allocates per tick (the identification strings are built
//! once, during start-up).
//!
//! # The link, in short
//!
//! 19200 bit/s 8N1, Modbus RTU slave 9 (CRC-16/MODBUS, low byte first; register words
//! big-endian). Writing 0x0200 to register 410 (FC16) switches the sensor to a 100 Hz
//! stream of 16-byte frames `20 4E`, six little-endian int16 (Fx Fy Fz in 0.01 N, Mx My Mz
//! in 0.001 N m), CRC over the first 14 bytes. A run of 0xFF bytes (the driver sends 50)
//! stops the stream. See `firmware_sim`'s FT 300 module for the codecs.
//!
//! # Start-up
//!
//! 1. [`FtStartupStep::StopStream`]: the sensor may still be streaming from an earlier
//!    session, so the client first queues the jam ([`ClientConfig::jam_bytes`] x
//!    0xFF), then waits until nothing has arrived for [`ClientConfig::silence_ms`].
//!    If the line does not fall silent within [`ClientConfig::silence_deadline_ms`] it
//!    jams again (a retry).
//! 2. [`FtStartupStep::Probe`]: FC03 of one register at 500; the device is accepted only if
//!    the high byte is `'F'` (otherwise [`FtClientError::NotFt300`]).
//! 3. [`FtStartupStep::FirmwareVersion`]: FC03 of 500..=502, printed as the driver prints it,
//!    `"%c%c%c-%u.%u.%u"`, e.g. `"FTS-3.0.2"`.
//! 4. [`FtStartupStep::SerialNumber`]: FC03 of 510..=513: three characters, then the
//!    number `(r513 << 16) | r512` printed with at least four digits, e.g. `"FTS-1234"`, or
//!    `"UNKNOWN"` when the number is 0.
//! 5. [`FtStartupStep::StartStream`]: FC16 of 0x0200 to register 410. Accepted on the exact
//!    8-byte echo `09 10 01 9A 00 01 21 52`, or, as the driver does when the echo is lost,
//!    on the first CRC-valid stream frame.
//!
//! Each Modbus step is sent again after [`ClientConfig::modbus_timeout_ms`] (the
//! start-stream step after [`ClientConfig::start_stream_timeout_ms`]) or at once
//! after a Modbus exception, up to [`ClientConfig::retries`] times; then start-up
//! fails naming the step. Reply bytes that do not form a valid reply are skipped one at a
//! time (counted), so the parser resynchronises after noise. Characters that are not
//! printable ASCII show as `'?'` in the strings.
//!
//! # Streaming
//!
//! Every byte goes through an [`ft300::StreamDecoder`], which checks every CRC. The first
//! [`ClientConfig::tare_samples`] frames are averaged into the tare bias (tool out of
//! contact at start; [`Client::begin_tare`] re-tares later, measurements keeping the
//! old bias meanwhile), then each valid frame becomes an [`FtMeasurement`]. When no valid
//! frame has arrived for [`ClientConfig::stream_loss_ms`] (160 ms, the driver's
//! valid-stream watchdog) the client raises [`Client::lost`] and reports
//! [`FtClientError::StreamLost`]; the flag drops when valid frames return.
//!
//! [`Client::begin_stop`] queues the jam so the caller can flush it to the port before
//! closing it, leaving the sensor in Modbus mode for the next session.

use core::time::Duration;

use firmware_sim::ft::ft300;
use firmware_sim::ft::ft300::MODBUS_RTU_MAX_FRAME;
use firmware_sim::util::ring::Ring;
use firmware_sim::util::spatial::Wrench;
use firmware_sim::util::time::SimTime;
use serde::{Deserialize, Serialize};

use crate::control::clients::ft::{
    FtClientError, FtClientState, FtMeasurement, FtStartupStep, FtToolTransform, Measurements,
    check_u32, invalid, ms,
};

/// Capacity of the transmit buffer (bytes): the longest jam.
const TX_CAPACITY: usize = 256;

/// Configuration of the FT 300 client.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClientConfig {
    /// Modbus slave id of the sensor. Default 9. Bounds: `1..=247`.
    pub slave_id: u8,
    /// Length of the 0xFF jam that stops a stream (bytes). Default 50, as Robotiq's driver
    /// sends. Bounds: `1..=256`.
    pub jam_bytes: u32,
    /// Silence required after the jam before the probe (ms). Default 100. Bounds:
    /// `10..=5000`.
    pub silence_ms: u32,
    /// How long to wait for that silence before jamming again (ms). Default 1000. Bounds:
    /// `20..=60_000` and greater than `silence_ms`.
    pub silence_deadline_ms: u32,
    /// Reply timeout of the FC03 steps (ms). Default 400 (the driver polls about 0.4 s).
    /// Bounds: `10..=10_000`.
    pub modbus_timeout_ms: u32,
    /// Reply timeout of the start-stream step (ms). Default 1000 (the driver's FC16 wait).
    /// Bounds: `10..=10_000`.
    pub start_stream_timeout_ms: u32,
    /// Times a start-up step is tried again before start-up fails. Default 3. Bounds:
    /// `0..=100`.
    pub retries: u32,
    /// Time without a CRC-valid stream frame after which the sensor counts as lost (ms).
    /// Default 160 (the driver's valid-stream watchdog). Bounds: `20..=10_000`.
    pub stream_loss_ms: u32,
    /// Frames averaged for a tare (100 Hz stream: 20 = 0.2 s); 0 disables taring. Default
    /// 20. Bounds: `0..=10_000`.
    pub tare_samples: u32,
    /// Tare as soon as the stream starts (the tool must be out of contact then). Default
    /// true.
    pub tare_at_start: bool,
    /// Pose of the sensor in the tool frame. Default identity.
    pub sensor_to_tool: FtToolTransform,
}

impl Default for ClientConfig {
    fn default() -> Self {
        ClientConfig {
            slave_id: firmware_sim::ft::ft300::SLAVE_ID,
            jam_bytes: 50,
            silence_ms: 100,
            silence_deadline_ms: 1000,
            modbus_timeout_ms: 400,
            start_stream_timeout_ms: 1000,
            retries: 3,
            stream_loss_ms: 160,
            tare_samples: 20,
            tare_at_start: true,
            sensor_to_tool: FtToolTransform::default(),
        }
    }
}

impl ClientConfig {
    /// Checks every field against its documented bounds.
    pub fn validate(&self) -> Result<(), FtClientError> {
        if !(1..=247).contains(&self.slave_id) {
            return Err(invalid("slave_id", self.slave_id, "1..=247"));
        }
        check_u32("jam_bytes", self.jam_bytes, 1, 256, "1..=256 bytes")?;
        check_u32("silence_ms", self.silence_ms, 10, 5000, "10..=5000 ms")?;
        check_u32(
            "silence_deadline_ms",
            self.silence_deadline_ms,
            20,
            60_000,
            "20..=60000 ms",
        )?;
        if self.silence_deadline_ms <= self.silence_ms {
            return Err(invalid(
                "silence_deadline_ms",
                self.silence_deadline_ms,
                "greater than silence_ms",
            ));
        }
        check_u32(
            "modbus_timeout_ms",
            self.modbus_timeout_ms,
            10,
            10_000,
            "10..=10000 ms",
        )?;
        check_u32(
            "start_stream_timeout_ms",
            self.start_stream_timeout_ms,
            10,
            10_000,
            "10..=10000 ms",
        )?;
        check_u32("retries", self.retries, 0, 100, "0..=100")?;
        check_u32(
            "stream_loss_ms",
            self.stream_loss_ms,
            20,
            10_000,
            "20..=10000 ms",
        )?;
        check_u32("tare_samples", self.tare_samples, 0, 10_000, "0..=10000")?;
        self.sensor_to_tool.validate()
    }
}

/// Counters of the FT 300 client; they survive `restart`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct ClientCounters {
    /// Bytes received.
    pub rx_bytes: u64,
    /// Bytes handed out by `poll_tx`.
    pub tx_bytes: u64,
    /// Jams queued (start-up and stop).
    pub jams: u64,
    /// Bytes received while waiting for silence after a jam (the tail of a stream).
    pub drained_bytes: u64,
    /// Bytes skipped while looking for a Modbus reply (noise, stale or corrupt replies).
    pub modbus_garbage_bytes: u64,
    /// CRC-valid replies of the wrong shape (register count or echoed address).
    pub bad_replies: u64,
    /// Modbus exception replies.
    pub exceptions: u64,
    /// Start-up requests that went unanswered within their timeout.
    pub timeouts: u64,
    /// Start-up steps tried again.
    pub retries: u64,
    /// Stream starts accepted on a stream frame because no valid echo came.
    pub stream_detected_without_echo: u64,
    /// CRC-valid stream frames.
    pub stream_frames: u64,
    /// Header-aligned stream candidates whose CRC failed.
    pub bad_crc_frames: u64,
    /// Bytes discarded while hunting for a stream header.
    pub stream_garbage_bytes: u64,
    /// Times the stream was declared lost.
    pub losses: u64,
    /// Tares completed.
    pub tares: u64,
    /// Bytes received after a stop or a failure (ignored).
    pub ignored_bytes: u64,
}

/// The host-side client of a Robotiq FT 300 (module docs).
#[derive(Debug, Clone)]
pub struct Client {
    config: ClientConfig,
    state: FtClientState,
    error: Option<FtClientError>,
    tx: Ring<u8, TX_CAPACITY>,
    rx: [u8; MODBUS_RTU_MAX_FRAME],
    rx_len: usize,
    attempts: u32,
    step_started: Option<SimTime>,
    last_rx: SimTime,
    firmware_version: Option<String>,
    serial_number: Option<String>,
    decoder: ft300::StreamDecoder,
    /// Decoder counters of decoders already replaced: frames, bad CRC, garbage.
    retired: (u64, u64, u64),
    stream_since: SimTime,
    last_frame: Option<SimTime>,
    lost: bool,
    measurements: Measurements,
    counters: ClientCounters,
}

impl Client {
    /// A client about to start; the first [`Client::handle_tick`] queues the jam.
    /// Fails when the config is out of bounds.
    pub fn new(config: &ClientConfig) -> Result<Self, FtClientError> {
        config.validate()?;
        Ok(Client {
            config: config.clone(),
            state: FtClientState::Starting(FtStartupStep::StopStream),
            error: None,
            tx: Ring::new(),
            rx: [0; MODBUS_RTU_MAX_FRAME],
            rx_len: 0,
            attempts: 0,
            step_started: None,
            last_rx: SimTime::ZERO,
            firmware_version: None,
            serial_number: None,
            decoder: ft300::StreamDecoder::new(),
            retired: (0, 0, 0),
            stream_since: SimTime::ZERO,
            last_frame: None,
            lost: false,
            measurements: Measurements::new(
                &config.sensor_to_tool,
                config.tare_samples,
                config.tare_at_start,
            ),
            counters: ClientCounters::default(),
        })
    }

    /// Starts over from the jam (after a failure, a loss or a stop); counters are kept and
    /// unsent bytes dropped.
    pub fn restart(&mut self) {
        let counters = self.counters();
        let config = self.config.clone();
        *self = Client {
            retired: (
                counters.stream_frames,
                counters.bad_crc_frames,
                counters.stream_garbage_bytes,
            ),
            counters,
            ..Self::new(&config).unwrap_or_else(|_| unreachable!("config validated at new"))
        };
    }

    super::ft::client_accessors!(
        ClientConfig,
        "Why start-up failed, or [`FtClientError::StreamLost`] while the stream is lost."
    );

    /// The counters (stream counters include those of the stream decoder).
    pub fn counters(&self) -> ClientCounters {
        let mut c = self.counters;
        c.stream_frames = self.retired.0 + self.decoder.frames();
        c.bad_crc_frames = self.retired.1 + self.decoder.bad_crc_frames();
        c.stream_garbage_bytes = self.retired.2 + self.decoder.garbage_bytes();
        c
    }

    /// The firmware version string (e.g. `"FTS-3.0.2"`), once read.
    pub fn firmware_version(&self) -> Option<&str> {
        self.firmware_version.as_deref()
    }

    /// The serial number string (e.g. `"FTS-1234"` or `"UNKNOWN"`), once read.
    pub fn serial_number(&self) -> Option<&str> {
        self.serial_number.as_deref()
    }

    /// The latest measurement; `None` until the first tare completes (or the first frame,
    /// with taring at start off).
    pub fn latest(&self) -> Option<&FtMeasurement> {
        self.measurements.latest()
    }

    /// Time since the latest measurement was received; `None` when there is none.
    pub fn age(&self, now: SimTime) -> Option<Duration> {
        self.measurements.age(now)
    }

    /// True while no valid stream frame has come for [`ClientConfig::stream_loss_ms`]
    /// (as of the last `handle_tick` or `handle_rx`). The supervisor faults on it.
    pub fn lost(&self) -> bool {
        self.lost
    }

    /// The current tare bias (sensor frame, N and N m); zero before the first tare.
    pub fn tare_bias(&self) -> Wrench {
        self.measurements.tare_bias()
    }

    /// True while a tare is averaging.
    pub fn tare_in_progress(&self) -> bool {
        self.measurements.tare_in_progress()
    }

    /// Starts a tare over the next [`ClientConfig::tare_samples`] frames. Call it only
    /// while the tool is out of contact.
    pub fn begin_tare(&mut self) -> Result<(), FtClientError> {
        self.measurements.begin_tare(&mut self.state)
    }

    /// Stops the session: queues the 0xFF jam (after any unsent bytes) so the caller can
    /// flush it with [`Client::poll_tx`] before closing the port. Later bytes are
    /// ignored until [`Client::restart`].
    pub fn begin_stop(&mut self) {
        self.queue_jam(false);
        self.state = FtClientState::Stopped;
        self.step_started = None;
    }

    /// Bytes queued for the port and not yet taken by `poll_tx`.
    pub fn tx_pending(&self) -> usize {
        self.tx.len()
    }

    /// Copies up to `out.len()` queued bytes into `out`; returns how many.
    pub fn poll_tx(&mut self, out: &mut [u8]) -> usize {
        let n = self.tx.pop_into(out);
        self.counters.tx_bytes += n as u64;
        n
    }

    /// Runs the timers: starts the session on the first call, moves on after the silence,
    /// retries unanswered requests, and watches the stream for loss. Call it every tick.
    pub fn handle_tick(&mut self, now: SimTime) {
        match self.state {
            FtClientState::Starting(FtStartupStep::StopStream) => match self.step_started {
                None => {
                    self.queue_jam(true);
                    self.attempts = 1;
                    self.step_started = Some(now);
                    self.last_rx = now;
                }
                Some(t0) => {
                    if now.saturating_since(self.last_rx) >= ms(self.config.silence_ms) {
                        self.enter(now, FtStartupStep::Probe);
                    } else if now.saturating_since(t0) >= ms(self.config.silence_deadline_ms) {
                        self.counters.timeouts += 1;
                        if self.give_up(FtStartupStep::StopStream) {
                            return;
                        }
                        self.queue_jam(true);
                        self.step_started = Some(now);
                    }
                }
            },
            FtClientState::Starting(step) => {
                let Some(t0) = self.step_started else {
                    self.enter(now, step);
                    return;
                };
                let timeout = if step == FtStartupStep::StartStream {
                    self.config.start_stream_timeout_ms
                } else {
                    self.config.modbus_timeout_ms
                };
                if now.saturating_since(t0) >= ms(timeout) {
                    self.counters.timeouts += 1;
                    self.retry(now, step);
                }
            }
            FtClientState::Taring | FtClientState::Running => self.check_loss(now),
            FtClientState::Stopped | FtClientState::Failed => {}
        }
    }

    /// Bytes received from the port at `now`. Any bytes are accepted; what does not decode
    /// is counted.
    pub fn handle_rx(&mut self, now: SimTime, bytes: &[u8]) {
        self.counters.rx_bytes += bytes.len() as u64;
        if !bytes.is_empty() {
            self.last_rx = now;
        }
        for &b in bytes {
            match self.state {
                FtClientState::Starting(FtStartupStep::StopStream) => {
                    self.counters.drained_bytes += 1;
                }
                FtClientState::Starting(step) => {
                    if step == FtStartupStep::StartStream {
                        // The driver's fallback: a valid stream frame also means "started".
                        if let Some(counts) = self.decoder.push(b) {
                            self.counters.stream_detected_without_echo += 1;
                            self.start_streaming(now, false);
                            self.on_frame(now, &counts);
                            continue;
                        }
                    }
                    self.push_modbus(b);
                    self.parse_modbus(now, step);
                }
                FtClientState::Taring | FtClientState::Running => {
                    if let Some(counts) = self.decoder.push(b) {
                        self.on_frame(now, &counts);
                    }
                }
                FtClientState::Stopped | FtClientState::Failed => {
                    self.counters.ignored_bytes += 1;
                }
            }
        }
        if matches!(self.state, FtClientState::Taring | FtClientState::Running) {
            self.check_loss(now);
        }
    }

    fn check_loss(&mut self, now: SimTime) {
        let since = self.last_frame.unwrap_or(self.stream_since);
        if now.saturating_since(since) >= ms(self.config.stream_loss_ms) && !self.lost {
            self.lost = true;
            self.counters.losses += 1;
            self.error = Some(FtClientError::StreamLost {
                limit_ms: self.config.stream_loss_ms,
            });
        }
    }

    /// Queues `bytes`; a fresh request (`replace`) drops unsent bytes of the one before, and
    /// so does one that does not fit after them.
    fn queue(&mut self, bytes: &[u8], replace: bool) {
        if replace || !self.tx.push_all(bytes) {
            self.tx.clear();
            self.tx.push_all(bytes);
        }
    }

    fn queue_jam(&mut self, replace: bool) {
        let n = self.config.jam_bytes as usize;
        self.queue(&[0xFF; TX_CAPACITY][..n], replace);
        self.counters.jams += 1;
    }

    /// Enters a Modbus step: clears the reply buffer and queues its request.
    fn enter(&mut self, now: SimTime, step: FtStartupStep) {
        self.state = FtClientState::Starting(step);
        self.attempts = 0;
        self.send(now, step);
    }

    fn send(&mut self, now: SimTime, step: FtStartupStep) {
        let slave = self.config.slave_id;
        self.rx_len = 0;
        self.attempts += 1;
        self.step_started = Some(now);
        match step {
            FtStartupStep::Probe => self.queue(
                &ft300::fc03_request(slave, ft300::REG_FIRMWARE_VERSION, 1),
                true,
            ),
            FtStartupStep::FirmwareVersion => self.queue(
                &ft300::fc03_request(slave, ft300::REG_FIRMWARE_VERSION, 3),
                true,
            ),
            FtStartupStep::SerialNumber => self.queue(
                &ft300::fc03_request(slave, ft300::REG_SERIAL_NUMBER, 4),
                true,
            ),
            _ => {
                // A fresh decoder watches for the stream in case the echo is lost.
                self.decoder = ft300::StreamDecoder::new();
                let mut out = [0u8; 16];
                // 1 register always fits the 16-byte buffer.
                if let Ok(n) = ft300::fc16_request(
                    slave,
                    ft300::REG_SELECT_OUTPUT,
                    &[ft300::START_STREAM],
                    &mut out,
                ) {
                    self.queue(&out[..n], true);
                }
            }
        }
    }

    /// True (and failed) when the step has used all its attempts.
    fn give_up(&mut self, step: FtStartupStep) -> bool {
        if self.attempts > self.config.retries {
            self.fail(FtClientError::StartupTimeout {
                step,
                attempts: self.attempts,
            });
            return true;
        }
        self.counters.retries += 1;
        self.attempts += 1;
        false
    }

    fn retry(&mut self, now: SimTime, step: FtStartupStep) {
        if self.attempts > self.config.retries {
            self.fail(FtClientError::StartupTimeout {
                step,
                attempts: self.attempts,
            });
            return;
        }
        self.counters.retries += 1;
        self.send(now, step);
    }

    fn fail(&mut self, e: FtClientError) {
        self.state = FtClientState::Failed;
        self.error = Some(e);
        self.step_started = None;
    }

    fn push_modbus(&mut self, b: u8) {
        if self.rx_len == self.rx.len() {
            // Cannot be a reply any more: drop the oldest byte.
            self.rx.copy_within(1.., 0);
            self.rx_len -= 1;
            self.counters.modbus_garbage_bytes += 1;
        }
        self.rx[self.rx_len] = b;
        self.rx_len += 1;
    }

    fn consume(&mut self, n: usize) {
        let n = n.min(self.rx_len);
        self.rx.copy_within(n..self.rx_len, 0);
        self.rx_len -= n;
    }

    fn parse_modbus(&mut self, now: SimTime, step: FtStartupStep) {
        let slave = self.config.slave_id;
        while self.rx_len > 0 {
            let buf = &self.rx[..self.rx_len];
            let stop = if step == FtStartupStep::StartStream {
                match ft300::decode_fc16_echo(slave, buf) {
                    Ok(_) => {
                        let exact =
                            buf[..8] == ft300::fc16_echo(slave, ft300::REG_SELECT_OUTPUT, 1);
                        self.consume(8);
                        if exact {
                            self.start_streaming(now, true);
                            return;
                        }
                        self.counters.bad_replies += 1;
                        false
                    }
                    Err(e) => self.on_not_a_reply(now, step, e),
                }
            } else {
                let expected = match step {
                    FtStartupStep::Probe => 1,
                    FtStartupStep::FirmwareVersion => 3,
                    _ => 4,
                };
                let mut regs = [0u16; 4];
                match ft300::decode_fc03_response(slave, buf, &mut regs) {
                    Ok(n) => {
                        self.consume(5 + 2 * n);
                        if n == expected {
                            self.on_registers(now, step, &regs);
                            return;
                        }
                        self.counters.bad_replies += 1;
                        false
                    }
                    Err(e) => self.on_not_a_reply(now, step, e),
                }
            };
            if stop {
                return;
            }
        }
    }

    /// Handles the head of the reply buffer when it is not the reply `step` waits for: an
    /// incomplete reply waits for more bytes, an exception is consumed and answered, anything
    /// else loses one byte as garbage. True when parsing stops here.
    fn on_not_a_reply(&mut self, now: SimTime, step: FtStartupStep, e: ft300::Error) -> bool {
        match e {
            ft300::Error::Incomplete { .. } => true,
            ft300::Error::Exception { code, .. } => {
                self.consume(5);
                self.on_exception(now, step, code);
                true
            }
            _ => {
                self.counters.modbus_garbage_bytes += 1;
                self.consume(1);
                false
            }
        }
    }

    fn on_exception(&mut self, now: SimTime, step: FtStartupStep, code: u8) {
        self.counters.exceptions += 1;
        if self.attempts > self.config.retries {
            self.fail(FtClientError::ModbusException { step, code });
        } else {
            self.counters.retries += 1;
            self.send(now, step);
        }
    }

    fn on_registers(&mut self, now: SimTime, step: FtStartupStep, r: &[u16; 4]) {
        match step {
            FtStartupStep::Probe => {
                if r[0] >> 8 != u16::from(b'F') {
                    self.fail(FtClientError::NotFt300 { register_500: r[0] });
                    return;
                }
                self.enter(now, FtStartupStep::FirmwareVersion);
            }
            FtStartupStep::FirmwareVersion => {
                let [a, b] = r[0].to_be_bytes();
                let [c, major] = r[1].to_be_bytes();
                let [minor, build] = r[2].to_be_bytes();
                self.firmware_version = Some(format!(
                    "{}{}{}-{major}.{minor}.{build}",
                    printable(a),
                    printable(b),
                    printable(c)
                ));
                self.enter(now, FtStartupStep::SerialNumber);
            }
            _ => {
                let [a, b] = r[0].to_be_bytes();
                let [c, _] = r[1].to_be_bytes();
                let number = (u32::from(r[3]) << 16) | u32::from(r[2]);
                self.serial_number = Some(if number == 0 {
                    "UNKNOWN".to_owned()
                } else {
                    format!(
                        "{}{}{}-{number:04}",
                        printable(a),
                        printable(b),
                        printable(c)
                    )
                });
                self.enter(now, FtStartupStep::StartStream);
            }
        }
    }

    fn start_streaming(&mut self, now: SimTime, fresh_decoder: bool) {
        if fresh_decoder {
            // The watching decoder saw only the echo: its counts are not stream data.
            self.decoder = ft300::StreamDecoder::new();
        }
        self.rx_len = 0;
        self.step_started = None;
        self.stream_since = now;
        self.last_frame = None;
        self.lost = false;
        self.state = self.measurements.started(self.config.tare_at_start);
    }

    fn on_frame(&mut self, now: SimTime, counts: &[i16; 6]) {
        self.last_frame = Some(now);
        if self.lost {
            self.lost = false;
            self.error = None;
        }
        let raw = ft300::wrench_from_counts(counts).to_vector();
        if self.measurements.offer(now, &raw, 0, true) {
            self.counters.tares += 1;
            self.state = FtClientState::Running;
        }
    }
}

fn printable(b: u8) -> char {
    if (0x20..=0x7E).contains(&b) {
        char::from(b)
    } else {
        '?'
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn invalid_configs_are_rejected_naming_the_field() {
        let d = ClientConfig::default;
        let cases: Vec<(ClientConfig, &str)> = vec![
            (ClientConfig { slave_id: 0, ..d() }, "slave_id"),
            (
                ClientConfig {
                    slave_id: 248,
                    ..d()
                },
                "slave_id",
            ),
            (
                ClientConfig {
                    jam_bytes: 0,
                    ..d()
                },
                "jam_bytes",
            ),
            (
                ClientConfig {
                    jam_bytes: 257,
                    ..d()
                },
                "jam_bytes",
            ),
            (
                ClientConfig {
                    silence_ms: 5,
                    ..d()
                },
                "silence_ms",
            ),
            (
                ClientConfig {
                    silence_deadline_ms: 100,
                    ..d()
                },
                "silence_deadline_ms",
            ),
            (
                ClientConfig {
                    modbus_timeout_ms: 9,
                    ..d()
                },
                "modbus_timeout_ms",
            ),
            (
                ClientConfig {
                    start_stream_timeout_ms: 10_001,
                    ..d()
                },
                "start_stream_timeout_ms",
            ),
            (
                ClientConfig {
                    retries: 101,
                    ..d()
                },
                "retries",
            ),
            (
                ClientConfig {
                    stream_loss_ms: 19,
                    ..d()
                },
                "stream_loss_ms",
            ),
            (
                ClientConfig {
                    tare_samples: 10_001,
                    ..d()
                },
                "tare_samples",
            ),
            (
                ClientConfig {
                    sensor_to_tool: FtToolTransform {
                        offset_m: [f64::INFINITY, 0.0, 0.0],
                        ..Default::default()
                    },
                    ..d()
                },
                "sensor_to_tool.offset_m",
            ),
        ];
        for (cfg, field) in cases {
            match cfg.validate() {
                Err(FtClientError::InvalidConfig { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{field}: expected InvalidConfig, got {other:?}"),
            }
            assert!(Client::new(&cfg).is_err());
        }
        assert!(d().validate().is_ok());
        let parsed: ClientConfig = toml::from_str("stream_loss_ms = 200").unwrap();
        assert_eq!(parsed.stream_loss_ms, 200);
        assert!(toml::from_str::<ClientConfig>("loss_ms = 200").is_err());
    }

    #[test]
    fn transmit_queue_replaces_stale_requests_and_appends_the_stop_jam() {
        let mut c = Client::new(&ClientConfig::default()).unwrap();
        c.handle_tick(SimTime::ZERO);
        assert_eq!(c.tx_pending(), 50);
        let mut out = [0u8; 10];
        assert_eq!(c.poll_tx(&mut out), 10);
        assert_eq!(out, [0xFF; 10]);
        c.handle_tick(SimTime::from_millis(100));
        assert_eq!(c.state(), FtClientState::Starting(FtStartupStep::Probe));
        let mut all = [0u8; 64];
        let n = c.poll_tx(&mut all);
        assert_eq!(
            &all[..n],
            &ft300::fc03_request(9, 500, 1),
            "stale jam tail dropped"
        );
        c.handle_tick(SimTime::from_millis(150));
        c.begin_stop();
        assert_eq!(c.tx_pending(), 50);
        assert_eq!(c.state(), FtClientState::Stopped);
        c.handle_rx(SimTime::from_millis(151), &[1, 2, 3]);
        assert_eq!(c.counters().ignored_bytes, 3);
    }

    #[test]
    fn printable_replaces_control_and_high_bytes() {
        assert_eq!(printable(b'F'), 'F');
        assert_eq!(printable(0x00), '?');
        assert_eq!(printable(0xC3), '?');
    }
}
