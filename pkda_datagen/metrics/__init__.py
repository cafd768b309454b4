"""The paper's evaluation metrics (Experiments A and Appendix B.1), and the product's success.

- **Ep** (m) and **Er** (deg): mean object translation / rotation deviation
  between the simulated and the reference (demonstration) object pose.
- **SR Grasp**: the object is held within 0.05 m of the target position.
- **SR Follow**: the object is held stably, without dropping it, throughout the
  manipulation.
- **TSR**: the object trajectory is coded into a sequence of action
  intentions (sliding window, Appendix B.1); the human and robot sequences are
  compared with a normalised DTW distance; the transfer succeeds below 0.3.

One concept per module: :mod:`.config` (every threshold, :class:`MetricsConfig`),
:mod:`.intention` (TSR's intention coding and DTW), :mod:`.hold` (the predicates: the grasp
target, "held", the slip in the wrist frame, SR Follow's first failure), :mod:`.judging` (one
rollout's :class:`~pkda_datagen.records.Verdict`) and :mod:`.summary` (the tables).  Where the
paper leaves a choice open, the docstring of the function that makes it says which choice was
made.  Quaternions are wxyz, positions are in the world frame (metres, z up).
"""

from pkda_datagen.metrics.config import MetricsConfig
from pkda_datagen.metrics.hold import (
    FollowFailure,
    follow_failure,
    held_from_contacts,
    held_mask,
    lost_hold,
    rollout_end_step,
    slip_in_wrist_m,
    sustained,
    target_frame,
)
from pkda_datagen.metrics.intention import (
    Intention,
    WindowFeatures,
    amplitude_ratio,
    classify_window,
    code_intentions,
    collapse_labels,
    intention_timeline,
    intentions_at_rate,
    normalised_dtw,
    remove_noise_segments,
    tilt_rotation_rad,
    window_features,
    window_starts,
)
from pkda_datagen.metrics.judging import judge
from pkda_datagen.metrics.summary import summarise

__all__ = [
    "FollowFailure",
    "Intention",
    "MetricsConfig",
    "WindowFeatures",
    "amplitude_ratio",
    "classify_window",
    "code_intentions",
    "collapse_labels",
    "follow_failure",
    "held_from_contacts",
    "held_mask",
    "intention_timeline",
    "intentions_at_rate",
    "judge",
    "lost_hold",
    "normalised_dtw",
    "remove_noise_segments",
    "rollout_end_step",
    "slip_in_wrist_m",
    "summarise",
    "sustained",
    "target_frame",
    "tilt_rotation_rad",
    "window_features",
    "window_starts",
]
