//! `reproduce`: the whole pipeline, stage by stage, resumable, with its two ablation sub-runs
//! (the DP on the scripted expert's clean demos, Resi at the paper's log-std).

use std::path::PathBuf;
use std::time::Instant;

use resdock_ppo::EvalReport;

use super::jobs::{reproduce_jobs, Job};
use crate::config::ExperimentConfig;
use crate::error::{ExperimentError, Result};
use crate::policy_kind::PolicyKind;
use crate::progress::Reporter;
use crate::report::{write_report, ReportSummary};
use crate::rundir::RunDir;
use crate::runfiles::eval::read_eval_csv;

/// What `reproduce` did.
#[derive(Debug, Clone)]
pub struct ReproduceSummary {
    /// The run directory.
    pub run: PathBuf,
    /// Stages run (skipped ones, already complete in a resumed run, are not listed).
    pub stages_run: Vec<String>,
    /// The Table 1 evaluations.
    pub evals: Vec<(PolicyKind, EvalReport)>,
    /// The report.
    pub report: ReportSummary,
    /// Wall seconds.
    pub seconds: f64,
}

/// The whole pipeline: demos → DP → Resi, C-Resi, scratch → Table 1 evaluations of every
/// policy → report. With `resume`, a stage whose completion marker exists (the file it writes
/// last: `demos/report.json`, `dp/summary.json`, `dp/curve.csv`, `<stage>/summary.json`,
/// `eval/<policy>.json`) is skipped, and an interrupted one continues where it was: the DP
/// training from its per-epoch state, the DP curve snapshot by snapshot, a PPO stage from its
/// latest checkpoint; collecting demos and an evaluation start again (both deterministic).
/// Whatever the instant the earlier process was killed at, the results are bit-identical to an
/// uninterrupted run's (`docs/RELIABILITY.md`, "Crash and resume").
pub fn reproduce(
    cfg: &ExperimentConfig,
    run: &RunDir,
    resume: bool,
    rep: &Reporter,
) -> Result<ReproduceSummary> {
    let t0 = Instant::now();
    run.init(cfg)?;
    if resume {
        // Temp files of writes that a kill cut short (never read: the renames did not happen).
        resdock_env::remove_stale_temps(run.root()).map_err(|e| ExperimentError::Io {
            path: e.path,
            source: e.source,
        })?;
    }
    let mut stages_run = Vec::new();
    let mut evals = Vec::new();
    for job in reproduce_jobs(cfg) {
        if job == Job::Report {
            break;
        }
        if !(resume && job.complete(cfg, run)) {
            job.run(cfg, run, resume, rep)?;
            stages_run.push(job.stage_name(cfg));
        }
        if let Job::Eval(p, 0) = job {
            evals.push((p, read_eval_csv(&run.eval_csv(p.name()))?));
        }
    }
    let report = write_report(run.root(), rep)?;
    let seconds = t0.elapsed().as_secs_f64();
    let peak = crate::rundir::peak_rss_mib()
        .map(|m| format!(", peak memory {m:.0} MiB"))
        .unwrap_or_default();
    rep.summary(&format!(
        "reproduce: {} stages in {:.1} s{peak} → {}",
        stages_run.len(),
        seconds,
        run.root().display()
    ));
    Ok(ReproduceSummary {
        run: run.root().to_path_buf(),
        stages_run,
        evals,
        report,
        seconds,
    })
}
