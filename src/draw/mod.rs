//! Drawing over images: object contours (the boundary of the silhouette rendered at a pose), 3-D boxes, lines
//! and masks, the contour overlay and crop-and-render strip figures that the pictures are made of, and what
//! every chart shares (font, colours).

pub mod figures;
pub mod plot;
pub mod primitives;

pub use figures::{contour_overlay, object_colour, planar_to_image, stage_strip, Overlay, OBJECT_COLOURS};
pub use primitives::{boundary, draw_box3d, draw_label, draw_line, draw_mask, silhouette, BLUE, GREEN};
