//! The `hilbench` command line.

mod batch;
mod explore;
mod faults;
mod jitter;
mod output;
#[cfg(feature = "plot")]
mod plot;
mod report;
mod signals;
mod split;
mod sweep;

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, Subcommand};
use hilbench::DEFAULT_SCENARIO;
use hilbench::RealClockConfig;
use hilbench::RtSetup;
use hilbench::RunOptions;
use hilbench::Scenario;
use hilbench::session::scenario::overrides::{self, Override};

use crate::output::{errln, outln};

/// Hardware-in-the-loop bench for a force-controlled grasping policy.
#[derive(Debug, Parser)]
#[command(name = "hilbench", version, about, long_about = None, after_help = EXIT_STATUS)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// What the exit status says, for `--help`.
const EXIT_STATUS: &str = "\
Exit status: 0 the run passed (or the command did its job); 1 the run was judged and failed;
4 it failed with a supervisor fault latched (the arm was stopped: a fault it did not expect);
3 a stop signal interrupted the run (INTERRUPTED: never a pass, whatever its criteria); 2 an error (arguments, scenario, bus, recording), or standard output could not be written
(a full disk: said once on stderr; a failed run stays 1). A reader that closes standard
output early (`| head`) is not an error: the output stops and the status is the run's.
SIGINT, SIGTERM, SIGHUP and SIGQUIT stop a run through its stop path (zero velocity, the
recording finished); `nohup` keeps SIGHUP ignored. `sweep` and `merge`: 0 every cell passed,
1 a cell failed, 2 an error (a merge with cells missing included), 3 interrupted.";

#[derive(Debug, Subcommand)]
enum Command {
    /// Run a scenario: the controller against the virtual CAN device, recorded to MCAP.
    Run(RunArgs),
    /// List the built-in scenarios.
    Scenarios {
        /// Print a scenario template with every key at its default instead.
        #[arg(long)]
        template: bool,
    },
    /// Run the virtual device (arm, F/T sensor, contact model) in real time on a real bus, for
    /// a controller in another process or on other hardware.
    Emulate(split::EmulateArgs),
    /// Run the controller in real time against whatever answers on a real bus (the emulator
    /// or the real arm and sensor), recorded and judged as `run` does.
    Control(split::ControlArgs),
    /// Measure how precisely the real-time executor keeps time: wake-up latency and execution
    /// time per tick, as cyclictest reports them.
    Jitter(jitter::JitterArgs),
    /// Run the built-in fault matrix against a scenario: each cell injects one fault and
    /// checks what it must lead to (ride through, or a safe stop within its bounds); one
    /// table, exit 0 only when every cell met its expectation.
    Faults(faults::FaultsArgs),
    /// Simulation testing: each seed draws a perturbed scenario and a random fault schedule
    /// and runs it with the safety invariants checked on every tick; a seed that breaks one
    /// is shrunk to a scenario TOML that `hilbench run FILE --invariants` reproduces.
    Explore(explore::ExploreArgs),
    /// Draw the paper's figures from a recording (Fig. 2: commanded vs executed velocity of a
    /// step run; Fig. 3: force, torque, misalignment and gate of a grasp), or the latency
    /// histogram of a `jitter --json` report. Prints the files it wrote.
    #[cfg(feature = "plot")]
    Plot(plot::PlotArgs),
    /// Run a scenario over a grid (or random points) of values of some of its keys, each
    /// cell simulated with recording off and judged: a table, JUnit, CSV, `--jobs`,
    /// `--shard K/N` for a CI matrix.
    Sweep(sweep::SweepArgs),
    /// Join the `--json` result files of a batch's shards into what one unsharded run writes
    /// (table, JUnit, CSV); fails naming the cells no file holds.
    Merge(batch::MergeArgs),
}

/// What `run` and `control` share: the recording, the seed, the duration.
#[derive(Debug, clap::Args)]
struct RunCommon {
    /// Recording path (default: `<scenario>.mcap` in the current directory).
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
    /// Do not record.
    #[arg(long, conflicts_with = "out")]
    no_record: bool,
    /// Override the scenario's seed.
    #[arg(long, value_name = "N")]
    seed: Option<u64>,
    /// Override the scenario's duration (seconds).
    #[arg(long, value_name = "S")]
    duration: Option<f64>,
    /// Override the scenario's overrun policy: halt_on_first, tolerate:N (halt after more
    /// than N late ticks in a row) or log_only (count and report, never halt).
    #[arg(long, value_name = "POLICY")]
    overrun: Option<hilbench::OverrunPolicy>,
    /// Run the grasping policy even if the load-time gain check calls its loop unstable, to
    /// watch the instability (recorded in the metadata). `run` only: `control` refuses it.
    #[arg(long)]
    no_gain_check: bool,
}

impl RunCommon {
    /// The run options these ask for (no real-time set-up), after checking the duration.
    fn options(&self, loaded: &hilbench::LoadedScenario) -> anyhow::Result<RunOptions<'static>> {
        if let Some(d) = self.duration {
            anyhow::ensure!(
                d.is_finite() && d > 0.0 && d <= 3600.0,
                "--duration {}: expected seconds in (0, 3600]",
                short(d)
            );
        }
        let out = (!self.no_record).then(|| {
            self.out.clone().unwrap_or_else(|| {
                hilbench::session::bench::default_recording_path(&loaded.scenario.name)
            })
        });
        if let Some(path) = &out {
            // Never record over the scenario file itself (or through a symlink, or into a
            // device); say when an existing recording is replaced.
            let scenario = std::path::Path::new(&loaded.origin);
            let inputs: Vec<&std::path::Path> =
                scenario.is_file().then_some(scenario).into_iter().collect();
            let plan = hilbench::record::prepare_output(path, &inputs)
                .map_err(|e| anyhow::anyhow!("--out {}: {e}", path.display()))?;
            if plan.replaces_existing() {
                errln!("hilbench: replacing the existing {}", path.display());
            }
        }
        if self.no_gain_check {
            errln!(
                "hilbench: --no-gain-check: the policy runs even if its loop is unstable; \
                 never use this on real hardware"
            );
        }
        Ok(RunOptions {
            out,
            seed: self.seed,
            duration_s: self.duration,
            realtime: None,
            stop: Some(&signals::STOP),
            recorder: None,
            overrun: self.overrun,
            skip_gain_check: self.no_gain_check,
            invariants: false,
            no_task_wall_timing: false,
        })
    }
}

#[derive(Debug, clap::Args)]
struct RunArgs {
    /// A built-in scenario name (see `hilbench scenarios`) or a path to a scenario .toml file
    /// (at most 4 MiB).
    #[arg(default_value = DEFAULT_SCENARIO)]
    scenario: String,
    #[command(flatten)]
    common: RunCommon,
    /// Set a scenario key for this run (repeatable): KEY is dotted, array elements in
    /// brackets (policy.f_dz_n=4, seed=3, 'start.tilt_deg[1]=-10', contact.model=paper);
    /// VALUE is a TOML value. Checked as the scenario file is.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<Override>,
    /// Run on the real-time clock (CPU 1, SCHED_FIFO 80, mlockall, cpu_dma_latency held)
    /// instead of the simulated lockstep clock.
    #[arg(long)]
    realtime: bool,
    /// Print the summary as one JSON object on stdout (human text goes to stderr).
    #[arg(long)]
    json: bool,
    /// Check the safety invariants on every tick, as `hilbench explore` does (a zero twist
    /// after any fault, twists within their limits, the recording whole): the run fails on
    /// the criterion `safety_invariants` when one breaks, and each break is printed.
    #[arg(long)]
    invariants: bool,
    /// After the run, draw the figures its recording allows (as `hilbench plot` does): Fig. 2
    /// for a step run, Fig. 3 for a grasp. Needs the recording (not with --no-record).
    #[cfg(feature = "plot")]
    #[arg(long, conflicts_with = "no_record")]
    plot: bool,
    /// Folder for the --plot pictures (default: the recording's folder).
    #[cfg(feature = "plot")]
    #[arg(long, value_name = "DIR", requires = "plot")]
    plot_dir: Option<PathBuf>,
    /// Picture format of --plot (default png).
    #[cfg(feature = "plot")]
    #[arg(long, value_name = "png|svg", requires = "plot")]
    plot_format: Option<hilbench::plot::Format>,
}

/// `v` as `{}` writes it, or in exponent form where that would be long (`1e300`, not 301
/// digits).
fn short(v: f64) -> String {
    let plain = format!("{v}");
    if plain.len() > 20 {
        format!("{v:e}")
    } else {
        plain
    }
}

/// A CPU index, or `None` for `any`.
#[derive(Debug, Clone, Copy)]
struct CpuArg(Option<usize>);

fn parse_cpu(text: &str) -> Result<CpuArg, String> {
    match text.trim() {
        "any" => Ok(CpuArg(None)),
        t => t
            .parse()
            .map(|c| CpuArg(Some(c)))
            .map_err(|_| format!("`{t}`: expected a CPU index (0, 1, ...) or `any`")),
    }
}

fn main() -> ExitCode {
    // Before anything else: from here on a stop signal ends a run through its stop path.
    if let Err(e) = signals::install() {
        errln!("hilbench: cannot install the stop signal handlers: {e}");
        return output::finish(2);
    }
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            if let Err(io) = e.print() {
                if !e.use_stderr() {
                    output::stdout_error(io);
                }
            }
            return output::finish(u8::try_from(e.exit_code()).unwrap_or(2));
        }
    };
    output::finish(dispatch(cli.command))
}

/// Runs the command; the exit status before output errors (see [`EXIT_STATUS`]).
fn dispatch(command: Command) -> u8 {
    let (name, result) = match command {
        Command::Scenarios { template } => {
            scenarios(template);
            return 0;
        }
        Command::Jitter(args) => ("hilbench jitter", jitter::jitter(&args).map(|()| 0)),
        Command::Emulate(args) => ("hilbench emulate", split::emulate(&args).map(|()| 0)),
        Command::Control(args) => ("hilbench control", split::control(&args)),
        Command::Run(args) => ("hilbench", run(&args)),
        Command::Faults(args) => ("hilbench faults", faults::faults(&args)),
        Command::Explore(args) => ("hilbench explore", explore::explore(&args)),
        Command::Sweep(args) => ("hilbench sweep", sweep::sweep(&args)),
        Command::Merge(args) => ("hilbench merge", batch::merge(&args)),
        #[cfg(feature = "plot")]
        Command::Plot(args) => ("hilbench plot", plot::plot(&args)),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            errln!("{name}: {}", output::error_line(&e));
            2
        }
    }
}

fn scenarios(template: bool) {
    if template {
        // `[acceptance]` is the last table: its optional keys follow as comments.
        output::out(format_args!(
            "{}{}",
            Scenario::default().to_toml(),
            hilbench::Acceptance::template_comments()
        ));
        return;
    }
    for name in hilbench::builtin_names() {
        match Scenario::resolve(name) {
            Ok(s) => outln!("{name:<10} {}", s.scenario.description),
            Err(e) => outln!("{name:<10} (invalid: {e})"),
        }
    }
}

fn run(args: &RunArgs) -> anyhow::Result<u8> {
    let loaded = Scenario::resolve(&args.scenario)?;
    let loaded = overrides::apply(&loaded, &args.sets)?;
    let mut opts = args.common.options(&loaded)?;
    opts.realtime = args
        .realtime
        .then(|| (RtSetup::recommended(), RealClockConfig::default()));
    opts.invariants = args.invariants;
    let wall = Instant::now();
    let mut report = hilbench::run(&loaded, &opts).map_err(|e| naming(e, &loaded.origin))?;
    let origin = if args.sets.is_empty() {
        loaded.origin.clone()
    } else {
        let sets: Vec<String> = args.sets.iter().map(Override::to_arg).collect();
        format!("{} with {}", loaded.origin, sets.join(" "))
    };
    let verdict = report::report_and_verdict(&origin, &mut report, wall, args.json)?;
    #[cfg(feature = "plot")]
    if args.plot {
        plot_after_run(args, &report)?;
    }
    Ok(verdict)
}

/// `run --plot`: the figures of the run's recording, once it is finished; the files written
/// are said on standard output (standard error with --json).
#[cfg(feature = "plot")]
fn plot_after_run(args: &RunArgs, report: &hilbench::RunReport) -> anyhow::Result<()> {
    let Some(path) = report.recording.as_deref().filter(|p| p.is_file()) else {
        anyhow::bail!("--plot: the run left no recording to plot (see the errors above)");
    };
    let dir = args
        .plot_dir
        .clone()
        .unwrap_or_else(|| plot::folder_of(path));
    let format = args.plot_format.unwrap_or(hilbench::plot::Format::Png);
    let done = plot::plot_file(path, &dir, format)?;
    plot::say(&done, args.json);
    Ok(())
}

/// `e`, said to be about running `origin` unless its text already names it.
fn naming(e: impl Into<anyhow::Error>, origin: &str) -> anyhow::Error {
    let e = e.into();
    if e.to_string().starts_with(origin) {
        e
    } else {
        e.context(format!("running {origin}"))
    }
}
