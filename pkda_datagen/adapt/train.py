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
- Budget: ``max_env_steps`` and ``max_train_seconds``.  After every
  ``eval_every_rollouts`` PPO rollouts (and once before learning) the policy is
  evaluated deterministically in the main process; training stops as soon as
  an evaluation *reaches the target*: at some step the object is held with HT
  within ``target_tolerance_m`` of o_target, and it is still held, with HT
  (thumb plus another distal phalanx), at the last step of the grasp phase (ours: the planner takes over a *stable* grasp,
  Method D's T_grasp; a primary trajectory that touches the target and drops
  the object before the hand-over is trained on).  The policy of the best evaluation
  (reached first, then the higher return) is the one returned.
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
from dataclasses import dataclass, field

import numpy as np

from pkda_datagen.adapt.env import GraspTask, ResidualGraspEnv
from pkda_datagen.adapt.settings import AdaptSettings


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


@dataclass
class TrainResult:
    model: object | None
    env_steps: int
    seconds: float
    best: Evaluation | None
    evaluations: list[Evaluation] = field(default_factory=list)
    zero_residual_error_m: float = float("nan")
    stopped_by: str = ""


def _make_env(task: GraspTask, seed: int):
    def thunk():
        import torch

        torch.set_num_threads(1)
        env = ResidualGraspEnv(task)
        env.reset(seed=seed)
        return env

    return thunk


def evaluate(policy_model, env: ResidualGraspEnv) -> Evaluation:
    """Deterministic episode of ``policy_model`` (None: zero residual) in ``env``."""
    obs, _ = env.reset()
    total, touched, ce, ht, best = 0.0, False, False, False, np.inf
    qpos = [env.data.qpos.copy()]
    done = False
    info: dict = {}
    while not done:
        if policy_model is None:
            action = np.zeros(env.action_space.shape, np.float32)
        else:
            action, _ = policy_model.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, info = env.step(action)
        total += reward
        touched |= info["reached"]
        ce |= info["ce"]
        ht |= info["ht"]
        best = min(best, info["target_m"])
        qpos.append(env.data.qpos.copy())
        done = terminated or truncated
    reached = bool(touched and info.get("held", False) and info.get("ht", False) and not info.get("diverged", False))
    return Evaluation(total, reached, ce, ht, float(best), np.array(qpos))


def zero_residual_policy(model) -> None:
    """Zero the last layer of the action net (weights and bias): mean action 0."""
    import torch

    with torch.no_grad():
        model.policy.action_net.weight.zero_()
        model.policy.action_net.bias.zero_()


def cores_for_this_entry() -> int:
    """The cores the runner gave this entry (``PKDA_CPUS_PER_ENTRY``), else all of them."""
    given = os.environ.get("PKDA_CPUS_PER_ENTRY")
    return max(1, int(given)) if given and given.isdigit() else max(1, os.cpu_count() or 1)


def train_residual(task: GraspTask, settings: AdaptSettings, seed: int = 0,
                   primary_qpos: np.ndarray | None = None) -> TrainResult:
    """Train the residual policy for ``task``; ``primary_qpos (H+1, nq)`` to check the zero start."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

    start = time.perf_counter()
    eval_env = ResidualGraspEnv(task)
    zero = evaluate(None, eval_env)
    zero_err = float("nan")
    if primary_qpos is not None:
        n = min(len(primary_qpos), len(zero.sim_qpos))
        zero_err = float(np.abs(zero.sim_qpos[:n] - primary_qpos[:n]).max())
    if zero.reached or settings.max_env_steps == 0:
        return TrainResult(None, 0, time.perf_counter() - start, zero, [zero], zero_err,
                           "primary trajectory reaches the target" if zero.reached else "no budget")

    n_envs = settings.n_envs or cores_for_this_entry()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # a 2x256 MLP gains nothing from threads; spinning OpenMP threads starve the workers
    torch.manual_seed(seed)
    fns = [_make_env(task, seed + i) for i in range(n_envs)]
    venv = SubprocVecEnv(fns, start_method="fork") if n_envs > 1 else DummyVecEnv(fns)
    venv.seed(seed)
    venv = VecNormalize(venv, norm_obs=False, norm_reward=True, gamma=settings.gamma)
    model = PPO(
        "MlpPolicy", venv, n_steps=settings.n_steps, batch_size=settings.batch_size, n_epochs=settings.n_epochs,
        gamma=settings.gamma, gae_lambda=settings.gae_lambda, clip_range=settings.clip_range,
        learning_rate=settings.learning_rate, seed=seed, verbose=0, device="cpu",
        policy_kwargs={"net_arch": list(settings.net_arch), "log_std_init": settings.log_std_init},
    )
    zero_residual_policy(model)
    first = evaluate(model, eval_env)
    if primary_qpos is not None:
        n = min(len(primary_qpos), len(first.sim_qpos))
        zero_err = max(zero_err, float(np.abs(first.sim_qpos[:n] - primary_qpos[:n]).max()))
    evaluations = [first]
    state = {"best": first, "best_params": copy.deepcopy(model.policy.state_dict()), "rollouts": 0,
             "stopped_by": "env step budget"}

    def better(a: Evaluation, b: Evaluation) -> bool:
        return (a.reached, a.ever_ht, a.episode_return) > (b.reached, b.ever_ht, b.episode_return)

    class _Callback(BaseCallback):
        def _on_step(self) -> bool:
            if time.perf_counter() - start > settings.max_train_seconds:
                state["stopped_by"] = "wall-clock budget"
                return False
            return not state["best"].reached

        def _on_rollout_end(self) -> None:
            state["rollouts"] += 1
            if state["rollouts"] % settings.eval_every_rollouts:
                return
            ev = evaluate(self.model, eval_env)
            ev.env_steps_at = self.num_timesteps
            evaluations.append(ev)
            if better(ev, state["best"]):
                state["best"] = ev
                state["best_params"] = copy.deepcopy(self.model.policy.state_dict())
            if ev.reached:
                state["stopped_by"] = "reached the target"

    try:
        model.learn(total_timesteps=settings.max_env_steps, callback=_Callback())
        env_steps = int(model.num_timesteps)
    finally:
        venv.close()
        torch.set_num_threads(threads)
    model.policy.load_state_dict(state["best_params"])
    return TrainResult(model, env_steps, time.perf_counter() - start, state["best"], evaluations, zero_err,
                       state["stopped_by"])
