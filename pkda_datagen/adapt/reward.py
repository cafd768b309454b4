"""The unified, hierarchical reward of ContactAdapt (paper Method C and appendix A.3).

    r = alpha_1 * r_approach + CE * alpha_2 * r_grasp + HT * alpha_3 * r_lift

- ``r_approach = max(d_closest - sum_i d(v_i, c_i), 0)`` (eq. 5), ``d_closest``
  the running minimum of the summed fingertip-to-grasp-point distance over the
  episode.  The paper initialises it to -inf, which with ``max(., 0)`` would make
  the reward 0 forever (the minimum of -inf and anything stays -inf).  We
  initialise it at reset with the summed distance of the first (pre-grasp) state
  and update it after each reward, so the reward is the improvement over the best
  distance so far and the episode's approach rewards add up to
  ``d_sum(pre-grasp) - min_t d_sum(t)``: positive feedback only when the tips get
  closer than ever before, as the paper intends.
- ``CE`` (close enough): every fingertip that has a grasp point is within
  ``eps`` (0.06 m) of it (eq. 6).
- ``r_grasp = beta_con * r_con + beta_sim * r_sim`` (eq. 9): ``r_con`` the number
  of distal phalanges within ``phi`` (0.002 m) of the object (eq. 7, 10),
  ``r_sim`` the cosine similarity of the current finger joint angles and the
  retargeted ones (eq. 8).  Our choices: the cosine runs over the *finger*
  joints only (the mount's slides are metres in world coordinates and would
  swamp the angles), at the current control step of the retargeted trajectory;
  ``beta_con = beta_sim = 1`` (see :mod:`pkda_datagen.adapt.settings`).
- ``HT`` (have touched): the thumb's distal phalanx and at least one other
  finger's are within ``phi`` of the object (eq. 11).
- ``r_lift`` (eq. 12): ``min(2, 100 h)`` for ``h <= 0.02`` m, else
  ``15 - min(5, 10 G(ori, ori_target)) - min(5, 50 d(pos, pos_target))`` with
  ``h`` the object's height above its initial height (metres) and ``G`` the
  geodesic angle in radians.

- ``r_margin`` (ours, not in the paper; weight ``grip_margin`` 0 = off, the paper's reward):
  ``1 - min(1, friction_use)`` in the lift stage (HT and the object above the switch height),
  ``friction_use`` the share of their friction the hand's contacts use
  (:class:`pkda_datagen.contacts.Grip`).  A lifted grip whose contacts sit at the edge of their
  friction cones earns nothing more; one that holds with margin (opposed contacts, more of them)
  earns up to ``grip_margin`` per step.  Measurements: ``docs/hold.md``.
- ``r_orient`` (ours, not in the paper; weight ``orientation`` 0 = off, the paper's reward):
  ``-G(ori, ori_ref_t) / pi`` in every stage, ``ori_ref_t`` the demonstration's object orientation
  at the current step.  r_lift charges orientation only above the switch height and only up to
  0.5 rad, so nothing else stops a grasp from flicking the object round on the table or turning
  it far off in the hand; this term costs up to ``orientation`` per step, in proportion to the
  angle.  ``orientation_stage`` says where: ``every_stage`` (as above) or ``before_lift``: only
  where eq. 12 does not charge orientation itself, i.e. every step except those at which the
  object is held (HT) and above the switch height.  So the term stops a grasp from flipping the
  object on the table (or flicking it up with one finger) without pulling a lifted, held object
  towards an orientation its grip cannot reach, which is what cost grasps in every stage.
- ``r_smooth`` (ours, not in the paper; weight ``action_change`` 0 = off, the paper's reward):
  ``-mean_i |a_t,i - a_t-1,i|`` in every stage, ``a`` the residual action in [-1, 1] (zero before the
  first step), so a residual that reacts to small differences in what it observes with large
  changes of its action earns less (``docs/variants.md``, "How small a change loses a grasp").
  It needs the previous action, so the env adds it (:class:`~pkda_datagen.adapt.env.ResidualGraspEnv`).
Every function here is pure (arrays in, numbers out).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from pkda_datagen.poses import quat_geodesic_rad

OrientationStage = Literal["every_stage", "before_lift"]


@dataclass(frozen=True)
class RewardWeights:
    """alpha_1..3 (paper: 10, 10, 20), beta_con, beta_sim, eps (m), lift switch height (m)."""

    alpha: tuple[float, float, float] = (10.0, 10.0, 20.0)
    beta_con: float = 1.0
    beta_sim: float = 1.0
    contact_tolerance_m: float = 0.06
    lift_switch_height_m: float = 0.02
    grip_margin: float = 0.0  # ours; 0: the paper's reward
    orientation: float = 0.0  # ours; 0: the paper's reward
    orientation_stage: OrientationStage = "every_stage"  # ours: where r_orient applies
    action_change: float = 0.0  # ours; 0: the paper's reward


@dataclass(frozen=True)
class RewardState:
    """What the reward looks at in one state.

    ``tip_to_grasp_m (N,)``: distance of each fingertip that has a grasp point to
    that point; ``distal_contact (K,)``: whether each mapped finger's distal
    phalanx is within phi of the object; ``thumb_index``: the thumb's index in
    ``distal_contact``; ``q_fingers``/``q_fingers_target``: finger joint angles
    now and retargeted; ``height_m``: object height above its initial height;
    object and target pose (world, wxyz).
    """

    tip_to_grasp_m: np.ndarray
    distal_contact: np.ndarray
    thumb_index: int
    q_fingers: np.ndarray
    q_fingers_target: np.ndarray
    height_m: float
    object_pos_world: np.ndarray
    object_quat_wxyz: np.ndarray
    target_pos_world: np.ndarray
    target_quat_wxyz: np.ndarray
    friction_use: float = float("nan")  # the grip's (NaN: not measured or no contact)
    reference_quat_wxyz: np.ndarray | None = None  # the demonstration's object, this step


def approach_reward(d_sum_m: float, d_closest_m: float) -> tuple[float, float]:
    """Eq. 5: ``(max(d_closest - d_sum, 0), updated d_closest = min(d_closest, d_sum))``."""
    reward = max(float(d_closest_m) - float(d_sum_m), 0.0)
    return reward, min(float(d_closest_m), float(d_sum_m))


def close_enough(tip_to_grasp_m: np.ndarray, eps_m: float) -> bool:
    """Eq. 6 (CE): every fingertip within ``eps_m`` of its grasp point."""
    d = np.asarray(tip_to_grasp_m, dtype=float)
    return bool(d.size > 0 and np.all(d <= eps_m))


def contact_reward(distal_contact: np.ndarray) -> float:
    """Eq. 7: number of distal phalanges touching (within phi of) the object."""
    return float(np.count_nonzero(distal_contact))


def imitation_reward(q: np.ndarray, q_target: np.ndarray) -> float:
    """Eq. 8: cosine similarity of ``q`` and ``q_target`` (0 when either is the zero vector)."""
    q = np.asarray(q, dtype=float)
    qt = np.asarray(q_target, dtype=float)
    norm = np.linalg.norm(q) * np.linalg.norm(qt)
    return float(q @ qt / norm) if norm > 1e-12 else 0.0


def grasp_reward(
    distal_contact: np.ndarray,
    q: np.ndarray,
    q_target: np.ndarray,
    beta_con: float,
    beta_sim: float,
) -> float:
    """Eq. 9: ``beta_con * r_con + beta_sim * r_sim``."""
    return beta_con * contact_reward(distal_contact) + beta_sim * imitation_reward(q, q_target)


def have_touched(distal_contact: np.ndarray, thumb_index: int) -> bool:
    """Eq. 11 (HT): the thumb and at least one other finger touch the object."""
    c = np.asarray(distal_contact, dtype=bool)
    others = np.delete(c, thumb_index)
    return bool(c[thumb_index] and others.any())


def grip_margin_reward(friction_use: float) -> float:
    """``1 - min(1, friction_use)``: the share of the contacts' friction left unused (0 when unknown)."""
    if not np.isfinite(friction_use):
        return 0.0
    return float(1.0 - min(1.0, max(0.0, float(friction_use))))


def orientation_reward(object_quat_wxyz: np.ndarray, reference_quat_wxyz: np.ndarray) -> float:
    """``-G / pi`` in [-1, 0]: the object's geodesic angle to the demonstration's, as a share of
    the largest possible."""
    return -float(quat_geodesic_rad(object_quat_wxyz, reference_quat_wxyz)) / np.pi


def action_change_reward(action: np.ndarray, previous_action: np.ndarray) -> float:
    """r_smooth: minus the mean absolute change of the residual action since the previous step."""
    return -float(np.mean(np.abs(np.asarray(action, float) - np.asarray(previous_action, float))))


def lift_reward(
    height_m: float,
    object_pos_world: np.ndarray,
    object_quat_wxyz: np.ndarray,
    target_pos_world: np.ndarray,
    target_quat_wxyz: np.ndarray,
    switch_height_m: float = 0.02,
) -> float:
    """Eq. 12, the piecewise lift reward (``G`` in radians, distances in metres)."""
    if height_m <= switch_height_m:
        return float(min(2.0, 100.0 * height_m))
    g = float(quat_geodesic_rad(object_quat_wxyz, target_quat_wxyz))
    d = float(
        np.linalg.norm(np.asarray(object_pos_world, float) - np.asarray(target_pos_world, float))
    )
    return 15.0 - min(5.0, 10.0 * g) - min(5.0, 50.0 * d)


@dataclass(frozen=True)
class RewardTerms:
    total: float
    approach: float
    grasp: float
    lift: float
    ce: bool
    ht: bool
    d_closest_m: float
    grip_margin: float = 0.0
    orientation: float = 0.0


def unified_reward(
    state: RewardState, d_closest_m: float, weights: RewardWeights = RewardWeights()
) -> RewardTerms:
    """Eq. 13 for one state; ``d_closest_m`` is the running minimum before this state."""
    d_sum = float(np.sum(state.tip_to_grasp_m))
    r_app, d_closest = approach_reward(d_sum, d_closest_m)
    ce = close_enough(state.tip_to_grasp_m, weights.contact_tolerance_m)
    ht = have_touched(state.distal_contact, state.thumb_index)
    r_grasp = (
        grasp_reward(
            state.distal_contact,
            state.q_fingers,
            state.q_fingers_target,
            weights.beta_con,
            weights.beta_sim,
        )
        if ce
        else 0.0
    )
    r_lift = (
        lift_reward(
            state.height_m,
            state.object_pos_world,
            state.object_quat_wxyz,
            state.target_pos_world,
            state.target_quat_wxyz,
            weights.lift_switch_height_m,
        )
        if ht
        else 0.0
    )
    a1, a2, a3 = weights.alpha
    total = a1 * r_app + float(ce) * a2 * r_grasp + float(ht) * a3 * r_lift
    lifted_and_held = ht and state.height_m > weights.lift_switch_height_m
    r_margin = 0.0
    if weights.grip_margin > 0 and lifted_and_held:
        r_margin = grip_margin_reward(state.friction_use)
        total += weights.grip_margin * r_margin
    r_orient = 0.0
    orientation_applies = weights.orientation_stage == "every_stage" or not lifted_and_held
    if weights.orientation > 0 and state.reference_quat_wxyz is not None and orientation_applies:
        r_orient = orientation_reward(state.object_quat_wxyz, state.reference_quat_wxyz)
        total += weights.orientation * r_orient
    return RewardTerms(
        total=total,
        approach=r_app,
        grasp=r_grasp,
        lift=r_lift,
        ce=ce,
        ht=ht,
        d_closest_m=d_closest,
        grip_margin=r_margin,
        orientation=r_orient,
    )
