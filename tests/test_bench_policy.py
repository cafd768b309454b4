"""tools/bench_policy.py: how evaluated episodes are sorted by the way they failed, and the interval
of a measured success rate."""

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


def test_wilson_interval_brackets_the_rate_and_narrows_with_more_scenes(bench_policy):
    lo, hi = bench_policy.wilson_interval(15, 50)
    assert lo == pytest.approx(0.191, abs=1e-3) and hi == pytest.approx(0.438, abs=1e-3)
    assert bench_policy.wilson_interval(0, 50)[0] == 0.0
    assert bench_policy.wilson_interval(50, 50)[1] == 1.0
    lo4, hi4 = bench_policy.wilson_interval(60, 200)
    assert lo < lo4 < 0.3 < hi4 < hi
    with pytest.raises(ValueError, match="successes"):
        bench_policy.wilson_interval(51, 50)


def test_each_variant_count_keeps_its_own_dataset_and_checkpoints(bench_policy):
    assert bench_policy._condition_name("source", 0) == "source"
    assert bench_policy._condition_name("variants", bench_policy.DEFAULT_COUNT) == "variants"
    assert bench_policy._condition_name("variants", 300) == "variants300"
    assert bench_policy._condition_name("source", 0, None, timed=True) == "source_time"
    assert bench_policy._condition_name("variants", 300, {"a": 1}).startswith("variants300_")
    assert bench_policy._condition_name("variants", 300, {"a": 1}) != bench_policy._condition_name(
        "variants", 300, {"a": 2}
    )
