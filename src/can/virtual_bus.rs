//! The in-process virtual CAN bus.

use std::collections::VecDeque;

use firmware_sim::util::frame::CanFrame;
use firmware_sim::util::ring::Ring;
use firmware_sim::util::time::SimTime;
use serde::{Deserialize, Serialize};

use crate::can::BusError;
use crate::can::CanBus;
use crate::can::Received;

/// Configuration of a [`VirtualBus`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VirtualBusConfig {
    /// Number of endpoints. Default 2 ([`EndpointId::CONTROLLER`] and
    /// [`EndpointId::DEVICE`]); bounds 2..=16.
    pub endpoints: usize,
    /// Bus ticks between transmit and delivery. Default 0 (delivered at once); bounds
    /// 0..=1000.
    pub latency_ticks: u32,
    /// Receive queue capacity of each endpoint, in frames. Default 64; bounds 1..=65536.
    pub rx_capacity: usize,
    /// Capacity of the queue of frames waiting for their latency to pass, in frames, shared
    /// by all senders. Default 256; bounds 1..=65536.
    pub in_flight_capacity: usize,
    /// Whether endpoints receive their own frames, initially (see
    /// [`VirtualBus::set_own_echo`]). Default false.
    pub own_echo: bool,
}

impl Default for VirtualBusConfig {
    fn default() -> Self {
        VirtualBusConfig {
            endpoints: 2,
            latency_ticks: 0,
            rx_capacity: 64,
            in_flight_capacity: 256,
            own_echo: false,
        }
    }
}

impl VirtualBusConfig {
    /// Most endpoints a bus can have.
    pub const MAX_ENDPOINTS: usize = 16;

    /// Reject out-of-bounds values, naming the field.
    pub fn validate(&self) -> Result<(), BusError> {
        let invalid = |field, value: usize, reason| BusError::InvalidConfig {
            field,
            value: value.to_string(),
            reason,
        };
        if !(2..=Self::MAX_ENDPOINTS).contains(&self.endpoints) {
            return Err(invalid("endpoints", self.endpoints, "must be 2..=16"));
        }
        if self.latency_ticks > 1000 {
            return Err(invalid(
                "latency_ticks",
                self.latency_ticks as usize,
                "must be at most 1000 ticks",
            ));
        }
        if !(1..=MAX_QUEUE).contains(&self.rx_capacity) {
            return Err(invalid(
                "rx_capacity",
                self.rx_capacity,
                "must be 1..=65536 frames",
            ));
        }
        if !(1..=MAX_QUEUE).contains(&self.in_flight_capacity) {
            return Err(invalid(
                "in_flight_capacity",
                self.in_flight_capacity,
                "must be 1..=65536 frames",
            ));
        }
        Ok(())
    }
}

/// Handle of one endpoint of a [`VirtualBus`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct EndpointId(u8);

impl EndpointId {
    /// Endpoint 0, the controller side by convention.
    pub const CONTROLLER: EndpointId = EndpointId(0);
    /// Endpoint 1, the device (Rig) side by convention.
    pub const DEVICE: EndpointId = EndpointId(1);

    /// Position of the endpoint on its bus.
    pub fn index(self) -> usize {
        usize::from(self.0)
    }
}

/// Counters of one endpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct EndpointCounters {
    /// Frames this endpoint transmitted that the bus accepted.
    pub sent: u64,
    /// Frames this endpoint tried to transmit while the in-flight queue was full (not sent).
    pub tx_rejected: u64,
    /// Frames put into this endpoint's receive queue.
    pub delivered: u64,
    /// Frames lost because this endpoint's receive queue was full.
    pub rx_dropped: u64,
    /// Frames this endpoint has read with `receive`.
    pub received: u64,
}

/// Largest receive or in-flight queue a bus can have, in frames.
const MAX_QUEUE: usize = 65536;

/// Deepest queue kept in the one [`Ring`] type. A ring is built on the stack before it is
/// boxed, so its size is bounded by the stack of the thread that builds the bus: 4096 frames
/// are 128 KiB, while 65536 frames (2 MiB) overflow a 2 MiB thread stack, even in a release
/// build.
const MAX_RING: usize = 4096;

/// A queue whose depth is configured, allocated once when the bus is built and never grown.
///
/// Up to [`MAX_RING`] frames it is a boxed [`Ring`] limited to the depth, in the smaller of
/// two capacities that holds it (one capacity for every depth would cost the default
/// 64-frame queue 128 KiB). Deeper queues are a `VecDeque` reserved to the depth up front,
/// which refuses values past it instead of growing.
#[derive(Debug)]
enum Queue<T: Copy> {
    Small(Box<Ring<T, 256>>),
    Medium(Box<Ring<T, MAX_RING>>),
    Large { values: VecDeque<T>, limit: usize },
}

/// An empty boxed ring of `limit` values, in a function of its own so that a debug build does
/// not reserve stack for every capacity in [`Queue::with_limit`].
fn boxed_ring<T: Copy, const N: usize>(limit: usize) -> Box<Ring<T, N>> {
    Box::new(Ring::with_limit(limit))
}

impl<T: Copy> Queue<T> {
    /// An empty queue of `limit` values.
    fn with_limit(limit: usize) -> Self {
        match limit {
            0..=256 => Queue::Small(boxed_ring(limit)),
            257..=MAX_RING => Queue::Medium(boxed_ring(limit)),
            _ => Queue::Large {
                values: VecDeque::with_capacity(limit),
                limit,
            },
        }
    }

    fn capacity(&self) -> usize {
        match self {
            Queue::Small(r) => r.capacity(),
            Queue::Medium(r) => r.capacity(),
            Queue::Large { limit, .. } => *limit,
        }
    }

    fn len(&self) -> usize {
        match self {
            Queue::Small(r) => r.len(),
            Queue::Medium(r) => r.len(),
            Queue::Large { values, .. } => values.len(),
        }
    }

    /// Appends `value`; false when full.
    fn push(&mut self, value: T) -> bool {
        match self {
            Queue::Small(r) => r.push(value),
            Queue::Medium(r) => r.push(value),
            Queue::Large { values, limit } => {
                let fits = values.len() < *limit;
                if fits {
                    values.push_back(value);
                }
                fits
            }
        }
    }

    fn peek(&self) -> Option<&T> {
        match self {
            Queue::Small(r) => r.peek(),
            Queue::Medium(r) => r.peek(),
            Queue::Large { values, .. } => values.front(),
        }
    }

    fn pop(&mut self) -> Option<T> {
        match self {
            Queue::Small(r) => r.pop(),
            Queue::Medium(r) => r.pop(),
            Queue::Large { values, .. } => values.pop_front(),
        }
    }
}

/// A frame waiting for its latency to pass.
#[derive(Debug, Clone, Copy)]
struct InFlight {
    frame: CanFrame,
    sender: EndpointId,
    due_tick: u64,
}

#[derive(Debug)]
struct EndpointState {
    rx: Queue<Received>,
    counters: EndpointCounters,
    own_echo: bool,
}

/// An in-process virtual CAN bus for simulated runs.
///
/// [`VirtualBus`] owns every queue; endpoints are small [`EndpointId`] handles, so one
/// executor [`System`](crate::runtime::exec::System) struct can own the bus and hand a borrowed
/// [`Endpoint`] (which implements [`CanBus`]) to the controller and another to the device side
/// within the same tick. Everything is single-threaded and allocated in
/// [`VirtualBus::new`]; nothing allocates afterwards.
///
/// # Delivery
///
/// - Every accepted frame gets a global sequence number; frames are delivered in that order,
///   so the run is deterministic.
/// - Frames become visible to the *other* endpoints `latency_ticks` bus ticks after they were
///   transmitted. A bus tick is one call of [`VirtualBus::advance`]; call it once per executor
///   tick (e.g. as the first task of the schedule) with the tick's time. With
///   `latency_ticks = 0` a frame is delivered at once, inside `transmit`, like a `vcan`
///   interface.
/// - The timestamp of a delivered frame is its delivery time: the `now` of the `advance`
///   call that delivered it (or of the last `advance` when delivered at once).
/// - An endpoint only sees its own frames when own-echo is on for it (off by default, like
///   SocketCAN's `CAN_RAW_RECV_OWN_MSGS`).
///
/// # Overflow, never silent
///
/// - Frames waiting for their latency to pass sit in one in-flight queue of
///   `in_flight_capacity` frames. When it is full, `transmit` returns
///   [`BusError::QueueFull`] and the sender's `tx_rejected` counter goes up; the frame is not
///   sent.
/// - Each endpoint has a receive queue of `rx_capacity` frames. A frame arriving at a full
///   queue is dropped for that endpoint only and counted in its `rx_dropped`; the sender is
///   not told (as on a real bus, where a slow reader loses frames).
#[derive(Debug)]
pub struct VirtualBus {
    endpoints: Box<[EndpointState]>,
    in_flight: Queue<InFlight>,
    latency_ticks: u64,
    tick: u64,
    now: SimTime,
    next_seq: u64,
}

impl VirtualBus {
    /// A bus at bus tick 0, time zero, with all queues allocated.
    pub fn new(config: &VirtualBusConfig) -> Result<Self, BusError> {
        config.validate()?;
        let endpoints = (0..config.endpoints)
            .map(|_| EndpointState {
                rx: Queue::with_limit(config.rx_capacity),
                counters: EndpointCounters::default(),
                own_echo: config.own_echo,
            })
            .collect();
        Ok(VirtualBus {
            endpoints,
            in_flight: Queue::with_limit(config.in_flight_capacity),
            latency_ticks: u64::from(config.latency_ticks),
            tick: 0,
            now: SimTime::ZERO,
            next_seq: 0,
        })
    }

    /// Number of endpoints.
    pub fn endpoint_count(&self) -> usize {
        self.endpoints.len()
    }

    /// The handle of endpoint `index`, if the bus has it.
    pub fn endpoint_id(&self, index: usize) -> Option<EndpointId> {
        (index < self.endpoints.len()).then_some(EndpointId(index as u8))
    }

    /// A borrowed view of one endpoint that implements [`CanBus`]. An id from a bigger bus
    /// gives [`BusError::UnknownEndpoint`] on every call.
    pub fn endpoint(&mut self, id: EndpointId) -> Endpoint<'_> {
        Endpoint { bus: self, id }
    }

    /// Bus ticks so far (calls of [`VirtualBus::advance`]).
    pub fn tick(&self) -> u64 {
        self.tick
    }

    /// Time of the last [`VirtualBus::advance`].
    pub fn now(&self) -> SimTime {
        self.now
    }

    /// Frames accepted so far by the bus, from all endpoints (the next global sequence
    /// number).
    pub fn frames_accepted(&self) -> u64 {
        self.next_seq
    }

    /// Frames waiting for their latency to pass.
    pub fn in_flight(&self) -> usize {
        self.in_flight.len()
    }

    /// Frames waiting in `id`'s receive queue (0 for an unknown endpoint).
    pub fn pending(&self, id: EndpointId) -> usize {
        self.endpoints.get(id.index()).map_or(0, |e| e.rx.len())
    }

    /// Counters of `id`, if the bus has that endpoint.
    pub fn counters(&self, id: EndpointId) -> Option<EndpointCounters> {
        self.endpoints.get(id.index()).map(|e| e.counters)
    }

    /// Turn own-echo on or off for `id`: whether it receives the frames it transmits.
    pub fn set_own_echo(&mut self, id: EndpointId, on: bool) -> Result<(), BusError> {
        let endpoints = self.endpoints.len();
        let e = self
            .endpoints
            .get_mut(id.index())
            .ok_or(BusError::UnknownEndpoint {
                index: id.index(),
                endpoints,
            })?;
        e.own_echo = on;
        Ok(())
    }

    fn check(&self, id: EndpointId) -> Result<(), BusError> {
        if id.index() < self.endpoints.len() {
            Ok(())
        } else {
            Err(BusError::UnknownEndpoint {
                index: id.index(),
                endpoints: self.endpoints.len(),
            })
        }
    }

    /// Start the next bus tick at time `now` (kept monotonic: an earlier `now` is taken as
    /// the previous one) and deliver every frame whose latency has passed, in sequence order,
    /// stamped `now`.
    pub fn advance(&mut self, now: SimTime) {
        self.tick += 1;
        self.now = self.now.max(now);
        while self
            .in_flight
            .peek()
            .is_some_and(|f| f.due_tick <= self.tick)
        {
            if let Some(f) = self.in_flight.pop() {
                self.deliver(f.sender, f.frame);
            }
        }
    }

    /// Put `frame` into every receiving endpoint's queue, counting drops.
    fn deliver(&mut self, sender: EndpointId, frame: CanFrame) {
        let received = Received {
            frame,
            timestamp: self.now,
        };
        for (i, e) in self.endpoints.iter_mut().enumerate() {
            if i == sender.index() && !e.own_echo {
                continue;
            }
            if e.rx.push(received) {
                e.counters.delivered += 1;
            } else {
                e.counters.rx_dropped += 1;
            }
        }
    }

    /// Transmit `frame` from `from`; see [`CanBus::transmit`] and the delivery rules on
    /// [`VirtualBus`].
    pub fn transmit_from(&mut self, from: EndpointId, frame: &CanFrame) -> Result<(), BusError> {
        self.check(from)?;
        if self.latency_ticks == 0 {
            self.next_seq += 1;
            self.endpoints[from.index()].counters.sent += 1;
            self.deliver(from, *frame);
            return Ok(());
        }
        let pending = InFlight {
            frame: *frame,
            sender: from,
            due_tick: self.tick + self.latency_ticks,
        };
        if !self.in_flight.push(pending) {
            self.endpoints[from.index()].counters.tx_rejected += 1;
            return Err(BusError::QueueFull {
                capacity: self.in_flight.capacity(),
            });
        }
        self.next_seq += 1;
        self.endpoints[from.index()].counters.sent += 1;
        Ok(())
    }

    /// Take the oldest frame waiting for `at`; see [`CanBus::receive`].
    pub fn receive_at(&mut self, at: EndpointId) -> Result<Option<Received>, BusError> {
        self.check(at)?;
        let e = &mut self.endpoints[at.index()];
        let r = e.rx.pop();
        if r.is_some() {
            e.counters.received += 1;
        }
        Ok(r)
    }
}

/// One endpoint of a [`VirtualBus`], borrowed from it; implements [`CanBus`].
#[derive(Debug)]
pub struct Endpoint<'a> {
    bus: &'a mut VirtualBus,
    id: EndpointId,
}

impl Endpoint<'_> {
    /// Which endpoint this is.
    pub fn id(&self) -> EndpointId {
        self.id
    }
}

impl CanBus for Endpoint<'_> {
    fn transmit(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        self.bus.transmit_from(self.id, frame)
    }

    fn receive(&mut self) -> Result<Option<Received>, BusError> {
        self.bus.receive_at(self.id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const C: EndpointId = EndpointId::CONTROLLER;
    const D: EndpointId = EndpointId::DEVICE;

    fn frame(id: u16, byte: u8) -> CanFrame {
        CanFrame::standard(id, &[byte]).unwrap()
    }

    fn bus(latency_ticks: u32, rx_capacity: usize) -> VirtualBus {
        VirtualBus::new(&VirtualBusConfig {
            latency_ticks,
            rx_capacity,
            ..VirtualBusConfig::default()
        })
        .unwrap()
    }

    fn drain(bus: &mut VirtualBus, at: EndpointId) -> Vec<Received> {
        let mut out = Vec::new();
        bus.endpoint(at).for_each_received(|r| out.push(r)).unwrap();
        out
    }

    #[test]
    fn frames_arrive_at_the_other_endpoint_in_transmit_order() {
        let mut b = bus(0, 64);
        let frames = [frame(0x100, 1), frame(0x101, 2), frame(0x100, 3)];
        b.endpoint(C).transmit_all(&frames).unwrap();
        let got: Vec<CanFrame> = drain(&mut b, D).iter().map(|r| r.frame).collect();
        assert_eq!(got, frames);
        assert!(drain(&mut b, C).is_empty(), "no own echo by default");
    }

    #[test]
    fn every_queue_depth_holds_exactly_its_configured_frames() {
        for depth in [1, 255, 256, 257, 4096, 4097, MAX_QUEUE] {
            let mut b = VirtualBus::new(&VirtualBusConfig {
                latency_ticks: 1,
                rx_capacity: depth,
                in_flight_capacity: depth,
                ..VirtualBusConfig::default()
            })
            .unwrap();
            for i in 0..depth {
                b.endpoint(C).transmit(&frame(0x100, i as u8)).unwrap();
            }
            let over = b.endpoint(C).transmit(&frame(0x100, 0));
            assert!(
                matches!(over, Err(BusError::QueueFull { capacity }) if capacity == depth),
                "{depth}: {over:?}"
            );
            b.endpoint(C).transmit(&frame(0x100, 0)).unwrap_err();
            b.advance(SimTime::from_millis(1));
            assert_eq!(b.pending(D), depth, "{depth}");
            let c = b.counters(C).unwrap();
            assert_eq!((c.sent, c.tx_rejected), (depth as u64, 2), "{depth}");
        }
    }

    #[test]
    fn frames_become_visible_exactly_latency_ticks_after_transmit() {
        let mut b = bus(3, 64);
        b.advance(SimTime::from_millis(1));
        b.endpoint(C).transmit(&frame(0x100, 7)).unwrap();
        for k in 2..=3 {
            b.advance(SimTime::from_millis(k));
            assert_eq!(b.pending(D), 0, "visible too early at tick {k}");
        }
        assert_eq!(b.in_flight(), 1);
        b.advance(SimTime::from_millis(4));
        let got = drain(&mut b, D);
        assert_eq!(got.len(), 1);
        assert_eq!(got[0].timestamp, SimTime::from_millis(4));
        assert_eq!(b.in_flight(), 0);
    }

    #[test]
    fn delivered_frames_are_stamped_with_the_delivery_time() {
        let mut b = bus(0, 64);
        b.advance(SimTime::from_micros(2500));
        b.endpoint(D).transmit(&frame(0x200, 1)).unwrap();
        b.advance(SimTime::from_micros(3500));
        b.endpoint(D).transmit(&frame(0x200, 2)).unwrap();
        let stamps: Vec<SimTime> = drain(&mut b, C).iter().map(|r| r.timestamp).collect();
        assert_eq!(
            stamps,
            vec![SimTime::from_micros(2500), SimTime::from_micros(3500)]
        );
        // advance never moves time backwards
        b.advance(SimTime::from_micros(1000));
        assert_eq!(b.now(), SimTime::from_micros(3500));
    }

    #[test]
    fn a_full_receive_queue_drops_and_counts_per_endpoint() {
        let mut b = VirtualBus::new(&VirtualBusConfig {
            endpoints: 3,
            rx_capacity: 2,
            ..VirtualBusConfig::default()
        })
        .unwrap();
        let third = b.endpoint_id(2).unwrap();
        for i in 0..5 {
            b.endpoint(C).transmit(&frame(0x100, i)).unwrap();
        }
        // The device reads one in between; the third endpoint never reads.
        let first = b.endpoint(D).receive().unwrap().unwrap();
        assert_eq!(first.frame, frame(0x100, 0));
        let d = b.counters(D).unwrap();
        let t = b.counters(third).unwrap();
        assert_eq!((d.delivered, d.rx_dropped, d.received), (2, 3, 1));
        assert_eq!((t.delivered, t.rx_dropped), (2, 3));
        assert_eq!(b.counters(C).unwrap().sent, 5);
        // The kept frames are the oldest ones.
        let kept: Vec<CanFrame> = drain(&mut b, third).iter().map(|r| r.frame).collect();
        assert_eq!(kept, vec![frame(0x100, 0), frame(0x100, 1)]);
    }

    #[test]
    fn a_full_in_flight_queue_rejects_the_transmit_and_counts_it() {
        let mut b = VirtualBus::new(&VirtualBusConfig {
            latency_ticks: 1,
            in_flight_capacity: 2,
            ..VirtualBusConfig::default()
        })
        .unwrap();
        let mut ep = b.endpoint(C);
        let result = ep.transmit_all(&[frame(0x100, 0), frame(0x100, 1), frame(0x100, 2)]);
        assert!(
            matches!(result, Err(BusError::QueueFull { capacity: 2 })),
            "{result:?}"
        );
        let c = b.counters(C).unwrap();
        assert_eq!((c.sent, c.tx_rejected), (2, 1));
        b.advance(SimTime::from_millis(1));
        assert_eq!(b.pending(D), 2);
        assert!(b.endpoint(C).transmit(&frame(0x100, 3)).is_ok());
    }

    #[test]
    fn own_echo_delivers_to_the_sender_when_turned_on() {
        let mut b = bus(0, 8);
        b.set_own_echo(C, true).unwrap();
        b.endpoint(C).transmit(&frame(0x100, 9)).unwrap();
        assert_eq!(drain(&mut b, C).len(), 1);
        assert_eq!(drain(&mut b, D).len(), 1);
    }

    #[test]
    fn an_endpoint_of_another_bus_is_an_error_not_a_panic() {
        let big = VirtualBus::new(&VirtualBusConfig {
            endpoints: 5,
            ..VirtualBusConfig::default()
        })
        .unwrap();
        let foreign = big.endpoint_id(4).unwrap();
        let mut b = bus(0, 8);
        assert!(b.endpoint_id(2).is_none());
        assert!(matches!(
            b.endpoint(foreign).transmit(&frame(0x100, 0)),
            Err(BusError::UnknownEndpoint {
                index: 4,
                endpoints: 2
            })
        ));
        assert!(b.endpoint(foreign).receive().is_err());
        assert!(b.set_own_echo(foreign, true).is_err());
        assert_eq!(b.counters(foreign), None);
    }

    #[test]
    fn drain_into_fills_the_buffer_and_leaves_the_rest_queued() {
        let mut b = bus(0, 8);
        for i in 0..5 {
            b.endpoint(D).transmit(&frame(0x200, i)).unwrap();
        }
        let blank = Received {
            frame: frame(0, 0),
            timestamp: SimTime::ZERO,
        };
        let mut buf = [blank; 3];
        assert_eq!(b.endpoint(C).drain_into(&mut buf).unwrap(), 3);
        assert_eq!(buf[2].frame, frame(0x200, 2));
        assert_eq!(b.pending(C), 2);
    }

    #[test]
    fn bus_config_rejects_out_of_bounds_values() {
        let d = VirtualBusConfig::default();
        let cases = [
            (VirtualBusConfig { endpoints: 1, ..d }, "endpoints"),
            (VirtualBusConfig { endpoints: 17, ..d }, "endpoints"),
            (
                VirtualBusConfig {
                    latency_ticks: 1001,
                    ..d
                },
                "latency_ticks",
            ),
            (
                VirtualBusConfig {
                    rx_capacity: 0,
                    ..d
                },
                "rx_capacity",
            ),
            (
                VirtualBusConfig {
                    rx_capacity: 65537,
                    ..d
                },
                "rx_capacity",
            ),
            (
                VirtualBusConfig {
                    in_flight_capacity: 0,
                    ..d
                },
                "in_flight_capacity",
            ),
        ];
        for (config, field) in cases {
            match VirtualBus::new(&config) {
                Err(BusError::InvalidConfig { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{config:?}: expected InvalidConfig({field}), got {other:?}"),
            }
        }
        let parsed: VirtualBusConfig = toml::from_str("latency_ticks = 2").unwrap();
        assert_eq!(parsed.latency_ticks, 2);
        assert!(toml::from_str::<VirtualBusConfig>("latency = 2").is_err());
    }

    #[derive(Debug, Clone)]
    enum Op {
        Transmit(usize),
        Receive(usize),
        Advance(u64),
    }

    fn op(endpoints: usize) -> impl Strategy<Value = Op> {
        prop_oneof![
            4 => (0..endpoints).prop_map(Op::Transmit),
            3 => (0..endpoints).prop_map(Op::Receive),
            2 => (0u64..3000).prop_map(Op::Advance),
        ]
    }

    fn scenario() -> impl Strategy<Value = (VirtualBusConfig, Vec<Op>)> {
        (2usize..5, 0u32..4, 1usize..6, 1usize..8, any::<bool>()).prop_flat_map(
            |(endpoints, latency_ticks, rx_capacity, in_flight_capacity, own_echo)| {
                let config = VirtualBusConfig {
                    endpoints,
                    latency_ticks,
                    rx_capacity,
                    in_flight_capacity,
                    own_echo,
                };
                (Just(config), prop::collection::vec(op(endpoints), 0..200))
            },
        )
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(128))]

        /// Frames carry (sender, per-sender sequence, transmit tick). Every receiver sees each
        /// sender's frames in transmit order, stamped with the time of the tick they became
        /// due; every frame that has become due is either delivered or counted as dropped at
        /// each receiver; every transmit attempt is either sent or counted as rejected.
        #[test]
        fn delivery_keeps_per_sender_order_and_counts_every_drop(
            (config, ops) in scenario()
        ) {
            let n = config.endpoints;
            let latency = u64::from(config.latency_ticks);
            let mut b = VirtualBus::new(&config).unwrap();
            let ids: Vec<EndpointId> = (0..n).map(|i| b.endpoint_id(i).unwrap()).collect();
            let mut attempts = vec![0u64; n];
            // accepted[s] = transmit ticks of s's accepted frames, by per-sender sequence
            let mut accepted: Vec<Vec<u64>> = vec![Vec::new(); n];
            let mut tick_times = vec![SimTime::ZERO];
            let mut last_seen: Vec<Vec<Option<u16>>> = vec![vec![None; n]; n];

            let mut check = |r: &Received, at: usize, accepted: &Vec<Vec<u64>>,
                             tick_times: &Vec<SimTime>| -> Result<(), TestCaseError> {
                let d = r.frame.data();
                let (s, seq) = (usize::from(d[0]), u16::from_le_bytes([d[1], d[2]]));
                let tx_tick = u64::from(u32::from_le_bytes([d[3], d[4], d[5], d[6]]));
                prop_assert!(s != at || config.own_echo, "own frame without echo");
                if let Some(prev) = last_seen[at][s] {
                    prop_assert!(seq > prev, "order broken: {} after {} from {}", seq, prev, s);
                }
                last_seen[at][s] = Some(seq);
                prop_assert_eq!(accepted[s][usize::from(seq)], tx_tick);
                let due = tx_tick + latency;
                prop_assert_eq!(r.timestamp, tick_times[due as usize]);
                Ok(())
            };

            for op in &ops {
                match *op {
                    Op::Transmit(s) => {
                        attempts[s] += 1;
                        let seq = accepted[s].len() as u16;
                        let mut data = [0u8; 7];
                        data[0] = s as u8;
                        data[1..3].copy_from_slice(&seq.to_le_bytes());
                        data[3..7].copy_from_slice(&(b.tick() as u32).to_le_bytes());
                        let f = CanFrame::standard(0x100 + s as u16, &data).unwrap();
                        match b.endpoint(ids[s]).transmit(&f) {
                            Ok(()) => accepted[s].push(b.tick()),
                            Err(BusError::QueueFull { .. }) => {}
                            Err(e) => return Err(TestCaseError::fail(e.to_string())),
                        }
                    }
                    Op::Receive(r) => {
                        if let Some(got) = b.endpoint(ids[r]).receive().unwrap() {
                            check(&got, r, &accepted, &tick_times)?;
                        }
                    }
                    Op::Advance(dt_us) => {
                        let now = b.now() + std::time::Duration::from_micros(dt_us);
                        b.advance(now);
                        tick_times.push(now);
                    }
                }
            }
            for (r, &id) in ids.iter().enumerate() {
                while let Some(got) = b.endpoint(id).receive().unwrap() {
                    check(&got, r, &accepted, &tick_times)?;
                }
            }

            let tick = b.tick();
            let mut in_flight = 0u64;
            for s in 0..n {
                let c = b.counters(ids[s]).unwrap();
                prop_assert_eq!(c.sent + c.tx_rejected, attempts[s]);
                prop_assert_eq!(c.sent, accepted[s].len() as u64);
                in_flight += accepted[s].iter().filter(|&&t| t + latency > tick).count() as u64;
            }
            prop_assert_eq!(b.in_flight() as u64, in_flight);
            for (r, &id) in ids.iter().enumerate() {
                let due_for_r: u64 = (0..n)
                    .filter(|&s| s != r || config.own_echo)
                    .map(|s| accepted[s].iter().filter(|&&t| t + latency <= tick).count() as u64)
                    .sum();
                let c = b.counters(id).unwrap();
                prop_assert_eq!(c.delivered + c.rx_dropped, due_for_r);
                prop_assert_eq!(c.received, c.delivered);
            }
        }
    }
}
