"""Rigid poses of the object: quaternions (wxyz, MuJoCo's order) and the object <-> world maps.

One place for the conventions every stage shares: a pose is ``pos_world (..., 3)``
and ``quat_wxyz (..., 4)`` (unit, scalar first); ``object_to_world`` maps points
given in the object's mesh frame to the world, ``world_to_object`` back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np


def quat_wxyz_to_mat(quat_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of quaternions (..., 4) wxyz (normalised first)."""
    q = np.asarray(quat_wxyz, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def quat_wxyz_multiply(a_wxyz: np.ndarray, b_wxyz: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` (rotate by ``b``, then by ``a``) of quaternions (..., 4) wxyz (broadcast)."""
    a, b = np.asarray(a_wxyz, dtype=float), np.asarray(b_wxyz, dtype=float)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        -1,
    )


def mat_to_quat_wxyz(rot: np.ndarray) -> np.ndarray:
    """Unit quaternion wxyz (w >= 0) of one rotation matrix (3, 3)."""
    q = _Rotation().from_matrix(np.asarray(rot, dtype=float)).as_quat()[[3, 0, 1, 2]]
    return q if q[0] >= 0 else -q


def rotvec_to_mat(aa: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of rotation vectors (axis-angle, radians) (..., 3)."""
    aa = np.asarray(aa, dtype=np.float64)
    return _Rotation().from_rotvec(aa.reshape(-1, 3)).as_matrix().reshape(*aa.shape[:-1], 3, 3)


def mats_to_quat_wxyz(rot: np.ndarray) -> np.ndarray:
    """Unit quaternions wxyz (..., 4) of rotation matrices (..., 3, 3), flattened in order, each of the
    same sign as the one before it (a trajectory: keeps slerp and finite differences sane)."""
    rot = np.asarray(rot, dtype=np.float64)
    xyzw = _Rotation().from_matrix(rot.reshape(-1, 3, 3)).as_quat()
    q = xyzw[:, [3, 0, 1, 2]]
    for i in range(1, q.shape[0]):
        if q[i] @ q[i - 1] < 0.0:
            q[i] = -q[i]
    return q.reshape(*rot.shape[:-2], 4)


def euler_xyz_to_mat(angles_rad: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of intrinsic X-Y-Z Euler angles (..., 3), radians (the hands'
    wrist mount: three hinges about the body's x, then y, then z axis)."""
    angles = np.asarray(angles_rad, dtype=np.float64)
    mats = _Rotation().from_euler("XYZ", angles.reshape(-1, 3)).as_matrix()
    return mats.reshape(*angles.shape[:-1], 3, 3)


def mat_to_euler_xyz(rot: np.ndarray) -> np.ndarray:
    """Intrinsic X-Y-Z Euler angles (..., 3), radians, of rotation matrices (..., 3, 3)."""
    rot = np.asarray(rot, dtype=np.float64)
    return (
        _Rotation().from_matrix(rot.reshape(-1, 3, 3)).as_euler("XYZ").reshape(*rot.shape[:-2], 3)
    )


def euler_xyz_chain(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``R = Rx Ry Rz`` of the mount's hinge angles and the world axes of its x, y and z hinges
    (columns): d(rotation) / d(angles) as a world angular velocity.  Plain numpy, for the planner's
    per-step solve (:func:`~pkda_datagen.plan.tracked_mount_joints`; scipy's Rotation costs ten
    times as much per call).  The rotation is :func:`euler_xyz_to_mat`'s."""
    ca, sa = np.cos(angles[0]), np.sin(angles[0])
    cb, sb = np.cos(angles[1]), np.sin(angles[1])
    cc, sc = np.cos(angles[2]), np.sin(angles[2])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]])
    ry = np.array([[cb, 0.0, sb], [0.0, 1.0, 0.0], [-sb, 0.0, cb]])
    rz = np.array([[cc, -sc, 0.0], [sc, cc, 0.0], [0.0, 0.0, 1.0]])
    rxy = rx @ ry
    return rxy @ rz, np.column_stack([[1.0, 0.0, 0.0], rx[:, 1], rxy[:, 2]])


def mat_to_rotvec(rot: np.ndarray) -> np.ndarray:
    """The rotation vector (axis times angle, rad) of a rotation matrix (plain numpy, for
    the planner's per-step solve; within about 1e-4 rad of the true one in the last 1e-5 rad
    before a half turn, where the planner's errors are a few degrees)."""
    cos = np.clip((np.trace(rot) - 1.0) / 2.0, -1.0, 1.0)
    angle = float(np.arccos(cos))
    axis = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]])
    if angle < 1e-8:
        return 0.5 * axis
    if angle > np.pi - 1e-6:  # the skew part vanishes at a half turn: the axis is R + I's column
        sym = (rot + np.eye(3)) / 2.0
        k = int(np.argmax(np.diag(sym)))
        unit = sym[:, k] / np.sqrt(sym[k, k])
        return (-unit if float(unit @ axis) < 0 else unit) * angle  # the skew part's sign
    return axis * (angle / (2.0 * np.sin(angle)))


def _Rotation():
    """scipy's Rotation, imported on first use (scipy.spatial costs 0.2 s to import)."""
    from scipy.spatial.transform import Rotation

    return Rotation


@dataclass(frozen=True)
class RigidMotion:
    """A world motion ``p -> rot_world @ p + trans_world_m`` (a proper rotation: no mirror, no scale).

    :meth:`on_table` builds the motions that keep the table where it is: a turn about the
    vertical through a pivot and a shift along the table top.
    """

    rot_world: np.ndarray
    trans_world_m: np.ndarray

    def __post_init__(self) -> None:
        rot = np.asarray(self.rot_world, dtype=float)
        trans = np.asarray(self.trans_world_m, dtype=float)
        if (
            rot.shape != (3, 3)
            or not np.all(np.isfinite(rot))
            or not np.allclose(rot @ rot.T, np.eye(3), atol=1e-9)
            or np.linalg.det(rot) < 0
        ):
            raise ValueError(f"rot_world must be a proper 3x3 rotation matrix, got {rot.tolist()}")
        if trans.shape != (3,) or not np.all(np.isfinite(trans)):
            raise ValueError(f"trans_world_m must be 3 finite numbers, got {trans.tolist()}")
        object.__setattr__(self, "rot_world", rot)
        object.__setattr__(self, "trans_world_m", trans)

    @classmethod
    def identity(cls) -> "RigidMotion":
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def on_table(
        cls, yaw_rad: float, pivot_world: np.ndarray, shift_xy_m: np.ndarray
    ) -> "RigidMotion":
        """Turn by ``yaw_rad`` about the vertical through ``pivot_world``, then shift by ``shift_xy_m`` (x, y)."""
        c, s = np.cos(yaw_rad), np.sin(yaw_rad)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        pivot = np.asarray(pivot_world, dtype=float)
        shift = np.array([*np.asarray(shift_xy_m, dtype=float)[:2], 0.0])
        return cls(rot, pivot + shift - rot @ pivot)

    @property
    def quat_wxyz(self) -> np.ndarray:
        return mat_to_quat_wxyz(self.rot_world)

    @property
    def is_identity(self) -> bool:
        return bool(np.array_equal(self.rot_world, np.eye(3)) and not self.trans_world_m.any())

    def matrix(self) -> np.ndarray:
        """The 4x4 homogeneous transform."""
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.rot_world, self.trans_world_m
        return T

    def inverse(self) -> "RigidMotion":
        return RigidMotion(self.rot_world.T, -self.rot_world.T @ self.trans_world_m)

    def points(self, points_world: np.ndarray) -> np.ndarray:
        """Points (..., 3) moved."""
        return np.asarray(points_world, dtype=float) @ self.rot_world.T + self.trans_world_m

    def frames(self, rot_world: np.ndarray) -> np.ndarray:
        """Frames (..., 3, 3) (columns = axes in the world) turned with the motion."""
        return np.einsum("ij,...jk->...ik", self.rot_world, np.asarray(rot_world, dtype=float))

    def quats_wxyz(self, quat_wxyz: np.ndarray) -> np.ndarray:
        """Orientations (..., 4) wxyz turned with the motion."""
        return quat_wxyz_multiply(self.quat_wxyz, quat_wxyz)


def object_to_world(
    points_obj: np.ndarray, pos_world: np.ndarray, quat_wxyz: np.ndarray
) -> np.ndarray:
    """Points (..., P, 3) in the object frame to world, for poses (..., 3)/(..., 4) (broadcast)."""
    rot = quat_wxyz_to_mat(quat_wxyz)
    return (
        np.einsum("...ij,...pj->...pi", rot, np.asarray(points_obj, float))
        + np.asarray(pos_world)[..., None, :]
    )


def world_to_object(
    points_world: np.ndarray, pos_world: np.ndarray, quat_wxyz: np.ndarray
) -> np.ndarray:
    """Points (..., P, 3) in the world to the object frame, for poses (..., 3)/(..., 4) (broadcast)."""
    rot = quat_wxyz_to_mat(quat_wxyz)
    return np.einsum(
        "...ji,...pj->...pi",
        rot,
        np.asarray(points_world, float) - np.asarray(pos_world)[..., None, :],
    )


def pose_velocity_world(
    time_s: np.ndarray, pos_world: np.ndarray, quat_wxyz: np.ndarray
) -> np.ndarray:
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
    axis = np.stack(
        [rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]], -1
    )
    sin = np.sin(angle)
    scale = np.where(
        sin > 1e-9, angle / np.maximum(2.0 * sin, 1e-12), 0.5
    )  # small angles: axis/2 is the vector
    out[:, 3:] = axis * scale[:, None] / dt
    return out


# ----------------------------------------------------------------------- quaternions
def normalise_quat_wxyz(q_wxyz: np.ndarray) -> np.ndarray:
    q = np.asarray(q_wxyz, dtype=float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_wxyz_conjugate(q_wxyz: np.ndarray) -> np.ndarray:
    return np.asarray(q_wxyz, dtype=float) * np.array([1.0, -1.0, -1.0, -1.0])


def quat_geodesic_rad(q1_wxyz: np.ndarray, q2_wxyz: np.ndarray) -> np.ndarray:
    """Geodesic distance G between two orientations, in radians, in [0, pi].

    ``G = 2 arccos(|<q1, q2>|)`` with the inner product clipped to [0, 1]; the
    absolute value makes q and -q the same rotation. Inputs broadcast over
    leading axes (last axis 4, wxyz) and are normalised first, so slightly
    non-unit quaternions are accepted.
    """
    q1 = normalise_quat_wxyz(q1_wxyz)
    q2 = normalise_quat_wxyz(q2_wxyz)
    dot = np.abs(np.sum(q1 * q2, axis=-1))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


# -------------------------------------------------------------------------- resample
class PoseTrajectory(NamedTuple):
    """A pose trajectory: ``time_s (N,)``, ``pos_world (N, 3)``, ``quat_wxyz (N, 4)``."""

    time_s: np.ndarray
    pos_world: np.ndarray
    quat_wxyz: np.ndarray


def _slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Row-wise slerp from ``q0 (N, 4)`` to ``q1 (N, 4)`` at ``u (N,)``, shortest arc."""
    dot = np.sum(q0 * q1, axis=-1)
    q1 = np.where(dot[:, None] < 0.0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    small = sin_theta < 1e-9
    safe = np.where(small, 1.0, sin_theta)
    w0 = np.where(small, 1.0 - u, np.sin((1.0 - u) * theta) / safe)
    w1 = np.where(small, u, np.sin(u * theta) / safe)
    return normalise_quat_wxyz(w0[:, None] * q0 + w1[:, None] * q1)


def interpolate_points(time_s: np.ndarray, points: np.ndarray, at_s: np.ndarray) -> np.ndarray:
    """Points ``(T, ...)`` sampled at ``time_s`` (increasing), linearly interpolated at ``at_s``;
    held at the first and last sample outside their span."""
    t = np.asarray(time_s, dtype=float)
    values = np.asarray(points, dtype=float)
    flat = values.reshape(t.shape[0], -1)
    at = np.asarray(at_s, dtype=float)
    out = np.stack([np.interp(at, t, flat[:, k]) for k in range(flat.shape[1])], axis=-1)
    return out.reshape(at.shape[0], *values.shape[1:])


def interpolate_pose(
    time_s: np.ndarray, pos: np.ndarray, quat_wxyz: np.ndarray, at_s: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """A pose trajectory sampled at ``time_s`` (strictly increasing) at the times ``at_s``, held at
    its ends outside their span: positions linearly, orientations by slerp along the shortest arc
    (unit quaternions wxyz; q and -q between samples handled)."""
    t = np.asarray(time_s, dtype=float)
    q = normalise_quat_wxyz(np.asarray(quat_wxyz, dtype=float))
    at = np.clip(np.asarray(at_s, dtype=float), t[0], t[-1])
    pos_out = interpolate_points(t, pos, at)
    if t.shape[0] == 1:
        return pos_out, np.repeat(q, at.shape[0], axis=0)
    idx = np.clip(np.searchsorted(t, at, side="right") - 1, 0, t.shape[0] - 2)
    u = np.clip((at - t[idx]) / (t[idx + 1] - t[idx]), 0.0, 1.0)
    return pos_out, _slerp(q[idx], q[idx + 1], u)


def resample_pose(
    time_s: np.ndarray, pos: np.ndarray, quat: np.ndarray, rate_hz: float
) -> PoseTrajectory:
    """Resample a pose trajectory onto a uniform grid at ``rate_hz``.

    The grid is ``t_0 + k / rate_hz`` for every k that stays within
    ``[t_0, t_end]`` (the last sample is not extrapolated, so the grid may end up
    to one period before ``t_end``). Positions are interpolated linearly,
    orientations by slerp along the shortest arc (q and -q are the same rotation,
    sign flips between samples are handled); output quaternions are unit.
    ``time_s`` must be strictly increasing.
    """
    t = np.asarray(time_s, dtype=float)
    p = np.asarray(pos, dtype=float)
    q = np.asarray(quat, dtype=float)
    if not (rate_hz > 0 and math.isfinite(rate_hz)):
        raise ValueError(f"rate_hz must be a positive number, got {rate_hz}")
    if t.ndim != 1 or t.shape[0] == 0:
        raise ValueError(f"time_s must have shape (T>0,), got {t.shape}")
    if p.shape != (t.shape[0], 3) or q.shape != (t.shape[0], 4):
        raise ValueError(
            f"pos must be ({t.shape[0]}, 3) and quat ({t.shape[0]}, 4), got {p.shape} and {q.shape}"
        )
    if np.any(np.diff(t) <= 0):
        raise ValueError("time_s must be strictly increasing")
    count = int(math.floor((t[-1] - t[0]) * rate_hz + 1e-9)) + 1
    grid = t[0] + np.arange(count) / rate_hz
    pos_out, quat_out = interpolate_pose(t, p, q, grid)
    return PoseTrajectory(grid, pos_out, quat_out)
