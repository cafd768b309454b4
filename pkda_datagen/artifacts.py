"""Stage artifacts: what each stage of an entry leaves under ``<out>/work/<entry-id>/``.

Every stage artifact is stored with a *key*, the hash of everything that
determines it: the previous stage's key plus this stage's inputs and settings
(and the package version).  A stage whose stored key matches is skipped; a
changed setting changes that stage's key and every key after it, so exactly the
affected stages re-run.  Files are written under a temporary name and renamed,
so a crash never leaves a half-written artifact behind.

Artifacts travel as bytes (:class:`ArtifactBundle`) so a worker on another
machine (Ray) can return them to the driver, which is the only writer.
"""

from __future__ import annotations

import functools
import hashlib
import io
import json
import math
import os
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Protocol, cast

import numpy as np

from pkda_datagen import __version__
from pkda_datagen.demo import Demonstration
from pkda_datagen.digest import sha256_file
from pkda_datagen.errors import PkdaError
from pkda_datagen.records import Episode, Grasp, Proposal, Verdict

PIPELINE_STAGES = ("source", "propose", "transfer", "judge")
#: What the store keeps: the pipeline stages, plus ``grasp``, the ContactAdapt record the transfer stage
#: produced beside its episode (keyed with the transfer key; absent for ``retarget_only``), and
#: ``videos``: the cameras' encoded videos of an exportable episode (export.videos), keyed with the export key.
STORED_STAGES = (*PIPELINE_STAGES, "grasp", "videos")
FILES = {
    "source": "demo.npz",
    "propose": "proposal.npz",
    "transfer": "episode.npz",
    "judge": "verdict.json",
    "grasp": "grasp.npz",
    "videos": "videos.npz",
}
KEYS_FILE = "keys.json"
DIGESTS_FILE = "digests.json"
STATUS_FILE = "status.json"


class ArtifactCorrupt(PkdaError):
    """A stage artifact's bytes differ from the digest recorded when it was written."""


PACKAGE_DIR = Path(__file__).resolve().parent


@functools.lru_cache(maxsize=4)
def code_digest(package_dir: Path = PACKAGE_DIR) -> str:
    """sha256 of every ``.py`` file of the package (paths and contents, sorted).

    Part of every stage key (:func:`stable_hash`), so pulling a changed algorithm recomputes the
    stages instead of silently reusing results of the old code; the version string alone did not
    change through many algorithm changes.  Computed once per process and folder.
    """
    h = hashlib.sha256()
    for path in sorted(package_dir.rglob("*.py")):
        h.update(path.relative_to(package_dir).as_posix().encode())
        h.update(b"\0")
        h.update(path.read_bytes())
        h.update(b"\0")
    return h.hexdigest()[:20]


def stable_hash(*parts) -> str:
    """sha256 of a JSON rendering of ``parts`` (dicts sorted), the package version and its code digest."""
    text = json.dumps([__version__, code_digest(), *parts], sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def file_digest(path: str | Path) -> str:
    return sha256_file(path)[:20]


def content_digest(data: bytes) -> str:
    """The digest recorded beside every stage artifact (:class:`EntryStore`)."""
    return hashlib.sha256(data).hexdigest()[:20]


def atomic_write(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def json_safe(value):
    """Plain-JSON version of ``value``: numpy to Python, NaN/inf to None."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, Path):
        return str(value)
    return value


def to_json_bytes(payload) -> bytes:
    return json.dumps(json_safe(payload), indent=2).encode()


# --- records <-> bytes ---------------------------------------------------------------------------
def demo_to_bytes(demo: Demonstration) -> bytes:
    buf = io.BytesIO()
    demo.save(buf)  # type: ignore[arg-type]
    return buf.getvalue()


def demo_from_bytes(data: bytes) -> Demonstration:
    return Demonstration.load_bytes(data)


def _npz_bytes(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def proposal_to_bytes(p: Proposal) -> bytes:
    scalars = {
        "demo_fps": p.demo_fps,
        "control_rate_hz": p.control_rate_hz,
        "retarget_seconds": p.retarget_seconds,
        "frames_per_second": p.frames_per_second,
    }
    return _npz_bytes(
        joint_names=np.array(p.joint_names),
        q=p.q,
        fingertip_error_m=p.fingertip_error_m,
        palm_error_rad=p.palm_error_rad,
        actuator_names=np.array(p.actuator_names),
        a_primary=p.a_primary,
        q_control=p.q_control,
        qd_control=p.qd_control,
        scalars=np.array(json.dumps(scalars)),
    )


def proposal_from_bytes(data: bytes) -> Proposal:
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        scalars = json.loads(str(z["scalars"]))
        return Proposal(
            joint_names=[str(n) for n in z["joint_names"]],
            q=z["q"],
            fingertip_error_m=z["fingertip_error_m"],
            palm_error_rad=z["palm_error_rad"],
            actuator_names=[str(n) for n in z["actuator_names"]],
            a_primary=z["a_primary"],
            q_control=z["q_control"],
            qd_control=z["qd_control"],
            **scalars,
        )


_EPISODE_LISTS = ("joint_names", "actuator_names", "finger_names", "failure_hints")


def episode_to_bytes(ep: Episode) -> bytes:
    """All Episode arrays; contact points concatenated with per-step counts; images dropped
    (the export stage renders them from ``sim_qpos``)."""
    arrays = {}
    for f in fields(Episode):
        value = getattr(ep, f.name)
        if f.name in ("images", "contact_points_world"):
            continue
        if f.name in _EPISODE_LISTS:
            arrays[f.name] = np.array([str(v) for v in value])
        elif isinstance(value, (bool, float, int)):
            arrays[f.name] = np.array(value)
        else:
            arrays[f.name] = np.asarray(value)
    counts = np.array([len(c) for c in ep.contact_points_world], dtype=np.int64)
    arrays["contact_counts"] = counts
    arrays["contact_points"] = (
        np.concatenate([np.asarray(c).reshape(-1, 3) for c in ep.contact_points_world])
        if counts.sum()
        else np.zeros((0, 3))
    )
    return _npz_bytes(**arrays)


def episode_from_bytes(data: bytes) -> Episode:
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        kwargs: dict[str, Any] = {}
        for f in fields(Episode):
            if f.name in ("images", "contact_points_world"):
                continue
            if f.name not in z.files:
                continue
            value = z[f.name]
            if f.name in _EPISODE_LISTS:
                kwargs[f.name] = [str(v) for v in value]
            elif value.ndim == 0:
                kwargs[f.name] = value.item()
            else:
                kwargs[f.name] = value
        counts, points = z["contact_counts"], z["contact_points"]
    splits: np.ndarray | list[int] = np.cumsum(counts)[:-1] if len(counts) else []
    kwargs["contact_points_world"] = list(np.split(points, splits)) if len(counts) else []
    return Episode(**kwargs)


_GRASP_ARRAYS = ("pregrasp_qpos", "pregrasp_qvel", "target_pos_world", "target_quat_wxyz")
#: The Grasp's policy fields and the npz keys of their SB3 zips.
_GRASP_POLICIES = {"model": "policy_zip", "variant_model": "variant_policy_zip"}


class _SavesToBuffer(Protocol):
    """What :func:`grasp_to_bytes` needs of ``Grasp.model`` (an SB3 PPO): ``save`` to a file object."""

    def save(self, path: io.BytesIO) -> None: ...


def grasp_to_bytes(grasp: Grasp) -> bytes:
    """The Grasp as one ``.npz``: its arrays, its other fields as JSON (``meta``) and each trained
    residual policy as its SB3 PPO zip (``policy_zip``, ``variant_policy_zip``; bytes as uint8)."""
    meta = {
        f.name: getattr(grasp, f.name)
        for f in fields(Grasp)
        if f.name not in (*_GRASP_ARRAYS, *_GRASP_POLICIES)
    }
    arrays = {
        k: np.asarray(getattr(grasp, k), dtype=np.float64)
        for k in _GRASP_ARRAYS
        if getattr(grasp, k) is not None
    }
    for name, key in _GRASP_POLICIES.items():
        policy = getattr(grasp, name)
        if policy is not None:
            buf = io.BytesIO()
            cast(_SavesToBuffer, policy).save(buf)
            arrays[key] = np.frombuffer(buf.getvalue(), dtype=np.uint8)
    return _npz_bytes(meta=np.array(json.dumps(json_safe(meta), allow_nan=False)), **arrays)


def grasp_from_bytes(data: bytes, load_policy: bool = True) -> Grasp:
    """A Grasp from :func:`grasp_to_bytes`; ``load_policy=False`` leaves the policies None (no torch
    import)."""
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        arrays: dict[str, Any] = {k: (z[k] if k in z.files else None) for k in _GRASP_ARRAYS}
        zips = {
            name: bytes(z[key].tobytes()) for name, key in _GRASP_POLICIES.items() if key in z.files
        }
    if meta.get("zero_residual_error_m") is None:
        meta["zero_residual_error_m"] = float("nan")
    policies: dict[str, Any] = dict.fromkeys(_GRASP_POLICIES)
    if load_policy and zips:
        from stable_baselines3 import PPO

        for name, zipped in zips.items():
            policies[name] = PPO.load(io.BytesIO(zipped), device="cpu")
    return Grasp(**meta, **arrays, **policies)


def verdict_from_dict(d: dict) -> Verdict:
    names = {f.name for f in fields(Verdict)}
    floats = ("ep_m", "er_deg", "dtw_distance", "fingertip_error_mm", "drop_time_s", "tsr_rate_hz")
    clean: dict[str, Any] = {
        k: (float("nan") if v is None and k in floats else v) for k, v in d.items() if k in names
    }
    return Verdict(**clean)


# --- the store -----------------------------------------------------------------------------------
@dataclass
class ArtifactBundle:
    """Stage artifacts in flight between a worker and the driver: stage -> (key, bytes)."""

    items: dict[str, tuple[str, bytes]] = field(default_factory=dict)
    log: str = ""


@functools.lru_cache(maxsize=4096)
def _digest_of_version(path: str, mtime_ns: int, size: int) -> str:
    """:func:`file_digest` of one version of a file (a rewrite changes mtime or size), hashed once."""
    return file_digest(path)


class EntryStore:
    """The work folder of one entry: stage artifacts, their keys and digests, the entry's status.

    **Self-checking.**  ``digests.json`` records the sha256 of every artifact as it
    was written.  A stage counts as present (:meth:`has`) only when its key matches
    *and* its file still has that digest, so a truncated or edited ``episode.npz``
    or ``verdict.json`` is recomputed (and said so in ``log.txt``) instead of being
    read or exported; :meth:`read` checks the bytes it returns too.
    """

    _reported: set[tuple[str, int, int]] = (
        set()
    )  # damaged files already noted in log.txt (this process)

    def __init__(self, out: Path, entry_id: str) -> None:
        self.dir = out / "work" / entry_id

    def _json(self, name: str) -> dict:
        path = self.dir / name
        if not path.is_file():
            return {}
        try:
            value = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            return {}
        return value if isinstance(value, dict) else {}

    def keys(self) -> dict[str, str]:
        return self._json(KEYS_FILE)

    def digests(self) -> dict[str, str]:
        return self._json(DIGESTS_FILE)

    def intact(self, stage: str) -> bool:
        """Whether the stage's file exists and has the digest recorded when it was written."""
        path = self.dir / FILES[stage]
        try:
            st = path.stat()
        except OSError:
            return False
        want = self.digests().get(stage)
        sig = (str(path), st.st_mtime_ns, st.st_size)
        ok = want is not None and _digest_of_version(*sig) == want
        if not ok and sig not in self._reported:
            self._reported.add(sig)
            self.append_log(
                f"{path.name} does not match the digest recorded when it was written (truncated, "
                f"edited or written by an older version); the {stage} stage is recomputed"
            )
        return ok

    def has(self, stage: str, key: str) -> bool:
        return (
            self.keys().get(stage) == key
            and (self.dir / FILES[stage]).is_file()
            and self.intact(stage)
        )

    def read(self, stage: str) -> bytes:
        """The stage's bytes; :class:`ArtifactCorrupt` when they differ from the recorded digest."""
        path = self.dir / FILES[stage]
        data = path.read_bytes()
        if content_digest(data) != self.digests().get(stage):
            raise ArtifactCorrupt(
                f"{path} does not match the digest recorded when it was written "
                f"(truncated or edited); the next run recomputes it"
            )
        return data

    def write_bundle(self, bundle: ArtifactBundle) -> None:
        """Write the bundle's artifacts, then their digests, then their keys (a crash in between
        leaves a stage whose key or digest does not match, which is recomputed)."""
        keys, digests = self.keys(), self.digests()
        for stage in STORED_STAGES:
            if stage in bundle.items:
                key, data = bundle.items[stage]
                atomic_write(self.dir / FILES[stage], data)
                digests[stage] = content_digest(data)
                keys[stage] = key
        atomic_write(self.dir / DIGESTS_FILE, to_json_bytes(digests))
        atomic_write(self.dir / KEYS_FILE, to_json_bytes(keys))
        if bundle.log:
            self.append_log(bundle.log)

    def append_log(self, text: str) -> None:
        """Append to the entry's ``log.txt`` (what went wrong, with tracebacks)."""
        self.dir.mkdir(parents=True, exist_ok=True)
        with open(self.dir / "log.txt", "a") as f:
            f.write(text if text.endswith("\n") else text + "\n")

    def status(self) -> dict | None:
        path = self.dir / STATUS_FILE
        if not path.is_file():
            return None
        try:
            return json.loads(path.read_text())
        except json.JSONDecodeError:
            return None

    def update_status(self, replace: bool = False, **fields) -> dict:
        """Merge ``fields`` into ``status.json`` (``replace``: start from nothing) and write it atomically;
        the one writer of the file.  Returns what was written."""
        payload = {**({} if replace else (self.status() or {})), **fields}
        atomic_write(self.dir / STATUS_FILE, to_json_bytes(payload))
        return payload
