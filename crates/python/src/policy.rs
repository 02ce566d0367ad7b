//! `RawPolicy`: a run's trained policy (`dp`, `resi`, `c-resi`, `scratch`, …) as a batched
//! Python callable, with the base policy's receding horizon kept inside.

use std::path::PathBuf;
use std::sync::Mutex;

use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray2, PyReadonlyArray1, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use resdock_env::BoxSpace;
use resdock_experiments::{LoadedPolicy, PolicyKind, RunDir};
use resdock_residual::{ComposedState, EvalPolicy};

use crate::error::{experiment_err, poisoned};

/// The networks, the composition's per-slot state and the pool they run on.
struct Core {
    loaded: LoadedPolicy,
    space: BoxSpace,
    /// `None` until the first `reset` / `act`.
    state: Option<ComposedState>,
    /// The next `act` follows a step (observe its observations first), not a reset.
    after_step: bool,
    pool: rayon::ThreadPool,
}

impl Core {
    /// Runs `f` on the composed policy (networks attached to the state), and keeps the state
    /// whatever `f` returns.
    fn with_policy<T: Send>(
        &mut self,
        f: impl FnOnce(&mut resdock_residual::ComposedPolicy<'_>) -> resdock_residual::Result<T> + Send,
    ) -> PyResult<T> {
        let Core {
            loaded,
            state,
            pool,
            ..
        } = self;
        let st = state
            .take()
            .ok_or_else(|| PyRuntimeError::new_err("the policy was not reset"))?;
        pool.install(|| {
            let (residual, base) = loaded.parts();
            let mut p = st
                .attach(residual, base)
                .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
            let r = f(&mut p);
            *state = Some(p.into_state());
            r.map_err(|e| PyValueError::new_err(e.to_string()))
        })
    }

    /// Starts every slot's episode at `obs` (`[n, D_o]`); `n` fixes the batch size.
    fn reset(&mut self, obs: &[f32], n: usize) -> PyResult<()> {
        let Core {
            loaded,
            space,
            state,
            pool,
            ..
        } = self;
        let st = pool
            .install(|| loaded.composed(space, n).map(|p| p.into_state()))
            .map_err(experiment_err)?;
        *state = Some(st);
        self.with_policy(|p| p.reset(obs))?;
        self.after_step = false;
        Ok(())
    }
}

/// A trained policy of a run: `act(obs [n, 20], done [n]) -> actions [n, 6]`, deterministic
/// (the residual's mean, the run's DP with the evaluation's noise seed).
#[pyclass(module = "resdock._resdock", frozen)]
pub struct RawPolicy {
    core: Mutex<Core>,
    kind: String,
    obs_dim: usize,
    act_dim: usize,
    task_toml: String,
}

impl RawPolicy {
    /// The observation batch as a flat vector, checked: `[n, D_o]`, finite.
    fn batch(&self, obs: &PyReadonlyArrayDyn<'_, f32>) -> PyResult<(Vec<f32>, usize)> {
        let shape = obs.shape();
        if shape.len() != 2 || shape[1] != self.obs_dim || shape[0] == 0 {
            return Err(PyValueError::new_err(format!(
                "observation batch: expected shape (n ≥ 1, {}), got {}",
                self.obs_dim,
                crate::error::py_shape(shape)
            )));
        }
        let n = shape[0];
        let v: Vec<f32> = obs.as_array().iter().copied().collect();
        resdock_env::check_finite("observation batch", &v).map_err(crate::error::env_err)?;
        Ok((v, n))
    }
}

#[pymethods]
impl RawPolicy {
    /// The policy's name (`dp`, `resi`, `c-resi`, `scratch`, …).
    #[getter]
    fn kind(&self) -> &str {
        &self.kind
    }

    /// The run's resolved task configuration, as TOML (the task the policy was trained on).
    #[getter]
    fn task_toml(&self) -> &str {
        &self.task_toml
    }

    /// The batch size fixed by the last `reset` (`None` before it).
    #[getter]
    fn num_envs(&self) -> PyResult<Option<usize>> {
        let c = self.core.lock().map_err(poisoned)?;
        Ok(c.state.as_ref().map(ComposedState::num_envs))
    }

    /// Starts an episode in every slot at `obs` (`[n, 20]`); `n` becomes the batch size.
    fn reset(&self, py: Python<'_>, obs: PyReadonlyArrayDyn<'_, f32>) -> PyResult<()> {
        let (v, n) = self.batch(&obs)?;
        py.detach(|| self.core.lock().map_err(poisoned)?.reset(&v, n))
    }

    /// The actions `[n, 6]` (float32) for the observations `obs` (`[n, 20]`). After a step,
    /// `done[i]` (`[n]`, bool) says slot `i`'s episode ended and `obs[i]` is a new episode's
    /// first observation (the vector env's same-step autoreset); `None` means no slot ended.
    /// The first call (or a call with another `n`) starts every slot's episode (`reset`).
    #[pyo3(signature = (obs, done=None))]
    fn act<'py>(
        &self,
        py: Python<'py>,
        obs: PyReadonlyArrayDyn<'py, f32>,
        done: Option<PyReadonlyArray1<'py, bool>>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let (v, n) = self.batch(&obs)?;
        let done: Vec<bool> = match done {
            Some(d) => d.as_array().iter().copied().collect(),
            None => vec![false; n],
        };
        if done.len() != n {
            return Err(PyValueError::new_err(format!(
                "done: expected {n} flags, got {}",
                done.len()
            )));
        }
        let da = self.act_dim;
        let actions = py.detach(|| -> PyResult<Vec<f32>> {
            let mut c = self.core.lock().map_err(poisoned)?;
            if c.state.as_ref().map(ComposedState::num_envs) != Some(n) {
                c.reset(&v, n)?;
            }
            let after_step = c.after_step;
            let active = vec![true; n];
            let mut actions = vec![0.0f32; n * da];
            c.with_policy(|p| {
                if after_step {
                    p.observe(&v, &active, &done)?;
                }
                p.act(&v, &active, &mut actions)
            })?;
            c.after_step = true;
            Ok(actions)
        })?;
        let a = Array2::from_shape_vec((n, da), actions)
            .map_err(|e| PyValueError::new_err(format!("array shape: {e}")))?;
        Ok(a.into_pyarray(py))
    }
}

/// Loads policy `kind` (`dp`, `resi`, `c-resi`, `scratch`, `dp-clean`, `resi-paper`) of the
/// run in `run_dir`, as `resdock eval` evaluates it; its networks run on `threads` threads
/// (default: one per core) of a pool of its own. `checkpoint` names another checkpoint of the
/// policy's kind; `seed_slot` loads the final policy of another training seed of `resi`,
/// `c-resi` or `scratch` (`reproduce --seeds K`), as `resdock eval --seed-slot` evaluates it.
#[pyfunction]
#[pyo3(signature = (run_dir, kind, threads=None, checkpoint=None, seed_slot=None))]
pub fn load_policy(
    py: Python<'_>,
    run_dir: PathBuf,
    kind: &str,
    threads: Option<usize>,
    checkpoint: Option<PathBuf>,
    seed_slot: Option<usize>,
) -> PyResult<RawPolicy> {
    let policy: PolicyKind = kind.parse().map_err(PyValueError::new_err)?;
    let threads =
        threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    if threads == 0 {
        return Err(PyValueError::new_err("threads must be ≥ 1, got 0"));
    }
    py.detach(|| {
        let run = RunDir::new(&run_dir);
        let cfg = run.load_config().map_err(experiment_err)?;
        let checkpoint = resdock_experiments::chosen_checkpoint(
            &cfg,
            &run,
            policy,
            seed_slot,
            checkpoint.as_deref(),
        )
        .map_err(experiment_err)?;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("resdock-policy-{i}"))
            .build()
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        // Built inside the pool: the DP sizes its workers by the pool it is made in.
        let loaded = pool
            .install(|| resdock_experiments::load_policy(&cfg, &run, policy, checkpoint.as_deref()))
            .map_err(experiment_err)?;
        let space = BoxSpace::uniform(resdock_task::action::ACTION_DIM, -1.0, 1.0)
            .map_err(crate::error::env_err)?;
        Ok(RawPolicy {
            core: Mutex::new(Core {
                loaded,
                space,
                state: None,
                after_step: false,
                pool,
            }),
            kind: policy.name().to_string(),
            obs_dim: resdock_task::observation::OBS_DIM,
            act_dim: resdock_task::action::ACTION_DIM,
            task_toml: cfg.task.to_toml_string(),
        })
    })
}
