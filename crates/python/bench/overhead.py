"""The binding's overhead: DockingVectorEnv.step from Python against the Rust ParallelVecEnv.

Both step the same envs (same task, seed, threads) with the same actions; the Rust side is
the workspace's `vec_rollout` example, which times its step loop alone. Rounds alternate
Rust and Python so that a changing machine load hits both alike.

    python crates/python/bench/overhead.py [--envs 64] [--threads 2] [--steps 200] [--rounds 5]
"""

from __future__ import annotations

import argparse
import re
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

import resdock

ROOT = Path(__file__).resolve().parents[3]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    actions = np.random.default_rng(1).uniform(-1, 1, (a.steps, a.envs, 6)).astype(np.float32)
    tmp = Path(tempfile.mkdtemp())
    (tmp / "a.f32").write_bytes(actions.astype("<f4").tobytes())
    exe = ROOT / "target" / "release" / "examples" / "vec_rollout"
    venv = resdock.DockingVectorEnv(a.envs, threads=a.threads)
    # Both sides time a warm pass: the Rust process runs the sequence once untimed first
    # (vec_rollout's WARMUP), and the Python env runs it once here before the rounds.
    venv.reset(seed=a.seed)
    for t in range(a.steps):
        venv.step(actions[t])
    rust, py = [], []
    for r in range(a.rounds):
        out = subprocess.run(
            [str(exe), str(a.envs), str(a.threads), str(a.seed), "-", str(tmp / "a.f32"), str(tmp / "o.f32"), "1"],
            check=True, capture_output=True, text=True,
        ).stdout
        rust.append(float(re.search(r"seconds=([0-9.]+)", out).group(1)))
        venv.reset(seed=a.seed)
        t0 = time.perf_counter()
        for t in range(a.steps):
            venv.step(actions[t])
        py.append(time.perf_counter() - t0)
        print(f"round {r}: rust {rust[-1]:.3f} s, python {py[-1]:.3f} s, ratio {py[-1] / rust[-1]:.4f}")
    # The binding's own work per step, without physics: a step in which no env is active
    # (`step_masked`) still validates the actions, crosses the GIL and builds every array.
    idle = np.zeros(a.envs, dtype=np.bool_)
    k = 2000
    t0 = time.perf_counter()
    for _ in range(k):
        venv._core.step(actions[0], active=idle)
    binding = (time.perf_counter() - t0) / k
    print(f"binding alone (no env stepped): {binding * 1e6:.1f} µs per vector step, "
          f"{100 * binding / (np.median(rust) / a.steps):.3f} % of a Rust vector step")
    ratios = np.array(py) / np.array(rust)
    n = a.envs * a.steps
    print(
        f"{a.envs} envs, {a.threads} threads, {a.steps} steps × {a.rounds} rounds: "
        f"rust median {np.median(rust):.3f} s ({n / np.median(rust):.0f} env-steps/s), "
        f"python median {np.median(py):.3f} s ({n / np.median(py):.0f} env-steps/s); "
        f"python/rust per round: median {np.median(ratios):.4f}, min {ratios.min():.4f}, max {ratios.max():.4f}"
    )


if __name__ == "__main__":
    main()
