"""Variant benchmark: how many good episodes one transferred demonstration gives, and at what cost.

    .venv/bin/python tools/bench_variants.py manifests/tcdm40_pkda.yaml [--tasks a,b] [--limit N]
        [--count 100] [--hand allegro] [--variants '{object_yaw_deg: [-20, 20]}']
        [--out DIR] [--rows rows.jsonl]

For each selected entry, the source entry runs first (pkda: ContactAdapt trains; cached in the
output's work folders, so entries already run by ``pkda-datagen`` on the same output are reused).
An entry whose own episode is no success (SR Grasp, SR Follow and TSR) did not transfer and gets no
variants: the benchmark is over the entries that transfer.  Then ``--count`` variants of it are made
from its stored grasp (:mod:`pkda_datagen.variants`: the demonstration moved with the object's start
pose, the stored residual policy closed loop, never retrained) and judged by the same judge.

Printed per entry and in total:

- the generation success rate (variants that are successes / variants made);
- successful episodes per source demonstration;
- CPU seconds per variant episode (``time.process_time`` of this process over the whole variant
  run: making, simulating, policy forward passes, judging and storing the artifacts; one worker).
  Nothing is exported (no dataset, no recording), so the output's datasets are left as they are;
  writing an episode is measured by ``tools/bench_export.py``;
- the spread of the variants' start poses (object shift and yaw, hand offset), over all variants and
  over the successful ones.

The ranges are the manifest's ``variants:`` section (defaults or entry) with ``--variants``
(YAML, validated as ``variants:``) on top, and :data:`DEFAULT_RANGES` where neither sets one.
``--rows FILE`` appends one JSON line per finished entry and skips the entries already there, so a
long run can be resumed in parts.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault(
    "MENAGERIE_ROOT", str(Path(__file__).resolve().parents[2] / "shared" / "menagerie")
)
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import yaml  # noqa: E402
from bench_rows import read_rows  # noqa: E402

from pkda_datagen.manifest import Manifest, expand_variants, load_manifest  # noqa: E402
from pkda_datagen.runner import RunOptions, run_manifest  # noqa: E402
from pkda_datagen.variants.settings import VariantSettings  # noqa: E402

#: Ranges used where the manifest and --variants set none: a few centimetres and tens of degrees on
#: the table, +-20 % mass and friction, 2 cm of hand start offset, nominal gains.
DEFAULT_RANGES = {
    "object_x_m": [-0.03, 0.03],
    "object_y_m": [-0.03, 0.03],
    "object_yaw_deg": [-20.0, 20.0],
    "mass_scale": [0.8, 1.2],
    "friction_scale": [0.8, 1.2],
    "hand_offset_m": [-0.02, 0.02],
}


def _load_rows(path: Path) -> dict[str, dict]:
    """Finished rows of an earlier run, by entry (a half-written last line is ignored)."""
    return {row["entry"]: row for row in read_rows(path)}


def _spread(params: list) -> dict:
    if not params:
        return {}
    xy = np.array([p.object_shift_xy_m for p in params])
    yaw = np.array([p.object_yaw_deg for p in params])
    hand = np.linalg.norm(np.array([p.hand_offset_m for p in params]), axis=1)
    return {
        "shift_xy_std_m": [float(v) for v in xy.std(axis=0)],
        "shift_norm_max_m": float(np.linalg.norm(xy, axis=1).max()),
        "yaw_min_deg": float(yaw.min()),
        "yaw_max_deg": float(yaw.max()),
        "yaw_std_deg": float(yaw.std()),
        "hand_offset_mean_m": float(hand.mean()),
    }


def variant_settings(entry, override: dict) -> VariantSettings:
    """The entry's variants: section, DEFAULT_RANGES where it sets no range, ``override`` on top."""
    own = entry.settings.variants.model_dump()
    nominal = VariantSettings().model_dump()
    ranges = {k: v for k, v in DEFAULT_RANGES.items() if tuple(own[k]) == tuple(nominal[k])}
    return VariantSettings.model_validate({**own, **ranges, **override})


def _sub_manifest(manifest: Manifest, entries: list) -> Manifest:
    return dataclasses.replace(manifest, entries=entries, invalid=[])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("manifest")
    parser.add_argument("--tasks", default="", help="comma-separated entry ids (default: all)")
    parser.add_argument("--limit", type=int, default=None)
    parser.add_argument("--count", type=int, default=100, help="variants per entry")
    parser.add_argument("--hand", default="", help="override every entry's hand")
    parser.add_argument("--variants", default="", help="YAML mapping of variants: settings")
    parser.add_argument("--out", default="", help="output folder (default: the manifest's)")
    parser.add_argument("--rows", default="", help="JSON-lines file: append, skip those there")
    args = parser.parse_args()

    manifest = load_manifest(args.manifest, output=args.out or None)
    override = yaml.safe_load(args.variants) if args.variants else {}
    override["count"] = args.count
    parents = [e for e in manifest.entries if e.parent_id is None]
    if args.tasks:
        wanted = args.tasks.split(",")
        unknown = sorted(set(wanted) - {e.id for e in parents})
        if unknown:
            parser.error(f"--tasks names unknown entries {unknown}")
        parents = [e for e in parents if e.id in wanted]
    parents = parents[: args.limit]
    if args.hand:
        parents = [
            dataclasses.replace(e, settings=e.settings.model_copy(update={"hand": args.hand}))
            for e in parents
        ]
    done = _load_rows(Path(args.rows)) if args.rows else {}
    rows = []
    header = (
        f"{'entry':<22} {'source':>7} {'variants':>8} {'success':>8} {'rate':>6} "
        f"{'cpu s/var':>9} {'yaw deg':>13} {'shift std mm':>13} {'hand mm':>7}"
    )
    print(header)
    print("-" * len(header))
    for parent in parents:
        if parent.id in done:
            rows.append(done[parent.id])
            _print(rows[-1], resumed=True)
            continue
        settings = variant_settings(parent, override)
        export = parent.settings.export.model_copy(update={"lerobot": False, "rerun": False})
        parent = dataclasses.replace(
            parent,
            settings=parent.settings.model_copy(update={"variants": settings, "export": export}),
        )
        source_report = run_manifest(
            _sub_manifest(manifest, [parent]), RunOptions(progress=False, workers=1)
        )
        (source_row,) = source_report.rows
        row: dict = {
            "entry": parent.id,
            "hand": Path(parent.settings.hand).stem,
            "source_success": bool(source_row["success"]),
            "variants": 0,
            "successes": 0,
        }
        if source_row["success"]:
            entries = expand_variants([parent], [])
            start_wall, start_cpu = time.perf_counter(), time.process_time()
            report = run_manifest(
                _sub_manifest(manifest, entries), RunOptions(progress=False, workers=1)
            )
            cpu, wall = time.process_time() - start_cpu, time.perf_counter() - start_wall
            by_id = {r["entry"]: r for r in report.rows}
            made = [e for e in entries if e.variant is not None]
            won = [e.variant for e in made if by_id[e.id]["success"]]
            failed = [by_id[e.id]["reason"][:80] for e in made if by_id[e.id]["status"] != "ok"]
            row.update(
                variants=len(made),
                successes=len(won),
                cpu_s_per_variant=cpu / max(1, len(made)),
                wall_s_per_variant=wall / max(1, len(made)),
                failed_runs=len(failed),
                first_failure=failed[0] if failed else "",
                spread_all=_spread([e.variant for e in made]),
                spread_successes=_spread(won),
                ranges=settings.model_dump(mode="json"),
            )
        rows.append(row)
        _print(row)
        if args.rows:
            with open(args.rows, "a") as f:
                f.write(json.dumps(row) + "\n")
    _totals(rows)
    return 0


def _print(row: dict, resumed: bool = False) -> None:
    spread = row.get("spread_all") or {}
    yaw = f"{spread['yaw_min_deg']:+.0f}..{spread['yaw_max_deg']:+.0f}" if spread else "-"
    std = "/".join(f"{1000 * v:.0f}" for v in spread.get("shift_xy_std_m", [])) or "-"
    hand = f"{1000 * spread['hand_offset_mean_m']:.0f}" if spread else "-"
    n = row["variants"]
    rate = f"{100 * row['successes'] / n:5.1f}%" if n else "-"
    cpu = f"{row['cpu_s_per_variant']:.2f}" if n else "-"
    print(
        f"{row['entry']:<22} {'ok' if row['source_success'] else 'no':>7} {n:>8} "
        f"{row['successes']:>8} {rate:>6} {cpu:>9} {yaw:>13} {std:>13} {hand:>7}"
        + ("  (resumed)" if resumed else "")
    )


def _totals(rows: list[dict]) -> None:
    transferred = [r for r in rows if r["source_success"]]
    made = sum(r["variants"] for r in transferred)
    won = sum(r["successes"] for r in transferred)
    print()
    print(
        f"entries {len(rows)}, transferred {len(transferred)} "
        f"({', '.join(r['entry'] for r in transferred) or 'none'})"
    )
    if not made:
        print("no variants were made (no entry transferred)")
        return
    per_source = [r["successes"] for r in transferred]
    cpu = [r["cpu_s_per_variant"] for r in transferred]
    print(f"generation success: {won} of {made} variants = {100 * won / made:.1f} %")
    print(
        f"successful episodes per source demonstration: median {np.median(per_source):.0f}, "
        f"min {min(per_source)}, max {max(per_source)} (of {made // len(transferred)} made each)"
    )
    print(
        f"CPU seconds per variant episode: median {np.median(cpu):.2f} "
        f"(min {min(cpu):.2f}, max {max(cpu):.2f}) over {len(cpu)} entries"
    )
    spreads = [r["spread_successes"] for r in transferred if r["spread_successes"]]
    if spreads:
        yaw = (min(s["yaw_min_deg"] for s in spreads), max(s["yaw_max_deg"] for s in spreads))
        shift = max(s["shift_norm_max_m"] for s in spreads)
        print(
            f"successful variants span yaw {yaw[0]:+.1f}..{yaw[1]:+.1f} deg and object shifts up "
            f"to {1000 * shift:.0f} mm"
        )
    if any(math.isnan(r.get("cpu_s_per_variant", 0.0)) for r in transferred):
        print("note: some entries have no CPU measurement")


if __name__ == "__main__":
    sys.exit(main())
