"""``keypoints`` source: 21 hand keypoints and 6-D object poses from your own perception stack.

What a "raw video" entry becomes once a hand-pose estimator (MediaPipe, HaMeR, a
glove) and an object tracker (FoundationPose, markers) have run.  Manifest entry
(every field: ``manifests/examples/keypoints.yaml``)::

    source:
      kind: keypoints
      hand: take3/hand_keypoints.npy      # (T, 21, 3) metres, camera frame (or .csv, 63 per row)
      keypoint_order: mediapipe           # or mano (16 MANO joints, then tips thumb..little)
      object_poses: take3/bottle_pose.npy # (T, 7) x y z + quaternion, or (T, 4, 4) object-to-camera
      quat_order: xyzw                    # the quaternion order of (T, 7) rows: wxyz or xyzw
      object_mesh: meshes/bottle.obj      # metres, the object's own frame
      fps: 30
      licence: "CC-BY-4.0"
      camera_to_table: null               # 4x4; else table_plane; else estimated from the object's rest
      table_plane: null                   # [a, b, c, d] in the camera frame, normal pointing up
      up_hint: [0, -1, 0]                 # rough up in the camera frame (OpenCV camera held upright)
      conditioning: {cutoff_hz: 5}        # see pkda_datagen.sources.conditioning

Relative paths resolve against the manifest's folder.  The tracks are
conditioned (:mod:`pkda_datagen.sources.conditioning`, on by default; what
changed goes to the entry's log and ``extra["conditioning"]``), carried into the
table frame (z up, table top at z = 0) and made into a Demonstration like every
other source (:func:`pkda_datagen.sources.common.build_demonstration`).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from pkda_datagen.bounded import Offset, PlaneCoefficient, UpComponent
from pkda_datagen.capture import keypoints_from_array, object_poses_from_array, read_array_file
from pkda_datagen.demo import Demonstration
from pkda_datagen.errors import DemonstrationError, SourceError
from pkda_datagen.poses import mats_to_quat_wxyz, quat_wxyz_to_mat
from pkda_datagen.sources.common import build_demonstration, load_mesh_checked
from pkda_datagen.sources.conditioning import ConditioningSettings, condition_tracks
from pkda_datagen.sources.mano import KEYPOINT_ORDERS
from pkda_datagen.sources.table_frame import (
    RigidTransform,
    table_frame_from_object_rest,
    table_frame_from_plane,
)

SOURCE_KIND = "keypoints"
logger = logging.getLogger(__name__)


class KeypointsInput(BaseModel):
    """Manifest input of kind ``keypoints`` (see the module docstring)."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["keypoints"]
    hand: Path = Field(description="(T, 21, 3) .npy or (T, 63) .csv, metres, camera frame")
    keypoint_order: Literal["mediapipe", "mano"] = "mediapipe"
    object_poses: Path = Field(
        description="(T, 7) position + quaternion or (T, 4, 4) object-to-camera"
    )
    quat_order: Literal["wxyz", "xyzw"] | None = None
    object_mesh: Path
    fps: float = Field(gt=0, le=1000)
    fps_out: float | None = Field(default=None, gt=0, le=1000)
    licence: str
    camera_to_table: tuple[tuple[Offset, Offset, Offset, Offset], ...] | None = None
    table_plane: (
        tuple[PlaneCoefficient, PlaneCoefficient, PlaneCoefficient, PlaneCoefficient] | None
    ) = None
    up_hint: tuple[UpComponent, UpComponent, UpComponent] = (0.0, -1.0, 0.0)
    task: str = ""
    conditioning: ConditioningSettings = Field(default_factory=ConditioningSettings)


def _read(path: Path, entry_id: str, what: str) -> np.ndarray:
    try:
        return read_array_file(path, what)
    except DemonstrationError as exc:
        raise SourceError(f"entry {entry_id!r}: {exc}") from exc


def read_tracks(source: KeypointsInput, entry_id: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Keypoints (T, 21, 3) in MediaPipe order, object positions (T, 3) and rotations (T, 3, 3), camera frame."""
    try:
        kp = keypoints_from_array(_read(source.hand, entry_id, "field 'source.hand'"))
    except DemonstrationError as exc:
        raise SourceError(f"entry {entry_id!r}: field 'source.hand': {exc}") from exc
    kp = kp[:, list(KEYPOINT_ORDERS[source.keypoint_order])]
    try:
        pos, quat = object_poses_from_array(
            _read(source.object_poses, entry_id, "field 'source.object_poses'"), source.quat_order
        )
    except DemonstrationError as exc:
        raise SourceError(f"entry {entry_id!r}: field 'source.object_poses': {exc}") from exc
    if len(pos) != len(kp):
        raise SourceError(
            f"entry {entry_id!r}: {len(kp)} keypoint frames but {len(pos)} object poses"
        )
    return kp, pos, quat_wxyz_to_mat(quat)


def load(source: KeypointsInput, entry_id: str) -> Demonstration:
    kp_cam, pos_cam, rot_cam = read_tracks(source, entry_id)
    mesh = load_mesh_checked(source.object_mesh, entry_id)
    try:
        kp_cam, pos_cam, rot_cam, report = condition_tracks(
            kp_cam, pos_cam, rot_cam, source.fps, mesh, source.conditioning
        )
    except ValueError as exc:
        raise SourceError(f"entry {entry_id!r}: {exc}") from exc
    logger.info("entry %s: %s", entry_id, report.line())
    if source.camera_to_table is not None:
        m = np.asarray(source.camera_to_table, dtype=float)
        if m.shape != (4, 4):
            raise SourceError(
                f"entry {entry_id!r}: field 'source.camera_to_table' must be 4x4, got {m.shape}"
            )
        to_table, table_info = RigidTransform.from_matrix(m), {"table_from": "camera_to_table"}
    elif source.table_plane is not None:
        to_table = table_frame_from_plane(source.table_plane, pos_cam[0], (1.0, 0.0, 0.0), entry_id)
        table_info = {"table_from": "table_plane"}
    else:
        to_table, table_info = table_frame_from_object_rest(
            mesh, rot_cam[0], pos_cam[0], source.up_hint, (1.0, 0.0, 0.0), entry_id
        )
    return build_demonstration(
        entry_id=entry_id,
        fps=source.fps,
        joints21_world=to_table.points(kp_cam),
        obj_pos_world=to_table.points(pos_cam),
        obj_quat_wxyz=mats_to_quat_wxyz(to_table.rotations(rot_cam)),
        mesh_path=source.object_mesh,
        mesh=mesh,
        source_kind=SOURCE_KIND,
        source_id=f"{source.hand.stem}",
        licence=source.licence,
        object_name=source.object_mesh.stem,
        task=source.task,
        fps_out=source.fps_out,
        extra={
            "conditioning": report.to_dict(),
            "camera_to_table": to_table.as_list(),
            "keypoint_order": source.keypoint_order,
            **table_info,
        },
    )


__all__ = ["KeypointsInput", "load", "read_tracks", "SOURCE_KIND"]
