//! The actor-critic pair with its observation normaliser: what a checkpoint holds.

use candle_core::{DType, Device, Tensor, Var};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::actor::GaussianActor;
use crate::config::{PpoConfig, ResidualMode};
use crate::critic::Critic;
use crate::error::{check_len, Result};
use resdock_residual::ObsNormalizer;

/// The residual (or scratch) actor, the critic and the observation normaliser.
///
/// Actor input: `[ô_t, a_base_t]` (`D_o + D_a`) in the residual modes, `ô_t` (`D_o`) in the
/// scratch mode; critic input: `ô_t`. Weights are initialised from `derive_seed(seed, 0)`.
#[derive(Debug, Clone)]
pub struct ActorCritic {
    mode: ResidualMode,
    obs_dim: usize,
    action_dim: usize,
    actor: GaussianActor,
    critic: Critic,
    normalizer: ObsNormalizer,
    device: Device,
}

impl ActorCritic {
    /// A freshly initialised actor-critic for `obs_dim`-D observations and `action_dim`-D
    /// actions. The config must be valid.
    pub fn new(cfg: &PpoConfig, obs_dim: usize, action_dim: usize) -> Result<Self> {
        cfg.validate()?;
        let device = Device::Cpu;
        let mut rng = ChaCha8Rng::seed_from_u64(resdock_env::derive_seed(cfg.seed, 0));
        let in_dim = if cfg.mode == ResidualMode::Scratch {
            obs_dim
        } else {
            obs_dim + action_dim
        };
        let actor = GaussianActor::new(
            &cfg.actor,
            in_dim,
            action_dim,
            cfg.log_std_init,
            &mut rng,
            &device,
        )?;
        let critic = Critic::new(&cfg.critic, obs_dim, &mut rng, &device)?;
        let normalizer = ObsNormalizer::new(&cfg.obs_norm, obs_dim)?;
        Ok(Self {
            mode: cfg.mode,
            obs_dim,
            action_dim,
            actor,
            critic,
            normalizer,
            device,
        })
    }

    /// `(checkpoint key, shape)` of every parameter [`ActorCritic::new`] builds for `cfg` and
    /// these dimensions, in [`named_vars`](Self::named_vars) order, computed without building
    /// anything (a checkpoint's tensors are checked against it before a network is allocated);
    /// `None` when `obs_dim + action_dim` overflows.
    pub fn param_shapes(
        cfg: &PpoConfig,
        obs_dim: usize,
        action_dim: usize,
    ) -> Option<Vec<(String, Vec<usize>)>> {
        let in_dim = if cfg.mode == ResidualMode::Scratch {
            obs_dim
        } else {
            obs_dim.checked_add(action_dim)?
        };
        let mut v = crate::mlp::Mlp::shapes(&cfg.actor, in_dim, action_dim, "actor");
        v.push(("actor.log_std".into(), vec![action_dim]));
        v.extend(crate::mlp::Mlp::shapes(&cfg.critic, obs_dim, 1, "critic"));
        Some(v)
    }

    /// The residual mode the actor was built for.
    pub fn mode(&self) -> ResidualMode {
        self.mode
    }

    /// `D_o`.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// `D_a`.
    pub fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// The actor.
    pub fn actor(&self) -> &GaussianActor {
        &self.actor
    }

    /// The critic.
    pub fn critic(&self) -> &Critic {
        &self.critic
    }

    /// The observation normaliser.
    pub fn normalizer(&self) -> &ObsNormalizer {
        &self.normalizer
    }

    /// The observation normaliser, mutable (training updates running statistics).
    pub fn normalizer_mut(&mut self) -> &mut ObsNormalizer {
        &mut self.normalizer
    }

    /// The device the networks live on (CPU).
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Builds the actor input tensor `[n, in]` from normalised observations `[n, D_o]` and base
    /// actions `[n, D_a]` (ignored in scratch mode).
    pub(crate) fn actor_input(&self, obs_norm: &[f32], base: &[f32], n: usize) -> Result<Tensor> {
        check_len("normalised observations", n * self.obs_dim, obs_norm.len())?;
        let o = Tensor::from_slice(obs_norm, (n, self.obs_dim), &self.device)?;
        if self.mode == ResidualMode::Scratch {
            return Ok(o);
        }
        check_len("base actions", n * self.action_dim, base.len())?;
        let b = Tensor::from_slice(base, (n, self.action_dim), &self.device)?;
        Ok(Tensor::cat(&[&o, &b], 1)?)
    }

    /// The actor mean `μ(ô, a_base)` for a batch, `[n, D_a]` flat.
    pub fn residual_mean(&self, obs_norm: &[f32], base: &[f32], n: usize) -> Result<Vec<f32>> {
        let x = self.actor_input(obs_norm, base, n)?;
        Ok(self.actor.mean(&x)?.flatten_all()?.to_vec1()?)
    }

    /// `V(ô)` for a batch of normalised observations, `[n]`.
    pub fn values(&self, obs_norm: &[f32], n: usize) -> Result<Vec<f32>> {
        check_len("normalised observations", n * self.obs_dim, obs_norm.len())?;
        let o = Tensor::from_slice(obs_norm, (n, self.obs_dim), &self.device)?;
        Ok(self.critic.value(&o)?.to_vec1()?)
    }

    /// The current standard deviation `exp(log_std)`, `[D_a]`.
    pub fn std(&self) -> Result<Vec<f32>> {
        Ok(self.actor.log_std().exp()?.to_vec1()?)
    }

    /// `(checkpoint key, variable)` of every parameter: the actor's then the critic's.
    pub fn named_vars(&self) -> Vec<(String, Var)> {
        let mut v = self.actor.named_vars();
        v.extend(self.critic.named_vars());
        v
    }

    /// Normaliser statistics as tensors for a checkpoint (`obs_norm.mean|var|count`, F64).
    pub(crate) fn normalizer_tensors(&self) -> Result<Vec<(String, Tensor)>> {
        let n = &self.normalizer;
        Ok(vec![
            (
                "obs_norm.mean".into(),
                Tensor::from_slice(n.mean(), n.dim(), &self.device)?,
            ),
            (
                "obs_norm.var".into(),
                Tensor::from_slice(n.var(), n.dim(), &self.device)?,
            ),
            (
                "obs_norm.count".into(),
                Tensor::from_slice(&[n.count()], 1, &self.device)?.to_dtype(DType::F64)?,
            ),
        ])
    }
}

/// The shared composition sees PPO's actor through its mean: `u = μ(ô, a_base)`.
impl resdock_residual::ResidualActor for ActorCritic {
    fn mode(&self) -> ResidualMode {
        self.mode
    }
    fn action_dim(&self) -> usize {
        self.action_dim
    }
    fn normalizer(&self) -> &ObsNormalizer {
        &self.normalizer
    }
    fn residual_mean(
        &self,
        obs_norm: &[f32],
        base: &[f32],
        n: usize,
    ) -> resdock_residual::Result<Vec<f32>> {
        Ok(ActorCritic::residual_mean(self, obs_norm, base, n)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Law: `param_shapes` lists exactly the keys and shapes `new` builds, in `named_vars` order,
    /// in the scratch and the residual modes.
    #[test]
    fn param_shapes_are_what_new_builds() {
        for mode in [
            ResidualMode::Scratch,
            ResidualMode::PerStep,
            ResidualMode::ChunkLevel,
        ] {
            let mut cfg = PpoConfig {
                mode,
                ..PpoConfig::default()
            };
            cfg.actor.hidden = vec![5, 3];
            cfg.critic.hidden = vec![7];
            let ac = ActorCritic::new(&cfg, 4, 2).unwrap();
            let built: Vec<(String, Vec<usize>)> = ac
                .named_vars()
                .into_iter()
                .map(|(k, v)| (k, v.as_tensor().dims().to_vec()))
                .collect();
            assert_eq!(
                ActorCritic::param_shapes(&cfg, 4, 2).unwrap(),
                built,
                "{mode:?}"
            );
        }
        let cfg = PpoConfig {
            mode: ResidualMode::PerStep,
            ..PpoConfig::default()
        };
        assert_eq!(ActorCritic::param_shapes(&cfg, usize::MAX, 1), None);
    }
}
