//! The pre-flight of images: before a command reads any pixel, every RGB and mask it will read is checked
//! without decoding it (its header decodes, its file ends where PNG and JPEG files end, its size is the
//! split's and the image's, its K has the principal point inside it), in parallel, all problems at once.

use super::dataset::Dataset;
use super::image_end::Ending;
use super::scene::size_differs;
use super::split::Split;
use crate::error::{Error, Result};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// One image to check: its RGB, and the masks of some of its instances.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct ImageCheck {
    /// Scene id.
    pub scene_id: u32,
    /// Image id.
    pub im_id: u32,
    /// The masks read with it: (gt id, visible mask or amodal).
    pub masks: Vec<(u32, bool)>,
}

/// Checks the images `images` of `split`: the RGB (and each mask) exists, its header decodes, the file is
/// complete, its size is the split's (a mask: its image's) and `cam_K`'s principal point lies inside the
/// image. Returns every problem, each naming its file, in a stable order.
///
/// The size rule follows the BOP toolkit, which takes one image size per split (`dataset_params`'s
/// `im_size`, e.g. T-LESS: 400×400 for `train_primesense`, 720×540 for `test_primesense`), while each
/// image's own `cam_K` in `scene_camera.json` describes its camera; the root `camera*.json` files give a
/// dataset default. So a size is accepted when it is one of the root camera files', or the split's own: the
/// size most of its checked images have (as T-LESS's training images all have 400×400). An image of any
/// other size is refused, naming the camera files compared with.
pub fn check_images(dataset: &Dataset, split: &Split, images: &[ImageCheck]) -> Vec<Error> {
    let mut by_scene: BTreeMap<u32, Vec<&ImageCheck>> = BTreeMap::new();
    for image in images {
        by_scene.entry(image.scene_id).or_default().push(image);
    }
    let headers: Vec<Result<Header>> = by_scene
        .into_par_iter()
        .flat_map(|(scene_id, images)| match split.scene(scene_id) {
            Err(e) => vec![Err(e)],
            Ok(scene) => images.par_iter().map(|image| Header::read(&scene, image)).collect(),
        })
        .collect();
    let sizes = SplitSizes::new(dataset, split, headers.iter().filter_map(|h| h.as_ref().ok()));
    let mut problems: Vec<(String, Error)> = headers
        .into_par_iter()
        .filter_map(|header| header.and_then(|h| h.check(&sizes)).err())
        .map(|e| (e.to_string(), e))
        .collect();
    problems.sort_by(|a, b| a.0.cmp(&b.0));
    problems.dedup_by(|a, b| a.0 == b.0);
    problems.into_iter().map(|(_, e)| e).collect()
}

/// The image sizes a split's images may have: the root camera files' and the split's own.
struct SplitSizes {
    /// (file name, width, height) of each root `camera*.json`.
    cameras: Vec<(String, u32, u32)>,
    /// The split's own size: the one most checked images have (the larger on a tie), with their count.
    own: Option<((u32, u32), usize)>,
    /// How many images were checked.
    checked: usize,
    /// The split's name, for the messages.
    split: String,
}

impl SplitSizes {
    /// The sizes of `dataset`'s camera files and those of the checked images `headers` of `split`.
    fn new<'a: 'b, 'b>(
        dataset: &Dataset,
        split: &Split,
        headers: impl Iterator<Item = &'b Header<'a>>,
    ) -> Self {
        let cameras = dataset.cameras().iter().map(|(name, c)| (name.clone(), c.width, c.height)).collect();
        let mut found: BTreeMap<(u32, u32), usize> = BTreeMap::new();
        for h in headers {
            *found.entry(h.size).or_default() += 1;
        }
        let checked = found.values().sum();
        let own = found.into_iter().max_by_key(|&(size, n)| (n, size));
        SplitSizes { cameras, own, checked, split: split.name().to_string() }
    }

    /// Why an image of `size` does not fit, or `None` when it does.
    fn refusal(&self, size: (u32, u32)) -> Option<String> {
        let fits = self.cameras.is_empty()
            || self.own.is_some_and(|(own, _)| own == size)
            || self.cameras.iter().any(|&(_, w, h)| (w, h) == size);
        if fits {
            return None;
        }
        let cameras: Vec<String> = self.cameras.iter().map(|(n, w, h)| format!("{n}: {w}×{h}")).collect();
        let ((w, h), n) = self.own.unwrap_or(((0, 0), 0));
        Some(format!(
            "size {}×{} differs from the split's own size {w}×{h} ({n} of the {} checked images of '{}') and from every \
             root camera file's width×height ({}): a split's images share one size (the BOP toolkit's \
             im_size), or each has a camera file's (a camera_*.json of this size at the dataset root adds it)",
            size.0,
            size.1,
            self.checked,
            self.split,
            cameras.join(", ")
        ))
    }
}

/// An image whose RGB header was read: its scene, what to check, its file and size.
struct Header<'a> {
    scene: Arc<super::Scene>,
    image: &'a ImageCheck,
    path: PathBuf,
    size: (u32, u32),
}

impl<'a> Header<'a> {
    /// Finds the RGB file of `image` in `scene` and reads its size from its header.
    fn read(scene: &Arc<super::Scene>, image: &'a ImageCheck) -> Result<Header<'a>> {
        let path = scene.rgb_path(image.im_id)?;
        let size = header_size(&path)?;
        Ok(Header { scene: scene.clone(), image, path, size })
    }

    /// The checks after the header: the size (see [`SplitSizes`]), `cam_K` and the masks.
    fn check(self, sizes: &SplitSizes) -> Result<()> {
        let Header { scene, image, path, size: (w, h) } = self;
        if let Some(why) = sizes.refusal((w, h)) {
            return Err(Error::data(path.display().to_string(), why));
        }
        let k = scene.intrinsics(image.im_id)?;
        if !k.centre_inside((w, h)) {
            return Err(Error::data(
                format!("{}: image {}: cam_K", scene.dir().join("scene_camera.json").display(), image.im_id),
                format!("the principal point ({}, {}) lies outside the {w}×{h} image", k.cx, k.cy),
            ));
        }
        for &(gt_id, visible) in &image.masks {
            let mask = scene.mask_path(image.im_id, gt_id, visible);
            let size = header_size(&mask)?;
            if size != (w, h) {
                return Err(size_differs(&mask, size, (w, h), &path));
            }
        }
        Ok(())
    }
}

/// The (width, height) in the header of the PNG or JPEG file `path`, after checking that the file ends
/// with the end marker of its format (so a cut-off file is found without decoding it, see
/// [`check_complete`]).
pub fn header_size(path: &Path) -> Result<(u32, u32)> {
    if !path.is_file() {
        return Err(Error::missing(path.display().to_string(), "missing"));
    }
    let format = image::ImageFormat::from_path(path).ok();
    let size = match format {
        Some(image::ImageFormat::Jpeg) => jpeg_size(path)?,
        _ => image::image_dimensions(path).map_err(|source| Error::image(path.to_path_buf(), source))?,
    };
    check_complete(path, format)?;
    Ok(size)
}

/// Checks that the file `path`, a PNG or JPEG as `format` says, holds its whole image, so that a cut-off
/// file is found without decoding it: a file that ends with its format's end (PNG's `IEND` chunk, JPEG's
/// EOI, as BOP's images do) is read no further than its last bytes; any other is walked to its end
/// ([`super::image_end`]), so data appended after the image pass. A file of another format passes.
pub fn check_complete(path: &Path, format: Option<image::ImageFormat>) -> Result<()> {
    let Some(ending) = Ending::of(format) else { return Ok(()) };
    let end = ending.last_bytes();
    if file_tail(path, end.len() as u64)? == end
        || ending.reached(&std::fs::read(path).map_err(|e| Error::io(path, e))?)
    {
        return Ok(());
    }
    Err(Error::malformed(path, None, "the file is cut off: it lacks its format's end marker"))
}

/// The (width, height) of the JPEG file `path` from its frame header (SOF), reading only the segments
/// before it (the image crate's JPEG decoder reads the whole file to find it).
fn jpeg_size(path: &Path) -> Result<(u32, u32)> {
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut r = std::io::BufReader::with_capacity(4096, file);
    let bad = |msg: &str| Error::malformed(path, None, format!("not a readable JPEG file: {msg}"));
    let read = |r: &mut std::io::BufReader<std::fs::File>, buf: &mut [u8]| {
        r.read_exact(buf).map_err(|e| match e.kind() {
            std::io::ErrorKind::UnexpectedEof => bad("the file is cut off before its frame header"),
            _ => Error::io(path, e),
        })
    };
    let mut two = [0u8; 2];
    read(&mut r, &mut two)?;
    if two != [0xFF, 0xD8] {
        return Err(bad("it does not start with the SOI marker"));
    }
    loop {
        read(&mut r, &mut two)?;
        if two[0] != 0xFF {
            return Err(bad("a segment does not start with 0xFF"));
        }
        let mut marker = two[1];
        while marker == 0xFF {
            read(&mut r, &mut two[..1])?;
            marker = two[0];
        }
        match marker {
            0x01 | 0xD0..=0xD8 => continue,
            0xD9 | 0xDA => return Err(bad("no frame header (SOF) before the image data")),
            _ => {}
        }
        read(&mut r, &mut two)?;
        let len = u16::from_be_bytes(two);
        if len < 2 {
            return Err(bad("a segment length below 2"));
        }
        if matches!(marker, 0xC0..=0xCF) && !matches!(marker, 0xC4 | 0xC8 | 0xCC) {
            let mut frame = [0u8; 5];
            read(&mut r, &mut frame)?;
            let (h, w) = (u16::from_be_bytes([frame[1], frame[2]]), u16::from_be_bytes([frame[3], frame[4]]));
            if w == 0 || h == 0 {
                return Err(bad("the frame header gives a width or height of 0"));
            }
            return Ok((u32::from(w), u32::from(h)));
        }
        r.seek_relative(i64::from(len) - 2).map_err(|e| Error::io(path, e))?;
    }
}

/// The last `n` bytes of `path` (all of them when it is shorter).
fn file_tail(path: &Path, n: u64) -> Result<Vec<u8>> {
    let mut file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let len = file.metadata().map_err(|e| Error::io(path, e))?.len();
    file.seek(SeekFrom::Start(len.saturating_sub(n))).map_err(|e| Error::io(path, e))?;
    let mut tail = Vec::with_capacity(n as usize);
    file.read_to_end(&mut tail).map_err(|e| Error::io(path, e))?;
    Ok(tail)
}

/// Reads the `set` mesh of every object of `objects` (in parallel, into the dataset's cache), returning
/// every problem: an object without a `models_info.json` entry, a mesh that is missing, malformed, empty
/// or holds a non-finite vertex.
pub fn check_models(dataset: &Dataset, objects: &[u32], set: super::ModelSet) -> Vec<Error> {
    let mut problems: Vec<Error> =
        objects.par_iter().filter_map(|&id| dataset.model(id, set).err()).collect();
    problems.sort_by_key(|e| e.to_string());
    problems
}
