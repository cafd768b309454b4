"""Runner benchmark: wall time of an 8-entry manifest with 1 and 2 workers, and the runner's
own overhead per entry (wall time not spent inside the pipeline stages or the export).
The workers render and encode each exportable episode's videos (``render``); the driver
only appends them (``export``).

Runs the retarget-only pipeline on 8 TCDM tasks (GRAB/MyoDM) in fresh output folders,
``--repeats`` times per worker count, and prints medians, measured two ways:

- in this process (``run_manifest``), after a warm-up run: the driver has every module
  imported and its caches filled, while each pool starts new worker processes;
- as a user runs it: a new ``pkda-datagen`` process per run (``python -m pkda_datagen.cli``),
  whose wall time includes its imports, 1 worker or 2.

    .venv/bin/python tools/bench_runner.py [--repeats 3] [--max-seconds 2.0]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

TASKS = (
    "mug_drink3",
    "cup_pour1",
    "duck_lift",
    "waterbottle_lift",
    "banana_pass1",
    "stapler_lift",
    "toothpaste_lift",
    "spheremedium_lift",
)


def write_manifest(folder: Path, max_seconds: float) -> Path:
    entries = "\n".join(f"  - {{id: {t}, source: {{kind: grab-myodm, task: {t}}}}}" for t in TASKS)
    path = folder / "bench.yaml"
    path.write_text(f"""output: out
defaults:
  pipeline: retarget_only
  max_seconds: {max_seconds}
  control: {{control_rate_hz: 25}}
  sim: {{image_height: 96, image_width: 128}}
  export: {{keep: all}}
entries:
{entries}
""")
    return path


def one_run(workers: int, max_seconds: float) -> tuple[float, float, int, float]:
    from pkda_datagen.manifest import load_manifest
    from pkda_datagen.runner import RunOptions, run_manifest

    with tempfile.TemporaryDirectory() as tmp:
        manifest = load_manifest(write_manifest(Path(tmp), max_seconds))
        start = time.perf_counter()
        report = run_manifest(manifest, RunOptions(workers=workers, progress=False))
        wall = time.perf_counter() - start
        stage_total = sum(v for r in report.rows for k, v in r.items() if k.startswith("s_") and v)
        export_total = sum(r["s_export"] or 0.0 for r in report.rows)
        render_total = sum(r.get("s_render") or 0.0 for r in report.rows)
        failed = len(report.failed)
    return wall, stage_total, failed, export_total, render_total


def one_cli_run(workers: int, max_seconds: float) -> float:
    """Wall time of one ``pkda-datagen bench.yaml --workers N`` in a new process."""
    with tempfile.TemporaryDirectory() as tmp:
        manifest = write_manifest(Path(tmp), max_seconds)
        command = [sys.executable, "-m", "pkda_datagen.cli", str(manifest), "--no-progress"]
        start = time.perf_counter()
        done = subprocess.run(
            [*command, "--workers", str(workers)], cwd=tmp, capture_output=True, text=True
        )
        wall = time.perf_counter() - start
        if done.returncode != 0:
            raise SystemExit(f"pkda-datagen failed (rc {done.returncode}):\n{done.stderr[-2000:]}")
    return wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--max-seconds", type=float, default=2.0, help="demonstration length per entry"
    )
    args = parser.parse_args()
    one_run(1, 0.4)  # warm caches (MyoDM data, meshes) so every measured run starts alike
    print(
        f"8 entries, retarget-only, {args.max_seconds:g} s of demonstration each, {os.cpu_count()} cores, "
        f"median of {args.repeats}"
    )
    print(
        f"{'workers':>7} {'wall s':>8} {'stages s':>9} {'render s':>9} {'export s':>9} {'overhead s/entry':>17} "
        f"{'failed':>6}"
    )
    walls = {}
    for workers in (1, 2):
        runs = [one_run(workers, args.max_seconds) for _ in range(args.repeats)]
        wall = statistics.median(r[0] for r in runs)
        stages = statistics.median(r[1] for r in runs)
        # with 1 worker the stages run back to back, so wall - stages is the runner's own time
        overhead = (
            statistics.median((r[0] - r[1]) / len(TASKS) for r in runs)
            if workers == 1
            else float("nan")
        )
        export = statistics.median(r[3] for r in runs)
        render = statistics.median(r[4] for r in runs)
        walls[workers] = wall
        print(
            f"{workers:>7} {wall:>8.1f} {stages:>9.1f} {render:>9.1f} {export:>9.1f} {overhead:>17.2f} "
            f"{max(r[2] for r in runs):>6}"
        )
    print(f"2 workers / 1 worker wall time: {walls[2] / walls[1]:.2f}")
    print(
        "stages: summed seconds inside the stages; render (workers: the cameras rendered and encoded), "
        "export (the driver, serial: appending each episode to its dataset, writing the recording "
        "a worker made)"
    )
    print(f"\nas a user runs it: a new pkda-datagen process per run, median of {args.repeats}")
    print(f"{'workers':>7} {'wall s':>8}")
    cli = {}
    for workers in (1, 2):
        cli[workers] = statistics.median(
            one_cli_run(workers, args.max_seconds) for _ in range(args.repeats)
        )
        print(f"{workers:>7} {cli[workers]:>8.1f}")
    print(f"2 workers / 1 worker wall time: {cli[2] / cli[1]:.2f}")


if __name__ == "__main__":
    main()
