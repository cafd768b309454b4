"""The keys of an entry's stored artifacts: a hash of everything each stage's result depends on.

A stage whose stored artifact has the key computed now is not run again
(:mod:`pkda_datagen.runner`).  Every key also hashes the package version and a digest of the
package's code (:func:`pkda_datagen.artifacts.stable_hash`), so a changed algorithm recomputes.

- ``source``: the source input and the files it names, ``max_seconds``, ``time_scale``;
- ``propose``: the source key, the hand file, the retargeting and control settings (and the object
  settings when the retargeting clears the object);
- ``transfer``: the propose key and every pipeline setting (not ``export``, ``metrics``,
  ``quality`` or ``variants``, which do not change the episode), and the variant ranges when the
  robust residual (``variants.robust_env_steps``), stored with the grasp, is trained, or
  ContactAdapt trains over drawn scenes (``variants.robust_from_start``) or on until a success
  holds drawn check scenes (``variants.robust_stop_checks``);
- ``judge``: the transfer key and the metrics settings;
- a variant's keys derive from its source entry's and its drawn parameters (its transfer's also
  from ``variants.fine_tune_env_steps`` and the execution noise, ``variants.execution_noise_*``);
- :func:`export_key`: the judge key with the export and simulation settings (what the dataset
  episode, its videos and the recording are made from).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from pkda_datagen import artifacts as art
from pkda_datagen.manifest import Entry


def _input_fingerprint(source) -> dict:
    """The source input plus a digest of every file it names (so an edited file re-runs)."""
    dump = source.model_dump(mode="json")
    digests = {}
    for name, value in source:
        if isinstance(value, Path) and value.is_file():
            digests[name] = art.file_digest(value)
    return {"input": dump, "files": digests}


def _hand_fingerprint(hand: str) -> str:
    from pkda_datagen.hand_config import resolve_hand_path

    return art.file_digest(resolve_hand_path(hand))


def stage_keys(entry: Entry) -> dict[str, str]:
    """Each pipeline stage's artifact key: a hash of everything its artifact depends on.  A variant's
    keys derive from its source entry's (whose transfer made the grasp it replays) and its
    parameters."""
    if entry.variant is not None:
        parent = stage_keys(dataclasses.replace(entry, variant=None, parent_id=None))
        params = entry.variant.to_dict()
        propose = art.stable_hash("variant-propose", parent["propose"], parent["transfer"], params)
        transfer = art.stable_hash(
            "variant-transfer",
            propose,
            parent["transfer"],
            entry.settings.variants.fine_tune_env_steps,
            _noise_fingerprint(entry),
        )
        return {
            "source": art.stable_hash("variant-source", parent["source"], params),
            "propose": propose,
            "transfer": transfer,
            "judge": art.stable_hash(
                "judge", transfer, entry.settings.metrics.model_dump(mode="json")
            ),
        }
    s = entry.settings
    source = art.stable_hash(
        "source", _input_fingerprint(entry.source), s.max_seconds, s.time_scale
    )
    propose = art.stable_hash(
        "propose",
        source,
        _hand_fingerprint(s.hand),
        s.retarget.model_dump(mode="json"),
        s.control.model_dump(mode="json"),
        # the object clearance places the object's collision geometry (object settings)
        None if s.retarget.max_object_penetration_m is None else s.object.model_dump(mode="json"),
    )
    transfer = art.stable_hash(
        "transfer",
        propose,
        s.model_dump(mode="json", exclude={"export", "metrics", "quality", "variants"}),
        # the robust residual is trained in the transfer's worker and stored with the grasp
        _robust_fingerprint(entry),
    )
    judge = art.stable_hash("judge", transfer, s.metrics.model_dump(mode="json"))
    return {"source": source, "propose": propose, "transfer": transfer, "judge": judge}


def _robust_fingerprint(entry: Entry) -> dict | None:
    """The variant settings the robust residual depends on, None when it is off
    (:func:`pkda_datagen.variants.robust.wants_robust`, ``wants_robust_from_start`` and
    ``wants_robust_stop``)."""
    v = entry.settings.variants
    robust = v.robust_env_steps > 0 or v.robust_from_start or v.robust_stop_checks > 0
    if v.count == 0 or not robust or entry.settings.pipeline != "pkda":
        return None
    return v.model_dump(
        mode="json", exclude={"count", "successes", "fine_tune_env_steps", "rerun"} | _NOISE
    )


#: The variants settings of the execution noise: a variant's replay depends on them, the source's
#: training does not.
_NOISE = {"execution_noise_rad", "execution_noise_m", "execution_noise_correlation_s"}


def _noise_fingerprint(entry: Entry) -> dict | None:
    """A variant's execution-noise settings (:mod:`pkda_datagen.variants.noise`), None when off."""
    v = entry.settings.variants
    return v.model_dump(mode="json", include=_NOISE) if v.execution_noise_on else None


def export_key(entry: Entry, judge_key: str) -> str:
    return art.stable_hash(
        "export",
        judge_key,
        entry.settings.export.model_dump(mode="json"),
        entry.settings.sim.model_dump(mode="json"),
    )
