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
    let err = run(&loaded, &RunOptions::default()).unwrap_err().to_string();
    assert!(err.contains("b_f_linear[1]"), "{err}");
    // Forced past the check, the run shows the limit cycle and the oracle names it.
    let (s, true_fy_pp) = run_bypassing_the_gain_check(&loaded);
    assert!(true_fy_pp > 0.5, "the limit cycle: true F_y {true_fy_pp} N p-p");
    let settled = s
        .criteria
        .iter()
        .find(|c| c.name == "settled_force_pp_n")
        .expect("judged");
    assert!(
        !settled.pass && settled.value > 3.0 * settled.limit,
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
