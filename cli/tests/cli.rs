//! The `hilbench` command line as a user runs it: errors exit 2 with one line naming the
//! problem, and SIGTERM stops `hilbench control`, which commands zero velocity and finishes
//! its recording.
//!
//! The helpers (scenarios, an emulator on a thread, recordings) are the split-process tests'
//! own, included from the library's `tests/common/split_helpers.rs`.
#![allow(dead_code, unused_imports)]

include!("../../tests/common/split_helpers.rs");

/// Runs `hilbench ARGS` in a scratch directory; returns (exit code, stdout, stderr).
fn hilbench(args: &[&str]) -> (Option<i32>, String, String) {
    let dir = tmp("cli-scratch");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_hilbench"))
        .args(args)
        .current_dir(&dir)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let leftovers: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
    assert!(
        leftovers.is_empty(),
        "{args:?} left files behind: {leftovers:?}"
    );
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn cli_errors_exit_2_with_one_line_naming_the_problem() {
    let (_, cannelloni) = cannelloni_specs();
    let cannelloni = cannelloni.to_string();
    let missing_ft = format!("ft300:{MISSING}");
    let missing_can = format!("slcan:{MISSING}");
    let cases: &[(&[&str], &str)] = &[
        (&["control", "--can", &missing_can], MISSING),
        (
            &["control", "--can", &cannelloni, "--ft", &missing_ft],
            MISSING,
        ),
        (&["control", "--can", "bogus:x"], "bogus"),
        (&["control", "--can", "slcan-tcp:nohost"], "nohost"),
        (
            &["control", "--can", "virtual", "--ft", "ft400:/dev/x"],
            "ft400",
        ),
        (&["emulate", "--can", "virtual"], "virtual"),
        (&["emulate", "--can", "bogus:x"], "bogus"),
        (
            &["emulate", "--can", "slcan:pty", "--ft300", MISSING],
            MISSING,
        ),
    ];
    for (args, names) in cases {
        let (code, stdout, stderr) = hilbench(args);
        assert_eq!(
            code,
            Some(2),
            "{args:?}: stdout {stdout:?} stderr {stderr:?}"
        );
        let lines: Vec<&str> = stderr.lines().collect();
        assert_eq!(
            lines.len(),
            1,
            "{args:?}: one line on stderr, got {stderr:?}"
        );
        assert!(lines[0].contains(names), "{args:?}: {stderr:?}");
        assert!(lines[0].starts_with("hilbench "), "{args:?}: {stderr:?}");
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr:?}");
    }
}

/// Sends `signal` to `pid`.
fn kill(pid: u32, signal: libc::c_int) {
    let pid = libc::pid_t::try_from(pid).unwrap();
    // SAFETY: kill(2) has no memory-safety preconditions.
    assert_eq!(
        unsafe { libc::kill(pid, signal) },
        0,
        "kill({pid}, {signal})"
    );
}

#[test]
fn sigterm_stops_hilbench_control_which_finishes_its_recording() {
    let loaded = scenario();
    let scenario_path = tmp("sigterm-scenario.toml");
    std::fs::write(&scenario_path, &loaded.text).unwrap();
    let emu = RunningEmulator::start(&loaded, slcan_tcp_any_port(), None, None);
    let can = can_of(&emu.endpoints).to_string();
    let out = tmp("sigterm.mcap");
    let mut child = Command::new(env!("CARGO_BIN_EXE_hilbench"))
        .args([
            "control",
            "--can",
            &can,
            "--cpu",
            "any",
            "--priority",
            "0",
            "--out",
        ])
        .arg(&out)
        .arg(&scenario_path)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The controller is talking (about a second of commands) when the signal comes.
    emu.wait_for_frames(200);
    kill(child.id(), libc::SIGTERM);
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if start.elapsed() > PATIENCE {
            let _ = child.kill();
            panic!("hilbench control did not exit after SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(20));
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
    let emu = emu.finish();
    // It handled the signal (not killed by it) and judged the short run: interrupted, exit 3.
    assert_eq!(status.code(), Some(3), "{status:?}\n{stdout}\n{stderr}");
    assert!(
        stdout.contains("ended by stop requested (SIGTERM)"),
        "{stdout}\n{stderr}"
    );
    assert!(stdout.trim_end().ends_with("INTERRUPTED"), "{stdout}");
    let rec = Recording::read(&out);
    assert!(
        rec.metadata.contains_key(TRAILER_METADATA),
        "the file is finished"
    );
    assert!(rec.count("/can/tx") > 0);
    // The recording says what ended the run, once, before the stop window.
    let ends: Vec<_> = rec
        .events()
        .filter(|(_, v)| v["kind"] == "run_end")
        .map(|(t, v)| (t, v["detail"].as_str().unwrap_or("").to_string()))
        .collect();
    assert_eq!(ends.len(), 1, "{ends:?}");
    assert_eq!(ends[0].1, "stop requested (signal)");
    // It stopped early, and the last thing it commanded is zero velocity.
    let last_tick = rec
        .messages
        .iter()
        .filter(|(t, _, _)| t == "/exec/timing")
        .map(|(_, time, _)| *time)
        .max()
        .expect("timing records");
    let end_ns = (loaded.scenario.duration_s * 1e9) as u64;
    assert!(last_tick < end_ns, "stopped before the scenario's end");
    // The stop window is 0.3 s of zero commands, on the wire and in /cmd/twist.
    let window = last_tick.saturating_sub(200_000_000);
    assert!(
        twist_frames_zero_after(&rec, window),
        "the arm gets zero velocity before the controller exits"
    );
    assert!(
        commands_zero_after(&rec, window),
        "the recording shows the zero command"
    );
    assert!(emu.counters.frames_received > 0);
}
