use core::time::Duration;

use nalgebra::Vector3;

use super::firmware::TX_CAPACITY;
use super::modbus::put_crc;
use super::*;
use crate::ft::sensor;
use crate::util::crc;
use crate::{Rng, SimTime, Wrench};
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
    let parsed: Config = toml::from_str("slave_id = 9\n[sensor]\nsample_rate_hz = 100.0").unwrap();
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
