//! `RawVecEnv`: the docking task's `ParallelVecEnv` as a Python object.

use std::path::PathBuf;
use std::sync::Mutex;

use numpy::ndarray::Array2;
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArrayDyn, PyUntypedArrayMethods,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use resdock_env::{EnvError, ParallelVecEnv, VecEnv, VecStep};
use resdock_task::{DockingEnv, DockingMetrics};

use crate::error::{env_err, poisoned};
use crate::infos::infos_dict;
use crate::task_config::TaskSource;

/// `num_envs` docking envs stepped in parallel on the instance's own thread pool, with the
/// Rust same-step autoreset (`resdock_env::VecStep`): when env `i`'s episode ends on a step,
/// `obs[i]` is the new episode's first observation and the step's `done[i]`, `final_obs[i]`,
/// `episode_return[i]`, `episode_length[i]` describe the ended one.
#[pyclass(module = "resdock._resdock", frozen)]
pub struct RawVecEnv {
    inner: Mutex<ParallelVecEnv<DockingEnv>>,
    num_envs: usize,
    num_threads: usize,
    obs_dim: usize,
    act_dim: usize,
    obs_bounds: (Vec<f32>, Vec<f32>),
    act_bounds: (Vec<f32>, Vec<f32>),
    task_toml: String,
}

impl RawVecEnv {
    /// Runs `f` on the vector env with the GIL released.
    fn with_core<T: Send>(
        &self,
        py: Python<'_>,
        f: impl FnOnce(&mut ParallelVecEnv<DockingEnv>) -> resdock_env::Result<T> + Send,
    ) -> PyResult<T> {
        py.detach(|| match self.inner.lock() {
            Ok(mut v) => Ok(f(&mut v)),
            Err(_) => Err(()),
        })
        .map_err(poisoned)?
        .map_err(env_err)
    }

    /// `[n, d]` row-major data as a fresh 2-D array (the buffer is moved, not copied).
    fn array2<'py>(
        py: Python<'py>,
        data: Vec<f32>,
        d: usize,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let n = data.len() / d.max(1);
        let a = Array2::from_shape_vec((n, d), data)
            .map_err(|e| PyValueError::new_err(format!("array shape: {e}")))?;
        Ok(a.into_pyarray(py))
    }

    fn step_dict<'py>(
        &self,
        py: Python<'py>,
        s: VecStep<DockingMetrics>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let n = s.num_envs();
        let d = PyDict::new(py);
        let mut final_obs = vec![0.0f32; n * self.obs_dim];
        let mut done = vec![false; n];
        let mut ret = vec![0.0f64; n];
        let mut len = vec![0i64; n];
        for (i, e) in s.episodes.iter().enumerate() {
            if let Some(e) = e {
                final_obs[i * self.obs_dim..(i + 1) * self.obs_dim].copy_from_slice(&e.final_obs);
                done[i] = true;
                ret[i] = e.episode_return;
                len[i] = e.length as i64;
            }
        }
        let rewards: Vec<f64> = s.rewards.iter().map(|&r| r as f64).collect();
        d.set_item("obs", Self::array2(py, s.obs, self.obs_dim)?)?;
        d.set_item("rewards", rewards.into_pyarray(py))?;
        d.set_item("terminated", s.terminated.into_pyarray(py))?;
        d.set_item("truncated", s.truncated.into_pyarray(py))?;
        d.set_item("info", infos_dict(py, &s.infos)?)?;
        d.set_item("done", done.into_pyarray(py))?;
        d.set_item("final_obs", Self::array2(py, final_obs, self.obs_dim)?)?;
        d.set_item("episode_return", ret.into_pyarray(py))?;
        d.set_item("episode_length", len.into_pyarray(py))?;
        Ok(d)
    }
}

#[pymethods]
impl RawVecEnv {
    /// Builds `num_envs` envs of one task config on `threads` threads (default: one per core,
    /// at most one per env). The task is the default, or one of: `config` (a task TOML path),
    /// `overrides` (a JSON object of task tables), `run_dir` (a run's resolved task).
    #[new]
    #[pyo3(signature = (num_envs, threads=None, config=None, overrides=None, run_dir=None))]
    fn new(
        py: Python<'_>,
        num_envs: usize,
        threads: Option<usize>,
        config: Option<PathBuf>,
        overrides: Option<String>,
        run_dir: Option<PathBuf>,
    ) -> PyResult<Self> {
        if num_envs == 0 {
            return Err(PyValueError::new_err("num_envs must be ≥ 1, got 0"));
        }
        let cfg = TaskSource {
            file: config,
            overrides_json: overrides,
            run_dir,
        }
        .resolve()?;
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let threads = threads.unwrap_or_else(|| cores.min(num_envs));
        let task_toml = cfg.to_toml_string();
        let venv = py
            .detach(|| {
                ParallelVecEnv::from_fn(num_envs, threads, |_| {
                    DockingEnv::new(cfg.clone()).map_err(EnvError::backend)
                })
            })
            .map_err(env_err)?;
        let (os, acts) = (
            venv.observation_space().clone(),
            venv.action_space().clone(),
        );
        Ok(Self {
            num_envs,
            num_threads: venv.num_threads(),
            obs_dim: os.dim(),
            act_dim: acts.dim(),
            obs_bounds: (os.low().to_vec(), os.high().to_vec()),
            act_bounds: (acts.low().to_vec(), acts.high().to_vec()),
            task_toml,
            inner: Mutex::new(venv),
        })
    }

    /// The number of envs.
    #[getter]
    fn num_envs(&self) -> usize {
        self.num_envs
    }

    /// The number of threads of the instance's pool.
    #[getter]
    fn num_threads(&self) -> usize {
        self.num_threads
    }

    /// `(low, high)` of one env's observation space (`float32`, `[obs_dim]` each).
    fn observation_bounds<'py>(
        &self,
        py: Python<'py>,
    ) -> (Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<f32>>) {
        (
            PyArray1::from_slice(py, &self.obs_bounds.0),
            PyArray1::from_slice(py, &self.obs_bounds.1),
        )
    }

    /// `(low, high)` of one env's action space (`float32`, `[action_dim]` each).
    fn action_bounds<'py>(
        &self,
        py: Python<'py>,
    ) -> (Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<f32>>) {
        (
            PyArray1::from_slice(py, &self.act_bounds.0),
            PyArray1::from_slice(py, &self.act_bounds.1),
        )
    }

    /// The resolved task configuration, as TOML.
    #[getter]
    fn task_toml(&self) -> &str {
        &self.task_toml
    }

    /// Resets every env, env `i` with `derive_seed(seed, i)`; returns `[num_envs, obs_dim]`.
    fn reset<'py>(&self, py: Python<'py>, seed: u64) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let obs = self.with_core(py, |v| v.reset(seed))?;
        Self::array2(py, obs, self.obs_dim)
    }

    /// Resets env `index` alone (`seed` given: a fresh stream; `None`: the env's own stream
    /// continues); returns its first observation `[obs_dim]`.
    #[pyo3(signature = (index, seed=None))]
    fn reset_env<'py>(
        &self,
        py: Python<'py>,
        index: usize,
        seed: Option<u64>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let obs = self.with_core(py, |v| v.reset_env(index, seed))?;
        Ok(obs.into_pyarray(py))
    }

    /// Steps every env (or, with `active`, only those marked) with its row of `actions`
    /// (`float32`, `[num_envs, action_dim]`). Returns a dict of fresh arrays: `obs`,
    /// `rewards` (float64), `terminated`, `truncated`, `info` (a dict of `[num_envs]` arrays),
    /// `done` (the episode ended and the env was reset), `final_obs` (zeros where not done),
    /// `episode_return`, `episode_length`.
    ///
    /// Errors (`ValueError`, nothing stepped): a wrong shape, a non-finite action.
    #[pyo3(signature = (actions, active=None))]
    fn step<'py>(
        &self,
        py: Python<'py>,
        actions: PyReadonlyArrayDyn<'py, f32>,
        active: Option<PyReadonlyArray1<'py, bool>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let shape = actions.shape().to_vec();
        if shape != [self.num_envs, self.act_dim] {
            return Err(PyValueError::new_err(format!(
                "action batch: expected shape ({}, {}), got {}",
                self.num_envs,
                self.act_dim,
                crate::error::py_shape(&shape)
            )));
        }
        let acts: Vec<f32> = actions.as_array().iter().copied().collect();
        let mask: Option<Vec<bool>> = active.map(|a| a.as_array().iter().copied().collect());
        let step = self.with_core(py, |v| match &mask {
            Some(m) => v.step_masked(&acts, m),
            None => v.step(&acts),
        })?;
        self.step_dict(py, step)
    }
}
