//! Tests of the whole recorder: ring, writer thread, MCAP output read back.

use std::collections::BTreeMap;
use std::io::{self, Cursor, Seek, SeekFrom, Write};

use firmware_sim::util::frame::CanFrame;
use firmware_sim::util::spatial::Wrench;
use firmware_sim::util::time::SimTime;
use nalgebra::Vector3;
use serde_json::Value;

use super::writer::Prepared;
use super::*;

type Mem = Cursor<Vec<u8>>;

fn meta(seed: u64) -> RunMetadata {
    let mut extra = BTreeMap::new();
    extra.insert("git_rev".to_string(), "abc123".to_string());
    RunMetadata {
        scenario_name: "press_flat".to_string(),
        scenario_toml: "name = \"press_flat\"\n[surface]\nkind = \"plane\"\n".to_string(),
        seed,
        extra,
    }
}

/// One tick's worth of every kind of record, varying with `k`.
fn tick_records(k: u64) -> Vec<Record> {
    let x = k as f64;
    let frame = CanFrame::standard(0x201, &[k as u8, 1, 2, 3, 4, 5, 6, 7]).expect("frame");
    vec![
        Record::FtMeasured(WrenchRecord::from(Wrench {
            force_n: Vector3::new(0.5, -1.0, -10.0 - x),
            torque_nm: Vector3::new(0.01, 0.02 * x, 0.0),
        })),
        Record::FtTrue(WrenchRecord {
            force_n: [0.0, 0.0, -10.0 - x],
            torque_nm: [0.0; 3],
        }),
        Record::CmdTwist(TwistRecord {
            linear_mps: [0.0, 0.01, -0.002],
            angular_radps: [0.0, 0.1 * x, 0.0],
            frame: FrameId::Tool,
        }),
        Record::ToolPose(PoseRecord {
            position_m: [0.3, 0.0, 0.2 + x * 1e-3],
            ..PoseRecord::default()
        }),
        Record::ToolTwist(TwistRecord {
            linear_mps: [0.0, 0.009, -0.002 * x],
            angular_radps: [0.0, 0.09 * x, 0.0],
            frame: FrameId::Tool,
        }),
        Record::JointState(JointStateRecord {
            position_rad: [x; 6],
            velocity_radps: [0.0; 6],
        }),
        Record::PolicyTerms(PolicyTermsRecord {
            gate: 1.0 / (1.0 + x),
            force_error_z_n: -x,
            ..Default::default()
        }),
        Record::Contact(ContactRecord {
            in_contact: k % 2 == 1,
            depth_m: 1e-4 * x,
            misalignment_rad: 0.05,
        }),
        Record::ContactEstimate(ContactRecord {
            in_contact: k % 2 == 0,
            depth_m: 2e-4 * x,
            misalignment_rad: 0.04,
        }),
        Record::Timing(TimingRecord::new(k, 0, &[1000 + k, 2000], false)),
        Record::CanRx(CanRecord {
            frame,
            bus: 0,
            timestamp: SimTime::from_millis(k),
        }),
        Record::CanTx(CanRecord {
            frame,
            bus: 0,
            timestamp: SimTime::from_millis(k),
        }),
        Record::Event(EventRecord {
            kind: EventKind::Contact,
            code: k as u32,
            value: x,
            detail: "first touch",
        }),
        Record::Fault(crate::record::FaultRecord {
            index: 1,
            kind: "drop",
            phase: if k % 2 == 0 { "start" } else { "end" },
            affected: k,
        }),
    ]
}

/// Records `ticks` ticks at 1 kHz into memory with the given options.
fn record_ticks(ticks: u64, seed: u64, opts: RecorderOptions) -> (RecordStats, Vec<u8>) {
    let (mut sink, handle) =
        Recorder::create_with_writer(Mem::default(), &meta(seed), opts).expect("create");
    for k in 0..ticks {
        let t = SimTime::from_millis(k);
        for r in tick_records(k) {
            assert!(sink.push(t, r), "Block policy must not drop");
        }
    }
    drop(sink);
    let (stats, out) = handle.finish_into_inner().expect("finish");
    (stats, out.into_inner())
}

fn messages(bytes: &[u8]) -> Vec<mcap::Message<'_>> {
    mcap::MessageStream::new(bytes)
        .expect("stream")
        .collect::<Result<Vec<_>, _>>()
        .expect("messages")
}

fn json_of(m: &mcap::Message<'_>) -> Value {
    serde_json::from_slice(&m.data).expect("message JSON")
}

fn metadata_records(bytes: &[u8]) -> Vec<mcap::records::Metadata> {
    mcap::read::LinearReader::new(bytes)
        .expect("reader")
        .filter_map(|r| match r.expect("record") {
            mcap::records::Record::Metadata(m) => Some(m),
            _ => None,
        })
        .collect()
}

#[test]
fn round_trip_preserves_topics_schemas_counts_and_fields() {
    let (stats, bytes) = record_ticks(20, 7, RecorderOptions::simulated());
    let summary = mcap::Summary::read(&bytes)
        .expect("summary")
        .expect("file has a summary");

    let mut topics: Vec<_> = summary.channels.values().map(|c| c.topic.clone()).collect();
    topics.sort();
    let mut expected: Vec<_> = Topic::ALL.iter().map(|t| t.name().to_string()).collect();
    expected.sort();
    assert_eq!(topics, expected);
    for ch in summary.channels.values() {
        assert_eq!(ch.message_encoding, "json", "{}", ch.topic);
        let schema = ch.schema.as_ref().expect("every channel has a schema");
        assert_eq!(schema.encoding, "jsonschema", "{}", ch.topic);
        let s: Value = serde_json::from_slice(&schema.data).expect("schema JSON");
        assert_eq!(s["title"], schema.name.as_str());
    }
    let pose = summary
        .channels
        .values()
        .find(|c| c.topic == "/arm/tool_pose")
        .expect("pose channel");
    assert_eq!(
        pose.schema.as_ref().map(|s| s.name.as_str()),
        Some("foxglove.PoseInFrame")
    );

    let file_stats = summary.stats.as_ref().expect("statistics");
    assert_eq!(file_stats.message_count, 20 * 14 + 1);
    assert_eq!(stats.records_written, 20 * 14);
    assert_eq!(stats.dropped_records, 0);
    for t in Topic::ALL {
        let want = if t == Topic::Stats { 1 } else { 20 };
        assert_eq!(stats.messages(t), want, "{t:?}");
        let id = u16::try_from(t.index() + 1).expect("id");
        assert_eq!(file_stats.channel_message_counts.get(&id), Some(&want));
    }
    assert_eq!(file_stats.message_start_time, 0);
    assert_eq!(file_stats.message_end_time, 19_000_000);

    let msgs = messages(&bytes);
    assert_eq!(msgs.len(), 20 * 14 + 1);
    for m in &msgs {
        assert_eq!(m.log_time, m.publish_time);
        let v = json_of(m);
        assert!(v["timestamp"]["sec"].is_u64(), "{}", m.channel.topic);
    }
    // Tick 3, measured wrench, field by field.
    let ft: Vec<_> = msgs
        .iter()
        .filter(|m| m.channel.topic == "/ft/measured")
        .collect();
    assert_eq!(ft.len(), 20);
    let m3 = ft[3];
    assert_eq!(m3.log_time, 3_000_000);
    assert_eq!(m3.sequence, 4, "sequence counts per channel from 1");
    let v = json_of(m3);
    assert_eq!(v["frame_id"], "ft_sensor");
    assert_eq!(v["force"]["z"], -13.0);
    assert_eq!(v["torque"]["y"].as_f64(), Some(0.02 * 3.0));
    assert_eq!(v["timestamp"]["nsec"], 3_000_000);

    let can: Vec<_> = msgs
        .iter()
        .filter(|m| m.channel.topic == "/can/rx")
        .collect();
    let v = json_of(can[5]);
    assert_eq!(v["id"], 0x201);
    assert_eq!(v["data"][0], 5);
    assert_eq!(v["data_hex"], "0501020304050607");
    assert_eq!(v["direction"], "rx");

    let ev = json_of(
        msgs.iter()
            .find(|m| m.channel.topic == "/events")
            .expect("event"),
    );
    assert_eq!(ev["kind"], "contact");
    assert_eq!(ev["detail"], "first touch");

    let executed: Vec<_> = msgs
        .iter()
        .filter(|m| m.channel.topic == "/arm/tool_twist")
        .collect();
    assert_eq!(
        executed[0].channel.schema.as_ref().map(|s| s.name.as_str()),
        Some("hilbench.TwistStamped")
    );
    let v = json_of(executed[4]);
    assert_eq!(v["frame_id"], "tool");
    assert_eq!(v["linear"]["z"].as_f64(), Some(-0.002 * 4.0));
    assert_eq!(v["angular"]["y"].as_f64(), Some(0.09 * 4.0));

    let last = msgs.last().expect("stats message");
    assert_eq!(last.channel.topic, "/stats");
    assert_eq!(last.log_time, 19_000_000);
    let s = json_of(last);
    assert_eq!(s["dropped_records"], 0);
    assert_eq!(s["records_written"], 280);
    assert_eq!(s["messages"]["estimate_contact"], 20);
    assert_eq!(s["messages"]["arm_tool_twist"], 20);
    assert_eq!(s["messages"]["faults"], 20);
    assert_eq!(s["messages"]["can_tx"], 20);
}

#[test]
fn identical_records_give_byte_identical_files() {
    let a = record_ticks(300, 42, RecorderOptions::simulated()).1;
    let b = record_ticks(300, 42, RecorderOptions::simulated()).1;
    assert!(a == b, "two runs of the same records differ");
    let plain = RecorderOptions {
        compression: RecordCompression::None,
        ..RecorderOptions::simulated()
    };
    let c = record_ticks(300, 42, plain).1;
    let d = record_ticks(300, 42, plain).1;
    assert!(c == d, "uncompressed runs differ");
    assert!(c.len() > a.len(), "zstd should shrink the file");
    // And the comparison can fail: another seed changes the metadata, hence the bytes.
    let e = record_ticks(300, 43, RecorderOptions::simulated()).1;
    assert!(a != e);
}

#[test]
fn small_chunks_still_deterministic_and_readable() {
    let opts = RecorderOptions {
        chunk_size_bytes: 4096,
        ..RecorderOptions::simulated()
    };
    let (_, a) = record_ticks(200, 1, opts);
    let (_, b) = record_ticks(200, 1, opts);
    assert!(a == b);
    let summary = mcap::Summary::read(&a).expect("summary").expect("some");
    assert!(summary.chunk_indexes.len() > 1, "expected several chunks");
    assert_eq!(messages(&a).len(), 200 * 14 + 1);
}

#[test]
fn metadata_record_holds_scenario_seed_version_and_extras() {
    let (_, bytes) = record_ticks(1, 99, RecorderOptions::simulated());
    let md = metadata_records(&bytes);
    assert_eq!(md.len(), 1);
    assert_eq!(md[0].name, "hilbench");
    let m = &md[0].metadata;
    assert_eq!(m["seed"], "99");
    assert_eq!(m["scenario_name"], "press_flat");
    assert_eq!(m["scenario"], meta(99).scenario_toml);
    assert_eq!(m["hilbench_version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(m["git_rev"], "abc123");
    let summary = mcap::Summary::read(&bytes).expect("summary").expect("some");
    assert_eq!(summary.metadata_indexes.len(), 1);
    assert_eq!(summary.metadata_indexes[0].name, "hilbench");
}

#[test]
fn reserved_metadata_key_is_rejected() {
    let mut m = meta(1);
    m.extra.insert("seed".to_string(), "2".to_string());
    let err = Recorder::create_with_writer(Mem::default(), &m, RecorderOptions::default())
        .expect_err("must fail");
    assert!(
        matches!(&err, RecordError::ReservedMetadataKey { key } if key == "seed"),
        "{err}"
    );
}

#[test]
fn invalid_options_are_rejected_naming_the_field() {
    let base = RecorderOptions::default();
    let cases: [(RecorderOptions, &str); 9] = [
        (
            RecorderOptions {
                chunk_duration_ms: 0,
                ..base
            },
            "chunk_duration_ms",
        ),
        (
            RecorderOptions {
                chunk_duration_ms: 600_001,
                ..base
            },
            "chunk_duration_ms",
        ),
        (
            RecorderOptions {
                ring_capacity: 0,
                ..base
            },
            "ring_capacity",
        ),
        (
            RecorderOptions {
                ring_capacity: 15,
                ..base
            },
            "ring_capacity",
        ),
        (
            RecorderOptions {
                ring_capacity: 16_777_217,
                ..base
            },
            "ring_capacity",
        ),
        (
            RecorderOptions {
                chunk_size_bytes: 4095,
                ..base
            },
            "chunk_size_bytes",
        ),
        (
            RecorderOptions {
                chunk_size_bytes: 1 << 27,
                ..base
            },
            "chunk_size_bytes",
        ),
        (
            RecorderOptions {
                zstd_level: 0,
                ..base
            },
            "zstd_level",
        ),
        (
            RecorderOptions {
                zstd_level: 20,
                ..base
            },
            "zstd_level",
        ),
    ];
    for (opts, field) in cases {
        match opts.validate() {
            Err(RecordError::InvalidOption { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{opts:?}: expected InvalidOption({field}), got {other:?}"),
        }
        assert!(Recorder::create_with_writer(Mem::default(), &meta(0), opts).is_err());
    }
    assert!(base.validate().is_ok());
    assert!(RecorderOptions::real_time().validate().is_ok());
}

#[test]
fn options_parse_from_toml_and_reject_unknown_fields() {
    let o: RecorderOptions =
        toml::from_str("ring_capacity = 1024\nbackpressure = \"drop\"\ncompression = \"none\"")
            .expect("parse");
    assert_eq!(o.ring_capacity, 1024);
    assert_eq!(o.backpressure, Backpressure::Drop);
    assert_eq!(o.compression, RecordCompression::None);
    assert_eq!(
        o.chunk_size_bytes,
        RecorderOptions::default().chunk_size_bytes
    );
    assert!(toml::from_str::<RecorderOptions>("ring_size = 3").is_err());
}

#[test]
fn drop_policy_counts_drops_when_ring_is_full() {
    let opts = RecorderOptions {
        ring_capacity: 16,
        backpressure: Backpressure::Drop,
        ..RecorderOptions::default()
    };
    // The writer thread is not running yet: the ring fills and stays full.
    let (mut sink, prepared) = Prepared::new(Mem::default(), &meta(0), opts).expect("prepare");
    let mut accepted = 0;
    for k in 0..40u64 {
        if sink.push(SimTime::from_millis(k), EventRecord::new(EventKind::Note)) {
            accepted += 1;
        }
    }
    assert_eq!(accepted, 16);
    assert_eq!(sink.dropped(), 24);
    assert_eq!(sink.free_slots(), 0);

    let handle = prepared.spawn().expect("spawn");
    drop(sink);
    let (stats, out) = handle.finish_into_inner().expect("finish");
    assert_eq!(stats.dropped_records, 24);
    assert_eq!(stats.records_written, 16);
    let bytes = out.into_inner();
    let msgs = messages(&bytes);
    let s = json_of(msgs.last().expect("stats"));
    assert_eq!(s["dropped_records"], 24);
    assert_eq!(s["messages"]["events"], 16);
    // The 16 that fit are the first 16, in order.
    let times: Vec<u64> = msgs
        .iter()
        .filter(|m| m.channel.topic == "/events")
        .map(|m| m.log_time)
        .collect();
    assert_eq!(times, (0..16).map(|k| k * 1_000_000).collect::<Vec<_>>());
}

#[test]
fn block_policy_never_drops_through_a_tiny_ring() {
    let opts = RecorderOptions {
        ring_capacity: 16,
        backpressure: Backpressure::Block,
        ..RecorderOptions::default()
    };
    let (mut sink, handle) =
        Recorder::create_with_writer(Mem::default(), &meta(0), opts).expect("create");
    let producer = std::thread::spawn(move || {
        for k in 0..5_000u64 {
            let ok = sink.push(
                SimTime::from_micros(k),
                TimingRecord::new(k, 0, &[k], false),
            );
            assert!(ok, "push {k} was dropped");
        }
        sink.dropped()
    });
    let dropped = producer.join().expect("producer thread");
    assert_eq!(dropped, 0);
    let (stats, out) = handle.finish_into_inner().expect("finish");
    assert_eq!(stats.dropped_records, 0);
    assert_eq!(stats.messages(Topic::Timing), 5_000);
    let bytes = out.into_inner();
    let ticks: Vec<u64> = messages(&bytes)
        .iter()
        .filter(|m| m.channel.topic == "/exec/timing")
        .map(|m| json_of(m)["tick"].as_u64().expect("tick"))
        .collect();
    assert_eq!(ticks, (0..5_000).collect::<Vec<_>>());
}

#[test]
fn finish_returns_while_a_blocking_producer_keeps_pushing() {
    let opts = RecorderOptions {
        ring_capacity: 64,
        ..RecorderOptions::simulated()
    };
    let (mut sink, handle) =
        Recorder::create_with_writer(Mem::default(), &meta(0), opts).expect("create");
    let producer = std::thread::spawn(move || {
        let mut k = 0u64;
        // Pushes until the writer is gone; with Block, only that ends the loop.
        while sink.push(SimTime::from_micros(k), EventRecord::new(EventKind::Note)) {
            k += 1;
        }
        (k, sink.dropped())
    });
    // Let the producer get going (how far it gets does not matter).
    std::thread::sleep(std::time::Duration::from_millis(5));
    let (stats, out) = handle.finish_into_inner().expect("finish");
    let (pushed, dropped) = producer.join().expect("producer");
    assert_eq!(dropped, 1, "exactly the push that found the writer gone");
    assert_eq!(stats.dropped_records, 0);
    // Everything pushed before the writer stopped is in the file, in order.
    assert!(stats.records_written <= pushed);
    assert!(
        pushed - stats.records_written <= 64,
        "more lost than the ring holds"
    );
    let bytes = out.into_inner();
    let times: Vec<u64> = messages(&bytes)
        .iter()
        .filter(|m| m.channel.topic == "/events")
        .map(|m| m.log_time)
        .collect();
    assert_eq!(times.len() as u64, stats.records_written);
    assert!(times.iter().enumerate().all(|(i, t)| *t == i as u64 * 1000));
}

#[test]
fn dropping_the_sink_finishes_the_file_without_finish_call() {
    let (mut sink, handle) =
        Recorder::create_with_writer(Mem::default(), &meta(0), RecorderOptions::default())
            .expect("create");
    for k in 0..10 {
        sink.push(SimTime::from_millis(k), EventRecord::new(EventKind::Note));
    }
    drop(sink);
    // The writer stops by itself; wait for it (no timing bound asserted beyond "eventually").
    let mut waited = 0;
    while !handle.is_finished() && waited < 10_000 {
        std::thread::sleep(std::time::Duration::from_millis(1));
        waited += 1;
    }
    assert!(
        handle.is_finished(),
        "writer did not stop after the sink was dropped"
    );
    let (stats, out) = handle.finish_into_inner().expect("finish");
    assert_eq!(stats.records_written, 10);
    let bytes = out.into_inner();
    assert!(mcap::Summary::read(&bytes).expect("summary").is_some());
    assert_eq!(messages(&bytes).len(), 11);
}

#[test]
fn sink_dropped_by_a_panicking_thread_leaves_a_readable_file() {
    let (mut sink, handle) =
        Recorder::create_with_writer(Mem::default(), &meta(0), RecorderOptions::default())
            .expect("create");
    let t = std::thread::spawn(move || {
        for k in 0..5 {
            sink.push(SimTime::from_millis(k), EventRecord::new(EventKind::Fault));
        }
        panic!("simulated crash in the tick thread");
    });
    assert!(t.join().is_err());
    let (stats, out) = handle.finish_into_inner().expect("finish");
    assert_eq!(stats.records_written, 5);
    assert_eq!(messages(&out.into_inner()).len(), 6);
}

#[test]
fn dropped_handle_finishes_file_on_disk_and_later_pushes_are_counted() {
    let dir = std::env::temp_dir().join(format!("hilbench-rec-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp dir");
    let path = dir.join("dropped_handle.mcap");
    let (mut sink, handle) =
        Recorder::create(&path, &meta(5), RecorderOptions::default()).expect("create");
    for k in 0..7 {
        assert!(sink.push(SimTime::from_millis(k), EventRecord::new(EventKind::Note)));
    }
    drop(handle); // finishes and joins, the sink still alive
    assert!(!sink.push(SimTime::from_millis(8), EventRecord::new(EventKind::Note)));
    assert_eq!(sink.dropped(), 1);
    let bytes = std::fs::read(&path).expect("read back");
    assert_eq!(messages(&bytes).len(), 8);
    assert_eq!(metadata_records(&bytes)[0].metadata["seed"], "5");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn create_reports_the_path_when_the_directory_is_missing() {
    let path = std::path::Path::new("/nonexistent-hilbench-dir/x.mcap");
    let err = Recorder::create(path, &meta(0), RecorderOptions::default()).expect_err("must fail");
    assert!(matches!(err, RecordError::OutputDirectory { .. }), "{err}");
    assert!(err.to_string().contains("/nonexistent-hilbench-dir/x.mcap"));
}

/// An output that fails once more than `limit` bytes were written.
#[derive(Debug)]
struct FailingOut {
    inner: Mem,
    limit: u64,
}

impl Write for FailingOut {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        if self.inner.position() + buf.len() as u64 > self.limit {
            return Err(io::Error::other("disk full (test)"));
        }
        self.inner.write(buf)
    }
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

impl Seek for FailingOut {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        self.inner.seek(pos)
    }
}

#[test]
fn write_failure_is_reported_and_blocking_push_does_not_hang() {
    let opts = RecorderOptions {
        ring_capacity: 16,
        backpressure: Backpressure::Block,
        compression: RecordCompression::None,
        chunk_size_bytes: 4096,
        ..RecorderOptions::default()
    };
    let out = FailingOut {
        inner: Mem::default(),
        limit: 20_000,
    };
    let (mut sink, handle) = Recorder::create_with_writer(out, &meta(0), opts).expect("create");
    let mut dropped_seen = false;
    for k in 0..100_000u64 {
        if !sink.push(SimTime::from_micros(k), TimingRecord::new(k, 0, &[], false)) {
            dropped_seen = true;
            break;
        }
    }
    assert!(dropped_seen, "push should fail once the writer died");
    let err = handle.finish().expect_err("finish must report the failure");
    assert!(err.to_string().contains("disk full"), "{err}");
}

// --- chunking, crashes, failures, output files ---

/// An output that appends into a buffer the test can read while (and after) the writer
/// thread owns the output, optionally failing with ENOSPC once `limit` bytes are in it.
#[derive(Debug, Clone, Default)]
struct SharedOut {
    bytes: std::sync::Arc<std::sync::Mutex<Vec<u8>>>,
    limit: Option<usize>,
    /// Byte counts at which each `write` call returned: the points a crash could cut at.
    writes: std::sync::Arc<std::sync::Mutex<Vec<usize>>>,
}

impl SharedOut {
    fn failing_after(limit: usize) -> Self {
        SharedOut {
            limit: Some(limit),
            ..SharedOut::default()
        }
    }
    fn snapshot(&self) -> Vec<u8> {
        self.bytes.lock().expect("buffer").clone()
    }
}

impl Write for SharedOut {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let mut b = self.bytes.lock().expect("buffer");
        if self.limit.is_some_and(|l| b.len() + buf.len() > l) {
            return Err(io::Error::from_raw_os_error(libc::ENOSPC));
        }
        b.extend_from_slice(buf);
        self.writes.lock().expect("writes").push(b.len());
        Ok(buf.len())
    }
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

/// Every message of a file, as (topic, sequence, log time, payload).
type Msg = (String, u32, u64, Vec<u8>);

fn msg_of(m: &mcap::Message<'_>) -> Msg {
    (
        m.channel.topic.clone(),
        m.sequence,
        m.log_time,
        m.data.to_vec(),
    )
}

fn scan(bytes: &[u8]) -> (Recovery, Vec<Msg>) {
    let mut msgs = Vec::new();
    let rec = scan_recording(bytes, |m| msgs.push(msg_of(m))).expect("scan");
    (rec, msgs)
}

#[test]
fn chunks_span_less_than_the_duration_bound_and_fit_the_size_bound() {
    // 5 s at 1 kHz, small chunks in time: every chunk must span < 250 ms of log time.
    let opts = RecorderOptions {
        chunk_duration_ms: 250,
        ..RecorderOptions::simulated()
    };
    let (_, bytes) = record_ticks(5000, 1, opts);
    let summary = mcap::Summary::read(&bytes).expect("summary").expect("some");
    assert!(summary.chunk_indexes.len() >= 20, "5 s in < 250 ms chunks");
    for c in &summary.chunk_indexes {
        let span = c.message_end_time - c.message_start_time;
        assert!(span < 250_000_000, "chunk spans {span} ns");
    }
    // The size bound alone: 4 KiB chunks, each at most 4 KiB of records.
    let opts = RecorderOptions {
        chunk_size_bytes: 4096,
        ..RecorderOptions::simulated()
    };
    let (_, bytes) = record_ticks(300, 1, opts);
    let (rec, _) = scan(&bytes);
    assert!(rec.chunks.len() > 10);
    // The first chunk holds the schemas and channels (written before any message); the
    // bound is on records of messages.
    assert_eq!(rec.chunks[0].messages, 0);
    for c in rec.chunks.iter().filter(|c| c.messages > 0) {
        assert!(c.uncompressed_size <= 4096, "{c:?}");
    }
    // And a second of log time per chunk by default.
    let (_, bytes) = record_ticks(3500, 1, RecorderOptions::simulated());
    let (rec, _) = scan(&bytes);
    assert!(rec.chunks.len() >= 4, "3.5 s in <= 1 s chunks");
    for c in &rec.chunks {
        assert!(c.message_end_time.as_nanos() - c.message_start_time.as_nanos() < 1_000_000_000);
    }
}

#[test]
fn scan_reads_a_finished_file_like_the_mcap_reader() {
    let (stats, bytes) = record_ticks(1200, 3, RecorderOptions::simulated());
    let (rec, msgs) = scan(&bytes);
    assert!(rec.finished(), "{}", rec.tail);
    assert_eq!(rec.messages, stats.records_written + 1);
    let theirs: Vec<Msg> = messages(&bytes).iter().map(msg_of).collect();
    assert!(msgs == theirs, "scan and MessageStream disagree");
    assert_eq!(rec.metadata[0].name, "hilbench");
    assert_eq!(rec.channels.len(), Topic::COUNT);
    assert_eq!(rec.end_time, Some(SimTime::from_millis(1199)));
    assert_eq!(rec.messages_on("/stats"), 1);
}

/// The crash property: cut the output of a recording at any byte (what a SIGKILL leaves is
/// a prefix of what the writer wrote) and the prefix reads back as exactly the messages of
/// the chunks that are whole in it, in order, with nothing from a partial chunk.
#[test]
fn any_prefix_of_the_output_reads_back_to_its_last_complete_chunk() {
    let opts = RecorderOptions {
        chunk_duration_ms: 100,
        ..RecorderOptions::simulated()
    };
    let (_, full) = record_ticks(1000, 9, opts);
    let (whole, all) = scan(&full);
    assert!(whole.finished());
    assert!(whole.chunks.len() >= 10);
    // Where each chunk's messages end in the full message list.
    let mut ends = Vec::new();
    let mut n = 0u64;
    for c in &whole.chunks {
        n += c.messages;
        ends.push((c.offset + c.length, n));
    }
    let step = (full.len() / 1500).max(1);
    for cut in (0..full.len()).step_by(step).chain([full.len() - 1]) {
        let prefix = &full[..cut];
        if cut < mcap::MAGIC.len() {
            assert!(scan_recording(prefix, |_| {}).is_err());
            continue;
        }
        let (rec, msgs) = scan(prefix);
        let want = ends
            .iter()
            .take_while(|(end, _)| *end <= cut as u64)
            .last()
            .map_or(0, |(_, n)| *n);
        assert_eq!(rec.messages, want, "cut at {cut}: {}", rec.tail);
        assert!(
            msgs[..] == all[..want as usize],
            "cut at {cut}: not a prefix"
        );
        assert!(!rec.finished() || cut == full.len());
        assert!(rec.readable_bytes <= cut as u64);
    }
}

#[test]
fn the_output_only_grows_by_whole_chunks_and_is_flushed_after_each() {
    // Behind the same 64 KiB buffer a file recording has, every write that reaches the
    // output (what the OS gets, what a crash can cut at) ends on a record boundary that
    // scans cleanly; after each chunk the status says how far the output got.
    let out = SharedOut::default();
    let opts = RecorderOptions {
        chunk_duration_ms: 200,
        ..RecorderOptions::simulated()
    };
    let buffered = std::io::BufWriter::with_capacity(1 << 16, out.clone());
    let (mut sink, handle) =
        Recorder::create_with_writer(buffered, &meta(0), opts).expect("create");
    for k in 0..2000u64 {
        for r in tick_records(k) {
            assert!(sink.push(SimTime::from_millis(k), r));
        }
    }
    drop(sink);
    let status = std::sync::Arc::clone(handle.status());
    handle.finish().expect("finish");
    let bytes = out.snapshot();
    let (rec, _) = scan(&bytes);
    assert!(rec.finished());
    let data_chunks = rec.chunks.iter().filter(|c| c.messages > 0).count() as u64;
    assert_eq!(status.chunks_written(), data_chunks);
    assert_eq!(
        status.written_until(),
        rec.chunks.last().map(|c| c.message_end_time)
    );
    let writes = out.writes.lock().expect("writes").clone();
    for cut in writes {
        let (r, _) = scan(&bytes[..cut]);
        assert!(
            !matches!(
                r.tail,
                RecordingTail::Truncated { .. } | RecordingTail::Damaged { .. }
            ),
            "a write ended inside a record at byte {cut}: {}",
            r.tail
        );
    }
}

#[test]
fn a_full_disk_is_visible_on_the_sink_at_once_and_what_came_before_reads_back() {
    let opts = RecorderOptions {
        chunk_duration_ms: 50,
        ring_capacity: 256,
        ..RecorderOptions::simulated()
    };
    let out = SharedOut::failing_after(60_000);
    let (mut sink, handle) =
        Recorder::create_with_writer(out.clone(), &meta(0), opts).expect("create");
    assert!(!sink.writer_failed());
    // Push until the sink reports the failure. One tick is 14 records; a 50 ms chunk is
    // 700. When the failing chunk was taken from the ring, at most the ring and one chunk
    // more can have been pushed.
    let mut pushed = 0u64;
    let mut failed_at = None;
    'ticks: for k in 0..100_000u64 {
        for r in tick_records(k) {
            if sink.writer_failed() {
                failed_at = Some(pushed);
                break 'ticks;
            }
            if sink.push(SimTime::from_millis(k), r) {
                pushed += 1;
            }
        }
    }
    let failed_at = failed_at.expect("the failure never showed on the sink");
    let failure = sink.status().failure().expect("failure details").clone();
    assert_eq!(
        failure.io_kind,
        Some(io::ErrorKind::StorageFull),
        "{failure:?}"
    );
    assert!(
        failure.message.contains("No space left"),
        "{}",
        failure.message
    );
    // After the failure pushes return at once, dropped and counted.
    assert!(!sink.push(SimTime::ZERO, EventRecord::new(EventKind::Note)));
    assert!(sink.dropped() >= 1);
    // Everything before the failure is readable: exactly the chunks the status counted.
    let bytes = out.snapshot();
    let (rec, msgs) = scan(&bytes);
    assert!(!rec.finished());
    let data_chunks = rec.chunks.iter().filter(|c| c.messages > 0).count() as u64;
    // What the status counted is there, and at most one chunk more (written just before a
    // later write of the same flush failed).
    assert!(
        (failure.chunks_written..=failure.chunks_written + 1).contains(&data_chunks),
        "{data_chunks} chunks in the output, {failure:?}"
    );
    assert!(failure.written_until <= rec.end_time, "{failure:?}");
    assert!(failure.chunks_written >= 2, "{failure:?}");
    assert!(rec.messages <= failed_at);
    assert!(msgs.iter().all(|m| m.0 != "/stats"));
    let err = handle.finish().expect_err("finish reports the failure");
    assert!(err.to_string().contains("No space left"), "{err}");
}

#[test]
fn dev_full_fails_the_recorder_visibly_before_the_run_ends() {
    let Ok(full) = std::fs::OpenOptions::new().write(true).open("/dev/full") else {
        eprintln!("skipped: no /dev/full on this system");
        return;
    };
    // Buffered as a file recording is: the first write reaches the device with the first
    // chunk.
    let full = std::io::BufWriter::with_capacity(1 << 16, full);
    let opts = RecorderOptions {
        chunk_duration_ms: 10,
        ring_capacity: 1024,
        ..RecorderOptions::simulated()
    };
    let (mut sink, handle) = Recorder::create_with_writer(full, &meta(0), opts).expect("create");
    let mut seen = false;
    'ticks: for k in 0..1_000_000u64 {
        for r in tick_records(k) {
            if sink.writer_failed() {
                seen = true;
                break 'ticks;
            }
            sink.push(SimTime::from_millis(k), r);
        }
    }
    assert!(seen, "a million ticks pushed without the failure showing");
    let f = handle.status().failure().expect("failure").clone();
    assert_eq!(f.io_kind, Some(io::ErrorKind::StorageFull));
    assert_eq!(f.chunks_written, 0);
    assert_eq!(f.written_until, None);
    drop(sink);
    let err = handle.finish().expect_err("must fail");
    assert!(
        matches!(err, RecordError::Mcap(_) | RecordError::Io(_)),
        "{err}"
    );
}

/// A fresh directory under the system temp dir for one test.
fn test_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("hilbench-rec-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("tmp dir");
    dir
}

#[test]
fn a_file_recording_appears_only_when_complete_and_replaces_the_old_file_then() {
    let dir = test_dir("atomic");
    let target = dir.join("run.mcap");
    std::fs::write(&target, b"old recording").expect("old file");
    let plan = prepare_output(&target, &[]).expect("plan");
    assert!(plan.replaces_existing());
    assert_eq!(
        plan.partial(),
        dir.canonicalize()
            .expect("canon")
            .join(format!(".run.mcap.{}.partial", std::process::id()))
    );
    let (mut sink, handle) =
        Recorder::create_at(&plan, &meta(1), RecorderOptions::default()).expect("create");
    for k in 0..100 {
        sink.push(SimTime::from_millis(k), EventRecord::new(EventKind::Note));
    }
    // While recording: the old file is untouched, the partial file exists.
    assert_eq!(std::fs::read(&target).expect("old"), b"old recording");
    assert!(plan.partial().exists());
    drop(sink);
    handle.finish().expect("finish");
    assert!(!plan.partial().exists(), "the partial file was renamed");
    let bytes = std::fs::read(&target).expect("new");
    assert_eq!(messages(&bytes).len(), 101);
    // A second recording to the same target in the same process while one runs is refused.
    let (_s1, h1) = Recorder::create(&target, &meta(1), RecorderOptions::default()).expect("1");
    let err = Recorder::create(&target, &meta(1), RecorderOptions::default()).expect_err("2");
    assert!(matches!(err, RecordError::PartialExists { .. }), "{err}");
    drop(_s1);
    h1.finish().expect("finish 1");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_failing_file_recording_leaves_the_target_alone_and_names_the_partial_file() {
    let dir = test_dir("unfinished");
    let target = dir.join("run.mcap");
    std::fs::write(&target, b"old recording").expect("old file");
    let plan = prepare_output(&target, &[]).expect("plan");
    let (mut sink, handle) =
        Recorder::create_at(&plan, &meta(1), RecorderOptions::default()).expect("create");
    sink.push(SimTime::ZERO, EventRecord::new(EventKind::Note));
    // The partial file disappears under the writer: the rename at the end fails.
    std::fs::remove_file(plan.partial()).expect("remove partial");
    drop(sink);
    let err = handle.finish().expect_err("the commit must fail");
    assert!(matches!(err, RecordError::Commit { .. }), "{err}");
    let text = err.to_string();
    assert!(
        text.contains(&plan.partial().display().to_string()),
        "{text}"
    );
    assert_eq!(std::fs::read(&target).expect("old"), b"old recording");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn prepare_output_refuses_inputs_links_and_non_files() {
    let dir = test_dir("prepare");
    let scenario = dir.join("press.toml");
    std::fs::write(&scenario, "name = \"x\"\n").expect("scenario");
    let hard = dir.join("hard.toml");
    std::fs::hard_link(&scenario, &hard).expect("hard link");
    let link = dir.join("link.mcap");
    std::os::unix::fs::symlink(dir.join("elsewhere.mcap"), &link).expect("symlink");
    let sub = dir.join("sub");
    std::fs::create_dir(&sub).expect("sub");
    let spelled = sub.join("..").join("press.toml");
    let inputs: [&std::path::Path; 2] = [&scenario, std::path::Path::new("builtin:bottle")];

    type Check = fn(&RecordError) -> bool;
    let refused: [(&std::path::Path, Check); 8] = [
        (&scenario, |e| {
            matches!(e, RecordError::OutputIsInput { .. })
        }),
        (&hard, |e| matches!(e, RecordError::OutputIsInput { .. })),
        (&spelled, |e| matches!(e, RecordError::OutputIsInput { .. })),
        (&link, |e| matches!(e, RecordError::OutputIsSymlink { .. })),
        (
            &sub,
            |e| matches!(e, RecordError::OutputNotRegular { kind, .. } if *kind == "directory"),
        ),
        (
            std::path::Path::new("/dev/null"),
            |e| matches!(e, RecordError::OutputNotRegular { kind, .. } if *kind == "device"),
        ),
        (
            std::path::Path::new("/nonexistent-hilbench-dir/x.mcap"),
            |e| matches!(e, RecordError::OutputDirectory { .. }),
        ),
        (std::path::Path::new("/"), |e| {
            matches!(e, RecordError::OutputNotRegular { .. })
        }),
    ];
    for (path, is_expected) in refused {
        match prepare_output(path, &inputs) {
            Err(e) => {
                assert!(is_expected(&e), "{}: unexpected error {e}", path.display());
                assert!(
                    e.to_string().contains(&path.display().to_string()),
                    "the message names the path: {e}"
                );
            }
            Ok(plan) => panic!("{}: accepted as {plan:?}", path.display()),
        }
    }
    let symlink_err = prepare_output(&link, &[]).expect_err("link");
    assert!(
        symlink_err.to_string().contains("elsewhere.mcap"),
        "{symlink_err}"
    );

    // Accepted: a new file (also relative to the working directory) and an existing one.
    let new = prepare_output(&dir.join("new.mcap"), &inputs).expect("new file");
    assert!(!new.replaces_existing());
    assert_eq!(
        new.target().parent(),
        Some(dir.canonicalize().expect("c").as_path())
    );
    let old = dir.join("old.mcap");
    std::fs::write(&old, b"x").expect("old");
    assert!(
        prepare_output(&old, &inputs)
            .expect("old")
            .replaces_existing()
    );
    let rel = prepare_output(std::path::Path::new("hilbench-rel-test.mcap"), &[]).expect("rel");
    assert_eq!(
        rel.target(),
        std::env::current_dir()
            .expect("cwd")
            .canonicalize()
            .expect("c")
            .join("hilbench-rel-test.mcap")
    );
    // Nothing was created by planning.
    assert!(!dir.join("new.mcap").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn partial_path_is_hidden_beside_the_target_with_the_pid() {
    assert_eq!(
        partial_path(std::path::Path::new("/data/runs/bottle.mcap"), 4242),
        std::path::PathBuf::from("/data/runs/.bottle.mcap.4242.partial")
    );
}

#[test]
fn recover_recording_turns_a_cut_file_into_a_finished_one() {
    let dir = test_dir("recover");
    let opts = RecorderOptions {
        chunk_duration_ms: 100,
        ..RecorderOptions::simulated()
    };
    let (_, full) = record_ticks(1000, 4, opts);
    let (whole, all) = scan(&full);
    let cut_chunk = &whole.chunks[whole.chunks.len() / 2];
    // Cut in the middle of a chunk: everything before it must come back.
    let cut = (cut_chunk.offset + cut_chunk.length / 2) as usize;
    let crashed = dir.join("crashed.mcap");
    std::fs::write(&crashed, &full[..cut]).expect("write cut file");
    let fixed = dir.join("fixed.mcap");
    let rec = recover_recording(&crashed, &fixed).expect("recover");
    assert!(
        matches!(rec.tail, RecordingTail::Truncated { .. }),
        "{}",
        rec.tail
    );
    let bytes = std::fs::read(&fixed).expect("read fixed");
    let summary = mcap::Summary::read(&bytes).expect("summary").expect("some");
    assert_eq!(summary.channels.len(), Topic::COUNT, "every channel kept");
    let got: Vec<Msg> = messages(&bytes).iter().map(msg_of).collect();
    assert_eq!(got.len() as u64, rec.messages);
    assert!(
        got[..] == all[..got.len()],
        "recovered messages are a prefix of the run"
    );
    let md = metadata_records(&bytes);
    assert_eq!(md[0].name, "hilbench");
    let info = &md.last().expect("recovery record").metadata;
    assert_eq!(md.last().map(|m| m.name.as_str()), Some(RECOVERY_METADATA));
    assert_eq!(info["messages"], rec.messages.to_string());
    // It will not write over its input.
    let err = recover_recording(&crashed, &crashed).expect_err("same file");
    assert!(matches!(err, RecordError::OutputIsInput { .. }), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn scan_refuses_what_is_not_mcap_and_reports_damage() {
    assert!(matches!(
        scan_recording(b"name = \"bottle\"\n", |_| {}),
        Err(RecordError::NotMcap { .. })
    ));
    let plain = RecorderOptions {
        compression: RecordCompression::None,
        ..RecorderOptions::simulated()
    };
    let (_, mut bytes) = record_ticks(300, 1, plain);
    let (whole, _) = scan(&bytes);
    let c = whole.chunks[0];
    // Flip a byte in the middle of the first chunk's data: its CRC no longer matches.
    let i = (c.offset + c.length / 2) as usize;
    bytes[i] ^= 0x55;
    let (rec, msgs) = scan(&bytes);
    assert!(
        matches!(rec.tail, RecordingTail::Damaged { offset, .. } if offset == c.offset),
        "{}",
        rec.tail
    );
    assert!(msgs.is_empty(), "nothing from a damaged chunk");
}
