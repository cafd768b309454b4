"""Object poses: quaternion matrices and the object <-> world maps."""

import numpy as np
from scipy.spatial.transform import Rotation

from pkda_datagen.poses import object_to_world, quat_wxyz_to_mat, world_to_object


def test_object_frame_round_trip():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(4, 3))
    quat = rng.normal(size=4)
    quat /= np.linalg.norm(quat)
    pos = np.array([0.1, -0.2, 0.3])
    world = object_to_world(pts, pos, quat)
    np.testing.assert_allclose(world_to_object(world, pos, quat), pts, atol=1e-12)
    # 90 degrees about z maps x to y
    qz = np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    np.testing.assert_allclose(object_to_world(np.array([[1.0, 0, 0]]), np.zeros(3), qz), [[0, 1.0, 0]], atol=1e-12)
    # broadcast over a trajectory of poses
    many = object_to_world(pts[None], np.zeros((5, 3)), np.tile(quat, (5, 1)))
    assert many.shape == (5, 4, 3)


def test_quaternion_matrix_matches_scipy_and_normalises():
    rng = np.random.default_rng(1)
    quat = rng.normal(size=(6, 4))
    expected = Rotation.from_quat(quat[:, [1, 2, 3, 0]]).as_matrix()   # scipy is xyzw
    np.testing.assert_allclose(quat_wxyz_to_mat(quat), expected, atol=1e-12)
    np.testing.assert_allclose(quat_wxyz_to_mat(3.0 * quat[0]), expected[0], atol=1e-12)
