"""Command-line overrides of manifest entries, shared by the tools (``--hand``, ``--adapt``, ``--plan``).

    parse_pairs("extra_env_steps=0,blend_s=0.5")  ->  {"extra_env_steps": 0, "blend_s": 0.5}
    override_entry(entry, hand="allegro", adapt={"max_env_steps": 8192})

Values are read as YAML scalars; the overridden settings are validated like
the manifest's own ``adapt:`` and ``plan:`` sections.
"""

from __future__ import annotations

from dataclasses import replace

import yaml
from pydantic import ValidationError

from pkda_datagen.adapt.settings import AdaptSettings
from pkda_datagen.manifest import Entry
from pkda_datagen.plan import PlannerSettings


class OverrideError(ValueError):
    """A command-line override that is malformed or fails validation; the message says which."""


def parse_pairs(text: str, flag: str) -> dict:
    """``KEY=VALUE,KEY=VALUE`` -> dict (values as YAML scalars); ``flag`` names the option in errors."""
    pairs = {}
    for item in text.split(","):
        if not item.strip():
            continue
        if "=" not in item:
            raise OverrideError(f"{flag} takes KEY=VALUE pairs separated by commas, got {text!r}")
        key, value = item.split("=", 1)
        pairs[key.strip()] = yaml.safe_load(value)
    return pairs


def override_entry(entry: Entry, hand: str = "", adapt: dict | None = None, plan: dict | None = None) -> Entry:
    """``entry`` with its hand, adapt and plan settings overridden (validated)."""
    settings = entry.settings
    update: dict = {"hand": hand} if hand else {}
    try:
        if adapt:
            update["adapt"] = AdaptSettings.model_validate({**settings.adapt.model_dump(), **adapt})
        if plan:
            update["plan"] = PlannerSettings.model_validate({**settings.plan.model_dump(), **plan})
    except ValidationError as exc:
        raise OverrideError(f"entry {entry.id!r}: {exc}") from exc
    return replace(entry, settings=settings.model_copy(update=update)) if update else entry
