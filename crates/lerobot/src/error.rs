//! The LeRobot writer's typed errors.

use std::path::PathBuf;

/// What can go wrong writing a LeRobot dataset.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LeRobotError {
    /// An option that cannot describe the dataset (names of the wrong length, fps 0, …).
    #[error("lerobot export: {what}: {reason}")]
    InvalidOptions {
        /// The option.
        what: &'static str,
        /// Why.
        reason: String,
    },
    /// Arrow or parquet refused the data.
    #[error("lerobot export: writing {file}: {message}")]
    Parquet {
        /// The file being written (relative to the dataset root).
        file: String,
        /// The library's message.
        message: String,
    },
    /// A file could not be written.
    #[error(transparent)]
    Write(#[from] resdock_env::AtomicWriteError),
    /// A directory could not be created.
    #[error("lerobot export: creating {}: {source}", path.display())]
    Io {
        /// The directory.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

/// `Result` with [`LeRobotError`].
pub type Result<T> = std::result::Result<T, LeRobotError>;
