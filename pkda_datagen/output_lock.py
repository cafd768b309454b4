"""One writer per output folder: an exclusive lock that a run holds while it writes.

A run (``pkda-datagen manifest.yaml``) takes ``<out>/.pkda-datagen.lock`` before
it touches the output and keeps it until it exits.  A second run on the same
output stops at once with :class:`OutputLocked`, which names the holder's PID,
host, start time and command; ``--wait`` waits for the lock instead.  Read-only
commands (``report``, ``--dry-run``) take no lock.

**Why a POSIX record lock** (``fcntl.lockf``, ``F_SETLK``): the kernel drops it
when the holding process dies, however it dies (``kill -9``, OOM, power-off of a
client), so a killed run never leaves a lock that blocks the next one; the file's
text only *describes* the last holder.  POSIX locks also work on NFS (through
the lock manager), where ``flock`` is emulated or local-only on some systems.
They are not inherited by forked children, so a worker process never holds the
output.  The one caveat of POSIX locks, that closing *any* descriptor of the file
drops the lock, is avoided by opening the file only here and only once.

A lock file whose text names a holder but whose lock is free was left by a run
that ended without releasing it (killed); the new run takes it over and
:attr:`OutputLock.took_over` says whose it was, so the runner can report it.

Example::

    with OutputLock(out, wait=False) as lock:
        if lock.took_over:
            print(f"took over the lock of {lock.took_over.describe()}")
        ...  # write
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from pkda_datagen.errors import PkdaError

LOCK_FILE = ".pkda-datagen.lock"

# Locks this process holds, by lock-file path: POSIX locks do not conflict within one process, and
# closing any descriptor of the file would drop them, so a second lock or a read of the file here
# is answered from this table instead of the file.
_HELD: dict[Path, OutputLock] = {}


class OutputLocked(PkdaError):
    """Another run holds the output folder's lock."""

    def __init__(self, out: Path, holder: LockHolder | None) -> None:
        self.out = out
        self.holder = holder
        who = holder.describe() if holder else "another process (its lock file names no holder)"
        super().__init__(
            f"output {out} is in use by {who}; wait for it to finish, pass --wait to wait "
            f"for it, or give this run another output with --out"
        )


@dataclass(frozen=True)
class LockHolder:
    """Who holds (or last held) an output lock."""

    pid: int
    host: str
    started: str
    command: str

    def describe(self) -> str:
        return f"PID {self.pid} on host {self.host} (started {self.started}: {self.command})"

    @classmethod
    def me(cls) -> LockHolder:
        return cls(
            pid=os.getpid(),
            host=socket.gethostname(),
            started=time.strftime("%Y-%m-%d %H:%M:%S %z"),
            command=" ".join(sys.argv)[:300],
        )

    @classmethod
    def parse(cls, text: str) -> LockHolder | None:
        """The holder a lock file's text names; None when it is empty or unreadable."""
        try:
            d = json.loads(text)
            return cls(
                pid=int(d["pid"]),
                host=str(d["host"]),
                started=str(d["started"]),
                command=str(d["command"]),
            )
        except (ValueError, KeyError, TypeError):
            return None


def read_holder(out: Path) -> LockHolder | None:
    """The holder named in ``out``'s lock file (without locking); None when there is none."""
    mine = _HELD.get((Path(out) / LOCK_FILE).resolve())
    if mine is not None:
        return mine.holder
    try:
        return LockHolder.parse((Path(out) / LOCK_FILE).read_text())
    except OSError:
        return None


class OutputLock:
    """The exclusive lock of one output folder; a context manager (see the module docstring).

    ``wait``: block until the lock is free, polling every ``poll_s`` seconds
    (``timeout_s`` None: forever); otherwise raise :class:`OutputLocked` at once.
    """

    def __init__(
        self, out: Path, wait: bool = False, poll_s: float = 1.0, timeout_s: float | None = None
    ) -> None:
        self.out = Path(out)
        self.path = self.out / LOCK_FILE
        self.wait = wait
        self.poll_s = poll_s
        self.timeout_s = timeout_s
        self.took_over: LockHolder | None = None
        self.holder: LockHolder | None = None
        self.waited_s = 0.0
        self._fd: int | None = None

    def _try_lock(self, fd: int) -> bool:
        try:
            fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except OSError as exc:
            if exc.errno in (errno.EACCES, errno.EAGAIN):
                return False
            raise

    def acquire(self) -> OutputLock:
        self.out.mkdir(parents=True, exist_ok=True)
        key = self.path.resolve()
        if key in _HELD:
            raise OutputLocked(self.out, _HELD[key].holder)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        start = time.monotonic()
        try:
            while not self._try_lock(fd):
                waited = time.monotonic() - start
                if not self.wait or (self.timeout_s is not None and waited >= self.timeout_s):
                    raise OutputLocked(
                        self.out, LockHolder.parse(os.pread(fd, 4096, 0).decode(errors="replace"))
                    )
                time.sleep(self.poll_s)
            self.waited_s = time.monotonic() - start
            previous = LockHolder.parse(os.pread(fd, 4096, 0).decode(errors="replace"))
            me = LockHolder.me()
            if previous is not None and (previous.pid, previous.host) != (me.pid, me.host):
                self.took_over = (
                    previous  # its text survived, its lock did not: that run was killed
                )
            os.ftruncate(fd, 0)
            os.pwrite(fd, json.dumps(asdict(me)).encode(), 0)
            os.fsync(fd)
        except BaseException:
            os.close(fd)  # closing drops a lock we may have taken
            raise
        self._fd = fd
        self.holder = me
        _HELD[key] = self
        return self

    def release(self) -> None:
        """Clear the holder's text, then drop the lock (a clean exit leaves nothing to take over)."""
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        _HELD.pop(self.path.resolve(), None)
        try:
            os.ftruncate(fd, 0)
        finally:
            os.close(fd)  # closing the only descriptor releases the POSIX lock

    @property
    def held(self) -> bool:
        return self._fd is not None

    def __enter__(self) -> OutputLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
