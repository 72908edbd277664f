//! `hilbench jitter`: how precisely the real-time executor keeps time.

use std::path::PathBuf;

use anyhow::Context;
use hilbench::Scenario;
use hilbench::jitter::{Options, Progress, Report};

use crate::output::{errln, outln};
use crate::signals::STOP;
use crate::{CpuArg, parse_cpu};

#[derive(Debug, clap::Args)]
pub struct JitterArgs {
    /// Tick period, with a unit (us, ms or s).
    #[arg(long, default_value = "1ms", value_parser = hilbench::jitter::parse_duration)]
    period: std::time::Duration,
    /// How long to measure, with a unit (us, ms or s).
    #[arg(long, default_value = "20s", value_parser = hilbench::jitter::parse_duration)]
    duration: std::time::Duration,
    /// CPU core to pin the loop to, or `any` to leave it unpinned.
    #[arg(long, default_value = "1", value_parser = parse_cpu, value_name = "N|any")]
    cpu: CpuArg,
    /// SCHED_FIFO priority, 1..=99; 0 keeps the loop on SCHED_OTHER.
    #[arg(long, default_value_t = 80)]
    priority: u8,
    /// How to wait for a deadline: sleep, hybrid (sleep, then spin the last --spin-us) or spin.
    #[arg(long, default_value = "sleep")]
    mode: hilbench::runtime::clock::WaitMode,
    /// In hybrid mode, how long before the deadline to start spinning (microseconds).
    #[arg(long, default_value_t = 50)]
    spin_us: u32,
    /// CPU hog alongside the loop: none, other-core or same-core.
    #[arg(long, default_value = "none")]
    load: hilbench::jitter::Load,
    /// What runs in each tick: none (an empty task) or control (the full control loop).
    #[arg(long, default_value = "none")]
    tasks: hilbench::jitter::Tasks,
    /// Write the full report as JSON to FILE (`-` for stdout; the table then goes to stderr).
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
    /// Draw the latency histograms to FILE.svg or FILE.png.
    #[arg(long, value_name = "FILE")]
    plot: Option<PathBuf>,
    /// Do not mlockall the process.
    #[arg(long)]
    no_mlock: bool,
    /// Do not hold /dev/cpu_dma_latency at 0.
    #[arg(long)]
    no_dma_latency: bool,
    /// Fail instead of warning when a real-time request is refused.
    #[arg(long)]
    strict: bool,
    /// No progress line.
    #[arg(long, short)]
    quiet: bool,
}

impl JitterArgs {
    fn options(&self) -> Options {
        Options {
            period: self.period,
            duration: self.duration,
            cpu: self.cpu.0,
            priority: self.priority,
            mode: self.mode,
            spin_us: self.spin_us,
            load: self.load,
            tasks: self.tasks,
            mlock_all: !self.no_mlock,
            hold_dma_latency: !self.no_dma_latency,
            strict: self.strict,
        }
    }
}

pub fn jitter(args: &JitterArgs) -> anyhow::Result<()> {
    use std::io::IsTerminal;

    let opts = args.options();
    opts.validate()?;
    let tty = std::io::stderr().is_terminal();
    let show = !args.quiet;
    if show {
        errln!(
            "hilbench jitter: {} ticks of {} ({} mode, load {}); Ctrl-C stops early",
            opts.expected_ticks(),
            hilbench::jitter::format_duration(opts.period),
            opts.mode,
            opts.load
        );
    }
    let mut calls = 0u64;
    let mut progress = |p: &Progress| {
        calls += 1;
        // about 4 updates a second in place on a terminal, a line every 5 s into a log
        if show && (tty || calls % 20 == 0) {
            progress_line(p, tty);
        }
    };
    let report = measure(&opts, &mut progress)?;
    if show && tty {
        errln!();
    }
    write_outputs(args, &report)
}

fn progress_line(p: &Progress, tty: bool) {
    let line = format!(
        "  {:6.2} / {:.2} s  ticks {:>9}  p99 {:8.1} us  max {:9.1} us  overruns {}",
        p.elapsed.as_secs_f64(),
        p.duration.as_secs_f64(),
        p.ticks,
        p.p99_ns as f64 / 1e3,
        p.max_ns as f64 / 1e3,
        p.overruns
    );
    if tty {
        crate::output::err(format_args!("\r\x1b[K{line}"));
    } else {
        errln!("{line}");
    }
}

/// Runs the measurement with the tasks `opts` asks for.
fn measure(opts: &Options, progress: &mut dyn FnMut(&Progress)) -> anyhow::Result<Report> {
    Ok(match opts.tasks {
        hilbench::jitter::Tasks::None => hilbench::jitter::run_with(
            opts,
            || Ok(hilbench::jitter::EmptyLoad),
            Some(&STOP),
            progress,
        )?,
        hilbench::jitter::Tasks::Control => {
            let loaded = Scenario::resolve(hilbench::DEFAULT_SCENARIO)?;
            hilbench::jitter::run_with(
                opts,
                move || hilbench::session::bench::control_load(&loaded).map_err(|e| e.to_string()),
                Some(&STOP),
                progress,
            )?
        }
    })
}

/// The table (stdout, or stderr when the JSON goes to stdout), the JSON and the plot.
fn write_outputs(args: &JitterArgs, report: &Report) -> anyhow::Result<()> {
    let json_to_stdout = args.json.as_deref().is_some_and(|p| p.as_os_str() == "-");
    let table = jitter_table(report);
    crate::output::human(json_to_stdout, format_args!("{table}"));
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(report).context("serialising the report")?;
        if json_to_stdout {
            outln!("{text}");
        } else {
            std::fs::write(path, text + "\n")
                .with_context(|| format!("writing {}", path.display()))?;
        }
    }
    if let Some(path) = &args.plot {
        #[cfg(feature = "plot")]
        hilbench::jitter::plot::write_plot(report, path)?;
        #[cfg(not(feature = "plot"))]
        anyhow::bail!(
            "--plot {}: this hilbench was built without the `plot` feature",
            path.display()
        );
    }
    Ok(())
}

/// The end-of-run table, laid out for readers of cyclictest's output (microseconds).
fn jitter_table(r: &Report) -> String {
    let mut out = setup_lines(r);
    out.push_str(&latency_rows(r));
    out.push_str(&late_lines(r));
    out
}

/// What ran and on what set-up (and the hog, if any).
fn setup_lines(r: &Report) -> String {
    let o = &r.options;
    let s = &r.setup;
    let stopped = match (r.stopped_early, crate::signals::received()) {
        (false, _) => String::new(),
        (true, None) => " (stopped early)".to_string(),
        (true, Some(sig)) => format!(" (stopped early by {sig})"),
    };
    let mut out = format!(
        "hilbench jitter: period {}, {} ticks in {:.2} s{stopped}, mode {}{}, load {}, tasks {}\n",
        hilbench::jitter::format_duration(o.period),
        r.ticks,
        r.wall_s,
        o.mode,
        if o.mode == hilbench::runtime::clock::WaitMode::Hybrid {
            format!(" (spin {} us)", o.spin_us)
        } else {
            String::new()
        },
        o.load,
        o.tasks,
    );
    out.push_str(&format!(
        "set-up: {} priority {}, CPU {}, mlockall {}, cpu_dma_latency {}, timer slack {} ns{}\n",
        s.policy,
        s.priority,
        s.cpu.map_or("any".to_string(), |c| c.to_string()),
        if s.mlocked { "yes" } else { "no" },
        if s.dma_latency_held {
            "held at 0"
        } else {
            "not held"
        },
        s.timer_slack_ns,
        if r.degraded {
            "  ** DEGRADED: not what was asked, see the warnings **"
        } else {
            ""
        },
    ));
    if let Some(h) = &r.hog {
        out.push_str(&format!(
            "load: {} hog on CPU {} ({}), {} rounds\n",
            h.load,
            h.cpu.map_or("any".to_string(), |c| c.to_string()),
            h.policy,
            h.rounds
        ));
    }
    out
}

/// The percentile table: wake-up latency with and without catch-up ticks, execution time.
fn latency_rows(r: &Report) -> String {
    let us = |ns: u64| ns as f64 / 1e3;
    let mut out = format!(
        "{:<24}{:>9}{:>9}{:>9}{:>9}{:>9}{:>10}{:>9}\n",
        "(us)", "min", "p50", "p90", "p99", "p99.9", "max", "avg"
    );
    let rows = [
        (
            "wake-up latency",
            &r.wake_latency,
            Some(r.wake_latency_mean_ns),
            1,
        ),
        ("  without catch-up", &r.wake_latency_no_catch_up, None, 1),
        ("execution per tick", &r.exec, Some(r.exec_mean_ns), 3),
    ];
    for (name, p, mean, digits) in rows {
        let mean = mean.map_or("-".to_string(), |m| format!("{:.digits$}", m / 1e3));
        out.push_str(&format!(
            "{name:<24}{:>9.digits$}{:>9.digits$}{:>9.digits$}{:>9.digits$}{:>9.digits$}{:>10.digits$}{mean:>9}\n",
            us(p.min_ns),
            us(p.p50_ns),
            us(p.p90_ns),
            us(p.p99_ns),
            us(p.p999_ns),
            us(p.max_ns),
        ));
    }
    out
}

/// Overruns, the cyclictest-style line, the latest wake-ups and the warnings.
fn late_lines(r: &Report) -> String {
    let us = |ns: u64| ns as f64 / 1e3;
    let mut out = format!(
        "overruns {} (longest run {}); {} catch-up ticks (run back to back after an overrun, \
         where cyclictest skips the missed periods); wake-ups more than 1 ms late: {}\n",
        r.overruns, r.max_consecutive_overruns, r.catch_up_ticks, r.wake_latency_over_1ms
    );
    out.push_str(&format!(
        "T: 0 P:{:2} I:{} C:{:8} Min:{:7} Avg:{:5} Max:{:8}   (cyclictest style, us)\n",
        r.setup.priority,
        r.options.period.as_micros(),
        r.ticks,
        (us(r.wake_latency.min_ns)).round() as u64,
        (r.wake_latency_mean_ns / 1e3).round() as u64,
        (us(r.wake_latency.max_ns)).round() as u64,
    ));
    if r.wake_latency_over_1ms > 0 {
        let late: Vec<String> = r
            .worst_ticks
            .iter()
            .filter(|t| t.wake_latency_ns > 1_000_000)
            .map(|t| format!("{} ({:.1} ms)", t.tick, t.wake_latency_ns as f64 / 1e6))
            .collect();
        out.push_str(&format!("latest wake-ups at tick: {}\n", late.join(", ")));
    }
    for w in r.setup.warnings.iter().chain(&r.warnings) {
        out.push_str(&format!("warning: {w}\n"));
    }
    out
}
