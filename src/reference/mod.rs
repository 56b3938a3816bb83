//! The reference feature of an object (paper §3.3): its file (`obj_XXXXXX.safetensors`), the choice of the
//! reference views, the space carving of an RGB + mask voxel volume from them, and a preview for a person to
//! check (written before its reference), and the record of how a file was carved.

pub mod carve;
pub mod feature;
pub mod preview;
pub mod record;
pub mod select;
pub mod source;
pub mod write;

pub use carve::{
    carve, carve_silhouettes, carve_silhouettes_with, carve_with, voxel_center, Interp, Silhouette, View,
    Volume,
};
pub use feature::{
    preview_path, read_header, reference_path, remove_stale_temps, ReferenceFeature, ReferenceHeader,
    ReferenceView,
};
pub use record::{crop_size_warning, freshness, Carving, Freshness, ListedImages};
pub use select::{geodesic_distance, select, Candidate, NRefSetting, MIN_VISIB_FRACT};
pub use source::{
    build_reference, carve_planned, plan_reference, plan_references, zoomed_views, CarveOptions, Carved,
    ReferencePlan,
};
pub use write::{write_missing_preview, CarvedFiles};
