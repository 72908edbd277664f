//! Scenarios: one TOML file that says everything about a run.
//!
//! A scenario names the surface and its pose, where the tool starts, the contact and sensor
//! parameters, the arm firmware's settings, the policy's gains, the bus, the duration and
//! seed, and the acceptance criteria the run is judged by. Every table is optional and every
//! key has a documented default (see `hil/scenarios/README.md` for the full schema), so a
//! scenario writes only what it changes. Unknown keys and out-of-bounds values are errors
//! that name the file, the line and the key.

mod builder;
mod span;

pub use builder::Builder;

use std::path::Path;

use firmware_sim::arm::chain::Chain;
use firmware_sim::arm::chain::MICO_READY_Q;
use firmware_sim::arm::firmware;
use firmware_sim::ft::sensor;
use firmware_sim::plant::contact;
use firmware_sim::plant::surface;
use firmware_sim::rig;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use crate::control::controller::ControllerConfig;
use crate::control::policy::PolicyParams;
use crate::control::supervisor::SupervisorConfig;
use crate::runtime::exec::ExecConfig;

/// The built-in scenarios, by name.
const BUILTINS: &[(&str, &str)] = &[
    ("bottle", include_str!("../../../hil/scenarios/bottle.toml")),
    ("slide", include_str!("../../../hil/scenarios/slide.toml")),
];

/// The name of the scenario `hilbench run` uses when none is given.
pub const DEFAULT_SCENARIO: &str = "bottle";

/// Where the tool starts: the ready pose (tool pointing straight down) rotated about the
/// tool's own x axis, then its y axis, and shifted in the base frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StartConfig {
    /// Rotation about the tool x then y axis (deg). Default `[0, 0]`; each within [-45, 45].
    pub tilt_deg: [f64; 2],
    /// Translation of the start pose from the ready pose, base frame (m). Default zero;
    /// each within [-0.2, 0.2].
    pub offset_m: [f64; 3],
    /// Explicit initial joint angles (deg) instead of tilt and offset. Default none.
    pub q0_deg: Option<[f64; 6]>,
}

impl Default for StartConfig {
    fn default() -> Self {
        StartConfig {
            tilt_deg: [0.0; 2],
            offset_m: [0.0; 3],
            q0_deg: None,
        }
    }
}

/// The in-process virtual bus.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BusParams {
    /// Delivery latency in base ticks. Default 0 (a frame sent in a tick is seen by the
    /// other side in the same tick if it runs later in the tick order); bounds [0, 100].
    pub latency_ticks: u32,
    /// Capacity of each endpoint's receive queue (frames). Default 256; bounds [8, 65536].
    pub queue_capacity: usize,
}

impl Default for BusParams {
    fn default() -> Self {
        BusParams {
            latency_ticks: 0,
            queue_capacity: 256,
        }
    }
}

/// What a run must achieve to pass. A criterion left out is not checked.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Acceptance {
    /// First contact no later than this (s).
    pub contact_within_s: Option<f64>,
    /// The misalignment falls below `aligned_below_deg` and stays there, no later than this (s).
    pub aligned_within_s: Option<f64>,
    /// Threshold for "aligned" (deg). Default 1.
    pub aligned_below_deg: f64,
    /// Mean of |tau_x| and of |tau_y| (measured) over the last 0.5 s below this (N m).
    pub final_torque_below_nm: Option<f64>,
    /// |F_z - F_dz| / F_dz (measured contact force) over the last 0.5 s below this.
    pub final_fz_error_below: Option<f64>,
    /// Largest commanded |v_y| while the gate is below 0.1 (m/s).
    pub max_vy_while_gated_mps: Option<f64>,
    /// Largest travel of the tool along its y axis while the gate is below 0.1 (m).
    pub max_y_travel_while_gated_m: Option<f64>,
    /// The tool must travel at least this far along its y axis over the run (m).
    pub min_y_travel_m: Option<f64>,
    /// No supervisor fault during the run. Default true.
    pub no_faults: bool,
}

impl Default for Acceptance {
    fn default() -> Self {
        Acceptance {
            contact_within_s: None,
            aligned_within_s: None,
            aligned_below_deg: 1.0,
            final_torque_below_nm: None,
            final_fz_error_below: None,
            max_vy_while_gated_mps: None,
            max_y_travel_while_gated_m: None,
            min_y_travel_m: None,
            no_faults: true,
        }
    }
}

/// A whole run, as read from a scenario file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Scenario {
    /// Short name (used for the default recording file name). Default "scenario".
    pub name: String,
    /// One line saying what the scenario shows.
    pub description: String,
    /// Seed of every random stream of the run. Default 1.
    pub seed: u64,
    /// Simulated duration (s). Default 8; bounds (0, 3600].
    pub duration_s: f64,
    /// Start pose.
    pub start: StartConfig,
    /// The object and its pose in the base frame.
    pub surface: surface::Config,
    /// Contact physics.
    pub contact: contact::Params,
    /// Arm firmware settings (`q0_rad` comes from `[start]`, do not set it here).
    pub arm: firmware::Config,
    /// F/T sensor imperfections and sample rate.
    pub sensor: sensor::Config,
    /// The grasping policy's gains.
    pub policy: PolicyParams,
    /// Executor: base period, overrun policy, start-up grace.
    pub executor: ExecConfig,
    /// The controller's F/T and arm clients (base id, tare, command rate, timeouts).
    pub controller: ControllerConfig,
    /// The safety supervisor (F/T timeout, overload limits, arm timeout).
    pub supervisor: SupervisorConfig,
    /// The in-process virtual bus.
    pub bus: BusParams,
    /// Pass/fail criteria.
    pub acceptance: Acceptance,
}

impl Default for Scenario {
    fn default() -> Self {
        Scenario {
            name: "scenario".into(),
            description: String::new(),
            seed: 1,
            duration_s: 8.0,
            start: StartConfig::default(),
            surface: rig::Config::default().surface,
            contact: contact::Params::default(),
            arm: firmware::Config::default(),
            sensor: sensor::Config::default(),
            policy: PolicyParams::default(),
            executor: ExecConfig::default(),
            controller: ControllerConfig::default(),
            supervisor: SupervisorConfig::default(),
            bus: BusParams::default(),
            acceptance: Acceptance::default(),
        }
    }
}

/// A scenario that cannot be read or used.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ScenarioError {
    /// The file could not be read.
    #[error("{path}: cannot read the scenario: {source}")]
    Io {
        /// The path given.
        path: String,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// Not valid TOML, an unknown key or a value of the wrong type.
    #[error("{origin}:{line}: {message}")]
    Parse {
        /// File path or `builtin:NAME`.
        origin: String,
        /// 1-based line (0 when unknown).
        line: usize,
        /// What the TOML reader said.
        message: String,
    },
    /// A value out of its bounds, or an inconsistent combination.
    #[error("{origin}:{line}: {key}: {message}")]
    Invalid {
        /// File path or `builtin:NAME`.
        origin: String,
        /// 1-based line of the key (or of its table when the key is a default; 0 when unknown).
        line: usize,
        /// Dotted key, e.g. `contact.stiffness_n_per_m`.
        key: String,
        /// What is wrong and what is allowed.
        message: String,
    },
    /// Neither a built-in name nor an existing file.
    #[error("no scenario named '{0}': give a built-in name ({names}) or a path to a .toml file", names = builtin_names().join(", "))]
    Unknown(String),
}

/// The names of the built-in scenarios.
pub fn builtin_names() -> Vec<&'static str> {
    BUILTINS.iter().map(|(n, _)| *n).collect()
}

/// A scenario together with the text it was read from.
#[derive(Debug, Clone)]
pub struct LoadedScenario {
    /// The parsed, validated scenario.
    pub scenario: Scenario,
    /// File path or `builtin:NAME`.
    pub origin: String,
    /// The TOML text (recorded in the MCAP metadata).
    pub text: String,
}

impl Scenario {
    /// A built-in scenario by name, or a scenario file by path.
    pub fn resolve(name_or_path: &str) -> Result<LoadedScenario, ScenarioError> {
        if let Some((_, text)) = BUILTINS.iter().find(|(n, _)| *n == name_or_path) {
            return Scenario::from_toml_str(text, &format!("builtin:{name_or_path}"));
        }
        let path = Path::new(name_or_path);
        if path.exists() || name_or_path.ends_with(".toml") {
            return Scenario::load(path);
        }
        Err(ScenarioError::Unknown(name_or_path.to_string()))
    }

    /// Reads a scenario file.
    pub fn load(path: &Path) -> Result<LoadedScenario, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Scenario::from_toml_str(&text, &path.display().to_string())
    }

    /// Parses and validates scenario text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<LoadedScenario, ScenarioError> {
        let scenario: Scenario = toml::from_str(text).map_err(|e| {
            let line = e.span().map_or(0, |s| {
                text.as_bytes()[..s.start.min(text.len())]
                    .iter()
                    .filter(|&&b| b == b'\n')
                    .count()
                    + 1
            });
            ScenarioError::Parse {
                origin: origin.to_string(),
                line,
                message: e.message().trim().to_string(),
            }
        })?;
        scenario.validate(text, origin)?;
        Ok(LoadedScenario {
            scenario,
            origin: origin.to_string(),
            text: text.to_string(),
        })
    }

    /// The scenario as TOML (every value written out), e.g. to reproduce a failing property
    /// test case with `hilbench run FILE`.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_else(|e| format!("# cannot serialise scenario: {e}\n"))
    }

    fn validate(&self, text: &str, origin: &str) -> Result<(), ScenarioError> {
        let invalid = |key: String, message: String| {
            let path: Vec<&str> = key
                .split('.')
                .map(|p| p.split('[').next().unwrap_or(p))
                .collect();
            ScenarioError::Invalid {
                origin: origin.to_string(),
                line: span::locate(text, &path).unwrap_or(0),
                key,
                message,
            }
        };
        let field = |table: &str, f: &str| {
            let f = f.split('[').next().unwrap_or(f);
            let f = f
                .strip_prefix(table)
                .and_then(|r| r.strip_prefix('.'))
                .unwrap_or(f);
            format!("{table}.{f}")
        };
        let in_range = |key: &str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && v >= lo && v <= hi {
                Ok(())
            } else {
                Err(invalid(
                    key.to_string(),
                    format!("{v} is out of bounds: expected a value in [{lo}, {hi}]"),
                ))
            }
        };
        if self.name.is_empty()
            || !self
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            return Err(invalid(
                "name".into(),
                format!(
                    "'{}' must be non-empty letters, digits, '-' or '_'",
                    self.name
                ),
            ));
        }
        in_range("duration_s", self.duration_s, 1e-3, 3600.0)?;
        for (i, t) in self.start.tilt_deg.iter().enumerate() {
            in_range(&format!("start.tilt_deg[{i}]"), *t, -45.0, 45.0)
                .map_err(|e| retag(e, "start.tilt_deg"))?;
        }
        for o in &self.start.offset_m {
            in_range("start.offset_m", *o, -0.2, 0.2)?;
        }
        if let Some(q) = self.start.q0_deg {
            for v in q {
                in_range("start.q0_deg", v, -720.0, 720.0)?;
            }
        }
        if self.arm.q0_rad != firmware::Config::default().q0_rad {
            return Err(invalid(
                "arm.q0_rad".into(),
                "the initial joint angles come from [start]: use start.tilt_deg / start.offset_m or start.q0_deg".into(),
            ));
        }
        firmware_sim::plant::surface::Surface::from_config(&self.surface).map_err(|e| {
            let f = match &e {
                firmware_sim::plant::surface::Error::OutOfRange { field: f, .. } => {
                    field("surface.shape", f.trim_start_matches("shape."))
                }
                firmware_sim::plant::surface::Error::NonFinitePose { field: f, .. } => {
                    field("surface.pose", f.trim_start_matches("pose."))
                }
                _ => "surface".to_string(),
            };
            invalid(f, e.to_string())
        })?;
        self.contact.validate().map_err(|e| {
            let firmware_sim::plant::contact::Error::OutOfRange { field: f, .. } = &e else {
                return invalid("contact".into(), e.to_string());
            };
            invalid(field("contact", f), e.to_string())
        })?;
        self.sensor.validate().map_err(|e| match &e {
            firmware_sim::ft::sensor::ConfigError::OutOfBounds { field: f, .. } => {
                invalid(field("sensor", f), e.to_string())
            }
            _ => invalid("sensor".into(), e.to_string()),
        })?;
        let mut arm = self.arm.clone();
        arm.q0_rad = MICO_READY_Q;
        arm.validate().map_err(|e| match &e {
            firmware_sim::arm::firmware::ConfigError::OutOfBounds { field: f, .. } => {
                invalid(field("arm", f), e.to_string())
            }
            #[allow(unreachable_patterns)]
            _ => invalid("arm".into(), e.to_string()),
        })?;
        self.policy.validate().map_err(|e| match &e {
            crate::control::policy::PolicyError::InvalidParameter { name, .. } => {
                invalid(field("policy", name), e.to_string())
            }
            #[allow(unreachable_patterns)]
            _ => invalid("policy".into(), e.to_string()),
        })?;
        self.executor.validate().map_err(|e| match &e {
            crate::runtime::exec::ExecConfigError::InvalidConfig { field: f, .. } => {
                invalid(field("executor", f), e.to_string())
            }
            _ => invalid("executor".into(), e.to_string()),
        })?;
        let period = core::time::Duration::from_micros(self.executor.period_us);
        self.controller
            .ft
            .validate()
            .map_err(|e| invalid("controller.ft".into(), e.to_string()))?;
        self.controller
            .arm
            .validate(period)
            .map_err(|e| invalid("controller.arm".into(), e.to_string()))?;
        self.supervisor
            .validate()
            .map_err(|e| invalid("supervisor".into(), e.to_string()))?;
        in_range(
            "bus.latency_ticks",
            f64::from(self.bus.latency_ticks),
            0.0,
            100.0,
        )?;
        in_range(
            "bus.queue_capacity",
            self.bus.queue_capacity as f64,
            8.0,
            65536.0,
        )?;
        let a = &self.acceptance;
        in_range(
            "acceptance.aligned_below_deg",
            a.aligned_below_deg,
            0.0,
            90.0,
        )?;
        for (k, v) in [
            ("acceptance.contact_within_s", a.contact_within_s),
            ("acceptance.aligned_within_s", a.aligned_within_s),
            ("acceptance.final_torque_below_nm", a.final_torque_below_nm),
            ("acceptance.final_fz_error_below", a.final_fz_error_below),
            (
                "acceptance.max_vy_while_gated_mps",
                a.max_vy_while_gated_mps,
            ),
            (
                "acceptance.max_y_travel_while_gated_m",
                a.max_y_travel_while_gated_m,
            ),
            ("acceptance.min_y_travel_m", a.min_y_travel_m),
        ] {
            if let Some(v) = v {
                in_range(k, v, 0.0, 1e6)?;
            }
        }
        // The start pose must be reachable.
        self.initial_q().map_err(|m| invalid("start".into(), m))?;
        Ok(())
    }

    /// The initial joint angles (rad): `start.q0_deg`, or the ready pose rotated by
    /// `start.tilt_deg` and shifted by `start.offset_m`, solved by inverse kinematics.
    pub fn initial_q(&self) -> Result<[f64; 6], String> {
        if let Some(q) = self.start.q0_deg {
            return Ok(q.map(f64::to_radians));
        }
        let chain = Chain::mico();
        let seed = Vector6::from(MICO_READY_Q);
        let ready = chain.fk(&seed);
        let [tx, ty] = self.start.tilt_deg.map(f64::to_radians);
        let tilt = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), tx)
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), ty);
        let shift = Translation3::from(Vector3::from(self.start.offset_m));
        let target: Isometry3<f64> =
            shift * ready * Isometry3::from_parts(Translation3::identity(), tilt);
        let q = chain
            .inverse_kinematics(
                &target,
                &seed,
                &firmware_sim::arm::chain::IkOptions::default(),
            )
            .map_err(|e| format!("the start pose is not reachable: {e}"))?;
        Ok([q[0], q[1], q[2], q[3], q[4], q[5]])
    }

    /// The rig configuration of this scenario (surface, contact, arm with its start pose,
    /// sensor).
    pub fn rig_config(&self) -> Result<rig::Config, String> {
        let mut rig = rig::Config {
            surface: self.surface,
            contact: self.contact,
            arm: self.arm.clone(),
            ..rig::Config::default()
        };
        rig.arm.q0_rad = self.initial_q()?;
        rig.netcanoem.sensor = self.sensor.clone();
        // The FT 300 streams at its own fixed rate; the rest of the transducer model is shared.
        rig.ft300.sensor = firmware_sim::ft::sensor::Config {
            sample_rate_hz: rig.ft300.sensor.sample_rate_hz,
            ..self.sensor.clone()
        };
        rig.ft300_enabled =
            self.controller.sensor == crate::control::controller::FtSensorKind::Ft300;
        Ok(rig)
    }
}

fn retag(e: ScenarioError, key: &str) -> ScenarioError {
    match e {
        ScenarioError::Invalid {
            origin,
            line,
            message,
            ..
        } => ScenarioError::Invalid {
            origin,
            line,
            key: key.to_string(),
            message,
        },
        other => other,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_load_and_validate() {
        for name in builtin_names() {
            let s = Scenario::resolve(name).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(s.scenario.name, name);
            s.scenario.rig_config().unwrap();
        }
    }

    #[test]
    fn unknown_keys_name_the_line_and_key() {
        let text = "name = \"t\"\n[contact]\nstifness_n_per_m = 5\n";
        let e = Scenario::from_toml_str(text, "t.toml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("t.toml:3:"), "{e}");
        assert!(e.contains("stifness_n_per_m"), "{e}");
    }

    #[test]
    fn out_of_bounds_values_name_file_line_and_key() {
        let cases: &[(&str, &str, usize)] = &[
            (
                "name = \"t\"\n\n[contact]\nstiffness_n_per_m = -5.0\n",
                "contact.stiffness_n_per_m",
                4,
            ),
            ("name = \"t\"\n[policy]\nalpha = 2.0\n", "policy.alpha", 3),
            (
                "name = \"t\"\n[sensor]\nsample_rate_hz = -1.0\n",
                "sensor.sample_rate_hz",
                3,
            ),
            (
                "name = \"t\"\n[arm]\ndsp_period_s = 5.0\n",
                "arm.dsp_period_s",
                3,
            ),
            ("name = \"t\"\nduration_s = 0.0\n", "duration_s", 2),
            (
                "name = \"t\"\n[start]\ntilt_deg = [0.0, 80.0]\n",
                "start.tilt_deg",
                3,
            ),
            (
                "name = \"t\"\n[executor]\nperiod_us = 5\n",
                "executor.period_us",
                3,
            ),
            (
                "name = \"t\"\n[surface.shape]\ntype = \"sphere\"\nradius_m = -1.0\n",
                "surface.shape.radius_m",
                4,
            ),
            (
                "name = \"t\"\n[arm]\nq0_rad = [0.0, 3.0, 3.0, 0.0, 0.0, 0.0]\n",
                "arm.q0_rad",
                3,
            ),
            ("name = \"has space\"\n", "name", 1),
        ];
        for (text, key, line) in cases {
            match Scenario::from_toml_str(text, "x.toml") {
                Err(ScenarioError::Invalid {
                    key: k,
                    line: l,
                    origin,
                    ..
                }) => {
                    assert_eq!((k.as_str(), l), (*key, *line), "{text}");
                    assert_eq!(origin, "x.toml");
                }
                other => panic!("{text}: expected an Invalid error for {key}, got {other:?}"),
            }
        }
    }

    #[test]
    fn a_scenario_round_trips_through_its_toml() {
        let s = Scenario::resolve("bottle").unwrap().scenario;
        let again = Scenario::from_toml_str(&s.to_toml(), "roundtrip")
            .unwrap()
            .scenario;
        assert_eq!(s, again);
    }

    #[test]
    fn unknown_names_list_the_builtins() {
        let e = Scenario::resolve("nope").unwrap_err().to_string();
        assert!(e.contains("bottle") && e.contains("slide"), "{e}");
    }
}
