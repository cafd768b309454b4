"""Export failures caused by the machine heal: the published dataset always loads and holds exactly
the completely written episodes, and the next plain run brings back the rest."""

from __future__ import annotations

import errno
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pkda_datagen.manifest import load_manifest
from pkda_datagen.runner import RunOptions, run_manifest
from tests.test_runner import dataset_content, write_manifest

TASKS3 = ("mug_drink3", "cup_pour1", "duck_lift")
IDS3 = ["mug", "cup", "duck"]


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """An uninterrupted run of the three entries; its work folder seeds the other runs."""
    folder = tmp_path_factory.mktemp("reference")
    write_manifest(folder, TASKS3)
    report = run_manifest(load_manifest(folder / "m.yaml"), RunOptions(progress=False))
    assert [r["status"] for r in report.rows] == ["ok"] * 3
    return folder


def _seeded(tmp_path: Path, reference: Path) -> Path:
    """A fresh output with the reference's finished pipeline stages, so only the export runs."""
    write_manifest(tmp_path, TASKS3)
    shutil.copytree(reference / "out" / "work", tmp_path / "out" / "work")
    for status in (tmp_path / "out" / "work").glob("*/status.json"):
        status.unlink()  # as if nothing had been exported from here yet
    return tmp_path / "m.yaml"


def _assert_same_as_reference(folder: Path, reference: Path, ids: list[str]) -> None:
    got = dataset_content(folder / "out" / "datasets" / "adroit_25hz")
    want = {e: s for e, s in dataset_content(reference / "out" / "datasets" / "adroit_25hz")}
    assert [e for e, _ in got] == ids
    for entry_id, states in got:
        np.testing.assert_array_equal(states, want[entry_id])


def _fail_once(
    monkeypatch, owner, name: str, exc: Exception, on_call: int | tuple[int, ...] = 2
) -> list[int]:
    """Make ``owner.name`` raise ``exc`` on its ``on_call``-th call (or on each of several) only."""
    original = getattr(owner, name)
    calls = [0]
    failing = on_call if isinstance(on_call, tuple) else (on_call,)

    def flaky(*args, **kwargs):
        calls[0] += 1
        if calls[0] in failing:
            raise exc
        return original(*args, **kwargs)

    monkeypatch.setattr(owner, name, flaky)
    return calls


def _heals(path: Path, reference: Path, monkeypatch) -> None:
    first = run_manifest(load_manifest(path), RunOptions(progress=False))
    rows = {r["entry"]: r for r in first.rows}
    assert rows["cup"]["status"] == "failed" and rows["cup"]["stage"] == "export"
    assert "next run retries it" in rows["cup"]["reason"]
    assert rows["mug"]["exported"] and rows["duck"]["exported"]
    _assert_same_as_reference(
        path.parent, reference, ["mug", "duck"]
    )  # loads; exactly the written ones
    assert "Traceback" in (path.parent / "out" / "work" / "cup" / "log.txt").read_text()
    monkeypatch.undo()
    second = run_manifest(
        load_manifest(path), RunOptions(progress=False)
    )  # a plain run, no --retry-failed
    assert [r["status"] for r in second.rows] == ["ok"] * 3
    _assert_same_as_reference(path.parent, reference, IDS3)
    assert not list((path.parent / "out" / "datasets").glob("*.partial"))


def test_save_episode_io_error_heals(tmp_path, reference, monkeypatch):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    path = _seeded(tmp_path, reference)
    _fail_once(
        monkeypatch, LeRobotDataset, "save_episode", OSError(errno.EIO, "Input/output error")
    )
    _heals(path, reference, monkeypatch)


def test_full_disk_heals(tmp_path, reference, monkeypatch):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    path = _seeded(tmp_path, reference)
    _fail_once(
        monkeypatch,
        LeRobotDataset,
        "save_episode",
        OSError(errno.ENOSPC, "No space left on device"),
    )
    _heals(path, reference, monkeypatch)


def test_video_append_failure_heals(tmp_path, reference, monkeypatch):
    import lerobot.datasets.lerobot_dataset as lds

    path = _seeded(
        tmp_path, reference
    )  # with the videos the workers encoded: the driver appends them
    assert len(list((tmp_path / "out" / "work").glob("*/videos.npz"))) == 3
    _fail_once(
        monkeypatch,
        lds,
        "concatenate_video_files",
        OSError(errno.EIO, "Input/output error"),
        on_call=1,
    )
    _heals(path, reference, monkeypatch)


def _drop_prepared_videos(folder: Path) -> None:
    """Without the reference's encoded videos, a worker that fails leaves the encoding to the export."""
    for videos in (folder / "out" / "work").glob("*/videos.npz"):
        videos.unlink()


def test_video_encoder_failure_in_the_worker_is_redone_by_the_export(
    tmp_path, reference, monkeypatch
):
    from pkda_datagen.export import videos

    path = _seeded(
        tmp_path, reference
    )  # each entry's worker encodes again (call 1 mug, 2 cup, 3 duck)
    _drop_prepared_videos(tmp_path)
    _fail_once(monkeypatch, videos, "encode_videos", RuntimeError("encoder crashed"))
    report = run_manifest(load_manifest(path), RunOptions(progress=False))
    assert [r["status"] for r in report.rows] == ["ok"] * 3
    _assert_same_as_reference(path.parent, reference, IDS3)
    log = (path.parent / "out" / "work" / "cup" / "log.txt").read_text()
    assert "rendering the camera videos in the worker failed" in log and "encoder crashed" in log


def test_video_encoder_failure_heals(tmp_path, reference, monkeypatch):
    from pkda_datagen.export import videos

    path = _seeded(
        tmp_path, reference
    )  # cup's worker (call 2), then its export (call 3), fail to encode
    _drop_prepared_videos(tmp_path)
    _fail_once(
        monkeypatch, videos, "encode_videos", RuntimeError("encoder crashed"), on_call=(2, 3)
    )
    _heals(path, reference, monkeypatch)


def test_failed_rebuild_keeps_the_published_dataset(tmp_path, reference, monkeypatch):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    path = _seeded(tmp_path, reference)
    run_manifest(load_manifest(path), RunOptions(progress=False))  # publishes all three
    path.write_text(
        path.read_text().replace("keep: all", "keep: all, repo_prefix: other")
    )  # re-export all
    original = LeRobotDataset.save_episode
    calls = [0]

    def broken_after_one(*args, **kwargs):
        calls[0] += 1
        if calls[0] >= 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        return original(*args, **kwargs)

    monkeypatch.setattr(LeRobotDataset, "save_episode", broken_after_one)
    report = run_manifest(load_manifest(path), RunOptions(progress=False))
    assert report.problems and "published dataset is unchanged" in report.problems[0]
    _assert_same_as_reference(tmp_path, reference, IDS3)  # the previous publication, intact
    monkeypatch.undo()
    run_manifest(load_manifest(path), RunOptions(progress=False))
    _assert_same_as_reference(tmp_path, reference, IDS3)


def test_kill9_during_export_then_plain_run(tmp_path, reference):
    _seeded(tmp_path, reference)
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    cmd = [sys.executable, "-m", "pkda_datagen.cli", "m.yaml", "--no-progress"]
    proc = subprocess.Popen(
        cmd, cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    sidecar = tmp_path / "out" / "datasets" / "adroit_25hz.partial" / "meta" / "pkda_episodes.jsonl"
    deadline = time.time() + 120
    while (
        time.time() < deadline
        and proc.poll() is None
        and not (sidecar.is_file() and sidecar.read_text())
    ):
        time.sleep(0.01)
    assert proc.poll() is None, "the export finished before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (tmp_path / "out" / "datasets" / "adroit_25hz").exists()  # nothing half-published
    assert subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True).returncode == 0
    _assert_same_as_reference(tmp_path, reference, IDS3)
