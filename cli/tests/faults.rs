//! `hilbench faults` and `[[faults]]` as a user runs them: the built-in matrix passes on
//! bottle and covers every fault kind, a kept cell reproduces with `hilbench run`, a wrong
//! expectation fails with the fault's exit status, bad fault entries are clear errors, and a
//! faulted run is as reproducible as one without.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

fn hilbench(args: &[&str], dir: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_hilbench"))
        .args(args)
        .current_dir(dir)
        .stdin(Stdio::null())
        .output()
        .expect("the hilbench binary runs")
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hilbench-faults-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// The bottle with one fault appended.
fn bottle_with(dir: &Path, fault: &str) -> PathBuf {
    let bottle = include_str!("../../hil/scenarios/bottle.toml");
    let path = dir.join("faulted.toml");
    std::fs::write(&path, format!("{bottle}\n[[faults]]\n{fault}\n")).unwrap();
    path
}

/// A column of a result file's outcome.
fn column<'a>(outcome: &'a serde_json::Value, name: &str) -> &'a str {
    outcome["columns"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c[0] == name)
        .and_then(|c| c[1].as_str())
        .unwrap_or_else(|| panic!("no column {name} in {outcome}"))
}

#[test]
fn the_built_in_matrix_passes_on_bottle_and_covers_every_kind() {
    let dir = scratch("matrix");
    let out = hilbench(
        &["faults", "--json", "results.json", "--junit", "faults.xml"],
        &dir,
    );
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stdout));
    let doc: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("results.json")).unwrap()).unwrap();
    let cells = doc["outcomes"].as_array().expect("an outcomes array");
    assert!(cells.len() >= 30, "{} cells", cells.len());
    assert_eq!(doc["total"], cells.len());
    let missed: Vec<String> = cells
        .iter()
        .filter(|c| c["pass"] != true)
        .map(|c| format!("{}: {}", c["id"], c["failure"]))
        .collect();
    assert!(missed.is_empty(), "cells that missed: {missed:#?}");
    for kind in hilbench::firmware_sim::fault::FaultKind::ALL {
        assert!(
            cells.iter().any(|c| column(c, "fault") == kind.as_str()),
            "no cell injects {kind}"
        );
    }
    // Both expectations are exercised, and every safe stop reports its latencies and a
    // complete recording.
    let stops: Vec<_> = cells
        .iter()
        .filter(|c| column(c, "expected").starts_with("safe_stop"))
        .collect();
    assert!(stops.len() >= 10, "{} safe stops", stops.len());
    for c in stops {
        assert!(column(c, "detect_ms").parse::<f64>().is_ok(), "{c}");
        assert!(column(c, "stop_ms").parse::<f64>().is_ok(), "{c}");
        assert!(column(c, "recording").starts_with("complete"), "{c}");
    }
    assert!(
        cells
            .iter()
            .any(|c| column(c, "expected") == "ride_through")
    );
    // The JUnit file has one test case per cell and no failure.
    let xml = std::fs::read_to_string(dir.join("faults.xml")).unwrap();
    assert_eq!(xml.matches("<testcase ").count(), cells.len(), "{xml}");
    assert!(!xml.contains("<failure"), "{xml}");
}

#[test]
fn a_kept_cell_reproduces_with_hilbench_run() {
    let dir = scratch("keep");
    let out = hilbench(
        &[
            "faults",
            "--only",
            "arm_estop",
            "--out",
            "cells",
            "--keep-all",
        ],
        &dir,
    );
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let table = text(&out.stdout);
    assert!(
        table.contains("arm_estop") && table.contains("PASS: 1 of 1 cells passed"),
        "{table}"
    );
    let toml = dir.join("cells/arm_estop.toml");
    assert!(toml.is_file() && dir.join("cells/arm_estop.mcap").is_file());
    let run = hilbench(&["run", toml.to_str().unwrap(), "--no-record"], &dir);
    let summary = text(&run.stdout);
    assert_eq!(run.status.code(), Some(0), "{summary}");
    assert!(summary.contains("MET  arm_estop"), "{summary}");
    assert!(summary.contains("PASS stopped_within_s"), "{summary}");
}

#[test]
fn a_fault_that_stops_the_arm_fails_a_ride_through_with_status_4() {
    let dir = scratch("miss");
    let path = bottle_with(
        &dir,
        "kind = \"bus_off\"\non = \"contact\"\nat_s = 0.5\nduration_s = 0.3\nexpect = \"ride_through\"",
    );
    let out = hilbench(&["run", path.to_str().unwrap(), "--no-record"], &dir);
    let summary = text(&out.stdout);
    assert_eq!(out.status.code(), Some(4), "{summary}");
    assert!(summary.contains("MISS bus_off#1"), "{summary}");
    assert!(summary.contains("FAIL no_faults"), "{summary}");
    assert!(summary.trim_end().ends_with("FAIL"), "{summary}");
}

#[test]
fn a_bad_fault_entry_names_file_line_and_key() {
    let dir = scratch("bad");
    for (fault, key, says) in [
        (
            "kind = \"ft_stuck\"\ndelay_ticks = 3",
            "faults.delay_ticks",
            "does not apply to kind `ft_stuck`",
        ),
        (
            "kind = \"drop\"\nprobability = 1.5",
            "faults.probability",
            "out of bounds",
        ),
        (
            "kind = \"drop\"\nat_s = 100.0",
            "faults.at_s",
            "after the end of the run",
        ),
        (
            "kind = \"drop\"\nexpect = \"safe_stop\"\nexpect_fault = \"nope\"",
            "faults.expect_fault",
            "no supervisor fault is named 'nope'",
        ),
        ("kind = \"ft300_corrupt\"", "faults.kind", "FT 300"),
    ] {
        let path = bottle_with(&dir, fault);
        let out = hilbench(&["run", path.to_str().unwrap(), "--no-record"], &dir);
        let err = text(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{fault}: {err}");
        assert!(
            err.contains("faulted.toml:"),
            "{fault}: names the file and line: {err}"
        );
        assert!(err.contains(key) && err.contains(says), "{fault}: {err}");
    }
    let path = bottle_with(&dir, "kind = \"no_such_fault\"");
    let out = hilbench(&["run", path.to_str().unwrap(), "--no-record"], &dir);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out.stderr).contains("no_such_fault"),
        "{}",
        text(&out.stderr)
    );
}

#[test]
fn a_faulted_run_records_its_faults_and_repeats_byte_for_byte() {
    let dir = scratch("repeat");
    let path = bottle_with(
        &dir,
        "kind = \"drop\"\non = \"contact\"\nids = [0x200, 0x201]\ndirection = \"to_controller\"\nprobability = 0.05\nduration_s = 1.0\nexpect = \"ride_through\"",
    );
    let p = path.to_str().unwrap();
    for name in ["a.mcap", "b.mcap"] {
        let out = hilbench(&["run", p, "--out", name], &dir);
        assert_eq!(out.status.code(), Some(0), "{}", text(&out.stdout));
    }
    let a = std::fs::read(dir.join("a.mcap")).unwrap();
    assert_eq!(
        a,
        std::fs::read(dir.join("b.mcap")).unwrap(),
        "same seed, same bytes"
    );
    // The start and the end of the fault are on /faults.
    let summary = mcap::Summary::read(&a).unwrap().expect("a summary");
    let faults = summary
        .channels
        .values()
        .find(|c| c.topic == "/faults")
        .expect("a /faults channel");
    let phases: Vec<String> = mcap::MessageStream::new(&a)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.id == faults.id)
        .map(|m| {
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            format!(
                "{} {}",
                v["kind"].as_str().unwrap(),
                v["phase"].as_str().unwrap()
            )
        })
        .collect();
    assert_eq!(phases, ["drop start", "drop end"]);
    // Another seed draws other frames.
    let out = hilbench(&["run", p, "--out", "c.mcap", "--seed", "2"], &dir);
    assert!(out.status.success(), "{}", text(&out.stdout));
    assert_ne!(a, std::fs::read(dir.join("c.mcap")).unwrap());
}
