//! The error type of the docking task.

use std::path::PathBuf;

/// Errors of the docking task.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TaskError {
    /// The configuration text is not valid TOML or has an unknown key or a wrong type.
    #[error("config{}: {message}", origin.as_ref().map(|p| format!(" {}", p.display())).unwrap_or_default())]
    ConfigParse {
        /// The file the text came from, if any.
        origin: Option<PathBuf>,
        /// The parser's message (it names the key and the line).
        message: String,
    },
    /// A configuration value is out of its valid range.
    #[error("config key `{key}` = {value}: {reason}")]
    ConfigRange {
        /// The dotted key, e.g. `reward.hold_steps`.
        key: &'static str,
        /// The value given.
        value: String,
        /// The valid range or the rule it breaks.
        reason: String,
    },
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// An action had the wrong length or a non-finite element.
    #[error(transparent)]
    Env(#[from] resdock_env::EnvError),
    /// The physics scene failed to build or reset.
    #[error(transparent)]
    Physics(#[from] resdock_physics::PhysicsError),
    /// Inverse kinematics failed (e.g. for a reset pose).
    #[error(transparent)]
    Kinematics(#[from] resdock_kinematics::KinematicsError),
    /// The demonstrator fails too often for demonstration collection to make sense.
    #[error("the demonstrator succeeded in only {successes} of {attempts} attempts (fewer than one in five); check the task and operator configuration")]
    ExpertFailing {
        /// Attempts so far.
        attempts: usize,
        /// Successes so far.
        successes: usize,
    },
    /// A dataset lacks a metadata entry needed here.
    #[error("dataset metadata has no `{key}` entry")]
    MissingMetadata {
        /// The missing key.
        key: &'static str,
    },
    /// A demonstration cannot be added to a demonstrations file.
    #[error("demonstrations: {reason}")]
    Demo {
        /// Why.
        reason: String,
    },
    /// The SpaceMouse (a real device or its stand-in) failed.
    #[error(transparent)]
    Device(#[from] crate::teleop::DeviceError),
    /// No initial configuration could be found for a sampled start pose.
    #[error("no reachable initial configuration for the sampled start pose after {attempts} attempts: {reason}")]
    UnreachableStart {
        /// How many samples were tried.
        attempts: u32,
        /// The last failure.
        reason: String,
    },
}

/// The result type of the docking task.
pub type Result<T, E = TaskError> = std::result::Result<T, E>;
