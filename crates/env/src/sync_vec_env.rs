//! A sequential vector env: the reference (and benchmark baseline) for [`ParallelVecEnv`](crate::ParallelVecEnv).

use crate::autoreset::State;
use crate::autoreset::{
    assemble, check_actions, check_masked_actions, common_spaces, reset_slot, EnvSlot,
};
use crate::{derive_seed, BoxSpace, Env, EnvError, Result, VecEnv, VecStep};

/// `N` envs stepped one after the other on the calling thread, with the same same-step
/// autoreset, seeding and error behaviour as [`ParallelVecEnv`](crate::ParallelVecEnv) (so the
/// two produce identical rollouts).
#[derive(Debug)]
pub struct SyncVecEnv<E: Env> {
    slots: Vec<EnvSlot<E>>,
    observation_space: BoxSpace,
    action_space: BoxSpace,
    state: State,
}

impl<E: Env> SyncVecEnv<E> {
    /// Wraps `envs`.
    ///
    /// Errors: no envs, or envs with differing spaces ([`EnvError::InvalidConfig`]).
    pub fn new(envs: Vec<E>) -> Result<Self> {
        let (observation_space, action_space) = common_spaces(&envs)?;
        Ok(Self {
            slots: envs.into_iter().map(EnvSlot::new).collect(),
            observation_space,
            action_space,
            state: State::Fresh,
        })
    }

    /// Env `index`, for inspection.
    ///
    /// Errors: `index ≥ num_envs` ([`EnvError::IndexOutOfRange`]).
    pub fn env(&self, index: usize) -> Result<&E> {
        let len = self.slots.len();
        self.slots
            .get(index)
            .map(|s| &s.env)
            .ok_or(EnvError::IndexOutOfRange {
                what: "env",
                index,
                len,
            })
    }
}

impl<E: Env> VecEnv for SyncVecEnv<E> {
    type Metrics = E::Metrics;

    fn num_envs(&self) -> usize {
        self.slots.len()
    }

    fn observation_space(&self) -> &BoxSpace {
        &self.observation_space
    }

    fn action_space(&self) -> &BoxSpace {
        &self.action_space
    }

    fn reset(&mut self, seed: u64) -> Result<Vec<f32>> {
        let obs_dim = self.observation_space.dim();
        let mut obs = Vec::with_capacity(self.slots.len() * obs_dim);
        for (i, s) in self.slots.iter_mut().enumerate() {
            let r = s
                .reset(Some(derive_seed(seed, i as u64)))
                .inspect_err(|_| self.state = State::Failed)?;
            crate::check_len("env observation", obs_dim, r.len())?;
            obs.extend_from_slice(&r);
        }
        self.state = State::Running;
        Ok(obs)
    }

    fn reset_env(&mut self, index: usize, seed: Option<u64>) -> Result<Vec<f32>> {
        reset_slot(
            &mut self.slots,
            &self.state,
            index,
            seed,
            self.observation_space.dim(),
        )
    }

    fn step(&mut self, actions: &[f32]) -> Result<VecStep<Self::Metrics>> {
        self.state.check()?;
        check_actions(&self.action_space, self.slots.len(), actions)?;
        let da = self.action_space.dim();
        let outcomes = self
            .slots
            .iter_mut()
            .zip(actions.chunks_exact(da))
            .map(|(s, a)| s.step(a))
            .collect::<Vec<_>>();
        assemble(self.observation_space.dim(), outcomes).inspect_err(|_| self.state = State::Failed)
    }

    fn step_masked(&mut self, actions: &[f32], active: &[bool]) -> Result<VecStep<Self::Metrics>> {
        self.state.check()?;
        check_masked_actions(&self.action_space, self.slots.len(), actions, active)?;
        let da = self.action_space.dim();
        let outcomes = self
            .slots
            .iter_mut()
            .zip(actions.chunks_exact(da).zip(active))
            .map(|(s, (a, &on))| if on { s.step(a) } else { Ok(s.idle()) })
            .collect::<Vec<_>>();
        assemble(self.observation_space.dim(), outcomes).inspect_err(|_| self.state = State::Failed)
    }
}
