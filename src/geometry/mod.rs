//! The geometric vocabulary: rigid poses, pinhole intrinsics, image boxes and the zoom-in crop.

pub mod crop;
mod pose;
pub mod roi_align;
pub mod zoom;

pub use pose::{BBox, Intrinsics, Pose};
