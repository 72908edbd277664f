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
    assert_eq!(file_stats.message_count, 20 * 12 + 1);
    assert_eq!(stats.records_written, 20 * 12);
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
    assert_eq!(msgs.len(), 20 * 12 + 1);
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

    let last = msgs.last().expect("stats message");
    assert_eq!(last.channel.topic, "/stats");
    assert_eq!(last.log_time, 19_000_000);
    let s = json_of(last);
    assert_eq!(s["dropped_records"], 0);
    assert_eq!(s["records_written"], 240);
    assert_eq!(s["messages"]["estimate_contact"], 20);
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
    assert_eq!(messages(&a).len(), 200 * 12 + 1);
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
    let cases: [(RecorderOptions, &str); 7] = [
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
    assert!(matches!(err, RecordError::Create { .. }), "{err}");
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
