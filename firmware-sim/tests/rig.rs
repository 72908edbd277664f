//! The Rig as a whole: frames in, physics, frames out.

use firmware_sim::arm::proto;
use firmware_sim::ft::netcanoem;
use firmware_sim::{CanFrame, Device, Rig, RigConfig, SimTime, Twist};
use nalgebra::Vector3;
use proptest::prelude::*;

const BASE: u8 = 0x20;

fn quiet_config() -> RigConfig {
    let mut c = RigConfig::default();
    c.netcanoem.sensor = firmware_sim::ft::sensor::Config::ideal();
    c
}

/// Drives the rig for `ticks` 1 ms ticks, sending `twist` (tool frame) every 10 ms and a
/// READ_SG request every tick; returns every frame the rig sent.
fn drive(
    rig: &mut Rig,
    start_tick: u64,
    ticks: u64,
    twist: &Twist,
    counter: &mut proto::AliveCounter,
) -> Vec<CanFrame> {
    let mut out = Vec::new();
    for k in start_tick..start_tick + ticks {
        let now = SimTime::from_millis(k);
        if k % 10 == 0 {
            *counter = counter.next();
            for f in proto::encode_twist(twist, proto::TwistFrame::Tool, *counter).unwrap() {
                rig.handle_frame(now, &f);
            }
        }
        rig.handle_frame(now, &netcanoem::Request::ReadSg.to_frame(BASE));
        rig.handle_tick(now);
        while let Some(f) = rig.poll_transmit() {
            out.push(f);
        }
    }
    out
}

fn last_sg(frames: &[CanFrame]) -> Option<netcanoem::SgReading> {
    let a = netcanoem::can_id(BASE, netcanoem::Opcode::ReadSgA);
    let b = netcanoem::can_id(BASE, netcanoem::Opcode::ReadSgB);
    let ia = frames.iter().rposition(|f| f.standard_id() == Some(a))?;
    let fb = frames[ia..].iter().find(|f| f.standard_id() == Some(b))?;
    netcanoem::SgReading::from_frames(BASE, &frames[ia], fb).ok()
}

#[test]
fn pressing_down_builds_contact_force_that_the_sensor_reports() {
    let mut rig = Rig::new(&quiet_config(), 1).unwrap();
    assert!(
        !rig.truth().contact.in_contact,
        "the default plane starts 20 mm below the tool"
    );
    let mut counter = proto::AliveCounter::new(0).unwrap();
    // Along the tool's approach axis at 2 cm/s: contact after about one second.
    let down = Twist {
        linear_mps: Vector3::new(0.0, 0.0, 0.02),
        angular_radps: Vector3::zeros(),
    };
    let frames = drive(&mut rig, 0, 1500, &down, &mut counter);
    let truth = *rig.truth();
    assert!(truth.contact.in_contact, "depth {}", truth.contact.depth_m);
    let fz = truth.contact.wrench_sensor.force_n.z;
    assert!(fz < -1.0, "pressing reads F_z < 0, got {fz}");
    // The host-side conversion of the last gauge reading gives back the true wrench.
    let reading = last_sg(&frames).expect("READ_SG replies");
    let cal = netcanoem::Calibration::default();
    let w = netcanoem::wrench_from_gauges(&reading.gauges, &[0.0; 6], &cal).unwrap();
    // The reply answers the request sent before this tick's physics, so allow one tick of motion.
    assert!(
        (w.force_n.z - fz).abs() < 0.05 * fz.abs() + 0.1,
        "sensor {} vs truth {fz}",
        w.force_n.z
    );
    assert!(rig.arm_counters().rejected_total() == 0);
    assert_eq!(rig.counters().foreign_frames, 0);
}

#[test]
fn same_seed_gives_identical_frames_and_other_seeds_differ() {
    let run = |seed| {
        let mut rig = Rig::new(&RigConfig::default(), seed).unwrap();
        let mut c = proto::AliveCounter::new(0).unwrap();
        let t = Twist {
            linear_mps: Vector3::new(0.0, 0.01, 0.02),
            angular_radps: Vector3::new(0.0, 0.05, 0.0),
        };
        drive(&mut rig, 0, 1200, &t, &mut c)
    };
    let a = run(5);
    assert_eq!(a, run(5));
    assert_ne!(a, run(6), "sensor noise depends on the seed");
}

#[test]
fn frames_for_nobody_are_counted_as_foreign() {
    let mut rig = Rig::new(&RigConfig::default(), 1).unwrap();
    rig.handle_frame(SimTime::ZERO, &CanFrame::standard(0x7FF, &[1, 2]).unwrap());
    rig.handle_frame(SimTime::ZERO, &CanFrame::extended(0x100, &[]).unwrap());
    assert_eq!(rig.counters().foreign_frames, 2);
}

#[test]
fn a_new_base_id_takes_effect_at_reset_and_the_rig_routes_by_it() {
    let mut rig = Rig::new(&quiet_config(), 1).unwrap();
    let mut now = SimTime::ZERO;
    let replies = |rig: &mut Rig, now: SimTime, f: CanFrame| {
        rig.handle_frame(now, &f);
        rig.handle_tick(now);
        // The arm's own status frames are not the sensor's answers.
        std::iter::from_fn(|| rig.poll_transmit())
            .filter(|f| {
                !f.standard_id()
                    .is_some_and(firmware_sim::arm::proto::is_arm_id)
            })
            .collect::<Vec<_>>()
    };
    let set = netcanoem::Request::SetBaseId { base: 0x21 }.to_frame(BASE);
    let r = replies(&mut rig, now, set);
    assert_eq!(r.len(), 1, "SET_BASE_ID is answered: {r:?}");
    assert_eq!(rig.ft_ids(), (0x200, 0x20F), "the old base until the reset");
    replies(&mut rig, now, netcanoem::Request::Reset.to_frame(BASE));
    for _ in 0..50 {
        now = SimTime(now.as_nanos() + 1_000_000);
        rig.handle_tick(now);
        while rig.poll_transmit().is_some() {}
    }
    assert_eq!(rig.netcanoem().base_id(), 0x21);
    assert_eq!(rig.ft_ids(), (0x210, 0x21F));
    let before = rig.counters().foreign_frames;
    let r = replies(&mut rig, now, netcanoem::Request::ReadSg.to_frame(0x21));
    let ids: Vec<_> = r.iter().filter_map(|f| f.standard_id()).collect();
    assert_eq!(
        ids,
        [
            netcanoem::can_id(0x21, netcanoem::Opcode::ReadSgA),
            netcanoem::can_id(0x21, netcanoem::Opcode::ReadSgB)
        ],
        "READ_SG at the new base is answered there"
    );
    assert_eq!(rig.counters().foreign_frames, before);
    let r = replies(&mut rig, now, netcanoem::Request::ReadSg.to_frame(BASE));
    assert!(r.is_empty(), "nothing answers the old base: {r:?}");
    assert_eq!(rig.counters().foreign_frames, before + 1);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    /// Any frames at any time never panic, never make the physics non-finite, and each one is
    /// accounted for by exactly one of: the rig (foreign), the arm, or the sensor.
    #[test]
    fn random_frames_never_panic_and_are_all_accounted_for(
        frames in prop::collection::vec((0u16..0x800, prop::collection::vec(any::<u8>(), 0..=8), any::<bool>()), 0..200),
    ) {
        let mut rig = Rig::new(&RigConfig::default(), 3).unwrap();
        // The sensor's ids when each frame arrived (a SET_BASE_ID and a RESET move them).
        let mut ft_frames = 0u64;
        for (i, (id, data, rtr)) in frames.iter().enumerate() {
            let now = SimTime::from_millis(i as u64);
            let f = if *rtr {
                CanFrame::new_remote(firmware_sim::util::frame::StandardId::new(*id).unwrap(), data.len()).unwrap()
            } else {
                CanFrame::standard(*id, data).unwrap()
            };
            let (first, last) = rig.ft_ids();
            ft_frames += u64::from((first..=last).contains(id) && !firmware_sim::arm::proto::is_arm_id(*id));
            rig.handle_frame(now, &f);
            rig.handle_tick(now);
            while rig.poll_transmit().is_some() {}
        }
        let t = rig.truth();
        prop_assert!(t.q_rad.iter().all(|x| x.is_finite()));
        prop_assert!(t.contact.wrench_sensor.is_finite());
        let arm = rig.arm_counters();
        let ft = rig.netcanoem_status();
        let arm_frames = frames.iter().filter(|(id, _, _)| firmware_sim::arm::proto::is_arm_id(*id)).count() as u64;
        prop_assert_eq!(rig.counters().foreign_frames, frames.len() as u64 - ft_frames - arm_frames);
        prop_assert_eq!(arm.frames_total(), arm_frames);
        prop_assert!(ft.invalid_frames() + ft.requests_served + ft.dropped_while_resetting <= ft_frames);
    }
}

#[test]
fn a_sideways_nudge_in_contact_leaves_a_held_tangential_force_that_a_new_rig_does_not_have() {
    let config = quiet_config();
    let mut rig = Rig::new(&config, 1).unwrap();
    assert!(rig.contact_state().is_relaxed());
    let mut counter = proto::AliveCounter::new(0).unwrap();
    let twist = |v: [f64; 3]| Twist {
        linear_mps: Vector3::new(v[0], v[1], v[2]),
        angular_radps: Vector3::zeros(),
    };
    // Down onto the plane 20 mm below, a 0.2 mm nudge along tool y, then still.
    drive(&mut rig, 0, 1100, &twist([0.0, 0.0, 0.02]), &mut counter);
    drive(&mut rig, 1100, 300, &twist([0.0; 3]), &mut counter);
    assert!(rig.truth().contact.in_contact);
    drive(&mut rig, 1400, 100, &twist([0.0, 0.002, 0.0]), &mut counter);
    drive(&mut rig, 1500, 600, &twist([0.0; 3]), &mut counter);
    let held = rig.truth().contact.wrench_sensor.force_n.y;
    drive(&mut rig, 2100, 300, &twist([0.0; 3]), &mut counter);
    let later = rig.truth().contact.wrench_sensor.force_n.y;
    // The bristles hold the push (friction against +y in the tool frame) without creeping.
    assert!(held < -0.05, "held F_y {held} N");
    assert!((later - held).abs() < 1e-3, "{held} N -> {later} N");
    assert!(!rig.contact_state().is_relaxed());
    // The emulator starts a new session with a new rig: relaxed again.
    assert!(Rig::new(&config, 1).unwrap().contact_state().is_relaxed());
}
