"""Shared fixtures of the Python tests: the repository root, the Rust reference rollout
(`cargo run --example vec_rollout`) and a tiny trained run directory."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[3]
OBS_DIM, ACTION_DIM = 20, 6

# A short time limit so that rollouts of a few dozen steps cross autoresets.
SHORT_EPISODES = "[episode]\ntime_limit = 12\n"


RELEASE = ROOT / "target" / "release"
_built = False


def build_tools() -> None:
    """Builds the Rust reference example and the `resdock` binary once, the binary with the
    `lerobot` feature the export test needs (a no-op after `.ci/run`'s build of the same)."""
    global _built
    if not _built:
        subprocess.run(
            ["cargo", "build", "-q", "--release", "--workspace", "--example", "vec_rollout", "--bin", "resdock",
             "--features", "resdock-experiments/lerobot"],
            cwd=ROOT,
            check=True,
        )
        _built = True


def cargo_example(name: str, *args: str) -> str:
    """Runs a release example of the workspace and returns its stdout."""
    build_tools()
    out = subprocess.run([str(RELEASE / "examples" / name), *args], check=True, capture_output=True, text=True)
    return out.stdout


def rust_rollout(tmp: Path, n: int, threads: int, seed: int, task_toml: str | None, actions: np.ndarray):
    """The Rust `ParallelVecEnv` on `actions` ([steps, n, 6]): (reset obs, [per-step dicts])."""
    acts = tmp / "actions.f32"
    acts.write_bytes(np.ascontiguousarray(actions, dtype="<f4").tobytes())
    task = "-"
    if task_toml is not None:
        task = str(tmp / "task.toml")
        Path(task).write_text(task_toml)
    out = tmp / "rollout.f32"
    cargo_example("vec_rollout", str(n), str(threads), str(seed), task, str(acts), str(out))
    data = np.fromfile(out, dtype="<f4")
    reset, pos = data[: n * OBS_DIM].reshape(n, OBS_DIM), n * OBS_DIM
    steps = []
    for _ in range(actions.shape[0]):
        rec = {}
        for key, width in (("obs", OBS_DIM), ("rewards", 1), ("terminated", 1), ("truncated", 1), ("done", 1), ("final_obs", OBS_DIM)):
            chunk = data[pos : pos + n * width]
            pos += n * width
            rec[key] = chunk.reshape(n, OBS_DIM) if width > 1 else chunk
        steps.append(rec)
    assert pos == data.size
    return reset, steps


def random_actions(seed: int, steps: int, n: int) -> np.ndarray:
    """Seeded actions in [-1, 1], float32, [steps, n, 6]."""
    return np.random.default_rng(seed).uniform(-1, 1, size=(steps, n, ACTION_DIM)).astype(np.float32)


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory) -> Path:
    """A run directory with every Table 1 policy trained on a tiny budget (`reproduce
    --quick` with a smaller overlay) and two training seeds, made once per test session; or
    `RESDOCK_TEST_RUN_DIR`."""
    given = os.environ.get("RESDOCK_TEST_RUN_DIR")
    if given:
        return Path(given)
    tmp = tmp_path_factory.mktemp("run")
    cfg = tmp / "tiny.toml"
    cfg.write_text(
        "[task.episode]\ntime_limit = 150\n[demos]\nn = 2\nclean_ablation = false\n[dp]\nepochs = 2\nsnapshot_every = 2\n"
        "[eval]\nepisodes = 2\ncurve_episodes = 2\n[budget]\nnum_envs = 2\nthreads = 2\n"
        "residual_env_steps = 64\nchunk_env_steps = 64\nscratch_env_steps = 64\neval_every = 64\nppo_seeds = 2\n"
        "[ablations]\nresi_paper_log_std = false\n"
    )
    build_tools()
    subprocess.run(
        [str(RELEASE / "resdock"), "reproduce", "--quick", "-q", "--config", str(cfg), "--runs", str(tmp)],
        cwd=ROOT,
        check=True,
    )
    runs = [p for p in tmp.iterdir() if p.is_dir()]
    assert len(runs) == 1, runs
    return runs[0]
