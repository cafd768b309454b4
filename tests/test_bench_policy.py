"""tools/bench_policy.py: how evaluated episodes are sorted by the way they failed."""

from __future__ import annotations

from pathlib import Path

import pytest

TOOLS = Path(__file__).resolve().parents[1] / "tools"


@pytest.fixture
def bench_policy(monkeypatch):
    monkeypatch.syspath_prepend(str(TOOLS))
    import bench_policy

    return bench_policy


def _verdict(success=False, grasp=True, follow=True, cause=""):
    return {"success": success, "sr_grasp": grasp, "sr_follow": follow, "drop_cause": cause}


def test_failures_are_counted_by_the_first_gate_they_miss(bench_policy):
    verdicts = [
        _verdict(success=True),
        _verdict(grasp=False, follow=False),  # never grasped: not also counted as a drop
        _verdict(follow=False, cause="dropped"),
        _verdict(follow=False, cause="dropped"),
        _verdict(follow=False, cause="slipped"),
        _verdict(follow=False),  # lost, with no cause recorded
        _verdict(),  # held all along, but TSR failed
    ]
    counts = bench_policy.failure_counts(verdicts)
    assert counts == {
        "success": 1,
        "not grasped": 1,
        "dropped": 2,
        "slipped": 1,
        "not followed": 1,
        "tsr": 1,
    }
    assert sum(counts.values()) == len(verdicts)
