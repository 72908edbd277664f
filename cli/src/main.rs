//! The `hilbench` command line.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::Context;
use clap::{Parser, Subcommand};
use hilbench::DEFAULT_SCENARIO;
use hilbench::RealClockConfig;
use hilbench::RtSetup;
use hilbench::RunOptions;
use hilbench::RunReport;
use hilbench::Scenario;

/// Hardware-in-the-loop bench for a force-controlled grasping policy.
#[derive(Debug, Parser)]
#[command(name = "hilbench", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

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
    Emulate(EmulateArgs),
    /// Run the controller in real time against whatever answers on a real bus (the emulator
    /// or the real arm and sensor), recorded and judged as `run` does.
    Control(ControlArgs),
    /// Measure how precisely the real-time executor keeps time: wake-up latency and execution
    /// time per tick, as cyclictest reports them.
    Jitter(JitterArgs),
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
}

impl RunCommon {
    /// The run options these ask for (no real-time set-up), after checking the duration.
    fn options(&self, loaded: &hilbench::LoadedScenario) -> anyhow::Result<RunOptions<'static>> {
        if let Some(d) = self.duration {
            anyhow::ensure!(
                d.is_finite() && d > 0.0 && d <= 3600.0,
                "--duration {d}: expected seconds in (0, 3600]"
            );
        }
        let out = (!self.no_record).then(|| {
            self.out.clone().unwrap_or_else(|| {
                hilbench::session::bench::default_recording_path(&loaded.scenario.name)
            })
        });
        Ok(RunOptions {
            out,
            seed: self.seed,
            duration_s: self.duration,
            realtime: None,
            stop: Some(&STOP),
            recorder: None,
            overrun: self.overrun,
        })
    }
}

/// Prints the summary (and the JSON object with `--json`); true when every criterion passed.
fn report_and_verdict(
    loaded: &hilbench::LoadedScenario,
    report: &RunReport,
    wall: Instant,
    json: bool,
) -> anyhow::Result<bool> {
    print_report(&loaded.origin, report, wall.elapsed().as_secs_f64(), json);
    if json {
        println!(
            "{}",
            serde_json::to_string(report).context("serialising the summary")?
        );
    }
    Ok(report.summary.passed)
}

#[derive(Debug, clap::Args)]
struct RunArgs {
    /// A built-in scenario name (see `hilbench scenarios`) or a path to a scenario .toml file.
    #[arg(default_value = DEFAULT_SCENARIO)]
    scenario: String,
    #[command(flatten)]
    common: RunCommon,
    /// Run on the real-time clock (CPU 1, SCHED_FIFO 80, mlockall, cpu_dma_latency held)
    /// instead of the simulated lockstep clock.
    #[arg(long)]
    realtime: bool,
    /// Print the summary as one JSON object on stdout (human text goes to stderr).
    #[arg(long)]
    json: bool,
}

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::Relaxed);
}

fn install_signal_handlers() {
    let handler: extern "C" fn(libc::c_int) = on_signal;
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
        unsafe {
            libc::signal(sig, handler as libc::sighandler_t);
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Scenarios { template: true } => {
            print!("{}", Scenario::default().to_toml());
            ExitCode::SUCCESS
        }
        Command::Scenarios { template: false } => {
            for name in hilbench::builtin_names() {
                match Scenario::resolve(name) {
                    Ok(s) => println!("{name:<10} {}", s.scenario.description),
                    Err(e) => println!("{name:<10} (invalid: {e})"),
                }
            }
            ExitCode::SUCCESS
        }
        Command::Jitter(args) => match jitter(&args) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("hilbench jitter: {e:#}");
                ExitCode::from(2)
            }
        },
        Command::Emulate(args) => match emulate(&args) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                // The errors of these two commands already carry their causes in their text.
                eprintln!("hilbench emulate: {e}");
                ExitCode::from(2)
            }
        },
        Command::Control(args) => match control(&args) {
            Ok(true) => ExitCode::SUCCESS,
            Ok(false) => ExitCode::from(1),
            Err(e) => {
                eprintln!("hilbench control: {e}");
                ExitCode::from(2)
            }
        },
        Command::Run(args) => match run(&args) {
            Ok(true) => ExitCode::SUCCESS,
            Ok(false) => ExitCode::from(1),
            Err(e) => {
                eprintln!("hilbench: {e:#}");
                ExitCode::from(2)
            }
        },
    }
}

fn run(args: &RunArgs) -> anyhow::Result<bool> {
    let loaded = Scenario::resolve(&args.scenario)?;
    let mut opts = args.common.options(&loaded)?;
    opts.realtime = args
        .realtime
        .then(|| (RtSetup::recommended(), RealClockConfig::default()));
    install_signal_handlers();
    let wall = Instant::now();
    let report =
        hilbench::run(&loaded, &opts).with_context(|| format!("running {}", loaded.origin))?;
    report_and_verdict(&loaded, &report, wall, args.json)
}

fn print_report(origin: &str, r: &RunReport, wall_s: f64, json: bool) {
    let s = &r.summary;
    let mut out = String::new();
    let f =
        |v: Option<f64>, unit: &str| v.map_or("never".to_string(), |v| format!("{v:.3} {unit}"));
    let sim = s.duration_s;
    out.push_str(&format!(
        "hilbench run {} ({origin}), seed {}: {sim:.2} s {} in {wall_s:.2} s wall ({:.0}x real time), ended by {}\n",
        r.scenario,
        r.seed,
        if r.timing.simulated_clock { "simulated" } else { "on the real-time clock" },
        sim / wall_s.max(1e-9),
        r.ended_by,
    ));
    out.push_str(&format!(
        "  time to contact          {}\n",
        f(s.time_to_contact_s, "s")
    ));
    out.push_str(&format!(
        "  time to alignment        {}\n",
        f(s.time_to_alignment_s, "s")
    ));
    if let Some(m) = s.final_misalignment_deg {
        out.push_str(&format!("  final misalignment       {m:.3} deg\n"));
    }
    out.push_str(&format!(
        "  final |tau_x|, |tau_y|   {:.4}, {:.4} N m\n",
        s.final_abs_tau_x_nm, s.final_abs_tau_y_nm
    ));
    out.push_str(&format!(
        "  final F_z error          {:.1} % (F_z {:.2} N)\n",
        s.final_fz_error * 100.0,
        s.final_fz_n
    ));
    out.push_str(&format!(
        "  max |v_y| while gated    {:.3} mm/s; y travel while gated {:.2} mm, over the run {:.2} mm\n",
        s.max_vy_while_gated_mps * 1e3,
        s.y_travel_while_gated_m * 1e3,
        s.y_travel_total_m * 1e3
    ));
    let c = &s.counts;
    out.push_str(&format!(
        "  frames sent/received/rejected/dropped  {}/{}/{}/{}\n",
        c.frames_sent, c.frames_received, c.frames_rejected, c.frames_dropped
    ));
    out.push_str(&format!(
        "  overruns {} (policy {}), faults {}, arm speed after stop {:.2e} rad/s\n",
        c.overruns, r.overrun_policy, c.faults, r.final_joint_speed_radps
    ));
    if let Some(l) = &r.link {
        out.push_str(&format!("  {}\n", link_line(l)));
    }
    if let Some(c) = &r.ft300 {
        out.push_str(&format!(
            "  FT 300: {} stream frames, {} bad CRC, {} garbage bytes, {} stream losses\n",
            c.stream_frames, c.bad_crc_frames, c.stream_garbage_bytes, c.losses
        ));
    }
    if let Some(f) = &r.fault {
        out.push_str(&format!(
            "  fault                    {} at {:.3} s\n",
            f.cause,
            f.at.as_secs_f64()
        ));
    }
    if let Some(p) = &r.recording {
        let (n, d) = r
            .record_stats
            .as_ref()
            .map_or((0, 0), |st| (st.records_written, st.dropped_records));
        out.push_str(&format!(
            "  recording                {} ({n} records, {d} dropped)\n",
            p.display()
        ));
    }
    if let Some(rt) = &r.realtime {
        out.push_str(&format!(
            "  real-time set-up         {:?} prio {} cpu {:?} mlocked {} dma_latency {}\n",
            rt.policy, rt.priority, rt.cpu, rt.mlocked, rt.dma_latency_held
        ));
        for w in &rt.warnings {
            out.push_str(&format!("  warning: {w}\n"));
        }
    }
    for e in &r.errors {
        out.push_str(&format!("  error: {e}\n"));
    }
    out.push_str("  criteria:\n");
    for cr in &s.criteria {
        out.push_str(&format!(
            "    {} {:<28} {:.4} (limit {})\n",
            if cr.pass { "PASS" } else { "FAIL" },
            cr.name,
            cr.value,
            cr.limit
        ));
    }
    out.push_str(if s.passed { "PASS\n" } else { "FAIL\n" });
    if json {
        eprint!("{out}");
    } else {
        print!("{out}");
    }
}

// --- `hilbench emulate` and `hilbench control` ---

/// One summary line of a CAN link's state and counters, for `control` and `emulate` alike.
fn link_line(l: &hilbench::can::bridge::LinkStatus) -> String {
    let k = &l.counters;
    format!(
        "link {}: {:?}, bus {:?}; frames out/in {}/{}, receive ring overflows {}, transmit ring \
         full {}, not sent {}, garbage bytes {}, bad lines {}, bad packets {}, error frames {}, \
         I/O errors {}",
        l.name,
        l.state,
        l.bus_state,
        k.frames_sent,
        k.frames_received,
        k.rx_ring_overflows,
        k.tx_ring_full,
        k.tx_dropped,
        k.garbage_bytes,
        k.bad_lines,
        k.bad_packets,
        k.error_frames,
        k.io_errors
    )
}

/// The real-time options both split-process commands share.
#[derive(Debug, clap::Args)]
struct RtArgs {
    /// CPU core for the real-time thread, or `any`; the bus I/O and recorder threads stay
    /// unpinned on SCHED_OTHER, so the real-time thread preempts them on its core. Default 1
    /// for `control` and 0 for `emulate`, so the two loops of a two-terminal session on one
    /// machine do not queue behind each other on one core.
    #[arg(long, value_parser = parse_cpu, value_name = "N|any")]
    cpu: Option<CpuArg>,
    /// SCHED_FIFO priority, 1..=99; 0 stays on SCHED_OTHER.
    #[arg(long, default_value_t = 80)]
    priority: u8,
}

impl RtArgs {
    fn setup(&self, default_cpu: usize) -> RtSetup {
        let mut s = RtSetup::recommended();
        s.cpu = self.cpu.map_or(Some(default_cpu), |c| c.0);
        s.fifo_priority = (self.priority > 0).then_some(self.priority);
        s
    }
}

#[derive(Debug, clap::Args)]
struct EmulateArgs {
    /// A built-in scenario name or a path to a scenario .toml file: the surface, contact,
    /// arm and sensor to emulate.
    #[arg(default_value = DEFAULT_SCENARIO)]
    scenario: String,
    /// The bus: socketcan:IFACE, slcan:pty (a new pseudo-terminal; its path is printed),
    /// slcan-tcp:HOST:PORT (a TCP SLCAN adapter), cannelloni:LOCALPORT@HOST:PORT.
    #[arg(long, value_name = "SPEC")]
    can: String,
    /// Also emulate a Robotiq FT 300 on a serial link: `pty` (a new pseudo-terminal; its
    /// path is printed) or an existing port.
    #[arg(long, value_name = "pty|PORT")]
    ft300: Option<String>,
    /// Accept hosts from other machines (SLCAN TCP on 0.0.0.0, remote cannelloni peers).
    #[arg(long)]
    allow_remote: bool,
    /// cannelloni: longest time a frame waits to share a UDP packet (microseconds).
    #[arg(long, value_name = "US", default_value_t = hilbench::can::cannelloni::Config::default().flush_timeout_us)]
    cannelloni_flush_us: u32,
    /// SLCAN over TCP: disconnect a host that sends nothing for this long while its channel
    /// is closed (milliseconds; 0 never). A host with the channel open is never idle.
    #[arg(long, value_name = "MS", default_value_t = hilbench::can::slcan::transport::ServerConfig::default().idle_timeout_ms)]
    slcan_idle_timeout_ms: u32,
    /// SLCAN over TCP: disconnect a host that leaves a line unfinished (no CR or BEL) this
    /// long after its first byte (milliseconds).
    #[arg(long, value_name = "MS", default_value_t = hilbench::can::slcan::transport::ServerConfig::default().line_timeout_ms)]
    slcan_line_timeout_ms: u32,
    /// Stop after this many seconds (default: run until Ctrl-C or SIGTERM).
    #[arg(long, value_name = "S")]
    duration: Option<f64>,
    /// Override the scenario's seed (sensor noise and drift).
    #[arg(long, value_name = "N")]
    seed: Option<u64>,
    /// Keep the rig's state (arm pose, contact, sensor drift) from one controller session to
    /// the next, instead of starting each session from the scenario's start. A new session is
    /// a frame after 1 s of silence, or a new SLCAN TCP host.
    #[arg(long)]
    keep_state: bool,
    #[command(flatten)]
    rt: RtArgs,
    /// Print the end-of-run report as one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, clap::Args)]
struct ControlArgs {
    /// A built-in scenario name or a path to a scenario .toml file: the policy, gains,
    /// supervisor, duration and acceptance criteria.
    #[arg(default_value = DEFAULT_SCENARIO)]
    scenario: String,
    /// The bus: virtual, socketcan:IFACE, slcan:PORT[@BAUD], slcan-tcp:HOST:PORT,
    /// cannelloni:LOCALPORT@HOST:PORT.
    #[arg(long, value_name = "SPEC")]
    can: String,
    /// Read the F/T sensor as a Robotiq FT 300 on a serial port (19200 8N1), e.g.
    /// `ft300:/dev/ttyUSB0`, instead of the NETCANOEM on the bus.
    #[arg(long, value_name = "ft300:PORT")]
    ft: Option<String>,
    /// Let cannelloni talk to a peer on another machine.
    #[arg(long)]
    allow_remote: bool,
    /// cannelloni: longest time a frame waits to share a UDP packet (microseconds).
    #[arg(long, value_name = "US", default_value_t = hilbench::can::cannelloni::Config::default().flush_timeout_us)]
    cannelloni_flush_us: u32,
    #[command(flatten)]
    common: RunCommon,
    #[command(flatten)]
    rt: RtArgs,
    /// Print the summary as one JSON object on stdout (human text goes to stderr).
    #[arg(long)]
    json: bool,
}

fn parse_spec(text: &str) -> anyhow::Result<hilbench::BusSpec> {
    text.parse::<hilbench::BusSpec>()
        .map_err(|e| anyhow::anyhow!("--can: {e}"))
}

fn emulate(args: &EmulateArgs) -> anyhow::Result<()> {
    let spec = parse_spec(&args.can)?;
    let loaded = Scenario::resolve(&args.scenario)?;
    let ft300 = match args.ft300.as_deref() {
        None => None,
        Some("pty") => Some(hilbench::can::serial::Target::Pty),
        Some(p) => Some(hilbench::can::serial::Target::Port {
            path: p.to_string(),
            baud: hilbench::session::split::FT300_BAUD,
        }),
    };
    let mut bus = hilbench::can::spec::BusOptions::default();
    bus.cannelloni.allow_remote = args.allow_remote;
    bus.cannelloni.batch.flush_timeout_us = args.cannelloni_flush_us;
    let opts = hilbench::session::emulate::Options {
        can: Some(spec),
        ft300,
        allow_remote: args.allow_remote,
        bus,
        slcan_server: hilbench::can::slcan::transport::ServerConfig {
            idle_timeout_ms: args.slcan_idle_timeout_ms,
            line_timeout_ms: args.slcan_line_timeout_ms,
            ..hilbench::can::slcan::transport::ServerConfig::default()
        },
        seed: args.seed,
        duration_s: args.duration,
        keep_state: args.keep_state,
        setup: args.rt.setup(0),
        clock: RealClockConfig::default(),
    };
    install_signal_handlers();
    let emu = hilbench::Emulator::open(&loaded, &opts)?;
    let say = |s: String| {
        if args.json {
            eprintln!("{s}");
        } else {
            println!("{s}");
        }
    };
    say(format!(
        "hilbench emulate {} ({}): the virtual device is up; Ctrl-C or SIGTERM stops it",
        loaded.scenario.name, loaded.origin
    ));
    for ep in emu.endpoints() {
        say(format!(
            "  {:<7} {}  (hilbench control {})",
            ep.what, ep.address, ep.connect_with
        ));
    }
    use std::io::Write;
    let _ = std::io::stdout().flush();
    let quiet = args.json || !std::io::IsTerminal::is_terminal(&std::io::stderr());
    let report = emu.run(Some(&STOP), |t, c| {
        if !quiet {
            eprint!(
                "\r  t {:>7.1} s  frames rx {} tx {}  tx errors {}  bus errors {}   ",
                t.as_secs_f64(),
                c.frames_received,
                c.frames_sent,
                c.transmit_errors,
                c.bus_errors
            );
        }
    })?;
    if !quiet {
        eprintln!();
    }
    let c = &report.counters;
    say(format!(
        "hilbench emulate {}: ran {:.2} s, ended by {}\n  frames received/sent {}/{}, transmit errors {}, bus errors {}, rejected by arm/sensor {}/{}\n  final truth: in contact {}, misalignment {:.3} deg, normal force {:.2} N\n  overruns {}, wake-up latency p50/p99/max {}/{}/{} us",
        report.scenario,
        report.duration_s,
        report.ended_by,
        c.frames_received,
        c.frames_sent,
        c.transmit_errors,
        c.bus_errors,
        report.arm_rejected,
        report.netcanoem_rejected,
        report.final_in_contact,
        report.final_misalignment_deg,
        report.final_contact_force_n,
        report.timing.clock.overruns,
        report.timing.clock.wake_latency.p50_ns / 1000,
        report.timing.clock.wake_latency.p99_ns / 1000,
        report.timing.clock.wake_latency.max_ns / 1000,
    ));
    say(format!("  {}", link_line(&report.link)));
    if let Some(h) = &report.slcan_hosts {
        say(format!(
            "  SLCAN hosts: {} served, {} refused (busy), disconnected {} idle, {} mid-line, {} \
             not reading",
            h.hosts_served, h.hosts_refused, h.idle_timeouts, h.line_timeouts, h.write_timeouts
        ));
    }
    let c = &report.counters;
    say(format!(
        "  controller sessions: {}; the rig started again from the scenario's start {} times{}",
        c.sessions + 1,
        c.rig_resets,
        if c.rig_reset_errors > 0 {
            format!(
                " ({} restarts failed: the rig kept its state)",
                c.rig_reset_errors
            )
        } else {
            String::new()
        }
    ));
    if let Some(s) = &report.serial {
        say(format!(
            "  FT 300 link: {} bytes out, {} in",
            s.tx_bytes, s.rx_bytes
        ));
    }
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    }
    Ok(())
}

fn control(args: &ControlArgs) -> anyhow::Result<bool> {
    let spec = parse_spec(&args.can)?;
    let ft300_port = match args.ft.as_deref() {
        None => None,
        Some(f) => match f.strip_prefix("ft300:") {
            Some(p) if !p.is_empty() => Some(p.to_string()),
            _ => anyhow::bail!("--ft {f}: expected `ft300:PORT`, e.g. `ft300:/dev/ttyUSB0`"),
        },
    };
    let loaded = Scenario::resolve(&args.scenario)?;
    let mut run = args.common.options(&loaded)?;
    run.realtime = Some((args.rt.setup(1), RealClockConfig::default()));
    let mut bus = hilbench::can::spec::BusOptions::default();
    bus.cannelloni.allow_remote = args.allow_remote;
    bus.cannelloni.batch.flush_timeout_us = args.cannelloni_flush_us;
    install_signal_handlers();
    let opts = hilbench::session::control::Options {
        can: Some(spec),
        ft300_port,
        bus,
        run,
    };
    let wall = Instant::now();
    let report = hilbench::session::control::run(&loaded, &opts)?;
    report_and_verdict(&loaded, &report, wall, args.json)
}

// --- `hilbench jitter` ---

#[derive(Debug, clap::Args)]
struct JitterArgs {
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

fn jitter(args: &JitterArgs) -> anyhow::Result<()> {
    use std::io::IsTerminal;

    let opts = hilbench::jitter::Options {
        period: args.period,
        duration: args.duration,
        cpu: args.cpu.0,
        priority: args.priority,
        mode: args.mode,
        spin_us: args.spin_us,
        load: args.load,
        tasks: args.tasks,
        mlock_all: !args.no_mlock,
        hold_dma_latency: !args.no_dma_latency,
        strict: args.strict,
    };
    opts.validate()?;
    install_signal_handlers();
    let json_to_stdout = args.json.as_deref().is_some_and(|p| p.as_os_str() == "-");
    let tty = std::io::stderr().is_terminal();
    let show = !args.quiet;
    if show {
        eprintln!(
            "hilbench jitter: {} ticks of {} ({} mode, load {}); Ctrl-C stops early",
            opts.expected_ticks(),
            hilbench::jitter::format_duration(opts.period),
            opts.mode,
            opts.load
        );
    }
    let mut calls = 0u64;
    let mut progress = |p: &hilbench::jitter::Progress| {
        calls += 1;
        // about 4 updates a second in place on a terminal, a line every 5 s into a log
        if !show || (!tty && calls % 20 != 0) {
            return;
        }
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
            eprint!("\r\x1b[K{line}");
        } else {
            eprintln!("{line}");
        }
    };
    let report = match opts.tasks {
        hilbench::jitter::Tasks::None => hilbench::jitter::run_with(
            &opts,
            || Ok(hilbench::jitter::EmptyLoad),
            Some(&STOP),
            &mut progress,
        )?,
        hilbench::jitter::Tasks::Control => {
            let loaded = Scenario::resolve(hilbench::DEFAULT_SCENARIO)?;
            hilbench::jitter::run_with(
                &opts,
                move || hilbench::session::bench::control_load(&loaded).map_err(|e| e.to_string()),
                Some(&STOP),
                &mut progress,
            )?
        }
    };
    if show && tty {
        eprintln!();
    }
    let table = jitter_table(&report);
    if json_to_stdout {
        eprint!("{table}");
    } else {
        print!("{table}");
    }
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&report).context("serialising the report")?;
        if json_to_stdout {
            println!("{text}");
        } else {
            std::fs::write(path, text + "\n")
                .with_context(|| format!("writing {}", path.display()))?;
        }
    }
    if let Some(path) = &args.plot {
        #[cfg(feature = "plot")]
        hilbench::jitter::plot::write_plot(&report, path)?;
        #[cfg(not(feature = "plot"))]
        anyhow::bail!(
            "--plot {}: this hilbench was built without the `plot` feature",
            path.display()
        );
    }
    Ok(())
}

/// The end-of-run table, laid out for readers of cyclictest's output (microseconds).
fn jitter_table(r: &hilbench::jitter::Report) -> String {
    let o = &r.options;
    let s = &r.setup;
    let us = |ns: u64| ns as f64 / 1e3;
    let mut out = String::new();
    out.push_str(&format!(
        "hilbench jitter: period {}, {} ticks in {:.2} s{}, mode {}{}, load {}, tasks {}\n",
        hilbench::jitter::format_duration(o.period),
        r.ticks,
        r.wall_s,
        if r.stopped_early {
            " (stopped early)"
        } else {
            ""
        },
        o.mode,
        if o.mode == hilbench::runtime::clock::WaitMode::Hybrid {
            format!(" (spin {} us)", o.spin_us)
        } else {
            String::new()
        },
        o.load,
        o.tasks,
    ));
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
    out.push_str(&format!(
        "{:<24}{:>9}{:>9}{:>9}{:>9}{:>9}{:>10}{:>9}\n",
        "(us)", "min", "p50", "p90", "p99", "p99.9", "max", "avg"
    ));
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
    out.push_str(&format!(
        "overruns {} (longest run {}); {} catch-up ticks (run back to back after an overrun, \
         where cyclictest skips the missed periods); wake-ups more than 1 ms late: {}\n",
        r.overruns, r.max_consecutive_overruns, r.catch_up_ticks, r.wake_latency_over_1ms
    ));
    out.push_str(&format!(
        "T: 0 P:{:2} I:{} C:{:8} Min:{:7} Avg:{:5} Max:{:8}   (cyclictest style, us)\n",
        s.priority,
        o.period.as_micros(),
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
    for w in s.warnings.iter().chain(&r.warnings) {
        out.push_str(&format!("warning: {w}\n"));
    }
    out
}
