//! The bodies of the fuzz targets: one function per decoder of untrusted bytes, each taking
//! arbitrary bytes and feeding them to the decoder the way its link would.
//!
//! This one file is shared by two crates. The `hilbench-fuzz` crate (`fuzz/`, built with
//! `cargo fuzz` on nightly) wraps each function in a libFuzzer target, and the root crate's
//! `tests/decoders_never_panic.rs` includes it with `#[path]` and runs every function as a
//! proptest on stable, so a normal `cargo test` replays the same bodies on random bytes and on
//! the committed seed corpora. It therefore uses only `hilbench` (and the `firmware_sim` it
//! re-exports) and the standard library.
//!
//! A body panics when the decoder panics or when one of the invariants it asserts breaks
//! (a decoded frame re-encodes to one that decodes the same, every frame in lands in exactly
//! one counter, physics stays finite, a device only sends frames its host decodes). Each
//! returns how many inputs the decoder accepted (frames, requests, replies, measurements), so a
//! test can check that a seed reaches past the first validity checks.
//!
//! Inputs that are a sequence of events (bytes arriving, time passing, frames on a bus) are
//! read with [`Ops`]: the first byte of each event selects its kind and the bytes after it are
//! its arguments. Frames the fuzzer could only reach by guessing a checksum (the arm's CRC-8)
//! have an event kind that computes the checksum, so the fuzzer explores what lies behind it.

use core::time::Duration;

use hilbench::firmware_sim;

use firmware_sim::Device;
use firmware_sim::arm::proto;
use firmware_sim::util::frame::{CanFrame, ExtendedId, StandardId};
use firmware_sim::util::time::SimTime;

/// A reader of event arguments: every read past the end gives `None`, which ends the run.
#[derive(Debug)]
pub struct Ops<'a> {
    rest: &'a [u8],
}

impl<'a> Ops<'a> {
    /// Reads events out of `data`.
    pub fn new(data: &'a [u8]) -> Self {
        Ops { rest: data }
    }

    /// The next byte.
    pub fn u8(&mut self) -> Option<u8> {
        let (&b, rest) = self.rest.split_first()?;
        self.rest = rest;
        Some(b)
    }

    /// The next two bytes, little-endian.
    pub fn u16(&mut self) -> Option<u16> {
        Some(u16::from_le_bytes([self.u8()?, self.u8()?]))
    }

    /// The next `n` bytes, or fewer at the end.
    pub fn take(&mut self, n: usize) -> &'a [u8] {
        let (head, rest) = self.rest.split_at(n.min(self.rest.len()));
        self.rest = rest;
        head
    }

    /// Exactly `N` bytes, zero-padded at the end of the input.
    pub fn array<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        let head = self.take(N);
        out[..head.len()].copy_from_slice(head);
        out
    }

    /// A time step of 0 to 12.75 ms in 50 us steps: at least one DSP cycle and status report
    /// of the arm (10 ms), short enough that an event costs little simulated time.
    pub fn step(&mut self) -> Option<Duration> {
        Some(Duration::from_micros(50 * u64::from(self.u8()?)))
    }

    /// A raw classic CAN frame: a flags byte (bit 0 extended, bit 1 remote, bits 4-7 the
    /// length, at most 8), the identifier (2 bytes, or 4 when extended, little-endian, masked
    /// to 11 or 29 bits), then the data.
    pub fn raw_frame(&mut self) -> Option<CanFrame> {
        let flags = self.u8()?;
        let len = usize::from(flags >> 4).min(8);
        let remote = flags & 2 != 0;
        if flags & 1 != 0 {
            let id = ExtendedId::new(u32::from_le_bytes(self.array::<4>()) & 0x1FFF_FFFF)?;
            if remote {
                CanFrame::new_remote(id, len)
            } else {
                CanFrame::new(id, self.take(len))
            }
        } else {
            let id = StandardId::new(self.u16()? & 0x7FF)?;
            if remote {
                CanFrame::new_remote(id, len)
            } else {
                CanFrame::new(id, self.take(len))
            }
        }
    }

    /// An arm frame with a correct CRC: a selector byte (bit 7 status range, else command
    /// range; bits 0-3 the id offset), then payload bytes 0-6; byte 7 is the CRC.
    pub fn arm_frame(&mut self) -> Option<CanFrame> {
        let sel = self.u8()?;
        let first = if sel & 0x80 != 0 {
            proto::STATUS_ID_FIRST
        } else {
            proto::COMMAND_ID_FIRST
        };
        let id = first + u16::from(sel & 0x0F);
        let mut d = [0u8; 8];
        d[..7].copy_from_slice(&self.array::<7>());
        d[7] = proto::frame_crc(id, &d[..7]);
        CanFrame::standard(id, &d)
    }

    /// A frame on a NETCANOEM board's id block at `base`: a selector byte (bits 0-3 the opcode,
    /// bits 4-7 the length, at most 8), then the data.
    pub fn netcanoem_frame(&mut self, base: u8) -> Option<CanFrame> {
        let sel = self.u8()?;
        let id = (u16::from(base & 0x7F) << 4) | u16::from(sel & 0x0F);
        let len = usize::from(sel >> 4).min(8);
        CanFrame::standard(id, self.take(len))
    }
}

/// `now + step`.
fn later(now: SimTime, step: Duration) -> SimTime {
    now.saturating_add(step)
}

// ---------------------------------------------------------------------------------------------
// SLCAN

/// SLCAN, the line reader and the frame decoder (host side, what an adapter sends): bytes are
/// split into lines and every line is decoded. Each decoded frame is encoded again, with its
/// timestamp, and must decode to the same frame; the reader must count every terminator as a
/// line and never hold more than its capacity. Returns the frames decoded.
pub fn slcan_line(data: &[u8]) -> u64 {
    use hilbench::can::slcan::{
        LINE_CAPACITY, LineEnd, LineReader, MAX_FRAME_LEN, TIMESTAMP_WRAP_MS, decode_frame,
        encode_frame, encoded_len,
    };
    let mut reader = LineReader::new();
    let mut terminators = 0u64;
    let mut frames = 0u64;
    for &b in data {
        if b == b'\r' || b == 0x07 {
            terminators += 1;
        }
        let end = reader.push(b);
        assert!(
            reader.pending() <= LINE_CAPACITY,
            "the reader holds at most its capacity"
        );
        if end != Some(LineEnd::Cr) {
            continue;
        }
        let line = reader.line();
        assert!(line.len() <= LINE_CAPACITY);
        let Ok(decoded) = decode_frame(line) else {
            continue;
        };
        frames += 1;
        let ts = decoded.timestamp_ms;
        let mut buf = [0u8; MAX_FRAME_LEN];
        let n = encode_frame(&decoded.frame, ts, &mut buf).expect("MAX_FRAME_LEN always suffices");
        assert_eq!(n, encoded_len(&decoded.frame, ts.is_some()));
        let again = decode_frame(&buf[..n]).expect("an encoded frame decodes");
        assert_eq!(again.frame, decoded.frame, "line {line:?}");
        assert_eq!(again.timestamp_ms, ts.map(|t| t % TIMESTAMP_WRAP_MS));
    }
    assert_eq!(reader.lines(), terminators, "every CR and BEL ends a line");
    frames
}

/// SLCAN, the adapter's command parser (device side, what a host sends): bytes arrive in pieces
/// whose sizes the input picks, replies and frames for the bus are drained. Every line is
/// answered exactly once (`ok_replies + bel_replies == lines`), and every frame the host sent
/// is looped back to it, which must fit [`MAX_FRAME_LEN`](hilbench::can::slcan::MAX_FRAME_LEN)
/// bytes. Returns the frames the host got onto the bus.
pub fn slcan_adapter(data: &[u8]) -> u64 {
    use hilbench::can::slcan::{Adapter, AdapterConfig, AdapterState, MAX_FRAME_LEN};
    let mut adapter = Adapter::new(&AdapterConfig::default()).expect("the default config is valid");
    let mut ops = Ops::new(data);
    let mut now = SimTime::ZERO;
    let mut frames = 0u64;
    let mut reply = [0u8; 64];
    while let Some(len) = ops.u8() {
        now = later(now, Duration::from_millis(1));
        adapter.handle_bytes(now, ops.take(usize::from(len % 32) + 1));
        while adapter.poll_reply(&mut reply) > 0 {}
        while let Some(frame) = adapter.poll_frame() {
            frames += 1;
            let mut line = [0u8; MAX_FRAME_LEN];
            let n = adapter.encode_rx_frame(now, &frame, &mut line);
            if adapter.state() == AdapterState::Closed {
                assert_eq!(n, 0, "a closed channel sends nothing to the host");
            } else {
                assert!(n > 0, "MAX_FRAME_LEN bytes suffice for {frame:?}");
            }
        }
        let s = adapter.status();
        assert_eq!(s.ok_replies + s.bel_replies, s.lines, "one answer per line");
    }
    frames
}

/// SLCAN, the client's reply parser (host side, what an adapter answers): the client opens the
/// channel and sends a frame or asks for flags, version or serial number as the input says,
/// then takes the input's bytes as the adapter's answers. Every line is handled or counted bad
/// (`lines == lines_handled + bad_lines`). Returns the frames received.
pub fn slcan_client(data: &[u8]) -> u64 {
    use hilbench::can::slcan::{Client, ClientConfig};
    let mut client = Client::new(&ClientConfig::default()).expect("the default config is valid");
    client
        .open()
        .expect("a new client has room for the open sequence");
    let mut ops = Ops::new(data);
    let mut now = SimTime::ZERO;
    let mut frames = 0u64;
    let mut out = [0u8; 256];
    while let Some(op) = ops.u8() {
        now = later(now, Duration::from_millis(1));
        match op % 8 {
            0 => {
                if let Some(f) = ops.raw_frame() {
                    // Refused while closed or when the queue is full: both are fine here.
                    let _ = client.send(&f);
                }
            }
            1 => {
                let _ = client.request_flags();
                let _ = client.request_version();
                let _ = client.request_serial_number();
            }
            2 => client.reset(),
            3 => {
                let _ = client.open();
            }
            _ => client.handle_bytes(now, ops.take(usize::from(op >> 3) + 1)),
        }
        while client.poll_transmit(&mut out) > 0 {}
        while client.poll_frame().is_some() {
            frames += 1;
        }
        let s = client.status();
        assert_eq!(
            s.lines,
            s.lines_handled + s.bad_lines,
            "every line handled or bad"
        );
    }
    frames
}

// ---------------------------------------------------------------------------------------------
// cannelloni

/// cannelloni, the UDP packet parser: the header, then the frames it announces. Every frame
/// read is delivered by the receiver too, and the frames re-encoded into a packet parse back
/// unchanged and without errors. Returns the frames read.
pub fn cannelloni_packet(data: &[u8]) -> u64 {
    use hilbench::can::cannelloni::{Packet, Receiver, encode_packet};
    let Ok(packet) = Packet::parse(data) else {
        return 0;
    };
    let mut frames = Vec::new();
    let mut items = 0usize;
    for item in packet.frames() {
        items += 1;
        if let Ok(f) = item {
            frames.push(f);
        }
    }
    assert!(
        items <= usize::from(packet.count()) + 1,
        "at most one item per announced frame, and one last error"
    );
    let mut receiver = Receiver::new();
    let mut delivered = Vec::new();
    let n = receiver
        .handle_packet(data, |f| delivered.push(f))
        .expect("the header parsed once");
    assert_eq!(usize::from(n), frames.len());
    assert_eq!(
        delivered, frames,
        "the receiver delivers what the parser reads"
    );
    let mut buf = vec![0u8; 5 + 13 * frames.len()];
    let len = encode_packet(packet.seq(), &frames, &mut buf).expect("the buffer fits");
    let again = Packet::parse(&buf[..len]).expect("an encoded packet parses");
    assert_eq!(again.seq(), packet.seq());
    let back: Vec<CanFrame> = again
        .frames()
        .map(|r| r.expect("an encoded frame decodes"))
        .collect();
    assert_eq!(back, frames);
    frames.len() as u64
}

/// cannelloni, the TCP stream decoder: once with the handshake expected, once without, the
/// bytes in pieces of 1 to 8. Nothing comes out after the decoder failed, the counters match
/// what came out, and every frame re-encoded decodes to itself. Returns the frames decoded.
pub fn cannelloni_stream(data: &[u8]) -> u64 {
    use hilbench::can::cannelloni::{StreamDecoder, encode_frame};
    let mut total = 0u64;
    for mut decoder in [StreamDecoder::new(), StreamDecoder::without_handshake()] {
        let mut frames = 0u64;
        let mut results = 0u64;
        let mut after_failure = 0u64;
        let mut rest = data;
        while !rest.is_empty() {
            let n = usize::from(rest[0] % 8) + 1;
            let (chunk, tail) = rest.split_at(n.min(rest.len()));
            rest = tail;
            let failed = decoder.is_failed();
            decoder.feed(chunk, |r| {
                results += 1;
                if failed {
                    after_failure += 1;
                }
                if let Ok(f) = r {
                    frames += 1;
                    let mut buf = [0u8; 13];
                    let len = encode_frame(&f, &mut buf).expect("13 bytes fit a classic frame");
                    let mut check = StreamDecoder::without_handshake();
                    let mut back = Vec::new();
                    check.feed(&buf[..len], |r| back.push(r));
                    assert_eq!(back, vec![Ok(f)], "a re-encoded frame decodes to itself");
                }
            });
        }
        assert_eq!(after_failure, 0, "a failed decoder yields nothing");
        let s = decoder.status();
        assert_eq!(s.frames, frames);
        assert!(s.frames + s.fd_frames + s.error_frames + s.bad_frames <= results);
        total += frames;
    }
    total
}

// ---------------------------------------------------------------------------------------------
// Robotiq FT 300

/// FT 300, the host's stream decoder: bytes in, frames out. A decoded frame re-encodes to a
/// frame that decodes to the same counts, and the decoder never holds a whole frame. Every
/// 16-byte window is also given to the one-frame decoder. Returns the frames decoded.
pub fn ft300_stream(data: &[u8]) -> u64 {
    use firmware_sim::ft::ft300::{
        STREAM_FRAME_LEN, StreamDecoder, decode_stream_frame, encode_stream_frame,
    };
    let mut decoder = StreamDecoder::new();
    let mut frames = 0u64;
    for &b in data {
        if let Some(counts) = decoder.push(b) {
            frames += 1;
            let again = decode_stream_frame(&encode_stream_frame(&counts));
            assert_eq!(again, Ok(counts));
        }
        assert!(decoder.pending() < STREAM_FRAME_LEN);
    }
    assert_eq!(decoder.frames(), frames);
    for window in data.windows(STREAM_FRAME_LEN) {
        let frame: &[u8; STREAM_FRAME_LEN] = window.try_into().expect("a 16-byte window");
        if let Ok(counts) = decode_stream_frame(frame) {
            assert_eq!(
                &encode_stream_frame(&counts),
                frame,
                "decode then encode is identity"
            );
        }
    }
    frames
}

/// FT 300, the device's Modbus request parser and its stream: the host's bytes arrive in
/// pieces at times the input picks, the load changes, and replies are drained. The receive
/// buffer never fills up and the transmit buffer stays bounded. Returns the requests served.
pub fn ft300_device(data: &[u8]) -> u64 {
    use firmware_sim::Wrench;
    use firmware_sim::ft::ft300::{Config, Ft300, MODBUS_RTU_MAX_FRAME};
    use firmware_sim::util::rng::Rng;
    let mut ft =
        Ft300::new(&Config::default(), Rng::seed_from_u64(1)).expect("the default is valid");
    let mut ops = Ops::new(data);
    let mut now = SimTime::ZERO;
    let mut out = [0u8; 64];
    while let Some(op) = ops.u8() {
        match op % 4 {
            0 => {
                let Some(step) = ops.step() else { break };
                now = later(now, step);
                ft.handle_tick(now);
            }
            1 => {
                let raw: [u8; 12] = ops.array();
                let mut w = Wrench::zero();
                for i in 0..3 {
                    w.force_n[i] = f64::from(i16::from_le_bytes([raw[2 * i], raw[2 * i + 1]]));
                    w.torque_nm[i] =
                        f64::from(i16::from_le_bytes([raw[6 + 2 * i], raw[7 + 2 * i]])) / 100.0;
                }
                ft.set_load(&w);
            }
            _ => ft.handle_rx(now, ops.take(usize::from(op >> 2) + 1)),
        }
        assert!(
            ft.rx_pending() < MODBUS_RTU_MAX_FRAME,
            "a request never fills the buffer"
        );
        assert!(ft.tx_pending() <= 512);
        while ft.poll_tx(&mut out) > 0 {}
    }
    ft.status().requests_served
}

/// FT 300, the host's client: start-up, Modbus replies, the stream and taring, with the
/// input's bytes as what the sensor sends and time advancing as the input says. The reply
/// decoders also get each piece of bytes as a reply. A published measurement is finite.
/// Returns the measurements published.
pub fn ft300_client(data: &[u8]) -> u64 {
    use firmware_sim::ft::ft300::{SLAVE_ID, decode_fc03_response, decode_fc16_echo};
    use hilbench::control::clients::ft300::{Client, ClientConfig};
    let mut ops = Ops::new(data);
    let config = match ops.u8().unwrap_or(0) % 3 {
        0 => ClientConfig::default(),
        1 => ClientConfig {
            tare_samples: 1,
            silence_ms: 10,
            ..ClientConfig::default()
        },
        _ => ClientConfig {
            tare_samples: 0,
            silence_ms: 10,
            retries: 0,
            ..ClientConfig::default()
        },
    };
    let mut client = Client::new(&config).expect("the configs are valid");
    let mut now = SimTime::ZERO;
    let mut out = [0u8; 64];
    let mut registers = [0u16; 125];
    client.handle_tick(now);
    while let Some(op) = ops.u8() {
        match op % 8 {
            0 => {
                now = later(now, Duration::from_millis(u64::from(op >> 3) * 4));
                client.handle_tick(now);
            }
            1 => {
                let _ = client.begin_tare();
            }
            2 if op == 2 => client.restart(),
            2 => client.begin_stop(),
            _ => {
                let bytes = ops.take(usize::from(op >> 3) + 1);
                let _ = decode_fc03_response(SLAVE_ID, bytes, &mut registers);
                let _ = decode_fc16_echo(SLAVE_ID, bytes);
                client.handle_rx(now, bytes);
            }
        }
        while client.poll_tx(&mut out) > 0 {}
        if let Some(m) = client.latest() {
            assert!(m.wrench_tool.is_finite() && m.raw.is_finite(), "{m:?}");
        }
    }
    client.counters().stream_frames
}

// ---------------------------------------------------------------------------------------------
// ATI NETCANOEM

/// NETCANOEM, the board's request handler (device side): arbitrary frames, frames on the
/// board's id block, load changes and time steps. Every frame on the board's block is served,
/// counted invalid or dropped while it reboots (exactly one of the three), and every reply
/// decodes as a response of the board. Returns the requests served.
pub fn netcanoem_device(data: &[u8]) -> u64 {
    use firmware_sim::Wrench;
    use firmware_sim::ft::netcanoem::{Config, NetCanOem, Request, Response};
    use firmware_sim::util::rng::Rng;
    let mut board =
        NetCanOem::new(&Config::default(), Rng::seed_from_u64(1)).expect("the default is valid");
    let mut ops = Ops::new(data);
    let mut now = SimTime::ZERO;
    let mut on_block = 0u64;
    while let Some(op) = ops.u8() {
        let frame = match op % 4 {
            0 => {
                let Some(step) = ops.step() else { break };
                now = later(now, step);
                board.handle_tick(now);
                None
            }
            1 => {
                let raw: [u8; 6] = ops.array();
                let mut w = Wrench::zero();
                for i in 0..3 {
                    w.force_n[i] = f64::from(i8::from_le_bytes([raw[i]])) * 4.0;
                    w.torque_nm[i] = f64::from(i8::from_le_bytes([raw[3 + i]])) / 16.0;
                }
                board.set_load(&w);
                None
            }
            2 => ops.raw_frame(),
            _ => ops.netcanoem_frame(board.base_id()),
        };
        if let Some(f) = frame {
            if !matches!(Request::from_frame(board.base_id(), &f), Ok(None)) {
                on_block += 1;
            }
            board.handle_frame(now, &f);
        }
        while let Some(reply) = board.poll_transmit() {
            let r = Response::from_frame(board.base_id(), &reply);
            assert!(matches!(r, Ok(Some(_))), "{reply:?} is a response: {r:?}");
        }
        let s = board.status();
        assert_eq!(
            s.requests_served + s.invalid_frames() + s.dropped_while_resetting,
            on_block,
            "every frame on the board's block lands in one counter"
        );
    }
    board.status().requests_served
}

/// NETCANOEM, the bench's client: start-up, READ_SG pairing, taring, with the input's frames as
/// what comes back from the bus and time advancing as the input says. Every frame the client
/// sends is a valid request to its board, and a published measurement is finite. Returns the
/// readings paired.
pub fn netcanoem_client(data: &[u8]) -> u64 {
    use firmware_sim::ft::netcanoem::Request;
    use hilbench::control::clients::netcanoem::{Client, ClientConfig};
    let mut ops = Ops::new(data);
    let sel = ops.u8().unwrap_or(0);
    let config = ClientConfig {
        tare_samples: [0, 1, 2, 200][usize::from(sel & 3)],
        tare_at_start: sel & 4 == 0,
        max_in_flight: u32::from((sel >> 3) & 3) + 1,
        ..ClientConfig::default()
    };
    let base = config.base_id;
    let mut client = Client::new(&config).expect("the configs are valid");
    let mut now = SimTime::ZERO;
    while let Some(op) = ops.u8() {
        match op % 4 {
            0 => {
                let Some(step) = ops.step() else { break };
                now = later(now, step);
                client.request_sample(now);
            }
            1 => {
                if op == 1 {
                    client.restart();
                } else {
                    let _ = client.begin_tare();
                }
            }
            2 => {
                if let Some(f) = ops.raw_frame() {
                    client.handle_frame(now, &f);
                }
            }
            _ => {
                if let Some(f) = ops.netcanoem_frame(base) {
                    client.handle_frame(now, &f);
                }
            }
        }
        while let Some(f) = client.poll_transmit(now) {
            assert!(
                matches!(Request::from_frame(base, &f), Ok(Some(_))),
                "{f:?} is a request"
            );
        }
        if let Some(m) = client.latest() {
            assert!(m.wrench_tool.is_finite() && m.raw.is_finite(), "{m:?}");
        }
    }
    client.counters().samples
}

// ---------------------------------------------------------------------------------------------
// The arm

/// Time steps and frames for a CAN device, read from `ops`: a tick, a raw frame, or an arm
/// frame with a correct CRC. `extra` reads further event kinds (selector `op >> 2`); it returns
/// a frame to deliver, or `None`.
fn can_event(
    ops: &mut Ops<'_>,
    now: &mut SimTime,
    mut extra: impl FnMut(&mut Ops<'_>, u8) -> Option<CanFrame>,
) -> Option<Option<CanFrame>> {
    let op = ops.u8()?;
    Some(match op % 4 {
        0 => {
            *now = later(*now, ops.step()?);
            None
        }
        1 => ops.raw_frame(),
        2 => ops.arm_frame(),
        _ => extra(ops, op >> 2),
    })
}

/// The arm, its firmware handling command frames (device side): raw frames, frames with a
/// correct CRC (twists, control requests, status frames it must refuse) and time steps. Every
/// frame lands in exactly one counter, the joints stay finite and inside their limits, the
/// FIFO within its depth, and every frame the arm sends decodes as a status frame. Returns the
/// frames accepted.
pub fn arm_device(data: &[u8]) -> u64 {
    use firmware_sim::arm::chain::{Chain, MICO_READY_Q};
    use firmware_sim::arm::firmware::{Config, Firmware};
    let config = Config {
        q0_rad: MICO_READY_Q,
        ..Config::default()
    };
    let mut arm = Firmware::new(config.clone(), Chain::mico()).expect("the config is valid");
    let mut ops = Ops::new(data);
    let mut now = SimTime::ZERO;
    let mut fed = 0u64;
    while let Some(event) = can_event(&mut ops, &mut now, |ops, _| ops.arm_frame()) {
        match event {
            Some(f) => {
                fed += 1;
                arm.handle_frame(now, &f);
            }
            None => arm.handle_tick(now),
        }
        while let Some(f) = arm.poll_transmit() {
            check_status_frame(&f);
        }
        assert_eq!(arm.counters().frames_total(), fed, "one counter per frame");
        assert!(arm.fifo_len() <= config.fifo_depth);
        check_joints(&arm.q_rad(), &arm.qdot_radps(), &config);
    }
    arm.counters().frames_accepted
}

/// A frame the arm sent: it must decode, and be one of the status kinds.
fn check_status_frame(f: &CanFrame) {
    match proto::Frame::decode(f) {
        Ok(d) => assert!(
            !d.message.kind().is_command(),
            "the arm sent a command {f:?}"
        ),
        Err(e) => panic!("the arm sent {f:?}, which does not decode: {e}"),
    }
}

/// Joint angles and speeds are finite and joints 2 and 3 inside their limits (to 1e-9 rad).
fn check_joints<Q, D>(q: &Q, qdot: &D, config: &firmware_sim::arm::firmware::Config)
where
    Q: core::ops::Index<usize, Output = f64>,
    D: core::ops::Index<usize, Output = f64>,
{
    for i in 0..6 {
        assert!(
            q[i].is_finite() && qdot[i].is_finite(),
            "joint {i}: {} {}",
            q[i],
            qdot[i]
        );
    }
    for (i, [lo, hi]) in [(1, config.joint2_limits_rad), (2, config.joint3_limits_rad)] {
        assert!(
            q[i] >= lo - 1e-9 && q[i] <= hi + 1e-9,
            "joint {} at {} rad, outside [{lo}, {hi}]",
            i + 1,
            q[i]
        );
    }
}

/// The arm, the bench's client decoding status frames (host side): raw frames, status frames
/// with a correct CRC, twist commands (finite or not) and control requests, and time steps.
/// Every frame the client sends decodes as a command, and a published state is finite.
/// Returns the complete status reports assembled.
pub fn arm_client(data: &[u8]) -> u64 {
    use firmware_sim::Twist;
    use firmware_sim::arm::proto::ControlRequest;
    use hilbench::control::clients::arm::{Client, ClientConfig};
    let mut ops = Ops::new(data);
    let sel = ops.u8().unwrap_or(0);
    let config = ClientConfig {
        enable_at_start: sel & 1 == 0,
        command_rate_hz: if sel & 2 == 0 { 100.0 } else { 1000.0 },
        ..ClientConfig::default()
    };
    let mut client = Client::new(config, Duration::from_millis(1)).expect("the config is valid");
    let mut now = SimTime::ZERO;
    loop {
        let event = can_event(&mut ops, &mut now, |ops, sel| {
            match sel % 4 {
                0 => {
                    let raw: [u8; 13] = ops.array();
                    let mut t = Twist::zero();
                    for i in 0..3 {
                        let v = |k: usize| f64::from(i16::from_le_bytes([raw[k], raw[k + 1]]));
                        t.linear_mps[i] = v(2 * i) * 1e-4;
                        t.angular_radps[i] = v(6 + 2 * i) * 1e-3;
                    }
                    match raw[12] % 8 {
                        0 => t.linear_mps[0] = f64::NAN,
                        1 => t.angular_radps[2] = f64::INFINITY,
                        2 => t.linear_mps[1] = 4.0,
                        _ => {}
                    }
                    let finite_in_range = t.is_finite()
                        && t.linear_mps.iter().all(|v| v.abs() <= 3.2767)
                        && t.angular_radps.iter().all(|v| v.abs() <= 32.767);
                    let r = client.set_twist(&t);
                    assert_eq!(r.is_ok(), finite_in_range, "{t:?}: {r:?}");
                }
                1 => client.command_zero(),
                2 => {
                    if let Some(req) = ops.u8().and_then(ControlRequest::from_raw) {
                        client.request(req);
                    }
                }
                _ => {
                    // A status frame with a correct CRC, the kind the arm sends.
                    let offset = ops.u8()? % 7;
                    let id = proto::STATUS_ID_FIRST + u16::from(offset);
                    let mut d = [0u8; 8];
                    d[..7].copy_from_slice(&ops.array::<7>());
                    d[7] = proto::frame_crc(id, &d[..7]);
                    return CanFrame::standard(id, &d);
                }
            }
            None
        });
        let Some(event) = event else { break };
        if let Some(f) = event {
            client.handle_frame(now, &f);
        }
        while let Some(f) = client.poll_transmit(now) {
            match proto::Frame::decode(&f) {
                Ok(d) => assert!(d.message.kind().is_command(), "the client sent {f:?}"),
                Err(e) => panic!("the client sent {f:?}, which does not decode: {e}"),
            }
        }
        let s = client.state();
        if s.complete {
            assert!(
                s.q_rad
                    .iter()
                    .chain(s.qdot_radps.iter())
                    .all(|v| v.is_finite())
            );
            assert!(
                s.tool_twist_base.is_finite() && s.tool_twist_tool.is_finite(),
                "{s:?}"
            );
        }
    }
    client.counters().reports_complete
}

// ---------------------------------------------------------------------------------------------
// The whole device

/// The `Rig` (arm firmware, NETCANOEM firmware, plant) driven by arbitrary event sequences:
/// raw frames, arm frames with a correct CRC, requests on the sensor's id block, and time
/// steps. Invariants after every event: the rig counts every frame it was given and the arm
/// every frame routed to it; the physics (joints, pose, twist, contact wrench) is finite and
/// the joints inside their limits; every frame the rig sends decodes as an arm status frame or
/// a response of the sensor board. Returns the ticks that ended with the tool in contact.
pub fn rig_frames(data: &[u8]) -> u64 {
    use firmware_sim::ft::netcanoem::Response;
    use firmware_sim::rig::{Config, Rig};
    let config = Config::default();
    let mut rig = Rig::new(&config, 1).expect("the default config is valid");
    let base = config.netcanoem.base_id;
    let mut ops = Ops::new(data);
    let mut now = SimTime::ZERO;
    let (mut fed, mut to_arm, mut in_contact) = (0u64, 0u64, 0u64);
    while let Some(event) = can_event(&mut ops, &mut now, |ops, _| ops.netcanoem_frame(base)) {
        match event {
            Some(f) => {
                fed += 1;
                if f.standard_id().is_some_and(proto::is_arm_id) {
                    to_arm += 1;
                }
                rig.handle_frame(now, &f);
            }
            None => {
                rig.handle_tick(now);
                in_contact += u64::from(rig.truth().contact.in_contact);
            }
        }
        while let Some(f) = rig.poll_transmit() {
            if f.standard_id().is_some_and(proto::is_arm_id) {
                check_status_frame(&f);
            } else {
                let r = Response::from_frame(rig.netcanoem().base_id(), &f);
                assert!(
                    matches!(r, Ok(Some(_))),
                    "{f:?} is a sensor response: {r:?}"
                );
            }
        }
        assert_eq!(rig.counters().frames_in, fed);
        assert_eq!(
            rig.arm_counters().frames_total(),
            to_arm,
            "one arm counter per frame"
        );
        let t = rig.truth();
        check_joints(&t.q_rad, &t.qdot_radps, &config.arm);
        let p = &t.pose_base;
        assert!(
            p.translation.vector.iter().all(|v| v.is_finite())
                && p.rotation.coords.iter().all(|v| v.is_finite()),
            "pose {p:?}"
        );
        assert!(t.twist_base.is_finite(), "twist {:?}", t.twist_base);
        assert!(
            t.contact.wrench_sensor.is_finite(),
            "contact {:?}",
            t.contact
        );
    }
    in_contact
}

// ---------------------------------------------------------------------------------------------
// Scenario files

/// The scenario loader: text is refused with an error or loads. A loaded scenario written
/// back out with `to_toml` loads again to the same scenario, and its rig configuration is
/// built or refused with an error. Returns 1 when the text loaded.
pub fn scenario_toml(data: &[u8]) -> u64 {
    use hilbench::Scenario;
    let Ok(text) = core::str::from_utf8(data) else {
        return 0;
    };
    let Ok(loaded) = Scenario::from_toml_str(text, "fuzz.toml") else {
        return 0;
    };
    let written = loaded.scenario.to_toml();
    let again = Scenario::from_toml_str(&written, "written.toml")
        .unwrap_or_else(|e| panic!("a written scenario loads again: {e}\n{written}"));
    assert_eq!(
        again.scenario, loaded.scenario,
        "the round trip keeps the scenario"
    );
    let _ = loaded.scenario.rig_config();
    1
}
