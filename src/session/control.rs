//! `hilbench control`: the scenario's controller against whatever answers on a real bus (the
//! emulator or real hardware), recorded and judged as `hilbench run` is.

use super::split::{
    CONTACT_FORCE_N, FT300_BAUD, STARTUP_TIMEOUT_S, SplitError, io_off_rt_core, spec_err,
};
use crate::can::BusError;
use crate::can::bridge::CanBusState;
use crate::can::bridge::LinkState;
use crate::can::bridge::LinkStatusHandle;
use crate::can::serial;
use crate::can::spec::BusOptions;
use crate::can::spec::BusSpec;
use crate::can::spec::RealBus;
use crate::can::spec::open_bus;
use crate::control::clients::netcanoem::FtClientState;
use crate::control::controller::Controller;
use crate::control::controller::FtSensorKind;
use crate::control::controller::LawKind;
use crate::control::identify::ResponseLog;
use crate::record::EventKind;
use crate::record::EventRecord;
use crate::record::Record;
use crate::record::RecordSink;
use crate::record::RecorderHandle;
use crate::runtime::clock::RealClockConfig;
use crate::runtime::clock::RtSetup;
use crate::runtime::clock::monotonic_ns;
use crate::runtime::exec::Schedule;
use crate::runtime::exec::System;
use crate::runtime::exec::TaskId;
use crate::runtime::exec::TickTiming;
use crate::session::bench::BenchError;
use crate::session::bench::EventState;
use crate::session::bench::RecordingBus;
use crate::session::bench::RunOptions;
use crate::session::bench::RunReport;
use crate::session::bench::TickView;
use crate::session::bench::controller_for;
use crate::session::bench::log_response;
use crate::session::bench::observe_tick;
use crate::session::bench::realtime_executor;
use crate::session::bench::recording_for;
use crate::session::bench::response_log_for;
use crate::session::bench::step_response_of;
use crate::session::bench::{ENDED_BY_SIGNAL, STOP_WINDOW_S};
use crate::session::scenario::LoadedScenario;
use crate::session::stop::Stoppable;
use crate::session::stop::stop;
use crate::session::summary::RunCounts;
use crate::session::summary::SummaryBuilder;
use firmware_sim::plant::contact;
use firmware_sim::plant::surface::Surface;
use firmware_sim::util::spatial::Twist;
use firmware_sim::util::time::SimTime;
use std::ops::ControlFlow;
use std::time::Duration;

/// How to run the controller against a real bus.
#[derive(Debug, Default)]
pub struct Options<'a> {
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

/// Why a controller run could not get going.
#[derive(Debug, Clone, Copy)]
enum StartupFailure {
    /// The F/T client gave up: no answer, or the start-up sequence was refused.
    FtRefused,
    /// No arm status within [`STARTUP_TIMEOUT_S`].
    NoArmStatus,
    /// The F/T sensor did not stream within [`STARTUP_TIMEOUT_S`].
    FtNotStreaming,
}

struct ControlLoop {
    bus: RealBus,
    status: LinkStatusHandle,
    serial: Option<serial::Link>,
    ctrl: Controller,
    sink: Option<RecordSink>,
    summary: SummaryBuilder,
    events: EventState,
    surface: Surface,
    model: contact::Model,
    stopping: bool,
    aligned: bool,
    bus_failed: bool,
    bus_passive: bool,
    bus_error_ticks: u64,
    /// Commands and executed twists for the step-response fit (open-loop scenarios only).
    response: Option<ResponseLog>,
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
        let f = crate::control::supervisor::FaultCause::BusFault;
        self.event(now, EventKind::Fault, f.code(), f.name());
    }

    /// Why the run cannot get going, if it cannot: the F/T client gave up starting, or no
    /// arm status arrived within [`STARTUP_TIMEOUT_S`]. Called every tick: no allocation.
    fn startup_failure(&self, now: SimTime) -> Option<StartupFailure> {
        if self.ctrl.ft_state() == FtClientState::Failed {
            return Some(StartupFailure::FtRefused);
        }
        let waited = now.as_secs_f64() > STARTUP_TIMEOUT_S;
        if waited && !self.ctrl.arm().state().complete {
            return Some(StartupFailure::NoArmStatus);
        }
        if waited && self.ctrl.ft_state() != FtClientState::Running && self.ctrl.fault().is_none() {
            return Some(StartupFailure::FtNotStreaming);
        }
        None
    }

    /// The error for a run that could not get going: it names the link that stayed silent
    /// (the FT 300's serial port when the sensor is on one) and what was heard on it.
    fn startup_error(
        &self,
        failure: StartupFailure,
        can: &BusSpec,
        port: Option<&str>,
    ) -> SplitError {
        let sensor = match failure {
            StartupFailure::NoArmStatus => None,
            StartupFailure::FtRefused => Some(
                "the F/T sensor did not start (no answer, or it refused the start-up sequence)",
            ),
            StartupFailure::FtNotStreaming => {
                Some("the F/T sensor did not start streaming in time")
            }
        };
        match (sensor, port, self.serial.as_ref(), self.ctrl.ft300()) {
            (Some(what), Some(port), Some(link), Some(ft)) => {
                let bytes = link.counters();
                let c = ft.counters();
                SplitError::NoAnswer {
                    link: format!("--ft ft300:{port}"),
                    why: format!(
                        "{what}: heard {} bytes on {port} ({} valid stream frames, {} with a bad                          CRC, {} garbage bytes) after sending {} bytes; check that the FT 300 or                          the emulator's FT 300 pty is on this port, at 19200 baud",
                        bytes.rx_bytes,
                        c.stream_frames,
                        c.bad_crc_frames,
                        c.stream_garbage_bytes,
                        bytes.tx_bytes
                    ),
                }
            }
            (Some(what), ..) => SplitError::NoAnswer {
                link: format!("--can {can}"),
                why: format!("{what}: check that the emulator or the sensor is on this bus"),
            },
            (None, ..) => SplitError::NoAnswer {
                link: format!("--can {can}"),
                why: "no status from the arm: check that the emulator or the arm is on this bus"
                    .into(),
            },
        }
    }

    fn record_timing(&mut self, t: &TickTiming) {
        crate::session::bench::record_timing(self.sink.as_mut(), t, 1);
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
            tap: None,
        };
        if (self.stopping || self.bus_failed) && self.ctrl.shutdown(now, &mut bus).is_err() {
            // A failed bus refuses the zero command too; counted, and the arm's own
            // watchdog stops it.
            self.bus_error_ticks += 1;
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
                log_response(self.response.as_mut(), now, &t);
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
///
/// The run ends at the scenario's end, on the stop flag, on an executor error, or at once
/// when the supervisor latches a fault (a bus failure included); every ending goes through the
/// one stop path ([`crate::session::stop`]), so the arm is commanded zero and the summary is
/// reported whatever the overrun policy.
pub fn run(loaded: &LoadedScenario, opts: &Options<'_>) -> Result<RunReport, SplitError> {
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
            realtime: Some((setup, clock)),
            ..opts.run.clone()
        };
        return Ok(crate::session::bench::run(loaded, &run)?);
    }
    let sc = &loaded.scenario;
    let seed = opts.run.seed.unwrap_or(sc.seed);
    let duration_s = opts.run.duration_s.unwrap_or(sc.duration_s);
    let (mut sys, handle) = open_loop(loaded, opts, spec, &setup, seed, duration_s)?;
    let mut schedule = Schedule::new();
    let task = schedule
        .add("controller", 1, 0)
        .map_err(|e| BenchError::Exec(e.to_string()))?;
    let (mut exec, session) =
        realtime_executor(&setup, &clock, schedule, opts.run.exec_config(sc))?;
    let realtime = session.report().clone();
    let end = SimTime::from_nanos((duration_s * 1e9).round() as u64);
    let mut when = crate::runtime::exec::StopWhen::before(end);
    if let Some(flag) = opts.run.stop {
        when = when.or_flag(flag);
    }
    let mut startup_failure = None;
    let ran = exec.run_until(&mut sys, when, |s, t| {
        s.record_timing(t);
        if let Some(why) = s.startup_failure(t.clock.deadline) {
            startup_failure = Some(why);
            return ControlFlow::Break(());
        }
        if s.ctrl.fault().is_some() || s.sink.as_ref().is_some_and(RecordSink::writer_failed) {
            return ControlFlow::Break(());
        }
        ControlFlow::Continue(())
    });
    let recording_failed = sys.sink.as_ref().and_then(|k| {
        k.writer_failed()
            .then(|| k.status().failure().map(|f| f.message.clone()))
    });
    let ended_by = match &ran {
        _ if startup_failure.is_some() => "start-up failed",
        _ if exec.halted_at().is_some() => "overrun policy halted the executor",
        _ if sys.bus_failed => "bus failure (zero velocity sent where the bus allowed)",
        _ if sys.ctrl.fault().is_some() => "fault latched by the supervisor",
        _ if recording_failed.is_some() => "recording failed",
        Ok(crate::runtime::exec::StopReason::Flag) => ENDED_BY_SIGNAL,
        Ok(_) => "end of scenario",
        Err(_) => "error",
    };
    let mut errors = Vec::new();
    if let Err(e) = &ran {
        errors.push(format!("the run stopped early: {e}"));
    }
    if let Some(why) = &recording_failed {
        let at = exec.deadline(exec.next_tick()).as_secs_f64();
        errors.push(format!(
            "the recording failed at {at:.3} s, so the run was stopped there: {}",
            why.as_deref().unwrap_or("the writer stopped")
        ));
    }
    let mut stopped = stop(
        &mut exec,
        &mut sys,
        handle,
        &[task],
        ended_by,
        STOP_WINDOW_S,
    );
    errors.append(&mut stopped.problems);
    if let Some(failure) = startup_failure {
        return Err(sys.startup_error(failure, spec, opts.ft300_port.as_deref()));
    }
    Ok(sys.report(
        loaded,
        seed,
        stopped,
        errors,
        RunEnd {
            ended_by,
            realtime,
            overrun_policy: exec.config().overrun,
            recording: opts.run.out.clone(),
        },
    ))
}

/// How a controller run ended, for its report.
struct RunEnd {
    ended_by: &'static str,
    realtime: crate::runtime::clock::RtReport,
    overrun_policy: crate::runtime::exec::OverrunPolicy,
    recording: Option<std::path::PathBuf>,
}

impl ControlLoop {
    /// The run's report: counters, the summary judged by the scenario's criteria, the
    /// verdict, and everything the stop path left.
    fn report(
        &mut self,
        loaded: &LoadedScenario,
        seed: u64,
        stopped: crate::session::stop::Stopped,
        mut errors: Vec<String>,
        end: RunEnd,
    ) -> RunReport {
        let sc = &loaded.scenario;
        let step_response = step_response_of(self.response.as_ref(), &mut errors);
        let cc = *self.ctrl.counters();
        let a = self.ctrl.arm().counters();
        let link = self.status.snapshot();
        let counts = RunCounts {
            frames_sent: cc.frames_sent,
            frames_received: cc.frames_received,
            frames_rejected: self.ctrl.ft_rejected() + a.bad_crc + a.bad_format,
            frames_dropped: link.counters.tx_ring_full
                + link.counters.rx_ring_overflows
                + link.counters.tx_dropped
                + cc.transmit_errors,
            overruns: stopped.timing.clock.overruns,
            faults: u64::from(self.ctrl.fault().is_some()),
            dropped_records: stopped
                .record_stats
                .as_ref()
                .map_or(0, |s| s.dropped_records),
            errors: errors.len() as u64,
        };
        let mut summary = self.summary.finish(sc.policy.f_dz_n, counts);
        summary.judge(&sc.acceptance);
        if end.ended_by == ENDED_BY_SIGNAL {
            summary.mark_interrupted();
        }
        RunReport {
            scenario: sc.name.clone(),
            seed,
            summary,
            timing: stopped.timing,
            realtime: Some(end.realtime),
            recording: end.recording,
            record_stats: stopped.record_stats,
            final_joint_speed_radps: self.ctrl.arm().state().qdot_radps.amax(),
            fault: self.ctrl.fault(),
            ft300: self.ctrl.ft300().map(|c| c.counters()),
            serial: self.serial.as_ref().map(|l| l.counters()),
            link: Some(link),
            ended_by: end.ended_by,
            overrun_policy: end.overrun_policy,
            errors,
            step_response,
            // The faults of a split run are the emulator's (device side).
            faults: Vec::new(),
            invariants: None,
        }
    }
}

/// Everything the controller process opens before its loop starts: the controller, the
/// scenario's surface and contact model (for the contact estimate), the bus, the FT 300's
/// port and the recording.
fn open_loop(
    loaded: &LoadedScenario,
    opts: &Options<'_>,
    spec: &BusSpec,
    setup: &RtSetup,
    seed: u64,
    duration_s: f64,
) -> Result<(ControlLoop, Option<RecorderHandle>), SplitError> {
    let sc = &loaded.scenario;
    let sensor = if opts.ft300_port.is_some() {
        FtSensorKind::Ft300
    } else {
        FtSensorKind::Netcanoem
    };
    let scenario_err = |message: String| {
        SplitError::Bench(BenchError::Scenario {
            origin: loaded.origin.clone(),
            message,
        })
    };
    if sc.controller.sensor == FtSensorKind::Ft300 && opts.ft300_port.is_none() {
        return Err(scenario_err(
            "the scenario reads an FT 300 (controller.sensor = \"ft300\"): pass --ft ft300:PORT"
                .into(),
        ));
    }
    let ctrl = controller_for(loaded, Some(sensor), None, !opts.run.skip_gain_check)?;
    let surface =
        Surface::from_config(&sc.surface).map_err(|e| scenario_err(format!("surface: {e}")))?;
    let model =
        contact::Model::new(sc.contact).map_err(|e| scenario_err(format!("contact: {e}")))?;
    let bus_opts = io_off_rt_core(&opts.bus, setup);
    let bus = open_bus(spec, &bus_opts, monotonic_ns()).map_err(|source| SplitError::Open {
        what: format!("--can {spec}"),
        source,
    })?;
    let status = bus.status_handle();
    let serial = match &opts.ft300_port {
        Some(port) => Some(
            serial::Link::open(&serial::Target::Port {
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
    let sys = ControlLoop {
        bus,
        status,
        serial,
        ctrl,
        sink,
        summary: SummaryBuilder::for_scenario(sc, duration_s, sc.executor.period_us as f64 * 1e-6),
        events: EventState::default(),
        surface,
        model,
        stopping: false,
        aligned: false,
        bus_failed: false,
        bus_passive: false,
        bus_error_ticks: 0,
        response: (sc.controller.law == LawKind::OpenLoop)
            .then(|| response_log_for(sc, duration_s)),
    };
    Ok((sys, handle))
}

impl Stoppable for ControlLoop {
    fn stop_parts(&mut self) -> Option<(&mut bool, &mut Option<RecordSink>)> {
        Some((&mut self.stopping, &mut self.sink))
    }

    fn record_tick(&mut self, t: &TickTiming) {
        self.record_timing(t);
    }

    /// Stops the FT 300's stream, then lets the CAN transmit ring empty: the stop window's
    /// last commands may still be queued for the I/O thread on a loaded machine.
    fn drain(&mut self, now: SimTime, problems: &mut Vec<String>) {
        if let Some(link) = self.serial.as_mut() {
            self.ctrl.stop_sensor(link);
            if !link.flush(Duration::from_millis(200)) {
                problems.push(
                    "the FT 300 stream stop (0xFF jam) did not leave the serial port within \
                     200 ms"
                        .into(),
                );
            }
        }
        if !self.bus.drain_tx(Duration::from_millis(500)) {
            self.event(
                now,
                EventKind::Note,
                0,
                "frames still queued for the CAN link at exit (not sent)",
            );
            if !self.bus_failed {
                problems.push(
                    "frames still queued for the CAN link after 500 ms at exit (not sent)".into(),
                );
            }
        }
    }
}
