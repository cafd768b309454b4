"""Joint angle -> control signal conversion (paper A.2, after DexMV).

1. Fit the discrete retargeted sequence Q with a quintic B-spline whose third
   derivative is penalised (P-spline: third differences of the coefficients),
   giving a smooth, continuous q(t) with analytic q'(t) and q''(t).
2. Inverse dynamics: tau(t) = mj_inverse(q, q', q'') on the floating hand alone.
   This includes gravity (or the model's gravity compensation, if the hand YAML
   enables it) and passive forces: that is the paper's gravity correction.
3. Convert tau into the position-actuator targets that produce it: for an
   affine actuator force f = g*ctrl + b0 + b1*q + b2*q' acting through its
   moment arm, solve the actuator forces from tau (least squares over the
   actuated dofs) and invert the affine law; clip to ctrlrange.
4. Sample at the control rate F into A_primary.

Choices where the paper is silent:

- Inverse dynamics runs with contacts disabled: retargeted fingers may overlap
  each other, and contact forces between them are not something the motors
  should produce.
- A_primary[s] is held for the whole control period [t_s, t_s + 1/F), so it is
  computed for the middle of that period (``zoh_lead`` = 0.5 of a period); held
  at t_s exactly, a position servo lags the motion by half a period on average.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import mujoco
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from pkda_datagen.errors import SimulationError

if TYPE_CHECKING:  # imported where used: the manifest imports this module for its settings only
    from scipy.interpolate import BSpline


class ControlSettings(BaseModel):
    """Settings of the primary control (manifest ``control:``)."""

    model_config = ConfigDict(extra="forbid")

    control_rate_hz: int = Field(default=50, ge=1, le=1000)
    spline_degree: int = Field(default=5, ge=1, le=5)
    jerk_penalty: float = Field(default=1.0e-2, ge=0, le=1e6)
    feedforward: bool = True
    zoh_lead: float = Field(default=0.5, ge=0, le=1)


@dataclass
class JointTrajectory:
    """q(t) as a smoothing spline with its analytic derivatives."""

    spline: BSpline
    t_end: float

    def q(self, t: np.ndarray) -> np.ndarray:
        return self.spline(np.clip(t, 0.0, self.t_end))

    def qd(self, t: np.ndarray) -> np.ndarray:
        return self.spline.derivative(1)(np.clip(t, 0.0, self.t_end))

    def qdd(self, t: np.ndarray) -> np.ndarray:
        return self.spline.derivative(2)(np.clip(t, 0.0, self.t_end))


def fit_min_jerk(
    q: np.ndarray, fps: float, degree: int = 5, jerk_penalty: float = 1e-2
) -> JointTrajectory:
    """Penalised least-squares B-spline fit of Q (T, D) sampled at ``fps``.

    Knots sit on the frame times; the penalty is ``jerk_penalty`` times the squared
    third differences of the coefficients, a discrete form of the integral of
    q'''(t)^2.  ``jerk_penalty = 0`` interpolates (up to the spline's freedom).
    """
    from scipy.interpolate import BSpline

    T = q.shape[0]
    h = 1.0 / fps
    t_data = np.arange(T) * h
    t_end = t_data[-1]
    knots = np.arange(-degree, T + degree) * h
    knots = np.concatenate([[knots[0]], knots[1:]])
    basis = BSpline.design_matrix(t_data, knots, degree).toarray()
    n = basis.shape[1]
    d3 = np.diff(np.eye(n), n=3, axis=0)
    lhs = basis.T @ basis + jerk_penalty * (d3.T @ d3) + 1e-10 * np.eye(n)
    coef = np.linalg.solve(lhs, basis.T @ q)
    return JointTrajectory(BSpline(knots, coef, degree, extrapolate=False), t_end)


def control_times(duration_s: float, rate_hz: float) -> np.ndarray:
    return np.arange(int(np.floor(duration_s * rate_hz + 1e-9)) + 1) / rate_hz


def _dense_moment(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    moment = np.zeros((model.nu, model.nv))
    mujoco.mju_sparse2dense(
        moment, data.actuator_moment, data.moment_rownnz, data.moment_rowadr, data.moment_colind
    )
    return moment


def primary_control(
    model: mujoco.MjModel,
    traj: JointTrajectory,
    times: np.ndarray,
    feedforward: bool = True,
    lead_s: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """A_primary (S, nu) for a floating-hand model and the joint trajectory q(times) (S, nq).

    The targets are computed for ``times + lead_s`` (see the module docstring).
    """
    if model.nq != model.nv:
        raise SimulationError("primary_control expects a hand model with hinge/slide joints only")
    saved_flags = model.opt.disableflags
    model.opt.disableflags = saved_flags | mujoco.mjtDisableBit.mjDSBL_CONTACT
    try:
        ctrl = _targets(model, traj, times + lead_s, feedforward)
    finally:
        model.opt.disableflags = saved_flags
    return ctrl, traj.q(times)


def _targets(
    model: mujoco.MjModel, traj: JointTrajectory, times: np.ndarray, feedforward: bool
) -> np.ndarray:
    data = mujoco.MjData(model)
    q_all, qd_all, qdd_all = traj.q(times), traj.qd(times), traj.qdd(times)
    ctrl = np.zeros((len(times), model.nu))
    gain = model.actuator_gainprm[:, 0]
    bias = model.actuator_biasprm[:, :3]
    for s in range(len(times)):
        data.qpos[:] = q_all[s]
        data.qvel[:] = qd_all[s] if feedforward else 0.0
        data.qacc[:] = qdd_all[s] if feedforward else 0.0
        mujoco.mj_inverse(model, data)
        moment = _dense_moment(model, data)
        tau = data.qfrc_inverse.copy()
        force, *_ = np.linalg.lstsq(moment.T, tau, rcond=None)
        length = data.actuator_length
        velocity = moment @ data.qvel
        ctrl[s] = (force - bias[:, 0] - bias[:, 1] * length - bias[:, 2] * velocity) / gain
    low, high = model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1]
    limited = model.actuator_ctrllimited.astype(bool)
    ctrl[:, limited] = np.clip(ctrl[:, limited], low[limited], high[limited])
    if not np.all(np.isfinite(ctrl)):
        raise SimulationError("primary control is not finite (inverse dynamics failed)")
    return ctrl
