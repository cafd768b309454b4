"""Variants end to end: made from the source entry's stored grasp, exported as episodes of its
dataset with their parameters; a nominal variant replays the source episode exactly."""

import dataclasses
import json

import numpy as np
import pytest

from pkda_datagen import artifacts as art
from pkda_datagen.manifest import load_manifest
from pkda_datagen.runner import RunOptions, run_manifest
from tests.variants.latest_checkpoint import latest_checkpoint_kept

RANGES = (
    "object_x_m: [-0.04, 0.04], object_y_m: [-0.04, 0.04], object_yaw_deg: [-25, 25], "
    "mass_scale: [0.8, 1.2], friction_scale: [0.8, 1.2], hand_offset_m: [-0.02, 0.02], "
    "gain_scale: [0.9, 1.1]"
)


def _manifest(folder, extra: str = "") -> object:
    path = folder / "m.yaml"
    path.write_text(f"""
output: out
defaults:
  hand: adroit
  max_seconds: 1.2
  control: {{control_rate_hz: 25}}
  adapt: {{max_env_steps: 256, n_steps: 64, n_envs: 1}}   # the pkda pipeline, a token PPO budget
  export: {{keep: all, cameras: [{{name: front, width: 40, height: 32}}]}}
entries:
  - id: mug
    source: {{kind: grab-myodm, task: mug_drink3}}
    variants: {{count: 2}}
  - id: moved
    source: {{kind: grab-myodm, task: mug_drink3}}
    seed: 1
    variants: {{count: 2, {RANGES}}}
{extra}""")
    return path


def _episode(out, entry_id):
    return art.episode_from_bytes(art.EntryStore(out, entry_id).read("transfer"))


@pytest.fixture(scope="module")
def ran(tmp_path_factory):
    folder = tmp_path_factory.mktemp("variants")
    manifest = load_manifest(_manifest(folder))
    with latest_checkpoint_kept():
        report = run_manifest(manifest, RunOptions(progress=False))
    return manifest, report


def test_nominal_variants_replay_the_source_episode_exactly(ran):
    manifest, report = ran
    out = manifest.output
    rows = {r["entry"]: r for r in report.rows}
    assert [r["entry"] for r in report.rows] == [
        "mug", "mug.v000", "mug.v001", "moved", "moved.v000", "moved.v001"
    ]  # fmt: skip
    assert all(r["status"] == "ok" for r in rows.values()), rows
    grasp = art.grasp_from_bytes(art.EntryStore(out, "mug").read("grasp"))
    assert grasp.model is not None and grasp.pregrasp_step is not None  # a learned residual
    source = _episode(out, "mug")
    for vid in ("mug.v000", "mug.v001"):
        variant = _episode(out, vid)
        for f in dataclasses.fields(source):
            a, b = getattr(source, f.name), getattr(variant, f.name)
            if isinstance(a, np.ndarray):
                np.testing.assert_array_equal(a, b, err_msg=f.name)
        for key in ("sr_grasp", "sr_follow", "ep_m", "er_deg", "tsr", "dtw", "success"):
            assert rows[vid][key] == rows["mug"][key]
        # made from the stored grasp: no training, no grasp of its own
        assert not (art.EntryStore(out, vid).dir / art.FILES["grasp"]).exists()


def test_moved_variants_start_where_their_parameters_put_the_object(ran):
    manifest, _ = ran
    out = manifest.output
    source = _episode(out, "moved")
    for entry in manifest.entries:
        if entry.parent_id != "moved":
            continue
        params = entry.variant
        motion = params.object_motion(source.ref_object_pos_world[0])
        variant = _episode(out, entry.id)
        np.testing.assert_allclose(
            variant.ref_object_pos_world, motion.points(source.ref_object_pos_world), atol=1e-9
        )
        np.testing.assert_allclose(
            variant.object_pos_world[0], motion.points(source.object_pos_world[:1])[0], atol=2e-3
        )
        shift = np.linalg.norm(variant.object_pos_world[0, :2] - source.object_pos_world[0, :2])
        assert shift > 1e-3  # really moved
        assert not np.array_equal(variant.ctrl, source.ctrl)


def test_variants_are_episodes_of_the_dataset_with_their_parameters(ran):
    manifest, report = ran
    (dataset,) = report.datasets
    lines = [
        json.loads(x) for x in (dataset / "meta" / "pkda_episodes.jsonl").read_text().splitlines()
    ]
    assert [x["entry_id"] for x in lines] == [r["entry"] for r in report.rows]
    params = {e.id: e.variant for e in manifest.entries}
    for line in lines:
        p = params[line["entry_id"]]
        assert ("variant" in line) == (p is not None)
        if p is not None:
            assert line["variant"] == p.to_dict()
    # one recording per source entry, none per variant (variants.rerun is off by default)
    assert sorted(p.name for p in (manifest.output / "rerun").glob("*.rrd")) == [
        "moved.rrd",
        "mug.rrd",
    ]


def test_the_summary_totals_variants_apart_from_their_sources(ran):
    from pkda_datagen.report import group_rows

    _, report = ran
    groups = {g["source"]: g for g in group_rows(report.rows)}
    assert groups["grab-myodm"]["entries"] == 2
    assert groups["grab-myodm variants"]["entries"] == 4
    assert {r["variant_of"] for r in report.rows} == {"", "mug", "moved"}
    from pkda_datagen.runner import format_report

    text = format_report(report)  # a line per source entry's variants, not a row per variant
    assert "mug.v000" not in text and "variants of" in text
    (line,) = [x for x in text.splitlines() if x.startswith("moved ")][-1:]
    assert line.split()[1:3] == ["2", "0"]  # 2 variants, 0 failed


def test_a_second_run_is_cached_and_a_lone_variant_needs_its_source(ran, tmp_path):
    manifest, first = ran
    again = run_manifest(manifest, RunOptions(progress=False, only=["mug"]))
    assert [p.action for p in again.plans] == ["cached"] * 6
    elsewhere = load_manifest(manifest.path, output=tmp_path / "fresh")
    report = run_manifest(elsewhere, RunOptions(progress=False, only=["mug.v000"]))
    (row,) = [r for r in report.rows if r["entry"] == "mug.v000"]
    assert row["status"] == "failed" and "run the source entry first" in row["reason"]


def test_dry_run_sums_up_the_variants_per_source_entry(ran, capsys):
    manifest, _ = ran
    run_manifest(manifest, RunOptions(progress=False, dry_run=True))
    lines = capsys.readouterr().out.splitlines()
    assert any(x.split()[:2] == ["mug.v*", "2"] and x.endswith("2 cached") for x in lines), lines
    assert not any("mug.v000" in x for x in lines)


def test_a_success_target_stops_the_variants(tmp_path):
    path = tmp_path / "m.yaml"
    path.write_text("""
output: out
defaults:
  pipeline: retarget_only            # open loop: a nominal variant is the source episode again
  control: {control_rate_hz: 25}
  export: {keep: successes, camera: false, rerun: false}
  object: {hulls: auto}              # MyoDM's shipped hulls: with them duck_lift holds open loop
entries:
  - id: duck
    source: {kind: grab-myodm, task: duck_lift}
    variants: {count: 4, successes: 2}
""")
    report = run_manifest(load_manifest(path), RunOptions(progress=False))
    rows = {r["entry"]: r for r in report.rows}
    assert rows["duck"]["success"], rows["duck"]["reason"]  # duck_lift succeeds retarget-only
    assert [rows[f"duck.v00{k}"]["status"] for k in range(4)] == ["ok", "ok", "skipped", "skipped"]
    assert "variants.successes" in rows["duck.v002"]["reason"]
    (dataset,) = report.datasets
    lines = (dataset / "meta" / "pkda_episodes.jsonl").read_text().splitlines()
    assert [json.loads(x)["entry_id"] for x in lines] == ["duck", "duck.v000", "duck.v001"]


def _mug_again(ran, tmp_path, variants: str):
    """The stored ``mug`` entry run again into a fresh output with ``variants: {variants}``; the
    output folder and the report (the source is cached, its variant runs)."""
    import shutil

    manifest, _ = ran
    out = tmp_path / "out"
    shutil.copytree(manifest.output / "work" / "mug", out / "work" / "mug")
    path = tmp_path / "m.yaml"
    text = manifest.path.read_text().replace("variants: {count: 2}", f"variants: {variants}")
    path.write_text(text.replace("output: out", f"output: {out}"))
    before = art.EntryStore(out, "mug").read("grasp")
    report = run_manifest(load_manifest(path), RunOptions(progress=False, only=["mug"]))
    assert [p.action for p in report.plans][:2] == ["cached", "run"]  # the source is not retrained
    assert art.EntryStore(out, "mug").read("grasp") == before
    return out, {r["entry"]: r for r in report.rows}


def test_fine_tune_trains_a_failing_variant_on_and_never_the_stored_grasp(ran, tmp_path):
    _, rows = _mug_again(ran, tmp_path, "{count: 1, fine_tune_env_steps: 64}")
    assert rows["mug.v000"]["status"] == "ok"
    assert "fine-tuned the residual for 64 env steps" in rows["mug.v000"]["reason"]


def test_execution_noise_disturbs_a_nominal_variant_and_keeps_the_expert_targets(ran, tmp_path):
    noise = "{count: 1, execution_noise_rad: 0.05, execution_noise_m: 0.004}"
    out, rows = _mug_again(ran, tmp_path, noise)
    assert rows["mug.v000"]["status"] == "ok"
    source, variant = _episode(out, "mug"), _episode(out, "mug.v000")
    # the same scene and start, but the hand was disturbed: another motion ...
    np.testing.assert_array_equal(variant.qpos[0], source.qpos[0])
    assert np.abs(variant.qpos - source.qpos).max() > 1e-3
    # ... and the recorded actions are the expert's, taken at the disturbed states
    assert not np.array_equal(variant.ctrl, source.ctrl)
