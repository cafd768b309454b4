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
  yet a (judged) success: grasped, held and TSR (:attr:`Evaluation.succeeded`).  After every
  ``eval_every_rollouts`` PPO rollouts (and once before learning) the policy is
  evaluated deterministically in the main process; training stops as soon as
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
  learning) included, is ranked by :meth:`Evaluation.rank`.  When the caller
  passes ``final_judge`` (the full transfer does), an evaluation with a valid
  hand-over or a sustained touch is also played on as the *whole* episode
  (approach, this policy, the Wrist Trajectory Planner to the end of the
  demonstration) and judged with the paper's metrics; the judged outcome ranks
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
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from pkda_datagen.adapt.candidate import Evaluation, FinalOutcome, evaluate
from pkda_datagen.adapt.env import GraspTask, ResidualGraspEnv
from pkda_datagen.adapt.settings import AdaptSettings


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
    rollouts: int = 0
    succeeded_at_s: float = 0.0
    steps_before: int = 0  # env steps of the learners before the current one (a restart)

    def consider(self, ev: Evaluation, params: Callable[[], dict]) -> None:
        """Keep ``ev`` (and ``params()``) when it ranks above the best; note a success."""
        if ev.rank() > self.best.rank():
            if ev.succeeded and not self.best.succeeded:
                self.succeeded_at_s = time.perf_counter() - self.started_s
            self.best = ev
            self.best_params = params()
        if ev.succeeded:
            self.stopped_by = (
                StopReason.TRANSFER_SUCCESS if ev.final is not None else StopReason.REACHED_TARGET
            )

    def keep_going(self, settings: AdaptSettings) -> bool:
        """False once the best is a success, or the wall-clock safety net (longer while still failing) ran out."""
        extended = not self.best.succeeded  # the extra budget is only for a task still failing
        seconds = settings.max_train_seconds + (settings.extra_train_seconds if extended else 0.0)
        if time.perf_counter() - self.started_s > seconds:
            late = self.best.succeeded and self.succeeded_at_s > settings.max_train_seconds
            # a success found on the extra time ends training at once: the base time is spent
            self.stopped_by = (
                StopReason.SUCCESS_IN_EXTRA_TIME if late else StopReason.WALL_CLOCK_BUDGET
            )
            return False
        return not self.best.succeeded


def make_env(task: GraspTask, seed: int):
    def thunk():
        import torch

        torch.set_num_threads(1)
        env = ResidualGraspEnv(task)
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


FinalJudge = Callable[[object | None, Evaluation], FinalOutcome]


def train_residual(
    task: GraspTask,
    settings: AdaptSettings,
    seed: int = 0,
    primary_qpos: np.ndarray | None = None,
    final_judge: FinalJudge | None = None,
    cpus: int | None = None,
) -> TrainResult:
    """Train the residual policy for ``task``; ``primary_qpos (H+1, nq)`` to check the zero start.

    ``cpus``: the cores this entry may use (the runner divides the machine between the
    entries it runs at once); PPO runs ``settings.n_envs`` or that many env workers.

    ``final_judge(policy_or_None, evaluation)`` plays the whole episode with that
    policy, handing over at ``evaluation.handover``, and judges it (see the
    module docstring); without it, evaluations rank on the grasp phase alone.
    """
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.vec_env import (
        DummyVecEnv,
        SubprocVecEnv,
        VecNormalize,
    )

    start = time.perf_counter()
    eval_env = ResidualGraspEnv(task)

    def run_eval(policy_model, same_as: Evaluation | None = None) -> Evaluation:
        ev = evaluate(policy_model, eval_env, settings.touch_hold_s, settings.handover_stable_s)
        if final_judge is not None and (ev.handover is not None or ev.touched):
            if (
                same_as is not None
                and ev.handover == same_as.handover
                and np.array_equal(ev.sim_qpos, same_as.sim_qpos)
            ):
                ev.final = (
                    same_as.final
                )  # the same grasp phase gives the same whole episode (deterministic)
            else:
                ev.final = final_judge(policy_model, ev)
        return ev

    zero = run_eval(None)
    zero_err = float("nan")
    if primary_qpos is not None:
        n = min(len(primary_qpos), len(zero.sim_qpos))
        zero_err = float(np.abs(zero.sim_qpos[:n] - primary_qpos[:n]).max())
    if zero.succeeded or settings.max_env_steps == 0:
        why = StopReason.NO_BUDGET
        if zero.succeeded:
            why = (
                StopReason.PRIMARY_TRANSFERS
                if zero.final is not None
                else StopReason.PRIMARY_REACHES
            )
        return TrainResult(
            None, 0, time.perf_counter() - start, zero, [zero], zero_err, why, kept_primary=True
        )

    n_envs = settings.n_envs or max(1, cpus or default_cores())
    threads = torch.get_num_threads()
    torch.set_num_threads(
        1
    )  # a 2x256 MLP gains nothing from threads; spinning OpenMP threads starve the workers

    def new_learner(learner_seed: int):
        """A fresh PPO learner with its workers, its residual zeroed (the first rollouts replay the primary)."""
        torch.manual_seed(learner_seed)
        fns = [make_env(task, learner_seed + i) for i in range(n_envs)]
        workers = SubprocVecEnv(fns, start_method="fork") if n_envs > 1 else DummyVecEnv(fns)
        workers.seed(learner_seed)
        normalized = VecNormalize(workers, norm_obs=False, norm_reward=True, gamma=settings.gamma)
        learner = PPO(
            "MlpPolicy",
            normalized,
            n_steps=settings.n_steps,
            batch_size=settings.batch_size,
            n_epochs=settings.n_epochs,
            gamma=settings.gamma,
            gae_lambda=settings.gae_lambda,
            clip_range=settings.clip_range,
            learning_rate=settings.learning_rate,
            seed=learner_seed,
            verbose=0,
            device="cpu",
            policy_kwargs={
                "net_arch": list(settings.net_arch),
                "log_std_init": settings.log_std_init,
            },
        )
        learner.set_logger(
            Logger(folder=None, output_formats=[])
        )  # SB3's default logger leaves a folder per run in /tmp
        zero_residual_policy(learner)
        return learner, normalized

    model, venv = new_learner(seed)
    first = run_eval(model, same_as=zero)
    if primary_qpos is not None:
        n = min(len(primary_qpos), len(first.sim_qpos))
        zero_err = max(zero_err, float(np.abs(first.sim_qpos[:n] - primary_qpos[:n]).max()))
    evaluations = [zero, first]
    search = _Search(
        best=first, best_params=copy.deepcopy(model.policy.state_dict()), started_s=start
    )

    class _Callback(BaseCallback):
        """Evaluates every ``eval_every_rollouts`` rollouts and stops the learner when the search says so."""

        def _on_step(self) -> bool:
            return search.keep_going(settings)

        def _on_rollout_end(self) -> None:
            search.rollouts += 1
            if search.rollouts % settings.eval_every_rollouts:
                return
            ev = run_eval(self.model)
            ev.env_steps_at = search.steps_before + self.num_timesteps
            evaluations.append(ev)
            search.consider(ev, lambda: copy.deepcopy(self.model.policy.state_dict()))

    try:
        model.learn(total_timesteps=settings.max_env_steps, callback=_Callback())
        if (
            settings.extra_env_steps
            and not search.best.succeeded
            and search.stopped_by is StopReason.ENV_STEP_BUDGET
        ):  # still failing: the extra budget
            search.stopped_by = StopReason.EXTENDED_ENV_STEP_BUDGET
            if settings.extra_budget == "restart":
                search.steps_before = int(model.num_timesteps)
                venv.close()
                model, venv = new_learner(seed + settings.restart_seed_offset)
                model.learn(total_timesteps=settings.extra_env_steps, callback=_Callback())
            else:
                model.learn(
                    total_timesteps=settings.extra_env_steps,
                    callback=_Callback(),
                    reset_num_timesteps=False,
                )
        env_steps = search.steps_before + int(model.num_timesteps)
    finally:
        venv.close()
        torch.set_num_threads(threads)
    model.policy.load_state_dict(search.best_params)
    return TrainResult(
        model,
        env_steps,
        time.perf_counter() - start,
        search.best,
        evaluations,
        zero_err,
        search.stopped_by,
        kept_primary=search.best is first,
    )
