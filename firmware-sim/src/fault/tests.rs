use super::*;
use crate::RigConfig;

const TICK: u64 = 1_000_000;

fn injector(specs: &[FaultSpec]) -> (Injector, Rig) {
    let inj = Injector::new(
        specs,
        7,
        Context {
            tick_ns: TICK,
            ft300: false,
        },
    )
    .unwrap();
    (inj, Rig::new(&RigConfig::default(), 1).unwrap())
}

fn frame(id: u16, b: u8) -> CanFrame {
    CanFrame::standard(id, &[b, 1, 2, 3, 4, 5, 6, 7]).unwrap()
}

fn at(ms: u64) -> SimTime {
    SimTime::from_millis(ms)
}

/// Runs ticks `0..ms`, sending frame `k` (byte 0 = tick) each tick towards the controller,
/// and returns what came out, per tick.
fn run_to_controller(inj: &mut Injector, rig: &mut Rig, ms: u64) -> Vec<Vec<u8>> {
    let mut ticks = Vec::new();
    for k in 0..ms {
        inj.update(at(k), Events::default(), rig);
        let mut out = Vec::new();
        inj.to_controller(frame(0x185, k as u8), &mut out);
        let mut dev = Vec::new();
        inj.release(&mut dev, &mut out);
        ticks.push(out.iter().map(|f| f.data()[0]).collect());
    }
    ticks
}

#[test]
fn drop_hits_only_its_direction_and_window() {
    let mut spec = FaultSpec::new(FaultKind::Drop);
    spec.at_s = Some(0.002);
    spec.duration_s = Some(0.003);
    spec.direction = Some(Direction::ToController);
    let (mut inj, mut rig) = injector(&[spec]);
    let got = run_to_controller(&mut inj, &mut rig, 7);
    assert_eq!(
        got,
        vec![vec![0], vec![1], vec![], vec![], vec![], vec![5], vec![6]]
    );
    // The other direction is untouched.
    let mut out = Vec::new();
    inj.update(at(3), Events::default(), &mut rig);
    inj.to_device(frame(0x100, 9), &mut out);
    assert_eq!(out.len(), 1);
    let log: Vec<_> = inj
        .drain_log()
        .map(|e| (e.phase, e.at, e.affected))
        .collect();
    assert_eq!(log, vec![(Phase::Start, at(2), 0), (Phase::End, at(5), 3)]);
}

#[test]
fn delay_duplicate_and_reorder_move_frames_as_named() {
    let mut delay = FaultSpec::new(FaultKind::Delay);
    delay.delay_ticks = Some(2);
    delay.count = Some(1);
    let (mut inj, mut rig) = injector(&[delay]);
    let got = run_to_controller(&mut inj, &mut rig, 4);
    assert_eq!(got, vec![vec![], vec![1], vec![2, 0], vec![3]]);

    let mut dup = FaultSpec::new(FaultKind::Duplicate);
    dup.count = Some(2);
    let (mut inj, mut rig) = injector(&[dup]);
    let got = run_to_controller(&mut inj, &mut rig, 3);
    assert_eq!(got, vec![vec![0, 0], vec![1, 1], vec![2]]);

    let mut reorder = FaultSpec::new(FaultKind::Reorder);
    reorder.count = Some(1);
    let (mut inj, mut rig) = injector(&[reorder]);
    let mut out = Vec::new();
    inj.update(at(0), Events::default(), &mut rig);
    inj.to_controller(frame(0x185, 0), &mut out);
    inj.to_controller(frame(0x185, 1), &mut out);
    inj.release(&mut Vec::new(), &mut out);
    let order: Vec<u8> = out.iter().map(|f| f.data()[0]).collect();
    assert_eq!(order, vec![1, 0], "the second frame overtakes the first");
}

#[test]
fn corruption_changes_exactly_what_it_says() {
    let mut flip = FaultSpec::new(FaultKind::CorruptBits);
    flip.bits = Some(3);
    flip.count = Some(1);
    let (mut inj, mut rig) = injector(&[flip]);
    inj.update(at(0), Events::default(), &mut rig);
    let mut out = Vec::new();
    let f = frame(0x185, 0);
    inj.to_controller(f, &mut out);
    let flipped: u32 = f
        .data()
        .iter()
        .zip(out[0].data())
        .map(|(a, b)| (a ^ b).count_ones())
        .sum();
    assert!(
        (1..=3).contains(&flipped) && flipped % 2 == 1,
        "{flipped} bits changed"
    );

    let mut dlc = FaultSpec::new(FaultKind::WrongDlc);
    dlc.dlc = Some(3);
    let (mut inj, mut rig) = injector(&[dlc]);
    inj.update(at(0), Events::default(), &mut rig);
    let mut out = Vec::new();
    inj.to_controller(frame(0x185, 0), &mut out);
    assert_eq!(out[0].data(), &[0, 1, 2]);

    // A bad CRC fails the arm's check; a repeated counter passes the CRC but repeats.
    let (mut inj, mut rig) = injector(&[FaultSpec::new(FaultKind::BadCrc)]);
    inj.update(at(0), Events::default(), &mut rig);
    let twist = proto::encode_twist(
        &crate::Twist::zero(),
        proto::TwistFrame::Tool,
        proto::AliveCounter::default(),
    )
    .unwrap();
    let mut out = Vec::new();
    inj.to_device(twist[0], &mut out);
    assert!(matches!(
        proto::Frame::decode(&out[0]),
        Err(proto::Error::BadCrc { .. })
    ));

    let (mut inj, mut rig) = injector(&[FaultSpec::new(FaultKind::RepeatCounter)]);
    inj.update(at(0), Events::default(), &mut rig);
    let c0 = proto::AliveCounter::default();
    let a = proto::encode_twist(&crate::Twist::zero(), proto::TwistFrame::Tool, c0).unwrap();
    let b = proto::encode_twist(&crate::Twist::zero(), proto::TwistFrame::Tool, c0.next()).unwrap();
    let mut out = Vec::new();
    inj.to_device(a[0], &mut out);
    inj.to_device(b[0], &mut out);
    let second = proto::Frame::decode(&out[1]).unwrap();
    assert_eq!(
        second.counter, c0,
        "the second frame repeats the first one's counter"
    );
}

#[test]
fn triggers_wait_for_their_event_and_count_from_it() {
    let mut spec = FaultSpec::new(FaultKind::Drop);
    spec.on = Some(Trigger::Contact);
    spec.at_s = Some(0.002);
    let (mut inj, mut rig) = injector(&[spec]);
    let mut started = None;
    for k in 0..10 {
        let ev = Events {
            contact: k >= 4,
            ..Events::default()
        };
        inj.update(at(k), ev, &mut rig);
        if let Some(e) = inj.drain_log().next() {
            started = Some(e.at);
        }
    }
    assert_eq!(started, Some(at(6)));
}

#[test]
fn the_same_seed_draws_the_same_frames() {
    let mut spec = FaultSpec::new(FaultKind::Drop);
    spec.probability = Some(0.3);
    spec.burst = Some(2);
    let (mut a, mut rig_a) = injector(&[spec.clone()]);
    let (mut b, mut rig_b) = injector(&[spec]);
    let x = run_to_controller(&mut a, &mut rig_a, 200);
    let y = run_to_controller(&mut b, &mut rig_b, 200);
    assert_eq!(x, y);
    let lost = x.iter().filter(|t| t.is_empty()).count();
    assert!(
        (60..=160).contains(&lost),
        "{lost} of 200 lost at p = 0.3 in bursts of 2"
    );
}

#[test]
fn babble_floods_both_sides_at_its_rate() {
    let mut spec = FaultSpec::new(FaultKind::Babble);
    spec.rate_hz = Some(2500.0);
    spec.duration_s = Some(0.004);
    let (mut inj, mut rig) = injector(&[spec]);
    let (mut dev, mut ctl) = (Vec::new(), Vec::new());
    for k in 0..10 {
        inj.update(at(k), Events::default(), &mut rig);
        inj.release(&mut dev, &mut ctl);
    }
    assert_eq!(dev.len(), 10, "2.5 frames a tick for 4 ticks");
    assert_eq!(ctl.len(), 10);
    assert!(dev.iter().all(|f| f.standard_id() == Some(0)));
}

#[test]
fn a_key_the_kind_does_not_read_is_an_error_naming_it() {
    let mut spec = FaultSpec::new(FaultKind::FtStuck);
    spec.delay_ticks = Some(3);
    let e = spec.validate(false).unwrap_err();
    assert_eq!(e.key, "delay_ticks");
    assert!(
        e.message.contains("does not apply to kind `ft_stuck`"),
        "{e}"
    );

    let mut spec = FaultSpec::new(FaultKind::Drop);
    spec.probability = Some(0.0);
    assert_eq!(spec.validate(false).unwrap_err().key, "probability");

    let spec = FaultSpec::new(FaultKind::Ft300ByteLoss);
    assert_eq!(spec.validate(false).unwrap_err().key, "kind");
    assert!(spec.validate(true).is_ok());

    let spec = FaultSpec::new(FaultKind::HostStall);
    assert_eq!(spec.validate(false).unwrap_err().key, "duration_s");

    let mut spec = FaultSpec::new(FaultKind::BadCrc);
    spec.ids = Some(vec![0x200]);
    assert_eq!(spec.validate(false).unwrap_err().key, "ids");
}

#[test]
fn sensor_and_arm_faults_reach_the_rig_and_are_undone() {
    let mut bias = FaultSpec::new(FaultKind::FtBias);
    bias.value = Some([0.0, 0.0, 5.0, 0.0, 0.0, 0.0]);
    bias.duration_s = Some(0.01);
    let mut slow = FaultSpec::new(FaultKind::ArmSlowResponse);
    slow.factor = Some(3.0);
    slow.duration_s = Some(0.01);
    let (mut inj, mut rig) = injector(&[bias, slow]);
    let tau = rig.arm().plant().time_constant_s();
    inj.update(at(0), Events::default(), &mut rig);
    assert_eq!(
        rig.netcanoem().sensor_fault(),
        Some(ValueFault::Bias([0.0, 0.0, 5.0, 0.0, 0.0, 0.0]))
    );
    assert!((rig.arm().plant().time_constant_s() - 3.0 * tau).abs() < 1e-12);
    inj.update(at(10), Events::default(), &mut rig);
    assert_eq!(rig.netcanoem().sensor_fault(), None);
    assert_eq!(rig.arm().plant().time_constant_s(), tau);

    let (mut inj, mut rig) = injector(&[FaultSpec::new(FaultKind::ArmEstop)]);
    inj.update(at(0), Events::default(), &mut rig);
    assert_eq!(rig.arm().mode(), proto::Mode::Fault);
    assert!(rig.arm().faults().contains(proto::Faults::ESTOP));
}
