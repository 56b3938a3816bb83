//! Adam with `torch.optim.Adam` semantics (no weight decay), its state in plain buffers updated in place,
//! and an exact save/load of that state.
//!
//! On the CPU, and on a CUDA device in a `cuda` build, each parameter is updated by one fused in-place op over
//! (parameter, gradient, m, v), the moments in buffers on the parameter's device; elsewhere (or in other
//! dtypes) the moments are tensors and the update is composed of stock ops.

use crate::backend::{all_finite, Kernel};
use crate::util::fs;
use crate::{Error, Result};
use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, DType, Device, InplaceOp2, Layout, Tensor, Var};
use rayon::prelude::*;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::Mutex;

#[cfg(feature = "cuda")]
mod cuda;

/// The format tag written into a saved state.
const FORMAT: &str = "dprost-adam-1";

/// Hyper-parameters of Adam.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f64,
    /// Decay of the first moment.
    pub beta1: f64,
    /// Decay of the second moment.
    pub beta2: f64,
    /// Added to the denominator.
    pub eps: f64,
}

impl AdamConfig {
    /// The constants of the update at 1-based step `t` of a parameter: (β1, β2, lr / (1 − β1^t),
    /// sqrt(1 − β2^t), eps).
    pub fn constants(&self, t: u64) -> [f64; 5] {
        let t = t.min(i32::MAX as u64) as i32;
        let (bc1, bc2) = (1.0 - self.beta1.powi(t), 1.0 - self.beta2.powi(t));
        [self.beta1, self.beta2, self.lr / bc1, bc2.sqrt(), self.eps]
    }
}

impl Default for AdamConfig {
    /// PyTorch's defaults: lr 1e-3, betas (0.9, 0.999), eps 1e-8.
    fn default() -> Self {
        Self { lr: 1e-3, beta1: 0.9, beta2: 0.999, eps: 1e-8 }
    }
}

/// A moment buffer.
enum Moment {
    F32(Vec<f32>),
    F64(Vec<f64>),
    /// On a CUDA device (f32 or f64).
    #[cfg(feature = "cuda")]
    Cuda(cuda::Buffer),
    /// Elsewhere, or in another dtype: a tensor on the parameter's device.
    Tensor(Tensor),
}

impl Moment {
    fn zeros(var: &Var) -> Result<Self> {
        let n = var.elem_count();
        Ok(match (Kernel::select_with_cuda(&[var.as_tensor()]), var.dtype()) {
            #[cfg(feature = "cuda")]
            (Kernel::Fused, _) if crate::backend::on_cuda(var.as_tensor()) => {
                Moment::Cuda(cuda::Buffer::zeros(var)?)
            }
            (Kernel::Fused, DType::F32) => Moment::F32(vec![0.0; n]),
            (Kernel::Fused, DType::F64) => Moment::F64(vec![0.0; n]),
            _ => Moment::Tensor(var.as_tensor().zeros_like()?),
        })
    }

    /// The values of the CPU tensor `t` as the moment of `var`, in the buffer [`Moment::zeros`] gives it.
    fn for_var(t: &Tensor, var: &Var) -> Result<Self> {
        Ok(match (Kernel::select_with_cuda(&[var.as_tensor()]), t.dtype()) {
            #[cfg(feature = "cuda")]
            (Kernel::Fused, _) if crate::backend::on_cuda(var.as_tensor()) => {
                Moment::Cuda(cuda::Buffer::from_host(t, var.device())?)
            }
            (Kernel::Fused, DType::F32) => Moment::F32(t.flatten_all()?.to_vec1()?),
            (Kernel::Fused, DType::F64) => Moment::F64(t.flatten_all()?.to_vec1()?),
            _ => Moment::Tensor(t.to_device(var.device())?),
        })
    }

    /// The buffer, the moment of `var`, as a CPU tensor of its shape.
    fn to_tensor(&self, var: &Var) -> Result<Tensor> {
        let dims = var.dims();
        Ok(match self {
            Moment::F32(v) => Tensor::from_slice(v, dims, &Device::Cpu)?,
            Moment::F64(v) => Tensor::from_slice(v, dims, &Device::Cpu)?,
            #[cfg(feature = "cuda")]
            Moment::Cuda(b) => b.to_host(dims, var.device())?,
            Moment::Tensor(t) => t.to_device(&Device::Cpu)?,
        })
    }
}

/// One optimised parameter and its state.
struct Slot {
    name: String,
    var: Var,
    /// Updates applied to this parameter (PyTorch keeps the step per parameter).
    step: u64,
    m: Moment,
    v: Moment,
}

/// Adam over named variables (`torch.optim.Adam`, `weight_decay=0`, `amsgrad=False`).
pub struct Adam {
    slots: Vec<Slot>,
    cfg: AdamConfig,
}

/// The fused CPU update of one f32/f64 parameter in place; the moments are borrowed through a mutex because
/// candle's in-place ops take `&self`. It notes on the way whether the gradient or the updated parameter
/// holds a NaN or an infinity.
struct Update<'a, T> {
    m: Mutex<&'a mut [T]>,
    v: Mutex<&'a mut [T]>,
    /// (beta1, beta2, lr / (1 − beta1^t), sqrt(1 − beta2^t), eps)
    k: [f64; 5],
    /// Bit [`BAD_GRADIENT`] and bit [`BAD_PARAMETER`], set by the update.
    bad: AtomicU8,
}

/// A gradient value was NaN or infinite.
const BAD_GRADIENT: u8 = 1;
/// An updated parameter value was NaN or infinite.
const BAD_PARAMETER: u8 = 2;

/// The error of the bits [`BAD_GRADIENT`] and [`BAD_PARAMETER`] of parameter `name`, if one is set.
fn check(bad: u8, name: &str) -> Result<()> {
    if bad & BAD_GRADIENT != 0 {
        return Err(Error::non_finite(format!("the gradient of {name}"), "holds NaN or infinite values"));
    }
    if bad & BAD_PARAMETER != 0 {
        return Err(Error::non_finite(
            format!("the parameter {name}"),
            "holds NaN or infinite values after the update",
        ));
    }
    Ok(())
}

impl<'a, T> Update<'a, T> {
    fn new(m: &'a mut [T], v: &'a mut [T], k: [f64; 5]) -> Self {
        Update { m: Mutex::new(m), v: Mutex::new(v), k, bad: AtomicU8::new(0) }
    }
}

macro_rules! update_impl {
    ($t:ty, $variant:ident) => {
        impl InplaceOp2 for Update<'_, $t> {
            fn name(&self) -> &'static str {
                "adam-update"
            }

            fn cpu_fwd(
                &self,
                s1: &mut CpuStorage,
                l1: &Layout,
                s2: &CpuStorage,
                l2: &Layout,
            ) -> candle_core::Result<()> {
                let (CpuStorage::$variant(p), CpuStorage::$variant(g)) = (s1, s2) else {
                    candle_core::bail!("adam: parameter and gradient must both be {}", stringify!($t))
                };
                let (Some((p0, p1)), Some((g0, g1))) = (l1.contiguous_offsets(), l2.contiguous_offsets())
                else {
                    candle_core::bail!("adam: parameter and gradient must be contiguous")
                };
                let (p, g) = (&mut p[p0..p1], &g[g0..g1]);
                let mut m = self.m.lock().map_err(|_| candle_core::Error::Msg("adam: poisoned".into()))?;
                let mut v = self.v.lock().map_err(|_| candle_core::Error::Msg("adam: poisoned".into()))?;
                if p.len() != g.len() || p.len() != m.len() || p.len() != v.len() {
                    candle_core::bail!("adam: parameter, gradient and state sizes differ")
                }
                let [b1, b2, step_size, bc2_sqrt, eps] = self.k.map(|x| x as $t);
                const CHUNK: usize = 1 << 14;
                p.par_chunks_mut(CHUNK)
                    .zip(g.par_chunks(CHUNK))
                    .zip(m.par_chunks_mut(CHUNK).zip(v.par_chunks_mut(CHUNK)))
                    .for_each(|((p, g), (m, v))| {
                        // x·0 is 0 for a finite x and NaN otherwise: the sums say whether any value was not.
                        let (mut probe_g, mut probe_p): ($t, $t) = (0.0, 0.0);
                        for i in 0..p.len() {
                            let gi = g[i];
                            // torch: exp_avg.lerp_(grad, 1 − β1); exp_avg_sq.mul_(β2).addcmul_(grad, grad, 1 − β2)
                            m[i] += (gi - m[i]) * (1.0 - b1);
                            v[i] = v[i] * b2 + (1.0 - b2) * gi * gi;
                            // denom = sqrt(v) / sqrt(1 − β2^t) + eps; param.addcdiv_(exp_avg, denom, −step_size)
                            p[i] -= step_size * (m[i] / (v[i].sqrt() / bc2_sqrt + eps));
                            probe_g += gi * 0.0;
                            probe_p += p[i] * 0.0;
                        }
                        let bad = if probe_g.is_finite() { 0 } else { BAD_GRADIENT }
                            | if probe_p.is_finite() { 0 } else { BAD_PARAMETER };
                        self.bad.fetch_or(bad, Ordering::Relaxed);
                    });
                Ok(())
            }
        }
    };
}
update_impl!(f32, F32);
update_impl!(f64, F64);

impl Adam {
    /// An optimiser over `vars` (names must be unique: they key the saved state), all moments zero.
    pub fn new(vars: Vec<(String, Var)>, cfg: AdamConfig) -> Result<Self> {
        let mut seen = std::collections::HashSet::new();
        let mut slots = Vec::with_capacity(vars.len());
        for (name, var) in vars {
            if !seen.insert(name.clone()) {
                return Err(Error::argument("adam", format!("parameter name {name:?} given twice")));
            }
            let (m, v) = (Moment::zeros(&var)?, Moment::zeros(&var)?);
            slots.push(Slot { name, var, step: 0, m, v });
        }
        Ok(Self { slots, cfg })
    }

    /// The learning rate.
    pub fn lr(&self) -> f64 {
        self.cfg.lr
    }

    /// Sets the learning rate (for a schedule).
    pub fn set_lr(&mut self, lr: f64) {
        self.cfg.lr = lr;
    }

    /// The hyper-parameters.
    pub fn config(&self) -> AdamConfig {
        self.cfg
    }

    /// One update of every parameter that has a gradient in `grads` (others are left alone, as in PyTorch).
    /// A gradient or an updated parameter that holds NaN or infinity is an [`Error::NonFinite`] naming the
    /// parameter (on a CUDA device, the first such parameter, once all are updated); the parameters must
    /// then not be saved.
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        let cfg = self.cfg;
        // The parameters updated on a CUDA device, whose bits are read back once after every launch.
        #[cfg(feature = "cuda")]
        let (mut on_device, count) = (cuda::Step::default(), self.slots.len());
        for slot in &mut self.slots {
            let Some(grad) = grads.get(slot.var.as_tensor()) else { continue };
            slot.step += 1;
            let k = cfg.constants(slot.step);
            let param = slot.var.as_tensor();
            let bad = match (&mut slot.m, &mut slot.v) {
                (Moment::F32(m), Moment::F32(v)) => {
                    let op = Update::new(m.as_mut_slice(), v.as_mut_slice(), k);
                    param.inplace_op2(&grad.contiguous()?, &op)?;
                    op.bad.into_inner()
                }
                (Moment::F64(m), Moment::F64(v)) => {
                    let op = Update::new(m.as_mut_slice(), v.as_mut_slice(), k);
                    param.inplace_op2(&grad.contiguous()?, &op)?;
                    op.bad.into_inner()
                }
                #[cfg(feature = "cuda")]
                (Moment::Cuda(m), Moment::Cuda(v)) => {
                    on_device.update(param, &grad.contiguous()?, (m, v), k, &slot.name, count)?;
                    0
                }
                (Moment::Tensor(m), Moment::Tensor(v)) => {
                    let g = grad.detach();
                    *m = ((&*m * cfg.beta1)? + (&g * (1.0 - cfg.beta1))?)?;
                    *v = ((&*v * cfg.beta2)? + (g.sqr()? * (1.0 - cfg.beta2))?)?;
                    let denom = ((v.sqrt()? / k[3])? + cfg.eps)?;
                    let next = (param.detach() - ((&*m / &denom)? * k[2])?)?;
                    slot.var.set(&next)?;
                    let flag = |t: &Tensor, bit: u8| all_finite(t).map(|ok| if ok { 0 } else { bit });
                    flag(&g, BAD_GRADIENT)? | flag(&next, BAD_PARAMETER)?
                }
                _ => {
                    return Err(Error::argument("adam", format!("{}: inconsistent state buffers", slot.name)))
                }
            };
            check(bad, &slot.name)?;
        }
        #[cfg(feature = "cuda")]
        for (name, bits) in on_device.bits()? {
            check(bits, name)?;
        }
        Ok(())
    }

    /// Writes the state (moments, per-parameter steps, hyper-parameters) to `path` as safetensors, atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut tensors: Vec<(String, Tensor)> = Vec::with_capacity(2 * self.slots.len());
        let mut steps = BTreeMap::new();
        for s in &self.slots {
            tensors.push((format!("m.{}", s.name), s.m.to_tensor(&s.var)?));
            tensors.push((format!("v.{}", s.name), s.v.to_tensor(&s.var)?));
            steps.insert(s.name.clone(), s.step);
        }
        let bytes: Vec<(String, Vec<u8>, Dtype, Vec<usize>)> = tensors
            .iter()
            .map(|(name, t)| -> Result<_> {
                let (raw, dtype) = match t.dtype() {
                    DType::F32 => (bytes_of(&t.flatten_all()?.to_vec1::<f32>()?), Dtype::F32),
                    DType::F64 => (bytes_of(&t.flatten_all()?.to_vec1::<f64>()?), Dtype::F64),
                    dt => {
                        return Err(Error::argument("adam save", format!("{name}: unsupported dtype {dt:?}")))
                    }
                };
                Ok((name.clone(), raw, dtype, t.dims().to_vec()))
            })
            .collect::<Result<_>>()?;
        let views = bytes
            .iter()
            .map(|(n, raw, dt, dims)| {
                TensorView::new(*dt, dims.clone(), raw).map(|v| (n.clone(), v)).map_err(|e| st_err(path, e))
            })
            .collect::<Result<Vec<_>>>()?;
        let meta = HashMap::from([
            ("format".to_string(), FORMAT.to_string()),
            ("lr".to_string(), self.cfg.lr.to_string()),
            ("beta1".to_string(), self.cfg.beta1.to_string()),
            ("beta2".to_string(), self.cfg.beta2.to_string()),
            ("eps".to_string(), self.cfg.eps.to_string()),
            ("steps".to_string(), serde_json::to_string(&steps).map_err(|e| st_err(path, e))?),
        ]);
        let data = safetensors::serialize(views, Some(meta)).map_err(|e| st_err(path, e))?;
        fs::write_safetensors_atomic(path, &data)
    }

    /// Restores a state written by [`Adam::save`] for the same parameters (names, shapes, dtypes); the
    /// hyper-parameters, including the learning rate, are restored too.
    pub fn load(&mut self, path: &Path) -> Result<()> {
        let data = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        let st = SafeTensors::deserialize(&data).map_err(|e| st_err(path, e))?;
        let (_, meta) = SafeTensors::read_metadata(&data).map_err(|e| st_err(path, e))?;
        let meta = meta.metadata().clone().unwrap_or_default();
        let field = |key: &str| -> Result<&String> {
            meta.get(key).ok_or_else(|| {
                Error::malformed(
                    path.to_path_buf(),
                    None,
                    format!("metadata field {key:?} missing (not an Adam state written by dprost)"),
                )
            })
        };
        if field("format")? != FORMAT {
            return Err(Error::malformed(
                path.to_path_buf(),
                None,
                format!("format {:?}; expected {FORMAT:?}", field("format")?),
            ));
        }
        let num = |key: &str| -> Result<f64> {
            field(key)?.parse().map_err(|_| {
                Error::malformed(path.to_path_buf(), None, format!("metadata field {key:?} is not a number"))
            })
        };
        let cfg = AdamConfig { lr: num("lr")?, beta1: num("beta1")?, beta2: num("beta2")?, eps: num("eps")? };
        let steps: HashMap<String, u64> = serde_json::from_str(field("steps")?)
            .map_err(|e| Error::malformed(path.to_path_buf(), None, format!("metadata \"steps\": {e}")))?;
        if st.len() != 2 * self.slots.len() || steps.len() != self.slots.len() {
            return Err(Error::checkpoint(
                path,
                format!("state for {} parameters; the optimiser has {}", steps.len(), self.slots.len()),
            ));
        }
        let mut restored = Vec::with_capacity(self.slots.len());
        for s in &self.slots {
            let step = *steps
                .get(&s.name)
                .ok_or_else(|| Error::checkpoint(path, format!("no state for parameter {:?}", s.name)))?;
            let m = read_moment(&st, &format!("m.{}", s.name), &s.var, path)?;
            let v = read_moment(&st, &format!("v.{}", s.name), &s.var, path)?;
            restored.push((step, m, v));
        }
        for (s, (step, m, v)) in self.slots.iter_mut().zip(restored) {
            (s.step, s.m, s.v) = (step, m, v);
        }
        self.cfg = cfg;
        Ok(())
    }
}

fn st_err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::malformed(path.to_path_buf(), None, e.to_string())
}

fn bytes_of<T: ToLeBytes>(v: &[T]) -> Vec<u8> {
    let mut out = Vec::with_capacity(std::mem::size_of_val(v));
    for x in v {
        x.extend_le(&mut out);
    }
    out
}

/// Little-endian serialisation of a float.
trait ToLeBytes {
    fn extend_le(&self, out: &mut Vec<u8>);
}
impl ToLeBytes for f32 {
    fn extend_le(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
}
impl ToLeBytes for f64 {
    fn extend_le(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
}

/// Reads the moment `name` for `var`, checking its shape and dtype.
fn read_moment(st: &SafeTensors, name: &str, var: &Var, path: &Path) -> Result<Moment> {
    let view = st.tensor(name).map_err(|_| Error::checkpoint(path, format!("tensor {name:?} missing")))?;
    if view.shape() != var.dims() {
        return Err(Error::checkpoint(
            path,
            format!("tensor {name:?} has shape {:?}; the parameter has {:?}", view.shape(), var.dims()),
        ));
    }
    let raw = view.data();
    let values = match (view.dtype(), var.dtype()) {
        (Dtype::F32, DType::F32) => {
            let v: Vec<f32> =
                raw.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
            Tensor::from_vec(v, var.dims(), &Device::Cpu)?
        }
        (Dtype::F64, DType::F64) => {
            let v: Vec<f64> = raw
                .chunks_exact(8)
                .map(|b| f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]))
                .collect();
            Tensor::from_vec(v, var.dims(), &Device::Cpu)?
        }
        (dt, want) => {
            return Err(Error::checkpoint(
                path,
                format!("tensor {name:?} is {dt:?}; the parameter is {want:?}"),
            ))
        }
    };
    Moment::for_var(&values, var)
}
