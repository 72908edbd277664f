//! The writer thread and the handle that finishes it.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;
use std::sync::Arc;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering, fence};
use std::thread::JoinHandle;
use std::time::Duration;

use firmware_sim::util::time::SimTime;
use mcap::records::{MessageHeader, Metadata};
use mcap::write::NoSeek;
use rtrb::{Consumer, RingBuffer};

use super::encode::{JsonBuf, StatsPayload};
use super::output::{OutputPlan, commit, create_partial, prepare_output};
use super::payload::{Stamped, Topic};
use super::schema::schema_for;
use super::sink::RecordSink;
use super::status::RecorderStatus;
use super::{RecordCompression, RecordError, RecordStats, RecorderOptions, RunMetadata};

/// How long the writer sleeps when the ring is empty.
const IDLE_SLEEP: Duration = Duration::from_millis(1);

/// Most records the writer takes from the ring before it hands their slots back.
const BATCH: usize = 1024;

/// Bytes a Message record takes inside a chunk besides its payload: opcode (1), record
/// length (8), channel id (2), sequence (4), log time (8), publish time (8).
const MESSAGE_RECORD_OVERHEAD: u64 = 31;

/// Opens recordings: one MCAP file per run, fed by a [`RecordSink`] and written by a
/// thread that a [`RecorderHandle`] owns.
///
/// # File layout
///
/// - Header profile `""`, library `hilbench/<version> (mcap-rust/<version>)`.
/// - One schema (encoding `jsonschema`) and one channel (message encoding `json`) per
///   [`Topic`](crate::record::Topic), added in [`Topic::ALL`](crate::record::Topic::ALL) order, so channel ids are fixed: `index + 1`.
/// - A Metadata record named `hilbench` right after the channels, with the keys
///   `scenario` (the scenario TOML text), `scenario_name`, `seed` (decimal) and
///   `hilbench_version`, plus the caller's extra keys ([`RunMetadata::extra`](crate::record::RunMetadata::extra)).
/// - Messages in push order; log time = publish time = the record's [`SimTime`](firmware_sim::util::time::SimTime) in ns;
///   sequence numbers count per channel from 1.
/// - One `/stats` message at the end, stamped with the latest record time.
/// - A Metadata record named [`TRAILER_METADATA`] after it, with what the caller gave
///   [`RecorderHandle::set_trailer`]; the bench puts its timing report there (see
///   [`WAKE_LATENCY_HISTOGRAM_KEY`](crate::session::bench::WAKE_LATENCY_HISTOGRAM_KEY)).
/// - Zstd chunks at [`RecorderOptions::zstd_level`](crate::record::RecorderOptions::zstd_level)
///   (or none) compressed on the writer thread itself (`compression_threads(0)`),
///   so the output depends only on the records: nothing from the wall clock goes in, and the
///   same records give a byte-identical file.
///
/// # Chunks and crashes
///
/// The recorder, not the `mcap` crate, decides where a chunk ends: before the message that
/// would take it past [`RecorderOptions::chunk_size_bytes`](crate::RecorderOptions::chunk_size_bytes)
/// uncompressed, or whose log time lies [`RecorderOptions::chunk_duration_ms`](crate::RecorderOptions::chunk_duration_ms)
/// or more from the chunk's first message (default 1 s), whichever comes first. Both depend
/// only on the records, so chunking is as deterministic as the rest. (So a chunk is closed
/// by the next message, not by a clock: a recording that stops receiving records keeps its
/// open chunk in memory until the next one or the end. The bench records every tick.)
///
/// Each chunk is finished in memory (the crate's `disable_seeking` mode: header, compressed
/// data and CRC are complete before any of it is written) and then written in one piece with
/// its message indexes, and the output is flushed. The output is never seeked (it is wrapped
/// in `mcap::write::NoSeek`, which fails any seek), so the file only ever grows by complete
/// records. A process killed at any moment leaves: magic, header, schemas, channels, the
/// `hilbench` metadata, every completed chunk with its indexes, and at most the head of one
/// more chunk that was being written. What is lost is the open chunk (at most one chunk's
/// size or duration of log time) plus whatever was still in the ring.
/// [`scan_recording`](crate::record::scan_recording) reads such a file up to its last complete chunk,
/// [`recover_recording`](crate::record::recover_recording) turns it into a finished one, and any
/// streaming MCAP reader (Python `mcap`'s `StreamReader`, `mcap recover`) reads it up to there.
///
/// # Topics
///
/// Every message has `timestamp: {sec, nsec}` (simulated time; for CAN frames the frame's
/// own bus timestamp). Vectors are `{x, y, z}` objects so Foxglove plots paths like
/// `/ft/measured.force.z` directly. Non-finite floats are written as `null`.
///
/// | topic | schema | fields |
/// |---|---|---|
/// | `/ft/measured` | `hilbench.WrenchStamped` | `frame_id` (`"ft_sensor"`), `force` (N), `torque` (N m): the wrench decoded from the sensor |
/// | `/ft/true` | `hilbench.WrenchStamped` | same, the wrench the plant really applied |
/// | `/cmd/twist` | `hilbench.TwistStamped` | `frame_id`, `linear` (m/s), `angular` (rad/s) |
/// | `/arm/tool_twist` | `hilbench.TwistStamped` | the same fields: the twist the arm executed, `J(q) qdot` of its reported joints, in the frame of `/cmd/twist` |
/// | `/arm/tool_pose` | `foxglove.PoseInFrame` | `frame_id`, `pose.position` (m), `pose.orientation` (quaternion) |
/// | `/arm/joint_state` | `hilbench.JointState` | `name[6]`, `position[6]` (rad), `velocity[6]` (rad/s) |
/// | `/policy/terms` | `hilbench.PolicyTerms` | `gate`, `force_error_y_n`, `force_error_z_n`, `tau_x_nm`, `tau_y_nm`, `wrench.{force,torque}`, `twist.{linear,angular}` |
/// | `/truth/contact` | `hilbench.Contact` | `in_contact`, `depth_m`, `misalignment_rad` |
/// | `/estimate/contact` | `hilbench.Contact` | the same, estimated by `hilbench control` (no ground truth there) |
/// | `/exec/timing` | `hilbench.ExecTiming` | `tick`, `wake_latency_ns`, `task_exec_ns[]`, `overrun` |
/// | `/can/rx`, `/can/tx` | `hilbench.CanFrame` | `bus`, `direction`, `id`, `extended`, `rtr`, `dlc`, `data[]` (bytes), `data_hex` |
/// | `/events` | `hilbench.Event` | `kind` ([`EventKind::as_str`](crate::record::EventKind::as_str)), `code`, `value`, `detail` |
/// | `/faults` | `hilbench.Fault` | `index` (in the scenario's `[[faults]]`, from 1), `kind`, `phase` (`start`, `end`), `affected` |
/// | `/stats` | `hilbench.RecorderStats` | `dropped_records`, `records_written`, `messages.<topic key>` |
///
/// # Finishing
///
/// The file is complete (summary, indexes, footer) once the writer thread finishes it,
/// which happens when any of these happens first:
/// - [`RecorderHandle::finish`] is called: the writer drains what is in the ring and stops;
///   records pushed afterwards are dropped and counted on the sink;
/// - the [`RecordSink`] is dropped (normal end, or a panic unwinding the tick thread);
/// - the [`RecorderHandle`] is dropped (its `Drop` finishes and joins, dropping errors).
///
/// A file recording ([`Recorder::create`], [`Recorder::create_at`]) is written to a hidden
/// temporary file beside the target, `.<file name>.<pid>.partial`
/// ([`partial_path`](crate::record::partial_path)); when the file is complete the writer thread
/// flushes it, fsyncs it, renames it over the target and fsyncs the directory. Until then a
/// file already at the target is untouched. If writing fails, or the process dies first
/// (SIGKILL, SIGHUP, SIGUSR1, a power loss), the partial file stays where it is with every
/// completed chunk in it, and the target is not touched.
///
/// On Ctrl-C, install a handler that sets a flag the run loop polls, then drop the sink
/// or call `finish`.
///
/// # Failures
///
/// When writing fails the writer thread records a [`WriterFailure`](crate::record::WriterFailure) in
/// the [`RecorderStatus`] (see [`RecordSink::writer_failed`], [`RecorderHandle::status`]) at
/// once and stops; pushes then return `false` and count drops, so the run goes on without
/// blocking and can stop or warn as it sees fit. [`RecorderHandle::finish`] returns the error.
#[derive(Debug)]
pub struct Recorder {
    _private: (),
}

impl Recorder {
    /// Records to `path`, checked with [`prepare_output`] (no input files to protect):
    /// written to the partial file beside it and renamed into place when complete (see
    /// "Finishing"). An existing regular file is replaced only then; a symbolic link, a
    /// directory or a device is refused.
    pub fn create(
        path: &Path,
        meta: &RunMetadata,
        opts: RecorderOptions,
    ) -> Result<(RecordSink, RecorderHandle<BufWriter<File>>), RecordError> {
        let plan = prepare_output(path, &[])?;
        Self::create_at(&plan, meta, opts)
    }

    /// Records to a planned output (from [`prepare_output`], which the caller used to refuse
    /// its input files and learn whether a file is replaced). Creates the partial file,
    /// refusing one that already exists ([`RecordError::PartialExists`]).
    pub fn create_at(
        plan: &OutputPlan,
        meta: &RunMetadata,
        opts: RecorderOptions,
    ) -> Result<(RecordSink, RecorderHandle<BufWriter<File>>), RecordError> {
        // Check everything that can be refused before a file exists.
        opts.validate()?;
        meta.to_map()?;
        let out = create_partial(plan)?;
        let (sink, mut prepared) = match Prepared::new(out, meta, opts) {
            Ok(v) => v,
            Err(e) => {
                // Nothing worth keeping was written (the header at most): remove it, or
                // name it in the error when that fails too.
                return Err(match std::fs::remove_file(plan.partial()) {
                    Ok(()) => e,
                    Err(_) => unfinished(plan, e),
                });
            }
        };
        let commit_plan = plan.clone();
        prepared.destination = Some(Destination {
            plan: plan.clone(),
            commit: Box::new(move |w| commit(&commit_plan, w)),
        });
        Ok((sink, prepared.spawn()?))
    }

    /// Like [`Recorder::create`], into any output (e.g. `Cursor<Vec<u8>>`, a pipe, a socket):
    /// it is only ever appended to, never seeked. [`RecorderHandle::finish_into_inner`] gives
    /// it back. There is no partial file and no rename: the caller owns the output.
    pub fn create_with_writer<W: Write + Send + 'static>(
        out: W,
        meta: &RunMetadata,
        opts: RecorderOptions,
    ) -> Result<(RecordSink, RecorderHandle<W>), RecordError> {
        let (sink, prepared) = Prepared::new(out, meta, opts)?;
        Ok((sink, prepared.spawn()?))
    }
}

/// Holds everything the `mcap` writer writes until it flushes, then hands it on in one
/// `write_all`: the writer flushes once per chunk, after the chunk and its message indexes, so
/// the output (and behind a `BufWriter`, the file) only ever sees whole chunks. Without it the
/// crate's separate writes of a record's prefix and body could straddle a `BufWriter` flush
/// and leave a write ending inside a record. Holds at most one chunk and its indexes.
struct WholeFlushes<W: Write> {
    inner: W,
    staged: Vec<u8>,
}

impl<W: Write> WholeFlushes<W> {
    fn new(inner: W) -> Self {
        WholeFlushes {
            inner,
            staged: Vec::new(),
        }
    }

    /// The output, after what is still held (the summary and footer `finish` wrote) went to it.
    fn into_inner(mut self) -> std::io::Result<W> {
        self.inner.write_all(&self.staged)?;
        Ok(self.inner)
    }
}

impl<W: Write> Write for WholeFlushes<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.staged.extend_from_slice(buf);
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        let staged = std::mem::take(&mut self.staged);
        let written = self.inner.write_all(&staged);
        // Keep the buffer's capacity for the next chunk.
        self.staged = staged;
        self.staged.clear();
        written?;
        self.inner.flush()
    }
}

/// The step that puts a finished file recording in place.
type Commit<W> = Box<dyn FnOnce(&mut W) -> Result<(), RecordError> + Send>;

/// A file recording's plan and its commit step.
struct Destination<W> {
    plan: OutputPlan,
    commit: Commit<W>,
}

/// A recording whose file is open and whose ring exists, before its writer thread runs.
pub(crate) struct Prepared<W: Write> {
    out: Output<W>,
    consumer: Consumer<Stamped>,
    dropped: Arc<AtomicU64>,
    trailer: Arc<Mutex<BTreeMap<String, String>>>,
    status: Arc<RecorderStatus>,
    destination: Option<Destination<W>>,
}

/// The writer thread's side of the file: the MCAP writer and the per-channel counters.
struct Output<W: Write> {
    writer: mcap::Writer<NoSeek<WholeFlushes<W>>>,
    channel_ids: [u16; Topic::COUNT],
    json: JsonBuf,
    sequence: [u32; Topic::COUNT],
    per_topic: [u64; Topic::COUNT],
    end_time: SimTime,
    chunk: OpenChunk,
    chunk_limit_bytes: u64,
    chunk_limit_ns: u64,
    status: Arc<RecorderStatus>,
}

/// What the chunk being built holds so far (the recorder's own count; the `mcap` writer
/// closes a chunk only when told to).
#[derive(Debug, Clone, Copy, Default)]
struct OpenChunk {
    messages: u64,
    /// Uncompressed bytes of its records.
    bytes: u64,
    first_ns: u64,
    last_ns: u64,
}

impl OpenChunk {
    /// True when a message of `len` record bytes at `t_ns` must start a new chunk: it would
    /// take this one past `limit_bytes`, or make its log-time span reach `limit_ns`. An
    /// empty chunk takes any message.
    fn is_full_for(&self, len: u64, t_ns: u64, limit_bytes: u64, limit_ns: u64) -> bool {
        if self.messages == 0 {
            return false;
        }
        let span = self.last_ns.max(t_ns) - self.first_ns.min(t_ns);
        self.bytes + len > limit_bytes || span >= limit_ns
    }

    fn add(&mut self, len: u64, t_ns: u64) {
        if self.messages == 0 {
            self.first_ns = t_ns;
            self.last_ns = t_ns;
        }
        self.messages += 1;
        self.bytes += len;
        self.first_ns = self.first_ns.min(t_ns);
        self.last_ns = self.last_ns.max(t_ns);
    }
}

impl<W: Write + Send + 'static> Prepared<W> {
    pub(crate) fn new(
        out: W,
        meta: &RunMetadata,
        opts: RecorderOptions,
    ) -> Result<(RecordSink, Self), RecordError> {
        opts.validate()?;
        let metadata = meta.to_map()?;
        let compression = match opts.compression {
            RecordCompression::Zstd => Some(mcap::Compression::Zstd),
            RecordCompression::None => None,
        };
        let mut writer = mcap::WriteOptions::new()
            .profile("")
            .library(format!(
                "hilbench/{} ({})",
                env!("CARGO_PKG_VERSION"),
                mcap::LIBRARY_IDENTIFIER
            ))
            .compression(compression)
            .compression_level(opts.zstd_level)
            // No worker pool: compress on this thread, deterministically.
            .compression_threads(0)
            // Chunks end where `Output::write_json` says, never on the crate's own count.
            .chunk_size(None)
            // Each chunk is built in memory and written whole; the output is never seeked.
            .disable_seeking(true)
            .create(NoSeek::new(WholeFlushes::new(out)))?;
        let no_metadata = BTreeMap::new();
        let mut channel_ids = [0u16; Topic::COUNT];
        for topic in Topic::ALL {
            let (name, schema) = schema_for(topic);
            let schema_id = writer.add_schema(name, "jsonschema", &schema)?;
            channel_ids[topic.index()] =
                writer.add_channel(schema_id, topic.name(), "json", &no_metadata)?;
        }
        writer.write_metadata(&Metadata {
            name: "hilbench".to_string(),
            metadata,
        })?;
        let (producer, consumer) = RingBuffer::new(opts.ring_capacity);
        let dropped = Arc::new(AtomicU64::new(0));
        let status = Arc::new(RecorderStatus::default());
        let sink = RecordSink::new(
            producer,
            opts.backpressure,
            Arc::clone(&dropped),
            Arc::clone(&status),
        );
        Ok((
            sink,
            Prepared {
                out: Output {
                    writer,
                    channel_ids,
                    json: JsonBuf::with_capacity(1024),
                    sequence: [0; Topic::COUNT],
                    per_topic: [0; Topic::COUNT],
                    end_time: SimTime::ZERO,
                    chunk: OpenChunk::default(),
                    chunk_limit_bytes: opts.chunk_size_bytes,
                    chunk_limit_ns: opts.chunk_duration_ms.saturating_mul(1_000_000),
                    status: Arc::clone(&status),
                },
                consumer,
                dropped,
                trailer: Arc::new(Mutex::new(BTreeMap::new())),
                status,
                destination: None,
            },
        ))
    }

    pub(crate) fn spawn(self) -> Result<RecorderHandle<W>, RecordError> {
        let shutdown = Arc::new(AtomicBool::new(false));
        let dropped = Arc::clone(&self.dropped);
        let trailer = Arc::clone(&self.trailer);
        let status = Arc::clone(&self.status);
        let stop = Arc::clone(&shutdown);
        let thread = std::thread::Builder::new()
            .name("hilbench-rec".to_string())
            .spawn(move || self.run(&stop))?;
        Ok(RecorderHandle {
            thread: Some(thread),
            shutdown,
            trailer,
            dropped,
            status,
        })
    }

    /// The writer thread: [`write_all`], then, for a file recording, the commit step. Any
    /// failure is published on the status before the ring is let go, so a push that finds
    /// the writer gone also finds [`RecorderStatus::failed`] set.
    fn run(self, shutdown: &AtomicBool) -> WriterResult<W> {
        let Prepared {
            out,
            mut consumer,
            dropped,
            trailer,
            status,
            destination,
        } = self;
        let written = write_all(out, &mut consumer, &dropped, &trailer, shutdown);
        let result = match (written, destination) {
            (Ok((stats, mut inner)), Some(d)) => (d.commit)(&mut inner)
                .map(|()| (stats, inner))
                .map_err(|e| unfinished(&d.plan, e)),
            (Err(e), Some(d)) => Err(unfinished(&d.plan, e)),
            (r, None) => r,
        };
        if let Err(e) = &result {
            status.fail(e);
        }
        drop(consumer);
        result
    }
}

/// The writer loop ([`write_records`]), then the summary and footer. On a failure the
/// `mcap` writer is taken apart without finishing, so nothing more (no summary that counts
/// messages the file may lack) is written after the error.
fn write_all<W: Write>(
    mut out: Output<W>,
    consumer: &mut Consumer<Stamped>,
    dropped: &AtomicU64,
    trailer: &Mutex<BTreeMap<String, String>>,
    shutdown: &AtomicBool,
) -> WriterResult<W> {
    let written = write_records(&mut out, consumer, dropped, trailer, shutdown);
    let Output {
        mut writer,
        per_topic,
        end_time,
        ..
    } = out;
    let finished = written.and_then(|stats| {
        writer.finish()?;
        Ok(stats)
    });
    let (records_written, dropped_records) = match finished {
        Ok(v) => v,
        Err(e) => {
            // The output as it is; dropped here, not finished.
            drop(writer.into_inner());
            return Err(e);
        }
    };
    let mut inner = writer.into_inner().into_inner().into_inner()?;
    inner.flush()?;
    Ok((
        RecordStats {
            records_written,
            dropped_records,
            per_topic,
            end_time,
        },
        inner,
    ))
}

/// Drains the ring until the sink is gone or a shutdown is asked, then writes `/stats`
/// and the trailer. Returns the records written (without `/stats`) and the drops counted
/// in `/stats`.
fn write_records<W: Write>(
    out: &mut Output<W>,
    consumer: &mut Consumer<Stamped>,
    dropped: &AtomicU64,
    trailer: &Mutex<BTreeMap<String, String>>,
    shutdown: &AtomicBool,
) -> Result<(u64, u64), RecordError> {
    loop {
        if shutdown.load(Ordering::Acquire) {
            // Write what is queued now and stop, even if the producer keeps pushing.
            let queued = consumer.slots();
            out.drain(consumer, queued)?;
            break;
        }
        let queued = consumer.slots();
        if queued > 0 {
            out.drain(consumer, queued.min(BATCH))?;
        } else if consumer.is_abandoned() {
            // Pair with the producer's release on drop so its last pushes are
            // visible, then look once more before stopping.
            fence(Ordering::Acquire);
            if consumer.is_empty() {
                break;
            }
        } else {
            std::thread::sleep(IDLE_SLEEP);
        }
    }
    let records_written = out.per_topic.iter().sum();
    let dropped_records = dropped.load(Ordering::Relaxed);
    let end_time = out.end_time;
    out.json.encode_stats(
        end_time,
        &StatsPayload {
            dropped_records,
            records_written,
            per_topic: &out.per_topic,
        },
    );
    out.write_json(Topic::Stats, end_time)?;
    out.close_chunk()?;
    let trailer = std::mem::take(&mut *trailer.lock().unwrap_or_else(|p| p.into_inner()));
    if !trailer.is_empty() {
        out.writer.write_metadata(&Metadata {
            name: TRAILER_METADATA.to_string(),
            metadata: trailer,
        })?;
    }
    Ok((records_written, dropped_records))
}

/// `err` from a file recording, naming the target and the partial file that holds what was
/// written.
fn unfinished(plan: &OutputPlan, err: RecordError) -> RecordError {
    match err {
        // Already says where everything is.
        e @ RecordError::Commit { .. } => e,
        e => RecordError::Unfinished {
            target: plan.target().to_path_buf(),
            partial: plan.partial().to_path_buf(),
            error: Box::new(e),
        },
    }
}

impl<W: Write> Output<W> {
    /// Writes the next `n` queued records straight from the ring's slots, then frees them
    /// all at once (one release store per batch instead of one per record).
    fn drain(&mut self, consumer: &mut Consumer<Stamped>, n: usize) -> Result<(), RecordError> {
        let Ok(chunk) = consumer.read_chunk(n) else {
            return Ok(());
        };
        let (first, second) = chunk.as_slices();
        for item in first.iter().chain(second) {
            self.json.encode(item.time, &item.record);
            self.write_json(item.record.topic(), item.time)?;
            self.end_time = self.end_time.max(item.time);
        }
        chunk.commit_all();
        Ok(())
    }

    /// Writes the JSON buffer as the next message of `topic`, first closing the open chunk
    /// when this message does not fit in it (see "Chunks and crashes" on [`Recorder`]).
    fn write_json(&mut self, topic: Topic, time: SimTime) -> Result<(), RecordError> {
        let t_ns = time.as_nanos();
        let len = MESSAGE_RECORD_OVERHEAD + self.json.as_bytes().len() as u64;
        if self
            .chunk
            .is_full_for(len, t_ns, self.chunk_limit_bytes, self.chunk_limit_ns)
        {
            self.close_chunk()?;
        }
        let i = topic.index();
        self.sequence[i] = self.sequence[i].wrapping_add(1);
        self.writer.write_to_known_channel(
            &MessageHeader {
                channel_id: self.channel_ids[i],
                sequence: self.sequence[i],
                log_time: t_ns,
                publish_time: t_ns,
            },
            self.json.as_bytes(),
        )?;
        self.chunk.add(len, t_ns);
        self.per_topic[i] += 1;
        Ok(())
    }

    /// Ends the open chunk, if any: the `mcap` writer finishes it in memory, writes it and
    /// its message indexes, and flushes the output; then the status counts it.
    fn close_chunk(&mut self) -> Result<(), RecordError> {
        if self.chunk.messages == 0 {
            return Ok(());
        }
        self.writer.flush()?;
        let until = self
            .status
            .written_until()
            .map_or(self.chunk.last_ns, |t| t.as_nanos().max(self.chunk.last_ns));
        self.status.chunk_written(until);
        self.chunk = OpenChunk::default();
        Ok(())
    }
}

type WriterResult<W> = Result<(RecordStats, W), RecordError>;

/// Owns the writer thread of a recording. Call [`RecorderHandle::finish`] at the end of the
/// run to get the counters and any error; dropping the handle finishes the file too but
/// throws errors away.
pub struct RecorderHandle<W: Write + Send + 'static = BufWriter<File>> {
    thread: Option<JoinHandle<WriterResult<W>>>,
    shutdown: Arc<AtomicBool>,
    dropped: Arc<AtomicU64>,
    trailer: Arc<Mutex<BTreeMap<String, String>>>,
    status: Arc<RecorderStatus>,
}

/// Name of the MCAP Metadata record written at the end of a file with what is known only
/// then (see [`RecorderHandle::set_trailer`]).
pub const TRAILER_METADATA: &str = "hilbench_end";

impl<W: Write + Send + 'static> core::fmt::Debug for RecorderHandle<W> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("RecorderHandle")
            .field("running", &!self.is_finished())
            .field("dropped", &self.dropped.load(Ordering::Relaxed))
            .field("status", &self.status)
            .finish()
    }
}

impl<W: Write + Send + 'static> RecorderHandle<W> {
    /// Asks the writer to write out what is queued, finish the file (summary, indexes,
    /// footer) and stop; waits for it. Records pushed after this are dropped and counted
    /// on the sink only.
    pub fn finish(self) -> Result<RecordStats, RecordError> {
        self.finish_into_inner().map(|(stats, _)| stats)
    }

    /// Like [`RecorderHandle::finish`], and hands back the flushed output.
    pub fn finish_into_inner(mut self) -> Result<(RecordStats, W), RecordError> {
        self.shutdown.store(true, Ordering::Release);
        match self.thread.take() {
            Some(t) => t.join().map_err(|_| RecordError::WriterPanicked)?,
            None => Err(RecordError::WriterPanicked),
        }
    }

    /// True once the writer thread has stopped (the sink was dropped, or writing failed).
    pub fn is_finished(&self) -> bool {
        self.thread.as_ref().is_none_or(|t| t.is_finished())
    }

    /// The recording's live status: whether the writer failed and why, and how far the
    /// output has got. Clone the `Arc` to watch it from another thread.
    pub fn status(&self) -> &Arc<RecorderStatus> {
        &self.status
    }

    /// Key/values written as the Metadata record [`TRAILER_METADATA`] when the file is
    /// finished (e.g. the run's timing report). Set it before the sink is dropped or
    /// [`RecorderHandle::finish`] is called; not for the real-time path (it takes a lock).
    pub fn set_trailer(&self, metadata: BTreeMap<String, String>) {
        *self.trailer.lock().unwrap_or_else(|p| p.into_inner()) = metadata;
    }

    /// Records the sink has dropped so far.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

impl<W: Write + Send + 'static> Drop for RecorderHandle<W> {
    fn drop(&mut self) {
        if let Some(t) = self.thread.take() {
            self.shutdown.store(true, Ordering::Release);
            let _ = t.join();
        }
    }
}
