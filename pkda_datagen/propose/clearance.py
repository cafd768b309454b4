"""Object clearance of the retargeted fingers (ours, not in the paper; ``retarget.max_object_penetration_m``).

The paper's retargeting (eq. 1-4) matches fingertip *points* and knows nothing of the object, and
the human fingertip points are bone tips a few millimetres inside the skin
(``../shared/data/GRAB_MYODM.md``).  So the retargeted robot fingers, whose links are thicker than
a human finger, are planned 1-2 cm inside the object at the demonstration's object pose on all three
hands (``docs/hold.md``, "The approach alone pushes the object off").  Whichever finger arrives
first then presses the object along the table before the opposing one is there.

:func:`clear_object` moves the finger joints of each retargeted frame, as little as it can, until
no hand link sits deeper than ``max_penetration_m`` inside the object placed at the
demonstration's pose for that frame.  Only finger joints move: the wrist (mount) trajectory, which
the pre-grasp and the Wrist Trajectory Planner are built on, is left as retargeted.  Each frame is a
few damped Gauss-Newton steps on the penetrating contacts, linearised with the contact normal and
the link's point Jacobian (MuJoCo's own collision of the scene's hand and object geoms).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from pkda_datagen.contacts import object_contacts
from pkda_datagen.scene import Scene

ITERATIONS = 20  # Gauss-Newton steps per frame at most
HALVINGS = 6  # step halvings per Gauss-Newton step before a frame is left as it is
STAY_WEIGHT = 1.0e-4  # pull (per rad^2) towards the retargeted joints, against the clearance


@dataclass
class ClearanceResult:
    """The cleared joint trajectory (frames, joints) in the retargeting's joint order, and the
    deepest hand-object penetration (m, positive inside) of each frame before and after."""

    q: np.ndarray
    depth_before_m: np.ndarray
    depth_after_m: np.ndarray


def _place(scene: Scene, data: mujoco.MjData, qpos_adr: np.ndarray, x: np.ndarray) -> None:
    """Set the finger joints to ``x`` and run kinematics and collision (the object pose stays)."""
    data.qpos[qpos_adr] = x
    mujoco.mj_kinematics(scene.model, data)
    mujoco.mj_comPos(scene.model, data)  # the point Jacobians need the dofs' com frames
    mujoco.mj_collision(scene.model, data)


def _settle(
    scene: Scene, data: mujoco.MjData, qpos_adr: np.ndarray, x: np.ndarray, allowed_m: float
):
    """:func:`_penetrations` with the finger joints at ``x``."""
    _place(scene, data, qpos_adr, x)
    return _penetrations(scene, data, allowed_m)


def _merit(depth: np.ndarray, x: np.ndarray, target: np.ndarray) -> float:
    """What a clearance step must lower: the squared depths beyond the allowance, plus the pull
    towards the retargeted joints."""
    return float(depth @ depth) + STAY_WEIGHT * float((x - target) @ (x - target))


def _penetrations(scene: Scene, data: mujoco.MjData, allowed_m: float):
    """(depth beyond ``allowed_m`` (m, > 0), d depth / d qvel (nv,)) of each hand-object contact
    deeper than ``allowed_m``, after :func:`mujoco.mj_collision`; and the deepest depth overall."""
    model = scene.model
    rows, depths, deepest = [], [], 0.0
    jacp = np.zeros((3, model.nv))
    for i, hand_geom in object_contacts(scene, data):
        if hand_geom not in scene.hand_geoms:
            continue
        c = data.contact[i]
        sign = 1.0 if int(c.geom2) == hand_geom else -1.0  # the normal points from geom1 to geom2
        depth = -float(c.dist)
        deepest = max(deepest, depth)
        if depth <= allowed_m:
            continue
        mujoco.mj_jac(model, data, jacp, None, c.pos, int(model.geom_bodyid[hand_geom]))
        # moving the hand point along the outward normal reduces the depth
        rows.append(-sign * (c.frame[:3] @ jacp))
        depths.append(depth - allowed_m)
    return np.array(depths), np.array(rows).reshape(len(rows), model.nv), deepest


def clear_object(
    scene: Scene,
    joint_names: list[str],
    q: np.ndarray,
    object_pos_world: np.ndarray,
    object_quat_wxyz: np.ndarray,
    finger_joints: list[str],
    max_penetration_m: float,
) -> ClearanceResult:
    """``q`` (frames, joints, in ``joint_names`` order) with each frame's ``finger_joints`` moved so
    that no hand link is deeper than ``max_penetration_m`` in the object at
    ``object_pos_world[t]``, ``object_quat_wxyz[t]`` (same frames), where the fingers can reach that.
    """
    model = scene.model
    data = mujoco.MjData(model)
    by_name = {model.joint(j).name: k for k, j in enumerate(scene.hand_joint_ids)}
    missing = [n for n in joint_names if n not in by_name]
    if missing:
        raise ValueError(f"joints {missing} are not in the scene's hand; it has {sorted(by_name)}")
    qpos_adr = np.array([scene.hand_qpos_adr[by_name[n]] for n in joint_names])
    dof_adr = np.array([scene.hand_dof_adr[by_name[n]] for n in joint_names])
    moving = set(finger_joints)
    free = np.array([n in moving for n in joint_names])
    jnt = [scene.hand_joint_ids[by_name[n]] for n in joint_names]
    limited = model.jnt_limited[jnt].astype(bool)
    lower = np.where(limited, model.jnt_range[jnt, 0], -np.inf)[free]
    upper = np.where(limited, model.jnt_range[jnt, 1], np.inf)[free]
    a = scene.object_qpos_adr
    out = np.array(q, dtype=float, copy=True)
    before = np.zeros(len(q))
    after = np.zeros(len(q))
    offset = np.zeros(int(free.sum()))  # warm start: the previous frame's correction
    for t in range(len(q)):
        target = out[t, free].copy()
        data.qpos[a : a + 3] = object_pos_world[t]
        data.qpos[a + 3 : a + 7] = object_quat_wxyz[t]
        data.qpos[qpos_adr] = out[t]
        x = target
        depth, jac, after[t] = _settle(scene, data, qpos_adr[free], x, max_penetration_m)
        before[t] = after[t]
        merit = _merit(depth, x, target)
        if depth.size:  # start from the previous frame's correction where that is better
            warm = np.clip(target + offset, lower, upper)
            found = _settle(scene, data, qpos_adr[free], warm, max_penetration_m)
            if _merit(found[0], warm, target) < merit:
                x, merit = warm, _merit(found[0], warm, target)
                depth, jac, after[t] = found
        for _ in range(ITERATIONS):
            if depth.size == 0:
                break
            J = jac[:, dof_adr[free]]
            H = J.T @ J + STAY_WEIGHT * np.eye(J.shape[1])
            step = -np.linalg.solve(H, J.T @ depth + STAY_WEIGHT * (x - target))
            # contacts leave and enter the active set between steps, so a full Gauss-Newton step
            # can overshoot into another part of the object: halve it until the merit falls
            for _ in range(HALVINGS):
                x_new = np.clip(x + step, lower, upper)
                found = _settle(scene, data, qpos_adr[free], x_new, max_penetration_m)
                merit_new = _merit(found[0], x_new, target)
                if merit_new < merit:
                    break
                step *= 0.5
            else:
                break
            x, merit = x_new, merit_new
            depth, jac, after[t] = found
        offset = x - target
        out[t, free] = x
    return ClearanceResult(q=out, depth_before_m=before, depth_after_m=after)
