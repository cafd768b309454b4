"""The residual grasp environment of ContactAdapt (paper Method C, A.4).

An episode starts at the pre-grasp state of the primary trajectory (restored
exactly with ``mj_setState``) and at control step ``t`` applies
``A_primary[t] + scale * delta_a_t`` with the policy's ``delta_a_t`` in
[-1, 1]^nu, clipped to the actuators' control ranges.

**Action space rescaling.**  Finger actuators: ``scale`` is half their control
range, so the residual can reach the full range of motion from any primary
target.  Wrist (mount) actuators with rescaling on: ``scale = rho`` (translation
``rho_translation_m``, rotation ``rho_rotation_rad``), i.e. the wrist target
stays in the neighbourhood N(A_primary[t], rho), which at the first step is
N(q_pre, rho) around the pre-grasp wrist; the neighbourhood travels with the
primary wrist trajectory so the primary lift is kept (our reading: a
neighbourhood fixed at q_pre would forbid the 0.1 m lift to o_target for any
rho < 0.1 m).  Rescaling off (the Table 5 ablation): wrist ``scale`` is half the
mount's control range (+-1.5 m, +-2 pi rad), the global workspace.

**Observation** (A.4), in this order: hand joint positions (D) and velocities
(D, times 0.1), grasp points in world (K x 3, at the current object pose),
fingertips (K x 3), object pose (pos 3, quat wxyz 4), target pose (3 + 4),
fingertip-to-grasp-point distances E_pos (K), geodesic rotation deviation to
the target D_ori (1), normalised time in [0, 1] (1).  Derived quantities are
those of the current state (:func:`~pkda_datagen.rollout.step_control` leaves it forwarded),
so the env and the full-episode rollout see identical observations.

**Horizon**: from the pre-grasp step until ``RLConfig.end_step`` (target frame
plus ``horizon_margin_s``).  An episode terminates early only when the
simulation diverges (reward 0 for that step).

**Training the carry** (ours, ``adapt.carry_s`` > 0): the episode runs on past ``end_step`` for
``carry_s`` of the demonstration (:attr:`GraspTask.carry_end_step`).  There the wrist is the Wrist
Trajectory Planner's, built at ``end_step`` exactly as the whole episode's controller builds it
(:class:`~pkda_datagen.adapt.carry.WristCarry`), the policy's action moves the fingers only, and
r_lift and the observation aim at the demonstration's object pose of the current step, so PPO is
rewarded for a grip that survives the carry the judge will play.  Measurements: ``docs/hold.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import mujoco
import numpy as np

from pkda_datagen.adapt.carry import WristCarry
from pkda_datagen.adapt.configure import STATE_SPEC, RLConfig
from pkda_datagen.adapt.reward import (
    RewardState,
    RewardTerms,
    RewardWeights,
    action_change_reward,
    unified_reward,
)
from pkda_datagen.adapt.settings import AdaptSettings
from pkda_datagen.adapt.velocity_filter import JointVelocityFilter
from pkda_datagen.contacts import grip, hand_and_table_contact
from pkda_datagen.metrics import held_from_contacts
from pkda_datagen.plan import PlannerSettings
from pkda_datagen.poses import object_to_world, quat_geodesic_rad
from pkda_datagen.rollout import step_control, substeps_for
from pkda_datagen.scene import Scene, SimSettings

# how far past phi the distance query looks, so that a pair just beyond phi reads its own distance
_DISTANCE_QUERY_MARGIN_M = 0.001


def bounding_sphere_gaps(
    model: mujoco.MjModel, data: mujoco.MjData, geom: int, object_geoms: np.ndarray
) -> np.ndarray:
    """The gap (m) between ``geom``'s bounding sphere and each object geom's, in this state: a
    lower bound on their surfaces' distance, so a pair whose gap exceeds a distance is farther."""
    xpos, rbound = data.geom_xpos, model.geom_rbound
    return (
        np.linalg.norm(xpos[object_geoms] - xpos[geom], axis=1)
        - rbound[object_geoms]
        - rbound[geom]
    )


def distal_contacts(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    tip_geoms: list[np.ndarray],
    object_geoms: np.ndarray,
    phi_m: float,
) -> np.ndarray:
    """Whether each distal phalanx is within ``phi_m`` of the object (K,) bool.

    A bounding-sphere test skips far pairs; the rest use ``mj_geomDistance``
    (signed: penetration is negative).  It returns ``distmax`` itself for a pair
    farther apart than ``distmax``, so it is asked with a bound above ``phi_m`` and
    the distance compared with ``phi_m``: asked with ``distmax = phi_m`` every pair
    passing the bounding-sphere test would compare equal and count, fingertips up to
    3 cm from the object included (``docs/hold.md``, "Within phi").
    """
    distmax = phi_m + _DISTANCE_QUERY_MARGIN_M
    out = np.zeros(len(tip_geoms), dtype=bool)
    for k, geoms in enumerate(tip_geoms):
        for g1 in geoms:
            gap = bounding_sphere_gaps(model, data, g1, object_geoms)
            for g2 in object_geoms[gap <= phi_m]:
                if mujoco.mj_geomDistance(model, data, int(g1), int(g2), distmax, None) <= phi_m:
                    out[k] = True
                    break
            if out[k]:
                break
    return out


@dataclass
class GraspTask:
    """Everything one task's env needs (picklable: goes to the SubprocVecEnv workers).

    ``a_primary (S, nu)`` in scene actuator order; ``q_fingers_target (S, F)`` the
    retargeted finger joints at the control rate; ``action_scale (nu,)``.
    """

    scene: Scene
    config: RLConfig
    a_primary: np.ndarray
    q_fingers_target: np.ndarray
    finger_qpos_adr: np.ndarray
    action_scale: np.ndarray
    ctrl_low: np.ndarray
    ctrl_high: np.ndarray
    tip_geoms: list[np.ndarray]
    object_geoms: np.ndarray
    object_start_z: float
    weights: RewardWeights
    phi_m: float
    target_tolerance_m: float
    control_rate_hz: float
    sim: SimSettings
    lift_target: str = "fixed"
    plan: PlannerSettings | None = None  # the planner of the carry window (carry_steps > 0)
    carry_steps: int = 0
    observe_grip: bool = False  # adapt.observe_grip: object velocity and distal contacts observed
    start_noise_m: float = 0.0  # adapt.start_noise_m: training starts' wrist slide noise
    observe_joint_velocities: bool = True  # adapt.observe_joint_velocities (off: zeros)
    joint_velocity_filter_s: float = 0.0  # adapt.joint_velocity_filter_s (0: unfiltered)

    @classmethod
    def build(
        cls,
        scene: Scene,
        config: RLConfig,
        a_primary: np.ndarray,
        q_control: np.ndarray,
        q_joint_names: list[str],
        settings: AdaptSettings,
        control_rate_hz: float,
        sim: SimSettings,
        object_start_z: float,
        plan: PlannerSettings | None = None,
    ) -> "GraspTask":
        """The task of one entry; ``plan`` (the entry's planner) is needed when ``settings.carry_s``
        trains the carry."""
        carry_steps = int(round(settings.carry_s * control_rate_hz))
        if carry_steps and plan is None:
            raise ValueError(
                f"field 'adapt.carry_s': {settings.carry_s} s trains the carry with the Wrist "
                "Trajectory Planner, but no planner settings were given to GraspTask.build"
            )
        model = scene.model
        mount = scene.hand.mount_joints
        finger_joints = [n for n in scene.joint_names if n not in mount]
        col = {n: i for i, n in enumerate(q_joint_names)}
        q_fingers_target = q_control[:, [col[n] for n in finger_joints]]
        finger_qpos_adr = np.array([model.jnt_qposadr[model.joint(n).id] for n in finger_joints])
        low, high = model.actuator_ctrlrange[:, 0].copy(), model.actuator_ctrlrange[:, 1].copy()
        limited = model.actuator_ctrllimited.astype(bool)
        low[~limited], high[~limited] = -np.inf, np.inf
        scale = np.zeros(model.nu)
        for a in range(model.nu):
            joint = (
                model.joint(model.actuator_trnid[a, 0]).name
                if model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT
                else ""
            )
            half = 0.5 * (high[a] - low[a]) if limited[a] else 1.0
            if joint in mount:
                translation = mount.index(joint) < 3
                if settings.rescale:
                    scale[a] = (
                        settings.rho_translation_m if translation else settings.rho_rotation_rad
                    )
                else:
                    scale[a] = half
            else:
                scale[a] = half
        tip_geoms = [
            np.array(
                sorted(g for g in geoms if model.geom_contype[g] or model.geom_conaffinity[g]), int
            )
            for geoms in scene.tip_body_geoms
        ]
        return cls(
            scene=scene,
            config=config,
            a_primary=a_primary,
            q_fingers_target=q_fingers_target,
            finger_qpos_adr=finger_qpos_adr,
            action_scale=scale,
            ctrl_low=low,
            ctrl_high=high,
            tip_geoms=tip_geoms,
            object_geoms=np.array(sorted(scene.object_geoms), int),
            object_start_z=float(object_start_z),
            weights=RewardWeights(
                alpha=settings.alpha,
                beta_con=settings.beta_con,
                beta_sim=settings.beta_sim,
                contact_tolerance_m=settings.contact_tolerance_m,
                lift_switch_height_m=settings.lift_switch_height_m,
                grip_margin=settings.grip_margin_weight,
                orientation=settings.orientation_weight,
                orientation_stage=settings.orientation_stage,
                action_change=settings.action_change_weight,
            ),
            phi_m=settings.contact_distance_m,
            target_tolerance_m=settings.target_tolerance_m,
            control_rate_hz=control_rate_hz,
            sim=sim,
            lift_target=settings.lift_target,
            plan=plan,
            carry_steps=carry_steps,
            observe_grip=settings.observe_grip,
            start_noise_m=settings.start_noise_m,
            observe_joint_velocities=settings.observe_joint_velocities,
            joint_velocity_filter_s=settings.joint_velocity_filter_s,
        )

    # ---------------------------------------------------------------- pieces
    @property
    def num_actuators(self) -> int:
        return int(self.a_primary.shape[1])

    @property
    def pregrasp_step(self) -> int:
        """The control step the residual policy starts at (a grasp task always has one: see ``build``)."""
        step = self.config.pregrasp_step
        if step is None:
            raise ValueError(
                "a grasp task needs a pre-grasp state (RLConfig.pregrasp_step is None)"
            )
        return int(step)

    @property
    def carry_end_step(self) -> int:
        """The end of the ContactAdapt episode: ``end_step``, plus the carry window when the carry
        is trained (capped at the end of the demonstration)."""
        end = int(self.config.end_step)
        if self.carry_steps <= 0:
            return end
        return max(end, min(int(self.a_primary.shape[0]), end + self.carry_steps))

    def in_carry(self, s: int) -> bool:
        """Whether control step ``s`` is in the trained carry window (the planner moves the wrist)."""
        return self.carry_steps > 0 and self.config.end_step <= s < self.carry_end_step

    def primary_at(self, s: int) -> np.ndarray:
        return self.a_primary[min(s, self.a_primary.shape[0] - 1)]

    def compose_ctrl(self, s: int, delta: np.ndarray) -> np.ndarray:
        """``clip(A_primary[s] + scale * delta)``, ``delta`` clipped to [-1, 1]."""
        delta = np.clip(np.asarray(delta, dtype=float), -1.0, 1.0)
        return np.clip(
            self.primary_at(s) + self.action_scale * delta, self.ctrl_low, self.ctrl_high
        )

    def object_pose(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        oq = self.scene.object_qpos_adr
        return data.qpos[oq : oq + 3].copy(), data.qpos[oq + 3 : oq + 7].copy()

    def tips_and_points(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        pos, quat = self.object_pose(data)
        tips = data.site_xpos[self.scene.tip_site_ids].copy()
        return tips, object_to_world(self.config.grasp_points_obj, pos, quat)

    def lift_target_at(self, s: int) -> tuple[np.ndarray, np.ndarray]:
        """The object pose r_lift and the observation aim at in control step ``s``.

        ``adapt.lift_target`` ``fixed`` (the paper): o_target throughout.  ``reference``
        (ours): o_target up to the target step, then the demonstration's object pose at
        ``s``, so the part of the episode after the target (``horizon_margin_s``) rewards
        carrying the object along the demonstration, which the Wrist Trajectory Planner
        asks of the grasp next, instead of holding it still at o_target.  The trained carry window
        (from ``end_step`` on) always aims at the demonstration's pose: the planner carries the object
        along it there.
        """
        cfg = self.config
        reference = self.lift_target == "reference" and s > cfg.target_step
        if reference or (self.carry_steps > 0 and s >= cfg.end_step):
            ref = cfg.primary
            k = min(s, ref.ref_object_pos_world.shape[0] - 1)
            return ref.ref_object_pos_world[k], ref.ref_object_quat_wxyz[k]
        return cfg.target_pos_world, cfg.target_quat_wxyz

    def velocity_filter(self) -> JointVelocityFilter:
        """A new filter of the observed joint velocities (``joint_velocity_filter_s``), one per
        episode: the training env and the whole episode's controller each keep theirs."""
        return JointVelocityFilter(self.joint_velocity_filter_s, self.control_rate_hz)

    def observe(
        self, data: mujoco.MjData, s: int, velocity_filter: JointVelocityFilter | None = None
    ) -> np.ndarray:
        """The paper's observation S_t: joint state, grasp points and fingertips (world), object
        and target pose, fingertip-to-grasp-point distances, the object's angle to the target and
        the normalised time.  With ``observe_grip`` (ours) it also carries the object's velocity
        (free-joint qvel x 0.1: linear in the world frame, angular in the object's) and each
        distal phalanx's contact flag, the two things a slip shows in first.  Without
        ``observe_joint_velocities`` (ours) the joint velocities are zeros, in the same place;
        ``velocity_filter`` (ours, ``joint_velocity_filter_s``) low-pass filters them, once per
        call: call it once per control step of an episode."""
        scene = self.scene
        tips, points = self.tips_and_points(data)
        pos, quat = self.object_pose(data)
        target_pos, target_quat = self.lift_target_at(s)
        t_norm = (s - self.pregrasp_step) / max(1, self.carry_end_step - self.pregrasp_step)
        velocity = data.qvel[scene.hand_dof_adr]
        if velocity_filter is not None:
            velocity = velocity_filter(velocity)
        velocity = 0.1 * velocity
        parts = [
            data.qpos[scene.hand_qpos_adr],
            velocity if self.observe_joint_velocities else np.zeros_like(velocity),
            points.ravel(),
            tips.ravel(),
            pos,
            quat,
            target_pos,
            target_quat,
            np.linalg.norm(tips - points, axis=1),
            [float(quat_geodesic_rad(quat, target_quat))],
            [np.clip(t_norm, 0.0, 1.0)],
        ]
        if self.observe_grip:
            dof = scene.object_dof_adr
            parts.append(0.1 * data.qvel[dof : dof + 6])
            parts.append(
                distal_contacts(
                    scene.model, data, self.tip_geoms, self.object_geoms, self.phi_m
                ).astype(float)
            )
        return np.concatenate(parts).astype(np.float32)

    def reward_state(self, data: mujoco.MjData, s: int) -> RewardState:
        cfg = self.config
        tips, points = self.tips_and_points(data)
        pos, quat = self.object_pose(data)
        sel = cfg.grasp_finger_index
        target_pos, target_quat = self.lift_target_at(s)
        return RewardState(
            tip_to_grasp_m=np.linalg.norm(tips[sel] - points[sel], axis=1),
            distal_contact=distal_contacts(
                self.scene.model, data, self.tip_geoms, self.object_geoms, self.phi_m
            ),
            thumb_index=cfg.thumb_index,
            q_fingers=data.qpos[self.finger_qpos_adr].copy(),
            q_fingers_target=self.q_fingers_target[min(s, self.q_fingers_target.shape[0] - 1)],
            height_m=float(pos[2] - self.object_start_z),
            object_pos_world=pos,
            object_quat_wxyz=quat,
            target_pos_world=target_pos,
            target_quat_wxyz=target_quat,
            friction_use=self.friction_use(data) if self.weights.grip_margin > 0 else float("nan"),
            reference_quat_wxyz=self.reference_quat_at(s) if self.weights.orientation > 0 else None,
        )

    def reference_quat_at(self, s: int) -> np.ndarray:
        """The demonstration's object orientation at control step ``s`` (r_orient's reference)."""
        ref = self.config.primary.ref_object_quat_wxyz
        return ref[min(s, ref.shape[0] - 1)]

    def friction_use(self, data: mujoco.MjData) -> float:
        """The grip's friction use in this state (:func:`~pkda_datagen.contacts.grip`)."""
        thumb = self.scene.tip_body_geoms[self.config.thumb_index]
        return grip(self.scene, data, thumb).friction_use

    def held(self, data: mujoco.MjData) -> bool:
        """The judge's "held" (:func:`~pkda_datagen.metrics.held_from_contacts`) in this state."""
        return bool(held_from_contacts(*hand_and_table_contact(self.scene, data)))

    def target_distance(self, data: mujoco.MjData) -> float:
        pos, _ = self.object_pose(data)
        return float(np.linalg.norm(pos - self.config.target_pos_world))

    def restore(self, data: mujoco.MjData) -> None:
        mujoco.mj_setState(self.scene.model, data, self.config.pregrasp_state, STATE_SPEC)
        mujoco.mj_forward(self.scene.model, data)


class ResidualGraspEnv(gym.Env):
    """Gymnasium env of one task's grasp phase (and trained carry); ``info`` carries ce, ht, held,
    target_m, reached, and ``carry`` (the step was in the carry window).

    ``noisy_starts``: a training env; each episode then starts with the wrist mount's slides moved
    by ``task.start_noise_m`` (``adapt.start_noise_m``, drawn from the env's seeded generator).
    A candidate is judged in an env without it, from the pre-grasp state itself."""

    metadata = {"render_modes": []}

    def __init__(self, task: GraspTask, noisy_starts: bool = False) -> None:
        if task.config.pregrasp_step is None or task.config.pregrasp_state is None:
            raise ValueError(
                "ResidualGraspEnv needs a pre-grasp state (RLConfig.pregrasp_step is None)"
            )
        self.task = task
        self.model = task.scene.model
        self.data = mujoco.MjData(self.model)
        self.substeps = substeps_for(task.scene, task.control_rate_hz)
        nu = task.num_actuators
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(nu,), dtype=np.float32)
        task.restore(self.data)
        obs = task.observe(self.data, task.pregrasp_step)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=obs.shape, dtype=np.float32)
        self.s = task.pregrasp_step
        self.d_closest = 0.0
        self.start_noise_m = task.start_noise_m if noisy_starts else 0.0
        model = task.scene.model
        self.slide_qpos = np.array(
            [model.jnt_qposadr[model.joint(n).id] for n in task.scene.hand.mount_joints[:3]]
        )
        self._reset_episode_memory()

    def _reset_episode_memory(self) -> None:
        """What a step remembers of the steps before it: the last action (r_smooth) and the carry."""
        self.previous_action = np.zeros(self.task.num_actuators)  # r_smooth's a_t-1
        self.velocity_filter = self.task.velocity_filter()
        self.carry: WristCarry | None = None
        self.last_ctrl: np.ndarray | None = None
        self.ctrl_before_last: np.ndarray | None = None

    def _ctrl(self, action) -> np.ndarray:
        """The controls of the current step: A_primary + residual, or the carry's (fingers only)."""
        task = self.task
        if not task.in_carry(self.s):
            return task.compose_ctrl(self.s, action)
        if self.carry is None:
            plan = task.plan
            if plan is None or self.last_ctrl is None:  # GraspTask.build checks the plan
                raise RuntimeError("the carry window starts without a planner or a grasp phase")
            ref = task.config.primary
            self.carry = WristCarry(
                task,
                plan,
                ref.ref_object_pos_world,
                ref.ref_object_quat_wxyz,
                self.s,
                self.data,
                self.last_ctrl,
                self.ctrl_before_last,
            )
        return self.carry.ctrl(self.s, np.asarray(action, float))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        task = self.task
        task.restore(self.data)
        if self.start_noise_m > 0:
            self.data.qpos[self.slide_qpos] += self.np_random.normal(0.0, self.start_noise_m, 3)
            mujoco.mj_forward(self.model, self.data)
        self.s = task.pregrasp_step
        self.d_closest = float(np.sum(task.reward_state(self.data, self.s).tip_to_grasp_m))
        self._reset_episode_memory()
        return task.observe(self.data, self.s, self.velocity_filter), {}

    def step(self, action):
        task = self.task
        carrying = task.in_carry(self.s)
        ctrl = self._ctrl(action)
        self.ctrl_before_last, self.last_ctrl = self.last_ctrl, ctrl
        diverged = step_control(self.model, self.data, ctrl, self.substeps, task.sim) is not None
        self.s += 1
        truncated = self.s >= task.carry_end_step
        if diverged:
            info = {
                "ce": False,
                "ht": False,
                "held": False,
                "target_m": np.inf,
                "reached": False,
                "diverged": True,
                "carry": carrying,
                "ctrl": ctrl,
            }
            return np.zeros(self.observation_space.shape, np.float32), 0.0, True, False, info
        terms: RewardTerms = unified_reward(
            task.reward_state(self.data, self.s), self.d_closest, task.weights
        )
        self.d_closest = terms.d_closest_m
        reward = terms.total
        if task.weights.action_change:
            action = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
            reward += task.weights.action_change * action_change_reward(
                action, self.previous_action
            )
            self.previous_action = action
        held = task.held(self.data)
        target_m = task.target_distance(self.data)
        info = {
            "ce": terms.ce,
            "ht": terms.ht,
            "held": held,
            "target_m": target_m,
            "reached": bool(held and terms.ht and target_m <= task.target_tolerance_m),
            "diverged": False,
            "carry": carrying,
            "ctrl": ctrl,
            "terms": terms,
        }
        return (
            task.observe(self.data, self.s, self.velocity_filter),
            float(reward),
            False,
            truncated,
            info,
        )
