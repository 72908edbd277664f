//! The runtime layer: the deterministic fixed-step executor, its clocks (simulated and real
//! time) and the real-time set-up of the thread that runs the loop.
//!
//! It may use only `firmware_sim`'s time and frame types; every other layer sits above it.

pub mod clock;
pub mod exec;
pub mod stats;
