//! What the writer thread tells the rest of the process while it runs.

use std::io;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use firmware_sim::SimTime;

use super::{RecordError, error_chain};

/// `written_until_ns` before the first chunk reached the output.
const NOTHING_WRITTEN: u64 = u64::MAX;

/// The live state of a recording, shared by the [`RecordSink`](super::RecordSink), the
/// [`RecorderHandle`](super::RecorderHandle) and anyone holding a clone of the `Arc` that
/// [`RecorderHandle::status`](super::RecorderHandle::status) gives.
///
/// The writer thread updates it; every reader method is one atomic load (plus, for
/// [`RecorderStatus::failure`], one acquire load of a `OnceLock`), takes no lock and
/// allocates nothing, so the tick may call [`RecorderStatus::failed`] every tick.
///
/// The moment writing fails (disk full, I/O error, a refused MCAP record) the writer thread
/// stores a [`WriterFailure`], raises [`RecorderStatus::failed`] and stops; from then on
/// every [`RecordSink::push`](super::RecordSink::push) returns `false` at once and counts a
/// dropped record. The full error, with its causes, comes from
/// [`RecorderHandle::finish`](super::RecorderHandle::finish) as before.
#[derive(Debug)]
pub struct RecorderStatus {
    failed: AtomicBool,
    failure: OnceLock<WriterFailure>,
    chunks_written: AtomicU64,
    written_until_ns: AtomicU64,
}

/// What a failed writer thread left behind: enough for a warning the moment it happens.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WriterFailure {
    /// The error and its causes, `outer: inner: ...`, as [`RecorderHandle::finish`](super::RecorderHandle::finish)
    /// will report it.
    pub message: String,
    /// The kind of the innermost I/O error, when an I/O error caused it
    /// ([`io::ErrorKind::StorageFull`] for a full disk).
    pub io_kind: Option<io::ErrorKind>,
    /// Chunks of messages that had reached the output before the failure. The output may
    /// hold one more complete chunk: one whose own write succeeded just before a later write
    /// (its message indexes, the flush) failed.
    pub chunks_written: u64,
    /// Log time of the last message in those chunks: the output holds everything recorded up
    /// to here. `None` when not even one chunk got out.
    pub written_until: Option<SimTime>,
}

impl Default for RecorderStatus {
    fn default() -> Self {
        RecorderStatus {
            failed: AtomicBool::new(false),
            failure: OnceLock::new(),
            chunks_written: AtomicU64::new(0),
            written_until_ns: AtomicU64::new(NOTHING_WRITTEN),
        }
    }
}

impl RecorderStatus {
    /// True once the writer thread has failed. One acquire load of an atomic (a plain load
    /// on x86-64): cheap enough for every tick. [`RecorderStatus::failure`] says what
    /// happened.
    #[inline]
    pub fn failed(&self) -> bool {
        self.failed.load(Ordering::Acquire)
    }

    /// The flag behind [`RecorderStatus::failed`], for
    /// [`StopWhen::or_flag`](crate::runtime::exec::StopWhen::or_flag): a run loop given it stops at the first
    /// tick after a recorder failure.
    pub fn failed_flag(&self) -> &AtomicBool {
        &self.failed
    }

    /// What made the writer fail, once it has (set before [`RecorderStatus::failed`] turns
    /// true, so a reader that saw the flag finds it).
    pub fn failure(&self) -> Option<&WriterFailure> {
        self.failure.get()
    }

    /// Chunks of messages that have reached the output (written and flushed to the OS; a
    /// crash of the process from here on does not lose them). The chunk of schemas and
    /// channels at the start of a recording is not counted.
    pub fn chunks_written(&self) -> u64 {
        self.chunks_written.load(Ordering::Acquire)
    }

    /// Log time of the last message in those chunks; `None` before the first one.
    pub fn written_until(&self) -> Option<SimTime> {
        match self.written_until_ns.load(Ordering::Acquire) {
            NOTHING_WRITTEN => None,
            ns => Some(SimTime::from_nanos(ns)),
        }
    }

    /// The writer thread: a chunk ending at log time `end_ns` has reached the output.
    pub(crate) fn chunk_written(&self, end_ns: u64) {
        // Times only go up here: the writer keeps the running maximum.
        self.written_until_ns.store(end_ns, Ordering::Release);
        self.chunks_written.fetch_add(1, Ordering::AcqRel);
    }

    /// The writer thread: writing failed with `err`. The first failure wins.
    pub(crate) fn fail(&self, err: &RecordError) {
        self.failure.get_or_init(|| WriterFailure {
            message: error_chain(err),
            io_kind: io_kind(err),
            chunks_written: self.chunks_written(),
            written_until: self.written_until(),
        });
        self.failed.store(true, Ordering::Release);
    }
}

/// The kind of the innermost `io::Error` among `err` and its sources.
fn io_kind(err: &(dyn std::error::Error + 'static)) -> Option<io::ErrorKind> {
    let mut found = None;
    let mut cur = Some(err);
    while let Some(e) = cur {
        if let Some(io) = e.downcast_ref::<io::Error>() {
            found = Some(io.kind());
        }
        cur = e.source();
    }
    found
}
