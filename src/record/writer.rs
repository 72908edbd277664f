//! The writer thread and the handle that finishes it.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;
use std::sync::Arc;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering, fence};
use std::thread::JoinHandle;
use std::time::Duration;

use firmware_sim::util::time::SimTime;
use mcap::records::{MessageHeader, Metadata};
use rtrb::{Consumer, RingBuffer};

use super::encode::{JsonBuf, StatsPayload};
use super::payload::{Stamped, Topic};
use super::schema::schema_for;
use super::sink::RecordSink;
use super::{RecordCompression, RecordError, RecordStats, RecorderOptions, RunMetadata};

/// How long the writer sleeps when the ring is empty.
const IDLE_SLEEP: Duration = Duration::from_millis(1);

/// Most records the writer takes from the ring before it hands their slots back.
const BATCH: usize = 1024;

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
/// | `/arm/tool_pose` | `foxglove.PoseInFrame` | `frame_id`, `pose.position` (m), `pose.orientation` (quaternion) |
/// | `/arm/joint_state` | `hilbench.JointState` | `name[6]`, `position[6]` (rad), `velocity[6]` (rad/s) |
/// | `/policy/terms` | `hilbench.PolicyTerms` | `gate`, `force_error_y_n`, `force_error_z_n`, `tau_x_nm`, `tau_y_nm`, `wrench.{force,torque}`, `twist.{linear,angular}` |
/// | `/truth/contact` | `hilbench.Contact` | `in_contact`, `depth_m`, `misalignment_rad` |
/// | `/estimate/contact` | `hilbench.Contact` | the same, estimated by `hilbench control` (no ground truth there) |
/// | `/exec/timing` | `hilbench.ExecTiming` | `tick`, `wake_latency_ns`, `task_exec_ns[]`, `overrun` |
/// | `/can/rx`, `/can/tx` | `hilbench.CanFrame` | `bus`, `direction`, `id`, `extended`, `rtr`, `dlc`, `data[]` (bytes), `data_hex` |
/// | `/events` | `hilbench.Event` | `kind` ([`EventKind::as_str`](crate::record::EventKind::as_str)), `code`, `value`, `detail` |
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
/// On Ctrl-C, install a handler that sets a flag the run loop polls, then drop the sink
/// or call `finish`; a process killed outright (SIGKILL, `process::exit`) leaves a file
/// without summary, which `mcap recover` can still repair.
#[derive(Debug)]
pub struct Recorder {
    _private: (),
}

impl Recorder {
    /// Creates (or truncates) the MCAP file at `path`, writes the header, schemas, channels
    /// and the metadata record, and starts the writer thread.
    pub fn create(
        path: &Path,
        meta: &RunMetadata,
        opts: RecorderOptions,
    ) -> Result<(RecordSink, RecorderHandle<BufWriter<File>>), RecordError> {
        opts.validate()?;
        let file = File::create(path).map_err(|source| RecordError::Create {
            path: path.to_path_buf(),
            source,
        })?;
        Self::create_with_writer(BufWriter::with_capacity(1 << 16, file), meta, opts)
    }

    /// Like [`Recorder::create`], into any seekable output (e.g. `Cursor<Vec<u8>>`);
    /// [`RecorderHandle::finish_into_inner`] gives it back.
    pub fn create_with_writer<W: Write + Seek + Send + 'static>(
        out: W,
        meta: &RunMetadata,
        opts: RecorderOptions,
    ) -> Result<(RecordSink, RecorderHandle<W>), RecordError> {
        let (sink, prepared) = Prepared::new(out, meta, opts)?;
        Ok((sink, prepared.spawn()?))
    }
}

/// A recording whose file is open and whose ring exists, before its writer thread runs.
pub(crate) struct Prepared<W: Write + Seek> {
    out: Output<W>,
    consumer: Consumer<Stamped>,
    dropped: Arc<AtomicU64>,
    trailer: Arc<Mutex<BTreeMap<String, String>>>,
}

/// The writer thread's side of the file: the MCAP writer and the per-channel counters.
struct Output<W: Write + Seek> {
    writer: mcap::Writer<W>,
    channel_ids: [u16; Topic::COUNT],
    json: JsonBuf,
    sequence: [u32; Topic::COUNT],
    per_topic: [u64; Topic::COUNT],
    end_time: SimTime,
}

impl<W: Write + Seek + Send + 'static> Prepared<W> {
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
            .chunk_size(Some(opts.chunk_size_bytes))
            .create(out)?;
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
        let sink = RecordSink::new(producer, opts.backpressure, Arc::clone(&dropped));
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
                },
                consumer,
                dropped,
                trailer: Arc::new(Mutex::new(BTreeMap::new())),
            },
        ))
    }

    pub(crate) fn spawn(self) -> Result<RecorderHandle<W>, RecordError> {
        let shutdown = Arc::new(AtomicBool::new(false));
        let dropped = Arc::clone(&self.dropped);
        let trailer = Arc::clone(&self.trailer);
        let stop = Arc::clone(&shutdown);
        let thread = std::thread::Builder::new()
            .name("hilbench-rec".to_string())
            .spawn(move || self.run(&stop))?;
        Ok(RecorderHandle {
            thread: Some(thread),
            shutdown,
            trailer,
            dropped,
        })
    }

    /// The writer loop: drain the ring until the sink is gone or a shutdown is asked, then
    /// write `/stats` and finish the file.
    fn run(self, shutdown: &AtomicBool) -> Result<(RecordStats, W), RecordError> {
        let Prepared {
            mut out,
            mut consumer,
            dropped,
            trailer,
        } = self;
        loop {
            if shutdown.load(Ordering::Acquire) {
                // Write what is queued now and stop, even if the producer keeps pushing.
                let queued = consumer.slots();
                out.drain(&mut consumer, queued)?;
                break;
            }
            let queued = consumer.slots();
            if queued > 0 {
                out.drain(&mut consumer, queued.min(BATCH))?;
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
        let trailer = std::mem::take(&mut *trailer.lock().unwrap_or_else(|p| p.into_inner()));
        let Output {
            mut writer,
            per_topic,
            ..
        } = out;
        if !trailer.is_empty() {
            writer.write_metadata(&Metadata {
                name: TRAILER_METADATA.to_string(),
                metadata: trailer,
            })?;
        }
        writer.finish()?;
        let mut inner = writer.into_inner();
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
}

impl<W: Write + Seek> Output<W> {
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

    /// Writes the JSON buffer as the next message of `topic`.
    fn write_json(&mut self, topic: Topic, time: SimTime) -> Result<(), RecordError> {
        let i = topic.index();
        self.sequence[i] = self.sequence[i].wrapping_add(1);
        self.writer.write_to_known_channel(
            &MessageHeader {
                channel_id: self.channel_ids[i],
                sequence: self.sequence[i],
                log_time: time.as_nanos(),
                publish_time: time.as_nanos(),
            },
            self.json.as_bytes(),
        )?;
        self.per_topic[i] += 1;
        Ok(())
    }
}

type WriterResult<W> = Result<(RecordStats, W), RecordError>;

/// Owns the writer thread of a recording. Call [`RecorderHandle::finish`] at the end of the
/// run to get the counters and any error; dropping the handle finishes the file too but
/// throws errors away.
pub struct RecorderHandle<W: Write + Seek + Send + 'static = BufWriter<File>> {
    thread: Option<JoinHandle<WriterResult<W>>>,
    shutdown: Arc<AtomicBool>,
    dropped: Arc<AtomicU64>,
    trailer: Arc<Mutex<BTreeMap<String, String>>>,
}

/// Name of the MCAP Metadata record written at the end of a file with what is known only
/// then (see [`RecorderHandle::set_trailer`]).
pub const TRAILER_METADATA: &str = "hilbench_end";

impl<W: Write + Seek + Send + 'static> core::fmt::Debug for RecorderHandle<W> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("RecorderHandle")
            .field("running", &!self.is_finished())
            .field("dropped", &self.dropped.load(Ordering::Relaxed))
            .finish()
    }
}

impl<W: Write + Seek + Send + 'static> RecorderHandle<W> {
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

impl<W: Write + Seek + Send + 'static> Drop for RecorderHandle<W> {
    fn drop(&mut self) {
        if let Some(t) = self.thread.take() {
            self.shutdown.store(true, Ordering::Release);
            let _ = t.join();
        }
    }
}
