"""tools/bench_transfer.py refuses what it cannot run before it trains anything."""

from __future__ import annotations

from pathlib import Path

import pytest

TOOLS = Path(__file__).resolve().parents[1] / "tools"


@pytest.fixture
def bench_transfer(monkeypatch):
    monkeypatch.syspath_prepend(str(TOOLS))
    import bench_transfer

    return bench_transfer


def test_unknown_pipeline_is_refused_with_the_valid_names(bench_transfer, capsys):
    manifest = Path(__file__).resolve().parents[1] / "manifests" / "tcdm40_pkda.yaml"
    rc = bench_transfer.main([str(manifest), "--pipelines", "pkda,retarget", "--limit", "1"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "['retarget']" in err and "retarget_only" in err
