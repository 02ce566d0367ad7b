//! The vector-env trait: N copies of an env stepped together, with autoreset.

use crate::{BoxSpace, Info, Result};

/// The record of an episode that ended during a [`VecEnv::step`].
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeRecord<M = ()> {
    /// The last observation of the ended episode (the one `Env::step` returned). Learners
    /// bootstrap truncated episodes from `V(final_obs)`.
    pub final_obs: Vec<f32>,
    /// Undiscounted sum of the episode's rewards.
    pub episode_return: f64,
    /// Number of steps in the episode.
    pub length: u32,
    /// The episode ended by termination (a true end of the MDP).
    pub terminated: bool,
    /// The episode ended by truncation (time limit or fault).
    pub truncated: bool,
    /// The info of the episode's last step.
    pub final_info: Info<M>,
}

/// The result of one [`VecEnv::step`]: per-env data, flat and row-major.
///
/// Autoreset (same-step mode): when env `i`'s episode ends on this step, the env is reset
/// within the same call; `obs[i]` is then the **first observation of the new episode**,
/// `rewards[i]`, `terminated[i]`, `truncated[i]` and `infos[i]` describe the transition that
/// ended the old one, and `episodes[i]` holds the old episode's final observation and record.
#[derive(Debug, Clone, PartialEq)]
pub struct VecStep<M = ()> {
    /// Observations, `[num_envs, obs_dim]` row-major.
    pub obs: Vec<f32>,
    /// Rewards, `[num_envs]`.
    pub rewards: Vec<f32>,
    /// Termination flags, `[num_envs]`.
    pub terminated: Vec<bool>,
    /// Truncation flags, `[num_envs]`.
    pub truncated: Vec<bool>,
    /// Step infos, `[num_envs]`.
    pub infos: Vec<Info<M>>,
    /// `Some` for each env whose episode ended on this step.
    pub episodes: Vec<Option<EpisodeRecord<M>>>,
}

impl<M> VecStep<M> {
    /// The number of envs in the batch.
    pub fn num_envs(&self) -> usize {
        self.rewards.len()
    }

    /// Whether env `i`'s episode ended on this step (and it was reset).
    pub fn done(&self, i: usize) -> bool {
        self.terminated[i] || self.truncated[i]
    }
}

/// N envs stepped together. Batches are flat `f32` slices, row-major `[num_envs, dim]`, so a
/// policy turns a whole batch into one tensor with one copy.
///
/// Seeding: `reset(seed)` resets env `i` with [`derive_seed`]`(seed, i)`; autoresets continue
/// each env's own random stream, so rollouts are a pure function of `seed` (and never of the
/// number of threads).
pub trait VecEnv {
    /// Task-specific metrics carried in the infos.
    type Metrics: Clone + Default + std::fmt::Debug + Send + 'static;

    /// The number of envs.
    fn num_envs(&self) -> usize;

    /// The observation space of one env.
    fn observation_space(&self) -> &BoxSpace;

    /// The action space of one env.
    fn action_space(&self) -> &BoxSpace;

    /// Resets every env; env `i` with seed `derive_seed(seed, i)`. Returns `[num_envs, obs_dim]`.
    fn reset(&mut self, seed: u64) -> Result<Vec<f32>>;

    /// Resets env `index` alone (e.g. to start a held-out evaluation episode with a given
    /// seed) and returns its first observation `[obs_dim]`.
    fn reset_env(&mut self, index: usize, seed: Option<u64>) -> Result<Vec<f32>>;

    /// Steps every env with its row of `actions` (`[num_envs, action_dim]`), autoresetting the
    /// envs whose episode ends.
    fn step(&mut self, actions: &[f32]) -> Result<VecStep<Self::Metrics>>;

    /// Steps only the envs with `active[i]` (`[num_envs]`), as [`step`](Self::step) does; the
    /// others are not stepped and cost nothing. An idle env's row of the result repeats the
    /// observation it last returned, with reward 0, neither flag set, no episode record and a
    /// non-success info; its row of `actions` is ignored (it need not even be finite).
    ///
    /// Evaluations use this once every held-out seed has been started, so that slots without
    /// an episode to run stop stepping physics.
    fn step_masked(&mut self, actions: &[f32], active: &[bool]) -> Result<VecStep<Self::Metrics>>;
}

/// Derives the seed of stream `index` from a base seed (SplitMix64 of `base ⊕ φ·(index+1)`):
/// distinct for distinct indices, deterministic, and well mixed even for consecutive bases.
pub fn derive_seed(base: u64, index: u64) -> u64 {
    let mut z = base ^ 0x9E37_79B9_7F4A_7C15u64.wrapping_mul(index.wrapping_add(1));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::derive_seed;
    use std::collections::HashSet;

    /// Law: derived seeds of one base are distinct across indices, and differ across bases.
    #[test]
    fn derived_seeds_are_distinct() {
        let a: HashSet<u64> = (0..10_000).map(|i| derive_seed(7, i)).collect();
        assert_eq!(a.len(), 10_000);
        assert_ne!(derive_seed(7, 0), derive_seed(8, 0));
        assert_eq!(derive_seed(7, 3), derive_seed(7, 3));
    }
}
