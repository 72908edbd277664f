//! Rough end-to-end throughput of the recorder: push records for `TICKS` simulated 1 kHz
//! ticks (11 records each, one of every kind) through a blocking ring, let the writer thread
//! encode them to JSON and write zstd MCAP, and print messages per second.
//!
//! ```text
//! cargo run --release --example record_throughput -- [TICKS] [OUT.mcap] [zstd|none]
//! ```
//!
//! The file is left at OUT.mcap (default `target/record_throughput.mcap`) for
//! `hil/tools/check_mcap.py`.

use std::path::PathBuf;
use std::time::Instant;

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
use hilbench::record::RunMetadata;
use hilbench::record::TimingRecord;
use hilbench::record::TwistRecord;
use hilbench::record::WrenchRecord;

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let ticks: u64 = args
        .next()
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(100_000);
    let path = PathBuf::from(
        args.next()
            .unwrap_or_else(|| "target/record_throughput.mcap".to_string()),
    );
    let compression = match args.next().as_deref() {
        None | Some("zstd") => RecordCompression::Zstd,
        Some("none") => RecordCompression::None,
        Some(other) => anyhow::bail!("unknown compression {other:?}: use zstd or none"),
    };
    let meta = RunMetadata {
        scenario_name: "throughput".to_string(),
        scenario_toml: "name = \"throughput\"\n".to_string(),
        seed: 1,
        extra: Default::default(),
    };
    let opts = RecorderOptions {
        compression,
        ..RecorderOptions::simulated()
    };
    let start = Instant::now();
    let (mut sink, handle) = Recorder::create(&path, &meta, opts)?;
    for k in 0..ticks {
        let t = SimTime::from_millis(k);
        let x = k as f64 * 1e-3;
        let s = x.sin();
        let frame = CanFrame::standard(0x201, &k.to_le_bytes()).unwrap_or_else(|| {
            unreachable!("0x201 is a valid 11-bit id and 8 bytes fit a classic frame")
        });
        let can = CanRecord {
            frame,
            bus: 0,
            timestamp: t,
        };
        let w = WrenchRecord {
            force_n: [0.1 * s, -0.2 * s, -10.0 + s],
            torque_nm: [0.01 * s, 0.02 * x.cos(), 0.0],
        };
        sink.push(t, Record::FtMeasured(w));
        sink.push(t, Record::FtTrue(w));
        sink.push(
            t,
            TwistRecord {
                linear_mps: [0.0, 0.01 * s, -0.002],
                angular_radps: [0.0, 0.1 * s, 0.0],
                frame: FrameId::Tool,
            },
        );
        sink.push(
            t,
            PoseRecord {
                position_m: [0.3, 0.1 * s, 0.2],
                ..PoseRecord::default()
            },
        );
        sink.push(
            t,
            JointStateRecord {
                position_rad: [s; 6],
                velocity_radps: [x.cos(); 6],
            },
        );
        sink.push(
            t,
            PolicyTermsRecord {
                gate: 1.0 - s.tanh().abs(),
                force_error_y_n: s,
                force_error_z_n: -s,
                tau_x_nm: 0.01 * s,
                tau_y_nm: 0.02 * s,
                ..Default::default()
            },
        );
        sink.push(
            t,
            ContactRecord {
                in_contact: s > 0.0,
                depth_m: 1e-4 * s.max(0.0),
                misalignment_rad: 0.05 * x.cos(),
            },
        );
        sink.push(t, TimingRecord::new(k, 0, &[1200, 800, 300], false));
        sink.push(t, Record::CanRx(can));
        sink.push(t, Record::CanTx(can));
        sink.push(
            t,
            EventRecord {
                kind: EventKind::Note,
                code: k as u32,
                value: s,
                detail: "throughput",
            },
        );
    }
    drop(sink);
    let stats = handle.finish()?;
    let secs = start.elapsed().as_secs_f64();
    let bytes = std::fs::metadata(&path)?.len();
    println!(
        "{} messages ({} dropped) in {:.3} s: {:.0} messages/s, {:.1} MB file ({:.1} bytes/message), {}",
        stats.records_written,
        stats.dropped_records,
        secs,
        stats.records_written as f64 / secs,
        bytes as f64 / 1e6,
        bytes as f64 / stats.records_written as f64,
        path.display()
    );
    Ok(())
}
