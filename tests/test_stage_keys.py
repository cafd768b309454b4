"""Stage keys see code changes: an edited module of the package recomputes the stages."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

from pkda_datagen import artifacts

KEYS = """
import json, sys
from pkda_datagen.manifest import load_manifest
from pkda_datagen.stage_keys import stage_keys
print(json.dumps(stage_keys(load_manifest(sys.argv[1]).entries[0])))
"""


def _keys(package_parent: Path, manifest: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(package_parent), "HF_HUB_OFFLINE": "1"}
    out = subprocess.run(
        [sys.executable, "-c", KEYS, str(manifest)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        cwd=package_parent,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_an_edited_module_changes_the_transfer_key(tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(
        artifacts.PACKAGE_DIR, copy / "pkda_datagen", ignore=shutil.ignore_patterns("__pycache__")
    )
    shutil.copytree(
        artifacts.PACKAGE_DIR.parent / "hands", copy / "hands"
    )  # the hand YAMLs beside the package
    manifest = tmp_path / "m.yaml"
    manifest.write_text("entries: [{id: mug, source: {kind: grab-myodm, task: mug_drink3}}]\n")
    before = _keys(copy, manifest)
    again = _keys(copy, manifest)
    assert before == again  # deterministic
    plan = copy / "pkda_datagen" / "plan.py"
    plan.write_text(plan.read_text() + "\n# an algorithm change\n")
    after = _keys(copy, manifest)
    assert after["transfer"] != before["transfer"] and after["judge"] != before["judge"]


def test_code_digest_covers_every_module(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "a.py").write_text("x = 1\n")
    (pkg / "sub" / "b.py").write_text("y = 2\n")
    first = artifacts.code_digest(pkg)
    (pkg / "sub" / "b.py").write_text("y = 3\n")
    artifacts.code_digest.cache_clear()
    assert artifacts.code_digest(pkg) != first


def test_the_object_settings_reach_the_propose_key_only_with_the_clearance(tmp_path):
    """The object clearance (``retarget.max_object_penetration_m``) retargets against the object's
    collision geometry, so only then do the object settings change the propose key."""
    from pkda_datagen.manifest import load_manifest
    from pkda_datagen.stage_keys import stage_keys

    def propose_key(retarget: str, obj: str) -> str:
        path = tmp_path / "m.yaml"
        path.write_text(
            f"defaults: {{retarget: {retarget}, object: {obj}}}\n"
            "entries: [{id: mug, source: {kind: grab-myodm, task: mug_drink3}}]\n"
        )
        return stage_keys(load_manifest(path).entries[0])["propose"]

    off, on = "{}", "{max_object_penetration_m: 0.005}"
    coacd, auto = "{hulls: coacd}", "{hulls: auto}"
    assert propose_key(off, coacd) == propose_key(off, auto)
    assert propose_key(on, coacd) != propose_key(on, auto)
    assert propose_key(on, coacd) != propose_key(off, coacd)


def test_execution_noise_keys_the_variants_transfer_and_not_the_source(tmp_path):
    """A variant replayed with another execution noise is another episode; its source's training,
    and the variant's drawn scene, are the same."""
    from pkda_datagen.manifest import load_manifest
    from pkda_datagen.stage_keys import stage_keys

    def keys(noise: str) -> tuple[dict, dict]:
        path = tmp_path / "m.yaml"
        path.write_text(
            f"defaults: {{variants: {{count: 1, robust_env_steps: 64, {noise}}}}}\n"
            "entries: [{id: mug, source: {kind: grab-myodm, task: mug_drink3}}]\n"
        )
        source, variant = load_manifest(path).entries
        return stage_keys(source), stage_keys(variant)

    off_source, off_variant = keys("execution_noise_rad: 0")
    on_source, on_variant = keys("execution_noise_rad: 0.01")
    longer_source, longer_variant = keys(
        "execution_noise_rad: 0.01, execution_noise_correlation_s: 0.3"
    )
    assert on_source == off_source == longer_source  # the robust residual's training too
    assert on_variant["propose"] == off_variant["propose"]
    assert len({off_variant["transfer"], on_variant["transfer"], longer_variant["transfer"]}) == 3
    assert on_variant["judge"] != off_variant["judge"]
