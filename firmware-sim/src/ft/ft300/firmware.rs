//! The FT300 firmware: its configuration, status and the byte-stream state machine.

use core::time::Duration;

use nalgebra::Vector3;

use crate::ft::sensor;
use crate::ft::sensor::SampleClock;
use crate::util::ring::Ring;
use crate::{Rng, SimTime, Wrench};

use super::modbus::{check_crc, exception_response, fc03_response, fc16_echo};
use super::stream::{counts_from_wrench, encode_stream_frame};
use super::{
    MODBUS_ILLEGAL_DATA_ADDRESS, MODBUS_ILLEGAL_DATA_VALUE, MODBUS_ILLEGAL_FUNCTION,
    MODBUS_RTU_MAX_FRAME, REG_SELECT_OUTPUT, SLAVE_ID, START_STREAM,
};

/// Configuration of the emulated FT 300.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Modbus slave id. Default 9. Bounds: `1..=247`.
    pub slave_id: u8,
    /// The three characters of the firmware version string (registers 500, 501 high).
    /// Default `"FTS"`. Bounds: exactly 3 printable ASCII characters (Robotiq's driver
    /// rejects a device whose first character is not `'F'`: change it to test that path).
    pub firmware_prefix: String,
    /// Firmware major version (register 501 low byte). Default 3. Any value.
    pub firmware_major: u8,
    /// Firmware minor version (register 502 high byte). Default 0. Any value.
    pub firmware_minor: u8,
    /// Firmware build (register 502 low byte). Default 2. Any value.
    pub firmware_build: u8,
    /// The three characters of the serial number (registers 510, 511 high). Default
    /// `"FTS"`. Bounds: exactly 3 printable ASCII characters.
    pub serial_prefix: String,
    /// The serial number (registers 512 low word, 513 high word). Default 1234. Any value.
    pub serial_number: u32,
    /// Production year (register 514). Default 2016. Any value.
    pub production_year: u16,
    /// Consecutive 0xFF bytes that stop the stream (the real count is not documented;
    /// Robotiq's driver sends 50). Default 10. Bounds: `1..=50`.
    pub jam_min_ff_bytes: u32,
    /// Silence after which a partly received Modbus request is discarded (us); 0 disables.
    /// Default 1823, the Modbus RTU inter-frame gap of 3.5 characters at 19200 8N1. Bounds:
    /// `0..=1_000_000`. Raise it when the host delivers bytes in coarser chunks.
    pub modbus_gap_timeout_us: u32,
    /// Start in stream mode at power-up (the driver copes with either). Default false.
    pub stream_at_boot: bool,
    /// Sensor imperfections; the sample rate is the stream rate. Default: the
    /// [`sensor::Config`] defaults with `sample_rate_hz = 100`. Bounds: `sample_rate_hz` at
    /// most 120 (a 16-byte frame takes 8.33 ms at 19200 bit/s); other fields as documented.
    pub sensor: sensor::Config,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            slave_id: SLAVE_ID,
            firmware_prefix: "FTS".into(),
            firmware_major: 3,
            firmware_minor: 0,
            firmware_build: 2,
            serial_prefix: "FTS".into(),
            serial_number: 1234,
            production_year: 2016,
            jam_min_ff_bytes: 10,
            modbus_gap_timeout_us: 1823,
            stream_at_boot: false,
            sensor: sensor::Config {
                sample_rate_hz: 100.0,
                ..sensor::Config::default()
            },
        }
    }
}

fn ascii3(field: &'static str, s: &str) -> Result<[u8; 3], sensor::ConfigError> {
    let b = s.as_bytes();
    if b.len() == 3 && b.iter().all(|c| (0x20..=0x7E).contains(c)) {
        Ok([b[0], b[1], b[2]])
    } else {
        Err(sensor::ConfigError::out_of_bounds(
            field,
            s,
            "exactly 3 printable ASCII characters",
        ))
    }
}

impl Config {
    /// Checks every field against its documented bounds.
    pub fn validate(&self) -> Result<(), sensor::ConfigError> {
        self.checked().map(|_| ())
    }

    fn checked(&self) -> Result<([u8; 3], [u8; 3]), sensor::ConfigError> {
        if !(1..=247).contains(&self.slave_id) {
            return Err(sensor::ConfigError::out_of_bounds(
                "slave_id",
                self.slave_id,
                "1..=247",
            ));
        }
        let fw = ascii3("firmware_prefix", &self.firmware_prefix)?;
        let sn = ascii3("serial_prefix", &self.serial_prefix)?;
        if !(1..=50).contains(&self.jam_min_ff_bytes) {
            return Err(sensor::ConfigError::out_of_bounds(
                "jam_min_ff_bytes",
                self.jam_min_ff_bytes,
                "1..=50",
            ));
        }
        if self.modbus_gap_timeout_us > 1_000_000 {
            return Err(sensor::ConfigError::out_of_bounds(
                "modbus_gap_timeout_us",
                self.modbus_gap_timeout_us,
                "0..=1000000 us",
            ));
        }
        self.sensor.validate()?;
        if self.sensor.sample_rate_hz > 120.0 {
            return Err(sensor::ConfigError::out_of_bounds(
                "sensor.sample_rate_hz",
                self.sensor.sample_rate_hz,
                "at most 120 Hz for the FT300 stream (set 100)",
            ));
        }
        Ok((fw, sn))
    }
}

/// The FT 300's communication mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Answering Modbus RTU requests.
    Modbus,
    /// Sending stream frames; only a jam is understood.
    Stream,
}

/// Counters of the emulated FT 300, readable by the host at any time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Status {
    /// Modbus requests answered (exceptions included).
    pub requests_served: u64,
    /// Exception replies sent.
    pub exceptions_sent: u64,
    /// Candidate requests whose CRC failed (each also costs one discarded byte).
    pub bad_crc: u64,
    /// CRC-valid requests for another slave id (or broadcast), ignored.
    pub other_slave: u64,
    /// Bytes discarded in Modbus mode that could not start a request.
    pub garbage_bytes: u64,
    /// 0xFF bytes discarded in Modbus mode (the tail of a jam; not an error).
    pub idle_ff_bytes: u64,
    /// Partial requests discarded after the inter-frame silence.
    pub timed_out_partials: u64,
    /// Bytes received in stream mode (only scanned for the jam).
    pub rx_bytes_while_streaming: u64,
    /// Streams started (FC16 0x0200 to register 410).
    pub streams_started: u64,
    /// Jams that stopped a stream.
    pub jams: u64,
    /// Stream frames queued.
    pub stream_frames: u64,
    /// Replies or stream frames dropped because the transmit buffer was full.
    pub tx_overflows: u64,
    /// Sensor samples taken.
    pub samples: u64,
    /// Samples skipped because time jumped far ahead between calls.
    pub skipped_samples: u64,
    /// Samples whose load exceeded the sensing range or the int16 encoding.
    pub saturated_samples: u64,
}

/// Capacity of the transmit buffer in bytes.
pub(super) const TX_CAPACITY: usize = 512;

/// What the parser found at the front of the receive buffer.
enum Parse {
    /// More bytes are needed.
    NeedMore,
    /// Drop this many bytes and look again.
    Skip(usize),
}

/// The emulated Robotiq FT 300: a byte-stream state machine (serial, not CAN).
///
/// Inputs: [`Ft300::handle_rx`] with the bytes the host sent, [`Ft300::handle_tick`] to
/// advance time, [`Ft300::set_load`] for the true wrench. Output: [`Ft300::poll_tx`] copies
/// pending bytes out. Call order per executor tick mirrors [`crate::Device`]: rx, tick,
/// then drain tx. Nothing allocates after construction.
///
/// # Framing of Modbus requests
///
/// Requests are parsed greedily from the function code: functions 1-6 are 8 bytes, 15 and
/// 16 are `9 + byte_count`, so a request is handled as soon as its last byte arrives,
/// however the host chunks its writes. A candidate whose CRC fails, whose address cannot
/// be a slave (> 247) or whose function code is unknown costs one byte and the parser looks
/// again at the next, so it resynchronises after garbage. In addition, when
/// [`Config::modbus_gap_timeout_us`] is non-zero, a partial request is discarded when
/// the next bytes (or a tick) come later than that after its last byte: the Modbus RTU
/// 3.5-character rule, seen at the resolution of the `now` values passed in (bytes of one
/// `handle_rx` call share a timestamp).
///
/// Replies: FC03 of mapped registers and FC16 of 0x0200 to register 410 as Robotiq
/// documents; for anything else from the standard Modbus set this emulation answers a
/// standard exception (1 unsupported function, 2 unmapped register, 3 bad quantity or
/// value) — the real firmware's behaviour there is not documented. Bad CRC and other slave
/// ids get no reply and are counted.
///
/// # Stream mode
///
/// After the FC16 echo, each sample (at the sensor's sample rate, 100 Hz by default) queues
/// one 16-byte frame. Incoming bytes are only scanned for a jam: at least
/// [`Config::jam_min_ff_bytes`] consecutive 0xFF bytes (across calls) stop the stream
/// and return to Modbus mode; bytes after the run are parsed as Modbus. Frames already
/// queued still go out. The transmit buffer holds 512 bytes; what does not fit is dropped
/// whole and counted. Line rate is not modelled: the caller paces the bytes it takes.
#[derive(Debug, Clone)]
pub struct Ft300 {
    config: Config,
    firmware_prefix: [u8; 3],
    serial_prefix: [u8; 3],
    model: sensor::Model,
    clock: SampleClock,
    load: Wrench,
    acceleration_g: Vector3<f64>,
    latest_sample: sensor::Sample,
    counts: [i16; 6],
    mode: Mode,
    rx: [u8; MODBUS_RTU_MAX_FRAME],
    rx_len: usize,
    last_rx_at: SimTime,
    pub(super) ff_run: u32,
    tx: Ring<u8, TX_CAPACITY>,
    status: Status,
}

impl Ft300 {
    /// A sensor configured by `config`, drawing noise from `rng`. Fails when the config is
    /// out of bounds.
    pub fn new(config: &Config, rng: Rng) -> Result<Self, sensor::ConfigError> {
        let (firmware_prefix, serial_prefix) = config.checked()?;
        let model = sensor::Model::new(&config.sensor, rng)?;
        let clock = SampleClock::new(model.sample_period_ns());
        Ok(Ft300 {
            config: config.clone(),
            firmware_prefix,
            serial_prefix,
            model,
            clock,
            load: Wrench::zero(),
            acceleration_g: Vector3::zeros(),
            latest_sample: sensor::Sample::default(),
            counts: [0; 6],
            mode: if config.stream_at_boot {
                Mode::Stream
            } else {
                Mode::Modbus
            },
            rx: [0; MODBUS_RTU_MAX_FRAME],
            rx_len: 0,
            last_rx_at: SimTime::ZERO,
            ff_run: 0,
            tx: Ring::new(),
            status: Status::default(),
        })
    }

    /// Starts (`Some`) or ends (`None`) an injected transducer fault ([`sensor::ValueFault`]).
    pub fn set_value_fault(&mut self, fault: Option<sensor::ValueFault>) {
        self.model.set_fault(fault);
    }

    /// Sets the true wrench (environment on tool, sensor frame, N and N m) the next samples
    /// measure.
    pub fn set_load(&mut self, wrench_sensor: &Wrench) {
        self.load = *wrench_sensor;
    }

    /// Sets what registers 190..=192 report (g); default zero. Non-finite values read 0.
    pub fn set_acceleration_g(&mut self, acceleration_g: &Vector3<f64>) {
        self.acceleration_g = *acceleration_g;
    }

    /// The current mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The counters.
    pub fn status(&self) -> &Status {
        &self.status
    }

    /// The latest sensor sample before encoding (for recording ground truth).
    pub fn latest_sample(&self) -> &sensor::Sample {
        &self.latest_sample
    }

    /// The wire counts of the latest sample (registers 180..=185 and the stream payload).
    pub fn latest_counts(&self) -> [i16; 6] {
        self.counts
    }

    /// Bytes waiting in the transmit buffer.
    pub fn tx_pending(&self) -> usize {
        self.tx.len()
    }

    /// Bytes of a partial Modbus request held in the receive buffer.
    pub fn rx_pending(&self) -> usize {
        self.rx_len
    }

    /// The configuration the sensor was built from.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// Bytes from the host arrived at `now`.
    pub fn handle_rx(&mut self, now: SimTime, bytes: &[u8]) {
        self.advance_to(now);
        self.expire_partial(now);
        if !bytes.is_empty() {
            self.last_rx_at = now;
        }
        for &b in bytes {
            match self.mode {
                Mode::Stream => self.stream_rx(b),
                Mode::Modbus => {
                    // The parser keeps rx_len below a full frame, so there is always room.
                    if self.rx_len < MODBUS_RTU_MAX_FRAME {
                        self.rx[self.rx_len] = b;
                        self.rx_len += 1;
                    }
                    self.parse_rx();
                }
            }
        }
    }

    /// Advances the sensor to `now`: takes due samples (queuing stream frames) and applies
    /// the inter-frame timeout.
    pub fn handle_tick(&mut self, now: SimTime) {
        self.advance_to(now);
        self.expire_partial(now);
    }

    /// Copies up to `out.len()` pending bytes into `out`; returns how many.
    pub fn poll_tx(&mut self, out: &mut [u8]) -> usize {
        self.tx.pop_into(out)
    }

    fn expire_partial(&mut self, now: SimTime) {
        let timeout = self.config.modbus_gap_timeout_us;
        if self.rx_len > 0
            && timeout > 0
            && now.saturating_since(self.last_rx_at) > Duration::from_micros(u64::from(timeout))
        {
            self.status.timed_out_partials += 1;
            self.rx_len = 0;
        }
    }

    fn stream_rx(&mut self, b: u8) {
        self.status.rx_bytes_while_streaming += 1;
        if b != 0xFF {
            self.ff_run = 0;
            return;
        }
        self.ff_run += 1;
        if self.ff_run >= self.config.jam_min_ff_bytes {
            self.ff_run = 0;
            self.status.jams += 1;
            self.mode = Mode::Modbus;
            self.rx_len = 0;
        }
    }

    fn advance_to(&mut self, now: SimTime) {
        let due = self.clock.due(now);
        self.status.skipped_samples = self.clock.skipped();
        for _ in 0..due {
            let s = self.model.sample(&self.load);
            let (counts, clipped) = counts_from_wrench(&s.wrench);
            self.status.samples += 1;
            if clipped || s.any_saturated() {
                self.status.saturated_samples += 1;
            }
            self.latest_sample = s;
            self.counts = counts;
            if self.mode == Mode::Stream {
                let frame = encode_stream_frame(&counts);
                if self.tx.push_all(&frame) {
                    self.status.stream_frames += 1;
                } else {
                    self.status.tx_overflows += 1;
                }
            }
        }
    }

    fn parse_rx(&mut self) {
        while self.rx_len > 0 && self.mode == Mode::Modbus {
            match self.parse_front() {
                Parse::NeedMore => return,
                Parse::Skip(n) => {
                    let n = n.min(self.rx_len);
                    self.rx.copy_within(n..self.rx_len, 0);
                    self.rx_len -= n;
                }
            }
        }
    }

    fn parse_front(&mut self) -> Parse {
        let b = &self.rx[..self.rx_len];
        if b[0] > 247 {
            if b[0] == 0xFF {
                self.status.idle_ff_bytes += 1;
            } else {
                self.status.garbage_bytes += 1;
            }
            return Parse::Skip(1);
        }
        if b.len() < 2 {
            return Parse::NeedMore;
        }
        let function = b[1];
        let len = match function {
            1..=6 => 8,
            15 | 16 => {
                if b.len() < 7 {
                    return Parse::NeedMore;
                }
                let qty = usize::from(u16::from_be_bytes([b[4], b[5]]));
                let bc = usize::from(b[6]);
                let ok = if function == 16 {
                    (1..=123).contains(&qty) && bc == 2 * qty
                } else {
                    (1..=1968).contains(&qty) && bc == qty.div_ceil(8)
                };
                if !ok {
                    self.status.garbage_bytes += 1;
                    return Parse::Skip(1);
                }
                9 + bc
            }
            _ => {
                self.status.garbage_bytes += 1;
                return Parse::Skip(1);
            }
        };
        if b.len() < len {
            return Parse::NeedMore;
        }
        if check_crc(&b[..len]).is_err() {
            self.status.bad_crc += 1;
            return Parse::Skip(1);
        }
        if b[0] != self.config.slave_id {
            self.status.other_slave += 1;
            return Parse::Skip(len);
        }
        let mut req = [0u8; MODBUS_RTU_MAX_FRAME];
        req[..len].copy_from_slice(&b[..len]);
        self.serve(&req[..len]);
        Parse::Skip(len)
    }

    fn register(&self, addr: u16) -> Option<u16> {
        let pair = |a: u8, b: u8| u16::from_be_bytes([a, b]);
        let accel = |i: usize| {
            let x = (self.acceleration_g[i] * 1000.0).round();
            if x.is_finite() {
                x.clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16 as u16
            } else {
                0
            }
        };
        let c = &self.config;
        let fw = self.firmware_prefix;
        let sn = self.serial_prefix;
        Some(match addr {
            180..=185 => self.counts[usize::from(addr - 180)] as u16,
            190..=192 => accel(usize::from(addr - 190)),
            410 => 0,
            500 => pair(fw[0], fw[1]),
            501 => pair(fw[2], c.firmware_major),
            502 => pair(c.firmware_minor, c.firmware_build),
            510 => pair(sn[0], sn[1]),
            511 => pair(sn[2], 0),
            512 => (c.serial_number & 0xFFFF) as u16,
            513 => (c.serial_number >> 16) as u16,
            514 => c.production_year,
            _ => return None,
        })
    }

    fn send(&mut self, bytes: &[u8]) {
        if self.tx.push_all(bytes) {
            self.status.requests_served += 1;
        } else {
            self.status.tx_overflows += 1;
        }
    }

    fn exception(&mut self, function: u8, code: u8) {
        self.status.exceptions_sent += 1;
        let f = exception_response(self.config.slave_id, function, code);
        self.send(&f);
    }

    /// Answers one CRC-valid request addressed to this slave.
    fn serve(&mut self, req: &[u8]) {
        let slave = self.config.slave_id;
        let function = req[1];
        let start = u16::from_be_bytes([req[2], req[3]]);
        let qty = u16::from_be_bytes([req[4], req[5]]);
        match function {
            0x03 => {
                if !(1..=125).contains(&qty) {
                    return self.exception(function, MODBUS_ILLEGAL_DATA_VALUE);
                }
                let mut regs = [0u16; 125];
                for (i, r) in regs.iter_mut().take(usize::from(qty)).enumerate() {
                    match start.checked_add(i as u16).and_then(|a| self.register(a)) {
                        Some(v) => *r = v,
                        None => return self.exception(function, MODBUS_ILLEGAL_DATA_ADDRESS),
                    }
                }
                let mut out = [0u8; MODBUS_RTU_MAX_FRAME];
                match fc03_response(slave, &regs[..usize::from(qty)], &mut out) {
                    Ok(n) => self.send(&out[..n]),
                    Err(_) => self.exception(function, MODBUS_ILLEGAL_DATA_VALUE),
                }
            }
            0x10 => {
                if start != REG_SELECT_OUTPUT || qty != 1 {
                    return self.exception(function, MODBUS_ILLEGAL_DATA_ADDRESS);
                }
                let value = u16::from_be_bytes([req[7], req[8]]);
                if value != START_STREAM {
                    return self.exception(function, MODBUS_ILLEGAL_DATA_VALUE);
                }
                let echo = fc16_echo(slave, start, qty);
                self.send(&echo);
                self.mode = Mode::Stream;
                self.ff_run = 0;
                self.status.streams_started += 1;
            }
            _ => self.exception(function, MODBUS_ILLEGAL_FUNCTION),
        }
    }
}
