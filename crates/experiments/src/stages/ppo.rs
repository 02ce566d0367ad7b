//! Stage 2, `train-residual` / `train-scratch`: a PPO stage (Resi, C-Resi or scratch) for one
//! seed slot, resumable from its latest checkpoint.

use std::path::{Path, PathBuf};

use resdock_env::{derive_seed, ChunkPolicy};
use resdock_ppo::TrainOptions;
use serde::{Deserialize, Serialize};

use crate::config::{seed_index, ExperimentConfig, PpoStage};
use crate::error::{write_json, Result};
use crate::policies::{load_dp, make_venv};
use crate::progress::Reporter;
use crate::rundir::{RunDir, StageClock, StageTime};
use crate::runfiles::curve::read_curve_csv;

/// What a PPO stage did.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PpoSummary {
    /// The stage (`residual`, `chunk`, `scratch`).
    pub stage: String,
    /// Iterations completed.
    pub iterations: usize,
    /// Env steps consumed.
    pub env_steps: u64,
    /// Env steps of this call (excluding those before a resume).
    pub env_steps_this_call: u64,
    /// Success rate of the last Fig. 4 evaluation.
    pub final_curve_success: f64,
    /// Wall and CPU seconds of this call (`seconds`, `cpu_seconds` in the JSON).
    #[serde(flatten)]
    pub time: StageTime,
}

/// The checkpoint a resumed PPO stage continues from: `final.safetensors` when it exists (a
/// stage killed after training, before its summary: nothing is trained again), else the latest
/// `iter_XXXXXX.safetensors`.
fn latest_checkpoint(dir: &Path) -> Option<PathBuf> {
    let ck = dir.join("checkpoints");
    if ck.join("final.safetensors").is_file() {
        return Some(ck.join("final.safetensors"));
    }
    let mut v: Vec<PathBuf> = std::fs::read_dir(&ck)
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("iter_") && n.ends_with(".safetensors"))
        })
        .collect();
    v.sort();
    v.pop()
}

/// Stage 2: trains a PPO stage (`residual` = Resi, `chunk` = C-Resi, `scratch`), writing
/// `eval.csv` (the Fig. 4 curve), `metrics.csv` and checkpoints under `<stage>/`, and
/// `summary.json` last (it marks the stage complete). With `resume`, continues from the latest
/// checkpoint if there is one (see `latest_checkpoint`): the checkpoint carries everything the
/// rest of the run depends on (weights, optimiser moments, normalisers, the DP's noise stream),
/// so the resumed stage ends as the uninterrupted one would, bit for bit.
pub fn train_ppo(
    cfg: &ExperimentConfig,
    run: &RunDir,
    stage: PpoStage,
    resume: bool,
    rep: &Reporter,
) -> Result<PpoSummary> {
    train_ppo_slot(cfg, run, stage, 0, resume, rep)
}

/// [`train_ppo`] for seed slot `slot` of the stage (`budget.ppo_seeds` slots; slot 0 is the
/// stage itself, slot `j ≥ 1` trains with [`ExperimentConfig::ppo_slot`]'s seed and the DP's
/// DDIM noise seed `derive_seed(·, j)` in `<stage>/seed_<j>/`).
pub fn train_ppo_slot(
    cfg: &ExperimentConfig,
    run: &RunDir,
    stage: PpoStage,
    slot: usize,
    resume: bool,
    rep: &Reporter,
) -> Result<PpoSummary> {
    train_ppo_in(cfg, run, run, stage, slot, resume, rep)
}

/// [`train_ppo_slot`] with the DP taken from `dp_run` and everything written to `run` (the
/// ablation sub-runs train on the main run's DP).
pub(crate) fn train_ppo_in(
    cfg: &ExperimentConfig,
    dp_run: &RunDir,
    run: &RunDir,
    stage: PpoStage,
    slot: usize,
    resume: bool,
    rep: &Reporter,
) -> Result<PpoSummary> {
    let clock = StageClock::start();
    let pcfg = cfg.ppo_slot(stage, slot);
    let dir = run.ppo_slot_dir(stage, slot);
    let mut base = match stage {
        PpoStage::Scratch => None,
        s => {
            let noise = cfg.stage_seed(seed_index::DP_NOISE + s.seed_index());
            Some(load_dp(
                cfg,
                dp_run,
                if slot == 0 {
                    noise
                } else {
                    derive_seed(noise, slot as u64)
                },
            )?)
        }
    };
    let mut venv = make_venv(cfg)?;
    let resume_from = if resume {
        latest_checkpoint(&dir)
    } else {
        None
    };
    let start_steps = match &resume_from {
        Some(p) => resdock_ppo::Checkpoint::load(p)?.env_steps,
        None => 0,
    };
    let per_iter = (pcfg.num_steps * cfg.budget.num_envs) as u64;
    let iters = (pcfg.total_env_steps / per_iter).max(1);
    let name = stage.timing_name(slot);
    let pb = rep.bar(iters * per_iter, &name);
    pb.set_position(start_steps);
    let pbr = &pb;
    let kill_key = dir.display().to_string();
    let _graceful = crate::interrupt::GracefulSection::enter();
    let opts = TrainOptions {
        run_dir: Some(dir.clone()),
        resume: resume_from.clone(),
        stop: Some(crate::interrupt::stop_flag()),
        progress: Some(Box::new(move |m: &resdock_ppo::IterationMetrics| {
            pbr.set_position(m.env_steps);
            pbr.set_message(format!("{:.0} sps", m.sps));
            rep.detail(
                pbr,
                &format!(
                    "{}: iter {} steps {} train-success {:.3} ep-len {:.1} policy {:.4} value {:.4} kl {:.4} std {:.4} | s: base {:.1} nets {:.1} env {:.1} update {:.1}",
                    stage.name(),
                    m.iteration,
                    m.env_steps,
                    m.train_success_rate,
                    m.episode_length,
                    m.update.policy_loss,
                    m.update.value_loss,
                    m.update.approx_kl,
                    m.std,
                    m.time.base,
                    m.time.nets,
                    m.time.env,
                    m.time.update
                ),
            );
            // After iteration k's update, before its evaluation and checkpoint.
            resdock_env::kill_point("ppo", &format!("{kill_key}/iter_{:06}", m.iteration));
        })),
    };
    let report = resdock_ppo::train(
        &pcfg,
        &mut venv,
        base.as_mut().map(|b| b as &mut dyn ChunkPolicy),
        opts,
    )?;
    pb.finish_and_clear();
    // A stage resumed after its last evaluation evaluates nothing: its curve's last point is on
    // file (resdock-ppo keeps the rows of the resumed work in eval.csv).
    let final_curve_success = match report.evals.last() {
        Some(e) => e.report.success_rate,
        None => read_curve_csv(&dir.join("eval.csv"))
            .ok()
            .and_then(|c| c.last().map(|p| p.success))
            .unwrap_or(f64::NAN),
    };
    let t = clock.read();
    let summary = PpoSummary {
        stage: stage.name().into(),
        iterations: report.iterations,
        env_steps: report.env_steps,
        env_steps_this_call: report.env_steps - start_steps,
        final_curve_success,
        time: t,
    };
    run.record_timing(
        &name,
        &t,
        summary.env_steps_this_call as f64,
        "env steps (incl. Fig. 4 evaluations)",
    )?;
    // Last: the summary marks the stage complete.
    write_json(&dir.join("summary.json"), &summary)?;
    rep.summary(&format!(
        "{name}: {} iterations, {} env steps, last Fig. 4 success {:.1} %, {:.1} s ({:.0} env steps/s) → {}",
        summary.iterations,
        summary.env_steps,
        100.0 * summary.final_curve_success,
        summary.time.seconds,
        summary.env_steps_this_call as f64 / summary.time.seconds.max(1e-9),
        dir.display()
    ));
    Ok(summary)
}
