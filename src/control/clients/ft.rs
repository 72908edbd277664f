//! What both force-torque clients share: the measurement they deliver, the sensor-to-tool
//! transform, the tare, the start-up steps, states and errors, the config-bounds helpers, and
//! the step that turns a raw reading into the published measurement. The clients
//! themselves are [`netcanoem`](super::netcanoem) (ATI NETCANOEM on CAN) and
//! [`ft300`](super::ft300) (Robotiq FT 300 on a serial link).

use core::fmt;
use core::time::Duration;

use firmware_sim::ft::netcanoem;
use firmware_sim::util::spatial::Wrench;
use firmware_sim::util::time::SimTime;
use nalgebra::{Matrix3, Rotation3, Vector3, Vector6};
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

/// The error for config field `field` = `value` outside `bounds`.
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

/// `Ok` when `lo <= value <= hi`, else the error for config field `field`.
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

/// `v` milliseconds.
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
struct ToolMap {
    rot: Matrix3<f64>,
    offset: Vector3<f64>,
}

impl ToolMap {
    fn new(t: &FtToolTransform) -> Self {
        let [r, p, y] = t.rpy_rad;
        ToolMap {
            rot: *Rotation3::from_euler_angles(r, p, y).matrix(),
            offset: Vector3::from(t.offset_m),
        }
    }

    fn apply(&self, w: &Vector6<f64>) -> Wrench {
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
struct Tare {
    target: u32,
    count: u32,
    sum: Vector6<f64>,
    bias: Vector6<f64>,
    active: bool,
    established: bool,
}

impl Tare {
    /// `established` is false until the first tare completes when one runs at start.
    fn new(target: u32, at_start: bool) -> Self {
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
    fn begin(&mut self) -> bool {
        if self.target == 0 {
            return false;
        }
        self.active = true;
        self.count = 0;
        self.sum = Vector6::zeros();
        true
    }

    fn active(&self) -> bool {
        self.active
    }

    fn established(&self) -> bool {
        self.established
    }

    fn bias(&self) -> &Vector6<f64> {
        &self.bias
    }

    /// Offers one reading; `usable` false (error bit, non-finite) skips it. True when this
    /// reading completed the tare.
    fn offer(&mut self, raw: &Vector6<f64>, usable: bool) -> bool {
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

/// What both clients do with a raw reading: offer it to the tare and, once a bias exists,
/// take the bias off, move the reading to the tool frame and keep it as the latest
/// measurement.
#[derive(Debug, Clone)]
pub(crate) struct Measurements {
    tool: ToolMap,
    tare: Tare,
    latest: Option<FtMeasurement>,
    seq: u64,
}

impl Measurements {
    /// No measurement yet; a tare of `tare_samples` readings (0: no taring) is due before
    /// the first one when `tare_at_start`.
    pub(crate) fn new(
        sensor_to_tool: &FtToolTransform,
        tare_samples: u32,
        tare_at_start: bool,
    ) -> Self {
        Measurements {
            tool: ToolMap::new(sensor_to_tool),
            tare: Tare::new(tare_samples, tare_at_start),
            latest: None,
            seq: 0,
        }
    }

    /// Takes one raw reading (sensor frame) received at `now`; `usable` false keeps it out
    /// of a tare. True when it completed a tare.
    pub(crate) fn offer(
        &mut self,
        now: SimTime,
        raw: &Vector6<f64>,
        status_word: u16,
        usable: bool,
    ) -> bool {
        let tared = self.tare.offer(raw, usable);
        if self.tare.established() {
            self.seq += 1;
            self.latest = Some(FtMeasurement {
                wrench_tool: self.tool.apply(&(raw - self.tare.bias())),
                raw: Wrench::from_vector(raw),
                status_word,
                rx_time: now,
                seq: self.seq,
            });
        }
        tared
    }

    /// The latest measurement.
    pub(crate) fn latest(&self) -> Option<&FtMeasurement> {
        self.latest.as_ref()
    }

    /// Time since the latest measurement was received; `None` when there is none.
    pub(crate) fn age(&self, now: SimTime) -> Option<Duration> {
        self.latest.map(|m| now.saturating_since(m.rx_time))
    }

    /// The current tare bias (sensor frame, N and N m); zero before the first tare.
    pub(crate) fn tare_bias(&self) -> Wrench {
        Wrench::from_vector(self.tare.bias())
    }

    /// True while a tare is averaging.
    pub(crate) fn tare_in_progress(&self) -> bool {
        self.tare.active()
    }

    /// Starts a tare for a client in `state`, which goes to [`FtClientState::Taring`]; only a
    /// running (or taring) client with taring on can.
    pub(crate) fn begin_tare(&mut self, state: &mut FtClientState) -> Result<(), FtClientError> {
        match *state {
            FtClientState::Running | FtClientState::Taring => {
                if !self.tare.begin() {
                    return Err(FtClientError::TareDisabled);
                }
                *state = FtClientState::Taring;
                Ok(())
            }
            state => Err(FtClientError::NotReady { state }),
        }
    }

    /// The state a client enters once started up: taring when `tare_at_start` and taring is
    /// on (the tare begins), running otherwise.
    pub(crate) fn started(&mut self, tare_at_start: bool) -> FtClientState {
        if tare_at_start && self.tare.begin() {
            FtClientState::Taring
        } else {
            FtClientState::Running
        }
    }
}

/// The accessors both F/T clients have over their `config`, `state` and `error` fields:
/// `config()`, `state()` and `error()` (documented by `$error_doc`).
macro_rules! client_accessors {
    ($config:ty, $error_doc:literal) => {
        /// The configuration.
        pub fn config(&self) -> &$config {
            &self.config
        }

        /// Where the client stands.
        pub fn state(&self) -> FtClientState {
            self.state
        }

        #[doc = $error_doc]
        pub fn error(&self) -> Option<&FtClientError> {
            self.error.as_ref()
        }
    };
}
pub(crate) use client_accessors;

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
