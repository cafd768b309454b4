"""The palm frame of paper A.1, shared by the human and the robot side.

The wrist, the index MCP and the ring MCP span the palm plane.  The frame's
columns are [radial, distal, palmar normal]:

- distal: from the wrist to the midpoint of the two MCPs;
- radial: from the ring MCP toward the index MCP, made orthogonal to distal;
- normal: radial x distal, which for a right hand points out of the palm.

The functions are called inside the retargeting loop, so cross products are
written out (``np.cross`` costs several microseconds of argument handling).
"""

from __future__ import annotations

import numpy as np


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis of (..., 3) arrays."""
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def palm_frame(wrist: np.ndarray, index_mcp: np.ndarray, ring_mcp: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from points (..., 3); columns radial, distal, normal."""
    distal = 0.5 * (index_mcp + ring_mcp) - wrist
    distal = distal / np.sqrt(np.sum(distal * distal, axis=-1, keepdims=True))
    radial = index_mcp - ring_mcp
    radial = radial - np.sum(radial * distal, axis=-1, keepdims=True) * distal
    radial = radial / np.sqrt(np.sum(radial * radial, axis=-1, keepdims=True))
    normal = _cross(radial, distal)
    return np.stack([radial, distal, normal], axis=-1)


def palm_frame_angular_jacobian(wrist: np.ndarray, index_mcp: np.ndarray, ring_mcp: np.ndarray,
                                jac_wrist: np.ndarray, jac_index: np.ndarray,
                                jac_ring: np.ndarray) -> np.ndarray:
    """(3, nv) angular-velocity Jacobian of :func:`palm_frame` given the points' (3, nv) Jacobians.

    The result W satisfies dR/dq_j = [W[:, j]]x R (world-frame angular velocity).
    With d = distal vector, r = radial vector, u = r made orthogonal to d and the
    frame columns e1 (radial), e2 (distal), e3 (normal), differentiating the
    Gram-Schmidt construction gives
    w.e1 = e3.d'/|d|,  w.e3 = -e1.d'/|d|,  w.e2 = -(e3.r' - (r.e2)(e3.d')/|d|)/|u|.
    """
    frame = palm_frame(wrist, index_mcp, ring_mcp)
    e1, e2, e3 = frame[:, 0], frame[:, 1], frame[:, 2]
    d = 0.5 * (index_mcp + ring_mcp) - wrist
    r = index_mcp - ring_mcp
    d_norm = float(np.sqrt(d @ d))
    r_e2 = float(r @ e2)
    u = r - r_e2 * e2
    u_norm = float(np.sqrt(u @ u))
    jac_d = 0.5 * (jac_index + jac_ring) - jac_wrist
    jac_r = jac_index - jac_ring
    w1 = (e3 @ jac_d) / d_norm
    w3 = -(e1 @ jac_d) / d_norm
    w2 = -((e3 @ jac_r) - r_e2 * w1) / u_norm
    # sum_i e_i w_i^T as one matrix product: frame @ [w1; w2; w3].
    return frame @ np.stack([w1, w2, w3])


def so3_log(rot: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix (its norm is the geodesic angle in [0, pi]).

    The angle is atan2(|skew| / 2, (tr R - 1) / 2), accurate over the whole range.
    Away from pi the vector is angle / (2 sin angle) times the skew part (with the
    first-order form near 0); within 1e-5 of pi, where the skew part vanishes, the
    axis comes from the symmetric part (R + I) / 2 ~ a a^T and its sign from the
    skew part.
    """
    skew = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]])
    sin2 = float(np.sqrt(skew @ skew))  # 2 sin(angle)
    cos = (rot[0, 0] + rot[1, 1] + rot[2, 2] - 1.0) * 0.5
    angle = float(np.arctan2(0.5 * sin2, cos))
    if angle < 1e-6:
        return 0.5 * skew
    if np.pi - angle < 1e-5:
        sym = 0.5 * (rot + np.eye(3))
        diag = np.clip(np.diag(sym), 0.0, None)
        k = int(np.argmax(diag))
        axis = sym[:, k] / np.sqrt(max(diag[k], 1e-12))
        axis /= np.linalg.norm(axis)
        if axis @ skew < 0.0:
            axis = -axis
        return angle * axis
    return (angle / sin2) * skew
