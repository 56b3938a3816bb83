//! The PLY forms of meshes made outside BOP (MeshLab, Blender, scanners): per-face texture coordinates,
//! `diffuse_*` and 16-bit colours, concave polygons, a byte-order mark, a texture named but unused or
//! missing; and the writer's round trip of all of them.

use crate::support;

use dprost::geometry::{Intrinsics, Pose};
use dprost::mesh::{read_ply, write_ply, Mesh};
use dprost::render::{render, Light, PreparedMesh, RenderTarget};
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

/// A square of side 20 mm in the z = 0 plane as MeshLab writes a textured mesh: two triangles whose
/// shared corners (vertices 0 and 2) have other texture coordinates in each (u = 0.25 in the first, the
/// red left half of `tex.png`; u = 0.75 in the second, its blue right half).
const MESHLAB_SQUARE: &str = "ply\nformat ascii 1.0\ncomment VCGLIB generated\ncomment TextureFile tex.png\n\
    element vertex 4\nproperty float x\nproperty float y\nproperty float z\n\
    element face 2\nproperty list uchar int vertex_indices\nproperty list uchar float texcoord\nend_header\n\
    -10 -10 0\n10 -10 0\n10 10 0\n-10 10 0\n\
    3 0 1 2 6 0.25 0.5 0.25 0.5 0.25 0.5\n3 0 2 3 6 0.75 0.5 0.75 0.5 0.75 0.5\n";

/// A 2×1 texture: red on the left, blue on the right.
fn write_texture(dir: &Path) {
    let img = image::RgbImage::from_fn(2, 1, |x, _| {
        if x == 0 {
            image::Rgb([255, 0, 0])
        } else {
            image::Rgb([0, 0, 255])
        }
    });
    img.save(dir.join("tex.png")).unwrap();
}

#[test]
fn meshlab_per_face_texcoord_is_read_per_corner_and_the_vertices_stay_as_given() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = read_ply(&write(dir.path(), "m.ply", MESHLAB_SQUARE)).unwrap();
    assert_eq!(mesh.vertices.len(), 4, "the metrics' points are the file's vertices");
    assert_eq!(mesh.faces, vec![[0, 1, 2], [0, 2, 3]]);
    assert!(mesh.uvs.is_none());
    let face_uvs = mesh.face_uvs.as_ref().expect("face UVs");
    assert_eq!(face_uvs, &vec![[[0.25, 0.5]; 3], [[0.75, 0.5]; 3]]);
    // The render splits vertices 0 and 2, whose corners differ.
    assert_eq!(mesh.wedges().expect("wedges").source, vec![0, 1, 2, 0, 2, 3]);
    // A polygon's texcoord list follows its triangulation, and may come before the indices.
    let quad = "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n\
        element face 1\nproperty list uchar float texcoord\nproperty list uchar int vertex_indices\nend_header\n\
        0 0 0\n1 0 0\n1 1 0\n0 1 0\n8 0 0 1 0 1 1 0 1 4 0 1 2 3\n";
    let mesh = read_ply(&write(dir.path(), "q.ply", quad)).unwrap();
    assert_eq!(mesh.faces, vec![[0, 1, 2], [0, 2, 3]]);
    assert_eq!(
        mesh.face_uvs.unwrap(),
        vec![[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]], [[0.0, 0.0], [1.0, 1.0], [0.0, 1.0]]]
    );
    let short = quad.replace("8 0 0 1 0 1 1 0 1", "6 0 0 1 0 1 1");
    let err = support::error_of(read_ply(&write(dir.path(), "s.ply", &short)).unwrap_err(), "malformed");
    assert!(err.contains("s.ply, line 15: face 0") && err.contains("6 values for 4 corners"), "{err}");
}

#[test]
fn a_mesh_textured_per_face_renders_its_texture() {
    let dir = tempfile::tempdir().unwrap();
    write_texture(dir.path());
    let mesh = read_ply(&write(dir.path(), "m.ply", MESHLAB_SQUARE)).unwrap();
    let prepared = PreparedMesh::new(&mesh).expect("mesh");
    let k = Intrinsics { fx: 100.0, fy: 100.0, cx: 16.0, cy: 16.0 };
    let pose = Pose { t: nalgebra::Vector3::new(0.0, 0.0, 100.0), ..Pose::identity() };
    let light = Light { ambient: [1.0; 3], diffuse: [0.0; 3], ..Light::default() };
    let frame = render(&[(&prepared, pose, 1)], &RenderTarget { width: 32, height: 32, k }, &light);
    // The square spans pixels 6..26; the first triangle holds the pixels right of its diagonal from (6, 6)
    // to (26, 26) (column > row), the second those left of it.
    let at = |col: usize, row: usize| frame.rgb[row * 32 + col];
    for (col, row, want) in [(22, 10, [1.0, 0.0, 0.0]), (10, 22, [0.0, 0.0, 1.0])] {
        let got = at(col, row);
        assert!(got.iter().zip(want).all(|(g, w)| (g - w).abs() < 1e-3), "pixel ({col}, {row}): {got:?}");
    }
}

#[test]
fn diffuse_and_16_bit_colours_are_read_at_their_scale() {
    let dir = tempfile::tempdir().unwrap();
    let ply = |props: &str, rows: &str| {
        format!(
            "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n{props}\
             element face 1\nproperty list uchar int vertex_indices\nend_header\n{rows}3 0 1 2\n"
        )
    };
    let diffuse = ply(
        "property uchar diffuse_red\nproperty uchar diffuse_green\nproperty uchar diffuse_blue\n",
        "0 0 0 10 20 30\n1 0 0 255 0 0\n0 1 0 0 0 7\n",
    );
    let mesh = read_ply(&write(dir.path(), "d.ply", &diffuse)).unwrap();
    assert_eq!(mesh.colors.unwrap(), vec![[10, 20, 30], [255, 0, 0], [0, 0, 7]]);
    let wide = ply(
        "property ushort red\nproperty ushort green\nproperty ushort blue\n",
        "0 0 0 65535 32896 0\n1 0 0 257 514 12850\n0 1 0 128 65535 65535\n",
    );
    let mesh = read_ply(&write(dir.path(), "w.ply", &wide)).unwrap();
    assert_eq!(mesh.colors.unwrap(), vec![[255, 128, 0], [1, 2, 50], [0, 255, 255]]);
    let signed = ply(
        "property short red\nproperty short green\nproperty short blue\n",
        "0 0 0 32767 -5 0\n1 0 0 0 0 0\n0 1 0 0 0 0\n",
    );
    let mesh = read_ply(&write(dir.path(), "s.ply", &signed)).unwrap();
    assert_eq!(mesh.colors.unwrap()[0], [255, 0, 0]);
}

/// The L-shaped hexagon (a 20 mm square less its top-right quarter, area 300 mm²) as one concave
/// polygon, starting at a corner from which the fan crosses the notch.
#[test]
fn a_concave_polygon_is_triangulated_inside_itself() {
    let dir = tempfile::tempdir().unwrap();
    let text =
        "ply\nformat ascii 1.0\nelement vertex 6\nproperty float x\nproperty float y\nproperty float z\n\
        element face 1\nproperty list uchar int vertex_indices\nend_header\n\
        20 0 5\n20 10 5\n10 10 5\n10 20 5\n0 20 5\n0 0 5\n6 0 1 2 3 4 5\n";
    let mesh = read_ply(&write(dir.path(), "l.ply", text)).unwrap();
    assert_eq!(mesh.faces.len(), 4);
    let inside = |p: [f32; 2]| {
        let e = 1e-4;
        (-e..=20.0 + e).contains(&p[0])
            && (-e..=20.0 + e).contains(&p[1])
            && !(p[0] > 10.0 + e && p[1] > 10.0 + e)
    };
    let mut area = 0.0;
    for f in &mesh.faces {
        let [a, b, c] = f.map(|i| mesh.vertices[i as usize]);
        let twice = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
        assert!(twice > 0.0, "face {f:?} is wound against the polygon");
        area += twice / 2.0;
        for w in [[1.0, 1.0, 1.0], [4.0, 1.0, 1.0], [1.0, 4.0, 1.0], [1.0, 1.0, 4.0]] {
            let s: f32 = w.iter().sum();
            let p = [0, 1].map(|k| (w[0] * a[k] + w[1] * b[k] + w[2] * c[k]) / s);
            assert!(inside(p), "face {f:?} reaches {p:?}, outside the L");
        }
    }
    assert!((area - 300.0).abs() < 1e-3, "area {area}");
}

#[test]
fn a_byte_order_mark_before_ply_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let text = "\u{feff}ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
    let err = support::error_of(read_ply(&write(dir.path(), "bom.ply", text)).unwrap_err(), "malformed");
    assert!(err.contains("bom.ply") && err.contains("line 1"), "{err}");
    assert!(err.contains("starts with a UTF-8 byte-order mark"), "{err}");
    let err = support::error_of(read_ply(&write(dir.path(), "obj.ply", "o obj\n")).unwrap_err(), "malformed");
    assert!(err.contains("not a PLY file") && !err.contains("byte-order"), "{err}");
}

/// A `tracing` writer that keeps what is written.
#[derive(Clone, Default)]
struct Captured(Arc<Mutex<Vec<u8>>>);

impl std::io::Write for Captured {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

#[test]
fn a_texture_named_without_texture_coordinates_is_warned_of_once_naming_the_ply() {
    let dir = tempfile::tempdir().unwrap();
    let text = "ply\nformat ascii 1.0\ncomment TextureFile part.png\nelement vertex 3\nproperty float x\n\
        property float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n\
        0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n";
    let path = write(dir.path(), "untextured.ply", text);
    let captured = Captured::default();
    let sink = captured.clone();
    let subscriber = tracing_subscriber::fmt().with_writer(move || sink.clone()).with_ansi(false).finish();
    tracing::subscriber::with_default(subscriber, || {
        read_ply(&path).unwrap();
        read_ply(&path).unwrap();
    });
    let log = String::from_utf8(captured.0.lock().unwrap().clone()).unwrap();
    let line = format!("{}: `comment TextureFile part.png` (line 3) names a texture", path.display());
    assert_eq!(log.matches(&line).count(), 1, "{log}");
    assert!(log.contains("the texture is not used"), "{log}");
}

#[test]
fn a_missing_texture_is_named_with_the_ply_line_that_names_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "obj_000001.ply", MESHLAB_SQUARE);
    let mesh = read_ply(&path).unwrap();
    let err = PreparedMesh::new(&mesh).unwrap_err();
    assert_eq!(support::kind(&err), "io");
    let text = err.to_string();
    assert!(text.starts_with(&dir.path().join("tex.png").display().to_string()), "{text}");
    let named = format!("named by the `comment TextureFile` on line 4 of {}", path.display());
    assert!(text.contains(&named), "{text}");
}

#[test]
fn the_writer_round_trips_every_form_the_reader_reads() {
    let dir = tempfile::tempdir().unwrap();
    write_texture(dir.path());
    // Per-face UVs on a quad, per-vertex UVs as s/t, normals and 16-bit diffuse colours, big-endian.
    let mut bin = b"ply\nformat binary_big_endian 1.0\ncomment TextureFile tex.png\nelement vertex 4\n\
        property double x\nproperty double y\nproperty double z\nproperty float nx\nproperty float ny\n\
        property float nz\nproperty ushort diffuse_red\nproperty ushort diffuse_green\nproperty ushort diffuse_blue\n\
        property float s\nproperty float t\nelement face 1\nproperty list uchar uint vertex_indices\n\
        property list uchar float texcoord\nend_header\n"
        .to_vec();
    for (i, p) in [[0.0f64, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]].iter().enumerate() {
        p.iter().for_each(|c| bin.extend_from_slice(&c.to_be_bytes()));
        [0.0f32, 0.0, 1.0].iter().for_each(|c| bin.extend_from_slice(&c.to_be_bytes()));
        [257u16 * i as u16, 65535, 0].iter().for_each(|c| bin.extend_from_slice(&c.to_be_bytes()));
        [0.1f32 * i as f32, 0.5].iter().for_each(|c| bin.extend_from_slice(&c.to_be_bytes()));
    }
    bin.push(4);
    [0u32, 1, 2, 3].iter().for_each(|c| bin.extend_from_slice(&c.to_be_bytes()));
    bin.push(8);
    [0.0f32, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0, 1.0].iter().for_each(|c| bin.extend_from_slice(&c.to_be_bytes()));
    let source = dir.path().join("source.ply");
    std::fs::File::create(&source).unwrap().write_all(&bin).unwrap();
    let read = read_ply(&source).unwrap();
    assert!(read.normals.is_some() && read.uvs.is_some() && read.face_uvs.is_some());
    assert_eq!(read.colors.as_ref().unwrap()[3], [3, 255, 0]);
    let copy = dir.path().join("copy.ply");
    write_ply(&copy, &read, Some("tex.png")).unwrap();
    let back = read_ply(&copy).unwrap();
    let same =
        |m: &Mesh| (m.vertices.clone(), m.normals.clone(), m.colors.clone(), m.uvs.clone(), m.faces.clone());
    assert!(same(&back) == same(&read), "the copy reads as its source");
    assert_eq!(back.face_uvs, read.face_uvs);
    assert_eq!(back.texture_file, read.texture_file);
    assert_eq!(back.texture_named_at, Some((copy.clone(), 3)));
}

/// The header of an ASCII triangle: three float vertices and one face of `int` indices.
const ASCII_TRIANGLE_HEADER: &str =
    "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
    property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n";

#[test]
fn an_ascii_body_is_one_element_per_line_with_values_of_the_declared_types() {
    let dir = tempfile::tempdir().unwrap();
    let read = |name: &str, body: &str| {
        read_ply(&write(dir.path(), name, &format!("{ASCII_TRIANGLE_HEADER}{body}")))
    };
    let good = read("good.ply", "0 0 0\n\n1 0 0\n0 1 0\n3 0 1 2\n").unwrap();
    assert_eq!(good.faces, vec![[0, 1, 2]], "a blank line is skipped");
    // Line numbers count the header's 9 lines.
    for (name, body, line, words) in [
        (
            "extra.ply",
            "0 0 0 7\n1 0 0\n0 1 0\n3 0 1 2\n",
            10,
            "a value more than the element's properties: '7'",
        ),
        ("split.ply", "0 0\n0 1 0 0\n0 1 0\n3 0 1 2\n", 10, "too few values"),
        ("half.ply", "0 0 0\n1 0 0\n0 1 0\n3 0 1.5 2\n", 13, "'1.5' is not an integer within its type (int)"),
        ("nan.ply", "0 0 0\n1 0 0\n0 1 0\n3 0 nan 2\n", 13, "'nan' is not an integer within its type (int)"),
        (
            "count.ply",
            "0 0 0\n1 0 0\n0 1 0\n300 0 1 2\n",
            13,
            "'300' is not an integer within its type (uchar)",
        ),
        ("word.ply", "0 0 zero\n1 0 0\n0 1 0\n3 0 1 2\n", 10, "'zero' is not a number (float)"),
    ] {
        let err = support::error_of(read(name, body).unwrap_err(), "malformed");
        assert!(err.contains(&format!("{name}, line {line}: {words}")), "{name}: {err}");
    }
    let err =
        support::error_of(read("extras.ply", "0 0 0\n1 0 0\n0 1 0\n3 0 1 2 8 9\n").unwrap_err(), "malformed");
    assert!(err.contains("line 13: 2 values more than the element's properties, from '8'"), "{err}");
    let err =
        support::error_of(read("short.ply", "0 0 0\n1 0 0\n0 1 0\n       \n").unwrap_err(), "malformed");
    assert!(err.contains("the file ends after 0 of the 1 'face' elements its header declares"), "{err}");
    for (name, face, line, words) in [
        ("range.ply", "3 0 1 3", 13, "face 0: vertex index 3 out of range (3 vertices)"),
        ("negative.ply", "3 0 -1 2", 13, "face 0: vertex index -1 out of range (3 vertices)"),
    ] {
        let err = support::error_of(
            read(name, &format!("0 0 0\n1 0 0\n0 1 0\n{face}\n")).unwrap_err(),
            "malformed",
        );
        assert!(err.contains(&format!("{name}, line {line}: {words}")), "{err}");
    }
    // Faces before their vertices are checked once both are read, naming the face.
    let faces_first = "ply\nformat ascii 1.0\nelement face 2\nproperty list uchar int vertex_indices\n\
        element vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n\
        3 0 1 2\n3 0 1 5\n0 0 0\n1 0 0\n0 1 0\n";
    let err =
        support::error_of(read_ply(&write(dir.path(), "first.ply", faces_first)).unwrap_err(), "malformed");
    assert!(err.contains("first.ply: face 1: vertex index 5 out of range (3 vertices)"), "{err}");
}

#[test]
fn a_header_that_is_not_text_is_malformed_naming_its_line() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("latin1.ply");
    let mut bytes = b"ply\nformat ascii 1.0\ncomment caf\xe9\n".to_vec();
    bytes.extend_from_slice(ASCII_TRIANGLE_HEADER.split_once("1.0\n").unwrap().1.as_bytes());
    std::fs::write(&path, bytes).unwrap();
    let err = support::error_of(read_ply(&path).unwrap_err(), "malformed");
    assert!(err.contains("latin1.ply, line 3: the header line is not text (not ASCII or UTF-8)"), "{err}");
    std::fs::write(&path, b"\xff\xfeply\n").unwrap();
    let err = support::error_of(read_ply(&path).unwrap_err(), "malformed");
    assert!(err.contains("line 1: not a PLY file: the first line is not text"), "{err}");
}

#[test]
fn a_model_with_every_vertex_at_the_origin_is_malformed_naming_the_ply() {
    let dir = tempfile::tempdir().unwrap();
    let body = "0 0 0\n0 0 0\n0 0 0\n3 0 1 2\n";
    let path = write(dir.path(), "obj_000001.ply", &format!("{ASCII_TRIANGLE_HEADER}{body}"));
    assert!(read_ply(&path).is_ok(), "the file itself is a well-formed PLY");
    let err = support::error_of(dprost::bop::models::read_model(&path).unwrap_err(), "malformed");
    assert!(err.contains("obj_000001.ply: every vertex is at the origin"), "{err}");
}
