"""What more ``adapt.extra_rounds`` gives a finished run, from learners run alone on its failures.

    .venv/bin/python tools/extra_rounds_rows.py BASE.jsonl LEARNER.jsonl [LEARNER.jsonl ...]
        [--out COMBINED.jsonl] [--pipeline pkda]

``BASE`` is a ``bench_transfer.py --rows`` file. Each ``LEARNER`` file holds the rows of one more
fresh learner, run alone on the tasks still failing before it: a copy of the manifest whose
``seed`` is the one that round gets (``seed + k * restart_seed_offset``), run as
``bench_transfer.py COPY --pipelines pkda --adapt max_env_steps=E,extra_env_steps=0,extra_rounds=1
--tasks <the failures> --rows LEARNER.jsonl`` with ``E`` the manifest's ``extra_env_steps``.
Training is deterministic on one machine and a round only runs for a task with no success, so
this is what the real run with more rounds trains (checked once on the real code path,
``docs/hold.md``).

For each task of BASE with no success, the learners are taken in order, as the trainer takes its
rounds: the trainer keeps the best-ranked candidate over all its learners
(:meth:`pkda_datagen.adapt.candidate.FinalOutcome.rank`: success, then SR Grasp and TSR, SR Grasp,
TSR, SR Follow), so a learner's row replaces the task's row where it ranks higher, and the task
stops at its first success or where its training ended on the wall-clock safety net (the trainer
grants no further round then). Every learner that ran adds its env steps and minutes; a solo run's
minutes also hold its own judging of the final episode, so the combined minutes are an upper
bound. Success, SR Grasp, TSR and SR Follow counts are exact; where a learner's row ties the
task's row on those flags the earlier row is kept, and the real run may keep the other candidate,
so Ep, Er and the drop cause (dropped or slipped) of such a task may differ. Prints the tasks that
changed and ``bench_transfer.py``'s totals for BASE and the combination; ``--out`` writes the
combined rows. Nothing is run.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from bench_rows import read_rows
from bench_transfer import hold_causes, num, row_verdict, totals_table

from pkda_datagen.adapt.candidate import FinalOutcome
from pkda_datagen.adapt.train import EXTRA_ROUND_AFTER, StopReason

_ANOTHER_ROUND = {reason.value for reason in EXTRA_ROUND_AFTER}  # as the rows spell them


def _rank(row: dict) -> tuple:
    return FinalOutcome(
        sr_grasp=bool(row["sr_grasp"]), tsr=bool(row["tsr"]), sr_follow=bool(row["sr_follow"])
    ).rank()


def combine(
    base: list[dict], learners: list[list[dict]], pipeline: str = "pkda"
) -> tuple[list[dict], list[str], list[str]]:
    """BASE's rows with the further learners' rows taken in as the trainer would; what changed; and
    the learner rows no round asked for (a task that had already succeeded, or not in BASE).

    Rows of other pipelines pass through. A failing task that a learner file lacks, or a learner
    row of another hand, is an error naming both, since that round cannot be known.
    """
    by_learner = [{r["entry"]: r for r in rows if r["pipeline"] == pipeline} for rows in learners]
    combined: list[dict] = []
    changes: list[str] = []
    used: list[set[str]] = [set() for _ in by_learner]
    for row in base:
        if row["pipeline"] != pipeline:
            combined.append(row)
            continue
        current = dict(row)
        for k, rows in enumerate(by_learner, start=1):
            stopped_by = current.get("stopped_by", StopReason.ENV_STEP_BUDGET.value)
            if current["success"] or stopped_by not in _ANOTHER_ROUND:
                break
            extra = rows.get(row["entry"])
            if extra is None:
                raise ValueError(
                    f"{row['entry']} has no success before learner file {k}, which has no row "
                    f"for it (tasks there: {', '.join(sorted(rows)) or 'none'})"
                )
            used[k - 1].add(row["entry"])
            if extra.get("hand") != row.get("hand"):
                raise ValueError(
                    f"{row['entry']}: learner file {k}'s row is for hand {extra.get('hand')!r}, "
                    f"BASE's for {row.get('hand')!r}"
                )
            steps = int(current["env_steps"]) + int(extra["env_steps"])
            minutes = float(current["minutes"]) + float(extra["minutes"])
            if _rank(extra) > _rank(current):
                changes.append(
                    f"{row['entry']}: learner file {k} "
                    + ("succeeds" if extra["success"] else "ranks higher")
                    + f" (Ep {num(extra['ep_m'], '.3f')} m, Er {num(extra['er_deg'], '.1f')} deg)"
                )
                current = dict(extra)
            current["env_steps"], current["minutes"] = steps, minutes
        combined.append(current)
    unused = [
        f"learner file {k}: {entry}"
        for k, rows in enumerate(by_learner, start=1)
        for entry in sorted(set(rows) - used[k - 1])
    ]
    return combined, changes, unused


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("base")
    parser.add_argument("learners", nargs="+", help="one rows file per further learner, in order")
    parser.add_argument("--out", default="", help="write the combined rows here (JSON lines)")
    parser.add_argument("--pipeline", default="pkda")
    args = parser.parse_args(argv)
    paths = [Path(args.base), *map(Path, args.learners)]
    for path in paths:
        if not path.exists():
            print(f"extra_rounds_rows: no such rows file: {path}", file=sys.stderr)
            return 2
    base, *learners = [read_rows(p) for p in paths]
    try:
        combined, changes, unused = combine(base, learners, args.pipeline)
    except ValueError as exc:
        print(f"extra_rounds_rows: {exc}", file=sys.stderr)
        return 2
    if unused:
        print(
            "extra_rounds_rows: rows no round asks for, left out: " + "; ".join(unused),
            file=sys.stderr,
        )
    print("\n".join(changes) if changes else "no task changed")
    for title, rows in (("BASE", base), ("with the further learners", combined)):
        mine = [r for r in rows if r["pipeline"] == args.pipeline]
        totals_table(mine, [args.pipeline], title)
        causes = hold_causes([row_verdict(r) for r in mine])
        print("hold after the grasp: " + ", ".join(f"{c} {n}" for c, n in causes.most_common()))
    if args.out:
        Path(args.out).write_text("".join(json.dumps(r) + "\n" for r in combined))
    return 0


if __name__ == "__main__":
    sys.exit(main())
