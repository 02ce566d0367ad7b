//! The success predicate (paper eq. 6) and the rewards built on it (eq. 7 and a dense variant).

use nalgebra::Isometry3;

/// The per-step success predicate
/// `C = (‖p_ee − p_goal‖ < ε_p) ∧ (∠(R_ee, R_goal) < ε_q)` (paper eq. 6).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SuccessPredicate {
    /// ε_p (m).
    pub position_tolerance: f64,
    /// ε_q (rad).
    pub orientation_tolerance: f64,
}

/// The errors the predicate looked at, and its verdict.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PoseError {
    /// ‖p_ee − p_goal‖ (m).
    pub position: f64,
    /// ∠(R_ee, R_goal) (rad), in [0, π].
    pub angle: f64,
    /// Whether both are strictly inside their tolerances.
    pub within: bool,
}

impl SuccessPredicate {
    /// Evaluates the predicate for an end-effector pose and a goal pose (same frame).
    pub fn evaluate(&self, ee: &Isometry3<f64>, goal: &Isometry3<f64>) -> PoseError {
        let position = (ee.translation.vector - goal.translation.vector).norm();
        let angle = ee.rotation.angle_to(&goal.rotation);
        PoseError {
            position,
            angle,
            within: position < self.position_tolerance && angle < self.orientation_tolerance,
        }
    }
}

/// What a reward says about one control step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RewardOutcome {
    /// The reward for the step.
    pub reward: f32,
    /// The task is accomplished: the episode terminates.
    pub success: bool,
    /// Consecutive steps (including this one) on which the predicate held.
    pub hold_count: u32,
    /// The predicate's view of the step.
    pub error: PoseError,
}

/// A reward over the end-effector and goal poses, with the episode's memory (hold count).
///
/// Small so that ablations can swap it: the paper's [`ActionHoldReward`], a [`DenseReward`]
/// for comparison, or `ActionHoldReward` with `hold_steps = 1` for "no hold requirement".
pub trait Reward: Send {
    /// Forgets the episode (called on reset).
    fn reset(&mut self);
    /// Scores the pose reached after a control step.
    fn step(&mut self, ee: &Isometry3<f64>, goal: &Isometry3<f64>) -> RewardOutcome;
}

/// The action-hold sparse reward (paper eq. 7): 1 on the step at which the success predicate
/// has held for `K_hold` consecutive control steps (the episode then terminates), 0 otherwise.
/// Leaving the tolerance resets the count.
#[derive(Debug, Clone, PartialEq)]
pub struct ActionHoldReward {
    predicate: SuccessPredicate,
    hold_steps: u32,
    count: u32,
}

impl ActionHoldReward {
    /// A reward with the given predicate and `K_hold ≥ 1`.
    pub fn new(predicate: SuccessPredicate, hold_steps: u32) -> Self {
        Self {
            predicate,
            hold_steps: hold_steps.max(1),
            count: 0,
        }
    }

    /// The current hold count.
    pub fn hold_count(&self) -> u32 {
        self.count
    }
}

impl Reward for ActionHoldReward {
    fn reset(&mut self) {
        self.count = 0;
    }

    fn step(&mut self, ee: &Isometry3<f64>, goal: &Isometry3<f64>) -> RewardOutcome {
        let error = self.predicate.evaluate(ee, goal);
        self.count = if error.within { self.count + 1 } else { 0 };
        let success = self.count >= self.hold_steps;
        RewardOutcome {
            reward: if success { 1.0 } else { 0.0 },
            success,
            hold_count: self.count,
            error,
        }
    }
}

/// A dense shaped reward for comparison with the sparse one: `−(d_p/s_p + d_q/s_q)/T` per
/// step plus 1 on the action-hold success (which still terminates). `s_p = 0.1 m`,
/// `s_q = 0.1 rad`, `T = 100`, so that a whole failed episode costs about as much as one success.
#[derive(Debug, Clone, PartialEq)]
pub struct DenseReward {
    hold: ActionHoldReward,
}

impl DenseReward {
    /// A dense reward whose success bonus and termination follow `hold`.
    pub fn new(hold: ActionHoldReward) -> Self {
        Self { hold }
    }
}

impl Reward for DenseReward {
    fn reset(&mut self) {
        self.hold.reset();
    }

    fn step(&mut self, ee: &Isometry3<f64>, goal: &Isometry3<f64>) -> RewardOutcome {
        let mut out = self.hold.step(ee, goal);
        let shaped = -(out.error.position / 0.1 + out.error.angle / 0.1) / 100.0;
        out.reward += shaped as f32;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};
    use proptest::prelude::*;

    fn pred() -> SuccessPredicate {
        SuccessPredicate {
            position_tolerance: 0.002,
            orientation_tolerance: 0.5f64.to_radians(),
        }
    }

    fn pose(dx: f64, ang: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(1.0 + dx, 0.2, 1.5),
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), ang),
        )
    }

    /// Law (eq. 7): K−1 steps inside give 0, the K-th gives 1 and success; leaving resets the count.
    #[test]
    fn hold_reward_pays_on_the_k_th_step_and_resets_on_exit() {
        let goal = pose(0.0, 0.0);
        let mut r = ActionHoldReward::new(pred(), 10);
        for k in 1..10 {
            let o = r.step(&pose(0.001, 0.0), &goal);
            assert_eq!((o.reward, o.success, o.hold_count), (0.0, false, k));
        }
        // Leave the tolerance once: the count restarts.
        assert_eq!(r.step(&pose(0.003, 0.0), &goal).hold_count, 0);
        for _ in 0..9 {
            assert!(!r.step(&pose(0.0, 0.001), &goal).success);
        }
        let o = r.step(&pose(0.0, 0.001), &goal);
        assert_eq!((o.reward, o.success, o.hold_count), (1.0, true, 10));
    }

    proptest! {
        /// Law (eq. 6): the predicate holds exactly when both errors are below their tolerances.
        #[test]
        fn predicate_matches_its_definition(dx in -0.004f64..0.004, ang in -0.02f64..0.02) {
            let e = pred().evaluate(&pose(dx, ang), &pose(0.0, 0.0));
            prop_assert!((e.position - dx.abs()).abs() < 1e-12);
            prop_assert!((e.angle - ang.abs()).abs() < 1e-9);
            prop_assert_eq!(e.within, dx.abs() < 0.002 && ang.abs() < 0.5f64.to_radians());
        }

        /// Law: the dense reward never exceeds the sparse one and agrees on success.
        #[test]
        fn dense_is_sparse_minus_a_distance_cost(dx in -0.01f64..0.01) {
            let goal = pose(0.0, 0.0);
            let mut s = ActionHoldReward::new(pred(), 1);
            let mut d = DenseReward::new(ActionHoldReward::new(pred(), 1));
            let (a, b) = (s.step(&pose(dx, 0.0), &goal), d.step(&pose(dx, 0.0), &goal));
            prop_assert_eq!(a.success, b.success);
            prop_assert!(b.reward <= a.reward);
        }
    }
}
