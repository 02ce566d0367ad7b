//! The error type of the MDP layer.

/// Errors of the MDP layer: bad shapes, non-finite data, bad configuration, and failures of the
/// code behind the traits (an env's simulator, a policy's network), carried as a boxed source.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EnvError {
    /// A slice or batch had the wrong length.
    #[error("{what}: expected length {expected}, got {got}")]
    ShapeMismatch {
        /// What was being checked (e.g. "action", "observation batch").
        what: &'static str,
        /// The expected length.
        expected: usize,
        /// The length that was given.
        got: usize,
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
    /// A space was built from inconsistent bounds.
    #[error("invalid space bounds in dimension {dim}: low = {low}, high = {high}")]
    InvalidBounds {
        /// The dimension with the bad bounds.
        dim: usize,
        /// Its lower bound.
        low: f64,
        /// Its upper bound.
        high: f64,
    },
    /// A configuration value was out of range.
    #[error("invalid config `{key}`: {reason}")]
    InvalidConfig {
        /// The name of the configuration key.
        key: &'static str,
        /// Why it is invalid, with the value.
        reason: String,
    },
    /// An index (env index, episode index) was out of range.
    #[error("{what} index {index} out of range (len {len})")]
    IndexOutOfRange {
        /// What was being indexed.
        what: &'static str,
        /// The index given.
        index: usize,
        /// The length of the indexed collection.
        len: usize,
    },
    /// `step` was called before `reset`, or after the episode ended without a reset.
    #[error("step called on an env that needs a reset ({reason})")]
    NeedsReset {
        /// Why a reset is needed.
        reason: &'static str,
    },
    /// A file could not be read, written or renamed.
    #[error("I/O error on {}: {source}", path.display())]
    Io {
        /// The file concerned.
        path: std::path::PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A file was readable but its content is not what the format requires.
    #[error("bad file format in {}: {reason}", path.display())]
    Format {
        /// The file concerned.
        path: std::path::PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// An episode dataset's arrays are inconsistent (lengths, episode ends).
    #[error("invalid episode dataset: {reason}")]
    InvalidDataset {
        /// What is inconsistent, with the values.
        reason: String,
    },
    /// Methods were called in an order their contract forbids (e.g. `next_actions` twice
    /// without an `observe` in between).
    #[error("call out of order: {reason}")]
    OutOfOrder {
        /// Which rule was broken.
        reason: &'static str,
    },
    /// [`check_env`](crate::check_env) found an env that breaks the [`Env`](crate::Env) contract.
    #[error("check_env failed `{check}`: {detail}")]
    CheckFailed {
        /// The name of the failed check (e.g. "reset determinism").
        check: &'static str,
        /// What was observed.
        detail: String,
    },
    /// A failure inside an env implementation (simulator, IK, …).
    #[error("env backend failed: {source}")]
    Backend {
        /// The underlying error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync + 'static>,
    },
    /// A failure inside a policy implementation (network, sampler, …).
    #[error("policy failed: {source}")]
    Policy {
        /// The underlying error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync + 'static>,
    },
}

impl EnvError {
    /// Wraps an env implementation's own error.
    pub fn backend(e: impl std::error::Error + Send + Sync + 'static) -> Self {
        Self::Backend {
            source: Box::new(e),
        }
    }

    /// Wraps a policy implementation's own error.
    pub fn policy(e: impl std::error::Error + Send + Sync + 'static) -> Self {
        Self::Policy {
            source: Box::new(e),
        }
    }
}

/// Checks that `got` has length `expected`.
pub fn check_len(what: &'static str, expected: usize, got: usize) -> Result<()> {
    if expected == got {
        Ok(())
    } else {
        Err(EnvError::ShapeMismatch {
            what,
            expected,
            got,
        })
    }
}

/// Checks that every element of `x` is finite; reports the first one that is not.
pub fn check_finite(what: &'static str, x: &[f32]) -> Result<()> {
    match x.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(index) => Err(EnvError::NonFinite {
            what,
            index,
            value: x[index] as f64,
        }),
    }
}

/// The result type of the MDP layer.
pub type Result<T, E = EnvError> = std::result::Result<T, E>;
