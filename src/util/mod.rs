//! Utilities every layer may use: atomic file writes, JSON read with repeated keys refused, progress bars
//! and log lines, seeded generators, a stable hash, the machine's memory, loading ahead on a background thread
//! and how the CPU work shares the cores.

pub mod fs;
pub mod hash;
pub mod json;
pub mod lock;
pub mod memory;
pub mod prefetch;
pub mod progress;
pub mod rng;
pub mod threads;
