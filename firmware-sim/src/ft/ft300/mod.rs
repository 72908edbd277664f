//! Robotiq FT 300 force-torque sensor on its USB/RS-485 serial link: the wire codecs (pure
//! functions over byte slices) and an emulated firmware.
//!
//! # The link
//!
//! 19200 bit/s, 8 data bits, no parity, 1 stop bit, no flow control; the sensor is Modbus
//! RTU slave 9. It has two modes:
//!
//! * **Modbus RTU**: the host reads holding registers with function 03 and writes them with
//!   function 16. Every frame ends with a CRC-16/MODBUS sent low byte first; register
//!   words are big-endian.
//! * **Stream**: after the host writes 0x0200 to register 410, the sensor sends a 16-byte
//!   frame at 100 Hz: `20 4E`, then Fx Fy Fz Mx My Mz as little-endian int16 (forces in
//!   0.01 N, moments in 0.001 N m), then the CRC-16/MODBUS of the first 14 bytes (header
//!   included), low byte first. The host stops the stream by "jamming" the line with a run
//!   of 0xFF bytes (Robotiq's driver sends 50 back to back).
//!
//! | Register | Content |
//! |----------|---------|
//! | 180..=185 | Fx Fy Fz (int16, N x 100), Mx My Mz (int16, N m x 1000) |
//! | 190..=192 | acceleration x y z (int16, g x 1000) |
//! | 410 | select output: write 0x0200 to start the stream (reads 0 in Modbus mode) |
//! | 500..=502 | firmware version: three ASCII characters then three bytes, `"%c%c%c-%u.%u.%u"` |
//! | 510..=513 | serial: three ASCII characters (510 high, 510 low, 511 high), then a u32 whose low word is 512 and high word 513 |
//! | 514 | production year |
//!
//! Robotiq's driver accepts the device only when the first character of register 500 is
//! `'F'`.

use core::time::Duration;

use nalgebra::Vector3;

use crate::ft::sensor;
use crate::ft::sensor::SampleClock;
use crate::util::crc;
use crate::util::ring::Ring;
use crate::{Rng, SimTime, Wrench};

/// The sensor's Modbus slave id.
pub const SLAVE_ID: u8 = 9;
/// Length of a stream frame in bytes.
pub const STREAM_FRAME_LEN: usize = 16;
/// The two bytes every stream frame starts with.
pub const STREAM_HEADER: [u8; 2] = [0x20, 0x4E];
/// First live force-torque register (Fx); Fy..Mz follow.
pub const REG_FORCE_TORQUE: u16 = 180;
/// First acceleration register (x); y, z follow.
pub const REG_ACCELERATION: u16 = 190;
/// The "select output" register; writing [`START_STREAM`] starts the stream.
pub const REG_SELECT_OUTPUT: u16 = 410;
/// The value written to [`REG_SELECT_OUTPUT`] to start the stream.
pub const START_STREAM: u16 = 0x0200;
/// First firmware-version register (3 registers).
pub const REG_FIRMWARE_VERSION: u16 = 500;
/// First serial-number register (4 registers).
pub const REG_SERIAL_NUMBER: u16 = 510;
/// Production-year register.
pub const REG_PRODUCTION_YEAR: u16 = 514;
/// Largest Modbus RTU frame (address + PDU + CRC).
pub const MODBUS_RTU_MAX_FRAME: usize = 256;

/// Modbus exception code: function not supported.
pub const MODBUS_ILLEGAL_FUNCTION: u8 = 0x01;
/// Modbus exception code: register address not mapped.
pub const MODBUS_ILLEGAL_DATA_ADDRESS: u8 = 0x02;
/// Modbus exception code: quantity or value not accepted.
pub const MODBUS_ILLEGAL_DATA_VALUE: u8 = 0x03;

/// Why an FT 300 frame could not be encoded or decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// Not enough bytes yet for the frame.
    #[error("FT300 frame incomplete: {needed} bytes needed, {got} available; read more bytes")]
    Incomplete {
        /// Bytes the frame needs in total.
        needed: usize,
        /// Bytes available.
        got: usize,
    },
    /// The CRC does not match the bytes.
    #[error(
        "FT300 CRC mismatch: computed {computed:#06x}, frame carries {received:#06x}; the frame is corrupt, drop it"
    )]
    BadCrc {
        /// CRC computed over the frame.
        computed: u16,
        /// CRC carried by the frame.
        received: u16,
    },
    /// A stream frame does not start with `20 4E`.
    #[error("FT300 stream frame does not start with 20 4E; resynchronise")]
    BadHeader,
    /// The frame is from another slave.
    #[error("Modbus frame from slave {got}, expected {expected}")]
    WrongSlave {
        /// Slave id in the frame.
        got: u8,
        /// Slave id expected.
        expected: u8,
    },
    /// The frame carries another function code.
    #[error("Modbus function {got:#04x} where {expected:#04x} was expected")]
    WrongFunction {
        /// Function code in the frame.
        got: u8,
        /// Function code expected.
        expected: u8,
    },
    /// The slave answered with an exception.
    #[error(
        "Modbus exception {code:#04x} for function {function:#04x} (1 illegal function, 2 illegal address, 3 illegal value)"
    )]
    Exception {
        /// The function that failed.
        function: u8,
        /// The exception code.
        code: u8,
    },
    /// A register count outside what one frame can carry (FC03: 1..=125, FC16: 1..=123), or
    /// a byte count that does not match it.
    #[error(
        "Modbus register count {count} is not allowed in one frame (FC03 1..=125, FC16 1..=123)"
    )]
    BadRegisterCount {
        /// The offending count.
        count: usize,
    },
    /// The output buffer is too small for the frame.
    #[error("output buffer of {got} bytes too small: the frame needs {needed}")]
    OutputTooSmall {
        /// Bytes needed.
        needed: usize,
        /// Bytes available.
        got: usize,
    },
}

fn put_crc(frame: &mut [u8]) {
    let n = frame.len() - 2;
    let crc = crc::modbus(&frame[..n]);
    frame[n..].copy_from_slice(&crc.to_le_bytes());
}

fn check_crc(frame: &[u8]) -> Result<(), Error> {
    let n = frame.len() - 2;
    let computed = crc::modbus(&frame[..n]);
    let received = u16::from_le_bytes([frame[n], frame[n + 1]]);
    if computed == received {
        Ok(())
    } else {
        Err(Error::BadCrc { computed, received })
    }
}

/// FC03 "read holding registers" request: `slave 03 start_hi start_lo qty_hi qty_lo crc_lo crc_hi`.
pub fn fc03_request(slave: u8, start: u16, quantity: u16) -> [u8; 8] {
    let s = start.to_be_bytes();
    let q = quantity.to_be_bytes();
    let mut f = [slave, 0x03, s[0], s[1], q[0], q[1], 0, 0];
    put_crc(&mut f);
    f
}

/// FC03 response `slave 03 byte_count data.. crc` into `out`; returns its length `5 + 2n`.
pub fn fc03_response(slave: u8, registers: &[u16], out: &mut [u8]) -> Result<usize, Error> {
    let n = registers.len();
    if n == 0 || n > 125 {
        return Err(Error::BadRegisterCount { count: n });
    }
    let len = 5 + 2 * n;
    if out.len() < len {
        return Err(Error::OutputTooSmall {
            needed: len,
            got: out.len(),
        });
    }
    out[0] = slave;
    out[1] = 0x03;
    out[2] = (2 * n) as u8;
    for (i, r) in registers.iter().enumerate() {
        out[3 + 2 * i..5 + 2 * i].copy_from_slice(&r.to_be_bytes());
    }
    put_crc(&mut out[..len]);
    Ok(len)
}

/// Decodes an FC03 response from `slave` at the start of `bytes` into `registers`; returns
/// the number of registers (the frame is `5 + 2n` bytes). An exception response decodes as
/// [`Error::Exception`].
pub fn decode_fc03_response(
    slave: u8,
    bytes: &[u8],
    registers: &mut [u16],
) -> Result<usize, Error> {
    let head = check_head(slave, 0x03, bytes)?;
    if let Some(e) = head {
        return Err(e);
    }
    let bc = usize::from(bytes[2]);
    if bc == 0 || bc % 2 != 0 || bc > 250 {
        return Err(Error::BadRegisterCount { count: bc / 2 });
    }
    let len = 5 + bc;
    if bytes.len() < len {
        return Err(Error::Incomplete {
            needed: len,
            got: bytes.len(),
        });
    }
    check_crc(&bytes[..len])?;
    let n = bc / 2;
    if registers.len() < n {
        return Err(Error::OutputTooSmall {
            needed: n,
            got: registers.len(),
        });
    }
    for (i, r) in registers.iter_mut().take(n).enumerate() {
        *r = u16::from_be_bytes([bytes[3 + 2 * i], bytes[4 + 2 * i]]);
    }
    Ok(n)
}

/// Checks slave and function; `Ok(Some(Exception))` for a CRC-valid exception reply.
fn check_head(slave: u8, function: u8, bytes: &[u8]) -> Result<Option<Error>, Error> {
    if bytes.len() < 3 {
        return Err(Error::Incomplete {
            needed: 3,
            got: bytes.len(),
        });
    }
    if bytes[0] != slave {
        return Err(Error::WrongSlave {
            got: bytes[0],
            expected: slave,
        });
    }
    if bytes[1] == function | 0x80 {
        if bytes.len() < 5 {
            return Err(Error::Incomplete {
                needed: 5,
                got: bytes.len(),
            });
        }
        check_crc(&bytes[..5])?;
        return Ok(Some(Error::Exception {
            function,
            code: bytes[2],
        }));
    }
    if bytes[1] != function {
        return Err(Error::WrongFunction {
            got: bytes[1],
            expected: function,
        });
    }
    Ok(None)
}

/// FC16 "write multiple registers" request into `out`:
/// `slave 10 start qty byte_count data.. crc`; returns its length `9 + 2n`.
pub fn fc16_request(
    slave: u8,
    start: u16,
    registers: &[u16],
    out: &mut [u8],
) -> Result<usize, Error> {
    let n = registers.len();
    if n == 0 || n > 123 {
        return Err(Error::BadRegisterCount { count: n });
    }
    let len = 9 + 2 * n;
    if out.len() < len {
        return Err(Error::OutputTooSmall {
            needed: len,
            got: out.len(),
        });
    }
    let s = start.to_be_bytes();
    out[..7].copy_from_slice(&[slave, 0x10, s[0], s[1], 0, n as u8, (2 * n) as u8]);
    for (i, r) in registers.iter().enumerate() {
        out[7 + 2 * i..9 + 2 * i].copy_from_slice(&r.to_be_bytes());
    }
    put_crc(&mut out[..len]);
    Ok(len)
}

/// The FC16 reply (echo of address and quantity): `slave 10 start qty crc`.
pub fn fc16_echo(slave: u8, start: u16, quantity: u16) -> [u8; 8] {
    let s = start.to_be_bytes();
    let q = quantity.to_be_bytes();
    let mut f = [slave, 0x10, s[0], s[1], q[0], q[1], 0, 0];
    put_crc(&mut f);
    f
}

/// Decodes an FC16 echo from `slave` at the start of `bytes`: `(start, quantity)`.
pub fn decode_fc16_echo(slave: u8, bytes: &[u8]) -> Result<(u16, u16), Error> {
    if let Some(e) = check_head(slave, 0x10, bytes)? {
        return Err(e);
    }
    if bytes.len() < 8 {
        return Err(Error::Incomplete {
            needed: 8,
            got: bytes.len(),
        });
    }
    check_crc(&bytes[..8])?;
    Ok((
        u16::from_be_bytes([bytes[2], bytes[3]]),
        u16::from_be_bytes([bytes[4], bytes[5]]),
    ))
}

/// A Modbus exception reply: `slave (function | 0x80) code crc`.
pub fn exception_response(slave: u8, function: u8, code: u8) -> [u8; 5] {
    let mut f = [slave, function | 0x80, code, 0, 0];
    put_crc(&mut f);
    f
}

/// The wire counts of a wrench: forces x 100, moments x 1000, rounded and clipped to int16;
/// the flag is true when any axis clipped or was not finite (which encodes as 0).
pub fn counts_from_wrench(wrench: &Wrench) -> ([i16; 6], bool) {
    let v = wrench.to_vector();
    let mut out = [0i16; 6];
    let mut clipped = false;
    for i in 0..6 {
        let scale = if i < 3 { 100.0 } else { 1000.0 };
        let x = (v[i] * scale).round();
        if !x.is_finite() {
            clipped = true;
            continue;
        }
        let c = x.clamp(f64::from(i16::MIN), f64::from(i16::MAX));
        clipped |= c != x;
        out[i] = c as i16;
    }
    (out, clipped)
}

/// The wrench of wire counts: forces / 100 (N), moments / 1000 (N m).
pub fn wrench_from_counts(counts: &[i16; 6]) -> Wrench {
    let f = |i: usize| f64::from(counts[i]);
    Wrench {
        force_n: Vector3::new(f(0) / 100.0, f(1) / 100.0, f(2) / 100.0),
        torque_nm: Vector3::new(f(3) / 1000.0, f(4) / 1000.0, f(5) / 1000.0),
    }
}

/// A 16-byte stream frame for `counts` (see the module docs).
pub fn encode_stream_frame(counts: &[i16; 6]) -> [u8; STREAM_FRAME_LEN] {
    let mut f = [0u8; STREAM_FRAME_LEN];
    f[..2].copy_from_slice(&STREAM_HEADER);
    for (i, c) in counts.iter().enumerate() {
        f[2 + 2 * i..4 + 2 * i].copy_from_slice(&c.to_le_bytes());
    }
    put_crc(&mut f);
    f
}

/// Decodes one 16-byte stream frame into its counts.
pub fn decode_stream_frame(frame: &[u8; STREAM_FRAME_LEN]) -> Result<[i16; 6], Error> {
    if frame[..2] != STREAM_HEADER {
        return Err(Error::BadHeader);
    }
    check_crc(frame)?;
    Ok(core::array::from_fn(|i| {
        i16::from_le_bytes([frame[2 + 2 * i], frame[3 + 2 * i]])
    }))
}

/// Host-side decoder of the FT 300 byte stream: push bytes as they arrive, get frames.
///
/// It hunts for `20 4E`, collects 16 bytes and checks the CRC. On a CRC failure it counts a
/// bad frame, drops the first byte of the candidate and re-scans the other 15 for a header,
/// so it locks back on within one frame after garbage or a lost byte. Bytes discarded while
/// hunting are counted as garbage. Fixed 16-byte buffer, no allocation.
#[derive(Debug, Clone, Default)]
pub struct StreamDecoder {
    buf: [u8; STREAM_FRAME_LEN],
    len: usize,
    frames: u64,
    bad_crc_frames: u64,
    garbage_bytes: u64,
}

impl StreamDecoder {
    /// An empty decoder.
    pub fn new() -> Self {
        Self::default()
    }

    /// Feeds one byte; returns the counts of a frame completed by it.
    pub fn push(&mut self, byte: u8) -> Option<[i16; 6]> {
        self.accept(byte);
        if self.len < STREAM_FRAME_LEN {
            return None;
        }
        match decode_stream_frame(&self.buf) {
            Ok(counts) => {
                self.frames += 1;
                self.len = 0;
                Some(counts)
            }
            Err(_) => {
                self.bad_crc_frames += 1;
                let rest = self.buf;
                self.len = 0;
                for &b in &rest[1..] {
                    self.accept(b);
                }
                None
            }
        }
    }

    /// Appends `byte` to the candidate, or discards it while no header is in sight.
    fn accept(&mut self, byte: u8) {
        match self.len {
            0 if byte != STREAM_HEADER[0] => self.garbage_bytes += 1,
            1 if byte != STREAM_HEADER[1] => {
                // The lone 0x20 was garbage; this byte may start a new header.
                self.garbage_bytes += 1;
                if byte == STREAM_HEADER[0] {
                    self.buf[0] = byte;
                } else {
                    self.garbage_bytes += 1;
                    self.len = 0;
                }
            }
            _ => {
                self.buf[self.len] = byte;
                self.len += 1;
            }
        }
    }

    /// Frames decoded with a good CRC.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Header-aligned 16-byte candidates whose CRC failed.
    pub fn bad_crc_frames(&self) -> u64 {
        self.bad_crc_frames
    }

    /// Bytes discarded while hunting for a header.
    pub fn garbage_bytes(&self) -> u64 {
        self.garbage_bytes
    }

    /// Bytes of a partial frame currently held.
    pub fn pending(&self) -> usize {
        self.len
    }
}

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
const TX_CAPACITY: usize = 512;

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
    ff_run: u32,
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Rng;
    use proptest::prelude::*;

    fn hex(s: &str) -> Vec<u8> {
        s.split_whitespace()
            .map(|b| u8::from_str_radix(b, 16).unwrap())
            .collect()
    }

    fn wrench(f: [f64; 3], t: [f64; 3]) -> Wrench {
        Wrench {
            force_n: Vector3::from(f),
            torque_nm: Vector3::from(t),
        }
    }

    fn ideal() -> Config {
        Config {
            sensor: sensor::Config {
                sample_rate_hz: 100.0,
                ..sensor::Config::ideal()
            },
            ..Config::default()
        }
    }

    fn drain(dev: &mut Ft300) -> Vec<u8> {
        let mut out = Vec::new();
        let mut buf = [0u8; 7]; // odd size on purpose: frames straddle calls
        loop {
            let n = dev.poll_tx(&mut buf);
            if n == 0 {
                return out;
            }
            out.extend_from_slice(&buf[..n]);
        }
    }

    // ---- golden vectors (Robotiq driver byte strings, CRC-16/MODBUS low byte first) ----

    #[test]
    fn fc03_requests_match_the_golden_vectors() {
        let cases = [
            (500, 1, "09 03 01 F4 00 01 C5 4C"),
            (500, 3, "09 03 01 F4 00 03 44 8D"),
            (510, 4, "09 03 01 FE 00 04 25 4D"),
            (514, 1, "09 03 02 02 00 01 25 3A"),
            (180, 6, "09 03 00 B4 00 06 84 A6"),
        ];
        for (start, qty, golden) in cases {
            assert_eq!(fc03_request(9, start, qty).to_vec(), hex(golden));
        }
    }

    #[test]
    fn fc16_start_stream_and_echo_match_the_golden_vectors() {
        let mut out = [0u8; 16];
        let n = fc16_request(9, 410, &[0x0200], &mut out).unwrap();
        assert_eq!(out[..n].to_vec(), hex("09 10 01 9A 00 01 02 02 00 CD CA"));
        let echo = fc16_echo(9, 410, 1);
        assert_eq!(echo.to_vec(), hex("09 10 01 9A 00 01 21 52"));
        assert_eq!(decode_fc16_echo(9, &echo), Ok((410, 1)));
    }

    #[test]
    fn stream_frames_match_the_golden_vectors() {
        let zeros = encode_stream_frame(&[0; 6]);
        assert_eq!(
            zeros.to_vec(),
            hex("20 4E 00 00 00 00 00 00 00 00 00 00 00 00 62 AF")
        );
        let w = wrench([1.0, -2.5, 10.0], [0.1, -0.05, 0.001]);
        let (counts, clipped) = counts_from_wrench(&w);
        assert!(!clipped);
        assert_eq!(counts, [100, -250, 1000, 100, -50, 1]);
        let f = encode_stream_frame(&counts);
        assert_eq!(
            f.to_vec(),
            hex("20 4E 64 00 06 FF E8 03 64 00 CE FF 01 00 8D 89")
        );
        assert_eq!(decode_stream_frame(&f), Ok(counts));
        let back = wrench_from_counts(&counts);
        assert!((back.to_vector() - w.to_vector()).amax() < 1e-12);
    }

    #[test]
    fn corrupt_stream_frames_are_rejected() {
        let mut f = encode_stream_frame(&[1, 2, 3, 4, 5, 6]);
        f[5] ^= 0x01;
        assert!(matches!(decode_stream_frame(&f), Err(Error::BadCrc { .. })));
        let mut g = encode_stream_frame(&[0; 6]);
        g[0] = 0x21;
        assert_eq!(decode_stream_frame(&g), Err(Error::BadHeader));
    }

    #[test]
    fn counts_clip_at_the_int16_range() {
        let (c, clipped) = counts_from_wrench(&wrench([400.0, -400.0, f64::NAN], [0.0; 3]));
        assert!(clipped);
        assert_eq!(&c[..3], &[i16::MAX, i16::MIN, 0]);
    }

    #[test]
    fn fc03_response_round_trips_and_exceptions_decode() {
        let mut out = [0u8; 32];
        let n = fc03_response(9, &[0x4654, 0x5303], &mut out).unwrap();
        assert_eq!(n, 9);
        assert_eq!(&out[..7], &[0x09, 0x03, 0x04, 0x46, 0x54, 0x53, 0x03]);
        assert_eq!(crc::modbus(&out[..7]).to_le_bytes(), [out[7], out[8]]);
        let mut regs = [0u16; 4];
        assert_eq!(decode_fc03_response(9, &out[..n], &mut regs), Ok(2));
        assert_eq!(&regs[..2], &[0x4654, 0x5303]);
        assert_eq!(
            decode_fc03_response(9, &out[..n - 1], &mut regs),
            Err(Error::Incomplete { needed: 9, got: 8 })
        );
        assert!(matches!(
            decode_fc03_response(8, &out[..n], &mut regs),
            Err(Error::WrongSlave {
                got: 9,
                expected: 8
            })
        ));
        let ex = exception_response(9, 0x03, 0x02);
        assert_eq!(
            decode_fc03_response(9, &ex, &mut regs),
            Err(Error::Exception {
                function: 3,
                code: 2
            })
        );
        assert!(fc03_response(9, &[], &mut out).is_err());
        assert!(matches!(
            fc03_response(9, &[0; 3], &mut out[..10]),
            Err(Error::OutputTooSmall {
                needed: 11,
                got: 10
            })
        ));
    }

    // ---- stream decoder ----

    #[test]
    fn stream_decoder_resynchronises_after_garbage_and_corruption() {
        let a = encode_stream_frame(&[1, 2, 3, 4, 5, 6]);
        let b = encode_stream_frame(&[-1, -2, -3, -4, -5, -6]);
        let mut bad = encode_stream_frame(&[7; 6]);
        bad[9] ^= 0x40;
        let mut bytes = vec![0x00, 0x20, 0x20, 0x13, 0x4E]; // garbage, incl. a false header start
        bytes.extend_from_slice(&a);
        bytes.extend_from_slice(&bad);
        bytes.extend_from_slice(&a[..7]); // a truncated frame (lost bytes)
        bytes.extend_from_slice(&b);
        bytes.extend_from_slice(&a);
        let mut d = StreamDecoder::new();
        let got: Vec<_> = bytes.iter().filter_map(|&x| d.push(x)).collect();
        assert_eq!(
            got,
            vec![
                [1, 2, 3, 4, 5, 6],
                [-1, -2, -3, -4, -5, -6],
                [1, 2, 3, 4, 5, 6]
            ]
        );
        assert_eq!(d.frames(), 3);
        assert!(
            d.bad_crc_frames() >= 2,
            "corrupt and truncated frames counted"
        );
        assert!(d.garbage_bytes() >= 4);
        assert_eq!(d.pending(), 0);
    }

    // ---- firmware ----

    fn probe_fw(dev: &mut Ft300, now: SimTime) -> Vec<u8> {
        dev.handle_rx(now, &fc03_request(9, 500, 1));
        drain(dev)
    }

    #[test]
    fn identification_registers_answer_as_the_driver_expects() {
        let mut dev = Ft300::new(&ideal(), Rng::seed_from_u64(1)).unwrap();
        let t = SimTime::ZERO;
        let reply = probe_fw(&mut dev, t);
        let mut regs = [0u16; 8];
        assert_eq!(decode_fc03_response(9, &reply, &mut regs), Ok(1));
        assert_eq!(regs[0] >> 8, u16::from(b'F'));

        dev.handle_rx(t, &fc03_request(9, 500, 3));
        let reply = drain(&mut dev);
        assert_eq!(decode_fc03_response(9, &reply, &mut regs), Ok(3));
        // "FTS-3.0.2"
        assert_eq!(&regs[..3], &[0x4654, 0x5303, 0x0002]);

        dev.handle_rx(t, &fc03_request(9, 510, 4));
        let reply = drain(&mut dev);
        assert_eq!(decode_fc03_response(9, &reply, &mut regs), Ok(4));
        let number = (u32::from(regs[3]) << 16) | u32::from(regs[2]);
        assert_eq!(
            (regs[0], regs[1] >> 8, number),
            (0x4654, u16::from(b'S'), 1234)
        );

        dev.handle_rx(t, &fc03_request(9, 514, 1));
        let reply = drain(&mut dev);
        assert_eq!(decode_fc03_response(9, &reply, &mut regs), Ok(1));
        assert_eq!(regs[0], 2016);
        assert_eq!(dev.status().requests_served, 4);
    }

    #[test]
    fn live_registers_report_the_latest_sample() {
        let mut dev = Ft300::new(&ideal(), Rng::seed_from_u64(1)).unwrap();
        dev.set_load(&wrench([1.0, -2.5, -10.0], [0.1, -0.05, 0.001]));
        dev.set_acceleration_g(&Vector3::new(0.0, 0.0, -1.0));
        dev.handle_rx(SimTime::ZERO, &fc03_request(9, 180, 6));
        let reply = drain(&mut dev);
        let mut regs = [0u16; 6];
        assert_eq!(decode_fc03_response(9, &reply, &mut regs), Ok(6));
        let counts: Vec<i16> = regs.iter().map(|&r| r as i16).collect();
        assert_eq!(counts, vec![100, -250, -1000, 100, -50, 1]);
        dev.handle_rx(SimTime::ZERO, &fc03_request(9, 190, 3));
        let reply = drain(&mut dev);
        assert_eq!(decode_fc03_response(9, &reply, &mut regs), Ok(3));
        assert_eq!(regs[2] as i16, -1000);
    }

    #[test]
    fn unsupported_requests_get_standard_exceptions() {
        let mut dev = Ft300::new(&ideal(), Rng::seed_from_u64(1)).unwrap();
        let t = SimTime::ZERO;
        let mut regs = [0u16; 8];
        let cases: Vec<(Vec<u8>, u8, u8)> = vec![
            (
                fc03_request(9, 186, 1).to_vec(),
                3,
                MODBUS_ILLEGAL_DATA_ADDRESS,
            ),
            (
                fc03_request(9, 184, 4).to_vec(),
                3,
                MODBUS_ILLEGAL_DATA_ADDRESS,
            ),
            (
                fc03_request(9, 500, 0).to_vec(),
                3,
                MODBUS_ILLEGAL_DATA_VALUE,
            ),
            (
                fc03_request(9, 500, 126).to_vec(),
                3,
                MODBUS_ILLEGAL_DATA_VALUE,
            ),
            {
                let mut f = [0x09, 0x06, 0x01, 0x9A, 0x02, 0x00, 0, 0];
                put_crc(&mut f);
                (f.to_vec(), 6, MODBUS_ILLEGAL_FUNCTION)
            },
            {
                let mut out = [0u8; 16];
                let n = fc16_request(9, 411, &[0x0200], &mut out).unwrap();
                (out[..n].to_vec(), 16, MODBUS_ILLEGAL_DATA_ADDRESS)
            },
            {
                let mut out = [0u8; 16];
                let n = fc16_request(9, 410, &[0x0100], &mut out).unwrap();
                (out[..n].to_vec(), 16, MODBUS_ILLEGAL_DATA_VALUE)
            },
        ];
        for (req, function, code) in cases {
            dev.handle_rx(t, &req);
            let reply = drain(&mut dev);
            assert_eq!(
                reply,
                exception_response(9, function, code).to_vec(),
                "{req:02X?}"
            );
            assert!(matches!(
                decode_fc03_response(9, &reply, &mut regs),
                Err(Error::Exception { .. }) | Err(Error::WrongFunction { .. })
            ));
        }
        assert_eq!(dev.mode(), Mode::Modbus);
        assert_eq!(dev.status().exceptions_sent, 7);
    }

    #[test]
    fn bad_crc_and_other_slaves_are_ignored_and_counted() {
        let mut dev = Ft300::new(&ideal(), Rng::seed_from_u64(1)).unwrap();
        let t = SimTime::ZERO;
        let mut bad = fc03_request(9, 500, 1);
        bad[7] ^= 0xFF;
        dev.handle_rx(t, &bad);
        dev.handle_rx(t, &fc03_request(8, 500, 1));
        let mut start_other = [0u8; 16];
        let n = fc16_request(0, 410, &[0x0200], &mut start_other).unwrap();
        dev.handle_rx(t, &start_other[..n]);
        assert!(drain(&mut dev).is_empty());
        assert_eq!(dev.mode(), Mode::Modbus);
        assert!(dev.status().bad_crc >= 1);
        assert_eq!(dev.status().other_slave, 2);
        // The parser is back in sync: the next good request is answered.
        assert!(!probe_fw(&mut dev, t).is_empty());
    }

    #[test]
    fn requests_split_across_calls_are_reassembled_within_the_gap() {
        let mut dev = Ft300::new(&ideal(), Rng::seed_from_u64(1)).unwrap();
        let req = fc03_request(9, 500, 1);
        dev.handle_rx(SimTime::from_micros(0), &req[..3]);
        dev.handle_tick(SimTime::from_micros(1000));
        dev.handle_rx(SimTime::from_micros(1500), &req[3..]);
        assert_eq!(drain(&mut dev).len(), 7);
        assert_eq!(dev.status().timed_out_partials, 0);

        // A pause longer than 3.5 characters discards the first part.
        dev.handle_rx(SimTime::from_micros(10_000), &req[..3]);
        dev.handle_rx(SimTime::from_micros(12_000), &req[3..]);
        assert!(drain(&mut dev).is_empty());
        assert_eq!(dev.status().timed_out_partials, 1);
        // The orphaned tail is held as a possible start until the next silence clears it.
        dev.handle_tick(SimTime::from_micros(20_000));
        assert_eq!(dev.rx_pending(), 0);
        assert!(!probe_fw(&mut dev, SimTime::from_micros(20_000)).is_empty());

        // With the timeout disabled the same split is reassembled.
        let cfg = Config {
            modbus_gap_timeout_us: 0,
            ..ideal()
        };
        let mut dev = Ft300::new(&cfg, Rng::seed_from_u64(1)).unwrap();
        dev.handle_rx(SimTime::from_micros(10_000), &req[..3]);
        dev.handle_rx(SimTime::from_micros(500_000), &req[3..]);
        assert_eq!(drain(&mut dev).len(), 7);
    }

    #[test]
    fn full_session_probe_stream_jam_and_back_to_modbus() {
        let mut dev = Ft300::new(&ideal(), Rng::seed_from_u64(1)).unwrap();
        let load = wrench([1.0, -2.5, -12.34], [0.1, -0.05, 0.002]);
        dev.set_load(&load);

        // Connect as Robotiq's driver does: jam (in case it streams), wait, probe.
        dev.handle_rx(SimTime::ZERO, &[0xFF; 50]);
        assert_eq!(dev.status().idle_ff_bytes, 50);
        assert_eq!(dev.status().garbage_bytes, 0);
        let reply = probe_fw(&mut dev, SimTime::from_millis(100));
        assert_eq!(reply[..5], [0x09, 0x03, 0x02, b'F', b'T']);

        // Start the stream.
        let mut start = [0u8; 16];
        let n = fc16_request(9, 410, &[0x0200], &mut start).unwrap();
        let t_start = SimTime::from_millis(105);
        dev.handle_rx(t_start, &start[..n]);
        assert_eq!(dev.mode(), Mode::Stream);
        let echo = drain(&mut dev);
        assert_eq!(echo, hex("09 10 01 9A 00 01 21 52"));

        // One second of 1 ms ticks; frames arrive at 100 Hz with the load's counts.
        let mut dec = StreamDecoder::new();
        let mut frame_ticks = Vec::new();
        for ms in 106..=1105u64 {
            let now = SimTime::from_millis(ms);
            dev.handle_tick(now);
            for b in drain(&mut dev) {
                if let Some(c) = dec.push(b) {
                    assert_eq!(c, [100, -250, -1234, 100, -50, 2]);
                    frame_ticks.push(ms);
                }
            }
        }
        assert_eq!(frame_ticks.len(), 100, "100 frames in 1 s");
        assert!(
            frame_ticks.windows(2).all(|w| w[1] - w[0] == 10),
            "{frame_ticks:?}"
        );
        assert_eq!(dec.bad_crc_frames(), 0);
        assert_eq!(dec.garbage_bytes(), 0);

        // Modbus is ignored while streaming.
        dev.handle_rx(SimTime::from_millis(1106), &fc03_request(9, 500, 1));
        dev.handle_tick(SimTime::from_millis(1106));
        assert!(
            drain(&mut dev).is_empty(),
            "no Modbus reply while streaming"
        );
        assert_eq!(dev.mode(), Mode::Stream);

        // Nine 0xFF are not a jam; ten are.
        dev.handle_rx(SimTime::from_millis(1107), &[0xFF; 9]);
        assert_eq!(dev.mode(), Mode::Stream);
        dev.handle_rx(SimTime::from_millis(1107), &[0x00]);
        dev.handle_rx(SimTime::from_millis(1107), &[0xFF; 9]);
        assert_eq!(
            dev.mode(),
            Mode::Stream,
            "the run restarts after a non-0xFF byte"
        );
        dev.handle_rx(SimTime::from_millis(1108), &[0xFF; 10]);
        assert_eq!(dev.mode(), Mode::Modbus, "ten in a row stop the stream");
        dev.handle_rx(SimTime::from_millis(1108), &[0xFF; 40]); // the rest of the driver's 50
        assert_eq!(dev.status().jams, 1);
        drain(&mut dev);
        for ms in 1109..1300 {
            dev.handle_tick(SimTime::from_millis(ms));
        }
        assert_eq!(dev.tx_pending(), 0, "silent after the jam");

        // Back in Modbus mode: the probe is answered again.
        let reply = probe_fw(&mut dev, SimTime::from_millis(1300));
        let mut regs = [0u16; 1];
        assert_eq!(decode_fc03_response(9, &reply, &mut regs), Ok(1));
        assert_eq!(regs[0], 0x4654);
    }

    #[test]
    fn stream_at_boot_streams_without_a_request() {
        let cfg = Config {
            stream_at_boot: true,
            ..ideal()
        };
        let mut dev = Ft300::new(&cfg, Rng::seed_from_u64(1)).unwrap();
        dev.handle_tick(SimTime::from_millis(25));
        let bytes = drain(&mut dev);
        let mut dec = StreamDecoder::new();
        assert_eq!(bytes.iter().filter_map(|&b| dec.push(b)).count(), 3);
    }

    #[test]
    fn full_transmit_buffer_drops_whole_frames() {
        let cfg = Config {
            stream_at_boot: true,
            ..ideal()
        };
        let mut dev = Ft300::new(&cfg, Rng::seed_from_u64(1)).unwrap();
        dev.handle_tick(SimTime::from_millis(400)); // 41 frames due, 32 fit in 512 bytes
        assert_eq!(dev.tx_pending(), 512);
        assert_eq!(dev.status().stream_frames, 32);
        assert_eq!(dev.status().tx_overflows, 9);
    }

    #[test]
    fn invalid_configs_are_rejected_naming_the_field() {
        let d = Config::default;
        let fast = sensor::Config {
            sample_rate_hz: 1000.0,
            ..sensor::Config::default()
        };
        let broken = sensor::Config {
            noise_std_force_n: [-1.0; 3],
            ..sensor::Config::default()
        };
        let cases: Vec<(Config, &str)> = vec![
            (Config { slave_id: 0, ..d() }, "slave_id"),
            (
                Config {
                    slave_id: 248,
                    ..d()
                },
                "slave_id",
            ),
            (
                Config {
                    firmware_prefix: "FT".into(),
                    ..d()
                },
                "firmware_prefix",
            ),
            (
                Config {
                    firmware_prefix: "F\u{e9}S".into(),
                    ..d()
                },
                "firmware_prefix",
            ),
            (
                Config {
                    serial_prefix: "ABCD".into(),
                    ..d()
                },
                "serial_prefix",
            ),
            (
                Config {
                    jam_min_ff_bytes: 0,
                    ..d()
                },
                "jam_min_ff_bytes",
            ),
            (
                Config {
                    jam_min_ff_bytes: 51,
                    ..d()
                },
                "jam_min_ff_bytes",
            ),
            (
                Config {
                    modbus_gap_timeout_us: 1_000_001,
                    ..d()
                },
                "modbus_gap_timeout_us",
            ),
            (
                Config {
                    sensor: fast,
                    ..d()
                },
                "sensor.sample_rate_hz",
            ),
            (
                Config {
                    sensor: broken,
                    ..d()
                },
                "sensor.noise_std_force_n",
            ),
        ];
        for (cfg, field) in cases {
            match cfg.validate() {
                Err(sensor::ConfigError::OutOfBounds { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{field}: expected OutOfBounds, got {other:?}"),
            }
            assert!(Ft300::new(&cfg, Rng::seed_from_u64(0)).is_err());
        }
        assert!(d().validate().is_ok());
        let parsed: Config =
            toml::from_str("slave_id = 9\n[sensor]\nsample_rate_hz = 100.0").unwrap();
        assert!(parsed.validate().is_ok());
        assert!(toml::from_str::<Config>("slave = 9").is_err());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(128))]

        #[test]
        fn any_byte_sequence_leaves_a_recoverable_sensor(
            chunks in proptest::collection::vec(
                (proptest::collection::vec(
                    prop_oneof![any::<u8>(), Just(0xFFu8), Just(0x09u8), Just(0x03u8), Just(0x10u8)],
                    0..40,
                ), 0u64..5_000_000, any::<bool>()),
                0..40,
            ),
            start_streaming in any::<bool>(),
        ) {
            let cfg = Config { stream_at_boot: start_streaming, ..Config::default() };
            let mut dev = Ft300::new(&cfg, Rng::seed_from_u64(3)).unwrap();
            let mut now = SimTime::ZERO;
            let mut sink = [0u8; 64];
            for (bytes, dt_ns, drain_now) in &chunks {
                now = SimTime(now.as_nanos() + dt_ns);
                dev.handle_rx(now, bytes);
                dev.handle_tick(now);
                if *drain_now { while dev.poll_tx(&mut sink) > 0 {} }
                prop_assert!(dev.rx_pending() < MODBUS_RTU_MAX_FRAME);
                prop_assert!(dev.tx_pending() <= TX_CAPACITY);
                prop_assert!(dev.ff_run < cfg.jam_min_ff_bytes);
            }
            // The driver's recovery: jam, wait, probe. It must always work.
            now = now + Duration::from_millis(1);
            dev.handle_rx(now, &[0xFF; 50]);
            prop_assert_eq!(dev.mode(), Mode::Modbus);
            now = now + Duration::from_millis(100);
            dev.handle_tick(now);
            while dev.poll_tx(&mut sink) > 0 {}
            dev.handle_rx(now, &fc03_request(9, 500, 1));
            let mut reply = [0u8; 16];
            let n = dev.poll_tx(&mut reply);
            let mut expected = [0u8; 16];
            let m = fc03_response(9, &[0x4654], &mut expected).unwrap();
            prop_assert_eq!(&reply[..n], &expected[..m]);
        }
    }
}
