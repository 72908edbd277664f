//! Recording a run to MCAP.
//!
//! The tick thread pushes fixed-size `Copy` [`Record`] values into a [`RecordSink`], the
//! producer end of a wait-free single-producer single-consumer ring (rtrb). A writer
//! thread pops them, encodes each one as JSON into a reused buffer and writes it to an
//! [MCAP](https://mcap.dev) file with the `mcap` crate. Nothing on the tick side
//! allocates, locks or makes a system call (a blocking push may yield; see
//! [`Backpressure`]).
//!
//! ```text
//!  tick thread                       writer thread ("hilbench-rec")
//!  RecordSink::push(t, rec) --ring--> pop -> JSON -> mcap::Writer -> chunk in memory
//!        |                                         (<= 1 MiB, < 1 s of log time)
//!        |                                      -> written whole, flushed -> .NAME.PID.partial
//!  RecordSink::writer_failed() <-- RecorderStatus (atomic flag, set the moment a write fails)
//!                                   at the end: summary, footer, fsync, rename -> NAME
//! ```
//!
//! A killed process leaves the partial file with every completed chunk in it;
//! [`scan_recording`] reads it up to there and [`recover_recording`] makes it a finished file
//! (`hil/tools/recover_mcap.py` does both with Python's `mcap`). [`prepare_output`] checks an
//! output path before a run (refusing the run's input files, symbolic links and non-files)
//! and says whether a file will be replaced.
//!
//! The file layout, the topics, the chunking, what a crash leaves and how a file gets
//! finished are documented on [`Recorder`], where rustdoc shows them.

mod encode;
mod output;
mod payload;
mod recover;
mod schema;
mod sink;
mod status;
mod writer;

use std::collections::BTreeMap;
use std::path::PathBuf;

use firmware_sim::util::time::SimTime;
use serde::{Deserialize, Serialize};

pub use output::{OutputPlan, PARTIAL_SUFFIX, partial_path, prepare_output};
pub use payload::{
    CanRecord, ContactRecord, EventKind, EventRecord, FaultRecord, FrameId, JointStateRecord,
    PolicyTermsRecord, PoseRecord, RECORDED_TASKS_MAX, Record, TimingRecord, Topic, TwistRecord,
    WrenchRecord,
};
pub use recover::{
    ChunkSpan, RECOVERY_METADATA, RecordingTail, Recovery, recover_recording, scan_recording,
};
pub use sink::RecordSink;
pub use status::{RecorderStatus, WriterFailure};
pub use writer::{Recorder, RecorderHandle, TRAILER_METADATA};

/// What [`RecordSink::push`] does when the ring is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Backpressure {
    /// Wait (spin, yield, then sleep in 50 us steps) until the writer has freed an eighth
    /// of the ring. Nothing is lost, so runs on
    /// the simulated clock stay byte-identical. Not for a real-time tick.
    #[default]
    Block,
    /// Drop the record, count it, and return at once. For the real-time clock.
    Drop,
}

/// Chunk compression of the MCAP file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RecordCompression {
    /// Zstandard at [`RecorderOptions::zstd_level`], on the writer thread.
    #[default]
    Zstd,
    /// No compression.
    None,
}

/// Recorder settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderOptions {
    /// Ring capacity in records. Default 32768 (about 5 MB, over a second of a busy 1 kHz
    /// tick). Bounds 16..=16_777_216.
    pub ring_capacity: usize,
    /// What a push does when the ring is full. Default [`Backpressure::Block`].
    pub backpressure: Backpressure,
    /// Chunk compression. Default [`RecordCompression::Zstd`].
    pub compression: RecordCompression,
    /// Most uncompressed bytes of records in one chunk (bytes); a chunk ends before the
    /// message that would take it past this (a single larger message gets a chunk of its
    /// own). Default 1 MiB. Bounds 4096..=67_108_864.
    pub chunk_size_bytes: u64,
    /// Longest span of log time in one chunk (ms): a chunk ends before the message whose log
    /// time is this far or farther from the chunk's first. With the size bound it caps what a
    /// crash loses (the open chunk). Default 1000 (1 s). Bounds 1..=600_000.
    pub chunk_duration_ms: u64,
    /// Zstandard level when [`RecordCompression::Zstd`] is on (dimensionless). Default 1,
    /// the fastest regular level: on the bench's JSON it compresses about 5.9x, against
    /// 6.0x for zstd's own default (3), and roughly 1.3x faster. Bounds 1..=19.
    pub zstd_level: u32,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        RecorderOptions {
            ring_capacity: 32_768,
            backpressure: Backpressure::Block,
            compression: RecordCompression::Zstd,
            chunk_size_bytes: 1 << 20,
            chunk_duration_ms: 1000,
            zstd_level: 1,
        }
    }
}

impl RecorderOptions {
    /// Defaults for the simulated clock: [`Backpressure::Block`].
    pub fn simulated() -> Self {
        Self::default()
    }

    /// Defaults for the real-time clock: [`Backpressure::Drop`].
    pub fn real_time() -> Self {
        RecorderOptions {
            backpressure: Backpressure::Drop,
            ..Self::default()
        }
    }

    /// Rejects out-of-bounds values, naming the field.
    pub fn validate(&self) -> Result<(), RecordError> {
        if !(16..=16_777_216).contains(&self.ring_capacity) {
            return Err(RecordError::InvalidOption {
                field: "ring_capacity",
                reason: format!("{} is outside 16..=16777216 records", self.ring_capacity),
            });
        }
        if !(4096..=67_108_864).contains(&self.chunk_size_bytes) {
            return Err(RecordError::InvalidOption {
                field: "chunk_size_bytes",
                reason: format!("{} is outside 4096..=67108864 bytes", self.chunk_size_bytes),
            });
        }
        if !(1..=600_000).contains(&self.chunk_duration_ms) {
            return Err(RecordError::InvalidOption {
                field: "chunk_duration_ms",
                reason: format!("{} is outside 1..=600000 ms", self.chunk_duration_ms),
            });
        }
        if !(1..=19).contains(&self.zstd_level) {
            return Err(RecordError::InvalidOption {
                field: "zstd_level",
                reason: format!("{} is outside 1..=19", self.zstd_level),
            });
        }
        Ok(())
    }
}

/// Who and what a recording is of; written as the MCAP Metadata record `hilbench`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RunMetadata {
    /// The scenario's name (key `scenario_name`).
    pub scenario_name: String,
    /// The scenario file's TOML text, verbatim (key `scenario`).
    pub scenario_toml: String,
    /// The run's RNG seed (key `seed`, decimal).
    pub seed: u64,
    /// Further key/values. Must not use the reserved keys ([`RunMetadata::RESERVED_KEYS`]).
    /// Keep wall-clock values (dates, host names) out if runs must compare byte for byte.
    pub extra: BTreeMap<String, String>,
}

impl RunMetadata {
    /// Keys hilbench fills in itself.
    pub const RESERVED_KEYS: [&'static str; 4] =
        ["scenario", "scenario_name", "seed", "hilbench_version"];

    /// The key/values of the Metadata record.
    pub(crate) fn to_map(&self) -> Result<BTreeMap<String, String>, RecordError> {
        let mut m = BTreeMap::new();
        m.insert("scenario".to_string(), self.scenario_toml.clone());
        m.insert("scenario_name".to_string(), self.scenario_name.clone());
        m.insert("seed".to_string(), self.seed.to_string());
        m.insert(
            "hilbench_version".to_string(),
            env!("CARGO_PKG_VERSION").to_string(),
        );
        for (k, v) in &self.extra {
            if Self::RESERVED_KEYS.contains(&k.as_str()) {
                return Err(RecordError::ReservedMetadataKey { key: k.clone() });
            }
            m.insert(k.clone(), v.clone());
        }
        Ok(m)
    }
}

/// What a finished recording contains.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordStats {
    /// Messages written, not counting the final `/stats` message.
    pub records_written: u64,
    /// Records the sink dropped up to the moment the file was finished.
    pub dropped_records: u64,
    /// Messages per topic, indexed by [`Topic::index`] (the `/stats` entry is 1).
    pub per_topic: [u64; Topic::COUNT],
    /// The latest record time seen (the `/stats` message's time).
    pub end_time: SimTime,
}

impl RecordStats {
    /// Messages written on `topic`.
    pub fn messages(&self, topic: Topic) -> u64 {
        self.per_topic[topic.index()]
    }
}

/// Errors of the recorder.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RecordError {
    /// The output file could not be created.
    #[error(
        "cannot create recording {path}: {source}; check that the directory exists and is writable"
    )]
    Create {
        /// The path given.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// Writing or flushing the output failed.
    #[error("writing the recording failed: {0}; check free disk space")]
    Io(#[from] std::io::Error),
    /// The MCAP writer refused a record.
    #[error("MCAP writer error: {}; check free disk space", error_chain(.0))]
    Mcap(#[from] mcap::McapError),
    /// A recorder option is out of bounds.
    #[error("invalid recorder option `{field}`: {reason}")]
    InvalidOption {
        /// The field name.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// An extra metadata key collides with one hilbench writes.
    #[error("metadata key `{key}` is reserved by hilbench; rename the extra key")]
    ReservedMetadataKey {
        /// The key.
        key: String,
    },
    /// The writer thread panicked; the file is likely incomplete.
    #[error(
        "the recorder's writer thread panicked; the recording is incomplete (try `mcap recover`)"
    )]
    WriterPanicked,
    /// The output path is one of the run's input files (e.g. the scenario file).
    #[error(
        "refusing to record to {path}: it is the input file {input}, which the recording would replace; choose another output path"
    )]
    OutputIsInput {
        /// The output path given.
        path: PathBuf,
        /// The input it names.
        input: PathBuf,
    },
    /// The output path is a symbolic link.
    #[error(
        "refusing to record to {path}: it is a symbolic link to {points_to}; give the path of the file you mean (e.g. the link's target), or remove the link"
    )]
    OutputIsSymlink {
        /// The output path given.
        path: PathBuf,
        /// Where the link points.
        points_to: PathBuf,
    },
    /// The output path exists and is not a regular file, or has no file name.
    #[error(
        "refusing to record to {path}: it is a {kind}, not a regular file; give a file path (or do not record)"
    )]
    OutputNotRegular {
        /// The output path given.
        path: PathBuf,
        /// What it is: `directory`, `device`, `FIFO`, `socket`, ...
        kind: &'static str,
    },
    /// The output's directory does not exist or cannot be resolved.
    #[error(
        "cannot record to {path}: its directory {dir} cannot be used ({source}); create the directory or fix the path"
    )]
    OutputDirectory {
        /// The output path given.
        path: PathBuf,
        /// The directory part.
        dir: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The temporary file for the recording already exists.
    #[error(
        "cannot start recording to {target}: its temporary file {partial} already exists (another recording to that file is running in this process, or a crashed run with the same pid left it); recover it with `hil/tools/recover_mcap.py` or delete it"
    )]
    PartialExists {
        /// The temporary file.
        partial: PathBuf,
        /// The recording's target.
        target: PathBuf,
    },
    /// Syncing the finished recording or renaming it into place failed.
    #[error(
        "cannot put the finished recording in place: moving {partial} to {target} failed: {source}; the complete recording is in {partial}"
    )]
    Commit {
        /// The temporary file, complete.
        partial: PathBuf,
        /// Where it should have gone.
        target: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A file recording failed before it was complete; the target was not touched.
    #[error(
        "recording to {target} failed: {msg}; {target} was not touched, and every chunk completed before the failure is in {partial} (read it with `hilbench::record::scan_recording` or `hil/tools/recover_mcap.py`)",
        msg = error_chain(.error.as_ref())
    )]
    Unfinished {
        /// The recording's target.
        target: PathBuf,
        /// The temporary file with what was written.
        partial: PathBuf,
        /// What failed (its text, with causes, is part of this error's message).
        error: Box<RecordError>,
    },
    /// A file given to read is not an MCAP recording.
    #[error("{path} is not an MCAP file ({reason}); check the path")]
    NotMcap {
        /// The file (or `<memory>`).
        path: PathBuf,
        /// What is wrong with its start.
        reason: String,
    },
    /// A recording could not be read.
    #[error("cannot read recording {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
}

/// An error and its sources, `outer: inner: ...` (the MCAP errors hide the I/O cause).
fn error_chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut cur = e.source();
    while let Some(inner) = cur {
        // Many errors already print their source in their own message: say each cause once.
        let text = inner.to_string();
        if !s.contains(&text) {
            s.push_str(": ");
            s.push_str(&text);
        }
        cur = inner.source();
    }
    s
}

#[cfg(test)]
mod tests;
