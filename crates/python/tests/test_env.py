"""The Gymnasium contract of resdock.DockingEnv / DockingVectorEnv, and parity with Rust.

Laws checked here:
- Gymnasium's own checker accepts the single env, with every warning an error;
- the same seeds and actions through Python and through the Rust ``ParallelVecEnv`` give
  bit-identical observations, rewards and flags, across autoresets;
- ``DockingVectorEnv`` equals a ``SyncVectorEnv`` of single ``DockingEnv``s with the same
  seeds, in same-step and next-step autoreset modes (observations, rewards, flags, infos,
  final observations and infos);
- a bad action raises ValueError, and the env then steps exactly as if it had not been given.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import resdock
from conftest import SHORT_EPISODES, random_actions, rust_rollout

SHORT = {"episode": {"time_limit": 12}}


# The task's observation space is unbounded by design (positions, velocities; a physics
# fault is reported by truncation, never clipped away): the checker's heuristic says so.
UNBOUNDED_OBS = (
    "A Box observation space minimum value is -infinity",
    "A Box observation space maximum value is infinity",
)


def test_check_env_passes_and_skips_nothing():
    env = gym.make(resdock.ENV_ID)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    env.close()
    other = [str(w.message) for w in caught if not any(u in str(w.message) for u in UNBOUNDED_OBS)]
    assert other == [], other
    assert len(caught) == 2, [str(w.message) for w in caught]


def test_registered_ids_make_both_envs():
    env = gym.make(resdock.ENV_ID, **SHORT)
    assert isinstance(env.unwrapped, resdock.DockingEnv)
    assert env.observation_space.dtype == np.float32 and env.observation_space.shape == (20,)
    assert env.action_space.dtype == np.float32 and env.action_space.shape == (6,)
    assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
    venv = gym.make_vec(resdock.ENV_ID, num_envs=3, **SHORT)
    assert isinstance(venv, resdock.DockingVectorEnv)
    assert venv.num_envs == 3
    assert venv.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert venv.single_observation_space == env.observation_space
    assert venv.observation_space.shape == (3, 20)
    assert venv.action_space.shape == (3, 6)


def test_info_carries_the_task_metrics_as_plain_numbers():
    env = resdock.DockingEnv(**SHORT)
    _, info = env.reset(seed=1)
    assert sorted(info) == sorted(resdock.INFO_KEYS)
    _, _, _, _, info = env.step(np.zeros(6, dtype=np.float32))
    assert info["episode_step"] == 1
    for k in ("success", "fault", "command_drift_limited"):
        assert type(info[k]) is bool, k
    for k in ("hold_count", "clipped_actions", "episode_step"):
        assert type(info[k]) is int, k
    for k in ("position_error_m", "contact_force_n", "seat_gap_m"):
        assert type(info[k]) is float, k
    assert info["position_error_m"] > 0


def test_the_wrist_wrench_observation_appends_six_entries():
    """`observation.wrench = True` gives 26-D observations whose first 20 are the 20-D env's,
    and at the reset (at rest) the force entries read the segment's weight over the range."""
    plain = resdock.DockingEnv(**SHORT)
    wrench = resdock.DockingEnv(episode={"time_limit": 12}, observation={"wrench": True})
    assert plain.observation_space.shape == (20,)
    assert wrench.observation_space.shape == (26,)
    a, _ = plain.reset(seed=4)
    b, _ = wrench.reset(seed=4)
    np.testing.assert_array_equal(a, b[:20])
    weight = 150.0 * 9.81
    assert abs(np.linalg.norm(b[20:23].astype(np.float64)) * 10_000.0 - weight) < 1e-3 * weight
    for _ in range(5):
        act = np.full(6, 0.3, dtype=np.float32)
        a, *_ = plain.step(act)
        b, _, _, _, info = wrench.step(act)
        np.testing.assert_array_equal(a, b[:20])
        assert info["wrist_force_n"] > 0.9 * weight


def test_unknown_task_keys_and_bad_values_raise_value_error(tmp_path):
    with pytest.raises(ValueError, match="unknown key `task.episode.time_limt`"):
        resdock.DockingEnv(episode={"time_limt": 5})
    with pytest.raises(ValueError, match="unknown key `task.nonsense`"):
        resdock.DockingVectorEnv(2, nonsense={"x": 1})
    with pytest.raises(ValueError, match="time_limit"):
        resdock.DockingEnv(episode={"time_limit": 0})
    bad = tmp_path / "bad.toml"
    bad.write_text("[reward]\nhold_stepz = 3\n")
    with pytest.raises(ValueError, match="unknown key `task.reward.hold_stepz`"):
        resdock.DockingEnv(config=bad)
    good = tmp_path / "good.toml"
    good.write_text(SHORT_EPISODES)
    assert "time_limit = 12" in resdock.DockingEnv(config=good).task_toml
    with pytest.raises(FileNotFoundError):
        resdock.DockingEnv(config=tmp_path / "missing.toml")
    with pytest.raises(ValueError, match="one of"):
        resdock.DockingEnv(config=good, **SHORT)


@pytest.mark.parametrize("threads", [1, 2])
def test_bit_identical_to_the_rust_parallel_vec_env(tmp_path, threads):
    n, steps, seed = 4, 30, 7
    actions = random_actions(3, steps, n)
    reset, want = rust_rollout(tmp_path, n, threads, seed, SHORT_EPISODES, actions)
    venv = resdock.DockingVectorEnv(n, threads=threads, **SHORT)
    obs, _ = venv.reset(seed=seed)
    assert obs.dtype == np.float32
    np.testing.assert_array_equal(obs, reset)
    autoresets = 0
    for t in range(steps):
        obs, rew, term, trunc, info = venv.step(actions[t])
        w = want[t]
        np.testing.assert_array_equal(obs, w["obs"], err_msg=f"step {t}")
        np.testing.assert_array_equal(rew, w["rewards"].astype(np.float64))
        np.testing.assert_array_equal(term, w["terminated"] == 1)
        np.testing.assert_array_equal(trunc, w["truncated"] == 1)
        done = w["done"] == 1
        autoresets += int(done.sum())
        if done.any():
            np.testing.assert_array_equal(info["_final_obs"], done)
            for i in np.flatnonzero(done):
                np.testing.assert_array_equal(info["final_obs"][i], w["final_obs"][i])
        else:
            assert "final_obs" not in info
    assert autoresets >= n, "the rollout crossed too few autoresets"


def _assert_same_infos(a: dict, b: dict, where: str):
    assert sorted(a) == sorted(b), where
    for k in a:
        if isinstance(a[k], dict):
            _assert_same_infos(a[k], b[k], f"{where}/{k}")
        elif k == "final_obs":
            for x, y in zip(a[k], b[k]):
                assert (x is None) == (y is None), f"{where}/{k}"
                if x is not None:
                    np.testing.assert_array_equal(x, y, err_msg=f"{where}/{k}")
        else:
            assert a[k].dtype == b[k].dtype, f"{where}/{k}: {a[k].dtype} vs {b[k].dtype}"
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"{where}/{k}")


@pytest.mark.parametrize("mode", [AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP])
def test_equals_a_sync_vector_env_of_single_envs(mode):
    n, steps = 3, 30
    seeds = [11, 12, 13]
    actions = random_actions(5, steps, n)
    ours = resdock.DockingVectorEnv(n, threads=2, autoreset_mode=mode, **SHORT)
    ref = SyncVectorEnv([lambda: resdock.DockingEnv(**SHORT) for _ in range(n)], autoreset_mode=mode)
    o1, i1 = ours.reset(seed=seeds)
    o2, i2 = ref.reset(seed=seeds)
    np.testing.assert_array_equal(o1, o2)
    _assert_same_infos(i1, i2, "reset")
    ended = 0
    for t in range(steps):
        r1 = ours.step(actions[t])
        r2 = ref.step(actions[t])
        for k, (x, y) in enumerate(zip(r1[:4], r2[:4])):
            assert x.dtype == y.dtype, (t, k)
            np.testing.assert_array_equal(x, y, err_msg=f"step {t}, item {k}")
        _assert_same_infos(r1[4], r2[4], f"step {t}")
        ended += int((r1[2] | r1[3]).sum())
    assert ended >= n


def test_arrays_are_fresh_every_step():
    venv = resdock.DockingVectorEnv(2, **SHORT)
    o0, _ = venv.reset(seed=0)
    o1, r1, *_ = venv.step(np.zeros((2, 6), np.float32))
    o2, r2, *_ = venv.step(np.zeros((2, 6), np.float32))
    assert not np.shares_memory(o1, o2) and not np.shares_memory(o0, o1)
    assert not np.shares_memory(r1, r2)


@pytest.mark.parametrize(
    "bad, message",
    [
        (np.zeros(5, np.float32), "expected shape"),
        (np.array([0, 0, np.nan, 0, 0, 0], np.float32), r"^action\[2\] is not finite \(NaN\)$"),
        (np.array([0, 0, 0, -np.inf, 0, 0]), r"^action\[3\] is not finite \(-inf\)$"),
    ],
)
def test_a_bad_action_raises_value_error_and_the_env_steps_on(bad, message):
    env, twin = resdock.DockingEnv(**SHORT), resdock.DockingEnv(**SHORT)
    env.reset(seed=4)
    twin.reset(seed=4)
    a = np.full(6, 0.3, np.float32)
    env.step(a)
    twin.step(a)
    with pytest.raises(ValueError, match=message):
        env.step(bad)
    for _ in range(3):
        x, y = env.step(a), twin.step(a)
        np.testing.assert_array_equal(x[0], y[0])
        assert x[1:4] == y[1:4]


def test_a_bad_vector_action_raises_value_error_and_steps_nothing():
    venv, twin = resdock.DockingVectorEnv(2, **SHORT), resdock.DockingVectorEnv(2, **SHORT)
    venv.reset(seed=9)
    twin.reset(seed=9)
    bad = np.zeros((2, 6), np.float32)
    bad[1, 4] = np.nan
    with pytest.raises(ValueError, match=r"action batch\[10\] is not finite"):
        venv.step(bad)
    with pytest.raises(ValueError, match=r"expected shape \(2, 6\), got \(3, 6\)$"):
        venv.step(np.zeros((3, 6), np.float32))
    a = np.full((2, 6), -0.2, np.float32)
    np.testing.assert_array_equal(venv.step(a)[0], twin.step(a)[0])


def test_seeded_resets_are_reproducible_and_streams_continue():
    env = resdock.DockingEnv(**SHORT)
    a, _ = env.reset(seed=123)
    b, _ = env.reset(seed=123)
    c, _ = env.reset()
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
