"""Where and how a policy's failed Table 1 episodes spent their steps, from the episodes the
evaluation itself recorded (``resdock eval --policy P --record-failures`` writes
``eval/P.failures.json``). Standard library only.

    python scripts/failure_anatomy.py RUN_DIR POLICY [POLICY ...]

Per failure class it prints the median and range over the class's episodes of:
- ``standoff``: steps with the pins 15–25 mm above the bore entry (depth −25 … −15 mm), the
  band where the operator model aligns before it inserts (``[demos.human] standoff_m`` 20 mm);
- ``seated``: steps with the pins more than 55 mm into the 60 mm bores, and the first such step;
- on the seated steps: the share on which the success predicate held (ε_p, ε_q), the longest
  run of it (``hold``; K_hold steps are needed), the depth, the position error to the goal, the lateral
  offset from the bores' axis, the contact force and the commanded insertion-axis action
  (``a_z``, negative = pushing in);
- ``rim``: steps with the pins on the bores' rim (depth −1 … 1 mm with contact), and the
  lateral offset at the episode's end.
"""

from __future__ import annotations

import json
import statistics
import sys
from collections import defaultdict
from pathlib import Path

STANDOFF_MM = (-25.0, -15.0)
SEATED_MM = 55.0


def longest_run(flags: list[bool]) -> int:
    best = run = 0
    for f in flags:
        run = run + 1 if f else 0
        best = max(best, run)
    return best


def anatomy(ep: dict) -> dict[str, float | None]:
    frames = ep["frames"][1:]  # frame 0 is the reset state
    seated = [f for f in frames if f["depth_mm"] > SEATED_MM]
    standoff = [f for f in frames if STANDOFF_MM[0] <= f["depth_mm"] <= STANDOFF_MM[1]]
    rim = [f for f in frames if -1.0 <= f["depth_mm"] <= 1.0 and f["force_n"] > 0.0]
    med = lambda xs: statistics.median(xs) if xs else None  # noqa: E731
    return {
        "steps": len(frames),
        "standoff": len(standoff),
        "seated": len(seated),
        "first seated": seated[0]["step"] if seated else None,
        "predicate %": 100.0 * sum(f["predicate"] for f in seated) / len(seated) if seated else None,
        "hold": longest_run([f["predicate"] for f in frames]),
        "depth mm": med([f["depth_mm"] for f in seated]),
        "pos err mm": med([f["position_error_mm"] for f in seated]),
        "lateral mm": med([f["lateral_mm"] for f in seated]),
        "force kN": med([f["force_n"] / 1e3 for f in seated]),
        "a_z": med([f["action"][2] for f in seated]),
        "rim": len(rim),
        "end lateral mm": frames[-1]["lateral_mm"] if frames else None,
    }


def fmt(xs: list[float | None]) -> str:
    v = [x for x in xs if x is not None]
    if not v:
        return "–"
    m, lo, hi = statistics.median(v), min(v), max(v)
    if all(float(x).is_integer() for x in v):
        return f"{m:.0f} ({lo:.0f}–{hi:.0f})"
    return f"{m:.2f} ({lo:.2f}–{hi:.2f})"


def main() -> None:
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    run = Path(sys.argv[1])
    for policy in sys.argv[2:]:
        path = run / "eval" / f"{policy}.failures.json"
        if not path.exists():
            sys.exit(f"{path}: not found (run `resdock eval --policy {policy} --record-failures --run-dir {run}`)")
        data = json.loads(path.read_text())
        if data.get("format") != "resdock-gallery/1":
            sys.exit(f"{path}: format {data.get('format')!r}, expected 'resdock-gallery/1'")
        by_class: dict[str, list[dict]] = defaultdict(list)
        for ep in data["episodes"]:
            by_class[ep["failure"] or "failed"].append(anatomy(ep))
        keys = list(anatomy(data["episodes"][0]).keys()) if data["episodes"] else []
        print(f"\n## {policy}: {len(data['episodes'])} failed episodes ({path})\n")
        if not keys:
            continue
        print("| class | n | " + " | ".join(keys) + " |")
        print("|---|---:|" + "---|" * len(keys))
        for cls, rows in sorted(by_class.items(), key=lambda kv: -len(kv[1])):
            print(f"| {cls} | {len(rows)} | " + " | ".join(fmt([r[k] for r in rows]) for k in keys) + " |")


if __name__ == "__main__":
    main()
