#!/usr/bin/env python3
"""The results behind the README, rerun and compared (called by scripts/results.sh,
which builds the binaries first and passes their folder as $BIN).

  results.py run   NAME [WORK]   run docs/results/NAME/experiment.sh in WORK (default
                                 runs/results/NAME) and copy its result files into
                                 docs/results/NAME/
  results.py check NAME [WORK]   run it again in a fresh WORK and compare with the
                                 committed files; exit 1 and list every difference

An experiment is a bash file that uses $BIN/dataset-gen and $BIN/trainer and writes
under $WORK (it is run from the repository root; WORK is given to it as an
absolute path). Its result files are every eval.json, aggregate.json, aggregate.md,
metrics.csv, lineage.json (a relabelled dataset's rounds) and summary.json (an
experiment's own reduction of files too large to commit) under WORK, outside
any dataset folder (one with meta/info.json) and not a link, kept with their paths
relative to WORK; each eval.json is committed gzipped (eval.json.gz, `gzip -n -9`:
no name, no time). A check compares every committed file with
the rerun's: an eval.json by its uncompressed bytes, a metrics.csv by its parsed
rows without the wall-clock column (seconds_per_meta_step, found by its header),
anything else byte for byte; a result produced but not committed is reported
too. Exit status: 0 every result reproduced, 1 a difference, 2 a usage error,
3 the experiment failed. Training and evaluation are pure functions of
(dataset, config, seed), so a difference means the build changed a result.

Standard library only: it runs on the system's Python 3.
"""

from __future__ import annotations

import argparse
import csv
import gzip
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

RESULT_NAMES = {
    "eval.json",
    "eval.json.gz",
    "aggregate.json",
    "aggregate.md",
    "metrics.csv",
    "lineage.json",
    "summary.json",
}
WALL_CLOCK_COLUMN = "seconds_per_meta_step"
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")
# Exit statuses: 1 a result differs, 2 a usage error, 3 the experiment failed.
EXPERIMENT_FAILED = 3


def fail(message: str) -> None:
    print(f"error: {message}", file=sys.stderr)
    sys.exit(2)


def result_files(root: Path) -> list[str]:
    """The result files under `root`, relative to it, sorted bytewise (LC_ALL=C):
    regular files (not links) with a result's name, outside any dataset folder
    (one holding meta/info.json)."""
    found = []
    for folder, dirs, files in os.walk(root):
        here = Path(folder)
        dirs[:] = sorted(d for d in dirs if not (here / d / "meta" / "info.json").is_file())
        for name in files:
            path = here / name
            if name in RESULT_NAMES and path.is_file() and not path.is_symlink():
                found.append(path.relative_to(root).as_posix())
    return sorted(found, key=lambda s: s.encode())


def gzip_bytes(path: Path) -> bytes:
    """`gzip -n -9` of a file (no name, no time: the same bytes on every run)."""
    return subprocess.run(["gzip", "-n", "-9", "-c", str(path)], check=True, capture_output=True).stdout


def metrics_rows(path: Path) -> list[list[str]]:
    """A metrics.csv's rows (header first) without the wall-clock column."""
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return rows
    drop = rows[0].index(WALL_CLOCK_COLUMN) if WALL_CLOCK_COLUMN in rows[0] else None
    return [[v for i, v in enumerate(row) if i != drop] for row in rows]


def project(rows: list[list[str]], like: list[list[str]]) -> list[list[str]]:
    """`rows` with only the columns of `like`'s header, in its order: a column a
    later trainer added (e.g. val_query_loss_unadapted) is not compared with a
    result committed before it; a column missing from `rows` stays a difference."""
    if not rows or not like or not set(like[0]) <= set(rows[0]):
        return rows
    at = [rows[0].index(c) for c in like[0]]
    return [[row[i] if i < len(row) else "" for i in at] for row in rows]


def differs(committed: Path, produced: Path, name: str) -> str | None:
    """Why `produced` is not the committed result, or None when it is."""
    try:
        if name.endswith("eval.json.gz"):
            same = gzip.decompress(committed.read_bytes()) == produced.read_bytes()
        elif name.endswith("metrics.csv"):
            same = metrics_rows(committed) == project(metrics_rows(produced), metrics_rows(committed))
        else:
            same = committed.read_bytes() == produced.read_bytes()
    except (OSError, EOFError, UnicodeDecodeError, csv.Error, gzip.BadGzipFile) as e:
        return f"unreadable ({e})"
    return None if same else "differs"


def run_experiment(experiment: Path, work: Path, binaries: str) -> None:
    work.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, WORK=str(work), BIN=binaries)
    done = subprocess.run(["bash", str(experiment)], env=env)
    if done.returncode != 0:
        how = f"signal {-done.returncode}" if done.returncode < 0 else f"exit {done.returncode}"
        print(f"error: {experiment} failed ({how}); nothing compared or kept", file=sys.stderr)
        sys.exit(EXPERIMENT_FAILED)


def keep(work: Path, dest: Path) -> None:
    files = result_files(work)
    for f in files:
        target = dest / f
        target.parent.mkdir(parents=True, exist_ok=True)
        if f.endswith("eval.json"):
            target.with_name("eval.json.gz").write_bytes(gzip_bytes(work / f))
        else:
            shutil.copyfile(work / f, target)
    print(f"results of {dest.name} in {dest} ({len(files)} files)")


def check(committed: Path, work: Path) -> int:
    files = result_files(committed)
    status = 0
    for c in files:
        f = c.removesuffix(".gz")
        produced = work / f
        if not produced.is_file():
            print(f"missing: {f} (committed, not produced)")
            status = 1
        elif why := differs(committed / c, produced, c):
            print(f"{why}: {f}")
            status = 1
    kept = {c.removesuffix(".gz") for c in files}
    for f in result_files(work):
        if f not in kept:
            print(f"not committed: {f} (produced; `results.sh run` keeps it)")
            status = 1
    if status == 0:
        print(f"{committed.name}: every committed result reproduced ({len(files)} files)")
    return status


def main() -> int:
    parser = argparse.ArgumentParser(description="Rerun a README result and keep or compare its files.")
    parser.add_argument("action", choices=["run", "check"])
    parser.add_argument("name", help="a folder under docs/results (letters, digits, . _ -)")
    parser.add_argument("work", nargs="?", help="the work folder [default: runs/results/NAME]")
    args = parser.parse_args()
    # NAME is one folder of docs/results: no path, so nothing outside the repository runs.
    if not NAME.fullmatch(args.name):
        fail(f"{args.name}: not an experiment name (allowed: a folder name under docs/results, letters, digits, . _ -)")
    experiment = Path("docs/results") / args.name / "experiment.sh"
    if not experiment.is_file():
        fail(f"{experiment}: no such experiment")
    work = Path(args.work or f"runs/results/{args.name}")
    binaries = os.environ.get("BIN")
    if not binaries:
        fail("$BIN is not set: run this through scripts/results.sh, which builds the binaries")
    committed = experiment.parent
    if work.resolve().is_relative_to(Path("docs/results").resolve()):
        fail(f"{work}: inside docs/results, where the committed results are (allowed: a folder elsewhere)")
    if args.action == "check" and (work.exists() or work.is_symlink()):
        fail(f"{work} exists; remove it or pass another WORK folder for a fresh run")
    if args.action == "check" and not result_files(committed):
        fail(f"{committed}: no committed results to check (`scripts/results.sh run {args.name}` makes them)")
    work = work.absolute()
    run_experiment(experiment, work, binaries)
    if args.action == "run":
        keep(work, committed)
        return 0
    return check(committed, work)


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(130)
