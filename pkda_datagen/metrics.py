"""The paper's evaluation metrics (Experiments A and Appendix B.1).

- **Ep** (m) and **Er** (deg): mean object translation / rotation deviation
  between the simulated and the reference (demonstration) object pose.
- **SR Grasp**: the object is held within 0.05 m of the target position.
- **SR Follow**: the object is held stably, without dropping it, throughout the
  manipulation.
- **TSR**: the object trajectory is coded into a sequence of action
  intentions (sliding window, Appendix B.1); the human and robot sequences are
  compared with a normalised DTW distance; the transfer succeeds below 0.3.

Every threshold lives in :class:`MetricsConfig`. Where the paper leaves a choice
open, the docstring of the function that makes it says which choice was made.
Quaternions are wxyz, positions are in the world frame (metres, z up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import NamedTuple, Sequence, cast

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from pkda_datagen.poses import (
    normalise_quat_wxyz,
    object_to_world,
    quat_geodesic_rad,
    quat_wxyz_conjugate,
    quat_wxyz_multiply,
    resample_pose,
    world_to_object,
)
from pkda_datagen.records import Episode, Verdict

# --------------------------------------------------------------------------- config


class MetricsConfig(BaseModel):
    """All thresholds of the metrics; defaults are the paper's where it gives one.

    Paper values: ``tsr_window`` 10 and ``tsr_step`` 5 (frames at the TSR rate),
    ``translation_threshold_m`` 0.03, ``tilt_threshold_deg`` 15,
    ``rotation_threshold_deg`` 5, ``dtw_threshold`` 0.3 (Appendix B.1);
    ``grasp_target_tolerance_m`` 0.05 (SR Grasp); ``target_deviation_m`` 0.1
    (o_target, Method C).

    Ours (the paper is silent): ``lifted_height_m`` 0.02 (the reference object
    counts as lifted above its initial height by more than this; the same 0.02 m
    the paper's lift reward switches at), ``follow_tolerance_m`` 0.10 (how far the
    held object may lag the reference while following), ``noise_amplitude_factor``
    1.5 (a single-window intention segment whose governing feature is below this
    multiple of its threshold is low-amplitude noise), ``grasp_hold_s`` 0.2 (SR
    Grasp needs the object held without interruption for this long, so an object
    flung through the target does not count), ``tsr_rate_hz`` (the rate both
    trajectories are resampled to before intention coding; None: the
    demonstration's own fps, see :meth:`tsr_rate_for`), ``slip_tolerance_m``
    0.05 (how far the held object may move in the wrist frame after the grasp
    before SR Follow calls it a slip: the planner assumes no sliding).

    A frozen pydantic model: it is also the manifest's ``metrics:`` section.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    tsr_window: int = Field(default=10, ge=2, le=10_000)
    tsr_step: int = Field(default=5, ge=1, le=10_000)
    translation_threshold_m: float = Field(default=0.03, gt=0, le=10)
    tilt_threshold_deg: float = Field(default=15.0, gt=0, le=180)
    rotation_threshold_deg: float = Field(default=5.0, gt=0, le=180)
    dtw_threshold: float = Field(default=0.3, gt=0, le=1)
    grasp_target_tolerance_m: float = Field(default=0.05, gt=0, le=10)
    target_deviation_m: float = Field(default=0.1, gt=0, le=10)
    lifted_height_m: float = Field(default=0.02, ge=0, le=10)
    follow_tolerance_m: float = Field(default=0.10, gt=0, le=10)
    noise_amplitude_factor: float = Field(default=1.5, ge=1, le=100)
    grasp_hold_s: float = Field(default=0.2, ge=0, le=60)
    slip_tolerance_m: float = Field(default=0.05, gt=0, le=10)
    tsr_rate_hz: float | None = Field(default=None, gt=0, le=1000)

    def tsr_rate_for(self, demo_fps: float) -> float:
        """The rate to pass :func:`judge` for a demonstration recorded at ``demo_fps``."""
        return self.tsr_rate_hz or demo_fps

    @model_validator(mode="after")
    def _check(self) -> "MetricsConfig":
        """Cross-field rules (each field's own range is in its ``Field``)."""
        if self.tsr_step > self.tsr_window:
            raise ValueError(
                f"tsr_step ({self.tsr_step}) must not exceed tsr_window ({self.tsr_window}): "
                "windows would skip frames"
            )
        return self


class Intention(IntEnum):
    """Semantic action intentions of Appendix B.1."""

    MOTIONLESS = 0
    LIFT = 1
    FALL = 2
    TRANSLATION = 3
    TILT = 4
    ROTATION = 5


def tilt_rotation_rad(q_first_wxyz: np.ndarray, q_last_wxyz: np.ndarray) -> tuple[float, float]:
    """Tilt and rotation angle (radians) of the change from ``q_first`` to ``q_last``.

    The relative rotation is taken in the world frame, ``R_rel = R_last R_first^T``
    (``q_rel = q_last * conj(q_first)``), and decomposed swing-twist about world z:
    ``q_rel = swing * twist`` with ``twist`` about z and ``swing`` about a
    horizontal axis. "Rotation" is the twist angle, "tilt" the swing angle (the
    angle by which world z is tipped); both are in [0, pi]. When the twist is
    undefined (a swing of exactly pi) it is reported as 0.
    """
    q_first = normalise_quat_wxyz(q_first_wxyz)
    q_rel = quat_wxyz_multiply(normalise_quat_wxyz(q_last_wxyz), quat_wxyz_conjugate(q_first))
    w, z = float(q_rel[0]), float(q_rel[3])
    wz_norm = math.hypot(w, z)
    tilt = 2.0 * math.acos(min(1.0, wz_norm))
    twist = 2.0 * math.atan2(abs(z), abs(w)) if wz_norm > 1e-12 else 0.0
    return tilt, twist


# -------------------------------------------------------------------------- o_target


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


# ------------------------------------------------------------------ intention coding


@dataclass(frozen=True)
class WindowFeatures:
    """Motion features of one sliding window, first frame to last frame.

    ``dz_m`` signed vertical displacement, ``horizontal_m`` norm of the horizontal
    (x, y) displacement, ``tilt_rad`` and ``rotation_rad`` the swing and twist
    angles about world z (see :func:`tilt_rotation_rad`); ``start``/``stop`` the
    frame range ``[start, stop)``.
    """

    start: int
    stop: int
    dz_m: float
    horizontal_m: float
    tilt_rad: float
    rotation_rad: float


def window_starts(num_frames: int, cfg: MetricsConfig = MetricsConfig()) -> list[int]:
    """Start frames of the sliding windows over ``num_frames`` frames.

    Windows of ``cfg.tsr_window`` frames every ``cfg.tsr_step`` frames starting at
    0. Our choices (the paper is silent): when the last full window ends before
    the final frame, one more window ending exactly at the final frame is added,
    so the end of the motion is never dropped; a trajectory shorter than one
    window gives a single window over all its frames; none gives no window.
    """
    if num_frames <= 0:
        return []
    window = cfg.tsr_window
    if num_frames <= window:
        return [0]
    starts = list(range(0, num_frames - window + 1, cfg.tsr_step))
    if starts[-1] + window < num_frames:
        starts.append(num_frames - window)
    return starts


def window_features(
    pos_world: np.ndarray, quat_wxyz: np.ndarray, cfg: MetricsConfig = MetricsConfig()
) -> list[WindowFeatures]:
    """Features of every sliding window (:func:`window_starts`), first vs last frame."""
    pos = np.asarray(pos_world, dtype=float)
    quat = np.asarray(quat_wxyz, dtype=float)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"pos_world must have shape (T, 3), got {pos.shape}")
    if quat.shape != (pos.shape[0], 4):
        raise ValueError(f"quat_wxyz must have shape ({pos.shape[0]}, 4), got {quat.shape}")
    num_frames = pos.shape[0]
    features = []
    for start in window_starts(num_frames, cfg):
        stop = min(start + cfg.tsr_window, num_frames)
        dp = pos[stop - 1] - pos[start]
        tilt, rotation = tilt_rotation_rad(quat[start], quat[stop - 1])
        features.append(
            WindowFeatures(
                start=start,
                stop=stop,
                dz_m=float(dp[2]),
                horizontal_m=float(np.hypot(dp[0], dp[1])),
                tilt_rad=tilt,
                rotation_rad=rotation,
            )
        )
    return features


def classify_window(features: WindowFeatures, cfg: MetricsConfig = MetricsConfig()) -> int:
    """Intention label of one window.

    Priority (ours; the paper lists the features but not their order): vertical
    motion ``|dz| >= translation threshold`` that also dominates the horizontal
    motion gives lift (dz > 0) or fall; else horizontal motion above the
    translation threshold gives translation; else a tilt above its threshold gives
    tilt; else a rotation about world z above its threshold gives rotation; else
    motionless. Comparisons are ``>=``.
    """
    thr = cfg.translation_threshold_m
    vertical = abs(features.dz_m)
    if vertical >= thr and vertical >= features.horizontal_m:
        return int(Intention.LIFT if features.dz_m > 0 else Intention.FALL)
    if features.horizontal_m >= thr:
        return int(Intention.TRANSLATION)
    if features.tilt_rad >= math.radians(cfg.tilt_threshold_deg):
        return int(Intention.TILT)
    if features.rotation_rad >= math.radians(cfg.rotation_threshold_deg):
        return int(Intention.ROTATION)
    return int(Intention.MOTIONLESS)


def amplitude_ratio(
    label: int, features: WindowFeatures, cfg: MetricsConfig = MetricsConfig()
) -> float:
    """Governing feature of ``label`` in a window divided by its threshold.

    Lift/fall: ``|dz|`` over the translation threshold; translation: horizontal
    displacement over the translation threshold; tilt / rotation: the angle over
    its threshold. Motionless has no governing feature and gives ``inf`` (never
    low-amplitude).
    """
    if label in (Intention.LIFT, Intention.FALL):
        return abs(features.dz_m) / cfg.translation_threshold_m
    if label == Intention.TRANSLATION:
        return features.horizontal_m / cfg.translation_threshold_m
    if label == Intention.TILT:
        return features.tilt_rad / math.radians(cfg.tilt_threshold_deg)
    if label == Intention.ROTATION:
        return features.rotation_rad / math.radians(cfg.rotation_threshold_deg)
    return math.inf


def collapse_labels(labels: Sequence[int]) -> list[int]:
    """Consecutive equal labels merged into one: ``[0, 0, 1, 1, 0] -> [0, 1, 0]``."""
    out: list[int] = []
    for label in labels:
        if not out or out[-1] != int(label):
            out.append(int(label))
    return out


def remove_noise_segments(
    labels: Sequence[int], ratios: Sequence[float], cfg: MetricsConfig = MetricsConfig()
) -> list[int]:
    """The paper's "low-amplitude noise segment removal", then collapse.

    ``labels`` are per-window labels and ``ratios`` their :func:`amplitude_ratio`.
    Consecutive equal labels form segments. A segment of a single window is
    dropped when (a) it is a spike: the segments before and after it carry the
    same label, or (b) it is low-amplitude: its ratio is below
    ``cfg.noise_amplitude_factor`` (motionless windows are never low-amplitude,
    so a single motionless window goes only by rule (a)). Both rules look at the
    original segments (one pass, no cascade). The rest is collapsed again.
    Our choice: if every segment would be dropped, the collapsed labels are
    returned unchanged, so a non-empty trajectory never codes to nothing.
    """
    if len(labels) != len(ratios):
        raise ValueError(f"labels ({len(labels)}) and ratios ({len(ratios)}) differ in length")
    segments: list[tuple[int, int, int]] = []  # (label, first window, window count)
    for i, label in enumerate(labels):
        if segments and segments[-1][0] == int(label):
            lab, first, count = segments[-1]
            segments[-1] = (lab, first, count + 1)
        else:
            segments.append((int(label), i, 1))
    kept = []
    for k, (label, first, count) in enumerate(segments):
        if count == 1:
            spike = 0 < k < len(segments) - 1 and segments[k - 1][0] == segments[k + 1][0]
            low = ratios[first] < cfg.noise_amplitude_factor
            if spike or low:
                continue
        kept.append(label)
    if not kept:
        return collapse_labels(labels)
    return collapse_labels(kept)


def code_intentions(
    pos_world: np.ndarray, quat_wxyz: np.ndarray, cfg: MetricsConfig = MetricsConfig()
) -> list[int]:
    """Action intention sequence S of an object trajectory (Appendix B.1).

    ``pos_world (T, 3)``, ``quat_wxyz (T, 4)`` sampled at the rate TSR is computed
    at (see :func:`resample_pose`). Each sliding window (:func:`window_starts`) is
    labelled by :func:`classify_window` from its first and last frame, noise
    segments are removed (:func:`remove_noise_segments`) and the result collapsed,
    so the sequence holds no two equal neighbours. Labels are :class:`Intention`
    values as plain ints. An empty trajectory gives ``[]``.
    """
    features = window_features(pos_world, quat_wxyz, cfg)
    labels = [classify_window(f, cfg) for f in features]
    ratios = [amplitude_ratio(label, f, cfg) for label, f in zip(labels, features)]
    return remove_noise_segments(labels, ratios, cfg)


# ------------------------------------------------------------------------------- DTW


def normalised_dtw(seq_a: Sequence[int], seq_b: Sequence[int]) -> float:
    """Normalised DTW distance between two label sequences, in [0, 1].

    Local cost 0 for equal labels and 1 otherwise (the paper's distance matrix);
    steps (1, 0), (0, 1), (1, 1); the accumulated cost of the optimal warping path
    is divided by the number of cells on that path (our reading of
    "normalised"). Among optimal paths of equal cost the shortest is used, which
    gives the larger (more conservative) distance. Both empty: 0.0; exactly one
    empty: 1.0.
    """
    a = [int(x) for x in seq_a]
    b = [int(x) for x in seq_b]
    if not a and not b:
        return 0.0
    if not a or not b:
        return 1.0
    n, m = len(a), len(b)
    inf = (math.inf, math.inf)
    # best[i][j] = (cost, length) of the lexicographically best path to cell (i, j).
    best = [[inf] * (m + 1) for _ in range(n + 1)]
    best[0][0] = (0.0, 0)
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            prev = min(best[i - 1][j - 1], best[i - 1][j], best[i][j - 1])
            local = 0.0 if a[i - 1] == b[j - 1] else 1.0
            best[i][j] = (prev[0] + local, prev[1] + 1)
    cost, length = best[n][m]
    return float(cost / length)


# ----------------------------------------------------------------------------- judge


def _finite_prefix(pos: np.ndarray, quat: np.ndarray) -> int:
    """Number of leading steps whose pose is finite."""
    bad = ~(np.all(np.isfinite(pos), axis=1) & np.all(np.isfinite(quat), axis=1))
    nonfinite = np.flatnonzero(bad)
    return int(nonfinite[0]) if nonfinite.size else int(pos.shape[0])


def _intentions_at_rate(
    time_s: np.ndarray, pos: np.ndarray, quat: np.ndarray, rate_hz: float, cfg: MetricsConfig
) -> list[int]:
    if time_s.shape[0] == 0:
        return []
    resampled = resample_pose(time_s, pos, quat, rate_hz)
    return code_intentions(resampled.pos_world, resampled.quat_wxyz, cfg)


def intention_timeline(
    time_s: np.ndarray, pos: np.ndarray, quat: np.ndarray, rate_hz: float, cfg: MetricsConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Where the judge's intention windows lie in time, and each window's label.

    The trajectory is resampled to ``rate_hz`` (the TSR rate the judge used) and
    windowed exactly as :func:`code_intentions` does; returns the time (s) of each
    window's middle, between its first and last frame, and the window's label
    (:func:`classify_window`, before noise removal and collapsing).  Recordings plot
    these, so a reviewer sees the intention at the moment the judge saw it.
    """
    t = np.asarray(time_s, dtype=float)
    if t.shape[0] == 0:
        return np.zeros(0), np.zeros(0, dtype=int)
    resampled = resample_pose(t, pos, quat, rate_hz)
    grid = t[0] + np.arange(resampled.pos_world.shape[0]) / rate_hz
    features = window_features(resampled.pos_world, resampled.quat_wxyz, cfg)
    times = np.array([0.5 * (grid[f.start] + grid[f.stop - 1]) for f in features])
    labels = np.array([classify_window(f, cfg) for f in features], dtype=int)
    return times, labels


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
      (:func:`held_mask`; ``dropped`` otherwise: a drop or a throw), must not
      have moved more than ``cfg.slip_tolerance_m`` in the wrist frame
      (``slipped``: a slow slip with contact kept), and must stay within
      ``cfg.follow_tolerance_m`` of the reference position (``lagged``);
    - while the reference rests (e.g. after it is put down) releasing is
      allowed, but a released object must stay within ``cfg.follow_tolerance_m``
      of the reference (``left_reference``: thrown away at the end, pushed off);
      an object still held there may be anywhere (e.g. carried above a reference
      the human slides along the table);
    - a rollout that ended because the object fell below the table
      (``fell_off_table``) or the simulation diverged (``diverged``) fails at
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
        ("dropped", after & lifted & ~held, lambda k: f"dropped at t={t[k]:.2f} s"),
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
    ended = _ended_step(episode)
    nonfinite = np.flatnonzero((np.arange(steps) > first_grasp) & ~finite)
    if nonfinite.size and (ended is None or nonfinite[0] < ended):
        ended = int(nonfinite[0])
    if ended is not None and (first is None or ended < first.step):
        cause = "fell_off_table" if episode.fell_off_table else "diverged"
        first = FollowFailure(
            ended, cause, f"{episode.stop_reason or 'simulation diverged'} at t={t[ended]:.2f} s"
        )
    return first


def _ended_step(episode: Episode) -> int | None:
    """The step a rollout that ended early ended at (None: it ran to the end)."""
    if not (episode.diverged or episode.fell_off_table):
        return None
    if math.isfinite(episode.stopped_at_s):
        return episode.step_at(episode.stopped_at_s)
    return episode.num_steps - 1


def judge(episode: Episode, cfg: MetricsConfig, tsr_rate_hz: float) -> Verdict:
    """The paper's metrics for one simulated rollout.

    - **Ep** (m): mean over steps of ``||pos_sim - pos_ref||``; **Er** (deg): mean
      over steps of the geodesic distance (:func:`quat_geodesic_rad`). Steps whose
      simulated pose is non-finite are left out (NaN if none is finite). A
      rollout that ended early (diverged, or the object fell below the table)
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
      to ``tsr_rate_hz`` (:func:`resample_pose`), coded
      (:func:`code_intentions`), compared (:func:`normalised_dtw`); success when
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
    ended = _ended_step(episode)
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
    intentions_human = _intentions_at_rate(t, ref_pos, ref_quat, tsr_rate_hz, cfg)
    intentions_robot = _intentions_at_rate(t[:n_ok], pos[:n_ok], quat[:n_ok], tsr_rate_hz, cfg)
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


# ------------------------------------------------------------------------- summarise


def _finite(values: Sequence[float]) -> np.ndarray:
    arr = np.asarray(list(values), dtype=float)
    return arr[np.isfinite(arr)]


def _nanmean(values: Sequence[float]) -> float:
    arr = _finite(values)
    return float(arr.mean()) if arr.size else float("nan")


def _nanmedian(values: Sequence[float]) -> float:
    arr = _finite(values)
    return float(np.median(arr)) if arr.size else float("nan")


def summarise(verdicts: Sequence[Verdict]) -> dict:
    """Aggregate Verdicts as in the paper's tables, plus the product's success.

    Keys: ``count``; ``sr_grasp``, ``sr_follow``, ``tsr`` and ``success``
    (:attr:`Verdict.success`: SR Grasp, SR Follow and TSR) in percent of
    ``count``; ``ep_m``, ``er_deg``, ``fingertip_error_mm`` means over all
    verdicts; ``ep_m_grasped``, ``er_deg_grasped`` means and
    ``ep_m_grasped_median``, ``er_deg_grasped_median`` medians over those with
    SR Grasp. Means and medians skip NaN entries (e.g. diverged rollouts) and
    are NaN when nothing is left; with no verdicts the rates are NaN too.
    """
    count = len(verdicts)

    def rate(flags: list[bool]) -> float:
        return 100.0 * sum(flags) / count if count else float("nan")

    grasped = [v for v in verdicts if v.sr_grasp]
    return {
        "count": count,
        "sr_grasp": rate([v.sr_grasp for v in verdicts]),
        "sr_follow": rate([v.sr_follow for v in verdicts]),
        "tsr": rate([v.tsr_success for v in verdicts]),
        "success": rate([v.success for v in verdicts]),
        "ep_m": _nanmean([v.ep_m for v in verdicts]),
        "er_deg": _nanmean([v.er_deg for v in verdicts]),
        "ep_m_grasped": _nanmean([v.ep_m for v in grasped]),
        "er_deg_grasped": _nanmean([v.er_deg for v in grasped]),
        "ep_m_grasped_median": _nanmedian([v.ep_m for v in grasped]),
        "er_deg_grasped_median": _nanmedian([v.er_deg for v in grasped]),
        "fingertip_error_mm": _nanmean([v.fingertip_error_mm for v in verdicts]),
    }
