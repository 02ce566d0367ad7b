//! Stage 3, `eval`: a policy on the held-out Table 1 seeds (or an override of them), with the
//! gallery of episodes recorded as the evaluation plays them.

use std::path::{Path, PathBuf};

use resdock_env::{derive_seed, Env};
use resdock_ppo::{EpisodeOutcome, EvalReport, OnEpisode};
use resdock_task::DockingEnv;

use crate::config::ExperimentConfig;
use crate::error::{write_atomic, write_json, ExperimentError, Result};
use crate::policies::{chosen_checkpoint, load_policy};
use crate::policy_kind::PolicyKind;
use crate::progress::Reporter;
use crate::replay::{recording_venv, GalleryFile, GalleryRecorder, GALLERY_FORMAT};
use crate::rundir::{RunDir, StageClock};
use crate::runfiles::eval::eval_csv_text;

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
            let mut venv = recording_venv(cfg)?;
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
            let file = GalleryFile {
                format: GALLERY_FORMAT.into(),
                episodes,
            };
            let path = run.eval_dir().join(format!("{out}.{kind}.json"));
            let bytes = serde_json::to_vec(&file).map_err(|source| ExperimentError::Json {
                path: path.clone(),
                source,
            })?;
            write_atomic(&path, &bytes)?;
        }
    }
    write_atomic(&csv_path, eval_csv_text(&report).as_bytes())?;
    let steps: u64 = report.episodes.iter().map(|e| e.steps as u64).sum();
    run.record_timing(&name, &t, steps as f64, "env steps")?;
    // Last: the JSON marks the evaluation complete (`reproduce --resume` redoes one without).
    write_json(&run.eval_dir().join(format!("{out}.json")), &report)?;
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
                                out.push((
                                    k,
                                    EpisodeOutcome::new(
                                        seed,
                                        st.info.success,
                                        steps,
                                        ret,
                                        &st.info.metrics,
                                    ),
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
