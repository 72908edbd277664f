//! Split-process operation: the virtual device and the controller in two processes, on a
//! real bus, each on the real-time clock.
//!
//! - [`Emulator`] (`hilbench emulate`): the scenario's [`Rig`] (arm, NETCANOEM, optionally
//!   the FT 300) ticking in real time on a real bus. For SocketCAN and cannelloni it opens
//!   the same backend the controller does; for SLCAN it *is* the adapter: an
//!   [`SlcanServer`] on a new pseudo-terminal (`slcan:pty`) or a TCP port
//!   (`slcan-tcp:HOST:PORT`). With an FT 300 it serves the sensor's byte stream on a pty or
//!   an existing port. It runs until stopped (Ctrl-C, SIGTERM) or for `--duration`.
//! - [`control`] (`hilbench control`): the scenario's controller against whatever answers on
//!   the bus (the emulator or real hardware), recorded as `hilbench run` records, judged by
//!   the same acceptance criteria.
//!
//! The controller process has no ground truth. The tool pose and joint state are the arm's
//! own status report; the misalignment angle, depth and contact come from the scenario's
//! surface and contact model evaluated at that pose (the same model the emulator runs, so the
//! estimate matches the emulator's truth to the pose report's resolution, about one 10 ms
//! status period; against real hardware it is as good as the scenario's description of the
//! object). The tool also counts as in contact whenever the measured force presses harder
//! than [`CONTACT_FORCE_N`], so an object the model places wrongly is still seen when it is
//! touched. (The force alone would be late: on `bottle` the plate's edge touches first and
//! the force takes 160 ms to pass 0.5 N.)
//!
//! Every exit path of the controller (end of the scenario, Ctrl-C, SIGTERM, a fault, a bus
//! failure) commands zero velocity first and keeps the loop running for
//! [`STOP_WINDOW_S`](crate::STOP_WINDOW_S) so the command is delivered, then stops the FT 300's
//! stream and finishes the recording. A bus that fails (bus-off, a link that goes down)
//! latches [`FaultCause::BusFault`](crate::FaultCause::BusFault); if nothing can be sent any
//! more, the arm's own watchdog stops it.

use std::ops::ControlFlow;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use firmware_sim::{ContactModel, Device, Rig, SimTime, Surface, Twist};
use serde::Serialize;

use crate::bench::{
    EventState, RecordingBus, TickView, controller_for, finish_recording, ft300_receive,
    ft300_transmit, observe_tick, realtime_executor, recording_for,
};
use crate::{
    BenchError, BusError, BusOptions, BusSpec, CanBus, CanBusState, Controller, EventKind,
    EventRecord, ExecConfig, Executor, FtClientState, FtSensorKind, LinkState, LinkStatusHandle,
    LoadedScenario, OverrunPolicy, RealBus, RealClock, RealClockConfig, Received, Record,
    RecordSink, RtReport, RtSetup, RunCounts, RunOptions, RunReport, Schedule, SerialLink,
    SerialLinkCounters, SerialTarget, SlcanServer, SlcanServerConfig, SlcanServerCounters,
    SummaryBuilder, System, TaskId, TickTiming, TimingReport, monotonic_ns, open_bus,
};

/// Measured contact force (N, pressing) above which the controller process counts the tool
/// as in contact: five standard deviations of the default sensor noise (0.1 N).
pub const CONTACT_FORCE_N: f64 = 0.5;

/// How long the controller waits for the arm's first status report and the F/T sensor's
/// stream before it gives up (s).
pub const STARTUP_TIMEOUT_S: f64 = 3.0;

/// The FT 300's line rate (baud): 19 200, 8N1.
pub const FT300_BAUD: u32 = 19_200;

/// Errors of the split-process commands, each one line naming what was wrong.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SplitError {
    /// The bus spec cannot be used for this command.
    #[error("--can {spec}: {problem}")]
    Spec {
        /// The spec as given.
        spec: String,
        /// What is wrong and what to give instead.
        problem: String,
    },
    /// A backend or port could not be opened.
    #[error("{what}: {source}")]
    Open {
        /// What was being opened (`--can slcan:/dev/ttyACM0`, `--ft300 pty`, ...).
        what: String,
        /// The cause.
        #[source]
        source: crate::TransportError,
    },
    /// Nothing (or not the expected device) answered on the bus; the run was stopped with
    /// zero velocity and its recording finished.
    #[error("--can {bus}: {why}")]
    NoAnswer {
        /// The bus spec.
        bus: String,
        /// What did not answer.
        why: &'static str,
    },
    /// Setting up the run failed.
    #[error(transparent)]
    Bench(#[from] BenchError),
}

fn spec_err(spec: &BusSpec, problem: impl Into<String>) -> SplitError {
    SplitError::Spec {
        spec: spec.to_string(),
        problem: problem.into(),
    }
}

/// The real-time set-up of a split-process command: the RT thread on `setup`'s CPU, the bus
/// I/O threads on another one when the caller did not pin them.
fn io_off_rt_core(bus: &BusOptions, setup: &RtSetup) -> BusOptions {
    let mut bus = bus.clone();
    if bus.io.cpu.is_none() {
        let ncpu = std::thread::available_parallelism().map_or(1, |n| n.get());
        if let Some(rt) = setup.cpu {
            if ncpu > 1 {
                bus.io.cpu = Some(if rt == 0 { 1 } else { 0 });
            }
        }
    }
    bus
}

// --- the emulator ---

/// One way to reach the emulator, printed when it starts.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct EmulatorEndpoint {
    /// What it carries (`CAN`, `FT 300`).
    pub what: &'static str,
    /// Where: an interface, a pty path, an address.
    pub address: String,
    /// The `hilbench control` argument that connects to it.
    pub connect_with: String,
}

/// How to run the emulator.
#[derive(Debug, Clone, Default)]
pub struct EmulateOptions {
    /// The CAN side: `socketcan:IFACE`, `slcan:pty`, `slcan-tcp:HOST:PORT`,
    /// `cannelloni:LOCALPORT@HOST:PORT`.
    pub can: Option<BusSpec>,
    /// Serve the FT 300's stream here (a new pty, or an existing port at 19 200 baud).
    pub ft300: Option<SerialTarget>,
    /// Accept hosts from other machines (SLCAN over TCP on every interface, cannelloni
    /// peers that are not on this machine).
    pub allow_remote: bool,
    /// Backend settings.
    pub bus: BusOptions,
    /// The SLCAN adapter served on `slcan:pty` or `slcan-tcp:`, and the TCP server's
    /// idle and unfinished-line timeouts. Default [`SlcanServerConfig::default`].
    pub slcan_server: SlcanServerConfig,
    /// Override the scenario's seed.
    pub seed: Option<u64>,
    /// Stop after this long (s); `None` runs until stopped.
    pub duration_s: Option<f64>,
    /// Real-time set-up of the device thread.
    pub setup: RtSetup,
    /// The clock.
    pub clock: RealClockConfig,
}

/// The device side's bus.
#[derive(Debug)]
enum DeviceBus {
    Real(RealBus),
    Slcan(SlcanServer),
}

impl DeviceBus {
    /// The link's state and counters (ring overflows, I/O errors, frames each way).
    fn status(&mut self) -> crate::LinkStatus {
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
    fn host_counters(&self) -> Option<SlcanServerCounters> {
        match self {
            DeviceBus::Real(_) => None,
            DeviceBus::Slcan(s) => s.host_counters(),
        }
    }
}

impl CanBus for DeviceBus {
    fn transmit(&mut self, frame: &firmware_sim::CanFrame) -> Result<(), BusError> {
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

fn open_device_bus(
    spec: &BusSpec,
    allow_remote: bool,
    options: &BusOptions,
    slcan: &SlcanServerConfig,
    origin_ns: u64,
) -> Result<(DeviceBus, EmulatorEndpoint), SplitError> {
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
            Ok((
                DeviceBus::Real(bus),
                EmulatorEndpoint {
                    what: "CAN",
                    address: format!("SocketCAN interface {iface}"),
                    connect_with: format!("--can socketcan:{iface}"),
                },
            ))
        }
        BusSpec::Slcan { port, .. } if port == "pty" => {
            let server =
                SlcanServer::pty(&slcan.adapter, &options.io, origin_ns).map_err(open_err)?;
            let path = server
                .pty_path()
                .map(|p| p.display().to_string())
                .unwrap_or_default();
            Ok((
                DeviceBus::Slcan(server),
                EmulatorEndpoint {
                    what: "CAN",
                    address: format!("SLCAN adapter on pty {path}"),
                    connect_with: format!("--can slcan:{path}"),
                },
            ))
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
            let any = matches!(host.as_str(), "0.0.0.0" | "::");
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
            let server = SlcanServer::tcp_with(*port, any, slcan, &options.io, origin_ns)
                .map_err(open_err)?;
            let spec = server.endpoint().client_spec();
            let addr = spec.strip_prefix("slcan-tcp:").unwrap_or(&spec).to_string();
            Ok((
                DeviceBus::Slcan(server),
                EmulatorEndpoint {
                    what: "CAN",
                    address: format!("SLCAN adapter on tcp {addr} (python-can: socket://{addr})"),
                    connect_with: format!("--can {spec}"),
                },
            ))
        }
        BusSpec::Cannelloni {
            local_port,
            remote_host,
            remote_port,
        } => {
            let mut options = options.clone();
            options.cannelloni.allow_remote |= allow_remote;
            let bus = open_bus(spec, &options, origin_ns).map_err(open_err)?;
            Ok((
                DeviceBus::Real(bus),
                EmulatorEndpoint {
                    what: "CAN",
                    address: format!("cannelloni peer {remote_host}:{remote_port}"),
                    connect_with: format!("--can cannelloni:{remote_port}@THIS_HOST:{local_port}"),
                },
            ))
        }
    }
}

/// Counters of the emulator's device task.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct EmulateCounters {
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
}

struct EmuLoop {
    bus: DeviceBus,
    serial: Option<SerialLink>,
    rig: Rig,
    aligned: bool,
    counters: EmulateCounters,
}

impl EmuLoop {
    /// Puts what the rig has to send on the bus.
    fn transmit_pending(&mut self) {
        while let Some(f) = self.rig.poll_transmit() {
            match self.bus.transmit(&f) {
                Ok(()) => self.counters.frames_sent += 1,
                Err(_) => self.counters.transmit_errors += 1,
            }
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
                    self.rig.handle_frame(rx.timestamp.min(now), &rx.frame);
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
        if let Some(link) = self.serial.as_mut() {
            ft300_receive(&mut self.rig, link, now);
        }
        self.rig.handle_tick(now);
        self.transmit_pending();
        if let Some(link) = self.serial.as_mut() {
            self.counters.serial_bytes_lost += ft300_transmit(&mut self.rig, link);
        }
        Ok(())
    }
}

/// What an emulator run did.
#[derive(Debug, Serialize)]
pub struct EmulateReport {
    /// Scenario name.
    pub scenario: String,
    /// Seed used.
    pub seed: u64,
    /// How the run ended.
    pub ended_by: &'static str,
    /// How long it ran (s).
    pub duration_s: f64,
    /// Frame counters.
    pub counters: EmulateCounters,
    /// The FT 300 link's byte counters, when served.
    pub serial: Option<SerialLinkCounters>,
    /// The CAN link's state and counters: among them frames the real-time loop did not take
    /// in time (`rx_ring_overflows`) and frames it could not queue (`tx_ring_full`).
    pub link: crate::LinkStatus,
    /// For an SLCAN TCP server: the hosts it served, refused (another host was connected)
    /// and disconnected for idling or leaving a line unfinished.
    pub slcan_hosts: Option<SlcanServerCounters>,
    /// Frames the arm firmware refused (CRC, alive counter, format).
    pub arm_rejected: u64,
    /// Frames the NETCANOEM firmware refused.
    pub netcanoem_rejected: u64,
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
}

/// The virtual device on a real bus, in real time. See the module docs.
pub struct Emulator {
    exec: Executor<RealClock>,
    sys: EmuLoop,
    endpoints: Vec<EmulatorEndpoint>,
    scenario: String,
    seed: u64,
    end: Option<SimTime>,
    realtime: RtReport,
    _session: crate::RtSession,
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
    pub fn open(loaded: &LoadedScenario, opts: &EmulateOptions) -> Result<Emulator, SplitError> {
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
                let link = SerialLink::open(t).map_err(|source| SplitError::Open {
                    what: "--ft300".into(),
                    source,
                })?;
                let (address, connect) = match (t, link.pty_path()) {
                    (_, Some(p)) => (format!("pty {}", p.display()), p.display().to_string()),
                    (SerialTarget::Port { path, .. }, None) => (path.clone(), path.clone()),
                    (SerialTarget::Pty, None) => (String::new(), String::new()),
                };
                endpoints.push(EmulatorEndpoint {
                    what: "FT 300",
                    address,
                    connect_with: format!("--ft ft300:{connect}"),
                });
                Some(link)
            }
            None => None,
        };
        let mut schedule = Schedule::new();
        schedule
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
                counters: EmulateCounters::default(),
            },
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
    pub fn endpoints(&self) -> &[EmulatorEndpoint] {
        &self.endpoints
    }

    /// Runs until `stop` is set or the duration is over; `progress` is called about once a
    /// second (off the tick's critical path: it runs between ticks) with the counters.
    pub fn run(
        mut self,
        stop: Option<&AtomicBool>,
        mut progress: impl FnMut(SimTime, &EmulateCounters),
    ) -> Result<EmulateReport, SplitError> {
        let mut when = match self.end {
            Some(t) => crate::StopWhen::before(t),
            None => crate::StopWhen::never(),
        };
        if let Some(flag) = stop {
            when = when.or_flag(flag);
        }
        let mut next_progress = SimTime::from_millis(1000);
        let reason = self
            .exec
            .run_until(&mut self.sys, when, |s, t: &TickTiming| {
                if t.clock.deadline >= next_progress {
                    progress(t.clock.deadline, &s.counters);
                    next_progress = t.clock.deadline + Duration::from_secs(1);
                }
                ControlFlow::Continue(())
            })
            .map_err(|e| BenchError::Exec(e.to_string()))?;
        let timing = self.exec.report();
        let truth = *self.sys.rig.truth();
        let c = truth.contact;
        Ok(EmulateReport {
            scenario: self.scenario,
            seed: self.seed,
            ended_by: match reason {
                crate::StopReason::Flag => "stop requested (signal)",
                _ => "end of duration",
            },
            duration_s: crate::Clock::now(self.exec.clock()).as_secs_f64(),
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
            timing,
            realtime: self.realtime,
        })
    }
}

// --- the controller ---

/// How to run the controller against a real bus.
#[derive(Debug, Default)]
pub struct ControlOptions<'a> {
    /// The bus (`virtual` runs the in-process rig on the real-time clock, as `hilbench run
    /// --realtime` does).
    pub can: Option<BusSpec>,
    /// Read a Robotiq FT 300 on this serial port (19 200 baud 8N1) instead of the NETCANOEM.
    pub ft300_port: Option<String>,
    /// Backend settings.
    pub bus: BusOptions,
    /// Recording, seed, duration, stop flag, real-time set-up (`realtime` `None` means the
    /// recommended set-up).
    pub run: RunOptions<'a>,
}

struct ControlLoop {
    bus: RealBus,
    status: LinkStatusHandle,
    serial: Option<SerialLink>,
    ctrl: Controller,
    sink: Option<RecordSink>,
    summary: SummaryBuilder,
    events: EventState,
    surface: Surface,
    model: ContactModel,
    stopping: bool,
    aligned: bool,
    bus_failed: bool,
    bus_passive: bool,
    bus_error_ticks: u64,
}

impl ControlLoop {
    fn event(&mut self, now: SimTime, kind: EventKind, code: u32, detail: &'static str) {
        if let Some(s) = self.sink.as_mut() {
            s.push(
                now,
                Record::Event(EventRecord {
                    kind,
                    code,
                    value: 0.0,
                    detail,
                }),
            );
        }
    }

    fn watch_link(&mut self, now: SimTime) {
        let link = self.status.link_state();
        let state = self.status.bus_state();
        if !self.bus_failed && (link == LinkState::Down || state == CanBusState::BusOff) {
            self.fail_bus(now);
        }
        let passive = state == CanBusState::ErrorPassive;
        if passive != self.bus_passive {
            self.bus_passive = passive;
            self.event(
                now,
                EventKind::Note,
                0,
                if passive {
                    "CAN error passive"
                } else {
                    "CAN error active again"
                },
            );
        }
    }

    fn fail_bus(&mut self, now: SimTime) {
        self.bus_failed = true;
        self.ctrl.latch_bus_fault(now);
        self.events.faulted = true;
        let f = crate::FaultCause::BusFault;
        self.event(now, EventKind::Fault, f.code(), f.name());
    }

    /// Why the run cannot get going, if it cannot: the F/T client gave up starting, or no
    /// arm status arrived within [`STARTUP_TIMEOUT_S`].
    fn startup_failure(&self, now: SimTime) -> Option<&'static str> {
        if self.ctrl.ft_state() == FtClientState::Failed {
            return Some(
                "the F/T sensor did not start (no answer, or it refused the start-up sequence): \
                 check that the emulator or the sensor is on this bus",
            );
        }
        let waited = now.as_secs_f64() > STARTUP_TIMEOUT_S;
        if waited && !self.ctrl.arm().state().complete {
            return Some(
                "no status from the arm: check that the emulator or the arm is on this bus",
            );
        }
        if waited && self.ctrl.ft_state() != FtClientState::Running && self.ctrl.fault().is_none() {
            return Some("the F/T sensor did not start streaming in time");
        }
        None
    }

    fn record_timing(&mut self, t: &TickTiming) {
        crate::bench::record_timing(self.sink.as_mut(), t, 1);
    }
}

impl System for ControlLoop {
    type Error = BusError;

    fn run_task(&mut self, _task: TaskId, now: SimTime, _tick: u64) -> Result<(), BusError> {
        if !self.aligned {
            self.bus.align_to(now);
            self.aligned = true;
        }
        self.watch_link(now);
        let mut bus = RecordingBus {
            inner: &mut self.bus,
            sink: self.sink.as_mut(),
            now,
        };
        if self.stopping || self.bus_failed {
            let _ = self.ctrl.shutdown(now, &mut bus);
        }
        let r = match self.serial.as_mut() {
            Some(link) => self.ctrl.step_with_serial(now, &mut bus, link).copied(),
            None => self.ctrl.step(now, &mut bus).copied(),
        };
        match r {
            Ok(t) => {
                let arm = &t.arm;
                let pose = arm.tool_pose_base;
                let force = t.measurement.map_or(0.0, |m| -m.wrench_tool.force_n.z);
                let est = self.model.evaluate(&self.surface, &pose, &Twist::zero());
                let view = TickView {
                    in_contact: est.in_contact || force > CONTACT_FORCE_N,
                    depth_m: est.depth_m,
                    misalignment_rad: est.misalignment_rad,
                    pose_base: pose,
                    q_rad: arm.q_rad,
                    qdot_radps: arm.qdot_radps,
                    true_wrench: None,
                    estimated: true,
                };
                observe_tick(
                    now,
                    &t,
                    &view,
                    self.ctrl.fault(),
                    &mut self.summary,
                    &mut self.events,
                    self.sink.as_mut(),
                );
            }
            Err(_) => {
                self.bus_error_ticks += 1;
                if !self.bus_failed {
                    self.fail_bus(now);
                }
            }
        }
        Ok(())
    }
}

/// Runs the scenario's controller against whatever answers on `opts.can`, on the real-time
/// clock, and reports as `hilbench run` does. See the module docs.
pub fn control(
    loaded: &LoadedScenario,
    opts: &ControlOptions<'_>,
) -> Result<RunReport, SplitError> {
    let sc = &loaded.scenario;
    let Some(spec) = &opts.can else {
        return Err(SplitError::Spec {
            spec: String::new(),
            problem: "the controller needs a bus: --can virtual | socketcan:IFACE | \
                      slcan:PORT[@BAUD] | slcan-tcp:HOST:PORT | cannelloni:LOCALPORT@HOST:PORT"
                .into(),
        });
    };
    let (setup, clock) = opts
        .run
        .realtime
        .clone()
        .unwrap_or_else(|| (RtSetup::recommended(), RealClockConfig::default()));
    if spec.is_virtual() {
        if opts.ft300_port.is_some() {
            return Err(spec_err(
                spec,
                "`virtual` runs the rig in-process, with its sensor in-process too; --ft \
                 needs a real bus and a running emulator",
            ));
        }
        let run = RunOptions {
            out: opts.run.out.clone(),
            seed: opts.run.seed,
            duration_s: opts.run.duration_s,
            realtime: Some((setup, clock)),
            stop: opts.run.stop,
            recorder: opts.run.recorder,
            overrun: opts.run.overrun,
        };
        return Ok(crate::run(loaded, &run)?);
    }
    let seed = opts.run.seed.unwrap_or(sc.seed);
    let duration_s = opts.run.duration_s.unwrap_or(sc.duration_s);
    let sensor = if opts.ft300_port.is_some() {
        FtSensorKind::Ft300
    } else {
        FtSensorKind::Netcanoem
    };
    if sc.controller.sensor == FtSensorKind::Ft300 && opts.ft300_port.is_none() {
        return Err(SplitError::Bench(BenchError::Scenario {
            origin: loaded.origin.clone(),
            message: "the scenario reads an FT 300 (controller.sensor = \"ft300\"): pass \
                      --ft ft300:PORT"
                .into(),
        }));
    }
    let ctrl = controller_for(loaded, Some(sensor))?;
    let surface = Surface::from_config(&sc.surface).map_err(|e| {
        SplitError::Bench(BenchError::Scenario {
            origin: loaded.origin.clone(),
            message: format!("surface: {e}"),
        })
    })?;
    let model = ContactModel::new(sc.contact).map_err(|e| {
        SplitError::Bench(BenchError::Scenario {
            origin: loaded.origin.clone(),
            message: format!("contact: {e}"),
        })
    })?;
    let bus_opts = io_off_rt_core(&opts.bus, &setup);
    let bus = open_bus(spec, &bus_opts, monotonic_ns()).map_err(|source| SplitError::Open {
        what: format!("--can {spec}"),
        source,
    })?;
    let status = bus.status_handle();
    let serial = match &opts.ft300_port {
        Some(port) => Some(
            SerialLink::open(&SerialTarget::Port {
                path: port.clone(),
                baud: FT300_BAUD,
            })
            .map_err(|source| SplitError::Open {
                what: format!("--ft ft300:{port}"),
                source,
            })?,
        ),
        None => None,
    };
    let extra = [
        ("bus", spec.to_string()),
        (
            "ft_sensor",
            match &opts.ft300_port {
                Some(p) => format!("ft300:{p}"),
                None => "netcanoem".to_string(),
            },
        ),
    ];
    let (sink, handle) = recording_for(loaded, &opts.run, true, seed, duration_s, &extra)?;
    let mut schedule = Schedule::new();
    let task = schedule
        .add("controller", 1, 0)
        .map_err(|e| BenchError::Exec(e.to_string()))?;
    let mut sys = ControlLoop {
        bus,
        status,
        serial,
        ctrl,
        sink,
        summary: SummaryBuilder::new(duration_s, sc.acceptance.aligned_below_deg),
        events: EventState::default(),
        surface,
        model,
        stopping: false,
        aligned: false,
        bus_failed: false,
        bus_passive: false,
        bus_error_ticks: 0,
    };
    let (mut exec, session) =
        realtime_executor(&setup, &clock, schedule, opts.run.exec_config(sc))?;
    let realtime = session.report().clone();
    let end = SimTime::from_nanos((duration_s * 1e9).round() as u64);
    let mut when = crate::StopWhen::before(end);
    if let Some(flag) = opts.run.stop {
        when = when.or_flag(flag);
    }
    let mut startup_failure = None;
    let ran = exec.run_until(&mut sys, when, |s, t| {
        s.record_timing(t);
        match s.startup_failure(t.clock.deadline) {
            Some(why) => {
                startup_failure = Some(why);
                ControlFlow::Break(())
            }
            None => ControlFlow::Continue(()),
        }
    });
    let ended_by = match &ran {
        _ if startup_failure.is_some() => "start-up failed",
        _ if exec.halted_at().is_some() => "overrun policy halted the executor",
        Ok(crate::StopReason::Flag) => "stop requested (signal)",
        Ok(_) => "end of scenario",
        Err(_) => "error",
    };
    // Zero velocity first, whatever ended the run; keep ticking so it is delivered.
    sys.stopping = true;
    crate::bench::record_run_end(
        sys.sink.as_mut(),
        exec.deadline(exec.next_tick()),
        if sys.bus_failed && ended_by == "end of scenario" {
            "bus failure"
        } else {
            ended_by
        },
    );
    let period_ns = exec.config().period_ns();
    let stop_ticks = (crate::STOP_WINDOW_S * 1e9 / period_ns as f64).ceil() as u64;
    if exec.halted_at().is_none() {
        let _ = exec.run_until(&mut sys, crate::StopWhen::ticks(stop_ticks), |s, t| {
            s.record_timing(t);
            ControlFlow::Continue(())
        });
    } else {
        // The executor refuses ticks after a halt: deliver the stop by hand, once a period.
        let t0 = std::time::Instant::now();
        for k in 0..stop_ticks {
            let now =
                SimTime::from_nanos(exec.deadline(exec.next_tick()).as_nanos() + k * period_ns);
            let _ = sys.run_task(task, now, 0);
            let due = Duration::from_nanos((k + 1) * period_ns);
            if let Some(wait) = due.checked_sub(t0.elapsed()) {
                std::thread::sleep(wait);
            }
        }
    }
    if let Some(link) = sys.serial.as_mut() {
        sys.ctrl.stop_sensor(link);
        link.flush(Duration::from_millis(200));
    }
    // The stop window's last commands may still be queued for the I/O thread (a loaded
    // machine); let them leave before the bus is dropped.
    if !sys.bus.drain_tx(Duration::from_millis(500)) {
        let now = exec.deadline(exec.next_tick());
        sys.event(
            now,
            EventKind::Note,
            0,
            "frames still queued for the CAN link at exit (not sent)",
        );
    }
    let timing = exec.report();
    let record_stats = finish_recording(handle, sys.sink.take(), &timing, &exec, &[task])?;
    ran.map_err(|e| BenchError::Exec(e.to_string()))?;
    if let Some(why) = startup_failure {
        return Err(SplitError::NoAnswer {
            bus: spec.to_string(),
            why,
        });
    }
    let cc = *sys.ctrl.counters();
    let a = sys.ctrl.arm().counters();
    let link = sys.status.snapshot();
    let counts = RunCounts {
        frames_sent: cc.frames_sent,
        frames_received: cc.frames_received,
        frames_rejected: sys.ctrl.ft_rejected() + a.bad_crc + a.bad_format,
        frames_dropped: link.counters.tx_ring_full
            + link.counters.rx_ring_overflows
            + link.counters.tx_dropped
            + cc.transmit_errors,
        overruns: timing.clock.overruns,
        faults: u64::from(sys.ctrl.fault().is_some()),
        dropped_records: record_stats.as_ref().map_or(0, |s| s.dropped_records),
    };
    let mut summary = sys.summary.finish(sc.policy.f_dz_n, counts);
    summary.judge(&sc.acceptance);
    Ok(RunReport {
        scenario: sc.name.clone(),
        seed,
        summary,
        timing,
        realtime: Some(realtime),
        recording: opts.run.out.clone(),
        record_stats,
        final_joint_speed_radps: sys.ctrl.arm().state().qdot_radps.amax(),
        fault: sys.ctrl.fault(),
        ft300: sys.ctrl.ft300().map(|c| c.counters()),
        serial: sys.serial.as_ref().map(|l| l.counters()),
        link: Some(link),
        ended_by: if sys.bus_failed && ended_by == "end of scenario" {
            "bus failure (zero velocity sent where the bus allowed)"
        } else {
            ended_by
        },
        overrun_policy: exec.config().overrun,
    })
}
