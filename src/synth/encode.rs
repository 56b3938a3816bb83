//! Deterministic image encoding for the BOP writer: PNG (RGB, 8-bit masks, 16-bit depth) and JPEG.

use crate::error::{Error, Result};
use crate::util::fs::write_atomic;
use image::codecs::jpeg::JpegEncoder;
use image::codecs::png::PngEncoder;
use image::{ExtendedColorType, ImageEncoder};
use std::path::Path;

fn encode_error(path: &Path, source: image::ImageError) -> Error {
    Error::image(path.to_path_buf(), source)
}

/// Writes raw pixels as PNG, atomically.
fn png(path: &Path, bytes: &[u8], width: u32, height: u32, color: ExtendedColorType) -> Result<()> {
    let mut out = Vec::new();
    PngEncoder::new(&mut out).write_image(bytes, width, height, color).map_err(|e| encode_error(path, e))?;
    write_atomic(path, &out)
}

/// Writes an RGB image as PNG or, when `jpeg_quality` is given, as JPEG.
pub fn write_rgb(path: &Path, img: &image::RgbImage, jpeg_quality: Option<u8>) -> Result<()> {
    match jpeg_quality {
        None => png(path, img.as_raw(), img.width(), img.height(), ExtendedColorType::Rgb8),
        Some(q) => {
            let mut out = Vec::new();
            JpegEncoder::new_with_quality(&mut out, q)
                .write_image(img.as_raw(), img.width(), img.height(), ExtendedColorType::Rgb8)
                .map_err(|e| encode_error(path, e))?;
            write_atomic(path, &out)
        }
    }
}

/// Writes a boolean mask as an 8-bit PNG with values 0 / 255.
pub fn write_mask(path: &Path, mask: &[bool], width: u32, height: u32) -> Result<()> {
    let bytes: Vec<u8> = mask.iter().map(|&m| if m { 255 } else { 0 }).collect();
    png(path, &bytes, width, height, ExtendedColorType::L8)
}

/// Writes 16-bit depth values as a 16-bit grey PNG.
pub fn write_depth(path: &Path, values: &[u16], width: u32, height: u32) -> Result<()> {
    let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_ne_bytes()).collect();
    png(path, &bytes, width, height, ExtendedColorType::L16)
}
