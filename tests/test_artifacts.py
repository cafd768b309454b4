"""Stage artifacts as bytes: the Grasp record (ContactAdapt's output, kept for the variants)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pkda_datagen import artifacts as art
from pkda_datagen.records import Grasp


def _grasp(model=None) -> Grasp:
    return Grasp(
        pregrasp_step=12,
        pregrasp_qpos=np.linspace(0, 1, 30),
        pregrasp_qvel=np.zeros(30),
        target_step=40,
        target_pos_world=np.array([0.1, 0.0, 0.2]),
        target_quat_wxyz=np.array([1.0, 0.0, 0.0, 0.0]),
        grasp_end_step=45,
        guiding_finger="thumb",
        model=model,
        env_steps=2048,
        train_seconds=3.5,
        reached_ce=True,
        reached_ht=True,
        reached_target=False,
        zero_residual_error_m=float("nan"),
        stopped_by="budget",
        rotation_offset="keep",
        failure_notes=["lifted late"],
    )


def test_grasp_without_a_policy_round_trips():
    g = _grasp()
    back = art.grasp_from_bytes(art.grasp_to_bytes(g))
    for name in ("pregrasp_qpos", "pregrasp_qvel", "target_pos_world", "target_quat_wxyz"):
        np.testing.assert_array_equal(getattr(back, name), getattr(g, name))
    assert (
        back.model is None and back.failure_notes == ["lifted late"] and back.stopped_by == "budget"
    )
    assert math.isnan(back.zero_residual_error_m) and back.pregrasp_step == 12 and back.reached_ht


def test_grasp_with_no_pregrasp_round_trips():
    g = _grasp()
    g.pregrasp_step, g.pregrasp_qpos, g.pregrasp_qvel = None, None, None
    back = art.grasp_from_bytes(art.grasp_to_bytes(g))
    assert back.pregrasp_step is None and back.pregrasp_qpos is None and back.pregrasp_qvel is None


def test_grasp_keeps_the_trained_policy():
    gym = pytest.importorskip("gymnasium")
    from stable_baselines3 import PPO

    model = PPO(
        "MlpPolicy", gym.make("Pendulum-v1"), n_steps=64, batch_size=64, seed=0, device="cpu"
    )
    data = art.grasp_to_bytes(_grasp(model))
    back = art.grasp_from_bytes(data)
    obs = np.random.default_rng(0).normal(size=(5, 3)).astype(np.float32)
    np.testing.assert_allclose(
        back.model.predict(obs, deterministic=True)[0],
        model.predict(obs, deterministic=True)[0],
        atol=1e-7,
    )
    assert art.grasp_from_bytes(data, load_policy=False).model is None


def test_grasp_keeps_the_variants_robust_policy_apart():
    gym = pytest.importorskip("gymnasium")
    from stable_baselines3 import PPO

    env = gym.make("Pendulum-v1")
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, seed=0, device="cpu")
    robust = PPO("MlpPolicy", env, n_steps=64, batch_size=64, seed=1, device="cpu")
    g = _grasp(model)
    g.variant_model, g.variant_model_note = robust, "robust residual: 64 env steps"
    back = art.grasp_from_bytes(art.grasp_to_bytes(g))
    obs = np.random.default_rng(0).normal(size=(5, 3)).astype(np.float32)
    for mine, theirs in ((back.model, model), (back.variant_model, robust)):
        np.testing.assert_allclose(
            mine.predict(obs, deterministic=True)[0],
            theirs.predict(obs, deterministic=True)[0],
            atol=1e-7,
        )
    assert not np.allclose(
        back.model.predict(obs, deterministic=True)[0],
        back.variant_model.predict(obs, deterministic=True)[0],
    )  # two policies, not one stored twice
    assert back.variant_model_note == "robust residual: 64 env steps"
    lazy = art.grasp_from_bytes(art.grasp_to_bytes(g), load_policy=False)
    assert lazy.model is None and lazy.variant_model is None


def test_store_writes_the_grasp_with_its_key_and_digest(tmp_path):
    store = art.EntryStore(tmp_path, "e")
    data = art.grasp_to_bytes(_grasp())
    store.write_bundle(art.ArtifactBundle(items={"grasp": ("k1", data)}))
    assert store.has("grasp", "k1") and not store.has("grasp", "k2")
    assert store.read("grasp") == data
    (store.dir / "grasp.npz").write_bytes(data[:-10])  # a cut file is not read back
    assert not store.has("grasp", "k1")
