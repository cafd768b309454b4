"""A residual policy acting in a moved scene as in the scene it was trained in (the variants).

A variant moves the whole interaction rigidly along the table (:mod:`pkda_datagen.variants`).
The physics of hand and object do not change under such a motion (gravity is vertical, the
table is flat), but the residual policy's observation (:meth:`GraspTask.observe`) is in world
coordinates, so a policy trained in the source scene sees inputs it never saw.
:class:`SourceFrame` maps the observation back into the source scene's frame (the inverse
motion applied to every position and orientation in it, the mount joints through the mount's
pose) and the policy's action out to the world, so the stored policy acts as it did in training.

The mount's hinges are Euler angles (``R = Rx Ry Rz``), so a turn of the scene about the vertical
changes what a hinge residual does: the same joint offsets turn the hand about other world axes.
The hinge residual and the hinge velocities are therefore mapped through the Jacobian of the
source-to-world hinge angles at the current mount pose (:meth:`SourceFrame.hinge_jacobian`), the
wrist translation residual and velocities are turned with the motion, and the finger residuals
are joint-space and left as they are.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from pkda_datagen.adapt.env import GraspTask
from pkda_datagen.plan import mount_joints, mount_pose
from pkda_datagen.poses import RigidMotion


class SourceFrame:
    """Observation to the source frame and action to the world, for ``task``'s layout."""

    def __init__(self, task: GraspTask, motion: RigidMotion) -> None:
        scene = task.scene
        self.motion, self.back = motion, motion.inverse()
        n_joints = len(scene.hand_qpos_adr)
        n_tips = len(scene.tip_site_ids)
        mount = scene.hand.mount_joints
        self.mount_qpos = np.array([scene.joint_names.index(n) for n in mount])
        self.mount_qvel = n_joints + self.mount_qpos[:3]  # the slides' velocities (x, y, z)
        self.hinge_qvel = n_joints + self.mount_qpos[3:]  # the hinges' velocities (rx, ry, rz)
        points = 2 * n_joints
        tips = points + 3 * n_tips
        pos = tips + 3 * n_tips
        self.point_blocks = [(points, n_tips), (tips, n_tips), (pos, 1), (pos + 7, 1)]
        self.quat_at = [pos + 3, pos + 10]
        self.size = pos + 14 + n_tips + 2
        model = scene.model
        self.mount_translation_act = np.array([model.actuator(f"act_{n}").id for n in mount[:3]])
        self.mount_hinge_act = np.array([model.actuator(f"act_{n}").id for n in mount[3:]])
        # the last mount pose's (q_world bytes, q_source, hinge Jacobian): a policy step maps the
        # same observation in and its action out
        self._last_map: tuple[bytes, np.ndarray, np.ndarray] | None = None

    def _checked(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        if obs.shape != (self.size,):
            raise ValueError(f"observation of {obs.shape} values, the task's has ({self.size},)")
        return obs

    def hinge_jacobian(self, obs: np.ndarray) -> np.ndarray:
        """``d(world hinge angles) / d(source hinge angles)`` (3 x 3) at the mount pose of the world
        observation ``obs``: how a small hinge offset in the source frame reads in the world's
        hinges (central differences; the identity for a motion without a turn)."""
        return self._mount_map(self._checked(obs)[self.mount_qpos])[1]

    def _mount_map(self, q_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The mount joints in the source frame and the hinge Jacobian at world mount joints
        ``q_world`` (the last pose's kept, as the observation and the action share it)."""
        key = q_world.tobytes()
        if self._last_map is not None and self._last_map[0] == key:
            return self._last_map[1], self._last_map[2]
        q_source = mount_joints(self.back.matrix() @ mount_pose(q_world), q_world)
        to_world = self.motion.matrix()
        step = 1e-5
        jacobian = np.empty((3, 3))
        for k in range(3):
            e = np.zeros(6)
            e[3 + k] = step
            ahead = mount_joints(to_world @ mount_pose(q_source + e), q_world)[3:]
            behind = mount_joints(to_world @ mount_pose(q_source - e), q_world)[3:]
            jacobian[:, k] = (ahead - behind) / (2 * step)
        self._last_map = (key, q_source, jacobian)
        return q_source, jacobian

    def observation_to_source(self, obs: np.ndarray) -> np.ndarray:
        obs = self._checked(obs)
        out = obs.copy()
        q_source, jacobian = self._mount_map(obs[self.mount_qpos])
        out[self.mount_qpos] = q_source
        out[self.mount_qvel] = obs[self.mount_qvel] @ self.back.rot_world.T
        out[self.hinge_qvel] = np.linalg.solve(jacobian, obs[self.hinge_qvel])
        for start, count in self.point_blocks:
            block = obs[start : start + 3 * count].reshape(count, 3)
            out[start : start + 3 * count] = self.back.points(block).ravel()
        for at in self.quat_at:
            out[at : at + 4] = self.back.quats_wxyz(obs[at : at + 4])
        return out.astype(np.float32)

    def action_to_world(self, delta: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """The policy's residual ``delta`` (source frame) in the world, at the mount pose of the
        world observation ``obs`` it acted on.  The three hinges share one action scale
        (``adapt.rho_rotation_rad``), so their residual maps through the hinge Jacobian as
        angles do."""
        out = np.array(delta, dtype=np.float64, copy=True)
        idx = self.mount_translation_act
        out[idx] = self.motion.rot_world @ out[idx]
        hinges = self.mount_hinge_act
        out[hinges] = self.hinge_jacobian(obs) @ out[hinges]
        return out.astype(np.float32)


def source_frame(task: GraspTask, motion: RigidMotion | None) -> SourceFrame | None:
    """The frame ``task``'s scene is seen through when ``motion`` moved the source scene into it;
    None for an unmoved scene (no motion, or the identity)."""
    if motion is None or motion.is_identity:
        return None
    return SourceFrame(task, motion)


def through_frame(policy, frame: SourceFrame | None):
    """``policy`` acting through ``frame`` (None: as it is; a None policy stays the zero residual)."""
    if policy is None or frame is None:
        return policy
    return SourceFramePolicy(policy, frame)


class SourceFramePolicy:
    """``policy`` (with an SB3 ``predict``) acting through a :class:`SourceFrame`."""

    def __init__(self, policy, frame: SourceFrame) -> None:
        self.policy, self.frame = policy, frame

    def predict(self, obs, deterministic: bool = True):
        action, state = self.policy.predict(
            self.frame.observation_to_source(obs), deterministic=deterministic
        )
        return self.frame.action_to_world(action, obs), state


class SourceFrameEnv(gym.Wrapper):
    """A residual env seen through a :class:`SourceFrame` (to train a stored policy on in a
    moved scene)."""

    def __init__(self, env: gym.Env, frame: SourceFrame) -> None:
        super().__init__(env)
        self.frame = frame
        self._world_obs: np.ndarray | None = None  # what the next action acts on

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._world_obs = obs
        return self.frame.observation_to_source(obs), info

    def step(self, action):
        if self._world_obs is None:
            raise RuntimeError("SourceFrameEnv.step before reset")
        world_action = self.frame.action_to_world(action, self._world_obs)
        obs, reward, terminated, truncated, info = self.env.step(world_action)
        self._world_obs = obs
        return self.frame.observation_to_source(obs), reward, terminated, truncated, info
