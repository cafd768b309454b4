"""Runs a manifest: plans, dispatches entries to an executor, writes artifacts, exports.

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

import dataclasses
import json
import math
import os
import shutil
import sys
import time
import traceback
from collections import Counter
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING

from tqdm import tqdm

from pkda_datagen import artifacts as art
from pkda_datagen.errors import ExportError, ManifestError, PkdaError
from pkda_datagen.executors import Task, make_executor
from pkda_datagen.export.card import CardEpisode, CardFacts, dataset_card
from pkda_datagen.manifest import Entry, Manifest
from pkda_datagen.output_lock import OutputLock
from pkda_datagen.report import report_text, write_summary
from pkda_datagen.worker import EntryOutcome

if TYPE_CHECKING:
    from pkda_datagen.export.lerobot import LeRobotEpisodeWriter

RUN_SIGNATURE = "meta/pkda_run.json"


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


# --- keys ------------------------------------------------------------------------------------------
def _input_fingerprint(source) -> dict:
    """The source input plus a digest of every file it names (so an edited file re-runs)."""
    dump = source.model_dump(mode="json")
    digests = {}
    for name, value in source:
        if isinstance(value, Path) and value.is_file():
            digests[name] = art.file_digest(value)
    return {"input": dump, "files": digests}


def _hand_fingerprint(hand: str) -> str:
    from pkda_datagen.hands import resolve_hand_path

    return art.file_digest(resolve_hand_path(hand))


def stage_keys(entry: Entry) -> dict[str, str]:
    """Each pipeline stage's artifact key: a hash of everything its artifact depends on.  A variant's
    keys derive from its source entry's (whose transfer made the grasp it replays) and its
    parameters."""
    if entry.variant is not None:
        parent = stage_keys(dataclasses.replace(entry, variant=None, parent_id=None))
        params = entry.variant.to_dict()
        propose = art.stable_hash("variant-propose", parent["propose"], parent["transfer"], params)
        transfer = art.stable_hash("variant-transfer", propose, parent["transfer"])
        return {
            "source": art.stable_hash("variant-source", parent["source"], params),
            "propose": propose,
            "transfer": transfer,
            "judge": art.stable_hash(
                "judge", transfer, entry.settings.metrics.model_dump(mode="json")
            ),
        }
    s = entry.settings
    source = art.stable_hash(
        "source", _input_fingerprint(entry.source), s.max_seconds, s.time_scale
    )
    propose = art.stable_hash(
        "propose",
        source,
        _hand_fingerprint(s.hand),
        s.retarget.model_dump(mode="json"),
        s.control.model_dump(mode="json"),
    )
    transfer = art.stable_hash(
        "transfer",
        propose,
        s.model_dump(mode="json", exclude={"export", "metrics", "quality", "variants"}),
    )
    judge = art.stable_hash("judge", transfer, s.metrics.model_dump(mode="json"))
    return {"source": source, "propose": propose, "transfer": transfer, "judge": judge}


def export_key(entry: Entry, judge_key: str) -> str:
    return art.stable_hash(
        "export",
        judge_key,
        entry.settings.export.model_dump(mode="json"),
        entry.settings.sim.model_dump(mode="json"),
    )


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


# --- rows ------------------------------------------------------------------------------------------
#: The stages whose seconds every summary row carries (``s_<stage>``), in pipeline order.
TIMED_STAGES = ("source", "propose", "transfer", "judge", "render", "export")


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


# --- export ----------------------------------------------------------------------------------------
EXPORT_RETRY_HINT = "a machine or disk problem, not the entry's: the next run retries it"


class _StoredEntry:
    """One finished entry's demonstration, episode and scene, each read or built on first use, once,
    so writing its dataset episode and its recording share them."""

    def __init__(self, out: Path, entry: Entry) -> None:
        self.entry = entry
        self.store = art.EntryStore(out, entry.id)

    @cached_property
    def demo(self):
        return art.demo_from_bytes(self.store.read("source"))

    @cached_property
    def episode(self):
        return art.episode_from_bytes(self.store.read("transfer"))

    @cached_property
    def scene(self):
        from pkda_datagen import pipeline

        return pipeline.scene_for(self.entry, self.demo)


class Exporter:
    """Driver-side writer of datasets and recordings, fed entries in manifest order.

    **Failures heal.**  When writing an episode fails (I/O error, full disk, a
    missing temporary file, the encoder), the dataset being built is thrown away
    and rebuilt from the episode artifacts of the entries already added in this
    run, so it never holds a half-written episode; the failing entry is reported
    as an export failure, which the next plain run retries (it is not remembered
    as a failed entry).  When the rebuild fails too, that dataset is not written
    in this run: the published one stays as it was and the next run rebuilds it.
    A dataset is published only after ``finalize()`` succeeded, by renaming.
    """

    def __init__(self, out: Path, manifest_name: str) -> None:
        self.out = out
        self.manifest_name = manifest_name
        self.writers: dict[str, LeRobotEpisodeWriter] = {}
        self.signatures: dict[str, list] = {}
        # dataset -> (entry, verdict, judge key) written this run
        self.added: dict[str, list[tuple[Entry, dict, str]]] = {}
        self.broken: dict[str, str] = {}  # dataset name -> why it is not written in this run
        self.cards: dict[str, list[CardEpisode]] = {}
        self.problems: list[str] = []  # dataset-level failures, for the run's report

    @staticmethod
    def dataset_name(entry: Entry) -> str:
        return f"{Path(entry.settings.hand).stem}_{entry.settings.control.control_rate_hz}hz"

    def existing_signature(self, name: str) -> list | None:
        path = self.out / "datasets" / name / RUN_SIGNATURE
        try:
            return json.loads(path.read_text())["episodes"]
        except (OSError, json.JSONDecodeError, KeyError):
            return None

    def add(
        self, entry: Entry, keys: dict, verdict_dict: dict, write_dataset: bool
    ) -> tuple[bool, float]:
        """Export one finished entry: its dataset episode (when exportable) and its recording.

        Raises :class:`ExportError` when either could not be written (see the class docstring).
        """
        start = time.perf_counter()
        export = entry.settings.export
        verdict = art.verdict_from_dict(verdict_dict)
        from pkda_datagen.export.lerobot import should_export

        exportable = export.lerobot and should_export(verdict, export.keep)
        store = art.EntryStore(self.out, entry.id)
        rrd = self.out / "rerun" / f"{entry.id}.rrd"
        rrd_key = export_key(entry, keys["judge"])
        status = store.status() or {}
        wants_rrd = export.rerun and (entry.variant is None or entry.settings.variants.rerun)
        need_rrd = wants_rrd and not (rrd.is_file() and status.get("rerun_key") == rrd_key)
        if not (exportable and write_dataset) and not need_rrd:
            return exportable, time.perf_counter() - start
        stored = _StoredEntry(self.out, entry)
        if exportable and write_dataset:
            name = self.dataset_name(entry)
            if name in self.broken:
                raise ExportError(
                    f"dataset {name} is not written in this run ({self.broken[name]}); "
                    f"{EXPORT_RETRY_HINT}"
                )
            try:
                card = self._write_episode(stored, verdict, keys["judge"])
            except Exception as exc:
                store.append_log(
                    f"export of {entry.id} into {name} failed:\n{traceback.format_exc()}"
                )
                self._rebuild(name)
                raise ExportError(
                    f"writing the episode into dataset {name} failed "
                    f"({type(exc).__name__}: {exc}); {EXPORT_RETRY_HINT}"
                ) from exc
            self.added.setdefault(name, []).append((entry, verdict_dict, keys["judge"]))
            self.cards.setdefault(name, []).append(card)
            self.signatures.setdefault(name, []).append(
                [entry.id, export_key(entry, keys["judge"])]
            )
        if need_rrd:
            from pkda_datagen.export.rerun import write_recording

            try:
                rrd.parent.mkdir(parents=True, exist_ok=True)
                write_recording(
                    rrd,
                    stored.scene,
                    stored.episode,
                    verdict,
                    entry.id,
                    human_contacts_world=_contacts_world(stored.demo),
                    metrics=entry.settings.metrics,
                )
            except Exception as exc:
                store.append_log(f"recording {rrd} failed:\n{traceback.format_exc()}")
                rrd.unlink(missing_ok=True)
                raise ExportError(
                    f"writing the recording {rrd.name} failed ({type(exc).__name__}: {exc}); "
                    f"{EXPORT_RETRY_HINT}"
                ) from exc
            store.update_status(rerun_key=rrd_key)
        return exportable, time.perf_counter() - start

    def _write_episode(self, stored: _StoredEntry, verdict, judge_key: str) -> CardEpisode:
        """Append one entry's episode to its dataset, with the camera videos the worker prepared
        (``videos.npz``), or rendered here when there are none; what the dataset card says about it
        is returned."""
        entry, demo, episode = stored.entry, stored.demo, stored.episode
        export = entry.settings.export
        videos, calibration, shapes = None, {}, {}
        if export.camera and export.use_videos:
            from pkda_datagen.export.videos import PreparedVideos, prepare_videos

            if stored.store.has("videos", export_key(entry, judge_key)):
                videos = PreparedVideos.from_bytes(stored.store.read("videos"))
            else:  # cached before, or the worker could not: render and encode here
                videos = prepare_videos(
                    stored.scene,
                    episode,
                    export.camera_list(entry.settings.sim),
                    int(round(episode.control_rate_hz)),
                )
            calibration, shapes = (
                videos.calibrations,
                {name: v.shape for name, v in videos.videos.items()},
            )
        elif export.camera:  # frames stored as images: LeRobot needs the pixels themselves
            from pkda_datagen.export.cameras import render_cameras

            episode.images, calib = render_cameras(
                stored.scene.model,
                stored.scene.object_body,
                episode,
                export.camera_list(entry.settings.sim),
            )
            calibration = {name: c.to_dict() for name, c in calib.items()}
            shapes = {
                name: (f.shape[1], f.shape[2], f.shape[3]) for name, f in episode.images.items()
            }
        self._writer_for(entry, episode, demo.licence, shapes).add_episode(
            episode,
            verdict,
            task=_task_text(entry, demo),
            entry_id=entry.id,
            success=verdict.success,
            cameras=calibration,
            videos=videos,
            variant=None if entry.variant is None else entry.variant.to_dict(),
        )
        return CardEpisode(
            entry_id=entry.id,
            source_kind=demo.source_kind,
            source_id=demo.source_id,
            licence=demo.licence,
            verdict=verdict.to_dict(),
        )

    def _abandon(self, name: str) -> None:
        """Throw away the dataset being built under ``name`` (never published)."""
        writer = self.writers.pop(name, None)
        if writer is not None:
            writer.abandon()
        shutil.rmtree(self.out / "datasets" / f"{name}.partial", ignore_errors=True)

    def _rebuild(self, name: str) -> None:
        """After a failed write: a fresh build of ``name`` holding the episodes added before it."""
        self._abandon(name)
        try:
            self.cards[name] = [
                self._write_episode(
                    _StoredEntry(self.out, entry), art.verdict_from_dict(verdict), judge_key
                )
                for entry, verdict, judge_key in self.added.get(name, [])
            ]
        except Exception as exc:
            self._abandon(name)
            why = f"rebuilding it after a failed write failed too: {type(exc).__name__}: {exc}"
            self.broken[name] = why
            self.problems.append(
                f"dataset {name}: {why}; the published dataset is unchanged and the next "
                f"run rebuilds it"
            )
            self.signatures.pop(name, None)
            self.added.pop(name, None)

    def _writer_for(
        self, entry: Entry, episode, licence: str, camera_shapes: dict[str, tuple[int, int, int]]
    ):
        from pkda_datagen.export.lerobot import LeRobotEpisodeWriter

        name = self.dataset_name(entry)
        if name not in self.writers:
            partial = self.out / "datasets" / f"{name}.partial"
            if partial.exists():
                shutil.rmtree(partial)
            cameras = dict(camera_shapes)
            self.writers[name] = LeRobotEpisodeWriter(
                root=partial,
                repo_id=f"{entry.settings.export.repo_prefix}/{self.manifest_name}_{name}",
                fps=int(round(episode.control_rate_hz)),
                robot_type=Path(entry.settings.hand).stem,
                joint_names=episode.joint_names,
                actuator_names=episode.actuator_names,
                camera_names=cameras,
                licence=licence,
                use_videos=entry.settings.export.use_videos,
                finger_names=episode.finger_names,
            )
        return self.writers[name]

    def _card(self, name: str) -> str:
        """The dataset card (README.md) of dataset ``name``, from the entries added to it in this run."""
        added = self.added.get(name, [])
        first = added[0][0] if added else None
        dump = lambda e: e.settings.model_dump(mode="json", exclude={"export"})
        settings = dump(first) if first is not None else {}
        writer = self.writers[name]
        return dataset_card(
            CardFacts(
                repo_id=writer.repo_id,
                hand=writer.robot_type,
                fps=writer.fps,
                keep=first.settings.export.keep if first is not None else "",
                settings=settings,
                episodes=self.cards.get(name, []),
                settings_differ=[e.id for e, _, _ in added if dump(e) != settings],
                command=" ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
                code_digest=art.code_digest(),
            )
        )

    def entries_not_published(self) -> set[str]:
        """Ids of entries whose episode was written in this run into a dataset that was not published."""
        return {e.id for name in self.broken for e, _, _ in self.added.get(name, [])}

    def finalize(self) -> list[Path]:
        """Finalise every dataset built in this run and publish it (rename over the old one).

        A dataset whose finalising fails is not published: the old one stays, the
        failure is in :attr:`problems`, and the next run rebuilds it.
        """
        done = []
        for name in list(self.writers):
            writer = self.writers[name]
            partial = self.out / "datasets" / f"{name}.partial"
            final = self.out / "datasets" / name
            try:
                writer.finalize()
                art.atomic_write(partial / "README.md", self._card(name).encode("utf-8"))
                art.atomic_write(
                    partial / RUN_SIGNATURE,
                    art.to_json_bytes({"episodes": self.signatures.get(name, [])}),
                )
            except Exception as exc:
                self.writers.pop(name)
                shutil.rmtree(partial, ignore_errors=True)
                self.broken[name] = f"finalising failed: {type(exc).__name__}: {exc}"
                self.problems.append(
                    f"dataset {name}: {self.broken[name]}; the published dataset is unchanged "
                    f"and the next run rebuilds it"
                )
                continue
            old = final.with_name(f"{name}.old")
            if old.exists():
                shutil.rmtree(old)
            if final.exists():
                os.replace(
                    final, old
                )  # a kill between the renames leaves .partial, which the next run rebuilds
            os.replace(partial, final)
            shutil.rmtree(old, ignore_errors=True)
            done.append(final)
        self.writers.clear()
        return done


def _task_text(entry: Entry, demo) -> str:
    if entry.settings.export.task_text:
        return entry.settings.export.task_text
    return (demo.task or demo.source_id).replace("_", " ")


def _contacts_world(demo):
    if demo.contacts_obj.size == 0:
        return None
    from scipy.spatial.transform import Rotation

    rot = Rotation.from_quat(demo.object_quat_wxyz[0][[1, 2, 3, 0]]).as_matrix()
    return demo.contacts_obj @ rot.T + demo.object_pos_world[0]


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


def _cached_outcome(entry: Entry, out: Path) -> tuple[EntryOutcome, dict | None]:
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
        p.entry.id: _cached_outcome(p.entry, out)
        for p in plans
        if p.action in ("cached", "cached-failure")
    }
    to_run = [p for p in plans if p.action == "run"]
    by_id = {p.entry.id: p for p in plans}
    stages: dict[str, str] = {}
    next_export = 0
    executor = make_executor(options.executor, options.workers, options.address) if to_run else None
    bar = tqdm(
        total=len(to_run),
        desc="pkda-datagen",
        unit="entry",
        disable=not options.progress,
        dynamic_ncols=True,
        file=sys.stderr,
    )

    def export_ready() -> None:
        """Export, in manifest order, every entry whose predecessors are all settled."""
        nonlocal next_export
        while next_export < len(plans):
            plan = plans[next_export]
            if plan.action == "skip":
                stored = (art.EntryStore(out, plan.entry.id).status() or {}).get("row")
                if stored:
                    rows[plan.entry.id] = stored
                next_export += 1
                continue
            if plan.entry.id not in outcomes:
                return
            outcome, verdict = outcomes[plan.entry.id]
            exported, seconds = False, None
            if outcome.status == "ok" and verdict is not None:
                try:
                    exported, seconds = exporter.add(plan.entry, plan.keys, verdict, write_datasets)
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

    def collect(outcome: EntryOutcome) -> None:
        plan = by_id[outcome.entry_id]
        store = art.EntryStore(out, outcome.entry_id)
        store.write_bundle(outcome.bundle)
        verdict = (
            json.loads(store.read("judge")) if store.has("judge", plan.keys["judge"]) else None
        )
        outcomes[outcome.entry_id] = (outcome, verdict)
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
    try:
        pending = list(to_run)
        while executor is not None and (
            pending or executor.running()
        ):  # no executor: nothing to run
            while pending and len(executor.running()) < executor.capacity:
                # a variant waits for its source entry, whose artifacts it is made from
                plan = next((p for p in pending if _parent_settled(p, outcomes, by_id)), None)
                if plan is None:
                    break
                pending.remove(plan)
                keys = {**plan.keys, "videos": export_key(plan.entry, plan.keys["judge"])}
                cached = {**_cached_bytes(out, plan), **_parent_bytes(out, plan, by_id)}
                executor.submit(Task(plan.entry, keys, cached))
            for outcome in executor.wait(timeout=0.5):
                collect(outcome)
            for item in executor.drain_progress():
                show(item)
            export_ready()
        export_ready()
    finally:
        bar.close()
        if executor is not None:
            executor.close()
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


def _parent_settled(plan: EntryPlan, outcomes: dict, by_id: dict[str, EntryPlan]) -> bool:
    """Whether ``plan`` can start: it is no variant, or its source entry has finished (or is not run
    in this run, its stored artifacts then serve)."""
    parent = plan.entry.parent_id
    return parent is None or parent in outcomes or by_id[parent].action == "skip"


def _parent_bytes(out: Path, plan: EntryPlan, by_id: dict[str, EntryPlan]) -> dict[str, bytes]:
    """A variant's inputs: its source entry's source, propose and grasp artifacts, those stored
    under the source entry's current keys (:data:`pkda_datagen.variants.stages.PARENT_ARTIFACTS`)."""
    parent = plan.entry.parent_id
    if parent is None:
        return {}
    from pkda_datagen.variants.stages import PARENT_ARTIFACTS

    store, keys = art.EntryStore(out, parent), by_id[parent].keys
    wanted = {"source": keys["source"], "propose": keys["propose"], "grasp": keys["transfer"]}
    found: dict[str, bytes] = {}
    for stage, key in wanted.items():
        if store.has(stage, key):
            try:
                found[PARENT_ARTIFACTS[stage]] = store.read(stage)
            except (art.ArtifactCorrupt, OSError) as exc:
                store.append_log(f"{exc}; variant {plan.entry.id} runs without it")
    return found


def _cached_bytes(out: Path, plan: EntryPlan) -> dict[str, bytes]:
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


def _datasets_need_writing(plans: list[EntryPlan], out: Path, exporter: Exporter) -> bool:
    """False only when nothing will run and every dataset already holds exactly the wanted episodes."""
    from pkda_datagen.export.lerobot import should_export

    if any(p.action == "run" for p in plans):
        return True
    if any((out / "datasets").glob("*.partial")):
        return True
    wanted: dict[str, list] = {}
    for p in plans:
        status = art.EntryStore(out, p.entry.id).status() or {}
        verdict = status.get("verdict")
        if p.action != "cached" or verdict is None:
            continue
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
