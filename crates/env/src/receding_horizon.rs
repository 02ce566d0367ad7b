//! Receding-horizon execution of an action-chunking policy across N envs.

use crate::{ChunkPolicy, ChunkSpec, EnvError, Result};

/// Executes a [`ChunkPolicy`] across `N` envs with a receding horizon (see the crate docs for
/// the timing diagram).
///
/// Per env it keeps the last `T_o` observations (oldest first) and the current chunk of `T_a`
/// actions. On each [`next_actions`](Self::next_actions) an env needs a new chunk when it was
/// just (re)started or when `T_exec` actions of its chunk have been executed; all such envs are
/// batched into **one** `predict_chunk` call (in env-index order). Each env then gets the next
/// action of its chunk. [`observe`](Self::observe) pushes the observations returned by the
/// vector env; an env flagged as reset gets its history re-initialised with its new first
/// observation repeated `T_o` times (so it replans on the next call).
///
/// Call order per step: `next_actions`, then `observe`; `reset` / `reset_env` in between
/// steps. Buffers are allocated once in [`new`](Self::new); stepping does not allocate.
#[derive(Debug, Clone)]
pub struct RecedingHorizon {
    spec: ChunkSpec,
    exec_horizon: usize,
    num_envs: usize,
    /// `[N, T_o, D_o]`, per env oldest first.
    history: Vec<f32>,
    /// `[N, T_a, D_a]`, the current chunk of each env.
    chunks: Vec<f32>,
    /// Per env: the chunk index of the next action to hand out.
    next_pos: Vec<usize>,
    /// Per env: must replan on the next `next_actions` (fresh start).
    needs_plan: Vec<bool>,
    /// Per env: whether the last `next_actions` gave it a new chunk.
    replanned: Vec<bool>,
    /// Scratch: the envs planned on this step.
    plan_envs: Vec<usize>,
    /// Scratch: `[B, T_o, D_o]` histories handed to the policy.
    hist_batch: Vec<f32>,
    /// Scratch: `[B, T_a, D_a]` chunks returned by the policy.
    chunk_batch: Vec<f32>,
    /// Whether `reset` was called at least once.
    started: bool,
    /// `next_actions` was called and its `observe` is still due.
    awaiting_observe: bool,
    /// Total `predict_chunk` calls made.
    policy_calls: u64,
}

impl RecedingHorizon {
    /// An executor for `num_envs` envs running a policy with shapes `spec`, executing the first
    /// `exec_horizon` (`T_exec`) actions of each chunk.
    ///
    /// Errors ([`EnvError::InvalidConfig`]): any of `T_o`, `T_a`, `D_o`, `D_a`, `num_envs` is 0,
    /// or `T_exec ∉ 1..=T_a`.
    pub fn new(spec: ChunkSpec, exec_horizon: usize, num_envs: usize) -> Result<Self> {
        let pos = |key: &'static str, v: usize| {
            if v == 0 {
                Err(EnvError::InvalidConfig {
                    key,
                    reason: "must be ≥ 1, got 0".into(),
                })
            } else {
                Ok(())
            }
        };
        pos("obs_horizon", spec.obs_horizon)?;
        pos("action_horizon", spec.action_horizon)?;
        pos("obs_dim", spec.obs_dim)?;
        pos("action_dim", spec.action_dim)?;
        pos("num_envs", num_envs)?;
        if exec_horizon == 0 || exec_horizon > spec.action_horizon {
            return Err(EnvError::InvalidConfig {
                key: "exec_horizon",
                reason: format!(
                    "must be in 1..={} (T_a), got {exec_horizon}",
                    spec.action_horizon
                ),
            });
        }
        let h = spec.obs_horizon * spec.obs_dim;
        let c = spec.action_horizon * spec.action_dim;
        Ok(Self {
            spec,
            exec_horizon,
            num_envs,
            history: vec![0.0; num_envs * h],
            chunks: vec![0.0; num_envs * c],
            next_pos: vec![0; num_envs],
            needs_plan: vec![true; num_envs],
            replanned: vec![false; num_envs],
            plan_envs: Vec::with_capacity(num_envs),
            hist_batch: Vec::with_capacity(num_envs * h),
            chunk_batch: Vec::with_capacity(num_envs * c),
            started: false,
            awaiting_observe: false,
            policy_calls: 0,
        })
    }

    /// The policy shapes this executor was built for.
    pub fn spec(&self) -> ChunkSpec {
        self.spec
    }

    /// `T_exec`, the number of actions executed from each chunk.
    pub fn exec_horizon(&self) -> usize {
        self.exec_horizon
    }

    /// `N`, the number of envs.
    pub fn num_envs(&self) -> usize {
        self.num_envs
    }

    /// The number of `predict_chunk` calls made so far (one per step on which any env replanned).
    pub fn policy_calls(&self) -> u64 {
        self.policy_calls
    }

    /// Starts all envs: `obs` is `[N, D_o]`, each env's first observation. Every history is
    /// filled with its first observation repeated; every env replans on the next call.
    ///
    /// Errors: wrong length ([`EnvError::ShapeMismatch`]), non-finite values ([`EnvError::NonFinite`]).
    pub fn reset(&mut self, obs: &[f32]) -> Result<()> {
        crate::check_len(
            "receding-horizon reset observations",
            self.num_envs * self.spec.obs_dim,
            obs.len(),
        )?;
        crate::check_finite("receding-horizon reset observations", obs)?;
        for (env, o) in obs.chunks_exact(self.spec.obs_dim).enumerate() {
            self.restart(env, o);
        }
        self.started = true;
        self.awaiting_observe = false;
        Ok(())
    }

    /// Restarts env `env` alone with first observation `obs` (`[D_o]`), e.g. after the caller
    /// reset it with `VecEnv::reset_env`. Not allowed between `next_actions` and `observe`.
    ///
    /// Errors: bad index ([`EnvError::IndexOutOfRange`]), shape or finiteness as in `reset`,
    /// called before `reset` or between `next_actions` and `observe` ([`EnvError::OutOfOrder`]).
    pub fn reset_env(&mut self, env: usize, obs: &[f32]) -> Result<()> {
        self.check_index(env)?;
        crate::check_len(
            "receding-horizon reset observation",
            self.spec.obs_dim,
            obs.len(),
        )?;
        crate::check_finite("receding-horizon reset observation", obs)?;
        if !self.started {
            return Err(EnvError::OutOfOrder {
                reason: "reset_env before reset",
            });
        }
        if self.awaiting_observe {
            return Err(EnvError::OutOfOrder {
                reason: "reset_env between next_actions and observe",
            });
        }
        self.restart(env, obs);
        Ok(())
    }

    /// Writes this step's base action of every env into `actions` (`[N, D_a]`), first asking
    /// `policy` for new chunks — in one batched call — for the envs that need one.
    ///
    /// Errors: called before `reset` or twice without `observe` ([`EnvError::OutOfOrder`]);
    /// wrong `actions` length ([`EnvError::ShapeMismatch`]); the policy's spec differs from
    /// this executor's ([`EnvError::InvalidConfig`]); the policy fails (its error is passed on)
    /// or returns non-finite actions ([`EnvError::NonFinite`]). On error no env advances.
    pub fn next_actions<P: ChunkPolicy + ?Sized>(
        &mut self,
        policy: &mut P,
        actions: &mut [f32],
    ) -> Result<()> {
        self.next_actions_impl(policy, None, actions)
    }

    /// [`next_actions`](Self::next_actions) for the envs with `active[i]` only (`[N]`): an
    /// inactive env neither replans nor advances in its chunk, and its row of `actions` is left
    /// as it is. Used by evaluations, whose slots go idle once every seed has been started, so
    /// that idle slots cost no policy calls.
    ///
    /// Errors: as `next_actions`, and a mask of the wrong length ([`EnvError::ShapeMismatch`]).
    pub fn next_actions_masked<P: ChunkPolicy + ?Sized>(
        &mut self,
        policy: &mut P,
        active: &[bool],
        actions: &mut [f32],
    ) -> Result<()> {
        crate::check_len("receding-horizon active mask", self.num_envs, active.len())?;
        self.next_actions_impl(policy, Some(active), actions)
    }

    fn next_actions_impl<P: ChunkPolicy + ?Sized>(
        &mut self,
        policy: &mut P,
        active: Option<&[bool]>,
        actions: &mut [f32],
    ) -> Result<()> {
        let on = |env: usize| active.is_none_or(|a| a[env]);
        if !self.started {
            return Err(EnvError::OutOfOrder {
                reason: "next_actions before reset",
            });
        }
        if self.awaiting_observe {
            return Err(EnvError::OutOfOrder {
                reason: "next_actions twice without observe",
            });
        }
        let (da, ta) = (self.spec.action_dim, self.spec.action_horizon);
        crate::check_len(
            "receding-horizon actions",
            self.num_envs * da,
            actions.len(),
        )?;
        let ps = policy.chunk_spec();
        if ps != self.spec {
            return Err(EnvError::InvalidConfig {
                key: "chunk_spec",
                reason: format!(
                    "policy has {ps:?}, the executor was built for {:?}",
                    self.spec
                ),
            });
        }

        self.plan_envs.clear();
        for env in 0..self.num_envs {
            if on(env) && (self.needs_plan[env] || self.next_pos[env] >= self.exec_horizon) {
                self.plan_envs.push(env);
            }
        }
        let b = self.plan_envs.len();
        if b > 0 {
            let h = self.spec.obs_horizon * self.spec.obs_dim;
            let c = ta * da;
            self.hist_batch.clear();
            for &env in &self.plan_envs {
                self.hist_batch
                    .extend_from_slice(&self.history[env * h..(env + 1) * h]);
            }
            self.chunk_batch.clear();
            self.chunk_batch.resize(b * c, 0.0);
            self.policy_calls += 1;
            policy.predict_chunk(&self.hist_batch, b, &mut self.chunk_batch)?;
            crate::check_finite("policy chunk", &self.chunk_batch)?;
            for (k, &env) in self.plan_envs.iter().enumerate() {
                self.chunks[env * c..(env + 1) * c]
                    .copy_from_slice(&self.chunk_batch[k * c..(k + 1) * c]);
                self.next_pos[env] = 0;
                self.needs_plan[env] = false;
            }
        }
        for env in 0..self.num_envs {
            self.replanned[env] = false;
        }
        for &env in &self.plan_envs {
            self.replanned[env] = true;
        }
        for (env, out) in actions.chunks_exact_mut(da).enumerate() {
            if !on(env) {
                continue;
            }
            let p = self.next_pos[env];
            let base = (env * ta + p) * da;
            out.copy_from_slice(&self.chunks[base..base + da]);
            self.next_pos[env] = p + 1;
        }
        self.awaiting_observe = true;
        Ok(())
    }

    /// Pushes the observations returned by the vector env's step (`[N, D_o]`). For each env with
    /// `reset[i]` (its episode ended and the vector env auto-reset it, so `obs[i]` is the new
    /// episode's first observation) the history is re-initialised and the env replans next.
    ///
    /// Errors: called without a preceding `next_actions` ([`EnvError::OutOfOrder`]); wrong
    /// lengths ([`EnvError::ShapeMismatch`]); non-finite values ([`EnvError::NonFinite`]).
    /// On error nothing changes.
    pub fn observe(&mut self, obs: &[f32], reset: &[bool]) -> Result<()> {
        self.observe_impl(obs, None, reset)
    }

    /// [`observe`](Self::observe) after [`next_actions_masked`](Self::next_actions_masked): the
    /// histories of inactive envs (`!active[i]`) are left as they are, whatever their rows of
    /// `obs` and `reset` hold.
    ///
    /// Errors: as `observe`, and a mask of the wrong length ([`EnvError::ShapeMismatch`]).
    pub fn observe_masked(&mut self, obs: &[f32], active: &[bool], reset: &[bool]) -> Result<()> {
        crate::check_len("receding-horizon active mask", self.num_envs, active.len())?;
        self.observe_impl(obs, Some(active), reset)
    }

    fn observe_impl(&mut self, obs: &[f32], active: Option<&[bool]>, reset: &[bool]) -> Result<()> {
        if !self.awaiting_observe {
            return Err(EnvError::OutOfOrder {
                reason: "observe without a preceding next_actions",
            });
        }
        let d = self.spec.obs_dim;
        crate::check_len(
            "receding-horizon observations",
            self.num_envs * d,
            obs.len(),
        )?;
        crate::check_len("receding-horizon reset flags", self.num_envs, reset.len())?;
        let on = |env: usize| active.is_none_or(|a| a[env]);
        if let Some(index) = (0..obs.len()).find(|&i| on(i / d) && !obs[i].is_finite()) {
            return Err(EnvError::NonFinite {
                what: "receding-horizon observations",
                index,
                value: obs[index] as f64,
            });
        }
        let h = self.spec.obs_horizon * d;
        for (env, o) in obs.chunks_exact(d).enumerate() {
            if !on(env) {
                continue;
            }
            if reset[env] {
                self.restart(env, o);
            } else {
                let hist = &mut self.history[env * h..(env + 1) * h];
                hist.copy_within(d.., 0);
                hist[h - d..].copy_from_slice(o);
            }
        }
        self.awaiting_observe = false;
        Ok(())
    }

    /// The index within its chunk of the action last handed to env `env` (0 = the first action
    /// of a fresh chunk, i.e. the env replanned on that step). 0 before the first action.
    ///
    /// # Panics
    /// If `env ≥ num_envs()` (like slice indexing); see [`try_chunk_index`](Self::try_chunk_index).
    pub fn chunk_index(&self, env: usize) -> usize {
        self.next_pos[env].saturating_sub(1)
    }

    /// [`chunk_index`](Self::chunk_index) with a typed error for a bad index.
    pub fn try_chunk_index(&self, env: usize) -> Result<usize> {
        self.check_index(env)?;
        Ok(self.chunk_index(env))
    }

    /// Whether env `env` got a new chunk on the last `next_actions` call.
    ///
    /// # Panics
    /// If `env ≥ num_envs()`.
    pub fn replanned(&self, env: usize) -> bool {
        self.replanned[env]
    }

    /// Env `env`'s observation history `[T_o, D_o]`, oldest first (the next chunk is planned
    /// from it).
    ///
    /// # Panics
    /// If `env ≥ num_envs()`; see [`try_history`](Self::try_history).
    pub fn history(&self, env: usize) -> &[f32] {
        let h = self.spec.obs_horizon * self.spec.obs_dim;
        &self.history[env * h..(env + 1) * h]
    }

    /// [`history`](Self::history) with a typed error for a bad index.
    pub fn try_history(&self, env: usize) -> Result<&[f32]> {
        self.check_index(env)?;
        Ok(self.history(env))
    }

    /// Env `env`'s current chunk `[T_a, D_a]` (all `T_a` predicted actions, of which the first
    /// `T_exec` are executed) — e.g. for a chunk-level residual.
    ///
    /// # Panics
    /// If `env ≥ num_envs()`.
    pub fn current_chunk(&self, env: usize) -> &[f32] {
        let c = self.spec.action_horizon * self.spec.action_dim;
        &self.chunks[env * c..(env + 1) * c]
    }

    fn check_index(&self, env: usize) -> Result<()> {
        if env < self.num_envs {
            Ok(())
        } else {
            Err(EnvError::IndexOutOfRange {
                what: "env",
                index: env,
                len: self.num_envs,
            })
        }
    }

    /// Fills env's history with `obs` repeated and marks it for replanning.
    fn restart(&mut self, env: usize, obs: &[f32]) {
        let h = self.spec.obs_horizon * self.spec.obs_dim;
        for row in self.history[env * h..(env + 1) * h].chunks_exact_mut(self.spec.obs_dim) {
            row.copy_from_slice(obs);
        }
        self.needs_plan[env] = true;
        self.next_pos[env] = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A chunk policy that returns its call count: row `k` of the chunk for batch row `b` of
    /// call `c` (counting from 0) is `1000·c + 100·b + k` in every action dimension; it records
    /// every history batch it was given.
    struct Counter {
        spec: ChunkSpec,
        calls: usize,
        seen: Vec<(usize, Vec<f32>)>,
    }

    impl ChunkPolicy for Counter {
        fn chunk_spec(&self) -> ChunkSpec {
            self.spec
        }
        fn predict_chunk(
            &mut self,
            obs_history: &[f32],
            batch: usize,
            chunk: &mut [f32],
        ) -> Result<()> {
            let s = self.spec;
            assert_eq!(obs_history.len(), batch * s.obs_horizon * s.obs_dim);
            assert_eq!(chunk.len(), batch * s.action_horizon * s.action_dim);
            for b in 0..batch {
                for k in 0..s.action_horizon {
                    for j in 0..s.action_dim {
                        chunk[(b * s.action_horizon + k) * s.action_dim + j] =
                            (1000 * self.calls + 100 * b + k) as f32;
                    }
                }
            }
            self.seen.push((batch, obs_history.to_vec()));
            self.calls += 1;
            Ok(())
        }
    }

    fn spec(to: usize, ta: usize) -> ChunkSpec {
        ChunkSpec {
            obs_horizon: to,
            action_horizon: ta,
            obs_dim: 1,
            action_dim: 1,
        }
    }

    /// The timing diagram of the crate docs (T_o = 2, T_a = 8, T_exec = 4), for 3 envs: env 0
    /// runs undisturbed, env 1 is auto-reset by the observation of step 5 (mid-chunk), env 2 is
    /// restarted by the caller after step 2. Checks executed actions, replan steps, batching
    /// and the history windows exactly.
    #[test]
    fn timing_matches_the_diagram_including_mid_chunk_resets() {
        let mut p = Counter {
            spec: spec(2, 8),
            calls: 0,
            seen: vec![],
        };
        let mut rh = RecedingHorizon::new(p.spec, 4, 3).unwrap();
        // Observation of env i at global step t in episode e: 100·i + 10·e + t (t global).
        let o = |i: usize, e: usize, t: usize| (100 * i + 10 * e + t) as f32;
        rh.reset(&[o(0, 0, 0), o(1, 0, 0), o(2, 0, 0)]).unwrap();
        let mut a = [0.0f32; 3];
        let mut log = vec![];
        let mut ep = [0usize; 3];
        for t in 0..12 {
            rh.next_actions(&mut p, &mut a).unwrap();
            log.push((a, [rh.chunk_index(0), rh.chunk_index(1), rh.chunk_index(2)]));
            let reset = [false, t == 5, false];
            if t == 5 {
                ep[1] += 1;
            }
            rh.observe(
                &[o(0, ep[0], t + 1), o(1, ep[1], t + 1), o(2, ep[2], t + 1)],
                &reset,
            )
            .unwrap();
            if t == 2 {
                ep[2] += 1;
                rh.reset_env(2, &[o(2, ep[2], 3)]).unwrap();
            }
        }
        // Replans: t=0 all (call 0); t=3 env 2 (call 1, restarted); t=4 env 0, env 1 (call 2);
        // t=6 env 1 (call 3, reset); t=7 env 2 (call 4); t=8 env 0 (call 5); t=10 env 1 (call 6);
        // t=11 env 2 (call 7).
        let plan_steps: Vec<usize> = vec![0, 3, 4, 6, 7, 8, 10, 11];
        assert_eq!(p.calls, plan_steps.len());
        let batches: Vec<usize> = p.seen.iter().map(|(b, _)| *b).collect();
        assert_eq!(batches, vec![3, 1, 2, 1, 1, 1, 1, 1]);
        // Histories (oldest first) handed to each call, in env order.
        let hist: Vec<Vec<f32>> = p.seen.iter().map(|(_, h)| h.clone()).collect();
        assert_eq!(
            hist[0],
            vec![
                o(0, 0, 0),
                o(0, 0, 0),
                o(1, 0, 0),
                o(1, 0, 0),
                o(2, 0, 0),
                o(2, 0, 0)
            ]
        );
        assert_eq!(
            hist[1],
            vec![o(2, 1, 3), o(2, 1, 3)],
            "restart repeats the first obs"
        );
        assert_eq!(
            hist[2],
            vec![o(0, 0, 3), o(0, 0, 4), o(1, 0, 3), o(1, 0, 4)],
            "diagram: [o3, o4] at t=4"
        );
        assert_eq!(
            hist[3],
            vec![o(1, 1, 6), o(1, 1, 6)],
            "auto-reset repeats the new first obs"
        );
        assert_eq!(hist[4], vec![o(2, 1, 6), o(2, 1, 7)]);
        assert_eq!(
            hist[5],
            vec![o(0, 0, 7), o(0, 0, 8)],
            "diagram: [o7, o8] at t=8"
        );
        assert_eq!(hist[6], vec![o(1, 1, 9), o(1, 1, 10)]);
        assert_eq!(hist[7], vec![o(2, 1, 10), o(2, 1, 11)]);
        // Executed actions: env i at step t executes row (t - plan step) of its latest chunk.
        let plans: [&[(usize, usize, usize)]; 3] = [
            // (plan step, call, batch row)
            &[(0, 0, 0), (4, 2, 0), (8, 5, 0)],
            &[(0, 0, 1), (4, 2, 1), (6, 3, 0), (10, 6, 0)],
            &[(0, 0, 2), (3, 1, 0), (7, 4, 0), (11, 7, 0)],
        ];
        for (t, (acts, idx)) in log.iter().enumerate() {
            for env in 0..3 {
                let &(ps, call, row) = plans[env].iter().rev().find(|(ps, _, _)| *ps <= t).unwrap();
                assert_eq!(
                    acts[env],
                    (1000 * call + 100 * row + (t - ps)) as f32,
                    "env {env} step {t}"
                );
                assert_eq!(idx[env], t - ps, "chunk_index env {env} step {t}");
                assert!(t - ps < 4, "never executes beyond T_exec");
            }
        }
        // After the loop env 0's history is the last T_o observations.
        assert_eq!(rh.history(0), &[o(0, 0, 11), o(0, 0, 12)]);
        assert_eq!(rh.policy_calls(), 8);
    }

    #[test]
    fn call_order_and_shapes_are_enforced() {
        let mut p = Counter {
            spec: spec(2, 4),
            calls: 0,
            seen: vec![],
        };
        assert!(matches!(
            RecedingHorizon::new(p.spec, 5, 2),
            Err(EnvError::InvalidConfig {
                key: "exec_horizon",
                ..
            })
        ));
        assert!(matches!(
            RecedingHorizon::new(p.spec, 0, 2),
            Err(EnvError::InvalidConfig { .. })
        ));
        assert!(matches!(
            RecedingHorizon::new(p.spec, 2, 0),
            Err(EnvError::InvalidConfig {
                key: "num_envs",
                ..
            })
        ));
        let mut rh = RecedingHorizon::new(p.spec, 2, 2).unwrap();
        let mut a = [0.0; 2];
        assert!(matches!(
            rh.next_actions(&mut p, &mut a),
            Err(EnvError::OutOfOrder { .. })
        ));
        assert!(matches!(
            rh.reset(&[0.0]),
            Err(EnvError::ShapeMismatch { .. })
        ));
        assert!(matches!(
            rh.reset(&[0.0, f32::NAN]),
            Err(EnvError::NonFinite { .. })
        ));
        rh.reset(&[0.0, 1.0]).unwrap();
        assert!(matches!(
            rh.observe(&[0.0, 1.0], &[false; 2]),
            Err(EnvError::OutOfOrder { .. })
        ));
        assert!(matches!(
            rh.next_actions(&mut p, &mut [0.0; 3]),
            Err(EnvError::ShapeMismatch { .. })
        ));
        let mut wrong = Counter {
            spec: spec(3, 4),
            calls: 0,
            seen: vec![],
        };
        assert!(matches!(
            rh.next_actions(&mut wrong, &mut a),
            Err(EnvError::InvalidConfig {
                key: "chunk_spec",
                ..
            })
        ));
        rh.next_actions(&mut p, &mut a).unwrap();
        assert!(matches!(
            rh.next_actions(&mut p, &mut a),
            Err(EnvError::OutOfOrder { .. })
        ));
        assert!(matches!(
            rh.reset_env(0, &[0.0]),
            Err(EnvError::OutOfOrder { .. })
        ));
        assert!(matches!(
            rh.observe(&[0.0], &[false; 2]),
            Err(EnvError::ShapeMismatch { .. })
        ));
        rh.observe(&[0.0, 1.0], &[false; 2]).unwrap();
        assert!(matches!(
            rh.reset_env(2, &[0.0]),
            Err(EnvError::IndexOutOfRange { index: 2, .. })
        ));
        assert!(rh.try_history(2).is_err());
        assert!(rh.try_chunk_index(2).is_err());
    }

    /// A policy returning NaN is reported, not executed.
    #[test]
    fn non_finite_chunks_are_rejected() {
        struct Nan;
        impl ChunkPolicy for Nan {
            fn chunk_spec(&self) -> ChunkSpec {
                spec(1, 2)
            }
            fn predict_chunk(&mut self, _: &[f32], _: usize, chunk: &mut [f32]) -> Result<()> {
                chunk.fill(f32::NAN);
                Ok(())
            }
        }
        let mut rh = RecedingHorizon::new(spec(1, 2), 2, 1).unwrap();
        rh.reset(&[0.0]).unwrap();
        assert!(matches!(
            rh.next_actions(&mut Nan, &mut [0.0]),
            Err(EnvError::NonFinite {
                what: "policy chunk",
                ..
            })
        ));
    }

    /// Law: a failing policy call changes nothing observable — the same envs replan on the
    /// next call with the same histories, and no chunk position advanced.
    #[test]
    fn policy_error_leaves_state_unchanged() {
        #[derive(Debug, thiserror::Error)]
        #[error("network exploded")]
        struct Boom;
        struct Failing;
        impl ChunkPolicy for Failing {
            fn chunk_spec(&self) -> ChunkSpec {
                spec(2, 4)
            }
            fn predict_chunk(&mut self, _: &[f32], _: usize, chunk: &mut [f32]) -> Result<()> {
                chunk.fill(7.0);
                Err(EnvError::policy(Boom))
            }
        }
        let mut rh = RecedingHorizon::new(spec(2, 4), 2, 2).unwrap();
        rh.reset(&[1.0, 2.0]).unwrap();
        let mut a = [0.0; 2];
        assert!(matches!(
            rh.next_actions(&mut Failing, &mut a),
            Err(EnvError::Policy { .. })
        ));
        assert_eq!(a, [0.0; 2], "no action handed out");
        let mut p = Counter {
            spec: spec(2, 4),
            calls: 0,
            seen: vec![],
        };
        rh.next_actions(&mut p, &mut a).unwrap();
        assert_eq!(p.seen, vec![(2, vec![1.0, 1.0, 2.0, 2.0])]);
        assert_eq!(a, [0.0, 100.0], "row 0 of fresh chunks");
        assert!(rh.replanned(0) && rh.replanned(1));
    }

    proptest! {
        /// Laws, for random T_o, T_a, T_exec and random reset patterns: an env replans exactly
        /// when it was reset on the previous observe or has executed T_exec actions; the number
        /// of policy calls equals the number of steps on which some env replanned; the history's
        /// last row is always the latest observation and a fresh history is constant.
        #[test]
        fn replan_law(to in 1usize..4, ta in 1usize..9, ex_frac in 0.0f64..1.0, n in 1usize..5,
                      resets in proptest::collection::vec(proptest::collection::vec(proptest::bool::weighted(0.15), 4), 30)) {
            let ex = 1 + ((ta as f64 - 1.0) * ex_frac).round() as usize;
            let mut p = Counter { spec: spec(to, ta), calls: 0, seen: vec![] };
            let mut rh = RecedingHorizon::new(p.spec, ex, n).unwrap();
            let mut obs: Vec<f32> = (0..n).map(|i| i as f32).collect();
            rh.reset(&obs).unwrap();
            let mut since = vec![0usize; n];
            let mut fresh = vec![true; n];
            let mut steps_with_plan = 0;
            let mut a = vec![0.0; n];
            for (t, r) in resets.iter().enumerate() {
                rh.next_actions(&mut p, &mut a).unwrap();
                let mut any = false;
                for i in 0..n {
                    let expect = fresh[i] || since[i] >= ex;
                    prop_assert_eq!(rh.replanned(i), expect);
                    any |= expect;
                    if expect { since[i] = 0; }
                    prop_assert_eq!(rh.chunk_index(i), since[i]);
                    since[i] += 1;
                    fresh[i] = false;
                }
                if any { steps_with_plan += 1; }
                for i in 0..n {
                    obs[i] = (1000 * (t + 1) + i) as f32;
                    if r[i] { fresh[i] = true; }
                }
                rh.observe(&obs, &r[..n]).unwrap();
                for i in 0..n {
                    let h = rh.history(i);
                    prop_assert_eq!(h[to - 1], obs[i]);
                    if r[i] { prop_assert!(h.iter().all(|&v| v == obs[i])); }
                }
            }
            prop_assert_eq!(p.calls, steps_with_plan);
        }

        /// Law (masking): pausing an env removes those steps from its timeline and nothing
        /// else — each env's actions on its active steps equal those of the same env run alone,
        /// unmasked, on the observations of its active steps; a paused env's action row is left
        /// untouched and it is never in a policy batch (with a policy whose chunk is a function
        /// of the history only, so batching does not matter).
        #[test]
        fn masked_envs_pause_without_side_effects(
            n in 1usize..5, t_exec in 1usize..5, mask_bits in proptest::collection::vec(any::<u8>(), 30), resets in proptest::collection::vec(any::<u8>(), 30)
        ) {
            let sp = spec(2, 4);
            let mut rh = RecedingHorizon::new(sp, t_exec.min(4), n).unwrap();
            let mut alone: Vec<RecedingHorizon> = (0..n).map(|_| RecedingHorizon::new(sp, t_exec.min(4), 1).unwrap()).collect();
            let (mut p, mut q) = (HistSum { spec: sp, batched: 0 }, HistSum { spec: sp, batched: 0 });
            let first: Vec<f32> = (0..n).map(|i| i as f32).collect();
            rh.reset(&first).unwrap();
            for (i, r) in alone.iter_mut().enumerate() {
                r.reset(&first[i..i + 1]).unwrap();
            }
            let mut active_plans = 0;
            for t in 0..30 {
                let active: Vec<bool> = (0..n).map(|i| t == 0 || (mask_bits[t] >> i) & 1 == 1).collect();
                let mut a = vec![-7.0f32; n];
                let before = p.batched;
                rh.next_actions_masked(&mut p, &active, &mut a).unwrap();
                let obs: Vec<f32> = (0..n).map(|i| (10 * t + i) as f32 * 0.1).collect();
                let reset: Vec<bool> = (0..n).map(|i| (resets[t] >> i) & 1 == 1 && (resets[t] >> 4) & 1 == 1).collect();
                let mut planned = 0;
                for i in 0..n {
                    if !active[i] {
                        prop_assert_eq!(a[i], -7.0, "a paused env's row is untouched");
                        continue;
                    }
                    let mut b = [0.0f32];
                    alone[i].next_actions(&mut q, &mut b).unwrap();
                    planned += alone[i].replanned(0) as usize;
                    prop_assert_eq!(a[i], b[0], "env {} at step {}", i, t);
                    alone[i].observe(&obs[i..i + 1], &reset[i..i + 1]).unwrap();
                }
                prop_assert_eq!(p.batched - before, planned, "only active envs are planned");
                active_plans += planned;
                rh.observe_masked(&obs, &active, &reset).unwrap();
            }
            prop_assert!(active_plans >= n);
        }
    }

    /// A chunk policy whose chunk depends on the history only: row `k` is `Σ history + k`.
    struct HistSum {
        spec: ChunkSpec,
        batched: usize,
    }

    impl ChunkPolicy for HistSum {
        fn chunk_spec(&self) -> ChunkSpec {
            self.spec
        }
        fn predict_chunk(
            &mut self,
            obs_history: &[f32],
            batch: usize,
            chunk: &mut [f32],
        ) -> Result<()> {
            let (h, ta) = (
                self.spec.obs_horizon * self.spec.obs_dim,
                self.spec.action_horizon,
            );
            for b in 0..batch {
                let s: f32 = obs_history[b * h..(b + 1) * h].iter().sum();
                for k in 0..ta {
                    chunk[b * ta + k] = s + k as f32;
                }
            }
            self.batched += batch;
            Ok(())
        }
    }
}
