"""A candidate grasp policy and how candidates rank: its deterministic grasp-phase episode
(:func:`evaluate` gives an :class:`Evaluation`: return, CE / HT, reached, touched, the hand-over
state :func:`handover_step` picks) and, when judged, its whole episode's outcome
(:class:`FinalOutcome`).  :meth:`Evaluation.rank` is the one ranking key the trainer
(:mod:`.train`) keeps its best policy by; :mod:`.train`'s docstring says why it is ordered so."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pkda_datagen.adapt.env import ResidualGraspEnv
from pkda_datagen.metrics import sustained
from pkda_datagen.records import grasped_tsr_of, success_of


@dataclass(frozen=True)
class FinalOutcome:
    """The judged outcome of a whole episode played with one evaluation's policy (see :class:`Candidate`)."""

    sr_grasp: bool
    tsr: bool
    sr_follow: bool
    rotation_offset: str = (
        ""  # the planner's rotation-offset mode it was played with (plan.rotation_offset)
    )
    er_deg: float = float("nan")  # the verdict's Er (NaN: not known)

    @classmethod
    def of(cls, verdict, rotation_offset: str = "") -> FinalOutcome:
        """The outcome of a judged :class:`~pkda_datagen.records.Verdict`."""
        return cls(
            sr_grasp=bool(verdict.sr_grasp),
            tsr=bool(verdict.tsr_success),
            sr_follow=bool(verdict.sr_follow),
            rotation_offset=rotation_offset,
            er_deg=float(verdict.er_deg),
        )

    def closeness(self) -> float:
        """Minus Er (-inf when unknown): larger is nearer the reference's orientation, the one
        tie-break on Er (:func:`~pkda_datagen.adapt.player.judged_rank`, the trainer's
        ``search_rank``)."""
        return -self.er_deg if np.isfinite(self.er_deg) else -np.inf

    def er_within(self, max_er_deg: float | None) -> bool:
        """Whether Er is at most ``max_er_deg`` (``adapt.stop_max_er_deg``; None: always; an unknown
        Er is not within a bound)."""
        return max_er_deg is None or bool(np.isfinite(self.er_deg) and self.er_deg <= max_er_deg)

    @property
    def success(self) -> bool:
        """The product's success (:func:`~pkda_datagen.records.success_of`): nothing left to train for."""
        return success_of(self.sr_grasp, self.sr_follow, self.tsr)

    @property
    def grasped_tsr(self) -> bool:
        """SR Grasp and TSR (:func:`~pkda_datagen.records.grasped_tsr_of`), held or not."""
        return grasped_tsr_of(self.sr_grasp, self.tsr)

    def rank(self) -> tuple:
        return (self.success, self.grasped_tsr, self.sr_grasp, self.tsr, self.sr_follow)


NOT_JUDGED = FinalOutcome(sr_grasp=False, tsr=False, sr_follow=False).rank()


@dataclass
class Evaluation:
    """One deterministic episode: return, flags and the hand/object qpos per step."""

    episode_return: float
    reached: bool
    ever_ce: bool
    ever_ht: bool
    min_target_m: float
    sim_qpos: np.ndarray
    env_steps_at: int = 0
    touched: bool = False
    handover: int | None = (
        None  # control step (of the full trajectory) to hand over at, see handover_step
    )
    final: FinalOutcome | None = None  # the whole episode, judged (None: not judged)
    # of a judged success: how many drawn check scenes it also holds (variants.robust_stop_checks;
    # None: not checked)
    checks_held: int | None = None

    def rank(self) -> tuple:
        """Larger is better: the judged whole episode (a success first, then the check scenes it
        holds), reached, touched (sustained), a valid hand-over, return."""
        final = NOT_JUDGED if self.final is None else self.final.rank()
        return (final[0], self.checks_held or 0, *final[1:], *self.grasp_rank())

    def grasp_rank(self) -> tuple:
        """The grasp phase's part of :meth:`rank`: reached, touched (sustained), a valid hand-over,
        return."""
        return (self.reached, self.touched, self.handover is not None, self.episode_return)

    @property
    def worth_judging(self) -> bool:
        """Its grasp phase has a valid hand-over or a sustained touch: worth playing on as a whole
        episode (a grasp phase with neither gives the planner nothing to carry)."""
        return self.handover is not None or self.touched

    @property
    def succeeded(self) -> bool:
        """Training can stop, and the extra budget is not needed: the judged whole episode is a success
        (SR Grasp, SR Follow and TSR), or (not judged) the target is reached."""
        return self.final.success if self.final is not None else self.reached


@dataclass
class Candidate:
    """A candidate policy the trainer offers (:class:`~pkda_datagen.adapt.train.ResidualTrainer`):
    the policy (None: the zero residual, i.e. A_primary; else the live PPO learner, valid until the
    trainer goes on) and its grasp-phase :class:`Evaluation`, whose ``final`` the caller sets to
    the judged whole episode (the verdict the trainer ranks and stops on)."""

    policy: object | None
    evaluation: Evaluation


def handover_step(
    first_step: int, held_ht: np.ndarray, lifted: np.ndarray, touched: np.ndarray, stable_steps: int
) -> int | None:
    """The state to hand the grasp over to the Wrist Trajectory Planner at (ours; the paper hands over
    at the end of the grasp phase and assumes the object is held there).

    ``held_ht[i]``, ``lifted[i]``, ``touched[i]``: flags of the state after the
    i-th RL action, i.e. of control step ``first_step + i``.  Valid hand-over
    states are held with HT (thumb plus another distal phalanx), lifted
    (above ``lift_switch_height_m``) and held with HT for the ``stable_steps``
    states up to them; when the episode touched the target, only states from
    the first touch on count.  The *latest* valid state is chosen, so the
    paper's hand-over at the end of the grasp phase is kept whenever the grasp
    is still good there; an earlier one is used when the policy loses the
    object before the end (a planner taking over an object that is already
    falling cannot save it).  None when there is no valid state.
    """
    ok = np.asarray(held_ht, bool) & np.asarray(lifted, bool)
    stable = np.asarray(held_ht, bool).copy()
    k = max(1, int(stable_steps))
    run = np.zeros(len(stable), dtype=int)
    for i, v in enumerate(stable):
        run[i] = (run[i - 1] + 1 if i else 1) if v else 0
    ok &= run >= k
    hits = np.flatnonzero(np.asarray(touched, bool))
    if hits.size:
        ok[: hits[0]] = False
    idx = np.flatnonzero(ok)
    return None if idx.size == 0 else int(first_step + idx[-1])


def evaluate(
    policy_model, env: ResidualGraspEnv, touch_hold_s: float = 0.2, stable_s: float = 0.1
) -> Evaluation:
    """Deterministic episode of ``policy_model`` (None: zero residual) in ``env``.

    ``touch_hold_s``: the sustained hold within the target tolerance that
    counts as *touched* (SR Grasp's ``grasp_hold_s``); ``stable_s``: how long
    the grasp must have been held with HT before a valid hand-over state
    (:func:`handover_step`).  The flags and the hand-over are of the grasp phase; a trained carry
    window (``adapt.carry_s``) adds to the return and to ``sim_qpos`` only.
    """
    obs, _ = env.reset()
    task = env.task
    total, touched, ce, ht, best = 0.0, False, False, False, np.inf
    qpos = [env.data.qpos.copy()]
    held_ht, near, lifted = [], [], []
    lift_m = task.weights.lift_switch_height_m
    done = False
    grasp_info: dict = {}
    while not done:
        if policy_model is None:
            action = np.zeros(task.num_actuators, np.float32)
        else:
            action, _ = policy_model.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, info = env.step(action)
        total += reward
        done = terminated or truncated
        if info.get("carry", False):  # the trained carry: its return counts, not its flags
            qpos.append(env.data.qpos.copy())
            continue
        grasp_info = info
        touched |= info["reached"]
        ce |= info["ce"]
        ht |= info["ht"]
        best = min(best, info["target_m"])
        qpos.append(env.data.qpos.copy())
        diverged = info.get("diverged", False)
        held_ht.append(bool(info["held"] and info["ht"]) and not diverged)
        near.append(
            bool(info["held"] and info["target_m"] <= task.target_tolerance_m) and not diverged
        )
        z = env.data.qpos[task.scene.object_qpos_adr + 2] if not diverged else -np.inf
        lifted.append(bool(z - task.object_start_z > lift_m))
    rate = task.control_rate_hz
    first_step = task.pregrasp_step + 1
    near_sustained = sustained(
        np.array(near, bool), np.arange(len(near)) / rate, touch_hold_s
    )  # SR Grasp's hold
    hand = handover_step(
        first_step,
        np.array(held_ht, bool),
        np.array(lifted, bool),
        near_sustained,
        int(round(stable_s * rate)),
    )
    last = first_step + len(held_ht) - 1
    reached = bool(
        touched and near_sustained.any() and hand == last and not grasp_info.get("diverged", False)
    )
    return Evaluation(
        total,
        reached,
        ce,
        ht,
        float(best),
        np.array(qpos),
        touched=bool(near_sustained.any()),
        handover=hand,
    )
