"""Runs a manifest: plans, dispatches entries to an executor, writes artifacts, exports.

The artifact keys are :mod:`pkda_datagen.stage_keys`; what to do with each entry
:mod:`pkda_datagen.run_plan`; when a variant starts :mod:`pkda_datagen.variants.quota`; the rows
and the report :mod:`pkda_datagen.report`; the datasets and recordings
:mod:`pkda_datagen.export.datasets`.

Output folder::

    <out>/work/<entry-id>/{demo,proposal,episode}.npz, verdict.json   stage artifacts (keyed)
    <out>/work/<entry-id>/keys.json, status.json, log.txt             keys, last outcome, log
    <out>/datasets/<hand>_<rate>hz/                                   LeRobot v3 datasets
    <out>/rerun/<entry-id>.rrd                                        Rerun recordings
    <out>/summary.json, summary.csv                                   the summary

- **Resume**: every stage is keyed (:mod:`pkda_datagen.artifacts`); a stage whose
  key matches is not run again, so a second run of the same manifest does no
  pipeline work, and changing only export settings re-runs only the export.  A
  failure is remembered with its keys and not retried unless ``retry_failed``;
  an export failure (disk, I/O, encoder: the machine's, not the entry's) is
  retried by the next plain run.
- **Writing**: only the driver writes.  Datasets are built in
  ``<name>.partial``, episodes appended in manifest order as entries finish, and
  finalised on normal exit, Ctrl-C and exceptions, then swapped in.  A dataset
  left unfinalised by a kill is rebuilt from the episode artifacts on the next
  run, so no finished episode is lost and none is written twice.  When nothing
  changed, the existing datasets are kept as they are.
- **One writer**: a run holds ``<out>/.pkda-datagen.lock`` while it writes
  (:mod:`pkda_datagen.output_lock`); a second run on the same output stops with
  :class:`~pkda_datagen.output_lock.OutputLocked`, or waits with ``wait_for_lock``.
- **Isolation**: an entry that raises or diverges is recorded with its stage and
  reason; the others go on.
"""

from __future__ import annotations

import json
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from pkda_datagen import artifacts as art
from pkda_datagen.errors import PkdaError
from pkda_datagen.executors import PoolExecutor, Task, make_executor
from pkda_datagen.export.datasets import Exporter
from pkda_datagen.export.prefetch import import_lerobot_in_background, wait_for_import
from pkda_datagen.manifest import Entry, Manifest
from pkda_datagen.output_lock import OutputLock
from pkda_datagen.report import invalid_row, make_row, report_text, write_summary
from pkda_datagen.run_plan import (
    EntryPlan,
    cached_bytes,
    cached_outcome,
    plan_entry,
    select_entries,
)
from pkda_datagen.stage_keys import export_key
from pkda_datagen.variants.quota import SuccessQuota, parent_bytes, parent_settled, still_needed
from pkda_datagen.worker import EntryOutcome


@dataclass
class RunOptions:
    workers: int = 1
    executor: str = "local"  # local | ray
    address: str | None = None
    only: list[str] | None = None
    limit: int | None = None
    dry_run: bool = False
    retry_failed: bool = False
    progress: bool = True
    wait_for_lock: bool = False  # another run holds the output: wait for it instead of stopping


# --- the run ---------------------------------------------------------------------------------------
@dataclass
class RunReport:
    rows: list[dict]
    datasets: list[Path]
    summary_path: Path
    dry_run: bool = False
    plans: list[EntryPlan] = field(default_factory=list)
    problems: list[str] = field(
        default_factory=list
    )  # dataset-level export failures (retried next run)

    @property
    def failed(self) -> list[dict]:
        return [
            r for r in self.rows if r["status"] not in ("ok", "skipped")
        ]  # skipped: by quality.gate


def run_manifest(manifest: Manifest, options: RunOptions | None = None) -> RunReport:
    """Run the selected entries of ``manifest``; export every finished entry of it."""
    options = options or RunOptions()
    out = manifest.output
    selected = {e.id for e in select_entries(manifest, options.only, options.limit)}
    if options.dry_run:
        return dry_run(
            manifest, [e for e in manifest.entries if e.id in selected], out, options.retry_failed
        )
    with OutputLock(out, wait=options.wait_for_lock) as lock:
        if lock.took_over is not None:
            print(
                f"pkda-datagen: took over the lock of {out} left by a run that did not finish "
                f"({lock.took_over.describe()}); unfinished datasets are rebuilt from its artifacts",
                file=sys.stderr,
            )
        return _run_locked(manifest, options, out, selected)


def _run_locked(
    manifest: Manifest, options: RunOptions, out: Path, selected: set[str]
) -> RunReport:
    """:func:`run_manifest` once this process holds the output's lock."""
    plans = [plan_entry(e, out, options.retry_failed) for e in manifest.entries]
    for p in plans:
        previously_failed = (art.EntryStore(out, p.entry.id).status() or {}).get("row", {}).get(
            "status"
        ) == "failed"
        if p.action == "run" and (
            p.entry.id not in selected or (options.retry_failed and not previously_failed)
        ):
            p.action = "skip"
    exporter = Exporter(out, manifest.name)
    write_datasets = _datasets_need_writing(plans, out, exporter)
    rows: dict[str, dict] = {b.id: invalid_row(b.index, b.id, b.problems) for b in manifest.invalid}
    outcomes: dict[str, tuple[EntryOutcome, dict | None]] = {
        p.entry.id: cached_outcome(p.entry, out)
        for p in plans
        if p.action in ("cached", "cached-failure")
    }
    to_run = [p for p in plans if p.action == "run"]
    by_id = {p.entry.id: p for p in plans}
    stages: dict[str, str] = {}
    next_export = 0
    executor = make_executor(options.executor, options.workers, options.address) if to_run else None
    importing = None
    if (
        isinstance(executor, PoolExecutor)
        and write_datasets
        and any(p.entry.settings.export.lerobot for p in to_run)
    ):  # LeRobot's import runs beside the workers instead of at the first export
        importing = import_lerobot_in_background()
    bar = tqdm(
        total=len(to_run),
        desc="pkda-datagen",
        unit="entry",
        disable=not options.progress,
        dynamic_ncols=True,
        file=sys.stderr,
    )

    quota = SuccessQuota()

    def export_ready(most: int | None = None) -> bool:
        """Export, in manifest order, the entries whose predecessors are all settled, at most
        ``most`` of them (None: all); True when another is ready after these."""
        nonlocal next_export
        exported_now = 0
        while next_export < len(plans):
            plan = plans[next_export]
            if plan.action == "skip":
                stored = (art.EntryStore(out, plan.entry.id).status() or {}).get("row")
                if stored:
                    rows[plan.entry.id] = stored
                next_export += 1
                continue
            if plan.entry.id not in outcomes:
                return False
            if most is not None and exported_now >= most:
                return True
            exported_now += 1
            outcome, verdict = outcomes[plan.entry.id]
            recording = outcome.bundle.items.pop("recording", None)  # made by the worker
            if not quota.needed(plan.entry):
                outcome, verdict = quota.skipped(plan.entry), None
            quota.record(plan.entry, verdict)
            exported, seconds = False, None
            if outcome.status == "ok" and verdict is not None:
                try:
                    exported, seconds = exporter.add(
                        plan.entry, plan.keys, verdict, write_datasets, recording
                    )
                except PkdaError as exc:
                    outcome.status, outcome.stage, outcome.reason = (
                        "failed",
                        "export",
                        f"export: {exc}",
                    )
            row = make_row(plan.entry, outcome, verdict, exported, seconds)
            rows[plan.entry.id] = row
            store = art.EntryStore(out, plan.entry.id)
            store.update_status(keys=plan.keys, row=row, verdict=verdict)
            next_export += 1
        return False

    def collect(outcome: EntryOutcome) -> None:
        plan = by_id[outcome.entry_id]
        store = art.EntryStore(out, outcome.entry_id)
        store.write_bundle(outcome.bundle)
        verdict = (
            json.loads(store.read("judge")) if store.has("judge", plan.keys["judge"]) else None
        )
        outcomes[outcome.entry_id] = (outcome, verdict)
        # the stored artifacts are on disk now; only the recording waits for the export
        outcome.bundle.items = {k: v for k, v in outcome.bundle.items.items() if k == "recording"}
        # remembered with the keys it ran under, so a crash before export loses nothing
        store.update_status(
            replace=True,
            keys=plan.keys,
            row=make_row(plan.entry, outcome, verdict, False, None),
            verdict=verdict,
        )
        stages.pop(outcome.entry_id, None)
        bar.update(1)

    def show(item: tuple[str, str]) -> None:
        stages[item[0]] = item[1]
        failed = sum(1 for o, _ in outcomes.values() if o.status != "ok")
        running = executor.running() if executor is not None else []
        bar.set_postfix_str(
            f"failed {failed} | running "
            + ", ".join(f"{i}:{stages.get(i, 'queued')}" for i in running[:3])
            + (" ..." if len(running) > 3 else "")
        )

    if executor is not None and hasattr(executor, "set_listener"):
        executor.set_listener(show)
    pending = list(to_run)

    def submit_ready() -> None:
        """Fill the executor's free places; a variant waits for its source entry, whose artifacts
        it is made from."""
        assert executor is not None
        while pending and len(executor.running()) < executor.capacity:
            plan = next((p for p in pending if parent_settled(p, outcomes, by_id)), None)
            if plan is None:
                return
            pending.remove(plan)
            if not still_needed(plan, plans, outcomes):  # variants.successes reached
                outcomes[plan.entry.id] = (quota.skipped(plan.entry), None)
                bar.update(1)
                continue
            keys = {**plan.keys, "videos": export_key(plan.entry, plan.keys["judge"])}
            if exporter.needs_recording(plan.entry, plan.keys["judge"]):
                keys["recording"] = keys["videos"]  # made in the worker, from the same artifacts
            cached = {**cached_bytes(out, plan), **parent_bytes(out, plan, by_id)}
            executor.submit(Task(plan.entry, keys, cached))

    def exporter_ready() -> bool:
        """False while LeRobot is still being imported beside the workers: an export then would
        stop the driver on the import, with finished workers waiting for their next entry."""
        return importing is None or not importing.is_alive()

    stopped = True  # until the loop below has finished
    try:
        more_ready = False
        while executor is not None and (
            pending or executor.running()
        ):  # no executor: nothing to run
            submit_ready()
            for outcome in executor.wait(timeout=0.0 if more_ready else 0.5):
                collect(outcome)
            submit_ready()  # a freed worker gets its next entry before the driver exports
            for item in executor.drain_progress():
                show(item)
            # one episode at a time, so that the driver looks at the workers between exports
            more_ready = exporter_ready() and export_ready(most=1)
        export_ready()
        stopped = False
    finally:
        bar.close()
        if executor is not None:
            executor.close()
        if importing is not None:
            wait_for_import(importing, stopped)
        datasets = exporter.finalize()
        for entry_id in exporter.entries_not_published():
            if entry_id in rows:
                rows[entry_id] = {**rows[entry_id], "exported": False}
        ordered = sorted(rows.values(), key=lambda r: r["index"])
        summary_path, _ = write_summary(out, ordered, {"manifest": str(manifest.path)})
    if not datasets:
        datasets = sorted(
            p
            for p in (out / "datasets").glob("*")
            if p.is_dir() and not p.name.endswith(".partial")
        )
    return RunReport(
        rows=ordered,
        datasets=datasets,
        summary_path=summary_path,
        plans=plans,
        problems=list(exporter.problems),
    )


def _datasets_need_writing(plans: list[EntryPlan], out: Path, exporter: Exporter) -> bool:
    """False only when nothing will run and every dataset already holds exactly the wanted episodes."""
    from pkda_datagen.export.gate import should_export

    if any(p.action == "run" for p in plans):
        return True
    if any((out / "datasets").glob("*.partial")):
        return True
    wanted: dict[str, list] = {}
    quota = SuccessQuota()
    for p in plans:
        status = art.EntryStore(out, p.entry.id).status() or {}
        verdict = status.get("verdict")
        if p.action != "cached" or verdict is None or not quota.needed(p.entry):
            continue
        quota.record(p.entry, verdict)
        export = p.entry.settings.export
        if export.lerobot and should_export(art.verdict_from_dict(verdict), export.keep):
            wanted.setdefault(Exporter.dataset_name(p.entry), []).append(
                [p.entry.id, export_key(p.entry, p.keys["judge"])]
            )
    for name, episodes in wanted.items():
        if exporter.existing_signature(name) != episodes:
            return True
    return False


def format_report(report: RunReport) -> str:
    return report_text(report.rows)


def dry_run(manifest: Manifest, entries: list[Entry], out: Path, retry_failed: bool) -> RunReport:
    from pkda_datagen import pipeline

    rows, plans = [], []
    print(f"plan for {manifest.path} -> {out}")
    for bad in manifest.invalid:
        rows.append(invalid_row(bad.index, bad.id, bad.problems))
        print(f"  {bad.id:<24} INVALID  " + " | ".join(bad.problems))
    variants: dict[str, list[str]] = {}  # source entry -> what each of its variants does
    for entry in entries:
        problem = ""
        try:
            pipeline.cached_hand(entry.settings.hand)
            if entry.variant is None:  # a variant reads its source entry's demonstration
                pipeline.source_stage(entry)
        except PkdaError as exc:
            problem = str(exc)
        plan = plan_entry(entry, out, retry_failed)
        plans.append(plan)
        if entry.parent_id is not None:  # summed up per source entry below
            variants.setdefault(entry.parent_id, []).append(plan.action)
            continue
        todo = [s for s in art.PIPELINE_STAGES if s not in plan.cached_stages]
        what = (
            "cached"
            if plan.action == "cached"
            else (
                "failed before (use --retry-failed)"
                if plan.action == "cached-failure"
                else f"run {', '.join(todo)}"
            )
        )
        print(
            f"  {entry.id:<24} {getattr(entry.source, 'kind', '?'):<12} {Path(entry.settings.hand).stem:<8} "
            f"{what}" + (f"  ERROR: {problem}" if problem else "")
        )
    for parent, actions in variants.items():
        counts = ", ".join(f"{n} {a}" for a, n in sorted(Counter(actions).items()))
        print(f"  {parent + '.v*':<24} {len(actions)} variants of {parent}: {counts}")
    return RunReport(
        rows=rows, datasets=[], summary_path=out / "summary.json", dry_run=True, plans=plans
    )
