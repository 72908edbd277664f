//! The safety supervisor: one check per tick between the policy and the arm.
//!
//! Every tick the controller hands the supervisor the newest valid F/T sample, the arm's last
//! status and the twist the policy wants to send. The supervisor answers with a [`Verdict`]:
//! pass the twist on, or command zero now. A fault **latches**: once any check fails, every
//! later verdict is "zero" until [`Supervisor::clear`] is called explicitly, even if the cause
//! went away by itself.
//!
//! # Checks, in the order they are tried (the first failing one names the fault)
//!
//! | code | cause | condition |
//! |---|---|---|
//! | 1 | [`FaultCause::CommandNonFinite`] | a NaN or infinity in the policy's twist |
//! | 2 | [`FaultCause::FtNonFinite`] | a NaN or infinity in the F/T wrench |
//! | 3 | [`FaultCause::ArmNonFinite`] | a NaN or infinity in the arm's joints or tool pose |
//! | 4 | [`FaultCause::FtStatusError`] | the F/T sample carries its sensor's error bit |
//! | 5 | [`FaultCause::FtStale`] | no valid F/T sample, or the newest is older than `ft_timeout_s` |
//! | 6 | [`FaultCause::FtForceOverload`] | `|F| > force_limit_n` |
//! | 7 | [`FaultCause::FtTorqueOverload`] | `|tau| > torque_limit_nm` |
//! | 8 | [`FaultCause::ArmFault`] | the arm reports mode `Fault` or a fault bit |
//! | 9 | [`FaultCause::ArmLost`] | no arm status, or the last is older than `arm_timeout_s` |
//! | 10 | [`FaultCause::CommandOverspeed`] | commanded `|v| > max_tool_speed_mps` (when set) |
//! | 11 | [`FaultCause::CommandAngularOverspeed`] | commanded `|w| > max_tool_angular_speed_radps` (when set) |
//! | 12 | [`FaultCause::BusFault`] | the bus backend failed (bus-off, link down); latched by the caller with [`Supervisor::latch`] |
//! | 13 | [`FaultCause::FtFrozen`] | `ft_frozen_samples` new F/T samples in a row, bit for bit the same (when set) |
//! | 14 | [`FaultCause::ArmJointLimit`] | the arm reports a joint on its position limit |
//! | 15 | [`FaultCause::FtStartupFailed`] | the F/T client gave up starting (a calibration that fails its checks, a sensor that never answers); latched by the controller with [`Supervisor::latch`] |
//!
//! Cause 13 is tried after all the others (it needs the run of samples); causes 13 and 14 come
//! from the fault matrix: a sensor that freezes reads plausible forces while the arm presses
//! on, and a joint on its stop cannot follow the policy, so both must stop the arm.
//!
//! `|F|` and `|tau|` are Euclidean norms of the force and moment vectors.
//!
//! # Start-up
//!
//! The F/T client needs time to read the sensor's calibration and the arm needs a first
//! report, so the supervisor starts *disarmed*: it forces zero commands but does not fault on
//! *missing or stale* data (causes 5 and 9). Data that is present is still checked (a NaN, an
//! overload, an error bit or an arm fault latch a fault even before arming). [`Supervisor::arm`]
//! starts normal operation; from then on missing data is a fault at once, so arm once the data
//! flows.

use core::time::Duration;

use firmware_sim::util::spatial::Twist;
use firmware_sim::util::spatial::Wrench;
use firmware_sim::util::time::SimTime;
use nalgebra::{Isometry3, Vector6};
use serde::{Deserialize, Serialize};

/// Configuration of the [`Supervisor`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SupervisorConfig {
    /// F/T data timeout (s): with no valid F/T sample newer than this the supervisor faults.
    /// Default 0.020, i.e. 20 missed samples when the sensor is polled at 1 kHz; bounds
    /// [0.001, 1].
    pub ft_timeout_s: f64,
    /// Force overload threshold on `|F|` (N). Default 150, below the 6-axis sensors' force
    /// range so that saturation never hides an overload; bounds (0, 10000].
    pub force_limit_n: f64,
    /// Moment overload threshold on `|tau|` (N m). Default 15, below the sensors' moment
    /// range; bounds (0, 1000].
    pub torque_limit_nm: f64,
    /// Arm status timeout (s): with no complete arm report newer than this the arm counts as
    /// lost. Default 0.05 (five report periods at 100 Hz); bounds [0.005, 10].
    pub arm_timeout_s: f64,
    /// Largest commanded tool linear speed `|v|` (m/s), checked on the policy's twist; a
    /// faster command is a fault. Default none (unchecked; the arm clamps at 0.2 m/s itself);
    /// bounds (0, 3.2767].
    pub max_tool_speed_mps: Option<f64>,
    /// Largest commanded tool angular speed `|w|` (rad/s), checked on the policy's twist.
    /// Default none (unchecked); bounds (0, 32.767].
    pub max_tool_angular_speed_radps: Option<f64>,
    /// A frozen sensor: this many new F/T samples in a row, each bit for bit the same as the
    /// one before, is a fault ([`FaultCause::FtFrozen`]). A real sensor's noise spans many
    /// counts, so its readings never repeat for long; a noise-free simulated sensor at rest
    /// repeats itself forever, so leave this off (0) there. Default 0 (off); bounds
    /// [0, 100000].
    pub ft_frozen_samples: u32,
}

impl Default for SupervisorConfig {
    fn default() -> Self {
        SupervisorConfig {
            ft_timeout_s: 0.020,
            force_limit_n: 150.0,
            torque_limit_nm: 15.0,
            arm_timeout_s: 0.05,
            max_tool_speed_mps: None,
            max_tool_angular_speed_radps: None,
            ft_frozen_samples: 0,
        }
    }
}

/// An invalid [`SupervisorConfig`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SupervisorError {
    /// A field is outside its bounds.
    #[error(
        "supervisor config: {field} = {value} is out of bounds: {bounds}; fix the [supervisor] table"
    )]
    OutOfBounds {
        /// The field name.
        field: &'static str,
        /// The value given.
        value: f64,
        /// What is allowed.
        bounds: &'static str,
    },
}

fn bound(
    ok: bool,
    field: &'static str,
    value: f64,
    bounds: &'static str,
) -> Result<(), SupervisorError> {
    if ok {
        Ok(())
    } else {
        Err(SupervisorError::OutOfBounds {
            field,
            value,
            bounds,
        })
    }
}

impl SupervisorConfig {
    /// Checks every field against its documented bounds.
    pub fn validate(&self) -> Result<(), SupervisorError> {
        let t = self.ft_timeout_s;
        bound(
            (0.001..=1.0).contains(&t),
            "ft_timeout_s",
            t,
            "[0.001, 1] s",
        )?;
        let f = self.force_limit_n;
        bound(f > 0.0 && f <= 10_000.0, "force_limit_n", f, "(0, 10000] N")?;
        let m = self.torque_limit_nm;
        bound(
            m > 0.0 && m <= 1000.0,
            "torque_limit_nm",
            m,
            "(0, 1000] N m",
        )?;
        let a = self.arm_timeout_s;
        bound(
            (0.005..=10.0).contains(&a),
            "arm_timeout_s",
            a,
            "[0.005, 10] s",
        )?;
        if let Some(v) = self.max_tool_speed_mps {
            bound(
                v > 0.0 && v <= 3.2767,
                "max_tool_speed_mps",
                v,
                "(0, 3.2767] m/s, or omitted",
            )?;
        }
        if let Some(w) = self.max_tool_angular_speed_radps {
            bound(
                w > 0.0 && w <= 32.767,
                "max_tool_angular_speed_radps",
                w,
                "(0, 32.767] rad/s, or omitted",
            )?;
        }
        bound(
            self.ft_frozen_samples <= 100_000,
            "ft_frozen_samples",
            f64::from(self.ft_frozen_samples),
            "[0, 100000] samples (0: off)",
        )?;
        Ok(())
    }
}

/// Why the supervisor faulted. Codes are stable (recordings store them); names are for
/// people.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[non_exhaustive]
pub enum FaultCause {
    /// The policy's twist has a NaN or infinite component.
    CommandNonFinite,
    /// The F/T wrench has a NaN or infinite component.
    FtNonFinite,
    /// The arm's joint state or tool pose has a NaN or infinite component.
    ArmNonFinite,
    /// The F/T sample carries the sensor's error bit.
    FtStatusError,
    /// No valid F/T sample within the F/T timeout.
    FtStale,
    /// `|F|` above the force limit.
    FtForceOverload,
    /// `|tau|` above the moment limit.
    FtTorqueOverload,
    /// The arm reports a fault.
    ArmFault,
    /// No arm status within the arm timeout.
    ArmLost,
    /// The commanded linear speed is above `max_tool_speed_mps`.
    CommandOverspeed,
    /// The commanded angular speed is above `max_tool_angular_speed_radps`.
    CommandAngularOverspeed,
    /// The CAN bus failed: the controller went bus-off or the backend's link is down.
    BusFault,
    /// The F/T sensor repeats the same reading bit for bit (`ft_frozen_samples` in a row).
    FtFrozen,
    /// The arm reports a joint on its position limit.
    ArmJointLimit,
    /// The F/T client gave up starting: the sensor's calibration failed the client's checks,
    /// or the sensor never answered.
    FtStartupFailed,
}

impl FaultCause {
    /// Every cause, in check order.
    pub const ALL: [FaultCause; 15] = [
        FaultCause::CommandNonFinite,
        FaultCause::FtNonFinite,
        FaultCause::ArmNonFinite,
        FaultCause::FtStatusError,
        FaultCause::FtStale,
        FaultCause::FtForceOverload,
        FaultCause::FtTorqueOverload,
        FaultCause::ArmFault,
        FaultCause::ArmLost,
        FaultCause::CommandOverspeed,
        FaultCause::CommandAngularOverspeed,
        FaultCause::BusFault,
        FaultCause::FtFrozen,
        FaultCause::ArmJointLimit,
        FaultCause::FtStartupFailed,
    ];

    /// The stable numeric code (1..=15, see the module table); 0 is never used.
    pub const fn code(self) -> u32 {
        match self {
            FaultCause::CommandNonFinite => 1,
            FaultCause::FtNonFinite => 2,
            FaultCause::ArmNonFinite => 3,
            FaultCause::FtStatusError => 4,
            FaultCause::FtStale => 5,
            FaultCause::FtForceOverload => 6,
            FaultCause::FtTorqueOverload => 7,
            FaultCause::ArmFault => 8,
            FaultCause::ArmLost => 9,
            FaultCause::CommandOverspeed => 10,
            FaultCause::CommandAngularOverspeed => 11,
            FaultCause::BusFault => 12,
            FaultCause::FtFrozen => 13,
            FaultCause::ArmJointLimit => 14,
            FaultCause::FtStartupFailed => 15,
        }
    }

    /// The cause with `code`, if any.
    pub fn from_code(code: u32) -> Option<Self> {
        FaultCause::ALL.into_iter().find(|c| c.code() == code)
    }

    /// The name a scenario writes (`expect_fault = "ft_stale"`).
    pub const fn key(self) -> &'static str {
        match self {
            FaultCause::CommandNonFinite => "command_non_finite",
            FaultCause::FtNonFinite => "ft_non_finite",
            FaultCause::ArmNonFinite => "arm_non_finite",
            FaultCause::FtStatusError => "ft_status_error",
            FaultCause::FtStale => "ft_stale",
            FaultCause::FtForceOverload => "ft_force_overload",
            FaultCause::FtTorqueOverload => "ft_torque_overload",
            FaultCause::ArmFault => "arm_fault",
            FaultCause::ArmLost => "arm_lost",
            FaultCause::CommandOverspeed => "command_overspeed",
            FaultCause::CommandAngularOverspeed => "command_angular_overspeed",
            FaultCause::BusFault => "bus_fault",
            FaultCause::FtFrozen => "ft_frozen",
            FaultCause::ArmJointLimit => "arm_joint_limit",
            FaultCause::FtStartupFailed => "ft_startup_failed",
        }
    }

    /// The cause whose [`FaultCause::key`] is `key`.
    pub fn from_key(key: &str) -> Option<Self> {
        FaultCause::ALL.into_iter().find(|c| c.key() == key)
    }

    /// A short human-readable name.
    pub const fn name(self) -> &'static str {
        match self {
            FaultCause::CommandNonFinite => "policy command not finite",
            FaultCause::FtNonFinite => "F/T wrench not finite",
            FaultCause::ArmNonFinite => "arm state not finite",
            FaultCause::FtStatusError => "F/T sensor error bit",
            FaultCause::FtStale => "F/T data stale",
            FaultCause::FtForceOverload => "F/T force overload",
            FaultCause::FtTorqueOverload => "F/T moment overload",
            FaultCause::ArmFault => "arm fault",
            FaultCause::ArmLost => "arm status lost",
            FaultCause::CommandOverspeed => "commanded linear speed too high",
            FaultCause::CommandAngularOverspeed => "commanded angular speed too high",
            FaultCause::BusFault => "CAN bus failed (bus-off or link down)",
            FaultCause::FtFrozen => "F/T reading frozen",
            FaultCause::ArmJointLimit => "arm joint on its limit",
            FaultCause::FtStartupFailed => "F/T start-up failed",
        }
    }
}

impl core::fmt::Display for FaultCause {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{} (fault {})", self.name(), self.code())
    }
}

/// A latched fault: what and when.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Fault {
    /// The first check that failed.
    pub cause: FaultCause,
    /// The time of the check that failed.
    pub at: SimTime,
}

/// The newest valid F/T sample, as the controller's F/T client delivered it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FtInput {
    /// The wrench on the tool, sensor frame (the project's sign convention).
    pub wrench: Wrench,
    /// When the sample arrived.
    pub rx_time: SimTime,
    /// The sensor's status word flags an error for this sample.
    pub status_error: bool,
}

/// The arm's last status, as the controller's arm client delivered it (see
/// `From<&ArmState>` for the usual way to fill it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmInput {
    /// When the last complete status report arrived; `None` if none yet.
    pub rx_time: Option<SimTime>,
    /// The arm reports a fault (mode `Fault` or any fault bit).
    pub fault: bool,
    /// The arm reports a joint on its position limit.
    pub joint_limit: bool,
    /// Joint angles (rad).
    pub q_rad: Vector6<f64>,
    /// Joint velocities (rad/s).
    pub qdot_radps: Vector6<f64>,
    /// Tool pose in the base frame.
    pub tool_pose_base: Isometry3<f64>,
}

/// Why a verdict commands zero.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ZeroReason {
    /// The supervisor has not been armed yet (start-up).
    NotArmed,
    /// A fault is latched.
    Fault(Fault),
}

/// The supervisor's answer for one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Send the policy's twist (checked finite and within the configured speeds).
    Pass(Twist),
    /// Command zero now.
    Zero(ZeroReason),
}

impl Verdict {
    /// The twist to send: the policy's on `Pass`, zero otherwise.
    pub fn twist(&self) -> Twist {
        match self {
            Verdict::Pass(t) => *t,
            Verdict::Zero(_) => Twist::zero(),
        }
    }

    /// True when the verdict commands zero.
    pub fn is_zero(&self) -> bool {
        matches!(self, Verdict::Zero(_))
    }

    /// The latched fault behind the verdict, if any.
    pub fn fault(&self) -> Option<Fault> {
        match self {
            Verdict::Zero(ZeroReason::Fault(f)) => Some(*f),
            _ => None,
        }
    }
}

/// The safety supervisor (see the module docs). Plain data, no allocation.
#[derive(Debug, Clone)]
pub struct Supervisor {
    cfg: SupervisorConfig,
    ft_timeout: Duration,
    arm_timeout: Duration,
    armed_at: Option<SimTime>,
    fault: Option<Fault>,
    /// The last F/T sample seen (its receive time and wrench) and how many new samples in a
    /// row repeated it bit for bit.
    last_ft: Option<(SimTime, [u64; 6])>,
    repeats: u32,
}

fn all_finite<'a>(xs: impl IntoIterator<Item = &'a f64>) -> bool {
    xs.into_iter().all(|x| x.is_finite())
}

impl Supervisor {
    /// A disarmed supervisor without fault. Validates `config`.
    pub fn new(config: SupervisorConfig) -> Result<Self, SupervisorError> {
        config.validate()?;
        Ok(Supervisor {
            ft_timeout: Duration::from_secs_f64(config.ft_timeout_s),
            arm_timeout: Duration::from_secs_f64(config.arm_timeout_s),
            cfg: config,
            armed_at: None,
            fault: None,
            last_ft: None,
            repeats: 0,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &SupervisorConfig {
        &self.cfg
    }

    /// Ends the start-up grace: from `now` on, missing or stale data is a fault (the
    /// timeouts are measured from the data's own receive times). Arming again keeps the
    /// first arming time.
    pub fn arm(&mut self, now: SimTime) {
        self.armed_at.get_or_insert(now);
    }

    /// True once [`Supervisor::arm`] was called.
    pub fn is_armed(&self) -> bool {
        self.armed_at.is_some()
    }

    /// When the supervisor was armed.
    pub fn armed_at(&self) -> Option<SimTime> {
        self.armed_at
    }

    /// The latched fault, if any.
    pub fn fault(&self) -> Option<Fault> {
        self.fault
    }

    /// Clears a latched fault. The next [`Supervisor::check`] judges afresh (and faults again
    /// if the cause persists). Arming is unchanged.
    pub fn clear(&mut self) {
        self.fault = None;
    }

    /// Latches `cause` at `now` from outside the per-tick checks (e.g. a bus failure seen by
    /// the loop); an earlier fault stays the one reported.
    pub fn latch(&mut self, cause: FaultCause, now: SimTime) {
        if self.fault.is_none() {
            self.fault = Some(Fault { cause, at: now });
        }
    }

    /// The first failing check for these inputs, without latching anything.
    pub fn diagnose(
        &self,
        now: SimTime,
        ft: Option<&FtInput>,
        arm: &ArmInput,
        command: &Twist,
    ) -> Option<FaultCause> {
        if !command.is_finite() {
            return Some(FaultCause::CommandNonFinite);
        }
        if ft.is_some_and(|s| !s.wrench.is_finite()) {
            return Some(FaultCause::FtNonFinite);
        }
        let pose = &arm.tool_pose_base;
        if !(all_finite(arm.q_rad.iter())
            && all_finite(arm.qdot_radps.iter())
            && all_finite(pose.translation.vector.iter())
            && all_finite(pose.rotation.coords.iter()))
        {
            return Some(FaultCause::ArmNonFinite);
        }
        if ft.is_some_and(|s| s.status_error) {
            return Some(FaultCause::FtStatusError);
        }
        let ft_fresh = ft.is_some_and(|s| now.saturating_since(s.rx_time) <= self.ft_timeout);
        if self.is_armed() && !ft_fresh {
            return Some(FaultCause::FtStale);
        }
        if let Some(s) = ft {
            if s.wrench.force_n.norm() > self.cfg.force_limit_n {
                return Some(FaultCause::FtForceOverload);
            }
            if s.wrench.torque_nm.norm() > self.cfg.torque_limit_nm {
                return Some(FaultCause::FtTorqueOverload);
            }
        }
        if arm.fault {
            return Some(FaultCause::ArmFault);
        }
        if arm.joint_limit {
            return Some(FaultCause::ArmJointLimit);
        }
        let arm_fresh = arm
            .rx_time
            .is_some_and(|t| now.saturating_since(t) <= self.arm_timeout);
        if self.is_armed() && !arm_fresh {
            return Some(FaultCause::ArmLost);
        }
        if self
            .cfg
            .max_tool_speed_mps
            .is_some_and(|v| command.linear_mps.norm() > v)
        {
            return Some(FaultCause::CommandOverspeed);
        }
        if self
            .cfg
            .max_tool_angular_speed_radps
            .is_some_and(|w| command.angular_radps.norm() > w)
        {
            return Some(FaultCause::CommandAngularOverspeed);
        }
        None
    }

    /// Counts a new F/T sample that repeats the previous one bit for bit.
    fn count_repeats(&mut self, ft: Option<&FtInput>) {
        let Some(s) = ft else { return };
        let w = s.wrench.to_vector();
        let bits = [0, 1, 2, 3, 4, 5].map(|i| w[i].to_bits());
        match self.last_ft {
            Some((t, _)) if t == s.rx_time => return,
            Some((_, b)) if b == bits => self.repeats = self.repeats.saturating_add(1),
            _ => self.repeats = 0,
        }
        self.last_ft = Some((s.rx_time, bits));
    }

    /// Judges one tick: `ft` is the newest valid F/T sample (`None` if there never was one),
    /// `arm` the arm's last status, `command` the policy's twist. A failing check latches a
    /// [`Fault`]; while a fault is latched or the supervisor is disarmed the verdict is zero.
    pub fn check(
        &mut self,
        now: SimTime,
        ft: Option<&FtInput>,
        arm: &ArmInput,
        command: &Twist,
    ) -> Verdict {
        self.count_repeats(ft);
        if self.fault.is_none() {
            let frozen =
                self.cfg.ft_frozen_samples > 0 && self.repeats >= self.cfg.ft_frozen_samples;
            let cause = self
                .diagnose(now, ft, arm, command)
                .or(frozen.then_some(FaultCause::FtFrozen));
            if let Some(cause) = cause {
                self.fault = Some(Fault { cause, at: now });
            }
        }
        match (self.fault, self.is_armed()) {
            (Some(f), _) => Verdict::Zero(ZeroReason::Fault(f)),
            (None, false) => Verdict::Zero(ZeroReason::NotArmed),
            (None, true) => Verdict::Pass(*command),
        }
    }
}
