"""Source ``grab``: a native GRAB sequence ``grab/s<N>/<object>_<intent>[_k].npz`` (FORMATS.md section 1).

Manifest entry::

    source:
      kind: grab
      path: /data/GRAB/grab/s1/mug_pass_1.npz
      mano_model: /data/mano_v1_2/models      # or env PKDA_MANO_DIR
      fps: 30                                 # null keeps GRAB's 120 fps

Conventions:

- **Reading.** ``np.load(allow_pickle=True)``; every top-level key is a pickled
  object (``npz[k].item()``).  Used: ``framerate`` (120), ``sbj_id``, ``obj_name``,
  ``motion_intent``, ``n_comps``, ``rhand {params, vtemp}``,
  ``object {params, object_mesh}``, ``table {params, table_mesh}`` (optional).
- **Assets.** ``vtemp``, ``object_mesh`` and ``table_mesh`` are relative to the
  folder *above* ``grab/`` (GRAB's ``os.path.join(grab_path, '..', p)``), i.e.
  ``path.parents[2]``; field ``assets_root`` overrides it.  Meshes are metres.
- **Right hand** through MANO (:mod:`pkda_datagen.sources.mano`): ``fullpose``
  (T, 45) axis-angle with ``flat_hand_mean=True`` when present, else ``hand_pose``
  (T, n_comps) PCA, also flat; ``global_orient`` = wrist rotation; ``transl`` as
  smplx; the subject's personalised template ``vtemp`` (``sN_rhand.ply``, 778
  vertices) replaces MANO's ``v_template`` with betas 0, as GRAB's own
  ``save_grab_vertices.py`` does (``use_subject_template: false`` uses the mean hand).
- **Object rotation trap.** GRAB poses the object as ``v @ R + transl`` with
  ``R = rodrigues(global_orient)`` (row vectors), so the world rotation of the mesh
  frame is **R transposed**.  The table uses the same convention.
- **World.** GRAB's world is z-up metres; the table top is moved to z = 0: its
  height is the highest point of the posed table mesh at frame 0, or, without the
  table mesh, the lowest point of the object at frame 0 (it starts on the table).
  Recorded in ``extra['table_top_from']`` and ``extra['table_top_z_grab_m']``.
- **Rate.** GRAB is 120 fps; by default resampled to ``fps: 30`` (linear points,
  slerp rotations) — 120 fps quadruples retargeting work for no information at
  human hand speeds; ``fps: null`` keeps 120.
- **Contacts** as every source (:func:`pkda_datagen.sources.common.build_demonstration`);
  GRAB's own per-vertex contact labels are not used.
"""

from __future__ import annotations

import pickle
import zipfile
from pathlib import Path
from typing import Any, Literal, cast

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from pkda_datagen.demo import Demonstration
from pkda_datagen.errors import SourceError
from pkda_datagen.poses import mats_to_quat_wxyz, rotvec_to_mat
from pkda_datagen.sources import mano
from pkda_datagen.sources.common import (
    build_demonstration,
    load_mesh_checked,
    numeric_array,
    resolve_aux,
)

SOURCE_KIND = "grab"
FPS_GRAB = 120.0
LICENCE = (
    "GRAB (MPI non-commercial research licence, no redistribution; object meshes from ContactDB) "
    "posed with the MANO model (MPI non-commercial licence) — derived data is for non-commercial research only"
)


class GrabInput(BaseModel):
    """Manifest input of kind ``grab``: one GRAB sequence file."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["grab"]
    path: Path = Field(description="GRAB sequence, e.g. .../grab/s1/mug_pass_1.npz")
    assets_root: Path | None = Field(
        None, description="folder holding tools/ (default: the folder above grab/)"
    )
    mano_model: Path | None = Field(
        None, description="MANO_RIGHT.pkl or its folder (default: $PKDA_MANO_DIR)"
    )
    fps: float | None = Field(
        30.0, gt=0, le=1000, description="resample to this rate; null keeps GRAB's 120 fps"
    )
    use_subject_template: bool = Field(
        True, description="pose the subject's own hand template (vtemp)"
    )


def _item(npz: Any, key: str, path: Path, entry_id: str) -> Any:
    if key not in npz.files:
        raise SourceError(
            f"entry {entry_id!r}: GRAB file {path} lacks key {key!r} (keys: {sorted(npz.files)})"
        )
    value = npz[key]
    return value.item() if value.dtype == object and value.ndim == 0 else value


def _params(block: Any, name: str, path: Path, entry_id: str) -> dict:
    if not isinstance(block, dict) or not isinstance(block.get("params"), dict):
        raise SourceError(
            f"entry {entry_id!r}: GRAB file {path}: key {name!r} must be a dict with a 'params' dict"
        )
    return block["params"]


def _param(
    params: dict, key: str, shape: tuple, path: Path, entry_id: str, block: str
) -> np.ndarray:
    if key not in params:
        raise SourceError(f"entry {entry_id!r}: GRAB file {path}: {block}.params lacks {key!r}")
    return numeric_array(params[key], shape, entry_id, f"GRAB {path.name} {block}.params.{key}")


def _ply_vertices(path: Path, entry_id: str) -> np.ndarray:
    import trimesh

    try:
        # force="mesh" always gives a Trimesh
        mesh = cast(trimesh.Trimesh, trimesh.load(str(path), force="mesh", process=False))
    except Exception as exc:  # trimesh raises many types on corrupt files
        raise SourceError(f"entry {entry_id!r}: mesh {path} could not be read: {exc}") from exc
    return np.asarray(mesh.vertices, dtype=np.float64)


def _framerate(value, path: Path, entry_id: str) -> float:
    """The sequence's ``framerate`` as a positive number of frames per second."""
    try:
        fps = float(value)
    except (TypeError, ValueError):
        fps = float("nan")
    if not (np.isfinite(fps) and fps > 0):
        raise SourceError(
            f"entry {entry_id!r}: GRAB file {path}: 'framerate' must be a positive number, "
            f"got {value!r:.40}"
        )
    return fps


def grab_object_pose(
    global_orient: np.ndarray, transl: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """World rotation (T, 3, 3) and position (T, 3) of a GRAB object's mesh frame: Rᵀ and transl."""
    rot = rotvec_to_mat(global_orient)
    return np.swapaxes(rot, -1, -2), np.asarray(transl, dtype=np.float64)


def load(source: GrabInput, entry_id: str) -> Demonstration:
    path = source.path
    if not path.is_file():
        raise SourceError(f"entry {entry_id!r}: GRAB sequence file {path} does not exist")
    with open(path, "rb") as f:
        if f.read(2) != b"PK":  # an .npz is a zip; never unpickle a bare file
            raise SourceError(
                f"entry {entry_id!r}: GRAB sequence file {path} is not a readable .npz (no zip header)"
            )
    try:
        npz = np.load(path, allow_pickle=True)
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, pickle.UnpicklingError) as exc:
        raise SourceError(
            f"entry {entry_id!r}: GRAB sequence file {path} is not a readable .npz: {exc}"
        ) from exc
    with npz:
        rhand = _item(npz, "rhand", path, entry_id)
        obj = _item(npz, "object", path, entry_id)
        table = _item(npz, "table", path, entry_id) if "table" in npz.files else None
        fps = (
            _framerate(_item(npz, "framerate", path, entry_id), path, entry_id)
            if "framerate" in npz.files
            else FPS_GRAB
        )
        meta = {
            k: str(_item(npz, k, path, entry_id))
            for k in ("sbj_id", "obj_name", "motion_intent", "gender")
            if k in npz.files
        }
    parents = path.resolve().parents
    root = (
        resolve_aux(source.assets_root, path.parent)
        if source.assets_root
        else parents[min(2, len(parents) - 1)]
    )

    hp = _params(rhand, "rhand", path, entry_id)
    go = _param(hp, "global_orient", (None, 3), path, entry_id, "rhand")
    T = go.shape[0]
    transl = _param(hp, "transl", (T, 3), path, entry_id, "rhand")
    if "fullpose" in hp:
        finger = _param(hp, "fullpose", (T, 45), path, entry_id, "rhand")
        pose_kind = "fullpose (45 axis-angle)"
    elif "hand_pose" in hp:
        finger = _param(hp, "hand_pose", (T, None), path, entry_id, "rhand")
        pose_kind = f"hand_pose ({finger.shape[1]} PCA)"
    else:
        raise SourceError(
            f"entry {entry_id!r}: GRAB file {path}: rhand.params has neither 'fullpose' nor 'hand_pose'"
        )
    model = mano.load_mano(resolve_aux(source.mano_model, path.parent), "right", entry_id)
    template = None
    if source.use_subject_template:
        vtemp = rhand.get("vtemp") if isinstance(rhand, dict) else None
        if not isinstance(vtemp, str):
            raise SourceError(
                f"entry {entry_id!r}: GRAB file {path}: rhand has no 'vtemp' path; "
                "set 'use_subject_template: false' to use the mean MANO hand"
            )
        tpath = root / vtemp
        if not tpath.is_file():
            raise SourceError(
                f"entry {entry_id!r}: GRAB subject hand template {tpath} does not exist "
                f"(rhand.vtemp relative to assets root {root}; set 'assets_root')"
            )
        template = _ply_vertices(tpath, entry_id)
        if template.shape != model.v_template.shape:
            raise SourceError(
                f"entry {entry_id!r}: GRAB hand template {tpath} has {template.shape[0]} vertices, "
                f"the MANO model {model.num_vertices}"
            )
    try:
        finger_aa = mano.finger_pose_axis_angle(model, finger, flat_hand_mean=True)
    except ValueError as exc:
        raise SourceError(f"entry {entry_id!r}: GRAB file {path}: rhand {exc}") from exc
    hand = mano.forward(model, go, finger_aa, betas=None, transl=transl, v_template=template)

    op = _params(obj, "object", path, entry_id)
    o_rot, o_pos = grab_object_pose(
        _param(op, "global_orient", (T, 3), path, entry_id, "object"),
        _param(op, "transl", (T, 3), path, entry_id, "object"),
    )
    mesh_rel = obj.get("object_mesh")
    if not isinstance(mesh_rel, str):
        raise SourceError(
            f"entry {entry_id!r}: GRAB file {path}: object.object_mesh must be a path string"
        )
    mesh_path = root / mesh_rel
    if not mesh_path.is_file():
        raise SourceError(
            f"entry {entry_id!r}: GRAB object mesh {mesh_path} does not exist "
            f"(object.object_mesh relative to assets root {root}; set 'assets_root')"
        )
    mesh = load_mesh_checked(mesh_path, entry_id)

    table_from, top = "object_rest", float(np.min((mesh.vertices @ o_rot[0].T + o_pos[0])[:, 2]))
    if (
        isinstance(table, dict)
        and isinstance(table.get("table_mesh"), str)
        and (root / table["table_mesh"]).is_file()
    ):
        tp = _params(table, "table", path, entry_id)
        t_go, t_tr = (
            _param(tp, k, (None, 3), path, entry_id, "table") for k in ("global_orient", "transl")
        )
        if len(t_go) == 0 or len(t_tr) == 0:
            raise SourceError(
                f"entry {entry_id!r}: GRAB file {path}: table.params global_orient and transl "
                "need at least one row"
            )
        t_rot, t_pos = grab_object_pose(t_go[:1], t_tr[:1])
        tverts = _ply_vertices(root / table["table_mesh"], entry_id)
        top, table_from = float(np.max((tverts @ t_rot[0].T + t_pos[0])[:, 2])), "table_mesh"
    shift = np.array([0.0, 0.0, -top])

    obj_name = meta.get("obj_name", path.stem.split("_")[0])
    return build_demonstration(
        entry_id=entry_id,
        fps=fps,
        joints21_world=hand.joints21 + shift,
        obj_pos_world=o_pos + shift,
        obj_quat_wxyz=mats_to_quat_wxyz(o_rot),
        mesh_path=mesh_path,
        mesh=mesh,
        source_kind=SOURCE_KIND,
        source_id=f"{meta.get('sbj_id', path.parent.name)}/{path.stem}",
        licence=LICENCE,
        object_name=obj_name,
        task=f"{obj_name} {meta.get('motion_intent', '')}".strip(),
        fps_out=source.fps,
        extra={
            "grab_file": str(path),
            "hand_pose_input": pose_kind,
            "mano_model": str(model.path),
            "subject_template": bool(template is not None),
            "table_top_from": table_from,
            "table_top_z_grab_m": round(top, 5),
            "object_rotation": "R^T of rodrigues(global_orient)",
            "fingertips": "MANO vertices 744/320/443/554/671 (smplx ids)",
            **meta,
        },
    )


__all__ = ["GrabInput", "load", "grab_object_pose", "SOURCE_KIND", "LICENCE", "FPS_GRAB"]
