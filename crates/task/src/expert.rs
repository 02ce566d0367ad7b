//! A scripted teleoperation expert (paper §3.2, in place of a human with a SpaceMouse).
//!
//! It watches the observation only (tool pose and target pose, like an operator watching the
//! work cell) and commands 6-DoF end-effector velocities through the same normalised action
//! interface as every policy, in four phases:
//!
//! 1. **Approach** the pre-insertion pose, `standoff` before the pins enter the bores on the
//!    insertion axis, removing lateral and angular error on the way;
//! 2. **Align** there until the lateral error is below `align_lateral_m` and the angle below
//!    `align_angle_rad`;
//! 3. **Insert** along the axis at a slow speed while still correcting laterally;
//! 4. **Hold**: stop commanding motion (let go of the mouse) once seated.
//!
//! Human-like imperfection, drawn per episode from the expert's seed: an operator speed factor,
//! a reaction delay of 0–`max_delay_steps` control steps (it acts on an older observation),
//! smooth AR(1)-correlated noise on the command, and — with probability `overshoot_prob` — an
//! approach that first aims a few millimetres off and then corrects.

use std::collections::VecDeque;

use nalgebra::{Unit, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::action::ACTION_DIM;
use crate::config::ObservationFrame;
use crate::observation::read_poses;

/// Parameters of the scripted expert (the ranges its per-episode "operator" is drawn from).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExpertParams {
    /// Approach speed as a fraction of the action's full scale, drawn uniformly per episode.
    pub approach_speed: [f64; 2],
    /// Insertion speed as a fraction of full scale, drawn uniformly per episode.
    pub insert_speed: [f64; 2],
    /// Proportional gain on the position error (per step, as a fraction of the error).
    pub position_gain: f64,
    /// Proportional gain on the angle error (per step).
    pub rotation_gain: f64,
    /// Distance before the bore entry at which insertion starts (m).
    pub standoff_m: f64,
    /// Lateral error below which the operator starts inserting (m).
    pub align_lateral_m: f64,
    /// Angle error below which the operator starts inserting (rad).
    pub align_angle_rad: f64,
    /// Standard deviation of the command noise (normalised action units).
    pub noise_std: f64,
    /// AR(1) correlation of the noise from one control step to the next, in [0, 1).
    pub noise_correlation: f64,
    /// Largest reaction delay (control steps).
    pub max_delay_steps: u32,
    /// Probability that the approach first aims off-target and corrects.
    pub overshoot_prob: f64,
    /// Size range of that off-target aim (m).
    pub overshoot_m: [f64; 2],
}

impl Default for ExpertParams {
    fn default() -> Self {
        Self {
            approach_speed: [0.45, 0.8],
            insert_speed: [0.2, 0.3],
            position_gain: 0.35,
            rotation_gain: 0.35,
            standoff_m: 0.02,
            align_lateral_m: 0.0004,
            align_angle_rad: 0.05f64.to_radians(),
            noise_std: 0.05,
            noise_correlation: 0.85,
            max_delay_steps: 2,
            overshoot_prob: 0.3,
            overshoot_m: [0.003, 0.008],
        }
    }
}

/// The expert's phase.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Phase {
    /// Moving to the pre-insertion pose.
    Approach,
    /// Fine alignment at the pre-insertion pose.
    Align,
    /// Moving along the insertion axis.
    Insert,
    /// Seated: no motion commanded.
    Hold,
}

/// The geometry the expert needs to know about the task (what an operator knows of the parts).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExpertGeometry {
    /// The insertion direction in the goal (seated tool) frame.
    pub insertion_axis: Unit<Vector3<f64>>,
    /// Distance back from the seat at which the pins enter the bores (m).
    pub entry_distance_m: f64,
    /// The action scale: metres per step at |a| = 1.
    pub max_translation_m: f64,
    /// The action scale: radians per step at |a| = 1.
    pub max_rotation_rad: f64,
    /// The frame the observations are written in.
    pub obs_frame: ObservationFrame,
    /// Radial pin–bore clearance (m): the lateral tolerance an operator aims for.
    pub clearance_m: f64,
    /// Distance of each pin from the segment axis (m): angles move the pins by this lever.
    pub pin_offset_m: f64,
    /// The control period (s).
    pub control_dt_s: f64,
}

/// The scripted teleoperation expert (see the module docs).
#[derive(Debug, Clone)]
pub struct TeleopExpert {
    params: ExpertParams,
    geom: ExpertGeometry,
    rng: ChaCha8Rng,
    phase: Phase,
    approach_speed: f64,
    insert_speed: f64,
    delay: usize,
    overshoot: Option<Vector3<f64>>,
    noise: [f64; ACTION_DIM],
    history: VecDeque<Vec<f32>>,
    aligned_steps: u32,
}

impl TeleopExpert {
    /// An expert with the given parameters and geometry; call [`TeleopExpert::reset`] before
    /// each episode.
    pub fn new(params: ExpertParams, geom: ExpertGeometry) -> Self {
        let mut e = Self {
            params,
            geom,
            rng: ChaCha8Rng::seed_from_u64(0),
            phase: Phase::Approach,
            approach_speed: 0.0,
            insert_speed: 0.0,
            delay: 0,
            overshoot: None,
            noise: [0.0; ACTION_DIM],
            history: VecDeque::new(),
            aligned_steps: 0,
        };
        e.reset(0);
        e
    }

    /// Starts an episode: draws this episode's operator (speeds, delay, overshoot) from `seed`.
    pub fn reset(&mut self, seed: u64) {
        let p = &self.params;
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        let draw = |rng: &mut ChaCha8Rng, r: [f64; 2]| {
            if r[1] > r[0] {
                rng.random_range(r[0]..=r[1])
            } else {
                r[0]
            }
        };
        self.approach_speed = draw(&mut self.rng, p.approach_speed);
        self.insert_speed = draw(&mut self.rng, p.insert_speed);
        self.delay = self.rng.random_range(0..=p.max_delay_steps) as usize;
        self.overshoot = if self.rng.random_bool(p.overshoot_prob.clamp(0.0, 1.0)) {
            let size = draw(&mut self.rng, p.overshoot_m);
            let dir = Vector3::new(
                self.rng.random_range(-1.0..1.0),
                self.rng.random_range(-1.0..1.0),
                self.rng.random_range(-1.0..1.0),
            );
            let lateral =
                dir - self.geom.insertion_axis.into_inner() * dir.dot(&self.geom.insertion_axis);
            (lateral.norm() > 1e-6).then(|| lateral.normalize() * size)
        } else {
            None
        };
        self.phase = Phase::Approach;
        self.noise = [0.0; ACTION_DIM];
        self.history.clear();
        self.aligned_steps = 0;
    }

    /// The parameters.
    pub fn params(&self) -> &ExpertParams {
        &self.params
    }

    /// The current phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The action for observation `obs` (20-D). Always finite and inside `[-1, 1]^6`.
    pub fn act(&mut self, obs: &[f32]) -> [f32; ACTION_DIM] {
        self.history.push_back(obs.to_vec());
        while self.history.len() > self.delay + 1 {
            self.history.pop_front();
        }
        // React to the oldest observation in the delay line.
        let (ee, goal) = read_poses(&self.history[0], self.geom.obs_frame);
        let axis = self.geom.insertion_axis.into_inner();
        let rg = goal.rotation;
        // Tool position and rotation error in the goal frame.
        let p = rg.inverse() * (ee.translation.vector - goal.translation.vector);
        let re = (rg.inverse() * ee.rotation).scaled_axis();
        let axial = p.dot(&axis);
        let lateral = p - axis * axial;
        let pre = -axis * (self.geom.entry_distance_m + self.params.standoff_m);
        let pg = self.params.position_gain;

        // Desired translation per step in the goal frame (m) and its speed limit (m/step).
        let full = self.geom.max_translation_m;
        let (v, limit) = match self.phase {
            Phase::Approach => {
                let target = pre + self.overshoot.unwrap_or_else(Vector3::zeros);
                let err = target - p;
                // Reaching the (overshoot) target consumes the overshoot; the next arrival aligns.
                if err.norm() < 0.003 && self.overshoot.take().is_none() {
                    self.phase = Phase::Align;
                }
                (err * pg, self.approach_speed * full)
            }
            Phase::Align => {
                let ok = lateral.norm() < self.params.align_lateral_m
                    && re.norm() < self.params.align_angle_rad;
                self.aligned_steps = if ok { self.aligned_steps + 1 } else { 0 };
                if self.aligned_steps >= 2 {
                    self.phase = Phase::Insert;
                }
                ((pre - p) * pg, 0.3 * full)
            }
            Phase::Insert => {
                if axial > -0.0005 {
                    self.phase = Phase::Hold;
                }
                // Along the axis at the insertion speed, laterally back onto the axis.
                (
                    axis * (self.insert_speed * full) - lateral * pg,
                    self.insert_speed * full * 1.5,
                )
            }
            Phase::Hold => (-p * pg, 0.05 * full),
        };
        let v = if v.norm() > limit {
            v * (limit / v.norm())
        } else {
            v
        };
        let w = (-re * self.params.rotation_gain).cap_magnitude(self.geom.max_rotation_rad);
        // To the world frame, normalised to the action scale.
        let vw = rg * v / full;
        let ww = rg * w / self.geom.max_rotation_rad;
        // Smooth correlated noise; the operator is steady while inserting and lets go on hold.
        let scale = match self.phase {
            Phase::Approach => 1.0,
            Phase::Align | Phase::Insert => 0.2,
            Phase::Hold => 0.0,
        };
        let rho = self.params.noise_correlation.clamp(0.0, 0.999);
        let innov = self.params.noise_std * (1.0 - rho * rho).sqrt();
        let mut a = [0.0f32; ACTION_DIM];
        for k in 0..ACTION_DIM {
            let xi = resdock_env::standard_normal(&mut self.rng);
            self.noise[k] = rho * self.noise[k] + innov * xi;
            let base = if k < 3 { vw[k] } else { ww[k - 3] };
            a[k] = (base + scale * self.noise[k]).clamp(-1.0, 1.0) as f32;
        }
        a
    }
}
