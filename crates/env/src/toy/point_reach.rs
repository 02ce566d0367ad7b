//! `PointReach`: a point mass driven by velocity commands to a goal it must hold.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::{BoxSpace, Env, EnvError, Info, Result, Step};

/// Parameters of [`PointReach`]. Lengths in metres (the arena is `[-1, 1]^d`), times in steps.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct PointReachConfig {
    /// Number of spatial dimensions `d` (1 to 3). Default 2.
    pub dim: usize,
    /// Displacement per step for a unit command, m (the speed limit). Default 0.1.
    pub step_size: f64,
    /// Success radius around the goal, m. Default 0.05.
    pub goal_radius: f64,
    /// `K`: consecutive steps inside the goal radius needed for success. Default 5.
    pub hold_steps: u32,
    /// Time limit in steps (then `truncated`). Default 100.
    pub max_steps: u32,
    /// Start and goal are drawn uniformly from `[-spawn_range, spawn_range]^d`, m. Default 0.8.
    pub spawn_range: f64,
    /// Minimum start–goal distance, m (rejection sampling; at most `spawn_range / 2`). Default 0.2.
    pub min_start_distance: f64,
}

impl Default for PointReachConfig {
    fn default() -> Self {
        Self {
            dim: 2,
            step_size: 0.1,
            goal_radius: 0.05,
            hold_steps: 5,
            max_steps: 100,
            spawn_range: 0.8,
            min_start_distance: 0.2,
        }
    }
}

impl PointReachConfig {
    /// Checks every field's range.
    ///
    /// Errors: [`EnvError::InvalidConfig`] naming the field.
    pub fn validate(&self) -> Result<()> {
        let bad = |key: &'static str, reason: String| Err(EnvError::InvalidConfig { key, reason });
        if !(1..=3).contains(&self.dim) {
            return bad("dim", format!("must be 1, 2 or 3, got {}", self.dim));
        }
        if !(self.step_size.is_finite() && self.step_size > 0.0 && self.step_size <= 1.0) {
            return bad(
                "step_size",
                format!("must be in (0, 1] m, got {}", self.step_size),
            );
        }
        if !(self.goal_radius.is_finite() && self.goal_radius > 0.0) {
            return bad(
                "goal_radius",
                format!("must be > 0 m, got {}", self.goal_radius),
            );
        }
        if self.hold_steps == 0 {
            return bad("hold_steps", "must be ≥ 1, got 0".into());
        }
        if self.max_steps == 0 {
            return bad("max_steps", "must be ≥ 1, got 0".into());
        }
        if !(self.spawn_range.is_finite() && self.spawn_range > 0.0 && self.spawn_range <= 1.0) {
            return bad(
                "spawn_range",
                format!("must be in (0, 1] m, got {}", self.spawn_range),
            );
        }
        if !(self.min_start_distance.is_finite()
            && self.min_start_distance >= 0.0
            && self.min_start_distance <= 0.5 * self.spawn_range)
        {
            return bad(
                "min_start_distance",
                format!(
                    "must be in [0, spawn_range / 2 = {}] m, got {}",
                    0.5 * self.spawn_range,
                    self.min_start_distance
                ),
            );
        }
        Ok(())
    }
}

/// Task metrics of [`PointReach`] (and [`BiasedReach`](crate::toy::BiasedReach)).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PointReachMetrics {
    /// Euclidean distance from the point to the goal after the step, m.
    pub distance: f64,
    /// Consecutive steps spent inside the goal radius so far (the hold counter).
    pub hold_steps: f64,
    /// Number of action components outside `[-1, 1]` that the actuator saturated this step.
    pub saturated: f64,
}

impl crate::EpisodeLabel for PointReachMetrics {
    /// The toy envs label no episode.
    fn episode_label(&self) -> Option<&'static str> {
        None
    }
}

/// A point mass in the arena `[-1, 1]^d` driven by velocity commands.
///
/// - Observation (`2d`, in `[-1, 1]`): `[position (d), goal (d)]`, m.
/// - Action (`d`, in `[-1, 1]`): velocity command; `x ← clamp(x + step_size · sat(a), -1, 1)`
///   where `sat` saturates each component to `[-1, 1]` (an actuator limit, counted in
///   [`PointReachMetrics::saturated`]; non-finite actions are an error).
/// - Reward: sparse hold reward. After each step the hold counter is incremented if
///   `‖x − g‖ ≤ goal_radius` and zeroed otherwise; when it reaches `hold_steps`, the reward is 1,
///   `info.success` is set and the episode **terminates**. Otherwise the reward is 0.
/// - Time limit: after `max_steps` steps without success the episode is **truncated**
///   (success on the last step terminates instead; the two flags are never both set).
/// - Reset: start and goal uniform in `[-spawn_range, spawn_range]^d`, at least
///   `min_start_distance` apart, from the env's ChaCha8 stream (`reset(Some(s))` re-seeds it;
///   before any seeded reset the stream is seeded with 0).
#[derive(Debug, Clone)]
pub struct PointReach {
    cfg: PointReachConfig,
    observation_space: BoxSpace,
    action_space: BoxSpace,
    rng: ChaCha8Rng,
    pos: [f64; 3],
    goal: [f64; 3],
    t: u32,
    hold: u32,
    /// An episode is running (reset called, not yet ended).
    live: bool,
}

impl PointReach {
    /// A new env with the given parameters; call [`Env::reset`] before stepping.
    ///
    /// Errors: an out-of-range config field ([`EnvError::InvalidConfig`]).
    pub fn new(cfg: PointReachConfig) -> Result<Self> {
        cfg.validate()?;
        let d = cfg.dim;
        Ok(Self {
            observation_space: BoxSpace::uniform(2 * d, -1.0, 1.0)?,
            action_space: BoxSpace::uniform(d, -1.0, 1.0)?,
            cfg,
            rng: ChaCha8Rng::seed_from_u64(0),
            pos: [0.0; 3],
            goal: [0.0; 3],
            t: 0,
            hold: 0,
            live: false,
        })
    }

    /// The parameters.
    pub fn config(&self) -> &PointReachConfig {
        &self.cfg
    }

    /// The current position, m (`d` components).
    pub fn position(&self) -> &[f64] {
        &self.pos[..self.cfg.dim]
    }

    /// The current goal, m (`d` components).
    pub fn goal(&self) -> &[f64] {
        &self.goal[..self.cfg.dim]
    }

    fn distance(&self) -> f64 {
        let d = self.cfg.dim;
        self.pos[..d]
            .iter()
            .zip(&self.goal[..d])
            .map(|(p, g)| (p - g) * (p - g))
            .sum::<f64>()
            .sqrt()
    }

    fn obs(&self) -> Vec<f32> {
        let d = self.cfg.dim;
        let mut o = Vec::with_capacity(2 * d);
        o.extend(self.pos[..d].iter().map(|&v| v as f32));
        o.extend(self.goal[..d].iter().map(|&v| v as f32));
        o
    }

    fn metrics(&self, saturated: usize) -> PointReachMetrics {
        PointReachMetrics {
            distance: self.distance(),
            hold_steps: self.hold as f64,
            saturated: saturated as f64,
        }
    }
}

impl Env for PointReach {
    type Metrics = PointReachMetrics;

    fn observation_space(&self) -> &BoxSpace {
        &self.observation_space
    }

    fn action_space(&self) -> &BoxSpace {
        &self.action_space
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<(Vec<f32>, Info<PointReachMetrics>)> {
        if let Some(s) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(s);
        }
        let (d, r) = (self.cfg.dim, self.cfg.spawn_range);
        for g in &mut self.goal[..d] {
            *g = self.rng.random_range(-r..=r);
        }
        // Rejection sampling; min_start_distance ≤ spawn_range / 2 keeps the acceptance rate ≥ 50 %
        // for any goal (the excluded ball covers at most half the spawn box in 1-D, less above).
        loop {
            for p in &mut self.pos[..d] {
                *p = self.rng.random_range(-r..=r);
            }
            if self.distance() >= self.cfg.min_start_distance {
                break;
            }
        }
        self.t = 0;
        self.hold = 0;
        self.live = true;
        Ok((
            self.obs(),
            Info {
                success: false,
                episode_step: 0,
                metrics: self.metrics(0),
            },
        ))
    }

    fn step(&mut self, action: &[f32]) -> Result<Step<PointReachMetrics>> {
        if !self.live {
            return Err(EnvError::NeedsReset {
                reason: "PointReach episode ended or never started",
            });
        }
        self.action_space.check("PointReach action", action)?;
        let s = self.cfg.step_size;
        let mut saturated = 0;
        for (p, &a) in self.pos.iter_mut().zip(action) {
            let a = a as f64;
            if a.abs() > 1.0 {
                saturated += 1;
            }
            *p = (*p + s * a.clamp(-1.0, 1.0)).clamp(-1.0, 1.0);
        }
        self.t += 1;
        if self.distance() <= self.cfg.goal_radius {
            self.hold += 1;
        } else {
            self.hold = 0;
        }
        let success = self.hold >= self.cfg.hold_steps;
        let truncated = !success && self.t >= self.cfg.max_steps;
        self.live = !(success || truncated);
        Ok(Step {
            obs: self.obs(),
            reward: if success { 1.0 } else { 0.0 },
            terminated: success,
            truncated,
            info: Info {
                success,
                episode_step: self.t,
                metrics: self.metrics(saturated),
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn env(cfg: PointReachConfig) -> PointReach {
        PointReach::new(cfg).unwrap()
    }

    /// Homing command towards the goal, from the observation.
    fn home(obs: &[f32], d: usize, gain: f32) -> Vec<f32> {
        (0..d).map(|i| gain * (obs[d + i] - obs[i])).collect()
    }

    /// Law (hold reward): the reward is 1 and the episode terminates exactly on the K-th
    /// consecutive step inside the goal radius, never earlier; leaving the region resets the count.
    #[test]
    fn hold_requirement_is_exact() {
        let cfg = PointReachConfig {
            hold_steps: 4,
            ..PointReachConfig::default()
        };
        for seed in 0..20 {
            let mut e = env(cfg.clone());
            let (mut obs, _) = e.reset(Some(seed)).unwrap();
            let mut inside_run = 0;
            let mut left_once = false;
            for t in 1..=cfg.max_steps {
                // Enter, and on the first visit step out again after 2 steps to test the reset.
                let a = if inside_run == 2 && !left_once {
                    left_once = true;
                    vec![1.0; 2]
                } else {
                    home(&obs, 2, 10.0)
                };
                let s = e.step(&a).unwrap();
                inside_run = if s.info.metrics.distance <= cfg.goal_radius {
                    inside_run + 1
                } else {
                    0
                };
                assert_eq!(s.info.metrics.hold_steps, inside_run as f64);
                assert_eq!(s.info.episode_step, t);
                let expect = inside_run >= 4;
                assert_eq!(
                    (s.reward, s.terminated, s.info.success),
                    (expect as u8 as f32, expect, expect)
                );
                assert!(!s.truncated);
                obs = s.obs;
                if expect {
                    break;
                }
            }
            assert_eq!(inside_run, 4, "seed {seed}: the homing controller succeeds");
            assert!(left_once);
            assert!(matches!(
                e.step(&[0.0, 0.0]),
                Err(EnvError::NeedsReset { .. })
            ));
        }
    }

    /// Law (time limit): without success the episode is truncated exactly at `max_steps`, not terminated.
    #[test]
    fn truncates_at_the_time_limit() {
        let mut e = env(PointReachConfig {
            max_steps: 7,
            ..PointReachConfig::default()
        });
        assert!(
            matches!(e.step(&[0.0, 0.0]), Err(EnvError::NeedsReset { .. })),
            "step before reset"
        );
        e.reset(Some(3)).unwrap();
        for t in 1..=7 {
            let s = e.step(&[0.0, 0.0]).unwrap();
            assert_eq!((s.truncated, s.terminated, s.reward), (t == 7, false, 0.0));
        }
        assert!(e.step(&[0.0, 0.0]).is_err());
        e.reset(None).unwrap();
        e.step(&[0.0, 0.0]).unwrap();
    }

    #[test]
    fn actions_saturate_visibly_and_bad_actions_are_errors() {
        let mut e = env(PointReachConfig::default());
        e.reset(Some(1)).unwrap();
        let p0 = e.position().to_vec();
        let s = e.step(&[0.0, 5.0]).unwrap();
        assert_eq!(s.info.metrics.saturated, 1.0);
        let expected = (p0[1] + 0.1).min(1.0);
        assert!((e.position()[1] - expected).abs() < 1e-12);
        assert!(matches!(
            e.step(&[0.0]),
            Err(EnvError::ShapeMismatch { .. })
        ));
        assert!(matches!(
            e.step(&[f32::NAN, 0.0]),
            Err(EnvError::NonFinite { .. })
        ));
    }

    #[test]
    fn config_is_validated() {
        let bad = |c: PointReachConfig| PointReach::new(c).unwrap_err();
        let d = PointReachConfig::default;
        assert!(matches!(
            bad(PointReachConfig { dim: 4, ..d() }),
            EnvError::InvalidConfig { key: "dim", .. }
        ));
        assert!(matches!(
            bad(PointReachConfig {
                step_size: 0.0,
                ..d()
            }),
            EnvError::InvalidConfig {
                key: "step_size",
                ..
            }
        ));
        assert!(matches!(
            bad(PointReachConfig {
                goal_radius: f64::NAN,
                ..d()
            }),
            EnvError::InvalidConfig { .. }
        ));
        assert!(matches!(
            bad(PointReachConfig {
                hold_steps: 0,
                ..d()
            }),
            EnvError::InvalidConfig {
                key: "hold_steps",
                ..
            }
        ));
        assert!(matches!(
            bad(PointReachConfig {
                max_steps: 0,
                ..d()
            }),
            EnvError::InvalidConfig { .. }
        ));
        assert!(matches!(
            bad(PointReachConfig {
                min_start_distance: 0.5,
                ..d()
            }),
            EnvError::InvalidConfig {
                key: "min_start_distance",
                ..
            }
        ));
    }

    proptest! {
        /// Laws: a seeded reset is a pure function of the seed and respects the spawn box and the
        /// minimum start distance; every step moves each coordinate by at most `step_size`, stays
        /// in the arena, and the observation mirrors the state.
        #[test]
        fn reset_and_step_laws(seed in any::<u64>(), dim in 1usize..4,
                               acts in proptest::collection::vec(-3.0f32..3.0, 60)) {
            let cfg = PointReachConfig { dim, ..PointReachConfig::default() };
            let mut e = env(cfg.clone());
            let (o1, _) = e.reset(Some(seed)).unwrap();
            let (o2, _) = env(cfg.clone()).reset(Some(seed)).unwrap();
            prop_assert_eq!(&o1, &o2);
            prop_assert!(o1.iter().all(|v| v.abs() <= 0.8));
            let dist0: f64 = (0..dim).map(|i| (e.position()[i] - e.goal()[i]).powi(2)).sum::<f64>().sqrt();
            prop_assert!(dist0 >= cfg.min_start_distance);
            for a in acts.chunks_exact(dim).take(20) {
                let before = e.position().to_vec();
                let s = e.step(a).unwrap();
                for (i, b) in before.iter().enumerate() {
                    prop_assert!((e.position()[i] - b).abs() <= cfg.step_size + 1e-12);
                    prop_assert!(e.position()[i].abs() <= 1.0);
                    prop_assert_eq!(s.obs[i], e.position()[i] as f32);
                    prop_assert_eq!(s.obs[dim + i], e.goal()[i] as f32);
                }
                if s.terminated || s.truncated { break; }
            }
        }
    }
}
