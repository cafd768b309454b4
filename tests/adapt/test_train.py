"""Short-horizon ContactAdapt on a real GRAB task: the residual starts at zero, the pipeline judges.

A few thousand PPO env steps on 2 workers (about a minute on 2 cores).
"""

import time

import numpy as np
import pytest

from pkda_datagen import pipeline
from pkda_datagen.adapt.candidate import Evaluation, FinalOutcome, evaluate
from pkda_datagen.adapt.configure import configure
from pkda_datagen.adapt.env import GraspTask, ResidualGraspEnv
from pkda_datagen.adapt.settings import AdaptSettings
from pkda_datagen.adapt.train import (
    ResidualTrainer,
    TrainResult,
    _Search,
    enough,
    search_rank,
    train_residual,
)
from pkda_datagen.manifest import load_manifest
from pkda_datagen.records import Grasp, Verdict
from tests.notes import notes_seen


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    path = tmp_path_factory.mktemp("adapt") / "m.yaml"
    path.write_text("""
defaults:
  max_seconds: 1.6
  seed: 3
  export: {camera: false}
  adapt: {max_env_steps: 2048, n_steps: 256, n_envs: 2, horizon_margin_s: 0.2}
entries: [{id: mug, source: {kind: grab-myodm, task: mug_drink3}}]
""")
    entry = load_manifest(path).entries[0]
    demo = pipeline.source_stage(entry)
    proposal = pipeline.propose_stage(entry, demo)
    scene = pipeline.scene_for(entry, demo)
    return entry, demo, proposal, scene


@pytest.fixture(scope="module")
def task(setup):
    entry, demo, proposal, scene = setup
    s = entry.settings
    a = pipeline.primary_in_scene_order(proposal, scene)
    cfg = configure(
        scene,
        demo,
        a,
        proposal.q_control[0],
        proposal.qd_control[0],
        proposal.joint_names,
        proposal.control_rate_hz,
        s.adapt,
        s.metrics,
        s.sim,
    )
    assert cfg.pregrasp_step is not None and cfg.pregrasp_step < cfg.target_step < cfg.end_step
    return GraspTask.build(
        scene,
        cfg,
        a,
        proposal.q_control,
        proposal.joint_names,
        s.adapt,
        proposal.control_rate_hz,
        s.sim,
        demo.object_pos_world[0, 2],
    )


def test_pregrasp_is_contact_free_and_nearest(task):
    cfg = task.config
    p = cfg.pregrasp_step
    assert not cfg.primary.hand_object_contact[: p + 1].any()
    first_contact = np.flatnonzero(cfg.primary.hand_object_contact)
    end = min(
        first_contact[0] if first_contact.size else len(cfg.guide_distance_m), cfg.target_step + 1
    )
    assert cfg.guide_distance_m[p] == cfg.guide_distance_m[:end].min()


def test_action_rescaling(task, setup):
    entry = setup[0]
    model = task.scene.model
    wrist = [model.actuator(f"act_{n}").id for n in task.scene.hand.mount_joints]
    np.testing.assert_allclose(task.action_scale[wrist], [0.04] * 3 + [0.2] * 3)
    fingers = np.setdiff1d(np.arange(model.nu), wrist)
    np.testing.assert_allclose(
        task.action_scale[fingers], 0.5 * np.diff(model.actuator_ctrlrange[fingers], axis=1)[:, 0]
    )
    off = entry.settings.adapt.model_copy(update={"rescale": False})
    unscaled = GraspTask.build(
        task.scene,
        task.config,
        task.a_primary,
        np.zeros((task.a_primary.shape[0], len(task.scene.joint_names))),
        task.scene.joint_names,
        off,
        task.control_rate_hz,
        task.sim,
        task.object_start_z,
    )
    assert unscaled.action_scale[wrist[0]] == pytest.approx(1.5) and unscaled.action_scale[
        wrist[3]
    ] == pytest.approx(2 * np.pi)
    # zero residual = the primary targets
    np.testing.assert_array_equal(
        task.compose_ctrl(task.config.pregrasp_step, np.zeros(model.nu)),
        task.a_primary[task.config.pregrasp_step],
    )


def test_zero_residual_reproduces_the_primary_trajectory(task):
    cfg = task.config
    env = ResidualGraspEnv(task)
    ev = evaluate(None, env)
    primary = cfg.primary.sim_qpos[cfg.pregrasp_step : cfg.end_step + 1]
    assert ev.sim_qpos.shape == primary.shape
    np.testing.assert_array_equal(ev.sim_qpos, primary)
    obs, _ = env.reset()
    assert env.observation_space.contains(obs)


def test_ppo_starts_at_zero_residual(task, setup):
    entry = setup[0]
    cfg = task.config
    primary = cfg.primary.sim_qpos[cfg.pregrasp_step : cfg.end_step + 1]
    result = train_residual(
        task,
        entry.settings.adapt.model_copy(update={"max_env_steps": 512, "n_steps": 128}),
        seed=1,
        primary_qpos=primary,
    )
    if (
        result.model is not None
    ):  # the first evaluation (zeroed action net) equals the primary trajectory
        assert result.zero_residual_error_m == 0.0
        np.testing.assert_array_equal(result.evaluations[0].sim_qpos, primary)
        assert result.env_steps >= 512


def test_pkda_pipeline_produces_one_episode_and_a_verdict(setup):
    entry, demo, proposal, scene = setup
    episode, grasp = pipeline.transfer_stage_with_grasp(entry, demo, proposal, scene)
    assert isinstance(grasp, Grasp)
    S = proposal.a_primary.shape[0]
    assert episode.num_steps == S and episode.ctrl.shape == (S, scene.model.nu)
    assert grasp.zero_residual_error_m == 0.0
    assert grasp.pregrasp_step is not None and grasp.pregrasp_step < grasp.grasp_end_step <= S - 1
    assert 0 < grasp.env_steps <= 2048 + 512 or grasp.stopped_by == "primary trajectory transfers"
    # the approach is the primary trajectory, untouched
    retarget_only = pipeline.rollout_stage(entry, demo, proposal, scene)
    p = grasp.pregrasp_step
    np.testing.assert_array_equal(episode.sim_qpos[: p + 1], retarget_only.sim_qpos[: p + 1])
    verdict = pipeline.judge_stage(entry, demo, episode)
    assert isinstance(verdict, Verdict)
    assert verdict.failure_reasons[: len(episode.failure_hints)] == episode.failure_hints


def test_squeeze_pushes_pressing_fingers_only(task):
    from pkda_datagen.adapt.carry import squeeze_offsets
    from pkda_datagen.adapt.phases import PhaseController
    from pkda_datagen.plan import PlannerSettings

    cfg = task.config
    settings = PlannerSettings(squeeze_gain=1.0, squeeze_max_rad=0.05)
    ctl = PhaseController(
        task, None, settings, cfg.primary.ref_object_pos_world, cfg.primary.ref_object_quat_wxyz
    )
    assert ctl.grasp_end_step == cfg.end_step  # no hand-over step given: the end of the grasp phase
    n = 4
    q = np.linspace(0.1, 0.4, n)
    low, high = np.full(n, -1.0), np.full(n, 1.0)
    commanded = q.copy()
    commanded[0] = q[0] + 0.02  # pressing a little: pushed by gain x error
    commanded[1] = q[1] - 0.2  # pressing hard the other way: capped
    commanded[3] = 0.99  # pressing near the range's end: clipped to it
    extra = squeeze_offsets(settings, commanded, q, low, high)
    np.testing.assert_allclose(extra, [0.02, -0.05, 0.0, 0.01], atol=1e-12)


def _task_for(tmp_path, yaml_text: str) -> tuple[GraspTask, AdaptSettings]:
    path = tmp_path / "m.yaml"
    path.write_text(yaml_text)
    entry = load_manifest(path).entries[0]
    demo = pipeline.source_stage(entry)
    proposal = pipeline.propose_stage(entry, demo)
    scene = pipeline.scene_for(entry, demo)
    s = entry.settings
    a = pipeline.primary_in_scene_order(proposal, scene)
    cfg = configure(
        scene,
        demo,
        a,
        proposal.q_control[0],
        proposal.qd_control[0],
        proposal.joint_names,
        proposal.control_rate_hz,
        s.adapt,
        s.metrics,
        s.sim,
    )
    return GraspTask.build(
        scene,
        cfg,
        a,
        proposal.q_control,
        proposal.joint_names,
        s.adapt,
        proposal.control_rate_hz,
        s.sim,
        demo.object_pos_world[0, 2],
    ), s.adapt


def _train_judged(task: GraspTask, adapt: AdaptSettings, judge) -> TrainResult:
    """Train as the full transfer does, with ``judge(policy, evaluation)`` as the whole-episode
    judge of every candidate the trainer offers."""
    trainer = ResidualTrainer(task, adapt, seed=1)
    for candidate in trainer.candidates():
        candidate.evaluation.final = judge(candidate.policy, candidate.evaluation)
    return trainer.result


def test_a_primary_that_transfers_is_kept_untrained(tmp_path):
    # duck_lift's primary trajectory lifts the duck with thumb + fingers: its zero residual has a hand-over
    task, adapt = _task_for(
        tmp_path,
        """
defaults: {max_seconds: 2.5, adapt: {n_envs: 1}}
entries: [{id: duck, source: {kind: grab-myodm, task: duck_lift}}]
""",
    )
    judged = []

    def judge(policy, ev):
        judged.append((policy, ev.handover))
        return FinalOutcome(sr_grasp=True, tsr=True, sr_follow=True)

    result = _train_judged(task, adapt, judge)
    zero = result.evaluations[0]
    assert zero.handover is not None
    assert judged == [(None, zero.handover)]
    assert (
        result.kept_primary
        and result.env_steps == 0
        and result.stopped_by == "primary trajectory transfers"
    )


def test_a_success_too_far_off_the_reference_trains_on_and_the_closest_is_kept(tmp_path):
    # adapt.stop_max_er_deg: duck_lift's primary transfers, but judged 60 deg off the reference it
    # does not end training; the learner trains its budget out (never an extra one) and the
    # success of the smallest Er is kept
    task, adapt = _task_for(
        tmp_path,
        """
defaults: {max_seconds: 2.5, adapt: {n_envs: 1, max_env_steps: 256, n_steps: 128,
  extra_env_steps: 256, stop_max_er_deg: 30}}
entries: [{id: duck, source: {kind: grab-myodm, task: duck_lift}}]
""",
    )
    ers = iter([60.0, 45.0, 50.0, 40.0, 70.0])
    given = []

    def far_off(policy, ev):
        given.append(next(ers, 80.0))
        return FinalOutcome(sr_grasp=True, tsr=True, sr_follow=True, er_deg=given[-1])

    result = _train_judged(task, adapt, far_off)
    assert given[0] == 60.0 and len(given) >= 2  # the primary, then the learner's candidates
    assert not result.kept_primary and result.best.final.er_deg == min(given)
    assert 256 <= result.env_steps < 512 and result.stopped_by == "env step budget"

    within = iter([60.0, 25.0, 10.0])

    def closer(policy, ev):
        return FinalOutcome(sr_grasp=True, tsr=True, sr_follow=True, er_deg=next(within, 5.0))

    stopped = _train_judged(task, adapt, closer)
    assert stopped.best.final.er_deg == 25.0 and stopped.stopped_by == "transfer success, followed"
    assert stopped.env_steps < 256


def test_the_er_bound_changes_only_how_successes_rank():
    def ev(success: bool, er: float, ret: float = 0.0) -> Evaluation:
        return Evaluation(
            episode_return=ret,
            reached=success,
            ever_ce=True,
            ever_ht=True,
            min_target_m=0.0,
            sim_qpos=np.zeros((1, 1)),
            final=FinalOutcome(sr_grasp=success, tsr=success, sr_follow=success, er_deg=er),
        )

    near, far, failed = ev(True, 10.0), ev(True, 50.0, ret=9.0), ev(False, 5.0, ret=99.0)
    assert search_rank(far, None) > search_rank(near, None)  # off: the return breaks the tie
    assert search_rank(near, 30.0) > search_rank(far, 30.0) > search_rank(failed, 30.0)
    assert enough(near, 0, 30.0) and not enough(far, 0, 30.0) and enough(far, 0, None)
    assert not enough(failed, 0, None)
    unknown = ev(True, float("nan"))
    assert not enough(unknown, 0, 30.0) and search_rank(far, 30.0) > search_rank(unknown, 30.0)


def test_a_success_too_far_off_keeps_the_extended_seconds():
    # the wall clock is only a safety net: a success that does not end training must not be cut
    # by the base seconds alone, or how far it trains would depend on the machine's load
    settings = AdaptSettings(max_train_seconds=10, extra_train_seconds=100, stop_max_er_deg=30)
    far = Evaluation(
        episode_return=0.0,
        reached=True,
        ever_ce=True,
        ever_ht=True,
        min_target_m=0.0,
        sim_qpos=np.zeros((1, 1)),
        final=FinalOutcome(sr_grasp=True, tsr=True, sr_follow=True, er_deg=50.0),
    )
    past_base = time.perf_counter() - 20.0
    search = _Search(best=far, best_params={}, started_s=past_base, max_er_deg=30.0)
    assert search.keep_going(settings)
    off = _Search(best=far, best_params={}, started_s=past_base)
    assert not off.keep_going(settings)
    late = _Search(best=far, best_params={}, started_s=time.perf_counter() - 200, max_er_deg=30.0)
    assert not late.keep_going(settings) and late.stopped_by == "wall-clock budget"


def test_a_judged_failure_trains_on(task, setup):
    adapt = setup[0].settings.adapt.model_copy(update={"max_env_steps": 256, "n_steps": 128})
    calls = []

    def judge(policy, ev):
        calls.append(policy)
        return FinalOutcome(sr_grasp=False, tsr=False, sr_follow=False)

    result = _train_judged(task, adapt, judge)
    assert result.env_steps >= 256 and result.stopped_by != "primary trajectory transfers"
    judged = [ev for ev in result.evaluations if ev.final is not None]
    zero, first = result.evaluations[:2]
    # the zeroed network replays the zero residual exactly, so its whole episode is not judged again
    np.testing.assert_array_equal(first.sim_qpos, zero.sim_qpos)
    shared = int(first.final is not None and first.final is zero.final)
    assert shared == int(zero.final is not None)
    assert len(judged) == len(calls) + shared
    assert all(ev.handover is not None or ev.touched for ev in judged)


def test_the_extra_budget_goes_to_a_failing_task_only(task, setup, tmp_path):
    adapt = setup[0].settings.adapt.model_copy(
        update={"max_env_steps": 256, "n_steps": 128, "extra_env_steps": 256}
    )

    def failing(policy, ev):
        return FinalOutcome(sr_grasp=False, tsr=False, sr_follow=False)

    failed = _train_judged(task, adapt, failing)
    assert failed.env_steps >= 512 and failed.stopped_by == "extended env step budget"

    # duck_lift's primary hands over; judged grasped and TSR but not held (no SR Follow), it is no
    # success: it trains on into the extra budget
    duck, duck_adapt = _task_for(
        tmp_path,
        """
defaults: {max_seconds: 2.5, adapt: {n_envs: 1, max_env_steps: 128, n_steps: 128, extra_env_steps: 256}}
entries: [{id: duck, source: {kind: grab-myodm, task: duck_lift}}]
""",
    )

    def unfollowed(policy, ev):
        return FinalOutcome(sr_grasp=True, tsr=True, sr_follow=False)

    kept = _train_judged(duck, duck_adapt, unfollowed)
    assert kept.best.final.grasped_tsr and not kept.best.succeeded
    assert kept.env_steps >= 384 and kept.stopped_by == "extended env step budget"


def _restarting(setup, extra_rounds: int = 1) -> AdaptSettings:
    """The setup's settings with a 256-step budget and ``extra_rounds`` restarted extra budgets."""
    return setup[0].settings.adapt.model_copy(
        update={
            "max_env_steps": 256,
            "n_steps": 128,
            "extra_env_steps": 256,
            "extra_budget": "restart",
            "extra_rounds": extra_rounds,
        }
    )


def _never_succeeds(policy, ev):
    return FinalOutcome(sr_grasp=False, tsr=False, sr_follow=False)


def test_a_restarted_extra_budget_trains_a_fresh_learner(task, setup):
    with notes_seen() as notes:
        result = _train_judged(task, _restarting(setup), _never_succeeds)
    assert result.stopped_by == "extended env step budget"
    first_stage = result.env_steps - result.model.num_timesteps
    assert (
        first_stage >= 256 and result.model.num_timesteps >= 256
    )  # the returned learner saw the extra stage only
    steps_at = [ev.env_steps_at for ev in result.evaluations[2:]]
    assert steps_at == sorted(steps_at) and steps_at[-1] == result.env_steps
    # the progress bar's notes: every evaluation's steps, against the budget of its stage
    budgets = [256 if n <= first_stage else first_stage + 256 for n in steps_at]
    assert notes == [f"PPO {n:,} of {b:,} env steps" for n, b in zip(steps_at, budgets)]


def test_extra_rounds_give_a_failing_task_one_fresh_learner_per_round(task, setup):
    adapt = _restarting(setup, extra_rounds=2)
    seeds: list[int] = []
    new_learner = ResidualTrainer._new_learner

    def recording(self, learner_seed):
        seeds.append(learner_seed)
        return new_learner(self, learner_seed)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(ResidualTrainer, "_new_learner", recording)
        result = _train_judged(task, adapt, _never_succeeds)
    offset = adapt.restart_seed_offset
    assert seeds == [1, 1 + offset, 1 + 2 * offset]  # the first learner, then one per round
    assert result.stopped_by == "extended env step budget"
    assert result.env_steps - result.model.num_timesteps >= 512  # two learners before the last
    steps_at = [ev.env_steps_at for ev in result.evaluations[2:]]
    assert steps_at == sorted(steps_at) and steps_at[-1] == result.env_steps


def test_the_trainer_stops_at_the_first_judged_success(tmp_path):
    # duck_lift's primary hands over, and so do its first trained policies: each is offered
    duck, adapt = _task_for(
        tmp_path,
        """
defaults: {max_seconds: 2.5, adapt: {n_envs: 1, max_env_steps: 1024, n_steps: 128, extra_env_steps: 1024}}
entries: [{id: duck, source: {kind: grab-myodm, task: duck_lift}}]
""",
    )
    trainer = ResidualTrainer(duck, adapt, seed=1)
    with pytest.raises(RuntimeError, match="exhausted"):
        trainer.result  # noqa: B018
    offered = []
    for candidate in trainer.candidates():
        offered.append(candidate)
        trained = candidate.policy is not None
        candidate.evaluation.final = FinalOutcome(sr_grasp=trained, tsr=trained, sr_follow=trained)
    result = trainer.result
    assert offered[0].policy is None and all(c.evaluation.worth_judging for c in offered)
    trained = [c for c in offered if c.policy is not None]
    assert offered[-1] is trained[0]  # nothing is offered after the first success
    assert (
        result.best is trained[0].evaluation and result.stopped_by == "transfer success, followed"
    )
    assert result.env_steps == trained[0].evaluation.env_steps_at <= 1024
    assert result.evaluations[-1] is result.best and not result.kept_primary


@pytest.fixture(scope="module")
def judged_duck(tmp_path_factory):
    path = tmp_path_factory.mktemp("judged") / "m.yaml"
    path.write_text("""
defaults: {max_seconds: 2.5, adapt: {n_envs: 1, max_env_steps: 0},
           plan: {rotation_offset: judged, judged_modes: [keep, blend]}, export: {camera: false}}
entries: [{id: duck, source: {kind: grab-myodm, task: duck_lift}}]
""")
    entry = load_manifest(path).entries[0]
    demo = pipeline.source_stage(entry)
    return entry, demo, pipeline.propose_stage(entry, demo), pipeline.scene_for(entry, demo)


@pytest.mark.parametrize(
    "outcomes, chosen",
    [
        ([(False, 5.0), (True, 50.0)], "blend"),  # the only success wins
        ([(True, 30.0), (True, 10.0)], "blend"),  # a tie: the smaller Er
        ([(True, 10.0), (True, 10.0)], "keep"),  # a full tie: the first
        ([(True, 10.0), (False, 1.0)], "keep"),
    ],
)
def test_judged_rotation_offset_plays_both_modes_and_keeps_the_better(
    judged_duck, monkeypatch, outcomes, chosen
):
    from types import SimpleNamespace

    from pkda_datagen.adapt import player

    entry, demo, proposal, scene = judged_duck
    played = []

    def fake_judge(episode, cfg, tsr_rate_hz):  # keep is played first, then blend
        ok, er = outcomes[len(played) % 2]
        played.append(episode)
        return SimpleNamespace(sr_grasp=ok, tsr_success=ok, sr_follow=ok, er_deg=er)

    monkeypatch.setattr(player, "judge", fake_judge)
    episode, grasp = pipeline.transfer_stage_with_grasp(entry, demo, proposal, scene)
    assert len(played) == 2  # duck_lift's zero residual has a hand-over: judged once per mode
    assert grasp.rotation_offset == chosen
    # the two modes differ after the hand-over only; the final episode is the chosen one
    h = grasp.grasp_end_step
    np.testing.assert_array_equal(played[0].sim_qpos[: h + 1], played[1].sim_qpos[: h + 1])
    assert not np.array_equal(played[0].sim_qpos, played[1].sim_qpos)
    np.testing.assert_array_equal(
        episode.sim_qpos, played[["keep", "blend"].index(chosen)].sim_qpos
    )


def test_judged_modes_sets_the_modes_played_in_order(judged_duck, monkeypatch):
    from dataclasses import replace
    from types import SimpleNamespace

    from pkda_datagen.adapt import player

    entry, demo, proposal, scene = judged_duck
    plan = entry.settings.plan.model_copy(update={"judged_modes": ["keep", "partial", "blend"]})
    entry = replace(entry, settings=entry.settings.model_copy(update={"plan": plan}))
    played = []

    def fake_judge(episode, cfg, tsr_rate_hz):  # all three succeed; partial has the smallest Er
        played.append(episode)
        er = [40.0, 20.0, 30.0][(len(played) - 1) % 3]
        return SimpleNamespace(sr_grasp=True, tsr_success=True, sr_follow=True, er_deg=er)

    monkeypatch.setattr(player, "judge", fake_judge)
    episode, grasp = pipeline.transfer_stage_with_grasp(entry, demo, proposal, scene)
    assert len(played) == 3 and grasp.rotation_offset == "partial"
    np.testing.assert_array_equal(episode.sim_qpos, played[1].sim_qpos)
    distinct = {played[i].sim_qpos.tobytes() for i in range(3)}
    assert len(distinct) == 3  # keep, partial and blend carry the object differently


def test_on_judged_sees_each_judged_candidate_and_the_player_replays_it(judged_duck):
    from pkda_datagen.adapt.player import EpisodePlayer

    entry, demo, proposal, scene = judged_duck
    seen = []
    episode, grasp = pipeline.transfer_stage_with_grasp(
        entry, demo, proposal, scene, on_judged=lambda *judged: seen.append(judged)
    )
    assert len(seen) == 1  # no PPO budget: only the zero residual is judged
    policy, evaluation, outcome = seen[0]
    assert policy is None and evaluation.handover == grasp.grasp_end_step
    assert outcome.rotation_offset == grasp.rotation_offset
    # the tools replay saved candidates with the same player: the same whole episode, step for step
    player = EpisodePlayer.build(
        entry.settings, demo, proposal, scene, pipeline.primary_in_scene_order(proposal, scene)
    )
    np.testing.assert_array_equal(
        player.play(None, grasp.grasp_end_step, grasp.rotation_offset).sim_qpos, episode.sim_qpos
    )
    assert player.judged(None, grasp.grasp_end_step) == outcome


def test_the_reference_lift_target_follows_the_demonstration_after_the_target_step(task):
    from dataclasses import replace

    cfg = task.config
    fixed = task.lift_target_at(cfg.end_step)
    np.testing.assert_array_equal(fixed[0], cfg.target_pos_world)  # the paper's o_target throughout
    carried = replace(task, lift_target="reference")
    for s in (cfg.pregrasp_step, cfg.target_step):
        np.testing.assert_array_equal(carried.lift_target_at(s)[0], cfg.target_pos_world)
    after = cfg.end_step
    np.testing.assert_array_equal(
        carried.lift_target_at(after)[0], cfg.primary.ref_object_pos_world[after]
    )
    np.testing.assert_array_equal(
        carried.lift_target_at(after)[1], cfg.primary.ref_object_quat_wxyz[after]
    )


def _play_from_pregrasp(task: GraspTask, policy, end_step: int):
    """The whole episode's controller (no hand-over step given) played from the pre-grasp state
    up to ``end_step``: the controller and the qpos after each step."""
    import mujoco

    from pkda_datagen.adapt.phases import PhaseController
    from pkda_datagen.rollout import step_control, substeps_for

    cfg = task.config
    model = task.scene.model
    data = mujoco.MjData(model)
    task.restore(data)
    ctl = PhaseController(
        task, policy, task.plan, cfg.primary.ref_object_pos_world, cfg.primary.ref_object_quat_wxyz
    )
    substeps = substeps_for(task.scene, task.control_rate_hz)
    played = []
    for s in range(cfg.pregrasp_step, end_step):
        step_control(model, data, ctl(s, data), substeps, task.sim)
        played.append(data.qpos.copy())
    return ctl, played


class _ConstantPolicy:
    """A fixed residual (SB3's ``predict`` signature): the same action in every state."""

    def __init__(self, action: np.ndarray) -> None:
        self.action = action.astype(np.float32)

    def predict(self, obs, deterministic: bool = True):
        return self.action.copy(), None


def test_the_trained_carry_is_the_carry_the_whole_episode_plays(task):
    """With ``carry_s`` the ContactAdapt episode runs on under the planner's wrist, the policy moving
    the fingers only, and the whole episode's controller plays exactly that carry."""
    from dataclasses import replace

    from pkda_datagen.plan import PlannerSettings

    cfg = task.config
    carried = replace(task, plan=PlannerSettings(rotation_offset="keep"), carry_steps=8)
    assert carried.carry_end_step == min(task.a_primary.shape[0], cfg.end_step + 8)
    window = carried.carry_end_step - cfg.end_step
    assert window > 0
    rng = np.random.default_rng(0)
    policy = _ConstantPolicy(rng.uniform(-0.3, 0.3, task.num_actuators))

    env = ResidualGraspEnv(carried)
    obs, _ = env.reset()
    env_qpos, flags, ctrls, done = [], [], [], False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy.predict(obs)[0])
        env_qpos.append(env.data.qpos.copy())
        flags.append(info["carry"])
        ctrls.append(info["ctrl"])
        done = terminated or truncated
    assert len(flags) == carried.carry_end_step - cfg.pregrasp_step
    assert flags == [False] * (cfg.end_step - cfg.pregrasp_step) + [True] * window

    # the grasp-phase evaluation ignores the carry's flags: the same hand-over as without it
    assert (
        evaluate(policy, ResidualGraspEnv(carried)).handover
        == evaluate(policy, ResidualGraspEnv(task)).handover
    )

    # the whole episode's controller, handing over at the end of the grasp phase, plays the same
    ctl, played = _play_from_pregrasp(carried, policy, carried.carry_end_step)
    np.testing.assert_array_equal(np.array(played), np.array(env_qpos))

    # in the carry the wrist part of the action is ignored, the finger part is applied
    assert ctl.carry is not None
    mount, hand = ctl.carry.mount_act, ctl.carry.hand_act
    other = policy.action.copy()
    other[mount] = -other[mount]
    again = ResidualGraspEnv(carried)
    again.reset()
    for s in range(cfg.pregrasp_step, cfg.end_step):
        again.step(policy.action)
    info = again.step(other)[4]
    np.testing.assert_array_equal(info["ctrl"], ctrls[cfg.end_step - cfg.pregrasp_step])
    fingers_only = again.step(np.zeros(task.num_actuators))[4]["ctrl"]
    assert not np.allclose(fingers_only[hand], ctrls[cfg.end_step - cfg.pregrasp_step + 1][hand])


def test_a_trained_carry_needs_a_planner(task, setup):
    entry, demo, proposal, scene = setup
    s = entry.settings
    with pytest.raises(ValueError, match="adapt.carry_s"):
        GraspTask.build(
            scene,
            task.config,
            task.a_primary,
            proposal.q_control,
            proposal.joint_names,
            s.adapt.model_copy(update={"carry_s": 0.5}),
            proposal.control_rate_hz,
            s.sim,
            demo.object_pos_world[0, 2],
        )


def test_observe_grip_adds_object_velocity_and_distal_contacts(task):
    """``adapt.observe_grip`` appends the object's 6 free-joint velocities (x 0.1) and one contact
    flag per distal phalanx to the paper's observation, which it leaves as it is."""
    from dataclasses import replace

    import mujoco

    data = mujoco.MjData(task.scene.model)
    mujoco.mj_resetData(task.scene.model, data)
    mujoco.mj_forward(task.scene.model, data)
    dof = task.scene.object_dof_adr
    data.qvel[dof : dof + 6] = [1.0, -2.0, 3.0, 0.5, 0.0, -0.5]
    s = task.config.pregrasp_step
    paper = task.observe(data, s)
    grip = replace(task, observe_grip=True).observe(data, s)
    k = len(task.tip_geoms)
    assert grip.shape == (paper.shape[0] + 6 + k,)
    np.testing.assert_array_equal(grip[: paper.shape[0]], paper)
    np.testing.assert_allclose(
        grip[paper.shape[0] : paper.shape[0] + 6], [0.1, -0.2, 0.3, 0.05, 0, -0.05], rtol=1e-6
    )
    assert set(np.unique(grip[-k:])) <= {0.0, 1.0}
    settings = AdaptSettings(observe_grip=True)
    assert settings.observe_grip and not AdaptSettings().observe_grip


def test_drawn_scenes_are_trained_in_and_the_source_is_evaluated(task, setup):
    from pkda_datagen.adapt.mixture import SceneMixtureEnv

    adapt = setup[0].settings.adapt.model_copy(update={"n_envs": 1, "n_steps": 64})
    trainer = ResidualTrainer(task, adapt, seed=0, scenes=[(task, None)])
    model, venv = trainer._new_learner(0)
    try:
        (mixture,) = venv.venv.envs
        assert isinstance(mixture, SceneMixtureEnv) and len(mixture.envs) == 2
        model.learn(total_timesteps=64)
    finally:
        venv.close()
    _, plain_venv = ResidualTrainer(task, adapt, seed=0)._new_learner(0)
    plain_venv.close()
    assert isinstance(plain_venv.venv.envs[0], ResidualGraspEnv)


@pytest.mark.parametrize("wanted", [2, 99])
def test_a_success_holding_too_few_check_scenes_trains_on_within_the_base_budget(tmp_path, wanted):
    # every candidate of duck_lift succeeds on the source; the k-th one offered holds k - 1 checks
    duck, adapt = _task_for(
        tmp_path,
        """
defaults: {max_seconds: 2.5, adapt: {n_envs: 1, max_env_steps: 512, n_steps: 128, extra_env_steps: 1024}}
entries: [{id: duck, source: {kind: grab-myodm, task: duck_lift}}]
""",
    )
    trainer = ResidualTrainer(duck, adapt, seed=1, checks_wanted=wanted)
    offered = []
    for candidate in trainer.candidates():
        candidate.evaluation.final = FinalOutcome(sr_grasp=True, tsr=True, sr_follow=True)
        candidate.evaluation.checks_held = len(offered)
        offered.append(candidate)
    result = trainer.result
    assert offered[0].policy is None and len(offered) >= 3  # the primary's success did not stop it
    if wanted == 2:  # stops at the first success holding 2 checks
        assert offered[-1].evaluation.checks_held == 2 and result.best is offered[-1].evaluation
        assert result.env_steps == offered[-1].evaluation.env_steps_at < 512
    else:  # never enough: the base budget is spent (no extra budget for a success), the most kept
        assert 512 <= result.env_steps < 512 + 1024
        assert result.best is offered[-1].evaluation
        assert result.best.checks_held == max(c.evaluation.checks_held for c in offered)
    assert not result.kept_primary
    assert result.stopped_by == ("transfer success, followed" if wanted == 2 else "env step budget")


def test_a_primary_success_holding_too_few_checks_is_kept_unless_beaten(tmp_path):
    # later candidates fail; a success that holds fewer checks than the kept one would not beat it
    duck, adapt = _task_for(
        tmp_path,
        """
defaults: {max_seconds: 2.5, adapt: {n_envs: 1, max_env_steps: 256, n_steps: 128}}
entries: [{id: duck, source: {kind: grab-myodm, task: duck_lift}}]
""",
    )
    trainer = ResidualTrainer(duck, adapt, seed=1, checks_wanted=1)
    offered = []
    for candidate in trainer.candidates():  # the primary succeeds; nothing holds a check scene
        primary = candidate.policy is None
        candidate.evaluation.final = FinalOutcome(sr_grasp=primary, tsr=primary, sr_follow=primary)
        candidate.evaluation.checks_held = 0 if primary else None
        offered.append(candidate)
    result = trainer.result
    assert len(offered) >= 2 and result.env_steps >= 256  # it trained on past the primary's success
    # the zeroed learner replays the primary, so its evaluation (the primary's verdict) may be kept
    assert result.kept_primary and result.best.succeeded and result.best.checks_held == 0
    assert result.stopped_by == "env step budget"  # the budget ended it, not a success


def test_noisy_starts_move_the_wrist_slides_of_training_episodes_only(task):
    import dataclasses

    noisy = dataclasses.replace(task, start_noise_m=0.002)
    judged = ResidualGraspEnv(noisy)  # a candidate's env: the pre-grasp state itself
    slides = judged.slide_qpos
    judged.reset(seed=1)
    exact = judged.data.qpos.copy()
    judged.reset()
    np.testing.assert_array_equal(judged.data.qpos, exact)

    def starts(seed: int) -> list[np.ndarray]:
        env = ResidualGraspEnv(noisy, noisy_starts=True)
        qpos = []
        for episode in range(3):
            env.reset(seed=seed if episode == 0 else None)
            qpos.append(env.data.qpos.copy())
        return qpos

    first, again = starts(5), starts(5)
    for a, b in zip(first, again):  # seeded: the same starts again
        np.testing.assert_array_equal(a, b)
    others = np.setdiff1d(np.arange(exact.size), slides)
    for q in first:
        np.testing.assert_array_equal(q[others], exact[others])  # only the slides move
        moved = np.abs(q[slides] - exact[slides])
        assert 0 < moved.max() < 0.002 * 6
    assert not np.array_equal(first[0], first[1])


def test_the_action_change_term_charges_each_step_for_its_change_from_the_last(task):
    import dataclasses

    weights = dataclasses.replace(task.weights, action_change=10.0)
    plain, smooth = (
        ResidualGraspEnv(task),
        ResidualGraspEnv(dataclasses.replace(task, weights=weights)),
    )
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(3, task.num_actuators))
    plain.reset(), smooth.reset()
    previous = np.zeros(task.num_actuators)
    for action in actions:  # the same physics: only the reward differs
        r_plain = plain.step(action)[1]
        r_smooth = smooth.step(action)[1]
        assert r_smooth == pytest.approx(r_plain - 10.0 * np.mean(np.abs(action - previous)))
        previous = action
    smooth.reset()
    np.testing.assert_array_equal(smooth.previous_action, 0.0)


def test_unobserved_joint_velocities_are_zeros_in_the_same_layout(task):
    import dataclasses

    blind = dataclasses.replace(task, observe_joint_velocities=False)
    env = ResidualGraspEnv(task)
    env.reset()
    for _ in range(3):
        env.step(np.full(task.num_actuators, 0.5, np.float32))
    seen, unseen = task.observe(env.data, env.s), blind.observe(env.data, env.s)
    n = len(task.scene.hand_qpos_adr)
    assert seen.shape == unseen.shape
    assert np.any(seen[n : 2 * n] != 0)
    np.testing.assert_array_equal(unseen[n : 2 * n], 0.0)
    np.testing.assert_array_equal(
        np.delete(unseen, np.s_[n : 2 * n]), np.delete(seen, np.s_[n : 2 * n])
    )


class _VelocityPolicy:
    """A residual that reacts to the observed joint velocities (SB3's ``predict`` signature)."""

    def __init__(self, num_joints: int, num_actuators: int) -> None:
        self.n, self.nu = num_joints, num_actuators
        self.seen: list[np.ndarray] = []

    def predict(self, obs, deterministic: bool = True):
        velocity = np.asarray(obs[self.n : 2 * self.n], dtype=np.float64)
        self.seen.append(velocity.copy())
        action = np.resize(np.tanh(3.0 * velocity), self.nu)
        return action.astype(np.float32), None


def test_filtered_velocities_are_what_the_env_and_the_whole_episode_both_observe(task):
    """adapt.joint_velocity_filter_s: the training env and the whole episode's controller filter
    the velocities the same way, step for step, so a policy plays the same grasp in both; the
    filtered input differs from the raw one."""
    import dataclasses

    cfg = task.config
    n = len(task.scene.hand_qpos_adr)
    filtered = dataclasses.replace(task, joint_velocity_filter_s=0.1)
    raw_policy, env_policy = (_VelocityPolicy(n, task.num_actuators) for _ in range(2))
    for t, policy in ((task, raw_policy), (filtered, env_policy)):
        env = ResidualGraspEnv(t)
        obs, _ = env.reset()
        for _ in range(cfg.pregrasp_step, cfg.end_step):
            obs, *_ = env.step(policy.predict(obs)[0])
    env_qpos = env.data.qpos.copy()

    played_policy = _VelocityPolicy(n, task.num_actuators)
    _, played = _play_from_pregrasp(filtered, played_policy, cfg.end_step)
    np.testing.assert_array_equal(np.array(played_policy.seen), np.array(env_policy.seen))
    np.testing.assert_array_equal(played[-1], env_qpos)
    # the first observation is the raw velocity itself, the later ones are smoothed
    np.testing.assert_array_equal(env_policy.seen[0], raw_policy.seen[0])
    assert not np.allclose(np.array(env_policy.seen[1:]), np.array(raw_policy.seen[1:]))


def test_a_standardised_policy_starts_at_the_primary_and_carries_the_primary_scale(task, setup):
    from pkda_datagen.adapt.standardize import StandardizedObservation, primary_observation_scale

    adapt = setup[0].settings.adapt.model_copy(
        update={"max_env_steps": 256, "n_steps": 128, "observation_scaling": "primary"}
    )
    scale = primary_observation_scale(task, adapt.observation_std_floor)
    env = ResidualGraspEnv(task)
    obs, _ = env.reset()
    assert scale.mean.shape == obs.shape and np.all(scale.std >= adapt.observation_std_floor)
    # the normalised time runs from 0 over the grasp phase: its mean lies inside, its spread is real
    assert 0.0 < scale.mean[-1] < 1.0 and scale.std[-1] > adapt.observation_std_floor
    cfg = task.config
    primary = cfg.primary.sim_qpos[cfg.pregrasp_step : cfg.end_step + 1]
    result = train_residual(task, adapt, seed=1, primary_qpos=primary)
    assert result.model is not None and result.zero_residual_error_m == 0.0
    extractor = result.model.policy.features_extractor
    assert isinstance(extractor, StandardizedObservation)
    np.testing.assert_allclose(extractor.mean.numpy(), scale.mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(extractor.std.numpy(), scale.std, rtol=1e-5)
