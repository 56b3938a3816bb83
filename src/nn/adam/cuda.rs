//! Adam on a CUDA device: the moments in device buffers and one fused in-place launch per parameter
//! (`adam_*` of `kernels/dprost.cu`, the CPU update's arithmetic), whose NaN/∞ bits are read back once a
//! step for all parameters.

use crate::backend::cuda::{kernel_name, launch_for, view, MODULE, PTX};
use candle_core::backend::BackendDevice;
use candle_core::cuda_backend::cudarc::driver::{CudaSlice, DeviceRepr, PushKernelArg};
use candle_core::cuda_backend::{CudaDType, WrapErr};
use candle_core::{
    CpuStorage, CudaDevice, CudaStorage, DType, Device, InplaceOp2, Layout, Tensor, Var, WithDType,
};
use std::sync::Mutex;

/// A moment buffer on the parameter's CUDA device.
pub(super) enum Buffer {
    F32(CudaSlice<f32>),
    F64(CudaSlice<f64>),
}

impl Buffer {
    /// Zeros for `var` (f32 or f64, on a CUDA device).
    pub(super) fn zeros(var: &Var) -> candle_core::Result<Self> {
        let dev = var.device().as_cuda_device()?;
        let n = var.elem_count();
        match var.dtype() {
            DType::F32 => Ok(Buffer::F32(dev.alloc_zeros(n)?)),
            DType::F64 => Ok(Buffer::F64(dev.alloc_zeros(n)?)),
            other => candle_core::bail!("adam: expected an f32 or f64 parameter, got {other:?}"),
        }
    }

    /// The values of the CPU tensor `t` (f32 or f64) on `device`.
    pub(super) fn from_host(t: &Tensor, device: &Device) -> candle_core::Result<Self> {
        let dev = device.as_cuda_device()?;
        let t = t.flatten_all()?;
        match t.dtype() {
            DType::F32 => Ok(Buffer::F32(dev.clone_htod(&t.to_vec1::<f32>()?)?)),
            DType::F64 => Ok(Buffer::F64(dev.clone_htod(&t.to_vec1::<f64>()?)?)),
            other => candle_core::bail!("adam: expected an f32 or f64 moment, got {other:?}"),
        }
    }

    /// The buffer as a CPU tensor of shape `dims`.
    pub(super) fn to_host(&self, dims: &[usize], device: &Device) -> candle_core::Result<Tensor> {
        let dev = device.as_cuda_device()?;
        match self {
            Buffer::F32(s) => Tensor::from_vec(dev.clone_dtoh(s)?, dims, &Device::Cpu),
            Buffer::F64(s) => Tensor::from_vec(dev.clone_dtoh(s)?, dims, &Device::Cpu),
        }
    }
}

/// The parameters of one step updated on a CUDA device, in order, and their NaN/∞ bits there (one word each).
#[derive(Default)]
pub(super) struct Step {
    flags: Option<(CudaDevice, CudaSlice<u32>)>,
    names: Vec<String>,
}

impl Step {
    /// Updates `param` in place from `grad` (contiguous, the parameter's shape) and the moments, as the CPU
    /// update does with the constants `k`; `capacity` bounds the parameters of the step.
    pub(super) fn update(
        &mut self,
        param: &Tensor,
        grad: &Tensor,
        (m, v): (&mut Buffer, &mut Buffer),
        k: [f64; 5],
        name: &str,
        capacity: usize,
    ) -> candle_core::Result<()> {
        let dev = param.device().as_cuda_device()?;
        let (flags_dev, bits) = match &mut self.flags {
            Some(flags) => flags,
            None => self.flags.insert((dev.clone(), dev.alloc_zeros(capacity)?)),
        };
        let slot = self.names.len();
        if !dev.same_device(flags_dev) {
            candle_core::bail!("adam: the parameters are on more than one CUDA device")
        }
        if slot >= bits.len() {
            candle_core::bail!("adam: more parameters in a step than the optimiser holds")
        }
        let op = Update { m: Mutex::new(m), v: Mutex::new(v), k, flags: Mutex::new(bits), slot };
        param.inplace_op2(grad, &op)?;
        self.names.push(name.to_string());
        Ok(())
    }

    /// Each updated parameter's name and bits (one read from the device).
    pub(super) fn bits(&self) -> candle_core::Result<Vec<(&str, u8)>> {
        let Some((dev, bits)) = &self.flags else { return Ok(Vec::new()) };
        let bits = dev.clone_dtoh(bits)?;
        Ok(self.names.iter().zip(bits).map(|(n, b)| (n.as_str(), b as u8)).collect())
    }
}

/// The in-place op: arguments (parameter, gradient).
struct Update<'a> {
    m: Mutex<&'a mut Buffer>,
    v: Mutex<&'a mut Buffer>,
    k: [f64; 5],
    flags: Mutex<&'a mut CudaSlice<u32>>,
    slot: usize,
}

fn poisoned<T>(_: T) -> candle_core::Error {
    candle_core::Error::Msg("adam: poisoned".into())
}

impl InplaceOp2 for Update<'_> {
    fn name(&self) -> &'static str {
        "adam-update-cuda"
    }

    fn cpu_fwd(&self, _: &mut CpuStorage, _: &Layout, _: &CpuStorage, _: &Layout) -> candle_core::Result<()> {
        candle_core::bail!("adam: the moments are on a CUDA device and the parameter is not")
    }

    fn cuda_fwd(
        &self,
        p: &mut CudaStorage,
        lp: &Layout,
        g: &CudaStorage,
        lg: &Layout,
    ) -> candle_core::Result<()> {
        let mut m = self.m.lock().map_err(poisoned)?;
        let mut v = self.v.lock().map_err(poisoned)?;
        let mut flags = self.flags.lock().map_err(poisoned)?;
        let bad = &mut **flags;
        match (&mut **m, &mut **v) {
            (Buffer::F32(m), Buffer::F32(v)) => self.run::<f32>(p, lp, g, lg, (m, v), bad),
            (Buffer::F64(m), Buffer::F64(v)) => self.run::<f64>(p, lp, g, lg, (m, v), bad),
            _ => candle_core::bail!("adam: the moments' dtypes differ"),
        }
    }
}

impl Update<'_> {
    fn run<T: CudaDType + DeviceRepr + WithDType>(
        &self,
        p: &mut CudaStorage,
        lp: &Layout,
        g: &CudaStorage,
        lg: &Layout,
        (m, v): (&mut CudaSlice<T>, &mut CudaSlice<T>),
        bad: &mut CudaSlice<u32>,
    ) -> candle_core::Result<()> {
        let Some((p0, p1)) = lp.contiguous_offsets() else {
            candle_core::bail!("adam: the parameter must be contiguous")
        };
        let n = p1 - p0;
        let grad = view::<T>(g, lg, "adam: the gradient")?;
        if grad.len() != n || m.len() != n || v.len() != n || self.slot >= bad.len() {
            candle_core::bail!("adam: parameter, gradient and state sizes differ")
        }
        let dev = p.device.clone();
        let func = dev.get_or_load_custom_func(&kernel_name("adam", T::DTYPE)?, MODULE, PTX)?;
        let mut param = p.as_cuda_slice_mut::<T>()?.slice_mut(p0..p1);
        let mut flag = bad.slice_mut(self.slot..self.slot + 1);
        let n_i64 = n as i64;
        let [b1, b2, step_size, bc2_sqrt, eps] = self.k;
        let mut builder = func.builder();
        builder.arg(&mut param).arg(&grad).arg(m).arg(v).arg(&n_i64);
        builder.arg(&b1).arg(&b2).arg(&step_size).arg(&bc2_sqrt).arg(&eps).arg(&mut flag);
        // SAFETY: the arguments match the kernel's signature and the buffers hold `n` values each.
        unsafe { builder.launch(launch_for(n)?) }.w()?;
        Ok(())
    }
}
