"""The table frame of a source: world = metres, z up, table top at z = 0.

Sources whose native frame is not that (camera frames, an un-levelled world) map their data
through a :class:`RigidTransform` "source -> table", from a given plane
(:func:`table_frame_from_plane`) or estimated from the object resting on the table
(:func:`table_frame_from_object_rest`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from pkda_datagen.errors import SourceError

if TYPE_CHECKING:  # imported where used: the manifest imports the sources for their settings
    import trimesh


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
    import trimesh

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
