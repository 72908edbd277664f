//! Building a scenario in Rust: the same defaults and the same validation as a TOML file,
//! without writing TOML and parsing it back.
//!
//! ```
//! use hilbench::Scenario;
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let loaded = Scenario::builder()
//!     .name("steep_bottle")
//!     .seed(7)
//!     .duration_s(6.0)
//!     .start_tilt_deg([12.0, -4.0])
//!     .edit(|s| s.contact.friction_coefficient = 0.3)
//!     .build()?;
//! assert_eq!(loaded.origin, "builder:steep_bottle");
//! // A bad value is refused by name, as in a file.
//! let err = Scenario::builder().duration_s(-1.0).build().unwrap_err();
//! assert!(err.to_string().contains("duration_s"), "{err}");
//! # Ok(())
//! # }
//! ```

use super::{Acceptance, BusParams, LoadedScenario, Scenario, ScenarioError, StartConfig};
use crate::control::controller::ControllerConfig;
use crate::control::policy::PolicyParams;
use crate::control::supervisor::SupervisorConfig;
use crate::runtime::exec::ExecConfig;
use firmware_sim::arm::firmware;
use firmware_sim::ft::sensor;
use firmware_sim::plant::{contact, surface};

/// A scenario under construction; [`Builder::build`] validates it. Start from
/// [`Scenario::builder`] (every default) or [`Builder::from_scenario`] (e.g. a built-in one).
#[derive(Debug, Clone, Default)]
pub struct Builder {
    scenario: Scenario,
}

impl Scenario {
    /// A builder with every default; see [`Builder`].
    pub fn builder() -> Builder {
        Builder::default()
    }
}

impl Builder {
    /// A builder that starts from `scenario` (e.g. `Scenario::resolve("bottle")?.scenario`).
    pub fn from_scenario(scenario: Scenario) -> Self {
        Builder { scenario }
    }

    /// The scenario's name (the default recording is `NAME.mcap`).
    pub fn name(mut self, name: impl Into<String>) -> Self {
        self.scenario.name = name.into();
        self
    }

    /// One line saying what the scenario shows.
    pub fn description(mut self, text: impl Into<String>) -> Self {
        self.scenario.description = text.into();
        self
    }

    /// The seed of every random stream of the run.
    pub fn seed(mut self, seed: u64) -> Self {
        self.scenario.seed = seed;
        self
    }

    /// The simulated duration (s).
    pub fn duration_s(mut self, duration_s: f64) -> Self {
        self.scenario.duration_s = duration_s;
        self
    }

    /// The start pose's tilt about the tool x then y axis (deg).
    pub fn start_tilt_deg(mut self, tilt_deg: [f64; 2]) -> Self {
        self.scenario.start.tilt_deg = tilt_deg;
        self
    }

    /// The whole start pose.
    pub fn start(mut self, start: StartConfig) -> Self {
        self.scenario.start = start;
        self
    }

    /// The object and its pose.
    pub fn surface(mut self, surface: surface::Config) -> Self {
        self.scenario.surface = surface;
        self
    }

    /// The contact physics.
    pub fn contact(mut self, contact: contact::Params) -> Self {
        self.scenario.contact = contact;
        self
    }

    /// The arm firmware.
    pub fn arm(mut self, arm: firmware::Config) -> Self {
        self.scenario.arm = arm;
        self
    }

    /// The F/T sensor model.
    pub fn sensor(mut self, sensor: sensor::Config) -> Self {
        self.scenario.sensor = sensor;
        self
    }

    /// The grasping policy's gains.
    pub fn policy(mut self, policy: PolicyParams) -> Self {
        self.scenario.policy = policy;
        self
    }

    /// The executor.
    pub fn executor(mut self, executor: ExecConfig) -> Self {
        self.scenario.executor = executor;
        self
    }

    /// The controller's clients.
    pub fn controller(mut self, controller: ControllerConfig) -> Self {
        self.scenario.controller = controller;
        self
    }

    /// The safety supervisor.
    pub fn supervisor(mut self, supervisor: SupervisorConfig) -> Self {
        self.scenario.supervisor = supervisor;
        self
    }

    /// The in-process virtual bus.
    pub fn bus(mut self, bus: BusParams) -> Self {
        self.scenario.bus = bus;
        self
    }

    /// The acceptance criteria.
    pub fn acceptance(mut self, acceptance: Acceptance) -> Self {
        self.scenario.acceptance = acceptance;
        self
    }

    /// Any other change, on the scenario itself.
    pub fn edit(mut self, f: impl FnOnce(&mut Scenario)) -> Self {
        f(&mut self.scenario);
        self
    }

    /// Validates the scenario exactly as a file's is validated (every bound, the gains'
    /// stability check at run time as for a file) and returns it ready to run. Its origin is
    /// `builder:NAME`; its text, recorded in the metadata, is the scenario written out as
    /// TOML ([`Scenario::to_toml`]), so `hilbench run` can reproduce it from a recording.
    pub fn build(self) -> Result<LoadedScenario, ScenarioError> {
        let origin = format!("builder:{}", self.scenario.name);
        // No source text: errors name the key, with no line.
        self.scenario
            .validate()
            .map_err(|problem| problem.place("", &origin))?;
        Ok(LoadedScenario {
            text: self.scenario.to_toml(),
            scenario: self.scenario,
            origin,
        })
    }
}
