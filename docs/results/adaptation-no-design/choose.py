#!/usr/bin/env python3
"""The choices of adaptation-no-design, made on the validation walls only.

Usage: choose.py WORK LEARNER... -- BUDGET...   (BUDGET: STEPS:LR)

Prints two lines:
  maml LEARNER          the MAML-family learner with the best mean over seeds
                        of its adapted policy's (`maml`) strict closed-loop
                        success on the validation walls;
  bc-finetuned CHOICE   the fine-tuning budget of BC with the best mean over
                        seeds of `bc-finetuned`'s: a LEARNER (BC fine-tuned
                        with that learner's inner loop, in its evaluation) or
                        val-stepsS-lrX (bc evaluated alone with --adapt-steps
                        S --adapt-lr X).
Ties go to the first candidate in the order given. Standard library only.
"""

import json
import statistics
import sys
from pathlib import Path

SETTING = "strict"


def success(path: Path, policy: str) -> float:
    r = json.loads(path.read_text())
    p = next(p for p in r["policies"] if p["name"] == policy)
    return next(s["mean_success"] for s in p["settings"] if s["tolerance"] == SETTING)


def seeds(work: Path) -> list[Path]:
    return sorted((p for p in work.glob("seed-*") if p.is_dir()), key=lambda p: int(p.name.split("-")[1]))


def choices(work: Path, learners: list[str], budgets: list[str]) -> dict:
    dirs = seeds(work)
    mean = lambda rel, policy: statistics.fmean(success(d / rel / "eval.json", policy) for d in dirs)
    maml = {l: mean(f"{l}/val", "maml") for l in learners}
    bc = {l: mean(f"{l}/val", "bc-finetuned") for l in learners}
    for b in budgets:
        steps, lr = b.split(":")
        name = f"val-steps{steps}-lr{lr}"
        bc[name] = mean(f"bc/{name}", "bc-finetuned")
    best = lambda d: max(d, key=lambda k: (d[k], -list(d).index(k)))
    return {"maml": best(maml), "bc-finetuned": best(bc), "validation_means": {"maml": maml, "bc-finetuned": bc}}


def main() -> None:
    args = sys.argv[1:]
    if len(args) < 2 or "--" not in args:
        sys.exit(__doc__)
    cut = args.index("--")
    c = choices(Path(args[0]), args[1:cut], args[cut + 1 :])
    print(f"maml {c['maml']}")
    print(f"bc-finetuned {c['bc-finetuned']}")


if __name__ == "__main__":
    main()
