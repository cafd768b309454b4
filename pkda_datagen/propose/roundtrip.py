"""Round-trip retargeting: the hand's own motion -> its fingertips and palm -> retarget.

Every target of such a Demonstration is exactly reachable, so the retargeting
must recover it; used by the test suite and by ``pkda-datagen check-hand``.
"""

from __future__ import annotations

import numpy as np

from pkda_datagen.demo import Demonstration
from pkda_datagen.propose.retarget import Retargeter, fixed_tendon_matrix


def random_configuration(
    r: Retargeter,
    rng: np.random.Generator,
    mount_translation_m: float = 0.3,
    mount_rotation_rad: float = 1.0,
) -> np.ndarray:
    """A feasible configuration: joint ranges and limited fixed tendons respected.

    Finger joints are sampled uniformly, then projected onto the tendon slabs and
    the joint box by alternating projections (the feasible set is convex).
    """
    q = rng.uniform(r.lower.clip(-10, 10), r.upper.clip(-10, 10))
    q[r.mount_dofs[:3]] = rng.uniform(-mount_translation_m, mount_translation_m, size=3)
    q[r.mount_dofs[3:]] = rng.uniform(-mount_rotation_rad, mount_rotation_rad, size=3)
    coef, lower, upper = fixed_tendon_matrix(r.model)
    for _ in range(500):
        length = coef @ q
        viol = length - np.clip(length, lower, upper)
        if np.all(np.abs(viol) < 1e-12):
            break
        for k in np.flatnonzero(viol):
            c = coef[k]
            q -= (c @ q - np.clip(c @ q, lower[k], upper[k])) * c / (c @ c)
        q = np.clip(q, r.lower, r.upper)
    return q


def robot_demonstration(r: Retargeter, Q: np.ndarray, fps: float = 25.0) -> Demonstration:
    """A Demonstration made of the robot's own points along Q (T, nq)."""
    T = Q.shape[0]
    tips = np.zeros((T, 5, 3))
    wrist = np.zeros((T, 3))
    palm = np.zeros((T, 3, 3))
    for t, q in enumerate(Q):
        wrist[t], palm[t] = r.palm_at(q)
        tips[t] = wrist[t]  # filler for the fingers the hand leaves out
        tips[t, r.finger_index] = r.fingertips_at(q)
    return Demonstration(
        fps=fps,
        fingertips_world=tips,
        wrist_pos_world=wrist,
        palm_rot_world=palm,
        object_pos_world=np.zeros((T, 3)),
        object_quat_wxyz=np.tile([1.0, 0, 0, 0], (T, 1)),
        object_mesh="",
        contacts_obj=np.zeros((0, 3)),
        contact_fingers=np.zeros(0, dtype=int),
        source_kind="round-trip",
        source_id="round-trip",
        licence="none",
    )


def still_pose_errors(
    r: Retargeter, seeds: tuple[int, ...] = (0, 1, 2), frames: int = 4
) -> tuple[float, float]:
    """Worst fingertip error (m) and palm error (rad) retargeting still random poses."""
    worst_tip = worst_palm = 0.0
    for seed in seeds:
        q = random_configuration(r, np.random.default_rng(seed))
        result = r.retarget(robot_demonstration(r, np.repeat(q[None], frames, axis=0)))
        worst_tip = max(worst_tip, float(result.fingertip_error_m.max()))
        worst_palm = max(worst_palm, float(result.palm_error_rad.max()))
    return worst_tip, worst_palm
