//! The task configuration of a Python env: the embedded default, a task TOML file, keyword
//! arguments, or a run directory's resolved task.
//!
//! A file or keyword arguments are checked by the CLI's own path: they become the `[task]`
//! table of an experiment-config overlay ([`ExperimentConfig::load`]), so an unknown key is
//! the CLI's error (`unknown key `task.episode.foo``) and a value out of range the task's.

use std::path::{Path, PathBuf};

use pyo3::exceptions::PyValueError;
use pyo3::PyResult;
use resdock_experiments::{ConfigSource, ExperimentConfig, RunDir};
use resdock_task::DockingConfig;

use crate::error::{experiment_err, task_err};

/// Where an env's task configuration comes from (at most one source).
#[derive(Debug, Default)]
pub(crate) struct TaskSource {
    /// A task TOML file (the layout of `assets/tasks/docking.toml`), laid over the default.
    pub file: Option<PathBuf>,
    /// Keyword arguments as a JSON object of tables (`{"episode": {"time_limit": 50}}`),
    /// laid over the default.
    pub overrides_json: Option<String>,
    /// A run directory: its resolved `[task]`.
    pub run_dir: Option<PathBuf>,
}

impl TaskSource {
    /// The resolved, validated task configuration.
    pub(crate) fn resolve(&self) -> PyResult<DockingConfig> {
        let given = [
            self.file.is_some(),
            self.overrides_json.is_some(),
            self.run_dir.is_some(),
        ];
        if given.iter().filter(|g| **g).count() > 1 {
            return Err(PyValueError::new_err(
                "give the task as one of: a TOML path (config=), keyword arguments, or run_dir=",
            ));
        }
        if let Some(dir) = &self.run_dir {
            return Ok(RunDir::new(dir).load_config().map_err(experiment_err)?.task);
        }
        let table = match (&self.file, &self.overrides_json) {
            (Some(path), _) => read_table(path)?,
            (None, Some(json)) => serde_json::from_str::<toml::Table>(json).map_err(|e| {
                PyValueError::new_err(format!(
                    "task keyword arguments: {e} (each argument is a table of the task config, e.g. episode={{\"time_limit\": 50}})"
                ))
            })?,
            (None, None) => return Ok(DockingConfig::default()),
        };
        let mut wrapped = toml::Table::new();
        wrapped.insert("task".into(), toml::Value::Table(table));
        let text = toml::to_string(&wrapped)
            .map_err(|e| PyValueError::new_err(format!("task config: {e}")))?;
        let cfg = ExperimentConfig::load(&ConfigSource {
            extra: Some(&text),
            ..ConfigSource::default()
        })
        .map_err(experiment_err)?;
        Ok(cfg.task)
    }
}

/// A task TOML file as a table (its parse error names the file).
fn read_table(path: &Path) -> PyResult<toml::Table> {
    let text = std::fs::read_to_string(path).map_err(|source| {
        task_err(resdock_task::TaskError::Io {
            path: path.to_path_buf(),
            source,
        })
    })?;
    text.parse::<toml::Table>()
        .map_err(|e| PyValueError::new_err(format!("{}: {e}", path.display())))
}
