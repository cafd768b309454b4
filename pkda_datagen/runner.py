"""Runs a manifest: every entry through the pipeline, then export and a summary.

Layout of the output folder::

    <out>/work/<entry-id>/demo.npz        the Demonstration
    <out>/work/<entry-id>/proposal.npz    Q and A_primary
    <out>/work/<entry-id>/verdict.json    metrics, stage timings, failure reasons
    <out>/work/<entry-id>/error.log       traceback, when the entry failed
    <out>/datasets/<hand>/                LeRobot v3 dataset per hand
    <out>/rerun/<entry-id>.rrd            Rerun recording per entry
    <out>/summary.json                    the summary table

Files are written to a temporary name and renamed, so a crash never leaves a
half-written artifact.  One failing entry never stops the others; the datasets
are finalised on normal exit, on Ctrl-C and on an exception.  A dataset is
built in ``<hand>.partial`` and replaces the previous run's only when finalised.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pkda_datagen import pipeline
from pkda_datagen.errors import PkdaError
from pkda_datagen.manifest import Entry, Manifest
from pkda_datagen.records import Verdict
from pkda_datagen.sources import demonstration_quality

STAGES = ("source", "propose", "rollout", "judge", "export")


@dataclass
class EntryResult:
    entry_id: str
    hand: str
    status: str  # "ok" | "failed" | "invalid"
    stage: str = ""
    reason: str = ""
    verdict: dict | None = None
    retarget_tip_error_mm: float = float("nan")
    retarget_fps: float = float("nan")
    seconds: dict = field(default_factory=dict)
    exported: bool = False
    licence: str = ""
    demo_quality: str = ""
    demo_ok: bool | None = None

    def row(self) -> dict:
        v = self.verdict or {}
        return {
            "entry": self.entry_id, "hand": self.hand, "status": self.status,
            "retarget_tip_mm": self.retarget_tip_error_mm, "sim_tip_mm": v.get("fingertip_error_mm", float("nan")),
            "sr_grasp": v.get("sr_grasp"), "sr_follow": v.get("sr_follow"), "ep_m": v.get("ep_m", float("nan")),
            "er_deg": v.get("er_deg", float("nan")), "tsr": v.get("tsr_success"),
            "dtw": v.get("dtw_distance", float("nan")),
            "success": bool(v.get("sr_grasp") and v.get("tsr_success")), "exported": self.exported,
            **{f"s_{k}": self.seconds.get(k, float("nan")) for k in STAGES},
            "demo_ok": self.demo_ok, "demo_quality": self.demo_quality,
            "reason": "; ".join(filter(None, [self.reason or "; ".join(v.get("failure_reasons", [])),
                                              "demo flagged bad" if self.demo_ok is False else ""])),
        }


def _atomic_write_bytes(path: Path, writer) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    writer(tmp)
    os.replace(tmp, path)


def _json_safe(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return _json_safe(value.item())
    return value


def write_json(path: Path, payload) -> None:
    _atomic_write_bytes(path, lambda tmp: tmp.write_text(json.dumps(_json_safe(payload), indent=2)))


class DatasetSink:
    """Owns the LeRobot writers (one per hand and control rate); only the driver writes."""

    def __init__(self, out: Path, manifest_name: str) -> None:
        self.out = out
        self.manifest_name = manifest_name
        self.writers: dict[str, object] = {}

    def _key(self, hand: str, rate: int) -> str:
        return f"{Path(hand).stem}_{rate}hz"

    def add(self, entry: Entry, scene, episode, verdict: Verdict, task: str, licence: str, success: bool) -> str:
        from pkda_datagen.export.lerobot import LeRobotEpisodeWriter

        rate = int(round(episode.control_rate_hz))
        key = self._key(entry.settings.hand, rate)
        if key not in self.writers:
            partial = self.out / "datasets" / f"{key}.partial"
            if partial.exists():
                shutil.rmtree(partial)
            cameras = {name: tuple(frames.shape[1:]) for name, frames in episode.images.items()}
            self.writers[key] = LeRobotEpisodeWriter(
                root=partial, repo_id=f"{entry.settings.export.repo_prefix}/{self.manifest_name}_{key}",
                fps=rate, robot_type=Path(entry.settings.hand).stem, joint_names=episode.joint_names,
                actuator_names=episode.actuator_names, camera_names=cameras, licence=licence,
                use_videos=entry.settings.export.use_videos,
            )
        self.writers[key].add_episode(episode, verdict, task=task, entry_id=entry.id, success=success)
        return key

    def finalize(self) -> list[Path]:
        done = []
        for key, writer in self.writers.items():
            writer.finalize()
            partial = self.out / "datasets" / f"{key}.partial"
            final = self.out / "datasets" / key
            if final.exists():
                shutil.rmtree(final)
            os.replace(partial, final)
            done.append(final)
        self.writers.clear()
        return done


def _task_text(entry: Entry, demo) -> str:
    if entry.settings.export.task_text:
        return entry.settings.export.task_text
    return (demo.task or demo.source_id).replace("_", " ")


def run_entry(entry: Entry, out: Path, sink: DatasetSink, bar: tqdm | None = None) -> EntryResult:
    """Run one entry's stages; never raises for a failure of the entry itself."""
    work = out / "work" / entry.id
    work.mkdir(parents=True, exist_ok=True)
    (work / "error.log").unlink(missing_ok=True)
    result = EntryResult(entry_id=entry.id, hand=Path(entry.settings.hand).stem, status="ok")
    timer = pipeline.Timer()
    stage = "source"

    def enter(name: str):
        nonlocal stage
        stage = name
        if bar is not None:
            bar.set_postfix_str(f"{entry.id}: {name}")
        return timer.stage(name)

    try:
        with enter("source"):
            demo = pipeline.source_stage(entry)
            _atomic_write_bytes(work / "demo.npz", lambda tmp: demo.save(tmp))
            quality = demonstration_quality(entry.source, demo)
        result.licence = demo.licence
        if quality is not None:
            result.demo_ok, result.demo_quality = bool(quality.ok), quality.line()
            if bar is not None:
                bar.write(quality.line())
        with enter("propose"):
            proposal = pipeline.propose_stage(entry, demo)
            _atomic_write_bytes(work / "proposal.npz", lambda tmp: np.savez(
                open(tmp, "wb"), q=proposal.q, a_primary=proposal.a_primary, q_control=proposal.q_control,
                joint_names=np.array(proposal.joint_names), actuator_names=np.array(proposal.actuator_names),
                fingertip_error_m=proposal.fingertip_error_m))
        result.retarget_tip_error_mm = float(1000 * proposal.fingertip_error_m.mean())
        result.retarget_fps = proposal.frames_per_second
        with enter("rollout"):
            scene = pipeline.scene_for(entry, demo)
            episode = pipeline.transfer_stage(entry, demo, proposal, scene)
        with enter("judge"):
            verdict = pipeline.judge_stage(entry, demo, episode)
        with enter("export"):
            export = entry.settings.export
            from pkda_datagen.export.lerobot import should_export

            if export.lerobot and should_export(verdict, export.keep):
                sink.add(entry, scene, episode, verdict, _task_text(entry, demo), demo.licence,
                         success=verdict.transfer_success)
                result.exported = True
            if export.rerun:
                from pkda_datagen.export.rerun import write_recording

                rrd = out / "rerun" / f"{entry.id}.rrd"
                rrd.parent.mkdir(parents=True, exist_ok=True)
                contacts = demo.contacts_obj
                write_recording(rrd, scene.model, episode, verdict, entry.id,
                                human_contacts_world=_contacts_world(demo, contacts))
        verdict.stage_seconds = dict(timer.seconds)
        result.verdict = verdict.to_dict()
    except KeyboardInterrupt:
        raise
    except Exception as exc:  # one failing entry never stops the others
        result.status = "failed"
        result.stage = stage
        kind = "" if isinstance(exc, PkdaError) else f"internal error {type(exc).__name__}: "
        result.reason = f"{stage}: {kind}{exc}"
        (work / "error.log").write_text(traceback.format_exc())
    result.seconds = dict(timer.seconds)
    write_json(work / "verdict.json", asdict(result))
    return result


def _contacts_world(demo, contacts_obj: np.ndarray) -> np.ndarray | None:
    """Human contact points placed on the demonstration's object pose at every frame... at frame 0."""
    if contacts_obj.size == 0:
        return None
    from scipy.spatial.transform import Rotation

    rot = Rotation.from_quat(demo.object_quat_wxyz[0][[1, 2, 3, 0]]).as_matrix()
    return contacts_obj @ rot.T + demo.object_pos_world[0]


@dataclass
class RunReport:
    results: list[EntryResult]
    datasets: list[Path]
    summary_path: Path

    @property
    def failed(self) -> list[EntryResult]:
        return [r for r in self.results if r.status != "ok"]


def run_manifest(manifest: Manifest, progress: bool = True) -> RunReport:
    out = manifest.output
    out.mkdir(parents=True, exist_ok=True)
    results: list[EntryResult] = [
        EntryResult(entry_id=bad.id, hand="", status="invalid", stage="manifest", reason=" | ".join(bad.problems))
        for bad in manifest.invalid
    ]
    sink = DatasetSink(out, manifest.name)
    datasets: list[Path] = []
    bar = tqdm(manifest.entries, desc="pkda-datagen", unit="entry", disable=not progress, dynamic_ncols=True)
    try:
        for entry in bar:
            results.append(run_entry(entry, out, sink, bar))
    finally:
        bar.close()
        datasets = sink.finalize()
        summary_path = out / "summary.json"
        write_summary(summary_path, manifest, results, datasets)
    return RunReport(results=results, datasets=datasets, summary_path=summary_path)


def write_summary(path: Path, manifest: Manifest, results: list[EntryResult], datasets: list[Path]) -> None:
    from pkda_datagen.metrics import summarise

    verdicts = [Verdict(**r.verdict) for r in results if r.verdict]
    payload = {
        "manifest": str(manifest.path),
        "pipeline": "retarget-only (primary control; paper Table 1 AnyTeleop row)",
        "entries": [r.row() for r in results],
        "totals": {**summarise(verdicts), "failed": sum(r.status != "ok" for r in results),
                   "entries": len(results)},
        "datasets": [str(d) for d in datasets],
    }
    write_json(path, payload)


def format_table(results: list[EntryResult]) -> str:
    """The summary table printed at the end of a run."""
    head = (f"{'entry':<22} {'hand':<8} {'tip mm':>7} {'sim mm':>7} {'Grasp':>5} {'Follow':>6} "
            f"{'Ep m':>6} {'Er deg':>6} {'TSR':>4} {'DTW':>5}  " + " ".join(f"{s[:7]:>7}" for s in STAGES) + "  note")
    lines = [head, "-" * len(head)]

    def yn(v):
        return "-" if v is None else ("yes" if v else "no")

    def num(v, fmt):
        return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)

    for r in results:
        row = r.row()
        secs = " ".join(f"{num(row[f's_{s}'], '7.1f'):>7}" for s in STAGES)
        note = row["reason"]
        lines.append(
            f"{r.entry_id[:22]:<22} {r.hand[:8]:<8} {num(row['retarget_tip_mm'], '7.1f'):>7} "
            f"{num(row['sim_tip_mm'], '7.1f'):>7} {yn(row['sr_grasp']):>5} {yn(row['sr_follow']):>6} "
            f"{num(row['ep_m'], '6.3f'):>6} {num(row['er_deg'], '6.1f'):>6} {yn(row['tsr']):>4} "
            f"{num(row['dtw'], '5.2f'):>5}  {secs}  {note[:120]}")
    return "\n".join(lines)
