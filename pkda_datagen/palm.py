"""The palm frame of paper A.1, shared by the human and the robot side.

The wrist, the index MCP and the ring MCP span the palm plane.  The frame's
columns are [radial, distal, palmar normal]:

- distal: from the wrist to the midpoint of the two MCPs;
- radial: from the ring MCP toward the index MCP, made orthogonal to distal;
- normal: radial x distal, which for a right hand points out of the palm.

The functions are called inside the retargeting loop, so single frames are
computed in plain floats (numpy's per-call overhead would dominate).
"""

from __future__ import annotations

import math

import numpy as np


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis of (..., 3) arrays."""
    return np.stack(
        [
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ],
        axis=-1,
    )


def _unit(v: list[float]) -> tuple[list[float], float]:
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    return [v[0] / n, v[1] / n, v[2] / n], n


def _palm_axes(
    wrist: np.ndarray, index_mcp: np.ndarray, ring_mcp: np.ndarray
) -> tuple[list[float], list[float], list[float], float, float, float]:
    """One frame in plain floats: e1, e2, e3, |d|, r.e2, |u| (notation of the Jacobian)."""
    w, i, r = wrist.tolist(), index_mcp.tolist(), ring_mcp.tolist()
    e2, d_norm = _unit([0.5 * (i[k] + r[k]) - w[k] for k in range(3)])
    rad = [i[k] - r[k] for k in range(3)]
    r_e2 = rad[0] * e2[0] + rad[1] * e2[1] + rad[2] * e2[2]
    e1, u_norm = _unit([rad[k] - r_e2 * e2[k] for k in range(3)])
    e3 = [
        e1[1] * e2[2] - e1[2] * e2[1],
        e1[2] * e2[0] - e1[0] * e2[2],
        e1[0] * e2[1] - e1[1] * e2[0],
    ]
    return e1, e2, e3, d_norm, r_e2, u_norm


def palm_frame(wrist: np.ndarray, index_mcp: np.ndarray, ring_mcp: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from points (..., 3); columns radial, distal, normal.

    A single frame (points of shape (3,)) is computed in plain floats: it runs
    inside the retargeting loop, where numpy's per-call overhead dominates.
    """
    if np.ndim(wrist) == 1:
        e1, e2, e3, *_ = _palm_axes(np.asarray(wrist), np.asarray(index_mcp), np.asarray(ring_mcp))
        return np.array([e1, e2, e3]).T
    with np.errstate(
        invalid="ignore", divide="ignore"
    ):  # degenerate hands give NaN; callers check for it
        distal = 0.5 * (index_mcp + ring_mcp) - wrist
        distal = distal / np.linalg.norm(distal, axis=-1, keepdims=True)
        radial = index_mcp - ring_mcp
        radial = radial - np.sum(radial * distal, axis=-1, keepdims=True) * distal
        radial = radial / np.linalg.norm(radial, axis=-1, keepdims=True)
        normal = _cross(radial, distal)
    return np.stack([radial, distal, normal], axis=-1)


def palm_angular_map(wrist: np.ndarray, index_mcp: np.ndarray, ring_mcp: np.ndarray) -> np.ndarray:
    """(3, 9) matrix A with omega = A @ [dwrist; dindex; dring] for the frame of :func:`palm_frame`.

    omega is the world-frame angular velocity (dR = [omega]x R dt).  With
    d = distal vector, r = radial vector, u = r made orthogonal to d and the frame
    columns e1 (radial), e2 (distal), e3 (normal), differentiating the Gram-Schmidt
    construction gives
    w.e1 = e3.d'/|d|,  w.e3 = -e1.d'/|d|,  w.e2 = -(e3.r' - (r.e2)(e3.d')/|d|)/|u|,
    with d' = (index' + ring')/2 - wrist' and r' = index' - ring'.
    """
    e1, e2, e3, d_norm, r_e2, u_norm = _palm_axes(
        np.asarray(wrist), np.asarray(index_mcp), np.asarray(ring_mcp)
    )
    # Rows: the components w.e1, w.e2, w.e3 as coefficients of (wrist', index', ring').
    w1 = [c * x / d_norm for c in (-1.0, 0.5, 0.5) for x in e3]  # e3.d'/|d|
    w3 = [-c * x / d_norm for c in (-1.0, 0.5, 0.5) for x in e1]  # -e1.d'/|d|
    w2 = [
        (-c * x + r_e2 * y) / u_norm  # -(e3.r' - (r.e2) w1)/|u|
        for c, x, y in zip([0.0] * 3 + [1.0] * 3 + [-1.0] * 3, e3 * 3, w1)
    ]
    return np.array([e1, e2, e3]).T @ np.array([w1, w2, w3])


def palm_frame_angular_jacobian(
    wrist: np.ndarray,
    index_mcp: np.ndarray,
    ring_mcp: np.ndarray,
    jac_wrist: np.ndarray,
    jac_index: np.ndarray,
    jac_ring: np.ndarray,
) -> np.ndarray:
    """(3, nv) angular-velocity Jacobian of :func:`palm_frame` given the points' (3, nv) Jacobians.

    The result W satisfies dR/dq_j = [W[:, j]]x R; see :func:`palm_angular_map`.
    """
    return palm_angular_map(wrist, index_mcp, ring_mcp) @ np.concatenate(
        [jac_wrist, jac_index, jac_ring]
    )


def so3_log(rot: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix (its norm is the geodesic angle in [0, pi]).

    The angle is atan2(|skew| / 2, (tr R - 1) / 2), accurate over the whole range.
    Away from pi the vector is angle / (2 sin angle) times the skew part (with the
    first-order form near 0); within 1e-5 of pi, where the skew part vanishes, the
    axis comes from the symmetric part, (sym(R) - cos I) / (1 - cos) = a a^T, and its
    sign from the skew part.  Plain floats, as for :func:`palm_frame`.
    """
    m = np.asarray(rot).tolist()
    skew = [m[2][1] - m[1][2], m[0][2] - m[2][0], m[1][0] - m[0][1]]
    sin2 = math.sqrt(skew[0] ** 2 + skew[1] ** 2 + skew[2] ** 2)  # 2 sin(angle)
    angle = math.atan2(0.5 * sin2, 0.5 * (m[0][0] + m[1][1] + m[2][2] - 1.0))
    if angle < 1e-6:
        return 0.5 * np.array(skew)
    if math.pi - angle < 1e-5:
        rot = np.asarray(rot)
        cos = math.cos(angle)
        outer = (0.5 * (rot + rot.T) - cos * np.eye(3)) / (1.0 - cos)  # a a^T
        diag = np.clip(np.diag(outer), 0.0, None)
        k = int(np.argmax(diag))
        axis = outer[:, k] / math.sqrt(max(diag[k], 1e-12))
        axis /= np.linalg.norm(axis)
        if axis @ np.array(skew) < 0.0:
            axis = -axis
        return angle * axis
    return (angle / sin2) * np.array(skew)
