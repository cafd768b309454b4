"""MANO forward kinematics on a synthetic MANO-like pkl (the real model is never used)."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from pkda_datagen.errors import SourceError
from pkda_datagen.sources import mano
from tests.sources.fixtures import (
    JOINTS,
    TIPS,
    rigid_hand_joints21,
    rot_x,
    rot_z,
    write_mano_pkl,
)


@pytest.fixture
def toy(tmp_path):
    arrays = write_mano_pkl(tmp_path / "models" / "MANO_RIGHT.pkl")
    return tmp_path / "models", arrays


def test_loads_official_style_pickle_without_chumpy(toy):
    folder, arrays = toy
    assert "chumpy" not in sys.modules
    model = mano.read_mano_pkl(folder / "MANO_RIGHT.pkl")
    np.testing.assert_allclose(model.shapedirs, arrays["shapedirs"])
    np.testing.assert_allclose(model.posedirs, arrays["posedirs"])
    np.testing.assert_allclose(model.j_regressor, arrays["J_regressor"])  # sparse -> dense
    assert model.parents.tolist() == [-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14]
    assert "chumpy" not in sys.modules


def test_plain_numpy_pickle_loads_too(tmp_path):
    arrays = write_mano_pkl(tmp_path / "MANO_RIGHT.pkl", chumpy=False)
    model = mano.read_mano_pkl(tmp_path / "MANO_RIGHT.pkl")
    np.testing.assert_allclose(model.v_template, arrays["v_template"])


def test_rest_pose_and_global_rotation_are_rigid_about_the_wrist(toy):
    folder, arrays = toy
    model = mano.load_mano(folder, "right", "e")
    rot = rot_z(0.7) @ rot_x(-0.4)
    go = np.stack([np.zeros(3), mano_rotvec(rot)])
    transl = np.array([[0.0, 0.0, 0.0], [0.1, -0.2, 0.3]])
    out = mano.forward(model, go, np.zeros((2, 45)), transl=transl)
    np.testing.assert_allclose(out.vertices[0], arrays["v_template"], atol=1e-12)
    np.testing.assert_allclose(out.joints16[0], JOINTS, atol=1e-12)
    np.testing.assert_allclose(
        out.joints21[1], rigid_hand_joints21(arrays, rot, transl[1]), atol=1e-12
    )
    # OpenPose order: tips at 4, 8, 12, 16, 20 are the tip vertices, thumb..little.
    np.testing.assert_allclose(out.fingertips[0], [t[1] for t in TIPS], atol=1e-12)
    np.testing.assert_allclose(out.joints21[0, [5, 9, 13, 17]], JOINTS[[1, 4, 10, 7]], atol=1e-12)


def test_one_finger_joint_bends_only_its_chain(toy):
    folder, arrays = toy
    model = mano.load_mano(folder, "right", "e")
    fp = np.zeros((1, 45))
    fp[0, 0:3] = [0.0, 0.0, np.pi / 2]  # joint 1 = index MCP, 90 deg about z
    out = mano.forward(model, np.zeros((1, 3)), fp)
    j1 = JOINTS[1]
    tip = np.array(TIPS[1][1])
    expected_tip = j1 + rot_z(np.pi / 2) @ (tip - j1)
    # posedirs add a small pose-dependent offset; the rigid part dominates.
    np.testing.assert_allclose(out.fingertips[0, 1], expected_tip, atol=2e-3)
    np.testing.assert_allclose(
        out.fingertips[0, [0, 2, 3, 4]], [TIPS[i][1] for i in (0, 2, 3, 4)], atol=2e-3
    )
    np.testing.assert_allclose(out.joints16[0, 1], j1, atol=1e-12)


def test_pca_and_mean(toy):
    folder, arrays = toy
    model = mano.load_mano(folder, "right", "e")
    pca = np.random.default_rng(1).normal(size=(3, 12))
    aa = mano.finger_pose_axis_angle(model, pca, flat_hand_mean=True)
    np.testing.assert_allclose(aa, pca @ arrays["hands_components"][:12])
    aa_mean = mano.finger_pose_axis_angle(model, pca, flat_hand_mean=False)
    np.testing.assert_allclose(aa_mean - aa, np.broadcast_to(arrays["hands_mean"], (3, 45)))
    full = mano.finger_pose_axis_angle(model, aa, flat_hand_mean=True)
    np.testing.assert_allclose(full, aa)
    with pytest.raises(ValueError, match="45 axis-angle"):
        mano.finger_pose_axis_angle(model, np.zeros((1, 46)), True)


def test_betas_move_the_wrist_as_rest_wrist_says(toy):
    folder, arrays = toy
    model = mano.load_mano(folder, "right", "e")
    betas = np.linspace(-1, 1, 10)
    out = mano.forward(model, np.array([[0.3, 0.1, -0.2]]), np.zeros((1, 45)), betas=betas)
    np.testing.assert_allclose(out.joints21[0, 0], mano.rest_wrist(model, betas), atol=1e-12)
    assert np.linalg.norm(mano.rest_wrist(model, betas) - JOINTS[0]) > 1e-4


def test_missing_model_names_entry_url_and_setting(tmp_path, monkeypatch):
    monkeypatch.delenv(mano.MANO_ENV, raising=False)
    with pytest.raises(SourceError) as err:
        mano.load_mano(None, "right", "my-entry")
    msg = str(err.value)
    assert (
        "'my-entry'" in msg
        and mano.MANO_URL in msg
        and "mano_model" in msg
        and mano.MANO_ENV in msg
    )
    with pytest.raises(SourceError, match=r"MANO_RIGHT.pkl.*does not exist"):
        mano.load_mano(tmp_path, "right", "my-entry")
    monkeypatch.setenv(mano.MANO_ENV, str(tmp_path / "nowhere"))
    with pytest.raises(SourceError, match="PKDA_MANO_DIR"):
        mano.load_mano(None, "right", "my-entry")


def test_env_var_is_used(toy, monkeypatch):
    folder, _ = toy
    monkeypatch.setenv(mano.MANO_ENV, str(folder))
    assert mano.load_mano(None, "right", "e").path == folder / "MANO_RIGHT.pkl"


def test_corrupt_and_incomplete_models_are_source_errors(tmp_path):
    bad = tmp_path / "MANO_RIGHT.pkl"
    bad.write_bytes(b"not a pickle")
    with pytest.raises(SourceError, match="could not be read"):
        mano.read_mano_pkl(bad, entry_id="e")
    import pickle

    bad.write_bytes(pickle.dumps({"v_template": np.zeros((778, 3))}))
    with pytest.raises(SourceError, match="lacks key"):
        mano.read_mano_pkl(bad, entry_id="e")
    arrays = write_mano_pkl(tmp_path / "x.pkl", chumpy=False)
    arrays["posedirs"] = arrays["posedirs"][:, :, :100]
    write_mano_pkl(bad, arrays, chumpy=False)
    with pytest.raises(SourceError, match="posedirs"):
        mano.read_mano_pkl(bad, entry_id="e")


def mano_rotvec(rot: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(rot).as_rotvec()
