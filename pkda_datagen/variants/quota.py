"""Scheduling variants: a variant starts once its source entry is settled, reads that entry's
stored artifacts, and is not needed once ``variants.successes`` earlier siblings succeeded
(:class:`SuccessQuota`, applied in variant order by the run and by the export alike)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

from pkda_datagen import artifacts as art
from pkda_datagen.manifest import Entry
from pkda_datagen.run_plan import EntryPlan
from pkda_datagen.worker import EntryOutcome


class SuccessQuota:
    """``variants.successes``: once an entry has that many successful variants, in variant order,
    its later variants are not needed (not exported; :func:`still_needed` does not run them)."""

    def __init__(self) -> None:
        self.successes: Counter[str] = Counter()

    def needed(self, entry: Entry) -> bool:
        target = entry.settings.variants.successes
        parent = entry.parent_id
        return parent is None or target is None or self.successes[parent] < target

    def record(self, entry: Entry, verdict: dict | None) -> None:
        """Count ``entry``'s verdict (taken in manifest order)."""
        if entry.parent_id is not None and verdict is not None:
            self.successes[entry.parent_id] += art.verdict_from_dict(verdict).success

    @staticmethod
    def skipped(entry: Entry) -> EntryOutcome:
        target = entry.settings.variants.successes
        return EntryOutcome(
            entry_id=entry.id,
            status="skipped",
            stage="variants",
            reason=f"not needed: {entry.parent_id} has its {target} successful variants "
            "(variants.successes)",
        )


def still_needed(plan: EntryPlan, plans: list[EntryPlan], outcomes: dict) -> bool:
    """False for a variant whose earlier siblings already hold ``variants.successes`` successes
    among those settled (the export applies the same rule in order, so no more is written)."""
    entry = plan.entry
    if entry.settings.variants.successes is None or entry.variant is None:
        return True
    quota = SuccessQuota()
    for other in plans:
        sibling = other.entry
        if sibling.parent_id != entry.parent_id or sibling.variant is None:
            continue
        if sibling.variant.index >= entry.variant.index:
            break
        quota.record(sibling, outcomes.get(sibling.id, (None, None))[1])
    return quota.needed(entry)


def parent_settled(plan: EntryPlan, outcomes: dict, by_id: dict[str, EntryPlan]) -> bool:
    """Whether ``plan`` can start: it is no variant, or its source entry has finished (or is not run
    in this run, its stored artifacts then serve)."""
    parent = plan.entry.parent_id
    return parent is None or parent in outcomes or by_id[parent].action == "skip"


def parent_bytes(out: Path, plan: EntryPlan, by_id: dict[str, EntryPlan]) -> dict[str, bytes]:
    """A variant's inputs: its source entry's source, propose and grasp artifacts, those stored
    under the source entry's current keys (:data:`pkda_datagen.variants.stages.PARENT_ARTIFACTS`)."""
    parent = plan.entry.parent_id
    if parent is None:
        return {}
    from pkda_datagen.variants.stages import PARENT_ARTIFACTS

    store, keys = art.EntryStore(out, parent), by_id[parent].keys
    wanted = {"source": keys["source"], "propose": keys["propose"], "grasp": keys["transfer"]}
    found: dict[str, bytes] = {}
    for stage, key in wanted.items():
        if store.has(stage, key):
            try:
                found[PARENT_ARTIFACTS[stage]] = store.read(stage)
            except (art.ArtifactCorrupt, OSError) as exc:
                store.append_log(f"{exc}; variant {plan.entry.id} runs without it")
    return found
