"""Export of judged episodes: LeRobot v3 datasets and Rerun recordings.

- :class:`~pkda_datagen.export.lerobot.LeRobotEpisodeWriter` and
  :func:`~pkda_datagen.export.lerobot.should_export` (success gating).
- :func:`~pkda_datagen.export.rerun.write_recording` (one ``.rrd`` per entry).

The heavy dependencies (lerobot/torch, rerun) are imported lazily, on first
use of the names below, so importing this package stays cheap.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__all__ = ["LeRobotEpisodeWriter", "should_export", "write_recording"]

if TYPE_CHECKING:  # pragma: no cover
    from pkda_datagen.export.lerobot import LeRobotEpisodeWriter, should_export
    from pkda_datagen.export.rerun import write_recording


def __getattr__(name: str) -> Any:
    if name in ("LeRobotEpisodeWriter", "should_export"):
        from pkda_datagen.export import lerobot

        return getattr(lerobot, name)
    if name == "write_recording":
        from pkda_datagen.export import rerun

        return rerun.write_recording
    raise AttributeError(f"module 'pkda_datagen.export' has no attribute {name!r}")
