//! The 20-D observation (paper §2.1).
//!
//! | index | content | frame, unit |
//! |---|---|---|
//! | 0..3 | end-effector (tool0) position; in the `goal-relative` frame minus the target position | world = robot `base_link`, m |
//! | 3..7 | end-effector orientation quaternion `(w, x, y, z)`, sign-canonical (`w ≥ 0`); in the `goal-relative` frame `q_tool ⊗ q_target⁻¹` | world |
//! | 7..10 | end-effector linear velocity | world, m/s |
//! | 10..13 | end-effector angular velocity | world, rad/s |
//! | 13..16 | target pose position: the tool pose at which the segment is seated | world, m |
//! | 16..20 | target pose quaternion `(w, x, y, z)`, sign-canonical | world |
//!
//! [`ObservationFrame`] picks the encoding of the first seven entries; [`read_poses`] inverts
//! either one.

use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use rand_chacha::ChaCha8Rng;

use crate::config::{ObservationConfig, ObservationFrame};

/// The dimension of the observation.
pub const OBS_DIM: usize = 20;

/// The dimension of the observation `cfg` gives: [`OBS_DIM`], plus 6 with the wrist wrench
/// (`wrench = true`, [`crate::wrench_sensor`]).
pub fn observation_dim(cfg: &ObservationConfig) -> usize {
    OBS_DIM + if cfg.wrench { 6 } else { 0 }
}

/// A name per observation dimension, in the table's order (exported datasets' feature names;
/// in the `goal-relative` frame the first seven are relative to the target).
pub const OBS_NAMES: [&str; OBS_DIM] = [
    "ee_x",
    "ee_y",
    "ee_z",
    "ee_qw",
    "ee_qx",
    "ee_qy",
    "ee_qz",
    "ee_vx",
    "ee_vy",
    "ee_vz",
    "ee_wx",
    "ee_wy",
    "ee_wz",
    "target_x",
    "target_y",
    "target_z",
    "target_qw",
    "target_qx",
    "target_qy",
    "target_qz",
];

/// The quantities the observation is built from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObservedState {
    /// The tool pose.
    pub ee_pose: Isometry3<f64>,
    /// The tool's linear velocity (m/s).
    pub ee_linvel: Vector3<f64>,
    /// The tool's angular velocity (rad/s).
    pub ee_angvel: Vector3<f64>,
    /// The target (seated) tool pose.
    pub goal_pose: Isometry3<f64>,
}

/// `(w, x, y, z)` with `w ≥ 0`: `q` and `−q` are the same rotation; the observation shows one.
pub fn canonical_wxyz(q: &UnitQuaternion<f64>) -> [f64; 4] {
    let c = q.coords; // (i, j, k, w)
    let s = if c.w < 0.0 { -1.0 } else { 1.0 };
    [s * c.w, s * c.x, s * c.y, s * c.z]
}

/// Writes the observation of `s` into `out`, adding Gaussian noise when `cfg.noise` is set
/// (the noise draws come from `rng`; without noise `rng` is not touched).
pub fn write_observation(
    s: &ObservedState,
    cfg: &ObservationConfig,
    rng: &mut ChaCha8Rng,
    out: &mut [f32; OBS_DIM],
) {
    let mut ee = s.ee_pose;
    let mut v = s.ee_linvel;
    let mut w = s.ee_angvel;
    if cfg.noise {
        ee.translation.vector += gauss3(rng) * cfg.position_noise_m;
        ee.rotation =
            UnitQuaternion::from_scaled_axis(gauss3(rng) * cfg.orientation_noise_rad) * ee.rotation;
        v += gauss3(rng) * cfg.velocity_noise;
        w += gauss3(rng) * cfg.velocity_noise;
    }
    let put = |o: &mut [f32; OBS_DIM], at: usize, x: &[f64]| {
        for (k, &val) in x.iter().enumerate() {
            o[at + k] = val as f32;
        }
    };
    let g = &s.goal_pose;
    let (p, q) = match cfg.frame {
        ObservationFrame::World => (ee.translation.vector, ee.rotation),
        ObservationFrame::GoalRelative => (
            ee.translation.vector - g.translation.vector,
            ee.rotation * g.rotation.inverse(),
        ),
    };
    put(out, 0, p.as_slice());
    put(out, 3, &canonical_wxyz(&q));
    put(out, 7, v.as_slice());
    put(out, 10, w.as_slice());
    put(out, 13, s.goal_pose.translation.vector.as_slice());
    put(out, 16, &canonical_wxyz(&s.goal_pose.rotation));
}

/// Reads the tool pose and the target pose (both in the world frame) back out of an
/// observation written in `frame` (for scripted policies that act on observations only, like
/// the teleoperation expert).
pub fn read_poses(obs: &[f32], frame: ObservationFrame) -> (Isometry3<f64>, Isometry3<f64>) {
    let pose = |at: usize| {
        let t = Vector3::new(obs[at] as f64, obs[at + 1] as f64, obs[at + 2] as f64);
        let q = nalgebra::Quaternion::new(
            obs[at + 3] as f64,
            obs[at + 4] as f64,
            obs[at + 5] as f64,
            obs[at + 6] as f64,
        );
        Isometry3::from_parts(t.into(), UnitQuaternion::from_quaternion(q))
    };
    let (first, goal) = (pose(0), pose(13));
    let ee = match frame {
        ObservationFrame::World => first,
        ObservationFrame::GoalRelative => Isometry3::from_parts(
            (first.translation.vector + goal.translation.vector).into(),
            first.rotation * goal.rotation,
        ),
    };
    (ee, goal)
}

fn gauss3(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    Vector3::from_fn(|_, _| resdock_env::standard_normal(rng))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Translation3;
    use proptest::prelude::*;
    use rand::SeedableRng;

    proptest! {
        /// Law: the observation encodes the poses exactly (up to f32) and the quaternions are
        /// sign-canonical; reading them back gives the same rotations.
        #[test]
        fn observation_round_trip(r in proptest::array::uniform3(-3.0f64..3.0), g in proptest::array::uniform3(-3.0f64..3.0), relative: bool) {
            let s = ObservedState {
                ee_pose: Isometry3::from_parts(Translation3::new(1.7, -0.2, 1.3), UnitQuaternion::from_scaled_axis(Vector3::from(r))),
                ee_linvel: Vector3::new(0.1, 0.2, 0.3),
                ee_angvel: Vector3::new(-0.1, 0.0, 0.05),
                goal_pose: Isometry3::from_parts(Translation3::new(2.0, 0.0, 1.0), UnitQuaternion::from_scaled_axis(Vector3::from(g))),
            };
            let mut cfg = crate::DockingConfig::default().observation;
            cfg.frame = if relative { ObservationFrame::GoalRelative } else { ObservationFrame::World };
            let mut out = [0.0f32; OBS_DIM];
            write_observation(&s, &cfg, &mut ChaCha8Rng::seed_from_u64(0), &mut out);
            prop_assert!(out[3] >= 0.0 && out[16] >= 0.0);
            let (ee, goal) = read_poses(&out, cfg.frame);
            prop_assert!((ee.translation.vector - s.ee_pose.translation.vector).norm() < 1e-6);
            prop_assert!(ee.rotation.angle_to(&s.ee_pose.rotation) < 1e-3);
            prop_assert!(goal.rotation.angle_to(&s.goal_pose.rotation) < 1e-3);
            prop_assert!((out[7] - 0.1).abs() < 1e-7 && (out[12] - 0.05).abs() < 1e-7);
        }

        /// Law: in the goal-relative frame the first seven entries are the tool pose relative
        /// to the target — zero translation and the identity rotation exactly when the tool is
        /// on the target, and the translation entries are the world-frame difference.
        #[test]
        fn goal_relative_is_the_difference(d in proptest::array::uniform3(-0.3f64..0.3), g in proptest::array::uniform3(-3.0f64..3.0)) {
            let goal = Isometry3::from_parts(Translation3::new(2.0, 0.1, 1.0), UnitQuaternion::from_scaled_axis(Vector3::from(g)));
            let mut ee = goal;
            ee.translation.vector += Vector3::from(d);
            let s = ObservedState { ee_pose: ee, ee_linvel: Vector3::zeros(), ee_angvel: Vector3::zeros(), goal_pose: goal };
            let mut cfg = crate::DockingConfig::default().observation;
            cfg.frame = ObservationFrame::GoalRelative;
            let mut out = [0.0f32; OBS_DIM];
            write_observation(&s, &cfg, &mut ChaCha8Rng::seed_from_u64(0), &mut out);
            for k in 0..3 {
                prop_assert!((out[k] as f64 - d[k]).abs() < 1e-6);
            }
            prop_assert!((out[3] - 1.0).abs() < 1e-6 && out[4..7].iter().all(|x| x.abs() < 1e-6));
        }
    }
}
