"""Execution noise for the variants' replays (``variants.execution_noise_rad`` and
``execution_noise_m``, off by default).

A policy trained by imitation drifts from the states of its training episodes and was never shown
how to come back (DART, Laskey et al. 2017: "disturbances for augmenting robot trajectories").  Our
variants are played by a closed-loop expert, the stored residual policy and the Wrist Trajectory
Planner, so they can show it: the hand executes the expert's targets plus a temporally correlated
Gaussian disturbance, the expert sees the disturbed states and corrects, and the episode records the
expert's own, undisturbed targets as its ``action``.  The dataset then pairs off-nominal states with
corrective actions.  A variant is still judged on what the hand did (the disturbed execution).

The disturbance is an AR(1) (discretised Ornstein-Uhlenbeck) process per actuator, stationary
standard deviation ``execution_noise_rad`` for an actuator that drives an angle (a hinge, or a
tendon of coupled hinges) and ``execution_noise_m`` for one that drives a slide (the wrist mount's
translation), correlation time ``execution_noise_correlation_s``; the executed target is clipped to
the actuator's control range.  Physical units, not a fraction of the range: the mount's ranges
(metres, whole turns) are far wider than any disturbance a grasp should recover from.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class ExecutionNoise:
    """``noise(s, ctrl)``: the targets the hand executes at control step ``s`` for the expert's
    ``ctrl`` (see the module docstring).  Steps must come in order from 0; a new instance per
    episode."""

    std: np.ndarray  # (nu,), each actuator's stationary standard deviation, its control units
    correlation_s: float
    ctrl_range: np.ndarray  # (nu, 2), each actuator's [low, high]
    control_rate_hz: float
    rng: np.random.Generator
    _state: np.ndarray | None = field(default=None, init=False, repr=False)
    _next_step: int = field(default=0, init=False, repr=False)
    _decay: float = field(default=0.0, init=False, repr=False)  # the AR(1) coefficient per step

    def __post_init__(self) -> None:
        self.std = np.asarray(self.std, dtype=float)
        self.ctrl_range = np.asarray(self.ctrl_range, dtype=float)
        if self.ctrl_range.shape != (self.std.shape[0], 2):
            raise ValueError(
                f"ctrl_range must be (nu, 2) for {self.std.shape[0]} actuators, got "
                f"{self.ctrl_range.shape}"
            )
        if np.any(self.std < 0) or self.correlation_s <= 0 or self.control_rate_hz <= 0:
            raise ValueError(
                "execution noise needs std >= 0, correlation_s > 0 and a positive control rate; "
                f"got {self.std}, {self.correlation_s}, {self.control_rate_hz}"
            )
        self._decay = float(np.exp(-1.0 / (self.control_rate_hz * self.correlation_s)))

    def __call__(self, s: int, ctrl: np.ndarray) -> np.ndarray:
        if s != self._next_step:
            raise ValueError(f"execution noise asked for step {s}, expected {self._next_step}")
        self._next_step += 1
        std = self.std
        if self._state is None:  # start in the stationary distribution
            self._state = std * self.rng.standard_normal(std.shape)
        else:
            a = self._decay
            self._state = a * self._state + np.sqrt(1 - a * a) * std * self.rng.standard_normal(
                std.shape
            )
        return np.clip(ctrl + self._state, self.ctrl_range[:, 0], self.ctrl_range[:, 1])


def actuator_noise_std(model, noise_rad: float, noise_m: float) -> np.ndarray:
    """Each actuator's standard deviation: ``noise_m`` for one whose transmission is a slide joint,
    ``noise_rad`` for every other (hinges, tendons of coupled hinges).  Every actuator must be
    control-limited (the disturbed targets are clipped to the range)."""
    import mujoco

    if not np.all(model.actuator_ctrllimited):
        free = [
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, i)
            for i in np.flatnonzero(~np.asarray(model.actuator_ctrllimited, dtype=bool))
        ]
        raise ValueError(f"execution noise needs control-limited actuators; these are not: {free}")
    std = np.full(model.nu, float(noise_rad))
    for i in range(model.nu):
        if model.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_JOINT:
            joint = model.actuator_trnid[i, 0]
            if model.jnt_type[joint] == mujoco.mjtJoint.mjJNT_SLIDE:
                std[i] = float(noise_m)
    return std
