//! dprost: the DProST 6D object pose estimator (Park & Cho, ECCV 2022) on BOP datasets.
//!
//! The library holds everything; the `dprost` binary is a thin command-line layer over it.

pub mod bop;
pub mod carve;
pub mod config;
pub mod crop;
mod custom_op;
pub mod data;
pub mod demo;
pub mod error;
pub mod evaluation;
pub mod fsutil;
pub mod grid;
pub mod inference;
pub mod loss;
pub mod mesh;
pub mod metrics;
pub mod model;
pub mod nn;
pub mod plot;
pub mod pose;
pub mod pose_ops;
pub mod progress;
pub mod projector;
pub mod reference;
pub mod render;
pub mod rotation;
pub mod synth;
pub mod train;
pub mod viz;

pub use error::{Error, Result};
