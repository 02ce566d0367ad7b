//! Configuration of the PPO residual learner: every size, gain, init and hyper-parameter, with
//! documented defaults (see the crate docs for the reasons behind them).

use serde::{Deserialize, Serialize};

use crate::error::{invalid, Result};
pub use resdock_residual::{ObsNormConfig, ResidualMode};

/// The learning-rate schedule of both optimisers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LrSchedule {
    /// The configured learning rates throughout.
    Constant,
    /// Linear decay from the configured rate to 0 at `total_env_steps` (CleanRL's `anneal_lr`).
    Linear,
}

/// Sizes and initialisation of one MLP (actor or critic).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct NetConfig {
    /// Hidden layer widths; SiLU after each.
    pub hidden: Vec<usize>,
    /// Gain of the orthogonal initialisation of the hidden layers (biases are zero).
    pub hidden_gain: f64,
    /// Gain of the orthogonal initialisation of the output layer (bias is zero).
    pub output_gain: f64,
}

impl Default for NetConfig {
    fn default() -> Self {
        Self {
            hidden: vec![512, 512],
            hidden_gain: std::f64::consts::SQRT_2,
            output_gain: 1.0,
        }
    }
}

/// All hyper-parameters of a PPO run. Use with `..PpoConfig::default()`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PpoConfig {
    /// Master seed: network init, action sampling, minibatch shuffling, env seeds.
    pub seed: u64,
    /// Residual mode.
    pub mode: ResidualMode,
    /// Residual scale α in eq. (3), `0 < α ≤ 1`; ignored (1) in `Scratch` mode.
    pub alpha: f32,
    /// `T_exec`: base actions executed per predicted chunk before replanning.
    pub exec_horizon: usize,
    /// Actor MLP (outputs the Gaussian mean).
    pub actor: NetConfig,
    /// Critic MLP (outputs `V(ô_t)`; the critic sees the observation only, as in eq. (4)).
    pub critic: NetConfig,
    /// Initial value of the state-independent log standard deviation of the actor.
    pub log_std_init: f32,
    /// Observation normalisation.
    pub obs_norm: ObsNormConfig,
    /// Rollout length per env per iteration (env steps), 1 to [`PpoConfig::MAX_NUM_STEPS`]
    /// (the rollout storage is allocated up front).
    pub num_steps: usize,
    /// Total training budget in env steps (summed over envs).
    pub total_env_steps: u64,
    /// Discount γ.
    pub gamma: f32,
    /// GAE λ.
    pub gae_lambda: f32,
    /// Bootstrap truncated episodes from `V(final_obs)`. Only `false` for the regression test
    /// that shows why treating a truncation as a termination is wrong.
    pub bootstrap_truncated: bool,
    /// Actor learning rate (Adam).
    pub actor_lr: f64,
    /// Critic learning rate (Adam, its own optimiser).
    pub critic_lr: f64,
    /// Adam ε.
    pub adam_eps: f64,
    /// Learning-rate schedule.
    pub lr_schedule: LrSchedule,
    /// PPO epochs per iteration.
    pub update_epochs: usize,
    /// Minibatches per epoch.
    pub num_minibatches: usize,
    /// Surrogate clip range ε.
    pub clip_coef: f32,
    /// Clip the value loss around the old values with `clip_coef` (CleanRL's `clip_vloss`).
    pub clip_value_loss: bool,
    /// Value-loss coefficient `c_v` in eq. (4).
    pub vf_coef: f32,
    /// Entropy coefficient `c_e` in eq. (4).
    pub ent_coef: f32,
    /// λ1 of eq. (5): weight of `mean_batch ‖μ_res‖₁`.
    pub l1_coef: f32,
    /// λ2 of eq. (5): weight of `mean_batch ‖μ_res‖₂²`.
    pub l2_coef: f32,
    /// Gradient-norm clip, applied to the actor and the critic gradients separately.
    pub max_grad_norm: f32,
    /// Normalise advantages per minibatch.
    pub norm_adv: bool,
    /// Stop the epochs of an update once the approximate KL of a minibatch exceeds this
    /// (`None`: never).
    pub target_kl: Option<f32>,
    /// Evaluate every this many env steps (0: only at the end).
    pub eval_every: u64,
    /// Held-out evaluation seeds, one episode each.
    pub eval_seeds: Vec<u64>,
    /// Write a checkpoint every this many iterations (0: only at the end).
    pub checkpoint_every: usize,
    /// Divide the reward given to GAE by a running std of the discounted return and clip it
    /// to `±reward_clip` (ResiP's reward scaling, SB3's `norm_reward`; see
    /// [`ReturnNormalizer`](crate::ReturnNormalizer)). The paper does not scale its reward.
    pub reward_norm: bool,
    /// The clip of the scaled reward (ResiP: 5); used only with `reward_norm`.
    pub reward_clip: f32,
    /// Critic warm-up: the first this many iterations update the critic only (the actor,
    /// its log-std and its optimiser state stay as they are), so the actor's first gradient
    /// comes from a fitted value function. 0: none (the paper).
    pub critic_warmup_iters: usize,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            mode: ResidualMode::PerStep,
            alpha: 0.1,
            exec_horizon: 8,
            actor: NetConfig {
                output_gain: 1e-3,
                ..NetConfig::default()
            },
            critic: NetConfig::default(),
            log_std_init: -3.0,
            obs_norm: ObsNormConfig::Running,
            num_steps: 128,
            total_env_steps: 2_000_000,
            gamma: 0.995,
            gae_lambda: 0.95,
            bootstrap_truncated: true,
            actor_lr: 3e-4,
            critic_lr: 5e-3,
            adam_eps: 1e-5,
            lr_schedule: LrSchedule::Constant,
            update_epochs: 10,
            num_minibatches: 4,
            clip_coef: 0.2,
            clip_value_loss: false,
            vf_coef: 0.5,
            ent_coef: 0.0,
            l1_coef: 1e-4,
            l2_coef: 1e-3,
            max_grad_norm: 1.0,
            norm_adv: true,
            target_kl: Some(0.1),
            eval_every: 100_000,
            eval_seeds: (1_000_000..1_000_064).collect(),
            checkpoint_every: 50,
            reward_norm: false,
            reward_clip: 5.0,
            critic_warmup_iters: 0,
        }
    }
}

impl PpoConfig {
    /// The PPO-from-scratch baseline: `Scratch` mode, α = 1, a normal (CleanRL) actor
    /// initialisation (output gain 0.01, log-std 0), no residual penalties.
    pub fn scratch() -> Self {
        Self {
            mode: ResidualMode::Scratch,
            alpha: 1.0,
            actor: NetConfig {
                output_gain: 0.01,
                ..NetConfig::default()
            },
            log_std_init: 0.0,
            l1_coef: 0.0,
            l2_coef: 0.0,
            ..Self::default()
        }
    }

    /// The effective residual scale: α, or 1 in `Scratch` mode.
    pub fn effective_alpha(&self) -> f32 {
        if self.mode == ResidualMode::Scratch {
            1.0
        } else {
            self.alpha
        }
    }

    /// The longest rollout per env, `num_steps` (2^20): the storage of a rollout is allocated
    /// when training starts or resumes, so a corrupted length must be refused before that.
    pub const MAX_NUM_STEPS: usize = 1 << 20;

    /// Checks every field's range.
    pub fn validate(&self) -> Result<()> {
        let unit = |key, v: f32| {
            if (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                Err(invalid(key, format!("must be in [0, 1], got {v}")))
            }
        };
        let nonneg = |key, v: f32| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(invalid(key, format!("must be finite and ≥ 0, got {v}")))
            }
        };
        // Scratch ignores α (its actor is the whole action), but a stored NaN is still a
        // corrupted config.
        if !self.alpha.is_finite()
            || (self.mode != ResidualMode::Scratch && !(self.alpha > 0.0 && self.alpha <= 1.0))
        {
            return Err(invalid(
                "alpha",
                format!("must be in (0, 1], got {}", self.alpha),
            ));
        }
        if self.exec_horizon == 0 {
            return Err(invalid("exec_horizon", "must be ≥ 1"));
        }
        for (key, net) in [
            ("actor.hidden", &self.actor),
            ("critic.hidden", &self.critic),
        ] {
            if net.hidden.contains(&0) {
                return Err(invalid(
                    key,
                    format!("widths must be ≥ 1, got {:?}", net.hidden),
                ));
            }
            let good = net.hidden_gain.is_finite()
                && net.hidden_gain > 0.0
                && net.output_gain.is_finite()
                && net.output_gain >= 0.0;
            if !good {
                return Err(invalid(key, "gains must be finite and positive"));
            }
        }
        if !self.log_std_init.is_finite() {
            return Err(invalid(
                "log_std_init",
                format!("must be finite, got {}", self.log_std_init),
            ));
        }
        if let ObsNormConfig::Fixed { mean, std } = &self.obs_norm {
            if mean.len() != std.len() {
                return Err(invalid(
                    "obs_norm",
                    format!("mean has {} dims, std {}", mean.len(), std.len()),
                ));
            }
            if mean.iter().any(|m| !m.is_finite())
                || std.iter().any(|s| !(s.is_finite() && *s > 0.0))
            {
                return Err(invalid(
                    "obs_norm",
                    "mean must be finite and std finite and > 0",
                ));
            }
        }
        if !(1..=Self::MAX_NUM_STEPS).contains(&self.num_steps) {
            return Err(invalid(
                "num_steps",
                format!(
                    "must be in [1, {}], got {}",
                    Self::MAX_NUM_STEPS,
                    self.num_steps
                ),
            ));
        }
        if !(self.reward_clip.is_finite() && self.reward_clip > 0.0) {
            return Err(invalid(
                "reward_clip",
                format!("must be finite and > 0, got {}", self.reward_clip),
            ));
        }
        // γ = 0 would make every return the immediate reward (and γ ∉ (0, 1] is no discount).
        if !(self.gamma > 0.0 && self.gamma <= 1.0) {
            return Err(invalid(
                "gamma",
                format!("must be in (0, 1], got {}", self.gamma),
            ));
        }
        unit("gae_lambda", self.gae_lambda)?;
        for (key, lr) in [
            ("actor_lr", self.actor_lr),
            ("critic_lr", self.critic_lr),
            ("adam_eps", self.adam_eps),
        ] {
            if !(lr.is_finite() && lr > 0.0) {
                return Err(invalid(key, format!("must be finite and > 0, got {lr}")));
            }
        }
        if self.update_epochs == 0 {
            return Err(invalid("update_epochs", "must be ≥ 1"));
        }
        if self.num_minibatches == 0 {
            return Err(invalid("num_minibatches", "must be ≥ 1"));
        }
        if !(self.clip_coef.is_finite() && self.clip_coef > 0.0) {
            return Err(invalid(
                "clip_coef",
                format!("must be > 0, got {}", self.clip_coef),
            ));
        }
        nonneg("vf_coef", self.vf_coef)?;
        nonneg("ent_coef", self.ent_coef)?;
        nonneg("l1_coef", self.l1_coef)?;
        nonneg("l2_coef", self.l2_coef)?;
        if !(self.max_grad_norm.is_finite() && self.max_grad_norm > 0.0) {
            return Err(invalid(
                "max_grad_norm",
                format!("must be > 0, got {}", self.max_grad_norm),
            ));
        }
        if let Some(kl) = self.target_kl {
            if !(kl.is_finite() && kl > 0.0) {
                return Err(invalid("target_kl", format!("must be > 0, got {kl}")));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Law: the defaults are valid, survive a JSON round trip, and bad values are rejected with
    /// the offending key.
    #[test]
    fn defaults_validate_round_trip_and_bad_values_are_rejected() {
        for cfg in [PpoConfig::default(), PpoConfig::scratch()] {
            cfg.validate().unwrap();
            let s = serde_json::to_string(&cfg).unwrap();
            let back: PpoConfig = serde_json::from_str(&s).unwrap();
            assert_eq!(back, cfg);
        }
        let bad = PpoConfig {
            alpha: 0.0,
            ..PpoConfig::default()
        };
        assert!(matches!(
            bad.validate(),
            Err(crate::PpoError::InvalidConfig { key: "alpha", .. })
        ));
        // Scratch ignores α, but not a non-finite one.
        assert!(PpoConfig {
            alpha: 5.0,
            ..PpoConfig::scratch()
        }
        .validate()
        .is_ok());
        let nan = PpoConfig {
            alpha: f32::NAN,
            ..PpoConfig::scratch()
        };
        assert!(matches!(
            nan.validate(),
            Err(crate::PpoError::InvalidConfig { key: "alpha", .. })
        ));
        let bad = PpoConfig {
            gamma: 1.5,
            ..PpoConfig::default()
        };
        assert!(matches!(
            bad.validate(),
            Err(crate::PpoError::InvalidConfig { key: "gamma", .. })
        ));
        let bad = PpoConfig {
            obs_norm: ObsNormConfig::Fixed {
                mean: vec![0.0],
                std: vec![0.0],
            },
            ..PpoConfig::default()
        };
        assert!(matches!(
            bad.validate(),
            Err(crate::PpoError::InvalidConfig {
                key: "obs_norm",
                ..
            })
        ));
        // A partial config fills the rest from the defaults.
        let partial: PpoConfig =
            serde_json::from_str(r#"{"mode":"chunk_level","alpha":0.2}"#).unwrap();
        assert_eq!(partial.mode, ResidualMode::ChunkLevel);
        assert_eq!(partial.num_steps, PpoConfig::default().num_steps);
    }
}
