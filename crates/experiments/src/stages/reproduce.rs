//! `reproduce`: the whole pipeline, stage by stage, resumable, with its two ablation sub-runs
//! (the DP on the scripted expert's clean demos, Resi at the paper's log-std).

use std::path::PathBuf;
use std::time::Instant;

use resdock_ppo::EvalReport;
use resdock_task::OperatorKind;

use super::demos::collect_demos;
use super::dp::{dp_curve, train_dp};
use super::eval::{evaluate_policy, EvalOptions};
use super::ppo::{train_ppo_in, train_ppo_slot};
use crate::config::{ExperimentConfig, PpoStage};
use crate::error::{io_err, ExperimentError, Result};
use crate::policy_kind::PolicyKind;
use crate::progress::Reporter;
use crate::report::{write_report, ReportSummary};
use crate::rundir::{clean_run, paper_std_run, RunDir};
use crate::runfiles::eval::{eval_complete, read_eval_csv};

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
    if !(resume && run.demo_report().exists()) {
        collect_demos(cfg, run, rep)?;
        stages_run.push("collect-demos".to_string());
    }
    if !(resume && run.dp_summary().exists()) {
        train_dp(cfg, run, rep)?;
        stages_run.push("train-dp".to_string());
    }
    if !(resume && run.dp_curve().exists()) {
        dp_curve(cfg, run, rep)?;
        stages_run.push("dp-curve".to_string());
    }
    for stage in [PpoStage::Residual, PpoStage::Chunk, PpoStage::Scratch] {
        for slot in 0..cfg.budget.ppo_seeds {
            if !(resume && run.ppo_slot_dir(stage, slot).join("summary.json").exists()) {
                train_ppo_slot(cfg, run, stage, slot, resume, rep)?;
                stages_run.push(stage.timing_name(slot));
            }
        }
    }
    let with_paper_std = paper_std_ablation(cfg);
    if with_paper_std {
        stages_run.extend(paper_std_stages(cfg, run, resume, rep)?);
    }
    let with_clean = cfg.demos.clean_ablation && cfg.demos.operator != OperatorKind::Scripted;
    if with_clean {
        stages_run.extend(clean_stages(cfg, run, resume, rep)?);
    }
    let mut evals = Vec::new();
    for p in PolicyKind::ALL {
        // The paper's pipeline: the off-policy learners are trained on their own.
        if (p == PolicyKind::DpClean && !with_clean)
            || (p == PolicyKind::ResiPaper && !with_paper_std)
            || PolicyKind::OFFPOLICY.contains(&p)
        {
            continue;
        }
        if resume && eval_complete(run, p.name()) {
            evals.push((p, read_eval_csv(&run.eval_csv(p.name()))?));
            continue;
        }
        evals.push((
            p,
            evaluate_policy(cfg, run, p, &EvalOptions::default(), rep)?,
        ));
        stages_run.push(format!("eval-{}", p.name()));
    }
    // Every further training seed's final policy on the same held-out seeds: the report's
    // "Table 1 over training seeds" (Table 1 itself stays slot 0's).
    for slot in 1..cfg.budget.ppo_seeds {
        for p in PolicyKind::SEEDED {
            let opts = EvalOptions {
                seed_slot: Some(slot),
                ..Default::default()
            };
            if resume && eval_complete(run, &opts.output_name(p, cfg.eval.episodes)) {
                continue;
            }
            evaluate_policy(cfg, run, p, &opts, rep)?;
            stages_run.push(opts.timing_name(p, cfg.eval.episodes));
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

/// The "DP on clean demos" ablation's stages: the same pipeline config with the scripted
/// expert as demonstrator, collected and trained in `clean/`; their wall times are also
/// recorded in the main run's `timings.csv` as `clean-collect-demos` and `clean-train-dp`.
fn clean_stages(
    cfg: &ExperimentConfig,
    run: &RunDir,
    resume: bool,
    rep: &Reporter,
) -> Result<Vec<String>> {
    let mut ccfg = cfg.clone();
    ccfg.demos.operator = OperatorKind::Scripted;
    ccfg.demos.clean_ablation = false;
    // No PPO stage runs in clean/: its seed-slot count stays 1 when the run gains slots.
    ccfg.budget.ppo_seeds = 1;
    let clean = clean_run(run);
    std::fs::create_dir_all(clean.root()).map_err(io_err(clean.root()))?;
    clean.init(&ccfg)?;
    let mut done = Vec::new();
    if !(resume && clean.demo_report().exists()) {
        let s = collect_demos(&ccfg, &clean, rep)?;
        run.record_timing(
            "clean-collect-demos",
            &s.time,
            s.steps as f64,
            "kept control steps",
        )?;
        done.push("clean-collect-demos".to_string());
    }
    if !(resume && clean.dp_summary().exists()) {
        let s = train_dp(&ccfg, &clean, rep)?;
        run.record_timing(
            "clean-train-dp",
            &s.time,
            s.steps as f64,
            "optimisation steps",
        )?;
        done.push("clean-train-dp".to_string());
    }
    Ok(done)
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
fn paper_std_stages(
    cfg: &ExperimentConfig,
    run: &RunDir,
    resume: bool,
    rep: &Reporter,
) -> Result<Vec<String>> {
    let pcfg = paper_std_config(cfg);
    let sub = paper_std_run(run);
    std::fs::create_dir_all(sub.root()).map_err(io_err(sub.root()))?;
    sub.init(&pcfg)?;
    if resume
        && sub
            .ppo_dir(PpoStage::Residual)
            .join("summary.json")
            .exists()
    {
        return Ok(Vec::new());
    }
    let s = train_ppo_in(&pcfg, run, &sub, PpoStage::Residual, 0, resume, rep)?;
    run.record_timing(
        "train-resi-paper",
        &s.time,
        s.env_steps_this_call as f64,
        "env steps (incl. Fig. 4 evaluations)",
    )?;
    Ok(vec!["train-resi-paper".to_string()])
}
