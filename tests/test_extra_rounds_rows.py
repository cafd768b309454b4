"""tools/extra_rounds_rows.py: further learners' rows taken in as the trainer takes its rounds."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

TOOLS = Path(__file__).resolve().parents[1] / "tools"


@pytest.fixture
def tool(monkeypatch):
    monkeypatch.syspath_prepend(str(TOOLS))
    import extra_rounds_rows

    return extra_rounds_rows


def _row(entry: str, grasp: bool, tsr: bool, follow: bool, steps: int, er: float = 10.0) -> dict:
    return {
        "hand": "adroit",
        "stopped_by": "transfer success, followed"
        if grasp and tsr and follow
        else "env step budget",
        "entry": entry,
        "pipeline": "pkda",
        "success": grasp and tsr and follow,
        "sr_grasp": grasp,
        "tsr": tsr,
        "sr_follow": follow,
        "ep_m": er / 1000,
        "er_deg": er,
        "dtw": 0.1,
        "minutes": steps / 10000,
        "env_steps": steps,
    }


def test_a_later_learner_replaces_a_failing_row_only_when_it_ranks_higher(tool):
    base = [
        _row("held", True, True, True, 5000),
        _row("rescued", True, True, False, 100, er=50.0),
        _row("grasped_late", False, False, False, 100),
        {**_row("retarget", False, False, False, 0), "pipeline": "retarget_only"},
    ]
    third = [
        _row("rescued", True, True, True, 30, er=12.0),
        _row("grasped_late", True, True, False, 60, er=40.0),
    ]
    fourth = [_row("grasped_late", True, True, False, 60, er=5.0)]  # ties: the earlier row stays
    combined, changes, unused = tool.combine(base, [third, fourth])
    by = {(r["entry"], r["pipeline"]): r for r in combined}
    assert by[("held", "pkda")] == base[0]
    assert by[("retarget", "retarget_only")] == base[3]
    rescued = by[("rescued", "pkda")]
    assert rescued["success"] and rescued["er_deg"] == 12.0
    assert rescued["env_steps"] == 130  # the fourth learner never ran for it
    assert rescued["minutes"] == pytest.approx(0.013)
    late = by[("grasped_late", "pkda")]
    assert (late["sr_grasp"], late["tsr"], late["success"]) == (True, True, False)
    assert late["er_deg"] == 40.0 and late["env_steps"] == 220
    assert late["minutes"] == pytest.approx(0.022)
    assert [c.split(":")[0] for c in changes] == ["rescued", "grasped_late"]
    assert unused == []


@pytest.mark.parametrize(
    "base_flags, later_flags, replaced",
    [
        ((True, True, False), (True, False, False), False),  # grasped + TSR beats grasp alone
        ((True, False, False), (False, True, False), False),  # SR Grasp ranks above TSR
        ((False, True, False), (True, False, False), True),
        ((True, True, False), (True, True, True), True),
    ],
)
def test_the_trainers_order_of_the_judged_flags(tool, base_flags, later_flags, replaced):
    (row,), _, _ = tool.combine([_row("t", *base_flags, 100)], [[_row("t", *later_flags, 50)]])
    assert (row["sr_grasp"], row["tsr"], row["sr_follow"]) == (
        later_flags if replaced else base_flags
    )
    assert row["env_steps"] == 150


def test_no_round_after_the_wall_clock_safety_net_or_for_a_success(tool):
    timed_out = {**_row("slow", True, False, False, 100), "stopped_by": "wall-clock budget"}
    held = _row("held", True, True, True, 100)
    (slow, done), _, unused = tool.combine(
        [timed_out, held], [[_row("slow", True, True, True, 40), _row("held", True, True, True, 9)]]
    )
    assert slow == timed_out and done == held
    assert unused == ["learner file 1: held", "learner file 1: slow"]


def test_a_learner_row_of_another_hand_is_refused(tool):
    with pytest.raises(ValueError, match="hand 'allegro', BASE's for 'adroit'"):
        tool.combine(
            [_row("t", True, False, False, 100)],
            [[{**_row("t", True, True, True, 9), "hand": "allegro"}]],
        )


def test_a_failing_task_missing_from_a_learner_file_is_named(tool):
    with pytest.raises(ValueError, match="lost has no success before learner file 1"):
        tool.combine(
            [_row("lost", True, False, False, 100)], [[_row("other", True, True, True, 9)]]
        )


def test_the_command_prints_both_totals_and_writes_the_combined_rows(tool, tmp_path, capsys):
    base = tmp_path / "base.jsonl"
    extra = tmp_path / "third.jsonl"
    out = tmp_path / "combined.jsonl"
    base.write_text(json.dumps(_row("a", True, True, False, 100)) + "\n")
    extra.write_text(json.dumps(_row("a", True, True, True, 40)) + "\n")
    assert tool.main([str(base), str(extra), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "a: learner file 1 succeeds" in printed
    assert "BASE" in printed and "with the further learners" in printed
    assert "hold after the grasp: held 1" in printed
    (row,) = [json.loads(line) for line in out.read_text().splitlines()]
    assert row["success"] and row["env_steps"] == 140
    assert tool.main([str(base), str(tmp_path / "missing.jsonl")]) == 2
