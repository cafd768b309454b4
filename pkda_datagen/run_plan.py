"""What a run does with each entry: its stage keys, which stages are cached, and the action
(``cached``, ``cached-failure``, ``run`` or ``skip``); the stored outcome and bytes a cached
entry brings back.  :mod:`pkda_datagen.runner` plans every entry before it runs any."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from pkda_datagen import artifacts as art
from pkda_datagen.errors import ManifestError
from pkda_datagen.manifest import Entry, Manifest
from pkda_datagen.stage_keys import stage_keys
from pkda_datagen.worker import EntryOutcome


# --- planning --------------------------------------------------------------------------------------
@dataclass
class EntryPlan:
    entry: Entry
    keys: dict[str, str]
    cached_stages: list[str]
    action: str  # "cached" | "cached-failure" | "run" | "skip" (not selected this run)


def _failed_in_export(row: dict) -> bool:
    """A stored row whose pipeline finished but whose export failed: the machine's fault, exported again."""
    return row.get("status") == "failed" and row.get("stage") == "export"


def plan_entry(entry: Entry, out: Path, retry_failed: bool) -> EntryPlan:
    store = art.EntryStore(out, entry.id)
    keys = stage_keys(entry)
    cached = []
    for stage in art.PIPELINE_STAGES:
        if not store.has(stage, keys[stage]):
            break
        cached.append(stage)
    status = store.status() or {}
    row = status.get("row", {})
    same_keys = status.get("keys") == keys
    export_failed = _failed_in_export(row)
    if (
        len(cached) == len(art.PIPELINE_STAGES)
        and same_keys
        and (row.get("status") == "ok" or export_failed)
    ):
        return EntryPlan(entry, keys, cached, "cached")
    if same_keys and row.get("status") == "failed" and not retry_failed:
        return EntryPlan(entry, keys, cached, "cached-failure")
    return EntryPlan(entry, keys, cached, "run")


def select_entries(manifest: Manifest, only: list[str] | None, limit: int | None) -> list[Entry]:
    entries = manifest.entries
    if only:
        known = {e.id for e in entries} | {b.id for b in manifest.invalid}
        unknown = [i for i in only if i not in known]
        if unknown:
            raise ManifestError(
                f"--only names unknown entry id(s) {unknown}; ids in the manifest: "
                f"{', '.join(sorted(known))}"
            )
        wanted = set(only)
        entries = [e for e in entries if e.id in wanted or e.parent_id in wanted]
    if limit is not None:
        entries = entries[:limit]
    return entries


def cached_outcome(entry: Entry, out: Path) -> tuple[EntryOutcome, dict | None]:
    status = art.EntryStore(out, entry.id).status() or {}
    row = status.get("row", {})
    export_failed = _failed_in_export(row)  # retried: the pipeline was fine
    ok = row.get("status") == "ok" or export_failed
    outcome = EntryOutcome(
        entry_id=entry.id,
        status="ok" if export_failed else row.get("status", "failed"),
        stage="" if export_failed else row.get("stage", ""),
        reason="" if ok else row.get("reason", ""),
        seconds={
            k[2:]: v
            for k, v in row.items()
            if k.startswith("s_") and v is not None and k != "s_export"
        },
        retarget_tip_error_mm=row.get("retarget_tip_mm") or float("nan"),
        demo_ok=row.get("demo_ok"),
        demo_quality=row.get("demo_quality", ""),
        source_kind=row.get("source", ""),
    )
    verdict = status.get("verdict")
    return outcome, verdict


def cached_bytes(out: Path, plan: EntryPlan) -> dict[str, bytes]:
    """The bytes of the plan's cached stages, up to the first that no longer matches its digest."""
    store = art.EntryStore(out, plan.entry.id)
    cached: dict[str, bytes] = {}
    for stage in plan.cached_stages:
        try:
            cached[stage] = store.read(stage)
        except (art.ArtifactCorrupt, OSError) as exc:
            store.append_log(f"{exc}; recomputing from the {stage} stage on")
            break
    return cached
