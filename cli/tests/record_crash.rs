//! A `hilbench run` that dies without cleaning up leaves a recording that reads back up to its
//! last complete chunk.
//!
//! Each test starts `hilbench run bottle --duration 3600 --out DIR/run.mcap` on the simulated
//! clock (an hour of simulated time: far more than the test lets it run), waits until the
//! partial file holds [`CHUNKS_BEFORE_KILL`] complete chunks of messages, and sends a signal
//! whose default action ends the process at once (SIGKILL, SIGUSR1: `hilbench` handles
//! SIGINT, SIGTERM, SIGHUP and SIGQUIT through its stop path, `tests/signals.rs`). What is
//! left is `DIR/.run.mcap.<pid>.partial` ([`hilbench::record::partial_path`]); `run.mcap`
//! itself must not exist.
//!
//! # What "readable up to its last second" means, and what is asserted
//!
//! The recorder writes a chunk only once it is complete, and ends every chunk before it spans
//! one second of log time (`RecorderOptions::chunk_duration_ms`, 1000) or 1 MiB. So a killed
//! run loses the chunk it was filling, which covers less than one second of log time, plus
//! the records still in the ring between the tick and the writer; everything before is in the
//! file. Where the run itself was at the kill is not in the recording (that is what was
//! lost), so the test checks what the recording itself shows:
//!
//! 1. the file reads (our [`hilbench::record::scan_recording`], and Python's `mcap` reader through
//!    `hil/tools/recover_mcap.py` when it is installed) up to its last complete chunk, and the
//!    two readers agree on chunks, messages and the last log time;
//! 2. every chunk in it spans less than one second of log time, which bounds the open chunk
//!    that the kill lost;
//! 3. the messages are gap-free: per channel, sequence numbers 1, 2, 3, ... and the last
//!    message's log time is the last chunk's end;
//! 4. everything the test saw in the file before the kill is still there, unchanged;
//! 5. (SIGKILL) the messages are exactly the first messages of a clean run of the same
//!    scenario and seed, byte for byte, and `recover_recording` turns the file into a
//!    finished, indexed one with the same messages.
//!
//! No wall-clock time is asserted; the waits have generous limits only so that a broken
//! build fails instead of hanging.

use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use hilbench::record::{RecordingTail, Recovery, partial_path, recover_recording, scan_recording};

/// Complete chunks of messages the partial file must hold before the signal is sent.
const CHUNKS_BEFORE_KILL: usize = 8;

/// The recorder's chunk duration bound (the default of `RecorderOptions::chunk_duration_ms`).
const CHUNK_DURATION_NS: u64 = 1_000_000_000;

/// Only one `hilbench` at a time: the machine running the tests may be small.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// A message as read: topic, sequence, log time, payload.
type Msg = (String, u32, u64, Vec<u8>);

fn read(bytes: &[u8]) -> (Recovery, Vec<Msg>) {
    let mut msgs = Vec::new();
    let rec = scan_recording(bytes, |m| {
        msgs.push((
            m.channel.topic.clone(),
            m.sequence,
            m.log_time,
            m.data.to_vec(),
        ))
    })
    .expect("an MCAP file");
    (rec, msgs)
}

fn data_chunks(rec: &Recovery) -> usize {
    rec.chunks.iter().filter(|c| c.messages > 0).count()
}

fn test_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hilbench-crash-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("test dir");
    dir.canonicalize().expect("canonical test dir")
}

fn start_run(out: &Path, duration_s: &str, stderr: &Path) -> Child {
    Command::new(env!("CARGO_BIN_EXE_hilbench"))
        .args(["run", "bottle", "--duration", duration_s, "--out"])
        .arg(out)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(stderr).expect("stderr file"))
        .spawn()
        .expect("start hilbench")
}

/// Waits until `partial` holds `chunks` complete chunks of messages; returns what it held.
fn wait_for_chunks(child: &mut Child, partial: &Path, chunks: usize, stderr: &Path) -> Vec<u8> {
    let give_up = Instant::now() + Duration::from_secs(600);
    loop {
        if let Ok(bytes) = std::fs::read(partial) {
            if bytes.len() >= 8 && data_chunks(&read(&bytes).0) >= chunks {
                return bytes;
            }
        }
        if let Ok(Some(status)) = child.try_wait() {
            panic!(
                "hilbench ended ({status}) before writing {chunks} chunks to {}: {}",
                partial.display(),
                std::fs::read_to_string(stderr).unwrap_or_default()
            );
        }
        assert!(
            Instant::now() < give_up,
            "no {chunks} chunks in {} after 10 minutes",
            partial.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Runs `hilbench run bottle` for an hour of simulated time, sends `signal` once the file
/// holds a few chunks, and checks points 1-4 of the module docs. Returns the recording as
/// left and its messages.
fn kill_mid_run(signal: libc::c_int, name: &str) -> (PathBuf, Recovery, Vec<Msg>) {
    let dir = test_dir(name);
    let target = dir.join("run.mcap");
    let stderr = dir.join("stderr.txt");
    let mut child = start_run(&target, "3600", &stderr);
    let partial = partial_path(&target, child.id());
    let before = wait_for_chunks(&mut child, &partial, CHUNKS_BEFORE_KILL, &stderr);
    let pid = libc::pid_t::try_from(child.id()).expect("pid");
    // SAFETY: kill(2) on our own child's pid, which has not been waited for yet.
    let rc = unsafe { libc::kill(pid, signal) };
    assert_eq!(rc, 0, "kill failed: {}", std::io::Error::last_os_error());
    let status = child.wait().expect("wait");
    assert_eq!(
        status.signal(),
        Some(signal),
        "hilbench should have died of the signal, got {status}"
    );

    assert!(
        !target.exists(),
        "an unfinished run must not create {target:?}"
    );
    let bytes = std::fs::read(&partial).expect("the partial file stays after a crash");
    let (rec, msgs) = read(&bytes);

    // 1. Readable up to its last complete chunk; not finished, not damaged.
    assert!(
        matches!(
            rec.tail,
            RecordingTail::BetweenRecords | RecordingTail::Truncated { .. }
        ),
        "{}",
        rec.tail
    );
    assert_eq!(rec.metadata[0].name, "hilbench");
    assert_eq!(rec.metadata[0].metadata["scenario_name"], "bottle");
    let last = *rec.chunks.last().expect("chunks");
    assert_eq!(rec.end_time, Some(last.message_end_time));

    // 2. Every chunk spans less than a second of log time: the lost open chunk did too.
    for c in &rec.chunks {
        let span = c.message_end_time.as_nanos() - c.message_start_time.as_nanos();
        assert!(
            span < CHUNK_DURATION_NS,
            "chunk at {} spans {span} ns",
            c.offset
        );
    }

    // 3. Gap-free: per channel the sequence numbers count 1, 2, 3, ...
    let mut next_seq = std::collections::BTreeMap::new();
    for (topic, seq, _, _) in &msgs {
        let want = next_seq.entry(topic.clone()).or_insert(1u32);
        assert_eq!(
            seq, want,
            "{topic}: a message is missing before sequence {seq}"
        );
        *want += 1;
    }

    // 4. What was in the file before the kill is still there, unchanged.
    let (seen, seen_msgs) = read(&before);
    assert!(data_chunks(&rec) >= data_chunks(&seen));
    assert!(
        msgs[..seen_msgs.len()] == seen_msgs[..],
        "the messages seen before the kill changed"
    );
    assert!(rec.end_time >= seen.end_time);

    python_reads_the_same(&partial, &rec);
    eprintln!(
        "{name}: killed with signal {signal}; {} holds {} chunks, {} messages, log time up to {:?} ({})",
        partial.display(),
        data_chunks(&rec),
        rec.messages,
        rec.end_time,
        rec.tail
    );
    (partial, rec, msgs)
}

/// Point 1 with Python's `mcap` package, when python3 has it (CI installs it).
fn python_reads_the_same(partial: &Path, rec: &Recovery) {
    let has_mcap = Command::new("python3")
        .args(["-c", "import mcap"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !has_mcap {
        eprintln!(
            "SKIPPED the Python check: python3 with the `mcap` package not found (pip install mcap)"
        );
        return;
    }
    let tool = Path::new(env!("CARGO_MANIFEST_DIR")).join("../hil/tools/recover_mcap.py");
    let out = Command::new("python3")
        .arg(&tool)
        .arg(partial)
        .args(["--json", "--require-unfinished"])
        .output()
        .expect("run recover_mcap.py");
    assert!(
        out.status.success(),
        "recover_mcap.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("recover_mcap.py --json output");
    assert_eq!(report["finished"], false);
    assert_eq!(report["chunks"].as_u64(), Some(data_chunks(rec) as u64));
    assert_eq!(report["messages"].as_u64(), Some(rec.messages));
    assert_eq!(
        report["end_time_ns"].as_u64(),
        rec.end_time.map(|t| t.as_nanos())
    );
    for (topic, n) in &rec.per_topic {
        assert_eq!(report["per_topic"][topic].as_u64(), Some(*n), "{topic}");
    }
}

#[test]
fn sigkill_leaves_every_complete_chunk_readable_and_identical_to_a_clean_run() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let (partial, rec, msgs) = kill_mid_run(libc::SIGKILL, "kill");

    // 5. The same scenario and seed run cleanly past the crashed file's end: the crashed
    // file's messages are its first messages, byte for byte.
    let end_s = rec.end_time.expect("messages").as_nanos() / 1_000_000_000;
    let dir = partial.parent().expect("dir").to_path_buf();
    let reference = dir.join("reference.mcap");
    let stderr = dir.join("reference-stderr.txt");
    let status = start_run(&reference, &(end_s + 2).to_string(), &stderr)
        .wait()
        .expect("reference run");
    assert!(
        status.code().is_some_and(|c| c <= 1),
        "reference run failed ({status}): {}",
        std::fs::read_to_string(&stderr).unwrap_or_default()
    );
    let (full, full_msgs) = read(&std::fs::read(&reference).expect("reference file"));
    assert!(full.finished());
    assert!(full_msgs.len() > msgs.len());
    assert!(
        full_msgs[..msgs.len()] == msgs[..],
        "the crashed run's messages differ from a clean run's"
    );

    // And the file can be made whole.
    let fixed = dir.join("recovered.mcap");
    let r = recover_recording(&partial, &fixed).expect("recover");
    assert_eq!(r.messages, rec.messages);
    let fixed_bytes = std::fs::read(&fixed).expect("recovered file");
    let summary = mcap::Summary::read(&fixed_bytes)
        .expect("summary")
        .expect("the recovered file is indexed");
    let stats = summary.stats.expect("statistics");
    assert_eq!(stats.message_count, rec.messages);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn sigusr1_leaves_every_complete_chunk_readable() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let (partial, _, _) = kill_mid_run(libc::SIGUSR1, "usr1");
    let _ = std::fs::remove_dir_all(partial.parent().expect("dir"));
}

/// The contrast: SIGTERM is handled, the run stops through its stop path, and the finished
/// recording is renamed into place with no partial file left.
#[test]
fn sigterm_stops_the_run_and_puts_a_finished_recording_in_place() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let dir = test_dir("term");
    let target = dir.join("run.mcap");
    let stderr = dir.join("stderr.txt");
    let mut child = start_run(&target, "3600", &stderr);
    let partial = partial_path(&target, child.id());
    wait_for_chunks(&mut child, &partial, 2, &stderr);
    let pid = libc::pid_t::try_from(child.id()).expect("pid");
    // SAFETY: kill(2) on our own child's pid, which has not been waited for yet.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGTERM) }, 0);
    let status = child.wait().expect("wait");
    assert_eq!(status.signal(), None, "SIGTERM is handled: {status}");
    assert!(!partial.exists(), "the partial file was renamed");
    let (rec, msgs) = read(&std::fs::read(&target).expect("finished recording"));
    assert!(rec.finished(), "{}", rec.tail);
    assert_eq!(msgs.last().map(|m| m.0.as_str()), Some("/stats"));
    let _ = std::fs::remove_dir_all(&dir);
}
