"""Input sources: one module per kind, each ``load(input, entry_id) -> Demonstration``.

The registry maps a manifest input's ``kind`` to its pydantic input model and its
load function: ``grab-myodm`` (MyoSuite's GRAB motions) and ``demo`` (a Demonstration .npz).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from pydantic import BaseModel

from pkda_datagen.demo import Demonstration
from pkda_datagen.errors import DemonstrationError, SourceError


@dataclass(frozen=True)
class SourceKind:
    """One input kind: its manifest model (with a ``kind`` literal) and loader."""

    name: str
    input_model: type[BaseModel]
    load: Callable[[Any, str], Demonstration]
    quality: Callable[[Demonstration], Any] | None = None  # returns an object with .ok and .line()


SOURCE_KINDS: dict[str, SourceKind] = {}


def register(kind: SourceKind) -> SourceKind:
    """Add ``kind`` to :data:`SOURCE_KINDS`; a name may be registered once."""
    if kind.name in SOURCE_KINDS and SOURCE_KINDS[kind.name] is not kind:
        raise ValueError(f"source kind {kind.name!r} is already registered")
    SOURCE_KINDS[kind.name] = kind
    return kind


def load_demonstration(source_input: BaseModel, entry_id: str) -> Demonstration:
    """Dispatch on ``source_input.kind`` and load the entry's Demonstration."""
    name = getattr(source_input, "kind", None)
    if name not in SOURCE_KINDS:
        raise SourceError(
            f"entry {entry_id!r}: field 'kind' = {name!r} is not a known source kind; "
            f"valid kinds: {', '.join(sorted(SOURCE_KINDS))}"
        )
    try:
        return SOURCE_KINDS[name].load(source_input, entry_id)
    except (
        DemonstrationError
    ) as exc:  # the record a reader built is invalid: say which entry it was
        if f"entry {entry_id!r}" in str(exc):
            raise
        raise SourceError(
            f"entry {entry_id!r}: the {name} source produced an invalid demonstration: {exc}"
        ) from exc


def demonstration_quality(source_input: BaseModel, demo: Demonstration) -> Any | None:
    """The source kind's quality check of a loaded demonstration, if it has one."""
    name = getattr(source_input, "kind", None)
    kind = SOURCE_KINDS.get(name) if isinstance(name, str) else None
    return kind.quality(demo) if kind is not None and kind.quality is not None else None


def _register_builtin() -> None:
    from pkda_datagen.sources import demo_npz, grab_myodm
    from pkda_datagen.sources.quality import quality

    register(
        SourceKind(
            name=grab_myodm.SOURCE_KIND,
            input_model=grab_myodm.GrabMyoDMInput,
            load=grab_myodm.load,
            quality=quality,
        )
    )
    register(
        SourceKind(
            name=demo_npz.SOURCE_KIND,
            input_model=demo_npz.DemoNpzInput,
            load=demo_npz.load,
            quality=quality,
        )
    )
    from pkda_datagen.sources import dexycb, grab, hold, keypoints, taco, video

    for module, model in (
        (grab, grab.GrabInput),
        (dexycb, dexycb.DexYCBInput),
        (taco, taco.TacoInput),
        (hold, hold.HoldInput),
        (video, video.VideoInput),
        (keypoints, keypoints.KeypointsInput),
    ):
        register(
            SourceKind(
                name=module.SOURCE_KIND, input_model=model, load=module.load, quality=quality
            )
        )


_register_builtin()

__all__ = ["SourceKind", "SOURCE_KINDS", "register", "load_demonstration", "demonstration_quality"]
