"""variants.successes: an entry's later variants are not needed once it has that many successes."""

from pkda_datagen.manifest import load_manifest
from pkda_datagen.records import Verdict
from pkda_datagen.run_plan import EntryPlan
from pkda_datagen.variants.quota import SuccessQuota, still_needed


def _verdict(success: bool) -> dict:
    return Verdict(
        sr_grasp=success,
        sr_follow=success,
        ep_m=0.01,
        er_deg=5.0,
        intentions_human=[],
        intentions_robot=[],
        dtw_distance=0.1,
        tsr_success=success,
    ).to_dict()


def _plans(tmp_path):
    path = tmp_path / "m.yaml"
    path.write_text("""
entries:
  - id: mug
    source: {kind: grab-myodm, task: mug_drink3}
    variants: {count: 6, successes: 2}
  - id: cup
    source: {kind: grab-myodm, task: cup_pour1}
    variants: {count: 2}
""")
    return [EntryPlan(e, {}, [], "run") for e in load_manifest(path).entries]


def test_the_export_stops_at_the_target_in_variant_order(tmp_path):
    plans = _plans(tmp_path)
    results = {"mug.v000": True, "mug.v001": False, "mug.v002": True, "mug.v003": True}
    quota, needed = SuccessQuota(), []
    for plan in plans:
        if quota.needed(plan.entry):
            needed.append(plan.entry.id)
            quota.record(plan.entry, _verdict(results.get(plan.entry.id, False)))
    # v000 and v002 are the two successes: v003.. are not needed; cup has no target
    assert needed == ["mug", "mug.v000", "mug.v001", "mug.v002", "cup", "cup.v000", "cup.v001"]
    assert "variants.successes" in quota.skipped(plans[4].entry).reason


def test_a_variant_is_not_run_once_earlier_siblings_hold_the_target(tmp_path):
    plans = _plans(tmp_path)
    by_id = {p.entry.id: p for p in plans}
    outcomes = {"mug.v000": (None, _verdict(True))}
    assert still_needed(by_id["mug.v003"], plans, outcomes)  # one success known so far
    outcomes["mug.v002"] = (None, _verdict(True))
    assert still_needed(by_id["mug.v002"], plans, outcomes)  # only earlier siblings count
    assert not still_needed(by_id["mug.v003"], plans, outcomes)
    assert still_needed(by_id["cup.v001"], plans, outcomes) and still_needed(
        by_id["mug"], plans, outcomes
    )
