//! `hilbench faults`: the built-in fault matrix against a scenario, one table.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::Context;
use hilbench::Scenario;
use hilbench::session::faults::{MatrixCell, cell_scenario, matrix};
use serde::Serialize;

use crate::output::{errln, outln};

/// Arguments of `hilbench faults`.
#[derive(Debug, clap::Args)]
pub struct FaultsArgs {
    /// Built-in scenario name or path to a scenario TOML (its own `[[faults]]` are replaced
    /// by each cell's).
    #[arg(default_value = hilbench::DEFAULT_SCENARIO)]
    scenario: String,
    /// Run only the cells of this fault kind (`drop`, `ft_stuck`, ...) or group (`bus`,
    /// `sensor`, `arm`, `link`, `host`); repeatable.
    #[arg(long, value_name = "KIND")]
    only: Vec<String>,
    /// Print the results as one JSON object on stdout (the table goes to stderr).
    #[arg(long)]
    json: bool,
    /// Keep each failed cell's recording and scenario TOML in this folder (with --keep-all,
    /// every cell's).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// With --out: keep the recordings of the cells that met their expectation too.
    #[arg(long, requires = "out")]
    keep_all: bool,
    /// Cells run at once (default: every core).
    #[arg(long, value_name = "N")]
    jobs: Option<usize>,
    /// Override the scenario's seed.
    #[arg(long, value_name = "N")]
    seed: Option<u64>,
    /// List the cells and exit.
    #[arg(long)]
    list: bool,
}

/// One cell's result, a row of the table.
#[derive(Debug, Clone, Serialize)]
struct CellResult {
    cell: String,
    kind: &'static str,
    trigger: String,
    expected: String,
    observed: String,
    detection_latency_s: Option<f64>,
    stop_latency_s: Option<f64>,
    peak_speed_after_detection_radps: Option<f64>,
    /// The criteria that failed, `name value (limit)`.
    failed: Vec<String>,
    recording: String,
    met: bool,
    /// The command that reruns this cell alone (with --out, from its kept TOML).
    reproduce: String,
}

fn selected(cell: &MatrixCell, only: &[String]) -> bool {
    only.is_empty()
        || only.iter().any(|o| {
            let group = serde_json::to_value(cell.spec.kind.group()).ok();
            o == cell.spec.kind.as_str()
                || group.as_ref().and_then(|g| g.as_str()) == Some(o.as_str())
        })
}

/// Runs the matrix; the exit status: 0 when every cell met its expectation, 1 otherwise.
pub fn faults(args: &FaultsArgs) -> anyhow::Result<u8> {
    let base = Scenario::resolve(&args.scenario)?;
    let cells: Vec<MatrixCell> = matrix(&base.scenario)
        .into_iter()
        .filter(|c| selected(c, &args.only))
        .collect();
    if cells.is_empty() {
        let kinds: Vec<&str> = hilbench::firmware_sim::fault::FaultKind::ALL
            .iter()
            .map(|k| k.as_str())
            .collect();
        anyhow::bail!(
            "--only {}: no cell of that kind or group; kinds: {}; groups: bus, sensor, arm, link, host",
            args.only.join(","),
            kinds.join(", ")
        );
    }
    if args.list {
        for c in &cells {
            outln!("{:<30} {:<20} {}", c.name, c.spec.kind.as_str(), c.what);
        }
        return Ok(0);
    }
    let scratch = match &args.out {
        Some(dir) => {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            dir.clone()
        }
        None => std::env::temp_dir().join(format!("hilbench-faults-{}", std::process::id())),
    };
    std::fs::create_dir_all(&scratch).with_context(|| format!("creating {}", scratch.display()))?;
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .clamp(1, cells.len());
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<CellResult>>> = Mutex::new(vec![None; cells.len()]);
    let errors: Mutex<Vec<String>> = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..jobs {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(cell) = cells.get(i) else { break };
                    match run_cell(&base, cell, &scratch, args) {
                        Ok(r) => {
                            errln!(
                                "[{}/{}] {} {}",
                                i + 1,
                                cells.len(),
                                r.cell,
                                if r.met { "MET" } else { "MISS" }
                            );
                            results.lock().unwrap_or_else(|e| e.into_inner())[i] = Some(r);
                        }
                        Err(e) => errors
                            .lock()
                            .unwrap_or_else(|e| e.into_inner())
                            .push(format!("{}: {e:#}", cell.name)),
                    }
                }
            });
        }
    });
    if args.out.is_none() {
        let _ignored = std::fs::remove_dir_all(&scratch);
    }
    let errors = errors.into_inner().unwrap_or_else(|e| e.into_inner());
    if let Some(e) = errors.first() {
        anyhow::bail!("{} cell(s) could not run; first: {e}", errors.len());
    }
    let results: Vec<CellResult> = results
        .into_inner()
        .unwrap_or_else(|e| e.into_inner())
        .into_iter()
        .flatten()
        .collect();
    let table = table(&results);
    crate::output::human(args.json, format_args!("{table}"));
    let met = results.iter().filter(|r| r.met).count();
    if args.json {
        let doc = serde_json::json!({
            "scenario": base.origin,
            "cells": results,
            "met": met,
            "total": results.len(),
        });
        outln!("{doc}");
    }
    Ok(if met == results.len() { 0 } else { 1 })
}

fn run_cell(
    base: &hilbench::LoadedScenario,
    cell: &MatrixCell,
    scratch: &Path,
    args: &FaultsArgs,
) -> anyhow::Result<CellResult> {
    let loaded = cell_scenario(base, cell).map_err(|e| anyhow::anyhow!("{e}"))?;
    let toml_path = scratch.join(format!("{}.toml", cell.name));
    let mcap_path = scratch.join(format!("{}.mcap", cell.name));
    let opts = hilbench::RunOptions {
        out: Some(mcap_path.clone()),
        seed: args.seed,
        ..hilbench::RunOptions::default()
    };
    let report = hilbench::run(&loaded, &opts)?;
    let recording = check_recording(&mcap_path);
    let f = report.faults.first();
    let mut failed: Vec<String> = report
        .summary
        .criteria
        .iter()
        .filter(|c| !c.pass)
        .map(|c| {
            format!(
                "{} {} ({} {})",
                c.name,
                num(c.value),
                c.compare,
                num(c.limit)
            )
        })
        .collect();
    if let Err(e) = &recording {
        failed.push(format!("recording: {e}"));
    }
    let met = report.summary.passed && f.and_then(|f| f.met) == Some(true) && recording.is_ok();
    let keep = args.out.is_some() && (!met || args.keep_all);
    if keep {
        std::fs::write(&toml_path, &loaded.text)
            .with_context(|| format!("writing {}", toml_path.display()))?;
    } else {
        let _ignored = std::fs::remove_file(&mcap_path);
    }
    let reproduce = if keep {
        format!("hilbench run {}", toml_path.display())
    } else {
        format!(
            "hilbench faults {} --only {} --out DIR  (then hilbench run DIR/{}.toml)",
            args.scenario,
            cell.spec.kind.as_str(),
            cell.name
        )
    };
    let expected = match (&cell.spec.expect, &cell.spec.expect_fault) {
        (Some(e), Some(c)) => format!("{} ({c})", e.as_str()),
        (Some(e), None) => e.as_str().to_string(),
        (None, _) => "-".into(),
    };
    Ok(CellResult {
        cell: cell.name.to_string(),
        kind: cell.spec.kind.as_str(),
        trigger: cell.spec.trigger_text(),
        expected,
        observed: f.map_or("-".into(), |f| match f.latched {
            Some(c) => format!("{} ({c})", f.observed),
            None => f.observed.to_string(),
        }),
        detection_latency_s: f.and_then(|f| f.detection_latency_s),
        stop_latency_s: f.and_then(|f| f.stop_latency_s),
        peak_speed_after_detection_radps: f.and_then(|f| f.peak_speed_after_detection_radps),
        failed,
        recording: match recording {
            Ok(n) => format!("complete, {n} fault records"),
            Err(e) => e,
        },
        met,
        reproduce,
    })
}

/// The recording is finished, readable, and holds the fault's start on `/faults`.
fn check_recording(path: &Path) -> Result<u64, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let scan = hilbench::record::scan_recording(&bytes, |_| {}).map_err(|e| e.to_string())?;
    if !scan.finished() {
        return Err(format!("not finished ({:?})", scan.tail));
    }
    match scan.messages_on("/faults") {
        0 => Err("no /faults record".into()),
        n => Ok(n),
    }
}

fn num(v: f64) -> String {
    if v.is_nan() {
        "none".into()
    } else {
        format!("{v:.4}")
    }
}

fn table(results: &[CellResult]) -> String {
    let ms = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{:.1}", v * 1e3));
    let mut out = format!(
        "{:<30} {:<20} {:<18} {:<30} {:<30} {:>8} {:>8} {:>10}  {}\n",
        "cell",
        "fault",
        "trigger",
        "expected",
        "observed",
        "det ms",
        "stop ms",
        "peak rad/s",
        "verdict"
    );
    for r in results {
        out.push_str(&format!(
            "{:<30} {:<20} {:<18} {:<30} {:<30} {:>8} {:>8} {:>10}  {}\n",
            r.cell,
            r.kind,
            r.trigger,
            r.expected,
            r.observed,
            ms(r.detection_latency_s),
            ms(r.stop_latency_s),
            r.peak_speed_after_detection_radps
                .map_or("-".to_string(), |v| format!("{v:.4}")),
            if r.met {
                "MET".to_string()
            } else {
                format!("MISS: {}; rerun: {}", r.failed.join(", "), r.reproduce)
            }
        ));
    }
    let met = results.iter().filter(|r| r.met).count();
    out.push_str(&format!(
        "{met} of {} cells met their expectation\n",
        results.len()
    ));
    out
}
