"""`resdock plan` run by Ray (a 2-node local cluster, one CPU each) and by submitit (its local
executor, as on Slurm): with one job's process killed mid-run and retried, every result file
equals the sequential `reproduce`'s (wall-clock fields aside)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest

from conftest import RELEASE, build_tools

ray = pytest.importorskip("ray")
submitit = pytest.importorskip("submitit")

from resdock.sweep import levels, read_plan, run_ray, run_slurm  # noqa: E402


def resdock(*args: str, **kw) -> subprocess.CompletedProcess:
    build_tools()
    env = {k: v for k, v in os.environ.items() if k not in ("RAYON_NUM_THREADS", "RESDOCK_KILL_AT")}
    return subprocess.run([str(RELEASE / "resdock"), *args], check=True, capture_output=True, text=True, env=env, **kw)


@pytest.fixture(scope="module")
def sequential(tmp_path_factory) -> Path:
    runs = tmp_path_factory.mktemp("seq")
    resdock("--threads", "1", "reproduce", "-q", "--quick", "--seeds", "2", "--runs", str(runs))
    (run,) = list(runs.iterdir())
    return run


def plan(tmp: Path) -> tuple[Path, Path]:
    run = tmp / "run"
    out = resdock("--threads", "1", "plan", "reproduce", "--quick", "--seeds", "2", "--run-dir", str(run))
    p = tmp / "plan.jsonl"
    p.write_text(out.stdout)
    return run.resolve(), p


def kill_mid_run(run: Path, job_id: str, after_s: float = 1.5) -> threading.Thread:
    """SIGKILLs the `resdock job ... <job_id>` process on `run` once it has run `after_s`."""

    def find() -> int | None:
        for d in Path("/proc").iterdir():
            if not d.name.isdigit():
                continue
            try:
                args = (d / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            args = [a.decode(errors="replace") for a in args]
            if "job" in args and job_id in args and str(run) in args:
                return int(d.name)
        return None

    def go():
        t0 = time.monotonic()
        while time.monotonic() - t0 < 600:
            pid = find()
            if pid is not None:
                time.sleep(after_s)
                try:
                    os.kill(pid, signal.SIGKILL)
                    go.killed = True
                except ProcessLookupError:
                    pass
                return
            time.sleep(0.02)

    go.killed = False
    t = threading.Thread(target=go, daemon=True)
    t.go = go
    t.start()
    return t


def _strip(v):
    if isinstance(v, dict):
        for k in ("seconds", "cpu_seconds", "env_steps_this_call"):
            v.pop(k, None)
    return v


def _metrics(text: str) -> list[str]:
    rows = [l.split(",") for l in text.splitlines()]
    keep = [i for i, h in enumerate(rows[0]) if h != "charts/sps" and not h.startswith("time/")]
    return [",".join(r[i] if i < len(r) else "" for i in keep) for r in rows]


def _without_cost(html: str) -> str:
    i, j = html.find('<section id="cost">'), html.find("</section>")
    return html[:i] + html[j:] if 0 <= i < j else html


def differences(a: Path, b: Path) -> list[str]:
    """What differs between two run directories' result files (as the Rust tests compare)."""
    fa = {str(p.relative_to(a)) for p in a.rglob("*") if p.is_file()}
    fb = {str(p.relative_to(b)) for p in b.rglob("*") if p.is_file()}
    diff = [f"{f}: only in one" for f in sorted(fa ^ fb)]
    for f in sorted(fa & fb):
        pa, pb = a / f, b / f
        name = pa.name
        if name == "timings.csv" or f.endswith("report/cost.md"):
            same = True
        elif f.endswith("report/index.html"):
            same = _without_cost(pa.read_text()) == _without_cost(pb.read_text())
        elif name == "summary.json" or f.endswith("demos/report.json"):
            same = _strip(json.loads(pa.read_text())) == _strip(json.loads(pb.read_text()))
        elif name == "metrics.csv":
            same = _metrics(pa.read_text()) == _metrics(pb.read_text())
        else:
            same = pa.read_bytes() == pb.read_bytes()
        if not same:
            diff.append(f"{f}: differs")
    return diff


def test_the_plan_reads_in_dependency_levels(tmp_path):
    _, p = plan(tmp_path)
    jobs = read_plan(p)
    assert len(jobs) == 23
    lv = levels(jobs)
    assert [j.id for j in lv[0]][:1] == ["collect-demos"]
    assert lv[-1] == [j for j in jobs if j.id == "report"]
    bad = tmp_path / "bad.jsonl"
    bad.write_text(p.read_text().replace('"depends_on":["collect-demos"]', '"depends_on":["nope"]', 1))
    with pytest.raises(ValueError, match="nope"):
        read_plan(bad)


def test_ray_two_nodes_with_a_killed_job_give_the_sequential_bytes(sequential, tmp_path):
    from ray.cluster_utils import Cluster

    run, p = plan(tmp_path)
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    cluster.add_node(num_cpus=1)
    try:
        killer = kill_mid_run(run, "ppo/resi/0")
        done = run_ray(read_plan(p), str(tmp_path / "logs"), address=cluster.address, max_retries=1)
        killer.join(timeout=5)
        assert killer.go.killed, "the Resi job was not killed"
        assert len(done) == 23
        assert len({r["node"] for r in done}) == 2, "both nodes ran jobs"
    finally:
        ray.shutdown()
        cluster.shutdown()
    assert differences(sequential, run) == []


def test_submitit_local_with_a_killed_job_gives_the_sequential_bytes(sequential, tmp_path):
    run, p = plan(tmp_path)
    killer = kill_mid_run(run, "ppo/c-resi/0")
    done = run_slurm(read_plan(p), str(tmp_path / "logs"), str(tmp_path / "submitit"), cluster="local", retries=1)
    killer.join(timeout=5)
    assert killer.go.killed, "the C-Resi job was not killed"
    assert len(done) == 23
    assert differences(sequential, run) == []
