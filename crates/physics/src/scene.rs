//! The docking scene: the KR210 as a rapier multibody with PD joint drives, the segment held
//! at the flange, and the fixed base with its bores.

use nalgebra::{Isometry3, Matrix3, Point3, Unit, UnitQuaternion, Vector3};
use rapier3d_f64::prelude::*;
use resdock_kinematics::{JointType, RobotModel, SerialChain, KR210_BASE, KR210_TOOL0};

use crate::config::{RobotGravity, SceneConfig, SUBSTEP_DT};
use crate::error::{FaultKind, PhysicsError, Result};
use crate::geometry::{
    base_shapes, from_pose, inertial_mass_properties, nominal_base_pose, segment_mass_properties,
    segment_shapes, to_glam, to_na, to_pose, tool_to_segment,
};
use crate::state::{ResetSpec, SceneState};
use crate::wrench::{sensor_wrench, SegmentInertia, SegmentMotion, Wrench};

/// Contact points closer than this count in [`SceneState::contact_count`] (m).
pub const TOUCH_DISTANCE: f64 = 1.0e-4;

/// Collision group of the segment's colliders.
const SEGMENT_GROUP: Group = Group::GROUP_1;
/// Collision group of the base's colliders.
const BASE_GROUP: Group = Group::GROUP_2;

/// One revolute joint of the arm, as the multibody needs it.
#[derive(Debug, Clone)]
struct ArmJoint {
    /// Joint frame in the parent body's frame (fixed joints before it folded in).
    origin: Isometry3<f64>,
    /// Unit axis in the joint frame.
    axis: Unit<Vector3<f64>>,
    lower: f64,
    upper: f64,
    /// Maximum drive torque (N·m).
    max_torque: f64,
    /// Velocity limit (rad/s).
    max_velocity: f64,
}

/// The arm extracted once from the robot model.
#[derive(Debug, Clone)]
struct Arm {
    chain: SerialChain,
    joints: Vec<ArmJoint>,
    /// Mass properties of base_link and the six moving links, in their link frames.
    masses: Vec<MassProperties>,
    /// Pose of tool0 in link_6.
    tip_offset: Isometry3<f64>,
}

impl Arm {
    fn from_model(robot: &RobotModel, config: &SceneConfig) -> Result<Self> {
        let model_err = |message: String| PhysicsError::Model { message };
        let chain = SerialChain::new(robot, KR210_BASE, KR210_TOOL0)
            .map_err(|e| model_err(format!("chain {KR210_BASE} → {KR210_TOOL0}: {e}")))?;
        if chain.dof() != 6 {
            return Err(model_err(format!(
                "expected 6 movable joints, found {}",
                chain.dof()
            )));
        }
        let mut joints = Vec::with_capacity(6);
        for (i, j) in chain.joints().iter().enumerate() {
            if j.joint_type != JointType::Revolute {
                return Err(model_err(format!(
                    "joint {} is {}, not revolute",
                    j.name,
                    j.joint_type.as_str()
                )));
            }
            let origin = *chain
                .effective_origin(i)
                .ok_or_else(|| model_err(format!("no origin for joint {i}")))?;
            joints.push(ArmJoint {
                origin,
                axis: j.axis,
                lower: j.limits.lower,
                upper: j.limits.upper,
                max_torque: j.limits.effort * config.effort_scale,
                max_velocity: j.limits.velocity,
            });
        }
        // Bodies: base_link, then the child link of each movable joint. Every other link is
        // folded into the body it is rigidly attached to (through fixed joints).
        let mut body_links: Vec<&str> = vec![KR210_BASE];
        body_links.extend(chain.link_names().iter().map(String::as_str));
        let mut masses = vec![MassProperties::default(); body_links.len()];
        for link in robot.links() {
            if link.inertial.mass <= 0.0 {
                continue;
            }
            let mut name = link.name.as_str();
            let mut pose = Isometry3::identity();
            let body = loop {
                if let Some(k) = body_links.iter().position(|b| *b == name) {
                    break Some(k);
                }
                match robot.parent_joint(name) {
                    Some(j) if j.joint_type == JointType::Fixed => {
                        pose = j.origin * pose;
                        name = &j.parent;
                    }
                    _ => break None,
                }
            };
            if let Some(k) = body {
                let i = &link.inertial;
                masses[k] += inertial_mass_properties(i.mass, &i.origin, &i.inertia, &pose);
            }
        }
        for (k, m) in masses.iter().enumerate().skip(1) {
            if m.mass() <= 0.0 {
                return Err(model_err(format!("link {} has no mass", body_links[k])));
            }
        }
        Ok(Self {
            tip_offset: *chain.tip_offset(),
            chain,
            joints,
            masses,
        })
    }
}

/// Handles into the rapier world of one episode.
#[derive(Debug, Clone)]
struct Handles {
    /// base_link, link_1 … link_6.
    links: Vec<RigidBodyHandle>,
    /// The multibody joints joint_1 … joint_6.
    joints: Vec<MultibodyJointHandle>,
    /// Pose of the segment frame S in link_6 (the grasp): the segment is welded into link_6.
    link6_to_segment: Isometry3<f64>,
    /// The segment's weight (N, world) and its centre of mass in link_6, applied to link_6 as
    /// an external force when the links feel no gravity ([`RobotGravity::Compensated`]).
    segment_weight: Option<(Vector, Vector)>,
    segment_colliders: Vec<ColliderHandle>,
    /// The segment's centre of mass in link_6 (m).
    segment_com: Vector3<f64>,
    /// Farthest reach of the segment's colliders from the centre of mass of the body carrying
    /// them (m): `|v| + |ω| · reach` bounds the speed of every collider point.
    reach: f64,
}

/// Contact quantities of the last substep.
#[derive(Debug, Clone, Copy, Default)]
struct ContactSummary {
    force: Vector3<f64>,
    torque: Vector3<f64>,
    max_penetration: f64,
    count: usize,
}

/// The KR210 docking scene (see the crate docs for geometry, frames and defaults).
///
/// Each [`reset`](Self::reset) rebuilds the rapier world from scratch, so an episode depends
/// only on its [`ResetSpec`] and the targets set during it: the same inputs give bit-identical
/// states.
pub struct DockingScene {
    config: SceneConfig,
    arm: Arm,
    world: PhysicsWorld,
    handles: Handles,
    targets: [f64; 6],
    /// The interpolated reference the drives track: position (rad) and velocity (rad/s).
    reference: ([f64; 6], [f64; 6]),
    time: f64,
    base_pose: Isometry3<f64>,
    contacts: ContactSummary,
    /// The segment's motion after the last substep (or reset): the next substep's "before".
    motion: SegmentMotion,
    /// The segment's linear (centre of mass) and angular acceleration over the last substep
    /// (m/s², rad/s²; zero after a reset, which starts at rest).
    segment_accel: (Vector3<f64>, Vector3<f64>),
    faulted: bool,
}

impl std::fmt::Debug for DockingScene {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DockingScene")
            .field("time", &self.time)
            .field("targets", &self.targets)
            .field("faulted", &self.faulted)
            .finish_non_exhaustive()
    }
}

fn check_q(what: &'static str, q: &[f64; 6], arm: &Arm) -> Result<()> {
    for (i, (&v, j)) in q.iter().zip(&arm.joints).enumerate() {
        if !v.is_finite() {
            return Err(PhysicsError::NonFinite {
                what,
                joint: i,
                value: v,
            });
        }
        if v < j.lower || v > j.upper {
            return Err(PhysicsError::OutOfLimits {
                what,
                joint: i,
                value: v,
                lower: j.lower,
                upper: j.upper,
            });
        }
    }
    Ok(())
}

impl DockingScene {
    /// Builds the scene from the robot model (the KR210 chain `base_link → tool0`) and reset
    /// to [`ResetSpec::default`] (home pose, nominal base).
    ///
    /// # Errors
    /// [`PhysicsError::InvalidConfig`] for a config out of range, [`PhysicsError::Model`] when
    /// the model is not a 6-revolute-joint arm with masses.
    pub fn new(robot: &RobotModel, config: SceneConfig) -> Result<Self> {
        config.validate()?;
        let arm = Arm::from_model(robot, &config)?;
        let spec = ResetSpec::default();
        check_q("reset q", &spec.q, &arm)?;
        let base_pose = nominal_base_pose(&config);
        let (world, handles) = build_world(&config, &arm, &spec.q, &base_pose);
        let mut scene = Self {
            config,
            arm,
            world,
            handles,
            targets: spec.q,
            reference: (spec.q, [0.0; 6]),
            time: 0.0,
            base_pose,
            contacts: ContactSummary::default(),
            motion: SegmentMotion::at_rest(),
            segment_accel: (Vector3::zeros(), Vector3::zeros()),
            faulted: false,
        };
        scene.motion = scene.segment_motion();
        scene.update_contacts();
        Ok(scene)
    }

    /// The configuration the scene was built with.
    pub fn config(&self) -> &SceneConfig {
        &self.config
    }

    /// The kinematic chain `base_link → tool0` the arm was built from (for FK/IK by callers).
    pub fn chain(&self) -> &SerialChain {
        &self.arm.chain
    }

    /// Joint position limits `(lower, upper)` (rad).
    pub fn joint_limits(&self) -> [(f64, f64); 6] {
        std::array::from_fn(|i| (self.arm.joints[i].lower, self.arm.joints[i].upper))
    }

    /// The drives' maximum torques (N·m): URDF effort × `effort_scale`.
    pub fn max_torques(&self) -> [f64; 6] {
        std::array::from_fn(|i| self.arm.joints[i].max_torque)
    }

    /// The tool0 pose at which the segment is seated for a given base pose `B` (world).
    pub fn goal_ee_pose_for(&self, base_pose: &Isometry3<f64>) -> Isometry3<f64> {
        base_pose * tool_to_segment(&self.config).inverse()
    }

    /// Starts a new episode: rebuilds the world with the arm at `spec.q` (at rest, targets =
    /// `spec.q`) and the base at `B_nominal · spec.base_offset`.
    ///
    /// # Errors
    /// [`PhysicsError::NonFinite`] / [`PhysicsError::OutOfLimits`] for a bad `q`,
    /// [`PhysicsError::NonFinite`] / [`PhysicsError::BaseOffsetTooLarge`] for a bad offset.
    /// On error the scene is unchanged.
    pub fn reset(&mut self, spec: &ResetSpec) -> Result<()> {
        check_q("reset q", &spec.q, &self.arm)?;
        let off = &spec.base_offset;
        let t = off.translation.vector;
        let r = off.rotation.quaternion().coords;
        for (i, v) in t.iter().chain(r.iter()).enumerate() {
            if !v.is_finite() {
                return Err(PhysicsError::NonFinite {
                    what: "base_offset",
                    joint: i,
                    value: *v,
                });
            }
        }
        if t.norm() > self.config.max_base_offset {
            return Err(PhysicsError::BaseOffsetTooLarge {
                what: "translation (m)",
                value: t.norm(),
                bound: self.config.max_base_offset,
            });
        }
        if off.rotation.angle() > self.config.max_base_rotation {
            return Err(PhysicsError::BaseOffsetTooLarge {
                what: "rotation (rad)",
                value: off.rotation.angle(),
                bound: self.config.max_base_rotation,
            });
        }
        let base_pose = nominal_base_pose(&self.config) * off;
        let (world, handles) = build_world(&self.config, &self.arm, &spec.q, &base_pose);
        self.world = world;
        self.handles = handles;
        self.targets = spec.q;
        self.reference = (spec.q, [0.0; 6]);
        self.time = 0.0;
        self.base_pose = base_pose;
        self.motion = self.segment_motion();
        self.segment_accel = (Vector3::zeros(), Vector3::zeros());
        self.faulted = false;
        self.update_contacts();
        Ok(())
    }

    /// Sets the drives' position targets (rad).
    ///
    /// # Errors
    /// [`PhysicsError::NonFinite`] or [`PhysicsError::OutOfLimits`] (targets are never
    /// clamped silently; see [`Self::set_joint_targets_clamped`]). On error the previous
    /// targets stay.
    pub fn set_joint_targets(&mut self, q: &[f64; 6]) -> Result<()> {
        check_q("target", q, &self.arm)?;
        self.apply_targets(q);
        Ok(())
    }

    /// Sets the targets after clamping each into its joint's limits; returns whether any was
    /// clamped.
    ///
    /// # Errors
    /// [`PhysicsError::NonFinite`] for a NaN/∞ entry.
    pub fn set_joint_targets_clamped(&mut self, q: &[f64; 6]) -> Result<bool> {
        let mut c = *q;
        let mut clamped = false;
        for (i, (v, j)) in c.iter_mut().zip(&self.arm.joints).enumerate() {
            if !v.is_finite() {
                return Err(PhysicsError::NonFinite {
                    what: "target",
                    joint: i,
                    value: *v,
                });
            }
            let w = v.clamp(j.lower, j.upper);
            clamped |= w != *v;
            *v = w;
        }
        self.apply_targets(&c);
        Ok(clamped)
    }

    /// The current drive targets (rad).
    pub fn joint_targets(&self) -> [f64; 6] {
        self.targets
    }

    fn apply_targets(&mut self, q: &[f64; 6]) {
        self.targets = *q;
        if !self.config.setpoint_filter {
            self.reference = (*q, [0.0; 6]);
            self.write_motors();
        }
    }

    /// The reference the drives currently track: position (rad) and velocity (rad/s).
    pub fn drive_reference(&self) -> ([f64; 6], [f64; 6]) {
        self.reference
    }

    /// Advances the setpoint interpolator by one substep: per joint, the time-optimal
    /// approach `v_des = sign(e)·min(v_max, √(2 a |e|))`, reached under the acceleration bound.
    fn advance_reference(&mut self) {
        let dt = SUBSTEP_DT;
        let (qr, vr) = &mut self.reference;
        for i in 0..6 {
            let a = self.config.max_joint_acceleration[i];
            let vmax = self.arm.joints[i].max_velocity;
            let e = self.targets[i] - qr[i];
            let v_des = e.signum() * vmax.min((2.0 * a * e.abs()).sqrt());
            vr[i] += (v_des - vr[i]).clamp(-a * dt, a * dt);
            let dq = vr[i] * dt;
            if e == 0.0 || (dq * e > 0.0 && dq.abs() >= e.abs()) {
                qr[i] = self.targets[i];
                vr[i] = 0.0;
            } else {
                qr[i] += dq;
            }
        }
    }

    fn write_motors(&mut self) {
        let (qr, vr) = self.reference;
        for (i, &h) in self.handles.joints.iter().enumerate() {
            if let Some((mb, id)) = self.world.multibody_joints.get_mut(h) {
                if let Some(link) = mb.link_mut(id) {
                    link.joint.data.set_motor(
                        JointAxis::AngX,
                        qr[i],
                        vr[i],
                        self.config.drive_stiffness[i],
                        self.config.drive_damping[i],
                    );
                }
            }
        }
    }

    /// Advances the simulation by one 1/120 s substep.
    ///
    /// # Errors
    /// [`PhysicsError::Fault`] when the new state is non-finite, penetrates deeper than
    /// `fault_penetration`, or has a joint more than `fault_joint_margin` past a limit; the
    /// scene then refuses to step ([`PhysicsError::NeedsReset`]) until the next reset.
    pub fn step(&mut self) -> Result<()> {
        if self.faulted {
            return Err(PhysicsError::NeedsReset);
        }
        if self.config.setpoint_filter {
            self.advance_reference();
            self.write_motors();
        }
        self.update_prediction();
        self.apply_segment_weight();
        self.world.step();
        let after = self.segment_motion();
        self.segment_accel = (
            (after.linvel - self.motion.linvel) / SUBSTEP_DT,
            (after.angvel - self.motion.angvel) / SUBSTEP_DT,
        );
        self.motion = after;
        self.time += SUBSTEP_DT;
        self.update_contacts();
        if let Some(kind) = self.check_fault() {
            self.faulted = true;
            return Err(PhysicsError::Fault {
                time: self.time,
                kind,
            });
        }
        Ok(())
    }

    /// With compensated arm gravity link_6 feels no gravity, but the segment welded into it
    /// does (unless the drives feed it forward, [`SceneConfig::payload_feedforward`]): its
    /// weight acts at the segment's centre of mass (re-applied each substep, since
    /// the lever arm about link_6's centre of mass turns with the link).
    fn apply_segment_weight(&mut self) {
        if let Some((weight, com)) = self.handles.segment_weight {
            let rb = &mut self.world.bodies[self.handles.links[6]];
            let at = rb.position().transform_point(com);
            rb.reset_forces(false);
            rb.reset_torques(false);
            rb.add_force_at_point(weight, at, false);
        }
    }

    /// The segment's centre of mass, its velocity and its angular velocity now (world).
    fn segment_motion(&self) -> SegmentMotion {
        let rb = &self.world.bodies[self.handles.links[6]];
        let com = from_pose(rb.position()) * Point3::from(self.handles.segment_com);
        SegmentMotion {
            com,
            linvel: to_na(rb.velocity_at_point(to_glam(&com.coords))),
            angvel: to_na(rb.angvel()),
        }
    }

    /// What a wrist force/torque sensor between the flange and the segment reads now: the
    /// segment's load on the flange, about the tool0 origin, in world axes (see
    /// [`crate::wrench`]); [`SceneState::wrist_wrench`] carries it.
    pub fn wrist_wrench(&self) -> Wrench {
        let seg = self.segment_pose();
        let c = &self.config;
        let local = Matrix3::from_diagonal(&crate::geometry::segment_principal_inertia(c));
        let r = seg.rotation.to_rotation_matrix();
        let body = SegmentInertia {
            mass: c.segment_mass,
            inertia: r.matrix() * local * r.matrix().transpose(),
        };
        let link6 = from_pose(self.world.bodies[self.handles.links[6]].position());
        let tool = link6 * self.arm.tip_offset;
        sensor_wrench(
            &body,
            &self.motion,
            &self.segment_accel.0,
            &self.segment_accel.1,
            &Vector3::new(0.0, 0.0, -c.gravity),
            &Wrench {
                force: self.contacts.force,
                torque: self.contacts.torque,
            },
            &Point3::from(seg.translation.vector),
            &Point3::from(tool.translation.vector),
        )
    }

    /// The segment frame S in the world: link_6's pose times the grasp.
    fn segment_pose(&self) -> Isometry3<f64> {
        from_pose(self.world.bodies[self.handles.links[6]].position())
            * self.handles.link6_to_segment
    }

    /// Sets the substep's speculative-contact distance: the floor plus the look-ahead travel at
    /// the speed bound of the segment's colliders (see [`SceneConfig::prediction_lookahead`]).
    fn update_prediction(&mut self) {
        let rb = &self.world.bodies[self.handles.links[6]];
        let v_max = rb.linvel().length() + rb.angvel().length() * self.handles.reach;
        let travel = self.config.prediction_lookahead * SUBSTEP_DT * v_max;
        // A non-finite speed is caught by the fault check after the step; keep the floor then.
        let extra = if travel.is_finite() { travel } else { 0.0 };
        self.world
            .integration_parameters
            .normalized_prediction_distance = self.config.prediction_distance + extra;
    }

    /// Deepest penetration among the segment's contacts after the last substep (m, ≥ 0); the
    /// same value as [`SceneState::max_penetration`] without building the whole state.
    pub fn max_penetration(&self) -> f64 {
        self.contacts.max_penetration
    }

    /// Net contact force on the segment after the last substep (N, world); the same value as
    /// [`SceneState::contact_force`] without building the whole state.
    pub fn contact_force(&self) -> Vector3<f64> {
        self.contacts.force
    }

    /// Whether the last step faulted (the scene needs a reset).
    pub fn is_faulted(&self) -> bool {
        self.faulted
    }

    fn joint_state(&self) -> ([f64; 6], [f64; 6]) {
        let mut q = [f64::NAN; 6];
        let mut qd = [f64::NAN; 6];
        for (i, &h) in self.handles.joints.iter().enumerate() {
            if let Some((mb, id)) = self.world.multibody_joints.get(h) {
                if let Some(link) = mb.link(id) {
                    q[i] = link.joint.coords()[3];
                    qd[i] = mb.joint_velocity(link)[0];
                }
            }
        }
        (q, qd)
    }

    fn check_fault(&self) -> Option<FaultKind> {
        let (q, qd) = self.joint_state();
        if q.iter().any(|v| !v.is_finite()) {
            return Some(FaultKind::NonFinite { quantity: "q" });
        }
        if qd.iter().any(|v| !v.is_finite()) {
            return Some(FaultKind::NonFinite { quantity: "qd" });
        }
        let seg = self.segment_pose();
        if !(seg.translation.vector.iter().all(|v| v.is_finite())
            && seg.rotation.coords.iter().all(|v| v.is_finite()))
        {
            return Some(FaultKind::NonFinite {
                quantity: "segment_pose",
            });
        }
        if !self.contacts.max_penetration.is_finite() {
            return Some(FaultKind::NonFinite {
                quantity: "contacts",
            });
        }
        if self.contacts.max_penetration > self.config.fault_penetration {
            return Some(FaultKind::Penetration {
                depth: self.contacts.max_penetration,
                bound: self.config.fault_penetration,
            });
        }
        let margin = self.config.fault_joint_margin;
        for (i, (&v, j)) in q.iter().zip(&self.arm.joints).enumerate() {
            if v < j.lower - margin || v > j.upper + margin {
                return Some(FaultKind::JointLimit {
                    joint: i,
                    value: v,
                    lower: j.lower,
                    upper: j.upper,
                    margin,
                });
            }
        }
        None
    }

    /// Sums the last substep's contact impulses on the segment and finds the deepest
    /// penetration.
    fn update_contacts(&mut self) {
        let inv_dt = 1.0 / SUBSTEP_DT;
        let mut s = ContactSummary::default();
        let seg_origin = self.segment_pose().translation.vector;
        for &ch in &self.handles.segment_colliders {
            for pair in self.world.narrow_phase.contact_pairs_with(ch) {
                // The force on collider 1's body is (−n λ + t) / dt; on collider 2's, minus that.
                let (sign, seg_is_1) = if pair.collider1 == ch {
                    (1.0, true)
                } else {
                    (-1.0, false)
                };
                let PairContacts::Rigid(rigid) = &pair.contacts else {
                    continue;
                };
                let (c1, c2) = (
                    &self.world.colliders[pair.collider1],
                    &self.world.colliders[pair.collider2],
                );
                for m in rigid.manifolds.iter() {
                    for p in &m.points {
                        if p.dist.is_nan() {
                            s.max_penetration = f64::NAN;
                        } else if -p.dist > s.max_penetration {
                            s.max_penetration = -p.dist;
                        }
                        if p.dist < TOUCH_DISTANCE {
                            s.count += 1;
                        }
                    }
                }
                for m in rigid.solver_manifolds() {
                    let n = to_na(m.data.normal);
                    for p in &m.points {
                        let f1 =
                            (-n * p.data.impulse + to_na(p.data.warmstart_tangent_world)) * inv_dt;
                        let f = f1 * sign;
                        let at = if seg_is_1 {
                            c1.position().transform_point(p.local_p1)
                        } else {
                            c2.position().transform_point(p.local_p2)
                        };
                        s.force += f;
                        s.torque += (to_na(at) - seg_origin).cross(&f);
                    }
                }
            }
        }
        self.contacts = s;
    }

    /// World poses of the arm's seven rigid bodies as rapier holds them after the last substep
    /// (or reset): `base_link`, `link_1` … `link_6`, each the pose of its URDF link frame (the
    /// segment rides on `link_6`).
    pub fn link_poses(&self) -> [Isometry3<f64>; 7] {
        std::array::from_fn(|i| from_pose(self.world.bodies[self.handles.links[i]].position()))
    }

    /// The current state (see [`SceneState`]).
    pub fn state(&self) -> SceneState {
        let (q, qd) = self.joint_state();
        let link6 = &self.world.bodies[self.handles.links[6]];
        let ee_pose = from_pose(link6.position()) * self.arm.tip_offset;
        let ee_linvel = to_na(link6.velocity_at_point(to_glam(&ee_pose.translation.vector)));
        let ee_angvel = to_na(link6.angvel());
        let segment_pose = self.segment_pose();
        SceneState {
            time: self.time,
            q,
            qd,
            ee_pose,
            ee_linvel,
            ee_angvel,
            segment_pose,
            base_pose: self.base_pose,
            goal_ee_pose: self.goal_ee_pose_for(&self.base_pose),
            contact_force: self.contacts.force,
            contact_torque: self.contacts.torque,
            max_penetration: self.contacts.max_penetration,
            contact_count: self.contacts.count,
            wrist_wrench: self.wrist_wrench(),
        }
    }
}

/// Rotation taking the x axis onto `axis` (rapier's revolute joints turn about local x).
fn align_x(axis: &Unit<Vector3<f64>>) -> UnitQuaternion<f64> {
    UnitQuaternion::rotation_between(&Vector3::x(), axis).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI)
    })
}

fn build_world(
    config: &SceneConfig,
    arm: &Arm,
    q: &[f64; 6],
    base_pose: &Isometry3<f64>,
) -> (PhysicsWorld, Handles) {
    let mut w = PhysicsWorld::new();
    w.gravity = Vector::new(0.0, 0.0, -config.gravity);
    let p = &mut w.integration_parameters;
    p.dt = SUBSTEP_DT;
    p.num_solver_iterations = config.solver_iterations;
    p.normalized_prediction_distance = config.prediction_distance;
    // Recycling only within a few µm-scale drift: rapier's 5 cm default kept the pin stopped on
    // the rim while planning.
    p.contact_recycling = config.contact_recycle_distance > 0.0;
    p.normalized_contact_recycle_distance = config.contact_recycle_distance;

    // Link poses at q (the multibody's coordinates are set below; these are consistent).
    let mut frames = vec![Isometry3::identity(); 6];
    let _ = arm.chain.frames(q, &mut frames);
    let link_gravity = match config.robot_gravity {
        RobotGravity::Compensated => 0.0,
        RobotGravity::Uncompensated => 1.0,
    };
    // The segment is welded into link_6: its mass joins link_6's at the grasp and its
    // colliders ride on link_6 (one rigid body less in the multibody, same rigid motion).
    let link6_to_seg = arm.tip_offset * tool_to_segment(config);
    let seg_mass = segment_mass_properties(config).transform_by(&to_pose(&link6_to_seg));
    let mut links = Vec::with_capacity(7);
    links.push(
        w.bodies
            .insert(RigidBodyBuilder::fixed().additional_mass_properties(arm.masses[0])),
    );
    for (i, f) in frames.iter().enumerate() {
        let rb = RigidBodyBuilder::dynamic()
            .pose(to_pose(f))
            .can_sleep(false)
            .gravity_scale(link_gravity)
            .additional_mass_properties(if i == 5 {
                arm.masses[6] + seg_mass
            } else {
                arm.masses[i + 1]
            });
        links.push(w.bodies.insert(rb));
    }
    let mut joints = Vec::with_capacity(6);
    for (i, j) in arm.joints.iter().enumerate() {
        let r = align_x(&j.axis);
        let data = GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
            .local_frame1(to_pose(&(j.origin * r)))
            .local_frame2(to_pose(&Isometry3::from_parts(Default::default(), r)))
            .limits(JointAxis::AngX, [j.lower, j.upper])
            .motor_model(JointAxis::AngX, MotorModel::AccelerationBased)
            .motor_position(
                JointAxis::AngX,
                q[i],
                config.drive_stiffness[i],
                config.drive_damping[i],
            )
            .motor_max_force(JointAxis::AngX, j.max_torque)
            .contacts_enabled(false)
            .build();
        let h = w
            .multibody_joints
            .insert(links[i], links[i + 1], data, true)
            .expect("a fresh serial chain is a valid multibody");
        joints.push(h);
    }
    let seg_groups = InteractionGroups::new(SEGMENT_GROUP, BASE_GROUP, InteractionTestMode::And);
    let base_groups = InteractionGroups::new(BASE_GROUP, SEGMENT_GROUP, InteractionTestMode::And);
    let mut segment_colliders = Vec::with_capacity(4);
    let link6_com = (arm.masses[6] + seg_mass).local_com;
    let mut reach = 0.0_f64;
    for (pose, shape) in segment_shapes(config) {
        let sphere = shape.compute_local_bounding_sphere();
        let pose = link6_to_seg * pose;
        let centre = to_pose(&pose).transform_point(sphere.center());
        reach = reach.max((centre - link6_com).length() + sphere.radius());
        let c = ColliderBuilder::new(shape)
            .position(to_pose(&pose))
            .density(0.0)
            .friction(config.friction)
            .restitution(0.0)
            .collision_groups(seg_groups);
        segment_colliders.push(w.colliders.insert_with_parent(c, links[6], &mut w.bodies));
    }
    let base = w
        .bodies
        .insert(RigidBodyBuilder::fixed().pose(to_pose(base_pose)));
    for (pose, shape) in base_shapes(config) {
        let c = ColliderBuilder::new(shape)
            .position(to_pose(&pose))
            .friction(config.friction)
            .restitution(0.0)
            .collision_groups(base_groups);
        w.colliders.insert_with_parent(c, base, &mut w.bodies);
    }
    // Set the multibody's generalised coordinates to q and place the bodies accordingly.
    for (i, &h) in joints.iter().enumerate() {
        if let Some((mb, id)) = w.multibody_joints.get_mut(h) {
            if let Some(link) = mb.link_mut(id) {
                link.joint.apply_displacement(&[q[i]]);
            }
        }
    }
    if let Some((mb, _)) = w.multibody_joints.get_mut(joints[0]) {
        mb.forward_kinematics(&w.bodies, false);
        mb.update_rigid_bodies(&mut w.bodies, true);
    }
    (
        w,
        Handles {
            links,
            joints,
            link6_to_segment: link6_to_seg,
            // The force the segment's weight adds to what the world's gravity does on link_6:
            // its weight where the links feel none, the feed-forward's cancelling lift where
            // they do, nothing when the two already agree.
            segment_weight: match (config.robot_gravity, config.payload_feedforward) {
                (RobotGravity::Compensated, false) => Some((
                    Vector::new(0.0, 0.0, -config.gravity * config.segment_mass),
                    seg_mass.local_com,
                )),
                (RobotGravity::Uncompensated, true) => Some((
                    Vector::new(0.0, 0.0, config.gravity * config.segment_mass),
                    seg_mass.local_com,
                )),
                _ => None,
            },
            segment_colliders,
            segment_com: (link6_to_seg * Point3::from(crate::geometry::segment_com_in_s(config)))
                .coords,
            reach,
        },
    )
}

#[cfg(test)]
#[path = "scene_tests.rs"]
mod tests;
