"""Source ``video``: a raw RGB video of a right hand, plus the object's 6-D track (FORMATS.md section 6).

Manifest entry::

    source:
      kind: video
      path: capture.mp4
      intrinsics: [910.0, 910.0, 640.0, 360.0]    # fx fy cx cy in pixels (default: from horizontal_fov_deg)
      object_track: capture_object.npz            # or object_hold: <HOLD result folder>
      object_mesh: mug.obj
      table_plane: [0.0, -0.8, -0.6, 0.45]        # optional, camera frame; default: from the object's rest

Needs the optional MediaPipe tracker (:data:`~pkda_datagen.sources.video_tracking.INSTALL_HINT`).

**Object track file** (``object_track``, ``.npz``, OpenCV camera frame of the
video, metres unless ``object_mesh_scale`` says the mesh is in other units):

- either ``pose_cam (N, 4, 4)``: mesh frame -> camera (``p_cam = R p_mesh + t``),
- or ``pos_cam (N, 3)`` and ``quat_wxyz_cam (N, 4)``;
- optional ``frame_index (N,)`` int: the video frame of each row, equally
  spaced (default ``0..N-1``).  The demonstration runs at ``video fps / spacing``.

``object_hold`` instead takes the object of a HOLD result on the same video
(HOLD frame ``k`` = video frame ``k * hold_frame_stride``; HOLD's default is 2).

Conventions: hand tracking, lifting (intrinsics + hand-size prior ``hand_size_m``,
wrist -> middle MCP) and smoothing as :mod:`pkda_datagen.sources.video_tracking`;
frames where the hand is missing for more than ``max_gap_frames`` split the
sequence and the longest hand-covered stretch is kept.  Camera -> table frame
as ``hold``: ``table_plane`` or the object's rest pose at the first kept frame.
The object mesh is decomposed by the pipeline (no hulls shipped) and
``extra['lower_com_m_hint']`` suggests a COM lowering, as for HOLD.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from pkda_datagen.bounded import PixelsOrFocal, PlaneCoefficient, UpComponent
from pkda_datagen.demo import Demonstration
from pkda_datagen.errors import SourceError
from pkda_datagen.poses import mats_to_quat_wxyz, quat_wxyz_to_mat
from pkda_datagen.sources import video_tracking
from pkda_datagen.sources.common import (
    build_demonstration,
    cached_mesh,
    load_mesh_checked,
    numeric_array,
    read_checked,
    resolve_aux,
)
from pkda_datagen.sources.hold import (
    HoldInput,
    com_lowering_hint,
    read_hold,
    to_table_frame,
)
from pkda_datagen.sources.table_frame import is_rotation

SOURCE_KIND = "video"
LICENCE = "the user's own video (hand tracked with MediaPipe Hands, Apache-2.0)"


class VideoInput(BaseModel):
    """Manifest input of kind ``video``: one video file and the object's 6-D track."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["video"]
    path: Path = Field(description="the RGB video file")
    intrinsics: tuple[PixelsOrFocal, PixelsOrFocal, PixelsOrFocal, PixelsOrFocal] | None = Field(
        None, description="fx, fy, cx, cy in pixels"
    )
    horizontal_fov_deg: float = Field(
        60.0, gt=1, lt=179, description="used when intrinsics are not given"
    )
    hand_size_m: float = Field(
        0.095, gt=0.03, lt=0.2, description="wrist to middle-finger MCP distance prior"
    )
    selfie: bool = Field(False, description="the video is mirrored (front camera)")
    smoothing_sigma_frames: float = Field(1.5, ge=0, le=1000)
    max_gap_frames: int = Field(
        5, ge=0, le=100_000, description="longest hand dropout that is interpolated"
    )
    model_complexity: Literal[0, 1] = 1
    min_detection_confidence: float = Field(0.5, ge=0, le=1)
    object_track: Path | None = Field(
        None, description="object 6-D track .npz (see the module docstring)"
    )
    object_mesh: Path | None = Field(None, description="object mesh for object_track")
    object_mesh_scale: float = Field(
        1.0, gt=0, le=1000, description="mesh units -> metres (0.01 for cm)"
    )
    object_hold: Path | None = Field(
        None, description="HOLD result folder whose object to use instead"
    )
    hold_frame_stride: int = Field(2, ge=1, le=1000, description="video frames per HOLD frame")
    table_plane: (
        tuple[PlaneCoefficient, PlaneCoefficient, PlaneCoefficient, PlaneCoefficient] | None
    ) = Field(
        None, description="table plane a x + b y + c z + d = 0 in the camera frame, normal up"
    )
    up_hint: tuple[UpComponent, UpComponent, UpComponent] = Field(
        (0.0, -1.0, 0.0), description="rough up direction, camera frame"
    )
    fps: float | None = Field(
        None, gt=0, le=1000, description="resample to this rate; null keeps the video's"
    )

    @model_validator(mode="after")
    def _one_object(self) -> "VideoInput":
        if (self.object_track is None) == (self.object_hold is None):
            raise ValueError(
                "give exactly one of 'object_track' (with 'object_mesh') or 'object_hold'"
            )
        if self.object_track is not None and self.object_mesh is None:
            raise ValueError("'object_track' needs 'object_mesh'")
        return self


def _npz_members(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as npz:
        return {k: np.asarray(npz[k]) for k in npz.files}


def read_object_track(path: Path, entry_id: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Video frame indices (N,), rotations (N, 3, 3) and positions (N, 3) in the camera frame."""
    data = read_checked(path, entry_id, "object track file", _npz_members)
    if "pose_cam" in data:
        pose = numeric_array(data["pose_cam"], (None, 4, 4), entry_id, f"{path} pose_cam")
        rot, pos = pose[:, :3, :3], pose[:, :3, 3]
    elif "pos_cam" in data and "quat_wxyz_cam" in data:
        pos = numeric_array(data["pos_cam"], (None, 3), entry_id, f"{path} pos_cam")
        q = numeric_array(
            data["quat_wxyz_cam"], (pos.shape[0], 4), entry_id, f"{path} quat_wxyz_cam"
        )
        norms = np.linalg.norm(q, axis=1)
        if np.any(np.abs(norms - 1.0) > 1e-3):
            raise SourceError(
                f"entry {entry_id!r}: object track file {path}: quat_wxyz_cam must be unit quaternions"
            )
        rot = quat_wxyz_to_mat(q / norms[:, None])
    else:
        raise SourceError(
            f"entry {entry_id!r}: object track file {path} needs 'pose_cam' (N,4,4) or 'pos_cam' (N,3) + "
            f"'quat_wxyz_cam' (N,4); it has {sorted(data)}"
        )
    if not is_rotation(rot):
        raise SourceError(f"entry {entry_id!r}: object track file {path} holds non-rigid rotations")
    n = rot.shape[0]
    frames = (
        np.arange(n)
        if "frame_index" not in data
        else numeric_array(data["frame_index"], (n,), entry_id, f"{path} frame_index")
    )
    if np.any(frames != np.round(frames)) or np.any(frames < 0) or np.any(frames > 2**31):
        raise SourceError(
            f"entry {entry_id!r}: object track file {path}: frame_index must hold whole video frame "
            "numbers >= 0"
        )
    frames = frames.astype(np.int64)
    if n < 2:
        raise SourceError(
            f"entry {entry_id!r}: object track file {path} holds {n} row(s), at least 2 needed"
        )
    steps = np.diff(frames)
    if np.any(steps <= 0) or np.any(steps != steps[0]):
        raise SourceError(
            f"entry {entry_id!r}: object track file {path}: frame_index must increase in equal steps"
        )
    return frames, rot, pos


def load(source: VideoInput, entry_id: str) -> Demonstration:
    if not source.path.is_file():
        raise SourceError(f"entry {entry_id!r}: video file {source.path} does not exist")
    base = source.path.parent
    # Object first: cheap checks before the expensive tracking.
    if source.object_track is not None:
        if (
            source.object_mesh is None
        ):  # VideoInput's validator requires it; a model_construct() may not
            raise SourceError(
                f"entry {entry_id!r}: video input: 'object_track' needs 'object_mesh'"
            )
        frames, o_rot, o_pos = read_object_track(resolve_aux(source.object_track, base), entry_id)
        raw = load_mesh_checked(resolve_aux(source.object_mesh, base), entry_id)
        if source.object_mesh_scale != 1.0:
            mesh_path = cached_mesh(
                raw.vertices * source.object_mesh_scale, raw.faces, "video_object_m"
            )
        else:
            mesh_path = resolve_aux(source.object_mesh, base)
        object_from = str(resolve_aux(source.object_track, base))
    else:
        if source.object_hold is None:  # VideoInput's validator requires one of the two
            raise SourceError(
                f"entry {entry_id!r}: video input: give exactly one of 'object_track' "
                "(with 'object_mesh') or 'object_hold'"
            )
        hold_dir = resolve_aux(source.object_hold, base)
        res = read_hold(HoldInput(kind="hold", path=hold_dir), entry_id, with_hand=False)
        frames = np.arange(res.obj_pos_cam.shape[0]) * source.hold_frame_stride
        o_rot, o_pos = res.obj_rot_cam, res.obj_pos_cam
        mesh_path = cached_mesh(res.mesh_vertices, res.mesh_faces, "video_hold_object")
        object_from = str(hold_dir)
    mesh = load_mesh_checked(mesh_path, entry_id)

    track = video_tracking.track_video(
        source.path,
        hand="right",
        selfie=source.selfie,
        model_complexity=source.model_complexity,
        min_detection_confidence=source.min_detection_confidence,
        entry_id=entry_id,
    )
    track.check(entry_id)
    if not track.detected.any():
        raise SourceError(
            f"entry {entry_id!r}: video file {source.path}: no right hand was detected in any of its "
            f"{track.num_frames} frames (other hand only in {track.other_hand_frames}; set 'selfie' if "
            "the video is mirrored)"
        )
    K = (
        video_tracking.Intrinsics(*source.intrinsics)
        if source.intrinsics is not None
        else video_tracking.Intrinsics.from_fov(
            track.width, track.height, source.horizontal_fov_deg
        )
    )
    joints_cam, scale = video_tracking.lift_to_camera(track, K, source.hand_size_m)
    joints_cam, valid = video_tracking.smooth_tracks(
        joints_cam, track.detected, source.smoothing_sigma_frames, source.max_gap_frames
    )

    inside = frames < track.num_frames
    frames, o_rot, o_pos = frames[inside], o_rot[inside], o_pos[inside]
    if frames.size < 2:
        raise SourceError(
            f"entry {entry_id!r}: the object track covers fewer than 2 of the video's "
            f"{track.num_frames} frames"
        )
    run = video_tracking.longest_run(valid[frames])
    if run.stop - run.start < 2:
        raise SourceError(
            f"entry {entry_id!r}: video file {source.path}: the right hand is tracked in fewer than 2 "
            f"frames of the object track (detected in {int(track.detected.sum())}/{track.num_frames})"
        )
    frames, o_rot, o_pos = frames[run], o_rot[run], o_pos[run]
    stride = int(frames[1] - frames[0])
    to_table, table_info = to_table_frame(
        mesh, o_rot, o_pos, source.table_plane, source.up_hint, entry_id
    )
    rot_table = to_table.rotations(o_rot)
    return build_demonstration(
        entry_id=entry_id,
        fps=track.fps / stride,
        joints21_world=to_table.points(joints_cam[frames]),
        obj_pos_world=to_table.points(o_pos),
        obj_quat_wxyz=mats_to_quat_wxyz(rot_table),
        mesh_path=mesh_path,
        mesh=mesh,
        source_kind=SOURCE_KIND,
        source_id=source.path.stem,
        licence=LICENCE,
        object_name=Path(mesh_path).stem,
        task=source.path.stem.replace("_", " "),
        fps_out=source.fps,
        extra={
            "video": str(source.path),
            "object_from": object_from,
            "frames": [int(frames[0]), int(frames[-1])],
            "frame_stride": stride,
            "detection_rate": round(float(track.detected.mean()), 4),
            "world_landmark_scale": round(scale, 4),
            "intrinsics": [K.fx, K.fy, K.cx, K.cy],
            "camera_to_table": to_table.as_list(),
            "lower_com_m_hint": com_lowering_hint(mesh, rot_table[0]),
            "tracker_seconds": round(track.seconds, 2),
            **table_info,
        },
    )


__all__ = ["VideoInput", "load", "read_object_track", "SOURCE_KIND", "LICENCE"]
