//! The training loop: rollouts with the composed action, GAE, PPO updates, periodic
//! deterministic evaluation, metrics CSVs and checkpoints.

use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use resdock_env::{derive_seed, ChunkPolicy, RecedingHorizon, VecEnv};
use serde::{Deserialize, Serialize};

use crate::agent::ActorCritic;
use crate::checkpoint::{self, write_atomic, Checkpoint};
use crate::config::{LrSchedule, PpoConfig, ResidualMode};
use crate::error::{check_len, invalid, PpoError, Result};
use crate::gae::{compute_gae, GaeInput};
use crate::return_norm::ReturnNormalizer;
use crate::storage::RolloutStorage;
use crate::update::{ppo_update, Optimisers, UpdateStats};
use resdock_residual::compose;
use resdock_residual::ComposedPolicy;
use resdock_residual::{evaluate, EvalReport};

/// Salt of the env-reset seeds (`derive_seed(seed ^ ENV_SALT, iteration)`).
const ENV_SALT: u64 = 0xE4E5_0000_0000_0001;
/// Salt of the per-iteration sampling/shuffling streams.
const RNG_SALT: u64 = 0x5A3F_0000_0000_0002;
/// ½ ln(2π), the per-dimension constant of the rollout's log-densities (summed per dimension
/// with ln σ, in the order the stored old log-probabilities were always computed).
const HALF_LN_2PI: f64 = 0.5 * resdock_env::LN_2PI;

/// The metrics of one training iteration (rollout + update).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct IterationMetrics {
    /// Iterations completed (1 after the first).
    pub iteration: usize,
    /// Env steps consumed so far (all envs).
    pub env_steps: u64,
    /// `charts/sps`: env steps per second of this iteration (rollout and update).
    pub sps: f64,
    /// Episodes that ended during the rollout.
    pub episodes: usize,
    /// `charts/train_success_rate` of those episodes (NaN if none ended).
    pub train_success_rate: f64,
    /// `charts/episode_return`: their mean undiscounted return (NaN if none).
    pub episode_return: f64,
    /// `charts/episode_length` (NaN if none).
    pub episode_length: f64,
    /// `charts/action_clip_fraction`: fraction of composed action components clipped to the
    /// action space.
    pub action_clip_fraction: f64,
    /// `charts/std`: mean exploration standard deviation `exp(log_std)` after the update.
    pub std: f64,
    /// `charts/residual_mean_abs`: the actor mean's `|μ|` averaged over the rollout's decisions
    /// and the action dimensions, before the `α` scale — how far the policy has moved from its
    /// near-zero start (the executed correction is `α` times this, in normalised action units).
    pub residual_mean_abs: f64,
    /// `charts/learning_rate_frac`: the schedule's factor.
    pub lr_frac: f64,
    /// The update's losses and diagnostics.
    pub update: UpdateStats,
    /// Where the iteration's wall time went (`time/…`, seconds).
    pub time: IterationTimes,
}

/// Wall seconds of one iteration by phase: a profile that every run logs, so that a slow stage
/// says whether the base policy, the physics or the learner is the cost.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct IterationTimes {
    /// `time/base`: the base policy's chunk predictions (receding horizon; 0 from scratch).
    pub base: f64,
    /// `time/nets`: the actor mean and critic values during the rollout (normaliser included).
    pub nets: f64,
    /// `time/env`: stepping the vector env (physics, IK, reward, auto-reset).
    pub env: f64,
    /// `time/update`: GAE and the PPO update.
    pub update: f64,
    /// `time/total`: the whole iteration; the remainder is bookkeeping and sampling.
    pub total: f64,
}

impl IterationMetrics {
    /// The metrics under their namespaced names (CleanRL's `losses/…`, `charts/…`).
    pub fn named(&self) -> Vec<(&'static str, f64)> {
        let u = &self.update;
        vec![
            ("iteration", self.iteration as f64),
            ("env_steps", self.env_steps as f64),
            ("charts/sps", self.sps),
            ("charts/episodes", self.episodes as f64),
            ("charts/train_success_rate", self.train_success_rate),
            ("charts/episode_return", self.episode_return),
            ("charts/episode_length", self.episode_length),
            ("charts/action_clip_fraction", self.action_clip_fraction),
            ("charts/std", self.std),
            ("charts/residual_mean_abs", self.residual_mean_abs),
            ("charts/learning_rate_frac", self.lr_frac),
            ("time/base", self.time.base),
            ("time/nets", self.time.nets),
            ("time/env", self.time.env),
            ("time/update", self.time.update),
            ("time/total", self.time.total),
            ("charts/clip_fraction", u.clip_fraction as f64),
            ("losses/policy", u.policy_loss as f64),
            ("losses/value", u.value_loss as f64),
            ("losses/entropy", u.entropy as f64),
            ("losses/regulariser", u.regulariser as f64),
            ("losses/approx_kl", u.approx_kl as f64),
            ("losses/explained_variance", u.explained_variance as f64),
            ("losses/actor_grad_norm", u.actor_grad_norm as f64),
            ("losses/critic_grad_norm", u.critic_grad_norm as f64),
            ("losses/minibatch_steps", u.minibatch_steps as f64),
            ("losses/early_stopped", u.early_stopped as u8 as f64),
        ]
    }
}

/// One point of the evaluation curve (Fig. 4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalPoint {
    /// Env steps consumed when the evaluation ran.
    pub env_steps: u64,
    /// Iterations completed.
    pub iteration: usize,
    /// The evaluation.
    pub report: EvalReport,
}

/// What [`train`] returns.
#[derive(Debug)]
pub struct TrainReport {
    /// Iterations completed (including those before a resume).
    pub iterations: usize,
    /// Env steps consumed.
    pub env_steps: u64,
    /// Evaluations, in order (the first at the start, the last at the end).
    pub evals: Vec<EvalPoint>,
    /// Per-iteration metrics of this call.
    pub metrics: Vec<IterationMetrics>,
    /// The trained actor-critic.
    pub agent: ActorCritic,
    /// Wall-clock seconds of this call.
    pub wall_seconds: f64,
}

/// A progress callback, called with each iteration's metrics.
pub type ProgressFn<'a> = Box<dyn FnMut(&IterationMetrics) + 'a>;

/// Side channels of [`train`]: where to write, where to resume from, whom to tell.
#[derive(Default)]
pub struct TrainOptions<'a> {
    /// Run directory: `eval.csv`, `metrics.csv`, `config.json` and `checkpoints/` are written
    /// here (atomically). `None`: nothing is written.
    pub run_dir: Option<PathBuf>,
    /// Resume from this checkpoint (its config must equal the given one except for
    /// `total_env_steps`). The rows of `run_dir`'s `eval.csv` and `metrics.csv` up to the
    /// checkpoint's env steps are kept (they hold the work the checkpoint holds, however many
    /// runs wrote them); later rows are redone.
    pub resume: Option<PathBuf>,
    /// Called after every iteration.
    pub progress: Option<ProgressFn<'a>>,
    /// Checked after every iteration: once it reads `true`, the state is checkpointed to
    /// `checkpoints/iter_XXXXXX.safetensors` and [`train`] returns
    /// [`PpoError::Interrupted`](crate::PpoError::Interrupted) (e.g. set from a Ctrl-C
    /// handler). A run resumed from such an off-schedule checkpoint restarts its envs there,
    /// so it is a valid continuation but not bit-identical to the uninterrupted run (resuming
    /// from a periodic checkpoint is).
    pub stop: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
}

/// The PPO trainer: owns the actor-critic, the optimisers and the rollout state; borrows the
/// vector env and the base policy.
///
/// Seeding: weights from `derive_seed(seed, 0)`; the sampling and shuffling stream of
/// iteration `k` from `derive_seed(seed ^ RNG_SALT, k)`; the envs are reset with
/// `derive_seed(seed ^ ENV_SALT, k)` at the start of iteration `k` when `k = 0` or when an
/// evaluation or a checkpoint happened just before (episodes cut there are bootstrapped like
/// any rollout end); the base policy's own random stream (the DP's sampler noise) is stored in
/// the checkpoint. So the run after a checkpoint is a pure function of the checkpoint, and a
/// resumed run continues exactly as the uninterrupted one.
pub struct Trainer<'e, V: VecEnv + ?Sized> {
    cfg: PpoConfig,
    venv: &'e mut V,
    base: Option<&'e mut dyn ChunkPolicy>,
    rh: Option<RecedingHorizon>,
    ac: ActorCritic,
    opt: Optimisers,
    ret_norm: Option<ReturnNormalizer>,
    storage: RolloutStorage,
    obs: Vec<f32>,
    held: Vec<f32>,
    iteration: usize,
    env_steps: u64,
    needs_env_reset: bool,
}

/// What a trainer has learned so far: fresh for [`Trainer::new`], a checkpoint's for
/// [`Trainer::resume`].
struct LearnerState {
    ac: ActorCritic,
    opt: Optimisers,
    reward_norm_stats: Option<[f64; 3]>,
    iteration: usize,
    env_steps: u64,
}

impl<'e, V: VecEnv + ?Sized> Trainer<'e, V> {
    /// A fresh trainer. `base` must be `Some` in the residual modes and `None` in `Scratch`.
    pub fn new(
        cfg: &PpoConfig,
        venv: &'e mut V,
        base: Option<&'e mut dyn ChunkPolicy>,
    ) -> Result<Self> {
        cfg.validate()?;
        let (d_o, d_a) = (venv.observation_space().dim(), venv.action_space().dim());
        let ac = ActorCritic::new(cfg, d_o, d_a)?;
        let opt = Optimisers::new(&ac, cfg.adam_eps)?;
        let state = LearnerState {
            ac,
            opt,
            reward_norm_stats: None,
            iteration: 0,
            env_steps: 0,
        };
        Self::assemble(cfg.clone(), venv, base, state)
    }

    /// A trainer that continues from a checkpoint (see the type docs for why it continues
    /// identically).
    pub fn resume(
        path: &Path,
        venv: &'e mut V,
        base: Option<&'e mut dyn ChunkPolicy>,
    ) -> Result<Self> {
        let ck = Checkpoint::load(path)?;
        let opt = ck.optimisers()?;
        check_len(
            "checkpoint obs_dim vs env",
            venv.observation_space().dim(),
            ck.agent.obs_dim(),
        )?;
        check_len(
            "checkpoint action_dim vs env",
            venv.action_space().dim(),
            ck.agent.action_dim(),
        )?;
        let state = LearnerState {
            ac: ck.agent,
            opt,
            reward_norm_stats: ck.reward_norm_stats,
            iteration: ck.iteration,
            env_steps: ck.env_steps,
        };
        let mut tr = Self::assemble(ck.config, venv, base, state)?;
        // The base policy's noise continues where it was (a checkpoint without it predates it).
        if let (Some(state), Some(b)) = (&ck.base_rng_state, tr.base.as_deref_mut()) {
            b.set_rng_state(state)?;
        }
        Ok(tr)
    }

    fn assemble(
        cfg: PpoConfig,
        venv: &'e mut V,
        base: Option<&'e mut dyn ChunkPolicy>,
        state: LearnerState,
    ) -> Result<Self> {
        let LearnerState {
            ac,
            opt,
            reward_norm_stats,
            iteration,
            env_steps,
        } = state;
        let (n, d_o, d_a) = (
            venv.num_envs(),
            venv.observation_space().dim(),
            venv.action_space().dim(),
        );
        let rh = match (cfg.mode, &base) {
            (ResidualMode::Scratch, Some(_)) => {
                return Err(invalid("base", "the scratch mode takes no base policy"))
            }
            (ResidualMode::Scratch, None) => None,
            (_, None) => return Err(invalid("base", "the residual modes need a base policy")),
            (_, Some(p)) => {
                let spec = p.chunk_spec();
                check_len("base policy obs_dim vs env", d_o, spec.obs_dim)?;
                check_len("base policy action_dim vs env", d_a, spec.action_dim)?;
                Some(RecedingHorizon::new(spec, cfg.exec_horizon, n)?)
            }
        };
        let ret_norm = match (cfg.reward_norm, reward_norm_stats) {
            (false, _) => None,
            (true, stats) => {
                let mut rn = ReturnNormalizer::new(n, cfg.gamma, cfg.reward_clip)?;
                if let Some(s) = stats {
                    rn.set_stats(s)?;
                }
                Some(rn)
            }
        };
        Ok(Self {
            ret_norm,
            storage: RolloutStorage::new(cfg.num_steps, n, d_o, d_a),
            cfg,
            venv,
            base,
            rh,
            ac,
            opt,
            obs: Vec::new(),
            held: vec![0.0; n * d_a],
            iteration,
            env_steps,
            needs_env_reset: true,
        })
    }

    /// The actor-critic being trained.
    pub fn agent(&self) -> &ActorCritic {
        &self.ac
    }

    /// The resolved config.
    pub fn config(&self) -> &PpoConfig {
        &self.cfg
    }

    /// The last iteration's rollout.
    pub fn storage(&self) -> &RolloutStorage {
        &self.storage
    }

    /// Iterations completed.
    pub fn iteration(&self) -> usize {
        self.iteration
    }

    /// Env steps consumed.
    pub fn env_steps(&self) -> u64 {
        self.env_steps
    }

    /// The iteration budget `max(1, total_env_steps / (num_steps · num_envs))`.
    pub fn num_iterations(&self) -> usize {
        let per = (self.cfg.num_steps * self.venv.num_envs()) as u64;
        ((self.cfg.total_env_steps / per) as usize).max(1)
    }

    /// Writes a checkpoint (atomically and durably), with the base policy's random stream.
    /// The envs restart at the next iteration, as they do after resuming from it.
    pub fn save_checkpoint(&mut self, path: &Path) -> Result<()> {
        let base_rng = self.base.as_deref().and_then(|b| b.rng_state());
        let st = checkpoint::SavedState {
            reward_norm_stats: self.ret_norm.as_ref().map(ReturnNormalizer::stats),
            base_rng_state: base_rng.as_deref(),
            iteration: self.iteration,
            env_steps: self.env_steps,
        };
        checkpoint::save(path, &self.cfg, &self.ac, &self.opt, &st)?;
        self.needs_env_reset = true;
        Ok(())
    }

    /// Evaluates the deterministic policy (mean residual, frozen normaliser) on `seeds`, using
    /// the training vector env; the envs restart at the next iteration.
    pub fn evaluate(&mut self, seeds: &[u64]) -> Result<EvalReport>
    where
        V::Metrics: resdock_env::EpisodeLabel,
    {
        self.needs_env_reset = true;
        let space = self.venv.action_space().clone();
        let n = self.venv.num_envs();
        let base = self.base.as_deref_mut().map(|b| b as &mut dyn ChunkPolicy);
        let mut policy = ComposedPolicy::new(
            Some(&self.ac),
            base,
            self.cfg.effective_alpha(),
            self.cfg.exec_horizon,
            &space,
            n,
        )?;
        Ok(evaluate(&mut policy, &mut *self.venv, seeds)?)
    }

    /// One iteration: a rollout of `num_steps × num_envs` composed actions, GAE, and the PPO
    /// update.
    pub fn iterate(&mut self) -> Result<IterationMetrics> {
        let t0 = Instant::now();
        let cfg = self.cfg.clone();
        let n = self.venv.num_envs();
        let (d_o, d_a) = (self.storage.obs_dim, self.storage.action_dim);
        let space = self.venv.action_space().clone();
        let alpha = cfg.effective_alpha();
        let mut rng =
            ChaCha8Rng::seed_from_u64(derive_seed(cfg.seed ^ RNG_SALT, self.iteration as u64));
        if self.needs_env_reset {
            self.obs = self
                .venv
                .reset(derive_seed(cfg.seed ^ ENV_SALT, self.iteration as u64))?;
            if let Some(rh) = &mut self.rh {
                rh.reset(&self.obs)?;
            }
            if let Some(rn) = &mut self.ret_norm {
                rn.reset_returns();
            }
            self.needs_env_reset = false;
        }
        let log_std: Vec<f32> = self.ac.actor().log_std().to_vec1()?;
        let std: Vec<f32> = log_std.iter().map(|l| l.exp()).collect();
        let lp_const: f64 = log_std.iter().map(|&l| l as f64 + HALF_LN_2PI).sum();
        let mut obs_norm = vec![0f32; n * d_o];
        let mut base = vec![0f32; n * d_a];
        let mut u = vec![0f32; n * d_a];
        let mut actions = vec![0f32; n * d_a];
        let (mut clipped, mut episodes, mut successes, mut decisions) =
            (0usize, 0usize, 0usize, 0usize);
        let mut mean_abs = 0f64;
        let (mut ret_sum, mut len_sum) = (0f64, 0f64);
        let mut time = IterationTimes::default();
        for t in 0..cfg.num_steps {
            let tb = Instant::now();
            match (&mut self.rh, &mut self.base) {
                (Some(rh), Some(p)) => rh.next_actions(&mut **p, &mut base)?,
                _ => base.iter_mut().for_each(|b| *b = 0.0),
            }
            let tn = Instant::now();
            time.base += (tn - tb).as_secs_f64();
            self.ac.normalizer_mut().update(&self.obs)?;
            self.ac.normalizer().normalize(&self.obs, &mut obs_norm)?;
            let mean = self.ac.residual_mean(&obs_norm, &base, n)?;
            let values = self.ac.values(&obs_norm, n)?;
            time.nets += tn.elapsed().as_secs_f64();
            let row = t * n;
            for e in 0..n {
                let decision = match (cfg.mode, &self.rh) {
                    (ResidualMode::ChunkLevel, Some(rh)) => rh.replanned(e),
                    _ => true,
                };
                let (i, r) = (row + e, e * d_a..(e + 1) * d_a);
                self.storage.decisions[i] = decision;
                if decision {
                    decisions += 1;
                    let mut quad = 0f64;
                    for j in 0..d_a {
                        mean_abs += mean[e * d_a + j].abs() as f64;
                        let z: f32 = rng.sample(StandardNormal);
                        self.held[e * d_a + j] = mean[e * d_a + j] + std[j] * z;
                        quad += 0.5 * (z as f64) * (z as f64);
                    }
                    self.storage.log_probs[i] = (-quad - lp_const) as f32;
                }
                u[r.clone()].copy_from_slice(&self.held[r.clone()]);
                self.storage.residuals[i * d_a..(i + 1) * d_a]
                    .copy_from_slice(&self.held[r.clone()]);
                self.storage.base_actions[i * d_a..(i + 1) * d_a].copy_from_slice(&base[r]);
                self.storage.values[i] = values[e];
            }
            self.storage.obs[row * d_o..(row + n) * d_o].copy_from_slice(&obs_norm);
            clipped += compose(&base, &u, alpha, &space, &mut actions)?;
            let te = Instant::now();
            let step = self.venv.step(&actions)?;
            time.env += te.elapsed().as_secs_f64();
            let mut final_obs = Vec::new();
            let mut final_idx = Vec::new();
            for e in 0..n {
                let i = row + e;
                self.storage.rewards[i] = step.rewards[e];
                self.storage.terminated[i] = step.terminated[e];
                self.storage.truncated[i] = step.truncated[e];
                self.storage.final_values[i] = 0.0;
                if let Some(ep) = &step.episodes[e] {
                    episodes += 1;
                    successes += ep.final_info.success as usize;
                    ret_sum += ep.episode_return;
                    len_sum += ep.length as f64;
                    if step.truncated[e] && !step.terminated[e] {
                        final_obs.extend_from_slice(&ep.final_obs);
                        final_idx.push(i);
                    }
                }
            }
            if let Some(rn) = &mut self.ret_norm {
                let done: Vec<bool> = (0..n)
                    .map(|e| step.terminated[e] || step.truncated[e])
                    .collect();
                rn.apply(&mut self.storage.rewards[row..row + n], &done)?;
            }
            if !final_idx.is_empty() {
                let mut fo = vec![0f32; final_obs.len()];
                self.ac.normalizer().normalize(&final_obs, &mut fo)?;
                for (v, &i) in self
                    .ac
                    .values(&fo, final_idx.len())?
                    .into_iter()
                    .zip(&final_idx)
                {
                    self.storage.final_values[i] = v;
                }
            }
            if let Some(rh) = &mut self.rh {
                let resets: Vec<bool> = (0..n)
                    .map(|e| step.terminated[e] || step.truncated[e])
                    .collect();
                rh.observe(&step.obs, &resets)?;
            }
            self.obs = step.obs;
        }
        let tu = Instant::now();
        self.ac.normalizer().normalize(&self.obs, &mut obs_norm)?;
        let next_values = self.ac.values(&obs_norm, n)?;
        let s = &self.storage;
        let (adv, ret) = compute_gae(&GaeInput {
            num_steps: cfg.num_steps,
            num_envs: n,
            rewards: &s.rewards,
            values: &s.values,
            terminated: &s.terminated,
            truncated: &s.truncated,
            final_values: &s.final_values,
            decisions: &s.decisions,
            next_values: &next_values,
            gamma: cfg.gamma,
            lambda: cfg.gae_lambda,
            bootstrap_truncated: cfg.bootstrap_truncated,
        })?;
        let lr_frac = match cfg.lr_schedule {
            LrSchedule::Constant => 1.0,
            LrSchedule::Linear => 1.0 - self.iteration as f64 / self.num_iterations() as f64,
        };
        let critic_only = self.iteration < cfg.critic_warmup_iters;
        let update = ppo_update(
            &self.ac,
            &mut self.opt,
            &self.storage,
            &adv,
            &ret,
            &cfg,
            lr_frac.max(0.0),
            critic_only,
            &mut rng,
        )?;
        time.update = tu.elapsed().as_secs_f64();
        time.total = t0.elapsed().as_secs_f64();
        self.iteration += 1;
        let steps = (cfg.num_steps * n) as u64;
        self.env_steps += steps;
        let nan_if_none = |x: f64| {
            if episodes == 0 {
                f64::NAN
            } else {
                x / episodes as f64
            }
        };
        let std_after: Vec<f32> = self.ac.std()?;
        Ok(IterationMetrics {
            iteration: self.iteration,
            env_steps: self.env_steps,
            sps: steps as f64 / time.total.max(1e-9),
            episodes,
            train_success_rate: nan_if_none(successes as f64),
            episode_return: nan_if_none(ret_sum),
            episode_length: nan_if_none(len_sum),
            action_clip_fraction: clipped as f64 / (steps as f64 * d_a as f64),
            std: std_after.iter().map(|&s| s as f64).sum::<f64>() / d_a as f64,
            residual_mean_abs: mean_abs / (decisions.max(1) * d_a) as f64,
            lr_frac,
            update,
            time,
        })
    }
}

/// Trains a policy with PPO on `venv`: the residual of `base` (per-step or chunk-level), or
/// from scratch when `base` is `None` and `config.mode` is `Scratch`.
///
/// Evaluates the deterministic policy on `config.eval_seeds` at the start, every `eval_every`
/// env steps and at the end; writes `eval.csv` (`env_steps,iteration,success_rate,ci_low,
/// ci_high,avg_steps,avg_steps_success,mean_return,episodes`), `metrics.csv` (the namespaced
/// [`IterationMetrics::named`]), `config.json`, and checkpoints
/// (`checkpoints/iter_XXXXXX.safetensors` every `checkpoint_every` iterations and
/// `checkpoints/final.safetensors`) into `opts.run_dir`.
pub fn train<'e, V: VecEnv + ?Sized>(
    config: &PpoConfig,
    venv: &'e mut V,
    base: Option<&'e mut dyn ChunkPolicy>,
    mut opts: TrainOptions<'_>,
) -> Result<TrainReport>
where
    V::Metrics: resdock_env::EpisodeLabel,
{
    let t0 = Instant::now();
    let mut trainer = match &opts.resume {
        Some(path) => {
            let tr = Trainer::resume(path, venv, base)?;
            let same = PpoConfig {
                total_env_steps: config.total_env_steps,
                ..tr.config().clone()
            };
            if &same != config {
                return Err(invalid(
                    "resume",
                    "the checkpoint's config differs from the given one (beyond total_env_steps)",
                ));
            }
            let mut tr = tr;
            tr.cfg.total_env_steps = config.total_env_steps;
            tr
        }
        None => Trainer::new(config, venv, base)?,
    };
    let cfg = trainer.config().clone();
    let run_dir = opts.run_dir.clone();
    // A resumed run keeps the CSV rows of the work its checkpoint holds (written by the runs
    // before it, however many); later rows, of work it redoes, are dropped and written anew.
    let (eval_prefix, metrics_prefix) = match (&opts.resume, &run_dir) {
        (Some(_), Some(dir)) => (
            rows_upto(&dir.join("eval.csv"), EVAL_CSV_HEADER, trainer.env_steps()),
            rows_upto(
                &dir.join("metrics.csv"),
                &metrics_header(),
                trainer.env_steps(),
            ),
        ),
        _ => (Vec::new(), Vec::new()),
    };
    if let Some(dir) = &run_dir {
        let json =
            serde_json::to_string_pretty(&cfg).map_err(|e| invalid("config", e.to_string()))?;
        write_atomic(&dir.join("config.json"), json.as_bytes())?;
    }
    let mut evals = Vec::new();
    let mut metrics = Vec::new();
    let do_eval = !cfg.eval_seeds.is_empty();
    let eval_at = |tr: &mut Trainer<'_, V>, evals: &mut Vec<EvalPoint>| -> Result<()> {
        let report = tr.evaluate(&cfg.eval_seeds)?;
        evals.push(EvalPoint {
            env_steps: tr.env_steps(),
            iteration: tr.iteration(),
            report,
        });
        if let Some(dir) = &run_dir {
            write_eval_csv(&dir.join("eval.csv"), &eval_prefix, evals)?;
        }
        Ok(())
    };
    if do_eval && trainer.iteration() == 0 {
        eval_at(&mut trainer, &mut evals)?;
    }
    let total = trainer.num_iterations();
    while trainer.iteration() < total {
        let before = trainer.env_steps();
        let m = trainer.iterate()?;
        if let Some(cb) = opts.progress.as_mut() {
            cb(&m);
        }
        metrics.push(m);
        if let Some(dir) = &run_dir {
            write_metrics_csv(&dir.join("metrics.csv"), &metrics_prefix, &metrics)?;
        }
        let last = trainer.iteration() == total;
        let crossed =
            cfg.eval_every > 0 && trainer.env_steps() / cfg.eval_every > before / cfg.eval_every;
        if do_eval && (crossed || last) {
            eval_at(&mut trainer, &mut evals)?;
        }
        if let Some(dir) = &run_dir {
            if cfg.checkpoint_every > 0 && trainer.iteration() % cfg.checkpoint_every == 0 {
                trainer.save_checkpoint(
                    &dir.join("checkpoints")
                        .join(format!("iter_{:06}.safetensors", trainer.iteration())),
                )?;
            }
        }
        let stop = opts
            .stop
            .as_ref()
            .is_some_and(|s| s.load(std::sync::atomic::Ordering::SeqCst));
        if stop && trainer.iteration() < total {
            let checkpoint = match &run_dir {
                Some(dir) => {
                    let path = dir
                        .join("checkpoints")
                        .join(format!("iter_{:06}.safetensors", trainer.iteration()));
                    if !path.exists() {
                        trainer.save_checkpoint(&path)?;
                    }
                    Some(path)
                }
                None => None,
            };
            return Err(PpoError::Interrupted {
                iteration: trainer.iteration(),
                env_steps: trainer.env_steps(),
                checkpoint,
            });
        }
    }
    // After the loop, also for a run resumed from its last iteration's checkpoint (one killed
    // before it wrote `final`, which then trains nothing).
    if let Some(dir) = &run_dir {
        trainer.save_checkpoint(&dir.join("checkpoints").join("final.safetensors"))?;
    }
    Ok(TrainReport {
        iterations: trainer.iteration(),
        env_steps: trainer.env_steps(),
        evals,
        metrics,
        agent: trainer.ac.clone(),
        wall_seconds: t0.elapsed().as_secs_f64(),
    })
}

/// The header of `eval.csv`.
use resdock_residual::CURVE_CSV_HEADER as EVAL_CSV_HEADER;

/// The header of `metrics.csv`: the names of [`IterationMetrics::named`].
fn metrics_header() -> String {
    IterationMetrics::default()
        .named()
        .iter()
        .map(|(k, _)| *k)
        .collect::<Vec<_>>()
        .join(",")
}

/// The rows of the CSV at `path` whose `env_steps` column is at most `upto`, as written; none
/// if the file is missing or has another header (another version's file).
fn rows_upto(path: &Path, header: &str, upto: u64) -> Vec<String> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Vec::new();
    };
    let mut lines = text.lines();
    if lines.next() != Some(header) {
        return Vec::new();
    }
    let Some(col) = header.split(',').position(|h| h == "env_steps") else {
        return Vec::new();
    };
    lines
        .filter(|l| {
            l.split(',')
                .nth(col)
                .and_then(|v| v.parse::<f64>().ok())
                .is_some_and(|v| v <= upto as f64)
        })
        .map(str::to_string)
        .collect()
}

/// `header`, the kept rows of earlier runs, then `rows`.
fn write_csv(
    path: &Path,
    header: &str,
    prefix: &[String],
    rows: impl Iterator<Item = String>,
) -> Result<()> {
    let mut s = format!("{header}\n");
    for l in prefix.iter().cloned().chain(rows) {
        s.push_str(&l);
        s.push('\n');
    }
    write_atomic(path, s.as_bytes())
}

fn write_eval_csv(path: &Path, prefix: &[String], evals: &[EvalPoint]) -> Result<()> {
    let rows = evals
        .iter()
        .map(|e| resdock_residual::curve_row(e.env_steps, e.iteration as u64, &e.report));
    write_csv(path, EVAL_CSV_HEADER, prefix, rows)
}

fn write_metrics_csv(path: &Path, prefix: &[String], metrics: &[IterationMetrics]) -> Result<()> {
    let rows = metrics.iter().map(|m| {
        m.named()
            .iter()
            .map(|(_, v)| v.to_string())
            .collect::<Vec<_>>()
            .join(",")
    });
    write_csv(path, &metrics_header(), prefix, rows)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{NetConfig, ObsNormConfig};
    use resdock_env::toy::{BiasedReach, BiasedReachConfig, BiasedReachExpert};
    use resdock_env::{BoxSpace, Env, Info, Step, SyncVecEnv};
    use resdock_residual::EvalPolicy;

    fn biased(n: usize) -> (SyncVecEnv<BiasedReach>, BiasedReachExpert) {
        let envs: Vec<_> = (0..n)
            .map(|_| BiasedReach::new(BiasedReachConfig::default()).unwrap())
            .collect();
        let expert = envs[0].expert();
        (SyncVecEnv::new(envs).unwrap(), expert)
    }

    fn tiny(mode: ResidualMode) -> PpoConfig {
        PpoConfig {
            seed: 11,
            mode,
            actor: NetConfig {
                hidden: vec![16, 16],
                output_gain: 0.01,
                ..NetConfig::default()
            },
            critic: NetConfig {
                hidden: vec![16, 16],
                ..NetConfig::default()
            },
            log_std_init: -1.0,
            exec_horizon: 4,
            num_steps: 16,
            update_epochs: 2,
            num_minibatches: 2,
            eval_seeds: vec![],
            ..PpoConfig::default()
        }
    }

    /// Law (near-zero init): with the default 2×512 actor, small-gain output and α = 0.1, the
    /// composed deterministic action at iteration 0 equals the base action within 1e-3.
    #[test]
    fn iteration_zero_composed_action_equals_base() {
        let (mut venv, mut expert) = biased(8);
        let mut expert2 = expert.clone();
        let cfg = PpoConfig::default();
        let ac = ActorCritic::new(&cfg, 4, 2).unwrap();
        let space = venv.action_space().clone();
        let mut composed = ComposedPolicy::new(
            Some(&ac),
            Some(&mut expert),
            cfg.alpha,
            cfg.exec_horizon,
            &space,
            8,
        )
        .unwrap();
        let mut alone = ComposedPolicy::new(
            None,
            Some(&mut expert2),
            cfg.alpha,
            cfg.exec_horizon,
            &space,
            8,
        )
        .unwrap();
        let mut obs = venv.reset(5).unwrap();
        composed.reset(&obs).unwrap();
        alone.reset(&obs).unwrap();
        let (mut a, mut b) = (vec![0.0; 16], vec![0.0; 16]);
        let all = [true; 8];
        let mut max_diff = 0f32;
        for _ in 0..30 {
            composed.act(&obs, &all, &mut a).unwrap();
            alone.act(&obs, &all, &mut b).unwrap();
            max_diff = a
                .iter()
                .zip(&b)
                .map(|(x, y)| (x - y).abs())
                .fold(max_diff, f32::max);
            let step = venv.step(&b).unwrap();
            let resets: Vec<bool> = (0..8).map(|i| step.done(i)).collect();
            composed.observe(&step.obs, &all, &resets).unwrap();
            alone.observe(&step.obs, &all, &resets).unwrap();
            obs = step.obs;
        }
        assert!(max_diff < 1e-3, "max |a − a_base| = {max_diff}");
        assert!(
            max_diff > 0.0,
            "the residual must not be exactly zero (it is a learned output)"
        );
    }

    /// Law (chunk-level mode): decisions happen exactly at chunk boundaries (every `T_exec`
    /// steps and right after a reset), and the stored residual is constant within a chunk.
    #[test]
    fn chunk_level_decisions_are_chunk_boundaries() {
        let (mut venv, mut expert) = biased(4);
        let cfg = PpoConfig {
            num_steps: 40,
            ..tiny(ResidualMode::ChunkLevel)
        };
        let mut tr = Trainer::new(&cfg, &mut venv, Some(&mut expert)).unwrap();
        tr.iterate().unwrap();
        let s = tr.storage();
        let (n, da) = (s.num_envs, s.action_dim);
        for e in 0..n {
            let mut since = 0;
            for t in 0..s.num_steps {
                let i = t * n + e;
                let ended_before = t > 0 && (s.terminated[i - n] || s.truncated[i - n]);
                let want = t == 0 || ended_before || since == cfg.exec_horizon;
                assert_eq!(s.decisions[i], want, "env {e} step {t}");
                if want {
                    since = 0;
                } else {
                    assert_eq!(
                        s.residuals[i * da..(i + 1) * da],
                        s.residuals[(i - n) * da..(i - n + 1) * da]
                    );
                }
                since += 1;
            }
        }
        assert!(s.decisions.iter().filter(|&&d| d).count() < s.decisions.len() / 2);
    }

    /// Law (resume): checkpoint after two iterations, resume, and the next update is
    /// bit-identical to the uninterrupted run's (metrics and every parameter).
    #[test]
    fn resume_from_checkpoint_continues_identically() {
        resume_continues_identically(
            PpoConfig {
                obs_norm: ObsNormConfig::Running,
                ..tiny(ResidualMode::PerStep)
            },
            "plain",
        );
    }

    /// The same law with the reward scaled by the running return std: its statistics travel
    /// in the checkpoint.
    #[test]
    fn resume_with_reward_norm_continues_identically() {
        let cfg = PpoConfig {
            obs_norm: ObsNormConfig::Running,
            reward_norm: true,
            reward_clip: 5.0,
            ..tiny(ResidualMode::PerStep)
        };
        resume_continues_identically(cfg, "reward_norm");
    }

    fn resume_continues_identically(cfg: PpoConfig, tag: &str) {
        let dir =
            std::env::temp_dir().join(format!("resdock_ppo_resume_{tag}_{}", std::process::id()));
        let path = dir.join("ck.safetensors");
        let (mut venv, mut expert) = biased(4);
        let mut a = Trainer::new(&cfg, &mut venv, Some(&mut expert)).unwrap();
        a.iterate().unwrap();
        a.iterate().unwrap();
        a.save_checkpoint(&path).unwrap();
        let ma = a.iterate().unwrap();
        let pa: Vec<Vec<f32>> = a
            .agent()
            .named_vars()
            .iter()
            .map(|(_, v)| v.as_tensor().flatten_all().unwrap().to_vec1().unwrap())
            .collect();
        let norm_a = a.agent().normalizer().clone();

        let (mut venv2, mut expert2) = biased(4);
        let mut b = Trainer::resume(&path, &mut venv2, Some(&mut expert2)).unwrap();
        assert_eq!(b.iteration(), 2);
        let mb = b.iterate().unwrap();
        let pb: Vec<Vec<f32>> = b
            .agent()
            .named_vars()
            .iter()
            .map(|(_, v)| v.as_tensor().flatten_all().unwrap().to_vec1().unwrap())
            .collect();
        assert_eq!(ma.update, mb.update);
        assert_eq!(ma.env_steps, mb.env_steps);
        assert_eq!(pa, pb);
        assert_eq!(&norm_a, b.agent().normalizer());
        assert_eq!(
            a.ret_norm.as_ref().map(ReturnNormalizer::stats),
            b.ret_norm.as_ref().map(ReturnNormalizer::stats)
        );
        assert_eq!(a.ret_norm.is_some(), cfg.reward_norm);
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Law (reward scaling): the rewards stored for GAE are the env's rewards divided by the
    /// normaliser's std and clipped, so with a clip that never binds their ratio to the raw
    /// rewards of the same rollout is one positive constant per step.
    #[test]
    fn reward_norm_stores_scaled_rewards() {
        let raw_cfg = PpoConfig {
            num_steps: 100,
            ..tiny(ResidualMode::PerStep)
        };
        let cfg = PpoConfig {
            reward_norm: true,
            reward_clip: 1e6,
            ..raw_cfg.clone()
        };
        // an unbiased expert reaches the goal, so the sparse reward shows up
        let unbiased = || {
            let envs: Vec<_> = (0..4)
                .map(|_| {
                    BiasedReach::new(BiasedReachConfig {
                        bias: 0.0,
                        ..Default::default()
                    })
                    .unwrap()
                })
                .collect();
            let expert = envs[0].expert();
            (SyncVecEnv::new(envs).unwrap(), expert)
        };
        let (mut v1, mut e1) = unbiased();
        let (mut v2, mut e2) = unbiased();
        let mut raw = Trainer::new(&raw_cfg, &mut v1, Some(&mut e1)).unwrap();
        let mut scaled = Trainer::new(&cfg, &mut v2, Some(&mut e2)).unwrap();
        raw.iterate().unwrap();
        scaled.iterate().unwrap();
        let (r, s) = (&raw.storage().rewards, &scaled.storage().rewards);
        let n = raw.storage().num_envs;
        let mut nonzero = 0;
        for t in 0..raw.storage().num_steps {
            let ratios: Vec<f32> = (0..n)
                .filter(|&e| r[t * n + e].abs() > 1e-6)
                .map(|e| s[t * n + e] / r[t * n + e])
                .collect();
            nonzero += ratios.len();
            for w in ratios.windows(2) {
                assert!(
                    (w[0] - w[1]).abs() <= 1e-4 * w[0].abs(),
                    "step {t}: ratios {ratios:?}"
                );
            }
            assert!(ratios.iter().all(|&q| q > 0.0 && q.is_finite()));
        }
        assert!(nonzero > 0, "the toy env must give some reward");
        assert_ne!(r, s, "the scaled rewards must differ from the raw ones");
    }

    /// Law (critic warm-up): during the warm-up iterations the actor (weights and log-std) is
    /// bit-identical to its initialisation while the critic moves; after them the actor moves.
    #[test]
    fn critic_warmup_freezes_the_actor_then_releases_it() {
        let cfg = PpoConfig {
            critic_warmup_iters: 2,
            target_kl: None,
            ..tiny(ResidualMode::PerStep)
        };
        let (mut venv, mut expert) = biased(4);
        let mut tr = Trainer::new(&cfg, &mut venv, Some(&mut expert)).unwrap();
        let params = |tr: &Trainer<'_, SyncVecEnv<BiasedReach>>, prefix: &str| -> Vec<Vec<f32>> {
            tr.agent()
                .named_vars()
                .iter()
                .filter(|(k, _)| k.starts_with(prefix))
                .map(|(_, v)| v.as_tensor().flatten_all().unwrap().to_vec1().unwrap())
                .collect()
        };
        let (actor0, critic0) = (params(&tr, "actor"), params(&tr, "critic"));
        assert!(!actor0.is_empty() && !critic0.is_empty());
        for _ in 0..2 {
            let m = tr.iterate().unwrap();
            assert_eq!(m.update.actor_grad_norm, 0.0);
            assert!(m.update.minibatch_steps > 0);
        }
        assert_eq!(
            params(&tr, "actor"),
            actor0,
            "the actor moved during the warm-up"
        );
        assert_ne!(
            params(&tr, "critic"),
            critic0,
            "the critic did not learn during the warm-up"
        );
        let m = tr.iterate().unwrap();
        assert!(m.update.actor_grad_norm > 0.0);
        assert_ne!(
            params(&tr, "actor"),
            actor0,
            "the actor did not move after the warm-up"
        );
    }

    /// A base policy that draws random numbers: the biased expert's chunks plus noise from a
    /// counter-based stream, whose position is its `rng_state`.
    struct NoisyBase {
        inner: BiasedReachExpert,
        draws: u64,
    }

    impl ChunkPolicy for NoisyBase {
        fn chunk_spec(&self) -> resdock_env::ChunkSpec {
            self.inner.chunk_spec()
        }
        fn predict_chunk(
            &mut self,
            obs_history: &[f32],
            batch: usize,
            chunk: &mut [f32],
        ) -> resdock_env::Result<()> {
            self.inner.predict_chunk(obs_history, batch, chunk)?;
            for a in chunk.iter_mut() {
                self.draws += 1;
                let u = (derive_seed(77, self.draws) >> 40) as f32 / (1u64 << 24) as f32;
                *a = (*a + 0.2 * (u - 0.5)).clamp(-1.0, 1.0);
            }
            Ok(())
        }
        fn rng_state(&self) -> Option<Vec<u8>> {
            Some(self.draws.to_le_bytes().to_vec())
        }
        fn set_rng_state(&mut self, state: &[u8]) -> resdock_env::Result<()> {
            self.draws = u64::from_le_bytes(state.try_into().map_err(|_| {
                resdock_env::EnvError::InvalidConfig {
                    key: "rng_state",
                    reason: "8 bytes".into(),
                }
            })?);
            Ok(())
        }
    }

    /// The final checkpoint's tensors, `eval.csv`, and `metrics.csv` rows.
    type Outputs = (Vec<(String, Vec<f64>)>, String, Vec<String>);

    /// What `train` leaves in a directory: the final checkpoint's tensors, `eval.csv`, and
    /// `metrics.csv` without its wall-clock columns.
    fn outputs(dir: &Path) -> Outputs {
        let bytes = std::fs::read(dir.join("checkpoints/final.safetensors")).unwrap();
        let mut t: Vec<(String, Vec<f64>)> =
            candle_core::safetensors::load_buffer(&bytes, &candle_core::Device::Cpu)
                .unwrap()
                .into_iter()
                .map(|(k, v)| {
                    (
                        k,
                        v.to_dtype(candle_core::DType::F64)
                            .unwrap()
                            .flatten_all()
                            .unwrap()
                            .to_vec1()
                            .unwrap(),
                    )
                })
                .collect();
        t.sort_by(|a, b| a.0.cmp(&b.0));
        let metrics = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
        let header: Vec<&str> = metrics.lines().next().unwrap().split(',').collect();
        let keep: Vec<usize> = (0..header.len())
            .filter(|&i| !(header[i].starts_with("time/") || header[i] == "charts/sps"))
            .collect();
        let rows = metrics
            .lines()
            .map(|l| {
                keep.iter()
                    .map(|&i| l.split(',').nth(i).unwrap())
                    .collect::<Vec<_>>()
                    .join(",")
            })
            .collect();
        (
            t,
            std::fs::read_to_string(dir.join("eval.csv")).unwrap(),
            rows,
        )
    }

    /// Law (resume after a kill is invisible, twice over): a run "killed" during iteration 3
    /// (its directory copied as it was on disk then: checkpoint 2, and CSVs that already hold
    /// iteration 3's rows) and resumed, then killed again during iteration 4 and resumed, ends
    /// with the uninterrupted run's final checkpoint, Fig. 4 curve and metrics (all but the
    /// wall-clock columns), bit for bit — with a base policy whose noise stream travels in the
    /// checkpoints. Resuming from the last iteration's checkpoint (killed before `final` was
    /// written) writes the same `final`.
    #[test]
    fn train_resumed_after_kills_is_bit_identical() {
        let root = std::env::temp_dir().join(format!("resdock_ppo_kill_{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let cfg = PpoConfig {
            total_env_steps: 5 * 16 * 4,
            checkpoint_every: 1,
            eval_every: 2 * 16 * 4,
            eval_seeds: vec![500, 501, 502],
            ..tiny(ResidualMode::PerStep)
        };
        let noisy = || {
            let (venv, expert) = biased(4);
            (
                venv,
                NoisyBase {
                    inner: expert,
                    draws: 0,
                },
            )
        };
        let copy = |from: &Path, to: &Path| {
            std::fs::create_dir_all(to.join("checkpoints")).unwrap();
            for f in ["eval.csv", "metrics.csv"] {
                std::fs::copy(from.join(f), to.join(f)).unwrap();
            }
            for e in std::fs::read_dir(from.join("checkpoints")).unwrap() {
                let e = e.unwrap();
                std::fs::copy(e.path(), to.join("checkpoints").join(e.file_name())).unwrap();
            }
        };
        // One run writing into `dir`, from `resume`, that snapshots `dir` into `kill_to` after
        // iteration `kill_at`'s update (before its evaluation and checkpoint).
        let run = |dir: &Path, resume: Option<PathBuf>, kill_at: usize, kill_to: &Path| {
            let (mut venv, mut base) = noisy();
            let (d, k) = (dir.to_path_buf(), kill_to.to_path_buf());
            let opts = TrainOptions {
                run_dir: Some(dir.to_path_buf()),
                resume,
                progress: Some(Box::new(move |m: &IterationMetrics| {
                    if m.iteration == kill_at {
                        copy(&d, &k);
                    }
                })),
                ..Default::default()
            };
            train(&cfg, &mut venv, Some(&mut base), opts).unwrap();
        };
        let (a, b, c) = (root.join("a"), root.join("b"), root.join("c"));
        run(&a, None, 3, &b);
        assert!(
            !b.join("checkpoints/iter_000003.safetensors").exists()
                && b.join("checkpoints/iter_000002.safetensors").exists()
        );
        run(
            &b,
            Some(b.join("checkpoints/iter_000002.safetensors")),
            4,
            &c,
        );
        run(
            &c,
            Some(c.join("checkpoints/iter_000003.safetensors")),
            0,
            &root,
        );
        assert_eq!(outputs(&c), outputs(&a));
        // Killed after the last periodic checkpoint, before `final`.
        let d = root.join("d");
        copy(&a, &d);
        std::fs::remove_file(d.join("checkpoints/final.safetensors")).unwrap();
        run(
            &d,
            Some(d.join("checkpoints/iter_000005.safetensors")),
            0,
            &root,
        );
        assert_eq!(outputs(&d), outputs(&a));
        let _ = std::fs::remove_dir_all(&root);
    }

    /// Law (graceful stop): a stop requested during iteration 2 ends `train` after that
    /// iteration with `Interrupted`, a checkpoint of exactly that state on disk, and resuming
    /// from it finishes the budget.
    #[test]
    fn stop_flag_checkpoints_and_resumes() {
        use std::sync::atomic::{AtomicBool, Ordering};
        use std::sync::Arc;
        let dir = std::env::temp_dir().join(format!("resdock_ppo_stop_{}", std::process::id()));
        let cfg = PpoConfig {
            total_env_steps: 5 * 16 * 4,
            checkpoint_every: 0,
            ..tiny(ResidualMode::PerStep)
        };
        let (mut venv, mut expert) = biased(4);
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let opts = TrainOptions {
            run_dir: Some(dir.clone()),
            progress: Some(Box::new(move |m: &IterationMetrics| {
                flag.store(m.iteration == 2, Ordering::SeqCst)
            })),
            stop: Some(stop),
            ..Default::default()
        };
        let err = train(&cfg, &mut venv, Some(&mut expert), opts).unwrap_err();
        let PpoError::Interrupted {
            iteration,
            env_steps,
            checkpoint: Some(ck),
        } = err
        else {
            panic!("want Interrupted, got {err}")
        };
        assert_eq!((iteration, env_steps), (2, 2 * 16 * 4));
        assert!(ck.exists() && !dir.join("checkpoints/final.safetensors").exists());
        let (mut venv2, mut expert2) = biased(4);
        let opts = TrainOptions {
            run_dir: Some(dir.clone()),
            resume: Some(ck),
            ..Default::default()
        };
        let rep = train(&cfg, &mut venv2, Some(&mut expert2), opts).unwrap();
        assert_eq!((rep.iterations, rep.env_steps), (5, 5 * 16 * 4));
        assert!(dir.join("checkpoints/final.safetensors").exists());
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Law (typed errors): a missing or corrupt checkpoint is an error, not a panic; a scratch
    /// config with a base policy is rejected.
    #[test]
    fn bad_checkpoints_and_mismatched_modes_are_errors() {
        let (mut venv, mut expert) = biased(2);
        let missing = Path::new("/nonexistent/resdock/ck.safetensors");
        assert!(matches!(
            Trainer::resume(missing, &mut venv, None),
            Err(crate::PpoError::Io { .. })
        ));
        let dir = std::env::temp_dir().join(format!("resdock_ppo_bad_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bad = dir.join("bad.safetensors");
        std::fs::write(&bad, b"not a safetensors file").unwrap();
        assert!(matches!(
            Checkpoint::load(&bad),
            Err(crate::PpoError::Checkpoint { .. })
        ));
        let _ = std::fs::remove_dir_all(&dir);
        let scratch = PpoConfig {
            mode: ResidualMode::Scratch,
            ..tiny(ResidualMode::Scratch)
        };
        assert!(matches!(
            Trainer::new(&scratch, &mut venv, Some(&mut expert)),
            Err(crate::PpoError::InvalidConfig { key: "base", .. })
        ));
    }

    /// An env with reward 1 on every step that never terminates and is truncated every
    /// `len` steps; observations are uniform noise (no clock), so `V = 1/(1−γ)` everywhere.
    struct Forever {
        t: u32,
        len: u32,
        rng: ChaCha8Rng,
        obs_space: BoxSpace,
        act_space: BoxSpace,
    }

    impl Forever {
        fn new(len: u32) -> Self {
            Self {
                t: 0,
                len,
                rng: ChaCha8Rng::seed_from_u64(0),
                obs_space: BoxSpace::uniform(2, -1.0, 1.0).unwrap(),
                act_space: BoxSpace::uniform(1, -1.0, 1.0).unwrap(),
            }
        }
        fn obs(&mut self) -> Vec<f32> {
            (0..2).map(|_| self.rng.random_range(-1.0..1.0)).collect()
        }
    }

    impl Env for Forever {
        type Metrics = ();
        fn observation_space(&self) -> &BoxSpace {
            &self.obs_space
        }
        fn action_space(&self) -> &BoxSpace {
            &self.act_space
        }
        fn reset(&mut self, seed: Option<u64>) -> resdock_env::Result<(Vec<f32>, Info)> {
            if let Some(s) = seed {
                self.rng = ChaCha8Rng::seed_from_u64(s);
            }
            self.t = 0;
            Ok((self.obs(), Info::default()))
        }
        fn step(&mut self, _action: &[f32]) -> resdock_env::Result<Step> {
            self.t += 1;
            let truncated = self.t >= self.len;
            Ok(Step {
                obs: self.obs(),
                reward: 1.0,
                terminated: false,
                truncated,
                info: Info {
                    success: false,
                    episode_step: self.t,
                    metrics: (),
                },
            })
        }
    }

    fn learned_value(bootstrap_truncated: bool) -> f64 {
        let mut venv = SyncVecEnv::new((0..8).map(|_| Forever::new(5)).collect()).unwrap();
        let cfg = PpoConfig {
            gamma: 0.9,
            num_steps: 32,
            bootstrap_truncated,
            obs_norm: ObsNormConfig::None,
            critic: NetConfig {
                hidden: vec![32, 32],
                ..NetConfig::default()
            },
            total_env_steps: 80 * 32 * 8,
            ..tiny(ResidualMode::Scratch)
        };
        let mut tr = Trainer::new(&cfg, &mut venv, None).unwrap();
        for _ in 0..80 {
            tr.iterate().unwrap();
        }
        let mut rng = ChaCha8Rng::seed_from_u64(99);
        let probe: Vec<f32> = (0..200).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        let v = tr.agent().values(&probe, 100).unwrap();
        v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64
    }

    /// Infinite-horizon value test (as stable-baselines3): constant reward 1, only time-limit
    /// truncations → the learned value approaches `1/(1−γ) = 10`. Treating the truncation as a
    /// termination (no bootstrap) would learn the finite-horizon value (≈ 2.6) instead.
    #[test]
    fn infinite_horizon_value_approaches_one_over_one_minus_gamma() {
        let v = learned_value(true);
        assert!((v - 10.0).abs() < 1.0, "V = {v}, want ≈ 10");
        let wrong = learned_value(false);
        assert!(
            wrong < 5.0,
            "without the truncation bootstrap V = {wrong}, expected the finite-horizon value"
        );
    }
}
