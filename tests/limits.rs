//! Bounded sizes: PLY element counts are checked against the file's size before anything is allocated, and
//! every size of the config and the flags has an upper bound or an up-front memory estimate; each refusal
//! names the key or flag (and the estimate), with exit code 2 on the command line, never an abort.

use crate::support;

use dprost::config::{estimate_step_bytes, BatchKind, Projector, TrainConfig};
use dprost::mesh::read_ply;

#[test]
fn ply_element_counts_beyond_the_file_size_are_refused_before_allocating() {
    let dir = tempfile::tempdir().unwrap();
    let header = |format: &str, count: &str| {
        format!(
            "ply\nformat {format} 1.0\nelement vertex {count}\nproperty float x\nproperty float y\n\
             property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
        )
    };
    let binary = dir.path().join("huge.ply");
    let mut bytes = header("binary_little_endian", "4000000000").into_bytes();
    bytes.extend([0u8; 64]);
    std::fs::write(&binary, bytes).unwrap();
    let err = support::error_of(read_ply(&binary).unwrap_err(), "malformed");
    assert!(err.contains("huge.ply, line 3") && err.contains("element 'vertex' has 4000000000"), "{err}");
    assert!(err.contains("64 bytes after its header"), "{err}");
    let ascii = dir.path().join("ascii.ply");
    std::fs::write(&ascii, header("ascii", "3") + "0 0 0\n1 0 0\n").unwrap();
    let err = support::error_of(read_ply(&ascii).unwrap_err(), "malformed");
    assert!(err.contains("ascii.ply, line 3") && err.contains("'vertex' has 3 entries"), "{err}");
    let faces = dir.path().join("faces.ply");
    let text = header("ascii", "3").replace("element face 1", "element face 99999999999");
    std::fs::write(&faces, text + "0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n").unwrap();
    let err = support::error_of(read_ply(&faces).unwrap_err(), "malformed");
    assert!(err.contains("line 7") && err.contains("element 'face'"), "{err}");
    std::fs::write(&faces, header("ascii", "3") + "0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n").unwrap();
    assert_eq!(read_ply(&faces).unwrap().faces, vec![[0, 1, 2]], "a file that holds its counts reads");
}

#[test]
fn config_sizes_have_bounds_and_a_memory_estimate() {
    let dir = tempfile::tempdir().unwrap();
    let file = support::write_config(dir.path(), "c.json", &support::tiny_train_config());
    for (set, key) in [
        ("data.crop_size=100000", "data.crop_size"),
        ("model.n_z=100000000", "model.n_z"),
        ("data.n_real=1000000", "data.n_real"),
        ("validation.batch_size=100000", "validation.batch_size"),
        ("run.workers=100000", "run.workers"),
    ] {
        let err = support::error_of(TrainConfig::load(&file, &[set.into()]).unwrap_err(), "config");
        assert!(err.contains(key) && err.contains("above the bound"), "{set}: {err}");
    }
    // Within the bounds, but far beyond any machine's memory: refused with the estimate, naming the keys.
    let sets =
        ["data.crop_size=2048".to_string(), "model.n_z=4096".to_string(), "data.n_real=4096".to_string()];
    let err = support::error_of(TrainConfig::load(&file, &sets).unwrap_err(), "config");
    assert!(err.contains("data.crop_size (2048)") && err.contains("model.n_z (4096)"), "{err}");
    assert!(err.contains("a training step needs about") && err.contains("(estimated)"), "{err}");
    // The estimate: 4 bytes × B × stages × S² × 300 for a training step (60 without a backward pass), and
    // 7·N_z more per pixel with the plain-op projector, whose object grid the fused kernel does not build.
    let mut c = support::tiny_train_config();
    let per_pixel = 4u64 * 4 * 2 * 32 * 32;
    for projector in [Projector::Fused, Projector::Mesh] {
        c.model.projector = projector;
        assert_eq!(estimate_step_bytes(&c.model, 32, 4, BatchKind::Training), per_pixel * 300);
        assert_eq!(estimate_step_bytes(&c.model, 32, 4, BatchKind::Inference), per_pixel * 60);
    }
    c.model.projector = Projector::Plain;
    assert_eq!(estimate_step_bytes(&c.model, 32, 4, BatchKind::Training), per_pixel * (300 + 7 * 8));
    assert_eq!(estimate_step_bytes(&c.model, 32, 4, BatchKind::Inference), per_pixel * (60 + 7 * 8));
}

#[test]
fn flag_sizes_are_refused_with_exit_code_2() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let data = support::fixture("bop_tiny");
    let ran = support::dprost(&[
        "carve",
        "--dataset",
        data.to_str().unwrap(),
        "--all",
        "--size",
        "5000",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(ran.code, Some(2), "{}", ran.stderr);
    assert!(ran.stderr.contains("--size") && ran.stderr.contains("1 to 1024"), "{}", ran.stderr);
    let ran = support::dprost(&["synth", "--out", out.to_str().unwrap(), "--train", "1000000000"]);
    assert_eq!(ran.code, Some(2), "{}", ran.stderr);
    assert!(ran.stderr.contains("--train") && ran.stderr.contains("above the bound"), "{}", ran.stderr);
    assert!(!out.exists(), "nothing was written");
    let config = support::write_config(dir.path(), "c.json", &support::tiny_train_config());
    let ran = support::dprost(&["train", "--config", config.to_str().unwrap(), "--set", "model.n_z=1e8"]);
    assert_eq!(ran.code, Some(2), "{}", ran.stderr);
    assert!(ran.stderr.contains("model.n_z"), "{}", ran.stderr);
}
