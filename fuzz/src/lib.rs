//! The bodies of the `cargo fuzz` targets in `fuzz_targets/`, one function per target; each
//! target only calls its function. The bodies live in `bodies.rs`, which the root crate's
//! `tests/decoders_never_panic.rs` includes as well, so `cargo test` runs the same code as
//! proptests on stable (see that file's docs).

mod bodies;

pub use bodies::*;
