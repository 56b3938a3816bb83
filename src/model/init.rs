//! Seeded variable initialisation: candle's CPU device ignores `set_seed`, so new variables are drawn here
//! from an RNG derived from (seed, variable name). Every run with the same seed starts from the same
//! weights, whatever order the layers are built in.

use crate::util::hash::fnv1a64;
use crate::util::rng::derived_rng;
use candle_core::{DType, Device, Shape, Tensor, Var};
use candle_nn::init::NormalOrUniform;
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{Init, VarBuilder, VarMap};
use rand::Rng;
use rand_distr::StandardNormal;

/// A `VarMap` backend that creates missing variables with seeded draws of their `Init`.
struct SeededVarMap {
    varmap: VarMap,
    seed: u64,
}

/// Values of `init` for `shape`, drawn from the RNG of (seed, name); Kaiming as candle (and PyTorch) defines it.
pub fn seeded_values(init: Init, shape: &Shape, seed: u64, name: &str) -> Vec<f64> {
    let n = shape.elem_count();
    let mut rng = derived_rng(seed, &[fnv1a64(name.as_bytes())]);
    let mut uniform = |lo: f64, up: f64| -> Vec<f64> {
        if lo < up {
            (0..n).map(|_| rng.random_range(lo..up)).collect()
        } else {
            vec![lo; n]
        }
    };
    let normal = |mean: f64, std: f64| -> Vec<f64> {
        let mut rng = derived_rng(seed, &[fnv1a64(name.as_bytes())]);
        (0..n).map(|_| mean + std * rng.sample::<f64, _>(StandardNormal)).collect()
    };
    match init {
        Init::Const(c) => vec![c; n],
        Init::Uniform { lo, up } => uniform(lo, up),
        Init::Randn { mean, stdev } => normal(mean, stdev),
        Init::Kaiming { dist, fan, non_linearity } => {
            let std = non_linearity.gain() / (fan.for_shape(shape).max(1) as f64).sqrt();
            match dist {
                NormalOrUniform::Uniform => uniform(-(3f64.sqrt()) * std, 3f64.sqrt() * std),
                NormalOrUniform::Normal => normal(0.0, std),
            }
        }
    }
}

impl SimpleBackend for SeededVarMap {
    fn get(&self, s: Shape, name: &str, h: Init, dtype: DType, dev: &Device) -> candle_core::Result<Tensor> {
        let mut data = self
            .varmap
            .data()
            .lock()
            .map_err(|_| candle_core::Error::Msg("variable map lock poisoned".into()))?;
        if let Some(var) = data.get(name) {
            if var.shape() != &s {
                candle_core::bail!("shape mismatch on {name}: {s:?} <> {:?}", var.shape())
            }
            return Ok(var.as_tensor().clone());
        }
        let values = seeded_values(h, &s, self.seed, name);
        let var = Var::from_tensor(&Tensor::from_vec(values, s, dev)?.to_dtype(dtype)?)?;
        let tensor = var.as_tensor().clone();
        data.insert(name.to_string(), var);
        Ok(tensor)
    }

    fn get_unchecked(&self, name: &str, _dtype: DType, _dev: &Device) -> candle_core::Result<Tensor> {
        candle_core::bail!("{name}: the seeded variable map needs a shape")
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.varmap.data().lock().map(|d| d.contains_key(name)).unwrap_or(false)
    }
}

/// A builder over `varmap` whose new variables (f32) are initialised from `seed`.
pub fn seeded_var_builder(varmap: &VarMap, seed: u64, device: &Device) -> VarBuilder<'static> {
    VarBuilder::from_backend(
        Box::new(SeededVarMap { varmap: varmap.clone(), seed }),
        DType::F32,
        device.clone(),
    )
}
