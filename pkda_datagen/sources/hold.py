"""Source ``hold``: a HOLD reconstruction result folder ``code/logs/<exp_id>`` (FORMATS.md section 4).

Manifest entry::

    source:
      kind: hold
      path: /work/hold/code/logs/5c224a94f
      mano_model: /data/mano_v1_2/models      # or env PKDA_MANO_DIR
      source_fps: 15                          # rate of the frames HOLD was run on
      table_plane: [0.0, -0.8, -0.6, 0.45]    # optional, camera frame; default: from the object's rest

Conventions (HOLD's ``code/src/utils/io/ours.py`` ``load_data`` and the servers it calls):

- **Files.** ``<path>/checkpoints/last.ckpt`` (PyTorch Lightning; ``state_dict``
  keys ``model.nodes.{right,object}.params.*.weight``, one row per frame, and the
  object model buffers ``model.nodes.object.server.object_model.{v3d_cano,
  denorm_mat, obj_scale}``), the last ``<path>/misc/<step>.npy`` (``img_paths``,
  ``K``, ``scale``, ``object_cano`` / ``mesh_c_o`` trimesh), the last
  ``<path>/mesh_cano/mesh_cano_object_step_*.obj`` (faces when misc holds no
  mesh), and ``<code>/data/<seq>/build/data.npy`` (``normalize_shift``; ``seq``
  from ``img_paths[0].split('/')[2]``; field ``build_data`` overrides the path).
  The checkpoint is read with ``torch.load(weights_only=True)``; a checkpoint
  holding other Python objects needs ``trust_checkpoint: true``.
- **Hand** = smplx MANO with ``flat_hand_mean=False`` (``pose + hands_mean``),
  full 45-D pose, ``betas`` (1, 10), ``transl`` as smplx.
- **Object** vertices in HOLD's deform space: ``s [R|t] o D v_cano`` (``s`` scene
  scale, ``o`` obj_scale, ``D`` denorm_mat).  The mesh written for the pipeline
  is ``o D v_cano`` (its own body frame, metres as anchored by MANO).
- **Camera frame.** ``map_deform2eval``: ``p_c = C p_d / s + n'`` with
  ``C = diag(1, -1, -1)`` and ``n'`` = ``normalize_shift`` with x negated; the
  scene scale cancels, so hand points are ``C (MANO + transl) + n'`` and the
  object pose is ``R_c = C R``, ``t_c = C t + n'``.  OpenCV camera axes.
- **Table frame** from ``table_plane`` (camera frame, normal up) or estimated
  from the object's rest pose at frame 0 (up hint -y, a camera held upright).
- **Collision.** ``object_collision_meshes`` stays empty, so the pipeline runs
  coacd on the reconstructed mesh; ``extra['lower_com_m_hint']`` (a quarter of
  the object's height at rest) is the suggested ``object.lower_com_m`` (the
  paper lowers the COM of reconstructed meshes for stability).
- **Rate.** HOLD runs on every 2nd frame of a 30 fps video by default
  (``init_dataset.py --skip_every 2``): ``source_fps`` defaults to 15.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from pkda_datagen.bounded import PlaneCoefficient, UpComponent
from pkda_datagen.demo import Demonstration
from pkda_datagen.errors import SourceError
from pkda_datagen.poses import mats_to_quat_wxyz, rotvec_to_mat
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
    RigidTransform,
    table_frame_from_object_rest,
    table_frame_from_plane,
)

if TYPE_CHECKING:  # imported where used: the manifest imports the sources for their settings
    import trimesh

SOURCE_KIND = "hold"
LICENCE = "HOLD reconstruction of the user's own video (HOLD code MIT) posed with the MANO model (MPI non-commercial licence)"
C_FLIP = np.diag([1.0, -1.0, -1.0])
_OBJ = "model.nodes.object.server.object_model."


class HoldInput(BaseModel):
    """Manifest input of kind ``hold``: one HOLD result folder ``logs/<exp_id>``."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["hold"]
    path: Path = Field(description="HOLD result folder code/logs/<exp_id>")
    checkpoint: Path | None = Field(
        default=None, description="default: <path>/checkpoints/last.ckpt"
    )
    build_data: Path | None = Field(
        default=None, description="default: <code>/data/<seq>/build/data.npy"
    )
    mano_model: Path | None = Field(
        default=None, description="MANO_RIGHT.pkl or its folder (default: $PKDA_MANO_DIR)"
    )
    source_fps: float = Field(
        default=15.0, gt=0, le=1000, description="frame rate of the images HOLD reconstructed"
    )
    fps: float | None = Field(
        default=None, gt=0, le=1000, description="resample to this rate; null keeps source_fps"
    )
    table_plane: (
        tuple[PlaneCoefficient, PlaneCoefficient, PlaneCoefficient, PlaneCoefficient] | None
    ) = Field(
        default=None,
        description="table plane a x + b y + c z + d = 0 in the camera frame, normal up",
    )
    up_hint: tuple[UpComponent, UpComponent, UpComponent] = Field(
        default=(0.0, -1.0, 0.0), description="rough up direction, camera frame"
    )
    trust_checkpoint: bool = Field(
        default=False, description="allow full unpickling of a checkpoint with Python objects"
    )


@dataclass(frozen=True)
class HoldResult:
    """A HOLD reconstruction in the (OpenCV) camera frame."""

    joints21_cam: np.ndarray  # (T, 21, 3)
    obj_rot_cam: np.ndarray  # (T, 3, 3)
    obj_pos_cam: np.ndarray  # (T, 3)
    mesh_vertices: np.ndarray  # (V, 3) object body frame
    mesh_faces: np.ndarray  # (F, 3)
    seq_name: str
    K: np.ndarray  # (3, 3)
    files: dict


def _ckpt_state(path: Path, trust: bool, entry_id: str) -> dict:
    import pickle

    import torch

    try:
        data = torch.load(str(path), map_location="cpu", weights_only=not trust)
    except pickle.UnpicklingError as exc:
        raise SourceError(
            f"entry {entry_id!r}: HOLD checkpoint {path} holds Python objects beyond tensors; if you "
            f"trust the file set 'trust_checkpoint: true' ({str(exc).splitlines()[0]})"
        ) from exc
    except (
        Exception
    ) as exc:  # torch raises assorted types on a damaged file (see sources.common.read_checked)
        raise SourceError(
            f"entry {entry_id!r}: HOLD checkpoint {path} could not be read: "
            f"{type(exc).__name__}: {str(exc)[:300]}"
        ) from exc
    state = data.get("state_dict") if isinstance(data, dict) else None
    if not isinstance(state, dict):
        raise SourceError(f"entry {entry_id!r}: HOLD checkpoint {path} has no 'state_dict'")
    return {
        k: v.detach().cpu().numpy().astype(np.float64) if hasattr(v, "detach") else v
        for k, v in state.items()
    }


def _sd(state: dict, key: str, shape: tuple, path: Path, entry_id: str) -> np.ndarray:
    if key not in state:
        raise SourceError(f"entry {entry_id!r}: HOLD checkpoint {path} lacks {key!r}")
    return numeric_array(state[key], shape, entry_id, f"HOLD checkpoint {path.name} {key}")


def _last(folder: Path, pattern: str, entry_id: str, what: str) -> Path:
    def step(p: Path) -> int:
        m = re.findall(r"\d+", p.stem)
        return int(m[-1]) if m else -1

    files = sorted(folder.glob(pattern), key=step)
    if not files:
        raise SourceError(f"entry {entry_id!r}: no {what} ({folder / pattern})")
    return files[-1]


def read_hold(source: HoldInput, entry_id: str, with_hand: bool = True) -> HoldResult:
    """Read a HOLD result folder into camera-frame hand joints and object poses.

    ``with_hand=False`` reads only the object (no MANO needed; ``joints21_cam`` is then empty).
    """
    run = require_dir(source.path, entry_id, "HOLD result folder")
    ckpt = resolve_aux(source.checkpoint, run) or run / "checkpoints" / "last.ckpt"
    require_file(ckpt, entry_id, "HOLD checkpoint")
    state = _ckpt_state(ckpt, source.trust_checkpoint, entry_id)
    misc_path = _last(
        require_dir(run / "misc", entry_id, "HOLD misc folder"), "*.npy", entry_id, "HOLD misc file"
    )
    misc = read_checked(
        misc_path, entry_id, "HOLD misc file", lambda p: np.load(p, allow_pickle=True).item()
    )
    img_paths = misc.get("img_paths") if isinstance(misc, dict) else None
    if (
        not isinstance(img_paths, (list, tuple, np.ndarray))
        or len(img_paths) == 0
        or not isinstance(img_paths[0], str)
    ):
        raise SourceError(
            f"entry {entry_id!r}: HOLD misc file {misc_path} lacks 'img_paths', a list of image paths"
        )
    parts = img_paths[0].split("/")
    if len(parts) < 3:
        raise SourceError(
            f"entry {entry_id!r}: HOLD misc file {misc_path}: img_paths[0] = {img_paths[0]!r} "
            "is not ./data/<seq>/..."
        )
    seq = parts[2]
    build = (
        resolve_aux(source.build_data, run)
        or run.resolve().parents[1] / "data" / seq / "build" / "data.npy"
    )
    dataset = read_checked(
        build,
        entry_id,
        "HOLD build data (set 'build_data')",
        lambda p: np.load(p, allow_pickle=True).item(),
    )
    if not isinstance(dataset, dict) or "normalize_shift" not in dataset:
        raise SourceError(f"entry {entry_id!r}: HOLD build data {build} lacks 'normalize_shift'")
    shift = numeric_array(
        np.asarray(dataset["normalize_shift"], dtype=object).reshape(-1),
        (3,),
        entry_id,
        f"{build} normalize_shift",
    )
    shift = shift * np.array([-1.0, 1.0, 1.0])

    o_go = _sd(state, "model.nodes.object.params.global_orient.weight", (None, 3), ckpt, entry_id)
    T = o_go.shape[0]
    if T < 2:
        raise SourceError(
            f"entry {entry_id!r}: HOLD checkpoint {ckpt} holds {T} frame(s); at least 2 are needed"
        )
    files = {"checkpoint": str(ckpt), "misc": str(misc_path), "build_data": str(build)}
    joints_cam = np.zeros((0, 21, 3))
    if with_hand:
        pre = "model.nodes.right.params."
        go = _sd(state, pre + "global_orient.weight", (T, 3), ckpt, entry_id)
        pose = _sd(state, pre + "pose.weight", (T, 45), ckpt, entry_id)
        transl = _sd(state, pre + "transl.weight", (T, 3), ckpt, entry_id)
        betas = _sd(state, pre + "betas.weight", (1, 10), ckpt, entry_id)[0]
        model = mano.load_mano(resolve_aux(source.mano_model, run), "right", entry_id)
        hand = mano.forward(
            model,
            go,
            mano.finger_pose_axis_angle(model, pose, flat_hand_mean=False),
            betas=betas,
            transl=transl,
        )
        joints_cam = hand.joints21 @ C_FLIP.T + shift
        files["mano_model"] = str(model.path)
    o_t = _sd(state, "model.nodes.object.params.transl.weight", (T, 3), ckpt, entry_id)
    mesh_obj = misc.get("mesh_c_o", misc.get("object_cano"))
    import trimesh  # already loaded when the pickled misc held trimesh objects

    if isinstance(mesh_obj, trimesh.Trimesh):
        faces, mesh_file = np.asarray(mesh_obj.faces), f"{misc_path}:object_cano"
        cano_default = np.asarray(mesh_obj.vertices, dtype=np.float64)
    else:
        mesh_path = _last(
            require_dir(run / "mesh_cano", entry_id, "HOLD mesh_cano folder"),
            "mesh_cano_object_step_*.obj",
            entry_id,
            "HOLD canonical object mesh",
        )
        m = load_mesh_checked(mesh_path, entry_id)
        faces, mesh_file, cano_default = (
            np.asarray(m.faces),
            str(mesh_path),
            np.asarray(m.vertices, dtype=np.float64),
        )
    cano = (
        _sd(state, _OBJ + "v3d_cano", (None, 3), ckpt, entry_id)
        if _OBJ + "v3d_cano" in state
        else cano_default
    )
    faces = check_shape(faces, (None, 3), entry_id, f"HOLD object mesh {mesh_file} faces")
    if faces.size == 0 or faces.dtype.kind not in "iu" or faces.min() < 0:
        raise SourceError(
            f"entry {entry_id!r}: HOLD object mesh {mesh_file} has no faces or faces that are not "
            "vertex indices"
        )
    if faces.max() >= cano.shape[0]:
        raise SourceError(
            f"entry {entry_id!r}: HOLD object mesh {mesh_file} faces index {faces.max()} but "
            f"v3d_cano has {cano.shape[0]} vertices"
        )
    if _OBJ + "denorm_mat" in state:
        denorm = _sd(state, _OBJ + "denorm_mat", (4, 4), ckpt, entry_id)
    elif _OBJ + "norm_mat" in state:
        denorm = np.linalg.inv(_sd(state, _OBJ + "norm_mat", (4, 4), ckpt, entry_id))
    else:
        raise SourceError(
            f"entry {entry_id!r}: HOLD checkpoint {ckpt} lacks {_OBJ}denorm_mat / norm_mat"
        )
    obj_scale = 1.0
    if _OBJ + "obj_scale" in state:
        scale = numeric_array(
            np.asarray(state[_OBJ + "obj_scale"], dtype=object).reshape(-1),
            (None,),
            entry_id,
            f"HOLD checkpoint {ckpt.name} {_OBJ}obj_scale",
        )
        if scale.shape != (1,) or not scale[0] > 0:
            raise SourceError(
                f"entry {entry_id!r}: HOLD checkpoint {ckpt.name} {_OBJ}obj_scale must be one positive "
                f"number, got {scale.tolist()[:4]}"
            )
        obj_scale = float(scale[0])
    homog = np.concatenate([cano, np.ones((cano.shape[0], 1))], axis=1) @ denorm.T
    verts = obj_scale * homog[:, :3] / homog[:, 3:4]
    K = numeric_array(
        misc.get("K", np.eye(4)), (4, 4), entry_id, f"HOLD misc file {misc_path.name} K"
    )[:3, :3]
    return HoldResult(
        joints21_cam=joints_cam,
        obj_rot_cam=np.einsum("ij,tjk->tik", C_FLIP, rotvec_to_mat(o_go)),
        obj_pos_cam=o_t @ C_FLIP.T + shift,
        mesh_vertices=verts,
        mesh_faces=faces,
        seq_name=seq,
        K=K,
        files={**files, "mesh": mesh_file},
    )


def to_table_frame(
    mesh: trimesh.Trimesh,
    obj_rot_cam: np.ndarray,
    obj_pos_cam: np.ndarray,
    table_plane: Any,
    up_hint: Any,
    entry_id: str,
) -> tuple[RigidTransform, dict]:
    """Camera -> table transform from a given plane or the object's rest pose at frame 0 (x = camera x)."""
    if table_plane is not None:
        return (
            table_frame_from_plane(table_plane, obj_pos_cam[0], (1.0, 0.0, 0.0), entry_id),
            {"table_from": "table_plane", "table_plane": list(table_plane)},
        )
    return table_frame_from_object_rest(
        mesh, obj_rot_cam[0], obj_pos_cam[0], up_hint, (1.0, 0.0, 0.0), entry_id
    )


def com_lowering_hint(mesh: trimesh.Trimesh, rot_table: np.ndarray) -> float:
    """A quarter of the object's height at rest (metres): the suggested ``object.lower_com_m``."""
    z = (mesh.vertices @ rot_table.T)[:, 2]
    return round(0.25 * float(z.max() - z.min()), 4)


def load(source: HoldInput, entry_id: str) -> Demonstration:
    res = read_hold(source, entry_id)
    mesh_path = cached_mesh(
        res.mesh_vertices, res.mesh_faces, f"hold_{re.sub(r'[^A-Za-z0-9_-]', '_', res.seq_name)}"
    )
    mesh = load_mesh_checked(mesh_path, entry_id)
    to_table, table_info = to_table_frame(
        mesh, res.obj_rot_cam, res.obj_pos_cam, source.table_plane, source.up_hint, entry_id
    )
    rot_table = to_table.rotations(res.obj_rot_cam)
    return build_demonstration(
        entry_id=entry_id,
        fps=source.source_fps,
        joints21_world=to_table.points(res.joints21_cam),
        obj_pos_world=to_table.points(res.obj_pos_cam),
        obj_quat_wxyz=mats_to_quat_wxyz(rot_table),
        mesh_path=mesh_path,
        mesh=mesh,
        source_kind=SOURCE_KIND,
        source_id=f"{res.seq_name}/{source.path.name}",
        licence=LICENCE,
        object_name=res.seq_name,
        task=res.seq_name.replace("_", " "),
        fps_out=source.fps,
        collision_meshes=(),
        extra={
            **res.files,
            "camera_to_table": to_table.as_list(),
            "K": res.K.round(4).tolist(),
            "lower_com_m_hint": com_lowering_hint(mesh, rot_table[0]),
            "collision": "none shipped: the pipeline decomposes the reconstructed mesh with coacd",
            **table_info,
        },
    )


__all__ = [
    "HoldInput",
    "HoldResult",
    "read_hold",
    "load",
    "to_table_frame",
    "com_lowering_hint",
    "SOURCE_KIND",
    "LICENCE",
]
