"""The manifest runner: resume, export-only re-runs, kill -9, failure isolation, executors."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pkda_datagen import pipeline
from pkda_datagen.cli import main
from pkda_datagen.manifest import load_manifest
from pkda_datagen.runner import RunOptions, run_manifest

TASKS = ("mug_drink3", "cup_pour1", "duck_lift", "waterbottle_lift")


SMALL_CAMERA = (
    "cameras: [{name: front, width: 40, height: 32}]"  # one small view keeps the export fast
)


def write_manifest(
    folder: Path, tasks=TASKS, export="{keep: all}", extra_entries: str = ""
) -> Path:
    if "cameras" not in export:
        export = export.rstrip("}").rstrip() + ", " + SMALL_CAMERA + "}"
    entries = "\n".join(
        f"  - {{id: {t.split('_')[0]}, source: {{kind: grab-myodm, task: {t}}}}}" for t in tasks
    )
    path = folder / "m.yaml"
    path.write_text(f"""
output: out
defaults:
  pipeline: retarget_only
  max_seconds: 1.0
  control: {{control_rate_hz: 25}}
  sim: {{image_height: 32, image_width: 40}}
  export: {export}
entries:
{entries}
{extra_entries}""")
    return path


def dataset_content(root: Path) -> list[tuple[str, np.ndarray]]:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    info = json.loads((root / "meta" / "info.json").read_text())
    ds = LeRobotDataset(f"pkda/m_{root.name}", root=root)
    assert ds.num_episodes == info["total_episodes"]
    lines = [
        json.loads(line)
        for line in (root / "meta" / "pkda_episodes.jsonl").read_text().splitlines()
    ]
    states = []
    for ep in range(ds.num_episodes):
        start = ds.meta.episodes["dataset_from_index"][ep]
        stop = ds.meta.episodes["dataset_to_index"][ep]
        states.append(
            np.stack([ds.hf_dataset[i]["observation.state"].numpy() for i in range(start, stop)])
        )
    return [(line["entry_id"], s) for line, s in zip(lines, states)]


class StageSpy:
    def __init__(self, monkeypatch):
        self.calls = []
        for name in ("source_stage", "propose_stage", "transfer_stage_with_grasp", "judge_stage"):
            original = getattr(pipeline, name)
            monkeypatch.setattr(
                pipeline, name, self._wrap(name.removesuffix("_with_grasp"), original)
            )

    def _wrap(self, name, fn):
        def wrapped(*args, **kwargs):
            self.calls.append(name)
            return fn(*args, **kwargs)

        return wrapped


def test_second_run_does_no_work_and_export_change_reruns_only_export(tmp_path, monkeypatch):
    path = write_manifest(tmp_path, TASKS[:2])
    first = run_manifest(load_manifest(path), RunOptions(progress=False))
    assert [r["status"] for r in first.rows] == ["ok", "ok"]
    info = tmp_path / "out" / "datasets" / "adroit_25hz" / "meta" / "info.json"
    mtime = info.stat().st_mtime_ns
    card = (info.parent.parent / "README.md").read_text()
    assert (
        "**episodes:** 2" in card and "`mug_drink3`" in card and "pipeline `retarget_only`" in card
    )
    spy = StageSpy(monkeypatch)
    second = run_manifest(load_manifest(path), RunOptions(progress=False))
    assert spy.calls == []
    assert info.stat().st_mtime_ns == mtime
    assert [r["sr_grasp"] for r in second.rows] == [r["sr_grasp"] for r in first.rows]
    # export settings only: no pipeline stage, the dataset is rewritten
    path = write_manifest(tmp_path, TASKS[:2], export="{keep: all, repo_prefix: other}")
    run_manifest(load_manifest(path), RunOptions(progress=False))
    assert spy.calls == []
    assert info.stat().st_mtime_ns != mtime
    # a metrics setting re-runs the judge only
    path.write_text(
        path.read_text().replace("  control:", "  metrics: {grasp_hold_s: 0.1}\n  control:")
    )
    run_manifest(load_manifest(path), RunOptions(progress=False))
    assert sorted(set(spy.calls)) == ["judge_stage"]


def test_failure_is_isolated_remembered_and_retried(tmp_path, monkeypatch):
    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(b"PK\x03\x04 broken")
    path = write_manifest(
        tmp_path,
        TASKS[:2],
        extra_entries=f"  - {{id: bad, source: {{kind: demo, path: {corrupt}}}}}",
    )
    original = pipeline.propose_stage

    def flaky(entry, demo):
        if entry.id == "cup":
            raise RuntimeError("solver exploded")
        return original(entry, demo)

    monkeypatch.setattr(pipeline, "propose_stage", flaky)
    report = run_manifest(load_manifest(path), RunOptions(progress=False))
    rows = {r["entry"]: r for r in report.rows}
    assert rows["mug"]["status"] == "ok" and rows["mug"]["exported"]
    assert rows["cup"]["status"] == "failed" and rows["cup"]["stage"] == "propose"
    assert "solver exploded" in rows["cup"]["reason"]
    assert rows["bad"]["status"] == "failed" and "truncated or not an .npz" in rows["bad"]["reason"]
    assert "RuntimeError" in (tmp_path / "out" / "work" / "cup" / "log.txt").read_text()
    monkeypatch.setattr(pipeline, "propose_stage", original)
    spy = StageSpy(monkeypatch)
    again = run_manifest(load_manifest(path), RunOptions(progress=False))
    assert spy.calls == [] and {r["entry"]: r["status"] for r in again.rows}["cup"] == "failed"
    retried = run_manifest(load_manifest(path), RunOptions(progress=False, retry_failed=True))
    assert {r["entry"]: r["status"] for r in retried.rows} == {
        "mug": "ok",
        "cup": "ok",
        "bad": "failed",
    }
    assert (
        "source_stage" in spy.calls and spy.calls.count("source_stage") == 1
    )  # only 'bad' re-read its source
    assert code_of(path) == 1


def code_of(path: Path) -> int:
    return main([str(path), "--no-progress"])


def test_divergence_is_a_failure_with_its_stage(tmp_path, monkeypatch):
    path = write_manifest(tmp_path, TASKS[:1])
    original = pipeline.transfer_stage_with_grasp

    def diverging(*args, **kwargs):
        episode, grasp = original(*args, **kwargs)
        episode.diverged = True
        return episode, grasp

    monkeypatch.setattr(pipeline, "transfer_stage_with_grasp", diverging)
    (row,) = run_manifest(load_manifest(path), RunOptions(progress=False)).rows
    assert row["status"] == "failed" and row["stage"] == "transfer" and "diverged" in row["reason"]


def test_selection_and_dry_run(tmp_path, capsys):
    path = write_manifest(tmp_path)
    report = run_manifest(load_manifest(path), RunOptions(progress=False, only=["duck"]))
    assert [r["entry"] for r in report.rows] == ["duck"]
    report = run_manifest(load_manifest(path), RunOptions(progress=False, limit=2))
    assert [r["entry"] for r in report.rows] == ["mug", "cup", "duck"]  # duck is already done
    assert main([str(path), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert (
        "mug" in out and "cached" in out and "run source, propose, transfer, judge" in out
    )  # bottle
    assert not (tmp_path / "out" / "work" / "waterbottle").exists()
    assert main([str(path), "--only", "nope"]) == 2
    assert main(["report", str(tmp_path / "out")]) == 0
    assert "grab-myodm" in capsys.readouterr().out
    csv = (tmp_path / "out" / "summary.csv").read_text().splitlines()
    assert csv[0].startswith("index,entry") and len(csv) == 4


def test_kill9_mid_run_then_resume_matches_an_uninterrupted_run(tmp_path):
    killed, clean = tmp_path / "killed", tmp_path / "clean"
    killed.mkdir(), clean.mkdir()
    for folder in (killed, clean):
        write_manifest(folder)
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    cmd = [sys.executable, "-m", "pkda_datagen.cli", "m.yaml", "--no-progress"]
    proc = subprocess.Popen(
        cmd, cwd=killed, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    deadline = time.time() + 240
    marker = killed / "out" / "work" / "cup" / "status.json"
    while not marker.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert proc.poll() is None, "the run finished before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (killed / "out" / "datasets" / "adroit_25hz").exists()
    assert subprocess.run(cmd, cwd=killed, env=env, capture_output=True).returncode == 0
    assert subprocess.run(cmd, cwd=clean, env=env, capture_output=True).returncode == 0
    got = dataset_content(killed / "out" / "datasets" / "adroit_25hz")
    want = dataset_content(clean / "out" / "datasets" / "adroit_25hz")
    assert [e for e, _ in got] == [e for e, _ in want] == ["mug", "cup", "duck", "waterbottle"]
    for (_, a), (_, b) in zip(got, want):
        np.testing.assert_array_equal(a, b)
    assert not list((killed / "out" / "datasets").glob("*.partial"))


def test_two_workers_and_ray_give_the_same_verdicts(tmp_path):
    pytest.importorskip("ray")
    import ray

    folders = {k: tmp_path / k for k in ("inline", "pool", "ray")}
    for folder in folders.values():
        folder.mkdir()
        write_manifest(folder)
    verdicts = {}
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        for kind, folder in folders.items():
            options = RunOptions(
                progress=False,
                workers=2 if kind != "inline" else 1,
                executor="ray" if kind == "ray" else "local",
            )
            report = run_manifest(load_manifest(folder / "m.yaml"), options)
            verdicts[kind] = [
                (r["entry"], r["sr_grasp"], r["sr_follow"], r["tsr"], r["ep_m"], r["dtw"])
                for r in report.rows
            ]
    finally:
        ray.shutdown()
    assert verdicts["inline"] == verdicts["pool"] == verdicts["ray"]
    assert len(verdicts["inline"]) == 4


def test_the_cpu_budget_is_an_argument_not_the_environment(tmp_path, monkeypatch):
    from pkda_datagen.executors import make_executor

    seen = []
    original = pipeline.transfer_stage_with_grasp

    def spy(*args, cpus=None, **kwargs):
        seen.append(cpus)
        return original(*args, cpus=cpus, **kwargs)

    monkeypatch.setattr(pipeline, "transfer_stage_with_grasp", spy)
    monkeypatch.delenv("PKDA_CPUS_PER_ENTRY", raising=False)
    path = write_manifest(tmp_path, TASKS[:1])
    run_manifest(load_manifest(path), RunOptions(progress=False))
    assert seen == [os.cpu_count() or 1]  # the inline executor gives the entry every core
    assert "PKDA_CPUS_PER_ENTRY" not in os.environ
    pool = make_executor("local", 2)
    try:
        assert pool._cpus == max(1, (os.cpu_count() or 1) // 2)
    finally:
        pool.close()


def test_a_demo_entry_gets_a_quality_line_and_its_files_source_kind(tmp_path):
    from pkda_datagen.manifest import load_manifest as load

    seed = write_manifest(tmp_path, TASKS[:1])
    demo = pipeline.source_stage(load(seed).entries[0])
    demo.object_mesh = str(Path(demo.object_mesh).resolve())
    demo.save(tmp_path / "capture.npz")
    path = write_manifest(
        tmp_path, (), extra_entries="  - {id: mine, source: {kind: demo, path: capture.npz}}"
    )
    (row,) = run_manifest(load_manifest(path), RunOptions(progress=False)).rows
    assert row["source"] == "grab-myodm"  # the file's own source_kind, not "demo"
    assert (
        row["demo_ok"] is not None and "thumb+1" in row["demo_quality"]
    )  # the check runs for demo files too
    if not row["demo_ok"]:  # 1 s of the mug demonstration: the mug hardly moves yet
        assert "demo flagged bad: the object moves in only" in row["reason"]


def test_quality_gate_skips_a_flagged_demonstration(tmp_path, monkeypatch):
    path = write_manifest(tmp_path, TASKS[:1])
    path.write_text(path.read_text().replace("  control:", "  quality: {gate: true}\n  control:"))
    spy = StageSpy(monkeypatch)
    (row,) = run_manifest(load_manifest(path), RunOptions(progress=False)).rows
    # 1 s of mug_drink3: the mug hardly moves yet, so the check flags it and nothing else runs
    assert (
        row["status"] == "skipped" and "quality.gate" in row["reason"] and row["demo_ok"] is False
    )
    assert spy.calls == ["source_stage"]
    assert code_of(path) == 0


def test_videos_encoded_in_two_workers_give_the_dataset_of_an_inline_run(tmp_path):
    """Rendering and encoding happen in the workers (export.videos); the driver only appends, in
    manifest order, so the dataset is the same, file for file, as one written inline."""
    import pyarrow.parquet as pq

    roots = {}
    for kind, workers in (("inline", 1), ("pool", 2)):
        folder = tmp_path / kind
        folder.mkdir()
        write_manifest(folder, TASKS[:3])
        report = run_manifest(
            load_manifest(folder / "m.yaml"), RunOptions(progress=False, workers=workers)
        )
        assert all(r["exported"] for r in report.rows)
        assert all(
            r["s_render"] is not None for r in report.rows
        )  # the worker rendered each episode
        roots[kind] = folder / "out" / "datasets" / "adroit_25hz"
    videos = {
        k: sorted(p.relative_to(r) for p in (r / "videos").rglob("*.mp4")) for k, r in roots.items()
    }
    assert videos["inline"] == videos["pool"] and videos["inline"]
    for rel in videos["inline"]:
        assert (roots["inline"] / rel).read_bytes() == (roots["pool"] / rel).read_bytes(), rel
    for rel in sorted(
        p.relative_to(roots["inline"]) for p in (roots["inline"] / "data").rglob("*.parquet")
    ):
        assert pq.read_table(roots["inline"] / rel).equals(pq.read_table(roots["pool"] / rel)), rel
    assert dataset_content(roots["inline"])[0][0] == dataset_content(roots["pool"])[0][0]
    stats = {k: json.loads((r / "meta" / "stats.json").read_text()) for k, r in roots.items()}
    assert stats["inline"] == stats["pool"]


def test_depth_is_written_beside_the_dataset(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    export = (
        "{keep: all, cameras: [{name: front, width: 40, height: 32, depth: true}, "
        "{name: side, width: 40, height: 32, azimuth_deg: 30}]}"
    )
    write_manifest(tmp_path, TASKS[:2], export=export)
    report = run_manifest(load_manifest(tmp_path / "m.yaml"), RunOptions(progress=False))
    assert all(r["exported"] for r in report.rows)
    root = tmp_path / "out" / "datasets" / "adroit_25hz"
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["pkda"]["depth"]["cameras"] == ["front"]
    lines = [
        json.loads(x) for x in (root / "meta" / "pkda_episodes.jsonl").read_text().splitlines()
    ]
    ds = LeRobotDataset("pkda/m_adroit_25hz", root=root)  # LeRobot ignores the extra folder
    for line in lines:
        with np.load(root / line["depth"]) as z:
            assert z.files == ["front"]  # only the camera that asked for it
            depth = z["front"]
        assert depth.dtype == np.float16 and depth.shape == (line["num_frames"], 32, 40)
        # the camera is aimed at the workspace, so the hand and object lie 0.1-3 m away in the middle
        middle = depth[:, 12:20, 16:24].astype(np.float32)
        assert np.all(np.isfinite(middle)) and 0.1 < float(np.median(middle)) < 3.0
    assert ds.num_episodes == 2


def test_the_worker_makes_the_recording_and_the_driver_only_writes_its_bytes(tmp_path, monkeypatch):
    """The Rerun recording is made where the entry's scene already is (the worker); the driver
    writes the bytes it gets and builds no scene of its own. Without the worker's recording (a
    deleted ``.rrd``, all stages cached) the export makes it from the stored artifacts."""
    import rerun.dataframe as rdf

    from pkda_datagen.export import datasets
    from pkda_datagen.export.rerun import recording

    made = []
    real = recording.recording_bytes
    monkeypatch.setattr(recording, "recording_bytes", lambda *a: made.append(a[0].id) or real(*a))
    driver_scenes = []
    monkeypatch.setattr(
        datasets._StoredEntry,
        "scene",
        property(
            lambda self: (
                driver_scenes.append(self.entry.id) or pipeline.scene_for(self.entry, self.demo)
            )
        ),
    )
    write_manifest(tmp_path, TASKS[:1])
    (row,) = run_manifest(load_manifest(tmp_path / "m.yaml"), RunOptions(progress=False)).rows
    rrd = tmp_path / "out" / "rerun" / "mug.rrd"
    assert made == ["mug"] and row["s_record"] is not None and driver_scenes == []
    assert rdf.load_recording(rrd).recording_id() == "mug"
    status = json.loads((tmp_path / "out" / "work" / "mug" / "status.json").read_text())
    assert status["rerun_key"]

    rrd.unlink()
    run_manifest(load_manifest(tmp_path / "m.yaml"), RunOptions(progress=False))
    assert rdf.load_recording(rrd).recording_id() == "mug"
    assert (made, driver_scenes) == (["mug"], ["mug"])  # nothing to run: the export made it
