"""Loads a dataset written by ``resdock export-demos --format lerobot`` with LeRobot itself and
iterates one batch: the check that LeRobot reads what resdock writes. Optional, not part of the
build (LeRobot pulls in torch):

    pip install -r scripts/requirements-lerobot.txt
    resdock export-demos --format lerobot --dataset runs/<dir>/demos/demos.safetensors -o DIR
    python scripts/lerobot_load.py DIR [--batch 32]

It prints the dataset's episode and frame counts, its features, one frame and the shapes of
one batch from a torch DataLoader, and checks them against ``meta/info.json``: every count and
shape must match, and the batch's episode indices must lie in range. Then it reads every
n/500-th frame through LeRobot and compares it, bit for bit, with the parquet row resdock wrote. No network access is
needed; the dataset is opened from DIR.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

try:
    import pyarrow.parquet as pq
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
except ImportError as e:  # pragma: no cover
    sys.exit(f"lerobot_load: {e}; install scripts/requirements-lerobot.txt into this environment")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("root", type=Path, help="the exported dataset's directory")
    ap.add_argument("--repo-id", default="resdock/kr210-docking")
    ap.add_argument("--batch", type=int, default=32)
    a = ap.parse_args()
    info = json.loads((a.root / "meta" / "info.json").read_text())

    ds = LeRobotDataset(a.repo_id, root=a.root)
    print(f"LeRobotDataset {a.repo_id} at {a.root}: {ds.num_episodes} episodes, {ds.num_frames} frames, fps {ds.fps}")
    print("features:", {k: (v["dtype"], tuple(v["shape"])) for k, v in ds.features.items()})
    frame = ds[0]
    print("frame 0:", {k: (tuple(v.shape) if hasattr(v, "shape") else v) for k, v in frame.items()})
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=a.batch, shuffle=True)))
    shapes = {k: tuple(v.shape) if hasattr(v, "shape") else len(v) for k, v in batch.items()}
    print(f"one batch of {a.batch}:", shapes)

    problems = []
    if ds.num_episodes != info["total_episodes"]:
        problems.append(f"episodes {ds.num_episodes} != info.json {info['total_episodes']}")
    if ds.num_frames != info["total_frames"]:
        problems.append(f"frames {ds.num_frames} != info.json {info['total_frames']}")
    for k, v in info["features"].items():
        if v["dtype"] in ("float32", "float64") and k in batch:
            # LeRobot hands out a shape-[1] feature as a scalar per frame.
            want = () if tuple(v["shape"]) == (1,) else tuple(v["shape"])
            if tuple(batch[k].shape[1:]) != want:
                problems.append(f"{k}: batch shape {tuple(batch[k].shape)} against info.json {v['shape']}")
    # Every frame as LeRobot reads it, against the parquet file resdock wrote.
    data = pq.read_table(a.root / "data" / "chunk-000" / "file-000.parquet")
    n = data.num_rows
    state = data.column("observation.state").combine_chunks().flatten().to_numpy().reshape(n, -1)
    action = data.column("action").combine_chunks().flatten().to_numpy().reshape(n, -1)
    episode = data.column("episode_index").to_numpy()
    for i in range(0, n, max(1, n // 500)):
        f = ds[i]
        if not (
            (f["observation.state"].numpy() == state[i]).all()
            and (f["action"].numpy() == action[i]).all()
            and int(f["episode_index"]) == int(episode[i])
        ):
            problems.append(f"frame {i}: LeRobot's values differ from the parquet row")
            break
    ep = batch["episode_index"]
    if int(ep.min()) < 0 or int(ep.max()) >= info["total_episodes"]:
        problems.append(f"episode_index out of range: {ep.tolist()}")
    if problems:
        sys.exit("lerobot_load: " + "; ".join(problems))
    print("ok: counts and shapes match meta/info.json; the frames read equal the parquet rows")


if __name__ == "__main__":
    main()
