//! Frame encode and decode of every wire protocol the bench speaks, one group per protocol.
//!
//! - `arm`: the Mico arm protocol (`firmware_sim` arm frames, CRC-8 in byte 7): a twist
//!   command pair (`ARM_TWIST_LIN` + `ARM_TWIST_ANG`, the host's command every 10 ms)
//!   encoded and decoded, and an `ARM_STATUS` frame encoded and decoded.
//! - `netcanoem`: the ATI NETCANOEM board: the READ_SG request encoded, its two reply frames
//!   decoded into the status word and six gauges, the gauges turned into a wrench through
//!   the calibration matrix, and the host client's whole per-tick path (request, both
//!   replies, calibration, tool transform) once it is running.
//! - `ft300`: the Robotiq FT 300 serial stream: a wrench to counts and a 16-byte frame
//!   (CRC-16/MODBUS), one frame's header and CRC check, the byte-wise stream decoder, and the
//!   host client taking one frame's 16 bytes once it is streaming.
//! - `slcan`: a classic 8-byte frame to its ASCII line (with and without the adapter's
//!   timestamp) and a line parsed back, also byte by byte through the line reader.
//! - `cannelloni`: a UDP packet of N classic 8-byte frames (N = 1, 9 = one tick's traffic,
//!   100) encoded and decoded by the receiver.
//!
//! The payloads are those of a tool pressing a surface with 5 N. Every case is checked to
//! round-trip before it is timed.
//!
//! ```text
//! cargo bench --bench codec             # criterion, then a median table
//! cargo test --bench codec              # each case once, as a smoke test
//! ```

mod common;

use std::hint::black_box;
use std::time::Duration;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use hilbench::can::cannelloni;
use hilbench::can::slcan;
use hilbench::control::clients::ft300;
use hilbench::control::clients::netcanoem;
use hilbench::control::clients::netcanoem::FtClientState;
use hilbench::firmware_sim::arm::proto;
use hilbench::firmware_sim::arm::proto::AliveCounter;
use hilbench::firmware_sim::arm::proto::TwistFrame;
use hilbench::firmware_sim::arm::proto::encode_twist;
use hilbench::firmware_sim::device::Device;
use hilbench::firmware_sim::ft;
use hilbench::firmware_sim::ft::ft300::Ft300;
use hilbench::firmware_sim::ft::netcanoem::NetCanOem;
use hilbench::firmware_sim::ft::sensor;
use hilbench::firmware_sim::util::frame::CanFrame;
use hilbench::firmware_sim::util::rng::Rng;
use hilbench::firmware_sim::util::spatial::Twist;
use hilbench::firmware_sim::util::spatial::Wrench;
use hilbench::firmware_sim::util::time::SimTime;
use nalgebra::Vector3;

const BASE: u8 = 0x20;

/// What the sensor reads while the tool presses with 5 N (environment on tool).
fn contact_wrench() -> Wrench {
    Wrench {
        force_n: Vector3::new(0.21, -0.13, -5.02),
        torque_nm: Vector3::new(0.0041, -0.0063, 0.0007),
    }
}

/// A command the policy sends while aligning in contact (tool frame).
fn contact_twist() -> Twist {
    Twist {
        linear_mps: Vector3::new(0.0, 0.0012, -0.0008),
        angular_radps: Vector3::new(0.0082, -0.0126, 0.0),
    }
}

fn counter(v: u8) -> AliveCounter {
    AliveCounter::new(v).unwrap_or_else(|| unreachable!("0..=15"))
}

fn status_frame() -> proto::Frame {
    proto::Frame::new(
        proto::Message::Status(proto::Status {
            mode: proto::Mode::Ready,
            faults: proto::Faults::empty(),
            flags: proto::Flags::from_bits_truncate(0x10),
            rejected_crc: 0,
            rejected_counter: 1,
            rejected_format: 0,
        }),
        counter(5),
    )
}

fn frame(id: u16, data: &[u8]) -> CanFrame {
    CanFrame::standard(id, data).unwrap_or_else(|| unreachable!("11-bit id, at most 8 bytes"))
}

// ----------------------------------------------------------------------------------------
// arm protocol
// ----------------------------------------------------------------------------------------

fn bench_arm(c: &mut Criterion) {
    let twist = contact_twist();
    let pair = match encode_twist(&twist, TwistFrame::Tool, counter(3)) {
        Ok(p) => p,
        Err(e) => panic!("twist encode: {e}"),
    };
    for f in &pair {
        assert!(proto::Frame::decode(f).is_ok(), "twist frame must decode");
    }
    let status = status_frame();
    let status_can = match status.encode() {
        Ok(f) => f,
        Err(e) => panic!("status encode: {e}"),
    };
    assert_eq!(proto::Frame::decode(&status_can).ok(), Some(status));

    let mut g = c.benchmark_group("codec_arm");
    g.bench_function("twist_pair_encode", |b| {
        b.iter(|| encode_twist(black_box(&twist), TwistFrame::Tool, counter(3)))
    });
    g.bench_function("twist_pair_decode", |b| {
        b.iter(|| {
            let p = black_box(&pair);
            (proto::Frame::decode(&p[0]), proto::Frame::decode(&p[1]))
        })
    });
    g.bench_function("status_encode", |b| b.iter(|| black_box(&status).encode()));
    g.bench_function("status_decode", |b| {
        b.iter(|| proto::Frame::decode(black_box(&status_can)))
    });
    g.finish();
}

// ----------------------------------------------------------------------------------------
// ATI NETCANOEM
// ----------------------------------------------------------------------------------------

/// A NETCANOEM client that finished start-up against the emulated board (no tare), the
/// board loaded with the contact wrench, and the board's two READ_SG reply frames.
struct NetCanOemLink {
    client: netcanoem::Client,
    now: SimTime,
    reply: [CanFrame; 2],
    reading: ft::netcanoem::SgReading,
    calibration: ft::netcanoem::Calibration,
}

fn netcanoem_link() -> NetCanOemLink {
    let cfg = netcanoem::ClientConfig {
        tare_at_start: false,
        ..netcanoem::ClientConfig::default()
    };
    let mut client = netcanoem::Client::new(&cfg).unwrap_or_else(|e| panic!("client: {e}"));
    let board_cfg = ft::netcanoem::Config {
        sensor: sensor::Config::ideal(),
        ..ft::netcanoem::Config::default()
    };
    let mut board =
        NetCanOem::new(&board_cfg, Rng::seed_from_u64(1)).unwrap_or_else(|e| panic!("board: {e}"));
    board.set_load(&contact_wrench());
    let mut now = SimTime::ZERO;
    for _ in 0..2000 {
        if client.state() == FtClientState::Running {
            break;
        }
        client.request_sample(now);
        while let Some(f) = client.poll_transmit(now) {
            board.handle_frame(now, &f);
        }
        board.handle_tick(now);
        while let Some(f) = board.poll_transmit() {
            client.handle_frame(now, &f);
        }
        now = now + Duration::from_millis(1);
    }
    assert_eq!(client.state(), FtClientState::Running, "client start-up");
    board.handle_tick(now);
    let reading = board.latest_reading();
    let calibration = match client.calibration() {
        Some(c) => c.clone(),
        None => panic!("client has no calibration after start-up"),
    };
    NetCanOemLink {
        client,
        now,
        reply: reading.to_frames(BASE),
        reading,
        calibration,
    }
}

impl NetCanOemLink {
    /// The host's whole per-tick path: ask for a sample, take the READ_SG request, and
    /// handle both replies 1 ms later.
    fn tick(&mut self) {
        let now = self.now;
        self.client.request_sample(now);
        black_box(self.client.poll_transmit(now));
        self.client.handle_frame(now, &self.reply[0]);
        self.client.handle_frame(now, &self.reply[1]);
        self.now = now + Duration::from_millis(1);
    }
}

fn bench_netcanoem(c: &mut Criterion) {
    let mut link = netcanoem_link();
    let reply = link.reply;
    assert_eq!(
        ft::netcanoem::SgReading::from_frames(BASE, &reply[0], &reply[1]).ok(),
        Some(link.reading)
    );
    let before = link.client.counters().frames_rx;
    link.tick();
    assert_eq!(link.client.counters().frames_rx, before + 2);
    assert!(link.client.latest().is_some(), "client takes the reading");
    let gauges = link.reading.gauges;
    let bias = [0.0; 6];
    let cal = link.calibration.clone();

    let mut g = c.benchmark_group("codec_netcanoem");
    g.bench_function("read_sg_request_encode", |b| {
        b.iter(|| black_box(ft::netcanoem::Request::ReadSg).to_frame(BASE))
    });
    g.bench_function("sg_reply_decode", |b| {
        b.iter(|| {
            let r = black_box(&reply);
            ft::netcanoem::SgReading::from_frames(BASE, &r[0], &r[1])
        })
    });
    g.bench_function("gauges_to_wrench", |b| {
        b.iter(|| ft::netcanoem::wrench_from_gauges(black_box(&gauges), &bias, &cal))
    });
    g.bench_function("client_sample", |b| b.iter(|| link.tick()));
    g.finish();
}

// ----------------------------------------------------------------------------------------
// Robotiq FT 300
// ----------------------------------------------------------------------------------------

/// An FT 300 client that has reached streaming against the emulated sensor (no tare).
fn ft300_streaming() -> (ft300::Client, SimTime) {
    let cfg = ft300::ClientConfig {
        tare_at_start: false,
        ..ft300::ClientConfig::default()
    };
    let mut client = ft300::Client::new(&cfg).unwrap_or_else(|e| panic!("client: {e}"));
    let sensor_cfg = ft::ft300::Config {
        sensor: sensor::Config {
            sample_rate_hz: 100.0,
            ..sensor::Config::ideal()
        },
        ..ft::ft300::Config::default()
    };
    let mut sensor =
        Ft300::new(&sensor_cfg, Rng::seed_from_u64(1)).unwrap_or_else(|e| panic!("sensor: {e}"));
    let mut now = SimTime::ZERO;
    // The serial line at 19200 bit/s carries about 2 bytes per 1 ms tick each way.
    let mut buf = [0u8; 2];
    for _ in 0..5000 {
        if client.state() == FtClientState::Running {
            break;
        }
        client.handle_tick(now);
        let n = client.poll_tx(&mut buf);
        sensor.handle_rx(now, &buf[..n]);
        sensor.handle_tick(now);
        let m = sensor.poll_tx(&mut buf);
        client.handle_rx(now, &buf[..m]);
        now = now + Duration::from_millis(1);
    }
    assert_eq!(client.state(), FtClientState::Running, "FT 300 start-up");
    (client, now)
}

fn ft300_encode(w: &Wrench) -> [u8; ft::ft300::STREAM_FRAME_LEN] {
    ft::ft300::encode_stream_frame(&ft::ft300::counts_from_wrench(w).0)
}

fn bench_ft300(c: &mut Criterion) {
    let w = contact_wrench();
    let bytes = ft300_encode(&w);
    let counts = ft::ft300::counts_from_wrench(&w).0;
    assert_eq!(ft::ft300::decode_stream_frame(&bytes).ok(), Some(counts));
    let mut decoder = ft::ft300::StreamDecoder::new();
    let (mut client, mut now) = ft300_streaming();
    let before = client.counters().stream_frames;
    client.handle_rx(now, &bytes);
    assert_eq!(client.counters().stream_frames, before + 1);

    let mut g = c.benchmark_group("codec_ft300");
    g.throughput(Throughput::Bytes(ft::ft300::STREAM_FRAME_LEN as u64));
    g.bench_function("frame_encode", |b| b.iter(|| ft300_encode(black_box(&w))));
    g.bench_function("frame_decode", |b| {
        b.iter(|| ft::ft300::decode_stream_frame(black_box(&bytes)))
    });
    g.bench_function("stream_decoder_frame", |b| {
        b.iter(|| {
            let mut out = None;
            for &byte in black_box(&bytes) {
                out = decoder.push(byte).or(out);
            }
            out
        })
    });
    g.bench_function("client_frame", |b| {
        b.iter(|| {
            // One frame per 10 ms at the sensor's 100 Hz.
            now = now + Duration::from_millis(10);
            client.handle_rx(now, black_box(&bytes));
        })
    });
    g.finish();
    assert_eq!(client.counters().bad_crc_frames, 0);
}

// ----------------------------------------------------------------------------------------
// SLCAN
// ----------------------------------------------------------------------------------------

fn slcan_line_decode(reader: &mut slcan::LineReader, line: &[u8]) -> Option<CanFrame> {
    let mut out = None;
    for &byte in line {
        if let Some(slcan::LineEnd::Cr) = reader.push(byte) {
            out = slcan::decode_frame(reader.line()).ok().map(|f| f.frame);
        }
    }
    out
}

fn bench_slcan(c: &mut Criterion) {
    // The first READ_SG reply: status word and three gauges, 8 bytes.
    let f = frame(0x200, &[0x00, 0x00, 0x01, 0x2C, 0xFE, 0x71, 0x0B, 0x0D]);
    let mut line = [0u8; 32];
    let n = slcan::encode_frame(&f, None, &mut line).unwrap_or_else(|e| panic!("encode: {e}"));
    let line = line[..n].to_vec();
    assert_eq!(&line[..], b"t20080000012CFE710B0D\r");
    let mut line_ts = [0u8; 32];
    let n = slcan::encode_frame(&f, Some(12_345), &mut line_ts)
        .unwrap_or_else(|e| panic!("encode: {e}"));
    let line_ts = line_ts[..n].to_vec();
    assert_eq!(slcan::decode_frame(&line).map(|d| d.frame).ok(), Some(f));
    assert_eq!(
        slcan::decode_frame(&line_ts).map(|d| d.timestamp_ms).ok(),
        Some(Some(12_345))
    );
    let mut reader = slcan::LineReader::new();
    assert_eq!(slcan_line_decode(&mut reader, &line), Some(f));

    let mut g = c.benchmark_group("codec_slcan");
    let mut out = [0u8; 32];
    g.bench_function("encode", |b| {
        b.iter(|| slcan::encode_frame(black_box(&f), None, &mut out).map(|n| out[n - 1]))
    });
    g.bench_function("encode_timestamp", |b| {
        b.iter(|| slcan::encode_frame(black_box(&f), Some(12_345), &mut out).map(|n| out[n - 1]))
    });
    g.bench_function("decode", |b| {
        b.iter(|| slcan::decode_frame(black_box(&line)))
    });
    g.bench_function("decode_timestamp", |b| {
        b.iter(|| slcan::decode_frame(black_box(&line_ts)))
    });
    g.bench_function("line_reader_decode", |b| {
        b.iter(|| slcan_line_decode(&mut reader, black_box(&line)))
    });
    g.finish();
}

// ----------------------------------------------------------------------------------------
// cannelloni
// ----------------------------------------------------------------------------------------

/// Frame counts per packet: one frame, one tick's traffic (two READ_SG replies and seven arm
/// status frames), and a full batch.
const PACKET_FRAMES: [usize; 3] = [1, 9, 100];

fn tick_frames(n: usize) -> Vec<CanFrame> {
    (0..n)
        .map(|i| {
            let id = 0x180 + (i % 16) as u16;
            let b = i as u8;
            frame(id, &[b, 0x11, 0x22, 0x33, 0x44, 0x55, b ^ 0xA5, 0x77])
        })
        .collect()
}

fn bench_cannelloni(c: &mut Criterion) {
    let mut g = c.benchmark_group("codec_cannelloni");
    let mut rx = cannelloni::Receiver::new();
    for n in PACKET_FRAMES {
        let frames = tick_frames(n);
        let mut buf = vec![0u8; 2048];
        let len = cannelloni::encode_packet(0, &frames, &mut buf)
            .unwrap_or_else(|e| panic!("encode {n} frames: {e}"));
        let packet = buf[..len].to_vec();
        let mut got = Vec::new();
        let delivered = rx.handle_packet(&packet, |f| got.push(f));
        assert_eq!(delivered.ok(), Some(n as u16));
        assert_eq!(got, frames);

        g.throughput(Throughput::Elements(n as u64));
        let mut seq = 0u8;
        g.bench_with_input(BenchmarkId::new("encode", n), &frames, |b, frames| {
            b.iter(|| {
                seq = seq.wrapping_add(1);
                cannelloni::encode_packet(seq, black_box(frames), &mut buf)
            })
        });
        g.bench_with_input(BenchmarkId::new("decode", n), &packet, |b, packet| {
            b.iter(|| {
                let mut sum = 0u32;
                let r = rx.handle_packet(black_box(packet), |f| sum += u32::from(f.data()[0]));
                (r, sum)
            })
        });
    }
    g.finish();
}

// ----------------------------------------------------------------------------------------
// median table
// ----------------------------------------------------------------------------------------

fn table() {
    let twist = contact_twist();
    let pair = encode_twist(&twist, TwistFrame::Tool, counter(3)).unwrap_or_else(|_| {
        unreachable!("checked in bench_arm");
    });
    let status = status_frame();
    let status_can = status.encode().unwrap_or_else(|_| unreachable!("checked"));
    let mut link = netcanoem_link();
    let reply = link.reply;
    let gauges = link.reading.gauges;
    let cal = link.calibration.clone();
    let w = contact_wrench();
    let bytes = ft300_encode(&w);
    let mut decoder = ft::ft300::StreamDecoder::new();
    let (mut ft300, mut ft300_now) = ft300_streaming();
    let f = frame(0x200, &[0x00, 0x00, 0x01, 0x2C, 0xFE, 0x71, 0x0B, 0x0D]);
    let mut slcan_out = [0u8; 32];
    let mut slcan_out_ts = [0u8; 32];
    let line = b"t20080000012CFE710B0D\r".to_vec();
    let mut reader = slcan::LineReader::new();
    let packets: Vec<(usize, Vec<CanFrame>, Vec<u8>)> = PACKET_FRAMES
        .iter()
        .map(|&n| {
            let frames = tick_frames(n);
            let mut buf = vec![0u8; 2048];
            let len = cannelloni::encode_packet(0, &frames, &mut buf).unwrap_or(0);
            buf.truncate(len);
            (n, frames, buf)
        })
        .collect();
    let mut enc_bufs: Vec<Vec<u8>> = PACKET_FRAMES.iter().map(|_| vec![0u8; 2048]).collect();
    let mut rxs: Vec<cannelloni::Receiver> = PACKET_FRAMES
        .iter()
        .map(|_| cannelloni::Receiver::new())
        .collect();
    let names: Vec<(String, String)> = PACKET_FRAMES
        .iter()
        .map(|n| {
            (
                format!("cannelloni encode {n} frames"),
                format!("cannelloni decode {n} frames"),
            )
        })
        .collect();

    let mut routines: Vec<(&str, common::Timed<'_>)> = vec![
        (
            "arm twist pair encode",
            common::timed(|| {
                black_box(encode_twist(black_box(&twist), TwistFrame::Tool, counter(3)).is_ok());
            }),
        ),
        (
            "arm twist pair decode",
            common::timed(|| {
                let p = black_box(&pair);
                black_box((
                    proto::Frame::decode(&p[0]).is_ok(),
                    proto::Frame::decode(&p[1]).is_ok(),
                ));
            }),
        ),
        (
            "arm status encode",
            common::timed(|| {
                black_box(black_box(&status).encode().is_ok());
            }),
        ),
        (
            "arm status decode",
            common::timed(|| {
                black_box(proto::Frame::decode(black_box(&status_can)).is_ok());
            }),
        ),
        (
            "netcanoem READ_SG request encode",
            common::timed(|| {
                black_box(black_box(ft::netcanoem::Request::ReadSg).to_frame(BASE));
            }),
        ),
        (
            "netcanoem SG reply decode (2 frames)",
            common::timed(|| {
                let r = black_box(&reply);
                black_box(ft::netcanoem::SgReading::from_frames(BASE, &r[0], &r[1]).is_ok());
            }),
        ),
        (
            "netcanoem gauges to wrench",
            common::timed(|| {
                black_box(
                    ft::netcanoem::wrench_from_gauges(black_box(&gauges), &[0.0; 6], &cal).is_ok(),
                );
            }),
        ),
        ("netcanoem client sample", common::timed(|| link.tick())),
        (
            "ft300 frame encode",
            common::timed(|| {
                black_box(ft300_encode(black_box(&w)));
            }),
        ),
        (
            "ft300 frame decode",
            common::timed(|| {
                black_box(ft::ft300::decode_stream_frame(black_box(&bytes)).is_ok());
            }),
        ),
        (
            "ft300 stream decoder, 16 bytes",
            common::timed(|| {
                for &byte in black_box(&bytes) {
                    black_box(decoder.push(byte));
                }
            }),
        ),
        (
            "ft300 client, 16 bytes",
            common::timed(|| {
                ft300_now = ft300_now + Duration::from_millis(10);
                ft300.handle_rx(ft300_now, black_box(&bytes));
            }),
        ),
        (
            "slcan encode",
            common::timed(|| {
                black_box(slcan::encode_frame(black_box(&f), None, &mut slcan_out).is_ok());
            }),
        ),
        (
            "slcan encode with timestamp",
            common::timed(|| {
                black_box(
                    slcan::encode_frame(black_box(&f), Some(12_345), &mut slcan_out_ts).is_ok(),
                );
            }),
        ),
        (
            "slcan decode",
            common::timed(|| {
                black_box(slcan::decode_frame(black_box(&line)).is_ok());
            }),
        ),
        (
            "slcan line reader + decode",
            common::timed(|| {
                black_box(slcan_line_decode(&mut reader, black_box(&line)));
            }),
        ),
    ];
    for ((((n, frames, packet), buf), rx), (enc_name, dec_name)) in packets
        .iter()
        .zip(enc_bufs.iter_mut())
        .zip(rxs.iter_mut())
        .zip(&names)
    {
        let _ = n;
        routines.push((
            enc_name,
            common::timed(move || {
                black_box(cannelloni::encode_packet(1, black_box(frames), buf).is_ok());
            }),
        ));
        routines.push((
            dec_name,
            common::timed(move || {
                black_box(rx.handle_packet(black_box(packet), |f| {
                    black_box(f);
                }))
                .ok();
            }),
        ));
    }
    common::print_medians("codec", &mut routines, common::Sampling::FAST);
}

fn bench_codec(c: &mut Criterion) {
    bench_arm(c);
    bench_netcanoem(c);
    bench_ft300(c);
    bench_slcan(c);
    bench_cannelloni(c);
    if common::is_bench_run() {
        table();
    }
}

criterion_group! {
    name = benches;
    config = common::short_criterion();
    targets = bench_codec
}
criterion_main!(benches);
