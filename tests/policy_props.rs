//! Properties of the grasping policy and of the load-time gain check.

use hilbench::GraspPolicy;
use hilbench::PolicyOutput;
use hilbench::PolicyParams;
use hilbench::control::gains::AxisPlant;
use hilbench::control::gains::ContactLoop;
use hilbench::control::gains::GainCheck;
use hilbench::control::gains::GainError;
use hilbench::control::policy::PolicyAxis;
use hilbench::control::policy::PolicyFault;
use hilbench::firmware_sim::util::spatial::Twist;
use hilbench::firmware_sim::util::spatial::Wrench;
use nalgebra::Vector3;
use proptest::prelude::*;

const DT_S: f64 = 1e-3;
/// 2 s at 1 kHz: 80 linear and 100 rotational policy time constants (`M_d / B_d` = 25 ms and
/// 20 ms by default).
const SETTLE_TICKS: usize = 2000;

fn wrench(f: [f64; 3], t: [f64; 3]) -> Wrench {
    Wrench {
        force_n: Vector3::from(f),
        torque_nm: Vector3::from(t),
    }
}

fn arb_wrench(force: f64, torque: f64) -> impl Strategy<Value = Wrench> {
    (
        prop::array::uniform3(-force..force),
        prop::array::uniform3(-torque..torque),
    )
        .prop_map(|(f, t)| wrench(f, t))
}

/// Drives the policy into an arbitrary reachable state with a random input history.
fn scramble(policy: &mut GraspPolicy, history: &[Wrench]) {
    for w in history {
        policy.update(w, DT_S);
    }
}

fn run(policy: &mut GraspPolicy, w: &Wrench, ticks: usize) -> PolicyOutput {
    let mut out = PolicyOutput::default();
    for _ in 0..ticks {
        out = policy.update(w, DT_S);
    }
    out
}

/// Gated scenario: alpha = 1, F_s within the documented bound `F_s <= |F_dy| / 3`.
fn gated_params(f_dy_n: f64, f_s_fraction: f64, cutoff_hz: f64) -> PolicyParams {
    PolicyParams {
        f_dy_n,
        alpha: 1.0,
        f_s_n: f_s_fraction * f_dy_n.abs() / 3.0,
        filter_cutoff_hz: cutoff_hz,
        ..PolicyParams::default()
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    /// (1) Once the lateral force reaches 3 F_s, the gate keeps |v_y| below 1 % of the free-motion
    /// speed: after settling from an arbitrary state, and at every tick starting from rest.
    #[test]
    fn gate_holds_lateral_speed_below_one_percent_of_free_motion(
        drive in 1.0..10.0f64,
        drive_negative in any::<bool>(),
        f_s_fraction in 0.05..=1.0f64,
        cutoff_hz in prop_oneof![Just(0.0), 5.0..50.0f64],
        excess in prop_oneof![Just(0.0), 0.0..0.1f64, 0.0..1000.0f64],
        f_y_negative in any::<bool>(),
        rest in (prop::array::uniform2(-100.0..100.0f64), prop::array::uniform3(-5.0..5.0f64)),
        history in prop::collection::vec(arb_wrench(100.0, 5.0), 1..40),
    ) {
        let f_dy = if drive_negative { -drive } else { drive };
        let params = gated_params(f_dy, f_s_fraction, cutoff_hz);
        prop_assert!(params.gate_leak_fraction().expect("drive") < hilbench::control::policy::GATE_LEAK_TARGET);
        let free = params.free_motion_speed_mps().abs();
        let f_y_mag = 3.0 * params.f_s_n * (1.0 + excess);
        let f_y = if f_y_negative { -f_y_mag } else { f_y_mag };
        let input = wrench([rest.0[0], f_y, rest.0[1]], rest.1);

        let mut policy = GraspPolicy::new(params).expect("valid params");
        scramble(&mut policy, &history);
        let out = run(&mut policy, &input, SETTLE_TICKS);
        prop_assert!(out.twist_tool.linear_mps.y.abs() < 0.01 * free,
            "settled v_y = {} vs free {}", out.twist_tool.linear_mps.y, free);

        policy.reset();
        for tick in 0..SETTLE_TICKS {
            let out = policy.update(&input, DT_S);
            prop_assert!(out.twist_tool.linear_mps.y.abs() < 0.01 * free,
                "tick {tick} from rest: v_y = {} vs free {}", out.twist_tool.linear_mps.y, free);
        }
    }

    /// (2) With no lateral force and F_dy set, v_y converges to B_f F_dy / B_d whatever the gate.
    #[test]
    fn free_lateral_motion_converges_to_free_motion_speed(
        f_dy in prop_oneof![0.5..10.0f64, -10.0..-0.5f64],
        alpha in 0.0..=1.0f64,
        f_s in 0.01..10.0f64,
        f_x in -5.0..5.0f64,
        f_z in -10.0..0.0f64,
        // Small enough that the default torque gain (0.2 rad/s per 0.05 N m) stays below the
        // angular saturation, which would otherwise scale the command.
        torques in prop::array::uniform3(-0.05..0.05f64),
        history in prop::collection::vec(arb_wrench(100.0, 5.0), 1..40),
    ) {
        let params = PolicyParams { f_dy_n: f_dy, alpha, f_s_n: f_s, ..PolicyParams::default() };
        let free = params.free_motion_speed_mps();
        let mut policy = GraspPolicy::new(params).expect("valid params");
        scramble(&mut policy, &history);
        let out = run(&mut policy, &wrench([f_x, 0.0, f_z], torques), SETTLE_TICKS);
        prop_assert!(!out.saturated);
        prop_assert_eq!(out.gate, 1.0);
        let v_y = out.twist_tool.linear_mps.y;
        prop_assert!((v_y - free).abs() <= 1e-6 * free.abs(), "v_y {} vs free {}", v_y, free);
    }

    /// (3) In steady state omega_x, omega_y have the signs of the measured tau_x, tau_y, and v_z
    /// approaches while the contact force is below F_dz and retracts above it.
    #[test]
    fn steady_state_signs_follow_torque_and_normal_force_error(
        tau_mag in prop::array::uniform2(1e-3..2.0f64),
        tau_neg in prop::array::uniform2(any::<bool>()),
        contact_z in 0.0..40.0f64,
        lateral in prop::array::uniform2(-20.0..20.0f64),
        tau_z in -1.0..1.0f64,
        history in prop::collection::vec(arb_wrench(100.0, 5.0), 1..40),
    ) {
        let params = PolicyParams::default();
        let f_dz = params.f_dz_n;
        prop_assume!((contact_z - f_dz).abs() > 1e-3);
        let tau = [
            if tau_neg[0] { -tau_mag[0] } else { tau_mag[0] },
            if tau_neg[1] { -tau_mag[1] } else { tau_mag[1] },
        ];
        // Measured (environment on tool) force along z is minus the contact force.
        let input = wrench([lateral[0], lateral[1], -contact_z], [tau[0], tau[1], tau_z]);
        let mut policy = GraspPolicy::new(params).expect("defaults");
        scramble(&mut policy, &history);
        let out = run(&mut policy, &input, SETTLE_TICKS);
        let w = out.twist_tool.angular_radps;
        prop_assert_eq!(w.x.signum(), tau[0].signum(), "omega_x {} tau_x {}", w.x, tau[0]);
        prop_assert_eq!(w.y.signum(), tau[1].signum(), "omega_y {} tau_y {}", w.y, tau[1]);
        let v_z = out.twist_tool.linear_mps.z;
        if contact_z < f_dz {
            prop_assert!(v_z > 0.0, "v_z {} with contact {} < {}", v_z, contact_z, f_dz);
        } else {
            prop_assert!(v_z < 0.0, "v_z {} with contact {} > {}", v_z, contact_z, f_dz);
        }
    }

    /// (4) For any finite input, any step and any valid gains the output is finite and within
    /// saturation; a NaN or infinite component gives the flagged zero twist.
    #[test]
    fn output_is_finite_and_saturated_and_nan_gives_flagged_zero(
        gains in (
            prop::array::uniform3(1e-3..100.0f64),
            prop::array::uniform3(1e-2..1e4f64),
            prop::array::uniform3(0.0..100.0f64),
        ),
        f_dy in -50.0..50.0f64,
        alpha in 0.0..=1.0f64,
        f_s in 1e-3..100.0f64,
        cutoff_hz in prop_oneof![Just(0.0), 0.1..1000.0f64],
        inputs in prop::collection::vec(
            (prop::array::uniform6(prop_oneof![
                prop::num::f64::NORMAL | prop::num::f64::SUBNORMAL | prop::num::f64::ZERO,
                -100.0..100.0f64,
            ]), prop_oneof![1e-5..1e-2f64, 1e-2..10.0f64]),
            1..60),
        bad_index in 0..6usize,
        bad_value in prop_oneof![Just(f64::NAN), Just(f64::INFINITY), Just(f64::NEG_INFINITY)],
    ) {
        let params = PolicyParams {
            m_d_linear_kg: gains.0,
            b_d_linear_nspm: gains.1,
            b_f_linear: gains.2,
            f_dy_n: f_dy,
            alpha,
            f_s_n: f_s,
            filter_cutoff_hz: cutoff_hz,
            ..PolicyParams::default()
        };
        let (lin_max, ang_max) = (params.max_linear_mps, params.max_angular_radps);
        let mut policy = GraspPolicy::new(params).expect("valid params");
        for (v, dt) in &inputs {
            let w = wrench([v[0], v[1], v[2]], [v[3], v[4], v[5]]);
            let out = policy.update(&w, *dt);
            prop_assert_eq!(out.fault, None);
            prop_assert!(out.twist_tool.is_finite());
            prop_assert!(out.gate.is_finite() && out.error_y_n.is_finite() && out.error_z_n.is_finite());
            prop_assert!(out.wrench_filtered.is_finite());
            prop_assert!(out.twist_tool.linear_mps.norm() <= lin_max * (1.0 + 1e-12));
            prop_assert!(out.twist_tool.angular_radps.norm() <= ang_max * (1.0 + 1e-12));
        }
        let mut v = inputs[0].0;
        v[bad_index] = bad_value;
        let out = policy.update(&wrench([v[0], v[1], v[2]], [v[3], v[4], v[5]]), DT_S);
        prop_assert_eq!(out.fault, Some(PolicyFault::NonFiniteWrench));
        prop_assert_eq!(out.twist_tool, Twist::zero());
        prop_assert!(out.wrench_filtered.is_finite());
        prop_assert_eq!(policy.velocity_tool(), Twist::zero());
        // The state stays sane: the next good sample gives a finite, unflagged command.
        let out = policy.update(&wrench([0.0, 0.0, -1.0], [0.0; 3]), DT_S);
        prop_assert_eq!(out.fault, None);
        prop_assert!(out.twist_tool.is_finite());
    }
}

#[test]
fn default_and_lateral_drive_gains_pass_the_gain_check() {
    let check = GainCheck::default();
    check
        .check(&PolicyParams::default())
        .expect("defaults stable");
    check
        .check(&PolicyParams::default().with_lateral_drive(3.0))
        .expect("lateral preset stable");
}

#[test]
fn too_high_normal_gain_is_rejected_with_its_stable_bound() {
    let params = PolicyParams {
        b_f_linear: [0.02, 0.04, 0.5],
        ..PolicyParams::default()
    };
    let err = GainCheck::default().check(&params).expect_err("unstable");
    let GainError::Unstable {
        axis, field, bound, ..
    } = &err
    else {
        panic!("expected Unstable, got {err:?}");
    };
    assert_eq!(*axis, PolicyAxis::Z);
    assert_eq!(*field, "b_f_linear[2]");
    assert!(*bound > 0.02 && *bound < 0.5, "bound {bound}");
    let msg = err.to_string();
    for needle in [
        "B_f z = 0.5 is unstable",
        "K = 3000 N/m",
        "dt = 1 ms",
        "arm tau = 0.05 s",
        "stable for B_f z < 0.1",
        "b_f_linear[2]",
    ] {
        assert!(msg.contains(needle), "`{needle}` missing from: {msg}");
    }
}

#[test]
fn too_high_torque_gain_names_the_rotational_axis() {
    let params = PolicyParams {
        b_f_angular: [0.5, 50.0, 0.5],
        ..PolicyParams::default()
    };
    match GainCheck::default().check(&params) {
        Err(GainError::Unstable { axis, field, .. }) => {
            assert_eq!(axis, PolicyAxis::Ry);
            assert_eq!(field, "b_f_angular[1]");
        }
        other => panic!("expected Unstable ry, got {other:?}"),
    }
}

#[test]
fn stable_bound_is_tight() {
    let check = GainCheck::default();
    for axis in [PolicyAxis::Y, PolicyAxis::Z, PolicyAxis::Rx] {
        let base = PolicyParams::default();
        let bound = check
            .force_gain_bound(&base, axis)
            .expect("valid")
            .expect("has a loop");
        assert!(
            bound.is_finite() && bound > base.b_f(axis),
            "{axis}: {bound}"
        );
        let mut below = base.clone();
        below.set_b_f(axis, bound * (1.0 - 1e-6));
        let mut above = base.clone();
        above.set_b_f(axis, bound * (1.0 + 1e-6));
        assert!(
            check.check(&below).is_ok(),
            "{axis}: just below {bound} fails"
        );
        match check.check(&above) {
            Err(GainError::Unstable {
                axis: a, bound: b, ..
            }) => {
                assert_eq!(a, axis);
                assert!((b - bound).abs() < 1e-8 * bound);
            }
            other => panic!("{axis}: just above {bound} passed: {other:?}"),
        }
    }
}

/// Simulates the loop the gain check models, but with the real policy in it: the contact
/// `f = k p + c s` along `axis` (z: the normal spring at its equilibrium `F_dz / k`; y: a
/// tangential load at rest, `F_dy = 0`), the policy seeing each sample `measurement_delay_ticks`
/// late, the command sent every N ticks and reaching the arm `command_delay_ticks` later, latched
/// by the arm every DSP period, first-order arm lag. The arm latches at ticks `t` with
/// `(t + phase) % dsp == 0`. Returns the largest deviation of the force from equilibrium over the
/// last second, relative to the initial one.
fn simulate_loop(
    params: &PolicyParams,
    check: &GainCheck,
    axis: PolicyAxis,
    (k, c): (f64, f64),
    phase: usize,
    seconds: f64,
) -> f64 {
    let dt = check.controller_period_s;
    let n = check.command_every_ticks as usize;
    let dsp = (check.arm_dsp_period_s / dt).round() as usize;
    let tau = check.arm_tau_s;
    let b = (-dt / tau).exp();
    let mut policy = GraspPolicy::new(params.clone()).expect("valid params");
    let i = axis.index();
    // Equilibrium force and the initial offset: 0.1 mm (or 1 mm/s without stiffness).
    let f_eq = if axis == PolicyAxis::Z {
        params.f_dz_n
    } else {
        params.f_dy_n
    };
    let (mut p, mut s) = if k > 0.0 {
        (f_eq / k + 1e-4, 0.0)
    } else {
        (0.0, 1e-3)
    };
    let (mut cmd, mut u) = (0.0, 0.0);
    let f0 = k * p + c * s;
    let mut samples =
        std::collections::VecDeque::from(vec![f0; check.measurement_delay_ticks as usize]);
    let mut in_flight =
        std::collections::VecDeque::from(vec![0.0; check.command_delay_ticks as usize]);
    let ticks = (seconds / dt) as usize;
    let window = (1.0 / dt) as usize;
    let mut late_max: f64 = 0.0;
    for t in 0..ticks {
        let f = k * p + c * s;
        samples.push_back(f);
        let seen = samples.pop_front().expect("one sample");
        // The sensor reads the environment's force on the tool: minus the contact force.
        let mut force = [0.0; 3];
        force[i] = -seen;
        let out = policy.update(&wrench(force, [0.0; 3]), dt);
        if t % n == 0 {
            u = out.twist_tool.linear_mps[i];
        }
        in_flight.push_back(u);
        let at_arm = in_flight.pop_front().expect("one command");
        if (t + phase) % dsp == 0 {
            cmd = at_arm;
        }
        let lag = tau * (1.0 - b);
        p += lag * s + (dt - lag) * cmd;
        s = b * s + (1.0 - b) * cmd;
        if t + window >= ticks {
            late_max = late_max.max((f - f_eq).abs());
        }
    }
    late_max / (f0 - f_eq).abs()
}

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 { a } else { gcd(b, a % b) }
}

#[test]
fn gain_check_agrees_with_direct_simulation_of_the_loop() {
    let regularised = GainCheck {
        friction_force_n: 1.5,
        ..GainCheck::default()
    };
    let cases = [
        (GainCheck::default(), PolicyAxis::Z, ContactLoop::Normal),
        (
            GainCheck {
                command_every_ticks: 1,
                measurement_delay_ticks: 0,
                command_delay_ticks: 0,
                ..GainCheck::default()
            },
            PolicyAxis::Z,
            ContactLoop::Normal,
        ),
        (
            GainCheck {
                command_every_ticks: 4,
                arm_tau_s: 0.02,
                contact_stiffness_npm: 8000.0,
                measurement_delay_ticks: 3,
                ..GainCheck::default()
            },
            PolicyAxis::Z,
            ContactLoop::Normal,
        ),
        // The lateral loads: the stuck bristles and the regularised slope (no stiffness).
        (GainCheck::default(), PolicyAxis::Y, ContactLoop::Tangential),
        (regularised, PolicyAxis::Y, ContactLoop::FrictionSlope),
    ];
    for (check, axis, contact) in cases {
        let plant: AxisPlant = check
            .plants(axis)
            .find(|p| p.contact == contact)
            .expect("that load");
        let base = PolicyParams {
            max_linear_mps: 0.2,
            ..PolicyParams::default()
        };
        let bound = check
            .plant_force_gain_bound(&base, axis, &plant)
            .expect("valid")
            .expect("loop");
        let mut stable = base.clone();
        stable.set_b_f(axis, 0.8 * bound);
        let mut unstable = base.clone();
        unstable.set_b_f(axis, 1.25 * bound);
        let radius = |p: &PolicyParams| check.plant_radius(p, axis, &plant).unwrap().unwrap();
        assert!(radius(&stable) < 1.0 && radius(&unstable) > 1.0);
        // The check takes the worst relative phase of the command and DSP schedules, which
        // matters modulo their gcd: every phase must converge below the bound, some must diverge
        // above it.
        let dsp = (check.arm_dsp_period_s / check.controller_period_s).round() as usize;
        let phases = gcd(check.command_every_ticks as usize, dsp);
        let k_c = (plant.stiffness, plant.damping);
        let mut worst_growth: f64 = 0.0;
        for phase in 0..phases {
            let decayed = simulate_loop(&stable, &check, axis, k_c, phase, 20.0);
            assert!(
                decayed < 0.01,
                "{plant:?} {check:?} phase {phase}: 0.8 x bound left {decayed}"
            );
            worst_growth =
                worst_growth.max(simulate_loop(&unstable, &check, axis, k_c, phase, 20.0));
        }
        assert!(
            worst_growth > 10.0,
            "{plant:?} {check:?}: 1.25 x bound only reached {worst_growth} x"
        );
    }
}

#[test]
fn stability_boundaries_of_the_lateral_contact_loads_agree_with_direct_simulation() {
    // The contact parameter's bound, checked the same way: the largest stable tangential
    // stiffness and the smallest stable regularisation speed, at the default gains.
    let p = PolicyParams {
        max_linear_mps: 0.2,
        ..PolicyParams::default()
    };
    let check = GainCheck::default();
    let k_max = check
        .tangential_stiffness_bound(&p)
        .expect("valid")
        .expect("bound");
    assert!(k_max > 2400.0 * 2.0, "default sigma0 has a margin: {k_max}");
    let c = check.tangential_damping_nspm;
    let worst = |k_c, seconds| {
        (0..10)
            .map(|phase| simulate_loop(&p, &check, PolicyAxis::Y, k_c, phase, seconds))
            .fold(0.0, f64::max)
    };
    assert!(worst((0.8 * k_max, c), 20.0) < 0.01);
    assert!(worst((1.25 * k_max, c), 20.0) > 10.0);
    let regularised = GainCheck {
        friction_force_n: 1.5,
        ..GainCheck::default()
    };
    let v_min = regularised
        .friction_regularisation_bound(&p)
        .expect("valid")
        .expect("bound");
    // The old bottle's 1 mm/s is below it: unstable; its tenfold is well above.
    assert!(v_min > 1e-3 && v_min < 1.2e-3, "{v_min}");
    let worst = |c, seconds| {
        (0..10)
            .map(|phase| simulate_loop(&p, &regularised, PolicyAxis::Y, (0.0, c), phase, seconds))
            .fold(0.0, f64::max)
    };
    // v_reg 1.25 x above the bound: 0.8 x the largest stable slope; 1.25 x below: 1.25 x.
    assert!(worst(1.5 / (1.25 * v_min), 20.0) < 0.01);
    assert!(worst(1.5 / (v_min / 1.25), 20.0) > 10.0);
}
