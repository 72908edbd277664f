//! Simulation testing (`hilbench explore`'s library): a seed's case is a pure function of the
//! seed, clean seeds hold every invariant (with their recordings checked), and a control law
//! that misbehaves only under one fault is caught and shrunk to that fault alone, in a
//! scenario TOML that reproduces it.

use firmware_sim::fault::{FaultKind, FaultSpec, Trigger};
use hilbench::control::law::ControlLaw;
use hilbench::control::policy::PolicyOutput;
use hilbench::firmware_sim::Wrench;
use hilbench::session::explore::{self, Case, Config, Perturbation};
use hilbench::{GraspPolicy, Scenario};

fn bottle() -> hilbench::LoadedScenario {
    Scenario::resolve("bottle").unwrap()
}

#[test]
fn a_seeds_case_is_a_pure_function_of_the_seed() {
    let base = bottle();
    let cfg = Config::default();
    for seed in 1..40 {
        let a = explore::draw(&base.scenario, seed, &cfg);
        assert_eq!(a, explore::draw(&base.scenario, seed, &cfg), "seed {seed}");
        assert_eq!(a.seed, seed);
        assert!(
            a.faults.len() <= cfg.max_faults,
            "seed {seed}: {:?}",
            a.faults
        );
        // Every drawn case loads as a scenario file does (its faults validated) and asks
        // for nothing: no expectation, the seed's own seed.
        let loaded = explore::case_scenario(&base, &a).unwrap_or_else(|e| panic!("{seed}: {e}"));
        assert_eq!(loaded.scenario.seed, seed);
        assert!(loaded.scenario.faults.iter().all(|f| f.expect.is_none()));
    }
    // From slide's start many drawn tilts are out of reach (seed 8's, for one): they are
    // drawn again, and every case still starts from a pose the arm reaches.
    let slide = Scenario::resolve("slide").unwrap();
    for seed in 1..60 {
        let c = explore::draw(&slide.scenario, seed, &cfg);
        let loaded = explore::case_scenario(&slide, &c).unwrap();
        loaded
            .scenario
            .initial_q()
            .unwrap_or_else(|e| panic!("slide seed {seed}: {e}"));
    }
    let kinds: std::collections::BTreeSet<&str> = (1..200)
        .flat_map(|s| explore::draw(&base.scenario, s, &cfg).faults)
        .map(|f| f.kind.as_str())
        .collect();
    assert!(
        kinds.len() >= 25,
        "200 seeds draw only {} kinds: {kinds:?}",
        kinds.len()
    );
    assert_ne!(
        explore::draw(&base.scenario, 1, &cfg),
        explore::draw(&base.scenario, 2, &cfg)
    );
    let plain = Config {
        max_faults: 0,
        perturb: false,
    };
    let c = explore::draw(&base.scenario, 7, &plain);
    assert!(c.faults.is_empty());
    assert_eq!(c.perturbation, Perturbation::default());
}

#[test]
fn clean_seeds_hold_every_invariant_and_their_recordings_are_whole() {
    let base = bottle();
    let dir = tempdir();
    for seed in [1, 2, 3] {
        let case = explore::draw(&base.scenario, seed, &Config::default());
        let loaded = explore::case_scenario(&base, &case).unwrap();
        let path = dir.join(format!("seed-{seed}.mcap"));
        let r = explore::run_case(&loaded, Some(path.clone()), None);
        assert!(r.invariants.held(), "seed {seed}: {:?}", r.invariants);
        assert!(r.invariants.recording_checked);
        assert!(r.invariants.ticks_checked > 8000);
        assert!(r.invariants.twists_checked > 1000);
        let bytes = std::fs::read(&path).unwrap();
        let scan = hilbench::record::scan_recording(&bytes, |_| {}).unwrap();
        assert!(scan.finished(), "seed {seed}");
    }
}

/// The grasping policy, except that a lateral force above 20 N makes it lunge along x at
/// twice the policy's speed limit: a bug only a large F_y shows.
#[derive(Debug)]
struct LungesOnBigFy(GraspPolicy);

impl ControlLaw for LungesOnBigFy {
    fn update(&mut self, wrench_tool: &Wrench, dt_s: f64) -> PolicyOutput {
        let mut out = self.0.update(wrench_tool, dt_s);
        if wrench_tool.force_n.y.abs() > 20.0 {
            out.twist_tool.linear_mps.x = 0.1;
        }
        out
    }
    fn reset(&mut self) {
        self.0.reset();
    }
    fn name(&self) -> &'static str {
        "lunges_on_big_fy"
    }
}

fn lunging() -> Box<dyn ControlLaw> {
    Box::new(LungesOnBigFy(
        GraspPolicy::new(bottle().scenario.policy).unwrap(),
    ))
}

#[test]
fn a_law_that_breaks_its_limits_under_one_fault_is_shrunk_to_that_fault() {
    let base = bottle();
    let mut bias = FaultSpec::new(FaultKind::FtBias);
    bias.on = Some(Trigger::Contact);
    bias.at_s = Some(1.0);
    bias.value = Some([0.0, 40.0, 0.0, 0.0, 0.0, 0.0]);
    let mut drops = FaultSpec::new(FaultKind::Drop);
    drops.probability = Some(0.02);
    drops.ids = Some(vec![0x100, 0x101]);
    let mut slow = FaultSpec::new(FaultKind::ArmSlowResponse);
    slow.at_s = Some(0.5);
    slow.factor = Some(2.0);
    let drawn = explore::draw(&base.scenario, 11, &Config::default());
    let case = Case {
        seed: 11,
        perturbation: Perturbation {
            sensor: None,
            ..drawn.perturbation
        },
        faults: vec![drops, bias, slow],
    };
    let loaded = explore::case_scenario(&base, &case).unwrap();
    let found = explore::run_case(&loaded, None, Some(lunging));
    let first = found
        .invariants
        .first()
        .expect("the lunge is caught")
        .clone();
    assert_eq!(first.invariant, "twist_within_limits", "{first:?}");
    // Without the law's bug the same case holds.
    assert!(explore::run_case(&loaded, None, None).invariants.held());

    let shrunk = explore::shrink(&base, &case, first.invariant, Some(lunging));
    assert_eq!(shrunk.case.faults.len(), 1, "{:?}", shrunk.case.faults);
    assert_eq!(shrunk.case.faults[0].kind, FaultKind::FtBias);
    assert_eq!(shrunk.case.perturbation, Perturbation::default());
    assert!(shrunk.runs <= explore::SHRINK_BUDGET);
    // The shrunk case, through its TOML as `hilbench run FILE` loads it, breaks it again.
    let text = explore::case_scenario(&base, &shrunk.case).unwrap().text;
    let again = Scenario::from_toml_str(&text, "shrunk.toml").unwrap();
    let r = explore::run_case(&again, None, Some(lunging));
    assert!(
        r.invariants
            .violations
            .iter()
            .any(|v| v.invariant == "twist_within_limits"),
        "{:?}\n{text}",
        r.invariants
    );
}

fn tempdir() -> std::path::PathBuf {
    let d = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!(
        "explore-{}-{:?}",
        std::process::id(),
        std::thread::current().id()
    ));
    std::fs::create_dir_all(&d).unwrap();
    d
}
