//! The board's firmware: configuration, status and the CAN [`Device`].

use nalgebra::Matrix6;

use super::proto::gauge_count;
use super::{
    Calibration, DEFAULT_BASE_ID, Error, MAX_BASE_ID, Request, Response, SgReading, StatusWord,
};
use crate::ft::sensor;
use crate::ft::sensor::SampleClock;
use crate::util::ring::Ring;
use crate::{CanFrame, Device, Rng, SimTime, Wrench};

/// Configuration of the emulated NETCANOEM board.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Base id at power-up. Default 0x20 (ids 0x200..=0x20F). Bounds: `0..=0x7F`.
    pub base_id: u8,
    /// Serial number. Default `"FT012345"`. Bounds: exactly 8 printable ASCII characters.
    pub serial_number: String,
    /// Firmware major version. Default 2. Any value.
    pub firmware_major: u8,
    /// Firmware minor version. Default 1. Any value.
    pub firmware_minor: u8,
    /// Firmware build number. Default 300. Any value.
    pub firmware_build: u16,
    /// Force unit code of READ_UNIT_CODES. Default 2 (newton in ATI's 1-based list 1 lbf,
    /// 2 N, 3 klbf, 4 kN, 5 kgf, 6 gf; whether the board counts from 0 or 1 is not
    /// documented publicly). Bounds: `0..=6`.
    pub force_unit_code: u8,
    /// Torque unit code. Default 3 (newton-metre in the 1-based list 1 lbf-in, 2 lbf-ft,
    /// 3 N m, 4 N mm, 5 kgf cm, 6 kN m). Bounds: `0..=6`.
    pub torque_unit_code: u8,
    /// The calibration in slot 0 (the other 15 slots are empty).
    pub calibration: Calibration,
    /// Time after a RESET during which the board ignores frames while it reboots (ms).
    /// Default 10. Bounds: `0..=5000`.
    pub reset_time_ms: u32,
    /// The sensor imperfections and the internal sample rate (default 1 kHz).
    pub sensor: sensor::Config,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            base_id: DEFAULT_BASE_ID,
            serial_number: "FT012345".into(),
            firmware_major: 2,
            firmware_minor: 1,
            firmware_build: 300,
            force_unit_code: 2,
            torque_unit_code: 3,
            calibration: Calibration::default(),
            reset_time_ms: 10,
            sensor: sensor::Config::default(),
        }
    }
}

impl Config {
    /// Checks every field against its documented bounds.
    pub fn validate(&self) -> Result<(), sensor::ConfigError> {
        self.checked().map(|_| ())
    }

    fn checked(&self) -> Result<([u8; 8], Matrix6<f64>), sensor::ConfigError> {
        if self.base_id > MAX_BASE_ID {
            return Err(sensor::ConfigError::out_of_bounds(
                "base_id",
                self.base_id,
                "0..=0x7F",
            ));
        }
        let s = self.serial_number.as_bytes();
        if s.len() != 8 || !s.iter().all(|c| (0x20..=0x7E).contains(c)) {
            return Err(sensor::ConfigError::out_of_bounds(
                "serial_number",
                &self.serial_number,
                "exactly 8 printable ASCII characters",
            ));
        }
        if self.force_unit_code > 6 {
            return Err(sensor::ConfigError::out_of_bounds(
                "force_unit_code",
                self.force_unit_code,
                "0..=6",
            ));
        }
        if self.torque_unit_code > 6 {
            return Err(sensor::ConfigError::out_of_bounds(
                "torque_unit_code",
                self.torque_unit_code,
                "0..=6",
            ));
        }
        if self.reset_time_ms > 5000 {
            return Err(sensor::ConfigError::out_of_bounds(
                "reset_time_ms",
                self.reset_time_ms,
                "0..=5000 ms",
            ));
        }
        self.sensor.validate()?;
        let inv = self.calibration.validate()?;
        let mut serial = [0u8; 8];
        serial.copy_from_slice(s);
        Ok((serial, inv))
    }
}

/// Counters of the emulated board, readable by the host at any time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Status {
    /// Frames on the board's ids with a DLC that does not fit the opcode.
    pub wrong_dlc: u64,
    /// Frames on the board's ids whose opcode is not a request.
    pub unknown_opcode: u64,
    /// READ_MATRIX requests for a row outside 0..=5.
    pub row_out_of_range: u64,
    /// Requests with an out-of-range argument (calibration slot, base id, ADC channel).
    pub argument_out_of_range: u64,
    /// Remote (RTR) frames on the board's ids.
    pub remote_frames: u64,
    /// Extended-id frames whose 29-bit value lies in the board's id block.
    pub extended_ids: u64,
    /// Frames on the board's ids that arrived while it was rebooting after a RESET.
    pub dropped_while_resetting: u64,
    /// Replies dropped because the transmit queue was full.
    pub tx_overflows: u64,
    /// Valid requests handled (RESET included).
    pub requests_served: u64,
    /// RESET requests handled.
    pub resets: u64,
    /// Sensor samples taken.
    pub samples: u64,
    /// Samples skipped because time jumped far ahead between calls.
    pub skipped_samples: u64,
    /// Samples in which at least one gauge clipped at the int16 rail.
    pub gauge_saturations: u64,
    /// Samples in which the load exceeded the sensing range.
    pub range_exceedances: u64,
}

impl Status {
    /// Total invalid frames on the board's ids (every kind above `dropped_while_resetting`).
    pub fn invalid_frames(&self) -> u64 {
        self.wrong_dlc
            + self.unknown_opcode
            + self.row_out_of_range
            + self.argument_out_of_range
            + self.remote_frames
            + self.extended_ids
    }
}

/// Capacity of the board's transmit queue, in frames.
const TX_CAPACITY: usize = 16;

/// The emulated NETCANOEM board: a [`Device`] on the CAN bus.
///
/// Feed it the true wrench with [`NetCanOem::set_load`]. At its sample rate it samples the
/// [`sensor::Model`], turns the measured wrench into gauge readings through the inverse of
/// its calibration matrix, rounds them to int16 and clips them at the rails. A READ_SG
/// request is answered with the latest sample: samples due up to the request's `now` are
/// taken first. Replies go into a 16-frame queue drained by [`Device::poll_transmit`]; a
/// reply that does not fit is dropped whole and counted.
#[derive(Debug, Clone)]
pub struct NetCanOem {
    config: Config,
    serial: [u8; 8],
    cal_inverse: Matrix6<f64>,
    base_id: u8,
    pending_base_id: u8,
    baud_divisor: u8,
    active_calibration: u8,
    model: sensor::Model,
    clock: SampleClock,
    load: Wrench,
    latest_sample: sensor::Sample,
    gauges: [i16; 6],
    gauge_saturated: bool,
    watchdog_reset: bool,
    can_error: bool,
    rebooting_until: Option<SimTime>,
    tx: Ring<CanFrame, TX_CAPACITY>,
    status: Status,
}

impl NetCanOem {
    /// A board configured by `config`, drawing noise from `rng`. Fails when the config is
    /// out of bounds.
    pub fn new(config: &Config, rng: Rng) -> Result<Self, sensor::ConfigError> {
        let (serial, cal_inverse) = config.checked()?;
        let model = sensor::Model::new(&config.sensor, rng)?;
        let clock = SampleClock::new(model.sample_period_ns());
        Ok(NetCanOem {
            config: config.clone(),
            serial,
            cal_inverse,
            base_id: config.base_id,
            pending_base_id: config.base_id,
            baud_divisor: 0,
            active_calibration: 0,
            model,
            clock,
            load: Wrench::zero(),
            latest_sample: sensor::Sample::default(),
            gauges: [0; 6],
            gauge_saturated: false,
            watchdog_reset: false,
            can_error: false,
            rebooting_until: None,
            tx: Ring::new(),
            status: Status::default(),
        })
    }

    /// Starts (`Some`) or ends (`None`) an injected transducer fault ([`sensor::ValueFault`]).
    pub fn set_value_fault(&mut self, fault: Option<sensor::ValueFault>) {
        self.model.set_fault(fault);
    }

    /// The injected transducer fault, if any.
    pub fn sensor_fault(&self) -> Option<sensor::ValueFault> {
        self.model.fault()
    }

    /// Sets the true wrench (environment on tool, sensor frame, N and N m) the next samples
    /// measure. Non-finite components are read as zero and flagged (range exceeded).
    pub fn set_load(&mut self, wrench_sensor: &Wrench) {
        self.load = *wrench_sensor;
    }

    /// The counters.
    pub fn status(&self) -> &Status {
        &self.status
    }

    /// The status word the next READ_SG reply would carry.
    pub fn status_word(&self) -> StatusWord {
        let mut w = 0u16;
        if self.watchdog_reset {
            w |= StatusWord::WATCHDOG_RESET;
        }
        if self.active_calibration != 0 {
            w |= StatusWord::BAD_ACTIVE_CALIBRATION;
        }
        if self.gauge_saturated {
            w |= StatusWord::GAUGE_SATURATED;
        }
        if self.latest_sample.any_saturated() {
            w |= StatusWord::RANGE_EXCEEDED;
        }
        if self.can_error {
            w |= StatusWord::CAN_BUS_ERROR;
        }
        if w & 0x7FFE != 0 {
            w |= StatusWord::ANY_ERROR;
        }
        StatusWord(w)
    }

    /// The gauges and status word a READ_SG request would return now.
    pub fn latest_reading(&self) -> SgReading {
        SgReading {
            status: self.status_word().0,
            gauges: self.gauges,
        }
    }

    /// The latest sensor sample before conversion to gauges (for recording ground truth).
    pub fn latest_sample(&self) -> &sensor::Sample {
        &self.latest_sample
    }

    /// The base id in use (changed by SET_BASE_ID only after a RESET).
    pub fn base_id(&self) -> u8 {
        self.base_id
    }

    /// The bit-rate divisor last set by SET_BAUD_RATE (informational; the bus decides).
    pub fn baud_divisor(&self) -> u8 {
        self.baud_divisor
    }

    /// The active calibration slot.
    pub fn active_calibration(&self) -> u8 {
        self.active_calibration
    }

    /// The configuration the board was built from.
    pub fn config(&self) -> &Config {
        &self.config
    }

    fn advance_to(&mut self, now: SimTime) {
        let due = self.clock.due(now);
        self.status.skipped_samples = self.clock.skipped();
        for _ in 0..due {
            self.take_sample();
        }
    }

    fn take_sample(&mut self) {
        let s = self.model.sample(&self.load);
        self.status.samples += 1;
        if s.any_saturated() {
            self.status.range_exceedances += 1;
        }
        let mut counts = s.wrench.to_vector();
        let cpf = f64::from(self.config.calibration.counts_per_force);
        let cpt = f64::from(self.config.calibration.counts_per_torque);
        for i in 0..3 {
            counts[i] *= cpf;
            counts[i + 3] *= cpt;
        }
        let sg = self.cal_inverse * counts;
        let mut clipped = false;
        for (g, &x) in self.gauges.iter_mut().zip(sg.iter()) {
            let (count, clip) = gauge_count(x);
            *g = count;
            clipped |= clip;
        }
        if clipped {
            self.status.gauge_saturations += 1;
        }
        self.gauge_saturated = clipped;
        self.latest_sample = s;
    }

    fn reply(&mut self, frames: &[CanFrame]) {
        if !self.tx.push_all(frames) {
            self.status.tx_overflows += 1;
            self.can_error = true;
        }
    }

    fn count_error(&mut self, e: Error) {
        let s = &mut self.status;
        match e {
            Error::WrongDlc { .. } => s.wrong_dlc += 1,
            Error::UnknownOpcode { .. } => s.unknown_opcode += 1,
            Error::RowOutOfRange { .. } => s.row_out_of_range += 1,
            Error::ArgumentOutOfRange { .. } => s.argument_out_of_range += 1,
            Error::RemoteFrame => s.remote_frames += 1,
            Error::ExtendedId => s.extended_ids += 1,
            // Not produced by request decoding; counted as an unknown opcode to stay total.
            Error::ZeroCountsPerUnit | Error::NotAnSgReply => s.unknown_opcode += 1,
        }
    }

    fn serve(&mut self, now: SimTime, req: Request) {
        self.status.requests_served += 1;
        let base = self.base_id;
        match req {
            Request::ReadSg => {
                let reading = self.latest_reading();
                let frames = reading.to_frames(base);
                let before = self.status.tx_overflows;
                self.reply(&frames);
                if self.status.tx_overflows == before {
                    self.watchdog_reset = false;
                }
            }
            Request::ReadMatrix { row } => {
                let r = if self.active_calibration == 0 {
                    self.config.calibration.matrix[usize::from(row)]
                } else {
                    [0.0; 6]
                };
                let frames: [CanFrame; 3] = core::array::from_fn(|part| {
                    Response::MatrixPart {
                        part: part as u8,
                        coefficients: [r[2 * part], r[2 * part + 1]],
                    }
                    .to_frame(base)
                });
                self.reply(&frames);
            }
            Request::ReadSerialNumber => {
                self.reply(&[Response::SerialNumber(self.serial).to_frame(base)]);
            }
            Request::SetActiveCalibration { index } => {
                self.active_calibration = index;
                self.reply(&[Response::ActiveCalibration { index }.to_frame(base)]);
            }
            Request::ReadCountsPerUnit => {
                let c = &self.config.calibration;
                let f = Response::CountsPerUnit {
                    counts_per_force: c.counts_per_force,
                    counts_per_torque: c.counts_per_torque,
                }
                .to_frame(base);
                self.reply(&[f]);
            }
            Request::ReadUnitCodes => {
                let f = Response::UnitCodes {
                    force: self.config.force_unit_code,
                    torque: self.config.torque_unit_code,
                }
                .to_frame(base);
                self.reply(&[f]);
            }
            Request::ReadAdcVoltage { index } => {
                // Healthy mid-scale readings of a 12-bit ADC, one fixed value per channel.
                const ADC: [u16; 8] = [2048, 2050, 2046, 2049, 2047, 2051, 2045, 2048];
                let value = ADC[usize::from(index & 7)];
                self.reply(&[Response::AdcVoltage { value }.to_frame(base)]);
            }
            Request::Reset => {
                self.status.resets += 1;
                self.tx.clear();
                self.base_id = self.pending_base_id;
                self.active_calibration = 0;
                self.can_error = false;
                self.watchdog_reset = true;
                let boot = core::time::Duration::from_millis(u64::from(self.config.reset_time_ms));
                self.rebooting_until = Some(now + boot);
            }
            Request::SetBaseId { base: new } => {
                self.pending_base_id = new;
                self.reply(&[Response::BaseId { base: new }.to_frame(base)]);
            }
            Request::SetBaudRate { divisor } => {
                self.baud_divisor = divisor;
                self.reply(&[Response::BaudRate { divisor }.to_frame(base)]);
            }
            Request::ReadFirmwareVersion => {
                let f = Response::FirmwareVersion {
                    major: self.config.firmware_major,
                    minor: self.config.firmware_minor,
                    build: self.config.firmware_build,
                }
                .to_frame(base);
                self.reply(&[f]);
            }
        }
    }
}

impl Device for NetCanOem {
    fn handle_frame(&mut self, now: SimTime, frame: &CanFrame) {
        self.advance_to(now);
        let rebooting = matches!(self.rebooting_until, Some(t) if now < t);
        match Request::from_frame(self.base_id, frame) {
            Ok(None) => {}
            _ if rebooting => self.status.dropped_while_resetting += 1,
            Ok(Some(req)) => self.serve(now, req),
            Err(e) => self.count_error(e),
        }
    }

    fn handle_tick(&mut self, now: SimTime) {
        self.advance_to(now);
        if matches!(self.rebooting_until, Some(t) if now >= t) {
            self.rebooting_until = None;
        }
    }

    fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.tx.pop()
    }
}
