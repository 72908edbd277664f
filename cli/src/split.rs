//! `hilbench emulate` and `hilbench control`: the two halves of a split-process session on a
//! real bus.

use std::time::Instant;

use hilbench::DEFAULT_SCENARIO;
use hilbench::RealClockConfig;
use hilbench::RtSetup;
use hilbench::Scenario;

use crate::output::{errln, outln};
use crate::report::link_line;
use crate::signals::STOP;
use crate::{CpuArg, RunCommon, parse_cpu};

/// The real-time options both split-process commands share.
#[derive(Debug, clap::Args)]
pub struct RtArgs {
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
pub struct EmulateArgs {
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
    /// Stop after this many seconds (default: run until Ctrl-C, SIGTERM, SIGHUP or SIGQUIT).
    #[arg(long, value_name = "S")]
    duration: Option<f64>,
    /// Override the scenario's seed (sensor noise and drift).
    #[arg(long, value_name = "N")]
    seed: Option<u64>,
    /// Keep the rig's state (arm pose, contact, sensor drift) from one controller session to
    /// the next, instead of starting each session from the scenario's start (which happens
    /// when a new SLCAN TCP host connects, or at a frame after 1 s of silence).
    #[arg(long)]
    keep_state: bool,
    #[command(flatten)]
    rt: RtArgs,
    /// Print the end-of-run report as one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, clap::Args)]
pub struct ControlArgs {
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

/// The bus options both commands build from their cannelloni flags.
fn bus_options(allow_remote: bool, flush_us: u32) -> hilbench::can::spec::BusOptions {
    let mut bus = hilbench::can::spec::BusOptions::default();
    bus.cannelloni.allow_remote = allow_remote;
    bus.cannelloni.batch.flush_timeout_us = flush_us;
    bus
}

pub fn emulate(args: &EmulateArgs) -> anyhow::Result<()> {
    let spec = parse_spec(&args.can)?;
    let loaded = Scenario::resolve(&args.scenario)?;
    let opts = emulate_options(args, spec);
    let emu = hilbench::Emulator::open(&loaded, &opts)?;
    let say = |s: String| {
        if args.json {
            errln!("{s}");
        } else {
            outln!("{s}");
        }
    };
    say(format!(
        "hilbench emulate {} ({}): the virtual device is up; Ctrl-C or SIGTERM stops it",
        loaded.scenario.name,
        crate::output::escape_controls(&loaded.origin)
    ));
    for ep in emu.endpoints() {
        say(format!(
            "  {:<7} {}  (hilbench control {})",
            ep.what, ep.address, ep.connect_with
        ));
    }
    let quiet = args.json || !std::io::IsTerminal::is_terminal(&std::io::stderr());
    let mut report = emu.run(Some(&STOP), |t, c| {
        if !quiet {
            crate::output::err(format_args!(
                "\r  t {:>7.1} s  frames rx {} tx {}  tx errors {}  bus errors {}   ",
                t.as_secs_f64(),
                c.frames_received,
                c.frames_sent,
                c.transmit_errors,
                c.bus_errors
            ));
        }
    })?;
    if !quiet {
        errln!();
    }
    report.ended_by = crate::signals::ended_by(report.ended_by);
    for line in emulate_summary(&report) {
        say(line);
    }
    if args.json {
        outln!("{}", serde_json::to_string(&report)?);
    }
    Ok(())
}

fn emulate_options(
    args: &EmulateArgs,
    spec: hilbench::BusSpec,
) -> hilbench::session::emulate::Options {
    let ft300 = match args.ft300.as_deref() {
        None => None,
        Some("pty") => Some(hilbench::can::serial::Target::Pty),
        Some(p) => Some(hilbench::can::serial::Target::Port {
            path: p.to_string(),
            baud: hilbench::session::split::FT300_BAUD,
        }),
    };
    hilbench::session::emulate::Options {
        can: Some(spec),
        ft300,
        allow_remote: args.allow_remote,
        bus: bus_options(args.allow_remote, args.cannelloni_flush_us),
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
    }
}

/// The emulator's end-of-run lines.
fn emulate_summary(report: &hilbench::session::emulate::Report) -> Vec<String> {
    let c = &report.counters;
    let mut lines = vec![format!(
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
    )];
    lines.push(format!("  {}", link_line(&report.link)));
    for f in &report.faults {
        lines.push(format!(
            "  fault {} ({}) {} at {:.3} s, {} hit",
            f.index, f.kind, f.phase, f.at_s, f.affected
        ));
    }
    if let Some(h) = &report.slcan_hosts {
        lines.push(format!(
            "  SLCAN hosts: {} served, {} refused (busy), disconnected {} idle, {} mid-line, {} \
             not reading",
            h.hosts_served, h.hosts_refused, h.idle_timeouts, h.line_timeouts, h.write_timeouts
        ));
    }
    let c = &report.counters;
    lines.push(format!(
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
        lines.push(format!(
            "  FT 300 link: {} bytes out, {} in",
            s.tx_bytes, s.rx_bytes
        ));
    }
    lines
}

pub fn control(args: &ControlArgs) -> anyhow::Result<u8> {
    let spec = parse_spec(&args.can)?;
    let ft300_port = match args.ft.as_deref() {
        None => None,
        Some(f) => match f.strip_prefix("ft300:") {
            Some(p) if !p.is_empty() => Some(p.to_string()),
            _ => anyhow::bail!("--ft {f}: expected `ft300:PORT`, e.g. `ft300:/dev/ttyUSB0`"),
        },
    };
    anyhow::ensure!(
        !args.common.no_gain_check,
        "--no-gain-check is for simulated runs only: `control` may drive a real arm, and an \
         unstable loop must never reach one"
    );
    let loaded = Scenario::resolve(&args.scenario)?;
    let mut run = args.common.options(&loaded)?;
    run.realtime = Some((args.rt.setup(1), RealClockConfig::default()));
    let opts = hilbench::session::control::Options {
        can: Some(spec),
        ft300_port,
        bus: bus_options(args.allow_remote, args.cannelloni_flush_us),
        run,
    };
    let wall = Instant::now();
    let mut report = hilbench::session::control::run(&loaded, &opts)?;
    crate::report::report_and_verdict(&loaded.origin, &mut report, wall, args.json)
}
