"""Transfer benchmark: the paper's Table 1 columns for PKDA and retarget-only, side by side.

    .venv/bin/python tools/bench_transfer.py manifests/tcdm40_retarget_only.yaml [--tasks a,b] [--limit N]
        [--pipelines pkda,retarget_only] [--hand allegro] [--adapt extra_env_steps=0] [--json out.json]
        [--rows rows.jsonl]

Every entry is loaded and retargeted once; each pipeline then transfers it from
the same Proposal and scene (the manifest's own ``pipeline`` is overridden), and
is judged with the paper's metrics.  Printed per entry and in total: SR Grasp,
SR Follow, Ep, Er (mean and median over the grasped entries; the paper reports
means), TSR, the product's success (SR Grasp, SR Follow and TSR: what
``keep: successes`` exports), minutes per task (transfer stage, i.e. configure +
train + rollout for PKDA) and the PPO env steps used; then how the grasped
entries lost their hold (``Verdict.drop_cause``), and the totals again over the
entries whose demonstration passes the source's quality check (the flagged ones
named).  Nothing is exported.

``--rows FILE`` appends each finished (entry, pipeline) row to FILE as one JSON
line and skips the rows already there, so a long run (the 40 TCDM tasks take
about an hour per hand here) can be stopped and resumed in parts; the totals
cover every row in the file that the current selection asks for.  ``--hand``
overrides every entry's hand (the same parameters otherwise, as Table 3);
``--adapt KEY=VALUE,...`` overrides ContactAdapt settings of every entry
(validated as the manifest's ``adapt:``), and ``--plan``, ``--sim``, ``--object``
likewise the planner, physics and object settings.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path
from typing import get_args

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault(
    "MENAGERIE_ROOT", str(Path(__file__).resolve().parents[2] / "shared" / "menagerie")
)
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
from bench_rows import read_rows  # noqa: E402
from entry_overrides import OverrideError, override_entry, parse_pairs  # noqa: E402

from pkda_datagen import pipeline  # noqa: E402
from pkda_datagen.manifest import EntrySettings, load_manifest  # noqa: E402
from pkda_datagen.metrics import summarise  # noqa: E402
from pkda_datagen.records import Verdict  # noqa: E402
from pkda_datagen.sources import demonstration_quality  # noqa: E402


def _pct(x: float) -> str:
    return "-" if not math.isfinite(x) else f"{x:5.1f}%"


def num(x: float, fmt: str) -> str:
    """``x`` formatted with ``fmt``, or "-" where it is missing or not finite."""
    return "-" if x is None or not math.isfinite(x) else format(x, fmt)


def _load_rows(path: Path) -> dict[tuple[str, str], dict]:
    """Finished rows of an earlier run, by (entry, pipeline); a half-written last line is ignored."""
    return {(row["entry"], row["pipeline"]): row for row in read_rows(path)}


def _nan(x) -> float:
    return float("nan") if x is None else float(x)


def row_verdict(row: dict) -> Verdict:
    """The Verdict fields :func:`summarise` reads, from a row (rows of older runs lack the drop fields)."""
    return Verdict(
        sr_grasp=bool(row["sr_grasp"]),
        sr_follow=bool(row["sr_follow"]),
        ep_m=_nan(row["ep_m"]),
        er_deg=_nan(row["er_deg"]),
        intentions_human=[],
        intentions_robot=[],
        dtw_distance=_nan(row["dtw"]),
        tsr_success=bool(row["tsr"]),
        fingertip_error_mm=_nan(row.get("fingertip_error_mm")),
        drop_time_s=_nan(row.get("drop_time_s")),
        drop_cause=row.get("drop_cause") or "",
        diverged=bool(row.get("diverged", False)),
    )


def hold_causes(verdicts: list[Verdict]) -> Counter:
    """How the episodes ended: ``Verdict.drop_cause`` of the grasped ("held" when kept), else
    "not grasped"."""
    return Counter((v.drop_cause or "held") if v.sr_grasp else "not grasped" for v in verdicts)


def totals_table(rows: list[dict], pipelines: list[str], title: str) -> dict:
    """Print one totals table over ``rows``; the totals per pipeline."""
    print(f"\n{title}")
    print(
        f"{'pipeline':<14} {'n':>3} {'SR Grasp':>8} {'SR Follow':>9} {'TSR':>6} {'Success':>7} "
        f"{'Ep m mean/med':>13} {'Er deg mean/med':>15} {'min/task med':>12} {'mean':>5} {'steps med':>9}"
    )
    totals = {}
    for name in pipelines:
        mine = [r for r in rows if r["pipeline"] == name]
        s = summarise([row_verdict(r) for r in mine])
        minutes = np.array([r["minutes"] for r in mine]) if mine else np.array([np.nan])
        steps = np.array([r["env_steps"] for r in mine]) if mine else np.array([0])
        totals[name] = {
            **s,
            "minutes_median": float(np.median(minutes)),
            "minutes_mean": float(np.mean(minutes)),
            "env_steps_median": float(np.median(steps)),
        }
        ep = f"{num(s['ep_m_grasped'], '.3f')}/{num(s['ep_m_grasped_median'], '.3f')}"
        er = f"{num(s['er_deg_grasped'], '.1f')}/{num(s['er_deg_grasped_median'], '.1f')}"
        print(
            f"{name:<14} {s['count']:>3} {_pct(s['sr_grasp']):>8} {_pct(s['sr_follow']):>9} {_pct(s['tsr']):>6} "
            f"{_pct(s['success']):>7} {ep:>13} {er:>15} {np.median(minutes):12.2f} {np.mean(minutes):5.2f} "
            f"{np.median(steps):9.0f}"
        )
    return totals


def _print_row(row: dict, resumed: bool = False) -> None:
    yn = lambda v: "yes" if v else "no"  # noqa: E731
    notes = ("(resumed) " if resumed else "") + "; ".join(row["reasons"])
    print(
        f"{row['entry'][:24]:<24} {row['pipeline']:<14} {yn(row['sr_grasp']):>5} {yn(row['sr_follow']):>6} "
        f"{num(row['ep_m'], '6.3f'):>6} {num(row['er_deg'], '6.1f'):>6} {yn(row['tsr']):>4} "
        f"{row['dtw']:5.2f} {row['minutes']:5.2f} {row['env_steps']:7d}  {notes[:110]}",
        flush=True,
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("manifest")
    parser.add_argument(
        "--tasks", default="", help="comma-separated entry ids to run (default: all)"
    )
    parser.add_argument("--limit", type=int, default=0, help="run only the first N entries")
    parser.add_argument("--pipelines", default="pkda,retarget_only")
    parser.add_argument("--json", default="", help="write the per-entry rows and totals here")
    parser.add_argument(
        "--rows", default="", help="JSON-lines file of finished rows: append, and skip those there"
    )
    parser.add_argument(
        "--hand", default="", help="override every entry's hand (name or hands/*.yaml path)"
    )
    parser.add_argument(
        "--adapt",
        default="",
        help="override adapt settings of every entry, e.g. extra_env_steps=0,extra_train_seconds=0",
    )
    parser.add_argument(
        "--plan", default="", help="override planner settings of every entry, e.g. blend_s=0.6"
    )
    parser.add_argument(
        "--sim", default="", help="override sim settings of every entry, e.g. noslip_iterations=10"
    )
    parser.add_argument(
        "--object", default="", help="override object settings of every entry, e.g. condim=6"
    )
    args = parser.parse_args(argv)
    try:
        overrides = {
            "adapt": parse_pairs(args.adapt, "--adapt"),
            "plan": parse_pairs(args.plan, "--plan"),
            "sim": parse_pairs(args.sim, "--sim"),
            "obj": parse_pairs(args.object, "--object"),
        }
    except OverrideError as exc:
        print(f"bench_transfer: {exc}", file=sys.stderr)
        return 2

    pipelines = [p.strip() for p in args.pipelines.split(",") if p.strip()]
    known = list(get_args(EntrySettings.model_fields["pipeline"].annotation))
    unknown = [p for p in pipelines if p not in known]
    if unknown:
        print(f"bench_transfer: unknown --pipelines {unknown}; valid: {known}", file=sys.stderr)
        return 2

    manifest = load_manifest(args.manifest)
    entries = manifest.entries
    if args.tasks:
        wanted = [t.strip() for t in args.tasks.split(",") if t.strip()]
        entries = [e for e in entries if e.id in wanted]
        missing = set(wanted) - {e.id for e in entries}
        if missing:
            print(f"bench_transfer: unknown entries {sorted(missing)}", file=sys.stderr)
            return 2
    if args.limit:
        entries = entries[: args.limit]
    done = _load_rows(Path(args.rows)) if args.rows else {}
    rows: list[dict] = []
    print(
        f"{'entry':<24} {'pipeline':<14} {'Grasp':>5} {'Follow':>6} {'Ep m':>6} {'Er deg':>6} {'TSR':>4} "
        f"{'DTW':>5} {'min':>5} {'steps':>7}  notes",
        flush=True,
    )
    for entry in entries:
        try:
            entry = override_entry(entry, hand=args.hand, **overrides)
        except OverrideError as exc:
            print(f"bench_transfer: {exc}", file=sys.stderr)
            return 2
        todo = [name for name in pipelines if (entry.id, name) not in done]
        for name in pipelines:
            if name not in todo:
                rows.append(done[(entry.id, name)])
                _print_row(rows[-1], resumed=True)
        if not todo:
            continue
        demo = pipeline.source_stage(entry)
        quality = demonstration_quality(entry.source, demo)
        proposal = pipeline.propose_stage(entry, demo)
        for name in todo:
            settings = entry.settings.model_copy(
                update={
                    "pipeline": name,
                    "export": entry.settings.export.model_copy(update={"camera": False}),
                }
            )
            run_entry = replace(entry, settings=settings)
            scene = pipeline.scene_for(run_entry, demo)
            start = time.perf_counter()
            episode, grasp = pipeline.transfer_stage_with_grasp(run_entry, demo, proposal, scene)
            minutes = (time.perf_counter() - start) / 60.0
            verdict = pipeline.judge_stage(run_entry, demo, episode)
            steps = grasp.env_steps if grasp is not None else 0
            row = {
                "entry": entry.id,
                "pipeline": name,
                "sr_grasp": verdict.sr_grasp,
                "sr_follow": verdict.sr_follow,
                "ep_m": verdict.ep_m,
                "er_deg": verdict.er_deg,
                "tsr": verdict.tsr_success,
                "dtw": verdict.dtw_distance,
                "minutes": minutes,
                "env_steps": steps,
                "pregrasp_step": None if grasp is None else grasp.pregrasp_step,
                "reached_target": None if grasp is None else grasp.reached_target,
                "stopped_by": None if grasp is None else grasp.stopped_by,
                "rotation_offset": None if grasp is None else grasp.rotation_offset,
                "fingertip_error_mm": verdict.fingertip_error_mm,
                "hand": settings.hand,
                "object_mass_kg": float(scene.model.body_subtreemass[scene.object_body]),
                "drop_time_s": verdict.drop_time_s,
                "drop_cause": verdict.drop_cause,
                "diverged": verdict.diverged,
                "success": verdict.success,
                "demo_ok": None if quality is None else bool(quality.ok),
                "demo_quality": "" if quality is None else quality.line(),
                "reasons": verdict.failure_reasons,
            }
            rows.append(row)
            if args.rows:
                with open(args.rows, "a") as f:
                    f.write(json.dumps(row, default=float) + "\n")
            _print_row(row)
    totals = totals_table(
        rows,
        pipelines,
        "All entries (Ep, Er over the grasped entries; minutes: the transfer stage per task)",
    )
    for name in pipelines:
        mine = [r for r in rows if r["pipeline"] == name]
        verdicts = [row_verdict(r) for r in mine]
        exported = sum(v.success and not v.diverged for v in verdicts)
        loose = sum(v.grasped_tsr and not v.diverged for v in verdicts)
        stops = Counter(r["stopped_by"] for r in mine if r.get("stopped_by"))
        line = (
            f"{name}: exported under keep: successes {exported}/{len(mine)} "
            f"(keep: grasped_tsr would export {loose})"
        )
        if stops:
            line += "; training ended by " + ", ".join(
                f"{why} {n}" for why, n in stops.most_common()
            )
        print(line)
        causes = hold_causes(verdicts)
        print(
            f"{name}: hold after the grasp: "
            + ", ".join(f"{c} {n}" for c, n in causes.most_common())
        )
    flagged = sorted({r["entry"] for r in rows if r.get("demo_ok") is False})
    unknown = sorted({r["entry"] for r in rows if r.get("demo_ok") is None})
    if flagged or unknown:
        print(
            f"\ndemonstration quality check flags {len(flagged)}: {', '.join(flagged) or '-'}"
            + (
                f"; not checked (older rows or no check for the source): {len(unknown)}"
                if unknown
                else ""
            )
        )
        passing = [r for r in rows if r.get("demo_ok") is True]
        totals_ok = totals_table(
            passing, pipelines, "Entries whose demonstration passes the quality check"
        )
        totals = {"all": totals, "quality_ok": totals_ok, "flagged": flagged}
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {"manifest": str(manifest.path), "rows": rows, "totals": totals},
                indent=2,
                default=float,
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
