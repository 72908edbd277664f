use nalgebra::Vector6;

use super::proto::gauge_count;
use super::*;
use crate::ft::sensor;
use crate::{CanFrame, Device, SimTime, Wrench};

#[test]
fn gauge_count_is_round_then_saturate() {
    let reference = |x: f64| {
        let r = x.round();
        let c = r.clamp(f64::from(i16::MIN), f64::from(i16::MAX));
        (c as i16, c != r || !r.is_finite())
    };
    let mut xs = vec![
        0.0,
        -0.0,
        0.5,
        -0.5,
        1.5,
        -1.5,
        2.5,
        0.49999999999999994,
        -0.49999999999999994,
        32766.5,
        32767.0,
        32767.49999999999,
        32767.5,
        32768.0,
        -32767.5,
        -32768.0,
        -32768.49999999999,
        -32768.5,
        -32769.0,
        1e300,
        -1e300,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NAN,
        f64::MIN_POSITIVE,
        -f64::MIN_POSITIVE,
    ];
    let mut rng = crate::Rng::seed_from_u64(4);
    for _ in 0..100_000 {
        xs.push(rng.uniform_range(-40_000.0, 40_000.0));
        // exact halves and their neighbours one ulp away
        let h = (rng.uniform_range(-33_000.0, 33_000.0)).floor() + 0.5;
        let b = h.to_bits();
        xs.extend([h, f64::from_bits(b + 1), f64::from_bits(b - 1)]);
    }
    for x in xs {
        assert_eq!(gauge_count(x), reference(x), "x = {x:e}");
    }
}
use crate::Rng;
use nalgebra::Vector3;
use proptest::prelude::*;

fn std(raw: u16, data: &[u8]) -> CanFrame {
    CanFrame::standard(raw, data).unwrap()
}

fn wrench(f: [f64; 3], t: [f64; 3]) -> Wrench {
    Wrench {
        force_n: Vector3::from(f),
        torque_nm: Vector3::from(t),
    }
}

fn ideal_config() -> Config {
    Config {
        sensor: sensor::Config::ideal(),
        ..Config::default()
    }
}

fn drain(dev: &mut NetCanOem) -> Vec<CanFrame> {
    core::iter::from_fn(|| dev.poll_transmit()).collect()
}

// ---- codec: byte literals derived by hand from the documented layout ----

#[test]
fn ids_are_base_shifted_by_four_or_opcode() {
    assert_eq!(can_id(0x20, Opcode::ReadSgA), 0x200);
    assert_eq!(can_id(0x20, Opcode::ReadFirmwareVersion), 0x20F);
    assert_eq!(can_id(0x7F, Opcode::ReadFirmwareVersion), 0x7FF);
    assert_eq!(can_id(0x0A, Opcode::Reset), 0x0AC);
}

#[test]
fn requests_encode_to_documented_frames() {
    use Request as R;
    let cases: [(R, u16, &[u8]); 11] = [
        (R::ReadSg, 0x200, &[]),
        (R::ReadMatrix { row: 2 }, 0x202, &[0x02]),
        (R::ReadSerialNumber, 0x205, &[]),
        (R::SetActiveCalibration { index: 3 }, 0x206, &[0x03]),
        (R::ReadCountsPerUnit, 0x207, &[]),
        (R::ReadUnitCodes, 0x208, &[]),
        (R::ReadAdcVoltage { index: 4 }, 0x209, &[0x04]),
        (R::Reset, 0x20C, &[]),
        (R::SetBaseId { base: 0x11 }, 0x20D, &[0x11]),
        (R::SetBaudRate { divisor: 1 }, 0x20E, &[0x01]),
        (R::ReadFirmwareVersion, 0x20F, &[]),
    ];
    for (req, id, data) in cases {
        let f = req.to_frame(0x20);
        assert_eq!(f, std(id, data), "{req:?}");
        assert_eq!(Request::from_frame(0x20, &f), Ok(Some(req)));
    }
}

#[test]
fn sg_reply_interleaves_even_and_odd_gauges_big_endian() {
    let r = SgReading {
        status: 0x8001,
        gauges: [100, -2, 30000, -30000, 0x1234, -1],
    };
    let [a, b] = r.to_frames(0x20);
    // status 80 01, SG0 = 100, SG2 = 30000 = 0x7530, SG4 = 0x1234
    assert_eq!(
        a,
        std(0x200, &[0x80, 0x01, 0x00, 0x64, 0x75, 0x30, 0x12, 0x34])
    );
    // SG1 = -2 = 0xFFFE, SG3 = -30000 = 0x8AD0, SG5 = -1 = 0xFFFF
    assert_eq!(b, std(0x201, &[0xFF, 0xFE, 0x8A, 0xD0, 0xFF, 0xFF]));
    assert_eq!(SgReading::from_frames(0x20, &a, &b), Ok(r));
    assert_eq!(
        SgReading::from_frames(0x20, &b, &a),
        Err(Error::NotAnSgReply)
    );
}

#[test]
fn matrix_parts_are_big_endian_binary32_on_ops_2_3_4() {
    // 10000.0 = 1.220703125 * 2^13 -> 0x461C4000; 120.0 = 1.875 * 2^6 -> 0x42F00000;
    // -85.0 = -1.328125 * 2^6 -> 0xC2AA0000; 0.5 -> 0x3F000000; 1.0 -> 0x3F800000.
    let cases: [(u8, [f32; 2], u16, [u8; 8]); 3] = [
        (
            0,
            [10000.0, 120.0],
            0x202,
            [0x46, 0x1C, 0x40, 0x00, 0x42, 0xF0, 0x00, 0x00],
        ),
        (
            1,
            [-85.0, 0.5],
            0x203,
            [0xC2, 0xAA, 0x00, 0x00, 0x3F, 0x00, 0x00, 0x00],
        ),
        (
            2,
            [1.0, 0.0],
            0x204,
            [0x3F, 0x80, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00],
        ),
    ];
    for (part, coefficients, id, bytes) in cases {
        let r = Response::MatrixPart { part, coefficients };
        let f = r.to_frame(0x20);
        assert_eq!(f, std(id, &bytes));
        assert_eq!(Response::from_frame(0x20, &f), Ok(Some(r)));
    }
}

#[test]
fn small_replies_encode_to_documented_bytes() {
    use Response as P;
    let cases: [(P, u16, &[u8]); 7] = [
        (P::SerialNumber(*b"FT012345"), 0x205, b"FT012345"),
        (P::ActiveCalibration { index: 3 }, 0x206, &[0x03]),
        (
            // 1_000_000 = 0x000F4240, 2_500 = 0x000009C4
            P::CountsPerUnit {
                counts_per_force: 1_000_000,
                counts_per_torque: 2_500,
            },
            0x207,
            &[0x00, 0x0F, 0x42, 0x40, 0x00, 0x00, 0x09, 0xC4],
        ),
        (
            P::UnitCodes {
                force: 2,
                torque: 3,
            },
            0x208,
            &[0x02, 0x03],
        ),
        (P::AdcVoltage { value: 0x0800 }, 0x209, &[0x08, 0x00]),
        (P::BaseId { base: 0x11 }, 0x20D, &[0x11]),
        // build 300 = 0x012C
        (
            P::FirmwareVersion {
                major: 2,
                minor: 1,
                build: 300,
            },
            0x20F,
            &[0x02, 0x01, 0x01, 0x2C],
        ),
    ];
    for (resp, id, data) in cases {
        let f = resp.to_frame(0x20);
        assert_eq!(f, std(id, data), "{resp:?}");
        assert_eq!(Response::from_frame(0x20, &f), Ok(Some(resp)));
    }
}

#[test]
fn malformed_requests_are_classified_by_kind() {
    use Error as E;
    let ext = CanFrame::extended(0x200, &[]).unwrap();
    let rtr = CanFrame::new_remote(crate::util::frame::StandardId::new(0x200).unwrap(), 0).unwrap();
    let cases: [(CanFrame, E); 9] = [
        (
            std(0x200, &[0]),
            E::WrongDlc {
                opcode: 0,
                dlc: 1,
                expected: 0,
            },
        ),
        (
            std(0x202, &[]),
            E::WrongDlc {
                opcode: 2,
                dlc: 0,
                expected: 1,
            },
        ),
        (std(0x201, &[]), E::UnknownOpcode { opcode: 1 }),
        (std(0x20A, &[]), E::UnknownOpcode { opcode: 0xA }),
        (std(0x202, &[6]), E::RowOutOfRange { row: 6 }),
        (
            std(0x206, &[16]),
            E::ArgumentOutOfRange {
                opcode: 6,
                value: 16,
            },
        ),
        (
            std(0x20D, &[0x80]),
            E::ArgumentOutOfRange {
                opcode: 0xD,
                value: 0x80,
            },
        ),
        (ext, E::ExtendedId),
        (rtr, E::RemoteFrame),
    ];
    for (f, e) in cases {
        assert_eq!(Request::from_frame(0x20, &f), Err(e), "{f:?}");
    }
    assert_eq!(Request::from_frame(0x20, &std(0x210, &[])), Ok(None));
    assert_eq!(Request::from_frame(0x20, &std(0x1FF, &[])), Ok(None));
    let far_ext = CanFrame::extended(0x1234_5200, &[]).unwrap();
    assert_eq!(Request::from_frame(0x20, &far_ext), Ok(None));
}

#[test]
fn wrench_from_gauges_applies_bias_matrix_and_counts() {
    let mut cal = Calibration {
        matrix: [[0.0; 6]; 6],
        ..Default::default()
    };
    for (i, row) in cal.matrix.iter_mut().enumerate() {
        row[i] = 2.0;
    }
    cal.counts_per_force = 4;
    cal.counts_per_torque = 8;
    let w = wrench_from_gauges(
        &[10, 20, 30, 40, 50, 60],
        &[0.0, 0.0, 0.0, 0.0, 0.0, 4.0],
        &cal,
    )
    .unwrap();
    assert_eq!(w, wrench([5.0, 10.0, 15.0], [10.0, 12.5, 14.0]));
    cal.counts_per_torque = 0;
    assert_eq!(
        wrench_from_gauges(&[0; 6], &[0.0; 6], &cal),
        Err(Error::ZeroCountsPerUnit)
    );
}

// ---- config ----

#[test]
fn invalid_configs_are_rejected_naming_the_field() {
    let d = Config::default;
    let mut singular = Calibration::default();
    singular.matrix[5] = singular.matrix[4];
    let mut nan = Calibration::default();
    nan.matrix[0][0] = f32::NAN;
    let zero_cpf = Calibration {
        counts_per_force: 0,
        ..Default::default()
    };
    let zero_cpt = Calibration {
        counts_per_torque: 0,
        ..Default::default()
    };
    let bad_sensor = sensor::Config {
        sample_rate_hz: -1.0,
        ..Default::default()
    };
    let cases: Vec<(Config, &str)> = vec![
        (
            Config {
                base_id: 0x80,
                ..d()
            },
            "base_id",
        ),
        (
            Config {
                serial_number: "SHORT".into(),
                ..d()
            },
            "serial_number",
        ),
        (
            Config {
                serial_number: "FT01234\u{7}".into(),
                ..d()
            },
            "serial_number",
        ),
        (
            Config {
                force_unit_code: 7,
                ..d()
            },
            "force_unit_code",
        ),
        (
            Config {
                torque_unit_code: 200,
                ..d()
            },
            "torque_unit_code",
        ),
        (
            Config {
                reset_time_ms: 5001,
                ..d()
            },
            "reset_time_ms",
        ),
        (
            Config {
                calibration: nan,
                ..d()
            },
            "calibration.matrix",
        ),
        (
            Config {
                calibration: zero_cpf,
                ..d()
            },
            "calibration.counts_per_force",
        ),
        (
            Config {
                calibration: zero_cpt,
                ..d()
            },
            "calibration.counts_per_torque",
        ),
        (
            Config {
                sensor: bad_sensor,
                ..d()
            },
            "sensor.sample_rate_hz",
        ),
    ];
    for (cfg, field) in cases {
        match cfg.validate() {
            Err(sensor::ConfigError::OutOfBounds { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: expected OutOfBounds, got {other:?}"),
        }
        assert!(NetCanOem::new(&cfg, Rng::seed_from_u64(0)).is_err());
    }
    let cfg = Config {
        calibration: singular,
        ..d()
    };
    assert!(matches!(
        cfg.validate(),
        Err(sensor::ConfigError::CalibrationNotInvertible { .. })
    ));
    assert!(d().validate().is_ok());
}

#[test]
fn default_calibration_spans_about_300_n_and_30_nm_in_int16() {
    let cal = Calibration::default();
    let inv = cal.validate().unwrap();
    for axis in 0..6 {
        let mut counts = Vector6::zeros();
        counts[axis] = if axis < 3 { 300.0 } else { 30.0 } * 1e6;
        let sg = inv * counts;
        let peak = sg.amax();
        assert!(
            (28_000.0..32_000.0).contains(&peak),
            "axis {axis}: peak gauge {peak}"
        );
    }
}

// ---- firmware ----

/// Reads the calibration over the bus as a host would.
fn read_calibration(dev: &mut NetCanOem, now: SimTime) -> Calibration {
    let mut cal = Calibration {
        matrix: [[0.0; 6]; 6],
        ..Default::default()
    };
    for row in 0..6u8 {
        dev.handle_frame(now, &Request::ReadMatrix { row }.to_frame(0x20));
        for f in drain(dev) {
            match Response::from_frame(0x20, &f) {
                Ok(Some(Response::MatrixPart { part, coefficients })) => {
                    let p = usize::from(part);
                    cal.matrix[usize::from(row)][2 * p..2 * p + 2].copy_from_slice(&coefficients);
                }
                other => panic!("unexpected {other:?}"),
            }
        }
    }
    dev.handle_frame(now, &Request::ReadCountsPerUnit.to_frame(0x20));
    match Response::from_frame(0x20, &dev.poll_transmit().unwrap()) {
        Ok(Some(Response::CountsPerUnit {
            counts_per_force,
            counts_per_torque,
        })) => {
            cal.counts_per_force = counts_per_force;
            cal.counts_per_torque = counts_per_torque;
        }
        other => panic!("unexpected {other:?}"),
    }
    cal
}

fn read_sg(dev: &mut NetCanOem, now: SimTime) -> SgReading {
    dev.handle_frame(now, &Request::ReadSg.to_frame(dev.base_id()));
    let frames = drain(dev);
    assert_eq!(frames.len(), 2, "{frames:?}");
    SgReading::from_frames(dev.base_id(), &frames[0], &frames[1]).unwrap()
}

#[test]
fn host_decode_recovers_the_true_wrench_within_quantisation() {
    let mut dev = NetCanOem::new(&ideal_config(), Rng::seed_from_u64(1)).unwrap();
    let cal = read_calibration(&mut dev, SimTime::ZERO);
    assert_eq!(cal, Config::default().calibration);
    // Quantisation bound per axis: half a gauge count through the row, in units.
    let bound: [f64; 6] = core::array::from_fn(|r| {
        let row: f64 = cal.matrix[r].iter().map(|c| f64::from(c.abs())).sum();
        let cpu = if r < 3 {
            cal.counts_per_force
        } else {
            cal.counts_per_torque
        };
        0.5 * row / f64::from(cpu) + 1e-9
    });
    let loads = [
        wrench([0.0; 3], [0.0; 3]),
        wrench([1.0, -2.5, 10.0], [0.1, -0.05, 0.001]),
        wrench([-250.0, 120.0, -290.0], [25.0, -12.0, 3.3]),
    ];
    for (k, load) in loads.iter().enumerate() {
        dev.set_load(load);
        let now = SimTime::from_millis(10 * (k as u64 + 1));
        dev.handle_tick(now);
        let r = read_sg(&mut dev, now);
        assert_eq!(r.status, 0, "status word");
        let w = wrench_from_gauges(&r.gauges, &[0.0; 6], &cal).unwrap();
        let err = w.to_vector() - load.to_vector();
        for i in 0..6 {
            assert!(
                err[i].abs() <= bound[i],
                "load {k} axis {i}: err {} > {}",
                err[i],
                bound[i]
            );
        }
    }
}

#[test]
fn read_sg_returns_the_latest_sample_at_the_request_time() {
    let mut dev = NetCanOem::new(&ideal_config(), Rng::seed_from_u64(1)).unwrap();
    dev.handle_tick(SimTime::ZERO);
    dev.set_load(&wrench([0.0, 0.0, -20.0], [0.0; 3]));
    // No tick in between: the request itself advances the board to t = 1 ms.
    let cal = Calibration::default();
    let r = read_sg(&mut dev, SimTime::from_millis(1));
    let w = wrench_from_gauges(&r.gauges, &[0.0; 6], &cal).unwrap();
    assert!((w.force_n.z + 20.0).abs() < 0.01, "{w:?}");
    assert_eq!(dev.status().samples, 2);
}

#[test]
fn range_exceeded_and_gauge_saturation_set_status_bits() {
    let mut dev = NetCanOem::new(&ideal_config(), Rng::seed_from_u64(1)).unwrap();
    dev.set_load(&wrench([0.0, 0.0, -1000.0], [0.0; 3]));
    let r = read_sg(&mut dev, SimTime::ZERO);
    let w = StatusWord(r.status);
    assert!(w.contains(StatusWord::RANGE_EXCEEDED | StatusWord::ANY_ERROR));
    assert!(
        !w.contains(StatusWord::GAUGE_SATURATED),
        "300 N fits the gauges"
    );

    // A sensing range wider than the gauges: the gauges clip instead.
    let mut cfg = ideal_config();
    cfg.sensor.saturation_force_n = [2000.0; 3];
    let mut dev = NetCanOem::new(&cfg, Rng::seed_from_u64(1)).unwrap();
    dev.set_load(&wrench([0.0, 0.0, -1000.0], [0.0; 3]));
    let r = read_sg(&mut dev, SimTime::ZERO);
    let w = StatusWord(r.status);
    assert!(w.contains(StatusWord::GAUGE_SATURATED | StatusWord::ANY_ERROR));
    assert!(!w.contains(StatusWord::RANGE_EXCEEDED));
    assert_eq!(r.gauges[2], i16::MIN);
    assert_eq!(dev.status().gauge_saturations, 1);

    // Back in range: the bits clear with the next sample.
    dev.set_load(&Wrench::zero());
    let r = read_sg(&mut dev, SimTime::from_millis(1));
    assert_eq!(r.status, 0);
}

#[test]
fn reset_reboots_silently_then_reports_watchdog_once() {
    let mut dev = NetCanOem::new(&ideal_config(), Rng::seed_from_u64(1)).unwrap();
    let t0 = SimTime::from_millis(5);
    dev.handle_frame(
        t0,
        &Request::SetActiveCalibration { index: 4 }.to_frame(0x20),
    );
    dev.handle_frame(t0, &Request::SetBaseId { base: 0x11 }.to_frame(0x20));
    let replies = drain(&mut dev);
    assert_eq!(replies, vec![std(0x206, &[4]), std(0x20D, &[0x11])]);
    assert!(
        dev.status_word()
            .contains(StatusWord::BAD_ACTIVE_CALIBRATION)
    );
    assert_eq!(dev.base_id(), 0x20, "new base applies only after reset");

    // A queued reply is discarded by the reset.
    dev.handle_frame(t0, &Request::ReadSerialNumber.to_frame(0x20));
    dev.handle_frame(t0, &Request::Reset.to_frame(0x20));
    assert_eq!(dev.poll_transmit(), None, "RESET has no reply");
    assert_eq!(dev.base_id(), 0x11);
    assert_eq!(dev.active_calibration(), 0);

    // Rebooting for 10 ms: requests are dropped.
    let during = SimTime::from_millis(14);
    dev.handle_tick(during);
    dev.handle_frame(during, &Request::ReadSg.to_frame(0x11));
    assert_eq!(dev.poll_transmit(), None);
    assert_eq!(dev.status().dropped_while_resetting, 1);

    // Afterwards: answers on the new base, watchdog bit reported once.
    let after = SimTime::from_millis(15);
    dev.handle_tick(after);
    let r = read_sg(&mut dev, after);
    assert_eq!(r.status, StatusWord::WATCHDOG_RESET);
    let r = read_sg(&mut dev, after);
    assert_eq!(r.status, 0);
    dev.handle_frame(after, &Request::ReadSg.to_frame(0x20));
    assert_eq!(dev.poll_transmit(), None, "old base no longer answered");
    assert_eq!(dev.status().resets, 1);
    assert_eq!(dev.status().invalid_frames(), 0);
}

#[test]
fn empty_calibration_slot_reads_zero_matrix() {
    let mut dev = NetCanOem::new(&ideal_config(), Rng::seed_from_u64(1)).unwrap();
    dev.handle_frame(
        SimTime::ZERO,
        &Request::SetActiveCalibration { index: 1 }.to_frame(0x20),
    );
    drain(&mut dev);
    dev.handle_frame(
        SimTime::ZERO,
        &Request::ReadMatrix { row: 0 }.to_frame(0x20),
    );
    let frames = drain(&mut dev);
    assert_eq!(frames.len(), 3);
    assert!(frames.iter().all(|f| f.data() == [0u8; 8]));
}

#[test]
fn identification_requests_answer_with_the_configured_values() {
    let mut dev = NetCanOem::new(&Config::default(), Rng::seed_from_u64(1)).unwrap();
    let t = SimTime::ZERO;
    for req in [
        Request::ReadSerialNumber,
        Request::ReadFirmwareVersion,
        Request::ReadUnitCodes,
        Request::ReadAdcVoltage { index: 0 },
        Request::SetBaudRate { divisor: 3 },
    ] {
        dev.handle_frame(t, &req.to_frame(0x20));
    }
    let got: Vec<_> = drain(&mut dev)
        .iter()
        .map(|f| Response::from_frame(0x20, f).unwrap().unwrap())
        .collect();
    assert_eq!(
        got,
        vec![
            Response::SerialNumber(*b"FT012345"),
            Response::FirmwareVersion {
                major: 2,
                minor: 1,
                build: 300
            },
            Response::UnitCodes {
                force: 2,
                torque: 3
            },
            Response::AdcVoltage { value: 2048 },
            Response::BaudRate { divisor: 3 },
        ]
    );
    assert_eq!(dev.baud_divisor(), 3);
}

#[test]
fn full_transmit_queue_drops_whole_replies_and_sets_can_error() {
    let mut dev = NetCanOem::new(&ideal_config(), Rng::seed_from_u64(1)).unwrap();
    for _ in 0..9 {
        dev.handle_frame(SimTime::ZERO, &Request::ReadSg.to_frame(0x20));
    }
    assert_eq!(
        dev.status().tx_overflows,
        1,
        "8 replies of 2 frames fill 16 slots"
    );
    assert!(
        dev.status_word()
            .contains(StatusWord::CAN_BUS_ERROR | StatusWord::ANY_ERROR)
    );
    assert_eq!(drain(&mut dev).len(), 16);
}

#[test]
fn noisy_board_is_deterministic_for_a_seed() {
    let run = |seed| {
        let mut dev = NetCanOem::new(&Config::default(), Rng::seed_from_u64(seed)).unwrap();
        dev.set_load(&wrench([1.0, 2.0, -3.0], [0.1, 0.2, 0.3]));
        (0..20)
            .map(|k| read_sg(&mut dev, SimTime::from_millis(k)).gauges)
            .collect::<Vec<_>>()
    };
    assert_eq!(run(4), run(4));
    assert_ne!(run(4), run(5));
}

/// Independent oracle: is `f` an invalid frame for a board at `base`, and does it change
/// the base (SET_BASE_ID then RESET)?
fn oracle_invalid(base: u8, f: &CanFrame) -> Option<bool> {
    let raw = f.raw_id();
    if raw > 0x7FF || (raw >> 4) as u8 != base {
        return None; // not ours
    }
    if f.is_extended() || f.is_remote() {
        return Some(true);
    }
    let d = f.data();
    let ok = match raw & 0xF {
        0x0 | 0x5 | 0x7 | 0x8 | 0xC | 0xF => d.is_empty(),
        0x2 => d.len() == 1 && d[0] <= 5,
        0x6 => d.len() == 1 && d[0] <= 15,
        0x9 => d.len() == 1 && d[0] <= 7,
        0xD => d.len() == 1 && d[0] <= 0x7F,
        0xE => d.len() == 1,
        _ => false,
    };
    Some(!ok)
}

fn arb_frame() -> impl Strategy<Value = CanFrame> {
    (
        0x1F8u32..0x218,
        0u8..4,
        proptest::collection::vec(any::<u8>(), 0..=8),
        0usize..=8,
    )
        .prop_map(|(id, kind, data, dlc)| match kind {
            0 | 1 => CanFrame::standard(id as u16, &data).unwrap(),
            2 => CanFrame::extended(id, &data).unwrap(),
            _ => CanFrame::new_remote(crate::util::frame::StandardId::new(id as u16).unwrap(), dlc)
                .unwrap(),
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn any_frame_sequence_is_counted_never_panics(
        frames in proptest::collection::vec((arb_frame(), 0u64..3_000_000, any::<bool>()), 0..120)
    ) {
        let cfg = Config { reset_time_ms: 0, ..Config::default() };
        let mut dev = NetCanOem::new(&cfg, Rng::seed_from_u64(2)).unwrap();
        let (mut base, mut pending) = (0x20u8, 0x20u8);
        let mut expected_invalid = 0u64;
        let mut now = SimTime::ZERO;
        for (f, dt_ns, drain_now) in &frames {
            now = SimTime(now.as_nanos() + dt_ns);
            let before = dev.status().invalid_frames();
            dev.handle_frame(now, f);
            dev.handle_tick(now);
            if *drain_now { while dev.poll_transmit().is_some() {} }
            let delta = dev.status().invalid_frames() - before;
            match oracle_invalid(base, f) {
                Some(true) => { expected_invalid += 1; prop_assert_eq!(delta, 1, "{:?}", f); }
                Some(false) => {
                    prop_assert_eq!(delta, 0, "{:?}", f);
                    match f.raw_id() & 0xF {
                        0xD => pending = f.data()[0],
                        0xC => base = pending,
                        _ => {}
                    }
                }
                None => prop_assert_eq!(delta, 0, "{:?}", f),
            }
            prop_assert_eq!(dev.base_id(), base);
        }
        prop_assert_eq!(dev.status().invalid_frames(), expected_invalid);
    }
}
