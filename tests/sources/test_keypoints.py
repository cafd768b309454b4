"""Source ``keypoints``: 21 camera-frame keypoints and object poses in, conditioned, on the table."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pkda_datagen.errors import SourceError
from pkda_datagen.sources import SOURCE_KINDS, load_demonstration
from pkda_datagen.sources.keypoints import KeypointsInput
from tests.sources.fixtures import JOINTS, TIPS, box_mesh

T = 60
FPS = 30.0
# camera looking down at the table: table -> camera, an OpenCV camera (y down) 0.6 m above the table
CAM_FROM_TABLE = Rotation.from_euler("x", 180 - 35, degrees=True)
CAM_POS = np.array([0.0, 0.2, 0.6])


def _to_cam(p_table: np.ndarray) -> np.ndarray:
    return CAM_FROM_TABLE.apply(p_table - CAM_POS)


def _scene(tmp_path, noise: bool, seed: int = 0):
    """A toy right hand that approaches a resting box, grasps it at frame 30 and lifts it 10 cm."""
    rng = np.random.default_rng(seed)
    mesh = tmp_path / "box.obj"
    box_mesh().export(mesh)
    box_half_z = 0.05  # box_mesh extents (0.06, 0.06, 0.10)
    lift = np.clip(np.arange(T) - 30, 0, None)[:, None] / (T - 30) * [0.0, 0.0, 0.10]
    obj_table = np.array([0.0, 0.0, box_half_z]) + lift
    native = np.concatenate([JOINTS, np.array([pos for _, pos, _ in TIPS])])  # MANO order
    approach = np.clip(1 - np.arange(T) / 30, 0, None)[:, None] * [-0.25, 0.0, 0.1]
    hand_table = (
        native[None] - native[[16, 17]].mean(axis=0) + obj_table[:, None] + approach[:, None]
    )
    rot_cam = CAM_FROM_TABLE * Rotation.identity(T)
    pos_cam, kp_cam = _to_cam(obj_table), _to_cam(hand_table.reshape(-1, 3)).reshape(T, 21, 3)
    if noise:  # tracker-like: 2 cm jitter, 30 degree rotation spikes while the box rests
        pos_cam = pos_cam + rng.normal(scale=0.02 / 3, size=pos_cam.shape)
        spikes = Rotation.from_rotvec(np.zeros((T, 3)))
        vec = np.zeros((T, 3))
        vec[[5, 12, 19]] = np.radians(30) * np.array([[1, 0, 0], [0, 1, 0], [0.7, 0.7, 0]])
        rot_cam = rot_cam * Rotation.from_rotvec(vec) * spikes
    np.save(tmp_path / "hand.npy", kp_cam)
    np.save(tmp_path / "pose.npy", np.c_[pos_cam, rot_cam.as_quat()])
    return KeypointsInput(
        kind="keypoints",
        hand=tmp_path / "hand.npy",
        keypoint_order="mano",
        object_poses=tmp_path / "pose.npy",
        quat_order="xyzw",
        object_mesh=mesh,
        fps=FPS,
        licence="CC0-1.0",
        up_hint=(0.0, -0.6, -0.8),
    ), obj_table  # the camera looks down 55 deg


def test_registered():
    assert SOURCE_KINDS["keypoints"].input_model is KeypointsInput


def test_clean_tracks_land_on_the_table(tmp_path):
    source, obj_table = _scene(tmp_path, noise=False)
    demo = load_demonstration(source, "k")
    assert demo.num_frames == T and demo.source_kind == "keypoints"
    lowest = (
        box_mesh().vertices
        @ Rotation.from_quat(demo.object_quat_wxyz[0][[1, 2, 3, 0]]).as_matrix().T
        + demo.object_pos_world[0]
    )[:, 2].min()
    assert lowest == pytest.approx(0.0, abs=2e-3)  # resting on the table (z = 0)
    lift = demo.object_pos_world[-1, 2] - demo.object_pos_world[0, 2]
    assert lift == pytest.approx(0.10, abs=0.01)
    assert demo.extra["conditioning"]["object_outlier_frames"] == 0


def test_conditioning_removes_spikes_and_jitter(tmp_path):
    (tmp_path / "c").mkdir()
    clean, _ = _scene(tmp_path / "c", noise=False)
    (tmp_path / "n").mkdir()
    noisy, _ = _scene(tmp_path / "n", noise=True)
    ref = load_demonstration(
        clean.model_copy(
            update={"conditioning": clean.conditioning.model_copy(update={"enabled": False})}
        ),
        "clean",
    )
    raw = load_demonstration(
        noisy.model_copy(
            update={"conditioning": noisy.conditioning.model_copy(update={"enabled": False})}
        ),
        "raw",
    )
    fixed = load_demonstration(noisy, "fixed")

    def errors(d):
        rot = Rotation.from_quat(d.object_quat_wxyz[:, [1, 2, 3, 0]])
        ref_rot = Rotation.from_quat(ref.object_quat_wxyz[:, [1, 2, 3, 0]])
        return (
            np.linalg.norm(d.object_pos_world - ref.object_pos_world, axis=1).mean(),
            np.degrees((rot * ref_rot.inv()).magnitude()).max(),
        )

    raw_pos, raw_deg = errors(raw)
    pos, deg = errors(fixed)
    assert raw_deg > 25 and deg < 5, (raw_deg, deg)  # the 30 degree spikes are gone
    assert pos < 0.6 * raw_pos, (raw_pos, pos)
    report = fixed.extra["conditioning"]
    assert report["object_outlier_frames"] >= 3 and report["max_object_correction_deg"] > 25


def test_missing_quat_order_is_named(tmp_path):
    source, _ = _scene(tmp_path, noise=False)
    with pytest.raises(SourceError, match="quat_order"):
        load_demonstration(source.model_copy(update={"quat_order": None}), "k")
