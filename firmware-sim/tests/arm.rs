//! Behaviour of the arm firmware against a mock kinematic model (a decoupled "Cartesian" arm:
//! joints 1-3 are the tool position, joints 4-6 its rotation vector, J = identity), so these
//! tests do not depend on the Mico chain.

use firmware_sim::arm::firmware;
use firmware_sim::arm::kinematics::{self, Kinematics};
use firmware_sim::arm::proto;
use firmware_sim::{CanFrame, Device, SimTime, Twist};
use nalgebra::{Isometry3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};
use proptest::prelude::*;

/// Joints 1-3: tool position (m); joints 4-6: rotation vector (rad); J = identity (exact for
/// the position, the small-angle approximation for the rotation).
#[derive(Debug, Clone, Copy)]
struct CartesianArm;

impl kinematics::Kinematics for CartesianArm {
    fn fk_jacobian(&self, q: &Vector6<f64>) -> (Isometry3<f64>, Matrix6<f64>) {
        let pose = Isometry3::from_parts(
            Translation3::new(q[0], q[1], q[2]),
            UnitQuaternion::from_scaled_axis(Vector3::new(q[3], q[4], q[5])),
        );
        (pose, Matrix6::identity())
    }
}

/// A Jacobian whose last column almost vanishes: near singular everywhere.
#[derive(Debug, Clone, Copy)]
struct NearSingularArm;

impl kinematics::Kinematics for NearSingularArm {
    fn fk_jacobian(&self, q: &Vector6<f64>) -> (Isometry3<f64>, Matrix6<f64>) {
        let mut j = Matrix6::identity();
        j[(5, 5)] = 0.001;
        (CartesianArm.fk_jacobian(q).0, j)
    }
}

/// kinematics::Kinematics that breaks: NaN Jacobian.
#[derive(Debug, Clone, Copy)]
struct BrokenArm;

impl kinematics::Kinematics for BrokenArm {
    fn fk_jacobian(&self, q: &Vector6<f64>) -> (Isometry3<f64>, Matrix6<f64>) {
        (
            CartesianArm.fk_jacobian(q).0,
            Matrix6::from_element(f64::NAN),
        )
    }
}

/// [`CartesianArm`] that counts its evaluations.
#[derive(Debug, Default)]
struct CountingArm(std::cell::Cell<u64>);

impl kinematics::Kinematics for CountingArm {
    fn fk_jacobian(&self, q: &Vector6<f64>) -> (Isometry3<f64>, Matrix6<f64>) {
        self.0.set(self.0.get() + 1);
        CartesianArm.fk_jacobian(q)
    }
}

fn test_config() -> firmware::Config {
    firmware::Config {
        q0_rad: [0.0; 6],
        joint2_limits_rad: [-0.5, 0.5],
        joint3_limits_rad: [-0.5, 0.5],
        joint_speed_limits_radps: firmware_sim::arm::firmware::JOINT_SPEED_MAX_RADPS,
        ..firmware::Config::default()
    }
}

fn v6(v: [f64; 6]) -> Twist {
    Twist::from_vector(&Vector6::from_column_slice(&v))
}

/// A simulated-time harness: 1 ms ticks, frames sent at the current time before its tick.
struct Bench<K: kinematics::Kinematics> {
    arm: firmware::Firmware<K>,
    now_ns: u64,
    counter: proto::AliveCounter,
    control_counter: proto::AliveCounter,
    rx: Vec<CanFrame>,
}

impl<K: kinematics::Kinematics> Bench<K> {
    fn new(cfg: firmware::Config, kin: K) -> Self {
        Bench {
            arm: firmware::Firmware::new(cfg, kin).expect("valid config"),
            now_ns: 0,
            counter: proto::AliveCounter::default(),
            control_counter: proto::AliveCounter::default(),
            rx: Vec::new(),
        }
    }

    fn now(&self) -> SimTime {
        SimTime::from_nanos(self.now_ns)
    }

    fn send(&mut self, f: &CanFrame) {
        let now = self.now();
        self.arm.handle_frame(now, f);
    }

    fn send_twist(&mut self, v: [f64; 6], frame: proto::TwistFrame) {
        let frames = proto::encode_twist(&v6(v), frame, self.counter).expect("encodable");
        self.counter = self.counter.next();
        for f in &frames {
            self.send(f);
        }
    }

    fn send_control(&mut self, r: proto::ControlRequest) {
        let f = proto::encode_control(r, self.control_counter).expect("encodable");
        self.control_counter = self.control_counter.next();
        self.send(&f);
    }

    /// Ticks at the current time, then advances by 1 ms.
    fn tick(&mut self) {
        let now = self.now();
        self.arm.handle_tick(now);
        while let Some(f) = self.arm.poll_transmit() {
            self.rx.push(f);
        }
        self.now_ns += 1_000_000;
    }

    fn idle_ms(&mut self, ms: u64) {
        for _ in 0..ms {
            self.tick();
        }
    }

    /// For `ms` milliseconds, sends `v` at every multiple of `every_ms` and ticks.
    fn command_ms(&mut self, v: [f64; 6], frame: proto::TwistFrame, ms: u64, every_ms: u64) {
        for _ in 0..ms {
            if (self.now_ns / 1_000_000) % every_ms == 0 {
                self.send_twist(v, frame);
            }
            self.tick();
        }
    }

    fn last_status(&self) -> proto::Status {
        self.rx
            .iter()
            .rev()
            .find(|f| f.standard_id() == Some(0x180))
            .map(
                |f| match proto::Frame::decode(f).expect("status decodes").message {
                    proto::Message::Status(s) => s,
                    other => panic!("0x180 decoded as {other:?}"),
                },
            )
            .expect("a status frame was sent")
    }
}

fn approx(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

#[test]
fn joint_velocity_step_response_is_first_order_with_the_configured_time_constant() {
    for tau in [0.02, 0.05, 0.1] {
        let cfg = firmware::Config {
            velocity_time_constant_s: tau,
            watchdog_timeout_s: 1.0,
            ..test_config()
        };
        let mut b = Bench::new(cfg, CartesianArm);
        let tau_ms = (tau * 1000.0).round() as u64;
        // Step at t = 0 (a DSP boundary), commands at 100 Hz.
        let step = [0.1, 0.0, 0.0, 0.0, 0.0, 0.0];
        b.command_ms(step, proto::TwistFrame::Base, tau_ms + 1, 10); // up to t = tau
        let qd = b.arm.qdot_radps()[0];
        let want = 0.1 * (1.0 - (-1.0f64).exp());
        assert!(
            approx(qd, want, 1e-9),
            "tau {tau}: qdot(tau) = {qd}, want {want}"
        );
        // Position is the integral of the response: 0.1 * tau * e^-1.
        let q = b.arm.q_rad()[0];
        assert!(approx(q, 0.1 * tau * (-1.0f64).exp(), 1e-9), "q(tau) = {q}");
        b.command_ms(step, proto::TwistFrame::Base, 2 * tau_ms, 10); // up to t = 3 tau
        let qd = b.arm.qdot_radps()[0];
        assert!(
            approx(qd, 0.1 * (1.0 - (-3.0f64).exp()), 1e-9),
            "qdot(3 tau) = {qd}"
        );
        // The ground-truth tool twist is J qdot.
        assert!(approx(b.arm.tool_twist_base().linear_mps.x, qd, 1e-12));
    }
}

#[test]
fn commands_take_effect_only_on_dsp_cycle_boundaries() {
    let mut b = Bench::new(test_config(), CartesianArm);
    b.idle_ms(3);
    b.send_twist([0.1, 0.0, 0.0, 0.0, 0.0, 0.0], proto::TwistFrame::Base); // at t = 3 ms
    b.idle_ms(7); // ticks 3..=9 ms
    assert_eq!(b.arm.qdot_target_radps()[0], 0.0);
    assert_eq!(b.arm.qdot_radps()[0], 0.0);
    assert_eq!(b.arm.fifo_len(), 1);
    b.tick(); // t = 10 ms: DSP cycle
    assert!(approx(b.arm.qdot_target_radps()[0], 0.1, 1e-12));
    assert_eq!(b.arm.last_cycle().at, SimTime::from_millis(10));
    assert_eq!(b.arm.fifo_len(), 0);
}

#[test]
fn the_result_does_not_depend_on_the_bench_tick_step() {
    // Same frames at the same times; one arm ticked every 1 ms, the other every 25 ms.
    let mut fine = firmware::Firmware::new(test_config(), CartesianArm).unwrap();
    let mut coarse = firmware::Firmware::new(test_config(), CartesianArm).unwrap();
    let mut counter = proto::AliveCounter::default();
    for ms in 0..=200u64 {
        let now = SimTime::from_millis(ms);
        if ms % 23 == 3 && ms < 150 {
            let v = 0.001 * ms as f64;
            let frames = proto::encode_twist(
                &v6([v, -v, 0.5 * v, 0.0, 0.0, 0.01]),
                proto::TwistFrame::Base,
                counter,
            )
            .unwrap();
            counter = counter.next();
            for f in &frames {
                fine.handle_frame(now, f);
                coarse.handle_frame(now, f);
            }
        }
        fine.handle_tick(now);
        while fine.poll_transmit().is_some() {}
        if ms % 25 == 0 {
            coarse.handle_tick(now);
            while coarse.poll_transmit().is_some() {}
            assert!(
                (fine.q_rad() - coarse.q_rad()).amax() < 1e-12,
                "t = {ms} ms: {:?} vs {:?}",
                fine.q_rad(),
                coarse.q_rad()
            );
            assert!((fine.qdot_radps() - coarse.qdot_radps()).amax() < 1e-12);
        }
    }
    assert!(fine.q_rad()[0] > 0.0);
}

#[test]
fn a_tick_evaluates_the_kinematics_once_and_the_tool_state_follows_the_joints() {
    let mut b = Bench::new(test_config(), CountingArm::default());
    for k in 0..100 {
        if k % 10 == 0 {
            b.send_twist([0.01, -0.02, 0.005, 0.0, 0.1, 0.0], proto::TwistFrame::Base);
        }
        let before = b.arm.kinematics().0.get();
        b.tick();
        // DSP cycle, status report and the plant's tool state share one evaluation.
        let (pose, twist) = b.arm.tool_state();
        assert_eq!(b.arm.kinematics().0.get() - before, 1, "tick {k}");
        let (fresh_pose, fresh_j) = CartesianArm.fk_jacobian(&b.arm.q_rad());
        assert_eq!(pose, fresh_pose, "tick {k}");
        assert_eq!(b.arm.tool_pose_base(), fresh_pose, "tick {k}");
        assert_eq!(
            twist,
            Twist::from_vector(&(fresh_j * b.arm.qdot_radps())),
            "tick {k}"
        );
    }
    assert!(b.arm.q_rad()[0] > 0.0, "the arm moved");
}

#[test]
fn joint_velocities_come_to_exactly_zero_at_rest_and_never_go_subnormal() {
    let mut b = Bench::new(test_config(), CartesianArm);
    b.command_ms(
        [0.05, 0.0, 0.0, 0.0, 0.2, 0.0],
        proto::TwistFrame::Base,
        200,
        10,
    );
    // The watchdog stops the commands; after 1 s at rest the lag is tiny but real.
    b.idle_ms(1000);
    let qd = b.arm.qdot_radps();
    assert!(qd[0] != 0.0 && qd[0].abs() < 1e-6, "{qd:?}");
    let mut max_abs = 0.0f64;
    for _ in 0..40_000 {
        b.tick();
        for v in b.arm.qdot_radps().iter() {
            assert!(*v == 0.0 || v.is_normal(), "subnormal joint velocity {v:e}");
            max_abs = max_abs.max(v.abs());
        }
    }
    assert_eq!(b.arm.qdot_radps(), Vector6::zeros());
    let (_, twist) = b.arm.tool_state();
    assert_eq!(twist, Twist::zero());
    assert!(max_abs < 1e-6);
}

#[test]
fn watchdog_halts_the_arm_after_the_timeout_and_latches_its_flag_until_the_next_twist() {
    let v = [0.05, 0.0, 0.0, 0.0, 0.0, 0.0];
    let mut b = Bench::new(test_config(), CartesianArm);
    // Two twists per DSP cycle for 300 ms: the FIFO holds ~30 twists (300 ms) at the stop.
    b.command_ms(v, proto::TwistFrame::Base, 300, 5);
    assert!(b.arm.fifo_len() >= 29);
    b.idle_ms(95); // t = 395 ms: 100 ms since the last twist (at 295 ms), not more
    assert!(!b.arm.flags().contains(proto::Flags::WATCHDOG));
    assert!(
        b.arm.qdot_target_radps()[0] > 0.0,
        "still draining the FIFO"
    );
    b.idle_ms(20); // DSP at 400 ms and 410 ms: 105+ ms since the last twist
    assert!(b.arm.flags().contains(proto::Flags::WATCHDOG));
    assert_eq!(b.arm.counters().watchdog_trips, 1);
    assert_eq!(b.arm.fifo_len(), 0, "the watchdog empties the FIFO");
    assert_eq!(b.arm.qdot_target_radps(), Vector6::zeros());
    b.idle_ms(1000);
    assert!(b.arm.qdot_radps().amax() < 1e-6, "arm came to rest");
    assert!(b.last_status().flags.contains(proto::Flags::WATCHDOG));
    assert_eq!(b.arm.counters().watchdog_trips, 1, "trips once per silence");
    // The next complete twist clears the flag.
    b.send_twist(v, proto::TwistFrame::Base);
    assert!(!b.arm.flags().contains(proto::Flags::WATCHDOG));
    b.idle_ms(20);
    assert!(!b.last_status().flags.contains(proto::Flags::WATCHDOG));
}

#[test]
fn bad_crc_repeated_or_stale_counter_wrong_dlc_and_invalid_frames_are_refused_counted_and_do_not_move_the_arm()
 {
    let mut b = Bench::new(test_config(), CartesianArm);
    // A valid zero twist with counter 0 establishes the counter history.
    b.send_twist([0.0; 6], proto::TwistFrame::Base);
    let moving = v6([0.1, 0.1, 0.0, 0.0, 0.0, 0.3]);
    let c = |n| proto::AliveCounter::new(n).unwrap();
    // Bad CRC on both halves (counter 1).
    for f in proto::encode_twist(&moving, proto::TwistFrame::Base, c(1)).unwrap() {
        let mut d: [u8; 8] = f.data().try_into().unwrap();
        d[7] ^= 0x01;
        b.send(&CanFrame::standard(f.standard_id().unwrap(), &d).unwrap());
    }
    // Repeated counter 0.
    for f in proto::encode_twist(&moving, proto::TwistFrame::Base, c(0)).unwrap() {
        b.send(&f);
    }
    // Stale: counter 0 - 1 = 15 (step 15 > 7).
    for f in proto::encode_twist(&moving, proto::TwistFrame::Base, c(15)).unwrap() {
        b.send(&f);
    }
    // Wrong DLC: the first 7 bytes only; and a remote frame.
    let [lin, _] = proto::encode_twist(&moving, proto::TwistFrame::Base, c(1)).unwrap();
    b.send(&CanFrame::standard(0x100, &lin.data()[..7]).unwrap());
    b.send(
        &CanFrame::new_remote(
            firmware_sim::util::frame::StandardId::new(0x100).unwrap(),
            8,
        )
        .unwrap(),
    );
    // Invalid value (VX = -32768) with a correct CRC.
    let mut d = [0x00, 0x80, 0, 0, 0, 0, 0x01, 0];
    d[7] = proto::frame_crc(0x100, &d[..7]);
    b.send(&CanFrame::standard(0x100, &d).unwrap());
    // Unassigned command id, and a status frame sent to the arm.
    let mut d = [0u8; 8];
    d[7] = proto::frame_crc(0x102, &d[..7]);
    b.send(&CanFrame::standard(0x102, &d).unwrap());
    let status = proto::Frame::new(proto::Message::Status(proto::Status::default()), c(0))
        .encode()
        .unwrap();
    b.send(&status);
    // Not for the arm at all: a NETCANOEM request and an extended frame.
    b.send(&CanFrame::standard(0x200, &[]).unwrap());
    b.send(&CanFrame::extended(0x100, &[0; 8]).unwrap());

    b.idle_ms(200);
    assert_eq!(
        b.arm.q_rad(),
        Vector6::zeros(),
        "no refused frame moved the arm"
    );
    let k = *b.arm.counters();
    assert_eq!(
        k,
        firmware::Counters {
            frames_accepted: 2,
            rejected_bad_crc: 2,
            rejected_repeated_counter: 2,
            rejected_stale_counter: 2,
            rejected_wrong_dlc: 1,
            rejected_remote: 1,
            rejected_invalid_value: 1,
            rejected_unknown_id: 2,
            ignored_foreign: 2,
            twists_queued: 1,
            ..k
        }
    );
    let s = b.last_status();
    assert_eq!(
        (s.rejected_crc, s.rejected_counter, s.rejected_format),
        (2, 4, 5)
    );
}

#[test]
fn sending_two_twists_per_dsp_cycle_keeps_the_arm_moving_after_the_commands_stop() {
    let v = [0.05, 0.0, 0.0, 0.0, 0.0, 0.0];
    let cfg = firmware::Config {
        watchdog_timeout_s: 5.0,
        ..test_config()
    };
    // 2 per cycle for 500 ms: 100 queued, 50 executed, 50 left = 500 ms more motion.
    let mut fast = Bench::new(cfg.clone(), CartesianArm);
    fast.command_ms(v, proto::TwistFrame::Base, 500, 5);
    assert_eq!(fast.arm.fifo_len(), 50);
    fast.idle_ms(490); // t = 990 ms: the last queued twist executes now
    assert!(approx(fast.arm.qdot_target_radps()[0], 0.05, 1e-12));
    fast.idle_ms(20); // t = 1000 ms: FIFO empty
    assert_eq!(fast.arm.qdot_target_radps()[0], 0.0);
    assert!(fast.arm.flags().contains(proto::Flags::FIFO_EMPTY));
    // One per cycle: the arm stops at the first cycle after the last command.
    let mut paced = Bench::new(cfg, CartesianArm);
    paced.command_ms(v, proto::TwistFrame::Base, 500, 10);
    paced.idle_ms(11);
    assert_eq!(paced.arm.qdot_target_radps()[0], 0.0);
    assert!(fast.arm.q_rad()[0] > paced.arm.q_rad()[0] + 0.02);
}

#[test]
fn a_full_fifo_drops_new_twists_and_reports_the_overflow() {
    let cfg = firmware::Config {
        fifo_depth: 5,
        ..test_config()
    };
    let mut b = Bench::new(cfg, CartesianArm);
    for _ in 0..8 {
        b.send_twist([0.01, 0.0, 0.0, 0.0, 0.0, 0.0], proto::TwistFrame::Base);
    }
    assert_eq!(b.arm.counters().twists_queued, 5);
    assert_eq!(b.arm.counters().twists_dropped_fifo_full, 3);
    b.tick();
    assert!(b.last_status().flags.contains(proto::Flags::FIFO_OVERFLOW));
    b.idle_ms(10);
    assert!(!b.last_status().flags.contains(proto::Flags::FIFO_OVERFLOW));
}

#[test]
fn joints_2_and_3_stop_at_their_position_limits_and_raise_the_flag() {
    let cfg = firmware::Config {
        joint2_limits_rad: [-0.5, 0.05],
        joint3_limits_rad: [-0.04, 0.5],
        watchdog_timeout_s: 1.0,
        ..test_config()
    };
    let mut b = Bench::new(cfg, CartesianArm);
    let mut saw_flag = false;
    for _ in 0..200 {
        b.command_ms(
            [0.05, 0.1, -0.1, 0.0, 0.0, 0.0],
            proto::TwistFrame::Base,
            10,
            10,
        );
        let q = b.arm.q_rad();
        assert!(q[1] <= 0.05 + 1e-12 && q[2] >= -0.04 - 1e-12, "{q:?}");
        saw_flag |= b.last_status().flags.contains(proto::Flags::JOINT_LIMIT);
    }
    let q = b.arm.q_rad();
    assert!(saw_flag);
    assert!(b.arm.flags().contains(proto::Flags::JOINT_LIMIT));
    assert!(
        q[1] > 0.03 && q[2] < -0.02,
        "joints got close to the limits: {q:?}"
    );
    // Joint 1 was not held back: ~0.05 m/s for 2 s.
    assert!(approx(q[0], 0.1, 0.005), "{q:?}");
}

#[test]
fn cartesian_and_joint_speed_limits_clamp_the_command() {
    // Cartesian clamp: 0.5 m/s -> 0.2 m/s, 2 rad/s -> 0.5 rad/s, direction kept.
    let cfg = firmware::Config {
        angular_speed_limit_radps: 0.5,
        ..test_config()
    };
    let mut b = Bench::new(cfg, CartesianArm);
    b.send_twist([0.3, 0.4, 0.0, 0.0, 0.0, 2.0], proto::TwistFrame::Base);
    b.tick();
    let t = b.arm.qdot_target_radps();
    assert!(
        approx(t[0], 0.12, 1e-12) && approx(t[1], 0.16, 1e-12),
        "{t:?}"
    );
    assert!(approx(t[5], 0.5, 1e-12));
    assert!(
        b.arm
            .flags()
            .contains(proto::Flags::CARTESIAN_SPEED_CLAMPED)
    );
    assert!(!b.arm.flags().contains(proto::Flags::JOINT_SPEED_CLAMPED));
    // Joint clamp: joint 1 limited to 0.1 rad/s scales the whole vector uniformly.
    let mut limits = firmware_sim::arm::firmware::JOINT_SPEED_MAX_RADPS;
    limits[0] = 0.1;
    let cfg = firmware::Config {
        joint_speed_limits_radps: limits,
        ..test_config()
    };
    let mut b = Bench::new(cfg, CartesianArm);
    b.send_twist([0.15, 0.075, 0.0, 0.0, 0.0, 0.3], proto::TwistFrame::Base);
    b.tick();
    let t = b.arm.qdot_target_radps();
    assert!(
        approx(t[0], 0.1, 1e-12) && approx(t[1], 0.05, 1e-12),
        "{t:?}"
    );
    assert!(approx(t[5], 0.2, 1e-12));
    assert!(approx(b.arm.last_cycle().speed_scale, 2.0 / 3.0, 1e-12));
    assert!(b.arm.flags().contains(proto::Flags::JOINT_SPEED_CLAMPED));
    assert!(
        !b.arm
            .flags()
            .contains(proto::Flags::CARTESIAN_SPEED_CLAMPED)
    );
}

#[test]
fn tool_frame_twists_are_rotated_into_the_base_frame_by_the_tool_rotation() {
    let mut cfg = test_config();
    cfg.q0_rad[5] = core::f64::consts::FRAC_PI_2; // tool rotated 90 deg about base z
    let cmd = [0.1, 0.0, 0.02, 0.3, 0.0, 0.0];
    let mut base = Bench::new(cfg.clone(), CartesianArm);
    base.send_twist(cmd, proto::TwistFrame::Base);
    base.tick();
    let tb = base.arm.qdot_target_radps();
    assert!(
        (tb - Vector6::from_column_slice(&cmd)).amax() < 1e-12,
        "{tb:?}"
    );
    let mut tool = Bench::new(cfg, CartesianArm);
    tool.send_twist(cmd, proto::TwistFrame::Tool);
    tool.tick();
    let tt = tool.arm.qdot_target_radps();
    // R_e = Rz(90 deg): tool x -> base y, tool z -> base z.
    let want = Vector6::new(0.0, 0.1, 0.02, 0.0, 0.3, 0.0);
    assert!((tt - want).amax() < 1e-12, "{tt:?}");
    let r = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), core::f64::consts::FRAC_PI_2);
    let tw = tool.arm.last_cycle().twist_base;
    assert!((tw.linear_mps - r * Vector3::new(0.1, 0.0, 0.02)).amax() < 1e-12);
}

#[test]
fn a_near_singular_jacobian_is_flagged_and_its_inverse_stays_bounded() {
    let mut b = Bench::new(test_config(), NearSingularArm);
    b.send_twist([0.0, 0.0, 0.0, 0.0, 0.0, 0.5], proto::TwistFrame::Base);
    b.tick();
    assert!(b.arm.flags().contains(proto::Flags::NEAR_SINGULAR));
    assert!(b.arm.last_cycle().damping > 0.0);
    // The exact inverse would ask for 500 rad/s; damped least squares asks for far less.
    assert!(b.arm.qdot_target_radps()[5].abs() < 1.0);
    assert!(b.last_status().flags.contains(proto::Flags::NEAR_SINGULAR));
}

#[test]
fn non_finite_kinematics_faults_the_arm_until_clear_fault() {
    let mut b = Bench::new(test_config(), BrokenArm);
    b.send_twist([0.1, 0.0, 0.0, 0.0, 0.0, 0.0], proto::TwistFrame::Base);
    b.tick();
    assert_eq!(b.arm.mode(), proto::Mode::Fault);
    assert!(
        b.arm
            .faults()
            .contains(firmware_sim::arm::proto::Faults::KINEMATICS)
    );
    assert_eq!(b.arm.qdot_target_radps(), Vector6::zeros());
    b.send_twist([0.1, 0.0, 0.0, 0.0, 0.0, 0.0], proto::TwistFrame::Base);
    assert_eq!(b.arm.counters().twists_dropped_not_ready, 1);
    b.send_control(proto::ControlRequest::Enable);
    assert_eq!(b.arm.counters().control_refused, 1);
    assert_eq!(b.last_status().mode, proto::Mode::Fault);
    b.send_control(proto::ControlRequest::ClearFault);
    assert_eq!(b.arm.mode(), proto::Mode::Ready);
    assert!(b.arm.faults().is_empty());
    assert_eq!(b.arm.q_rad(), Vector6::zeros());
}

#[test]
fn a_disabled_arm_refuses_twists_until_enabled_and_stop_empties_the_fifo() {
    let cfg = firmware::Config {
        start_enabled: false,
        ..test_config()
    };
    let mut b = Bench::new(cfg, CartesianArm);
    assert_eq!(b.arm.mode(), proto::Mode::Disabled);
    b.command_ms(
        [0.1, 0.0, 0.0, 0.0, 0.0, 0.0],
        proto::TwistFrame::Base,
        50,
        10,
    );
    assert_eq!(b.arm.counters().twists_dropped_not_ready, 5);
    assert_eq!(b.arm.q_rad(), Vector6::zeros());
    b.send_control(proto::ControlRequest::Enable);
    assert_eq!(b.arm.mode(), proto::Mode::Ready);
    b.command_ms(
        [0.1, 0.0, 0.0, 0.0, 0.0, 0.0],
        proto::TwistFrame::Base,
        50,
        5,
    );
    assert!(b.arm.q_rad()[0] > 0.0);
    assert!(b.arm.fifo_len() > 0);
    b.send_control(proto::ControlRequest::Stop);
    assert_eq!(b.arm.fifo_len(), 0);
    b.idle_ms(10);
    assert_eq!(b.arm.qdot_target_radps(), Vector6::zeros());
    assert_eq!(b.arm.mode(), proto::Mode::Ready);
    b.send_control(proto::ControlRequest::Disable);
    assert_eq!(b.last_status().mode, proto::Mode::Ready);
    b.idle_ms(10);
    assert_eq!(b.last_status().mode, proto::Mode::Disabled);
}

#[test]
fn status_reports_come_at_the_report_rate_as_coherent_snapshots() {
    let mut cfg = test_config();
    cfg.q0_rad = [0.1, -0.2, 0.3, 0.0, 0.0, 0.5];
    let mut b = Bench::new(cfg, CartesianArm);
    b.command_ms(
        [0.02, 0.0, 0.0, 0.0, 0.0, 0.1],
        proto::TwistFrame::Base,
        1000,
        10,
    );
    b.tick(); // t = 1000 ms
    // Reports at 0, 10, ..., 1000 ms: 101 reports of 7 frames.
    assert_eq!(b.rx.len(), 101 * 7);
    assert_eq!(b.arm.counters().status_reports, 101);
    let ids: Vec<u16> = proto::MessageKind::ALL
        .iter()
        .filter(|k| !k.is_command())
        .map(|k| k.id())
        .collect();
    for (n, report) in b.rx.chunks(7).enumerate() {
        let got: Vec<u16> = report.iter().map(|f| f.standard_id().unwrap()).collect();
        assert_eq!(got, ids);
        for f in report {
            let d = proto::Frame::decode(f).expect("status frames decode");
            assert_eq!(usize::from(d.counter.get()), n % 16);
        }
    }
    // The last report is the state at 1000 ms.
    let last = &b.rx[b.rx.len() - 7..];
    let q = b.arm.q_rad();
    let pose = b.arm.tool_pose_base();
    for f in last {
        match proto::Frame::decode(f).unwrap().message {
            proto::Message::JointPositions {
                group,
                position_rad,
            } => {
                for i in 0..3 {
                    let want = q[group.first_index() + i].rem_euclid(core::f64::consts::TAU);
                    assert!(approx(position_rad[i], want, 1e-4), "joint {i}");
                }
            }
            proto::Message::ToolPosition { position_m } => {
                assert!((position_m - pose.translation.vector).amax() <= 0.5e-4 + 1e-12);
            }
            proto::Message::ToolOrientation { rpy_rad } => {
                let r = firmware_sim::arm::proto::rotation_from_rpy(&rpy_rad);
                assert!(r.angle_to(&pose.rotation) < 2e-4);
            }
            _ => {}
        }
    }
}

#[test]
fn default_config_is_valid_and_round_trips_through_toml() {
    let cfg = firmware::Config::default();
    cfg.validate().unwrap();
    let text = toml::to_string(&cfg).unwrap();
    let back: firmware::Config = toml::from_str(&text).unwrap();
    assert_eq!(back, cfg);
    let partial: firmware::Config = toml::from_str("fifo_depth = 100").unwrap();
    assert_eq!(partial.fifo_depth, 100);
    assert_eq!(partial.dsp_period_s, 0.010);
    assert!(toml::from_str::<firmware::Config>("fifo_size = 100").is_err());
}

#[test]
fn invalid_config_values_are_rejected_naming_the_field() {
    type Mutator = fn(&mut firmware::Config);
    let cases: &[(&str, Mutator)] = &[
        ("q0_rad[0]", |c| c.q0_rad[0] = f64::NAN),
        ("q0_rad[1]", |c| c.q0_rad[1] = 0.1), // below joint 2's 50 deg
        ("q0_rad[2]", |c| c.q0_rad[2] = 6.0), // above joint 3's 325 deg
        ("dsp_period_s", |c| c.dsp_period_s = 0.0),
        ("dsp_period_s", |c| c.dsp_period_s = f64::NAN),
        ("velocity_time_constant_s", |c| {
            c.velocity_time_constant_s = 0.0
        }),
        ("velocity_time_constant_s", |c| {
            c.velocity_time_constant_s = 5.0
        }),
        ("joint_speed_limits_radps[0]", |c| {
            c.joint_speed_limits_radps[0] = 0.0
        }),
        ("joint_speed_limits_radps[2]", |c| {
            c.joint_speed_limits_radps[2] = 0.7 // > 36 deg/s
        }),
        ("joint_speed_limits_radps[5]", |c| {
            c.joint_speed_limits_radps[5] = 0.9 // > 48 deg/s
        }),
        ("joint2_limits_rad[1]", |c| c.joint2_limits_rad = [1.0, 1.0]),
        ("joint3_limits_rad[0]", |c| {
            c.joint3_limits_rad[0] = f64::NEG_INFINITY
        }),
        ("linear_speed_limit_mps", |c| c.linear_speed_limit_mps = 0.3),
        ("linear_speed_limit_mps", |c| c.linear_speed_limit_mps = 0.0),
        ("angular_speed_limit_radps", |c| {
            c.angular_speed_limit_radps = 1.2
        }),
        ("fifo_depth", |c| c.fifo_depth = 0),
        ("fifo_depth", |c| c.fifo_depth = 2001),
        ("watchdog_timeout_s", |c| c.watchdog_timeout_s = 0.005),
        ("watchdog_timeout_s", |c| {
            c.watchdog_timeout_s = f64::INFINITY
        }),
        ("status_rate_hz", |c| c.status_rate_hz = 0.5),
        ("status_rate_hz", |c| c.status_rate_hz = 5000.0),
        ("singular_sigma_threshold", |c| {
            c.singular_sigma_threshold = -0.1
        }),
        ("max_damping", |c| c.max_damping = 2.0),
    ];
    for (field, mutate) in cases {
        let mut cfg = firmware::Config::default();
        mutate(&mut cfg);
        match cfg.validate() {
            Err(firmware::ConfigError::OutOfBounds { field: f, .. }) => {
                assert_eq!(&f, field, "wrong field named")
            }
            other => panic!("{field}: expected an error, got {other:?}"),
        }
        assert!(firmware::Firmware::new(cfg, CartesianArm).is_err());
    }
}

#[derive(Debug, Clone)]
enum Op {
    Raw {
        id: u16,
        extended: bool,
        rtr: bool,
        len: usize,
        data: [u8; 8],
        fix_crc: bool,
    },
    Valid {
        kind: u8,
        counter: u8,
        values: [i16; 3],
        tool: bool,
        request: u8,
    },
    Tick(u64),
}

fn any_op() -> impl Strategy<Value = Op> {
    prop_oneof![
        4 => (
            prop_oneof![0x0F0u16..0x1A0, 0u16..0x800],
            prop::bool::weighted(0.05),
            prop::bool::weighted(0.05),
            prop_oneof![Just(8usize), 0usize..=8],
            any::<[u8; 8]>(),
            any::<bool>()
        )
            .prop_map(|(id, extended, rtr, len, data, fix_crc)| Op::Raw {
                id,
                extended,
                rtr,
                len,
                data,
                fix_crc
            }),
        4 => (0u8..3, 0u8..16, any::<[i16; 3]>(), any::<bool>(), 1u8..=4).prop_map(
            |(kind, counter, values, tool, request)| Op::Valid {
                kind,
                counter,
                values,
                tool,
                request
            }
        ),
        2 => (0u64..30).prop_map(Op::Tick),
    ]
}

/// The counters that classify frames, in a fixed order.
fn buckets(k: &firmware::Counters) -> [u64; 9] {
    [
        k.frames_accepted,
        k.rejected_bad_crc,
        k.rejected_repeated_counter,
        k.rejected_stale_counter,
        k.rejected_wrong_dlc,
        k.rejected_remote,
        k.rejected_invalid_value,
        k.rejected_unknown_id,
        k.ignored_foreign,
    ]
}

fn build(op: &Op) -> Option<CanFrame> {
    match *op {
        Op::Raw {
            id,
            extended,
            rtr,
            len,
            mut data,
            fix_crc,
        } => {
            if fix_crc {
                data[7] = proto::frame_crc(id, &data[..7]);
            }
            Some(match (extended, rtr) {
                (true, _) => CanFrame::extended(u32::from(id), &data[..len]).unwrap(),
                (false, true) => CanFrame::new_remote(
                    firmware_sim::util::frame::StandardId::new(id).unwrap(),
                    len,
                )
                .unwrap(),
                (false, false) => CanFrame::standard(id, &data[..len]).unwrap(),
            })
        }
        Op::Valid {
            kind,
            counter,
            values,
            tool,
            request,
        } => {
            let v = Vector3::new(
                f64::from(values[0].max(-32767)),
                f64::from(values[1].max(-32767)),
                f64::from(values[2].max(-32767)),
            );
            let message = match kind {
                0 => proto::Message::TwistLinear {
                    linear_mps: v * 1e-4,
                    frame: if tool {
                        proto::TwistFrame::Tool
                    } else {
                        proto::TwistFrame::Base
                    },
                },
                1 => proto::Message::TwistAngular {
                    angular_radps: v * 1e-3,
                },
                _ => proto::Message::Control(
                    proto::ControlRequest::from_raw(request).unwrap_or(proto::ControlRequest::Stop),
                ),
            };
            Some(
                proto::Frame::new(message, proto::AliveCounter::new(counter).unwrap())
                    .encode()
                    .unwrap(),
            )
        }
        Op::Tick(_) => None,
    }
}

/// Which bucket a frame must land in, from the codec alone; `None` for "accepted or refused
/// for its alive counter" (that depends on the history).
fn expected_bucket(f: &CanFrame) -> Option<usize> {
    let Some(id) = f.standard_id() else {
        return Some(8);
    };
    if !firmware_sim::arm::proto::is_arm_id(id) {
        return Some(8);
    }
    match proto::Frame::decode(f) {
        Err(proto::Error::BadCrc { .. }) => Some(1),
        Err(proto::Error::WrongDlc { .. }) => Some(4),
        Err(proto::Error::RemoteFrame { .. }) => Some(5),
        Err(proto::Error::UnknownId { .. }) => Some(7),
        Err(_) => Some(6),
        Ok(d) if !d.message.kind().is_command() => Some(7),
        Ok(_) => None,
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(96))]

    #[test]
    fn random_frame_sequences_never_panic_and_every_frame_is_counted_exactly_once(
        ops in prop::collection::vec(any_op(), 1..250)
    ) {
        let mut arm = firmware::Firmware::new(test_config(), CartesianArm).unwrap();
        let mut now_ms = 0u64;
        let mut frames = 0u64;
        for op in &ops {
            if let Op::Tick(dt) = op {
                now_ms += dt;
                arm.handle_tick(SimTime::from_millis(now_ms));
                while arm.poll_transmit().is_some() {}
                prop_assert!(arm.q_rad().iter().all(|x| x.is_finite()));
                continue;
            }
            let Some(f) = build(op) else { continue };
            let before = buckets(arm.counters());
            arm.handle_frame(SimTime::from_millis(now_ms), &f);
            frames += 1;
            let after = buckets(arm.counters());
            let diff: Vec<u64> = after.iter().zip(before.iter()).map(|(a, b)| a - b).collect();
            prop_assert_eq!(diff.iter().sum::<u64>(), 1, "frame {:?} counted {:?}", f, diff);
            let landed = diff.iter().position(|&d| d == 1).unwrap();
            match expected_bucket(&f) {
                Some(b) => prop_assert_eq!(landed, b, "frame {:?}", f),
                None => prop_assert!([0, 2, 3].contains(&landed), "frame {:?} in {}", f, landed),
            }
        }
        prop_assert_eq!(arm.counters().frames_total(), frames);
        arm.handle_tick(SimTime::from_millis(now_ms + 1000));
        prop_assert!(arm.qdot_radps().iter().all(|x| x.is_finite()));
    }
}
