//! Self-contained checkpoints: one safetensors file holding the (EMA) weights under the
//! U-Net's struct-tree keys, and, in the safetensors string metadata, the format tag, the
//! resolved [`PolicyConfig`] and both normalisers as JSON. Written atomically and durably
//! (synced temp file + rename).
//!
//! Loading checks the format tag, parses and validates the config, and compares every stored
//! tensor's key and shape against the network the config describes: a missing, extra or
//! mis-shaped tensor is a typed error, never a panic at inference time.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use resdock_env::serialize_safetensors;
use resdock_env::ChunkSpec;
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};

use crate::config::PolicyConfig;
use crate::error::{DiffusionError, Result};
use crate::normalizer::MinMaxNormalizer;
use crate::unet::ConditionalUnet1d;

/// The format tag stored under the metadata key `format`.
pub const CHECKPOINT_FORMAT: &str = "resdock-diffusion-policy/1";

/// A trained policy: config, normalisers and weights. Immutable.
#[derive(Debug, Clone)]
pub struct Checkpoint {
    config: PolicyConfig,
    obs_norm: MinMaxNormalizer,
    action_norm: MinMaxNormalizer,
    weights: BTreeMap<String, Tensor>,
    epochs: usize,
    steps: usize,
}

/// Writes `bytes` to `path` atomically and durably ([`resdock_env::write_atomic`]: a synced
/// sibling temp file, a rename, a synced directory), creating the directory if needed. A failed
/// write leaves no temp file behind; its error names `path`.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let io = |source| DiffusionError::Io {
        path: path.display().to_string(),
        source,
    };
    if let Some(dir) = path.parent() {
        if !dir.as_os_str().is_empty() {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
    }
    resdock_env::write_atomic(path, bytes).map_err(|e| io(e.source))
}

/// The expected key → shape map of the network `cfg` describes.
///
/// Nothing the size of the network is allocated: the shapes are recorded, not built (a
/// corrupted width in a stored config must not allocate gigabytes before it is refused).
fn expected_shapes(cfg: &PolicyConfig) -> Result<BTreeMap<String, Vec<usize>>> {
    let (vb, store) = crate::init::shape_var_builder(&Device::Cpu);
    ConditionalUnet1d::new(&cfg.unet, vb)?;
    let map = store.lock().map_err(|_| DiffusionError::InvalidConfig {
        key: "var store",
        reason: "poisoned".into(),
    })?;
    Ok(map.clone())
}

impl Checkpoint {
    /// Assembles a checkpoint, checking that the weights and normalisers fit the config.
    pub fn new(
        config: PolicyConfig,
        obs_norm: MinMaxNormalizer,
        action_norm: MinMaxNormalizer,
        weights: BTreeMap<String, Tensor>,
        epochs: usize,
        steps: usize,
    ) -> Result<Self> {
        let ck = Self {
            config,
            obs_norm,
            action_norm,
            weights,
            epochs,
            steps,
        };
        ck.validate("<memory>")?;
        Ok(ck)
    }

    fn validate(&self, path: &str) -> Result<()> {
        self.config.validate()?;
        if self.obs_norm.dim() != self.config.obs_dim
            || self.action_norm.dim() != self.config.action_dim
        {
            return Err(DiffusionError::Checkpoint {
                path: path.into(),
                reason: format!(
                    "normaliser dims ({}, {}) do not match (obs_dim, action_dim) = ({}, {})",
                    self.obs_norm.dim(),
                    self.action_norm.dim(),
                    self.config.obs_dim,
                    self.config.action_dim
                ),
            });
        }
        let expected = expected_shapes(&self.config)?;
        for (k, shape) in &expected {
            match self.weights.get(k) {
                None => {
                    return Err(DiffusionError::Checkpoint {
                        path: path.into(),
                        reason: format!("missing tensor `{k}`"),
                    })
                }
                Some(t) if t.dims() != shape.as_slice() => {
                    return Err(DiffusionError::CheckpointShape {
                        path: path.into(),
                        name: k.clone(),
                        expected: shape.clone(),
                        found: t.dims().to_vec(),
                    })
                }
                Some(_) => {}
            }
        }
        if let Some(k) = self.weights.keys().find(|k| !expected.contains_key(*k)) {
            return Err(DiffusionError::Checkpoint {
                path: path.into(),
                reason: format!("unexpected tensor `{k}` for this config"),
            });
        }
        Ok(())
    }

    /// The resolved policy configuration.
    pub fn config(&self) -> &PolicyConfig {
        &self.config
    }

    /// The observation normaliser.
    pub fn obs_normalizer(&self) -> &MinMaxNormalizer {
        &self.obs_norm
    }

    /// The action normaliser.
    pub fn action_normalizer(&self) -> &MinMaxNormalizer {
        &self.action_norm
    }

    /// Epochs trained when this checkpoint was written.
    pub fn epochs(&self) -> usize {
        self.epochs
    }

    /// Optimisation steps taken when this checkpoint was written.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// The weights by key.
    pub fn weights(&self) -> &BTreeMap<String, Tensor> {
        &self.weights
    }

    /// Errors unless the checkpoint's shape contract equals `spec`.
    pub fn check_spec(&self, spec: &ChunkSpec) -> Result<()> {
        let have = self.config.chunk_spec();
        if &have != spec {
            return Err(DiffusionError::ShapeMismatch {
                what: "checkpoint chunk spec (T_o, T_a, D_o, D_a)",
                expected: vec![
                    spec.obs_horizon,
                    spec.action_horizon,
                    spec.obs_dim,
                    spec.action_dim,
                ],
                got: vec![
                    have.obs_horizon,
                    have.action_horizon,
                    have.obs_dim,
                    have.action_dim,
                ],
            });
        }
        Ok(())
    }

    /// Builds the (frozen) network from the weights, on `device`.
    pub fn build_model(&self, device: &Device) -> Result<ConditionalUnet1d> {
        let map: HashMap<String, Tensor> = self
            .weights
            .iter()
            .map(|(k, t)| Ok((k.clone(), t.to_device(device)?.detach())))
            .collect::<Result<_>>()?;
        ConditionalUnet1d::new(
            &self.config.unet,
            VarBuilder::from_tensors(map, DType::F32, device),
        )
    }

    /// Serialises to safetensors bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let json = |v: &dyn erased::Ser| v.to_json();
        let mut meta = BTreeMap::new();
        meta.insert("format".to_string(), CHECKPOINT_FORMAT.to_string());
        meta.insert("config".to_string(), json(&self.config)?);
        meta.insert("obs_normalizer".to_string(), json(&self.obs_norm)?);
        meta.insert("action_normalizer".to_string(), json(&self.action_norm)?);
        meta.insert("epochs".to_string(), self.epochs.to_string());
        meta.insert("steps".to_string(), self.steps.to_string());
        let mut bufs: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::with_capacity(self.weights.len());
        for (k, t) in &self.weights {
            let v = t.flatten_all()?.to_dtype(DType::F32)?.to_vec1::<f32>()?;
            let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
            bufs.push((k.clone(), t.dims().to_vec(), bytes));
        }
        let views = bufs
            .iter()
            .map(|(k, s, b)| {
                Ok((
                    k.as_str(),
                    TensorView::new(Dtype::F32, s.clone(), b).map_err(|e| self.ser_err(e))?,
                ))
            })
            .collect::<Result<Vec<_>>>()?;
        serialize_safetensors(views, &meta).map_err(|e| self.ser_err(e))
    }

    fn ser_err(&self, e: impl std::fmt::Display) -> DiffusionError {
        DiffusionError::Checkpoint {
            path: "<memory>".into(),
            reason: format!("serialisation failed: {e}"),
        }
    }

    /// Writes the checkpoint to `path` atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        write_atomic(path, &self.to_bytes()?)
    }

    /// Parses safetensors bytes (`origin` names the source in errors).
    pub fn from_bytes(bytes: &[u8], origin: &str) -> Result<Self> {
        let err = |reason: String| DiffusionError::Checkpoint {
            path: origin.into(),
            reason,
        };
        let st = SafeTensors::deserialize(bytes)
            .map_err(|e| err(format!("not a safetensors file: {e}")))?;
        let (_, header) =
            SafeTensors::read_metadata(bytes).map_err(|e| err(format!("bad header: {e}")))?;
        let meta = header
            .metadata()
            .clone()
            .ok_or_else(|| err("no metadata (not a resdock checkpoint)".into()))?;
        let get = |k: &str| {
            meta.get(k)
                .ok_or_else(|| err(format!("metadata key `{k}` missing")))
        };
        let format = meta.get("format").ok_or_else(|| {
            err(format!(
                "not a diffusion-policy checkpoint: no `format` metadata entry (expected `{CHECKPOINT_FORMAT}`)"
            ))
        })?;
        if format != CHECKPOINT_FORMAT {
            return Err(err(format!(
                "format `{format}`, expected `{CHECKPOINT_FORMAT}`"
            )));
        }
        let config: PolicyConfig =
            serde_json::from_str(get("config")?).map_err(|e| err(format!("config: {e}")))?;
        let obs_norm: MinMaxNormalizer = serde_json::from_str(get("obs_normalizer")?)
            .map_err(|e| err(format!("obs_normalizer: {e}")))?;
        let action_norm: MinMaxNormalizer = serde_json::from_str(get("action_normalizer")?)
            .map_err(|e| err(format!("action_normalizer: {e}")))?;
        // The stored statistics are checked (finite, min ≤ max), and a bad one is named with
        // the file.
        let check_norm = |n: MinMaxNormalizer, key: &str| {
            MinMaxNormalizer::from_min_max(n.min().to_vec(), n.max().to_vec()).map_err(|e| {
                err(match e {
                    DiffusionError::InvalidConfig { reason, .. } => format!("{key}: {reason}"),
                    e => format!("{key}: {e}"),
                })
            })
        };
        let obs_norm = check_norm(obs_norm, "obs_normalizer")?;
        let action_norm = check_norm(action_norm, "action_normalizer")?;
        let epochs = get("epochs")?
            .parse()
            .map_err(|e| err(format!("epochs: {e}")))?;
        let steps = get("steps")?
            .parse()
            .map_err(|e| err(format!("steps: {e}")))?;
        let mut weights = BTreeMap::new();
        for (name, view) in st.tensors() {
            if view.dtype() != Dtype::F32 {
                return Err(err(format!(
                    "tensor `{name}` has dtype {:?}, expected F32",
                    view.dtype()
                )));
            }
            let data: Vec<f32> = view
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            if let Some(i) = data.iter().position(|v| !v.is_finite()) {
                return Err(err(format!(
                    "tensor `{name}` element {i} is not finite ({})",
                    data[i]
                )));
            }
            weights.insert(name, Tensor::from_vec(data, view.shape(), &Device::Cpu)?);
        }
        let ck = Self {
            config,
            obs_norm,
            action_norm,
            weights,
            epochs,
            steps,
        };
        ck.validate(origin)?;
        Ok(ck)
    }

    /// Reads and validates a checkpoint file.
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|source| DiffusionError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_bytes(&bytes, &path.display().to_string())
    }
}

mod erased {
    /// JSON serialisation behind a trait object (keeps `to_bytes` short).
    pub(super) trait Ser {
        fn to_json(&self) -> crate::Result<String>;
    }
    impl<T: serde::Serialize> Ser for T {
        fn to_json(&self) -> crate::Result<String> {
            serde_json::to_string(self).map_err(|e| crate::DiffusionError::Checkpoint {
                path: "<memory>".into(),
                reason: format!("json: {e}"),
            })
        }
    }
}
