//! Split-process operation: the virtual device and the controller in two processes, on a
//! real bus, each on the real-time clock.
//!
//! - [`Emulator`](super::emulate::Emulator) (`hilbench emulate`): the scenario's [`Rig`](firmware_sim::rig::Rig) (arm, NETCANOEM, optionally
//!   the FT 300) ticking in real time on a real bus. For SocketCAN and cannelloni it opens
//!   the same backend the controller does; for SLCAN it *is* the adapter: an
//!   [`slcan::transport::Server`](crate::can::slcan::transport::Server) on a new pseudo-terminal (`slcan:pty`) or a TCP port
//!   (`slcan-tcp:HOST:PORT`). With an FT 300 it serves the sensor's byte stream on a pty or
//!   an existing port. It runs until stopped (Ctrl-C, SIGTERM) or for `--duration`.
//! - [`control::run`](super::control::run) (`hilbench control`): the scenario's controller against whatever answers on
//!   the bus (the emulator or real hardware), recorded as `hilbench run` records, judged by
//!   the same acceptance criteria.
//!
//! The controller process has no ground truth. The tool pose and joint state are the arm's
//! own status report; the misalignment angle, depth and contact come from the scenario's
//! surface and contact model evaluated at that pose (the same model the emulator runs, so the
//! estimate matches the emulator's truth to the pose report's resolution, about one 10 ms
//! status period; against real hardware it is as good as the scenario's description of the
//! object). The tool also counts as in contact whenever the measured force presses harder
//! than [`CONTACT_FORCE_N`], so an object the model places wrongly is still seen when it is
//! touched. (The force alone would be late: on `bottle` the plate's edge touches first and
//! the force takes 160 ms to pass 0.5 N.)
//!
//! Every exit path of the controller (end of the scenario, Ctrl-C, SIGTERM, a fault, a bus
//! failure) commands zero velocity first and keeps the loop running for
//! [`STOP_WINDOW_S`](crate::session::bench::STOP_WINDOW_S) so the command is delivered, then stops the FT 300's
//! stream and finishes the recording. A bus that fails (bus-off, a link that goes down)
//! latches [`FaultCause::BusFault`](crate::control::supervisor::FaultCause::BusFault); if nothing can be sent any
//! more, the arm's own watchdog stops it.

use crate::can::spec::BusOptions;
use crate::can::spec::BusSpec;
use crate::runtime::clock::RtSetup;
use crate::session::bench::BenchError;

/// Measured contact force (N, pressing) above which the controller process counts the tool
/// as in contact: five standard deviations of the default sensor noise (0.1 N).
pub const CONTACT_FORCE_N: f64 = 0.5;

/// How long the controller waits for the arm's first status report and the F/T sensor's
/// stream before it gives up (s).
pub const STARTUP_TIMEOUT_S: f64 = 3.0;

/// The FT 300's line rate (baud): 19 200, 8N1.
pub const FT300_BAUD: u32 = 19_200;

/// Errors of the split-process commands, each one line naming what was wrong.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SplitError {
    /// The bus spec cannot be used for this command.
    #[error("--can {spec}: {problem}")]
    Spec {
        /// The spec as given.
        spec: String,
        /// What is wrong and what to give instead.
        problem: String,
    },
    /// A backend or port could not be opened.
    #[error("{what}: {source}")]
    Open {
        /// What was being opened (`--can slcan:/dev/ttyACM0`, `--ft300 pty`, ...).
        what: String,
        /// The cause.
        #[source]
        source: crate::can::bridge::TransportError,
    },
    /// Nothing (or not the expected device) answered on the bus; the run was stopped with
    /// zero velocity and its recording finished.
    #[error("{link}: {why}")]
    NoAnswer {
        /// The link that stayed silent, as given on the command line (`--can SPEC` or
        /// `--ft ft300:PORT`).
        link: String,
        /// What did not answer, what was heard, and what to check.
        why: String,
    },
    /// Setting up the run failed.
    #[error(transparent)]
    Bench(#[from] BenchError),
}

pub(super) fn spec_err(spec: &BusSpec, problem: impl Into<String>) -> SplitError {
    SplitError::Spec {
        spec: spec.to_string(),
        problem: problem.into(),
    }
}

/// The real-time set-up of a split-process command: the RT thread on `setup`'s CPU, the bus
/// I/O threads on another one when the caller did not pin them.
pub(super) fn io_off_rt_core(bus: &BusOptions, setup: &RtSetup) -> BusOptions {
    let mut bus = bus.clone();
    if bus.io.cpu.is_none() {
        let ncpu = std::thread::available_parallelism().map_or(1, |n| n.get());
        if let Some(rt) = setup.cpu {
            if ncpu > 1 {
                bus.io.cpu = Some(if rt == 0 { 1 } else { 0 });
            }
        }
    }
    bus
}
