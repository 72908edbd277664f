//! One [`GraspPolicy::update`] at 1 kHz with a realistic in-contact wrench.
//!
//! The policy parameters are those of the built-in scenarios, so the figures are the cost of
//! the law as the bench runs it:
//!
//! - `bottle`: the paper's alignment run (gate off, filter off);
//! - `slide`: the gated lateral drive (`alpha = 1`, a `tanh` per update);
//! - `bottle_filtered`: `bottle` with the optional 30 Hz wrench low-pass on.
//!
//! The measured wrench is what the sensor reports while the tool presses a surface with the
//! policy's 5 N (environment on tool, so `F_z = -5 N`) plus the default sensor noise (0.1 N,
//! 0.003 N m standard deviation): 256 such readings, drawn once from a seeded
//! [`Rng`](hilbench::firmware_sim::util::rng::Rng), are fed in turn so the branch predictor and the
//! filter see changing input. `dt` is the 1 ms period (the coefficients are cached after the
//! first step, as in the controller).
//!
//! ```text
//! cargo bench --bench policy            # criterion, then a median table
//! cargo test --bench policy             # each case once, as a smoke test
//! ```

mod common;

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use hilbench::GraspPolicy;
use hilbench::PolicyParams;
use hilbench::Scenario;
use hilbench::firmware_sim::util::rng::Rng;
use hilbench::firmware_sim::util::spatial::Wrench;
use nalgebra::Vector3;

const DT_S: f64 = 1e-3;
const READINGS: usize = 256;

/// Sensor readings of a tool pressing a surface with 5 N, slightly tilted, with noise.
fn readings() -> Vec<Wrench> {
    let mut rng = Rng::seed_from_u64(7);
    (0..READINGS)
        .map(|_| Wrench {
            force_n: Vector3::new(
                0.15 + 0.1 * rng.normal(),
                -0.08 + 0.1 * rng.normal(),
                -5.0 + 0.1 * rng.normal(),
            ),
            torque_nm: Vector3::new(
                0.004 + 0.003 * rng.normal(),
                -0.006 + 0.003 * rng.normal(),
                0.0005 + 0.003 * rng.normal(),
            ),
        })
        .collect()
}

fn scenario_policy(name: &str) -> PolicyParams {
    match Scenario::resolve(name) {
        Ok(s) => s.scenario.policy,
        Err(e) => panic!("built-in scenario {name}: {e}"),
    }
}

fn cases() -> [(&'static str, PolicyParams); 3] {
    let bottle = scenario_policy("bottle");
    let filtered = PolicyParams {
        filter_cutoff_hz: 30.0,
        ..bottle.clone()
    };
    [
        ("bottle", bottle),
        ("slide", scenario_policy("slide")),
        ("bottle_filtered", filtered),
    ]
}

/// A policy that has run a second on `wrenches`, so its velocity state sits where it
/// would in contact.
fn settled(params: &PolicyParams, wrenches: &[Wrench]) -> GraspPolicy {
    let mut p = match GraspPolicy::new(params.clone()) {
        Ok(p) => p,
        Err(e) => panic!("policy: {e}"),
    };
    for w in wrenches.iter().cycle().take(1000) {
        p.update(w, DT_S);
    }
    p
}

/// One update, on the next reading in turn.
fn step(policy: &mut GraspPolicy, wrenches: &[Wrench], i: &mut usize) {
    *i = (*i + 1) % wrenches.len();
    black_box(policy.update(black_box(&wrenches[*i]), black_box(DT_S)));
}

fn bench_policy(c: &mut Criterion) {
    let wrenches = readings();
    let mut g = c.benchmark_group("policy_update");
    for (name, params) in cases() {
        let mut policy = settled(&params, &wrenches);
        let mut i = 0;
        g.bench_function(name, |b| b.iter(|| step(&mut policy, &wrenches, &mut i)));
        let out = policy.update(&wrenches[0], DT_S);
        assert!(
            out.fault.is_none() && out.twist_tool.is_finite(),
            "{name}: the policy must stay in its normal regime: {out:?}"
        );
    }
    g.finish();

    if common::is_bench_run() {
        let mut states: Vec<(&str, GraspPolicy)> = cases()
            .into_iter()
            .map(|(n, p)| (n, settled(&p, &wrenches)))
            .collect();
        let w = &wrenches;
        let mut routines: Vec<(&str, common::Timed<'_>)> = states
            .iter_mut()
            .map(|(name, policy)| {
                let mut i = 0;
                let name: &str = name;
                (name, common::timed(move || step(policy, w, &mut i)))
            })
            .collect();
        common::print_medians("policy_update", &mut routines, common::Sampling::FAST);
    }
}

criterion_group! {
    name = benches;
    config = common::short_criterion();
    targets = bench_policy
}
criterion_main!(benches);
