//! A recording that cannot be written (a full disk, a file-size limit) ends the run at once
//! with its summary and a failing verdict, instead of running to the end and losing both.
//!
//! The disk is made "full" for the child process alone with `RLIMIT_FSIZE` (writes past the
//! limit fail with EFBIG, SIGXFSZ ignored), which needs no privileges and no real full disk.

use std::os::unix::process::CommandExt;
use std::process::{Command, Stdio};

#[test]
fn a_recording_that_fails_mid_run_stops_the_run_with_its_summary_and_fails_it() {
    let dir = std::env::temp_dir().join(format!("hilbench-full-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("full.mcap");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_hilbench"));
    cmd.args(["run", "bottle", "--duration", "3600", "--out"])
        .arg(&out)
        .stdin(Stdio::null());
    // SAFETY: only async-signal-safe calls (setrlimit, signal) between fork and exec.
    unsafe {
        cmd.pre_exec(|| {
            let limit = libc::rlimit {
                rlim_cur: 256 * 1024,
                rlim_max: 256 * 1024,
            };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &limit) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
            Ok(())
        });
    }
    let run = cmd.output().unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(1), "{stdout}\n{stderr}");
    assert!(stdout.contains("ended by recording failed"), "{stdout}");
    assert!(
        stdout.contains("error: the recording failed at"),
        "the error is in the summary: {stdout}"
    );
    assert!(stdout.contains("FAIL no_errors"), "{stdout}");
    assert!(stdout.trim_end().ends_with("FAIL"), "{stdout}");
    // The run stopped at once: far from its hour of simulated time.
    let simulated: f64 = stdout
        .split(": ")
        .nth(1)
        .and_then(|rest| rest.split(" s ").next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no simulated time in {stdout}"));
    assert!(
        simulated < 600.0,
        "ran {simulated} s of 3600 after the failure"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
