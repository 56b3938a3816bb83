//! The DProST cascade: the initial pose from the box, then N stages with separate weights, each rendering the
//! object at the current pose, reading [render, crop] with its own ResNet and updating the pose; its inputs,
//! its renderer, its seeded initialisation, its training loss and the symmetric GT poses that loss compares against.

mod cascade;
pub mod init;
mod input;
pub mod loss;
mod poses;
mod renderer;
mod symmetry;

pub use cascade::{resnet_config, stage_prefix, Cascade, CascadeObserver, CascadeOutput, Part};
pub use input::{CascadeInput, InputRow, PoseTarget, SymmetricPoses};
pub use poses::read_poses;
pub use renderer::Renderer;
pub use symmetry::LossSymmetries;
