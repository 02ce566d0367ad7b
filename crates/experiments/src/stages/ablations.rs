//! The ablation sub-runs of `reproduce`: the DP on the scripted expert's clean demos
//! (`clean/`) and Resi at the paper's log-std (`resi-paper/`).

use resdock_task::OperatorKind;

use super::demos::collect_demos;
use super::dp::train_dp;
use super::ppo::train_ppo_in;
use crate::config::{ExperimentConfig, PpoStage};
use crate::error::{io_err, Result};
use crate::progress::Reporter;
use crate::rundir::{clean_run, paper_std_run, RunDir};

/// Whether `reproduce` runs the "DP on clean demos" ablation: asked for, and the run's
/// demonstrator is not already the scripted expert.
pub fn with_clean(cfg: &ExperimentConfig) -> bool {
    cfg.demos.clean_ablation && cfg.demos.operator != OperatorKind::Scripted
}

/// The "DP on clean demos" ablation's sub-run: the same pipeline config with the scripted
/// expert as demonstrator, in `clean/`.
fn clean_setup(cfg: &ExperimentConfig, run: &RunDir) -> Result<(ExperimentConfig, RunDir)> {
    let mut ccfg = cfg.clone();
    ccfg.demos.operator = OperatorKind::Scripted;
    ccfg.demos.clean_ablation = false;
    // No PPO stage runs in clean/: its seed-slot count stays 1 when the run gains slots.
    ccfg.budget.ppo_seeds = 1;
    let clean = clean_run(run);
    std::fs::create_dir_all(clean.root()).map_err(io_err(clean.root()))?;
    clean.init(&ccfg)?;
    Ok((ccfg, clean))
}

/// The clean-demos ablation's demonstrations, in `clean/`; the wall time is also recorded in
/// the main run's `timings.csv` as `clean-collect-demos`.
pub(crate) fn clean_collect(cfg: &ExperimentConfig, run: &RunDir, rep: &Reporter) -> Result<()> {
    let (ccfg, clean) = clean_setup(cfg, run)?;
    let s = collect_demos(&ccfg, &clean, rep)?;
    run.record_timing(
        "clean-collect-demos",
        &s.time,
        s.steps as f64,
        "kept control steps",
    )
}

/// The clean-demos ablation's DP, in `clean/`; recorded as `clean-train-dp`.
pub(crate) fn clean_train(cfg: &ExperimentConfig, run: &RunDir, rep: &Reporter) -> Result<()> {
    let (ccfg, clean) = clean_setup(cfg, run)?;
    let s = train_dp(&ccfg, &clean, rep)?;
    run.record_timing(
        "clean-train-dp",
        &s.time,
        s.steps as f64,
        "optimisation steps",
    )
}

/// Whether `reproduce` runs the paper-log-std ablation: asked for, and `[residual]` explores
/// at another log-std than the paper's (otherwise the row would repeat Resi's).
pub fn paper_std_ablation(cfg: &ExperimentConfig) -> bool {
    cfg.ablations.resi_paper_log_std
        && cfg.residual.log_std_init != resdock_ppo::PpoConfig::default().log_std_init
}

/// The run's config for the paper-log-std ablation: `[residual]` with the paper's log-std
/// ([`resdock_ppo::PpoConfig::default`]'s), everything else (seeds included) unchanged.
pub fn paper_std_config(cfg: &ExperimentConfig) -> ExperimentConfig {
    let mut pcfg = cfg.clone();
    pcfg.residual.log_std_init = resdock_ppo::PpoConfig::default().log_std_init;
    pcfg.ablations.resi_paper_log_std = false;
    pcfg.demos.clean_ablation = false;
    // One training seed: Table 1 evaluates the first.
    pcfg.budget.ppo_seeds = 1;
    pcfg
}

/// The paper-log-std ablation's stage: the per-step residual of [`paper_std_config`], trained
/// on the main run's DP (the same DP, the same PPO and DP-noise seeds as Resi) in
/// `resi-paper/residual/`; its wall time is also recorded in the main run's `timings.csv` as
/// `train-resi-paper`.
pub(crate) fn paper_std_stage(
    cfg: &ExperimentConfig,
    run: &RunDir,
    resume: bool,
    rep: &Reporter,
) -> Result<()> {
    let pcfg = paper_std_config(cfg);
    let sub = paper_std_run(run);
    std::fs::create_dir_all(sub.root()).map_err(io_err(sub.root()))?;
    sub.init(&pcfg)?;
    let s = train_ppo_in(&pcfg, run, &sub, PpoStage::Residual, 0, resume, rep)?;
    run.record_timing(
        "train-resi-paper",
        &s.time,
        s.env_steps_this_call as f64,
        "env steps (incl. Fig. 4 evaluations)",
    )
}
