//! The controller: the F/T client, the grasping policy, the safety supervisor and the arm
//! client, wired together behind one [`CanBus`].
//!
//! One [`Controller::step`] per base tick, in this order:
//! 1. every received frame goes to the F/T client or the arm client by id;
//! 2. once the F/T client runs (calibration read, tare done) the supervisor is armed;
//! 3. the policy updates on the latest measured wrench (tool frame);
//! 4. the supervisor judges the measurement, the arm's state and the policy's twist: on any
//!    fault it latches and the command becomes zero;
//! 5. the arm client takes the twist (or zero), the F/T client queues this tick's sample
//!    request, and both clients' frames go out on the bus.
//!
//! The controller never knows which bus it runs on: the in-process virtual bus, SocketCAN or
//! an SLCAN adapter all implement [`CanBus`].
//!
//! The F/T sensor is either an ATI NETCANOEM on the same CAN bus ([`Controller::new`]) or a
//! Robotiq FT 300 on a serial link ([`Controller::with_ft300`], stepped with
//! [`Controller::step_with_serial`]): the policy, supervisor and arm client do not change.
//! With the FT 300 the supervisor's F/T timeout is the client's stream watchdog
//! ([`ft300::ClientConfig::stream_loss_ms`], 160 ms by default) when that is longer, since the
//! sensor streams at 100 Hz only, and a stream the client declares lost is a fault at once.

use core::time::Duration;

use firmware_sim::arm::proto::TwistFrame;
use firmware_sim::arm::proto::is_arm_id;
use firmware_sim::util::frame::CanFrame;
use firmware_sim::util::spatial::Twist;
use firmware_sim::util::time::SimTime;
use serde::{Deserialize, Serialize};

use crate::can::BusError;
use crate::can::CanBus;
use crate::can::serial::ByteIo;
use crate::control::clients::arm;
use crate::control::clients::arm::ArmState;
use crate::control::clients::ft300;
use crate::control::clients::netcanoem;
use crate::control::clients::netcanoem::FtClientError;
use crate::control::clients::netcanoem::FtClientState;
use crate::control::clients::netcanoem::FtMeasurement;
use crate::control::law::ControlLaw;
use crate::control::policy::PolicyError;
use crate::control::policy::PolicyOutput;
use crate::control::supervisor::ArmInput;
use crate::control::supervisor::Fault;
use crate::control::supervisor::FtInput;
use crate::control::supervisor::Supervisor;
use crate::control::supervisor::SupervisorConfig;
use crate::control::supervisor::SupervisorError;
use crate::control::supervisor::Verdict;

/// Bytes moved per serial read or write call.
const SERIAL_CHUNK: usize = 256;

/// The controller's configuration: its two bus clients (the policy and the supervisor have
/// their own tables).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    /// The command source. Default `grasp_policy` (the scenario's `[policy]`); `open_loop`
    /// commands the fixed twist steps of the scenario's `[[open_loop.steps]]` and ignores
    /// the sensor (the arm's step response, the paper's Fig. 2). The F/T client and the
    /// supervisor run either way.
    pub law: LawKind,
    /// Which F/T sensor the bench reads. Default `netcanoem` (on the CAN bus); `ft300` reads
    /// a Robotiq FT 300 on a serial link (an in-process pipe for `hilbench run`, a port for
    /// `hilbench control --ft ft300:PORT`).
    pub sensor: FtSensorKind,
    /// The NETCANOEM F/T client (base id, timeouts, tare, sensor-to-tool transform).
    pub ft: netcanoem::ClientConfig,
    /// The FT 300 client, used when the sensor is a Robotiq FT 300 on a serial port
    /// (`hilbench control --ft ft300:PORT`).
    pub ft300: ft300::ClientConfig,
    /// The arm client (command rate, twist frame, enable at start, status timeout).
    pub arm: arm::ClientConfig,
}

/// Which command source a scenario's controller runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LawKind {
    /// The grasping policy with the scenario's `[policy]` gains.
    #[default]
    GraspPolicy,
    /// The open-loop step schedule of the scenario's `[open_loop]` table
    /// ([`OpenLoop`](crate::control::open_loop::OpenLoop)).
    OpenLoop,
}

/// Which F/T sensor the controller reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FtSensorKind {
    /// ATI NETCANOEM on the CAN bus.
    #[default]
    Netcanoem,
    /// Robotiq FT 300 on a serial link.
    Ft300,
}

/// A controller that cannot be built.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ControllerError {
    /// The F/T client's configuration.
    #[error("controller.ft: {0}")]
    Ft(#[from] FtClientError),
    /// The arm client's configuration.
    #[error("controller.arm: {0}")]
    Arm(#[from] arm::ClientError),
    /// The policy's parameters.
    #[error("policy: {0}")]
    Policy(#[from] PolicyError),
    /// The supervisor's configuration.
    #[error("supervisor: {0}")]
    Supervisor(#[from] SupervisorError),
    /// A start-up tare over no samples.
    #[error(
        "{table}.tare_samples = 0 with tare_at_start = true: the start-up tare would average no \
         samples; set tare_samples to 1 or more (the default is {default}), or tare_at_start = false"
    )]
    EmptyTare {
        /// The client's scenario table (`controller.ft` or `controller.ft300`).
        table: &'static str,
        /// The client's default sample count.
        default: u32,
    },
}

/// What the controller did in one tick, for recording and the summary.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerTick {
    /// The tick's time.
    pub now: SimTime,
    /// The newest F/T measurement, if any.
    pub measurement: Option<FtMeasurement>,
    /// True when `measurement` arrived since the previous tick.
    pub fresh_measurement: bool,
    /// The policy's output this tick (zero twist before the F/T client runs).
    pub policy: PolicyOutput,
    /// True when the policy ran this tick (the F/T client delivers measurements).
    pub policy_ran: bool,
    /// The supervisor's verdict.
    pub verdict: Verdict,
    /// The twist the arm client now sends (tool frame): zero once
    /// [`Controller::shutdown`] was called.
    pub command: Twist,
    /// True when the arm client sent a twist pair since the previous tick (including the
    /// immediate zero pair of a [`Controller::shutdown`] just before this step).
    pub command_sent: bool,
    /// The arm's last reported state.
    pub arm: ArmState,
    /// The tool twist the arm executed, from the status report that completed in this tick
    /// (`None` in the other ticks): `J(q) qdot` of the reported joint angles and velocities,
    /// in the frame the twists are commanded in ([`ControllerTick::twist_frame`]), so it
    /// compares with [`ControllerTick::command`] axis by axis.
    pub executed_twist: Option<Twist>,
    /// The frame of `command` and `executed_twist` (the arm client's `twist_frame`).
    pub twist_frame: TwistFrame,
}

/// A serial link that is never there, for [`Controller::step`].
struct NoSerial;

impl ByteIo for NoSerial {
    fn read(&mut self, _: &mut [u8]) -> usize {
        0
    }
    fn write(&mut self, _: &[u8]) -> usize {
        0
    }
}

/// Moves the FT 300 client's queued bytes to the link; what the link refuses is counted.
fn flush_serial<S: ByteIo>(c: &mut ft300::Client, link: &mut S, counters: &mut ControllerCounters) {
    let mut buf = [0u8; SERIAL_CHUNK];
    while c.tx_pending() > 0 {
        let n = c.poll_tx(&mut buf);
        let taken = link.write(&buf[..n]);
        if taken < n {
            counters.serial_tx_dropped += (n - taken) as u64;
            break;
        }
    }
}

/// Frame counters of the controller.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct ControllerCounters {
    /// Frames sent.
    pub frames_sent: u64,
    /// Frames received.
    pub frames_received: u64,
    /// Frames received that belong to neither client.
    pub frames_foreign: u64,
    /// Transmissions the bus refused (queue full, bus off).
    pub transmit_errors: u64,
    /// Bytes for the FT 300's serial link that its transmit queue refused.
    pub serial_tx_dropped: u64,
}

/// The F/T sensor's client.
#[derive(Debug)]
enum FtSource {
    NetCanOem(Box<netcanoem::Client>),
    Ft300(Box<ft300::Client>),
}

impl FtSource {
    fn state(&self) -> FtClientState {
        match self {
            FtSource::NetCanOem(c) => c.state(),
            FtSource::Ft300(c) => c.state(),
        }
    }

    fn latest(&self) -> Option<&FtMeasurement> {
        match self {
            FtSource::NetCanOem(c) => c.latest(),
            FtSource::Ft300(c) => c.latest(),
        }
    }
}

/// The bench-side controller. See the module docs for the order of one step.
#[derive(Debug)]
pub struct Controller {
    ft: FtSource,
    arm: arm::Client,
    law: Box<dyn ControlLaw>,
    supervisor: Supervisor,
    ft_ids: (u16, u16),
    dt_s: f64,
    last_seq: u64,
    last: ControllerTick,
    counters: ControllerCounters,
    /// Set by [`Controller::shutdown`]: every later step commands zero.
    stopping: bool,
    /// The arm client's `twist_pairs_sent` at the end of the previous step.
    pairs_sent_at_last_step: u64,
    /// The arm client's `reports_complete` at the end of the previous step.
    reports_at_last_step: u64,
}

impl Controller {
    /// Builds the controller `config.sensor` names (see [`Controller::netcanoem_based`] and
    /// [`Controller::with_ft300`]).
    pub fn new(
        config: &ControllerConfig,
        law: impl ControlLaw + 'static,
        supervisor: &SupervisorConfig,
        period: Duration,
    ) -> Result<Controller, ControllerError> {
        match config.sensor {
            FtSensorKind::Netcanoem => Self::netcanoem_based(config, law, supervisor, period),
            FtSensorKind::Ft300 => Self::with_ft300(config, law, supervisor, period),
        }
    }

    /// Builds the controller with the NETCANOEM on the CAN bus, whatever `config.sensor` says.
    pub fn netcanoem_based(
        config: &ControllerConfig,
        law: impl ControlLaw + 'static,
        supervisor: &SupervisorConfig,
        period: Duration,
    ) -> Result<Controller, ControllerError> {
        let ft = FtSource::NetCanOem(Box::new(netcanoem::Client::new(&config.ft)?));
        Self::build(config, ft, Box::new(law), supervisor.clone(), period)
    }

    /// Builds the controller with a Robotiq FT 300 on a serial link (`config.ft300`) instead
    /// of the NETCANOEM; step it with [`Controller::step_with_serial`].
    pub fn with_ft300(
        config: &ControllerConfig,
        law: impl ControlLaw + 'static,
        supervisor: &SupervisorConfig,
        period: Duration,
    ) -> Result<Controller, ControllerError> {
        let ft = FtSource::Ft300(Box::new(ft300::Client::new(&config.ft300)?));
        let mut sup = supervisor.clone();
        sup.ft_timeout_s = sup
            .ft_timeout_s
            .max(f64::from(config.ft300.stream_loss_ms) / 1e3);
        Self::build(config, ft, Box::new(law), sup, period)
    }

    fn build(
        config: &ControllerConfig,
        ft: FtSource,
        law: Box<dyn ControlLaw>,
        supervisor: SupervisorConfig,
        period: Duration,
    ) -> Result<Controller, ControllerError> {
        let (table, samples, at_start, default) = match &ft {
            FtSource::NetCanOem(_) => (
                "controller.ft",
                config.ft.tare_samples,
                config.ft.tare_at_start,
                netcanoem::ClientConfig::default().tare_samples,
            ),
            FtSource::Ft300(_) => (
                "controller.ft300",
                config.ft300.tare_samples,
                config.ft300.tare_at_start,
                ft300::ClientConfig::default().tare_samples,
            ),
        };
        if at_start && samples == 0 {
            return Err(ControllerError::EmptyTare { table, default });
        }
        let arm = arm::Client::new(config.arm.clone(), period)?;
        let supervisor = Supervisor::new(supervisor)?;
        let base = u16::from(config.ft.base_id) << 4;
        let last = ControllerTick {
            now: SimTime::ZERO,
            measurement: None,
            fresh_measurement: false,
            policy: PolicyOutput::default(),
            policy_ran: false,
            verdict: Verdict::Pass(Twist::zero()),
            command: Twist::zero(),
            command_sent: false,
            arm: *arm.state(),
            executed_twist: None,
            twist_frame: config.arm.twist_frame,
        };
        Ok(Controller {
            ft,
            arm,
            law,
            supervisor,
            ft_ids: (base, base | 0xF),
            dt_s: period.as_secs_f64(),
            last_seq: 0,
            last,
            counters: ControllerCounters::default(),
            stopping: false,
            pairs_sent_at_last_step: 0,
            reports_at_last_step: 0,
        })
    }

    /// One control tick at `now` on `bus`. Frames the bus refuses are counted; only a bus
    /// failure that makes further steps pointless (e.g. an I/O error) is returned.
    ///
    /// With an FT 300 (built by [`Controller::with_ft300`]) this sees no sensor; use
    /// [`Controller::step_with_serial`].
    pub fn step<B: CanBus>(
        &mut self,
        now: SimTime,
        bus: &mut B,
    ) -> Result<&ControllerTick, BusError> {
        self.step_inner(now, bus, None::<&mut NoSerial>)
    }

    /// One control tick with the FT 300's serial link: its received bytes go to the FT 300
    /// client first, its requests (and the stop jam) go out after. Same as
    /// [`Controller::step`] for a NETCANOEM controller (the link is left alone).
    pub fn step_with_serial<B: CanBus, S: ByteIo>(
        &mut self,
        now: SimTime,
        bus: &mut B,
        serial: &mut S,
    ) -> Result<&ControllerTick, BusError> {
        self.step_inner(now, bus, Some(serial))
    }

    fn step_inner<B: CanBus, S: ByteIo>(
        &mut self,
        now: SimTime,
        bus: &mut B,
        mut serial: Option<&mut S>,
    ) -> Result<&ControllerTick, BusError> {
        while let Some(rx) = bus.receive()? {
            self.counters.frames_received += 1;
            self.route(rx.timestamp, &rx.frame);
        }
        if let (FtSource::Ft300(c), Some(link)) = (&mut self.ft, serial.as_deref_mut()) {
            let mut buf = [0u8; SERIAL_CHUNK];
            loop {
                let n = link.read(&mut buf);
                if n == 0 {
                    break;
                }
                c.handle_rx(now, &buf[..n]);
            }
            c.handle_tick(now);
        }
        let measurement = self.ft.latest().copied();
        // A client that gave up starting never delivers: that is a fault, not a silent wait.
        if self.ft.state() == FtClientState::Failed {
            self.supervisor
                .latch(crate::control::supervisor::FaultCause::FtStartupFailed, now);
        }
        // Armed with the first sample of a running client: a client that skips the tare
        // (`tare_at_start = false`) runs before any sample has arrived, and arming then would
        // call the sensor stale before it could have answered.
        if self.ft.state() == FtClientState::Running
            && measurement.is_some()
            && !self.supervisor.is_armed()
        {
            self.supervisor.arm(now);
        }
        let fresh = measurement.is_some_and(|m| m.seq != self.last_seq);
        if let Some(m) = measurement {
            self.last_seq = m.seq;
        }
        let (policy, policy_ran) = match (self.ft.state(), measurement) {
            (FtClientState::Running, Some(m)) => {
                (self.law.update_at(now, &m.wrench_tool, self.dt_s), true)
            }
            _ => (PolicyOutput::default(), false),
        };
        // A stream the FT 300 client declared lost counts as no data at all.
        let ft_lost = matches!(&self.ft, FtSource::Ft300(c) if c.lost());
        let ft_input = measurement.filter(|_| !ft_lost).map(|m| FtInput {
            wrench: m.wrench_tool,
            rx_time: m.rx_time,
            status_error: m.has_status_error(),
        });
        let arm_state = *self.arm.state();
        let verdict = self.supervisor.check(
            now,
            ft_input.as_ref(),
            &ArmInput::from(&arm_state),
            &policy.twist_tool,
        );
        // After a shutdown the policy still runs (its terms are recorded) but only zero
        // goes out.
        let command = if self.stopping {
            Twist::zero()
        } else {
            verdict.twist()
        };
        if self.arm.set_twist(&command).is_err() {
            self.arm.command_zero();
        }
        match &mut self.ft {
            FtSource::NetCanOem(c) => {
                c.request_sample(now);
                while let Some(f) = c.poll_transmit(now) {
                    match bus.transmit(&f) {
                        Ok(()) => self.counters.frames_sent += 1,
                        Err(BusError::QueueFull { .. }) => self.counters.transmit_errors += 1,
                        Err(e) => {
                            self.counters.transmit_errors += 1;
                            return Err(e);
                        }
                    }
                }
            }
            FtSource::Ft300(c) => {
                if let Some(link) = serial {
                    flush_serial(c, link, &mut self.counters);
                }
            }
        }
        while let Some(f) = self.arm.poll_transmit(now) {
            self.transmit(bus, &f)?;
        }
        self.last = ControllerTick {
            now,
            measurement,
            fresh_measurement: fresh,
            policy,
            policy_ran,
            verdict,
            command: self.arm.latest_twist(),
            command_sent: self.arm.counters().twist_pairs_sent != self.pairs_sent_at_last_step,
            arm: arm_state,
            executed_twist: (self.arm.counters().reports_complete != self.reports_at_last_step)
                .then(|| {
                    self.arm
                        .state()
                        .executed_twist(self.arm.config().twist_frame)
                }),
            twist_frame: self.arm.config().twist_frame,
        };
        self.pairs_sent_at_last_step = self.arm.counters().twist_pairs_sent;
        self.reports_at_last_step = self.arm.counters().reports_complete;
        Ok(&self.last)
    }

    /// Commands zero velocity at once and flushes it to the bus: every exit path (end of
    /// run, error, Ctrl-C, timeout) calls this before it stops. From then on every
    /// [`Controller::step`] commands zero too (and reports it in [`ControllerTick::command`]).
    pub fn shutdown<B: CanBus>(&mut self, now: SimTime, bus: &mut B) -> Result<(), BusError> {
        self.stopping = true;
        self.arm.command_zero();
        while let Some(f) = self.arm.poll_transmit(now) {
            self.transmit(bus, &f)?;
        }
        Ok(())
    }

    /// Stops the FT 300's stream: queues the 0xFF jam on `serial` so the sensor is left in
    /// Modbus mode for the next session. Nothing for a NETCANOEM controller. Call it after the
    /// last step and flush the link before closing it.
    pub fn stop_sensor<S: ByteIo>(&mut self, serial: &mut S) {
        if let FtSource::Ft300(c) = &mut self.ft {
            c.begin_stop();
            flush_serial(c, serial, &mut self.counters);
        }
    }

    fn route(&mut self, t: SimTime, frame: &CanFrame) {
        match frame.standard_id() {
            Some(id) if (self.ft_ids.0..=self.ft_ids.1).contains(&id) => match &mut self.ft {
                FtSource::NetCanOem(c) => c.handle_frame(t, frame),
                FtSource::Ft300(_) => self.counters.frames_foreign += 1,
            },
            Some(id) if is_arm_id(id) => self.arm.handle_frame(t, frame),
            _ => self.counters.frames_foreign += 1,
        }
    }

    fn transmit<B: CanBus>(&mut self, bus: &mut B, f: &CanFrame) -> Result<(), BusError> {
        match bus.transmit(f) {
            Ok(()) => {
                self.counters.frames_sent += 1;
                Ok(())
            }
            Err(BusError::QueueFull { .. }) => {
                self.counters.transmit_errors += 1;
                Ok(())
            }
            Err(e) => {
                self.counters.transmit_errors += 1;
                Err(e)
            }
        }
    }

    /// The last tick's results.
    pub fn last(&self) -> &ControllerTick {
        &self.last
    }

    /// Latches a bus failure in the supervisor: every later command is zero.
    pub fn latch_bus_fault(&mut self, now: SimTime) {
        self.supervisor
            .latch(crate::control::supervisor::FaultCause::BusFault, now);
        self.arm.command_zero();
    }

    /// The latched fault, if any.
    pub fn fault(&self) -> Option<Fault> {
        self.supervisor.fault()
    }

    /// Frame counters.
    pub fn counters(&self) -> &ControllerCounters {
        &self.counters
    }

    /// The NETCANOEM F/T client (state, counters, calibration), if that is the sensor.
    pub fn netcanoem(&self) -> Option<&netcanoem::Client> {
        match &self.ft {
            FtSource::NetCanOem(c) => Some(c),
            FtSource::Ft300(_) => None,
        }
    }

    /// The FT 300 client (state, counters, firmware version), if that is the sensor.
    pub fn ft300(&self) -> Option<&ft300::Client> {
        match &self.ft {
            FtSource::Ft300(c) => Some(c),
            FtSource::NetCanOem(_) => None,
        }
    }

    /// The F/T client's state, whichever the sensor.
    pub fn ft_state(&self) -> FtClientState {
        self.ft.state()
    }

    /// F/T data the client refused: bad NETCANOEM frames, or FT 300 frames with a bad CRC.
    pub fn ft_rejected(&self) -> u64 {
        match &self.ft {
            FtSource::NetCanOem(c) => c.counters().bad_frames,
            FtSource::Ft300(c) => c.counters().bad_crc_frames,
        }
    }

    /// The arm client (state, counters).
    pub fn arm(&self) -> &arm::Client {
        &self.arm
    }

    /// The control law.
    pub fn law(&self) -> &dyn ControlLaw {
        self.law.as_ref()
    }
}
