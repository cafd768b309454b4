"""Gymnasium environments of manifest entries, and their LeRobot ``EnvConfig`` (``--env.type=pkda``).

Importing this package registers ``gym_pkda/Entry-v0`` (``manifest=`` and ``entry=`` as keyword
arguments) and the LeRobot env type ``pkda``; :func:`register_entry` registers an id
``gym_pkda/<entry>`` per entry, which ``lerobot-eval`` makes through :class:`PkdaEnvConfig`::

    lerobot-eval --policy.path=outputs/train/act_mug/checkpoints/last/pretrained_model \\
        --env.type=pkda --env.task=mug_drink3 --env.manifest=manifests/quickstart.yaml \\
        --env.discover_packages_path=pkda_datagen.envs --eval.n_episodes=50 --eval.batch_size=1 \\
        --seed=1000 --policy.device=cpu

See :mod:`pkda_datagen.envs.pkda_env` for the observation, action and success.
"""

from __future__ import annotations

import gymnasium as gym

from pkda_datagen.envs.pkda_env import EnvError, PkdaEnv, find_entry

ENTRY_POINT = "pkda_datagen.envs.pkda_env:PkdaEnv"
NAMESPACE = "gym_pkda"


def register_entry(entry_id: str, **kwargs) -> str:
    """Register ``gym_pkda/<entry_id>`` (once) with ``kwargs`` as its defaults; its id."""
    env_id = f"{NAMESPACE}/{entry_id}"
    if env_id not in gym.registry:
        gym.register(env_id, entry_point=ENTRY_POINT, kwargs={"entry": entry_id, **kwargs})
    return env_id


def register_manifest(manifest: str, output: str | None = None) -> list[str]:
    """Register an id per (non-variant) entry of ``manifest``; the ids."""
    from pkda_datagen.manifest import load_manifest

    m = load_manifest(manifest, output)
    return [
        register_entry(e.id, manifest=str(manifest), output=output)
        for e in m.entries
        if e.parent_id is None
    ]


if f"{NAMESPACE}/Entry-v0" not in gym.registry:
    gym.register(f"{NAMESPACE}/Entry-v0", entry_point=ENTRY_POINT)

from pkda_datagen.envs.lerobot_config import PkdaEnvConfig  # noqa: E402  (registers "pkda")

__all__ = [
    "EnvError",
    "PkdaEnv",
    "PkdaEnvConfig",
    "find_entry",
    "register_entry",
    "register_manifest",
]
