//! # resdock-env — the MDP layer
//!
//! The narrow waist of resdock: the docking task implements these traits; the diffusion policy
//! and the PPO learner know nothing else.
//!
//! - [`Env`]: Gymnasium semantics, `reset(seed) -> (obs, info)`, `step(action) -> Step { obs,
//!   reward, terminated, truncated, info }`. `terminated` is a true end of the MDP (success);
//!   `truncated` is a time limit or a simulator fault; the two are never merged.
//! - [`VecEnv`]: N envs stepped together with same-step autoreset; the ended episode's final
//!   observation is kept in a typed [`EpisodeRecord`] so learners bootstrap truncations right.
//! - [`Policy`] and [`ChunkPolicy`]: `[B, D_o] → [B, D_a]` and `[B, T_o, D_o] → [B, T_a, D_a]`.
//!
//! Batches are flat, row-major `f32` slices (`[num_envs, dim]`), so a learner builds one tensor
//! from a whole batch with a single copy.
//!
//! ```
//! use resdock_env::BoxSpace;
//! let actions = BoxSpace::uniform(6, -1.0, 1.0).unwrap();
//! assert!(actions.contains(&[0.0; 6]));
//! assert!(!actions.contains(&[2.0, 0.0, 0.0, 0.0, 0.0, 0.0]));
//! ```
#![warn(missing_docs)]

mod autoreset;
mod check;
mod dataset;
mod env;
mod error;
mod policy;
mod parallel;
mod receding_horizon;
mod space;
mod sync_vec_env;
pub mod toy;
mod vec_env;

pub use check::{check_env, check_env_with, CheckConfig, CheckReport};
pub use dataset::EpisodeDataset;
pub use env::{Env, Info, Step};
pub use error::{check_finite, check_len, EnvError, Result};
pub use policy::{ChunkPolicy, ChunkSpec, Policy};
pub use parallel::ParallelVecEnv;
pub use receding_horizon::RecedingHorizon;
pub use space::BoxSpace;
pub use sync_vec_env::SyncVecEnv;
pub use vec_env::{derive_seed, EpisodeRecord, VecEnv, VecStep};
