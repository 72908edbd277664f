//! The simulated real-time factor of the `bottle` scenario: [`hilbench::run`] of the whole
//! scenario on the simulated clock (what `hilbench run bottle` does), recording off and on.
//!
//! One iteration is one whole run: building the rig and the controller (URDF, IK of the start
//! pose), the NETCANOEM start-up and tare, the 8 s of the scenario, the 0.3 s stop window and,
//! with recording on, finishing the MCAP file (written to the temp directory, a few MB,
//! overwritten by each run and removed at the end). The factor printed after criterion's
//! report is the simulated time of a run (its executor ticks times the period) divided by the
//! median wall time of a run.
//!
//! Criterion takes 10 samples of one run each (flat sampling), 0.5 s warm-up, 3 s
//! measurement; `--warm-up-time`, `--measurement-time`, `--sample-size` on the command line
//! override that.
//!
//! ```text
//! cargo bench --bench rt_factor         # criterion, then the factors
//! cargo test --bench rt_factor          # each case once, as a smoke test
//! ```

mod common;

use std::hint::black_box;
use std::path::PathBuf;
use std::time::Duration;

use criterion::{Criterion, SamplingMode, criterion_group, criterion_main};
use hilbench::LoadedScenario;
use hilbench::RunOptions;
use hilbench::RunReport;
use hilbench::Scenario;

fn run_once(loaded: &LoadedScenario, out: Option<&PathBuf>) -> RunReport {
    let opts = RunOptions {
        out: out.cloned(),
        ..RunOptions::default()
    };
    hilbench::run(loaded, &opts).unwrap_or_else(|e| panic!("run: {e}"))
}

fn bench_rt_factor(c: &mut Criterion) {
    let loaded = Scenario::resolve("bottle").unwrap_or_else(|e| panic!("bottle: {e}"));
    let path = std::env::temp_dir().join(format!(
        "hilbench-bench-rt-factor-{}.mcap",
        std::process::id()
    ));
    let cases = [
        ("recording_off", None),
        ("recording_on", Some(path.clone())),
    ];

    // Simulated seconds of one run, and a check that the runs measured pass the scenario's
    // acceptance (the loop did its job, not a short cut).
    let report = run_once(&loaded, None);
    assert!(
        report.summary.passed,
        "bottle must pass its acceptance: {:?}",
        report.summary
    );
    let clock = &report.timing.clock;
    let simulated_s = clock.ticks as f64 * clock.period_ns as f64 * 1e-9;

    let mut g = c.benchmark_group("rt_factor_bottle");
    // Sample size and times come from the criterion config below, so that the command
    // line can override them (a group's own settings would take precedence over it).
    g.sampling_mode(SamplingMode::Flat);
    for (name, out) in &cases {
        g.bench_function(*name, |b| {
            b.iter(|| black_box(run_once(&loaded, out.as_ref())))
        });
    }
    g.finish();

    if common::is_bench_run() {
        let mut routines: Vec<(&str, common::Timed<'_>)> = cases
            .iter()
            .map(|(name, out)| {
                let name: &str = name;
                let loaded = &loaded;
                (
                    name,
                    common::timed(move || {
                        black_box(run_once(loaded, out.as_ref()));
                    }),
                )
            })
            .collect();
        let medians = common::medians(&mut routines, common::Sampling::SLOW);
        println!();
        println!(
            "bottle: {simulated_s:.3} s simulated per run ({} ticks); median of {} runs each",
            clock.ticks,
            common::Sampling::SLOW.samples
        );
        for ((name, _), wall_s) in routines.iter().zip(medians) {
            println!(
                "  {name:<14} {:>10} per run   real-time factor {:>6.0}x",
                common::format_secs(wall_s),
                simulated_s / wall_s
            );
        }
    }
    let _ = std::fs::remove_file(&path);
}

criterion_group! {
    name = benches;
    config = common::short_criterion()
        .sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(3));
    targets = bench_rt_factor
}
criterion_main!(benches);
