//! With the `cuda` feature, compiles `kernels/dprost.cu` to PTX with nvcc (found through `CUDA_HOME` or the
//! `PATH`) for `CUDA_COMPUTE_CAP` (default 80); the PTX is embedded in the library, and nvcc's CUDA version
//! (`DPROST_CUDA_BUILD`, which the driver must run) beside it. Without the feature it does nothing, so a CPU
//! build needs no CUDA toolkit.

use std::path::PathBuf;
use std::process::Command;

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    if std::env::var_os("CARGO_FEATURE_CUDA").is_none() {
        return;
    }
    println!("cargo:rerun-if-changed=kernels/dprost.cu");
    println!("cargo:rerun-if-env-changed=CUDA_COMPUTE_CAP");
    println!("cargo:rerun-if-env-changed=CUDA_HOME");
    let out = PathBuf::from(std::env::var("OUT_DIR").expect("OUT_DIR")).join("dprost.ptx");
    let cap = std::env::var("CUDA_COMPUTE_CAP").unwrap_or_else(|_| "80".into());
    let nvcc = std::env::var_os("CUDA_HOME")
        .map(|home| PathBuf::from(home).join("bin").join("nvcc"))
        .filter(|p| p.exists())
        .unwrap_or_else(|| PathBuf::from("nvcc"));
    let status = Command::new(&nvcc)
        .args(["--ptx", "-O3", "-fmad=false", "--std=c++17"])
        .arg(format!("-arch=compute_{cap}"))
        .arg("kernels/dprost.cu")
        .arg("-o")
        .arg(&out)
        .status()
        .unwrap_or_else(|e| {
            panic!("{}: {e} (the cuda feature needs nvcc: set CUDA_HOME or PATH)", nvcc.display())
        });
    assert!(status.success(), "nvcc failed on kernels/dprost.cu");
    let version = Command::new(&nvcc).arg("--version").output().expect("nvcc --version");
    let text = String::from_utf8_lossy(&version.stdout);
    let release = text.split("release ").nth(1).and_then(|r| r.split(',').next()).unwrap_or_default();
    println!("cargo:rustc-env=DPROST_CUDA_BUILD={release}");
}
