//! # resdock-python — the `resdock` Python package's Rust core
//!
//! pyo3 bindings of the docking task's vector env ([`RawVecEnv`], over
//! `resdock_env::ParallelVecEnv<resdock_task::DockingEnv>`) and of a run's trained policies
//! ([`RawPolicy`], from [`load_policy`]). The Gymnasium classes (`resdock.DockingEnv`,
//! `resdock.DockingVectorEnv`) are thin Python subclasses of `gymnasium.Env` /
//! `gymnasium.vector.VectorEnv` in `python/resdock/` — a pyclass cannot subclass a Python
//! class, and the env checkers need real subclasses.
//!
//! Contracts the Python side relies on:
//! - every step returns **fresh** numpy arrays (moved out of the Rust buffers, never reused);
//! - the vector step and the policies' forward passes run with the GIL released
//!   (`Python::detach`), on a thread pool owned by the instance (never rayon's global pool:
//!   a forked global pool deadlocks in users' subprocess vector envs);
//! - bad input (a wrong-shaped or non-finite action, an unknown task-config key) raises
//!   `ValueError` with the Rust error's message, and leaves the env as it was.
//!
//! The crate is built only as an extension module (by maturin, see `pyproject.toml`); its
//! tests are the Python tests in `tests/`.
#![warn(missing_docs)]

mod error;
mod infos;
mod policy;
mod task_config;
mod vec_env;

use pyo3::prelude::*;

pub use policy::{load_policy, RawPolicy};
pub use vec_env::RawVecEnv;

/// The extension module `resdock._resdock`.
#[pymodule]
fn _resdock(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<RawVecEnv>()?;
    m.add_class::<RawPolicy>()?;
    m.add_function(wrap_pyfunction!(load_policy, m)?)?;
    m.add("OBS_DIM", resdock_task::observation::OBS_DIM)?;
    m.add("ACTION_DIM", resdock_task::action::ACTION_DIM)?;
    m.add("DEFAULT_TASK_TOML", resdock_task::DEFAULT_CONFIG_TOML)?;
    m.add("INFO_KEYS", infos::INFO_KEYS.to_vec())?;
    Ok(())
}
