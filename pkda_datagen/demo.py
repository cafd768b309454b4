"""The Demonstration record: the one contract every source produces.

A Demonstration is a human hand-object interaction in world coordinates
(metres, z up, table top at z = 0):

- ``fps``: frames per second of the demonstration itself.
- ``fingertips_world (T, 5, 3)``: thumb, index, middle, ring, little.
- ``wrist_pos_world (T, 3)`` and ``palm_rot_world (T, 3, 3)``: the palm frame,
  columns [radial, distal, palmar normal].
- ``object_pos_world (T, 3)`` and ``object_quat_wxyz (T, 4)``: pose of the
  object *mesh* frame (the mesh file's coordinates are the body frame).
- ``object_mesh``: path of the visual mesh; ``object_collision_meshes``: paths of
  convex hulls, when the source ships them.
- ``contacts_obj (N, 3)``: contact points in the object frame, with
  ``contact_fingers (N,)`` the finger index (0 = thumb ... 4 = little).
- provenance: ``source_kind``, ``source_id``, ``licence``.

Saved as one ``.npz``; :func:`Demonstration.load` validates shapes, finite
values and unit quaternions and raises :class:`DemonstrationError` naming the
field that is wrong.
"""

from __future__ import annotations

import dataclasses
import json
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pkda_datagen.errors import DemonstrationError

if TYPE_CHECKING:
    from pkda_datagen.poses import RigidMotion

FINGER_NAMES: tuple[str, ...] = ("thumb", "index", "middle", "ring", "little")


@dataclass
class Demonstration:
    fps: float
    fingertips_world: np.ndarray
    wrist_pos_world: np.ndarray
    palm_rot_world: np.ndarray
    object_pos_world: np.ndarray
    object_quat_wxyz: np.ndarray
    object_mesh: str
    contacts_obj: np.ndarray
    contact_fingers: np.ndarray
    source_kind: str
    source_id: str
    licence: str
    object_collision_meshes: list[str] = field(default_factory=list)
    object_name: str = ""
    task: str = ""
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.validate()

    @property
    def num_frames(self) -> int:
        return int(self.fingertips_world.shape[0])

    @property
    def duration_s(self) -> float:
        return (self.num_frames - 1) / self.fps

    def validate(self) -> None:
        """Check shapes, finiteness and unit quaternions; raise naming the field."""
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise DemonstrationError(f"field 'fps' must be a positive number, got {self.fps!r}")
        for name in ("object_mesh", "source_kind", "source_id", "licence", "object_name", "task"):
            value = getattr(self, name)
            if isinstance(value, Path):
                setattr(self, name, str(value))
            elif not isinstance(value, str):
                raise DemonstrationError(
                    f"field '{name}' must be text, got {type(value).__name__} {value!r:.60}"
                )
        meshes = self.object_collision_meshes
        if not isinstance(meshes, (list, tuple)) or not all(
            isinstance(m, (str, Path)) for m in meshes
        ):
            raise DemonstrationError(
                f"field 'object_collision_meshes' must be a list of paths, got {meshes!r:.80}"
            )
        self.object_collision_meshes = [str(m) for m in meshes]
        if not isinstance(self.extra, dict):
            raise DemonstrationError(
                f"field 'extra' must be a mapping, got {type(self.extra).__name__}"
            )
        arrays = {
            "fingertips_world": (None, 5, 3),
            "wrist_pos_world": (None, 3),
            "palm_rot_world": (None, 3, 3),
            "object_pos_world": (None, 3),
            "object_quat_wxyz": (None, 4),
            "contacts_obj": (None, 3),
            "contact_fingers": (None,),
        }
        for name, shape in arrays.items():
            value = np.asarray(getattr(self, name))
            setattr(self, name, value)
            if value.ndim != len(shape) or any(
                s is not None and s != v for s, v in zip(shape, value.shape)
            ):
                want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
                raise DemonstrationError(
                    f"field '{name}' must have shape {want}, got {value.shape}"
                )
            if not np.all(np.isfinite(value)):
                raise DemonstrationError(f"field '{name}' holds non-finite values (NaN or inf)")
        T = self.fingertips_world.shape[0]
        if T < 2:
            raise DemonstrationError(
                f"field 'fingertips_world' must hold at least 2 frames, got {T}"
            )
        for name in ("wrist_pos_world", "palm_rot_world", "object_pos_world", "object_quat_wxyz"):
            if getattr(self, name).shape[0] != T:
                raise DemonstrationError(
                    f"field '{name}' has {getattr(self, name).shape[0]} frames, fingertips_world has {T}"
                )
        norms = np.linalg.norm(self.object_quat_wxyz, axis=1)
        if np.max(np.abs(norms - 1.0)) > 1e-3:
            raise DemonstrationError(
                f"field 'object_quat_wxyz' must hold unit quaternions (wxyz); worst norm {norms[np.argmax(np.abs(norms - 1))]:.4f}"
            )
        if np.max(np.abs(norms - 1.0)) > 1e-12:
            self.object_quat_wxyz = self.object_quat_wxyz / norms[:, None]
        if self.contacts_obj.shape[0] != self.contact_fingers.shape[0]:
            raise DemonstrationError(
                "fields 'contacts_obj' and 'contact_fingers' must have the same length"
            )
        if self.contact_fingers.size and (
            self.contact_fingers.min() < 0 or self.contact_fingers.max() > 4
        ):
            raise DemonstrationError(
                "field 'contact_fingers' must hold finger indices 0..4 (thumb..little)"
            )
        self.contact_fingers = self.contact_fingers.astype(np.int64)

    def cropped(self, num_frames: int) -> "Demonstration":
        """The first ``num_frames`` frames (contacts kept); for short test horizons."""
        n = max(2, min(int(num_frames), self.num_frames))
        return Demonstration(
            fps=self.fps,
            fingertips_world=self.fingertips_world[:n],
            wrist_pos_world=self.wrist_pos_world[:n],
            palm_rot_world=self.palm_rot_world[:n],
            object_pos_world=self.object_pos_world[:n],
            object_quat_wxyz=self.object_quat_wxyz[:n],
            object_mesh=self.object_mesh,
            contacts_obj=self.contacts_obj,
            contact_fingers=self.contact_fingers,
            source_kind=self.source_kind,
            source_id=self.source_id,
            licence=self.licence,
            object_collision_meshes=list(self.object_collision_meshes),
            object_name=self.object_name,
            task=self.task,
            extra=dict(self.extra),
        )

    def time_scaled(self, factor: float) -> "Demonstration":
        """The same frames played ``factor`` times slower (``fps / factor``); poses and contacts unchanged."""
        if not (np.isfinite(factor) and factor > 0):
            raise DemonstrationError(f"time scale must be a positive number, got {factor!r}")
        return dataclasses.replace(
            self, fps=self.fps / float(factor), extra={**self.extra, "time_scale": float(factor)}
        )

    def moved_rigidly(self, motion: "RigidMotion") -> "Demonstration":
        """The same interaction moved by a world motion (a :class:`~pkda_datagen.poses.RigidMotion`).

        Fingertips, wrist, palm frame and the object's pose all move together, so every
        hand-object relation is kept: contacts stay as they are (they are in the object
        frame) and the fingertips in the object frame are unchanged.  The variants of a
        demonstration (a new object start pose on the table) are made this way.
        """
        return dataclasses.replace(
            self,
            fingertips_world=motion.points(self.fingertips_world),
            wrist_pos_world=motion.points(self.wrist_pos_world),
            palm_rot_world=motion.frames(self.palm_rot_world),
            object_pos_world=motion.points(self.object_pos_world),
            object_quat_wxyz=motion.quats_wxyz(self.object_quat_wxyz),
            contacts_obj=self.contacts_obj.copy(),
            contact_fingers=self.contact_fingers.copy(),
            object_collision_meshes=list(self.object_collision_meshes),
            extra={
                **self.extra,
                "moved_by": {
                    "rot_world": motion.rot_world.round(12).tolist(),
                    "trans_world_m": motion.trans_world_m.round(12).tolist(),
                },
            },
        )

    def save(self, path) -> Path:
        """Write the ``.npz`` to a path (or a binary file object)."""
        meta = {
            "object_mesh": self.object_mesh,
            "object_collision_meshes": list(self.object_collision_meshes),
            "source_kind": self.source_kind,
            "source_id": self.source_id,
            "licence": self.licence,
            "object_name": self.object_name,
            "task": self.task,
            "extra": self.extra,
        }
        arrays: dict[str, Any] = dict(
            fps=np.float64(self.fps),
            fingertips_world=self.fingertips_world,
            wrist_pos_world=self.wrist_pos_world,
            palm_rot_world=self.palm_rot_world,
            object_pos_world=self.object_pos_world,
            object_quat_wxyz=self.object_quat_wxyz,
            contacts_obj=self.contacts_obj,
            contact_fingers=self.contact_fingers,
            meta=np.array(json.dumps(meta)),
        )
        if isinstance(path, (str, Path)):
            with open(path, "wb") as f:
                np.savez(f, **arrays)
            return Path(path)
        np.savez(path, **arrays)
        return path

    @classmethod
    def from_arrays(cls, **arrays) -> "Demonstration":
        """A Demonstration from your own hand keypoints and object poses: see
        :func:`pkda_datagen.capture.demonstration_from_arrays` for every field, frame and unit."""
        from pkda_datagen.capture import demonstration_from_arrays

        return demonstration_from_arrays(**arrays)

    @classmethod
    def load_bytes(cls, data: bytes, name: str = "<bytes>") -> "Demonstration":
        """Load from the bytes of a ``.npz`` (artifacts sent between processes)."""
        import io

        return cls._from_npz(io.BytesIO(data), name)

    @classmethod
    def load(cls, path: str | Path) -> "Demonstration":
        """Load a ``.npz``; relative mesh paths inside it resolve against the file's own folder."""
        path = Path(path)
        if not path.is_file():
            raise DemonstrationError(f"demonstration file {path} does not exist")
        demo = cls._from_npz(path, str(path))
        folder = path.resolve().parent

        def resolved(mesh: str) -> str:
            return mesh if not mesh or Path(mesh).is_absolute() else str(folder / mesh)

        demo.object_mesh = resolved(demo.object_mesh)
        demo.object_collision_meshes = [resolved(m) for m in demo.object_collision_meshes]
        return demo

    @classmethod
    def _from_npz(cls, source, path: str) -> "Demonstration":
        try:
            with np.load(source, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
        except (
            zipfile.BadZipFile,
            zlib.error,
            OSError,
            ValueError,
            EOFError,
            NotImplementedError,
            KeyError,
        ) as exc:
            # a damaged zip directory raises any of these (NotImplementedError: a garbled version field)
            raise DemonstrationError(
                f"demonstration file {path} is truncated or not an .npz: {exc}"
            ) from exc
        required = (
            "fps",
            "fingertips_world",
            "wrist_pos_world",
            "palm_rot_world",
            "object_pos_world",
            "object_quat_wxyz",
            "contacts_obj",
            "contact_fingers",
            "meta",
        )
        missing = [k for k in required if k not in arrays]
        if missing:
            raise DemonstrationError(f"demonstration file {path} lacks field(s) {missing}")
        try:
            meta = json.loads(str(arrays.pop("meta")))
        except json.JSONDecodeError as exc:
            raise DemonstrationError(
                f"demonstration file {path}: field 'meta' is not valid JSON"
            ) from exc
        try:
            return cls(fps=float(arrays.pop("fps")), **arrays, **meta)
        except DemonstrationError as exc:
            raise DemonstrationError(f"demonstration file {path}: {exc}") from exc
        except TypeError as exc:
            raise DemonstrationError(
                f"demonstration file {path}: unexpected content: {exc}"
            ) from exc
