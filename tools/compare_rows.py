"""Compare two ``bench_transfer.py --rows`` files task by task: a lever against its baseline.

    .venv/bin/python tools/compare_rows.py BASE.jsonl NEW.jsonl [--pipeline pkda]

A lever's totals can hide what it did: one gained and one lost success read as no change, and a
higher mean Er can mean that harder tasks are now grasped or that the same tasks are held worse.
This prints, for the tasks in both files:

- each task whose success (SR Grasp, SR Follow and TSR) differs, with both verdicts;
- the success count and SR Grasp / SR Follow / TSR counts of each file;
- mean and median Er and Ep over the tasks that succeed in **both** (the like-for-like columns),
  and the median PPO env steps of each.

Both files should come from the same machine (``README.md``, "Results are reproducible on one
machine").  Nothing is run.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from dataclasses import dataclass
from pathlib import Path

from bench_rows import read_rows


@dataclass(frozen=True)
class Comparison:
    """What :func:`compare` found over the tasks both files hold."""

    tasks: list[str]
    gained: list[str]  # succeed in the new file only
    lost: list[str]  # succeed in the base file only
    both: list[str]  # succeed in both
    base_counts: dict[str, int]
    new_counts: dict[str, int]


_COUNTED = ("success", "sr_grasp", "sr_follow", "tsr")


def pipeline_rows(path: Path, pipeline: str) -> dict[str, dict]:
    """The rows of ``pipeline`` in a ``--rows`` file, by entry (a half-written last line skipped)."""
    if not path.is_file():
        raise OSError(f"{path}: no such rows file")
    rows: dict[str, dict] = {}
    for n, row in enumerate(read_rows(path), start=1):
        if not isinstance(row, dict) or "entry" not in row or "pipeline" not in row:
            raise ValueError(f"{path}:{n}: not a bench_transfer.py row (no 'entry' / 'pipeline')")
        if row["pipeline"] == pipeline:
            rows[row["entry"]] = row
    return rows


def compare(base: dict[str, dict], new: dict[str, dict]) -> Comparison:
    """Which of the tasks in both ``base`` and ``new`` gained, lost or kept their success."""
    tasks = [t for t in base if t in new]
    gained = [t for t in tasks if new[t]["success"] and not base[t]["success"]]
    lost = [t for t in tasks if base[t]["success"] and not new[t]["success"]]
    both = [t for t in tasks if base[t]["success"] and new[t]["success"]]

    def counts(rows: dict[str, dict]) -> dict[str, int]:
        return {k: sum(bool(rows[t][k]) for t in tasks) for k in _COUNTED}

    return Comparison(tasks, gained, lost, both, counts(base), counts(new))


def _mean_median(values: list[float]) -> str:
    if not values:
        return "-"
    return f"{statistics.mean(values):.3g} / {statistics.median(values):.3g}"


def _verdict(row: dict) -> str:
    flags = "".join(
        ch if row[k] else "-" for ch, k in (("G", "sr_grasp"), ("F", "sr_follow"), ("T", "tsr"))
    )
    return f"{flags} Er {row['er_deg']:.1f} deg, {row['env_steps']:,} steps"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("base", type=Path)
    parser.add_argument("new", type=Path)
    parser.add_argument("--pipeline", default="pkda")
    args = parser.parse_args(argv)
    try:
        base = pipeline_rows(args.base, args.pipeline)
        new = pipeline_rows(args.new, args.pipeline)
    except (OSError, ValueError) as err:
        print(f"compare_rows: {err}", file=sys.stderr)
        return 2
    c = compare(base, new)
    if not c.tasks:
        print(f"compare_rows: no {args.pipeline!r} task is in both files", file=sys.stderr)
        return 2
    print(f"{len(c.tasks)} tasks in both files ({args.pipeline})")
    for title, names in (("gained", c.gained), ("lost", c.lost)):
        for t in names:
            print(f"  {title:6s} {t:24s} base {_verdict(base[t]):36s} new {_verdict(new[t])}")
    print(f"{'':22s}{'base':>8s}{'new':>8s}")
    for k in _COUNTED:
        print(f"{k:22s}{c.base_counts[k]:8d}{c.new_counts[k]:8d}")
    print(f"over the {len(c.both)} tasks that succeed in both (mean / median):")
    for key, label in (("er_deg", "Er deg"), ("ep_m", "Ep m")):
        b = [float(base[t][key]) for t in c.both]
        n = [float(new[t][key]) for t in c.both]
        print(f"  {label:8s} base {_mean_median(b):18s} new {_mean_median(n)}")
    steps_b = statistics.median(int(base[t]["env_steps"]) for t in c.tasks)
    steps_n = statistics.median(int(new[t]["env_steps"]) for t in c.tasks)
    print(f"PPO env steps, median over all {len(c.tasks)}: base {steps_b:,.0f}, new {steps_n:,.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
