"""Property-based fuzzing of the readers (fixed seed, few examples; ``tools/fuzz.py`` runs more)."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings

from tests.fuzz.targets import TARGETS

EXAMPLES = {
    "manifest": 150,
    "demo-npz": 150,
    "hand-yaml": 25,
    "grab-npz": 40,
    "dexycb": 40,
    "taco": 40,
    "hold": 40,
    "video": 40,
    "grab-myodm": 40,
}


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_readers_raise_only_their_own_errors(name):
    strategy, check = TARGETS[name]

    @settings(
        max_examples=EXAMPLES[name],
        derandomize=True,
        deadline=None,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )
    @given(strategy)
    def run(value):
        check(value)

    run()
