//! The task's use of the kinematics layer's DLS solver: full solves for reset poses and a few
//! DLS steps per control step for tracking the commanded tool pose.

use nalgebra::Isometry3;
use resdock_kinematics::{DlsSolver, IkSolver, SerialChain};

use crate::Result;

/// Joint configuration reaching `target` exactly (DLS solve from `seed`).
pub(crate) fn solve_pose(
    solver: &mut DlsSolver,
    chain: &SerialChain,
    seed: &[f64; 6],
    target: &Isometry3<f64>,
) -> Result<[f64; 6]> {
    let mut q = *seed;
    solver.solve_in_place(chain, target, &mut q)?;
    Ok(q)
}

/// Moves the joint targets `q` by `iterations` DLS steps toward `target`. The steps keep `q`
/// within the joint limits (the solver's joint-limit handling).
pub(crate) fn track_pose(
    solver: &mut DlsSolver,
    chain: &SerialChain,
    q: &mut [f64; 6],
    target: &Isometry3<f64>,
    iterations: u32,
) -> Result<()> {
    let mut next = *q;
    for _ in 0..iterations {
        solver.dls_step(chain, q, target, &mut next)?;
        *q = next;
    }
    Ok(())
}
