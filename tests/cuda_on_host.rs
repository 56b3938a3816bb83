//! The CUDA kernels of `kernels/dprost.cu` compiled as host C++ (through `kernels/host.h`) and run thread by
//! thread in the blocks the CUDA ops launch, against the CPU ops on the same inputs: the object grid, the
//! projector under every mix of conventions and GM with its pose gradient (one GT pose, or the nearest of
//! several), in f32 and f64, with rays that miss, a pose behind the camera and boxes across the image edge.
//! The kernels do the CPU kernels' arithmetic in the same order, so the results must be the same bits. This
//! checks the kernels' indexing and arithmetic where no GPU is, with the CUDA ops' own host-side plan (the
//! projector's flags, GM's candidate owners, passes and nearest rows); the CUDA tests (`cuda.rs`) check the
//! launches on one. Skipped, saying why, where no C++ compiler or no `kernels/` folder is found.

use crate::support::scenes::{scene, turned_candidates, volumes};
use crate::support::values;

use candle_core::{Tensor, Var, WithDType};
use dprost::compat::{HitRule, RayForm, VoxelCoords};
use dprost::ops::grid::{object_grid, rays};
use dprost::ops::loss::candidates::{nearest_rows, owners, pass_len, PACKED, TERMS, TERMS_BUDGET};
use dprost::ops::loss::{grid_matching, grid_matching_min};
use dprost::ops::projector::{project_with, Projection, VolumeStack, DEFAULT_TAU};
use libloading::{Library, Symbol};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// Threads per block, as the CUDA ops launch them (`backend::cuda::launch_for`).
const BLOCK: u32 = 128;

/// The kernels as a shared library built once per test run, or `None` (after saying why) when they cannot
/// be built here.
fn kernels() -> Option<&'static Kernels> {
    static KERNELS: OnceLock<Option<Kernels>> = OnceLock::new();
    KERNELS.get_or_init(Kernels::build).as_ref()
}

/// The host build of `kernels/dprost.cu`, loaded.
struct Kernels {
    lib: Library,
}

impl Kernels {
    /// Compiles the kernels with the first C++ compiler found (`CXX`, `c++`, `g++`, `clang++`) into a
    /// temporary folder and loads them; the folder goes when they are loaded.
    fn build() -> Option<Kernels> {
        let root = std::env::var_os("DPROST_REPO")
            .map_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")), PathBuf::from);
        let (source, prelude) = (root.join("kernels/dprost.cu"), root.join("kernels/host.h"));
        if !source.exists() || !prelude.exists() {
            eprintln!("skipped: no {} to compile", source.display());
            return None;
        }
        let dir = tempfile::tempdir().expect("temporary folder");
        let lib = dir.path().join("dprost_kernels.so");
        let candidates = std::env::var("CXX").into_iter().chain(["c++", "g++", "clang++"].map(String::from));
        for cxx in candidates {
            match compile(&cxx, &source, &prelude, &lib) {
                Ok(()) => {
                    // SAFETY: the library is the kernels' host build, which runs no code when it loads.
                    let lib = unsafe { Library::new(&lib) }.expect("load the kernels' host build");
                    return Some(Kernels { lib });
                }
                Err(None) => continue,
                Err(Some(msg)) => panic!("{cxx} could not compile {}:\n{msg}", source.display()),
            }
        }
        eprintln!("skipped: no C++ compiler (CXX, c++, g++ or clang++) to build the kernels on the host");
        None
    }

    /// The kernel `name`, typed `F` (which must be its signature).
    fn get<F>(&self, name: &str) -> Symbol<'_, F> {
        // SAFETY: every caller names `F` as the kernel's signature in `kernels/dprost.cu`.
        unsafe { self.lib.get(name.as_bytes()) }.unwrap_or_else(|e| panic!("kernel {name}: {e}"))
    }

    /// Runs `thread` once for every thread of a launch over `items` items, after making it that thread.
    fn launch(&self, items: usize, mut thread: impl FnMut()) {
        let set = self.get::<unsafe extern "C" fn(u32, u32, u32)>("dprost_host_thread");
        for block in 0..(items as u32).div_ceil(BLOCK).max(1) {
            for index in 0..BLOCK {
                // SAFETY: the setter only writes the thread indices.
                unsafe { set(block, BLOCK, index) };
                thread();
            }
        }
    }
}

/// Compiles `source` as host C++ with `prelude` into the shared library `out`: `Err(None)` when `cxx` is not
/// there, `Err(Some(diagnostics))` when it fails.
fn compile(cxx: &str, source: &Path, prelude: &Path, out: &Path) -> Result<(), Option<String>> {
    let ran = Command::new(cxx)
        .args(["-std=c++17", "-O2", "-ffp-contract=off", "-fPIC", "-shared", "-include"])
        .arg(prelude)
        .args(["-x", "c++"])
        .arg(source)
        .arg("-o")
        .arg(out)
        .output()
        .map_err(|_| None)?;
    match ran.status.success() {
        true => Ok(()),
        false => Err(Some(String::from_utf8_lossy(&ran.stderr).into_owned())),
    }
}

/// A float type the kernels exist for, with their name suffix.
trait Float: WithDType {
    const SUFFIX: &'static str;
}

impl Float for f32 {
    const SUFFIX: &'static str = "f32";
}

impl Float for f64 {
    const SUFFIX: &'static str = "f64";
}

/// The values of `t` as `T`, flattened.
fn flat<T: Float>(t: &Tensor) -> Vec<T> {
    t.to_dtype(T::DTYPE).unwrap().flatten_all().unwrap().to_vec1().unwrap()
}

/// Asserts that the kernel's values `got` are the CPU op's `want`, bit for bit.
fn assert_same<T: Float>(got: &[T], want: &[f64], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: lengths");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        let g = g.to_f64();
        assert!(g.to_bits() == w.to_bits(), "{what}[{i}]: {g} from the kernel, {w} from the CPU op");
    }
}

/// The packed poses `[B·12]` (R row-major, then t) of `r` `[B,3,3]` and `t` `[B,3]`.
fn packed<T: Float>(r: &Tensor, t: &Tensor) -> Vec<T> {
    let b = r.dim(0).unwrap();
    flat(&Tensor::cat(&[&r.reshape((b, 9)).unwrap(), t], 1).unwrap())
}

/// The scene of `scene` in the dtype of `T`.
fn scene_as<T: Float>(seed: u64, b: usize, size: usize) -> (Tensor, Tensor, Tensor) {
    let (k, r, t) = scene(&mut ChaCha8Rng::seed_from_u64(seed), b, size);
    let to = |x: Tensor| x.to_dtype(T::DTYPE).unwrap();
    (to(k), to(r), to(t))
}

fn object_grid_case<T: Float>(kernels: &Kernels) {
    let (n_z, size, b) = (12usize, 16usize, 4usize);
    let (k, r, t) = scene_as::<T>(80, b, size);
    let d_rays = rays(&k, size).unwrap();
    let (pose, ray_values) = (packed::<T>(&r, &t), flat::<T>(&d_rays));
    let n = b * size * size;
    let mut out = vec![T::from_f64(f64::NAN); n * n_z * 3];
    type Grid<T> = unsafe extern "C" fn(*const T, *const T, *mut T, i64, i64, i32);
    let kernel = kernels.get::<Grid<T>>(&format!("object_grid_{}", T::SUFFIX));
    let (out_ptr, points) = (out.as_mut_ptr(), n * n_z);
    kernels.launch(points, || {
        // SAFETY: the buffers have the sizes the kernel reads and writes for `n` rays of `size`² per sample.
        unsafe {
            kernel(
                pose.as_ptr(),
                ray_values.as_ptr(),
                out_ptr,
                points as i64,
                (size * size) as i64,
                n_z as i32,
            )
        }
    });
    let want = values(&object_grid(&d_rays, &r, &t, n_z).unwrap());
    assert_same(&out, &want, &format!("object grid ({})", T::SUFFIX));
}

#[test]
fn the_object_grid_kernel_gives_the_cpu_ops_bits() {
    let Some(kernels) = kernels() else { return };
    object_grid_case::<f32>(kernels);
    object_grid_case::<f64>(kernels);
}

/// The projector kernel's pose terms of each sample, in f64 as the CUDA op packs them: R (9), Rᵀt (3), ‖t‖.
fn pose_terms<T: Float>(r: &Tensor, t: &Tensor) -> Vec<f64> {
    let pose: Vec<f64> = packed::<T>(r, t).iter().map(|v| v.to_f64()).collect();
    let mut terms = Vec::new();
    for p in pose.chunks_exact(12) {
        let (rot, tv) = (&p[..9], &p[9..]);
        let mut t_obj = [0.0; 3];
        for (row, vk) in rot.chunks_exact(3).zip(tv) {
            for (o, rka) in t_obj.iter_mut().zip(row) {
                *o += rka * vk;
            }
        }
        terms.extend_from_slice(rot);
        terms.extend_from_slice(&t_obj);
        terms.push((tv[0] * tv[0] + tv[1] * tv[1] + tv[2] * tv[2]).sqrt());
    }
    terms
}

fn projector_case<T: Float>(kernels: &Kernels, how: Projection) {
    let (n_z, size, b, s) = (32usize, 24usize, 5usize, 20usize);
    let (k, r, t) = scene_as::<T>(81, b, size);
    let vol = volumes(&mut ChaCha8Rng::seed_from_u64(82), s);
    let vol =
        VolumeStack::new(vol.rgb.to_dtype(T::DTYPE).unwrap(), vol.mask.to_dtype(T::DTYPE).unwrap()).unwrap();
    let ids = [0u32, 1, 1, 0, 1];
    // The authors' ray grid: rays of unequal length, as their RoIAlign of a resized ray image gives.
    let base = rays(&k, size).unwrap();
    let base = match how.rays {
        RayForm::Analytic => base,
        RayForm::RoiAlignedGrid => {
            let scale = Tensor::rand(0.8f32, 1.2, (b, size, size, 1), k.device()).unwrap();
            base.broadcast_mul(&scale.to_dtype(T::DTYPE).unwrap()).unwrap()
        }
    };
    let (rgb, mask, ray_values) = (flat::<T>(&vol.rgb), flat::<T>(&vol.mask), flat::<T>(&base));
    let terms = pose_terms::<T>(&r, &t);
    let n = b * size * size;
    let mut out = vec![T::from_f64(f64::NAN); n * 5];
    type March<T> = unsafe extern "C" fn(
        *const T,
        *const T,
        *const T,
        *const f64,
        *const u32,
        *mut T,
        i64,
        i64,
        i32,
        i32,
        f64,
        i32,
    );
    let kernel = kernels.get::<March<T>>(&format!("project_{}", T::SUFFIX));
    let out_ptr = out.as_mut_ptr();
    let (hw, flags) = ((size * size) as i64, how.kernel_flags());
    kernels.launch(n, || {
        // SAFETY: the buffers have the sizes the kernel reads and writes for `n` rays over two S³ volumes.
        unsafe {
            kernel(
                rgb.as_ptr(),
                mask.as_ptr(),
                ray_values.as_ptr(),
                terms.as_ptr(),
                ids.as_ptr(),
                out_ptr,
                n as i64,
                hw,
                n_z as i32,
                s as i32,
                how.tau,
                flags,
            )
        }
    });
    let index = Tensor::new(&ids, k.device()).unwrap();
    let render = project_with(&vol, &index, &base, &r, &t, n_z, &how).unwrap();
    let what = format!("projector under {how:?} ({})", T::SUFFIX);
    let (hit, depth) = (values(&render.hit), values(&render.depth_index));
    let hits = hit.iter().filter(|&&h| h > 0.5).count();
    assert!(hits > 100 && hits < n - 100, "{what}: a mix of hits ({hits}) and misses");
    // The kernel packs r, g, b, hit, depth index per ray; the op's rgb is [B,3,H,W].
    let rgb_want = values(&render.rgb.permute((0, 2, 3, 1)).unwrap());
    let column = |c: usize| out.iter().skip(c).step_by(5).copied().collect::<Vec<T>>();
    let kernel_rgb: Vec<T> = out.chunks_exact(5).flat_map(|o| o[..3].to_vec()).collect();
    assert_same(&column(3), &hit, &format!("{what}: hits"));
    assert_same(&column(4), &depth, &format!("{what}: hit samples"));
    assert_same(&kernel_rgb, &rgb_want, &format!("{what}: render"));
}

#[test]
fn the_projector_kernel_gives_the_cpu_ops_bits_under_every_mix_of_conventions() {
    let Some(kernels) = kernels() else { return };
    for voxels in [VoxelCoords::CellCentres, VoxelCoords::AlignCorners] {
        for hit in [HitRule::FirstAbove, HitRule::WeightedArgmax] {
            for rays in [RayForm::Analytic, RayForm::RoiAlignedGrid] {
                let how = Projection { voxels, hit, rays, tau: DEFAULT_TAU };
                projector_case::<f32>(kernels, how);
                projector_case::<f64>(kernels, how);
            }
        }
    }
}

/// The GM kernels' result `[C·13]` (GM, ∂GM/∂R, ∂GM/∂t per candidate) for predictions `pose`, candidates
/// `pose_gt` owned by the samples `owner`, on rays `[B,H,W,3]` of `h`×`w` with `n_z` steps: the launches of
/// the CUDA op, in its passes for a budget of `budget` bytes of per-ray terms.
fn gm_kernels<T: Float>(
    kernels: &Kernels,
    (pose, pose_gt, owner): (&[T], &[T], &[u32]),
    ray_values: &[T],
    (h, w, n_z): (usize, usize, usize),
    budget: usize,
) -> Vec<T> {
    let c = owner.len();
    let pass = pass_len(c, h * w, budget);
    let mut terms = vec![f64::NAN; pass * h * w * TERMS];
    let mut rows = vec![f64::NAN; c * h * TERMS];
    let mut out = vec![T::from_f64(f64::NAN); c * PACKED];
    type Rays<T> = unsafe extern "C" fn(*const T, *const T, *const T, *const u32, *mut f64, i64, i64, i32);
    type Rows = unsafe extern "C" fn(*const f64, *mut f64, i64, i64);
    type Finish<T> = unsafe extern "C" fn(*const T, *const u32, *const f64, *mut T, i64, i64, f64);
    let per_ray = kernels.get::<Rays<T>>(&format!("gm_rays_{}", T::SUFFIX));
    let per_row = kernels.get::<Rows>("gm_rows");
    let finish = kernels.get::<Finish<T>>(&format!("gm_finish_{}", T::SUFFIX));
    let (terms_ptr, out_ptr) = (terms.as_mut_ptr(), out.as_mut_ptr());
    let (hw, points) = ((h * w) as i64, (h * w * n_z) as f64);
    for start in (0..c).step_by(pass) {
        let n = pass.min(c - start);
        let (gt, own, rows_pass) =
            (&pose_gt[start * 12..], &owner[start..], rows[start * h * TERMS..].as_mut_ptr());
        // SAFETY (the launches): the buffers have the sizes the kernels read and write for the pass's n
        // candidates of h·w rays each.
        kernels.launch(n * h * w, || unsafe {
            per_ray(
                pose.as_ptr(),
                gt.as_ptr(),
                ray_values.as_ptr(),
                own.as_ptr(),
                terms_ptr,
                (n * h * w) as i64,
                hw,
                n_z as i32,
            )
        });
        kernels.launch(n * h, || unsafe { per_row(terms_ptr, rows_pass, (n * h) as i64, w as i64) });
    }
    let rows_ptr = rows.as_ptr();
    kernels.launch(c, || unsafe {
        finish(pose.as_ptr(), owner.as_ptr(), rows_ptr, out_ptr, c as i64, h as i64, points)
    });
    out
}

/// The CPU op's GM `[B]` and its gradients `[B·9]`, `[B·3]` of predictions (`r`, `t`) against the nearest of
/// each sample's `counts` candidates (one each without).
fn gm_cpu(
    d_rays: &Tensor,
    (r, t): (&Tensor, &Tensor),
    (r_gt, t_gt): (&Tensor, &Tensor),
    counts: Option<&[usize]>,
    n_z: usize,
) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let (rv, tv) = (Var::from_tensor(r).unwrap(), Var::from_tensor(t).unwrap());
    let gm = match counts {
        None => grid_matching(d_rays, rv.as_tensor(), tv.as_tensor(), r_gt, t_gt, n_z),
        Some(counts) => grid_matching_min(d_rays, rv.as_tensor(), tv.as_tensor(), r_gt, t_gt, counts, n_z),
    }
    .unwrap();
    let grads = gm.sum_all().unwrap().backward().unwrap();
    let grad = |v: &Var| values(grads.get(v.as_tensor()).expect("gradient"));
    (values(&gm), grad(&rv), grad(&tv))
}

/// Asserts that the kernels' rows `[B·13]` are the CPU op's GM and gradients, bit for bit.
fn assert_gm_same<T: Float>(rows: &[T], cpu: &(Vec<f64>, Vec<f64>, Vec<f64>), what: &str) {
    let part = |from: usize, len: usize| {
        rows.chunks_exact(PACKED).flat_map(|o| o[from..from + len].to_vec()).collect::<Vec<T>>()
    };
    assert_same::<T>(&part(0, 1), &cpu.0, what);
    assert_same::<T>(&part(1, 9), &cpu.1, &format!("{what}: dGM/dR"));
    assert_same::<T>(&part(10, 3), &cpu.2, &format!("{what}: dGM/dt"));
}

fn grid_matching_case<T: Float>(kernels: &Kernels) {
    let (n_z, size, b) = (24usize, 16usize, 4usize);
    let (k, r, t) = scene_as::<T>(83, b, size);
    let (_, r_gt, t_gt) = scene_as::<T>(84, b, size);
    let d_rays = rays(&k, size).unwrap();
    let owner = owners(&vec![1; b]);
    let (pose, pose_gt) = (packed::<T>(&r, &t), packed::<T>(&r_gt, &t_gt));
    let (ray_values, dims) = (flat::<T>(&d_rays), (size, size, n_z));
    let rows = gm_kernels(kernels, (&pose, &pose_gt, &owner), &ray_values, dims, TERMS_BUDGET);
    let cpu = gm_cpu(&d_rays, (&r, &t), (&r_gt, &t_gt), None, n_z);
    assert_gm_same(&rows, &cpu, &format!("GM ({})", T::SUFFIX));
}

#[test]
fn the_grid_matching_kernels_give_the_cpu_ops_bits_in_value_and_gradient() {
    let Some(kernels) = kernels() else { return };
    grid_matching_case::<f32>(kernels);
    grid_matching_case::<f64>(kernels);
}

fn nearest_candidate_case<T: Float>(kernels: &Kernels) {
    let (n_z, size) = (24usize, 16usize);
    let counts = [1usize, 3, 4, 2];
    let b = counts.len();
    let (k, r, t) = scene_as::<T>(85, b, size);
    let (r_gt, t_gt) = turned_candidates(&mut ChaCha8Rng::seed_from_u64(86), &counts, size, 90.0);
    let (r_gt, t_gt) = (r_gt.to_dtype(T::DTYPE).unwrap(), t_gt.to_dtype(T::DTYPE).unwrap());
    let d_rays = rays(&k, size).unwrap();
    let owner = owners(&counts);
    let (pose, pose_gt) = (packed::<T>(&r, &t), packed::<T>(&r_gt, &t_gt));
    // A budget of three candidates' terms: the passes the CUDA op makes when the terms exceed its budget.
    let budget = 3 * size * size * TERMS * std::mem::size_of::<f64>();
    let all = gm_kernels(kernels, (&pose, &pose_gt, &owner), &flat::<T>(&d_rays), (size, size, n_z), budget);
    // Every candidate's row is the one-pose GM of its sample against it.
    let pick = |x: &Tensor| x.index_select(&Tensor::new(owner.as_slice(), x.device()).unwrap(), 0).unwrap();
    let each = gm_cpu(&pick(&d_rays), (&pick(&r), &pick(&t)), (&r_gt, &t_gt), None, n_z);
    let what = format!("GM of every candidate ({})", T::SUFFIX);
    assert_gm_same(&all, &each, &what);
    // The CUDA op keeps each sample's smallest (the first on ties): the CPU op's screened choice.
    let nearest = nearest_rows(&all, &counts);
    let cpu = gm_cpu(&d_rays, (&r, &t), (&r_gt, &t_gt), Some(&counts), n_z);
    assert_gm_same(&nearest, &cpu, &format!("GM to the nearest candidate ({})", T::SUFFIX));
}

#[test]
fn the_grid_matching_kernels_pick_the_cpu_ops_nearest_candidate() {
    let Some(kernels) = kernels() else { return };
    nearest_candidate_case::<f32>(kernels);
    nearest_candidate_case::<f64>(kernels);
}
