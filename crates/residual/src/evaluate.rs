//! Deterministic evaluation on held-out seeds, shared by every method.

use resdock_env::{EpisodeLabel, VecEnv};
use serde::{Deserialize, Serialize};

use crate::error::{invalid, Result};
use crate::eval_policy::EvalPolicy;

/// One evaluation episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeOutcome {
    /// The seed the episode was started with.
    pub seed: u64,
    /// `info.success` of its last step.
    pub success: bool,
    /// Its length in control steps.
    pub steps: u32,
    /// Its undiscounted return.
    pub episode_return: f64,
    /// The env's label of how it ended ([`EpisodeLabel`] of its last step's metrics; for the
    /// docking task the failure class of a failed episode). `None` when the env gives none, and
    /// in results written before labels existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label: Option<String>,
    /// The env's numbers measured over the episode ([`EpisodeLabel::episode_measures`] of its
    /// last step; for the docking task its contact and wrist loads), by name. Empty when the env
    /// gives none, and in results written before measures existed.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub measures: std::collections::BTreeMap<String, f64>,
}

impl EpisodeOutcome {
    /// The outcome of the episode of `seed`, with its label and measures read from its last
    /// step's `metrics` ([`EpisodeLabel`]).
    pub fn new<M: EpisodeLabel>(
        seed: u64,
        success: bool,
        steps: u32,
        episode_return: f64,
        metrics: &M,
    ) -> Self {
        Self {
            seed,
            success,
            steps,
            episode_return,
            label: metrics.episode_label().map(str::to_string),
            measures: metrics
                .episode_measures()
                .into_iter()
                .map(|(k, v)| (k.to_string(), v))
                .collect(),
        }
    }
}

/// The result of [`evaluate`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Episodes, in the order of the seeds.
    pub episodes: Vec<EpisodeOutcome>,
    /// Fraction of successful episodes.
    pub success_rate: f64,
    /// 95 % Wilson score interval of the success rate, `(low, high)`.
    pub success_ci95: (f64, f64),
    /// Mean length over successful episodes (NaN if none succeeded).
    pub mean_steps_success: f64,
    /// Mean length over all episodes.
    pub mean_steps_all: f64,
    /// Mean undiscounted return.
    pub mean_return: f64,
}

impl EvalReport {
    /// Aggregates episode outcomes.
    pub fn from_episodes(episodes: Vec<EpisodeOutcome>) -> Self {
        let n = episodes.len();
        let k = episodes.iter().filter(|e| e.success).count();
        let mean = |it: &mut dyn Iterator<Item = f64>, c: usize| {
            if c == 0 {
                f64::NAN
            } else {
                it.sum::<f64>() / c as f64
            }
        };
        Self {
            success_rate: if n == 0 { 0.0 } else { k as f64 / n as f64 },
            success_ci95: wilson_interval(k, n, 1.959_963_984_540_054),
            mean_steps_success: mean(
                &mut episodes
                    .iter()
                    .filter(|e| e.success)
                    .map(|e| e.steps as f64),
                k,
            ),
            mean_steps_all: mean(&mut episodes.iter().map(|e| e.steps as f64), n),
            mean_return: mean(&mut episodes.iter().map(|e| e.episode_return), n),
            episodes,
        }
    }
}

/// The header of a Fig. 4 curve file (`eval.csv`), one row per evaluation during training,
/// the same for every learner ([`curve_row`]).
pub const CURVE_CSV_HEADER: &str = "env_steps,iteration,success_rate,ci_low,ci_high,avg_steps,avg_steps_success,mean_return,episodes";

/// One row of a Fig. 4 curve file ([`CURVE_CSV_HEADER`]): the evaluation `r` after
/// `env_steps` env steps and `iteration` of the learner's iterations (PPO's updates, an
/// off-policy learner's vector-env steps), without the line end.
pub fn curve_row(env_steps: u64, iteration: u64, r: &EvalReport) -> String {
    format!(
        "{},{},{},{},{},{},{},{},{}",
        env_steps,
        iteration,
        r.success_rate,
        r.success_ci95.0,
        r.success_ci95.1,
        r.mean_steps_all,
        r.mean_steps_success,
        r.mean_return,
        r.episodes.len()
    )
}

/// The Wilson score interval for `k` successes in `n` trials at normal quantile `z`:
/// `(p̂ + z²/2n ± z·sqrt(p̂(1−p̂)/n + z²/4n²)) / (1 + z²/n)`; `(0, 1)` for `n = 0`.
pub fn wilson_interval(k: usize, n: usize, z: f64) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let (nf, p) = (n as f64, k as f64 / n as f64);
    let z2 = z * z;
    let centre = (p + z2 / (2.0 * nf)) / (1.0 + z2 / nf);
    let half = z * (p * (1.0 - p) / nf + z2 / (4.0 * nf * nf)).sqrt() / (1.0 + z2 / nf);
    // Exact arithmetic puts p̂ inside; clamp away rounding (e.g. a 1e-18 lower bound at k = 0).
    ((centre - half).clamp(0.0, p), (centre + half).clamp(p, 1.0))
}

/// Runs one episode per seed with `policy`, `seeds[k]` starting its episode through
/// `VecEnv::reset_env(slot, Some(seeds[k]))`, as many at once as the vector env has slots.
///
/// A slot whose episode ends is restarted with the next unused seed; a slot without a seed left
/// goes idle: it is no longer stepped ([`VecEnv::step_masked`]) and its policy state no longer
/// advances (the DP does not replan for it), so the tail of an evaluation, where a few slow
/// episodes finish, costs only those episodes. The vector env is first reset with `seeds[0]` so
/// idle slots hold valid states. The caller's env is left mid-episode: reset it before training on.
///
/// The outcomes do not depend on the number of slots for a deterministic env and policy, but a
/// stochastic sampler (the DP's DDIM noise) is drawn in slot order, so they do depend on it.
/// Each outcome's `label` is the [`EpisodeLabel`] of its episode's last step.
pub fn evaluate<V: VecEnv + ?Sized>(
    policy: &mut dyn EvalPolicy,
    venv: &mut V,
    seeds: &[u64],
) -> Result<EvalReport>
where
    V::Metrics: EpisodeLabel,
{
    evaluate_with_progress(policy, venv, seeds, &mut |_| {})
}

/// [`evaluate`], calling `on_episode(done)` each time an episode ends (`done` episodes of
/// `seeds.len()` so far), e.g. for a progress bar.
pub fn evaluate_with_progress<V: VecEnv + ?Sized>(
    policy: &mut dyn EvalPolicy,
    venv: &mut V,
    seeds: &[u64],
    on_episode: &mut dyn FnMut(usize),
) -> Result<EvalReport>
where
    V::Metrics: EpisodeLabel,
{
    evaluate_observed(policy, venv, seeds, &mut OnEpisode(on_episode))
}

/// The observer that calls `f(done)` at each episode's end (`done` episodes so far), e.g. for
/// a progress bar; pair it with another as `(other, OnEpisode(f))`.
pub struct OnEpisode<'f>(pub &'f mut dyn FnMut(usize));

impl<V: ?Sized, P: ?Sized> EvalObserver<V, P> for OnEpisode<'_> {
    fn ended(&mut self, _: &V, _: usize, _: usize, _: &EpisodeOutcome, done: usize) {
        (self.0)(done)
    }
}

/// Two observers as one: each is told everything, the first first.
impl<V: ?Sized, P: ?Sized, A: EvalObserver<V, P>, B: EvalObserver<V, P>> EvalObserver<V, P>
    for (A, B)
{
    fn acted(&mut self, policy: &P, actions: &[f32], running: &[Option<usize>]) {
        self.0.acted(policy, actions, running);
        self.1.acted(policy, actions, running);
    }

    fn ended(
        &mut self,
        venv: &V,
        slot: usize,
        index: usize,
        outcome: &EpisodeOutcome,
        done: usize,
    ) {
        self.0.ended(venv, slot, index, outcome, done);
        self.1.ended(venv, slot, index, outcome, done);
    }
}

/// What watches a batched evaluation ([`evaluate_observed`]) from inside its loop: which slot
/// plays which episode, what the policy did on every step and how each episode ended, at the
/// moment each happens. What the observer records is the evaluation's own run (the same
/// batch, the same noise draws), not a re-simulation of it.
pub trait EvalObserver<V: ?Sized, P: ?Sized> {
    /// After `policy.act` and before the step: `actions` (`[N, D_a]`) will be applied to the
    /// slots with `running[slot] = Some(k)`, each playing the episode of `seeds[k]`.
    fn acted(&mut self, _policy: &P, _actions: &[f32], _running: &[Option<usize>]) {}
    /// The episode of `seeds[index]` on `slot` ended with `outcome`; `done` episodes have ended
    /// so far. Called after the step and before the slot is reset to its next seed: `venv`'s
    /// env in `slot` is as the vector env's autoreset left it.
    fn ended(
        &mut self,
        _venv: &V,
        _slot: usize,
        _index: usize,
        _outcome: &EpisodeOutcome,
        _done: usize,
    ) {
    }
}

/// [`evaluate`] with an [`EvalObserver`] told of every step and every episode's end, on a
/// policy of any concrete type `P` (so the observer can ask it what it did). The outcomes are
/// [`evaluate`]'s: the observer only reads.
pub fn evaluate_observed<V: VecEnv + ?Sized, P: EvalPolicy + ?Sized>(
    policy: &mut P,
    venv: &mut V,
    seeds: &[u64],
    observer: &mut dyn EvalObserver<V, P>,
) -> Result<EvalReport>
where
    V::Metrics: EpisodeLabel,
{
    if seeds.is_empty() {
        return Err(invalid("eval_seeds", "need at least one evaluation seed"));
    }
    let n = venv.num_envs();
    let (d_o, d_a) = (venv.observation_space().dim(), venv.action_space().dim());
    let mut obs = venv.reset(seeds[0] ^ 0x5EED_E7A1)?;
    // slot → index into `seeds` of the episode it runs.
    let mut running: Vec<Option<usize>> = vec![None; n];
    let mut next = 0;
    for (slot, r) in running.iter_mut().enumerate() {
        if next < seeds.len() {
            let o = venv.reset_env(slot, Some(seeds[next]))?;
            obs[slot * d_o..(slot + 1) * d_o].copy_from_slice(&o);
            *r = Some(next);
            next += 1;
        }
    }
    policy.reset(&obs)?;
    let mut outcomes: Vec<Option<EpisodeOutcome>> = vec![None; seeds.len()];
    let mut left = seeds.len();
    let mut actions = vec![0.0f32; n * d_a];
    let mut active: Vec<bool> = running.iter().map(Option::is_some).collect();
    while left > 0 {
        policy.act(&obs, &active, &mut actions)?;
        observer.acted(policy, &actions, &running);
        let step = venv.step_masked(&actions, &active)?;
        obs = step.obs;
        let resets: Vec<bool> = (0..n)
            .map(|i| step.terminated[i] || step.truncated[i])
            .collect();
        policy.observe(&obs, &active, &resets)?;
        for slot in 0..n {
            let (Some(k), Some(ep)) = (running[slot], &step.episodes[slot]) else {
                continue;
            };
            let outcome = EpisodeOutcome::new(
                seeds[k],
                ep.final_info.success,
                ep.length,
                ep.episode_return,
                &ep.final_info.metrics,
            );
            left -= 1;
            observer.ended(venv, slot, k, &outcome, seeds.len() - left);
            outcomes[k] = Some(outcome);
            running[slot] = None;
            if next < seeds.len() {
                let o = venv.reset_env(slot, Some(seeds[next]))?;
                obs[slot * d_o..(slot + 1) * d_o].copy_from_slice(&o);
                policy.reset_env(slot, &o)?;
                running[slot] = Some(next);
                next += 1;
            }
            active[slot] = running[slot].is_some();
        }
    }
    Ok(EvalReport::from_episodes(
        outcomes.into_iter().flatten().collect(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ComposedPolicy;
    use resdock_env::toy::{BiasedReach, BiasedReachConfig};
    use resdock_env::{BoxSpace, Env, Info, Step, SyncVecEnv};
    use std::sync::atomic::{AtomicU64, Ordering};
    use std::sync::Arc;

    /// An env that counts its `step` calls.
    struct Counted {
        inner: BiasedReach,
        steps: Arc<AtomicU64>,
    }

    impl Env for Counted {
        type Metrics = <BiasedReach as Env>::Metrics;
        fn observation_space(&self) -> &BoxSpace {
            self.inner.observation_space()
        }
        fn action_space(&self) -> &BoxSpace {
            self.inner.action_space()
        }
        fn reset(
            &mut self,
            seed: Option<u64>,
        ) -> resdock_env::Result<(Vec<f32>, Info<Self::Metrics>)> {
            self.inner.reset(seed)
        }
        fn step(&mut self, a: &[f32]) -> resdock_env::Result<Step<Self::Metrics>> {
            self.steps.fetch_add(1, Ordering::Relaxed);
            self.inner.step(a)
        }
    }

    /// Law: with a deterministic policy (the BiasedReach chunk expert through the receding
    /// horizon) the outcome of every seed is independent of how many slots run the evaluation,
    /// and the env is stepped exactly `Σ episode lengths` times — idle slots in the tail (and
    /// slots beyond the number of seeds) are never stepped.
    #[test]
    fn idle_slots_cost_nothing_and_change_nothing() {
        let seeds: Vec<u64> = (500..513).collect();
        let mut reports = Vec::new();
        for slots in [1usize, 4, 20] {
            let steps = Arc::new(AtomicU64::new(0));
            let envs: Vec<Counted> = (0..slots)
                // Half the bias: some episodes succeed early, others run to the time limit.
                .map(|_| Counted {
                    inner: BiasedReach::new(BiasedReachConfig {
                        bias: 0.5 * BiasedReachConfig::default().bias,
                        ..BiasedReachConfig::default()
                    })
                    .unwrap(),
                    steps: steps.clone(),
                })
                .collect();
            let mut expert = envs[0].inner.expert();
            let mut venv = SyncVecEnv::new(envs).unwrap();
            let space = venv.action_space().clone();
            let mut policy =
                ComposedPolicy::new(None, Some(&mut expert), 1.0, 4, &space, slots).unwrap();
            let r = evaluate(&mut policy, &mut venv, &seeds).unwrap();
            let total: u64 = r.episodes.iter().map(|e| e.steps as u64).sum();
            assert_eq!(
                steps.load(Ordering::Relaxed),
                total,
                "{slots} slots: steps taken vs episode lengths"
            );
            assert_eq!(r.episodes.iter().map(|e| e.seed).collect::<Vec<_>>(), seeds);
            reports.push(r.episodes);
        }
        assert_eq!(reports[0], reports[1]);
        assert_eq!(reports[0], reports[2]);
        let lens: std::collections::HashSet<u32> = reports[0].iter().map(|e| e.steps).collect();
        assert!(
            lens.len() > 1,
            "episodes of different lengths make a tail: {lens:?}"
        );
    }

    /// Metrics that label an episode `timed_out` when it ends unsuccessfully.
    /// Law: the observer sees the evaluation as it runs: per episode, one `acted` per step
    /// taken, the actions the env was given, and one `ended` with the outcome the report
    /// records, while the slot's env still holds that episode's last step; observing changes
    /// no outcome.
    #[test]
    fn the_observer_sees_every_step_and_every_end() {
        struct Watch {
            per_episode: Vec<Vec<Vec<f32>>>,
            ends: Vec<(usize, EpisodeOutcome)>,
            done: Vec<usize>,
        }
        impl<P: ?Sized> EvalObserver<SyncVecEnv<Counted>, P> for Watch {
            fn acted(&mut self, _: &P, actions: &[f32], running: &[Option<usize>]) {
                for (slot, k) in running.iter().enumerate() {
                    if let Some(k) = k {
                        self.per_episode[*k].push(actions[2 * slot..2 * slot + 2].to_vec());
                    }
                }
            }
            fn ended(
                &mut self,
                _: &SyncVecEnv<Counted>,
                _: usize,
                index: usize,
                outcome: &EpisodeOutcome,
                done: usize,
            ) {
                self.ends.push((index, outcome.clone()));
                self.done.push(done);
            }
        }
        let seeds: Vec<u64> = (700..711).collect();
        let cfg = BiasedReachConfig {
            bias: 0.5 * BiasedReachConfig::default().bias,
            ..BiasedReachConfig::default()
        };
        let run = |observe: bool| {
            let steps = Arc::new(AtomicU64::new(0));
            let envs: Vec<Counted> = (0..4)
                .map(|_| Counted {
                    inner: BiasedReach::new(cfg.clone()).unwrap(),
                    steps: steps.clone(),
                })
                .collect();
            assert_eq!(envs[0].action_space().dim(), 2);
            let mut expert = envs[0].inner.expert();
            let mut venv = SyncVecEnv::new(envs).unwrap();
            let space = venv.action_space().clone();
            let mut policy =
                ComposedPolicy::new(None, Some(&mut expert), 1.0, 4, &space, 4).unwrap();
            let mut w = Watch {
                per_episode: vec![Vec::new(); seeds.len()],
                ends: Vec::new(),
                done: Vec::new(),
            };
            let r = if observe {
                evaluate_observed(&mut policy, &mut venv, &seeds, &mut w).unwrap()
            } else {
                evaluate(&mut policy, &mut venv, &seeds).unwrap()
            };
            (r, w)
        };
        let (plain, _) = run(false);
        let (r, w) = run(true);
        assert_eq!(r, plain);
        assert_eq!(w.done, (1..=seeds.len()).collect::<Vec<_>>());
        let mut seen: Vec<usize> = w.ends.iter().map(|e| e.0).collect();
        seen.sort_unstable();
        assert_eq!(seen, (0..seeds.len()).collect::<Vec<_>>());
        for (k, outcome) in &w.ends {
            assert_eq!(outcome, &r.episodes[*k]);
            assert_eq!(
                w.per_episode[*k].len(),
                outcome.steps as usize,
                "episode {k}"
            );
        }
        // The expert replayed from the observed actions on a fresh env reaches the same end.
        let (k, outcome) = &w.ends[0];
        let mut env = BiasedReach::new(cfg.clone()).unwrap();
        env.reset(Some(seeds[*k])).unwrap();
        let mut ret = 0.0;
        for (t, a) in w.per_episode[*k].iter().enumerate() {
            let st = env.step(a).unwrap();
            ret += st.reward as f64;
            assert_eq!(
                st.terminated || st.truncated,
                t + 1 == outcome.steps as usize
            );
        }
        assert_eq!(ret, outcome.episode_return);
    }

    /// Whether the episode timed out, and the step count of the metrics' step.
    #[derive(Debug, Clone, Copy, Default)]
    struct TimedOut(bool, u32);

    impl resdock_env::EpisodeLabel for TimedOut {
        fn episode_label(&self) -> Option<&'static str> {
            self.0.then_some("timed_out")
        }
        fn episode_measures(&self) -> Vec<(&'static str, f64)> {
            vec![("episode_step", self.1 as f64)]
        }
    }

    /// BiasedReach with [`TimedOut`] metrics.
    struct Labelled(BiasedReach);

    impl Env for Labelled {
        type Metrics = TimedOut;
        fn observation_space(&self) -> &BoxSpace {
            self.0.observation_space()
        }
        fn action_space(&self) -> &BoxSpace {
            self.0.action_space()
        }
        fn reset(&mut self, seed: Option<u64>) -> resdock_env::Result<(Vec<f32>, Info<TimedOut>)> {
            let (o, i) = self.0.reset(seed)?;
            Ok((
                o,
                Info {
                    success: i.success,
                    episode_step: i.episode_step,
                    metrics: TimedOut(false, 0),
                },
            ))
        }
        fn step(&mut self, a: &[f32]) -> resdock_env::Result<Step<TimedOut>> {
            let s = self.0.step(a)?;
            let ended = s.truncated && !s.info.success;
            Ok(Step {
                obs: s.obs,
                reward: s.reward,
                terminated: s.terminated,
                truncated: s.truncated,
                info: Info {
                    success: s.info.success,
                    episode_step: s.info.episode_step,
                    metrics: TimedOut(ended, s.info.episode_step),
                },
            })
        }
    }

    /// Law: an outcome's label and measures are the `EpisodeLabel` of its episode's last step
    /// (here: every failure `timed_out`, every success none; the measured step count is the
    /// episode's length), and an outcome written before labels and measures existed (no such
    /// keys) still parses, while one without them writes no key.
    #[test]
    fn outcomes_carry_the_last_steps_label_and_old_json_parses() {
        let cfg = BiasedReachConfig {
            bias: 0.5 * BiasedReachConfig::default().bias,
            ..BiasedReachConfig::default()
        };
        let envs: Vec<Labelled> = (0..3)
            .map(|_| Labelled(BiasedReach::new(cfg.clone()).unwrap()))
            .collect();
        let mut expert = envs[0].0.expert();
        let mut venv = SyncVecEnv::new(envs).unwrap();
        let space = venv.action_space().clone();
        let mut policy = ComposedPolicy::new(None, Some(&mut expert), 1.0, 4, &space, 3).unwrap();
        let r = evaluate(&mut policy, &mut venv, &(700..712).collect::<Vec<u64>>()).unwrap();
        assert!(
            r.episodes.iter().any(|e| e.success) && r.episodes.iter().any(|e| !e.success),
            "{:?}",
            r.episodes
        );
        for e in &r.episodes {
            assert_eq!(
                e.label.as_deref(),
                (!e.success).then_some("timed_out"),
                "{e:?}"
            );
            assert_eq!(
                e.measures.get("episode_step"),
                Some(&(e.steps as f64)),
                "{e:?}"
            );
        }
        let old: EpisodeOutcome =
            serde_json::from_str(r#"{"seed":3,"success":true,"steps":12,"episode_return":1.0}"#)
                .unwrap();
        assert_eq!(
            old,
            EpisodeOutcome {
                seed: 3,
                success: true,
                steps: 12,
                episode_return: 1.0,
                label: None,
                measures: Default::default(),
            }
        );
        let json = serde_json::to_string(&old).unwrap();
        assert!(
            !json.contains("label") && !json.contains("measures"),
            "{json}"
        );
        let failed = EpisodeOutcome {
            label: Some("on_rim".into()),
            measures: [("peak_contact_force_n".to_string(), 8650.5)].into(),
            ..old
        };
        assert_eq!(
            serde_json::from_str::<EpisodeOutcome>(&serde_json::to_string(&failed).unwrap())
                .unwrap(),
            failed
        );
    }

    /// Law: the Wilson interval contains p̂, lies in [0, 1], shrinks like 1/√n, and matches a
    /// textbook value (k = 8, n = 10 → [0.490, 0.943]).
    #[test]
    fn wilson_interval_properties() {
        let (lo, hi) = wilson_interval(8, 10, 1.959_963_984_540_054);
        assert!(
            (lo - 0.4902).abs() < 1e-3 && (hi - 0.9433).abs() < 1e-3,
            "{lo} {hi}"
        );
        let w = |n: usize| {
            let (l, h) = wilson_interval(n / 2, n, 1.96);
            h - l
        };
        assert!((w(400) / w(100) - 0.5).abs() < 0.01);
        let (l0, h0) = wilson_interval(0, 20, 1.96);
        assert_eq!(l0, 0.0);
        let (l1, h1) = wilson_interval(20, 20, 1.96);
        assert_eq!(h1, 1.0);
        assert!(l1 > 0.8 && l1 < 1.0);
        assert!(h0 > 0.0 && h0 < 0.2);
    }
}
