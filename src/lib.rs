//! # hilbench
//!
//! The bench side of a hardware-in-the-loop test bench for a force-controlled grasping
//! controller. The device side (the emulated F/T sensor, the Kinova Mico arm and the surface
//! they touch) is the [`firmware_sim`] crate; this crate owns the clock, the bus and the run.
//!
//! ## The layers
//!
//! Each module uses only the ones above it in this list:
//!
//! | module | what it is |
//! |---|---|
//! | [`runtime`] | the deterministic fixed-step [`Executor`], its simulated and real-time clocks, the real-time set-up of the loop thread |
//! | [`can`] | the [`CanBus`] trait, the in-process [`VirtualBus`], bus specs, the ring bridge to an I/O thread, and one module per transport: [`can::socketcan`], [`can::slcan`], [`can::cannelloni`], and [`can::serial`] byte links for the FT 300 |
//! | [`control`] | the grasping policy ([`GraspPolicy`]) and its load-time gain check, the safety [`Supervisor`], the device clients ([`control::clients`]) and the [`Controller`] that wires them together |
//! | [`record`] | the MCAP [`Recorder`], fed from the tick through a wait-free ring |
//! | [`session`] | what a run is: the in-process [`Bench`] ([`run`]), the split-process [`Emulator`] and [`session::control`], [`Scenario`] files, the [`Summary`] and its acceptance criteria |
//! | [`jitter`] | the jitter bench: how precisely the real executor keeps time on this machine |
//! | `plot` | (feature `plot`) the one plot set-up: pictures to SVG or PNG files, fonts, colours; the jitter histograms and the command line's figures use it |
//!
//! The crate root re-exports only what a user needs to run a scenario and read its report.
//!
//! ## A primer
//!
//! The controller polls a 6-axis force-torque sensor over CAN every tick, converts its strain
//! gauges to a wrench in the tool frame, and runs the policy: an admittance law in velocity
//! mode that approaches until the contact force reaches `F_dz`, turns the tool along the
//! measured misalignment torques until it lies flat on the surface, and drives it along y with
//! `F_dy` only while the lateral force is small (the gate). The resulting tool-frame twist goes
//! to the arm at 100 Hz, the rate its 10 ms DSP consumes. The supervisor turns any stale or
//! overloaded sensor data, arm fault or non-finite value into a latched fault and a zero
//! command.
//!
//! ## One tick of `hilbench run`
//!
//! ```text
//!  device task:     bus.advance -> Rig.handle_frame(requests, twists) -> Rig.handle_tick
//!                   (arm integrates, contact wrench, sensor samples) -> Rig.poll_transmit
//!  controller task: receive -> F/T client / arm client -> policy -> supervisor
//!                   -> arm client (twist) + F/T client (next request) -> transmit
//!  recording:       every frame and state -> RecordSink (SPSC ring) -> writer thread -> MCAP
//! ```
//!
//! ```
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let loaded = hilbench::Scenario::resolve("bottle")?;
//! let report = hilbench::run(&loaded, &hilbench::RunOptions::default())?;
//! assert!(report.summary.passed);
//! # Ok(())
//! # }
//! ```
#![warn(missing_docs)]

pub use firmware_sim;

pub mod can;
pub mod control;
pub mod jitter;
#[cfg(feature = "plot")]
pub mod plot;
pub mod record;
pub mod runtime;
pub mod session;

// The names a user needs to run a scenario and read its report; everything else lives in
// its layer's module.
pub use can::spec::{BusSpec, open_bus};
pub use can::virtual_bus::VirtualBus;
pub use can::{BusError, CanBus, Received};
pub use control::controller::{Controller, ControllerConfig};
pub use control::policy::{GraspPolicy, PolicyOutput, PolicyParams};
pub use control::supervisor::{Fault, FaultCause, Supervisor, SupervisorConfig};
pub use record::{Recorder, RecorderOptions};
pub use runtime::clock::{RealClock, RealClockConfig, RtSetup, SimClock};
pub use runtime::exec::{ExecConfig, Executor, OverrunPolicy};
pub use session::bench::{Bench, BenchError, RunOptions, RunReport, STOP_WINDOW_S, run};
pub use session::emulate::Emulator;
pub use session::scenario::{
    Acceptance, DEFAULT_SCENARIO, LoadedScenario, Scenario, ScenarioError, builtin_names,
};
pub use session::summary::{CriterionResult, RunCounts, Summary};
