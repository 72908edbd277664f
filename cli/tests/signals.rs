//! The stop signals as a user (or a dropped SSH session) sends them to `hilbench run`:
//! SIGHUP, SIGQUIT, SIGINT and SIGTERM each end the run through its stop path, however early
//! they come, and the summary names the signal; `nohup` keeps SIGHUP ignored.
//!
//! The recordings are read back with the mcap crate (the helpers are the split-process
//! tests' own, from the library's `tests/common/split_helpers.rs`).
#![allow(dead_code, unused_imports)]

include!("../../tests/common/split_helpers.rs");

use std::os::unix::fs::OpenOptionsExt;
use std::os::unix::process::CommandExt;
use std::process::{Child, ExitStatus};

/// What the child starts with for one signal, set between fork and exec.
#[derive(Debug, Clone, Copy)]
enum Start {
    /// The default action (whatever the test runner had).
    Default,
    /// Blocked: a signal sent before hilbench's handlers are in place waits for them.
    Blocked,
    /// Ignored and blocked, as `nohup` leaves SIGHUP (blocked too, so that the signal is
    /// still pending when hilbench looks at it).
    IgnoredAndBlocked,
}

/// `hilbench run SCENARIO --out OUT ARGS...` with stdout and stderr captured, `signal`
/// starting as `start` says.
fn spawn_run(
    scenario: &str,
    out: &Path,
    args: &[&str],
    signal: libc::c_int,
    start: Start,
) -> Child {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_hilbench"));
    cmd.arg("run")
        .arg(scenario)
        .arg("--out")
        .arg(out)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let hook = move || {
        // SAFETY: only async-signal-safe calls (signal, sigprocmask) on a local set.
        unsafe {
            let action = match start {
                Start::IgnoredAndBlocked => libc::SIG_IGN,
                Start::Default | Start::Blocked => libc::SIG_DFL,
            };
            libc::signal(signal, action);
            if !matches!(start, Start::Default) {
                let mut set: libc::sigset_t = std::mem::zeroed();
                libc::sigemptyset(&mut set);
                libc::sigaddset(&mut set, signal);
                libc::sigprocmask(libc::SIG_BLOCK, &set, std::ptr::null_mut());
            }
        }
        Ok(())
    };
    // SAFETY: the hook only makes async-signal-safe calls.
    unsafe {
        cmd.pre_exec(hook);
    }
    cmd.spawn().unwrap()
}

/// Sends `signal` to `child`.
fn kill(child: &Child, signal: libc::c_int) {
    let pid = libc::pid_t::try_from(child.id()).unwrap();
    // SAFETY: kill(2) has no memory-safety preconditions.
    assert_eq!(
        unsafe { libc::kill(pid, signal) },
        0,
        "kill({pid}, {signal})"
    );
}

/// Waits for `child` (killing it after [`PATIENCE`]: it did not stop) and returns its status,
/// stdout and stderr.
fn finish(mut child: Child, what: &str) -> (ExitStatus, String, String) {
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if start.elapsed() > PATIENCE {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{what}: hilbench run did not stop");
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let mut stdout = String::new();
    let mut stderr = String::new();
    child
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut stdout)
        .unwrap();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut stderr)
        .unwrap();
    (status, stdout, stderr)
}

/// The run ended through its stop path on `name`: it exited (no signal death) with a
/// verdict, the summary names the signal, and the recording is finished and ends the run
/// once, before the scenario's hour was up.
fn assert_stopped_by(name: &str, status: ExitStatus, stdout: &str, stderr: &str, out: &Path) {
    // Interrupted: exit 3 and the INTERRUPTED verdict, never PASS.
    assert_eq!(
        status.code(),
        Some(3),
        "{name}: {status:?}\n{stdout}\n{stderr}"
    );
    assert!(
        stdout.trim_end().ends_with("INTERRUPTED"),
        "{name}: {stdout}\n{stderr}"
    );
    assert!(
        stdout.contains(&format!("ended by stop requested ({name})")),
        "{name}: {stdout}\n{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    let rec = Recording::read(out);
    assert!(
        rec.metadata.contains_key(TRAILER_METADATA),
        "{name}: the file is finished"
    );
    let ends: Vec<_> = rec
        .events()
        .filter(|(_, v)| v["kind"] == "run_end")
        .map(|(_, v)| v["detail"].as_str().unwrap_or("").to_string())
        .collect();
    assert_eq!(ends, ["stop requested (signal)"], "{name}");
    let last_tick = rec
        .messages
        .iter()
        .filter(|(t, _, _)| t == "/exec/timing")
        .map(|(_, time, _)| *time)
        .max()
        .unwrap_or(0);
    assert!(
        last_tick < 3_600_000_000_000,
        "{name}: stopped before the end"
    );
}

const SIGNALS: [(libc::c_int, &str); 4] = [
    (libc::SIGHUP, "SIGHUP"),
    (libc::SIGQUIT, "SIGQUIT"),
    (libc::SIGINT, "SIGINT"),
    (libc::SIGTERM, "SIGTERM"),
];

#[test]
fn each_stop_signal_ends_a_running_run_through_the_stop_path() {
    for (signal, name) in SIGNALS {
        let out = tmp(&format!("running-{name}.mcap"));
        let child = spawn_run(
            "bottle",
            &out,
            &["--duration", "3600"],
            signal,
            Start::Default,
        );
        // Running: the recording is being written (to its partial file until it is finished).
        let partial = hilbench::record::partial_path(&out, child.id());
        let start = Instant::now();
        while std::fs::metadata(&partial).map_or(0, |m| m.len()) == 0 {
            assert!(start.elapsed() < PATIENCE, "{name}: no recording appeared");
            std::thread::sleep(Duration::from_millis(5));
        }
        kill(&child, signal);
        let (status, stdout, stderr) = finish(child, name);
        assert_stopped_by(name, status, &stdout, &stderr, &out);
    }
}

#[test]
fn a_signal_right_after_spawn_still_gives_a_finished_run() {
    // Before `main`, no program can handle a signal; started with it blocked, hilbench
    // takes the pending signal once its handler is in place.
    for (signal, name) in [SIGNALS[0], SIGNALS[1]] {
        let out = tmp(&format!("early-{name}.mcap"));
        let child = spawn_run(
            "bottle",
            &out,
            &["--duration", "3600"],
            signal,
            Start::Blocked,
        );
        kill(&child, signal);
        let (status, stdout, stderr) = finish(child, name);
        assert_stopped_by(name, status, &stdout, &stderr, &out);
    }
}

#[test]
fn a_signal_while_the_scenario_is_read_stops_the_run_that_follows() {
    let fifo = tmp("scenario-fifo.toml");
    let c = std::ffi::CString::new(fifo.as_os_str().as_encoded_bytes()).unwrap();
    // SAFETY: a valid NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0, "mkfifo");
    let out = tmp("fifo.mcap");
    let child = spawn_run(
        fifo.to_str().unwrap(),
        &out,
        &["--duration", "3600"],
        libc::SIGHUP,
        Start::Default,
    );
    // Opening the FIFO for writing succeeds once hilbench has it open for reading: it is
    // reading its scenario when the signal comes.
    let start = Instant::now();
    let mut writer = loop {
        match std::fs::OpenOptions::new()
            .write(true)
            .custom_flags(libc::O_NONBLOCK)
            .open(&fifo)
        {
            Ok(f) => break f,
            Err(e) if e.raw_os_error() == Some(libc::ENXIO) => {
                assert!(
                    start.elapsed() < PATIENCE,
                    "hilbench never opened the scenario"
                );
                std::thread::sleep(Duration::from_millis(5));
            }
            Err(e) => panic!("open the FIFO: {e}"),
        }
    };
    kill(&child, libc::SIGHUP);
    writer
        .write_all(Scenario::resolve("bottle").unwrap().text.as_bytes())
        .unwrap();
    drop(writer);
    let (status, stdout, stderr) = finish(child, "SIGHUP while reading");
    std::fs::remove_file(&fifo).unwrap();
    assert_stopped_by("SIGHUP", status, &stdout, &stderr, &out);
}

#[test]
fn sighup_stays_ignored_under_nohup() {
    let out = tmp("nohup.mcap");
    let child = spawn_run(
        "bottle",
        &out,
        &["--duration", "0.5"],
        libc::SIGHUP,
        Start::IgnoredAndBlocked,
    );
    kill(&child, libc::SIGHUP);
    let (status, stdout, stderr) = finish(child, "nohup");
    assert!(status.code().is_some(), "{status:?}\n{stderr}");
    assert!(
        stdout.contains("ended by end of scenario"),
        "{stdout}\n{stderr}"
    );
    assert!(
        Recording::read(&out)
            .metadata
            .contains_key(TRAILER_METADATA)
    );
}
