//! The lateral force loop the grasping policy closes through the contact's friction: the gain
//! check sees it at load, and the bottle run with LuGre friction holds still where the
//! regularised law's viscous slope oscillates.
//!
//! `tests/fixtures/bottle_regularised.toml` is the built-in bottle with
//! `friction_model = "regularised"`: the configuration that held a 9.5 Hz limit cycle.

use std::path::Path;

use hilbench::Bench;
use hilbench::RunOptions;
use hilbench::Scenario;
use hilbench::control::policy::GraspPolicy;
use hilbench::session::scenario::LoadedScenario;

const FIXTURE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/bottle_regularised.toml"
);

fn fixture() -> LoadedScenario {
    Scenario::load(Path::new(FIXTURE)).expect("the fixture is a valid scenario")
}

/// The fixture's text with each `from` replaced by its `to` (the first occurrence, which must
/// exist), loaded.
fn fixture_with(edits: &[(&str, &str)]) -> LoadedScenario {
    let mut text = std::fs::read_to_string(FIXTURE).expect("fixture");
    for (from, to) in edits {
        assert!(text.contains(from), "`{from}` not in the fixture");
        text = text.replacen(from, to, 1);
    }
    Scenario::from_toml_str(&text, FIXTURE).expect("valid scenario")
}

/// The fixture with LuGre friction of tangential stiffness `sigma0`.
fn lugre_fixture(sigma0: &str) -> LoadedScenario {
    fixture_with(&[
        (
            "friction_model = \"regularised\"   #",
            "friction_model = \"lugre\" #",
        ),
        (
            "tangential_stiffness_n_per_m = 2400.0 ",
            &format!("tangential_stiffness_n_per_m = {sigma0} "),
        ),
    ])
}

/// The error building the bench gives, as text; panics when the bench builds.
fn refusal(loaded: &LoadedScenario) -> String {
    match Bench::simulated(loaded, &RunOptions::default()) {
        Ok(_) => panic!("{}: the gain check let it through", loaded.origin),
        Err(e) => e.to_string(),
    }
}

fn assert_contains(msg: &str, needles: &[&str]) {
    for needle in needles {
        assert!(msg.contains(needle), "`{needle}` missing from: {msg}");
    }
}

#[test]
fn the_regularised_bottle_is_refused_at_load_naming_the_lateral_gain_and_the_bounds() {
    let loaded = fixture();
    assert_eq!(
        loaded.scenario.contact.friction_model,
        firmware_sim::plant::contact::FrictionModel::Regularised
    );
    let msg = refusal(&loaded);
    eprintln!("{msg}");
    assert_contains(
        &msg,
        &[
            "bottle_regularised.toml",
            "policy gains",
            "B_f y = 0.04 is unstable",
            "viscous slope of regularised friction",
            "mu F_dz / v_reg = 1500 N s/m",
            "b_f_linear[1]",
            // The stable bounds: the gain, and the regularisation speed.
            "stable for B_f y < 0.03",
            "contact.friction_regularisation_mps",
            "above 0.001",
            "friction_model = \"lugre\"",
        ],
    );
}

#[test]
fn the_regularised_bottle_loads_with_a_ten_times_wider_regularisation() {
    let loaded = fixture_with(&[(
        "friction_regularisation_mps = 0.001 ",
        "friction_regularisation_mps = 0.01 ",
    )]);
    assert!(Bench::simulated(&loaded, &RunOptions::default()).is_ok());
}

#[test]
fn the_built_in_bottle_with_lugre_friction_loads() {
    let loaded = Scenario::resolve("bottle").expect("built in");
    assert_eq!(
        loaded.scenario.contact.friction_model,
        firmware_sim::plant::contact::FrictionModel::Lugre
    );
    assert!(Bench::simulated(&loaded, &RunOptions::default()).is_ok());
}

#[test]
fn a_too_stiff_tangential_contact_is_refused_with_its_stable_stiffness() {
    let loaded = lugre_fixture("20000.0");
    let msg = refusal(&loaded);
    assert_contains(
        &msg,
        &[
            "B_f y = 0.04 is unstable",
            "tangential bristles of a stuck LuGre contact",
            "sigma0 = 20000 N/m",
            "b_f_linear[1]",
            "lower `contact.tangential_stiffness_n_per_m` below 8",
        ],
    );
    // Below the printed bound it loads.
    let loaded = lugre_fixture("6000.0");
    assert!(Bench::simulated(&loaded, &RunOptions::default()).is_ok());
}

#[test]
fn paper_contact_has_no_lateral_loop_and_a_rotational_stiffness_of_r_f_dz() {
    // Lateral and torque gains far above what the physical contact allows.
    let gains = "b_f_linear = [0.04, 5.0, 0.04]";
    let torque = "b_f_angular = [20.0, 20.0, 2.0]";
    let edit = |model: &str| {
        let text = std::fs::read_to_string(FIXTURE)
            .expect("fixture")
            .replacen("model = \"physical\"", model, 1)
            .replacen("b_f_linear = [0.04, 0.04, 0.04]", gains, 1)
            .replacen("b_f_angular = [2.0, 2.0, 2.0]", torque, 1);
        assert!(text.contains(gains) && text.contains(torque));
        Scenario::from_toml_str(&text, "paper").expect("valid")
    };
    // Physical: refused on y first.
    assert_contains(&refusal(&edit("model = \"physical\"")), &["b_f_linear[1]"]);
    // Paper: F_y = 0, so no y loop; k_rot = r F_dz = 0.175 N m/rad admits B_f = 20.
    let paper = edit("model = \"paper\"");
    assert!(Bench::simulated(&paper, &RunOptions::default()).is_ok());
}

/// True F_y (sensor frame) peak to peak over the last `window_s` of the scenario, with the
/// grasping policy run as a control law of the caller's (so the gain check does not run).
fn lateral_force_peak_to_peak(loaded: &LoadedScenario, window_s: f64) -> f64 {
    let policy = GraspPolicy::new(loaded.scenario.policy.clone()).expect("valid policy");
    let mut bench =
        Bench::simulated_with_law(loaded, &RunOptions::default(), Some(Box::new(policy)))
            .expect("builds without the gain check");
    let end = loaded.scenario.duration_s;
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    while bench.now().as_secs_f64() <= end {
        bench.step().expect("tick");
        let t = bench.rig().truth();
        if t.time.as_secs_f64() >= end - window_s {
            let f_y = t.contact.wrench_sensor.force_n.y;
            lo = lo.min(f_y);
            hi = hi.max(f_y);
        }
    }
    hi - lo
}

#[test]
fn the_regularised_bottle_holds_a_lateral_limit_cycle_that_lugre_friction_removes() {
    let before = lateral_force_peak_to_peak(&fixture(), 2.0);
    let after = lateral_force_peak_to_peak(&Scenario::resolve("bottle").expect("built in"), 2.0);
    eprintln!(
        "true F_y peak to peak over the last 2 s: regularised {before:.4} N, LuGre {after:.4} N"
    );
    assert!(before > 0.5, "the fixture no longer oscillates: {before} N");
    assert!(after < 0.1, "LuGre bottle: {after} N");
}
