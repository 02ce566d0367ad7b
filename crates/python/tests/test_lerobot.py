"""`resdock export-demos --format lerobot`, read back with pyarrow.

Law: the LeRobotDataset holds exactly the demonstrations: one row per demo step, episodes
in order with the safetensors file's boundaries, the same float32 values; info.json, the
episodes table, the tasks table (task as the pandas index) and stats.json agree with them.
"""

from __future__ import annotations

import json
import struct
import subprocess

import numpy as np
import pyarrow.parquet as pq

from conftest import RELEASE, build_tools


def read_safetensors(path):
    """The tensors of a safetensors file as numpy arrays (the format: u64 header length,
    JSON header, raw little-endian data)."""
    raw = path.read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    dtypes = {"F32": "<f4", "I64": "<i8"}
    out = {}
    for k, v in header.items():
        if k == "__metadata__":
            continue
        a, b = v["data_offsets"]
        out[k] = np.frombuffer(raw[8 + n + a : 8 + n + b], dtype=dtypes[v["dtype"]]).reshape(v["shape"])
    return out


def test_export_reads_back_equal(tiny_run, tmp_path):
    build_tools()
    demos = tiny_run / "demos" / "demos.safetensors"
    out = tmp_path / "lerobot"
    subprocess.run(
        [str(RELEASE / "resdock"), "-q", "export-demos", "--format", "lerobot", "--dataset", str(demos), "-o", str(out)],
        check=True,
    )
    src = read_safetensors(demos)
    obs, act, ends = src["obs"], src["action"], src["episode_ends"]
    n, e = obs.shape[0], ends.shape[0]

    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 10
    assert (info["total_frames"], info["total_episodes"], info["total_tasks"]) == (n, e, 1)
    assert info["video_path"] is None
    feats = info["features"]
    assert feats["observation.state"]["shape"] == [20] and len(feats["observation.state"]["names"]) == 20
    assert feats["action"] == {"dtype": "float32", "shape": [6], "names": ["dx", "dy", "dz", "drx", "dry", "drz"]}
    for k in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert k in feats, k

    data = pq.read_table(out / "data" / "chunk-000" / "file-000.parquet")
    assert data.num_rows == n
    md = pq.ParquetFile(out / "data" / "chunk-000" / "file-000.parquet").metadata
    assert md.row_group(0).column(0).compression == "SNAPPY"
    assert str(data.schema.field("observation.state").type) == "fixed_size_list<item: float>[20]"
    state = np.asarray(data.column("observation.state").combine_chunks().flatten()).reshape(n, 20)
    action = np.asarray(data.column("action").combine_chunks().flatten()).reshape(n, 6)
    np.testing.assert_array_equal(state, obs)
    np.testing.assert_array_equal(action, act)
    ep = data.column("episode_index").to_numpy()
    fi = data.column("frame_index").to_numpy()
    starts = np.concatenate([[0], ends[:-1]])
    want_ep = np.repeat(np.arange(e), ends - starts)
    np.testing.assert_array_equal(ep, want_ep)
    np.testing.assert_array_equal(fi, np.arange(n) - starts[want_ep])
    np.testing.assert_array_equal(data.column("index").to_numpy(), np.arange(n))
    np.testing.assert_array_equal(data.column("timestamp").to_numpy(), (fi / np.float32(10)).astype(np.float32))
    assert set(data.column("task_index").to_numpy()) == {0}

    episodes = pq.read_table(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pydict()
    assert episodes["episode_index"] == list(range(e))
    assert episodes["dataset_from_index"] == list(starts) and episodes["dataset_to_index"] == list(ends)
    assert episodes["length"] == list(ends - starts)
    assert all(len(t) == 1 for t in episodes["tasks"])

    tasks = pq.read_table(out / "meta" / "tasks.parquet")
    assert tasks.schema.pandas_metadata["index_columns"] == ["task"]
    assert tasks.column("task_index").to_pylist() == [0]
    assert tasks.column("task").to_pylist() == episodes["tasks"][0]

    stats = json.loads((out / "meta" / "stats.json").read_text())
    s = stats["observation.state"]
    np.testing.assert_allclose(s["mean"], obs.astype(np.float64).mean(axis=0), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(s["std"], obs.astype(np.float64).std(axis=0), rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(s["min"], obs.min(axis=0).astype(np.float64))
    np.testing.assert_allclose(s["q50"], np.quantile(obs.astype(np.float64), 0.5, axis=0), rtol=1e-12)
    assert s["count"] == [n]
