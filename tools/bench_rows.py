"""The ``--rows`` files of the benchmarks: one JSON object per finished row, appended as it ends.

    read_rows(Path("out/tcdm40_pkda_adroit.jsonl"))  ->  [{"entry": ..., "pipeline": ..., ...}, ...]

A run stopped mid-write leaves a half-written last line; it is skipped, so the row is simply run
again on resume (``bench_transfer.py``, ``bench_variants.py``) or left out of a comparison
(``compare_rows.py``).
"""

from __future__ import annotations

import json
from pathlib import Path


def read_rows(path: Path) -> list[dict]:
    """Every complete row of ``path`` in file order (none when the file does not exist yet)."""
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue  # a half-written last line
    return rows
