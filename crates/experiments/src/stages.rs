//! The pipeline stages: each takes the resolved config and a run directory, writes its
//! artifacts there atomically and returns a typed summary.

use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::Device;
use resdock_diffusion::{DiffusionPolicy, FitOptions, SequenceDataset, Trainer as DpTrainer};
use resdock_env::{derive_seed, ChunkPolicy, Env, EnvError, EpisodeDataset, ParallelVecEnv};
use resdock_ppo::{ComposedPolicy, EpisodeOutcome, EvalReport, OnEpisode, TrainOptions};
use resdock_task::{DemoReport, DockingEnv, OperatorKind};
use serde::{Deserialize, Serialize};

use crate::config::{seed_index, ExperimentConfig, PpoStage};
use crate::error::{io_err, write_atomic, ExperimentError, Result};
use crate::progress::Reporter;
use crate::replay::GalleryRecorder;
use crate::rundir::{RunDir, StageClock, StageTime};

// Named by these paths in `study.rs`: re-exported from where they now live.
use crate::policy_kind::PolicyKind;

fn env_backend(e: resdock_task::TaskError) -> EnvError {
    EnvError::backend(e)
}

/// The run's vector env: `budget.num_envs` docking envs stepped by `budget.threads` threads.
pub fn make_venv(cfg: &ExperimentConfig) -> Result<ParallelVecEnv<DockingEnv>> {
    venv_of(cfg, DockingEnv::new)
}

/// `budget.num_envs` envs `make(task)` of the run's task, stepped by `budget.threads` threads.
pub(crate) fn venv_of<E: Env + Send>(
    cfg: &ExperimentConfig,
    make: impl Fn(resdock_task::DockingConfig) -> resdock_task::Result<E>,
) -> Result<ParallelVecEnv<E>> {
    Ok(ParallelVecEnv::from_fn(
        cfg.budget.num_envs,
        cfg.budget.threads(),
        |_| make(cfg.task.clone()).map_err(env_backend),
    )?)
}

fn require(path: PathBuf, what: &'static str, hint: &str) -> Result<PathBuf> {
    if path.exists() {
        Ok(path)
    } else {
        Err(ExperimentError::MissingArtifact {
            what,
            path,
            hint: hint.into(),
        })
    }
}

fn to_json<T: Serialize>(v: &T) -> Vec<u8> {
    serde_json::to_vec_pretty(v).unwrap_or_default()
}

/// What `collect-demos` did.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DemoSummary {
    /// The task layer's report.
    pub report: DemoReport,
    /// Control steps kept.
    pub steps: usize,
    /// Wall and CPU seconds (`seconds`, `cpu_seconds` in the JSON).
    #[serde(flatten)]
    pub time: StageTime,
}

/// Stage 0: collects `demos.n` successful demonstrations by the configured operator
/// (`demos.operator`) into `demos/demos.safetensors`, their statistics into
/// `demos/demo_stats.json`, and the report into `demos/report.json`, written last: its presence
/// means a complete collection.
///
/// Every attempt's reset seed is checked against the held-out evaluation blocks.
pub fn collect_demos(cfg: &ExperimentConfig, run: &RunDir, rep: &Reporter) -> Result<DemoSummary> {
    let clock = StageClock::start();
    let seed = cfg.stage_seed(seed_index::DEMOS);
    let pb = rep.bar(cfg.demos.n as u64, "collect-demos");
    let probe = DockingEnv::new(cfg.task.clone())?;
    let mut op = resdock_task::make_operator(cfg.demos.operator, &cfg.demos.human, &probe)?;
    let demo_dir = run.root().join("demos");
    let kill_key = demo_dir.display().to_string();
    let (ds, report) =
        resdock_task::collect_demos(&cfg.task, op.as_mut(), cfg.demos.n, seed, |s, a| {
            pb.set_position(s as u64);
            pb.set_message(format!("{a} attempts"));
            resdock_env::kill_point("collect-demos", &format!("{kill_key}/attempt_{a}"));
        })?;
    pb.finish_and_clear();
    check_disjoint(
        cfg,
        (0..report.attempts as u64).map(|k| derive_seed(seed, k)),
        "demonstration",
    )?;
    std::fs::create_dir_all(&demo_dir).map_err(io_err(&demo_dir))?;
    ds.save(&run.demos())?;
    let t = clock.read();
    let summary = DemoSummary {
        steps: ds.num_steps(),
        report,
        time: t,
    };
    write_atomic(&run.demo_stats(), &to_json(&summary.report.stats))?;
    run.record_timing(
        "collect-demos",
        &t,
        summary.steps as f64,
        "kept control steps",
    )?;
    // Last: the report marks the collection complete (a resumed `reproduce` collects again
    // without it; the collection is deterministic).
    write_atomic(&run.demo_report(), &to_json(&summary))?;
    rep.summary(&format!(
        "collect-demos: {} demos by the {} operator ({} attempts, {:.0} % attempt success), mean {:.1} steps, {:.1} s → {}",
        summary.report.successes,
        cfg.demos.operator.name(),
        summary.report.attempts,
        100.0 * summary.report.success_rate,
        summary.report.mean_length,
        summary.time.seconds,
        run.demos().display()
    ));
    for (label, st) in std::iter::once(("overall", &summary.report.stats.overall)).chain(
        summary
            .report
            .stats
            .tiers
            .iter()
            .map(|(k, v)| (k.as_str(), v)),
    ) {
        rep.summary(&format!("  {label:>8}: {}", demo_stats_line(st)));
    }
    Ok(summary)
}

/// One line of demonstration statistics.
pub fn demo_stats_line(s: &resdock_task::teleop::DemoStats) -> String {
    format!(
        "{} demos / {} attempts ({:.0} %), length {:.1} [{}, {}], idle {:.1} %, {:.1} submovements, final phase {:.1} %, simultaneity {:.1} %",
        s.num_demos,
        s.attempts,
        100.0 * s.attempt_success_rate,
        s.mean_length,
        s.min_length,
        s.max_length,
        100.0 * s.idle_fraction,
        s.submovements_per_demo,
        100.0 * s.final_phase_fraction,
        100.0 * s.simultaneity
    )
}

/// Errors if a training seed falls in a held-out block.
pub fn check_disjoint(
    cfg: &ExperimentConfig,
    seeds: impl IntoIterator<Item = u64>,
    stage: &'static str,
) -> Result<()> {
    let e = &cfg.eval;
    for s in seeds {
        let in_block = |base: u64, n: usize| s >= base && s < base + n as u64;
        if in_block(e.seed_base, e.episodes) || in_block(e.curve_seed_base, e.curve_episodes) {
            return Err(ExperimentError::SeedOverlap { seed: s, stage });
        }
    }
    Ok(())
}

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
    let tcfg = d.train_config(cfg.stage_seed(seed_index::DP));
    let mut tr = DpTrainer::new(pcfg.clone(), tcfg.clone(), &Device::Cpu)?;
    let state = run.dp_train_state();
    let mut resumed = 0;
    if state.exists() {
        match tr.restore_state(&state, &data) {
            Ok(epochs) => {
                resumed = epochs;
                rep.summary(&format!(
                    "train-dp: resuming after epoch {epochs} of {} from {}",
                    d.epochs,
                    state.display()
                ));
            }
            Err(e) => {
                rep.summary(&format!(
                    "train-dp: not resuming ({e}); training from the start"
                ));
                tr = DpTrainer::new(pcfg, tcfg, &Device::Cpu)?;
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
    let total = (data.len().div_ceil(d.batch_size) * d.epochs) as u64;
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
    write_atomic(&run.dp_summary(), &to_json(&summary))?;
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

/// Loads the run's diffusion policy with DDIM noise seed `seed`.
pub fn load_dp(cfg: &ExperimentConfig, run: &RunDir, seed: u64) -> Result<DiffusionPolicy> {
    let path = require(
        run.dp_policy(),
        "diffusion-policy checkpoint",
        "run `resdock train-dp` first",
    )?;
    load_dp_file(cfg, &path, seed)
}

/// The checkpoint data tag that records the observation frame a DP was trained on.
const FRAME_TAG: &str = "observation.frame";

/// `goal-relative` / `world`, as the task config spells it.
fn frame_name(frame: resdock_task::ObservationFrame) -> String {
    serde_json::to_value(frame)
        .ok()
        .and_then(|v| v.as_str().map(str::to_owned))
        .unwrap_or_else(|| format!("{frame:?}"))
}

/// Loads a diffusion-policy checkpoint, checked against the config's chunk shape and, when the
/// checkpoint records it, the observation frame it was trained on (the shapes of the two frames
/// are the same, so only the tag tells them apart; checkpoints from before the tag load as
/// they are).
fn load_dp_file(cfg: &ExperimentConfig, path: &Path, seed: u64) -> Result<DiffusionPolicy> {
    let spec = cfg
        .dp
        .policy_config(
            resdock_task::observation::OBS_DIM,
            resdock_task::action::ACTION_DIM,
        )
        .chunk_spec();
    let dp = DiffusionPolicy::load(path, cfg.dp.sampler(), seed, Some(&spec), &Device::Cpu)
        .map_err(|e| match e {
            // A valid DP of another chunk shape: named with its file.
            resdock_diffusion::DiffusionError::ShapeMismatch {
                what,
                expected,
                got,
            } => ExperimentError::CheckpointMismatch {
                path: path.to_path_buf(),
                reason: format!("{what} is {got:?}, this run's is {expected:?}"),
            },
            e => e.into(),
        })?;
    let want = frame_name(cfg.task.observation.frame);
    if let Some(got) = dp.config().data_tags.get(FRAME_TAG) {
        if *got != want {
            return Err(ExperimentError::CheckpointMismatch {
                path: path.to_path_buf(),
                reason: format!("it was trained on `{got}` observations, this run's task has `[task.observation] frame = \"{want}\"`"),
            });
        }
    }
    Ok(dp)
}

/// The DP alone (no residual) on `seeds`, through the shared evaluation.
fn evaluate_dp(
    cfg: &ExperimentConfig,
    dp: &mut DiffusionPolicy,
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

/// The per-episode callback of an evaluation whose results go to `out` (a CSV path): ticks
/// `pb` and is the `eval` crash point, key `<out without .csv>/episode_<k>` after `k`
/// finished episodes.
fn eval_progress<'a>(out: &Path, pb: &'a indicatif::ProgressBar) -> impl FnMut(usize) + 'a {
    let key = out.with_extension("").display().to_string();
    move |done| {
        pb.set_position(done as u64);
        resdock_env::kill_point("eval", &format!("{key}/episode_{done}"));
    }
}

/// The eval CSV of a report: `seed,success,steps,return,failure`, one row per episode (every
/// number as Rust prints it, which reads back exactly).
fn eval_csv_text(report: &EvalReport) -> String {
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
    let mut csv =
        String::from("epochs,success_rate,ci_low,ci_high,avg_steps,avg_steps_success,episodes\n");
    let mut steps = 0u64;
    for (epochs, path) in snaps {
        pb.set_message(format!("epoch {epochs}"));
        let file = run.dp_curve_dir().join(format!("epoch_{epochs:04}.csv"));
        let earlier = file
            .exists()
            .then(|| crate::report::read_eval_csv(&file).ok())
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
        csv.push_str(&format!(
            "{epochs},{},{},{},{},{},{}\n",
            r.success_rate,
            r.success_ci95.0,
            r.success_ci95.1,
            r.mean_steps_all,
            r.mean_steps_success,
            r.episodes.len()
        ));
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
fn train_ppo_in(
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
        None => crate::report::read_curve_csv(&dir.join("eval.csv"))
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
    write_atomic(&dir.join("summary.json"), &to_json(&summary))?;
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

/// Overrides of one evaluation (the CLI's `eval` flags). The default is the Table 1
/// evaluation itself.
#[derive(Debug, Clone, Default)]
pub struct EvalOptions {
    /// Replaces `eval.episodes`. Another count than the config's is not Table 1's: the results
    /// go to `eval/<policy>@episodes<N>.csv|json`.
    pub episodes: Option<usize>,
    /// Shifts the seed block: seeds `eval.seed_base + offset + k` (must stay clear of the
    /// Fig. 4 block). The results go to `eval/<policy>@offset<N>.csv|json`, not into Table 1.
    pub seed_offset: Option<u64>,
    /// Evaluates this checkpoint instead of the run's (a DP checkpoint for `dp`, a PPO
    /// checkpoint for the others; residual policies still use the run's DP). The results go to
    /// `eval/<policy>@<file stem>.csv|json`.
    pub checkpoint: Option<PathBuf>,
    /// The name of an evaluation override (see
    /// [`ExperimentConfig::with_eval_override`]) whose config the caller passes in: the
    /// results go to `eval/<policy>@<variant>.csv|json`.
    pub variant: Option<String>,
    /// Also keep every failed episode as the evaluation played it, in
    /// `eval/<name>.failures.json` (the gallery's format). Changes no result.
    pub record_failures: bool,
    /// Evaluates the final checkpoint of this PPO seed slot (`resi`, `c-resi` and `scratch`
    /// only; slot 0 is Table 1's own). A slot `j > 0` goes to `eval/<policy>@seed<j>.csv|json`
    /// and to `timings.csv` as `eval-<policy>#<j>`, the name of its training's `#<j>`: it is a
    /// stage of a multi-seed `reproduce`, which evaluates every slot on Table 1's seeds.
    pub seed_slot: Option<usize>,
}

impl EvalOptions {
    /// The name of the output files: the policy's, tagged when the evaluation is not Table 1's
    /// (`table1_episodes`: the config's `eval.episodes`), so an override never overwrites a
    /// Table 1 result.
    pub fn output_name(&self, policy: PolicyKind, table1_episodes: usize) -> String {
        let mut name = policy.name().to_string();
        if let Some(n) = self.episodes.filter(|n| *n != table1_episodes) {
            name.push_str(&format!("@episodes{n}"));
        }
        if let Some(o) = self.seed_offset {
            name.push_str(&format!("@offset{o}"));
        }
        if let Some(stem) = self
            .checkpoint
            .as_ref()
            .and_then(|c| c.file_stem())
            .and_then(|s| s.to_str())
        {
            name.push_str(&format!("@{stem}"));
        }
        if let Some(v) = &self.variant {
            name.push_str(&format!("@{v}"));
        }
        if let Some(j) = self.seed_slot.filter(|j| *j > 0) {
            name.push_str(&format!("@seed{j}"));
        }
        name
    }

    /// The stage name of this evaluation in `timings.csv`: `eval-<output name>`, except that a
    /// seed slot's Table 1 evaluation is `eval-<policy>#<j>`, a stage of the pipeline (names
    /// with `@` are side evaluations, not summed into its cost).
    pub fn timing_name(&self, policy: PolicyKind, table1_episodes: usize) -> String {
        let out = self.output_name(policy, table1_episodes);
        match self.seed_slot.filter(|j| *j > 0) {
            Some(j) if out == format!("{}@seed{j}", policy.name()) => {
                format!("eval-{}#{j}", policy.name())
            }
            _ => format!("eval-{out}"),
        }
    }
}

/// Stage 3: evaluates a policy on the held-out Table 1 seeds (`eval.episodes` from
/// `eval.seed_base`), deterministic (mean residual, frozen normaliser); writes
/// `eval/<policy>.csv` (`seed,success,steps,return,failure`: `failure` is the
/// [`resdock_task::FailureClass`] name of a failed episode, empty on success) and
/// `eval/<policy>.json`, written last (the pair marks the evaluation complete). An evaluation
/// interrupted before that is redone from its first episode: every evaluation is a pure
/// function of the policy, the seeds and the DP's noise seed.
///
/// `opts` may change the episode count, shift the seeds or name another checkpoint (see
/// [`EvalOptions`]). Every learned policy runs through [`resdock_ppo::evaluate`] on the run's
/// vector env; the DP alone is the composition with no residual. The demonstrator keeps
/// its own loop (it draws its operator from the episode seed, as in the demonstrations).
pub fn evaluate_policy(
    cfg: &ExperimentConfig,
    run: &RunDir,
    policy: PolicyKind,
    opts: &EvalOptions,
    rep: &Reporter,
) -> Result<EvalReport> {
    let clock = StageClock::start();
    let mut ecfg = cfg.eval.clone();
    if let Some(n) = opts.episodes {
        if n == 0 {
            return Err(ExperimentError::ConfigRange {
                key: "episodes".into(),
                reason: "must be ≥ 1, got 0".into(),
            });
        }
        ecfg.episodes = n;
    }
    if let Some(o) = opts.seed_offset {
        ecfg.seed_base =
            ecfg.seed_base
                .checked_add(o)
                .ok_or_else(|| ExperimentError::ConfigRange {
                    key: "seed-offset".into(),
                    reason: format!("{o} overflows the seed range"),
                })?;
        let (lo, hi) = (
            ecfg.seed_base,
            ecfg.seed_base.saturating_add(ecfg.episodes as u64),
        );
        let (clo, chi) = (
            ecfg.curve_seed_base,
            ecfg.curve_seed_base + ecfg.curve_episodes as u64,
        );
        if lo < chi && clo < hi {
            return Err(ExperimentError::ConfigRange {
                key: "seed-offset".into(),
                reason: format!(
                    "seeds {lo}…{} overlap the Fig. 4 block {clo}…{}",
                    hi - 1,
                    chi - 1
                ),
            });
        }
    }
    if policy == PolicyKind::Expert && opts.checkpoint.is_some() {
        return Err(ExperimentError::ConfigRange {
            key: "checkpoint".into(),
            reason: "expert has no checkpoint (it is the run's demonstrator)".into(),
        });
    }
    if policy == PolicyKind::Expert && opts.record_failures {
        return Err(ExperimentError::ConfigRange {
            key: "record-failures".into(),
            reason: "the demonstrator's episodes are re-simulated exactly by `replay`; only \
                     learned policies' evaluations are recorded"
                .into(),
        });
    }
    let checkpoint =
        chosen_checkpoint(cfg, run, policy, opts.seed_slot, opts.checkpoint.as_deref())?;
    let out = opts.output_name(policy, cfg.eval.episodes);
    let seeds = ecfg.seeds();
    let name = opts.timing_name(policy, cfg.eval.episodes);
    let pb = rep.bar(seeds.len() as u64, &name);
    if policy != PolicyKind::Expert {
        pb.set_message(format!(
            "{} episodes on {} envs",
            seeds.len(),
            cfg.budget.num_envs
        ));
    }
    pb.enable_steady_tick(std::time::Duration::from_millis(500));
    let csv_path = run.eval_csv(&out);
    let mut on_episode = eval_progress(&csv_path, &pb);
    let mut gallery = None;
    let report = match policy {
        PolicyKind::Expert => evaluate_expert(cfg, &seeds, &pb, &csv_path)?,
        p => {
            let mut loaded = load_policy(cfg, run, p, checkpoint.as_deref())?;
            let mut venv = crate::replay::in_eval::recording_venv(cfg)?;
            let space = resdock_env::VecEnv::action_space(&venv).clone();
            let mut pol = loaded.composed(&space, cfg.budget.num_envs)?;
            let mut recorder = GalleryRecorder::new(p, &cfg.task, cfg.budget.num_envs);
            if opts.record_failures {
                recorder = recorder.keeping_failures();
            }
            let mut watch = (recorder, OnEpisode(&mut on_episode));
            let report = resdock_ppo::evaluate_observed(&mut pol, &mut venv, &seeds, &mut watch)?;
            gallery = Some(watch.0.into_parts()?);
            report
        }
    };
    pb.finish_and_clear();
    let t = clock.read();
    let seconds = t.seconds;
    if let Some((episodes, failures)) = gallery {
        let files = std::iter::once(("gallery", episodes)).chain(failures.map(|f| ("failures", f)));
        for (kind, episodes) in files {
            let file = crate::replay::in_eval::GalleryFile {
                format: crate::replay::GALLERY_FORMAT.into(),
                episodes,
            };
            write_atomic(
                &run.eval_dir().join(format!("{out}.{kind}.json")),
                &serde_json::to_vec(&file).unwrap_or_default(),
            )?;
        }
    }
    write_atomic(&csv_path, eval_csv_text(&report).as_bytes())?;
    let steps: u64 = report.episodes.iter().map(|e| e.steps as u64).sum();
    run.record_timing(&name, &t, steps as f64, "env steps")?;
    // Last: the JSON marks the evaluation complete (`reproduce --resume` redoes one without).
    write_atomic(
        &run.eval_dir().join(format!("{out}.json")),
        &to_json(&report),
    )?;
    rep.summary(&format!(
        "{name}: success {:.1} % [{:.1}, {:.1}] over {} episodes, mean steps {:.1} (successful {}), {:.1} s → {}",
        100.0 * report.success_rate,
        100.0 * report.success_ci95.0,
        100.0 * report.success_ci95.1,
        report.episodes.len(),
        report.mean_steps_all,
        // No successful episode: no mean to show.
        if report.mean_steps_success.is_finite() { format!("{:.1}", report.mean_steps_success) } else { "none".into() },
        seconds,
        run.eval_csv(&out).display()
    ));
    Ok(report)
}

/// The checkpoint a caller chose for `policy`: `checkpoint` as given, or the final checkpoint
/// of PPO seed slot `seed_slot` (`seed_slot_checkpoint`), or `None` for the run's own.
/// What `eval --checkpoint / --seed-slot` evaluates and the Python binding's
/// `load_policy(checkpoint=…, seed_slot=…)` loads. Errors for both at once, and as
/// `seed_slot_checkpoint` does.
pub fn chosen_checkpoint(
    cfg: &ExperimentConfig,
    run: &RunDir,
    policy: PolicyKind,
    seed_slot: Option<usize>,
    checkpoint: Option<&Path>,
) -> Result<Option<PathBuf>> {
    match (seed_slot, checkpoint) {
        (Some(_), Some(_)) => Err(ExperimentError::ConfigRange {
            key: "seed-slot".into(),
            reason: "names a checkpoint itself; give it or a checkpoint, not both".into(),
        }),
        (Some(j), None) => seed_slot_checkpoint(cfg, run, policy, j).map(Some),
        (None, c) => Ok(c.map(Path::to_path_buf)),
    }
}

/// The final checkpoint of PPO seed slot `slot` of `policy`'s stage (slot 0's is the run's
/// own, the one Table 1 evaluates). Errors for a policy without seed slots, for a slot the run
/// does not have, and for one not yet trained.
fn seed_slot_checkpoint(
    cfg: &ExperimentConfig,
    run: &RunDir,
    policy: PolicyKind,
    slot: usize,
) -> Result<PathBuf> {
    let stage = PolicyKind::SEEDED
        .contains(&policy)
        .then(|| policy.stage())
        .flatten();
    let Some(stage) = stage else {
        return Err(ExperimentError::ConfigRange {
            key: "seed-slot".into(),
            reason: format!(
                "names a training seed of {}, which is trained once (resi, c-resi and scratch are trained once per seed)",
                policy.name()
            ),
        });
    };
    if slot >= cfg.budget.ppo_seeds {
        return Err(ExperimentError::ConfigRange {
            key: "seed-slot".into(),
            reason: format!(
                "is {slot}, but {} has PPO seed slots 0…{} only; add slots with `resdock reproduce --resume {} --seeds {}`",
                run.root().display(),
                cfg.budget.ppo_seeds - 1,
                run.root().display(),
                slot + 1
            ),
        });
    }
    require(
        run.ppo_slot_final(stage, slot),
        "PPO checkpoint of the seed slot",
        &format!(
            "train it with `resdock reproduce --resume {}`",
            run.root().display()
        ),
    )
}

/// A trained policy of a run, loaded: the networks that [`ComposedPolicy`] composes and how.
/// What `eval` evaluates and what the Python binding's `load_policy` hands out.
#[derive(Debug)]
pub struct LoadedPolicy {
    /// The PPO checkpoint (`None` for the DP alone).
    pub residual: Option<resdock_ppo::Checkpoint>,
    /// The frozen diffusion policy (`None` for PPO from scratch).
    pub base: Option<DiffusionPolicy>,
    /// The residual scale `α` (1 for the DP alone and for scratch).
    pub alpha: f32,
    /// The base policy's executed horizon `T_exec`.
    pub exec_horizon: usize,
}

impl LoadedPolicy {
    /// The composition for `num_envs` slots of an env with `action_space`.
    pub fn composed(
        &mut self,
        action_space: &resdock_env::BoxSpace,
        num_envs: usize,
    ) -> Result<ComposedPolicy<'_>> {
        Ok(ComposedPolicy::new(
            self.residual.as_ref().map(|c| &c.agent),
            self.base.as_mut().map(|d| d as &mut dyn ChunkPolicy),
            self.alpha,
            self.exec_horizon,
            action_space,
            num_envs,
        )?)
    }
}

/// Loads a run's learned policy as Table 1 evaluates it: the DP with the evaluation's noise
/// seed, the PPO checkpoint of the policy's stage (checked against the stage's mode and the
/// task's dimensions) and, for the residuals, the run's DP. `checkpoint` names another
/// checkpoint (a DP checkpoint for `dp` / `dp-clean`, a PPO checkpoint for the others).
///
/// Errors: `expert` (not a learned policy), a missing artifact (with the command that makes
/// it), a checkpoint of another mode, shape or observation frame.
pub fn load_policy(
    cfg: &ExperimentConfig,
    run: &RunDir,
    policy: PolicyKind,
    checkpoint: Option<&Path>,
) -> Result<LoadedPolicy> {
    let dp_seed = cfg.stage_seed(seed_index::DP_NOISE + seed_index::EVAL);
    let given = |what: &'static str| -> Result<Option<PathBuf>> {
        match checkpoint {
            Some(p) => require(p.to_path_buf(), what, "check the --checkpoint path").map(Some),
            None => Ok(None),
        }
    };
    let dp_alone = |base: DiffusionPolicy| LoadedPolicy {
        residual: None,
        base: Some(base),
        alpha: 1.0,
        exec_horizon: cfg.dp.exec_horizon,
    };
    match policy {
        PolicyKind::Expert => Err(ExperimentError::ConfigRange {
            key: "policy".into(),
            reason: "expert is the run's demonstrator, not a learned policy".into(),
        }),
        PolicyKind::Dp => Ok(dp_alone(match given("diffusion-policy checkpoint")? {
            Some(p) => load_dp_file(cfg, &p, dp_seed)?,
            None => load_dp(cfg, run, dp_seed)?,
        })),
        PolicyKind::DpClean => {
            let clean = clean_run(run);
            let ccfg = require(
                clean.config(),
                "clean-demos run",
                "run `resdock reproduce` (it trains the clean-demos DP in clean/)",
            )
            .and_then(|_| clean.load_config())?;
            Ok(dp_alone(match given("diffusion-policy checkpoint")? {
                Some(p) => load_dp_file(&ccfg, &p, dp_seed)?,
                None => load_dp(&ccfg, &clean, dp_seed)?,
            }))
        }
        p => {
            let stage = p.stage().expect("learned policy");
            // The paper-log-std row's checkpoint is in its sub-run; its DP is the run's own.
            let ck_run = if p == PolicyKind::ResiPaper {
                paper_std_run(run)
            } else {
                run.clone()
            };
            let hint = if p == PolicyKind::ResiPaper {
                "run `resdock reproduce` (it trains the paper-log-std residual in resi-paper/)"
                    .to_string()
            } else {
                format!("run `resdock train-{}` first", cli_train_name(stage))
            };
            let path = match given("PPO checkpoint")? {
                Some(p) => p,
                None => require(ck_run.ppo_final(stage), "PPO checkpoint", &hint)?,
            };
            let ck = resdock_ppo::Checkpoint::load(&path)?;
            check_ppo_checkpoint(cfg, stage, &ck, &path, p)?;
            let base = match stage {
                PpoStage::Scratch => None,
                _ => Some(load_dp(cfg, run, dp_seed)?),
            };
            Ok(LoadedPolicy {
                alpha: ck.config.effective_alpha(),
                exec_horizon: ck.config.exec_horizon,
                residual: Some(ck),
                base,
            })
        }
    }
}

/// Errors unless a PPO checkpoint is of the stage's mode (a C-Resi checkpoint is not evaluated
/// as Resi) and of the docking task's dimensions.
fn check_ppo_checkpoint(
    cfg: &ExperimentConfig,
    stage: PpoStage,
    ck: &resdock_ppo::Checkpoint,
    path: &Path,
    policy: PolicyKind,
) -> Result<()> {
    let mode = |m: resdock_ppo::ResidualMode| {
        serde_json::to_value(m)
            .ok()
            .and_then(|v| v.as_str().map(str::to_owned))
            .unwrap_or_else(|| format!("{m:?}"))
    };
    let mismatch = |reason: String| {
        Err(ExperimentError::CheckpointMismatch {
            path: path.to_path_buf(),
            reason,
        })
    };
    let want = cfg.ppo(stage).mode;
    if ck.config.mode != want {
        return mismatch(format!(
            "it is a `{}` PPO checkpoint, `--policy {}` needs `{}`",
            mode(ck.config.mode),
            policy.name(),
            mode(want)
        ));
    }
    let (d_o, d_a) = (
        resdock_task::observation::OBS_DIM,
        resdock_task::action::ACTION_DIM,
    );
    if (ck.agent.obs_dim(), ck.agent.action_dim()) != (d_o, d_a) {
        return mismatch(format!(
            "its observation / action dimensions are {} / {}, the docking task's are {d_o} / {d_a}",
            ck.agent.obs_dim(),
            ck.agent.action_dim()
        ));
    }
    Ok(())
}

/// The CLI spelling of a stage's training command.
pub fn cli_train_name(stage: PpoStage) -> &'static str {
    match stage {
        PpoStage::Residual => "residual --mode per-step",
        PpoStage::Chunk => "residual --mode chunk",
        PpoStage::Scratch => "scratch",
    }
}

/// The run's demonstrator (`demos.operator`) on the held-out seeds: one `DockingEnv` per
/// thread, the operator drawn from `derive_seed(seed, 0xE)` as in
/// [`resdock_task::run_operator_episode`].
fn evaluate_expert(
    cfg: &ExperimentConfig,
    seeds: &[u64],
    pb: &indicatif::ProgressBar,
    out: &Path,
) -> Result<EvalReport> {
    let threads = cfg.budget.threads().min(seeds.len()).max(1);
    let done = std::sync::atomic::AtomicUsize::new(0);
    let (done, kill_key) = (&done, out.with_extension("").display().to_string());
    let kill_key = &kill_key;
    let results: Vec<Result<Vec<(usize, EpisodeOutcome)>>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|w| {
                s.spawn(move || -> Result<Vec<(usize, EpisodeOutcome)>> {
                    let mut env = DockingEnv::new(cfg.task.clone())?;
                    let mut expert =
                        resdock_task::make_operator(cfg.demos.operator, &cfg.demos.human, &env)?;
                    let mut out = Vec::new();
                    for (k, &seed) in seeds.iter().enumerate().skip(w).step_by(threads) {
                        let (mut obs, _) = env.reset(Some(seed))?;
                        expert.reset(derive_seed(seed, 0xE));
                        let (mut steps, mut ret) = (0u32, 0f64);
                        loop {
                            let a = expert.act(&obs);
                            let st = env.step(&a)?;
                            steps += 1;
                            ret += st.reward as f64;
                            obs = st.obs;
                            if st.terminated || st.truncated {
                                let label = st.info.metrics.failure.map(|f| f.name().to_string());
                                out.push((
                                    k,
                                    EpisodeOutcome {
                                        seed,
                                        success: st.info.success,
                                        steps,
                                        episode_return: ret,
                                        label,
                                    },
                                ));
                                break;
                            }
                        }
                        pb.inc(1);
                        let k = done.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1;
                        resdock_env::kill_point("eval", &format!("{kill_key}/episode_{k}"));
                    }
                    Ok(out)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join().unwrap_or_else(|_| {
                    Err(ExperimentError::ConfigRange {
                        key: "expert".into(),
                        reason: "worker panicked".into(),
                    })
                })
            })
            .collect()
    });
    let mut all = Vec::new();
    for r in results {
        all.extend(r?);
    }
    all.sort_by_key(|(k, _)| *k);
    Ok(EvalReport::from_episodes(
        all.into_iter().map(|(_, e)| e).collect(),
    ))
}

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
    pub report: crate::report::ReportSummary,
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
        if (p == PolicyKind::DpClean && !with_clean)
            || (p == PolicyKind::ResiPaper && !with_paper_std)
        {
            continue;
        }
        if resume && eval_complete(run, p.name()) {
            evals.push((p, crate::report::read_eval_csv(&run.eval_csv(p.name()))?));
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
    let report = crate::report::write_report(run.root(), rep)?;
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

/// Whether the evaluation `eval/<out>` is complete: its CSV and, written last, its JSON exist.
fn eval_complete(run: &RunDir, out: &str) -> bool {
    run.eval_csv(out).exists() && run.eval_dir().join(format!("{out}.json")).exists()
}

/// The run directory of the clean-demos ablation: `clean/` inside the run.
pub fn clean_run(run: &RunDir) -> RunDir {
    RunDir::new(run.root().join("clean"))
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

/// The run directory of the paper-log-std ablation: `resi-paper/` inside the run.
pub fn paper_std_run(run: &RunDir) -> RunDir {
    RunDir::new(run.root().join("resi-paper"))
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The paper-log-std ablation changes Resi's exploration and nothing else (its seeds, its
    /// budget, every other section are the run's), runs only when Resi explores otherwise, and
    /// does not nest itself or the clean-demos DP.
    #[test]
    fn the_paper_log_std_ablation_changes_one_setting() {
        let cfg = ExperimentConfig::embedded_default().unwrap();
        assert!(paper_std_ablation(&cfg));
        let p = paper_std_config(&cfg);
        assert_eq!(
            p.residual.log_std_init,
            resdock_ppo::PpoConfig::default().log_std_init
        );
        assert_ne!(p.residual.log_std_init, cfg.residual.log_std_init);
        let mut back = p.clone();
        back.residual.log_std_init = cfg.residual.log_std_init;
        back.ablations = cfg.ablations.clone();
        back.demos.clean_ablation = cfg.demos.clean_ablation;
        assert_eq!(back, cfg);
        assert!(!paper_std_ablation(&p));
        let mut at_paper = cfg.clone();
        at_paper.residual.log_std_init = -3.0;
        assert!(!paper_std_ablation(&at_paper));
        at_paper.residual.log_std_init = -1.0;
        at_paper.ablations.resi_paper_log_std = false;
        assert!(!paper_std_ablation(&at_paper));
        p.validate().unwrap();
    }
    use resdock_diffusion::{MinMaxNormalizer, TrainConfig, UnetConfig};
    use resdock_task::ObservationFrame;

    /// A DP checkpoint trained on one observation frame is refused, by name, by a run whose task
    /// uses the other; one from the same frame, and an untagged (older) one, load.
    #[test]
    fn a_dp_from_another_observation_frame_is_refused() {
        let cfg = ExperimentConfig::embedded_default().unwrap();
        assert_eq!(cfg.task.observation.frame, ObservationFrame::GoalRelative);
        let dir = std::env::temp_dir().join(format!("resdock-frame-tag-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let write = |tag: Option<ObservationFrame>, name: &str| {
            let unet = UnetConfig {
                down_dims: vec![16, 32],
                n_groups: 8,
                diffusion_step_embed_dim: 16,
                ..UnetConfig::default()
            };
            let mut pcfg = cfg.dp.policy_config(
                resdock_task::observation::OBS_DIM,
                resdock_task::action::ACTION_DIM,
            );
            pcfg.unet = UnetConfig {
                input_dim: pcfg.unet.input_dim,
                global_cond_dim: pcfg.unet.global_cond_dim,
                ..unet
            };
            if let Some(f) = tag {
                pcfg.data_tags.insert(FRAME_TAG.into(), frame_name(f));
            }
            let tr = DpTrainer::new(pcfg, TrainConfig::default(), &Device::Cpu).unwrap();
            let on = MinMaxNormalizer::from_min_max(vec![-1.0; 20], vec![1.0; 20]).unwrap();
            let an = MinMaxNormalizer::from_min_max(vec![-1.0; 6], vec![1.0; 6]).unwrap();
            let path = dir.join(name);
            tr.checkpoint(on, an, 0).unwrap().save(&path).unwrap();
            path
        };
        let world = write(Some(ObservationFrame::World), "world.safetensors");
        let err = load_dp_file(&cfg, &world, 0).unwrap_err();
        assert!(
            matches!(err, ExperimentError::CheckpointMismatch { .. }),
            "{err}"
        );
        assert!(
            err.to_string().contains("`world`") && err.to_string().contains("goal-relative"),
            "{err}"
        );
        load_dp_file(
            &cfg,
            &write(Some(ObservationFrame::GoalRelative), "goal.safetensors"),
            0,
        )
        .unwrap();
        load_dp_file(&cfg, &write(None, "untagged.safetensors"), 0).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
