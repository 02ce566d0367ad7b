//! The chunk-level SAC residual with progressive exploration (Policy Decorator):
//! configuration, agent and trainer.

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use resdock_env::{derive_seed, BoxSpace, ChunkPolicy, EpisodeLabel, RecedingHorizon, VecEnv};
use resdock_residual::adam::FlatAdam;
use resdock_residual::dense::{grad_slices, DenseMlp, LayerGrad, Tape};
use resdock_residual::{
    evaluate, ComposedPolicy, ObsNormConfig, ObsNormalizer, ResidualActor, ResidualMode,
};

use crate::error::{check_len, invalid, Result};
use crate::replay::{Batch, ReplayBuffer, Transition};
use crate::td3::EvalPoint;

/// `ln(2π)`, for the Gaussian log-density of the policy.
const LN_2PI: f32 = resdock_env::LN_2PI as f32;

/// Every hyper-parameter of a chunk-level SAC residual run. Use with
/// `..SacChunkConfig::default()`.
///
/// The defaults are Policy Decorator's (`online/pi_dec_diffusion_maniskill2.py`, its
/// PegInsertionSide settings) except where marked. Counts marked *decisions* are in chunk
/// decisions summed over envs, Policy Decorator's own step unit (its env steps a whole chunk);
/// the budget and the evaluation points are in control steps, as every learner's here.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SacChunkConfig {
    /// Master seed: network init, exploration, minibatches, env seeds.
    pub seed: u64,
    /// Residual scale α: step `k` of a chunk executes `clip(a_base_k + α·u_k)` (`res_scale` 0.1).
    pub alpha: f32,
    /// `T_exec` of the base policy's receding horizon: the residual is `T_exec × D_a`.
    pub exec_horizon: usize,
    /// Hidden widths of the actor `ô → (μ, log σ)` of the chunk (3 × 256).
    pub actor_hidden: Vec<usize>,
    /// Hidden widths of each critic `[ô, a_base + α·u] → Q` (3 × 256, critic input `sum`).
    pub critic_hidden: Vec<usize>,
    /// LayerNorm on every hidden layer of actor and critics (Policy Decorator: off; DSRL: on).
    pub layer_norm: bool,
    /// Discount per decision γ (0.97).
    pub gamma: f32,
    /// Polyak rate of the target critics (0.01).
    pub tau: f32,
    /// Minibatch size (1024).
    pub batch_size: usize,
    /// Actor learning rate (`policy_lr` 1e-4).
    pub actor_lr: f64,
    /// Critic and entropy-coefficient learning rate (`q_lr` 1e-4).
    pub critic_lr: f64,
    /// Adam ε (PyTorch's 1e-8).
    pub adam_eps: f64,
    /// Gradient-norm clip of each network (50).
    pub max_grad_norm: f32,
    /// Gradient steps per decision (`utd` 0.25), taken in bursts every `training_freq`.
    pub utd: f32,
    /// Decisions collected between two bursts of gradient steps (`training_freq` 64).
    pub training_freq: u64,
    /// Decisions collected before learning starts, with uniform residuals (`learning_starts` 8000).
    pub learning_starts: u64,
    /// Progressive exploration's horizon H in decisions: each decision's residual is switched
    /// on with probability `min(decisions / H, 1)`, off it is exactly zero (`prog_explore`,
    /// 30 000 for PegInsertionSide with a diffusion base).
    pub prog_explore: u64,
    /// Added to each decision's reward (−1: Policy Decorator's shifted sparse reward).
    pub reward_shift: f32,
    /// Tune the entropy coefficient toward `target_entropy` (`autotune` on).
    pub autotune: bool,
    /// The initial (or, without `autotune`, fixed) entropy coefficient (`log α = 0`: 1).
    pub init_entropy_coef: f32,
    /// The target entropy; `None`: `−T_exec·D_a` (the dimension of the residual, as theirs).
    pub target_entropy: Option<f32>,
    /// Bounds of the actor's log σ, through a tanh (`log_std_min` −20, `LOG_STD_MAX` 2).
    pub log_std_min: f32,
    /// See `log_std_min`.
    pub log_std_max: f32,
    /// Replay capacity in decisions (theirs: the whole run).
    pub buffer_size: usize,
    /// Training budget in control steps, summed over envs.
    pub total_env_steps: u64,
    /// Evaluate every this many control steps (0: only at the start and the end).
    pub eval_every: u64,
    /// Held-out evaluation seeds.
    pub eval_seeds: Vec<u64>,
    /// Observation normalisation (theirs: none; here running statistics, frozen at
    /// evaluation, as every learner's, so one composition evaluates them all).
    pub obs_norm: ObsNormConfig,
}

impl Default for SacChunkConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            alpha: 0.1,
            exec_horizon: 8,
            actor_hidden: vec![256, 256, 256],
            critic_hidden: vec![256, 256, 256],
            layer_norm: false,
            gamma: 0.97,
            tau: 0.01,
            batch_size: 1024,
            actor_lr: 1e-4,
            critic_lr: 1e-4,
            adam_eps: 1e-8,
            max_grad_norm: 50.0,
            utd: 0.25,
            training_freq: 64,
            learning_starts: 8_000,
            prog_explore: 30_000,
            reward_shift: -1.0,
            autotune: true,
            init_entropy_coef: 1.0,
            target_entropy: None,
            log_std_min: -20.0,
            log_std_max: 2.0,
            buffer_size: 1_000_000,
            total_env_steps: 500_000,
            eval_every: 50_000,
            eval_seeds: (0..100).map(|s| 1_000_000 + s).collect(),
            obs_norm: ObsNormConfig::Running,
        }
    }
}

impl SacChunkConfig {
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
        let unit = |k: &'static str, v: f32| {
            if v > 0.0 && v <= 1.0 {
                Ok(())
            } else {
                Err(invalid(k, format!("must lie in (0, 1], got {v}")))
            }
        };
        unit("alpha", self.alpha)?;
        unit("gamma", self.gamma)?;
        unit("tau", self.tau)?;
        for (k, v) in [
            ("exec_horizon", self.exec_horizon as u64),
            ("batch_size", self.batch_size as u64),
            ("buffer_size", self.buffer_size as u64),
            ("training_freq", self.training_freq),
            ("prog_explore", self.prog_explore),
        ] {
            if v == 0 {
                return Err(invalid(k, "must be ≥ 1"));
            }
        }
        pos("utd", self.utd as f64)?;
        if (self.training_freq as f32 * self.utd).round() < 1.0 {
            return Err(invalid(
                "utd",
                format!(
                    "training_freq × utd = {} gives no gradient step per burst",
                    self.training_freq as f32 * self.utd
                ),
            ));
        }
        pos("actor_lr", self.actor_lr)?;
        pos("critic_lr", self.critic_lr)?;
        pos("adam_eps", self.adam_eps)?;
        pos("max_grad_norm", self.max_grad_norm as f64)?;
        pos("init_entropy_coef", self.init_entropy_coef as f64)?;
        if !self.reward_shift.is_finite() {
            return Err(invalid("reward_shift", "must be finite"));
        }
        if let Some(t) = self.target_entropy {
            if !t.is_finite() {
                return Err(invalid("target_entropy", "must be finite"));
            }
        }
        if !(self.log_std_min.is_finite()
            && self.log_std_max.is_finite()
            && self.log_std_min < self.log_std_max)
        {
            return Err(invalid(
                "log_std_min",
                format!(
                    "need finite log_std_min < log_std_max, got {} and {}",
                    self.log_std_min, self.log_std_max
                ),
            ));
        }
        if self.eval_seeds.is_empty() {
            return Err(invalid("eval_seeds", "need at least one evaluation seed"));
        }
        Ok(())
    }

    /// The probability that a decision's residual is switched on after `decisions` decisions
    /// (progressive exploration): `min(decisions / H, 1)`.
    pub fn residual_on_probability(&self, decisions: u64) -> f64 {
        (decisions as f64 / self.prog_explore as f64).min(1.0)
    }
}

/// The trained chunk residual: the actor's deterministic chunk `u = tanh(μ(ô))` and its
/// frozen observation normaliser — what evaluation needs.
#[derive(Debug, Clone, PartialEq)]
pub struct SacChunkAgent {
    obs_dim: usize,
    action_dim: usize,
    steps: usize,
    log_std: (f32, f32),
    actor: DenseMlp,
    normalizer: ObsNormalizer,
}

impl SacChunkAgent {
    /// A fresh agent: orthogonal hidden layers (gain √2), the output layer (μ and log σ) with
    /// gain 0.01 (Policy Decorator's `layer_init(std=0.01)`), zero biases.
    pub fn new(
        cfg: &SacChunkConfig,
        obs_dim: usize,
        action_dim: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        let w = cfg.exec_horizon * action_dim;
        let actor = DenseMlp::new(
            obs_dim,
            &cfg.actor_hidden,
            2 * w,
            std::f64::consts::SQRT_2,
            0.01,
            cfg.layer_norm,
            rng,
        );
        Ok(Self::from_parts(
            cfg,
            obs_dim,
            action_dim,
            actor,
            ObsNormalizer::new(&cfg.obs_norm, obs_dim)?,
        ))
    }

    pub(crate) fn from_parts(
        cfg: &SacChunkConfig,
        obs_dim: usize,
        action_dim: usize,
        actor: DenseMlp,
        normalizer: ObsNormalizer,
    ) -> Self {
        Self {
            obs_dim,
            action_dim,
            steps: cfg.exec_horizon,
            log_std: (cfg.log_std_min, cfg.log_std_max),
            actor,
            normalizer,
        }
    }

    /// The actor network: `2·T_exec·D_a` outputs per row, μ first, then the raw log σ.
    pub fn actor(&self) -> &DenseMlp {
        &self.actor
    }

    /// The actor network, mutable.
    pub fn actor_mut(&mut self) -> &mut DenseMlp {
        &mut self.actor
    }

    /// The observation normaliser.
    pub fn normalizer_ref(&self) -> &ObsNormalizer {
        &self.normalizer
    }

    /// The observation normaliser, mutable.
    pub fn normalizer_mut(&mut self) -> &mut ObsNormalizer {
        &mut self.normalizer
    }

    /// `D_o`.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// `T_exec·D_a`: the width of one chunk residual.
    pub fn chunk_width(&self) -> usize {
        self.steps * self.action_dim
    }

    /// The deterministic chunk `tanh(μ)` for `n` normalised observations.
    pub(crate) fn mean_rows(&self, on: &[f32], n: usize, tape: &mut Tape) -> Vec<f32> {
        let w = self.chunk_width();
        let out = self.actor.forward(on, n, tape);
        out.chunks_exact(2 * w)
            .flat_map(|r| r[..w].iter().map(|z| z.tanh()))
            .collect()
    }

    /// A reparameterised draw for `n` normalised observations: the actor's forward pass
    /// (kept in `tape`) and, per row, `ε`, `u = tanh(μ + σ ε)`, `log σ`, `log π(u)`.
    pub(crate) fn sample_rows(
        &self,
        on: &[f32],
        n: usize,
        tape: &mut Tape,
        rng: &mut ChaCha8Rng,
    ) -> Draw {
        let w = self.chunk_width();
        let (lo, hi) = self.log_std;
        let out = self.actor.forward(on, n, tape);
        let mut d = Draw {
            eps: Vec::with_capacity(n * w),
            u: Vec::with_capacity(n * w),
            log_std: Vec::with_capacity(n * w),
            raw_tanh: Vec::with_capacity(n * w),
            log_pi: Vec::with_capacity(n),
        };
        for row in out.chunks_exact(2 * w) {
            let mut lp = 0f32;
            for j in 0..w {
                let t = row[w + j].tanh();
                let ls = lo + 0.5 * (hi - lo) * (t + 1.0);
                let e: f32 = rng.sample(StandardNormal);
                let u = (row[j] + ls.exp() * e).tanh();
                lp += -0.5 * e * e - ls - 0.5 * LN_2PI - (1.0 - u * u + 1e-6).ln();
                d.eps.push(e);
                d.u.push(u);
                d.log_std.push(ls);
                d.raw_tanh.push(t);
            }
            d.log_pi.push(lp);
        }
        d
    }
}

/// One reparameterised draw of a batch of chunks ([`SacChunkAgent::sample_rows`]).
pub(crate) struct Draw {
    eps: Vec<f32>,
    pub(crate) u: Vec<f32>,
    log_std: Vec<f32>,
    raw_tanh: Vec<f32>,
    log_pi: Vec<f32>,
}

impl ResidualActor for SacChunkAgent {
    fn mode(&self) -> ResidualMode {
        ResidualMode::ChunkLevel
    }
    fn action_dim(&self) -> usize {
        self.action_dim
    }
    fn normalizer(&self) -> &ObsNormalizer {
        &self.normalizer
    }
    fn residual_steps(&self) -> usize {
        self.steps
    }
    fn residual_mean(
        &self,
        obs_norm: &[f32],
        base: &[f32],
        n: usize,
    ) -> resdock_residual::Result<Vec<f32>> {
        resdock_residual::check_len("normalised observations", n * self.obs_dim, obs_norm.len())?;
        resdock_residual::check_len("executed base chunks", n * self.chunk_width(), base.len())?;
        Ok(self.mean_rows(obs_norm, n, &mut Tape::default()))
    }
}

/// What a chunk-SAC run measured between two progress calls.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SacChunkMetrics {
    /// Control steps consumed.
    pub env_steps: u64,
    /// Chunk decisions taken (summed over envs).
    pub decisions: u64,
    /// Gradient steps taken.
    pub gradient_steps: u64,
    /// Mean critic loss `Σ_i mean (Q_i − y)²` over the interval's gradient steps.
    pub critic_loss: f64,
    /// Mean `min_i Q_i(s, π(s))` of the interval's actor steps (NaN before learning).
    pub actor_q: f64,
    /// The entropy coefficient at the end of the interval.
    pub entropy_coef: f64,
    /// Mean `|u|` of the executed residual entries (zero where progressive exploration kept
    /// the residual off).
    pub mean_abs_residual: f64,
    /// Fraction of the interval's decisions whose residual was on.
    pub residual_on: f64,
    /// Episodes that ended in the interval.
    pub episodes: usize,
    /// Success fraction of those episodes (NaN if none ended).
    pub train_success_rate: f64,
    /// Control steps per second over the interval (wall clock).
    pub sps: f64,
}

/// What [`train_sac_chunk`] returns.
#[derive(Debug)]
pub struct SacChunkReport {
    /// Control steps consumed.
    pub env_steps: u64,
    /// Chunk decisions taken.
    pub decisions: u64,
    /// Gradient steps taken.
    pub gradient_steps: u64,
    /// Evaluations in order (the first at the start, the last at the end).
    pub evals: Vec<EvalPoint>,
    /// The trained agent.
    pub agent: SacChunkAgent,
    /// Wall-clock seconds.
    pub wall_seconds: f64,
}

/// A progress callback, called with the metrics of each logging interval.
pub type SacChunkProgressFn<'a> = Box<dyn FnMut(&SacChunkMetrics) + 'a>;

/// Side channels of [`train_sac_chunk`].
#[derive(Default)]
pub struct SacChunkOptions<'a> {
    /// Called about every `eval_every / 10` control steps (at least every vector step).
    pub progress: Option<SacChunkProgressFn<'a>>,
}

const ENV_SALT: u64 = 0x5AC0_E417;
const RNG_SALT: u64 = 0x5AC0_C7ED;

/// The chunk-SAC learner's state: actor, twin critics, their targets, the optimisers, the
/// entropy coefficient and the replay buffer of chunk transitions (a transition's "action"
/// fields are chunks: `base` the executed base chunk, `residual` the chunk residual).
pub struct SacChunkLearner {
    cfg: SacChunkConfig,
    pub(crate) agent: SacChunkAgent,
    critics: [DenseMlp; 2],
    critic_targets: [DenseMlp; 2],
    actor_adam: FlatAdam,
    critic_adam: [FlatAdam; 2],
    log_entropy_coef: Vec<f32>,
    entropy_adam: FlatAdam,
    target_entropy: f32,
    pub(crate) replay: ReplayBuffer,
    gradient_steps: u64,
    batch: Batch,
    tapes: [Tape; 2],
    actor_tape: Tape,
    grads: [Vec<LayerGrad>; 2],
    actor_grads: Vec<LayerGrad>,
}

/// Row-wise `base + α·u` (the critic's action input, `sum`).
fn executed(base: &[f32], u: &[f32], alpha: f32) -> Vec<f32> {
    base.iter().zip(u).map(|(b, u)| b + alpha * u).collect()
}

/// Row-wise concatenation of `[n, d_o]` and `[n, w]` into `[n, d_o + w]`.
fn concat2(a: &[f32], da: usize, b: &[f32], db: usize, n: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(n * (da + db));
    for r in 0..n {
        out.extend_from_slice(&a[r * da..(r + 1) * da]);
        out.extend_from_slice(&b[r * db..(r + 1) * db]);
    }
    out
}

impl SacChunkLearner {
    /// A fresh learner for `d_o`-dimensional observations and `d_a`-dimensional actions, its
    /// networks drawn from `rng` (actor first, then the two critics).
    pub fn new(cfg: &SacChunkConfig, d_o: usize, d_a: usize, rng: &mut ChaCha8Rng) -> Result<Self> {
        cfg.validate()?;
        let agent = SacChunkAgent::new(cfg, d_o, d_a, rng)?;
        let w = agent.chunk_width();
        let critic = |rng: &mut ChaCha8Rng| {
            DenseMlp::new(
                d_o + w,
                &cfg.critic_hidden,
                1,
                std::f64::consts::SQRT_2,
                0.01,
                cfg.layer_norm,
                rng,
            )
        };
        let critics = [critic(rng), critic(rng)];
        let lens = critics[0].param_lens();
        Ok(Self {
            actor_adam: FlatAdam::new(&agent.actor.param_lens(), cfg.adam_eps),
            critic_adam: [
                FlatAdam::new(&lens, cfg.adam_eps),
                FlatAdam::new(&lens, cfg.adam_eps),
            ],
            critic_targets: critics.clone(),
            critics,
            log_entropy_coef: vec![cfg.init_entropy_coef.ln()],
            entropy_adam: FlatAdam::new(&[1], cfg.adam_eps),
            target_entropy: cfg.target_entropy.unwrap_or(-(w as f32)),
            replay: ReplayBuffer::new(d_o, w, cfg.buffer_size)?,
            gradient_steps: 0,
            batch: Batch::default(),
            tapes: [Tape::default(), Tape::default()],
            actor_tape: Tape::default(),
            grads: [Vec::new(), Vec::new()],
            actor_grads: Vec::new(),
            agent,
            cfg: cfg.clone(),
        })
    }

    /// The agent being trained.
    pub fn agent(&self) -> &SacChunkAgent {
        &self.agent
    }

    /// The replay buffer of chunk transitions.
    pub fn replay(&self) -> &ReplayBuffer {
        &self.replay
    }

    /// The replay buffer, mutable (to fill it).
    pub fn replay_mut(&mut self) -> &mut ReplayBuffer {
        &mut self.replay
    }

    /// Gradient steps taken.
    pub fn gradient_steps(&self) -> u64 {
        self.gradient_steps
    }

    /// The entropy coefficient `exp(log α)`.
    pub fn entropy_coef(&self) -> f32 {
        self.log_entropy_coef[0].exp()
    }

    /// `min(Q_1, Q_2)` of the given critics at `[ô, a]` rows, and which head was the minimum.
    fn min_q(
        nets: &[DenseMlp; 2],
        tapes: &mut [Tape; 2],
        x: &[f32],
        b: usize,
    ) -> (Vec<f32>, Vec<usize>) {
        let q0 = nets[0].forward(x, b, &mut tapes[0]).to_vec();
        let q1 = nets[1].forward(x, b, &mut tapes[1]);
        q0.iter()
            .zip(q1)
            .map(|(&a, &c)| if c < a { (c, 1) } else { (a, 0) })
            .unzip()
    }

    /// The actor's loss `L = mean_b [α_ent log π(u|s) − min_i Q_i(s, a_base + α u)]` with `u`
    /// reparameterised (ε from `rng`) at normalised observations `on` and executed base chunks
    /// `base`; its gradient goes to `self.actor_grads`. Returns `L` and the mean `min Q`.
    fn actor_loss_grad(
        &mut self,
        on: &[f32],
        base: &[f32],
        ent: f32,
        rng: &mut ChaCha8Rng,
    ) -> (f64, f64) {
        let (d_o, w) = (self.agent.obs_dim, self.agent.chunk_width());
        let b = on.len() / d_o;
        let alpha_res = self.cfg.alpha;
        let draw = self.agent.sample_rows(on, b, &mut self.actor_tape, rng);
        let x_pi = concat2(on, d_o, &executed(base, &draw.u, alpha_res), w, b);
        let (q_pi, which) = Self::min_q(&self.critics, &mut self.tapes, &x_pi, b);
        // ∂L/∂a through the minimum head of each row.
        let mut dq_da = vec![0f32; b * w];
        let mut d_in = Vec::new();
        for i in 0..2 {
            let d_out: Vec<f32> = which
                .iter()
                .map(|&h| if h == i { -1.0 / b as f32 } else { 0.0 })
                .collect();
            // The critics' tapes hold the x_pi pass of both heads.
            self.critics[i].backward_to_input(
                &mut self.tapes[i],
                &d_out,
                &mut self.grads[i],
                Some(&mut d_in),
            );
            for r in 0..b {
                for j in 0..w {
                    dq_da[r * w + j] += d_in[r * (d_o + w) + d_o + j];
                }
            }
        }
        let (lo, hi) = self.agent.log_std;
        let mut d_out = vec![0f32; b * 2 * w];
        for r in 0..b {
            for j in 0..w {
                let k = r * w + j;
                let (u, e, ls, t) = (draw.u[k], draw.eps[k], draw.log_std[k], draw.raw_tanh[k]);
                let one_m = 1.0 - u * u;
                // z = μ + σ ε, u = tanh z; log π ∋ −ln(1 − u² + 1e-6).
                let dz = dq_da[k] * alpha_res * one_m
                    + ent / b as f32 * 2.0 * u * one_m / (one_m + 1e-6);
                let dls = -ent / b as f32 + dz * ls.exp() * e;
                d_out[r * 2 * w + j] = dz;
                d_out[r * 2 * w + w + j] = dls * 0.5 * (hi - lo) * (1.0 - t * t);
            }
        }
        self.agent
            .actor
            .backward(&mut self.actor_tape, &d_out, &mut self.actor_grads);
        let loss = (0..b)
            .map(|r| (ent * draw.log_pi[r] - q_pi[r]) as f64)
            .sum::<f64>()
            / b as f64;
        (loss, q_pi.iter().map(|&q| q as f64).sum::<f64>() / b as f64)
    }

    /// One gradient step on a minibatch from the replay buffer: both critics toward the soft
    /// target, the actor down `E[α log π − min Q]`, the entropy coefficient toward the target
    /// entropy (with a fresh draw from the updated actor, as theirs), then the target critics.
    /// Returns the critic loss and the actor's mean `min Q`.
    ///
    /// Errors: an empty replay buffer, a diverged loss.
    pub fn gradient_step(&mut self, rng: &mut ChaCha8Rng) -> Result<(f64, f64)> {
        let (d_o, w) = (self.agent.obs_dim, self.agent.chunk_width());
        let b = self.cfg.batch_size;
        let alpha_res = self.cfg.alpha;
        self.replay.sample_mixed(b, None, rng, &mut self.batch)?;
        let mut on = vec![0f32; b * d_o];
        let mut on_next = vec![0f32; b * d_o];
        self.agent.normalizer.normalize(&self.batch.obs, &mut on)?;
        self.agent
            .normalizer
            .normalize(&self.batch.next_obs, &mut on_next)?;
        let ent = self.entropy_coef();
        // Soft target: y = r + d·(min Q'(s', a_base' + α u') − α_ent log π(u'|s')).
        let next = self
            .agent
            .sample_rows(&on_next, b, &mut self.actor_tape, rng);
        let x_next = concat2(
            &on_next,
            d_o,
            &executed(&self.batch.next_base, &next.u, alpha_res),
            w,
            b,
        );
        let (q_next, _) = Self::min_q(&self.critic_targets, &mut self.tapes, &x_next, b);
        let y: Vec<f32> = (0..b)
            .map(|r| {
                self.batch.reward[r] + self.batch.discount[r] * (q_next[r] - ent * next.log_pi[r])
            })
            .collect();
        // Critics: Σ_i mean_b (Q_i − y)², each clipped on its own.
        let x = concat2(
            &on,
            d_o,
            &executed(&self.batch.base, &self.batch.residual, alpha_res),
            w,
            b,
        );
        let mut critic_loss = 0f64;
        for i in 0..2 {
            let q = self.critics[i].forward(&x, b, &mut self.tapes[i]);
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
            self.critics[i].backward(&mut self.tapes[i], &d, &mut self.grads[i]);
            let mut params = self.critics[i].params_mut();
            self.critic_adam[i].step(
                &mut params,
                &grad_slices(&self.grads[i]),
                self.cfg.critic_lr,
                self.cfg.max_grad_norm,
            )?;
        }
        if !critic_loss.is_finite() {
            return Err(crate::OffPolicyError::NonFinite {
                what: "critic loss",
                index: 0,
                value: critic_loss,
            });
        }
        let base = std::mem::take(&mut self.batch.base);
        let (_, actor_q) = self.actor_loss_grad(&on, &base, ent, rng);
        self.batch.base = base;
        {
            let mut params = self.agent.actor.params_mut();
            self.actor_adam.step(
                &mut params,
                &grad_slices(&self.actor_grads),
                self.cfg.actor_lr,
                self.cfg.max_grad_norm,
            )?;
        }
        // Entropy coefficient: L = mean[−log α · (log π + H̄)] with a fresh draw.
        if self.cfg.autotune {
            let fresh = self.agent.sample_rows(&on, b, &mut self.actor_tape, rng);
            let g = -fresh
                .log_pi
                .iter()
                .map(|lp| (lp + self.target_entropy) as f64)
                .sum::<f64>() as f32
                / b as f32;
            let mut p = [self.log_entropy_coef.as_mut_slice()];
            self.entropy_adam
                .step(&mut p, &[&[g]], self.cfg.critic_lr, f32::INFINITY)?;
        }
        for (t, c) in self.critic_targets.iter_mut().zip(&self.critics) {
            t.soft_update(c, self.cfg.tau);
        }
        self.gradient_steps += 1;
        Ok((critic_loss, actor_q))
    }
}

/// A decision under way in one env: its state, chunks and the reward so far.
struct Pending {
    obs: Vec<f32>,
    base: Vec<f32>,
    residual: Vec<f32>,
    reward: f32,
}

/// Trains a chunk-level SAC residual (Policy Decorator) on `venv` on top of the frozen
/// `base` and evaluates it on `cfg.eval_seeds` at 0, every `cfg.eval_every` control steps and
/// at the end, through the shared composition ([`ComposedPolicy`], a residual covering the
/// executed chunk) and evaluation.
///
/// A decision is taken where an env's base policy replans (every `T_exec` steps, and right
/// after a reset): the residual chunk `u ∈ [−1, 1]^{T_exec × D_a}` is drawn from the actor
/// (uniform before `learning_starts`), or is exactly zero where progressive exploration keeps
/// it off; step `k` of the chunk executes `clip(a_base_k + α·u_k)`. The decision's transition
/// `(o, a_base chunk, u) → (Σ r + shift, d, o', a_base' chunk)` ends at the next replan
/// (`d = γ`), at a termination (`d = 0`) or at a truncation (`d = γ`, bootstrapping from the
/// final observation with the cut chunk's base as the next one's: the base policy is reset
/// with the env and plans nothing for a state after the cut).
///
/// Seeding: the networks from `derive_seed(seed, 0)`; exploration, masks and minibatches from
/// one ChaCha8 stream `derive_seed(seed ^ RNG_SALT, 0)`; the envs are reset with
/// `derive_seed(seed ^ ENV_SALT, k)` before the `k`-th stretch of collection (after each
/// evaluation, whose envs are left mid-episode; the cut decisions are dropped). The same seed
/// gives the same run bit for bit.
///
/// Errors: an invalid config, dimensions that do not match the env, failures of the env or
/// the base policy, a diverged critic.
pub fn train_sac_chunk<V: VecEnv + ?Sized>(
    cfg: &SacChunkConfig,
    venv: &mut V,
    base: &mut dyn ChunkPolicy,
    mut opts: SacChunkOptions<'_>,
) -> Result<SacChunkReport>
where
    V::Metrics: EpisodeLabel,
{
    cfg.validate()?;
    let t0 = Instant::now();
    let n = venv.num_envs();
    let (d_o, d_a) = (venv.observation_space().dim(), venv.action_space().dim());
    let space: BoxSpace = venv.action_space().clone();
    let spec = base.chunk_spec();
    check_len(
        "base policy action dim vs action space",
        d_a,
        spec.action_dim,
    )?;
    let mut init_rng = ChaCha8Rng::seed_from_u64(derive_seed(cfg.seed, 0));
    let mut learner = SacChunkLearner::new(cfg, d_o, d_a, &mut init_rng)?;
    let w = learner.agent.chunk_width();
    let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(cfg.seed ^ RNG_SALT, 0));
    let mut rh = RecedingHorizon::new(spec, cfg.exec_horizon, n)?;
    let evaluate_now = |learner: &SacChunkLearner,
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
    let mut evals = vec![evaluate_now(&learner, base, venv, 0)?];
    let (mut env_steps, mut decisions, mut stretch, mut since_train) = (0u64, 0u64, 0u64, 0u64);
    let mut next_eval = if cfg.eval_every == 0 {
        u64::MAX
    } else {
        cfg.eval_every
    };
    let log_every = (cfg.eval_every / 10).max(n as u64);
    let mut next_log = log_every;
    let burst = (cfg.training_freq as f32 * cfg.utd).round() as usize;
    let mut obs = Vec::new();
    let mut need_reset = true;
    let mut pending: Vec<Option<Pending>> = (0..n).map(|_| None).collect();
    let (mut base_a, mut actions) = (vec![0f32; n * d_a], vec![0f32; n * d_a]);
    let mut obs_norm = vec![0f32; n * d_o];
    let mut tape = Tape::default();
    let mut m = SacChunkMetrics::default();
    let (mut c_sum, mut q_sum, mut g_n, mut abs_sum, mut on_n, mut dec_n, mut succ) =
        (0f64, 0f64, 0u64, 0f64, 0u64, 0u64, 0usize);
    let (mut t_log, mut steps_log) = (Instant::now(), 0u64);
    while env_steps < cfg.total_env_steps {
        if need_reset {
            obs = venv.reset(derive_seed(cfg.seed ^ ENV_SALT, stretch))?;
            rh.reset(&obs)?;
            pending.iter_mut().for_each(|p| *p = None);
            stretch += 1;
            need_reset = false;
        }
        rh.next_actions(base, &mut base_a)?;
        learner.agent.normalizer.update(&obs)?;
        let replanned: Vec<usize> = (0..n).filter(|&e| rh.replanned(e)).collect();
        if !replanned.is_empty() {
            let learning = decisions >= cfg.learning_starts;
            let draw = if learning {
                learner.agent.normalizer.normalize(&obs, &mut obs_norm)?;
                Some(learner.agent.sample_rows(&obs_norm, n, &mut tape, &mut rng))
            } else {
                None
            };
            for &e in &replanned {
                let (o, chunk) = (&obs[e * d_o..(e + 1) * d_o], &rh.current_chunk(e)[..w]);
                if let Some(p) = pending[e].take() {
                    learner.replay.push(&Transition {
                        obs: p.obs,
                        base: p.base,
                        residual: p.residual,
                        reward: p.reward + cfg.reward_shift,
                        discount: cfg.gamma,
                        next_obs: o.to_vec(),
                        next_base: chunk.to_vec(),
                    })?;
                }
                decisions += 1;
                dec_n += 1;
                since_train += 1;
                let on = rng.random::<f64>() < cfg.residual_on_probability(decisions);
                let u: Vec<f32> = match (&draw, on) {
                    (_, false) => vec![0.0; w],
                    (None, true) => (0..w).map(|_| rng.random_range(-1.0f32..=1.0)).collect(),
                    (Some(d), true) => d.u[e * w..(e + 1) * w].to_vec(),
                };
                on_n += on as u64;
                abs_sum += u.iter().map(|x| x.abs() as f64).sum::<f64>();
                pending[e] = Some(Pending {
                    obs: o.to_vec(),
                    base: chunk.to_vec(),
                    residual: u,
                    reward: 0.0,
                });
            }
        }
        for (e, slot) in pending.iter().enumerate() {
            let Some(p) = slot else {
                return Err(invalid(
                    "pending",
                    format!("env {e} has no decision under way"),
                ));
            };
            let k = rh.chunk_index(e);
            for j in 0..d_a {
                actions[e * d_a + j] = base_a[e * d_a + j] + cfg.alpha * p.residual[k * d_a + j];
            }
        }
        resdock_residual::check_finite("composed action", &actions)?;
        for row in actions.chunks_exact_mut(d_a) {
            space.clip(row);
        }
        let step = venv.step(&actions)?;
        for (e, slot) in pending.iter_mut().enumerate() {
            let Some(p) = slot.as_mut() else {
                return Err(invalid(
                    "pending",
                    format!("env {e} has no decision under way"),
                ));
            };
            p.reward += step.rewards[e];
            if let Some(ep) = &step.episodes[e] {
                m.episodes += 1;
                succ += ep.final_info.success as usize;
                let discount = if step.terminated[e] { 0.0 } else { cfg.gamma };
                learner.replay.push(&Transition {
                    obs: std::mem::take(&mut p.obs),
                    next_base: p.base.clone(),
                    base: std::mem::take(&mut p.base),
                    residual: std::mem::take(&mut p.residual),
                    reward: p.reward + cfg.reward_shift,
                    discount,
                    next_obs: ep.final_obs.clone(),
                })?;
                *slot = None;
            }
        }
        let resets: Vec<bool> = (0..n).map(|e| step.done(e)).collect();
        rh.observe(&step.obs, &resets)?;
        obs = step.obs;
        env_steps += n as u64;
        steps_log += n as u64;
        if decisions >= cfg.learning_starts && !learner.replay.is_empty() {
            while since_train >= cfg.training_freq {
                since_train -= cfg.training_freq;
                for _ in 0..burst {
                    let (c, q) = learner.gradient_step(&mut rng)?;
                    c_sum += c;
                    q_sum += q;
                    g_n += 1;
                }
            }
        } else {
            since_train = since_train.min(cfg.training_freq);
        }
        if env_steps >= next_log || env_steps >= cfg.total_env_steps {
            let mean = |s: f64, k: u64| if k > 0 { s / k as f64 } else { f64::NAN };
            m.env_steps = env_steps;
            m.decisions = decisions;
            m.gradient_steps = learner.gradient_steps;
            m.critic_loss = mean(c_sum, g_n);
            m.actor_q = mean(q_sum, g_n);
            m.entropy_coef = learner.entropy_coef() as f64;
            m.mean_abs_residual = mean(abs_sum, dec_n * w as u64);
            m.residual_on = mean(on_n as f64, dec_n);
            m.train_success_rate = mean(succ as f64, m.episodes as u64);
            m.sps = steps_log as f64 / t_log.elapsed().as_secs_f64().max(1e-9);
            if let Some(p) = &mut opts.progress {
                p(&m);
            }
            m = SacChunkMetrics::default();
            (c_sum, q_sum, g_n, abs_sum, on_n, dec_n, succ, steps_log) =
                (0.0, 0.0, 0, 0.0, 0, 0, 0, 0);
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
    Ok(SacChunkReport {
        env_steps,
        decisions,
        gradient_steps: learner.gradient_steps,
        evals,
        agent: learner.agent,
        wall_seconds: t0.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use resdock_env::toy::{BiasedReach, BiasedReachConfig};
    use resdock_env::SyncVecEnv;

    fn tiny() -> SacChunkConfig {
        SacChunkConfig {
            exec_horizon: 2,
            actor_hidden: vec![8, 8],
            critic_hidden: vec![8],
            batch_size: 5,
            ..SacChunkConfig::default()
        }
    }

    /// Law: the actor's gradient (reparameterised tanh-Gaussian, the minimum critic head,
    /// the entropy term) equals central differences of its loss with the same noise, for
    /// parameters of the μ and the log σ outputs and a hidden layer.
    #[test]
    fn actor_gradient_matches_finite_differences() {
        let cfg = SacChunkConfig {
            log_std_min: -5.0,
            ..tiny()
        };
        let (d_o, d_a, b) = (3, 2, 5);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut l = SacChunkLearner::new(&cfg, d_o, d_a, &mut rng).unwrap();
        // Output layers of a useful size (0.01 would leave Q and μ nearly flat).
        *l.agent.actor_mut() = DenseMlp::new(d_o, &[8, 8], 8, 1.0, 1.0, false, &mut rng);
        for c in &mut l.critics {
            *c = DenseMlp::new(d_o + 4, &[8], 1, 1.0, 1.0, false, &mut rng);
        }
        let on: Vec<f32> = (0..b * d_o).map(|k| ((k as f32) * 0.71).sin()).collect();
        let base: Vec<f32> = (0..b * 4)
            .map(|k| ((k as f32) * 0.37).cos() * 0.5)
            .collect();
        let ent = 0.3;
        let (_, _) = l.actor_loss_grad(&on, &base, ent, &mut ChaCha8Rng::seed_from_u64(1));
        let grads = l.actor_grads.clone();
        let last = l.agent.actor.layers.len() - 1;
        // Output rows 0..4 are μ, 4..8 the raw log σ; 8 hidden inputs per row.
        for (layer, k) in [
            (last, 3usize),
            (last, 8 * 5 + 2),
            (last, 8 * 7 + 6),
            (0, 4),
            (1, 9),
        ] {
            let at = |l: &mut SacChunkLearner, d: f32| {
                let keep = l.agent.actor.layers[layer].w[k];
                l.agent.actor.layers[layer].w[k] = keep + d;
                let (v, _) = l.actor_loss_grad(&on, &base, ent, &mut ChaCha8Rng::seed_from_u64(1));
                l.agent.actor.layers[layer].w[k] = keep;
                v
            };
            let h = 1e-3;
            let c = |l: &mut SacChunkLearner, h: f32| (at(l, h) - at(l, -h)) / (2.0 * h as f64);
            let fd = (4.0 * c(&mut l, h / 2.0) - c(&mut l, h)) / 3.0;
            let g = grads[layer].w[k] as f64;
            assert!(
                (fd - g).abs() < 2e-3 * (1.0 + fd.abs()),
                "layer {layer} w[{k}]: finite difference {fd} vs gradient {g}"
            );
        }
    }

    /// Out-of-range values are refused by name.
    #[test]
    fn bad_config_is_refused() {
        for (cfg, key) in [
            (
                SacChunkConfig {
                    alpha: 0.0,
                    ..tiny()
                },
                "alpha",
            ),
            (
                SacChunkConfig {
                    utd: 0.001,
                    ..tiny()
                },
                "utd",
            ),
            (
                SacChunkConfig {
                    log_std_min: 3.0,
                    ..tiny()
                },
                "log_std_min",
            ),
            (
                SacChunkConfig {
                    prog_explore: 0,
                    ..tiny()
                },
                "prog_explore",
            ),
        ] {
            match cfg.validate() {
                Err(crate::OffPolicyError::InvalidConfig { key: k, .. }) => assert_eq!(k, key),
                other => panic!("{key}: {other:?}"),
            }
        }
    }

    fn toy_run(cfg: &SacChunkConfig) -> (SacChunkReport, Vec<SacChunkMetrics>) {
        let envs: Vec<_> = (0..4)
            .map(|_| BiasedReach::new(BiasedReachConfig::default()).unwrap())
            .collect();
        let mut expert = envs[0].expert();
        let mut venv = SyncVecEnv::new(envs).unwrap();
        let mut log = Vec::new();
        let report = train_sac_chunk(
            cfg,
            &mut venv,
            &mut expert,
            SacChunkOptions {
                progress: Some(Box::new(|m: &SacChunkMetrics| log.push(m.clone()))),
            },
        )
        .unwrap();
        (report, log)
    }

    /// Progressive exploration: while its probability is 0 no decision's residual is on and
    /// every executed residual entry is exactly zero (the base policy runs alone), though
    /// the learner collects and trains; once it is 1 every decision's is on. The same seed
    /// gives the same run bit for bit.
    #[test]
    fn the_residual_is_zero_until_progressive_exploration_switches_it_on() {
        let off = SacChunkConfig {
            exec_horizon: 4,
            actor_hidden: vec![16],
            critic_hidden: vec![16],
            batch_size: 32,
            training_freq: 16,
            learning_starts: 32,
            prog_explore: u64::MAX,
            total_env_steps: 1_024,
            eval_every: 512,
            eval_seeds: vec![1, 2, 3, 4],
            ..SacChunkConfig::default()
        };
        let (r, log) = toy_run(&off);
        assert!(r.gradient_steps > 0 && r.decisions >= 1_024 / 4);
        assert!(!log.is_empty());
        for m in &log {
            assert_eq!((m.residual_on, m.mean_abs_residual), (0.0, 0.0), "{m:?}");
        }
        let on = SacChunkConfig {
            prog_explore: 1,
            ..off.clone()
        };
        let (r1, log1) = toy_run(&on);
        for m in &log1 {
            assert_eq!(m.residual_on, 1.0, "{m:?}");
            assert!(m.mean_abs_residual > 0.0);
        }
        let (r2, log2) = toy_run(&on);
        assert_eq!(r1.agent, r2.agent);
        let eps = |r: &SacChunkReport| -> Vec<_> {
            r.evals.iter().map(|e| e.report.episodes.clone()).collect()
        };
        assert_eq!(eps(&r1), eps(&r2));
        assert_eq!(log1.len(), log2.len());
    }
}
