//! The geometric vocabulary: rigid poses, pinhole intrinsics, image boxes and the zoom-in crop.

pub mod crop;
mod pose;

pub use pose::{BBox, Intrinsics, Pose};
