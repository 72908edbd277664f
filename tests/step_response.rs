//! The arm's velocity step response, identified through the whole bench: the built-in `step`
//! scenario commands a step on each tool axis (open loop, free space), the executed twist is
//! computed from the arm's own status reports, and a first-order-plus-dead-time fit must find
//! the arm model's lag on every axis.

use hilbench::RunOptions;
use hilbench::control::open_loop::Axis;

/// The arm model's time constant in the `step` scenario (`[arm] velocity_time_constant_s`).
const TAU_S: f64 = 0.05;

/// The dead time the bench's command path gives (s): a twist pair sent on the 10 ms grid at
/// tick k reaches the arm at tick k + 1 (the device task runs before the controller in a
/// tick) and waits in the FIFO for the next DSP cycle, 9 ms later; the status report that
/// shows the motion is read in the tick it is sent.
const DEAD_TIME_S: f64 = 0.010;

#[test]
fn run_step_fits_the_arms_lag_and_dead_time_on_every_axis() {
    let loaded = hilbench::Scenario::resolve("step").unwrap();
    let report = hilbench::run(&loaded, &RunOptions::default()).unwrap();
    assert!(
        report.summary.passed,
        "{:?} {:?}",
        report.summary.criteria, report.errors
    );
    let fits = report
        .step_response
        .expect("an open-loop run reports its steps");
    let axes: Vec<Axis> = fits.iter().map(|f| f.step.axis).collect();
    assert_eq!(axes, Axis::ALL.to_vec(), "one step per axis, in order");
    for f in &fits {
        let m = f.fit.model;
        // Tolerances. The executed twist is not an ideal first-order response: the reports
        // carry joint velocities at 0.01 deg/s and angles at 0.01 deg, and J(q) changes along
        // the motion (12 mm, 7 deg) while each joint target is held for a 10 ms DSP cycle.
        // Together they move the fit by at most 0.4 ms in tau and 0.6 % in gain (measured,
        // seed 1). 5 % of tau (2.5 ms) leaves room for that and still fails a 45 or 55 ms lag;
        // the dead time must be the command path's 10 ms to within one bench tick (1 ms),
        // which a lost or an extra DSP cycle of delay would break.
        assert!(
            (m.time_constant_s - TAU_S).abs() < 0.05 * TAU_S,
            "{}: tau {:.2} ms",
            f.step.axis,
            m.time_constant_s * 1e3
        );
        assert!(
            (m.dead_time_s - DEAD_TIME_S).abs() < 1e-3,
            "{}: dead time {:.2} ms",
            f.step.axis,
            m.dead_time_s * 1e3
        );
        assert!(
            (m.gain - 1.0).abs() < 0.02,
            "{}: gain {}",
            f.step.axis,
            m.gain
        );
        assert!(
            f.fit.rms_residual < 0.01 * f.step.value.abs(),
            "{}: residual {} of a {} step",
            f.step.axis,
            f.fit.rms_residual,
            f.step.value
        );
    }
}

#[test]
fn a_step_recording_is_byte_identical_and_holds_the_executed_twist_at_the_report_rate() {
    let dir = std::env::temp_dir().join(format!("hilbench-step-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let loaded = hilbench::Scenario::resolve("step").unwrap();
    let record = |name: &str| {
        let path = dir.join(name);
        let opts = RunOptions {
            out: Some(path.clone()),
            duration_s: Some(2.0),
            ..RunOptions::default()
        };
        hilbench::run(&loaded, &opts).unwrap();
        std::fs::read(path).unwrap()
    };
    let (a, b) = (record("a.mcap"), record("b.mcap"));
    std::fs::remove_dir_all(&dir).unwrap();
    assert!(a == b, "the same scenario and seed give the same bytes");
    let mut executed = Vec::new();
    for m in mcap::MessageStream::new(&a).unwrap() {
        let m = m.unwrap();
        if m.channel.topic == "/arm/tool_twist" {
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            assert_eq!(v["frame_id"], "tool");
            executed.push((m.log_time, v["linear"]["x"].as_f64().unwrap()));
        }
    }
    // 2 s and the 0.3 s stop window of 100 Hz reports.
    assert!((225..=232).contains(&executed.len()), "{}", executed.len());
    // The vx step (0.5-1.1 s) at 20 mm/s has settled by 1 s.
    let at_1s = executed
        .iter()
        .find(|(t, _)| *t == 1_000_000_000)
        .expect("a report at 1 s");
    assert!((at_1s.1 - 0.02).abs() < 2e-4, "{at_1s:?}");
}
