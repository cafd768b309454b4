"""Source ``grab-myodm``: GRAB hand-object motions as shipped by MyoSuite's MyoDM.

Each MyoDM file ``MyoHand_<obj>_<task>.npz`` holds a MyoHand joint trajectory
(``robot (T, 29)``) and the object pose (``object (T, 7)``: position + wxyz
quaternion). This module replays the joints through the MyoHand kinematics in
MuJoCo and turns them into a :class:`~pkda_datagen.demo.Demonstration`.
See ``/work/shared/data/GRAB_MYODM.md`` for the measurements behind each choice.

Choices (all measured there, restated here):

- **Scene.** Only the hand is compiled: a base body at ``(0.1, -0.55, 0.32)``
  with the six slide/hinge joints ``ARTx..ARRz`` and, inside it, a body at
  ``(-.175, .1, -1.4)``, euler ``(0, 0, 3.14)`` holding ``myohand_body.xml`` -
  MyoDM's own structure, minus table, actuators and the object (whose pose is
  taken straight from the file). One model per process, ``mj_kinematics`` only;
  the 29 columns of ``robot`` are written into ``qpos`` by joint *name*.
- **Row 0 is dropped** from every array: in 26 of 95 files it jumps up to 29 mm
  from row 1, which equals ``object_init``.
- **Object pose.** Mesh origin = ``object[:, :3] + (0, 0, 0.035)`` (the object
  body's position in MyoDM's scene), orientation = ``object[:, 3:]`` (wxyz); the
  STL coordinates are the body frame. In the 5 *legacy* files (6-D
  ``object_init``) the position carries a constant offset, removed with
  ``object[:, :3] - (object[1, :3] - object_init[:3])``.
- **Scenes sunk into the table** (the 5 wineglass files sit 57 mm inside it, the
  hand correctly on the glass): with ``rest_on_table`` (default) the whole scene
  (object and hand) is raised so the object's lowest visual-mesh point at the
  first frame is on the table top, when it is more than ``rest_tolerance_m``
  (5 mm) below it.  Objects floating above the table (flashlight +15 mm,
  headphones +13 mm) are left: the simulated object settles by a short fall,
  whereas a sunk one is ejected by the solver and wedges the hand in the table.
  Measured on wineglass_toast1 before the fix: the simulated fingertips stayed
  13-17 cm from their grasp points and never touched the glass.
- **fps = 25.** The files stamp 0.02 s per row (a simulation step), but TCDM
  replays the identical rows at 25 Hz and the authors' GRAB resampling code
  targets 25 fps; the stamped 50 Hz would make motions twice too fast.
- **Fingertips** are the model's sites ``THtip IFtip MFtip RFtip LFtip`` (bone
  tips: the model has no skin, a pad in contact reads about +3..8 mm). **Wrist**
  is the ``lunate`` body origin.
- **Palm frame** (paper A.1: plane of wrist, index MCP and ring MCP), columns
  [radial, distal, palmar normal]: distal = wrist -> midpoint of the index and
  ring MCP joint centres (``xanchor`` of ``mcp2_flexion``/``mcp4_flexion``);
  radial = ring MCP -> index MCP, orthogonalised against distal; normal =
  radial x distal, which for this right hand points out of the palm (checked
  against the ``lunate`` body's -z axis, the palmar side).
- **Contacts** (paper: fingertips whose minimum distance to the object is below
  5 cm) are taken at one *grasp frame*: the first frame where the object has
  moved > 2 cm or turned > 10 deg from its first (rest) pose, else the frame of
  minimum summed tip distance. Each finger closer than 5 cm contributes the
  nearest point of the visual mesh surface, in the object frame.
- **Distances** to the surface are signed (negative inside), the sign taken from
  the normal of the closest triangle: robust on the few non-watertight meshes
  where ray-based containment is not.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from pkda_datagen.demo import Demonstration
from pkda_datagen.errors import SourceError
from pkda_datagen.palm import palm_frame
from pkda_datagen.sources.common import read_checked
from pkda_datagen.sources.myodm_data import (
    MYOSUITE_VERSION,
    ensure_myodm_data,
    myodm_data_dir,
    object_sim_dir,
)
from pkda_datagen.sources.myohand import (  # noqa: F401  (re-exported: the source's public names)
    MYODM_JOINT_NAMES,
    TIP_SITES,
    MyoHandKinematics,
    hand_kinematics,
)
from pkda_datagen.sources.quality import (  # noqa: F401  (re-exported: the source's public names)
    CONTACT_THRESHOLD_M,
    NEAR_M,
    DemoQuality,
    grasp_contacts,
    load_mesh,
    moving_mask,
    palm_centre_world,
    palm_normal_to_object_deg,
    quality,
    surface_distance,
    table_lift_m,
    tip_surface_distances,
)

SOURCE_KIND = "grab-myodm"
LICENCE = (
    "GRAB (MPI non-commercial research licence); MyoDM retargeting Apache-2.0 "
    "— derived data is for non-commercial research only"
)
FPS_REAL = 25.0
OBJECT_BODY_POS = np.array([0.0, 0.0, 0.035])
ROWS_DROPPED = 1


_FILE_RE = re.compile(r"^MyoHand_(?P<task>[A-Za-z0-9]+_[A-Za-z0-9]+)\.npz$")


class GrabMyoDMInput(BaseModel):
    """Manifest input of kind ``grab-myodm``: one MyoDM task, e.g. ``mug_drink3``."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["grab-myodm"]
    task: str
    #: Lift the whole scene (hand and object) out of the table when the object's lowest mesh point
    #: at the first frame is more than ``rest_tolerance_m`` below the table top (see the docstring).
    rest_on_table: bool = True
    rest_tolerance_m: float = Field(default=0.005, ge=0, le=1)


# ----------------------------------------------------------------------------- data files


def _task_files(root: Path) -> dict[str, Path]:
    data = myodm_data_dir(root)
    if not data.is_dir():
        raise SourceError(f"MyoDM data folder {data} is missing; delete {root} and retry")
    out = {}
    for path in sorted(data.iterdir()):
        match = _FILE_RE.match(path.name)
        if match:
            out[match["task"]] = path
    return out


@functools.lru_cache(maxsize=4)
def _task_files_cached(root: Path) -> dict[str, Path]:
    return _task_files(root)


def available_tasks() -> list[str]:
    """All MyoDM task names (``<obj>_<task>``), sorted; 95 in myosuite 2.12.2."""
    return sorted(_task_files_cached(ensure_myodm_data()))


def object_name_of(task: str) -> str:
    """``mug_drink3`` -> ``mug`` (object names hold no underscore)."""
    return task.split("_", 1)[0]


@dataclass(frozen=True)
class MyoDMRecord:
    """The arrays of one MyoDM file after the fixes (row 0 dropped, legacy offset removed)."""

    path: Path
    robot_qpos: np.ndarray  # (T, 29) MyoDM joint order
    object_pos_world: np.ndarray  # (T, 3) mesh origin
    object_quat_wxyz: np.ndarray  # (T, 4)
    legacy: bool
    stamped_fps: float  # what the file's ``time`` says (50); not the real rate


def read_myodm_file(path: Path, entry_id: str = "") -> MyoDMRecord:
    """Read and fix one ``MyoHand_*.npz`` (see the module docstring)."""
    where = f"entry {entry_id!r}: " if entry_id else ""

    def members(p: Path) -> tuple[np.ndarray, ...]:
        with np.load(p, allow_pickle=False) as npz:
            return (
                np.asarray(npz["robot"], dtype=np.float64),
                np.asarray(npz["object"], dtype=np.float64),
                np.asarray(npz["object_init"], dtype=np.float64),
                np.asarray(npz["time"], dtype=np.float64) if "time" in npz.files else np.zeros(0),
            )

    robot, obj, obj_init, stamps = read_checked(
        path, entry_id, "MyoDM file (robot, object, object_init)", members
    )
    if (
        robot.ndim != 2
        or robot.shape[1] != len(MYODM_JOINT_NAMES)
        or obj.shape != (robot.shape[0], 7)
    ):
        raise SourceError(
            f"{where}MyoDM file {path}: expected robot (T, 29) and object (T, 7), got {robot.shape} and {obj.shape}"
        )
    if robot.shape[0] < 3:
        raise SourceError(f"{where}MyoDM file {path} holds only {robot.shape[0]} rows")
    legacy = obj_init.shape == (6,)
    pos = obj[:, :3].copy()
    if legacy:
        pos -= obj[1, :3] - obj_init[:3]
    pos += OBJECT_BODY_POS
    quat = obj[:, 3:] / np.linalg.norm(obj[:, 3:], axis=1, keepdims=True)
    return MyoDMRecord(
        path=path,
        robot_qpos=robot[ROWS_DROPPED:],
        object_pos_world=pos[ROWS_DROPPED:],
        object_quat_wxyz=quat[ROWS_DROPPED:],
        legacy=legacy,
        stamped_fps=float(1.0 / np.median(np.diff(stamps))) if stamps.size > 1 else float("nan"),
    )


# ----------------------------------------------------------------------------- load


def _unknown_task(entry_id: str, task: str, valid: list[str]) -> SourceError:
    close = difflib.get_close_matches(task, valid, n=5, cutoff=0.5)
    hint = (
        f"close matches: {', '.join(close)}"
        if close
        else f"valid tasks include {', '.join(valid[:8])}, ..."
    )
    return SourceError(
        f"entry {entry_id!r}: field 'task' = {task!r} is not a grab-myodm task ({len(valid)} available); {hint}"
    )


def object_files(root: Path, obj: str, entry_id: str = "") -> tuple[Path, list[Path]]:
    """An object's visual mesh and its shipped ``contact<N>.stl`` hulls, in hull order."""
    folder = object_sim_dir(root) / obj
    visual = folder / f"{obj}.stl"
    if not visual.is_file():
        raise SourceError(f"entry {entry_id!r}: object mesh {visual} is missing")
    hulls = sorted(
        (p for p in folder.glob("contact*.stl") if re.fullmatch(r"contact\d+\.stl", p.name)),
        key=lambda p: int(p.stem[len("contact") :]),
    )
    return visual, hulls


def load(source: GrabMyoDMInput, entry_id: str) -> Demonstration:
    """Load MyoDM task ``source.task`` as a Demonstration (see the module docstring)."""
    root = ensure_myodm_data()
    files = _task_files_cached(root)
    if source.task not in files:
        raise _unknown_task(entry_id, source.task, sorted(files))
    path = files[source.task]
    record = read_myodm_file(path, entry_id)
    obj = object_name_of(source.task)
    visual, hulls = object_files(root, obj, entry_id)

    hand = hand_kinematics().forward(record.robot_qpos)
    palm_rot = palm_frame(hand.wrist_pos_world, hand.index_mcp_world, hand.ring_mcp_world)
    # The MCPs are rigid w.r.t. the lunate, so the palm centre is a constant offset in the palm frame.
    palm_centre_palm = np.einsum(
        "ji,j->i", palm_rot[0], hand.palm_centre_world[0] - hand.wrist_pos_world[0]
    )

    mesh = load_mesh(str(visual))
    table_lift = 0.0
    if source.rest_on_table:
        table_lift = table_lift_m(
            mesh, record.object_pos_world[0], record.object_quat_wxyz[0], source.rest_tolerance_m
        )
        lift = np.array([0.0, 0.0, table_lift])
        record = dataclasses.replace(record, object_pos_world=record.object_pos_world + lift)
        hand = hand.shifted(lift)
    moving = moving_mask(record.object_pos_world, record.object_quat_wxyz)
    grasp, tip_dist, tip_closest_obj = grasp_contacts(
        mesh, hand.fingertips_world, record.object_pos_world, record.object_quat_wxyz, moving
    )
    fingers = np.flatnonzero(tip_dist < CONTACT_THRESHOLD_M)

    return Demonstration(
        fps=FPS_REAL,
        fingertips_world=hand.fingertips_world,
        wrist_pos_world=hand.wrist_pos_world,
        palm_rot_world=palm_rot,
        object_pos_world=record.object_pos_world,
        object_quat_wxyz=record.object_quat_wxyz,
        object_mesh=str(visual.resolve()),
        contacts_obj=tip_closest_obj[fingers].reshape(-1, 3),
        contact_fingers=fingers.astype(np.int64),
        source_kind=SOURCE_KIND,
        source_id=source.task,
        licence=LICENCE,
        object_collision_meshes=[str(p.resolve()) for p in hulls],
        object_name=obj,
        task=source.task,
        extra={
            "legacy": record.legacy,
            "table_lift_m": round(float(table_lift), 6),
            "rows_dropped": ROWS_DROPPED,
            "myodm_file": path.name,
            "myosuite_version": MYOSUITE_VERSION,
            "grasp_frame": grasp,
            "grasp_tip_distance_m": [round(float(x), 5) for x in tip_dist],
            "fps_stamped_in_file": round(record.stamped_fps, 6),
            "palm_centre_palm_m": [round(float(x), 6) for x in palm_centre_palm],
            "fingertips": "MyoHand bone-tip sites THtip..LFtip (no skin; pads sit ~3-8 mm further out)",
        },
    )


__all__ = [
    "GrabMyoDMInput",
    "available_tasks",
    "load",
    "quality",
    "DemoQuality",
    "MyoHandKinematics",
    "hand_kinematics",
    "palm_frame",
    "read_myodm_file",
    "tip_surface_distances",
    "moving_mask",
    "palm_normal_to_object_deg",
    "palm_centre_world",
    "table_lift_m",
    "LICENCE",
    "FPS_REAL",
    "MYODM_JOINT_NAMES",
    "TIP_SITES",
]
