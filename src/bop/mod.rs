//! Reading BOP-format datasets: models, cameras, splits, scenes, images, masks, targets, detections.

pub mod check;
mod dataset;
mod detections;
pub mod format;
pub mod image_end;
mod json_forms;
pub mod models;
mod scene;
mod split;
mod split_list;

pub use dataset::{Dataset, ModelSet};
pub use detections::{read_detections, read_keyed_detections, Detection, ImageKey, KeyedDetection};
pub use format::{GtBox, GtInfo, GtInstance, ImageTarget, ModelInfo, Target};
pub use models::{scale_mismatch, SCALE_MARGIN};
pub use scene::Scene;
pub use split::{InstanceRef, Split};
pub use split_list::{listed_images, read_split_list, ListFile, ListedImage, SplitListEntry};
