//! Whether the NVIDIA driver can load this build's kernels: their PTX (dprost's and candle's) is in the ISA of
//! the nvcc that compiled them, which a driver for an older CUDA cannot read.

/// The CUDA version of the nvcc that compiled the kernels ("13.0"); `None` in a build without `cuda`.
pub const BUILT_WITH: Option<&str> = option_env!("DPROST_CUDA_BUILD");

/// Checks a driver that runs CUDA `driver` (as `cuDriverGetVersion` gives it: 1000 × major + 10 × minor)
/// against kernels compiled by the nvcc of CUDA `built` ("13.0"); the error says what to do.
pub fn check(driver: i32, built: &str) -> Result<(), String> {
    let Some((major, minor)) =
        built.split_once('.').and_then(|(a, b)| Some((a.parse::<i32>().ok()?, b.parse::<i32>().ok()?)))
    else {
        return Ok(());
    };
    if driver >= major * 1000 + minor * 10 {
        return Ok(());
    }
    let runs = format!("{}.{}", driver / 1000, driver % 1000 / 10);
    Err(format!(
        "the NVIDIA driver runs CUDA {runs}, older than the CUDA {built} whose nvcc compiled this build's kernels, \
         so it cannot load them: install a driver for CUDA {built} or newer, or build with the nvcc of CUDA {runs}"
    ))
}

/// Checks the driver of this machine, where it answers (a build with `cuda`).
#[cfg(feature = "cuda")]
pub(crate) fn check_this_machine() -> Result<(), String> {
    use candle_core::cuda_backend::cudarc::driver::sys::{cuDriverGetVersion, CUresult};
    let mut version = 0;
    // SAFETY: the call writes one int through a valid pointer and needs no context.
    let answered = unsafe { cuDriverGetVersion(&mut version) } == CUresult::CUDA_SUCCESS;
    match BUILT_WITH {
        Some(built) if answered => check(version, built),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::check;

    #[test]
    fn a_driver_for_an_older_cuda_is_refused_with_both_versions() {
        assert_eq!(check(13000, "13.0"), Ok(()));
        assert_eq!(check(13020, "13.0"), Ok(()));
        assert_eq!(check(12080, "12.8"), Ok(()));
        let err = check(13000, "13.2").expect_err("13.0 runs no PTX of 13.2");
        assert!(err.contains("runs CUDA 13.0, older than the CUDA 13.2"), "{err}");
        assert!(err.contains("driver for CUDA 13.2 or newer") && err.contains("nvcc of CUDA 13.0"), "{err}");
        assert!(check(12090, "13.0").expect_err("12.9").contains("CUDA 12.9"));
        assert_eq!(check(0, "not a version"), Ok(()));
    }
}
