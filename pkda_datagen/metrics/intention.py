"""TSR's intention coding (Appendix B.1): the object trajectory in sliding windows, each window
labelled with an :class:`Intention`, noise segments removed, runs collapsed, and the human and
robot sequences compared with a normalised DTW distance."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Sequence

import numpy as np

from pkda_datagen.metrics.config import MetricsConfig
from pkda_datagen.poses import (
    normalise_quat_wxyz,
    quat_wxyz_conjugate,
    quat_wxyz_multiply,
    resample_pose,
)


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


def intentions_at_rate(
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
