//! What `hilbench` does when its standard output cannot be written: a reader that closes
//! the pipe early ends the output quietly with the run's own status; a full disk is said
//! once on stderr and exits 2 (1 when the run failed anyway); nothing panics.
#![allow(dead_code, unused_imports)]

include!("../../tests/common/split_helpers.rs");

/// Runs `hilbench ARGS` with `stdout` as its standard output; returns (exit code, stderr).
fn hilbench_to(args: &[&str], stdout: Stdio) -> (Option<i32>, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_hilbench"))
        .args(args)
        .stdin(Stdio::null())
        .stdout(stdout)
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn a_full_disk_on_stdout_is_said_once_on_stderr_and_exits_2() {
    let out = tmp("full.mcap");
    let out = out.to_str().unwrap();
    // (arguments, exit status): a passing run, a failing run (its verdict stays 1), the
    // scenario list and clap's help text.
    let cases: &[(&[&str], i32)] = &[
        (&["run", "bottle", "--out", out], 2),
        (&["run", "bottle", "--duration", "0.5", "--out", out], 1),
        (&["scenarios"], 2),
        (&["--help"], 2),
    ];
    for (args, code) in cases {
        let full = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/full")
            .unwrap();
        let (status, stderr) = hilbench_to(args, Stdio::from(full));
        assert_eq!(status, Some(*code), "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
        assert_eq!(
            stderr.matches("cannot write to standard output").count(),
            1,
            "{args:?}: {stderr}"
        );
        assert!(
            stderr.contains("No space left on device"),
            "{args:?}: {stderr}"
        );
        if args[0] == "run" {
            Recording::read(Path::new(out));
        }
    }
}

#[test]
fn a_reader_that_closes_stdout_early_ends_the_output_quietly() {
    let out = tmp("pipe.mcap");
    let out = out.to_str().unwrap();
    let cases: &[(&[&str], i32)] = &[
        (&["run", "bottle", "--json", "--out", out], 0),
        (&["run", "bottle", "--duration", "0.5", "--out", out], 1),
        (&["scenarios", "--template"], 0),
    ];
    for (args, code) in cases {
        let mut child = Command::new(env!("CARGO_BIN_EXE_hilbench"))
            .args(*args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        // The reader goes away before hilbench writes a byte (`| head -c0`): every write to
        // stdout fails with EPIPE.
        drop(child.stdout.take());
        let mut stderr = String::new();
        child
            .stderr
            .take()
            .unwrap()
            .read_to_string(&mut stderr)
            .unwrap();
        let status = child.wait().unwrap();
        assert_eq!(status.code(), Some(*code), "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
        assert!(!stderr.contains("standard output"), "{args:?}: {stderr}");
        if args.contains(&"--json") {
            // The human summary still went to stderr.
            assert!(stderr.trim_end().ends_with("PASS"), "{stderr}");
        }
    }
}
