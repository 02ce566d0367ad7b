//! # resdock-lerobot — demonstrations as a LeRobotDataset v3.0
//!
//! [`export_lerobot`] writes an [`EpisodeDataset`](resdock_env::EpisodeDataset) as a
//! **state-only** LeRobotDataset in the v3.0 layout (`codebase_version = "v3.0"`, the format of
//! the `lerobot` Python package 0.4.4, the version this writer targets), with no videos:
//!
//! ```text
//! DIR/meta/info.json                            fps, features (dtype / shape / names), paths, totals
//! DIR/meta/stats.json                           per feature: min, max, mean, std, count, q01 … q99
//! DIR/meta/tasks.parquet                        task_index, with `task` as the pandas index
//! DIR/meta/episodes/chunk-000/file-000.parquet  one row per episode: its frame range and files
//! DIR/data/chunk-000/file-000.parquet           one row per frame (all episodes concatenated)
//! ```
//!
//! Frame columns: `observation.state` (`FixedSizeList<float32, D_o>`), `action`
//! (`FixedSizeList<float32, D_a>`), `timestamp = frame_index / fps` (float32), `frame_index`,
//! `episode_index`, `index` (global frame), `task_index` (int64). Every parquet file is
//! snappy-compressed and written atomically.
//!
//! `tasks.parquet` carries the pandas schema metadata `index_columns = ["task"]`: LeRobot reads
//! a frame's task string as `tasks.iloc[task_index].name`, which without it is a row number.
#![warn(missing_docs)]
#![forbid(unsafe_code)]

mod error;
mod export;
mod stats;

pub use error::{LeRobotError, Result};
pub use export::{export_lerobot, ExportOptions, ExportSummary, CODEBASE_VERSION};
pub use stats::FeatureStats;
