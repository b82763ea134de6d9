#!/usr/bin/env python3
"""Reduce the adaptation-no-design evaluations to one JSON table (stdout).

For each learner (maml, maml-lr0.1, anil-lr0.1, bt-lr0.1) and evaluation
(val, test: closed loop per brick; test-wall: whole walls, the chosen learner
and the learner whose inner loop is BC's chosen budget only), per seed, at the
strict setting: each policy's success (closed loop: mean over tasks of the
fraction of rollouts placed; walls: the policy's bricks placed and the walls
completed) and the median over rollouts of its closest approach to the target
(mm) and the paired differences maml − each other policy with their 95 %
bootstrap intervals over tasks, as eval.json gives them; then over seeds (each
seed its own dataset and training seed) the mean and a Student's t interval,
mean ± t(0.975, n−1)·s/√n. The choice rule is fixed before reading any test
result (choose.py): the learner, and BC's fine-tuning budget, with the best
mean validation success over seeds. Also the contextual baseline, BC at the
chosen budget, and the chosen learner minus each baseline per seed and over
seeds (a paired difference of the seeds' means), and the inner loop's effect
per test task (BC loss on its rollout trials before and after adaptation).

Usage: summary.py WORK  (standard library only)
"""

import json
import math
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import choose  # noqa: E402  (this experiment's choice rule)

LEARNERS = ["maml", "maml-lr0.1", "anil-lr0.1", "bt-lr0.1"]
BUDGETS = ["5:0.01", "20:0.01", "5:0.1"]
SPLITS = ["val", "test", "test-wall"]
SETTING = "strict"
# t(0.975, n - 1) for n = 2 ... 6 seeds.
T975 = {2: 12.706, 3: 4.303, 4: 3.182, 5: 2.776, 6: 2.571}


def over_seeds(values):
    n = len(values)
    mean = statistics.fmean(values)
    if n < 2:
        return {"mean": mean, "per_seed": values}
    half = T975[n] * statistics.stdev(values) / math.sqrt(n)
    return {"mean": mean, "per_seed": values, "interval_95": [mean - half, mean + half]}


def one(path: Path) -> dict:
    r = json.loads(path.read_text())
    out = {"policies": {}, "paired": {}}
    for p in r["policies"]:
        s = next(s for s in p["settings"] if s["tolerance"] == SETTING)
        row = {"success": s["mean_success"]}
        # How near the brick came to its target (mm, median over rollouts):
        # a measure that still moves when nothing is placed.
        near = (p.get("closest_approach") or {}).get("position_mm") or {}
        if near.get("median") is not None:
            row["closest_median_mm"] = near["median"]
        if p.get("wall"):
            w = next(w for w in p["wall"]["settings"] if w["tolerance"] == SETTING)
            row["policy_bricks"] = w["policy_bricks_placed"] / w["policy_bricks"]
            row["walls_completed"] = w["walls_completed"] / w["walls"]
        out["policies"][p["name"]] = row
    for d in r["paired"]:
        if d["tolerance"] == SETTING:
            i = d.get("interval_95")
            out["paired"][d["versus"]] = {
                "difference": d["mean_difference"],
                "interval_95": [i["low"], i["high"]] if i else None,
            }
    return out


def main() -> None:
    work = Path(sys.argv[1])
    seeds = sorted(int(p.name.split("-")[1]) for p in work.glob("seed-*") if p.is_dir())
    table = {"setting": SETTING, "seeds": seeds, "learners": {}}
    for learner in LEARNERS:
        table["learners"][learner] = {}
        for split in SPLITS:
            if not (work / f"seed-{seeds[0]}" / learner / split / "eval.json").is_file():
                continue  # walls: built by the chosen learners only
            runs = [one(work / f"seed-{s}" / learner / split / "eval.json") for s in seeds]
            policies = {}
            for name in runs[0]["policies"]:
                metrics = runs[0]["policies"][name].keys()
                policies[name] = {m: over_seeds([r["policies"][name][m] for r in runs]) for m in metrics}
            paired = {
                v: {
                    "over_seeds": over_seeds([r["paired"][v]["difference"] for r in runs]),
                    "per_seed_interval_95": [r["paired"][v]["interval_95"] for r in runs],
                }
                for v in runs[0]["paired"]
            }
            table["learners"][learner][split] = {"policies": policies, "paired_maml_minus": paired}
    chosen = choose.choices(work, LEARNERS, BUDGETS)
    table["chosen_on_validation"] = chosen
    # The contextual baseline, evaluated alone on the same tasks, shots and rollouts.
    table["contextual"] = {}
    for split in SPLITS:
        runs = [one(work / f"seed-{s}" / "contextual" / split / "eval.json") for s in seeds]
        metrics = runs[0]["policies"]["contextual"].keys()
        table["contextual"][split] = {m: over_seeds([r["policies"]["contextual"][m] for r in runs]) for m in metrics}
    # BC at the fine-tuning budget chosen on validation, on the test walls.
    budget = chosen["bc-finetuned"]
    tuned = {}
    for split in ["test", "test-wall"]:
        if budget.startswith("val-"):
            rel = f"bc/{split}-{budget[len('val-'):]}"
        else:
            rel = f"{budget}/{split}"
        runs = [one(work / f"seed-{s}" / rel / "eval.json") for s in seeds]
        metrics = runs[0]["policies"]["bc-finetuned"].keys()
        tuned[split] = {m: over_seeds([r["policies"]["bc-finetuned"][m] for r in runs]) for m in metrics}
    table["bc_finetuned_tuned_budget"] = {"budget": budget, **tuned}
    # The chosen learner's adapted policy minus the baselines, per seed, then over seeds.
    best = chosen["maml"]
    versus = {}
    for split in ["test", "test-wall"]:
        mine = table["learners"][best][split]["policies"]["maml"]["success"]["per_seed"]
        others = {
            "meta-init": table["learners"][best][split]["policies"]["meta-init"]["success"]["per_seed"],
            "bc-finetuned (tuned budget)": tuned[split]["success"]["per_seed"],
            "multitask-bc": table["learners"][best][split]["policies"]["multitask-bc"]["success"]["per_seed"],
            "contextual": table["contextual"][split]["success"]["per_seed"],
        }
        versus[split] = {k: over_seeds([a - b for a, b in zip(mine, v)]) for k, v in others.items()}
    table["chosen_minus_baselines"] = {"learner": best, **versus}
    # The inner loop's effect per test task (open loop, --adaptation-loss):
    # the BC loss on the rollout trials' recorded frames before and after.
    effect = {}
    for learner in LEARNERS:
        effect[learner] = {}
        for s in seeds:
            r = json.loads((work / f"seed-{s}" / learner / "test-loss" / "eval.json").read_text())
            for p in r["policies"]:
                losses = [t["adaptation_loss"] for t in p["tasks"] if t.get("adaptation_loss")]
                if losses:
                    e = effect[learner].setdefault(p["name"], {"before": [], "after": [], "tasks": 0, "lower_after": 0})
                    e["before"].append(statistics.fmean(l["before"] for l in losses))
                    e["after"].append(statistics.fmean(l["after"] for l in losses))
                    e["tasks"] += len(losses)
                    e["lower_after"] += sum(l["after"] < l["before"] for l in losses)
        for e in effect[learner].values():
            e["before"], e["after"] = over_seeds(e["before"]), over_seeds(e["after"])
    table["inner_loop_effect_per_test_task"] = effect
    json.dump(table, sys.stdout, indent=1, sort_keys=True)
    print()


if __name__ == "__main__":
    main()
