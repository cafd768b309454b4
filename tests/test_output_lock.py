"""One writer per output folder: a second run stops (or waits), a killed run's lock is taken over."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pkda_datagen.cli import EXIT_OUTPUT_LOCKED, main
from pkda_datagen.output_lock import LOCK_FILE, OutputLock, OutputLocked, read_holder

HOLDER = """
import sys, time
from pkda_datagen.output_lock import OutputLock
lock = OutputLock(sys.argv[1]).acquire()
print("locked", flush=True)
time.sleep(float(sys.argv[2]))
lock.release()
"""


def hold_in_other_process(out: Path, seconds: float) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(out), str(seconds)], stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_second_holder_stops_at_once_naming_pid_and_host(tmp_path):
    proc = hold_in_other_process(tmp_path, 30)
    try:
        start = time.monotonic()
        with pytest.raises(OutputLocked) as err:
            OutputLock(tmp_path).acquire()
        assert time.monotonic() - start < 1.0
        assert f"PID {proc.pid}" in str(err.value) and socket.gethostname() in str(err.value)
        assert err.value.holder.pid == proc.pid
    finally:
        proc.kill()
        proc.wait()


def test_wait_takes_the_lock_when_the_holder_finishes(tmp_path):
    proc = hold_in_other_process(tmp_path, 0.8)
    with OutputLock(tmp_path, wait=True, poll_s=0.05) as lock:
        assert lock.waited_s > 0.3
        assert lock.took_over is None  # released cleanly: nothing to take over
        assert read_holder(tmp_path).pid == os.getpid()
    proc.wait()
    assert (tmp_path / LOCK_FILE).read_text() == ""  # a clean release leaves no holder


def test_lock_of_a_killed_run_is_taken_over(tmp_path):
    proc = hold_in_other_process(tmp_path, 30)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    with OutputLock(tmp_path) as lock:
        assert lock.took_over is not None and lock.took_over.pid == proc.pid


def test_same_process_cannot_lock_twice(tmp_path):
    with OutputLock(tmp_path):
        with pytest.raises(OutputLocked):
            OutputLock(tmp_path).acquire()
        assert read_holder(tmp_path).pid == os.getpid()  # answered without touching the file
    with OutputLock(tmp_path):
        pass  # released: lockable again


def _tiny_manifest(folder: Path) -> Path:
    path = folder / "m.yaml"
    path.write_text(
        "output: out\ndefaults: {pipeline: retarget_only, max_seconds: 0.5}\n"
        "entries:\n  - {id: mug, source: {kind: grab-myodm, task: mug_drink3}}\n"
    )
    return path


def test_cli_second_run_exits_75_and_dry_run_needs_no_lock(tmp_path, capsys):
    manifest = _tiny_manifest(tmp_path)
    proc = hold_in_other_process(tmp_path / "out", 30)
    try:
        assert main([str(manifest), "--no-progress"]) == EXIT_OUTPUT_LOCKED
        err = capsys.readouterr().err
        assert f"PID {proc.pid}" in err and "--wait" in err
        assert not (tmp_path / "out" / "work").exists()  # nothing written
        assert main([str(manifest), "--dry-run"]) == 0  # read-only: no lock needed
    finally:
        proc.kill()
        proc.wait()
