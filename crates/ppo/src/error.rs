//! The error type of the PPO learner.

use std::path::PathBuf;

/// Errors of the PPO learner: bad configuration, shapes, non-finite numbers, checkpoint and
/// file problems, and failures of the layers below (the MDP layer, candle).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PpoError {
    /// A configuration value was out of range or inconsistent with the env.
    #[error("invalid config `{key}`: {reason}")]
    InvalidConfig {
        /// The name of the configuration key.
        key: &'static str,
        /// Why it is invalid, with the value.
        reason: String,
    },
    /// A slice or batch had the wrong length.
    #[error("{what}: expected length {expected}, got {got}")]
    ShapeMismatch {
        /// What was checked.
        what: &'static str,
        /// The expected length.
        expected: usize,
        /// The given length.
        got: usize,
    },
    /// A number that must be finite was NaN or infinite (a diverged loss, a NaN observation).
    #[error("{what} is not finite ({value}) at index {index}")]
    NonFinite {
        /// What was checked.
        what: &'static str,
        /// Flat index of the first offending element (0 for a scalar).
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// A checkpoint file is missing a tensor, has a wrong shape or a corrupt header.
    #[error("checkpoint {path:?}: {reason}")]
    Checkpoint {
        /// The checkpoint file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// Reading or writing a file failed.
    #[error("i/o on {path:?}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// Training was asked to stop (`TrainOptions::stop`) before its budget was spent; the
    /// state after the last finished iteration was saved to `checkpoint` (if a run directory
    /// was given), from which training resumes.
    #[error("training stopped after iteration {iteration} ({env_steps} env steps){}", match checkpoint { Some(p) => format!("; resume from {}", p.display()), None => String::new() })]
    Interrupted {
        /// Iterations completed.
        iteration: usize,
        /// Env steps consumed.
        env_steps: u64,
        /// The checkpoint written at the stop.
        checkpoint: Option<PathBuf>,
    },
    /// An error of the MDP layer (env, vector env, base policy).
    #[error(transparent)]
    Env(#[from] resdock_env::EnvError),
    /// An error of the tensor library.
    #[error("tensor backend: {0}")]
    Candle(#[from] candle_core::Error),
}

/// The result type of the PPO learner.
pub type Result<T, E = PpoError> = std::result::Result<T, E>;

pub(crate) fn check_len(what: &'static str, expected: usize, got: usize) -> Result<()> {
    if expected == got {
        Ok(())
    } else {
        Err(PpoError::ShapeMismatch {
            what,
            expected,
            got,
        })
    }
}

pub(crate) fn check_finite(what: &'static str, x: &[f32]) -> Result<()> {
    match x.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(index) => Err(PpoError::NonFinite {
            what,
            index,
            value: x[index] as f64,
        }),
    }
}

pub(crate) fn invalid(key: &'static str, reason: impl Into<String>) -> PpoError {
    PpoError::InvalidConfig {
        key,
        reason: reason.into(),
    }
}
