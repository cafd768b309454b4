"""A hand that exists only as a YAML in the test runs through the whole pipeline."""

from pkda_datagen.manifest import load_manifest
from pkda_datagen.runner import RunOptions, run_manifest
from tests.test_hands import adroit_four_finger_yaml


def test_yaml_only_hand_retargets_and_rolls_out(tmp_path):
    hand_yaml = adroit_four_finger_yaml(tmp_path)
    path = tmp_path / "m.yaml"
    path.write_text(f"""
output: out
defaults:
  hand: {hand_yaml}
  pipeline: retarget_only
  max_seconds: 0.6
  control: {{control_rate_hz: 25}}
  sim: {{image_height: 24, image_width: 32}}
  export: {{keep: all, rerun: false}}
entries: [{{id: mug, source: {{kind: grab-myodm, task: mug_drink3}}}}]
""")
    (row,) = run_manifest(load_manifest(path), RunOptions(progress=False)).rows
    assert row["status"] == "ok" and row["hand"] == "adroit4" and row["exported"]
    assert row["retarget_tip_mm"] < 10
    from pkda_datagen.artifacts import episode_from_bytes

    episode = episode_from_bytes((tmp_path / "out" / "work" / "mug" / "episode.npz").read_bytes())
    assert episode.finger_names == ["thumb", "index", "middle", "ring"]
    assert episode.fingertips_world.shape[1] == 4 and episode.num_steps == 16
