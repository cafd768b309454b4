"""tools/approach_touch.py on a real entry: the zero residual's first meeting with the object."""

from __future__ import annotations

import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MANIFEST = ROOT / "manifests" / "tcdm40_pkda.yaml"


@pytest.fixture
def approach_touch(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "tools"))
    import approach_touch

    return approach_touch


@pytest.mark.parametrize("tool", ["approach_touch", "planned_penetration"])
def test_an_unknown_task_is_refused_with_the_entries(tool, monkeypatch, capsys):
    """Both per-entry diagnostics read their command line with ``candidates.manifest_tasks``."""
    monkeypatch.syspath_prepend(str(ROOT / "tools"))
    module = importlib.import_module(tool)
    with pytest.raises(SystemExit) as stopped:
        module.main([str(MANIFEST), "--tasks", "duck_lift,no_such_task"])
    assert stopped.value.code == 2
    err = capsys.readouterr().err
    assert "no_such_task" in err and "duck_lift" in err


def test_the_zero_residual_approach_is_recorded_within_the_grasp_phase(approach_touch):
    from candidates import entry_player

    _, player = entry_player(str(MANIFEST), "duck_lift", "", {})
    found = approach_touch.approach_touch(player)
    assert 0 <= found.pregrasp_step < found.end_step
    if found.pushed_at_step is not None:
        assert found.pregrasp_step <= found.pushed_at_step <= found.end_step
    assert found.pushed_at_end_m >= 0.0
    model = player.scene.model
    hand_bodies = {model.body(b).name.removeprefix("hand/") for b in range(model.nbody)}
    for body, force_n in found.pressing_n.items():
        assert body in hand_bodies and force_n > approach_touch.PRESSING_N
    # the grasp phase's fingers reach the duck: some hand body pressed on it
    assert found.pressing_n
