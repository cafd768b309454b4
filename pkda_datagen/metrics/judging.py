"""The judge: one rollout's :class:`~pkda_datagen.records.Verdict` (Ep, Er, SR Grasp, SR Follow, TSR)."""

from __future__ import annotations

import numpy as np

from pkda_datagen.metrics.config import MetricsConfig
from pkda_datagen.metrics.hold import (
    follow_failure,
    held_mask,
    rollout_end_step,
    sustained,
    target_frame,
)
from pkda_datagen.metrics.intention import intentions_at_rate, normalised_dtw
from pkda_datagen.poses import (
    quat_geodesic_rad,
)
from pkda_datagen.records import Episode, Verdict


def _finite_prefix(pos: np.ndarray, quat: np.ndarray) -> int:
    """Number of leading steps whose pose is finite."""
    bad = ~(np.all(np.isfinite(pos), axis=1) & np.all(np.isfinite(quat), axis=1))
    nonfinite = np.flatnonzero(bad)
    return int(nonfinite[0]) if nonfinite.size else int(pos.shape[0])


def judge(episode: Episode, cfg: MetricsConfig, tsr_rate_hz: float) -> Verdict:
    """The paper's metrics for one simulated rollout.

    - **Ep** (m): mean over steps of ``||pos_sim - pos_ref||``; **Er** (deg): mean
      over steps of the geodesic distance (:func:`quat_geodesic_rad`). Steps whose
      simulated pose is non-finite are left out (NaN if none is finite). A
      rollout that ended early (diverged, or the object left the table)
      repeats its last state, so a falling object adds no metres.
    - **held(t)**: :func:`held_mask`.
    - **SR Grasp**: at some step the object is held and within
      ``cfg.grasp_target_tolerance_m`` of the target position, the reference
      position at :func:`target_frame`, and that step belongs to an uninterrupted
      hold of at least ``cfg.grasp_hold_s``.
    - **SR Follow**: SR Grasp, and no :func:`follow_failure` after the first
      successful grasp step (no drop, throw, slip, lag, object leaving the
      resting reference, fall off the table or divergence). Its time and cause
      are the Verdict's ``drop_time_s`` and ``drop_cause``.
    - **TSR**: the reference and the simulated object trajectories are resampled
      to ``tsr_rate_hz`` (:func:`~pkda_datagen.poses.resample_pose`), coded
      (:func:`~pkda_datagen.metrics.intention.code_intentions`), compared
      (:func:`~pkda_datagen.metrics.intention.normalised_dtw`); success when
      the distance is below ``cfg.dtw_threshold`` and the simulation did not
      diverge. Only the finite prefix of the simulated trajectory is coded.
      Exactly the paper's metric: a drop can pass it.
    - **fingertip_error_mm**: mean over steps and fingers of
      ``||fingertips_world - human_fingertips_world||`` in mm (NaN without fingers).

    ``failure_reasons`` lists, in words, each criterion that failed.
    """
    t = np.asarray(episode.time_s, dtype=float)
    pos = np.asarray(episode.object_pos_world, dtype=float)
    quat = np.asarray(episode.object_quat_wxyz, dtype=float)
    ref_pos = np.asarray(episode.ref_object_pos_world, dtype=float)
    ref_quat = np.asarray(episode.ref_object_quat_wxyz, dtype=float)
    steps = t.shape[0]
    for name, arr, shape in (
        ("object_pos_world", pos, (steps, 3)),
        ("object_quat_wxyz", quat, (steps, 4)),
        ("ref_object_pos_world", ref_pos, (steps, 3)),
        ("ref_object_quat_wxyz", ref_quat, (steps, 4)),
    ):
        if arr.shape != shape:
            raise ValueError(f"Episode.{name} must have shape {shape}, got {arr.shape}")
    if steps == 0:
        raise ValueError("Episode has no steps")

    reasons: list[str] = list(getattr(episode, "failure_hints", []) or [])
    ended = rollout_end_step(episode)
    if ended is not None:
        reasons.append(f"{episode.stop_reason or 'simulation diverged'} at t={t[ended]:.2f} s")

    # Ep / Er
    finite = np.all(np.isfinite(pos), axis=1) & np.all(np.isfinite(quat), axis=1)
    if finite.any():
        ep_m = float(np.mean(np.linalg.norm(pos[finite] - ref_pos[finite], axis=1)))
        er_deg = float(np.degrees(np.mean(quat_geodesic_rad(quat[finite], ref_quat[finite]))))
    else:
        ep_m = er_deg = float("nan")

    held = held_mask(episode)
    pos_or_zero = np.where(finite[:, None], pos, 0.0)

    # SR Grasp
    target_pos = ref_pos[target_frame(ref_pos, cfg.target_deviation_m)]
    dist_target = np.where(finite, np.linalg.norm(pos_or_zero - target_pos, axis=1), np.inf)
    grasped = sustained(held, t, cfg.grasp_hold_s) & (dist_target <= cfg.grasp_target_tolerance_m)
    sr_grasp = bool(grasped.any())
    tol = cfg.grasp_target_tolerance_m
    if not sr_grasp:
        if held.any():
            reasons.append(
                f"never held within {tol:g} m of target "
                f"(closest while held: {float(dist_target[held].min()):.3f} m)"
            )
        else:
            reasons.append(f"never held within {tol:g} m of target (never held off the table)")

    # SR Follow
    sr_follow = False
    drop_time_s, drop_cause = float("nan"), ""
    if sr_grasp:
        failure = follow_failure(episode, int(np.flatnonzero(grasped)[0]), cfg)
        if failure is None:
            sr_follow = not episode.diverged
        else:
            drop_time_s, drop_cause = float(t[failure.step]), failure.cause
            if failure.cause not in ("fell_off_table", "diverged"):  # already in the reasons
                reasons.append(failure.message)

    # TSR
    n_ok = _finite_prefix(pos, quat)
    intentions_human = intentions_at_rate(t, ref_pos, ref_quat, tsr_rate_hz, cfg)
    intentions_robot = intentions_at_rate(t[:n_ok], pos[:n_ok], quat[:n_ok], tsr_rate_hz, cfg)
    dtw = normalised_dtw(intentions_human, intentions_robot)
    tsr_success = bool(dtw < cfg.dtw_threshold) and not episode.diverged
    if dtw >= cfg.dtw_threshold:
        reasons.append(f"TSR DTW {dtw:.2f} >= {cfg.dtw_threshold:g}")

    # fingertip error
    tips = np.asarray(episode.fingertips_world, dtype=float)
    human_tips = np.asarray(episode.human_fingertips_world, dtype=float)
    if tips.size and tips.shape == human_tips.shape:
        errors = np.linalg.norm(tips - human_tips, axis=-1)
        errors = errors[np.isfinite(errors)]
        fingertip_error_mm = float(1000.0 * errors.mean()) if errors.size else float("nan")
    elif tips.shape != human_tips.shape:
        raise ValueError(
            f"Episode.fingertips_world {tips.shape} and human_fingertips_world "
            f"{human_tips.shape} differ in shape"
        )
    else:
        fingertip_error_mm = float("nan")

    return Verdict(
        sr_grasp=sr_grasp,
        sr_follow=sr_follow,
        ep_m=ep_m,
        er_deg=er_deg,
        intentions_human=intentions_human,
        intentions_robot=intentions_robot,
        dtw_distance=dtw,
        tsr_success=tsr_success,
        tsr_rate_hz=float(tsr_rate_hz),
        fingertip_error_mm=fingertip_error_mm,
        failure_reasons=reasons,
        drop_time_s=drop_time_s,
        drop_cause=drop_cause,
        diverged=bool(episode.diverged),
    )
