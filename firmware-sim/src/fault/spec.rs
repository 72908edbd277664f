//! One injected fault as a scenario describes it (`[[faults]]`), and its validation.

use serde::{Deserialize, Serialize};

/// What a fault does. The groups and what each one touches are in the [module
/// docs](crate::fault).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum FaultKind {
    /// Bus: the selected frames are lost.
    Drop,
    /// Bus: the selected frames arrive `delay_ticks` ticks late.
    Delay,
    /// Bus: the selected frames arrive twice.
    Duplicate,
    /// Bus: a selected frame is held back and arrives after the next frame in its direction.
    Reorder,
    /// Bus: `bits` random bits of the selected frames' data are flipped.
    CorruptBits,
    /// Bus: the selected frames carry `dlc` data bytes instead of their own (cut, or padded
    /// with zeros).
    WrongDlc,
    /// Bus: the CRC byte (byte 7) of the selected arm frames is wrong.
    BadCrc,
    /// Bus: the selected arm frames repeat the previous frame's alive counter on their id
    /// (CRC recomputed, so only the counter check can catch them).
    RepeatCounter,
    /// Bus: a babbling node floods `babble_id` with `rate_hz` frames per second of random
    /// data, heard by both sides. At or above the bus's capacity
    /// ([`crate::fault::BUS_FRAMES_PER_S`]) it starves every frame of lower priority (a
    /// higher id): those never get on the bus.
    Babble,
    /// Bus: the device's node is bus-off: it sends and receives nothing.
    BusOff,
    /// Bus: the device's node is error passive: it waits out the suspend-transmission time,
    /// so each of its frames goes out one tick late.
    ErrorPassive,
    /// Bus: error frames destroy the selected frames in transit; CAN retransmits each one, a
    /// tick later.
    ErrorFrames,
    /// Sensor: the F/T output freezes at its last sample, bit for bit.
    FtStuck,
    /// Sensor: a step `value` (N, N m) on the F/T output.
    FtBias,
    /// Sensor: a ramp of `value` per second (N/s, N m/s) on the F/T output.
    FtDrift,
    /// Sensor: the `axes` read their saturation limit.
    FtSaturate,
    /// Sensor: the NETCANOEM answers no request; the FT 300's stream bytes are all lost.
    FtNoReply,
    /// Sensor: the NETCANOEM's calibration-matrix replies carry random bytes.
    FtBadCalibration,
    /// Sensor: each byte of the FT 300's stream is lost with `probability`.
    Ft300ByteLoss,
    /// Sensor: each byte of the FT 300's stream has a random bit flipped with `probability`.
    Ft300Corrupt,
    /// Sensor: the FT 300 leaves stream mode (as a jam of 0xFF bytes from the host makes it);
    /// it streams again only when the host asks.
    Ft300StreamStop,
    /// Arm: a joint's drive reports a fault; the arm enters mode Fault and halts.
    ArmJointFault,
    /// Arm: the emergency stop is pressed; the arm enters mode Fault and halts.
    ArmEstop,
    /// Arm: no status report reaches the host.
    ArmStatusLost,
    /// Arm: every status report repeats the last one before the fault, alive counter and all.
    ArmStatusFrozen,
    /// Arm: every twist is dropped as if the command FIFO were full.
    ArmFifoOverflow,
    /// Arm: the joints' velocity lag is `factor` times slower.
    ArmSlowResponse,
    /// Arm: joint `joint` (1-6) sits on a stop at its present angle, as at its limit.
    ArmJointLimit,
    /// Link: the transport between the device and the controller goes down, and comes back
    /// when the fault ends. In-process nothing travels either way meanwhile; `emulate` closes
    /// its link.
    LinkDisconnect,
    /// Controller host: the controller does not run for `duration_s`.
    HostStall,
    /// Controller host: the controller's clock jumps ahead by `jump_s` and stays ahead.
    ClockJump,
}

/// The group a kind belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultGroup {
    /// Frames on the bus.
    Bus,
    /// The F/T sensor.
    Sensor,
    /// The arm.
    Arm,
    /// The transport link of a real bus.
    Link,
    /// The controller's host.
    Host,
}

impl FaultGroup {
    /// The name `hilbench faults --only` takes (`bus`, `sensor`, `arm`, `link`, `host`).
    pub const fn as_str(self) -> &'static str {
        match self {
            FaultGroup::Bus => "bus",
            FaultGroup::Sensor => "sensor",
            FaultGroup::Arm => "arm",
            FaultGroup::Link => "link",
            FaultGroup::Host => "host",
        }
    }
}

impl FaultKind {
    /// Every kind, grouped as the module docs list them.
    pub const ALL: [FaultKind; 31] = [
        FaultKind::Drop,
        FaultKind::Delay,
        FaultKind::Duplicate,
        FaultKind::Reorder,
        FaultKind::CorruptBits,
        FaultKind::WrongDlc,
        FaultKind::BadCrc,
        FaultKind::RepeatCounter,
        FaultKind::Babble,
        FaultKind::BusOff,
        FaultKind::ErrorPassive,
        FaultKind::ErrorFrames,
        FaultKind::FtStuck,
        FaultKind::FtBias,
        FaultKind::FtDrift,
        FaultKind::FtSaturate,
        FaultKind::FtNoReply,
        FaultKind::FtBadCalibration,
        FaultKind::Ft300ByteLoss,
        FaultKind::Ft300Corrupt,
        FaultKind::Ft300StreamStop,
        FaultKind::ArmJointFault,
        FaultKind::ArmEstop,
        FaultKind::ArmStatusLost,
        FaultKind::ArmStatusFrozen,
        FaultKind::ArmFifoOverflow,
        FaultKind::ArmSlowResponse,
        FaultKind::ArmJointLimit,
        FaultKind::LinkDisconnect,
        FaultKind::HostStall,
        FaultKind::ClockJump,
    ];

    /// The name a scenario writes (`kind = "..."`).
    pub const fn as_str(self) -> &'static str {
        match self {
            FaultKind::Drop => "drop",
            FaultKind::Delay => "delay",
            FaultKind::Duplicate => "duplicate",
            FaultKind::Reorder => "reorder",
            FaultKind::CorruptBits => "corrupt_bits",
            FaultKind::WrongDlc => "wrong_dlc",
            FaultKind::BadCrc => "bad_crc",
            FaultKind::RepeatCounter => "repeat_counter",
            FaultKind::Babble => "babble",
            FaultKind::BusOff => "bus_off",
            FaultKind::ErrorPassive => "error_passive",
            FaultKind::ErrorFrames => "error_frames",
            FaultKind::FtStuck => "ft_stuck",
            FaultKind::FtBias => "ft_bias",
            FaultKind::FtDrift => "ft_drift",
            FaultKind::FtSaturate => "ft_saturate",
            FaultKind::FtNoReply => "ft_no_reply",
            FaultKind::FtBadCalibration => "ft_bad_calibration",
            FaultKind::Ft300ByteLoss => "ft300_byte_loss",
            FaultKind::Ft300Corrupt => "ft300_corrupt",
            FaultKind::Ft300StreamStop => "ft300_stream_stop",
            FaultKind::ArmJointFault => "arm_joint_fault",
            FaultKind::ArmEstop => "arm_estop",
            FaultKind::ArmStatusLost => "arm_status_lost",
            FaultKind::ArmStatusFrozen => "arm_status_frozen",
            FaultKind::ArmFifoOverflow => "arm_fifo_overflow",
            FaultKind::ArmSlowResponse => "arm_slow_response",
            FaultKind::ArmJointLimit => "arm_joint_limit",
            FaultKind::LinkDisconnect => "link_disconnect",
            FaultKind::HostStall => "host_stall",
            FaultKind::ClockJump => "clock_jump",
        }
    }

    /// The kind named `name` (as [`FaultKind::as_str`] writes it).
    pub fn from_name(name: &str) -> Option<FaultKind> {
        FaultKind::ALL.into_iter().find(|k| k.as_str() == name)
    }

    /// Its group.
    pub const fn group(self) -> FaultGroup {
        use FaultKind::*;
        match self {
            Drop | Delay | Duplicate | Reorder | CorruptBits | WrongDlc | BadCrc
            | RepeatCounter | Babble | BusOff | ErrorPassive | ErrorFrames => FaultGroup::Bus,
            FtStuck | FtBias | FtDrift | FtSaturate | FtNoReply | FtBadCalibration
            | Ft300ByteLoss | Ft300Corrupt | Ft300StreamStop => FaultGroup::Sensor,
            ArmJointFault | ArmEstop | ArmStatusLost | ArmStatusFrozen | ArmFifoOverflow
            | ArmSlowResponse | ArmJointLimit => FaultGroup::Arm,
            LinkDisconnect => FaultGroup::Link,
            HostStall | ClockJump => FaultGroup::Host,
        }
    }

    /// True for the kinds that pick frames by `ids`, `direction`, `probability` and `burst`.
    pub const fn selects_frames(self) -> bool {
        use FaultKind::*;
        matches!(
            self,
            Drop | Delay
                | Duplicate
                | Reorder
                | CorruptBits
                | WrongDlc
                | BadCrc
                | RepeatCounter
                | ErrorFrames
        )
    }

    /// The optional keys this kind reads besides the trigger, `duration_s`, `name` and the
    /// expectation; any other key set on it is an error.
    pub const fn keys(self) -> &'static [&'static str] {
        use FaultKind::*;
        const SELECT: &[&str] = &["ids", "direction", "probability", "burst", "count"];
        match self {
            Drop | Duplicate | Reorder | BadCrc | RepeatCounter | ErrorFrames => SELECT,
            Delay => &[
                "ids",
                "direction",
                "probability",
                "burst",
                "count",
                "delay_ticks",
            ],
            CorruptBits => &["ids", "direction", "probability", "burst", "count", "bits"],
            WrongDlc => &["ids", "direction", "probability", "burst", "count", "dlc"],
            Babble => &["babble_id", "rate_hz"],
            FtBias | FtDrift => &["value"],
            FtSaturate => &["axes"],
            Ft300ByteLoss | Ft300Corrupt => &["probability"],
            ArmJointFault => &["joint"],
            ArmJointLimit => &["joint"],
            ArmSlowResponse => &["factor"],
            ClockJump => &["jump_s"],
            _ => &[],
        }
    }
}

impl std::fmt::Display for FaultKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// An event a fault can wait for before it starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Trigger {
    /// The tool first touches the surface (the plant's ground truth).
    Contact,
    /// The tool is first in contact and within 1 deg of the surface normal.
    Aligned,
    /// The policy's lateral gate first closes (below 0.1).
    Gated,
}

impl Trigger {
    /// The name a scenario writes.
    pub const fn as_str(self) -> &'static str {
        match self {
            Trigger::Contact => "contact",
            Trigger::Aligned => "aligned",
            Trigger::Gated => "gated",
        }
    }
}

/// Which way the selected frames travel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Direction {
    /// Both ways (the default).
    #[default]
    Both,
    /// From the controller to the device (requests, commands).
    ToDevice,
    /// From the device to the controller (replies, status).
    ToController,
}

/// What a fault must lead to, judged after the run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Expect {
    /// The run still passes every acceptance criterion, and no supervisor fault latches.
    RideThrough,
    /// The supervisor latches a fault (the one `expect_fault` names, when it does), zero
    /// velocity goes out and the arm stops in time.
    SafeStop,
}

impl Expect {
    /// The name a scenario writes.
    pub const fn as_str(self) -> &'static str {
        match self {
            Expect::RideThrough => "ride_through",
            Expect::SafeStop => "safe_stop",
        }
    }
}

/// An axis of a wrench.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[allow(missing_docs)]
pub enum Axis {
    Fx,
    Fy,
    Fz,
    Tx,
    Ty,
    Tz,
}

impl Axis {
    /// Its index in `[fx fy fz tx ty tz]`.
    pub const fn index(self) -> usize {
        self as usize
    }
}

/// One `[[faults]]` entry of a scenario. Only `kind` is required; which other keys a kind
/// reads is [`FaultKind::keys`], and a key set on a kind that does not read it is an error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultSpec {
    /// What the fault does.
    pub kind: FaultKind,
    /// A label for reports (default: the kind and its position, `drop#1`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// When it starts (s): the run time, or with `on` the delay after that event. Default 0;
    /// in `[0, 3600]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub at_s: Option<f64>,
    /// The event it waits for (`contact`, `aligned` or `gated`); `at_s` then counts from it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub on: Option<Trigger>,
    /// How long it lasts (s); for `host_stall` the stall. Default: to the end of the run
    /// (`host_stall` requires it). In `(0, 3600]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub duration_s: Option<f64>,
    /// Frame kinds: it ends after hitting this many frames. In `[1, 10^9]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub count: Option<u64>,
    /// Frame kinds: the 11-bit ids it picks (default every id).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ids: Option<Vec<u16>>,
    /// Frame kinds: the direction it picks. Default `both`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub direction: Option<Direction>,
    /// Frame kinds and FT 300 bytes: the chance that a frame (a byte) is hit. Default 1; in
    /// `(0, 1]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub probability: Option<f64>,
    /// Frame kinds: once a frame is hit, this many matching frames in a row are (the first
    /// included). Default 1; in `[1, 10^6]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub burst: Option<u32>,
    /// `delay`: ticks each frame is held. Default 5; in `[1, 10^5]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delay_ticks: Option<u32>,
    /// `corrupt_bits`: bits flipped in each frame's data. Default 1; in `[1, 64]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bits: Option<u32>,
    /// `wrong_dlc`: the data length the frames carry. Default 4; in `[0, 8]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dlc: Option<u8>,
    /// `babble`: the id flooded. Default 0x000 (the highest priority); in `[0, 0x7FF]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub babble_id: Option<u16>,
    /// `babble`: frames per second. Default 2000; in `[1, 20000]` (a 1 Mbit/s bus carries at
    /// most about 17 000 8-byte frames a second).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rate_hz: Option<f64>,
    /// `ft_bias`: the step; `ft_drift`: the rate per second. `[fx, fy, fz, tx, ty, tz]` in N
    /// and N m (per s); each within `[-10^4, 10^4]`. Required.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub value: Option<[f64; 6]>,
    /// `ft_saturate`: the axes that saturate. Default `["fz"]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub axes: Option<Vec<Axis>>,
    /// `arm_joint_fault`, `arm_joint_limit`: the joint, 1-6. Default 2.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joint: Option<u8>,
    /// `arm_slow_response`: how many times slower the velocity lag is. Default 4; in
    /// `(1, 100]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub factor: Option<f64>,
    /// `clock_jump`: how far the controller's clock jumps ahead (s). Required; in
    /// `(0, 3600]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub jump_s: Option<f64>,
    /// What the fault must lead to (default: nothing expected; the run is judged as
    /// without it, so a latched fault fails `no_faults`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expect: Option<Expect>,
    /// With `expect = "safe_stop"`: the supervisor fault that must latch, by name
    /// (`ft_stale`, `arm_lost`, ...; default any).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expect_fault: Option<String>,
}

/// A fault entry that cannot be used: the key (within the entry) and what is wrong.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{key}: {message}")]
pub struct SpecError {
    /// The key of the entry the problem is about (`kind` for a problem of the whole entry).
    pub key: &'static str,
    /// What is wrong and what is allowed.
    pub message: String,
}

fn bad(key: &'static str, message: impl Into<String>) -> SpecError {
    SpecError {
        key,
        message: message.into(),
    }
}

fn range(key: &'static str, v: f64, lo: f64, hi: f64, lo_open: bool) -> Result<(), SpecError> {
    let ok = v.is_finite() && v <= hi && if lo_open { v > lo } else { v >= lo };
    if ok {
        return Ok(());
    }
    let l = if lo_open { "(" } else { "[" };
    Err(bad(
        key,
        format!("{v} is out of bounds: allowed {l}{lo}, {hi}]"),
    ))
}

impl FaultSpec {
    /// A fault of `kind` with every other key at its default.
    pub fn new(kind: FaultKind) -> FaultSpec {
        FaultSpec {
            kind,
            name: None,
            at_s: None,
            on: None,
            duration_s: None,
            count: None,
            ids: None,
            direction: None,
            probability: None,
            burst: None,
            delay_ticks: None,
            bits: None,
            dlc: None,
            babble_id: None,
            rate_hz: None,
            value: None,
            axes: None,
            joint: None,
            factor: None,
            jump_s: None,
            expect: None,
            expect_fault: None,
        }
    }

    /// The keys set on this entry that only some kinds read, with whether each is set.
    fn kind_keys(&self) -> [(&'static str, bool); 16] {
        [
            ("count", self.count.is_some()),
            ("ids", self.ids.is_some()),
            ("direction", self.direction.is_some()),
            ("probability", self.probability.is_some()),
            ("burst", self.burst.is_some()),
            ("delay_ticks", self.delay_ticks.is_some()),
            ("bits", self.bits.is_some()),
            ("dlc", self.dlc.is_some()),
            ("babble_id", self.babble_id.is_some()),
            ("rate_hz", self.rate_hz.is_some()),
            ("value", self.value.is_some()),
            ("axes", self.axes.is_some()),
            ("joint", self.joint.is_some()),
            ("factor", self.factor.is_some()),
            ("jump_s", self.jump_s.is_some()),
            ("expect_fault", self.expect_fault.is_some()),
        ]
    }

    /// Every bound, and that each key set is one the kind reads. `ft300` says whether the
    /// scenario's sensor is the FT 300 (the sensor kinds that name one sensor need it).
    pub fn validate(&self, ft300: bool) -> Result<(), SpecError> {
        let k = self.kind;
        for (key, set) in self.kind_keys() {
            if set && key != "expect_fault" && !k.keys().contains(&key) {
                let reads = if k.keys().is_empty() {
                    "none".to_string()
                } else {
                    k.keys().join(", ")
                };
                return Err(bad(
                    key,
                    format!(
                        "`{key}` does not apply to kind `{k}`; besides at_s, on, duration_s, \
                         name and expect it reads: {reads}"
                    ),
                ));
            }
        }
        if let Some(t) = self.at_s {
            range("at_s", t, 0.0, 3600.0, false)?;
        }
        if let Some(d) = self.duration_s {
            range("duration_s", d, 0.0, 3600.0, true)?;
        }
        if k == FaultKind::HostStall && self.duration_s.is_none() {
            return Err(bad(
                "duration_s",
                "a `host_stall` needs `duration_s`, the length of the stall (s)",
            ));
        }
        if let Some(n) = self.count {
            range("count", n as f64, 1.0, 1e9, false)?;
        }
        if let Some(ids) = &self.ids {
            if ids.is_empty() {
                return Err(bad(
                    "ids",
                    "an empty list picks no frame: list ids, or leave `ids` out to pick every id",
                ));
            }
            if let Some(id) = ids.iter().find(|&&id| id > 0x7FF) {
                return Err(bad(
                    "ids",
                    format!("{id:#x} is not an 11-bit id (0x000-0x7FF)"),
                ));
            }
            if matches!(k, FaultKind::BadCrc | FaultKind::RepeatCounter) {
                if let Some(id) = ids.iter().find(|&&id| !crate::arm::proto::is_arm_id(id)) {
                    return Err(bad(
                        "ids",
                        format!(
                            "{id:#x} is not an arm id: `{k}` acts on the arm's CRC and alive \
                             counter, which only arm frames (0x100-0x10F, 0x180-0x18F) carry"
                        ),
                    ));
                }
            }
        }
        if let Some(p) = self.probability {
            range("probability", p, 0.0, 1.0, true)?;
        }
        if let Some(b) = self.burst {
            range("burst", f64::from(b), 1.0, 1e6, false)?;
        }
        if let Some(d) = self.delay_ticks {
            range("delay_ticks", f64::from(d), 1.0, 1e5, false)?;
        }
        if let Some(b) = self.bits {
            range("bits", f64::from(b), 1.0, 64.0, false)?;
        }
        if let Some(d) = self.dlc {
            range("dlc", f64::from(d), 0.0, 8.0, false)?;
        }
        if let Some(id) = self.babble_id {
            range("babble_id", f64::from(id), 0.0, 2047.0, false)?;
        }
        if let Some(r) = self.rate_hz {
            range("rate_hz", r, 1.0, 20_000.0, false)?;
        }
        match (k, self.value) {
            (FaultKind::FtBias | FaultKind::FtDrift, None) => {
                return Err(bad(
                    "value",
                    format!(
                        "`{k}` needs `value = [fx, fy, fz, tx, ty, tz]` (N, N m{})",
                        if k == FaultKind::FtDrift {
                            " per s"
                        } else {
                            ""
                        }
                    ),
                ));
            }
            (_, Some(v)) => {
                for x in v {
                    range("value", x, -1e4, 1e4, false)?;
                }
            }
            _ => {}
        }
        if let Some(a) = &self.axes {
            if a.is_empty() {
                return Err(bad(
                    "axes",
                    "name at least one axis: fx, fy, fz, tx, ty or tz",
                ));
            }
        }
        if let Some(j) = self.joint {
            range("joint", f64::from(j), 1.0, 6.0, false)?;
        }
        if let Some(f) = self.factor {
            range("factor", f, 1.0, 100.0, true)?;
        }
        match (k, self.jump_s) {
            (FaultKind::ClockJump, None) => {
                return Err(bad(
                    "jump_s",
                    "a `clock_jump` needs `jump_s`, how far the clock jumps (s)",
                ));
            }
            (_, Some(j)) => range("jump_s", j, 0.0, 3600.0, true)?,
            _ => {}
        }
        let ft300_only = matches!(
            k,
            FaultKind::Ft300ByteLoss | FaultKind::Ft300Corrupt | FaultKind::Ft300StreamStop
        );
        if ft300_only && !ft300 {
            return Err(bad(
                "kind",
                format!(
                    "`{k}` acts on the FT 300's serial stream, and this scenario's sensor is the \
                     NETCANOEM: set `[controller] sensor = \"ft300\"`, or use the CAN kinds"
                ),
            ));
        }
        if k == FaultKind::FtBadCalibration && ft300 {
            return Err(bad(
                "kind",
                "`ft_bad_calibration` acts on the NETCANOEM's calibration replies, and this \
                 scenario's sensor is the FT 300",
            ));
        }
        if self.expect_fault.is_some() && self.expect != Some(Expect::SafeStop) {
            return Err(bad(
                "expect_fault",
                "`expect_fault` names the fault a safe stop latches: set `expect = \"safe_stop\"` too",
            ));
        }
        if let Some(name) = &self.name {
            if name.is_empty() || name.len() > 64 || name.chars().any(char::is_control) {
                return Err(bad("name", "a name is 1-64 printable characters"));
            }
        }
        Ok(())
    }

    /// The label for reports: `name`, or the kind and its 1-based position (`drop#1`).
    pub fn label(&self, index: usize) -> String {
        self.name
            .clone()
            .unwrap_or_else(|| format!("{}#{}", self.kind, index + 1))
    }

    /// The trigger in words: `at 2 s`, `contact + 0.5 s`.
    pub fn trigger_text(&self) -> String {
        let at = self.at_s.unwrap_or(0.0);
        match self.on {
            None => format!("at {at} s"),
            Some(t) => format!("{} + {at} s", t.as_str()),
        }
    }
}
