"""Shared pieces of the dataset sources: paths, checked reads, meshes, resampling, contacts.

Every hand source ends in :func:`build_demonstration`, which takes 21 hand joints
in the OpenPose-like order (wrist, thumb x4, index x4, middle x4, ring x4,
little x4; FORMATS.md section 5) in the world frame and the object mesh-frame
pose, and derives the Demonstration fields the same way for all of them:

- fingertips = joints ``[4, 8, 12, 16, 20]``; wrist = joint 0;
- palm frame = :func:`pkda_datagen.palm.palm_frame` of the wrist, index MCP
  (joint 5) and ring MCP (joint 13);
- contacts as the reference ``grab-myodm`` source: at the grasp frame (first frame
  the object moved > 2 cm or turned > 10 deg from frame 0, else the frame of least
  summed tip-surface distance), the nearest visual-mesh surface point of each
  fingertip closer than 5 cm, in the object frame;
- optional resampling to ``fps_out`` (linear for points, slerp for the object
  rotation) *before* the derived quantities, so they stay consistent.

World = metres, z up, table top at z = 0; sources in another frame map into it first
(:mod:`pkda_datagen.sources.table_frame`).

Relative auxiliary paths of an input (meshes, track files, ``mano_model``, dataset
roots) resolve against the folder of the input's ``path`` (the manifest already
made ``path`` itself absolute against the manifest's folder): see :func:`resolve_aux`.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Sequence, TypeVar, overload

import numpy as np

from pkda_datagen.cache import cache_dir
from pkda_datagen.demo import Demonstration
from pkda_datagen.errors import DemonstrationError, SourceError
from pkda_datagen.palm import palm_frame
from pkda_datagen.poses import (
    interpolate_points,
    interpolate_pose,
    mats_to_quat_wxyz,
    quat_wxyz_to_mat,
)
from pkda_datagen.sources.quality import CONTACT_THRESHOLD_M, moving_mask
from pkda_datagen.sources.quality import grasp_contacts as grasp_contacts_when_moving

if TYPE_CHECKING:  # imported where used: the manifest imports the sources for their settings
    import trimesh

_Read = TypeVar("_Read")
TIPS_21 = (4, 8, 12, 16, 20)
MCPS_21 = (5, 9, 13, 17)


# ----------------------------------------------------------------------------- paths


def base_folder(path: Path) -> Path:
    """The folder relative auxiliary paths resolve against: ``path`` if a folder, else its parent."""
    return path if path.is_dir() else path.parent


@overload
def resolve_aux(value: None, base: Path) -> None: ...
@overload
def resolve_aux(value: Path | str, base: Path) -> Path: ...
@overload
def resolve_aux(value: Path | str | None, base: Path) -> Path | None: ...


def resolve_aux(value: Path | str | None, base: Path) -> Path | None:
    """``~`` expanded; relative paths joined to ``base`` (see the module docstring)."""
    if value is None:
        return None
    p = Path(os.path.expanduser(str(value)))
    return p if p.is_absolute() else base / p


def _exists(check, path: Path) -> bool:
    try:
        return bool(check(path))
    except (OSError, ValueError):  # a name too long for the filesystem, an embedded NUL
        return False


def require_file(path: Path, entry_id: str, what: str) -> Path:
    if not _exists(Path.is_file, path):
        raise SourceError(f"entry {entry_id!r}: {what} {str(path)[:300]} does not exist")
    return path


def require_dir(path: Path, entry_id: str, what: str) -> Path:
    if not _exists(Path.is_dir, path):
        raise SourceError(
            f"entry {entry_id!r}: {what} {str(path)[:300]} does not exist or is not a folder"
        )
    return path


def read_checked(path: Path, entry_id: str, what: str, read: Callable[[Path], _Read]) -> _Read:
    """``read(path)`` for an existing file; any error of a broken file becomes a SourceError naming both.

    ``read`` should only parse (``np.load``, ``pickle.load``, ``torch.load`` and picking
    members): checks of what it returns belong after it, with their own messages.  Every
    exception is caught because the parsers raise many unrelated types on a damaged file
    (``EOFError``, ``SyntaxError`` from numpy's header parser, ``AssertionError`` from torch,
    ``zipfile.BadZipFile``, ...); the message keeps the type and the cause stays chained.
    """
    require_file(path, entry_id, what)
    try:
        return read(path)
    except Exception as exc:  # numpy, pickle, zipfile, torch raise a dozen types on cut or foreign files (tools/fuzz.py)
        raise SourceError(
            f"entry {entry_id!r}: {what} {path} could not be read: "
            f"{type(exc).__name__}: {str(exc)[:300]}"
        ) from exc


def check_shape(
    arr: np.ndarray, shape: Sequence[int | None], entry_id: str, what: str
) -> np.ndarray:
    """Raise a SourceError naming ``what`` unless ``arr`` has ``shape`` (None = any length)."""
    arr = np.asarray(arr)
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise SourceError(f"entry {entry_id!r}: {what} must have shape {want}, got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.number):
        raise SourceError(f"entry {entry_id!r}: {what} must be numeric, got dtype {arr.dtype}")
    return arr


def numeric_array(value, shape: Sequence[int | None], entry_id: str, what: str) -> np.ndarray:
    """``value`` as a finite float64 array of ``shape``; a SourceError naming ``what`` otherwise."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise SourceError(f"entry {entry_id!r}: {what} must be a numeric array ({exc})") from exc
    arr = check_shape(arr, shape, entry_id, what)
    if not np.all(np.isfinite(arr)):
        raise SourceError(f"entry {entry_id!r}: {what} holds NaN or infinite values")
    return arr


# ----------------------------------------------------------------------------- rotations


# ----------------------------------------------------------------------------- table frames


# ----------------------------------------------------------------------------- meshes


def load_mesh_checked(path: Path, entry_id: str) -> trimesh.Trimesh:
    import trimesh

    require_file(path, entry_id, "object mesh")
    try:
        mesh = trimesh.load(str(path), force="mesh", process=True)
    except Exception as exc:  # trimesh raises many types on corrupt files
        raise SourceError(
            f"entry {entry_id!r}: object mesh {path} could not be read: {exc}"
        ) from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise SourceError(f"entry {entry_id!r}: object mesh {path} holds no triangles")
    return mesh


def cached_mesh(vertices: np.ndarray, faces: np.ndarray, tag: str) -> Path:
    """Write a mesh (metres, its own body frame) under ``$PKDA_CACHE_DIR/meshes`` keyed by content."""
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    key = hashlib.sha256(v.tobytes() + f.tobytes()).hexdigest()[:16]
    out = cache_dir() / "meshes" / f"{tag}_{key}.obj"
    if not out.is_file():
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(out.name + f".tmp{os.getpid()}.obj")
        import trimesh

        trimesh.Trimesh(v, f, process=False).export(str(tmp))
        os.replace(tmp, out)
    return out


# ----------------------------------------------------------------------------- resampling


def resample(
    fps_in: float,
    fps_out: float,
    points: np.ndarray,
    obj_pos: np.ndarray,
    obj_quat_wxyz: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Resample (T, K, 3) points and the object pose from ``fps_in`` to ``fps_out`` over the same span
    (:func:`pkda_datagen.poses.interpolate_pose`)."""
    t_in = np.arange(points.shape[0]) / fps_in
    n_out = int(np.floor(t_in[-1] * fps_out + 1e-9)) + 1
    t_out = np.arange(n_out) / fps_out
    pos, quat = interpolate_pose(t_in, obj_pos, obj_quat_wxyz, t_out)
    return interpolate_points(t_in, points, t_out), pos, mats_to_quat_wxyz(quat_wxyz_to_mat(quat))


def fill_gaps(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Linearly interpolate (T, ...) ``values`` over frames where ``valid`` is False (ends held)."""
    idx = np.flatnonzero(valid)
    T = values.shape[0]
    flat = values.reshape(T, -1).astype(np.float64)
    out = np.stack(
        [np.interp(np.arange(T), idx, flat[idx, k]) for k in range(flat.shape[1])], axis=1
    )
    return out.reshape(values.shape)


# ----------------------------------------------------------------------------- contacts and the record


def grasp_contacts(
    mesh: trimesh.Trimesh,
    tips_world: np.ndarray,
    obj_pos_world: np.ndarray,
    obj_quat_wxyz: np.ndarray,
) -> tuple[int, np.ndarray, np.ndarray]:
    """Grasp frame, signed tip distances (5,) and nearest surface points (5, 3), object frame
    (the grab-myodm rule: the first frame the object moves)."""
    return grasp_contacts_when_moving(
        mesh, tips_world, obj_pos_world, obj_quat_wxyz, moving_mask(obj_pos_world, obj_quat_wxyz)
    )


def build_demonstration(
    *,
    entry_id: str,
    fps: float,
    joints21_world: np.ndarray,
    obj_pos_world: np.ndarray,
    obj_quat_wxyz: np.ndarray,
    mesh_path: Path,
    mesh: trimesh.Trimesh,
    source_kind: str,
    source_id: str,
    licence: str,
    object_name: str,
    task: str,
    extra: dict,
    fps_out: float | None = None,
    collision_meshes: Sequence[Path] = (),
) -> Demonstration:
    """The Demonstration of 21 world joints and the object pose (see the module docstring)."""
    j21 = np.asarray(joints21_world, dtype=np.float64)
    pos = np.asarray(obj_pos_world, dtype=np.float64)
    quat = np.asarray(obj_quat_wxyz, dtype=np.float64)
    extra = dict(extra)
    extra["fps_native"] = round(float(fps), 6)
    if fps_out is not None and abs(float(fps_out) - float(fps)) > 1e-9:
        if j21.shape[0] < 2:
            raise SourceError(f"entry {entry_id!r}: only {j21.shape[0]} frame(s) to resample")
        j21, pos, quat = resample(fps, float(fps_out), j21, pos, quat)
        extra["resampled_from_fps"] = round(float(fps), 6)
        fps = float(fps_out)
    if j21.shape[0] < 2:
        raise SourceError(
            f"entry {entry_id!r}: the demonstration has {j21.shape[0]} usable frame(s), at least 2 needed"
        )
    tips = j21[:, list(TIPS_21)]
    wrist = j21[:, 0]
    palm = palm_frame(wrist, j21[:, 5], j21[:, 13])
    if not np.all(np.isfinite(palm)):
        raise SourceError(
            f"entry {entry_id!r}: degenerate hand (wrist, index MCP and ring MCP collinear) in some frame"
        )
    centre = j21[0, list(MCPS_21)].mean(axis=0)
    extra["palm_centre_palm_m"] = [round(float(x), 6) for x in palm[0].T @ (centre - wrist[0])]
    grasp, tip_dist, closest = grasp_contacts(mesh, tips, pos, quat)
    fingers = np.flatnonzero(tip_dist < CONTACT_THRESHOLD_M)
    extra["grasp_frame"] = grasp
    extra["grasp_tip_distance_m"] = [round(float(x), 5) for x in tip_dist]
    try:
        return Demonstration(
            fps=float(fps),
            fingertips_world=tips,
            wrist_pos_world=wrist,
            palm_rot_world=palm,
            object_pos_world=pos,
            object_quat_wxyz=quat,
            object_mesh=str(Path(mesh_path).resolve()),
            contacts_obj=closest[fingers].reshape(-1, 3),
            contact_fingers=fingers.astype(np.int64),
            source_kind=source_kind,
            source_id=source_id,
            licence=licence,
            object_collision_meshes=[str(Path(p).resolve()) for p in collision_meshes],
            object_name=object_name,
            task=task,
            extra=extra,
        )
    except DemonstrationError as exc:
        raise SourceError(
            f"entry {entry_id!r}: the loaded data make an invalid demonstration: {exc}"
        ) from exc


__all__ = [
    "load_mesh_checked",
    "cached_mesh",
    "resample",
    "read_checked",
    "fill_gaps",
    "grasp_contacts",
    "build_demonstration",
    "resolve_aux",
    "base_folder",
    "require_file",
    "require_dir",
    "check_shape",
    "TIPS_21",
]
