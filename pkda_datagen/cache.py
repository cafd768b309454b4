"""The project's cache root, shared by every stage that keeps derived files between runs.

``$PKDA_CACHE_DIR`` when set, else ``~/.cache/pkda-datagen``.  Under it: the unpacked MyoDM data
(``myosuite-<version>/``), the downloaded wheels (``wheels/``), coacd hulls (``hulls/``) and
meshes written by sources (``meshes/``), each keyed so that a stale entry is never reused.
"""

from __future__ import annotations

import os
from pathlib import Path


def cache_dir() -> Path:
    """``$PKDA_CACHE_DIR`` (``~`` expanded) or ``~/.cache/pkda-datagen``; not created here."""
    env = os.environ.get("PKDA_CACHE_DIR")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "pkda-datagen"
