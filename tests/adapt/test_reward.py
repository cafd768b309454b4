"""The unified reward of paper A.3 on hand-made states (no simulator)."""

import numpy as np
import pytest

from pkda_datagen.adapt.reward import (
    RewardState,
    RewardWeights,
    approach_reward,
    close_enough,
    contact_reward,
    grasp_reward,
    have_touched,
    imitation_reward,
    lift_reward,
    unified_reward,
)

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def state(
    dist=(0.01, 0.02),
    contact=(True, True, False, False, False),
    q=(0.5, 0.5),
    qt=(0.5, 0.5),
    h=0.0,
    pos=(0.0, 0.0, 0.0),
    target=(0.0, 0.0, 0.1),
    quat=IDENTITY,
    friction_use=float("nan"),
    reference_quat=None,
):
    return RewardState(
        tip_to_grasp_m=np.array(dist),
        distal_contact=np.array(contact),
        thumb_index=0,
        q_fingers=np.array(q),
        q_fingers_target=np.array(qt),
        height_m=h,
        object_pos_world=np.array(pos),
        object_quat_wxyz=np.asarray(quat),
        target_pos_world=np.array(target),
        target_quat_wxyz=IDENTITY,
        friction_use=friction_use,
        reference_quat_wxyz=None if reference_quat is None else np.asarray(reference_quat),
    )


def test_approach_reward_is_the_improvement_over_the_running_minimum():
    r, d = approach_reward(0.30, 0.30)
    assert r == 0.0 and d == 0.30
    r, d = approach_reward(0.25, d)
    assert r == pytest.approx(0.05) and d == 0.25
    r, d = approach_reward(0.28, d)  # moving away: no reward, the minimum stays
    assert r == 0.0 and d == 0.25
    r, d = approach_reward(0.20, d)
    assert r == pytest.approx(0.05) and d == 0.20


def test_close_enough_needs_every_tip_within_eps():
    assert close_enough(np.array([0.01, 0.06]), 0.06)
    assert not close_enough(np.array([0.01, 0.0601]), 0.06)
    assert not close_enough(np.array([]), 0.06)


def test_contact_and_imitation_rewards():
    assert contact_reward(np.array([True, False, True])) == 2.0
    assert imitation_reward(np.array([1.0, 0.0]), np.array([2.0, 0.0])) == pytest.approx(1.0)
    assert imitation_reward(np.array([1.0, 0.0]), np.array([0.0, 3.0])) == pytest.approx(0.0)
    assert imitation_reward(np.zeros(2), np.ones(2)) == 0.0
    assert grasp_reward(np.array([True, True]), np.ones(2), np.ones(2), 1.0, 2.0) == pytest.approx(
        4.0
    )


def test_have_touched_needs_thumb_and_one_other():
    assert have_touched(np.array([True, False, True, False, False]), 0)
    assert not have_touched(np.array([True, False, False, False, False]), 0)
    assert not have_touched(np.array([False, True, True, True, True]), 0)


def test_lift_reward_piecewise():
    assert lift_reward(0.0, np.zeros(3), IDENTITY, np.zeros(3), IDENTITY) == 0.0
    assert lift_reward(0.01, np.zeros(3), IDENTITY, np.zeros(3), IDENTITY) == pytest.approx(1.0)
    assert lift_reward(0.02, np.zeros(3), IDENTITY, np.zeros(3), IDENTITY) == pytest.approx(2.0)
    # above 0.02 m: 15 at the target, minus min(5, 10 G) and min(5, 50 d)
    assert lift_reward(0.05, np.zeros(3), IDENTITY, np.zeros(3), IDENTITY) == pytest.approx(15.0)
    quat_01 = np.array([np.cos(0.05), np.sin(0.05), 0.0, 0.0])  # 0.1 rad about x
    assert lift_reward(
        0.05, np.array([0, 0, 0.04]), quat_01, np.zeros(3), IDENTITY
    ) == pytest.approx(15 - 1 - 2)
    upside_down = np.array([0.0, 1.0, 0.0, 0.0])  # pi about x: both penalties saturate at 5
    assert lift_reward(
        0.05, np.array([0, 0, 1.0]), upside_down, np.zeros(3), IDENTITY
    ) == pytest.approx(5.0)


def test_unified_reward_gates_and_weights():
    w = RewardWeights()
    # not close enough, no HT: only the approach term, alpha_1 = 10
    t = unified_reward(state(dist=(0.05, 0.07), contact=(False,) * 5), d_closest_m=0.15, weights=w)
    assert not t.ce and not t.ht
    assert t.total == pytest.approx(10 * 0.03) and t.d_closest_m == pytest.approx(0.12)
    # CE with two distal contacts and a perfect posture: + 10 * (1 * 2 + 1 * 1); HT with h = 0 adds 0
    t = unified_reward(state(), d_closest_m=0.03, weights=w)
    assert t.ce and t.ht and t.grasp == pytest.approx(3.0) and t.lift == 0.0
    assert t.total == pytest.approx(10 * 0.0 + 10 * 3.0)
    # lifted 1 cm: + 20 * 1
    t = unified_reward(state(h=0.01), d_closest_m=0.03, weights=w)
    assert t.total == pytest.approx(30.0 + 20.0)
    # lifted to the target: lift 15 -> + 300
    t = unified_reward(state(h=0.1, pos=(0, 0, 0.1)), d_closest_m=0.03, weights=w)
    assert t.lift == pytest.approx(15.0) and t.total == pytest.approx(30.0 + 300.0)
    # HT without CE: lift reward counts, grasp reward does not
    t = unified_reward(state(dist=(0.01, 0.2), h=0.01), d_closest_m=0.21, weights=w)
    assert not t.ce and t.ht and t.total == pytest.approx(20.0)


def test_the_grip_margin_term_pays_the_unused_friction_of_a_lifted_grip_only():
    from dataclasses import replace

    paper = RewardWeights()
    ours = replace(paper, grip_margin=50.0)
    lifted = state(h=0.05, pos=(0.0, 0.0, 0.1), friction_use=0.3)
    base = unified_reward(lifted, 1.0, paper)
    assert base.grip_margin == 0.0  # off by default: the paper's reward
    with_margin = unified_reward(lifted, 1.0, ours)
    assert with_margin.grip_margin == pytest.approx(0.7)
    assert with_margin.total == pytest.approx(base.total + 50.0 * 0.7)
    resting = state(h=0.0, friction_use=0.3)  # below the lift switch: nothing
    assert unified_reward(resting, 1.0, ours).total == unified_reward(resting, 1.0, paper).total
    no_thumb = state(h=0.05, contact=(False, True, True, False, False), friction_use=0.3)
    assert unified_reward(no_thumb, 1.0, ours).grip_margin == 0.0
    sliding = state(h=0.05, friction_use=1.4)  # at (or numerically past) the cone's edge
    assert unified_reward(sliding, 1.0, ours).grip_margin == 0.0
    unknown = state(h=0.05)
    assert unified_reward(unknown, 1.0, ours).grip_margin == 0.0


def test_the_orientation_term_charges_the_angle_to_the_demonstration_in_every_stage():
    from dataclasses import replace

    paper = RewardWeights()
    ours = replace(paper, orientation=100.0)
    quarter_turn_z = np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])  # 90 deg about z
    for resting_or_lifted in (state(h=0.0), state(h=0.05, pos=(0.0, 0.0, 0.1))):
        turned = replace(resting_or_lifted, reference_quat_wxyz=quarter_turn_z)
        base = unified_reward(turned, 1.0, paper)
        assert base.orientation == 0.0  # off by default: the paper's reward
        with_term = unified_reward(turned, 1.0, ours)
        assert with_term.orientation == pytest.approx(-0.5)
        assert with_term.total == pytest.approx(base.total - 50.0)
    on_reference = replace(state(), reference_quat_wxyz=IDENTITY)
    assert unified_reward(on_reference, 1.0, ours).orientation == pytest.approx(0.0)
    no_reference = state()  # the env gives no reference when the term is off
    assert unified_reward(no_reference, 1.0, ours).orientation == 0.0


def test_action_change_reward_is_minus_the_mean_absolute_change():
    from pkda_datagen.adapt.reward import action_change_reward

    assert action_change_reward(np.array([0.5, -0.5]), np.array([0.5, -0.5])) == 0.0
    assert action_change_reward(np.array([1.0, 0.0, -1.0]), np.zeros(3)) == pytest.approx(-2 / 3)


def test_the_orientation_term_before_lift_spares_only_the_held_and_lifted_object():
    from dataclasses import replace

    ours = replace(RewardWeights(), orientation=100.0, orientation_stage="before_lift")
    quarter_turn_z = np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])
    held = (True, True, False, False, False)  # thumb + index: HT
    index_only = (False, True, False, False, False)
    for charged in (
        state(h=0.0, contact=held),  # held, still on the table
        state(h=0.05, contact=index_only),  # up, but not held (flicked by one finger)
    ):
        turned = replace(charged, reference_quat_wxyz=quarter_turn_z)
        assert unified_reward(turned, 1.0, ours).orientation == pytest.approx(-0.5)
    lifted = replace(state(h=0.05, contact=held), reference_quat_wxyz=quarter_turn_z)
    terms = unified_reward(lifted, 1.0, ours)
    assert terms.orientation == 0.0  # eq. 12 charges the lifted object's orientation itself
    assert terms.total == pytest.approx(unified_reward(lifted, 1.0, RewardWeights()).total)
