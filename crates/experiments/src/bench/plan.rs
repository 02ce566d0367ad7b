//! `resdock bench --plan`: the benchmark as jobs for `resdock sweep` (or Ray, or Slurm). Each
//! regime's units are `reproduce`'s jobs on that regime's run directory (demos, DP, the DP's
//! evaluation, every learner's seed slots and their evaluations, scratch on its scene's home),
//! then one `bench --resume` that, with everything complete, only draws the tables.

use std::collections::BTreeSet;

use super::layout::{regime_config, regime_run, scratch_home, BenchOptions};
use super::regimes::{Regime, REGIMES};
use crate::config::{ExperimentConfig, PpoStage};
use crate::error::{io_err, Result};
use crate::policy_kind::PolicyKind;
use crate::rundir::RunDir;
use crate::stages::{Job, PlannedJob};

/// One unit of a regime's work: a job on a run directory with that directory's config.
pub(crate) struct RegimeJob {
    /// The directory's name under `bench/` (the regime's, or `default` for a shared scratch).
    pub name: String,
    /// The run directory.
    pub dir: RunDir,
    /// Its config.
    pub cfg: ExperimentConfig,
    /// The job.
    pub job: Job,
}

/// A regime's jobs in the order `bench` runs them: demos, DP, the DP's evaluation, every
/// learner's seed slots each followed by its evaluation, then PPO from scratch and its
/// evaluation on the regime's scene home. Writes each directory's config first.
pub(crate) fn regime_jobs(run: &RunDir, r: &Regime, opts: &BenchOptions) -> Result<Vec<RegimeJob>> {
    let cfg = regime_config(r, opts)?;
    let dir = regime_run(run, r.name);
    std::fs::create_dir_all(dir.root()).map_err(io_err(dir.root()))?;
    dir.init(&cfg)?;
    let mut jobs = vec![
        Job::CollectDemos,
        Job::TrainDp,
        Job::Eval(PolicyKind::Dp, 0),
    ];
    for &p in &opts.learners {
        for slot in 0..opts.seeds {
            jobs.push(match p.stage() {
                Some(stage) => Job::Ppo(stage, slot),
                None => Job::OffPolicy(p, slot),
            });
            jobs.push(Job::Eval(p, slot));
        }
    }
    let mut out: Vec<RegimeJob> = jobs
        .into_iter()
        .map(|job| RegimeJob {
            name: r.name.to_string(),
            dir: dir.clone(),
            cfg: cfg.clone(),
            job,
        })
        .collect();
    let home = scratch_home(run, r);
    let (home_name, home_cfg) = if home.root() == dir.root() {
        (r.name.to_string(), cfg)
    } else {
        let c = regime_config(&REGIMES[0], opts)?;
        std::fs::create_dir_all(home.root()).map_err(io_err(home.root()))?;
        home.init(&c)?;
        (REGIMES[0].name.to_string(), c)
    };
    for job in [
        Job::Ppo(PpoStage::Scratch, 0),
        Job::Eval(PolicyKind::Scratch, 0),
    ] {
        out.push(RegimeJob {
            name: home_name.clone(),
            dir: home.clone(),
            cfg: home_cfg.clone(),
            job,
        });
    }
    Ok(out)
}

/// The benchmark on `run` as jobs calling `exe` with `threads` threads each; the run's options
/// and every regime directory's config are written first, as `bench` writes them.
pub fn bench_plan(
    run: &RunDir,
    opts: &BenchOptions,
    exe: &str,
    threads: usize,
) -> Result<Vec<PlannedJob>> {
    for r in &opts.regimes {
        regime_config(r, opts)?;
    }
    opts.save(run)?;
    let root = std::fs::canonicalize(run.root()).map_err(io_err(run.root()))?;
    let mut out: Vec<PlannedJob> = Vec::new();
    let mut seen = BTreeSet::new();
    for r in &opts.regimes {
        for rj in regime_jobs(run, r, opts)? {
            let id = format!("{}/{}", rj.name, rj.job.id());
            if !seen.insert(id.clone()) {
                continue;
            }
            let dir = root.join("bench").join(&rj.name);
            out.push(PlannedJob::of(
                rj.job,
                Some(&rj.name),
                &dir,
                &rj.cfg,
                exe,
                threads,
                &format!("bench/{}/", rj.name),
            ));
        }
    }
    let all: Vec<String> = out.iter().map(|j| j.id.clone()).collect();
    out.push(PlannedJob {
        id: "tables".into(),
        argv: vec![
            exe.to_string(),
            "--threads".into(),
            threads.to_string(),
            "bench".into(),
            "--resume".into(),
            root.display().to_string(),
        ],
        depends_on: all,
        threads,
        writes: vec![
            "bench/summary.csv".into(),
            "bench/summary.md".into(),
            "bench/fig4_*".into(),
        ],
    });
    Ok(out)
}
