//! Utilities every layer may use: atomic file writes, progress bars and log lines, seeded generators and a
//! stable hash.

pub mod fs;
pub mod hash;
pub mod progress;
pub mod rng;
