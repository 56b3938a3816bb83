//! The ops of the method: the object grid, the projector, the losses and the pose update.
//!
//! Each op with a fused CPU kernel has one public function that asks [`crate::backend::Kernel`] which
//! implementation to run (the CustomOp in its `cpu` module, or its plain-op twin `*_slow`); the twins are the
//! definitions the tests pin the kernels to.

mod check;
pub mod grid;
pub mod loss;
mod packed_pose;
pub mod pose;
pub mod projector;
pub mod rotation;
