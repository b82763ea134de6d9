#!/usr/bin/env python3
"""Where the TCP goes during the pick: a reduction of a `trainer eval --log-steps`
CSV and its eval.json (same evaluation) to JSON on stdout, per policy and by how
the pick ended (`missed` — the fingers closed beside the brick — or `held`):

- per step, the median position of the brick on the feeder in the tool frame
  (`pick_across_mm` across the fingers, `pick_along_mm` along them,
  `pick_height_mm` below the TCP) over the rollouts still picking;
- at the closing (the last pick row plus its move), the median and the median
  absolute offset across and along, and the median height;
- the closing's across offset split into its variance between tasks (walls)
  and within them.

Standard library only. Usage: descent.py STEPS.csv EVAL.json > summary.json
"""

from __future__ import annotations

import csv
import json
import statistics
import sys

AXES = ("across", "along", "height")
MOVES = {"across": "move_across_mm", "along": "move_along_mm", "height": "move_down_mm"}


def r1(x: float) -> float:
    return round(x, 1) + 0.0  # never -0.0


def endings(path: str) -> dict[tuple[str, int], str]:
    with open(path) as f:
        report = json.load(f)
    return {
        (p["name"], r["episode_index"]): r["settings"][0]["ending"]
        for p in report["policies"]
        for t in p["tasks"]
        for r in t["rollouts"]
    }


def picks(path: str) -> tuple[dict[tuple[str, int], list[dict[str, str]]], set[tuple[str, int]]]:
    """Each rollout's rows while its gripper is open, in step order, and the
    rollouts whose gripper closed on the brick (a later row sees it closed)."""
    out: dict[tuple[str, int], list[dict[str, str]]] = {}
    held: set[tuple[str, int]] = set()
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            key = (row["policy"], int(row["episode_index"]))
            if row["gripper_closed"] == "0":
                out.setdefault(key, []).append(row)
            else:
                held.add(key)
    for rows in out.values():
        rows.sort(key=lambda r: int(r["step"]))
    return out, held


def at(row: dict[str, str], axis: str) -> float:
    return float(row[f"pick_{axis}_mm"])


def summarise(rollouts: list[list[dict[str, str]]]) -> dict:
    steps: dict[int, list[dict[str, str]]] = {}
    for rows in rollouts:
        for row in rows:
            steps.setdefault(int(row["step"]), []).append(row)
    closing = [{a: at(rows[-1], a) - float(rows[-1][MOVES[a]]) for a in AXES} for rows in rollouts]
    by_task: dict[str, list[float]] = {}
    for rows, c in zip(rollouts, closing):
        by_task.setdefault(rows[-1]["task_index"], []).append(c["across"])
    means = [statistics.fmean(v) for v in by_task.values()]
    within = [statistics.pvariance(v) for v in by_task.values() if len(v) > 1]
    return {
        "rollouts": len(rollouts),
        "closing_step_median": statistics.median(int(rows[-1]["step"]) + 1 for rows in rollouts),
        "closing_mm": {
            "across_median": r1(statistics.median(c["across"] for c in closing)),
            "across_abs_median": r1(statistics.median(abs(c["across"]) for c in closing)),
            "along_median": r1(statistics.median(c["along"] for c in closing)),
            "along_abs_median": r1(statistics.median(abs(c["along"]) for c in closing)),
            "height_median": r1(statistics.median(c["height"] for c in closing)),
        },
        "closing_across_variance_mm2": {
            "between_tasks": r1(statistics.pvariance(means)) if len(means) > 1 else None,
            "within_tasks": r1(statistics.fmean(within)) if within else None,
            "tasks": len(by_task),
        },
        "per_step_median_mm": [
            {"step": t, "rollouts": len(rows), **{a: r1(statistics.median(at(r, a) for r in rows)) for a in AXES}}
            for t, rows in sorted(steps.items())
        ],
    }


def main() -> int:
    if len(sys.argv) != 3:
        print(__doc__, file=sys.stderr)
        return 2
    ends = endings(sys.argv[2])
    rollouts, held = picks(sys.argv[1])
    groups: dict[str, dict[str, list]] = {}
    for (policy, episode), rows in sorted(rollouts.items()):
        ending = ends.get((policy, episode))
        if ending is None:
            print(f"{sys.argv[1]}: episode {episode} of {policy} is not in {sys.argv[2]}", file=sys.stderr)
            return 1
        # A pick that closed: beside the brick (a miss) or on it (held). One that
        # never closed (not grasped, or a collision on the way down) is left out.
        if ending == "missed-grasp":
            kind = "missed"
        elif (policy, episode) in held:
            kind = "held"
        else:
            continue
        groups.setdefault(policy, {}).setdefault(kind, []).append(rows)
    out = {p: {k: summarise(v) for k, v in sorted(g.items())} for p, g in sorted(groups.items())}
    json.dump(out, sys.stdout, indent=1, sort_keys=True)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
