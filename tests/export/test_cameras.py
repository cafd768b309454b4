"""Dataset cameras: fixed views aimed at the workspace keep hand and object in frame; the wrist camera."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pkda_datagen import pipeline
from pkda_datagen.export.cameras import (
    DEFAULT_CAMERAS,
    CameraSettings,
    aim_fixed,
    camera_pose_world,
    project,
    render_cameras,
)
from pkda_datagen.manifest import load_manifest


@pytest.fixture(scope="module")
def rollout(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cams")
    (folder / "m.yaml").write_text(
        "entries:\n  - {id: mug, source: {kind: grab-myodm, task: mug_drink3}, "
        "pipeline: retarget_only, max_seconds: 1.5, control: {control_rate_hz: 25}}\n"
    )
    entry = load_manifest(folder / "m.yaml").entries[0]
    demo = pipeline.source_stage(entry)
    proposal = pipeline.propose_stage(entry, demo)
    scene = pipeline.scene_for(entry, demo)
    return scene, pipeline.rollout_stage(entry, demo, proposal, scene)


def test_aim_fits_the_workspace_sphere():
    cam = CameraSettings(name="c", width=320, height=240, fovy_deg=50.0, margin=1.0)
    points = np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0]])
    view = aim_fixed(points, 0.0, cam)
    assert view.lookat == pytest.approx((0.1, 0.0, 0.0))
    assert view.distance == pytest.approx(
        0.1 / np.sin(np.radians(25.0))
    )  # fovy is the narrower one here


def test_default_views_keep_object_and_fingertips_in_frame(rollout):
    scene, episode = rollout
    images, calib = render_cameras(scene.model, scene.object_body, episode, DEFAULT_CAMERAS)
    S = episode.num_steps
    assert set(images) == {"front", "side", "wrist"} and all(
        v.shape == (S, 240, 320, 3) for v in images.values()
    )
    points = np.concatenate([episode.object_pos_world[:, None], episode.fingertips_world], axis=1)
    for name in ("front", "side"):
        c = calib[name]
        assert (
            c.pose_frame == "world" and c.fx == pytest.approx(c.fy) and c.cx == pytest.approx(160.0)
        )
        pos, rot = camera_pose_world(c)
        _, inside = project(
            c, points, np.broadcast_to(pos, (S, 3)), np.broadcast_to(rot, (S, 3, 3))
        )
        assert inside.all(), name
        assert images[name].std() > 5  # not a blank frame
    wrist = calib["wrist"]
    assert wrist.pose_frame == "wrist_mount"
    pos, rot = camera_pose_world(wrist, episode.wrist_pos_world, episode.wrist_quat_wxyz)
    _, inside = project(wrist, episode.object_pos_world[:, None], pos, rot)
    assert inside[0, 0] or inside.any()  # the object is seen from the wrist during the approach


def test_projection_matches_the_rendered_pixels(rollout):
    # the object (blue) is where the calibration puts its centre, in a view that shows it large
    scene, episode = rollout
    cam = CameraSettings(name="close", width=160, height=120, fovy_deg=40.0, margin=1.0)
    obj = np.asarray(episode.object_pos_world)[:1]
    one = dataclasses.replace(
        episode,
        object_pos_world=obj,
        ref_object_pos_world=np.asarray(episode.ref_object_pos_world)[:1],
        fingertips_world=obj[:, None],
        human_fingertips_world=obj[:, None],
        sim_qpos=np.asarray(episode.sim_qpos)[:1],
    )
    images, calib = render_cameras(scene.model, scene.object_body, one, [cam])
    c = calib["close"]
    pos, rot = camera_pose_world(c)
    uv, inside = project(c, episode.object_pos_world[:1, None], pos[None], rot[None])
    assert inside[0, 0]
    u, v = (int(round(x)) for x in uv[0, 0])
    r, g, b = images["close"][0, v, u].astype(int)
    assert b > r + 30, (r, g, b)  # the object's blue, not the table's grey-brown


def test_the_live_rig_renders_the_frames_of_the_recorded_episode(rollout):
    # one render path: the gymnasium env's rig and the dataset renderer give the same pixels
    import mujoco

    from pkda_datagen.export.cameras import CameraRig, plan_views

    scene, episode = rollout
    cams = [
        CameraSettings(name="a", width=64, height=48, fovy_deg=40.0),
        CameraSettings(name="b", width=64, height=48, azimuth_deg=10.0),
        CameraSettings(name="w", kind="wrist", width=32, height=24),
    ]
    steps = [0, len(episode.sim_qpos) // 2]
    part = dataclasses.replace(episode, sim_qpos=np.asarray(episode.sim_qpos)[steps])
    views = plan_views(scene.model, scene.object_body, episode, cams)
    images, _ = render_cameras(scene.model, scene.object_body, part, cams, views=views)
    rig = CameraRig(scene.model, cams, views)
    data = mujoco.MjData(scene.model)
    try:
        for i, qpos in enumerate(part.sim_qpos):
            data.qpos[:] = qpos
            mujoco.mj_forward(scene.model, data)
            frames = rig.render(data)
            for cam in cams:
                np.testing.assert_array_equal(frames[cam.name], images[cam.name][i])
    finally:
        rig.close()
    assert not np.array_equal(images["a"][0], images["b"][0])
