"""Settings of the ContactAdapt Optimizer (manifest ``adapt:``).

Paper values (Method C, A.3, A.4): thumb-guided pre-grasp at the "nearest"
triggering moment, action space rescaling on, contact tolerance eps = 0.06 m,
distal contact distance phi = 0.002 m, lift switch height 0.02 m, reward
weights alpha = (10, 10, 20), PPO with an MLP, batch 64, gamma 0.995, clip 0.3,
target tolerance 0.05 m (SR Grasp's), o_target at 0.1 m deviation (that one is
``metrics.target_deviation_m``).

Ours (the paper is silent), each explained where it is used:

- ``beta_con`` 1.0, ``beta_sim`` 1.0 (:mod:`pkda_datagen.adapt.reward`): one
  distal contact is worth as much as a perfect posture match; with alpha_2 = 10
  a full five-finger contact gives 50 + 10 per step, below the lift stage's
  20 x (15 - penalties) once the object is up, so the hierarchy holds.
- ``rho_translation_m`` 0.04, ``rho_rotation_rad`` 0.2: the wrist neighbourhood
  N(q_pre, rho) of the action space rescaling (:mod:`pkda_datagen.adapt.env`).
- ``horizon_margin_s`` 0.5: the RL episode runs from the pre-grasp to the
  target frame plus this margin, so the policy has to *hold* the object at the
  target for a moment (SR Grasp asks for a 0.2 s hold).
- ``lift_target`` ``fixed`` (the paper's o_target) or ``reference``: after the
  target step r_lift aims at the demonstration's object pose of the current
  step, so the margin trains carrying (:meth:`GraspTask.lift_target_at`).
- ``grip_margin_weight`` 0 (off, the paper's reward): the weight of r_margin, the unused share of
  the contacts' friction in the lift stage (:mod:`pkda_datagen.adapt.reward`).
- ``orientation_weight`` 0 (off, the paper's reward): the weight of r_orient, the object's angle to
  the demonstration's at every step, as a share of 180 deg (:mod:`pkda_datagen.adapt.reward`);
  ``orientation_stage`` ``every_stage`` or ``before_lift`` (only where eq. 12 does not charge
  orientation: the object not yet held and lifted).
- ``action_change_weight`` 0 (off, the paper's reward): the weight of r_smooth, minus the mean
  absolute change of the residual action per step (:mod:`pkda_datagen.adapt.reward`).
- ``carry_s`` 0 (off): the ContactAdapt episode runs on past ``end_step`` for this long, the
  Wrist Trajectory Planner moving the wrist and the policy the fingers, and the judged whole
  episode applies the policy's finger residual over the same window, so PPO trains the grip the
  carry needs (:mod:`pkda_datagen.adapt.carry`, ``docs/hold.md``).
- ``observe_grip`` off (the paper's observation S_t): on, the observation also carries the object's
  velocity (its free joint's 6 velocities, scaled by 0.1 as the hand's are) and each distal
  phalanx's contact flag, so the residual policy can see a slip while it happens instead of
  inferring it from one pose (:meth:`GraspTask.observe`, ``docs/hold.md``).
- ``observation_scaling`` ``none`` (the paper's raw S_t) or ``primary``: the policy standardises
  each observed value by its mean and spread over the primary trajectory's grasp phase, the
  spread floored at ``observation_std_floor`` and the result clipped to ``+-observation_clip``
  (:mod:`pkda_datagen.adapt.standardize`, ``docs/hold.md``).
- ``log_std_init`` -1.6 (std 0.2 of the normalised action) and a zeroed last
  layer of the action net: the first rollouts reproduce the primary trajectory.
- ``touch_hold_s`` 0.2 (SR Grasp's ``metrics.grasp_hold_s``) and
  ``handover_stable_s`` 0.1: which trained policy is kept and where the
  planner takes over (:mod:`pkda_datagen.adapt.train`, ``evaluate`` and
  ``handover_step``).
- ``judge_whole_episode`` on: candidate policies are ranked by their whole
  episode (approach, policy, Wrist Trajectory Planner), judged with the
  paper's metrics, and training stops at the first transfer success that also
  follows the reference (SR Follow; :mod:`pkda_datagen.adapt.train`); off: by
  the grasp phase alone.
- Budget: ``max_env_steps`` and ``max_train_seconds`` per task; evaluation
  every ``eval_every_rollouts`` PPO rollouts; ``n_envs`` None = all cores.
  ``extra_env_steps`` / ``extra_train_seconds`` (0 = off): training goes on past
  that budget by up to these amounts while no candidate is a (judged) transfer
  success yet, so the extra time goes only to the tasks still failing; a
  success found on the extra time ends training at once.  Measurements:
  ``docs/contactadapt.md``.
  ``extra_budget``: ``continue`` trains the same PPO learner on; ``restart``
  spends the extra budget on a fresh learner (zero residual, seed
  ``seed + restart_seed_offset``), keeping the best evaluation of both.
  ``extra_rounds`` (ours): how many times the extra budget is granted to a
  task still failing; with ``restart`` each round is a fresh learner (seed
  ``seed + k * restart_seed_offset`` in round k), with ``continue`` the same
  learner trains on.  The first rounds are unchanged by more of them, so a
  task that succeeds with fewer rounds succeeds the same way with more.
  ``stop_max_er_deg`` (ours; None, off: the first success ends training): a judged success whose
  Er (the paper's mean orientation error, :class:`~pkda_datagen.records.Verdict`) is larger ends
  training only when the step budget does; the learner trains on within the budget it has (never
  an extra one: that is for tasks still failing) and the success with the smallest Er is kept.  A
  success played with the planner's ``keep`` stays its whole hand-over offset off the reference,
  and such episodes carry most of the mean Er (``docs/hold.md``).
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from pkda_datagen.adapt.reward import OrientationStage
from pkda_datagen.bounded import LayerWidth, RewardWeight


class AdaptSettings(BaseModel):
    model_config = ConfigDict(extra="forbid")

    guiding_finger: Literal["thumb", "index", "middle"] = "thumb"
    trigger: Literal["nearest", "distance"] = "nearest"
    trigger_distance_m: float = Field(default=0.05, gt=0, le=10)
    rescale: bool = True
    rho_translation_m: float = Field(default=0.04, gt=0, le=10)
    rho_rotation_rad: float = Field(default=0.2, gt=0, le=6.3)
    contact_tolerance_m: float = Field(default=0.06, gt=0, le=10)  # epsilon (CE)
    contact_distance_m: float = Field(default=0.002, ge=0, le=1)  # phi (distal phalanx contact)
    lift_switch_height_m: float = Field(default=0.02, gt=0, le=10)
    alpha: tuple[RewardWeight, RewardWeight, RewardWeight] = (10.0, 10.0, 20.0)
    beta_con: float = Field(default=1.0, ge=0, le=1e4)
    beta_sim: float = Field(default=1.0, ge=0, le=1e4)
    grip_margin_weight: float = Field(default=0.0, ge=0, le=1e4)  # ours, see adapt.reward
    orientation_weight: float = Field(default=0.0, ge=0, le=1e4)  # ours, see adapt.reward
    orientation_stage: OrientationStage = "every_stage"  # ours, see above
    action_change_weight: float = Field(default=0.0, ge=0, le=1e4)  # ours, see adapt.reward
    # ours, on by default (the paper's S_t): off, the hand's joint velocities are observed as zeros
    # (the layout kept), so the residual cannot react to the jumps a finger's impact makes
    observe_joint_velocities: bool = True
    # ours, off by default (0): the observed joint velocities are low-pass filtered with this time
    # constant (adapt.velocity_filter), so a finger's impact does not jump the residual's input
    joint_velocity_filter_s: float = Field(default=0.0, ge=0, le=1.0)
    target_tolerance_m: float = Field(default=0.05, gt=0, le=10)
    horizon_margin_s: float = Field(default=0.5, ge=0, le=60)
    lift_target: Literal["fixed", "reference"] = "fixed"  # see GraspTask.lift_target_at
    carry_s: float = Field(default=0.0, ge=0, le=60)  # trained carry window, see adapt.carry
    observe_grip: bool = False  # ours: object velocity and distal contacts in the observation
    # ours, off by default (0): each training episode starts from the pre-grasp state with the wrist
    # mount's slides moved by N(0, start_noise_m) each, so that PPO learns to correct a disturbed
    # start; candidates are still judged from the pre-grasp state itself (docs/variants.md)
    start_noise_m: float = Field(default=0.0, ge=0, le=0.05)
    touch_hold_s: float = Field(default=0.2, ge=0, le=60)
    handover_stable_s: float = Field(default=0.1, ge=0, le=60)
    # trainer (A.4)
    max_env_steps: int = Field(default=150_000, ge=0, le=10**9)
    max_train_seconds: float = Field(default=480.0, gt=0, le=7 * 86_400)
    extra_env_steps: int = Field(default=0, ge=0, le=10**9)  # only while nothing transfers yet
    extra_train_seconds: float = Field(default=0.0, ge=0, le=7 * 86_400)
    extra_budget: Literal["continue", "restart"] = "continue"
    extra_rounds: int = Field(default=1, ge=1, le=100)  # ours, see the module docstring
    restart_seed_offset: int = Field(default=1000, ge=1, le=2**31 - 1)
    # ours: a judged success farther off the reference's orientation than this (its Er) does not end
    # training (None: any success does); see the module docstring
    stop_max_er_deg: float | None = Field(default=None, gt=0, le=180)
    n_envs: int | None = Field(default=None, ge=1, le=1024)
    n_steps: int = Field(default=256, ge=8, le=10**6)  # per env and PPO rollout
    batch_size: int = Field(default=64, ge=2, le=10**6)
    n_epochs: int = Field(default=5, ge=1, le=1000)
    gamma: float = Field(default=0.995, gt=0, le=1)
    gae_lambda: float = Field(default=0.95, gt=0, le=1)
    clip_range: float = Field(default=0.3, gt=0, le=10)
    learning_rate: float = Field(default=3.0e-4, gt=0, le=1)
    net_arch: tuple[LayerWidth, ...] = Field(default=(256, 256), min_length=1, max_length=16)
    log_std_init: float = Field(default=-1.6, ge=-20, le=2)
    # ours: the policy's inputs standardised by the primary grasp phase's statistics (adapt.standardize)
    observation_scaling: Literal["none", "primary"] = "none"
    observation_std_floor: float = Field(default=0.05, gt=0, le=100)
    observation_clip: float = Field(default=10.0, gt=0, le=1e4)
    eval_every_rollouts: int = Field(default=1, ge=1, le=10**6)
    judge_whole_episode: bool = True
