//! A device's memory: how much it has, refusing up front work whose estimate exceeds it, and naming the sizes
//! to lower when an allocation on it fails anyway.

use crate::error::{candle_message, Error, Result};
use crate::util::memory::{check_fits_within, total_bytes};
use candle_core::Device;

/// What an allocation failure says on a CUDA device (the driver's, and cuBLAS's for its workspace).
const OUT_OF_MEMORY: [&str; 2] = ["CUDA_ERROR_OUT_OF_MEMORY", "CUBLAS_STATUS_ALLOC_FAILED"];

/// The total memory of `device` in bytes: the machine's for the CPU, the GPU's for a CUDA device; `None`
/// where it is unknown.
pub fn device_memory(device: &Device) -> Result<Option<u64>> {
    match device {
        Device::Cpu => Ok(total_bytes()),
        #[cfg(feature = "cuda")]
        Device::Cuda(dev) => {
            use candle_core::cuda_backend::WrapErr;
            let (_, total) = dev.cuda_stream().context().mem_get_info().w()?;
            Ok(Some(total as u64))
        }
        _ => Ok(None),
    }
}

/// Refuses work whose estimated memory `bytes` exceeds the memory of `device`; `key` names the config keys
/// or flags that set its size and `what` the work ("a training step").
pub fn check_fits_on(device: &Device, key: &str, what: &str, bytes: u64) -> Result<()> {
    check_fits_within(key, what, bytes, device_memory(device)?, &place(device))
}

/// Whether `err` is a failed allocation on a device, which a smaller size avoids.
pub fn is_out_of_memory(err: &Error) -> bool {
    match err {
        Error::Candle(e) => {
            let text = candle_message(e);
            OUT_OF_MEMORY.iter().any(|m| text.contains(m))
        }
        _ => false,
    }
}

/// `err` as a refused size (exit code 2) naming `key`, the config keys or flags that set the size of
/// `what`, when it is a failed allocation on `device`; any other error unchanged.
pub fn name_sizes_on_out_of_memory(err: Error, device: &Device, key: &str, what: &str) -> Error {
    match &err {
        Error::Candle(e) if is_out_of_memory(&err) => {
            let cause = candle_message(e);
            Error::config(
                key,
                format!("{what} ran out of the memory of {} ({cause}); a smaller size fits", place(device)),
            )
        }
        _ => err,
    }
}

/// The device in words, for messages.
fn place(device: &Device) -> String {
    match device.location() {
        candle_core::DeviceLocation::Cpu => "this machine".to_string(),
        candle_core::DeviceLocation::Cuda { gpu_id } => format!("cuda:{gpu_id}"),
        candle_core::DeviceLocation::Metal { gpu_id } => format!("metal:{gpu_id}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_allocation_failure_names_the_sizes_and_other_errors_pass() {
        let oom = Error::Candle(candle_core::Error::Msg(
            "DriverError(CUDA_ERROR_OUT_OF_MEMORY, \"out of memory\")".into(),
        ));
        assert!(is_out_of_memory(&oom));
        let named =
            name_sizes_on_out_of_memory(oom, &Device::Cpu, "data.n_real + data.n_pbr", "a training step");
        let text = named.to_string();
        assert!(matches!(named, Error::Config { .. }), "{text}");
        assert!(
            text.starts_with("data.n_real + data.n_pbr: a training step ran out of the memory"),
            "{text}"
        );
        assert!(text.contains("CUDA_ERROR_OUT_OF_MEMORY") && text.contains("a smaller size fits"), "{text}");
        let traced = candle_core::Error::WithBacktrace {
            inner: Box::new(candle_core::Error::Msg("CUDA_ERROR_OUT_OF_MEMORY".into())),
            backtrace: Box::new(std::backtrace::Backtrace::force_capture()),
        };
        let named = name_sizes_on_out_of_memory(Error::Candle(traced), &Device::Cpu, "k", "w").to_string();
        assert_eq!(
            named,
            "k: w ran out of the memory of this machine (CUDA_ERROR_OUT_OF_MEMORY); a smaller size fits"
        );
        let other = Error::Candle(candle_core::Error::Msg("shape mismatch".into()));
        assert!(matches!(name_sizes_on_out_of_memory(other, &Device::Cpu, "k", "w"), Error::Candle(_)));
        assert!(!is_out_of_memory(&Error::config("k", "CUDA_ERROR_OUT_OF_MEMORY in a message")));
    }

    #[test]
    fn work_beyond_the_machines_memory_is_refused_naming_the_key() {
        let Some(total) = total_bytes() else { return };
        assert!(check_fits_on(&Device::Cpu, "--batch-size", "a batch", total / 2).is_ok());
        let err = check_fits_on(&Device::Cpu, "--batch-size", "a batch", total + 1).unwrap_err().to_string();
        assert!(err.starts_with("--batch-size: a batch needs about"), "{err}");
        assert!(err.ends_with("of memory of this machine"), "{err}");
    }
}
