"""Track conditioning: what a raw hand tracker and object tracker need before they make a Demonstration.

Raw perception tracks jump: an object pose estimator flips the rotation of a
resting object by tens of degrees for a frame, positions jitter by centimetres,
a hand detector loses the hand for a few frames.  :func:`condition_tracks` fixes
what it can, in this order, and reports every change:

1. **Hand gaps**: frames whose keypoints are missing (NaN) are filled by linear
   interpolation between the nearest detected frames (ends: held).
2. **Object outliers**: a frame whose position is more than
   ``outlier_position_m`` from the median of its ``outlier_window`` neighbours, or
   whose rotation is more than ``outlier_rotation_deg`` from their mean rotation,
   is replaced by interpolation (positions linear, rotations slerp) between the
   nearest frames that are not outliers.
3. **Object at rest while no hand is near**: in every run of frames in which no
   fingertip is within ``hand_near_m`` of the object's surface, the object cannot
   have moved, so its pose is set to the run's median position and mean rotation.
4. **Rigid palm** (``rigid_palm``): the wrist and the four finger MCPs (keypoints
   0, 5, 9, 13, 17) move as one body, so each frame's five are replaced by one
   template of them fitted to that frame (least squares, Kabsch).  The template is
   the hand's own: the median of the five in the palm frame of every frame.  A
   tracker's independent per-point jitter then averages over five points, and the
   palm frame (wrist, index and ring MCP) turns far less with it.  The thumb's
   CMC moves with the thumb and is left alone.
5. **Smoothing**: a zero-phase 2nd-order Butterworth low-pass at ``cutoff_hz`` on
   the keypoints, the object position and the object rotation (quaternion
   components, sign-continuous, renormalised); off with ``cutoff_hz: null``.

The :class:`ConditioningReport` says how many frames each step changed and the
largest correction of the object (mm, degrees) and of the keypoints (mm).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, cast

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from pkda_datagen.sources.quality import surface_distance

if TYPE_CHECKING:  # imported where used: the manifest imports the sources for their settings
    import trimesh
    from scipy.spatial.transform import Rotation


class ConditioningSettings(BaseModel):
    """Manifest ``source.conditioning`` of the ``keypoints`` source (on by default)."""

    model_config = ConfigDict(extra="forbid")

    enabled: bool = True
    cutoff_hz: float | None = Field(default=5.0, gt=0, le=100)
    outlier_window: int = Field(default=7, ge=3, le=101)
    outlier_position_m: float = Field(default=0.03, gt=0, le=10)
    outlier_rotation_deg: float = Field(default=15.0, gt=0, le=180)
    hand_near_m: float = Field(default=0.05, gt=0, le=1)
    rigid_palm: bool = True


@dataclass
class ConditioningReport:
    hand_frames_filled: int = 0
    object_outlier_frames: int = 0
    object_still_frames: int = 0
    rigid_palm: bool = False
    smoothed: bool = False
    max_object_correction_mm: float = 0.0
    max_object_correction_deg: float = 0.0
    max_keypoint_correction_mm: float = 0.0

    def line(self) -> str:
        return (
            f"conditioning: hand gaps filled {self.hand_frames_filled} frames, object outliers "
            f"{self.object_outlier_frames}, object held still {self.object_still_frames}, rigid palm "
            f"{'yes' if self.rigid_palm else 'no'}, smoothed "
            f"{'yes' if self.smoothed else 'no'}; largest object correction {self.max_object_correction_mm:.1f} mm "
            f"/ {self.max_object_correction_deg:.1f} deg, keypoints {self.max_keypoint_correction_mm:.1f} mm"
        )

    def to_dict(self) -> dict:
        return {k: (round(v, 3) if isinstance(v, float) else v) for k, v in asdict(self).items()}


def _interpolate_rows(values: np.ndarray, good: np.ndarray) -> np.ndarray:
    """Rows where ``good`` is False replaced by linear interpolation over the good rows (ends held)."""
    out = values.copy()
    idx = np.flatnonzero(good)
    bad = np.flatnonzero(~good)
    if idx.size == 0 or bad.size == 0:
        return out
    flat = values.reshape(len(values), -1)
    filled = np.stack([np.interp(bad, idx, flat[idx, j]) for j in range(flat.shape[1])], axis=1)
    out.reshape(len(values), -1)[bad] = filled
    return out


def _interpolate_rotations(rot: Rotation, good: np.ndarray) -> Rotation:
    from scipy.spatial.transform import Rotation, Slerp

    idx = np.flatnonzero(good)
    if idx.size == 0 or idx.size == len(good):
        return rot
    if idx.size == 1:
        return Rotation.from_quat(np.repeat(rot[idx].as_quat(), len(good), axis=0))
    times = np.clip(np.arange(len(good)), idx[0], idx[-1]).astype(float)
    return Slerp(idx.astype(float), rot[idx])(times)


def _object_outliers(pos: np.ndarray, rot: Rotation, s: ConditioningSettings) -> np.ndarray:
    T = len(pos)
    half = s.outlier_window // 2
    bad = np.zeros(T, bool)
    for t in range(T):
        lo, hi = max(0, t - half), min(T, t + half + 1)
        others = [k for k in range(lo, hi) if k != t]
        if len(others) < 2:
            continue
        if np.linalg.norm(pos[t] - np.median(pos[others], axis=0)) > s.outlier_position_m:
            bad[t] = True
            continue
        mean = rot[others].mean()
        if np.degrees((mean.inv() * rot[t]).magnitude()) > s.outlier_rotation_deg:
            bad[t] = True
    return bad


PALM_POINTS_21 = (0, 5, 9, 13, 17)  # wrist and the finger MCPs (MediaPipe order)


def _kabsch(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation ``R`` and translation ``t`` minimising ``sum |R source_i + t - target_i|^2``."""
    cs, ct = source.mean(axis=0), target.mean(axis=0)
    u, _, vt = np.linalg.svd((source - cs).T @ (target - ct))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return rot, ct - rot @ cs


def fit_rigid_palm(keypoints: np.ndarray) -> np.ndarray:
    """``keypoints (T, 21, 3)`` with the palm points (:data:`PALM_POINTS_21`) of every frame
    replaced by the hand's palm template fitted to them (step 4 of the module docstring)."""
    from pkda_datagen.palm import palm_frame

    kp = np.asarray(keypoints, float).copy()
    palm = kp[:, list(PALM_POINTS_21)]  # (T, 5, 3)
    frames = palm_frame(palm[:, 0], palm[:, 1], palm[:, 3])  # wrist, index MCP, ring MCP
    local = np.einsum("tji,tpj->tpi", frames, palm - palm[:, :1])  # in each frame's palm frame
    template = np.median(local, axis=0)  # (5, 3)
    for t in range(len(kp)):
        rot, shift = _kabsch(template, palm[t])
        kp[t, list(PALM_POINTS_21)] = template @ rot.T + shift
    return kp


def _lowpass(values: np.ndarray, fps: float, cutoff_hz: float) -> np.ndarray:
    from scipy.signal import butter, filtfilt  # here: scipy.signal takes 0.3 s to import

    b, a = butter(2, min(0.99, cutoff_hz / (0.5 * fps)))
    if len(values) <= 3 * max(len(a), len(b)):
        return values
    return filtfilt(b, a, values, axis=0)


def condition_tracks(
    keypoints: np.ndarray,
    obj_pos: np.ndarray,
    obj_rot: np.ndarray,
    fps: float,
    mesh: trimesh.Trimesh,
    settings: ConditioningSettings,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, ConditioningReport]:
    """Conditioned ``keypoints (T, 21, 3)``, object ``pos (T, 3)`` and ``rot (T, 3, 3)`` and the report.

    Works in any frame (camera or table) as long as all three share it; fingertips are
    keypoints 4, 8, 12, 16, 20 (MediaPipe order).
    """
    from scipy.spatial.transform import Rotation

    report = ConditioningReport()
    kp = np.asarray(keypoints, float).copy()
    pos = np.asarray(obj_pos, float).copy()
    rot = Rotation.from_matrix(np.asarray(obj_rot, float))
    if not settings.enabled:
        return kp, pos, rot.as_matrix(), report
    raw_kp, raw_pos, raw_rot = kp.copy(), pos.copy(), rot
    detected = np.all(np.isfinite(kp.reshape(len(kp), -1)), axis=1)
    if not detected.any():
        raise ValueError("the hand is missing in every frame")
    report.hand_frames_filled = int((~detected).sum())
    kp = _interpolate_rows(np.where(np.isfinite(kp), kp, 0.0), detected)

    bad = _object_outliers(pos, rot, settings)
    report.object_outlier_frames = int(bad.sum())
    pos = _interpolate_rows(pos, ~bad)
    rot = _interpolate_rotations(rot, ~bad)

    tips = kp[:, [4, 8, 12, 16, 20]]
    tips_obj = np.einsum("tji,tpj->tpi", rot.as_matrix(), tips - pos[:, None])
    dist, _ = surface_distance(mesh, tips_obj.reshape(-1, 3))
    near = cast(
        np.ndarray, (dist.reshape(len(kp), 5) < settings.hand_near_m).any(axis=1)
    )  # (T,): axis=1 of (T, 5)
    t = 0
    while t < len(near):
        if near[t]:
            t += 1
            continue
        end = t
        while end + 1 < len(near) and not near[end + 1]:
            end += 1
        run = slice(t, end + 1)
        pos[run] = np.median(pos[run], axis=0)
        mean = rot[t : end + 1].mean().as_quat()
        quats = rot.as_quat()
        quats[run] = mean
        rot = Rotation.from_quat(quats)
        report.object_still_frames += end - t + 1
        t = end + 1

    if settings.rigid_palm:
        kp = fit_rigid_palm(kp)
        report.rigid_palm = True

    if settings.cutoff_hz is not None:
        kp = _lowpass(kp.reshape(len(kp), -1), fps, settings.cutoff_hz).reshape(kp.shape)
        pos = _lowpass(pos, fps, settings.cutoff_hz)
        q = rot.as_quat()
        for i in range(1, len(q)):  # sign continuity before filtering components
            if q[i] @ q[i - 1] < 0:
                q[i] = -q[i]
        q = _lowpass(q, fps, settings.cutoff_hz)
        rot = Rotation.from_quat(q / np.linalg.norm(q, axis=1, keepdims=True))
        report.smoothed = True

    report.max_object_correction_mm = float(1000 * np.max(np.linalg.norm(pos - raw_pos, axis=1)))
    report.max_object_correction_deg = float(np.degrees(np.max((rot * raw_rot.inv()).magnitude())))
    diff = np.linalg.norm(kp - raw_kp, axis=2)[detected]
    report.max_keypoint_correction_mm = float(1000 * diff.max()) if diff.size else 0.0
    return kp, pos, rot.as_matrix(), report
