//! `hilbench emulate`: the scenario's rig (arm, NETCANOEM, optionally the FT 300) ticking in
//! real time on a real bus, as the device side of a two-process session.

use super::split::{SplitError, io_off_rt_core, spec_err};
use crate::can::BusError;
use crate::can::CanBus;
use crate::can::Received;
use crate::can::bridge::TransportError;
use crate::can::serial;
use crate::can::serial::ByteIo;
use crate::can::slcan;
use crate::can::spec::BusOptions;
use crate::can::spec::BusSpec;
use crate::can::spec::RealBus;
use crate::can::spec::open_bus;
use crate::record::RecordSink;
use crate::runtime::clock::RealClock;
use crate::runtime::clock::RealClockConfig;
use crate::runtime::clock::RtReport;
use crate::runtime::clock::RtSetup;
use crate::runtime::clock::monotonic_ns;
use crate::runtime::exec::ExecConfig;
use crate::runtime::exec::Executor;
use crate::runtime::exec::OverrunPolicy;
use crate::runtime::exec::Schedule;
use crate::runtime::exec::System;
use crate::runtime::exec::TaskId;
use crate::runtime::exec::TickTiming;
use crate::runtime::exec::TimingReport;
use crate::session::bench::BenchError;
use crate::session::bench::fault_events;
use crate::session::bench::ft300_receive;
use crate::session::bench::ft300_transmit;
use crate::session::bench::injector_for;
use crate::session::bench::realtime_executor;
use crate::session::scenario::LoadedScenario;
use crate::session::stop::{self as stop_path, Stoppable};
use firmware_sim::CanFrame;
use firmware_sim::device::Device;
use firmware_sim::fault::Injector;
use firmware_sim::rig::Rig;
use firmware_sim::util::time::SimTime;
use serde::Serialize;
use std::ops::ControlFlow;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

/// One way to reach the emulator, printed when it starts.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Endpoint {
    /// What it carries (`CAN`, `FT 300`).
    pub what: &'static str,
    /// Where: an interface, a pty path, an address.
    pub address: String,
    /// The `hilbench control` argument that connects to it.
    pub connect_with: String,
}

/// How to run the emulator.
#[derive(Debug, Clone, Default)]
pub struct Options {
    /// The CAN side: `socketcan:IFACE`, `slcan:pty`, `slcan-tcp:HOST:PORT`,
    /// `cannelloni:LOCALPORT@HOST:PORT`.
    pub can: Option<BusSpec>,
    /// Serve the FT 300's stream here (a new pty, or an existing port at 19 200 baud).
    pub ft300: Option<serial::Target>,
    /// Accept hosts from other machines (SLCAN over TCP on every interface, cannelloni
    /// peers that are not on this machine).
    pub allow_remote: bool,
    /// Backend settings.
    pub bus: BusOptions,
    /// The SLCAN adapter served on `slcan:pty` or `slcan-tcp:`, and the TCP server's
    /// idle and unfinished-line timeouts. Default [`slcan::transport::ServerConfig::default`].
    pub slcan_server: slcan::transport::ServerConfig,
    /// Override the scenario's seed.
    pub seed: Option<u64>,
    /// Stop after this long (s); `None` runs until stopped.
    pub duration_s: Option<f64>,
    /// Keep the rig's state from one controller session to the next instead of starting each
    /// from the scenario's start (`--keep-state`).
    pub keep_state: bool,
    /// Real-time set-up of the device thread.
    pub setup: RtSetup,
    /// The clock.
    pub clock: RealClockConfig,
}

/// The device side's bus.
#[derive(Debug)]
enum DeviceBus {
    Real(RealBus),
    Slcan(slcan::transport::Server),
}

impl DeviceBus {
    /// The link's state and counters (ring overflows, I/O errors, frames each way).
    fn status(&mut self) -> crate::can::bridge::LinkStatus {
        match self {
            DeviceBus::Real(b) => b.status(),
            DeviceBus::Slcan(s) => s.bus().status(),
        }
    }

    fn align_to(&mut self, now: SimTime) {
        match self {
            DeviceBus::Real(b) => b.align_to(now),
            DeviceBus::Slcan(s) => s.bus().align_to(now),
        }
    }

    /// The SLCAN TCP server's hosts served, refused and timed out.
    fn host_counters(&self) -> Option<slcan::transport::ServerCounters> {
        match self {
            DeviceBus::Real(_) => None,
            DeviceBus::Slcan(s) => s.host_counters(),
        }
    }

    /// Waits (at most `timeout`) for the I/O thread to take every queued frame.
    fn drain_tx(&mut self, timeout: Duration) -> bool {
        match self {
            DeviceBus::Real(b) => b.drain_tx(timeout),
            DeviceBus::Slcan(s) => s.bus().drain_tx(timeout),
        }
    }
}

impl CanBus for DeviceBus {
    fn transmit(&mut self, frame: &firmware_sim::util::frame::CanFrame) -> Result<(), BusError> {
        match self {
            DeviceBus::Real(b) => b.transmit(frame),
            DeviceBus::Slcan(s) => s.transmit(frame),
        }
    }

    fn receive(&mut self) -> Result<Option<Received>, BusError> {
        match self {
            DeviceBus::Real(b) => b.receive(),
            DeviceBus::Slcan(s) => s.receive(),
        }
    }
}

fn is_loopback(host: &str) -> bool {
    matches!(host, "127.0.0.1" | "localhost" | "::1")
}

/// Opens the device side of `spec`: the bus itself, or the SLCAN adapter the emulator serves,
/// and how the controller reaches it.
fn open_device_bus(
    spec: &BusSpec,
    allow_remote: bool,
    options: &BusOptions,
    slcan_server: &slcan::transport::ServerConfig,
    origin_ns: u64,
) -> Result<(DeviceBus, Endpoint), SplitError> {
    let open_err = |source| SplitError::Open {
        what: format!("--can {spec}"),
        source,
    };
    match spec {
        BusSpec::Virtual => Err(spec_err(
            spec,
            "`virtual` is the in-process bus, which `hilbench run` uses with the emulator and \
             the controller in one process; give the emulator a real bus, e.g. \
             `socketcan:vcan0`, `slcan:pty`, `slcan-tcp:127.0.0.1:5000`",
        )),
        BusSpec::SocketCan { iface } => {
            let bus = open_bus(spec, options, origin_ns).map_err(open_err)?;
            let endpoint = can_endpoint(
                format!("SocketCAN interface {iface}"),
                format!("--can socketcan:{iface}"),
            );
            Ok((DeviceBus::Real(bus), endpoint))
        }
        BusSpec::Slcan { port, .. } if port == "pty" => {
            serve_slcan_pty(slcan_server, options, origin_ns).map_err(open_err)
        }
        BusSpec::Slcan { port, .. } => Err(spec_err(
            spec,
            format!(
                "the emulator is the SLCAN adapter: it serves `slcan:pty` (a new \
                 pseudo-terminal, path printed) or `slcan-tcp:HOST:PORT`, not an existing port \
                 `{port}`"
            ),
        )),
        BusSpec::SlcanTcp { host, port } => {
            let any = listens_on_every_interface(spec, host, allow_remote)?;
            let server = slcan::transport::Server::tcp_with(
                *port,
                any,
                slcan_server,
                &options.io,
                origin_ns,
            )
            .map_err(open_err)?;
            let spec = server.endpoint().client_spec();
            let addr = spec.strip_prefix("slcan-tcp:").unwrap_or(&spec).to_string();
            let endpoint = can_endpoint(
                format!("SLCAN adapter on tcp {addr} (python-can: socket://{addr})"),
                format!("--can {spec}"),
            );
            Ok((DeviceBus::Slcan(server), endpoint))
        }
        BusSpec::Cannelloni {
            local_port,
            remote_host,
            remote_port,
        } => {
            let mut options = options.clone();
            options.cannelloni.allow_remote |= allow_remote;
            let bus = open_bus(spec, &options, origin_ns).map_err(open_err)?;
            let endpoint = can_endpoint(
                format!("cannelloni peer {remote_host}:{remote_port}"),
                format!("--can cannelloni:{remote_port}@THIS_HOST:{local_port}"),
            );
            Ok((DeviceBus::Real(bus), endpoint))
        }
    }
}

/// Serves the SLCAN adapter on a new pseudo-terminal.
fn serve_slcan_pty(
    slcan_server: &slcan::transport::ServerConfig,
    options: &BusOptions,
    origin_ns: u64,
) -> Result<(DeviceBus, Endpoint), TransportError> {
    let server = slcan::transport::Server::pty(&slcan_server.adapter, &options.io, origin_ns)?;
    let path = server
        .pty_path()
        .map(|p| p.display().to_string())
        .unwrap_or_default();
    let endpoint = can_endpoint(
        format!("SLCAN adapter on pty {path}"),
        format!("--can slcan:{path}"),
    );
    Ok((DeviceBus::Slcan(server), endpoint))
}

/// The emulator's CAN endpoint at `address`, reached with `connect_with`.
fn can_endpoint(address: String, connect_with: String) -> Endpoint {
    Endpoint {
        what: "CAN",
        address,
        connect_with,
    }
}

/// Whether the SLCAN TCP server of `spec` listens on every interface (`0.0.0.0` or `::`, only
/// with `allow_remote`) rather than on this machine's loopback `host`; any other host is an
/// error.
fn listens_on_every_interface(
    spec: &BusSpec,
    host: &str,
    allow_remote: bool,
) -> Result<bool, SplitError> {
    let any = matches!(host, "0.0.0.0" | "::");
    if !is_loopback(host) && !any {
        return Err(spec_err(
            spec,
            "the emulator listens on this machine: give 127.0.0.1 (or 0.0.0.0 with \
             --allow-remote)",
        ));
    }
    if any && !allow_remote {
        return Err(spec_err(
            spec,
            "listening on every interface exposes the emulator to the network: pass \
             --allow-remote, or use 127.0.0.1",
        ));
    }
    Ok(any)
}

/// Counters of the emulator's device task.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Counters {
    /// Frames taken off the bus and handed to the rig.
    pub frames_received: u64,
    /// Frames the rig sent.
    pub frames_sent: u64,
    /// Frames the bus refused (queue full, no host).
    pub transmit_errors: u64,
    /// Ticks in which receiving failed (bus-off, link down).
    pub bus_errors: u64,
    /// FT 300 bytes the serial link refused.
    pub serial_bytes_lost: u64,
    /// Controller sessions after the first (a frame after [`SESSION_GAP_S`] of silence, or a
    /// new SLCAN TCP host).
    pub sessions: u64,
    /// Times the rig started again from the scenario's start for a new session.
    pub rig_resets: u64,
    /// Times starting it again failed (the rig kept its state).
    pub rig_reset_errors: u64,
}

struct EmuLoop {
    bus: DeviceBus,
    serial: Option<serial::Link>,
    rig: Rig,
    aligned: bool,
    counters: Counters,
    /// The rig's configuration and seed, to start it again for a new controller session.
    rig_config: firmware_sim::rig::Config,
    seed: u64,
    /// Start of the current session on the emulator's clock: the rig's time is `now - origin`,
    /// so every session starts at the scenario's t = 0.
    origin: SimTime,
    /// When the host last sent a frame.
    last_rx: Option<SimTime>,
    /// Hosts the SLCAN TCP server had served at the last check.
    hosts_seen: u64,
    /// Start each new controller session from the scenario's start (the default).
    reset_between_sessions: bool,
    /// The scenario's `[[faults]]`, device side (`None` without faults); built again with
    /// the rig for a new session.
    faults: Option<Injector>,
    /// The injector as built, to start it again for a new session.
    faults_fresh: Option<Injector>,
    /// Frames the fault layer lets through now: (to the rig, to the host).
    fault_frames: (Vec<CanFrame>, Vec<CanFrame>),
    /// The policy's gate parameters `(alpha, F_s)`, for the `gated` trigger: the device
    /// has no controller to ask, so it computes the gate from the true lateral force.
    gate: (f64, f64),
    /// The faults' starts and ends so far (at most [`FAULT_LOG_MAX`]).
    fault_log: Vec<FaultLine>,
}

/// Most fault starts and ends an emulator's report keeps (every session's).
pub const FAULT_LOG_MAX: usize = 4096;

/// An injected fault began or ended, device side.
#[derive(Debug, Clone, Serialize)]
pub struct FaultLine {
    /// Position in the scenario's `[[faults]]`, from 1.
    pub index: usize,
    /// The kind.
    pub kind: &'static str,
    /// `start` or `end`.
    pub phase: &'static str,
    /// When, on the rig's clock of its session (s).
    pub at_s: f64,
    /// Frames or bytes it had hit by then.
    pub affected: u64,
}

/// Silence from the host longer than this, then a frame, is a new controller session.
pub const SESSION_GAP_S: f64 = 1.0;

impl EmuLoop {
    /// Puts what the rig has to send on the bus, through the fault layer when there is one.
    fn transmit_pending(&mut self) {
        let out = &mut self.fault_frames.1;
        while let Some(f) = self.rig.poll_transmit() {
            match self.faults.as_mut() {
                Some(inj) => inj.to_controller(f, out),
                None => out.push(f),
            }
        }
        for f in out.drain(..) {
            match self.bus.transmit(&f) {
                Ok(()) => self.counters.frames_sent += 1,
                Err(_) => self.counters.transmit_errors += 1,
            }
        }
    }

    /// A frame from the host, through the fault layer, to the rig at `at`.
    fn deliver(&mut self, at: SimTime, frame: CanFrame) {
        match self.faults.as_mut() {
            Some(inj) => {
                let into = &mut self.fault_frames.0;
                inj.to_device(frame, into);
                for f in into.drain(..) {
                    self.rig.handle_frame(at, &f);
                }
            }
            None => self.rig.handle_frame(at, &frame),
        }
    }

    /// The fault layer's tick at rig time `now`: starts and ends faults (the `gated` trigger
    /// from the true lateral force through the policy's gate), and hands over the frames
    /// that come due; each start and end goes into the report.
    fn faults_tick(&mut self, now: SimTime) {
        let Some(inj) = self.faults.as_mut() else {
            return;
        };
        let truth = self.rig.truth();
        let (alpha, f_s) = self.gate;
        let f_y = truth.contact.wrench_sensor.force_n.y;
        let gate = 1.0 - alpha * (f_y.abs() / f_s).tanh();
        let gated = truth.contact.in_contact && gate < crate::session::summary::GATED_BELOW;
        inj.update(now, fault_events(truth, gated), &mut self.rig);
        for e in inj.drain_log() {
            if self.fault_log.len() < FAULT_LOG_MAX {
                self.fault_log.push(FaultLine {
                    index: e.index + 1,
                    kind: e.kind.as_str(),
                    phase: e.phase.as_str(),
                    at_s: e.at.as_secs_f64(),
                    affected: e.affected,
                });
            }
        }
        let (into, out) = &mut self.fault_frames;
        inj.release(into, out);
        for f in into.drain(..) {
            self.rig.handle_frame(now, &f);
        }
    }
}

impl EmuLoop {
    /// Called every tick, `frame` when a frame from the host arrived. A new controller
    /// session is a frame after [`SESSION_GAP_S`] of silence from the host, or a new SLCAN TCP
    /// host (seen at once, before its first frame); the rig then starts again from the
    /// scenario's start (unless told to keep its state). Starting the rig again allocates; it
    /// happens between sessions. After a silence on SocketCAN or cannelloni the new
    /// controller may see one status frame of the old rig before its first frame arrives.
    fn watch_session(&mut self, now: SimTime, frame: bool) {
        let hosts = self.bus.host_counters().map_or(0, |c| c.hosts_served);
        let new_host = hosts > self.hosts_seen && self.hosts_seen > 0 && self.last_rx.is_some();
        self.hosts_seen = hosts;
        // A frame after a silence starts a new session (a stall of the controller shorter
        // than the gap does not); a new SLCAN host does at once, before its first frame.
        let after_gap = frame
            && self
                .last_rx
                .is_some_and(|t| now.as_secs_f64() - t.as_secs_f64() > SESSION_GAP_S);
        if frame {
            self.last_rx = Some(now);
        }
        if !(after_gap || new_host) {
            return;
        }
        // A new host's session starts its watch with its first frame.
        if new_host {
            self.last_rx = None;
        }
        self.counters.sessions += 1;
        if !self.reset_between_sessions {
            return;
        }
        match Rig::new(&self.rig_config, self.seed) {
            Ok(rig) => {
                self.rig = rig;
                self.faults.clone_from(&self.faults_fresh);
                self.origin = now;
                self.counters.rig_resets += 1;
            }
            Err(_) => self.counters.rig_reset_errors += 1,
        }
    }
}

impl System for EmuLoop {
    type Error = BusError;

    fn run_task(&mut self, _task: TaskId, now: SimTime, _tick: u64) -> Result<(), BusError> {
        if !self.aligned {
            self.bus.align_to(now);
            self.aligned = true;
        }
        loop {
            match self.bus.receive() {
                Ok(Some(rx)) => {
                    self.counters.frames_received += 1;
                    self.watch_session(now, true);
                    let at = SimTime::from_nanos(
                        rx.timestamp
                            .min(now)
                            .saturating_since(self.origin)
                            .as_nanos() as u64,
                    );
                    self.deliver(at, rx.frame);
                    // A board puts each reply on the bus before the next request arrives;
                    // after a stall many requests arrive in one tick, and holding all their
                    // replies until the end of it would overflow the firmware's reply queue
                    // (the NETCANOEM's holds 8 READ_SG replies) and latch its CAN-error bit.
                    self.transmit_pending();
                }
                Ok(None) => break,
                Err(_) => {
                    self.counters.bus_errors += 1;
                    break;
                }
            }
        }
        self.watch_session(now, false);
        let now = SimTime::from_nanos(now.saturating_since(self.origin).as_nanos() as u64);
        self.faults_tick(now);
        let link_down = self.faults.as_ref().is_some_and(Injector::link_down);
        if let Some(link) = self.serial.as_mut() {
            if link_down {
                let mut sink = [0u8; 256];
                while link.read(&mut sink) > 0 {}
            } else {
                ft300_receive(&mut self.rig, link, now);
            }
        }
        self.rig.handle_tick(now);
        self.transmit_pending();
        if let Some(link) = self.serial.as_mut() {
            self.counters.serial_bytes_lost +=
                ft300_transmit(&mut self.rig, link, self.faults.as_mut());
        }
        Ok(())
    }
}

impl Stoppable for EmuLoop {
    /// The device has no arm command to stop (the emulated arm stops on its own watchdog
    /// when the controller's commands stop) and no recording.
    fn stop_parts(&mut self) -> Option<(&mut bool, &mut Option<RecordSink>)> {
        None
    }

    fn record_tick(&mut self, _t: &TickTiming) {}

    /// Lets the last replies and status frames leave, and the FT 300's last bytes.
    fn drain(&mut self, _now: SimTime, problems: &mut Vec<String>) {
        if let Some(link) = self.serial.as_mut()
            && !link.flush(Duration::from_millis(200))
        {
            problems.push("the FT 300's last bytes did not leave the port within 200 ms".into());
        }
        if !self.bus.drain_tx(Duration::from_millis(500)) {
            problems.push("frames still queued for the CAN link after 500 ms at exit".into());
        }
    }
}

/// What an emulator run did.
#[derive(Debug, Serialize)]
pub struct Report {
    /// Scenario name.
    pub scenario: String,
    /// Seed used.
    pub seed: u64,
    /// How the run ended.
    pub ended_by: &'static str,
    /// How long it ran (s).
    pub duration_s: f64,
    /// Frame counters.
    pub counters: Counters,
    /// The FT 300 link's byte counters, when served.
    pub serial: Option<serial::LinkCounters>,
    /// The CAN link's state and counters: among them frames the real-time loop did not take
    /// in time (`rx_ring_overflows`) and frames it could not queue (`tx_ring_full`).
    pub link: crate::can::bridge::LinkStatus,
    /// For an SLCAN TCP server: the hosts it served, refused (another host was connected)
    /// and disconnected for idling or leaving a line unfinished.
    pub slcan_hosts: Option<slcan::transport::ServerCounters>,
    /// Frames the arm firmware refused (CRC, alive counter, format).
    pub arm_rejected: u64,
    /// Frames the NETCANOEM firmware refused.
    pub netcanoem_rejected: u64,
    /// The scenario's `[[faults]]` as they began and ended, device side.
    pub faults: Vec<FaultLine>,
    /// Ground truth at the end: in contact.
    pub final_in_contact: bool,
    /// Ground truth at the end: misalignment (deg).
    pub final_misalignment_deg: f64,
    /// Ground truth at the end: the true normal force on the tool (N, pressing).
    pub final_contact_force_n: f64,
    /// Ground truth at the end: the largest joint speed (rad/s).
    pub final_joint_speed_radps: f64,
    /// Executor timing.
    pub timing: TimingReport,
    /// The real-time set-up it got.
    pub realtime: RtReport,
    /// Every error while it ran or stopped, one line each.
    pub errors: Vec<String>,
}

/// The virtual device on a real bus, in real time. See the module docs.
pub struct Emulator {
    exec: Executor<RealClock>,
    sys: EmuLoop,
    task: TaskId,
    endpoints: Vec<Endpoint>,
    scenario: String,
    seed: u64,
    end: Option<SimTime>,
    realtime: RtReport,
    _session: crate::runtime::clock::RtSession,
}

impl std::fmt::Debug for Emulator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Emulator")
            .field("scenario", &self.scenario)
            .field("endpoints", &self.endpoints)
            .finish()
    }
}

impl Emulator {
    /// Builds the rig, opens the bus (and the FT 300 link) and applies the real-time set-up
    /// to the calling thread. The endpoints are ready when this returns.
    pub fn open(loaded: &LoadedScenario, opts: &Options) -> Result<Emulator, SplitError> {
        let sc = &loaded.scenario;
        let Some(spec) = &opts.can else {
            return Err(SplitError::Spec {
                spec: String::new(),
                problem: "the emulator needs a bus: --can socketcan:IFACE | slcan:pty | \
                          slcan-tcp:HOST:PORT | cannelloni:LOCALPORT@HOST:PORT"
                    .into(),
            });
        };
        let scenario_err = |message: String| {
            SplitError::Bench(BenchError::Scenario {
                origin: loaded.origin.clone(),
                message,
            })
        };
        if let Some(d) = opts.duration_s {
            if !(d.is_finite() && d > 0.0) {
                return Err(scenario_err(format!(
                    "--duration {d}: expected a positive number of seconds"
                )));
            }
        }
        let seed = opts.seed.unwrap_or(sc.seed);
        let mut rig_cfg = sc.rig_config().map_err(scenario_err)?;
        rig_cfg.ft300_enabled = opts.ft300.is_some();
        let rig = Rig::new(&rig_cfg, seed).map_err(|e| scenario_err(e.to_string()))?;
        // The controller's host is not the emulator's: its faults cannot run here.
        if let Some((i, f)) = sc
            .faults
            .iter()
            .enumerate()
            .find(|(_, f)| f.kind.group() == firmware_sim::fault::FaultGroup::Host)
        {
            return Err(scenario_err(format!(
                "faults[{i}].kind: fault {}: `{}` acts on the controller's host, and the \
                 emulator is the device: run it in-process with `hilbench run`",
                i + 1,
                f.kind
            )));
        }
        let mut device_side = loaded.clone();
        if opts.ft300.is_some() {
            device_side.scenario.controller.sensor =
                crate::control::controller::FtSensorKind::Ft300;
        }
        let faults = injector_for(&device_side, seed)?;
        let bus_opts = io_off_rt_core(&opts.bus, &opts.setup);
        let (bus, can_ep) = open_device_bus(
            spec,
            opts.allow_remote,
            &bus_opts,
            &opts.slcan_server,
            monotonic_ns(),
        )?;
        let mut endpoints = vec![can_ep];
        let serial = match &opts.ft300 {
            Some(t) => {
                let link = serial::Link::open(t).map_err(|source| SplitError::Open {
                    what: "--ft300".into(),
                    source,
                })?;
                let (address, connect) = match (t, link.pty_path()) {
                    (_, Some(p)) => (format!("pty {}", p.display()), p.display().to_string()),
                    (serial::Target::Port { path, .. }, None) => (path.clone(), path.clone()),
                    (serial::Target::Pty, None) => (String::new(), String::new()),
                };
                endpoints.push(Endpoint {
                    what: "FT 300",
                    address,
                    connect_with: format!("--ft ft300:{connect}"),
                });
                Some(link)
            }
            None => None,
        };
        let mut schedule = Schedule::new();
        let task = schedule
            .add("device", 1, 0)
            .map_err(|e| BenchError::Exec(e.to_string()))?;
        // A device does not stop for a late tick: log overruns, never halt.
        let exec_cfg = ExecConfig {
            overrun: OverrunPolicy::LogOnly,
            ..sc.executor
        };
        let (exec, session) = realtime_executor(&opts.setup, &opts.clock, schedule, exec_cfg)?;
        let realtime = session.report().clone();
        Ok(Emulator {
            exec,
            sys: EmuLoop {
                bus,
                serial,
                rig,
                aligned: false,
                counters: Counters::default(),
                rig_config: rig_cfg,
                seed,
                origin: SimTime::ZERO,
                last_rx: None,
                hosts_seen: 0,
                reset_between_sessions: !opts.keep_state,
                faults_fresh: faults.clone(),
                faults,
                fault_frames: (Vec::with_capacity(64), Vec::with_capacity(64)),
                gate: (sc.policy.alpha, sc.policy.f_s_n),
                fault_log: Vec::new(),
            },
            task,
            endpoints,
            scenario: sc.name.clone(),
            seed,
            end: opts
                .duration_s
                .map(|d| SimTime::from_nanos((d * 1e9).round() as u64)),
            realtime,
            _session: session,
        })
    }

    /// Where hosts reach the emulator.
    pub fn endpoints(&self) -> &[Endpoint] {
        &self.endpoints
    }

    /// Runs until `stop` is set or the duration is over; `progress` is called about once a
    /// second (off the tick's critical path: it runs between ticks) with the counters.
    pub fn run(
        mut self,
        stop: Option<&AtomicBool>,
        mut progress: impl FnMut(SimTime, &Counters),
    ) -> Result<Report, SplitError> {
        let mut when = match self.end {
            Some(t) => crate::runtime::exec::StopWhen::before(t),
            None => crate::runtime::exec::StopWhen::never(),
        };
        if let Some(flag) = stop {
            when = when.or_flag(flag);
        }
        let mut next_progress = SimTime::from_millis(1000);
        let ran = self
            .exec
            .run_until(&mut self.sys, when, |s, t: &TickTiming| {
                if t.clock.deadline >= next_progress {
                    progress(t.clock.deadline, &s.counters);
                    next_progress = t.clock.deadline + Duration::from_secs(1);
                }
                ControlFlow::Continue(())
            });
        let mut errors = Vec::new();
        let ended_by = match &ran {
            Ok(crate::runtime::exec::StopReason::Flag) => "stop requested (signal)",
            Ok(_) => "end of duration",
            Err(e) => {
                errors.push(format!("the run stopped early: {e}"));
                "error"
            }
        };
        let stopped = stop_path::stop(
            &mut self.exec,
            &mut self.sys,
            None,
            &[self.task],
            ended_by,
            0.0,
        );
        errors.extend(stopped.problems);
        let timing = stopped.timing;
        let truth = *self.sys.rig.truth();
        let c = truth.contact;
        Ok(Report {
            scenario: self.scenario,
            seed: self.seed,
            ended_by,
            duration_s: crate::runtime::clock::Clock::now(self.exec.clock()).as_secs_f64(),
            counters: self.sys.counters,
            serial: self.sys.serial.as_ref().map(|l| l.counters()),
            link: self.sys.bus.status(),
            slcan_hosts: self.sys.bus.host_counters(),
            arm_rejected: self.sys.rig.arm_counters().rejected_total(),
            netcanoem_rejected: self.sys.rig.netcanoem_status().invalid_frames(),
            final_in_contact: c.in_contact,
            final_misalignment_deg: c.misalignment_rad.to_degrees(),
            final_contact_force_n: -c.wrench_sensor.force_n.z,
            final_joint_speed_radps: truth.qdot_radps.amax(),
            faults: std::mem::take(&mut self.sys.fault_log),
            timing,
            realtime: self.realtime,
            errors,
        })
    }
}
