//! The foundation every other layer stands on: CAN frames, simulated time, the seeded RNG,
//! the checksums of the wire protocols, the fixed-capacity ring, the parameter-bounds check and
//! the spatial vectors (wrench, twist).
//!
//! May use: `core`/`std`, `nalgebra` and `embedded-can`; nothing else of this crate.

pub mod bounds;
pub mod crc;
pub mod frame;
pub mod ring;
pub mod rng;
pub mod spatial;
pub mod time;
