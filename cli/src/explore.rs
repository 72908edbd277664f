//! `hilbench explore`: simulation testing. Each seed of `--seeds` draws a perturbed scenario
//! and a random fault schedule ([`hilbench::session::explore`]) and runs it with the safety
//! invariants checked on every tick; a seed that breaks one is shrunk and written, with its
//! recording, to `--out`.

use std::path::{Path, PathBuf};
use std::str::FromStr;

use anyhow::Context;
use hilbench::LoadedScenario;
use hilbench::session::explore::{self, Case, CaseResult, Config};

use crate::batch::{BatchArgs, Cell, CellVerdict};

/// A range of seeds: `A..B` (B left out) or `A..=B`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SeedRange {
    first: u64,
    last: u64,
}

impl FromStr for SeedRange {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("{s:?}: expected seeds as A..B (B left out) or A..=B, e.g. 1..10001");
        let (a, b, inclusive) = if let Some((a, b)) = s.split_once("..=") {
            (a, b, true)
        } else if let Some((a, b)) = s.split_once("..") {
            (a, b, false)
        } else {
            return Err(bad());
        };
        let a: u64 = a.trim().parse().map_err(|_| bad())?;
        let b: u64 = b.trim().parse().map_err(|_| bad())?;
        let last = if inclusive {
            b
        } else {
            b.checked_sub(1).ok_or_else(bad)?
        };
        if last < a {
            return Err(format!("{s:?}: the range holds no seed"));
        }
        if last - a >= 100_000_000 {
            return Err(format!("{s:?}: at most 10^8 seeds in one batch"));
        }
        Ok(SeedRange { first: a, last })
    }
}

/// Arguments of `hilbench explore`.
#[derive(Debug, clap::Args)]
pub struct ExploreArgs {
    /// Built-in scenario name or path to a scenario TOML: the base each seed perturbs (its
    /// own `[[faults]]` are replaced by the seed's).
    #[arg(default_value = hilbench::DEFAULT_SCENARIO)]
    scenario: String,
    /// The seeds: `A..B` (B left out) or `A..=B`.
    #[arg(long, value_name = "A..B", default_value = "1..101")]
    seeds: SeedRange,
    /// The most faults a seed's schedule has (each seed draws 0 to this many).
    #[arg(long, value_name = "N", default_value_t = 3, value_parser = clap::value_parser!(u8).range(0..=16))]
    max_faults: u8,
    /// Keep the scenario's start, surface, sensor noise, gains and sensor: draw only the
    /// fault schedule.
    #[arg(long)]
    no_perturb: bool,
    /// Record every seed and check its recording too (finished, nothing dropped, the frame
    /// counters equal to its /can/tx and /can/rx); slower. Without it a failing seed is
    /// recorded when it is written out.
    #[arg(long)]
    record: bool,
    /// Write each failing seed here: SEED.toml (shrunk), SEED-drawn.toml (as drawn) and
    /// SEED.mcap (the shrunk case's recording).
    #[arg(long, value_name = "DIR", default_value = "explore-failures")]
    out: PathBuf,
    /// Do not shrink a failing seed.
    #[arg(long)]
    no_shrink: bool,
    /// Write every seed's case to `--out` as SEED-drawn.toml, not only the failing ones'
    /// (to rerun or plot a seed that held: `hilbench run DIR/seed-N-drawn.toml`).
    #[arg(long)]
    keep_all: bool,
    /// Jobs, shards and the JUnit, CSV and JSON result files, as every batch has them.
    #[command(flatten)]
    batch: BatchArgs,
}

/// Runs the seeds through the batch runner; the exit status: 0 when every seed held every
/// invariant, 1 otherwise, 3 when a signal stopped it.
pub fn explore(args: &ExploreArgs) -> anyhow::Result<u8> {
    let base = hilbench::Scenario::resolve(&args.scenario)?;
    let cfg = Config {
        max_faults: usize::from(args.max_faults),
        perturb: !args.no_perturb,
    };
    let mut flags = String::new();
    if args.max_faults != 3 {
        flags.push_str(&format!(" --max-faults {}", args.max_faults));
    }
    if args.no_perturb {
        flags.push_str(" --no-perturb");
    }
    if args.record {
        flags.push_str(" --record");
    }
    let cells: Vec<Cell<u64>> = (args.seeds.first..=args.seeds.last)
        .map(|seed| Cell {
            id: format!("seed={seed}"),
            reproduce: format!(
                "hilbench explore {} --seeds {seed}..={seed}{flags}",
                args.scenario
            ),
            payload: seed,
        })
        .collect();
    let scratch = std::env::temp_dir().join(format!("hilbench-explore-{}", std::process::id()));
    if args.record {
        std::fs::create_dir_all(&scratch)
            .with_context(|| format!("creating {}", scratch.display()))?;
    }
    crate::output::errln!(
        "hilbench: explore {}: seeds {}..={}, up to {} fault(s) each, {}, recording {}",
        args.scenario,
        args.seeds.first,
        args.seeds.last,
        args.max_faults,
        if args.no_perturb {
            "scenario as it is"
        } else {
            "perturbed in the property tests' envelope"
        },
        if args.record {
            "every seed"
        } else {
            "off (a failing seed is recorded)"
        }
    );
    let name = format!("explore {}", args.scenario);
    let status = crate::batch::run(
        &name,
        "seed",
        &cells,
        &args.batch,
        &crate::signals::STOP,
        |c| match run_seed(&base, c.payload, &cfg, args, &scratch) {
            Ok(v) => v,
            Err(e) => CellVerdict {
                pass: false,
                failed: vec!["error".into()],
                failure: Some(format!("{e:#}")),
                columns: Vec::new(),
            },
        },
    );
    if args.record {
        let _ignored = std::fs::remove_dir_all(&scratch);
    }
    status
}

fn run_seed(
    base: &LoadedScenario,
    seed: u64,
    cfg: &Config,
    args: &ExploreArgs,
    scratch: &Path,
) -> anyhow::Result<CellVerdict> {
    let case = explore::draw(&base.scenario, seed, cfg);
    let loaded = explore::case_scenario(base, &case).map_err(|e| anyhow::anyhow!("{e}"))?;
    let rec = args
        .record
        .then(|| scratch.join(format!("seed-{seed}.mcap")));
    let mut result = explore::run_case(&loaded, rec.clone(), None);
    if let Some(path) = &rec {
        check_recording(path, &mut result);
        let _ignored = std::fs::remove_file(path);
    }
    let mut columns = columns(&case, &result);
    let drawn_toml = args.out.join(format!("seed-{seed}-drawn.toml"));
    if args.keep_all || !result.invariants.held() {
        std::fs::create_dir_all(&args.out)
            .with_context(|| format!("creating {}", args.out.display()))?;
        write(&drawn_toml, &loaded.text)?;
    }
    let Some(first) = result.invariants.first().cloned() else {
        return Ok(CellVerdict {
            pass: true,
            failed: Vec::new(),
            failure: None,
            columns,
        });
    };
    // A violation: shrink it, write the smaller case and its recording.
    let (small, how) = if args.no_shrink {
        (case.clone(), "not shrunk (--no-shrink)".to_string())
    } else {
        let s = explore::shrink(base, &case, first.invariant, None);
        let how = format!(
            "shrunk in {} runs ({} steps) from {} to {} fault(s)",
            s.runs,
            s.steps,
            case.faults.len(),
            s.case.faults.len()
        );
        (s.case, how)
    };
    let small_loaded = explore::case_scenario(base, &small).map_err(|e| anyhow::anyhow!("{e}"))?;
    let toml = args.out.join(format!("seed-{seed}.toml"));
    write(&toml, &small_loaded.text)?;
    let mcap = args.out.join(format!("seed-{seed}.mcap"));
    let mut again = explore::run_case(&small_loaded, Some(mcap.clone()), None);
    check_recording(&mcap, &mut again);
    let reproduces = again
        .invariants
        .violations
        .iter()
        .any(|v| v.invariant == first.invariant);
    columns.push(("shrunk_faults".into(), small.faults.len().to_string()));
    let mut failed: Vec<String> = Vec::new();
    for v in &result.invariants.violations {
        if !failed.iter().any(|f| f == v.invariant) {
            failed.push(v.invariant.to_string());
        }
    }
    Ok(CellVerdict {
        pass: false,
        failed,
        failure: Some(format!(
            "{} at {:.4} s: {} ({} violation(s) in all); {how}; {}: hilbench run {} --invariants \
             (recording {})",
            first.invariant,
            first.at_s,
            first.detail,
            result.invariants.total,
            if reproduces {
                "reproduce with"
            } else {
                "the shrunk case did NOT reproduce it; the drawn case is"
            },
            if reproduces { &toml } else { &drawn_toml }.display(),
            mcap.display()
        )),
        columns,
    })
}

/// The recording at `path` must be finished and whole; what is wrong is a violation.
fn check_recording(path: &Path, result: &mut CaseResult) {
    let problem = match std::fs::read(path) {
        Err(e) => Some(format!("cannot read {}: {e}", path.display())),
        Ok(bytes) => match hilbench::record::scan_recording(&bytes, |_| {}) {
            Err(e) => Some(format!("{}: {e}", path.display())),
            Ok(scan) if !scan.finished() => Some(format!(
                "{}: not finished ({:?})",
                path.display(),
                scan.tail
            )),
            Ok(_) => None,
        },
    };
    if let Some(p) = problem {
        result.invariants.push("recording_complete", 0.0, p);
    }
}

fn write(path: &Path, text: &str) -> anyhow::Result<()> {
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// A seed's row: what it drew and what came of it.
fn columns(case: &Case, r: &CaseResult) -> Vec<(String, String)> {
    let p = &case.perturbation;
    let surface = p.surface.as_ref().map_or("base".to_string(), |(s, _)| {
        match s {
            explore::SurfaceDraw::Plane => "plane",
            explore::SurfaceDraw::Sphere { .. } => "sphere",
            explore::SurfaceDraw::Cylinder { .. } => "cylinder",
            explore::SurfaceDraw::Superquadric { .. } => "superquadric",
        }
        .to_string()
    });
    let kinds: Vec<&str> = case.faults.iter().map(|f| f.kind.as_str()).collect();
    vec![
        ("surface".into(), surface),
        (
            "sensor".into(),
            p.sensor
                .map_or("base".to_string(), |k| format!("{k:?}").to_lowercase()),
        ),
        (
            "faults".into(),
            if kinds.is_empty() {
                "-".into()
            } else {
                kinds.join("+")
            },
        ),
        ("started".into(), r.faults_started.to_string()),
        ("latched".into(), r.latched.unwrap_or("-").to_string()),
        (
            "criteria".into(),
            if r.criteria_failed.is_empty() {
                "pass".into()
            } else {
                r.criteria_failed.join("+")
            },
        ),
        ("ticks".into(), r.invariants.ticks_checked.to_string()),
        (
            "invariants".into(),
            if r.invariants.held() {
                "held".into()
            } else {
                format!("{} broken", r.invariants.total)
            },
        ),
    ]
}

#[cfg(test)]
mod tests {
    use super::SeedRange;

    #[test]
    fn seed_ranges_parse_and_refuse() {
        assert_eq!(
            "1..10001".parse::<SeedRange>(),
            Ok(SeedRange {
                first: 1,
                last: 10000
            })
        );
        assert_eq!(
            "5..=5".parse::<SeedRange>(),
            Ok(SeedRange { first: 5, last: 5 })
        );
        for bad in ["", "5", "a..b", "5..5", "9..3", "0..0", "-1..3"] {
            assert!(bad.parse::<SeedRange>().is_err(), "{bad}");
        }
    }
}
