//! MCAP recording throughput at the bench's channel mix.
//!
//! One iteration records a whole run of [`TICKS`] simulated 1 ms ticks (the length of the
//! built-in `bottle` scenario): open the recorder, push every record, drop the sink and
//! finish the file. What one tick pushes, as the bench loop does:
//!
//! - 7 state records: `/ft/measured`, `/ft/true`, `/policy/terms`, `/arm/tool_pose`,
//!   `/arm/joint_state`, `/truth/contact`, `/exec/timing`;
//! - CAN: a READ_SG request (`/can/tx`, id 0x200, no data) and its two replies (`/can/rx`,
//!   0x200 with 8 bytes, 0x201 with 6); every 10 ticks a twist pair (`/can/tx`, 0x100 and
//!   0x101) and the 7 arm status frames (`/can/rx`, 0x180..=0x186);
//! - every 10 ticks a `/cmd/twist`; every 1000 ticks an `/events` note.
//!
//! That is about 11 records a tick. The records are generated before the clock starts, so
//! the figures are the recorder's alone (push, ring, JSON, MCAP, compression, output).
//!
//! ```text
//! cargo bench --bench record            # criterion figures, then a summary table
//! cargo test --benches                  # each case once, as a smoke test
//! ```
//!
//! Besides criterion's own report it prints, per case, messages/s, output MB/s, JSON MB/s
//! and the producer's share (time until the last push returned), from a few extra runs.
//!
//! The peer is the `mcap` crate's writer alone (`mcap-floor/*`): the same number of messages
//! on 13 channels, each a fixed 64-byte payload (no encoding at all), written with the same
//! chunk size and compression settings. No recorder built on that writer can be faster, so
//! the table also prints the real-time-factor ceiling each case implies for a run of
//! `TICKS` ms (run length / time to record it).

mod common;

use std::hint::black_box;
use std::io::Cursor;
use std::path::Path;
use std::time::{Duration, Instant};

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use hilbench::Recorder;
use hilbench::RecorderOptions;
use hilbench::firmware_sim::util::frame::CanFrame;
use hilbench::firmware_sim::util::time::SimTime;
use hilbench::record::CanRecord;
use hilbench::record::ContactRecord;
use hilbench::record::EventKind;
use hilbench::record::EventRecord;
use hilbench::record::FrameId;
use hilbench::record::JointStateRecord;
use hilbench::record::PolicyTermsRecord;
use hilbench::record::PoseRecord;
use hilbench::record::Record;
use hilbench::record::RecordCompression;
use hilbench::record::RecordSink;
use hilbench::record::RunMetadata;
use hilbench::record::TimingRecord;
use hilbench::record::TwistRecord;
use hilbench::record::WrenchRecord;

/// Ticks of one run: the 8 s `bottle` scenario at 1 kHz.
const TICKS: u64 = 8000;

fn frame(id: u16, data: &[u8]) -> CanFrame {
    CanFrame::standard(id, data)
        .unwrap_or_else(|| unreachable!("ids below 0x800 and up to 8 bytes are valid"))
}

fn i16_bytes(v: [f64; 3], scale: f64) -> [u8; 8] {
    let mut b = [0u8; 8];
    for (i, x) in v.iter().enumerate() {
        let q = (x * scale).clamp(-32768.0, 32767.0) as i16;
        b[2 * i..2 * i + 2].copy_from_slice(&q.to_le_bytes());
    }
    b[6] = 0x5a;
    b
}

/// The records of `ticks` ticks of a press-and-slide run, with smoothly varying values of
/// realistic size (full-precision floats, as the simulation produces them).
fn generate(ticks: u64) -> Vec<(SimTime, Record)> {
    let mut out = Vec::with_capacity(ticks as usize * 12);
    for k in 0..ticks {
        let t = SimTime::from_millis(k);
        let s = k as f64 * 1e-3;
        let (sn, cs) = (s * 3.1).sin_cos();
        let fz = -12.0 + 2.0 * sn + 0.013 * (s * 977.0).sin();
        let force = [0.31 * cs + 0.004 * (s * 411.0).sin(), -1.7 * sn, fz];
        let torque = [0.021 * sn, -0.013 * cs, 0.0007 * (s * 53.0).sin()];
        let q = [
            0.1 * sn,
            -0.9 + 0.05 * cs,
            1.3 + 0.02 * sn,
            -0.4 * cs,
            0.7,
            -1.1 + 0.01 * s,
        ];
        let qd = q.map(|x| 0.03 * x * cs);
        let twist_lin = [0.0, 0.012 * cs, -0.002 * sn];
        let twist_ang = [0.08 * sn, -0.05 * cs, 0.0];
        out.push((
            t,
            Record::FtMeasured(WrenchRecord {
                force_n: force,
                torque_nm: torque,
            }),
        ));
        out.push((
            t,
            Record::FtTrue(WrenchRecord {
                force_n: force.map(|f| f * 0.998),
                torque_nm: torque.map(|m| m * 1.001),
            }),
        ));
        out.push((
            t,
            Record::PolicyTerms(PolicyTermsRecord {
                gate: 1.0 - 0.5 * (force[1] * 0.2).tanh(),
                force_error_y_n: force[1] + 0.5,
                force_error_z_n: fz + 10.0,
                tau_x_nm: torque[0],
                tau_y_nm: torque[1],
                wrench_force_n: force,
                wrench_torque_nm: torque,
                twist_linear_mps: twist_lin,
                twist_angular_radps: twist_ang,
            }),
        ));
        let half = 0.5 * (0.3 * sn);
        out.push((
            t,
            Record::ToolPose(PoseRecord {
                position_m: [0.42 + 0.01 * cs, -0.05 * sn, 0.21 + 0.003 * sn],
                orientation_xyzw: [half.sin(), 0.0, 0.0, half.cos()],
                frame: FrameId::Base,
            }),
        ));
        out.push((
            t,
            Record::JointState(JointStateRecord {
                position_rad: q,
                velocity_radps: qd,
            }),
        ));
        out.push((
            t,
            Record::Contact(ContactRecord {
                in_contact: fz < -10.5,
                depth_m: (-(fz + 10.5) * 1e-4).max(0.0),
                misalignment_rad: 0.02 * cs.abs(),
            }),
        ));
        let exec = [1180 + k % 97, 640 + k % 31, 210 + k % 7, 95];
        out.push((t, Record::Timing(TimingRecord::new(k, 0, &exec, false))));
        let can = |f: CanFrame| CanRecord {
            frame: f,
            bus: 0,
            timestamp: t,
        };
        out.push((t, Record::CanTx(can(frame(0x200, &[])))));
        let mut sg_a = i16_bytes([force[0], force[1], fz], 1000.0);
        sg_a[6] = (k & 0xff) as u8;
        out.push((t, Record::CanRx(can(frame(0x200, &sg_a)))));
        out.push((
            t,
            Record::CanRx(can(frame(0x201, &i16_bytes(torque, 1e5)[..6]))),
        ));
        if k % 10 == 0 {
            out.push((
                t,
                Record::CmdTwist(TwistRecord {
                    linear_mps: twist_lin,
                    angular_radps: twist_ang,
                    frame: FrameId::Tool,
                }),
            ));
            out.push((
                t,
                Record::CanTx(can(frame(0x100, &i16_bytes(twist_lin, 1e5)))),
            ));
            out.push((
                t,
                Record::CanTx(can(frame(0x101, &i16_bytes(twist_ang, 1e4)))),
            ));
            let arm: [[f64; 3]; 7] = [
                [1.0, 0.0, 0.0],
                [q[0], q[1], q[2]],
                [q[3], q[4], q[5]],
                [qd[0], qd[1], qd[2]],
                [qd[3], qd[4], qd[5]],
                [0.42, -0.05 * sn, 0.21],
                [0.3 * sn, 0.0, 0.0],
            ];
            for (i, v) in arm.iter().enumerate() {
                out.push((
                    t,
                    Record::CanRx(can(frame(0x180 + i as u16, &i16_bytes(*v, 1e4)))),
                ));
            }
        }
        if k % 1000 == 0 {
            out.push((
                t,
                Record::Event(EventRecord {
                    kind: EventKind::Phase,
                    code: (k / 1000) as u32,
                    value: s,
                    detail: "phase",
                }),
            ));
        }
    }
    out
}

fn meta() -> RunMetadata {
    RunMetadata {
        scenario_name: "bottle".to_string(),
        scenario_toml: "name = \"bottle\"\n".to_string(),
        seed: 7,
        extra: Default::default(),
    }
}

fn opts(compression: RecordCompression) -> RecorderOptions {
    RecorderOptions {
        compression,
        ..RecorderOptions::simulated()
    }
}

/// What one recorded run cost.
#[derive(Clone, Copy)]
struct RunCost {
    total: Duration,
    producer: Duration,
    out_bytes: u64,
}

fn push_all(sink: &mut RecordSink, records: &[(SimTime, Record)]) {
    for (t, r) in records {
        black_box(sink.push(*t, *r));
    }
}

fn run_mem(records: &[(SimTime, Record)], c: RecordCompression) -> RunCost {
    let start = Instant::now();
    let (mut sink, handle) =
        Recorder::create_with_writer(Cursor::new(Vec::with_capacity(32 << 20)), &meta(), opts(c))
            .unwrap_or_else(|e| panic!("recorder: {e}"));
    push_all(&mut sink, records);
    drop(sink);
    let producer = start.elapsed();
    let (stats, out) = handle
        .finish_into_inner()
        .unwrap_or_else(|e| panic!("finish: {e}"));
    let total = start.elapsed();
    assert_eq!(stats.records_written, records.len() as u64);
    RunCost {
        total,
        producer,
        out_bytes: out.get_ref().len() as u64,
    }
}

fn run_file(records: &[(SimTime, Record)], c: RecordCompression, path: &Path) -> RunCost {
    let start = Instant::now();
    let (mut sink, handle) =
        Recorder::create(path, &meta(), opts(c)).unwrap_or_else(|e| panic!("recorder: {e}"));
    push_all(&mut sink, records);
    drop(sink);
    let producer = start.elapsed();
    let stats = handle.finish().unwrap_or_else(|e| panic!("finish: {e}"));
    let total = start.elapsed();
    assert_eq!(stats.records_written, records.len() as u64);
    let out_bytes = std::fs::metadata(path).map_or(0, |m| m.len());
    RunCost {
        total,
        producer,
        out_bytes,
    }
}

/// The `mcap` crate's writer alone: `n` messages of a fixed 64-byte payload round-robin on
/// 13 channels, with the recorder's chunking and compression settings, to memory.
fn mcap_floor(n: usize, compression: RecordCompression) -> RunCost {
    let start = Instant::now();
    let o = opts(compression);
    let mut w = mcap::WriteOptions::new()
        .compression(match compression {
            RecordCompression::Zstd => Some(mcap::Compression::Zstd),
            RecordCompression::None => None,
        })
        .compression_level(o.zstd_level)
        .compression_threads(0)
        .chunk_size(Some(o.chunk_size_bytes))
        .create(Cursor::new(Vec::with_capacity(32 << 20)))
        .unwrap_or_else(|e| panic!("mcap writer: {e}"));
    let none = std::collections::BTreeMap::new();
    let channels: Vec<u16> = (0..13)
        .map(|i| {
            let schema = w
                .add_schema(&format!("s{i}"), "jsonschema", b"{}")
                .unwrap_or_else(|e| panic!("schema: {e}"));
            w.add_channel(schema, &format!("/t{i}"), "json", &none)
                .unwrap_or_else(|e| panic!("channel: {e}"))
        })
        .collect();
    let mut payload = [0u8; 64];
    for k in 0..n {
        payload[..8].copy_from_slice(&(k as u64).to_le_bytes());
        let header = mcap::records::MessageHeader {
            channel_id: channels[k % channels.len()],
            sequence: k as u32,
            log_time: k as u64 * 90_000,
            publish_time: k as u64 * 90_000,
        };
        w.write_to_known_channel(&header, black_box(&payload))
            .unwrap_or_else(|e| panic!("write: {e}"));
    }
    w.finish().unwrap_or_else(|e| panic!("finish: {e}"));
    let out_bytes = w.into_inner().get_ref().len() as u64;
    let total = start.elapsed();
    RunCost {
        total,
        producer: total,
        out_bytes,
    }
}

/// Uncompressed size of the messages' JSON, from one uncompressed run's file minus a run of
/// no messages (the MCAP framing and index are a few % on top; good enough for MB/s).
fn json_bytes(records: &[(SimTime, Record)]) -> u64 {
    let full = run_mem(records, RecordCompression::None).out_bytes;
    let empty = run_mem(&[], RecordCompression::None).out_bytes;
    full.saturating_sub(empty)
}

struct Case {
    name: &'static str,
    compression: RecordCompression,
    to_file: bool,
}

const CASES: [Case; 4] = [
    Case {
        name: "zstd/mem",
        compression: RecordCompression::Zstd,
        to_file: false,
    },
    Case {
        name: "none/mem",
        compression: RecordCompression::None,
        to_file: false,
    },
    Case {
        name: "zstd/file",
        compression: RecordCompression::Zstd,
        to_file: true,
    },
    Case {
        name: "none/file",
        compression: RecordCompression::None,
        to_file: true,
    },
];

/// The peer cases: the `mcap` writer alone (see the module docs).
const FLOORS: [(&str, RecordCompression); 2] = [
    ("mcap-floor/zstd", RecordCompression::Zstd),
    ("mcap-floor/none", RecordCompression::None),
];

fn run_case(case: &Case, records: &[(SimTime, Record)], path: &Path) -> RunCost {
    if case.to_file {
        run_file(records, case.compression, path)
    } else {
        run_mem(records, case.compression)
    }
}

fn bench_record(c: &mut Criterion) {
    let records = generate(TICKS);
    let n = records.len() as u64;
    let path =
        std::env::temp_dir().join(format!("hilbench-bench-record-{}.mcap", std::process::id()));
    let mut group = c.benchmark_group(format!("record_{TICKS}_ticks"));
    group.throughput(Throughput::Elements(n));
    for case in &CASES {
        group.bench_function(case.name, |b| {
            b.iter_custom(|iters| {
                (0..iters)
                    .map(|_| run_case(case, &records, &path).total)
                    .sum()
            })
        });
    }
    for (name, compression) in FLOORS {
        group.bench_function(name, |b| {
            b.iter_custom(|iters| {
                (0..iters)
                    .map(|_| mcap_floor(records.len(), compression).total)
                    .sum()
            })
        });
    }
    group.finish();

    // Criterion runs each case once under `cargo test --benches`; skip the table there.
    if common::is_bench_run() {
        summary(&records, &path);
    }
    let _ = std::fs::remove_file(&path);
}

fn summary(records: &[(SimTime, Record)], path: &Path) {
    const RUNS: usize = 15;
    let n = records.len() as f64;
    let json = json_bytes(records) as f64;
    println!(
        "\n{} messages per run ({} ticks), {:.1} MB of JSON ({:.0} bytes/message)",
        records.len(),
        TICKS,
        json / 1e6,
        json / n
    );
    println!(
        "{:<16} {:>8} {:>12} {:>9} {:>9} {:>8} {:>8} {:>9}",
        "case", "run ms", "messages/s", "JSON MB/s", "out MB/s", "out MB", "push ms", "RT ceil"
    );
    let run_s = TICKS as f64 * 1e-3;
    let mut medians = Vec::new();
    let mut row = |name: &str, mut costs: Vec<RunCost>, json_mbps: bool| {
        costs.sort_by_key(|c| c.total);
        // The median run: the machine is shared, so the best run flatters and the mean drifts.
        let m = costs[RUNS / 2];
        let secs = m.total.as_secs_f64();
        println!(
            "{:<16} {:>8.2} {:>12.0} {:>9} {:>9.0} {:>8.2} {:>8.2} {:>8.0}x",
            name,
            secs * 1e3,
            n / secs,
            if json_mbps {
                format!("{:.0}", json / secs / 1e6)
            } else {
                "-".to_string()
            },
            m.out_bytes as f64 / secs / 1e6,
            m.out_bytes as f64 / 1e6,
            m.producer.as_secs_f64() * 1e3,
            run_s / secs,
        );
        medians.push((name.to_string(), secs));
    };
    for case in &CASES {
        row(
            case.name,
            (0..RUNS).map(|_| run_case(case, records, path)).collect(),
            true,
        );
    }
    for (name, compression) in FLOORS {
        row(
            name,
            (0..RUNS)
                .map(|_| mcap_floor(records.len(), compression))
                .collect(),
            false,
        );
    }
    let get = |k: &str| {
        medians
            .iter()
            .find(|(n, _)| n == k)
            .map_or(f64::NAN, |m| m.1)
    };
    println!(
        "recorder / mcap writer alone, same run: zstd {:.2}, none {:.2}. RT ceil = {:.0} ms \
         simulated / run ms: the fastest real-time factor a recorded run could reach",
        get("zstd/mem") / get("mcap-floor/zstd"),
        get("none/mem") / get("mcap-floor/none"),
        run_s * 1e3,
    );
}

// Sample size and times are set here rather than on the group so that `--sample-size`,
// `--warm-up-time` and `--measurement-time` on the command line override them.
criterion_group! {
    name = benches;
    config = common::short_criterion()
        .sample_size(20)
        .measurement_time(Duration::from_secs(4))
        .warm_up_time(Duration::from_secs(1));
    targets = bench_record
}
criterion_main!(benches);
