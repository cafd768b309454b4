"""The run summary: per-entry rows, totals grouped by source kind and hand, as table / JSON / CSV.

``pkda-datagen report OUT`` re-prints it from the artifacts alone
(``<out>/work/*/status.json``).
"""

from __future__ import annotations

import csv
import io
import json
import math
import statistics
from pathlib import Path
from typing import TYPE_CHECKING

from pkda_datagen import artifacts as art
from pkda_datagen.artifacts import atomic_write, to_json_bytes

if TYPE_CHECKING:
    from pkda_datagen.manifest import Entry
    from pkda_datagen.worker import EntryOutcome


#: The stages whose seconds every summary row carries (``s_<stage>``), in pipeline order.
TIMED_STAGES = ("source", "propose", "transfer", "judge", "render", "record", "export")


def make_row(
    entry: Entry,
    outcome: EntryOutcome,
    verdict: dict | None,
    exported: bool,
    export_seconds: float | None,
) -> dict:
    v = verdict or {}
    seconds = dict(outcome.seconds)
    if export_seconds is not None:
        seconds["export"] = export_seconds
    reason = outcome.reason or "; ".join(v.get("failure_reasons", []) or [])
    if outcome.demo_ok is False and "demo flagged bad" not in reason:
        flag = (
            f"demo flagged bad: {outcome.demo_reason}"
            if outcome.demo_reason
            else "demo flagged bad"
        )
        reason = "; ".join(filter(None, [reason, flag]))
    finite = [x for x in seconds.values() if isinstance(x, (int, float)) and math.isfinite(x)]
    return {
        "index": entry.index,
        "entry": entry.id,
        "variant_of": entry.parent_id or "",
        "source": outcome.source_kind,
        "hand": Path(entry.settings.hand).stem,
        "pipeline": getattr(entry.settings, "pipeline", "retarget_only"),
        "status": outcome.status,
        "stage": outcome.stage,
        "retarget_tip_mm": outcome.retarget_tip_error_mm,
        "sim_tip_mm": v.get("fingertip_error_mm"),
        "sr_grasp": v.get("sr_grasp"),
        "sr_follow": v.get("sr_follow"),
        "ep_m": v.get("ep_m"),
        "er_deg": v.get("er_deg"),
        "tsr": v.get("tsr_success"),
        "dtw": v.get("dtw_distance"),
        "success": art.verdict_from_dict(v).success if v else False,
        "exported": exported,
        "minutes": sum(finite) / 60.0 if finite else None,
        **{f"s_{k}": seconds.get(k) for k in TIMED_STAGES},
        "demo_ok": outcome.demo_ok,
        "demo_quality": outcome.demo_quality,
        "reason": reason,
    }


def invalid_row(index: int, entry_id: str, problems: list[str]) -> dict:
    return {
        "index": index,
        "entry": entry_id,
        "variant_of": "",
        "source": "",
        "hand": "",
        "pipeline": "",
        "status": "invalid",
        "stage": "manifest",
        "retarget_tip_mm": None,
        "sim_tip_mm": None,
        "sr_grasp": None,
        "sr_follow": None,
        "ep_m": None,
        "er_deg": None,
        "tsr": None,
        "dtw": None,
        "success": False,
        "exported": False,
        "minutes": None,
        **{f"s_{k}": None for k in TIMED_STAGES},
        "demo_ok": None,
        "demo_quality": "",
        "reason": " | ".join(problems),
    }


def _num(v, fmt: str) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def _yn(v) -> str:
    return "-" if v is None else ("yes" if v else "no")


def _finite(values) -> list[float]:
    """The finite numbers among ``values`` (rows hold None for what was not measured)."""
    return [v for v in values if v is not None and isinstance(v, (int, float)) and math.isfinite(v)]


def _mean(values) -> float:
    vals = _finite(values)
    return statistics.fmean(vals) if vals else float("nan")


def _median(values) -> float:
    vals = _finite(values)
    return statistics.median(vals) if vals else float("nan")


def _rate(values) -> float:
    vals = [bool(v) for v in values]
    return 100.0 * sum(vals) / len(vals) if vals else float("nan")


def entry_table(rows: list[dict]) -> str:
    head = (
        f"{'entry':<24} {'hand':<8} {'status':<7} {'tip mm':>6} {'Grasp':>5} {'Follow':>6} {'Ep m':>6} "
        f"{'Er deg':>6} {'TSR':>4} {'DTW':>5} {'OK':>3} "
        + " ".join(f"{s[:6] + ' s':>8}" for s in TIMED_STAGES)
        + "  note"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r['entry'][:24]:<24} {r['hand'][:8]:<8} {r['status'][:7]:<7} {_num(r['retarget_tip_mm'], '6.1f'):>6} "
            f"{_yn(r['sr_grasp']):>5} {_yn(r['sr_follow']):>6} {_num(r['ep_m'], '6.3f'):>6} "
            f"{_num(r['er_deg'], '6.1f'):>6} {_yn(r['tsr']):>4} {_num(r['dtw'], '5.2f'):>5} "
            f"{_yn(r['success'] if r['sr_grasp'] is not None else None):>3} "
            + " ".join(f"{_num(r.get('s_' + s), '8.1f'):>8}" for s in TIMED_STAGES)
            + f"  {r['reason'][:110]}"
        )
    return "\n".join(lines)


def group_rows(rows: list[dict]) -> list[dict]:
    """Totals per (source kind, hand): rates in percent over the entries that ran; the variant
    entries (``variant_of`` set) in a group of their own per source kind (``<kind> variants``).

    ``success`` is the product's (SR Grasp, SR Follow and TSR, the default export gate);
    ``tsr`` the paper's metric alone.  Ep and Er are given as mean and median over the
    grasped entries (SR Grasp), as the paper reports them.
    """
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        source = r.get("source", "")
        if r.get(
            "variant_of"
        ):  # variants are totalled apart from the demonstrations they come from
            source = f"{source} variants"
        groups.setdefault((source, r["hand"]), []).append(r)
    out = []
    for (source, hand), members in sorted(groups.items()):
        judged = [m for m in members if m["sr_grasp"] is not None]
        grasped = [m for m in judged if m["sr_grasp"]]
        out.append(
            {
                "source": source,
                "hand": hand,
                "entries": len(members),
                "judged": len(judged),
                "failed": sum(m["status"] != "ok" for m in members),
                "sr_grasp": _rate(m["sr_grasp"] for m in judged),
                "sr_follow": _rate(m["sr_follow"] for m in judged),
                "ep_m": _mean(m["ep_m"] for m in grasped),
                "er_deg": _mean(m["er_deg"] for m in grasped),
                "ep_m_median": _median(m["ep_m"] for m in grasped),
                "er_deg_median": _median(m["er_deg"] for m in grasped),
                "tsr": _rate(m["tsr"] for m in judged),
                "success": _rate(m["success"] for m in judged),
                "minutes_per_task": _mean(m["minutes"] for m in members),
                "exported": sum(bool(m["exported"]) for m in members),
            }
        )
    return out


def group_table(groups: list[dict]) -> str:
    """Totals per group; Ep/Er as mean / median over the grasped entries; OK% the product's success."""
    head = (
        f"{'source':<20} {'hand':<8} {'n':>5} {'failed':>6} {'Grasp%':>6} {'Follow%':>7} {'TSR%':>5} "
        f"{'OK%':>5} {'Ep m mean/med':>13} {'Er deg mean/med':>15} {'min/task':>8} {'exported':>8}"
    )
    lines = [head, "-" * len(head)]
    for g in groups:
        ep = f"{_num(g['ep_m'], '.3f')}/{_num(g.get('ep_m_median'), '.3f')}"
        er = f"{_num(g['er_deg'], '.1f')}/{_num(g.get('er_deg_median'), '.1f')}"
        lines.append(
            f"{g['source'][:20]:<20} {g['hand'][:8]:<8} {g['entries']:>5} {g['failed']:>6} "
            f"{_num(g['sr_grasp'], '6.1f'):>6} {_num(g['sr_follow'], '7.1f'):>7} {_num(g['tsr'], '5.1f'):>5} "
            f"{_num(g.get('success'), '5.1f'):>5} {ep:>13} {er:>15} {_num(g['minutes_per_task'], '8.2f'):>8} "
            f"{g['exported']:>8}"
        )
    kept = sum(g["exported"] for g in groups)
    judged = sum(g["judged"] for g in groups)
    lines.append(
        f"kept {kept} of {judged} judged episodes in the datasets "
        "(export.keep; successes = SR Grasp, SR Follow and TSR)"
    )
    return "\n".join(lines)


def write_summary(out: Path, rows: list[dict], extra: dict) -> tuple[Path, Path]:
    groups = group_rows(rows)
    payload = {
        **extra,
        "groups": groups,
        "entries": rows,
        "failed": sum(r["status"] != "ok" for r in rows),
        "count": len(rows),
    }
    json_path, csv_path = out / "summary.json", out / "summary.csv"
    atomic_write(json_path, to_json_bytes(payload))
    buf = io.StringIO()
    if rows:
        writer = csv.DictWriter(buf, fieldnames=list(rows[0].keys()))
        writer.writeheader()
        writer.writerows(rows)
    atomic_write(csv_path, buf.getvalue().encode())
    return json_path, csv_path


def rows_from_artifacts(out: Path) -> list[dict]:
    rows = []
    for status in sorted((out / "work").glob("*/status.json")):
        try:
            payload = json.loads(status.read_text())
        except json.JSONDecodeError:
            continue
        if "row" in payload:
            rows.append(payload["row"])
    rows.sort(key=lambda r: (r.get("index", 1 << 30), r["entry"]))
    return rows


def variant_table(rows: list[dict]) -> str:
    """One line per entry that has variants: how many ran, failed, are successes and were exported,
    and the median seconds per variant ("" when no row is a variant's)."""
    by_parent: dict[str, list[dict]] = {}
    for r in rows:
        if r.get("variant_of"):
            by_parent.setdefault(r["variant_of"], []).append(r)
    if not by_parent:
        return ""
    head = (
        f"{'variants of':<24} {'n':>5} {'failed':>6} {'OK':>5} {'OK%':>6} {'exported':>8} "
        f"{'s/variant':>9} {'not needed':>10}"
    )
    lines = [head, "-" * len(head)]
    for parent, every in by_parent.items():
        members = [m for m in every if m["status"] != "skipped"]  # skipped: variants.successes met
        if not members:
            continue
        ok = sum(bool(m["success"]) for m in members)
        seconds = _median(60.0 * m["minutes"] for m in members if m.get("minutes") is not None)
        lines.append(
            f"{parent[:24]:<24} {len(members):>5} {sum(m['status'] != 'ok' for m in members):>6} "
            f"{ok:>5} {_num(100.0 * ok / len(members), '6.1f'):>6} "
            f"{sum(bool(m['exported']) for m in members):>8} {_num(seconds, '9.2f'):>9} "
            f"{len(every) - len(members):>10}"
        )
    return "\n".join(lines)


def report_text(rows: list[dict]) -> str:
    """The run's report: a row per entry (a variant's row only in the summary files; the variants
    are one line per source entry), then the totals per source kind and hand."""
    parts = [entry_table([r for r in rows if not r.get("variant_of")])]
    variants = variant_table(rows)
    if variants:
        parts.append(variants)
    parts.append(group_table(group_rows(rows)))
    return "\n\n".join(parts)


def print_report(out: Path) -> int:
    rows = rows_from_artifacts(out)
    if not rows:
        print(f"pkda-datagen report: no entry results under {out / 'work'}")
        return 1
    print(report_text(rows))
    return 0
