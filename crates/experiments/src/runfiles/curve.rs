//! Success curves: a PPO stage's Fig. 4 points (`<stage>/eval.csv`, written by resdock-ppo) and
//! the DP's success against training epochs (`dp/curve.csv`, written by the `dp-curve` stage).

use std::path::Path;

use resdock_ppo::EvalReport;

use super::csv::{num, read_csv};
use crate::error::Result;

/// One point of a Fig. 4 curve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurvePoint {
    /// Env steps when evaluated.
    pub env_steps: f64,
    /// Success rate.
    pub success: f64,
    /// Wilson 95 % interval.
    pub ci: (f64, f64),
}

/// The episodes per point of a Fig. 4 curve (`eval.csv`'s `episodes` column, the largest: every
/// point uses the config's `eval.curve_episodes`).
pub(crate) fn curve_episodes(path: &Path) -> Result<usize> {
    let rows = read_csv(path, &["episodes"])?;
    rows.iter()
        .enumerate()
        .map(|(i, r)| num::<usize>(path, i + 2, &r[0]))
        .try_fold(0, |m, n| n.map(|n| m.max(n)))
}

/// Reads a PPO stage's `eval.csv` (the Fig. 4 curve).
pub fn read_curve_csv(path: &Path) -> Result<Vec<CurvePoint>> {
    read_points(path, "env_steps")
}

/// Reads `dp/curve.csv` (the DP's success against training epochs) as curve points whose x
/// value (`env_steps`) is the epoch count.
pub fn read_dp_curve_csv(path: &Path) -> Result<Vec<CurvePoint>> {
    read_points(path, "epochs")
}

/// A curve file's points: `x` (the column named `x_column`), success and its interval.
fn read_points(path: &Path, x_column: &str) -> Result<Vec<CurvePoint>> {
    let rows = read_csv(path, &[x_column, "success_rate", "ci_low", "ci_high"])?;
    rows.iter()
        .enumerate()
        .map(|(i, r)| {
            Ok(CurvePoint {
                env_steps: num(path, i + 2, &r[0])?,
                success: num(path, i + 2, &r[1])?,
                ci: (num(path, i + 2, &r[2])?, num(path, i + 2, &r[3])?),
            })
        })
        .collect()
}

/// The header line of `dp/curve.csv`.
pub(crate) fn dp_curve_header() -> String {
    String::from("epochs,success_rate,ci_low,ci_high,avg_steps,avg_steps_success,episodes\n")
}

/// One row of `dp/curve.csv`: the evaluation of the snapshot taken after `epochs` epochs (every
/// number as Rust prints it, which reads back exactly).
pub(crate) fn dp_curve_row(epochs: usize, r: &EvalReport) -> String {
    format!(
        "{epochs},{},{},{},{},{},{}\n",
        r.success_rate,
        r.success_ci95.0,
        r.success_ci95.1,
        r.mean_steps_all,
        r.mean_steps_success,
        r.episodes.len()
    )
}
