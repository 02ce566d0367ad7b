//! The project's KUKA KR 210 R2700-2: embedded URDF and convenience constructors.

use crate::chain::SerialChain;
use crate::error::Result;
use crate::model::RobotModel;

/// The project's KR 210 R2700-2 URDF (`assets/kr210/kr210_r2700_2.urdf`), embedded at build time.
///
/// Links `base_link`, `link_1` … `link_6`, `base`, `flange`, `tool0`; joints `joint_1` …
/// `joint_6` (revolute, axis z) and the fixed `base_link-base`, `link6-flange`, `link6-tool0`.
/// Collision geometry is primitives only (boxes, cylinders, spheres).
pub const KR210_URDF: &str = include_str!("../assets/kr210_r2700_2.urdf");

/// Base link of the KR210 chains.
pub const KR210_BASE: &str = "base_link";
/// Tool frame: the flange face with z pointing out of the flange (the tool axis).
pub const KR210_TOOL0: &str = "tool0";
/// Flange frame: the flange face, x pointing out of the flange (identity at home).
pub const KR210_FLANGE: &str = "flange";

/// Home pose `q = (0, −π/2, π/2, 0, 0, 0)` (rad): the flange is at (1.765, 0, 1.910) m in
/// `base_link` with identity orientation.
pub const KR210_HOME: [f64; 6] = [
    0.0,
    -std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_2,
    0.0,
    0.0,
    0.0,
];

/// The validated KR210 robot model (all links, inertials, collision primitives, joints).
///
/// # Errors
/// None in practice (the embedded URDF is tested); the `Result` keeps the contract honest.
pub fn kr210_model() -> Result<RobotModel> {
    RobotModel::from_urdf_str(KR210_URDF)
}

/// The KR210 serial chain `base_link → tool0` (6 DoF).
///
/// # Errors
/// As [`kr210_model`].
pub fn kr210() -> Result<SerialChain> {
    SerialChain::new(&kr210_model()?, KR210_BASE, KR210_TOOL0)
}

/// The KR210 serial chain `base_link → flange` (6 DoF).
///
/// # Errors
/// As [`kr210_model`].
pub fn kr210_flange() -> Result<SerialChain> {
    SerialChain::new(&kr210_model()?, KR210_BASE, KR210_FLANGE)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Vector3};

    /// The embedded URDF carries the reference robot's names, masses and limits.
    #[test]
    fn model_has_reference_links_joints_and_mass() {
        let m = kr210_model().unwrap();
        assert_eq!(m.name(), "kr210_r2700_2");
        let total: f64 = m.links().iter().map(|l| l.inertial.mass).sum();
        // Sum of the reference link masses: 225.96 + 363.07 + 232.06 + 190.33 + 42.41 + 16.99 + 6.6.
        assert!((total - 1077.42).abs() < 0.01, "total mass {total}");
        for name in [
            "joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6",
        ] {
            let j = m.joint(name).unwrap();
            assert_eq!(j.axis.into_inner(), Vector3::z());
            assert!(j.limits.lower < j.limits.upper && j.limits.effort > 0.0);
        }
        let j2 = m.joint("joint_2").unwrap();
        assert!((j2.limits.lower.to_degrees() + 140.0).abs() < 1e-9);
        assert!((j2.limits.upper.to_degrees() + 5.0).abs() < 1e-9);
        // Every massive link has primitive collision geometry and a positive-definite inertia.
        for l in m.links().iter().filter(|l| l.inertial.mass > 0.0) {
            assert!(!l.collisions.is_empty(), "{} has no collision", l.name);
            let eig = l.inertial.inertia.symmetric_eigenvalues();
            assert!(eig.iter().all(|&e| e > 0.0), "{}: {eig}", l.name);
        }
        assert_eq!(m.roots().count(), 1);
    }

    /// Home pose: flange at (1.765, 0, 1.910) m with identity rotation; tool0 is the flange
    /// rotated so that its z axis points along the flange normal (base +x).
    #[test]
    fn home_pose_matches_reference() {
        let flange = kr210_flange().unwrap().tip_pose(&KR210_HOME).unwrap();
        let p = flange.translation.vector;
        assert!((p - Vector3::new(1.765, 0.0, 1.910)).norm() < 1e-12, "{p}");
        let r = flange.rotation.to_rotation_matrix().into_inner();
        assert!((r - Matrix3::identity()).norm() < 1e-12, "{r}");

        let tool0 = kr210().unwrap().tip_pose(&KR210_HOME).unwrap();
        assert!((tool0.translation.vector - p).norm() < 1e-12);
        let z_tool = tool0.rotation * Vector3::z();
        assert!((z_tool - Vector3::x()).norm() < 1e-12, "{z_tool}");
    }
}
