//! What `dprost predict` reads: the images (a file, a folder or a list), the camera (one for all images or
//! one per image name) and the boxes (a detections file keyed by image, or boxes for every image).

use super::{RESULTS_CSV, SUMMARY_JSON};
use crate::bop::{read_keyed_detections, ImageKey};
use crate::error::{Error, Result};
use crate::geometry::Intrinsics;
use crate::inference::ObjectBox;
use crate::util::fs::{absolute, read_json_value, read_text};
use serde_json::{Map, Value};
use std::collections::{BTreeMap, HashMap};
use std::ffi::OsStr;
use std::path::{Path, PathBuf};

/// Which images to run on.
#[derive(Debug, Clone, PartialEq)]
pub enum ImageSource {
    /// One image file.
    File(PathBuf),
    /// Every `.png`, `.jpg` and `.jpeg` file of a folder, sorted by name.
    Dir(PathBuf),
    /// A text file with one image path a line (relative to the list's folder; blank lines and lines
    /// starting with `#` are skipped), each checked to exist before any image is read.
    List(PathBuf),
}

/// One input image and the names it is looked up by.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageRef {
    /// The file, as given.
    pub path: PathBuf,
    /// Its BOP scene and image ids when it sits at `SCENE/rgb/IMAGE.png` or `SCENE/gray/IMAGE.png` (scene
    /// and image all digits), wherever it is run from.
    pub bop: Option<(u32, u32)>,
    /// The names camera and detection keys may use: the file name, its stem, the stem as a number, and
    /// `SCENE/IMAGE` for a BOP image.
    pub keys: Vec<String>,
    /// The output name: `SSSSSS_IIIIII` for a BOP image, else the stem (read lossily where it is not
    /// UTF-8, each bad byte as U+FFFD).
    pub name: String,
}

/// The folders of a BOP scene that hold its images.
const BOP_IMAGE_FOLDERS: [&str; 2] = ["rgb", "gray"];

impl ImageRef {
    /// The names and ids of the image at `path`; the ids are read from the path made absolute as spelled
    /// (`..` and `.` taken out), else from it with its folder canonicalised, so that they depend neither on
    /// how the path is spelled nor on a link to a scene or its image folder.
    pub fn new(path: PathBuf) -> Self {
        let lossy = |n: Option<&OsStr>| n.map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let (file, stem) = (lossy(path.file_name()), lossy(path.file_stem()));
        let number = whole_number(&stem);
        let bop = number.and_then(|im| {
            let spellings = [absolute(&path).ok(), in_canonical_folder(&path)];
            spellings.into_iter().flatten().find_map(|p| bop_scene(&p)).map(|scene| (scene, im))
        });
        let mut keys = vec![file, stem.clone()];
        keys.extend(number.map(|n| n.to_string()));
        keys.extend(bop.map(|(s, i)| format!("{s}/{i}")));
        keys.dedup();
        let name = bop.map_or(stem, |(s, i)| format!("{s:06}_{i:06}"));
        ImageRef { path, bop, keys, name }
    }
}

/// The scene of the image at `path` when it lies in a BOP scene's image folder (`SCENE/rgb` or
/// `SCENE/gray`, SCENE all digits).
fn bop_scene(path: &Path) -> Option<u32> {
    let folder = path.parent()?;
    let in_image_folder =
        folder.file_name().and_then(OsStr::to_str).is_some_and(|n| BOP_IMAGE_FOLDERS.contains(&n));
    folder.parent()?.file_name()?.to_str().and_then(whole_number).filter(|_| in_image_folder)
}

/// `path` with its folder canonicalised (absolute, without `.`, `..` or links), its file name as it is; `None`
/// when the folder cannot be canonicalised or `path` has no file name.
pub(super) fn in_canonical_folder(path: &Path) -> Option<PathBuf> {
    let folder = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    Some(std::fs::canonicalize(folder).ok()?.join(path.file_name()?))
}

/// The BOP scene whose `scene_camera.json` the camera file `path` is (the file of that name in a folder
/// named by a number, as spelled or with links followed), or `None`.
pub fn camera_scene(path: &Path) -> Option<u32> {
    let scene = |p: PathBuf| {
        let folder = p.parent()?.file_name()?.to_str()?;
        (p.file_name()? == "scene_camera.json").then(|| whole_number(folder)).flatten()
    };
    [absolute(path).ok(), in_canonical_folder(path)].into_iter().flatten().find_map(scene)
}

/// `text` as a number when it is all ASCII digits.
fn whole_number(text: &str) -> Option<u32> {
    text.bytes().all(|b| b.is_ascii_digit()).then(|| text.parse().ok()).flatten()
}

/// Whether `path` has an image extension the decoder reads.
fn is_image(path: &Path) -> bool {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or_default().to_ascii_lowercase();
    matches!(ext.as_str(), "png" | "jpg" | "jpeg")
}

/// The images of `source`, in order; an error when there are none, a listed one does not exist or two would
/// get the same output name.
pub fn list_images(source: &ImageSource) -> Result<Vec<ImageRef>> {
    let (paths, origin): (Vec<PathBuf>, &Path) = match source {
        ImageSource::File(path) => {
            check_given("--image", path)?;
            if path.is_dir() {
                return Err(Error::argument(
                    format!("--image {}", path.display()),
                    "is a folder: --images runs on a folder's images",
                ));
            }
            (vec![path.clone()], path)
        }
        ImageSource::Dir(dir) => {
            check_given("--images", dir)?;
            let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
            let (mut paths, mut hidden) = (Vec::new(), 0);
            for entry in entries {
                let path = entry.map_err(|e| Error::io(dir, e))?.path();
                if !(path.is_file() && is_image(&path)) {
                    continue;
                }
                if path.file_name().is_some_and(|n| n.as_encoded_bytes().starts_with(b".")) {
                    hidden += 1;
                } else {
                    paths.push(path);
                }
            }
            if hidden > 0 {
                crate::util::progress::warn_note(&format!(
                    "left out {hidden} hidden image file(s) of {} (names starting with `.`, as the `._*` files \
                     macOS copies beside each image)",
                    dir.display()
                ));
            }
            paths.sort();
            (paths, dir)
        }
        ImageSource::List(list) => {
            check_given("--list", list)?;
            let text = read_text(list)?;
            let base = list.parent().unwrap_or(Path::new("."));
            let listed: Vec<(usize, PathBuf)> = text
                .lines()
                .map(str::trim)
                .enumerate()
                .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'))
                .map(|(i, l)| (i + 1, base.join(l)))
                .collect();
            check_listed(list, &listed)?;
            (listed.into_iter().map(|(_, path)| path).collect(), list)
        }
    };
    if paths.is_empty() {
        return Err(Error::data(origin.display().to_string(), "no images (.png, .jpg or .jpeg) to run on"));
    }
    let images: Vec<ImageRef> = paths.into_iter().map(ImageRef::new).collect();
    let origin = origin.display().to_string();
    if let Some(own) = images.iter().find(|i| format!("{}.json", i.name) == SUMMARY_JSON) {
        return Err(Error::data(
            origin,
            format!(
                "{} would write `{SUMMARY_JSON}`, the name of the run's own summary: rename the image",
                own.path.display()
            ),
        ));
    }
    let mut names = BTreeMap::new();
    for image in &images {
        if let Some(first) = names.insert(image.name.as_str(), &image.path) {
            let (path, json) = (image.path.display(), format!("`{}.json`", image.name));
            let clash = if *first == image.path {
                format!("{path} is listed twice (each would write {json})")
            } else {
                format!("{path} and {} would both write {json}", first.display())
            };
            return Err(Error::data(origin, format!("{clash}: give each image once, under distinct names")));
        }
    }
    let mut ids = BTreeMap::new();
    for (n, image) in images.iter().enumerate() {
        let (scene_id, im_id) = csv_id(image, n);
        if let Some(first) = ids.insert((scene_id, im_id), &image.path) {
            return Err(Error::data(
                origin,
                format!(
                    "{} and {} would both be scene {scene_id} image {im_id} in {RESULTS_CSV} (an image \
                     outside a BOP layout is scene 0, its place in the input as image id): list them apart",
                    first.display(),
                    image.path.display()
                ),
            ));
        }
    }
    Ok(images)
}

/// Refuses the file or folder `path` that `flag` names when nothing is there: an [`Error::Io`] of kind
/// `NotFound` naming the path and the flag.
pub(super) fn check_given(flag: &str, path: &Path) -> Result<()> {
    if path.exists() {
        return Ok(());
    }
    Err(Error::missing(path, format!("does not exist (given to {flag})")))
}

/// Refuses, all at once, the entries of the image list `list` (each with its 1-based line, blank and `#`
/// lines counted) that name no file (nothing, or a folder): each an [`Error::Io`] of kind `NotFound`, as a missing `--image` is,
/// naming the image, the list and the line.
fn check_listed(list: &Path, listed: &[(usize, PathBuf)]) -> Result<()> {
    let missing = listed
        .iter()
        .filter(|(_, path)| !path.is_file())
        .map(|(line, path)| {
            let what = if path.is_dir() { "is a folder, not an image" } else { "does not exist" };
            Error::missing(path, format!("{what} (--list {}, line {line})", list.display()))
        })
        .collect();
    Error::check_all(format!("--list {}", list.display()), missing)
}

/// The scene and image ids of the `n`-th input image in the results CSV: its BOP ids, else scene 0 and `n`.
pub fn csv_id(image: &ImageRef, n: usize) -> (u32, u32) {
    image.bop.unwrap_or((0, n as u32))
}

/// The camera of every image: one for all, or one per image name.
#[derive(Debug, Clone)]
pub enum Cameras {
    /// The same camera for every image.
    One(Camera),
    /// A file keyed by image name (file name, stem or image id, as `scene_camera.json`), each entry read
    /// when its image comes.
    PerImage {
        /// The file.
        path: PathBuf,
        /// Its entries.
        entries: Map<String, Value>,
    },
}

impl Cameras {
    /// Reads `path`: a plain `{"fx", "fy", "cx", "cy"}` object (BOP's `camera.json`), one `scene_camera.json`
    /// entry (`{"cam_K": [...]}`), or an object of either keyed by image name (`scene_camera.json` itself).
    pub fn read(path: &Path) -> Result<Cameras> {
        let value = read_json_value(path)?;
        let Value::Object(map) = value else {
            return Err(Error::malformed(
                path,
                None,
                "expected a JSON object: fx, fy, cx, cy, a cam_K, or one per image",
            ));
        };
        if ["fx", "fy", "cx", "cy", "cam_K"].iter().any(|k| map.contains_key(*k)) {
            return Ok(Cameras::One(camera(&map, path, "camera")?));
        }
        if let Some((key, _)) = map.iter().find(|(_, v)| !v.is_object()) {
            return Err(Error::malformed(
                path,
                None,
                format!("entry `{key}`: expected a camera object (fx, fy, cx, cy or cam_K) per image name"),
            ));
        }
        let mut entries = Map::new();
        let mut named: HashMap<String, String> = HashMap::new();
        for (key, value) in map {
            let id = numbers_unpadded(&key);
            if let Some(first) = named.insert(id.clone(), key.clone()) {
                return Err(Error::malformed(
                    path,
                    None,
                    format!("entries `{first}` and `{key}` name the same image: keep one"),
                ));
            }
            entries.insert(id, value);
        }
        Ok(Cameras::PerImage { path: path.to_path_buf(), entries })
    }

    /// Refuses a file keyed by image name where two entries name one of `images` (`000000.png` and `0`),
    /// as it is not clear which is meant.
    pub fn check_one_entry_each(&self, images: &[ImageRef]) -> Result<()> {
        let Cameras::PerImage { path, entries } = self else { return Ok(()) };
        images.iter().try_for_each(|image| {
            let found: Vec<String> =
                image.keys.iter().filter(|k| entries.contains_key(*k)).cloned().collect();
            check_one_key(path, image, &found)
        })
    }

    /// The camera of `image`.
    pub fn get(&self, image: &ImageRef) -> Result<Camera> {
        match self {
            Cameras::One(k) => Ok(*k),
            Cameras::PerImage { path, entries } => {
                let entry = image.keys.iter().find_map(|k| entries.get(k)).ok_or_else(|| {
                    Error::data(
                        format!("{}: camera of {}", path.display(), image.path.display()),
                        format!("no entry for the image (looked for the keys {:?})", image.keys),
                    )
                })?;
                let map = entry.as_object().cloned().unwrap_or_default();
                camera(&map, path, &format!("camera of {}", image.path.display()))
            }
        }
    }
}

/// Refuses the file `file` when more than one of its entries, `found`, names `image` (a malformed file).
fn check_one_key(file: &Path, image: &ImageRef, found: &[String]) -> Result<()> {
    match found {
        [first, second, ..] => Err(Error::malformed(
            file,
            None,
            format!(
                "entries `{first}` and `{second}` both name the image {}: keep one",
                image.path.display()
            ),
        )),
        _ => Ok(()),
    }
}

/// `key` with each `/`-separated part that is a number written without leading zeros (`000001/000042` is
/// `1/42`), as [`ImageRef`]'s keys are.
fn numbers_unpadded(key: &str) -> String {
    let part = |p: &str| match p.parse::<u32>() {
        Ok(n) if p.bytes().all(|b| b.is_ascii_digit()) => n.to_string(),
        _ => p.to_string(),
    };
    key.split('/').map(part).collect::<Vec<_>>().join("/")
}

/// One image's camera: its intrinsics and, where the camera object gives them (as BOP's `camera.json` does),
/// the width and height of the images they are for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// fx, fy, cx, cy in pixels.
    pub k: Intrinsics,
    /// `width` × `height`, pixels.
    pub size: Option<(u32, u32)>,
}

impl Camera {
    /// Checks that the camera is for an image of `size` (width, height), as decoded from a file whose EXIF
    /// orientation is `exif`; `upright` says the image was turned by it. An image whose width and height are
    /// the camera's swapped is said to be turned, not of another size.
    pub fn check_size(&self, camera_file: &Path, size: (u32, u32), exif: u8, upright: bool) -> Result<()> {
        let Some((w, h)) = self.size.filter(|&s| s != size) else { return Ok(()) };
        let (iw, ih) = size;
        // Tags 5 to 8 turn the image by 90°: its width and height swap.
        let turned = (h, w) == size && (5..=8).contains(&exif);
        let hint = if turned && upright {
            " (it is turned by its EXIF orientation: give the camera of the upright image, or leave \
             --exif-orientation at ignore)"
                .to_string()
        } else if turned {
            " (the image is stored turned by its EXIF orientation: use --exif-orientation apply, or give the \
             camera of the image as stored)"
                .to_string()
        } else if (h, w) == size {
            ": width and height are swapped: the image looks turned by 90° against the camera's frame, and no \
             EXIF orientation of its file turns it: turn it back, or give the camera of the image as it is"
                .to_string()
        } else {
            format!(
                ": the intrinsics are for another image size (for this one, scale fx and cx by {}, fy and cy by \
                 {})",
                iw as f64 / w as f64,
                ih as f64 / h as f64
            )
        };
        Err(Error::malformed(
            camera_file,
            None,
            format!("width × height: the camera is for {w}×{h} images, this one is {iw}×{ih}{hint}"),
        ))
    }
}

/// Reads one camera object of `path`: its intrinsics and its optional `width` and `height`.
fn camera(map: &Map<String, Value>, path: &Path, what: &str) -> Result<Camera> {
    let k = intrinsics(map, path, what)?;
    let dimension = |name: &str| -> Result<Option<u32>> {
        let Some(v) = map.get(name) else { return Ok(None) };
        match v.as_u64().and_then(|n| u32::try_from(n).ok()).filter(|&n| n > 0) {
            Some(n) => Ok(Some(n)),
            None => Err(Error::malformed(
                path,
                None,
                format!("{what}: {name}: expected a whole number of pixels > 0, found {v}"),
            )),
        }
    };
    let size = match (dimension("width")?, dimension("height")?) {
        (Some(w), Some(h)) => Some((w, h)),
        (None, None) => None,
        (w, _) => {
            let missing = if w.is_none() { "width" } else { "height" };
            return Err(Error::malformed(
                path,
                None,
                format!("{what}: missing field `{missing}` (width and height come together, or neither)"),
            ));
        }
    };
    Ok(Camera { k, size })
}

/// Reads fx, fy, cx, cy, or a row-major `cam_K` (both only where they agree), from one camera object of
/// `path`; the focal lengths must be finite and positive, the principal point finite.
fn intrinsics(map: &Map<String, Value>, path: &Path, what: &str) -> Result<Intrinsics> {
    let named = ["fx", "fy", "cx", "cy"].iter().any(|k| map.contains_key(*k));
    let k = match map.get("cam_K") {
        Some(k) => {
            let k = cam_k(k, path, what)?;
            if named && intrinsics_named(map, path, what)? != k {
                return Err(Error::malformed(
                    path,
                    None,
                    format!("{what}: fx, fy, cx, cy and cam_K disagree: give one of them"),
                ));
            }
            k
        }
        None => intrinsics_named(map, path, what)?,
    };
    for (name, v) in [("fx", k.fx), ("fy", k.fy), ("cx", k.cx), ("cy", k.cy)] {
        let focal = name.starts_with('f');
        if !v.is_finite() || (focal && v <= 0.0) {
            let expected = if focal { "a finite number > 0" } else { "a finite number" };
            return Err(Error::malformed(
                path,
                None,
                format!("{what}: {name}: expected {expected}, found {v}"),
            ));
        }
    }
    Ok(k)
}

/// Reads a row-major `cam_K` of `path`.
fn cam_k(k: &Value, path: &Path, what: &str) -> Result<Intrinsics> {
    let values: Option<Vec<f64>> = k.as_array().and_then(|a| a.iter().map(Value::as_f64).collect());
    match values.as_deref() {
        Some(&[fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]) => Ok(Intrinsics { fx, fy, cx, cy }),
        _ => Err(Error::malformed(
            path,
            None,
            format!("{what}: cam_K: expected 9 numbers [fx, 0, cx, 0, fy, cy, 0, 0, 1], found {k}"),
        )),
    }
}

/// Reads the fields fx, fy, cx and cy of one camera object of `path`.
fn intrinsics_named(map: &Map<String, Value>, path: &Path, what: &str) -> Result<Intrinsics> {
    let field = |name: &str| -> Result<f64> {
        let v = map.get(name).ok_or_else(|| {
            Error::malformed(
                path,
                None,
                format!("{what}: missing field `{name}` (expected fx, fy, cx, cy or cam_K)"),
            )
        })?;
        v.as_f64().ok_or_else(|| {
            Error::malformed(path, None, format!("{what}: {name}: expected a number, found {v}"))
        })
    };
    Ok(Intrinsics { fx: field("fx")?, fy: field("fy")?, cx: field("cx")?, cy: field("cy")? })
}

/// Where the boxes of each image come from.
#[derive(Debug, Clone, PartialEq)]
pub enum BoxInput {
    /// A detections file: the BOP'22 list or the GDR-Net map, keyed by `SCENE/IMAGE` or by image name.
    Detections(PathBuf),
    /// The same boxes in every image.
    Boxes(Vec<ObjectBox>),
}

/// The boxes of every image, read once.
#[derive(Debug, Clone)]
pub enum Boxes {
    /// Detections by image.
    Keyed(HashMap<ImageKey, Vec<ObjectBox>>),
    /// The same boxes in every image.
    Same(Vec<ObjectBox>),
}

impl Boxes {
    /// Reads `input`.
    pub fn read(input: &BoxInput) -> Result<Boxes> {
        match input {
            BoxInput::Boxes(b) => Ok(Boxes::Same(b.clone())),
            BoxInput::Detections(path) => {
                let mut map: HashMap<ImageKey, Vec<ObjectBox>> = HashMap::new();
                for d in read_keyed_detections(path)? {
                    map.entry(d.image).or_default().push(ObjectBox {
                        obj_id: d.obj_id,
                        bbox: d.bbox,
                        score: d.score,
                    });
                }
                Ok(Boxes::Keyed(map))
            }
        }
    }

    /// Refuses a detections file `file` where two entries name one of `images` (`000000.png` and `1/0`),
    /// whose boxes would otherwise be refined twice.
    pub fn check_one_entry_each(&self, file: &Path, images: &[ImageRef]) -> Result<()> {
        let Boxes::Keyed(map) = self else { return Ok(()) };
        images.iter().try_for_each(|image| {
            let found: Vec<String> = keys_of(image).filter(|k| map.contains_key(k)).map(shown).collect();
            check_one_key(file, image, &found)
        })
    }

    /// The boxes of `image`, each with its place in the file's entry of the image (among the `--box`
    /// flags, for boxes of every image), ordered by object id and then by descending score (the order
    /// `dprost eval --run` refines an image's targets in).
    pub fn get(&self, image: &ImageRef) -> Vec<(usize, ObjectBox)> {
        let mut out: Vec<(usize, ObjectBox)> = match self {
            Boxes::Same(b) => b.iter().copied().enumerate().collect(),
            Boxes::Keyed(map) => keys_of(image)
                .filter_map(|k| map.get(&k))
                .flat_map(|b| b.iter().copied().enumerate())
                .collect(),
        };
        out.sort_by(|(_, a), (_, b)| a.obj_id.cmp(&b.obj_id).then(b.score.total_cmp(&a.score)));
        out
    }
}

/// The keys a detections file may name `image` by: its BOP ids, then its names.
fn keys_of(image: &ImageRef) -> impl Iterator<Item = ImageKey> + '_ {
    let bop = image.bop.map(|(scene_id, im_id)| ImageKey::Bop { scene_id, im_id });
    bop.into_iter().chain(image.keys.iter().map(|k| ImageKey::Name(k.clone())))
}

/// A detections file's key as a message shows it.
fn shown(key: ImageKey) -> String {
    match key {
        ImageKey::Bop { scene_id, im_id } => format!("{scene_id}/{im_id}"),
        ImageKey::Name(name) => name,
    }
}
