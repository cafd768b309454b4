"""Rigid poses of the object: quaternions (wxyz, MuJoCo's order) and the object <-> world maps.

One place for the conventions every stage shares: a pose is ``pos_world (..., 3)``
and ``quat_wxyz (..., 4)`` (unit, scalar first); ``object_to_world`` maps points
given in the object's mesh frame to the world, ``world_to_object`` back.
"""

from __future__ import annotations

import numpy as np


def quat_wxyz_to_mat(quat_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of quaternions (..., 4) wxyz (normalised first)."""
    q = np.asarray(quat_wxyz, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def object_to_world(points_obj: np.ndarray, pos_world: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
    """Points (..., P, 3) in the object frame to world, for poses (..., 3)/(..., 4) (broadcast)."""
    rot = quat_wxyz_to_mat(quat_wxyz)
    return np.einsum("...ij,...pj->...pi", rot, np.asarray(points_obj, float)) + np.asarray(pos_world)[..., None, :]


def world_to_object(points_world: np.ndarray, pos_world: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
    """Points (..., P, 3) in the world to the object frame, for poses (..., 3)/(..., 4) (broadcast)."""
    rot = quat_wxyz_to_mat(quat_wxyz)
    return np.einsum("...ji,...pj->...pi", rot, np.asarray(points_world, float) - np.asarray(pos_world)[..., None, :])
