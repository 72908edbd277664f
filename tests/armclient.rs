//! The arm client against the real arm firmware (Mico chain, ready pose), in simulated time.

use core::time::Duration;

use firmware_sim::arm::chain::Chain;
use firmware_sim::arm::chain::MICO_READY_Q;
use firmware_sim::arm::firmware;
use firmware_sim::arm::proto;
use firmware_sim::arm::proto::ControlRequest;
use firmware_sim::arm::proto::TwistFrame;
use firmware_sim::device::Device;
use firmware_sim::util::frame::CanFrame;
use firmware_sim::util::spatial::Twist;
use firmware_sim::util::time::SimTime;
use hilbench::control::clients::arm;
use hilbench::control::supervisor::ArmInput;
use nalgebra::{Vector3, Vector6};
use proptest::prelude::*;

const TICK: Duration = Duration::from_millis(1);

fn ms(t: u64) -> SimTime {
    SimTime::from_millis(t)
}

fn arm_config() -> firmware::Config {
    firmware::Config {
        q0_rad: MICO_READY_Q,
        ..firmware::Config::default()
    }
}

fn twist(v: [f64; 6]) -> Twist {
    Twist::from_vector(&Vector6::from_column_slice(&v))
}

/// One bench tick every millisecond: the client sends, the arm takes the frames and steps,
/// the arm's frames go back to the client (unless `deliver` is off).
struct Loop {
    arm: firmware::Firmware<Chain>,
    client: arm::Client,
    now_ms: u64,
    deliver: bool,
    /// Every host -> arm frame, with its send time.
    wire: Vec<(SimTime, CanFrame)>,
}

impl Loop {
    fn new(arm: firmware::Config, client: arm::ClientConfig) -> Self {
        Loop {
            arm: firmware::Firmware::new(arm, Chain::mico()).expect("valid arm config"),
            client: arm::Client::new(client, TICK).expect("valid client config"),
            now_ms: 0,
            deliver: true,
            wire: Vec::new(),
        }
    }

    fn now(&self) -> SimTime {
        ms(self.now_ms)
    }

    /// One tick; `command` runs after the received frames are in and before sending.
    fn step(&mut self, command: impl FnOnce(&mut arm::Client, SimTime)) {
        let now = self.now();
        command(&mut self.client, now);
        while let Some(f) = self.client.poll_transmit(now) {
            self.arm.handle_frame(now, &f);
            self.wire.push((now, f));
        }
        self.arm.handle_tick(now);
        while let Some(f) = self.arm.poll_transmit() {
            if self.deliver {
                self.client.handle_frame(now, &f);
            }
        }
        self.now_ms += 1;
    }

    fn run(&mut self, ticks: u64, mut command: impl FnMut(&mut arm::Client, SimTime)) {
        for _ in 0..ticks {
            self.step(&mut command);
        }
    }

    fn run_with(&mut self, ticks: u64, t: Twist) {
        self.run(ticks, |c, _| c.set_twist(&t).expect("finite twist"));
    }

    /// Decoded twist pairs on the wire: (send time, counter, twist, frame).
    fn pairs(&self) -> Vec<(SimTime, u8, Twist, TwistFrame)> {
        let mut out = Vec::new();
        let mut lin = None;
        for (t, f) in &self.wire {
            match proto::Frame::decode(f)
                .expect("every wire frame decodes")
                .message
            {
                proto::Message::TwistLinear { linear_mps, frame } => {
                    lin = Some((*t, linear_mps, frame))
                }
                proto::Message::TwistAngular { angular_radps } => {
                    let (tl, v, frame) = lin.take().expect("linear half first");
                    assert_eq!(tl, *t, "both halves leave in the same tick");
                    let c = proto::Frame::decode(f).unwrap().counter.get();
                    out.push((
                        *t,
                        c,
                        Twist {
                            linear_mps: v,
                            angular_radps,
                        },
                        frame,
                    ));
                }
                _ => {}
            }
        }
        out
    }
}

fn wrap_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(core::f64::consts::TAU);
    d.min(core::f64::consts::TAU - d)
}

#[test]
fn tool_frame_twist_along_tool_z_moves_the_tool_down_in_the_base_frame() {
    let mut l = Loop::new(arm_config(), arm::ClientConfig::default());
    let start = l.arm.tool_pose_base().translation.vector;
    l.run_with(1000, twist([0.0, 0.0, 0.02, 0.0, 0.0, 0.0]));
    let end = l.arm.tool_pose_base().translation.vector;
    let d = end - start;
    // 1 s at 20 mm/s, less the lag of the first-order response (tau = 50 ms, ~1 mm) and the
    // first DSP cycle.
    assert!(d.z < -0.0175 && d.z > -0.0201, "dz = {}", d.z);
    assert!(d.x.abs() < 5e-4 && d.y.abs() < 5e-4, "drift {d:?}");
    // The client's view of the pose agrees with the arm.
    let seen = l.client.state().tool_pose_base.translation.vector;
    assert!(
        (seen - end).amax() < 1e-3,
        "client sees {seen:?}, arm at {end:?}"
    );
    let pairs = l.pairs();
    assert!(pairs.iter().all(|p| p.3 == TwistFrame::Tool));
    let c = l.client.counters();
    assert_eq!(c.twist_pairs_sent, 100);
    assert_eq!(pairs.len(), 100);
    assert!(c.reports_complete >= 99, "{c:?}");
    assert_eq!(
        c.bad_crc + c.bad_format + c.reports_incomplete + c.reports_missed,
        0
    );
    let a = l.arm.counters();
    assert_eq!(a.rejected_total(), 0, "{a:?}");
    assert_eq!(a.twists_queued, 100);
    assert_eq!(l.arm.mode(), proto::Mode::Ready);
}

#[test]
fn base_frame_twist_moves_the_tool_along_the_base_axis() {
    let cfg = arm::ClientConfig {
        twist_frame: TwistFrame::Base,
        ..arm::ClientConfig::default()
    };
    let mut l = Loop::new(arm_config(), cfg);
    let start = l.arm.tool_pose_base().translation.vector;
    l.run_with(500, twist([0.02, 0.0, 0.0, 0.0, 0.0, 0.0]));
    let d = l.arm.tool_pose_base().translation.vector - start;
    assert!(d.x > 0.008 && d.x < 0.0101, "dx = {}", d.x);
    assert!(d.y.abs() < 3e-4 && d.z.abs() < 3e-4, "drift {d:?}");
    assert!(l.pairs().iter().all(|p| p.3 == TwistFrame::Base));
}

#[test]
fn pairs_leave_at_the_command_rate_with_fresh_counters_and_never_closer_than_a_period() {
    for rate in [100.0, 200.0, 250.0, 500.0] {
        let cfg = arm::ClientConfig {
            command_rate_hz: rate,
            ..arm::ClientConfig::default()
        };
        let mut l = Loop::new(arm_config(), cfg);
        // Many set_twist calls per period must not add pairs.
        l.run(1000, |c, now| {
            let v = 0.001 * (1 + now.as_nanos() / 1_000_000 % 7) as f64;
            c.set_twist(&twist([v, 0.0, 0.0, 0.0, 0.0, 0.0])).unwrap();
        });
        let pairs = l.pairs();
        assert_eq!(pairs.len() as f64, rate, "pairs in 1 s at {rate} Hz");
        let period_ns = (1e9 / rate) as u64;
        for w in pairs.windows(2) {
            assert!(w[1].0.as_nanos() - w[0].0.as_nanos() >= period_ns);
            assert_eq!(
                w[1].1,
                (w[0].1 + 1) % 16,
                "alive counter advances by one per pair"
            );
        }
        assert_eq!(l.client.command_period().as_nanos() as u64, period_ns);
    }
}

#[test]
fn zero_request_goes_out_at_once_with_a_stop_and_the_grid_resumes_a_period_later() {
    let mut l = Loop::new(arm_config(), arm::ClientConfig::default());
    l.run_with(505, twist([0.0, 0.0, 0.02, 0.0, 0.0, 0.0]));
    let before = l.wire.len();
    l.step(|c, _| c.command_zero());
    let now_frames: Vec<_> = l.wire[before..]
        .iter()
        .map(|(t, f)| (*t, proto::Frame::decode(f).unwrap().message))
        .collect();
    assert_eq!(now_frames.len(), 3, "{now_frames:?}");
    assert!(now_frames.iter().all(|(t, _)| *t == ms(505)));
    assert_eq!(
        now_frames[0].1,
        proto::Message::Control(ControlRequest::Stop)
    );
    assert_eq!(
        now_frames[1].1,
        proto::Message::TwistLinear {
            linear_mps: Vector3::zeros(),
            frame: TwistFrame::Tool
        }
    );
    // The supervisor commands zero every tick: only the first request is urgent.
    l.run(100, |c, _| c.command_zero());
    assert_eq!(l.client.counters().zero_pairs_immediate, 1);
    let pairs = l.pairs();
    let after: Vec<_> = pairs.iter().filter(|p| p.0 > ms(505)).collect();
    assert_eq!(
        after[0].0,
        ms(520),
        "first grid point at least a period after 505 ms"
    );
    assert!(after.iter().all(|p| p.2 == Twist::zero()));
    assert_eq!(l.arm.counters().rejected_total(), 0);
}

#[test]
fn zero_command_stops_the_arm_within_the_first_order_response() {
    let mut l = Loop::new(arm_config(), arm::ClientConfig::default());
    l.run_with(503, twist([0.0, 0.0, 0.03, 0.0, 0.0, 0.1]));
    let qd0 = l.arm.qdot_radps().norm();
    assert!(qd0 > 0.05, "moving: {qd0}");
    let p0 = l.arm.tool_pose_base().translation.vector;
    // The stop takes effect at the next DSP cycle (<= 10 ms), then the joint speeds decay
    // with tau = 50 ms: after 10 ms + 5 tau they are below e^-5 of where they were.
    l.step(|c, _| c.command_zero());
    l.run(259, |c, _| c.command_zero());
    let qd = l.arm.qdot_radps().norm();
    assert!(
        qd <= qd0 * (-5.0f64).exp() * 1.05,
        "|qdot| = {qd}, from {qd0}"
    );
    // Distance coasted: at most v (10 ms + tau).
    let coast = (l.arm.tool_pose_base().translation.vector - p0).norm();
    assert!(coast < 0.03 * 0.06 * 1.1, "coasted {coast} m");
    l.run(500, |c, _| c.command_zero());
    assert!(l.arm.qdot_radps().norm() < 1e-6);
    assert!(l.client.state().qdot_radps.amax() < 1e-3);
}

#[test]
fn a_refused_twist_never_reaches_the_wire_and_zero_goes_out_instead() {
    let mut l = Loop::new(arm_config(), arm::ClientConfig::default());
    l.run_with(200, twist([0.0, 0.0, 0.02, 0.0, 0.0, 0.0]));
    let bad = [
        twist([0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0]),
        twist([0.0, 0.0, 0.0, 0.0, 0.0, f64::INFINITY]),
        twist([4.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
    ];
    let err = l.client.set_twist(&bad[0]).unwrap_err();
    assert!(
        matches!(
            err,
            arm::ClientError::NonFiniteTwist {
                component: "vy",
                ..
            }
        ),
        "{err}"
    );
    assert_eq!(l.client.latest_twist(), Twist::zero());
    let err = l.client.set_twist(&bad[1]).unwrap_err();
    assert!(matches!(
        err,
        arm::ClientError::NonFiniteTwist {
            component: "wz",
            ..
        }
    ));
    let err = l.client.set_twist(&bad[2]).unwrap_err();
    assert!(matches!(
        err,
        arm::ClientError::TwistOutOfRange {
            component: "vx",
            ..
        }
    ));
    let t_bad = l.now();
    let qd_before = l.arm.qdot_radps().norm();
    // Keep feeding the NaN twist every tick, as a broken policy would.
    l.run(300, |c, _| assert!(c.set_twist(&bad[0]).is_err()));
    assert_eq!(l.client.counters().commands_refused, 303);
    for p in l.pairs().iter().filter(|p| p.0 >= t_bad) {
        assert_eq!(p.2, Twist::zero());
    }
    assert_eq!(l.arm.counters().rejected_total(), 0);
    assert!(l.arm.qdot_radps().norm() < 0.01 * qd_before, "arm stopped");
}

#[test]
fn status_decoding_matches_the_firmware_ground_truth_within_resolution() {
    let mut l = Loop::new(arm_config(), arm::ClientConfig::default());
    let mut checked = 0;
    for k in 0..1200u64 {
        let w = if k < 600 { 0.2 } else { -0.2 };
        l.step(|c, _| {
            c.set_twist(&twist([0.01, -0.01, 0.015, w, 0.1, -w]))
                .unwrap()
        });
        let now = ms(l.now_ms - 1);
        let s = *l.client.state();
        if !(s.complete && s.rx_time == now) {
            continue;
        }
        checked += 1;
        let q = l.arm.q_rad();
        let qd = l.arm.qdot_radps();
        for i in 0..6 {
            assert!(
                wrap_diff(s.q_rad[i], q[i]) <= 0.005f64.to_radians() + 1e-9,
                "q{i}"
            );
            assert!(
                (s.qdot_radps[i] - qd[i]).abs() <= 0.005f64.to_radians() + 1e-9,
                "qd{i}"
            );
        }
        let pose = l.arm.tool_pose_base();
        assert!(
            (s.tool_pose_base.translation.vector - pose.translation.vector).amax() <= 0.5e-4 + 1e-9
        );
        assert!(s.tool_pose_base.rotation.angle_to(&pose.rotation) < 2e-4);
        assert_eq!(s.mode, l.arm.mode());
        assert_eq!(s.faults, l.arm.faults());
        let input = ArmInput::from(&s);
        assert_eq!(input.rx_time, Some(now));
        assert!(!input.fault);
    }
    assert_eq!(checked, 120, "one report every 10 ms");
    assert!(
        l.arm.qdot_radps().norm() > 0.01,
        "the arm moved during the check"
    );
}

#[test]
fn the_client_enables_an_arm_that_starts_disabled_once_and_only_at_start() {
    let arm = firmware::Config {
        start_enabled: false,
        ..arm_config()
    };
    let mut l = Loop::new(arm.clone(), arm::ClientConfig::default());
    l.run_with(30, twist([0.0, 0.0, 0.02, 0.0, 0.0, 0.0]));
    assert_eq!(l.arm.mode(), proto::Mode::Ready);
    assert_eq!(l.client.counters().enables_sent, 1);
    let z0 = l.arm.tool_pose_base().translation.z;
    l.run_with(300, twist([0.0, 0.0, 0.02, 0.0, 0.0, 0.0]));
    assert!(
        l.arm.tool_pose_base().translation.z < z0 - 0.004,
        "moves once enabled"
    );
    // Someone disables it: the client does not override that.
    assert!(l.client.request(ControlRequest::Disable));
    l.run(300, |c, _| c.command_zero());
    assert_eq!(l.arm.mode(), proto::Mode::Disabled);
    assert_eq!(l.client.state().mode, proto::Mode::Disabled);
    assert_eq!(l.client.counters().enables_sent, 1);

    let cfg = arm::ClientConfig {
        enable_at_start: false,
        ..arm::ClientConfig::default()
    };
    let mut l = Loop::new(arm, cfg);
    l.run_with(300, twist([0.0, 0.0, 0.02, 0.0, 0.0, 0.0]));
    assert_eq!(l.arm.mode(), proto::Mode::Disabled);
    assert_eq!(l.client.counters().enables_sent, 0);
    assert!(l.arm.counters().twists_dropped_not_ready > 0);
}

#[test]
fn the_arm_is_lost_from_start_until_a_report_and_after_the_status_timeout() {
    let mut l = Loop::new(arm_config(), arm::ClientConfig::default());
    assert!(l.client.lost(ms(0)));
    l.run(100, |c, _| c.command_zero());
    let last = l.client.state().rx_time;
    assert_eq!(last, ms(90));
    assert!(!l.client.lost(ms(99)));
    l.deliver = false;
    l.run(100, |c, _| c.command_zero());
    assert_eq!(l.client.state().rx_time, last);
    assert!(!l.client.lost(ms(140)), "exactly the timeout is not lost");
    assert!(l.client.lost(ms(141)));
    assert!(ArmInput::from(l.client.state()).rx_time == Some(last));
}

#[test]
fn bad_and_foreign_frames_are_counted_and_never_used() {
    let mut l = Loop::new(arm_config(), arm::ClientConfig::default());
    l.run(50, |c, _| c.command_zero());
    let before = *l.client.state();
    let c0 = *l.client.counters();
    // Forge a status report with mode Fault, then break it in every way.
    let mut d = [2u8, 1, 0, 0, 0, 0, 0x0C, 0];
    d[7] = proto::frame_crc(0x180, &d[..7]);
    let good = CanFrame::standard(0x180, &d).unwrap();
    let mut bad_crc = d;
    bad_crc[7] ^= 0x01;
    let c = &mut l.client;
    let now = ms(50);
    c.handle_frame(now, &CanFrame::standard(0x180, &bad_crc).unwrap());
    c.handle_frame(now, &CanFrame::standard(0x180, &d[..7]).unwrap());
    let mut reserved = d;
    reserved[1] = 0x80;
    reserved[7] = proto::frame_crc(0x180, &reserved[..7]);
    c.handle_frame(now, &CanFrame::standard(0x180, &reserved).unwrap());
    c.handle_frame(now, &CanFrame::standard(0x187, &[0; 8]).unwrap());
    c.handle_frame(now, &CanFrame::standard(0x100, &[0; 8]).unwrap());
    c.handle_frame(now, &CanFrame::standard(0x201, &[0; 8]).unwrap());
    c.handle_frame(now, &CanFrame::extended(0x180, &d).unwrap());
    // One good frame alone does not make a report.
    c.handle_frame(now, &good);
    let k = c.counters();
    assert_eq!(k.bad_crc - c0.bad_crc, 1);
    assert_eq!(k.bad_format - c0.bad_format, 3);
    assert_eq!(k.ignored_commands - c0.ignored_commands, 1);
    assert_eq!(k.ignored_foreign - c0.ignored_foreign, 2);
    assert_eq!(
        *c.state(),
        before,
        "no partial or bad frame reaches the state"
    );
    // The half report is abandoned when the arm's next report starts.
    l.run(20, |c, _| c.command_zero());
    assert_eq!(
        l.client.counters().reports_incomplete - c0.reports_incomplete,
        1
    );
    assert_eq!(l.client.state().mode, proto::Mode::Ready);
}

#[test]
fn a_report_with_a_missing_frame_is_dropped_and_the_gap_counted() {
    let mut arm = firmware::Firmware::new(arm_config(), Chain::mico()).unwrap();
    let mut client = arm::Client::new(arm::ClientConfig::default(), TICK).unwrap();
    for t in 0..60u64 {
        arm.handle_tick(ms(t));
        while let Some(f) = arm.poll_transmit() {
            // Lose the tool position of the report at 20 ms.
            if !(t == 20 && f.standard_id() == Some(0x185)) {
                client.handle_frame(ms(t), &f);
            }
        }
        if t == 20 {
            assert_eq!(
                client.state().rx_time,
                ms(10),
                "the 20 ms report never completes"
            );
        }
    }
    let k = client.counters();
    assert_eq!(k.reports_complete, 5);
    assert_eq!(k.reports_incomplete, 1);
    assert_eq!(k.reports_missed, 1);
}

#[test]
fn invalid_configs_are_refused_naming_the_field() {
    let base = arm::ClientConfig::default();
    let cases: [(arm::ClientConfig, Duration, &str); 9] = [
        (
            arm::ClientConfig {
                command_rate_hz: 99.0,
                ..base.clone()
            },
            TICK,
            "command_rate_hz",
        ),
        (
            arm::ClientConfig {
                command_rate_hz: 1001.0,
                ..base.clone()
            },
            TICK,
            "command_rate_hz",
        ),
        (
            arm::ClientConfig {
                command_rate_hz: f64::NAN,
                ..base.clone()
            },
            TICK,
            "command_rate_hz",
        ),
        (
            arm::ClientConfig {
                command_rate_hz: 300.0,
                ..base.clone()
            },
            TICK,
            "divide",
        ),
        (base.clone(), Duration::from_millis(3), "divide"),
        (base.clone(), Duration::from_millis(20), "divide"),
        (base.clone(), Duration::ZERO, "base_period"),
        (
            arm::ClientConfig {
                status_timeout_s: 0.001,
                ..base.clone()
            },
            TICK,
            "status_timeout_s",
        ),
        (
            arm::ClientConfig {
                status_timeout_s: f64::INFINITY,
                ..base.clone()
            },
            TICK,
            "status_timeout_s",
        ),
    ];
    for (cfg, period, needle) in cases {
        let err = cfg.validate(period).expect_err(needle);
        assert!(
            err.to_string().contains(needle),
            "{err} should name {needle}"
        );
        assert!(arm::Client::new(cfg, period).is_err());
    }
    for (rate, period) in [
        (100.0, TICK),
        (250.0, TICK),
        (100.0, Duration::from_micros(500)),
        (1000.0, TICK),
    ] {
        let cfg = arm::ClientConfig {
            command_rate_hz: rate,
            ..base.clone()
        };
        assert!(cfg.validate(period).is_ok(), "{rate} Hz at {period:?}");
    }
}

#[test]
fn config_reads_from_toml_with_defaults_and_refuses_unknown_fields() {
    let cfg: arm::ClientConfig =
        toml::from_str("twist_frame = \"base\"\ncommand_rate_hz = 200.0\n").unwrap();
    assert_eq!(cfg.twist_frame, TwistFrame::Base);
    assert_eq!(cfg.command_rate_hz, 200.0);
    assert!(cfg.enable_at_start);
    let default: arm::ClientConfig = toml::from_str("").unwrap();
    assert_eq!(default, arm::ClientConfig::default());
    assert_eq!(default.twist_frame, TwistFrame::Tool);
    assert!(toml::from_str::<arm::ClientConfig>("rate = 100.0").is_err());
    assert!(toml::from_str::<arm::ClientConfig>("twist_frame = \"world\"").is_err());
}

fn component() -> impl Strategy<Value = f64> {
    prop_oneof![
        6 => -0.3f64..0.3,
        1 => Just(0.0),
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => -100.0f64..100.0,
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn every_pair_on_the_wire_is_the_last_accepted_twist_or_zero(
        cmds in prop::collection::vec(prop::array::uniform6(component()), 1..60)
    ) {
        let mut client = arm::Client::new(arm::ClientConfig::default(), TICK).unwrap();
        let mut accepted;
        let mut lin = None;
        for (k, c) in cmds.iter().enumerate() {
            let t = twist(*c);
            match client.set_twist(&t) {
                Ok(()) => accepted = t,
                Err(_) => accepted = Twist::zero(),
            }
            // Three ticks per command.
            for j in 0..3u64 {
                let now = ms(3 * k as u64 + j);
                while let Some(f) = client.poll_transmit(now) {
                    let dec = proto::Frame::decode(&f);
                    prop_assert!(dec.is_ok(), "frame {:?} does not decode", f);
                    match dec.unwrap().message {
                        proto::Message::TwistLinear { linear_mps, .. } => lin = Some(linear_mps),
                        proto::Message::TwistAngular { angular_radps } => {
                            let v = lin.take().unwrap();
                            let sent = Twist { linear_mps: v, angular_radps };
                            let d = (sent.to_vector() - accepted.to_vector()).amax();
                            prop_assert!(d <= 0.5e-3 + 1e-12, "sent {:?}, accepted {:?}", sent, accepted);
                        }
                        _ => {}
                    }
                }
            }
        }
    }
}
