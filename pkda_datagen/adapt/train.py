"""RL-Trainer (paper A.4): PPO on the residual grasp env.

- stable-baselines3 PPO, ``MlpPolicy`` (``net_arch`` for policy and value),
  batch 64, gamma 0.995, clip 0.3 (the paper's); ``n_steps``, ``n_epochs``,
  learning rate, GAE lambda are SB3-style choices in :class:`AdaptSettings`.
- ``SubprocVecEnv`` over ``n_envs`` workers (all cores by default), each with
  ``torch.set_num_threads(1)``; the learner in the main process uses one thread
  too while training (measured here: with 2 threads a forward pass of the MLP took
  40 ms instead of 0.1 ms once the workers were busy).
- The residual starts at zero: the last layer of the action net is zeroed
  (weights and bias), so the deterministic policy outputs ``delta_a = 0`` and
  the first evaluation reproduces the primary trajectory; ``log_std_init``
  keeps the first exploration small.  :func:`train_residual` checks this and
  reports the deviation (``zero_residual_error_m``).
- Budget: ``max_env_steps`` and ``max_train_seconds``, extended by
  ``extra_env_steps`` / ``extra_train_seconds`` while the best evaluation is not
  yet a (judged) success: grasped, held and TSR (:attr:`Evaluation.succeeded`), up to
  ``extra_rounds`` times (each round a fresh learner with ``extra_budget: restart``).  After every
  ``eval_every_rollouts`` PPO rollouts (and once before learning) the policy is
  evaluated deterministically in the main process (the learner is trained
  rollout by rollout, ``learn(reset_num_timesteps=False)``, and evaluated
  between them, so the wall-clock safety net is checked there too); training stops as soon as
  an evaluation *reaches the target*: at some step the object is held with HT
  within ``target_tolerance_m`` of o_target, it is held within that tolerance
  for an uninterrupted ``touch_hold_s`` (SR Grasp's hold), and the last state
  of the grasp phase is a valid hand-over (:func:`~pkda_datagen.adapt.candidate.handover_step`: held with HT
  (thumb plus another distal phalanx) for the last ``handover_stable_s``, and
  lifted) (ours: the planner takes over a *stable* grasp, Method D's T_grasp;
  a primary trajectory that touches the target and drops the object before the
  hand-over is trained on, since a policy that touches the target for one step
  and ends the phase with a momentary thumb-only contact drops the object right
  after the hand-over; see ``docs/contactadapt.md``).
- Which policy is returned (ours; the paper is silent on a budget that runs
  out).  Every evaluation, the zero residual (the primary, evaluated before
  learning) included, is ranked by :meth:`Evaluation.rank`.  :class:`ResidualTrainer`
  yields every evaluation with a valid hand-over or a sustained touch as a
  :class:`~pkda_datagen.adapt.candidate.Candidate`; its caller (the full transfer)
  plays it on as the *whole* episode
  (approach, this policy, the Wrist Trajectory Planner to the end of the
  demonstration) and judges it with the paper's metrics; the judged outcome ranks
  first (transfer success with SR Follow, transfer success, SR Grasp, TSR,
  SR Follow), because a policy that reaches the target in the grasp phase and
  loses the object to the planner gives nothing to export.  SR Follow ranks on
  top since TSR's DTW on intention labels forgives a late drop (a thrown object
  can pass TSR), and such a rollout is poor training data.  Training then stops
  at the first transfer success that follows, rather than at the first
  *reached*, and a primary trajectory that already does is kept untrained.
  After the judged outcome: *reached* as above; *touched*: held (the judge's
  "held": a hand geom touches the object, the table does not) within
  ``target_tolerance_m`` of o_target for an uninterrupted ``touch_hold_s``
  (SR Grasp's criterion); *handover*: some state of the grasp phase at or
  after the first touch (anywhere when it never touched) is a valid hand-over
  to the planner (:func:`~pkda_datagen.adapt.candidate.handover_step`).  The return only breaks ties, since
  a policy can earn return (contact and imitation terms) while losing the
  object that the primary lifted.  When nothing beats the primary the zero
  residual is returned (``TrainResult.kept_primary``).
- Returns are normalised for the learner (SB3 ``VecNormalize``, rewards only,
  running std of the discounted return): the unified reward spans 0 to ~300 per
  step, and unscaled the value targets reach 10^4.  The reward itself is the
  paper's; evaluation and the Verdict never see the scaling.  Observations are
  not normalised, so the policy needs no extra statistics at inference.
- Seeded: PPO, the env seeds and torch come from ``seed``.
"""

from __future__ import annotations

import copy
import os
import time
from collections.abc import Callable, Generator, Iterator, Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import TYPE_CHECKING

import numpy as np

from pkda_datagen.adapt.candidate import Candidate, Evaluation, evaluate
from pkda_datagen.adapt.env import GraspTask, ResidualGraspEnv
from pkda_datagen.adapt.settings import AdaptSettings
from pkda_datagen.progress_notes import progress_note

if TYPE_CHECKING:
    from pkda_datagen.adapt.frame import SourceFrame
    from pkda_datagen.adapt.standardize import ObservationScale


class StopReason(str, Enum):
    """Why :func:`train_residual` stopped; the value is the text reports show (``Grasp.stopped_by``)."""

    NO_BUDGET = "no budget"
    PRIMARY_TRANSFERS = "primary trajectory transfers"
    PRIMARY_REACHES = "primary trajectory reaches the target"
    ENV_STEP_BUDGET = "env step budget"
    EXTENDED_ENV_STEP_BUDGET = "extended env step budget"
    WALL_CLOCK_BUDGET = "wall-clock budget"
    SUCCESS_IN_EXTRA_TIME = "transfer success in the extra budget"
    TRANSFER_SUCCESS = "transfer success, followed"
    REACHED_TARGET = "reached the target"

    def __str__(self) -> str:
        return self.value


# the stops after which a task still failing gets another extra round: its step budget ran out (the
# wall-clock safety net and the successes end training); tools/extra_rounds_rows.py reads rows by it
EXTRA_ROUND_AFTER = frozenset({StopReason.ENV_STEP_BUDGET, StopReason.EXTENDED_ENV_STEP_BUDGET})


@dataclass
class TrainResult:
    model: object | None
    env_steps: int
    seconds: float
    best: Evaluation | None
    evaluations: list[Evaluation] = field(default_factory=list)
    zero_residual_error_m: float = float("nan")
    stopped_by: StopReason | str = ""
    kept_primary: bool = False


@dataclass
class _Search:
    """The state of one training's search for the best policy: the best evaluation so far and its
    parameters, and why the search stopped.  Every evaluation is offered to :meth:`consider`."""

    best: Evaluation
    best_params: dict
    started_s: float
    stopped_by: StopReason = StopReason.ENV_STEP_BUDGET
    succeeded_at_s: float = 0.0
    steps_before: int = 0  # env steps of the learners before the current one (a restart)
    checks_wanted: int = 0  # a success must also hold this many check scenes to stop (0: any)
    max_er_deg: float | None = None  # ... and have an Er this small (adapt.stop_max_er_deg)
    rounds: int = 0  # extra budget rounds granted so far (adapt.extra_rounds)

    def rank(self, ev: Evaluation) -> tuple:
        """:meth:`Evaluation.rank`, with the successes of smaller Er first after the check scenes
        they hold when ``max_er_deg`` is set (unchanged when it is not)."""
        return search_rank(ev, self.max_er_deg)

    def enough(self, ev: Evaluation) -> bool:
        return enough(ev, self.checks_wanted, self.max_er_deg)

    def consider(self, ev: Evaluation, params: Callable[[], dict]) -> None:
        """Keep ``ev`` (and ``params()``) when it ranks above the best; note a success."""
        if self.rank(ev) > self.rank(self.best):
            if ev.succeeded and not self.best.succeeded:
                self.succeeded_at_s = time.perf_counter() - self.started_s
            self.best = ev
            self.best_params = params()
        if self.enough(ev):  # else a budget ends the search, and says so
            self.stopped_by = (
                StopReason.TRANSFER_SUCCESS if ev.final is not None else StopReason.REACHED_TARGET
            )

    def keep_going(self, settings: AdaptSettings) -> bool:
        """False once the best is a success that ends the search (:meth:`enough`), or the
        wall-clock safety net (longer while none does) ran out."""
        # the extra seconds are for a task still failing, or for one whose success does not end
        # training yet (adapt.stop_max_er_deg): its learner trains its step budget out
        extended = not self.enough(self.best)
        rounds = max(1, self.rounds)  # each round granted brings its own extra seconds
        seconds = settings.max_train_seconds + (
            settings.extra_train_seconds * rounds if extended else 0.0
        )
        if time.perf_counter() - self.started_s > seconds:
            late = self.best.succeeded and self.succeeded_at_s > settings.max_train_seconds
            # a success found on the extra time ends training at once: the base time is spent
            self.stopped_by = (
                StopReason.SUCCESS_IN_EXTRA_TIME if late else StopReason.WALL_CLOCK_BUDGET
            )
            return False
        return not self.enough(self.best)


def _note_steps(env_steps: int, budget: int, succeeded: bool) -> None:
    """PPO's progress for the progress bar (not kept in the entry's log: it comes every evaluation)."""
    found = ", a success found" if succeeded else ""
    progress_note(f"PPO {env_steps:,} of {budget:,} env steps{found}")


def enough(ev: Evaluation, checks_wanted: int, max_er_deg: float | None = None) -> bool:
    """Whether ``ev`` ends the search: a success that holds ``checks_wanted`` check scenes and, when
    judged and ``max_er_deg`` is set, has an Er of at most that."""
    if not ev.succeeded or (ev.checks_held or 0) < checks_wanted:
        return False
    return ev.final is None or ev.final.er_within(max_er_deg)


def search_rank(ev: Evaluation, max_er_deg: float | None) -> tuple:
    """How the search ranks ``ev`` (larger first): :meth:`Evaluation.rank`; with ``max_er_deg``
    set, a judged success of smaller Er ranks above another after the check scenes they hold (the
    rest keep their order)."""
    rank = ev.rank()
    if max_er_deg is None:
        return rank
    final = ev.final
    closeness = final.closeness() if final is not None and final.success else -np.inf
    return (*rank[:2], closeness, *rank[2:])


def make_env(task: GraspTask, seed: int):
    def thunk():
        import torch

        torch.set_num_threads(1)
        env = ResidualGraspEnv(task, noisy_starts=True)
        env.reset(seed=seed)
        return env

    return thunk


def zero_residual_policy(model) -> None:
    """Zero the last layer of the action net (weights and bias): mean action 0."""
    import torch

    with torch.no_grad():
        model.policy.action_net.weight.zero_()
        model.policy.action_net.bias.zero_()


def default_cores() -> int:
    """All the machine's cores: the PPO workers of an entry that was given no CPU budget."""
    return max(1, os.cpu_count() or 1)


def _first_residual_error(primary_qpos: np.ndarray | None, ev: Evaluation) -> float:
    """Largest |qpos| difference between ``ev`` and the primary trajectory (NaN: none given)."""
    if primary_qpos is None:
        return float("nan")
    n = min(len(primary_qpos), len(ev.sim_qpos))
    return float(np.abs(ev.sim_qpos[:n] - primary_qpos[:n]).max())


class ResidualTrainer:
    """PPO on the residual grasp env, driven by its caller one candidate policy at a time.

    :meth:`candidates` trains and yields every :class:`Candidate` that has a grasp worth playing
    on (:attr:`Evaluation.worth_judging`).  The caller may judge it as a whole episode and set
    ``candidate.evaluation.final`` before asking for the next one; the trainer then ranks it
    (:meth:`Evaluation.rank`), stops at the first success and decides on the extra budget.  The
    trainer itself knows nothing of the planner.  :attr:`result` is the outcome once the
    generator is exhausted.

    Example (what :func:`~pkda_datagen.adapt.transfer.pkda_transfer` does)::

        trainer = ResidualTrainer(task, settings, seed=0)
        for candidate in trainer.candidates():
            candidate.evaluation.final = player.judged(candidate.policy, candidate.evaluation.handover)
        result = trainer.result

    ``cpus``: the cores this entry may use (the runner divides the machine between the entries it
    runs at once); PPO runs ``settings.n_envs`` or that many env workers.  ``primary_qpos (H+1,
    nq)``: the primary rollout of the grasp phase, to check that the zero residual reproduces it.
    ``scenes``: further scenes (grasp task, the frame the policy acts through) that PPO trains in
    beside ``task``, each episode in one drawn at its reset
    (:class:`~pkda_datagen.adapt.mixture.SceneMixtureEnv`; ``variants.robust_from_start``); the
    candidates are evaluated on ``task`` alone, as without them.
    ``checks_wanted`` (``variants.robust_stop_checks``): a judged success ends training only when
    the caller found it holding that many drawn check scenes (``Evaluation.checks_held``); the
    search goes on within ``settings.max_env_steps`` and keeps the success that holds the most.
    """

    def __init__(
        self,
        task: GraspTask,
        settings: AdaptSettings,
        seed: int = 0,
        primary_qpos: np.ndarray | None = None,
        cpus: int | None = None,
        scenes: Sequence[tuple[GraspTask, SourceFrame | None]] = (),
        checks_wanted: int = 0,
    ) -> None:
        self.task = task
        self.checks_wanted = checks_wanted
        self.settings = settings
        self.seed = seed
        self.primary_qpos = primary_qpos
        self.scenes = list(scenes)
        self.n_envs = settings.n_envs or max(1, cpus or default_cores())
        self._result: TrainResult | None = None
        self.scale: ObservationScale | None = None  # set by candidates() (observation_scaling)

    @property
    def result(self) -> TrainResult:
        if self._result is None:
            raise RuntimeError("ResidualTrainer.result is known once candidates() is exhausted")
        return self._result

    def _evaluate(self, eval_env: ResidualGraspEnv, policy) -> Evaluation:
        s = self.settings
        return evaluate(policy, eval_env, s.touch_hold_s, s.handover_stable_s)

    def candidates(self) -> Generator[Candidate, None, None]:
        import torch

        settings = self.settings
        start = time.perf_counter()
        eval_env = ResidualGraspEnv(self.task)
        zero = self._evaluate(eval_env, None)
        if zero.worth_judging:
            yield Candidate(None, zero)
        zero_err = _first_residual_error(self.primary_qpos, zero)
        if (
            enough(zero, self.checks_wanted, settings.stop_max_er_deg)
            or settings.max_env_steps == 0
        ):
            why = StopReason.NO_BUDGET
            if zero.succeeded:
                why = (
                    StopReason.PRIMARY_TRANSFERS
                    if zero.final is not None
                    else StopReason.PRIMARY_REACHES
                )
            self._result = TrainResult(
                None, 0, time.perf_counter() - start, zero, [zero], zero_err, why, True
            )
            return
        threads = torch.get_num_threads()
        torch.set_num_threads(1)  # a 2x256 MLP gains nothing from threads; spinning OpenMP
        # threads starve the workers
        from pkda_datagen.adapt.standardize import observation_scale_for

        self.scale = observation_scale_for(self.task, settings)
        model, venv = self._new_learner(self.seed)
        try:
            first = self._evaluate(eval_env, model)
            if first.handover == zero.handover and np.array_equal(first.sim_qpos, zero.sim_qpos):
                first.final = zero.final  # the same grasp phase gives the same whole episode
                first.checks_held = zero.checks_held
            elif first.worth_judging:
                yield Candidate(model, first)
            zero_err = max(zero_err, _first_residual_error(self.primary_qpos, first))
            evaluations = [zero, first]
            search = _Search(
                best=first,
                best_params=copy.deepcopy(model.policy.state_dict()),
                started_s=start,
                checks_wanted=self.checks_wanted,
                max_er_deg=settings.stop_max_er_deg,
            )
            if zero.succeeded and search.rank(zero) > search.rank(first):
                # a success of the primary that held too few check scenes or was too far off
                search.best = zero

            def learn(learner, env_steps: int) -> Iterator[Candidate]:
                """Train ``learner`` for ``env_steps`` (whole rollouts), evaluating it after every
                ``eval_every_rollouts`` rollouts, until the budget is spent or the search stops."""
                rollout = settings.n_steps * self.n_envs
                end = learner.num_timesteps + env_steps
                while learner.num_timesteps < end and search.keep_going(settings):
                    chunk = min(settings.eval_every_rollouts * rollout, end - learner.num_timesteps)
                    learner.learn(total_timesteps=chunk, reset_num_timesteps=False)
                    ev = self._evaluate(eval_env, learner)
                    ev.env_steps_at = search.steps_before + int(learner.num_timesteps)
                    _note_steps(ev.env_steps_at, search.steps_before + end, search.best.succeeded)
                    if ev.worth_judging:
                        yield Candidate(learner, ev)
                    evaluations.append(ev)
                    search.consider(ev, lambda: copy.deepcopy(learner.policy.state_dict()))

            yield from learn(model, settings.max_env_steps)
            extra_rounds = settings.extra_rounds if settings.extra_env_steps else 0
            for round_ in range(1, extra_rounds + 1):
                if search.best.succeeded or search.stopped_by not in EXTRA_ROUND_AFTER:
                    # a success, or the wall-clock safety net, ends the extra rounds
                    break
                search.stopped_by = StopReason.EXTENDED_ENV_STEP_BUDGET
                search.rounds = round_
                if settings.extra_budget == "restart":
                    search.steps_before += int(model.num_timesteps)
                    venv.close()
                    model, venv = self._new_learner(
                        self.seed + round_ * settings.restart_seed_offset
                    )
                yield from learn(model, settings.extra_env_steps)
            env_steps = search.steps_before + int(model.num_timesteps)
        finally:
            venv.close()
            torch.set_num_threads(threads)
        model.policy.load_state_dict(search.best_params)
        self._result = TrainResult(
            model,
            env_steps,
            time.perf_counter() - start,
            search.best,
            evaluations,
            zero_err,
            search.stopped_by,
            kept_primary=search.best is first or search.best is zero,
        )

    def _new_learner(self, learner_seed: int):
        """A fresh PPO learner with its workers, its residual zeroed (the first rollouts replay the
        primary)."""
        import torch

        settings, n_envs = self.settings, self.n_envs
        torch.manual_seed(learner_seed)
        if self.scenes:
            from pkda_datagen.adapt.mixture import mixture_env_thunk

            scenes = [(self.task, None), *self.scenes]
            fns = [mixture_env_thunk(scenes, learner_seed + i) for i in range(n_envs)]
        else:
            fns = [make_env(self.task, learner_seed + i) for i in range(n_envs)]
        normalized = residual_vec_env(fns, learner_seed, settings.gamma)
        learner = new_residual_learner(normalized, settings, learner_seed, self.scale)
        return learner, normalized


def residual_vec_env(env_fns: list, seed: int, gamma: float):
    """The PPO workers of a residual training: one process per env (forked) when there are several,
    seeded with ``seed``, rewards normalised by the running std of the discounted return (see the
    module docstring).  The caller closes it."""
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

    workers = (
        SubprocVecEnv(env_fns, start_method="fork") if len(env_fns) > 1 else DummyVecEnv(env_fns)
    )
    workers.seed(seed)
    return VecNormalize(workers, norm_obs=False, norm_reward=True, gamma=gamma)


def continued_learner(model, env=None):
    """A copy of the SB3 PPO ``model`` that trains on in ``env`` (None: a copy to keep), loaded from
    its saved bytes (load, not ``set_env``: the env count may differ), with no log folder."""
    import io

    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger

    saved = io.BytesIO()
    model.save(saved)
    saved.seek(0)
    learner = PPO.load(saved, env=env, device="cpu")
    learner.set_logger(Logger(folder=None, output_formats=[]))  # no log folder left in /tmp
    return learner


def new_residual_learner(
    env, settings: AdaptSettings, seed: int, scale: ObservationScale | None = None
):
    """A fresh SB3 PPO learner on ``env`` with the paper's and the manifest's PPO settings, its
    residual zeroed (:func:`zero_residual_policy`) and no log folder.  ``scale``: the observation
    standardisation built into the policy (``adapt.observation_scaling: primary``; None: raw
    inputs); asked for by the settings, it must be given."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger

    policy_kwargs: dict = {
        "net_arch": list(settings.net_arch),
        "log_std_init": settings.log_std_init,
    }
    if settings.observation_scaling == "primary":
        if scale is None:
            raise ValueError(
                "adapt.observation_scaling is 'primary' but no ObservationScale was given"
            )
        from pkda_datagen.adapt.standardize import standardized_policy_kwargs

        policy_kwargs.update(standardized_policy_kwargs(scale, settings.observation_clip))

    learner = PPO(
        "MlpPolicy",
        env,
        n_steps=settings.n_steps,
        batch_size=settings.batch_size,
        n_epochs=settings.n_epochs,
        gamma=settings.gamma,
        gae_lambda=settings.gae_lambda,
        clip_range=settings.clip_range,
        learning_rate=settings.learning_rate,
        seed=seed,
        verbose=0,
        device="cpu",
        policy_kwargs=policy_kwargs,
    )
    learner.set_logger(
        Logger(folder=None, output_formats=[])
    )  # SB3's default logger leaves a folder per run in /tmp
    zero_residual_policy(learner)
    return learner


def train_residual(
    task: GraspTask,
    settings: AdaptSettings,
    seed: int = 0,
    primary_qpos: np.ndarray | None = None,
    cpus: int | None = None,
) -> TrainResult:
    """Train the residual policy for ``task`` ranking candidates on the grasp phase alone (no
    whole-episode judge: :class:`ResidualTrainer` for that)."""
    trainer = ResidualTrainer(task, settings, seed, primary_qpos, cpus)
    for _ in trainer.candidates():
        continue
    return trainer.result
