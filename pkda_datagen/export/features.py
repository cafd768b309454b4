"""The columns of our LeRobot datasets: their keys, ``names`` and per-step values.

Per frame, at the control rate ``fps``:

- ``observation.state`` ``(D,) float32``: hand joint positions, ``names`` = the
  writer's joint names (mapped from the Episode by name, never by position).
- ``action`` ``(U,) float32``: the absolute actuator targets actually applied
  (``Episode.ctrl``), ``names`` = actuator names.
- ``observation.environment_state`` ``(7,) float32``: simulated object pose
  ``[x, y, z, qw, qx, qy, qz]`` (world metres, quaternion wxyz as everywhere in
  this project); ``(8,)`` with ``export.time_in_environment_state``, the
  episode's time in seconds last (``time_s``).
- ``observation.images.<camera>``: one video per camera, ``(H, W, 3)`` uint8
  frames (absent when no camera is configured).
- With ``finger_names`` (the runner passes the hand's mapped fingers), the
  contact-rich state, each its own feature with ``names`` so a training config
  can pick it:
  ``observation.ee_pose (7,)`` the wrist mount's pose ``[x, y, z, qw, qx, qy, qz]``
  (world); ``observation.fingertips_pos (3K,)`` the robot fingertips in the world
  (``<finger>.x`` ...); ``observation.fingertip_contact (K,)`` 1.0 where the
  finger's distal link touches the object (the tactile proxy);
  ``observation.fingertip_force_n (K,)`` its summed normal contact force (N);
  ``observation.object_velocity (6,)`` the object's linear (m/s) and angular
  (rad/s) velocity in the world (:func:`pkda_datagen.poses.pose_velocity_world`);
  ``reference.human_fingertips_pos (3K,)`` the human fingertips the hand was
  retargeted to at the same step (a label, not an observation: no
  ``observation.`` prefix, so policies do not take it as input).
- ``tsr_success`` ``(1,) bool``, ``dtw_distance`` ``(1,) float32``,
  ``pkda_success`` ``(1,) bool``: episode-level verdict flags repeated on every
  frame so a training script can filter with plain dataset columns. They carry
  no ``observation.``/``action`` prefix, so LeRobot policies do not treat them
  as inputs. LeRobot 0.4.4 accepts any numpy dtype string for shape ``(1,)``
  features (bool, int64 and float32 were all checked to round-trip and to
  produce valid ``stats.json`` entries).
- ``task``: LeRobot's per-frame task string.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from pkda_datagen.errors import ExportError
from pkda_datagen.export.videos import IMAGE_PREFIX
from pkda_datagen.poses import pose_velocity_world
from pkda_datagen.records import Episode

ENV_STATE_NAMES: tuple[str, ...] = ("x", "y", "z", "qw", "qx", "qy", "qz")
TIME_NAME = "time_s"
STATE_KEY = "observation.state"
ACTION_KEY = "action"
ENV_KEY = "observation.environment_state"
EE_KEY = "observation.ee_pose"
TIPS_KEY = "observation.fingertips_pos"
TIP_CONTACT_KEY = "observation.fingertip_contact"
TIP_FORCE_KEY = "observation.fingertip_force_n"
OBJECT_VEL_KEY = "observation.object_velocity"
HUMAN_TIPS_KEY = "reference.human_fingertips_pos"
VELOCITY_NAMES: tuple[str, ...] = ("vx", "vy", "vz", "wx", "wy", "wz")


def require_shapes(arrays: Mapping[str, tuple[Any, tuple]], entry_id: str) -> None:
    """ExportError naming the first episode field whose shape is not the expected one."""
    for name, (arr, want) in arrays.items():
        if np.shape(arr) != want:
            raise ExportError(
                f"entry '{entry_id}': episode field '{name}' has shape {np.shape(arr)}, expected {want}"
            )


def require_finite(arrays: Mapping[str, np.ndarray], entry_id: str) -> None:
    """ExportError naming the first array that holds NaN or infinite values."""
    for name, arr in arrays.items():
        if not np.all(np.isfinite(arr)):
            raise ExportError(f"entry '{entry_id}': episode {name} holds non-finite values")


def index_by_name(have: Sequence[str], want: Sequence[str], what: str, entry_id: str) -> np.ndarray:
    """Column indices of ``want`` inside ``have``; ExportError naming the missing ones."""
    position = {name: i for i, name in enumerate(have)}
    missing = [n for n in want if n not in position]
    if missing:
        raise ExportError(
            f"entry '{entry_id}': episode lacks {what} {missing} that the dataset declares; "
            f"episode has {list(have)}"
        )
    return np.array([position[n] for n in want], dtype=np.int64)


def environment_state_names(with_time: bool) -> list[str]:
    """The names of ``observation.environment_state``: the object pose, then ``time_s`` when the
    time is in it (``export.time_in_environment_state``)."""
    return [*ENV_STATE_NAMES, TIME_NAME] if with_time else list(ENV_STATE_NAMES)


def environment_state(
    object_pos_world: np.ndarray, object_quat_wxyz: np.ndarray, time_s: np.ndarray | None
) -> np.ndarray:
    """``observation.environment_state`` rows ``(T, 7)`` (or ``(T, 8)`` with ``time_s (T,)``), float32:
    the one definition, for the datasets and the gym environment alike."""
    parts = [np.atleast_2d(object_pos_world), np.atleast_2d(object_quat_wxyz)]
    if time_s is not None:
        parts.append(np.asarray(time_s, dtype=float).reshape(-1, 1))
    return np.concatenate(parts, axis=1).astype(np.float32)


def dataset_features(
    joint_names: Sequence[str],
    actuator_names: Sequence[str],
    finger_names: Sequence[str],
    cameras: Mapping[str, tuple[int, int, int]],
    use_videos: bool,
    time_in_environment_state: bool = False,
) -> dict[str, dict]:
    """The LeRobot feature dictionary of a dataset with these joints, actuators, fingers (none: no
    contact-rich state) and cameras ``name -> (H, W, 3)``; the episode's time last in the
    environment state when ``time_in_environment_state``."""
    env_names = environment_state_names(time_in_environment_state)
    feats: dict[str, dict] = {
        STATE_KEY: {"dtype": "float32", "shape": (len(joint_names),), "names": list(joint_names)},
        ACTION_KEY: {
            "dtype": "float32",
            "shape": (len(actuator_names),),
            "names": list(actuator_names),
        },
        ENV_KEY: {"dtype": "float32", "shape": (len(env_names),), "names": env_names},
        "tsr_success": {"dtype": "bool", "shape": (1,), "names": None},
        "dtw_distance": {"dtype": "float32", "shape": (1,), "names": None},
        "pkda_success": {"dtype": "bool", "shape": (1,), "names": None},
    }
    if finger_names:
        fingers = list(finger_names)
        tip_names = [f"{f}.{a}" for f in fingers for a in "xyz"]
        feats[EE_KEY] = {"dtype": "float32", "shape": (7,), "names": list(ENV_STATE_NAMES)}
        feats[TIPS_KEY] = {"dtype": "float32", "shape": (3 * len(fingers),), "names": tip_names}
        for key in (TIP_CONTACT_KEY, TIP_FORCE_KEY):
            feats[key] = {"dtype": "float32", "shape": (len(fingers),), "names": list(fingers)}
        feats[OBJECT_VEL_KEY] = {"dtype": "float32", "shape": (6,), "names": list(VELOCITY_NAMES)}
        feats[HUMAN_TIPS_KEY] = {
            "dtype": "float32",
            "shape": (3 * len(fingers),),
            "names": tip_names,
        }
    for cam, shape in cameras.items():
        feats[IMAGE_PREFIX + cam] = {
            "dtype": "video" if use_videos else "image",
            "shape": shape,
            "names": ["height", "width", "channels"],
        }
    return feats


def contact_state(
    episode: Episode, finger_names: Sequence[str], entry_id: str
) -> dict[str, np.ndarray]:
    """The per-step contact-rich features of ``episode``, fingers in ``finger_names`` order, float32,
    by feature key."""
    S = episode.num_steps
    order = index_by_name(episode.finger_names, finger_names, "fingers", entry_id)
    arrays = {
        "wrist_pos_world": (episode.wrist_pos_world, (S, 3)),
        "wrist_quat_wxyz": (episode.wrist_quat_wxyz, (S, 4)),
        "fingertips_world": (episode.fingertips_world, (S, len(episode.finger_names), 3)),
        "human_fingertips_world": (
            episode.human_fingertips_world,
            (S, len(episode.finger_names), 3),
        ),
        "fingertip_contact": (episode.fingertip_contact, (S, len(episode.finger_names))),
        "fingertip_force_n": (episode.fingertip_force_n, (S, len(episode.finger_names))),
    }
    require_shapes(arrays, entry_id)
    out = {
        EE_KEY: np.concatenate([episode.wrist_pos_world, episode.wrist_quat_wxyz], axis=1),
        TIPS_KEY: np.asarray(episode.fingertips_world)[:, order].reshape(S, -1),
        TIP_CONTACT_KEY: np.asarray(episode.fingertip_contact, dtype=float)[:, order],
        TIP_FORCE_KEY: np.asarray(episode.fingertip_force_n, dtype=float)[:, order],
        OBJECT_VEL_KEY: pose_velocity_world(
            episode.time_s, episode.object_pos_world, episode.object_quat_wxyz
        ),
        HUMAN_TIPS_KEY: np.asarray(episode.human_fingertips_world)[:, order].reshape(S, -1),
    }
    require_finite({f"feature {key}": arr for key, arr in out.items()}, entry_id)
    return {key: arr.astype(np.float32) for key, arr in out.items()}
