"""The Gymnasium classes: thin subclasses over the Rust vector env ``RawVecEnv``."""

from __future__ import annotations

import json
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from resdock._resdock import ACTION_DIM, INFO_KEYS, RawVecEnv

_BOOL_KEYS = ("success", "command_drift_limited", "fault")
_INT_KEYS = ("episode_step", "hold_count", "clipped_actions", "clipped_actions_total")
_STR_KEYS = ("failure",)


def _reset_value(key: str) -> Any:
    """The value of an info key right after a reset (the Rust ``Info::default()``)."""
    if key in _BOOL_KEYS:
        return False
    if key in _INT_KEYS:
        return 0
    if key in _STR_KEYS:
        return ""
    return 0.0


def _core(num_envs: int, threads: int | None, config, run_dir, task: dict) -> RawVecEnv:
    """The Rust core for a task given as a TOML path, keyword tables or a run directory."""
    overrides = json.dumps(task) if task else None
    return RawVecEnv(
        num_envs,
        threads=threads,
        config=None if config is None else str(config),
        overrides=overrides,
        run_dir=None if run_dir is None else str(run_dir),
    )


def _spaces(core: RawVecEnv) -> tuple[spaces.Box, spaces.Box]:
    olow, ohigh = core.observation_bounds()
    alow, ahigh = core.action_bounds()
    return (
        spaces.Box(olow, ohigh, dtype=np.float32),
        spaces.Box(alow, ahigh, dtype=np.float32),
    )


class DockingEnv(gym.Env):
    """The KR210 docking task (one env): 20-D float32 observation, 6-D action in [-1, 1].

    ``terminated`` is success (the action-hold reward was earned); ``truncated`` the time
    limit or a physics fault. ``info`` holds the task's metrics as plain Python values
    (``resdock.INFO_KEYS``: ``success``, ``hold_count``, ``contact_force_n``, ``failure``, …).

    Seeding: ``reset(seed=s)`` makes the episode a pure function of ``s``; ``reset()``
    continues the env's own random stream (a fresh env's stream starts from seed 0).

    Task config: ``config=PATH`` (a task TOML file), ``run_dir=DIR`` (a run's task) or keyword
    tables (``episode={"time_limit": 50}``); at most one of the three.
    """

    metadata = {"render_modes": [], "render_fps": 10}

    def __init__(self, config=None, run_dir=None, render_mode=None, **task):
        if render_mode is not None:
            raise ValueError(f"render_mode {render_mode!r}: this env does not render")
        self.render_mode = None
        self._core = _core(1, 1, config, run_dir, task)
        self.observation_space, self.action_space = _spaces(self._core)
        # The first observation of the episode the core auto-reset into when the last one
        # ended: that reset already continued the env's own stream, so `reset()` returns it.
        self._pending: np.ndarray | None = None
        self._needs_reset = True
        self._fresh = True

    @property
    def task_toml(self) -> str:
        """The resolved task configuration, as TOML."""
        return self._core.task_toml

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options:
            raise ValueError(f"reset options {sorted(options)}: this env takes none")
        if seed is None and self._pending is not None:
            obs = self._pending
        elif self._fresh:
            # The core's first reset starts it (env 0 then runs `derive_seed(0, 0)`'s stream).
            obs = self._core.reset(0)[0]
            if seed is not None:
                obs = self._core.reset_env(0, seed)
        else:
            obs = self._core.reset_env(0, seed)
        self._fresh = False
        self._pending = None
        self._needs_reset = False
        return obs, {k: _reset_value(k) for k in INFO_KEYS}

    def step(self, action):
        if self._needs_reset:
            raise RuntimeError("step on an env whose episode ended (or was never reset): call reset()")
        a = np.asarray(action, dtype=np.float32)
        if a.shape != (ACTION_DIM,):
            raise ValueError(f"action: expected shape ({ACTION_DIM},), got {a.shape}")
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            # The Rust env's words for the one env's action (the core sees a batch of one).
            i = int(bad[0])
            value = "NaN" if np.isnan(a[i]) else ("inf" if a[i] > 0 else "-inf")
            raise ValueError(f"action[{i}] is not finite ({value})")
        out = self._core.step(a.reshape(1, ACTION_DIM))
        info = {}
        for k, v in out["info"].items():
            x = v[0]
            info[k] = x if isinstance(x, str) else x.item()
        terminated, truncated = bool(out["terminated"][0]), bool(out["truncated"][0])
        if out["done"][0]:
            self._pending = out["obs"][0]
            self._needs_reset = True
            obs = out["final_obs"][0]
        else:
            obs = out["obs"][0]
        return obs, float(out["rewards"][0]), terminated, truncated, info


class DockingVectorEnv(VectorEnv):
    """``num_envs`` docking envs stepped in parallel by Rust threads, the GIL released.

    Autoreset: ``AutoresetMode.SAME_STEP`` (the Rust semantics, the default): when env ``i``'s
    episode ends, ``obs[i]`` is already the next episode's first observation, and
    ``info["final_obs"][i]`` / ``info["final_info"]`` (masks ``info["_final_obs"]``,
    ``info["_final_info"]``) hold the ended episode's last observation and info; the
    top-level info of such an env is the new episode's reset info. ``NEXT_STEP`` (Gymnasium's
    default) is available with ``autoreset_mode=AutoresetMode.NEXT_STEP``.

    Seeding: ``reset(seed=s)`` (an int) seeds env ``i`` with the Rust ``derive_seed(s, i)``,
    so it matches ``resdock_env::ParallelVecEnv`` bit for bit; ``reset(seed=[s0, s1, ...])``
    seeds env ``i`` with ``s_i`` (as a ``SyncVectorEnv`` of single envs would); ``reset()``
    continues every env's own stream.

    ``threads``: the size of this instance's own thread pool (default: one per core, at most
    one per env). Task config as for :class:`DockingEnv`.
    """

    def __init__(
        self,
        num_envs: int = 1,
        threads: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.SAME_STEP,
        config=None,
        run_dir=None,
        render_mode=None,
        **task,
    ):
        if render_mode is not None:
            raise ValueError(f"render_mode {render_mode!r}: this env does not render")
        mode = AutoresetMode(autoreset_mode)
        if mode not in (AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP):
            raise ValueError(f"autoreset_mode {mode}: SAME_STEP or NEXT_STEP")
        self.metadata = {"autoreset_mode": mode, "render_modes": []}
        self.render_mode = None
        self._core = _core(num_envs, threads, config, run_dir, task)
        self.num_envs = self._core.num_envs
        self.single_observation_space, self.single_action_space = _spaces(self._core)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._was_reset = False
        # NEXT_STEP: which envs reset on the next step, and their new first observations.
        self._autoreset = np.zeros(self.num_envs, dtype=np.bool_)
        self._pending = np.zeros((self.num_envs, self._core_obs_dim()), dtype=np.float32)

    def _core_obs_dim(self) -> int:
        return int(self.single_observation_space.shape[0])

    @property
    def num_threads(self) -> int:
        """The size of the instance's thread pool."""
        return self._core.num_threads

    @property
    def task_toml(self) -> str:
        """The resolved task configuration, as TOML."""
        return self._core.task_toml

    def _reset_infos(self) -> dict[str, Any]:
        infos: dict[str, Any] = {}
        for k in INFO_KEYS:
            v = _reset_value(k)
            if isinstance(v, str):
                infos[k] = np.full(self.num_envs, v, dtype=object)
            else:
                infos[k] = np.full(self.num_envs, v, dtype=type(v))
            infos[f"_{k}"] = np.ones(self.num_envs, dtype=np.bool_)
        return infos

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        super().reset(seed=seed if isinstance(seed, (int, np.integer)) else None)
        if options:
            raise ValueError(f"reset options {sorted(options)}: this env takes none")
        if isinstance(seed, (int, np.integer)):
            obs = self._core.reset(int(seed))
        else:
            if seed is None:
                seed = [None] * self.num_envs
            if len(seed) != self.num_envs:
                raise ValueError(f"reset: expected {self.num_envs} seeds, got {len(seed)}")
            if not self._was_reset:
                # The core's first reset starts it; then the given seeds, env by env.
                obs = self._core.reset(0)
            if self._was_reset or any(s is not None for s in seed):
                obs = np.stack(
                    [
                        self._core.reset_env(i, s) if (s is not None or self._was_reset) else obs[i]
                        for i, s in enumerate(seed)
                    ]
                )
        self._was_reset = True
        self._autoreset[:] = False
        return obs, self._reset_infos()

    def step(self, actions):
        if not self._was_reset:
            raise RuntimeError("step before reset(): call reset() first")
        a = np.asarray(actions, dtype=np.float32)
        if self.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP:
            return self._step_next(a)
        out = self._core.step(a)
        done = out["done"]
        infos: dict[str, Any] = {}
        for k, v in out["info"].items():
            arr = np.array(v, dtype=object) if k in _STR_KEYS else v
            infos[k] = arr
            infos[f"_{k}"] = np.ones(self.num_envs, dtype=np.bool_)
        if done.any():
            final_obs = np.full(self.num_envs, None, dtype=object)
            final_info: dict[str, Any] = {}
            for i in np.flatnonzero(done):
                final_obs[i] = out["final_obs"][i]
            for k, v in infos.items():
                if k.startswith("_"):
                    continue
                if k in _STR_KEYS:
                    f = np.full(self.num_envs, None, dtype=object)
                else:
                    f = np.zeros(self.num_envs, dtype=v.dtype)
                f[done] = v[done]
                final_info[k], final_info[f"_{k}"] = f, done.copy()
                # The top-level info of an auto-reset env is its new episode's reset info.
                v[done] = _reset_value(k)
            infos["final_obs"], infos["_final_obs"] = final_obs, done.copy()
            infos["final_info"], infos["_final_info"] = final_info, done.copy()
        return out["obs"], out["rewards"], out["terminated"], out["truncated"], infos

    def _step_next(self, a: np.ndarray):
        """NEXT_STEP: an env whose episode ended on the last step is not stepped now; it
        returns its new episode's first observation with reward 0 and no flags."""
        resetting = self._autoreset.copy()
        out = self._core.step(a, active=~resetting) if resetting.any() else self._core.step(a)
        done = out["done"]
        obs = np.where(done[:, None], out["final_obs"], out["obs"])
        obs[resetting] = self._pending[resetting]
        self._pending[done] = out["obs"][done]
        rewards, terminated, truncated = out["rewards"], out["terminated"], out["truncated"]
        rewards[resetting] = 0.0
        terminated[resetting] = False
        truncated[resetting] = False
        infos: dict[str, Any] = {}
        for k, v in out["info"].items():
            arr = np.array(v, dtype=object) if k in _STR_KEYS else v
            arr[resetting] = _reset_value(k)
            infos[k], infos[f"_{k}"] = arr, np.ones(self.num_envs, dtype=np.bool_)
        self._autoreset = done.copy()
        return obs.astype(np.float32, copy=False), rewards, terminated, truncated, infos
