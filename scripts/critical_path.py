"""The wall time of a `resdock` plan on N nodes, on paper: each job's measured duration (from
the `timings.csv` of run directories that ran it), the plan's dependencies, and a greedy list
schedule (longest remaining path first) on N nodes of C cores, a job taking `threads` cores.

    python scripts/critical_path.py PLAN.jsonl --timings REGIME=path/to/timings.csv ... \
        [--cores 8] [--nodes 1,2,4,8,16]

A job whose duration no timings file gives is an error (the plan and the files must match).
Pure standard library.
"""

from __future__ import annotations

import argparse
import csv
import heapq
import json
import re
import sys


def stage_of(job: str) -> str:
    """The `timings.csv` stage name of a job id (without its directory prefix)."""
    m = re.fullmatch(r"ppo/(resi|c-resi|scratch)/(\d+)", job)
    if m:
        name = {"resi": "train-residual", "c-resi": "train-chunk", "scratch": "train-scratch"}[m[1]]
        return name if m[2] == "0" else f"{name}#{m[2]}"
    m = re.fullmatch(r"eval/([a-z0-9-]+)(?:@(\d+))?", job)
    if m:
        return f"eval-{m[1]}" + (f"#{m[2]}" if m[2] else "")
    return job


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("plan")
    p.add_argument("--timings", action="append", default=[], help="DIR=timings.csv (DIR: the job ids' prefix)")
    p.add_argument("--cores", type=int, default=8)
    p.add_argument("--nodes", default="1,2,4,8,16")
    p.add_argument("--tables-s", type=float, default=5.0, help="the final tables job's seconds")
    a = p.parse_args()
    seconds: dict[tuple[str, str], float] = {}
    for t in a.timings:
        d, path = t.split("=", 1)
        with open(path) as f:
            for row in csv.DictReader(f):
                seconds[(d, row["stage"])] = float(row["seconds"])
    jobs = [json.loads(l) for l in open(a.plan) if l.strip()]
    dur, deps, threads = {}, {}, {}
    for j in jobs:
        if j["id"] == "tables":
            dur[j["id"]] = a.tables_s
        else:
            d, rest = j["id"].split("/", 1)
            key = (d, stage_of(rest))
            if key not in seconds:
                sys.exit(f"no duration for {j['id']} (stage {key[1]} of {d})")
            dur[j["id"]] = seconds[key]
        deps[j["id"]] = j["depends_on"]
        threads[j["id"]] = j["threads"]
    # Longest path from each job to the end (its own duration included).
    children: dict[str, list[str]] = {k: [] for k in dur}
    for k, ds in deps.items():
        for d in ds:
            children[d].append(k)
    tail: dict[str, float] = {}

    def longest(k: str) -> float:
        if k not in tail:
            tail[k] = dur[k] + max((longest(c) for c in children[k]), default=0.0)
        return tail[k]

    critical = max(longest(k) for k in dur)
    total = sum(dur[k] * threads[k] for k in dur)
    print(f"{len(jobs)} jobs, {total / 3600:.1f} core-hours as measured; critical path {critical / 3600:.2f} h")
    print(f"| nodes of {a.cores} cores | wall (h) |")
    print("| ---: | ---: |")
    for n in [int(x) for x in a.nodes.split(",")]:
        free = [a.cores] * n
        done_at: dict[str, float] = {}
        running: list[tuple[float, str, int]] = []
        t = 0.0
        left = set(dur)
        while left or running:
            ready = sorted((k for k in left if all(d in done_at for d in deps[k])), key=lambda k: -tail[k])
            for k in ready:
                node = next((i for i, c in enumerate(free) if c >= threads[k]), None)
                if node is None:
                    continue
                free[node] -= threads[k]
                heapq.heappush(running, (t + dur[k], k, node))
                left.discard(k)
            end, k, node = heapq.heappop(running)
            t = end
            done_at[k] = end
            free[node] += threads[k]
        print(f"| {n} | {t / 3600:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
