//! Fault injection on the device side: what a scenario's `[[faults]]` do to the frames, the
//! bytes, the sensor and the arm, sans-IO like the rest of this crate.
//!
//! An [`Injector`] sits between the [`Rig`] and whatever carries its frames (the in-process
//! bus, or a real bus in `hilbench emulate`), as a fault-insertion unit sits in front of a
//! device on a real bench. Per tick, the caller:
//!
//! 1. calls [`Injector::update`] with the time and the [`Events`] seen so far: faults whose
//!    trigger has come start, faults whose duration is over end, and the sensor and arm
//!    faults are set in the rig;
//! 2. passes every frame bound for the rig through [`Injector::to_device`] and every frame
//!    the rig sends through [`Injector::to_controller`], and the FT 300's bytes through
//!    [`Injector::serial_to_controller`];
//! 3. calls [`Injector::release`] for the frames that come due now (delayed, retransmitted,
//!    reordered, a babbling node's);
//! 4. drains [`Injector::drain_log`] into the recording (`/faults`).
//!
//! The controller-host faults (`host_stall`, `clock_jump`) are scheduled here but carried
//! out by the caller, which owns the controller: [`Injector::host_stalled`] and
//! [`Injector::clock_offset_ns`]. `link_disconnect` is silence in both directions here;
//! a caller with a real link also closes it while [`Injector::link_down`] says so.
//!
//! | group | kinds |
//! |---|---|
//! | bus | `drop`, `delay`, `duplicate`, `reorder`, `corrupt_bits`, `wrong_dlc`, `bad_crc`, `repeat_counter`, `babble`, `bus_off`, `error_passive`, `error_frames` |
//! | sensor | `ft_stuck`, `ft_bias`, `ft_drift`, `ft_saturate`, `ft_no_reply`, `ft_bad_calibration`, `ft300_byte_loss`, `ft300_corrupt`, `ft300_stream_stop` |
//! | arm | `arm_joint_fault`, `arm_estop`, `arm_status_lost`, `arm_status_frozen`, `arm_fifo_overflow`, `arm_slow_response`, `arm_joint_limit` |
//! | link | `link_disconnect` |
//! | host | `host_stall`, `clock_jump` |
//!
//! Randomness (which frames a probability picks, which bits flip) comes from the run's seed,
//! one stream per fault, so a run with faults is as reproducible as one without, and adding a
//! fault does not change what the others draw.

mod spec;

pub use spec::{Axis, Direction, Expect, FaultGroup, FaultKind, FaultSpec, SpecError, Trigger};

use crate::arm::proto;
use crate::ft::netcanoem;
use crate::ft::sensor::ValueFault;
use crate::{CanFrame, Rig, Rng, SimTime};

/// What happened so far in the run, for the triggers ([`Trigger`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Events {
    /// The tool is in contact now.
    pub contact: bool,
    /// The tool is in contact and within 1 deg of the normal now.
    pub aligned: bool,
    /// The policy's gate is closed now.
    pub gated: bool,
}

/// What the injector needs to know about the run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Context {
    /// The base tick (ns): `delay_ticks` and retransmissions count in it.
    pub tick_ns: u64,
    /// The scenario's sensor is the FT 300.
    pub ft300: bool,
}

/// Start or end of a fault, for the recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// The fault began.
    Start,
    /// The fault ended (its duration or count ran out).
    End,
}

impl Phase {
    /// `"start"` or `"end"`.
    pub const fn as_str(self) -> &'static str {
        match self {
            Phase::Start => "start",
            Phase::End => "end",
        }
    }
}

/// One line of the fault log: a fault began or ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LogEntry {
    /// The fault's position in the scenario's `[[faults]]`, from 0.
    pub index: usize,
    /// Its kind.
    pub kind: FaultKind,
    /// Start or end.
    pub phase: Phase,
    /// When.
    pub at: SimTime,
    /// Frames (or bytes) it had hit by then.
    pub affected: u64,
}

/// What one fault did over the run.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    /// The fault's position in `[[faults]]`, from 0.
    pub index: usize,
    /// Its kind.
    pub kind: FaultKind,
    /// When it began (`None`: its trigger never came).
    pub started_at: Option<SimTime>,
    /// When it ended (`None`: it was still on at the end).
    pub ended_at: Option<SimTime>,
    /// Frames (or bytes) it hit: dropped, delayed, corrupted, ...
    pub affected: u64,
}

/// A fault entry with the run-time state of one fault.
#[derive(Debug, Clone)]
struct Slot {
    spec: FaultSpec,
    rng: Rng,
    event_at: Option<SimTime>,
    started_at: Option<SimTime>,
    ended_at: Option<SimTime>,
    affected: u64,
    burst_left: u32,
    /// `reorder`: the frame held back, with the tick it was held in.
    held: Option<(CanFrame, SimTime, Way)>,
    /// `babble`: frames owed, as a fraction carried between ticks.
    babble_debt: f64,
    /// `arm_slow_response`: the time constant to restore.
    saved_tau_s: Option<f64>,
}

impl Slot {
    fn active(&self) -> bool {
        self.started_at.is_some() && self.ended_at.is_none()
    }
}

/// Which way a frame is going.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Way {
    ToDevice,
    ToController,
}

impl Way {
    /// The one of the two output lists this way goes to.
    fn pick<'a>(
        self,
        to_device: &'a mut Vec<CanFrame>,
        to_controller: &'a mut Vec<CanFrame>,
    ) -> &'a mut Vec<CanFrame> {
        match self {
            Way::ToDevice => to_device,
            Way::ToController => to_controller,
        }
    }
}

/// A frame held back until `at`, to continue through the faults from `next`.
#[derive(Debug, Clone, Copy)]
struct Held {
    at: SimTime,
    way: Way,
    frame: CanFrame,
    next: usize,
}

/// Frames a second a 1 Mbit/s CAN bus carries at most: an 8-byte standard data frame is
/// 111 bits before stuffing plus 3 bits of interframe space, about 114 bits (a calculation
/// from the frame format, not a measurement).
pub const BUS_FRAMES_PER_S: f64 = 1e6 / 114.0;

/// The random stream of fault `index` (one per fault, apart from the rig's own streams).
const STREAM_FAULTS: u64 = 0x4641_554C_5400_0000;

/// The device side's fault layer. See the module docs.
#[derive(Debug, Clone)]
pub struct Injector {
    slots: Vec<Slot>,
    ctx: Context,
    now: SimTime,
    held: Vec<Held>,
    /// The held frames that came due, reused every tick so releasing allocates nothing once
    /// it has grown to the most frames held at once.
    due: Vec<Held>,
    log: Vec<LogEntry>,
    /// The last frame seen on each arm id (`0x100..=0x10F`, then `0x180..=0x18F`).
    last_arm: [Option<CanFrame>; 32],
    /// The status frames `arm_status_frozen` repeats, per status id.
    frozen: [Option<CanFrame>; 16],
    ft_ids: (u16, u16),
}

fn arm_slot(id: u16) -> Option<usize> {
    match id {
        proto::COMMAND_ID_FIRST..=proto::COMMAND_ID_LAST => {
            Some(usize::from(id - proto::COMMAND_ID_FIRST))
        }
        proto::STATUS_ID_FIRST..=proto::STATUS_ID_LAST => {
            Some(16 + usize::from(id - proto::STATUS_ID_FIRST))
        }
        _ => None,
    }
}

fn is_status(id: u16) -> bool {
    (proto::STATUS_ID_FIRST..=proto::STATUS_ID_LAST).contains(&id)
}

impl Injector {
    /// An injector for `specs` (validated with [`FaultSpec::validate`]; an invalid one is an
    /// error naming its position), drawing from `seed`.
    pub fn new(
        specs: &[FaultSpec],
        seed: u64,
        ctx: Context,
    ) -> Result<Injector, (usize, SpecError)> {
        for (i, s) in specs.iter().enumerate() {
            s.validate(ctx.ft300).map_err(|e| (i, e))?;
        }
        let slots = specs
            .iter()
            .enumerate()
            .map(|(i, spec)| Slot {
                spec: spec.clone(),
                rng: Rng::fork(seed, STREAM_FAULTS + i as u64),
                event_at: None,
                started_at: None,
                ended_at: None,
                affected: 0,
                burst_left: 0,
                held: None,
                babble_debt: 0.0,
                saved_tau_s: None,
            })
            .collect();
        Ok(Injector {
            slots,
            ctx: Context {
                tick_ns: ctx.tick_ns.max(1),
                ..ctx
            },
            now: SimTime::ZERO,
            held: Vec::new(),
            due: Vec::new(),
            log: Vec::new(),
            last_arm: [None; 32],
            frozen: [None; 16],
            ft_ids: (0x200, 0x20F),
        })
    }

    /// True when there is no fault to inject.
    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }

    /// Starts the faults whose trigger has come and ends those whose time is up, setting the
    /// sensor and arm faults in `rig`. Call once per tick, before the frames.
    pub fn update(&mut self, now: SimTime, events: Events, rig: &mut Rig) {
        self.now = now;
        self.ft_ids = rig.ft_ids();
        for i in 0..self.slots.len() {
            let s = &mut self.slots[i];
            if s.ended_at.is_some() {
                continue;
            }
            if s.started_at.is_none() {
                let base = match s.spec.on {
                    None => Some(SimTime::ZERO),
                    Some(t) => {
                        let seen = match t {
                            Trigger::Contact => events.contact,
                            Trigger::Aligned => events.aligned,
                            Trigger::Gated => events.gated,
                        };
                        if seen && s.event_at.is_none() {
                            s.event_at = Some(now);
                        }
                        s.event_at
                    }
                };
                let Some(base) = base else { continue };
                let start = base.as_nanos() + (s.spec.at_s.unwrap_or(0.0) * 1e9).round() as u64;
                if now.as_nanos() >= start {
                    s.started_at = Some(now);
                    self.begin(i, rig);
                }
            }
            let s = &self.slots[i];
            if let (Some(t0), Some(d)) = (s.started_at, s.spec.duration_s) {
                let end = t0.as_nanos() + (d * 1e9).round() as u64;
                if now.as_nanos() >= end {
                    self.finish(i, rig);
                }
            }
        }
    }

    /// What a fault does to the rig when it begins.
    fn begin(&mut self, i: usize, rig: &mut Rig) {
        let s = &mut self.slots[i];
        let spec = &s.spec;
        match spec.kind {
            FaultKind::FtStuck => rig.set_sensor_fault(Some(ValueFault::Stuck)),
            FaultKind::FtBias => {
                rig.set_sensor_fault(Some(ValueFault::Bias(spec.value.unwrap_or_default())))
            }
            FaultKind::FtDrift => rig.set_sensor_fault(Some(ValueFault::Drift {
                rate: spec.value.unwrap_or_default(),
            })),
            FaultKind::FtSaturate => {
                let mut mask = [false; 6];
                for a in spec.axes.as_deref().unwrap_or(&[Axis::Fz]) {
                    mask[a.index()] = true;
                }
                rig.set_sensor_fault(Some(ValueFault::Saturate(mask)));
            }
            FaultKind::Ft300StreamStop => {
                if let Some(ft) = rig.ft300_mut() {
                    // A jam longer than any the firmware can be configured to need.
                    ft.handle_rx(self.now, &[0xFF; 64]);
                    s.affected += 1;
                }
            }
            FaultKind::ArmJointFault => rig.arm_mut().inject_fault(proto::Faults::JOINT),
            FaultKind::ArmEstop => rig.arm_mut().inject_fault(proto::Faults::ESTOP),
            FaultKind::ArmFifoOverflow => rig.arm_mut().set_refuse_twists(true),
            FaultKind::ArmSlowResponse => {
                let plant = rig.arm_mut().plant_mut();
                let tau = plant.time_constant_s();
                s.saved_tau_s = Some(tau);
                plant.set_time_constant_s(tau * spec.factor.unwrap_or(4.0));
            }
            FaultKind::ArmJointLimit => {
                let j = usize::from(spec.joint.unwrap_or(2)) - 1;
                rig.arm_mut().plant_mut().hold_joint(Some(j));
            }
            FaultKind::ArmStatusFrozen => {
                self.frozen.copy_from_slice(&self.last_arm[16..]);
            }
            _ => {}
        }
        let s = &self.slots[i];
        self.log.push(LogEntry {
            index: i,
            kind: s.spec.kind,
            phase: Phase::Start,
            at: self.now,
            affected: s.affected,
        });
    }

    /// What a fault undoes when it ends.
    fn finish(&mut self, i: usize, rig: &mut Rig) {
        let now = self.now;
        let s = &mut self.slots[i];
        s.ended_at = Some(now);
        match s.spec.kind {
            FaultKind::FtStuck | FaultKind::FtBias | FaultKind::FtDrift | FaultKind::FtSaturate => {
                rig.set_sensor_fault(None)
            }
            FaultKind::ArmFifoOverflow => rig.arm_mut().set_refuse_twists(false),
            FaultKind::ArmSlowResponse => {
                if let Some(tau) = s.saved_tau_s.take() {
                    rig.arm_mut().plant_mut().set_time_constant_s(tau);
                }
            }
            FaultKind::ArmJointLimit => rig.arm_mut().plant_mut().hold_joint(None),
            _ => {}
        }
        if let Some((frame, _, way)) = s.held.take() {
            let next = i + 1;
            self.held.push(Held {
                at: now,
                way,
                frame,
                next,
            });
        }
        let s = &self.slots[i];
        self.log.push(LogEntry {
            index: i,
            kind: s.spec.kind,
            phase: Phase::End,
            at: now,
            affected: s.affected,
        });
    }

    /// A frame from the controller on its way to the rig: what reaches the rig now is
    /// appended to `out` (nothing, the frame, a changed frame, or two copies).
    pub fn to_device(&mut self, frame: CanFrame, out: &mut Vec<CanFrame>) {
        self.pass(Way::ToDevice, frame, 0, out);
    }

    /// A frame from the rig on its way to the controller: what goes out now is appended to
    /// `out`.
    pub fn to_controller(&mut self, frame: CanFrame, out: &mut Vec<CanFrame>) {
        if let Some(k) = frame.standard_id().and_then(arm_slot) {
            if k >= 16 && !self.frozen_now() {
                self.last_arm[k] = Some(frame);
            }
        }
        self.pass(Way::ToController, frame, 0, out);
    }

    fn frozen_now(&self) -> bool {
        self.slots
            .iter()
            .any(|s| s.active() && s.spec.kind == FaultKind::ArmStatusFrozen)
    }

    /// Whether fault `i` picks `frame` going `way` (and draws its chance).
    fn picks(&mut self, i: usize, way: Way, frame: &CanFrame) -> bool {
        let s = &mut self.slots[i];
        let spec = &s.spec;
        let dir_ok = match spec.direction.unwrap_or_default() {
            Direction::Both => true,
            Direction::ToDevice => way == Way::ToDevice,
            Direction::ToController => way == Way::ToController,
        };
        let id = frame.standard_id();
        let id_ok = match (&spec.ids, id) {
            (None, _) => true,
            (Some(ids), Some(id)) => ids.contains(&id),
            (Some(_), None) => false,
        };
        let arm_only = matches!(spec.kind, FaultKind::BadCrc | FaultKind::RepeatCounter);
        let arm_ok = !arm_only || (id.is_some_and(proto::is_arm_id) && frame.dlc() == 8);
        if !(dir_ok && id_ok && arm_ok) {
            return false;
        }
        if s.burst_left > 0 {
            s.burst_left -= 1;
            return true;
        }
        let p = spec.probability.unwrap_or(1.0);
        if p >= 1.0 || s.rng.uniform() < p {
            s.burst_left = spec.burst.unwrap_or(1) - 1;
            return true;
        }
        false
    }

    /// Takes `frame` through faults `from..` (in scenario order), appending what comes out now
    /// to `out` and holding back what comes later.
    fn pass(&mut self, way: Way, frame: CanFrame, from: usize, out: &mut Vec<CanFrame>) {
        let mut frame = frame;
        let id = frame.standard_id();
        for i in from..self.slots.len() {
            if !self.slots[i].active() {
                continue;
            }
            let kind = self.slots[i].spec.kind;
            let tick = self.ctx.tick_ns;
            let later =
                |ticks: u64, now: SimTime| SimTime::from_nanos(now.as_nanos() + ticks * tick);
            // The kinds that act on every frame of a side, whatever the selection keys.
            match kind {
                FaultKind::BusOff | FaultKind::LinkDisconnect => {
                    self.hit(i);
                    return;
                }
                FaultKind::Babble => {
                    // A babbler that fills the bus wins every arbitration against a frame
                    // of lower priority (a higher id): that frame never gets on the bus.
                    let spec = &self.slots[i].spec;
                    let full = spec.rate_hz.unwrap_or(2000.0) >= BUS_FRAMES_PER_S;
                    if full && id.is_some_and(|id| id > spec.babble_id.unwrap_or(0)) {
                        self.hit(i);
                        return;
                    }
                    continue;
                }
                FaultKind::ErrorPassive if way == Way::ToController => {
                    self.hit(i);
                    let at = later(1, self.now);
                    self.held.push(Held {
                        at,
                        way,
                        frame,
                        next: i + 1,
                    });
                    return;
                }
                FaultKind::FtNoReply
                    if way == Way::ToController
                        && id.is_some_and(|id| (self.ft_ids.0..=self.ft_ids.1).contains(&id)) =>
                {
                    self.hit(i);
                    return;
                }
                FaultKind::FtBadCalibration if way == Way::ToController => {
                    let matrix = [
                        netcanoem::Opcode::ReadMatrixA,
                        netcanoem::Opcode::ReadMatrixB,
                        netcanoem::Opcode::ReadMatrixC,
                    ];
                    let base = (self.ft_ids.0 >> 4) as u8;
                    if id.is_some_and(|id| {
                        matrix.iter().any(|&op| netcanoem::can_id(base, op) == id)
                    }) {
                        let s = &mut self.slots[i];
                        let mut d = [0u8; 8];
                        for b in d.iter_mut() {
                            *b = s.rng.next_u64() as u8;
                        }
                        if let Some(f) = CanFrame::new(frame.id(), &d[..frame.dlc()]) {
                            frame = f;
                        }
                        self.hit(i);
                    }
                    continue;
                }
                FaultKind::ArmStatusLost
                    if way == Way::ToController && id.is_some_and(is_status) =>
                {
                    self.hit(i);
                    return;
                }
                FaultKind::ArmStatusFrozen if way == Way::ToController => {
                    if let Some(k) = id
                        .filter(|&id| is_status(id))
                        .map(|id| usize::from(id - proto::STATUS_ID_FIRST))
                    {
                        if let Some(f) = self.frozen[k] {
                            frame = f;
                            self.hit(i);
                        }
                    }
                    continue;
                }
                _ => {}
            }
            if !kind.selects_frames() || !self.picks(i, way, &frame) {
                continue;
            }
            self.hit(i);
            match kind {
                FaultKind::Drop => return,
                FaultKind::Delay => {
                    let ticks = u64::from(self.slots[i].spec.delay_ticks.unwrap_or(5));
                    let at = later(ticks, self.now);
                    self.held.push(Held {
                        at,
                        way,
                        frame,
                        next: i + 1,
                    });
                    return;
                }
                FaultKind::ErrorFrames => {
                    let at = later(1, self.now);
                    self.held.push(Held {
                        at,
                        way,
                        frame,
                        next: i + 1,
                    });
                    return;
                }
                FaultKind::Duplicate => {
                    self.pass(way, frame, i + 1, out);
                    self.pass(way, frame, i + 1, out);
                    return;
                }
                FaultKind::Reorder => {
                    match self.slots[i].held.take() {
                        Some((first, _, w)) if w == way => {
                            // This frame overtakes the one held back.
                            self.pass(way, frame, i + 1, out);
                            self.pass(way, first, i + 1, out);
                        }
                        other => {
                            if let Some((f, _, w)) = other {
                                self.pass(w, f, i + 1, out);
                            }
                            self.slots[i].held = Some((frame, self.now, way));
                        }
                    }
                    return;
                }
                FaultKind::CorruptBits => {
                    let bits = self.slots[i].spec.bits.unwrap_or(1);
                    let n = frame.dlc();
                    if n > 0 {
                        let mut d = [0u8; 8];
                        d[..n].copy_from_slice(frame.data());
                        let s = &mut self.slots[i];
                        for _ in 0..bits {
                            let bit = (s.rng.next_u64() % (8 * n as u64)) as usize;
                            d[bit / 8] ^= 1 << (bit % 8);
                        }
                        if let Some(f) = CanFrame::new(frame.id(), &d[..n]) {
                            frame = f;
                        }
                    }
                }
                FaultKind::WrongDlc => {
                    let dlc = usize::from(self.slots[i].spec.dlc.unwrap_or(4));
                    let mut d = [0u8; 8];
                    let n = frame.dlc().min(dlc);
                    d[..n].copy_from_slice(&frame.data()[..n]);
                    if let Some(f) = CanFrame::new(frame.id(), &d[..dlc]) {
                        frame = f;
                    }
                }
                FaultKind::BadCrc => {
                    let mut d = [0u8; 8];
                    d.copy_from_slice(frame.data());
                    let s = &mut self.slots[i];
                    d[7] ^= (s.rng.next_u64() % 255 + 1) as u8;
                    if let Some(f) = CanFrame::new(frame.id(), &d) {
                        frame = f;
                    }
                }
                FaultKind::RepeatCounter => {
                    let (Some(id), Some(k)) = (id, id.and_then(arm_slot)) else {
                        continue;
                    };
                    let prev = self.last_arm[k].map(|f| f.data()[6] & 0x0F);
                    if let Some(c) = prev {
                        let mut d = [0u8; 8];
                        d.copy_from_slice(frame.data());
                        d[6] = (d[6] & 0xF0) | c;
                        d[7] = proto::frame_crc(id, &d[..7]);
                        if let Some(f) = CanFrame::new(frame.id(), &d) {
                            frame = f;
                        }
                    }
                }
                _ => {}
            }
        }
        if way == Way::ToDevice {
            if let Some(k) = id.and_then(arm_slot) {
                self.last_arm[k] = Some(frame);
            }
        }
        out.push(frame);
    }

    fn hit(&mut self, i: usize) {
        let s = &mut self.slots[i];
        s.affected += 1;
        if s.spec.count.is_some_and(|n| s.affected >= n) && s.ended_at.is_none() {
            s.ended_at = Some(self.now);
            let entry = LogEntry {
                index: i,
                kind: s.spec.kind,
                phase: Phase::End,
                at: self.now,
                affected: s.affected,
            };
            self.log.push(entry);
        }
    }

    /// The frames that come due at the present tick: delayed and retransmitted ones, a
    /// reordered frame nothing overtook within a tick, and a babbling node's frames.
    /// Frames for the rig go to `to_device`, frames for the controller to `to_controller`.
    pub fn release(&mut self, to_device: &mut Vec<CanFrame>, to_controller: &mut Vec<CanFrame>) {
        let now = self.now;
        let mut due = std::mem::take(&mut self.due);
        due.clear();
        due.extend(self.held.iter().filter(|h| h.at <= now).copied());
        self.held.retain(|h| h.at > now);
        for h in &due {
            self.pass(h.way, h.frame, h.next, h.way.pick(to_device, to_controller));
        }
        self.due = due;
        for i in 0..self.slots.len() {
            let s = &mut self.slots[i];
            if let Some((f, t, w)) = s.held {
                if t < now || s.ended_at.is_some() {
                    s.held = None;
                    self.pass(w, f, i + 1, w.pick(to_device, to_controller));
                }
            }
            let s = &mut self.slots[i];
            if s.active() && s.spec.kind == FaultKind::Babble {
                let tick_s = self.ctx.tick_ns as f64 * 1e-9;
                s.babble_debt += s.spec.rate_hz.unwrap_or(2000.0) * tick_s;
                let id = s.spec.babble_id.unwrap_or(0);
                while s.babble_debt >= 1.0 {
                    s.babble_debt -= 1.0;
                    let mut d = [0u8; 8];
                    let r = s.rng.next_u64().to_le_bytes();
                    d.copy_from_slice(&r);
                    if let Some(f) = CanFrame::standard(id, &d) {
                        to_device.push(f);
                        to_controller.push(f);
                        s.affected += 1;
                    }
                }
            }
        }
    }

    /// The FT 300's bytes on their way to the host: lost or corrupted in place by the active
    /// sensor faults. The bytes that go on are moved to the front of `bytes`; returns how
    /// many there are. Allocates nothing.
    pub fn serial_to_controller(&mut self, bytes: &mut [u8]) -> usize {
        let mut n = bytes.len();
        for s in self.slots.iter_mut().filter(|s| s.active()) {
            match s.spec.kind {
                FaultKind::FtNoReply | FaultKind::BusOff | FaultKind::LinkDisconnect => {
                    s.affected += n as u64;
                    n = 0;
                }
                FaultKind::Ft300ByteLoss => {
                    let p = s.spec.probability.unwrap_or(1.0);
                    let mut kept = 0;
                    for k in 0..n {
                        if p >= 1.0 || s.rng.uniform() < p {
                            s.affected += 1;
                        } else {
                            bytes[kept] = bytes[k];
                            kept += 1;
                        }
                    }
                    n = kept;
                }
                FaultKind::Ft300Corrupt => {
                    let p = s.spec.probability.unwrap_or(1.0);
                    for b in bytes[..n].iter_mut() {
                        if p >= 1.0 || s.rng.uniform() < p {
                            *b ^= 1 << (s.rng.next_u64() % 8);
                            s.affected += 1;
                        }
                    }
                }
                _ => {}
            }
        }
        n
    }

    /// True while a `host_stall` is on: the caller does not run the controller.
    pub fn host_stalled(&self) -> bool {
        self.slots
            .iter()
            .any(|s| s.active() && s.spec.kind == FaultKind::HostStall)
    }

    /// How far ahead the controller's clock is (ns): the sum of the `clock_jump`s so far.
    pub fn clock_offset_ns(&self) -> u64 {
        self.slots
            .iter()
            .filter(|s| s.started_at.is_some() && s.spec.kind == FaultKind::ClockJump)
            .map(|s| (s.spec.jump_s.unwrap_or(0.0) * 1e9).round() as u64)
            .sum()
    }

    /// True while a `link_disconnect` (or a `bus_off`) is on.
    pub fn link_down(&self) -> bool {
        self.slots.iter().any(|s| {
            s.active() && matches!(s.spec.kind, FaultKind::LinkDisconnect | FaultKind::BusOff)
        })
    }

    /// The starts and ends since the last call, in order.
    pub fn drain_log(&mut self) -> std::vec::Drain<'_, LogEntry> {
        self.log.drain(..)
    }

    /// What each fault did so far.
    pub fn outcomes(&self) -> Vec<Outcome> {
        self.slots
            .iter()
            .enumerate()
            .map(|(index, s)| Outcome {
                index,
                kind: s.spec.kind,
                started_at: s.started_at,
                ended_at: s.ended_at,
                affected: s.affected,
            })
            .collect()
    }

    /// The faults, as given.
    pub fn specs(&self) -> impl Iterator<Item = &FaultSpec> {
        self.slots.iter().map(|s| &s.spec)
    }

    /// Frames the faults changed so that a receiver must refuse them (corrupted bits, a
    /// wrong DLC, a bad CRC, a repeated counter, a duplicate or a late frame whose counter is
    /// stale, a babbler's random frames, garbage calibration, a lost or corrupted FT 300 byte
    /// spoiling the stream frame it is in), for the judge: a receiver refusing these is
    /// doing its job.
    pub fn frames_made_bad(&self) -> u64 {
        self.slots
            .iter()
            .filter(|s| {
                matches!(
                    s.spec.kind,
                    FaultKind::CorruptBits
                        | FaultKind::WrongDlc
                        | FaultKind::BadCrc
                        | FaultKind::RepeatCounter
                        | FaultKind::Babble
                        | FaultKind::FtBadCalibration
                        | FaultKind::ArmStatusFrozen
                        | FaultKind::Duplicate
                        | FaultKind::Reorder
                        | FaultKind::Delay
                        | FaultKind::ErrorFrames
                        | FaultKind::ErrorPassive
                        | FaultKind::Ft300ByteLoss
                        | FaultKind::Ft300Corrupt
                )
            })
            .map(|s| s.affected)
            .sum()
    }
}

#[cfg(test)]
mod tests;
