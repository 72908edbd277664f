//! Helpers shared by the benches: short criterion defaults and the median table each bench
//! prints after criterion's own report.
//!
//! Criterion reports a confidence interval around its slope estimate; the README quotes one
//! median per routine, so after criterion is done (and only under `cargo bench`, not under
//! `cargo test --benches`) each bench times its routines again in interleaved batches, so that
//! a change of machine load hits all routines of a table alike, and prints the medians.

// Each bench uses a subset of these.
#![allow(dead_code)]

use std::time::{Duration, Instant};

use criterion::Criterion;

/// Criterion with short defaults (1 s warm-up, 2 s measurement); `--warm-up-time`,
/// `--measurement-time`, `--sample-size` etc. on the command line still override them,
/// because `criterion_group!` applies the arguments after this configuration.
///
/// Plots are off unless `HILBENCH_BENCH_PLOTS=1` is set: with the plotters backend they
/// cost about 5 s per routine on the 2-core machine, more than the measurement itself.
/// Criterion's estimates still go to `target/criterion/`.
pub fn short_criterion() -> Criterion {
    let c = Criterion::default()
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(2));
    if std::env::var_os("HILBENCH_BENCH_PLOTS").is_some_and(|v| v == "1") {
        c
    } else {
        c.without_plots()
    }
}

/// True under `cargo bench` (which passes `--bench`), false under `cargo test --benches`,
/// where criterion runs every routine once and the median tables are skipped.
pub fn is_bench_run() -> bool {
    std::env::args().any(|a| a == "--bench")
}

/// A routine for [`medians`]: runs `iters` iterations and returns the time they took (like
/// criterion's `iter_custom`), so a routine can keep set-up work out of its figure.
pub type Timed<'a> = Box<dyn FnMut(u64) -> Duration + 'a>;

/// A [`Timed`] routine that times `iters` calls of `f` with one `Instant` around them.
pub fn timed<'a>(mut f: impl FnMut() + 'a) -> Timed<'a> {
    Box::new(move |iters| {
        let start = Instant::now();
        for _ in 0..iters {
            f();
        }
        start.elapsed()
    })
}

/// How [`medians`] samples.
#[derive(Debug, Clone, Copy)]
pub struct Sampling {
    /// Interleaved samples per routine (odd, so the median is one of them).
    pub samples: usize,
    /// Target duration of one sample (one batch of calls of one routine).
    pub batch: Duration,
    /// Sample the routines in turn (true), or take all samples of one routine before the
    /// next (false: for routines with a background thread, such as the recorder's writer,
    /// that would otherwise catch up while the other routines run).
    pub interleaved: bool,
}

impl Sampling {
    /// For routines of nanoseconds to microseconds: 51 batches of about 2 ms each.
    pub const FAST: Sampling = Sampling {
        samples: 51,
        batch: Duration::from_millis(2),
        interleaved: true,
    };

    /// For whole runs (milliseconds and more): 7 samples of one call each.
    pub const SLOW: Sampling = Sampling {
        samples: 7,
        batch: Duration::ZERO,
        interleaved: true,
    };

    /// For ticks of the whole loop: 11 consecutive batches of about 200 ms per routine, so
    /// a recording routine is measured at the pace its writer thread sustains.
    pub const SUSTAINED: Sampling = Sampling {
        samples: 11,
        batch: Duration::from_millis(200),
        interleaved: false,
    };
}

/// Median time per call (seconds) of each routine: the batch size of each is calibrated to
/// `sampling.batch` first (at least one call), then the routines are sampled, in turn or
/// one after the other as `sampling.interleaved` says.
pub fn medians(routines: &mut [(&str, Timed<'_>)], sampling: Sampling) -> Vec<f64> {
    fn calibrate(r: &mut Timed<'_>, target: Duration) -> u64 {
        // One warm call, then grow the batch until it takes at least the target.
        let mut n = 1u64;
        let mut t = r(1);
        while t < target && n < 1 << 30 {
            n *= 2;
            t = r(n);
        }
        n
    }
    let mut times = vec![Vec::with_capacity(sampling.samples); routines.len()];
    if sampling.interleaved {
        let batch: Vec<u64> = routines
            .iter_mut()
            .map(|(_, r)| calibrate(r, sampling.batch))
            .collect();
        for _ in 0..sampling.samples {
            for ((column, (_, r)), n) in times.iter_mut().zip(routines.iter_mut()).zip(&batch) {
                column.push(r(*n).as_secs_f64() / *n as f64);
            }
        }
    } else {
        for (column, (_, r)) in times.iter_mut().zip(routines.iter_mut()) {
            let n = calibrate(r, sampling.batch);
            for _ in 0..sampling.samples {
                column.push(r(n).as_secs_f64() / n as f64);
            }
        }
    }
    times
        .into_iter()
        .map(|mut column| {
            column.sort_by(f64::total_cmp);
            column[column.len() / 2]
        })
        .collect()
}

/// A time in the unit that suits it (ns, us, ms or s).
pub fn format_secs(secs: f64) -> String {
    if secs < 1e-6 {
        format!("{:.1} ns", secs * 1e9)
    } else if secs < 1e-3 {
        format!("{:.2} us", secs * 1e6)
    } else if secs < 1.0 {
        format!("{:.2} ms", secs * 1e3)
    } else {
        format!("{secs:.2} s")
    }
}

/// Times `routines` with [`medians`] and prints one line per routine under `title`.
pub fn print_medians(title: &str, routines: &mut [(&str, Timed<'_>)], sampling: Sampling) {
    let m = medians(routines, sampling);
    println!();
    println!(
        "{title}: median time per call ({} {} samples per routine)",
        sampling.samples,
        if sampling.interleaved {
            "interleaved"
        } else {
            "consecutive"
        }
    );
    let width = routines.iter().map(|(n, _)| n.len()).max().unwrap_or(0);
    for ((name, _), secs) in routines.iter().zip(m) {
        println!("  {name:<width$}  {:>10}", format_secs(secs));
    }
}
