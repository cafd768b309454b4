"""Verdicts aggregated as in the paper's tables, plus the product's success."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from pkda_datagen.records import Verdict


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
