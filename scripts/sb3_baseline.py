"""stable-baselines3's PPO from scratch on the docking task: a peer baseline beside Table 1's
"PPO from Scratch" row, with a learner that no one in this project wrote.

Optional, not part of the build (it needs torch). In a virtual environment:

    pip install -r scripts/requirements-sb3.txt
    pip install --no-build-isolation ./crates/python      # the resdock wheel (maturin)
    python scripts/sb3_baseline.py [--env-steps 499712] [--episodes 1000] [--seed 0]
                                   [--reward action-hold|dense] [--out runs/sb3]

What it does:
- trains SB3's ``PPO("MlpPolicy")`` on ``resdock.DockingVectorEnv`` (64 envs, the Rust threads
  stepping them with the GIL released), behind ``VecNormalize`` for the observations only, with
  the default task (the paper's sparse action-hold reward) and the same env-step budget, rollout
  shape and update schedule as the embedded default's ``[scratch]`` stage wherever SB3 has the
  knob (the rest is listed in ``HYPERPARAMETERS``' comments);
- evaluates the deterministic policy on the Table 1 seeds (``2000000000 + k``, one episode each,
  the same seeds as ``resdock eval``), which no training episode uses;
- writes ``OUT/eval.csv`` (seed, success, length, failure class), ``OUT/summary.json`` (success
  rate with its 95 % Wilson interval, mean lengths, failure counts, wall times, versions) and
  ``OUT/model.zip`` + ``OUT/vecnormalize.pkl``; every file is written to a temporary name and
  renamed.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import pickle
import platform
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

try:
    import stable_baselines3
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecEnv, VecMonitor, VecNormalize
except ImportError as e:  # pragma: no cover - the script's one optional dependency set
    sys.exit(f"sb3_baseline: {e}; install scripts/requirements-sb3.txt into this environment")

import resdock

# The embedded default's Table 1 seeds (`[eval] seed_base`).
TABLE1_SEED_BASE = 2_000_000_000
# The scratch stage's budget: 61 iterations of 64 envs x 128 steps.
DEFAULT_ENV_STEPS = 61 * 64 * 128


def hyperparameters() -> dict[str, Any]:
    """SB3 PPO's settings, each matched to the embedded default's `[scratch]` stage where SB3
    has the knob. Differences that remain: SB3 uses one Adam (lr 3e-4) for actor and critic,
    ours a critic lr of 5e-3; SB3 stops an update's epochs at approx-KL > 1.5 x target_kl, ours
    at target_kl; SB3 clips the sampled action to the box before the env (ours passes it and
    the env clips, the same effect); VecNormalize clips normalised observations at 10."""
    return dict(
        n_steps=128,  # [scratch] num_steps
        batch_size=64 * 128 // 4,  # num_minibatches = 4
        n_epochs=10,  # update_epochs
        learning_rate=3e-4,  # actor_lr
        gamma=0.995,
        gae_lambda=0.95,
        clip_range=0.2,
        ent_coef=0.0,
        vf_coef=0.5,
        max_grad_norm=1.0,
        target_kl=0.1,
        normalize_advantage=True,
        policy_kwargs=dict(
            net_arch=dict(pi=[512, 512], vf=[512, 512]),
            activation_fn=torch.nn.SiLU,
            log_std_init=0.0,  # [scratch] log_std_init
            ortho_init=True,  # gains sqrt 2 / 0.01 / 1, as [scratch.actor] and [scratch.critic]
        ),
    )


class DockingSB3VecEnv(VecEnv):
    """SB3's VecEnv API over ``resdock.DockingVectorEnv`` (same-step autoreset, as SB3's own):
    a done env's ``obs`` row is already the next episode's first observation, and its info
    carries ``terminal_observation``, ``TimeLimit.truncated`` and ``is_success``."""

    def __init__(self, num_envs: int, threads: int | None, seed: int, reward: str):
        self.venv = resdock.DockingVectorEnv(num_envs, threads=threads, reward={"kind": reward})
        super().__init__(num_envs, self.venv.single_observation_space, self.venv.single_action_space)
        self._base_seed = seed
        self._started = False
        self._actions: np.ndarray | None = None

    def reset(self):
        # The first reset seeds env i with derive_seed(seed, i); later ones continue the streams.
        obs, _ = self.venv.reset(seed=None if self._started else self._base_seed)
        self._started = True
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float32)

    def step_wait(self):
        obs, rewards, terminated, truncated, info = self.venv.step(self._actions)
        dones = terminated | truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for i in np.flatnonzero(dones):
            infos[i] = {
                "terminal_observation": info["final_obs"][i],
                "TimeLimit.truncated": bool(truncated[i] and not terminated[i]),
                "is_success": bool(terminated[i]),
            }
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        n = len(list(self._get_indices(indices)))
        if attr_name == "render_mode":
            return [None] * n
        return [getattr(self.venv, attr_name)] * n

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        raise AttributeError(f"DockingSB3VecEnv: cannot set {attr_name!r}")

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        raise AttributeError(f"DockingSB3VecEnv: no per-env method {method_name!r}")

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(list(self._get_indices(indices)))


def wilson(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The 95 % Wilson score interval of successes / n."""
    p = successes / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, c - h), min(1.0, c + h)


def evaluate(model: PPO, norm: VecNormalize, episodes: int, threads: int | None) -> list[dict[str, Any]]:
    """One episode per Table 1 seed, the policy's mean action, batches of up to 64 envs; an env
    whose episode ended keeps stepping (its next episode is ignored)."""
    rows: list[dict[str, Any]] = []
    for start in range(0, episodes, 64):
        seeds = [TABLE1_SEED_BASE + k for k in range(start, min(start + 64, episodes))]
        venv = resdock.DockingVectorEnv(len(seeds), threads=threads)
        obs, _ = venv.reset(seed=seeds)
        ended: dict[int, dict[str, Any]] = {}
        steps = 0
        while len(ended) < len(seeds):
            act, _ = model.predict(norm.normalize_obs(obs), deterministic=True)
            obs, _, terminated, truncated, info = venv.step(np.clip(act, -1.0, 1.0))
            steps += 1
            for i in np.flatnonzero(terminated | truncated):
                if i not in ended:
                    failure = info["final_info"]["failure"][i]
                    ended[i] = dict(
                        seed=seeds[i],
                        success=bool(terminated[i]),
                        length=steps,
                        failure=failure or "",
                    )
        rows.extend(ended[i] for i in range(len(seeds)))
        print(f"\reval: {len(rows)}/{episodes} episodes", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    return rows


def write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".partial")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--env-steps", type=int, default=DEFAULT_ENV_STEPS)
    ap.add_argument("--episodes", type=int, default=1000, help="Table 1 seeds to evaluate on")
    ap.add_argument("--seed", type=int, default=0, help="training seed (SB3 and the envs)")
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--threads", type=int, default=None, help="Rust threads (default: one per core)")
    ap.add_argument(
        "--reward",
        choices=["action-hold", "dense"],
        default="action-hold",
        help="training reward (the evaluation's success predicate is the same for both)",
    )
    ap.add_argument("--out", type=Path, default=Path("runs/sb3"))
    a = ap.parse_args()
    if a.env_steps < a.envs * 128 or a.episodes < 1:
        ap.error("--env-steps must cover one rollout (envs x 128) and --episodes must be >= 1")
    a.out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(os.cpu_count() or 1)

    env = VecNormalize(VecMonitor(DockingSB3VecEnv(a.envs, a.threads, a.seed, a.reward)), norm_obs=True, norm_reward=False)
    model = PPO("MlpPolicy", env, seed=a.seed, device="cpu", verbose=1, **hyperparameters())
    t0 = time.perf_counter()
    model.learn(total_timesteps=a.env_steps, progress_bar=False)
    train_s = time.perf_counter() - t0
    env.training = False
    buf = io.BytesIO()
    model.save(buf)
    write_atomic(a.out / "model.zip", buf.getvalue())
    write_atomic(a.out / "vecnormalize.pkl", pickle.dumps((env.obs_rms, env.clip_obs, env.epsilon)))

    t1 = time.perf_counter()
    rows = evaluate(model, env, a.episodes, a.threads)
    eval_s = time.perf_counter() - t1
    out = io.StringIO()
    w = csv.DictWriter(out, fieldnames=["seed", "success", "length", "failure"], lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    write_atomic(a.out / "eval.csv", out.getvalue().encode())

    n, k = len(rows), sum(r["success"] for r in rows)
    lo, hi = wilson(k, n)
    succ_len = [r["length"] for r in rows if r["success"]]
    summary = dict(
        learner=f"stable-baselines3 {stable_baselines3.__version__} PPO (MlpPolicy), torch {torch.__version__}",
        python=platform.python_version(),
        env_steps=int(model.num_timesteps),
        training_seed=a.seed,
        training_reward=a.reward,
        episodes=n,
        seeds=f"{TABLE1_SEED_BASE}..{TABLE1_SEED_BASE + n - 1}",
        success_rate=k / n,
        wilson_95=[lo, hi],
        mean_length_all=float(np.mean([r["length"] for r in rows])),
        mean_length_success=float(np.mean(succ_len)) if succ_len else None,
        failures=dict(Counter(r["failure"] for r in rows if not r["success"])),
        train_seconds=train_s,
        eval_seconds=eval_s,
        hyperparameters={k: (str(v) if k == "policy_kwargs" else v) for k, v in hyperparameters().items()},
    )
    write_atomic(a.out / "summary.json", (json.dumps(summary, indent=2) + "\n").encode())
    print(
        f"sb3 PPO from scratch: {100 * k / n:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}] on {n} Table 1 seeds, "
        f"{summary['mean_length_all']:.1f} steps (all); train {train_s:.0f} s, eval {eval_s:.0f} s -> {a.out}"
    )


if __name__ == "__main__":
    main()
