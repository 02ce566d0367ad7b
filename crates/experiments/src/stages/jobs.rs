//! The units of work `reproduce` schedules, each one idempotent call on a run directory
//! (`resdock job --run-dir R <id>`): a finished job does nothing when run again, a killed one
//! continues from its own files, no two jobs write the same file (`timings.csv`, which they
//! all add a row to, is updated under a lock). `reproduce` itself runs these jobs in order, so
//! a sweep that runs them side by side writes what the sequential pipeline writes.

use serde::{Deserialize, Serialize};

use super::ablations::{
    clean_collect, clean_train, paper_std_ablation, paper_std_stage, with_clean,
};
use super::demos::collect_demos;
use super::dp::{dp_curve, train_dp};
use super::eval::{evaluate_policy, EvalOptions};
use super::offpolicy_files::offpolicy_slot_dir;
use super::offpolicy_train::train_offpolicy_slot;
use super::ppo::train_ppo_slot;
use crate::config::{ExperimentConfig, PpoStage};
use crate::error::{ExperimentError, Result};
use crate::policy_kind::PolicyKind;
use crate::progress::Reporter;
use crate::report::write_report;
use crate::rundir::{clean_run, paper_std_run, RunDir};
use crate::runfiles::eval::eval_complete;

/// One unit of `reproduce`'s work.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Job {
    /// Stage 0: the demonstrations.
    CollectDemos,
    /// Stage 1: the DP.
    TrainDp,
    /// The DP's Fig. 4 curve.
    DpCurve,
    /// One PPO training seed slot of a stage.
    Ppo(PpoStage, usize),
    /// One off-policy learner's training seed slot (`td3`, `sac-chunk`, `dsrl`).
    OffPolicy(PolicyKind, usize),
    /// The paper-log-std ablation's residual.
    ResiPaper,
    /// The clean-demos ablation's demonstrations.
    CleanCollectDemos,
    /// The clean-demos ablation's DP.
    CleanTrainDp,
    /// One Table 1 evaluation (slot > 0: a further training seed's final policy).
    Eval(PolicyKind, usize),
    /// The report, from everything above.
    Report,
}

/// A job as `resdock plan` prints it (one JSON line).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlannedJob {
    /// The job's id (`resdock job --run-dir R <id>`).
    pub id: String,
    /// The command line that runs it.
    pub argv: Vec<String>,
    /// The ids it waits for.
    pub depends_on: Vec<String>,
    /// The threads it is given (`--threads`).
    pub threads: usize,
    /// What it writes, relative to the run directory.
    pub writes: Vec<String>,
}

impl PlannedJob {
    /// `job` on the run directory `dir` as a plan's line: id `<prefix>/<job id>` (just the
    /// job's id without a prefix), the command `exe job --threads T --run-dir DIR <id>`, its
    /// dependencies in the same directory, and what it writes under `writes_under`.
    pub fn of(
        job: Job,
        prefix: Option<&str>,
        dir: &std::path::Path,
        cfg: &ExperimentConfig,
        exe: &str,
        threads: usize,
        writes_under: &str,
    ) -> Self {
        let name = |j: &Job| match prefix {
            Some(p) => format!("{p}/{}", j.id()),
            None => j.id(),
        };
        PlannedJob {
            id: name(&job),
            argv: vec![
                exe.to_string(),
                "job".into(),
                "--threads".into(),
                threads.to_string(),
                "--run-dir".into(),
                dir.display().to_string(),
                job.id(),
            ],
            depends_on: job.depends_on().iter().map(name).collect(),
            threads,
            writes: job
                .writes(cfg)
                .into_iter()
                .map(|w| format!("{writes_under}{w}"))
                .collect(),
        }
    }
}

impl Job {
    /// The id: `collect-demos`, `train-dp`, `dp-curve`, `ppo/<policy>/<slot>`,
    /// `train-resi-paper`, `clean-collect-demos`, `clean-train-dp`, `eval/<policy>[@<slot>]`,
    /// `report`.
    pub fn id(&self) -> String {
        match *self {
            Job::CollectDemos => "collect-demos".into(),
            Job::TrainDp => "train-dp".into(),
            Job::DpCurve => "dp-curve".into(),
            Job::Ppo(s, k) => format!("ppo/{}/{k}", PolicyKind::of_stage(s).name()),
            Job::OffPolicy(p, k) => format!("offpolicy/{}/{k}", p.name()),
            Job::ResiPaper => "train-resi-paper".into(),
            Job::CleanCollectDemos => "clean-collect-demos".into(),
            Job::CleanTrainDp => "clean-train-dp".into(),
            Job::Eval(p, 0) => format!("eval/{}", p.name()),
            Job::Eval(p, k) => format!("eval/{}@{k}", p.name()),
            Job::Report => "report".into(),
        }
    }

    /// The job of an id (the inverse of [`Job::id`]).
    pub fn parse(id: &str) -> Result<Job> {
        let bad = || ExperimentError::ConfigRange {
            key: "job".into(),
            reason: format!("`{id}` is not a job id (see `resdock plan reproduce`)"),
        };
        let policy = |s: &str| s.parse::<PolicyKind>().map_err(|_| bad());
        Ok(match id {
            "collect-demos" => Job::CollectDemos,
            "train-dp" => Job::TrainDp,
            "dp-curve" => Job::DpCurve,
            "train-resi-paper" => Job::ResiPaper,
            "clean-collect-demos" => Job::CleanCollectDemos,
            "clean-train-dp" => Job::CleanTrainDp,
            "report" => Job::Report,
            _ => {
                if let Some(rest) = id.strip_prefix("ppo/") {
                    let (p, k) = rest.split_once('/').ok_or_else(bad)?;
                    let stage = policy(p)?.stage().ok_or_else(bad)?;
                    Job::Ppo(stage, k.parse().map_err(|_| bad())?)
                } else if let Some(rest) = id.strip_prefix("offpolicy/") {
                    let (p, k) = rest.split_once('/').ok_or_else(bad)?;
                    let p = policy(p)?;
                    if !PolicyKind::OFFPOLICY.contains(&p) {
                        return Err(bad());
                    }
                    Job::OffPolicy(p, k.parse().map_err(|_| bad())?)
                } else if let Some(rest) = id.strip_prefix("eval/") {
                    match rest.split_once('@') {
                        Some((p, k)) => {
                            let k: usize = k.parse().map_err(|_| bad())?;
                            if k == 0 {
                                return Err(bad());
                            }
                            Job::Eval(policy(p)?, k)
                        }
                        None => Job::Eval(policy(rest)?, 0),
                    }
                } else {
                    return Err(bad());
                }
            }
        })
    }

    /// The jobs this one reads the results of.
    pub fn depends_on(&self) -> Vec<Job> {
        match *self {
            Job::CollectDemos | Job::CleanCollectDemos => vec![],
            Job::TrainDp => vec![Job::CollectDemos],
            Job::DpCurve | Job::ResiPaper => vec![Job::TrainDp],
            Job::Ppo(PpoStage::Scratch, _) => vec![],
            Job::Ppo(_, _) | Job::OffPolicy(_, _) => vec![Job::TrainDp],
            Job::CleanTrainDp => vec![Job::CleanCollectDemos],
            Job::Eval(p, k) => match p {
                PolicyKind::Expert => vec![],
                PolicyKind::Dp => vec![Job::TrainDp],
                PolicyKind::DpClean => vec![Job::CleanTrainDp],
                PolicyKind::ResiPaper => vec![Job::TrainDp, Job::ResiPaper],
                p if PolicyKind::OFFPOLICY.contains(&p) => vec![Job::TrainDp, Job::OffPolicy(p, k)],
                p => match p.stage() {
                    Some(PpoStage::Scratch) => vec![Job::Ppo(PpoStage::Scratch, k)],
                    Some(s) => vec![Job::TrainDp, Job::Ppo(s, k)],
                    None => vec![Job::TrainDp],
                },
            },
            Job::Report => vec![],
        }
    }

    /// What it writes (relative to the run directory; every job also adds its row to
    /// `timings.csv`).
    pub fn writes(&self, cfg: &ExperimentConfig) -> Vec<String> {
        match *self {
            Job::CollectDemos => vec!["demos/".into()],
            Job::TrainDp => vec![
                "dp/policy.safetensors".into(),
                "dp/snapshots/".into(),
                "dp/summary.json".into(),
            ],
            Job::DpCurve => vec!["dp/curve/".into(), "dp/curve.csv".into()],
            Job::Ppo(s, k) => {
                let dir = if k == 0 {
                    s.name().to_string()
                } else {
                    format!("{}/seed_{k}", s.name())
                };
                vec![format!("{dir}/")]
            }
            Job::OffPolicy(p, k) => {
                let dir = if k == 0 {
                    p.name().to_string()
                } else {
                    format!("{}/seed_{k}", p.name())
                };
                vec![format!("{dir}/")]
            }
            Job::ResiPaper => vec!["resi-paper/".into()],
            Job::CleanCollectDemos => vec!["clean/demos/".into()],
            Job::CleanTrainDp => vec!["clean/dp/".into()],
            Job::Eval(p, k) => {
                let name = Self::eval_options(k).output_name(p, cfg.eval.episodes);
                vec![format!("eval/{name}.*")]
            }
            Job::Report => vec!["report/".into()],
        }
    }

    fn eval_options(slot: usize) -> EvalOptions {
        EvalOptions {
            seed_slot: (slot > 0).then_some(slot),
            ..Default::default()
        }
    }

    /// Whether its results are complete in `run` (the file it writes last exists). The report
    /// is never complete: it is redrawn from what the run holds.
    pub fn complete(&self, cfg: &ExperimentConfig, run: &RunDir) -> bool {
        match *self {
            Job::CollectDemos => run.demo_report().exists(),
            Job::TrainDp => run.dp_summary().exists(),
            Job::DpCurve => run.dp_curve().exists(),
            Job::Ppo(s, k) => run.ppo_slot_dir(s, k).join("summary.json").exists(),
            Job::OffPolicy(p, k) => offpolicy_slot_dir(run, p, k)
                .map(|d| d.join("summary.json").exists())
                .unwrap_or(false),
            Job::ResiPaper => paper_std_run(run)
                .ppo_dir(PpoStage::Residual)
                .join("summary.json")
                .exists(),
            Job::CleanCollectDemos => clean_run(run).demo_report().exists(),
            Job::CleanTrainDp => clean_run(run).dp_summary().exists(),
            Job::Eval(p, k) => eval_complete(
                run,
                &Self::eval_options(k).output_name(p, cfg.eval.episodes),
            ),
            Job::Report => false,
        }
    }

    /// Runs it (`resume`: a partial result continues from its own files).
    pub fn run(
        &self,
        cfg: &ExperimentConfig,
        run: &RunDir,
        resume: bool,
        rep: &Reporter,
    ) -> Result<()> {
        match *self {
            Job::CollectDemos => collect_demos(cfg, run, rep).map(drop),
            Job::TrainDp => train_dp(cfg, run, rep).map(drop),
            Job::DpCurve => dp_curve(cfg, run, rep).map(drop),
            Job::Ppo(s, k) => train_ppo_slot(cfg, run, s, k, resume, rep).map(drop),
            Job::OffPolicy(p, k) => train_offpolicy_slot(cfg, run, p, k, resume, rep).map(drop),
            Job::ResiPaper => paper_std_stage(cfg, run, resume, rep),
            Job::CleanCollectDemos => clean_collect(cfg, run, rep),
            Job::CleanTrainDp => clean_train(cfg, run, rep),
            Job::Eval(p, k) => evaluate_policy(cfg, run, p, &Self::eval_options(k), rep).map(drop),
            Job::Report => write_report(run.root(), rep).map(drop),
        }
    }

    /// The name of the stage in `reproduce`'s summary (and `timings.csv`).
    pub fn stage_name(&self, cfg: &ExperimentConfig) -> String {
        match *self {
            Job::Ppo(s, k) => s.timing_name(k),
            Job::Eval(p, k) => Self::eval_options(k).timing_name(p, cfg.eval.episodes),
            _ => self.id(),
        }
    }
}

/// `reproduce`'s jobs in its order: demos, DP, DP curve, every PPO slot (Resi, C-Resi, scratch),
/// the paper-log-std and clean-demos ablations when the config asks for them, every Table 1
/// evaluation, every further slot's evaluation, the report.
pub fn reproduce_jobs(cfg: &ExperimentConfig) -> Vec<Job> {
    let mut jobs = vec![Job::CollectDemos, Job::TrainDp, Job::DpCurve];
    for stage in [PpoStage::Residual, PpoStage::Chunk, PpoStage::Scratch] {
        jobs.extend((0..cfg.budget.ppo_seeds).map(|k| Job::Ppo(stage, k)));
    }
    let (paper, clean) = (paper_std_ablation(cfg), with_clean(cfg));
    if paper {
        jobs.push(Job::ResiPaper);
    }
    if clean {
        jobs.extend([Job::CleanCollectDemos, Job::CleanTrainDp]);
    }
    for p in PolicyKind::ALL {
        // The paper's pipeline: the off-policy learners are trained on their own.
        if (p == PolicyKind::DpClean && !clean)
            || (p == PolicyKind::ResiPaper && !paper)
            || PolicyKind::OFFPOLICY.contains(&p)
        {
            continue;
        }
        jobs.push(Job::Eval(p, 0));
    }
    for slot in 1..cfg.budget.ppo_seeds {
        jobs.extend(PolicyKind::SEEDED.map(|p| Job::Eval(p, slot)));
    }
    jobs.push(Job::Report);
    jobs
}

/// The plan of `reproduce` on `run_dir` as `resdock plan` prints it: every job with the
/// command that runs it (`resdock job --threads T --run-dir R <id>`), its dependencies (the
/// report waits for all) and what it writes.
pub fn reproduce_plan(
    cfg: &ExperimentConfig,
    exe: &str,
    run_dir: &std::path::Path,
    threads: usize,
) -> Vec<PlannedJob> {
    let jobs = reproduce_jobs(cfg);
    let ids: Vec<String> = jobs.iter().map(Job::id).collect();
    jobs.iter()
        .map(|&j| {
            let mut p = PlannedJob::of(j, None, run_dir, cfg, exe, threads, "");
            // The report waits for all; a dependency the config leaves out is not planned.
            p.depends_on = if j == Job::Report {
                ids.iter().filter(|i| *i != "report").cloned().collect()
            } else {
                p.depends_on
                    .into_iter()
                    .filter(|d| ids.contains(d))
                    .collect()
            };
            p
        })
        .collect()
}

/// Runs one job on `run` unless it is complete: what `resdock job` does.
pub fn run_job(cfg: &ExperimentConfig, run: &RunDir, job: Job, rep: &Reporter) -> Result<bool> {
    if job.complete(cfg, run) {
        rep.summary(&format!("job {}: already complete", job.id()));
        return Ok(false);
    }
    for d in job.depends_on() {
        if !d.complete(cfg, run) {
            return Err(ExperimentError::ConfigRange {
                key: "job".into(),
                reason: format!("{} needs {} first", job.id(), d.id()),
            });
        }
    }
    job.run(cfg, run, true, rep)?;
    Ok(true)
}
