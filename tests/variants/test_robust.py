"""The robust residual (variants.robust_env_steps): trained after the source entry's own episode,
stored beside its policy for the variants, and leaving that episode as it was; and
variants.robust_from_start: ContactAdapt's own training over the drawn scenes; and
variants.robust_stop_checks: its candidates checked on drawn scenes."""

import dataclasses

import numpy as np
import pytest

from pkda_datagen import artifacts as art
from pkda_datagen.manifest import load_manifest
from pkda_datagen.runner import RunOptions, run_manifest
from pkda_datagen.stage_keys import stage_keys
from tests.variants.latest_checkpoint import latest_checkpoint_kept

RANGES = (
    "object_x_m: [-0.03, 0.03], object_y_m: [-0.03, 0.03], object_yaw_deg: [-20, 20], "
    "mass_scale: [0.8, 1.2], friction_scale: [0.8, 1.2], hand_offset_m: [-0.02, 0.02]"
)


@pytest.fixture(scope="module")
def ran(tmp_path_factory):
    folder = tmp_path_factory.mktemp("robust")
    path = folder / "m.yaml"
    path.write_text(f"""
output: out
defaults:
  hand: adroit
  max_seconds: 1.2
  control: {{control_rate_hz: 25}}
  adapt: {{max_env_steps: 256, n_steps: 64, n_envs: 1}}
  export: {{keep: all, lerobot: false, rerun: false}}
entries:
  - id: plain
    source: {{kind: grab-myodm, task: mug_drink3}}
    variants: {{count: 1, {RANGES}}}
  - id: robust
    source: {{kind: grab-myodm, task: mug_drink3}}
    variants: {{count: 1, {RANGES}, robust_env_steps: 64, robust_scenes: 2, robust_checks: 1}}
  - id: from_start
    source: {{kind: grab-myodm, task: mug_drink3}}
    variants: {{count: 1, {RANGES}, robust_from_start: true, robust_scenes: 2}}
""")
    manifest = load_manifest(path)
    with latest_checkpoint_kept():
        return manifest, run_manifest(manifest, RunOptions(progress=False))


def test_the_robust_residual_is_stored_beside_the_sources_policy(ran):
    manifest, report = ran
    rows = {r["entry"]: r for r in report.rows}
    assert all(r["status"] == "ok" for r in rows.values()), rows
    plain = art.grasp_from_bytes(art.EntryStore(manifest.output, "plain").read("grasp"))
    robust = art.grasp_from_bytes(art.EntryStore(manifest.output, "robust").read("grasp"))
    assert plain.variant_model is None and plain.variant_model_note == ""
    assert robust.model is not None
    # its budget is one PPO rollout: one checkpoint after the start, each judged on the source
    # and the 1 check draw; the source scene and the 2 training draws are trained on
    note = robust.variant_model_note
    assert note.startswith("robust residual: 64 env steps over 3 scenes"), note
    assert "successes of 2 checked episodes" in note and " at 0 steps, " in note, note
    assert " at 64 steps; " in note and "kept" in note, note


def test_the_source_episode_does_not_change(ran):
    manifest, _ = ran
    a = art.episode_from_bytes(art.EntryStore(manifest.output, "plain").read("transfer"))
    b = art.episode_from_bytes(art.EntryStore(manifest.output, "robust").read("transfer"))
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y, err_msg=f.name)


def test_the_robust_settings_key_the_transfer_only_when_on(ran):
    manifest, _ = ran
    entries = {e.id: e for e in manifest.entries}
    plain, robust = entries["plain"], entries["robust"]
    assert stage_keys(plain)["propose"] == stage_keys(robust)["propose"]
    assert stage_keys(plain)["transfer"] != stage_keys(robust)["transfer"]
    off = robust.settings.variants.model_copy(update={"robust_env_steps": 0})
    unchanged = dataclasses.replace(
        robust, settings=robust.settings.model_copy(update={"variants": off})
    )
    assert stage_keys(unchanged)["transfer"] == stage_keys(plain)["transfer"]


def test_training_from_the_start_stores_one_policy_for_source_and_variants(ran):
    manifest, report = ran
    rows = {r["entry"]: r for r in report.rows}
    assert rows["from_start"]["status"] == "ok" and rows["from_start.v000"]["status"] == "ok"
    grasp = art.grasp_from_bytes(art.EntryStore(manifest.output, "from_start").read("grasp"))
    assert grasp.variant_model is None  # the variants replay the policy the source was made with
    entries = {e.id: e for e in manifest.entries}
    plain, from_start = entries["plain"], entries["from_start"]
    assert stage_keys(plain)["transfer"] != stage_keys(from_start)["transfer"]
    off = from_start.settings.variants.model_copy(update={"robust_from_start": False})
    unchanged = dataclasses.replace(
        from_start, settings=from_start.settings.model_copy(update={"variants": off})
    )
    assert stage_keys(unchanged)["transfer"] == stage_keys(plain)["transfer"]


def test_candidate_checks_play_the_check_draws_as_variants_are_played(ran):
    from pkda_datagen.variants.robust import (
        _judged_success,
        candidate_checks,
        variant_case,
        wants_robust_stop,
    )
    from pkda_datagen.variants.settings import ROBUST_CHECK_STREAM, sample_robust_draws

    manifest, _ = ran
    plain = next(e for e in manifest.entries if e.id == "plain")
    variants = plain.settings.variants.model_copy(
        update={"robust_checks": 2, "robust_stop_checks": 1}
    )
    entry = dataclasses.replace(
        plain, settings=plain.settings.model_copy(update={"variants": variants})
    )
    assert wants_robust_stop(entry) and not wants_robust_stop(plain)
    assert stage_keys(entry)["transfer"] != stage_keys(plain)["transfer"]
    store = art.EntryStore(manifest.output, "plain")
    demo = art.demo_from_bytes(store.read("source"))
    proposal = art.proposal_from_bytes(store.read("propose"))
    grasp = art.grasp_from_bytes(store.read("grasp"))
    checks = candidate_checks(entry, demo, proposal)
    assert (checks.wanted, checks.total) == (1, 2)
    held = checks.make(grasp)(grasp.model, grasp)
    draws = sample_robust_draws(variants, entry.id, ROBUST_CHECK_STREAM, 2)
    cases = [variant_case(entry, demo, proposal, grasp, p) for p in draws]
    assert held == sum(_judged_success(c, grasp.model, grasp) for c in cases)


def test_robust_stop_checks_cannot_exceed_the_checks_drawn(tmp_path):
    path = tmp_path / "m.yaml"
    path.write_text(
        "output: out\nentries:\n  - id: mug\n    source: {kind: grab-myodm, task: mug_drink3}\n"
        "    variants: {count: 1, robust_checks: 2, robust_stop_checks: 3}\n"
    )
    manifest = load_manifest(path)
    (bad,) = manifest.invalid
    assert not manifest.entries and bad.id == "mug"
    assert any("variants.robust_stop_checks (3) cannot exceed" in p for p in bad.problems), bad


def test_robust_stop_checks_needs_judged_candidates(tmp_path):
    path = tmp_path / "m.yaml"
    path.write_text(
        "output: out\nentries:\n  - id: mug\n    source: {kind: grab-myodm, task: mug_drink3}\n"
        "    adapt: {judge_whole_episode: false}\n"
        "    variants: {count: 1, robust_stop_checks: 1}\n"
    )
    (bad,) = load_manifest(path).invalid
    assert any("needs adapt.judge_whole_episode: true" in p for p in bad.problems), bad
