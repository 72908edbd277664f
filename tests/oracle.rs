//! The oracle against the physics: the bottle's old lateral limit cycle (regularised Coulomb
//! friction, kept as a fixture) fails the *settled* criterion by name, and the built-in bottle's
//! true lateral force settles.

use firmware_sim::util::time::SimTime;
use hilbench::Bench;
use hilbench::RunOptions;
use hilbench::Scenario;
use hilbench::control::policy::GraspPolicy;
use hilbench::run;

/// The fixture: the built-in bottle with `friction_model = "regularised"`.
const REGULARISED: &str = include_str!("fixtures/bottle_regularised.toml");

/// Runs `loaded` with the grasping policy as a caller's law (so the load-time gain check, which
/// refuses the fixture, is not in the way) and returns the summary with the peak-to-peak of
/// the true F_y over the hold window (the last 2 s of the run).
fn run_bypassing_the_gain_check(loaded: &hilbench::LoadedScenario) -> (hilbench::Summary, f64) {
    let policy = GraspPolicy::new(loaded.scenario.policy.clone()).unwrap();
    let mut bench =
        Bench::simulated_with_law(loaded, &RunOptions::default(), Some(Box::new(policy))).unwrap();
    let end = bench.end();
    let hold_from = SimTime::from_nanos(end.as_nanos() - 2_000_000_000);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    while bench.now() < end {
        bench.step().unwrap();
        if bench.now() >= hold_from && bench.now() <= end {
            let f_y = bench.rig().truth().contact.wrench_sensor.force_n.y;
            lo = lo.min(f_y);
            hi = hi.max(f_y);
        }
    }
    (bench.finish("end of scenario").summary, hi - lo)
}

#[test]
fn the_regularised_friction_limit_cycle_is_refused_at_load_and_fails_settled_when_forced() {
    let loaded = Scenario::from_toml_str(REGULARISED, "fixtures/bottle_regularised.toml").unwrap();
    // `hilbench run` refuses it: the gain check sees the y loop close through the friction.
    let err = run(&loaded, &RunOptions::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("b_f_linear[1]"), "{err}");
    // Forced past the check, the run shows the limit cycle and the oracle names it.
    let (s, true_fy_pp) = run_bypassing_the_gain_check(&loaded);
    assert!(
        true_fy_pp > 0.5,
        "the limit cycle: true F_y {true_fy_pp} N p-p"
    );
    let settled = s
        .criteria
        .iter()
        .find(|c| c.name == "settled_force_pp_n")
        .expect("judged");
    assert!(
        !settled.pass && settled.value > 2.5 * settled.limit,
        "fails settled by a wide margin: {settled:?}"
    );
    assert!(!s.passed);
    eprintln!("regularised: true F_y {true_fy_pp:.3} N p-p, settled {settled:?}");
}

#[test]
fn the_builtin_bottle_lateral_force_settles_well_under_a_tenth_of_a_newton() {
    let loaded = Scenario::resolve("bottle").unwrap();
    let (s, true_fy_pp) = run_bypassing_the_gain_check(&loaded);
    assert!(s.passed, "{:#?}", s.criteria);
    assert!(
        true_fy_pp < 0.05,
        "true F_y over the last 2 s: {true_fy_pp} N p-p"
    );
    let settled = s
        .criteria
        .iter()
        .find(|c| c.name == "settled_force_pp_n")
        .expect("judged");
    assert!(
        settled.value < settled.limit / 3.0,
        "passes settled by a wide margin: {settled:?}"
    );
    eprintln!("bottle: true F_y {true_fy_pp:.4} N p-p, settled {settled:?}");
}

/// The built-in bottle with its contact law set to `model`.
fn bottle_with(model: &str, edit: impl Fn(&mut Scenario)) -> hilbench::LoadedScenario {
    let mut sc = Scenario::resolve("bottle").unwrap().scenario;
    sc.contact.model = match model {
        "paper" => firmware_sim::plant::contact::ModelKind::Paper,
        _ => firmware_sim::plant::contact::ModelKind::Physical,
    };
    edit(&mut sc);
    Scenario::from_toml_str(&sc.to_toml(), &format!("bottle ({model})")).unwrap()
}

#[test]
fn the_builtin_bottle_passes_in_both_contact_modes() {
    for model in ["physical", "paper"] {
        let r = run(&bottle_with(model, |_| {}), &RunOptions::default()).unwrap();
        assert!(r.summary.passed, "{model}: {:#?}", r.summary.criteria);
        eprintln!(
            "{model}: contact {:?} aligned {:?} final {:?} deg",
            r.summary.time_to_contact_s,
            r.summary.time_to_alignment_s,
            r.summary.final_misalignment_deg
        );
    }
}

/// Paper mode's aligning moment is `r F_e sin(theta)`: a soft rotational stiffness `r F_dz`
/// (0.175 N m/rad for the bottle), so the plate turns flat with the time constant
/// `B_d / (B_f r F_dz)` of the rotational loop, 1.43 s with the bottle's gains: still about
/// half a degree off when the hold window starts, which is why the bottle allows alignment until
/// then. Noise and drift off, the true misalignment decays at that rate (within 10 %).
#[test]
fn in_paper_mode_the_plate_turns_flat_at_the_rate_r_f_dz_gives() {
    let loaded = bottle_with("paper", |s| {
        s.sensor.noise_std_force_n = [0.0; 3];
        s.sensor.noise_std_torque_nm = [0.0; 3];
        s.sensor.drift_std_force_n = [0.0; 3];
        s.sensor.drift_std_torque_nm = [0.0; 3];
        // A noise-free sensor repeats itself at rest: no frozen-sensor check.
        s.supervisor.ft_frozen_samples = 0;
    });
    let sc = &loaded.scenario;
    let k_rot = sc.contact.plate_radius_m * sc.policy.f_dz_n;
    let tau_s = sc.policy.b_d_angular_nmsprad[1] / (sc.policy.b_f_angular[1] * k_rot);
    let mut bench = Bench::simulated(&loaded, &RunOptions::default()).unwrap();
    let at = |bench: &mut Bench<_>, t: f64| {
        bench
            .run_until(SimTime::from_nanos((t * 1e9) as u64), None)
            .unwrap();
        bench.rig().truth().contact.misalignment_rad
    };
    let (t0, t1) = (4.0, 6.0);
    let m0 = at(&mut bench, t0);
    let m1 = at(&mut bench, t1);
    let measured_tau_s = (t1 - t0) / (m0 / m1).ln();
    assert!(
        (measured_tau_s / tau_s - 1.0).abs() < 0.1,
        "time constant {measured_tau_s:.3} s, r F_dz predicts {tau_s:.3} s"
    );
    assert!(
        m1.to_degrees() > 0.3,
        "still turning at 6 s: {} deg",
        m1.to_degrees()
    );
    eprintln!(
        "paper mode: tau {measured_tau_s:.3} s (predicted {tau_s:.3} s), {:.3} deg at 6 s",
        m1.to_degrees()
    );
}
