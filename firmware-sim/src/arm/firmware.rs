//! The arm firmware: a Kinova Mico in Cartesian velocity mode, behind the bench's CAN protocol.
//!
//! What the real arm does, and so what this emulation does:
//!
//! - Its DSP runs a **10 ms cycle**. Each velocity command is one point in a **2000-point
//!   FIFO**; every cycle consumes exactly one point, and when the FIFO is empty the arm is
//!   commanded to zero velocity, so motion stops when the commands stop. Sending faster than
//!   one point per cycle fills the FIFO and the arm keeps moving after the sender stops;
//!   sending slower makes the arm fall short of the requested speed.
//! - A twist in the tool frame is mapped to the base frame with the current tool rotation,
//!   `twist_base = blockdiag(R_e, R_e) twist_tool` (paper eq. 9), clamped to the Cartesian
//!   speed limits (Kinova: up to 0.2 m/s translation and about 1 rad/s orientation), and
//!   inverted through the Jacobian by damped least squares, so near a singularity joint speeds
//!   stay bounded.
//! - Joint speeds are limited (Kinova's factory setting is 10 deg/s for joints 1-3 and 20 deg/s
//!   for joints 4-6, configurable up to 36 and 48 deg/s). When a joint would exceed its limit
//!   the whole joint velocity vector is scaled down uniformly, which keeps the direction of the
//!   tool motion.
//! - Joints 2 and 3 have position limits; a joint velocity that would drive one past its limit
//!   is zeroed, and the joint stops hard at the limit.
//! - The joint velocity follows its target as a first-order lag (time constant about 50 ms,
//!   the step response of the paper's Fig. 2); the joint plant ([`crate::arm::plant`])
//!   integrates it exactly: over a step `dt`,
//!   `qdot <- target + (qdot - target) e^(-dt/tau)` and `q` gains the exact integral of that.
//!   A remaining difference below 1e-100 rad/s is set to zero: left alone it would decay
//!   into subnormal numbers after some 15 s at rest, which make every tick of the plant
//!   about ten times slower on x86, and then stick at the smallest one.
//!
//! Added for the bench (the real arm has none of these):
//!
//! - A command **watchdog**: when no complete twist arrives within `watchdog_timeout_s` while
//!   commands were flowing, the FIFO is emptied, the arm halts and the `WATCHDOG` flag latches
//!   until the next complete twist. Set a long timeout to see the pure FIFO behaviour.
//! - End-to-end protection of every frame (CRC and alive counter, see the protocol module).
//!   The alive counter of each command id must advance by 1 to [`MAX_COUNTER_STEP`]
//!   (mod 16) from the last accepted frame on that id: a step of 0 is a *repeated* frame, a
//!   larger step a *stale* (out-of-order) one; both are refused. A counter history older than
//!   the watchdog timeout has expired, so a restarted sender is accepted with any counter.
//!
//! # Frame accounting
//!
//! Every frame given to [`Device::handle_frame`] lands in exactly one counter of
//! [`Counters`]: `ignored_foreign` (29-bit ids and 11-bit ids outside 0x100-0x10F and
//! 0x180-0x18F: not for the arm), one of the `rejected_*` counters, or `frames_accepted`.
//! Unassigned ids inside the arm ranges and status frames (which only the arm may send) count
//! as `rejected_unknown_id`.
//!
//! # Modes
//!
//! The arm starts `Ready` (or `Disabled` with `start_enabled = false`). `ARM_CONTROL` moves it:
//! enable (Disabled -> Ready), disable (Ready -> Disabled; halts, empties the FIFO), stop
//! (empties the FIFO, halts, mode unchanged), clear fault (Fault -> Ready). A non-finite
//! kinematics result or joint state puts it in `Fault` (halted, FIFO emptied). Requests that the
//! mode cannot honour (enable or disable while faulted) are accepted frames counted in
//! `control_refused`. Control requests take effect on arrival; the joint targets change on
//! the next DSP cycle.
//!
//! # Timing
//!
//! DSP cycles run at `k * dsp_period_s` and status reports at `k / status_rate_hz` (k = 0, 1,
//! ...) on the bench timeline. A twist is executable from the first DSP cycle at or after its
//! arrival, whatever step the bench ticks at. At each report the arm queues, in this order,
//! `ARM_STATUS`, joint positions (0x181, 0x182), joint velocities (0x183, 0x184), tool position
//! (0x185) and tool orientation (0x186), all with one shared alive counter.

use core::time::Duration;

use nalgebra::{Isometry3, Matrix6, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use crate::arm::kinematics;
use crate::arm::plant::{JointPlant, Step};
use crate::arm::proto;
use crate::util::ring::Ring;
use crate::{CanFrame, Device, SimTime, Twist};

/// Largest accepted alive-counter step between two accepted frames on one id.
pub const MAX_COUNTER_STEP: u8 = 7;

/// The Kinova maximum joint speeds (rad/s): 36 deg/s for the big actuators (joints 1-3), 48
/// deg/s for the small ones (joints 4-6). Configured limits may not exceed these.
pub const JOINT_SPEED_MAX_RADPS: [f64; 6] = [
    36.0 * DEG,
    36.0 * DEG,
    36.0 * DEG,
    48.0 * DEG,
    48.0 * DEG,
    48.0 * DEG,
];

/// Capacity of the transmit queue (frames). A report is 7 frames.
pub const TX_CAPACITY: usize = 32;

const DEG: f64 = core::f64::consts::PI / 180.0;
const LINEAR_SPEED_MAX_MPS: f64 = 0.2;
const ANGULAR_SPEED_MAX_RADPS: f64 = 1.07;
const FIFO_DEPTH_MAX: usize = 2000;
// Largest values the status frames can carry.
const STATUS_JOINT_SPEED_MAX_RADPS: f64 = 327.67 * DEG;
const STATUS_POSITION_MAX_M: f64 = 3.2767;

/// Configuration of the emulated arm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Initial joint angles (rad), URDF convention (= Kinova API angle in radians). Default
    /// `[270, 180, 90, 180, 180, 0]` deg converted to rad, a bent posture inside the joint 2/3
    /// limits; scenarios normally set their own. Each must be finite, `q0_rad[1]` within
    /// `joint2_limits_rad` and `q0_rad[2]` within `joint3_limits_rad`.
    pub q0_rad: [f64; 6],
    /// Start in `Ready` (true) or `Disabled` (false, the host must send `ARM_CONTROL` enable).
    /// Default true.
    pub start_enabled: bool,
    /// DSP cycle (s): one FIFO point is consumed per cycle. Default 0.010; bounds
    /// [0.001, 0.1].
    pub dsp_period_s: f64,
    /// Time constant (s) of the first-order response of each joint velocity to its target.
    /// Default 0.05; bounds [0.001, 2].
    pub velocity_time_constant_s: f64,
    /// Joint speed limits (rad/s). Default 10 deg/s (joints 1-3) and 20 deg/s (joints 4-6),
    /// Kinova's factory setting; bounds (0, 36 deg/s] for joints 1-3 and (0, 48 deg/s] for
    /// joints 4-6.
    pub joint_speed_limits_radps: [f64; 6],
    /// Joint 2 position limits `[lower, upper]` (rad). Default `[50, 310]` deg in rad (Mico
    /// URDF). Finite, lower < upper.
    pub joint2_limits_rad: [f64; 2],
    /// Joint 3 position limits `[lower, upper]` (rad). Default `[35, 325]` deg in rad (Mico
    /// URDF). Finite, lower < upper.
    pub joint3_limits_rad: [f64; 2],
    /// Largest commanded tool linear speed (m/s); faster commands are scaled down. Default
    /// 0.2; bounds (0, 0.2] (Kinova's maximum).
    pub linear_speed_limit_mps: f64,
    /// Largest commanded tool angular speed (rad/s). Default 1.0; bounds (0, 1.07]
    /// (Kinova's maximum).
    pub angular_speed_limit_radps: f64,
    /// Command FIFO depth (twists). Default 2000, as the real arm; bounds [1, 2000].
    pub fifo_depth: usize,
    /// Command watchdog (s): with no complete twist for longer than this, the arm halts and
    /// latches the `WATCHDOG` flag; also the age after which an alive-counter history expires.
    /// Default 0.1; bounds [`dsp_period_s`, 3600].
    pub watchdog_timeout_s: f64,
    /// Status report rate (Hz). Default 100; bounds [1, 1000].
    pub status_rate_hz: f64,
    /// Smallest singular value of the Jacobian below which the inverse is damped (same unit
    /// as the singular values, m/rad for the linear rows). Default 0.04; bounds [0, 1].
    pub singular_sigma_threshold: f64,
    /// Damping reached at an exact singularity. Default 0.04; bounds [0, 1].
    pub max_damping: f64,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            q0_rad: [
                270.0 * DEG,
                180.0 * DEG,
                90.0 * DEG,
                180.0 * DEG,
                180.0 * DEG,
                0.0,
            ],
            start_enabled: true,
            dsp_period_s: 0.010,
            velocity_time_constant_s: 0.05,
            joint_speed_limits_radps: [
                10.0 * DEG,
                10.0 * DEG,
                10.0 * DEG,
                20.0 * DEG,
                20.0 * DEG,
                20.0 * DEG,
            ],
            joint2_limits_rad: [50.0 * DEG, 310.0 * DEG],
            joint3_limits_rad: [35.0 * DEG, 325.0 * DEG],
            linear_speed_limit_mps: 0.2,
            angular_speed_limit_radps: 1.0,
            fifo_depth: FIFO_DEPTH_MAX,
            watchdog_timeout_s: 0.1,
            status_rate_hz: 100.0,
            singular_sigma_threshold: 0.04,
            max_damping: 0.04,
        }
    }
}

/// An invalid [`Config`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// A field is outside its bounds.
    #[error(
        "arm config: {field} = {value} is out of bounds: {bounds}; fix the scenario's [arm] table"
    )]
    OutOfBounds {
        /// Field name, with index for arrays (`joint_speed_limits_radps[3]`).
        field: String,
        /// The value given.
        value: f64,
        /// What is allowed.
        bounds: &'static str,
    },
}

fn check(
    ok: bool,
    field: impl Into<String>,
    value: f64,
    bounds: &'static str,
) -> Result<(), ConfigError> {
    if ok {
        Ok(())
    } else {
        Err(ConfigError::OutOfBounds {
            field: field.into(),
            value,
            bounds,
        })
    }
}

fn within(v: f64, lo: f64, hi: f64) -> bool {
    v >= lo && v <= hi
}

impl Config {
    /// Checks every field against its documented bounds.
    pub fn validate(&self) -> Result<(), ConfigError> {
        for (i, &q) in self.q0_rad.iter().enumerate() {
            check(q.is_finite(), format!("q0_rad[{i}]"), q, "finite")?;
        }
        check(
            within(self.dsp_period_s, 0.001, 0.1),
            "dsp_period_s",
            self.dsp_period_s,
            "[0.001, 0.1] s",
        )?;
        check(
            within(self.velocity_time_constant_s, 0.001, 2.0),
            "velocity_time_constant_s",
            self.velocity_time_constant_s,
            "[0.001, 2] s",
        )?;
        for (i, (&v, &max)) in self
            .joint_speed_limits_radps
            .iter()
            .zip(JOINT_SPEED_MAX_RADPS.iter())
            .enumerate()
        {
            check(
                v > 0.0 && v <= max,
                format!("joint_speed_limits_radps[{i}]"),
                v,
                "(0, 36 deg/s = 0.6283 rad/s] for joints 1-3, (0, 48 deg/s = 0.8378 rad/s] for joints 4-6",
            )?;
        }
        for (name, lim, qi) in [
            ("joint2_limits_rad", self.joint2_limits_rad, 1),
            ("joint3_limits_rad", self.joint3_limits_rad, 2),
        ] {
            check(
                lim[0].is_finite(),
                format!("{name}[0]"),
                lim[0],
                "finite and below the upper limit",
            )?;
            check(
                lim[1].is_finite() && lim[1] > lim[0],
                format!("{name}[1]"),
                lim[1],
                "finite and above the lower limit",
            )?;
            check(
                within(self.q0_rad[qi], lim[0], lim[1]),
                format!("q0_rad[{qi}]"),
                self.q0_rad[qi],
                "within the joint's position limits",
            )?;
        }
        check(
            self.linear_speed_limit_mps > 0.0
                && self.linear_speed_limit_mps <= LINEAR_SPEED_MAX_MPS,
            "linear_speed_limit_mps",
            self.linear_speed_limit_mps,
            "(0, 0.2] m/s",
        )?;
        check(
            self.angular_speed_limit_radps > 0.0
                && self.angular_speed_limit_radps <= ANGULAR_SPEED_MAX_RADPS,
            "angular_speed_limit_radps",
            self.angular_speed_limit_radps,
            "(0, 1.07] rad/s",
        )?;
        check(
            (1..=FIFO_DEPTH_MAX).contains(&self.fifo_depth),
            "fifo_depth",
            self.fifo_depth as f64,
            "[1, 2000] twists",
        )?;
        check(
            within(self.watchdog_timeout_s, self.dsp_period_s, 3600.0),
            "watchdog_timeout_s",
            self.watchdog_timeout_s,
            "[dsp_period_s, 3600] s",
        )?;
        check(
            within(self.status_rate_hz, 1.0, 1000.0),
            "status_rate_hz",
            self.status_rate_hz,
            "[1, 1000] Hz",
        )?;
        check(
            within(self.singular_sigma_threshold, 0.0, 1.0),
            "singular_sigma_threshold",
            self.singular_sigma_threshold,
            "[0, 1]",
        )?;
        check(
            within(self.max_damping, 0.0, 1.0),
            "max_damping",
            self.max_damping,
            "[0, 1]",
        )?;
        Ok(())
    }
}

/// What the arm did with every frame and command, since start. Host-readable ground truth;
/// `ARM_STATUS` carries saturating 8-bit sums of the `rejected_*` counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Counters {
    /// Frames that passed every check (commands of the arm).
    pub frames_accepted: u64,
    /// Frames refused: CRC mismatch.
    pub rejected_bad_crc: u64,
    /// Frames refused: alive counter equal to the last accepted one on that id.
    pub rejected_repeated_counter: u64,
    /// Frames refused: alive counter more than [`MAX_COUNTER_STEP`] ahead (out of order).
    pub rejected_stale_counter: u64,
    /// Frames refused: DLC other than 8.
    pub rejected_wrong_dlc: u64,
    /// Frames refused: remote (RTR) frame on an arm id.
    pub rejected_remote: u64,
    /// Frames refused: invalid value, invalid enum code or reserved bit set.
    pub rejected_invalid_value: u64,
    /// Frames refused: id inside the arm ranges that is not an arm command.
    pub rejected_unknown_id: u64,
    /// Frames not for the arm (29-bit ids, 11-bit ids outside the arm ranges); not errors.
    pub ignored_foreign: u64,
    /// Complete twists put into the FIFO.
    pub twists_queued: u64,
    /// Complete twists dropped: FIFO full.
    pub twists_dropped_fifo_full: u64,
    /// Complete twists dropped: arm not `Ready`.
    pub twists_dropped_not_ready: u64,
    /// Twist halves overwritten before their partner (same counter) arrived.
    pub unpaired_halves: u64,
    /// Accepted `ARM_CONTROL` requests the current mode could not honour.
    pub control_refused: u64,
    /// DSP cycles run.
    pub dsp_cycles: u64,
    /// DSP cycles in `Ready` that found the FIFO empty.
    pub fifo_empty_cycles: u64,
    /// Watchdog trips.
    pub watchdog_trips: u64,
    /// Entries into `Fault`.
    pub faults: u64,
    /// Status reports queued.
    pub status_reports: u64,
    /// Status frames not sent because a value could not be encoded (non-finite state).
    pub status_frames_skipped: u64,
    /// Frames dropped because the transmit queue was full (the host did not poll).
    pub tx_overflow: u64,
    /// `handle_tick` calls with a time earlier than the last one (ignored).
    pub time_regressions: u64,
}

impl Counters {
    /// Sum of every `rejected_*` counter.
    pub fn rejected_total(&self) -> u64 {
        self.rejected_bad_crc
            + self.rejected_repeated_counter
            + self.rejected_stale_counter
            + self.rejected_wrong_dlc
            + self.rejected_remote
            + self.rejected_invalid_value
            + self.rejected_unknown_id
    }

    /// Every frame handed to the arm: accepted + rejected + ignored.
    pub fn frames_total(&self) -> u64 {
        self.frames_accepted + self.rejected_total() + self.ignored_foreign
    }
}

/// What the last DSP cycle computed (for recording and tests).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DspCycle {
    /// When it ran.
    pub at: SimTime,
    /// True when it executed a twist from the FIFO (false: FIFO empty or arm not `Ready`).
    pub executed: bool,
    /// The twist executed, in the base frame, after Cartesian clamping.
    pub twist_base: Twist,
    /// Joint velocity targets it set (rad/s).
    pub qdot_target_radps: Vector6<f64>,
    /// Smallest singular value of the Jacobian.
    pub sigma_min: f64,
    /// Damping applied by the inverse.
    pub damping: f64,
    /// Uniform joint-speed scale factor applied (1 when unclamped).
    pub speed_scale: f64,
}

#[derive(Debug, Clone, Copy, Default)]
struct QueuedTwist {
    at: SimTime,
    twist: Vector6<f64>,
    frame: proto::TwistFrame,
}

/// The command FIFO: sized for the deepest FIFO the config allows, limited to the configured
/// depth, boxed so that the arm itself stays small (allocated once, at construction).
type Fifo = Box<Ring<QueuedTwist, FIFO_DEPTH_MAX>>;

/// The oldest twist in `fifo` that had arrived by `now`.
fn pop_due(fifo: &mut Fifo, now: SimTime) -> Option<QueuedTwist> {
    match fifo.peek() {
        Some(t) if t.at <= now => fifo.pop(),
        _ => None,
    }
}

// Index of each command id in the alive-counter history.
const SLOT_LIN: usize = 0;
const SLOT_ANG: usize = 1;
const SLOT_CONTROL: usize = 2;

// Flags that describe the last DSP cycle (replaced every cycle).
const CYCLE_FLAGS: proto::Flags = proto::Flags::from_bits_truncate(
    proto::Flags::NEAR_SINGULAR.bits()
        | proto::Flags::JOINT_LIMIT.bits()
        | proto::Flags::JOINT_SPEED_CLAMPED.bits()
        | proto::Flags::CARTESIAN_SPEED_CLAMPED.bits()
        | proto::Flags::FIFO_EMPTY.bits(),
);

fn secs_to_ns(s: f64) -> u64 {
    Duration::from_secs_f64(s)
        .as_nanos()
        .min(u128::from(u64::MAX)) as u64
}

fn sat_u8(v: u64) -> u8 {
    v.min(255) as u8
}

/// The emulated arm: the velocity-mode firmware (frames, counters, watchdog, FIFO, modes,
/// status reports) driving its joint-level plant ([`JointPlant`]), which it owns.
///
/// Implements [`Device`]. After construction nothing allocates: the FIFO is allocated once
/// (sized for the deepest FIFO, limited to the configured depth), the transmit queue is a
/// fixed array.
#[derive(Debug)]
pub struct Firmware<K: kinematics::Kinematics> {
    cfg: Config,
    plant: JointPlant<K>,
    dsp_period_ns: u64,
    status_period_ns: u64,
    watchdog_ns: u64,
    next_dsp: SimTime,
    next_status: SimTime,
    mode: proto::Mode,
    faults: proto::Faults,
    flags: proto::Flags,
    fifo: Fifo,
    pending_lin: Option<(proto::AliveCounter, Vector3<f64>, proto::TwistFrame)>,
    pending_ang: Option<(proto::AliveCounter, Vector3<f64>)>,
    counter_history: [Option<(proto::AliveCounter, SimTime)>; 3],
    last_twist_at: Option<SimTime>,
    overflow_since_report: bool,
    /// An injected FIFO overflow: every complete twist is dropped as if the FIFO were full.
    refuse_twists: bool,
    status_counter: proto::AliveCounter,
    tx: Ring<CanFrame, TX_CAPACITY>,
    counters: Counters,
    last_cycle: DspCycle,
}

impl<K: kinematics::Kinematics> Firmware<K> {
    /// An arm at rest at `config.q0_rad`, at time zero.
    pub fn new(config: Config, kinematics: K) -> Result<Self, ConfigError> {
        config.validate()?;
        Ok(Firmware {
            plant: JointPlant::new(
                kinematics,
                &config.q0_rad,
                config.velocity_time_constant_s,
                config.joint2_limits_rad,
                config.joint3_limits_rad,
            ),
            dsp_period_ns: secs_to_ns(config.dsp_period_s).max(1),
            status_period_ns: secs_to_ns(1.0 / config.status_rate_hz).max(1),
            watchdog_ns: secs_to_ns(config.watchdog_timeout_s),
            next_dsp: SimTime::ZERO,
            next_status: SimTime::ZERO,
            mode: if config.start_enabled {
                proto::Mode::Ready
            } else {
                proto::Mode::Disabled
            },
            faults: proto::Faults::empty(),
            flags: proto::Flags::empty(),
            fifo: Box::new(Ring::with_limit(config.fifo_depth)),
            pending_lin: None,
            pending_ang: None,
            counter_history: [None; 3],
            last_twist_at: None,
            overflow_since_report: false,
            refuse_twists: false,
            status_counter: proto::AliveCounter::default(),
            tx: Ring::new(),
            counters: Counters::default(),
            last_cycle: DspCycle {
                speed_scale: 1.0,
                ..DspCycle::default()
            },
            cfg: config,
        })
    }

    /// The configuration in use.
    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// The joint-level plant: angles, velocities, targets and the tool state.
    pub fn plant(&self) -> &JointPlant<K> {
        &self.plant
    }

    /// The kinematic model.
    pub fn kinematics(&self) -> &K {
        self.plant.kinematics()
    }

    /// Joint angles (rad), unwrapped (continuous joints may leave [0, 2π)).
    pub fn q_rad(&self) -> Vector6<f64> {
        self.plant.q_rad()
    }

    /// Joint velocities (rad/s).
    pub fn qdot_radps(&self) -> Vector6<f64> {
        self.plant.qdot_radps()
    }

    /// Joint velocity targets set by the last DSP cycle (rad/s).
    pub fn qdot_target_radps(&self) -> Vector6<f64> {
        self.plant.qdot_target_radps()
    }

    /// Tool pose in the base frame (at most one forward-kinematics evaluation).
    pub fn tool_pose_base(&self) -> Isometry3<f64> {
        self.plant.tool_pose_base()
    }

    /// Tool twist in the base frame, `J(q) qdot` (one Jacobian evaluation).
    pub fn tool_twist_base(&self) -> Twist {
        self.tool_state().1
    }

    /// Tool pose and twist in the base frame from one forward-kinematics evaluation (none
    /// after [`Device::handle_tick`], which leaves the pose and Jacobian at the new joint
    /// angles computed).
    pub fn tool_state(&self) -> (Isometry3<f64>, Twist) {
        self.plant.tool_state()
    }

    /// Operating mode.
    pub fn mode(&self) -> proto::Mode {
        self.mode
    }

    /// Fault bits.
    pub fn faults(&self) -> proto::Faults {
        self.faults
    }

    /// Condition flags as the next `ARM_STATUS` will report them.
    pub fn flags(&self) -> proto::Flags {
        let mut f = self.flags;
        f.set(proto::Flags::FIFO_OVERFLOW, self.overflow_since_report);
        f
    }

    /// Frame and command counters.
    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// Twists waiting in the FIFO.
    pub fn fifo_len(&self) -> usize {
        self.fifo.len()
    }

    /// What the last DSP cycle computed.
    pub fn last_cycle(&self) -> &DspCycle {
        &self.last_cycle
    }

    /// The time the plant has been integrated to.
    pub fn plant_time(&self) -> SimTime {
        self.plant.time()
    }

    fn count_rejection(&mut self, e: &proto::Error) {
        let c = &mut self.counters;
        match e {
            proto::Error::UnknownId { .. } => c.rejected_unknown_id += 1,
            proto::Error::RemoteFrame { .. } => c.rejected_remote += 1,
            proto::Error::WrongDlc { .. } => c.rejected_wrong_dlc += 1,
            proto::Error::BadCrc { .. } => c.rejected_bad_crc += 1,
            proto::Error::InvalidValue { .. }
            | proto::Error::ReservedBits { .. }
            | proto::Error::Unencodable { .. } => c.rejected_invalid_value += 1,
        }
    }

    /// Alive-counter check for one command id; records the counter when it passes.
    fn accept_counter(&mut self, slot: usize, counter: proto::AliveCounter, now: SimTime) -> bool {
        if let Some((last, at)) = self.counter_history[slot] {
            let fresh = now.as_nanos().saturating_sub(at.as_nanos()) <= self.watchdog_ns;
            if fresh {
                match counter.delta_since(last) {
                    0 => {
                        self.counters.rejected_repeated_counter += 1;
                        return false;
                    }
                    d if d > MAX_COUNTER_STEP => {
                        self.counters.rejected_stale_counter += 1;
                        return false;
                    }
                    _ => {}
                }
            }
        }
        self.counter_history[slot] = Some((counter, now));
        true
    }

    fn halt_and_flush(&mut self) {
        self.fifo.clear();
        self.pending_lin = None;
        self.pending_ang = None;
        self.last_twist_at = None;
    }

    /// Injects a fault the arm itself reports (a joint drive fault, the emergency stop): the
    /// arm enters mode `Fault` with these bits and halts, as on any other fault.
    pub fn inject_fault(&mut self, fault: proto::Faults) {
        self.enter_fault(fault);
    }

    /// While `true`, every complete twist is dropped as if the FIFO were full (an injected
    /// FIFO overflow: counted in [`Counters::twists_dropped_fifo_full`], flagged
    /// [`proto::Flags::FIFO_OVERFLOW`]).
    pub fn set_refuse_twists(&mut self, refuse: bool) {
        self.refuse_twists = refuse;
    }

    /// The joint plant, to inject a slow velocity response or a joint held on its stop.
    pub fn plant_mut(&mut self) -> &mut JointPlant<K> {
        &mut self.plant
    }

    fn enter_fault(&mut self, fault: proto::Faults) {
        if self.mode != proto::Mode::Fault {
            self.counters.faults += 1;
        }
        self.mode = proto::Mode::Fault;
        self.faults = self.faults | fault;
        self.plant.set_qdot_target_radps(Vector6::zeros());
        self.halt_and_flush();
    }

    fn complete_twist(
        &mut self,
        now: SimTime,
        lin: Vector3<f64>,
        ang: Vector3<f64>,
        frame: proto::TwistFrame,
    ) {
        if self.mode != proto::Mode::Ready {
            self.counters.twists_dropped_not_ready += 1;
            return;
        }
        self.last_twist_at = Some(now);
        self.flags.set(proto::Flags::WATCHDOG, false);
        let twist = Vector6::new(lin.x, lin.y, lin.z, ang.x, ang.y, ang.z);
        if !self.refuse_twists
            && self.fifo.push(QueuedTwist {
                at: now,
                twist,
                frame,
            })
        {
            self.counters.twists_queued += 1;
        } else {
            self.counters.twists_dropped_fifo_full += 1;
            self.overflow_since_report = true;
        }
    }

    fn control(&mut self, req: proto::ControlRequest) {
        match (req, self.mode) {
            (proto::ControlRequest::Enable, proto::Mode::Disabled) => {
                self.mode = proto::Mode::Ready
            }
            (proto::ControlRequest::Enable, proto::Mode::Ready) => {}
            (proto::ControlRequest::Disable, proto::Mode::Ready | proto::Mode::Disabled) => {
                self.mode = proto::Mode::Disabled;
                self.halt_and_flush();
            }
            (proto::ControlRequest::ClearFault, proto::Mode::Fault) => {
                self.mode = proto::Mode::Ready;
                self.faults = proto::Faults::empty();
            }
            (proto::ControlRequest::ClearFault, _) => {}
            (proto::ControlRequest::Stop, _) => self.halt_and_flush(),
            (
                proto::ControlRequest::Enable | proto::ControlRequest::Disable,
                proto::Mode::Fault,
            ) => {
                self.counters.control_refused += 1;
            }
        }
    }

    /// Advances the plant to `t` with the current targets; a non-finite joint state faults.
    fn integrate_to(&mut self, t: SimTime) {
        if self.plant.integrate_to(t) == Step::NonFinite {
            self.enter_fault(proto::Faults::STATE);
        }
    }

    fn dsp_cycle(&mut self, t: SimTime) {
        self.counters.dsp_cycles += 1;
        let mut cycle = proto::Flags::empty();
        if let Some(at) = self.last_twist_at {
            if t.as_nanos().saturating_sub(at.as_nanos()) > self.watchdog_ns {
                self.counters.watchdog_trips += 1;
                self.flags.set(proto::Flags::WATCHDOG, true);
                self.halt_and_flush();
            }
        }
        cycle.set(proto::Flags::JOINT_LIMIT, self.plant.take_limit_stop_hit());
        let mut report = DspCycle {
            at: t,
            speed_scale: 1.0,
            ..DspCycle::default()
        };
        let cmd = if self.mode == proto::Mode::Ready {
            let c = pop_due(&mut self.fifo, t);
            if c.is_none() {
                self.counters.fifo_empty_cycles += 1;
                cycle.set(proto::Flags::FIFO_EMPTY, true);
            }
            c
        } else {
            None
        };
        let target = match cmd {
            Some(cmd) => {
                let (pose, j) = self.plant.kin_now();
                self.solve(&pose, &j, &cmd, &mut cycle, &mut report)
            }
            None => Some(Vector6::zeros()),
        };
        match target {
            Some(qd) => {
                self.plant.set_qdot_target_radps(qd);
                report.qdot_target_radps = qd;
            }
            None => {
                self.enter_fault(proto::Faults::KINEMATICS);
                report = DspCycle {
                    at: t,
                    speed_scale: 1.0,
                    ..DspCycle::default()
                };
            }
        }
        self.flags = proto::Flags::from_bits_truncate(
            (self.flags.bits() & !CYCLE_FLAGS.bits()) | (cycle.bits() & CYCLE_FLAGS.bits()),
        );
        self.last_cycle = report;
    }

    /// Clamp, map to the base frame, invert, limit. `None` on a non-finite result.
    fn solve(
        &self,
        pose: &Isometry3<f64>,
        j: &Matrix6<f64>,
        cmd: &QueuedTwist,
        cycle: &mut proto::Flags,
        report: &mut DspCycle,
    ) -> Option<Vector6<f64>> {
        let pose_ok = pose.translation.vector.iter().all(|x| x.is_finite())
            && pose.rotation.coords.iter().all(|x| x.is_finite());
        if !pose_ok || !j.iter().all(|x| x.is_finite()) {
            return None;
        }
        let mut v: Vector3<f64> = cmd.twist.fixed_rows::<3>(0).into();
        let mut w: Vector3<f64> = cmd.twist.fixed_rows::<3>(3).into();
        let (vmax, wmax) = (
            self.cfg.linear_speed_limit_mps,
            self.cfg.angular_speed_limit_radps,
        );
        if v.norm() > vmax {
            v *= vmax / v.norm();
            cycle.set(proto::Flags::CARTESIAN_SPEED_CLAMPED, true);
        }
        if w.norm() > wmax {
            w *= wmax / w.norm();
            cycle.set(proto::Flags::CARTESIAN_SPEED_CLAMPED, true);
        }
        if cmd.frame == proto::TwistFrame::Tool {
            // Paper eq. 9: twist_base = blockdiag(R_e, R_e) twist_tool.
            v = pose.rotation * v;
            w = pose.rotation * w;
        }
        let twist_base = Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z);
        let sol = kinematics::dls(
            j,
            &twist_base,
            self.cfg.singular_sigma_threshold,
            self.cfg.max_damping,
        );
        let mut qd = sol.qdot_radps;
        if !qd.iter().all(|x| x.is_finite()) {
            return None;
        }
        cycle.set(proto::Flags::NEAR_SINGULAR, sol.near_singular);
        // Zero a joint 2/3 velocity that would carry the joint past its limit within one
        // cycle plus the lag of the velocity response.
        let horizon = self.cfg.dsp_period_s + self.cfg.velocity_time_constant_s;
        let q = self.plant.q_rad();
        for (i, lim) in self.plant.position_limits() {
            let predicted = q[i] + qd[i] * horizon;
            if (qd[i] > 0.0 && predicted > lim[1]) || (qd[i] < 0.0 && predicted < lim[0]) {
                qd[i] = 0.0;
                cycle.set(proto::Flags::JOINT_LIMIT, true);
            }
        }
        let mut scale = 1.0f64;
        for (i, &lim) in self.cfg.joint_speed_limits_radps.iter().enumerate() {
            if qd[i].abs() > lim {
                scale = scale.min(lim / qd[i].abs());
            }
        }
        if scale < 1.0 {
            qd *= scale;
            cycle.set(proto::Flags::JOINT_SPEED_CLAMPED, true);
        }
        *report = DspCycle {
            at: report.at,
            executed: true,
            twist_base: Twist::from_vector(&twist_base),
            qdot_target_radps: qd,
            sigma_min: sol.sigma_min,
            damping: sol.damping,
            speed_scale: scale,
        };
        Some(qd)
    }

    fn queue(&mut self, msg: proto::Message, counter: proto::AliveCounter) {
        match proto::Frame::new(msg, counter).encode() {
            Ok(f) => {
                if !self.tx.push(f) {
                    self.counters.tx_overflow += 1;
                }
            }
            Err(_) => self.counters.status_frames_skipped += 1,
        }
    }

    fn report(&mut self) {
        let c = self.status_counter;
        self.status_counter = c.next();
        self.counters.status_reports += 1;
        let k = &self.counters;
        let status = proto::Status {
            mode: self.mode,
            faults: self.faults,
            flags: self.flags(),
            rejected_crc: sat_u8(k.rejected_bad_crc),
            rejected_counter: sat_u8(k.rejected_repeated_counter + k.rejected_stale_counter),
            rejected_format: sat_u8(
                k.rejected_wrong_dlc
                    + k.rejected_remote
                    + k.rejected_invalid_value
                    + k.rejected_unknown_id,
            ),
        };
        self.overflow_since_report = false;
        self.queue(proto::Message::Status(status), c);
        for group in [proto::JointGroup::Joints1To3, proto::JointGroup::Joints4To6] {
            let i = group.first_index();
            let position_rad: Vector3<f64> = self.plant.q_rad().fixed_rows::<3>(i).into();
            self.queue(
                proto::Message::JointPositions {
                    group,
                    position_rad,
                },
                c,
            );
        }
        for group in [proto::JointGroup::Joints1To3, proto::JointGroup::Joints4To6] {
            let i = group.first_index();
            let v: Vector3<f64> = self.plant.qdot_radps().fixed_rows::<3>(i).into();
            let m = STATUS_JOINT_SPEED_MAX_RADPS;
            self.queue(
                proto::Message::JointVelocities {
                    group,
                    velocity_radps: v.map(|x| x.clamp(-m, m)),
                },
                c,
            );
        }
        let (pose, _) = self.plant.kin_now();
        let m = STATUS_POSITION_MAX_M;
        self.queue(
            proto::Message::ToolPosition {
                position_m: pose.translation.vector.map(|x| x.clamp(-m, m)),
            },
            c,
        );
        self.queue(proto::Message::tool_orientation(&pose.rotation), c);
    }
}

impl<K: kinematics::Kinematics> Device for Firmware<K> {
    fn handle_frame(&mut self, now: SimTime, frame: &CanFrame) {
        let Some(id) = frame.standard_id() else {
            self.counters.ignored_foreign += 1;
            return;
        };
        if !proto::is_arm_id(id) {
            self.counters.ignored_foreign += 1;
            return;
        }
        let f = match proto::Frame::decode(frame) {
            Ok(f) => f,
            Err(e) => {
                self.count_rejection(&e);
                return;
            }
        };
        let slot = match f.message {
            proto::Message::TwistLinear { .. } => SLOT_LIN,
            proto::Message::TwistAngular { .. } => SLOT_ANG,
            proto::Message::Control(_) => SLOT_CONTROL,
            _ => {
                // A status frame: only the arm sends those.
                self.counters.rejected_unknown_id += 1;
                return;
            }
        };
        if !self.accept_counter(slot, f.counter, now) {
            return;
        }
        self.counters.frames_accepted += 1;
        match f.message {
            proto::Message::TwistLinear { linear_mps, frame } => {
                if self.pending_lin.take().is_some() {
                    self.counters.unpaired_halves += 1;
                }
                match self.pending_ang {
                    Some((c, ang)) if c == f.counter => {
                        self.pending_ang = None;
                        self.complete_twist(now, linear_mps, ang, frame);
                    }
                    _ => self.pending_lin = Some((f.counter, linear_mps, frame)),
                }
            }
            proto::Message::TwistAngular { angular_radps } => {
                if self.pending_ang.take().is_some() {
                    self.counters.unpaired_halves += 1;
                }
                match self.pending_lin {
                    Some((c, lin, frame)) if c == f.counter => {
                        self.pending_lin = None;
                        self.complete_twist(now, lin, angular_radps, frame);
                    }
                    _ => self.pending_ang = Some((f.counter, angular_radps)),
                }
            }
            proto::Message::Control(req) => self.control(req),
            _ => {}
        }
    }

    fn handle_tick(&mut self, now: SimTime) {
        if now < self.plant.time() {
            self.counters.time_regressions += 1;
            return;
        }
        loop {
            let next = self.next_dsp.min(self.next_status);
            if next > now {
                break;
            }
            self.integrate_to(next);
            if self.next_dsp == next {
                self.dsp_cycle(next);
                self.next_dsp = SimTime::from_nanos(next.as_nanos() + self.dsp_period_ns);
            }
            if self.next_status == next {
                self.report();
                self.next_status = SimTime::from_nanos(next.as_nanos() + self.status_period_ns);
            }
        }
        self.integrate_to(now);
        // The rig reads the tool state next: compute it once for the new joint angles.
        self.plant.kin_now();
    }

    fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.tx.pop()
    }
}
