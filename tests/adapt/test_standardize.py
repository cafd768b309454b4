"""The observation standardisation inside the residual policy (``adapt.observation_scaling``)."""

import io

import gymnasium as gym
import numpy as np
import pytest
import torch

from pkda_datagen.adapt.settings import AdaptSettings
from pkda_datagen.adapt.standardize import ObservationScale, StandardizedObservation
from pkda_datagen.adapt.train import new_residual_learner


def _box(n: int) -> gym.spaces.Box:
    return gym.spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float32)


def test_the_extractor_centres_scales_and_clips():
    extractor = StandardizedObservation(
        _box(3), mean=[1.0, 0.0, -2.0], std=[0.5, 2.0, 0.1], clip=4.0
    )
    out = extractor(torch.tensor([[2.0, 1.0, -1.0], [1.0, -2.0, -2.05]]))
    np.testing.assert_allclose(out.numpy(), [[2.0, 0.5, 4.0], [0.0, -1.0, -0.5]], rtol=1e-6)
    assert not list(extractor.parameters())  # nothing to train
    assert {"mean", "std"} <= set(extractor.state_dict())


def test_a_scale_of_the_wrong_length_or_a_zero_spread_is_refused():
    with pytest.raises(ValueError, match="3 values, the scale 2 means"):
        StandardizedObservation(_box(3), mean=[0.0, 0.0], std=[1.0, 1.0], clip=1.0)
    with pytest.raises(ValueError, match="std positive"):
        ObservationScale(np.zeros(2), np.array([1.0, 0.0]))


class _Constant(gym.Env):
    """A 4-value observation and 2 actions, enough for a PPO learner to be built on."""

    observation_space = _box(4)
    action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(4, np.float32), {}

    def step(self, action):
        return np.zeros(4, np.float32), 0.0, False, True, {}


def test_a_standardised_learner_starts_at_the_zero_residual_and_survives_its_zip():
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    settings = AdaptSettings(observation_scaling="primary", n_steps=8, batch_size=8)
    scale = ObservationScale(np.array([0.0, 1.0, 2.0, 3.0]), np.array([0.1, 0.2, 0.3, 0.4]))
    env = DummyVecEnv([_Constant])
    with pytest.raises(ValueError, match="no ObservationScale"):
        new_residual_learner(env, settings, seed=0)
    learner = new_residual_learner(env, settings, seed=0, scale=scale)
    obs = np.array([5.0, -3.0, 2.0, 0.5], np.float32)
    action, _ = learner.predict(obs, deterministic=True)
    np.testing.assert_array_equal(action, np.zeros(2))  # the zeroed action net
    extractor = learner.policy.features_extractor
    assert isinstance(extractor, StandardizedObservation)
    with torch.no_grad():
        learner.policy.action_net.bias.fill_(0.1)
        learner.policy.action_net.weight.normal_()
    before, _ = learner.predict(obs, deterministic=True)
    saved = io.BytesIO()
    learner.save(saved)
    saved.seek(0)
    loaded = PPO.load(saved, device="cpu")
    after, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(before, after)
    np.testing.assert_allclose(loaded.policy.features_extractor.std.numpy(), scale.std, rtol=1e-6)
