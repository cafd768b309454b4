"""The manifest examples of every input kind validate (their data paths are placeholders)."""

from __future__ import annotations

from pathlib import Path

import pytest

from pkda_datagen.manifest import load_manifest

EXAMPLES = Path(__file__).resolve().parents[2] / "manifests" / "examples"
KINDS = ("grab", "dexycb", "taco", "hold", "video", "keypoints", "demo")


@pytest.mark.parametrize("kind", KINDS)
def test_example_validates(kind):
    manifest = load_manifest(EXAMPLES / f"{kind}.yaml")
    assert not manifest.invalid, [p for x in manifest.invalid for p in x.problems]
    assert [e.source.kind for e in manifest.entries] == [kind]
