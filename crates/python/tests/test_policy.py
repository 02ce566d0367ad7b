"""resdock.load_policy: a run's trained policies, callable from Python.

Laws: every Table 1 policy loads and gives finite actions in [-1, 1] of shape [n, 6];
two loads of a policy on the same thread count give bit-identical actions on the same
rollout (deterministic, receding horizon inside), another thread count the same to float
rounding (the DP splits its batch per thread); a training seed slot loads the same policy as
its checkpoint path, and another slot's acts differently; PPO from scratch (no DP, no sampling noise) evaluated from Python
on the Table 1 seeds gives exactly the episodes ``resdock eval`` wrote; bad input raises
ValueError / FileNotFoundError.
"""

from __future__ import annotations

import csv

import numpy as np
import pytest

import resdock


def _rollout(policy, run, n=2, steps=40, seed=3):
    venv = resdock.DockingVectorEnv(n, threads=2, run_dir=run)
    obs, _ = venv.reset(seed=seed)
    acts = [policy.act(obs)]
    for _ in range(steps):
        obs, _, term, trunc, _ = venv.step(acts[-1])
        acts.append(policy.act(obs, done=term | trunc))
    return np.stack(acts)


@pytest.mark.parametrize("kind", ["dp", "resi", "c-resi", "scratch"])
def test_every_policy_loads_and_acts_deterministically(tiny_run, kind):
    p = resdock.load_policy(tiny_run, kind, threads=2)
    assert p.kind == kind and p.num_envs is None
    a = _rollout(p, tiny_run)
    assert a.dtype == np.float32 and a.shape == (41, 2, 6)
    assert np.isfinite(a).all() and (np.abs(a) <= 1).all()
    assert p.num_envs == 2
    b = _rollout(resdock.load_policy(tiny_run, kind, threads=2), tiny_run)
    np.testing.assert_array_equal(a, b)
    # Another thread count splits the DP's batches differently: equal to float rounding on
    # the first step (the same observations), and close over the closed-loop rollout, whose
    # contacts amplify the rounding (measured: 4 of 492 entries of a Resi rollout off by up to
    # 4.8e-4 at 40 steps).
    c = _rollout(resdock.load_policy(tiny_run, kind, threads=1), tiny_run)
    np.testing.assert_allclose(a[0], c[0], rtol=0, atol=1e-5)
    np.testing.assert_allclose(a, c, rtol=0, atol=2e-3)


def test_scratch_from_python_matches_resdock_eval(tiny_run):
    rows = list(csv.DictReader(open(tiny_run / "eval" / "scratch.csv")))
    seeds = [int(r["seed"]) for r in rows]
    n = len(seeds)
    p = resdock.load_policy(tiny_run, "scratch")
    venv = resdock.DockingVectorEnv(n, run_dir=tiny_run)
    obs, _ = venv.reset(seed=seeds)
    steps, success = np.zeros(n, int), np.zeros(n, bool)
    running = np.ones(n, bool)
    a = p.act(obs)
    while running.any():
        obs, _, term, trunc, _ = venv.step(a)
        steps += running
        success |= running & term
        running &= ~(term | trunc)
        a = p.act(obs, done=term | trunc)
    assert list(steps) == [int(r["steps"]) for r in rows]
    assert list(success) == [r["success"] in ("true", "1", "True") for r in rows]


@pytest.mark.parametrize("kind, stage", [("resi", "residual"), ("c-resi", "chunk"), ("scratch", "scratch")])
def test_a_seed_slot_loads_that_seeds_final_checkpoint(tiny_run, kind, stage):
    slot1 = _rollout(resdock.load_policy(tiny_run, kind, threads=2, seed_slot=1), tiny_run)
    final = tiny_run / stage / "seed_1" / "checkpoints" / "final.safetensors"
    assert final.is_file(), sorted((tiny_run / stage).iterdir())
    by_path = _rollout(resdock.load_policy(tiny_run, kind, threads=2, checkpoint=final), tiny_run)
    np.testing.assert_array_equal(slot1, by_path)
    slot0 = _rollout(resdock.load_policy(tiny_run, kind, threads=2, seed_slot=0), tiny_run)
    np.testing.assert_array_equal(slot0, _rollout(resdock.load_policy(tiny_run, kind, threads=2), tiny_run))
    # Another training seed: other initial weights, other actions.
    assert np.abs(slot1 - slot0).max() > 1e-3


def test_bad_seed_slots_are_value_errors(tiny_run):
    with pytest.raises(ValueError, match="trained once"):
        resdock.load_policy(tiny_run, "dp", seed_slot=1)
    with pytest.raises(ValueError, match="--seeds 3"):
        resdock.load_policy(tiny_run, "resi", seed_slot=2)
    with pytest.raises(ValueError, match=r"^config: `seed-slot` names a checkpoint itself; give it or a checkpoint, not both$"):
        resdock.load_policy(tiny_run, "resi", seed_slot=1, checkpoint=tiny_run / "x.ckpt")


def test_bad_input_is_a_python_error(tiny_run, tmp_path):
    with pytest.raises(ValueError, match="unknown policy"):
        resdock.load_policy(tiny_run, "nope")
    with pytest.raises(ValueError, match="expert"):
        resdock.load_policy(tiny_run, "expert")
    with pytest.raises(FileNotFoundError, match="run config"):
        resdock.load_policy(tmp_path, "dp")
    p = resdock.load_policy(tiny_run, "dp")
    with pytest.raises(ValueError, match=r"expected shape \(n ≥ 1, 20\), got \(2, 19\)$"):
        p.act(np.zeros((2, 19), np.float32))
    bad = np.zeros((2, 20), np.float32)
    bad[0, 3] = np.nan
    with pytest.raises(ValueError, match="not finite"):
        p.act(bad)
