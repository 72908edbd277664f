//! `hilbench sweep`: one scenario run over a grid (or random points) of values of some of its
//! keys, each cell on the simulated clock with recording off and judged by the scenario's
//! own acceptance criteria, through the shared batch runner ([`crate::batch`]).
//!
//! Each cell's values are set in the scenario's TOML and the result is loaded again through
//! the scenario loader ([`hilbench::session::scenario::overrides`]), so a key the scenario
//! has no place for, or a value out of its bounds, is the loader's error, said before any
//! cell runs. Each cell reruns alone with the `hilbench run ... --set KEY=VALUE` its table
//! row, JUnit failure and CSV row name.

use std::path::PathBuf;

use anyhow::{Context, bail, ensure};
use hilbench::RunOptions;
use hilbench::Scenario;
use hilbench::firmware_sim::util::rng::Rng;
use hilbench::session::scenario::overrides::{self, Override};
use hilbench::session::summary::{RunVerdict, Summary};

use crate::batch::{self, BatchArgs, Cell, CellVerdict};

/// The most cells one sweep may have.
const MAX_CELLS: usize = 1_000_000;

/// Significant digits a grid value is rounded to (so `0:1:11` gives 0.3, not
/// 0.30000000000000004), and a random draw.
const GRID_DIGITS: usize = 12;
const RANDOM_DIGITS: usize = 6;

/// `hilbench sweep`.
#[derive(Debug, clap::Args)]
pub struct SweepArgs {
    /// A built-in scenario name (see `hilbench scenarios`) or a path to a scenario .toml file.
    pub scenario: String,
    /// A key to sweep and its range: KEY=A:B:N is N evenly spaced values from A to B
    /// inclusive (policy.f_dz_n=3:7:5, seed=1:8:8, start.tilt_deg[1]=-15:-5:3). Several give
    /// the grid of every combination, the last varying fastest. With --random: KEY=A:B.
    #[arg(long = "param", value_name = "KEY=A:B:N", required = true)]
    pub params: Vec<Param>,
    /// Instead of the grid, N points drawn uniformly within the ranges (integer keys such as
    /// `seed` get whole numbers from A to B), reproducibly from --seed.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
    pub random: Option<u32>,
    /// Seed of the --random draws (default 1). The scenario's own seed is a key like any
    /// other: --param seed=1:8:8 or --set seed=3.
    #[arg(long, value_name = "S", requires = "random")]
    pub seed: Option<u64>,
    /// Set KEY to VALUE in every cell (repeatable), as `run --set` does.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<Override>,
    /// Override the scenario's duration (seconds) in every cell, as `run --duration` does.
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// Keep a recording of every failed cell in DIR (the cell run again with recording on,
    /// `cell-INDEX-ID.mcap`).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub batch: BatchArgs,
}

/// One `--param`: a key and its range.
#[derive(Debug, Clone, PartialEq)]
pub struct Param {
    /// The dotted scenario key.
    pub key: String,
    /// One end of the range.
    pub from: f64,
    /// The other end.
    pub to: f64,
    /// How many values (not with --random).
    pub count: Option<usize>,
}

impl std::str::FromStr for Param {
    type Err = String;
    fn from_str(text: &str) -> Result<Param, String> {
        let shown = crate::output::escape_controls(text);
        let usage = "expected KEY=A:B:N (N evenly spaced values from A to B), or KEY=A:B \
                     with --random";
        let (key, range) = text
            .split_once('=')
            .ok_or_else(|| format!("`{shown}`: {usage}"))?;
        let key = key.trim();
        // The key's syntax is checked as --set checks it.
        Override::parse(&format!("{key}=0")).map_err(|e| e.to_string())?;
        let parts: Vec<&str> = range.split(':').map(str::trim).collect();
        if !(2..=3).contains(&parts.len()) {
            return Err(format!("`{shown}`: {usage}"));
        }
        let number = |s: &str| {
            s.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| format!("`{shown}`: `{s}` is not a finite number; {usage}"))
        };
        let (from, to) = (number(parts[0])?, number(parts[1])?);
        let count = match parts.get(2) {
            None => None,
            Some(n) => {
                let n: usize = n
                    .parse()
                    .map_err(|_| format!("`{shown}`: N = `{n}` is not a whole number; {usage}"))?;
                if n == 0 {
                    return Err(format!("`{shown}`: N = 0 values; N is at least 1"));
                }
                if n == 1 && from != to {
                    return Err(format!(
                        "`{shown}`: N = 1 gives one value, but A and B differ: write \
                         {key}={}:{}:1, or give N >= 2",
                        parts[0], parts[0]
                    ));
                }
                Some(n)
            }
        };
        Ok(Param {
            key: key.to_string(),
            from,
            to,
            count,
        })
    }
}

/// `x` rounded to `digits` significant digits.
fn significant(x: f64, digits: usize) -> f64 {
    if x == 0.0 || !x.is_finite() {
        return x;
    }
    format!("{:.*e}", digits - 1, x).parse().unwrap_or(x)
}

/// Whether a key holds an integer in the scenario (`seed`, `bus.latency_ticks`), a float, or
/// something a sweep cannot take.
fn integer_key(base: &hilbench::LoadedScenario, key: &str) -> anyhow::Result<bool> {
    match overrides::current_value(base, key)? {
        Some(toml::Value::Integer(_)) => Ok(true),
        // An optional key left unset, or not a key at all: the loader says which below.
        None | Some(toml::Value::Float(_)) => Ok(false),
        Some(toml::Value::Array(a)) => bail!(
            "--param {key}: {key} is an array of {} elements; sweep one element, e.g. \
             --param '{key}[0]=A:B:N'",
            a.len()
        ),
        Some(other) => bail!(
            "--param {key}: {key} is {} ({}), not a number; --param sweeps numbers (--set \
             sets any value)",
            overrides::kind(&other),
            other
        ),
    }
}

/// The values of `p` on a grid.
fn grid_values(p: &Param, integer: bool, n: usize) -> anyhow::Result<Vec<f64>> {
    let mut values = Vec::with_capacity(n);
    for i in 0..n {
        let v = if i + 1 == n {
            p.to
        } else {
            p.from + (p.to - p.from) * i as f64 / (n - 1).max(1) as f64
        };
        let v = significant(v, GRID_DIGITS);
        ensure!(
            !integer || v.fract() == 0.0,
            "--param {}={}:{}:{n}: {} takes whole numbers, and value {} of the {n} is {}: choose \
             A, B and N so that (B - A) / (N - 1) is whole",
            p.key,
            overrides::number_text(p.from),
            overrides::number_text(p.to),
            p.key,
            i + 1,
            overrides::number_text(v)
        );
        if let Some(same) = values.iter().position(|&w| w == v) {
            bail!(
                "--param {}: values {} and {} of the {n} are both {}: give fewer values or a \
                 wider range",
                p.key,
                same + 1,
                i + 1,
                overrides::number_text(v)
            );
        }
        values.push(v);
    }
    Ok(values)
}

/// One draw of `p` from `rng`.
fn draw(p: &Param, integer: bool, rng: &mut Rng) -> f64 {
    let (lo, hi) = (p.from.min(p.to), p.from.max(p.to));
    if integer {
        let (lo, hi) = (lo.ceil(), hi.floor());
        (lo + (rng.uniform() * (hi - lo + 1.0)).floor()).min(hi)
    } else {
        significant(rng.uniform_range(lo, hi), RANDOM_DIGITS)
    }
}

/// The points of the sweep, each one value per `--param`, in cell order.
fn points(args: &SweepArgs, integer: &[bool]) -> anyhow::Result<Vec<Vec<f64>>> {
    if let Some(n) = args.random {
        for (p, &int) in args.params.iter().zip(integer) {
            ensure!(
                p.count.is_none(),
                "--param {}: with --random give KEY=A:B (the points are drawn, not spaced)",
                p.key
            );
            ensure!(
                !int || p.from.min(p.to).ceil() <= p.from.max(p.to).floor(),
                "--param {}: {} takes whole numbers and there are none from {} to {}",
                p.key,
                p.key,
                overrides::number_text(p.from),
                overrides::number_text(p.to)
            );
        }
        ensure!(
            n as usize <= MAX_CELLS,
            "--random {n}: at most {MAX_CELLS} cells"
        );
        let mut rng = Rng::seed_from_u64(args.seed.unwrap_or(1));
        return Ok((0..n)
            .map(|_| {
                args.params
                    .iter()
                    .zip(integer)
                    .map(|(p, &int)| draw(p, int, &mut rng))
                    .collect()
            })
            .collect());
    }
    let mut axes = Vec::new();
    let mut total: usize = 1;
    for (p, &int) in args.params.iter().zip(integer) {
        let Some(n) = p.count else {
            bail!(
                "--param {}: give KEY=A:B:N (N values from A to B), or draw points with --random",
                p.key
            );
        };
        total = total
            .checked_mul(n)
            .filter(|&t| t <= MAX_CELLS)
            .with_context(|| format!("the grid has more than {MAX_CELLS} cells"))?;
        axes.push(grid_values(p, int, n)?);
    }
    Ok((0..total)
        .map(|mut index| {
            let mut point = vec![0.0; axes.len()];
            for (k, axis) in axes.iter().enumerate().rev() {
                point[k] = axis[index % axis.len()];
                index /= axis.len();
            }
            point
        })
        .collect())
}

/// `arg` as a POSIX shell reads it back: bare when it is safe, else in single quotes.
pub fn shell_quote(arg: &str) -> String {
    let safe = !arg.is_empty()
        && arg
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "_-./=:,+@%^".contains(c));
    if safe {
        arg.to_string()
    } else {
        format!("'{}'", arg.replace('\'', "'\\''"))
    }
}

/// What a sweep cell runs: its place in the batch and its overrides (the `--set` ones first).
#[derive(Debug, Clone)]
pub struct SweepCell {
    index: usize,
    overrides: Vec<Override>,
}

/// `hilbench sweep`: the exit status of the batch.
pub fn sweep(args: &SweepArgs) -> anyhow::Result<u8> {
    if let Some(d) = args.duration {
        ensure!(
            d.is_finite() && d > 0.0 && d <= 3600.0,
            "--duration {}: expected seconds in (0, 3600]",
            crate::short(d)
        );
    }
    let base = Scenario::resolve(&args.scenario)?;
    // The fixed keys first: the swept keys' types are the scenario's with them set.
    let with_sets = overrides::apply(&base, &args.sets)?;
    let mut keys = std::collections::BTreeSet::new();
    for p in &args.params {
        ensure!(
            keys.insert(p.key.as_str()),
            "--param {} is given twice: one range per key",
            p.key
        );
        ensure!(
            !args.sets.iter().any(|s| s.key == p.key),
            "{} is both --set and --param: drop one",
            p.key
        );
    }
    if args.duration.is_some() {
        ensure!(
            !keys.contains("duration_s") && !args.sets.iter().any(|s| s.key == "duration_s"),
            "--duration and the key duration_s both set the duration: drop one"
        );
    }
    let integer: Vec<bool> = args
        .params
        .iter()
        .map(|p| integer_key(&with_sets, &p.key))
        .collect::<anyhow::Result<_>>()?;
    let points = points(args, &integer)?;
    let mut cells = Vec::with_capacity(points.len());
    for (index, point) in points.iter().enumerate() {
        let mut overrides = args.sets.clone();
        let mut id = Vec::new();
        if args.random.is_some() {
            id.push(format!("draw={index}"));
        }
        for ((p, &v), &int) in args.params.iter().zip(point).zip(&integer) {
            let o = if int {
                Override {
                    key: p.key.clone(),
                    value: toml::Value::Integer(v as i64),
                }
            } else {
                Override::number(&p.key, v)
            };
            id.push(o.to_arg());
            overrides.push(o);
        }
        let id = id.join(",");
        // Every cell loads before any runs: a bad key or value is said now, with its cell.
        overrides::apply(&base, &overrides).with_context(|| format!("cell {index} ({id})"))?;
        let mut command = vec![
            "hilbench".to_string(),
            "run".into(),
            shell_quote(&args.scenario),
            "--no-record".into(),
        ];
        if let Some(d) = args.duration {
            command.push(format!("--duration {}", overrides::number_text(d)));
        }
        for o in &overrides {
            command.push(format!("--set {}", shell_quote(&o.to_arg())));
        }
        cells.push(Cell {
            id,
            reproduce: command.join(" "),
            payload: SweepCell { index, overrides },
        });
    }
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("--out {}: cannot create the folder", dir.display()))?;
    }
    let name = format!("sweep {}", base.scenario.name);
    let swept: Vec<String> = args.params.iter().map(|p| p.key.clone()).collect();
    batch::run(
        &name,
        "cell",
        &cells,
        &args.batch,
        &crate::signals::STOP,
        |cell: &Cell<SweepCell>| run_cell(&base, args, &swept, cell),
    )
}

/// One cell: the scenario with its overrides, simulated with recording off and judged; a
/// failed cell runs again with recording on when `--out` asks for it.
fn run_cell(
    base: &hilbench::LoadedScenario,
    args: &SweepArgs,
    swept: &[String],
    cell: &Cell<SweepCell>,
) -> CellVerdict {
    let mut columns: Vec<(String, String)> = swept
        .iter()
        .zip(cell.payload.overrides.iter().skip(args.sets.len()))
        .map(|(k, o)| (k.clone(), o.value_text()))
        .collect();
    let not_run = |mut columns: Vec<(String, String)>, e: String| {
        columns.extend(FIGURES.iter().map(|n| (n.to_string(), String::new())));
        CellVerdict {
            pass: false,
            failed: vec!["error".into()],
            failure: Some(format!("not run: {}", crate::output::escape_controls(&e))),
            columns,
        }
    };
    let loaded = match overrides::apply(base, &cell.payload.overrides) {
        Ok(l) => l,
        Err(e) => return not_run(columns, e.to_string()),
    };
    let options = |out: Option<PathBuf>| RunOptions {
        out,
        duration_s: args.duration,
        stop: Some(&crate::signals::STOP),
        no_task_wall_timing: true,
        ..RunOptions::default()
    };
    let report = match hilbench::run(&loaded, &options(None)) {
        Ok(r) => r,
        Err(e) => return not_run(columns, crate::output::error_line(&e.into())),
    };
    let s = &report.summary;
    columns.extend(figures(s));
    let mut verdict = verdict_of(s);
    if let Some(dir) = &args.out {
        let recording = if verdict.pass {
            String::new()
        } else {
            let path = dir.join(format!(
                "cell-{:04}-{}.mcap",
                cell.payload.index,
                file_safe(&cell.id)
            ));
            match hilbench::run(&loaded, &options(Some(path.clone()))) {
                Ok(_) => path.display().to_string(),
                Err(e) => format!("not recorded: {e}"),
            }
        };
        columns.push(("recording".into(), recording));
    }
    verdict.columns = columns;
    verdict
}

/// The headline figures each cell reports, by column name.
const FIGURES: [&str; 5] = [
    "contact_s",
    "aligned_s",
    "final_mis_deg",
    "fz_error",
    "force_pp_n",
];

/// The headline figures of a run: first contact, alignment, the final misalignment and F_z
/// error, the sustained force oscillation in the hold window (`never` for an event that did
/// not happen, `none` for a figure without data).
fn figures(s: &Summary) -> Vec<(String, String)> {
    let when = |v: Option<f64>| v.map_or("never".to_string(), crate::report::number);
    let values = [
        when(s.time_to_contact_s),
        when(s.time_to_alignment_s),
        s.final_misalignment_deg
            .map_or("none".to_string(), crate::report::number),
        crate::report::number(s.final_fz_error),
        crate::report::number(s.hold.force_pp_n[0].max(s.hold.force_pp_n[1])),
    ];
    FIGURES.iter().map(|n| n.to_string()).zip(values).collect()
}

/// The verdict of a run: each failing criterion with its value and limit.
fn verdict_of(s: &Summary) -> CellVerdict {
    let failing: Vec<_> = s.criteria.iter().filter(|c| !c.pass).collect();
    let mut failed: Vec<String> = failing.iter().map(|c| c.name.to_string()).collect();
    let mut said: Vec<String> = failing
        .iter()
        .map(|c| {
            let value = crate::report::number(c.value);
            if c.compare == "never" {
                format!("{} {value} (must never happen)", c.name)
            } else {
                format!(
                    "{} {value} {} {}",
                    c.name,
                    c.compare,
                    crate::report::number(c.limit)
                )
            }
        })
        .collect();
    if s.verdict == RunVerdict::Interrupted {
        failed.push("interrupted".into());
        said.push("INTERRUPTED by a stop signal".into());
    }
    let pass = s.verdict == RunVerdict::Pass;
    CellVerdict {
        pass,
        failure: (!pass).then(|| said.join("; ")),
        failed,
        columns: Vec::new(),
    }
}

/// `id` as a file name: letters, digits and `._=-` kept, anything else `_`.
fn file_safe(id: &str) -> String {
    id.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "._=-".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn param(text: &str) -> Param {
        text.parse().unwrap()
    }

    #[test]
    fn params_parse_and_refuse_bad_ranges() {
        assert_eq!(
            param("policy.f_dz_n=3:7:5"),
            Param {
                key: "policy.f_dz_n".into(),
                from: 3.0,
                to: 7.0,
                count: Some(5)
            }
        );
        assert_eq!(param("seed=1:9").count, None);
        for (bad, says) in [
            ("policy.f_dz_n", "expected KEY=A:B:N"),
            ("policy.f_dz_n=3", "expected KEY=A:B:N"),
            ("policy.f_dz_n=3:7:0", "N = 0 values"),
            ("policy.f_dz_n=3:7:1", "N = 1 gives one value"),
            ("policy.f_dz_n=3:7:x", "N = `x` is not a whole number"),
            ("policy.f_dz_n=a:7:2", "`a` is not a finite number"),
            ("policy.f_dz_n=inf:7:2", "`inf` is not a finite number"),
            ("policy..f=1:2:2", "not a scenario key"),
        ] {
            let e = bad.parse::<Param>().unwrap_err();
            assert!(e.contains(says), "{bad}: {e}");
        }
    }

    #[test]
    fn grid_values_are_even_rounded_and_whole_where_they_must_be() {
        assert_eq!(grid_values(&param("k=0:1:11"), false, 11).unwrap()[3], 0.3);
        assert_eq!(
            grid_values(&param("k=7:3:3"), false, 3).unwrap(),
            vec![7.0, 5.0, 3.0]
        );
        assert_eq!(
            grid_values(&param("k=1:4:4"), true, 4).unwrap(),
            vec![1.0, 2.0, 3.0, 4.0]
        );
        let e = grid_values(&param("k=1:4:3"), true, 3).unwrap_err();
        assert!(e.to_string().contains("value 2 of the 3 is 2.5"), "{e}");
        let e = grid_values(&param("k=2:2:3"), false, 3).unwrap_err();
        assert!(e.to_string().contains("are both 2"), "{e}");
    }

    #[test]
    fn random_draws_are_reproducible_and_within_range() {
        let p = param("k=1:3");
        let mut a = Rng::seed_from_u64(5);
        let mut b = Rng::seed_from_u64(5);
        let xs: Vec<f64> = (0..200).map(|_| draw(&p, true, &mut a)).collect();
        let ys: Vec<f64> = (0..200).map(|_| draw(&p, true, &mut b)).collect();
        assert_eq!(xs, ys);
        for k in [1.0, 2.0, 3.0] {
            assert!(xs.contains(&k), "{k} drawn");
        }
        assert!(xs.iter().all(|x| (1.0..=3.0).contains(x)));
        let p = param("k=0.5:-0.5");
        let zs: Vec<f64> = (0..200).map(|_| draw(&p, false, &mut a)).collect();
        assert!(zs.iter().all(|x| (-0.5..0.5).contains(x)));
        assert!(zs.iter().any(|&x| x < -0.25) && zs.iter().any(|&x| x > 0.25));
    }

    #[test]
    fn shell_quoting() {
        assert_eq!(shell_quote("bottle"), "bottle");
        assert_eq!(shell_quote("policy.f_dz_n=4"), "policy.f_dz_n=4");
        assert_eq!(
            shell_quote("start.tilt_deg[1]=-10"),
            "'start.tilt_deg[1]=-10'"
        );
        assert_eq!(shell_quote("my file.toml"), "'my file.toml'");
        assert_eq!(shell_quote("it's"), "'it'\\''s'");
        assert_eq!(shell_quote(""), "''");
        assert_eq!(file_safe("a=1,b[0]=2"), "a=1_b_0_=2");
    }
}
