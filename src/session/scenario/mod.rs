//! Scenarios: one TOML file that says everything about a run.
//!
//! A scenario names the surface and its pose, where the tool starts, the contact and sensor
//! parameters, the arm firmware's settings, the policy's gains, the bus, the duration and
//! seed, and the acceptance criteria the run is judged by. Every table is optional and every
//! key has a documented default (see `hil/scenarios/README.md` for the full schema), so a
//! scenario writes only what it changes. Unknown keys and out-of-bounds values are errors
//! that name the file, the line and column of the value (from the toml crate's spans) and
//! the key. A scenario file is at most [`MAX_SCENARIO_BYTES`] long.

mod builder;
pub mod overrides;
mod span;

pub use crate::session::judge::Acceptance;
pub use builder::Builder;

use std::io::Read;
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
use crate::control::controller::LawKind;
use crate::control::open_loop::OpenLoopConfig;
use crate::control::policy::PolicyParams;
use crate::control::supervisor::SupervisorConfig;
use crate::runtime::exec::ExecConfig;

/// The built-in scenarios, by name.
const BUILTINS: &[(&str, &str)] = &[
    ("bottle", include_str!("../../../hil/scenarios/bottle.toml")),
    ("slide", include_str!("../../../hil/scenarios/slide.toml")),
    ("step", include_str!("../../../hil/scenarios/step.toml")),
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
    /// The controller's command source (`law`) and its F/T and arm clients (base id, tare,
    /// command rate, timeouts).
    pub controller: ControllerConfig,
    /// The twist steps `[controller] law = "open_loop"` commands (none by default).
    pub open_loop: OpenLoopConfig,
    /// The safety supervisor (F/T timeout, overload limits, arm timeout).
    pub supervisor: SupervisorConfig,
    /// The in-process virtual bus.
    pub bus: BusParams,
    /// Pass/fail criteria.
    pub acceptance: Acceptance,
    /// Faults injected into the run (`[[faults]]`, none by default), each with what it must
    /// lead to: see [`firmware_sim::fault`] and `hil/scenarios/README.md`.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub faults: Vec<firmware_sim::fault::FaultSpec>,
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
            open_loop: OpenLoopConfig::default(),
            supervisor: SupervisorConfig::default(),
            bus: BusParams::default(),
            acceptance: Acceptance::default(),
            faults: Vec::new(),
        }
    }
}

/// The largest scenario file [`Scenario::load`] reads: 4 MiB. A scenario is a few kilobytes
/// of TOML; anything this long is the wrong file (a recording, a device such as `/dev/zero`,
/// a pipe that never ends), refused before it can fill the memory.
pub const MAX_SCENARIO_BYTES: u64 = 4 * 1024 * 1024;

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
    /// The file is longer than [`MAX_SCENARIO_BYTES`].
    #[error(
        "{path}: {} than a scenario file may be ({limit} bytes, 4 MiB): a scenario is a few \
         kilobytes of TOML, so check that this is the scenario and not a recording, a device \
         or an endless pipe",
        size.map_or("longer".to_string(), |n| format!("{n} bytes, longer"))
    )]
    TooLarge {
        /// The path given.
        path: String,
        /// The file's size when the file system says it (a regular file); `None` for a
        /// device or a pipe, read up to the limit.
        size: Option<u64>,
        /// [`MAX_SCENARIO_BYTES`].
        limit: u64,
    },
    /// Not valid TOML, an unknown key or a value of the wrong type.
    #[error("{}: {message}", place(origin, *line, *column))]
    Parse {
        /// File path or `builtin:NAME`.
        origin: String,
        /// 1-based line (0 when unknown).
        line: usize,
        /// 1-based column in characters (0 when unknown).
        column: usize,
        /// What the TOML reader said, after the key it is about when the reader's position
        /// names one.
        message: String,
    },
    /// A value out of its bounds, or an inconsistent combination.
    #[error("{}: {key}: {message}", place(origin, *line, *column))]
    Invalid {
        /// File path or `builtin:NAME`.
        origin: String,
        /// 1-based line of the value (or of its table when the key is a default; 0 when
        /// unknown).
        line: usize,
        /// 1-based column in characters of the value (0 when unknown).
        column: usize,
        /// Dotted key, e.g. `contact.stiffness_n_per_m` (array indices are in the message).
        key: String,
        /// What is wrong and what is allowed.
        message: String,
    },
    /// Neither a built-in name nor an existing file.
    #[error("no scenario named '{0}': give a built-in name ({names}) or a path to a .toml file", names = builtin_names().join(", "))]
    Unknown(String),
}

/// `origin:line:column`, as compilers write a position, leaving out what is unknown.
fn place(origin: &str, line: usize, column: usize) -> String {
    match (line, column) {
        (0, _) => origin.to_string(),
        (l, 0) => format!("{origin}:{l}"),
        (l, c) => format!("{origin}:{l}:{c}"),
    }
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

    /// Reads a scenario file, refusing one longer than [`MAX_SCENARIO_BYTES`] (read with a
    /// bounded reader, so a device or a pipe is safe too).
    pub fn load(path: &Path) -> Result<LoadedScenario, ScenarioError> {
        let text = read_bounded(path, MAX_SCENARIO_BYTES)?;
        Scenario::from_toml_str(&text, &path.display().to_string())
    }

    /// Parses and validates scenario text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<LoadedScenario, ScenarioError> {
        let scenario: Scenario = toml::from_str(text).map_err(|e| parse_error(text, origin, &e))?;
        scenario
            .check_array_lengths(text)
            .and_then(|()| scenario.validate())
            .map_err(|problem| problem.place(text, origin))?;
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

    /// Every bound and every consistency rule, in file order (the first problem is reported).
    fn validate(&self) -> Result<(), Problem> {
        self.check_identity()?;
        self.check_start()?;
        self.check_plant()?;
        self.check_control()?;
        self.check_open_loop()?;
        self.check_bus_and_acceptance()?;
        self.check_faults()?;
        self.check_start_pose()
    }

    /// Every `[[faults]]` entry: its own bounds and keys, a start within the run, and a
    /// supervisor fault name that exists.
    fn check_faults(&self) -> Result<(), Problem> {
        let s = &self.sensor;
        let noise_free = s
            .noise_std_force_n
            .iter()
            .chain(&s.noise_std_torque_nm)
            .all(|&x| x == 0.0);
        if self.supervisor.ft_frozen_samples > 0 && noise_free {
            return Err(Problem::new(
                "supervisor.ft_frozen_samples",
                "the [sensor] has no noise (noise_std_force_n and noise_std_torque_nm all 0), so \
                 its readings repeat bit for bit at rest as only a frozen sensor's do: set \
                 ft_frozen_samples = 0 with a noise-free sensor",
            ));
        }
        let ft300 = self.controller.sensor == crate::control::controller::FtSensorKind::Ft300;
        for (i, f) in self.faults.iter().enumerate() {
            let at = |key: &str, message: String| {
                Problem::new(
                    format!("faults[{i}].{key}"),
                    format!("fault {}: {message}", i + 1),
                )
            };
            f.validate(ft300).map_err(|e| at(e.key, e.message))?;
            if f.on.is_none() && f.at_s.unwrap_or(0.0) >= self.duration_s {
                return Err(at(
                    "at_s",
                    format!(
                        "starts at {} s, at or after the end of the run ({} s)",
                        f.at_s.unwrap_or(0.0),
                        self.duration_s
                    ),
                ));
            }
            if let Some(name) = &f.expect_fault {
                if crate::control::supervisor::FaultCause::from_key(name).is_none() {
                    let names: Vec<&str> = crate::control::supervisor::FaultCause::ALL
                        .iter()
                        .map(|c| c.key())
                        .collect();
                    return Err(at(
                        "expect_fault",
                        format!(
                            "no supervisor fault is named '{name}': use one of {}",
                            names.join(", ")
                        ),
                    ));
                }
            }
        }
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

/// Reads at most `limit` bytes of `path` as UTF-8 text; a longer file is an error, found
/// from its size when the file system knows it, else by reading one byte past the limit.
fn read_bounded(path: &Path, limit: u64) -> Result<String, ScenarioError> {
    let shown = path.display().to_string();
    let io = |source| ScenarioError::Io {
        path: shown.clone(),
        source,
    };
    let too_large = |size| ScenarioError::TooLarge {
        path: shown.clone(),
        size,
        limit,
    };
    let file = std::fs::File::open(path).map_err(io)?;
    if let Ok(meta) = file.metadata() {
        if meta.is_file() && meta.len() > limit {
            return Err(too_large(Some(meta.len())));
        }
    }
    let mut bytes = Vec::new();
    file.take(limit.saturating_add(1))
        .read_to_end(&mut bytes)
        .map_err(io)?;
    if bytes.len() as u64 > limit {
        return Err(too_large(None));
    }
    String::from_utf8(bytes).map_err(|e| {
        io(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("not UTF-8 text ({e}); a scenario is a TOML file"),
        ))
    })
}

/// The TOML reader's error placed in the file, with the key it is about when the reader's
/// span is a key's or a value's, and a plain range for integers out of range.
fn parse_error(text: &str, origin: &str, e: &toml::de::Error) -> ScenarioError {
    let reader = e.message().trim();
    let (location, message) = match e.span() {
        None => (span::Location::default(), reader.to_string()),
        Some(s) => {
            let literal = text.get(s.clone()).unwrap_or("");
            let message = explain_integer(reader, literal).unwrap_or_else(|| reader.to_string());
            let message = match span::Document::parse(text).path_at(s.clone()) {
                Some(steps) => format!("{}: {message}", span::path_of(&steps)),
                None => message,
            };
            (span::Location::of_offset(text, s.start), message)
        }
    };
    ScenarioError::Parse {
        origin: origin.to_string(),
        line: location.line,
        column: location.column,
        message: escape_controls(&message),
    }
}

/// For the reader's "expected u64" (and the other unsigned integers): what is allowed, as a
/// range, instead of the reader's type names (`i128`, `u64`).
fn explain_integer(reader: &str, literal: &str) -> Option<String> {
    let expected = reader.rsplit_once("expected ")?.1.trim();
    let max = match expected {
        "u8" => u64::from(u8::MAX),
        "u16" => u64::from(u16::MAX),
        "u32" => u64::from(u32::MAX),
        "u64" => u64::MAX,
        "usize" => usize::MAX as u64,
        _ => return None,
    };
    let mut shown: String = literal.chars().take(40).collect();
    if shown.len() < literal.len() {
        shown.push_str("...");
    }
    Some(format!(
        "{shown} is not allowed: expected a whole number in 0..={max}; write one in that \
         range, or remove the key to use the default"
    ))
}

/// `s` with every control character escaped (`\u{1b}`, `\0`...), so that text from a file
/// never reaches a terminal raw; newlines and tabs stay.
fn escape_controls(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        if c.is_control() && c != '\n' && c != '\t' {
            out.extend(c.escape_default());
        } else {
            out.push(c);
        }
    }
    out
}

/// A number as an error message shows it: shortest round-trip digits, in exponent form when
/// it is very large or very small (`1e300`, not 301 digits).
fn num(v: f64) -> String {
    let a = v.abs();
    if a.is_finite() && a != 0.0 && !(1e-5..1e15).contains(&a) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

/// `v` to six decimals, so that a limit set in degrees and kept in radians reads as it was
/// set (`50`, not `50.00000000000001`).
fn rounded(v: f64) -> f64 {
    (v * 1e6).round() / 1e6
}

/// A library's message with `value` as [`num`] writes it (the libraries print `{}`, which
/// writes every digit of a huge number).
fn shorten(message: String, value: f64) -> String {
    let (long, short) = (format!("{value}"), num(value));
    if long == short {
        message
    } else {
        message.replace(&long, &short)
    }
}

/// A check that failed, before it is placed in the file: the path of the offending value
/// (`start.tilt_deg[1]`, array indices included) and what is wrong.
#[derive(Debug)]
struct Problem {
    path: String,
    message: String,
}

impl Problem {
    fn new(path: impl Into<String>, message: impl Into<String>) -> Problem {
        Problem {
            path: path.into(),
            message: message.into(),
        }
    }

    /// `field`'s value in `table`, for a library error that names its field (with or
    /// without the table in front).
    fn field(table: &str, field: &str, message: impl Into<String>) -> Problem {
        let field = field
            .strip_prefix(table)
            .and_then(|f| f.strip_prefix('.'))
            .unwrap_or(field);
        Problem::new(format!("{table}.{field}"), message)
    }

    /// The error naming the file, the line and column of the value and its key.
    fn place(self, text: &str, origin: &str) -> ScenarioError {
        let steps = span::parse_path(&self.path);
        let at = span::Document::parse(text).locate(&steps);
        ScenarioError::Invalid {
            origin: origin.to_string(),
            line: at.line,
            column: at.column,
            key: span::key_of(&steps),
            message: escape_controls(&self.message),
        }
    }
}

/// `key` (or element `index` of it) must lie in `[lo, hi]`.
fn in_range(key: &str, index: Option<usize>, v: f64, lo: f64, hi: f64) -> Result<(), Problem> {
    if v.is_finite() && v >= lo && v <= hi {
        return Ok(());
    }
    let (path, element) = match index {
        Some(i) => (format!("{key}[{i}]"), format!(" (element [{i}])")),
        None => (key.to_string(), String::new()),
    };
    Err(Problem::new(
        path,
        format!(
            "{}{element} is out of bounds: expected a value in [{}, {}]",
            num(v),
            num(lo),
            num(hi)
        ),
    ))
}

/// Each check of [`Scenario::validate`], one table or concern each; library errors are mapped
/// to the scenario's own keys.
impl Scenario {
    /// serde fills a fixed-size array (`tilt_deg: [f64; 2]`) from the first elements of a
    /// longer TOML array and drops the rest without a word: every array written in `text`
    /// must have as many elements as the scenario holds there.
    fn check_array_lengths(&self, text: &str) -> Result<(), Problem> {
        // A scenario TOML cannot hold (a seed above i64::MAX) is left to the other checks.
        let Ok(held) = toml::Value::try_from(self) else {
            return Ok(());
        };
        for (steps, written) in span::Document::parse(text).arrays() {
            let mut at = Some(&held);
            for step in &steps {
                at = at.and_then(|v| match step {
                    span::Step::Key(k) => v.as_table().and_then(|t| t.get(k)),
                    span::Step::Index(i) => v.as_array().and_then(|a| a.get(*i)),
                });
            }
            let Some(expected) = at.and_then(toml::Value::as_array).map(Vec::len) else {
                continue;
            };
            if written > expected {
                let mut extra = steps.clone();
                extra.push(span::Step::Index(expected));
                return Err(Problem::new(
                    span::path_of(&extra),
                    format!(
                        "{written} elements where {expected} are expected (element [{expected}] \
                         and after would be ignored); remove the extra ones"
                    ),
                ));
            }
        }
        Ok(())
    }

    fn check_identity(&self) -> Result<(), Problem> {
        let ok = !self.name.is_empty()
            && self
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
        if !ok {
            return Err(Problem::new(
                "name",
                format!(
                    "{:?} must be non-empty letters, digits, '-' or '_'",
                    self.name
                ),
            ));
        }
        in_range("duration_s", None, self.duration_s, 1e-3, 3600.0)
    }

    fn check_start(&self) -> Result<(), Problem> {
        for (i, t) in self.start.tilt_deg.iter().enumerate() {
            in_range("start.tilt_deg", Some(i), *t, -45.0, 45.0)?;
        }
        for (i, o) in self.start.offset_m.iter().enumerate() {
            in_range("start.offset_m", Some(i), *o, -0.2, 0.2)?;
        }
        for (i, q) in self.start.q0_deg.iter().flatten().enumerate() {
            in_range("start.q0_deg", Some(i), *q, -720.0, 720.0)?;
        }
        if self.arm.q0_rad != firmware::Config::default().q0_rad {
            return Err(Problem::new(
                "arm.q0_rad",
                "the initial joint angles come from [start]: use start.tilt_deg / \
                 start.offset_m or start.q0_deg",
            ));
        }
        Ok(())
    }

    /// The device side: surface, contact, sensor, arm firmware.
    fn check_plant(&self) -> Result<(), Problem> {
        use firmware_sim::plant::surface::{Error as SurfaceError, Surface};
        Surface::from_config(&self.surface).map_err(|e| match &e {
            SurfaceError::OutOfRange { field, value, .. }
            | SurfaceError::NonFinitePose { field, value } => {
                Problem::field("surface", field, shorten(e.to_string(), *value))
            }
            _ => Problem::new("surface", e.to_string()),
        })?;
        self.contact.validate().map_err(|e| match &e {
            contact::Error::OutOfRange { field, value, .. }
            | contact::Error::NotPassive { field, value, .. } => {
                Problem::field("contact", field, shorten(e.to_string(), *value))
            }
            _ => Problem::new("contact", e.to_string()),
        })?;
        self.sensor.validate().map_err(|e| match &e {
            sensor::ConfigError::OutOfBounds { field, .. } => {
                Problem::field("sensor", field, e.to_string())
            }
            _ => Problem::new("sensor", e.to_string()),
        })?;
        // The start pose is checked against the joint limits once it is solved.
        let mut arm = self.arm.clone();
        arm.q0_rad = MICO_READY_Q;
        arm.validate().map_err(|e| match &e {
            firmware::ConfigError::OutOfBounds { field, value, .. } => {
                Problem::field("arm", field, shorten(e.to_string(), *value))
            }
            #[allow(unreachable_patterns)]
            _ => Problem::new("arm", e.to_string()),
        })
    }

    /// The bench side: policy, executor, controller clients, supervisor.
    fn check_control(&self) -> Result<(), Problem> {
        use crate::control::clients::netcanoem::FtClientError;
        use crate::control::policy::PolicyError;
        use crate::control::supervisor::SupervisorError;
        use crate::runtime::exec::ExecConfigError;
        self.policy.validate().map_err(|e| match &e {
            PolicyError::InvalidParameter { name, value, .. } => {
                Problem::field("policy", name, shorten(e.to_string(), *value))
            }
            #[allow(unreachable_patterns)]
            _ => Problem::new("policy", e.to_string()),
        })?;
        self.executor.validate().map_err(|e| match &e {
            ExecConfigError::InvalidConfig { field, .. } => {
                Problem::field("executor", field, e.to_string())
            }
            _ => Problem::new("executor", e.to_string()),
        })?;
        self.controller.ft.validate().map_err(|e| match &e {
            FtClientError::InvalidConfig { field, .. } => {
                Problem::field("controller.ft", field, e.to_string())
            }
            _ => Problem::new("controller.ft", e.to_string()),
        })?;
        let period = core::time::Duration::from_micros(self.executor.period_us);
        self.controller
            .arm
            .validate(period)
            .map_err(|e| arm_client_problem(&e))?;
        self.supervisor.validate().map_err(|e| match &e {
            SupervisorError::OutOfBounds { field, value, .. } => {
                Problem::field("supervisor", field, shorten(e.to_string(), *value))
            }
            #[allow(unreachable_patterns)]
            _ => Problem::new("supervisor", e.to_string()),
        })?;
        // A start-up tare over no samples (the client the scenario reads).
        let (table, samples, at_start) = match self.controller.sensor {
            crate::control::controller::FtSensorKind::Ft300 => (
                "controller.ft300",
                self.controller.ft300.tare_samples,
                self.controller.ft300.tare_at_start,
            ),
            _ => (
                "controller.ft",
                self.controller.ft.tare_samples,
                self.controller.ft.tare_at_start,
            ),
        };
        if at_start && samples == 0 {
            return Err(Problem::new(
                format!("{table}.tare_samples"),
                "0 with tare_at_start = true: the start-up tare would average no samples; set \
                 tare_samples to 1 or more, or tare_at_start = false",
            ));
        }
        Ok(())
    }

    /// The command source: an open-loop law needs steps, steps need the open-loop law, and
    /// each step must lie within the run and the arm's Cartesian speed limits.
    fn check_open_loop(&self) -> Result<(), Problem> {
        use crate::control::open_loop::{OpenLoopError, ScheduleLimits};
        match (self.controller.law, self.open_loop.steps.is_empty()) {
            (LawKind::OpenLoop, true) => {
                return Err(Problem::new(
                    "controller.law",
                    "\"open_loop\" needs at least one step: add [[open_loop.steps]] tables with \
                     axis, start_s, duration_s and value",
                ));
            }
            (LawKind::GraspPolicy, false) => {
                return Err(Problem::new(
                    "open_loop.steps",
                    "steps are given, but controller.law is \"grasp_policy\" (the default), \
                     which does not run them: set law = \"open_loop\" in [controller], or \
                     remove the steps",
                ));
            }
            _ => {}
        }
        let limits = ScheduleLimits {
            run_s: self.duration_s,
            linear_mps: self.arm.linear_speed_limit_mps,
            angular_radps: self.arm.angular_speed_limit_radps,
        };
        self.open_loop.validate(&limits).map_err(|e| match &e {
            OpenLoopError::OutOfBounds {
                index,
                field,
                value,
                reason,
            } => Problem::new(
                format!("open_loop.steps[{index}].{field}"),
                format!("{} (step [{index}]) {reason}", num(*value)),
            ),
            OpenLoopError::Overlap { index, .. } => {
                Problem::new(format!("open_loop.steps[{index}].start_s"), e.to_string())
            }
            _ => Problem::new("open_loop.steps", e.to_string()),
        })
    }

    fn check_bus_and_acceptance(&self) -> Result<(), Problem> {
        let b = &self.bus;
        in_range(
            "bus.latency_ticks",
            None,
            f64::from(b.latency_ticks),
            0.0,
            100.0,
        )?;
        in_range(
            "bus.queue_capacity",
            None,
            b.queue_capacity as f64,
            8.0,
            65536.0,
        )?;
        let a = &self.acceptance;
        in_range(
            "acceptance.aligned_below_deg",
            None,
            a.aligned_below_deg,
            0.0,
            90.0,
        )?;
        for (k, v) in [
            ("contact_within_s", a.contact_within_s),
            ("aligned_within_s", a.aligned_within_s),
            ("final_torque_below_nm", a.final_torque_below_nm),
            ("final_fz_error_below", a.final_fz_error_below),
            ("settled_force_pp_n", a.settled_force_pp_n),
            ("settled_linear_pp_mps", a.settled_linear_pp_mps),
            ("settled_angular_pp_radps", a.settled_angular_pp_radps),
            ("max_vy_while_gated_mps", a.max_vy_while_gated_mps),
            ("max_y_travel_while_gated_m", a.max_y_travel_while_gated_m),
            ("min_y_travel_m", a.min_y_travel_m),
            ("min_y_travel_after_reopen_m", a.min_y_travel_after_reopen_m),
        ] {
            if let Some(v) = v {
                in_range(&format!("acceptance.{k}"), None, v, 0.0, 1e6)?;
            }
        }
        if let Some(h) = a.hold_window_s {
            if !(h.is_finite()
                && h >= crate::session::summary::HOLD_BLOCK_S
                && h < self.duration_s
                && h <= 600.0)
            {
                return Err(Problem::new(
                    "acceptance.hold_window_s",
                    format!(
                        "{h} is not a hold window of this run: give a length in seconds of at \
                         least {} and below duration_s ({}), at most 600",
                        crate::session::summary::HOLD_BLOCK_S,
                        self.duration_s
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The start pose must be reachable, and its joint angles within the arm's limits (the
    /// firmware's own check, whose `q0_rad` is the scenario's `start`).
    fn check_start_pose(&self) -> Result<(), Problem> {
        let q0 = self.initial_q().map_err(|m| Problem::new("start", m))?;
        let mut arm = self.arm.clone();
        arm.q0_rad = q0;
        arm.validate().map_err(|e| self.start_joint_problem(&e))
    }

    /// A joint limit the start pose breaks, said of `start.q0_deg[i]` (or of `start` when
    /// the angles come from the tilt and offset) in degrees.
    fn start_joint_problem(&self, e: &firmware::ConfigError) -> Problem {
        #[allow(unreachable_patterns)]
        let (field, value) = match e {
            firmware::ConfigError::OutOfBounds { field, value, .. } => (field.as_str(), *value),
            _ => return Problem::new("start", e.to_string()),
        };
        let Some(i) = field
            .strip_prefix("q0_rad[")
            .and_then(|r| r.strip_suffix(']'))
            .and_then(|n| n.parse::<usize>().ok())
        else {
            return Problem::new("start", e.to_string());
        };
        let limits = match i {
            1 => Some(self.arm.joint2_limits_rad),
            2 => Some(self.arm.joint3_limits_rad),
            _ => None,
        };
        let within = limits.map_or(String::new(), |[lo, hi]| {
            format!(
                " [{}, {}] deg (arm.joint{}_limits_rad)",
                num(rounded(lo.to_degrees())),
                num(rounded(hi.to_degrees())),
                i + 1
            )
        });
        match self.start.q0_deg {
            Some(q) => Problem::new(
                format!("start.q0_deg[{i}]"),
                format!(
                    "{} (element [{i}]) puts joint {} outside its position limits{within}; \
                     give an angle within them",
                    num(q[i]),
                    i + 1
                ),
            ),
            None => Problem::new(
                "start",
                format!(
                    "the start pose needs joint {} at {} deg, outside its position \
                     limits{within}; change start.tilt_deg or start.offset_m, or give \
                     start.q0_deg",
                    i + 1,
                    num(value.to_degrees())
                ),
            ),
        }
    }
}

/// The arm client's errors, said of `[controller.arm]` (its own text names a table that
/// scenarios do not have).
fn arm_client_problem(e: &crate::control::clients::arm::ClientError) -> Problem {
    use crate::control::clients::arm::ClientError;
    match e {
        ClientError::OutOfBounds {
            field: "base_period",
            ..
        } => Problem::new(
            "executor.period_us",
            format!("the executor's period must be above zero for the arm client: {e}"),
        ),
        ClientError::OutOfBounds {
            field,
            value,
            bounds,
        } => Problem::field(
            "controller.arm",
            field,
            format!(
                "{} is out of bounds: expected {bounds}; fix it in the [controller.arm] table",
                num(*value)
            ),
        ),
        ClientError::RateNotDivisor { rate_hz, .. } => Problem::new(
            "controller.arm.command_rate_hz",
            shorten(e.to_string(), *rate_hz),
        ),
        _ => Problem::new("controller.arm", e.to_string()),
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
            (
                "name = \"t\"\n[contact]\nstatic_friction_coefficient = 0.5\n\
                 bristle_damping_n_s_per_m = 8.0\n",
                "contact.bristle_damping_n_s_per_m",
                4,
            ),
            (
                "name = \"t\"\n[contact]\nfriction_coefficient = 0.3\n\
                 static_friction_coefficient = 0.1\n",
                "contact.static_friction_coefficient",
                4,
            ),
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

    /// (scenario text, dotted key, line, column) of the value an error must point at, for
    /// layouts a line-by-line search got wrong: keys inside multi-line strings, inline and
    /// multi-line inline tables, dotted keys at the top level, array elements on their own
    /// line, and the same key name in two tables.
    #[test]
    fn errors_point_at_the_exact_line_and_column_of_the_value() {
        let cases: &[(&str, &str, usize, usize)] = &[
            (
                "name = \"t\"\ncontact.stiffness_n_per_m = -5\n",
                "contact.stiffness_n_per_m",
                2,
                29,
            ),
            (
                "name = \"t\"\ncontact = { model = \"physical\", stiffness_n_per_m = -5 }\n",
                "contact.stiffness_n_per_m",
                2,
                53,
            ),
            (
                "name = \"t\"\ncontact = {\n  model = \"physical\",\n  stiffness_n_per_m = -5,\n}\n",
                "contact.stiffness_n_per_m",
                4,
                23,
            ),
            (
                "description = \"\"\"\n[contact]\nstiffness_n_per_m = 3000\n\"\"\"\n\
                 name = \"t\"\n[policy]\nalpha = 0.5\n[contact]\nstiffness_n_per_m = -5\n",
                "contact.stiffness_n_per_m",
                9,
                21,
            ),
            (
                "name = \"t\"\n[start]\ntilt_deg = [\n  0.0,\n  80.0,\n]\n",
                "start.tilt_deg",
                5,
                3,
            ),
            (
                "name = \"t\"\n[start]\noffset_m = [0.0, 0.0, 0.0]\n\
                 [controller.ft.sensor_to_tool]\noffset_m = [0.0, 0.0, 5.0]\n",
                "controller.ft.sensor_to_tool.offset_m",
                5,
                12,
            ),
            (
                "name = \"t\"\n[controller.ft]\nsensor_to_tool = { offset_m = [0, 0, 5] }\n\
                 [start]\noffset_m = [0.0, 0.0, 0.0]\n",
                "controller.ft.sensor_to_tool.offset_m",
                3,
                31,
            ),
            (
                "name = \"t\"\n[controller.arm]\nstatus_timeout_s = 0.05\ncommand_rate_hz = 5000\n",
                "controller.arm.command_rate_hz",
                4,
                19,
            ),
            (
                "name = \"t\"\ncontroller.arm.command_rate_hz = 5000\n",
                "controller.arm.command_rate_hz",
                2,
                34,
            ),
            (
                "name = \"t\"\n[surface]\nshape = { type = \"sphere\", radius_m = -1.0 }\n",
                "surface.shape.radius_m",
                3,
                39,
            ),
            (
                "name = \"t\"\n[start]\nq0_deg = [0, 200, 0, 0, 0, 0]\n",
                "start.q0_deg",
                3,
                19,
            ),
        ];
        for (text, key, line, column) in cases {
            match Scenario::from_toml_str(text, "x.toml") {
                Err(ScenarioError::Invalid {
                    key: k,
                    line: l,
                    column: c,
                    ..
                }) => assert_eq!((k.as_str(), l, c), (*key, *line, *column), "{text}"),
                other => panic!("{text}: expected an Invalid error for {key}, got {other:?}"),
            }
        }
    }

    #[test]
    fn arrays_longer_than_the_scenario_holds_are_refused_at_the_first_extra_element() {
        let cases: &[(&str, &str, usize, usize)] = &[
            (
                "name = \"t\"\n[start]\ntilt_deg = [0.0, 0.0, 30.0]\n",
                "start.tilt_deg",
                3,
                23,
            ),
            (
                "name = \"t\"\nstart = { offset_m = [0, 0, 0, 0] }\n",
                "start.offset_m",
                2,
                32,
            ),
            (
                "name = \"t\"\n[surface]\npose = { position_m = [\n  0.5,\n  0.0,\n  0.1,\n  9.0,\n] }\n",
                "surface.pose.position_m",
                7,
                3,
            ),
        ];
        for (text, key, line, column) in cases {
            match Scenario::from_toml_str(text, "x.toml") {
                Err(ScenarioError::Invalid {
                    key: k,
                    line: l,
                    column: c,
                    message,
                    ..
                }) => {
                    assert_eq!((k.as_str(), l, c), (*key, *line, *column), "{text}");
                    assert!(message.contains("remove the extra ones"), "{message}");
                }
                other => panic!("{text}: expected an Invalid error for {key}, got {other:?}"),
            }
        }
        // The built-in scenarios write every array at its length.
        for name in builtin_names() {
            Scenario::resolve(name).unwrap();
        }
    }

    #[test]
    fn type_errors_name_the_key_and_the_allowed_range() {
        let cases: &[(&str, &str, usize, &[&str])] = &[
            (
                "name = \"t\"\nseed = -1\n",
                "x.toml:2:8: seed: -1 ",
                2,
                &["0..=18446744073709551615", "remove the key"],
            ),
            (
                "name = \"t\"\nseed = 18446744073709551616\n",
                "x.toml:2:8: seed: 18446744073709551616 ",
                2,
                &["0..=18446744073709551615"],
            ),
            (
                "[bus]\nlatency_ticks = 1.5\n",
                "x.toml:2:17: bus.latency_ticks: 1.5 ",
                2,
                &["0..=4294967295"],
            ),
            (
                "contact = { stifness_n_per_m = 5 }\n",
                "x.toml:1:13: contact.stifness_n_per_m: unknown field",
                1,
                &[],
            ),
            (
                "[start]\ntilt_deg = [0.0, \"a\"]\n",
                "x.toml:2:18: start.tilt_deg[1]: invalid type",
                2,
                &[],
            ),
        ];
        for (text, starts, line, contains) in cases {
            let e = Scenario::from_toml_str(text, "x.toml").unwrap_err();
            assert!(
                matches!(e, ScenarioError::Parse { line: l, .. } if l == *line),
                "{e:?}"
            );
            let e = e.to_string();
            assert!(e.starts_with(starts), "{text}: {e}");
            assert!(!e.contains("i128") && !e.contains("u64"), "{e}");
            for c in *contains {
                assert!(e.contains(c), "{text}: {e}");
            }
        }
    }

    #[test]
    fn huge_numbers_are_printed_short() {
        for text in [
            "name = \"t\"\nduration_s = 1e300\n",
            "name = \"t\"\n[contact]\nstiffness_n_per_m = 1e300\n",
            "name = \"t\"\n[policy]\nalpha = 1e300\n",
            "name = \"t\"\n[controller.arm]\ncommand_rate_hz = 1e300\n",
            "name = \"t\"\n[supervisor]\nforce_limit_n = -1e300\n",
            "name = \"t\"\n[arm]\ndsp_period_s = 1e300\n",
        ] {
            let e = Scenario::from_toml_str(text, "x.toml")
                .unwrap_err()
                .to_string();
            assert!(e.contains("1e300"), "{text}: {e}");
            assert!(!e.contains("0000000000"), "{text}: {e}");
        }
    }

    #[test]
    fn the_arm_client_is_named_by_its_scenario_table() {
        let text = "name = \"t\"\n[controller.arm]\ncommand_rate_hz = 5000\n";
        let e = Scenario::from_toml_str(text, "x.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("x.toml:3:19: controller.arm.command_rate_hz: 5000 "),
            "{e}"
        );
        assert!(
            e.contains("[controller.arm]") && !e.contains("arm_client"),
            "{e}"
        );
    }

    #[test]
    fn a_start_angle_outside_a_joint_limit_is_said_of_start_q0_deg_in_degrees() {
        let text = "name = \"t\"\n[start]\nq0_deg = [0, 200, 10, 0, 0, 0]\n";
        let e = Scenario::from_toml_str(text, "x.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("x.toml:3:19: start.q0_deg: 10 (element [2])"),
            "{e}"
        );
        assert!(e.contains("joint 3") && e.contains("[35, 325] deg"), "{e}");
        assert!(!e.contains("q0_rad") && !e.contains("rad]"), "{e}");
    }

    #[test]
    fn control_characters_in_the_name_are_escaped() {
        let text = "name = \"t\\u0000x\\u001b[31m\"\n";
        let e = Scenario::from_toml_str(text, "x.toml")
            .unwrap_err()
            .to_string();
        assert!(!e.chars().any(char::is_control), "{e:?}");
        assert!(e.contains(r"\0") && e.contains(r"\u{1b}[31m"), "{e}");
    }

    #[test]
    fn scenario_files_above_the_limit_are_refused_naming_file_and_limit() {
        let dir = std::env::temp_dir().join(format!("hilbench-scenario-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let big = dir.join("big.toml");
        let mut text = String::from("name = \"big\"\n");
        while text.len() <= 5_000_000 {
            text.push_str("# padding padding padding padding padding padding padding\n");
        }
        std::fs::write(&big, &text).unwrap();
        let mut cases = vec![(big.clone(), Some(text.len() as u64))];
        if cfg!(unix) {
            cases.push((std::path::PathBuf::from("/dev/zero"), None));
        }
        for (path, size) in cases {
            match Scenario::load(&path) {
                Err(e @ ScenarioError::TooLarge { .. }) => {
                    let ScenarioError::TooLarge { size: s, limit, .. } = &e else {
                        unreachable!()
                    };
                    assert_eq!((*s, *limit), (size, MAX_SCENARIO_BYTES));
                    let m = e.to_string();
                    assert!(m.starts_with(&format!("{}: ", path.display())), "{m}");
                    assert!(m.contains("4194304 bytes, 4 MiB"), "{m}");
                }
                other => panic!("{}: {other:?}", path.display()),
            }
        }
        // At the limit exactly, the file is read (and here is valid TOML).
        text.truncate(MAX_SCENARIO_BYTES as usize - 1);
        text.push('\n');
        std::fs::write(&big, &text).unwrap();
        let r = Scenario::load(&big);
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(r.unwrap().scenario.name, "big");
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
    fn open_loop_steps_are_checked_and_placed_at_their_key() {
        let head = "name = \"t\"\nduration_s = 3.0\n[controller]\nlaw = \"open_loop\"\n";
        let step = |body: &str| format!("[[open_loop.steps]]\n{body}\n");
        let good = "axis = \"vx\"\nstart_s = 0.5\nduration_s = 0.5\nvalue = 0.02";
        let cases: &[(String, &str, usize, &str)] = &[
            (
                format!(
                    "{head}{}{}",
                    step(good),
                    step("axis = \"wz\"\nstart_s = 1.0\nduration_s = 0.5\nvalue = 2.0")
                ),
                "open_loop.steps.value",
                14,
                "2 (step [1]) is out of bounds",
            ),
            (
                format!(
                    "{head}{}",
                    step("axis = \"vy\"\nstart_s = 2.8\nduration_s = 0.5\nvalue = 0.01")
                ),
                "open_loop.steps.duration_s",
                8,
                "ends by the end of the run",
            ),
            (
                format!(
                    "{head}{}{}",
                    step(good),
                    step("axis = \"vx\"\nstart_s = 0.7\nduration_s = 0.5\nvalue = 0.01")
                ),
                "open_loop.steps.start_s",
                12,
                "same axis",
            ),
            (
                head.to_string(),
                "controller.law",
                4,
                "needs at least one step",
            ),
            (
                format!("name = \"t\"\n{}", step(good)),
                "open_loop.steps",
                2,
                "law = \"open_loop\"",
            ),
        ];
        for (text, key, line, says) in cases {
            match Scenario::from_toml_str(text, "x.toml") {
                Err(ScenarioError::Invalid {
                    key: k,
                    line: l,
                    message,
                    ..
                }) => {
                    assert_eq!((k.as_str(), l), (*key, *line), "{text}");
                    assert!(message.contains(says), "{message}");
                }
                other => panic!("{text}: expected an Invalid error for {key}, got {other:?}"),
            }
        }
        let e = Scenario::from_toml_str(
            &format!(
                "{head}{}",
                step("axis = \"vw\"\nstart_s = 0.5\nduration_s = 0.5\nvalue = 0.02")
            ),
            "x.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.starts_with("x.toml:6:8: open_loop.steps[0].axis: "),
            "{e}"
        );
        assert!(e.contains("vx"), "the allowed axes are named: {e}");
    }

    #[test]
    fn the_step_scenario_steps_every_axis_in_free_space() {
        use crate::control::open_loop::Axis;
        let s = Scenario::resolve("step").unwrap().scenario;
        assert_eq!(s.controller.law, LawKind::OpenLoop);
        let axes: Vec<Axis> = s.open_loop.steps.iter().map(|st| st.axis).collect();
        assert_eq!(axes, Axis::ALL.to_vec());
        for st in &s.open_loop.steps {
            let limit = if st.axis.is_linear() {
                s.arm.linear_speed_limit_mps
            } else {
                s.arm.angular_speed_limit_radps
            };
            assert!(
                st.value.abs() <= 0.25 * limit,
                "{st:?}: well inside the limit"
            );
            // Settled: ten time constants and the DSP hold, up and down.
            let settle = 10.0 * s.arm.velocity_time_constant_s + s.arm.dsp_period_s;
            assert!(st.duration_s >= settle, "{st:?}");
        }
    }

    #[test]
    fn unknown_names_list_the_builtins() {
        let e = Scenario::resolve("nope").unwrap_err().to_string();
        assert!(e.contains("bottle") && e.contains("slide"), "{e}");
    }
}
