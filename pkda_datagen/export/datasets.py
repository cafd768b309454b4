"""Driver-side writing of a run's datasets and recordings, entry by entry in manifest order.

:class:`Exporter` appends each finished entry's episode to its LeRobot dataset (built in
``<out>/datasets/<name>.partial``, published by renaming after ``finalize()``) and writes its
Rerun recording; a failed write heals (see the class docstring).  The runner
(:mod:`pkda_datagen.runner`) feeds it.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
import traceback
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING

from pkda_datagen import artifacts as art
from pkda_datagen.errors import ExportError
from pkda_datagen.export.card import CardEpisode, CardFacts, dataset_card
from pkda_datagen.manifest import Entry, dataset_name
from pkda_datagen.stage_keys import export_key

if TYPE_CHECKING:
    from pkda_datagen.export.lerobot import LeRobotEpisodeWriter

#: Which entries (and export keys) a published dataset holds, at its root.
RUN_SIGNATURE = "meta/pkda_run.json"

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
        return dataset_name(entry.settings)

    def recording_path(self, entry: Entry) -> Path:
        return self.out / "rerun" / f"{entry.id}.rrd"

    def needs_recording(self, entry: Entry, judge_key: str) -> bool:
        """Whether the entry's ``.rrd`` is to be written: the entry wants one (``export.rerun``;
        a variant also ``variants.rerun``) and the one in the output is missing or was made from
        other artifacts (its ``rerun_key`` in the entry's status)."""
        export = entry.settings.export
        if not (export.rerun and (entry.variant is None or entry.settings.variants.rerun)):
            return False
        status = art.EntryStore(self.out, entry.id).status() or {}
        current = status.get("rerun_key") == export_key(entry, judge_key)
        return not (current and self.recording_path(entry).is_file())

    def existing_signature(self, name: str) -> list | None:
        path = self.out / "datasets" / name / RUN_SIGNATURE
        try:
            return json.loads(path.read_text())["episodes"]
        except (OSError, json.JSONDecodeError, KeyError):
            return None

    def add(
        self,
        entry: Entry,
        keys: dict,
        verdict_dict: dict,
        write_dataset: bool,
        recording: tuple[str, bytes] | None = None,
    ) -> tuple[bool, float]:
        """Export one finished entry: its dataset episode (when exportable) and its recording.

        ``recording``: ``(key, .rrd bytes)`` the worker made
        (:func:`~pkda_datagen.export.rerun.recording.recording_bytes`); written as they are when
        the key is this entry's, else the recording is made here from the stored artifacts.

        Raises :class:`ExportError` when either could not be written (see the class docstring).
        """
        start = time.perf_counter()
        export = entry.settings.export
        verdict = art.verdict_from_dict(verdict_dict)
        from pkda_datagen.export.gate import should_export

        exportable = export.lerobot and should_export(verdict, export.keep)
        store = art.EntryStore(self.out, entry.id)
        rrd = self.recording_path(entry)
        need_rrd = self.needs_recording(entry, keys["judge"])  # not made by the worker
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
            rrd_key = export_key(entry, keys["judge"])
            try:
                if recording is not None and recording[0] == rrd_key:
                    art.atomic_write(rrd, recording[1])
                else:  # no worker made it (an older run's artifacts, or it failed there)
                    from pkda_datagen.export.rerun.recording import record_entry

                    rrd.parent.mkdir(parents=True, exist_ok=True)
                    record_entry(rrd, entry, stored.scene, stored.demo, stored.episode, verdict)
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
                time_in_environment_state=entry.settings.export.time_in_environment_state,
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
