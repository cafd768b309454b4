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


def pose_velocity_world(time_s: np.ndarray, pos_world: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
    """Linear (m/s) and angular (rad/s) velocity in the world frame, ``(S, 6)``, of a sampled pose.

    Central differences inside, one-sided at the ends: ``v = dp/dt`` and ``w`` the
    rotation vector of ``R(t+1) R(t-1)^T`` over the time between them.  A single
    sample has zero velocity.
    """
    t = np.asarray(time_s, dtype=float)
    p = np.asarray(pos_world, dtype=float)
    rot = quat_wxyz_to_mat(quat_wxyz)
    S = t.shape[0]
    out = np.zeros((S, 6))
    if S < 2:
        return out
    lo = np.r_[0, np.arange(S - 2), S - 2]
    hi = np.r_[1, np.arange(2, S), S - 1]
    dt = (t[hi] - t[lo])[:, None]
    out[:, :3] = (p[hi] - p[lo]) / dt
    rel = rot[hi] @ np.swapaxes(rot[lo], -1, -2)
    angle = np.arccos(np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0))
    axis = np.stack([rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]], -1)
    sin = np.sin(angle)
    scale = np.where(sin > 1e-9, angle / np.maximum(2.0 * sin, 1e-12), 0.5)  # small angles: axis/2 is the vector
    out[:, 3:] = axis * scale[:, None] / dt
    return out
