//! The session layer: what a run is. The in-process bench (rig and controller on one
//! virtual bus), the split-process emulator and controller on a real bus, scenario files,
//! the summary, and the one judging step that gives every run its verdict.
//!
//! It may use every layer below it: [`runtime`](crate::runtime), [`can`](crate::can),
//! [`control`](crate::control) and [`record`](crate::record).

pub mod bench;
pub mod control;
pub mod emulate;
pub mod explore;
pub mod faults;
pub mod invariants;
pub mod judge;
pub mod scenario;
pub mod split;
pub mod stop;
pub mod summary;
