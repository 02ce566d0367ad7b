//! Self-contained checkpoints: weights, optimiser moments, normaliser statistics and the
//! resolved config in one safetensors file, written atomically.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::agent::ActorCritic;
use crate::config::PpoConfig;
use crate::error::{PpoError, Result};
use crate::update::Optimisers;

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
/// normaliser's `reward_norm.stats` = `[count, mean, var]` (F64); metadata `"config"` (the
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
    state: State,
    tensors: HashMap<String, Tensor>,
    path: PathBuf,
}

fn ckpt_err(path: &Path, reason: impl Into<String>) -> PpoError {
    PpoError::Checkpoint { path: path.to_path_buf(), reason: reason.into() }
}

/// Writes `bytes` to `path` atomically (temp file in the same directory, then rename).
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let io = |source| PpoError::Io { path: path.to_path_buf(), source };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, bytes).map_err(|source| PpoError::Io { path: tmp.clone(), source }).and_then(|()| std::fs::rename(&tmp, path).map_err(io)).inspect_err(|_| {
        // A failed write (a full disk) or rename leaves no partial temp file behind.
        let _ = std::fs::remove_file(&tmp);
    })
}

/// Saves a checkpoint of `agent` (and the optimisers) at `path`.
pub(crate) fn save(
    path: &Path,
    cfg: &PpoConfig,
    agent: &ActorCritic,
    opt: &Optimisers,
    reward_norm_stats: Option<[f64; 3]>,
    iteration: usize,
    env_steps: u64,
) -> Result<()> {
    let mut tensors: Vec<(String, Tensor)> = agent.named_vars().into_iter().map(|(k, v)| (k, v.as_tensor().clone())).collect();
    tensors.extend(agent.normalizer_tensors()?);
    if let Some(stats) = reward_norm_stats {
        tensors.push(("reward_norm.stats".to_string(), Tensor::new(&stats[..], &Device::Cpu)?));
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
    let meta = HashMap::from([
        ("config".to_string(), serde_json::to_string(cfg).map_err(err)?),
        ("state".to_string(), serde_json::to_string(&state).map_err(err)?),
    ]);
    let bytes = safetensors::serialize(tensors.iter().map(|(k, t)| (k.as_str(), t)), Some(meta))
        .map_err(|e| ckpt_err(path, format!("serialising tensors: {e}")))?;
    write_atomic(path, &bytes)
}

impl Checkpoint {
    /// Loads and validates a checkpoint: every parameter present with its shape, finite
    /// weights, a known format version.
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|source| PpoError::Io { path: path.to_path_buf(), source })?;
        let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| ckpt_err(path, format!("bad header: {e}")))?;
        let meta = meta.metadata().clone().ok_or_else(|| ckpt_err(path, "no metadata"))?;
        // Another kind of file (e.g. a diffusion-policy checkpoint, which has a `config` too)
        // is named as such, not parsed as a PPO config with defaults.
        if !meta.contains_key("state") {
            let kind = meta.get("format").map(|f| format!(" (its format is `{f}`)")).unwrap_or_default();
            return Err(ckpt_err(path, format!("not a PPO checkpoint{kind}: no `state` metadata entry")));
        }
        let get = |k: &str| meta.get(k).ok_or_else(|| ckpt_err(path, format!("metadata `{k}` missing")));
        let config: PpoConfig = serde_json::from_str(get("config")?).map_err(|e| ckpt_err(path, format!("config: {e}")))?;
        let state: State = serde_json::from_str(get("state")?).map_err(|e| ckpt_err(path, format!("state: {e}")))?;
        if state.version != CHECKPOINT_VERSION {
            return Err(ckpt_err(path, format!("format version {} (this build reads {CHECKPOINT_VERSION})", state.version)));
        }
        config.validate()?;
        let tensors = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)
            .map_err(|e| ckpt_err(path, format!("tensors: {e}")))?;
        let mut ckpt = Self {
            agent: ActorCritic::new(&config, state.obs_dim, state.action_dim)?,
            config,
            iteration: state.iteration,
            env_steps: state.env_steps,
            reward_norm_stats: None,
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
        ckpt.agent.normalizer_mut().set_stats(mean, var, count[0]).map_err(|e| match e {
            PpoError::InvalidConfig { reason, .. } => ckpt_err(path, reason),
            e => ckpt_err(path, e.to_string()),
        })?;
        if ckpt.config.reward_norm {
            let s: Vec<f64> = ckpt.tensor("reward_norm.stats", &[3], DType::F64)?.to_vec1()?;
            ckpt.reward_norm_stats = Some([s[0], s[1], s[2]]);
        }
        Ok(ckpt)
    }

    /// A tensor of the file, checked for dtype, shape and finiteness.
    fn tensor(&self, name: &str, dims: &[usize], dtype: DType) -> Result<Tensor> {
        let t = self.tensors.get(name).ok_or_else(|| ckpt_err(&self.path, format!("tensor `{name}` missing")))?;
        if t.dims() != dims || t.dtype() != dtype {
            return Err(ckpt_err(&self.path, format!("tensor `{name}`: {:?} {:?}, expected {dims:?} {dtype:?}", t.dims(), t.dtype())));
        }
        let bad = t.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?.into_iter().any(|v| !v.is_finite());
        if bad {
            return Err(ckpt_err(&self.path, format!("tensor `{name}` has non-finite values")));
        }
        Ok(t.clone())
    }

    /// Optimisers for `self.agent` with the saved moments and step counts.
    pub(crate) fn optimisers(&self) -> Result<Optimisers> {
        let mut opt = Optimisers::new(&self.agent, self.config.adam_eps)?;
        let mut get = |k: &str, dims: &[usize]| self.tensor(k, dims, DType::F32);
        opt.actor.load_state("optim.actor", self.state.actor_optim_steps, &mut get)?;
        opt.critic.load_state("optim.critic", self.state.critic_optim_steps, &mut get)?;
        Ok(opt)
    }
}
