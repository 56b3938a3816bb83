//! Reading BOP-format datasets: models, cameras, splits, scenes, images, masks, targets, detections.

pub mod format;
