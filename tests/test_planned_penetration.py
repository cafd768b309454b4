"""tools/planned_penetration.py on a real entry: how deep the primary trajectory plans the fingers
in the object, with and without the object clearance (its command line: test_approach_touch.py)."""

from __future__ import annotations

import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MANIFEST = ROOT / "manifests" / "tcdm40_pkda.yaml"
CLEARED = ROOT / "manifests" / "ablations" / "tcdm40_pkda_clearance.yaml"


@pytest.fixture
def planned(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "tools"))
    return importlib.import_module("planned_penetration")


def test_the_clearance_plans_the_fingers_shallower(planned):
    base = planned.planned_penetration(str(MANIFEST), "mug_drink3", "")
    cleared = planned.planned_penetration(str(CLEARED), "mug_drink3", "")
    assert base is not None and cleared is not None
    assert base.fingers == cleared.fingers == ["thumb", "index", "middle", "ring", "little"]
    assert 0 <= base.pregrasp_step < base.end_step
    # Adroit's retargeted fingers sink over a centimetre into the mug (docs/hold.md) ...
    assert base.deepest_m > 0.01 and base.median_m > 0.005
    # ... and the clearance (5 mm allowed) takes the typical step's depth down
    assert cleared.median_m < base.median_m
    touched = [t for t in base.first_touch_step if t is not None]
    assert touched and all(0 <= t <= base.end_step - base.pregrasp_step for t in touched)
