"""The robust residual: the source's learned grasp trained on over varied scenes, for its variants.

Ours, not the paper's; off by default (``variants.robust_env_steps: 0``).  ContactAdapt trains the
residual policy on one scene and stops at its first judged success, so the stored policy is the
first one that works from exactly that start.  Its variants replay it from other starts
(:mod:`pkda_datagen.variants`), and most of the failing ones are lost in the grasp
(``docs/variants.md``).  With ``variants.robust_env_steps: N`` the source entry's trained policy is
trained on for N PPO env steps in a :class:`~pkda_datagen.adapt.mixture.SceneMixtureEnv` over the
source scene and ``variants.robust_scenes`` variant scenes drawn from the entry's variant ranges
(each seen through its :class:`~pkda_datagen.adapt.frame.SourceFrame`, as a variant replays it).

Which policy the variants get: the training is evaluated at the start and after every quarter of
the budget, each time by playing the source demonstration and ``variants.robust_checks`` further
draws as whole judged episodes, exactly as variants are played.  The checkpoint with the most
successes (the source's counted like a check's; on a tie the earlier) is kept as
``Grasp.variant_model``; the starting policy wins when nothing beats it (``variant_model`` stays
None).  The training and check draws come from their own streams
(:func:`~pkda_datagen.variants.settings.sample_robust_draws`), so the variants the benchmark
counts are never the ones a checkpoint was chosen on.  The source entry's own episode is the one
its training made: it does not change.

``variants.robust_from_start`` (ours, off by default) trains over the same drawn scenes from the
start instead: ContactAdapt's own PPO runs in the scene mixture (:func:`training_scenes`, handed
to :func:`~pkda_datagen.adapt.transfer.pkda_transfer`), its candidates judged on the source as
always, so the source's episode and the stored policy both come from that training.

``variants.robust_stop_checks: k`` (ours, off by default) changes when ContactAdapt stops instead:
each candidate that succeeds on the source is also played on the ``variants.robust_checks`` draws of
the check stream (:func:`candidate_checks`), and training goes on past the first success, within
``adapt.max_env_steps``, until a success holds k of them; the success that holds the most is kept.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from pkda_datagen.adapt.env import GraspTask
from pkda_datagen.adapt.frame import SourceFrame, source_frame, through_frame
from pkda_datagen.adapt.player import EpisodePlayer
from pkda_datagen.adapt.transfer import CandidateChecks, TrainingScenes, stored_grasp_replay
from pkda_datagen.demo import Demonstration
from pkda_datagen.manifest import Entry
from pkda_datagen.records import Grasp, Proposal
from pkda_datagen.variants.settings import (
    ROBUST_CHECK_STREAM,
    ROBUST_TRAINING_STREAM,
    VariantParams,
    sample_robust_draws,
)

log = logging.getLogger("pkda_datagen")

#: How many times the robust training is evaluated after its start (every quarter of the budget).
CHECKPOINTS = 4


@dataclass
class VariantCase:
    """One drawn scene, ready to play: its player (None task: no pre-grasp was found in it) and the
    frame the stored policy acts through (None: the scene is not moved)."""

    params: VariantParams
    player: EpisodePlayer
    frame: SourceFrame | None

    @property
    def playable(self) -> bool:
        return self.player.task is not None


@dataclass
class RobustResult:
    """What the robust training did: ``model`` the chosen checkpoint (None: the starting policy won),
    and per evaluation the env steps trained and the successes over the source and the checks."""

    model: object | None
    env_steps: int
    seconds: float
    scenes: int
    checks: int
    successes_at: list[tuple[int, int]] = field(default_factory=list)

    def note(self) -> str:
        steps = ", ".join(f"{n} at {s} steps" for s, n in self.successes_at)
        kept = "the starting policy kept" if self.model is None else "a trained checkpoint kept"
        return (
            f"robust residual: {self.env_steps} env steps over {self.scenes} scenes in "
            f"{self.seconds:.0f} s; successes of {self.checks + 1} checked episodes: {steps}; {kept}"
        )


def variant_case(
    entry: Entry,
    parent_demo: Demonstration,
    parent_proposal: Proposal,
    grasp: Grasp,
    params: VariantParams,
) -> VariantCase:
    """The variant ``params`` of ``entry`` made as a variant entry makes it
    (:func:`~pkda_datagen.variants.stages.variant_inputs`), with its player built."""
    from pkda_datagen.pipeline import primary_in_scene_order
    from pkda_datagen.variants.stages import moved_by, variant_inputs

    _, demo, proposal, scene = variant_inputs(entry, params, parent_demo, parent_proposal, grasp)
    player = EpisodePlayer.build(
        entry.settings, demo, proposal, scene, primary_in_scene_order(proposal, scene)
    )
    frame = None if player.task is None else source_frame(player.task, moved_by(demo))
    return VariantCase(params, player, frame)


def _judged_success(case: VariantCase, policy, grasp: Grasp) -> bool:
    """Whether ``policy`` (None: the zero residual) holds ``case``, played as a variant is played
    (:func:`~pkda_datagen.adapt.transfer.replay_grasp`)."""
    if not case.playable:
        return False
    plan, handover = stored_grasp_replay(case.player.settings, grasp)
    _, verdict, _ = case.player.judged_episode(through_frame(policy, case.frame), handover, plan)
    return bool(verdict.success)


def _training_cases(
    entry: Entry, demo: Demonstration, proposal: Proposal, grasp: Grasp
) -> list[VariantCase]:
    """The robust training's drawn scenes (its own seed stream); :func:`scenes_of` keeps those with
    a pre-grasp."""
    variants = entry.settings.variants
    draws = sample_robust_draws(variants, entry.id, ROBUST_TRAINING_STREAM, variants.robust_scenes)
    return [variant_case(entry, demo, proposal, grasp, p) for p in draws]


def scenes_of(cases: list[VariantCase]) -> list[tuple[GraspTask, SourceFrame | None]]:
    """The grasp tasks of the playable ``cases`` (those with a pre-grasp) and the frames their
    policy acts through."""
    return [(c.player.task, c.frame) for c in cases if c.player.task is not None]


def training_scenes(entry: Entry, demo: Demonstration, proposal: Proposal) -> TrainingScenes:
    """``variants.robust_from_start``: the scenes ContactAdapt's PPO trains in beside the source's,
    made once the source's pre-grasp is chosen (the argument, a provisional grasp record)."""

    def make(grasp: Grasp) -> list[tuple[GraspTask, SourceFrame | None]]:
        scenes = scenes_of(_training_cases(entry, demo, proposal, grasp))
        log.info(
            "entry %s: ContactAdapt trains over the source scene and %d drawn scenes",
            entry.id,
            len(scenes),
        )
        return scenes

    return make


def candidate_checks(entry: Entry, demo: Demonstration, proposal: Proposal) -> CandidateChecks:
    """``variants.robust_stop_checks``: the check stream's ``variants.robust_checks`` drawn scenes,
    made once the source's pre-grasp is chosen, and how many of them a candidate holds, each played
    as a variant is played."""
    variants = entry.settings.variants

    def make(grasp: Grasp):
        cases: list[VariantCase] = []  # made at the first success: most trainings need none

        def count(policy, own: Grasp) -> int:
            if not cases:
                draws = sample_robust_draws(
                    variants, entry.id, ROBUST_CHECK_STREAM, variants.robust_checks
                )
                cases.extend(variant_case(entry, demo, proposal, grasp, p) for p in draws)
                playable = sum(c.playable for c in cases)
                if playable < variants.robust_stop_checks:
                    log.warning(
                        "entry %s: only %d of %d check scenes have a pre-grasp, fewer than "
                        "variants.robust_stop_checks (%d): training runs to its step budget",
                        entry.id,
                        playable,
                        len(cases),
                        variants.robust_stop_checks,
                    )
            held = sum(_judged_success(case, policy, own) for case in cases)
            log.info(
                "entry %s: a source success holds %d of %d check scenes", entry.id, held, len(cases)
            )
            return held

        return count

    return CandidateChecks(variants.robust_stop_checks, variants.robust_checks, make)


def robust_residual(
    entry: Entry,
    demo: Demonstration,
    proposal: Proposal,
    grasp: Grasp,
    cpus: int | None = None,
) -> RobustResult:
    """Train ``grasp.model`` on over the entry's varied scenes (see the module docstring); ``entry``
    is the source entry as the transfer stage sees it.  ``grasp.model`` itself is left as it was.
    When the primary trajectory transferred untrained (``grasp.model`` None) the training starts
    from the zero residual, as ContactAdapt's does."""
    import torch

    from pkda_datagen.adapt.mixture import mixture_env_thunk
    from pkda_datagen.adapt.train import (
        continued_learner,
        default_cores,
        new_residual_learner,
        residual_vec_env,
    )

    if grasp.pregrasp_step is None:
        raise ValueError(f"entry {entry.id!r}: no pre-grasp, so no residual policy to make robust")
    start = time.perf_counter()
    settings = entry.settings
    variants, adapt = settings.variants, settings.adapt
    source = variant_case(entry, demo, proposal, grasp, VariantParams(index=-1))
    training = [source, *_training_cases(entry, demo, proposal, grasp)]
    checks = [source] + [
        variant_case(entry, demo, proposal, grasp, p)
        for p in sample_robust_draws(
            variants, entry.id, ROBUST_CHECK_STREAM, variants.robust_checks
        )
    ]
    playable = [c for c in training if c.playable]
    result = RobustResult(None, 0, 0.0, len(playable), variants.robust_checks)
    if not playable:
        result.seconds = time.perf_counter() - start
        return result

    def successes(policy) -> int:
        return sum(_judged_success(case, policy, grasp) for case in checks)

    best = successes(grasp.model)
    result.successes_at.append((0, best))
    n_envs = adapt.n_envs or max(1, cpus or default_cores())
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    torch.manual_seed(settings.seed)
    fns = [mixture_env_thunk(scenes_of(playable), settings.seed + i) for i in range(n_envs)]
    env = residual_vec_env(fns, settings.seed, adapt.gamma)
    try:
        if grasp.model is None:  # the primary transferred untrained: start from the zero residual
            from pkda_datagen.adapt.standardize import observation_scale_for

            task = source.player.task
            scale = None if task is None else observation_scale_for(task, adapt)
            learner = new_residual_learner(env, adapt, settings.seed, scale)
        else:
            learner = continued_learner(grasp.model, env)
        rollout = adapt.n_steps * n_envs
        chunk = max(
            rollout, int(np.ceil(variants.robust_env_steps / CHECKPOINTS / rollout)) * rollout
        )
        trained = 0
        while trained < variants.robust_env_steps:
            learner.learn(total_timesteps=chunk, reset_num_timesteps=False)
            trained += chunk
            count = successes(learner)
            result.successes_at.append((trained, count))
            if count > best:
                best, result.model = count, continued_learner(learner)
        result.env_steps = trained
    finally:
        env.close()
        torch.set_num_threads(threads)
    result.seconds = time.perf_counter() - start
    log.info("entry %s: %s", entry.id, result.note())
    return result


def wants_robust(entry: Entry, grasp: Grasp | None) -> bool:
    """Whether the source entry's grasp gets a robust residual: it has variants, the setting is on and
    ContactAdapt found a pre-grasp to start a residual policy from."""
    variants = entry.settings.variants
    return (
        entry.variant is None
        and variants.count > 0
        and variants.robust_env_steps > 0
        and grasp is not None
        and grasp.pregrasp_step is not None
    )


def _trains_for_variants(entry: Entry) -> bool:
    """A source entry of the pkda pipeline with variants: one whose ContactAdapt training the
    variant settings can change."""
    return (
        entry.variant is None
        and entry.settings.pipeline == "pkda"
        and entry.settings.variants.count > 0
    )


def wants_robust_stop(entry: Entry) -> bool:
    """Whether ContactAdapt trains this entry on until a source success holds drawn check scenes
    (``variants.robust_stop_checks``)."""
    return _trains_for_variants(entry) and entry.settings.variants.robust_stop_checks > 0


def wants_robust_from_start(entry: Entry) -> bool:
    """Whether ContactAdapt trains this entry over drawn scenes (``variants.robust_from_start``)."""
    return _trains_for_variants(entry) and entry.settings.variants.robust_from_start
