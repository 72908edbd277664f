//! A bench engineer's own control law and scenario, written in Rust: the law runs through the
//! same controller, supervisor, stop path, recording and criteria as `hilbench run`, and the
//! scenario builder validates as a scenario file does.

use hilbench::control::law::{Admittance, AdmittanceParams, ControlLaw};
use hilbench::control::policy::PolicyOutput;
use hilbench::firmware_sim::{Twist, Wrench};
use hilbench::session::bench::run_with_law;
use hilbench::{GraspPolicy, RunOptions, RunReport, Scenario};

/// Presses with 5 N along the tool z axis and never turns the tool.
#[derive(Debug)]
struct PressOnly;

impl ControlLaw for PressOnly {
    fn update(&mut self, wrench_tool: &Wrench, _dt_s: f64) -> PolicyOutput {
        let error_z_n = 5.0 + wrench_tool.force_n.z;
        let mut twist = Twist::zero();
        twist.linear_mps.z = (0.004 * error_z_n).clamp(-0.05, 0.05);
        PolicyOutput {
            twist_tool: twist,
            gate: 1.0,
            error_z_n,
            wrench_filtered: *wrench_tool,
            ..PolicyOutput::default()
        }
    }

    fn reset(&mut self) {}

    fn name(&self) -> &'static str {
        "press_only"
    }
}

/// A law that answers everything with NaN: the supervisor must catch it.
#[derive(Debug)]
struct Broken;

impl ControlLaw for Broken {
    fn update(&mut self, _wrench_tool: &Wrench, _dt_s: f64) -> PolicyOutput {
        let mut twist = Twist::zero();
        twist.linear_mps.z = f64::NAN;
        PolicyOutput {
            twist_tool: twist,
            ..PolicyOutput::default()
        }
    }

    fn reset(&mut self) {}

    fn name(&self) -> &'static str {
        "broken"
    }
}

fn verdict(r: &RunReport, name: &str) -> bool {
    r.summary
        .criteria
        .iter()
        .find(|c| c.name == name)
        .unwrap_or_else(|| panic!("no criterion {name}: {:?}", r.summary.criteria))
        .pass
}

#[test]
fn a_user_law_that_never_turns_the_tool_fails_alignment_on_bottle() {
    let loaded = Scenario::resolve("bottle").unwrap();
    let r = run_with_law(&loaded, &RunOptions::default(), Box::new(PressOnly)).unwrap();
    assert!(!r.summary.passed, "{:?}", r.summary.criteria);
    assert!(verdict(&r, "contact_within_s"), "it does reach the bottle");
    assert!(verdict(&r, "final_fz_error_below"), "and presses with 5 N");
    assert!(!verdict(&r, "aligned_within_s"), "but never aligns");
    assert!(!verdict(&r, "final_torque_below_nm"));
    assert!(r.errors.is_empty(), "{:?}", r.errors);
}

#[test]
fn the_grasping_policy_through_the_law_interface_gives_the_same_run() {
    let loaded = Scenario::resolve("bottle").unwrap();
    let opts = RunOptions::default();
    let policy = GraspPolicy::new(loaded.scenario.policy.clone()).unwrap();
    let via_law = run_with_law(&loaded, &opts, Box::new(policy)).unwrap();
    let direct = hilbench::run(&loaded, &opts).unwrap();
    assert_eq!(
        serde_json::to_string(&via_law.summary).unwrap(),
        serde_json::to_string(&direct.summary).unwrap()
    );
    assert!(direct.summary.passed);
}

#[test]
fn the_plain_admittance_presses_and_aligns_on_bottle() {
    let loaded = Scenario::resolve("bottle").unwrap();
    let law = Admittance::new(AdmittanceParams::default()).unwrap();
    let r = run_with_law(&loaded, &RunOptions::default(), Box::new(law)).unwrap();
    assert!(verdict(&r, "contact_within_s"));
    assert!(
        verdict(&r, "final_torque_below_nm"),
        "{:?}",
        r.summary.criteria
    );
    assert!(verdict(&r, "final_fz_error_below"));
    assert!(r.summary.time_to_alignment_s.is_some());
}

#[test]
fn a_law_that_commands_nan_is_stopped_by_the_supervisor() {
    let loaded = Scenario::resolve("bottle").unwrap();
    let r = run_with_law(&loaded, &RunOptions::default(), Box::new(Broken)).unwrap();
    assert!(!r.summary.passed);
    assert!(r.fault.is_some(), "the supervisor latches a fault");
    assert!(!verdict(&r, "no_faults"));
    assert!(
        r.final_joint_speed_radps < 1e-3,
        "{}",
        r.final_joint_speed_radps
    );
}

#[test]
fn a_user_law_is_named_in_the_recording() {
    let loaded = Scenario::resolve("bottle").unwrap();
    let out = std::env::temp_dir().join(format!("hilbench-law-{}.mcap", std::process::id()));
    let opts = RunOptions {
        out: Some(out.clone()),
        duration_s: Some(0.5),
        ..RunOptions::default()
    };
    run_with_law(&loaded, &opts, Box::new(PressOnly)).unwrap();
    let bytes = std::fs::read(&out).unwrap();
    std::fs::remove_file(&out).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let found = summary.metadata_indexes.iter().any(|ix| {
        mcap::read::metadata(&bytes, ix)
            .map(|m| m.metadata.get("control_law").map(String::as_str) == Some("press_only"))
            .unwrap_or(false)
    });
    assert!(found, "control_law = press_only in the metadata");
}

#[test]
fn the_builder_validates_like_a_file_and_runs() {
    let built = Scenario::builder()
        .name("built")
        .seed(3)
        .duration_s(2.0)
        .start_tilt_deg([8.0, 0.0])
        .build()
        .unwrap();
    assert_eq!(built.origin, "builder:built");
    assert_eq!(built.scenario.seed, 3);
    // Its text is a scenario file that loads back to the same scenario.
    let again = Scenario::from_toml_str(&built.text, "again.toml").unwrap();
    assert_eq!(again.scenario, built.scenario);
    let r = hilbench::run(&built, &RunOptions::default()).unwrap();
    assert_eq!(r.scenario, "built");

    let bad = [
        Scenario::builder().duration_s(0.0).build(),
        Scenario::builder()
            .edit(|s| s.contact.stiffness_n_per_m = -5.0)
            .build(),
        Scenario::builder().start_tilt_deg([90.0, 0.0]).build(),
        Scenario::builder()
            .edit(|s| s.policy.f_dz_n = f64::NAN)
            .build(),
    ];
    let keys = ["duration_s", "stiffness_n_per_m", "tilt_deg", "f_dz_n"];
    for (r, key) in bad.into_iter().zip(keys) {
        let e = r.expect_err(key).to_string();
        assert!(e.contains(key), "{key}: {e}");
        assert!(e.starts_with("builder:"), "{e}");
    }
}

#[test]
fn the_builder_starts_from_a_built_in_scenario() {
    let bottle = Scenario::resolve("bottle").unwrap();
    let b = hilbench::session::scenario::Builder::from_scenario(bottle.scenario.clone())
        .seed(9)
        .build()
        .unwrap();
    assert_eq!(b.scenario.surface, bottle.scenario.surface);
    assert_eq!(b.scenario.seed, 9);
}
