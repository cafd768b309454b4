"""Hand-over step and policy ranking of the RL-Trainer (pure functions, no simulation)."""

import numpy as np

from pkda_datagen.adapt.candidate import Evaluation, FinalOutcome, handover_step
from pkda_datagen.metrics import sustained


def _ev(ret, reached=False, touched=False, handover=None):
    return Evaluation(
        ret, reached, True, True, 0.1, np.zeros((1, 1)), touched=touched, handover=handover
    )


def test_handover_is_the_latest_stable_lifted_hold():
    held = np.array([0, 1, 1, 1, 1, 1, 1, 0, 0], bool)
    lifted = np.array([0, 0, 1, 1, 1, 1, 1, 1, 1], bool)
    none = np.zeros(9, bool)
    # states 3..6 have held for >= 3 states and are lifted; the latest is 6 -> step 10 + 6
    assert handover_step(10, held, lifted, none, 3) == 16
    # held to the end: the paper's hand-over at the last state
    assert handover_step(10, np.ones(9, bool), np.ones(9, bool), none, 3) == 18
    # never lifted while held: none
    assert handover_step(10, held, np.zeros(9, bool), none, 1) is None
    # after a touch only: the touch at state 7 leaves no valid state
    touched = np.zeros(9, bool)
    touched[7] = True
    assert handover_step(10, held, lifted, touched, 1) is None


def test_sustained_runs_count_steps_at_the_control_rate():
    m = np.array([1, 1, 0, 1, 1, 1, 0, 1], bool)
    np.testing.assert_array_equal(
        sustained(m, np.arange(len(m)) / 10.0, 0.2), [0, 0, 0, 1, 1, 1, 0, 0]
    )  # 3 steps


def test_touching_the_target_ranks_above_return():
    primary = _ev(100.0, touched=True)
    trained = _ev(5000.0, touched=False, handover=40)
    assert primary.rank() > trained.rank()
    assert _ev(1.0, reached=True).rank() > _ev(9e9, touched=True, handover=3).rank()
    # a valid hand-over breaks the tie before the return does
    assert _ev(1.0, touched=True, handover=3).rank() > _ev(9e9, touched=True).rank()
    assert _ev(2.0).rank() > _ev(1.0).rank()


def _final(grasp=False, tsr=False, follow=False):
    return FinalOutcome(sr_grasp=grasp, tsr=tsr, sr_follow=follow)


def test_the_judged_whole_episode_ranks_first():
    reached_but_dropped = _ev(9e9, reached=True, touched=True, handover=5)
    reached_but_dropped.final = _final(grasp=True)
    transfers = _ev(1.0, handover=3)
    transfers.final = _final(grasp=True, tsr=True)
    assert transfers.rank() > reached_but_dropped.rank()
    follows = _ev(0.5, handover=3)
    follows.final = _final(grasp=True, tsr=True, follow=True)
    assert follows.rank() > transfers.rank()
    # a judged failure still ranks by the grasp phase, and an unjudged evaluation below any judged success
    unjudged = _ev(9e9, reached=True, touched=True, handover=5)
    assert transfers.rank() > unjudged.rank()
    assert reached_but_dropped.rank() > _ev(1e10, touched=True, handover=5).rank()


def test_training_stops_on_a_followed_transfer_or_unjudged_reach():
    ev = _ev(1.0, reached=True, handover=3)
    assert ev.succeeded  # not judged: the grasp phase's "reached"
    ev.final = _final(grasp=True, tsr=True)
    assert not ev.succeeded  # judged: grasped and TSR but dropped is no success: trains on
    ev.final = _final(grasp=True, tsr=True, follow=True)
    assert ev.succeeded
