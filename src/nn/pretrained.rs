//! Loading ImageNet weights from a safetensors file with torchvision's ResNet names (`--pretrained FILE`).
//!
//! The file is what `scripts/convert_torchvision.py` writes: a torchvision `state_dict` as safetensors.
//! `fc.*` and `*.num_batches_tracked` are dropped; conv1 is mapped for the chosen [`Stem`].

use super::resnet::Stem;
use crate::{Error, Result};
use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use std::collections::{BTreeSet, HashMap};
use std::path::Path;

/// ImageNet channel means (RGB) that inputs are normalised with when pretrained weights are used.
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet channel standard deviations (RGB).
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Whether a key of the file is one the backbone never uses.
fn dropped(key: &str) -> bool {
    key.starts_with("fc.") || key.ends_with("num_batches_tracked")
}

/// The conv1 kernel for `channels` inputs from the pretrained RGB kernel `[64, 3, k, k]`: the RGB filters
/// repeated for each 3-channel group and divided by the number of groups (half each for 6 channels), so an
/// input whose groups are equal images gives the pretrained response.
fn map_conv1(rgb: &Tensor, channels: usize, path: &Path) -> Result<Tensor> {
    let dims = rgb.dims();
    if dims.len() != 4 || dims[1] != 3 {
        return Err(Error::checkpoint(
            path,
            format!("conv1.weight has shape {dims:?}; expected [64, 3, k, k] (RGB filters)"),
        ));
    }
    if !channels.is_multiple_of(3) {
        return Err(Error::argument(
            "pretrained conv1",
            format!(
                "{channels} input channels cannot be initialised from RGB filters (need a multiple of 3)"
            ),
        ));
    }
    let groups = channels / 3;
    let parts = vec![rgb.clone(); groups];
    Ok((Tensor::cat(&parts, 1)? / groups as f64)?)
}

/// Loads the tensors of the torchvision ResNet in `path` into the variables of `varmap` named `prefix` +
/// torchvision name (e.g. prefix `"backbone."` for a [`super::refiner::StageNet`]).
///
/// With [`Stem::Official3x3`] conv1 keeps its random initialisation (bn1 is still loaded); with
/// [`Stem::Torchvision7x7`] conv1 is the RGB filters repeated per 3-channel group and divided by the number
/// of groups, so equal images in every group give the pretrained response. Errors name the file
/// and the tensor when one is missing, has another shape, or is not part of the network (a deeper ResNet).
pub fn load_torchvision(varmap: &VarMap, prefix: &str, path: &Path, stem: Stem) -> Result<()> {
    std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    let file: HashMap<String, Tensor> = candle_core::safetensors::load(path, &Device::Cpu)
        .map_err(|e| Error::malformed(path.to_path_buf(), None, e.to_string()))?;
    let vars =
        varmap.data().lock().map_err(|_| Error::argument("pretrained", "variable map lock poisoned"))?;
    let mut used = BTreeSet::new();
    let mut targets: Vec<_> =
        vars.iter().filter_map(|(n, v)| n.strip_prefix(prefix).map(|k| (k, v))).collect();
    targets.sort_by(|a, b| a.0.cmp(b.0));
    if targets.is_empty() {
        return Err(Error::argument(
            "pretrained",
            format!("the model has no variables under prefix {prefix:?}"),
        ));
    }
    let missing = |key: &str| {
        Error::checkpoint(
            path,
            format!("tensor {key:?} is missing (is this a torchvision ResNet state_dict?)"),
        )
    };
    for (key, var) in targets {
        if stem == Stem::Official3x3 && key.starts_with("conv1.") {
            continue;
        }
        let src = file.get(key).ok_or_else(|| missing(key))?;
        used.insert(key.to_string());
        let value = if key == "conv1.weight" { map_conv1(src, var.dims()[1], path)? } else { src.clone() };
        if value.dims() != var.dims() {
            return Err(Error::checkpoint(
                path,
                format!("tensor {key:?} has shape {:?}; the model expects {:?}", src.dims(), var.dims()),
            ));
        }
        var.set(&value.to_dtype(var.dtype())?.to_device(var.device())?)?;
    }
    if stem == Stem::Official3x3 {
        // The pretrained 7×7 stem has no place in the 3×3 network.
        used.extend(["conv1.weight".to_string(), "conv1.bias".to_string()]);
    }
    if let Some(extra) = file.keys().filter(|k| !dropped(k) && !used.contains(*k)).min() {
        return Err(Error::checkpoint(
            path,
            format!("tensor {extra:?} is not part of this network (a different ResNet depth?)"),
        ));
    }
    Ok(())
}
