//! # resdock-ppo — the PPO residual learner
//!
//! Trains the residual policy of the paper (§2.3, §2.5, §3.3, §3.4) with PPO on any
//! [`resdock_env::VecEnv`], on top of any frozen [`resdock_env::ChunkPolicy`] base:
//!
//! ```text
//! a_t = clip_A(a_base_t + α·u_t),   u_t ~ π_res(· | ô_t, a_base_t) = N(μ(ô_t, a_base_t), diag σ²)   (3)
//! L_PPO   = −E[min(r_t A_t, clip(r_t, 1−ε, 1+ε) A_t)] + c_v E[½(V(ô_t) − V̂_t)²] − c_e H(π)    (4)
//! L_total = L_PPO + λ1 E‖μ‖₁ + λ2 E‖μ‖₂²                                                      (5)
//! ```
//!
//! `r_t = π(u_t)/π_old(u_t)` is the ratio of the **pre-clip** sample (the clip to the action
//! space is counted in `charts/action_clip_fraction`), `ô` the normalised observation,
//! `A_t` GAE(γ, λ) that bootstraps truncated episodes from `V(final_obs)` (the typed
//! [`resdock_env::EpisodeRecord::final_obs`]) and terminated ones not at all.
//!
//! Modes ([`ResidualMode`]): `PerStep` (Resi, the method: a residual every control step, base
//! actions from [`resdock_env::RecedingHorizon`]); `ChunkLevel` (C-Resi: the residual is drawn at
//! chunk boundaries only and added to every executed action of the chunk; a PPO decision is the
//! chunk, its reward `Σ_{k<T_exec} γ^k r_{t+k}`, its discount `γ^{T_exec}` — the semi-MDP view,
//! which keeps the per-step γ of the other modes, so values are comparable across modes); and
//! `Scratch` (no base, α = 1, a CleanRL-style initialisation with log-std 0).
//!
//! ## Networks
//! Actor: MLP `[ô, a_base] → μ` (2 × 512, SiLU), orthogonal init (gain √2) with a small-gain
//! output layer (gain 1e-3) and zero biases, so `α·μ ≈ 5e-5` at iteration 0: the composed
//! action is the base action within 1e-3 (tested). State-independent learnable `log σ`, init −3.
//! Critic: a separate MLP `ô → V` (2 × 512, output gain 1) with its own Adam and learning rate;
//! it sees the observation only (eq. (4) writes `V_θ(o_t)`), so truncations can be bootstrapped
//! from the final observation without a base action for it.
//!
//! ## Defaults ([`PpoConfig::default`]) and why
//! | key | value | reason |
//! | --- | --- | --- |
//! | `alpha`, `log_std_init`, nets | 0.1, −3, 2×512 SiLU | the paper (§3.3) |
//! | `gamma` | 0.995 | ResiP uses 0.999 for ~700-step episodes; docking episodes are 100–250 steps, and `1/(1−γ) = 200` matches that horizon |
//! | `gae_lambda`, `clip_coef` | 0.95, 0.2 | ResiP (= CleanRL) |
//! | `actor_lr`, `critic_lr` | 3e-4, 5e-3 | ResiP: a fast critic matters with a sparse reward |
//! | `update_epochs`, `num_minibatches` | 10, 4 | ResiP runs 50 epochs of full-batch updates on a GPU; on a 2-core CPU 10 × 4 minibatches of 2 048 give as many gradient steps per sample at a fifth of the cost, and the KL stop ends most of ResiP's 50 epochs early anyway |
//! | `target_kl` | 0.1 | ResiP |
//! | `clip_value_loss` | false | value clipping does not help and can hurt (Andrychowicz et al. 2021) |
//! | `vf_coef`, `ent_coef` | 0.5, 0 | CleanRL; no entropy bonus, exploration is the learned σ (ResiP) |
//! | `l1_coef`, `l2_coef` | 1e-4, 1e-3 | the paper gives none; at `|μ| ≈ 1` (a 0.1 action correction) the penalty is ~1e-3, two orders below the normalised surrogate: it only prefers the smaller of equally good corrections |
//! | `max_grad_norm` | 1.0 | ResiP |
//! | `num_steps` | 128 | 64 envs × 128 = 8 192 samples per update, about one docking episode per env |
//! | `obs_norm` | running | frozen at evaluation, saved in the checkpoint; fixed statistics from the demonstrations are the alternative |
//!
//! ## The update's passes
//! The networks live in candle `Var`s, but [`ppo_update`] does not use candle's autograd: it
//! runs the actor's and critic's forward and backward passes by hand on flat buffers, one
//! `gemm` call per product, with the loss of eq. (4) + (5) differentiated in closed form
//! (2× faster than autograd, which spent more time on per-op overhead than in its GEMMs). The
//! autograd formulation is kept as the test oracle: same loss parts, same gradients, and
//! those match finite differences.
//!
//! ## Determinism and checkpoints
//! Every random draw comes from ChaCha8 streams derived from `seed` (see [`Trainer`]). A
//! checkpoint is one safetensors file (weights, Adam moments, normaliser statistics, the base
//! policy's random stream when it has one — the DP's sampler noise; the resolved config and
//! counters in its metadata), written atomically and durably; resuming from it continues
//! bit-identically, with the run directory's CSVs kept up to the checkpoint.
//!
//! ## Example
//! ```
//! use resdock_env::toy::{BiasedReach, BiasedReachConfig};
//! use resdock_env::SyncVecEnv;
//! use resdock_ppo::{train, NetConfig, PpoConfig, TrainOptions};
//!
//! let envs: Vec<_> = (0..4).map(|_| BiasedReach::new(BiasedReachConfig::default()).unwrap()).collect();
//! let mut expert = envs[0].expert();
//! let mut venv = SyncVecEnv::new(envs).unwrap();
//! let cfg = PpoConfig {
//!     actor: NetConfig { hidden: vec![32, 32], output_gain: 1e-3, ..NetConfig::default() },
//!     critic: NetConfig { hidden: vec![32, 32], ..NetConfig::default() },
//!     num_steps: 16,
//!     total_env_steps: 128,
//!     eval_seeds: vec![1, 2, 3],
//!     ..PpoConfig::default()
//! };
//! let report = train(&cfg, &mut venv, Some(&mut expert), TrainOptions::default()).unwrap();
//! assert_eq!(report.env_steps, 128);
//! let last = &report.evals.last().unwrap().report;
//! assert!(last.success_ci95.0 <= last.success_rate && last.success_rate <= last.success_ci95.1);
//! ```
#![warn(missing_docs)]
#![forbid(unsafe_code)]

mod actor;
mod adam;
mod agent;
mod checkpoint;
mod config;
mod critic;
mod error;
mod fused;
mod gae;
#[cfg(test)]
mod loss;
mod mlp;
mod ops;
mod return_norm;
mod storage;
mod train;
mod update;

pub use actor::GaussianActor;
pub use agent::ActorCritic;
pub use checkpoint::{Checkpoint, CHECKPOINT_VERSION};
pub use config::{LrSchedule, NetConfig, ObsNormConfig, PpoConfig, ResidualMode};
pub use critic::Critic;
pub use error::{PpoError, Result};
pub use gae::{compute_gae, GaeInput};
pub use return_norm::ReturnNormalizer;
pub use storage::RolloutStorage;
pub use train::{
    train, EvalPoint, IterationMetrics, IterationTimes, ProgressFn, TrainOptions, TrainReport,
    Trainer,
};
pub use update::{ppo_update, Optimisers, UpdateStats};

// What every residual learner shares lives in `resdock-residual`; PPO's users find it here too.
pub use resdock_residual::{
    compose, evaluate, evaluate_observed, evaluate_with_progress, wilson_interval, ComposedPolicy,
    ComposedState, EpisodeOutcome, EvalObserver, EvalPolicy, EvalReport, ObsNormalizer, OnEpisode,
    ResidualActor,
};
