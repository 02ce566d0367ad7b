//! The PPO update: epochs × shuffled minibatches of the clipped loss, gradient clipping, and
//! approximate-KL early stopping.

use candle_core::Tensor;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::adam::Adam;
use crate::agent::ActorCritic;
use crate::config::PpoConfig;
use crate::error::{PpoError, Result};
use crate::loss::{ppo_loss, Minibatch};
use crate::storage::RolloutStorage;

/// Means over the minibatch steps of one update (the namespaced training metrics).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct UpdateStats {
    /// `losses/policy`: `−L^CLIP`.
    pub policy_loss: f32,
    /// `losses/value`: `½ E[(V − V̂)²]`.
    pub value_loss: f32,
    /// `losses/entropy`.
    pub entropy: f32,
    /// `losses/regulariser`: `λ1 E‖μ‖₁ + λ2 E‖μ‖₂²`.
    pub regulariser: f32,
    /// `losses/approx_kl` of the last minibatch evaluated.
    pub approx_kl: f32,
    /// `charts/clip_fraction`.
    pub clip_fraction: f32,
    /// `losses/explained_variance` of the old values w.r.t. the returns.
    pub explained_variance: f32,
    /// Mean pre-clip gradient norm of the actor.
    pub actor_grad_norm: f32,
    /// Mean pre-clip gradient norm of the critic.
    pub critic_grad_norm: f32,
    /// Minibatch gradient steps taken.
    pub minibatch_steps: usize,
    /// Whether the approximate-KL early stop ended the update.
    pub early_stopped: bool,
}

/// The two optimisers of an actor-critic (Adam each, own learning rates), with their moments
/// (saved in checkpoints).
#[derive(Debug)]
pub struct Optimisers {
    pub(crate) actor: Adam,
    pub(crate) critic: Adam,
}

impl Optimisers {
    /// Fresh optimisers for `ac`'s actor and critic parameters, Adam `ε = eps`.
    pub fn new(ac: &ActorCritic, eps: f64) -> Result<Self> {
        Ok(Self { actor: Adam::new(ac.actor().named_vars(), eps)?, critic: Adam::new(ac.critic().named_vars(), eps)? })
    }
}

/// Runs `update_epochs` epochs over the decision samples of `storage`, each split into
/// `num_minibatches` shuffled minibatches. Before each gradient step the minibatch's
/// approximate KL is measured; once it exceeds `target_kl` the update stops (that step is not
/// taken). `lr_frac` scales both learning rates (the schedule).
///
/// `advantages` and `returns` come from [`compute_gae`](crate::compute_gae) on the same
/// storage. Deterministic given `rng`.
#[allow(clippy::too_many_arguments)]
pub fn ppo_update(
    ac: &ActorCritic,
    opt: &mut Optimisers,
    storage: &RolloutStorage,
    advantages: &[f32],
    returns: &[f32],
    cfg: &PpoConfig,
    lr_frac: f64,
    rng: &mut ChaCha8Rng,
) -> Result<UpdateStats> {
    let mut idx = storage.decision_indices();
    let n = idx.len();
    let mut stats = UpdateStats { explained_variance: explained_variance(storage, returns, &idx), ..UpdateStats::default() };
    if n == 0 {
        return Ok(stats);
    }
    let mb_size = n.div_ceil(cfg.num_minibatches);
    let (do_, da) = (storage.obs_dim, storage.action_dim);
    let dev = ac.device().clone();
    let mut sums = [0f64; 7];
    'epochs: for _ in 0..cfg.update_epochs {
        idx.shuffle(rng);
        for chunk in idx.chunks(mb_size) {
            let m = chunk.len();
            let (mut obs, mut base, mut u) = (Vec::with_capacity(m * do_), Vec::with_capacity(m * da), Vec::with_capacity(m * da));
            let (mut lp, mut adv, mut ret, mut val) = (Vec::with_capacity(m), Vec::with_capacity(m), Vec::with_capacity(m), Vec::with_capacity(m));
            for &i in chunk {
                let i = i as usize;
                obs.extend_from_slice(&storage.obs[i * do_..(i + 1) * do_]);
                base.extend_from_slice(&storage.base_actions[i * da..(i + 1) * da]);
                u.extend_from_slice(&storage.residuals[i * da..(i + 1) * da]);
                lp.push(storage.log_probs[i]);
                adv.push(advantages[i]);
                ret.push(returns[i]);
                val.push(storage.values[i]);
            }
            if cfg.norm_adv && m > 1 {
                let mean = adv.iter().map(|&a| a as f64).sum::<f64>() / m as f64;
                let var = adv.iter().map(|&a| (a as f64 - mean).powi(2)).sum::<f64>() / (m - 1) as f64;
                let sd = var.sqrt() + 1e-8;
                adv.iter_mut().for_each(|a| *a = ((*a as f64 - mean) / sd) as f32);
            }
            let mb = Minibatch {
                actor_in: ac.actor_input(&obs, &base, m)?,
                critic_in: Tensor::from_vec(obs, (m, do_), &dev)?,
                u: Tensor::from_vec(u, (m, da), &dev)?,
                old_log_probs: Tensor::from_vec(lp, m, &dev)?,
                advantages: Tensor::from_vec(adv, m, &dev)?,
                returns: Tensor::from_vec(ret, m, &dev)?,
                old_values: Tensor::from_vec(val, m, &dev)?,
            };
            let parts = ppo_loss(ac, &mb, cfg)?;
            let kl = parts.approx_kl.to_scalar::<f32>()?;
            stats.approx_kl = kl;
            if let Some(t) = cfg.target_kl {
                if kl > t {
                    stats.early_stopped = true;
                    break 'epochs;
                }
            }
            let total = parts.total.to_scalar::<f32>()?;
            if !total.is_finite() {
                return Err(PpoError::NonFinite { what: "PPO loss", index: 0, value: total as f64 });
            }
            let grads = parts.total.backward()?;
            let ga = opt.actor.step(&grads, cfg.actor_lr * lr_frac, cfg.max_grad_norm)?;
            let gc = opt.critic.step(&grads, cfg.critic_lr * lr_frac, cfg.max_grad_norm)?;
            for (s, v) in sums.iter_mut().zip([
                parts.policy.to_scalar::<f32>()?,
                parts.value.to_scalar::<f32>()?,
                parts.entropy.to_scalar::<f32>()?,
                parts.regulariser.to_scalar::<f32>()?,
                parts.clip_fraction.to_scalar::<f32>()?,
                ga,
                gc,
            ]) {
                *s += v as f64;
            }
            stats.minibatch_steps += 1;
        }
    }
    let k = stats.minibatch_steps.max(1) as f64;
    let mean = |i: usize| (sums[i] / k) as f32;
    stats.policy_loss = mean(0);
    stats.value_loss = mean(1);
    stats.entropy = mean(2);
    stats.regulariser = mean(3);
    stats.clip_fraction = mean(4);
    stats.actor_grad_norm = mean(5);
    stats.critic_grad_norm = mean(6);
    Ok(stats)
}

/// `1 − Var[R − V] / Var[R]` over the decision samples (NaN-free: 0 when `Var[R] = 0`).
fn explained_variance(storage: &RolloutStorage, returns: &[f32], idx: &[u32]) -> f32 {
    let n = idx.len() as f64;
    if n < 2.0 {
        return 0.0;
    }
    let var = |f: &dyn Fn(usize) -> f64| {
        let m = idx.iter().map(|&i| f(i as usize)).sum::<f64>() / n;
        idx.iter().map(|&i| (f(i as usize) - m).powi(2)).sum::<f64>() / n
    };
    let vr = var(&|i| returns[i] as f64);
    if vr == 0.0 {
        return 0.0;
    }
    (1.0 - var(&|i| returns[i] as f64 - storage.values[i] as f64) / vr) as f32
}
