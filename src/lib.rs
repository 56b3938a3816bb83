//! dprost: the DProST 6D object pose estimator (Park & Cho, ECCV 2022) on BOP datasets.
//!
//! The library holds everything; the `dprost` binary is a thin command-line layer over it. Modules are
//! listed from the bottom layer up: each imports only modules of lower layers (`docs/ARCHITECTURE.md`).

pub mod compat;
pub mod error;

pub mod geometry;
pub mod util;

pub mod backend;
pub mod mesh;

pub mod bop;
pub mod render;

pub mod draw;
pub mod metrics;
pub mod nn;
pub mod ops;
pub mod synth;

pub mod config;
pub mod evaluation;
pub mod reference;

pub mod model;

pub mod data;
pub mod run;

pub mod inference;
pub mod train;

pub mod pictures;

pub mod workflow;

pub use error::{Error, Result};

/// The README's Rust examples, compiled as doc tests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeExamples;
