//! The DProST cascade: the initial pose from the box, then N stages with separate weights, each rendering the
//! object at the current pose, reading [render, crop] with its own ResNet and updating the pose; its inputs,
//! its renderer, its seeded initialisation and its training loss.

mod cascade;
pub mod init;
mod input;
pub mod loss;
mod renderer;

pub use cascade::{resnet_config, stage_prefix, Cascade, CascadeObserver, CascadeOutput, Part};
pub use input::{CascadeInput, PoseTarget};
pub use renderer::Renderer;
