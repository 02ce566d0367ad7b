//! The composed base + residual policy of eq. (3), one for every method and every learner.

use resdock_env::{BoxSpace, ChunkPolicy, RecedingHorizon};

use crate::compose::compose;
use crate::error::{check_len, invalid, Result};
use crate::eval_policy::EvalPolicy;
use crate::mode::{ResidualActor, ResidualMode};

/// `a_t = clip(a_base_t + α·μ_res(ô_t, a_base_t))` with the deterministic (mean) residual (deterministic
/// evaluation), one composition for every method of Table 1:
///
/// | method | `residual` | `base` |
/// | --- | --- | --- |
/// | DP (IL only) | `None` | `Some` |
/// | PPO from scratch | `Some` (scratch mode, α = 1) | `None` |
/// | an off-policy residual (TD3, …) | `Some` (its deterministic actor) | `Some` |
/// | C-Resi | `Some` (chunk-level: μ held for the executed chunk) | `Some` |
/// | Resi | `Some` (per-step) | `Some` |
///
/// The normaliser is used frozen (evaluation never updates it).
pub struct ComposedPolicy<'a> {
    residual: Option<&'a dyn ResidualActor>,
    base: Option<(&'a mut dyn ChunkPolicy, RecedingHorizon)>,
    alpha: f32,
    space: BoxSpace,
    num_envs: usize,
    obs_norm: Vec<f32>,
    base_actions: Vec<f32>,
    held: Vec<f32>,
    /// A chunk residual's sequence per slot, `[N, T_exec·D_a]` (empty for one-step residuals).
    held_seq: Vec<f32>,
    /// Scratch: the executed parts of the slots' base chunks, `[N, T_exec·D_a]`.
    exec_chunks: Vec<f32>,
    clipped: u64,
}

impl<'a> ComposedPolicy<'a> {
    /// A composed policy for `num_envs` slots. `alpha` is the residual scale (use
    /// e.g. PPO's `PpoConfig::effective_alpha`), `exec_horizon` the
    /// base policy's `T_exec`, `action_space` the env's.
    ///
    /// Errors: neither a residual nor a base, a residual mode that needs a base without one
    /// (or scratch with one), or dimensions that do not match ([`ResidualError::InvalidConfig`](crate::ResidualError)).
    pub fn new(
        residual: Option<&'a dyn ResidualActor>,
        base: Option<&'a mut dyn ChunkPolicy>,
        alpha: f32,
        exec_horizon: usize,
        action_space: &BoxSpace,
        num_envs: usize,
    ) -> Result<Self> {
        let da = action_space.dim();
        if let Some(ac) = residual {
            check_len("residual action dim vs action space", da, ac.action_dim())?;
            match (ac.mode(), base.is_some()) {
                (ResidualMode::Scratch, true) => {
                    return Err(invalid("base", "a scratch policy takes no base policy"))
                }
                (ResidualMode::PerStep | ResidualMode::ChunkLevel, false) => {
                    return Err(invalid("base", "a residual policy needs a base policy"))
                }
                _ => {}
            }
        } else if base.is_none() {
            return Err(invalid("base", "need a residual, a base policy, or both"));
        }
        let steps = residual.map_or(1, |r| r.residual_steps());
        if steps != 1
            && (residual.map(|r| r.mode()) != Some(ResidualMode::ChunkLevel)
                || steps != exec_horizon)
        {
            return Err(invalid(
                "residual",
                format!(
                    "a residual covering {steps} steps must be chunk-level and cover the \
                     executed chunk (T_exec = {exec_horizon})"
                ),
            ));
        }
        let base = match base {
            Some(p) => {
                let spec = p.chunk_spec();
                check_len(
                    "base policy action dim vs action space",
                    da,
                    spec.action_dim,
                )?;
                let rh = RecedingHorizon::new(spec, exec_horizon, num_envs)?;
                Some((p, rh))
            }
            None => None,
        };
        Ok(Self {
            residual,
            base,
            alpha,
            space: action_space.clone(),
            num_envs,
            obs_norm: Vec::new(),
            base_actions: vec![0.0; num_envs * da],
            held: vec![0.0; num_envs * da],
            held_seq: if steps > 1 {
                vec![0.0; num_envs * steps * da]
            } else {
                Vec::new()
            },
            exec_chunks: Vec::new(),
            clipped: 0,
        })
    }

    /// The number of action components clipped to the action space so far.
    pub fn clipped(&self) -> u64 {
        self.clipped
    }

    /// The scaled residuals `α·u` `[N, D_a]` the last [`act`](EvalPolicy::act) added to the
    /// base actions, before the clip (zero without a residual; the whole action in the
    /// scratch mode, where α = 1).
    pub fn last_scaled_residuals(&self) -> Vec<f32> {
        if self.residual.is_none() {
            return vec![0.0; self.held.len()];
        }
        self.held.iter().map(|u| self.alpha * u).collect()
    }

    /// Lets go of the networks and keeps the per-slot state (observation histories, chunks,
    /// held residuals): for an owner that holds the networks itself and composes across calls
    /// (the Python binding's policy object). [`ComposedState::attach`] resumes it.
    pub fn into_state(self) -> ComposedState {
        ComposedState {
            residual_mode: self.residual.map(|r| r.mode()),
            horizon: self.base.map(|(_, rh)| rh),
            alpha: self.alpha,
            space: self.space,
            num_envs: self.num_envs,
            obs_norm: self.obs_norm,
            base_actions: self.base_actions,
            held: self.held,
            held_seq: self.held_seq,
            clipped: self.clipped,
        }
    }
}

/// The per-slot state of a [`ComposedPolicy`] without its networks
/// ([`ComposedPolicy::into_state`]): the base policy's receding horizon, the held residuals,
/// the clip counter. Owns no borrow, so it can live beside the networks it is attached to.
#[derive(Debug, Clone)]
pub struct ComposedState {
    residual_mode: Option<ResidualMode>,
    horizon: Option<RecedingHorizon>,
    alpha: f32,
    space: BoxSpace,
    num_envs: usize,
    obs_norm: Vec<f32>,
    base_actions: Vec<f32>,
    held: Vec<f32>,
    held_seq: Vec<f32>,
    clipped: u64,
}

impl ComposedState {
    /// The number of slots.
    pub fn num_envs(&self) -> usize {
        self.num_envs
    }

    /// Resumes composing with `residual` and `base`, which must be the kinds of networks the
    /// state was made with: a residual of the same mode (or none if it had none), a base
    /// policy of the same chunk shape (or none).
    ///
    /// Errors: a residual or base that is missing, extra, or of another mode or chunk shape
    /// ([`ResidualError::InvalidConfig`](crate::ResidualError)).
    pub fn attach<'a>(
        self,
        residual: Option<&'a dyn ResidualActor>,
        base: Option<&'a mut dyn ChunkPolicy>,
    ) -> Result<ComposedPolicy<'a>> {
        if residual.map(|r| r.mode()) != self.residual_mode {
            return Err(invalid(
                "residual",
                format!(
                    "the state was made with residual {:?}, got {:?}",
                    self.residual_mode,
                    residual.map(|r| r.mode())
                ),
            ));
        }
        let base = match (base, self.horizon) {
            (Some(p), Some(rh)) => {
                if p.chunk_spec() != rh.spec() {
                    return Err(invalid(
                        "base",
                        "the base policy's chunk shape differs from the state's",
                    ));
                }
                Some((p, rh))
            }
            (None, None) => None,
            (Some(_), None) => {
                return Err(invalid("base", "the state was made without a base policy"))
            }
            (None, Some(_)) => {
                return Err(invalid("base", "the state was made with a base policy"))
            }
        };
        Ok(ComposedPolicy {
            residual,
            base,
            alpha: self.alpha,
            space: self.space,
            num_envs: self.num_envs,
            obs_norm: self.obs_norm,
            base_actions: self.base_actions,
            held: self.held,
            held_seq: self.held_seq,
            exec_chunks: Vec::new(),
            clipped: self.clipped,
        })
    }
}

impl EvalPolicy for ComposedPolicy<'_> {
    fn reset(&mut self, obs: &[f32]) -> Result<()> {
        if let Some((_, rh)) = &mut self.base {
            rh.reset(obs)?;
        }
        Ok(())
    }

    fn act(&mut self, obs: &[f32], active: &[bool], actions: &mut [f32]) -> Result<()> {
        let (n, da) = (self.num_envs, self.space.dim());
        check_len("actions", n * da, actions.len())?;
        check_len("active mask", n, active.len())?;
        match &mut self.base {
            Some((p, rh)) => rh.next_actions_masked(&mut **p, active, &mut self.base_actions)?,
            None => self.base_actions.iter_mut().for_each(|a| *a = 0.0),
        }
        let Some(ac) = self.residual else {
            actions.copy_from_slice(&self.base_actions);
            self.clipped += actions
                .chunks_exact_mut(da)
                .map(|r| self.space.clip(r))
                .sum::<usize>() as u64;
            return Ok(());
        };
        self.obs_norm.resize(obs.len(), 0.0);
        ac.normalizer().normalize(obs, &mut self.obs_norm)?;
        if !self.held_seq.is_empty() {
            // A chunk residual: a fresh sequence where a slot replanned, then step k of it.
            let Some((_, rh)) = &self.base else {
                return Err(invalid("base", "a chunk residual needs a base policy"));
            };
            let w = ac.residual_steps() * da;
            self.exec_chunks.clear();
            for e in 0..n {
                self.exec_chunks
                    .extend_from_slice(&rh.current_chunk(e)[..w]);
            }
            let seq = ac.residual_mean(&self.obs_norm, &self.exec_chunks, n)?;
            check_len("chunk residual", n * w, seq.len())?;
            for e in 0..n {
                if rh.replanned(e) {
                    self.held_seq[e * w..(e + 1) * w].copy_from_slice(&seq[e * w..(e + 1) * w]);
                }
                let k = rh.chunk_index(e);
                self.held[e * da..(e + 1) * da]
                    .copy_from_slice(&self.held_seq[e * w + k * da..e * w + (k + 1) * da]);
            }
        } else {
            let mean = ac.residual_mean(&self.obs_norm, &self.base_actions, n)?;
            for e in 0..n {
                let fresh = match (&self.base, ac.mode()) {
                    (Some((_, rh)), ResidualMode::ChunkLevel) => rh.replanned(e),
                    _ => true,
                };
                if fresh {
                    self.held[e * da..(e + 1) * da].copy_from_slice(&mean[e * da..(e + 1) * da]);
                }
            }
        }
        self.clipped += compose(
            &self.base_actions,
            &self.held,
            self.alpha,
            &self.space,
            actions,
        )? as u64;
        Ok(())
    }

    fn observe(&mut self, obs: &[f32], active: &[bool], reset: &[bool]) -> Result<()> {
        if let Some((_, rh)) = &mut self.base {
            rh.observe_masked(obs, active, reset)?;
        }
        Ok(())
    }

    fn reset_env(&mut self, env: usize, obs: &[f32]) -> Result<()> {
        if let Some((_, rh)) = &mut self.base {
            rh.reset_env(env, obs)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ObsNormConfig, ObsNormalizer, ResidualMode};
    use resdock_env::toy::{BiasedReach, BiasedReachConfig};
    use resdock_env::{Env, SyncVecEnv, VecEnv};

    /// A residual actor for the laws of the composition: `u_j = w_j · [ô, a_base] + c_j`, a
    /// fixed affine map that depends on both inputs (so a held or a fresh residual differ).
    struct Affine {
        mode: ResidualMode,
        d_o: usize,
        d_a: usize,
        norm: ObsNormalizer,
    }

    impl Affine {
        fn new(mode: ResidualMode, d_o: usize, d_a: usize) -> Self {
            let norm = ObsNormalizer::new(&ObsNormConfig::None, d_o).unwrap();
            Self {
                mode,
                d_o,
                d_a,
                norm,
            }
        }
    }

    impl ResidualActor for Affine {
        fn mode(&self) -> ResidualMode {
            self.mode
        }
        fn action_dim(&self) -> usize {
            self.d_a
        }
        fn normalizer(&self) -> &ObsNormalizer {
            &self.norm
        }
        fn residual_mean(&self, obs: &[f32], base: &[f32], n: usize) -> Result<Vec<f32>> {
            check_len("obs", n * self.d_o, obs.len())?;
            check_len("base", n * self.d_a, base.len())?;
            let mut u = Vec::with_capacity(n * self.d_a);
            for e in 0..n {
                let (o, b) = (
                    &obs[e * self.d_o..][..self.d_o],
                    &base[e * self.d_a..][..self.d_a],
                );
                for j in 0..self.d_a {
                    let so: f32 = o
                        .iter()
                        .enumerate()
                        .map(|(k, x)| x * (0.3 + 0.1 * ((j + k) % 3) as f32))
                        .sum();
                    let sb: f32 = b.iter().map(|x| -0.5 * x).sum();
                    u.push(so + sb + 0.05 * (j as f32 + 1.0));
                }
            }
            Ok(u)
        }
    }

    /// `n` default toy reach envs, with their observation and action dimensions.
    fn reach_envs(n: usize) -> (Vec<BiasedReach>, usize, usize) {
        let envs: Vec<BiasedReach> = (0..n)
            .map(|_| BiasedReach::new(BiasedReachConfig::default()).unwrap())
            .collect();
        let (d_o, d_a) = (
            envs[0].observation_space().dim(),
            envs[0].action_space().dim(),
        );
        (envs, d_o, d_a)
    }

    /// Law: suspending a composed policy into its state and attaching the networks again
    /// between every step changes nothing: the actions are bit-identical to an uninterrupted
    /// policy's, across autoresets, for a per-step and a chunk-level residual.
    #[test]
    fn suspending_between_steps_changes_no_action() {
        for mode in [ResidualMode::PerStep, ResidualMode::ChunkLevel] {
            let n = 3;
            let (envs, d_o, d_a) = reach_envs(n);
            let ac = Affine::new(mode, d_o, d_a);
            let (mut e1, mut e2) = (envs[0].expert(), envs[0].expert());
            let mut venv = SyncVecEnv::new(envs).unwrap();
            let space = venv.action_space().clone();
            let mut whole =
                ComposedPolicy::new(Some(&ac), Some(&mut e1), 0.3, 4, &space, n).unwrap();
            let mut state = Some(
                ComposedPolicy::new(Some(&ac), Some(&mut e2), 0.3, 4, &space, n)
                    .unwrap()
                    .into_state(),
            );
            let obs = venv.reset(11).unwrap();
            whole.reset(&obs).unwrap();
            let mut p = state
                .take()
                .unwrap()
                .attach(Some(&ac), Some(&mut e2))
                .unwrap();
            p.reset(&obs).unwrap();
            state = Some(p.into_state());
            let active = vec![true; n];
            let (mut a1, mut a2) = (vec![0.0; n * d_a], vec![0.0; n * d_a]);
            let mut resets = 0;
            for _ in 0..120 {
                let mut p = state
                    .take()
                    .unwrap()
                    .attach(Some(&ac), Some(&mut e2))
                    .unwrap();
                whole.act(&obs, &active, &mut a1).unwrap();
                p.act(&obs, &active, &mut a2).unwrap();
                assert_eq!(a1, a2, "{mode:?}");
                let step = venv.step(&a1).unwrap();
                let done: Vec<bool> = (0..n).map(|i| step.done(i)).collect();
                resets += done.iter().filter(|d| **d).count();
                whole.observe(&step.obs, &active, &done).unwrap();
                p.observe(&step.obs, &active, &done).unwrap();
                assert_eq!(whole.clipped(), p.clipped());
                state = Some(p.into_state());
            }
            assert!(resets > 0, "the rollout crossed no autoreset");
        }
    }

    /// Law: `last_scaled_residuals` is what the residual added: the composed action minus the
    /// base policy's action (the same expert, seeded alike, without a residual) wherever the
    /// clip did not act; without a residual it is zero.
    #[test]
    fn scaled_residuals_are_the_difference_to_the_base() {
        let n = 3;
        let (envs, d_o, d_a) = reach_envs(n);
        let ac = Affine::new(ResidualMode::PerStep, d_o, d_a);
        let (mut e1, mut e2) = (envs[0].expert(), envs[0].expert());
        let mut venv = SyncVecEnv::new(envs).unwrap();
        let space = venv.action_space().clone();
        let alpha = 0.3;
        let mut with = ComposedPolicy::new(Some(&ac), Some(&mut e1), alpha, 4, &space, n).unwrap();
        let mut base = ComposedPolicy::new(None, Some(&mut e2), 1.0, 4, &space, n).unwrap();
        let mut obs = venv.reset(5).unwrap();
        with.reset(&obs).unwrap();
        base.reset(&obs).unwrap();
        let active = vec![true; n];
        let (mut a, mut b) = (vec![0.0; n * d_a], vec![0.0; n * d_a]);
        let mut compared = 0;
        for _ in 0..20 {
            with.act(&obs, &active, &mut a).unwrap();
            base.act(&obs, &active, &mut b).unwrap();
            let r = with.last_scaled_residuals();
            assert_eq!(r.len(), n * d_a);
            assert!(
                r.iter().any(|x| *x != 0.0),
                "the affine residual is not zero"
            );
            assert!(base.last_scaled_residuals().iter().all(|x| *x == 0.0));
            for j in 0..n * d_a {
                let k = j % d_a;
                let (lo, hi) = (space.low()[k], space.high()[k]);
                if a[j] > lo && a[j] < hi && b[j] + r[j] > lo && b[j] + r[j] < hi {
                    assert!(
                        (a[j] - (b[j] + r[j])).abs() <= 1e-6,
                        "{j}: {} vs {} + {}",
                        a[j],
                        b[j],
                        r[j]
                    );
                    compared += 1;
                }
            }
            // Both step on the residual's actions, so the two see the same observations.
            let step = venv.step(&a).unwrap();
            let done: Vec<bool> = (0..n).map(|i| step.done(i)).collect();
            with.observe(&step.obs, &active, &done).unwrap();
            base.observe(&step.obs, &active, &done).unwrap();
            obs = step.obs;
        }
        assert!(compared > 0, "the clip acted on every entry");
    }

    /// A chunk residual for the laws of the composition: for a replanning slot, step `k` of
    /// the sequence is `u_kj = Σ_i o_i·(0.2 + 0.1·((i + j + k) % 3)) − 0.3·Σ base_chunk + 0.1·k`,
    /// depending on the observation, the executed base chunk and the step.
    struct SeqAffine {
        steps: usize,
        d_o: usize,
        d_a: usize,
        norm: ObsNormalizer,
    }

    impl ResidualActor for SeqAffine {
        fn mode(&self) -> ResidualMode {
            ResidualMode::ChunkLevel
        }
        fn action_dim(&self) -> usize {
            self.d_a
        }
        fn normalizer(&self) -> &ObsNormalizer {
            &self.norm
        }
        fn residual_steps(&self) -> usize {
            self.steps
        }
        fn residual_mean(&self, obs: &[f32], base: &[f32], n: usize) -> Result<Vec<f32>> {
            let w = self.steps * self.d_a;
            check_len("obs", n * self.d_o, obs.len())?;
            check_len("base chunk", n * w, base.len())?;
            let mut u = Vec::with_capacity(n * w);
            for e in 0..n {
                let o = &obs[e * self.d_o..][..self.d_o];
                let sb: f32 = base[e * w..][..w].iter().sum();
                for k in 0..self.steps {
                    for j in 0..self.d_a {
                        let so: f32 = o
                            .iter()
                            .enumerate()
                            .map(|(i, x)| x * (0.2 + 0.1 * ((i + j + k) % 3) as f32))
                            .sum();
                        u.push(so - 0.3 * sb + 0.1 * k as f32);
                    }
                }
            }
            Ok(u)
        }
    }

    /// Law (the chunk residual, Policy Decorator): step `k` of every executed chunk adds
    /// `α·u_k` of the sequence drawn from the observation and the executed base chunk at the
    /// chunk's replan — checked against a base-only twin over whole chunks, across resets;
    /// a sequence that does not cover `T_exec`, or one of another mode, is refused.
    #[test]
    fn a_chunk_residual_adds_its_sequence_step_by_step() {
        let (n, t_exec, alpha) = (3, 4, 0.2f32);
        let (envs, d_o, d_a) = reach_envs(n);
        let norm = ObsNormalizer::new(&ObsNormConfig::None, d_o).unwrap();
        let ac = SeqAffine {
            steps: t_exec,
            d_o,
            d_a,
            norm,
        };
        let (mut e1, mut e2) = (envs[0].expert(), envs[0].expert());
        let mut venv = SyncVecEnv::new(envs).unwrap();
        let space = venv.action_space().clone();
        let bad = SeqAffine {
            steps: 3,
            d_o,
            d_a,
            norm: ObsNormalizer::new(&ObsNormConfig::None, d_o).unwrap(),
        };
        assert!(ComposedPolicy::new(Some(&bad), Some(&mut e1), alpha, t_exec, &space, n).is_err());
        let mut with =
            ComposedPolicy::new(Some(&ac), Some(&mut e1), alpha, t_exec, &space, n).unwrap();
        let mut base = ComposedPolicy::new(None, Some(&mut e2), 1.0, t_exec, &space, n).unwrap();
        let mut obs = venv.reset(9).unwrap();
        with.reset(&obs).unwrap();
        base.reset(&obs).unwrap();
        let active = vec![true; n];
        let (mut a, mut b) = (vec![0.0; n * d_a], vec![0.0; n * d_a]);
        // Per slot: the observation at the chunk's start, its base actions and residuals.
        let mut chunk: Vec<(Vec<f32>, Vec<f32>, Vec<f32>)> = vec![Default::default(); n];
        let (mut checked, mut resets) = (0, 0);
        for _ in 0..200 {
            with.act(&obs, &active, &mut a).unwrap();
            base.act(&obs, &active, &mut b).unwrap();
            let r = with.last_scaled_residuals();
            for e in 0..n {
                let c = &mut chunk[e];
                if c.1.is_empty() {
                    c.0 = obs[e * d_o..(e + 1) * d_o].to_vec();
                }
                c.1.extend_from_slice(&b[e * d_a..(e + 1) * d_a]);
                c.2.extend_from_slice(&r[e * d_a..(e + 1) * d_a]);
                if c.1.len() == t_exec * d_a {
                    let want = ac.residual_mean(&c.0, &c.1, 1).unwrap();
                    for (got, w) in c.2.iter().zip(&want) {
                        assert!((got - alpha * w).abs() <= 1e-5, "{got} vs α·{w}");
                    }
                    checked += 1;
                    *c = Default::default();
                }
            }
            let step = venv.step(&a).unwrap();
            let done: Vec<bool> = (0..n).map(|i| step.done(i)).collect();
            for (e, d) in done.iter().enumerate() {
                if *d {
                    // A cut chunk: its slot replans from the new episode's first observation.
                    chunk[e] = Default::default();
                    resets += 1;
                }
            }
            with.observe(&step.obs, &active, &done).unwrap();
            base.observe(&step.obs, &active, &done).unwrap();
            obs = step.obs;
        }
        assert!(
            checked > 3 * n && resets > 0,
            "{checked} chunks, {resets} resets"
        );
    }

    /// Attaching networks of another kind than the state's is an error, not a silent mix-up.
    #[test]
    fn attaching_other_networks_is_refused() {
        let env = BiasedReach::new(BiasedReachConfig::default()).unwrap();
        let (d_o, d_a) = (env.observation_space().dim(), env.action_space().dim());
        let space = env.action_space().clone();
        let ac = Affine::new(ResidualMode::PerStep, d_o, d_a);
        let mut expert = env.expert();
        let base_only = ComposedPolicy::new(None, Some(&mut expert), 1.0, 4, &space, 2)
            .unwrap()
            .into_state();
        assert!(base_only
            .clone()
            .attach(Some(&ac), Some(&mut expert))
            .is_err());
        assert!(base_only.clone().attach(None, None).is_err());
        assert!(base_only.attach(None, Some(&mut expert)).is_ok());
    }
}
