//! Error messages of `hilbench run` as a user reads them: one line, each cause once, the
//! scenario's own key with its line and column, numbers short, control characters escaped,
//! and scenario files above 4 MiB refused before they can fill the memory.
#![allow(dead_code, unused_imports)]

include!("../../tests/common/split_helpers.rs");

use std::os::unix::process::CommandExt;

/// Runs `hilbench ARGS`; returns (exit code, stderr). The child's address space is capped
/// at 2 GiB, so a reader that does not stop fails fast instead of filling the machine.
fn hilbench(args: &[&str]) -> (Option<i32>, String) {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_hilbench"));
    cmd.args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    // SAFETY: setrlimit is async-signal-safe and gets a valid struct.
    unsafe {
        cmd.pre_exec(|| {
            let cap = libc::rlimit {
                rlim_cur: 2 << 30,
                rlim_max: 2 << 30,
            };
            libc::setrlimit(libc::RLIMIT_AS, &cap);
            Ok(())
        });
    }
    let out = cmd.output().unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// A scenario file holding `text`.
fn scenario_file(name: &str, text: &str) -> String {
    let path = tmp(name);
    std::fs::write(&path, text).unwrap();
    path.to_str().unwrap().to_string()
}

/// The one line of a failed command, after checking exit 2, one line and no panic.
fn one_line(args: &[&str]) -> String {
    let (code, stderr) = hilbench(args);
    assert_eq!(code, Some(2), "{args:?}: {stderr}");
    assert_eq!(stderr.lines().count(), 1, "{args:?}: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    stderr.trim_end().to_string()
}

#[test]
fn scenario_files_above_4_mib_are_refused_naming_the_file_and_the_limit() {
    let mut big = String::from("name = \"big\"\n");
    while big.len() < 5_000_000 {
        big.push_str("# a comment line to make the file long, as a wrong file would be\n");
    }
    let big = scenario_file("big.toml", &big);
    for path in ["/dev/zero", big.as_str()] {
        let line = one_line(&["run", path, "--no-record"]);
        assert!(line.starts_with(&format!("hilbench: {path}: ")), "{line}");
        assert!(line.contains("4194304 bytes, 4 MiB"), "{line}");
        assert!(line.contains("check that this is the scenario"), "{line}");
    }
}

#[test]
fn each_cause_of_an_error_is_printed_once() {
    let cases: &[(&[&str], &[&str])] = &[
        (
            &["run", "/nonexistent/missing.toml"],
            &["/nonexistent/missing.toml", "No such file or directory"],
        ),
        (
            &["run", "bottle", "--out", "/nonexistent/dir/x.mcap"],
            &[
                "cannot record to /nonexistent/dir/x.mcap",
                "No such file or directory",
            ],
        ),
    ];
    for (args, once) in cases {
        let line = one_line(args);
        for text in *once {
            assert_eq!(line.matches(text).count(), 1, "{text:?} in {line}");
        }
    }
}

#[test]
fn scenario_errors_name_the_key_its_position_and_what_is_allowed() {
    // (scenario text, what the line must hold, what it must not)
    let cases: &[(&str, &[&str], &[&str])] = &[
        (
            "name = \"t\"\nseed = -1\n",
            &[":2:8: seed: -1 ", "0..=18446744073709551615"],
            &["u64"],
        ),
        (
            "name = \"t\"\nseed = 18446744073709551616\n",
            &[":2:8: seed: ", "0..=18446744073709551615"],
            &["i128", "u64"],
        ),
        (
            "name = \"t\"\nduration_s = 1e300\n",
            &[":2:14: duration_s: 1e300 is out of bounds"],
            &["0000000000"],
        ),
        (
            "name = \"t\"\n[controller.arm]\ncommand_rate_hz = 5000\n",
            &[
                ":3:19: controller.arm.command_rate_hz: 5000 ",
                "[controller.arm]",
            ],
            &["arm_client"],
        ),
        (
            "name = \"t\"\n[start]\nq0_deg = [0, 200, 0, 0, 0, 0]\n",
            &[":3:19: start.q0_deg: 0 (element [2]) ", "joint 3"],
            &["q0_rad", "running"],
        ),
        (
            "name = \"t\\u0000\\u001b[31m\"\n",
            &[":1:8: name: ", r"\0", r"\u{1b}[31m"],
            &[],
        ),
    ];
    for (i, (text, holds, lacks)) in cases.iter().enumerate() {
        let path = scenario_file(&format!("bad-{i}.toml"), text);
        let line = one_line(&["run", &path, "--no-record"]);
        assert!(line.starts_with(&format!("hilbench: {path}:")), "{line}");
        assert!(!line.chars().any(char::is_control), "{line:?}");
        for h in *holds {
            assert!(line.contains(h), "{text}: {h:?} in {line}");
        }
        for l in *lacks {
            assert!(!line.contains(l), "{text}: {l:?} in {line}");
        }
    }
}

#[test]
fn a_huge_duration_override_is_printed_short() {
    for (given, shown) in [("1e300", "--duration 1e300:"), ("5000", "--duration 5000:")] {
        let line = one_line(&["run", "bottle", "--no-record", "--duration", given]);
        assert!(line.contains(shown), "{line}");
    }
}

#[test]
fn out_may_not_be_the_scenario_file_and_a_replaced_recording_is_announced() {
    let dir = std::env::temp_dir().join(format!("hilbench-out-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let scenario = dir.join("mine.toml");
    std::fs::write(&scenario, "name = \"mine\"\nduration_s = 0.2\n").unwrap();
    let path = scenario.to_str().unwrap();
    let run = |out: &str| {
        Command::new(env!("CARGO_BIN_EXE_hilbench"))
            .args(["run", path, "--out", out])
            .stdin(Stdio::null())
            .output()
            .unwrap()
    };
    let same = run(path);
    let stderr = String::from_utf8_lossy(&same.stderr);
    assert_eq!(same.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains(&format!("--out {path}")), "{stderr}");
    assert_eq!(
        std::fs::read_to_string(&scenario).unwrap(),
        "name = \"mine\"\nduration_s = 0.2\n",
        "the scenario file is untouched"
    );
    let out = dir.join("mine.mcap");
    let out = out.to_str().unwrap();
    let first = run(out);
    assert!(!String::from_utf8_lossy(&first.stderr).contains("replacing"));
    let second = run(out);
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert!(
        stderr.contains(&format!("replacing the existing {out}")),
        "{stderr}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
