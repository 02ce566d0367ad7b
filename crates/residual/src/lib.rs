//! # resdock-residual — what every residual learner shares
//!
//! A residual learner (PPO in `resdock-ppo`, the off-policy learners in `resdock-offpolicy`)
//! trains a correction `u` on top of a frozen base policy. What they have in common lives
//! here, below all of them, so that every learner composes, evaluates and normalises the same
//! way and none depends on another:
//!
//! - the composition of eq. (3), `a_t = clip_A(a_base_t + α·u_t)` ([`compose`]), and the
//!   composed evaluation policy over any [`ResidualActor`] and any
//!   [`resdock_env::ChunkPolicy`] base ([`ComposedPolicy`], with the per-step, chunk-level
//!   and scratch [`ResidualMode`]s);
//! - the deterministic evaluation on held-out seeds ([`evaluate`], [`EvalReport`] with its
//!   Wilson interval) that every row of Table 1 and every point of Fig. 4 comes from;
//! - the observation normaliser ([`ObsNormalizer`]);
//! - dense SiLU MLP passes on flat buffers ([`dense`]), the orthogonal initialiser
//!   ([`orthogonal`]) and Adam on flat parameters ([`adam`]).
//!
//! It knows only the MDP layer's traits (`resdock-env`) and the GEMM kernel (`resdock-gemm`).
//!
//! ## Example: the base policy alone, evaluated through the shared composition
//! ```
//! use resdock_env::toy::{BiasedReach, BiasedReachConfig};
//! use resdock_env::{SyncVecEnv, VecEnv};
//! use resdock_residual::{evaluate, ComposedPolicy};
//!
//! let envs: Vec<_> = (0..4).map(|_| BiasedReach::new(BiasedReachConfig::default()).unwrap()).collect();
//! let mut expert = envs[0].expert();
//! let mut venv = SyncVecEnv::new(envs).unwrap();
//! let space = venv.action_space().clone();
//! let mut policy = ComposedPolicy::new(None, Some(&mut expert), 1.0, 4, &space, 4).unwrap();
//! let report = evaluate(&mut policy, &mut venv, &[1, 2, 3, 4, 5]).unwrap();
//! assert_eq!(report.episodes.len(), 5);
//! assert!(report.success_ci95.0 <= report.success_rate && report.success_rate <= report.success_ci95.1);
//! ```
#![warn(missing_docs)]
#![forbid(unsafe_code)]

pub mod adam;
mod compose;
mod composed;
pub mod dense;
mod error;
mod eval_policy;
mod evaluate;
mod init;
mod mode;
mod normalizer;

pub use compose::compose;
pub use composed::{ComposedPolicy, ComposedState};
pub use error::{check_finite, check_len, invalid, ResidualError, Result};
pub use eval_policy::EvalPolicy;
pub use evaluate::{
    curve_row, evaluate, evaluate_observed, evaluate_with_progress, wilson_interval,
    EpisodeOutcome, EvalObserver, EvalReport, OnEpisode, CURVE_CSV_HEADER,
};
pub use init::orthogonal;
pub use mode::{ResidualActor, ResidualMode};
pub use normalizer::{ObsNormConfig, ObsNormalizer};
