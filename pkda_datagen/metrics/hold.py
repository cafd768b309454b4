"""The judge's predicates on a rollout: the grasp target (``o_target``), "held", sustained runs, the
slip in the wrist frame and the first SR Follow failure.  The env, the trainer, the transfer, the
recordings and the summary all call these, so "held" has one definition."""

from __future__ import annotations

import math
from typing import NamedTuple, cast

import numpy as np

from pkda_datagen.metrics.config import MetricsConfig
from pkda_datagen.poses import (
    object_to_world,
    world_to_object,
)
from pkda_datagen.records import Episode


def target_frame(
    ref_pos_world: np.ndarray,
    deviation_m: float = MetricsConfig.model_fields["target_deviation_m"].default,
) -> int:
    """Index of the paper's o_target in a reference object trajectory ``(T, 3)``.

    o_target is "the pose where the object deviates from its initial position by
    0.1 m for the first time": the first index ``t`` with
    ``||pos_t - pos_0|| >= deviation_m``. If the object never deviates that far
    (the paper is silent), the index of the maximum deviation is returned (the
    first one on ties), so a trajectory that barely moves still has a target.
    """
    pos = np.asarray(ref_pos_world, dtype=float)
    if pos.ndim != 2 or pos.shape[1] != 3 or pos.shape[0] == 0:
        raise ValueError(f"ref_pos_world must have shape (T>0, 3), got {pos.shape}")
    deviation = np.linalg.norm(pos - pos[0], axis=1)
    reached = np.flatnonzero(deviation >= deviation_m)
    if reached.size:
        return int(reached[0])
    return int(np.argmax(deviation))


def sustained(mask: np.ndarray, time_s: np.ndarray, min_duration_s: float) -> np.ndarray:
    """Steps of ``mask`` that belong to an uninterrupted run lasting at least ``min_duration_s``."""
    out = np.zeros_like(mask, dtype=bool)
    n = len(mask)
    i = 0
    while i < n:
        if not mask[i]:
            i += 1
            continue
        j = i
        while j + 1 < n and mask[j + 1]:
            j += 1
        if time_s[j] - time_s[i] >= min_duration_s - 1e-9:
            out[i : j + 1] = True
        i = j + 1
    return out


def held_from_contacts(hand_object_contact, object_table_contact):
    """The judge's "held": some hand geom touches the object and the table does not carry it.

    Works on bools or on arrays of flags; :func:`held_mask` (recorded Episodes) and the
    ContactAdapt env (live states, :mod:`pkda_datagen.contacts`) both call it.
    """
    return np.logical_and(hand_object_contact, np.logical_not(object_table_contact))


def held_mask(episode: Episode) -> np.ndarray:
    """The judge's "held" per step, the one definition every stage uses.

    ``held(t) = hand_object_contact[t] and not object_table_contact[t]`` and the
    simulated object pose is finite: some hand geom touches the object and the
    table does not carry it.
    """
    steps = episode.num_steps
    pos = np.asarray(episode.object_pos_world, dtype=float)
    quat = np.asarray(episode.object_quat_wxyz, dtype=float)
    finite = np.all(np.isfinite(pos), axis=1) & np.all(np.isfinite(quat), axis=1)
    hand = np.asarray(episode.hand_object_contact, dtype=bool).reshape(steps)
    table = np.asarray(episode.object_table_contact, dtype=bool).reshape(steps)
    return held_from_contacts(hand, table) & finite


def lost_hold(not_held: np.ndarray, time_s: np.ndarray, cfg: MetricsConfig) -> np.ndarray:
    """The steps of ``not_held`` that SR Follow reads as a lost hold: all of them with
    ``cfg.drop_min_s`` 0, else those in an uninterrupted run lasting at least that long."""
    mask = np.asarray(not_held, dtype=bool)
    if cfg.drop_min_s <= 0:
        return mask
    return sustained(mask, np.asarray(time_s, dtype=float), cfg.drop_min_s)


def slip_in_wrist_m(episode: Episode, since_step: int) -> np.ndarray | None:
    """How far (m) the grip point moved in the wrist frame since ``since_step``, per step.

    The grip point is the object point under the robot fingertips at ``since_step``
    (the mean of the fingertips touching the object then, all fingertips when none
    does), fixed in the object frame.  The Wrist Trajectory Planner carries the
    object assuming it does not slide in the hand, so this is what a slow slip looks
    like while contact is kept; a long object turning about the grip (a flute
    swinging in the fingers) does not move it.  None for an episode recorded
    without the wrist pose.
    """
    steps = episode.num_steps
    wrist_pos = np.asarray(episode.wrist_pos_world, dtype=float)
    if wrist_pos.shape != (steps, 3):
        return None
    obj_pos = np.asarray(episode.object_pos_world, dtype=float)
    obj_quat = np.asarray(episode.object_quat_wxyz, dtype=float)
    tips = np.asarray(episode.fingertips_world, dtype=float)
    if tips.ndim == 3 and tips.shape[0] == steps and tips.shape[1] > 0:
        touching = np.asarray(episode.fingertip_contact, dtype=bool)[since_step]
        grip_world = (
            tips[since_step][touching].mean(axis=0)
            if touching.any()
            else tips[since_step].mean(axis=0)
        )
    else:
        grip_world = obj_pos[since_step]
    grip_obj = world_to_object(grip_world[None], obj_pos[since_step], obj_quat[since_step])[0]
    grip_now = object_to_world(grip_obj[None], obj_pos, obj_quat)  # (S, 1, 3)
    in_wrist = world_to_object(
        grip_now, wrist_pos, np.asarray(episode.wrist_quat_wxyz, dtype=float)
    )[:, 0]
    return np.linalg.norm(in_wrist - in_wrist[since_step], axis=1)


class FollowFailure(NamedTuple):
    """The first step at which SR Follow failed: ``step``, ``cause`` (one word) and ``message``."""

    step: int
    cause: str
    message: str


def follow_failure(episode: Episode, first_grasp: int, cfg: MetricsConfig) -> FollowFailure | None:
    """Why the object was not held through the demonstration after ``first_grasp`` (None: it was).

    Our reading of SR Follow ("held stably without dropping it throughout"),
    checked at every step after the first successful grasp step:

    - while the reference object is lifted (its z above its initial z by more
      than ``cfg.lifted_height_m``) the simulated object must be held
      (:func:`held_mask`; ``dropped`` otherwise: a drop or a throw, not held for
      ``cfg.drop_min_s``, :func:`lost_hold`), must not
      have moved more than ``cfg.slip_tolerance_m`` in the wrist frame
      (``slipped``: a slow slip with contact kept), and must stay within
      ``cfg.follow_tolerance_m`` of the reference position (``lagged``);
    - while the reference rests (e.g. after it is put down) releasing is
      allowed, but a released object must stay within ``cfg.follow_tolerance_m``
      of the reference (``left_reference``: thrown away at the end, pushed off);
      an object still held there may be anywhere (e.g. carried above a reference
      the human slides along the table);
    - a rollout that ended because the object left the table, below it or past
      its edge (``fell_off_table``), or the simulation diverged (``diverged``) fails at
      the step it ended, if nothing failed earlier.
    """
    steps = episode.num_steps
    t = np.asarray(episode.time_s, dtype=float)
    pos = np.asarray(episode.object_pos_world, dtype=float)
    ref_pos = np.asarray(episode.ref_object_pos_world, dtype=float)
    held = held_mask(episode)
    finite = np.all(np.isfinite(pos), axis=1)
    dist_ref = np.where(
        finite, np.linalg.norm(np.where(finite[:, None], pos, 0.0) - ref_pos, axis=1), np.inf
    )
    lifted = ref_pos[:, 2] - ref_pos[0, 2] > cfg.lifted_height_m
    after = np.arange(steps) > first_grasp
    slip = slip_in_wrist_m(episode, first_grasp)
    slipped = np.zeros(steps, bool) if slip is None else (slip > cfg.slip_tolerance_m)
    after &= finite  # a non-finite pose is a divergence, checked below
    checks = (
        (
            "dropped",
            lost_hold(after & lifted & ~held, t, cfg),
            lambda k: f"dropped at t={t[k]:.2f} s",
        ),
        (
            "slipped",
            after & lifted & held & slipped,
            # called only where ``slipped`` holds, so ``slip`` is not None (``slipped`` is all False then)
            lambda k: (
                f"slipped {cast(np.ndarray, slip)[k]:.3f} m > {cfg.slip_tolerance_m:g} m "
                f"in the hand at t={t[k]:.2f} s"
            ),
        ),
        (
            "lagged",
            after & lifted & held & (dist_ref > cfg.follow_tolerance_m),
            lambda k: (
                f"lost the reference by {dist_ref[k]:.3f} m > {cfg.follow_tolerance_m:g} m at t={t[k]:.2f} s"
            ),
        ),
        (
            "left_reference",
            after & ~lifted & ~held & (dist_ref > cfg.follow_tolerance_m),
            lambda k: (
                f"left the resting reference by {dist_ref[k]:.3f} m > {cfg.follow_tolerance_m:g} m "
                f"at t={t[k]:.2f} s"
            ),
        ),
    )
    first: FollowFailure | None = None
    for cause, mask, message in checks:
        hits = np.flatnonzero(mask)
        if hits.size and (first is None or hits[0] < first.step):
            first = FollowFailure(int(hits[0]), cause, message(int(hits[0])))
    ended = rollout_end_step(episode)
    nonfinite = np.flatnonzero((np.arange(steps) > first_grasp) & ~finite)
    if nonfinite.size and (ended is None or nonfinite[0] < ended):
        ended = int(nonfinite[0])
    if ended is not None and (first is None or ended < first.step):
        cause = "fell_off_table" if episode.fell_off_table else "diverged"
        first = FollowFailure(
            ended, cause, f"{episode.stop_reason or 'simulation diverged'} at t={t[ended]:.2f} s"
        )
    return first


def rollout_end_step(episode: Episode) -> int | None:
    """The step a rollout that ended early ended at (None: it ran to the end)."""
    if not (episode.diverged or episode.fell_off_table):
        return None
    if math.isfinite(episode.stopped_at_s):
        return episode.step_at(episode.stopped_at_s)
    return episode.num_steps - 1
