"""The palm frame of paper A.1, shared by the human and the robot side.

The wrist, the index MCP and the ring MCP span the palm plane.  The frame's
columns are [radial, distal, palmar normal]:

- distal: from the wrist to the midpoint of the two MCPs;
- radial: from the ring MCP toward the index MCP, made orthogonal to distal;
- normal: radial x distal, which for a right hand points out of the palm.
"""

from __future__ import annotations

import numpy as np


def palm_frame(wrist: np.ndarray, index_mcp: np.ndarray, ring_mcp: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from points (..., 3); columns radial, distal, normal."""
    distal = 0.5 * (index_mcp + ring_mcp) - wrist
    distal = distal / np.linalg.norm(distal, axis=-1, keepdims=True)
    radial = index_mcp - ring_mcp
    radial = radial - np.sum(radial * distal, axis=-1, keepdims=True) * distal
    radial = radial / np.linalg.norm(radial, axis=-1, keepdims=True)
    normal = np.cross(radial, distal)
    return np.stack([radial, distal, normal], axis=-1)


def palm_frame_angular_jacobian(wrist: np.ndarray, index_mcp: np.ndarray, ring_mcp: np.ndarray,
                                jac_wrist: np.ndarray, jac_index: np.ndarray,
                                jac_ring: np.ndarray) -> np.ndarray:
    """(3, nv) angular-velocity Jacobian of :func:`palm_frame` given the points' (3, nv) Jacobians.

    With d = distal vector, r = radial vector, u = r made orthogonal to d and the
    frame columns e1 (radial), e2 (distal), e3 (normal), differentiating the
    Gram-Schmidt construction gives
    w.e1 = e3.d'/|d|,  w.e3 = -e1.d'/|d|,  w.e2 = -(e3.r' - (r.e2)(e3.d')/|d|)/|u|.
    """
    d = 0.5 * (index_mcp + ring_mcp) - wrist
    r = index_mcp - ring_mcp
    d_norm = np.linalg.norm(d)
    e2 = d / d_norm
    u = r - (r @ e2) * e2
    u_norm = np.linalg.norm(u)
    e1 = u / u_norm
    e3 = np.cross(e1, e2)
    jac_d = 0.5 * (jac_index + jac_ring) - jac_wrist
    jac_r = jac_index - jac_ring
    e3_dd = (e3 @ jac_d) / d_norm
    w1 = e3_dd
    w3 = -(e1 @ jac_d) / d_norm
    w2 = -((e3 @ jac_r) - (r @ e2) * e3_dd) / u_norm
    return np.outer(e1, w1) + np.outer(e2, w2) + np.outer(e3, w3)


def so3_log(rot: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix (its norm is the geodesic angle)."""
    cos = np.clip((np.trace(rot) - 1.0) * 0.5, -1.0, 1.0)
    angle = np.arccos(cos)
    skew = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]])
    if angle < 1e-6:
        return 0.5 * skew
    if np.pi - angle < 1e-4:
        # Near pi: axis from the symmetric part.
        sym = 0.5 * (rot + np.eye(3))
        axis = np.sqrt(np.clip(np.diag(sym), 0.0, None))
        k = int(np.argmax(axis))
        axis = sym[:, k] / max(axis[k], 1e-12)
        axis /= np.linalg.norm(axis)
        return angle * axis
    return angle / (2.0 * np.sin(angle)) * skew
