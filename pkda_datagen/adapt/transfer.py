"""The full PKDA transfer of one entry, recorded as ONE Episode at the control rate.

1. RL-Configurator (:mod:`.configure`): simulate A_primary, choose the pre-grasp
   step ``p`` and the target; the grasp phase ends at ``g = end_step``.
2. RL-Trainer (:mod:`.train`): PPO on the residual env from the pre-grasp.
3. One rollout from the start (the same simulation as the primary one, so
   steps ``< p`` repeat it exactly and the state at ``p`` is the env's start):
   steps ``[0, p)`` apply A_primary, ``[p, h)`` the deterministic policy
   (A_primary + residual), ``[h, S)`` the Wrist Trajectory Planner with the
   fingers holding the last grasp targets plus a squeeze (:mod:`pkda_datagen.plan`).
   :class:`~pkda_datagen.adapt.player.EpisodePlayer` plays (and judges) such whole
   episodes for any policy and hand-over; the judge during training, the final rollout
   and ``tools/candidates.py`` all use it.

Hand-over step ``h`` (ours; the paper hands over at the end of the grasp phase
``g``): the one the returned policy's evaluation chose
(:func:`pkda_datagen.adapt.candidate.handover_step`): the latest state of the grasp
phase held with thumb + another finger, lifted, and held so for 0.1 s; ``g``
when there is none (the note then says the object was not held).  The
returned policy is the zero residual (``policy`` None, i.e. A_primary) when no
trained evaluation ranked above it.

Model selection (ours, ``adapt.judge_whole_episode``): during training every
candidate policy with a valid hand-over is played as this same whole episode
and judged with the paper's metrics; the best judged one is returned
(:mod:`pkda_datagen.adapt.train`).  Measurements:
``docs/contactadapt.md``.

Planner mode (``plan.rotation_offset``, see :mod:`pkda_datagen.plan`): with
``judged`` every candidate is played and judged with the rotation offset kept
and blended out, and the better (on a tie: the smaller Er) is its outcome; the final
episode is played with the mode of the returned evaluation
(``Grasp.rotation_offset``).

The whole-episode controller (approach, grasp, planner, the squeeze and ``T_grasp``):
:mod:`.phases`; playing and judging whole episodes: :mod:`.player`.

Stage failures go into ``Episode.failure_hints`` (and ``Grasp.failure_notes``):
no pre-grasp, never CE, never HT, target not reached, dropped during planning.
Without a pre-grasp the Episode is the primary rollout (retarget-only).
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import closing
from dataclasses import dataclass, replace

import numpy as np

from pkda_datagen.adapt.candidate import Evaluation, FinalOutcome
from pkda_datagen.adapt.configure import RLConfig
from pkda_datagen.adapt.env import GraspTask
from pkda_datagen.adapt.frame import SourceFrame, source_frame, through_frame
from pkda_datagen.adapt.phases import clipped_handover
from pkda_datagen.adapt.player import EpisodePlayer, judged_rank, rotation_offset_modes
from pkda_datagen.adapt.train import ResidualTrainer, TrainResult
from pkda_datagen.demo import Demonstration
from pkda_datagen.metrics import MetricsConfig, held_mask, lost_hold
from pkda_datagen.plan import PlannerSettings
from pkda_datagen.poses import RigidMotion
from pkda_datagen.records import Episode, Grasp, Proposal
from pkda_datagen.scene import Scene


def _grasp_record(
    cfg: RLConfig,
    guiding: str,
    result: TrainResult | None,
    notes: list[str],
    handover: int | None = None,
    rotation_offset: str = "",
) -> Grasp:
    p = cfg.pregrasp_step
    prim = cfg.primary
    best = result.best if result is not None else None
    return Grasp(
        pregrasp_step=p,
        pregrasp_qpos=None if p is None else prim.qpos[p].copy(),
        pregrasp_qvel=None if p is None else prim.qvel[p].copy(),
        target_step=cfg.target_step,
        target_pos_world=cfg.target_pos_world,
        target_quat_wxyz=cfg.target_quat_wxyz,
        grasp_end_step=cfg.end_step if handover is None else handover,
        guiding_finger=guiding,
        model=None if result is None or result.kept_primary else result.model,
        env_steps=0 if result is None else result.env_steps,
        train_seconds=0.0 if result is None else result.seconds,
        reached_ce=bool(best and best.ever_ce),
        reached_ht=bool(best and best.ever_ht),
        reached_target=bool(best and best.reached),
        zero_residual_error_m=float("nan") if result is None else result.zero_residual_error_m,
        stopped_by="" if result is None else str(result.stopped_by),
        rotation_offset=rotation_offset,
        failure_notes=list(notes),
    )


def _grasp_phase_notes(result: TrainResult, adapt, h: int, g: int, rate: float) -> list[str]:
    best, notes = result.best, []
    if result.kept_primary and result.env_steps > 0:
        notes.append(
            f"ContactAdapt: no trained policy ranked above the primary (zero residual) after "
            f"{result.env_steps} env steps; kept the primary"
        )
    if h < g:
        notes.append(
            f"handed over to the wrist planner at t={h / rate:.2f} s, before the end of the grasp "
            f"phase (t={g / rate:.2f} s): the last state held with thumb + another finger and lifted"
        )
    if best is not None and not best.ever_ce:
        notes.append(
            f"ContactAdapt: fingertips never all within {adapt.contact_tolerance_m:g} m "
            "of their grasp points (never CE)"
        )
    if best is not None and not best.ever_ht:
        notes.append(
            "ContactAdapt: thumb and another finger never touched the object together (never HT)"
        )
    if best is not None and not best.reached:
        notes.append(
            f"ContactAdapt: target not reached with a hold to a stable hand-over (closest "
            f"{best.min_target_m:.3f} m, {result.env_steps} env steps, {result.seconds:.0f} s)"
        )
    return notes


def _planning_drop(episode: Episode, start: int, metrics: MetricsConfig) -> str | None:
    ref = episode.ref_object_pos_world
    lifted = ref[:, 2] - ref[0, 2] > metrics.lifted_height_m
    held = held_mask(episode)
    was_held = held[start] if start < episode.num_steps else False
    lost = lost_hold(
        (np.arange(episode.num_steps) >= start) & lifted & ~held, episode.time_s, metrics
    )
    bad = np.flatnonzero(lost)
    if was_held and bad.size:
        return f"dropped during wrist planning at t={episode.time_s[bad[0]]:.2f} s"
    if not was_held and start < episode.num_steps:
        return "object not held at the hand-over to the wrist planner"
    return None


OnJudged = Callable[[object | None, Evaluation, FinalOutcome], None]
#: Further scenes for ContactAdapt's PPO to train in, made from the source's provisional grasp record
#: (its pre-grasp chosen, nothing trained): ``variants.robust_from_start``.
TrainingScenes = Callable[[Grasp], list[tuple[GraspTask, SourceFrame | None]]]


@dataclass(frozen=True)
class CandidateChecks:
    """``variants.robust_stop_checks``: ``make(grasp)``, given the source's provisional grasp record
    (its pre-grasp chosen), returns a function ``count(policy, grasp)`` that gives how many of the
    ``total`` drawn check scenes a candidate holds, with the candidate's own grasp record (its
    hand-over and planner mode); training stops at a source success that holds ``wanted``."""

    wanted: int
    total: int
    make: Callable[[Grasp], Callable[[object | None, Grasp], int]]


def pkda_transfer(
    settings,
    demo: Demonstration,
    proposal: Proposal,
    scene: Scene,
    a_primary: np.ndarray,
    on_judged: OnJudged | None = None,
    cpus: int | None = None,
    training_scenes: TrainingScenes | None = None,
    candidate_checks: CandidateChecks | None = None,
) -> tuple[Episode, Grasp]:
    """Configure, train and roll out one entry (``settings``: its EntrySettings) on ``cpus`` cores
    (None: all of them).

    ``on_judged(policy, evaluation, outcome)`` is called after every candidate policy is judged as a
    whole episode (``policy`` None: the zero residual); ``tools/candidates.py`` saves them with it.
    ``training_scenes``: the scenes PPO trains in beside this one (``ResidualTrainer``'s ``scenes``);
    the candidates are judged on this scene alone.  ``candidate_checks``: every candidate that
    succeeds here is also played on drawn check scenes, and training goes on until one holds enough
    of them (:class:`CandidateChecks`).
    """
    adapt = settings.adapt
    rate = proposal.control_rate_hz
    player = EpisodePlayer.build(settings, demo, proposal, scene, a_primary)
    cfg = player.cfg
    notes = list(cfg.notes)
    render = settings.export.camera
    S = player.num_steps
    if player.task is None:
        notes = notes or ["no pre-grasp found"]
        episode = player.play_primary(render)
        episode.failure_hints = list(notes)
        return episode, _grasp_record(cfg, adapt.guiding_finger, None, notes)

    p, g = cfg.pregrasp_step, cfg.end_step
    modes = rotation_offset_modes(settings.plan)

    provisional = _grasp_record(cfg, adapt.guiding_finger, None, [])
    scenes = [] if training_scenes is None else training_scenes(provisional)
    count_checks = None if candidate_checks is None else candidate_checks.make(provisional)
    trainer = ResidualTrainer(
        player.task,
        adapt,
        seed=settings.seed,
        primary_qpos=cfg.primary.sim_qpos[p : g + 1],
        cpus=cpus,
        scenes=scenes,
        checks_wanted=0 if candidate_checks is None else candidate_checks.wanted,
    )
    with closing(trainer.candidates()) as offered:  # an error while judging stops the workers
        for candidate in offered:
            if not adapt.judge_whole_episode:
                continue
            ev = candidate.evaluation
            outcome = player.judged(candidate.policy, ev.handover)
            if on_judged is not None:  # before ``final`` is set: ``ev.rank()`` is the grasp phase's
                on_judged(candidate.policy, ev, outcome)
            ev.final = outcome
            if count_checks is not None and outcome.success:
                own = replace(
                    provisional,
                    grasp_end_step=g if ev.handover is None else int(ev.handover),
                    rotation_offset=outcome.rotation_offset,
                )
                ev.checks_held = count_checks(candidate.policy, own)
    result = trainer.result
    best = result.best
    h = g if best is None or best.handover is None else int(best.handover)
    transferred = best is not None and best.final is not None and best.final.success
    if not transferred:  # what went wrong, stage by stage (a judged success needs no excuses)
        notes.extend(_grasp_phase_notes(result, adapt, h, g, rate))
    bound = adapt.stop_max_er_deg
    kept = best.final if transferred and best is not None else None
    if kept is not None and bound is not None and not kept.er_within(bound):
        result.stopped_by = (
            f"{result.stopped_by}; the kept success is {kept.er_deg:.1f} deg off the "
            f"reference's orientation (stop_max_er_deg {bound:g})"
        )
    if candidate_checks is not None and best is not None and best.checks_held is not None:
        result.stopped_by = (
            f"{result.stopped_by}; the kept policy holds {best.checks_held} of "
            f"{candidate_checks.total} drawn check scenes (wanted {candidate_checks.wanted})"
        )
    policy = None if result.kept_primary else result.model
    mode = (
        best.final.rotation_offset if best is not None and best.final is not None else ""
    ) or modes[0]
    episode = player.play(policy, h, mode, render)
    # a judged success's contact may flicker before its grasp counts (SR Follow reads from there on):
    # no drop to report then
    drop = _planning_drop(episode, h, settings.metrics) if h < S - 1 and not transferred else None
    if drop:
        notes.append(drop)
    episode.failure_hints = list(notes)
    return episode, _grasp_record(
        cfg, adapt.guiding_finger, result, notes, handover=h, rotation_offset=mode
    )


def replay_grasp(
    settings,
    demo: Demonstration,
    proposal: Proposal,
    scene: Scene,
    a_primary: np.ndarray,
    grasp: Grasp,
    fine_tune_env_steps: int = 0,
    source_motion: RigidMotion | None = None,
    make_noise=None,
) -> Episode:
    """A stored grasp played on a (moved, perturbed) demonstration without training: the approach on
    its A_primary to its own pre-grasp (the RL-Configurator runs again, it is cheap), ``grasp.model``
    (None: the zero residual) closed loop from the observations of this scene up to the stored
    hand-over step, then the Wrist Trajectory Planner along this demonstration's object trajectory
    in the stored planner mode.  The variants of an entry are made this way
    (:mod:`pkda_datagen.variants`).

    ``source_motion``: the rigid motion that moved the source scene into this one; the policy then
    acts through :class:`~pkda_datagen.adapt.frame.SourceFrame` (it observes and acts as in the
    scene it was trained in).

    ``make_noise()``: each played episode's execution noise (the variants'
    ``execution_noise``, :mod:`pkda_datagen.variants.noise`), or None.

    ``fine_tune_env_steps > 0``: when that episode is no success, the policy is trained on from
    the stored one in this scene for that many PPO env steps (:func:`fine_tune_residual`) and the
    episode played again; the better judged of the two is returned.
    """
    player = EpisodePlayer.build(settings, demo, proposal, scene, a_primary)
    notes = list(player.cfg.notes)
    if player.task is None:
        episode = player.play_primary()
        episode.failure_hints = notes or ["no pre-grasp found"]
        return episode
    plan, h = stored_grasp_replay(settings, grasp)
    frame = source_frame(player.task, source_motion)
    outcome, verdict, episode = player.judged_episode(
        through_frame(grasp.model, frame), h, plan, make_noise
    )
    if fine_tune_env_steps > 0 and grasp.model is not None and not verdict.success:
        tuned = fine_tune_residual(
            player.task, grasp.model, settings.adapt, fine_tune_env_steps, settings.seed, frame
        )
        tuned_outcome, tuned_verdict, tuned_episode = player.judged_episode(
            through_frame(tuned, frame), h, plan, make_noise
        )
        better = judged_rank(tuned_outcome) > judged_rank(outcome)
        notes.append(
            f"fine-tuned the residual for {fine_tune_env_steps} env steps in this scene: "
            + ("kept, " if better else "not kept, ")
            + ("a success" if tuned_verdict.success else "no success")
        )
        if better:
            episode, verdict = tuned_episode, tuned_verdict
    handover = clipped_handover(player.task, h)
    if handover < player.num_steps - 1 and not verdict.success:
        drop = _planning_drop(episode, handover, settings.metrics)
        if drop:
            notes.append(drop)
    episode.failure_hints = notes
    return episode


def stored_grasp_replay(settings, grasp: Grasp) -> tuple[PlannerSettings, int | None]:
    """How a stored grasp is replayed: the entry's planner in the grasp's rotation-offset mode (the
    planner's first mode when none was stored) and the stored hand-over step (None without a
    pre-grasp)."""
    mode = grasp.rotation_offset or rotation_offset_modes(settings.plan)[0]
    plan = settings.plan.in_mode(mode)
    return plan, None if grasp.pregrasp_step is None else int(grasp.grasp_end_step)


def fine_tune_residual(task: GraspTask, model, adapt, env_steps: int, seed: int, frame=None):
    """A copy of ``model`` (an SB3 PPO residual policy) trained on in ``task``'s residual env for
    ``env_steps`` (at least one rollout of ``adapt.n_steps``), one env in this process, rewards
    normalised as in training (:mod:`pkda_datagen.adapt.train`), seen through ``frame`` (a
    :class:`~pkda_datagen.adapt.frame.SourceFrame`, or None).  ``model`` is left as it was."""
    import torch
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from pkda_datagen.adapt.train import continued_learner, make_env

    torch.set_num_threads(1)
    torch.manual_seed(seed)
    make = make_env(task, seed)
    if frame is not None:
        from pkda_datagen.adapt.frame import SourceFrameEnv

        plain = make
        make = lambda: SourceFrameEnv(plain(), frame)  # noqa: E731
    env = VecNormalize(DummyVecEnv([make]), norm_obs=False, norm_reward=True, gamma=adapt.gamma)
    tuned = continued_learner(model, env)
    tuned.learn(total_timesteps=int(env_steps), reset_num_timesteps=False)
    return tuned
