//! A serial chain between two links of a [`RobotModel`], with forward kinematics and the
//! geometric Jacobian. No heap allocation per call: every hot-path method writes into
//! caller-owned buffers or returns fixed-size values.

use nalgebra::{
    Dim, Isometry3, Matrix, Matrix3, Rotation3, StorageMut, Translation3, Unit, UnitQuaternion,
    Vector3, U6,
};

use crate::error::{KinematicsError, Result};
use crate::model::{Joint, JointType, RobotModel};

/// How a movable joint moves its child frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Motion {
    Rotation,
    Translation,
}

/// One movable joint with the fixed transforms before it folded into its origin.
#[derive(Debug, Clone, PartialEq)]
struct Segment {
    /// Previous movable joint's child frame (or the chain base) → this joint's frame.
    origin: Isometry3<f64>,
    /// Unit axis in the joint frame.
    axis: Unit<Vector3<f64>>,
    motion: Motion,
    /// Rotation matrix `R_o` of `origin` (the matrix path used by FK and the Jacobian).
    rot: Matrix3<f64>,
    /// `R_o · K` and `R_o · K²`, with `K` the cross-product matrix of the axis (Rodrigues:
    /// `R_o · Rot(axis, q) = R_o + sin q · R_o K + (1 − cos q) · R_o K²`).
    rot_k: Matrix3<f64>,
    rot_k2: Matrix3<f64>,
    /// Translation of `origin`.
    trans: Vector3<f64>,
    /// The axis expressed in the previous frame, `R_o · axis` (invariant under the joint motion).
    axis_parent: Vector3<f64>,
}

impl Segment {
    fn new(origin: Isometry3<f64>, axis: Unit<Vector3<f64>>, motion: Motion) -> Self {
        let rot = origin.rotation.to_rotation_matrix().into_inner();
        let k = axis.into_inner().cross_matrix();
        Self {
            origin,
            axis,
            motion,
            rot,
            rot_k: rot * k,
            rot_k2: rot * k * k,
            trans: origin.translation.vector,
            axis_parent: rot * axis.into_inner(),
        }
    }
}

/// The movable joints of a model from a base link to a tip link, ready for FK, Jacobians and IK.
///
/// Joint positions `q` are ordered base → tip and are radians (revolute, continuous) or metres
/// (prismatic). Fixed joints are folded into the next movable joint's origin, or into the
/// [`tip_offset`](Self::tip_offset) after the last one. All poses are in the base link's frame.
///
/// Forward kinematics is the product `T(q) = Π_i O_i · M_i(q_i) · T_tip`, where `O_i` is the
/// folded joint origin and `M_i` the rotation about (or translation along) the joint axis.
#[derive(Debug, Clone, PartialEq)]
pub struct SerialChain {
    base: String,
    tip: String,
    joints: Vec<Joint>,
    links: Vec<String>,
    segments: Vec<Segment>,
    tip_offset: Isometry3<f64>,
    lower: Vec<f64>,
    upper: Vec<f64>,
}

impl SerialChain {
    /// Extracts the serial chain from `base` down to `tip`.
    ///
    /// # Errors
    /// [`KinematicsError::UnknownLink`], [`KinematicsError::NoPath`] (tip not below base), or
    /// [`KinematicsError::UnsupportedJoint`] for a floating, planar or spherical joint on the path.
    pub fn new(model: &RobotModel, base: &str, tip: &str) -> Result<Self> {
        let path = model.path(base, tip)?;
        let mut joints = Vec::new();
        let mut links = Vec::new();
        let mut segments = Vec::new();
        let mut pending = Isometry3::identity();
        for j in path {
            match j.joint_type {
                JointType::Fixed => pending *= j.origin,
                t if t.is_movable() => {
                    let motion = if t == JointType::Prismatic {
                        Motion::Translation
                    } else {
                        Motion::Rotation
                    };
                    segments.push(Segment::new(pending * j.origin, j.axis, motion));
                    pending = Isometry3::identity();
                    links.push(j.child.clone());
                    joints.push(j.clone());
                }
                t => {
                    return Err(KinematicsError::UnsupportedJoint {
                        joint: j.name.clone(),
                        joint_type: t.as_str().to_owned(),
                    })
                }
            }
        }
        let lower = joints.iter().map(|j| j.limits.lower).collect();
        let upper = joints.iter().map(|j| j.limits.upper).collect();
        Ok(Self {
            base: base.to_owned(),
            tip: tip.to_owned(),
            joints,
            links,
            segments,
            tip_offset: pending,
            lower,
            upper,
        })
    }

    /// Number of movable joints (degrees of freedom).
    pub fn dof(&self) -> usize {
        self.segments.len()
    }

    /// Base link name (the frame every pose is expressed in).
    pub fn base(&self) -> &str {
        &self.base
    }

    /// Tip link name.
    pub fn tip(&self) -> &str {
        &self.tip
    }

    /// The movable joints, base → tip (a copy of the model's joints, with their URDF origins).
    pub fn joints(&self) -> &[Joint] {
        &self.joints
    }

    /// The child link of each movable joint, base → tip; frame `i` of [`Self::frames`] is
    /// the pose of `link_names()[i]`.
    pub fn link_names(&self) -> &[String] {
        &self.links
    }

    /// Fixed transform from the last movable joint's child link to the tip (identity when the
    /// tip is that link; the whole base → tip transform when the chain has no movable joint).
    pub fn tip_offset(&self) -> &Isometry3<f64> {
        &self.tip_offset
    }

    /// Effective origin of movable joint `i`: the pose of its joint frame in the previous movable
    /// joint's child frame (or in the base for `i = 0`), fixed joints in between folded in.
    pub fn effective_origin(&self, i: usize) -> Option<&Isometry3<f64>> {
        self.segments.get(i).map(|s| &s.origin)
    }

    /// Lower position limits, base → tip (rad or m; `-∞` for continuous joints).
    pub fn lower_limits(&self) -> &[f64] {
        &self.lower
    }

    /// Upper position limits, base → tip (rad or m; `+∞` for continuous joints).
    pub fn upper_limits(&self) -> &[f64] {
        &self.upper
    }

    /// `true` when every `q[i]` lies within its joint's limits (and `q` has length [`Self::dof`]).
    pub fn within_limits(&self, q: &[f64]) -> bool {
        q.len() == self.dof()
            && q.iter()
                .zip(self.lower.iter().zip(&self.upper))
                .all(|(v, (lo, hi))| *v >= *lo && *v <= *hi)
    }

    /// Checks that `q` has length [`Self::dof`] and finite entries.
    ///
    /// # Errors
    /// [`KinematicsError::DimensionMismatch`] or [`KinematicsError::NonFiniteJoint`].
    pub fn check_joints(&self, q: &[f64]) -> Result<()> {
        if q.len() != self.dof() {
            return Err(KinematicsError::DimensionMismatch {
                what: "joint vector",
                expected: self.dof(),
                found: q.len(),
            });
        }
        if let Some(i) = q.iter().position(|v| !v.is_finite()) {
            return Err(KinematicsError::NonFiniteJoint {
                joint: self.joints[i].name.clone(),
                value: q[i],
            });
        }
        Ok(())
    }

    /// Checks that every `q[i]` lies within its joint's limits.
    ///
    /// # Errors
    /// As [`Self::check_joints`], plus [`KinematicsError::JointOutOfLimits`].
    pub fn check_limits(&self, q: &[f64]) -> Result<()> {
        self.check_joints(q)?;
        for (i, &v) in q.iter().enumerate() {
            if !(v >= self.lower[i] && v <= self.upper[i]) {
                return Err(KinematicsError::JointOutOfLimits {
                    joint: self.joints[i].name.clone(),
                    value: v,
                    lower: self.lower[i],
                    upper: self.upper[i],
                });
            }
        }
        Ok(())
    }

    /// Applies segment `s` at position `qi` to the running transform `t`
    /// (`t ← t · O · M(qi)`), leaving `t` at the joint's child frame.
    #[inline(always)]
    fn advance(t: &mut Isometry3<f64>, s: &Segment, qi: f64) {
        *t *= s.origin;
        match s.motion {
            Motion::Rotation => t.rotation *= UnitQuaternion::from_axis_angle(&s.axis, qi),
            Motion::Translation => {
                t.translation.vector += t.rotation * (s.axis.into_inner() * qi);
            }
        }
    }

    /// Matrix form of [`Self::advance`]: `(R, p) ← (R, p) · O · M(qi)`; returns the joint's
    /// world axis `z = R_prev · R_o · axis`.
    #[inline(always)]
    fn advance_matrix(
        r: &mut Matrix3<f64>,
        p: &mut Vector3<f64>,
        s: &Segment,
        qi: f64,
    ) -> Vector3<f64> {
        *p += *r * s.trans;
        let z = *r * s.axis_parent;
        match s.motion {
            Motion::Rotation => {
                let (sn, cs) = qi.sin_cos();
                let rj = s.rot + s.rot_k * sn + s.rot_k2 * (1.0 - cs);
                *r *= rj;
            }
            Motion::Translation => {
                *r *= s.rot;
                *p += z * qi;
            }
        }
        z
    }

    /// Applies the tip offset to the matrix pose and converts to an isometry.
    #[inline]
    fn finish_matrix(&self, r: &Matrix3<f64>, p: &Vector3<f64>) -> Isometry3<f64> {
        let t = &self.tip_offset;
        let p_tip = p + r * t.translation.vector;
        let r_tip = r * t.rotation.to_rotation_matrix().into_inner();
        Isometry3::from_parts(
            Translation3::from(p_tip),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r_tip)),
        )
    }

    /// Pose of the tip in the base frame (m), without validating `q`.
    #[inline]
    fn tip_pose_unchecked(&self, q: &[f64]) -> Isometry3<f64> {
        let mut r = Matrix3::identity();
        let mut p = Vector3::zeros();
        for (s, &qi) in self.segments.iter().zip(q) {
            Self::advance_matrix(&mut r, &mut p, s, qi);
        }
        self.finish_matrix(&r, &p)
    }

    /// Forward kinematics: the pose of the tip in the base frame (m).
    ///
    /// # Errors
    /// [`KinematicsError::DimensionMismatch`] or [`KinematicsError::NonFiniteJoint`].
    pub fn tip_pose(&self, q: &[f64]) -> Result<Isometry3<f64>> {
        self.check_joints(q)?;
        Ok(self.tip_pose_unchecked(q))
    }

    /// Forward kinematics of every frame: writes into `frames[i]` the pose (base frame, m) of
    /// the child link of movable joint `i` and returns the tip pose.
    ///
    /// # Errors
    /// [`KinematicsError::DimensionMismatch`] when `q` or `frames` is not [`Self::dof`] long,
    /// [`KinematicsError::NonFiniteJoint`] for a NaN/∞ joint value.
    pub fn frames(&self, q: &[f64], frames: &mut [Isometry3<f64>]) -> Result<Isometry3<f64>> {
        self.check_joints(q)?;
        if frames.len() != self.dof() {
            return Err(KinematicsError::DimensionMismatch {
                what: "frame buffer",
                expected: self.dof(),
                found: frames.len(),
            });
        }
        let mut t = Isometry3::identity();
        for ((s, &qi), f) in self.segments.iter().zip(q).zip(frames.iter_mut()) {
            Self::advance(&mut t, s, qi);
            *f = t;
        }
        Ok(t * self.tip_offset)
    }

    /// Geometric Jacobian of the tip, written into `jac` (6 × dof), and the tip pose.
    ///
    /// Rows 0–2 are the linear velocity of the tip origin, rows 3–5 the angular velocity, both in
    /// the base frame: `[v; ω] = J(q) q̇`. For a revolute joint with world axis `z_i` through
    /// `p_i`, column `i` is `[z_i × (p_tip − p_i); z_i]`; for a prismatic joint `[z_i; 0]`.
    /// `jac` may be a fixed `Matrix6<f64>` (6-DoF chains) or a `Matrix6xX<f64>`.
    ///
    /// # Errors
    /// [`KinematicsError::DimensionMismatch`] when `q` or `jac`'s column count is not
    /// [`Self::dof`], [`KinematicsError::NonFiniteJoint`] for a NaN/∞ joint value.
    pub fn jacobian<C: Dim, S: StorageMut<f64, U6, C>>(
        &self,
        q: &[f64],
        jac: &mut Matrix<f64, U6, C, S>,
    ) -> Result<Isometry3<f64>> {
        self.check_joints(q)?;
        if jac.ncols() != self.dof() {
            return Err(KinematicsError::DimensionMismatch {
                what: "Jacobian columns",
                expected: self.dof(),
                found: jac.ncols(),
            });
        }
        Ok(self.jacobian_unchecked(q, jac))
    }

    /// [`Self::jacobian`] without the argument checks (lengths must match).
    #[inline]
    pub(crate) fn jacobian_unchecked<C: Dim, S: StorageMut<f64, U6, C>>(
        &self,
        q: &[f64],
        jac: &mut Matrix<f64, U6, C, S>,
    ) -> Isometry3<f64> {
        // Pass 1: store each joint's world axis z_i (rows 3–5) and origin p_i (rows 0–2).
        let mut r = Matrix3::identity();
        let mut p = Vector3::zeros();
        for (i, (s, &qi)) in self.segments.iter().zip(q).enumerate() {
            let z = Self::advance_matrix(&mut r, &mut p, s, qi);
            jac.fixed_view_mut::<3, 1>(0, i).copy_from(&p);
            jac.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
        }
        let tip = self.finish_matrix(&r, &p);
        let p_tip = tip.translation.vector;
        // Pass 2: turn origins into linear-velocity columns.
        for (i, s) in self.segments.iter().enumerate() {
            let z = Vector3::new(jac[(3, i)], jac[(4, i)], jac[(5, i)]);
            match s.motion {
                Motion::Rotation => {
                    let p = Vector3::new(jac[(0, i)], jac[(1, i)], jac[(2, i)]);
                    let v = z.cross(&(p_tip - p));
                    jac.fixed_view_mut::<3, 1>(0, i).copy_from(&v);
                }
                Motion::Translation => {
                    jac.fixed_view_mut::<3, 1>(0, i).copy_from(&z);
                    jac.fixed_view_mut::<3, 1>(3, i).fill(0.0);
                }
            }
        }
        tip
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kr210::{kr210, kr210_model, KR210_HOME};
    use crate::pose::rotation_vector;
    use nalgebra::{Matrix6, Matrix6xX};
    use proptest::prelude::*;
    use proptest::test_runner::{Config, RngSeed};

    /// A 4-DoF test arm with every supported joint type and fixed joints between movable ones.
    const MIXED_URDF: &str = r#"<robot name="mixed">
      <link name="world"/><link name="a"/><link name="a_fixed"/><link name="b"/>
      <link name="c"/><link name="c_fixed"/><link name="d"/><link name="tip"/>
      <joint name="mount" type="fixed"><parent link="world"/><child link="a"/>
        <origin xyz="0.1 0.2 0.3" rpy="0.1 0.2 0.3"/></joint>
      <joint name="j1" type="revolute"><parent link="a"/><child link="a_fixed"/>
        <origin xyz="0 0 0.4" rpy="0 0.3 0"/><axis xyz="0 1 1"/>
        <limit lower="-2" upper="2" effort="10" velocity="1"/></joint>
      <joint name="spacer" type="fixed"><parent link="a_fixed"/><child link="b"/>
        <origin xyz="0.5 0 0" rpy="0.4 0 -0.2"/></joint>
      <joint name="j2" type="prismatic"><parent link="b"/><child link="c"/>
        <origin xyz="0 0.1 0" rpy="0 0 0.5"/><axis xyz="1 0 0"/>
        <limit lower="-0.3" upper="0.6" effort="10" velocity="1"/></joint>
      <joint name="j3" type="continuous"><parent link="c"/><child link="c_fixed"/>
        <origin xyz="0.2 0 0.1" rpy="-0.3 0.1 0"/><axis xyz="1 0 0"/></joint>
      <joint name="spacer2" type="fixed"><parent link="c_fixed"/><child link="d"/>
        <origin xyz="0 0 0.05" rpy="0 0 0"/></joint>
      <joint name="j4" type="revolute"><parent link="d"/><child link="tip"/>
        <origin xyz="0 0.3 0" rpy="0.2 0 0"/><axis xyz="0 0 1"/>
        <limit lower="-3" upper="3" effort="10" velocity="1"/></joint>
    </robot>"#;

    fn mixed() -> SerialChain {
        let m = RobotModel::from_urdf_str(MIXED_URDF).unwrap();
        SerialChain::new(&m, "world", "tip").unwrap()
    }

    /// Reference FK: the plain product of every URDF joint transform on the path, fixed ones
    /// included, evaluated with nalgebra's own axis-angle and translation types.
    fn naive_fk(model: &RobotModel, base: &str, tip: &str, q: &[f64]) -> Isometry3<f64> {
        let mut t = Isometry3::identity();
        let mut k = 0;
        for j in model.path(base, tip).unwrap() {
            t *= j.origin;
            match j.joint_type {
                JointType::Fixed => {}
                JointType::Prismatic => {
                    t *= nalgebra::Translation3::from(j.axis.into_inner() * q[k]);
                    k += 1;
                }
                _ => {
                    t *= UnitQuaternion::from_rotation_matrix(
                        &nalgebra::Rotation3::from_axis_angle(&j.axis, q[k]),
                    );
                    k += 1;
                }
            }
        }
        t
    }

    /// Central finite differences of FK: linear columns from positions, angular columns from
    /// the rotation vector of R(q + h e_i)·R(q − h e_i)ᵀ.
    fn fd_jacobian(chain: &SerialChain, q: &[f64], h: f64) -> Matrix6xX<f64> {
        let mut j = Matrix6xX::zeros(chain.dof());
        for i in 0..chain.dof() {
            let (mut qp, mut qm) = (q.to_vec(), q.to_vec());
            qp[i] += h;
            qm[i] -= h;
            let (tp, tm) = (chain.tip_pose(&qp).unwrap(), chain.tip_pose(&qm).unwrap());
            let v = (tp.translation.vector - tm.translation.vector) / (2.0 * h);
            let w = rotation_vector(&(tp.rotation * tm.rotation.inverse())) / (2.0 * h);
            j.fixed_view_mut::<3, 1>(0, i).copy_from(&v);
            j.fixed_view_mut::<3, 1>(3, i).copy_from(&w);
        }
        j
    }

    fn config(cases: u32, seed: u64) -> Config {
        Config {
            cases,
            rng_seed: RngSeed::Fixed(seed),
            ..Config::default()
        }
    }

    /// Uniform joint vectors within the KR210 limits.
    fn kr210_q() -> impl Strategy<Value = Vec<f64>> {
        let c = kr210().unwrap();
        let ranges: Vec<_> = c
            .lower_limits()
            .iter()
            .zip(c.upper_limits())
            .map(|(&lo, &hi)| lo..hi)
            .collect();
        ranges
    }

    proptest! {
        #![proptest_config(config(128, 11))]

        /// J(q) equals central finite differences of FK (O(h²) truncation) anywhere within limits.
        #[test]
        fn kr210_jacobian_matches_finite_differences(q in kr210_q()) {
            let chain = kr210().unwrap();
            let mut j = Matrix6::zeros();
            chain.jacobian(&q, &mut j).unwrap();
            let fd = fd_jacobian(&chain, &q, 1e-6);
            let err = (Matrix6xX::from_column_slice(j.as_slice()) - &fd).amax();
            prop_assert!(err < 1e-7, "max |J - FD| = {err:e}\nJ = {j}\nFD = {fd}");
        }

        /// Folding fixed joints is exact: the chain's FK equals the plain product of every URDF
        /// joint transform, and its Jacobian equals finite differences, for all joint types.
        #[test]
        fn mixed_chain_fk_and_jacobian_are_consistent(
            q in (-2.0f64..2.0, -0.3f64..0.6, -10.0f64..10.0, -3.0f64..3.0)
        ) {
            let q = [q.0, q.1, q.2, q.3];
            let model = RobotModel::from_urdf_str(MIXED_URDF).unwrap();
            let chain = mixed();
            let tip = chain.tip_pose(&q).unwrap();
            let reference = naive_fk(&model, "world", "tip", &q);
            prop_assert!((tip.to_homogeneous() - reference.to_homogeneous()).amax() < 1e-12);
            let mut j = Matrix6xX::zeros(4);
            let tip_j = chain.jacobian(&q, &mut j).unwrap();
            prop_assert_eq!(tip_j, tip);
            let fd = fd_jacobian(&chain, &q, 1e-6);
            prop_assert!((&j - &fd).amax() < 1e-7, "J = {j}\nFD = {fd}");
        }

        /// Every intermediate frame equals the chain FK up to that link, and the tip is the last
        /// frame times the fixed tip offset.
        #[test]
        fn frames_agree_with_naive_fk(q in kr210_q()) {
            let model = kr210_model().unwrap();
            let chain = kr210().unwrap();
            let mut frames = [Isometry3::identity(); 6];
            let tip = chain.frames(&q, &mut frames).unwrap();
            for (i, f) in frames.iter().enumerate() {
                let r = naive_fk(&model, "base_link", &chain.link_names()[i], &q[..=i]);
                prop_assert!((f.to_homogeneous() - r.to_homogeneous()).amax() < 1e-12);
            }
            let last = frames[5] * chain.tip_offset();
            prop_assert!((last.to_homogeneous() - tip.to_homogeneous()).amax() < 1e-12);
        }
    }

    /// The chain structure: 6 revolute joints, fixed tool offset, mixed chain folds two fixed joints.
    #[test]
    fn chain_structure() {
        let c = kr210().unwrap();
        assert_eq!(c.dof(), 6);
        let names: Vec<_> = c.joints().iter().map(|j| j.name.as_str()).collect();
        assert_eq!(
            names,
            ["joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6"]
        );
        assert_eq!(c.link_names()[5], "link_6");
        assert!((c.tip_offset().translation.vector.z + 0.215).abs() < 1e-15);
        let m = mixed();
        assert_eq!(m.dof(), 4);
        assert_eq!(m.upper_limits()[2], f64::INFINITY);
        assert_eq!(m.link_names(), ["a_fixed", "c", "c_fixed", "tip"]);
        // mount + j1 origin are folded into the first effective origin.
        let model = RobotModel::from_urdf_str(MIXED_URDF).unwrap();
        let folded = model.joint("mount").unwrap().origin * model.joint("j1").unwrap().origin;
        assert_eq!(*m.effective_origin(0).unwrap(), folded);
        // A chain between two links joined by fixed joints only has 0 DoF and a constant pose.
        let fixed = SerialChain::new(&model, "a_fixed", "b").unwrap();
        assert_eq!(fixed.dof(), 0);
        assert_eq!(
            fixed.tip_pose(&[]).unwrap(),
            model.joint("spacer").unwrap().origin
        );
    }

    /// Wrong lengths and non-finite joint values are typed errors, never panics.
    #[test]
    fn bad_arguments_are_typed_errors() {
        let c = kr210().unwrap();
        assert!(matches!(
            c.tip_pose(&[0.0; 5]),
            Err(KinematicsError::DimensionMismatch {
                expected: 6,
                found: 5,
                ..
            })
        ));
        let mut q = KR210_HOME;
        q[3] = f64::NAN;
        assert!(matches!(
            c.tip_pose(&q),
            Err(KinematicsError::NonFiniteJoint { ref joint, .. }) if joint == "joint_4"
        ));
        let mut j = Matrix6xX::zeros(5);
        assert!(matches!(
            c.jacobian(&KR210_HOME, &mut j),
            Err(KinematicsError::DimensionMismatch {
                expected: 6,
                found: 5,
                ..
            })
        ));
        let mut frames = [Isometry3::identity(); 7];
        assert!(matches!(
            c.frames(&KR210_HOME, &mut frames),
            Err(KinematicsError::DimensionMismatch {
                expected: 6,
                found: 7,
                ..
            })
        ));
        let mut q = KR210_HOME;
        q[1] = 0.0; // joint_2 upper limit is −5°.
        assert!(!c.within_limits(&q));
        assert!(matches!(
            c.check_limits(&q),
            Err(KinematicsError::JointOutOfLimits { ref joint, .. }) if joint == "joint_2"
        ));
    }
}
