//! Which episodes `resdock replay` shows: a dataset's demonstration, or one seed of one or more
//! policies of a run, each the Table 1 evaluation's own recording where it kept that seed and
//! simulated on one env otherwise.

use std::path::PathBuf;

use super::episode::ReplayEpisode;
use super::in_eval::recorded_episode;
use super::record::{record_demo_episode, record_policy_episode};
use crate::config::ExperimentConfig;
use crate::error::Result;
use crate::policy_kind::PolicyKind;
use crate::rundir::RunDir;

/// What to replay.
#[derive(Debug, Clone)]
pub enum ReplayRequest {
    /// Demonstration `index` of the dataset at `dataset`.
    Demo {
        /// The dataset (`demos/demos.safetensors` layout).
        dataset: PathBuf,
        /// The episode's index in it.
        index: usize,
    },
    /// Seed `seed` of each policy in turn (two or more: drawn together, the later as ghosts).
    Policies {
        /// The policies, in drawing order.
        policies: Vec<PolicyKind>,
        /// The episode's reset seed.
        seed: u64,
        /// Another checkpoint than the run's (never a recording then).
        checkpoint: Option<PathBuf>,
    },
}

/// How a replayed episode was obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReplayOrigin {
    /// The Table 1 evaluation's episode as it recorded it.
    Recorded,
    /// Simulated on one env now (a DP-based policy then draws its DDIM noise for one env).
    Simulated,
    /// A dataset's demonstration, replayed.
    Demonstration,
}

impl ReplayOrigin {
    /// The phrase the CLI prints.
    pub fn describe(self) -> &'static str {
        match self {
            Self::Recorded => "the Table 1 evaluation's episode, as recorded",
            Self::Simulated => "simulated on one env",
            Self::Demonstration => "a recorded demonstration, replayed",
        }
    }
}

/// The episodes of `request` from run `run` (config `cfg`), with how each was obtained.
pub fn replay_episodes(
    cfg: &ExperimentConfig,
    run: &RunDir,
    request: &ReplayRequest,
) -> Result<Vec<(ReplayEpisode, ReplayOrigin)>> {
    match request {
        ReplayRequest::Demo { dataset, index } => Ok(vec![(
            record_demo_episode(cfg, dataset, *index)?,
            ReplayOrigin::Demonstration,
        )]),
        ReplayRequest::Policies {
            policies,
            seed,
            checkpoint,
        } => policies
            .iter()
            .map(|&p| {
                let kept = match checkpoint {
                    None => recorded_episode(run, p, *seed)?,
                    Some(_) => None,
                };
                Ok(match kept {
                    Some(ep) => (ep, ReplayOrigin::Recorded),
                    None => (
                        record_policy_episode(cfg, run, p, *seed, checkpoint.as_deref())?,
                        ReplayOrigin::Simulated,
                    ),
                })
            })
            .collect(),
    }
}

/// The page title of a replay of `episodes` from the run at `run`.
pub fn replay_title(episodes: &[ReplayEpisode], run: &RunDir) -> String {
    format!(
        "resdock replay — {} — {}",
        episodes
            .iter()
            .map(|e| e.label.as_str())
            .collect::<Vec<_>>()
            .join(" vs "),
        run.root().display()
    )
}
