"""SceneMixtureEnv: each episode in one of its envs, drawn at reset; one layout for all."""

import gymnasium as gym
import numpy as np
import pytest

from pkda_datagen.adapt.mixture import SceneMixtureEnv


class _Tagged(gym.Env):
    """An env whose observation says which env it is."""

    def __init__(self, tag: float, size: int = 2) -> None:
        self.tag = tag
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (size,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.full(self.observation_space.shape, self.tag, np.float32), {}

    def step(self, action):
        obs = np.full(self.observation_space.shape, self.tag, np.float32)
        return obs, self.tag, False, True, {}


def test_every_env_is_drawn_and_its_episode_stays_in_it():
    mixture = SceneMixtureEnv([_Tagged(0.0), _Tagged(1.0), _Tagged(2.0)])
    seen = []
    obs, _ = mixture.reset(seed=3)
    for _ in range(60):
        tag = float(obs[0])
        _, reward, _, _, _ = mixture.step(np.zeros(1, np.float32))
        assert reward == tag  # the step goes to the env the reset chose
        seen.append(tag)
        obs, _ = mixture.reset()
    assert set(seen) == {0.0, 1.0, 2.0}


def test_a_seed_repeats_the_draws():
    def draws(seed):
        mixture = SceneMixtureEnv([_Tagged(0.0), _Tagged(1.0)])
        out = [float(mixture.reset(seed=seed)[0][0])]
        out += [float(mixture.reset()[0][0]) for _ in range(20)]
        return out

    assert draws(5) == draws(5) and draws(5) != draws(6)


def test_envs_of_different_layouts_are_refused():
    with pytest.raises(ValueError, match="one layout"):
        SceneMixtureEnv([_Tagged(0.0, size=2), _Tagged(1.0, size=3)])
    with pytest.raises(ValueError, match="at least one"):
        SceneMixtureEnv([])
