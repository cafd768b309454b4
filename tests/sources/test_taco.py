"""Source ``taco`` on a tiny synthetic TACO tree written in the documented layout."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from pkda_datagen.errors import SourceError
from pkda_datagen.sources import load_demonstration, taco
from tests.sources.fixtures import (
    box_mesh,
    rigid_hand_joints21,
    rot_x,
    rot_z,
    toy_mano_arrays,
    write_mano_pkl,
)

T = 12
TRIPLET, SEQ = "(stir, spoon, bowl)", "20231105_019"
Q = rot_x(0.4) @ rot_z(-0.3)  # TACO world <- table rotation (the world is not levelled)
Q_T = np.array([0.3, -0.1, 0.6])  # TACO world position of the table origin


def to_world(p_table):
    return np.asarray(p_table) @ Q.T + Q_T


def write_taco(root: Path, *, n_obj: int = T, pose_len: int = 48, extra_pickle=None) -> dict:
    arrays = toy_mano_arrays()
    betas = np.linspace(-0.5, 0.5, 10)
    hand_dir = root / "Hand_Poses" / TRIPLET / SEQ
    hand_dir.mkdir(parents=True)
    hand_aa = np.stack([[0.1 * k, 0.2, -0.1] for k in range(T)])
    wrist_table = np.stack([[-0.1 + 0.005 * k, 0.0, 0.08] for k in range(T)])
    frames = {
        f"{k + 1:05d}": {
            "hand_pose": torch.tensor(
                np.concatenate([hand_aa[k], np.zeros(pose_len - 3)]), dtype=torch.float32
            ),
            "hand_trans": torch.tensor(to_world(wrist_table[k]), dtype=torch.float32),
        }
        for k in range(T)
    }
    if extra_pickle is not None:
        frames["00001"]["extra"] = extra_pickle
    with open(hand_dir / "right_hand.pkl", "wb") as f:
        pickle.dump(frames, f)
    with open(hand_dir / "right_hand_shape.pkl", "wb") as f:
        pickle.dump({"hand_shape": torch.tensor(betas[None], dtype=torch.float32)}, f)
    # The tool: a 4 x 4 x 20 cm bar lying on its side on the table, then lifted.
    rest = rot_z(0.5) @ rot_x(np.pi / 2)
    obj_rot_table = np.stack([rest] * T)
    obj_pos_table = np.stack(
        [[0.0, 0.02, 0.02 + (0.01 * (k - 5) if k > 5 else 0.0)] for k in range(T)]
    )
    poses = np.tile(np.eye(4), (n_obj, 1, 1))
    for k in range(n_obj):
        poses[k, :3, :3] = Q @ obj_rot_table[min(k, T - 1)]
        poses[k, :3, 3] = to_world(obj_pos_table[min(k, T - 1)])
    obj_dir = root / "Object_Poses" / TRIPLET / SEQ
    obj_dir.mkdir(parents=True)
    np.save(obj_dir / "tool_037.npy", poses)
    np.save(obj_dir / "target_012.npy", poses)
    (root / "Object_Models").mkdir()
    box_mesh((4.0, 4.0, 20.0)).export(root / "Object_Models" / "037_cm.obj")
    box_mesh((10.0, 10.0, 6.0)).export(root / "Object_Models" / "012_cm.obj")
    write_mano_pkl(root / "mano" / "MANO_RIGHT.pkl", arrays)
    shaped = arrays["v_template"] + arrays["shapedirs"] @ betas
    j0 = arrays["J_regressor"][0] @ shaped
    joints_table = np.stack(
        [
            rigid_hand_joints21(
                arrays, Q.T @ Rotation.from_rotvec(hand_aa[k]).as_matrix(), np.zeros(3), shaped
            )
            for k in range(T)
        ]
    )
    # joints in world = R (p - J0) + hand_trans; in the table frame: Q^T R (p - J0) + wrist_table.
    joints_table = joints_table - j0 + wrist_table[:, None]
    return {
        "seq": hand_dir,
        "mano": root / "mano",
        "joints_table": joints_table,
        "obj_pos_table": obj_pos_table,
        "obj_rot_table": obj_rot_table,
    }


def test_hand_trans_is_the_wrist_and_table_is_estimated(tmp_path):
    fx = write_taco(tmp_path)
    demo = load_demonstration(
        taco.TacoInput(
            kind="taco", path=fx["seq"], mano_model=fx["mano"], up_hint=tuple(Q @ [0.1, 0.1, 1.0])
        ),
        "t1",
    )
    assert demo.fps == 30.0 and demo.num_frames == T and demo.object_name == "tool_037"
    assert demo.extra["table_from"] == "object_rest"
    # Heights above the table are frame-independent (the estimate fixes yaw and xy only by convention).
    np.testing.assert_allclose(demo.wrist_pos_world[:, 2], fx["joints_table"][:, 0, 2], atol=1e-5)
    np.testing.assert_allclose(
        demo.fingertips_world[..., 2], fx["joints_table"][:, [4, 8, 12, 16, 20], 2], atol=1e-5
    )
    np.testing.assert_allclose(demo.object_pos_world[:, 2], fx["obj_pos_table"][:, 2], atol=1e-5)
    # Rigid: wrist-object distances survive.
    d_demo = np.linalg.norm(demo.wrist_pos_world - demo.object_pos_world, axis=1)
    d_true = np.linalg.norm(fx["joints_table"][:, 0] - fx["obj_pos_table"], axis=1)
    np.testing.assert_allclose(d_demo, d_true, atol=1e-5)
    # The cm mesh became metres.
    import trimesh

    ext = trimesh.load(demo.object_mesh, force="mesh").extents
    np.testing.assert_allclose(sorted(ext), [0.04, 0.04, 0.2], atol=1e-9)


def test_given_table_plane(tmp_path):
    fx = write_taco(tmp_path)
    n = Q @ [0, 0, 1.0]
    plane = (*n, -float(n @ Q_T))
    demo = taco.load(
        taco.TacoInput(kind="taco", path=fx["seq"], mano_model=fx["mano"], table_plane=plane), "t"
    )
    np.testing.assert_allclose(demo.wrist_pos_world[:, 2], fx["joints_table"][:, 0, 2], atol=1e-5)
    assert demo.extra["table_from"] == "table_plane"
    demo_t = taco.load(
        taco.TacoInput(
            kind="taco", path=fx["seq"], mano_model=fx["mano"], table_plane=plane, object="target"
        ),
        "t",
    )
    assert demo_t.object_name == "target_012"


def test_frame_count_mismatch_uses_the_shorter(tmp_path):
    fx = write_taco(tmp_path, n_obj=T - 3)
    demo = taco.load(taco.TacoInput(kind="taco", path=fx["seq"], mano_model=fx["mano"]), "t")
    assert demo.num_frames == T - 3 and demo.extra["hand_frames"] == T


def test_errors(tmp_path, monkeypatch):
    monkeypatch.delenv("PKDA_MANO_DIR", raising=False)
    with pytest.raises(SourceError, match=r"'e1'.*does not exist"):
        taco.load(taco.TacoInput(kind="taco", path=tmp_path / "x"), "e1")
    fx = write_taco(tmp_path / "a")
    with pytest.raises(SourceError, match=r"'e2'.*MANO_RIGHT.pkl.*mano_model"):
        taco.load(taco.TacoInput(kind="taco", path=fx["seq"]), "e2")
    fx = write_taco(tmp_path / "b", pose_len=45)
    with pytest.raises(SourceError, match=r"'e3'.*hand_pose must have shape \(12, 48\)"):
        taco.load(taco.TacoInput(kind="taco", path=fx["seq"], mano_model=fx["mano"]), "e3")
    fx = write_taco(
        tmp_path / "c", extra_pickle=Path("x")
    )  # a pathlib global: refused by the restricted unpickler
    with pytest.raises(SourceError, match=r"'e4'.*right_hand.pkl could not be read.*not allowed"):
        taco.load(taco.TacoInput(kind="taco", path=fx["seq"], mano_model=fx["mano"]), "e4")
    fx = write_taco(tmp_path / "d")
    (tmp_path / "d" / "Object_Models" / "037_cm.obj").unlink()
    with pytest.raises(SourceError, match=r"'e5'.*037_cm.obj does not exist"):
        taco.load(taco.TacoInput(kind="taco", path=fx["seq"], mano_model=fx["mano"]), "e5")
