//! The PPO update: epochs × shuffled minibatches of the clipped loss, gradient clipping, and
//! approximate-KL early stopping.

use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::adam::Adam;
use crate::agent::ActorCritic;
use crate::config::{PpoConfig, ResidualMode};
use crate::error::{PpoError, Result};
use crate::fused::{log_ratios, loss_and_grads, LayerGrad, LossCoefs, LossInputs, Tape};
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
        Ok(Self {
            actor: Adam::new(ac.actor().named_vars(), eps)?,
            critic: Adam::new(ac.critic().named_vars(), eps)?,
        })
    }
}

/// Runs `update_epochs` epochs over the decision samples of `storage`, each split into
/// `num_minibatches` shuffled minibatches. Before each gradient step the minibatch's
/// approximate KL is measured; once it exceeds `target_kl` the update stops (that step is not
/// taken). `lr_frac` scales both learning rates (the schedule). With `critic_only` (the
/// critic warm-up) only the critic steps: the actor, its log-std and the actor optimiser's
/// state are left as they are, so the KL stays 0 and every epoch runs.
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
    critic_only: bool,
    rng: &mut ChaCha8Rng,
) -> Result<UpdateStats> {
    let mut idx = storage.decision_indices();
    let n = idx.len();
    let mut stats = UpdateStats {
        explained_variance: explained_variance(storage, returns, &idx),
        ..UpdateStats::default()
    };
    if n == 0 {
        return Ok(stats);
    }
    let mb_size = n.div_ceil(cfg.num_minibatches);
    let scratch = ac.mode() == ResidualMode::Scratch;
    let coefs = LossCoefs::from_config(cfg);
    let mut buf = Buffers::default();
    let mut sums = [0f64; 7];
    'epochs: for _ in 0..cfg.update_epochs {
        idx.shuffle(rng);
        for chunk in idx.chunks(mb_size) {
            let m = chunk.len();
            buf.gather(storage, advantages, returns, chunk, scratch);
            if cfg.norm_adv && m > 1 {
                let adv = &mut buf.adv;
                let mean = adv.iter().map(|&a| a as f64).sum::<f64>() / m as f64;
                let var =
                    adv.iter().map(|&a| (a as f64 - mean).powi(2)).sum::<f64>() / (m - 1) as f64;
                let sd = var.sqrt() + 1e-8;
                adv.iter_mut()
                    .for_each(|a| *a = ((*a as f64 - mean) / sd) as f32);
            }
            // The parameters as they are now (the optimisers moved them on the last step).
            let actor = ac.actor().dense_mean()?;
            let critic = ac.critic().dense()?;
            let log_std: Vec<f32> = ac.actor().log_std().to_vec1()?;
            let mean = actor.forward(&buf.actor_in, m, &mut buf.actor_tape);
            let inputs = LossInputs {
                mean,
                log_std: &log_std,
                u: &buf.u,
                old_log_probs: &buf.lp,
                advantages: &buf.adv,
                returns: &buf.ret,
                old_values: &buf.val,
            };
            let kl = log_ratios(&inputs, &mut buf.log_ratio);
            stats.approx_kl = kl;
            if let Some(t) = cfg.target_kl {
                if kl > t {
                    stats.early_stopped = true;
                    break 'epochs;
                }
            }
            let v = critic.forward(&buf.obs, m, &mut buf.critic_tape);
            let parts = loss_and_grads(
                &inputs,
                &buf.log_ratio,
                v,
                coefs,
                &mut buf.d_mean,
                &mut buf.d_log_std,
                &mut buf.d_v,
            );
            if !parts.total.is_finite() {
                return Err(PpoError::NonFinite {
                    what: "PPO loss",
                    index: 0,
                    value: parts.total as f64,
                });
            }
            critic.backward(&mut buf.critic_tape, &buf.d_v, &mut buf.critic_grads);
            // Flat gradients in the optimisers' parameter order (each layer's weight then bias;
            // the actor's log-std last), moved out of and back into the reused buffers.
            let na = if critic_only {
                0.0
            } else {
                actor.backward(&mut buf.actor_tape, &buf.d_mean, &mut buf.actor_grads);
                let mut ga: Vec<Option<Vec<f32>>> = take_grads(&mut buf.actor_grads);
                ga.push(Some(std::mem::take(&mut buf.d_log_std)));
                let na = opt
                    .actor
                    .step_flat(&ga, cfg.actor_lr * lr_frac, cfg.max_grad_norm)?;
                buf.d_log_std = ga.pop().flatten().unwrap_or_default();
                restore_grads(&mut buf.actor_grads, &mut ga);
                na
            };
            let mut gc = take_grads(&mut buf.critic_grads);
            let nc = opt
                .critic
                .step_flat(&gc, cfg.critic_lr * lr_frac, cfg.max_grad_norm)?;
            restore_grads(&mut buf.critic_grads, &mut gc);
            for (s, v) in sums.iter_mut().zip([
                parts.policy,
                parts.value,
                parts.entropy,
                parts.regulariser,
                parts.clip_fraction,
                na,
                nc,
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

/// The minibatch, the passes' tapes and the gradients of one update, reused across its
/// minibatches so that a step allocates nothing after the first.
#[derive(Debug, Default)]
struct Buffers {
    obs: Vec<f32>,
    actor_in: Vec<f32>,
    u: Vec<f32>,
    lp: Vec<f32>,
    adv: Vec<f32>,
    ret: Vec<f32>,
    val: Vec<f32>,
    log_ratio: Vec<f32>,
    actor_tape: Tape,
    critic_tape: Tape,
    d_mean: Vec<f32>,
    d_log_std: Vec<f32>,
    d_v: Vec<f32>,
    actor_grads: Vec<LayerGrad>,
    critic_grads: Vec<LayerGrad>,
}

impl Buffers {
    /// Copies the samples `chunk` of `storage` into the minibatch buffers; the actor's input is
    /// the normalised observation, followed by the base action unless `scratch`.
    fn gather(
        &mut self,
        storage: &RolloutStorage,
        advantages: &[f32],
        returns: &[f32],
        chunk: &[u32],
        scratch: bool,
    ) {
        let (do_, da) = (storage.obs_dim, storage.action_dim);
        for v in [
            &mut self.obs,
            &mut self.actor_in,
            &mut self.u,
            &mut self.lp,
            &mut self.adv,
            &mut self.ret,
            &mut self.val,
        ] {
            v.clear();
        }
        for &i in chunk {
            let i = i as usize;
            let o = &storage.obs[i * do_..(i + 1) * do_];
            self.obs.extend_from_slice(o);
            self.actor_in.extend_from_slice(o);
            if !scratch {
                self.actor_in
                    .extend_from_slice(&storage.base_actions[i * da..(i + 1) * da]);
            }
            self.u
                .extend_from_slice(&storage.residuals[i * da..(i + 1) * da]);
            self.lp.push(storage.log_probs[i]);
            self.adv.push(advantages[i]);
            self.ret.push(returns[i]);
            self.val.push(storage.values[i]);
        }
    }
}

/// Moves each layer's `(weight, bias)` gradient out into the optimiser's flat order.
fn take_grads(grads: &mut [LayerGrad]) -> Vec<Option<Vec<f32>>> {
    grads
        .iter_mut()
        .flat_map(|g| {
            [
                Some(std::mem::take(&mut g.w)),
                Some(std::mem::take(&mut g.b)),
            ]
        })
        .collect()
}

/// Moves the flat gradients back into the layer buffers (keeping their allocations).
fn restore_grads(grads: &mut [LayerGrad], flat: &mut [Option<Vec<f32>>]) {
    for (g, pair) in grads.iter_mut().zip(flat.chunks_exact_mut(2)) {
        g.w = pair[0].take().unwrap_or_default();
        g.b = pair[1].take().unwrap_or_default();
    }
}

/// `1 − Var[R − V] / Var[R]` over the decision samples (NaN-free: 0 when `Var[R] = 0`).
fn explained_variance(storage: &RolloutStorage, returns: &[f32], idx: &[u32]) -> f32 {
    let n = idx.len() as f64;
    if n < 2.0 {
        return 0.0;
    }
    let var = |f: &dyn Fn(usize) -> f64| {
        let m = idx.iter().map(|&i| f(i as usize)).sum::<f64>() / n;
        idx.iter()
            .map(|&i| (f(i as usize) - m).powi(2))
            .sum::<f64>()
            / n
    };
    let vr = var(&|i| returns[i] as f64);
    if vr == 0.0 {
        return 0.0;
    }
    (1.0 - var(&|i| returns[i] as f64 - storage.values[i] as f64) / vr) as f32
}
