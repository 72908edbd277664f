//! Property tests of the whole closed loop (rig + controller on the virtual bus):
//!
//! 1. the misalignment torque converges: for random start tilts, surfaces, sizes, poses,
//!    sensor noise and gains inside the documented stable region, |tau_x| and |tau_y| fall
//!    below a tolerance within a bounded time and stay there, the misalignment ends below
//!    1 deg and F_z settles within 10 % of F_dz; over the hold window F_y and F_z show no
//!    sustained oscillation and |tau| and the misalignment stay low the whole time (the
//!    oracle's `settled_force_pp_n`, `stays_low`, `stays_aligned`). The same holds in the
//!    paper's contact mode (eq. 19-21), with at most 0.4x the default sensor noise and drift
//!    (see that property for why);
//! 2. motion is gated: on random inclines (12-20 deg, friction 0-0.08) with a lateral drive
//!    F_dy of 1.5-2 N and the `slide` scenario's gate scale F_s = F_dy / 3, the gate closes
//!    and the tool's travel along y while it is closed stays below 1 mm; it toggles at most 6
//!    times; once the tool is aligned the gate reopens (open above 0.3 through the hold
//!    window) and the tool slides at least 2 mm further wherever the sliding friction leaves
//!    the gate at 0.45 or more (`1 - tanh(mu F_dz / F_s)`), and it stays below 0.3 where the
//!    friction leaves it at 0.2 or less (friction 0.08 at F_dy = 1.5 N). Above 2 N the gate
//!    need not close on a 12 deg incline: the lateral force, about F_dz sin(12 deg) = 1.04 N,
//!    stays below the 1.47 F_s at which the gate passes 0.1 (at 3 N it never closed, found by
//!    the corner sweep);
//! 3. determinism: a random scenario run twice gives byte-identical recordings.
//!
//! Every case is a real scenario, run by the same code as `hilbench run`. When a case fails,
//! proptest shrinks it and the failure message holds the scenario as TOML and the command that
//! reproduces it: `hilbench run <file>` (the file is written under `target/proptest-scenarios`).
//!
//! Case counts: small by default so `cargo test` stays within minutes on 2 cores; set
//! `PROPTEST_CASES` to raise them.
//!
//! The envelope (what "random" covers) and why:
//! - start: 0.10 m closer to the base and 0.05 m lower than the ready pose, where the Mico's
//!   Jacobian is well conditioned; tilt about tool x in [-15, 30] deg and about tool y in
//!   [-30, 30] deg. Tilts below -15 deg about x fold the 60-degree wrist toward its
//!   singularity or leave the joint 2/3 limits: the arm cannot hold that start pose, and at
//!   -25 deg the loader refuses it (`at_the_edge_a_start_tilt_past_minus_15_deg_is_refused_at_load`).
//! - surfaces: plane; sphere of radius 0.07-0.3 m; cylinder lying on its side, radius
//!   0.05-0.15 m, any yaw (curved one way only, so the plate rests along a line); superquadric with half extents 0.08-0.2 m (x, y), 0.03-0.1 m (z)
//!   and exponents 0.1-1 (boxes with rounded edges to ellipsoids), placed under the tool with
//!   10-30 mm of clearance below the lowest point of the plate's rim. So every top's radius of
//!   curvature (about min(a, b)^2 / c for a superquadric) stays above 1.8 times the 35 mm plate
//!   radius (`at_the_edge_a_top_below_two_plate_radii_lets_the_plate_roll_off` pins what happens
//!   below: with the bristle friction a 0.05 m sphere converges, a 0.04 m one lets a plate
//!   tilted 30 deg roll off): on tighter caps (a superquadric with a
//!   26 mm top radius was found by this test) the plate's quadrature points straddle the cap and
//!   the loop settles a few degrees off the local normal with a near-zero torque, a limit of
//!   the 17-point contact model documented in firmware-sim. The same holds for spheres: one
//!   of 0.05 m, tilted 30 deg about both axes at the start, settled 5 deg off with F_z at
//!   0.9 N (found by this test, with the earlier regularised friction), so spheres start at two
//!   plate radii. Superquadrics narrower than 0.08 m
//!   (half extent) are left out for the same reason: with a 0.05 m half width the plate rests
//!   across the rounded edge and settles 1.2 deg off with 0.0005 N m of torque (found by
//!   this test).
//! - sensor noise and drift 0-1x the defaults; force gains B_f 0.75-1.0x the defaults. With
//!   2x the default drift a slow torque bias of about 0.004 N m holds the plate
//!   tau / (F_dz R), 0.5-0.9 deg, off the normal of a 5-8 cm radius: the 1 deg alignment
//!   criterion then flickers for tens of seconds (found at the envelope's corners; pinned by
//!   `at_the_edge_twice_the_drift_holds_the_plate_tenths_of_a_degree_off`).
//! - bounds: first contact within 3.5 s (the widest gap at the largest tilt takes 3.0 s),
//!   aligned (below 1 deg, and staying) within 18 s, over a 22 s run. The slowest corner, a
//!   0.07 m sphere at 30/30 deg tilt and the lowest gain, aligns at about 14.3 s:
//!   the restoring moment of a curved top is F_dz R per radian, so small radii turn slowly.
//!   [`the_envelope_corners_meet_property_1`] runs every corner on every `cargo test`.

use std::path::PathBuf;

use hilbench::Acceptance;
use hilbench::RunOptions;
use hilbench::Scenario;
use hilbench::run;
use proptest::prelude::*;
use proptest::test_runner::{Config, TestCaseError};

use hilbench::session::explore::{
    self, FROZEN_CHECK_MIN_NOISE, Perturbation, SurfaceDraw as Surf, top_limited_c,
};

fn cases(default: u32) -> Config {
    let n = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default);
    Config {
        cases: n,
        max_shrink_iters: 64,
        ..Config::default()
    }
}

fn surf() -> impl Strategy<Value = Surf> {
    prop_oneof![
        Just(Surf::Plane),
        (0.07..0.3f64).prop_map(|radius_m| Surf::Sphere { radius_m }),
        (0.05..0.15f64, -3.1..3.1f64)
            .prop_map(|(radius_m, yaw_rad)| Surf::Cylinder { radius_m, yaw_rad }),
        (
            0.08..0.2f64,
            0.08..0.2f64,
            0.03..0.1f64,
            0.1..1.0f64,
            0.1..1.0f64,
            -3.1..3.1f64
        )
            .prop_map(|(a, b, c, e1, e2, yaw_rad)| Surf::Superquadric {
                a,
                b,
                c: c.min(top_limited_c(a, b)),
                e1,
                e2,
                yaw_rad
            }),
    ]
}

/// The grasping scenario of a case, with its acceptance criteria.
fn grasp_scenario(
    tilt: [f64; 2],
    s: &Surf,
    gap_m: f64,
    noise: f64,
    gain: f64,
    seed: u64,
) -> Scenario {
    let mut sc = Scenario::resolve("bottle").unwrap().scenario;
    sc.name = "prop-grasp".into();
    sc.description = "closed-loop property case".into();
    sc.seed = seed;
    sc.duration_s = 22.0;
    sc.start.tilt_deg = tilt;
    sc.start.offset_m = [0.0, 0.10, -0.05];
    let p = Perturbation {
        tilt_deg: None,
        surface: Some((s.clone(), gap_m)),
        noise: Some(noise),
        gain: Some(gain),
        sensor: None,
    };
    let mut sc = explore::grasp(&sc, &p).expect("start pose inside the envelope");
    sc.acceptance = Acceptance {
        contact_within_s: Some(3.5),
        aligned_within_s: Some(18.0),
        aligned_below_deg: 1.0,
        final_torque_below_nm: Some(0.01),
        final_fz_error_below: Some(0.10),
        ..Acceptance::default()
    };
    sc
}

/// The gated-slide scenario of a property-2 case, with its acceptance criteria.
fn slide_scenario(incline_deg: f64, friction: f64, f_dy: f64, seed: u64) -> Scenario {
    let mut sc = Scenario::resolve("slide").unwrap().scenario;
    sc.name = "prop-slide".into();
    sc.seed = seed;
    sc.surface.pose.rpy_rad = [-incline_deg.to_radians(), 0.0, 0.0];
    sc.contact.friction_coefficient = friction;
    sc.policy.f_dy_n = f_dy;
    sc.policy.f_s_n = f_dy / 3.0;
    sc.acceptance = Acceptance {
        contact_within_s: Some(2.0),
        max_y_travel_while_gated_m: Some(0.001),
        max_vy_while_gated_mps: Some(0.01 * sc.policy.free_motion_speed_mps().abs() + 0.003),
        ..Acceptance::default()
    };
    // Once aligned the gate reopens and the tool slides on, where the sliding friction leaves
    // the gate room to open; where it does not, the gate stays nearly shut by design.
    let open = sliding_gate(&sc) >= GATE_REOPENS_ABOVE;
    sc.acceptance.gate_reopens = open;
    sc.acceptance.min_y_travel_after_reopen_m = open.then_some(0.002);
    sc
}

/// The gate once aligned and sliding: `1 - alpha tanh(mu F_dz / F_s)`, the sliding friction
/// `mu F_dz` being the lateral force the gate then reads.
fn sliding_gate(sc: &Scenario) -> f64 {
    let p = &sc.policy;
    1.0 - p.alpha * (sc.contact.friction_coefficient * p.f_dz_n / p.f_s_n).tanh()
}

/// Property 2 asks the gate to reopen (to above 0.3 through the hold window) when the sliding
/// gate is at least this.
const GATE_REOPENS_ABOVE: f64 = 0.45;
/// ... and to stay nearly shut (below 0.3 in the hold window) when the sliding gate is at most
/// this (friction 0.08 with F_dy = 1.5 N: 0.14). Between the two the gate settles close to the
/// 0.3 threshold and neither is asserted.
const GATE_STAYS_SHUT_BELOW: f64 = 0.2;

/// Runs `sc` exactly as `hilbench run FILE` would (through its TOML) and turns a failed
/// verdict into a test failure that carries the reproduction.
fn run_case(sc: &Scenario) -> Result<hilbench::RunReport, TestCaseError> {
    let text = sc.to_toml();
    let loaded = Scenario::from_toml_str(&text, "proptest case")
        .map_err(|e| TestCaseError::fail(format!("{e}\n{text}")))?;
    let report = run(&loaded, &RunOptions::default())
        .map_err(|e| TestCaseError::fail(format!("{e}\n{text}")))?;
    if !report.summary.passed {
        let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("proptest-scenarios");
        std::fs::create_dir_all(&dir).ok();
        let file = dir.join(format!("{}-{:016x}.toml", sc.name, fxhash(&text)));
        std::fs::write(&file, &text).ok();
        let failed: Vec<_> = report.summary.criteria.iter().filter(|c| !c.pass).collect();
        return Err(TestCaseError::fail(format!(
            "criteria failed: {failed:?}\nreproduce with: cargo run --release -- run {}\n--- scenario ---\n{text}",
            file.display()
        )));
    }
    Ok(report)
}

fn fxhash(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3)
    })
}

proptest! {
    #![proptest_config(cases(12))]

    /// Property 1: the misalignment torque converges and the contact force settles.
    #[test]
    fn misalignment_torque_converges_and_contact_force_settles(
        tilt_x in -15.0..30.0f64,
        tilt_y in -30.0..30.0f64,
        s in surf(),
        gap_mm in 10.0..30.0f64,
        noise in 0.0..1.0f64,
        gain in 0.75..1.0f64,
        seed in 1..1000u64,
    ) {
        let sc = grasp_scenario([tilt_x, tilt_y], &s, gap_mm * 1e-3, noise, gain, seed);
        let r = run_case(&sc)?;
        // The oracle judged the hold window: F_y and F_z settled, |tau| and the misalignment
        // stayed low the whole time, not only at the end.
        for name in ["settled_force_pp_n", "stays_low", "stays_aligned"] {
            prop_assert!(
                r.summary.criteria.iter().any(|c| c.name == name && c.pass),
                "{name} not judged or failed: {:?}", r.summary.criteria
            );
        }
        prop_assert!(r.summary.final_misalignment_deg.unwrap() < 1.0);
    }

    /// Property 1 in the paper's contact mode (eq. 19-21): the same surfaces, tilts and gains;
    /// sensor noise and drift 0-0.4x the defaults. The paper's aligning moment is
    /// `r F_e sin(theta)`, a rotational stiffness of `r F_dz` (0.175 N m/rad here) whatever
    /// the surface, so a torque drift of `d` holds the plate `d / (r F_dz)` rad off: at the
    /// default drift (0.002 N m) that is 0.65 deg per standard deviation, and the 1 deg bound
    /// is missed in about one run in six (seed 8 of the built-in bottle shows it, and
    /// `tests/oracle.rs` pins the rate at which paper mode aligns).
    #[test]
    fn misalignment_torque_converges_in_paper_mode(
        tilt_x in -15.0..30.0f64,
        tilt_y in -30.0..30.0f64,
        s in surf(),
        gap_mm in 10.0..30.0f64,
        noise in 0.0..0.4f64,
        gain in 0.75..1.0f64,
        seed in 1..1000u64,
    ) {
        let mut sc = grasp_scenario([tilt_x, tilt_y], &s, gap_mm * 1e-3, noise, gain, seed);
        sc.contact.model = firmware_sim::plant::contact::ModelKind::Paper;
        // Paper mode's contact is the plate centre's: after the rim's by the rim's height
        // r sin(tilt) at the approach speed (23 mm, 1.1 s more at the largest tilt).
        sc.acceptance.contact_within_s = Some(5.0);
        let r = run_case(&sc)?;
        prop_assert!(r.summary.final_misalignment_deg.unwrap() < 1.0);
    }

    /// Property 2 (closed loop): on an incline with a lateral drive the gate holds the tool
    /// while it is misaligned: its travel along y while gated stays below 1 mm.
    #[test]
    fn travel_along_y_while_gated_is_bounded(
        incline_deg in 12.0..20.0f64,
        friction in 0.0..0.08f64,
        f_dy in 1.5..2.0f64,
        seed in 1..1000u64,
    ) {
        let sc = slide_scenario(incline_deg, friction, f_dy, seed);
        let r = run_case(&sc)?;
        let s = &r.summary;
        prop_assert!(s.gated_s > 0.0, "the incline must close the gate at some point");
        // It does not chatter (the default max_gate_toggles) and reopens where the friction
        // lets it (the scenario's gate_reopens and min_y_travel_after_reopen_m), or stays shut.
        prop_assert!(s.gate_toggles <= 6, "toggles {}", s.gate_toggles);
        if sliding_gate(&sc) <= GATE_STAYS_SHUT_BELOW {
            prop_assert!(s.hold.min_gate < 0.3, "friction holds the gate shut: {:?}", s.hold);
        }
    }
}

proptest! {
    #![proptest_config(cases(3))]

    /// Property 3: the same scenario and seed give byte-identical recordings.
    #[test]
    fn same_scenario_and_seed_record_identical_bytes(
        tilt_x in -10.0..20.0f64,
        tilt_y in -20.0..20.0f64,
        s in surf(),
        seed in 1..1000u64,
    ) {
        let mut sc = grasp_scenario([tilt_x, tilt_y], &s, 0.02, 1.0, 1.0, seed);
        sc.duration_s = 1.5;
        let loaded = Scenario::from_toml_str(&sc.to_toml(), "determinism").unwrap();
        let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
        let bytes = |n: &str| {
            let path = dir.join(format!("det-{seed}-{n}.mcap"));
            run(&loaded, &RunOptions { out: Some(path.clone()), ..RunOptions::default() }).unwrap();
            let b = std::fs::read(&path).unwrap();
            std::fs::remove_file(&path).ok();
            b
        };
        let a = bytes("a");
        prop_assert!(a == bytes("b"), "two runs of the same scenario differ");
    }
}

/// The corners of property 1's envelope, where convergence is slowest: the largest start
/// tilts, the smallest radius of each curved surface, the widest gap, the lowest gain, with and
/// without sensor noise. Deterministic, so the bounds the random cases are held to are
/// checked where they are tightest on every run, not only when proptest happens to draw
/// near a corner.
#[test]
fn the_envelope_corners_meet_property_1() {
    let surfaces = [
        Surf::Plane,
        Surf::Sphere { radius_m: 0.07 },
        Surf::Cylinder {
            radius_m: 0.05,
            yaw_rad: 0.0,
        },
        Surf::Cylinder {
            radius_m: 0.05,
            yaw_rad: std::f64::consts::FRAC_PI_2,
        },
        Surf::Superquadric {
            a: 0.08,
            b: 0.08,
            c: top_limited_c(0.08, 0.08),
            e1: 1.0,
            e2: 1.0,
            yaw_rad: 0.0,
        },
        Surf::Superquadric {
            a: 0.08,
            b: 0.08,
            c: top_limited_c(0.08, 0.08),
            e1: 0.1,
            e2: 0.1,
            yaw_rad: 0.0,
        },
    ];
    let mut failures = Vec::new();
    for s in &surfaces {
        for tilt in [[30.0, 30.0], [30.0, -30.0], [-15.0, 30.0], [-15.0, -30.0]] {
            for noise in [0.0, 1.0] {
                let sc = grasp_scenario(tilt, s, 0.030, noise, 0.75, 1);
                match run_case(&sc) {
                    Ok(r) => eprintln!(
                        "{s:?} tilt {tilt:?} noise {noise}: contact {:?} aligned {:?} final {:?} deg",
                        r.summary.time_to_contact_s,
                        r.summary.time_to_alignment_s,
                        r.summary.final_misalignment_deg
                    ),
                    // The message names the criteria and the file that reproduces the case.
                    Err(e) => failures.push(format!("{s:?} tilt {tilt:?} noise {noise}: {e}")),
                }
            }
        }
    }
    assert!(failures.is_empty(), "corners that fail: {failures:#?}");
}

/// The corners of property 2's envelope: steepest and shallowest incline, no and most
/// friction, weakest and strongest lateral drive, two seeds.
#[test]
fn the_envelope_corners_meet_property_2() {
    let mut failures = Vec::new();
    for incline in [12.0, 20.0] {
        for friction in [0.0, 0.08] {
            for f_dy in [1.5, 2.0] {
                for seed in [1, 2] {
                    let sc = slide_scenario(incline, friction, f_dy, seed);
                    let r = match run_case(&sc) {
                        Ok(r) => r,
                        Err(e) => {
                            failures.push(format!(
                                "incline {incline} friction {friction} f_dy {f_dy} seed {seed}: {e}"
                            ));
                            continue;
                        }
                    };
                    let s = &r.summary;
                    eprintln!(
                        "incline {incline} friction {friction} f_dy {f_dy} seed {seed}: \
                         gated {:.2} s, y travel while gated {:.5} m, passed {}",
                        s.gated_s, s.y_travel_while_gated_m, s.passed
                    );
                    if sliding_gate(&sc) <= GATE_STAYS_SHUT_BELOW && s.hold.min_gate >= 0.3 {
                        failures.push(format!(
                            "incline {incline} friction {friction} f_dy {f_dy} seed {seed}: \
                             friction should hold the gate shut: {:?}",
                            s.hold
                        ));
                    }
                    if s.gated_s <= 0.0 {
                        failures.push(format!(
                            "incline {incline} friction {friction} f_dy {f_dy} seed {seed}: \
                             the gate never closed"
                        ));
                    }
                }
            }
        }
    }
    assert!(failures.is_empty(), "corners that fail: {failures:#?}");
}

/// The edges of property 1's envelope, pinned: what the bench does just outside it.
///
/// The frozen-sensor check (`[supervisor] ft_frozen_samples`, on in bottle) needs a sensor
/// whose noise spans a count of its gauges. At 0.015x the default noise, with the tool in free
/// space (no load), 50 readings in a row come out bit for bit the same, as a frozen sensor's
/// would, and the check latches `ft_frozen` before contact; at 0.1x and above the property
/// cases keep it on.
#[test]
fn at_the_edge_a_quiet_sensor_trips_the_frozen_check() {
    let mut sc = grasp_scenario([0.0, 0.0], &Surf::Plane, 0.010, 0.0148, 0.75, 1);
    sc.supervisor.ft_frozen_samples = 50;
    let loaded = Scenario::from_toml_str(&sc.to_toml(), "edge").unwrap();
    let report = run(&loaded, &RunOptions::default()).unwrap();
    let fault = report.fault.expect("the check latches");
    assert_eq!(fault.cause, hilbench::FaultCause::FtFrozen);
    assert!(report.summary.time_to_contact_s.is_none(), "before contact");
    let mut sc = grasp_scenario(
        [0.0, 0.0],
        &Surf::Plane,
        0.010,
        FROZEN_CHECK_MIN_NOISE,
        0.75,
        1,
    );
    sc.supervisor.ft_frozen_samples = 50;
    let loaded = Scenario::from_toml_str(&sc.to_toml(), "edge").unwrap();
    let report = run(&loaded, &RunOptions::default()).unwrap();
    assert!(report.fault.is_none(), "{:?}", report.fault);
}

/// Spheres start at two plate radii (0.07 m). With the bristle friction a 0.05 m sphere also
/// converges at all four tilt corners (aligned by 8.0-15.5 s at gain 0.75, printed by this
/// test), but at 0.04 m a 30 deg start tilt lets the plate roll off the cap: contact is lost,
/// the run fails on alignment and force by name.
#[test]
fn at_the_edge_a_top_below_two_plate_radii_lets_the_plate_roll_off() {
    let case = |r: f64, tilt: [f64; 2]| {
        let sc = grasp_scenario(tilt, &Surf::Sphere { radius_m: r }, 0.03, 1.0, 0.75, 1);
        let loaded = Scenario::from_toml_str(&sc.to_toml(), "edge").unwrap();
        let s = run(&loaded, &RunOptions::default()).unwrap().summary;
        let failed: Vec<_> = s
            .criteria
            .iter()
            .filter(|c| !c.pass)
            .map(|c| c.name)
            .collect();
        eprintln!(
            "sphere {r} m tilt {tilt:?}: aligned {:?} s, final {:?} deg, F_z {:.2} N, failed {failed:?}",
            s.time_to_alignment_s, s.final_misalignment_deg, s.final_fz_n
        );
        (s, failed)
    };
    for tilt in [[30.0, 30.0], [30.0, -30.0], [-15.0, 30.0], [-15.0, -30.0]] {
        let (s, _) = case(0.05, tilt);
        assert!(s.passed, "0.05 m converges at {tilt:?}: {:?}", s.criteria);
    }
    let (s, failed) = case(0.04, [30.0, 30.0]);
    assert!(!s.passed);
    assert!(s.final_fz_n < 0.5, "contact lost: F_z {}", s.final_fz_n);
    assert!(s.final_misalignment_deg.unwrap() > 90.0);
    for name in ["aligned_within_s", "stays_aligned", "final_fz_error_below"] {
        assert!(failed.contains(&name), "{name} in {failed:?}");
    }
}

/// Twice the default sensor drift on the smallest sphere of the envelope: the torque drift
/// holds the plate `tau / (F_dz R)` off the normal, above half a degree (0.79 deg in the hold
/// window for seed 1), so the 1 deg bound is met only with a margin of tenths of a degree; the
/// run still makes contact, presses within 10 % and settles (no oscillation).
#[test]
fn at_the_edge_twice_the_drift_holds_the_plate_tenths_of_a_degree_off() {
    let sc = grasp_scenario(
        [30.0, 30.0],
        &Surf::Sphere { radius_m: 0.07 },
        0.03,
        2.0,
        0.75,
        1,
    );
    let loaded = Scenario::from_toml_str(&sc.to_toml(), "edge").unwrap();
    let r = run(&loaded, &RunOptions::default()).unwrap();
    let s = &r.summary;
    let failed: Vec<_> = s
        .criteria
        .iter()
        .filter(|c| !c.pass)
        .map(|c| c.name)
        .collect();
    eprintln!(
        "2x drift: final {:?} deg, hold max {:.3} deg, failed {failed:?}",
        s.final_misalignment_deg, s.hold.max_misalignment_deg
    );
    assert!(s.hold.max_misalignment_deg > 0.5, "{:?}", s.hold);
    assert!(s.time_to_contact_s.is_some());
    assert!(s.final_fz_error < 0.1);
    for name in [
        "settled_force_pp_n",
        "settled_linear_pp_mps",
        "final_fz_error_below",
    ] {
        assert!(!failed.contains(&name), "{name}: {failed:?}");
    }
}

/// A start tilt past -15 deg about tool x: the start pose is refused at load (the wrist folds
/// toward its singularity or a joint leaves its limits), with the error naming `start`.
#[test]
fn at_the_edge_a_start_tilt_past_minus_15_deg_is_refused_at_load() {
    for tilt_x in [-25.0, -35.0] {
        let mut sc = Scenario::resolve("bottle").unwrap().scenario;
        sc.start.tilt_deg = [tilt_x, 0.0];
        let err = Scenario::from_toml_str(&sc.to_toml(), "edge.toml").map(|_| ());
        eprintln!("tilt {tilt_x}: {err:?}");
        let err = err.expect_err("refused").to_string();
        assert!(err.contains("start"), "{err}");
    }
}

/// Property 2 stops at F_dy = 2 N: with 3 N on a 12 deg incline (F_s = 1 N) the lateral force
/// the tool meets stays below the 1.47 F_s at which the gate passes 0.1, so it never closes
/// and the tool slides on while turning.
#[test]
fn at_the_edge_three_newtons_of_drive_on_12_deg_never_close_the_gate() {
    let sc = slide_scenario(12.0, 0.05, 3.0, 1);
    let loaded = Scenario::from_toml_str(&sc.to_toml(), "edge").unwrap();
    let r = run(&loaded, &RunOptions::default()).unwrap();
    eprintln!(
        "3 N: gated {} s, toggles {}",
        r.summary.gated_s, r.summary.gate_toggles
    );
    assert_eq!(r.summary.gated_s, 0.0);
    assert_eq!(r.summary.gate_toggles, 0);
}
