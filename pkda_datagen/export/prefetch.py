"""LeRobot imported on a background thread of the driver while worker processes run the entries.

The driver writes the datasets, and LeRobot's import (torch, torchvision, ``datasets``) takes about
5 s on the 2-core development machine (``docs/runner.md``).  Imported at the first export, it
stops the driver for that long while the workers finish their entries and wait for the next one.
Started when the pool starts, it runs beside the workers instead; the exporter's own import then
finds the modules loaded (or waits on Python's import lock for the rest).

Only for spawned worker processes (:class:`~pkda_datagen.executors.PoolExecutor`): the inline
executor runs the entries in the driver, whose PPO workers are forked, and a fork while another
thread holds an import lock can leave the child stuck on it.
"""

from __future__ import annotations

import logging
import threading

log = logging.getLogger("pkda_datagen")

WAIT_WHEN_STOPPED_S = 10.0
"""How long a stopped run waits for the background import (it takes about 5 s here)."""


def import_lerobot_in_background() -> threading.Thread:
    """Start importing LeRobot's dataset writer on a daemon thread and return the thread (join it
    before the process exits).  A failing import is logged here and raised again, with its real
    cause, by the exporter's own import."""

    def work() -> None:
        try:
            import lerobot.datasets.lerobot_dataset  # noqa: F401
        except Exception as exc:  # the exporter's import raises it where it is needed
            log.warning(
                "importing LeRobot in the background failed (%s: %s); the export imports it again",
                type(exc).__name__,
                exc,
            )

    thread = threading.Thread(target=work, name="pkda-import-lerobot", daemon=True)
    thread.start()
    return thread


def wait_for_import(thread: threading.Thread, stopped: bool) -> None:
    """Join the import thread before the driver goes on to exit.  A run that finished waits for it
    (its export needs LeRobot anyway).  A stopped run waits :data:`WAIT_WHEN_STOPPED_S` at most: a
    Ctrl-C during one of the driver's own imports can leave that module's import lock held, and the
    thread, importing the same module, then waits for it forever (seen once in 42 Ctrl-C's,
    ``docs/runner.md``); the daemon thread is left behind."""
    thread.join(timeout=WAIT_WHEN_STOPPED_S if stopped else None)
    if thread.is_alive():
        log.warning("the run stopped while LeRobot was still being imported; not waiting for it")
