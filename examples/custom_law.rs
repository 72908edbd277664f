//! A control law of your own through the whole bench: the same F/T client, safety supervisor,
//! arm client, stop path, recording and acceptance criteria as `hilbench run`.
//!
//! ```sh
//! cargo run --release --example custom_law            # the built-in bottle
//! cargo run --release --example custom_law -- slide   # any scenario name or file
//! ```
//!
//! `PressOnly` approaches and presses with 5 N but never turns the tool, so on a tilted start
//! it cannot align: the run fails `aligned_within_s` (and usually `final_torque_below_nm`),
//! which is what a bench is for. The shipped plain admittance and the grasping policy run
//! beside it for comparison.

use hilbench::control::law::{Admittance, AdmittanceParams, ControlLaw};
use hilbench::control::policy::PolicyOutput;
use hilbench::firmware_sim::{Twist, Wrench};
use hilbench::{RunOptions, RunReport, Scenario};

/// Presses along the tool z axis until the contact force is 5 N; nothing else.
#[derive(Debug)]
struct PressOnly;

impl ControlLaw for PressOnly {
    fn update(&mut self, wrench_tool: &Wrench, _dt_s: f64) -> PolicyOutput {
        // The sensor reads the environment on the tool: pressing gives F_z < 0.
        let error_z_n = 5.0 - (-wrench_tool.force_n.z);
        let mut twist = Twist::zero();
        twist.linear_mps.z = (0.004 * error_z_n).clamp(-0.05, 0.05);
        PolicyOutput {
            twist_tool: twist,
            gate: 1.0,
            error_z_n,
            wrench_filtered: *wrench_tool,
            ..PolicyOutput::default()
        }
    }

    fn reset(&mut self) {}

    fn name(&self) -> &'static str {
        "press_only"
    }
}

fn print(label: &str, r: &RunReport) {
    println!(
        "{label}: {}",
        if r.summary.passed { "PASS" } else { "FAIL" }
    );
    for c in &r.summary.criteria {
        println!(
            "  {} {:<28} {:.4} (limit {})",
            if c.pass { "PASS" } else { "FAIL" },
            c.name,
            c.value,
            c.limit
        );
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let name = std::env::args().nth(1).unwrap_or_else(|| "bottle".into());
    let loaded = Scenario::resolve(&name)?;
    let opts = RunOptions::default();
    let run = hilbench::session::bench::run_with_law;
    print("press only", &run(&loaded, &opts, Box::new(PressOnly))?);
    let admittance = Admittance::new(AdmittanceParams::default())?;
    print(
        "plain admittance",
        &run(&loaded, &opts, Box::new(admittance))?,
    );
    print("grasping policy", &hilbench::run(&loaded, &opts)?);
    Ok(())
}
