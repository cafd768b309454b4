"""Whole episodes of one entry, played from the start for any grasp policy and hand-over, and
judged with the paper's metrics (:class:`EpisodePlayer`): the candidates during training, the
final rollout, the variants' replays and ``tools/candidates.py`` all use it.

Planner mode (``plan.rotation_offset``, see :mod:`pkda_datagen.plan`): with ``judged`` every
candidate is played and judged with the rotation offset kept and blended out, and the better
(:func:`judged_rank`) is its outcome.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from pkda_datagen.adapt.candidate import FinalOutcome
from pkda_datagen.adapt.configure import RLConfig, configure
from pkda_datagen.adapt.env import GraspTask
from pkda_datagen.adapt.phases import PhaseController
from pkda_datagen.demo import Demonstration
from pkda_datagen.metrics import judge
from pkda_datagen.records import Episode, Proposal, Verdict
from pkda_datagen.rollout import run_controlled, start_data
from pkda_datagen.scene import Scene

if TYPE_CHECKING:
    from pkda_datagen.manifest import EntrySettings


@dataclass
class EpisodePlayer:
    """Plays one entry's whole episodes from the start: A_primary up to the pre-grasp, a grasp policy
    (None: the zero residual) up to the hand-over, then the Wrist Trajectory Planner; and judges them.

    Built once per entry by :meth:`build` (the RL-Configurator and the grasp task); ``task`` is None when
    no pre-grasp was found, and only :meth:`play_primary` applies then.
    """

    settings: EntrySettings
    demo: Demonstration
    scene: Scene
    cfg: RLConfig
    task: GraspTask | None
    a_primary: np.ndarray
    joint_names: list[str]
    q0: np.ndarray
    qd0: np.ndarray
    rate_hz: float

    @classmethod
    def build(
        cls, settings, demo: Demonstration, proposal: Proposal, scene: Scene, a_primary: np.ndarray
    ) -> EpisodePlayer:
        rate, names = proposal.control_rate_hz, proposal.joint_names
        q0, qd0 = proposal.q_control[0], proposal.qd_control[0]
        cfg = configure(
            scene,
            demo,
            a_primary,
            q0,
            qd0,
            names,
            rate,
            settings.adapt,
            settings.metrics,
            settings.sim,
        )
        task = None
        if cfg.pregrasp_step is not None and cfg.pregrasp_state is not None:
            task = GraspTask.build(
                scene,
                cfg,
                a_primary,
                proposal.q_control,
                names,
                settings.adapt,
                rate,
                settings.sim,
                object_start_z=float(demo.object_pos_world[0, 2]),
                plan=settings.plan,
            )
        return cls(settings, demo, scene, cfg, task, a_primary, names, q0, qd0, rate)

    @property
    def num_steps(self) -> int:
        return int(self.a_primary.shape[0])

    def _start(self) -> mujoco.MjData:
        return start_data(
            self.scene, self.demo, self.q0, self.qd0, self.a_primary[0], self.joint_names
        )

    def play_primary(self, with_camera: bool = False) -> Episode:
        """A_primary alone, open loop (the retarget-only rollout)."""
        a = self.a_primary
        return run_controlled(
            self.scene,
            self.demo,
            self._start(),
            self.num_steps,
            lambda s, _d: a[s],
            self.rate_hz,
            self.settings.sim,
            with_camera,
        )[0]

    def play(
        self,
        policy,
        handover: int | None,
        mode: str,
        with_camera: bool = False,
        plan=None,
        execution_noise=None,
    ) -> Episode:
        """The whole episode with ``policy``, handing over at step ``handover`` (None: at the end of the
        grasp phase), the planner's rotation offset in ``mode``; ``plan`` overrides the entry's
        PlannerSettings (e.g. a planner variant); ``execution_noise`` disturbs what the hand
        executes (:func:`~pkda_datagen.rollout.run_controlled`)."""
        if self.task is None:
            raise ValueError("no pre-grasp was found for this entry: only play_primary applies")
        plan = (plan or self.settings.plan).in_mode(mode)
        controller = PhaseController(
            self.task,
            policy,
            plan,
            self.cfg.primary.ref_object_pos_world,
            self.cfg.primary.ref_object_quat_wxyz,
            handover_step=handover,
        )
        return run_controlled(
            self.scene,
            self.demo,
            self._start(),
            self.num_steps,
            controller,
            self.rate_hz,
            self.settings.sim,
            with_camera,
            execution_noise=execution_noise,
        )[0]

    def judged(self, policy, handover: int | None, plan=None) -> FinalOutcome:
        """Play every rotation-offset mode of the plan and judge each with the paper's metrics; the better
        wins (:func:`judged_rank`, then the first mode)."""
        return self.judged_with_verdict(policy, handover, plan)[0]

    def judged_with_verdict(
        self, policy, handover: int | None, plan=None
    ) -> tuple[FinalOutcome, Verdict]:
        """:meth:`judged` and the Verdict of the winning mode's episode."""
        outcome, verdict, _ = self.judged_episode(policy, handover, plan)
        return outcome, verdict

    def judged_episode(
        self, policy, handover: int | None, plan=None, make_noise=None
    ) -> tuple[FinalOutcome, Verdict, Episode]:
        """:meth:`judged`, the Verdict and the Episode of the winning mode.  ``make_noise()``, when
        given, makes each played mode's execution noise (a fresh one per episode)."""
        metrics = self.settings.metrics
        best, best_key = None, None
        for mode in rotation_offset_modes(plan or self.settings.plan):
            noise = None if make_noise is None else make_noise()
            episode = self.play(policy, handover, mode, plan=plan, execution_noise=noise)
            v = judge(episode, metrics, tsr_rate_hz=metrics.tsr_rate_for(self.demo.fps))
            out = FinalOutcome.of(v, rotation_offset=mode)
            key = judged_rank(out)
            if best_key is None or key > best_key:
                best, best_key = (out, v, episode), key
        if best is None:
            raise ValueError(
                f"the plan has no rotation-offset mode to play (rotation_offset={plan!r})"
            )
        return best


def judged_rank(outcome: FinalOutcome) -> tuple:
    """How judged whole episodes rank, larger first (the one definition: the rotation-offset modes
    of :meth:`EpisodePlayer.judged_episode`, a variant's replays): the outcome
    (:meth:`FinalOutcome.rank`), then the smaller Er (:meth:`FinalOutcome.closeness`)."""
    return (outcome.rank(), outcome.closeness())


def rotation_offset_modes(plan) -> list[str]:
    """The planner modes a candidate policy is played with: ``judged_modes`` for ``judged``, else
    the one set."""
    return list(plan.judged_modes) if plan.rotation_offset == "judged" else [plan.rotation_offset]
