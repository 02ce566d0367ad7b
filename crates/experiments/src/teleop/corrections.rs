//! `demos/corrections.safetensors`: the steps a person corrected while a policy drove (hold to
//! correct, as HIL-SERL's interventions), one dataset episode per contiguous corrected
//! segment: the observations, the executed actions (the policy's plus the person's, clipped
//! to the action box), and per segment its attempt, reset seed, first step, the policy and, per
//! step, the person's own command. Rewritten whole, atomically, after each attempt.

use std::collections::BTreeMap;
use std::path::Path;

use resdock_env::EpisodeDataset;
use resdock_task::observation::OBS_DIM;
use resdock_task::DockingConfig;
use serde::{Deserialize, Serialize};

use crate::error::{ExperimentError, Result};

/// The format tag in the file's metadata.
pub const CORRECTIONS_FORMAT: &str = "resdock-corrections-v1";

/// One contiguous run of corrected steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CorrectionSegment {
    /// The attempt.
    pub attempt: u64,
    /// Its reset seed.
    pub seed: u64,
    /// The attempt's step at which the segment begins (0-based).
    pub first_step: usize,
    /// The policy that drove.
    pub policy: String,
    /// Whether the attempt ended docked.
    pub attempt_success: bool,
    /// The person's command on each step of the segment (normalised, before the sum).
    pub human: Vec<[f32; 6]>,
    /// `[T, 20]` observations.
    #[serde(skip)]
    pub obs: Vec<f32>,
    /// `[T, 6]` executed actions.
    #[serde(skip)]
    pub actions: Vec<f32>,
}

/// Appends `segments` to the corrections file at `path` (created if missing; an existing one
/// must be of the same task). Returns the segments in the file.
pub fn append_corrections(
    path: &Path,
    task: &DockingConfig,
    segments: &[CorrectionSegment],
) -> Result<usize> {
    let bad = |reason: String| ExperimentError::Teleop { reason };
    let toml = task.to_toml_string();
    let (mut obs, mut actions, mut ends, mut meta, mut listed) = if path.exists() {
        let ds = EpisodeDataset::load(path)?;
        if ds.metadata().get("task_config") != Some(&toml) {
            return Err(bad(format!(
                "{} holds corrections of another task configuration",
                path.display()
            )));
        }
        let listed: Vec<CorrectionSegment> =
            serde_json::from_str(ds.metadata().get("segments").map_or("[]", String::as_str))
                .map_err(|e| bad(format!("{}: segments: {e}", path.display())))?;
        (
            ds.obs().to_vec(),
            ds.actions().to_vec(),
            ds.episode_ends().to_vec(),
            ds.metadata().clone(),
            listed,
        )
    } else {
        let mut meta = BTreeMap::new();
        meta.insert("format".to_string(), CORRECTIONS_FORMAT.to_string());
        meta.insert("task_config".to_string(), toml);
        (Vec::new(), Vec::new(), Vec::new(), meta, Vec::new())
    };
    for s in segments {
        let t = s.human.len();
        if t == 0 || s.obs.len() != t * OBS_DIM || s.actions.len() != t * 6 {
            return Err(bad(format!(
                "a correction segment of {t} steps with {} observation and {} action values",
                s.obs.len(),
                s.actions.len()
            )));
        }
        obs.extend_from_slice(&s.obs);
        actions.extend_from_slice(&s.actions);
        ends.push(obs.len() / OBS_DIM);
        listed.push(s.clone());
    }
    meta.insert(
        "segments".to_string(),
        serde_json::to_string(&listed).map_err(|e| bad(format!("segments to JSON: {e}")))?,
    );
    let n = ends.len();
    EpisodeDataset::new(OBS_DIM, 6, obs, actions, ends, meta)?.save(path)?;
    Ok(n)
}
