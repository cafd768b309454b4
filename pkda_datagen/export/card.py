"""The dataset card: a ``README.md`` at a dataset's root, in the form the Hugging Face hub shows.

YAML front matter (licence, task category, tags, the parquet files as the
default config) and a Markdown body: where the demonstrations came from and
under which licences, the robot hand, the pipeline and its settings, the
episode count with its success statistics, and the exact command and package
version (plus the digest of the package code) that wrote it.

Example::

    text = dataset_card(CardFacts(repo_id="pkda/quickstart_adroit_50hz", hand="adroit", fps=50,
                                  keep="successes", settings={...}, episodes=[...]))
"""

from __future__ import annotations

import math
import statistics
import sys
from dataclasses import dataclass, field

import yaml

from pkda_datagen import __version__


@dataclass
class CardEpisode:
    """One exported episode as the card counts it."""

    entry_id: str
    source_kind: str
    source_id: str
    licence: str
    verdict: dict


@dataclass
class CardFacts:
    repo_id: str
    hand: str
    fps: int
    keep: str
    settings: dict  # the EntrySettings of the first entry (JSON)
    episodes: list[CardEpisode] = field(default_factory=list)
    settings_differ: list[str] = field(
        default_factory=list
    )  # entries whose settings differ from those
    command: str = ""
    code_digest: str = ""


def _hub_licence(licences: list[str]) -> str:
    """The hub's single ``license`` field: the one licence when all agree, else ``other``."""
    distinct = sorted(set(licences))
    if len(distinct) == 1 and distinct[0] and " " not in distinct[0] and len(distinct[0]) < 40:
        return distinct[0].lower()
    return "other"


def _rate(episodes: list[CardEpisode], key: str) -> str:
    flags = [bool(e.verdict.get(key)) for e in episodes]
    return f"{100.0 * sum(flags) / len(flags):.1f} %" if flags else "-"


def _mean_median(episodes: list[CardEpisode], key: str, fmt: str) -> str:
    values = [
        float(e.verdict[key])
        for e in episodes
        if isinstance(e.verdict.get(key), (int, float)) and math.isfinite(float(e.verdict[key]))
    ]
    if not values:
        return "-"
    return f"{format(statistics.fmean(values), fmt)} / {format(statistics.median(values), fmt)}"


def dataset_card(facts: CardFacts) -> str:
    """The ``README.md`` text for one dataset."""
    eps = facts.episodes
    licences = sorted({e.licence for e in eps if e.licence})
    front = {
        "license": _hub_licence([e.licence for e in eps]),
        "task_categories": ["robotics"],
        "tags": ["LeRobot", "pkda-datagen", "dexterous-manipulation", facts.hand],
        "configs": [{"config_name": "default", "data_files": "data/*/*.parquet"}],
    }
    kinds = sorted({e.source_kind for e in eps})
    lines = [
        "---",
        yaml.safe_dump(front, sort_keys=False).rstrip(),
        "---",
        "",
        f"# {facts.repo_id}",
        "",
        f"Robot-hand episodes transferred from human hand-object demonstrations by pkda-datagen "
        f"{__version__} (pipeline `{facts.settings.get('pipeline', '?')}`: "
        + (
            "PKDA: fingertip retargeting, primary control, ContactAdapt residual PPO and the Wrist Trajectory "
            "Planner"
            if facts.settings.get("pipeline") == "pkda"
            else "retargeting and primary control only"
        )
        + "), simulated in MuJoCo.",
        "",
        "## Contents",
        "",
        f"- **Hand:** {facts.hand}; **rate:** {facts.fps} Hz; **episodes:** {len(eps)} "
        f"(one per demonstration; gate `export.keep: {facts.keep}`).",
        f"- **Sources:** {', '.join(kinds) or '-'}; demonstrations: "
        + (
            ", ".join(f"`{e.source_id}`" for e in eps[:20]) + (" ..." if len(eps) > 20 else "")
            if eps
            else "-"
        ),
        "- **Licences of the source data:** "
        + ("; ".join(licences) if licences else "not stated")
        + ". The episodes are derived from these demonstrations and carry their terms.",
        "",
        "## Success statistics (exported episodes)",
        "",
        "| SR Grasp | SR Follow | TSR | Ep m mean / median | Er deg mean / median |",
        "|---|---|---|---|---|",
        f"| {_rate(eps, 'sr_grasp')} | {_rate(eps, 'sr_follow')} | {_rate(eps, 'tsr_success')} | "
        f"{_mean_median(eps, 'ep_m', '.3f')} | {_mean_median(eps, 'er_deg', '.1f')} |",
        "",
        "Per-episode verdicts (SR Grasp, SR Follow, TSR, Ep, Er, drop time and cause) are in "
        "`meta/pkda_episodes.jsonl`; the per-frame columns `pkda_success`, `tsr_success` and "
        "`dtw_distance` repeat them for filtering.",
        "",
        "## Features",
        "",
        "`observation.state` (hand joint positions) and `action` (applied actuator targets), in the order "
        "`meta/info.json` names; `observation.environment_state` (object pose, world, quaternion wxyz; "
        "the episode's time in s last when its `names` end with `time_s`); "
        "`observation.ee_pose`, `observation.fingertips_pos`, `observation.fingertip_contact`, "
        "`observation.fingertip_force_n`, `observation.object_velocity`; `reference.human_fingertips_pos` "
        "(the human targets, a label); camera videos `observation.images.*` when rendered.",
        "",
        "## How it was made",
        "",
        "```",
        facts.command or " ".join(sys.argv),
        "```",
        "",
        f"pkda-datagen {__version__}, code digest `{facts.code_digest}`. Settings of the entries "
        + (
            "(all entries share them):"
            if not facts.settings_differ
            else f"(entries {', '.join(facts.settings_differ)} differ; see their `work/<id>` folders):"
        ),
        "",
        "```yaml",
        yaml.safe_dump(facts.settings, sort_keys=True, default_flow_style=None, width=100).rstrip(),
        "```",
        "",
    ]
    return "\n".join(lines)
