//! `resdock sweep --backend local PLAN`: a plan's jobs (`resdock plan`, one JSON line each) run
//! on this machine, as many at once as `--jobs`, each its own process with its own threads
//! (`--threads` in its command and `RAYON_NUM_THREADS`), a job started once every job it
//! depends on has finished. One line per finished job; a job that fails is retried, then named
//! with its log file and the command that reruns it; the jobs that wait for it do not start.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::error::{io_err, ExperimentError, Result};
use crate::progress::Reporter;
use crate::stages::PlannedJob;

/// How a sweep runs.
#[derive(Debug, Clone)]
pub struct SweepOptions {
    /// Jobs at once.
    pub jobs: usize,
    /// Tries after a job's first failure.
    pub retries: usize,
    /// Where each job's output goes (`<id with / as _>.log`).
    pub log_dir: PathBuf,
}

/// What a sweep did.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepReport {
    /// Finished jobs in the order they finished, with their wall seconds.
    pub finished: Vec<(String, f64)>,
    /// Jobs that failed after their retries.
    pub failed: Vec<String>,
    /// Jobs not started because one they wait for failed.
    pub skipped: Vec<String>,
}

/// Reads a plan: one [`PlannedJob`] per non-empty line; every dependency must name a job of
/// the plan, and no id may repeat.
pub fn read_plan(path: &Path) -> Result<Vec<PlannedJob>> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    let bad = |reason: String| ExperimentError::ConfigRange {
        key: "plan".into(),
        reason: format!("{}: {reason}", path.display()),
    };
    let mut plan: Vec<PlannedJob> = Vec::new();
    for (n, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let j: PlannedJob =
            serde_json::from_str(line).map_err(|e| bad(format!("line {}: {e}", n + 1)))?;
        if j.argv.is_empty() || j.threads == 0 {
            return Err(bad(format!(
                "line {}: a job needs a command and ≥ 1 thread",
                n + 1
            )));
        }
        plan.push(j);
    }
    let ids: BTreeSet<&str> = plan.iter().map(|j| j.id.as_str()).collect();
    if ids.len() != plan.len() {
        return Err(bad("a job id appears twice".into()));
    }
    for j in &plan {
        if let Some(d) = j.depends_on.iter().find(|d| !ids.contains(d.as_str())) {
            return Err(bad(format!(
                "{} depends on `{d}`, which is not in the plan",
                j.id
            )));
        }
    }
    Ok(plan)
}

fn log_path(dir: &Path, id: &str) -> PathBuf {
    dir.join(format!("{}.log", id.replace('/', "_")))
}

fn spawn(j: &PlannedJob, log: &Path) -> Result<Child> {
    let out = std::fs::File::create(log).map_err(io_err(log))?;
    let err = out.try_clone().map_err(io_err(log))?;
    Command::new(&j.argv[0])
        .args(&j.argv[1..])
        .env("RAYON_NUM_THREADS", j.threads.to_string())
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err)
        .spawn()
        .map_err(|e| ExperimentError::ConfigRange {
            key: "plan".into(),
            reason: format!("starting job {} ({}): {e}", j.id, j.argv[0]),
        })
}

/// Runs `plan` on this machine (see the module docs). Errors if a job failed after its
/// retries (every job that could run has run by then).
pub fn sweep_local(
    plan: &[PlannedJob],
    opts: &SweepOptions,
    rep: &Reporter,
) -> Result<SweepReport> {
    if opts.jobs == 0 {
        return Err(ExperimentError::ConfigRange {
            key: "jobs".into(),
            reason: "must be ≥ 1".into(),
        });
    }
    std::fs::create_dir_all(&opts.log_dir).map_err(io_err(&opts.log_dir))?;
    let pb = rep.bar(plan.len() as u64, "sweep");
    let mut done: BTreeSet<String> = BTreeSet::new();
    let mut dead: BTreeSet<String> = BTreeSet::new();
    let mut report = SweepReport {
        finished: Vec::new(),
        failed: Vec::new(),
        skipped: Vec::new(),
    };
    let mut pending: Vec<&PlannedJob> = plan.iter().collect();
    let mut running: Vec<(&PlannedJob, Child, Instant, usize)> = Vec::new();
    while !pending.is_empty() || !running.is_empty() {
        // Jobs whose dependency failed will never run.
        pending.retain(|j| {
            if j.depends_on.iter().any(|d| dead.contains(d)) {
                dead.insert(j.id.clone());
                report.skipped.push(j.id.clone());
                false
            } else {
                true
            }
        });
        while running.len() < opts.jobs {
            let Some(k) = pending
                .iter()
                .position(|j| j.depends_on.iter().all(|d| done.contains(d)))
            else {
                break;
            };
            let j = pending.remove(k);
            let child = spawn(j, &log_path(&opts.log_dir, &j.id))?;
            running.push((j, child, Instant::now(), 0));
        }
        if running.is_empty() && !pending.is_empty() {
            // Nothing runs and nothing can start: a dependency cycle.
            return Err(ExperimentError::ConfigRange {
                key: "plan".into(),
                reason: format!(
                    "jobs wait on each other: {}",
                    pending
                        .iter()
                        .map(|j| j.id.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            });
        }
        std::thread::sleep(Duration::from_millis(50));
        let mut k = 0;
        while k < running.len() {
            let status = running[k]
                .1
                .try_wait()
                .map_err(|e| ExperimentError::ConfigRange {
                    key: "plan".into(),
                    reason: format!("waiting for job {}: {e}", running[k].0.id),
                })?;
            let Some(status) = status else {
                k += 1;
                continue;
            };
            let (j, _, t0, tries) = running.remove(k);
            let secs = t0.elapsed().as_secs_f64();
            let log = log_path(&opts.log_dir, &j.id);
            if status.success() {
                pb.inc(1);
                pb.suspend(|| {
                    rep.summary(&format!(
                        "sweep: {} done in {secs:.1} s on this machine",
                        j.id
                    ))
                });
                done.insert(j.id.clone());
                report.finished.push((j.id.clone(), secs));
            } else if tries < opts.retries {
                pb.suspend(|| {
                    rep.summary(&format!(
                        "sweep: {} failed ({status}), retrying ({}/{}); log {}",
                        j.id,
                        tries + 1,
                        opts.retries,
                        log.display()
                    ))
                });
                let child = spawn(j, &log)?;
                running.push((j, child, Instant::now(), tries + 1));
            } else {
                pb.inc(1);
                pb.suspend(|| {
                    rep.summary(&format!(
                        "sweep: {} FAILED ({status}) after {} tries; log {}; rerun: {}",
                        j.id,
                        tries + 1,
                        log.display(),
                        j.argv.join(" ")
                    ))
                });
                dead.insert(j.id.clone());
                report.failed.push(j.id.clone());
            }
        }
    }
    pb.finish_and_clear();
    if !report.failed.is_empty() {
        return Err(ExperimentError::ConfigRange {
            key: "sweep".into(),
            reason: format!(
                "{} job(s) failed ({}); {} not started; logs in {}",
                report.failed.len(),
                report.failed.join(", "),
                report.skipped.len(),
                opts.log_dir.display()
            ),
        });
    }
    Ok(report)
}
