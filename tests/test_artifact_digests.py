"""Stage artifacts check themselves: a truncated or edited file is recomputed, never read or exported."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pkda_datagen import artifacts as art
from pkda_datagen.manifest import load_manifest
from pkda_datagen.runner import RunOptions, run_manifest
from tests.test_runner import StageSpy, dataset_content, write_manifest


def test_read_refuses_bytes_that_differ_from_the_digest(tmp_path):
    store = art.EntryStore(tmp_path, "e")
    store.write_bundle(art.ArtifactBundle({"judge": ("k1", b'{"sr_grasp": true}')}))
    assert store.has("judge", "k1") and store.read("judge") == b'{"sr_grasp": true}'
    (store.dir / "verdict.json").write_bytes(b'{"sr_grasp": false}')
    assert not store.has("judge", "k1")
    with pytest.raises(art.ArtifactCorrupt, match="does not match the digest"):
        store.read("judge")
    assert "verdict.json does not match the digest" in (store.dir / "log.txt").read_text()


@pytest.mark.parametrize("damage", ["truncate_episode", "edit_verdict"])
def test_damaged_artifact_is_recomputed_and_the_dataset_stays_right(tmp_path, monkeypatch, damage):
    path = write_manifest(tmp_path, ("mug_drink3", "cup_pour1"))
    run_manifest(load_manifest(path), RunOptions(progress=False))
    root = tmp_path / "out" / "datasets" / "adroit_25hz"
    want = dataset_content(root)
    work = tmp_path / "out" / "work" / "cup"
    if damage == "truncate_episode":
        data = (work / "episode.npz").read_bytes()
        (work / "episode.npz").write_bytes(data[: len(data) // 2])
        rerun = ["transfer_stage", "judge_stage"]
    else:
        verdict = json.loads((work / "verdict.json").read_text())
        verdict["ep_m"] = 123.0
        (work / "verdict.json").write_text(json.dumps(verdict))
        rerun = ["judge_stage"]
    spy = StageSpy(monkeypatch)
    report = run_manifest(load_manifest(path), RunOptions(progress=False))
    assert [r["status"] for r in report.rows] == ["ok", "ok"]
    assert spy.calls == rerun  # only the damaged stage (and what follows it) re-ran
    assert "does not match the digest" in (work / "log.txt").read_text()
    assert json.loads((work / "verdict.json").read_text())["ep_m"] != 123.0
    got = dataset_content(root)
    assert [e for e, _ in got] == [e for e, _ in want]
    for (_, a), (_, b) in zip(got, want):
        np.testing.assert_array_equal(a, b)
