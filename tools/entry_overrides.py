"""Command-line overrides of manifest entries, shared by the tools (``--hand``, ``--adapt``, ``--plan``,
``--sim``, ``--object``).

    parse_pairs("extra_env_steps=0,blend_s=0.5")  ->  {"extra_env_steps": 0, "blend_s": 0.5}
    override_entry(entry, hand="allegro", adapt={"max_env_steps": 8192})

Values are read as YAML scalars; the overridden settings are validated like
the manifest's own ``adapt:``, ``plan:``, ``sim:`` and ``object:`` sections.
"""

from __future__ import annotations

import re
from dataclasses import replace

import yaml
from pydantic import ValidationError

from pkda_datagen.adapt.settings import AdaptSettings
from pkda_datagen.manifest import Entry
from pkda_datagen.objects import ObjectSettings
from pkda_datagen.plan import PlannerSettings
from pkda_datagen.scene import SimSettings


class OverrideError(ValueError):
    """A command-line override that is malformed or fails validation; the message says which."""


def parse_pairs(text: str, flag: str) -> dict:
    """``KEY=VALUE,KEY=VALUE`` -> dict (values as YAML scalars or ``[a,b]`` lists, whose commas do not
    split pairs); ``flag`` names the option in errors."""
    pairs = {}
    for item in re.split(r",(?![^\[]*\])", text):
        if not item.strip():
            continue
        if "=" not in item:
            raise OverrideError(f"{flag} takes KEY=VALUE pairs separated by commas, got {text!r}")
        key, value = item.split("=", 1)
        pairs[key.strip()] = yaml.safe_load(value)
    return pairs


def override_entry(
    entry: Entry,
    hand: str = "",
    adapt: dict | None = None,
    plan: dict | None = None,
    sim: dict | None = None,
    obj: dict | None = None,
) -> Entry:
    """``entry`` with its hand, adapt, plan, sim and object settings overridden (validated)."""
    settings = entry.settings
    update: dict = {"hand": hand} if hand else {}
    try:
        for field, model, values in (
            ("adapt", AdaptSettings, adapt),
            ("plan", PlannerSettings, plan),
            ("sim", SimSettings, sim),
            ("object", ObjectSettings, obj),
        ):
            if values:
                update[field] = model.model_validate(
                    {**getattr(settings, field).model_dump(), **values}
                )
    except ValidationError as exc:
        raise OverrideError(f"entry {entry.id!r}: {exc}") from exc
    return replace(entry, settings=settings.model_copy(update=update)) if update else entry
