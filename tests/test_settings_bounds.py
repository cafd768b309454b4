"""Every numeric setting a user can write has a range, checked when the manifest loads."""

from __future__ import annotations

import types
import typing
from pathlib import Path

import annotated_types as at
import pytest
from pydantic import BaseModel

from pkda_datagen.manifest import EntrySettings, load_manifest
from pkda_datagen.sources import SOURCE_KINDS

LOWER = (at.Gt, at.Ge)
UPPER = (at.Lt, at.Le)


def _bounded(metadata) -> bool:
    return any(isinstance(m, LOWER) for m in metadata) and any(
        isinstance(m, UPPER) for m in metadata
    )


def _unbounded_numbers(ann, metadata, where: str) -> list[str]:
    """Where ``ann`` holds an int or float without both a lower and an upper bound."""
    origin = typing.get_origin(ann)
    if origin is typing.Annotated:
        base, *extra = typing.get_args(ann)
        inner = [m for e in extra for m in getattr(e, "metadata", [e])]
        return _unbounded_numbers(base, list(metadata) + inner, where)
    if origin is typing.Literal or ann in (bool, str, Path, type(None)):
        return []
    if origin in (typing.Union, types.UnionType):
        return [w for a in typing.get_args(ann) for w in _unbounded_numbers(a, metadata, where)]
    if origin is dict:
        return [
            w for a in typing.get_args(ann)[1:] for w in _unbounded_numbers(a, [], where + "{}")
        ]
    if origin is list:
        return [w for a in typing.get_args(ann) for w in _unbounded_numbers(a, [], where + "[]")]
    if origin is tuple:
        return [
            w
            for a in typing.get_args(ann)
            if a is not Ellipsis
            for w in _unbounded_numbers(a, [], where)
        ]
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return _walk(ann, where + ".")
    if ann in (int, float):
        return [] if _bounded(metadata) else [where]
    return [f"{where} (unknown type {ann!r})"]


def _walk(model: type[BaseModel], prefix: str = "") -> list[str]:
    out = []
    for name, f in model.model_fields.items():
        out += _unbounded_numbers(f.annotation, f.metadata, prefix + name)
    return out


def test_every_numeric_setting_has_a_range():
    from pkda_datagen.export.cameras import CameraSettings
    from pkda_datagen.hand_config import HandConfig

    missing = _walk(EntrySettings) + _walk(HandConfig, "hand.") + _walk(CameraSettings, "camera.")
    for kind, source in SOURCE_KINDS.items():
        missing += _walk(source.input_model, f"source[{kind}].")
    assert not missing, "numeric settings without a lower and an upper bound: " + ", ".join(missing)


def test_walker_finds_an_unbounded_field():
    class Loose(BaseModel):
        rate_hz: float = 1.0
        pair: tuple[float, float] = (0.0, 0.0)

    assert _walk(Loose) == ["rate_hz", "pair", "pair"]


def _manifest(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "m.yaml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "override, field",
    [
        ("control: {control_rate_hz: -5}", "control.control_rate_hz"),
        ("sim: {timestep: 0}", "sim.timestep"),
        ("adapt: {gamma: 1.5}", "adapt.gamma"),
        ("object: {friction: [1.0, -0.5, 0.01]}", "object.friction.1"),
        ("metrics: {dtw_threshold: 2}", "metrics.dtw_threshold"),
        ("sim: {image_width: 100000}", "sim.image_width"),
        ("control: {control_rate_hz: 60}", "control.control_rate_hz"),  # 500 Hz / 60 is not whole
        ("control: {control_rate_hz: 1000}", "control.control_rate_hz"),  # faster than the physics
    ],
)
def test_out_of_range_values_are_rejected_at_load_with_entry_and_field(tmp_path, override, field):
    m = load_manifest(
        _manifest(
            tmp_path,
            "entries:\n  - id: mug\n    source: {kind: grab-myodm, task: mug_drink3}\n"
            f"    {override}\n",
        )
    )
    assert not m.entries
    (bad,) = m.invalid
    text = " | ".join(bad.problems)
    assert "entries[0] (id 'mug')" in text and f"field '{field}'" in text, text
