"""Records passed between pipeline stages (DESIGN.md data flow).

``Demonstration`` lives in :mod:`pkda_datagen.demo`; the rest are here:

- :class:`Proposal`: Trajectory Proposer output (retargeted ``Q`` and ``A_primary``).
- :class:`Episode`: one simulated rollout at the control rate.
- :class:`Verdict`: the paper's metrics for one Episode.

Arrays of joints travel with their names; quaternions are wxyz.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

FELL_OFF_TABLE = "object left the table"


def success_of(sr_grasp: bool, sr_follow: bool, tsr_success: bool) -> bool:
    """The product's success, defined once: grasped (SR Grasp), held through the whole
    demonstration (SR Follow), and moved with the human's intentions (TSR)."""
    return bool(sr_grasp and sr_follow and tsr_success)


def grasped_tsr_of(sr_grasp: bool, tsr_success: bool) -> bool:
    """The earlier, looser gate: SR Grasp and TSR, held or not (``keep: grasped_tsr``)."""
    return bool(sr_grasp and tsr_success)


@dataclass
class Proposal:
    """Retargeted joint trajectory and primary control.

    ``q (T, D)`` at the demonstration rate with ``joint_names``; ``fingertip_error_m
    (T, K)`` distance between robot and human fingertip per mapped finger;
    ``palm_error_rad (T,)``; ``a_primary (S, U)`` absolute actuator targets at
    ``control_rate_hz`` with ``actuator_names``; ``q_control (S, D)`` and
    ``qd_control (S, D)`` the fitted joint trajectory and its velocity sampled at
    the control rate (what ``a_primary`` aims at).
    """

    joint_names: list[str]
    q: np.ndarray
    demo_fps: float
    fingertip_error_m: np.ndarray
    palm_error_rad: np.ndarray
    actuator_names: list[str]
    a_primary: np.ndarray
    q_control: np.ndarray
    qd_control: np.ndarray
    control_rate_hz: float
    retarget_seconds: float = 0.0
    frames_per_second: float = 0.0


@dataclass
class Episode:
    """A full simulated rollout sampled at the control rate.

    - ``time_s (S,)``; ``joint_names`` and ``qpos (S, D)``, ``qvel (S, D)`` of the
      hand's joints (object excluded); ``actuator_names`` and ``ctrl (S, U)``: the
      absolute actuator targets actually applied.
    - ``object_pos_world (S, 3)``, ``object_quat_wxyz (S, 4)``: simulated object
      mesh-frame pose; ``ref_object_pos_world``/``ref_object_quat_wxyz``: the
      demonstration's object pose resampled to the same times.
    - ``finger_names`` (mapped human fingers), ``fingertips_world (S, K, 3)``
      robot fingertips, ``human_fingertips_world (S, K, 3)`` their human targets,
      ``fingertip_contact (S, K)`` whether each robot finger touches the object.
    - ``contact_points_world``: list per step of (n, 3) hand-object contact points.
    - ``hand_object_contact (S,)`` any hand geom touches the object;
      ``object_table_contact (S,)`` the object touches the table.
    - ``sim_qpos (S, nq)``: the full MuJoCo ``qpos`` (hand and object) so the scene
      can be replayed with ``mj_kinematics`` (e.g. for Rerun).
    - ``wrist_pos_world (S, 3)``, ``wrist_quat_wxyz (S, 4)``: the wrist mount's pose
      (what the Wrist Trajectory Planner commands); the judge reads the object's
      slip in this frame. Empty (0 rows) in episodes recorded before they existed.
    - ``fingertip_force_n (S, K)``: summed normal contact force between each
      robot finger's distal link and the object, newtons (the Rerun recording
      plots it); empty like the wrist pose in older episodes.
    - ``grip_friction_use (S,)``, ``grip_opposition_deg (S,)``: the margin of the hold
      (:class:`pkda_datagen.contacts.Grip`: 1 = the contacts are at the edge of their
      friction cones; 180 deg = the thumb pushes straight against the rest of the hand),
      NaN without contact; empty in older episodes.
    - ``images``: camera name -> (S, H, W, 3) uint8 frames (may be empty).
    - ``failure_hints``: what an earlier stage already knows went wrong (e.g. "no
      pre-grasp found"); :func:`pkda_datagen.metrics.judge` puts them first in the
      Verdict's ``failure_reasons``.
    - ``stopped_at_s`` / ``stop_reason``: when the rollout ended early (the
      simulation diverged, or the object left the table), the time of the
      last recorded state and why, in words; later steps repeat that state.
      NaN and "" for a rollout that ran to the end.
    """

    control_rate_hz: float
    time_s: np.ndarray
    joint_names: list[str]
    qpos: np.ndarray
    qvel: np.ndarray
    actuator_names: list[str]
    ctrl: np.ndarray
    object_pos_world: np.ndarray
    object_quat_wxyz: np.ndarray
    ref_object_pos_world: np.ndarray
    ref_object_quat_wxyz: np.ndarray
    finger_names: list[str]
    fingertips_world: np.ndarray
    human_fingertips_world: np.ndarray
    fingertip_contact: np.ndarray
    hand_object_contact: np.ndarray
    object_table_contact: np.ndarray
    sim_qpos: np.ndarray
    contact_points_world: list[np.ndarray] = field(default_factory=list)
    images: dict[str, np.ndarray] = field(default_factory=dict)
    diverged: bool = False
    failure_hints: list[str] = field(default_factory=list)
    wrist_pos_world: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    wrist_quat_wxyz: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    fingertip_force_n: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    grip_friction_use: np.ndarray = field(default_factory=lambda: np.zeros(0))
    grip_opposition_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))
    stopped_at_s: float = float("nan")
    stop_reason: str = ""

    def step_at(self, time_s: float) -> int:
        """The first recorded step at or after ``time_s`` (clamped to the episode)."""
        return int(np.clip(np.searchsorted(self.time_s, time_s - 1e-9), 0, self.num_steps - 1))

    @property
    def fell_off_table(self) -> bool:
        """The rollout ended because the object left the table (fell below it or past its edge)."""
        return self.stop_reason.startswith(FELL_OFF_TABLE)

    @property
    def num_steps(self) -> int:
        return int(self.time_s.shape[0])


@dataclass
class Verdict:
    """The paper's metrics for one Episode (Experiments A and appendix B.1).

    ``ep_m`` and ``er_deg`` are the mean object translation and rotation
    deviations; ``intentions_human``/``intentions_robot`` the intention label
    sequences (0 motionless, 1 lift, 2 fall, 3 translation, 4 tilt, 5 rotation);
    ``dtw_distance`` the normalised DTW distance and ``tsr_success`` whether it is
    below the threshold. ``failure_reasons`` says in words what went wrong.

    ``drop_time_s``: when the hold was lost after the grasp (the first step
    that failed SR Follow: dropped, thrown, slipped in the hand, left the
    reference or fell off the table; NaN when it was not lost) and
    ``drop_cause`` that failure in one word (``dropped``, ``slipped``,
    ``lagged``, ``left_reference``, ``fell_off_table``, ``diverged``; "" when
    none); ``diverged`` whether the simulation diverged (never exported).

    Two gates are derived from the flags, each defined only here:
    :attr:`success` (the product's: SR Grasp, SR Follow and TSR) and
    :attr:`grasped_tsr` (the looser SR Grasp and TSR, which forgives a drop
    after the grasp because TSR's intentions read a drop as "put down").
    """

    sr_grasp: bool
    sr_follow: bool
    ep_m: float
    er_deg: float
    intentions_human: list[int]
    intentions_robot: list[int]
    dtw_distance: float
    tsr_success: bool
    fingertip_error_mm: float = float("nan")
    stage_seconds: dict[str, float] = field(default_factory=dict)
    failure_reasons: list[str] = field(default_factory=list)

    drop_time_s: float = float("nan")
    drop_cause: str = ""
    diverged: bool = False
    tsr_rate_hz: float = float(
        "nan"
    )  # the rate TSR's intention windows were coded at (metrics.intention_timeline)

    @property
    def success(self) -> bool:
        """The product's success (``pkda_success``, the default export gate, every headline
        figure): grasped (SR Grasp), held through the whole demonstration (SR Follow), and
        the human's intentions (TSR)."""
        return success_of(self.sr_grasp, self.sr_follow, self.tsr_success)

    @property
    def grasped_tsr(self) -> bool:
        """SR Grasp and TSR without SR Follow: the earlier, looser gate (``keep: grasped_tsr``).
        A pushed-along object can pass TSR alone, and a dropped one too."""
        return grasped_tsr_of(self.sr_grasp, self.tsr_success)

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Grasp:
    """What ContactAdapt produced for one entry (paper Method C; DESIGN.md data flow).

    Control steps index the Episode.  ``pregrasp_step`` (None when no pre-grasp
    was found), ``pregrasp_qpos``/``pregrasp_qvel`` the hand's joint state there
    (ordered like the Episode's ``joint_names``); ``target_step`` and the target
    object pose ``target_pos_world``/``target_quat_wxyz``; ``grasp_end_step`` the
    step the Wrist Trajectory Planner takes over; ``model`` the trained SB3 PPO
    residual policy (None when the primary trajectory already reached the target
    or nothing was trained); ``env_steps`` and ``train_seconds`` what training
    used; ``reached_ce``/``reached_ht``/``reached_target`` what the returned
    policy's deterministic grasp phase achieved; ``zero_residual_error_m`` the
    largest qpos deviation of the zero-residual rollout from the primary
    trajectory (0 when the residual starts at zero); ``failure_notes`` in words;
    ``rotation_offset`` the Wrist Trajectory Planner's rotation-offset mode the
    episode was played with (``keep``/``blend``, see :mod:`pkda_datagen.plan`);
    ``variant_model`` the robust residual the variants replay instead of ``model`` (ours,
    ``variants.robust_env_steps``, :mod:`pkda_datagen.variants.robust`; None: they replay ``model``).
    """

    pregrasp_step: int | None
    pregrasp_qpos: np.ndarray | None
    pregrasp_qvel: np.ndarray | None
    target_step: int
    target_pos_world: np.ndarray
    target_quat_wxyz: np.ndarray
    grasp_end_step: int
    guiding_finger: str
    model: object | None = None
    env_steps: int = 0
    train_seconds: float = 0.0
    reached_ce: bool = False
    reached_ht: bool = False
    reached_target: bool = False
    zero_residual_error_m: float = float("nan")
    stopped_by: str = ""
    rotation_offset: str = ""
    failure_notes: list[str] = field(default_factory=list)
    variant_model: object | None = None
    variant_model_note: str = ""  # what the robust training did (RobustResult.note)
