"""Source ``dexycb``: one DexYCB sequence folder, seen by one camera (FORMATS.md section 2).

Manifest entry::

    source:
      kind: dexycb
      path: /data/dex-ycb/20200709-subject-01/20200709_141754
      camera: "836212060125"          # default: the calibration's master camera

No MANO model is needed: the hand comes from the labels' ``joint_3d``.

Conventions:

- **Layout.** ``<root>/<subject>/<sequence>/meta.yml`` (``serials``,
  ``num_frames``, ``ycb_ids``, ``ycb_grasp_ind``, ``mano_sides``, ``extrinsics``),
  ``<sequence>/<serial>/labels_%06d.npz`` (``pose_y (num_obj,3,4)`` object->camera
  ``[R|t]``, ``joint_3d (1,21,3)`` camera frame, all -1 without a hand),
  ``<root>/calibration/extrinsics_<id>/extrinsics.yml`` and
  ``<root>/models/<ycb class>/textured_simple.obj``.  ``root`` defaults to
  ``path.parents[1]`` (field ``dexycb_root``).  Units are metres, cameras OpenCV.
- **Frames.** ``extrinsics[serial]`` (3x4) maps that camera to the master camera
  (``p_w = R p_c + t``); ``extrinsics['apriltag']`` is the table tag's pose in
  the master frame, and the table frame is the tag frame (z up, table top z = 0),
  as NVlabs/handover-sim uses it: ``p_table = R_tag^T (p_w - t_tag)``.
- **Hand.** ``joint_3d`` is already in the 21-point order (tips at 4, 8, 12, 16,
  20).  Frames without a hand (all -1) before the first / after the last hand
  frame are dropped; interior gaps are filled by linear interpolation (count in
  ``extra['hand_frames_interpolated']``).  Only right-hand sequences are accepted
  (``mano_sides``), as the robot hands are right hands.
- **Object** = ``ycb_ids[ycb_grasp_ind]``; its ``pose_y`` goes camera -> table.
- **Rate.** 25 fps (the maintainer's estimate of the synchronised 8-camera rate,
  NVlabs/handover-sim#14; each camera streams 30); ``fps`` resamples.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field

from pkda_datagen.demo import Demonstration
from pkda_datagen.errors import SourceError
from pkda_datagen.poses import mats_to_quat_wxyz
from pkda_datagen.sources.common import (
    build_demonstration,
    check_shape,
    fill_gaps,
    load_mesh_checked,
    numeric_array,
    read_checked,
    require_dir,
    require_file,
    resolve_aux,
)
from pkda_datagen.sources.table_frame import RigidTransform, is_rotation

SOURCE_KIND = "dexycb"
FPS_DEXYCB = 25.0
LICENCE = "DexYCB (CC BY-NC 4.0, non-commercial); YCB object models (CC BY 4.0)"
YCB_CLASSES: dict[int, str] = {
    1: "002_master_chef_can",
    2: "003_cracker_box",
    3: "004_sugar_box",
    4: "005_tomato_soup_can",
    5: "006_mustard_bottle",
    6: "007_tuna_fish_can",
    7: "008_pudding_box",
    8: "009_gelatin_box",
    9: "010_potted_meat_can",
    10: "011_banana",
    11: "019_pitcher_base",
    12: "021_bleach_cleanser",
    13: "024_bowl",
    14: "025_mug",
    15: "035_power_drill",
    16: "036_wood_block",
    17: "037_scissors",
    18: "040_large_marker",
    19: "051_large_clamp",
    20: "052_extra_large_clamp",
    21: "061_foam_brick",
}


class DexYCBInput(BaseModel):
    """Manifest input of kind ``dexycb``: one sequence folder and the camera whose labels to use."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["dexycb"]
    path: Path = Field(description="sequence folder <root>/<subject>/<YYYYMMDD_HHMMSS>")
    camera: str | None = Field(
        None, description="camera serial whose labels to read (default: the master camera)"
    )
    dexycb_root: Path | None = Field(
        None, description="folder holding calibration/ and models/ (default: two up)"
    )
    fps: float | None = Field(
        None, gt=0, le=1000, description="resample to this rate; null keeps DexYCB's 25 fps"
    )


def _yaml(path: Path, entry_id: str, what: str) -> dict:
    require_file(path, entry_id, what)
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise SourceError(f"entry {entry_id!r}: {what} {path} is not valid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise SourceError(f"entry {entry_id!r}: {what} {path} must be a mapping")
    return data


def _key(data: dict, key: str, path: Path, entry_id: str) -> Any:
    if key not in data:
        raise SourceError(f"entry {entry_id!r}: {path} lacks key {key!r}")
    return data[key]


def _int(data: dict, key: str, path: Path, entry_id: str, low: int, high: int) -> int:
    value = _key(data, key, path, entry_id)
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise SourceError(
            f"entry {entry_id!r}: {path} key {key!r} must be an integer in [{low}, {high}], "
            f"got {value!r:.40}"
        )
    return value


def _list(data: dict, key: str, path: Path, entry_id: str, item: type | tuple[type, ...]) -> list:
    value = _key(data, key, path, entry_id)
    if not isinstance(value, list) or not all(
        isinstance(v, item) and not isinstance(v, bool) for v in value
    ):
        names = item.__name__ if isinstance(item, type) else " or ".join(t.__name__ for t in item)
        raise SourceError(
            f"entry {entry_id!r}: {path} key {key!r} must be a list of {names}, got {value!r:.60}"
        )
    return value


def _rigid_3x4(values: Any, path: Path, name: str, entry_id: str) -> RigidTransform:
    try:
        flat = np.asarray(values, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise SourceError(f"entry {entry_id!r}: {path} {name} must be 12 numbers ({exc})") from exc
    m = numeric_array(flat, (12,), entry_id, f"{path} {name}")
    tf = RigidTransform.from_matrix(m.reshape(3, 4))
    if not is_rotation(tf.rot):
        raise SourceError(f"entry {entry_id!r}: {path} {name} is not a rigid transform")
    return tf


def camera_to_table(
    root: Path, meta: dict, meta_path: Path, serial: str | None, entry_id: str
) -> tuple[str, RigidTransform]:
    """The camera serial used and its camera -> table (apriltag) transform."""
    extr_path = (
        root
        / "calibration"
        / f"extrinsics_{_key(meta, 'extrinsics', meta_path, entry_id)}"
        / "extrinsics.yml"
    )
    extr = _yaml(extr_path, entry_id, "DexYCB extrinsics file")
    table = _key(extr, "extrinsics", extr_path, entry_id)
    if not isinstance(table, dict):
        raise SourceError(f"entry {entry_id!r}: {extr_path} key 'extrinsics' must be a mapping")
    serial = str(serial if serial is not None else _key(extr, "master", extr_path, entry_id))
    serials = (
        [str(s) for s in _list(meta, "serials", meta_path, entry_id, (str, int))]
        if "serials" in meta
        else []
    )
    if serials and serial not in serials:
        raise SourceError(
            f"entry {entry_id!r}: field 'source.camera' = {serial!r} is not a camera of this sequence; "
            f"valid: {', '.join(serials)}"
        )
    cam_to_master = _rigid_3x4(
        _key(table, serial, extr_path, entry_id), extr_path, f"extrinsics[{serial}]", entry_id
    )
    tag_in_master = _rigid_3x4(
        _key(table, "apriltag", extr_path, entry_id), extr_path, "extrinsics[apriltag]", entry_id
    )
    return serial, tag_in_master.inverse() @ cam_to_master


def _label_arrays(path: Path) -> tuple[np.ndarray, np.ndarray]:
    with np.load(path, allow_pickle=False) as lab:
        return np.asarray(lab["joint_3d"], dtype=np.float64), np.asarray(
            lab["pose_y"], dtype=np.float64
        )


def load(source: DexYCBInput, entry_id: str) -> Demonstration:
    seq = require_dir(source.path, entry_id, "DexYCB sequence folder")
    meta_path = seq / "meta.yml"
    meta = _yaml(meta_path, entry_id, "DexYCB meta file")
    root = resolve_aux(source.dexycb_root, seq) if source.dexycb_root else seq.resolve().parents[1]
    sides = _list(meta, "mano_sides", meta_path, entry_id, str)
    if not sides or sides[0] != "right":
        raise SourceError(
            f"entry {entry_id!r}: DexYCB sequence {seq} is a {sides} hand sequence; "
            "only right-hand sequences are supported (the robot hands are right hands)"
        )
    ycb_ids = _list(meta, "ycb_ids", meta_path, entry_id, int)
    grasp_ind = _int(meta, "ycb_grasp_ind", meta_path, entry_id, 0, 1000)
    if not 0 <= grasp_ind < len(ycb_ids):
        raise SourceError(
            f"entry {entry_id!r}: {meta_path}: ycb_grasp_ind {grasp_ind} is outside ycb_ids {ycb_ids}"
        )
    ycb_id = ycb_ids[grasp_ind]
    if ycb_id not in YCB_CLASSES:
        raise SourceError(
            f"entry {entry_id!r}: {meta_path}: YCB id {ycb_id} is not one of DexYCB's 1..21"
        )
    num_frames = _int(meta, "num_frames", meta_path, entry_id, 1, 1_000_000)
    serial, cam_to_table = camera_to_table(root, meta, meta_path, source.camera, entry_id)
    cam_dir = require_dir(seq / serial, entry_id, "DexYCB camera folder")

    joints_cam = np.zeros((num_frames, 21, 3))
    obj_rot_cam = np.zeros((num_frames, 3, 3))
    obj_pos_cam = np.zeros((num_frames, 3))
    has_hand = np.zeros(num_frames, dtype=bool)
    for f in range(num_frames):
        lp = cam_dir / f"labels_{f:06d}.npz"
        j3d, pose_y = read_checked(
            lp, entry_id, "DexYCB label file (joint_3d, pose_y)", _label_arrays
        )
        j3d = check_shape(j3d, (1, 21, 3), entry_id, f"{lp} joint_3d")[0]
        pose_y = check_shape(pose_y, (len(ycb_ids), 3, 4), entry_id, f"{lp} pose_y")[grasp_ind]
        if not is_rotation(pose_y[:, :3]):
            raise SourceError(f"entry {entry_id!r}: {lp} pose_y[{grasp_ind}] is not a rigid pose")
        has_hand[f] = not np.all(j3d == -1.0)
        joints_cam[f], obj_rot_cam[f], obj_pos_cam[f] = j3d, pose_y[:, :3], pose_y[:, 3]
    if not has_hand.any():
        raise SourceError(
            f"entry {entry_id!r}: DexYCB sequence {seq} camera {serial}: no frame has a hand (joint_3d all -1)"
        )
    first, last = int(np.argmax(has_hand)), int(num_frames - 1 - np.argmax(has_hand[::-1]))
    sl = slice(first, last + 1)
    valid = has_hand[sl]
    joints = fill_gaps(joints_cam[sl], valid)

    mesh_path = root / "models" / YCB_CLASSES[ycb_id] / "textured_simple.obj"
    mesh = load_mesh_checked(mesh_path, entry_id)
    return build_demonstration(
        entry_id=entry_id,
        fps=FPS_DEXYCB,
        joints21_world=cam_to_table.points(joints),
        obj_pos_world=cam_to_table.points(obj_pos_cam[sl]),
        obj_quat_wxyz=mats_to_quat_wxyz(cam_to_table.rotations(obj_rot_cam[sl])),
        mesh_path=mesh_path,
        mesh=mesh,
        source_kind=SOURCE_KIND,
        source_id=f"{seq.parent.name}/{seq.name}/{serial}",
        licence=LICENCE,
        object_name=YCB_CLASSES[ycb_id],
        task=f"grasp {YCB_CLASSES[ycb_id][4:].replace('_', ' ')}",
        fps_out=source.fps,
        extra={
            "camera": serial,
            "frames_in_sequence": num_frames,
            "first_frame": first,
            "last_frame": last,
            "hand_frames_interpolated": int((~valid).sum()),
            "ycb_id": ycb_id,
            "camera_to_table": cam_to_table.as_list(),
            "table_frame": "apriltag (extrinsics.yml)",
        },
    )


__all__ = [
    "DexYCBInput",
    "load",
    "camera_to_table",
    "YCB_CLASSES",
    "SOURCE_KIND",
    "LICENCE",
    "FPS_DEXYCB",
]
