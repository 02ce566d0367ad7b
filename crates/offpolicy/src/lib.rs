//! # resdock-offpolicy — off-policy residual learners beside PPO
//!
//! A residual learner trains a correction `u` on top of a frozen base policy,
//! `a_t = clip_A(a_base_t + α·u_t)` (eq. (3) of the paper). PPO (`resdock-ppo`) learns it
//! on-policy; the learners here learn it from a replay buffer, as the residual-RL work after
//! the paper does. Both share one composition and one evaluation (`resdock-residual`): an
//! off-policy residual is evaluated by the same [`resdock_residual::ComposedPolicy`] on the
//! same held-out seeds as PPO's, through [`resdock_residual::ResidualActor`].
//!
//! ## TD3 residual, per step ([`train_td3`]) — after ResFiT
//! Ankile et al., *Residual Off-Policy RL for Finetuning Behavior Cloning Policies*
//! (arXiv 2509.19301; `amazon-science/residual-offpolicy-rl`,
//! `resfit/rl_finetuning/config/residual_td3.py`, `rlpd.py`).
//!
//! ```text
//! u_t = clip(tanh π(ô_t, a_base_t) + σ ε, ±1)                                      (acting)
//! y   = Σ_{k<n} γ^k r_{t+k} + γ^n · min_{j ∈ J} Q'_j(s_{t+n}, clip(u' + clip(σ' ε, ±c), ±1))   |J| = 2 of 10
//! L_Q = Σ_{j=1..10} E[(Q_j(s_t, u_t) − y)²]      L_π = −E[ mean_j Q_j(s_t, tanh π(s_t)) ]
//! ```
//!
//! with the residual MDP's state `s_t = (ô_t, a_base_t)`: a frozen chunk policy's proposal is
//! part of what the residual sees, so a transition carries the base action of its state and
//! of its next state ([`Transition`]).
//!
//! | key | default | source / reason |
//! | --- | --- | --- |
//! | `num_q`, `num_min_q` | 10, 2 | ResFiT; the actor follows the ensemble mean |
//! | `layer_norm` | on (no learned affine) | ResFiT's LayerNorm in actor and critic |
//! | `n_step`, `gamma` | 3, 0.99 | ResFiT |
//! | `utd`, `batch_size` | 4 per vector step, 256 | ResFiT's `num_updates_per_iteration` counts per vectorised env step |
//! | `exploration_std`, `target_noise_std`, `target_noise_clip` | 0.05, 0.05, 0.3 | ResFiT |
//! | `learning_starts`, `critic_warmup` | 10k, 10k | ResFiT; the actor moves from 20k transitions on |
//! | `offline_fraction` | 0.5 | ResFiT: half of each minibatch from the demonstrations (when given) |
//! | `actor_lr`, `critic_lr`, `tau`, `max_grad_norm` | 1e-6, 1e-4, 0.005, 1.0 | ResFiT |
//! | `actor_hidden`, `critic_hidden` | 2 × 256 | ResFiT uses 1024; on a 2-core CPU a 1024-wide ensemble of 10 costs ≈ 14× the GEMM work of 256-wide heads per gradient step |
//! | actor output layer | zero | ResFiT: the residual starts at exactly 0 |
//!
//! Choices the sources leave open, and ours:
//! - the critic sees `(ô, a_base, u)` (the residual MDP's state and action; the same
//!   information as `(ô, a_base, a_base + α·u)`);
//! - a truncated episode bootstraps from its final observation with the last step's base
//!   action as the final state's (the base policy is reset with the env and proposes none
//!   for a state after the cut); a terminated one does not bootstrap;
//! - an evaluation leaves the envs mid-episode, so collection restarts after it and the
//!   n-step windows of the cut episodes are dropped;
//! - observations are stored raw and normalised when drawn, with the statistics of that
//!   moment (running statistics, frozen at evaluation, as PPO's);
//! - a demonstration step is labelled with the residual that reproduces it,
//!   `clip((a_demo − a_base)/α, ±1)` ([`demo_residual`]).
//!
//! ## Example
//! ```
//! use resdock_env::toy::{BiasedReach, BiasedReachConfig};
//! use resdock_env::SyncVecEnv;
//! use resdock_offpolicy::{train_td3, Td3Config, Td3Options};
//!
//! let envs: Vec<_> = (0..4).map(|_| BiasedReach::new(BiasedReachConfig::default()).unwrap()).collect();
//! let mut expert = envs[0].expert();
//! let mut venv = SyncVecEnv::new(envs).unwrap();
//! let cfg = Td3Config {
//!     actor_hidden: vec![16],
//!     critic_hidden: vec![16],
//!     num_q: 4,
//!     batch_size: 32,
//!     learning_starts: 64,
//!     critic_warmup: 64,
//!     total_env_steps: 256,
//!     eval_every: 0,
//!     eval_seeds: vec![1, 2, 3],
//!     ..Td3Config::default()
//! };
//! let report = train_td3(&cfg, &mut venv, &mut expert, Td3Options::default()).unwrap();
//! assert_eq!(report.env_steps, 256);
//! assert_eq!(report.evals.len(), 2);
//! assert!(report.gradient_steps > 0);
//! ```
#![warn(missing_docs)]
#![forbid(unsafe_code)]

mod agent_file;
mod error;
mod nstep;
mod replay;
mod sac_chunk;
mod td3;

pub use agent_file::{SAC_CHUNK_AGENT_FORMAT, TD3_AGENT_FORMAT};
pub use error::{OffPolicyError, Result};
pub use nstep::{NStep, StepEnd};
pub use replay::{Batch, ReplayBuffer, Transition};
pub use sac_chunk::{
    train_sac_chunk, SacChunkAgent, SacChunkConfig, SacChunkLearner, SacChunkMetrics,
    SacChunkOptions, SacChunkProgressFn, SacChunkReport,
};
pub use td3::{
    demo_residual, train_td3, EvalPoint, Td3Agent, Td3Config, Td3Learner, Td3Metrics, Td3Options,
    Td3ProgressFn, Td3Report,
};
