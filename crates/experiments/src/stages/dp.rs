//! Stage 1, `train-dp`, and stage 1b, `dp-curve`: the diffusion policy trained on the
//! demonstrations, and its held-out success against training epochs.

use std::path::PathBuf;

use candle_core::Device;
use resdock_diffusion::{FitOptions, SequenceDataset, Trainer as DpTrainer};
use resdock_env::{ChunkPolicy, EpisodeDataset};
use resdock_ppo::{ComposedPolicy, EvalReport};
use serde::{Deserialize, Serialize};

use crate::config::{seed_index, ExperimentConfig};
use crate::error::{io_err, write_atomic, write_json, ExperimentError, Result};
use crate::policies::{frame_name, load_dp_file, make_venv, require, FRAME_TAG};
use crate::progress::Reporter;
use crate::rundir::{RunDir, StageClock, StageTime};
use crate::runfiles::curve::{dp_curve_header, dp_curve_row};
use crate::runfiles::eval::{eval_csv_text, read_eval_csv};

/// What `train-dp` did.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DpSummary {
    /// Optimisation steps.
    pub steps: usize,
    /// Trainable parameters.
    pub parameters: usize,
    /// Mean loss of the first and the last epoch.
    pub first_loss: f64,
    /// Mean loss of the last epoch.
    pub final_loss: f64,
    /// Training samples (windows).
    pub samples: usize,
    /// Wall and CPU seconds (`seconds`, `cpu_seconds` in the JSON).
    #[serde(flatten)]
    pub time: StageTime,
}

/// Stage 1: trains the diffusion policy on the demonstrations (`dp/policy.safetensors`, written
/// once training is complete; a snapshot every `dp.snapshot_every` epochs in `dp/snapshots/`).
///
/// Resumable: after every epoch the training state goes to `dp/train_state.safetensors`; a
/// call that finds one (a run killed mid-training) continues from it, bit-identical to an
/// uninterrupted training (the resumed result is the same, so this needs no flag); a state that
/// does not fit (another config or data, a damaged file) is reported and training starts over.
/// `dp/summary.json` is written last and marks the stage complete; the state is then removed.
pub fn train_dp(cfg: &ExperimentConfig, run: &RunDir, rep: &Reporter) -> Result<DpSummary> {
    let clock = StageClock::start();
    let demos = EpisodeDataset::load(&require(
        run.demos(),
        "demonstrations",
        "run `resdock collect-demos` first",
    )?)?;
    let (d_o, d_a) = (
        resdock_task::observation::OBS_DIM,
        resdock_task::action::ACTION_DIM,
    );
    if (demos.obs_dim(), demos.action_dim()) != (d_o, d_a) {
        return Err(ExperimentError::UnusableDemos {
            path: run.demos(),
            reason: format!("observation dimension {}, action dimension {}; the docking task's are {d_o} and {d_a}", demos.obs_dim(), demos.action_dim()),
        });
    }
    let d = &cfg.dp;
    let data = SequenceDataset::from_episode_dataset(&demos, d.obs_horizon, d.action_horizon, None)
        .map_err(|e| match e {
            resdock_diffusion::DiffusionError::InvalidDataset { reason } => {
                ExperimentError::UnusableDemos {
                    path: run.demos(),
                    reason,
                }
            }
            e => e.into(),
        })?;
    let mut pcfg = d.policy_config(demos.obs_dim(), demos.action_dim());
    pcfg.data_tags
        .insert(FRAME_TAG.into(), frame_name(cfg.task.observation.frame));
    std::fs::create_dir_all(run.dp_dir()).map_err(io_err(run.dp_dir()))?;
    let mut tcfg = d.train_config(cfg.stage_seed(seed_index::DP));
    tcfg.epochs = d.epochs_for(data.len());
    let mut tr = DpTrainer::new(pcfg.clone(), tcfg.clone(), &Device::Cpu)?;
    let state = run.dp_train_state();
    let mut resumed = 0;
    if state.exists() {
        match tr.restore_state(&state, &data) {
            Ok(epochs) => {
                resumed = epochs;
                rep.summary(&format!(
                    "train-dp: resuming after epoch {epochs} of {} from {}",
                    tcfg.epochs,
                    state.display()
                ));
            }
            Err(e) => {
                rep.summary(&format!(
                    "train-dp: not resuming ({e}); training from the start"
                ));
                tr = DpTrainer::new(pcfg, tcfg.clone(), &Device::Cpu)?;
            }
        }
    }
    if resumed == 0 {
        // Evaluations of the snapshots a fresh training is about to rewrite.
        match std::fs::remove_dir_all(run.dp_curve_dir()) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                return Err(io_err(run.dp_curve_dir())(e))
            }
            _ => {}
        }
    }
    let opts = FitOptions {
        loss_csv: Some(run.dp_dir().join("loss.csv")),
        checkpoint: Some(run.dp_policy()),
        snapshot_dir: Some(run.dp_snapshots()),
        state: Some(state.clone()),
    };
    let total = (data.len().div_ceil(d.batch_size) * tcfg.epochs) as u64;
    let pb = rep.bar(total, "train-dp");
    pb.set_position(tr.steps() as u64);
    let kill_key = run.dp_dir().display().to_string();
    let mut last_epoch = usize::MAX;
    let fit = tr.fit(&data, &opts, |p| {
        pb.set_position(p.step as u64);
        pb.set_message(format!("loss {:.4}", p.loss));
        if p.epoch != last_epoch {
            last_epoch = p.epoch;
            rep.detail(
                &pb,
                &format!(
                    "train-dp: epoch {} step {} loss {:.5} lr {:.2e}",
                    p.epoch, p.step, p.loss, p.lr
                ),
            );
            // One step into epoch `p.epoch`, `p.epoch` epochs saved in the state.
            resdock_env::kill_point("train-dp", &format!("{kill_key}/epoch_{:04}", p.epoch));
        }
    })?;
    pb.finish_and_clear();
    let t = clock.read();
    let summary = DpSummary {
        steps: fit.steps,
        parameters: tr.num_parameters(),
        first_loss: fit.epoch_losses.first().copied().unwrap_or(f64::NAN),
        final_loss: fit.epoch_losses.last().copied().unwrap_or(f64::NAN),
        samples: data.len(),
        time: t,
    };
    run.record_timing("train-dp", &t, summary.steps as f64, "optimisation steps")?;
    // Last: the summary marks the stage complete; the state has served.
    write_json(&run.dp_summary(), &summary)?;
    match std::fs::remove_file(&state) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(io_err(&state)(e)),
        _ => {}
    }
    rep.summary(&format!(
        "train-dp: {} steps over {} windows, {} parameters, loss {:.4} → {:.4}, {:.1} s → {}",
        summary.steps,
        summary.samples,
        summary.parameters,
        summary.first_loss,
        summary.final_loss,
        summary.time.seconds,
        run.dp_policy().display()
    ));
    Ok(summary)
}

/// The DP alone (no residual) on `seeds`, through the shared evaluation.
fn evaluate_dp(
    cfg: &ExperimentConfig,
    dp: &mut crate::policies::DpBase,
    seeds: &[u64],
    on_episode: &mut dyn FnMut(usize),
) -> Result<EvalReport> {
    let mut venv = make_venv(cfg)?;
    let space = resdock_env::VecEnv::action_space(&venv).clone();
    let mut pol = ComposedPolicy::new(
        None,
        Some(dp as &mut dyn ChunkPolicy),
        1.0,
        cfg.dp.exec_horizon,
        &space,
        cfg.budget.num_envs,
    )?;
    Ok(resdock_ppo::evaluate_with_progress(
        &mut pol, &mut venv, seeds, on_episode,
    )?)
}

/// One point of the DP's success against training epochs.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DpCurvePoint {
    /// Epochs trained when the snapshot was taken.
    pub epochs: usize,
    /// The evaluation on the Fig. 4 held-out seeds.
    pub report: EvalReport,
}

/// Stage 1b: evaluates every DP snapshot (`dp/snapshots/epoch_XXXX.safetensors`, written by
/// `train-dp` every `dp.snapshot_every` epochs) on the Fig. 4 held-out seeds
/// (`eval.curve_episodes` from `eval.curve_seed_base`, disjoint from training and Table 1) with
/// the same DDIM noise seed, and writes `dp/curve.csv` (`epochs,success_rate,ci_low,ci_high,
/// avg_steps,avg_steps_success,episodes`): the DP's success against training epochs, the
/// measurement behind the epoch budget.
///
/// Resumable snapshot by snapshot: each snapshot's evaluation is kept in
/// `dp/curve/epoch_XXXX.csv` (the eval CSV format) and read back, not redone, by a later call
/// (each evaluation is a pure function of its snapshot, seeds and noise seed; one on other
/// seeds is redone); `dp/curve.csv` is written last, once every snapshot is evaluated.
pub fn dp_curve(cfg: &ExperimentConfig, run: &RunDir, rep: &Reporter) -> Result<Vec<DpCurvePoint>> {
    let clock = StageClock::start();
    let dir = require(
        run.dp_snapshots(),
        "DP snapshots",
        "run `resdock train-dp` first",
    )?;
    let mut snaps: Vec<(usize, PathBuf)> = std::fs::read_dir(&dir)
        .map_err(io_err(&dir))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter_map(|p| {
            let n = p
                .file_name()?
                .to_str()?
                .strip_prefix("epoch_")?
                .strip_suffix(".safetensors")?
                .parse()
                .ok()?;
            Some((n, p))
        })
        .collect();
    snaps.sort();
    if snaps.is_empty() {
        return Err(ExperimentError::MissingArtifact {
            what: "DP snapshots",
            path: dir,
            hint: "run `resdock train-dp` first".into(),
        });
    }
    let seeds = cfg.eval.curve_seeds();
    let pb = rep.bar(snaps.len() as u64, "dp-curve");
    pb.enable_steady_tick(std::time::Duration::from_millis(500));
    let mut points = Vec::with_capacity(snaps.len());
    let mut csv = dp_curve_header();
    let mut steps = 0u64;
    for (epochs, path) in snaps {
        pb.set_message(format!("epoch {epochs}"));
        let file = run.dp_curve_dir().join(format!("epoch_{epochs:04}.csv"));
        let earlier = file
            .exists()
            .then(|| read_eval_csv(&file).ok())
            .flatten()
            .filter(|r| r.episodes.iter().map(|e| e.seed).eq(seeds.iter().copied()));
        let r = match earlier {
            Some(r) => r,
            None => {
                let mut dp = load_dp_file(
                    cfg,
                    &path,
                    cfg.stage_seed(seed_index::DP_NOISE + seed_index::EVAL),
                )?;
                let key = file.with_extension("").display().to_string();
                let r = evaluate_dp(cfg, &mut dp, &seeds, &mut |k| {
                    resdock_env::kill_point("eval", &format!("{key}/episode_{k}"))
                })?;
                write_atomic(&file, eval_csv_text(&r).as_bytes())?;
                steps += r.episodes.iter().map(|e| e.steps as u64).sum::<u64>();
                r
            }
        };
        csv.push_str(&dp_curve_row(epochs, &r));
        rep.detail(
            &pb,
            &format!(
                "dp-curve: epoch {epochs}: success {:.1} % over {} episodes",
                100.0 * r.success_rate,
                r.episodes.len()
            ),
        );
        pb.inc(1);
        points.push(DpCurvePoint { epochs, report: r });
    }
    pb.finish_and_clear();
    let t = clock.read();
    let seconds = t.seconds;
    run.record_timing("dp-curve", &t, steps as f64, "env steps")?;
    // Last: the curve marks the stage complete.
    write_atomic(&run.dp_curve(), csv.as_bytes())?;
    let best = points
        .iter()
        .map(|p| p.report.success_rate)
        .fold(0.0, f64::max);
    let curve: Vec<String> = points
        .iter()
        .map(|p| format!("{}: {:.0} %", p.epochs, 100.0 * p.report.success_rate))
        .collect();
    rep.summary(&format!(
        "dp-curve: {} snapshots (epochs: success) {}; best {:.1} %, {:.1} s → {}",
        points.len(),
        curve.join(", "),
        100.0 * best,
        seconds,
        run.dp_curve().display()
    ));
    Ok(points)
}
