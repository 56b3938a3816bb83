//! Space-carved reference features (paper §3.3): choose the reference views,
//! carve an RGB + mask voxel volume of the object from them, and draw a preview for a person to check.

#[allow(clippy::module_inception)]
pub mod carve;
pub mod feature;
pub mod preview;
pub mod select;
pub mod source;

pub use carve::{carve, carve_silhouettes, voxel_center, Interp, Silhouette, View, Volume};
pub use feature::{reference_path, ReferenceFeature, ReferenceView};
pub use select::{geodesic_distance, select, Candidate, MIN_VISIB_FRACT};
pub use source::{build_reference, CarveOptions, Carved};
