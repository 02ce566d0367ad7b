//! The experiments layer's typed errors.

use std::path::PathBuf;

/// Everything that can go wrong in a pipeline stage.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExperimentError {
    /// A config file or text that is empty, not valid TOML, or has a value of the wrong type.
    #[error("config {origin}: {message}")]
    ConfigParse {
        /// Where the text came from.
        origin: String,
        /// The parser's message.
        message: String,
    },
    /// A key that the experiment config does not know.
    #[error("config {origin}: unknown key `{key}`{hint}")]
    UnknownKey {
        /// Where the text came from.
        origin: String,
        /// The dotted key.
        key: String,
        /// Why, when the key exists elsewhere.
        hint: String,
    },
    /// A value out of its valid range.
    #[error("config: `{key}` {reason}")]
    ConfigRange {
        /// The dotted key.
        key: String,
        /// Why it is invalid.
        reason: String,
    },
    /// A stage's input that is not there yet.
    #[error("missing {what} {path}: {hint}")]
    MissingArtifact {
        /// What it is.
        what: &'static str,
        /// Where it was expected.
        path: PathBuf,
        /// Which stage produces it.
        hint: String,
    },
    /// `resdock teleop` cannot go on (the device, the live view, the run).
    #[error("teleop: {reason}")]
    Teleop {
        /// Why.
        reason: String,
    },
    /// A replay that cannot be made as asked (an episode index out of range, a scene the viewer
    /// cannot draw, embedded text that would end the page's script).
    #[error("replay: {reason}")]
    Replay {
        /// What is wrong.
        reason: String,
    },
    /// A checkpoint that loads but was trained for a different setting than the run's.
    #[error("checkpoint {path} does not fit this run: {reason}")]
    CheckpointMismatch {
        /// The checkpoint.
        path: PathBuf,
        /// What differs.
        reason: String,
    },
    /// A demonstration file that loads but cannot train the run's DP (another task's
    /// dimensions, no episodes).
    #[error("demonstrations {path} cannot train this run's DP: {reason}")]
    UnusableDemos {
        /// The dataset.
        path: PathBuf,
        /// What differs.
        reason: String,
    },
    /// A malformed CSV file.
    #[error("{path}:{line}: {reason}")]
    Csv {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// A file-system error.
    #[error("{path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// An evaluation seed that a training stage also used.
    #[error("evaluation seed {seed} is also a {stage} seed: the held-out seeds must be disjoint from training")]
    SeedOverlap {
        /// The seed.
        seed: u64,
        /// Which training stage.
        stage: &'static str,
    },
    /// A result could not be serialised (a run file is never written empty in its place).
    #[error("{path}: cannot serialise: {source}")]
    Json {
        /// The file it was for.
        path: PathBuf,
        /// The cause.
        source: serde_json::Error,
    },
    /// Drawing a figure failed.
    #[error("plot {path}: {reason}")]
    Plot {
        /// The output file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// The task layer.
    #[error(transparent)]
    Task(#[from] resdock_task::TaskError),
    /// The MDP layer.
    #[error(transparent)]
    Env(#[from] resdock_env::EnvError),
    /// The diffusion policy.
    #[error(transparent)]
    Diffusion(#[from] resdock_diffusion::DiffusionError),
    /// The PPO learner.
    #[error(transparent)]
    Ppo(#[from] resdock_ppo::PpoError),
    /// The off-policy residual learners.
    #[error(transparent)]
    OffPolicy(#[from] resdock_offpolicy::OffPolicyError),
    /// An error of the layer every residual learner shares (composition, evaluation).
    #[error(transparent)]
    Residual(#[from] resdock_residual::ResidualError),
    /// The LeRobot dataset writer.
    #[cfg(feature = "lerobot")]
    #[error(transparent)]
    LeRobot(#[from] resdock_lerobot::LeRobotError),
}

/// The experiments layer's result type.
pub type Result<T, E = ExperimentError> = std::result::Result<T, E>;

pub(crate) fn io_err(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> ExperimentError {
    let path = path.into();
    move |source| ExperimentError::Io { path, source }
}

/// Writes `bytes` to `path` atomically and durably ([`resdock_env::write_atomic`]: a synced
/// temp file in the same directory, a rename, a synced directory), creating the directory if
/// needed. A reader, and a run resumed after a kill at any instant, sees the old file or the
/// whole new one; a failed write (a full disk) leaves no temp file behind.
pub fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    }
    resdock_env::write_atomic(path, bytes).map_err(|e| ExperimentError::Io {
        path: e.path,
        source: e.source,
    })
}

/// Writes `v` as pretty-printed JSON to `path` with [`write_atomic`]. A value that does not
/// serialise is an error, never an empty file (an `eval/<policy>.json` marks an evaluation
/// complete, so an empty one would pass a failure off as a result).
pub(crate) fn write_json<T: serde::Serialize>(path: &std::path::Path, v: &T) -> Result<()> {
    let bytes = serde_json::to_vec_pretty(v).map_err(|source| ExperimentError::Json {
        path: path.to_path_buf(),
        source,
    })?;
    write_atomic(path, &bytes)
}
