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
    ctrl = proposal.a_primary[
        :, [proposal.actuator_names.index(n) for n in entry_scene.actuator_names]
    ]
    again = run_episode(
        entry_scene,
        demo,
        ctrl,
        proposal.q_control[0],
        np.zeros(30),
        25,
        SimSettings(),
        render=False,
        hand_joint_names=proposal.joint_names,
    )
    first = run_episode(
        entry_scene,
        demo,
        ctrl,
        proposal.q_control[0],
        np.zeros(30),
        25,
        SimSettings(),
        render=False,
        hand_joint_names=proposal.joint_names,
    )
    np.testing.assert_array_equal(again.sim_qpos, first.sim_qpos)


def load_manifest_for(tmp_path):
    path = tmp_path / "m.yaml"
    path.write_text("entries: [{id: mug, source: {kind: grab-myodm, task: mug_drink3}}]\n")
    return load_manifest(path).entries[0]


def _primary_rollout(tmp_path, demo, proposal, sim):
    from pkda_datagen.rollout import run_controlled, start_data

    scene = pipeline.scene_for(load_manifest_for(tmp_path), demo)
    ctrl = proposal.a_primary[:, [proposal.actuator_names.index(n) for n in scene.actuator_names]]
    data = start_data(
        scene, demo, proposal.q_control[0], np.zeros(30), ctrl[0], proposal.joint_names
    )
    return run_controlled(scene, demo, data, ctrl.shape[0], lambda s, _d: ctrl[s], 25, sim)


def test_episode_records_the_wrist_pose_and_fingertip_forces(episode):
    ep, _, _ = episode
    S = ep.num_steps
    assert ep.wrist_pos_world.shape == (S, 3) and ep.wrist_quat_wxyz.shape == (S, 4)
    np.testing.assert_allclose(np.linalg.norm(ep.wrist_quat_wxyz, axis=1), 1.0, atol=1e-9)
    wrist = [ep.joint_names.index(n) for n in ("ARTx", "ARTy", "ARTz")]
    # the mount's slides: body poses are those of the recorded state (step_control forwards it)
    np.testing.assert_allclose(ep.wrist_pos_world, ep.qpos[:, wrist], atol=1e-9)
    assert ep.fingertip_force_n.shape == (S, 5) and np.all(ep.fingertip_force_n >= 0)
    assert np.all(ep.fingertip_force_n[~ep.fingertip_contact] == 0)
    assert ep.grip_friction_use.shape == (S,) and ep.grip_opposition_deg.shape == (S,)
    touching = ep.hand_object_contact
    assert np.all(np.isnan(ep.grip_friction_use[~touching]))
    assert np.all(ep.grip_friction_use[np.isfinite(ep.grip_friction_use)] >= 0)
    assert ep.stop_reason == "" and np.isnan(ep.stopped_at_s)


def test_recorded_contacts_and_sites_are_those_of_the_recorded_state(episode, tmp_path):
    """The judge reads the contacts the recording holds: they, and the fingertip sites, must be
    of the state recorded beside them, not of the last physics substep before it."""
    import mujoco

    from pkda_datagen.contacts import hand_and_table_contact

    ep, _, demo = episode
    scene = pipeline.scene_for(load_manifest_for(tmp_path), demo)
    data = mujoco.MjData(scene.model)
    for s in range(ep.num_steps):
        data.qpos[:] = ep.sim_qpos[s]
        mujoco.mj_forward(scene.model, data)
        hand, table = hand_and_table_contact(scene, data)
        assert (hand, table) == (ep.hand_object_contact[s], ep.object_table_contact[s]), s
        np.testing.assert_allclose(
            data.site_xpos[scene.tip_site_ids], ep.fingertips_world[s], atol=1e-9
        )


def _start_state(episode, tmp_path):
    """The mug scene and its start state, for states set by hand."""
    from pkda_datagen.rollout import start_data

    _, proposal, demo = episode
    scene = pipeline.scene_for(load_manifest_for(tmp_path), demo)
    zeros = np.zeros(30)
    return scene, start_data(scene, demo, proposal.q_control[0], zeros, zeros, proposal.joint_names)


def test_an_object_past_the_table_edge_out_of_reach_has_left_the_table(episode, tmp_path):
    # hand-made states: the object put by hand above the table, inside and outside its footprint
    # (0.8 m half size by default), below the top's level, and past an edge beside the wrist
    import mujoco

    from pkda_datagen.rollout import fell_off_table
    from pkda_datagen.scene import SimSettings

    scene, data = _start_state(episode, tmp_path)
    sim, oq = SimSettings(), scene.object_qpos_adr

    def at(pos, sim=sim):
        data.qpos[oq : oq + 3] = pos
        mujoco.mj_forward(scene.model, data)
        return fell_off_table(scene, data, sim)

    assert at((0.5, -0.7, 0.3)) is None  # in the air above the table: still over it
    wrist = data.xpos[scene.wrist_body].copy()
    far_corner = np.array((-0.75, 0.75, 0.0))  # over the table, out of the hand's reach
    assert np.linalg.norm(far_corner - wrist) > sim.out_of_reach_m and at(far_corner) is None
    reason = at((1.5, 0.0, 0.3))
    assert reason is not None and reason.startswith("object left the table: past its edge")
    assert "x 1.500" in reason and "sim.table_half_size_m (0.8, 0.8)" in reason
    assert at((0.0, -1.6, 2.0)).startswith("object left the table: past its edge")
    assert at((0.1, 0.1, -0.2)).startswith("object left the table: below it")
    # with a footprint that excludes everything: within reach of the wrist it is carried, not gone
    tiny = SimSettings(table_half_size_m=(1e-3, 1e-3))
    assert at(wrist + (0.0, 0.0, 0.6), tiny) is None
    assert at(wrist + (0.0, 0.0, 1.2), tiny).startswith("object left the table: past its edge")


def test_an_object_faster_than_the_bound_has_diverged(episode, tmp_path):
    # hand-made states: the object's free joint given a speed by hand (25 m/s bound by default)
    import mujoco

    from pkda_datagen.rollout import object_launched
    from pkda_datagen.scene import SimSettings

    scene, data = _start_state(episode, tmp_path)
    sim, dof = SimSettings(), scene.object_dof_adr

    def moving(velocity_m_s, spin_rad_s=(0.0, 0.0, 0.0)):
        data.qvel[dof : dof + 3] = velocity_m_s
        data.qvel[dof + 3 : dof + 6] = spin_rad_s
        mujoco.mj_forward(scene.model, data)
        return object_launched(scene, data, sim)

    assert moving((2.0, -1.0, 1.5)) is None  # faster than any GRAB object, still a hand's speed
    assert moving((0.0, 0.0, 0.0), spin_rad_s=(100.0, 0.0, 0.0)) is None  # spin is not speed
    reason = moving((60.0, 0.0, -80.0))
    assert (
        reason == "simulation diverged (object speed 100 m/s > sim.divergence_object_speed_m_s 25)"
    )


def test_a_launched_object_stops_the_rollout_as_diverged(episode, tmp_path):
    from pkda_datagen.scene import SimSettings

    _, proposal, demo = episode
    # a bound below any motion: the first step that moves the object stops the rollout as
    # diverged, and the steps after repeat the last valid state
    slow = SimSettings(divergence_object_speed_m_s=1e-9)
    ep, diverged = _primary_rollout(tmp_path, demo, proposal, slow)
    assert diverged and ep.diverged and not ep.fell_off_table
    assert ep.stop_reason.startswith("simulation diverged (object speed")
    last = int(round(ep.stopped_at_s * 25))
    np.testing.assert_array_equal(
        ep.sim_qpos[last:], np.repeat(ep.sim_qpos[last : last + 1], ep.num_steps - last, axis=0)
    )


def test_a_launch_past_the_edge_is_a_divergence_not_a_drop(episode, tmp_path):
    # hand-made state: the object out of reach past the edge and moving at 100 m/s; one control
    # period later both checks hold, and the divergence is the one reported
    import mujoco

    from pkda_datagen.rollout import step_and_check
    from pkda_datagen.scene import SimSettings

    scene, data = _start_state(episode, tmp_path)
    oq, dof = scene.object_qpos_adr, scene.object_dof_adr
    data.qpos[oq : oq + 3] = (1.5, 0.0, 0.5)
    data.qvel[dof : dof + 3] = (100.0, 0.0, 0.0)
    mujoco.mj_forward(scene.model, data)
    reason, diverged = step_and_check(scene, data, data.ctrl.copy(), 20, SimSettings())
    assert diverged and reason.startswith("simulation diverged (object speed")
    data.qvel[dof : dof + 3] = 0.0  # at rest there: only the drop is left
    reason, diverged = step_and_check(scene, data, data.ctrl.copy(), 20, SimSettings())
    assert not diverged and reason.startswith("object left the table: past its edge")


def test_an_object_flung_past_the_edge_ends_the_rollout(episode, tmp_path):
    from pkda_datagen.scene import SimSettings

    _, proposal, demo = episode
    # a footprint far smaller than the table's and a reach shorter than the hand's: the object
    # starts outside both, so the first step stops the rollout
    tiny = SimSettings(table_half_size_m=(1e-3, 1e-3), out_of_reach_m=1e-3)
    ep, diverged = _primary_rollout(tmp_path, demo, proposal, tiny)
    assert not diverged and ep.fell_off_table
    assert ep.stop_reason.startswith("object left the table: past its edge")
    assert ep.stopped_at_s == pytest.approx(0.04)


def test_an_object_below_the_table_ends_the_rollout(episode, tmp_path):
    from pkda_datagen.scene import SimSettings

    _, proposal, demo = episode
    # a "table" 10 m up (the manifest would reject it; model_copy skips validation): below it at once
    ep, diverged = _primary_rollout(
        tmp_path, demo, proposal, SimSettings().model_copy(update={"fallen_below_z_m": 10.0})
    )
    assert not diverged and ep.fell_off_table
    assert ep.stop_reason.startswith(
        "object left the table: below it"
    ) and ep.stopped_at_s == pytest.approx(0.04)
    np.testing.assert_array_equal(
        ep.sim_qpos[2:], np.repeat(ep.sim_qpos[1:2], ep.num_steps - 2, axis=0)
    )


def test_a_mujoco_instability_is_the_stop_reason_and_stays_off_stdout(
    episode, tmp_path, capfd, monkeypatch
):
    from pkda_datagen.rollout import run_controlled, start_data

    _, proposal, demo = episode
    monkeypatch.chdir(tmp_path)
    scene = pipeline.scene_for(load_manifest_for(tmp_path), demo)
    ctrl = proposal.a_primary[:, [proposal.actuator_names.index(n) for n in scene.actuator_names]]
    data = start_data(
        scene, demo, proposal.q_control[0], np.zeros(30), ctrl[0], proposal.joint_names
    )
    data.qvel[:] = 1e30  # MuJoCo warns "Nan, Inf or huge value in QACC/QVEL" and resets

    from pkda_datagen.scene import SimSettings

    ep, diverged = run_controlled(
        scene, demo, data, ctrl.shape[0], lambda s, _d: ctrl[s], 25, SimSettings()
    )
    out = capfd.readouterr()
    assert diverged and ep.diverged
    assert ep.stop_reason.startswith("simulation diverged (MuJoCo: Nan, Inf or huge value")
    assert ep.stopped_at_s == pytest.approx(0.0)
    assert "WARNING" not in out.out + out.err and "Nan, Inf" not in out.out + out.err
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


def test_execution_noise_disturbs_the_hand_and_the_episode_keeps_the_controller_targets(
    episode, tmp_path
):
    from pkda_datagen.rollout import run_controlled, start_data
    from pkda_datagen.scene import SimSettings

    _, proposal, demo = episode
    scene = pipeline.scene_for(load_manifest_for(tmp_path), demo)
    ctrl = proposal.a_primary[:, [proposal.actuator_names.index(n) for n in scene.actuator_names]]
    steps = 10

    def rollout(noise):
        data = start_data(
            scene, demo, proposal.q_control[0], np.zeros(30), ctrl[0], proposal.joint_names
        )
        executed = []

        def disturbed(s, c):
            executed.append(c + 0.05)
            return executed[-1]

        ep, _ = run_controlled(
            scene, demo, data, steps, lambda s, _d: ctrl[s], 25, SimSettings(),
            execution_noise=disturbed if noise else None,
        )  # fmt: skip
        return ep, executed

    clean, _ = rollout(False)
    noisy, executed = rollout(True)
    assert len(executed) == steps
    np.testing.assert_array_equal(noisy.ctrl, ctrl[:steps])  # the targets, not what was executed
    assert np.abs(noisy.qpos[-1] - clean.qpos[-1]).max() > 1e-3  # the hand was disturbed
