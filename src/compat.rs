//! The two sets of conventions a model runs under: dprost's own, and the authors' released code's
//! (`model.compat = "official"`), which a network trained by their code needs to see its inputs as it was
//! trained. Each difference is one named switch here; the few functions that differ read their switch.

use serde::{Deserialize, Serialize};

/// Which conventions the model's inference path follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Compat {
    /// dprost's conventions (`docs/ARCHITECTURE.md`, "Conventions").
    #[default]
    Dprost,
    /// The authors' code, for their checkpoints (`dprost import --official`).
    Official,
}

impl Compat {
    /// Whether these are dprost's own conventions (the default, left out of config files).
    pub fn is_dprost(&self) -> bool {
        *self == Compat::Dprost
    }

    /// Every switch of these conventions.
    pub fn conventions(self) -> Conventions {
        match self {
            Compat::Dprost => Conventions {
                frame_scale: None,
                centres: PixelCentres::HalfInteger,
                box_extent: BoxExtent::Exact,
                crop: CropSampler::PixelCentres,
                rays: RayForm::Analytic,
                normalise_pretrained: true,
                translation: TranslationScale::Crop,
                voxels: VoxelCoords::CellCentres,
                hit: HitRule::FirstAbove,
                colour: CarvedColour::Mean,
                carve_grid: CarveGrid::CellCentres,
                binarise_views: true,
                mesh: MeshShading::Lambert,
            },
            Compat::Official => Conventions {
                frame_scale: Some(OFFICIAL_IMG_RATIO),
                centres: PixelCentres::Integer,
                box_extent: BoxExtent::PlusOne,
                crop: CropSampler::RoiAlign { sampling_ratio: 4 },
                rays: RayForm::RoiAlignedGrid,
                normalise_pretrained: false,
                translation: TranslationScale::Pixels {
                    x: (640.0 * OFFICIAL_IMG_RATIO).floor(),
                    y: (480.0 * OFFICIAL_IMG_RATIO).floor(),
                },
                voxels: VoxelCoords::AlignCorners,
                hit: HitRule::WeightedArgmax,
                colour: CarvedColour::Sum,
                carve_grid: CarveGrid::LowerCorners,
                binarise_views: false,
                mesh: MeshShading::Pytorch3dPhong,
            },
        }
    }
}

/// The authors' `img_ratio`: frames are resized by it before anything else.
pub const OFFICIAL_IMG_RATIO: f64 = 0.5;

/// The switches in which the two conventions differ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Conventions {
    /// `None`: crops are taken from the full frame. `Some(r)`: the frame is first resized by r (bilinear, no
    /// antialiasing) and K and the boxes are multiplied by r (no half-pixel shift).
    pub frame_scale: Option<f64>,
    /// Where pixel centres are, for K_crop.
    pub centres: PixelCentres,
    /// The box extent the initial depth is fitted to.
    pub box_extent: BoxExtent,
    /// How the crop is resampled from the frame.
    pub crop: CropSampler,
    /// How the rays through the crop pixels are made.
    pub rays: RayForm,
    /// Whether inputs are normalised with ImageNet's mean and std when pretrained weights are used.
    pub normalise_pretrained: bool,
    /// What the translation head's x/y outputs are multiplied by.
    pub translation: TranslationScale,
    /// Where the reference volume's voxels are when it is sampled.
    pub voxels: VoxelCoords,
    /// Which sample along a ray the projector shows.
    pub hit: HitRule,
    /// How carving combines the views' colours.
    pub colour: CarvedColour,
    /// Where carving places the voxels.
    pub carve_grid: CarveGrid,
    /// Whether carving binarises each view's resampled mask at 0.5.
    pub binarise_views: bool,
    /// How the mesh projector (`model.projector = "mesh"`) prepares and shades the mesh.
    pub mesh: MeshShading,
}

/// Pixel-centre convention.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelCentres {
    /// Pixel (col, row) is centred at (col + 0.5, row + 0.5).
    HalfInteger,
    /// Pixel centres at integer coordinates: K_crop's principal point is the half-integer one minus 0.5.
    Integer,
}

impl PixelCentres {
    /// What is added to K_crop's principal point computed with half-integer centres.
    pub fn principal_point_shift(self) -> f64 {
        match self {
            PixelCentres::HalfInteger => 0.0,
            PixelCentres::Integer => -0.5,
        }
    }
}

/// The box extent of the initial translation's depth.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BoxExtent {
    /// t_z = fx/w + fy/h.
    Exact,
    /// t_z = fx/(w + 1) + fy/(h + 1) (the authors' `RT_from_boxes`).
    PlusOne,
}

/// How a crop is resampled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CropSampler {
    /// Bilinear at crop-pixel centres, black outside the image.
    PixelCentres,
    /// torchvision's `roi_align` (`aligned=False`) with `sampling_ratio`² samples per crop pixel.
    RoiAlign {
        /// Samples per bin along each axis.
        sampling_ratio: usize,
    },
}

/// How the rays through the crop are made.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RayForm {
    /// Unit rays through crop-pixel centres from K_crop; grid point (‖t‖ + s)·d.
    Analytic,
    /// The authors' grid: unit rays with f = (fx + fy)/2 through the frame's integer pixel positions,
    /// RoIAligned to the crop like the image (so neither unit nor non-zero everywhere); grid point
    /// s·a + ‖t‖·a/‖a‖.
    RoiAlignedGrid,
}

/// The scale of the translation head's x/y outputs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TranslationScale {
    /// Crop pixels: v = crop_size·o.
    Crop,
    /// Fixed pixel counts: v_x = x·o_x, v_y = y·o_y (the authors' resized image size, 320 × 240).
    Pixels {
        /// The factor of o_x.
        x: f64,
        /// The factor of o_y.
        y: f64,
    },
}

/// Where voxel i of a volume of side S is when the projector samples it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VoxelCoords {
    /// At −1 + (2i + 1)/S, as it was carved.
    CellCentres,
    /// At −1 + 2i/(S − 1) (`grid_sample` with `align_corners=True`).
    AlignCorners,
}

impl VoxelCoords {
    /// The continuous voxel index of coordinate `g` ∈ [−1, 1] on a side of `s` voxels.
    #[inline]
    pub fn index(self, g: f64, s: usize) -> f64 {
        match self {
            VoxelCoords::CellCentres => {
                let half = s as f64 / 2.0;
                g * half + half - 0.5
            }
            VoxelCoords::AlignCorners => (g + 1.0) / 2.0 * (s as f64 - 1.0),
        }
    }
}

/// Which sample along a ray the projector shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HitRule {
    /// The first sample (nearest first) whose mask is ≥ τ; nothing where none is.
    FirstAbove,
    /// The sample n maximising mask_n·(N_z − 1 − n), the first of equals; a hit where that product is > 0
    /// (the authors' `z_buffer_min`).
    WeightedArgmax,
}

/// How carving combines the colours of the views.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CarvedColour {
    /// The mean over views, times the mask.
    Mean,
    /// The sum over views, times the mask (the authors' `carving_feature`: values up to N_ref).
    Sum,
}

/// Where carving places voxel i of a volume of side S.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CarveGrid {
    /// At −1 + (2i + 1)/S.
    CellCentres,
    /// At −1 + 2i/S (the authors' `carving_feature`).
    LowerCorners,
}

impl CarveGrid {
    /// The coordinate of voxel `i` on a side of `s` voxels.
    pub fn coordinate(self, i: usize, s: usize) -> f64 {
        match self {
            CarveGrid::CellCentres => -1.0 + (2 * i + 1) as f64 / s as f64,
            CarveGrid::LowerCorners => -1.0 + (2 * i) as f64 / s as f64,
        }
    }
}

/// How the mesh projector renders.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeshShading {
    /// dprost's: the PLY's normals and colours (a texture sampled per pixel), Lambert + ambient under the
    /// default directional light, black background.
    Lambert,
    /// The authors' (`use_mesh`): normals from the faces, a colour per vertex (read from the texture resized
    /// to 1024²), pytorch3d's `HardPhongShader` with its default point light at (0, r, 0) of the model frame,
    /// white background, everything divided by 255.
    Pytorch3dPhong,
}
