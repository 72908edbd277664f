//! The whole loop: scenario -> rig + controller on the virtual bus -> recording and summary.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};

use firmware_sim::util::time::SimTime;
use hilbench::Bench;
use hilbench::RunOptions;
use hilbench::Scenario;
use hilbench::run;

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hilbench-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn builtin_scenarios_pass_their_acceptance_criteria() {
    for name in hilbench::builtin_names() {
        let loaded = Scenario::resolve(name).unwrap();
        let report = run(&loaded, &RunOptions::default()).unwrap();
        let s = &report.summary;
        assert!(s.passed, "{name} failed: {:#?}", s.criteria);
        assert!(!s.criteria.is_empty());
        assert_eq!(s.counts.faults, 0);
        assert_eq!(
            s.counts.frames_rejected, 0,
            "{name}: nothing on a clean bus is refused"
        );
        assert!(
            report.final_joint_speed_radps < 1e-3,
            "{name}: the arm stops at the end"
        );
    }
}

#[test]
fn same_scenario_and_seed_give_byte_identical_recordings() {
    let loaded = Scenario::resolve("bottle").unwrap();
    let record = |file: &str, seed: u64| {
        let path = tmp(file);
        let opts = RunOptions {
            out: Some(path.clone()),
            seed: Some(seed),
            duration_s: Some(2.0),
            ..RunOptions::default()
        };
        let r = run(&loaded, &opts).unwrap();
        assert_eq!(r.record_stats.as_ref().unwrap().dropped_records, 0);
        std::fs::read(path).unwrap()
    };
    let a = record("det-a.mcap", 7);
    let b = record("det-b.mcap", 7);
    assert!(a.len() > 10_000, "a real recording ({} bytes)", a.len());
    assert!(
        a == b,
        "two runs with the same seed differ ({} vs {} bytes)",
        a.len(),
        b.len()
    );
    let c = record("det-c.mcap", 8);
    assert!(a != c, "the seed reaches the recording (sensor noise)");
}

#[test]
fn a_stop_request_commands_zero_and_leaves_a_readable_recording() {
    let loaded = Scenario::resolve("bottle").unwrap();
    let path = tmp("stop.mcap");
    let stop = AtomicBool::new(false);
    let opts = RunOptions {
        out: Some(path.clone()),
        stop: Some(&stop),
        ..RunOptions::default()
    };
    let mut bench = Bench::simulated(&loaded, &opts).unwrap();
    // Run into the approach, while the arm is moving.
    bench.run_until(SimTime::from_millis(1500), None).unwrap();
    let moving = bench.rig().truth().qdot_radps.amax();
    assert!(
        moving > 1e-3,
        "the arm moves before the stop ({moving} rad/s)"
    );
    stop.store(true, Ordering::Relaxed);
    let reason = bench.run_until(bench.end(), Some(&stop)).unwrap();
    assert_eq!(reason, hilbench::runtime::exec::StopReason::Flag);
    let report = bench.finish("stop requested (signal)");
    // First-order decay over the stop window: well under 1 % of the speed it had.
    assert!(
        report.final_joint_speed_radps < 0.01 * moving,
        "arm speed after stop {}",
        report.final_joint_speed_radps
    );
    let stats = report.record_stats.unwrap();
    assert!(stats.records_written > 1000);
    // The file is complete: the reader finds its summary and every message.
    let bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("a finished MCAP has a summary");
    let total: u64 = summary.stats.as_ref().map_or(0, |s| s.message_count);
    assert_eq!(total, stats.records_written + 1, "every record plus /stats");
    // The end-of-run timing report is in the file too.
    let end = metadata_record(&path, hilbench::record::TRAILER_METADATA);
    let clock: serde_json::Value = serde_json::from_str(&end["timing_clock"]).unwrap();
    assert_eq!(clock["ticks"].as_u64(), Some(report.timing.clock.ticks));
    assert!(clock["ticks"].as_u64().unwrap() > 1500);
}

#[test]
fn the_recording_ends_with_the_wake_latency_histogram_of_every_tick() {
    let loaded = Scenario::resolve("bottle").unwrap();
    let path = tmp("histogram.mcap");
    let opts = RunOptions {
        out: Some(path.clone()),
        duration_s: Some(0.5),
        ..RunOptions::default()
    };
    let report = run(&loaded, &opts).unwrap();
    let ticks = report.timing.clock.ticks;
    assert!(ticks > 500, "the run and its stop window ({ticks} ticks)");
    let end = metadata_record(&path, hilbench::record::TRAILER_METADATA);
    let buckets: Vec<[u64; 2]> =
        serde_json::from_str(&end[hilbench::session::bench::WAKE_LATENCY_HISTOGRAM_KEY]).unwrap();
    assert!(!buckets.is_empty());
    assert!(
        buckets.iter().all(|[_, count]| *count > 0),
        "only non-empty buckets"
    );
    assert!(
        buckets.windows(2).all(|w| w[0][0] < w[1][0]),
        "buckets in increasing order: {buckets:?}"
    );
    let total: u64 = buckets.iter().map(|[_, count]| count).sum();
    assert_eq!(total, ticks, "one wake-up per tick: {buckets:?}");
    // The simulated clock wakes exactly on the deadline.
    assert_eq!(buckets, vec![[0, ticks]]);
    // Wall-clock figures stay out of a simulated run's file, so it stays reproducible.
    assert!(!end.contains_key(hilbench::session::bench::TASK_WALL_HISTOGRAM_KEY));
    assert!(!end.contains_key("timing_wall"));
}

#[test]
fn a_sensor_that_goes_silent_faults_the_supervisor_and_stops_the_arm() {
    // The sensor answers at 1 kHz until a RESET puts its firmware into a 10 ms reboot window,
    // longer than the supervisor's 5 ms F/T timeout.
    let text = Scenario::resolve("bottle").unwrap().text.replacen(
        "\n[supervisor]",
        "\n[supervisor]\nft_timeout_s = 0.005\n",
        1,
    );
    let loaded = Scenario::from_toml_str(&text, "silent.toml").unwrap();
    let mut bench = Bench::simulated(&loaded, &RunOptions::default()).unwrap();
    bench.run_until(SimTime::from_millis(1000), None).unwrap();
    assert!(bench.controller().fault().is_none());
    bench.inject_device_frame(&firmware_sim::ft::netcanoem::Request::Reset.to_frame(0x20));
    bench.run_until(SimTime::from_millis(1300), None).unwrap();
    let fault = bench
        .controller()
        .fault()
        .expect("stale F/T data faults the supervisor");
    assert_eq!(fault.cause, hilbench::FaultCause::FtStale);
    assert!(bench.controller().last().command.linear_mps.norm() == 0.0);
    let report = bench.finish("fault");
    assert!(report.final_joint_speed_radps < 1e-3);
    assert!(!report.summary.passed, "a fault fails no_faults");
}

/// The recording's metadata record `name` (`"hilbench"`: scenario, seed, overrides;
/// [`hilbench::record::TRAILER_METADATA`]: the end-of-run timing report).
fn metadata_record(
    path: &std::path::Path,
    name: &str,
) -> std::collections::BTreeMap<String, String> {
    let bytes = std::fs::read(path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    let index = summary
        .metadata_indexes
        .iter()
        .find(|m| m.name == name)
        .unwrap_or_else(|| panic!("no metadata record {name}"));
    mcap::read::metadata(&bytes, index).unwrap().metadata
}

fn run_metadata(path: &std::path::Path) -> std::collections::BTreeMap<String, String> {
    metadata_record(path, "hilbench")
}

#[test]
fn an_overrun_override_is_what_the_executor_runs_with_and_is_recorded() {
    let loaded = Scenario::resolve("bottle").unwrap();
    let path = tmp("overrun-default.mcap");
    let opts = RunOptions {
        out: Some(path.clone()),
        duration_s: Some(0.2),
        ..RunOptions::default()
    };
    let report = run(&loaded, &opts).unwrap();
    assert_eq!(report.overrun_policy, loaded.scenario.executor.overrun);
    assert!(!run_metadata(&path).contains_key("overrun_override"));

    let path = tmp("overrun-override.mcap");
    let opts = RunOptions {
        out: Some(path.clone()),
        duration_s: Some(0.2),
        overrun: Some(hilbench::OverrunPolicy::LogOnly),
        ..RunOptions::default()
    };
    let report = run(&loaded, &opts).unwrap();
    assert_eq!(report.overrun_policy, hilbench::OverrunPolicy::LogOnly);
    assert_eq!(
        run_metadata(&path)
            .get("overrun_override")
            .map(String::as_str),
        Some("log_only")
    );
}

/// The `/events` messages of a recording: (log time ns, kind, detail).
fn events(path: &std::path::Path) -> Vec<(u64, String, String)> {
    let bytes = std::fs::read(path).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == "/events")
        .map(|m| {
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            (
                m.log_time,
                v["kind"].as_str().unwrap().to_string(),
                v["detail"].as_str().unwrap().to_string(),
            )
        })
        .collect()
}

#[test]
fn the_recording_marks_the_end_of_the_run_and_what_ended_it() {
    let loaded = Scenario::resolve("bottle").unwrap();
    let path = tmp("run-end.mcap");
    let opts = RunOptions {
        out: Some(path.clone()),
        duration_s: Some(0.5),
        ..RunOptions::default()
    };
    run(&loaded, &opts).unwrap();
    let ends: Vec<_> = events(&path)
        .into_iter()
        .filter(|(_, kind, _)| kind == "run_end")
        .collect();
    assert_eq!(ends.len(), 1, "{ends:?}");
    let (t, _, detail) = &ends[0];
    assert_eq!(detail, "end of scenario");
    // At the end of the 0.5 s, before the 0.3 s stop window.
    assert_eq!(*t, 500_000_000);

    // Stopped by the flag (as Ctrl-C does): the event says so.
    let stop = AtomicBool::new(true);
    let path = tmp("run-end-stopped.mcap");
    let opts = RunOptions {
        out: Some(path.clone()),
        duration_s: Some(0.5),
        stop: Some(&stop),
        ..RunOptions::default()
    };
    run(&loaded, &opts).unwrap();
    let ends: Vec<_> = events(&path)
        .into_iter()
        .filter(|(_, kind, _)| kind == "run_end")
        .map(|(_, _, d)| d)
        .collect();
    assert_eq!(ends, ["stop requested (signal)"]);
}

#[test]
fn an_interrupted_run_is_not_a_pass_even_when_its_criteria_hold() {
    // `hilbench run bottle --duration 3600`, Ctrl-C once the bottle is aligned: every
    // criterion holds on what was recorded, and the run is still not a pass.
    let loaded = Scenario::resolve("bottle").unwrap();
    let opts = RunOptions {
        duration_s: Some(3600.0),
        ..RunOptions::default()
    };
    let mut bench = Bench::simulated(&loaded, &opts).unwrap();
    bench.run_until(SimTime::from_millis(10_000), None).unwrap();
    let report = bench.finish(hilbench::session::bench::ENDED_BY_SIGNAL);
    let s = &report.summary;
    assert!(s.criteria.iter().all(|c| c.pass), "{:?}", s.criteria);
    assert!(!s.passed);
    assert_eq!(
        s.verdict,
        hilbench::session::summary::RunVerdict::Interrupted
    );
    assert_eq!(s.verdict.to_string(), "INTERRUPTED");
    // The same run to its end would pass.
    let mut whole = Bench::simulated(&loaded, &RunOptions::default()).unwrap();
    whole.run_until(whole.end(), None).unwrap();
    let r = whole.finish("end of scenario");
    assert_eq!(
        r.summary.verdict,
        hilbench::session::summary::RunVerdict::Pass
    );
}

#[test]
fn a_start_up_tare_over_no_samples_is_refused_at_load() {
    for ft300 in [false, true] {
        let table = if ft300 {
            "controller.ft300"
        } else {
            "controller.ft"
        };
        let e = Scenario::builder()
            .edit(|s| {
                if ft300 {
                    s.controller.sensor = hilbench::control::controller::FtSensorKind::Ft300;
                    s.controller.ft300.tare_samples = 0;
                } else {
                    s.controller.ft.tare_samples = 0;
                }
            })
            .build()
            .expect_err("an empty tare");
        assert!(
            e.to_string().contains(&format!("{table}.tare_samples")),
            "{e}"
        );
        // In a file, the error names its line and column.
        let text = format!(
            "[{table}]\ntare_samples = 0\n{}",
            if ft300 {
                "[controller]\nsensor = \"ft300\"\n"
            } else {
                ""
            }
        );
        let e = Scenario::from_toml_str(&text, "t.toml").expect_err("an empty tare");
        assert!(e.to_string().starts_with("t.toml:2:"), "{e}");
    }
}

#[test]
fn a_controller_that_skips_the_tare_runs_without_a_stale_fault() {
    // With `tare_at_start = false` the client runs before its first sample; the supervisor
    // used to be armed then and call the sensor stale at 0.010 s.
    let loaded = Scenario::builder()
        .edit(|s| s.controller.ft.tare_at_start = false)
        .build()
        .unwrap();
    let r = run(&loaded, &RunOptions::default()).unwrap();
    assert!(r.fault.is_none(), "{:?}", r.fault);
    assert!(r.summary.time_to_contact_s.is_some());
}
