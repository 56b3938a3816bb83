//! The authors' side of the official-compatibility tests: the seeded weights that
//! `scripts/official_env.py` gives their model, and the fixtures `scripts/official_reference.py` writes.

use candle_core::{DType, Device, Tensor};
use candle_nn::VarMap;
use dprost::run::official::official_name;
use dprost::util::hash::fnv1a64;
use std::collections::HashMap;
use std::path::PathBuf;

/// The fixtures of the authors' code.
pub fn dir() -> PathBuf {
    super::fixture("official")
}

/// The seeded values of `name` (scripts/official_env.py `seeded`): offset + scale·(2u − 1), u from splitmix64.
pub fn seeded(name: &str, n: usize, offset: f64, scale: f64, seed: u64) -> Vec<f32> {
    const GOLDEN: u64 = 0x9E37_79B9_7F4A_7C15;
    let base = fnv1a64(name.as_bytes()) ^ seed;
    (0..n as u64)
        .map(|i| {
            let mut z = base.wrapping_add(i.wrapping_mul(GOLDEN));
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            let u = (z >> 40) as f64 / (1u64 << 24) as f64;
            (offset + scale * (2.0 * u - 1.0)) as f32
        })
        .collect()
}

/// The seed and per-tensor (offset, scale) the authors' model was filled with (`weights.json`).
pub struct Weights {
    /// The generator's seed.
    pub seed: u64,
    /// (offset, scale) per tensor, by the authors' name.
    pub rules: HashMap<String, (f64, f64)>,
}

impl Weights {
    /// Reads `weights.json`.
    pub fn load() -> Weights {
        let text = std::fs::read_to_string(dir().join("weights.json")).expect("weights.json");
        let v: serde_json::Value = serde_json::from_str(&text).expect("json");
        let rules = v["rules"]
            .as_object()
            .expect("rules")
            .iter()
            .map(|(k, r)| (k.clone(), (r[0].as_f64().expect("offset"), r[1].as_f64().expect("scale"))))
            .collect();
        Weights { seed: v["seed"].as_u64().expect("seed"), rules }
    }

    /// The authors' tensor `name` (their name) of `shape`, as their model holds it.
    pub fn tensor(&self, name: &str, shape: &[usize]) -> Tensor {
        let (offset, scale) = self.rules[name];
        let n = shape.iter().product();
        let mut v = seeded(name, n, offset, scale, self.seed);
        let identity: &[f32] = if name.ends_with("rotat_fc.bias") {
            &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0]
        } else if name.ends_with("trans_fc.bias") {
            &[0.0, 0.0, 1.0]
        } else {
            &[]
        };
        v.iter_mut().zip(identity).for_each(|(x, i)| *x += i);
        Tensor::from_vec(v, shape, &Device::Cpu).expect("tensor")
    }

    /// Sets every variable of a dprost cascade in `varmap` to the authors' tensor of the same parameter.
    pub fn fill(&self, varmap: &VarMap) {
        let vars = varmap.data().lock().expect("lock");
        for (name, var) in vars.iter() {
            let theirs = official_name(name).unwrap_or_else(|| panic!("{name} has no authors' name"));
            let t = self.tensor(&theirs, var.dims()).to_dtype(DType::F32).expect("f32");
            var.set(&t).expect("set");
        }
    }
}

/// The tensors of a fixture file, as f32 unless integer.
pub fn tensors(file: &str) -> HashMap<String, Tensor> {
    candle_core::safetensors::load(dir().join(file), &Device::Cpu).expect("fixture")
}

/// A fixture tensor's values as f64.
pub fn values(t: &Tensor) -> Vec<f64> {
    t.to_dtype(DType::F64).and_then(|t| t.flatten_all()).and_then(|t| t.to_vec1()).expect("values")
}

/// Rebuilds the `.pth` zip whose `data.pkl` the authors' Trainer wrote (`tests/fixtures/official/trainer/
/// NAME.pkl`, from scripts/official_checkpoint.py) at `out`, each tensor's storage filled with the seeded
/// weights of [`Weights`] (zeros for a name it has none for), so the file differs from the original only in
/// the weights' values.
pub fn rebuild_pth(name: &str, out: &std::path::Path) {
    rebuild_pth_poisoned(name, out, &[]);
}

/// [`rebuild_pth`] with the first value of each tensor `poison` names (the authors' name) set to its value.
pub fn rebuild_pth_poisoned(name: &str, out: &std::path::Path, poison: &[(&str, f32)]) {
    rebuild_pth_edited(name, out, poison, &|_| {});
}

/// [`rebuild_pth_poisoned`] with `data.pkl` changed by `edit` first (its config's text, say).
pub fn rebuild_pth_edited(
    name: &str,
    out: &std::path::Path,
    poison: &[(&str, f32)],
    edit: &dyn Fn(&mut Vec<u8>),
) {
    use candle_core::pickle::{Object, Stack};
    use std::io::Write;
    let mut pkl = std::fs::read(dir().join("trainer").join(format!("{name}.pkl"))).expect("pickle");
    edit(&mut pkl);
    let mut stack = Stack::empty();
    stack.read_loop(&mut std::io::Cursor::new(&pkl)).expect("unpickle");
    let top = stack.finalize().expect("object");
    let Object::Dict(items) = top else { panic!("not a dict") };
    let state =
        items.into_iter().find(|(k, _)| *k == Object::Unicode("state_dict".into())).expect("state_dict").1;
    let Object::Dict(entries) = state else { panic!("state_dict is not a dict") };
    let file = std::fs::File::create(out).expect("create");
    let mut zip = zip::ZipWriter::new(file);
    let opts = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    zip.start_file("archive/data.pkl", opts).expect("entry");
    zip.write_all(&pkl).expect("write");
    let weights = Weights::load();
    let mut written = std::collections::BTreeSet::new();
    for (key, value) in entries {
        let Some(info) =
            value.into_tensor_info(key, std::path::Path::new("archive/data")).expect("tensor info")
        else {
            continue;
        };
        if !written.insert(info.path.clone()) {
            continue;
        }
        let name = info.name.trim_start_matches("module.");
        let bytes: Vec<u8> = match info.dtype {
            DType::F32 if weights.rules.contains_key(name) => {
                let t = weights.tensor(name, info.layout.dims());
                let mut v: Vec<f32> = t.flatten_all().and_then(|t| t.to_vec1()).expect("values");
                if let Some((_, bad)) = poison.iter().find(|(p, _)| *p == name) {
                    v[0] = *bad;
                }
                assert_eq!(v.len(), info.storage_size, "{name}: one storage per tensor");
                v.iter().flat_map(|x| x.to_le_bytes()).collect()
            }
            other => vec![0u8; info.storage_size * other.size_in_bytes()],
        };
        zip.start_file(info.path.as_str(), opts).expect("entry");
        zip.write_all(&bytes).expect("write");
    }
    zip.finish().expect("finish");
}
