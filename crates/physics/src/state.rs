//! What a reset asks for and what the scene reports after each substep.

use nalgebra::{Isometry3, Vector3};

use crate::wrench::Wrench;
use resdock_kinematics::KR210_HOME;

/// Initial condition of an episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ResetSpec {
    /// Initial joint configuration (rad), base → tip; the drives' targets start here too.
    pub q: [f64; 6],
    /// Offset of the base frame from its nominal pose, in the nominal base frame:
    /// `B = B_nominal · base_offset` (m, rad).
    pub base_offset: Isometry3<f64>,
}

impl Default for ResetSpec {
    /// The KR210 home pose and the nominal base.
    fn default() -> Self {
        Self {
            q: KR210_HOME,
            base_offset: Isometry3::identity(),
        }
    }
}

/// The scene's state after the last substep (or reset). Poses and vectors are in the world
/// (= robot `base_link`) frame, SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneState {
    /// Simulated time since the reset (s).
    pub time: f64,
    /// Joint positions (rad), base → tip.
    pub q: [f64; 6],
    /// Joint velocities (rad/s).
    pub qd: [f64; 6],
    /// Pose of tool0 (the flange face, z out of the flange).
    pub ee_pose: Isometry3<f64>,
    /// Linear velocity of the tool0 origin (m/s).
    pub ee_linvel: Vector3<f64>,
    /// Angular velocity of the tool (rad/s).
    pub ee_angvel: Vector3<f64>,
    /// Pose of the segment frame S (mating-face centre, z along the pins).
    pub segment_pose: Isometry3<f64>,
    /// Pose of the base frame B (mating-face centre, z into the base) after the reset's offset.
    pub base_pose: Isometry3<f64>,
    /// The tool0 pose at which the segment is fully seated (S = B); moves with the base offset.
    pub goal_ee_pose: Isometry3<f64>,
    /// Net contact force on the segment, from the last substep's contact impulses (N).
    pub contact_force: Vector3<f64>,
    /// Net contact torque on the segment about the origin of S (N·m).
    pub contact_torque: Vector3<f64>,
    /// Deepest penetration among the segment's contacts (m, ≥ 0).
    pub max_penetration: f64,
    /// Number of contact points closer than 0.1 mm (touching or penetrating).
    pub contact_count: usize,
    /// What a wrist force/torque sensor between the flange and the segment reads: the
    /// segment's load on the flange about the tool0 origin, world axes (N, N·m; see
    /// [`DockingScene::wrist_wrench`](crate::DockingScene::wrist_wrench)).
    pub wrist_wrench: Wrench,
}

impl SceneState {
    /// Pose of the segment frame S in the base frame B (identity when perfectly seated).
    pub fn segment_in_base(&self) -> Isometry3<f64> {
        self.base_pose.inverse() * self.segment_pose
    }

    /// Remaining insertion distance along the insertion axis (m): positive while the segment
    /// is above the seat, 0 when seated (`−z` of S in B).
    pub fn seat_gap(&self) -> f64 {
        -self.segment_in_base().translation.vector.z
    }

    /// The wrist wrench in the tool frame (tool0's axes, about its origin): what a sensor
    /// mounted on the flange reports.
    pub fn wrist_wrench_tool(&self) -> Wrench {
        self.wrist_wrench.rotated_into(&self.ee_pose)
    }

    /// Lateral (x_B, y_B) distance of S from the seat axis (m).
    pub fn lateral_error(&self) -> f64 {
        let t = self.segment_in_base().translation.vector;
        t.x.hypot(t.y)
    }
}
