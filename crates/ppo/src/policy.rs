//! Episode-aware batched policies for evaluation, and the composed base + residual policy.

use resdock_env::{BoxSpace, ChunkPolicy, RecedingHorizon};

use crate::agent::ActorCritic;
use crate::compose::compose;
use crate::config::ResidualMode;
use crate::error::{check_len, invalid, Result};

/// A batched policy over the `N` slots of a vector env that knows where episodes start, so it
/// can keep per-env state (observation histories, chunks, held residuals).
///
/// Call order: `reset` once; then per step `act`, the vector env's step, `observe`; between
/// steps `reset_env` for a slot the caller restarted itself.
///
/// `active` (`[N]`) marks the slots that run an episode on this step: an idle slot is not
/// stepped by the caller ([`VecEnv::step_masked`](resdock_env::VecEnv::step_masked)), so the
/// policy must not advance its state (no replanning, no history push) and may leave its row of
/// `actions` as it is.
pub trait EvalPolicy {
    /// Every slot starts an episode; `obs` is `[N, D_o]`.
    fn reset(&mut self, obs: &[f32]) -> Result<()>;
    /// The actions `[N, D_a]` for the current observations `[N, D_o]` of the active slots.
    fn act(&mut self, obs: &[f32], active: &[bool], actions: &mut [f32]) -> Result<()>;
    /// The observations after a step (`[N, D_o]`) and which slots were auto-reset (`[N]`);
    /// `active` as given to the `act` before.
    fn observe(&mut self, obs: &[f32], active: &[bool], reset: &[bool]) -> Result<()>;
    /// Slot `env` was restarted by the caller with first observation `obs` (`[D_o]`).
    fn reset_env(&mut self, env: usize, obs: &[f32]) -> Result<()>;
}

/// `a_t = clip(a_base_t + α·μ_res(ô_t, a_base_t))` with the *mean* residual (deterministic
/// evaluation), one composition for every method of Table 1:
///
/// | method | `residual` | `base` |
/// | --- | --- | --- |
/// | DP (IL only) | `None` | `Some` |
/// | PPO from scratch | `Some` (scratch mode, α = 1) | `None` |
/// | C-Resi | `Some` (chunk-level: μ held for the executed chunk) | `Some` |
/// | Resi | `Some` (per-step) | `Some` |
///
/// The normaliser is used frozen (evaluation never updates it).
pub struct ComposedPolicy<'a> {
    residual: Option<&'a ActorCritic>,
    base: Option<(&'a mut dyn ChunkPolicy, RecedingHorizon)>,
    alpha: f32,
    space: BoxSpace,
    num_envs: usize,
    obs_norm: Vec<f32>,
    base_actions: Vec<f32>,
    held: Vec<f32>,
    clipped: u64,
}

impl<'a> ComposedPolicy<'a> {
    /// A composed policy for `num_envs` slots. `alpha` is the residual scale (use
    /// [`PpoConfig::effective_alpha`](crate::PpoConfig::effective_alpha)), `exec_horizon` the
    /// base policy's `T_exec`, `action_space` the env's.
    ///
    /// Errors: neither a residual nor a base, a residual mode that needs a base without one
    /// (or scratch with one), or dimensions that do not match ([`PpoError::InvalidConfig`](crate::PpoError)).
    pub fn new(
        residual: Option<&'a ActorCritic>,
        base: Option<&'a mut dyn ChunkPolicy>,
        alpha: f32,
        exec_horizon: usize,
        action_space: &BoxSpace,
        num_envs: usize,
    ) -> Result<Self> {
        let da = action_space.dim();
        if let Some(ac) = residual {
            check_len("residual action dim vs action space", da, ac.action_dim())?;
            match (ac.mode(), base.is_some()) {
                (ResidualMode::Scratch, true) => {
                    return Err(invalid("base", "a scratch policy takes no base policy"))
                }
                (ResidualMode::PerStep | ResidualMode::ChunkLevel, false) => {
                    return Err(invalid("base", "a residual policy needs a base policy"))
                }
                _ => {}
            }
        } else if base.is_none() {
            return Err(invalid("base", "need a residual, a base policy, or both"));
        }
        let base = match base {
            Some(p) => {
                let spec = p.chunk_spec();
                check_len(
                    "base policy action dim vs action space",
                    da,
                    spec.action_dim,
                )?;
                let rh = RecedingHorizon::new(spec, exec_horizon, num_envs)?;
                Some((p, rh))
            }
            None => None,
        };
        Ok(Self {
            residual,
            base,
            alpha,
            space: action_space.clone(),
            num_envs,
            obs_norm: Vec::new(),
            base_actions: vec![0.0; num_envs * da],
            held: vec![0.0; num_envs * da],
            clipped: 0,
        })
    }

    /// The number of action components clipped to the action space so far.
    pub fn clipped(&self) -> u64 {
        self.clipped
    }

    /// The scaled residuals `α·u` `[N, D_a]` the last [`act`](EvalPolicy::act) added to the
    /// base actions, before the clip (zero without a residual; the whole action in the
    /// scratch mode, where α = 1).
    pub fn last_scaled_residuals(&self) -> Vec<f32> {
        if self.residual.is_none() {
            return vec![0.0; self.held.len()];
        }
        self.held.iter().map(|u| self.alpha * u).collect()
    }
}

impl EvalPolicy for ComposedPolicy<'_> {
    fn reset(&mut self, obs: &[f32]) -> Result<()> {
        if let Some((_, rh)) = &mut self.base {
            rh.reset(obs)?;
        }
        Ok(())
    }

    fn act(&mut self, obs: &[f32], active: &[bool], actions: &mut [f32]) -> Result<()> {
        let (n, da) = (self.num_envs, self.space.dim());
        check_len("actions", n * da, actions.len())?;
        check_len("active mask", n, active.len())?;
        match &mut self.base {
            Some((p, rh)) => rh.next_actions_masked(&mut **p, active, &mut self.base_actions)?,
            None => self.base_actions.iter_mut().for_each(|a| *a = 0.0),
        }
        let Some(ac) = self.residual else {
            actions.copy_from_slice(&self.base_actions);
            self.clipped += actions
                .chunks_exact_mut(da)
                .map(|r| self.space.clip(r))
                .sum::<usize>() as u64;
            return Ok(());
        };
        self.obs_norm.resize(obs.len(), 0.0);
        ac.normalizer().normalize(obs, &mut self.obs_norm)?;
        let mean = ac.residual_mean(&self.obs_norm, &self.base_actions, n)?;
        for e in 0..n {
            let fresh = match (&self.base, ac.mode()) {
                (Some((_, rh)), ResidualMode::ChunkLevel) => rh.replanned(e),
                _ => true,
            };
            if fresh {
                self.held[e * da..(e + 1) * da].copy_from_slice(&mean[e * da..(e + 1) * da]);
            }
        }
        self.clipped += compose(
            &self.base_actions,
            &self.held,
            self.alpha,
            &self.space,
            actions,
        )? as u64;
        Ok(())
    }

    fn observe(&mut self, obs: &[f32], active: &[bool], reset: &[bool]) -> Result<()> {
        if let Some((_, rh)) = &mut self.base {
            rh.observe_masked(obs, active, reset)?;
        }
        Ok(())
    }

    fn reset_env(&mut self, env: usize, obs: &[f32]) -> Result<()> {
        if let Some((_, rh)) = &mut self.base {
            rh.reset_env(env, obs)?;
        }
        Ok(())
    }
}
