//! Test helpers: IK through the kinematics layer's DLS solver, and scripted insertions.

use nalgebra::{Isometry3, Vector3};
use resdock_kinematics::{kr210_model, DlsOptions, DlsSolver, IkSolver, SerialChain};

use crate::{DockingScene, ResetSpec, SceneConfig, SceneState};

/// The kinematics layer's DLS IK from `seed`; panics (test helper) if it does not converge.
pub fn ik(chain: &SerialChain, seed: &[f64; 6], target: &Isometry3<f64>) -> [f64; 6] {
    let mut q = *seed;
    DlsSolver::new(DlsOptions {
        position_tolerance: 1e-9,
        rotation_tolerance: 1e-9,
        ..Default::default()
    })
    .solve_in_place(chain, target, &mut q)
    .unwrap_or_else(|e| panic!("IK failed for {target:?}: {e}"));
    q
}

/// A seed in the down-pointing wrist branch used by all tests.
pub const DOWN_SEED: [f64; 6] = [0.0, -1.2, 1.0, 0.0, 1.7, 0.0];

/// A scene with `config`, plus its chain.
pub fn scene(config: SceneConfig) -> DockingScene {
    DockingScene::new(&kr210_model().expect("model"), config).expect("scene")
}

/// Tool pose `height` metres back along the insertion axis from the goal, shifted by
/// `lateral` (m, in the base frame's x/y).
pub fn approach_pose(state: &SceneState, height: f64, lateral: Vector3<f64>) -> Isometry3<f64> {
    let b = state.base_pose;
    let shift = b.rotation * Vector3::new(lateral.x, lateral.y, -height);
    Isometry3::from_parts(
        (state.goal_ee_pose.translation.vector + shift).into(),
        state.goal_ee_pose.rotation,
    )
}

/// Result of a scripted straight-line insertion.
pub struct Insertion {
    /// State at the end.
    pub last: SceneState,
    /// Largest penetration seen (m).
    pub max_penetration: f64,
    /// Largest contact force magnitude seen (N).
    pub max_force: f64,
}

/// Resets at `start_height` above the seat (with `lateral` offset), then moves the joint targets
/// along the insertion axis at `speed` (m/s) to `end_depth` metres past the seat (negative:
/// stops short), then holds for `hold` seconds.
pub fn insert(
    scene: &mut DockingScene,
    base_offset: Isometry3<f64>,
    lateral: Vector3<f64>,
    start_height: f64,
    end_depth: f64,
    speed: f64,
    hold: f64,
) -> Insertion {
    scene
        .reset(&ResetSpec {
            q: crate::testutil::DOWN_SEED,
            base_offset,
        })
        .expect("reset");
    let s0 = scene.state();
    let chain = scene.chain().clone();
    let start = ik(
        &chain,
        &DOWN_SEED,
        &approach_pose(&s0, start_height, lateral),
    );
    scene
        .reset(&ResetSpec {
            q: start,
            base_offset,
        })
        .expect("reset");
    let mut q = start;
    let travel = start_height + end_depth;
    let steps = (travel / speed / crate::SUBSTEP_DT).ceil() as usize;
    let hold_steps = (hold / crate::SUBSTEP_DT).ceil() as usize;
    let mut out = Insertion {
        last: scene.state(),
        max_penetration: 0.0,
        max_force: 0.0,
    };
    for k in 0..steps + hold_steps {
        if k < steps && k % 12 == 0 {
            // A new target every 10 Hz control period, as the task layer will do.
            let h = start_height - travel * ((k + 12).min(steps) as f64 / steps as f64);
            q = ik(&chain, &q, &approach_pose(&s0, h, lateral));
            scene.set_joint_targets(&q).expect("targets within limits");
        }
        scene.step().expect("no fault");
        let s = scene.state();
        out.max_penetration = out.max_penetration.max(s.max_penetration);
        out.max_force = out.max_force.max(s.contact_force.norm());
        out.last = s;
    }
    out
}
