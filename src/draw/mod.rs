//! Pictures of pose estimates: object contours (the boundary of the silhouette rendered at a pose) and 3-D
//! boxes drawn over images, crop-and-render strips of the cascade's stages, and an index page.

pub mod figures;
pub mod primitives;

pub use figures::{contour_overlay, planar_to_image, stage_strip, Overlay};
pub use primitives::{boundary, draw_box3d, draw_line, draw_mask, silhouette, BLUE, GREEN};
