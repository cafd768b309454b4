"""Source ``hold`` on a tiny synthetic HOLD run written in the documented layout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from pkda_datagen.errors import SourceError
from pkda_datagen.sources import hold, load_demonstration
from tests.sources.fixtures import (
    box_mesh,
    rigid_hand_joints21,
    rot_x,
    rot_z,
    toy_mano_arrays,
    write_mano_pkl,
)

T = 10
C = np.diag([1.0, -1.0, -1.0])
R_CT = rot_x(np.radians(120))  # table -> camera: camera above the table, looking forward-down
T_CT = np.array([0.0, 0.1, 0.6])
SHIFT = np.array([0.02, -0.01, 0.4])  # normalize_shift as stored (HOLD negates x when mapping)
BOX = (0.08, 0.06, 0.05)


def cam(p_table):
    return np.asarray(p_table) @ R_CT.T + T_CT


def write_hold(code: Path, *, torch_object: bool = False, bad_pose: bool = False) -> dict:
    """code/logs/<exp>/{checkpoints/last.ckpt, misc/<step>.npy, mesh_cano/...}, code/data/<seq>/build/data.npy."""
    arrays = toy_mano_arrays()
    n_eval = SHIFT * [-1, 1, 1]
    run = code / "logs" / "abc123"
    (run / "checkpoints").mkdir(parents=True)
    (run / "misc").mkdir()
    (run / "mesh_cano").mkdir()
    # Truth in the table frame.
    obj_rot_table = np.stack([rot_z(0.3)] * T)
    obj_pos_table = np.stack(
        [[0.0, 0.0, BOX[2] / 2 + (0.01 * (k - 4) if k > 4 else 0.0)] for k in range(T)]
    )
    hand_rot_table = np.stack([rot_z(0.1 * k) @ rot_x(np.pi) for k in range(T)])
    wrist_table = np.stack([[-0.12 + 0.004 * k, 0.0, 0.06] for k in range(T)])
    # -> camera frame -> HOLD parameters (inverting map_deform2eval).
    obj_rot_c, obj_pos_c = np.einsum("ij,tjk->tik", R_CT, obj_rot_table), cam(obj_pos_table)
    hand_rot_c, wrist_c = np.einsum("ij,tjk->tik", R_CT, hand_rot_table), cam(wrist_table)
    j0 = arrays["J_regressor"][0] @ arrays["v_template"]
    sd = {
        "model.nodes.right.params.global_orient.weight": Rotation.from_matrix(
            C @ hand_rot_c
        ).as_rotvec(),
        "model.nodes.right.params.pose.weight": np.tile(-arrays["hands_mean"], (T, 1))[
            :, : 44 if bad_pose else 45
        ],
        "model.nodes.right.params.transl.weight": (wrist_c - n_eval) @ C.T - j0,
        "model.nodes.right.params.betas.weight": np.zeros((1, 10)),
        "model.nodes.object.params.global_orient.weight": Rotation.from_matrix(
            np.einsum("ij,tjk->tik", C, obj_rot_c)
        ).as_rotvec(),
        "model.nodes.object.params.transl.weight": (obj_pos_c - n_eval) @ C.T,
    }
    mesh = box_mesh(BOX)
    obj_scale = 0.8
    norm = np.diag([4.0, 4.0, 4.0, 1.0])
    norm[:3, 3] = [0.1, -0.2, 0.3]
    cano_h = (
        np.concatenate([mesh.vertices / obj_scale, np.ones((len(mesh.vertices), 1))], axis=1)
        @ norm.T
    )
    v_cano = cano_h[:, :3]
    sd["model.nodes.object.server.object_model.v3d_cano"] = v_cano
    sd["model.nodes.object.server.object_model.norm_mat"] = norm
    sd["model.nodes.object.server.object_model.denorm_mat"] = np.linalg.inv(norm)
    sd["model.nodes.object.server.object_model.obj_scale"] = np.array([obj_scale])
    ckpt = {
        "state_dict": {k: torch.tensor(np.asarray(v), dtype=torch.float32) for k, v in sd.items()},
        "epoch": 200,
        "hyper_parameters": {"lr": 1e-4},
    }
    if torch_object:
        ckpt["hyper_parameters"] = Path("x")
    torch.save(ckpt, run / "checkpoints" / "last.ckpt")
    K = np.eye(4)
    K[:3, :3] = [[900, 0, 320], [0, 900, 240], [0, 0, 1]]
    cano_mesh = trimesh.Trimesh(v_cano, mesh.faces, process=False)
    np.save(
        run / "misc" / "000200.npy",
        {
            "img_paths": ["./data/ho_mug/build/image/0000.png"],
            "K": K,
            "w2c": np.eye(4),
            "scale": 0.37,
            "object_cano": cano_mesh,
        },
        allow_pickle=True,
    )
    cano_mesh.export(run / "mesh_cano" / "mesh_cano_object_step_200.obj")
    build = code / "data" / "ho_mug" / "build"
    build.mkdir(parents=True)
    np.save(build / "data.npy", {"seq_name": "ho_mug", "normalize_shift": SHIFT}, allow_pickle=True)
    write_mano_pkl(code / "mano" / "MANO_RIGHT.pkl", arrays)
    joints_table = np.stack(
        [
            rigid_hand_joints21(arrays, hand_rot_table[k], np.zeros(3)) - j0 + wrist_table[k]
            for k in range(T)
        ]
    )
    return {
        "run": run,
        "mano": code / "mano",
        "joints_table": joints_table,
        "obj_pos_table": obj_pos_table,
        "obj_rot_table": obj_rot_table,
        "mesh": mesh,
    }


def plane_cam():
    n = R_CT @ [0, 0, 1.0]
    return (*n, -float(n @ T_CT))


@pytest.mark.parametrize("given_plane", [True, False])
def test_camera_frame_survives_into_the_table_frame(tmp_path, given_plane):
    fx = write_hold(tmp_path)
    demo = load_demonstration(
        hold.HoldInput(
            kind="hold",
            path=fx["run"],
            mano_model=fx["mano"],
            table_plane=plane_cam() if given_plane else None,
        ),
        "h1",
    )
    assert demo.fps == 15.0 and demo.num_frames == T and demo.object_collision_meshes == []
    assert demo.extra["table_from"] == ("table_plane" if given_plane else "object_rest")
    np.testing.assert_allclose(demo.wrist_pos_world[:, 2], fx["joints_table"][:, 0, 2], atol=1e-5)
    np.testing.assert_allclose(
        demo.fingertips_world[..., 2], fx["joints_table"][:, [4, 8, 12, 16, 20], 2], atol=1e-5
    )
    np.testing.assert_allclose(demo.object_pos_world[:, 2], fx["obj_pos_table"][:, 2], atol=1e-5)
    tips_rel = demo.fingertips_world - demo.object_pos_world[:, None]
    true_rel = fx["joints_table"][:, [4, 8, 12, 16, 20]] - fx["obj_pos_table"][:, None]
    np.testing.assert_allclose(
        np.linalg.norm(tips_rel, axis=-1), np.linalg.norm(true_rel, axis=-1), atol=1e-5
    )
    # Object rotation: up axis of the box in the table frame stays vertical.
    rot = Rotation.from_quat(demo.object_quat_wxyz[:, [1, 2, 3, 0]]).as_matrix()
    np.testing.assert_allclose(rot[:, 2, 2], 1.0, atol=1e-5)
    # The written mesh is o * D * v_cano: the box itself; the COM hint is a quarter of its height.
    mesh = trimesh.load(demo.object_mesh, force="mesh")
    np.testing.assert_allclose(
        np.sort(mesh.vertices, axis=0), np.sort(fx["mesh"].vertices, axis=0), atol=1e-6
    )
    assert demo.extra["lower_com_m_hint"] == pytest.approx(BOX[2] / 4, abs=1e-4)


def test_errors(tmp_path, monkeypatch):
    monkeypatch.delenv("PKDA_MANO_DIR", raising=False)
    with pytest.raises(SourceError, match=r"'e1'.*HOLD result folder .* does not exist"):
        hold.load(hold.HoldInput(kind="hold", path=tmp_path / "x"), "e1")
    fx = write_hold(tmp_path / "a")
    with pytest.raises(SourceError, match=r"'e2'.*mano.is.tue.mpg.de"):
        hold.load(hold.HoldInput(kind="hold", path=fx["run"]), "e2")
    (tmp_path / "a" / "data" / "ho_mug" / "build" / "data.npy").unlink()
    with pytest.raises(SourceError, match=r"'e3'.*build data.*data.npy does not exist"):
        hold.load(hold.HoldInput(kind="hold", path=fx["run"], mano_model=fx["mano"]), "e3")
    fx = write_hold(tmp_path / "b", bad_pose=True)
    with pytest.raises(SourceError, match=r"'e4'.*pose.weight must have shape \(10, 45\)"):
        hold.load(hold.HoldInput(kind="hold", path=fx["run"], mano_model=fx["mano"]), "e4")
    fx = write_hold(tmp_path / "c", torch_object=True)
    with pytest.raises(SourceError, match=r"'e5'.*trust_checkpoint"):
        hold.load(hold.HoldInput(kind="hold", path=fx["run"], mano_model=fx["mano"]), "e5")
    demo = hold.load(
        hold.HoldInput(kind="hold", path=fx["run"], mano_model=fx["mano"], trust_checkpoint=True),
        "e5",
    )
    assert demo.num_frames == T
    (fx["run"] / "checkpoints" / "last.ckpt").unlink()
    with pytest.raises(SourceError, match=r"'e6'.*checkpoint .*last.ckpt does not exist"):
        hold.load(hold.HoldInput(kind="hold", path=fx["run"], mano_model=fx["mano"]), "e6")
