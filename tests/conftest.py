"""Test-wide environment: offline hub, Menagerie from ../shared, headless GL."""

import os
from pathlib import Path

os.environ["HF_HUB_OFFLINE"] = "1"
os.environ.setdefault("MUJOCO_GL", "egl")
_shared = Path(__file__).resolve().parents[2] / "shared" / "menagerie"
if _shared.is_dir():
    os.environ.setdefault("MENAGERIE_ROOT", str(_shared))
