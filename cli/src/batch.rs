//! The batch runner the commands that run many cells share (`sweep`, `merge`): cells on
//! `--jobs` threads, a progress line, the summary table, JUnit, CSV and the result file that
//! `--shard` splits across machines and `merge` joins again.
//!
//! A batch is a list of [`Cell`]s in a fixed order, each with a stable id and the command
//! that reruns it alone. [`run`] runs the cells of one shard of that list, each through the
//! caller's function, and [`report`] writes what they found. Whatever the number of jobs and
//! whatever order the cells finish in, the outcomes are in cell order, so the table, the
//! JUnit and the CSV of `--jobs 1` and `--jobs 8` differ only in their timing fields (the
//! JUnit `time` attributes and the CSV's last column, `seconds`); the table on standard
//! output has no timing at all.
//!
//! Sharding needs no coordination: shard K of N holds the cells whose index in the full list
//! leaves K - 1 when divided by N (round robin), so each machine of a CI matrix runs
//! `--shard K/N --json shard-K.json` and a last job runs `hilbench merge shard-*.json`,
//! which checks that the files are one batch, that no cell is in two of them and that every
//! cell is in one, and writes what one unsharded run would have written.
//!
//! Exit status, as `run`'s: 0 every cell passed, 1 a cell failed, 2 an error (a bad option,
//! a result file that cannot be written, a merge with cells missing), 3 a stop signal
//! interrupted the batch (no result file is written then: a partial batch is not a verdict).

use std::collections::BTreeSet;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, bail, ensure};
use serde::{Deserialize, Serialize};

use crate::output::{errln, escape_controls, outln};

/// The `format` of a result file this version writes and reads.
pub const RESULTS_FORMAT: &str = "hilbench-batch-results 1";

/// The largest result file `merge` reads (256 MiB): a million cells' outcomes fit.
const MAX_RESULTS_BYTES: u64 = 256 << 20;

/// One cell of a batch: its stable id, the command that reruns it alone, and what the
/// caller's run function needs to run it.
#[derive(Debug, Clone)]
pub struct Cell<P> {
    /// Unique in its batch and the same on every machine (`policy.f_dz_n=4,seed=3`).
    pub id: String,
    /// The command line that reruns this cell alone, as a shell takes it.
    pub reproduce: String,
    /// What the run function gets.
    pub payload: P,
}

/// What one cell's run found. The runner adds the id, the command and the time.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CellVerdict {
    /// Whether the cell passed.
    pub pass: bool,
    /// The names of the failing criteria (or `error` when the cell could not run).
    pub failed: Vec<String>,
    /// What failed: each failing criterion with its value and limit; `None` for a pass.
    pub failure: Option<String>,
    /// Figures of this cell for the table and the CSV, by column name, in column order.
    pub columns: Vec<(String, String)>,
}

/// A cell's outcome, as the result file keeps it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellOutcome {
    /// The cell's index in the full batch (before sharding).
    pub index: usize,
    /// The cell's id.
    pub id: String,
    /// Whether it passed.
    pub pass: bool,
    /// The names of the failing criteria.
    pub failed: Vec<String>,
    /// Each failing criterion with its value and limit.
    pub failure: Option<String>,
    /// The cell's figures, by column name.
    pub columns: Vec<(String, String)>,
    /// Wall time of the cell's run (s).
    pub seconds: f64,
    /// The command that reruns it alone.
    pub reproduce: String,
}

/// Shard K of N (1-based K): the cells whose index modulo N is K - 1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// Which shard, 1 to `n`.
    pub k: usize,
    /// How many shards the batch is split into.
    pub n: usize,
}

impl Shard {
    /// The whole batch: shard 1 of 1.
    pub const WHOLE: Shard = Shard { k: 1, n: 1 };

    /// Whether the cell at `index` of the full batch belongs to this shard.
    pub fn holds(self, index: usize) -> bool {
        index % self.n == self.k - 1
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.k, self.n)
    }
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(text: &str) -> Result<Shard, String> {
        let usage = "expected K/N, shard K (1 to N) of N, e.g. 2/4";
        let (k, n) = text
            .split_once('/')
            .ok_or_else(|| format!("`{}`: {usage}", escape_controls(text)))?;
        let number = |s: &str| s.trim().parse::<usize>().ok();
        let (Some(k), Some(n)) = (number(k), number(n)) else {
            return Err(format!("`{}`: {usage}", escape_controls(text)));
        };
        if n == 0 {
            return Err(format!("`{text}`: N = 0 shards; {usage}"));
        }
        if k == 0 || k > n {
            return Err(format!(
                "`{text}`: shard {k} of {n} does not exist; shards count from 1 to N ({usage})"
            ));
        }
        Ok(Shard { k, n })
    }
}

/// The options every batch command takes: jobs, shard and the result files.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct BatchArgs {
    /// Cells run at once, each on its own thread (default: every core,
    /// `std::thread::available_parallelism`).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..=4096))]
    pub jobs: Option<u32>,
    /// Run only shard K of N (1-based): the cells whose index modulo N is K - 1, so the
    /// machines of a CI matrix split a batch with no coordination; `hilbench merge` joins
    /// their `--json` files.
    #[arg(long, value_name = "K/N")]
    pub shard: Option<Shard>,
    #[command(flatten)]
    pub out: OutputArgs,
}

/// The files a batch (or a merge) writes.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct OutputArgs {
    /// Write JUnit XML: one test case per cell, a failure naming the criteria and the command
    /// that reruns the cell.
    #[arg(long, value_name = "FILE")]
    pub junit: Option<PathBuf>,
    /// Write CSV (RFC 4180): a header, then one row per cell.
    #[arg(long, value_name = "FILE")]
    pub csv: Option<PathBuf>,
    /// Write the result file (JSON) that `hilbench merge` reads.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
}

/// What a batch (or one shard of it) found: the result file's content.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BatchResults {
    /// [`RESULTS_FORMAT`].
    pub format: String,
    /// The batch's name (`sweep bottle`): the JUnit test suite's.
    pub batch: String,
    /// Which shard these are.
    pub shard: Shard,
    /// How many cells the whole batch has.
    pub total: usize,
    /// Every cell id of the whole batch, in order.
    pub cells: Vec<String>,
    /// The outcomes of this shard's cells, in cell order.
    pub outcomes: Vec<CellOutcome>,
}

/// A finished (or interrupted) run of a batch.
#[derive(Debug, Clone)]
pub struct BatchRun {
    /// What the cells found, in cell order.
    pub results: BatchResults,
    /// A stop signal came: some cells did not run, or ran only in part.
    pub interrupted: bool,
    /// Wall time of the whole run (s).
    pub wall_s: f64,
    /// Threads the cells ran on.
    pub jobs: usize,
}

/// Runs the cells of `args.shard` (every cell without it), each through `run_cell`, on
/// `args.jobs` threads, showing progress on standard error; stops starting cells once `stop`
/// is set. Refuses a batch whose ids are not unique.
pub fn execute<P: Sync>(
    name: &str,
    cells: &[Cell<P>],
    args: &BatchArgs,
    stop: &AtomicBool,
    run_cell: impl Fn(&Cell<P>) -> CellVerdict + Sync,
) -> anyhow::Result<BatchRun> {
    let mut seen = BTreeSet::new();
    for c in cells {
        ensure!(
            seen.insert(c.id.as_str()),
            "two cells of the batch are both `{}`: cell ids must be unique",
            escape_controls(&c.id)
        );
    }
    let shard = args.shard.unwrap_or(Shard::WHOLE);
    let mine: Vec<usize> = (0..cells.len()).filter(|&i| shard.holds(i)).collect();
    let jobs = args.jobs.map_or_else(
        || std::thread::available_parallelism().map_or(1, std::num::NonZero::get),
        |j| j as usize,
    );
    let threads = jobs.clamp(1, mine.len().max(1));
    let mut progress = Progress::new(name, mine.len(), std::io::stderr().is_terminal());
    let start = Instant::now();
    let mut slots: Vec<Option<CellOutcome>> = vec![None; mine.len()];
    let next = AtomicUsize::new(0);
    std::thread::scope(|scope| {
        let (tx, rx) = mpsc::channel::<(usize, CellOutcome)>();
        for _ in 0..threads {
            let tx = tx.clone();
            let (next, mine, run_cell) = (&next, &mine, &run_cell);
            scope.spawn(move || {
                while !stop.load(Ordering::Relaxed) {
                    let j = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&index) = mine.get(j) else { break };
                    let outcome = run_one(index, &cells[index], run_cell);
                    if tx.send((j, outcome)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        loop {
            match rx.recv_timeout(Duration::from_millis(500)) {
                Ok((j, outcome)) => {
                    progress.cell_done(&outcome);
                    slots[j] = Some(outcome);
                }
                Err(mpsc::RecvTimeoutError::Timeout) => progress.draw(),
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
            }
        }
    });
    progress.finish();
    let outcomes: Vec<CellOutcome> = slots.into_iter().flatten().collect();
    let interrupted = stop.load(Ordering::Relaxed) || outcomes.len() < mine.len();
    Ok(BatchRun {
        results: BatchResults {
            format: RESULTS_FORMAT.to_string(),
            batch: name.to_string(),
            shard,
            total: cells.len(),
            cells: cells.iter().map(|c| c.id.clone()).collect(),
            outcomes,
        },
        interrupted,
        wall_s: start.elapsed().as_secs_f64(),
        jobs: threads,
    })
}

/// One cell through `run_cell`, timed; a panic is the cell's failure, not the batch's end.
fn run_one<P>(
    index: usize,
    cell: &Cell<P>,
    run_cell: &(impl Fn(&Cell<P>) -> CellVerdict + Sync),
) -> CellOutcome {
    let t0 = Instant::now();
    let verdict = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| run_cell(cell)))
        .unwrap_or_else(|panic| {
            let what = hilbench::session::explore::panic_message(panic.as_ref());
            CellVerdict {
                pass: false,
                failed: vec!["error".into()],
                failure: Some(format!("the cell's run panicked: {what}")),
                columns: Vec::new(),
            }
        });
    CellOutcome {
        index,
        id: cell.id.clone(),
        pass: verdict.pass,
        failed: verdict.failed,
        failure: verdict.failure,
        columns: verdict.columns,
        seconds: t0.elapsed().as_secs_f64(),
        reproduce: cell.reproduce.clone(),
    }
}

/// [`execute`], then [`report`]: the exit status of the batch. An interrupted batch prints
/// the table of the cells that ran, writes no result file and exits 3.
pub fn run<P: Sync>(
    name: &str,
    noun: &str,
    cells: &[Cell<P>],
    args: &BatchArgs,
    stop: &AtomicBool,
    run_cell: impl Fn(&Cell<P>) -> CellVerdict + Sync,
) -> anyhow::Result<u8> {
    let done = execute(name, cells, args, stop, run_cell)?;
    let ran = done.results.outcomes.len();
    errln!(
        "hilbench: {name}: {ran} {noun}{} in {:.2} s wall ({:.2} {noun}s/s, {} job{})",
        plural(ran),
        done.wall_s,
        ran as f64 / done.wall_s.max(1e-9),
        done.jobs,
        plural(done.jobs)
    );
    if done.results.shard != Shard::WHOLE {
        errln!(
            "hilbench: {name}: shard {} holds {ran} of the batch's {} cells",
            done.results.shard,
            done.results.total
        );
    }
    if done.interrupted {
        outln!("{}", table(&done.results.outcomes));
        let mine = (0..done.results.total)
            .filter(|&i| done.results.shard.holds(i))
            .count();
        errln!(
            "hilbench: {name}: INTERRUPTED by a stop signal after {ran} of {mine} cells; no \
             result file written"
        );
        return Ok(3);
    }
    report(&done.results, &args.out, noun)
}

/// Prints the summary table and the verdict on standard output and writes the files `out`
/// asks for; the exit status: 0 when every cell passed, else 1. `noun` is what a cell is
/// called in the verdict line (`cell`, `seed`).
pub fn report(results: &BatchResults, out: &OutputArgs, noun: &str) -> anyhow::Result<u8> {
    let shard = &results.shard;
    if let Some(path) = &out.junit {
        write_file(path, "--junit", &junit(results))?;
    }
    if let Some(path) = &out.csv {
        write_file(path, "--csv", &csv(results))?;
    }
    if let Some(path) = &out.json {
        let text = serde_json::to_string_pretty(results).context("serialising the results")?;
        write_file(path, "--json", &format!("{text}\n"))?;
    }
    outln!("{}", table(&results.outcomes));
    let n = results.outcomes.len();
    let failed: Vec<&CellOutcome> = results.outcomes.iter().filter(|o| !o.pass).collect();
    let of = if *shard == Shard::WHOLE {
        String::new()
    } else {
        format!(" (shard {shard} of a batch of {} cells)", results.total)
    };
    if failed.is_empty() {
        outln!("PASS: {n} of {n} {noun}s passed{of}");
        return Ok(0);
    }
    outln!(
        "FAIL: {} of {n} {noun}s failed{of}; each reruns alone with:",
        failed.len()
    );
    for o in &failed {
        outln!("  {}", escape_controls(&o.reproduce));
    }
    Ok(1)
}

/// `s` when `n` is not 1.
fn plural(n: usize) -> &'static str {
    if n == 1 { "" } else { "s" }
}

/// Writes `text` to `path` through a temporary file beside it, renamed into place, so a
/// reader never sees half a file.
fn write_file(path: &Path, option: &str, text: &str) -> anyhow::Result<()> {
    let name = path
        .file_name()
        .with_context(|| format!("{option} {}: not a file name", path.display()))?;
    let mut partial = name.to_os_string();
    partial.push(format!(".{}.partial", std::process::id()));
    let tmp = path.with_file_name(partial);
    std::fs::write(&tmp, text)
        .and_then(|()| std::fs::rename(&tmp, path))
        .map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            anyhow::anyhow!("{option} {}: cannot write: {e}", path.display())
        })
}

/// The column names of `outcomes`, in the order they first appear.
fn column_names(outcomes: &[CellOutcome]) -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    for o in outcomes {
        for (name, _) in &o.columns {
            if !names.contains(name) {
                names.push(name.clone());
            }
        }
    }
    names
}

/// The value of column `name` in `o` (empty when it has none).
fn column<'o>(o: &'o CellOutcome, name: &str) -> &'o str {
    o.columns
        .iter()
        .find(|(n, _)| n == name)
        .map_or("", |(_, v)| v.as_str())
}

/// The summary table: index, id, verdict, the first failing criterion (`+N` more: the JUnit
/// and the CSV name them all), then the cells' columns.
pub fn table(outcomes: &[CellOutcome]) -> String {
    let names = column_names(outcomes);
    let mut rows: Vec<Vec<String>> = vec![
        ["cell", "id", "verdict", "failed"]
            .iter()
            .map(|s| s.to_string())
            .chain(names.iter().cloned())
            .collect(),
    ];
    for o in outcomes {
        let failed = match o.failed.as_slice() {
            [] => "-".to_string(),
            [one] => one.clone(),
            [first, rest @ ..] => format!("{first} +{}", rest.len()),
        };
        let mut row = vec![
            o.index.to_string(),
            o.id.clone(),
            verdict(o).to_string(),
            failed,
        ];
        row.extend(names.iter().map(|n| match column(o, n) {
            "" => "-".to_string(),
            v => v.to_string(),
        }));
        rows.push(row.into_iter().map(|c| escape_controls(&c)).collect());
    }
    let widths: Vec<usize> = (0..rows[0].len())
        .map(|k| rows.iter().map(|r| r[k].chars().count()).max().unwrap_or(0))
        .collect();
    let mut out = String::new();
    for row in &rows {
        let line: Vec<String> = row
            .iter()
            .zip(&widths)
            .map(|(c, w)| format!("{c:<w$}"))
            .collect();
        out.push_str(line.join("  ").trim_end());
        out.push('\n');
    }
    out.pop();
    out
}

/// `PASS` or `FAIL`.
fn verdict(o: &CellOutcome) -> &'static str {
    if o.pass { "PASS" } else { "FAIL" }
}

/// The JUnit XML of `results`: one `<testsuite>` named after the batch, one `<testcase>`
/// per cell, a `<failure>` whose message names the failing criteria with their values and
/// limits and whose text ends with the command that reruns the cell. The suite's `time` is
/// the sum of its cells' wall times, so merged shards add up as the unsharded run does.
pub fn junit(results: &BatchResults) -> String {
    let tests = results.outcomes.len();
    let failures = results.outcomes.iter().filter(|o| !o.pass).count();
    let time: f64 = results.outcomes.iter().map(|o| o.seconds).sum();
    let classname = format!(
        "hilbench.{}",
        results
            .batch
            .split_whitespace()
            .collect::<Vec<_>>()
            .join(".")
    );
    let mut x = String::from("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    x.push_str(&format!(
        "<testsuites name=\"hilbench\" tests=\"{tests}\" failures=\"{failures}\" errors=\"0\" \
         time=\"{time:.3}\">\n"
    ));
    x.push_str(&format!(
        "  <testsuite name=\"{}\" tests=\"{tests}\" failures=\"{failures}\" errors=\"0\" \
         skipped=\"0\" time=\"{time:.3}\">\n",
        xml(&results.batch)
    ));
    for o in &results.outcomes {
        let head = format!(
            "    <testcase name=\"{}\" classname=\"{}\" time=\"{:.3}\"",
            xml(&o.id),
            xml(&classname),
            o.seconds
        );
        if o.pass {
            x.push_str(&format!("{head}/>\n"));
            continue;
        }
        let message = o.failure.as_deref().unwrap_or("failed");
        x.push_str(&format!(
            "{head}>\n      <failure message=\"{}\" type=\"{}\">{}\nreproduce: {}</failure>\n    \
             </testcase>\n",
            xml(message),
            xml(&o.failed.join(",")),
            xml(message),
            xml(&o.reproduce)
        ));
    }
    x.push_str("  </testsuite>\n</testsuites>\n");
    x
}

/// `s` escaped for XML text and attribute values. Characters XML 1.0 cannot hold at all
/// (most control characters) are written as `\u{..}`.
fn xml(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            '\n' => out.push_str("&#10;"),
            '\t' => out.push_str("&#9;"),
            '\r' => out.push_str("&#13;"),
            c if c.is_control() || c == '\u{fffe}' || c == '\u{ffff}' => {
                out.extend(c.escape_unicode());
            }
            c => out.push(c),
        }
    }
    out
}

/// The CSV of `results` (RFC 4180: CRLF line ends, fields with a comma, a quote or a line
/// end quoted, quotes doubled): `cell,id,verdict,failed,failure`, the cells' columns, then
/// `reproduce,seconds`.
pub fn csv(results: &BatchResults) -> String {
    let names = column_names(&results.outcomes);
    let mut out = String::new();
    let header: Vec<&str> = ["cell", "id", "verdict", "failed", "failure"]
        .into_iter()
        .chain(names.iter().map(String::as_str))
        .chain(["reproduce", "seconds"])
        .collect();
    csv_row(&mut out, header);
    for o in &results.outcomes {
        let (index, seconds) = (o.index.to_string(), format!("{:.3}", o.seconds));
        let failed = o.failed.join(" ");
        let row: Vec<&str> = [
            index.as_str(),
            &o.id,
            verdict(o),
            &failed,
            o.failure.as_deref().unwrap_or(""),
        ]
        .into_iter()
        .chain(names.iter().map(|n| column(o, n)))
        .chain([o.reproduce.as_str(), &seconds])
        .collect();
        csv_row(&mut out, row);
    }
    out
}

/// One CSV record.
fn csv_row<'a>(out: &mut String, fields: impl IntoIterator<Item = &'a str>) {
    let fields: Vec<String> = fields
        .into_iter()
        .map(|f| {
            if f.contains([',', '"', '\r', '\n']) {
                format!("\"{}\"", f.replace('"', "\"\""))
            } else {
                f.to_string()
            }
        })
        .collect();
    out.push_str(&fields.join(","));
    out.push_str("\r\n");
}

/// `hilbench merge`: the result files of a batch's shards joined into what one unsharded
/// run writes.
#[derive(Debug, clap::Args)]
pub struct MergeArgs {
    /// The result files (`--json`) of the shards, in any order.
    #[arg(required = true, value_name = "RESULT.json")]
    pub files: Vec<PathBuf>,
    #[command(flatten)]
    pub out: OutputArgs,
}

/// Joins result files: they must be of one batch (its name and its cell list), hold no cell
/// twice and together every cell (else the error names the missing cells and shards). The
/// table, JUnit, CSV and result file are then an unsharded run's; the exit status is 0 only
/// when every cell passed.
pub fn merge(args: &MergeArgs) -> anyhow::Result<u8> {
    let mut files = Vec::new();
    for path in &args.files {
        files.push((path, read_results(path)?));
    }
    let merged = join(&files)?;
    report(&merged, &args.out, "cell")
}

/// Reads and checks one result file.
fn read_results(path: &Path) -> anyhow::Result<BatchResults> {
    use std::io::Read;
    let shown = path.display();
    let file = std::fs::File::open(path).with_context(|| format!("{shown}: cannot open"))?;
    let mut text = String::new();
    file.take(MAX_RESULTS_BYTES + 1)
        .read_to_string(&mut text)
        .with_context(|| format!("{shown}: cannot read"))?;
    ensure!(
        text.len() as u64 <= MAX_RESULTS_BYTES,
        "{shown}: longer than a result file may be ({MAX_RESULTS_BYTES} bytes): is it the \
         --json file of a batch?"
    );
    let format = serde_json::from_str::<serde_json::Value>(&text)
        .ok()
        .and_then(|v| v.get("format").and_then(|f| f.as_str()).map(String::from));
    ensure!(
        format.as_deref() == Some(RESULTS_FORMAT),
        "{shown}: not a batch result file (format {}; expected `{RESULTS_FORMAT}`, as `--json` \
         of sweep writes it)",
        format.map_or("missing".to_string(), |f| format!(
            "`{}`",
            escape_controls(&f)
        ))
    );
    let r: BatchResults =
        serde_json::from_str(&text).with_context(|| format!("{shown}: not a batch result file"))?;
    ensure!(
        r.total == r.cells.len(),
        "{shown}: says {} cells but lists {}",
        r.total,
        r.cells.len()
    );
    ensure!(
        r.shard.k >= 1 && r.shard.k <= r.shard.n,
        "{shown}: shard {} does not exist",
        r.shard
    );
    for o in &r.outcomes {
        ensure!(
            r.cells.get(o.index) == Some(&o.id),
            "{shown}: outcome `{}` is not cell {} of the batch",
            escape_controls(&o.id),
            o.index
        );
        ensure!(
            r.shard.holds(o.index),
            "{shown}: cell {} is not in shard {}",
            o.index,
            r.shard
        );
    }
    Ok(r)
}

/// The merged results of `files` (see [`merge`]).
fn join(files: &[(&PathBuf, BatchResults)]) -> anyhow::Result<BatchResults> {
    let Some((first_path, first)) = files.first() else {
        bail!("no result files given");
    };
    let mut owner: Vec<Option<usize>> = vec![None; first.total];
    let mut outcomes = Vec::with_capacity(first.total);
    for (f, (path, r)) in files.iter().enumerate() {
        ensure!(
            r.batch == first.batch,
            "{}: batch `{}`, but {} is batch `{}`: merge the shards of one batch",
            path.display(),
            escape_controls(&r.batch),
            first_path.display(),
            escape_controls(&first.batch)
        );
        if r.cells != first.cells {
            let at = r
                .cells
                .iter()
                .zip(&first.cells)
                .position(|(a, b)| a != b)
                .unwrap_or(r.cells.len().min(first.cells.len()));
            bail!(
                "{}: its batch has {} cells, {}'s {}, and they differ from cell {at} on: not \
                 the shards of one batch (the same command with another --shard)",
                path.display(),
                r.total,
                first_path.display(),
                first.total
            );
        }
        for o in &r.outcomes {
            if let Some(other) = owner[o.index] {
                bail!(
                    "cell {} (`{}`) is in both {} and {}: the shards overlap (one shard given \
                     twice, or shards of different N)",
                    o.index,
                    escape_controls(&o.id),
                    files[other].0.display(),
                    path.display()
                );
            }
            owner[o.index] = Some(f);
            outcomes.push(o.clone());
        }
    }
    let missing: Vec<usize> = (0..first.total).filter(|&i| owner[i].is_none()).collect();
    if !missing.is_empty() {
        let names: Vec<String> = missing
            .iter()
            .take(20)
            .map(|&i| format!("{i} `{}`", escape_controls(&first.cells[i])))
            .collect();
        let more = if missing.len() > 20 {
            format!(" and {} more", missing.len() - 20)
        } else {
            String::new()
        };
        let n = first.shard.n;
        let shards = if files.iter().all(|(_, r)| r.shard.n == n) {
            let absent: Vec<String> = (1..=n)
                .filter(|&k| files.iter().all(|(_, r)| r.shard.k != k))
                .map(|k| format!("{k}/{n}"))
                .collect();
            format!(
                " (shard{} {} not given)",
                if absent.len() == 1 { "" } else { "s" },
                absent.join(", ")
            )
        } else {
            String::new()
        };
        bail!(
            "{} of the batch's {} cells are in no result file{shards}: cell {}{more}",
            missing.len(),
            first.total,
            names.join(", cell ")
        );
    }
    outcomes.sort_by_key(|o| o.index);
    Ok(BatchResults {
        format: RESULTS_FORMAT.to_string(),
        batch: first.batch.clone(),
        shard: Shard::WHOLE,
        total: first.total,
        cells: first.cells.clone(),
        outcomes,
    })
}

/// The progress of a batch on standard error: on a terminal one line redrawn in place (a
/// bar, done/total, failures, rate, ETA; a failed cell is said on a line of its own above
/// it); otherwise plain lines: one per finished cell in a batch of up to
/// [`EVERY_CELL_UP_TO`] cells, and in a larger one a line for each failed cell, the last
/// one, and one a second at most for the rest (a CI log of 10 000 seeds stays readable).
#[derive(Debug)]
struct Progress {
    name: String,
    tty: bool,
    total: usize,
    done: usize,
    failed: usize,
    start: Instant,
    last_line: Instant,
}

/// Batches up to this many cells get a progress line per cell when not on a terminal.
const EVERY_CELL_UP_TO: usize = 100;

impl Progress {
    fn new(name: &str, total: usize, tty: bool) -> Progress {
        let p = Progress {
            name: name.to_string(),
            tty,
            total,
            done: 0,
            failed: 0,
            start: Instant::now(),
            last_line: Instant::now(),
        };
        p.draw();
        p
    }

    fn cell_done(&mut self, o: &CellOutcome) {
        self.done += 1;
        if !o.pass {
            self.failed += 1;
        }
        let failure = o
            .failure
            .as_deref()
            .map_or(String::new(), |f| format!(": {}", escape_controls(f)));
        if self.tty {
            if !o.pass {
                errln!("\r\x1b[2KFAIL {}{failure}", escape_controls(&o.id));
            }
            self.draw();
        } else if self.total <= EVERY_CELL_UP_TO
            || !o.pass
            || self.done == self.total
            || self.last_line.elapsed().as_secs_f64() >= 1.0
        {
            self.last_line = Instant::now();
            errln!(
                "[{}/{}] {} {} {:.1} s{failure}",
                self.done,
                self.total,
                escape_controls(&o.id),
                verdict(o),
                o.seconds
            );
        }
    }

    fn draw(&self) {
        if self.tty {
            crate::output::err(format_args!(
                "\r\x1b[2K{}",
                bar_line(
                    &self.name,
                    self.done,
                    self.total,
                    self.failed,
                    self.start.elapsed().as_secs_f64()
                )
            ));
        }
    }

    fn finish(&self) {
        if self.tty {
            crate::output::err(format_args!("\r\x1b[2K"));
        }
    }
}

/// The progress line: `NAME [#####.....] 12/40, 1 failed, 3.2 cells/s, ETA 0:09`.
fn bar_line(name: &str, done: usize, total: usize, failed: usize, elapsed_s: f64) -> String {
    const WIDTH: usize = 24;
    let filled = (done * WIDTH).checked_div(total).unwrap_or(WIDTH);
    let rate = done as f64 / elapsed_s.max(1e-9);
    let eta = if done == 0 {
        "--".to_string()
    } else {
        clock((total - done) as f64 / rate)
    };
    format!(
        "{name} [{}{}] {done}/{total}, {failed} failed, {rate:.1} cells/s, ETA {eta}",
        "#".repeat(filled),
        ".".repeat(WIDTH - filled)
    )
}

/// Seconds as `m:ss` or `h:mm:ss`.
fn clock(s: f64) -> String {
    let s = s.max(0.0).round() as u64;
    let (h, m, s) = (s / 3600, s / 60 % 60, s % 60);
    if h > 0 {
        format!("{h}:{m:02}:{s:02}")
    } else {
        format!("{m}:{s:02}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cells(n: usize) -> Vec<Cell<usize>> {
        (0..n)
            .map(|i| Cell {
                id: format!("x={i}"),
                reproduce: format!("hilbench run x --set x={i}"),
                payload: i,
            })
            .collect()
    }

    /// Cell `i` fails when `i` is a multiple of 3, after sleeping longer the lower `i` is,
    /// so cells finish out of order on several threads.
    fn verdict_of(c: &Cell<usize>) -> CellVerdict {
        std::thread::sleep(Duration::from_millis(5 * (8 - c.payload.min(8)) as u64));
        let pass = c.payload % 3 != 0;
        CellVerdict {
            pass,
            failed: if pass { vec![] } else { vec!["three".into()] },
            failure: (!pass).then(|| format!("three {} <= 2, \"quoted\" & <tagged>", c.payload)),
            columns: vec![
                ("x".into(), c.payload.to_string()),
                ("note".into(), "a,b".into()),
            ],
        }
    }

    fn args(jobs: u32, shard: Option<Shard>) -> BatchArgs {
        BatchArgs {
            jobs: Some(jobs),
            shard,
            out: OutputArgs::default(),
        }
    }

    fn no_times(mut r: BatchResults) -> BatchResults {
        for o in &mut r.outcomes {
            o.seconds = 0.0;
        }
        r
    }

    #[test]
    fn outcomes_are_in_cell_order_whatever_the_jobs() {
        let stop = AtomicBool::new(false);
        let c = cells(10);
        let one = execute("t", &c, &args(1, None), &stop, verdict_of).unwrap();
        let four = execute("t", &c, &args(4, None), &stop, verdict_of).unwrap();
        assert_eq!(four.jobs, 4);
        assert!(!one.interrupted && !four.interrupted);
        let indices: Vec<usize> = four.results.outcomes.iter().map(|o| o.index).collect();
        assert_eq!(indices, (0..10).collect::<Vec<_>>());
        let (one, four) = (no_times(one.results), no_times(four.results));
        assert_eq!(one, four);
        assert_eq!(junit(&one), junit(&four));
        assert_eq!(csv(&one), csv(&four));
        assert_eq!(table(&one.outcomes), table(&four.outcomes));
    }

    #[test]
    fn shards_split_round_robin_and_merge_back() {
        let stop = AtomicBool::new(false);
        let c = cells(7);
        let whole = execute("t", &c, &args(2, None), &stop, verdict_of).unwrap();
        let mut parts = Vec::new();
        for k in 1..=3 {
            let shard = Shard { k, n: 3 };
            let part = execute("t", &c, &args(2, Some(shard)), &stop, verdict_of).unwrap();
            let held: Vec<usize> = part.results.outcomes.iter().map(|o| o.index).collect();
            let expected: Vec<usize> = (0..7).filter(|i| i % 3 == k - 1).collect();
            assert_eq!(held, expected);
            parts.push(part.results);
        }
        let paths: Vec<PathBuf> = (1..=3).map(|k| PathBuf::from(format!("s{k}"))).collect();
        // In any order.
        let files: Vec<(&PathBuf, BatchResults)> = [2, 0, 1]
            .iter()
            .map(|&k| (&paths[k], parts[k].clone()))
            .collect();
        let merged = join(&files).unwrap();
        assert_eq!(no_times(merged), no_times(whole.results));
        // One shard missing: its cells are named.
        let e = join(&files[..2]).unwrap_err().to_string();
        assert!(
            e.contains("2 of the batch's 7 cells are in no result file (shard 2/3 not given): cell 1 `x=1`, cell 4 `x=4`"),
            "{e}"
        );
        // A shard twice.
        let twice = vec![files[0].clone(), files[0].clone()];
        let e = join(&twice).unwrap_err().to_string();
        assert!(e.contains("is in both s3 and s3"), "{e}");
        // Another batch.
        let mut other = files[1].clone();
        other.1.batch = "u".into();
        let e = join(&[files[0].clone(), other]).unwrap_err().to_string();
        assert!(e.contains("batch `u`, but s3 is batch `t`"), "{e}");
    }

    #[test]
    fn a_stop_stops_starting_cells() {
        let stop = AtomicBool::new(true);
        let done = execute("t", &cells(5), &args(2, None), &stop, verdict_of).unwrap();
        assert!(done.interrupted);
        assert!(done.results.outcomes.is_empty());
    }

    #[test]
    fn duplicate_ids_and_panics() {
        let stop = AtomicBool::new(false);
        let mut c = cells(3);
        c[2].id = "x=0".into();
        let e = execute("t", &c, &args(1, None), &stop, verdict_of).unwrap_err();
        assert!(e.to_string().contains("both `x=0`"), "{e}");
        let done = execute("t", &cells(2), &args(1, None), &stop, |c: &Cell<usize>| {
            if c.payload == 1 {
                panic!("boom");
            }
            verdict_of(c)
        })
        .unwrap();
        let o = &done.results.outcomes[1];
        assert!(!o.pass);
        assert_eq!(o.failure.as_deref(), Some("the cell's run panicked: boom"));
    }

    #[test]
    fn shards_parse_and_refuse_what_does_not_exist() {
        assert_eq!("2/4".parse::<Shard>(), Ok(Shard { k: 2, n: 4 }));
        for (bad, says) in [
            ("0/4", "shard 0 of 4 does not exist"),
            ("5/4", "shard 5 of 4 does not exist"),
            ("1/0", "N = 0 shards"),
            ("2", "expected K/N"),
            ("a/b", "expected K/N"),
            ("-1/2", "expected K/N"),
        ] {
            let e = bad.parse::<Shard>().unwrap_err();
            assert!(e.contains(says), "{bad}: {e}");
        }
        let s = Shard { k: 2, n: 3 };
        assert!(s.holds(1) && s.holds(4) && !s.holds(0) && !s.holds(2));
    }

    #[test]
    fn csv_and_xml_quote_what_they_must() {
        let mut out = String::new();
        csv_row(&mut out, ["a", "b,c", "say \"hi\"", "two\nlines", ""]);
        assert_eq!(out, "a,\"b,c\",\"say \"\"hi\"\"\",\"two\nlines\",\r\n");
        assert_eq!(
            xml("a<b & \"c\" 'd'>\n\u{1b}"),
            "a&lt;b &amp; &quot;c&quot; &apos;d&apos;&gt;&#10;\\u{1b}"
        );
    }

    #[test]
    fn the_progress_line() {
        assert_eq!(
            bar_line("sweep x", 10, 40, 1, 5.0),
            "sweep x [######..................] 10/40, 1 failed, 2.0 cells/s, ETA 0:15"
        );
        assert_eq!(
            bar_line("s", 0, 3, 0, 0.0),
            "s [........................] 0/3, 0 failed, 0.0 cells/s, ETA --"
        );
        assert_eq!(clock(3725.0), "1:02:05");
    }
}
