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
//! ## Chunk-level SAC residual ([`train_sac_chunk`]) — after Policy Decorator
//! Yuan, Mu et al., *Policy Decorator: Model-Agnostic Online Refinement for Large Policy
//! Model* (ICLR 2025; `tongzhoumu/policy_decorator`, `online/pi_dec_diffusion_maniskill2.py`).
//!
//! ```text
//! at each replan:  u ~ π(·|ô_t) = tanh(μ + σ ε) ∈ [−1, 1]^{T_exec × D_a}, on with prob. min(decisions / H, 1), else u = 0
//! step k of it:    a_{t+k} = clip(a_base_{t+k} + α·u_k)
//! y   = Σ_k r_{t+k} − 1 + γ · (min_{i=1,2} Q'_i(ô', a_base' + α u') − α_ent log π(u'|ô'))
//! L_π = E[α_ent log π(u|ô) − min_i Q_i(ô, a_base + α u)]      L_α = E[−log α_ent · (log π + H̄)]
//! ```
//!
//! | key | default | source / reason |
//! | --- | --- | --- |
//! | `alpha` (res_scale) | 0.1 | Policy Decorator, DP on PegInsertionSide |
//! | `prog_explore` H | 30,000 decisions | theirs for PegInsertionSide with a diffusion base (100k default); their step counter counts chunk decisions |
//! | `gamma`, `tau` | 0.97, 0.01 | theirs |
//! | `batch_size`, `actor_lr`, `critic_lr` | 1024, 1e-4, 1e-4 | theirs |
//! | `utd`, `training_freq` | 0.25, 64 decisions | theirs: 16 gradient steps after every 64 decisions |
//! | `learning_starts` | 8,000 decisions | theirs (uniform residuals before, masked as after) |
//! | `actor_hidden`, `critic_hidden` | 3 × 256 | theirs; SiLU here (the shared dense passes), ReLU in theirs |
//! | output layers | orthogonal, gain 0.01 | their `layer_init(std=0.01)` of μ, log σ and Q |
//! | `log_std_min`, `log_std_max` | −20, 2 | theirs, through a tanh |
//! | `autotune`, `target_entropy` | on, −T_exec·D_a | theirs (CleanRL's SAC) |
//! | `reward_shift` | −1 per decision | theirs (a chunk's reward is the sum of its steps') |
//! | `max_grad_norm` | 50 per network | theirs |
//!
//! Choices the source leaves open, and ours: the actor sees the observation only and the
//! critic `(ô, a_base + α·u)` (their defaults `actor_input = obs`, `critic_input = sum`); a
//! truncated decision bootstraps from the final observation with the cut chunk's base as the
//! next base (the base policy plans nothing after the cut; theirs re-runs the DP on the final
//! observation); observations are normalised with running statistics (theirs: raw), as every
//! learner's here; evaluation uses the mean chunk `tanh μ` with the residual fully on (as
//! theirs, which is why their early curves can start below the base).
//!
//! ## DSRL: SAC in the DP's noise space ([`train_dsrl`]) — after Wagenmaker et al. 2025
//! `ajwagen/dsrl`, `cfg/robomimic/dsrl_can.yaml`. The DP's weights stay frozen; at every
//! replan the policy chooses the DDIM initial noise `x_T = b·tanh(·)`, `b` = 1.5
//! (`action_magnitude`), from which the DP denoises its chunk ([`resdock_env::NoiseSteerable`],
//! implemented by the diffusion policy for DDIM only). The learner is the SAC above with the
//! noise as its action (critic on `(ô, x_T / b)`, 2 critics, LayerNorm, target entropy 0,
//! batch 256, lr 3e-4, τ 0.005; UTD 20 per vector step of their 4 envs taken as 5 per
//! decision; 3 × 256 networks instead of their 3 × 2048). The plain DSRL-SAC variant: DSRL-NA
//! (an action-space critic distilled into the noise space) is not built.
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
mod dsrl;
mod error;
mod nstep;
mod replay;
mod sac_chunk;
mod td3;

pub use agent_file::{DSRL_AGENT_FORMAT, SAC_CHUNK_AGENT_FORMAT, TD3_AGENT_FORMAT};
pub use dsrl::{train_dsrl, DsrlAgent, DsrlConfig, DsrlOptions, DsrlReport, SteeredPolicy};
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
