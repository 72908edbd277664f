//! The bench: a scenario's rig and controller on one in-process virtual bus, driven by the
//! fixed-step executor, with everything recorded to MCAP.
//!
//! Two tasks run every base tick, in this order:
//! 1. `device`: the bus advances to `now`, the [`Rig`] takes the frames addressed to it,
//!    ticks its physics and firmwares, and transmits its replies and status frames;
//! 2. `controller`: the [`Controller`] reads its frames, runs the policy and the supervisor,
//!    and transmits its requests and commands.
//!
//! With bus latency 0 a request sent by the controller in tick k is answered by the rig in
//! tick k + 1, and read by the controller in that same tick: the measurement the policy uses
//! is one tick old, as on a real bus polled once per tick.
//!
//! Every exit path (end of the scenario, a fault, the stop flag from Ctrl-C, an error) first
//! commands zero velocity, then keeps the loop running for a short stop window so the arm's
//! firmware executes the stop, and only then finishes the recording.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use firmware_sim::CanFrame;
use firmware_sim::device::Device;
use firmware_sim::fault::Events as FaultEvents;
use firmware_sim::fault::Injector;
use firmware_sim::rig::Rig;
use firmware_sim::util::time::SimTime;
use serde::Serialize;

use crate::can::BusError;
use crate::can::CanBus;
use crate::can::Received;
use crate::can::serial::ByteIo;
use crate::can::serial::BytePipe;
use crate::can::virtual_bus::EndpointId;
use crate::can::virtual_bus::VirtualBus;
use crate::can::virtual_bus::VirtualBusConfig;
use crate::control::controller::Controller;
use crate::control::controller::ControllerError;
use crate::control::controller::ControllerTick;
use crate::control::controller::FtSensorKind;
use crate::control::controller::LawKind;
use crate::control::gains::GainCheck;
use crate::control::identify::{FitBounds, ResponseLog, StepFit};
use crate::control::law::ControlLaw;
use crate::control::open_loop::OpenLoop;
use crate::control::policy::GraspPolicy;
use crate::record::CanRecord;
use crate::record::ContactRecord;
use crate::record::EventKind;
use crate::record::EventRecord;
use crate::record::FaultRecord;
use crate::record::FrameId;
use crate::record::JointStateRecord;
use crate::record::PolicyTermsRecord;
use crate::record::PoseRecord;
use crate::record::Record;
use crate::record::RecordError;
use crate::record::RecordSink;
use crate::record::RecordStats;
use crate::record::Recorder;
use crate::record::RecorderHandle;
use crate::record::RecorderOptions;
use crate::record::RunMetadata;
use crate::record::TimingRecord;
use crate::record::TwistRecord;
use crate::record::WrenchRecord;
use crate::runtime::clock::Clock;
use crate::runtime::clock::RealClock;
use crate::runtime::clock::RealClockConfig;
use crate::runtime::clock::RtReport;
use crate::runtime::clock::RtSetup;
use crate::runtime::clock::SimClock;
use crate::runtime::exec::Executor;
use crate::runtime::exec::Schedule;
use crate::runtime::exec::System;
use crate::runtime::exec::TaskId;
use crate::runtime::exec::TickTiming;
use crate::runtime::exec::TimingReport;
use crate::session::faults::FaultReport;
use crate::session::faults::FaultWatch;
use crate::session::invariants::{InvariantReport, Invariants};
use crate::session::scenario::LoadedScenario;
use crate::session::stop::Stoppable;
use crate::session::stop::stop;
use crate::session::summary::Observation;
use crate::session::summary::RunCounts;
use crate::session::summary::Summary;
use crate::session::summary::SummaryBuilder;

/// Key of the recording's end-of-run Metadata record ([`crate::record::TRAILER_METADATA`]) that holds
/// the executor's wake-up latency histogram: a JSON list of `[value_ns, count]` pairs, one
/// per non-empty HdrHistogram bucket in increasing order, `value_ns` being the bucket's upper
/// edge (3 significant digits). The counts add up to the run's ticks. Measured on the
/// executor's clock, so on the simulated clock it is one bucket `[0, ticks]` and the file
/// stays byte-identical between runs.
pub const WAKE_LATENCY_HISTOGRAM_KEY: &str = "wake_latency_histogram_ns";

/// Key of the end-of-run Metadata record that holds each task's wall-clock execution-time
/// histogram: a JSON object from task name to a bucket list as in
/// [`WAKE_LATENCY_HISTOGRAM_KEY`]. Written on the real-time clock only: wall-clock figures
/// differ between runs and would break the byte-identical recordings of the simulated clock.
pub const TASK_WALL_HISTOGRAM_KEY: &str = "task_wall_histograms_ns";

/// An HdrHistogram as the JSON list `[[value_ns, count], ...]` of its non-empty buckets.
fn histogram_json(h: &hdrhistogram::Histogram<u64>) -> String {
    let buckets: Vec<[u64; 2]> = h
        .iter_recorded()
        .map(|v| [v.value_iterated_to(), v.count_at_value()])
        .collect();
    serde_json::to_string(&buckets).unwrap_or_default()
}

/// What [`RunReport::ended_by`] says when the stop flag (a signal) ended the run.
pub const ENDED_BY_SIGNAL: &str = "stop requested (signal)";

/// How long the loop keeps running after the zero-velocity command (s): thirty arm DSP cycles, six velocity time constants at the default 50 ms.
pub const STOP_WINDOW_S: f64 = 0.3;

/// How to run a scenario.
#[derive(Debug, Default, Clone)]
pub struct RunOptions<'a> {
    /// Write the recording here; `None` records nothing.
    pub out: Option<PathBuf>,
    /// Override the scenario's seed.
    pub seed: Option<u64>,
    /// Override the scenario's duration (s).
    pub duration_s: Option<f64>,
    /// Run on the real-time clock with this set-up (`None`: the simulated clock, lockstep).
    pub realtime: Option<(RtSetup, RealClockConfig)>,
    /// Set from a signal handler to stop the run early (zero velocity first, then the file
    /// is finished).
    pub stop: Option<&'a AtomicBool>,
    /// Recorder options; `None` picks `Block` on the simulated clock and `Drop` on the
    /// real-time one.
    pub recorder: Option<RecorderOptions>,
    /// Override the scenario's `[executor] overrun` policy (recorded in the metadata as
    /// `overrun_override`).
    pub overrun: Option<crate::runtime::exec::OverrunPolicy>,
    /// Run the grasping policy even when the load-time gain check calls its loop unstable
    /// (`hilbench run --no-gain-check`): to watch an instability, never on hardware. Recorded
    /// in the metadata as `gain_check = "skipped"`; the oracle still judges the run.
    pub skip_gain_check: bool,
    /// Check the safety invariants of [`crate::session::invariants`] on every tick (what
    /// `hilbench explore` runs with); the findings are in [`RunReport::invariants`].
    pub invariants: bool,
    /// Do not time each task on the wall clock (simulated runs only; a real-time run always
    /// does): what batches of many runs (`sweep`, `faults`, `explore`) ask, since their
    /// reports never show it. The report's `timing.wall` then holds no samples.
    pub no_task_wall_timing: bool,
}

impl RunOptions<'_> {
    /// The scenario's executor configuration with this run's overrides applied.
    pub fn exec_config(
        &self,
        sc: &crate::session::scenario::Scenario,
    ) -> crate::runtime::exec::ExecConfig {
        crate::runtime::exec::ExecConfig {
            overrun: self.overrun.unwrap_or(sc.executor.overrun),
            ..sc.executor
        }
    }
}

/// A run that could not be set up or went wrong.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BenchError {
    /// The scenario cannot be turned into a rig.
    #[error("{origin}: {message}")]
    Scenario {
        /// The scenario's origin.
        origin: String,
        /// What is wrong.
        message: String,
    },
    /// The controller cannot be built.
    #[error("{origin}: {source}")]
    Controller {
        /// The scenario's origin.
        origin: String,
        /// The cause.
        #[source]
        source: ControllerError,
    },
    /// The recording could not be written.
    #[error("recording: {0}")]
    Record(#[from] RecordError),
    /// The executor or a task failed.
    #[error("executor: {0}")]
    Exec(String),
    /// Real-time set-up failed.
    #[error("real-time set-up: {0}")]
    Realtime(String),
    /// The bus failed.
    #[error("bus: {0}")]
    Bus(#[from] BusError),
}

/// Everything a run produced.
#[derive(Debug, Serialize)]
pub struct RunReport {
    /// Scenario name.
    pub scenario: String,
    /// Seed used.
    pub seed: u64,
    /// The figures and the acceptance verdicts.
    pub summary: Summary,
    /// Executor timing (wake-up latency, task times, overruns).
    pub timing: TimingReport,
    /// What real-time set-up the run actually got (real-time clock only).
    pub realtime: Option<RtReport>,
    /// Where the recording went.
    pub recording: Option<PathBuf>,
    /// Records written and dropped.
    #[serde(skip)]
    pub record_stats: Option<RecordStats>,
    /// Largest joint speed at the end of the stop window (rad/s): the arm really stopped.
    pub final_joint_speed_radps: f64,
    /// The supervisor's latched fault, if any: its cause and when.
    pub fault: Option<crate::control::supervisor::Fault>,
    /// The real bus backend's state and counters at the end (`hilbench control` only): what
    /// the transport moved, and what it refused (garbage bytes, bad lines or packets, error
    /// frames).
    pub link: Option<crate::can::bridge::LinkStatus>,
    /// The FT 300 client's counters, when the sensor is an FT 300.
    pub ft300: Option<crate::control::clients::ft300::ClientCounters>,
    /// The FT 300 serial link's byte counters (`hilbench control --ft` only).
    pub serial: Option<crate::can::serial::LinkCounters>,
    /// How the run ended.
    pub ended_by: &'static str,
    /// The overrun policy the executor ran with (the scenario's, or `--overrun`'s).
    pub overrun_policy: crate::runtime::exec::OverrunPolicy,
    /// Every error while the run went or while it stopped, one line each (counted in
    /// [`RunCounts::errors`], judged by `no_errors`).
    pub errors: Vec<String>,
    /// The arm's step response, one fit per step of the command (`[controller] law =
    /// "open_loop"` runs only): the first-order-plus-dead-time model of the executed tool
    /// twist ([`crate::control::identify::fit_steps`]).
    pub step_response: Option<Vec<StepFit>>,
    /// What each injected fault (`[[faults]]`) did and what came of it, judged
    /// ([`crate::session::faults`]); empty without faults.
    pub faults: Vec<FaultReport>,
    /// What the per-tick safety invariants found ([`RunOptions::invariants`]); `None` when
    /// they were not checked.
    pub invariants: Option<InvariantReport>,
}

/// The state of one run: everything the two tasks touch.
struct Loop {
    bus: VirtualBus,
    /// The FT 300's serial link when the scenario's sensor is `ft300`: (device end,
    /// controller end) of an in-process pipe.
    serial: Option<(BytePipe, BytePipe)>,
    rig: Rig,
    ctrl: Controller,
    sink: Option<RecordSink>,
    summary: SummaryBuilder,
    events: EventState,
    stopping: bool,
    device_tx_errors: u64,
    device_task: TaskId,
    controller_task: TaskId,
    scenario: String,
    f_dz_n: f64,
    acceptance: crate::session::scenario::Acceptance,
    out: Option<PathBuf>,
    /// Commands and executed twists for the step-response fit (open-loop runs only).
    response: Option<ResponseLog>,
    /// The scenario's `[[faults]]` between the rig and the bus (`None` without faults).
    faults: Option<Injector>,
    /// Frames the fault layer lets through now: (to the rig, to the controller).
    fault_frames: (Vec<CanFrame>, Vec<CanFrame>),
    /// What the run did after the supervisor latched.
    watch: FaultWatch,
    /// The scenario (the fault judge's bounds come from its timeouts and rates).
    scenario_full: Box<crate::session::scenario::Scenario>,
    /// The safety invariants, when the run checks them.
    invariants: Option<Box<Invariants>>,
}

#[derive(Debug, Default)]
pub(crate) struct EventState {
    in_contact: bool,
    aligned: bool,
    gated: bool,
    pub(crate) faulted: bool,
}

/// A bus endpoint that records every frame it moves (and shows every frame sent to the
/// invariants, when the run checks them).
pub(crate) struct RecordingBus<'a, B: CanBus> {
    pub inner: B,
    pub sink: Option<&'a mut RecordSink>,
    pub now: SimTime,
    pub tap: Option<&'a mut Invariants>,
}

impl<B: CanBus> CanBus for RecordingBus<'_, B> {
    fn transmit(&mut self, frame: &firmware_sim::util::frame::CanFrame) -> Result<(), BusError> {
        self.inner.transmit(frame)?;
        if let Some(t) = self.tap.as_deref_mut() {
            t.sent(self.now, frame);
        }
        if let Some(s) = self.sink.as_deref_mut() {
            s.push(
                self.now,
                Record::CanTx(CanRecord {
                    frame: *frame,
                    bus: 0,
                    timestamp: self.now,
                }),
            );
        }
        Ok(())
    }

    fn receive(&mut self) -> Result<Option<Received>, BusError> {
        let r = self.inner.receive()?;
        if let (Some(rx), Some(s)) = (&r, self.sink.as_deref_mut()) {
            s.push(
                self.now,
                Record::CanRx(CanRecord {
                    frame: rx.frame,
                    bus: 0,
                    timestamp: rx.timestamp,
                }),
            );
        }
        Ok(r)
    }
}

impl System for Loop {
    type Error = BusError;

    fn run_task(&mut self, task: TaskId, now: SimTime, _tick: u64) -> Result<(), BusError> {
        if task == self.device_task {
            if self.faults.is_some() {
                return self.device_with_faults(now);
            }
            self.bus.advance(now);
            let mut ep = self.bus.endpoint(EndpointId::DEVICE);
            while let Some(rx) = ep.receive()? {
                self.rig.handle_frame(rx.timestamp, &rx.frame);
            }
            if let Some((dev, _)) = self.serial.as_mut() {
                ft300_receive(&mut self.rig, dev, now);
            }
            self.rig.handle_tick(now);
            while let Some(f) = self.rig.poll_transmit() {
                if ep.transmit(&f).is_err() {
                    self.device_tx_errors += 1;
                }
            }
            if let Some((dev, _)) = self.serial.as_mut() {
                self.device_tx_errors += ft300_transmit(&mut self.rig, dev, None);
            }
        } else if task == self.controller_task {
            // A stalled host runs nothing; a clock that jumped reads ahead of the bus.
            let (stalled, ahead_ns) = self
                .faults
                .as_ref()
                .map_or((false, 0), |f| (f.host_stalled(), f.clock_offset_ns()));
            if stalled {
                return Ok(());
            }
            let clock = SimTime::from_nanos(now.as_nanos().saturating_add(ahead_ns));
            let mut bus = RecordingBus {
                inner: self.bus.endpoint(EndpointId::CONTROLLER),
                sink: self.sink.as_mut(),
                now,
                tap: self.invariants.as_deref_mut(),
            };
            if self.stopping {
                self.ctrl.shutdown(clock, &mut bus)?;
            }
            let t = match self.serial.as_mut() {
                Some((_, ctl)) => *self.ctrl.step_with_serial(clock, &mut bus, ctl)?,
                None => *self.ctrl.step(clock, &mut bus)?,
            };
            self.observe(now, &t);
        }
        Ok(())
    }
}

/// Bytes from the host go to the rig's FT 300 firmware (the device side of its serial link).
pub(crate) fn ft300_receive<S: ByteIo>(rig: &mut Rig, link: &mut S, now: SimTime) {
    let Some(ft) = rig.ft300_mut() else {
        return;
    };
    let mut buf = [0u8; 256];
    loop {
        let n = link.read(&mut buf);
        if n == 0 {
            break;
        }
        ft.handle_rx(now, &buf[..n]);
    }
}

/// The FT 300 firmware's pending bytes go to the host, through the fault layer when there is
/// one; returns how many bytes the link refused (lost, as on a UART with a full FIFO).
pub(crate) fn ft300_transmit<S: ByteIo>(
    rig: &mut Rig,
    link: &mut S,
    mut faults: Option<&mut Injector>,
) -> u64 {
    let Some(ft) = rig.ft300_mut() else {
        return 0;
    };
    let mut buf = [0u8; 256];
    let mut lost = 0;
    loop {
        let n = ft.poll_tx(&mut buf);
        if n == 0 {
            break;
        }
        let n = match faults.as_deref_mut() {
            Some(inj) => inj.serial_to_controller(&mut buf[..n]),
            None => n,
        };
        let bytes = &buf[..n];
        lost += (bytes.len() - link.write(bytes)) as u64;
    }
    lost
}

/// What the fault triggers see of the run: the plant's contact and alignment (the same
/// 1 deg as the `aligned` event) and whether the gate is closed.
pub(crate) fn fault_events(truth: &firmware_sim::rig::Truth, gated: bool) -> FaultEvents {
    let c = &truth.contact;
    FaultEvents {
        contact: c.in_contact,
        aligned: c.in_contact && c.misalignment_rad < 1f64.to_radians(),
        gated,
    }
}

/// Records the fault layer's starts and ends on `/faults`.
pub(crate) fn record_fault_log(inj: &mut Injector, sink: Option<&mut RecordSink>) {
    let mut sink = sink;
    for e in inj.drain_log() {
        if let Some(s) = sink.as_deref_mut() {
            s.push(
                e.at,
                Record::Fault(FaultRecord {
                    index: e.index as u32 + 1,
                    kind: e.kind.as_str(),
                    phase: e.phase.as_str(),
                    affected: e.affected,
                }),
            );
        }
    }
}

/// What the summary and the recording see of the world in one tick: the rig's ground truth
/// in-process, or the arm's own report and the scenario's surface model in `hilbench control`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct TickView {
    pub in_contact: bool,
    pub depth_m: f64,
    pub misalignment_rad: f64,
    pub pose_base: nalgebra::Isometry3<f64>,
    pub q_rad: nalgebra::Vector6<f64>,
    pub qdot_radps: nalgebra::Vector6<f64>,
    /// The true wrench on the sensor (sensor frame), when a ground truth exists.
    pub true_wrench: Option<firmware_sim::util::spatial::Wrench>,
    /// True when the contact fields are an estimate (recorded to `/estimate/contact`), false
    /// for the ground truth (`/truth/contact`).
    pub estimated: bool,
}

impl TickView {
    fn from_truth(truth: &firmware_sim::rig::Truth) -> Self {
        let c = &truth.contact;
        TickView {
            in_contact: c.in_contact,
            depth_m: c.depth_m,
            misalignment_rad: c.misalignment_rad,
            pose_base: truth.pose_base,
            q_rad: truth.q_rad,
            qdot_radps: truth.qdot_radps,
            true_wrench: Some(c.wrench_sensor),
            estimated: false,
        }
    }
}

/// Feeds one controller tick to the summary and records it with its events.
pub(crate) fn observe_tick(
    now: SimTime,
    t: &ControllerTick,
    view: &TickView,
    fault: Option<crate::control::supervisor::Fault>,
    summary: &mut SummaryBuilder,
    events: &mut EventState,
    sink: Option<&mut RecordSink>,
) {
    let gate = if t.policy_ran { t.policy.gate } else { 1.0 };
    let m = t.measurement.map(|m| m.wrench_tool).unwrap_or_default();
    summary.observe(&Observation {
        t_s: now.as_secs_f64(),
        in_contact: view.in_contact,
        misalignment_rad: Some(view.misalignment_rad),
        tau_xy_nm: [m.torque_nm.x, m.torque_nm.y],
        force_n: m.force_n.into(),
        gate,
        cmd_twist: t.command.to_vector().into(),
        fresh_sample: t.fresh_measurement,
        pose_base: view.pose_base,
        ft_age_s: t.measurement.map_or(f64::INFINITY, |m| {
            now.as_secs_f64() - m.rx_time.as_secs_f64()
        }),
    });
    let Some(sink) = sink else {
        return;
    };
    record_state(now, t, view, sink);
    record_events(now, view, gate, fault, events, sink);
}

/// Records one tick's state: the measured and true wrench, the command, the policy's terms,
/// the pose, the joints and the contact (truth or estimate).
fn record_state(now: SimTime, t: &ControllerTick, view: &TickView, sink: &mut RecordSink) {
    if let (true, Some(meas)) = (t.fresh_measurement, t.measurement) {
        sink.push(
            now,
            Record::FtMeasured(WrenchRecord::from(meas.wrench_tool)),
        );
    }
    if let Some(w) = view.true_wrench {
        sink.push(now, Record::FtTrue(WrenchRecord::from(w)));
    }
    let frame = match t.twist_frame {
        firmware_sim::arm::proto::TwistFrame::Tool => FrameId::Tool,
        firmware_sim::arm::proto::TwistFrame::Base => FrameId::Base,
    };
    if t.command_sent {
        sink.push(now, Record::CmdTwist(TwistRecord::new(t.command, frame)));
    }
    if let Some(executed) = t.executed_twist {
        sink.push(now, Record::ToolTwist(TwistRecord::new(executed, frame)));
    }
    if t.policy_ran {
        let p = &t.policy;
        sink.push(
            now,
            Record::PolicyTerms(PolicyTermsRecord {
                gate: p.gate,
                force_error_y_n: p.error_y_n,
                force_error_z_n: p.error_z_n,
                tau_x_nm: p.torque_used_nm[0],
                tau_y_nm: p.torque_used_nm[1],
                wrench_force_n: p.wrench_filtered.force_n.into(),
                wrench_torque_nm: p.wrench_filtered.torque_nm.into(),
                twist_linear_mps: p.twist_tool.linear_mps.into(),
                twist_angular_radps: p.twist_tool.angular_radps.into(),
            }),
        );
    }
    sink.push(
        now,
        Record::ToolPose(PoseRecord::from_isometry(&view.pose_base, FrameId::Base)),
    );
    sink.push(
        now,
        Record::JointState(JointStateRecord {
            position_rad: view.q_rad.into(),
            velocity_radps: view.qdot_radps.into(),
        }),
    );
    let contact = ContactRecord {
        in_contact: view.in_contact,
        depth_m: view.depth_m,
        misalignment_rad: view.misalignment_rad,
    };
    sink.push(
        now,
        if view.estimated {
            Record::ContactEstimate(contact)
        } else {
            Record::Contact(contact)
        },
    );
}

/// Records the events of one tick: contact, alignment and gate transitions, and the first
/// fault.
fn record_events(
    now: SimTime,
    view: &TickView,
    gate: f64,
    fault: Option<crate::control::supervisor::Fault>,
    events: &mut EventState,
    sink: &mut RecordSink,
) {
    // Events on transitions.
    let aligned = view.in_contact && view.misalignment_rad < 1f64.to_radians();
    let gated = gate < crate::session::summary::GATED_BELOW;
    let e = events;
    let mut ev = |kind: EventKind, value: f64| {
        sink.push(
            now,
            Record::Event(EventRecord {
                kind,
                code: 0,
                value,
                detail: "",
            }),
        );
    };
    if view.in_contact != e.in_contact {
        ev(
            if view.in_contact {
                EventKind::Contact
            } else {
                EventKind::ContactLost
            },
            view.depth_m,
        );
        e.in_contact = view.in_contact;
    }
    // (was, now, event when it turns on, event when it turns off, value)
    for (state, now_on, on, off, value) in [
        (
            &mut e.aligned,
            aligned,
            EventKind::Aligned,
            EventKind::Misaligned,
            view.misalignment_rad,
        ),
        (
            &mut e.gated,
            gated,
            EventKind::Gated,
            EventKind::Ungated,
            gate,
        ),
    ] {
        if *state != now_on {
            ev(if now_on { on } else { off }, value);
            *state = now_on;
        }
    }
    if let (Some(f), false) = (fault, e.faulted) {
        sink.push(
            now,
            Record::Event(EventRecord {
                kind: EventKind::Fault,
                code: f.cause.code(),
                value: 0.0,
                detail: f.cause.name(),
            }),
        );
        e.faulted = true;
    }
}

impl Loop {
    /// The device task with the fault layer between the rig and the bus (module docs of
    /// [`firmware_sim::fault`]).
    fn device_with_faults(&mut self, now: SimTime) -> Result<(), BusError> {
        let Some(inj) = self.faults.as_mut() else {
            return Ok(());
        };
        let (to_rig, to_ctl) = &mut self.fault_frames;
        to_rig.clear();
        to_ctl.clear();
        inj.update(
            now,
            fault_events(self.rig.truth(), self.events.gated),
            &mut self.rig,
        );
        record_fault_log(inj, self.sink.as_mut());
        self.bus.advance(now);
        let mut ep = self.bus.endpoint(EndpointId::DEVICE);
        while let Some(rx) = ep.receive()? {
            inj.to_device(rx.frame, to_rig);
        }
        inj.release(to_rig, to_ctl);
        for f in to_rig.drain(..) {
            self.rig.handle_frame(now, &f);
        }
        if let Some((dev, _)) = self.serial.as_mut() {
            if inj.link_down() {
                let mut sink = [0u8; 256];
                while dev.read(&mut sink) > 0 {}
            } else {
                ft300_receive(&mut self.rig, dev, now);
            }
        }
        self.rig.handle_tick(now);
        while let Some(f) = self.rig.poll_transmit() {
            inj.to_controller(f, to_ctl);
        }
        for f in to_ctl.drain(..) {
            if ep.transmit(&f).is_err() {
                self.device_tx_errors += 1;
            }
        }
        if let Some((dev, _)) = self.serial.as_mut() {
            self.device_tx_errors += ft300_transmit(&mut self.rig, dev, Some(inj));
        }
        record_fault_log(inj, self.sink.as_mut());
        Ok(())
    }

    fn observe(&mut self, now: SimTime, t: &ControllerTick) {
        if let Some(inv) = self.invariants.as_deref_mut() {
            inv.tick(now, self.ctrl.fault().is_some());
        }
        log_response(self.response.as_mut(), now, t);
        let truth = self.rig.truth();
        self.watch.observe(
            now.as_secs_f64(),
            self.ctrl.fault(),
            t.command_sent,
            t.command.to_vector().iter().all(|v| *v == 0.0),
            truth.qdot_radps.amax(),
        );
        let view = TickView::from_truth(self.rig.truth());
        observe_tick(
            now,
            t,
            &view,
            self.ctrl.fault(),
            &mut self.summary,
            &mut self.events,
            self.sink.as_mut(),
        );
    }

    fn record_timing(&mut self, t: &TickTiming) {
        record_timing(self.sink.as_mut(), t, 2);
    }
}

impl Stoppable for Loop {
    fn stop_parts(&mut self) -> Option<(&mut bool, &mut Option<RecordSink>)> {
        Some((&mut self.stopping, &mut self.sink))
    }

    fn record_tick(&mut self, t: &TickTiming) {
        self.record_timing(t);
    }
}

/// Marks the end of the run on `/events` (`run_end`, `value` the time in s, `detail` what
/// ended it), before the stop window runs.
pub(crate) fn record_run_end(sink: Option<&mut RecordSink>, now: SimTime, ended_by: &'static str) {
    if let Some(sink) = sink {
        sink.push(
            now,
            Record::Event(EventRecord {
                kind: EventKind::RunEnd,
                code: 0,
                value: now.as_secs_f64(),
                detail: ended_by,
            }),
        );
    }
}

/// Records one tick's timing (wake-up latency, the first `tasks` tasks' times, overrun).
pub(crate) fn record_timing(sink: Option<&mut RecordSink>, t: &TickTiming, tasks: usize) {
    if let Some(sink) = sink {
        let c = &t.clock;
        sink.push(
            c.deadline,
            Record::Timing(TimingRecord::new(
                c.tick,
                i64::try_from(c.wake_latency_ns).unwrap_or(i64::MAX),
                &c.exec_ns[..tasks.min(c.exec_ns.len())],
                c.overrun,
            )),
        );
    }
}

/// A scenario error of `loaded` (its origin and a message).
fn scenario_error(loaded: &LoadedScenario) -> impl Fn(String) -> BenchError + '_ {
    |message| BenchError::Scenario {
        origin: loaded.origin.clone(),
        message,
    }
}

/// Everything [`Bench::new`] builds before the clock is chosen.
struct Parts {
    sys: Loop,
    handle: Option<RecorderHandle>,
    schedule: Schedule,
    end: SimTime,
    seed: u64,
}

impl Parts {
    /// The bench, with the executor `make_exec` builds from the schedule (and, on the
    /// real-time clock, the session holding its real-time guards).
    fn into_bench<C: Clock>(
        self,
        make_exec: impl FnOnce(
            Schedule,
        ) -> Result<
            (Executor<C>, Option<crate::runtime::clock::RtSession>),
            BenchError,
        >,
    ) -> Result<Bench<C>, BenchError> {
        let (exec, session) = make_exec(self.schedule)?;
        Ok(Bench {
            exec,
            sys: self.sys,
            handle: self.handle,
            end: self.end,
            seed: self.seed,
            realtime: session.as_ref().map(|s| s.report().clone()),
            _session: session,
        })
    }
}

/// The scenario's controller (gains checked against the scenario's contact), reading the
/// sensor `sensor` names (`None`: the scenario's `controller.sensor`), running `law` (`None`:
/// the scenario's grasping policy).
pub(crate) fn controller_for(
    loaded: &LoadedScenario,
    sensor: Option<FtSensorKind>,
    law: Option<Box<dyn ControlLaw>>,
    check_gains: bool,
) -> Result<Controller, BenchError> {
    let sc = &loaded.scenario;
    let scenario_err = scenario_error(loaded);
    let period = Duration::from_micros(sc.executor.period_us);
    let mut cfg = sc.controller.clone();
    if let Some(k) = sensor {
        cfg.sensor = k;
    }
    let built = |r: Result<Controller, ControllerError>| {
        r.map_err(|source| BenchError::Controller {
            origin: loaded.origin.clone(),
            source,
        })
    };
    if let Some(law) = law {
        // A user's law: its stability is the user's (only the grasping policy's gains have a
        // closed-loop model to check).
        return built(Controller::new(&cfg, law, &sc.supervisor, period));
    }
    if sc.controller.law == LawKind::OpenLoop {
        // Open loop: no feedback, so no closed loop whose gains could be checked.
        let law =
            OpenLoop::new(&sc.open_loop).map_err(|e| scenario_err(format!("open_loop: {e}")))?;
        return built(Controller::new(&cfg, law, &sc.supervisor, period));
    }
    use firmware_sim::plant::contact::{FrictionModel, ModelKind};
    // The loads the contact puts on the policy's axes (GainCheck docs): physical mode pushes
    // z with its normal spring and damper and y sideways with the same, and its friction loads
    // y too (LuGre: the stuck bristles; regularised: the viscous slope at the force target).
    // Paper mode has neither damping nor friction (F_y = 0: no y loop), and its moment
    // r F_e sin(theta) (eq. 20) is a rotational stiffness r F_dz.
    let c = &sc.contact;
    let physical = c.model == ModelKind::Physical;
    let friction = physical && c.friction_coefficient > 0.0;
    let lugre = friction && c.friction_model == FrictionModel::Lugre;
    let regularised = friction && c.friction_model == FrictionModel::Regularised;
    let latency = sc.bus.latency_ticks;
    let gains = GainCheck {
        contact_stiffness_npm: c.stiffness_n_per_m,
        contact_damping_nspm: if physical { c.damping_n_s_per_m } else { 0.0 },
        lateral_stiffness_npm: if physical { c.stiffness_n_per_m } else { 0.0 },
        lateral_damping_nspm: if physical { c.damping_n_s_per_m } else { 0.0 },
        tangential_stiffness_npm: if lugre {
            c.tangential_stiffness_n_per_m
        } else {
            0.0
        },
        tangential_damping_nspm: if lugre {
            c.bristle_damping_n_s_per_m + c.viscous_friction_n_s_per_m
        } else {
            0.0
        },
        friction_force_n: if regularised {
            c.friction_coefficient * sc.policy.f_dz_n.abs()
        } else {
            0.0
        },
        friction_regularisation_mps: c.friction_regularisation_mps,
        rotational_stiffness_nmprad: if physical {
            GainCheck::default().rotational_stiffness_nmprad
        } else {
            c.plate_radius_m * sc.policy.f_dz_n.abs()
        },
        // The in-process bus: the F/T reading is a tick old plus the latency, a twist reaches
        // the arm after max(1, latency) ticks (GainCheck docs).
        measurement_delay_ticks: 1 + latency,
        command_delay_ticks: latency.max(1),
        controller_period_s: period.as_secs_f64(),
        command_every_ticks: (1.0 / (sc.controller.arm.command_rate_hz * period.as_secs_f64()))
            .round() as u32,
        arm_tau_s: sc.arm.velocity_time_constant_s,
        arm_dsp_period_s: sc.arm.dsp_period_s,
    };
    if check_gains {
        gains
            .check(&sc.policy)
            .map_err(|e| scenario_err(format!("policy gains: {e}")))?;
    }
    let policy =
        GraspPolicy::new(sc.policy.clone()).map_err(|e| scenario_err(format!("policy: {e}")))?;
    built(Controller::new(&cfg, policy, &sc.supervisor, period))
}

/// Logs a tick's command (when one was sent) and executed twist (when a report completed)
/// for the step-response fit of an open-loop run.
pub(crate) fn log_response(log: Option<&mut ResponseLog>, now: SimTime, t: &ControllerTick) {
    let Some(log) = log else {
        return;
    };
    let t_s = now.as_secs_f64();
    if t.command_sent {
        log.command(t_s, t.command.to_vector().into());
    }
    if let Some(e) = t.executed_twist {
        log.executed(t_s, e.to_vector().into());
    }
}

/// The fits of an open-loop run's log (`None` without one); a log that ran out of room is
/// an error line of the run.
pub(crate) fn step_response_of(
    log: Option<&ResponseLog>,
    errors: &mut Vec<String>,
) -> Option<Vec<StepFit>> {
    let log = log?;
    if log.dropped() > 0 {
        errors.push(format!(
            "the step-response log was full: {} samples were not kept, so the fits miss them",
            log.dropped()
        ));
    }
    Some(log.fit(&FitBounds::default()))
}

/// Room for an open-loop run's step-response log, reserved before the run: every command
/// change (at most two per step, plus the stop) and every arm status report until the end of
/// the stop window.
pub(crate) fn response_log_for(
    sc: &crate::session::scenario::Scenario,
    duration_s: f64,
) -> ResponseLog {
    let changes = 2 * sc.open_loop.steps.len() + 16;
    let reports = ((duration_s + STOP_WINDOW_S) * sc.arm.status_rate_hz).ceil() as usize + 16;
    ResponseLog::with_capacity(changes, reports)
}

/// Opens the run's recording when `opts.out` asks for one; `clock` and `extra` go into the
/// metadata record next to the scenario, its origin, the seed and the duration.
pub(crate) fn recording_for(
    loaded: &LoadedScenario,
    opts: &RunOptions<'_>,
    realtime: bool,
    seed: u64,
    duration_s: f64,
    extra: &[(&str, String)],
) -> Result<(Option<RecordSink>, Option<RecorderHandle>), BenchError> {
    let Some(path) = &opts.out else {
        return Ok((None, None));
    };
    let sc = &loaded.scenario;
    let rec_opts = opts.recorder.unwrap_or_else(|| {
        if realtime {
            RecorderOptions::real_time()
        } else {
            RecorderOptions::simulated()
        }
    });
    let mut meta = RunMetadata {
        scenario_name: sc.name.clone(),
        scenario_toml: loaded.text.clone(),
        seed,
        extra: Default::default(),
    };
    meta.extra
        .insert("scenario_origin".into(), loaded.origin.clone());
    meta.extra
        .insert("duration_s".into(), format!("{duration_s}"));
    meta.extra.insert(
        "clock".into(),
        if realtime { "realtime" } else { "simulated" }.into(),
    );
    if let Some(p) = opts.overrun {
        meta.extra.insert("overrun_override".into(), p.to_string());
    }
    for (k, v) in extra {
        meta.extra.insert((*k).to_string(), v.clone());
    }
    let (s, h) = Recorder::create(path, &meta, rec_opts)?;
    Ok((Some(s), Some(h)))
}

/// Ends a recording: the end-of-run timing report goes into a trailing Metadata record (the
/// clock-based report and the wake-up latency histogram buckets; on the real-time clock also
/// the wall-clock report and each task's wall-clock histogram), the sink is dropped and the
/// file finished. On the simulated clock everything in it is deterministic.
pub(crate) fn finish_recording<C: Clock>(
    handle: Option<RecorderHandle>,
    sink: Option<RecordSink>,
    timing: &TimingReport,
    exec: &Executor<C>,
    tasks: &[TaskId],
) -> Result<Option<RecordStats>, BenchError> {
    let Some(h) = handle else {
        return Ok(None);
    };
    let mut trailer = std::collections::BTreeMap::new();
    trailer.insert(
        "timing_clock".to_string(),
        serde_json::to_string(&timing.clock).unwrap_or_default(),
    );
    trailer.insert(
        WAKE_LATENCY_HISTOGRAM_KEY.to_string(),
        histogram_json(exec.wake_latency_histogram()),
    );
    if !timing.simulated_clock {
        trailer.insert(
            "timing_wall".to_string(),
            serde_json::to_string(&timing.wall).unwrap_or_default(),
        );
        let per_task: Vec<String> = tasks
            .iter()
            .zip(&timing.wall.tasks)
            .filter_map(|(id, report)| {
                let h = exec.task_wall_histogram(*id)?;
                let name = serde_json::to_string(report.name).ok()?;
                Some(format!("{name}:{}", histogram_json(h)))
            })
            .collect();
        trailer.insert(
            TASK_WALL_HISTOGRAM_KEY.to_string(),
            format!("{{{}}}", per_task.join(",")),
        );
    }
    h.set_trailer(trailer);
    drop(sink);
    Ok(Some(h.finish()?))
}

/// The fault layer of the scenario's `[[faults]]` (`None` without any), drawing from `seed`.
pub(crate) fn injector_for(
    loaded: &LoadedScenario,
    seed: u64,
) -> Result<Option<Injector>, BenchError> {
    let sc = &loaded.scenario;
    if sc.faults.is_empty() {
        return Ok(None);
    }
    let ctx = firmware_sim::fault::Context {
        tick_ns: sc.executor.period_us * 1000,
        ft300: sc.controller.sensor == FtSensorKind::Ft300,
    };
    Injector::new(&sc.faults, seed, ctx)
        .map(Some)
        .map_err(|(i, e)| BenchError::Scenario {
            origin: loaded.origin.clone(),
            message: format!("faults[{i}].{}: {}", e.key, e.message),
        })
}

fn build(
    loaded: &LoadedScenario,
    opts: &RunOptions<'_>,
    realtime: bool,
    law: Option<Box<dyn ControlLaw>>,
) -> Result<Parts, BenchError> {
    let sc = &loaded.scenario;
    let scenario_err = scenario_error(loaded);
    let seed = opts.seed.unwrap_or(sc.seed);
    let duration_s = opts.duration_s.unwrap_or(sc.duration_s);
    let rig_cfg = sc.rig_config().map_err(&scenario_err)?;
    let rig = Rig::new(&rig_cfg, seed).map_err(|e| scenario_err(e.to_string()))?;
    let law_name = law.as_ref().map(|l| l.name());
    let ctrl = controller_for(loaded, None, law, !opts.skip_gain_check)?;
    let bus = VirtualBus::new(&VirtualBusConfig {
        latency_ticks: sc.bus.latency_ticks,
        rx_capacity: sc.bus.queue_capacity,
        in_flight_capacity: sc.bus.queue_capacity.max(256),
        ..VirtualBusConfig::default()
    })?;
    // A caller's control law is named in the metadata (the scenario's policy is not: its
    // gains are in the scenario).
    let mut extra: Vec<(&str, String)> = law_name
        .map(|n| ("control_law", n.to_string()))
        .into_iter()
        .collect();
    if opts.skip_gain_check {
        extra.push(("gain_check", "skipped".to_string()));
    }
    let (sink, handle) = recording_for(loaded, opts, realtime, seed, duration_s, &extra)?;
    let mut schedule = Schedule::new();
    let device_task = schedule
        .add("device", 1, 0)
        .map_err(|e| BenchError::Exec(e.to_string()))?;
    let controller_task = schedule
        .add("controller", 1, 0)
        .map_err(|e| BenchError::Exec(e.to_string()))?;
    let serial = (sc.controller.sensor == FtSensorKind::Ft300)
        .then(|| BytePipe::pair(crate::can::serial::RING_BYTES));
    let faults = injector_for(loaded, seed)?;
    let sys = Loop {
        bus,
        serial,
        rig,
        ctrl,
        sink,
        summary: SummaryBuilder::for_scenario(sc, duration_s, sc.executor.period_us as f64 * 1e-6),
        events: EventState::default(),
        stopping: false,
        device_tx_errors: 0,
        device_task,
        controller_task,
        scenario: sc.name.clone(),
        f_dz_n: sc.policy.f_dz_n,
        acceptance: sc.acceptance.clone(),
        out: opts.out.clone(),
        response: (law_name.is_none() && sc.controller.law == LawKind::OpenLoop)
            .then(|| response_log_for(sc, duration_s)),
        faults,
        fault_frames: (Vec::with_capacity(64), Vec::with_capacity(64)),
        watch: FaultWatch::default(),
        scenario_full: Box::new(sc.clone()),
        invariants: opts
            .invariants
            .then(|| Box::new(Invariants::for_scenario(sc))),
    };
    let end = SimTime::from_nanos((duration_s * 1e9).round() as u64);
    Ok(Parts {
        sys,
        handle,
        schedule,
        end,
        seed,
    })
}

/// A scenario's whole loop on one clock: the harness for whole-loop tests (`step`,
/// `run_until`) and what `hilbench run` drives.
pub struct Bench<C: Clock> {
    exec: Executor<C>,
    sys: Loop,
    handle: Option<RecorderHandle>,
    end: SimTime,
    seed: u64,
    realtime: Option<RtReport>,
    /// Holds the real-time guards (cpu_dma_latency) for the bench's lifetime.
    _session: Option<crate::runtime::clock::RtSession>,
}

impl<C: Clock> std::fmt::Debug for Bench<C> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bench")
            .field("scenario", &self.sys.scenario)
            .field("next_tick", &self.exec.next_tick())
            .finish()
    }
}

impl Bench<SimClock> {
    /// The scenario on the simulated lockstep clock: bit-exact, as fast as the CPU allows.
    pub fn simulated(loaded: &LoadedScenario, opts: &RunOptions<'_>) -> Result<Self, BenchError> {
        Self::simulated_with_law(loaded, opts, None)
    }

    /// The same with a control law of the caller's instead of the scenario's grasping policy
    /// (`None`: the policy); see [`crate::control::law`].
    pub fn simulated_with_law(
        loaded: &LoadedScenario,
        opts: &RunOptions<'_>,
        law: Option<Box<dyn ControlLaw>>,
    ) -> Result<Self, BenchError> {
        let config = opts.exec_config(&loaded.scenario);
        build(loaded, opts, false, law)?.into_bench(|schedule| {
            let (clock, _handle) = SimClock::mock();
            let mut exec = Executor::new(clock, schedule, config)
                .map_err(|e| BenchError::Exec(e.to_string()))?;
            exec.set_wall_timing(!opts.no_task_wall_timing);
            Ok((exec, None))
        })
    }
}

/// Applies the real-time set-up to the calling thread and builds an executor on the real-time
/// clock: what `Bench::realtime`, the emulator and `control` all start with. The session
/// holds the guards (cpu_dma_latency) and must live as long as the executor runs.
pub(crate) fn realtime_executor(
    setup: &RtSetup,
    clock: &RealClockConfig,
    schedule: Schedule,
    config: crate::runtime::exec::ExecConfig,
) -> Result<(Executor<RealClock>, crate::runtime::clock::RtSession), BenchError> {
    let session = setup
        .apply()
        .map_err(|e| BenchError::Realtime(e.to_string()))?;
    let clock = RealClock::new(clock).map_err(|e| BenchError::Realtime(e.to_string()))?;
    let exec =
        Executor::new(clock, schedule, config).map_err(|e| BenchError::Exec(e.to_string()))?;
    Ok((exec, session))
}

impl Bench<RealClock> {
    /// The scenario on the real-time clock with the given set-up (affinity, SCHED_FIFO,
    /// mlockall, cpu_dma_latency); what it actually got is in the report.
    pub fn realtime(
        loaded: &LoadedScenario,
        opts: &RunOptions<'_>,
        setup: &RtSetup,
        clock: &RealClockConfig,
    ) -> Result<Self, BenchError> {
        let config = opts.exec_config(&loaded.scenario);
        build(loaded, opts, true, None)?.into_bench(|schedule| {
            let (exec, session) = realtime_executor(setup, clock, schedule, config)?;
            Ok((exec, Some(session)))
        })
    }
}

impl<C: Clock> Bench<C> {
    /// Runs one base tick (both tasks).
    pub fn step(&mut self) -> Result<TickTiming, BenchError> {
        let t = self
            .exec
            .step(&mut self.sys)
            .map_err(|e| BenchError::Exec(e.to_string()))?;
        self.sys.record_timing(&t);
        Ok(t)
    }

    /// Runs ticks until the next deadline is at or after `t` (or the stop flag is set).
    pub fn run_until(
        &mut self,
        t: SimTime,
        stop: Option<&AtomicBool>,
    ) -> Result<crate::runtime::exec::StopReason, BenchError> {
        let mut when = crate::runtime::exec::StopWhen::before(t);
        if let Some(flag) = stop {
            when = when.or_flag(flag);
        }
        // A recording that fails ends the run at once (its verdict could not be checked
        // against what it recorded): the loop stops with `StopReason::Callback`.
        self.exec
            .run_until(&mut self.sys, when, |s, t| {
                s.record_timing(t);
                if s.sink.as_ref().is_some_and(RecordSink::writer_failed) {
                    return ControlFlow::Break(());
                }
                ControlFlow::Continue(())
            })
            .map_err(|e| BenchError::Exec(e.to_string()))
    }

    /// The scenario's end time.
    pub fn end(&self) -> SimTime {
        self.end
    }

    /// The time of the next tick.
    pub fn now(&self) -> SimTime {
        self.exec.deadline(self.exec.next_tick())
    }

    /// Fault injection: delivers `frame` straight to the rig at the next tick's time, as if a
    /// third node had sent it (e.g. a NETCANOEM RESET, a corrupt arm command).
    pub fn inject_device_frame(&mut self, frame: &firmware_sim::util::frame::CanFrame) {
        let now = self.now();
        self.sys.rig.handle_frame(now, frame);
    }

    /// The rig (ground truth, firmware counters).
    pub fn rig(&self) -> &Rig {
        &self.sys.rig
    }

    /// The controller (last tick, fault, clients).
    pub fn controller(&self) -> &Controller {
        &self.sys.ctrl
    }

    /// Ends the run through the one stop path ([`crate::session::stop`]): zero velocity, the
    /// stop window so the arm executes it, the recording finished; then the report. Every
    /// run ends here, whatever ended it, and every error on the way is in the report's
    /// `errors` (and fails the `no_errors` criterion).
    ///
    /// The recording ends with the Metadata record [`crate::record::TRAILER_METADATA`]: key
    /// `timing_clock` (the executor-clock part of the timing report, JSON) and
    /// [`WAKE_LATENCY_HISTOGRAM_KEY`]; on the real-time clock also `timing_wall` and
    /// [`TASK_WALL_HISTOGRAM_KEY`].
    pub fn finish(self, ended_by: &'static str) -> RunReport {
        self.finish_with(ended_by, Vec::new())
    }

    fn finish_with(mut self, ended_by: &'static str, mut errors: Vec<String>) -> RunReport {
        let tasks = [self.sys.device_task, self.sys.controller_task];
        let stopped = stop(
            &mut self.exec,
            &mut self.sys,
            self.handle.take(),
            &tasks,
            ended_by,
            STOP_WINDOW_S,
        );
        errors.extend(stopped.problems);
        let sys = &mut self.sys;
        let step_response = step_response_of(sys.response.as_ref(), &mut errors);
        let fault = sys.ctrl.fault();
        let arm_rejects = sys.rig.arm_counters().rejected_total();
        let ft_rejects = sys.rig.netcanoem_status().invalid_frames();
        let cc = *sys.ctrl.counters();
        let a = sys.ctrl.arm().counters();
        let bus_drops: u64 = [EndpointId::CONTROLLER, EndpointId::DEVICE]
            .iter()
            .filter_map(|id| sys.bus.counters(*id))
            .map(|c| c.rx_dropped + c.tx_rejected)
            .sum();
        let counts = RunCounts {
            frames_sent: cc.frames_sent,
            frames_received: cc.frames_received,
            frames_rejected: arm_rejects
                + ft_rejects
                + sys.ctrl.ft_rejected()
                + a.bad_crc
                + a.bad_format,
            frames_dropped: bus_drops + sys.device_tx_errors,
            overruns: stopped.timing.clock.overruns,
            faults: u64::from(fault.is_some()),
            dropped_records: stopped
                .record_stats
                .as_ref()
                .map_or(0, |s| s.dropped_records),
            errors: errors.len() as u64,
        };
        let mut summary = sys.summary.finish(sys.f_dz_n, counts);
        summary.judge(&sys.acceptance);
        if ended_by == ENDED_BY_SIGNAL {
            summary.mark_interrupted();
        }
        let faults = match &sys.faults {
            Some(inj) => {
                let specs: Vec<_> = inj.specs().cloned().collect();
                let mut reports = crate::session::faults::reports(
                    &specs,
                    &inj.outcomes(),
                    &sys.watch,
                    &sys.scenario_full,
                );
                crate::session::faults::judge(
                    &mut summary,
                    &mut reports,
                    &specs,
                    inj.frames_made_bad(),
                );
                reports
            }
            None => Vec::new(),
        };
        let invariants = sys.invariants.take().map(|inv| {
            inv.finish(
                self.exec.deadline(self.exec.next_tick()),
                (cc.frames_sent, cc.frames_received),
                stopped.record_stats.as_ref(),
            )
        });
        if let Some(inv) = &invariants {
            crate::session::invariants::judge(&mut summary, inv);
        }
        RunReport {
            scenario: sys.scenario.clone(),
            seed: self.seed,
            summary,
            timing: stopped.timing,
            realtime: self.realtime.take(),
            recording: sys.out.clone(),
            record_stats: stopped.record_stats,
            final_joint_speed_radps: sys.rig.truth().qdot_radps.amax(),
            fault,
            link: None,
            ft300: sys.ctrl.ft300().map(|c| c.counters()),
            serial: None,
            ended_by,
            overrun_policy: self.exec.config().overrun,
            errors,
            step_response,
            faults,
            invariants,
        }
    }

    fn run_to_end(mut self, stop: Option<&AtomicBool>) -> RunReport {
        let end = self.end;
        match self.run_until(end, stop) {
            Ok(crate::runtime::exec::StopReason::Flag) => self.finish(ENDED_BY_SIGNAL),
            Ok(crate::runtime::exec::StopReason::Callback) => {
                let why = self.recording_failure().unwrap_or_default();
                let at = self.now().as_secs_f64();
                self.finish_with(
                    "recording failed",
                    vec![format!(
                        "the recording failed at {at:.3} s, so the run was stopped there: {why}"
                    )],
                )
            }
            Ok(_) => self.finish("end of scenario"),
            Err(e) => {
                let why = if self.exec.halted_at().is_some() {
                    "overrun policy halted the executor"
                } else {
                    "error"
                };
                self.finish_with(why, vec![format!("the run stopped early: {e}")])
            }
        }
    }

    /// What went wrong with the recording, once its writer has failed.
    fn recording_failure(&self) -> Option<String> {
        let sink = self.sys.sink.as_ref()?;
        sink.writer_failed().then(|| {
            sink.status().failure().map_or_else(
                || "the writer stopped".to_string(),
                |f| {
                    let kept = f.written_until.map_or_else(
                        || "nothing".to_string(),
                        |t| format!("everything up to {:.3} s", t.as_secs_f64()),
                    );
                    format!("{} (the file keeps {kept})", f.message)
                },
            )
        })
    }
}

/// The full control loop (rig + controller on the virtual bus, no recording) as a load for
/// `hilbench jitter --tasks control`: the same tasks `hilbench run --realtime` runs.
pub struct ControlLoad {
    sys: Loop,
    schedule: Schedule,
}

impl std::fmt::Debug for ControlLoad {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ControlLoad")
            .field("scenario", &self.sys.scenario)
            .finish()
    }
}

impl System for ControlLoad {
    type Error = BusError;
    fn run_task(&mut self, task: TaskId, now: SimTime, tick: u64) -> Result<(), BusError> {
        self.sys.run_task(task, now, tick)
    }
}

impl crate::jitter::Workload for ControlLoad {
    fn schedule(&self) -> Result<Schedule, crate::runtime::exec::ExecConfigError> {
        Ok(self.schedule.clone())
    }
}

/// Builds the control loop of `loaded` for the jitter bench.
pub fn control_load(loaded: &LoadedScenario) -> Result<ControlLoad, BenchError> {
    let p = build(loaded, &RunOptions::default(), true, None)?;
    Ok(ControlLoad {
        sys: p.sys,
        schedule: p.schedule,
    })
}

/// Runs a scenario to the end (or until `opts.stop` is set) and reports.
pub fn run(loaded: &LoadedScenario, opts: &RunOptions<'_>) -> Result<RunReport, BenchError> {
    match &opts.realtime {
        None => Ok(Bench::simulated(loaded, opts)?.run_to_end(opts.stop)),
        Some((setup, clock)) => {
            Ok(Bench::realtime(loaded, opts, setup, clock)?.run_to_end(opts.stop))
        }
    }
}

/// Runs the scenario on the simulated clock with the caller's control law instead of the
/// scenario's grasping policy: the same F/T client, supervisor, arm client, stop path,
/// recording and acceptance criteria as [`run`]. See [`crate::control::law`].
pub fn run_with_law(
    loaded: &LoadedScenario,
    opts: &RunOptions<'_>,
    law: Box<dyn ControlLaw>,
) -> Result<RunReport, BenchError> {
    Ok(Bench::simulated_with_law(loaded, opts, Some(law))?.run_to_end(opts.stop))
}

/// The default recording path of a scenario: `<name>.mcap` in the current directory.
pub fn default_recording_path(name: &str) -> PathBuf {
    Path::new(&format!("{name}.mcap")).to_path_buf()
}
