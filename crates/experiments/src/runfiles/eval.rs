//! `eval/<policy>.csv`: one row per evaluated episode, written by the `eval` stage and read
//! back by the report, the study and a resumed run.

use std::path::Path;

use resdock_ppo::{EpisodeOutcome, EvalReport};
use resdock_task::{EpisodeForces, FailureClass};

use super::csv::{csv_err, has_column, num, read_csv};
use crate::error::Result;
use crate::rundir::RunDir;

/// The eval CSV of a report: `seed,success,steps,return,failure`, one row per episode (every
/// number as Rust prints it, which reads back exactly), then the episode's loads
/// ([`EpisodeForces::NAMES`]: `peak_contact_force_n,…,mean_seated_force_n`) when any episode
/// measured them (empty where one did not; `NaN` for the seated loads of an episode never
/// seated).
pub(crate) fn eval_csv_text(report: &EvalReport) -> String {
    let forces = report.episodes.iter().any(|e| !e.measures.is_empty());
    let mut csv = String::from("seed,success,steps,return,failure");
    if forces {
        for n in EpisodeForces::NAMES {
            csv.push(',');
            csv.push_str(n);
        }
    }
    csv.push('\n');
    for e in &report.episodes {
        csv.push_str(&format!(
            "{},{},{},{},{}",
            e.seed,
            e.success as u8,
            e.steps,
            e.episode_return,
            e.label.as_deref().unwrap_or("")
        ));
        if forces {
            for n in EpisodeForces::NAMES {
                csv.push(',');
                if let Some(v) = e.measures.get(n) {
                    csv.push_str(&v.to_string());
                }
            }
        }
        csv.push('\n');
    }
    csv
}

/// Reads an `eval/<policy>.csv` (`seed,success,steps,return[,failure]`) back into a report.
///
/// `failure` (each failed episode's [`FailureClass`] name, empty on success) becomes the
/// episodes' `label`; evaluations written before it existed have no such column, and their
/// episodes no label. With the column, a failed episode without a known class, or a successful
/// one with a class, is an error. The load columns ([`EpisodeForces::NAMES`]), where present,
/// become the episodes' `measures` (an empty field: not measured).
pub fn read_eval_csv(path: &Path) -> Result<EvalReport> {
    let with_failure = has_column(path, "failure")?;
    let mut cols: Vec<&str> = if with_failure {
        vec!["seed", "success", "steps", "return", "failure"]
    } else {
        vec!["seed", "success", "steps", "return"]
    };
    let base = cols.len();
    for n in EpisodeForces::NAMES {
        if has_column(path, n)? {
            cols.push(n);
        }
    }
    let rows = read_csv(path, &cols)?;
    let mut eps = Vec::new();
    for (i, r) in rows.iter().enumerate() {
        let success = match r[1].as_str() {
            "1" | "true" => true,
            "0" | "false" => false,
            s => return Err(csv_err(path, i + 2, format!("success `{s}` is not 0/1"))),
        };
        let label = match with_failure.then(|| r[4].trim()) {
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
        let mut measures = std::collections::BTreeMap::new();
        for (name, field) in cols[base..].iter().zip(&r[base..]) {
            if !field.trim().is_empty() {
                measures.insert(name.to_string(), num(path, i + 2, field.trim())?);
            }
        }
        eps.push(EpisodeOutcome {
            seed: num(path, i + 2, &r[0])?,
            success,
            steps: num(path, i + 2, &r[2])?,
            episode_return: num(path, i + 2, &r[3])?,
            label,
            measures,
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
