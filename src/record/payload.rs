//! The record values the real-time side hands to the recorder: fixed size, `Copy`, no heap.

use firmware_sim::util::frame::CanFrame;
use firmware_sim::util::spatial::Twist;
use firmware_sim::util::spatial::Wrench;
use firmware_sim::util::time::SimTime;
use nalgebra::Isometry3;

/// How many per-task execution times a [`TimingRecord`] carries at most.
pub const RECORDED_TASKS_MAX: usize = 8;

/// One MCAP channel of a recording. The topic names are stable: tools and Foxglove layouts
/// depend on them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[non_exhaustive]
pub enum Topic {
    /// `/ft/measured`: the wrench the bench decoded from the F/T sensor.
    FtMeasured,
    /// `/ft/true`: the wrench the plant really applied (ground truth from the Rig).
    FtTrue,
    /// `/cmd/twist`: the twist the controller commanded.
    CmdTwist,
    /// `/arm/tool_pose`: tool pose in the base frame.
    ToolPose,
    /// `/arm/joint_state`: joint positions and velocities.
    JointState,
    /// `/policy/terms`: the policy's intermediate terms.
    PolicyTerms,
    /// `/truth/contact`: ground-truth contact state from the contact model.
    Contact,
    /// `/exec/timing`: executor timing of one tick.
    Timing,
    /// `/can/rx`: every CAN frame the bench received.
    CanRx,
    /// `/can/tx`: every CAN frame the bench sent.
    CanTx,
    /// `/events`: discrete events.
    Events,
    /// `/stats`: one message at the end with the recorder's own counters.
    Stats,
    /// `/estimate/contact`: the contact state a controller without ground truth estimates
    /// (`hilbench control`: the scenario's model at the arm's reported pose, or the measured
    /// force above [`CONTACT_FORCE_N`](crate::session::split::CONTACT_FORCE_N)).
    ContactEstimate,
    /// `/arm/tool_twist`: the tool twist the arm executed, `J(q) qdot` of the joint angles
    /// and velocities in its status report, in the frame `/cmd/twist` is commanded in.
    ToolTwist,
    /// `/faults`: an injected fault began or ended (the scenario's `[[faults]]`).
    Faults,
}

impl Topic {
    /// Number of topics.
    pub const COUNT: usize = 15;

    /// Every topic, in channel-id order (channel id = index + 1).
    pub const ALL: [Topic; Topic::COUNT] = [
        Topic::FtMeasured,
        Topic::FtTrue,
        Topic::CmdTwist,
        Topic::ToolPose,
        Topic::JointState,
        Topic::PolicyTerms,
        Topic::Contact,
        Topic::Timing,
        Topic::CanRx,
        Topic::CanTx,
        Topic::Events,
        Topic::Stats,
        Topic::ContactEstimate,
        Topic::ToolTwist,
        Topic::Faults,
    ];

    /// The MCAP topic name, e.g. `/ft/measured`.
    pub const fn name(self) -> &'static str {
        match self {
            Topic::FtMeasured => "/ft/measured",
            Topic::FtTrue => "/ft/true",
            Topic::CmdTwist => "/cmd/twist",
            Topic::ToolPose => "/arm/tool_pose",
            Topic::JointState => "/arm/joint_state",
            Topic::PolicyTerms => "/policy/terms",
            Topic::Contact => "/truth/contact",
            Topic::Timing => "/exec/timing",
            Topic::CanRx => "/can/rx",
            Topic::CanTx => "/can/tx",
            Topic::Events => "/events",
            Topic::Stats => "/stats",
            Topic::ContactEstimate => "/estimate/contact",
            Topic::ToolTwist => "/arm/tool_twist",
            Topic::Faults => "/faults",
        }
    }

    /// A field-name form of the topic (`ft_measured`), used as a key in `/stats`.
    pub const fn key(self) -> &'static str {
        match self {
            Topic::FtMeasured => "ft_measured",
            Topic::FtTrue => "ft_true",
            Topic::CmdTwist => "cmd_twist",
            Topic::ToolPose => "arm_tool_pose",
            Topic::JointState => "arm_joint_state",
            Topic::PolicyTerms => "policy_terms",
            Topic::Contact => "truth_contact",
            Topic::Timing => "exec_timing",
            Topic::CanRx => "can_rx",
            Topic::CanTx => "can_tx",
            Topic::Events => "events",
            Topic::Stats => "stats",
            Topic::ContactEstimate => "estimate_contact",
            Topic::ToolTwist => "arm_tool_twist",
            Topic::Faults => "faults",
        }
    }

    /// Position in [`Topic::ALL`].
    pub const fn index(self) -> usize {
        self as usize
    }
}

/// A named coordinate frame, written as the `frame_id` string of a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
#[non_exhaustive]
pub enum FrameId {
    /// `"base"`: the arm's base frame, z up.
    #[default]
    Base,
    /// `"tool"`: the tool (end-effector) frame; +z is the approach direction.
    Tool,
    /// `"ft_sensor"`: the F/T sensor frame (coincides with the tool frame on this bench).
    FtSensor,
}

impl FrameId {
    /// The `frame_id` string.
    pub const fn as_str(self) -> &'static str {
        match self {
            FrameId::Base => "base",
            FrameId::Tool => "tool",
            FrameId::FtSensor => "ft_sensor",
        }
    }
}

/// A wrench in the F/T sensor frame (`frame_id` `"ft_sensor"`): the wrench exerted by the
/// environment on the tool, moments about the sensor origin. Pressing straight into a
/// surface gives `force_n[2] < 0`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WrenchRecord {
    /// Force `[x, y, z]` (N).
    pub force_n: [f64; 3],
    /// Moment `[x, y, z]` about the sensor origin (N m).
    pub torque_nm: [f64; 3],
}

impl From<Wrench> for WrenchRecord {
    fn from(w: Wrench) -> Self {
        WrenchRecord {
            force_n: w.force_n.into(),
            torque_nm: w.torque_nm.into(),
        }
    }
}

/// A twist in a named frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TwistRecord {
    /// Linear velocity `[x, y, z]` (m/s).
    pub linear_mps: [f64; 3],
    /// Angular velocity `[x, y, z]` (rad/s).
    pub angular_radps: [f64; 3],
    /// The frame both vectors are expressed in.
    pub frame: FrameId,
}

impl TwistRecord {
    /// From a [`Twist`] expressed in `frame`.
    pub fn new(twist: Twist, frame: FrameId) -> Self {
        TwistRecord {
            linear_mps: twist.linear_mps.into(),
            angular_radps: twist.angular_radps.into(),
            frame,
        }
    }
}

/// A pose of the tool in a parent frame (normally [`FrameId::Base`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseRecord {
    /// Position of the tool origin `[x, y, z]` in the parent frame (m).
    pub position_m: [f64; 3],
    /// Orientation as a unit quaternion `[x, y, z, w]` (dimensionless).
    pub orientation_xyzw: [f64; 4],
    /// The parent frame.
    pub frame: FrameId,
}

impl Default for PoseRecord {
    fn default() -> Self {
        PoseRecord {
            position_m: [0.0; 3],
            orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
            frame: FrameId::Base,
        }
    }
}

impl PoseRecord {
    /// From an isometry mapping tool coordinates into `frame` coordinates (e.g. `pose_base`).
    pub fn from_isometry(pose: &Isometry3<f64>, frame: FrameId) -> Self {
        let q = pose.rotation.quaternion();
        PoseRecord {
            position_m: pose.translation.vector.into(),
            orientation_xyzw: [q.i, q.j, q.k, q.w],
            frame,
        }
    }
}

/// Joint positions and velocities of the six-joint arm, joint 1 (base) first.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointStateRecord {
    /// Joint positions (rad).
    pub position_rad: [f64; 6],
    /// Joint velocities (rad/s).
    pub velocity_radps: [f64; 6],
}

/// The policy's intermediate terms of one update (paper eq. 22), all in the tool frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PolicyTermsRecord {
    /// Gate on the y (motion) force term, `1 - alpha * tanh(F_ye)` (dimensionless).
    pub gate: f64,
    /// Force error along tool y, `F_ye - F_dye` (N).
    pub force_error_y_n: f64,
    /// Force error along tool z, `F_ze - F_dze` (N).
    pub force_error_z_n: f64,
    /// Moment about tool x fed to the policy (N m).
    pub tau_x_nm: f64,
    /// Moment about tool y fed to the policy (N m).
    pub tau_y_nm: f64,
    /// The policy wrench `F_e^e` of eq. 22: force `[x, y, z]` (N).
    pub wrench_force_n: [f64; 3],
    /// The policy wrench `F_e^e` of eq. 22: moment `[x, y, z]` (N m).
    pub wrench_torque_nm: [f64; 3],
    /// The twist the policy asked for, linear part (m/s).
    pub twist_linear_mps: [f64; 3],
    /// The twist the policy asked for, angular part (rad/s).
    pub twist_angular_radps: [f64; 3],
}

/// Ground-truth contact state from the contact model.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ContactRecord {
    /// True while the sensor plate touches the surface.
    pub in_contact: bool,
    /// Penetration depth into the surface, `>= 0` in contact (m).
    pub depth_m: f64,
    /// Angle between the tool approach axis and the surface normal (rad).
    pub misalignment_rad: f64,
}

/// Executor timing of one tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TimingRecord {
    /// Tick number, from 0.
    pub tick: u64,
    /// Actual wake-up minus the deadline (ns); 0 on the simulated clock.
    pub wake_latency_ns: i64,
    /// Execution time of each task in schedule order (ns); only the first `task_count` are used.
    pub task_exec_ns: [u64; RECORDED_TASKS_MAX],
    /// How many entries of `task_exec_ns` are valid (`<= RECORDED_TASKS_MAX`; larger values are clamped).
    pub task_count: u8,
    /// True when the tick did not finish before the next deadline.
    pub overrun: bool,
}

impl TimingRecord {
    /// From a slice of task times; tasks beyond [`RECORDED_TASKS_MAX`] are left out.
    pub fn new(tick: u64, wake_latency_ns: i64, task_exec_ns: &[u64], overrun: bool) -> Self {
        let n = task_exec_ns.len().min(RECORDED_TASKS_MAX);
        let mut tasks = [0; RECORDED_TASKS_MAX];
        tasks[..n].copy_from_slice(&task_exec_ns[..n]);
        TimingRecord {
            tick,
            wake_latency_ns,
            task_exec_ns: tasks,
            task_count: n as u8,
            overrun,
        }
    }

    /// The valid task times.
    pub fn tasks(&self) -> &[u64] {
        &self.task_exec_ns[..usize::from(self.task_count).min(RECORDED_TASKS_MAX)]
    }
}

/// One raw CAN frame as it crossed the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CanRecord {
    /// The frame.
    pub frame: CanFrame,
    /// Bus index (0 for a single-bus bench).
    pub bus: u8,
    /// The frame's own timestamp (receive or transmit time from the backend), which may
    /// differ from the record's log time.
    pub timestamp: SimTime,
}

/// What kind of discrete event happened.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum EventKind {
    /// `"run_start"`: the run started.
    RunStart,
    /// `"run_end"`: the run ended, before the zero-velocity stop window (`value`: the time in
    /// s; `detail`: what ended it, e.g. `end of scenario`, `stop requested (signal)`,
    /// `overrun policy halted the executor`, `bus failure`, `start-up failed`).
    RunEnd,
    /// `"contact"`: the tool touched the surface.
    Contact,
    /// `"contact_lost"`: the tool left the surface.
    ContactLost,
    /// `"aligned"`: the tool became aligned with the surface.
    Aligned,
    /// `"misaligned"`: the tool lost alignment.
    Misaligned,
    /// `"gated"`: the policy's motion gate closed.
    Gated,
    /// `"ungated"`: the policy's motion gate opened.
    Ungated,
    /// `"fault"`: a fault was raised (see `code` and `detail`).
    Fault,
    /// `"fault_cleared"`: a fault was cleared.
    FaultCleared,
    /// `"overrun"`: a tick overran its deadline.
    Overrun,
    /// `"watchdog"`: a watchdog fired.
    Watchdog,
    /// `"phase"`: the scenario entered a new phase (see `code`).
    Phase,
    /// `"note"`: anything else worth a mark on the timeline.
    Note,
}

impl EventKind {
    /// The `kind` string written to `/events`.
    pub const fn as_str(self) -> &'static str {
        match self {
            EventKind::RunStart => "run_start",
            EventKind::RunEnd => "run_end",
            EventKind::Contact => "contact",
            EventKind::ContactLost => "contact_lost",
            EventKind::Aligned => "aligned",
            EventKind::Misaligned => "misaligned",
            EventKind::Gated => "gated",
            EventKind::Ungated => "ungated",
            EventKind::Fault => "fault",
            EventKind::FaultCleared => "fault_cleared",
            EventKind::Overrun => "overrun",
            EventKind::Watchdog => "watchdog",
            EventKind::Phase => "phase",
            EventKind::Note => "note",
        }
    }

    /// Every kind, in declaration order (the order the `/events` schema lists them).
    pub const ALL: [EventKind; 14] = [
        EventKind::RunStart,
        EventKind::RunEnd,
        EventKind::Contact,
        EventKind::ContactLost,
        EventKind::Aligned,
        EventKind::Misaligned,
        EventKind::Gated,
        EventKind::Ungated,
        EventKind::Fault,
        EventKind::FaultCleared,
        EventKind::Overrun,
        EventKind::Watchdog,
        EventKind::Phase,
        EventKind::Note,
    ];
}

/// A discrete event. `detail` is a `&'static str` so the record stays `Copy` and
/// allocation-free: use fixed texts (e.g. an error enum's static description), not
/// formatted strings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EventRecord {
    /// What happened.
    pub kind: EventKind,
    /// A kind-specific numeric code (fault code, phase number, ...; 0 when unused).
    pub code: u32,
    /// A kind-specific value in the unit the kind documents (0.0 when unused).
    pub value: f64,
    /// A fixed human-readable text ("" when unused).
    pub detail: &'static str,
}

impl EventRecord {
    /// An event with no code, value or detail.
    pub const fn new(kind: EventKind) -> Self {
        EventRecord {
            kind,
            code: 0,
            value: 0.0,
            detail: "",
        }
    }
}

/// An injected fault began or ended (`/faults`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultRecord {
    /// The fault's position in the scenario's `[[faults]]`, from 1 (the scenario's TOML is in
    /// the recording's metadata).
    pub index: u32,
    /// Its kind, as the scenario writes it (`drop`, `ft_stuck`, ...).
    pub kind: &'static str,
    /// `"start"` or `"end"`.
    pub phase: &'static str,
    /// Frames (or bytes) it had hit by then.
    pub affected: u64,
}

/// One value to record. Each variant goes to one [`Topic`].
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum Record {
    /// To `/ft/measured`.
    FtMeasured(WrenchRecord),
    /// To `/ft/true`.
    FtTrue(WrenchRecord),
    /// To `/cmd/twist`.
    CmdTwist(TwistRecord),
    /// To `/arm/tool_pose`.
    ToolPose(PoseRecord),
    /// To `/arm/tool_twist`.
    ToolTwist(TwistRecord),
    /// To `/arm/joint_state`.
    JointState(JointStateRecord),
    /// To `/policy/terms`.
    PolicyTerms(PolicyTermsRecord),
    /// To `/truth/contact`.
    Contact(ContactRecord),
    /// To `/estimate/contact`.
    ContactEstimate(ContactRecord),
    /// To `/exec/timing`.
    Timing(TimingRecord),
    /// To `/can/rx`.
    CanRx(CanRecord),
    /// To `/can/tx`.
    CanTx(CanRecord),
    /// To `/events`.
    Event(EventRecord),
    /// To `/faults`.
    Fault(FaultRecord),
}

impl Record {
    /// The topic this record is written to.
    pub const fn topic(&self) -> Topic {
        match self {
            Record::FtMeasured(_) => Topic::FtMeasured,
            Record::FtTrue(_) => Topic::FtTrue,
            Record::CmdTwist(_) => Topic::CmdTwist,
            Record::ToolPose(_) => Topic::ToolPose,
            Record::ToolTwist(_) => Topic::ToolTwist,
            Record::JointState(_) => Topic::JointState,
            Record::PolicyTerms(_) => Topic::PolicyTerms,
            Record::Contact(_) => Topic::Contact,
            Record::ContactEstimate(_) => Topic::ContactEstimate,
            Record::Timing(_) => Topic::Timing,
            Record::CanRx(_) => Topic::CanRx,
            Record::CanTx(_) => Topic::CanTx,
            Record::Event(_) => Topic::Events,
            Record::Fault(_) => Topic::Faults,
        }
    }
}

/// A record with the simulated time it belongs to: what travels through the ring.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Stamped {
    pub(crate) time: SimTime,
    pub(crate) record: Record,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topic_all_matches_index_order() {
        for (i, t) in Topic::ALL.iter().enumerate() {
            assert_eq!(t.index(), i, "{t:?}");
        }
        let mut names: Vec<_> = Topic::ALL.iter().map(|t| t.name()).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), Topic::COUNT, "topic names must be unique");
    }

    #[test]
    fn timing_record_clamps_task_list() {
        let t = TimingRecord::new(3, -5, &[1; 12], false);
        assert_eq!(t.tasks().len(), RECORDED_TASKS_MAX);
        let t = TimingRecord::new(3, -5, &[7, 8], true);
        assert_eq!(t.tasks(), &[7, 8]);
    }

    #[test]
    fn pose_from_isometry_keeps_translation_and_unit_quaternion() {
        let iso = Isometry3::new(
            nalgebra::Vector3::new(0.1, -0.2, 0.3),
            nalgebra::Vector3::new(0.0, 0.0, core::f64::consts::FRAC_PI_2),
        );
        let p = PoseRecord::from_isometry(&iso, FrameId::Base);
        assert_eq!(p.position_m, [0.1, -0.2, 0.3]);
        let [x, y, z, w] = p.orientation_xyzw;
        assert!((x * x + y * y + z * z + w * w - 1.0).abs() < 1e-12);
        assert!((z - (core::f64::consts::FRAC_PI_4).sin()).abs() < 1e-12);
    }

    #[test]
    fn record_stays_small_enough_for_a_ring() {
        // A guard against someone adding a big payload by accident.
        assert!(core::mem::size_of::<Stamped>() <= 192);
    }
}
