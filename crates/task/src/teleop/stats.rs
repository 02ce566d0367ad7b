//! Statistics of a set of demonstrations: how long, how idle, how jerky, how much of them is
//! spent in the final mating phase, how often translation and rotation move together.
//!
//! Per episode ([`EpisodeFeatures::of`]), from its observations and commanded actions:
//! - an **idle** step has an all-zero command; a **moving** step any other;
//! - a **simultaneous** step is a moving step whose command has a nonzero translation *and* a
//!   nonzero rotation component;
//! - a **final-phase** step has the pins within 20 mm of the bore entry: the tool's axial
//!   coordinate in the goal frame is at least `−(entry_distance + 20 mm)`;
//! - a **submovement** is a speed peak: a step whose tool speed (observation entries 7..10) is
//!   higher than the step before, at least as high as the step after, and at least 10 % of the
//!   episode's peak speed (the first and last steps are never peaks).
//!
//! Over a set ([`DemoStats::of`]) the fractions are step-weighted (summed steps over summed
//! steps) and `submovements_per_demo` is the mean count per demonstration.

use std::collections::BTreeMap;

use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::action::ACTION_DIM;
use crate::expert::ExpertGeometry;
use crate::observation::{read_poses, OBS_DIM};

/// Distance before the bore entry inside which a step counts as final phase (m).
pub const FINAL_PHASE_M: f64 = 0.020;
/// A speed peak below this fraction of the episode's peak speed is not a submovement.
pub const PEAK_FRACTION: f64 = 0.1;

/// Which groups a command moves: `(translation, rotation)`, each true when any of its three
/// components is nonzero (an idle command moves neither).
pub fn command_groups(action: &[f32]) -> (bool, bool) {
    (
        action[..3].iter().any(|&x| x != 0.0),
        action[3..ACTION_DIM].iter().any(|&x| x != 0.0),
    )
}

/// The tool's pose relative to its goal, in the goal's frame, from one observation: its
/// position offset (m) and its rotation.
pub fn tool_in_goal(obs: &[f32], geom: &ExpertGeometry) -> (Vector3<f64>, UnitQuaternion<f64>) {
    let (ee, goal) = read_poses(obs, geom.obs_frame);
    (
        goal.rotation.inverse() * (ee.translation.vector - goal.translation.vector),
        goal.rotation.inverse() * ee.rotation,
    )
}

/// Whether a tool offset `p` from its goal (goal frame, [`tool_in_goal`]) puts the pins within
/// [`FINAL_PHASE_M`] of the bore entry.
pub fn in_final_phase(p: &Vector3<f64>, geom: &ExpertGeometry) -> bool {
    p.dot(&geom.insertion_axis) >= -(geom.entry_distance_m + FINAL_PHASE_M)
}

/// The per-episode counts behind [`DemoStats`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct EpisodeFeatures {
    /// Control steps.
    pub length: usize,
    /// Steps with an all-zero command.
    pub idle_steps: usize,
    /// Moving steps that translate and rotate at once.
    pub simultaneous_steps: usize,
    /// Steps with the pins within 20 mm of the bore entry.
    pub final_phase_steps: usize,
    /// Speed peaks.
    pub submovements: usize,
}

impl EpisodeFeatures {
    /// The features of one episode: `obs` `[T, 20]` (before each action), `actions` `[T, 6]`.
    /// Slices whose lengths are not `T` whole rows of the same `T` are cut to the shorter one.
    pub fn of(obs: &[f32], actions: &[f32], geom: &ExpertGeometry) -> Self {
        let t = (obs.len() / OBS_DIM).min(actions.len() / ACTION_DIM);
        let mut f = Self {
            length: t,
            ..Self::default()
        };
        let mut speed = Vec::with_capacity(t);
        for k in 0..t {
            let o = &obs[k * OBS_DIM..(k + 1) * OBS_DIM];
            let a = &actions[k * ACTION_DIM..(k + 1) * ACTION_DIM];
            let (moves_t, moves_r) = command_groups(a);
            if !moves_t && !moves_r {
                f.idle_steps += 1;
            } else if moves_t && moves_r {
                f.simultaneous_steps += 1;
            }
            if in_final_phase(&tool_in_goal(o, geom).0, geom) {
                f.final_phase_steps += 1;
            }
            speed.push(
                ((o[7] as f64).powi(2) + (o[8] as f64).powi(2) + (o[9] as f64).powi(2)).sqrt(),
            );
        }
        let peak = speed.iter().copied().fold(0.0f64, f64::max);
        f.submovements = (1..t.saturating_sub(1))
            .filter(|&k| {
                speed[k] > speed[k - 1]
                    && speed[k] >= speed[k + 1]
                    && speed[k] >= PEAK_FRACTION * peak
                    && peak > 0.0
            })
            .count();
        f
    }
}

/// Statistics of a set of demonstrations (module docs for the definitions).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoStats {
    /// Demonstrations kept (successful attempts).
    pub num_demos: usize,
    /// Attempts made.
    pub attempts: usize,
    /// `num_demos / attempts` (0 without attempts).
    pub attempt_success_rate: f64,
    /// Mean length of the kept demonstrations (control steps; 0 without any).
    pub mean_length: f64,
    /// Shortest kept demonstration (0 without any).
    pub min_length: usize,
    /// Longest kept demonstration (0 without any).
    pub max_length: usize,
    /// Share of steps with a zero command.
    pub idle_fraction: f64,
    /// Mean number of speed peaks per demonstration.
    pub submovements_per_demo: f64,
    /// Share of steps with the pins within 20 mm of the bore entry.
    pub final_phase_fraction: f64,
    /// Share of moving steps that translate and rotate at once.
    pub simultaneity: f64,
}

impl DemoStats {
    /// Aggregates the kept demonstrations' features over `attempts` attempts.
    pub fn of(demos: &[EpisodeFeatures], attempts: usize) -> Self {
        let n = demos.len();
        let steps: usize = demos.iter().map(|d| d.length).sum();
        let idle: usize = demos.iter().map(|d| d.idle_steps).sum();
        let ratio = |a: usize, b: usize| if b == 0 { 0.0 } else { a as f64 / b as f64 };
        Self {
            num_demos: n,
            attempts,
            attempt_success_rate: ratio(n, attempts),
            mean_length: ratio(steps, n),
            min_length: demos.iter().map(|d| d.length).min().unwrap_or(0),
            max_length: demos.iter().map(|d| d.length).max().unwrap_or(0),
            idle_fraction: ratio(idle, steps),
            submovements_per_demo: ratio(demos.iter().map(|d| d.submovements).sum(), n),
            final_phase_fraction: ratio(demos.iter().map(|d| d.final_phase_steps).sum(), steps),
            simultaneity: ratio(
                demos.iter().map(|d| d.simultaneous_steps).sum(),
                steps - idle,
            ),
        }
    }
}

/// `demo_stats.json`: the statistics over all demonstrations and per operator label (skill
/// tier for the human model, `scripted` for the scripted expert).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoStatsReport {
    /// Every kept demonstration.
    pub overall: DemoStats,
    /// Per operator label.
    pub tiers: BTreeMap<String, DemoStats>,
}

impl DemoStatsReport {
    /// From `(label, features)` of every kept demonstration and `(label, attempts)` counts.
    pub fn of(kept: &[(String, EpisodeFeatures)], attempts: &BTreeMap<String, usize>) -> Self {
        let all: Vec<EpisodeFeatures> = kept.iter().map(|(_, f)| *f).collect();
        let tiers = attempts
            .iter()
            .map(|(label, &a)| {
                let f: Vec<EpisodeFeatures> = kept
                    .iter()
                    .filter(|(l, _)| l == label)
                    .map(|(_, f)| *f)
                    .collect();
                (label.clone(), DemoStats::of(&f, a))
            })
            .collect();
        Self {
            overall: DemoStats::of(&all, attempts.values().sum()),
            tiers,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::teleop::test_geometry as geom;

    /// A goal-relative observation: tool `z` mm before the seat along the axis (goal at the
    /// identity), moving at `speed` m/s.
    fn obs(z_m: f64, speed: f64) -> Vec<f32> {
        let mut o = vec![0.0f32; OBS_DIM];
        o[2] = z_m as f32;
        o[3] = 1.0;
        o[7] = speed as f32;
        o[16] = 1.0;
        o
    }

    /// Law: on a hand-made five-step trajectory every feature equals the count done by hand.
    #[test]
    fn features_of_a_hand_made_trajectory() {
        // Axial positions −0.2, −0.1, −0.08 (= −(0.061 + 0.019): final phase), −0.05, −0.01;
        // speeds 0, 0.1, 0.05, 0.08, 0.005 → peaks at steps 1 and 3 (0.005 is below 10 % of 0.1
        // and is the last step anyway).
        let zs = [-0.2, -0.1, -0.08, -0.05, -0.01];
        let vs = [0.0, 0.1, 0.05, 0.08, 0.005];
        let o: Vec<f32> = zs.iter().zip(vs).flat_map(|(&z, v)| obs(z, v)).collect();
        let a: Vec<f32> = [
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0],  // translation only
            [0.5, 0.0, 0.0, 0.1, 0.0, 0.0],  // simultaneous
            [0.0; 6],                        // idle
            [0.0, 0.0, 0.0, 0.0, -0.2, 0.0], // rotation only
            [0.0; 6],                        // idle
        ]
        .concat();
        let f = EpisodeFeatures::of(&o, &a, &geom());
        assert_eq!(
            f,
            EpisodeFeatures {
                length: 5,
                idle_steps: 2,
                simultaneous_steps: 1,
                final_phase_steps: 3,
                submovements: 2
            }
        );

        let g = EpisodeFeatures {
            length: 3,
            idle_steps: 0,
            simultaneous_steps: 3,
            final_phase_steps: 0,
            submovements: 1,
        };
        let s = DemoStats::of(&[f, g], 4);
        assert_eq!(
            (s.num_demos, s.attempts, s.min_length, s.max_length),
            (2, 4, 3, 5)
        );
        assert_eq!(s.attempt_success_rate, 0.5);
        assert_eq!(s.mean_length, 4.0);
        assert_eq!(s.idle_fraction, 2.0 / 8.0);
        assert_eq!(s.submovements_per_demo, 1.5);
        assert_eq!(s.final_phase_fraction, 3.0 / 8.0);
        assert_eq!(s.simultaneity, 4.0 / 6.0);

        let mut attempts = BTreeMap::new();
        attempts.insert("better".to_string(), 1);
        attempts.insert("worse".to_string(), 3);
        let r = DemoStatsReport::of(&[("better".into(), f), ("worse".into(), g)], &attempts);
        assert_eq!(r.overall, s);
        assert_eq!(r.tiers["better"].attempt_success_rate, 1.0);
        assert_eq!(r.tiers["worse"].num_demos, 1);
        assert!((r.tiers["worse"].attempt_success_rate - 1.0 / 3.0).abs() < 1e-12);
    }

    #[test]
    fn empty_sets_give_zeros_not_nan() {
        let s = DemoStats::of(&[], 0);
        assert_eq!(
            (
                s.mean_length,
                s.idle_fraction,
                s.simultaneity,
                s.attempt_success_rate
            ),
            (0.0, 0.0, 0.0, 0.0)
        );
    }
}
