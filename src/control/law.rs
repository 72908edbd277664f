//! Control laws: what the controller runs between the F/T sensor and the arm.
//!
//! A [`ControlLaw`] takes the measured wrench (environment on tool, tool frame, moments about
//! the sensor origin) and the time since its previous update, and returns the tool-frame twist
//! to command with the intermediate terms the bench records and judges ([`PolicyOutput`]). The
//! [`Controller`](crate::control::controller::Controller) wraps any law in the same F/T client,
//! safety supervisor, arm client, recording and judging, so a user can run their own law
//! through the whole bench:
//!
//! ```
//! use hilbench::control::law::{Admittance, AdmittanceParams};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let loaded = hilbench::Scenario::resolve("bottle")?;
//! let law = Admittance::new(AdmittanceParams::default())?;
//! let report = hilbench::session::bench::run_with_law(
//!     &loaded,
//!     &hilbench::RunOptions::default(),
//!     Box::new(law),
//! )?;
//! println!("{}", if report.summary.passed { "PASS" } else { "FAIL" });
//! # Ok(())
//! # }
//! ```
//!
//! Three laws ship: [`GraspPolicy`], the paper's policy
//! (admittance with the lateral gate), [`Admittance`], a plain first-order admittance with
//! no gate and no mass term, as a baseline to compare against and as an example of the trait,
//! and [`OpenLoop`](crate::control::open_loop::OpenLoop), a fixed schedule of twist steps that
//! ignores the sensor (the paper's Fig. 2 experiment; a scenario selects it with
//! `[controller] law = "open_loop"`).
//! Only `GraspPolicy`'s gains are checked against the discrete closed loop at load
//! ([`GainCheck`](crate::control::gains::GainCheck)); a user's law is the user's to make stable.

use firmware_sim::util::bounds::{OutOfRange, check};
use firmware_sim::util::time::SimTime;
use firmware_sim::{Twist, Wrench};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::control::policy::{GraspPolicy, PolicyFault, PolicyOutput, clamp_wrench};

/// A control law the controller can run. See the module docs.
///
/// `update` runs on the real-time tick: it must not allocate, block, or panic, on any input
/// (a NaN wrench included: return a zero twist with [`PolicyOutput::fault`] set, and the
/// supervisor latches a fault).
pub trait ControlLaw: Send + std::fmt::Debug {
    /// One step: the measured wrench and the time since the previous step (s) in, the
    /// tool-frame twist and its terms out. A law with no gate reports `gate = 1`.
    fn update(&mut self, wrench_tool: &Wrench, dt_s: f64) -> PolicyOutput;

    /// The same step at the run's time `_now` (the tick's time, from the start of the run):
    /// what the controller calls. The default ignores the time and calls
    /// [`update`](ControlLaw::update); a law that follows a schedule in time
    /// ([`OpenLoop`](crate::control::open_loop::OpenLoop)) overrides it. Same rules as
    /// `update`: no allocation, no blocking, no panic.
    fn update_at(&mut self, _now: SimTime, wrench_tool: &Wrench, dt_s: f64) -> PolicyOutput {
        self.update(wrench_tool, dt_s)
    }

    /// Back to rest (zero velocity state, filters unprimed).
    fn reset(&mut self);

    /// A short name for reports and recordings (e.g. `grasp_policy`).
    fn name(&self) -> &'static str;
}

impl ControlLaw for GraspPolicy {
    fn update(&mut self, wrench_tool: &Wrench, dt_s: f64) -> PolicyOutput {
        GraspPolicy::update(self, wrench_tool, dt_s)
    }

    fn reset(&mut self) {
        GraspPolicy::reset(self);
    }

    fn name(&self) -> &'static str {
        "grasp_policy"
    }
}

impl<L: ControlLaw + ?Sized> ControlLaw for Box<L> {
    fn update(&mut self, wrench_tool: &Wrench, dt_s: f64) -> PolicyOutput {
        (**self).update(wrench_tool, dt_s)
    }

    fn update_at(&mut self, now: SimTime, wrench_tool: &Wrench, dt_s: f64) -> PolicyOutput {
        (**self).update_at(now, wrench_tool, dt_s)
    }

    fn reset(&mut self) {
        (**self).reset();
    }

    fn name(&self) -> &'static str {
        (**self).name()
    }
}

/// Parameters of [`Admittance`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdmittanceParams {
    /// Desired contact force along the tool y and z axes (N, the force the tool applies; z
    /// positive presses). Default `[0, 5]`; bounds `[-50, 50]` each.
    pub f_d_n: [f64; 2],
    /// Force-to-velocity gains along y and z (m/s per N). Default `[0.004, 0.004]`; bounds
    /// `[0, 0.1]` each.
    pub k_force_mps_per_n: [f64; 2],
    /// Torque-to-angular-velocity gains about x and y (rad/s per N m): the tool turns along
    /// the measured moment, as the grasping policy does. Default `[2, 2]`; bounds `[0, 100]`.
    pub k_torque_radps_per_nm: [f64; 2],
    /// Largest linear speed (m/s). Default 0.05; bounds `(0, 0.5]`.
    pub max_linear_mps: f64,
    /// Largest angular speed (rad/s). Default 0.5; bounds `(0, 3]`.
    pub max_angular_radps: f64,
}

impl Default for AdmittanceParams {
    fn default() -> Self {
        AdmittanceParams {
            f_d_n: [0.0, 5.0],
            k_force_mps_per_n: [0.004, 0.004],
            k_torque_radps_per_nm: [2.0, 2.0],
            max_linear_mps: 0.05,
            max_angular_radps: 0.5,
        }
    }
}

/// A parameter of [`Admittance`] out of its bounds.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
#[error(
    "admittance parameter `{name}` = {value} is outside [{min}, {max}]; set it to a finite value \
     in that range"
)]
pub struct AdmittanceError {
    /// The parameter.
    pub name: &'static str,
    /// The value given.
    pub value: f64,
    /// Lower bound.
    pub min: f64,
    /// Upper bound.
    pub max: f64,
}

impl OutOfRange for AdmittanceError {
    fn out_of_range(name: &'static str, value: f64, min: f64, max: f64) -> Self {
        AdmittanceError {
            name,
            value,
            min,
            max,
        }
    }
}

impl AdmittanceParams {
    /// Checks every parameter against its bounds (the speed limits must be above zero).
    pub fn validate(&self) -> Result<(), AdmittanceError> {
        for v in self.f_d_n {
            check("f_d_n", v, -50.0, 50.0)?;
        }
        for v in self.k_force_mps_per_n {
            check("k_force_mps_per_n", v, 0.0, 0.1)?;
        }
        for v in self.k_torque_radps_per_nm {
            check("k_torque_radps_per_nm", v, 0.0, 100.0)?;
        }
        check(
            "max_linear_mps",
            self.max_linear_mps,
            f64::MIN_POSITIVE,
            0.5,
        )?;
        check(
            "max_angular_radps",
            self.max_angular_radps,
            f64::MIN_POSITIVE,
            3.0,
        )
    }
}

/// A plain first-order admittance: the commanded velocity is proportional to the force and
/// torque errors, with no mass term, no filter and no lateral gate.
///
/// ```text
/// f_c = -f_measured                      (the force the tool applies)
/// v_y = k_y (F_dy - f_c,y)      v_z = k_z (F_dz - f_c,z)      v_x = 0
/// w_x = k_rx tau_x              w_y = k_ry tau_y              w_z = 0
/// ```
///
/// then the linear and angular parts are each scaled down to their limits. It is the steady
/// state of the grasping policy's admittance (`v = B_f e / B_d`) with the gate always open,
/// applied at once: it presses and aligns like the policy, but keeps pushing along y whatever
/// the lateral force.
#[derive(Debug, Clone)]
pub struct Admittance {
    params: AdmittanceParams,
}

impl Admittance {
    /// Validates `params` and builds the law.
    pub fn new(params: AdmittanceParams) -> Result<Self, AdmittanceError> {
        params.validate()?;
        Ok(Admittance { params })
    }

    /// The parameters.
    pub fn params(&self) -> &AdmittanceParams {
        &self.params
    }
}

impl ControlLaw for Admittance {
    fn update(&mut self, wrench_tool: &Wrench, dt_s: f64) -> PolicyOutput {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return faulted(PolicyFault::InvalidDt);
        }
        if !wrench_tool.is_finite() {
            return faulted(PolicyFault::NonFiniteWrench);
        }
        let p = &self.params;
        let w = clamp_wrench(wrench_tool);
        let applied = -w.force_n;
        let error_y_n = p.f_d_n[0] - applied.y;
        let error_z_n = p.f_d_n[1] - applied.z;
        let mut linear = Vector3::new(
            0.0,
            p.k_force_mps_per_n[0] * error_y_n,
            p.k_force_mps_per_n[1] * error_z_n,
        );
        let mut angular = Vector3::new(
            p.k_torque_radps_per_nm[0] * w.torque_nm.x,
            p.k_torque_radps_per_nm[1] * w.torque_nm.y,
            0.0,
        );
        let mut saturated = false;
        for (v, max) in [
            (&mut linear, p.max_linear_mps),
            (&mut angular, p.max_angular_radps),
        ] {
            let n = v.norm();
            if n > max {
                *v *= max / n;
                saturated = true;
            }
        }
        PolicyOutput::command(
            Twist {
                linear_mps: linear,
                angular_radps: angular,
            },
            1.0,
            [error_y_n, error_z_n],
            w,
            saturated,
        )
    }

    fn reset(&mut self) {}

    fn name(&self) -> &'static str {
        "admittance"
    }
}

/// The flagged zero output of a rejected input.
fn faulted(fault: PolicyFault) -> PolicyOutput {
    PolicyOutput {
        fault: Some(fault),
        ..PolicyOutput::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pressing(fz_measured: f64) -> Wrench {
        Wrench {
            force_n: Vector3::new(0.0, 0.0, fz_measured),
            torque_nm: Vector3::new(0.01, -0.02, 0.0),
        }
    }

    #[test]
    fn admittance_approaches_until_it_presses_with_the_desired_force() {
        let mut law = Admittance::new(AdmittanceParams::default()).unwrap();
        let free = law.update(&pressing(0.0), 1e-3);
        assert!(
            free.twist_tool.linear_mps.z > 0.0,
            "approaches in free space"
        );
        let at = law.update(&pressing(-5.0), 1e-3);
        assert_eq!(at.twist_tool.linear_mps.z, 0.0, "holds at F_dz");
        let hard = law.update(&pressing(-8.0), 1e-3);
        assert!(hard.twist_tool.linear_mps.z < 0.0, "backs off above F_dz");
        assert_eq!(hard.gate, 1.0, "no gate");
        assert!(hard.twist_tool.angular_radps.x > 0.0 && hard.twist_tool.angular_radps.y < 0.0);
    }

    #[test]
    fn admittance_rejects_bad_input_with_a_zero_twist_and_a_fault() {
        let mut law = Admittance::new(AdmittanceParams::default()).unwrap();
        let out = law.update(&pressing(f64::NAN), 1e-3);
        assert_eq!(out.fault, Some(PolicyFault::NonFiniteWrench));
        assert_eq!(out.twist_tool.linear_mps.norm(), 0.0);
        let out = law.update(&pressing(-1.0), 0.0);
        assert_eq!(out.fault, Some(PolicyFault::InvalidDt));
    }

    #[test]
    fn admittance_saturates_each_part_to_its_limit() {
        let mut law = Admittance::new(AdmittanceParams::default()).unwrap();
        let out = law.update(&pressing(1000.0), 1e-3);
        assert!(out.saturated);
        assert!((out.twist_tool.linear_mps.norm() - 0.05).abs() < 1e-12);
    }

    #[test]
    fn admittance_parameters_out_of_bounds_are_refused_by_name() {
        type Edit = fn(&mut AdmittanceParams);
        let cases: [(&str, Edit); 6] = [
            ("f_d_n", |p| p.f_d_n[1] = 80.0),
            ("f_d_n", |p| p.f_d_n[0] = f64::NAN),
            ("k_force_mps_per_n", |p| p.k_force_mps_per_n[0] = -1.0),
            ("k_torque_radps_per_nm", |p| {
                p.k_torque_radps_per_nm[1] = 1e3
            }),
            ("max_linear_mps", |p| p.max_linear_mps = 0.0),
            ("max_angular_radps", |p| p.max_angular_radps = 4.0),
        ];
        for (name, set) in cases {
            let mut p = AdmittanceParams::default();
            set(&mut p);
            let e = Admittance::new(p).expect_err(name);
            assert_eq!(e.name, name);
            assert!(e.to_string().contains(name), "{e}");
        }
    }
}
