"""Bring your own capture: a Demonstration from hand keypoints and object poses you already have.

Most labs have a hand-pose estimator (MediaPipe, HaMeR, a mocap glove: 21 hand
keypoints) and an object tracker (FoundationPose, markers: 6-D poses).
:func:`demonstration_from_arrays` (also ``Demonstration.from_arrays`` and the
``pkda-datagen make-demo`` command) turns those arrays into the Demonstration
every source produces, deriving what can be derived: fingertips, the palm frame,
the grasp frame and the contact points on the object mesh.  The format, frames,
units and checks are in ``docs/demonstration-format.md``.

Example::

    from pkda_datagen.demo import Demonstration

    demo = Demonstration.from_arrays(
        fps=30.0, hand_keypoints_world=kp,            # (T, 21, 3) metres, world, z up, table top at z = 0
        keypoint_order="mediapipe",                   # or "mano": 16 MANO joints then 5 tips (thumb..little)
        object_pos_world=pos, object_quat=quat,       # (T, 3) metres; (T, 4)
        quat_order="xyzw",                            # say which: "wxyz" (MuJoCo) or "xyzw" (scipy, ROS)
        object_mesh="bottle.obj", licence="CC-BY-4.0", source_id="bottle_take3")
    demo.save("bottle_take3.npz")                     # then: source: {kind: demo, path: bottle_take3.npz}
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import numpy as np

from pkda_datagen.demo import Demonstration
from pkda_datagen.errors import DemonstrationError, SourceError
from pkda_datagen.poses import mats_to_quat_wxyz


def read_array_file(path: Path, what: str) -> np.ndarray:
    """The array in a ``.npy`` (no pickles) or ``.csv`` (comma-separated rows) file; a DemonstrationError
    naming ``what`` and the file otherwise."""
    if not path.is_file():
        raise DemonstrationError(f"{what} file {path} does not exist")
    try:
        if path.suffix == ".npy":
            return np.load(path, allow_pickle=False)
        if path.suffix == ".csv":
            return np.loadtxt(path, delimiter=",", ndmin=2)
    except (ValueError, OSError) as exc:
        raise DemonstrationError(f"{what} file {path} could not be read: {exc}") from exc
    raise DemonstrationError(f"{what} file {path}: use .npy or .csv")


def keypoints_from_array(arr: np.ndarray) -> np.ndarray:
    """``(T, 21, 3)`` keypoints from a ``(T, 21, 3)`` array or ``(T, 63)`` rows (x, y, z per keypoint)."""
    kp = np.asarray(arr, dtype=float)
    if kp.ndim == 2 and kp.shape[1] == 63:
        kp = kp.reshape(-1, 21, 3)
    if kp.ndim != 3 or kp.shape[1:] != (21, 3):
        raise DemonstrationError(f"hand keypoints must be (T, 21, 3) or (T, 63), got {kp.shape}")
    return kp


def object_poses_from_array(
    arr: np.ndarray, quat_order: str | None
) -> tuple[np.ndarray, np.ndarray]:
    """Object positions ``(T, 3)`` and unit quaternions ``(T, 4)`` wxyz from ``(T, 7)`` rows (position,
    then a quaternion in ``quat_order``) or ``(T, 4, 4)`` object-to-frame matrices."""
    poses = np.asarray(arr, dtype=float)
    if poses.ndim == 3 and poses.shape[1:] == (4, 4):
        pos, rot = poses[:, :3, 3], poses[:, :3, :3]
        if not np.allclose(np.einsum("tij,tkj->tik", rot, rot), np.eye(3), atol=1e-3):
            raise DemonstrationError("object poses: the 3x3 blocks are not rotations")
        quat = mats_to_quat_wxyz(rot)
    elif poses.ndim == 2 and poses.shape[1] == 7:
        if quat_order not in ("wxyz", "xyzw"):
            raise DemonstrationError(
                "'quat_order' is required for (T, 7) poses: wxyz or xyzw "
                "(a unit quaternion looks valid in both orders)"
            )
        pos, quat = poses[:, :3], (poses[:, 3:] if quat_order == "wxyz" else poses[:, [6, 3, 4, 5]])
        norms = np.linalg.norm(quat, axis=1)
        if not np.all(np.isfinite(quat)) or np.max(np.abs(norms - 1.0)) > 1e-3:
            raise DemonstrationError("object poses must hold unit quaternions")
    else:
        raise DemonstrationError(f"object poses must be (T, 7) or (T, 4, 4), got {poses.shape}")
    if not np.all(np.isfinite(pos)):
        raise DemonstrationError("object poses hold NaN or infinite positions")
    return pos, quat


def _array(value, shape: tuple, name: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DemonstrationError(f"field '{name}' must be a numeric array: {exc}") from exc
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        want = "(" + ", ".join("T" if s is None else str(s) for s in shape) + ")"
        raise DemonstrationError(f"field '{name}' must have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise DemonstrationError(f"field '{name}' holds NaN or infinite values")
    return arr


def demonstration_from_arrays(
    *,
    fps: float,
    hand_keypoints_world: np.ndarray,
    object_pos_world: np.ndarray,
    object_quat: np.ndarray,
    quat_order: Literal["wxyz", "xyzw"],
    object_mesh: str | Path,
    licence: str,
    keypoint_order: Literal["mediapipe", "mano"] = "mediapipe",
    source_id: str = "",
    object_name: str = "",
    task: str = "",
    collision_meshes: Sequence[str | Path] = (),
    source_kind: str = "capture",
    fps_out: float | None = None,
) -> Demonstration:
    """A validated Demonstration from per-frame hand keypoints and object poses.

    - ``fps``: frames per second of the arrays; ``fps_out`` resamples (None keeps ``fps``).
    - ``hand_keypoints_world (T, 21, 3)``: a right hand's 21 keypoints, metres, in the world frame
      (z up, the table top at z = 0), in ``keypoint_order``
      (:data:`pkda_datagen.sources.mano.KEYPOINT_ORDERS`).
    - ``object_pos_world (T, 3)``: the object mesh frame's origin, metres, world.
    - ``object_quat (T, 4)``: its orientation, unit quaternions in ``quat_order`` (required: unit
      length cannot tell the two orders apart).
    - ``object_mesh``: the mesh file in the object's frame, metres; ``collision_meshes``: convex
      hulls if you have them (otherwise they are computed).
    - ``licence``: the terms of your data, carried into the dataset card.

    Derived: fingertips (the five tip keypoints), the palm frame (wrist, index MCP, ring MCP),
    the grasp frame (the first frame the object has moved) and one contact point per finger near
    the surface there.  Raises :class:`DemonstrationError` naming the field at fault.
    """
    from pkda_datagen.sources.common import build_demonstration
    from pkda_datagen.sources.mano import KEYPOINT_ORDERS
    from pkda_datagen.sources.quality import load_mesh

    if keypoint_order not in KEYPOINT_ORDERS:
        raise DemonstrationError(
            f"keypoint_order {keypoint_order!r} is not known; valid: {sorted(KEYPOINT_ORDERS)}"
        )
    if quat_order not in ("wxyz", "xyzw"):
        raise DemonstrationError(f"quat_order {quat_order!r} is not known; valid: wxyz, xyzw")
    if not (isinstance(fps, (int, float)) and np.isfinite(fps) and fps > 0):
        raise DemonstrationError(f"field 'fps' must be a positive number, got {fps!r}")
    kp = _array(hand_keypoints_world, (None, 21, 3), "hand_keypoints_world")
    T = kp.shape[0]
    pos = _array(object_pos_world, (T, 3), "object_pos_world")
    quat = _array(object_quat, (T, 4), "object_quat")
    if quat_order == "xyzw":
        quat = quat[:, [3, 0, 1, 2]]
    norms = np.linalg.norm(quat, axis=1)
    if np.max(np.abs(norms - 1.0)) > 1e-3:
        raise DemonstrationError(
            f"field 'object_quat' must hold unit quaternions; worst norm "
            f"{norms[np.argmax(np.abs(norms - 1.0))]:.4f}"
        )
    mesh_path = Path(object_mesh)
    if not mesh_path.is_file():
        raise DemonstrationError(f"field 'object_mesh': file {mesh_path} does not exist")
    try:
        mesh = load_mesh(str(mesh_path.resolve()))
        return build_demonstration(
            entry_id=source_id or mesh_path.stem,
            fps=float(fps),
            joints21_world=kp[:, list(KEYPOINT_ORDERS[keypoint_order])],
            obj_pos_world=pos,
            obj_quat_wxyz=quat / norms[:, None],
            mesh_path=mesh_path,
            mesh=mesh,
            source_kind=source_kind,
            source_id=source_id or mesh_path.stem,
            licence=licence,
            object_name=object_name or mesh_path.stem,
            task=task,
            extra={"keypoint_order": keypoint_order, "quat_order_given": quat_order},
            fps_out=fps_out,
            collision_meshes=[Path(p) for p in collision_meshes],
        )
    except SourceError as exc:
        raise DemonstrationError(str(exc)) from exc
