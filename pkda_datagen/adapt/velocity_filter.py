"""The joint velocities the residual policy observes, low-pass filtered (ours, off by default).

A finger striking the object makes the hand's joint velocities jump within one physics step, and
the trained residual's largest sensitivity is to them (``docs/variants.md``, "How small a change
loses a grasp"): two rollouts that touch a millisecond apart see very different inputs. With
``adapt.joint_velocity_filter_s`` = tau > 0 the observation carries an exponential moving average
of the velocities instead, updated once per control step (period dt) with weight dt / (tau + dt)
and started at the first observed velocity of the episode. The training env and the whole
episode's controller each keep one filter per episode, so the policy sees the same signal in
both. tau = 0 passes the velocities through unchanged (the paper's S_t).
"""

from __future__ import annotations

import numpy as np


class JointVelocityFilter:
    """An exponential moving average of the joint velocities, one update per control step."""

    def __init__(self, time_constant_s: float, control_rate_hz: float) -> None:
        if time_constant_s < 0 or control_rate_hz <= 0:
            raise ValueError(
                f"a velocity filter needs time_constant_s >= 0 and control_rate_hz > 0, got "
                f"{time_constant_s} and {control_rate_hz}"
            )
        dt = 1.0 / control_rate_hz
        self.weight = dt / (time_constant_s + dt)  # 1.0: no filtering
        self.state: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the episode: the next velocity starts the average."""
        self.state = None

    def __call__(self, velocity: np.ndarray) -> np.ndarray:
        """The filtered velocity after observing ``velocity`` at this control step."""
        velocity = np.asarray(velocity, dtype=np.float64)
        if self.state is None or self.weight >= 1.0:
            self.state = velocity.copy()
        else:
            self.state = self.state + self.weight * (velocity - self.state)
        return self.state.copy()
