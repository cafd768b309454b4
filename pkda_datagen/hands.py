"""Robot hands described by ``hands/<name>.yaml``, mounted on a 6-DoF floating wrist.

A hand is data, not code: the YAML says where the MJCF comes from, which body is
the hand's root, how the 6 wrist joints are named and actuated, which point on
which body is the fingertip of each human finger, which points form the palm
plane (paper A.1: wrist, index MCP and ring MCP), which human fingers the hand
leaves out, and the finger actuator gains.  :func:`load_hand` validates the
YAML and resolves every name against the compiled model, so a typo fails when
the hand is built, with the list of valid names, not deep inside a rollout.

Example::

    from pkda_datagen.hands import load_hand
    hand = load_hand("adroit")
    model = hand.compile()          # floating hand alone, no table, no object
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import mujoco
import numpy as np
import yaml
from pydantic import ValidationError

from pkda_datagen.demo import FINGER_NAMES
from pkda_datagen.errors import HandError
from pkda_datagen.hand_config import (
    HandConfig,
    resolve_hand_path,
    resolve_model_file,
    suggest,
)

MOUNT_BODY = "wrist_mount"
# Columns radial, distal, normal (palm.py) of the palm frame at mount zero with ``mount.align_palm``:
# radial +x, distal +z, normal -y, Adroit's own orientation on its mount (within 5 degrees).  The
# mount's hinges form intrinsic XYZ Euler angles, singular at ry = +-90 deg; from this orientation
# the palm poses of the 40 TCDM demonstrations keep |cos ry| >= 0.26 (Adroit, measured), while
# Allegro's and LEAP's native orientation (distal +x, normal +z) brought 18 of the 40 within
# |cos ry| < 0.2, where 5 (Allegro) and 4 (LEAP) of the retarget-only replays diverged.
PALM_FRAME_AT_MOUNT_ZERO = np.array(
    [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]
)  # rows x, y, z
_SIZE_FIELDS = (
    "njmax",
    "nconmax",
    "nuser_body",
    "nuser_jnt",
    "nuser_site",
    "nuser_tendon",
    "nuser_actuator",
    "nuser_sensor",
    "nuser_geom",
    "nuser_cam",
)


def _absolute_asset_paths(spec: mujoco.MjSpec, xml_path: Path) -> None:
    """Make mesh/texture/hfield file names absolute so they survive attach()."""
    base = xml_path.parent
    meshdir = base / (spec.meshdir or "")
    texdir = base / (spec.texturedir or "")
    for mesh in spec.meshes:
        if mesh.file and not os.path.isabs(mesh.file):
            mesh.file = str((meshdir / mesh.file).resolve())
    for tex in spec.textures:
        if tex.file and not os.path.isabs(tex.file):
            tex.file = str((texdir / tex.file).resolve())
    for hf in spec.hfields:
        if hf.file and not os.path.isabs(hf.file):
            hf.file = str((base / hf.file).resolve())


@dataclass(frozen=True)
class HandSpec:
    """A validated hand: its YAML config plus where its MJCF lives.

    ``mapped_fingers`` lists the human fingers the hand reproduces, in the
    canonical order; ``tip_site(finger)`` is the name of the site placed at that
    fingertip in the built model (``hand/<site>`` or ``pkda_tip_<finger>``).
    """

    config: HandConfig
    yaml_path: Path
    model_file: Path

    @property
    def name(self) -> str:
        return self.config.name

    @property
    def mapped_fingers(self) -> list[str]:
        return [f for f in FINGER_NAMES if f in self.config.fingertips]

    @property
    def mount_joints(self) -> list[str]:
        return list(self.config.mount.joint_names)

    @staticmethod
    def prefixed(name: str) -> str:
        return f"hand/{name}"

    def tip_site(self, finger: str) -> str:
        point = self.config.fingertips[finger]
        return self.prefixed(point.site) if point.site else f"pkda_tip_{finger}"

    def palm_site(self, which: str) -> str:
        point = getattr(self.config.palm, which)
        return self.prefixed(point.site) if point.site else f"pkda_palm_{which}"

    def tip_body(self, finger: str, model: mujoco.MjModel) -> int:
        """Body id of the link carrying the fingertip (the distal phalanx)."""
        return int(model.site_bodyid[model.site(self.tip_site(finger)).id])

    # --- building ---------------------------------------------------------------------------
    def _child_spec(self) -> mujoco.MjSpec:
        child = mujoco.MjSpec.from_file(str(self.model_file))
        _absolute_asset_paths(child, self.model_file)
        return child

    def build_spec(self, parent: mujoco.MjSpec | None = None) -> mujoco.MjSpec:
        """Attach the hand to a 6-DoF floating wrist in ``parent`` (a new spec if None)."""
        cfg = self.config
        child = self._child_spec()
        root = child.body(cfg.model.root_body)
        if root is None:
            names = [b.name for b in child.bodies if b.name]
            raise HandError(
                f"{self.yaml_path}: model.root_body {cfg.model.root_body!r} not in {self.model_file.name}."
                + suggest(cfg.model.root_body, names)
            )
        for drop in cfg.model.drop_bodies:
            body = child.body(drop)
            if body is None:
                raise HandError(f"{self.yaml_path}: model.drop_bodies names unknown body {drop!r}")
            child.delete(body)
        if parent is None:
            parent = mujoco.MjSpec()
            parent.compiler.degree = False
            for f in (
                "timestep",
                "integrator",
                "cone",
                "impratio",
                "iterations",
                "ls_iterations",
                "noslip_iterations",
                "solver",
                "tolerance",
                "jacobian",
            ):
                setattr(parent.option, f, getattr(child.option, f))
            parent.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        for f in _SIZE_FIELDS:  # attach() keeps the parent's <size>; take the child's
            setattr(parent, f, max(getattr(parent, f), getattr(child, f)))
        self._check_points(child)
        mount = parent.worldbody.add_body(name=MOUNT_BODY, pos=[0, 0, 0])
        mount.add_geom(
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[0.005, 0, 0],
            mass=1e-3,
            contype=0,
            conaffinity=0,
            group=3,
        )
        t_range = cfg.mount.translation_range_m
        axes = ((1, 0, 0), (0, 1, 0), (0, 0, 1))
        for i, joint_name in enumerate(cfg.mount.joint_names):
            slide = i < 3
            mount.add_joint(
                name=joint_name,
                type=mujoco.mjtJoint.mjJNT_SLIDE if slide else mujoco.mjtJoint.mjJNT_HINGE,
                axis=axes[i % 3],
                range=[-t_range, t_range] if slide else [-2 * np.pi, 2 * np.pi],
                limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                armature=0.0 if slide else cfg.mount.armature_rotation,
            )
        frame = mount.add_frame()
        hand_root = frame.attach_body(root, "hand/", "")
        hand_root.pos = [0, 0, 0]
        for i, joint_name in enumerate(cfg.mount.joint_names):
            act = parent.add_actuator(
                name=f"act_{joint_name}", target=joint_name, trntype=mujoco.mjtTrn.mjTRN_JOINT
            )
            kp = cfg.mount.kp_translation if i < 3 else cfg.mount.kp_rotation
            act.set_to_position(kp=kp, dampratio=cfg.mount.damping_ratio)
            act.ctrlrange = [-t_range, t_range] if i < 3 else [-2 * np.pi, 2 * np.pi]
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        for finger, point in cfg.fingertips.items():
            if point.body:
                parent.body(self.prefixed(point.body)).add_site(
                    name=f"pkda_tip_{finger}", pos=list(point.pos), size=[0.004, 0, 0], group=4
                )
        for which in ("wrist", "index_mcp", "ring_mcp"):
            point = getattr(cfg.palm, which)
            if point.body:
                parent.body(self.prefixed(point.body)).add_site(
                    name=f"pkda_palm_{which}", pos=list(point.pos), size=[0.003, 0, 0], group=4
                )
        if cfg.gravity_compensation:
            for body in parent.bodies:
                if body.name.startswith("hand/"):
                    body.gravcomp = 1.0
        if cfg.friction is not None:
            for geom in parent.geoms:
                if geom.name.startswith("hand/") or (
                    geom.parent and geom.parent.name.startswith("hand/")
                ):
                    geom.friction = list(cfg.friction)
        self._apply_finger_actuation(parent)
        if not cfg.self_collision:
            hand_bodies = [b.name for b in parent.bodies if b.name.startswith("hand/")]
            for i, first in enumerate(hand_bodies):
                for second in hand_bodies[i + 1 :]:
                    parent.add_exclude(bodyname1=first, bodyname2=second)
            for pair in list(parent.pairs):  # explicit <pair>s ignore excludes (Adroit lists 19)
                if pair.geomname1.startswith("hand/") and pair.geomname2.startswith("hand/"):
                    parent.delete(pair)
        if cfg.mount.align_palm:
            self._align_palm(parent, hand_root)
        return parent

    def _align_palm(self, spec: mujoco.MjSpec, hand_root) -> None:
        """Turn the hand root about the mount origin so the palm frame at mount zero is
        :data:`PALM_FRAME_AT_MOUNT_ZERO` (``mount.align_palm``)."""
        from pkda_datagen.palm import palm_frame

        model = spec.compile()
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        points = [data.site(self.palm_site(w)).xpos for w in ("wrist", "index_mcp", "ring_mcp")]
        frame = palm_frame(*points)
        turn = PALM_FRAME_AT_MOUNT_ZERO @ frame.T
        quat_turn, quat = np.zeros(4), np.zeros(4)
        mujoco.mju_mat2Quat(quat_turn, turn.flatten())
        mujoco.mju_mulQuat(quat, quat_turn, np.asarray(hand_root.quat, float))
        hand_root.quat = quat.tolist()

    def _check_points(self, child: mujoco.MjSpec) -> None:
        bodies = [b.name for b in child.bodies if b.name]
        sites = [s.name for s in child.sites if s.name]
        points = {f"fingertips.{k}": v for k, v in self.config.fingertips.items()}
        points.update(
            {f"palm.{k}": getattr(self.config.palm, k) for k in ("wrist", "index_mcp", "ring_mcp")}
        )
        for key, point in points.items():
            if point.body and point.body not in bodies:
                raise HandError(
                    f"{self.yaml_path}: {key}.body {point.body!r} is not a body of "
                    f"{self.model_file.name}." + suggest(point.body, bodies)
                )
            if point.site and point.site not in sites:
                raise HandError(
                    f"{self.yaml_path}: {key}.site {point.site!r} is not a site of "
                    f"{self.model_file.name}." + suggest(point.site, sites)
                )

    def _apply_finger_actuation(self, spec: mujoco.MjSpec) -> None:
        fa = self.config.finger_actuation
        if fa.kp is None and fa.forcerange is None:
            return
        mount_acts = {f"act_{n}" for n in self.config.mount.joint_names}
        for act in spec.actuators:
            if act.name in mount_acts:
                continue
            if fa.kp is not None:
                act.gainprm[0] = fa.kp
                act.biasprm[1] = -fa.kp
                act.biasprm[2] = 0.0
            if fa.forcerange is not None:
                act.forcerange = [-fa.forcerange, fa.forcerange]
                act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE

    def finger_servo_ids(self, model: mujoco.MjModel) -> list[int]:
        """Actuator ids of the finger servos: every actuator on a joint that is not a mount joint."""
        mount_acts = {f"act_{n}" for n in self.config.mount.joint_names}
        return [
            a
            for a in range(model.nu)
            if model.actuator(a).name not in mount_acts
            and model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT
        ]

    def finalize_model(self, model: mujoco.MjModel) -> None:
        """Post-compile tweaks that need the compiled inertia (finger servo damping)."""
        fa = self.config.finger_actuation
        if fa.damping_ratio is None:
            return
        for a in self.finger_servo_ids(model):
            dof = model.jnt_dofadr[model.actuator_trnid[a, 0]]
            inertia = 1.0 / max(model.dof_invweight0[dof], 1e-12)  # effective inertia at qpos0
            kp = model.actuator_gainprm[a, 0]
            model.actuator_biasprm[a, 2] = -2.0 * fa.damping_ratio * np.sqrt(kp * inertia)

    def compile(self) -> mujoco.MjModel:
        model = self.build_spec().compile()
        self.finalize_model(model)
        return model

    @cached_property
    def wrist_camera_in_mount(self) -> tuple[np.ndarray, np.ndarray]:
        """Position and ``xyaxes`` (camera x and y axes) of the wrist camera in the mount body's frame.

        ``wrist_camera`` in the YAML (``pos`` and ``lookat``, mount frame) when given; otherwise
        derived from the palm points at mount zero, so every hand gets one without tuning: on the
        palmar side of the wrist (0.6 palm lengths off the palm, 0.2 behind the wrist), looking at
        a point 1.2 palm lengths along the palm and 0.4 off it (where a grasped object sits), with
        the image's up pointing away from the palm.
        """
        from pkda_datagen.palm import palm_frame

        model = self.compile()
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        mount = model.body(MOUNT_BODY).id
        to_mount = data.xmat[mount].reshape(3, 3).T
        wrist, index_mcp, ring_mcp = (
            to_mount @ (data.site(self.palm_site(w)).xpos - data.xpos[mount])
            for w in ("wrist", "index_mcp", "ring_mcp")
        )
        frame = palm_frame(wrist, index_mcp, ring_mcp)
        distal, normal = frame[:, 1], frame[:, 2]
        length = float(np.linalg.norm(0.5 * (index_mcp + ring_mcp) - wrist))
        cfg = self.config.wrist_camera
        if cfg is not None:
            pos, lookat = np.asarray(cfg.pos, float), np.asarray(cfg.lookat, float)
        else:
            pos = wrist + length * (0.6 * normal - 0.2 * distal)
            lookat = wrist + length * (1.2 * distal + 0.4 * normal)
        forward = lookat - pos
        forward /= np.linalg.norm(forward)
        up = normal - (normal @ forward) * forward
        up /= np.linalg.norm(up)
        right = np.cross(forward, up)  # MuJoCo cameras look along -z: x = right, y = up
        return pos, np.concatenate([right, up])

    @cached_property
    def hand_joint_names(self) -> list[str]:
        """Joint names of the floating hand model, mount joints first (model order)."""
        model = self.build_spec().compile()
        return [model.joint(j).name for j in range(model.njnt)]


def load_hand(name_or_path: str) -> HandSpec:
    """Load and validate ``hands/<name>.yaml`` (or a YAML path); resolve its model file."""
    path = resolve_hand_path(name_or_path)
    try:
        raw = yaml.safe_load(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise HandError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from exc
    except yaml.YAMLError as exc:
        raise HandError(f"{path}: not valid YAML: {exc}") from exc
    try:
        config = HandConfig.model_validate(raw)
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e['loc']) or '(top)'}: {e['msg']}" for e in exc.errors()
        )
        raise HandError(f"{path}: {problems}") from exc
    model_file = resolve_model_file(config.model, path)
    hand = HandSpec(config=config, yaml_path=path, model_file=model_file)
    try:
        hand.compile()  # resolves every name now, not inside a rollout
    except (
        ValueError,
        KeyError,
        IndexError,
        TypeError,
    ) as exc:  # MuJoCo's spec/compiler errors, bad lookups
        raise HandError(
            f"{path}: MuJoCo could not build the hand from this description: {exc}"
        ) from exc
    return hand
