"""Short-horizon rollout of the primary control on a real GRAB task."""

import numpy as np
import pytest

from pkda_datagen import pipeline
from pkda_datagen.manifest import load_manifest


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    path = tmp_path_factory.mktemp("roll") / "m.yaml"
    path.write_text("""
defaults: {max_seconds: 0.8, control: {control_rate_hz: 25}, sim: {image_height: 32, image_width: 40}}
entries: [{id: mug, source: {kind: grab-myodm, task: mug_drink3}}]
""")
    entry = load_manifest(path).entries[0]
    demo = pipeline.source_stage(entry)
    proposal = pipeline.propose_stage(entry, demo)
    scene = pipeline.scene_for(entry, demo)
    return pipeline.rollout_stage(entry, demo, proposal, scene), proposal, demo


def test_episode_shapes(episode):
    ep, proposal, demo = episode
    S = ep.num_steps
    assert S == proposal.a_primary.shape[0] == 21  # 0.8 s at 25 Hz, both ends
    assert ep.qpos.shape == (S, 30) and ep.ctrl.shape == (S, 30) and ep.sim_qpos.shape[1] == 37
    assert ep.images["front"].shape == (S, 32, 40, 3) and ep.images["front"].dtype == np.uint8
    assert ep.fingertips_world.shape == (S, 5, 3) and ep.human_fingertips_world.shape == (S, 5, 3)
    np.testing.assert_allclose(ep.ref_object_pos_world[0], demo.object_pos_world[0])
    assert not ep.diverged


def test_primary_control_tracks_the_retargeted_wrist(episode):
    ep, proposal, _ = episode
    # the floating wrist follows the fitted trajectory within a couple of centimetres
    wrist = [ep.joint_names.index(n) for n in ("ARTx", "ARTy", "ARTz")]
    q_index = [proposal.joint_names.index(n) for n in ("ARTx", "ARTy", "ARTz")]
    err = np.abs(ep.qpos[:, wrist] - proposal.q_control[:, q_index]).max()
    assert err < 0.02, err


def test_rollout_is_deterministic(episode, tmp_path):
    ep, proposal, demo = episode
    from pkda_datagen.rollout import run_episode
    from pkda_datagen.scene import SimSettings

    entry_scene = pipeline.scene_for(load_manifest_for(tmp_path), demo)
    ctrl = proposal.a_primary[:, [proposal.actuator_names.index(n) for n in entry_scene.actuator_names]]
    again = run_episode(entry_scene, demo, ctrl, proposal.q_control[0], np.zeros(30), 25, SimSettings(),
                        render=False, hand_joint_names=proposal.joint_names)
    first = run_episode(entry_scene, demo, ctrl, proposal.q_control[0], np.zeros(30), 25, SimSettings(),
                        render=False, hand_joint_names=proposal.joint_names)
    np.testing.assert_array_equal(again.sim_qpos, first.sim_qpos)


def load_manifest_for(tmp_path):
    path = tmp_path / "m.yaml"
    path.write_text("entries: [{id: mug, source: {kind: grab-myodm, task: mug_drink3}}]\n")
    return load_manifest(path).entries[0]
