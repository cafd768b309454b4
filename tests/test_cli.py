"""End to end on real GRAB data with short horizons: good entries finish beside bad ones."""

import json

import numpy as np
import pytest

from pkda_datagen.cli import main


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cli")
    corrupt = tmp / "corrupt.npz"
    corrupt.write_bytes(b"PK\x03\x04 not really a zip")
    manifest = tmp / "m.yaml"
    manifest.write_text(f"""
output: out
defaults:
  hand: adroit
  max_seconds: 1.2
  control: {{control_rate_hz: 25}}
  adapt: {{max_env_steps: 256, n_steps: 64, n_envs: 1}}   # the default pkda pipeline, a token PPO budget
  sim: {{image_height: 48, image_width: 64}}
  export: {{keep: all}}
entries:
  - id: mug
    source: {{kind: grab-myodm, task: mug_drink3}}
  - id: corrupt
    source: {{kind: demo, path: {corrupt}}}
  - id: badhand
    hand: shadow
    source: {{kind: grab-myodm, task: mug_drink3}}
  - id: typo
    source: {{kind: grab-myodm, task: mug_drink3}}
    contrl: {{control_rate_hz: 25}}
  - id: unknown_task
    source: {{kind: grab-myodm, task: mug_drink}}
""")
    code = main([str(manifest), "--no-progress"])
    return tmp / "out", code


def test_exit_code_and_summary(run, capsys):
    out, code = run
    assert code == 1
    summary = json.loads((out / "summary.json").read_text())
    rows = {r["entry"]: r for r in summary["entries"]}
    assert set(rows) == {"mug", "corrupt", "badhand", "typo", "unknown_task"}
    assert rows["mug"]["status"] == "ok" and rows["mug"]["exported"]
    assert rows["mug"]["retarget_tip_mm"] < 20
    assert (
        rows["corrupt"]["status"] == "failed"
        and "truncated or not an .npz" in rows["corrupt"]["reason"]
    )
    assert (
        rows["badhand"]["status"] == "invalid"
        and "unknown hand 'shadow'" in rows["badhand"]["reason"]
    )
    assert rows["typo"]["status"] == "invalid" and "contrl" in rows["typo"]["reason"]
    assert (
        rows["unknown_task"]["status"] == "failed"
        and "mug_drink3" in rows["unknown_task"]["reason"]
    )
    assert summary["failed"] == 4
    groups = {(g["source"], g["hand"]): g for g in summary["groups"]}
    assert (
        groups["grab-myodm", "adroit"]["entries"],
        groups["grab-myodm", "adroit"]["failed"],
    ) == (2, 1)
    assert groups["demo", "adroit"]["failed"] == 1


def test_dataset_loads_with_lerobot(run):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out, _ = run
    root = out / "datasets" / "adroit_25hz"
    ds = LeRobotDataset("pkda/m_adroit_25hz", root=root)
    assert ds.num_episodes == 1
    frame = ds[0]
    assert frame["observation.state"].shape == (30,)
    assert frame["action"].shape == (30,)
    assert frame["observation.environment_state"].shape == (7,)
    for camera in ("front", "side", "wrist"):  # the default cameras, sized by sim.image_*
        assert frame[f"observation.images.{camera}"].shape == (3, 48, 64)
    assert "tsr_success" in frame and "dtw_distance" in frame
    assert "non-commercial" in ds.meta.info["license"]
    assert ds.meta.features["observation.state"]["names"][0] == "ARTx"


def test_artifacts_and_recording(run):
    out, _ = run
    work = out / "work" / "mug"
    for name in (
        "demo.npz",
        "proposal.npz",
        "episode.npz",
        "verdict.json",
        "keys.json",
        "status.json",
    ):
        assert (work / name).is_file()
    assert (out / "rerun" / "mug.rrd").stat().st_size > 10_000
    row = json.loads((work / "status.json").read_text())["row"]
    assert all(
        row[f"s_{s}"] is not None for s in ("source", "propose", "transfer", "judge", "export")
    )
    proposal = np.load(work / "proposal.npz")
    assert proposal["a_primary"].shape[1] == 30
    assert "truncated" in (out / "work" / "corrupt" / "log.txt").read_text()


def test_the_learned_grasp_is_kept(run):
    from pkda_datagen import artifacts as art

    out, _ = run
    store = art.EntryStore(out, "mug")
    assert store.has(
        "grasp", store.keys()["transfer"]
    )  # keyed with the transfer stage that made it
    grasp = art.grasp_from_bytes(store.read("grasp"), load_policy=False)
    assert grasp.target_step > 0 and grasp.grasp_end_step >= grasp.target_step - 1


def test_recording_draws_the_scene_object_on_the_reference(run):
    rdf = pytest.importorskip("rerun.dataframe")
    out, _ = run
    rec = rdf.load_recording(out / "rerun" / "mug.rrd")
    ghosts = {
        c.entity_path
        for c in rec.schema().component_columns()
        if c.entity_path.startswith("/world/object_ref/")
    }
    assert ghosts, (
        "the object's geoms (known from the Scene, not guessed) ride on the reference pose"
    )


def test_the_command_freezes_the_collector_after_main_and_returns_its_code(monkeypatch):
    import gc

    from pkda_datagen import cli

    monkeypatch.setattr(cli, "main", lambda argv=None: 3)
    assert gc.get_freeze_count() == 0
    try:
        assert cli.console_main() == 3
        assert gc.get_freeze_count() > 0  # the interpreter's exit has nothing left to walk
    finally:
        gc.unfreeze()


def test_main_called_in_a_process_leaves_the_collector_alone(run):
    import gc

    assert gc.get_freeze_count() == 0  # the module's run called main() in this process
