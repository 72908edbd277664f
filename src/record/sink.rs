//! The producer end: what the real-time tick pushes records into.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use firmware_sim::util::time::SimTime;
use rtrb::{Producer, PushError};

use super::Backpressure;
use super::payload::{Record, Stamped};
use super::status::RecorderStatus;

/// Spins before the blocking policy starts yielding the CPU.
const SPINS_BEFORE_YIELD: u32 = 64;

/// Yields before the blocking policy starts sleeping.
const YIELDS_BEFORE_SLEEP: u32 = 64;

/// How long a blocked push sleeps between looks at the ring, once spinning and yielding
/// have not made room. A few records' worth of the writer's time: short against the
/// refill it waits for, long enough not to burn a core another thread could use.
const BLOCKED_SLEEP: std::time::Duration = std::time::Duration::from_micros(50);

/// A blocked push waits until this fraction (1/n) of the ring is free, so that producer
/// and writer do not trade the ring's indexes back and forth one record at a time.
const REFILL_DIVISOR: usize = 8;

/// The producer end of a recording: owned by the thread that runs the tick.
///
/// [`RecordSink::push`] never allocates and never takes a lock. With
/// [`Backpressure::Drop`] it is wait-free: a full ring costs one atomic increment. With
/// [`Backpressure::Block`] a full ring makes it spin, then yield, then sleep in short
/// steps until the writer thread has freed an eighth of the ring.
///
/// Dropping the sink tells the writer thread that no more records come: it drains the
/// ring, writes `/stats` and finishes the file on its own, so a file is complete even when
/// the tick thread unwinds from a panic. [`RecorderHandle::finish`](super::RecorderHandle::finish)
/// then only collects the result.
pub struct RecordSink {
    producer: Producer<Stamped>,
    policy: Backpressure,
    dropped: Arc<AtomicU64>,
    status: Arc<RecorderStatus>,
}

impl core::fmt::Debug for RecordSink {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("RecordSink")
            .field("policy", &self.policy)
            .field("capacity", &self.producer.buffer().capacity())
            .field("dropped", &self.dropped())
            .field("writer_failed", &self.writer_failed())
            .finish()
    }
}

impl RecordSink {
    pub(crate) fn new(
        producer: Producer<Stamped>,
        policy: Backpressure,
        dropped: Arc<AtomicU64>,
        status: Arc<RecorderStatus>,
    ) -> Self {
        RecordSink {
            producer,
            policy,
            dropped,
            status,
        }
    }

    /// Queues `record` stamped with `time` (its MCAP log and publish time). Returns `true`
    /// when it was queued, `false` when it was dropped and counted: the ring was full under
    /// [`Backpressure::Drop`], or the writer thread is gone (finished or failed) under either
    /// policy, so a blocking push can never hang.
    #[inline]
    pub fn push(&mut self, time: SimTime, record: impl Into<Record>) -> bool {
        let mut item = Stamped {
            time,
            record: record.into(),
        };
        loop {
            if self.producer.is_abandoned() {
                self.count_drop();
                return false;
            }
            match self.producer.push(item) {
                Ok(()) => return true,
                Err(PushError::Full(back)) => match self.policy {
                    Backpressure::Drop => {
                        self.count_drop();
                        return false;
                    }
                    Backpressure::Block => {
                        item = back;
                        self.wait_for_room();
                    }
                },
            }
        }
    }

    /// Under [`Backpressure::Block`], after a push found the ring full: waits until an
    /// eighth of it is free or the writer is gone.
    #[cold]
    fn wait_for_room(&self) {
        let want = (self.producer.buffer().capacity() / REFILL_DIVISOR).max(1);
        let mut waits = 0u32;
        while self.producer.slots() < want && !self.producer.is_abandoned() {
            if waits < SPINS_BEFORE_YIELD {
                core::hint::spin_loop();
            } else if waits < SPINS_BEFORE_YIELD + YIELDS_BEFORE_SLEEP {
                std::thread::yield_now();
            } else {
                std::thread::sleep(BLOCKED_SLEEP);
            }
            waits = waits.saturating_add(1);
        }
    }

    #[inline]
    fn count_drop(&self) {
        self.dropped.fetch_add(1, Ordering::Relaxed);
    }

    /// Records dropped so far.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Free slots in the ring right now.
    pub fn free_slots(&self) -> usize {
        self.producer.slots()
    }

    /// The backpressure policy.
    pub fn policy(&self) -> Backpressure {
        self.policy
    }

    /// True once the writer thread has failed (disk full, I/O error): one atomic load, no
    /// lock, no allocation, so the tick may ask every tick. From then on every push
    /// returns `false` and counts a drop. [`RecordSink::status`] says what failed.
    #[inline]
    pub fn writer_failed(&self) -> bool {
        self.status.failed()
    }

    /// The recording's live status (the same one [`RecorderHandle::status`](super::RecorderHandle::status) gives).
    pub fn status(&self) -> &RecorderStatus {
        &self.status
    }
}

macro_rules! into_record {
    ($($ty:ty => $variant:ident),* $(,)?) => {
        $(impl From<$ty> for Record {
            fn from(v: $ty) -> Record {
                Record::$variant(v)
            }
        })*
    };
}

// The unambiguous payloads convert into their record directly; wrenches and CAN frames
// need the variant spelled out (`Record::FtMeasured(..)`, `Record::CanRx(..)`).
into_record! {
    super::payload::TwistRecord => CmdTwist,
    super::payload::PoseRecord => ToolPose,
    super::payload::JointStateRecord => JointState,
    super::payload::PolicyTermsRecord => PolicyTerms,
    super::payload::ContactRecord => Contact,
    super::payload::TimingRecord => Timing,
    super::payload::EventRecord => Event,
}
