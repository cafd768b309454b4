"""Load every grab-myodm task and print its hand-object quality line.

Example::

    .venv/bin/python tools/grab_quality.py            # all 95 tasks
    .venv/bin/python tools/grab_quality.py mug_drink3 hammer_use1

Prints one line per task (``ok``/``BAD``, moving frames, the fraction of moving
frames with thumb + one finger and with >= 3 tips within 2 cm of the surface,
median signed tip-to-surface distance per finger in cm) and the load/quality
time, then a summary. Exits 1 if any task fails to load; flagged-bad tasks are
reported but do not change the exit status.
"""

from __future__ import annotations

import argparse
import sys
import time

from pkda_datagen.errors import PkdaError
from pkda_datagen.sources import grab_myodm


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("tasks", nargs="*", help="task names (default: all available)")
    args = parser.parse_args(argv)

    t0 = time.perf_counter()
    grab_myodm.hand_kinematics()
    print(f"MyoHand model compiled in {time.perf_counter() - t0:.2f} s")
    tasks = args.tasks or grab_myodm.available_tasks()
    failed: list[str] = []
    bad: list[str] = []
    load_s = 0.0
    for task in tasks:
        t1 = time.perf_counter()
        try:
            demo = grab_myodm.load(
                grab_myodm.GrabMyoDMInput(kind="grab-myodm", task=task), entry_id=task
            )
        except PkdaError as exc:
            failed.append(task)
            print(f"{task:<26} LOAD FAILED: {exc}", file=sys.stderr)
            continue
        t2 = time.perf_counter()
        q = grab_myodm.quality(demo)
        t3 = time.perf_counter()
        load_s += t2 - t1
        if not q.ok:
            bad.append(task)
        print(f"{q.line()} | load {1000 * (t2 - t1):5.0f} ms quality {1000 * (t3 - t2):4.0f} ms")
    n_ok = len(tasks) - len(failed)
    print(
        f"{n_ok}/{len(tasks)} loaded in {time.perf_counter() - t0:.1f} s "
        f"(mean load {1000 * load_s / max(n_ok, 1):.0f} ms); flagged bad {len(bad)}: {', '.join(bad) or '-'}"
    )
    if failed:
        print(f"failed to load: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
