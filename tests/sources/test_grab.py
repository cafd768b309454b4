"""Source ``grab`` on a tiny synthetic GRAB tree written in the documented layout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from pkda_datagen.errors import SourceError
from pkda_datagen.sources import SOURCE_KINDS, grab, load_demonstration
from tests.sources.fixtures import (
    box_mesh,
    rigid_hand_joints21,
    toy_mano_arrays,
    write_mano_pkl,
)

T = 24
TABLE_TOP = 0.75
OBJ_AA = np.array([0.3, -0.5, 1.1])


def write_grab(
    root: Path,
    *,
    fullpose: bool = True,
    table: bool = True,
    drop: str | None = None,
    rhand_transl=None,
) -> dict:
    """root/grab/s1/mug_pass_1.npz + root/tools/... assets; returns what the fixture encodes."""
    arrays = toy_mano_arrays()
    template = arrays["v_template"] * 1.05  # the subject's own hand, bigger than the mean
    tools = root / "tools"
    (tools / "subject_meshes" / "male").mkdir(parents=True)
    trimesh.Trimesh(template, arrays["f"], process=False).export(
        tools / "subject_meshes" / "male" / "s1_rhand.ply"
    )
    (tools / "object_meshes" / "contact_meshes").mkdir(parents=True)
    box_mesh().export(tools / "object_meshes" / "contact_meshes" / "mug.ply")
    trimesh.creation.box(extents=(1.0, 0.8, 0.05)).export(
        tools / "object_meshes" / "contact_meshes" / "table.ply"
    )

    t = np.arange(T)
    hand_aa = np.stack([np.array([0.0, 0.2, 0.1]) + 0.01 * k for k in t])
    transl = (
        np.stack(
            [np.array([0.02, 0.0, TABLE_TOP + 0.06]) + np.array([0.0, 0.0, 0.002]) * k for k in t]
        )
        if rhand_transl is None
        else rhand_transl
    )
    obj_transl = np.tile([0.15, 0.0, TABLE_TOP + 0.05], (T, 1))
    obj_transl[12:, 2] += np.linspace(0.0, 0.1, T - 12)  # lifted in the second half
    obj_aa = np.tile(OBJ_AA, (T, 1))
    hand_params = {"global_orient": hand_aa, "transl": transl}
    if fullpose:
        hand_params["fullpose"] = np.zeros((T, 45))
    else:
        hand_params["hand_pose"] = np.zeros((T, 24))
    data = {
        "gender": "male",
        "sbj_id": "s1",
        "obj_name": "mug",
        "motion_intent": "pass",
        "framerate": 120.0,
        "n_frames": T,
        "n_comps": 24,
        "rhand": {"params": hand_params, "vtemp": "tools/subject_meshes/male/s1_rhand.ply"},
        "object": {
            "params": {"global_orient": obj_aa, "transl": obj_transl},
            "object_mesh": "tools/object_meshes/contact_meshes/mug.ply",
        },
    }
    if table:
        data["table"] = {
            "params": {
                "global_orient": np.zeros((T, 3)),
                "transl": np.tile([0, 0, TABLE_TOP - 0.025], (T, 1)),
            },
            "table_mesh": "tools/object_meshes/contact_meshes/table.ply",
        }
    if drop:
        del data[drop]
    seq = root / "grab" / "s1" / "mug_pass_1.npz"
    seq.parent.mkdir(parents=True)
    np.savez(seq, **data)
    write_mano_pkl(root / "mano" / "MANO_RIGHT.pkl", arrays)
    return {
        "arrays": arrays,
        "template": template,
        "hand_aa": hand_aa,
        "transl": transl,
        "obj_transl": obj_transl,
        "obj_aa": obj_aa,
        "path": seq,
        "mano": root / "mano",
    }


def inp(fx: dict, **kw) -> grab.GrabInput:
    return grab.GrabInput(
        kind="grab", path=fx["path"], mano_model=fx["mano"], **{"fps": None, **kw}
    )


def test_registered():
    assert SOURCE_KINDS["grab"].input_model is grab.GrabInput


def test_loads_with_object_transpose_trap_and_table_at_zero(tmp_path):
    fx = write_grab(tmp_path)
    demo = load_demonstration(inp(fx), "g1")
    assert demo.num_frames == T and demo.fps == 120.0 and demo.source_kind == "grab"
    # Object: GRAB poses v @ R + t, so the mesh frame's world rotation is R^T.
    R = Rotation.from_rotvec(OBJ_AA).as_matrix()
    got = Rotation.from_quat(demo.object_quat_wxyz[0][[1, 2, 3, 0]]).as_matrix()
    np.testing.assert_allclose(got, R.T, atol=1e-9)
    np.testing.assert_allclose(
        demo.object_pos_world, fx["obj_transl"] - [0, 0, TABLE_TOP], atol=1e-9
    )
    assert demo.extra["table_top_from"] == "table_mesh"
    assert demo.extra["table_top_z_grab_m"] == pytest.approx(TABLE_TOP)
    # Hand: subject template, zero finger pose, so the joints are a rigid motion about the wrist.
    for k in (0, 7, T - 1):
        rot = Rotation.from_rotvec(fx["hand_aa"][k]).as_matrix()
        j21 = rigid_hand_joints21(fx["arrays"], rot, fx["transl"][k], fx["template"]) - [
            0,
            0,
            TABLE_TOP,
        ]
        np.testing.assert_allclose(demo.fingertips_world[k], j21[[4, 8, 12, 16, 20]], atol=1e-9)
        np.testing.assert_allclose(demo.wrist_pos_world[k], j21[0], atol=1e-9)
    # Palm frame of the toy right hand (palm down, thumb to +y): radial = rotated +y, distal = rotated +x,
    # palmar normal = radial x distal = rotated -z.
    rot0 = Rotation.from_rotvec(fx["hand_aa"][0]).as_matrix()
    np.testing.assert_allclose(
        demo.palm_rot_world[0], rot0 @ [[0, 1, 0], [1, 0, 0], [0, 0, -1]], atol=1e-9
    )
    # Contacts: object-frame points on the mesh surface, for fingers closer than 5 cm at the grasp frame.
    lift = fx["obj_transl"][:, 2] - fx["obj_transl"][0, 2]
    assert demo.extra["grasp_frame"] == int(np.argmax(lift > 0.02))  # first frame moved > 2 cm
    assert len(demo.contact_fingers) == sum(d < 0.05 for d in demo.extra["grasp_tip_distance_m"])
    if len(demo.contacts_obj):
        assert np.all(np.abs(demo.contacts_obj).max(axis=1) <= 0.05 + 1e-9)


def test_pca_input_equals_fullpose_and_resampling(tmp_path):
    a = load_demonstration(inp(write_grab(tmp_path / "a")), "a")
    b = load_demonstration(inp(write_grab(tmp_path / "b", fullpose=False)), "b")
    np.testing.assert_allclose(a.fingertips_world, b.fingertips_world, atol=1e-12)
    c = load_demonstration(inp(write_grab(tmp_path / "c"), fps=30.0), "c")
    assert c.fps == 30.0 and c.num_frames == 6  # 23/120 s at 30 fps -> frames 0..5
    np.testing.assert_allclose(c.object_pos_world[0], a.object_pos_world[0])
    np.testing.assert_allclose(c.fingertips_world[5], a.fingertips_world[20], atol=1e-12)
    assert c.extra["resampled_from_fps"] == 120.0


def test_without_table_mesh_uses_the_object_rest(tmp_path):
    demo = load_demonstration(inp(write_grab(tmp_path, table=False)), "g")
    mesh = box_mesh()
    R = Rotation.from_quat(demo.object_quat_wxyz[0][[1, 2, 3, 0]]).as_matrix()
    assert (mesh.vertices @ R.T + demo.object_pos_world[0])[:, 2].min() == pytest.approx(
        0.0, abs=1e-9
    )
    assert demo.extra["table_top_from"] == "object_rest"


def test_default_fps_is_30():
    assert grab.GrabInput(kind="grab", path="x.npz").fps == 30.0


def test_errors(tmp_path, monkeypatch):
    monkeypatch.delenv("PKDA_MANO_DIR", raising=False)
    with pytest.raises(SourceError, match=r"'e1'.*does not exist"):
        grab.load(grab.GrabInput(kind="grab", path=tmp_path / "none.npz"), "e1")
    fx = write_grab(tmp_path / "a")
    with pytest.raises(SourceError, match=r"'e2'.*mano.is.tue.mpg.de"):
        grab.load(grab.GrabInput(kind="grab", path=fx["path"]), "e2")
    fx = write_grab(tmp_path / "b", drop="object")
    with pytest.raises(SourceError, match=r"'e3'.*lacks key 'object'"):
        grab.load(inp(fx), "e3")
    fx = write_grab(tmp_path / "c", rhand_transl=np.zeros((T, 2)))
    with pytest.raises(SourceError, match=r"'e4'.*rhand.params.transl must have shape \(24, 3\)"):
        grab.load(inp(fx), "e4")
    fx = write_grab(tmp_path / "d")
    (tmp_path / "d" / "tools" / "object_meshes" / "contact_meshes" / "mug.ply").unlink()
    with pytest.raises(SourceError, match=r"'e5'.*mug.ply does not exist"):
        grab.load(inp(fx), "e5")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"garbage")
    with pytest.raises(SourceError, match=r"'e6'.*not a readable"):
        grab.load(grab.GrabInput(kind="grab", path=bad), "e6")
