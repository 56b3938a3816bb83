//! The CUDA kernels of `kernels/dprost.cu` compiled as host C++ (through `kernels/host.h`) and run thread by
//! thread in the blocks the CUDA ops launch, against the CPU ops on the same inputs: the object grid, the
//! projector under every mix of conventions and GM with its pose gradient (one GT pose, or the nearest of
//! several), in f32 and f64, with rays that miss, a pose behind the camera and boxes across the image edge; the
//! network's ReLU and BatchNorm (with its tails, in training and evaluation) in value and gradients, and its
//! convolution's kernels with its cuBLAS plan run by a host GEMM of cuBLAS's semantics; and Adam's update with
//! the bits it sets on a NaN or an infinity.
//! The kernels do the CPU kernels' arithmetic in the same order, so the results must be the same bits. This
//! checks the kernels' indexing and arithmetic where no GPU is, with the CUDA ops' own host-side plan (the
//! projector's flags, GM's candidate owners, passes and nearest rows, the kernels' window geometry); the CUDA tests
//! (`cuda.rs`) check the launches on one. Skipped, saying why, where no C++ compiler or no `kernels/` folder
//! is found.

use crate::support::scenes::{scene, turned_candidates, volumes};
use crate::support::{assert_within_scale, values};

use candle_core::{Device, Tensor, Var, WithDType};
use dprost::compat::{HitRule, RayForm, VoxelCoords};
use dprost::nn::adam::{Adam, AdamConfig};
use dprost::nn::batch_norm::PLANE_PARTS;
use dprost::nn::conv::gemm_plan::GemmSpec;
use dprost::nn::kernel_geometry::KernelGeometry;
use dprost::ops::grid::{object_grid, rays};
use dprost::ops::loss::candidates::{nearest_rows, owners, pass_len, PACKED, TERMS, TERMS_BUDGET};
use dprost::ops::loss::{grid_matching, grid_matching_min};
use dprost::ops::projector::{project_with, Projection, VolumeStack, DEFAULT_TAU};
use libloading::{Library, Symbol};
use rand::{Rng, SeedableRng};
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

/// The kernel's values `v` in f64.
fn as_f64<T: Float>(v: &[T]) -> Vec<f64> {
    v.iter().map(|x| x.to_f64()).collect()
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
    let pose = packed::<T>(&r, &t);
    let n = b * size * size;
    let mut out = vec![T::from_f64(f64::NAN); n * 5];
    type March<T> = unsafe extern "C" fn(
        *const T,
        *const T,
        *const T,
        *const T,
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
                pose.as_ptr(),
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
    let mut sums = vec![f64::NAN; c * TERMS];
    let mut out = vec![T::from_f64(f64::NAN); c * PACKED];
    type Rays<T> =
        unsafe extern "C" fn(*const T, *const T, *const T, *const u32, *mut f64, i64, i64, i64, i32);
    type Sums = unsafe extern "C" fn(*const f64, *mut f64, i64, i64);
    type Finish<T> = unsafe extern "C" fn(*const T, *const u32, *const f64, *mut T, i64, f64);
    let per_ray = kernels.get::<Rays<T>>(&format!("gm_rays_{}", T::SUFFIX));
    let per_row = kernels.get::<Sums>("gm_rows");
    let per_candidate = kernels.get::<Sums>("gm_candidates");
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
                w as i64,
                n_z as i32,
            )
        });
        kernels.launch(n * h * TERMS, || unsafe { per_row(terms_ptr, rows_pass, (n * h) as i64, w as i64) });
    }
    let (rows_ptr, sums_ptr) = (rows.as_ptr(), sums.as_mut_ptr());
    kernels.launch(c * TERMS, || unsafe { per_candidate(rows_ptr, sums_ptr, c as i64, h as i64) });
    kernels
        .launch(c, || unsafe { finish(pose.as_ptr(), owner.as_ptr(), sums_ptr, out_ptr, c as i64, points) });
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

/// The Adam kernel's parameter after `grads` steps from `start` (moments from zero), with its NaN/∞ bits
/// of each step, launched as the CUDA optimiser launches it.
fn adam_kernel<T: Float>(
    kernels: &Kernels,
    start: &[T],
    grads: &[Vec<T>],
    cfg: &AdamConfig,
) -> (Vec<T>, Vec<u32>) {
    let n = start.len();
    let (mut p, mut m, mut v) = (start.to_vec(), vec![T::from_f64(0.0); n], vec![T::from_f64(0.0); n]);
    type Update<T> =
        unsafe extern "C" fn(*mut T, *const T, *mut T, *mut T, i64, f64, f64, f64, f64, f64, *mut u32);
    let kernel = kernels.get::<Update<T>>(&format!("adam_{}", T::SUFFIX));
    let mut flags = Vec::new();
    for (t, g) in grads.iter().enumerate() {
        let [b1, b2, step_size, bc2_sqrt, eps] = cfg.constants(t as u64 + 1);
        let mut bad = 0u32;
        let (p_ptr, m_ptr, v_ptr, bad_ptr) =
            (p.as_mut_ptr(), m.as_mut_ptr(), v.as_mut_ptr(), &mut bad as *mut u32);
        kernels.launch(n, || {
            // SAFETY: the buffers hold the `n` values the kernel reads and writes, and one word of bits.
            unsafe {
                kernel(p_ptr, g.as_ptr(), m_ptr, v_ptr, n as i64, b1, b2, step_size, bc2_sqrt, eps, bad_ptr)
            }
        });
        flags.push(bad);
    }
    (p, flags)
}

/// The CPU optimiser's parameter after `grads` steps from `start`, or its error.
fn adam_cpu<T: Float>(start: &[T], grads: &[Vec<T>], cfg: &AdamConfig) -> dprost::Result<Vec<f64>> {
    let var = Var::from_vec(start.to_vec(), start.len(), &Device::Cpu).unwrap();
    let mut adam = Adam::new(vec![("w".into(), var.clone())], *cfg)?;
    for g in grads {
        // The gradient of Σ w·g is g.
        let g = Tensor::from_vec(g.clone(), g.len(), &Device::Cpu).unwrap();
        adam.step(&(var.as_tensor() * g).unwrap().sum_all().unwrap().backward().unwrap())?;
    }
    Ok(values(var.as_tensor()))
}

fn adam_case<T: Float>(kernels: &Kernels) {
    let mut rng = ChaCha8Rng::seed_from_u64(87);
    // More values than one block, gradients from 1e-6 to 10 in size, of either sign, and one zero.
    let n = 300;
    let uniform = |rng: &mut ChaCha8Rng| -> Vec<T> {
        (0..n)
            .map(|_| T::from_f64(rng.random_range(-1.0f64..1.0) * 10f64.powf(rng.random_range(-6.0..1.0))))
            .collect()
    };
    let start = uniform(&mut rng);
    let mut grads: Vec<Vec<T>> = (0..4).map(|_| uniform(&mut rng)).collect();
    grads[1][7] = T::from_f64(0.0);
    let cfg = AdamConfig { lr: 3e-3, ..AdamConfig::default() };
    let (p, flags) = adam_kernel(kernels, &start, &grads, &cfg);
    assert_eq!(flags, vec![0; grads.len()], "no NaN or infinity ({})", T::SUFFIX);
    assert_same(&p, &adam_cpu(&start, &grads, &cfg).unwrap(), &format!("Adam's parameter ({})", T::SUFFIX));
    // A NaN in the gradient sets both bits (the parameter becomes NaN too, and stays so through its moments),
    // and the CPU names the gradient.
    grads[2][5] = T::from_f64(f64::NAN);
    let (_, flags) = adam_kernel(kernels, &start, &grads, &cfg);
    assert_eq!(flags, vec![0, 0, 3, 2], "a NaN gradient ({})", T::SUFFIX);
    let err = adam_cpu(&start, &grads, &cfg).unwrap_err().to_string();
    assert!(err.contains("the gradient of w"), "{err}");
    // A step too large for the dtype sets the parameter's bit alone.
    let huge = AdamConfig { lr: f64::MAX, ..cfg };
    let (_, flags) = adam_kernel(kernels, &start, &grads[..1], &huge);
    assert_eq!(flags, vec![2], "an infinite parameter ({})", T::SUFFIX);
}

#[test]
fn the_adam_kernel_gives_the_cpu_optimisers_bits_and_flags_what_is_not_finite() {
    let Some(kernels) = kernels() else { return };
    adam_case::<f32>(kernels);
    adam_case::<f64>(kernels);
}

/// Values of `n` drawn from N(`mean`, 1) in the dtype of `T`, a quarter of them set to zero.
fn normal<T: Float>(rng: &mut ChaCha8Rng, n: usize, mean: f64) -> Vec<T> {
    use rand_distr::{Distribution, StandardNormal};
    (0..n)
        .map(|i| {
            let v: f64 = StandardNormal.sample(rng);
            T::from_f64(if i % 4 == 1 { 0.0 } else { mean + v })
        })
        .collect()
}

fn relu_case<T: Float>(kernels: &Kernels) {
    let mut rng = ChaCha8Rng::seed_from_u64(88);
    let n = 333;
    let (x, g) = (normal::<T>(&mut rng, n, 0.0), normal::<T>(&mut rng, n, 0.0));
    type Relu<T> = unsafe extern "C" fn(*const T, *mut T, i64);
    type Grad<T> = unsafe extern "C" fn(*const T, *const T, *mut T, i64);
    let (relu, grad) = (
        kernels.get::<Relu<T>>(&format!("relu_{}", T::SUFFIX)),
        kernels.get::<Grad<T>>(&format!("relu_grad_{}", T::SUFFIX)),
    );
    let (mut y, mut dx) = (vec![T::from_f64(f64::NAN); n], vec![T::from_f64(f64::NAN); n]);
    let (y_ptr, dx_ptr) = (y.as_mut_ptr(), dx.as_mut_ptr());
    // SAFETY (both launches): every buffer holds the kernel's `n` values.
    kernels.launch(n, || unsafe { relu(x.as_ptr(), y_ptr, n as i64) });
    kernels.launch(n, || unsafe { grad(y_ptr, g.as_ptr(), dx_ptr, n as i64) });
    let xv = Var::from_vec(x.clone(), n, &Device::Cpu).unwrap();
    let out = dprost::nn::activation::relu(xv.as_tensor()).unwrap();
    let gt = Tensor::from_vec(g.clone(), n, &Device::Cpu).unwrap();
    let grads = (&out * gt).unwrap().sum_all().unwrap().backward().unwrap();
    assert_same(&y, &values(&out), &format!("ReLU ({})", T::SUFFIX));
    assert_same(
        &dx,
        &values(grads.get(xv.as_tensor()).unwrap()),
        &format!("ReLU's gradient ({})", T::SUFFIX),
    );
}

#[test]
fn the_relu_kernels_give_the_cpu_ops_bits() {
    let Some(kernels) = kernels() else { return };
    relu_case::<f32>(kernels);
    relu_case::<f64>(kernels);
}

/// BatchNorm's output, the gradients of x, weight, bias and the residual, and the running mean and variance
/// after the step, by the kernels in the order the CUDA op launches them, for a `[b, c, h·w]` input `x`, parameters and running statistics `params`
/// (weight, bias, mean, variance, each `[c]`), an optional residual and the output gradient `g`.
fn bn_kernels<T: Float>(
    kernels: &Kernels,
    (x, dims): (&[T], (usize, usize, usize)),
    params: [&[T]; 4],
    residual: Option<&[T]>,
    g: &[T],
    (train, relu): (bool, bool),
) -> [Vec<T>; 7] {
    let (b, c, hw) = dims;
    let (n, planes) = (x.len(), b * c);
    let nan = || T::from_f64(f64::NAN);
    type Stats<T> = unsafe extern "C" fn(*const T, *mut f64, i64, i64, i64);
    type Channel<T> = unsafe extern "C" fn(*const T, *const f64, *const T, *const T, *mut T, i64, i64, i64);
    type Normalise<T> = unsafe extern "C" fn(*const T, *const T, *const T, *mut T, i64, i64, i64, i32, i32);
    type ReluGrad<T> = unsafe extern "C" fn(*const T, *const T, *mut T, i64);
    type Sums<T> = unsafe extern "C" fn(*const T, *const T, *const T, *mut f64, i64, i64, i64);
    type ChannelSums<T> = unsafe extern "C" fn(*const T, *const f64, *mut T, i64, i64);
    type InputGrad<T> = unsafe extern "C" fn(*const T, *const T, *const T, *mut T, i64, i64, i64, i64, i32);
    type Running<T> = unsafe extern "C" fn(*mut T, *const T, i64, i32, f64, f64, f64);
    type RunningConstants<T> = unsafe extern "C" fn(*const T, *const T, *const T, *const T, *mut T, i64);
    let name = |k: &str| format!("{k}_{}", T::SUFFIX);
    let (planes_i, c_i, hw_i, b_i, n_i) = (planes as i64, c as i64, hw as i64, b as i64, n as i64);
    let mut partial = vec![f64::NAN; 2 * planes * PLANE_PARTS];
    let partial_ptr = partial.as_mut_ptr();
    let mut running = (params[2].to_vec(), params[3].to_vec());
    // SAFETY (every launch): the buffers hold what the kernels read and write for `dims`.
    let aux = if train {
        let (plane_stats, channel_stats) = (
            kernels.get::<Stats<T>>(&name("bn_plane_stats")),
            kernels.get::<Channel<T>>(&name("bn_channel_stats")),
        );
        let mut aux = vec![nan(); 4 * c];
        let (aux_ptr, (w, bias)) = (aux.as_mut_ptr(), (params[0].as_ptr(), params[1].as_ptr()));
        kernels.launch(planes * PLANE_PARTS, || unsafe {
            plane_stats(x.as_ptr(), partial_ptr, planes_i, c_i, hw_i)
        });
        kernels.launch(c, || unsafe {
            channel_stats(x.as_ptr(), partial_ptr, w, bias, aux_ptr, b_i, c_i, hw_i)
        });
        let update = kernels.get::<Running<T>>(&name("bn_running"));
        let (momentum, unbiased) = (dprost::nn::batch_norm::MOMENTUM, (b * hw) as f64 / (b * hw - 1) as f64);
        for (row, scale, r) in [(2, 1.0, running.0.as_mut_ptr()), (3, unbiased, running.1.as_mut_ptr())] {
            kernels
                .launch(c, || unsafe { update(r, aux.as_ptr(), c_i, row, scale, 1.0 - momentum, momentum) });
        }
        aux
    } else {
        let constants = kernels.get::<RunningConstants<T>>(&name("bn_running_constants"));
        let mut aux = vec![nan(); 4 * c];
        let (aux_ptr, [w, bias, mean, var]) = (aux.as_mut_ptr(), params.map(<[T]>::as_ptr));
        kernels.launch(c, || unsafe { constants(w, bias, mean, var, aux_ptr, c_i) });
        aux
    };
    let (mut y, mut gy) = (vec![nan(); n], vec![nan(); n]);
    let (y_ptr, gy_ptr) = (y.as_mut_ptr(), gy.as_mut_ptr());
    let tail = kernels.get::<Normalise<T>>(&name("bn_tail"));
    let r = residual.unwrap_or(x);
    let flags = (residual.is_some() as i32, relu as i32);
    kernels.launch(n, || unsafe {
        tail(x.as_ptr(), aux.as_ptr(), r.as_ptr(), y_ptr, n_i, c_i, hw_i, flags.0, flags.1)
    });
    if relu {
        let grad = kernels.get::<ReluGrad<T>>(&name("relu_grad"));
        kernels.launch(n, || unsafe { grad(y_ptr, g.as_ptr(), gy_ptr, n_i) });
    } else {
        gy.copy_from_slice(g);
    }
    let (plane_sums, channel_sums) = (
        kernels.get::<Sums<T>>(&name("bn_plane_sums")),
        kernels.get::<ChannelSums<T>>(&name("bn_channel_sums")),
    );
    let mut sums = vec![nan(); 8 * c];
    let sums_ptr = sums.as_mut_ptr();
    kernels.launch(planes * PLANE_PARTS, || unsafe {
        plane_sums(x.as_ptr(), gy_ptr, aux.as_ptr(), partial_ptr, planes_i, c_i, hw_i)
    });
    kernels.launch(c, || unsafe { channel_sums(aux.as_ptr(), partial_ptr, sums_ptr, b_i, c_i) });
    assert!(sums[..4 * c] == aux[..], "the sums carry the constants");
    assert!(sums[6 * c..].iter().all(|&v| v == T::from_f64(0.0)), "the statistics get no gradient");
    let mut dx = vec![nan(); n];
    let (dx_ptr, input_grad) = (dx.as_mut_ptr(), kernels.get::<InputGrad<T>>(&name("bn_input_grad")));
    kernels.launch(n, || unsafe {
        input_grad(x.as_ptr(), gy_ptr, sums.as_ptr(), dx_ptr, n_i, b_i, c_i, hw_i, train as i32)
    });
    [y, dx, sums[4 * c..5 * c].to_vec(), sums[5 * c..6 * c].to_vec(), gy, running.0, running.1]
}

/// The CPU layer's output, the gradients of x, weight, bias and the residual, and its running statistics after
/// the step, for the same arguments.
fn bn_cpu<T: Float>(
    (x, dims): (&[T], (usize, usize, usize)),
    params: [&[T]; 4],
    residual: Option<&[T]>,
    g: &[T],
    (train, relu): (bool, bool),
) -> [Vec<f64>; 7] {
    use candle_nn::{VarBuilder, VarMap};
    use dprost::nn::batch_norm::{BatchNorm2d, Tail};
    let (b, c, hw) = dims;
    let shape = (b, c, hw, 1);
    let vm = VarMap::new();
    let bn = BatchNorm2d::new(VarBuilder::from_varmap(&vm, T::DTYPE, &Device::Cpu), c).unwrap();
    for (name, v) in ["weight", "bias", "running_mean", "running_var"].into_iter().zip(params) {
        vm.data().lock().unwrap()[name].set(&Tensor::from_vec(v.to_vec(), c, &Device::Cpu).unwrap()).unwrap();
    }
    let var = |v: &[T]| Var::from_vec(v.to_vec(), shape, &Device::Cpu).unwrap();
    let (xv, rv) = (var(x), var(residual.unwrap_or(x)));
    let tail = match (residual, relu) {
        (Some(_), _) => Tail::AddRelu(rv.as_tensor()),
        (None, true) => Tail::Relu,
        (None, false) => Tail::Identity,
    };
    let y = bn.forward_tail(xv.as_tensor(), train, tail).unwrap();
    let gt = Tensor::from_vec(g.to_vec(), shape, &Device::Cpu).unwrap();
    let grads = (&y * gt).unwrap().sum_all().unwrap().backward().unwrap();
    let data = vm.data().lock().unwrap();
    let grad = |t: &Tensor| grads.get(t).map(values).unwrap_or_default();
    let gr = if residual.is_some() { grad(rv.as_tensor()) } else { Vec::new() };
    let running = |n: &str| values(data[n].as_tensor());
    let (weight, bias) = (grad(data["weight"].as_tensor()), grad(data["bias"].as_tensor()));
    [values(&y), grad(xv.as_tensor()), weight, bias, gr, running("running_mean"), running("running_var")]
}

fn batch_norm_case<T: Float>(kernels: &Kernels) {
    let mut rng = ChaCha8Rng::seed_from_u64(89);
    // 63 values a plane: 7 full lanes of 8 and a remainder; a channel mean far from zero.
    let dims = (3usize, 5usize, 63usize);
    let n = dims.0 * dims.1 * dims.2;
    let x = normal::<T>(&mut rng, n, 40.0);
    let (r, g) = (normal::<T>(&mut rng, n, 0.0), normal::<T>(&mut rng, n, 0.0));
    // No zero weight: candle adds a parameter's gradient to zeros, which turns the op's −0 into +0.
    let weight: Vec<T> =
        normal::<T>(&mut rng, dims.1, 1.0).iter().map(|v| T::from_f64(v.to_f64() + 0.5)).collect();
    let bias = normal::<T>(&mut rng, dims.1, 0.0);
    let mean = normal::<T>(&mut rng, dims.1, 40.0);
    let var: Vec<T> =
        normal::<T>(&mut rng, dims.1, 0.0).iter().map(|v| T::from_f64(1.0 + v.to_f64().abs())).collect();
    let params = [&weight[..], &bias, &mean, &var];
    let names = [
        "output",
        "input gradient",
        "weight gradient",
        "bias gradient",
        "residual gradient",
        "running mean",
        "running variance",
    ];
    for (train, residual, relu) in [
        (true, true, true),
        (true, false, true),
        (true, false, false),
        (false, true, true),
        (false, false, false),
    ] {
        let residual = residual.then_some(&r[..]);
        let got = bn_kernels(kernels, (&x, dims), params, residual, &g, (train, relu));
        let want = bn_cpu((&x, dims), params, residual, &g, (train, relu));
        for ((got, want), name) in got.iter().zip(&want).zip(names) {
            if !want.is_empty() {
                let what = format!(
                    "BatchNorm ({}, train {train}, residual {}, ReLU {relu}): {name}",
                    T::SUFFIX,
                    residual.is_some()
                );
                assert_same(got, want, &what);
            }
        }
    }
}

#[test]
fn the_batch_norm_kernels_give_the_cpu_layers_bits_in_value_and_gradients() {
    let Some(kernels) = kernels() else { return };
    batch_norm_case::<f32>(kernels);
    batch_norm_case::<f64>(kernels);
}

fn max_pool_case<T: Float>(kernels: &Kernels) {
    let mut rng = ChaCha8Rng::seed_from_u64(90);
    let (b, c, h, w) = (2usize, 3usize, 9usize, 8usize);
    let n = b * c * h * w;
    // ReLU-like input: many ties at zero, a few repeated maxima, one NaN.
    let mut x: Vec<T> =
        normal::<T>(&mut rng, n, 0.0).iter().map(|v| T::from_f64(v.to_f64().max(0.0))).collect();
    x[10] = x[11];
    x[100] = T::from_f64(f64::NAN);
    type Forward<T> = unsafe extern "C" fn(*const T, *mut T, i64, KernelGeometry);
    type Backward<T> = unsafe extern "C" fn(*const T, *const T, *mut T, i64, KernelGeometry);
    let forward = kernels.get::<Forward<T>>(&format!("max_pool_{}", T::SUFFIX));
    let backward = kernels.get::<Backward<T>>(&format!("max_pool_grad_{}", T::SUFFIX));
    // ResNet's 3×3/2 with padding 1, a window as large as the stride, overlapping windows at stride 1, a window
    // wider than the padded image is tall at stride 3.
    for (k, stride, pad) in [(3usize, 2usize, 1usize), (2, 2, 0), (3, 1, 1), (5, 3, 2)] {
        let geometry = KernelGeometry::pool([b, c, h, w], k, stride, pad).unwrap();
        let (ho, wo) = (geometry.ho as usize, geometry.wo as usize);
        let cells = b * c * ho * wo;
        let gy = normal::<T>(&mut rng, cells, 0.0);
        let (mut y, mut gx) = (vec![T::from_f64(f64::NAN); cells], vec![T::from_f64(f64::NAN); n]);
        let (y_ptr, gx_ptr) = (y.as_mut_ptr(), gx.as_mut_ptr());
        // SAFETY (both launches): the buffers hold the values the kernels read and write for the geometry.
        kernels.launch(cells, || unsafe { forward(x.as_ptr(), y_ptr, cells as i64, geometry) });
        kernels.launch(n, || unsafe { backward(x.as_ptr(), gy.as_ptr(), gx_ptr, n as i64, geometry) });
        let xv = Var::from_vec(x.clone(), (b, c, h, w), &Device::Cpu).unwrap();
        let out = dprost::nn::pool::max_pool2d(xv.as_tensor(), k, stride, pad).unwrap();
        let g = Tensor::from_vec(gy.clone(), (b, c, ho, wo), &Device::Cpu).unwrap();
        let grads = (&out * g).unwrap().sum_all().unwrap().backward().unwrap();
        let what = format!("max-pool {k}×{k}/{stride}, padding {pad} ({})", T::SUFFIX);
        assert_same(&y, &values(&out), &what);
        assert_same(&gx, &values(grads.get(xv.as_tensor()).unwrap()), &format!("{what}: input gradient"));
    }
}

#[test]
fn the_max_pool_kernels_give_the_cpu_ops_bits_in_value_and_gradient() {
    let Some(kernels) = kernels() else { return };
    max_pool_case::<f32>(kernels);
    max_pool_case::<f64>(kernels);
}

/// cuBLAS's strided-batched GEMM on host buffers, column-major as cuBLAS reads them: for each batch i,
/// C = op(A)·op(B) at offsets i·stride, where element (r, c) of a stored matrix with leading dimension ld is
/// at r + c·ld.
fn cublas_gemm<T: Float>(spec: &GemmSpec, a: &[T], b: &[T], c: &mut [T]) {
    for i in 0..spec.batch {
        let (a, b) = (&a[i * spec.stride_a..], &b[i * spec.stride_b..]);
        let c = &mut c[i * spec.stride_c..];
        for col in 0..spec.n {
            for row in 0..spec.m {
                let mut acc = 0.0f64;
                for p in 0..spec.k {
                    let x = if spec.trans_a { a[p + row * spec.lda] } else { a[row + p * spec.lda] };
                    let y = if spec.trans_b { b[col + p * spec.ldb] } else { b[p + col * spec.ldb] };
                    acc += x.to_f64() * y.to_f64();
                }
                c[row + col * spec.ldc] = T::from_f64(acc);
            }
        }
    }
}

fn conv_case<T: Float>(kernels: &Kernels, rel: f64) {
    use dprost::nn::conv::{conv2d, gemm_plan, Conv2dConfig};
    let mut rng = ChaCha8Rng::seed_from_u64(91);
    type Im2col<T> = unsafe extern "C" fn(*const T, *mut T, i64, KernelGeometry);
    type Col2im<T> = unsafe extern "C" fn(*const T, *mut T, i64, KernelGeometry);
    type ChannelMajor<T> = unsafe extern "C" fn(*const T, *mut T, i64, i64, i64, i64);
    let im2col = kernels.get::<Im2col<T>>(&format!("im2col_{}", T::SUFFIX));
    let col2im = kernels.get::<Col2im<T>>(&format!("col2im_{}", T::SUFFIX));
    let channel_major = kernels.get::<ChannelMajor<T>>(&format!("to_channel_major_{}", T::SUFFIX));
    // ResNet's convolutions (3×3 at strides 1 and 2, the 1×1 shortcut, the 7×7 stem) on a 9×8 input whose
    // stride does not divide it, and a kernel larger than the image.
    for (k, stride, pad, o) in
        [(3usize, 1usize, 1usize, 5usize), (3, 2, 1, 4), (1, 2, 0, 6), (7, 2, 3, 3), (5, 1, 3, 2)]
    {
        let (b, c, h, w) = (2usize, 3usize, 9usize, 8usize);
        let x = normal::<T>(&mut rng, b * c * h * w, 0.0);
        let wt = normal::<T>(&mut rng, o * c * k * k, 0.0);
        let g = KernelGeometry::conv(&(b, c, h, w).into(), &(o, c, k, k).into(), stride, pad).unwrap();
        let (kk, l, n) = (g.k(), g.l(), g.n());
        let gy = normal::<T>(&mut rng, b * o * l, 0.0);
        let nan = || T::from_f64(f64::NAN);
        // SAFETY (every launch): the buffers hold what the kernels read and write for the geometry.
        let mut cols = vec![nan(); kk * n];
        let cols_ptr = cols.as_mut_ptr();
        kernels.launch(kk * n, || unsafe { im2col(x.as_ptr(), cols_ptr, (kk * n) as i64, g) });
        let mut y = vec![nan(); b * o * l];
        cublas_gemm(&gemm_plan::forward(&g, o), &cols, &wt, &mut y);
        let mut gcm = vec![nan(); o * n];
        let gcm_ptr = gcm.as_mut_ptr();
        kernels.launch(o * n, || unsafe {
            channel_major(gy.as_ptr(), gcm_ptr, (o * n) as i64, b as i64, o as i64, l as i64)
        });
        let mut gw = vec![nan(); o * kk];
        cublas_gemm(&gemm_plan::weight_grad(&g, o), &cols, &gcm, &mut gw);
        let mut grad_cols = vec![nan(); kk * n];
        cublas_gemm(&gemm_plan::input_grad(&g, o), &gy, &wt, &mut grad_cols);
        let mut dx = vec![nan(); x.len()];
        let dx_ptr = dx.as_mut_ptr();
        kernels.launch(x.len(), || unsafe { col2im(grad_cols.as_ptr(), dx_ptr, x.len() as i64, g) });

        let xv = Var::from_vec(x.clone(), (b, c, h, w), &Device::Cpu).unwrap();
        let wv = Var::from_vec(wt.clone(), (o, c, k, k), &Device::Cpu).unwrap();
        let out = conv2d(xv.as_tensor(), wv.as_tensor(), Conv2dConfig { stride, padding: pad }).unwrap();
        let gt = Tensor::from_vec(gy.clone(), out.dims(), &Device::Cpu).unwrap();
        let grads = (&out * gt).unwrap().sum_all().unwrap().backward().unwrap();
        let what = format!("conv {k}×{k}/{stride}, padding {pad} ({})", T::SUFFIX);
        assert_within_scale(&as_f64(&y), &values(&out), rel, &what);
        assert_within_scale(
            &as_f64(&dx),
            &values(grads.get(xv.as_tensor()).unwrap()),
            rel,
            &format!("{what}: input gradient"),
        );
        assert_within_scale(
            &as_f64(&gw),
            &values(grads.get(wv.as_tensor()).unwrap()),
            rel,
            &format!("{what}: weight gradient"),
        );
    }
}

#[test]
fn the_convolution_kernels_and_gemm_plan_give_the_cpu_convolution() {
    let Some(kernels) = kernels() else { return };
    conv_case::<f32>(kernels, 1e-5);
    conv_case::<f64>(kernels, 1e-12);
}
