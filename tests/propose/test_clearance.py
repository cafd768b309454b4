"""The object clearance of the retargeted fingers, on a real GRAB grasp (Adroit, mug_drink3)."""

import mujoco
import numpy as np
import pytest

from pkda_datagen.hands import load_hand
from pkda_datagen.objects import ObjectSettings, object_geometry
from pkda_datagen.propose.clearance import clear_object
from pkda_datagen.propose.retarget import Retargeter, RetargetSettings
from pkda_datagen.scene import SimSettings, build_scene
from pkda_datagen.sources import load_demonstration
from pkda_datagen.sources.grab_myodm import GrabMyoDMInput

ALLOWED_M = 0.005


@pytest.fixture(scope="module")
def grasp():
    """The first 60 frames of mug_drink3 (approach and grasp), retargeted onto Adroit, and the scene."""
    demo = load_demonstration(GrabMyoDMInput(kind="grab-myodm", task="mug_drink3"), "t").cropped(60)
    hand = load_hand("adroit")
    result = Retargeter(hand, RetargetSettings()).retarget(demo)
    geo = object_geometry(demo.object_mesh, demo.object_collision_meshes, ObjectSettings())
    scene = build_scene(
        hand,
        geo,
        ObjectSettings(),
        SimSettings(),
        demo.object_pos_world[0],
        demo.object_quat_wxyz[0],
    )
    fingers = [n for n in result.joint_names if n not in set(hand.mount_joints)]
    cleared = clear_object(
        scene,
        result.joint_names,
        result.q,
        demo.object_pos_world,
        demo.object_quat_wxyz,
        fingers,
        ALLOWED_M,
    )
    return demo, hand, result, scene, cleared


def _deepest_m(scene, names, q, pos, quat) -> float:
    """Deepest hand-object penetration at one frame, measured independently of the module."""
    m = scene.model
    d = mujoco.MjData(m)
    by = {m.joint(j).name: k for k, j in enumerate(scene.hand_joint_ids)}
    d.qpos[[scene.hand_qpos_adr[by[n]] for n in names]] = q
    a = scene.object_qpos_adr
    d.qpos[a : a + 3], d.qpos[a + 3 : a + 7] = pos, quat
    mujoco.mj_kinematics(m, d)
    mujoco.mj_collision(m, d)
    deepest = 0.0
    for i in range(d.ncon):
        c = d.contact[i]
        pair = {int(c.geom1), int(c.geom2)}
        if pair & scene.object_geoms and pair & scene.hand_geoms:
            deepest = max(deepest, -float(c.dist))
    return deepest


def test_clearance_lifts_the_fingers_out_of_the_object(grasp):
    demo, _, result, scene, cleared = grasp
    names = result.joint_names
    before = [
        _deepest_m(scene, names, result.q[t], demo.object_pos_world[t], demo.object_quat_wxyz[t])
        for t in range(len(result.q))
    ]
    after = [
        _deepest_m(scene, names, cleared.q[t], demo.object_pos_world[t], demo.object_quat_wxyz[t])
        for t in range(len(result.q))
    ]
    np.testing.assert_allclose(before, cleared.depth_before_m, atol=1e-9)
    np.testing.assert_allclose(after, cleared.depth_after_m, atol=1e-9)
    deep_before = sum(b > ALLOWED_M + 0.002 for b in before)
    deep_after = sum(a > ALLOWED_M + 0.002 for a in after)
    assert max(before) > 0.01  # the retargeted grasp does sink into the mug (docs/hold.md)
    assert deep_before >= 10
    assert deep_after <= deep_before // 5
    assert max(after) < max(before)


def test_clearance_moves_only_fingers_and_only_where_they_penetrate(grasp):
    _, hand, result, _, cleared = grasp
    mount = [result.joint_names.index(n) for n in hand.mount_joints]
    np.testing.assert_array_equal(cleared.q[:, mount], result.q[:, mount])
    untouched = cleared.depth_before_m <= ALLOWED_M
    assert untouched.any()
    # a frame with nothing too deep keeps its retargeted fingers (up to the previous frame's
    # correction, which is only a warm start and is undone when nothing penetrates)
    first_clear = int(np.flatnonzero(untouched)[0])
    np.testing.assert_array_equal(cleared.q[first_clear], result.q[first_clear])


def test_unknown_joint_names_are_refused(grasp):
    demo, _, result, scene, _ = grasp
    with pytest.raises(ValueError, match="not in the scene's hand"):
        clear_object(
            scene,
            [*result.joint_names[:-1], "no_such_joint"],
            result.q,
            demo.object_pos_world,
            demo.object_quat_wxyz,
            [],
            ALLOWED_M,
        )
