//! One Rig tick at 1 kHz: the host's request and command frames encoded, the rig's physics and
//! both firmwares, and the host decoding the replies.
//!
//! ```text
//! cargo bench --bench rig               # criterion, then a median table
//! cargo test --bench rig                # each case once, as a smoke test
//! ```

mod common;

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use firmware_sim::arm::proto;
use firmware_sim::arm::proto::AliveCounter;
use firmware_sim::arm::proto::TwistFrame;
use firmware_sim::arm::proto::encode_twist;
use firmware_sim::device::Device;
use firmware_sim::ft::netcanoem;
use firmware_sim::rig;
use firmware_sim::rig::Rig;
use firmware_sim::util::frame::CanFrame;
use firmware_sim::util::spatial::Twist;
use firmware_sim::util::time::SimTime;
use nalgebra::Vector3;

const BASE: u8 = 0x20;

struct Host {
    counter: AliveCounter,
    tick: u64,
    decoded: u64,
}

impl Host {
    /// One 1 ms tick: a READ_SG request every tick, a twist pair every 10 ticks, then the
    /// rig's tick and the decoding of everything it sent.
    fn tick(&mut self, rig: &mut Rig, twist: &Twist) {
        let now = SimTime::from_millis(self.tick);
        if self.tick % 10 == 0 {
            self.counter = self.counter.next();
            if let Ok(frames) = encode_twist(twist, TwistFrame::Tool, self.counter) {
                for f in &frames {
                    rig.handle_frame(now, f);
                }
            }
        }
        rig.handle_frame(now, &netcanoem::Request::ReadSg.to_frame(BASE));
        rig.handle_tick(now);
        while let Some(f) = rig.poll_transmit() {
            self.decode(&f);
        }
        self.tick += 1;
    }

    fn decode(&mut self, f: &CanFrame) {
        if netcanoem::Response::from_frame(BASE, f).is_ok_and(|r| r.is_some())
            || proto::Frame::decode(f).is_ok()
        {
            self.decoded += 1;
        }
    }
}

/// A rig in contact and the host driving it: the plane is 20 mm below the tool, so the
/// host presses it for 1.5 s before anything is measured.
fn pressed(name: &str, cfg: &rig::Config) -> (Rig, Host) {
    let press = Twist {
        linear_mps: Vector3::new(0.0, 0.005, 0.02),
        angular_radps: Vector3::new(0.0, 0.02, 0.0),
    };
    let mut rig = Rig::new(cfg, 1).expect("rig");
    let mut host = Host {
        counter: AliveCounter::new(0).unwrap(),
        tick: 0,
        decoded: 0,
    };
    for _ in 0..1_500 {
        host.tick(&mut rig, &press);
    }
    assert!(
        rig.truth().contact.in_contact,
        "{name}: the bench must measure a tick in contact"
    );
    (rig, host)
}

fn cases() -> [(&'static str, rig::Config); 2] {
    [
        ("plane_in_contact", rig::Config::default()),
        ("bottle_in_contact", bottle()),
    ]
}

fn rig_tick(c: &mut Criterion) {
    let mut g = c.benchmark_group("rig_tick_1khz");
    // Hold still: criterion runs millions of ticks (an hour of simulated time and more),
    // so any residual motion would carry the measured state far from the one named (a
    // 0.5 mm/s push ran the plate 0.5 m into the plane, joint 2 into its stop and the arm
    // next to a singularity, and slid the bottle away). A zero twist still goes through
    // the whole command path (FIFO, DLS) every DSP cycle.
    let hold = Twist::zero();
    for (name, cfg) in cases() {
        let (mut rig, mut host) = pressed(name, &cfg);
        g.bench_function(name, |b| {
            b.iter(|| host.tick(black_box(&mut rig), black_box(&hold)))
        });
        assert!(
            rig.truth().contact.in_contact,
            "{name}: the tick measured must stay in contact"
        );
        black_box(host.decoded);
    }
    g.finish();

    if common::is_bench_run() {
        let mut states: Vec<(&str, Rig, Host)> = cases()
            .into_iter()
            .map(|(name, cfg)| {
                let (rig, host) = pressed(name, &cfg);
                (name, rig, host)
            })
            .collect();
        let hold = &hold;
        let mut routines: Vec<(&str, common::Timed<'_>)> = states
            .iter_mut()
            .map(|(name, rig, host)| {
                let name: &str = name;
                (
                    name,
                    common::timed(move || host.tick(black_box(rig), black_box(hold))),
                )
            })
            .collect();
        common::print_medians("rig_tick_1khz", &mut routines, common::Sampling::FAST);
        drop(routines);
        for (name, rig, _) in &states {
            assert!(
                rig.truth().contact.in_contact,
                "{name}: the tick measured must stay in contact"
            );
        }
    }
}

/// A cylinder (the bottle) lying along base x, its top 20 mm below the tool at the ready pose.
fn bottle() -> rig::Config {
    let mut cfg = rig::Config::default();
    let p = cfg.surface.pose.position_m;
    cfg.surface.shape = firmware_sim::plant::surface::Shape::Cylinder {
        radius_m: 0.035,
        half_height_m: 0.1,
    };
    cfg.surface.pose.position_m = [p[0], p[1], p[2] - 0.035];
    cfg.surface.pose.rpy_rad = [0.0, std::f64::consts::FRAC_PI_2, 0.0];
    cfg
}

criterion_group! {
    name = benches;
    config = common::short_criterion();
    targets = rig_tick
}
criterion_main!(benches);
