"""The local process pool: one queued entry beyond the workers, none started once the run stops,
and workers that yield the cores to the driver."""

from __future__ import annotations

import multiprocessing
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from pkda_datagen import executors
from pkda_datagen.manifest import load_manifest
from pkda_datagen.worker import EntryOutcome


def one_entry(tmp_path):
    path = tmp_path / "m.yaml"
    path.write_text(
        "output: out\nentries:\n  - {id: mug, source: {kind: grab-myodm, task: mug_drink3}}\n"
    )
    return load_manifest(path).entries[0]


def test_the_pool_queues_one_entry_more_than_it_has_workers_and_close_stops_it():
    pool = executors.make_executor("local", 2)
    try:
        assert isinstance(pool, executors.PoolExecutor)
        assert pool.capacity == 3
        assert not pool._stopping.is_set()
    finally:
        pool.close()
    assert pool._stopping.is_set()


def test_a_queued_entry_is_not_run_after_the_run_stopped(tmp_path, monkeypatch):
    entry = one_entry(tmp_path)
    ran = []

    def execute(entry, keys, cached, progress, cpus):
        ran.append(entry.id)
        return EntryOutcome(entry_id=entry.id, status="ok")

    monkeypatch.setattr(executors, "execute_entry", execute)
    stopping = threading.Event()
    monkeypatch.setattr(executors, "_pool_stopping", stopping)
    assert executors._pool_execute(entry, {}, {}, 1).status == "ok"
    stopping.set()
    outcome = executors._pool_execute(entry, {}, {}, 1)
    assert (outcome.status, outcome.stage, outcome.reason) == (
        "failed",
        "worker",
        "the run stopped first",
    )
    assert ran == ["mug"]


def test_an_interrupted_entry_stops_the_queue_behind_it(tmp_path, monkeypatch):
    entry = one_entry(tmp_path)

    def interrupted(entry, keys, cached, progress, cpus):
        raise KeyboardInterrupt

    monkeypatch.setattr(executors, "execute_entry", interrupted)
    stopping = threading.Event()
    monkeypatch.setattr(executors, "_pool_stopping", stopping)
    with pytest.raises(KeyboardInterrupt):
        executors._pool_execute(entry, {}, {}, 1)
    assert stopping.is_set()  # the next entry this process takes returns without running
    assert executors._pool_execute(entry, {}, {}, 1).reason == "the run stopped first"


@pytest.mark.skipif(not hasattr(os, "nice"), reason="no process priorities here")
def test_pool_processes_run_at_a_lower_priority_than_the_driver():
    pool = executors.make_executor("local", 2)
    try:
        assert isinstance(pool, executors.PoolExecutor)
        worker_niceness = pool._pool.submit(os.nice, 0).result(timeout=120)
    finally:
        pool.close()
    assert worker_niceness == min(19, os.nice(0) + executors.WORKER_NICENESS)


@pytest.fixture
def between_entries(monkeypatch):
    """A pool process's Ctrl-C state between two entries, with its stop event."""
    stopping = threading.Event()
    monkeypatch.setattr(executors, "_pool_stopping", stopping)
    monkeypatch.setattr(executors, "_pool_in_entry", False)
    monkeypatch.setattr(executors, "_pool_interrupted", False)
    return stopping


def test_a_ctrl_c_between_entries_is_noted_and_the_next_entry_not_run(
    tmp_path, monkeypatch, between_entries
):
    entry = one_entry(tmp_path)
    ran = []
    monkeypatch.setattr(executors, "execute_entry", lambda e, *a: ran.append(e.id))
    executors._pool_sigint(signal.SIGINT, None)  # not raised: the outcome may be on its way
    outcome = executors._pool_execute(entry, {}, {}, 1)
    assert (outcome.status, outcome.reason) == ("failed", "the run stopped first")
    assert ran == [] and between_entries.is_set()


def test_a_ctrl_c_inside_an_entry_stops_it(tmp_path, monkeypatch, between_entries):
    entry = one_entry(tmp_path)
    seen = []

    def execute(entry, keys, cached, progress, cpus):
        seen.append(executors._pool_in_entry)
        executors._pool_sigint(signal.SIGINT, None)
        raise AssertionError("the Ctrl-C handler did not stop the entry")

    monkeypatch.setattr(executors, "execute_entry", execute)
    with pytest.raises(KeyboardInterrupt):
        executors._pool_execute(entry, {}, {}, 1)
    assert seen == [True] and not executors._pool_in_entry and between_entries.is_set()


def test_a_stopped_pool_ends_a_process_that_does_not_stop(monkeypatch):
    """An entry inside a long C call sees no Ctrl-C; close() ends its process after the grace."""
    monkeypatch.setattr(executors, "STOP_GRACE_S", 0.5)
    pool = executors.make_executor("local", 2)
    assert isinstance(pool, executors.PoolExecutor)
    busy = pool._pool.submit(time.sleep, 120)
    pool._futures[busy] = "busy"
    time.sleep(1.0)  # the process has started the call
    start = time.perf_counter()
    pool.close()
    assert time.perf_counter() - start < 30
    assert busy.done()
    assert all(not p.is_alive() for p in multiprocessing.active_children() if "Process" in p.name)


def test_a_ctrl_c_inside_submit_comes_after_the_entry_is_registered(tmp_path):
    """The pool may start a process inside submit(); a Ctrl-C there is raised only once the pool
    and the executor both know the entry, so close() still stops what was started."""
    entry = one_entry(tmp_path)
    pool = executors.PoolExecutor(workers=1, cpus_per_entry=1)
    real_submit = pool._pool.submit

    def submit_interrupted(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)  # as if Ctrl-C came while the process starts
        return real_submit(os.getpid)

    pool._pool.submit = submit_interrupted
    try:
        with pytest.raises(KeyboardInterrupt):
            pool.submit(executors.Task(entry=entry, keys={}, cached={}))
        assert pool.running() == ["mug"]
        assert len(pool._pool._processes) == 1
    finally:
        pool.close()


def half_sent_outcome_then_stuck() -> None:
    """In a pool process: the start of an outcome message (a header for 1000 bytes and 10 of
    them) on the pool's result pipe, then a long call, as a process ended while sending."""
    import struct
    import sys

    frame = sys._getframe()
    while frame.f_code.co_name != "_process_worker":
        frame = frame.f_back
    writer = frame.f_locals["result_queue"]._writer
    os.write(writer.fileno(), struct.pack("!i", 1000) + b"x" * 10)
    time.sleep(120)


def test_close_ends_the_pool_when_a_process_was_ended_while_sending_its_outcome():
    """The pool's manager thread waits for the rest of a half-sent message; without the driver's
    copy of the pipe's write end closed, close() and the driver's exit wait forever (seen in 2
    of 80 Ctrl-C's, docs/runner.md).  Run in a new process, so that a hang fails the test instead of the suite."""
    script = (
        "import time\n"
        "from pkda_datagen import executors\n"
        "from tests.test_executors import half_sent_outcome_then_stuck\n"
        "executors.STOP_GRACE_S = 0.5\n"
        "pool = executors.PoolExecutor(workers=1, cpus_per_entry=1)\n"
        "stuck = pool._pool.submit(half_sent_outcome_then_stuck)\n"
        "pool._futures[stuck] = 'stuck'\n"
        "time.sleep(3.0)\n"  # the process has started, sent the half message and sleeps
        "pool.close()\n"
        "print('closed', stuck.done())\n"
    )
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    done = subprocess.run(
        [sys.executable, "-c", script], cwd=repo, capture_output=True, text=True, timeout=90
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "closed True"
