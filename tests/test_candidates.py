"""tools/candidates.py: how steady the pinch was before the hand-over, on hand-made contact flags."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def candidates(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "tools"))
    import candidates

    return candidates


def _episode(contacts: list[str], rate_hz: float = 50.0) -> SimpleNamespace:
    """An episode whose fingertip links touch the object as written: one string per control step,
    'x' for a touching fingertip, the thumb first."""
    flags = np.array([[c == "x" for c in step] for step in contacts], bool)
    return SimpleNamespace(control_rate_hz=rate_hz, num_steps=len(flags), fingertip_contact=flags)


def test_a_steady_pinch_has_full_share_and_no_contact_changes(candidates):
    episode = _episode(["...."] * 10 + ["xx.."] * 20)
    share, changes = candidates.pinch_before_handover(episode, handover=29)
    assert share == 1.0
    assert changes == 0.0


def test_a_batted_object_has_a_low_share_and_many_changes(candidates):
    # thumb alone, then nothing, then the middle finger alone, over and over: never a pinch
    episode = _episode(["x...", "....", "..x.", "...."] * 8)
    share, changes = candidates.pinch_before_handover(episode, handover=31)
    assert share == 0.0
    window = int(round(candidates.PINCH_WINDOW_S * 50))  # 15 steps back: 16 states, 15 periods
    assert changes == pytest.approx(window / (window / 50.0))  # one finger comes or goes each step


def test_only_the_window_before_the_hand_over_counts(candidates):
    # a pinch long before the hand-over, then the thumb alone through the whole window
    steps = ["xx.."] * 20 + ["x..."] * 20
    share, changes = candidates.pinch_before_handover(_episode(steps), handover=39)
    assert share == 0.0 and changes == 0.0
    # the same flags read at a hand-over inside the pinch
    share, _ = candidates.pinch_before_handover(_episode(steps), handover=18)
    assert share == 1.0


def test_a_hand_over_past_the_end_reads_the_last_steps(candidates):
    episode = _episode(["xx.."] * 5 + ["x.x."] * 5)
    share, changes = candidates.pinch_before_handover(episode, handover=100)
    assert share == 1.0
    assert changes == pytest.approx(2 / (9 / 50.0))  # the index leaves and the middle comes, once
