//! The recording of one episode: a frame per control step.

use nalgebra::Isometry3;
use resdock_physics::SceneState;
use resdock_task::{DockingConfig, DockingMetrics, PinTips, PoseError, SuccessPredicate};
use serde::{Deserialize, Serialize};

/// A pose as `[x, y, z, qx, qy, qz, qw]` (m; unit quaternion), world frame.
pub fn pose7(p: &Isometry3<f64>) -> [f64; 7] {
    let t = p.translation.vector;
    let q = p.rotation.quaternion().coords;
    [t.x, t.y, t.z, q.x, q.y, q.z, q.w]
}

/// One frame: the simulator's state after a control step (frame 0: after the reset).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReplayFrame {
    /// Control steps taken (0 for the reset state).
    pub step: u32,
    /// Simulated time since the reset (s).
    pub time_s: f64,
    /// World poses of `base_link`, `link_1` … `link_6` (the URDF link frames of rapier's bodies).
    pub links: [[f64; 7]; 7],
    /// World pose of the segment frame S (mating-face centre, z along the pins).
    pub segment: [f64; 7],
    /// World pose of the base frame B (mating-face centre, z into the base).
    pub base: [f64; 7],
    /// The larger distance of a pin tip from its bore's axis (mm).
    pub lateral_mm: f64,
    /// Depth of the shallower pin tip below the base's mating face (mm; negative above it).
    pub depth_mm: f64,
    /// Angle between the tool's and the goal's orientation (°).
    pub tilt_deg: f64,
    /// Distance of the tool from its goal position (mm).
    pub position_error_mm: f64,
    /// Norm of the net contact force on the segment (N).
    pub force_n: f64,
    /// Norm of the wrist force, the segment's load on the flange, its weight included (N;
    /// 0 in recordings made before it existed).
    #[serde(default)]
    pub wrist_force_n: f64,
    /// Norm of the wrist torque about the flange (N·m; 0 in older recordings).
    #[serde(default)]
    pub wrist_torque_nm: f64,
    /// The residual added to the base action on this step, `α·u` per action axis (normalised
    /// units, before the clip; 0 on frame 0, for the DP, the expert and demonstrations).
    pub residual: [f32; 6],
    /// The action applied on this step (normalised; 0 on frame 0).
    pub action: [f32; 6],
    /// Whether the success predicate (‖p − p_goal‖ < ε_p ∧ ∠ < ε_q) holds.
    pub predicate: bool,
    /// Consecutive steps on which the predicate held (the action-hold counter).
    pub hold: u32,
    /// The step's reward.
    pub reward: f32,
}

/// One recorded episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReplayEpisode {
    /// What the viewer calls it (`resi · seed 3`).
    pub label: String,
    /// The policy's name (`expert`, `dp`, `resi`, …, or `demo`).
    pub policy: String,
    /// The reset seed.
    pub seed: u64,
    /// Whether it ended in success (terminated by the action-hold reward).
    pub success: bool,
    /// The failure class of a failed episode ([`resdock_task::FailureClass::name`]).
    pub failure: Option<String>,
    /// The phase the failure class belongs to ([`resdock_task::FailurePhase::name`]).
    pub failure_phase: Option<String>,
    /// ε_p (mm) and ε_q (°) of the success predicate, and K_hold.
    pub tolerances: (f64, f64, u32),
    /// The frames, one per control step plus the reset state.
    pub frames: Vec<ReplayFrame>,
}

/// The numbers a frame shows beside the poses.
pub(crate) struct StepNumbers<'a> {
    pub step: u32,
    pub metrics: Option<&'a DockingMetrics>,
    pub residual: [f32; 6],
    pub action: [f32; 6],
    pub reward: f32,
}

/// A frame from the env's state after a step (or the reset).
pub(crate) fn frame(
    cfg: &DockingConfig,
    state: &SceneState,
    links: &[Isometry3<f64>; 7],
    n: StepNumbers<'_>,
) -> ReplayFrame {
    let pins = PinTips::of(&state.segment_in_base(), &cfg.scene);
    let pred = SuccessPredicate {
        position_tolerance: cfg.reward.position_tolerance_m,
        orientation_tolerance: cfg.orientation_tolerance_rad(),
    };
    let PoseError {
        position,
        angle,
        within,
    } = pred.evaluate(&state.ee_pose, &state.goal_ee_pose);
    ReplayFrame {
        step: n.step,
        time_s: state.time,
        links: links.map(|l| pose7(&l)),
        segment: pose7(&state.segment_pose),
        base: pose7(&state.base_pose),
        lateral_mm: 1e3 * pins.lateral_m,
        depth_mm: 1e3 * pins.depth_m,
        tilt_deg: angle.to_degrees(),
        position_error_mm: 1e3 * position,
        force_n: state.contact_force.norm(),
        wrist_force_n: state.wrist_wrench.force.norm(),
        wrist_torque_nm: state.wrist_wrench.torque.norm(),
        residual: n.residual,
        action: n.action,
        predicate: within,
        hold: n.metrics.map_or(0, |m| m.hold_count),
        reward: n.reward,
    }
}
