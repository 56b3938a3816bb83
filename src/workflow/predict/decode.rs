//! Decoding an input image, as its pixels are stored or turned upright by its EXIF orientation tag (which
//! phone and camera JPEGs carry; OpenCV's `imread` applies it, PIL and the BOP toolkit do not).

use crate::bop::check::check_complete;
use crate::error::{Error, Result};
use image::metadata::Orientation;
use image::{DynamicImage, ImageDecoder, ImageFormat, ImageReader, Limits, RgbImage};
use serde::{Deserialize, Serialize};
use std::io::Read;
use std::path::Path;

/// What `predict` does with an image's EXIF orientation tag.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ExifOrientation {
    /// Use the pixels as stored: the camera and the boxes are in the stored frame.
    #[default]
    Ignore,
    /// Turn the image upright first: the camera and the boxes are in the upright frame.
    Apply,
}

/// A decoded image and the orientation its file asks for.
#[derive(Debug, Clone)]
pub struct Decoded {
    /// The pixels used: as stored, or upright under [`ExifOrientation::Apply`].
    pub rgb: RgbImage,
    /// The file's EXIF orientation, 1 to 8 (1 when it has none).
    pub exif: u8,
}

/// The most memory that decoding one image may take: image's own default, which `eval`, `carve` and `train`
/// read their images under.
const MAX_DECODED_BYTES: u64 = 512 << 20;

/// Decodes the PNG or JPEG at `path` to RGB under `mode`, after checking that the file is complete (see
/// [`check_complete`]); errors name the file, and say so of one that is empty or cut off within its header,
/// and of one whose header declares more pixels than 512 MiB of RGB hold.
pub fn decode(path: &Path, mode: ExifOrientation) -> Result<Decoded> {
    decode_checked(path, mode, &|_, _| Ok(()))
}

/// [`decode`], refusing the image with `check`'s error, given the size the image will have (upright under
/// [`ExifOrientation::Apply`]) and its EXIF orientation, before its pixels are decoded.
pub fn decode_checked(
    path: &Path,
    mode: ExifOrientation,
    check: &dyn Fn((u32, u32), u8) -> Result<()>,
) -> Result<Decoded> {
    let fail = |e| Error::image(path, e);
    // A pipe or device reports no length: only a plain file is known to be empty.
    if std::fs::metadata(path).is_ok_and(|m| m.is_file() && m.len() == 0) {
        return Err(Error::malformed(path, None, "the file is empty (0 bytes): it holds no image"));
    }
    let reader = ImageReader::open(path).map_err(|e| Error::io(path, e))?;
    let reader = reader.with_guessed_format().map_err(|e| Error::io(path, e))?;
    let format = reader.format();
    let mut decoder = reader.into_decoder().map_err(|e| {
        if cut_in_header(path, format) {
            Error::malformed(path, None, "the file is cut off within its header")
        } else {
            fail(e)
        }
    })?;
    // After the header (a file that is no PNG or JPEG is said to be so): the decoders fill the missing part
    // of a cut-off JPEG with grey, without an error.
    check_complete(path, format)?;
    let orientation = decoder.orientation().map_err(fail)?;
    let (w, h) = decoder.dimensions();
    let turned = mode == ExifOrientation::Apply && swaps_axes(orientation);
    check(if turned { (h, w) } else { (w, h) }, orientation.to_exif())?;
    let bytes = decoder.total_bytes();
    if bytes > MAX_DECODED_BYTES {
        let msg = format!(
            "its header declares {w}×{h} pixels, {} MiB decoded, over the {} MiB an image may take: a \
             corrupt header, or an image to scale down first",
            bytes >> 20,
            MAX_DECODED_BYTES >> 20
        );
        return Err(Error::malformed(path, None, msg));
    }
    let mut limits = Limits::default();
    limits.max_alloc = Some(MAX_DECODED_BYTES);
    limits.reserve(bytes).map_err(fail)?;
    decoder.set_limits(limits).map_err(fail)?;
    let mut image = DynamicImage::from_decoder(decoder).map_err(fail)?;
    if mode == ExifOrientation::Apply {
        image.apply_orientation(orientation);
    }
    Ok(Decoded { rgb: image.to_rgb8(), exif: orientation.to_exif() })
}

/// Whether `orientation` turns the image by 90°, so that its width and height swap.
fn swaps_axes(orientation: Orientation) -> bool {
    matches!(
        orientation,
        Orientation::Rotate90
            | Orientation::Rotate270
            | Orientation::Rotate90FlipH
            | Orientation::Rotate270FlipH
    )
}

/// Whether the file `path`, whose header did not decode, starts as a file of `format` does (its magic bytes)
/// but stops before its end marker: a file cut off within its header, not one of another kind.
fn cut_in_header(path: &Path, format: Option<ImageFormat>) -> bool {
    let mut head = Vec::with_capacity(16);
    let read = std::fs::File::open(path).and_then(|f| f.take(16).read_to_end(&mut head));
    if read.is_err() {
        return false;
    }
    format.is_some() && image::guess_format(&head).ok() == format && check_complete(path, format).is_err()
}

/// What an EXIF orientation (2 to 8) asks a viewer to do, in words.
pub fn describe(exif: u8) -> &'static str {
    match Orientation::from_exif(exif) {
        Some(Orientation::FlipHorizontal) => "mirror it left to right",
        Some(Orientation::Rotate180) => "turn it by 180°",
        Some(Orientation::FlipVertical) => "mirror it top to bottom",
        Some(Orientation::Rotate90FlipH) => "turn it 90° clockwise and mirror it left to right",
        Some(Orientation::Rotate90) => "turn it 90° clockwise",
        Some(Orientation::Rotate270FlipH) => "turn it 90° anticlockwise and mirror it left to right",
        Some(Orientation::Rotate270) => "turn it 90° anticlockwise",
        Some(Orientation::NoTransforms) | None => "show it as stored",
    }
}
