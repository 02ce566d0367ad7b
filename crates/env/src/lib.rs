//! # resdock-env — the MDP layer
//!
//! The narrow waist of resdock: the docking task implements these traits; the diffusion policy
//! and the PPO learner know nothing else.
//!
//! - [`Env`]: Gymnasium semantics, `reset(seed) -> (obs, info)`, `step(action) -> Step { obs,
//!   reward, terminated, truncated, info }`. `terminated` is a true end of the MDP (success, no
//!   bootstrap); `truncated` is a time limit or a simulator fault (bootstrap with
//!   `V(final_obs)`); the two are never merged. [`Info`] is typed: success flag, episode step,
//!   and the env's own metrics struct.
//! - [`VecEnv`]: N envs stepped together; [`ParallelVecEnv`] (rayon, own thread pool) and the
//!   sequential [`SyncVecEnv`] give identical rollouts for any thread count.
//! - [`Policy`] and [`ChunkPolicy`]: `[B, D_o] → [B, D_a]` and `[B, T_o, D_o] → [B, T_a, D_a]`;
//!   [`RecedingHorizon`] executes a chunk policy across N envs.
//! - [`EpisodeDataset`]: the demonstration file format (safetensors), shared by the task (which
//!   writes it) and the diffusion policy (which reads it); [`serialize_safetensors`]: the
//!   safetensors bytes of every file resdock writes in that format, the same bytes for the same
//!   contents (metadata keys sorted).
//! - [`write_atomic`]: the atomic, durable file write (temp file, `fsync`, rename, directory
//!   `fsync`) behind every file resdock writes; [`kill_point`]: the crash points the
//!   crash-and-resume tests arm with `RESDOCK_KILL_AT` (inert otherwise).
//! - [`check_env`]: tests any env against the contract; [`toy`]: `PointReach` and
//!   `BiasedReach` (with a biased scripted chunk expert) for the learners' tests.
//!
//! Batches are flat, row-major `f32` slices (`[num_envs, dim]`, `[B, T_o, D_o]`,
//! `[B, T_a, D_a]`), so a learner builds one tensor from a whole batch with a single copy, and
//! this crate needs no tensor library.
//!
//! ## Seeding
//!
//! `Env::reset(Some(s))` makes the next episode a pure function of `s`; `reset(None)`
//! continues the env's own stream. `VecEnv::reset(seed)` seeds env `i` with
//! [`derive_seed`]`(seed, i)`, and autoresets use `reset(None)`, so a vector env's rollouts
//! depend only on its base seed and the actions — never on the thread count.
//!
//! ## Autoreset (same-step)
//!
//! When env `i`'s episode ends inside `VecEnv::step`, the env is reset in the same call:
//! `obs[i]` is the **new** episode's first observation; `rewards[i]`, `terminated[i]`,
//! `truncated[i]`, `infos[i]` describe the transition that ended the old episode, and
//! `episodes[i] = Some(`[`EpisodeRecord`]`)` holds its final observation, return and length.
//!
//! ## Receding-horizon timing
//!
//! With `T_o = 2`, `T_a = 8`, `T_exec = 4` (the paper: `T_a = 32`, `T_exec = 8`):
//!
//! ```text
//! step t:        0   1   2   3   4   5   6   7   8 …
//! observations: |o0|o1|o2|o3|o4|o5|o6|o7|o8|
//! plan at t=0:  history [o0,o0] (first obs repeated) → chunk c0 = [a0 … a7]; execute a0 a1 a2 a3
//! plan at t=4:  history [o3,o4]                      → chunk c1 = [a4' … a11']; execute a4' … a7'
//! plan at t=8:  history [o7,o8]                      → …
//!
//! env reset by the observation of step 5 (o6 = new episode's first obs):
//! plan at t=6:  history [o6,o6]                      → new chunk; execute rows 0 … 3 at t = 6 … 9
//! plan at t=10: history [o9,o10]                     → …
//! ```
//!
//! An env replans every `T_exec` steps and on the first step after a reset; all envs that
//! replan on the same step go to the policy in **one** `predict_chunk` call (env-index
//! order). [`RecedingHorizon::chunk_index`] is the executed row (0 = just replanned).
//!
//! ## Example: the typical loop
//!
//! ```
//! use resdock_env::toy::{BiasedReach, BiasedReachConfig};
//! use resdock_env::{check_env, ChunkPolicy, Env, RecedingHorizon, SyncVecEnv, VecEnv};
//!
//! # fn main() -> resdock_env::Result<()> {
//! let n = 4;
//! let envs = (0..n).map(|_| BiasedReach::new(BiasedReachConfig::default())).collect::<Result<Vec<_>, _>>()?;
//! let mut base = envs[0].expert();                     // a scripted ChunkPolicy
//! check_env(&mut envs[0].clone())?;
//! let mut venv = SyncVecEnv::new(envs)?;               // or ParallelVecEnv::new(envs)?
//! let mut rh = RecedingHorizon::new(base.chunk_spec(), 8, n)?;
//!
//! let obs = venv.reset(7)?;
//! rh.reset(&obs)?;
//! let mut actions = vec![0.0; n * venv.action_space().dim()];
//! let mut finished = 0;
//! for _ in 0..200 {
//!     rh.next_actions(&mut base, &mut actions)?;       // a_base_t per env
//!     // a residual learner would add α·π_res(obs, a_base) here
//!     let step = venv.step(&actions)?;
//!     let resets: Vec<bool> = (0..n).map(|i| step.done(i)).collect();
//!     finished += step.episodes.iter().flatten().count();
//!     rh.observe(&step.obs, &resets)?;
//! }
//! assert!(finished >= n);                              // every env ended at least one episode
//! # Ok(())
//! # }
//! ```
#![warn(missing_docs)]

mod atomic_write;
mod autoreset;
mod check;
mod cpu_time;
mod dataset;
mod env;
mod error;
mod hash;
mod killpoint;
mod normal;
mod obs_prefix;
mod parallel;
mod policy;
mod receding_horizon;
mod safetensors_file;
mod space;
mod sync_vec_env;
pub mod toy;
mod vec_env;

pub use atomic_write::{remove_stale_temps, write_atomic, AtomicWriteError};
pub use check::{check_env, check_env_with, CheckConfig, CheckReport};
pub use cpu_time::{process_cpu_ns, thread_cpu_ns};
pub use dataset::EpisodeDataset;
pub use env::{Env, EpisodeLabel, Info, Step};
pub use error::{check_finite, check_len, EnvError, Result};
pub use hash::{fnv1a, Fnv1a, FNV1A_OFFSET, FNV1A_PRIME};
pub use killpoint::{kill_point, KILL_AT_VAR};
pub use normal::{standard_normal, LN_2PI};
pub use obs_prefix::ObsPrefix;
pub use parallel::ParallelVecEnv;
pub use policy::{ChunkPolicy, ChunkSpec, NoiseSteerable, Policy};
pub use receding_horizon::RecedingHorizon;
pub use safetensors_file::serialize_safetensors;
pub use space::BoxSpace;
pub use sync_vec_env::SyncVecEnv;
pub use vec_env::{derive_seed, EpisodeRecord, VecEnv, VecStep};
