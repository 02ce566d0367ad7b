//! The action interface: a normalised 6-D end-effector pose increment and the commanded pose it
//! moves.

use nalgebra::{Isometry3, Translation3, Vector6};

use crate::config::ControlConfig;

/// The dimension of the action: translation (3) then rotation vector (3).
pub const ACTION_DIM: usize = 6;

/// A name per action dimension: the normalised translation and rotation-vector increments.
pub const ACTION_NAMES: [&str; ACTION_DIM] = ["dx", "dy", "dz", "drx", "dry", "drz"];

/// Turns a (clipped, finite) normalised action into a pose increment and applies it to the
/// commanded tool pose:
///
/// `p_cmd ← p_cmd + s_t · a[0..3]`, `R_cmd ← exp(s_r · a[3..6]) · R_cmd`,
///
/// both in the world (robot base) frame, rotating about the tool point. `s_t` and `s_r` are
/// [`ControlConfig::max_translation_m`] and [`ControlConfig::max_rotation_rad`].
pub fn apply_increment(
    cmd: &Isometry3<f64>,
    action: &[f32; ACTION_DIM],
    cfg: &ControlConfig,
) -> Isometry3<f64> {
    let (st, sr) = (cfg.max_translation_m, cfg.max_rotation_rad);
    let delta = Vector6::from_fn(|k, _| action[k] as f64 * if k < 3 { st } else { sr });
    resdock_kinematics::apply_increment(cmd, &delta)
}

/// The inverse of [`apply_increment`] for one step: the normalised action that moves `from` to
/// `to` (unclipped; used by tests and by dataset replay diagnostics).
pub fn increment_between(
    from: &Isometry3<f64>,
    to: &Isometry3<f64>,
    cfg: &ControlConfig,
) -> [f32; ACTION_DIM] {
    let e = resdock_kinematics::pose_error(from, to);
    std::array::from_fn(|k| {
        (e[k]
            / if k < 3 {
                cfg.max_translation_m
            } else {
                cfg.max_rotation_rad
            }) as f32
    })
}

/// Bounds the commanded pose to within `max_p` (m) and `max_q` (rad) of the measured pose by
/// pulling it back onto the bound along the straight line / the geodesic. Returns the bounded
/// command and whether it had to be pulled back.
///
/// This is the documented saturation of the control law (the command accumulates increments,
/// and a blocked arm must not wind up an unbounded force), not a correction of bad data.
pub fn bound_drift(
    cmd: &Isometry3<f64>,
    measured: &Isometry3<f64>,
    max_p: f64,
    max_q: f64,
) -> (Isometry3<f64>, bool) {
    let mut limited = false;
    let d = cmd.translation.vector - measured.translation.vector;
    let n = d.norm();
    let p = if n > max_p {
        limited = true;
        measured.translation.vector + d * (max_p / n)
    } else {
        cmd.translation.vector
    };
    let ang = cmd.rotation.angle_to(&measured.rotation);
    let r = if ang > max_q {
        limited = true;
        measured.rotation.slerp(&cmd.rotation, max_q / ang)
    } else {
        cmd.rotation
    };
    (Isometry3::from_parts(Translation3::from(p), r), limited)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};
    use proptest::prelude::*;

    fn cfg() -> ControlConfig {
        crate::DockingConfig::default().control
    }

    proptest! {
        /// Law: `increment_between` inverts `apply_increment` (round trip of the action).
        #[test]
        fn increment_round_trip(a in proptest::array::uniform6(-1.0f32..1.0), yaw in -3.0f64..3.0) {
            let start = Isometry3::from_parts(Translation3::new(1.7, 0.1, 1.4), UnitQuaternion::from_euler_angles(0.1, -0.2, yaw));
            let next = apply_increment(&start, &a, &cfg());
            let back = increment_between(&start, &next, &cfg());
            for k in 0..6 {
                prop_assert!((back[k] - a[k]).abs() < 1e-4, "{k}: {} vs {}", back[k], a[k]);
            }
        }

        /// Law: the bounded command is within the bounds of the measured pose, and is unchanged
        /// (and not flagged) when it already was.
        #[test]
        fn drift_bound_holds(dx in -0.02f64..0.02, ang in -0.1f64..0.1) {
            let m = Isometry3::from_parts(Translation3::new(1.0, 0.0, 1.0), UnitQuaternion::identity());
            let c = Isometry3::from_parts(Translation3::new(1.0 + dx, 0.0, 1.0), UnitQuaternion::from_axis_angle(&Vector3::x_axis(), ang));
            let (b, limited) = bound_drift(&c, &m, 0.004, 0.02);
            prop_assert!((b.translation.vector - m.translation.vector).norm() <= 0.004 + 1e-12);
            prop_assert!(b.rotation.angle_to(&m.rotation) <= 0.02 + 1e-9);
            prop_assert_eq!(limited, dx.abs() > 0.004 || ang.abs() > 0.02);
            if !limited { prop_assert_eq!(b, c); }
        }
    }
}
