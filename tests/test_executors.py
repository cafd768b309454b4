"""The local process pool: one queued entry beyond the workers, none started once the run stops,
and workers that yield the cores to the driver."""

from __future__ import annotations

import os
import threading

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
