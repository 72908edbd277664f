//! The end-of-run summary of `run` and `control`, and the link line `emulate` shares.

use std::time::Instant;

use anyhow::Context;
use hilbench::RunReport;
use hilbench::session::summary::RunVerdict;

use crate::output::{escape_controls, outln};

/// Prints the summary (and the JSON object with `--json`) and returns the exit status of the
/// verdict: 0 PASS, 1 FAIL, 3 INTERRUPTED. `origin` names the scenario in the header. The
/// summary's "ended by" names the stop signal that came, if one did.
pub fn report_and_verdict(
    origin: &str,
    report: &mut RunReport,
    wall: Instant,
    json: bool,
) -> anyhow::Result<u8> {
    report.ended_by = crate::signals::ended_by(report.ended_by);
    let text = summary(origin, report, wall.elapsed().as_secs_f64());
    crate::output::human(json, format_args!("{text}"));
    if json {
        outln!(
            "{}",
            serde_json::to_string(report).context("serialising the summary")?
        );
    }
    Ok(exit_status(report))
}

/// The exit status of a run's verdict: 0 PASS, 1 FAIL, 4 FAIL with a supervisor fault
/// latched, 3 INTERRUPTED.
pub fn exit_status(report: &RunReport) -> u8 {
    match report.summary.verdict {
        RunVerdict::Pass => 0,
        RunVerdict::Fail if report.fault.is_some() => 4,
        RunVerdict::Fail => 1,
        RunVerdict::Interrupted => 3,
    }
}

/// The human summary, one line per figure, ending with the verdict.
fn summary(origin: &str, r: &RunReport, wall_s: f64) -> String {
    let mut out = header(origin, r, wall_s);
    out.push_str(&figures(r));
    out.push_str(&step_response(r));
    out.push_str(&counts(r));
    out.push_str(&recording_and_setup(r));
    out.push_str(&faults(r));
    out.push_str(&invariants(r));
    out.push_str(&criteria(r));
    out
}

/// The safety invariants' findings, when the run checked them (`run --invariants`).
fn invariants(r: &RunReport) -> String {
    let Some(inv) = &r.invariants else {
        return String::new();
    };
    let mut out = format!(
        "  safety invariants: {} ticks and {} twist halves checked{}: {}\n",
        inv.ticks_checked,
        inv.twists_checked,
        if inv.recording_checked {
            ", and the recording"
        } else {
            ""
        },
        if inv.held() {
            "all held".to_string()
        } else {
            format!("{} broken", inv.total)
        }
    );
    for v in &inv.violations {
        out.push_str(&format!(
            "    BROKEN {} at {:.4} s: {}\n",
            v.invariant, v.at_s, v.detail
        ));
    }
    out
}

/// One line per injected fault: when, what it hit, what it expected, what happened, and the
/// latencies.
fn faults(r: &RunReport) -> String {
    if r.faults.is_empty() {
        return String::new();
    }
    let mut out = String::from("  faults injected:\n");
    let s = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.3} s"));
    for f in &r.faults {
        let expected = match (f.expect, &f.expect_fault) {
            (None, _) => "-".to_string(),
            (Some(e), None) => e.to_string(),
            (Some(e), Some(c)) => format!("{e} ({c})"),
        };
        let observed = match f.latched {
            Some(c) => format!("{} ({c})", f.observed),
            None => f.observed.to_string(),
        };
        out.push_str(&format!(
            "    {} {} [{}], started {}, ended {}, hit {}: expected {expected}, observed {observed}; \
             detection {}, zero twist {}, stop {}, peak joint speed after {}{}\n",
            match f.met {
                Some(true) => "MET ",
                Some(false) => "MISS",
                None => "    ",
            },
            escape_controls(&f.label),
            f.trigger,
            s(f.started_s),
            s(f.ended_s),
            f.affected,
            s(f.detection_latency_s),
            s(f.zero_twist_latency_s),
            s(f.stop_latency_s),
            f.peak_speed_after_detection_radps
                .map_or("-".to_string(), |v| format!("{v:.4} rad/s")),
            match f.detection_bound_s.zip(f.stop_bound_s) {
                Some((d, st)) => format!(" (bounds {d:.3} s, {st:.3} s)"),
                None => String::new(),
            },
        ));
    }
    out
}

fn header(origin: &str, r: &RunReport, wall_s: f64) -> String {
    let sim = r.summary.duration_s;
    format!(
        "hilbench run {} ({}), seed {}: {sim:.2} s {} in {wall_s:.2} s wall ({:.0}x real time), ended by {}\n",
        r.scenario,
        escape_controls(origin),
        r.seed,
        if r.timing.simulated_clock {
            "simulated"
        } else {
            "on the real-time clock"
        },
        sim / wall_s.max(1e-9),
        r.ended_by,
    )
}

/// What the run achieved: contact, alignment, the final wrench, the gated motion.
fn figures(r: &RunReport) -> String {
    let s = &r.summary;
    let f =
        |v: Option<f64>, unit: &str| v.map_or("never".to_string(), |v| format!("{v:.3} {unit}"));
    let mut out = String::new();
    out.push_str(&format!(
        "  time to contact          {}\n",
        f(s.time_to_contact_s, "s")
    ));
    out.push_str(&format!(
        "  time to alignment        {}\n",
        f(s.time_to_alignment_s, "s")
    ));
    let free_space = s.criteria.iter().any(|c| c.name == "expect_contact");
    if free_space {
        // A free-space run: alignment and pressing figures mean nothing.
        out.push_str("  free space               no contact expected\n");
    } else if let Some(m) = s.final_misalignment_deg {
        out.push_str(&format!("  final misalignment       {m:.3} deg\n"));
    }
    if free_space {
        // Nothing pressed: no final wrench figures.
    } else if s.final_fz_n.is_nan() {
        // No fresh F/T sample in the final window: figures from held data are not shown.
        out.push_str("  final |tau|, F_z         unavailable (no fresh F/T data at the end)\n");
    } else {
        out.push_str(&format!(
            "  final |tau_x|, |tau_y|   {:.4}, {:.4} N m\n",
            s.final_abs_tau_x_nm, s.final_abs_tau_y_nm
        ));
        out.push_str(&format!(
            "  final F_z error          {:.1} % (F_z {:.2} N)\n",
            s.final_fz_error * 100.0,
            s.final_fz_n
        ));
    }
    out.push_str(&format!(
        "  max |v_y| while gated    {:.3} mm/s; y travel while gated {:.2} mm, over the run {:.2} mm\n",
        s.max_vy_while_gated_mps * 1e3,
        s.y_travel_while_gated_m * 1e3,
        s.y_travel_total_m * 1e3
    ));
    out
}

/// The fitted step response of an open-loop run, one line per step (nothing for other runs).
fn step_response(r: &RunReport) -> String {
    let Some(fits) = &r.step_response else {
        return String::new();
    };
    if fits.is_empty() {
        return "  step response            no step found in the command\n".to_string();
    }
    let mut out = String::from(
        "  step response            first-order plus dead time, executed vs commanded twist:\n",
    );
    for f in fits {
        let (s, m) = (&f.step, &f.fit.model);
        let (v, unit) = if s.axis.is_linear() {
            (s.value * 1e3, "mm/s ")
        } else {
            (s.value, "rad/s")
        };
        out.push_str(&format!(
            "    {} {v:+7.3} {unit} at {:6.3} s: dead time {:5.2} ms, time constant {:6.2} ms, \
             gain {:.4}, rms residual {:.2} %\n",
            s.axis,
            s.start_s,
            m.dead_time_s * 1e3,
            m.time_constant_s * 1e3,
            m.gain,
            100.0 * f.fit.rms_residual / s.value.abs().max(f64::MIN_POSITIVE),
        ));
    }
    out
}

/// What was counted: frames, overruns, faults, the real link and the FT 300 client.
fn counts(r: &RunReport) -> String {
    let c = &r.summary.counts;
    let mut out = format!(
        "  frames sent/received/rejected/dropped  {}/{}/{}/{}\n",
        c.frames_sent, c.frames_received, c.frames_rejected, c.frames_dropped
    );
    out.push_str(&format!(
        "  overruns {} (policy {}), faults {}, arm speed after stop {:.2e} rad/s\n",
        c.overruns, r.overrun_policy, c.faults, r.final_joint_speed_radps
    ));
    if let Some(l) = &r.link {
        out.push_str(&format!("  {}\n", link_line(l)));
    }
    if let Some(c) = &r.ft300 {
        out.push_str(&format!(
            "  FT 300: {} stream frames, {} bad CRC, {} garbage bytes, {} stream losses\n",
            c.stream_frames, c.bad_crc_frames, c.stream_garbage_bytes, c.losses
        ));
    }
    if let Some(f) = &r.fault {
        out.push_str(&format!(
            "  fault                    {} at {:.3} s\n",
            f.cause,
            f.at.as_secs_f64()
        ));
    }
    out
}

/// Where the recording went, what real-time set-up the run got, and the run's errors.
fn recording_and_setup(r: &RunReport) -> String {
    let mut out = String::new();
    if let Some(p) = &r.recording {
        let (n, d) = r
            .record_stats
            .as_ref()
            .map_or((0, 0), |st| (st.records_written, st.dropped_records));
        out.push_str(&format!(
            "  recording                {} ({n} records, {d} dropped)\n",
            escape_controls(&p.display().to_string())
        ));
    }
    if let Some(rt) = &r.realtime {
        out.push_str(&format!(
            "  real-time set-up         {:?} prio {} cpu {:?} mlocked {} dma_latency {}\n",
            rt.policy, rt.priority, rt.cpu, rt.mlocked, rt.dma_latency_held
        ));
        for w in &rt.warnings {
            out.push_str(&format!("  warning: {w}\n"));
        }
    }
    for e in &r.errors {
        out.push_str(&format!("  error: {}\n", escape_controls(e)));
    }
    out
}

/// Each criterion with its value and limit, then the verdict.
fn criteria(r: &RunReport) -> String {
    let s = &r.summary;
    let mut out = String::from("  criteria (value, limit; * = default limit):\n");
    for cr in &s.criteria {
        let limit = if cr.compare == "never" {
            "never".to_string()
        } else {
            format!("{} {}", cr.compare, number(cr.limit))
        };
        out.push_str(&format!(
            "    {} {:<26} {:>10} {:<12}{} {}\n",
            if cr.pass { "PASS" } else { "FAIL" },
            cr.name,
            number(cr.value),
            limit,
            if cr.default { "*" } else { " " },
            cr.what
        ));
    }
    out.push_str(&format!("{}\n", s.verdict));
    out
}

/// A figure with four significant digits, whole numbers as such, NaN as `none`.
pub fn number(x: f64) -> String {
    if x.is_nan() {
        "none".to_string()
    } else if x == x.trunc() && x.abs() < 1e9 {
        format!("{x:.0}")
    } else if x.abs() >= 1e-3 && x.abs() < 1e6 {
        let digits = (3 - x.abs().log10().floor() as i32).max(0) as usize;
        let text = format!("{x:.digits$}");
        text.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        format!("{x:.3e}")
    }
}

/// One summary line of a CAN link's state and counters, for `control` and `emulate` alike.
pub fn link_line(l: &hilbench::can::bridge::LinkStatus) -> String {
    let k = &l.counters;
    format!(
        "link {}: {:?}, bus {:?}; frames out/in {}/{}, receive ring overflows {}, transmit ring \
         full {}, not sent {}, garbage bytes {}, bad lines {}, bad packets {}, error frames {}, \
         I/O errors {}",
        l.name,
        l.state,
        l.bus_state,
        k.frames_sent,
        k.frames_received,
        k.rx_ring_overflows,
        k.tx_ring_full,
        k.tx_dropped,
        k.garbage_bytes,
        k.bad_lines,
        k.bad_packets,
        k.error_frames,
        k.io_errors
    )
}
