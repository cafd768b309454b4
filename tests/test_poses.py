"""Object poses: quaternion matrices and the object <-> world maps."""

import numpy as np
from scipy.spatial.transform import Rotation

from pkda_datagen.poses import (
    euler_xyz_chain,
    euler_xyz_to_mat,
    mat_to_rotvec,
    object_to_world,
    quat_wxyz_to_mat,
    world_to_object,
)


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
    np.testing.assert_allclose(
        object_to_world(np.array([[1.0, 0, 0]]), np.zeros(3), qz), [[0, 1.0, 0]], atol=1e-12
    )
    # broadcast over a trajectory of poses
    many = object_to_world(pts[None], np.zeros((5, 3)), np.tile(quat, (5, 1)))
    assert many.shape == (5, 4, 3)


def test_quaternion_matrix_matches_scipy_and_normalises():
    rng = np.random.default_rng(1)
    quat = rng.normal(size=(6, 4))
    expected = Rotation.from_quat(quat[:, [1, 2, 3, 0]]).as_matrix()  # scipy is xyzw
    np.testing.assert_allclose(quat_wxyz_to_mat(quat), expected, atol=1e-12)
    np.testing.assert_allclose(quat_wxyz_to_mat(3.0 * quat[0]), expected[0], atol=1e-12)


def test_quaternion_product_and_matrix_agree_with_scipy():
    from pkda_datagen.poses import mat_to_quat_wxyz, quat_wxyz_multiply

    a, b = Rotation.random(5, random_state=1), Rotation.random(5, random_state=2)
    wxyz = lambda r: r.as_quat()[..., [3, 0, 1, 2]]  # noqa: E731
    prod = quat_wxyz_multiply(wxyz(a), wxyz(b))
    np.testing.assert_allclose(quat_wxyz_to_mat(prod), (a * b).as_matrix(), atol=1e-12)
    q = mat_to_quat_wxyz(a[0].as_matrix())
    assert q[0] >= 0
    np.testing.assert_allclose(quat_wxyz_to_mat(q), a[0].as_matrix(), atol=1e-12)


def test_rigid_motion_on_table_turns_about_the_pivot_and_inverts():
    import pytest

    from pkda_datagen.poses import RigidMotion

    pivot = np.array([0.1, -0.2, 0.05])
    m = RigidMotion.on_table(np.pi / 2, pivot, [0.03, 0.0])
    np.testing.assert_allclose(
        m.points(pivot), pivot + [0.03, 0.0, 0.0], atol=1e-12
    )  # the pivot only shifts
    np.testing.assert_allclose(
        m.points(pivot + [0.1, 0.0, 0.0]), pivot + [0.03, 0.1, 0.0], atol=1e-12
    )
    assert m.points(np.array([0.5, 0.5, 0.0]))[2] == 0.0  # the table top stays
    pts = np.random.default_rng(0).normal(size=(7, 3))
    np.testing.assert_allclose(m.inverse().points(m.points(pts)), pts, atol=1e-12)
    with pytest.raises(ValueError, match="proper 3x3 rotation"):
        RigidMotion(np.diag([1.0, 1.0, -1.0]), np.zeros(3))  # a mirror


def test_interpolate_pose_matches_scipy_slerp_and_holds_its_ends():
    from scipy.spatial.transform import Rotation, Slerp

    from pkda_datagen.poses import interpolate_points, interpolate_pose

    rng = np.random.default_rng(5)
    t = np.cumsum(rng.uniform(0.02, 0.1, 12))
    pos = rng.normal(size=(12, 3))
    rot = Rotation.random(12, random_state=6)
    quat = rot.as_quat()[:, [3, 0, 1, 2]] * rng.choice([-1.0, 1.0], size=(12, 1))  # sign flips
    at = np.concatenate([[t[0] - 1.0], np.linspace(t[0], t[-1], 40), [t[-1] + 1.0]])
    p, q = interpolate_pose(t, pos, quat, at)
    expected = Slerp(t, rot)(np.clip(at, t[0], t[-1]))
    got = Rotation.from_quat(q[:, [1, 2, 3, 0]])
    assert np.allclose((expected.inv() * got).magnitude(), 0.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(p[0], pos[0]) and np.testing.assert_allclose(p[-1], pos[-1])
    np.testing.assert_allclose(p[1:-1, 0], np.interp(at[1:-1], t, pos[:, 0]))
    tips = rng.normal(size=(12, 5, 3))
    assert interpolate_points(t, tips, at).shape == (42, 5, 3)


def test_rotation_vectors_and_euler_angles_round_trip_with_the_hinge_chain():
    from pkda_datagen.poses import euler_xyz_to_mat, mat_to_euler_xyz, rotvec_to_mat

    rng = np.random.default_rng(3)
    angles = rng.uniform(-1.2, 1.2, size=(2, 5, 3))  # away from the singular ry = +-90 deg
    mats = euler_xyz_to_mat(angles)
    assert mats.shape == (2, 5, 3, 3)
    a, b, c = angles[1, 2]
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    np.testing.assert_allclose(mats[1, 2], rx @ ry @ rz, atol=1e-12)  # the mount's hinges x, y, z
    np.testing.assert_allclose(mat_to_euler_xyz(mats), angles, atol=1e-12)
    rotvec = rng.normal(size=(4, 3))
    rot = rotvec_to_mat(rotvec)
    angle = np.linalg.norm(rotvec[0])
    np.testing.assert_allclose(rot[0] @ rotvec[0], rotvec[0], atol=1e-12)  # the axis stays
    np.testing.assert_allclose(
        np.arccos((np.trace(rot[0]) - 1) / 2), angle % (2 * np.pi), atol=1e-9
    )


def test_matrices_to_quaternions_keep_the_sign_of_the_frame_before():
    from pkda_datagen.poses import mats_to_quat_wxyz

    turns = np.linspace(0, 3 * np.pi, 40)  # past 2 pi: a naive conversion flips the sign
    quat_z = np.stack([np.cos(turns / 2), 0 * turns, 0 * turns, np.sin(turns / 2)], axis=1)
    quats = mats_to_quat_wxyz(quat_wxyz_to_mat(quat_z))
    assert np.all(np.sum(quats[1:] * quats[:-1], axis=1) > 0)
    np.testing.assert_allclose(quat_wxyz_to_mat(quats), quat_wxyz_to_mat(quat_z), atol=1e-12)


def test_mat_to_rotvec_matches_scipy_up_to_a_half_turn():
    rng = np.random.default_rng(0)
    for angle in (0.0, 1e-9, 0.05, 1.0, 3.0, np.pi):
        axis = rng.normal(size=3)
        rotvec = axis / np.linalg.norm(axis) * angle
        rot = Rotation.from_rotvec(rotvec).as_matrix()
        back = Rotation.from_rotvec(mat_to_rotvec(rot)).as_matrix()
        np.testing.assert_allclose(back, rot, atol=1e-9)


def test_euler_xyz_chain_is_euler_xyz_to_mat_and_its_hinge_axes():
    rng = np.random.default_rng(2)
    for angles in rng.uniform(-3.0, 3.0, size=(5, 3)):
        rot, axes = euler_xyz_chain(angles)
        np.testing.assert_allclose(rot, euler_xyz_to_mat(angles), atol=1e-12)
        for k in range(3):  # d(rotation)/d(angle k), as a world angular velocity
            step = np.zeros(3)
            step[k] = 1e-6
            turn = euler_xyz_to_mat(angles + step) @ rot.T
            np.testing.assert_allclose(mat_to_rotvec(turn) / 1e-6, axes[:, k], atol=1e-5)
