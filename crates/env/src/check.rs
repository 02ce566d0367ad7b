//! `check_env`: tests any [`Env`] against the contract of the trait.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::{Env, EnvError, Result};

/// Parameters of [`check_env_with`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CheckConfig {
    /// Seed for the env's resets and for the sampled actions. Default 0.
    pub seed: u64,
    /// Number of `step` calls per rollout (episodes are reset as they end). Default 300.
    pub steps: usize,
}

impl Default for CheckConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            steps: 300,
        }
    }
}

/// What [`check_env`] exercised (all checks passed).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CheckReport {
    /// `step` calls in one rollout.
    pub steps: usize,
    /// Episodes that ended within the rollout.
    pub episodes: usize,
    /// Of those, ended by termination.
    pub terminated: usize,
    /// Of those, ended by truncation.
    pub truncated: usize,
}

/// [`check_env_with`] with [`CheckConfig::default`].
pub fn check_env<E: Env + ?Sized>(env: &mut E) -> Result<CheckReport> {
    check_env_with(env, &CheckConfig::default())
}

/// One recorded event of a rollout (a reset or a step), compared bit-exactly between rollouts.
#[derive(Debug, PartialEq)]
struct Event {
    obs: Vec<u32>,
    reward: u32,
    terminated: bool,
    truncated: bool,
    info: String,
}

fn fail(check: &'static str, detail: String) -> EnvError {
    EnvError::CheckFailed { check, detail }
}

/// Checks that `env` keeps the [`Env`] contract, failing with [`EnvError::CheckFailed`] naming
/// the first broken rule (an error of the env itself is passed on unchanged):
///
/// 1. both spaces have at least one dimension;
/// 2. every observation (after reset and after each step) is finite (`"observation finite"`)
///    and inside the observation space (`"observation in space"`); every reward is finite;
/// 3. `info.episode_step` is 0 after a reset and counts steps (`"episode_step counter"`);
///    `terminated` and `truncated` episodes end: a further `step` without reset is an error
///    (`"step after done"`);
/// 4. actions sampled from the action space are accepted; a wrong-length or NaN action is
///    rejected (`"rejects bad actions"`);
/// 5. determinism: two rollouts with `reset(Some(seed))`, the same sampled actions and
///    `reset(None)` on episode ends are bit-identical (`"reset determinism"` for the first
///    observation, `"step determinism"` after).
pub fn check_env_with<E: Env + ?Sized>(env: &mut E, cfg: &CheckConfig) -> Result<CheckReport> {
    let (od, ad) = (env.observation_space().dim(), env.action_space().dim());
    if od == 0 || ad == 0 {
        return Err(fail(
            "spaces",
            format!("observation dim {od}, action dim {ad}: both must be ≥ 1"),
        ));
    }
    let (first, report) = rollout(env, cfg)?;
    let (second, _) = rollout(env, cfg)?;
    if let Some(k) = first.iter().zip(&second).position(|(a, b)| a != b) {
        let check = if k == 0 {
            "reset determinism"
        } else {
            "step determinism"
        };
        return Err(fail(
            check,
            format!("event {k} differs: {:?} vs {:?}", first[k], second[k]),
        ));
    }

    env.reset(Some(cfg.seed))?;
    let bad_len = vec![0.0f32; ad + 1];
    if env.step(&bad_len).is_ok() {
        return Err(fail(
            "rejects bad actions",
            format!("accepted an action of length {} (dim {ad})", ad + 1),
        ));
    }
    let mut nan = env
        .action_space()
        .sample(&mut ChaCha8Rng::seed_from_u64(cfg.seed));
    nan[0] = f32::NAN;
    if env.step(&nan).is_ok() {
        return Err(fail(
            "rejects bad actions",
            "accepted an action containing NaN".into(),
        ));
    }
    Ok(report)
}

fn check_obs<E: Env + ?Sized>(env: &E, obs: &[f32], when: &str) -> Result<()> {
    let space = env.observation_space();
    if obs.len() != space.dim() {
        return Err(fail(
            "observation in space",
            format!("{when}: length {} ≠ dim {}", obs.len(), space.dim()),
        ));
    }
    if let Some(i) = obs.iter().position(|v| !v.is_finite()) {
        return Err(fail(
            "observation finite",
            format!("{when}: obs[{i}] = {}", obs[i]),
        ));
    }
    if !space.contains(obs) {
        let i = (0..obs.len())
            .find(|&i| obs[i] < space.low()[i] || obs[i] > space.high()[i])
            .unwrap_or(0);
        return Err(fail(
            "observation in space",
            format!(
                "{when}: obs[{i}] = {} ∉ [{}, {}]",
                obs[i],
                space.low()[i],
                space.high()[i]
            ),
        ));
    }
    Ok(())
}

fn rollout<E: Env + ?Sized>(env: &mut E, cfg: &CheckConfig) -> Result<(Vec<Event>, CheckReport)> {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xA5A5_5A5A_0F0F_F0F0);
    let mut events = Vec::with_capacity(cfg.steps + 1);
    let mut report = CheckReport {
        steps: cfg.steps,
        ..CheckReport::default()
    };
    let reset = |env: &mut E, seed: Option<u64>, events: &mut Vec<Event>| -> Result<()> {
        let (obs, info) = env.reset(seed)?;
        check_obs(env, &obs, "after reset")?;
        if info.episode_step != 0 {
            return Err(fail(
                "episode_step counter",
                format!("{} after reset, expected 0", info.episode_step),
            ));
        }
        events.push(Event {
            obs: obs.iter().map(|v| v.to_bits()).collect(),
            reward: 0,
            terminated: false,
            truncated: false,
            info: format!("{info:?}"),
        });
        Ok(())
    };
    reset(env, Some(cfg.seed), &mut events)?;
    let mut t = 0u32;
    for k in 0..cfg.steps {
        let action = env.action_space().sample(&mut rng);
        let step = env.step(&action)?;
        t += 1;
        check_obs(env, &step.obs, &format!("after step {k}"))?;
        if !step.reward.is_finite() {
            return Err(fail(
                "observation finite",
                format!("reward {} at step {k}", step.reward),
            ));
        }
        if step.info.episode_step != t {
            return Err(fail(
                "episode_step counter",
                format!("{} at step {t} of the episode", step.info.episode_step),
            ));
        }
        events.push(Event {
            obs: step.obs.iter().map(|v| v.to_bits()).collect(),
            reward: step.reward.to_bits(),
            terminated: step.terminated,
            truncated: step.truncated,
            info: format!("{:?}", step.info),
        });
        if step.done() {
            report.episodes += 1;
            report.terminated += step.terminated as usize;
            report.truncated += step.truncated as usize;
            if env.step(&action).is_ok() {
                return Err(fail(
                    "step after done",
                    format!("step accepted after the episode ended at step {k}"),
                ));
            }
            reset(env, None, &mut events)?;
            t = 0;
        }
    }
    Ok((events, report))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::toy::{
        BiasedReach, BiasedReachConfig, PointReach, PointReachConfig, PointReachMetrics,
    };
    use crate::{BoxSpace, Info, Step};

    /// How a [`Broken`] env breaks the contract.
    #[derive(Clone, Copy, PartialEq)]
    enum Flaw {
        None,
        NanObs,
        OutOfSpace,
        NondeterministicReset,
        NondeterministicStep,
        StepAfterDone,
        AcceptsWrongLength,
        BadStepCounter,
    }

    /// A PointReach wrapper that breaks one rule.
    struct Broken {
        inner: PointReach,
        flaw: Flaw,
        /// Counts resets across seeds: state that a seeded reset fails to restore.
        resets: u32,
        steps: u32,
    }

    impl Broken {
        fn new(flaw: Flaw) -> Self {
            let cfg = PointReachConfig {
                max_steps: 20,
                ..PointReachConfig::default()
            };
            Self {
                inner: PointReach::new(cfg).unwrap(),
                flaw,
                resets: 0,
                steps: 0,
            }
        }
    }

    impl Env for Broken {
        type Metrics = PointReachMetrics;
        fn observation_space(&self) -> &BoxSpace {
            self.inner.observation_space()
        }
        fn action_space(&self) -> &BoxSpace {
            self.inner.action_space()
        }
        fn reset(&mut self, seed: Option<u64>) -> Result<(Vec<f32>, Info<PointReachMetrics>)> {
            self.resets += 1;
            let seed = match (self.flaw, seed) {
                (Flaw::NondeterministicReset, Some(s)) => Some(s + self.resets as u64),
                _ => seed,
            };
            self.inner.reset(seed)
        }
        fn step(&mut self, a: &[f32]) -> Result<Step<PointReachMetrics>> {
            self.steps += 1;
            if self.flaw == Flaw::AcceptsWrongLength && a.len() != 2 {
                return self.inner.step(&[0.0, 0.0]);
            }
            let mut s = match self.inner.step(a) {
                Err(EnvError::NeedsReset { .. }) if self.flaw == Flaw::StepAfterDone => {
                    return Ok(Step {
                        obs: vec![0.0; 4],
                        reward: 0.0,
                        terminated: false,
                        truncated: false,
                        info: Info::default(),
                    })
                }
                r => r?,
            };
            match self.flaw {
                Flaw::NanObs if self.steps == 7 => s.obs[1] = f32::NAN,
                Flaw::OutOfSpace if self.steps == 3 => s.obs[0] = 1.5,
                Flaw::NondeterministicStep if self.steps == 250 => s.reward = 0.5,
                Flaw::BadStepCounter => s.info.episode_step += 1,
                _ => {}
            }
            Ok(s)
        }
    }

    fn failed_check(flaw: Flaw) -> Option<&'static str> {
        match check_env(&mut Broken::new(flaw)) {
            Ok(_) => None,
            Err(EnvError::CheckFailed { check, .. }) => Some(check),
            Err(e) => panic!("unexpected error {e}"),
        }
    }

    /// Law: check_env accepts a correct env and names the rule each deliberately broken env breaks.
    #[test]
    fn catches_each_broken_env() {
        assert_eq!(failed_check(Flaw::None), None);
        assert_eq!(failed_check(Flaw::NanObs), Some("observation finite"));
        assert_eq!(failed_check(Flaw::OutOfSpace), Some("observation in space"));
        assert_eq!(
            failed_check(Flaw::NondeterministicReset),
            Some("reset determinism")
        );
        assert_eq!(
            failed_check(Flaw::NondeterministicStep),
            Some("step determinism")
        );
        assert_eq!(failed_check(Flaw::StepAfterDone), Some("step after done"));
        assert_eq!(
            failed_check(Flaw::AcceptsWrongLength),
            Some("rejects bad actions")
        );
        assert_eq!(
            failed_check(Flaw::BadStepCounter),
            Some("episode_step counter")
        );
    }

    /// The toy envs pass, and the check sees truncations (random actions rarely succeed).
    #[test]
    fn toy_envs_pass() {
        let r = check_env(&mut PointReach::new(PointReachConfig::default()).unwrap()).unwrap();
        assert_eq!(r.steps, 300);
        assert!(r.truncated >= 2, "{r:?}");
        for dim in [1, 3] {
            check_env(
                &mut PointReach::new(PointReachConfig {
                    dim,
                    ..PointReachConfig::default()
                })
                .unwrap(),
            )
            .unwrap();
        }
        check_env(&mut BiasedReach::new(BiasedReachConfig::default()).unwrap()).unwrap();
    }
}
