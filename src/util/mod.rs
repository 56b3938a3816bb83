//! Utilities every layer may use: atomic file writes, JSON read with repeated keys refused, progress bars
//! and log lines, seeded generators, a stable hash, the machine's memory, loading ahead on a background thread,
//! how the CPU work shares the cores and the process's Ctrl-C handling.

pub mod fs;
pub mod hash;
pub mod json;
pub mod lock;
pub mod memory;
pub mod prefetch;
pub mod progress;
pub mod rng;
pub mod signal;
pub mod threads;
