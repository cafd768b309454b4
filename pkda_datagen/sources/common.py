"""Shared pieces of the dataset sources: paths, rotations, table frames, resampling, contacts.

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

World = metres, z up, table top at z = 0.  Sources whose native frame is not
that (camera frames, an un-levelled world) go through a :class:`RigidTransform`
"source -> table" from :func:`table_frame_from_plane` or
:func:`table_frame_from_object_rest`.

Relative auxiliary paths of an input (meshes, track files, ``mano_model``, dataset
roots) resolve against the folder of the input's ``path`` (the manifest already
made ``path`` itself absolute against the manifest's folder): see :func:`resolve_aux`.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence, TypeVar, overload

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from pkda_datagen.demo import Demonstration
from pkda_datagen.errors import DemonstrationError, SourceError
from pkda_datagen.objects import cache_dir
from pkda_datagen.palm import palm_frame
from pkda_datagen.poses import interpolate_points, interpolate_pose, quat_wxyz_to_mat
from pkda_datagen.sources.quality import CONTACT_THRESHOLD_M, moving_mask
from pkda_datagen.sources.quality import grasp_contacts as grasp_contacts_when_moving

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


def axis_angle_to_matrix(aa: np.ndarray) -> np.ndarray:
    """(..., 3) axis-angle -> (..., 3, 3)."""
    aa = np.asarray(aa, dtype=np.float64)
    return Rotation.from_rotvec(aa.reshape(-1, 3)).as_matrix().reshape(*aa.shape[:-1], 3, 3)


def matrix_to_quat_wxyz(rot: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions wxyz with w >= 0, sign-continuous in time."""
    rot = np.asarray(rot, dtype=np.float64)
    xyzw = Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_quat()
    q = xyzw[:, [3, 0, 1, 2]]
    for i in range(
        1, q.shape[0]
    ):  # no sign flips between frames (keeps slerp and finite differences sane)
        if q[i] @ q[i - 1] < 0.0:
            q[i] = -q[i]
    return q.reshape(*rot.shape[:-2], 4)


def is_rotation(rot: np.ndarray, tol: float = 1e-3) -> bool:
    rot = np.asarray(rot, dtype=np.float64)
    eye = np.einsum("...ji,...jk->...ik", rot, rot)
    return bool(np.all(np.abs(eye - np.eye(3)) < tol) and np.all(np.linalg.det(rot) > 0))


@dataclass(frozen=True)
class RigidTransform:
    """``p_to = rot @ p_from + trans``."""

    rot: np.ndarray
    trans: np.ndarray

    @staticmethod
    def identity() -> "RigidTransform":
        return RigidTransform(np.eye(3), np.zeros(3))

    @staticmethod
    def from_matrix(mat: np.ndarray) -> "RigidTransform":
        mat = np.asarray(mat, dtype=np.float64)
        return RigidTransform(mat[:3, :3].copy(), mat[:3, 3].copy())

    def points(self, p: np.ndarray) -> np.ndarray:
        return np.asarray(p) @ self.rot.T + self.trans

    def rotations(self, r: np.ndarray) -> np.ndarray:
        return np.einsum("ij,...jk->...ik", self.rot, r)

    def inverse(self) -> "RigidTransform":
        return RigidTransform(self.rot.T, -self.rot.T @ self.trans)

    def __matmul__(self, other: "RigidTransform") -> "RigidTransform":
        return RigidTransform(self.rot @ other.rot, self.rot @ other.trans + self.trans)

    def as_list(self) -> list[list[float]]:
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = self.rot, self.trans
        return [[round(float(x), 7) for x in row] for row in m]


# ----------------------------------------------------------------------------- table frames


def _frame_from_up(up: np.ndarray, x_hint: np.ndarray) -> np.ndarray:
    """Rows = table axes (x, y, z=up) expressed in the source frame."""
    up = up / np.linalg.norm(up)
    x = x_hint - (x_hint @ up) * up
    if np.linalg.norm(x) < 1e-6:  # hint parallel to up: take any perpendicular
        x = np.cross(up, [1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.cross(up, [0.0, 1.0, 0.0])
    x = x / np.linalg.norm(x)
    y = np.cross(up, x)
    return np.stack([x, y, up])


def table_frame_from_plane(
    plane: Sequence[float], anchor_src: np.ndarray, x_hint_src: Sequence[float], entry_id: str
) -> RigidTransform:
    """Source -> table transform from a plane ``a x + b y + c z + d = 0`` (source frame).

    ``(a, b, c)`` is the table normal and must point up (away from the table, to the
    hand's side).  Table z = signed height above the plane; table x = ``x_hint_src``
    projected on the plane; the origin is ``anchor_src`` (e.g. the object's rest
    position) dropped onto the plane.
    """
    p = np.asarray(plane, dtype=np.float64)
    n = np.linalg.norm(p[:3])
    if p.shape != (4,) or not np.isfinite(p).all() or n < 1e-9:
        raise SourceError(
            f"entry {entry_id!r}: field 'source.table_plane' must be [a, b, c, d] with a non-zero normal, got {list(plane)}"
        )
    normal, d = p[:3] / n, p[3] / n
    rot = _frame_from_up(normal, np.asarray(x_hint_src, dtype=np.float64))
    anchor = np.asarray(anchor_src, dtype=np.float64)
    foot = anchor - (normal @ anchor + d) * normal  # anchor dropped onto the plane
    return RigidTransform(rot, -rot @ foot)


def table_frame_from_object_rest(
    mesh: trimesh.Trimesh,
    obj_rot_src: np.ndarray,
    obj_pos_src: np.ndarray,
    up_hint_src: Sequence[float],
    x_hint_src: Sequence[float],
    entry_id: str,
) -> tuple[RigidTransform, dict]:
    """Source -> table transform estimated from the object resting on the table at a frame.

    Among the mesh's stable resting poses (``trimesh.poses.compute_stable_poses``,
    the 8 most probable), take the one whose upward normal, carried into the source
    frame by the object's rest rotation, is closest to ``up_hint_src`` (for an
    OpenCV camera held upright: -y); the table plane touches the mesh's lowest
    point along that normal.  Returns the transform and a description for ``extra``.
    """
    try:
        transforms, probs = trimesh.poses.compute_stable_poses(mesh, n_samples=1, threshold=0.0)
    except Exception as exc:  # trimesh raises assorted errors on degenerate meshes
        raise SourceError(
            f"entry {entry_id!r}: cannot estimate the table from the object's stable poses: {exc}; "
            "give the table plane in field 'source.table_plane'"
        ) from exc
    hint = np.asarray(up_hint_src, dtype=np.float64)
    hint = hint / np.linalg.norm(hint)
    best, best_cos, best_p = None, -2.0, 0.0
    for tf, pr in list(zip(transforms, probs))[:8]:
        up_obj = np.asarray(tf)[:3, :3].T @ np.array(
            [0.0, 0.0, 1.0]
        )  # table normal in the mesh frame
        up_src = obj_rot_src @ up_obj
        c = float(up_src @ hint)
        if c > best_cos:
            best, best_cos, best_p = up_src, c, float(pr)
    if best is None:
        raise SourceError(
            f"entry {entry_id!r}: the object mesh has no stable resting pose; give 'source.table_plane'"
        )
    verts_src = mesh.vertices @ obj_rot_src.T + obj_pos_src
    height = float(np.min(verts_src @ best))
    plane = [*best, -height]
    info = {
        "table_from": "object_rest",
        "table_up_src": [round(float(x), 5) for x in best],
        "table_up_angle_to_hint_deg": round(
            float(np.degrees(np.arccos(np.clip(best_cos, -1, 1)))), 2
        ),
        "stable_pose_probability": round(best_p, 4),
    }
    return table_frame_from_plane(plane, obj_pos_src, x_hint_src, entry_id), info


# ----------------------------------------------------------------------------- meshes


def load_mesh_checked(path: Path, entry_id: str) -> trimesh.Trimesh:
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
    return interpolate_points(t_in, points, t_out), pos, matrix_to_quat_wxyz(quat_wxyz_to_mat(quat))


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
    "RigidTransform",
    "axis_angle_to_matrix",
    "matrix_to_quat_wxyz",
    "is_rotation",
    "table_frame_from_plane",
    "table_frame_from_object_rest",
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
