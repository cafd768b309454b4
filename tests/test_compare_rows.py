"""tools/compare_rows.py: a lever's rows against its baseline's, task by task."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

TOOLS = Path(__file__).resolve().parents[1] / "tools"


@pytest.fixture
def compare_rows(monkeypatch):
    monkeypatch.syspath_prepend(str(TOOLS))
    import compare_rows

    return compare_rows


def _row(entry: str, success: bool, er: float, steps: int = 1000, pipeline: str = "pkda") -> dict:
    return {
        "entry": entry,
        "pipeline": pipeline,
        "success": success,
        "sr_grasp": True,
        "sr_follow": success,
        "tsr": True,
        "er_deg": er,
        "ep_m": er / 1000,
        "env_steps": steps,
    }


def _write(path: Path, rows: list[dict], torn_tail: bool = False) -> Path:
    text = "".join(json.dumps(r) + "\n" for r in rows)
    path.write_text(text + ('{"entry": "half' if torn_tail else ""))
    return path


def test_flips_and_the_like_for_like_orientation(compare_rows, tmp_path, capsys):
    base = _write(
        tmp_path / "base.jsonl",
        [_row("a", True, 10.0), _row("b", True, 20.0), _row("c", False, 90.0), _row("d", True, 5)],
    )
    new = _write(
        tmp_path / "new.jsonl",
        [
            _row("a", True, 30.0),
            _row("b", False, 80.0),
            _row("c", True, 70.0),
            _row("a", False, 1.0, pipeline="retarget_only"),
        ],
        torn_tail=True,
    )
    c = compare_rows.compare(
        compare_rows.pipeline_rows(base, "pkda"), compare_rows.pipeline_rows(new, "pkda")
    )
    assert c.tasks == ["a", "b", "c"]  # d is in one file only
    assert (c.gained, c.lost, c.both) == (["c"], ["b"], ["a"])
    assert c.base_counts["success"] == 2 and c.new_counts["success"] == 2
    assert compare_rows.main([str(base), str(new)]) == 0
    out = capsys.readouterr().out
    assert "gained c" in " ".join(out.split()) and "lost b" in " ".join(out.split())
    assert "base 10 / 10" in out and "new 30 / 30" in out  # Er over the one task kept by both


def test_a_file_that_is_not_rows_is_refused(compare_rows, tmp_path, capsys):
    good = _write(tmp_path / "good.jsonl", [_row("a", True, 1.0)])
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"task": "a"}\n')
    assert compare_rows.main([str(good), str(bad)]) == 2
    assert "bad.jsonl:1" in capsys.readouterr().err
    other = _write(tmp_path / "other.jsonl", [_row("z", True, 1.0)])
    assert compare_rows.main([str(good), str(other)]) == 2
    assert "no 'pkda' task is in both files" in capsys.readouterr().err
