"""One residual env over several scenes: each episode starts in a scene drawn at its reset.

The robust residual of the variants (:mod:`pkda_datagen.variants.robust`) trains one policy on
the source scene and on moved and perturbed copies of it at once, after ContactAdapt's training
(``variants.robust_env_steps``) or as ContactAdapt's training (``variants.robust_from_start``).
The copies' envs observe and act through their :class:`~pkda_datagen.adapt.frame.SourceFrame`, so
every scene's observation has the source scene's layout and frame, and the policy sees one task
whose start varies.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import gymnasium as gym

if TYPE_CHECKING:
    from pkda_datagen.adapt.env import GraspTask
    from pkda_datagen.adapt.frame import SourceFrame


class SceneMixtureEnv(gym.Env):
    """Delegates each episode to one of ``envs``, drawn uniformly at every reset with the env's seeded
    generator.  The envs must share the observation and action spaces (checked here)."""

    metadata = {"render_modes": []}

    def __init__(self, envs: list[gym.Env]) -> None:
        if not envs:
            raise ValueError("SceneMixtureEnv needs at least one env")
        first = envs[0]
        for k, env in enumerate(envs[1:], start=1):
            if env.observation_space.shape != first.observation_space.shape:
                raise ValueError(
                    f"env {k} observes {env.observation_space.shape} values, env 0 "
                    f"{first.observation_space.shape}: the scenes of one mixture need one layout"
                )
            if env.action_space.shape != first.action_space.shape:
                raise ValueError(
                    f"env {k} acts on {env.action_space.shape} values, env 0 "
                    f"{first.action_space.shape}"
                )
        self.envs = envs
        self.observation_space = first.observation_space
        self.action_space = first.action_space
        self.current = first

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.current = self.envs[int(self.np_random.integers(len(self.envs)))]
        return self.current.reset(seed=seed, options=options)

    def step(self, action):
        return self.current.step(action)


def mixture_env_thunk(scenes: list[tuple[GraspTask, SourceFrame | None]], seed: int):
    """A PPO worker's env factory over ``scenes`` (each a grasp task and the frame its policy acts
    through; None: the source scene itself), reset once with ``seed`` so the draws are seeded."""

    def thunk():
        import torch

        from pkda_datagen.adapt.env import ResidualGraspEnv
        from pkda_datagen.adapt.frame import SourceFrameEnv

        torch.set_num_threads(1)
        envs: list[gym.Env] = []
        for task, frame in scenes:
            env = ResidualGraspEnv(task, noisy_starts=True)
            envs.append(env if frame is None else SourceFrameEnv(env, frame))
        mixture = SceneMixtureEnv(envs)
        mixture.reset(seed=seed)
        return mixture

    return thunk
