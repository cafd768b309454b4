"""The schema of ``hands/<name>.yaml`` (:class:`HandConfig`) and where a hand's files are: the
YAML by name (:func:`resolve_hand_path`) and its MJCF (``model.source``: the menagerie, a Python
package or a path beside the YAML).  :func:`pkda_datagen.hands.load_hand` builds the hand from
these.  Names that do not resolve fail with the valid ones listed (:func:`suggest`)."""

from __future__ import annotations

import difflib
import os
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from pkda_datagen.bounded import FrictionCoefficient, Offset
from pkda_datagen.demo import FINGER_NAMES
from pkda_datagen.errors import HandError

HANDS_DIR = Path(__file__).resolve().parents[1] / "hands"


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ModelSource(_Strict):
    """Where the MJCF comes from.

    ``package``: a file inside an installed Python package (``package`` + ``file``).
    ``menagerie``: ``$MENAGERIE_ROOT/<file>`` (falls back to the ``mujoco-menagerie``
    package layout when installed). ``path``: a file path, relative to the YAML.
    """

    source: Literal["package", "menagerie", "path"]
    file: str
    package: str | None = None
    root_body: str
    drop_bodies: list[str] = Field(default_factory=list)


class PointOnBody(_Strict):
    """A point fixed on a body: an existing site, or a body plus a local offset."""

    body: str | None = None
    site: str | None = None
    pos: tuple[Offset, Offset, Offset] = (0.0, 0.0, 0.0)

    @model_validator(mode="after")
    def _one_of(self) -> "PointOnBody":
        if (self.body is None) == (self.site is None):
            raise ValueError("give exactly one of 'body' or 'site'")
        return self


class PalmPoints(_Strict):
    wrist: PointOnBody
    index_mcp: PointOnBody
    ring_mcp: PointOnBody


class MountConfig(_Strict):
    """The 6-DoF floating wrist: slides x, y, z then hinges x, y, z (world axes at zero)."""

    joint_names: tuple[str, str, str, str, str, str] = (
        "wrist_tx",
        "wrist_ty",
        "wrist_tz",
        "wrist_rx",
        "wrist_ry",
        "wrist_rz",
    )
    translation_range_m: float = Field(default=1.5, gt=0, le=100)
    kp_translation: float = Field(default=1.0e4, gt=0, le=1e9)
    kp_rotation: float = Field(default=300.0, gt=0, le=1e9)
    damping_ratio: float = Field(default=1.0, ge=0, le=100)
    # Rotor inertia (kg m^2) added to the three hinges: it keeps the joint-space inertia invertible
    # where the hinges' Euler chain is near its singularity (ry = +-90 deg).
    armature_rotation: float = Field(default=0.0, ge=0, le=100)
    # Rotate the hand under the mount so that at mount zero (fingers at qpos0) its palm frame is
    # PALM_FRAME_AT_MOUNT_ZERO: see HandSpec.build_spec.
    align_palm: bool = False


class FingerActuation(_Strict):
    """Overrides of the hand's own finger position servos (None keeps the model's)."""

    kp: float | None = Field(default=None, gt=0, le=1e6)
    damping_ratio: float | None = Field(default=None, ge=0, le=100)
    forcerange: float | None = Field(default=None, gt=0, le=1e6)


class WristCamera(_Strict):
    """Where the dataset's wrist camera sits and what it looks at, in the mount body's frame (m)."""

    pos: tuple[Offset, Offset, Offset]
    lookat: tuple[Offset, Offset, Offset]


class HandConfig(_Strict):
    name: str
    model: ModelSource
    mount: MountConfig = Field(default_factory=MountConfig)
    fingertips: dict[str, PointOnBody]
    palm: PalmPoints
    fingers_left_out: list[str] = Field(default_factory=list)
    finger_actuation: FingerActuation = Field(default_factory=FingerActuation)
    gravity_compensation: bool = False
    friction: tuple[FrictionCoefficient, FrictionCoefficient, FrictionCoefficient] | None = None
    # False: the hand's links do not collide with each other (the object and the table still do).
    self_collision: bool = True
    # The wrist camera's pose in the mount frame; None derives it from the palm points
    # (HandSpec.wrist_camera_in_mount).
    wrist_camera: WristCamera | None = None

    @model_validator(mode="after")
    def _fingers(self) -> "HandConfig":
        if len(set(self.mount.joint_names)) != len(self.mount.joint_names):
            raise ValueError(
                f"mount.joint_names must be six different names, got {list(self.mount.joint_names)}"
            )
        for finger in list(self.fingertips) + self.fingers_left_out:
            if finger not in FINGER_NAMES:
                raise ValueError(
                    f"unknown finger {finger!r}; valid fingers: {', '.join(FINGER_NAMES)}"
                )
        overlap = set(self.fingertips) & set(self.fingers_left_out)
        if overlap:
            raise ValueError(f"fingers {sorted(overlap)} are both mapped and left out")
        missing = [
            f for f in FINGER_NAMES if f not in self.fingertips and f not in self.fingers_left_out
        ]
        if missing:
            raise ValueError(
                f"fingers {missing} are neither in 'fingertips' nor in 'fingers_left_out'"
            )
        if "thumb" not in self.fingertips:
            raise ValueError("the thumb must be mapped (PKDA's pre-grasp is thumb-guided)")
        return self


def suggest(name: str, valid: list[str]) -> str:
    close = difflib.get_close_matches(name, valid, n=3)
    hint = f" Did you mean {', '.join(close)}?" if close else ""
    shown = ", ".join(valid[:40]) + (" ..." if len(valid) > 40 else "")
    return f"{hint} Valid names: {shown}"


def available_hands() -> list[str]:
    return sorted(p.stem for p in HANDS_DIR.glob("*.yaml"))


def resolve_hand_path(name_or_path: str) -> Path:
    """``adroit`` -> ``hands/adroit.yaml``; a path to a YAML is used as is."""
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml"):
        if not path.is_file():
            raise HandError(f"hand file {path} does not exist")
        return path
    candidate = HANDS_DIR / f"{name_or_path}.yaml"
    if not candidate.is_file():
        raise HandError(f"unknown hand {name_or_path!r}.{suggest(name_or_path, available_hands())}")
    return candidate


def resolve_model_file(cfg: ModelSource, yaml_path: Path) -> Path:
    if cfg.source == "package":
        if not cfg.package:
            raise HandError(
                f"{yaml_path}: model.package is required when model.source is 'package'"
            )
        import importlib.util

        spec = importlib.util.find_spec(cfg.package)
        if spec is None or not spec.submodule_search_locations:
            raise HandError(
                f"{yaml_path}: Python package {cfg.package!r} is not installed (model.package)"
            )
        path = Path(list(spec.submodule_search_locations)[0]) / cfg.file
    elif cfg.source == "menagerie":
        root = os.environ.get("MENAGERIE_ROOT")
        if root:
            path = Path(root) / cfg.file
        else:
            path = Path(cfg.file)
            try:
                import mujoco_menagerie  # type: ignore[import-not-found]

                path = Path(mujoco_menagerie.__file__).parent / cfg.file
            except ImportError as exc:
                raise HandError(
                    f"{yaml_path}: model.source is 'menagerie' but MENAGERIE_ROOT is not set; point it at a "
                    "folder holding MuJoCo Menagerie (e.g. ../shared/menagerie)"
                ) from exc
    else:
        path = (yaml_path.parent / cfg.file).resolve()
    if not path.is_file():
        raise HandError(f"{yaml_path}: model file {path} does not exist (model.file)")
    return path
