"""``demo`` source: an already-made Demonstration ``.npz`` (any external perception pipeline).

Manifest entry::

    source: {kind: demo, path: my_capture.npz}

Relative paths resolve against the manifest's folder.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict

from pkda_datagen.demo import Demonstration
from pkda_datagen.errors import DemonstrationError, SourceError

SOURCE_KIND = "demo"


class DemoNpzInput(BaseModel):
    model_config = ConfigDict(extra="forbid")

    kind: Literal["demo"]
    path: Path


def load(source: DemoNpzInput, entry_id: str) -> Demonstration:
    try:
        return Demonstration.load(source.path)
    except DemonstrationError as exc:
        raise SourceError(f"entry {entry_id!r}: field 'source.path': {exc}") from exc
