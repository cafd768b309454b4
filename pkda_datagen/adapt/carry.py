"""The carry after the hand-over: the Wrist Trajectory Planner moves the wrist, the fingers hold the
grasp (:class:`WristCarry`).  One definition, used by the whole episode's controller
(:class:`~pkda_datagen.adapt.phases.PhaseController`) and, when ``adapt.carry_s`` > 0, by the
ContactAdapt episode itself (:class:`~pkda_datagen.adapt.env.ResidualGraspEnv`), so the carry PPO
trains on is the carry the judge sees.

- Wrist: the mount targets of a :class:`~pkda_datagen.plan.WristTrajectoryPlanner` built at the
  hand-over (``T_grasp`` the mount pose *commanded* at the last grasp step, ``o_grasp`` the simulated
  object pose), optionally through the planner's acceleration limit.
- Fingers: the targets applied at the last grasp step plus the squeeze (``plan.squeeze_*``, ramped
  in), plus, when given, a finger residual ``scale * delta`` (the policy's action, wrist part
  ignored: *training the carry*, ours).  Once the residual stops (the end of the carry window) the
  last one applied is kept, so the fingers do not jump open when the window ends.

Squeeze (ours; the paper only says the hand holds the object without sliding): each finger target
is pushed further along its own servo error, ``c + squeeze_gain * (c - q)`` with ``q`` the measured
joint position, each change capped at ``squeeze_max_rad`` and clipped to the control range.  A
finger pressing on the object closes harder; a free finger (``c = q``) does not move.
Measurements: ``docs/contactadapt.md`` and ``docs/hold.md``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco
import numpy as np

from pkda_datagen.plan import (
    PlannerSettings,
    WristTrajectoryPlanner,
    accel_limited_step,
    mount_pose,
    object_pose_matrix,
)

if TYPE_CHECKING:
    from pkda_datagen.adapt.env import GraspTask


def squeeze_offsets(
    settings: PlannerSettings,
    commanded: np.ndarray,
    q_measured: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
) -> np.ndarray:
    """The squeeze added to finger targets ``commanded`` (see the module docstring)."""
    extra = np.clip(
        settings.squeeze_gain * (commanded - q_measured),
        -settings.squeeze_max_rad,
        settings.squeeze_max_rad,
    )
    return np.clip(commanded + extra, low, high) - commanded


class WristCarry:
    """The controls of the carry from hand-over step ``handover`` on (see the module docstring).

    ``commanded``/``commanded_before``: the controls applied at the last two grasp steps (None for
    the one before when there was none); ``data``: the state at the hand-over.
    """

    def __init__(
        self,
        task: GraspTask,
        settings: PlannerSettings,
        ref_pos_world: np.ndarray,
        ref_quat_wxyz: np.ndarray,
        handover: int,
        data: mujoco.MjData,
        commanded: np.ndarray,
        commanded_before: np.ndarray | None,
    ) -> None:
        self.task = task
        self.settings = settings
        self.handover = int(handover)
        model = task.scene.model
        self.mount_act = np.array(
            [model.actuator(f"act_{n}").id for n in task.scene.hand.mount_joints]
        )
        self.hand_act = np.setdiff1d(np.arange(model.nu), self.mount_act)
        self.finger_act = np.array(task.scene.hand.finger_servo_ids(model), int)
        self.finger_qpos = model.jnt_qposadr[model.actuator_trnid[self.finger_act, 0]]
        self.held_ctrl = np.asarray(commanded, float).copy()
        self.mount_prev = self.held_ctrl[self.mount_act].copy()
        pos, quat = task.object_pose(data)
        self.planner = WristTrajectoryPlanner(
            ref_pos_world=ref_pos_world,
            ref_quat_wxyz=ref_quat_wxyz,
            control_rate_hz=task.control_rate_hz,
            grasp_step=self.handover,
            wrist_grasp=mount_pose(self.mount_prev),
            object_grasp=object_pose_matrix(pos, quat),
            settings=settings,
        )
        self.squeeze = squeeze_offsets(
            settings,
            self.held_ctrl[self.finger_act],
            data.qpos[self.finger_qpos],
            task.ctrl_low[self.finger_act],
            task.ctrl_high[self.finger_act],
        )
        # commanded wrist translation velocity (m/s), for max_wrist_accel_m_s2
        self.slide_vel = np.zeros(3)
        if commanded_before is not None:
            self.slide_vel = (self.held_ctrl - commanded_before)[
                self.mount_act[:3]
            ] * task.control_rate_hz
        self.finger_residual = np.zeros(len(self.hand_act))

    def ctrl(self, s: int, finger_delta: np.ndarray | None = None) -> np.ndarray:
        """The controls of carry step ``s``; ``finger_delta`` (the policy's action, nu) sets the
        finger residual, None keeps the last one."""
        task, ps = self.task, self.settings
        ctrl = self.held_ctrl.copy()
        ramp = ps.squeeze_ramp_s * task.control_rate_hz
        u = 1.0 if ramp <= 0 else min(1.0, (s - self.handover + 1) / ramp)
        ctrl[self.finger_act] += u * self.squeeze
        if finger_delta is not None:
            delta = np.clip(np.asarray(finger_delta, float)[self.hand_act], -1.0, 1.0)
            self.finger_residual = task.action_scale[self.hand_act] * delta
        ctrl[self.hand_act] += self.finger_residual
        target = self.planner.mount_targets(s, self.mount_prev)
        a_max = ps.max_wrist_accel_m_s2
        if a_max is not None:
            dt = 1.0 / task.control_rate_hz
            target_vel = (target[:3] - self.planner.mount_targets(s - 1, self.mount_prev)[:3]) / dt
            target[:3], self.slide_vel = accel_limited_step(
                self.mount_prev[:3], self.slide_vel, target[:3], target_vel, a_max, dt
            )
        self.mount_prev = target
        ctrl[self.mount_act] = target
        return np.clip(ctrl, task.ctrl_low, task.ctrl_high)
