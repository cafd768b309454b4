""":func:`write_recording`: one entry's episode and verdict as a Rerun ``.rrd`` (see the package docstring)."""

from __future__ import annotations

import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from pkda_datagen.errors import ExportError
from pkda_datagen.export.rerun.frames import (
    TIMELINE,
    find_object_body,
    log_contacts,
    log_fingertips,
    log_hold,
    log_object,
)
from pkda_datagen.export.rerun.geometry import log_scene, visible_geoms_by_body
from pkda_datagen.export.rerun.verdict import log_intentions, log_verdict
from pkda_datagen.metrics import MetricsConfig
from pkda_datagen.poses import object_to_world
from pkda_datagen.records import Episode, Verdict

if TYPE_CHECKING:
    from pkda_datagen.demo import Demonstration
    from pkda_datagen.manifest import Entry
    from pkda_datagen.scene import Scene


def write_recording(
    path: str | Path,
    scene: "Scene | mujoco.MjModel",
    episode: Episode,
    verdict: Verdict,
    entry_id: str,
    human_contacts_world: np.ndarray | None = None,
    *,
    object_body: int | str | None = None,
    geom_groups: Sequence[int] = (0, 1, 2),
    metrics: MetricsConfig | None = None,
) -> Path:
    """Write ``episode`` replayed in ``scene`` with ``verdict`` to the ``.rrd`` at ``path``.

    ``scene`` is the entry's :class:`~pkda_datagen.scene.Scene` (its object body is known), or a bare
    ``MjModel`` (then ``object_body`` names it, or the free body following the object is found).
    ``metrics`` are the entry's: the intention timeline is windowed with them, as the judge did.
    """
    import rerun as rr

    model = scene if isinstance(scene, mujoco.MjModel) else scene.model
    if object_body is None and not isinstance(scene, mujoco.MjModel):
        object_body = scene.object_body
    metrics = metrics or MetricsConfig()
    path = Path(path)
    S = episode.num_steps
    if S < 1:
        raise ExportError(f"entry '{entry_id}': cannot record an episode with no steps")
    sim_qpos = np.asarray(episode.sim_qpos, dtype=np.float64)
    if sim_qpos.shape != (S, model.nq):
        raise ExportError(
            f"entry '{entry_id}': episode field 'sim_qpos' has shape {sim_qpos.shape}, "
            f"the model needs ({S}, {model.nq})"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    body_geoms = visible_geoms_by_body(model, geom_groups)

    rec = rr.RecordingStream("pkda-datagen", recording_id=entry_id)
    rec.save(path)
    try:
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        times = rr.TimeColumn(TIMELINE, duration=np.asarray(episode.time_s, dtype=np.float64))
        log_scene(rec, times, model, sim_qpos, body_geoms)
        log_object(
            rec, times, model, episode, body_geoms, find_object_body(model, episode, object_body)
        )
        log_fingertips(rec, times, episode, entry_id)
        log_contacts(rec, times, episode, human_contacts_world, entry_id)
        log_intentions(rec, episode, verdict, metrics)
        log_hold(
            rec, times, episode, verdict, np.asarray(episode.object_pos_world, dtype=np.float64)
        )
        log_verdict(rec, episode, verdict, entry_id)
    except Exception as exc:
        rec.disconnect()
        path.unlink(missing_ok=True)  # no half-written recording left behind
        if isinstance(exc, ExportError):
            raise
        raise ExportError(
            f"entry '{entry_id}': writing Rerun recording {path} failed: {exc}"
        ) from exc
    rec.flush()
    rec.disconnect()
    return path


def demo_contacts_world(demo: Demonstration) -> np.ndarray | None:
    """The demonstration's contact points in the world at its first frame (None without any)."""
    if demo.contacts_obj.size == 0:
        return None
    return object_to_world(demo.contacts_obj, demo.object_pos_world[0], demo.object_quat_wxyz[0])


def record_entry(
    path: str | Path,
    entry: Entry,
    scene: Scene,
    demo: Demonstration,
    episode: Episode,
    verdict: Verdict,
) -> Path:
    """The recording of one manifest entry: :func:`write_recording` with the demonstration's
    contacts and the entry's metrics settings."""
    return write_recording(
        path,
        scene,
        episode,
        verdict,
        entry.id,
        human_contacts_world=demo_contacts_world(demo),
        metrics=entry.settings.metrics,
    )


def recording_bytes(
    entry: Entry, scene: Scene, demo: Demonstration, episode: Episode, verdict: Verdict
) -> bytes:
    """The ``.rrd`` of :func:`record_entry` as bytes, written in a temporary folder: a worker
    makes the recording where the entry's scene already is, and the driver only writes the
    bytes into the output."""
    with tempfile.TemporaryDirectory(prefix="pkda-rrd-") as tmp:
        path = record_entry(Path(tmp) / f"{entry.id}.rrd", entry, scene, demo, episode, verdict)
        return path.read_bytes()
