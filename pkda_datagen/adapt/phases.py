"""One whole episode's controller: approach on A_primary, grasp with the residual policy, then
the Wrist Trajectory Planner carrying the object (:class:`PhaseController`).

Steps ``[0, p)`` apply A_primary, ``[p, h)`` the deterministic policy (A_primary + residual),
``[h, S)`` the planner (:mod:`pkda_datagen.plan`) with the fingers holding the last grasp targets
plus a squeeze; ``h`` is the hand-over step (:func:`clipped_handover`).

Squeeze (ours; the paper only says the hand holds the object without sliding):
at the hand-over the finger targets are the last ones applied, pushed further
along their own servo error, ``c + squeeze_gain * (c - q)`` with ``q`` the
measured joint position, each change capped at ``squeeze_max_rad`` and clipped
to the control range, ramped in over ``squeeze_ramp_s``.  A finger pressing on
the object (its target beyond the contact pose) closes harder; a free finger
(target reached, ``c = q``) does not move.  The fingers' position servos have
no force range here, so the cap bounds the extra grip force (``kp`` x cap).
Measurements: ``docs/contactadapt.md``.

``T_grasp`` for the planner is the wrist pose *commanded* at the last RL step
(the servo target, not the sagging measured pose), so the commanded signal is
continuous at the hand-over and keeps the servo's static offset against gravity
and grip forces; ``o_grasp`` is the simulated object pose at step ``g``.
"""

from __future__ import annotations

import mujoco
import numpy as np

from pkda_datagen.adapt.env import GraspTask
from pkda_datagen.plan import (
    WristTrajectoryPlanner,
    accel_limited_step,
    mount_pose,
    object_pose_matrix,
)


def clipped_handover(task: GraspTask, handover_step: int | None) -> int:
    """The first step on the planner: ``handover_step`` kept within the grasp phase
    ``[pregrasp, end_step]``, the end of the grasp phase when None."""
    g = int(task.config.end_step)
    return g if handover_step is None else int(np.clip(handover_step, task.pregrasp_step, g))


class PhaseController:
    """Approach on A_primary, grasp with the policy, then the planner (see the module docstring)."""

    def __init__(
        self,
        task: GraspTask,
        policy,
        planner_settings,
        ref_pos: np.ndarray,
        ref_quat: np.ndarray,
        handover_step: int | None = None,
    ) -> None:
        self.task = task
        self.policy = policy
        self.planner_settings = planner_settings
        self.handover = clipped_handover(task, handover_step)
        self.ref_pos, self.ref_quat = ref_pos, ref_quat
        model = task.scene.model
        mount = task.scene.hand.mount_joints
        self.mount_act = np.array([model.actuator(f"act_{n}").id for n in mount])
        # finger position servos on joints and their joint's qpos address (the squeeze)
        self.finger_act = np.array(task.scene.hand.finger_servo_ids(model), int)
        self.finger_qpos = model.jnt_qposadr[model.actuator_trnid[self.finger_act, 0]]
        self.squeeze = np.zeros(len(self.finger_act))
        self.planner: WristTrajectoryPlanner | None = None
        self.last_ctrl: np.ndarray | None = None
        self.ctrl_before_last: np.ndarray | None = None
        self.mount_prev: np.ndarray | None = None
        self.slide_vel = np.zeros(
            3
        )  # commanded wrist translation velocity (m/s), for max_wrist_accel_m_s2

    @property
    def pregrasp_step(self) -> int:
        return self.task.pregrasp_step

    @property
    def grasp_end_step(self) -> int:
        """The first step on the planner (the hand-over)."""
        return self.handover

    def _squeeze(self, commanded: np.ndarray, data: mujoco.MjData) -> np.ndarray:
        ps = self.planner_settings
        c = commanded[self.finger_act]
        err = c - data.qpos[self.finger_qpos]
        extra = np.clip(ps.squeeze_gain * err, -ps.squeeze_max_rad, ps.squeeze_max_rad)
        low, high = self.task.ctrl_low[self.finger_act], self.task.ctrl_high[self.finger_act]
        return np.clip(c + extra, low, high) - c

    def __call__(self, s: int, data: mujoco.MjData) -> np.ndarray:
        task = self.task
        if s < self.pregrasp_step:
            ctrl = task.primary_at(s).copy()
        elif s < self.grasp_end_step:
            mujoco.mj_forward(task.scene.model, data)
            if self.policy is None:
                delta = np.zeros(task.num_actuators)
            else:
                delta, _ = self.policy.predict(task.observe(data, s), deterministic=True)
            ctrl = task.compose_ctrl(s, delta)
        else:
            if self.planner is None:
                commanded = self.last_ctrl if self.last_ctrl is not None else task.primary_at(s)
                self.mount_prev = commanded[self.mount_act].copy()
                pos, quat = task.object_pose(data)
                self.planner = WristTrajectoryPlanner(
                    ref_pos_world=self.ref_pos,
                    ref_quat_wxyz=self.ref_quat,
                    control_rate_hz=task.control_rate_hz,
                    grasp_step=s,
                    wrist_grasp=mount_pose(self.mount_prev),
                    object_grasp=object_pose_matrix(pos, quat),
                    settings=self.planner_settings,
                )
                self.held_ctrl = commanded.copy()
                self.squeeze = self._squeeze(commanded, data)
                if self.ctrl_before_last is not None and self.last_ctrl is not None:
                    self.slide_vel = (self.last_ctrl - self.ctrl_before_last)[
                        self.mount_act[:3]
                    ] * task.control_rate_hz
            ctrl = self.held_ctrl.copy()
            ramp = self.planner_settings.squeeze_ramp_s * task.control_rate_hz
            u = 1.0 if ramp <= 0 else min(1.0, (s - self.handover + 1) / ramp)
            ctrl[self.finger_act] += u * self.squeeze
            mount_prev = self.mount_prev
            if mount_prev is None:  # set together with the planner, above
                raise RuntimeError("the wrist planner runs without a previous mount target")
            target = self.planner.mount_targets(s, mount_prev)
            a_max = self.planner_settings.max_wrist_accel_m_s2
            if a_max is not None:
                dt = 1.0 / task.control_rate_hz
                target_vel = (target[:3] - self.planner.mount_targets(s - 1, mount_prev)[:3]) / dt
                target[:3], self.slide_vel = accel_limited_step(
                    mount_prev[:3], self.slide_vel, target[:3], target_vel, a_max, dt
                )
            self.mount_prev = target
            ctrl[self.mount_act] = self.mount_prev
            ctrl = np.clip(ctrl, task.ctrl_low, task.ctrl_high)
        self.ctrl_before_last, self.last_ctrl = self.last_ctrl, ctrl
        return ctrl
