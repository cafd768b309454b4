"""Variant sampling and the manifest's ``variants:`` section."""

import numpy as np
import pytest
from pydantic import ValidationError

from pkda_datagen.manifest import load_manifest
from pkda_datagen.variants.settings import VariantSettings, sample_variants, variant_id

RANGES = dict(
    object_x_m=(-0.05, 0.05),
    object_y_m=(-0.02, 0.03),
    object_yaw_deg=(-30.0, 30.0),
    mass_scale=(0.8, 1.2),
    friction_scale=(0.5, 1.5),
    hand_offset_m=(-0.02, 0.02),
    gain_scale=(0.9, 1.1),
)


def test_draws_stay_in_their_ranges_and_spread_over_them():
    params = sample_variants(VariantSettings(count=400, **RANGES), "mug")
    assert [p.index for p in params] == list(range(400))
    x = np.array([p.object_shift_xy_m for p in params])
    yaw = np.array([p.object_yaw_deg for p in params])
    hand = np.array([p.hand_offset_m for p in params])
    mass = np.array([p.mass_scale for p in params])
    assert x[:, 0].min() >= -0.05 and x[:, 0].max() <= 0.05
    assert x[:, 1].min() >= -0.02 and x[:, 1].max() <= 0.03
    assert -30 <= yaw.min() < -25 and 25 < yaw.max() <= 30  # the whole range is used
    assert np.all(np.abs(hand) <= 0.02) and hand.std(axis=0).min() > 0.009
    assert 0.8 <= mass.min() and mass.max() <= 1.2
    assert len({p.object_yaw_deg for p in params}) == 400  # no two alike


def test_a_variant_never_changes_when_the_count_grows_and_entries_differ():
    few = sample_variants(VariantSettings(count=3, **RANGES), "mug")
    many = sample_variants(VariantSettings(count=50, **RANGES), "mug")
    assert few == many[:3]
    other = sample_variants(VariantSettings(count=3, **RANGES), "cup")
    assert other[0].object_yaw_deg != few[0].object_yaw_deg
    reseeded = sample_variants(VariantSettings(count=3, seed=1, **RANGES), "mug")
    assert reseeded[0].object_yaw_deg != few[0].object_yaw_deg


def test_default_ranges_give_nominal_variants():
    for p in sample_variants(VariantSettings(count=3), "mug"):
        assert not p.moves_object and not p.moves_hand
        assert (p.mass_scale, p.friction_scale, p.gain_scale) == (1.0, 1.0, 1.0)
        assert np.array_equal(p.object_motion(np.array([0.1, 0.2, 0.05])).rot_world, np.eye(3))


def test_a_reversed_range_is_refused_by_name():
    with pytest.raises(ValidationError, match="variants.object_yaw_deg"):
        VariantSettings(object_yaw_deg=(10, -10))
    with pytest.raises(ValidationError, match="mass_scale"):
        VariantSettings(mass_scale=(0.0, 1.0))  # a scale is positive


def test_manifest_expands_each_entry_into_its_variants(tmp_path):
    path = tmp_path / "m.yaml"
    path.write_text("""
defaults: {variants: {object_yaw_deg: [-10, 10]}}
entries:
  - id: mug
    source: {kind: grab-myodm, task: mug_drink3}
    variants: {count: 2}
  - id: cup
    source: {kind: grab-myodm, task: cup_pour1}
  - id: bad
    source: {kind: grab-myodm, task: cup_pour1}
    variants: {count: 1, gain_scale: [2, 1]}
""")
    m = load_manifest(path)
    assert [e.id for e in m.entries] == ["mug", "mug.v000", "mug.v001", "cup"]
    v = m.entries[1]
    assert v.parent_id == "mug" and v.variant is not None and v.index == m.entries[0].index
    assert v.id == variant_id("mug", 0) and -10 <= v.variant.object_yaw_deg <= 10
    assert v.settings == m.entries[0].settings
    assert m.entries[0].variant is None and m.entries[3].parent_id is None
    (bad,) = m.invalid
    assert bad.id == "bad" and "variants.gain_scale" in bad.problems[0]


def test_a_variant_id_taken_by_another_entry_is_reported(tmp_path):
    path = tmp_path / "m.yaml"
    path.write_text("""
entries:
  - id: mug
    source: {kind: grab-myodm, task: mug_drink3}
    variants: {count: 2}
  - id: mug.v001
    source: {kind: grab-myodm, task: mug_drink3}
""")
    m = load_manifest(path)
    assert [e.id for e in m.entries] == ["mug", "mug.v000", "mug.v001"]
    assert m.entries[2].parent_id is None  # the user's own entry keeps its id
    assert any(
        "variant id 'mug.v001' is another entry's id" in p for b in m.invalid for p in b.problems
    )


def test_robust_draws_are_seeded_apart_from_the_variants():
    from pkda_datagen.variants.settings import (
        ROBUST_CHECK_STREAM,
        ROBUST_TRAINING_STREAM,
        sample_robust_draws,
    )

    settings = VariantSettings(count=20, object_x_m=(-0.03, 0.03), object_yaw_deg=(-20, 20))
    variants = {v.object_shift_xy_m for v in sample_variants(settings, "e")}
    training = sample_robust_draws(settings, "e", ROBUST_TRAINING_STREAM, 20)
    checks = sample_robust_draws(settings, "e", ROBUST_CHECK_STREAM, 20)
    assert training == sample_robust_draws(settings, "e", ROBUST_TRAINING_STREAM, 20)
    shifts = [{p.object_shift_xy_m for p in d} for d in (training, checks)]
    assert not shifts[0] & variants and not shifts[1] & variants and not shifts[0] & shifts[1]
    for p in training + checks:
        assert -0.03 <= p.object_shift_xy_m[0] <= 0.03 and -20 <= p.object_yaw_deg <= 20
