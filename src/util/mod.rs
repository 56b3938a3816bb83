//! Utilities every layer may use: atomic file writes, progress bars and log lines, seeded generators.

pub mod fs;
pub mod hash;
pub mod progress;
pub mod rng;
