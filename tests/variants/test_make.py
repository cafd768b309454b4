"""A variant's moved joint trajectory and perturbed scene (no simulation)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pkda_datagen.plan import mount_pose
from pkda_datagen.poses import RigidMotion
from pkda_datagen.variants.make import (
    moved_joint_trajectory,
    perturb_scene,
    smoothstep_fade,
    variant_demonstration,
)
from pkda_datagen.variants.settings import VariantParams

MOUNT = ["tx", "ty", "tz", "rx", "ry", "rz"]
NAMES = ["f0", *MOUNT, "f1"]  # mapped by name: the mount joints need not come first


def _trajectory(frames: int = 40) -> np.ndarray:
    t = np.linspace(0, 1, frames)
    q = np.zeros((frames, len(NAMES)))
    q[:, 0], q[:, -1] = np.sin(3 * t), 0.4 * t
    q[:, 1:4] = np.stack([0.3 - 0.2 * t, -0.1 + 0.05 * t, 0.2 - 0.1 * t], axis=1)
    q[:, 4:7] = np.stack([0.3 * t - 1.2, 0.2 + 0.1 * t, 2.9 + 0.4 * t], axis=1)  # rz wraps past pi
    return q


def test_the_wrist_moves_with_the_motion_and_the_fingers_do_not():
    q = _trajectory()
    motion = RigidMotion.on_table(np.deg2rad(35), np.array([0.05, 0.0, 0.05]), [0.03, -0.04])
    moved = moved_joint_trajectory(q, NAMES, MOUNT, motion, np.zeros(3), 20.0, 0.5, None)
    np.testing.assert_array_equal(moved[:, [0, -1]], q[:, [0, -1]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = motion.rot_world, motion.trans_world_m
    for f in range(q.shape[0]):
        np.testing.assert_allclose(mount_pose(moved[f, 1:7]), T @ mount_pose(q[f, 1:7]), atol=1e-9)
    # the hinge angles stay continuous (no jump of 2 pi where an angle wraps)
    assert np.abs(np.diff(moved[:, 4:7], axis=0)).max() < 0.1


def test_the_hand_offset_fades_out_by_the_end_of_the_approach():
    q = _trajectory(40)
    offset = np.array([0.02, -0.01, 0.015])
    moved = moved_joint_trajectory(q, NAMES, MOUNT, RigidMotion.identity(), offset, 20.0, 1.0, 0.1)
    shift = moved[:, 1:4] - q[:, 1:4]
    np.testing.assert_allclose(shift[0], offset, atol=1e-12)
    np.testing.assert_allclose(shift[20:], 0.0, atol=1e-12)  # frame 20 = 1.0 s at 20 fps
    assert np.all(np.diff(np.linalg.norm(shift[:21], axis=1)) <= 1e-12)  # it only shrinks
    np.testing.assert_array_equal(moved[:, 4:7], q[:, 4:7])  # no turn without a motion
    np.testing.assert_allclose(smoothstep_fade(np.array([0.0, 0.5, 1.0, 2.0]), 1.0), [1, 0.5, 0, 0])


def test_nominal_parameters_change_nothing():
    q = _trajectory()
    same = moved_joint_trajectory(
        q, NAMES, MOUNT, RigidMotion.identity(), np.zeros(3), 20.0, 1.0, 0.1
    )
    np.testing.assert_array_equal(same, q)
    from tests.test_demo import make_demo

    demo = make_demo(6)
    assert variant_demonstration(demo, VariantParams(index=0)) is demo
    moved = variant_demonstration(demo, VariantParams(index=0, object_yaw_deg=20.0))
    np.testing.assert_allclose(moved.object_pos_world[0], demo.object_pos_world[0], atol=1e-12)
    turned = (
        Rotation.from_quat(moved.object_quat_wxyz[0, [1, 2, 3, 0]])
        * Rotation.from_quat(demo.object_quat_wxyz[0, [1, 2, 3, 0]]).inv()
    )
    assert turned.as_euler("xyz", degrees=True)[2] == pytest.approx(20.0)


def test_a_missing_mount_joint_is_named():
    with pytest.raises(ValueError, match=r"no mount joint\(s\) \['rz'\]"):
        moved_joint_trajectory(
            _trajectory()[:, :-1],
            ["f0", *MOUNT[:5], "f1"],
            MOUNT,
            RigidMotion.identity(),
            np.zeros(3),
            20.0,
            1.0,
            None,
        )


def test_perturb_scene_scales_mass_friction_and_gains():
    from pkda_datagen.hands import load_hand
    from pkda_datagen.objects import ObjectSettings, object_geometry
    from pkda_datagen.scene import SimSettings, build_scene
    from pkda_datagen.sources import load_demonstration
    from pkda_datagen.sources.grab_myodm import GrabMyoDMInput

    demo = load_demonstration(GrabMyoDMInput(kind="grab-myodm", task="mug_drink3"), "t")
    geometry = object_geometry(demo.object_mesh, demo.object_collision_meshes, ObjectSettings())

    def scene():
        return build_scene(
            load_hand("adroit"),
            geometry,
            ObjectSettings(),
            SimSettings(),
            demo.object_pos_world[0],
            demo.object_quat_wxyz[0],
        )

    base, varied = scene(), scene()
    perturb_scene(
        varied, VariantParams(index=0, mass_scale=1.5, friction_scale=0.5, gain_scale=4.0)
    )
    b, v, obj = base.model, varied.model, base.object_body
    assert v.body_mass[obj] == pytest.approx(1.5 * b.body_mass[obj])
    np.testing.assert_allclose(v.body_inertia[obj], 1.5 * b.body_inertia[obj])
    np.testing.assert_allclose(v.geom_friction, 0.5 * b.geom_friction)
    np.testing.assert_allclose(v.actuator_gainprm[:, 0], 4.0 * b.actuator_gainprm[:, 0])
    np.testing.assert_allclose(v.actuator_biasprm[:, 1], 4.0 * b.actuator_biasprm[:, 1])
    np.testing.assert_allclose(v.actuator_biasprm[:, 2], 2.0 * b.actuator_biasprm[:, 2])
    others = [i for i in range(b.nbody) if i != obj]
    np.testing.assert_array_equal(v.body_mass[others], b.body_mass[others])
