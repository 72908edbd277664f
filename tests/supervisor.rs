//! The safety supervisor: every fault cause triggers, latches and forces zero; nominal data
//! never faults; any non-finite input gives a zero command.

use firmware_sim::util::spatial::Twist;
use firmware_sim::util::spatial::Wrench;
use firmware_sim::util::time::SimTime;
use hilbench::FaultCause;
use hilbench::Supervisor;
use hilbench::SupervisorConfig;
use hilbench::control::supervisor::ArmInput;
use hilbench::control::supervisor::FtInput;
use hilbench::control::supervisor::SupervisorError;
use hilbench::control::supervisor::Verdict;
use hilbench::control::supervisor::ZeroReason;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3, Vector6};
use proptest::prelude::*;

fn ms(t: u64) -> SimTime {
    SimTime::from_millis(t)
}

/// Inputs of one tick.
#[derive(Debug, Clone, Copy)]
struct Inputs {
    ft: Option<FtInput>,
    arm: ArmInput,
    command: Twist,
}

/// Healthy data at `now`: a 1 ms old sample pressing with 5 N, a 5 ms old arm report.
fn nominal(now: SimTime) -> Inputs {
    Inputs {
        ft: Some(FtInput {
            wrench: Wrench {
                force_n: Vector3::new(0.3, -0.2, -5.0),
                torque_nm: Vector3::new(0.01, 0.02, 0.0),
            },
            rx_time: SimTime::from_nanos(now.as_nanos().saturating_sub(1_000_000)),
            status_error: false,
        }),
        arm: ArmInput {
            rx_time: Some(SimTime::from_nanos(
                now.as_nanos().saturating_sub(5_000_000),
            )),
            fault: false,
            joint_limit: false,
            q_rad: Vector6::from(firmware_sim::arm::chain::MICO_READY_Q),
            qdot_radps: Vector6::repeat(0.01),
            tool_pose_base: Isometry3::from_parts(
                Translation3::new(0.0, -0.4, 0.25),
                UnitQuaternion::from_euler_angles(core::f64::consts::PI, 0.0, 0.0),
            ),
        },
        command: Twist {
            linear_mps: Vector3::new(0.0, 0.0, 0.01),
            angular_radps: Vector3::new(0.0, 0.05, 0.0),
        },
    }
}

fn check(s: &mut Supervisor, now: SimTime, i: &Inputs) -> Verdict {
    s.check(now, i.ft.as_ref(), &i.arm, &i.command)
}

fn armed(cfg: SupervisorConfig) -> Supervisor {
    let mut s = Supervisor::new(cfg).expect("valid config");
    s.arm(ms(0));
    s
}

fn with_speed_limits() -> SupervisorConfig {
    SupervisorConfig {
        max_tool_speed_mps: Some(0.1),
        max_tool_angular_speed_radps: Some(0.5),
        ..SupervisorConfig::default()
    }
}

#[test]
fn nominal_data_never_faults_and_passes_the_command_unchanged() {
    let mut s = armed(with_speed_limits());
    for t in 1..5000u64 {
        let mut i = nominal(ms(t));
        // Vary the data inside its limits: sample ages up to the timeouts, forces up to the
        // limits.
        let ft = i.ft.as_mut().unwrap();
        ft.rx_time = ms(t.saturating_sub(t % 21));
        ft.wrench.force_n.z = -149.0 * ((t % 100) as f64 / 100.0);
        ft.wrench.torque_nm.x = 14.9 * ((t % 37) as f64 / 37.0);
        i.arm.rx_time = Some(ms(t.saturating_sub(t % 51)));
        i.command.linear_mps.z = 0.1 * ((t % 10) as f64 / 10.0);
        let v = check(&mut s, ms(t), &i);
        assert_eq!(v, Verdict::Pass(i.command), "tick {t}");
        assert_eq!(v.twist(), i.command);
    }
    assert!(s.fault().is_none());
}

type Mutation = fn(&mut Inputs);

#[test]
fn every_fault_cause_triggers_latches_forces_zero_and_clears_only_on_request() {
    let table: [(FaultCause, Mutation); 13] = [
        (FaultCause::CommandNonFinite, |i| {
            i.command.linear_mps.y = f64::NAN
        }),
        (FaultCause::CommandNonFinite, |i| {
            i.command.angular_radps.z = f64::NEG_INFINITY
        }),
        (FaultCause::FtNonFinite, |i| {
            i.ft.as_mut().unwrap().wrench.torque_nm.y = f64::NAN
        }),
        (FaultCause::ArmNonFinite, |i| {
            i.arm.qdot_radps[4] = f64::INFINITY
        }),
        (FaultCause::ArmNonFinite, |i| {
            i.arm.tool_pose_base.rotation =
                UnitQuaternion::new_unchecked(Quaternion::new(f64::NAN, 0.0, 0.0, 0.0))
        }),
        (FaultCause::FtStatusError, |i| {
            i.ft.as_mut().unwrap().status_error = true
        }),
        (FaultCause::FtStale, |i| i.ft = None),
        (FaultCause::FtStale, |i| {
            i.ft.as_mut().unwrap().rx_time = ms(979)
        }),
        (FaultCause::FtForceOverload, |i| {
            i.ft.as_mut().unwrap().wrench.force_n = Vector3::new(100.0, 100.0, -60.0)
        }),
        (FaultCause::FtTorqueOverload, |i| {
            i.ft.as_mut().unwrap().wrench.torque_nm = Vector3::new(-12.0, 10.0, 0.0)
        }),
        (FaultCause::ArmFault, |i| i.arm.fault = true),
        (FaultCause::ArmLost, |i| i.arm.rx_time = Some(ms(949))),
        (FaultCause::ArmLost, |i| i.arm.rx_time = None),
    ];
    let speed: [(FaultCause, Mutation); 2] = [
        (FaultCause::CommandOverspeed, |i| {
            i.command.linear_mps = Vector3::new(0.08, 0.0, -0.08)
        }),
        (FaultCause::CommandAngularOverspeed, |i| {
            i.command.angular_radps.x = 0.6
        }),
    ];
    for (cause, mutate) in table.into_iter().chain(speed) {
        let mut s = armed(with_speed_limits());
        let mut bad = nominal(ms(1000));
        mutate(&mut bad);
        assert!(matches!(
            check(&mut s, ms(999), &nominal(ms(999))),
            Verdict::Pass(_)
        ));
        let v = check(&mut s, ms(1000), &bad);
        let fault = v
            .fault()
            .unwrap_or_else(|| panic!("{cause:?} did not fault: {v:?}"));
        assert_eq!(fault.cause, cause);
        assert_eq!(fault.at, ms(1000));
        assert!(v.is_zero());
        assert_eq!(v.twist(), Twist::zero());
        // Latched: nominal data again, still zero with the first cause.
        for t in 1001..1100 {
            let v = check(&mut s, ms(t), &nominal(ms(t)));
            assert_eq!(
                v,
                Verdict::Zero(ZeroReason::Fault(fault)),
                "{cause:?} at {t}"
            );
        }
        assert_eq!(s.fault(), Some(fault));
        s.clear();
        assert!(matches!(
            check(&mut s, ms(1100), &nominal(ms(1100))),
            Verdict::Pass(_)
        ));
        // A cause that persists faults again right after a clear.
        s.clear();
        let mut bad = nominal(ms(1101));
        mutate(&mut bad);
        assert_eq!(
            check(&mut s, ms(1101), &bad).fault().map(|f| f.cause),
            Some(cause)
        );
    }
}

#[test]
fn timeouts_are_inclusive_at_the_limit_and_fault_just_past_it() {
    let mut s = armed(SupervisorConfig::default());
    let mut i = nominal(ms(100));
    i.ft.as_mut().unwrap().rx_time = ms(80);
    i.arm.rx_time = Some(ms(50));
    assert!(matches!(check(&mut s, ms(100), &i), Verdict::Pass(_)));
    let late = SimTime::from_nanos(100_000_001);
    assert_eq!(
        check(&mut s, late, &i).fault().map(|f| f.cause),
        Some(FaultCause::FtStale)
    );
}

#[test]
fn the_first_failing_check_names_the_fault_when_several_fail() {
    let mut s = armed(SupervisorConfig::default());
    let mut i = nominal(ms(100));
    i.arm.fault = true;
    i.ft.as_mut().unwrap().wrench.force_n.z = -500.0;
    i.ft.as_mut().unwrap().status_error = true;
    assert_eq!(
        s.diagnose(ms(100), i.ft.as_ref(), &i.arm, &i.command),
        Some(FaultCause::FtStatusError)
    );
    i.command.linear_mps.x = f64::NAN;
    let v = check(&mut s, ms(100), &i);
    assert_eq!(
        v.fault().map(|f| f.cause),
        Some(FaultCause::CommandNonFinite)
    );
}

#[test]
fn before_arming_missing_data_is_tolerated_but_the_command_is_zero() {
    let mut s = Supervisor::new(SupervisorConfig::default()).unwrap();
    assert!(!s.is_armed());
    let mut i = nominal(ms(500));
    i.ft = None;
    i.arm.rx_time = None;
    for t in 0..500 {
        assert_eq!(
            check(&mut s, ms(t), &i),
            Verdict::Zero(ZeroReason::NotArmed)
        );
    }
    assert!(s.fault().is_none());
    // Data arrives, the controller arms: the command passes.
    s.arm(ms(500));
    assert_eq!(s.armed_at(), Some(ms(500)));
    let i = nominal(ms(501));
    assert_eq!(check(&mut s, ms(501), &i), Verdict::Pass(i.command));
    // Once armed, missing data faults at once.
    let mut gone = nominal(ms(502));
    gone.ft = None;
    assert_eq!(
        check(&mut s, ms(502), &gone).fault().map(|f| f.cause),
        Some(FaultCause::FtStale)
    );
}

#[test]
fn before_arming_present_bad_data_still_faults() {
    for mutate in [
        (|i: &mut Inputs| i.command.linear_mps.x = f64::NAN) as Mutation,
        |i| i.ft.as_mut().unwrap().wrench.force_n.x = 400.0,
        |i| i.arm.fault = true,
    ] {
        let mut s = Supervisor::new(SupervisorConfig::default()).unwrap();
        let mut i = nominal(ms(10));
        mutate(&mut i);
        assert!(check(&mut s, ms(10), &i).fault().is_some());
        s.arm(ms(20));
        assert!(
            check(&mut s, ms(20), &nominal(ms(20))).fault().is_some(),
            "still latched"
        );
    }
}

#[test]
fn fault_codes_are_stable_unique_and_named() {
    let codes: Vec<u32> = FaultCause::ALL.iter().map(|c| c.code()).collect();
    assert_eq!(codes, (1..=15).collect::<Vec<_>>());
    for c in FaultCause::ALL {
        assert_eq!(FaultCause::from_code(c.code()), Some(c));
        assert!(!c.name().is_empty());
        assert!(c.to_string().contains(&c.code().to_string()));
    }
    assert_eq!(FaultCause::from_code(0), None);
    assert_eq!(FaultCause::FtStale.code(), 5);
    assert_eq!(FaultCause::ArmLost.code(), 9);
    assert_eq!(FaultCause::BusFault.code(), 12);
    let mut names: Vec<_> = FaultCause::ALL.iter().map(|c| c.name()).collect();
    names.sort();
    names.dedup();
    assert_eq!(names.len(), FaultCause::ALL.len());
}

#[test]
fn invalid_configs_are_refused_naming_the_field() {
    let d = SupervisorConfig::default();
    let cases: [(SupervisorConfig, &str); 10] = [
        (
            SupervisorConfig {
                ft_timeout_s: 0.0005,
                ..d.clone()
            },
            "ft_timeout_s",
        ),
        (
            SupervisorConfig {
                ft_timeout_s: f64::NAN,
                ..d.clone()
            },
            "ft_timeout_s",
        ),
        (
            SupervisorConfig {
                force_limit_n: 0.0,
                ..d.clone()
            },
            "force_limit_n",
        ),
        (
            SupervisorConfig {
                force_limit_n: f64::INFINITY,
                ..d.clone()
            },
            "force_limit_n",
        ),
        (
            SupervisorConfig {
                torque_limit_nm: -1.0,
                ..d.clone()
            },
            "torque_limit_nm",
        ),
        (
            SupervisorConfig {
                arm_timeout_s: 0.001,
                ..d.clone()
            },
            "arm_timeout_s",
        ),
        (
            SupervisorConfig {
                arm_timeout_s: 11.0,
                ..d.clone()
            },
            "arm_timeout_s",
        ),
        (
            SupervisorConfig {
                max_tool_speed_mps: Some(0.0),
                ..d.clone()
            },
            "max_tool_speed_mps",
        ),
        (
            SupervisorConfig {
                max_tool_speed_mps: Some(f64::NAN),
                ..d.clone()
            },
            "max_tool_speed_mps",
        ),
        (
            SupervisorConfig {
                max_tool_angular_speed_radps: Some(40.0),
                ..d.clone()
            },
            "max_tool_angular_speed_radps",
        ),
    ];
    for (cfg, field) in cases {
        let err = cfg.validate().expect_err(field);
        let SupervisorError::OutOfBounds { field: f, .. } = &err else {
            panic!("unexpected {err:?}")
        };
        assert_eq!(*f, field);
        assert!(err.to_string().contains(field));
        assert!(Supervisor::new(cfg).is_err());
    }
    assert!(d.validate().is_ok());
    assert!(with_speed_limits().validate().is_ok());
}

#[test]
fn config_reads_from_toml_with_defaults_and_refuses_unknown_fields() {
    let cfg: SupervisorConfig =
        toml::from_str("force_limit_n = 80.0\nmax_tool_speed_mps = 0.1\n").unwrap();
    assert_eq!(cfg.force_limit_n, 80.0);
    assert_eq!(cfg.max_tool_speed_mps, Some(0.1));
    assert_eq!(cfg.ft_timeout_s, 0.020);
    assert_eq!(
        toml::from_str::<SupervisorConfig>("").unwrap(),
        SupervisorConfig::default()
    );
    assert!(toml::from_str::<SupervisorConfig>("force_limit = 80.0").is_err());
}

fn value() -> impl Strategy<Value = f64> {
    prop_oneof![
        8 => -1.0f64..1.0,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn the_command_is_zero_whenever_any_input_is_not_finite(
        cmd in prop::array::uniform6(value()),
        wrench in prop::array::uniform6(value()),
        q in prop::array::uniform6(value()),
        qd in prop::array::uniform6(value()),
        pos in prop::array::uniform3(value()),
        quat in prop::array::uniform4(value()),
        has_ft in any::<bool>(),
        is_armed in any::<bool>(),
    ) {
        let now = ms(1000);
        let mut i = nominal(now);
        i.command = Twist::from_vector(&Vector6::from(cmd));
        if let Some(ft) = i.ft.as_mut() {
            ft.wrench = Wrench::from_vector(&Vector6::from(wrench).scale(10.0));
        }
        if !has_ft {
            i.ft = None;
        }
        i.arm.q_rad = Vector6::from(q);
        i.arm.qdot_radps = Vector6::from(qd);
        i.arm.tool_pose_base.translation = Translation3::new(pos[0], pos[1], pos[2]);
        if quat.iter().all(|x| x.is_finite()) {
            let qn = Quaternion::new(quat[0], quat[1], quat[2], quat[3]);
            if qn.norm() > 1e-3 {
                i.arm.tool_pose_base.rotation = UnitQuaternion::from_quaternion(qn);
            }
        } else {
            i.arm.tool_pose_base.rotation =
                UnitQuaternion::new_unchecked(Quaternion::new(quat[0], quat[1], quat[2], quat[3]));
        }
        let mut finite: Vec<f64> = cmd.iter().chain(&q).chain(&qd).chain(&pos).chain(&quat).copied().collect();
        if has_ft {
            finite.extend(wrench);
        }
        let any_non_finite = finite.iter().any(|x| !x.is_finite());
        let mut s = Supervisor::new(SupervisorConfig::default()).unwrap();
        if is_armed {
            s.arm(ms(0));
        }
        let v = check(&mut s, now, &i);
        prop_assert!(v.twist().is_finite());
        prop_assert!(v.twist() == Twist::zero() || v.twist() == i.command);
        if any_non_finite {
            prop_assert_eq!(v.twist(), Twist::zero());
            let cause = v.fault().map(|f| f.cause);
            prop_assert!(matches!(
                cause,
                Some(FaultCause::CommandNonFinite | FaultCause::FtNonFinite | FaultCause::ArmNonFinite)
            ), "{:?}", cause);
        }
    }
}
