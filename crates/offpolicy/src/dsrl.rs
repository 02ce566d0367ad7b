//! DSRL: SAC in the diffusion policy's noise space (Wagenmaker et al. 2025) — configuration,
//! agent, the steered base policy and the trainer.
//!
//! The learner never touches the DP's weights: at every replan it chooses the DDIM initial
//! noise `x_T = b·tanh(·) ∈ [−b, b]^{T_a × D_a}` from which the frozen DP denoises its chunk
//! ([`NoiseSteerable`]). It is the SAC of [`crate::SacChunkLearner`] with the noise as its
//! action (the critic sees `(ô, x_T / b)`; the replay's base fields are zero).

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use resdock_env::{
    derive_seed, BoxSpace, ChunkPolicy, ChunkSpec, EpisodeLabel, NoiseSteerable, RecedingHorizon,
    VecEnv,
};
use resdock_residual::dense::Tape;
use resdock_residual::{evaluate, ComposedPolicy, ObsNormConfig};

use crate::error::{check_len, invalid, Result};
use crate::replay::Transition;
use crate::sac_chunk::{SacChunkAgent, SacChunkConfig, SacChunkLearner, SacChunkMetrics};
use crate::td3::EvalPoint;

/// Every hyper-parameter of a DSRL run. Use with `..DsrlConfig::default()`.
///
/// Sources: DSRL's `cfg/robomimic/dsrl_can.yaml` (as read for `shared/reference`); values
/// no source gives are marked as ours.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DsrlConfig {
    /// Master seed: network init, exploration, minibatches, env seeds.
    pub seed: u64,
    /// The noise's bound `b`: `x_T = b·tanh(·)` (DSRL `action_magnitude` 1.5).
    pub noise_bound: f32,
    /// `T_exec` of the DP's receding horizon (set by the pipeline; DSRL `act_steps` 4 for its DP).
    pub exec_horizon: usize,
    /// Hidden widths of the actor `ô → (μ, log σ)` of the noise. DSRL 3 × 2048; 3 × 256 here
    /// (≈ 50× less GEMM work per gradient step on this 2-core CPU).
    pub actor_hidden: Vec<usize>,
    /// Hidden widths of each of the two critics `[ô, x_T] → Q` (DSRL 3 × 2048; 3 × 256 here).
    pub critic_hidden: Vec<usize>,
    /// LayerNorm in actor and critics (DSRL: on).
    pub layer_norm: bool,
    /// Discount per decision (ours: 0.99, SAC's usual; the read config does not list it).
    pub gamma: f32,
    /// Polyak rate of the target critics (DSRL 0.005).
    pub tau: f32,
    /// Minibatch size (DSRL 256).
    pub batch_size: usize,
    /// Actor learning rate (DSRL 3e-4).
    pub actor_lr: f64,
    /// Critic and entropy-coefficient learning rate (ours: the actor's, 3e-4).
    pub critic_lr: f64,
    /// Gradient steps per decision (DSRL's UTD 20 per vector step of its 4 envs: 5 per
    /// decision).
    pub utd: f32,
    /// Decisions before learning starts, with uniform noise (ours: Policy Decorator's 8000).
    pub learning_starts: u64,
    /// The target entropy (DSRL 0).
    pub target_entropy: f32,
    /// The initial entropy coefficient (`log α = 0`: 1).
    pub init_entropy_coef: f32,
    /// Bounds of the actor's log σ through a tanh (ours: CleanRL's SAC, −5 and 2).
    pub log_std_min: f32,
    /// See `log_std_min`.
    pub log_std_max: f32,
    /// Gradient-norm clip of each network (ours: Policy Decorator's 50).
    pub max_grad_norm: f32,
    /// Replay capacity in decisions.
    pub buffer_size: usize,
    /// Training budget in control steps, summed over envs.
    pub total_env_steps: u64,
    /// Evaluate every this many control steps (0: only at the start and the end).
    pub eval_every: u64,
    /// Held-out evaluation seeds.
    pub eval_seeds: Vec<u64>,
    /// Observation normalisation (running statistics, frozen at evaluation).
    pub obs_norm: ObsNormConfig,
}

impl Default for DsrlConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            noise_bound: 1.5,
            exec_horizon: 8,
            actor_hidden: vec![256, 256, 256],
            critic_hidden: vec![256, 256, 256],
            layer_norm: true,
            gamma: 0.99,
            tau: 0.005,
            batch_size: 256,
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            utd: 5.0,
            learning_starts: 8_000,
            target_entropy: 0.0,
            init_entropy_coef: 1.0,
            log_std_min: -5.0,
            log_std_max: 2.0,
            max_grad_norm: 50.0,
            buffer_size: 1_000_000,
            total_env_steps: 500_000,
            eval_every: 50_000,
            eval_seeds: (0..100).map(|s| 1_000_000 + s).collect(),
            obs_norm: ObsNormConfig::Running,
        }
    }
}

impl DsrlConfig {
    /// The SAC learner's config for a DP of action horizon `T_a`: its action is the whole
    /// `T_a × D_a` noise in units of the bound, `u = x_T / b` (α = 1 over a zero base: the
    /// critic sees `u`, the same information as `x_T`).
    pub fn sac(&self, action_horizon: usize) -> SacChunkConfig {
        SacChunkConfig {
            seed: self.seed,
            alpha: 1.0,
            exec_horizon: action_horizon,
            actor_hidden: self.actor_hidden.clone(),
            critic_hidden: self.critic_hidden.clone(),
            layer_norm: self.layer_norm,
            gamma: self.gamma,
            tau: self.tau,
            batch_size: self.batch_size,
            actor_lr: self.actor_lr,
            critic_lr: self.critic_lr,
            max_grad_norm: self.max_grad_norm,
            utd: self.utd,
            training_freq: 1,
            learning_starts: self.learning_starts,
            prog_explore: 1,
            reward_shift: 0.0,
            autotune: true,
            init_entropy_coef: self.init_entropy_coef,
            target_entropy: Some(self.target_entropy),
            log_std_min: self.log_std_min,
            log_std_max: self.log_std_max,
            buffer_size: self.buffer_size,
            total_env_steps: self.total_env_steps,
            eval_every: self.eval_every,
            eval_seeds: self.eval_seeds.clone(),
            obs_norm: self.obs_norm.clone(),
            ..SacChunkConfig::default()
        }
    }

    /// Checks every value's range.
    ///
    /// Errors: the first value out of range ([`OffPolicyError::InvalidConfig`](crate::OffPolicyError)).
    pub fn validate(&self) -> Result<()> {
        if !(self.noise_bound > 0.0 && self.noise_bound.is_finite()) {
            return Err(invalid(
                "noise_bound",
                format!("must be > 0, got {}", self.noise_bound),
            ));
        }
        if self.exec_horizon == 0 {
            return Err(invalid("exec_horizon", "must be ≥ 1"));
        }
        if !(self.utd > 0.0 && self.utd.is_finite()) {
            return Err(invalid("utd", format!("must be > 0, got {}", self.utd)));
        }
        // The rest as the SAC learner checks it.
        self.sac(self.exec_horizon).validate()
    }
}

/// The trained DSRL noise policy: the actor's deterministic noise `b·tanh(μ(ô))` and its
/// frozen observation normaliser.
#[derive(Debug, Clone, PartialEq)]
pub struct DsrlAgent {
    inner: SacChunkAgent,
    noise_bound: f32,
}

impl DsrlAgent {
    /// A fresh agent for a DP of chunk shape `spec` (as [`SacChunkAgent::new`]).
    pub fn new(
        cfg: &DsrlConfig,
        spec: ChunkSpec,
        obs_dim: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        Ok(Self {
            inner: SacChunkAgent::new(
                &cfg.sac(spec.action_horizon),
                obs_dim,
                spec.action_dim,
                rng,
            )?,
            noise_bound: cfg.noise_bound,
        })
    }

    /// The noise's bound `b`.
    pub fn noise_bound(&self) -> f32 {
        self.noise_bound
    }

    /// The noise policy's network and normaliser (an agent file stores them).
    pub fn inner(&self) -> &SacChunkAgent {
        &self.inner
    }

    /// The noise policy's network and normaliser, mutable.
    pub fn inner_mut(&mut self) -> &mut SacChunkAgent {
        &mut self.inner
    }

    /// An agent from its network and bound (as an agent file restores it).
    pub fn from_inner(inner: SacChunkAgent, noise_bound: f32) -> Self {
        Self { inner, noise_bound }
    }

    /// The deterministic noises `b·tanh(μ(ô))` `[n, T_a·D_a]` for raw observations `obs`.
    fn noise(&self, obs: &[f32], n: usize) -> Result<Vec<f32>> {
        let mut on = vec![0f32; obs.len()];
        self.inner.normalizer_ref().normalize(obs, &mut on)?;
        Ok(self
            .inner
            .mean_rows(&on, n, &mut Tape::default())
            .into_iter()
            .map(|u| self.noise_bound * u)
            .collect())
    }
}

/// The current observations (the last row of each history) of a `[B, T_o, D_o]` batch.
fn last_rows(spec: ChunkSpec, hist: &[f32], batch: usize) -> Result<Vec<f32>> {
    let per = spec.obs_horizon * spec.obs_dim;
    check_len("observation histories", batch * per, hist.len())?;
    Ok(hist
        .chunks_exact(per)
        .flat_map(|h| h[per - spec.obs_dim..].iter().copied())
        .collect())
}

/// The base policy steered by a DSRL agent: each chunk is the base's from the noise the
/// agent gives the current observation, deterministically — what evaluation runs.
#[derive(Debug)]
pub struct SteeredPolicy<B> {
    base: B,
    agent: DsrlAgent,
}

impl<B: NoiseSteerable> SteeredPolicy<B> {
    /// `base` steered by `agent`.
    ///
    /// Errors: an agent made for another chunk shape or observation width.
    pub fn new(base: B, agent: DsrlAgent) -> Result<Self> {
        let spec = base.chunk_spec();
        check_len(
            "DSRL noise width vs the base's chunk",
            spec.action_horizon * spec.action_dim,
            agent.inner.chunk_width(),
        )?;
        check_len(
            "DSRL observation width vs the base's",
            spec.obs_dim,
            agent.inner.obs_dim(),
        )?;
        Ok(Self { base, agent })
    }
}

impl<B> SteeredPolicy<B> {
    /// The steering agent.
    pub fn agent(&self) -> &DsrlAgent {
        &self.agent
    }

    /// The steered base.
    pub fn base(&self) -> &B {
        &self.base
    }
}

impl<B: NoiseSteerable> ChunkPolicy for SteeredPolicy<B> {
    fn chunk_spec(&self) -> ChunkSpec {
        self.base.chunk_spec()
    }

    fn predict_chunk(
        &mut self,
        obs_history: &[f32],
        batch: usize,
        chunk: &mut [f32],
    ) -> resdock_env::Result<()> {
        let obs = last_rows(self.base.chunk_spec(), obs_history, batch)
            .map_err(resdock_env::EnvError::policy)?;
        let noise = self
            .agent
            .noise(&obs, batch)
            .map_err(resdock_env::EnvError::policy)?;
        self.base
            .predict_from_noise(obs_history, batch, &noise, chunk)
    }
}

/// The base steered while collecting: uniform `u` before learning starts, then the actor's
/// draws; every planned row's observation and `u` kept for the replay.
struct Collecting<'a> {
    base: &'a mut dyn NoiseSteerable,
    agent: &'a SacChunkAgent,
    bound: f32,
    learning: bool,
    rng: &'a mut ChaCha8Rng,
    tape: Tape,
    obs: Vec<f32>,
    u: Vec<f32>,
}

impl ChunkPolicy for Collecting<'_> {
    fn chunk_spec(&self) -> ChunkSpec {
        self.base.chunk_spec()
    }

    fn predict_chunk(
        &mut self,
        obs_history: &[f32],
        batch: usize,
        chunk: &mut [f32],
    ) -> resdock_env::Result<()> {
        let pol = resdock_env::EnvError::policy;
        let obs = last_rows(self.base.chunk_spec(), obs_history, batch).map_err(pol)?;
        let w = self.agent.chunk_width();
        let u: Vec<f32> = if self.learning {
            let mut on = vec![0f32; obs.len()];
            self.agent
                .normalizer_ref()
                .normalize(&obs, &mut on)
                .map_err(|e| pol(crate::OffPolicyError::from(e)))?;
            self.agent
                .sample_rows(&on, batch, &mut self.tape, self.rng)
                .u
        } else {
            (0..batch * w)
                .map(|_| self.rng.random_range(-1.0f32..=1.0))
                .collect()
        };
        let noise: Vec<f32> = u.iter().map(|x| self.bound * x).collect();
        self.base
            .predict_from_noise(obs_history, batch, &noise, chunk)?;
        self.obs.extend_from_slice(&obs);
        self.u.extend_from_slice(&u);
        Ok(())
    }
}

/// What [`train_dsrl`] returns.
#[derive(Debug)]
pub struct DsrlReport {
    /// Control steps consumed.
    pub env_steps: u64,
    /// Chunk decisions taken (summed over envs).
    pub decisions: u64,
    /// Gradient steps taken.
    pub gradient_steps: u64,
    /// Evaluations in order (the first at the start, the last at the end).
    pub evals: Vec<EvalPoint>,
    /// The trained agent.
    pub agent: DsrlAgent,
    /// Wall-clock seconds.
    pub wall_seconds: f64,
}

/// Side channels of [`train_dsrl`]: a progress callback with the SAC learner's metrics
/// (`mean_abs_residual` is the mean `|u|` of the noise policy's output, `x_T = b·u`).
#[derive(Default)]
pub struct DsrlOptions<'a> {
    /// Called about every `eval_every / 10` control steps (at least every vector step).
    pub progress: Option<crate::SacChunkProgressFn<'a>>,
}

const ENV_SALT: u64 = 0xD5E1_E417;
const RNG_SALT: u64 = 0xD5E1_C7ED;

/// A decision under way in one env.
struct Pending {
    obs: Vec<f32>,
    u: Vec<f32>,
    reward: f32,
}

/// Trains a DSRL noise policy on `venv` over the frozen `base` (sampled with DDIM) and
/// evaluates the steered base on `cfg.eval_seeds` at 0, every `cfg.eval_every` control steps
/// and at the end, through the shared composition and evaluation.
///
/// A decision is taken where an env's base replans: its noise `x_T = b·u`, its transition
/// `(o, u) → (Σ r, d, o')` ends at the next replan (`d = γ`), a termination (`d = 0`) or a
/// truncation (`d = γ`, from the final observation). Seeding as [`crate::train_sac_chunk`]'s
/// (other salts); the same seed gives the same run bit for bit.
///
/// Errors: an invalid config, dimensions that do not match the env, failures of the env or
/// the base policy (a DDPM-sampled DP cannot be steered), a diverged critic.
pub fn train_dsrl<V: VecEnv + ?Sized>(
    cfg: &DsrlConfig,
    venv: &mut V,
    base: &mut dyn NoiseSteerable,
    mut opts: DsrlOptions<'_>,
) -> Result<DsrlReport>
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
    check_len(
        "base policy obs dim vs observation space",
        d_o,
        spec.obs_dim,
    )?;
    let scfg = cfg.sac(spec.action_horizon);
    let mut init_rng = ChaCha8Rng::seed_from_u64(derive_seed(cfg.seed, 0));
    let mut learner = SacChunkLearner::new(&scfg, d_o, d_a, &mut init_rng)?;
    let w = spec.action_horizon * d_a;
    let zeros = vec![0f32; w];
    let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(cfg.seed ^ RNG_SALT, 0));
    let mut rh = RecedingHorizon::new(spec, cfg.exec_horizon, n)?;
    let evaluate_now = |agent: &SacChunkAgent,
                        gradient_steps: u64,
                        base: &mut dyn NoiseSteerable,
                        venv: &mut V,
                        env_steps: u64|
     -> Result<EvalPoint> {
        let a = DsrlAgent::from_inner(agent.clone(), cfg.noise_bound);
        let mut steered = SteeredPolicy::new(base, a)?;
        let mut pol =
            ComposedPolicy::new(None, Some(&mut steered), 1.0, cfg.exec_horizon, &space, n)?;
        Ok(EvalPoint {
            env_steps,
            gradient_steps,
            report: evaluate(&mut pol, venv, &cfg.eval_seeds)?,
        })
    };
    let mut evals = vec![evaluate_now(&learner.agent, 0, base, venv, 0)?];
    let (mut env_steps, mut decisions, mut stretch, mut debt) = (0u64, 0u64, 0u64, 0f32);
    let mut next_eval = if cfg.eval_every == 0 {
        u64::MAX
    } else {
        cfg.eval_every
    };
    let log_every = (cfg.eval_every / 10).max(n as u64);
    let mut next_log = log_every;
    let mut obs = Vec::new();
    let mut need_reset = true;
    let mut pending: Vec<Option<Pending>> = (0..n).map(|_| None).collect();
    let mut actions = vec![0f32; n * d_a];
    let mut m = SacChunkMetrics::default();
    let (mut c_sum, mut q_sum, mut g_n, mut abs_sum, mut dec_n, mut succ) =
        (0f64, 0f64, 0u64, 0f64, 0u64, 0usize);
    let (mut t_log, mut steps_log) = (Instant::now(), 0u64);
    while env_steps < cfg.total_env_steps {
        if need_reset {
            obs = venv.reset(derive_seed(cfg.seed ^ ENV_SALT, stretch))?;
            rh.reset(&obs)?;
            pending.iter_mut().for_each(|p| *p = None);
            stretch += 1;
            need_reset = false;
        }
        learner.agent.normalizer_mut().update(&obs)?;
        let mut col = Collecting {
            base: &mut *base,
            agent: &learner.agent,
            bound: cfg.noise_bound,
            learning: decisions >= cfg.learning_starts,
            rng: &mut rng,
            tape: Tape::default(),
            obs: Vec::new(),
            u: Vec::new(),
        };
        rh.next_actions(&mut col, &mut actions)?;
        let (rows_obs, rows_u) = (col.obs, col.u);
        for (row, e) in (0..n).filter(|&e| rh.replanned(e)).enumerate() {
            let o = &obs[e * d_o..(e + 1) * d_o];
            debug_assert_eq!(o, &rows_obs[row * d_o..(row + 1) * d_o]);
            if let Some(p) = pending[e].take() {
                learner.replay.push(&Transition {
                    obs: p.obs,
                    base: zeros.clone(),
                    residual: p.u,
                    reward: p.reward,
                    discount: cfg.gamma,
                    next_obs: o.to_vec(),
                    next_base: zeros.clone(),
                })?;
            }
            let u = rows_u[row * w..(row + 1) * w].to_vec();
            abs_sum += u.iter().map(|x| x.abs() as f64).sum::<f64>();
            pending[e] = Some(Pending {
                obs: o.to_vec(),
                u,
                reward: 0.0,
            });
            decisions += 1;
            dec_n += 1;
            if decisions > cfg.learning_starts {
                debt += cfg.utd;
            }
        }
        resdock_residual::check_finite("steered action", &actions)?;
        for r in actions.chunks_exact_mut(d_a) {
            space.clip(r);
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
                learner.replay.push(&Transition {
                    obs: std::mem::take(&mut p.obs),
                    base: zeros.clone(),
                    residual: std::mem::take(&mut p.u),
                    reward: p.reward,
                    discount: if step.terminated[e] { 0.0 } else { cfg.gamma },
                    next_obs: ep.final_obs.clone(),
                    next_base: zeros.clone(),
                })?;
                *slot = None;
            }
        }
        let resets: Vec<bool> = (0..n).map(|e| step.done(e)).collect();
        rh.observe(&step.obs, &resets)?;
        obs = step.obs;
        env_steps += n as u64;
        steps_log += n as u64;
        while debt >= 1.0 && !learner.replay.is_empty() {
            debt -= 1.0;
            let (c, q) = learner.gradient_step(&mut rng)?;
            c_sum += c;
            q_sum += q;
            g_n += 1;
        }
        if env_steps >= next_log || env_steps >= cfg.total_env_steps {
            let mean = |s: f64, k: u64| if k > 0 { s / k as f64 } else { f64::NAN };
            m.env_steps = env_steps;
            m.decisions = decisions;
            m.gradient_steps = learner.gradient_steps();
            m.critic_loss = mean(c_sum, g_n);
            m.actor_q = mean(q_sum, g_n);
            m.entropy_coef = learner.entropy_coef() as f64;
            m.mean_abs_residual = mean(abs_sum, dec_n * w as u64);
            m.residual_on = if dec_n > 0 { 1.0 } else { f64::NAN };
            m.train_success_rate = mean(succ as f64, m.episodes as u64);
            m.sps = steps_log as f64 / t_log.elapsed().as_secs_f64().max(1e-9);
            if let Some(p) = &mut opts.progress {
                p(&m);
            }
            m = SacChunkMetrics::default();
            (c_sum, q_sum, g_n, abs_sum, dec_n, succ, steps_log) = (0.0, 0.0, 0, 0.0, 0, 0, 0);
            t_log = Instant::now();
            next_log = env_steps + log_every;
        }
        if env_steps >= next_eval && env_steps < cfg.total_env_steps {
            evals.push(evaluate_now(
                &learner.agent,
                learner.gradient_steps(),
                base,
                venv,
                env_steps,
            )?);
            need_reset = true;
            next_eval += cfg.eval_every;
        }
    }
    evals.push(evaluate_now(
        &learner.agent,
        learner.gradient_steps(),
        base,
        venv,
        env_steps,
    )?);
    Ok(DsrlReport {
        env_steps,
        decisions,
        gradient_steps: learner.gradient_steps(),
        evals,
        agent: DsrlAgent::from_inner(learner.agent, cfg.noise_bound),
        wall_seconds: t0.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_distr::StandardNormal;
    use resdock_env::toy::{BiasedReach, BiasedReachConfig, BiasedReachExpert};
    use resdock_env::SyncVecEnv;

    /// The toy base of the DSRL laws: BiasedReach's expert plus `scale` times a Gaussian
    /// noise per chunk entry, drawn from its own stream or given (zero noise: the expert).
    pub(crate) struct NoisyExpert {
        pub expert: BiasedReachExpert,
        pub scale: f32,
        pub rng: ChaCha8Rng,
    }

    impl ChunkPolicy for NoisyExpert {
        fn chunk_spec(&self) -> ChunkSpec {
            self.expert.chunk_spec()
        }
        fn predict_chunk(
            &mut self,
            h: &[f32],
            b: usize,
            chunk: &mut [f32],
        ) -> resdock_env::Result<()> {
            let noise: Vec<f32> = (0..chunk.len())
                .map(|_| self.rng.sample(StandardNormal))
                .collect();
            self.predict_from_noise(h, b, &noise, chunk)
        }
    }

    impl NoiseSteerable for NoisyExpert {
        fn predict_from_noise(
            &mut self,
            h: &[f32],
            b: usize,
            noise: &[f32],
            chunk: &mut [f32],
        ) -> resdock_env::Result<()> {
            self.expert.predict_chunk(h, b, chunk)?;
            for (c, z) in chunk.iter_mut().zip(noise) {
                *c += self.scale * z;
            }
            Ok(())
        }
    }

    fn reach(n: usize) -> (SyncVecEnv<BiasedReach>, NoisyExpert) {
        let envs: Vec<_> = (0..n)
            .map(|_| BiasedReach::new(BiasedReachConfig::default()).unwrap())
            .collect();
        let base = NoisyExpert {
            expert: envs[0].expert(),
            scale: 0.1,
            rng: ChaCha8Rng::seed_from_u64(3),
        };
        (SyncVecEnv::new(envs).unwrap(), base)
    }

    /// DSRL's zero policy is the base's zero-noise sampler: an agent whose mean is zero hands
    /// the base `x_T = 0`, so the steered policy's evaluation is the noiseless expert's bit for
    /// bit (and the noise of an agent that is not zero changes it); an agent of another
    /// width is refused.
    #[test]
    fn the_zero_noise_policy_is_the_base_at_zero_noise() {
        let (mut venv, mut base) = reach(4);
        let cfg = DsrlConfig {
            actor_hidden: vec![8],
            critic_hidden: vec![8],
            ..DsrlConfig::default()
        };
        let spec = base.chunk_spec();
        let d_o = venv.observation_space().dim();
        let space = venv.action_space().clone();
        let mut agent = DsrlAgent::new(&cfg, spec, d_o, &mut ChaCha8Rng::seed_from_u64(1)).unwrap();
        let last = agent.inner_mut().actor_mut().layers.last_mut().unwrap();
        last.w.iter_mut().for_each(|w| *w = 0.0);
        let seeds: Vec<u64> = (0..8).collect();
        let steered_eval =
            |agent: &DsrlAgent, base: &mut NoisyExpert, venv: &mut SyncVecEnv<BiasedReach>| {
                let mut s = SteeredPolicy::new(base, agent.clone()).unwrap();
                let mut p = ComposedPolicy::new(None, Some(&mut s), 1.0, 8, &space, 4).unwrap();
                evaluate(&mut p, venv, &seeds).unwrap().episodes
            };
        let zero = steered_eval(&agent, &mut base, &mut venv);
        let mut expert = base.expert.clone();
        let bare = {
            let mut p = ComposedPolicy::new(None, Some(&mut expert), 1.0, 8, &space, 4).unwrap();
            evaluate(&mut p, &mut venv, &seeds).unwrap().episodes
        };
        assert_eq!(zero, bare);
        let last = agent.inner_mut().actor_mut().layers.last_mut().unwrap();
        last.b.iter_mut().for_each(|b| *b = 3.0);
        let pushed = steered_eval(&agent, &mut base, &mut venv);
        assert_ne!(
            pushed.iter().map(|e| e.episode_return).collect::<Vec<_>>(),
            bare.iter().map(|e| e.episode_return).collect::<Vec<_>>()
        );
        let narrow = DsrlAgent::new(
            &cfg,
            ChunkSpec {
                action_horizon: spec.action_horizon - 1,
                ..spec
            },
            d_o,
            &mut ChaCha8Rng::seed_from_u64(1),
        )
        .unwrap();
        assert!(SteeredPolicy::new(&mut base, narrow).is_err());
    }

    /// The same seed gives the same run; bad values are refused by name.
    #[test]
    fn runs_are_reproducible_and_bad_config_refused() {
        let cfg = DsrlConfig {
            actor_hidden: vec![16],
            critic_hidden: vec![16],
            batch_size: 32,
            utd: 0.5,
            learning_starts: 32,
            total_env_steps: 1_024,
            eval_every: 512,
            eval_seeds: vec![1, 2, 3, 4],
            ..DsrlConfig::default()
        };
        let run = || {
            let (mut venv, mut base) = reach(4);
            train_dsrl(&cfg, &mut venv, &mut base, DsrlOptions::default()).unwrap()
        };
        let (a, b) = (run(), run());
        assert!(a.gradient_steps > 0);
        assert_eq!(a.agent, b.agent);
        let eps = |r: &DsrlReport| -> Vec<_> {
            r.evals.iter().map(|e| e.report.episodes.clone()).collect()
        };
        assert_eq!(eps(&a), eps(&b));
        for (bad, key) in [
            (
                DsrlConfig {
                    noise_bound: 0.0,
                    ..cfg.clone()
                },
                "noise_bound",
            ),
            (
                DsrlConfig {
                    utd: -1.0,
                    ..cfg.clone()
                },
                "utd",
            ),
            (
                DsrlConfig {
                    tau: 2.0,
                    ..cfg.clone()
                },
                "tau",
            ),
        ] {
            match bad.validate() {
                Err(crate::OffPolicyError::InvalidConfig { key: k, .. }) => assert_eq!(k, key),
                other => panic!("{key}: {other:?}"),
            }
        }
    }
}
