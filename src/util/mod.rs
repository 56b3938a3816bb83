//! Utilities every layer may use: atomic file writes, progress bars and log lines, seeded generators, a
//! stable hash and the machine's memory.

pub mod fs;
pub mod hash;
pub mod memory;
pub mod progress;
pub mod rng;
