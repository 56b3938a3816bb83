//! Opening the device a config key or flag names (`cpu` or `cuda:N`): the NVIDIA driver checked first, and a
//! build without CUDA told apart from a machine without a usable GPU.

use crate::error::{candle_message, Error, Result};
use candle_core::Device;

/// The device a config or flag names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeviceSpec {
    /// The CPU.
    Cpu,
    /// CUDA device number N.
    Cuda(usize),
}

impl DeviceSpec {
    /// Parses "cpu" or "cuda:N" (also "cuda" for device 0); `context` names where the text came from.
    pub fn parse(text: &str, context: &str) -> Result<Self> {
        match text {
            "cpu" => Ok(DeviceSpec::Cpu),
            "cuda" => Ok(DeviceSpec::Cuda(0)),
            _ => text.strip_prefix("cuda:").and_then(|n| n.parse().ok()).map(DeviceSpec::Cuda).ok_or_else(
                || Error::config(context, format!("`{text}` is not a device: expected cpu or cuda:N")),
            ),
        }
    }
}

/// The candle device `text` (`cpu` or `cuda:N`) names; an error names `field`, where the text came from.
pub fn device_named(text: &str, field: &str) -> Result<Device> {
    device(DeviceSpec::parse(text, field)?, field)
}

/// The candle device `spec` names; an error names `field`, where the spec came from (a config key or a flag).
pub fn device(spec: DeviceSpec, field: &str) -> Result<Device> {
    match spec {
        DeviceSpec::Cpu => Ok(Device::Cpu),
        DeviceSpec::Cuda(n) => {
            #[cfg(feature = "cuda")]
            super::driver::check_this_machine()
                .map_err(|msg| Error::config(field, format!("cuda:{n}: {msg}")))?;
            Device::new_cuda(n).map_err(|e| {
                let hint = if cfg!(feature = "cuda") {
                    "no usable NVIDIA GPU or driver"
                } else {
                    "CUDA needs a build with --features cuda"
                };
                Error::config(field, format!("cuda:{n}: {} ({hint})", candle_message(&e)))
            })
        }
    }
}

/// Whether `t` lives on a CUDA device, where a fused kernel runs its CUDA version (and keeps its buffers).
pub fn on_cuda(t: &candle_core::Tensor) -> bool {
    t.device().is_cuda()
}

/// Whether f32 GEMMs on `device` can use TF32 at all (`run.tf32`): on a CUDA device only.
pub fn has_tf32(device: &Device) -> bool {
    device.is_cuda()
}
