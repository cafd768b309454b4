"""Demonstration.from_arrays: your own keypoints and object poses in, a validated Demonstration out."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pkda_datagen.demo import Demonstration
from pkda_datagen.errors import DemonstrationError
from pkda_datagen.sources.mano import KEYPOINT_ORDERS
from tests.sources.fixtures import JOINTS, TIPS, box_mesh

T = 20


def _capture(tmp_path):
    """A toy right hand (MANO order: 16 joints then tips thumb..little) closing on a box that is lifted."""
    mesh = tmp_path / "box.obj"
    box_mesh().export(mesh)
    native = np.concatenate([JOINTS, np.array([pos for _, pos, _ in TIPS])])  # (21, 3) MANO order
    t = np.linspace(0.0, 1.0, T)
    lift = np.clip(t - 0.5, 0, None)[:, None] * [0.0, 0.0, 0.3]
    hand = native[None] + np.array([0.1, -0.05, 0.12]) + lift[:, None]
    obj_pos = np.array([0.2, 0.0, 0.05]) + lift
    obj_quat_xyzw = Rotation.from_rotvec(np.outer(t, [0.0, 0.0, 0.3])).as_quat()
    return mesh, hand, obj_pos, obj_quat_xyzw


def test_round_trip_and_both_keypoint_orders_agree(tmp_path):
    mesh, hand_mano, pos, quat_xyzw = _capture(tmp_path)
    common = dict(
        fps=30.0, object_pos_world=pos, object_mesh=mesh, licence="CC0-1.0", source_id="toy"
    )
    a = Demonstration.from_arrays(
        hand_keypoints_world=hand_mano,
        keypoint_order="mano",
        object_quat=quat_xyzw,
        quat_order="xyzw",
        **common,
    )
    mediapipe = hand_mano[:, list(KEYPOINT_ORDERS["mano"])]
    b = Demonstration.from_arrays(
        hand_keypoints_world=mediapipe,
        keypoint_order="mediapipe",
        object_quat=quat_xyzw[:, [3, 0, 1, 2]],
        quat_order="wxyz",
        **common,
    )
    for field in (
        "fingertips_world",
        "wrist_pos_world",
        "palm_rot_world",
        "object_pos_world",
        "object_quat_wxyz",
        "contacts_obj",
        "contact_fingers",
    ):
        np.testing.assert_allclose(getattr(a, field), getattr(b, field), atol=1e-12, err_msg=field)
    np.testing.assert_allclose(a.fingertips_world[:, 0], hand_mano[:, 16])  # thumb tip
    np.testing.assert_allclose(a.wrist_pos_world, hand_mano[:, 0])
    a.save(tmp_path / "toy.npz")
    c = Demonstration.load(tmp_path / "toy.npz")
    for field in (
        "fingertips_world",
        "palm_rot_world",
        "object_quat_wxyz",
        "contacts_obj",
        "contact_fingers",
    ):
        np.testing.assert_array_equal(getattr(a, field), getattr(c, field))
    assert (c.source_id, c.licence, c.object_mesh) == ("toy", "CC0-1.0", a.object_mesh)
    assert "grasp_frame" in c.extra


@pytest.mark.parametrize(
    "change, field",
    [
        (dict(hand_keypoints_world=np.zeros((T, 20, 3))), "hand_keypoints_world"),
        (dict(object_quat=np.ones((T, 4))), "object_quat"),
        (dict(object_pos_world=np.full((T, 3), np.nan)), "object_pos_world"),
        (dict(object_mesh="nope.obj"), "object_mesh"),
    ],
)
def test_bad_arrays_name_the_field(tmp_path, change, field):
    mesh, hand, pos, quat = _capture(tmp_path)
    args = dict(
        fps=30.0,
        hand_keypoints_world=hand,
        keypoint_order="mano",
        object_pos_world=pos,
        object_quat=quat,
        quat_order="xyzw",
        object_mesh=mesh,
        licence="x",
    )
    with pytest.raises(DemonstrationError, match=field):
        Demonstration.from_arrays(**{**args, **change})


def test_make_demo_command_writes_a_loadable_demonstration(tmp_path, capsys):
    from pkda_datagen.cli import main

    mesh, hand, pos, quat_xyzw = _capture(tmp_path)
    np.save(tmp_path / "hand.npy", hand)
    np.savetxt(tmp_path / "pose.csv", np.c_[pos, quat_xyzw], delimiter=",")
    out = tmp_path / "out" / "toy.npz"
    rc = main(
        [
            "make-demo",
            "--keypoints",
            str(tmp_path / "hand.npy"),
            "--keypoint-order",
            "mano",
            "--object-pose",
            str(tmp_path / "pose.csv"),
            "--quat-order",
            "xyzw",
            "--mesh",
            str(mesh),
            "--fps",
            "30",
            "--licence",
            "CC0-1.0",
            "--out",
            str(out),
        ]
    )
    assert rc == 0 and "wrote" in capsys.readouterr().out
    demo = Demonstration.load(out)
    assert demo.num_frames == T and demo.source_id == "toy"
    assert (
        main(
            [
                "make-demo",
                "--keypoints",
                str(tmp_path / "none.npy"),
                "--object-pose",
                str(tmp_path / "pose.csv"),
                "--quat-order",
                "xyzw",
                "--mesh",
                str(mesh),
                "--fps",
                "30",
                "--licence",
                "x",
                "--out",
                str(out),
            ]
        )
        == 2
    )
    assert "does not exist" in capsys.readouterr().err
