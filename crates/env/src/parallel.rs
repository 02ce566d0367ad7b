//! A vector env that steps its envs in parallel on its own rayon thread pool.

use rayon::prelude::*;

use crate::autoreset::{
    assemble, check_actions, check_masked_actions, common_spaces, reset_slot, EnvSlot,
};
// Re-exported for `sync_vec_env.rs`, which still names it by this path.
use crate::autoreset::State;
use crate::{derive_seed, BoxSpace, Env, EnvError, Result, VecEnv, VecStep};

/// `N` envs stepped in parallel with rayon, on a thread pool owned by this vector env, with
/// same-step autoreset (see [`VecStep`]).
///
/// Every env is stepped independently and its results are written to its own row, so the
/// output is a pure function of the base seed and the actions: the same for 1, 2 or 64
/// threads. Actions are validated (length, finiteness) before any env is stepped. If an env
/// itself fails during a step, the other envs may have advanced; the error is returned (the
/// lowest failing env index wins) and further steps return [`EnvError::NeedsReset`] until
/// [`VecEnv::reset`] is called. With a one-thread pool, `step` runs on the calling thread.
pub struct ParallelVecEnv<E: Env + Send> {
    slots: Vec<EnvSlot<E>>,
    observation_space: BoxSpace,
    action_space: BoxSpace,
    pool: rayon::ThreadPool,
    /// Envs per rayon task: small envs are stepped in runs to keep scheduling overhead low.
    min_len: usize,
    state: State,
}

impl<E: Env + Send> ParallelVecEnv<E> {
    /// Wraps `envs` with a thread pool as large as rayon's global one: `RAYON_NUM_THREADS`
    /// when set (a job given its threads), else one thread per available core.
    ///
    /// Errors: no envs, or envs with differing spaces ([`EnvError::InvalidConfig`]); the thread
    /// pool cannot be built ([`EnvError::Backend`]).
    pub fn new(envs: Vec<E>) -> Result<Self> {
        Self::with_threads(envs, rayon::current_num_threads().max(1))
    }

    /// Wraps `envs` with a thread pool of `threads` threads (`≥ 1`).
    ///
    /// Errors: as [`new`](Self::new), and `threads == 0` ([`EnvError::InvalidConfig`]).
    pub fn with_threads(envs: Vec<E>, threads: usize) -> Result<Self> {
        if threads == 0 {
            return Err(EnvError::InvalidConfig {
                key: "threads",
                reason: "must be ≥ 1, got 0".into(),
            });
        }
        let (observation_space, action_space) = common_spaces(&envs)?;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("resdock-venv-{i}"))
            .build()
            .map_err(EnvError::backend)?;
        let n = envs.len();
        Ok(Self {
            slots: envs.into_iter().map(EnvSlot::new).collect(),
            observation_space,
            action_space,
            pool,
            min_len: n.div_ceil(4 * threads).max(1),
            state: State::Fresh,
        })
    }

    /// Builds `num_envs` envs with `make(i)` and wraps them with `threads` threads.
    pub fn from_fn(
        num_envs: usize,
        threads: usize,
        make: impl FnMut(usize) -> Result<E>,
    ) -> Result<Self> {
        let envs = (0..num_envs).map(make).collect::<Result<Vec<_>>>()?;
        Self::with_threads(envs, threads)
    }

    /// The number of threads in the pool.
    pub fn num_threads(&self) -> usize {
        self.pool.current_num_threads()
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

impl<E: Env + Send> VecEnv for ParallelVecEnv<E> {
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
        let slots = &mut self.slots;
        let rows: Vec<Result<Vec<f32>>> = self.pool.install(|| {
            slots
                .par_iter_mut()
                .enumerate()
                .map(|(i, s)| s.reset(Some(derive_seed(seed, i as u64))))
                .collect()
        });
        let mut obs = Vec::with_capacity(rows.len() * obs_dim);
        for r in rows {
            let r = r.inspect_err(|_| self.state = State::Failed)?;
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
        let min_len = self.min_len;
        let slots = &mut self.slots;
        let outcomes = if self.pool.current_num_threads() == 1 {
            // One thread: step on the calling thread and skip the hand-off to the pool.
            slots
                .iter_mut()
                .zip(actions.chunks_exact(da))
                .map(|(s, a)| s.step(a))
                .collect::<Vec<_>>()
        } else {
            self.pool.install(|| {
                slots
                    .par_iter_mut()
                    .zip(actions.par_chunks_exact(da))
                    .with_min_len(min_len)
                    .map(|(s, a)| s.step(a))
                    .collect::<Vec<_>>()
            })
        };
        assemble(self.observation_space.dim(), outcomes).inspect_err(|_| self.state = State::Failed)
    }

    fn step_masked(&mut self, actions: &[f32], active: &[bool]) -> Result<VecStep<Self::Metrics>> {
        self.state.check()?;
        check_masked_actions(&self.action_space, self.slots.len(), actions, active)?;
        let da = self.action_space.dim();
        let slots = &mut self.slots;
        let step = |(s, (a, &on)): (&mut EnvSlot<E>, (&[f32], &bool))| {
            if on {
                s.step(a)
            } else {
                Ok(s.idle())
            }
        };
        let outcomes = if self.pool.current_num_threads() == 1 {
            slots
                .iter_mut()
                .zip(actions.chunks_exact(da).zip(active))
                .map(step)
                .collect::<Vec<_>>()
        } else {
            // One env per task: idle envs cost nothing, and work stealing spreads the few
            // active ones of an evaluation's tail over the threads (the full step's `min_len`
            // runs could put them all on one thread).
            self.pool.install(|| {
                slots
                    .par_iter_mut()
                    .zip(actions.par_chunks_exact(da).zip(active.par_iter()))
                    .with_min_len(1)
                    .map(step)
                    .collect::<Vec<_>>()
            })
        };
        assemble(self.observation_space.dim(), outcomes).inspect_err(|_| self.state = State::Failed)
    }
}

impl<E: Env + Send> std::fmt::Debug for ParallelVecEnv<E> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ParallelVecEnv")
            .field("num_envs", &self.slots.len())
            .field("threads", &self.num_threads())
            .field("observation_space", &self.observation_space)
            .field("action_space", &self.action_space)
            .finish_non_exhaustive()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::toy::{PointReach, PointReachConfig, PointReachMetrics};
    use crate::{Info, Step, SyncVecEnv};
    use proptest::prelude::*;
    use rand::SeedableRng;

    fn cfg() -> PointReachConfig {
        // Short episodes so that both truncations and (with the homing actions) terminations occur.
        PointReachConfig {
            max_steps: 12,
            goal_radius: 0.3,
            hold_steps: 2,
            ..PointReachConfig::default()
        }
    }

    fn envs(n: usize) -> Vec<PointReach> {
        (0..n).map(|_| PointReach::new(cfg()).unwrap()).collect()
    }

    /// Actions for step `t`: env `i` homes on its goal (from the obs) on odd envs, random on even.
    fn actions(obs: &[f32], n: usize, rng: &mut rand_chacha::ChaCha8Rng) -> Vec<f32> {
        let space = BoxSpace::uniform(2, -1.0, 1.0).unwrap();
        (0..n)
            .flat_map(|i| {
                let o = &obs[i * 4..i * 4 + 4];
                let r = space.sample(rng);
                if i % 2 == 1 {
                    vec![(o[2] - o[0]) * 10.0, (o[3] - o[1]) * 10.0]
                } else {
                    r
                }
            })
            .collect()
    }

    fn rollout<V: VecEnv<Metrics = PointReachMetrics>>(
        v: &mut V,
        seed: u64,
        steps: usize,
    ) -> Vec<VecStep<PointReachMetrics>> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut obs = v.reset(seed).unwrap();
        let n = v.num_envs();
        (0..steps)
            .map(|_| {
                let s = v.step(&actions(&obs, n, &mut rng)).unwrap();
                obs = s.obs.clone();
                s
            })
            .collect()
    }

    /// Law (same-step autoreset): the vector env equals N independent envs run by hand with
    /// seeds `derive_seed(seed, i)`, where an ended episode's last `Env::step` obs is the
    /// record's `final_obs`, the row's obs is the next `reset(None)` obs, and the record's
    /// return and length are the sums over the episode. The first obs equals a fresh
    /// `reset(Some(derive_seed(seed, i)))`.
    #[test]
    fn autoreset_is_exact() {
        let (n, seed) = (6, 42);
        let mut v = ParallelVecEnv::with_threads(envs(n), 2).unwrap();
        let mut manual = envs(n);
        let mut obs: Vec<f32> = Vec::new();
        for (i, e) in manual.iter_mut().enumerate() {
            let fresh = PointReach::new(cfg())
                .unwrap()
                .reset(Some(derive_seed(seed, i as u64)))
                .unwrap()
                .0;
            let (o, _) = e.reset(Some(derive_seed(seed, i as u64))).unwrap();
            assert_eq!(o, fresh);
            obs.extend(o);
        }
        assert_eq!(v.reset(seed).unwrap(), obs);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut returns = vec![0.0f64; n];
        let mut lens = vec![0u32; n];
        let (mut ended, mut terminated) = (0, 0);
        for _ in 0..60 {
            let a = actions(&obs, n, &mut rng);
            let vs = v.step(&a).unwrap();
            for (i, e) in manual.iter_mut().enumerate() {
                let s: Step<PointReachMetrics> = e.step(&a[i * 2..i * 2 + 2]).unwrap();
                returns[i] += s.reward as f64;
                lens[i] += 1;
                assert_eq!(vs.rewards[i], s.reward);
                assert_eq!(
                    (vs.terminated[i], vs.truncated[i]),
                    (s.terminated, s.truncated)
                );
                assert_eq!(vs.infos[i], s.info);
                if s.done() {
                    ended += 1;
                    terminated += s.terminated as usize;
                    let rec = vs.episodes[i].as_ref().expect("record on episode end");
                    assert_eq!(rec.final_obs, s.obs);
                    assert_eq!(rec.final_info, s.info);
                    assert_eq!((rec.episode_return, rec.length), (returns[i], lens[i]));
                    assert_eq!((rec.terminated, rec.truncated), (s.terminated, s.truncated));
                    let (o, info) = e.reset(None).unwrap();
                    assert_eq!(info.episode_step, 0);
                    assert_eq!(
                        &vs.obs[i * 4..i * 4 + 4],
                        &o[..],
                        "row holds the new episode's first obs"
                    );
                    returns[i] = 0.0;
                    lens[i] = 0;
                } else {
                    assert!(vs.episodes[i].is_none());
                    assert_eq!(&vs.obs[i * 4..i * 4 + 4], &s.obs[..]);
                }
            }
            obs = vs.obs;
        }
        assert!(
            ended >= 10 && terminated >= 3,
            "the test must exercise both ends ({ended}, {terminated})"
        );
        // reset_env with a seed equals a fresh seeded reset.
        let fresh = PointReach::new(cfg()).unwrap().reset(Some(99)).unwrap().0;
        assert_eq!(v.reset_env(3, Some(99)).unwrap(), fresh);
        assert!(matches!(
            v.reset_env(6, None),
            Err(EnvError::IndexOutOfRange { index: 6, .. })
        ));
    }

    /// Law: rollouts are a pure function of the seed — identical for 1, 2 and 4 threads and for
    /// the sequential `SyncVecEnv`.
    #[test]
    fn determinism_across_thread_counts() {
        let n = 13;
        let reference = rollout(&mut SyncVecEnv::new(envs(n)).unwrap(), 7, 40);
        for threads in [1, 2, 4] {
            let mut v = ParallelVecEnv::with_threads(envs(n), threads).unwrap();
            assert_eq!(v.num_threads(), threads);
            assert_eq!(rollout(&mut v, 7, 40), reference, "{threads} threads");
        }
        assert_ne!(
            rollout(&mut SyncVecEnv::new(envs(n)).unwrap(), 8, 40),
            reference,
            "the seed matters"
        );
    }

    /// An env whose simulator fails on its `fail_at`-th step.
    struct Faulty {
        inner: PointReach,
        steps: u32,
        fail_at: u32,
    }

    #[derive(Debug, thiserror::Error)]
    #[error("simulated simulator fault")]
    struct Fault;

    impl Env for Faulty {
        type Metrics = PointReachMetrics;
        fn observation_space(&self) -> &BoxSpace {
            self.inner.observation_space()
        }
        fn action_space(&self) -> &BoxSpace {
            self.inner.action_space()
        }
        fn reset(&mut self, seed: Option<u64>) -> Result<(Vec<f32>, Info<PointReachMetrics>)> {
            self.inner.reset(seed)
        }
        fn step(&mut self, a: &[f32]) -> Result<Step<PointReachMetrics>> {
            self.steps += 1;
            if self.steps == self.fail_at {
                return Err(EnvError::backend(Fault));
            }
            self.inner.step(a)
        }
    }

    #[test]
    fn bad_input_and_env_faults_are_typed_errors() {
        assert!(matches!(
            ParallelVecEnv::<PointReach>::new(vec![]),
            Err(EnvError::InvalidConfig {
                key: "num_envs",
                ..
            })
        ));
        assert!(matches!(
            ParallelVecEnv::with_threads(envs(2), 0),
            Err(EnvError::InvalidConfig { key: "threads", .. })
        ));
        let mixed = vec![
            PointReach::new(cfg()).unwrap(),
            PointReach::new(PointReachConfig { dim: 3, ..cfg() }).unwrap(),
        ];
        assert!(matches!(
            ParallelVecEnv::new(mixed),
            Err(EnvError::InvalidConfig { key: "envs", .. })
        ));

        let mut v = ParallelVecEnv::with_threads(envs(2), 2).unwrap();
        assert!(matches!(
            v.step(&[0.0; 4]),
            Err(EnvError::NeedsReset { .. })
        ));
        v.reset(0).unwrap();
        assert!(matches!(
            v.step(&[0.0; 3]),
            Err(EnvError::ShapeMismatch {
                expected: 4,
                got: 3,
                ..
            })
        ));
        assert!(matches!(
            v.step(&[0.0, 0.0, f32::NAN, 0.0]),
            Err(EnvError::NonFinite { index: 2, .. })
        ));
        v.step(&[0.0; 4]).unwrap();

        let faulty = (0..3)
            .map(|i| Faulty {
                inner: PointReach::new(cfg()).unwrap(),
                steps: 0,
                fail_at: if i == 1 { 2 } else { u32::MAX },
            })
            .collect();
        let mut v = ParallelVecEnv::with_threads(faulty, 2).unwrap();
        v.reset(0).unwrap();
        v.step(&[0.0; 6]).unwrap();
        assert!(matches!(v.step(&[0.0; 6]), Err(EnvError::Backend { .. })));
        assert!(
            matches!(v.step(&[0.0; 6]), Err(EnvError::NeedsReset { .. })),
            "poisoned until reset"
        );
        v.reset(0).unwrap();
        v.step(&[0.0; 6]).unwrap();
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]
        /// Law: for any seed, env count and thread count, the parallel env equals the sequential one.
        #[test]
        fn parallel_equals_sequential(seed in any::<u64>(), n in 1usize..10, threads in 1usize..5) {
            let a = rollout(&mut SyncVecEnv::new(envs(n)).unwrap(), seed, 15);
            let b = rollout(&mut ParallelVecEnv::with_threads(envs(n), threads).unwrap(), seed, 15);
            prop_assert_eq!(a, b);
        }

        /// Law (masked step): an idle env is not stepped at all — stepping the masked vector
        /// env equals stepping each env by hand only on the steps where it is active; an idle
        /// row repeats the env's last observation with reward 0 and no flags, and NaN actions
        /// in idle rows are accepted. The sequential and parallel envs agree.
        #[test]
        fn masked_step_skips_idle_envs(seed in any::<u64>(), n in 1usize..8, threads in 1usize..4, mask_seed in any::<u64>()) {
            let mut par = ParallelVecEnv::with_threads(envs(n), threads).unwrap();
            let mut seq = SyncVecEnv::new(envs(n)).unwrap();
            let mut manual = envs(n);
            let mut obs = par.reset(seed).unwrap();
            prop_assert_eq!(&seq.reset(seed).unwrap(), &obs);
            for (i, e) in manual.iter_mut().enumerate() {
                e.reset(Some(derive_seed(seed, i as u64))).unwrap();
            }
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(mask_seed);
            for _ in 0..25 {
                let active: Vec<bool> = (0..n).map(|_| rand::Rng::random_bool(&mut rng, 0.6)).collect();
                let mut a = actions(&obs, n, &mut rng);
                for (i, on) in active.iter().enumerate() {
                    if !on {
                        a[i * 2] = f32::NAN;
                    }
                }
                let vs = par.step_masked(&a, &active).unwrap();
                prop_assert_eq!(&seq.step_masked(&a, &active).unwrap(), &vs);
                for (i, e) in manual.iter_mut().enumerate() {
                    let row = &vs.obs[i * 4..i * 4 + 4];
                    if !active[i] {
                        prop_assert_eq!(row, &obs[i * 4..i * 4 + 4]);
                        prop_assert_eq!((vs.rewards[i], vs.terminated[i], vs.truncated[i]), (0.0, false, false));
                        prop_assert!(vs.episodes[i].is_none() && !vs.infos[i].success);
                        continue;
                    }
                    let st = e.step(&a[i * 2..i * 2 + 2]).unwrap();
                    prop_assert_eq!(vs.rewards[i], st.reward);
                    prop_assert_eq!(vs.done(i), st.done());
                    let o = if st.done() { e.reset(None).unwrap().0 } else { st.obs };
                    prop_assert_eq!(row, &o[..]);
                }
                obs = vs.obs;
            }
            // An all-true mask is the plain step; a mask of the wrong length is a typed error.
            let all = vec![true; n];
            let (mut plain, mut masked) = (ParallelVecEnv::with_threads(envs(n), threads).unwrap(), ParallelVecEnv::with_threads(envs(n), threads).unwrap());
            let o = plain.reset(seed).unwrap();
            masked.reset(seed).unwrap();
            for _ in 0..15 {
                let a = actions(&o, n, &mut rng);
                prop_assert_eq!(plain.step(&a).unwrap(), masked.step_masked(&a, &all).unwrap());
            }
            let short = matches!(par.step_masked(&actions(&obs, n, &mut rng), &all[1..]), Err(EnvError::ShapeMismatch { .. }));
            prop_assert!(short, "a short mask must be a shape error");
        }
    }
}
