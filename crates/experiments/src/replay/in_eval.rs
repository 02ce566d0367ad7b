//! Recording the gallery inside the Table 1 evaluation itself.
//!
//! A DP-based policy draws its DDIM noise across the evaluation's `num_envs` slots, so a
//! re-simulation of one seed on one env can end differently from the evaluation's row. The
//! gallery is therefore recorded in the batched evaluation: every env of the evaluation's vector
//! env is a [`RecordingEnv`], which keeps a [`ReplayFrame`] per control step of the episode it
//! plays, and a [`GalleryRecorder`] (the evaluation's [`EvalObserver`]) adds the residual the
//! policy applied on each step and, when an episode ends, keeps it if it is the first (in
//! evaluation order) of its outcome class: success or its failure class. Asked to
//! ([`GalleryRecorder::keeping_failures`], `resdock eval --record-failures`), it also keeps
//! every failed episode, for a failure analysis over all of them rather than one per class.
//! What it keeps are the evaluation's own episodes, the same batch and the same noise draws,
//! so each one ends as its Table 1 row says.

use resdock_env::{BoxSpace, Env, Info, ParallelVecEnv, Step};
use resdock_ppo::{ComposedPolicy, EpisodeOutcome, EvalObserver};
use resdock_task::{DockingConfig, DockingEnv, DockingMetrics, FailureClass};
use serde::{Deserialize, Serialize};

use super::episode::{ReplayEpisode, ReplayFrame};
use super::record::{a6, reset_frame, step_frame, tolerances};
use crate::config::ExperimentConfig;
use crate::error::{ExperimentError, Result};
use crate::policy_kind::PolicyKind;

/// The format tag of a gallery file (`eval/<policy>.gallery.json`, and
/// `eval/<policy>.failures.json` for every failed episode).
pub const GALLERY_FORMAT: &str = "resdock-gallery/1";

/// A docking env that records the episode it plays, a frame per control step (frame 0 after
/// the reset), and keeps the last finished episode until the next one ends. It steps exactly
/// as the [`DockingEnv`] it wraps: recording only reads the simulator's state.
pub struct RecordingEnv {
    inner: DockingEnv,
    current: Vec<ReplayFrame>,
    finished: Option<FinishedEpisode>,
}

/// An episode a [`RecordingEnv`] played to its end.
#[derive(Debug, Clone)]
pub struct FinishedEpisode {
    /// Its frames (the residual of each left at 0: the env does not know it).
    pub frames: Vec<ReplayFrame>,
    /// Whether it ended in success.
    pub success: bool,
    /// Its failure class, when it failed.
    pub failure: Option<FailureClass>,
}

impl RecordingEnv {
    /// A recording docking env of `task`.
    pub fn new(task: DockingConfig) -> resdock_task::Result<Self> {
        Ok(Self {
            inner: DockingEnv::new(task)?,
            current: Vec::new(),
            finished: None,
        })
    }

    /// The last episode played to its end (`None` before the first one ends).
    pub fn finished(&self) -> Option<&FinishedEpisode> {
        self.finished.as_ref()
    }
}

impl Env for RecordingEnv {
    type Metrics = DockingMetrics;

    fn observation_space(&self) -> &BoxSpace {
        self.inner.observation_space()
    }

    fn action_space(&self) -> &BoxSpace {
        self.inner.action_space()
    }

    fn reset(
        &mut self,
        seed: Option<u64>,
    ) -> resdock_env::Result<(Vec<f32>, Info<DockingMetrics>)> {
        let out = self.inner.reset(seed)?;
        self.current.clear();
        self.current.push(reset_frame(&self.inner));
        Ok(out)
    }

    fn step(&mut self, action: &[f32]) -> resdock_env::Result<Step<DockingMetrics>> {
        let st = self.inner.step(action)?;
        let k = self.current.len();
        self.current
            .push(step_frame(&self.inner, k, &st, a6(action), [0.0; 6]));
        if st.terminated || st.truncated {
            self.finished = Some(FinishedEpisode {
                frames: std::mem::take(&mut self.current),
                success: st.info.success,
                failure: st.info.metrics.failure,
            });
        }
        Ok(st)
    }
}

/// The run's vector env for an evaluation that records its gallery: `budget.num_envs`
/// [`RecordingEnv`]s on `budget.threads` threads, as [`crate::make_venv`] builds the
/// plain one.
pub fn recording_venv(cfg: &ExperimentConfig) -> Result<ParallelVecEnv<RecordingEnv>> {
    crate::policies::venv_of(cfg, RecordingEnv::new)
}

/// The outcome class a gallery keeps one episode of: `success` or the failure class's name
/// (`failed` for a failure the task did not classify).
pub fn outcome_class(outcome: &EpisodeOutcome) -> String {
    if outcome.success {
        "success".into()
    } else {
        outcome.label.clone().unwrap_or_else(|| "failed".into())
    }
}

/// The evaluation's observer that keeps, per outcome class, the first episode in evaluation
/// order (the smallest seed index), recorded as the evaluation played it.
pub struct GalleryRecorder {
    policy: PolicyKind,
    tolerances: (f64, f64, u32),
    /// Per slot: `α·u` of each step of the episode it plays.
    residuals: Vec<Vec<[f32; 6]>>,
    /// Per class: the seed index and the episode.
    kept: Vec<(String, usize, ReplayEpisode)>,
    /// Every failed episode with its seed index, when asked for (`None`: not kept).
    failures: Option<Vec<(usize, ReplayEpisode)>>,
    error: Option<String>,
}

impl GalleryRecorder {
    /// A recorder for `policy`'s evaluation on `num_envs` slots of `task`.
    pub fn new(policy: PolicyKind, task: &DockingConfig, num_envs: usize) -> Self {
        Self {
            policy,
            tolerances: tolerances(task),
            residuals: vec![Vec::new(); num_envs],
            kept: Vec::new(),
            failures: None,
            error: None,
        }
    }

    /// The same recorder that also keeps every failed episode ([`Self::into_parts`]).
    pub fn keeping_failures(mut self) -> Self {
        self.failures = Some(Vec::new());
        self
    }

    /// The kept episodes in evaluation order, or the inconsistency that stopped the recording
    /// (an internal invariant: the frames of an episode do not match its outcome).
    pub fn into_episodes(self) -> Result<Vec<ReplayEpisode>> {
        Ok(self.into_parts()?.0)
    }

    /// The gallery ([`Self::into_episodes`]) and, when kept, every failed episode, both in
    /// evaluation order.
    pub fn into_parts(self) -> Result<(Vec<ReplayEpisode>, Option<Vec<ReplayEpisode>>)> {
        if let Some(reason) = self.error {
            return Err(ExperimentError::Replay { reason });
        }
        let mut kept = self.kept;
        kept.sort_by_key(|k| k.1);
        let failures = self.failures.map(|mut f| {
            f.sort_by_key(|k| k.0);
            f.into_iter().map(|k| k.1).collect()
        });
        Ok((kept.into_iter().map(|k| k.2).collect(), failures))
    }
}

impl<'a> EvalObserver<ParallelVecEnv<RecordingEnv>, ComposedPolicy<'a>> for GalleryRecorder {
    fn acted(&mut self, policy: &ComposedPolicy<'a>, _actions: &[f32], running: &[Option<usize>]) {
        let r = policy.last_scaled_residuals();
        for (slot, k) in running.iter().enumerate() {
            if k.is_some() {
                self.residuals[slot].push(a6(&r[6 * slot..6 * slot + 6]));
            }
        }
    }

    fn ended(
        &mut self,
        venv: &ParallelVecEnv<RecordingEnv>,
        slot: usize,
        index: usize,
        outcome: &EpisodeOutcome,
        _done: usize,
    ) {
        let residuals = std::mem::take(&mut self.residuals[slot]);
        if self.error.is_some() {
            return;
        }
        let class = outcome_class(outcome);
        let at = self.kept.iter().position(|k| k.0 == class);
        let first_of_class = at.is_none_or(|i| self.kept[i].1 >= index);
        let keep_failure = self.failures.is_some() && !outcome.success;
        if !first_of_class && !keep_failure {
            return;
        }
        let fin = match venv.env(slot).map(RecordingEnv::finished) {
            Ok(Some(f)) => f,
            _ => {
                self.error = Some(format!("slot {slot} holds no finished episode"));
                return;
            }
        };
        let steps = outcome.steps as usize;
        if fin.frames.len() != steps + 1
            || residuals.len() != steps
            || fin.success != outcome.success
        {
            self.error = Some(format!(
                "seed {}: the recording ({} frames, {} residuals, success {}) does not match the \
                 evaluation's episode ({steps} steps, success {})",
                outcome.seed,
                fin.frames.len(),
                residuals.len(),
                fin.success,
                outcome.success
            ));
            return;
        }
        let mut frames = fin.frames.clone();
        for (f, r) in frames[1..].iter_mut().zip(&residuals) {
            f.residual = *r;
        }
        let episode = ReplayEpisode {
            label: format!("{} · seed {}", self.policy.name(), outcome.seed),
            policy: self.policy.name().to_string(),
            seed: outcome.seed,
            success: fin.success,
            failure: fin.failure.map(|f| f.name().to_string()),
            failure_phase: fin
                .failure
                .and_then(|f| f.phase())
                .map(|p| p.name().to_string()),
            tolerances: self.tolerances,
            frames,
        };
        if keep_failure {
            if let Some(f) = self.failures.as_mut() {
                f.push((index, episode.clone()));
            }
        }
        if first_of_class {
            match at {
                Some(i) => self.kept[i] = (class, index, episode),
                None => self.kept.push((class, index, episode)),
            }
        }
    }
}

/// A gallery file's contents: the evaluation's kept episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GalleryFile {
    /// [`GALLERY_FORMAT`].
    pub format: String,
    /// The kept episodes, in evaluation order.
    pub episodes: Vec<ReplayEpisode>,
}

/// Reads `eval/<policy>.gallery.json` (`None` when the evaluation recorded none: a run of an
/// older version, or the demonstrator, whose replay is its evaluation's episode exactly).
pub fn read_gallery_file(path: &std::path::Path) -> Result<Option<GalleryFile>> {
    if !path.exists() {
        return Ok(None);
    }
    let text = crate::runfiles::csv::read_text(path)?;
    let file: GalleryFile = serde_json::from_str(&text).map_err(|e| ExperimentError::Replay {
        reason: format!("{}: {e}", path.display()),
    })?;
    if file.format != GALLERY_FORMAT {
        return Err(ExperimentError::Replay {
            reason: format!(
                "{}: format `{}`, expected `{GALLERY_FORMAT}`",
                path.display(),
                file.format
            ),
        });
    }
    Ok(Some(file))
}

/// The episode of `policy` from reset seed `seed` as the run's Table 1 evaluation played it,
/// when its gallery or its file of failed episodes (`eval --record-failures`) kept that seed
/// (`None` otherwise).
pub fn recorded_episode(
    run: &crate::rundir::RunDir,
    policy: PolicyKind,
    seed: u64,
) -> Result<Option<ReplayEpisode>> {
    for kind in ["gallery", "failures"] {
        let path = run
            .eval_dir()
            .join(format!("{}.{kind}.json", policy.name()));
        if let Some(e) =
            read_gallery_file(&path)?.and_then(|f| f.episodes.into_iter().find(|e| e.seed == seed))
        {
            return Ok(Some(e));
        }
    }
    Ok(None)
}
