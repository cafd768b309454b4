"""The manifest: which demonstrations to transfer, to which hand, with which settings.

A manifest is YAML with ``defaults`` and ``entries``; each entry names a source
(its ``kind`` and inputs), a hand, and overrides of any pipeline setting; the
entry's settings are ``defaults`` deep-merged with the entry's own.  Example::

    output: out/quickstart          # relative to the manifest's folder
    defaults:
      hand: adroit
      control: {control_rate_hz: 50}
      export: {keep: successes}
    entries:
      - id: mug
        source: {kind: grab-myodm, task: mug_drink3}
      - source: {kind: grab-myodm, task: cup_pour1}
        retarget: {w_palm: 0.01}

:func:`load_manifest` validates everything before any work starts.  Problems in
the file as a whole (YAML syntax, unknown top-level keys) raise
:class:`ManifestError`; problems in one entry (unknown field, unknown source
kind or hand, bad value) are collected per entry as ``entries[i] (id 'x'): field
'a.b': message`` so the runner can report them and still run the valid entries.
"""

from __future__ import annotations

import copy
import difflib
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from pydantic_core import ErrorDetails

from pkda_datagen.adapt.settings import AdaptSettings
from pkda_datagen.errors import ManifestError
from pkda_datagen.export.cameras import DEFAULT_CAMERAS, CameraSettings
from pkda_datagen.hand_config import available_hands, resolve_hand_path
from pkda_datagen.metrics import MetricsConfig
from pkda_datagen.objects import ObjectSettings
from pkda_datagen.plan import PlannerSettings
from pkda_datagen.propose.control import ControlSettings
from pkda_datagen.propose.retarget import RetargetSettings
from pkda_datagen.scene import SimSettings
from pkda_datagen.sources import SOURCE_KINDS
from pkda_datagen.variants.settings import (
    VariantParams,
    VariantSettings,
    sample_variants,
    variant_id,
)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ExportSettings(_Strict):
    """What is written (manifest ``export:``)."""

    # successes: SR Grasp, SR Follow and TSR (Verdict.success); followed: the same, its earlier name;
    # grasped_tsr: SR Grasp and TSR, dropped objects included; all: every episode that did not diverge
    keep: Literal["successes", "grasped_tsr", "all", "followed"] = "successes"
    lerobot: bool = True
    camera: bool = True  # render the cameras into the dataset
    # None: export.cameras.DEFAULT_CAMERAS (two fixed views aimed at each episode's workspace, one wrist view)
    cameras: list[CameraSettings] | None = Field(default=None, min_length=1, max_length=8)
    use_videos: bool = True
    rerun: bool = True
    # ours, off by default: observation.environment_state also carries the episode's time (s) as an
    # eighth value, "time_s", so a state-only policy knows the demonstration's phase (the
    # primary control it imitates is a function of time); the gym env observes it the same way
    time_in_environment_state: bool = False
    repo_prefix: str = "pkda"
    task_text: str | None = None  # None: derived from the source (e.g. "mug drink3")

    @model_validator(mode="after")
    def _unique_cameras(self) -> "ExportSettings":
        names = [c.name for c in self.cameras or []]
        if len(set(names)) != len(names):
            raise ValueError(f"export.cameras: names must differ, got {names}")
        return self

    def camera_list(self, sim: SimSettings | None = None) -> tuple[CameraSettings, ...]:
        """The cameras to render: ``cameras``, or the defaults at ``sim.image_width`` x ``image_height``."""
        if self.cameras:
            return tuple(self.cameras)
        if sim is None:
            return DEFAULT_CAMERAS
        return tuple(
            c.model_copy(update={"width": sim.image_width, "height": sim.image_height})
            for c in DEFAULT_CAMERAS
        )


class QualitySettings(_Strict):
    """The demonstration-quality check (manifest ``quality:``; :mod:`pkda_datagen.sources.quality`)."""

    gate: bool = (
        False  # true: an entry whose demonstration is flagged bad is skipped before retargeting
    )


class EntrySettings(_Strict):
    """Everything an entry can set; defaults are the paper's values where it gives one."""

    hand: str = "adroit"
    pipeline: Literal["pkda", "retarget_only"] = (
        "pkda"  # retarget_only: primary control alone (Table 1 AnyTeleop row)
    )
    seed: int = Field(default=0, ge=0, le=2**31 - 1)
    max_seconds: float | None = Field(
        default=None, gt=0, le=86_400
    )  # crop the demonstration (short test horizons)
    # Play the demonstration this many times slower (ours; 1 = as recorded, the paper). The robot then
    # follows a slowed reference, and Ep/Er and TSR compare against it. See docs/hold.md.
    time_scale: float = Field(default=1.0, ge=0.25, le=4.0)
    retarget: RetargetSettings = Field(default_factory=RetargetSettings)
    control: ControlSettings = Field(default_factory=ControlSettings)
    adapt: AdaptSettings = Field(default_factory=AdaptSettings)
    plan: PlannerSettings = Field(default_factory=PlannerSettings)
    sim: SimSettings = Field(default_factory=SimSettings)
    object: ObjectSettings = Field(default_factory=ObjectSettings)
    metrics: MetricsConfig = Field(default_factory=MetricsConfig)
    export: ExportSettings = Field(default_factory=ExportSettings)
    quality: QualitySettings = Field(default_factory=QualitySettings)
    # more episodes from this demonstration (pkda_datagen.variants); 0 by default
    variants: VariantSettings = Field(default_factory=VariantSettings)

    @model_validator(mode="after")
    def _robust_stop_needs_judged_candidates(self) -> "EntrySettings":
        if self.variants.robust_stop_checks and not self.adapt.judge_whole_episode:
            raise ValueError(
                "variants.robust_stop_checks counts the check scenes a judged success holds, so it "
                "needs adapt.judge_whole_episode: true"
            )
        return self


@dataclass
class Entry:
    """One demonstration to transfer; a *variant* entry (``variant`` set) is made from the entry
    ``parent_id`` of the same manifest, whose artifacts it reuses (:mod:`pkda_datagen.variants`)."""

    index: int
    id: str
    source: BaseModel
    settings: EntrySettings
    variant: VariantParams | None = None
    parent_id: str | None = None

    @property
    def where(self) -> str:
        return f"entries[{self.index}] (id {self.id!r})"


@dataclass
class InvalidEntry:
    index: int
    id: str
    problems: list[str]


@dataclass
class Manifest:
    path: Path
    output: Path
    entries: list[Entry]
    invalid: list[InvalidEntry] = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.path.stem


def _deep_merge(base: dict, override: dict) -> dict:
    out = copy.deepcopy(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _loc(err: ErrorDetails) -> str:
    return ".".join(str(p) for p in err["loc"] if not str(p).startswith("function-"))


def _describe(err: ErrorDetails, model: type[BaseModel] | None) -> str:
    loc = _loc(err)
    msg = err["msg"]
    if err["type"] == "extra_forbidden" and model is not None:
        parts = [p for p in err["loc"]]
        valid = _fields_at(model, parts[:-1])
        if valid:
            close = difflib.get_close_matches(str(parts[-1]), valid, n=2)
            hint = f" (did you mean {', '.join(close)}?)" if close else ""
            return f"field '{loc}': unknown field{hint}; valid fields: {', '.join(valid)}"
    if err["type"] == "literal_error":
        return f"field '{loc}': {msg}"
    return f"field '{loc}': {msg}"


def _fields_at(model: type[BaseModel], path: list) -> list[str]:
    current: Any = model
    for part in path:
        fields = getattr(current, "model_fields", None)
        if not fields or part not in fields:
            return []
        current = fields[part].annotation
    fields = getattr(current, "model_fields", None)
    return sorted(fields) if fields else []


def _paths_relative_to(model: BaseModel, base_dir: Path) -> BaseModel:
    """Every relative ``Path`` field of a source input (nested models too) made relative to ``base_dir``."""
    updates: dict[str, Any] = {}
    for name, value in model:
        if isinstance(value, Path) and not value.is_absolute():
            updates[name] = base_dir / value
        elif isinstance(value, BaseModel):
            updates[name] = _paths_relative_to(value, base_dir)
    return model.model_copy(update=updates) if updates else model


def _entry_id(raw: dict, index: int) -> str:
    if isinstance(raw.get("id"), str) and raw["id"]:
        return raw["id"]
    source_raw = raw.get("source")
    source = source_raw if isinstance(source_raw, dict) else {}
    base = source.get("task") or (Path(str(source["path"])).stem if source.get("path") else None)
    return str(base) if base else f"entry{index}"


_ID_RE = re.compile(r"^[A-Za-z0-9_.-]+$")


def cross_field_problems(settings: EntrySettings) -> list[str]:
    """Rules between fields of different sections (each field's own range is in its model).

    The control period must be a whole number of physics steps: the rollout runs
    ``round(1 / (control_rate_hz * timestep))`` substeps per control step, so any
    other ratio would silently run the controller at a different rate than asked.
    """
    problems = []
    rate, dt = settings.control.control_rate_hz, settings.sim.timestep
    substeps = 1.0 / (rate * dt)
    if substeps < 1.0 - 1e-9:
        problems.append(
            f"field 'control.control_rate_hz': {rate} Hz is faster than the physics "
            f"(sim.timestep {dt:g} s is {1.0 / dt:g} Hz); use at most {1.0 / dt:g} Hz"
        )
    elif abs(substeps - round(substeps)) > 1e-6:
        problems.append(
            f"field 'control.control_rate_hz': {rate} Hz is not a whole number of physics steps "
            f"of sim.timestep {dt:g} s ({substeps:.3f} steps per control step); "
            f"pick a rate that divides {1.0 / dt:g} Hz"
        )
    return problems


def _validate_entry(index: int, raw: Any, defaults: dict, base_dir: Path) -> Entry | InvalidEntry:
    if not isinstance(raw, dict):
        return InvalidEntry(
            index,
            f"entry{index}",
            [f"entries[{index}]: must be a mapping, got {type(raw).__name__}"],
        )
    entry_id = _entry_id(raw, index)
    where = f"entries[{index}] (id {entry_id!r})"
    problems = []
    if not _ID_RE.match(entry_id):
        problems.append(
            f"{where}: field 'id': {entry_id!r} may only hold letters, digits, '_', '-', '.'"
        )
    source_raw = raw.get("source")
    source = None
    if not isinstance(source_raw, dict):
        problems.append(
            f"{where}: field 'source' is required: a mapping with 'kind' "
            f"(valid kinds: {', '.join(sorted(SOURCE_KINDS))})"
        )
    else:
        kind = source_raw.get("kind")
        if kind not in SOURCE_KINDS:
            close = difflib.get_close_matches(str(kind), list(SOURCE_KINDS), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            problems.append(
                f"{where}: field 'source.kind': {kind!r} is not a source kind{hint}; "
                f"valid kinds: {', '.join(sorted(SOURCE_KINDS))}"
            )
        else:
            model = SOURCE_KINDS[kind].input_model
            try:
                source = _paths_relative_to(model.model_validate(source_raw), base_dir)
            except ValidationError as exc:
                problems += [
                    f"{where}: {_describe(e, model).replace('field ' + chr(39), 'field ' + chr(39) + 'source.', 1)}"
                    for e in exc.errors()
                ]
    settings_raw = _deep_merge(
        defaults, {k: v for k, v in raw.items() if k not in ("id", "source")}
    )
    settings = None
    try:
        settings = EntrySettings.model_validate(settings_raw)
    except ValidationError as exc:
        problems += [f"{where}: {_describe(e, EntrySettings)}" for e in exc.errors()]
    if settings is not None:
        problems += [f"{where}: {p}" for p in cross_field_problems(settings)]
        hands = available_hands()
        hand_path = Path(settings.hand)
        if hand_path.suffix in (".yaml", ".yml"):
            if not hand_path.is_absolute():
                settings.hand = str(base_dir / hand_path)
            if not Path(settings.hand).is_file():
                problems.append(f"{where}: field 'hand': file {settings.hand} does not exist")
        elif settings.hand not in hands:
            close = difflib.get_close_matches(settings.hand, hands, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            problems.append(
                f"{where}: field 'hand': unknown hand {settings.hand!r}{hint}; "
                f"valid hands: {', '.join(hands)} or a path to a hand YAML"
            )
    if problems or source is None or settings is None:
        return InvalidEntry(index, entry_id, problems)
    return Entry(index=index, id=entry_id, source=source, settings=settings)


def dataset_name(settings: EntrySettings) -> str:
    """The dataset an entry's episodes are written to: one per hand and control rate
    (``<hand>_<rate>hz``, e.g. ``adroit_50hz``)."""
    return f"{Path(settings.hand).stem}_{settings.control.control_rate_hz}hz"


def dataset_layout(settings: EntrySettings) -> dict[str, object]:
    """The settings that fix a dataset's features and identity, by field name.  LeRobot declares a
    dataset's features once, from its first episode, so every entry writing to one dataset must
    agree on these: the hand file (its joints), the cameras' names and sizes (``export.camera`` /
    ``export.cameras``), whether they are videos, whether the time is in
    ``observation.environment_state``, and the repo id's prefix.  A camera's view (kind, fov,
    aim) may differ between entries: the features do not."""
    export = settings.export
    cameras = (
        [f"{c.name} {c.width}x{c.height}" for c in export.camera_list(settings.sim)]
        if export.camera
        else []
    )
    return {
        # two hand files with one name (adroit, custom/adroit.yaml) would share a dataset name
        "hand": str(resolve_hand_path(settings.hand).resolve()),
        "export.cameras": cameras,
        "export.use_videos": export.use_videos if cameras else None,  # no cameras: no videos
        "export.time_in_environment_state": export.time_in_environment_state,
        "export.repo_prefix": export.repo_prefix,  # the dataset's repo id
    }


def dataset_layout_conflicts(entries: list[Entry]) -> list[InvalidEntry]:
    """Entries whose :func:`dataset_layout` differs from that of the first entry (in manifest
    order) writing the same dataset; each names the field, both values and the first entry."""
    first: dict[str, tuple[Entry, dict[str, object]]] = {}
    out: list[InvalidEntry] = []
    for e in entries:
        if not e.settings.export.lerobot:
            continue
        name = dataset_name(e.settings)
        layout = dataset_layout(e.settings)
        if name not in first:
            first[name] = (e, layout)
            continue
        owner, wanted = first[name]
        problems = [
            f"{e.where}: field {key!r}: {layout[key]!r} differs from {wanted[key]!r} of "
            f"{owner.where}, which writes the same dataset {name}; a dataset has one feature "
            "layout, so give both the same value (or another hand or control rate)"
            for key in layout
            if layout[key] != wanted[key]
        ]
        if problems:
            out.append(InvalidEntry(e.index, e.id, problems))
    return out


def expand_variants(entries: list[Entry], invalid: list[InvalidEntry]) -> list[Entry]:
    """Each entry followed by its ``variants.count`` variant entries (ids ``<id>.v000``, ...); a
    variant whose id another entry already has is reported in ``invalid`` instead."""
    taken = {e.id for e in entries}
    out: list[Entry] = []
    for e in entries:
        out.append(e)
        for params in sample_variants(e.settings.variants, e.id):
            vid = variant_id(e.id, params.index)
            if vid in taken:
                invalid.append(
                    InvalidEntry(
                        e.index,
                        vid,
                        [f"{e.where}: field 'variants': variant id {vid!r} is another entry's id"],
                    )
                )
                continue
            out.append(Entry(e.index, vid, e.source, e.settings, variant=params, parent_id=e.id))
    return out


def load_manifest(path: str | Path, output: str | Path | None = None) -> Manifest:
    """Parse and validate a manifest; see the module docstring for the format."""
    path = Path(path)
    if not path.is_file():
        raise ManifestError(f"manifest {path} does not exist")
    try:
        raw = yaml.safe_load(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ManifestError(
            f"manifest {path}: not UTF-8 text ({exc.reason} at byte {exc.start})"
        ) from exc
    except yaml.YAMLError as exc:
        raise ManifestError(f"manifest {path}: not valid YAML: {exc}") from exc
    if not isinstance(raw, dict):
        raise ManifestError(
            f"manifest {path}: must be a mapping with 'entries' (and optional 'defaults', 'output')"
        )
    unknown = sorted(set(raw) - {"defaults", "entries", "output"})
    if unknown:
        raise ManifestError(
            f"manifest {path}: unknown top-level key(s) {unknown}; valid keys: defaults, entries, output"
        )
    if raw.get("output") is not None and (
        not isinstance(raw["output"], str) or not raw["output"].strip() or "\0" in raw["output"]
    ):
        raise ManifestError(
            f"manifest {path}: 'output' must be a folder path (text), got {raw['output']!r:.60}"
        )
    defaults = raw.get("defaults") or {}
    if not isinstance(defaults, dict):
        raise ManifestError(f"manifest {path}: 'defaults' must be a mapping")
    try:
        EntrySettings.model_validate(defaults)
    except ValidationError as exc:
        raise ManifestError(
            f"manifest {path}: "
            + "; ".join(f"defaults: {_describe(e, EntrySettings)}" for e in exc.errors())
        ) from exc
    entries_raw = raw.get("entries")
    if not isinstance(entries_raw, list) or not entries_raw:
        raise ManifestError(f"manifest {path}: 'entries' must be a non-empty list")
    base_dir = path.resolve().parent
    entries: list[Entry] = []
    invalid: list[InvalidEntry] = []
    for i, item in enumerate(entries_raw):
        result = _validate_entry(i, item, defaults, base_dir)
        if isinstance(result, InvalidEntry):
            invalid.append(result)
        else:
            entries.append(result)
    seen: dict[str, int] = {}
    for e in entries:
        if e.id in seen:
            invalid.append(
                InvalidEntry(
                    e.index, e.id, [f"{e.where}: field 'id': duplicate of entries[{seen[e.id]}]"]
                )
            )
        seen.setdefault(e.id, e.index)
    dup = {x.index for x in invalid}
    entries = [e for e in entries if e.index not in dup]
    conflicts = dataset_layout_conflicts(entries)
    invalid.extend(conflicts)
    rejected = {x.index for x in conflicts}
    entries = expand_variants([e for e in entries if e.index not in rejected], invalid)
    out = Path(output) if output else Path(raw.get("output") or f"pkda_out/{path.stem}")
    if not out.is_absolute():
        out = (base_dir / out).resolve() if output is None else out.resolve()
    return Manifest(
        path=path, output=out, entries=entries, invalid=sorted(invalid, key=lambda x: x.index)
    )
