"""Fuzz the readers with many more cases than the test suite does, and print what came out.

Each target (``tests/fuzz/targets.py``, ``tests/fuzz/tree_targets.py``) feeds broken
inputs to one reader: the manifest loader, the Demonstration ``.npz`` reader
(``source: {kind: demo}``), the hand YAML loader, and the ``grab``, ``dexycb``,
``taco``, ``hold``, ``video`` and ``grab-myodm`` sources on their real-layout
fixtures with files cut, corrupted, removed or with one member broken
(``tests/fuzz/mutate.py``).  The property is the same as in ``tests/test_fuzz.py``: a
valid record, or one of the project's own errors naming the entry or file.

    .venv/bin/python tools/fuzz.py                          # 2000 cases per target, random seed
    .venv/bin/python tools/fuzz.py --examples 500 --seed 1 --targets manifest,demo-npz

Prints, per target, the cases tried, how many were accepted and how many were
rejected with a project error, and the first failure (shrunk by hypothesis) with
its traceback.  The exit code is 1 when any target failed.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import traceback
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault(
    "MENAGERIE_ROOT", str(Path(__file__).resolve().parents[2] / "shared" / "menagerie")
)

from hypothesis import HealthCheck, given, seed, settings  # noqa: E402

from tests.fuzz.targets import TARGETS  # noqa: E402


def fuzz(name: str, examples: int, rng_seed: int) -> tuple[Counter, str]:
    strategy, check = TARGETS[name]
    outcomes: Counter = Counter()

    @seed(rng_seed)
    @settings(
        max_examples=examples, deadline=None, database=None, suppress_health_check=list(HealthCheck)
    )
    @given(strategy)
    def run(value):
        outcomes[check(value)] += 1

    try:
        run()
    except Exception:  # the falsifying example, already shrunk and printed by hypothesis
        return outcomes, traceback.format_exc()
    return outcomes, ""


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--examples", type=int, default=2000, help="cases per target")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: from the clock)")
    p.add_argument(
        "--targets",
        default=",".join(sorted(TARGETS)),
        help=f"comma-separated, of {sorted(TARGETS)}",
    )
    args = p.parse_args()
    rng_seed = args.seed if args.seed is not None else int(time.time())
    names = [n for n in args.targets.split(",") if n]
    unknown = [n for n in names if n not in TARGETS]
    if unknown:
        p.error(f"unknown target(s) {unknown}; valid: {sorted(TARGETS)}")
    print(f"seed {rng_seed}, {args.examples} cases per target")
    print(f"{'target':<12} {'tried':>7} {'accepted':>9} {'rejected':>9} {'seconds':>8}  result")
    failed = False
    for name in names:
        start = time.perf_counter()
        outcomes, failure = fuzz(name, args.examples, rng_seed)
        tried = sum(outcomes.values()) + (1 if failure else 0)
        accepted = outcomes["ok"] + outcomes["invalid entries"]
        print(
            f"{name:<12} {tried:>7} {accepted:>9} {outcomes['error']:>9} {time.perf_counter() - start:>8.1f}  "
            + ("FAILED" if failure else "ok")
        )
        if failure:
            failed = True
            print(failure)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
