"""Source ``dexycb`` on a tiny synthetic DexYCB tree written in the documented layout (no MANO needed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from pkda_datagen.errors import SourceError
from pkda_datagen.sources import dexycb, load_demonstration
from tests.sources.fixtures import box_mesh, rot_x, rot_z

F = 10
MASTER, OTHER = "836212060125", "839512060362"
NO_HAND = (0, 1, 5)  # frames 0, 1 (leading) and 5 (interior) have no hand


def _rt(rot, t):
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = rot, t
    return m


def write_dexycb(root: Path, *, sides=("right",), no_hand=NO_HAND, bad_shape=False) -> dict:
    """root/<subject>/<seq>/{meta.yml, <serial>/labels_%06d.npz}, root/calibration, root/models."""
    seq = root / "20200709-subject-01" / "20200709_141754"
    rng = np.random.default_rng(0)
    # Truth in the table (apriltag) frame.
    tag_in_master = _rt(rot_x(2.2) @ rot_z(0.3), [0.1, -0.2, 0.9])
    other_to_master = _rt(rot_z(0.8) @ rot_x(0.1), [0.5, 0.1, -0.05])
    joints_table = np.stack(
        [rng.uniform(-0.05, 0.05, (21, 3)) + [0.0, 0.0, 0.1 + 0.01 * f] for f in range(F)]
    )
    obj_rot_table = np.stack([rot_z(0.1 * f) for f in range(F)])
    obj_pos_table = np.stack([[0.05, 0.0, 0.05 + 0.005 * f] for f in range(F)])
    meta = {
        "serials": [MASTER, OTHER],
        "num_frames": F,
        "ycb_ids": [3, 14],
        "ycb_grasp_ind": 1,
        "mano_sides": list(sides),
        "mano_calib": ["20200709-subject-01_right"],
        "extrinsics": "20200702_151821",
    }
    seq.mkdir(parents=True)
    (seq / "meta.yml").write_text(yaml.safe_dump(meta))
    ext = root / "calibration" / "extrinsics_20200702_151821"
    ext.mkdir(parents=True)
    (ext / "extrinsics.yml").write_text(
        yaml.safe_dump(
            {
                "extrinsics": {
                    MASTER: np.eye(4)[:3].reshape(-1).tolist(),
                    OTHER: other_to_master[:3].reshape(-1).tolist(),
                    "apriltag": tag_in_master[:3].reshape(-1).tolist(),
                },
                "master": MASTER,
            }
        )
    )
    for serial, cam_to_master in ((MASTER, np.eye(4)), (OTHER, other_to_master)):
        table_to_cam = np.linalg.inv(cam_to_master) @ tag_in_master
        (seq / serial).mkdir()
        for f in range(F):
            j_cam = joints_table[f] @ table_to_cam[:3, :3].T + table_to_cam[:3, 3]
            if f in no_hand:
                j_cam = np.full((21, 3), -1.0)
            obj_cam = table_to_cam @ _rt(obj_rot_table[f], obj_pos_table[f])
            pose_y = np.stack([np.eye(4)[:3], obj_cam[:3]]).astype(np.float32)
            joint_3d = j_cam[None].astype(np.float32)
            if bad_shape:
                joint_3d = joint_3d[:, :20]
            np.savez(
                seq / serial / f"labels_{f:06d}.npz",
                seg=np.zeros((4, 4), np.uint8),
                pose_y=pose_y,
                pose_m=np.zeros((1, 51), np.float32),
                joint_3d=joint_3d,
                joint_2d=np.zeros((1, 21, 2), np.float32),
            )
    mdir = root / "models" / "025_mug"
    mdir.mkdir(parents=True)
    box_mesh((0.08, 0.08, 0.1)).export(mdir / "textured_simple.obj")
    return {
        "seq": seq,
        "joints_table": joints_table,
        "obj_rot_table": obj_rot_table,
        "obj_pos_table": obj_pos_table,
    }


@pytest.mark.parametrize("camera", [None, OTHER])
def test_loads_in_the_table_frame(tmp_path, camera):
    fx = write_dexycb(tmp_path)
    demo = load_demonstration(
        dexycb.DexYCBInput(kind="dexycb", path=fx["seq"], camera=camera), "d1"
    )
    assert demo.fps == 25.0 and demo.num_frames == F - 2 and demo.object_name == "025_mug"
    assert (
        demo.extra["camera"] == (camera or MASTER) and demo.extra["hand_frames_interpolated"] == 1
    )
    kept = np.arange(2, F)
    truth = fx["joints_table"][kept]
    for i, f in enumerate(kept):
        if f == 5:  # interpolated between frames 4 and 6
            expected = 0.5 * (fx["joints_table"][4] + fx["joints_table"][6])
        else:
            expected = truth[i]
        np.testing.assert_allclose(
            demo.fingertips_world[i], expected[[4, 8, 12, 16, 20]], atol=2e-6
        )
        np.testing.assert_allclose(demo.wrist_pos_world[i], expected[0], atol=2e-6)
    np.testing.assert_allclose(demo.object_pos_world, fx["obj_pos_table"][kept], atol=2e-6)
    got = Rotation.from_quat(demo.object_quat_wxyz[:, [1, 2, 3, 0]]).as_matrix()
    np.testing.assert_allclose(got, fx["obj_rot_table"][kept], atol=2e-6)


def test_resample(tmp_path):
    fx = write_dexycb(tmp_path)
    demo = dexycb.load(dexycb.DexYCBInput(kind="dexycb", path=fx["seq"], fps=50.0), "d")
    assert demo.fps == 50.0 and demo.num_frames == 2 * (F - 2) - 1


def test_errors(tmp_path):
    with pytest.raises(SourceError, match=r"'e1'.*sequence folder .* does not exist"):
        dexycb.load(dexycb.DexYCBInput(kind="dexycb", path=tmp_path / "nope"), "e1")
    fx = write_dexycb(tmp_path / "a", no_hand=tuple(range(F)))
    with pytest.raises(SourceError, match=r"'e2'.*no frame has a hand"):
        dexycb.load(dexycb.DexYCBInput(kind="dexycb", path=fx["seq"]), "e2")
    fx = write_dexycb(tmp_path / "b", sides=("left",))
    with pytest.raises(SourceError, match=r"'e3'.*only right-hand"):
        dexycb.load(dexycb.DexYCBInput(kind="dexycb", path=fx["seq"]), "e3")
    fx = write_dexycb(tmp_path / "c", bad_shape=True)
    with pytest.raises(
        SourceError, match=r"'e4'.*labels_000000.npz joint_3d must have shape \(1, 21, 3\)"
    ):
        dexycb.load(dexycb.DexYCBInput(kind="dexycb", path=fx["seq"]), "e4")
    fx = write_dexycb(tmp_path / "d")
    (fx["seq"] / MASTER / "labels_000003.npz").unlink()
    with pytest.raises(SourceError, match=r"'e5'.*label file .*labels_000003.npz does not exist"):
        dexycb.load(dexycb.DexYCBInput(kind="dexycb", path=fx["seq"]), "e5")
    with pytest.raises(SourceError, match=r"'e6'.*'123' is not a camera"):
        dexycb.load(dexycb.DexYCBInput(kind="dexycb", path=fx["seq"], camera="123"), "e6")
    (tmp_path / "d" / "models" / "025_mug" / "textured_simple.obj").unlink()
    (fx["seq"] / MASTER / "labels_000003.npz").write_bytes(b"x")
    with pytest.raises(SourceError, match=r"'e7'.*labels_000003.npz could not be read"):
        dexycb.load(dexycb.DexYCBInput(kind="dexycb", path=fx["seq"]), "e7")
