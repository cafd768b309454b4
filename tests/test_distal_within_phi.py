"""tools/distal_within_phi.py on a real entry: the distance test never counts more than the
bounding-sphere test, and every phalanx only the spheres count is farther than phi."""

from __future__ import annotations

import importlib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_distance_test_is_within_the_bounding_sphere_test(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "tools"))
    tool = importlib.import_module("distal_within_phi")
    candidates = importlib.import_module("candidates")
    manifest = str(ROOT / "manifests" / "tcdm40_pkda.yaml")

    _, player = candidates.entry_player(manifest, "duck_lift", "", {})
    found = tool.within_phi(player.task)
    assert found.steps > 0
    assert 0 < found.phi_flags <= found.sphere_flags
    assert found.phi_ht_steps <= found.sphere_ht_steps
    assert len(found.sphere_only_m) == found.sphere_flags - found.phi_flags
    assert all(d > player.task.phi_m for d in found.sphere_only_m)
