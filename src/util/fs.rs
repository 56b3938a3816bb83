//! File helpers shared by every writer: atomic writes (PNG images too), and text and JSON reading with
//! path-aware errors.

use crate::error::{Error, Result};
use serde::de::{DeserializeOwned, DeserializeSeed, MapAccess, Visitor};
use std::collections::BTreeMap;
use std::io::Write;
use std::marker::PhantomData;
use std::path::{Path, PathBuf};

/// Writes `bytes` to `path` atomically: a temporary file in the same folder, flushed, then renamed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = tmp_path(path);
    let mut file = std::fs::File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
    file.write_all(bytes).map_err(|e| Error::io(&tmp, e))?;
    file.sync_all().map_err(|e| Error::io(&tmp, e))?;
    drop(file);
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}

/// Writes a safetensors file's `bytes` to `path` atomically, its header's keys sorted: the safetensors crate
/// writes the metadata in `HashMap` order, which changes from process to process, so that the same tensors and
/// metadata would give other bytes. A header that does not parse is written as it is.
pub fn write_safetensors_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, &sorted_safetensors_header(bytes))
}

/// `bytes` with the header rewritten with its keys in order, padded with spaces to its former length (the
/// same keys and values take as many bytes in any order; where it would not fit, `bytes` as they are).
fn sorted_safetensors_header(bytes: &[u8]) -> Vec<u8> {
    let Some(len) = bytes.get(..8).map(|b| u64::from_le_bytes(b.try_into().unwrap_or_default()) as usize)
    else {
        return bytes.to_vec();
    };
    let Some(header) = bytes.get(8..8 + len) else { return bytes.to_vec() };
    // serde_json's maps (without its preserve_order feature) keep their keys sorted.
    let Ok(value) = serde_json::from_slice::<serde_json::Value>(header) else { return bytes.to_vec() };
    let Ok(mut sorted) = serde_json::to_vec(&value) else { return bytes.to_vec() };
    if sorted.len() > len {
        return bytes.to_vec();
    }
    sorted.resize(len, b' ');
    let mut out = bytes.to_vec();
    out[8..8 + len].copy_from_slice(&sorted);
    out
}

/// Encodes `img` as PNG and writes it to `path` atomically.
pub fn write_png(path: &Path, img: &image::RgbImage) -> Result<()> {
    let mut bytes = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)
        .map_err(|source| Error::image(path.to_path_buf(), source))?;
    write_atomic(path, &bytes)
}

/// Writes and removes a probe file in the folder `dir`, the one sure test that files can be written there
/// (permissions, ACLs, a read-only file system); a probe left by a process killed in between is overwritten
/// by the next.
pub fn probe_writable(dir: &Path) -> std::io::Result<()> {
    let probe = dir.join(".dprost-write-probe.tmp");
    std::fs::write(&probe, b"")?;
    std::fs::remove_file(&probe)
}

/// The temporary sibling `write_atomic` writes before renaming onto `path`.
pub fn tmp_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().map(|n| n.to_os_string()).unwrap_or_default();
    name.push(".tmp");
    path.with_file_name(name)
}

/// Serialises `value` as pretty JSON and writes it atomically to `path`.
pub fn write_json_atomic<T: serde::Serialize + ?Sized>(path: &Path, value: &T) -> Result<()> {
    let mut bytes = serde_json::to_vec_pretty(value)
        .map_err(|source| Error::malformed(path, None, format!("cannot be written as JSON: {source}")))?;
    bytes.push(b'\n');
    write_atomic(path, &bytes)
}

/// The UTF-8 byte order mark that some Windows editors put at the start of a text file.
const BOM: &[u8] = b"\xEF\xBB\xBF";

/// The bytes of the file `path` after its byte order mark, if any.
fn read_past_bom(path: &Path) -> Result<Vec<u8>> {
    let mut bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    if bytes.starts_with(BOM) {
        bytes.drain(..BOM.len());
    }
    Ok(bytes)
}

/// Reads a UTF-8 text file without its byte order mark, if any; bytes that are not UTF-8 are a format error
/// naming the line they are on.
pub fn read_text(path: &Path) -> Result<String> {
    String::from_utf8(read_past_bom(path)?).map_err(|e| {
        let at = e.utf8_error().valid_up_to();
        let line = e.as_bytes()[..at].iter().filter(|&&b| b == b'\n').count() + 1;
        Error::malformed(path, Some(line), format!("not UTF-8 text (an invalid byte at offset {at})"))
    })
}

/// Reads and parses a JSON file (after a byte order mark, if any); errors name the file, the line serde read
/// up to and the field at fault (see [`parse_json`]).
pub fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T> {
    parse_json(path, &read_past_bom(path)?)
}

/// Parses `bytes`, the content of the JSON file `path`; an error names the file, the line serde read up to
/// and the field at fault (as in ``field `[2].bbox`: ``).
pub fn parse_json<T: DeserializeOwned>(path: &Path, bytes: &[u8]) -> Result<T> {
    parse_tracked(path, bytes, PhantomData::<T>, |at| {
        (!at.is_empty()).then(|| format!("field `{}`", joined(at)))
    })
}

/// Parses `bytes`, the JSON file `path`, with `seed`, tracking where in the file each value is: an error is
/// [`Error::json_entry`] of what `place` makes of the path of the value at fault (its segments, `[i]` for a
/// list's item and the key for an object's).
fn parse_tracked<'de, S: DeserializeSeed<'de>>(
    path: &Path,
    bytes: &'de [u8],
    seed: S,
    place: impl FnOnce(&[String]) -> Option<String>,
) -> Result<S::Value> {
    let mut track = serde_path_to_error::Track::new();
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let read = seed
        .deserialize(serde_path_to_error::Deserializer::new(&mut de, &mut track))
        .and_then(|value| de.end().map(|()| value));
    read.map_err(|source| {
        let segments: Vec<String> = track.path().iter().map(segment).collect();
        Error::json_entry(path, place(&segments).as_deref(), source)
    })
}

/// A segment of a value's path as [`parse_tracked`] joins them: `[i]` for a list's item, `.key` for an
/// object's entry.
fn segment(segment: &serde_path_to_error::Segment) -> String {
    match segment {
        serde_path_to_error::Segment::Seq { index } => format!("[{index}]"),
        other => format!(".{other}"),
    }
}

/// The path of segments made by [`segment`], without a leading dot: `[0].obj_id`, `diameter`.
fn joined(segments: &[String]) -> String {
    let path = segments.concat();
    path.strip_prefix('.').map(str::to_string).unwrap_or(path)
}

/// Reads the JSON file `path` as a value, refusing a key given twice in one object (see
/// [`super::json::UniqueKeys`]).
pub fn read_json_value(path: &Path) -> Result<serde_json::Value> {
    read_json::<super::json::UniqueKeys>(path).map(|v| v.0)
}

/// Reads a JSON object keyed by ids (`{"1": …, "2": …}`, as BOP's `models_info.json` and scene files are):
/// an entry that does not match `V` is an error naming `what` and its key and the field at fault (as in
/// ``object 5, field `diameter`: ``), with the line serde read up to; a key that is not an id, or an id
/// given twice, is one too.
pub fn read_json_by_id<V: DeserializeOwned>(path: &Path, what: &str) -> Result<BTreeMap<u32, V>> {
    let json = read_past_bom(path)?;
    let seed = ById { what, entries: PhantomData };
    parse_tracked(path, &json, seed, |at| {
        let (key, field) = at.split_first()?;
        let entry = format!("{what} {}", key.trim_start_matches('.'));
        Some(if field.is_empty() { entry } else { format!("{entry}, field `{}`", joined(field)) })
    })
}

/// The reader of [`read_json_by_id`].
struct ById<'a, V> {
    what: &'a str,
    entries: PhantomData<V>,
}

impl<'de, V: serde::Deserialize<'de>> DeserializeSeed<'de> for ById<'_, V> {
    type Value = BTreeMap<u32, V>;

    fn deserialize<D: serde::Deserializer<'de>>(self, d: D) -> std::result::Result<Self::Value, D::Error> {
        d.deserialize_map(self)
    }
}

impl<'de, V: serde::Deserialize<'de>> Visitor<'de> for ById<'_, V> {
    type Value = BTreeMap<u32, V>;

    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        write!(f, "an object keyed by {} id", self.what)
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> std::result::Result<Self::Value, A::Error> {
        let mut entries = BTreeMap::new();
        while let Some(key) = map.next_key::<String>()? {
            let id = key.parse::<u32>().map_err(|_| {
                serde::de::Error::custom(format!("key \"{key}\": expected {} id, a whole number", self.what))
            })?;
            if entries.contains_key(&id) {
                return Err(serde::de::Error::custom(format!(
                    "{} {id} is given twice (key \"{key}\"): give each id once",
                    self.what
                )));
            }
            entries.insert(id, map.next_value::<V>()?);
        }
        Ok(entries)
    }
}

/// Creates `dir` and its parents, with an error that names it.
pub fn create_dir_all(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| match dir.ancestors().find(|a| a.is_file()) {
        Some(file) => {
            let msg = format!("is a file, so {} cannot be made as a folder", dir.display());
            Error::io(file, std::io::Error::new(e.kind(), msg))
        }
        None => Error::io(dir, e),
    })
}

/// Removes the file `path` if it exists, with an error that names it otherwise.
pub fn remove_file_if_exists(path: &Path) -> Result<()> {
    match std::fs::remove_file(path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(Error::io(path, e)),
        _ => Ok(()),
    }
}

/// Removes the folder `dir` and everything in it if it exists, with an error that names it otherwise.
pub fn remove_dir_all_if_exists(dir: &Path) -> Result<()> {
    match std::fs::remove_dir_all(dir) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(Error::io(dir, e)),
        _ => Ok(()),
    }
}

/// The names of the entries of the folder `dir`.
pub fn names_in(dir: &Path) -> Result<Vec<String>> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    entries
        .map(|e| e.map(|e| e.file_name().to_string_lossy().into_owned()).map_err(|e| Error::io(dir, e)))
        .collect()
}

/// Whether the folder `dir` is missing or has no entries; an error names it where it cannot be read (a file
/// among them).
pub fn is_missing_or_empty(dir: &Path) -> Result<bool> {
    match std::fs::read_dir(dir) {
        Ok(mut entries) => Ok(entries.next().is_none()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(true),
        Err(e) => Err(Error::io(dir, e)),
    }
}

/// Up to five names, then how many more.
pub fn listed_names(names: &[String]) -> String {
    const SHOWN: usize = 5;
    let mut text = names[..names.len().min(SHOWN)].join(", ");
    if names.len() > SHOWN {
        text.push_str(&format!(" and {} more", names.len() - SHOWN));
    }
    text
}

/// `path` made absolute against the working folder, with `.` and `..` components resolved lexically.
pub fn absolute(path: &Path) -> Result<PathBuf> {
    let full = std::path::absolute(path).map_err(|e| Error::io(path, e))?;
    let mut out = PathBuf::new();
    for part in full.components() {
        match part {
            std::path::Component::CurDir => {}
            std::path::Component::ParentDir => {
                out.pop();
            }
            other => out.push(other),
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_folder_is_missing_or_empty_until_it_holds_an_entry_and_a_file_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let sub = dir.path().join("sub");
        assert!(is_missing_or_empty(&sub).unwrap(), "missing");
        std::fs::create_dir(&sub).unwrap();
        assert!(is_missing_or_empty(&sub).unwrap(), "empty");
        std::fs::write(sub.join("f"), "").unwrap();
        assert!(!is_missing_or_empty(&sub).unwrap(), "holds a file");
        let err = is_missing_or_empty(&sub.join("f")).expect_err("a file is not a folder").to_string();
        assert!(err.contains("sub/f"), "{err}");
    }

    #[test]
    fn a_folder_under_a_file_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("report.md");
        std::fs::write(&file, "x").unwrap();
        for target in [file.clone(), file.join("out")] {
            let err = create_dir_all(&target).unwrap_err().to_string();
            assert!(err.starts_with(&format!("{}: is a file", file.display())), "{err}");
        }
        create_dir_all(&dir.path().join("a/b")).unwrap();
        assert!(dir.path().join("a/b").is_dir());
    }

    #[test]
    fn safetensors_files_of_the_same_tensors_and_metadata_are_the_same_bytes() {
        use safetensors::{tensor::TensorView, Dtype, SafeTensors};
        let raw: Vec<u8> = [1.5f32, -2.0, 3.25].iter().flat_map(|v| v.to_le_bytes()).collect();
        let keys = ["format", "lr", "beta1", "beta2", "eps", "steps", "obj_id", "radius"];
        let write = |path: &Path| {
            // A new map each time: its iteration order changes from one map to the next.
            let meta: std::collections::HashMap<String, String> =
                keys.iter().map(|k| (k.to_string(), format!("value of {k}"))).collect();
            let view = TensorView::new(Dtype::F32, vec![3], &raw).unwrap();
            let bytes = safetensors::serialize([("w", view)], Some(meta)).unwrap();
            write_safetensors_atomic(path, &bytes).unwrap();
            std::fs::read(path).unwrap()
        };
        let dir = tempfile::tempdir().unwrap();
        let first = write(&dir.path().join("a.safetensors"));
        for i in 0..8 {
            assert_eq!(write(&dir.path().join(format!("{i}.safetensors"))), first, "write {i}");
        }
        let header = String::from_utf8_lossy(&first[8..]).to_string();
        let at = |k: &str| header.find(&format!("\"{k}\"")).unwrap();
        let mut sorted = keys;
        sorted.sort();
        assert!(sorted.windows(2).all(|w| at(w[0]) < at(w[1])), "keys in order: {header}");
        let st = SafeTensors::deserialize(&first).unwrap();
        assert_eq!(st.tensor("w").unwrap().data(), &raw[..]);
        let (_, meta) = SafeTensors::read_metadata(&first).unwrap();
        assert_eq!(meta.metadata().as_ref().unwrap()["radius"], "value of radius");
    }
}
