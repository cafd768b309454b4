"""tools/replay_variants.py --open-loop: the source episode's residual is recorded per episode and
replayed step by step from each episode's pre-grasp (the observation's normalised time, 0 there)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

TOOLS = Path(__file__).resolve().parents[1] / "tools"


@pytest.fixture
def replay_variants(monkeypatch):
    monkeypatch.syspath_prepend(str(TOOLS))
    import replay_variants

    return replay_variants


class _Counting:
    """A policy whose action is the number of calls so far."""

    def __init__(self) -> None:
        self.calls = 0

    def predict(self, obs, deterministic=True):
        self.calls += 1
        return np.array([self.calls], np.float32), None


def _obs(t_norm: float) -> np.ndarray:
    return np.array([0.3, -1.0, t_norm], np.float32)


def test_the_recorder_keeps_the_last_episode_only(replay_variants):
    recorder = replay_variants.RecordedResidual(_Counting())
    for t in (0.0, 0.5, 1.0, 0.0, 0.5):  # two episodes, the second one two steps long
        recorder.predict(_obs(t))
    assert [float(a[0]) for a in recorder.actions] == [4.0, 5.0]


def test_open_loop_replays_from_each_pre_grasp_and_holds_the_last_action(replay_variants):
    actions = [np.array([k], np.float32) for k in (1.0, 2.0, 3.0)]
    policy = replay_variants.OpenLoopResidual(actions)
    first = [float(policy.predict(_obs(t))[0][0]) for t in (0.0, 0.2, 0.4, 0.6, 0.8)]
    again = [float(policy.predict(_obs(t))[0][0]) for t in (0.0, 0.3)]
    assert first == [1.0, 2.0, 3.0, 3.0, 3.0]  # a longer grasp phase keeps the last action
    assert again == [1.0, 2.0]  # a new episode starts from the first
    with pytest.raises(ValueError, match="no recorded residual"):
        replay_variants.OpenLoopResidual([])
