"""The dataset card written at a dataset's root."""

from __future__ import annotations

import yaml

from pkda_datagen.export.card import CardEpisode, CardFacts, dataset_card


def _episode(i: int, licence: str = "CC-BY-4.0", **verdict) -> CardEpisode:
    v = {
        "sr_grasp": True,
        "sr_follow": True,
        "tsr_success": True,
        "ep_m": 0.01 * (i + 1),
        "er_deg": 10.0 * (i + 1),
    }
    return CardEpisode(
        entry_id=f"e{i}",
        source_kind="grab-myodm",
        source_id=f"task{i}",
        licence=licence,
        verdict={**v, **verdict},
    )


def test_card_front_matter_statistics_and_provenance():
    facts = CardFacts(
        repo_id="pkda/x_adroit_50hz",
        hand="adroit",
        fps=50,
        keep="successes",
        settings={"pipeline": "pkda", "seed": 0},
        command="pkda-datagen m.yaml",
        code_digest="abc",
        episodes=[_episode(0), _episode(1, sr_follow=False), _episode(2)],
    )
    text = dataset_card(facts)
    front = yaml.safe_load(text.split("---")[1])
    assert front["license"] == "cc-by-4.0" and "robotics" in front["task_categories"]
    assert (
        "**episodes:** 3" in text
        and "| 100.0 % | 66.7 % | 100.0 % | 0.020 / 0.020 | 20.0 / 20.0 |" in text
    )
    assert "pkda-datagen m.yaml" in text and "code digest `abc`" in text and "`task1`" in text
    assert "pipeline `pkda`" in text and "seed: 0" in text


def test_mixed_licences_are_all_listed():
    facts = CardFacts(
        repo_id="r",
        hand="leap",
        fps=25,
        keep="all",
        settings={"pipeline": "retarget_only"},
        episodes=[_episode(0, "A licence"), _episode(1, "B")],
    )
    text = dataset_card(facts)
    assert yaml.safe_load(text.split("---")[1])["license"] == "other"
    assert "A licence; B" in text and "retargeting and primary control only" in text
