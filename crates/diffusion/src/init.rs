//! Seeded parameter initialisation: a candle `VarBuilder` backend whose fresh variables are
//! drawn from `ChaCha8Rng`, seeded per tensor from `(seed, key)`, so the same seed gives the
//! same network regardless of the order in which layers are built.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use candle_core::{DType, Device, Shape, Tensor, Var};
use candle_nn::{Init, VarBuilder};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// The trainable variables of a model, by checkpoint key (sorted).
pub(crate) type VarStore = Arc<Mutex<BTreeMap<String, Var>>>;

struct SeededInit {
    seed: u64,
    vars: VarStore,
}

/// FNV-1a of the key, mixed with the seed.
fn key_seed(seed: u64, key: &str) -> u64 {
    let mut h = resdock_env::Fnv1a::with_state(
        resdock_env::FNV1A_OFFSET ^ seed.wrapping_mul(0x9e37_79b9_7f4a_7c15),
    );
    h.write(key.as_bytes());
    h.finish()
}

impl candle_nn::var_builder::SimpleBackend for SeededInit {
    fn get(
        &self,
        s: Shape,
        name: &str,
        h: Init,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        let mut vars = self
            .vars
            .lock()
            .map_err(|_| candle_core::Error::Msg("poisoned var store".into()))?;
        if let Some(v) = vars.get(name) {
            if v.shape() != &s {
                candle_core::bail!(
                    "variable {name} requested with shape {s:?}, exists as {:?}",
                    v.shape()
                );
            }
            return Ok(v.as_tensor().clone());
        }
        let n = s.elem_count();
        let mut rng = ChaCha8Rng::seed_from_u64(key_seed(self.seed, name));
        let data: Vec<f32> = match h {
            Init::Const(c) => vec![c as f32; n],
            Init::Uniform { lo, up } => (0..n).map(|_| rng.random_range(lo..up) as f32).collect(),
            Init::Randn { mean, stdev } => {
                let d =
                    Normal::new(mean, stdev).map_err(|e| candle_core::Error::Msg(e.to_string()))?;
                (0..n).map(|_| d.sample(&mut rng) as f32).collect()
            }
            Init::Kaiming { .. } => {
                candle_core::bail!("{name}: Kaiming init is not used by this crate")
            }
        };
        let v = Var::from_tensor(&Tensor::from_vec(data, s, dev)?.to_dtype(dtype)?)?;
        let t = v.as_tensor().clone();
        vars.insert(name.to_string(), v);
        Ok(t)
    }

    fn get_unchecked(
        &self,
        name: &str,
        _dtype: DType,
        _dev: &Device,
    ) -> candle_core::Result<Tensor> {
        let vars = self
            .vars
            .lock()
            .map_err(|_| candle_core::Error::Msg("poisoned var store".into()))?;
        vars.get(name)
            .map(|v| v.as_tensor().clone())
            .ok_or_else(|| candle_core::Error::CannotFindTensor {
                path: name.to_string(),
            })
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.vars
            .lock()
            .map(|v| v.contains_key(name))
            .unwrap_or(false)
    }
}

/// The parameter shapes a network asks for, by checkpoint key (sorted).
pub(crate) type ShapeStore = Arc<Mutex<BTreeMap<String, Vec<usize>>>>;

/// Records the shape of every parameter a network asks for and hands back a broadcast zero
/// (a stride-0 view of one element), so that a network's key → shape map costs no memory
/// proportional to its size: a checkpoint's stored config is compared with its tensors before
/// anything that large is allocated.
struct ShapeRecorder {
    shapes: ShapeStore,
}

impl candle_nn::var_builder::SimpleBackend for ShapeRecorder {
    fn get(
        &self,
        s: Shape,
        name: &str,
        _: Init,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        self.shapes
            .lock()
            .map_err(|_| candle_core::Error::Msg("poisoned shape store".into()))?
            .insert(name.to_string(), s.dims().to_vec());
        Tensor::zeros((), dtype, dev)?.broadcast_as(s)
    }

    fn get_unchecked(
        &self,
        name: &str,
        _dtype: DType,
        _dev: &Device,
    ) -> candle_core::Result<Tensor> {
        Err(candle_core::Error::CannotFindTensor {
            path: name.to_string(),
        })
    }

    fn contains_tensor(&self, _name: &str) -> bool {
        false
    }
}

/// A `VarBuilder` whose variables are shape-only stand-ins (see [`ShapeRecorder`]), and the
/// store of the shapes asked for.
pub(crate) fn shape_var_builder(dev: &Device) -> (VarBuilder<'static>, ShapeStore) {
    let shapes: ShapeStore = Arc::new(Mutex::new(BTreeMap::new()));
    let vb = VarBuilder::from_backend(
        Box::new(ShapeRecorder {
            shapes: shapes.clone(),
        }),
        DType::F32,
        dev.clone(),
    );
    (vb, shapes)
}

/// A `VarBuilder` that creates seeded trainable variables, and the store that collects them.
pub(crate) fn seeded_var_builder(seed: u64, dev: &Device) -> (VarBuilder<'static>, VarStore) {
    let vars: VarStore = Arc::new(Mutex::new(BTreeMap::new()));
    let vb = VarBuilder::from_backend(
        Box::new(SeededInit {
            seed,
            vars: vars.clone(),
        }),
        DType::F32,
        dev.clone(),
    );
    (vb, vars)
}
