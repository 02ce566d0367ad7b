//! Self-contained checkpoints: weights, optimiser moments, normaliser statistics and the
//! resolved config in one safetensors file, written atomically.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::agent::ActorCritic;
use crate::config::PpoConfig;
use crate::error::{PpoError, Result};
use crate::update::Optimisers;
use resdock_env::serialize_safetensors;

/// The format version written into every checkpoint.
pub const CHECKPOINT_VERSION: u32 = 1;

/// Training counters stored in a checkpoint's metadata (`"state"`, JSON).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct State {
    version: u32,
    obs_dim: usize,
    action_dim: usize,
    iteration: usize,
    env_steps: u64,
    actor_optim_steps: u64,
    critic_optim_steps: u64,
}

/// A loaded checkpoint.
///
/// File layout (safetensors): `actor.{i}.weight|bias`, `actor.log_std`, `critic.{i}.weight|bias`
/// (F32, PyTorch `[out, in]` layout), `obs_norm.mean|var|count` (F64),
/// `optim.actor.<param>.m|v`, `optim.critic.<param>.m|v` (F32), with `reward_norm` the return
/// normaliser's `reward_norm.stats` = `[count, mean, var]` (F64), for a base policy that draws
/// random numbers (the DP's sampler noise) its stream's position `base.rng_state` (U8, opaque:
/// [`ChunkPolicy::rng_state`](resdock_env::ChunkPolicy::rng_state)); metadata `"config"` (the
/// resolved [`PpoConfig`] as JSON) and `"state"` (dimensions, iteration, env steps, optimiser
/// step counts).
#[derive(Debug)]
pub struct Checkpoint {
    /// The resolved config of the run.
    pub config: PpoConfig,
    /// The actor-critic with its normaliser statistics.
    pub agent: ActorCritic,
    /// Completed training iterations.
    pub iteration: usize,
    /// Env steps consumed.
    pub env_steps: u64,
    /// The return normaliser's `[count, mean, var]` (runs with `reward_norm`).
    pub reward_norm_stats: Option<[f64; 3]>,
    /// The base policy's random stream when the checkpoint was written (`None` for a base
    /// without one, for scratch, and in checkpoints from before it was stored).
    pub base_rng_state: Option<Vec<u8>>,
    state: State,
    tensors: HashMap<String, Tensor>,
    path: PathBuf,
}

fn ckpt_err(path: &Path, reason: impl Into<String>) -> PpoError {
    PpoError::Checkpoint {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// Writes `bytes` to `path` atomically and durably ([`resdock_env::write_atomic`]: a synced
/// temp file in the same directory, a rename, a synced directory), creating the directory if
/// needed. A failed write leaves no temp file behind.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| PpoError::Io {
            path: path.to_path_buf(),
            source,
        })?;
    }
    resdock_env::write_atomic(path, bytes).map_err(|e| PpoError::Io {
        path: e.path,
        source: e.source,
    })
}

/// What a checkpoint holds besides the agent and the optimisers.
pub(crate) struct SavedState<'a> {
    /// The return normaliser's `[count, mean, var]`.
    pub reward_norm_stats: Option<[f64; 3]>,
    /// The base policy's random stream ([`ChunkPolicy::rng_state`](resdock_env::ChunkPolicy::rng_state)).
    pub base_rng_state: Option<&'a [u8]>,
    /// Completed iterations.
    pub iteration: usize,
    /// Env steps consumed.
    pub env_steps: u64,
}

/// Saves a checkpoint of `agent` (and the optimisers) at `path`.
pub(crate) fn save(
    path: &Path,
    cfg: &PpoConfig,
    agent: &ActorCritic,
    opt: &Optimisers,
    st: &SavedState<'_>,
) -> Result<()> {
    let SavedState {
        reward_norm_stats,
        base_rng_state,
        iteration,
        env_steps,
    } = *st;
    let mut tensors: Vec<(String, Tensor)> = agent
        .named_vars()
        .into_iter()
        .map(|(k, v)| (k, v.as_tensor().clone()))
        .collect();
    tensors.extend(agent.normalizer_tensors()?);
    if let Some(stats) = reward_norm_stats {
        tensors.push((
            "reward_norm.stats".to_string(),
            Tensor::new(&stats[..], &Device::Cpu)?,
        ));
    }
    if let Some(rng) = base_rng_state {
        tensors.push((
            "base.rng_state".to_string(),
            Tensor::from_vec(rng.to_vec(), rng.len(), &Device::Cpu)?,
        ));
    }
    tensors.extend(opt.actor.state_tensors("optim.actor")?);
    tensors.extend(opt.critic.state_tensors("optim.critic")?);
    let state = State {
        version: CHECKPOINT_VERSION,
        obs_dim: agent.obs_dim(),
        action_dim: agent.action_dim(),
        iteration,
        env_steps,
        actor_optim_steps: opt.actor.steps(),
        critic_optim_steps: opt.critic.steps(),
    };
    let err = |e: serde_json::Error| ckpt_err(path, format!("serialising metadata: {e}"));
    let meta = BTreeMap::from([
        (
            "config".to_string(),
            serde_json::to_string(cfg).map_err(err)?,
        ),
        (
            "state".to_string(),
            serde_json::to_string(&state).map_err(err)?,
        ),
    ]);
    let bytes = serialize_safetensors(tensors.iter().map(|(k, t)| (k.as_str(), t)), &meta)
        .map_err(|e| ckpt_err(path, format!("serialising tensors: {e}")))?;
    write_atomic(path, &bytes)
}

impl Checkpoint {
    /// Loads and validates a checkpoint: every parameter present with its shape, finite
    /// weights, a known format version.
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|source| PpoError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes)
            .map_err(|e| ckpt_err(path, format!("bad header: {e}")))?;
        let meta = meta
            .metadata()
            .clone()
            .ok_or_else(|| ckpt_err(path, "no metadata"))?;
        // Another kind of file (e.g. a diffusion-policy checkpoint, which has a `config` too)
        // is named as such, not parsed as a PPO config with defaults.
        if !meta.contains_key("state") {
            let kind = meta
                .get("format")
                .map(|f| format!(" (its format is `{f}`)"))
                .unwrap_or_default();
            return Err(ckpt_err(
                path,
                format!("not a PPO checkpoint{kind}: no `state` metadata entry"),
            ));
        }
        let get = |k: &str| {
            meta.get(k)
                .ok_or_else(|| ckpt_err(path, format!("metadata `{k}` missing")))
        };
        let config: PpoConfig = serde_json::from_str(get("config")?)
            .map_err(|e| ckpt_err(path, format!("config: {e}")))?;
        let state: State = serde_json::from_str(get("state")?)
            .map_err(|e| ckpt_err(path, format!("state: {e}")))?;
        if state.version != CHECKPOINT_VERSION {
            return Err(ckpt_err(
                path,
                format!(
                    "format version {} (this build reads {CHECKPOINT_VERSION})",
                    state.version
                ),
            ));
        }
        config.validate()?;
        let tensors = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)
            .map_err(|e| ckpt_err(path, format!("tensors: {e}")))?;
        // The stored tensors are checked against the shapes the config and dimensions describe
        // before the network is built: a corrupted width or dimension must not allocate (and
        // initialise) a network larger than the file.
        let shapes = ActorCritic::param_shapes(&config, state.obs_dim, state.action_dim)
            .ok_or_else(|| {
                ckpt_err(
                    path,
                    format!(
                        "obs_dim {} + action_dim {} overflows",
                        state.obs_dim, state.action_dim
                    ),
                )
            })?;
        for (name, dims) in &shapes {
            let t = tensors
                .get(name)
                .ok_or_else(|| ckpt_err(path, format!("tensor `{name}` missing")))?;
            if t.dims() != dims.as_slice() || t.dtype() != DType::F32 {
                return Err(ckpt_err(
                    path,
                    format!(
                        "tensor `{name}`: {:?} {:?}, expected {dims:?} {:?}",
                        t.dims(),
                        t.dtype(),
                        DType::F32
                    ),
                ));
            }
        }
        let mut ckpt = Self {
            agent: ActorCritic::new(&config, state.obs_dim, state.action_dim)?,
            config,
            iteration: state.iteration,
            env_steps: state.env_steps,
            reward_norm_stats: None,
            base_rng_state: None,
            state,
            tensors,
            path: path.to_path_buf(),
        };
        for (name, var) in ckpt.agent.named_vars() {
            let t = ckpt.tensor(&name, var.as_tensor().dims(), DType::F32)?;
            var.set(&t)?;
        }
        let d = ckpt.agent.obs_dim();
        let mean: Vec<f64> = ckpt.tensor("obs_norm.mean", &[d], DType::F64)?.to_vec1()?;
        let var: Vec<f64> = ckpt.tensor("obs_norm.var", &[d], DType::F64)?.to_vec1()?;
        let count: Vec<f64> = ckpt.tensor("obs_norm.count", &[1], DType::F64)?.to_vec1()?;
        ckpt.agent
            .normalizer_mut()
            .set_stats(mean, var, count[0])
            .map_err(|e| match e {
                resdock_residual::ResidualError::InvalidConfig { reason, .. } => {
                    ckpt_err(path, reason)
                }
                e => ckpt_err(path, e.to_string()),
            })?;
        if ckpt.config.reward_norm {
            let s: Vec<f64> = ckpt
                .tensor("reward_norm.stats", &[3], DType::F64)?
                .to_vec1()?;
            let s = [s[0], s[1], s[2]];
            crate::ReturnNormalizer::check_stats(s).map_err(|e| ckpt_err(path, e.to_string()))?;
            ckpt.reward_norm_stats = Some(s);
        }
        if let Some(t) = ckpt.tensors.get("base.rng_state") {
            if t.dtype() != DType::U8 || t.rank() != 1 {
                return Err(ckpt_err(
                    path,
                    format!(
                        "tensor `base.rng_state`: {:?} {:?}, expected a U8 vector",
                        t.dims(),
                        t.dtype()
                    ),
                ));
            }
            ckpt.base_rng_state = Some(t.to_vec1::<u8>()?);
        }
        Ok(ckpt)
    }

    /// A tensor of the file, checked for dtype, shape and finiteness.
    fn tensor(&self, name: &str, dims: &[usize], dtype: DType) -> Result<Tensor> {
        let t = self
            .tensors
            .get(name)
            .ok_or_else(|| ckpt_err(&self.path, format!("tensor `{name}` missing")))?;
        if t.dims() != dims || t.dtype() != dtype {
            return Err(ckpt_err(
                &self.path,
                format!(
                    "tensor `{name}`: {:?} {:?}, expected {dims:?} {dtype:?}",
                    t.dims(),
                    t.dtype()
                ),
            ));
        }
        let bad = t
            .to_dtype(DType::F64)?
            .flatten_all()?
            .to_vec1::<f64>()?
            .into_iter()
            .any(|v| !v.is_finite());
        if bad {
            return Err(ckpt_err(
                &self.path,
                format!("tensor `{name}` has non-finite values"),
            ));
        }
        Ok(t.clone())
    }

    /// Optimisers for `self.agent` with the saved moments and step counts.
    pub(crate) fn optimisers(&self) -> Result<Optimisers> {
        let mut opt = Optimisers::new(&self.agent, self.config.adam_eps)?;
        let mut get = |k: &str, dims: &[usize]| self.tensor(k, dims, DType::F32);
        opt.actor
            .load_state("optim.actor", self.state.actor_optim_steps, &mut get)?;
        opt.critic
            .load_state("optim.critic", self.state.critic_optim_steps, &mut get)?;
        Ok(opt)
    }
}
