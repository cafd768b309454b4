"""Observation standardisation inside the residual policy (ours; ``adapt.observation_scaling``).

The paper's observation S_t mixes joint angles, world positions near the table's height, unit
quaternions, distances of a few centimetres and the normalised time.  Fed raw to the MLP, a 2 cm
change of a grasp point is a small ripple on an input of about 1, and the first layer cannot
tell it from the bias.  With ``observation_scaling: primary`` each input is centred and scaled
by its mean and spread over the primary trajectory's grasp phase (the zero residual's episode,
played once before PPO starts): ``(obs - mean) / max(std, observation_std_floor)``, clipped to
``+-observation_clip``.

The scale lives *inside* the policy, as a features extractor with fixed buffers
(:class:`StandardizedObservation`), so everything that calls ``policy.predict`` (evaluation,
the whole-episode player, the variants, the gym environment) sees the same inputs without
carrying any statistics of its own, and the SB3 zip of the Grasp artifact holds them.  The
zeroed action net still makes the first evaluation reproduce the primary trajectory.

Example::

    scale = observation_scale_for(task, settings)  # None unless observation_scaling: primary
    if scale is not None:  # into PPO's policy_kwargs (train.new_residual_learner does this)
        kwargs = standardized_policy_kwargs(scale, clip=settings.observation_clip)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

if TYPE_CHECKING:
    from pkda_datagen.adapt.env import GraspTask
    from pkda_datagen.adapt.settings import AdaptSettings


@dataclass(frozen=True)
class ObservationScale:
    """Per-input centre and spread of the residual policy's observation (same length as S_t)."""

    mean: np.ndarray
    std: np.ndarray

    def __post_init__(self) -> None:
        if self.mean.shape != self.std.shape or self.mean.ndim != 1:
            raise ValueError(
                f"ObservationScale: mean {self.mean.shape} and std {self.std.shape} must be one "
                "vector each, of the same length"
            )
        if not np.all(np.isfinite(self.mean)) or not np.all(self.std > 0):
            raise ValueError("ObservationScale: mean must be finite and std positive")


def primary_observation_scale(task: GraspTask, std_floor: float) -> ObservationScale:
    """The mean and spread (floored at ``std_floor``) of every observation of the zero residual's
    grasp phase (and trained carry) of ``task``, from its pre-grasp state."""
    from pkda_datagen.adapt.env import ResidualGraspEnv

    env = ResidualGraspEnv(task)
    obs, _ = env.reset()
    seen = [obs]
    zero = np.zeros(task.num_actuators, np.float32)
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(zero)
        done = terminated or truncated
        if not info.get("diverged", False):
            seen.append(obs)
    stacked = np.asarray(seen, dtype=np.float64)
    return ObservationScale(stacked.mean(axis=0), np.maximum(stacked.std(axis=0), float(std_floor)))


def observation_scale_for(task: GraspTask, settings: AdaptSettings) -> ObservationScale | None:
    """The scale ``settings.observation_scaling`` asks for, measured on ``task`` (None: raw S_t)."""
    if settings.observation_scaling != "primary":
        return None
    return primary_observation_scale(task, settings.observation_std_floor)


class StandardizedObservation(BaseFeaturesExtractor):
    """SB3 features extractor: ``clip((obs - mean) / std, -clip, +clip)`` with fixed buffers (saved
    in the policy's state dict and its zip; no parameters to train)."""

    def __init__(
        self, observation_space: gym.spaces.Box, mean: list[float], std: list[float], clip: float
    ) -> None:
        n = int(np.prod(observation_space.shape))
        super().__init__(observation_space, features_dim=n)
        if len(mean) != n or len(std) != n:
            raise ValueError(
                f"StandardizedObservation: the observation has {n} values, the scale "
                f"{len(mean)} means and {len(std)} spreads"
            )
        self.mean: torch.Tensor
        self.std: torch.Tensor
        self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float32))
        self.register_buffer("std", torch.as_tensor(std, dtype=torch.float32))
        self.clip = float(clip)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        flat = torch.flatten(observations, start_dim=1)
        return torch.clamp((flat - self.mean) / self.std, -self.clip, self.clip)


def standardized_policy_kwargs(scale: ObservationScale, clip: float) -> dict:
    """The ``policy_kwargs`` entries that put :class:`StandardizedObservation` with ``scale`` in
    front of both the policy and the value net."""
    return {
        "features_extractor_class": StandardizedObservation,
        "features_extractor_kwargs": {
            "mean": [float(v) for v in scale.mean],
            "std": [float(v) for v in scale.std],
            "clip": float(clip),
        },
    }
