//! One full closed-loop tick of the `bottle` scenario in steady state: [`Bench::step`] on
//! the simulated clock, i.e. the bus, the Rig (contact physics, arm and NETCANOEM firmwares),
//! the controller (F/T client, policy, supervisor, arm client) and the executor's
//! bookkeeping, with recording off and with recording on.
//!
//! Steady state: each bench instance first runs to 3 s, when the tool has touched the
//! bottle (1.2 s), turned flat on it (2.9 s) and presses with the 5 N target; the policy
//! then holds that pose. To keep criterion's long runs from carrying the state out of that
//! regime (a loop ticked a million times would be an hour of simulated time, and with
//! recording on a file of hundreds of MB), an instance serves at most [`TICKS_PER_BENCH`]
//! measured ticks (20 s of simulated time) and is then replaced by a fresh one, outside the
//! timed region. Before timing anything the bench checks, once, that an instance is still
//! in contact, aligned and fault-free after those ticks.
//!
//! With recording on, the scenario's MCAP recording goes to a file in the temp directory
//! (at most 23 s of it, about 20 MB, overwritten by each new instance and removed at the
//! end). The recorder's writer thread runs on the other core with the `Block` policy of the
//! simulated clock, so once the recorder's ring (32768 records, about 3000 ticks) is full a
//! tick costs what the writer needs to keep up. The median table therefore times each case
//! in consecutive batches of about 200 ms (thousands of ticks, the ring full throughout);
//! short batches interleaved with other work would let the writer drain the ring in
//! between and report the cost of a push into a ring with room, a few microseconds.
//!
//! ```text
//! cargo bench --bench closed_loop       # criterion, then a median table
//! cargo test --bench closed_loop        # each case once, as a smoke test
//! ```

mod common;

use std::hint::black_box;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use hilbench::Bench;
use hilbench::LoadedScenario;
use hilbench::RunOptions;
use hilbench::Scenario;
use hilbench::SimClock;
use hilbench::firmware_sim::util::time::SimTime;

/// Simulated time each instance runs before it is measured (ms).
const SETTLE_MS: u64 = 3000;
/// Measured ticks an instance serves before it is replaced (20 s at 1 kHz).
const TICKS_PER_BENCH: u64 = 20_000;

/// A steady-state bench that is replaced after [`TICKS_PER_BENCH`] ticks.
struct Steady {
    loaded: LoadedScenario,
    out: Option<PathBuf>,
    bench: Option<Bench<SimClock>>,
    ticks_left: u64,
}

fn settled(loaded: &LoadedScenario, out: Option<&Path>) -> Bench<SimClock> {
    let opts = RunOptions {
        out: out.map(Path::to_path_buf),
        ..RunOptions::default()
    };
    let mut b = Bench::simulated(loaded, &opts).unwrap_or_else(|e| panic!("bench: {e}"));
    b.run_until(SimTime::from_millis(SETTLE_MS), None)
        .unwrap_or_else(|e| panic!("run to steady state: {e}"));
    b
}

/// Panics unless the tool is in contact, aligned within 1 deg and unfaulted.
fn check_regime(b: &Bench<SimClock>, what: &str) {
    let c = b.rig().truth().contact;
    assert!(c.in_contact, "{what}: the tool must be in contact");
    assert!(
        c.misalignment_rad < 1f64.to_radians(),
        "{what}: the tool must stay aligned, misalignment {} deg",
        c.misalignment_rad.to_degrees()
    );
    assert!(
        b.controller().fault().is_none(),
        "{what}: the controller must not fault: {:?}",
        b.controller().fault()
    );
}

impl Steady {
    fn new(loaded: &LoadedScenario, out: Option<PathBuf>) -> Steady {
        Steady {
            loaded: loaded.clone(),
            out,
            bench: None,
            ticks_left: 0,
        }
    }

    /// Finishes the current instance (so its recording is closed) and builds a fresh one.
    fn renew(&mut self) {
        if let Some(b) = self.bench.take() {
            let report = b.finish("bench instance replaced");
            assert!(report.errors.is_empty(), "{:?}", report.errors);
        }
        self.bench = Some(settled(&self.loaded, self.out.as_deref()));
        self.ticks_left = TICKS_PER_BENCH;
    }

    /// Times `iters` ticks, renewing the instance outside the timed region when needed.
    fn time(&mut self, iters: u64) -> Duration {
        let mut total = Duration::ZERO;
        let mut left = iters;
        while left > 0 {
            if self.ticks_left == 0 || self.bench.is_none() {
                self.renew();
            }
            let n = left.min(self.ticks_left);
            let Some(b) = self.bench.as_mut() else {
                unreachable!("renewed above")
            };
            let start = Instant::now();
            for _ in 0..n {
                let _ = black_box(b.step());
            }
            total += start.elapsed();
            left -= n;
            self.ticks_left -= n;
        }
        total
    }

    fn done(mut self) {
        if let Some(b) = self.bench.take() {
            let report = b.finish("bench done");
            assert!(report.errors.is_empty(), "{:?}", report.errors);
        }
        if let Some(p) = &self.out {
            let _ = std::fs::remove_file(p);
        }
    }
}

fn bench_closed_loop(c: &mut Criterion) {
    let loaded = Scenario::resolve("bottle").unwrap_or_else(|e| panic!("bottle: {e}"));
    let path = std::env::temp_dir().join(format!(
        "hilbench-bench-closed-loop-{}.mcap",
        std::process::id()
    ));

    // The longest an instance serves must stay in the regime named.
    let mut probe = settled(&loaded, None);
    check_regime(&probe, "after settling");
    for _ in 0..TICKS_PER_BENCH {
        if let Err(e) = probe.step() {
            panic!("step: {e}");
        }
    }
    check_regime(&probe, "after the ticks an instance serves");
    drop(probe);

    let mut g = c.benchmark_group("closed_loop_tick");
    for (name, out) in [
        ("bottle/recording_off", None),
        ("bottle/recording_on", Some(path.clone())),
    ] {
        let mut steady = Steady::new(&loaded, out);
        g.bench_function(name, |b| b.iter_custom(|iters| steady.time(iters)));
        if let Some(b) = &steady.bench {
            check_regime(b, name);
        }
        steady.done();
    }
    g.finish();

    if common::is_bench_run() {
        let mut off = Steady::new(&loaded, None);
        let mut on = Steady::new(&loaded, Some(path.clone()));
        let mut routines: Vec<(&str, common::Timed<'_>)> = vec![
            (
                "bottle tick, recording off",
                Box::new(|iters| off.time(iters)),
            ),
            (
                "bottle tick, recording on",
                Box::new(|iters| on.time(iters)),
            ),
        ];
        common::print_medians(
            "closed_loop_tick",
            &mut routines,
            common::Sampling::SUSTAINED,
        );
        drop(routines);
        off.done();
        on.done();
    }
    let _ = std::fs::remove_file(&path);
}

criterion_group! {
    name = benches;
    config = common::short_criterion();
    targets = bench_closed_loop
}
criterion_main!(benches);
