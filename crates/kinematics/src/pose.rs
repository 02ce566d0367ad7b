//! Pose errors and pose increments in the base frame (the task-space quantities IK works in).

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3, Vector6};

/// Rotation vector (axis · angle, rad, angle in `[0, π]`) of a unit quaternion, accurate for
/// small angles (uses `atan2`, not `acos`).
pub fn rotation_vector(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let w = q.w;
    let v = q.imag();
    let s = v.norm();
    if s < 1e-300 {
        return Vector3::zeros();
    }
    // Shortest rotation: flip the double cover so that w ≥ 0.
    let sign = if w < 0.0 { -1.0 } else { 1.0 };
    let angle = 2.0 * s.atan2(w.abs());
    v * (sign * angle / s)
}

/// Pose error `e = [p_target − p; log(R_target · Rᵀ)]` (m, rad), both parts in the base frame.
///
/// This is the error whose first-order change is `J(q) Δq` for the geometric Jacobian of
/// [`SerialChain::jacobian`](crate::SerialChain::jacobian), so `current ⊕ e = target` with
/// [`apply_increment`].
pub fn pose_error(current: &Isometry3<f64>, target: &Isometry3<f64>) -> Vector6<f64> {
    let dp = target.translation.vector - current.translation.vector;
    let dr = rotation_vector(&(target.rotation * current.rotation.inverse()));
    Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
}

/// Applies a 6-D increment `δ = [δp; δr]` (m, rad rotation vector, base frame) to a pose:
/// `p' = p + δp`, `R' = exp(δr) · R`. Inverse of [`pose_error`] for `‖δr‖ < π`.
pub fn apply_increment(pose: &Isometry3<f64>, delta: &Vector6<f64>) -> Isometry3<f64> {
    let dp = Vector3::new(delta[0], delta[1], delta[2]);
    let dr = Vector3::new(delta[3], delta[4], delta[5]);
    Isometry3::from_parts(
        Translation3::from(pose.translation.vector + dp),
        UnitQuaternion::from_scaled_axis(dr) * pose.rotation,
    )
}

/// `true` when every component of the pose is finite.
pub(crate) fn pose_is_finite(p: &Isometry3<f64>) -> bool {
    p.translation.vector.iter().all(|v| v.is_finite())
        && p.rotation.coords.iter().all(|v| v.is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use proptest::test_runner::{Config, RngSeed};

    fn config() -> Config {
        Config {
            cases: 256,
            rng_seed: RngSeed::Fixed(2),
            ..Config::default()
        }
    }

    proptest! {
        #![proptest_config(config())]
        /// Round trip: pose_error(P, P ⊕ δ) = δ for any increment with rotation angle < π.
        #[test]
        fn increment_then_error_round_trips(
            p in prop::array::uniform3(-2.0f64..2.0),
            r in prop::array::uniform3(-1.5f64..1.5),
            dp in prop::array::uniform3(-0.5f64..0.5),
            dr in prop::array::uniform3(-1.7f64..1.7),
        ) {
            let pose = Isometry3::from_parts(
                Translation3::from(Vector3::from(p)),
                UnitQuaternion::from_scaled_axis(Vector3::from(r)),
            );
            let d = Vector6::new(dp[0], dp[1], dp[2], dr[0], dr[1], dr[2]);
            prop_assume!(Vector3::from(dr).norm() < 3.0);
            let e = pose_error(&pose, &apply_increment(&pose, &d));
            prop_assert!((e - d).norm() < 1e-12, "e = {e}, d = {d}");
        }
    }

    /// The small-angle rotation vector keeps full relative precision (no `acos` cancellation).
    #[test]
    fn rotation_vector_is_accurate_for_tiny_angles() {
        let axis = Vector3::new(0.3, -0.5, 0.8).normalize();
        for angle in [1e-12, 1e-9, 1e-6] {
            let v = rotation_vector(&UnitQuaternion::from_scaled_axis(axis * angle));
            assert!(
                (v - axis * angle).norm() <= 1e-6 * angle,
                "angle {angle}: {v}"
            );
        }
    }
}
