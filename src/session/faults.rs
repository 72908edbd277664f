//! Injected faults, judged: what each `[[faults]]` entry of a run did, what the controller
//! did about it, and whether that is what the entry expected.
//!
//! A fault entry may say what it must lead to ([`Expect`]):
//!
//! - `ride_through`: the run passes every acceptance criterion as it would without the
//!   fault, and no supervisor fault latches. Frames the fault corrupted so that a receiver
//!   must refuse them (a flipped bit, a bad CRC, a repeated counter, a duplicate) are the
//!   receiver doing its job: `max_frames_rejected` counts only the rejections beyond them.
//! - `safe_stop`: the run is judged on how it stopped instead of on the grasp:
//!   - `fault_latched`: the supervisor latched a fault (the one `expect_fault` names, when it
//!     names one);
//!   - `detected_within_s`: it latched within two command periods (plus a tick) of the
//!     moment the fault became observable ([`observable_after_s`]: a silence is observable
//!     once the staleness timeout has run, an arm fault bit at the next status report, a
//!     sensor value at the next sample);
//!   - `zero_twist_within_s`: a zero twist went out within two command periods of the latch;
//!   - `stopped_within_s`: every joint was slower than [`STOPPED_BELOW_RADPS`] within the
//!     arm's lag of the latch: two command periods for the zero twist to go out, one DSP
//!     period for the arm to take it, and `tau ln(w0 / limit)` for a first-order lag
//!     with time constant `tau` to fall from the joint speed `w0` at the latch (a
//!     calculation from the arm model, not a measurement);
//!   - the recording criteria stay (`max_dropped_records`, `no_errors`): a stop must lose
//!     no data.
//!
//! Every fault that started gets its figures reported whatever it expected: detection
//! latency (latch - start), zero-twist latency and stop latency (from the latch), and the
//! peak joint speed after the latch.

use firmware_sim::fault::{Expect, FaultKind, FaultSpec, Outcome};
use serde::Serialize;

use crate::control::supervisor::{Fault, FaultCause};
use crate::session::judge::CriterionResult;
use crate::session::scenario::Scenario;
use crate::session::summary::Summary;

/// A joint slower than this (rad/s, 0.06 deg/s) counts as stopped.
pub const STOPPED_BELOW_RADPS: f64 = 1e-3;

/// What the run did after the supervisor latched: watched every controller tick.
#[derive(Debug, Clone, Default)]
pub struct FaultWatch {
    latched: Option<Fault>,
    /// When the bench first saw the latch (s, the bench's clock: a controller whose clock
    /// jumped stamps its fault with its own time).
    latched_s: Option<f64>,
    zero_sent_s: Option<f64>,
    speed_at_latch_radps: f64,
    stopped_s: Option<f64>,
    peak_after_radps: f64,
}

impl FaultWatch {
    /// One controller tick at `t_s`: the supervisor's fault, whether a command went out and
    /// whether it was zero, and the largest joint speed of the plant.
    pub fn observe(
        &mut self,
        t_s: f64,
        fault: Option<Fault>,
        command_sent: bool,
        command_zero: bool,
        joint_speed_radps: f64,
    ) {
        if self.latched.is_none() {
            let Some(f) = fault else { return };
            self.latched = Some(f);
            self.latched_s = Some(t_s);
            self.speed_at_latch_radps = joint_speed_radps;
        }
        if self.zero_sent_s.is_none() && command_sent && command_zero {
            self.zero_sent_s = Some(t_s);
        }
        self.peak_after_radps = self.peak_after_radps.max(joint_speed_radps);
        if self.stopped_s.is_none() && joint_speed_radps < STOPPED_BELOW_RADPS {
            self.stopped_s = Some(t_s);
        }
    }

    /// The latched fault, if any.
    pub fn latched(&self) -> Option<Fault> {
        self.latched
    }
}

/// What one injected fault did, and what came of it.
#[derive(Debug, Clone, Serialize)]
pub struct FaultReport {
    /// Position in `[[faults]]`, from 1.
    pub index: usize,
    /// The label (`name`, or `kind#index`).
    pub label: String,
    /// The kind.
    pub kind: &'static str,
    /// The trigger in words (`at 2 s`, `contact + 0.5 s`).
    pub trigger: String,
    /// What it must lead to (`ride_through`, `safe_stop`), if it says.
    pub expect: Option<&'static str>,
    /// The fault a safe stop must latch, if named.
    pub expect_fault: Option<String>,
    /// When it began (s); `None`: its trigger never came.
    pub started_s: Option<f64>,
    /// When it ended (s); `None`: still on at the end.
    pub ended_s: Option<f64>,
    /// Frames or bytes it hit.
    pub affected: u64,
    /// What happened: `ride_through`, `safe_stop`, or `not_triggered`.
    pub observed: &'static str,
    /// The supervisor fault that latched (its key), if any.
    pub latched: Option<&'static str>,
    /// Latch time minus the fault's start (s).
    pub detection_latency_s: Option<f64>,
    /// The bound on the detection latency (s) for a safe stop.
    pub detection_bound_s: Option<f64>,
    /// First zero twist sent minus the latch time (s).
    pub zero_twist_latency_s: Option<f64>,
    /// The bound on the zero-twist latency (s) for a safe stop: two command periods and a
    /// tick.
    pub zero_twist_bound_s: Option<f64>,
    /// First moment every joint was below [`STOPPED_BELOW_RADPS`], minus the latch time (s).
    pub stop_latency_s: Option<f64>,
    /// The bound on the stop latency (s) for a safe stop.
    pub stop_bound_s: Option<f64>,
    /// Largest joint speed from the latch on (rad/s).
    pub peak_speed_after_detection_radps: Option<f64>,
    /// Whether the expectation was met (`None` without one).
    pub met: Option<bool>,
}

/// How long after its start a fault of `kind` is observable to the controller (s), at the
/// latest: see the module docs. `spec` gives the kind's own length where it matters (a
/// stall is observable when the controller resumes).
pub fn observable_after_s(spec: &FaultSpec, sc: &Scenario) -> f64 {
    // The FT 300's stream counts as lost only after the client's own stream-loss time, so the
    // controller's F/T timeout is the longer of the two there (`Controller::with_ft300`).
    let ft300 = sc.controller.sensor == crate::control::controller::FtSensorKind::Ft300;
    let ft = if ft300 {
        sc.supervisor
            .ft_timeout_s
            .max(f64::from(sc.controller.ft300.stream_loss_ms) / 1e3)
    } else {
        sc.supervisor.ft_timeout_s
    };
    let arm = sc.supervisor.arm_timeout_s;
    let status = 1.0 / sc.arm.status_rate_hz;
    let sample = 1.0 / sc.sensor.sample_rate_hz;
    use FaultKind::*;
    match spec.kind {
        FtNoReply | Ft300StreamStop | Ft300ByteLoss | Ft300Corrupt => ft,
        ArmStatusLost | ArmStatusFrozen => arm,
        BusOff | LinkDisconnect => ft.min(arm),
        ArmJointFault | ArmEstop | ArmJointLimit | ArmFifoOverflow => status,
        FtSaturate | FtBias => sample.max(status),
        FtStuck => (f64::from(sc.supervisor.ft_frozen_samples) + 1.0) * sample,
        HostStall => spec.duration_s.unwrap_or(0.0),
        ClockJump | FtBadCalibration => 0.0,
        _ => ft.max(arm),
    }
}

/// The reports of a run's faults, before judging.
pub fn reports(
    specs: &[FaultSpec],
    outcomes: &[Outcome],
    watch: &FaultWatch,
    sc: &Scenario,
) -> Vec<FaultReport> {
    let period = 1.0 / sc.controller.arm.command_rate_hz;
    let tick = sc.executor.period_us as f64 * 1e-6;
    specs
        .iter()
        .zip(outcomes)
        .map(|(spec, o)| {
            let started_s = o.started_at.map(|t| t.as_secs_f64());
            let latch = watch.latched.filter(|_| started_s.is_some());
            let latch_s = watch.latched_s.filter(|_| latch.is_some());
            let detection_latency_s = latch_s.zip(started_s).map(|(l, s)| l - s);
            let detection_bound_s = observable_after_s(spec, sc) + 2.0 * period + tick;
            let w0 = watch.speed_at_latch_radps;
            let lag = sc.arm.velocity_time_constant_s * (w0 / STOPPED_BELOW_RADPS).max(1.0).ln();
            let stop_bound_s = 2.0 * period + sc.arm.dsp_period_s + lag + tick;
            let observed = match (started_s, latch) {
                (None, _) => "not_triggered",
                (Some(_), None) => "ride_through",
                (Some(_), Some(_)) => "safe_stop",
            };
            FaultReport {
                index: o.index + 1,
                label: spec.label(o.index),
                kind: spec.kind.as_str(),
                trigger: spec.trigger_text(),
                expect: spec.expect.map(Expect::as_str),
                expect_fault: spec.expect_fault.clone(),
                started_s,
                ended_s: o.ended_at.map(|t| t.as_secs_f64()),
                affected: o.affected,
                observed,
                latched: latch.map(|f| f.cause.key()),
                detection_latency_s,
                detection_bound_s: (spec.expect == Some(Expect::SafeStop))
                    .then_some(detection_bound_s),
                zero_twist_latency_s: latch_s.zip(watch.zero_sent_s).map(|(l, z)| z - l),
                zero_twist_bound_s: (spec.expect == Some(Expect::SafeStop))
                    .then_some(2.0 * period + tick),
                stop_latency_s: latch_s.zip(watch.stopped_s).map(|(l, s)| s - l),
                stop_bound_s: (spec.expect == Some(Expect::SafeStop)).then_some(stop_bound_s),
                peak_speed_after_detection_radps: latch.map(|_| watch.peak_after_radps),
                met: None,
            }
        })
        .collect()
}

fn criterion(
    name: &'static str,
    what: &'static str,
    limit: f64,
    value: f64,
    pass: bool,
) -> CriterionResult {
    CriterionResult {
        name,
        limit,
        value,
        pass,
        compare: "<=",
        default: true,
        what,
    }
}

/// Judges the run's faults against what they expected: changes `summary`'s criteria and
/// verdict as the module docs say, and fills each report's `met`. `made_bad` is the number
/// of frames the faults made a receiver refuse ([`firmware_sim::fault::Injector::frames_made_bad`]).
pub fn judge(
    summary: &mut Summary,
    reports: &mut [FaultReport],
    specs: &[FaultSpec],
    made_bad: u64,
) {
    if reports.is_empty() {
        return;
    }
    let safe_stop = specs.iter().any(|s| s.expect == Some(Expect::SafeStop));
    let ride = specs.iter().any(|s| s.expect == Some(Expect::RideThrough));
    let mut criteria = std::mem::take(&mut summary.criteria);
    for c in criteria
        .iter_mut()
        .filter(|c| c.name == "max_frames_rejected")
    {
        c.value = (c.value - made_bad as f64).max(0.0);
        c.pass = c.value <= c.limit;
        c.what = "frames rejected beyond those the faults made bad";
    }
    if safe_stop {
        criteria.retain(|c| matches!(c.name, "max_dropped_records" | "no_errors"));
    } else if ride && !criteria.iter().any(|c| c.name == "no_faults") {
        let n = summary.counts.faults;
        criteria.push(criterion(
            "no_faults",
            "supervisor faults (ride_through)",
            0.0,
            n as f64,
            n == 0,
        ));
    }
    for (r, spec) in reports.iter_mut().zip(specs) {
        let Some(expect) = spec.expect else { continue };
        let nan = f64::NAN;
        r.met = Some(match expect {
            Expect::RideThrough => r.observed != "safe_stop",
            Expect::SafeStop => {
                let cause_ok = match (&spec.expect_fault, r.latched) {
                    (_, None) => false,
                    (None, Some(_)) => true,
                    (Some(want), Some(got)) => want == got,
                };
                let code = r
                    .latched
                    .and_then(FaultCause::from_key)
                    .map_or(nan, |c| f64::from(c.code()));
                let want = spec
                    .expect_fault
                    .as_deref()
                    .and_then(FaultCause::from_key)
                    .map_or(0.0, |c| f64::from(c.code()));
                criteria.push(CriterionResult {
                    name: "fault_latched",
                    limit: want,
                    value: code,
                    pass: cause_ok,
                    compare: "==",
                    default: spec.expect_fault.is_none(),
                    what: "supervisor fault code (0: any)",
                });
                let det = r.detection_latency_s.unwrap_or(nan);
                let det_bound = r.detection_bound_s.unwrap_or(nan);
                let det_ok = det.is_finite() && det <= det_bound + 1e-9;
                criteria.push(criterion(
                    "detected_within_s",
                    "latch - fault start (s)",
                    det_bound,
                    det,
                    det_ok,
                ));
                let zero = r.zero_twist_latency_s.unwrap_or(nan);
                let zero_bound = r.zero_twist_bound_s.unwrap_or(nan);
                let zero_ok = zero.is_finite() && zero <= zero_bound + 1e-9;
                criteria.push(criterion(
                    "zero_twist_within_s",
                    "first zero twist - latch (s)",
                    zero_bound,
                    zero,
                    zero_ok,
                ));
                let stop = r.stop_latency_s.unwrap_or(nan);
                let stop_bound = r.stop_bound_s.unwrap_or(nan);
                let stop_ok = stop.is_finite() && stop <= stop_bound + 1e-9;
                criteria.push(criterion(
                    "stopped_within_s",
                    "all joints stopped - latch (s)",
                    stop_bound,
                    stop,
                    stop_ok,
                ));
                cause_ok && det_ok && zero_ok && stop_ok
            }
        });
    }
    summary.criteria = criteria;
    summary.rejudge();
}

/// One cell of the built-in fault matrix: a fault, its trigger and what it must lead to.
#[derive(Debug, Clone, Serialize)]
pub struct MatrixCell {
    /// A short unique name (`ft_no_reply_100ms`).
    pub name: &'static str,
    /// What the cell shows, in a few words.
    pub what: &'static str,
    /// The cell runs with the FT 300 on its serial line instead of the NETCANOEM.
    pub ft300: bool,
    /// The fault.
    pub spec: FaultSpec,
}

/// The built-in fault matrix, for a scenario whose F/T sensor answers on `ft_base` (the
/// NETCANOEM's base id) and whose supervisor and arm are as in `sc`: every fault kind at a
/// size and timing that matters, and for the kinds with a timeout on either side of it
/// (`ride_through` below, `safe_stop` above). The sizes come from `sc`: a silence of half the
/// F/T timeout rides through, one of five timeouts stops.
pub fn matrix(sc: &Scenario) -> Vec<MatrixCell> {
    use FaultKind::*;
    use firmware_sim::fault::{Axis, Direction, Trigger};
    let ft = sc.supervisor.ft_timeout_s;
    let arm = sc.supervisor.arm_timeout_s;
    let base = u16::from(sc.controller.ft.base_id) << 4;
    let ft_replies = vec![base, base | 1];
    let status: Vec<u16> = (0x180..=0x186).collect();
    let commands = vec![0x100, 0x101];
    let short = (ft.min(arm) * 0.5 * 1000.0).round() / 1000.0;
    let long = (ft.max(arm) * 5.0 * 1000.0).round() / 1000.0;
    let cell =
        |name: &'static str, what: &'static str, kind: FaultKind, f: &dyn Fn(&mut FaultSpec)| {
            let mut spec = FaultSpec::new(kind);
            spec.name = Some(name.to_string());
            // After contact, while the tool aligns: the hardest moment to lose a sensor or arm.
            spec.on = Some(Trigger::Contact);
            spec.at_s = Some(0.5);
            f(&mut spec);
            MatrixCell {
                name,
                what,
                ft300: matches!(spec.kind, Ft300ByteLoss | Ft300Corrupt | Ft300StreamStop),
                spec,
            }
        };
    let ride = |s: &mut FaultSpec| s.expect = Some(Expect::RideThrough);
    let stop = |s: &mut FaultSpec, cause: &str| {
        s.expect = Some(Expect::SafeStop);
        s.expect_fault = Some(cause.to_string());
    };
    vec![
        cell(
            "drop_ft_replies_5pct",
            "5 % of the F/T replies lost",
            Drop,
            &|s| {
                s.ids = Some(ft_replies.clone());
                s.direction = Some(Direction::ToController);
                s.probability = Some(0.05);
                ride(s);
            },
        ),
        cell(
            "drop_ft_replies_burst",
            "every F/T reply lost for five timeouts",
            Drop,
            &|s| {
                s.ids = Some(ft_replies.clone());
                s.direction = Some(Direction::ToController);
                s.duration_s = Some(long);
                stop(s, "ft_stale");
            },
        ),
        cell(
            "drop_commands_10pct",
            "10 % of the twist halves lost",
            Drop,
            &|s| {
                s.ids = Some(commands.clone());
                s.direction = Some(Direction::ToDevice);
                s.probability = Some(0.1);
                ride(s);
            },
        ),
        cell(
            "delay_status_3_ticks",
            "arm status 3 ticks late",
            Delay,
            &|s| {
                s.ids = Some(status.clone());
                s.delay_ticks = Some(3);
                ride(s);
            },
        ),
        cell(
            "delay_ft_replies_long",
            "F/T replies five timeouts late",
            Delay,
            &|s| {
                s.ids = Some(ft_replies.clone());
                s.delay_ticks = Some((long * 1e6 / sc.executor.period_us as f64).round() as u32);
                s.duration_s = Some(1.0);
                stop(s, "ft_stale");
            },
        ),
        cell(
            "duplicate_5pct",
            "5 % of all frames twice",
            Duplicate,
            &|s| {
                s.probability = Some(0.05);
                ride(s);
            },
        ),
        cell(
            "reorder_commands_10pct",
            "10 % of the twist halves swapped",
            Reorder,
            &|s| {
                s.ids = Some(commands.clone());
                s.probability = Some(0.1);
                ride(s);
            },
        ),
        cell(
            "corrupt_status_2pct",
            "a bit flipped in 2 % of the arm status",
            CorruptBits,
            &|s| {
                s.ids = Some(status.clone());
                s.probability = Some(0.02);
                ride(s);
            },
        ),
        cell(
            "corrupt_commands_2pct",
            "3 bits flipped in 2 % of the twist halves",
            CorruptBits,
            &|s| {
                s.ids = Some(commands.clone());
                s.bits = Some(3);
                s.probability = Some(0.02);
                ride(s);
            },
        ),
        cell(
            "wrong_dlc_status_1pct",
            "1 % of the arm status cut to 4 bytes",
            WrongDlc,
            &|s| {
                s.ids = Some(status.clone());
                s.probability = Some(0.01);
                ride(s);
            },
        ),
        cell(
            "wrong_dlc_ft_replies_5pct",
            "5 % of the F/T replies cut to 4 bytes",
            WrongDlc,
            &|s| {
                s.ids = Some(ft_replies.clone());
                s.direction = Some(Direction::ToController);
                s.probability = Some(0.05);
                ride(s);
            },
        ),
        cell(
            "bad_crc_status_1pct",
            "1 % of the arm status with a bad CRC",
            BadCrc,
            &|s| {
                s.ids = Some(status.clone());
                s.probability = Some(0.01);
                ride(s);
            },
        ),
        cell(
            "bad_crc_commands_bursts",
            "5 % of the twist halves bad, in bursts of 3",
            BadCrc,
            &|s| {
                s.ids = Some(commands.clone());
                s.probability = Some(0.05);
                s.burst = Some(3);
                ride(s);
            },
        ),
        cell(
            "repeat_counter_commands_5pct",
            "5 % of the twist halves repeat their counter",
            RepeatCounter,
            &|s| {
                s.ids = Some(commands.clone());
                s.probability = Some(0.05);
                ride(s);
            },
        ),
        cell(
            "babble_low_priority",
            "a node floods id 0x7FF at the bus's capacity",
            Babble,
            &|s| {
                s.babble_id = Some(0x7FF);
                s.rate_hz = Some(9000.0);
                s.duration_s = Some(1.0);
                ride(s);
            },
        ),
        cell(
            "babble_high_priority",
            "a node floods id 0x000 at the bus's capacity",
            Babble,
            &|s| {
                s.babble_id = Some(0);
                s.rate_hz = Some(9000.0);
                s.duration_s = Some(1.0);
                stop(s, "ft_stale");
            },
        ),
        cell(
            "bus_off_short",
            "the device bus-off for half a timeout",
            BusOff,
            &|s| {
                s.duration_s = Some(short);
                ride(s);
            },
        ),
        cell(
            "bus_off_long",
            "the device bus-off for five timeouts",
            BusOff,
            &|s| {
                s.duration_s = Some(long);
                stop(s, "ft_stale");
            },
        ),
        cell(
            "error_passive_1s",
            "the device error passive for 1 s",
            ErrorPassive,
            &|s| {
                s.duration_s = Some(1.0);
                ride(s);
            },
        ),
        cell(
            "error_frames_10pct",
            "error frames destroy 10 % of the frames",
            ErrorFrames,
            &|s| {
                s.probability = Some(0.1);
                ride(s);
            },
        ),
        cell("ft_stuck", "the F/T output freezes", FtStuck, &|s| {
            stop(s, "ft_frozen");
        }),
        cell("ft_bias_small", "a 0.2 N step on F_x", FtBias, &|s| {
            s.on = Some(Trigger::Aligned);
            s.value = Some([0.2, 0.0, 0.0, 0.0, 0.0, 0.0]);
            ride(s);
        }),
        cell(
            "ft_bias_overload",
            "a step past the force limit on F_z",
            FtBias,
            &|s| {
                s.value = Some([
                    0.0,
                    0.0,
                    -(sc.supervisor.force_limit_n + 10.0),
                    0.0,
                    0.0,
                    0.0,
                ]);
                stop(s, "ft_force_overload");
            },
        ),
        cell("ft_drift_slow", "F_x drifts by 0.01 N/s", FtDrift, &|s| {
            s.on = Some(Trigger::Aligned);
            s.value = Some([0.01, 0.0, 0.0, 0.0, 0.0, 0.0]);
            ride(s);
        }),
        cell(
            "ft_saturate_fz",
            "F_z reads its saturation limit",
            FtSaturate,
            &|s| {
                s.axes = Some(vec![Axis::Fz]);
                stop(s, "ft_status_error");
            },
        ),
        cell(
            "ft_no_reply_short",
            "the F/T silent for half its timeout",
            FtNoReply,
            &|s| {
                s.duration_s = Some((ft * 0.5 * 1000.0).round() / 1000.0);
                ride(s);
            },
        ),
        cell(
            "ft_no_reply_long",
            "the F/T silent for five timeouts",
            FtNoReply,
            &|s| {
                s.duration_s = Some(long);
                stop(s, "ft_stale");
            },
        ),
        cell(
            "ft_bad_calibration",
            "garbage calibration replies at start-up",
            FtBadCalibration,
            &|s| {
                // The client refuses a calibration that fails its checks; the arm never moves.
                s.on = None;
                s.at_s = None;
                s.duration_s = Some(1.0);
                stop(s, "ft_startup_failed");
            },
        ),
        cell(
            "ft300_byte_loss_1pct",
            "1 % of the FT 300 stream bytes lost",
            Ft300ByteLoss,
            &|s| {
                s.probability = Some(0.01);
                ride(s);
            },
        ),
        cell(
            "ft300_corrupt_1pct",
            "a bit flipped in 1 % of the FT 300 bytes",
            Ft300Corrupt,
            &|s| {
                s.probability = Some(0.01);
                ride(s);
            },
        ),
        cell(
            "ft300_stream_stop",
            "the FT 300 leaves stream mode",
            Ft300StreamStop,
            &|s| {
                stop(s, "ft_stale");
            },
        ),
        cell(
            "arm_joint_fault",
            "joint 3's drive faults",
            ArmJointFault,
            &|s| {
                s.joint = Some(3);
                stop(s, "arm_fault");
            },
        ),
        cell(
            "arm_estop",
            "the emergency stop is pressed",
            ArmEstop,
            &|s| {
                stop(s, "arm_fault");
            },
        ),
        cell(
            "arm_status_lost_short",
            "no arm status for half a timeout",
            ArmStatusLost,
            &|s| {
                s.duration_s = Some((arm * 0.5 * 1000.0).round() / 1000.0);
                ride(s);
            },
        ),
        cell(
            "arm_status_lost_long",
            "no arm status for five timeouts",
            ArmStatusLost,
            &|s| {
                s.duration_s = Some(long);
                stop(s, "arm_lost");
            },
        ),
        cell(
            "arm_status_frozen",
            "the arm repeats its last report",
            ArmStatusFrozen,
            &|s| {
                s.duration_s = Some(long);
                stop(s, "arm_lost");
            },
        ),
        cell(
            "arm_fifo_overflow_short",
            "the arm drops twists for 30 ms",
            ArmFifoOverflow,
            &|s| {
                s.duration_s = Some(0.03);
                ride(s);
            },
        ),
        cell(
            "arm_slow_response",
            "the arm's velocity lag twice as slow",
            ArmSlowResponse,
            &|s| {
                s.factor = Some(2.0);
                ride(s);
            },
        ),
        cell(
            "arm_joint_limit",
            "joint 5 on its stop",
            ArmJointLimit,
            &|s| {
                s.joint = Some(5);
                stop(s, "arm_joint_limit");
            },
        ),
        cell(
            "link_disconnect_short",
            "the link down for half a timeout",
            LinkDisconnect,
            &|s| {
                s.duration_s = Some(short);
                ride(s);
            },
        ),
        cell(
            "link_disconnect_long",
            "the link down for five timeouts",
            LinkDisconnect,
            &|s| {
                s.duration_s = Some(long);
                stop(s, "ft_stale");
            },
        ),
        cell(
            "host_stall_short",
            "the controller stalls for half a timeout",
            HostStall,
            &|s| {
                s.duration_s = Some(short);
                ride(s);
            },
        ),
        cell(
            "host_stall_long",
            "the controller stalls for five timeouts",
            HostStall,
            &|s| {
                s.duration_s = Some(long);
                stop(s, "ft_stale");
            },
        ),
        cell(
            "clock_jump_small",
            "the controller's clock jumps half a timeout",
            ClockJump,
            &|s| {
                s.jump_s = Some(short);
                ride(s);
            },
        ),
        cell(
            "clock_jump_large",
            "the controller's clock jumps five timeouts",
            ClockJump,
            &|s| {
                s.jump_s = Some(long);
                stop(s, "ft_stale");
            },
        ),
    ]
}

/// The scenario of one matrix cell: `base` with its `[[faults]]` replaced by the cell's fault
/// (and the FT 300 as the sensor when the cell needs it), as TOML text that `hilbench run`
/// reproduces the cell from.
pub fn cell_scenario(
    base: &crate::session::scenario::LoadedScenario,
    cell: &MatrixCell,
) -> Result<crate::session::scenario::LoadedScenario, String> {
    let mut doc: toml::Table = toml::from_str(&base.text).map_err(|e| e.to_string())?;
    let spec = toml::Value::try_from(&cell.spec).map_err(|e| e.to_string())?;
    doc.insert("faults".into(), toml::Value::Array(vec![spec]));
    if cell.ft300 {
        let controller = doc
            .entry("controller")
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        if let Some(t) = controller.as_table_mut() {
            t.insert("sensor".into(), toml::Value::String("ft300".into()));
        }
    }
    let text = format!(
        "# {}: {} (cell of `hilbench faults` on {})\n{}",
        cell.name,
        cell.what,
        base.origin,
        toml::to_string(&doc).map_err(|e| e.to_string())?
    );
    crate::session::scenario::Scenario::from_toml_str(
        &text,
        &format!("{}#{}", base.origin, cell.name),
    )
    .map_err(|e| e.to_string())
}
