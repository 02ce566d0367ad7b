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
    /// An error of the shared residual layer that is none of the above.
    #[error(transparent)]
    Residual(resdock_residual::ResidualError),
    /// An error of the tensor library.
    #[error("tensor backend: {0}")]
    Candle(#[from] candle_core::Error),
}

impl From<resdock_residual::ResidualError> for PpoError {
    /// The shared layer's configuration, shape and finiteness errors are PPO's own kinds; a
    /// learner error raised by PPO's network inside a shared loop is unwrapped back.
    fn from(e: resdock_residual::ResidualError) -> Self {
        use resdock_residual::ResidualError as R;
        match e {
            R::InvalidConfig { key, reason } => PpoError::InvalidConfig { key, reason },
            R::ShapeMismatch {
                what,
                expected,
                got,
            } => PpoError::ShapeMismatch {
                what,
                expected,
                got,
            },
            R::NonFinite { what, index, value } => PpoError::NonFinite { what, index, value },
            R::Env(e) => PpoError::Env(e),
            R::Learner(b) => match b.downcast::<PpoError>() {
                Ok(p) => *p,
                Err(b) => PpoError::Residual(R::Learner(b)),
            },
            other => PpoError::Residual(other),
        }
    }
}

impl From<PpoError> for resdock_residual::ResidualError {
    fn from(e: PpoError) -> Self {
        resdock_residual::ResidualError::Learner(Box::new(e))
    }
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

pub(crate) fn invalid(key: &'static str, reason: impl Into<String>) -> PpoError {
    PpoError::InvalidConfig {
        key,
        reason: reason.into(),
    }
}
