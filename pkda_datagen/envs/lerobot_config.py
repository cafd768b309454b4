"""LeRobot's ``EnvConfig`` for our environments: ``--env.type=pkda`` in ``lerobot-eval``.

LeRobot 0.4.4 makes an environment with ``gym.make(cfg.gym_id, **cfg.gym_kwargs)`` after importing
``cfg.package_name`` when the id is not registered, and maps the observation keys to policy
features with ``cfg.features`` / ``cfg.features_map``.  This config registers
``gym_pkda/<task>`` (the task is the manifest entry id) and reads the features' shapes from the
environment itself, so they always match the dataset the policy was trained on.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGES, OBS_STATE


@EnvConfig.register_subclass("pkda")
@dataclass
class PkdaEnvConfig(EnvConfig):
    """``task``: the manifest entry id; ``manifest``: the manifest's path; ``output``: its output
    folder when not the manifest's own; ``obs_type``: ``state`` or ``pixels_agent_pos``;
    ``verdicts``: a JSON-lines file that gets each finished episode's seed, scene and verdict (why
    it failed; ``lerobot-eval``'s own output keeps only the success)."""

    task: str | None = None
    manifest: str = ""
    output: str | None = None
    obs_type: str = "state"
    verdicts: str | None = None
    fps: int = 25
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.task or not self.manifest:
            return  # a config being parsed: the features come once task and manifest are set
        from pkda_datagen.envs import register_entry
        from pkda_datagen.envs.pkda_env import PkdaEnv

        register_entry(self.task)
        env = PkdaEnv(self.manifest, self.task, self.obs_type, self.output)
        try:
            self.fps = int(round(env.rate_hz))
            observation = env.observation_space
            assert isinstance(observation, gym.spaces.Dict)
            spaces = observation.spaces
            self.features = {
                ACTION: PolicyFeature(type=FeatureType.ACTION, shape=env.action_space.shape),
                "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=spaces["agent_pos"].shape),
                "environment_state": PolicyFeature(
                    type=FeatureType.ENV, shape=spaces["environment_state"].shape
                ),
            }
            self.features_map = {
                ACTION: ACTION,
                "agent_pos": OBS_STATE,
                "environment_state": OBS_ENV_STATE,
            }
            pixels = spaces.get("pixels")
            cameras = pixels.spaces if isinstance(pixels, gym.spaces.Dict) else {}
            for name, space in cameras.items():
                self.features[f"pixels/{name}"] = PolicyFeature(
                    type=FeatureType.VISUAL, shape=space.shape
                )
                self.features_map[f"pixels/{name}"] = f"{OBS_IMAGES}.{name}"
        finally:
            env.close()

    @property
    def package_name(self) -> str:
        return "pkda_datagen.envs"

    @property
    def gym_id(self) -> str:
        return f"gym_pkda/{self.task}"

    @property
    def gym_kwargs(self) -> dict:
        return {
            "manifest": self.manifest,
            "obs_type": self.obs_type,
            "output": self.output,
            "verdicts": self.verdicts,
        }
