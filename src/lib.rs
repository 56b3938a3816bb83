//! dprost: the DProST 6D object pose estimator (Park & Cho, ECCV 2022) on BOP datasets.
//!
//! The library holds everything; the `dprost` binary is a thin command-line layer over it.

pub mod bop;
pub mod error;
pub mod fsutil;
pub mod inference;
pub mod mesh;
pub mod pose;
pub mod progress;
pub mod render;
pub mod synth;
pub mod viz;

pub use error::{Error, Result};
