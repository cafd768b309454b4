"""Which judged episodes go into the datasets (``export.keep``)."""

from __future__ import annotations

from pkda_datagen.errors import ExportError
from pkda_datagen.records import Verdict

KEEP_CHOICES: tuple[str, ...] = ("successes", "grasped_tsr", "all", "followed")


def should_export(verdict: Verdict, keep: str) -> bool:
    """Whether an episode with this verdict goes into the dataset.

    ``keep="successes"`` (the default) exports only successes
    (:attr:`Verdict.success`: grasped, held through the demonstration and TSR);
    ``"followed"`` is the same gate under its earlier name; ``"grasped_tsr"`` the
    looser SR Grasp and TSR, which keeps episodes that dropped the object after the
    grasp (TSR reads a drop as "put down"); ``"all"`` every episode (the
    ``pkda_success`` / ``tsr_success`` columns then tell them apart).  A diverged
    simulation is never exported, whatever ``keep`` says: its states are not physics.
    """
    if keep not in KEEP_CHOICES:
        raise ExportError(f"export 'keep' must be one of {list(KEEP_CHOICES)}, got {keep!r}")
    if verdict.diverged:
        return False
    if keep in ("successes", "followed"):
        return verdict.success
    if keep == "grasped_tsr":
        return verdict.grasped_tsr
    return True
