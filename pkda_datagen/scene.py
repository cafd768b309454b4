"""The simulation scene: table top at z = 0, the floating hand, the object as a free body.

Composed with ``mujoco.MjSpec``: the hand comes from :class:`HandSpec`, the
object from :mod:`pkda_datagen.objects` (visual mesh without collision or
mass, convex hulls with the object's density and friction), a fixed camera
looks at the object's start pose.  Geom groups: 0 table, 1 object visual,
3 collision hulls, 4 our marker sites.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated, Literal

import mujoco
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from pkda_datagen.bounded import Offset, PositiveLength
from pkda_datagen.hands import MOUNT_BODY, HandSpec
from pkda_datagen.objects import ObjectGeometry, ObjectSettings

OBJECT_BODY = "object"
OBJECT_JOINT = "object_free"
TABLE_GEOM = "table"
WRIST_CAMERA = (
    "pkda_wrist"  # on the wrist mount (HandSpec.wrist_camera_in_mount); export.cameras kind wrist
)


class SimSettings(BaseModel):
    """Physics and camera settings (manifest ``sim:``)."""

    model_config = ConfigDict(extra="forbid")

    timestep: float = Field(default=0.002, gt=0, le=0.05)
    cone: Literal["elliptic", "pyramidal"] = "elliptic"
    impratio: float = Field(default=10.0, ge=1, le=1e4)
    iterations: int = Field(default=50, ge=1, le=10_000)
    noslip_iterations: int = Field(default=0, ge=0, le=10_000)
    # Every geom's contact solref (time constant s, damping ratio); None keeps each model's own
    # (MuJoCo's default 0.02 s for Adroit, Allegro and the object).  The default, 0.004 s, is two
    # timesteps, the stiffest contact MuJoCo resolves at the default timestep: with 0.02 s the
    # finger servos' squeeze sank Adroit's fingertips 10-12 mm into a held cup and the object
    # squirted out during the carry (docs/hold.md).  A contact's solref is the mix of its two
    # geoms', so it is set on every geom (hand, object and table) alike.
    contact_solref: (
        tuple[Annotated[float, Field(gt=0, le=10)], Annotated[float, Field(gt=0, le=100)]] | None
    ) = (0.004, 1.0)
    table_half_size_m: tuple[PositiveLength, PositiveLength] = (0.8, 0.8)
    camera_name: str = "front"
    camera_offset_m: tuple[Offset, Offset, Offset] = (0.4, -0.45, 0.12)
    camera_fovy_deg: float = Field(default=50.0, gt=1, lt=179)
    image_height: int = Field(
        default=240, ge=16, le=4096
    )  # also the size of the default export cameras
    image_width: int = Field(default=320, ge=16, le=4096)
    divergence_qvel: float = Field(default=1.0e3, gt=0, le=1e9)
    # The object faster than this has been launched by a solver blow-up, a divergence: ten times
    # the fastest GRAB object (2.5 m/s, spherelarge_pass1), far below divergence_qvel, which a
    # launch can stay under.  Checked in judged rollouts; ContactAdapt's training env does not.
    divergence_object_speed_m_s: float = Field(default=25.0, gt=0, le=1e6)
    # An object whose position is below this has left the table (top at z = 0, 0.05 m thick):
    # the rollout ends there and the judge counts a drop, so a falling object adds no metres to Ep.
    fallen_below_z_m: float = Field(default=-0.05, ge=-10, le=0)
    # An object outside the table's footprint (``table_half_size_m``) and farther than this from
    # the wrist mount has left the table too: thrown, with nothing under it.  One metre is well
    # beyond the reach of the three hands (wrist mount to the farthest hand geom 0.18-0.24 m)
    # plus the length of the longest GRAB object (a frying pan held by its handle), so a
    # carried object, which may go past the edge, is never taken for one.
    out_of_reach_m: float = Field(default=1.0, gt=0, le=10)

    def over_table(self, x_m: float, y_m: float) -> bool:
        """Whether a world point's (x, y) lies within the table's footprint: ``table_half_size_m``
        about the origin, where :func:`build_scene` centres the table."""
        hx, hy = self.table_half_size_m
        return abs(x_m) <= hx and abs(y_m) <= hy

    @model_validator(mode="after")
    def _solref_resolvable(self) -> "SimSettings":
        # MuJoCo silently raises a time constant below two timesteps to that (its "refsafe");
        # say so instead of simulating something else than asked.
        if self.contact_solref is not None and self.contact_solref[0] < 2 * self.timestep:
            raise ValueError(
                f"sim.contact_solref time constant {self.contact_solref[0]:g} s is below two "
                f"timesteps ({2 * self.timestep:g} s), which MuJoCo cannot resolve; use at "
                f"least {2 * self.timestep:g} or a smaller sim.timestep"
            )
        return self


@dataclass
class Scene:
    model: mujoco.MjModel
    hand: HandSpec
    object_body: int
    object_qpos_adr: int
    object_dof_adr: int
    table_geom: int
    hand_joint_ids: list[int]
    hand_qpos_adr: np.ndarray
    hand_dof_adr: np.ndarray
    hand_actuator_ids: list[int]
    wrist_body: int  # the wrist mount's body, which every hand hangs from (no default: -1 would read the last body)
    object_geoms: set[int] = field(default_factory=set)
    hand_geoms: set[int] = field(default_factory=set)
    tip_site_ids: list[int] = field(default_factory=list)
    tip_body_geoms: list[set[int]] = field(default_factory=list)

    @property
    def joint_names(self) -> list[str]:
        return [self.model.joint(j).name for j in self.hand_joint_ids]

    @property
    def actuator_names(self) -> list[str]:
        return [self.model.actuator(a).name for a in self.hand_actuator_ids]


def _look_at_quat(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    forward = target - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    rot = np.stack([right, up, -forward], axis=1)  # camera looks along -z
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rot.flatten())
    return quat


def add_object_body(
    spec: mujoco.MjSpec,
    geometry: ObjectGeometry,
    object_settings: ObjectSettings,
    pos_world: np.ndarray,
    quat_wxyz: np.ndarray,
) -> mujoco.MjsBody:
    """The object as a free body in ``spec``'s world: the visual mesh shown but massless and
    without collision, the collision hulls carrying the density (so the body's mass and inertia
    are what MuJoCo compiles from the hulls), friction and condim."""
    body = spec.worldbody.add_body(name=OBJECT_BODY, pos=list(pos_world), quat=list(quat_wxyz))
    body.add_freejoint(name=OBJECT_JOINT)
    spec.add_mesh(name="object_visual", file=str(geometry.visual_mesh))
    body.add_geom(
        name="object_visual",
        type=mujoco.mjtGeom.mjGEOM_MESH,
        meshname="object_visual",
        contype=0,
        conaffinity=0,
        group=1,
        density=0.0,
        rgba=[0.2, 0.45, 0.8, 1.0],
    )
    for i, hull in enumerate(geometry.collision_meshes):
        spec.add_mesh(name=f"object_hull{i}", file=str(hull))
        body.add_geom(
            name=f"object_hull{i}",
            type=mujoco.mjtGeom.mjGEOM_MESH,
            meshname=f"object_hull{i}",
            density=object_settings.density,
            friction=list(object_settings.friction),
            condim=object_settings.condim,
            group=3,
            rgba=[0.3, 0.4, 0.5, 0.3],
        )
    return body


def object_mass_kg(geometry: ObjectGeometry, object_settings: ObjectSettings) -> float:
    """The mass the scene's object body compiles to (kg), from a spec holding only the object."""
    spec = mujoco.MjSpec()
    add_object_body(spec, geometry, object_settings, np.zeros(3), np.array([1.0, 0, 0, 0]))
    model = spec.compile()
    return float(model.body_mass[model.body(OBJECT_BODY).id])


def build_scene(
    hand: HandSpec,
    geometry: ObjectGeometry,
    object_settings: ObjectSettings,
    sim: SimSettings,
    object_start_pos: np.ndarray,
    object_start_quat: np.ndarray,
) -> Scene:
    spec = hand.build_spec()
    spec.option.timestep = sim.timestep
    spec.option.cone = (
        mujoco.mjtCone.mjCONE_ELLIPTIC
        if sim.cone == "elliptic"
        else mujoco.mjtCone.mjCONE_PYRAMIDAL
    )
    spec.option.impratio = sim.impratio
    spec.option.iterations = sim.iterations
    spec.option.noslip_iterations = sim.noslip_iterations
    spec.visual.global_.offwidth = max(640, sim.image_width)
    spec.visual.global_.offheight = max(480, sim.image_height)
    spec.visual.quality.shadowsize = 0
    world = spec.worldbody
    spec.add_texture(
        name="grid",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        rgb1=[0.55, 0.5, 0.45],
        rgb2=[0.5, 0.45, 0.4],
        width=256,
        height=256,
    )
    spec.add_material(name="table_mat", textures=["", "grid"], texrepeat=[8, 8])
    hx, hy = sim.table_half_size_m
    world.add_geom(
        name=TABLE_GEOM,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[hx, hy, 0.025],
        pos=[0, 0, -0.025],
        material="table_mat",
        friction=[1.0, 0.005, 0.0001],
        group=0,
    )
    world.add_light(
        name="key",
        pos=[0.5, -0.5, 2.0],
        dir=[-0.2, 0.2, -1.0],
        diffuse=[0.8, 0.8, 0.8],
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        castshadow=False,
    )
    target = np.asarray(object_start_pos, float) + np.array([0.0, 0.0, 0.18])
    eye = target + np.asarray(sim.camera_offset_m)
    world.add_camera(
        name=sim.camera_name,
        pos=eye.tolist(),
        quat=_look_at_quat(eye, target).tolist(),
        fovy=sim.camera_fovy_deg,
    )
    cam_pos, cam_xyaxes = hand.wrist_camera_in_mount
    x_axis, y_axis = cam_xyaxes[:3], cam_xyaxes[3:]
    cam_quat = np.zeros(4)
    mujoco.mju_mat2Quat(
        cam_quat, np.stack([x_axis, y_axis, np.cross(x_axis, y_axis)], axis=1).flatten()
    )
    spec.body(MOUNT_BODY).add_camera(
        name=WRIST_CAMERA, pos=cam_pos.tolist(), quat=cam_quat.tolist(), fovy=80.0
    )
    add_object_body(spec, geometry, object_settings, object_start_pos, object_start_quat)
    model = spec.compile()
    hand.finalize_model(model)
    if sim.contact_solref is not None:
        model.geom_solref[:] = sim.contact_solref
    if object_settings.lower_com_m:
        model.body_ipos[model.body(OBJECT_BODY).id, 2] -= object_settings.lower_com_m
    return _index(model, hand)


def _index(model: mujoco.MjModel, hand: HandSpec) -> Scene:
    obj = model.body(OBJECT_BODY).id
    free = model.joint(OBJECT_JOINT).id
    hand_joints = [j for j in range(model.njnt) if j != free]
    hand_acts = list(range(model.nu))
    object_geoms = {
        g for g in range(model.ngeom) if model.geom_bodyid[g] == obj and model.geom_contype[g]
    }
    table = model.geom(TABLE_GEOM).id
    hand_geoms = {
        g for g in range(model.ngeom) if model.geom_bodyid[g] != 0 and model.geom_bodyid[g] != obj
    }
    tip_sites = [model.site(hand.tip_site(f)).id for f in hand.mapped_fingers]
    tip_geoms = []
    for s in tip_sites:
        b = model.site_bodyid[s]
        # the fingertip link plus any jointless child bodies welded to it (e.g. Allegro *_tip)
        bodies = {b} | {
            c
            for c in range(model.nbody)
            if model.body_parentid[c] == b and model.body_jntnum[c] == 0
        }
        if model.body_jntnum[b] == 0:
            bodies.add(int(model.body_parentid[b]))
        tip_geoms.append({g for g in range(model.ngeom) if model.geom_bodyid[g] in bodies})
    return Scene(
        model=model,
        hand=hand,
        object_body=obj,
        object_qpos_adr=int(model.jnt_qposadr[free]),
        object_dof_adr=int(model.jnt_dofadr[free]),
        table_geom=table,
        hand_joint_ids=hand_joints,
        hand_qpos_adr=np.array([model.jnt_qposadr[j] for j in hand_joints]),
        hand_dof_adr=np.array([model.jnt_dofadr[j] for j in hand_joints]),
        hand_actuator_ids=hand_acts,
        wrist_body=int(model.body(MOUNT_BODY).id),
        object_geoms=object_geoms,
        hand_geoms=hand_geoms,
        tip_site_ids=tip_sites,
        tip_body_geoms=tip_geoms,
    )
