//! The error type of the diffusion layer.

/// Errors of the diffusion policy: bad configuration, bad shapes, data problems, checkpoint
/// mismatches, and failures of the tensor backend (candle) or of I/O.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DiffusionError {
    /// A configuration value was out of range or inconsistent with another one.
    #[error("invalid config `{key}`: {reason}")]
    InvalidConfig {
        /// The configuration key.
        key: &'static str,
        /// Why it is invalid, with the value.
        reason: String,
    },
    /// A tensor or slice had the wrong shape or length.
    #[error("{what}: expected shape {expected:?}, got {got:?}")]
    ShapeMismatch {
        /// What was being checked (e.g. "unet input").
        what: &'static str,
        /// The expected shape (dimensions; `usize::MAX` marks "any").
        expected: Vec<usize>,
        /// The shape that was given.
        got: Vec<usize>,
    },
    /// A value was NaN or infinite where a finite number is required.
    #[error("{what}[{index}] is not finite ({value})")]
    NonFinite {
        /// What was being checked.
        what: &'static str,
        /// Flat index of the first offending element.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// A diffusion timestep outside `0..num_train_timesteps`.
    #[error("timestep {t} out of range (the schedule has {num_train_timesteps} steps)")]
    TimestepOutOfRange {
        /// The timestep given.
        t: usize,
        /// The number of training timesteps of the schedule.
        num_train_timesteps: usize,
    },
    /// The demonstration data cannot be used (empty, bad episode ends, …).
    #[error("invalid dataset: {reason}")]
    InvalidDataset {
        /// What is wrong with it.
        reason: String,
    },
    /// A checkpoint is corrupt, incomplete, or does not match what the caller expected.
    #[error("checkpoint {path}: {reason}")]
    Checkpoint {
        /// The checkpoint file.
        path: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A checkpoint's stored tensor does not have the shape its configuration implies.
    #[error("checkpoint {path}: tensor `{name}`: expected shape {expected:?}, found {found:?}")]
    CheckpointShape {
        /// The checkpoint file.
        path: String,
        /// The tensor's key.
        name: String,
        /// The shape the configuration implies.
        expected: Vec<usize>,
        /// The shape stored in the file.
        found: Vec<usize>,
    },
    /// Training diverged (a non-finite loss).
    #[error("training diverged at step {step}: loss = {loss}")]
    Diverged {
        /// The optimisation step.
        step: usize,
        /// The loss value.
        loss: f64,
    },
    /// The tensor backend failed.
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
    /// An I/O operation failed.
    #[error("i/o on {path}: {source}")]
    Io {
        /// The file involved.
        path: String,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A thread pool could not be built.
    #[error("thread pool: {0}")]
    ThreadPool(#[from] rayon::ThreadPoolBuildError),
    /// An error of the MDP layer (e.g. reading a demonstration file).
    #[error("env layer: {0}")]
    Env(#[from] resdock_env::EnvError),
}

/// The result type of the diffusion layer.
pub type Result<T, E = DiffusionError> = std::result::Result<T, E>;

/// Checks that every element of `x` is finite; reports the first one that is not.
pub(crate) fn check_finite(what: &'static str, x: &[f32]) -> Result<()> {
    match x.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(index) => Err(DiffusionError::NonFinite {
            what,
            index,
            value: x[index] as f64,
        }),
    }
}

/// Checks a flat slice length.
pub(crate) fn check_len(what: &'static str, expected: usize, got: usize) -> Result<()> {
    if expected == got {
        Ok(())
    } else {
        Err(DiffusionError::ShapeMismatch {
            what,
            expected: vec![expected],
            got: vec![got],
        })
    }
}
