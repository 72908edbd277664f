//! Bench-side force-torque clients: what both sensor clients share (the measurement, the
//! sensor-to-tool transform, the tare, the states and errors) and the client of the ATI
//! NETCANOEM board on CAN.
//!
//! # The NETCANOEM client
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
//! ## Lifecycle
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

use core::fmt;
use core::time::Duration;

use firmware_sim::ft::netcanoem;
use firmware_sim::ft::sensor;
use firmware_sim::util::frame::CanFrame;
use firmware_sim::util::ring::Ring;
use firmware_sim::util::spatial::Wrench;
use firmware_sim::util::time::SimTime;
use nalgebra::{Matrix3, Matrix6, Rotation3, Vector3, Vector6};
use serde::{Deserialize, Serialize};

/// One force-torque measurement, as both sensor clients deliver it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FtMeasurement {
    /// Wrench exerted by the environment on the tool, in the tool frame, moments about the
    /// tool origin, tared (N, N m).
    pub wrench_tool: Wrench,
    /// The sensor's reading before tare and before the tool transform: sensor frame,
    /// moments about the sensor origin (N, N m).
    pub raw: Wrench,
    /// The NETCANOEM status word of the reading (bit 15 = error; see
    /// [`StatusNames`]); always 0 for the FT 300, which has none.
    pub status_word: u16,
    /// When the reading's last byte or frame was received.
    pub rx_time: SimTime,
    /// 1 for the first measurement, incremented for each one after it.
    pub seq: u64,
}

impl FtMeasurement {
    /// True when the status word's error bit (bit 15) is set.
    pub fn has_status_error(&self) -> bool {
        self.status_word & netcanoem::StatusWord::ANY_ERROR != 0
    }

    /// The error the status word reports, if its error bit is set.
    pub fn status_error(&self) -> Option<FtClientError> {
        self.has_status_error()
            .then_some(FtClientError::SensorStatus {
                word: self.status_word,
            })
    }
}

/// Formats the names of the bits set in a NETCANOEM status word, e.g. `"range exceeded,
/// any error"`.
///
/// Bit meanings follow the Toyota Research Institute driver's numbering; bits 9 and 10 are
/// the emulation's saturation flags and bit 13 has no known meaning.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StatusNames(pub u16);

impl StatusNames {
    const NAMES: [&'static str; 16] = [
        "watchdog reset",
        "DAC/ADC reading too high",
        "DAC/ADC reading too low",
        "artificial ground out of range",
        "supply too high",
        "supply too low",
        "bad active calibration",
        "EEPROM failure",
        "invalid configuration",
        "gauge saturated",
        "range exceeded",
        "temperature too high",
        "temperature too low",
        "bit 13",
        "CAN bus error",
        "any error",
    ];

    /// The name of status bit `bit` (0..=15), `None` beyond.
    pub fn bit_name(bit: u32) -> Option<&'static str> {
        Self::NAMES.get(bit as usize).copied()
    }
}

impl fmt::Display for StatusNames {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut first = true;
        for (bit, name) in Self::NAMES.iter().enumerate() {
            if self.0 & (1 << bit) != 0 {
                if !first {
                    f.write_str(", ")?;
                }
                f.write_str(name)?;
                first = false;
            }
        }
        if first {
            f.write_str("no bits set")?;
        }
        Ok(())
    }
}

/// A start-up step of a force-torque client, named in timeouts and errors.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FtStartupStep {
    /// NETCANOEM READ_MATRIX of one row (0 = Fx .. 5 = Tz).
    CalibrationRow {
        /// The row.
        row: u8,
    },
    /// NETCANOEM READ_COUNTS_PER_UNIT.
    CountsPerUnit,
    /// NETCANOEM READ_UNIT_CODES.
    UnitCodes,
    /// Read the firmware version (NETCANOEM READ_FIRMWARE_VERSION; FT 300 FC03 of
    /// registers 500..=502).
    FirmwareVersion,
    /// Read the serial number (NETCANOEM READ_SERIAL_NUMBER; FT 300 FC03 of registers
    /// 510..=513).
    SerialNumber,
    /// FT 300: send the 0xFF jam and wait for the line to fall silent.
    StopStream,
    /// FT 300: FC03 of register 500, accepted when its high byte is `'F'`.
    Probe,
    /// FT 300: FC16 of 0x0200 to register 410, accepted on the exact echo or on a valid
    /// stream frame.
    StartStream,
}

impl fmt::Display for FtStartupStep {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FtStartupStep::CalibrationRow { row } => write!(f, "READ_MATRIX row {row}"),
            FtStartupStep::CountsPerUnit => f.write_str("READ_COUNTS_PER_UNIT"),
            FtStartupStep::UnitCodes => f.write_str("READ_UNIT_CODES"),
            FtStartupStep::FirmwareVersion => f.write_str("read firmware version"),
            FtStartupStep::SerialNumber => f.write_str("read serial number"),
            FtStartupStep::StopStream => f.write_str("stop stream (0xFF jam, wait for silence)"),
            FtStartupStep::Probe => f.write_str("probe (FC03 of register 500)"),
            FtStartupStep::StartStream => {
                f.write_str("start stream (FC16 of 0x0200 to register 410)")
            }
        }
    }
}

/// Where a force-torque client stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FtClientState {
    /// Identifying the sensor; the step in progress.
    Starting(FtStartupStep),
    /// Averaging readings for the tare (measurements flow only if a bias already exists).
    Taring,
    /// Delivering measurements.
    Running,
    /// Stopped by the host (FT 300 after `begin_stop`).
    Stopped,
    /// Start-up failed; see the client's `error()`. `restart` starts over.
    Failed,
}

/// Why a force-torque client failed or refused a call.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum FtClientError {
    /// A configuration field is out of its documented bounds.
    #[error(
        "F/T client config field `{field}` = {value} is out of bounds: expected {bounds}; fix the value or remove the field to use the default"
    )]
    InvalidConfig {
        /// Dotted name of the field.
        field: &'static str,
        /// The offending value, formatted.
        value: String,
        /// The accepted range, in words.
        bounds: &'static str,
    },
    /// A start-up request went unanswered through all its retries.
    #[error(
        "F/T sensor did not answer start-up step `{step}` after {attempts} attempts: check power, wiring, bit rate and the base id or port"
    )]
    StartupTimeout {
        /// The step that timed out.
        step: FtStartupStep,
        /// Requests sent for it.
        attempts: u32,
    },
    /// The calibration matrix read from the board cannot be inverted.
    #[error(
        "NETCANOEM calibration matrix read from the board is singular or badly conditioned (smallest/largest singular value {ratio:e}, need > 1e-6): select a populated calibration slot or recalibrate"
    )]
    CalibrationNotInvertible {
        /// Ratio of the smallest to the largest singular value.
        ratio: f64,
    },
    /// A calibration coefficient read from the board is not finite or absurdly large.
    #[error(
        "NETCANOEM calibration row {row} column {column} = {value} is not finite or exceeds 1e9 in magnitude: the board's calibration is corrupt"
    )]
    CalibrationOutOfRange {
        /// Row 0..=5.
        row: u8,
        /// Column 0..=5.
        column: u8,
        /// The coefficient.
        value: f32,
    },
    /// The board reported zero counts per unit, so no reading converts to a wrench.
    #[error(
        "NETCANOEM reports zero counts per unit (force {counts_per_force}, torque {counts_per_torque}): the calibration slot is empty or corrupt"
    )]
    ZeroCountsPerUnit {
        /// Counts per force unit read.
        counts_per_force: u32,
        /// Counts per torque unit read.
        counts_per_torque: u32,
    },
    /// A reading's status word has its error bit set.
    #[error(
        "NETCANOEM status word {word:#06x} reports an error ({names}); stop the run and inspect the sensor",
        names = StatusNames(*.word)
    )]
    SensorStatus {
        /// The status word.
        word: u16,
    },
    /// The device answered the FT 300 probe with something that is not an FT 300.
    #[error(
        "device answered register 500 with {register_500:#06x}, not an FT 300 firmware string starting with 'F': check that the port is the FT 300's"
    )]
    NotFt300 {
        /// The register value received.
        register_500: u16,
    },
    /// The FT 300 answered a start-up request with a Modbus exception through all retries.
    #[error(
        "FT 300 answered start-up step `{step}` with Modbus exception {code:#04x} (1 illegal function, 2 illegal address, 3 illegal value): check the slave id and the sensor's firmware"
    )]
    ModbusException {
        /// The step.
        step: FtStartupStep,
        /// The exception code.
        code: u8,
    },
    /// The FT 300 stream stopped delivering valid frames.
    #[error(
        "FT 300 stream lost: no valid frame for {limit_ms} ms: check the cable and the sensor's power, then restart the client"
    )]
    StreamLost {
        /// The loss limit that was exceeded (ms).
        limit_ms: u32,
    },
    /// The call needs a client that has finished starting up.
    #[error("F/T client is in state {state:?}; wait until it is running")]
    NotReady {
        /// The state the client was in.
        state: FtClientState,
    },
    /// A tare was asked of a client configured with `tare_samples = 0`.
    #[error("tare requested but `tare_samples` is 0: set it to the number of samples to average")]
    TareDisabled,
}

pub(crate) fn invalid(
    field: &'static str,
    value: impl fmt::Debug,
    bounds: &'static str,
) -> FtClientError {
    FtClientError::InvalidConfig {
        field,
        value: format!("{value:?}"),
        bounds,
    }
}

pub(crate) fn check_u32(
    field: &'static str,
    value: u32,
    lo: u32,
    hi: u32,
    bounds: &'static str,
) -> Result<(), FtClientError> {
    if (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(invalid(field, value, bounds))
    }
}

pub(crate) fn ms(v: u32) -> Duration {
    Duration::from_millis(u64::from(v))
}

/// The fixed pose of the sensor in the tool frame, used to move the sensor's wrench to the
/// tool frame. The identity (the default) is right when the sensor frame is the tool frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FtToolTransform {
    /// Orientation of the sensor frame in the tool frame as roll, pitch, yaw (rad), applied
    /// as `R = Rz(yaw) Ry(pitch) Rx(roll)` (the URDF convention). Default `[0, 0, 0]`.
    /// Bounds: each finite, `-2 pi..=2 pi`.
    pub rpy_rad: [f64; 3],
    /// Position of the sensor origin in the tool frame (m). Default `[0, 0, 0]`. Bounds:
    /// each finite, `-1..=1`.
    pub offset_m: [f64; 3],
}

impl Default for FtToolTransform {
    fn default() -> Self {
        FtToolTransform {
            rpy_rad: [0.0; 3],
            offset_m: [0.0; 3],
        }
    }
}

impl FtToolTransform {
    /// Checks the documented bounds.
    pub fn validate(&self) -> Result<(), FtClientError> {
        let tau = core::f64::consts::TAU;
        if self.rpy_rad.iter().any(|a| !a.is_finite() || a.abs() > tau) {
            return Err(invalid(
                "sensor_to_tool.rpy_rad",
                self.rpy_rad,
                "each finite, -2 pi..=2 pi rad",
            ));
        }
        if self
            .offset_m
            .iter()
            .any(|x| !x.is_finite() || x.abs() > 1.0)
        {
            return Err(invalid(
                "sensor_to_tool.offset_m",
                self.offset_m,
                "each finite, -1..=1 m",
            ));
        }
        Ok(())
    }

    /// Moves a wrench from the sensor frame to the tool frame (the wrench adjoint):
    /// `f_tool = R f`, `m_tool = R m + p x (R f)`, where `R` is the sensor's orientation and
    /// `p` its origin in the tool frame (the moment about the tool origin picks up the
    /// lever arm from the tool origin to the sensor origin).
    pub fn wrench_to_tool(&self, wrench_sensor: &Wrench) -> Wrench {
        ToolMap::new(self).apply(&wrench_sensor.to_vector())
    }
}

/// The precomputed sensor-to-tool map.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ToolMap {
    rot: Matrix3<f64>,
    offset: Vector3<f64>,
}

impl ToolMap {
    pub(crate) fn new(t: &FtToolTransform) -> Self {
        let [r, p, y] = t.rpy_rad;
        ToolMap {
            rot: *Rotation3::from_euler_angles(r, p, y).matrix(),
            offset: Vector3::from(t.offset_m),
        }
    }

    pub(crate) fn apply(&self, w: &Vector6<f64>) -> Wrench {
        let f = self.rot * Vector3::new(w[0], w[1], w[2]);
        let m = self.rot * Vector3::new(w[3], w[4], w[5]) + self.offset.cross(&f);
        Wrench {
            force_n: f,
            torque_nm: m,
        }
    }
}

/// The tare: the mean of a number of raw readings, in the sensor frame.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Tare {
    target: u32,
    count: u32,
    sum: Vector6<f64>,
    bias: Vector6<f64>,
    active: bool,
    established: bool,
}

impl Tare {
    /// `established` is false until the first tare completes when one runs at start.
    pub(crate) fn new(target: u32, at_start: bool) -> Self {
        Tare {
            target,
            count: 0,
            sum: Vector6::zeros(),
            bias: Vector6::zeros(),
            active: false,
            established: !(at_start && target > 0),
        }
    }

    /// Starts averaging; false when taring is disabled.
    pub(crate) fn begin(&mut self) -> bool {
        if self.target == 0 {
            return false;
        }
        self.active = true;
        self.count = 0;
        self.sum = Vector6::zeros();
        true
    }

    pub(crate) fn active(&self) -> bool {
        self.active
    }

    pub(crate) fn established(&self) -> bool {
        self.established
    }

    pub(crate) fn bias(&self) -> &Vector6<f64> {
        &self.bias
    }

    /// Offers one reading; `usable` false (error bit, non-finite) skips it. True when this
    /// reading completed the tare.
    pub(crate) fn offer(&mut self, raw: &Vector6<f64>, usable: bool) -> bool {
        if !self.active || !usable || !raw.iter().all(|x| x.is_finite()) {
            return false;
        }
        self.sum += raw;
        self.count += 1;
        if self.count >= self.target {
            self.bias = self.sum / f64::from(self.count);
            self.active = false;
            self.established = true;
            return true;
        }
        false
    }
}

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
    tool: ToolMap,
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
    tare: Tare,
    latest: Option<FtMeasurement>,
    seq: u64,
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
            tool: ToolMap::new(&config.sensor_to_tool),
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
            tare: Tare::new(config.tare_samples, config.tare_at_start),
            latest: None,
            seq: 0,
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

    /// The configuration.
    pub fn config(&self) -> &ClientConfig {
        &self.config
    }

    /// Where the client stands.
    pub fn state(&self) -> FtClientState {
        self.state
    }

    /// Why start-up failed (state [`FtClientState::Failed`]).
    pub fn error(&self) -> Option<&FtClientError> {
        self.error.as_ref()
    }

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
        Wrench::from_vector(self.tare.bias())
    }

    /// The latest measurement; `None` before the first tare completes (or before the first
    /// reading when taring at start is off).
    pub fn latest(&self) -> Option<&FtMeasurement> {
        self.latest.as_ref()
    }

    /// Time since the latest measurement was received; `None` when there is none.
    pub fn age(&self, now: SimTime) -> Option<Duration> {
        self.latest.map(|m| now.saturating_since(m.rx_time))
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
        match self.state {
            FtClientState::Running | FtClientState::Taring => {
                if !self.tare.begin() {
                    return Err(FtClientError::TareDisabled);
                }
                self.state = FtClientState::Taring;
                Ok(())
            }
            state => Err(FtClientError::NotReady { state }),
        }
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
            _ => {
                if self.config.tare_at_start && self.tare.begin() {
                    FtClientState::Taring
                } else {
                    FtClientState::Running
                }
            }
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
        if self.tare.offer(&raw, !error) {
            self.counters.tares += 1;
            self.state = FtClientState::Running;
        }
        if !self.tare.established() {
            return;
        }
        self.seq += 1;
        self.latest = Some(FtMeasurement {
            wrench_tool: self.tool.apply(&(raw - self.tare.bias())),
            raw: Wrench::from_vector(&raw),
            status_word: status,
            rx_time: now,
            seq: self.seq,
        });
    }

    /// True while a tare is averaging.
    pub fn tare_in_progress(&self) -> bool {
        self.tare.active()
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
    fn tool_transform_rotates_force_and_transfers_moment() {
        // Sensor turned 90 degrees about z and 0.1 m ahead of the tool origin along z.
        let t = FtToolTransform {
            rpy_rad: [0.0, 0.0, core::f64::consts::FRAC_PI_2],
            offset_m: [0.0, 0.0, 0.1],
        };
        let w = Wrench {
            force_n: Vector3::new(10.0, 0.0, 0.0),
            torque_nm: Vector3::new(0.0, 0.0, 0.5),
        };
        let out = t.wrench_to_tool(&w);
        assert!((out.force_n - Vector3::new(0.0, 10.0, 0.0)).norm() < 1e-12);
        // m = R m + p x f = (0, 0, 0.5) + (0, 0, 0.1) x (0, 10, 0) = (-1, 0, 0.5).
        assert!((out.torque_nm - Vector3::new(-1.0, 0.0, 0.5)).norm() < 1e-12);
        assert_eq!(FtToolTransform::default().wrench_to_tool(&w), w);
    }

    #[test]
    fn status_names_list_the_set_bits() {
        let s =
            StatusNames(netcanoem::StatusWord::RANGE_EXCEEDED | netcanoem::StatusWord::ANY_ERROR);
        assert_eq!(s.to_string(), "range exceeded, any error");
        assert_eq!(StatusNames(0).to_string(), "no bits set");
        let e = FtClientError::SensorStatus { word: 0x8040 };
        assert!(
            e.to_string().contains("bad active calibration, any error"),
            "{e}"
        );
    }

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

    #[test]
    fn tare_averages_only_usable_readings() {
        let mut t = Tare::new(2, true);
        assert!(!t.established());
        assert!(t.begin());
        let a = Vector6::repeat(1.0);
        assert!(!t.offer(&a, true));
        assert!(!t.offer(&Vector6::repeat(100.0), false));
        assert!(!t.offer(&Vector6::repeat(f64::NAN), true));
        assert!(t.offer(&Vector6::repeat(3.0), true));
        assert_eq!(*t.bias(), Vector6::repeat(2.0));
        assert!(t.established() && !t.active());
        assert!(!Tare::new(0, true).begin());
        assert!(Tare::new(0, true).established());
    }
}
