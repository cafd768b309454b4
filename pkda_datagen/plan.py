"""Wrist Trajectory Planner (paper Method D).

After the grasp phase the hand is assumed to hold the object without relative
sliding, so the wrist follows the object:

    T_t = o_t . (T_grasp^-1 . o_grasp)^-1 = o_t . o_grasp^-1 . T_grasp

with every pose a world-frame rigid transform (4x4, ``a . b`` = apply ``b``
first, in ``a``'s frame) and ``.`` the matrix product.  This is the
composition we use: it is the paper's formula expanded, and it is the one that
keeps the wrist's pose *relative to the object* constant,
``o_t^-1 . T_t = o_grasp^-1 . T_grasp`` (the other order,
``T_grasp . o_grasp^-1 . o_t``, would apply the object's motion in the wrist
frame and is wrong for a world-frame ``o_t``).

- ``o_t``: the demonstration's object pose at control step ``t`` (the
  trajectory the object should follow); ``o_grasp`` and ``T_grasp``: the
  *simulated* object pose and wrist pose at the last RL step.
- Hand-over offset (ours; the paper is silent): the simulated object rarely
  sits exactly on the reference at the end of RL, and the formula would then
  jump the wrist by that offset at once.  The offset
  ``delta = o_ref(t_grasp)^-1 . o_grasp`` (in the object frame) enters as
  ``T_t = o_t . delta(u) . o_grasp^-1 . T_grasp`` with ``u = (t - t_grasp) / blend_s``
  clipped to [0, 1], so ``T`` equals ``T_grasp`` at the hand-over.  Its
  position is blended linearly from itself to zero over ``blend_s``.  Its
  rotation (``rotation_offset``) is either kept (``keep``): the
  object is then held with the orientation it has at the hand-over and turned
  by the reference's own world-frame rotation from there on (``R_t R_t'^T``
  between any two steps equals the reference's, which is what TSR's tilt and
  rotation features read); or slerped to the identity over ``blend_s``
  (``blend``: the paper's formula from ``blend_s`` on, which turns the wrist by
  the whole rotation offset in that time).  Measured on toothbrush_lift
  (Adroit, the 9 judged candidate policies of one 100k-step training): the
  grasp sits ~145 deg off the reference about the brush's long axis, and
  ``blend`` turned the hand by that much in 0.3 s and threw the brush (0 of 9
  transfer successes); with ``keep`` 5 of 9 are transfer successes.
  ``partial`` (ours) slerps it to ``partial_turn_fraction`` of the way to the
  identity over ``blend_s``: the object ends that share of the offset nearer the
  reference's orientation, turned at that share of ``blend``'s rate.
  ``slow_blend`` (ours) is ``blend`` over ``slow_blend_s`` (1 s) instead of
  ``blend_s``, position and rotation alike: the whole offset turned out at
  about a third of ``blend``'s rate, for a grasp that a 0.3 s turn throws but a
  slower one carries (knife_chop1, Adroit: held with ``keep`` 46 deg off the
  reference, dropped by ``blend``, held 15 deg off by ``slow_blend``).
  ``judged`` (the default): the full transfer plays every candidate policy
  with each of ``judged_modes`` (all four by default: ``partial`` since
  2026-12-24, which added the same verdicts on the validation 20 and one
  success on the TCDM-40, and a lower median Er; ``slow_blend`` since
  2026-12-25: a mode more can only raise a candidate's judged rank, so no
  success is lost, and on 12 captured Adroit trainings it lowered the returned
  episode's Er on five of them, by 31 deg on knife_chop1; ``docs/hold.md``) and keeps the better
  judged one, on a tie the smaller Er (:mod:`pkda_datagen.adapt.transfer`); a
  planner built with it keeps the offset.  Keeping alone is no better overall:
  on the first 17 TCDM tasks (Adroit, 40k + 60k steps) it gained eyeglasses and
  fryingpan a SR Follow but lost duck_inspect1 (13 transfer successes against
  14 blended) and hammer_use1 ended 122 deg off the reference instead of 30.
- Turn-rate limit (ours, ``max_turn_deg_s``; None: off): ``blend`` turns the
  rotation offset out over ``max(blend_s, angle / max_turn_deg_s)``, so a large
  offset is turned out at that constant angular rate instead of in ``blend_s``
  (145 deg in 0.3 s is 480 deg/s).  Held objects played with ``keep`` stay
  their whole offset off the reference, which is what Er reads.
- The wrist pose is the mount body frame: slides x, y, z then hinges x, y, z in
  a chain, ``R = Rx(a) Ry(b) Rz(c)`` (intrinsic "XYZ" Euler angles, as
  ``hands.py`` builds it and ``retarget.initial_guess`` solves it); the
  angles are unwrapped to the branch nearest the previous target.  The mount's
  position servos (PD, critically damped) track it; each control step aims at
  the pose at the *end* of its period (``lead_periods`` = 1), which offsets the
  servo's velocity lag.
- Wrist acceleration limit (ours, ``max_wrist_accel_m_s2``; None: off): the
  commanded wrist translation follows the planned one through
  :func:`accel_limited_step`, which starts from the wrist's commanded velocity
  at the hand-over and changes it by at most that acceleration, so the
  planner neither jerks the hand to the reference's speed at the hand-over nor
  throws a held object where the demonstration accelerates faster than a grip
  can carry; the lag it leaves is caught up without overshoot.
- Fingers hold the learned grasp: their targets stay at the last ones the policy
  applied, plus a squeeze (ours): each target is pushed further along its servo
  error by ``squeeze_gain`` (capped at ``squeeze_max_rad``, ramped in over
  ``squeeze_ramp_s``); see :mod:`pkda_datagen.adapt.transfer`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal, get_args

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from pkda_datagen.poses import euler_xyz_chain, euler_xyz_to_mat, mat_to_euler_xyz, mat_to_rotvec

if TYPE_CHECKING:  # imported where used: the manifest imports this module for its settings only
    from scipy.spatial.transform import Rotation


PlayedMode = Literal["keep", "partial", "blend", "slow_blend"]
DEFAULT_JUDGED_MODES: tuple[PlayedMode, ...] = ("keep", "partial", "blend", "slow_blend")


class PlannerSettings(BaseModel):
    """Settings of the Wrist Trajectory Planner (manifest ``plan:``)."""

    model_config = ConfigDict(extra="forbid")

    blend_s: float = Field(default=0.3, ge=0, le=60)
    slow_blend_s: float = Field(default=1.0, ge=0, le=60)
    rotation_offset: Literal[PlayedMode, "judged"] = "judged"
    partial_turn_fraction: float = Field(default=0.5, gt=0, lt=1)
    judged_modes: list[PlayedMode] = Field(
        default_factory=lambda: list(DEFAULT_JUDGED_MODES), min_length=1
    )
    lead_periods: float = Field(default=1.0, ge=0, le=100)
    squeeze_gain: float = Field(default=1.0, ge=0, le=100)
    squeeze_max_rad: float = Field(default=0.25, ge=0, le=6.3)
    squeeze_ramp_s: float = Field(default=0.1, ge=0, le=60)
    max_wrist_accel_m_s2: float | None = Field(default=None, gt=0, le=1e4)
    max_turn_deg_s: float | None = Field(default=None, gt=0, le=1e4)
    # The weight on the hinges' change per control step against the wrist's orientation error
    # when the mount's hinge targets are solved (:func:`tracked_mount_joints`; None: the exact
    # Euler angles).  Near the chain's singularity (the y hinge at +-90 deg) the exact angles of
    # two nearby wrist poses can lie far apart: a turned variant of airplane_fly1 commanded
    # Adroit's x hinge 0.62 rad in one 20 ms step there and the simulation diverged.
    mount_ik_damping: float | None = Field(default=0.1, gt=0, le=10)

    def in_mode(self, mode: str) -> PlannerSettings:
        """These settings with ``rotation_offset`` set to the played mode ``mode``.

        ``model_copy`` alone does not validate, and the planner reads any name it does not know as
        ``keep``; a mode from a stored grasp or a command line is checked here instead, and an
        unknown one is an error that lists the valid names."""
        played = get_args(PlayedMode)
        if mode not in played:
            raise ValueError(
                f"unknown planner mode {mode!r} (rotation_offset): valid modes are {', '.join(played)}"
            )
        return self.model_copy(update={"rotation_offset": mode})


def pose_matrix(pos: np.ndarray, rot: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rot
    T[:3, 3] = pos
    return T


def pose_inverse(T: np.ndarray) -> np.ndarray:
    R, p = T[:3, :3], T[:3, 3]
    return pose_matrix(-R.T @ p, R.T)


def quat_wxyz_to_rotation(quat_wxyz: np.ndarray) -> Rotation:
    q = np.asarray(quat_wxyz, dtype=float)
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(q[..., [1, 2, 3, 0]])


def object_pose_matrix(pos_world: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
    return pose_matrix(np.asarray(pos_world, float), quat_wxyz_to_rotation(quat_wxyz).as_matrix())


def mount_pose(q_mount: np.ndarray) -> np.ndarray:
    """World pose of the mount frame from its 6 joints (tx, ty, tz, rx, ry, rz): R = Rx Ry Rz."""
    q = np.asarray(q_mount, dtype=float)
    return pose_matrix(q[:3], euler_xyz_to_mat(q[3:6]))


def _nearest_branch(angles: np.ndarray, previous: np.ndarray) -> np.ndarray:
    return previous + (angles - previous + np.pi) % (2 * np.pi) - np.pi


def mount_joints(T: np.ndarray, previous: np.ndarray | None = None) -> np.ndarray:
    """The 6 mount joint values of world pose ``T``; hinge angles on the Euler branch nearest ``previous``."""
    e = mat_to_euler_xyz(T[:3, :3])
    if previous is None:
        return np.concatenate([T[:3, 3], e])
    prev = np.asarray(previous, dtype=float)[3:6]
    alt = np.array([e[0] + np.pi, np.pi - e[1], e[2] + np.pi])  # the same rotation
    options = [_nearest_branch(e, prev), _nearest_branch(alt, prev)]
    best = min(options, key=lambda a: float(np.sum((a - prev) ** 2)))
    return np.concatenate([T[:3, 3], best])


def tracked_mount_joints(
    T: np.ndarray, previous: np.ndarray, damping: float | None, iterations: int = 20
) -> np.ndarray:
    """The 6 mount joint values that track world pose ``T`` from the last targets ``previous``.

    ``damping`` None: :func:`mount_joints` (the exact Euler angles on the branch nearest
    ``previous``).  Otherwise the hinge angles minimise ``|orientation error|^2 + damping^2
    |angles - previous|^2`` (Gauss-Newton, from ``previous``): away from the chain's singularity
    that is the exact branch up to a lag of about ``damping^2`` of the step (1 % at 0.1), and near
    it, where the exact angles jump, the hinges move by at most about ``error / (2 damping)``
    and catch up on the next steps.  The translation is exact either way.
    """
    if damping is None:
        return mount_joints(T, previous)
    prev = np.asarray(previous, dtype=float)[3:6]
    target = np.asarray(T, dtype=float)[:3, :3]
    q = prev.copy()
    lam2 = float(damping) ** 2
    for _ in range(iterations):
        rot, J = euler_xyz_chain(q)
        error = mat_to_rotvec(target @ rot.T)
        step = np.linalg.solve(J.T @ J + lam2 * np.eye(3), J.T @ error - lam2 * (q - prev))
        q = q + step
        if float(np.max(np.abs(step))) < 1e-10:
            break
    return np.concatenate([np.asarray(T, dtype=float)[:3, 3], q])


def accel_limited_step(
    cmd: np.ndarray,
    vel: np.ndarray,
    target: np.ndarray,
    target_vel: np.ndarray,
    max_accel: float,
    dt: float,
) -> tuple[np.ndarray, np.ndarray]:
    """One control period of a position command chasing ``target`` with a bounded acceleration.

    ``cmd``/``vel``: the command and its velocity (units/s) of the last period; ``target`` and its
    velocity ``target_vel`` now.  The wanted velocity is the target's plus a catch-up term along
    the remaining error that never asks for more than can be braked within ``max_accel`` in whole
    control periods, so the command converges without overshoot (beyond a fraction of a
    millimetre of discretisation); the velocity then changes
    by at most ``max_accel * dt``.  Returns the new command and velocity.
    """
    error = target - cmd - target_vel * dt
    dist = float(np.linalg.norm(error))
    step = max_accel * dt * dt  # braking from speed n * a dt covers n (n + 1) / 2 such steps
    brake = max_accel * dt * (np.sqrt(0.25 + 2.0 * dist / step) - 0.5)
    catch_up = np.zeros_like(error) if dist < 1e-12 else error / dist * min(dist / dt, brake)
    change = target_vel + catch_up - vel
    limit = max_accel * dt
    norm = float(np.linalg.norm(change))
    if norm > limit:
        change *= limit / norm
    new_vel = vel + change
    return cmd + new_vel * dt, new_vel


@dataclass
class WristTrajectoryPlanner:
    """``T_t = o_t . delta(t) . o_grasp^-1 . T_grasp`` (see the module docstring).

    ``ref_pos_world (S, 3)``/``ref_quat_wxyz (S, 4)``: the demonstration's
    object pose at the control steps; ``grasp_step``: the hand-over step.
    """

    ref_pos_world: np.ndarray
    ref_quat_wxyz: np.ndarray
    control_rate_hz: float
    grasp_step: int
    wrist_grasp: np.ndarray  # T_grasp (4x4)
    object_grasp: np.ndarray  # o_grasp (4x4), simulated
    settings: PlannerSettings
    offset_angle_deg: float = field(init=False)  # the hand-over's rotation offset, degrees

    def __post_init__(self) -> None:
        g = self.grasp_step
        self._relative = pose_inverse(self.object_grasp) @ self.wrist_grasp  # o_grasp^-1 . T_grasp
        offset = (
            pose_inverse(object_pose_matrix(self.ref_pos_world[g], self.ref_quat_wxyz[g]))
            @ self.object_grasp
        )
        self._offset_pos = offset[:3, 3].copy()
        from scipy.spatial.transform import Rotation, Slerp

        offset_rotation = Rotation.from_matrix(offset[:3, :3])
        self._offset_slerp = Slerp(
            [0.0, 1.0], Rotation.concatenate([offset_rotation, Rotation.identity()])
        )
        self.offset_angle_deg = float(np.degrees(offset_rotation.magnitude()))

    def turned_fraction(self) -> float:
        """The share of the rotation offset the mode turns out: 0 (``keep``),
        ``partial_turn_fraction`` (``partial``) or 1 (``blend``, ``slow_blend``)."""
        mode = self.settings.rotation_offset
        if mode in ("blend", "slow_blend"):
            return 1.0
        return self.settings.partial_turn_fraction if mode == "partial" else 0.0

    def offset_blend_s(self) -> float:
        """How long the mode takes to blend the position offset out: ``slow_blend_s`` for
        ``slow_blend``, else ``blend_s``."""
        s = self.settings
        return s.slow_blend_s if s.rotation_offset == "slow_blend" else s.blend_s

    def turn_s(self) -> float:
        """How long the mode takes to turn its share of the rotation offset out:
        :meth:`offset_blend_s`, or longer where that would turn faster than ``max_turn_deg_s``."""
        rate = self.settings.max_turn_deg_s
        slowest = 0.0 if rate is None else self.turned_fraction() * self.offset_angle_deg / rate
        return max(self.offset_blend_s(), slowest)

    def _reference(self, t_steps: float) -> np.ndarray:
        S = self.ref_pos_world.shape[0]
        x = float(np.clip(t_steps, 0, S - 1))
        i = min(int(np.floor(x)), S - 2) if S > 1 else 0
        u = x - i if S > 1 else 0.0
        j = min(i + 1, S - 1)
        pos = (1 - u) * self.ref_pos_world[i] + u * self.ref_pos_world[j]
        rots = quat_wxyz_to_rotation(np.stack([self.ref_quat_wxyz[i], self.ref_quat_wxyz[j]]))
        from scipy.spatial.transform import Slerp

        rot = Slerp([0.0, 1.0], rots)([u]).as_matrix()[0]
        return pose_matrix(pos, rot)

    def offset(self, t_steps: float) -> np.ndarray:
        u = self._progress(t_steps, self.offset_blend_s())
        rotation_u = self.turned_fraction() * self._progress(t_steps, self.turn_s())
        return pose_matrix(
            (1 - u) * self._offset_pos, self._offset_slerp([rotation_u]).as_matrix()[0]
        )

    def _progress(self, t_steps: float, duration_s: float) -> float:
        """Share of a blend of ``duration_s`` done at ``t_steps`` (0 at the hand-over, then 1)."""
        steps = duration_s * self.control_rate_hz
        if steps <= 0:
            return 1.0
        return float(np.clip((t_steps - self.grasp_step) / steps, 0.0, 1.0))

    def wrist_pose(self, t_steps: float) -> np.ndarray:
        """Planned wrist (mount) pose at (fractional) control step ``t_steps``."""
        return self._reference(t_steps) @ self.offset(t_steps) @ self._relative

    def mount_targets(self, step: int, previous: np.ndarray) -> np.ndarray:
        """Mount joint targets for control step ``step`` (pose at ``step + lead_periods``)."""
        return tracked_mount_joints(
            self.wrist_pose(step + self.settings.lead_periods),
            previous,
            self.settings.mount_ik_damping,
        )
