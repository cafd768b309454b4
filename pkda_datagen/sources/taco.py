"""Source ``taco``: one TACO sequence (FORMATS.md section 3).

Manifest entry::

    source:
      kind: taco
      path: "/data/TACO/Hand_Poses/(stir, spoon, bowl)/20231105_019"
      mano_model: /data/mano_v1_2/models      # or env PKDA_MANO_DIR
      object: tool                            # or target

Conventions:

- **Layout.** ``<root>/Hand_Poses/<triplet>/<seq>/{right_hand.pkl,
  right_hand_shape.pkl}``, ``<root>/Object_Poses/<triplet>/<seq>/{tool,target}_<id>.npy``
  and ``<root>/Object_Models/<id>_cm.obj``; ``path`` is the Hand_Poses sequence
  folder and ``root`` defaults to ``path.parents[2]`` (field ``taco_root``).
- **Hand pickles.** ``right_hand.pkl`` = ``{frame id: {"hand_pose": (48,),
  "hand_trans": (3,)}}`` (torch tensors; keys sorted), ``right_hand_shape.pkl`` =
  ``{"hand_shape": (10,)}``.  They are read with a restricted unpickler (torch,
  numpy and containers only; tensor storages through ``torch.load(weights_only=True)``).
- **MANO decoding** as TACO's manopth: full 45 axis-angle pose, ``flat_hand_mean=True``,
  ``center_idx=0``: the posed hand is wrist-centred and then ``hand_trans`` is
  added, so ``hand_trans`` *is the wrist joint*; here ``transl = hand_trans - J0(betas)``.
- **Object.** ``<kind>_<id>.npy`` = (N, 4, 4) object -> world (``v @ R.T + t``,
  metres); the mesh ``<id>_cm.obj`` is in centimetres and is written, scaled by
  0.01, to ``$PKDA_CACHE_DIR/meshes``.  Default object: the tool.  Hand and object
  frame counts must match (the shorter is used, recorded in ``extra``).
- **World.** TACO's world axes are not documented as gravity-aligned, so the
  table frame comes from ``table_plane`` (``[a, b, c, d]`` in TACO world, normal
  up) or, by default, from the object's rest pose at frame 0
  (:func:`~pkda_datagen.sources.table_frame.table_frame_from_object_rest`, up hint
  ``up_hint``, default +z).
- **Rate.** 30 fps (README's ffmpeg ``fps=30``); ``fps`` resamples.
"""

from __future__ import annotations

import io
import pickle
import re
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from pkda_datagen.bounded import PlaneCoefficient, UpComponent
from pkda_datagen.demo import Demonstration
from pkda_datagen.errors import SourceError
from pkda_datagen.poses import mats_to_quat_wxyz
from pkda_datagen.sources import mano
from pkda_datagen.sources.common import (
    build_demonstration,
    cached_mesh,
    check_shape,
    load_mesh_checked,
    numeric_array,
    read_checked,
    require_dir,
    require_file,
    resolve_aux,
)
from pkda_datagen.sources.table_frame import (
    is_rotation,
    table_frame_from_object_rest,
    table_frame_from_plane,
)

SOURCE_KIND = "taco"
FPS_TACO = 30.0
LICENCE = "TACO (CC BY 4.0, attribution to the TACO authors) posed with the MANO model (MPI non-commercial licence)"
_ALLOWED_MODULES = ("torch", "numpy", "collections", "builtins", "copyreg", "_codecs")


def _load_storage_safely(data: bytes) -> Any:
    import torch

    return torch.load(io.BytesIO(data), weights_only=True)


class _TacoUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        if module == "torch.storage" and name == "_load_from_bytes":
            return _load_storage_safely
        if module.split(".")[0] not in _ALLOWED_MODULES:
            raise pickle.UnpicklingError(
                f"global {module}.{name} is not allowed in a TACO hand pickle"
            )
        return super().find_class(module, name)


def read_pickle(path: Path, entry_id: str) -> Any:
    def unpickle(p: Path) -> Any:
        with open(p, "rb") as f:
            return _TacoUnpickler(f).load()

    return read_checked(path, entry_id, "TACO hand file", unpickle)


def _as_numpy(value: Any) -> np.ndarray:
    """A tensor's values, or ``value`` as an (object) array; numeric checks come after."""
    if hasattr(value, "detach"):
        return value.detach().cpu().numpy()
    return np.asarray(value, dtype=object)


def _np(value: Any) -> np.ndarray:
    return np.asarray(_as_numpy(value), dtype=np.float64)


class TacoInput(BaseModel):
    """Manifest input of kind ``taco``: one Hand_Poses sequence folder."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["taco"]
    path: Path = Field(description="<root>/Hand_Poses/<triplet>/<sequence>")
    object: Literal["tool", "target"] = Field(
        "tool", description="which object of the triplet the hand manipulates"
    )
    taco_root: Path | None = Field(
        None, description="folder holding Hand_Poses/, Object_Poses/, Object_Models/"
    )
    mano_model: Path | None = Field(
        None, description="MANO_RIGHT.pkl or its folder (default: $PKDA_MANO_DIR)"
    )
    table_plane: (
        tuple[PlaneCoefficient, PlaneCoefficient, PlaneCoefficient, PlaneCoefficient] | None
    ) = Field(
        None,
        description="table plane a x + b y + c z + d = 0 in TACO world, normal up; default: from the object's rest",
    )
    up_hint: tuple[UpComponent, UpComponent, UpComponent] = Field(
        (0.0, 0.0, 1.0), description="rough up direction in TACO world"
    )
    fps: float | None = Field(
        None, gt=0, le=1000, description="resample to this rate; null keeps TACO's 30 fps"
    )


def read_hand(seq: Path, entry_id: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
    """(T, 48) pose, (T, 3) hand_trans (= wrist), (10,) betas and the sorted frame keys."""
    frames = read_pickle(seq / "right_hand.pkl", entry_id)
    if not isinstance(frames, dict) or not frames:
        raise SourceError(
            f"entry {entry_id!r}: TACO hand file {seq / 'right_hand.pkl'} must be a non-empty dict of frames"
        )
    keys = sorted(frames, key=lambda k: (len(str(k)), str(k)))
    try:
        pose = np.stack([_np(frames[k]["hand_pose"]).reshape(-1) for k in keys])
        trans = np.stack([_np(frames[k]["hand_trans"]).reshape(-1) for k in keys])
    except (KeyError, TypeError, ValueError) as exc:
        raise SourceError(
            f"entry {entry_id!r}: TACO hand file {seq / 'right_hand.pkl'}: every frame needs "
            f"'hand_pose' (48) and 'hand_trans' (3): {exc}"
        ) from exc
    check_shape(pose, (len(keys), 48), entry_id, f"{seq / 'right_hand.pkl'} hand_pose")
    check_shape(trans, (len(keys), 3), entry_id, f"{seq / 'right_hand.pkl'} hand_trans")
    shape = read_pickle(seq / "right_hand_shape.pkl", entry_id)
    if not isinstance(shape, dict) or "hand_shape" not in shape:
        raise SourceError(
            f"entry {entry_id!r}: TACO shape file {seq / 'right_hand_shape.pkl'} lacks 'hand_shape'"
        )
    betas = numeric_array(
        _as_numpy(shape["hand_shape"]).reshape(-1),
        (10,),
        entry_id,
        f"{seq / 'right_hand_shape.pkl'} hand_shape",
    )
    return pose, trans, betas, [str(k) for k in keys]


def load(source: TacoInput, entry_id: str) -> Demonstration:
    seq = require_dir(source.path, entry_id, "TACO Hand_Poses sequence folder")
    root = resolve_aux(source.taco_root, seq) if source.taco_root else seq.resolve().parents[2]
    triplet, name = seq.parent.name, seq.name
    pose, hand_trans, betas, keys = read_hand(seq, entry_id)

    obj_dir = require_dir(
        root / "Object_Poses" / triplet / name, entry_id, "TACO object pose folder"
    )
    cands = sorted(
        p
        for p in obj_dir.glob(f"{source.object}_*.npy")
        if re.fullmatch(rf"{source.object}_[^/]+\.npy", p.name)
    )
    if len(cands) != 1:
        raise SourceError(
            f"entry {entry_id!r}: TACO object pose folder {obj_dir} must hold exactly one "
            f"{source.object}_<id>.npy, found {[p.name for p in cands]}"
        )
    obj_path = cands[0]
    obj_id = obj_path.stem[len(source.object) + 1 :]
    poses = read_checked(
        obj_path, entry_id, "TACO object pose file", lambda p: np.load(p, allow_pickle=False)
    )
    poses = check_shape(
        np.asarray(poses, dtype=np.float64),
        (None, 4, 4),
        entry_id,
        f"TACO object pose file {obj_path}",
    )
    if not is_rotation(poses[:, :3, :3]):
        raise SourceError(
            f"entry {entry_id!r}: TACO object pose file {obj_path} holds non-rigid 4x4 poses"
        )
    T = min(len(keys), poses.shape[0])
    if T < 2:
        raise SourceError(
            f"entry {entry_id!r}: TACO sequence {seq} has {len(keys)} hand frame(s) and "
            f"{poses.shape[0]} object pose(s) in {obj_path.name}; at least 2 of each are needed"
        )

    model = mano.load_mano(resolve_aux(source.mano_model, seq), "right", entry_id)
    transl = hand_trans[:T] - mano.rest_wrist(model, betas)
    hand = mano.forward(
        model,
        pose[:T, :3],
        mano.finger_pose_axis_angle(model, pose[:T, 3:], flat_hand_mean=True),
        betas=betas,
        transl=transl,
    )

    mesh_cm = require_file(
        root / "Object_Models" / f"{obj_id}_cm.obj", entry_id, "TACO object model"
    )
    raw = load_mesh_checked(mesh_cm, entry_id)
    mesh_path = cached_mesh(raw.vertices * 0.01, raw.faces, f"taco_{obj_id}_m")
    mesh = load_mesh_checked(mesh_path, entry_id)

    o_rot, o_pos = poses[:T, :3, :3], poses[:T, :3, 3]
    if source.table_plane is not None:
        to_table = table_frame_from_plane(source.table_plane, o_pos[0], (1.0, 0.0, 0.0), entry_id)
        table_info = {"table_from": "table_plane", "table_plane": list(source.table_plane)}
    else:
        to_table, table_info = table_frame_from_object_rest(
            mesh, o_rot[0], o_pos[0], source.up_hint, (1.0, 0.0, 0.0), entry_id
        )
    return build_demonstration(
        entry_id=entry_id,
        fps=FPS_TACO,
        joints21_world=to_table.points(hand.joints21),
        obj_pos_world=to_table.points(o_pos),
        obj_quat_wxyz=mats_to_quat_wxyz(to_table.rotations(o_rot)),
        mesh_path=mesh_path,
        mesh=mesh,
        source_kind=SOURCE_KIND,
        source_id=f"{triplet}/{name}",
        licence=LICENCE,
        object_name=f"{source.object}_{obj_id}",
        task=triplet.strip("()").replace(",", ""),
        fps_out=source.fps,
        extra={
            "hand_frames": len(keys),
            "object_frames": int(poses.shape[0]),
            "frames_used": T,
            "object_pose_file": str(obj_path),
            "object_mesh_cm": str(mesh_cm),
            "mano_model": str(model.path),
            "world_to_table": to_table.as_list(),
            **table_info,
        },
    )


__all__ = ["TacoInput", "load", "read_hand", "read_pickle", "SOURCE_KIND", "LICENCE", "FPS_TACO"]
