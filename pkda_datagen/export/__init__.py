"""Export of judged episodes: LeRobot v3 datasets and Rerun recordings.

- :class:`~pkda_datagen.export.lerobot.LeRobotEpisodeWriter`: one dataset, episode by episode,
  with the columns of :mod:`~pkda_datagen.export.features`;
- :func:`~pkda_datagen.export.gate.should_export`: which judged episodes are kept
  (``export.keep``);
- :func:`~pkda_datagen.export.rerun.write_recording` (one ``.rrd`` per entry);
- :mod:`~pkda_datagen.export.cameras` and :mod:`~pkda_datagen.export.videos`: the cameras, their
  frames and encoded videos; :mod:`~pkda_datagen.export.datasets`: the runner's exporter;
  :mod:`~pkda_datagen.export.card`: the dataset card.

The heavy dependencies (lerobot/torch, rerun) are imported lazily, on first
use of the names below, so importing this package stays cheap.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from pkda_datagen.export.gate import should_export

__all__ = ["LeRobotEpisodeWriter", "should_export", "write_recording"]

if TYPE_CHECKING:  # pragma: no cover
    from pkda_datagen.export.lerobot import LeRobotEpisodeWriter
    from pkda_datagen.export.rerun import write_recording


def __getattr__(name: str) -> Any:
    if name == "LeRobotEpisodeWriter":
        from pkda_datagen.export import lerobot

        return lerobot.LeRobotEpisodeWriter
    if name == "write_recording":
        from pkda_datagen.export import rerun

        return rerun.write_recording
    raise AttributeError(f"module 'pkda_datagen.export' has no attribute {name!r}")
