//! The bench side of the arm's CAN protocol: a sans-IO client that turns the controller's
//! twist commands into `ARM_TWIST_LIN` / `ARM_TWIST_ANG` pairs at a fixed rate and the arm's
//! status frames back into one coherent [`ArmState`].
//!
//! # What goes on the wire
//!
//! - **One twist pair per command period** (`0x100` then `0x101`, one fresh alive counter
//!   per pair), carrying the latest command given to [`Client::set_twist`]. Pairs go out on
//!   a grid of multiples of the command period counted from `SimTime::ZERO`, so at the
//!   default 100 Hz they line up with the arm's 10 ms DSP cycle: the Mico consumes exactly one
//!   FIFO point per cycle, so a faster rate fills its FIFO (the arm then lags and keeps moving
//!   after the sender stops) and a slower one makes it fall short of the commanded speed.
//! - **A zero request goes out at once.** When the latest command becomes zero (an explicit
//!   [`Client::command_zero`], a zero twist, or a refused one) while the last pair sent was
//!   not zero, the next [`Client::poll_transmit`] sends `ARM_CONTROL` *stop* (the arm
//!   empties its FIFO and halts at its next DSP cycle) followed by a zero pair, without
//!   waiting for the grid. The grid then resumes at the first grid point at least one period
//!   later, so regular pairs stay at least a period apart. This is the only way two pairs can
//!   leave within one period.
//! - **`ARM_CONTROL` enable** when `enable_at_start` is set and the arm reports `Disabled`
//!   before it has ever reported `Ready` (repeated at most once per status timeout). Once the
//!   arm has been seen `Ready`, the client never enables it on its own again: a later disable
//!   is someone's decision. Other requests are queued with [`Client::request`].
//! - Never a non-finite or unencodable number: [`Client::set_twist`] refuses such a twist
//!   with an error and the client sends zero instead.
//!
//! # What comes back
//!
//! Each arm status report is seven frames (`0x180`-`0x186`) sharing one alive counter. The
//! client assembles them and publishes a new [`ArmState`] only when all seven of one counter
//! value have arrived, so the state is always one coherent snapshot. A report abandoned
//! half-way (a frame of a newer report arrived first) is counted and dropped. Frames that fail
//! their CRC or format checks are counted, never used.
//!
//! Each published state also carries the tool twist the arm executed, `J(q) qdot` of the
//! reported joint angles (0x181, 0x182) and velocities (0x183, 0x184) through the Mico's
//! kinematics ([`Chain::mico`]), in the base and in the tool frame: the velocity the arm really
//! moved at, to compare with the command (one forward-kinematics and Jacobian evaluation per
//! report, no allocation).
//!
//! Call order per tick: [`Client::handle_frame`] for each received frame, then
//! [`Client::set_twist`] (or [`Client::command_zero`]), then
//! [`Client::poll_transmit`] until it returns `None`.

use core::time::Duration;

use firmware_sim::arm::chain::Chain;
use firmware_sim::arm::kinematics::Kinematics;
use firmware_sim::arm::proto;
use firmware_sim::arm::proto::AliveCounter;
use firmware_sim::arm::proto::ControlRequest;
use firmware_sim::arm::proto::TwistFrame;
use firmware_sim::arm::proto::encode_control;
use firmware_sim::arm::proto::encode_twist;
use firmware_sim::arm::proto::is_arm_id;
use firmware_sim::arm::proto::rotation_from_rpy;
use firmware_sim::util::frame::CanFrame;
use firmware_sim::util::ring::FrameQueue;
use firmware_sim::util::spatial::Twist;
use firmware_sim::util::time::SimTime;
use nalgebra::{Isometry3, Translation3, Vector6};
use serde::{Deserialize, Serialize};

use crate::control::supervisor::ArmInput;

/// Largest linear twist component the wire can carry (m/s): 32767 x 0.1 mm/s.
const LINEAR_WIRE_MAX_MPS: f64 = 3.2767;
/// Largest angular twist component the wire can carry (rad/s): 32767 x 1 mrad/s.
const ANGULAR_WIRE_MAX_RADPS: f64 = 32.767;
const TX_CAPACITY: usize = 8;
/// Bit of each status frame kind in the assembly mask, in id order 0x180..=0x186.
const REPORT_ALL: u8 = 0x7F;

/// Configuration of the [`Client`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClientConfig {
    /// Rate of twist pairs (Hz). Default 100, the Mico's DSP rate (one FIFO point per 10 ms
    /// cycle); bounds [100, 1000], and the command period must be a whole number of bench
    /// ticks (checked against the base period by [`ClientConfig::validate`]).
    pub command_rate_hz: f64,
    /// Frame the twists are expressed in, `"tool"` or `"base"`. Default `"tool"`: the policy
    /// commands tool-frame twists and the arm maps them to its base (paper eq. 9).
    pub twist_frame: TwistFrame,
    /// Send `ARM_CONTROL` enable when the arm reports `Disabled` before it was ever seen
    /// `Ready`. Default true.
    pub enable_at_start: bool,
    /// Status timeout (s): with no complete status report for longer than this the arm
    /// counts as lost ([`Client::lost`]); also the retry interval of the start-up enable.
    /// Default 0.05 (five report periods at the arm's 100 Hz); bounds [0.005, 10].
    pub status_timeout_s: f64,
}

impl Default for ClientConfig {
    fn default() -> Self {
        ClientConfig {
            command_rate_hz: 100.0,
            twist_frame: TwistFrame::Tool,
            enable_at_start: true,
            status_timeout_s: 0.05,
        }
    }
}

/// Error of the arm client: a bad configuration or a command it cannot send.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ClientError {
    /// A configuration field is outside its bounds.
    #[error(
        "arm client config: {field} = {value} is out of bounds: {bounds}; fix the [arm_client] table"
    )]
    OutOfBounds {
        /// The field name.
        field: &'static str,
        /// The value given.
        value: f64,
        /// What is allowed.
        bounds: &'static str,
    },
    /// The command period is not a whole number of bench ticks.
    #[error(
        "arm client config: command_rate_hz = {rate_hz} does not divide the bench tick rate ({base_rate_hz} Hz); pick a rate that is the tick rate divided by a whole number"
    )]
    RateNotDivisor {
        /// The configured command rate (Hz).
        rate_hz: f64,
        /// The bench tick rate (Hz), 1 / base period.
        base_rate_hz: f64,
    },
    /// A twist component is NaN or infinite; zero is sent instead.
    #[error(
        "twist component {component} is {value}; the command was replaced by zero (fix the policy output)"
    )]
    NonFiniteTwist {
        /// `vx`, `vy`, `vz`, `wx`, `wy` or `wz`.
        component: &'static str,
        /// The value given.
        value: f64,
    },
    /// A twist component is beyond what the wire can carry; zero is sent instead.
    #[error(
        "twist component {component} = {value} exceeds the wire range +-{limit} ({unit}); the command was replaced by zero"
    )]
    TwistOutOfRange {
        /// `vx`, `vy`, `vz`, `wx`, `wy` or `wz`.
        component: &'static str,
        /// The value given.
        value: f64,
        /// Largest magnitude the wire carries.
        limit: f64,
        /// Unit of `value` and `limit`.
        unit: &'static str,
    },
}

fn bound(
    ok: bool,
    field: &'static str,
    value: f64,
    bounds: &'static str,
) -> Result<(), ClientError> {
    if ok {
        Ok(())
    } else {
        Err(ClientError::OutOfBounds {
            field,
            value,
            bounds,
        })
    }
}

impl ClientConfig {
    /// Checks every field against its bounds, and that the command period is a whole number
    /// of bench ticks of `base_period` (the executor's fixed step, > 0).
    pub fn validate(&self, base_period: Duration) -> Result<(), ClientError> {
        self.command_period(base_period).map(|_| ())
    }

    /// The command period as a whole number of `base_period` ticks, after validation.
    fn command_period(&self, base_period: Duration) -> Result<Duration, ClientError> {
        let base_s = base_period.as_secs_f64();
        bound(
            base_s > 0.0,
            "base_period",
            base_s,
            "> 0 s (the executor's tick)",
        )?;
        let r = self.command_rate_hz;
        bound(
            (100.0..=1000.0).contains(&r),
            "command_rate_hz",
            r,
            "[100, 1000] Hz",
        )?;
        let t = self.status_timeout_s;
        bound(
            (0.005..=10.0).contains(&t),
            "status_timeout_s",
            t,
            "[0.005, 10] s",
        )?;
        let ticks = (1.0 / (r * base_s)).round();
        if ticks < 1.0 || ((ticks * r * base_s) - 1.0).abs() > 1e-9 {
            return Err(ClientError::RateNotDivisor {
                rate_hz: r,
                base_rate_hz: 1.0 / base_s,
            });
        }
        Ok(base_period * ticks as u32)
    }
}

/// The arm as its last complete status report described it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmState {
    /// Operating mode.
    pub mode: proto::Mode,
    /// Fault bits (non-empty only in `Fault` mode).
    pub faults: proto::Faults,
    /// Condition flags (watchdog, near singular, limits, FIFO).
    pub flags: proto::Flags,
    /// The arm's own count of frames it refused for a bad CRC (saturates at 255).
    pub arm_rejected_crc: u8,
    /// The arm's count of frames refused for a repeated or stale alive counter (saturates).
    pub arm_rejected_counter: u8,
    /// The arm's count of frames refused for their format (saturates).
    pub arm_rejected_format: u8,
    /// Joint angles (rad), each in [0, 2 pi) as the wire carries them; 0.01 deg resolution.
    pub q_rad: Vector6<f64>,
    /// Joint velocities (rad/s); 0.01 deg/s resolution.
    pub qdot_radps: Vector6<f64>,
    /// Tool pose in the base frame, from the tool position (0.1 mm resolution) and
    /// roll-pitch-yaw (0.1 mrad) frames.
    pub tool_pose_base: Isometry3<f64>,
    /// The tool twist the arm executed, in the base frame: `J(q) qdot` of the reported joint
    /// angles and velocities through the Mico's kinematics (reference point at the tool
    /// origin), not differentiated from the pose. Zero before the first report.
    pub tool_twist_base: Twist,
    /// The same twist in the tool frame, `blockdiag(R^T, R^T) J(q) qdot` with `R` the tool
    /// rotation of `FK(q)`: the frame tool-frame commands are given in (paper eq. 9 read
    /// backwards).
    pub tool_twist_tool: Twist,
    /// The report's alive counter.
    pub counter: AliveCounter,
    /// When the report's last frame arrived; `SimTime::ZERO` before the first report.
    pub rx_time: SimTime,
    /// True once a full report has arrived; before that every field is a placeholder
    /// (mode `Disabled`, zeros, identity pose).
    pub complete: bool,
}

impl Default for ArmState {
    fn default() -> Self {
        ArmState {
            mode: proto::Mode::Disabled,
            faults: proto::Faults::empty(),
            flags: proto::Flags::empty(),
            arm_rejected_crc: 0,
            arm_rejected_counter: 0,
            arm_rejected_format: 0,
            q_rad: Vector6::zeros(),
            qdot_radps: Vector6::zeros(),
            tool_pose_base: Isometry3::identity(),
            tool_twist_base: Twist::zero(),
            tool_twist_tool: Twist::zero(),
            counter: AliveCounter::default(),
            rx_time: SimTime::ZERO,
            complete: false,
        }
    }
}

impl ArmState {
    /// The executed tool twist in `frame`: [`ArmState::tool_twist_tool`] or
    /// [`ArmState::tool_twist_base`], to compare with a command given in that frame.
    pub fn executed_twist(&self, frame: TwistFrame) -> Twist {
        match frame {
            TwistFrame::Tool => self.tool_twist_tool,
            TwistFrame::Base => self.tool_twist_base,
        }
    }
}

/// The executed tool twist of joint angles `q` and velocities `qdot`: (base frame, tool
/// frame).
fn executed_twists(chain: &Chain, q: &Vector6<f64>, qdot: &Vector6<f64>) -> (Twist, Twist) {
    let (pose, j) = chain.fk_jacobian(q);
    let base = Twist::from_vector(&(j * qdot));
    let r_inv = pose.rotation.inverse();
    let tool = Twist {
        linear_mps: r_inv * base.linear_mps,
        angular_radps: r_inv * base.angular_radps,
    };
    (base, tool)
}

impl From<&ArmState> for ArmInput {
    /// The supervisor's view: `rx_time` is `None` until a full report arrived; a fault is
    /// mode `Fault` or any fault bit.
    fn from(s: &ArmState) -> Self {
        ArmInput {
            rx_time: s.complete.then_some(s.rx_time),
            fault: s.mode == proto::Mode::Fault || !s.faults.is_empty(),
            joint_limit: s.flags.contains(proto::Flags::JOINT_LIMIT),
            q_rad: s.q_rad,
            qdot_radps: s.qdot_radps,
            tool_pose_base: s.tool_pose_base,
        }
    }
}

/// What the client sent and received, since start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct ClientCounters {
    /// Twist pairs sent (regular and immediate).
    pub twist_pairs_sent: u64,
    /// Of those, zero pairs sent at once for a zero request, off the grid.
    pub zero_pairs_immediate: u64,
    /// Grid slots that passed without a pair because `poll_transmit` was not called in time.
    pub slots_skipped: u64,
    /// `ARM_CONTROL` frames sent (all requests).
    pub control_frames_sent: u64,
    /// Of those, start-up enables.
    pub enables_sent: u64,
    /// Control requests dropped because the transmit queue was full.
    pub controls_dropped: u64,
    /// Twists refused by `set_twist` (non-finite or beyond the wire range).
    pub commands_refused: u64,
    /// Status frames that passed every check.
    pub status_frames_accepted: u64,
    /// Complete reports published as a new state.
    pub reports_complete: u64,
    /// Reports abandoned with frames missing (a frame of a newer report came first).
    pub reports_incomplete: u64,
    /// Reports lost between two complete ones, from gaps in the report counter (mod 16).
    pub reports_missed: u64,
    /// Complete reports with the same counter as the previous one: a frozen arm repeating
    /// itself (or a bus replaying it). Not published: the state stays as old as it is, so a
    /// frozen arm goes stale and trips the supervisor's arm timeout.
    pub reports_repeated: u64,
    /// Status frames received twice within one report (the later copy is used).
    pub duplicate_frames: u64,
    /// Frames on arm status ids refused for a bad CRC.
    pub bad_crc: u64,
    /// Frames on arm status ids refused for their format: DLC, remote, unassigned id,
    /// invalid value or reserved bits.
    pub bad_format: u64,
    /// Frames on arm command ids (0x100-0x10F), e.g. our own frames looped back; ignored.
    pub ignored_commands: u64,
    /// Frames not on arm ids (29-bit, or outside 0x100-0x10F and 0x180-0x18F); ignored.
    pub ignored_foreign: u64,
}

/// The bench-side client of the arm protocol. Sans-IO: time is an argument, frames go in
/// through [`Client::handle_frame`] and out through [`Client::poll_transmit`]. Nothing
/// here allocates after construction.
#[derive(Debug)]
pub struct Client {
    cfg: ClientConfig,
    period_ns: u64,
    timeout_ns: u64,
    latest: Twist,
    /// Whether the last pair that went out was zero; `None` before the first pair.
    last_sent_zero: Option<bool>,
    next_due: Option<SimTime>,
    twist_counter: AliveCounter,
    control_counter: AliveCounter,
    tx: FrameQueue<TX_CAPACITY>,
    seen_ready: bool,
    last_enable_at: Option<SimTime>,
    assembly: ArmState,
    assembly_mask: u8,
    state: ArmState,
    counters: ClientCounters,
    /// The Mico's kinematics, for the executed twist of each report.
    chain: Chain,
}

fn is_zero(t: &Twist) -> bool {
    t.linear_mps
        .iter()
        .chain(t.angular_radps.iter())
        .all(|&x| x == 0.0)
}

fn check_twist(t: &Twist) -> Result<(), ClientError> {
    const NAMES: [&str; 6] = ["vx", "vy", "vz", "wx", "wy", "wz"];
    for (i, &value) in t.to_vector().iter().enumerate() {
        let component = NAMES[i];
        if !value.is_finite() {
            return Err(ClientError::NonFiniteTwist { component, value });
        }
        let (limit, unit) = if i < 3 {
            (LINEAR_WIRE_MAX_MPS, "m/s")
        } else {
            (ANGULAR_WIRE_MAX_RADPS, "rad/s")
        };
        if value.abs() > limit {
            return Err(ClientError::TwistOutOfRange {
                component,
                value,
                limit,
                unit,
            });
        }
    }
    Ok(())
}

impl Client {
    /// A client for a bench ticking every `base_period`. Validates `config`.
    pub fn new(config: ClientConfig, base_period: Duration) -> Result<Self, ClientError> {
        let period = config.command_period(base_period)?;
        Ok(Client {
            period_ns: period.as_nanos().min(u128::from(u64::MAX)) as u64,
            timeout_ns: Duration::from_secs_f64(config.status_timeout_s).as_nanos() as u64,
            cfg: config,
            latest: Twist::zero(),
            last_sent_zero: None,
            next_due: None,
            twist_counter: AliveCounter::default(),
            control_counter: AliveCounter::default(),
            tx: FrameQueue::new(),
            seen_ready: false,
            last_enable_at: None,
            assembly: ArmState::default(),
            assembly_mask: 0,
            state: ArmState::default(),
            counters: ClientCounters::default(),
            chain: Chain::mico(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ClientConfig {
        &self.cfg
    }

    /// The command period (a whole number of bench ticks).
    pub fn command_period(&self) -> Duration {
        Duration::from_nanos(self.period_ns)
    }

    /// Sets the twist to send from now on (in the configured frame). A twist with a NaN or
    /// infinite component, or one beyond the wire range (3.2767 m/s per linear, 32.767
    /// rad/s per angular component), is refused: the error says which component, and the
    /// command becomes zero (sent at once if the previous one was not).
    pub fn set_twist(&mut self, twist: &Twist) -> Result<(), ClientError> {
        match check_twist(twist) {
            Ok(()) => {
                self.latest = *twist;
                Ok(())
            }
            Err(e) => {
                self.counters.commands_refused += 1;
                self.latest = Twist::zero();
                Err(e)
            }
        }
    }

    /// Commands zero velocity; sent at once (with a stop request) if the last pair sent was
    /// not zero.
    pub fn command_zero(&mut self) {
        self.latest = Twist::zero();
    }

    /// The command currently being sent.
    pub fn latest_twist(&self) -> Twist {
        self.latest
    }

    /// Queues an `ARM_CONTROL` request for the next [`Client::poll_transmit`]. Returns
    /// false (and counts it) when the transmit queue is full.
    pub fn request(&mut self, request: ControlRequest) -> bool {
        self.queue_control(request)
    }

    fn queue_control(&mut self, request: ControlRequest) -> bool {
        let counter = self.control_counter;
        let Ok(f) = encode_control(request, counter) else {
            return false;
        };
        if self.tx.push(f) {
            self.control_counter = counter.next();
            self.counters.control_frames_sent += 1;
            true
        } else {
            self.counters.controls_dropped += 1;
            false
        }
    }

    fn queue_pair(&mut self) {
        let counter = self.twist_counter;
        let frame = self.cfg.twist_frame;
        // `set_twist` only stores encodable twists, so the fallback never triggers; it keeps
        // the "zero, never garbage" rule local.
        let pair = encode_twist(&self.latest, frame, counter)
            .or_else(|_: proto::Error| encode_twist(&Twist::zero(), frame, counter));
        if let Ok([lin, ang]) = pair {
            if self.tx.free() >= 2 {
                self.tx.push(lin);
                self.tx.push(ang);
                self.twist_counter = counter.next();
                self.counters.twist_pairs_sent += 1;
                self.last_sent_zero = Some(is_zero(&self.latest));
            }
        }
    }

    /// The first grid point (multiple of the command period) at or after `t`.
    fn grid_ceil(&self, t_ns: u64) -> SimTime {
        SimTime::from_nanos(t_ns.div_ceil(self.period_ns).saturating_mul(self.period_ns))
    }

    /// The next frame to send at `now`, if any; call until it returns `None` every tick.
    pub fn poll_transmit(&mut self, now: SimTime) -> Option<CanFrame> {
        if let Some(f) = self.tx.pop() {
            return Some(f);
        }
        let now_ns = now.as_nanos();
        let next_due = match self.next_due {
            Some(t) => t,
            None => {
                let t = self.grid_ceil(now_ns);
                self.next_due = Some(t);
                t
            }
        };
        let urgent = is_zero(&self.latest) && self.last_sent_zero == Some(false);
        if urgent {
            self.queue_control(ControlRequest::Stop);
            self.queue_pair();
            self.counters.zero_pairs_immediate += 1;
            self.next_due = Some(self.grid_ceil(now_ns.saturating_add(self.period_ns)));
        } else if now >= next_due {
            let late = (now_ns - next_due.as_nanos()) / self.period_ns;
            self.counters.slots_skipped += late;
            self.queue_pair();
            self.next_due = Some(self.grid_ceil(now_ns.saturating_add(1)));
        }
        self.tx.pop()
    }

    /// Takes in one received frame. Status frames are assembled into [`ArmState`]; bad frames
    /// on arm ids are counted; everything else is counted as ignored.
    pub fn handle_frame(&mut self, now: SimTime, frame: &CanFrame) {
        let Some(id) = frame.standard_id().filter(|&id| is_arm_id(id)) else {
            self.counters.ignored_foreign += 1;
            return;
        };
        if id < firmware_sim::arm::proto::STATUS_ID_FIRST {
            self.counters.ignored_commands += 1;
            return;
        }
        let f = match proto::Frame::decode(frame) {
            Ok(f) => f,
            Err(proto::Error::BadCrc { .. }) => {
                self.counters.bad_crc += 1;
                return;
            }
            Err(_) => {
                self.counters.bad_format += 1;
                return;
            }
        };
        let bit = 1u8 << (id - firmware_sim::arm::proto::STATUS_ID_FIRST);
        if self.assembly_mask != 0 && f.counter != self.assembly.counter {
            self.counters.reports_incomplete += 1;
            self.assembly_mask = 0;
        }
        if self.assembly_mask & bit != 0 {
            self.counters.duplicate_frames += 1;
        }
        self.counters.status_frames_accepted += 1;
        self.assembly.counter = f.counter;
        self.assembly_mask |= bit;
        let a = &mut self.assembly;
        match f.message {
            proto::Message::Status(s) => {
                a.mode = s.mode;
                a.faults = s.faults;
                a.flags = s.flags;
                a.arm_rejected_crc = s.rejected_crc;
                a.arm_rejected_counter = s.rejected_counter;
                a.arm_rejected_format = s.rejected_format;
            }
            proto::Message::JointPositions {
                group,
                position_rad,
            } => {
                a.q_rad
                    .fixed_rows_mut::<3>(group.first_index())
                    .copy_from(&position_rad);
            }
            proto::Message::JointVelocities {
                group,
                velocity_radps,
            } => {
                a.qdot_radps
                    .fixed_rows_mut::<3>(group.first_index())
                    .copy_from(&velocity_radps);
            }
            proto::Message::ToolPosition { position_m } => {
                a.tool_pose_base.translation = Translation3::from(position_m);
            }
            proto::Message::ToolOrientation { rpy_rad } => {
                a.tool_pose_base.rotation = rotation_from_rpy(&rpy_rad);
            }
            // Command kinds never decode from a status id.
            proto::Message::TwistLinear { .. }
            | proto::Message::TwistAngular { .. }
            | proto::Message::Control(_) => {}
        }
        if self.assembly_mask == REPORT_ALL {
            self.publish(now);
        }
    }

    fn publish(&mut self, now: SimTime) {
        self.assembly_mask = 0;
        if self.state.complete {
            let gap = self.assembly.counter.delta_since(self.state.counter);
            if gap == 0 {
                self.counters.reports_repeated += 1;
                return;
            }
            self.counters.reports_missed += u64::from(gap.saturating_sub(1));
        }
        let (tool_twist_base, tool_twist_tool) =
            executed_twists(&self.chain, &self.assembly.q_rad, &self.assembly.qdot_radps);
        self.state = ArmState {
            rx_time: now,
            complete: true,
            tool_twist_base,
            tool_twist_tool,
            ..self.assembly
        };
        self.counters.reports_complete += 1;
        match self.state.mode {
            proto::Mode::Ready => self.seen_ready = true,
            proto::Mode::Disabled if self.cfg.enable_at_start && !self.seen_ready => {
                let retry = self
                    .last_enable_at
                    .is_none_or(|t| now.as_nanos().saturating_sub(t.as_nanos()) >= self.timeout_ns);
                if retry && self.queue_control(ControlRequest::Enable) {
                    self.counters.enables_sent += 1;
                    self.last_enable_at = Some(now);
                }
            }
            _ => {}
        }
    }

    /// The last complete status report (see [`ArmState::complete`]).
    pub fn state(&self) -> &ArmState {
        &self.state
    }

    /// What the client sent and received.
    pub fn counters(&self) -> &ClientCounters {
        &self.counters
    }

    /// True when no complete status report has arrived within the status timeout before
    /// `now`, or none at all yet.
    pub fn lost(&self, now: SimTime) -> bool {
        !self.state.complete
            || now.as_nanos().saturating_sub(self.state.rx_time.as_nanos()) > self.timeout_ns
    }
}
