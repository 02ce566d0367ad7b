//! Rust errors as Python exceptions: bad input is a `ValueError`, a missing file a
//! `FileNotFoundError`, everything else a `RuntimeError`; the message is the Rust error's.

use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyRuntimeError, PyValueError};
use pyo3::PyErr;
use resdock_env::EnvError;
use resdock_experiments::ExperimentError;
use resdock_task::TaskError;

/// An env-layer error: bad shapes, non-finite values, bad configs and indices are the
/// caller's input (`ValueError`); a step on an env that needs a reset and a failing env are
/// `RuntimeError`s.
pub(crate) fn env_err(e: EnvError) -> PyErr {
    match e {
        EnvError::ShapeMismatch { .. }
        | EnvError::NonFinite { .. }
        | EnvError::InvalidConfig { .. }
        | EnvError::InvalidBounds { .. }
        | EnvError::IndexOutOfRange { .. } => PyValueError::new_err(e.to_string()),
        e => PyRuntimeError::new_err(e.to_string()),
    }
}

/// A task-layer error (config parsing and validation: `ValueError`; reading a file: `OSError`).
pub(crate) fn task_err(e: TaskError) -> PyErr {
    match e {
        TaskError::Io { ref source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(e.to_string())
        }
        TaskError::Io { .. } => PyOSError::new_err(e.to_string()),
        TaskError::Env(e) => env_err(e),
        TaskError::ConfigParse { .. } | TaskError::ConfigRange { .. } => {
            PyValueError::new_err(e.to_string())
        }
        e => PyRuntimeError::new_err(e.to_string()),
    }
}

/// An experiments-layer error (run directories and checkpoints).
pub(crate) fn experiment_err(e: ExperimentError) -> PyErr {
    match e {
        ExperimentError::MissingArtifact { .. } => PyFileNotFoundError::new_err(e.to_string()),
        ExperimentError::ConfigRange { .. }
        | ExperimentError::UnknownKey { .. }
        | ExperimentError::CheckpointMismatch { .. }
        | ExperimentError::ConfigParse { .. } => PyValueError::new_err(e.to_string()),
        ExperimentError::Task(e) => task_err(e),
        ExperimentError::Env(e) => env_err(e),
        e => PyRuntimeError::new_err(e.to_string()),
    }
}

/// A poisoned lock: a previous call panicked inside the core.
pub(crate) fn poisoned<E>(_: E) -> PyErr {
    PyRuntimeError::new_err("a previous call failed inside the Rust core; recreate the object")
}

/// An array shape as Python writes it: `(3, 6)`, `(5,)`, `()` (checked by the Python tests'
/// shape errors: the crate has no Rust test harness).
pub(crate) fn py_shape(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => {
            let dims: Vec<String> = shape.iter().map(usize::to_string).collect();
            format!("({})", dims.join(", "))
        }
    }
}
