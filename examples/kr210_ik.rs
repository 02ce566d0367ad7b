//! Inverse kinematics of the project's KR 210 R2700-2 (damped least squares).
//!
//! ```text
//! cargo run --release --example kr210_ik -- 1.6 0.2 1.8 0.7071067811865476 0 0.7071067811865476 0
//! {"q":[..],"iterations":n,"position_error":e,"rotation_error":e}
//! ```
//! Target: `tool0` position (m) and unit quaternion `qw qx qy qz` in `base_link`. Optional
//! `--seed q1 .. q6` (rad; default the home pose). Exits non-zero with a message on failure.

use anyhow::{bail, Context, Result};
use clap::Parser;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use resdock::kinematics::{kr210, DlsOptions, DlsSolver, IkSolver, KR210_HOME};

/// Solves for joint angles that put tool0 at the given pose; prints one JSON line.
#[derive(Parser, Debug)]
#[command(allow_negative_numbers = true)]
struct Args {
    /// Target `x y z qw qx qy qz` (m, unit quaternion).
    #[arg(num_args = 7, required = true)]
    pose: Vec<f64>,
    /// Seed joint angles q1..q6 (rad), within the joint limits.
    #[arg(long, num_args = 6)]
    seed: Option<Vec<f64>>,
    /// Iteration cap.
    #[arg(long, default_value_t = 1000)]
    max_iterations: usize,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let p = &args.pose;
    let quat = Quaternion::new(p[3], p[4], p[5], p[6]);
    let norm = quat.norm();
    // Written so that a NaN norm (a NaN component) is rejected too.
    let unit = (norm - 1.0).abs() <= 1e-6;
    if !unit {
        bail!("the target quaternion must have unit norm (got |q| = {norm})");
    }
    let target = Isometry3::from_parts(
        Translation3::new(p[0], p[1], p[2]),
        UnitQuaternion::new_unchecked(quat / norm),
    );
    let seed = args.seed.unwrap_or_else(|| KR210_HOME.to_vec());
    let chain = kr210()?;
    let mut solver = DlsSolver::new(DlsOptions {
        max_iterations: args.max_iterations,
        ..DlsOptions::default()
    });
    let sol = solver
        .solve(&chain, &seed, &target)
        .context("inverse kinematics failed")?;
    let out = serde_json::json!({
        "q": sol.q,
        "iterations": sol.iterations,
        "position_error": sol.position_error,
        "rotation_error": sol.rotation_error,
    });
    println!("{out}");
    Ok(())
}
