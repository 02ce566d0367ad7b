//! The TD3 residual with a critic ensemble (ResFiT): configuration, agent and trainer.

use std::time::Instant;

use rand::seq::index::sample as sample_indices;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use resdock_env::{derive_seed, BoxSpace, ChunkPolicy, EpisodeLabel, RecedingHorizon, VecEnv};
use resdock_residual::adam::FlatAdam;
use resdock_residual::dense::{grad_slices, DenseMlp, LayerGrad, Tape};
use resdock_residual::{
    compose, evaluate, ComposedPolicy, EvalReport, ObsNormConfig, ObsNormalizer, ResidualActor,
    ResidualMode,
};

use crate::error::{check_len, invalid, Result};
use crate::nstep::{NStep, StepEnd};
use crate::replay::{Batch, ReplayBuffer, Transition};

/// Every hyper-parameter of a TD3 residual run. Use with `..Td3Config::default()`.
///
/// The defaults are ResFiT's (`resfit/rl_finetuning/config/residual_td3.py`, `rlpd.py`)
/// except where this machine needs another value; each such choice is marked.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Td3Config {
    /// Master seed: network init, exploration noise, minibatches, env seeds.
    pub seed: u64,
    /// Residual scale α: `a = clip(a_base + α·u)`, `u ∈ [−1, 1]` (ResFiT `action_scale` 0.1).
    pub alpha: f32,
    /// `T_exec` of the base policy's receding horizon.
    pub exec_horizon: usize,
    /// Hidden widths of the actor `[ô, a_base] → u`. ResFiT uses 1024; 256 here (see the
    /// crate docs for the cost).
    pub actor_hidden: Vec<usize>,
    /// Hidden widths of each critic head `[ô, a_base, u] → Q`. ResFiT 1024; 256 here.
    pub critic_hidden: Vec<usize>,
    /// LayerNorm on every hidden layer of actor and critic (ResFiT: on).
    pub layer_norm: bool,
    /// Critic heads in the ensemble (ResFiT `num_q` 10).
    pub num_q: usize,
    /// Heads drawn per target, whose minimum is the target (ResFiT `min_q_heads` 2).
    pub num_min_q: usize,
    /// n of the n-step returns (ResFiT 3).
    pub n_step: usize,
    /// Gradient steps per vector-env step (ResFiT `num_updates_per_iteration` 4).
    pub utd: usize,
    /// Minibatch size (ResFiT 256).
    pub batch_size: usize,
    /// Discount γ (ResFiT 0.99).
    pub gamma: f32,
    /// Polyak rate of the target networks (ResFiT 0.005).
    pub tau: f32,
    /// Exploration noise on `u` while collecting (ResFiT `stddev` 0.05).
    pub exploration_std: f32,
    /// Target-policy smoothing noise on `u'` (σ 0.05) ...
    pub target_noise_std: f32,
    /// ... clipped at ± this (ResFiT `stddev_clip` 0.3).
    pub target_noise_clip: f32,
    /// Exploration noise before `learning_starts` (ResFiT's warm-up noise 0.2).
    pub warmup_noise_std: f32,
    /// Transitions collected before the first gradient step (ResFiT `learning_starts` 10k).
    pub learning_starts: u64,
    /// Transitions after `learning_starts` during which only the critic learns: the actor
    /// moves from `learning_starts + critic_warmup` on (ResFiT `critic_warmup_steps` 10k).
    pub critic_warmup: u64,
    /// Fraction of each minibatch drawn from the demonstrations' buffer when one is given
    /// (ResFiT `offline_fraction` 0.5).
    pub offline_fraction: f32,
    /// Actor learning rate (ResFiT 1e-6).
    pub actor_lr: f64,
    /// Critic learning rate (ResFiT 1e-4).
    pub critic_lr: f64,
    /// Adam ε (PyTorch's 1e-8).
    pub adam_eps: f64,
    /// Global gradient-norm clip of each optimiser (ResFiT 1.0).
    pub max_grad_norm: f32,
    /// Replay capacity in transitions (ResFiT 300k).
    pub buffer_size: usize,
    /// Training budget in env steps, summed over envs (ResFiT runs 0.3–0.5M).
    pub total_env_steps: u64,
    /// Evaluate every this many env steps (0: only at the start and the end).
    pub eval_every: u64,
    /// Held-out evaluation seeds.
    pub eval_seeds: Vec<u64>,
    /// Observation normalisation (running statistics, frozen at evaluation).
    pub obs_norm: ObsNormConfig,
}

impl Default for Td3Config {
    fn default() -> Self {
        Self {
            seed: 0,
            alpha: 0.1,
            exec_horizon: 8,
            actor_hidden: vec![256, 256],
            critic_hidden: vec![256, 256],
            layer_norm: true,
            num_q: 10,
            num_min_q: 2,
            n_step: 3,
            utd: 4,
            batch_size: 256,
            gamma: 0.99,
            tau: 0.005,
            exploration_std: 0.05,
            target_noise_std: 0.05,
            target_noise_clip: 0.3,
            warmup_noise_std: 0.2,
            learning_starts: 10_000,
            critic_warmup: 10_000,
            offline_fraction: 0.5,
            actor_lr: 1e-6,
            critic_lr: 1e-4,
            adam_eps: 1e-8,
            max_grad_norm: 1.0,
            buffer_size: 300_000,
            total_env_steps: 500_000,
            eval_every: 50_000,
            eval_seeds: (0..100).map(|s| 1_000_000 + s).collect(),
            obs_norm: ObsNormConfig::Running,
        }
    }
}

impl Td3Config {
    /// Checks every value's range.
    ///
    /// Errors: the first value out of range ([`OffPolicyError::InvalidConfig`](crate::OffPolicyError)).
    pub fn validate(&self) -> Result<()> {
        let pos = |k: &'static str, v: f64| {
            if v > 0.0 && v.is_finite() {
                Ok(())
            } else {
                Err(invalid(k, format!("must be > 0, got {v}")))
            }
        };
        if !(self.alpha > 0.0 && self.alpha <= 1.0) {
            return Err(invalid(
                "alpha",
                format!("must lie in (0, 1], got {}", self.alpha),
            ));
        }
        if self.exec_horizon == 0 {
            return Err(invalid("exec_horizon", "must be ≥ 1"));
        }
        if self.num_q == 0 || self.num_min_q == 0 || self.num_min_q > self.num_q {
            return Err(invalid(
                "num_min_q",
                format!(
                    "need 1 ≤ num_min_q ≤ num_q, got {} of {}",
                    self.num_min_q, self.num_q
                ),
            ));
        }
        for (k, v) in [
            ("n_step", self.n_step),
            ("utd", self.utd),
            ("batch_size", self.batch_size),
            ("buffer_size", self.buffer_size),
        ] {
            if v == 0 {
                return Err(invalid(k, "must be ≥ 1"));
            }
        }
        if !(self.gamma > 0.0 && self.gamma <= 1.0) {
            return Err(invalid(
                "gamma",
                format!("must lie in (0, 1], got {}", self.gamma),
            ));
        }
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            return Err(invalid(
                "tau",
                format!("must lie in (0, 1], got {}", self.tau),
            ));
        }
        if !(0.0..=1.0).contains(&self.offline_fraction) {
            return Err(invalid(
                "offline_fraction",
                format!("must lie in [0, 1], got {}", self.offline_fraction),
            ));
        }
        for (k, v) in [
            ("exploration_std", self.exploration_std),
            ("target_noise_std", self.target_noise_std),
            ("target_noise_clip", self.target_noise_clip),
            ("warmup_noise_std", self.warmup_noise_std),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(invalid(k, format!("must be ≥ 0, got {v}")));
            }
        }
        pos("actor_lr", self.actor_lr)?;
        pos("critic_lr", self.critic_lr)?;
        pos("adam_eps", self.adam_eps)?;
        pos("max_grad_norm", self.max_grad_norm as f64)?;
        if self.eval_seeds.is_empty() {
            return Err(invalid("eval_seeds", "need at least one evaluation seed"));
        }
        Ok(())
    }
}

/// The residual `u = clip((a_demo − a_base) / α, −1, 1)` that reproduces a demonstrated
/// action on top of the base action, in the residual's range: how a demonstration's step is
/// labelled for the demo buffer. Where the demo is farther from the base than `α` can reach
/// the label saturates at ±1 (the closest correction the residual can make), element-wise.
pub fn demo_residual(demo_action: &[f32], base_action: &[f32], alpha: f32) -> Result<Vec<f32>> {
    check_len(
        "demo action vs base action",
        base_action.len(),
        demo_action.len(),
    )?;
    resdock_residual::check_finite("demo action", demo_action)?;
    resdock_residual::check_finite("base action", base_action)?;
    Ok(demo_action
        .iter()
        .zip(base_action)
        .map(|(a, b)| ((a - b) / alpha).clamp(-1.0, 1.0))
        .collect())
}

/// The trained TD3 residual: the deterministic actor `u = tanh(π(ô, a_base))` and its frozen
/// observation normaliser — what evaluation needs.
#[derive(Debug, Clone, PartialEq)]
pub struct Td3Agent {
    obs_dim: usize,
    action_dim: usize,
    actor: DenseMlp,
    normalizer: ObsNormalizer,
}

impl Td3Agent {
    /// A fresh agent: orthogonal hidden layers (gain √2), the output layer at zero (ResFiT),
    /// so the residual is exactly 0 until the actor moves.
    pub fn new(
        cfg: &Td3Config,
        obs_dim: usize,
        action_dim: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        let actor = DenseMlp::new(
            obs_dim + action_dim,
            &cfg.actor_hidden,
            action_dim,
            std::f64::consts::SQRT_2,
            0.0,
            cfg.layer_norm,
            rng,
        );
        Ok(Self {
            obs_dim,
            action_dim,
            actor,
            normalizer: ObsNormalizer::new(&cfg.obs_norm, obs_dim)?,
        })
    }

    /// The actor network (pre-tanh output).
    pub fn actor(&self) -> &DenseMlp {
        &self.actor
    }

    /// The actor network, mutable.
    pub fn actor_mut(&mut self) -> &mut DenseMlp {
        &mut self.actor
    }

    /// The observation normaliser, mutable.
    pub fn normalizer_mut(&mut self) -> &mut ObsNormalizer {
        &mut self.normalizer
    }

    pub(crate) fn normalizer_ref(&self) -> &ObsNormalizer {
        &self.normalizer
    }

    /// `D_o`.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    pub(crate) fn action_dim_of(&self) -> usize {
        self.action_dim
    }

    pub(crate) fn from_parts(
        obs_dim: usize,
        action_dim: usize,
        actor: DenseMlp,
        normalizer: ObsNormalizer,
    ) -> Self {
        Self {
            obs_dim,
            action_dim,
            actor,
            normalizer,
        }
    }

    /// `u = tanh(π([ô, a_base]))` for `n` rows of the actor input `x = [ô, a_base]`.
    fn act_rows(&self, x: &[f32], n: usize, tape: &mut Tape) -> Vec<f32> {
        self.actor
            .forward(x, n, tape)
            .iter()
            .map(|z| z.tanh())
            .collect()
    }
}

impl ResidualActor for Td3Agent {
    fn mode(&self) -> ResidualMode {
        ResidualMode::PerStep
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
        resdock_residual::check_len("normalised observations", n * self.obs_dim, obs_norm.len())?;
        resdock_residual::check_len("base actions", n * self.action_dim, base.len())?;
        let x = concat_rows(&[(obs_norm, self.obs_dim), (base, self.action_dim)], n);
        Ok(self.act_rows(&x, n, &mut Tape::default()))
    }
}

/// Row-wise concatenation of `[n, d_k]` blocks into `[n, Σ d_k]`.
fn concat_rows(blocks: &[(&[f32], usize)], n: usize) -> Vec<f32> {
    let w: usize = blocks.iter().map(|b| b.1).sum();
    let mut out = Vec::with_capacity(n * w);
    for r in 0..n {
        for (b, d) in blocks {
            out.extend_from_slice(&b[r * d..(r + 1) * d]);
        }
    }
    out
}

/// One point of the evaluation curve (Fig. 4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalPoint {
    /// Env steps consumed when the evaluation ran.
    pub env_steps: u64,
    /// Gradient steps taken by then.
    pub gradient_steps: u64,
    /// The evaluation.
    pub report: EvalReport,
}

/// What a training run measured between two progress calls.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Td3Metrics {
    /// Env steps consumed.
    pub env_steps: u64,
    /// Gradient steps taken.
    pub gradient_steps: u64,
    /// Mean critic loss `Σ_k mean (Q_k − y)²` over the interval's gradient steps.
    pub critic_loss: f64,
    /// Mean of the ensemble-mean `Q(s, π(s))` over the interval's actor steps (NaN before
    /// the actor moves).
    pub actor_q: f64,
    /// Mean `|u|` of the executed residuals.
    pub mean_abs_residual: f64,
    /// Episodes that ended in the interval, and their success fraction.
    pub episodes: usize,
    /// Success fraction of those episodes (NaN if none ended).
    pub train_success_rate: f64,
    /// Env steps per second over the interval (wall clock).
    pub sps: f64,
}

/// What [`train_td3`] returns.
#[derive(Debug)]
pub struct Td3Report {
    /// Env steps consumed.
    pub env_steps: u64,
    /// Gradient steps taken.
    pub gradient_steps: u64,
    /// Evaluations in order (the first at the start, the last at the end).
    pub evals: Vec<EvalPoint>,
    /// The trained agent.
    pub agent: Td3Agent,
    /// Wall-clock seconds.
    pub wall_seconds: f64,
}

/// A progress callback, called with the metrics of each logging interval.
pub type Td3ProgressFn<'a> = Box<dyn FnMut(&Td3Metrics) + 'a>;

/// Side channels of [`train_td3`].
#[derive(Default)]
pub struct Td3Options<'a> {
    /// Demonstration transitions (labelled with [`demo_residual`]) that fill
    /// `offline_fraction` of every minibatch; `None`: every row is online.
    pub demos: Option<&'a ReplayBuffer>,
    /// Called about every `eval_every / 10` env steps (at least every vector step).
    pub progress: Option<Td3ProgressFn<'a>>,
}

const ENV_SALT: u64 = 0x7D3E_4E17;
const RNG_SALT: u64 = 0x7D3A_C7ED;

/// The TD3 learner's state: actor, critic ensemble, their targets and optimisers, and the
/// replay buffer. [`train_td3`] drives it; a benchmark or a custom loop can too.
pub struct Td3Learner {
    cfg: Td3Config,
    agent: Td3Agent,
    actor_target: DenseMlp,
    critics: Vec<DenseMlp>,
    critic_targets: Vec<DenseMlp>,
    actor_adam: FlatAdam,
    critic_adam: FlatAdam,
    replay: ReplayBuffer,
    gradient_steps: u64,
    batch: Batch,
    tapes: Vec<Tape>,
    actor_tape: Tape,
    grads: Vec<Vec<LayerGrad>>,
    actor_grads: Vec<LayerGrad>,
}

/// The mean losses of one gradient step.
struct StepLosses {
    critic: f64,
    actor_q: Option<f64>,
}

impl Td3Learner {
    /// A fresh learner for `obs_dim`-dimensional observations and `action_dim`-dimensional
    /// actions, its networks drawn from `rng` (actor first, then the critic heads).
    pub fn new(cfg: &Td3Config, d_o: usize, d_a: usize, rng: &mut ChaCha8Rng) -> Result<Self> {
        let agent = Td3Agent::new(cfg, d_o, d_a, rng)?;
        let critics: Vec<DenseMlp> = (0..cfg.num_q)
            .map(|_| {
                DenseMlp::new(
                    d_o + 2 * d_a,
                    &cfg.critic_hidden,
                    1,
                    std::f64::consts::SQRT_2,
                    1.0,
                    cfg.layer_norm,
                    rng,
                )
            })
            .collect();
        let critic_lens: Vec<usize> = critics.iter().flat_map(DenseMlp::param_lens).collect();
        Ok(Self {
            actor_target: agent.actor.clone(),
            actor_adam: FlatAdam::new(&agent.actor.param_lens(), cfg.adam_eps),
            critic_adam: FlatAdam::new(&critic_lens, cfg.adam_eps),
            critic_targets: critics.clone(),
            critics,
            agent,
            replay: ReplayBuffer::new(d_o, d_a, cfg.buffer_size)?,
            gradient_steps: 0,
            batch: Batch::default(),
            tapes: (0..cfg.num_q).map(|_| Tape::default()).collect(),
            actor_tape: Tape::default(),
            grads: vec![Vec::new(); cfg.num_q],
            actor_grads: Vec::new(),
            cfg: cfg.clone(),
        })
    }

    /// The regression targets of the minibatch in `self.batch` (`on_next`: its normalised
    /// next observations): `y = R + d · min_{k ∈ K} Q'_k(s', clip(π'(s') + clip(ε, ±c), ±1))`
    /// over `num_min_q` heads `K` drawn without replacement; returns `y` and `K`.
    fn targets(&mut self, on_next: &[f32], rng: &mut ChaCha8Rng) -> (Vec<f32>, Vec<usize>) {
        let cfg = &self.cfg;
        let (d_o, d_a) = (self.agent.obs_dim, self.agent.action_dim);
        let (bt, b) = (&self.batch, self.batch.len);
        let x_next = concat_rows(&[(on_next, d_o), (&bt.next_base, d_a)], b);
        let mut u_next: Vec<f32> = self
            .actor_target
            .forward(&x_next, b, &mut self.actor_tape)
            .iter()
            .map(|z| z.tanh())
            .collect();
        for u in &mut u_next {
            let e: f32 = rng.sample::<f32, _>(StandardNormal) * cfg.target_noise_std;
            *u = (*u + e.clamp(-cfg.target_noise_clip, cfg.target_noise_clip)).clamp(-1.0, 1.0);
        }
        let q_in_next = concat_rows(&[(on_next, d_o), (&bt.next_base, d_a), (&u_next, d_a)], b);
        let heads = sample_indices(rng, cfg.num_q, cfg.num_min_q).into_vec();
        let mut q_next = vec![f32::INFINITY; b];
        for &h in &heads {
            let q = self.critic_targets[h].forward(&q_in_next, b, &mut self.tapes[h]);
            q_next.iter_mut().zip(q).for_each(|(m, &v)| *m = m.min(v));
        }
        let y = (0..b)
            .map(|r| bt.reward[r] + bt.discount[r] * q_next[r])
            .collect();
        (y, heads)
    }

    /// The replay buffer, mutable (to fill it).
    pub fn replay_mut(&mut self) -> &mut ReplayBuffer {
        &mut self.replay
    }

    /// The agent being trained.
    pub fn agent(&self) -> &Td3Agent {
        &self.agent
    }

    /// Gradient steps taken.
    pub fn gradient_steps(&self) -> u64 {
        self.gradient_steps
    }

    /// One gradient step on a minibatch from the replay buffer (and `demos`): returns the
    /// critic loss and, when `actor`, the ensemble-mean `Q(s, π(s))` of the actor step.
    ///
    /// Errors: an empty replay buffer, a diverged loss.
    pub fn gradient_step(
        &mut self,
        demos: Option<&ReplayBuffer>,
        actor: bool,
        rng: &mut ChaCha8Rng,
    ) -> Result<(f64, Option<f64>)> {
        let l = self.step(demos, actor, rng)?;
        Ok((l.critic, l.actor_q))
    }

    /// One gradient step: the critic ensemble toward the n-step target, then (when `actor`)
    /// the actor up the ensemble mean, then the targets.
    fn step(
        &mut self,
        demos: Option<&ReplayBuffer>,
        actor: bool,
        rng: &mut ChaCha8Rng,
    ) -> Result<StepLosses> {
        let (d_o, d_a) = (self.agent.obs_dim, self.agent.action_dim);
        let b = self.cfg.batch_size;
        let offline = match demos {
            Some(d) if !d.is_empty() => {
                ((b as f32 * self.cfg.offline_fraction).round() as usize).min(b)
            }
            _ => 0,
        };
        self.replay.sample_mixed(
            b - offline,
            demos.map(|d| (d, offline)),
            rng,
            &mut self.batch,
        )?;
        let bt = &self.batch;
        let mut on = vec![0f32; b * d_o];
        let mut on_next = vec![0f32; b * d_o];
        self.agent.normalizer.normalize(&bt.obs, &mut on)?;
        self.agent
            .normalizer
            .normalize(&bt.next_obs, &mut on_next)?;
        let (y, _) = self.targets(&on_next, rng);
        let (cfg, bt) = (&self.cfg, &self.batch);
        // Critic: Σ_k mean_b (Q_k − y)².
        let q_in = concat_rows(&[(&on, d_o), (&bt.base, d_a), (&bt.residual, d_a)], b);
        let mut critic_loss = 0f64;
        for k in 0..cfg.num_q {
            let q = self.critics[k].forward(&q_in, b, &mut self.tapes[k]);
            let d: Vec<f32> = q
                .iter()
                .zip(&y)
                .map(|(q, y)| 2.0 * (q - y) / b as f32)
                .collect();
            critic_loss += q
                .iter()
                .zip(&y)
                .map(|(q, y)| ((q - y) as f64).powi(2))
                .sum::<f64>()
                / b as f64;
            self.critics[k].backward(&mut self.tapes[k], &d, &mut self.grads[k]);
        }
        {
            let mut params: Vec<&mut [f32]> = self
                .critics
                .iter_mut()
                .flat_map(DenseMlp::params_mut)
                .collect();
            let grads: Vec<&[f32]> = self.grads.iter().flat_map(|g| grad_slices(g)).collect();
            self.critic_adam
                .step(&mut params, &grads, cfg.critic_lr, cfg.max_grad_norm)?;
        }
        // Actor: maximise the ensemble mean of Q(s, π(s)).
        let mut actor_q = None;
        if actor {
            let x = concat_rows(&[(&on, d_o), (&bt.base, d_a)], b);
            let u = self.agent.act_rows(&x, b, &mut self.actor_tape);
            let q_in_pi = concat_rows(&[(&on, d_o), (&bt.base, d_a), (&u, d_a)], b);
            let w = d_o + 2 * d_a;
            let mut du = vec![0f32; b * d_a];
            let mut q_sum = 0f64;
            let d_out = vec![-1.0 / (cfg.num_q * b) as f32; b];
            let mut d_in = Vec::new();
            for k in 0..cfg.num_q {
                let q = self.critics[k].forward(&q_in_pi, b, &mut self.tapes[k]);
                q_sum += q.iter().map(|&v| v as f64).sum::<f64>();
                self.critics[k].backward_to_input(
                    &mut self.tapes[k],
                    &d_out,
                    &mut self.grads[k],
                    Some(&mut d_in),
                );
                for r in 0..b {
                    for j in 0..d_a {
                        du[r * d_a + j] += d_in[r * w + d_o + d_a + j];
                    }
                }
            }
            let dz: Vec<f32> = du.iter().zip(&u).map(|(g, u)| g * (1.0 - u * u)).collect();
            self.agent
                .actor
                .backward(&mut self.actor_tape, &dz, &mut self.actor_grads);
            let mut params = self.agent.actor.params_mut();
            let grads = grad_slices(&self.actor_grads);
            self.actor_adam
                .step(&mut params, &grads, cfg.actor_lr, cfg.max_grad_norm)?;
            self.actor_target.soft_update(&self.agent.actor, cfg.tau);
            actor_q = Some(q_sum / (cfg.num_q * b) as f64);
        }
        for (t, c) in self.critic_targets.iter_mut().zip(&self.critics) {
            t.soft_update(c, cfg.tau);
        }
        self.gradient_steps += 1;
        if !critic_loss.is_finite() {
            return Err(crate::OffPolicyError::NonFinite {
                what: "critic loss",
                index: 0,
                value: critic_loss,
            });
        }
        Ok(StepLosses {
            critic: critic_loss,
            actor_q,
        })
    }
}

/// Trains a per-step TD3 residual on `venv` on top of the frozen `base` and evaluates it on
/// `cfg.eval_seeds` at 0, every `cfg.eval_every` env steps and at the end, through the shared
/// composition ([`ComposedPolicy`]) and evaluation.
///
/// Seeding: the networks from `derive_seed(seed, 0)`; exploration and minibatches from one
/// ChaCha8 stream `derive_seed(seed ^ RNG_SALT, 0)`; the envs are reset with
/// `derive_seed(seed ^ ENV_SALT, k)` before the `k`-th stretch of collection (after each
/// evaluation: an evaluation leaves the envs mid-episode, so the n-step windows of the cut
/// episodes are dropped). The same seed gives the same run bit for bit.
///
/// Errors: an invalid config, dimensions that do not match the env, failures of the env or
/// the base policy, a diverged critic.
pub fn train_td3<V: VecEnv + ?Sized>(
    cfg: &Td3Config,
    venv: &mut V,
    base: &mut dyn ChunkPolicy,
    mut opts: Td3Options<'_>,
) -> Result<Td3Report>
where
    V::Metrics: EpisodeLabel,
{
    cfg.validate()?;
    let t0 = Instant::now();
    let n = venv.num_envs();
    let (d_o, d_a) = (venv.observation_space().dim(), venv.action_space().dim());
    let space: BoxSpace = venv.action_space().clone();
    check_len(
        "base policy action dim vs action space",
        d_a,
        base.chunk_spec().action_dim,
    )?;
    let mut init_rng = ChaCha8Rng::seed_from_u64(derive_seed(cfg.seed, 0));
    let mut learner = Td3Learner::new(cfg, d_o, d_a, &mut init_rng)?;
    let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(cfg.seed ^ RNG_SALT, 0));
    let mut rh = RecedingHorizon::new(base.chunk_spec(), cfg.exec_horizon, n)?;
    let mut nstep = NStep::new(n, cfg.n_step, cfg.gamma)?;
    let mut evals = Vec::new();
    let evaluate_now = |learner: &Td3Learner,
                        base: &mut dyn ChunkPolicy,
                        venv: &mut V,
                        env_steps: u64|
     -> Result<EvalPoint> {
        let mut pol = ComposedPolicy::new(
            Some(&learner.agent as &dyn ResidualActor),
            Some(base),
            cfg.alpha,
            cfg.exec_horizon,
            &space,
            n,
        )?;
        Ok(EvalPoint {
            env_steps,
            gradient_steps: learner.gradient_steps,
            report: evaluate(&mut pol, venv, &cfg.eval_seeds)?,
        })
    };
    evals.push(evaluate_now(&learner, base, venv, 0)?);
    let mut env_steps = 0u64;
    let mut stretch = 0u64;
    let mut next_eval = if cfg.eval_every == 0 {
        u64::MAX
    } else {
        cfg.eval_every
    };
    let log_every = (cfg.eval_every / 10).max(n as u64);
    let mut next_log = log_every;
    let mut obs = Vec::new();
    let mut need_reset = true;
    let (mut base_a, mut u, mut actions) = (
        vec![0f32; n * d_a],
        vec![0f32; n * d_a],
        vec![0f32; n * d_a],
    );
    let mut obs_norm = vec![0f32; n * d_o];
    let mut emitted: Vec<Transition> = Vec::new();
    let mut m = Td3Metrics::default();
    let (mut q_sum, mut q_n, mut c_sum, mut c_n, mut abs_sum, mut succ) =
        (0f64, 0u64, 0f64, 0u64, 0f64, 0usize);
    let mut t_log = Instant::now();
    let mut steps_log = 0u64;
    while env_steps < cfg.total_env_steps {
        if need_reset {
            obs = venv.reset(derive_seed(cfg.seed ^ ENV_SALT, stretch))?;
            rh.reset(&obs)?;
            (0..n).for_each(|e| nstep.clear(e));
            stretch += 1;
            need_reset = false;
        }
        rh.next_actions(base, &mut base_a)?;
        for e in 0..n {
            let (o, b) = (
                &obs[e * d_o..(e + 1) * d_o],
                &base_a[e * d_a..(e + 1) * d_a],
            );
            nstep.resume(e, o, b, &mut emitted)?;
        }
        learner.agent.normalizer.update(&obs)?;
        learner.agent.normalizer.normalize(&obs, &mut obs_norm)?;
        let mean = learner.agent.residual_mean(&obs_norm, &base_a, n)?;
        let std = if env_steps < cfg.learning_starts {
            cfg.warmup_noise_std
        } else {
            cfg.exploration_std
        };
        for (ui, &mi) in u.iter_mut().zip(&mean) {
            let e: f32 = rng.sample(StandardNormal);
            *ui = (mi + std * e).clamp(-1.0, 1.0);
            abs_sum += ui.abs() as f64;
        }
        compose(&base_a, &u, cfg.alpha, &space, &mut actions)?;
        let step = venv.step(&actions)?;
        for e in 0..n {
            let (o, b, uu) = (
                &obs[e * d_o..(e + 1) * d_o],
                &base_a[e * d_a..(e + 1) * d_a],
                &u[e * d_a..(e + 1) * d_a],
            );
            let r = step.rewards[e];
            match &step.episodes[e] {
                Some(ep) => {
                    m.episodes += 1;
                    succ += ep.final_info.success as usize;
                    let end = if step.terminated[e] {
                        StepEnd::Terminated {
                            final_obs: &ep.final_obs,
                        }
                    } else {
                        StepEnd::Truncated {
                            final_obs: &ep.final_obs,
                            final_base: b,
                        }
                    };
                    nstep.push(e, o, b, uu, r, end, &mut emitted)?;
                }
                None => nstep.hold(e, o, b, uu, r)?,
            }
        }
        let resets: Vec<bool> = (0..n)
            .map(|e| step.terminated[e] || step.truncated[e])
            .collect();
        rh.observe(&step.obs, &resets)?;
        obs = step.obs;
        for t in emitted.drain(..) {
            learner.replay.push(&t)?;
        }
        env_steps += n as u64;
        steps_log += n as u64;
        if env_steps >= cfg.learning_starts && !learner.replay.is_empty() {
            let actor = env_steps >= cfg.learning_starts + cfg.critic_warmup;
            for _ in 0..cfg.utd {
                let l = learner.step(opts.demos, actor, &mut rng)?;
                c_sum += l.critic;
                c_n += 1;
                if let Some(q) = l.actor_q {
                    q_sum += q;
                    q_n += 1;
                }
            }
        }
        if env_steps >= next_log || env_steps >= cfg.total_env_steps {
            m.env_steps = env_steps;
            m.gradient_steps = learner.gradient_steps;
            m.critic_loss = if c_n > 0 {
                c_sum / c_n as f64
            } else {
                f64::NAN
            };
            m.actor_q = if q_n > 0 {
                q_sum / q_n as f64
            } else {
                f64::NAN
            };
            m.mean_abs_residual = abs_sum / (steps_log as f64 * d_a as f64);
            m.train_success_rate = if m.episodes > 0 {
                succ as f64 / m.episodes as f64
            } else {
                f64::NAN
            };
            m.sps = steps_log as f64 / t_log.elapsed().as_secs_f64().max(1e-9);
            if let Some(p) = &mut opts.progress {
                p(&m);
            }
            m = Td3Metrics::default();
            (q_sum, q_n, c_sum, c_n, abs_sum, succ, steps_log) = (0.0, 0, 0.0, 0, 0.0, 0, 0);
            t_log = Instant::now();
            next_log = env_steps + log_every;
        }
        if env_steps >= next_eval && env_steps < cfg.total_env_steps {
            evals.push(evaluate_now(&learner, base, venv, env_steps)?);
            need_reset = true;
            next_eval += cfg.eval_every;
        }
    }
    evals.push(evaluate_now(&learner, base, venv, env_steps)?);
    Ok(Td3Report {
        env_steps,
        gradient_steps: learner.gradient_steps,
        evals,
        agent: learner.agent,
        wall_seconds: t0.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The demo label reproduces the demo action where α can reach it and saturates at ±1
    /// where it cannot; mismatched lengths are an error.
    #[test]
    fn demo_residual_reproduces_reachable_actions() {
        let u = demo_residual(&[0.55, -0.5, 0.0], &[0.5, 0.0, 0.02], 0.1).unwrap();
        assert!(
            (u[0] - 0.5).abs() < 1e-5 && u[1] == -1.0 && (u[2] + 0.2).abs() < 1e-5,
            "{u:?}"
        );
        let a = [0.5 + 0.1 * u[0], 0.0 + 0.1 * u[1], 0.02 + 0.1 * u[2]];
        assert!((a[0] - 0.55).abs() < 1e-6 && (a[2] - 0.0).abs() < 1e-6);
        assert!(demo_residual(&[0.0], &[0.0, 0.0], 0.1).is_err());
    }

    /// A fresh agent's residual is exactly zero (zero-initialised output layer), so the
    /// composed policy is the base policy bit for bit before the actor moves.
    #[test]
    fn a_fresh_residual_is_zero() {
        let cfg = Td3Config::default();
        let a = Td3Agent::new(&cfg, 4, 2, &mut ChaCha8Rng::seed_from_u64(1)).unwrap();
        let u = a
            .residual_mean(
                &[0.3, -2.0, 1.0, 0.5, 9.0, 1.0, -1.0, 0.0],
                &[0.1, 0.2, -0.3, 0.4],
                2,
            )
            .unwrap();
        assert_eq!(u, vec![0.0; 4]);
    }

    /// Law (TD3's clipped double-Q over an ensemble): the target bootstraps from the minimum
    /// of the *drawn* heads. Three constant target heads (5, −3, 100): each target is
    /// `R + d·min` of its drawn pair — so 5 when {5, 100} is drawn, never the minimum over
    /// all heads (−3) nor a mean — and every pair is drawn over the seeds.
    #[test]
    fn target_is_the_minimum_over_the_drawn_heads() {
        let consts = [5.0f32, -3.0, 100.0];
        let cfg = Td3Config {
            num_q: 3,
            num_min_q: 2,
            batch_size: 4,
            critic_hidden: vec![8],
            actor_hidden: vec![8],
            ..Td3Config::default()
        };
        let mut l = Td3Learner::new(&cfg, 2, 1, &mut ChaCha8Rng::seed_from_u64(4)).unwrap();
        for (k, t) in l.critic_targets.iter_mut().enumerate() {
            t.layers
                .last_mut()
                .unwrap()
                .w
                .iter_mut()
                .for_each(|w| *w = 0.0);
            t.layers.last_mut().unwrap().b[0] = consts[k];
        }
        let tr = Transition {
            obs: vec![0.1, 0.2],
            base: vec![0.0],
            residual: vec![0.5],
            reward: 1.0,
            discount: 0.5,
            next_obs: vec![0.3, 0.4],
            next_base: vec![0.1],
        };
        l.replay.push(&tr).unwrap();
        let mut seen = std::collections::BTreeSet::new();
        for seed in 0..40u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut batch = Batch::default();
            l.replay
                .sample_mixed(4, None, &mut rng, &mut batch)
                .unwrap();
            l.batch = batch;
            let (y, heads) = l.targets(&[0.3, 0.4, 0.3, 0.4, 0.3, 0.4, 0.3, 0.4], &mut rng);
            assert_eq!(heads.len(), 2);
            assert_ne!(heads[0], heads[1]);
            let want = 1.0
                + 0.5
                    * heads
                        .iter()
                        .map(|&h| consts[h])
                        .fold(f32::INFINITY, f32::min);
            assert_eq!(y, vec![want; 4], "heads {heads:?}");
            let mut pair = heads.clone();
            pair.sort();
            seen.insert(pair);
        }
        assert_eq!(seen.len(), 3, "every pair of heads is drawn: {seen:?}");
    }
}
