//! The bench-side client of the ATI NETCANOEM force-torque board on CAN. What it shares with
//! the FT 300 client (the measurement, the sensor-to-tool transform, the tare, the states and
//! errors) is in [`ft`](super::ft), re-exported here under its older paths.
//!
//! [`Client`] is a sans-IO state machine: frames come in through
//! [`Client::handle_frame`], frames to send come out of
//! [`Client::poll_transmit`], and time is always an argument. The same client runs
//! on the in-process virtual bus, on SocketCAN or over a serial CAN adapter; nothing in it
//! allocates after construction.
//!
//! The board is polled: every reply answers one request, and a reply frame says which part
//! of which reply it is only through its opcode (the low 4 bits of the id `(base << 4) |
//! opcode`). The client therefore keeps at most one request of each kind outstanding.
//!
//! # Lifecycle
//!
//! 1. **Starting**: read the six rows of the calibration matrix (READ_MATRIX; each row comes
//!    back as three frames, opcodes 0x2, 0x3 and 0x4, with two coefficients each), the
//!    counts per force and torque unit, the unit codes, the firmware version and the
//!    serial number, one request at a time. A request not answered within
//!    [`ClientConfig::request_timeout_ms`] is sent again, up to
//!    [`ClientConfig::retries`] times; then the client fails with
//!    [`FtClientError::StartupTimeout`] naming the step. A singular matrix or zero counts
//!    per unit fail it as well.
//! 2. **Taring**: the mean of [`ClientConfig::tare_samples`] readings becomes the
//!    bias subtracted from every later reading. By default the client tares right after
//!    start-up, which assumes the tool is **out of contact** then (the bench guarantees it
//!    at the start of a scenario). With `tare_at_start = false` readings are untared until
//!    the caller calls [`Client::begin_tare`], which it must do only while the tool
//!    touches nothing. During a re-tare measurements keep flowing with the old bias.
//! 3. **Running**: each call of [`Client::request_sample`] (the controller makes one
//!    per tick) queues one READ_SG request; the two reply frames (opcode 0x0 with the status
//!    word and gauges 0, 2, 4, then opcode 0x1 with gauges 1, 3, 5) are paired into one
//!    reading and converted: `w_sensor = C * sg / counts_per_unit - bias`, then moved to the
//!    tool frame.
//!
//! Feed received frames before calling `request_sample` in a tick: a READ_SG whose reply has
//! not come yet blocks the next one until [`ClientConfig::sample_timeout_ms`]
//! expires (counted as an overrun while it waits, as a timeout when it expires).
//!
//! Late replies to a retried start-up request cannot be told apart from the retry's own
//! replies (the board does not echo the row), so a very slow board could mix two rows; the
//! invertibility check catches a grossly wrong matrix.

use core::time::Duration;

use firmware_sim::ft::netcanoem;
use firmware_sim::ft::sensor;
use firmware_sim::util::frame::CanFrame;
use firmware_sim::util::ring::Ring;
use firmware_sim::util::spatial::Wrench;
use firmware_sim::util::time::SimTime;
use nalgebra::{Matrix6, Vector6};
use serde::{Deserialize, Serialize};

pub use crate::control::clients::ft::{
    FtClientError, FtClientState, FtMeasurement, FtStartupStep, FtToolTransform, StatusNames,
};
use crate::control::clients::ft::{Measurements, check_u32, invalid, ms};

/// Configuration of the NETCANOEM client.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClientConfig {
    /// The board's base id: it answers on ids `(base << 4) | opcode`. Default 0x20 (ids
    /// 0x200..=0x20F). Bounds: `0..=0x7F`.
    pub base_id: u8,
    /// How long a start-up request may go unanswered before it is sent again (ms).
    /// Default 50. Bounds: `1..=10_000`.
    pub request_timeout_ms: u32,
    /// How many times an unanswered start-up request is sent again before start-up fails.
    /// Default 3. Bounds: `0..=100`.
    pub retries: u32,
    /// How long a READ_SG request may go unanswered before it counts as lost (ms). Default
    /// 5. Bounds: `1..=1000`.
    pub sample_timeout_ms: u32,
    /// READ_SG requests that may be outstanding at once. With 1 the client waits for each
    /// reply before the next request, so a bus whose round trip is longer than a tick halves
    /// the sample rate; with 2 (the default) it keeps polling every tick across a round trip of
    /// up to two ticks (SLCAN, cannelloni, a loaded SocketCAN host). Replies come back in
    /// request order, so pairing is unchanged. Bounds: `1..=4` (the board queues 8 reply
    /// frames, two per reading).
    pub max_in_flight: u32,
    /// Readings averaged for a tare (at the 1 kHz tick, 200 = 0.2 s); 0 disables taring.
    /// Default 200. Bounds: `0..=100_000`.
    pub tare_samples: u32,
    /// Tare right after start-up (the tool must be out of contact then). Default true.
    pub tare_at_start: bool,
    /// Age beyond which the latest measurement counts as stale (ms). Default 10. Bounds:
    /// `1..=10_000`.
    pub stale_timeout_ms: u32,
    /// Pose of the sensor in the tool frame. Default identity.
    pub sensor_to_tool: FtToolTransform,
}

impl Default for ClientConfig {
    fn default() -> Self {
        ClientConfig {
            base_id: firmware_sim::ft::netcanoem::DEFAULT_BASE_ID,
            request_timeout_ms: 50,
            retries: 3,
            sample_timeout_ms: 5,
            max_in_flight: 2,
            tare_samples: 200,
            tare_at_start: true,
            stale_timeout_ms: 10,
            sensor_to_tool: FtToolTransform::default(),
        }
    }
}

impl ClientConfig {
    /// Checks every field against its documented bounds.
    pub fn validate(&self) -> Result<(), FtClientError> {
        if self.base_id > netcanoem::MAX_BASE_ID {
            return Err(invalid("base_id", self.base_id, "0..=0x7F"));
        }
        check_u32(
            "request_timeout_ms",
            self.request_timeout_ms,
            1,
            10_000,
            "1..=10000 ms",
        )?;
        check_u32("retries", self.retries, 0, 100, "0..=100")?;
        check_u32(
            "sample_timeout_ms",
            self.sample_timeout_ms,
            1,
            1000,
            "1..=1000 ms",
        )?;
        check_u32("max_in_flight", self.max_in_flight, 1, 4, "1..=4")?;
        check_u32("tare_samples", self.tare_samples, 0, 100_000, "0..=100000")?;
        check_u32(
            "stale_timeout_ms",
            self.stale_timeout_ms,
            1,
            10_000,
            "1..=10000 ms",
        )?;
        self.sensor_to_tool.validate()
    }
}

/// Counters of the NETCANOEM client; they survive `restart`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FtClientCounters {
    /// Frames received on the board's id block.
    pub frames_rx: u64,
    /// Frames received outside the board's id block (ignored).
    pub foreign_frames: u64,
    /// Requests sent.
    pub requests_tx: u64,
    /// Complete replies accepted (a start-up reply, or a paired READ_SG reading).
    pub replies: u64,
    /// Complete READ_SG readings.
    pub samples: u64,
    /// Frames on the board's ids that are neither a reply nor a request (bad DLC, remote,
    /// extended, unassigned opcode).
    pub bad_frames: u64,
    /// Valid requests seen on the bus (another host, or a bus that echoes our own).
    pub echoed_requests: u64,
    /// Valid replies that answer nothing the client asked in its current state.
    pub unexpected_replies: u64,
    /// READ_SG halves that could not be paired: an opcode 0x1 frame without a preceding
    /// 0x0 frame, or a 0x0 frame replaced by another before its 0x1 frame came.
    pub unpaired: u64,
    /// Readings whose status word has the error bit (bit 15) set.
    pub status_errors: u64,
    /// Readings with the watchdog-reset bit (bit 0): the board restarted.
    pub watchdog_resets: u64,
    /// Requests that went unanswered within their timeout.
    pub timeouts: u64,
    /// Start-up requests sent again after a timeout.
    pub retries: u64,
    /// `request_sample` calls refused because a READ_SG was still outstanding.
    pub overruns: u64,
    /// Tares completed.
    pub tares: u64,
}

/// What the NETCANOEM board told about itself at start-up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Identity {
    /// Firmware `(major, minor, build)`.
    pub firmware_version: (u8, u8, u16),
    /// The 8 serial-number bytes (ASCII on a real board).
    pub serial_number: [u8; 8],
    /// Force unit code.
    pub force_unit_code: u8,
    /// Torque unit code.
    pub torque_unit_code: u8,
}

impl Identity {
    /// The serial number as text, `None` unless it is valid UTF-8.
    pub fn serial_str(&self) -> Option<&str> {
        core::str::from_utf8(&self.serial_number).ok()
    }
}

/// The host-side client of an ATI NETCANOEM board (module docs).
#[derive(Debug, Clone)]
pub struct Client {
    config: ClientConfig,
    state: FtClientState,
    error: Option<FtClientError>,
    attempts: u32,
    sent_at: Option<SimTime>,
    calibration: netcanoem::Calibration,
    parts: u8,
    gauge_to_wrench: Matrix6<f64>,
    identity: Identity,
    sample_wanted: bool,
    /// Send times of the outstanding READ_SG requests, oldest first.
    sg_sent_at: InFlight,
    pending_a: Option<(u16, [i16; 3])>,
    measurements: Measurements,
    counters: FtClientCounters,
}

const FIRST_STEP: FtStartupStep = FtStartupStep::CalibrationRow { row: 0 };

/// Most READ_SG requests ever outstanding (the bound of `max_in_flight`).
const MAX_IN_FLIGHT: usize = 4;

/// Send times of outstanding READ_SG requests, oldest first.
type InFlight = Ring<SimTime, MAX_IN_FLIGHT>;

impl Client {
    /// A client in its first start-up step. Fails when the config is out of bounds.
    pub fn new(config: &ClientConfig) -> Result<Self, FtClientError> {
        config.validate()?;
        Ok(Client {
            config: config.clone(),
            state: FtClientState::Starting(FIRST_STEP),
            error: None,
            attempts: 0,
            sent_at: None,
            calibration: zero_calibration(),
            parts: 0,
            gauge_to_wrench: Matrix6::zeros(),
            identity: Identity::default(),
            sample_wanted: false,
            sg_sent_at: InFlight::new(),
            pending_a: None,
            measurements: Measurements::new(
                &config.sensor_to_tool,
                config.tare_samples,
                config.tare_at_start,
            ),
            counters: FtClientCounters::default(),
        })
    }

    /// Starts over from the first start-up step (after a failure or a board swap); the
    /// counters are kept.
    pub fn restart(&mut self) {
        let counters = self.counters;
        let config = self.config.clone();
        *self = Client {
            counters,
            ..Self::new(&config).unwrap_or_else(|_| unreachable!("config validated at new"))
        };
    }

    super::ft::client_accessors!(
        ClientConfig,
        "Why start-up failed (state [`FtClientState::Failed`])."
    );

    /// The counters.
    pub fn counters(&self) -> &FtClientCounters {
        &self.counters
    }

    /// The calibration read from the board, once start-up got past READ_COUNTS_PER_UNIT.
    pub fn calibration(&self) -> Option<&netcanoem::Calibration> {
        self.past(FtStartupStep::UnitCodes)
            .then_some(&self.calibration)
    }

    /// Firmware version, serial number and unit codes, once start-up completed.
    pub fn identity(&self) -> Option<&Identity> {
        matches!(
            self.state,
            FtClientState::Taring | FtClientState::Running | FtClientState::Stopped
        )
        .then_some(&self.identity)
    }

    /// The current tare bias (sensor frame, N and N m); zero before the first tare.
    pub fn tare_bias(&self) -> Wrench {
        self.measurements.tare_bias()
    }

    /// The latest measurement; `None` before the first tare completes (or before the first
    /// reading when taring at start is off).
    pub fn latest(&self) -> Option<&FtMeasurement> {
        self.measurements.latest()
    }

    /// Time since the latest measurement was received; `None` when there is none.
    pub fn age(&self, now: SimTime) -> Option<Duration> {
        self.measurements.age(now)
    }

    /// True when there is no measurement or the latest is older than
    /// [`ClientConfig::stale_timeout_ms`].
    pub fn is_stale(&self, now: SimTime) -> bool {
        self.age(now)
            .is_none_or(|a| a > ms(self.config.stale_timeout_ms))
    }

    /// Starts a tare. Call it only while the tool is out of contact. Measurements keep
    /// flowing with the previous bias until the tare completes.
    pub fn begin_tare(&mut self) -> Result<(), FtClientError> {
        self.measurements.begin_tare(&mut self.state)
    }

    /// Asks for one reading (call once per tick, after feeding the tick's received frames).
    /// True when a READ_SG request is queued for [`Client::poll_transmit`]; false
    /// before start-up completes or while the previous request is still within its
    /// timeout (an overrun).
    pub fn request_sample(&mut self, now: SimTime) -> bool {
        if !matches!(self.state, FtClientState::Taring | FtClientState::Running) {
            return false;
        }
        if let Some(&t) = self.sg_sent_at.peek() {
            if now.saturating_since(t) >= ms(self.config.sample_timeout_ms) {
                // The oldest went unanswered: give up on every outstanding one.
                self.counters.timeouts += 1;
                self.sg_sent_at.clear();
                if self.pending_a.take().is_some() {
                    self.counters.unpaired += 1;
                }
            } else if self.sg_sent_at.len() >= self.config.max_in_flight as usize {
                self.counters.overruns += 1;
                return false;
            }
        }
        self.sample_wanted = true;
        true
    }

    /// The next frame to send, if any: the current start-up request (again, after its
    /// timeout) or a READ_SG queued by [`Client::request_sample`]. Also runs the
    /// start-up timeouts, so call it every tick.
    pub fn poll_transmit(&mut self, now: SimTime) -> Option<CanFrame> {
        let base = self.config.base_id;
        match self.state {
            FtClientState::Starting(step) => {
                if let Some(t) = self.sent_at {
                    if now.saturating_since(t) < ms(self.config.request_timeout_ms) {
                        return None;
                    }
                    self.counters.timeouts += 1;
                    if self.attempts > self.config.retries {
                        self.fail(FtClientError::StartupTimeout {
                            step,
                            attempts: self.attempts,
                        });
                        return None;
                    }
                    self.counters.retries += 1;
                }
                self.parts = 0;
                self.sent_at = Some(now);
                self.attempts += 1;
                self.counters.requests_tx += 1;
                Some(step_request(step).to_frame(base))
            }
            FtClientState::Taring | FtClientState::Running if self.sample_wanted => {
                self.sample_wanted = false;
                if !self.sg_sent_at.push(now) {
                    // Full (request_sample keeps it below): the oldest is forgotten.
                    self.sg_sent_at.pop();
                    self.sg_sent_at.push(now);
                }
                self.counters.requests_tx += 1;
                Some(netcanoem::Request::ReadSg.to_frame(base))
            }
            _ => None,
        }
    }

    /// A frame received from the bus at `now`. Any frame is accepted; what is not a reply
    /// on the board's ids is counted.
    pub fn handle_frame(&mut self, now: SimTime, frame: &CanFrame) {
        let base = self.config.base_id;
        match netcanoem::Response::from_frame(base, frame) {
            Ok(None) => self.counters.foreign_frames += 1,
            Err(_) => {
                self.counters.frames_rx += 1;
                if matches!(netcanoem::Request::from_frame(base, frame), Ok(Some(_))) {
                    self.counters.echoed_requests += 1;
                } else {
                    self.counters.bad_frames += 1;
                }
            }
            Ok(Some(r)) => {
                self.counters.frames_rx += 1;
                self.on_response(now, r);
            }
        }
    }

    fn past(&self, step: FtStartupStep) -> bool {
        match self.state {
            FtClientState::Starting(s) => step_index(s) >= step_index(step),
            FtClientState::Failed => false,
            _ => true,
        }
    }

    fn fail(&mut self, e: FtClientError) {
        self.state = FtClientState::Failed;
        self.error = Some(e);
        self.sent_at = None;
    }

    fn advance(&mut self) {
        self.counters.replies += 1;
        self.attempts = 0;
        self.sent_at = None;
        self.parts = 0;
        let FtClientState::Starting(step) = self.state else {
            return;
        };
        self.state = match step {
            FtStartupStep::CalibrationRow { row } if row < 5 => {
                FtClientState::Starting(FtStartupStep::CalibrationRow { row: row + 1 })
            }
            FtStartupStep::CalibrationRow { .. } => {
                FtClientState::Starting(FtStartupStep::CountsPerUnit)
            }
            FtStartupStep::CountsPerUnit => FtClientState::Starting(FtStartupStep::UnitCodes),
            FtStartupStep::UnitCodes => FtClientState::Starting(FtStartupStep::FirmwareVersion),
            FtStartupStep::FirmwareVersion => FtClientState::Starting(FtStartupStep::SerialNumber),
            _ => self.measurements.started(self.config.tare_at_start),
        };
    }

    fn awaiting(&self, step: FtStartupStep) -> bool {
        self.state == FtClientState::Starting(step) && self.sent_at.is_some()
    }

    fn on_response(&mut self, now: SimTime, r: netcanoem::Response) {
        let running = matches!(self.state, FtClientState::Taring | FtClientState::Running);
        match r {
            netcanoem::Response::SgA {
                status,
                even_gauges,
            } if running => {
                if self.pending_a.replace((status, even_gauges)).is_some() {
                    self.counters.unpaired += 1;
                }
            }
            netcanoem::Response::SgB { odd_gauges: o } if running => match self.pending_a.take() {
                None => self.counters.unpaired += 1,
                Some((status, e)) => {
                    self.counters.replies += 1;
                    self.on_reading(now, status, [e[0], o[0], e[1], o[1], e[2], o[2]]);
                }
            },
            netcanoem::Response::MatrixPart { part, coefficients } => {
                let FtClientState::Starting(FtStartupStep::CalibrationRow { row }) = self.state
                else {
                    self.counters.unexpected_replies += 1;
                    return;
                };
                // A part already received in this attempt is a duplicate: keep the first.
                if self.sent_at.is_none() || part > 2 || self.parts & (1 << part) != 0 {
                    self.counters.unexpected_replies += 1;
                    return;
                }
                let p = usize::from(part);
                self.calibration.matrix[usize::from(row)][2 * p..2 * p + 2]
                    .copy_from_slice(&coefficients);
                self.parts |= 1 << part;
                if self.parts == 0b111 {
                    self.advance();
                }
            }
            netcanoem::Response::CountsPerUnit {
                counts_per_force,
                counts_per_torque,
            } if self.awaiting(FtStartupStep::CountsPerUnit) => {
                self.calibration.counts_per_force = counts_per_force;
                self.calibration.counts_per_torque = counts_per_torque;
                match self.check_calibration() {
                    Ok(m) => {
                        self.gauge_to_wrench = m;
                        self.advance();
                    }
                    Err(e) => {
                        self.counters.replies += 1;
                        self.fail(e);
                    }
                }
            }
            netcanoem::Response::UnitCodes { force, torque }
                if self.awaiting(FtStartupStep::UnitCodes) =>
            {
                self.identity.force_unit_code = force;
                self.identity.torque_unit_code = torque;
                self.advance();
            }
            netcanoem::Response::FirmwareVersion {
                major,
                minor,
                build,
            } if self.awaiting(FtStartupStep::FirmwareVersion) => {
                self.identity.firmware_version = (major, minor, build);
                self.advance();
            }
            netcanoem::Response::SerialNumber(s) if self.awaiting(FtStartupStep::SerialNumber) => {
                self.identity.serial_number = s;
                self.advance();
            }
            _ => self.counters.unexpected_replies += 1,
        }
    }

    /// Checks the calibration read from the board; returns the matrix mapping gauges to
    /// `[N; N m]`.
    fn check_calibration(&self) -> Result<Matrix6<f64>, FtClientError> {
        let c = &self.calibration;
        if c.counts_per_force == 0 || c.counts_per_torque == 0 {
            return Err(FtClientError::ZeroCountsPerUnit {
                counts_per_force: c.counts_per_force,
                counts_per_torque: c.counts_per_torque,
            });
        }
        for (r, row) in c.matrix.iter().enumerate() {
            for (col, &v) in row.iter().enumerate() {
                if !v.is_finite() || v.abs() > 1e9 {
                    return Err(FtClientError::CalibrationOutOfRange {
                        row: r as u8,
                        column: col as u8,
                        value: v,
                    });
                }
            }
        }
        match c.validate() {
            Ok(_) => {}
            Err(sensor::ConfigError::CalibrationNotInvertible { ratio }) => {
                return Err(FtClientError::CalibrationNotInvertible { ratio });
            }
            // Entries and counts were checked above; anything else is a singular case too.
            Err(_) => return Err(FtClientError::CalibrationNotInvertible { ratio: 0.0 }),
        }
        let cpf = f64::from(c.counts_per_force);
        let cpt = f64::from(c.counts_per_torque);
        let m = c.matrix_f64();
        Ok(Matrix6::from_fn(|r, col| {
            m[(r, col)] / if r < 3 { cpf } else { cpt }
        }))
    }

    fn on_reading(&mut self, now: SimTime, status: u16, gauges: [i16; 6]) {
        self.sg_sent_at.pop();
        self.counters.samples += 1;
        if status & netcanoem::StatusWord::WATCHDOG_RESET != 0 {
            self.counters.watchdog_resets += 1;
        }
        let error = status & netcanoem::StatusWord::ANY_ERROR != 0;
        if error {
            self.counters.status_errors += 1;
        }
        let sg = Vector6::from_fn(|i, _| f64::from(gauges[i]));
        let raw = self.gauge_to_wrench * sg;
        if self.measurements.offer(now, &raw, status, !error) {
            self.counters.tares += 1;
            self.state = FtClientState::Running;
        }
    }

    /// True while a tare is averaging.
    pub fn tare_in_progress(&self) -> bool {
        self.measurements.tare_in_progress()
    }
}

fn zero_calibration() -> netcanoem::Calibration {
    netcanoem::Calibration {
        matrix: [[0.0; 6]; 6],
        counts_per_force: 0,
        counts_per_torque: 0,
    }
}

fn step_index(s: FtStartupStep) -> u8 {
    match s {
        FtStartupStep::CalibrationRow { row } => row,
        FtStartupStep::CountsPerUnit => 6,
        FtStartupStep::UnitCodes => 7,
        FtStartupStep::FirmwareVersion => 8,
        FtStartupStep::SerialNumber => 9,
        _ => 10,
    }
}

fn step_request(step: FtStartupStep) -> netcanoem::Request {
    match step {
        FtStartupStep::CalibrationRow { row } => netcanoem::Request::ReadMatrix { row },
        FtStartupStep::CountsPerUnit => netcanoem::Request::ReadCountsPerUnit,
        FtStartupStep::UnitCodes => netcanoem::Request::ReadUnitCodes,
        FtStartupStep::FirmwareVersion => netcanoem::Request::ReadFirmwareVersion,
        // Only NETCANOEM steps reach here.
        _ => netcanoem::Request::ReadSerialNumber,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn invalid_configs_are_rejected_naming_the_field() {
        let d = ClientConfig::default;
        let cases: Vec<(ClientConfig, &str)> = vec![
            (
                ClientConfig {
                    base_id: 0x80,
                    ..d()
                },
                "base_id",
            ),
            (
                ClientConfig {
                    request_timeout_ms: 0,
                    ..d()
                },
                "request_timeout_ms",
            ),
            (
                ClientConfig {
                    request_timeout_ms: 10_001,
                    ..d()
                },
                "request_timeout_ms",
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
                    sample_timeout_ms: 0,
                    ..d()
                },
                "sample_timeout_ms",
            ),
            (
                ClientConfig {
                    tare_samples: 100_001,
                    ..d()
                },
                "tare_samples",
            ),
            (
                ClientConfig {
                    stale_timeout_ms: 0,
                    ..d()
                },
                "stale_timeout_ms",
            ),
            (
                ClientConfig {
                    sensor_to_tool: FtToolTransform {
                        rpy_rad: [f64::NAN, 0.0, 0.0],
                        ..Default::default()
                    },
                    ..d()
                },
                "sensor_to_tool.rpy_rad",
            ),
            (
                ClientConfig {
                    sensor_to_tool: FtToolTransform {
                        offset_m: [0.0, 1.5, 0.0],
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
        let parsed: ClientConfig =
            toml::from_str("base_id = 16\n[sensor_to_tool]\noffset_m = [0.0, 0.0, 0.05]").unwrap();
        assert_eq!(parsed.base_id, 16);
        assert!(parsed.validate().is_ok());
        assert!(toml::from_str::<ClientConfig>("base = 16").is_err());
    }
}
