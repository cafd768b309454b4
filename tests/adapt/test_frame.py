"""SourceFrame: a stored residual policy observes and acts in a moved scene as in its own."""

import numpy as np
import pytest

from pkda_datagen import pipeline
from pkda_datagen.adapt.frame import SourceFrame, SourceFramePolicy
from pkda_datagen.adapt.player import EpisodePlayer
from pkda_datagen.manifest import load_manifest
from pkda_datagen.plan import mount_joints, mount_pose
from pkda_datagen.poses import RigidMotion, quat_geodesic_rad


@pytest.fixture(scope="module")
def task_and_obs(tmp_path_factory):
    path = tmp_path_factory.mktemp("frame") / "m.yaml"
    path.write_text("""
defaults: {max_seconds: 1.2, control: {control_rate_hz: 25}}
entries:
  - {id: mug, source: {kind: grab-myodm, task: mug_drink3}}
""")
    entry = load_manifest(path).entries[0]
    demo = pipeline.source_stage(entry)
    proposal = pipeline.propose_stage(entry, demo)
    scene = pipeline.scene_for(entry, demo)
    player = EpisodePlayer.build(
        entry.settings, demo, proposal, scene, pipeline.primary_in_scene_order(proposal, scene)
    )
    task = player.task
    import mujoco

    data = mujoco.MjData(scene.model)
    task.restore(data)
    mujoco.mj_forward(scene.model, data)
    return task, task.observe(data, task.pregrasp_step).astype(np.float64)


MOTION = RigidMotion.on_table(np.deg2rad(25.0), np.array([0.02, -0.01, 0.05]), [0.04, -0.03])


def test_positions_and_orientations_are_moved_and_the_rest_kept(task_and_obs):
    task, obs = task_and_obs
    moved = SourceFrame(task, MOTION.inverse()).observation_to_source(obs)  # applies MOTION
    frame = SourceFrame(task, MOTION)
    start, count = frame.point_blocks[1]  # the fingertips
    np.testing.assert_allclose(
        moved[start : start + 3 * count].reshape(count, 3),
        MOTION.points(obs[start : start + 3 * count].reshape(count, 3)),
        atol=1e-5,
    )
    q_at = frame.quat_at[0]
    turned = quat_geodesic_rad(moved[q_at : q_at + 4], obs[q_at : q_at + 4])
    assert turned == pytest.approx(np.deg2rad(25.0), abs=1e-5)
    tail = frame.quat_at[1] + 4
    np.testing.assert_array_equal(moved[tail:], obs[tail:].astype(np.float32))
    fingers = [i for i in range(len(task.scene.hand_qpos_adr)) if i not in frame.mount_qpos]
    np.testing.assert_array_equal(moved[fingers], obs[fingers].astype(np.float32))
    # and back: the source frame of the moved observation is the observation
    np.testing.assert_allclose(frame.observation_to_source(moved), obs, atol=2e-5)


def test_the_wrist_translation_residual_turns_with_the_motion(task_and_obs):
    task, obs = task_and_obs
    frame = SourceFrame(task, MOTION)
    delta = np.zeros(task.num_actuators)
    xyz = frame.mount_translation_act
    delta[xyz[0]] = 1.0  # +x in the source frame
    finger = next(
        a for a in range(task.num_actuators) if a not in xyz and a not in frame.mount_hinge_act
    )
    delta[finger] = 0.3  # a finger's joint-space residual stays
    world = frame.action_to_world(delta, obs)
    np.testing.assert_allclose(world[xyz], MOTION.rot_world @ [1.0, 0.0, 0.0], atol=1e-6)
    assert world[finger] == pytest.approx(0.3)

    class Echo:  # a policy returning what it saw of the fingertips, to check the wiring
        def predict(self, seen, deterministic=True):
            return np.asarray(seen[: task.num_actuators]), None

    action, _ = SourceFramePolicy(Echo(), frame).predict(obs)
    assert action.shape == (task.num_actuators,)


def test_a_wrong_observation_size_is_named(task_and_obs):
    task, obs = task_and_obs
    with pytest.raises(ValueError, match="observation of"):
        SourceFrame(task, MOTION).observation_to_source(obs[:-1])


def test_a_hinge_residual_turns_the_hand_as_it_would_in_the_source_frame(task_and_obs):
    task, source_obs = task_and_obs
    # the source scene's observation moved into the variant's world, and the frame back from it
    obs = SourceFrame(task, MOTION.inverse()).observation_to_source(source_obs).astype(np.float64)
    frame = SourceFrame(task, MOTION)
    q_world = obs[frame.mount_qpos]
    q_source = mount_joints(frame.back.matrix() @ mount_pose(q_world), q_world)
    delta = np.zeros(task.num_actuators)
    offset = np.array([0.3, -0.5, 0.8])
    delta[frame.mount_hinge_act] = offset
    world = frame.action_to_world(delta, obs)
    small = 1e-4  # the residual scaled down to where the map is linear
    turned_in_world = mount_pose(q_world + small * np.r_[0, 0, 0, world[frame.mount_hinge_act]])
    turned_in_source = MOTION.matrix() @ mount_pose(q_source + small * np.r_[0, 0, 0, offset])
    np.testing.assert_allclose(turned_in_world[:3, :3], turned_in_source[:3, :3], atol=1e-7)
    # not the joint offsets themselves: the turn about the vertical changes the hinges' axes
    assert np.abs(world[frame.mount_hinge_act] - offset).max() > 1e-2
    np.testing.assert_allclose(
        SourceFrame(task, RigidMotion.on_table(0.0, np.zeros(3), [0.03, 0.0])).hinge_jacobian(obs),
        np.eye(3),
        atol=1e-8,
    )
