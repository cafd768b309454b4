"""Source-independent checks and geometry of a Demonstration: is it a usable input?

Every source kind's quality line comes from :func:`quality` (the summary's
``demo_ok`` and reason), and the shared geometry the sources build on lives
here too: object motion from rest, signed fingertip-to-surface distances, the
grasp frame's contacts, and how far a sunk object must be raised to the table.
This module imports no source, so a change to one source never changes another.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from pkda_datagen.demo import Demonstration
from pkda_datagen.errors import SourceError
from pkda_datagen.poses import quat_wxyz_to_mat, world_to_object

if TYPE_CHECKING:  # imported where used: the manifest imports the sources for their settings
    import trimesh

CONTACT_THRESHOLD_M = 0.05
MOVE_POS_M = 0.02
MOVE_ROT_DEG = 10.0
NEAR_M = 0.02


def object_motion_from_rest(
    pos_world: np.ndarray, quat_wxyz: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per frame: displacement (m) and rotation angle (deg) from frame 0."""
    disp = np.linalg.norm(pos_world - pos_world[0], axis=1)
    dot = np.abs(quat_wxyz @ quat_wxyz[0]) / (
        np.linalg.norm(quat_wxyz, axis=1) * np.linalg.norm(quat_wxyz[0])
    )
    ang = np.degrees(2.0 * np.arccos(np.clip(dot, -1.0, 1.0)))
    return disp, ang


def moving_mask(pos_world: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
    """Frames where the object is displaced > 2 cm or rotated > 10 deg from frame 0."""
    disp, ang = object_motion_from_rest(pos_world, quat_wxyz)
    return (disp > MOVE_POS_M) | (ang > MOVE_ROT_DEG)


@functools.lru_cache(maxsize=32)
def load_mesh(path: str) -> trimesh.Trimesh:
    """The visual mesh at ``path`` (cached per process)."""
    import trimesh

    try:
        mesh = trimesh.load(path, force="mesh", process=True)
    except (OSError, ValueError) as exc:
        raise SourceError(f"object mesh {path} could not be read: {exc}") from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise SourceError(f"object mesh {path} holds no triangles")
    return mesh


def surface_distance(
    mesh: trimesh.Trimesh, points_obj: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance (m, negative inside) and closest surface point of (N, 3) points.

    The sign comes from the normal of the closest triangle.
    """
    import trimesh.proximity

    pts = np.asarray(points_obj, dtype=np.float64).reshape(-1, 3)
    closest, dist, tri = trimesh.proximity.closest_point(mesh, pts)
    side = np.einsum("ij,ij->i", pts - closest, mesh.face_normals[tri])
    return np.where(side < 0.0, -dist, dist), closest


def tip_surface_distances(demo: Demonstration, frames: np.ndarray | None = None) -> np.ndarray:
    """Signed tip-to-surface distances (m), shape (len(frames), 5)."""
    idx = np.arange(demo.num_frames) if frames is None else np.asarray(frames)
    tips_obj = world_to_object(
        demo.fingertips_world[idx], demo.object_pos_world[idx], demo.object_quat_wxyz[idx]
    )
    dist, _ = surface_distance(load_mesh(demo.object_mesh), tips_obj.reshape(-1, 3))
    return dist.reshape(len(idx), 5)


def table_lift_m(
    mesh: trimesh.Trimesh, pos_world: np.ndarray, quat_wxyz: np.ndarray, tolerance_m: float
) -> float:
    """How far (m, >= 0) to raise a scene whose object, at this pose, sinks more than ``tolerance_m`` into the table."""
    lowest = float((mesh.vertices @ quat_wxyz_to_mat(quat_wxyz).T)[:, 2].min() + pos_world[2])
    return -lowest if lowest < -tolerance_m else 0.0


def grasp_contacts(
    mesh: trimesh.Trimesh,
    tips_world: np.ndarray,
    obj_pos_world: np.ndarray,
    obj_quat_wxyz: np.ndarray,
    moving: np.ndarray,
) -> tuple[int, np.ndarray, np.ndarray]:
    """Grasp frame, its signed tip distances (5,) and closest surface points (5, 3) in the object frame.

    The grasp frame is the first moving frame; if the object never moves, the frame
    of minimum summed |tip distance|.
    """
    frames = np.array([int(np.argmax(moving))]) if moving.any() else np.arange(tips_world.shape[0])
    tips_obj = world_to_object(tips_world[frames], obj_pos_world[frames], obj_quat_wxyz[frames])
    dist, closest = surface_distance(mesh, tips_obj.reshape(-1, 3))
    dist, closest = dist.reshape(len(frames), 5), closest.reshape(len(frames), 5, 3)
    k = int(np.argmin(np.abs(dist).sum(axis=1)))
    return int(frames[k]), dist[k], closest[k]


@dataclass(frozen=True)
class DemoQuality:
    """Hand-object alignment of one demonstration over its moving frames.

    ``ok`` requires at least ``MIN_MOVING_FRAMES`` moving frames and the thumb plus
    at least one other finger within 2 cm of the surface in at least
    ``MIN_THUMB_PLUS_ONE`` of them (the paper's "have touched" condition).
    Over the 95 tasks the threshold 0.5 lies in a gap: the four flagged files
    (hammer_use1 0.07, knife_lift 0.00, torusmedium_pass1 0.20, spherelarge_pass1
    0.40) against 0.52 for the weakest accepted ones (eyeglasses_pass1,
    stapler_staple2). Distances are signed bone-tip distances, so "within 2 cm"
    includes tips inside the mesh.

    ``problems`` (each also makes ``ok`` false) are the input checks any source
    gets: the object rests on the table (z = 0) at the first frame, within
    ``REST_TOLERANCE_M`` (a quaternion in the wrong order or a wrong table plane
    usually breaks this first); no fingertip goes more than ``BELOW_TABLE_M``
    below the table; the object and the fingertips move no faster than
    ``MAX_OBJECT_SPEED_M_S`` / ``MAX_TIP_SPEED_M_S`` between frames (faster is a
    tracking jump, not a human motion).
    """

    source_id: str
    num_frames: int
    num_moving: int
    frac_thumb_plus_one: float
    frac_three_tips: float
    median_dist_cm: tuple[float, float, float, float, float]
    ok: bool
    problems: tuple[str, ...] = ()

    MIN_MOVING_FRAMES: ClassVar[int] = 5
    MIN_THUMB_PLUS_ONE: ClassVar[float] = 0.5
    REST_TOLERANCE_M: ClassVar[float] = 0.03
    BELOW_TABLE_M: ClassVar[float] = 0.05
    MAX_OBJECT_SPEED_M_S: ClassVar[float] = 4.0
    MAX_TIP_SPEED_M_S: ClassVar[float] = 6.0

    def line(self) -> str:
        med = "/".join(f"{x:.1f}" for x in self.median_dist_cm)
        return (
            f"{self.source_id:<26} {'ok ' if self.ok else 'BAD'} frames {self.num_frames:3d} moving {self.num_moving:3d}"
            f" | thumb+1<2cm {self.frac_thumb_plus_one:.2f} | >=3<2cm {self.frac_three_tips:.2f}"
            f" | median cm th/ix/mi/ri/li {med}" + "".join(f" | {p}" for p in self.problems)
        )

    @property
    def reason(self) -> str:
        """Why the demonstration was flagged, in words ("" when it is ok)."""
        if self.ok:
            return ""
        reasons = list(self.problems)
        if self.num_moving < self.MIN_MOVING_FRAMES:
            reasons.append(f"the object moves in only {self.num_moving} frames")
        elif self.frac_thumb_plus_one < self.MIN_THUMB_PLUS_ONE:
            reasons.append(
                f"thumb and another finger are within 2 cm of the object in only "
                f"{100 * self.frac_thumb_plus_one:.0f} % of the moving frames"
            )
        return "; ".join(reasons)


def input_problems(demo: Demonstration) -> tuple[str, ...]:
    """The source-independent input checks of :class:`DemoQuality` (``problems``)."""
    problems = []
    rest_z = float(
        (load_mesh(demo.object_mesh).vertices @ quat_wxyz_to_mat(demo.object_quat_wxyz[0]).T)[
            :, 2
        ].min()
        + demo.object_pos_world[0, 2]
    )
    if abs(rest_z) > DemoQuality.REST_TOLERANCE_M:
        where = "above" if rest_z > 0 else "below"
        problems.append(
            f"the object starts {100 * abs(rest_z):.1f} cm {where} the table, not resting on it "
            f"(quaternion order, mesh units or table plane wrong?)"
        )
    lowest_tip = float(np.min(demo.fingertips_world[..., 2]))
    if lowest_tip < -DemoQuality.BELOW_TABLE_M:
        problems.append(f"a fingertip goes {100 * -lowest_tip:.1f} cm below the table")
    if demo.num_frames > 1:
        obj_speed = float(
            np.max(np.linalg.norm(np.diff(demo.object_pos_world, axis=0), axis=1)) * demo.fps
        )
        tip_speed = float(
            np.max(np.linalg.norm(np.diff(demo.fingertips_world, axis=0), axis=2)) * demo.fps
        )
        if obj_speed > DemoQuality.MAX_OBJECT_SPEED_M_S:
            problems.append(
                f"the object jumps at {obj_speed:.1f} m/s between frames (tracking jump?)"
            )
        if tip_speed > DemoQuality.MAX_TIP_SPEED_M_S:
            problems.append(
                f"a fingertip jumps at {tip_speed:.1f} m/s between frames (tracking jump?)"
            )
    return tuple(problems)


def quality(demo: Demonstration) -> DemoQuality:
    """Measure hand-object alignment of ``demo`` (signed tip-to-surface distances)."""
    moving = moving_mask(demo.object_pos_world, demo.object_quat_wxyz)
    frames = np.flatnonzero(moving)
    sel = frames if frames.size else np.arange(demo.num_frames)
    dist = tip_surface_distances(demo, sel)
    near = dist < NEAR_M
    if frames.size:
        thumb_plus_one = float(np.mean(near[:, 0] & near[:, 1:].any(axis=1)))
        three = float(np.mean(near.sum(axis=1) >= 3))
    else:
        thumb_plus_one = three = 0.0
    med = tuple(float(x) for x in np.median(dist, axis=0) * 100.0)
    problems = input_problems(demo)
    ok = (
        frames.size >= DemoQuality.MIN_MOVING_FRAMES
        and thumb_plus_one >= DemoQuality.MIN_THUMB_PLUS_ONE
        and not problems
    )
    return DemoQuality(
        source_id=demo.source_id,
        num_frames=demo.num_frames,
        num_moving=int(frames.size),
        frac_thumb_plus_one=thumb_plus_one,
        frac_three_tips=three,
        median_dist_cm=med,  # type: ignore[arg-type]
        ok=bool(ok),
        problems=problems,
    )


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    cos = np.sum(a * b, axis=-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def palm_centre_world(demo: Demonstration) -> np.ndarray:
    """(T, 3) palm centre (mean of the MCP joint centres) from ``extra['palm_centre_palm_m']``.

    Falls back to the wrist when the demonstration does not carry the offset.
    """
    offset = np.asarray(demo.extra.get("palm_centre_palm_m", (0.0, 0.0, 0.0)), dtype=np.float64)
    return demo.wrist_pos_world + demo.palm_rot_world @ offset


def palm_normal_to_object_deg(demo: Demonstration) -> np.ndarray:
    """Per frame: angle (deg) between the palmar normal and the palm centre -> object origin."""
    return _angle_deg(demo.palm_rot_world[:, :, 2], demo.object_pos_world - palm_centre_world(demo))
