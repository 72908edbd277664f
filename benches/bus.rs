//! Round trips over the in-process [`VirtualBus`], the bus the simulated bench runs on.
//!
//! One iteration is a request and its reply, as the bench's two tasks do it: the controller
//! endpoint transmits, the bus advances to the next tick, the device endpoint receives and
//! replies, and the controller receives the reply. Cases:
//!
//! - `round_trip/latency_0`: one frame each way, delivered at once (the scenarios' default);
//! - `round_trip/latency_1`: the same with one bus tick of latency each way (two advances);
//! - `tick_traffic/latency_0`: one 1 kHz tick's worth of frames: a READ_SG request and a
//!   twist pair from the controller, two READ_SG replies and the seven arm status frames
//!   from the device.
//!
//! ```text
//! cargo bench --bench bus               # criterion, then a median table
//! cargo test --bench bus                # each case once, as a smoke test
//! ```

mod common;

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use hilbench::CanBus;
use hilbench::VirtualBus;
use hilbench::can::virtual_bus::EndpointId;
use hilbench::can::virtual_bus::VirtualBusConfig;
use hilbench::firmware_sim::util::frame::CanFrame;
use hilbench::firmware_sim::util::time::SimTime;

fn frame(id: u16, data: &[u8]) -> CanFrame {
    CanFrame::standard(id, data).unwrap_or_else(|| unreachable!("11-bit id, at most 8 bytes"))
}

/// A bus and the frames one case sends, plus the simulated clock it advances.
struct Link {
    bus: VirtualBus,
    now: SimTime,
    latency_ticks: u32,
    requests: Vec<CanFrame>,
    replies: Vec<CanFrame>,
    /// Frames the controller got back (checked after the run).
    received: u64,
}

impl Link {
    fn new(latency_ticks: u32, requests: Vec<CanFrame>, replies: Vec<CanFrame>) -> Link {
        let bus = VirtualBus::new(&VirtualBusConfig {
            latency_ticks,
            ..VirtualBusConfig::default()
        })
        .unwrap_or_else(|e| panic!("virtual bus: {e}"));
        Link {
            bus,
            now: SimTime::ZERO,
            latency_ticks,
            requests,
            replies,
            received: 0,
        }
    }

    fn advance(&mut self) {
        self.now = self.now + Duration::from_millis(1);
        self.bus.advance(self.now);
    }

    /// One request/reply exchange; counts what the controller received.
    fn round_trip(&mut self) {
        {
            let mut ctrl = self.bus.endpoint(EndpointId::CONTROLLER);
            for f in &self.requests {
                let _ = ctrl.transmit(black_box(f));
            }
        }
        for _ in 0..self.latency_ticks.max(1) {
            self.advance();
        }
        {
            let mut dev = self.bus.endpoint(EndpointId::DEVICE);
            while let Ok(Some(rx)) = dev.receive() {
                black_box(rx);
            }
            for f in &self.replies {
                let _ = dev.transmit(black_box(f));
            }
        }
        for _ in 0..self.latency_ticks {
            self.advance();
        }
        let mut ctrl = self.bus.endpoint(EndpointId::CONTROLLER);
        while let Ok(Some(rx)) = ctrl.receive() {
            black_box(rx);
            self.received += 1;
        }
    }
}

fn cases() -> [(&'static str, Link); 3] {
    let request = frame(0x200, &[]);
    let sg = [
        frame(0x200, &[0, 0, 1, 44, 254, 113, 11, 13]),
        frame(0x201, &[255, 12, 0, 93, 2, 7]),
    ];
    let twist = [
        frame(0x100, &[0, 0, 12, 0, 248, 255, 0x13, 0x5c]),
        frame(0x101, &[82, 0, 130, 255, 0, 0, 0x03, 0xa7]),
    ];
    let status: Vec<CanFrame> = (0..7u16)
        .map(|i| frame(0x180 + i, &[1, 0, 16, 0, 1, 0, 5, 0x3c]))
        .collect();
    let mut tick_requests = vec![request];
    tick_requests.extend(twist);
    let mut tick_replies = sg.to_vec();
    tick_replies.extend(status);
    [
        (
            "round_trip/latency_0",
            Link::new(0, vec![request], vec![sg[0]]),
        ),
        (
            "round_trip/latency_1",
            Link::new(1, vec![request], vec![sg[0]]),
        ),
        (
            "tick_traffic/latency_0",
            Link::new(0, tick_requests, tick_replies),
        ),
    ]
}

fn bench_bus(c: &mut Criterion) {
    let mut g = c.benchmark_group("vbus");
    for (name, mut link) in cases() {
        link.round_trip();
        assert_eq!(
            link.received,
            link.replies.len() as u64,
            "{name}: every reply comes back"
        );
        g.bench_function(name, |b| b.iter(|| link.round_trip()));
        let expected = link.replies.len() as u64;
        let sent = link.bus.counters(EndpointId::DEVICE).map_or(0, |c| c.sent);
        assert_eq!(link.received, sent, "{name}: no reply lost");
        assert_eq!(link.received % expected, 0);
    }
    g.finish();

    if common::is_bench_run() {
        let mut links = cases();
        let mut routines: Vec<(&str, common::Timed<'_>)> = links
            .iter_mut()
            .map(|(name, link)| {
                let name: &str = name;
                (name, common::timed(move || link.round_trip()))
            })
            .collect();
        common::print_medians("vbus", &mut routines, common::Sampling::FAST);
    }
}

criterion_group! {
    name = benches;
    config = common::short_criterion();
    targets = bench_bus
}
criterion_main!(benches);
