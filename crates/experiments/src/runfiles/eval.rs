//! `eval/<policy>.csv`: one row per evaluated episode, written by the `eval` stage and read
//! back by the report, the study and a resumed run.

use std::path::Path;

use resdock_ppo::{EpisodeOutcome, EvalReport};
use resdock_task::FailureClass;

use super::csv::{csv_err, has_column, num, read_csv};
use crate::error::Result;
use crate::rundir::RunDir;

/// The eval CSV of a report: `seed,success,steps,return,failure`, one row per episode (every
/// number as Rust prints it, which reads back exactly).
pub(crate) fn eval_csv_text(report: &EvalReport) -> String {
    let mut csv = String::from("seed,success,steps,return,failure\n");
    for e in &report.episodes {
        csv.push_str(&format!(
            "{},{},{},{},{}\n",
            e.seed,
            e.success as u8,
            e.steps,
            e.episode_return,
            e.label.as_deref().unwrap_or("")
        ));
    }
    csv
}

/// Reads an `eval/<policy>.csv` (`seed,success,steps,return[,failure]`) back into a report.
///
/// `failure` (each failed episode's [`FailureClass`] name, empty on success) becomes the
/// episodes' `label`; evaluations written before it existed have no such column, and their
/// episodes no label. With the column, a failed episode without a known class, or a successful
/// one with a class, is an error.
pub fn read_eval_csv(path: &Path) -> Result<EvalReport> {
    let with_failure = has_column(path, "failure")?;
    let cols: &[&str] = if with_failure {
        &["seed", "success", "steps", "return", "failure"]
    } else {
        &["seed", "success", "steps", "return"]
    };
    let rows = read_csv(path, cols)?;
    let mut eps = Vec::new();
    for (i, r) in rows.iter().enumerate() {
        let success = match r[1].as_str() {
            "1" | "true" => true,
            "0" | "false" => false,
            s => return Err(csv_err(path, i + 2, format!("success `{s}` is not 0/1"))),
        };
        let label = match r.get(4).map(|f| f.trim()) {
            None => None,
            Some("") if success => None,
            Some("") => {
                return Err(csv_err(
                    path,
                    i + 2,
                    "a failed episode without a failure class",
                ))
            }
            Some(f) if success => {
                return Err(csv_err(
                    path,
                    i + 2,
                    format!("a successful episode with failure class `{f}`"),
                ))
            }
            Some(f) => match FailureClass::from_name(f) {
                Some(c) => Some(c.name().to_string()),
                None => {
                    return Err(csv_err(
                        path,
                        i + 2,
                        format!(
                            "`{f}` is not a failure class ({})",
                            FailureClass::ALL.map(FailureClass::name).join(", ")
                        ),
                    ))
                }
            },
        };
        eps.push(EpisodeOutcome {
            seed: num(path, i + 2, &r[0])?,
            success,
            steps: num(path, i + 2, &r[2])?,
            episode_return: num(path, i + 2, &r[3])?,
            label,
        });
    }
    if eps.is_empty() {
        return Err(csv_err(path, 2, "no episodes"));
    }
    Ok(EvalReport::from_episodes(eps))
}

/// Whether the evaluation `eval/<out>` is complete: its CSV and, written last, its JSON exist.
pub(crate) fn eval_complete(run: &RunDir, out: &str) -> bool {
    run.eval_csv(out).exists() && run.eval_dir().join(format!("{out}.json")).exists()
}
