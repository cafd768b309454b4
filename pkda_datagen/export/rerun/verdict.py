"""The verdict in the recording: intention labels per judge window, the Verdict document, the last log line."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from pkda_datagen.export.rerun.frames import HUMAN_COLOR, ROBOT_COLOR, TIMELINE
from pkda_datagen.metrics import MetricsConfig, intention_timeline
from pkda_datagen.records import Episode, Verdict

INTENTION_LABELS = {
    0: "motionless",
    1: "lift",
    2: "fall",
    3: "translation",
    4: "tilt",
    5: "rotation",
}


def intention_series(
    episode: Episode, verdict: Verdict, metrics: MetricsConfig
) -> dict[str, tuple]:
    """Per-window intention labels and their times, as the judge windowed them.

    ``{"human": (times_s, labels), "robot": (times_s, labels)}``, from
    :func:`pkda_datagen.metrics.intention_timeline` at the verdict's TSR rate (the
    robot's over the finite part of its trajectory, as the judge codes it).
    """
    rate = verdict.tsr_rate_hz
    if not (isinstance(rate, float) and math.isfinite(rate) and rate > 0):
        rate = float(episode.control_rate_hz)  # a verdict written before the rate was recorded
    t = np.asarray(episode.time_s, dtype=float)
    pos = np.asarray(episode.object_pos_world, dtype=float)
    quat = np.asarray(episode.object_quat_wxyz, dtype=float)
    finite = np.all(np.isfinite(pos), axis=1) & np.all(np.isfinite(quat), axis=1)
    n_ok = int(np.argmin(finite)) if not finite.all() else len(t)
    return {
        "human": intention_timeline(
            t, episode.ref_object_pos_world, episode.ref_object_quat_wxyz, rate, metrics
        ),
        "robot": intention_timeline(t[:n_ok], pos[:n_ok], quat[:n_ok], rate, metrics),
    }


def verdict_markdown(entry_id: str, verdict: Verdict) -> str:
    def seq(labels: Sequence[int]) -> str:
        return (
            " ".join(f"{int(a)}:{INTENTION_LABELS.get(int(a), '?')}" for a in labels) or "(empty)"
        )

    hold = (
        "held through the demonstration"
        if verdict.sr_follow
        else f"lost at t={verdict.drop_time_s:.2f} s ({verdict.drop_cause})"
        if verdict.drop_cause
        else "not grasped"
    )
    lines = [
        f"# {entry_id}",
        "",
        f"- **Success** (SR Grasp, SR Follow and TSR): {verdict.success}",
        f"- **Hold**: {hold}",
        f"- **TSR success**: {verdict.tsr_success} (normalised DTW {verdict.dtw_distance:.3f})",
        f"- **SR Grasp**: {verdict.sr_grasp}",
        f"- **SR Follow**: {verdict.sr_follow}",
        f"- **Ep**: {verdict.ep_m * 100:.2f} cm",
        f"- **Er**: {verdict.er_deg:.2f} deg",
        f"- **fingertip error**: {verdict.fingertip_error_mm:.1f} mm",
        "",
        f"human intentions: {seq(verdict.intentions_human)}",
        "",
        f"robot intentions: {seq(verdict.intentions_robot)}",
    ]
    if verdict.stage_seconds:
        lines += [
            "",
            "stage seconds: " + ", ".join(f"{k} {v:.1f}" for k, v in verdict.stage_seconds.items()),
        ]
    if verdict.failure_reasons:
        lines += ["", "## failure reasons", *[f"- {r}" for r in verdict.failure_reasons]]
    return "\n".join(lines)


def log_intentions(rec, episode: Episode, verdict: Verdict, metrics: MetricsConfig) -> None:
    """``intentions/human`` and ``intentions/robot``: one point per judge window, at the window's middle."""
    import rerun as rr

    series = intention_series(episode, verdict, metrics)
    for name, color in (("human", HUMAN_COLOR), ("robot", ROBOT_COLOR)):
        window_times, labels = series[name]
        labels = np.asarray(labels, dtype=np.float64)
        if labels.size == 0:
            continue
        ent = f"intentions/{name}"
        rec.log(
            ent,
            rr.SeriesPoints(
                names=[f"{name} intention (0 still,1 lift,2 fall,3 transl,4 tilt,5 rot)"],
                colors=[color],
            ),
            static=True,
        )
        rec.send_columns(
            ent,
            indexes=[rr.TimeColumn(TIMELINE, duration=window_times)],
            columns=rr.Scalars.columns(scalars=labels),
        )


def log_verdict(rec, episode: Episode, verdict: Verdict, entry_id: str) -> None:
    """``verdict`` (Markdown) and, at the last step, a ``log`` line with the outcome and the failure reasons."""
    import rerun as rr

    rec.log(
        "verdict",
        rr.TextDocument(verdict_markdown(entry_id, verdict), media_type=rr.MediaType.MARKDOWN),
        static=True,
    )
    rec.set_time(TIMELINE, duration=float(episode.time_s[-1]))
    outcome = "TSR success" if verdict.tsr_success else "TSR failure"
    reasons = "; ".join(verdict.failure_reasons)
    rec.log(
        "log",
        rr.TextLog(
            f"{entry_id}: {outcome}, DTW {verdict.dtw_distance:.3f}, Ep {verdict.ep_m:.3f} m, "
            f"Er {verdict.er_deg:.1f} deg" + (f"; {reasons}" if reasons else ""),
            level=rr.TextLogLevel.INFO if verdict.tsr_success else rr.TextLogLevel.WARN,
        ),
    )
