//! `hilbench faults`: the built-in fault matrix against a scenario, one table.

use std::path::{Path, PathBuf};

use anyhow::Context;
use hilbench::Scenario;
use hilbench::session::faults::{MatrixCell, cell_scenario, matrix};

use crate::batch::{BatchArgs, Cell, CellVerdict};
use crate::output::outln;

/// Arguments of `hilbench faults`.
#[derive(Debug, clap::Args)]
pub struct FaultsArgs {
    /// Built-in scenario name or path to a scenario TOML (its own `[[faults]]` are replaced
    /// by each cell's).
    #[arg(default_value = hilbench::DEFAULT_SCENARIO)]
    scenario: String,
    /// Run only the cells of this fault kind (`drop`, `ft_stuck`, ...), group (`bus`,
    /// `sensor`, `arm`, `link`, `host`) or cell name; repeatable.
    #[arg(long, value_name = "KIND")]
    only: Vec<String>,
    /// Keep each failed cell's recording and scenario TOML in this folder (with --keep-all,
    /// every cell's); `hilbench run DIR/CELL.toml` reruns one.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// With --out: keep the recordings of the cells that met their expectation too.
    #[arg(long, requires = "out")]
    keep_all: bool,
    /// Override the scenario's seed.
    #[arg(long, value_name = "N")]
    seed: Option<u64>,
    /// List the cells and exit.
    #[arg(long)]
    list: bool,
    /// Jobs, shards and the JUnit, CSV and JSON result files, as every batch has them.
    #[command(flatten)]
    batch: BatchArgs,
}

/// One cell's result, the columns of its row.
#[derive(Debug, Clone)]
struct CellResult {
    kind: &'static str,
    trigger: String,
    expected: String,
    observed: String,
    detection_latency_s: Option<f64>,
    stop_latency_s: Option<f64>,
    peak_speed_after_detection_radps: Option<f64>,
    /// The criteria that failed, by name, and with their values and limits.
    failed: Vec<&'static str>,
    failed_text: Vec<String>,
    recording: String,
    met: bool,
}

fn selected(cell: &MatrixCell, only: &[String]) -> bool {
    let kind = cell.spec.kind;
    only.is_empty()
        || only
            .iter()
            .any(|o| o == kind.as_str() || o == cell.name || o == kind.group().as_str())
}

/// Runs the matrix through the batch runner; the exit status: 0 when every cell met its
/// expectation, 1 otherwise, 3 when a signal stopped it.
pub fn faults(args: &FaultsArgs) -> anyhow::Result<u8> {
    let base = Scenario::resolve(&args.scenario)?;
    let matrix: Vec<MatrixCell> = matrix(&base.scenario)
        .into_iter()
        .filter(|c| selected(c, &args.only))
        .collect();
    if matrix.is_empty() {
        let kinds: Vec<&str> = hilbench::firmware_sim::fault::FaultKind::ALL
            .iter()
            .map(|k| k.as_str())
            .collect();
        anyhow::bail!(
            "--only {}: no cell of that kind, group or name; kinds: {}; groups: bus, sensor, \
             arm, link, host (`hilbench faults --list` lists the cells)",
            args.only.join(","),
            kinds.join(", ")
        );
    }
    if args.list {
        for c in &matrix {
            outln!("{:<30} {:<20} {}", c.name, c.spec.kind.as_str(), c.what);
        }
        return Ok(0);
    }
    let scratch = match &args.out {
        Some(dir) => dir.clone(),
        None => std::env::temp_dir().join(format!("hilbench-faults-{}", std::process::id())),
    };
    std::fs::create_dir_all(&scratch).with_context(|| format!("creating {}", scratch.display()))?;
    let seed = args
        .seed
        .map(|s| format!(" --seed {s}"))
        .unwrap_or_default();
    let cells: Vec<Cell<MatrixCell>> = matrix
        .into_iter()
        .map(|c| Cell {
            id: c.name.to_string(),
            reproduce: match &args.out {
                Some(dir) => format!(
                    "hilbench run {}{seed}",
                    dir.join(format!("{}.toml", c.name)).display()
                ),
                None => format!("hilbench faults {} --only {}{seed}", args.scenario, c.name),
            },
            payload: c,
        })
        .collect();
    let name = format!("faults {}", args.scenario);
    let status = crate::batch::run(
        &name,
        "cell",
        &cells,
        &args.batch,
        &crate::signals::STOP,
        |c| match run_cell(&base, &c.payload, &scratch, args) {
            Ok(r) => verdict(&r),
            Err(e) => CellVerdict {
                pass: false,
                failed: vec!["error".into()],
                failure: Some(format!("{e:#}")),
                columns: Vec::new(),
            },
        },
    );
    if args.out.is_none() {
        let _ignored = std::fs::remove_dir_all(&scratch);
    }
    status
}

/// A cell's row for the batch: its columns and, when it missed, the criteria.
fn verdict(r: &CellResult) -> CellVerdict {
    let ms = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{:.1}", v * 1e3));
    CellVerdict {
        pass: r.met,
        failed: r.failed.iter().map(|s| s.to_string()).collect(),
        failure: (!r.met).then(|| r.failed_text.join(", ")),
        columns: vec![
            ("fault".into(), r.kind.to_string()),
            ("trigger".into(), r.trigger.clone()),
            ("expected".into(), r.expected.clone()),
            ("observed".into(), r.observed.clone()),
            ("detect_ms".into(), ms(r.detection_latency_s)),
            ("stop_ms".into(), ms(r.stop_latency_s)),
            (
                "peak_radps".into(),
                r.peak_speed_after_detection_radps
                    .map_or("-".to_string(), |v| format!("{v:.4}")),
            ),
            ("recording".into(), r.recording.clone()),
        ],
    }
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
        no_task_wall_timing: true,
        ..hilbench::RunOptions::default()
    };
    let report = hilbench::run(&loaded, &opts)?;
    let recording = check_recording(&mcap_path);
    let f = report.faults.first();
    let missed: Vec<_> = report.summary.criteria.iter().filter(|c| !c.pass).collect();
    let mut failed: Vec<&'static str> = missed.iter().map(|c| c.name).collect();
    let mut failed_text: Vec<String> = missed
        .iter()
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
    if f.and_then(|f| f.met) != Some(true) {
        failed.push("expectation");
        failed_text.push(format!(
            "expected {}, observed {}",
            f.and_then(|f| f.expect).unwrap_or("-"),
            f.map_or("-", |f| f.observed)
        ));
    }
    if let Err(e) = &recording {
        failed.push("recording");
        failed_text.push(format!("recording: {e}"));
    }
    let met = report.summary.passed && f.and_then(|f| f.met) == Some(true) && recording.is_ok();
    let keep = args.out.is_some() && (!met || args.keep_all);
    if keep {
        std::fs::write(&toml_path, &loaded.text)
            .with_context(|| format!("writing {}", toml_path.display()))?;
    } else {
        let _ignored = std::fs::remove_file(&mcap_path);
    }
    let expected = match (&cell.spec.expect, &cell.spec.expect_fault) {
        (Some(e), Some(c)) => format!("{} ({c})", e.as_str()),
        (Some(e), None) => e.as_str().to_string(),
        (None, _) => "-".into(),
    };
    Ok(CellResult {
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
        failed_text,
        recording: match recording {
            Ok(n) => format!("complete, /faults {n}"),
            Err(e) => e,
        },
        met,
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
