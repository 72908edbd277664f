//! After start, the executor's tick path allocates nothing: checked with a counting global
//! allocator that counts only on the test's own thread while a flag is up.

use std::convert::Infallible;
use std::ops::ControlFlow;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use hilbench::CanBus;
use hilbench::ExecConfig;
use hilbench::Executor;
use hilbench::OverrunPolicy;
use hilbench::RealClock;
use hilbench::RealClockConfig;
use hilbench::SimClock;
use hilbench::VirtualBus;
use hilbench::can::virtual_bus::EndpointId;
use hilbench::can::virtual_bus::VirtualBusConfig;
use hilbench::firmware_sim::util::frame::CanFrame;
use hilbench::firmware_sim::util::time::SimTime;
use hilbench::runtime::clock::SimClockHandle;
use hilbench::runtime::exec::Schedule;
use hilbench::runtime::exec::StopWhen;
use hilbench::runtime::exec::System;
use hilbench::runtime::exec::TaskId;

#[path = "common/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::allocations_in;

/// A bench-like system: a "controller" task that talks over a virtual bus to a "device"
/// task, one that takes simulated time (to exercise the overrun path), and a slow task.
struct Bench {
    bus: VirtualBus,
    handle: Option<SimClockHandle>,
    echoed: u64,
}

impl System for Bench {
    type Error = Infallible;

    fn run_task(&mut self, task: TaskId, now: SimTime, tick: u64) -> Result<(), Infallible> {
        match task.index() {
            0 => self.bus.advance(now),
            1 => {
                let f = CanFrame::standard(0x100, &tick.to_le_bytes()).unwrap();
                let _ = self.bus.endpoint(EndpointId::CONTROLLER).transmit(&f);
                let mut ep = self.bus.endpoint(EndpointId::CONTROLLER);
                let _ = ep.for_each_received(|_| self.echoed += 1);
            }
            2 => {
                let mut ep = self.bus.endpoint(EndpointId::DEVICE);
                while let Ok(Some(r)) = ep.receive() {
                    let reply = CanFrame::standard(0x180, r.frame.data()).unwrap();
                    let _ = ep.transmit(&reply);
                }
                if let Some(h) = &self.handle {
                    if tick % 97 == 0 {
                        h.advance(Duration::from_micros(2500));
                    }
                }
            }
            _ => {}
        }
        Ok(())
    }
}

fn schedule() -> Schedule {
    Schedule::new()
        .with("bus", 1, 0)
        .and_then(|s| s.with("controller", 1, 0))
        .and_then(|s| s.with("device", 1, 0))
        .and_then(|s| s.with("slow", 10, 3))
        .unwrap()
}

fn bench(handle: Option<SimClockHandle>) -> Bench {
    let bus = VirtualBus::new(&VirtualBusConfig {
        latency_ticks: 1,
        ..VirtualBusConfig::default()
    })
    .unwrap();
    Bench {
        bus,
        handle,
        echoed: 0,
    }
}

#[test]
fn the_tick_path_allocates_nothing_after_start() {
    let config = ExecConfig {
        overrun: OverrunPolicy::LogOnly,
        ..ExecConfig::default()
    };

    // Simulated clock, with overruns, through step() and run_until() with a flag.
    let (clock, handle) = SimClock::mock();
    let mut exec = Executor::new(clock, schedule(), config).unwrap();
    let mut sys = bench(Some(handle));
    let flag = AtomicBool::new(false);
    exec.step(&mut sys).unwrap();
    let mut overruns = 0u64;
    let n = allocations_in(|| {
        for _ in 0..2_000 {
            exec.step(&mut sys).unwrap();
        }
        exec.run_until(&mut sys, StopWhen::ticks(2_000).or_flag(&flag), |_, t| {
            overruns += u64::from(t.clock.overrun);
            ControlFlow::Continue(())
        })
        .unwrap();
    });
    assert_eq!(n, 0, "{n} allocations on the simulated tick path");
    assert!(overruns > 0, "the overrun path must have been exercised");
    assert!(sys.echoed > 3_000, "the bus must have carried frames");
    assert_eq!(exec.report().clock.ticks, 4_001);

    // Real clock: a few real ticks.
    let clock = RealClock::new(&RealClockConfig::default()).unwrap();
    let mut exec = Executor::new(clock, schedule(), config).unwrap();
    let mut sys = bench(None);
    exec.step(&mut sys).unwrap();
    let n = allocations_in(|| {
        exec.run_until(&mut sys, StopWhen::ticks(30), |_, _| {
            ControlFlow::Continue(())
        })
        .unwrap();
    });
    assert_eq!(n, 0, "{n} allocations on the real-clock tick path");
    assert_eq!(exec.report().clock.ticks, 31);
}

#[test]
fn the_counting_allocator_does_count() {
    let n = allocations_in(|| drop(std::hint::black_box(vec![1u8; 16])));
    assert_eq!(n, 1);
}
