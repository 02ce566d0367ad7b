//! A serial chain between two links of a [`RobotModel`], with forward kinematics and the
//! geometric Jacobian. No heap allocation per call: every hot-path method writes into
//! caller-owned buffers or returns fixed-size values.

use nalgebra::{Dim, Isometry3, Matrix, StorageMut, Unit, UnitQuaternion, Vector3, U6};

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
                    segments.push(Segment {
                        origin: pending * j.origin,
                        axis: j.axis,
                        motion: if t == JointType::Prismatic {
                            Motion::Translation
                        } else {
                            Motion::Rotation
                        },
                    });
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

    /// Pose of the tip in the base frame (m), without validating `q`.
    #[inline]
    fn tip_pose_unchecked(&self, q: &[f64]) -> Isometry3<f64> {
        let mut t = Isometry3::identity();
        for (s, &qi) in self.segments.iter().zip(q) {
            Self::advance(&mut t, s, qi);
        }
        t * self.tip_offset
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
        let mut t = Isometry3::identity();
        for (i, (s, &qi)) in self.segments.iter().zip(q).enumerate() {
            Self::advance(&mut t, s, qi);
            let z = t.rotation * s.axis.into_inner();
            let p = t.translation.vector;
            jac.fixed_view_mut::<3, 1>(0, i).copy_from(&p);
            jac.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
        }
        let tip = t * self.tip_offset;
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
