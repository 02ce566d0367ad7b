//! The error type shared by the residual learners.

/// Errors of the shared residual layer: bad configuration, shapes, non-finite numbers, the
/// layers below (the MDP layer), and errors a learner's own network raised inside a shared
/// loop (a [`ResidualActor`](crate::ResidualActor)'s forward pass).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ResidualError {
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
    /// An error of the MDP layer (env, vector env, base policy).
    #[error(transparent)]
    Env(#[from] resdock_env::EnvError),
    /// An error of a learner's own code called from a shared loop.
    #[error(transparent)]
    Learner(Box<dyn std::error::Error + Send + Sync + 'static>),
}

/// The result type of the shared residual layer.
pub type Result<T, E = ResidualError> = std::result::Result<T, E>;

/// `Ok` if `expected == got`, else [`ResidualError::ShapeMismatch`].
pub fn check_len(what: &'static str, expected: usize, got: usize) -> Result<()> {
    if expected == got {
        Ok(())
    } else {
        Err(ResidualError::ShapeMismatch {
            what,
            expected,
            got,
        })
    }
}

/// `Ok` if every element is finite, else [`ResidualError::NonFinite`] at the first that is not.
pub fn check_finite(what: &'static str, x: &[f32]) -> Result<()> {
    match x.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(index) => Err(ResidualError::NonFinite {
            what,
            index,
            value: x[index] as f64,
        }),
    }
}

/// [`ResidualError::InvalidConfig`] for `key`.
pub fn invalid(key: &'static str, reason: impl Into<String>) -> ResidualError {
    ResidualError::InvalidConfig {
        key,
        reason: reason.into(),
    }
}
