"""One whole episode's controller: approach on A_primary, grasp with the residual policy, then
the Wrist Trajectory Planner carrying the object (:class:`PhaseController`).

Steps ``[0, p)`` apply A_primary, ``[p, h)`` the deterministic policy (A_primary + residual),
``[h, S)`` the carry (:class:`~pkda_datagen.adapt.carry.WristCarry`: the planner moves the wrist,
the fingers hold the last grasp targets plus a squeeze); ``h`` is the hand-over step
(:func:`clipped_handover`).  With a trained carry (``adapt.carry_s`` > 0) the policy's finger
residual is applied on top up to the end of the carry window (:attr:`GraspTask.carry_end_step`),
as in the ContactAdapt episode it was trained on, and its last value is kept after that.

``T_grasp`` for the planner is the wrist pose *commanded* at the last RL step
(the servo target, not the sagging measured pose), so the commanded signal is
continuous at the hand-over and keeps the servo's static offset against gravity
and grip forces; ``o_grasp`` is the simulated object pose at the hand-over.
"""

from __future__ import annotations

import mujoco
import numpy as np

from pkda_datagen.adapt.carry import WristCarry
from pkda_datagen.adapt.env import GraspTask


def clipped_handover(task: GraspTask, handover_step: int | None) -> int:
    """The first step on the planner: ``handover_step`` kept within the grasp phase
    ``[pregrasp, end_step]``, the end of the grasp phase when None."""
    g = int(task.config.end_step)
    return g if handover_step is None else int(np.clip(handover_step, task.pregrasp_step, g))


class PhaseController:
    """Approach on A_primary, grasp with the policy, then the carry (see the module docstring)."""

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
        self.carry: WristCarry | None = None
        self.last_ctrl: np.ndarray | None = None
        self.ctrl_before_last: np.ndarray | None = None
        self.velocity_filter = task.velocity_filter()  # the training env's, step for step

    @property
    def pregrasp_step(self) -> int:
        return self.task.pregrasp_step

    @property
    def grasp_end_step(self) -> int:
        """The first step on the planner (the hand-over)."""
        return self.handover

    def _policy_action(self, s: int, data: mujoco.MjData) -> np.ndarray:
        task = self.task  # ``data`` is forwarded (start_data, rollout.step_control)
        if self.policy is None:
            return np.zeros(task.num_actuators)
        delta, _ = self.policy.predict(
            task.observe(data, s, self.velocity_filter), deterministic=True
        )
        return np.asarray(delta, float)

    def __call__(self, s: int, data: mujoco.MjData) -> np.ndarray:
        task = self.task
        if s < self.pregrasp_step:
            ctrl = task.primary_at(s).copy()
        elif s < self.grasp_end_step:
            ctrl = task.compose_ctrl(s, self._policy_action(s, data))
        else:
            if self.carry is None:
                commanded = self.last_ctrl if self.last_ctrl is not None else task.primary_at(s)
                self.carry = WristCarry(
                    task,
                    self.planner_settings,
                    self.ref_pos,
                    self.ref_quat,
                    s,
                    data,
                    commanded,
                    self.ctrl_before_last if self.last_ctrl is not None else None,
                )
            trained = task.carry_steps > 0 and self.policy is not None and s < task.carry_end_step
            ctrl = self.carry.ctrl(s, self._policy_action(s, data) if trained else None)
        self.ctrl_before_last, self.last_ctrl = self.last_ctrl, ctrl
        return ctrl
