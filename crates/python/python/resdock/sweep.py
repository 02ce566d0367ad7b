"""Running a ``resdock plan`` on Ray or Slurm: each job is one ``resdock job`` call on a run
directory on storage every node sees, with the threads the plan gives it.

A plan is JSON lines (``resdock plan reproduce --run-dir R > plan.jsonl``), one job per line:
``id``, ``argv`` (the command), ``depends_on`` (ids), ``threads``, ``writes``. A job is
idempotent (a finished one does nothing, a killed one continues from its own files) and, with
the same seed and thread count, writes the bytes the sequential pipeline writes, so a job can
run on any node and be retried anywhere.

- :func:`run_ray`: one Ray task per job (``num_cpus`` = its threads, ``max_retries``,
  ``RAYON_NUM_THREADS`` set in the task: Ray sets only ``OMP_NUM_THREADS``), the dependencies as
  object refs. ``address`` joins an existing cluster (``ray.init(address=...)``); without one,
  ``ray.init()`` starts a local one.
- :func:`run_slurm`: submitit's ``AutoExecutor``, one ``map_array`` per dependency level,
  a failed job resubmitted up to ``retries`` times; ``cluster="local"`` runs the same on this
  machine (what the tests do).

``python -m resdock.sweep --backend ray|slurm PLAN`` is the command line; ``resdock sweep
--backend ray|slurm`` calls it. Ray and submitit are optional extras
(``pip install ./crates/python[ray]``, ``[slurm]``).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path


@dataclass(frozen=True)
class Job:
    """One line of a plan."""

    id: str
    argv: list[str]
    depends_on: list[str]
    threads: int
    writes: list[str] = field(default_factory=list)


class JobFailed(RuntimeError):
    """A job's command exited non-zero (the message names its log and the command)."""


def read_plan(path: str | os.PathLike) -> list[Job]:
    """Reads a plan; every dependency must be a job of the plan, no id may repeat, and the jobs
    must not wait on each other in a circle."""
    jobs = []
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        if not line.strip():
            continue
        d = json.loads(line)
        j = Job(d["id"], list(d["argv"]), list(d["depends_on"]), int(d["threads"]), list(d.get("writes", [])))
        if not j.argv or j.threads < 1:
            raise ValueError(f"{path}: line {n}: a job needs a command and >= 1 thread")
        jobs.append(j)
    ids = [j.id for j in jobs]
    if len(set(ids)) != len(ids):
        raise ValueError(f"{path}: a job id appears twice")
    for j in jobs:
        missing = [d for d in j.depends_on if d not in ids]
        if missing:
            raise ValueError(f"{path}: {j.id} depends on {missing[0]!r}, which is not in the plan")
    levels(jobs)
    return jobs


def levels(jobs: list[Job]) -> list[list[Job]]:
    """The jobs in dependency levels: level 0 waits for nothing, level k for jobs below it."""
    level: dict[str, int] = {}
    left = list(jobs)
    while left:
        ready = [j for j in left if all(d in level for d in j.depends_on)]
        if not ready:
            raise ValueError("jobs wait on each other: " + ", ".join(j.id for j in left))
        for j in ready:
            level[j.id] = 1 + max((level[d] for d in j.depends_on), default=-1)
        left = [j for j in left if j.id not in level]
    out: list[list[Job]] = [[] for _ in range(1 + max(level.values(), default=-1))]
    for j in jobs:
        out[level[j.id]].append(j)
    return out


def log_path(log_dir: str | os.PathLike, job_id: str) -> Path:
    """Where a job's output goes."""
    return Path(log_dir) / (job_id.replace("/", "_") + ".log")


def execute(job: Job, log_dir: str) -> dict:
    """Runs one job's command here with its threads; returns where and how long it ran.
    Raises :class:`JobFailed` if it exits non-zero (a retry resumes it from its files)."""
    log = log_path(log_dir, job.id)
    log.parent.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, RAYON_NUM_THREADS=str(job.threads))
    env.pop("RESDOCK_KILL_AT", None)
    t0 = time.monotonic()
    with open(log, "ab") as out:
        rc = subprocess.run(job.argv, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT, env=env).returncode
    if rc != 0:
        raise JobFailed(f"{job.id} exited {rc} on {socket.gethostname()}; log {log}; rerun: {' '.join(job.argv)}")
    return {"id": job.id, "seconds": time.monotonic() - t0, "host": socket.gethostname(), "pid": os.getpid()}


def _line(r: dict, done: int, total: int) -> None:
    print(f"sweep: [{done}/{total}] {r['id']} done in {r['seconds']:.1f} s on {r['host']}", file=sys.stderr, flush=True)


def run_ray(jobs: list[Job], log_dir: str, address: str | None = None, max_retries: int = 1) -> list[dict]:
    """Runs the plan as Ray tasks (see the module docs); returns each finished job's record in
    the order they finished. Raises :class:`JobFailed` once a job failed after its retries."""
    import ray

    if not ray.is_initialized():
        if address is not None:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(log_to_driver=False)

    task = ray.remote(_ray_task)

    refs: dict[str, "ray.ObjectRef"] = {}
    for level in levels(jobs):
        for j in level:
            refs[j.id] = task.options(
                num_cpus=j.threads,
                max_retries=max_retries,
                retry_exceptions=[JobFailed],
                runtime_env={"env_vars": {"RAYON_NUM_THREADS": str(j.threads)}},
                name=j.id,
            ).remote(j, log_dir, *[refs[d] for d in j.depends_on])
    pending = list(refs.values())
    done: list[dict] = []
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        try:
            r = ray.get(ready[0])
        except ray.exceptions.RayTaskError as e:
            cause = e.as_instanceof_cause()
            raise JobFailed(str(cause)) from None
        done.append(r)
        _line(r, len(done), len(jobs))
    return done


def _ray_task(job: Job, log_dir: str, *deps) -> dict:
    """One Ray task: the job, with the node it ran on."""
    import ray

    r = execute(job, log_dir)
    r["node"] = ray.get_runtime_context().get_node_id()
    return r


def _execute_retrying(job: Job, log_dir: str, retries: int) -> dict:
    """What one submitit task runs: the job, tried again up to ``retries`` times."""
    for attempt in range(retries + 1):
        try:
            return execute(job, log_dir)
        except JobFailed:
            if attempt == retries:
                raise
            print(f"sweep: {job.id} failed, retrying ({attempt + 1}/{retries})", file=sys.stderr, flush=True)
    raise AssertionError("not reached")


def run_slurm(
    jobs: list[Job],
    log_dir: str,
    folder: str,
    cluster: str | None = None,
    retries: int = 1,
    slurm_params: dict | None = None,
) -> list[dict]:
    """Runs the plan with submitit's ``AutoExecutor`` (see the module docs): one job array per
    dependency level, each task with the level's largest thread count as its CPUs.
    ``cluster="local"`` runs on this machine; ``slurm_params`` go to ``update_parameters``
    (e.g. ``{"slurm_partition": "cpu", "timeout_min": 120}``)."""
    import submitit

    done: list[dict] = []
    for level in levels(jobs):
        ex = submitit.AutoExecutor(folder=folder, cluster=cluster)
        ex.update_parameters(cpus_per_task=max(j.threads for j in level), **(slurm_params or {}))
        futures = ex.map_array(_execute_retrying, level, [log_dir] * len(level), [retries] * len(level))
        for f in futures:
            try:
                r = f.result()
            except Exception as e:  # submitit wraps the task's exception
                raise JobFailed(str(e)) from None
            done.append(r)
            _line(r, len(done), len(jobs))
    return done


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m resdock.sweep", description=__doc__.splitlines()[0])
    p.add_argument("plan", help="the plan (resdock plan ... > plan.jsonl)")
    p.add_argument("--backend", choices=["ray", "slurm"], required=True)
    p.add_argument("--address", help="Ray: the cluster to join (default: start a local one)")
    p.add_argument("--cluster", help="Slurm: submitit's cluster (default: detect; `local` for this machine)")
    p.add_argument("--folder", help="Slurm: submitit's folder (default: sweep-submitit/ beside the plan)")
    p.add_argument("--partition", help="Slurm: the partition (submitit's slurm_partition)")
    p.add_argument("--timeout-min", type=int, help="Slurm: each task's time limit in minutes")
    p.add_argument("--retries", type=int, default=1)
    p.add_argument("--log-dir", help="each job's log (default: sweep-logs/ beside the plan)")
    a = p.parse_args(argv)
    here = Path(a.plan).resolve().parent
    log_dir = a.log_dir or str(here / "sweep-logs")
    try:
        jobs = read_plan(a.plan)
    except (OSError, ValueError, KeyError) as e:
        print(f"sweep: bad plan {a.plan}: {e}", file=sys.stderr)
        return 2
    t0 = time.monotonic()
    try:
        if a.backend == "ray":
            done = run_ray(jobs, log_dir, address=a.address, max_retries=a.retries)
        else:
            params = {}
            if a.partition:
                params["slurm_partition"] = a.partition
            if a.timeout_min:
                params["timeout_min"] = a.timeout_min
            folder = a.folder or str(here / "sweep-submitit")
            done = run_slurm(jobs, log_dir, folder, cluster=a.cluster, retries=a.retries, slurm_params=params)
    except JobFailed as e:
        print(f"sweep: FAILED: {e}", file=sys.stderr)
        return 1
    print(f"sweep: {len(done)} jobs finished in {time.monotonic() - t0:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
