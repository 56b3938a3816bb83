//! A PLY reader for BOP models: ascii, binary little- and big-endian; positions, normals, vertex
//! colours, texture coordinates per vertex or per face corner and `comment TextureFile`; polygon faces
//! triangulated.

use super::triangulate::triangulate;
use super::Mesh;
use crate::error::{Error, Result};
use crate::util::progress::WarnedFiles;
use nalgebra::Vector3;
use std::io::{BufRead, BufReader, Read};
use std::path::Path;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    /// The largest value of an integer type (a colour of that type at full intensity); 1 for floats.
    fn full_scale(self) -> f64 {
        match self {
            Scalar::I8 => i8::MAX.into(),
            Scalar::U8 => u8::MAX.into(),
            Scalar::I16 => i16::MAX.into(),
            Scalar::U16 => u16::MAX.into(),
            Scalar::I32 => i32::MAX.into(),
            Scalar::U32 => u32::MAX.into(),
            Scalar::F32 | Scalar::F64 => 1.0,
        }
    }

    /// Whether the type holds integers.
    fn is_integer(self) -> bool {
        !matches!(self, Scalar::F32 | Scalar::F64)
    }

    /// The least value of an integer type.
    fn least(self) -> f64 {
        match self {
            Scalar::I8 => i8::MIN.into(),
            Scalar::I16 => i16::MIN.into(),
            Scalar::I32 => i32::MIN.into(),
            _ => 0.0,
        }
    }

    /// The type's name in a PLY header.
    fn name(self) -> &'static str {
        match self {
            Scalar::I8 => "char",
            Scalar::U8 => "uchar",
            Scalar::I16 => "short",
            Scalar::U16 => "ushort",
            Scalar::I32 => "int",
            Scalar::U32 => "uint",
            Scalar::F32 => "float",
            Scalar::F64 => "double",
        }
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }
}

#[derive(Debug, Clone)]
enum Property {
    Scalar { name: String, ty: Scalar },
    List { name: String, count: Scalar, item: Scalar },
}

impl Property {
    fn name(&self) -> &str {
        match self {
            Property::Scalar { name, .. } | Property::List { name, .. } => name,
        }
    }
}

#[derive(Debug)]
struct Element {
    name: String,
    count: usize,
    props: Vec<Property>,
    /// The header line that declares it.
    line: Option<usize>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Encoding {
    Ascii,
    BinaryLe,
    BinaryBe,
}

/// Reads a PLY mesh. Errors name the file and, for header problems, the line. Element counts are checked
/// against the file's size before anything is allocated for them.
pub fn read_ply(path: &Path) -> Result<Mesh> {
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let file_len = file.metadata().map_err(|e| Error::io(path, e))?.len();
    let mut reader = BufReader::new(file);
    let (encoding, elements, texture, header_len, header_lines) = read_header(path, &mut reader)?;
    check_counts(path, encoding, &elements, file_len.saturating_sub(header_len))?;
    let mut source: Box<dyn ValueSource> = match encoding {
        Encoding::Ascii => Box::new(AsciiSource { reader, tokens: Vec::new(), line: header_lines }),
        Encoding::BinaryLe => Box::new(BinarySource { reader, big_endian: false }),
        Encoding::BinaryBe => Box::new(BinarySource { reader, big_endian: true }),
    };
    let mut mesh = Mesh {
        texture_file: texture.as_ref().map(|(t, _)| path.parent().unwrap_or(Path::new(".")).join(t)),
        texture_named_at: texture.as_ref().map(|&(_, line)| (path.to_path_buf(), line)),
        ..Mesh::default()
    };
    let mut saw_vertex = false;
    let mut polygons = Polygons::default();
    for element in &elements {
        match element.name.as_str() {
            "vertex" => {
                read_vertices(path, element, source.as_mut(), &mut mesh)?;
                saw_vertex = true;
            }
            "face" => {
                let vertices = saw_vertex.then_some(mesh.vertices.len());
                polygons = read_faces(path, element, vertices, source.as_mut())?
            }
            _ => skip_element(path, element, source.as_mut())?,
        }
    }
    if !saw_vertex {
        return Err(Error::malformed(path, None, "no 'element vertex' in the header"));
    }
    let n = mesh.vertices.len() as u32;
    if let Some(bad) = polygons.corners.iter().copied().enumerate().find(|&(_, i)| i >= n) {
        let face = polygons.ends.partition_point(|&end| end <= bad.0);
        return Err(Error::malformed(
            path,
            None,
            format!("face {face}: vertex index {} out of range ({n} vertices)", bad.1),
        ));
    }
    polygons.triangulate_into(&mut mesh);
    if let Some((name, line)) = texture.filter(|_| !mesh.has_uvs()) {
        warn_once(
            path,
            &format!(
                "`comment TextureFile {name}` (line {line}) names a texture, but no vertex has texture \
                 coordinates (`texture_u`/`texture_v`, `s`/`t`, `u`/`v`) and no face a `texcoord` list: the \
                 texture is not used"
            ),
        );
    }
    Ok(mesh)
}

/// Logs `text` as a warning about the PLY `path`, once per file in this process (a command may read a
/// model more than once).
fn warn_once(path: &Path, text: &str) {
    static WARNED: WarnedFiles = WarnedFiles::new();
    if WARNED.first(path) {
        tracing::warn!("{}: {text}", path.display());
    }
}

/// The fewest bytes one element can take: each scalar's size in binary, and in ASCII one digit and a
/// separator per value (a list at least its count).
fn min_element_bytes(element: &Element, encoding: Encoding) -> u64 {
    element
        .props
        .iter()
        .map(|p| match (p, encoding) {
            (_, Encoding::Ascii) => 2,
            (Property::Scalar { ty, .. }, _) => ty.size() as u64,
            (Property::List { count, .. }, _) => count.size() as u64,
        })
        .sum()
}

/// Refuses element counts that the `body` bytes after the header cannot hold, naming the element.
fn check_counts(path: &Path, encoding: Encoding, elements: &[Element], body: u64) -> Result<()> {
    let mut needed = 0u64;
    for e in elements {
        let per = min_element_bytes(e, encoding);
        needed = needed.saturating_add(per.saturating_mul(e.count as u64));
        if needed > body {
            return Err(Error::malformed(
                path,
                e.line,
                format!(
                    "element '{}' has {} entries, which need at least {needed} bytes with the elements before \
                     it, but the file has {body} bytes after its header",
                    e.name, e.count
                ),
            ));
        }
    }
    Ok(())
}

/// The encoding, the elements, the `comment TextureFile` name with its line, and the header's length in
/// bytes.
/// The encoding, the elements, the texture named (with its line), the header's bytes and its lines.
type Header = (Encoding, Vec<Element>, Option<(String, usize)>, u64, usize);

/// The byte-order mark (U+FEFF, bytes EF BB BF in UTF-8) that some editors write at the start of a text file.
const UTF8_BOM: &str = "\u{feff}";

fn read_header<R: BufRead>(path: &Path, reader: &mut R) -> Result<Header> {
    let mut lines = Vec::new();
    let mut header_len = 0u64;
    loop {
        let mut bytes = Vec::new();
        let n = reader.read_until(b'\n', &mut bytes).map_err(|e| Error::io(path, e))?;
        header_len += n as u64;
        if n == 0 {
            return Err(Error::malformed(path, Some(lines.len() + 1), "file ends before 'end_header'"));
        }
        let line = String::from_utf8(bytes).map_err(|_| {
            let what = if lines.is_empty() { "not a PLY file: the first line" } else { "the header line" };
            Error::malformed(path, Some(lines.len() + 1), format!("{what} is not text (not ASCII or UTF-8)"))
        })?;
        let line = line.trim_end_matches(['\r', '\n']).to_string();
        if lines.is_empty() && line.trim() != "ply" {
            let msg = if line.strip_prefix(UTF8_BOM).is_some_and(|rest| rest.trim() == "ply") {
                "the file starts with a UTF-8 byte-order mark (bytes EF BB BF) before 'ply', which PLY readers \
                 (the BOP toolkit's too) do not accept: save it without one"
            } else {
                "not a PLY file: the first line is not 'ply'"
            };
            return Err(Error::malformed(path, Some(1), msg));
        }
        let done = line.trim() == "end_header";
        lines.push(line);
        if done {
            break;
        }
    }
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut texture = None;
    for (i, line) in lines.iter().enumerate().skip(1) {
        let lineno = Some(i + 1);
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            [] | ["end_header"] => {}
            ["comment", "TextureFile", rest @ ..] if !rest.is_empty() => {
                texture = Some((rest.join(" "), i + 1))
            }
            ["comment", ..] | ["obj_info", ..] => {}
            ["format", fmt, _version] => {
                encoding = Some(match *fmt {
                    "ascii" => Encoding::Ascii,
                    "binary_little_endian" => Encoding::BinaryLe,
                    "binary_big_endian" => Encoding::BinaryBe,
                    other => {
                        return Err(Error::malformed(path, lineno, format!("unknown PLY format '{other}'")))
                    }
                })
            }
            ["element", name, count] => {
                let count = count.parse().map_err(|_| {
                    Error::malformed(path, lineno, format!("element '{name}' has a bad count '{count}'"))
                })?;
                elements.push(Element { name: name.to_string(), count, props: Vec::new(), line: lineno });
            }
            ["property", "list", count, item, name] => {
                let element = elements
                    .last_mut()
                    .ok_or_else(|| Error::malformed(path, lineno, "property before any element"))?;
                let parse = |t: &str| {
                    Scalar::parse(t).ok_or_else(|| {
                        Error::malformed(path, lineno, format!("property '{name}' has an unknown type '{t}'"))
                    })
                };
                element.props.push(Property::List {
                    name: name.to_string(),
                    count: parse(count)?,
                    item: parse(item)?,
                });
            }
            ["property", ty, name] => {
                let element = elements
                    .last_mut()
                    .ok_or_else(|| Error::malformed(path, lineno, "property before any element"))?;
                let ty = Scalar::parse(ty).ok_or_else(|| {
                    Error::malformed(path, lineno, format!("property '{name}' has an unknown type '{ty}'"))
                })?;
                element.props.push(Property::Scalar { name: name.to_string(), ty });
            }
            _ => return Err(Error::malformed(path, lineno, format!("unrecognised header line '{line}'"))),
        }
    }
    let encoding = encoding.ok_or_else(|| Error::malformed(path, None, "no 'format' line in the header"))?;
    Ok((encoding, elements, texture, header_len, lines.len()))
}

/// A stream of numeric values in file order, whatever the encoding, record by record (an element's
/// instance: one line of an ASCII file).
trait ValueSource {
    /// Starts instance `index` of `element`.
    fn start_record(&mut self, _path: &Path, _element: &Element, _index: usize) -> Result<()> {
        Ok(())
    }

    /// The next value, of type `ty`.
    fn next(&mut self, path: &Path, ty: Scalar) -> Result<f64>;

    /// The file line of the record started last, where the body has lines.
    fn line(&self) -> Option<usize> {
        None
    }

    /// Ends the record started last; its values must all have been read.
    fn end_record(&mut self, _path: &Path) -> Result<()> {
        Ok(())
    }
}

/// An ASCII body: one line per element instance, as the PLY format and the BOP toolkit's reader have it.
struct AsciiSource<R> {
    reader: R,
    /// The current line's values not yet read, last first.
    tokens: Vec<String>,
    /// The current line's number in the file.
    line: usize,
}

impl<R: BufRead> AsciiSource<R> {
    fn error(&self, path: &Path, msg: String) -> Error {
        Error::malformed(path, Some(self.line), msg)
    }
}

impl<R: BufRead> ValueSource for AsciiSource<R> {
    fn start_record(&mut self, path: &Path, element: &Element, index: usize) -> Result<()> {
        loop {
            let mut bytes = Vec::new();
            let n = self.reader.read_until(b'\n', &mut bytes).map_err(|e| Error::io(path, e))?;
            if n == 0 {
                return Err(Error::malformed(
                    path,
                    None,
                    format!(
                        "the file ends after {index} of the {} '{}' elements its header declares",
                        element.count, element.name
                    ),
                ));
            }
            self.line += 1;
            let text = String::from_utf8(bytes)
                .map_err(|_| self.error(path, "the line is not text (not ASCII or UTF-8)".into()))?;
            self.tokens = text.split_whitespace().rev().map(str::to_string).collect();
            if !self.tokens.is_empty() {
                return Ok(());
            }
        }
    }

    fn line(&self) -> Option<usize> {
        Some(self.line)
    }

    fn next(&mut self, path: &Path, ty: Scalar) -> Result<f64> {
        let Some(token) = self.tokens.pop() else {
            return Err(
                self.error(path, "too few values: the line ends before the element's properties".into())
            );
        };
        let value = if ty.is_integer() {
            token.parse::<i64>().ok().map(|v| v as f64).filter(|v| (ty.least()..=ty.full_scale()).contains(v))
        } else {
            token.parse::<f64>().ok()
        };
        value.ok_or_else(|| {
            let kind = if ty.is_integer() { "an integer within its type" } else { "a number" };
            self.error(path, format!("'{token}' is not {kind} ({})", ty.name()))
        })
    }

    fn end_record(&mut self, path: &Path) -> Result<()> {
        match self.tokens.last() {
            None => Ok(()),
            Some(extra) => {
                let more = match self.tokens.len() {
                    1 => format!("a value more than the element's properties: '{extra}'"),
                    n => format!("{n} values more than the element's properties, from '{extra}'"),
                };
                Err(self.error(path, format!("{more} (one element per line)")))
            }
        }
    }
}

struct BinarySource<R> {
    reader: R,
    big_endian: bool,
}

impl<R: Read> ValueSource for BinarySource<R> {
    fn next(&mut self, path: &Path, ty: Scalar) -> Result<f64> {
        let mut buf = [0u8; 8];
        let bytes = &mut buf[..ty.size()];
        self.reader.read_exact(bytes).map_err(|e| {
            if e.kind() == std::io::ErrorKind::UnexpectedEof {
                Error::malformed(path, None, "file ends before all elements were read")
            } else {
                Error::io(path, e)
            }
        })?;
        if self.big_endian {
            bytes.reverse();
        }
        Ok(match ty {
            Scalar::I8 => bytes[0] as i8 as f64,
            Scalar::U8 => bytes[0] as f64,
            Scalar::I16 => i16::from_le_bytes([bytes[0], bytes[1]]) as f64,
            Scalar::U16 => u16::from_le_bytes([bytes[0], bytes[1]]) as f64,
            Scalar::I32 => i32::from_le_bytes(bytes[..4].try_into().unwrap_or_default()) as f64,
            Scalar::U32 => u32::from_le_bytes(bytes[..4].try_into().unwrap_or_default()) as f64,
            Scalar::F32 => f32::from_le_bytes(bytes[..4].try_into().unwrap_or_default()) as f64,
            Scalar::F64 => f64::from_le_bytes(buf),
        })
    }
}

fn read_vertices(path: &Path, element: &Element, src: &mut dyn ValueSource, mesh: &mut Mesh) -> Result<()> {
    let find = |names: &[&str]| element.props.iter().position(|p| names.contains(&p.name()));
    let (Some(ix), Some(iy), Some(iz)) = (find(&["x"]), find(&["y"]), find(&["z"])) else {
        return Err(Error::malformed(path, None, "element vertex lacks one of the properties x, y, z"));
    };
    let normal = (find(&["nx"]), find(&["ny"]), find(&["nz"]));
    let color = (
        find(&["red", "r", "diffuse_red"]),
        find(&["green", "g", "diffuse_green"]),
        find(&["blue", "b", "diffuse_blue"]),
    );
    let uv = (find(&["texture_u", "u", "s", "texture_s"]), find(&["texture_v", "v", "t", "texture_t"]));
    let mut values = vec![0.0f64; element.props.len()];
    let n = element.count;
    mesh.vertices.reserve(n);
    let mut normals = Vec::new();
    let mut colors = Vec::new();
    let mut uvs = Vec::new();
    for k in 0..n {
        src.start_record(path, element, k)?;
        for (slot, prop) in values.iter_mut().zip(&element.props) {
            *slot = match prop {
                Property::Scalar { ty, .. } => src.next(path, *ty)?,
                Property::List { name, .. } => {
                    return Err(Error::malformed(path, None, format!("vertex property '{name}' is a list")))
                }
            };
        }
        src.end_record(path)?;
        mesh.vertices.push([values[ix] as f32, values[iy] as f32, values[iz] as f32]);
        if let (Some(a), Some(b), Some(c)) = normal {
            normals.push([values[a] as f32, values[b] as f32, values[c] as f32]);
        }
        if let (Some(a), Some(b), Some(c)) = color {
            let byte = |i: usize| match &element.props[i] {
                Property::Scalar { ty, .. } => colour_byte(values[i], *ty),
                Property::List { .. } => 0,
            };
            colors.push([byte(a), byte(b), byte(c)]);
        }
        if let (Some(a), Some(b)) = uv {
            uvs.push([values[a] as f32, values[b] as f32]);
        }
    }
    mesh.normals = (!normals.is_empty()).then_some(normals);
    mesh.colors = (!colors.is_empty()).then_some(colors);
    mesh.uvs = (!uvs.is_empty()).then_some(uvs);
    Ok(())
}

/// A colour channel of type `ty` as a byte: its fraction of the type's full scale (1 for floats, 255 for
/// `uchar`, 65535 for `ushort`, …) times 255, rounded; values outside the scale are clamped.
fn colour_byte(value: f64, ty: Scalar) -> u8 {
    if ty == Scalar::U8 {
        return value as u8;
    }
    (value / ty.full_scale() * 255.0).round().clamp(0.0, 255.0) as u8
}

/// The polygons of the face element as read: each one's corners (vertex indices) and, where the faces
/// have a `texcoord` list, each corner's texture coordinates.
#[derive(Debug, Default)]
struct Polygons {
    /// The corners of every polygon, one after another.
    corners: Vec<u32>,
    /// Where each polygon's corners end in `corners`.
    ends: Vec<usize>,
    /// The texture coordinates of each corner, where the faces have them.
    texcoords: Option<Vec<[f32; 2]>>,
}

impl Polygons {
    /// Triangulates every polygon over `mesh`'s vertices into its faces (and face UVs), in file order; the
    /// indices must be in range.
    fn triangulate_into(self, mesh: &mut Mesh) {
        mesh.faces.reserve(self.ends.len());
        let mut face_uvs = self.texcoords.as_ref().map(|_| Vec::with_capacity(self.ends.len()));
        let mut start = 0;
        for &end in &self.ends {
            let poly = &self.corners[start..end];
            let polygon;
            let triangles: &[[usize; 3]] = if poly.len() == 3 {
                &[[0, 1, 2]]
            } else {
                let at = |&i: &u32| Vector3::from(mesh.vertices[i as usize]).cast::<f64>();
                polygon = triangulate(&poly.iter().map(at).collect::<Vec<_>>());
                &polygon
            };
            for &t in triangles {
                mesh.faces.push(t.map(|k| poly[k]));
                if let (Some(out), Some(uvs)) = (face_uvs.as_mut(), self.texcoords.as_ref()) {
                    out.push(t.map(|k| uvs[start + k]));
                }
            }
            start = end;
        }
        mesh.face_uvs = face_uvs;
    }
}

/// Reads the face element; with the number of `vertices` read before it, an index out of range is refused at
/// its face.
fn read_faces(
    path: &Path,
    element: &Element,
    vertices: Option<usize>,
    src: &mut dyn ValueSource,
) -> Result<Polygons> {
    let index_prop = element
        .props
        .iter()
        .position(|p| matches!(p, Property::List { name, .. } if name == "vertex_indices" || name == "vertex_index"))
        .ok_or_else(|| Error::malformed(path, None, "element face lacks a 'vertex_indices' list"))?;
    let texcoord_prop =
        element.props.iter().position(|p| matches!(p, Property::List { name, .. } if name == "texcoord"));
    let mut polygons = Polygons { texcoords: texcoord_prop.map(|_| Vec::new()), ..Polygons::default() };
    polygons.corners.reserve(3 * element.count);
    polygons.ends.reserve(element.count);
    let (mut poly, mut texcoord) = (Vec::new(), Vec::new());
    for face in 0..element.count {
        src.start_record(path, element, face)?;
        for (i, prop) in element.props.iter().enumerate() {
            match prop {
                Property::Scalar { ty, .. } => {
                    src.next(path, *ty)?;
                }
                Property::List { count, item, .. } => {
                    let len = src.next(path, *count)?;
                    if len < 0.0 {
                        let msg = format!("face {face}: negative list length {len}");
                        return Err(Error::malformed(path, src.line(), msg));
                    }
                    let mut kept = if i == index_prop {
                        Some(&mut poly)
                    } else if Some(i) == texcoord_prop {
                        Some(&mut texcoord)
                    } else {
                        None
                    };
                    if let Some(list) = kept.as_mut() {
                        list.clear();
                    }
                    for _ in 0..len as usize {
                        let value = src.next(path, *item)?;
                        if let Some(list) = kept.as_mut() {
                            list.push(value);
                        }
                    }
                }
            }
        }
        src.end_record(path)?;
        let out_of_range = |&v: &f64| v < 0.0 || vertices.is_some_and(|n| v >= n as f64);
        if let Some(v) = poly.iter().find(|v| out_of_range(v)) {
            let range = vertices.map(|n| format!(" ({n} vertices)")).unwrap_or_default();
            let msg = format!("face {face}: vertex index {v} out of range{range}");
            return Err(Error::malformed(path, src.line(), msg));
        }
        polygons.corners.extend(poly.iter().map(|&v| v as u32));
        polygons.ends.push(polygons.corners.len());
        if let Some(uvs) = polygons.texcoords.as_mut() {
            if texcoord.len() != 2 * poly.len() {
                return Err(Error::malformed(
                    path,
                    src.line(),
                    format!(
                        "face {face}: its 'texcoord' list has {} values for {} corners (2 per corner expected)",
                        texcoord.len(),
                        poly.len()
                    ),
                ));
            }
            uvs.extend(texcoord.chunks_exact(2).map(|c| [c[0] as f32, c[1] as f32]));
        }
    }
    Ok(polygons)
}

fn skip_element(path: &Path, element: &Element, src: &mut dyn ValueSource) -> Result<()> {
    for k in 0..element.count {
        src.start_record(path, element, k)?;
        for prop in &element.props {
            match prop {
                Property::Scalar { ty, .. } => {
                    src.next(path, *ty)?;
                }
                Property::List { count, item, .. } => {
                    let len = src.next(path, *count)?;
                    for _ in 0..len.max(0.0) as usize {
                        src.next(path, *item)?;
                    }
                }
            }
        }
        src.end_record(path)?;
    }
    Ok(())
}
