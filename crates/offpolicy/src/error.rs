//! The error type of the off-policy learners.

/// Errors of the off-policy learners: bad configuration, a transition of the wrong shape,
/// non-finite numbers, and failures of the layers below.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum OffPolicyError {
    /// A configuration value was out of range or inconsistent with the env.
    #[error("invalid config `{key}`: {reason}")]
    InvalidConfig {
        /// The name of the configuration key.
        key: &'static str,
        /// Why it is invalid, with the value.
        reason: String,
    },
    /// A transition, slice or batch had the wrong length.
    #[error("{what}: expected length {expected}, got {got}")]
    ShapeMismatch {
        /// What was checked.
        what: &'static str,
        /// The expected length.
        expected: usize,
        /// The given length.
        got: usize,
    },
    /// A number that must be finite was NaN or infinite.
    #[error("{what} is not finite ({value}) at index {index}")]
    NonFinite {
        /// What was checked.
        what: &'static str,
        /// Flat index of the first offending element (0 for a scalar).
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// An agent file is missing a tensor, has a wrong shape or a corrupt header.
    #[error("agent file {path:?}: {reason}")]
    AgentFile {
        /// The file.
        path: std::path::PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// Reading or writing a file failed.
    #[error("i/o on {path:?}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// An atomic file write failed (the target is left as it was).
    #[error(transparent)]
    Write(#[from] resdock_env::AtomicWriteError),
    /// An error of the MDP layer (env, vector env, base policy).
    #[error(transparent)]
    Env(#[from] resdock_env::EnvError),
    /// An error of the shared residual layer (composition, evaluation, normaliser, Adam).
    #[error(transparent)]
    Residual(resdock_residual::ResidualError),
}

impl From<resdock_residual::ResidualError> for OffPolicyError {
    fn from(e: resdock_residual::ResidualError) -> Self {
        use resdock_residual::ResidualError as R;
        match e {
            R::InvalidConfig { key, reason } => Self::InvalidConfig { key, reason },
            R::ShapeMismatch {
                what,
                expected,
                got,
            } => Self::ShapeMismatch {
                what,
                expected,
                got,
            },
            R::NonFinite { what, index, value } => Self::NonFinite { what, index, value },
            R::Env(e) => Self::Env(e),
            other => Self::Residual(other),
        }
    }
}

impl From<OffPolicyError> for resdock_residual::ResidualError {
    fn from(e: OffPolicyError) -> Self {
        resdock_residual::ResidualError::Learner(Box::new(e))
    }
}

/// The result type of the off-policy learners.
pub type Result<T, E = OffPolicyError> = std::result::Result<T, E>;

pub(crate) fn check_len(what: &'static str, expected: usize, got: usize) -> Result<()> {
    Ok(resdock_residual::check_len(what, expected, got)?)
}

pub(crate) fn invalid(key: &'static str, reason: impl Into<String>) -> OffPolicyError {
    OffPolicyError::InvalidConfig {
        key,
        reason: reason.into(),
    }
}
