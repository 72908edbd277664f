//! The NETCANOEM client against the real emulated board, in a direct loop over simulated
//! time: client -> board -> board tick -> client, one 1 ms tick at a time.

use core::time::Duration;

use firmware_sim::device::Device;
use firmware_sim::ft;
use firmware_sim::ft::netcanoem::NetCanOem;
use firmware_sim::ft::sensor;
use firmware_sim::util::frame::CanFrame;
use firmware_sim::util::rng::Rng;
use firmware_sim::util::spatial::Wrench;
use firmware_sim::util::time::SimTime;
use hilbench::control::clients::netcanoem;
use hilbench::control::clients::netcanoem::FtClientError;
use hilbench::control::clients::netcanoem::FtClientState;
use hilbench::control::clients::netcanoem::FtMeasurement;
use hilbench::control::clients::netcanoem::FtStartupStep;
use hilbench::control::clients::netcanoem::FtToolTransform;
use nalgebra::{Vector3, Vector6};
use proptest::prelude::*;

const TICK: Duration = Duration::from_millis(1);

fn wrench(f: [f64; 3], t: [f64; 3]) -> Wrench {
    Wrench {
        force_n: Vector3::from(f),
        torque_nm: Vector3::from(t),
    }
}

fn ideal_board() -> ft::netcanoem::Config {
    ft::netcanoem::Config {
        sensor: sensor::Config::ideal(),
        ..ft::netcanoem::Config::default()
    }
}

/// Client and board wired back to back.
struct Pair {
    client: netcanoem::Client,
    board: NetCanOem,
    now: SimTime,
    /// When false the board's replies are dropped (a silent sensor).
    deliver: bool,
    /// When false the board is absent altogether.
    board_present: bool,
}

impl Pair {
    fn new(client: &netcanoem::ClientConfig, board: &ft::netcanoem::Config, seed: u64) -> Self {
        Pair {
            client: netcanoem::Client::new(client).unwrap(),
            board: NetCanOem::new(board, Rng::seed_from_u64(seed)).unwrap(),
            now: SimTime::ZERO,
            deliver: true,
            board_present: true,
        }
    }

    /// One tick: the controller's request, the bus both ways, the board's sampling.
    fn step(&mut self) {
        let now = self.now;
        self.client.request_sample(now);
        while let Some(f) = self.client.poll_transmit(now) {
            if self.board_present {
                self.board.handle_frame(now, &f);
            }
        }
        self.board.handle_tick(now);
        while let Some(f) = self.board.poll_transmit() {
            if self.deliver {
                self.client.handle_frame(now, &f);
            }
        }
        self.now = now + TICK;
    }

    fn run_ms(&mut self, ms: u64) {
        for _ in 0..ms {
            self.step();
        }
    }

    /// Steps until `done`, at most `limit_ms` ticks; panics when it never holds.
    fn run_until(&mut self, limit_ms: u64, mut done: impl FnMut(&Self) -> bool) {
        for _ in 0..limit_ms {
            if done(self) {
                return;
            }
            self.step();
        }
        assert!(
            done(self),
            "condition not reached in {limit_ms} ms: {:?}",
            self.client.state()
        );
    }

    fn latest(&self) -> FtMeasurement {
        *self.client.latest().expect("a measurement")
    }
}

/// Per-axis bound of the gauge quantisation (half a count through each row), in N / N m.
fn quantisation(cal: &ft::netcanoem::Calibration) -> Vector6<f64> {
    Vector6::from_fn(|r, _| {
        let row: f64 = cal.matrix[r].iter().map(|c| f64::from(c.abs())).sum();
        let cpu = if r < 3 {
            cal.counts_per_force
        } else {
            cal.counts_per_torque
        };
        0.5 * row / f64::from(cpu)
    })
}

fn assert_close(got: &Wrench, want: &Wrench, bound: &Vector6<f64>, what: &str) {
    let err = got.to_vector() - want.to_vector();
    for i in 0..6 {
        assert!(
            err[i].abs() <= bound[i],
            "{what}: axis {i} error {} > {} (got {got:?}, want {want:?})",
            err[i],
            bound[i]
        );
    }
}

#[test]
fn startup_reads_calibration_and_identity_then_tares_and_runs() {
    let mut p = Pair::new(&netcanoem::ClientConfig::default(), &ideal_board(), 1);
    assert_eq!(
        p.client.state(),
        FtClientState::Starting(FtStartupStep::CalibrationRow { row: 0 })
    );
    p.run_until(50, |p| p.client.state() == FtClientState::Taring);
    assert!(p.client.latest().is_none(), "nothing before the tare");
    assert_eq!(
        p.client.calibration(),
        Some(&ft::netcanoem::Config::default().calibration)
    );
    let id = p.client.identity().unwrap();
    assert_eq!(id.firmware_version, (2, 1, 300));
    assert_eq!(id.serial_str(), Some("FT012345"));
    assert_eq!((id.force_unit_code, id.torque_unit_code), (2, 3));
    // 200 samples at one per tick.
    p.run_until(205, |p| p.client.state() == FtClientState::Running);
    let c = *p.client.counters();
    assert_eq!(c.tares, 1);
    assert_eq!(c.samples, 200);
    assert_eq!(
        (c.timeouts, c.retries, c.bad_frames, c.unpaired, c.overruns),
        (0, 0, 0, 0, 0)
    );
    // 6 rows + counts + units + firmware + serial, then one reply per sample.
    assert_eq!(c.replies, 10 + 200);
    assert_eq!(
        p.client.tare_bias(),
        Wrench::zero(),
        "ideal sensor: zero bias"
    );
    p.step();
    let m = p.latest();
    assert_eq!(m.seq, 2, "the 200th tare sample was the first measurement");
    assert_eq!(p.now.saturating_since(m.rx_time), TICK);
    assert!(!p.client.is_stale(p.now));
}

#[test]
fn tare_removes_the_sensor_bias_and_the_load_is_measured_within_quantisation() {
    let mut board = ideal_board();
    board.sensor.bias_force_n = [3.0, -2.0, 5.0];
    board.sensor.bias_torque_nm = [0.1, -0.2, 0.05];
    let bias = wrench([3.0, -2.0, 5.0], [0.1, -0.2, 0.05]);
    let mut p = Pair::new(&netcanoem::ClientConfig::default(), &board, 2);
    p.run_until(300, |p| p.client.state() == FtClientState::Running);
    let q = quantisation(&board.calibration);
    // The tare bias is the sensor bias, within quantisation.
    assert_close(&p.client.tare_bias(), &bias, &q, "tare bias");
    for load in [
        wrench([0.0, 0.0, -20.0], [0.0; 3]),
        wrench([5.0, -7.5, -120.0], [1.2, -0.4, 0.05]),
    ] {
        p.board.set_load(&load);
        p.run_ms(3);
        let m = p.latest();
        // Reading quantisation plus tare quantisation.
        assert_close(&m.wrench_tool, &load, &(2.0 * q), "tared wrench");
        let raw_want = Wrench::from_vector(&(load.to_vector() + bias.to_vector()));
        assert_close(&m.raw, &raw_want, &q, "raw wrench");
        assert_eq!(m.status_word, 0);
    }
}

#[test]
fn noisy_sensor_is_measured_within_noise_and_quantisation() {
    let board = ft::netcanoem::Config::default(); // 0.1 N / 0.003 N m noise, slow drift
    let mut p = Pair::new(&netcanoem::ClientConfig::default(), &board, 3);
    p.run_until(300, |p| p.client.state() == FtClientState::Running);
    let load = wrench([2.0, -1.0, -30.0], [0.3, 0.2, -0.1]);
    p.board.set_load(&load);
    let q = quantisation(&board.calibration);
    // 6 sigma of noise, plus the tare's own noise and the drift's few-sigma wander.
    let sigma = Vector6::new(0.1, 0.1, 0.1, 0.003, 0.003, 0.003);
    let drift = Vector6::new(0.05, 0.05, 0.05, 0.002, 0.002, 0.002);
    let bound = 2.0 * q + 6.0 * sigma + 0.5 * sigma + 0.5 * drift;
    for _ in 0..500 {
        p.step();
        assert_close(&p.latest().wrench_tool, &load, &bound, "noisy wrench");
    }
    // The mean error is much smaller than the noise.
    let mut sum = Vector6::zeros();
    for _ in 0..400 {
        p.step();
        sum += p.latest().wrench_tool.to_vector() - load.to_vector();
    }
    let mean = sum / 400.0;
    assert!(mean[2].abs() < 0.05, "mean Fz error {}", mean[2]);
}

#[test]
fn tool_transform_is_applied_to_the_tared_wrench() {
    let transform = FtToolTransform {
        rpy_rad: [0.0, 0.0, core::f64::consts::FRAC_PI_2],
        offset_m: [0.0, 0.0, 0.1],
    };
    let cfg = netcanoem::ClientConfig {
        sensor_to_tool: transform.clone(),
        ..Default::default()
    };
    let mut p = Pair::new(&cfg, &ideal_board(), 4);
    p.run_until(300, |p| p.client.state() == FtClientState::Running);
    let load = wrench([10.0, 0.0, 0.0], [0.0, 0.0, 0.5]);
    p.board.set_load(&load);
    p.run_ms(2);
    let m = p.latest();
    let q = quantisation(&ideal_board().calibration);
    let bound = 2.0 * q + Vector6::repeat(2.0 * q.max() * 0.1);
    let want = wrench([0.0, 10.0, 0.0], [-1.0, 0.0, 0.5]);
    assert_close(&m.wrench_tool, &want, &bound, "tool wrench");
    assert_close(&m.raw, &load, &q, "raw stays in the sensor frame");
}

#[test]
fn status_error_bit_is_counted_and_visible_in_the_measurement() {
    let mut p = Pair::new(&netcanoem::ClientConfig::default(), &ideal_board(), 5);
    p.run_until(300, |p| p.client.state() == FtClientState::Running);
    p.board.set_load(&wrench([0.0, 0.0, -1000.0], [0.0; 3]));
    p.run_ms(3);
    let m = p.latest();
    assert!(m.has_status_error());
    assert_ne!(m.status_word & ft::netcanoem::StatusWord::RANGE_EXCEEDED, 0);
    let e = m.status_error().unwrap();
    assert!(matches!(e, FtClientError::SensorStatus { .. }));
    assert!(e.to_string().contains("range exceeded"), "{e}");
    assert_eq!(p.client.counters().status_errors, 3);
    p.board.set_load(&Wrench::zero());
    p.run_ms(2);
    assert!(!p.latest().has_status_error());
    assert_eq!(p.client.state(), FtClientState::Running);
}

#[test]
fn error_readings_are_left_out_of_the_tare() {
    let mut p = Pair::new(&netcanoem::ClientConfig::default(), &ideal_board(), 6);
    p.run_until(50, |p| p.client.state() == FtClientState::Taring);
    p.board.set_load(&wrench([0.0, 0.0, -1000.0], [0.0; 3]));
    p.run_ms(50);
    p.board.set_load(&Wrench::zero());
    p.run_until(300, |p| p.client.state() == FtClientState::Running);
    assert!(p.client.tare_bias().force_n.norm() < 0.01);
    assert_eq!(p.client.counters().status_errors, 50);
    assert_eq!(p.client.counters().samples, 250);
}

#[test]
fn board_reset_mid_run_times_out_grows_age_then_recovers() {
    let board = ft::netcanoem::Config {
        reset_time_ms: 50,
        ..ideal_board()
    };
    let mut p = Pair::new(&netcanoem::ClientConfig::default(), &board, 7);
    p.run_until(300, |p| p.client.state() == FtClientState::Running);
    p.step();
    let before = *p.client.counters();
    let last = p.latest();
    // Another node resets the board.
    p.board
        .handle_frame(p.now, &ft::netcanoem::Request::Reset.to_frame(0x20));
    p.run_ms(30);
    let age = p.client.age(p.now).unwrap();
    assert!(age >= Duration::from_millis(30), "{age:?}");
    assert!(p.client.is_stale(p.now));
    assert_eq!(
        p.latest().seq,
        last.seq,
        "no new measurement while rebooting"
    );
    let mid = *p.client.counters();
    // One request per 5 ms sample timeout; the rest are overruns.
    assert_eq!(mid.timeouts - before.timeouts, 5, "{mid:?}");
    assert!(mid.overruns > before.overruns);
    p.run_ms(40);
    assert!(!p.client.is_stale(p.now));
    assert!(p.latest().seq > last.seq);
    assert_eq!(p.client.counters().watchdog_resets, 1);
    assert_eq!(p.client.state(), FtClientState::Running);
}

#[test]
fn silence_mid_run_grows_age_and_counts_timeouts() {
    let mut p = Pair::new(&netcanoem::ClientConfig::default(), &ideal_board(), 8);
    p.run_until(300, |p| p.client.state() == FtClientState::Running);
    p.step();
    p.deliver = false;
    let t0 = p.client.counters().timeouts;
    let mut ages = Vec::new();
    for _ in 0..4 {
        p.run_ms(25);
        ages.push(p.client.age(p.now).unwrap());
    }
    assert!(
        ages.windows(2)
            .all(|w| w[1] == w[0] + Duration::from_millis(25))
    );
    assert_eq!(
        p.client.counters().timeouts - t0,
        19,
        "every 5 ms over 100 ms"
    );
    assert!(p.client.is_stale(p.now));
    p.deliver = true;
    p.run_ms(10);
    assert!(!p.client.is_stale(p.now));
}

#[test]
fn absent_board_fails_startup_naming_the_first_step() {
    let cfg = netcanoem::ClientConfig::default();
    let mut p = Pair::new(&cfg, &ideal_board(), 9);
    p.board_present = false;
    p.run_ms(400);
    assert_eq!(p.client.state(), FtClientState::Failed);
    let e = p.client.error().unwrap().clone();
    assert_eq!(
        e,
        FtClientError::StartupTimeout {
            step: FtStartupStep::CalibrationRow { row: 0 },
            attempts: 4,
        }
    );
    assert!(e.to_string().contains("READ_MATRIX row 0"), "{e}");
    let c = *p.client.counters();
    assert_eq!((c.requests_tx, c.timeouts, c.retries), (4, 4, 3));
    assert!(!p.client.request_sample(p.now));
    assert!(matches!(
        p.client.begin_tare(),
        Err(FtClientError::NotReady {
            state: FtClientState::Failed
        })
    ));
    // Restart with the board back: it comes up, counters kept.
    p.board_present = true;
    p.client.restart();
    p.run_until(300, |p| p.client.state() == FtClientState::Running);
    assert_eq!(p.client.counters().timeouts, 4);
}

#[test]
fn empty_calibration_slot_fails_as_not_invertible() {
    let mut p = Pair::new(&netcanoem::ClientConfig::default(), &ideal_board(), 10);
    p.board.handle_frame(
        SimTime::ZERO,
        &ft::netcanoem::Request::SetActiveCalibration { index: 3 }.to_frame(0x20),
    );
    while p.board.poll_transmit().is_some() {}
    p.run_ms(30);
    assert_eq!(p.client.state(), FtClientState::Failed);
    assert!(matches!(
        p.client.error(),
        Some(FtClientError::CalibrationNotInvertible { .. })
    ));
}

/// A scripted board: answers every request from a fixed table of replies.
fn scripted_startup(counts: (u32, u32), row_scale: f32) -> netcanoem::Client {
    let mut client = netcanoem::Client::new(&netcanoem::ClientConfig::default()).unwrap();
    let mut now = SimTime::ZERO;
    for _ in 0..20 {
        if let Some(f) = client.poll_transmit(now) {
            let replies: Vec<ft::netcanoem::Response> =
                match ft::netcanoem::Request::from_frame(0x20, &f) {
                    Ok(Some(ft::netcanoem::Request::ReadMatrix { row })) => (0..3u8)
                        .map(|part| {
                            let mut c = [0.0f32; 2];
                            for (k, v) in c.iter_mut().enumerate() {
                                if usize::from(2 * part) + k == usize::from(row) {
                                    *v = row_scale;
                                }
                            }
                            ft::netcanoem::Response::MatrixPart {
                                part,
                                coefficients: c,
                            }
                        })
                        .collect(),
                    Ok(Some(ft::netcanoem::Request::ReadCountsPerUnit)) => {
                        vec![ft::netcanoem::Response::CountsPerUnit {
                            counts_per_force: counts.0,
                            counts_per_torque: counts.1,
                        }]
                    }
                    other => panic!("unexpected request {other:?}"),
                };
            for r in replies {
                client.handle_frame(now, &r.to_frame(0x20));
            }
        }
        now = now + TICK;
        if client.state() == FtClientState::Failed
            || client.state() == FtClientState::Starting(FtStartupStep::UnitCodes)
        {
            break;
        }
    }
    client
}

#[test]
fn zero_counts_per_unit_and_bad_coefficients_fail_startup() {
    let c = scripted_startup((0, 1000), 1.0);
    assert_eq!(
        c.error(),
        Some(&FtClientError::ZeroCountsPerUnit {
            counts_per_force: 0,
            counts_per_torque: 1000
        })
    );
    let c = scripted_startup((1000, 1000), f32::NAN);
    assert!(matches!(
        c.error(),
        Some(FtClientError::CalibrationOutOfRange {
            row: 0,
            column: 0,
            ..
        })
    ));
    let c = scripted_startup((1000, 1000), 1.0);
    assert_eq!(c.error(), None);
    assert_eq!(c.state(), FtClientState::Starting(FtStartupStep::UnitCodes));
}

#[test]
fn unpaired_halves_and_foreign_frames_are_counted() {
    let mut p = Pair::new(&netcanoem::ClientConfig::default(), &ideal_board(), 11);
    p.run_until(300, |p| p.client.state() == FtClientState::Running);
    let now = p.now;
    let before = *p.client.counters();
    let b = ft::netcanoem::Response::SgB {
        odd_gauges: [1, 2, 3],
    }
    .to_frame(0x20);
    let a = ft::netcanoem::Response::SgA {
        status: 0,
        even_gauges: [0; 3],
    }
    .to_frame(0x20);
    p.client.handle_frame(now, &b); // B without A
    p.client.handle_frame(now, &a);
    p.client.handle_frame(now, &a); // A replaced before its B
    p.client.handle_frame(now, &b); // pairs with the second A
    p.client
        .handle_frame(now, &CanFrame::standard(0x100, &[1, 2]).unwrap());
    p.client
        .handle_frame(now, &ft::netcanoem::Request::ReadSg.to_frame(0x20));
    p.client
        .handle_frame(now, &CanFrame::standard(0x20A, &[0; 8]).unwrap());
    let c = *p.client.counters();
    assert_eq!(c.unpaired - before.unpaired, 2);
    assert_eq!(c.samples - before.samples, 1);
    assert_eq!(c.foreign_frames - before.foreign_frames, 1);
    assert_eq!(c.echoed_requests - before.echoed_requests, 1);
    assert_eq!(c.bad_frames - before.bad_frames, 1);
    assert_eq!(c.frames_rx - before.frames_rx, 6);
}

#[test]
fn begin_tare_retares_while_measurements_keep_flowing() {
    let cfg = netcanoem::ClientConfig {
        tare_at_start: false,
        tare_samples: 50,
        ..Default::default()
    };
    let mut board = ideal_board();
    board.sensor.bias_force_n = [0.0, 0.0, 4.0];
    let mut p = Pair::new(&cfg, &board, 12);
    p.run_until(50, |p| p.client.state() == FtClientState::Running);
    p.run_ms(2);
    assert!(
        (p.latest().wrench_tool.force_n.z - 4.0).abs() < 0.01,
        "untared"
    );
    p.client.begin_tare().unwrap();
    assert_eq!(p.client.state(), FtClientState::Taring);
    let seq = p.latest().seq;
    p.run_ms(10);
    assert!(
        p.latest().seq >= seq + 10,
        "measurements continue during the tare"
    );
    p.run_until(60, |p| p.client.state() == FtClientState::Running);
    p.run_ms(1);
    assert!(p.latest().wrench_tool.force_n.z.abs() < 0.01);
    let disabled = netcanoem::ClientConfig {
        tare_samples: 0,
        ..Default::default()
    };
    let mut p = Pair::new(&disabled, &ideal_board(), 13);
    p.run_until(50, |p| p.client.state() == FtClientState::Running);
    assert_eq!(p.client.begin_tare(), Err(FtClientError::TareDisabled));
}

fn arb_frame() -> impl Strategy<Value = CanFrame> {
    (
        0x1F0u32..0x220,
        0u8..6,
        proptest::collection::vec(any::<u8>(), 0..=8),
        0usize..=8,
    )
        .prop_map(|(id, kind, data, dlc)| match kind {
            0..=3 => CanFrame::standard(id as u16, &data).unwrap(),
            4 => CanFrame::extended(id, &data).unwrap(),
            _ => CanFrame::new_remote(
                firmware_sim::util::frame::StandardId::new(id as u16).unwrap(),
                dlc,
            )
            .unwrap(),
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn garbage_frames_on_its_ids_are_counted_and_never_break_it(
        garbage in proptest::collection::vec((arb_frame(), 0u64..60), 0..80),
        during_startup in any::<bool>(),
    ) {
        let mut p = Pair::new(&netcanoem::ClientConfig { tare_samples: 20, ..Default::default() },
            &ideal_board(), 14);
        if !during_startup {
            p.run_until(100, |p| p.client.state() == FtClientState::Running);
        }
        let mut injected = 0u64;
        let before = *p.client.counters();
        let load = wrench([1.0, 2.0, -15.0], [0.1, 0.0, 0.0]);
        p.board.set_load(&load);
        for (f, gap) in &garbage {
            p.client.handle_frame(p.now, f);
            injected += 1;
            if *gap < 10 { p.step(); }
        }
        let c = *p.client.counters();
        let seen = (c.frames_rx + c.foreign_frames) - (before.frames_rx + before.foreign_frames);
        prop_assert!(seen >= injected);
        if let Some(m) = p.client.latest() {
            prop_assert!(m.raw.is_finite() && m.wrench_tool.is_finite());
        }
        // Once the garbage stops, a clean reading puts the load back (unless garbage broke
        // start-up by looking like a reply, which then fails it cleanly).
        p.run_ms(200);
        match p.client.state() {
            FtClientState::Running => {
                let q = quantisation(&ideal_board().calibration);
                let m = p.latest();
                // A tare polluted by garbage readings shifts the offset; the raw reading is
                // clean.
                assert_close(&m.raw, &load, &q, "raw after garbage");
            }
            FtClientState::Failed => prop_assert!(p.client.error().is_some()),
            other => prop_assert!(false, "stuck in {:?}", other),
        }
    }
}

/// Replies delivered `delay` ticks after the tick that sent them (1: at the start of the next
/// tick, as the in-process bus does; 2: a round trip longer than a tick): how many readings
/// arrive in 100 ticks of running.
fn readings_with_reply_delay(max_in_flight: u32, delay: usize) -> u64 {
    let cfg = netcanoem::ClientConfig {
        max_in_flight,
        sample_timeout_ms: 10,
        ..netcanoem::ClientConfig::default()
    };
    let mut client = netcanoem::Client::new(&cfg).unwrap();
    let mut board = NetCanOem::new(&ideal_board(), Rng::seed_from_u64(3)).unwrap();
    let mut in_transit: std::collections::VecDeque<(usize, CanFrame)> = Default::default();
    let mut now = SimTime::ZERO;
    let mut running_since = None;
    for tick in 0..2000 {
        while in_transit.front().is_some_and(|(due, _)| *due <= tick) {
            let (_, f) = in_transit.pop_front().unwrap();
            client.handle_frame(now, &f);
        }
        if client.state() == FtClientState::Running && running_since.is_none() {
            running_since = Some((tick, client.counters().samples));
        }
        if let Some((t0, s0)) = running_since {
            if tick == t0 + 100 {
                return client.counters().samples - s0;
            }
        }
        client.request_sample(now);
        while let Some(f) = client.poll_transmit(now) {
            board.handle_frame(now, &f);
        }
        board.handle_tick(now);
        while let Some(f) = board.poll_transmit() {
            in_transit.push_back((tick + delay, f));
        }
        now = now + TICK;
    }
    panic!("the client never ran: {:?}", client.state());
}

#[test]
fn requests_overlap_a_round_trip_longer_than_a_tick() {
    // A reply a tick late: one request at a time gets a reading every other tick, two in
    // flight get one every tick.
    let one = readings_with_reply_delay(1, 2);
    let two = readings_with_reply_delay(2, 2);
    assert!(
        (45..=55).contains(&one),
        "one in flight: {one} readings in 100 ticks"
    );
    assert!(
        (98..=100).contains(&two),
        "two in flight: {two} readings in 100 ticks"
    );
    // With replies by the next tick (the in-process bus) both poll every tick.
    assert_eq!(readings_with_reply_delay(1, 1), 100);
    assert_eq!(readings_with_reply_delay(2, 1), 100);
}
