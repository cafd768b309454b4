"""transfer_stage dispatch and the adapt:/plan:/pipeline: settings."""

import numpy as np

from pkda_datagen import pipeline
from pkda_datagen.manifest import load_manifest


def _manifest(tmp_path, text):
    path = tmp_path / "m.yaml"
    path.write_text(text)
    return load_manifest(path)


def test_settings_defaults_are_the_papers(tmp_path):
    m = _manifest(tmp_path, "entries: [{source: {kind: grab-myodm, task: mug_drink3}}]\n")
    s = m.entries[0].settings
    assert s.pipeline == "pkda"
    a = s.adapt
    assert (a.guiding_finger, a.trigger, a.rescale) == ("thumb", "nearest", True)
    assert (a.contact_tolerance_m, a.contact_distance_m, a.alpha) == (
        0.06,
        0.002,
        (10.0, 10.0, 20.0),
    )
    assert (a.batch_size, a.gamma, a.clip_range, a.target_tolerance_m) == (64, 0.995, 0.3, 0.05)


def test_unknown_adapt_and_plan_fields_are_reported(tmp_path):
    m = _manifest(
        tmp_path,
        """
entries:
  - {id: a, source: {kind: grab-myodm, task: mug_drink3}, adapt: {guiding_fingr: thumb}}
  - {id: b, source: {kind: grab-myodm, task: mug_drink3}, plan: {blend: 1}}
  - {id: c, source: {kind: grab-myodm, task: mug_drink3}, pipeline: dgrasp}
  - {id: d, source: {kind: grab-myodm, task: mug_drink3}, adapt: {guiding_finger: ring}}
""",
    )
    problems = {bad.id: " ".join(bad.problems) for bad in m.invalid}
    assert "guiding_fingr" in problems["a"] and "did you mean guiding_finger" in problems["a"]
    assert "plan.blend" in problems["b"]
    assert "pipeline" in problems["c"] and "retarget_only" in problems["c"]
    assert "adapt.guiding_finger" in problems["d"]


def test_retarget_only_dispatch_keeps_todays_rollout(tmp_path):
    m = _manifest(
        tmp_path,
        """
defaults: {max_seconds: 0.4, pipeline: retarget_only, control: {control_rate_hz: 25}, export: {camera: false}}
entries: [{id: mug, source: {kind: grab-myodm, task: mug_drink3}}]
""",
    )
    entry = m.entries[0]
    demo = pipeline.source_stage(entry)
    proposal = pipeline.propose_stage(entry, demo)
    scene = pipeline.scene_for(entry, demo)
    episode, grasp = pipeline.transfer_stage_with_grasp(entry, demo, proposal, scene)
    assert grasp is None
    again = pipeline.transfer_stage(entry, demo, proposal, scene)
    np.testing.assert_array_equal(episode.sim_qpos, again.sim_qpos)
    np.testing.assert_array_equal(
        pipeline.rollout_stage(entry, demo, proposal, scene).sim_qpos, episode.sim_qpos
    )
