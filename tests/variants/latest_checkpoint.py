"""A token PPO budget that always leaves a learned residual, on every machine.

The variants tests need a source grasp with a trained policy (``Grasp.model``), and give PPO a
token budget (256 env steps) to keep them short.  Whether one of those few checkpoints ranks above
the zero residual is chaotic: it changed with the CPU's floating-point kernels (the same code and
seed kept a trained checkpoint on one machine and the zero residual on another).  Inside
:func:`latest_checkpoint_kept` the search keeps its latest checkpoint instead of the best-ranked
one, so the stored grasp has a learned residual wherever the tests run.  Everything after the
choice (the whole episode, the judge, the variants) runs unchanged.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import pytest

from pkda_datagen.adapt import train


@contextlib.contextmanager
def latest_checkpoint_kept() -> Iterator[None]:
    consider = train._Search.consider

    def keep_latest(search, ev, params) -> None:
        consider(search, ev, params)
        search.best, search.best_params = ev, params()

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(train._Search, "consider", keep_latest)
        yield
