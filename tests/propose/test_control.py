"""Primary control (paper A.2): min-jerk fit, its derivatives, and physics tracking of A_primary."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault(
    "MENAGERIE_ROOT", str(Path(__file__).resolve().parents[3] / "shared" / "menagerie")
)

import functools

import mujoco
import numpy as np

from pkda_datagen.hands import load_hand
from pkda_datagen.propose.control import (
    JointTrajectory,
    control_times,
    fit_min_jerk,
    primary_control,
)

FPS = 25.0


def smooth_q(t: np.ndarray, centre: np.ndarray, amplitude: np.ndarray) -> np.ndarray:
    """A smooth joint trajectory (T, D): slow sinusoids with per-joint phase."""
    phase = np.arange(centre.size)
    return centre + amplitude * np.sin(2 * np.pi * 0.5 * t[:, None] + phase)


def test_fit_min_jerk_reproduces_a_smooth_trajectory() -> None:
    t = np.arange(100) / FPS
    q = smooth_q(t, np.zeros(4), np.full(4, 0.5))
    traj = fit_min_jerk(q, FPS)
    assert np.max(np.abs(traj.q(t) - q)) < 2e-3
    inner = t[5:-5]  # end effects of the penalty aside, the velocity is recovered too
    qd_true = 0.5 * 2 * np.pi * 0.5 * np.cos(2 * np.pi * 0.5 * inner[:, None] + np.arange(4))
    assert np.max(np.abs(traj.qd(inner) - qd_true)) < 2e-2


def test_fit_min_jerk_derivatives_match_finite_differences() -> None:
    rng = np.random.default_rng(0)
    q = np.cumsum(rng.normal(scale=0.02, size=(60, 3)), axis=0)
    traj = fit_min_jerk(q, FPS)
    t = np.linspace(0.2, traj.t_end - 0.2, 37)
    h = 1e-5
    np.testing.assert_allclose(
        traj.qd(t), (traj.q(t + h) - traj.q(t - h)) / (2 * h), rtol=1e-5, atol=1e-6
    )
    np.testing.assert_allclose(
        traj.qdd(t), (traj.qd(t + h) - traj.qd(t - h)) / (2 * h), rtol=1e-5, atol=1e-4
    )


@functools.lru_cache(maxsize=None)
def adroit_trajectory() -> JointTrajectory:
    """The fitted q(t) of a real retargeted demonstration (GRAB mug_drink3 on Adroit).

    A real motion, not independent joint sinusoids: those drive Adroit's fingers
    into each other and against its coupling tendons, which no controller tracks.
    """
    from pkda_datagen.propose.retarget import Retargeter
    from pkda_datagen.sources import load_demonstration
    from pkda_datagen.sources.grab_myodm import GrabMyoDMInput

    demo = load_demonstration(GrabMyoDMInput(kind="grab-myodm", task="mug_drink3"), "test-control")
    result = Retargeter(load_hand("adroit")).retarget(demo)
    return fit_min_jerk(result.q, demo.fps)


def track(model: mujoco.MjModel, traj: JointTrajectory, feedforward: bool) -> np.ndarray:
    """Physics rollout of A_primary (zero-order hold per control step); |q - q_fit| (S, nq)."""
    rate = 50.0
    times = control_times(traj.t_end, rate)
    ctrl, q_ref = primary_control(model, traj, times, feedforward=feedforward)
    data = mujoco.MjData(model)
    data.qpos[:] = traj.q(times[:1])[0]
    data.qvel[:] = traj.qd(times[:1])[0] if feedforward else 0.0
    substeps = int(round(1.0 / (rate * model.opt.timestep)))
    errors = np.zeros_like(q_ref)
    for s in range(len(times)):
        errors[s] = np.abs(data.qpos - q_ref[s])
        data.ctrl[:] = ctrl[s]
        for _ in range(substeps):
            mujoco.mj_step(model, data)
    assert np.all(np.isfinite(data.qpos))
    return errors


def test_primary_control_tracks_the_fit_on_floating_adroit() -> None:
    # Contacts off: retargeting ignores self-collision, so retargeted fingers may touch;
    # this test checks the conversion q(t) -> A_primary, not collision handling.
    model = load_hand("adroit").compile()
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    traj = adroit_trajectory()
    err = track(model, traj, feedforward=True)
    err_off = track(model, traj, feedforward=False)
    translation, rotation, fingers = err[:, :3].max(), err[:, 3:6].max(), err[:, 6:].max()
    print(
        f"feedforward: mount {1000 * translation:.2f} mm, {rotation:.4f} rad, fingers {fingers:.4f} rad; "
        f"without: {1000 * err_off[:, :3].max():.2f} mm, {err_off[:, 3:6].max():.4f} rad, "
        f"fingers {err_off[:, 6:].max():.4f} rad"
    )
    assert np.median(err[:, :3]) < 3e-3
    assert translation < 2e-2
    assert rotation < 0.05
    assert fingers < 0.05
    assert err.mean() < 0.6 * err_off.mean()
