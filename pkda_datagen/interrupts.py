"""Ctrl-C at safe points.

Python raises ``KeyboardInterrupt`` between any two bytecodes, also inside the standard library's
``with lock:`` blocks of ``concurrent.futures`` and ``multiprocessing``, where it can leave a lock
held: another thread (the pool's manager thread, a queue's feeder thread) then waits for that lock
forever, and an interrupted run never ends.  That was seen in about 1 of 40 Ctrl-C's of a two-worker
run (``docs/runner.md``).  Calls into those libraries are made inside :func:`ctrl_c_deferred`, which
notes a Ctrl-C and raises it once the call is done.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator


@contextlib.contextmanager
def ctrl_c_deferred(raise_after: bool = True) -> Iterator[None]:
    """Inside the block a Ctrl-C is only noted; after it, ``KeyboardInterrupt`` is raised if one
    came (``raise_after``; False: it is dropped, for a run that is stopping already).  Outside the
    main thread, where Python delivers no signals, this does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    noted: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: noted.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if noted and raise_after:
        raise KeyboardInterrupt
