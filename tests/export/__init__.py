"""Tests of pkda_datagen.export, plus the synthetic scene they share.

:func:`make_model` builds a small MuJoCo scene from an XML string (a floor
plane, a three-link "hand" on slide/hinge joints, a free object body with a
mesh geom, a visual-only palm box next to a group-0 collision box and a
group-3 one); :func:`make_episode` a
deterministic Episode whose ``sim_qpos`` is consistent with that model;
:func:`make_verdict` a Verdict.
"""

from __future__ import annotations

import mujoco
import numpy as np

from pkda_datagen.records import Episode, Verdict

SCENE_XML = """
<mujoco model="export_test">
  <asset>
    <mesh name="wedge" vertex="0 0 0  0.06 0 0  0 0.05 0  0 0 0.04  0.06 0.05 0.04"/>
    <material name="red" rgba="0.8 0.1 0.1 1"/>
  </asset>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 0.05" rgba="0.7 0.7 0.7 1"/>
    <body name="palm" pos="0 0 0.2">
      <joint name="wrist_x" type="slide" axis="1 0 0"/>
      <joint name="wrist_z" type="slide" axis="0 0 1"/>
      <joint name="wrist_yaw" type="hinge" axis="0 0 1"/>
      <geom name="palm_box" type="box" size="0.04 0.05 0.01" rgba="0.2 0.4 0.9 1"
            contype="0" conaffinity="0" group="1"/>
      <geom name="palm_collision" type="box" size="0.045 0.055 0.015"/>
      <geom name="palm_hidden" type="box" size="0.045 0.055 0.015" group="3"/>
      <body name="finger" pos="0.04 0 0">
        <joint name="finger_flex" type="hinge" axis="0 1 0"/>
        <geom name="finger_capsule" type="capsule" fromto="0 0 0 0.04 0 0" size="0.008" material="red"/>
        <body name="fingertip" pos="0.045 0 0">
          <joint name="tip_flex" type="hinge" axis="0 1 0"/>
          <geom name="tip_cylinder" type="cylinder" size="0.007 0.01" euler="0 90 0"/>
          <geom name="tip_sphere" type="sphere" size="0.008" pos="0.012 0 0"/>
        </body>
      </body>
    </body>
    <body name="object" pos="0.1 0 0.03">
      <freejoint name="object_free"/>
      <geom name="object_mesh" type="mesh" mesh="wedge" rgba="0.1 0.8 0.2 1"/>
      <geom name="object_ellipsoid" type="ellipsoid" size="0.01 0.02 0.015" pos="0 0 0.05"/>
    </body>
  </worldbody>
  <actuator>
    <position name="act_wrist_x" joint="wrist_x"/>
    <position name="act_wrist_z" joint="wrist_z"/>
    <position name="act_wrist_yaw" joint="wrist_yaw"/>
    <position name="act_finger" joint="finger_flex"/>
    <position name="act_tip" joint="tip_flex"/>
  </actuator>
</mujoco>
"""

HAND_JOINTS = ["wrist_x", "wrist_z", "wrist_yaw", "finger_flex", "tip_flex"]
ACTUATORS = ["act_wrist_x", "act_wrist_z", "act_wrist_yaw", "act_finger", "act_tip"]
FINGERS = ["thumb", "index"]


def make_model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(SCENE_XML)


def _quat_z(angle: np.ndarray) -> np.ndarray:
    return np.stack(
        [np.cos(angle / 2), np.zeros_like(angle), np.zeros_like(angle), np.sin(angle / 2)], axis=1
    )


def make_episode(
    num_steps: int = 40,
    fps: float = 20.0,
    seed: int = 0,
    image_shape: tuple[int, int, int] | None = (32, 32, 3),
    camera: str = "front",
    joint_order: list[str] | None = None,
) -> Episode:
    """A deterministic Episode consistent with :func:`make_model`.

    ``joint_order`` permutes the Episode's joint (and actuator) columns so
    tests can check that exporters map joints by name.
    """
    model = make_model()
    rng = np.random.default_rng(seed)
    S = num_steps
    t = np.arange(S) / fps
    qhand = 0.1 * np.sin(
        t[:, None] * (1.0 + np.arange(5))[None, :] + seed
    ) + 0.01 * rng.standard_normal((S, 5))
    ctrl = qhand + 0.005 * rng.standard_normal((S, 5))
    obj_pos = np.column_stack([0.1 + 0.02 * t, 0.01 * np.sin(t), 0.03 + 0.05 * t])
    obj_quat = _quat_z(0.3 * t)
    ref_pos = obj_pos + 0.005 * rng.standard_normal((S, 3))
    ref_quat = _quat_z(0.3 * t + 0.05)

    sim_qpos = np.zeros((S, model.nq))
    data = mujoco.MjData(model)
    tips_robot = np.zeros((S, len(FINGERS), 3))
    for name, col in zip(HAND_JOINTS, range(5)):
        adr = model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)]
        sim_qpos[:, adr] = qhand[:, col]
    free = model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "object_free")]
    sim_qpos[:, free : free + 3] = obj_pos
    sim_qpos[:, free + 3 : free + 7] = obj_quat
    palm = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "palm")
    tip = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "fingertip")
    for s in range(S):
        data.qpos[:] = sim_qpos[s]
        mujoco.mj_kinematics(model, data)
        tips_robot[s, 0] = data.xpos[palm]
        tips_robot[s, 1] = data.xpos[tip]
    tips_human = tips_robot + 0.004 * rng.standard_normal(tips_robot.shape)
    contacts = [obj_pos[s] + 0.01 * rng.standard_normal((s % 3, 3)) for s in range(S)]

    names = list(HAND_JOINTS)
    acts = list(ACTUATORS)
    if joint_order is not None:
        perm = [HAND_JOINTS.index(n) for n in joint_order]
        names = [HAND_JOINTS[i] for i in perm]
        acts = [ACTUATORS[i] for i in perm]
        qhand_out, ctrl_out = qhand[:, perm], ctrl[:, perm]
    else:
        qhand_out, ctrl_out = qhand, ctrl

    images = {}
    if image_shape is not None:
        H, W, _ = image_shape
        yy, xx = np.mgrid[0:H, 0:W]
        frames = np.zeros((S, H, W, 3), dtype=np.uint8)
        for s in range(S):
            frames[s, ..., 0] = xx * 255 // max(W - 1, 1)
            frames[s, ..., 1] = yy * 255 // max(H - 1, 1)
            frames[s, ..., 2] = (s * 5 + 40 * seed) % 256
        images[camera] = frames

    return Episode(
        control_rate_hz=fps,
        time_s=t,
        joint_names=names,
        qpos=qhand_out,
        qvel=np.gradient(qhand_out, axis=0) * fps,
        actuator_names=acts,
        ctrl=ctrl_out,
        object_pos_world=obj_pos,
        object_quat_wxyz=obj_quat,
        ref_object_pos_world=ref_pos,
        ref_object_quat_wxyz=ref_quat,
        finger_names=list(FINGERS),
        fingertips_world=tips_robot,
        human_fingertips_world=tips_human,
        fingertip_contact=np.zeros((S, len(FINGERS)), dtype=bool),
        hand_object_contact=np.array([len(c) > 0 for c in contacts]),
        object_table_contact=np.zeros(S, dtype=bool),
        sim_qpos=sim_qpos,
        contact_points_world=contacts,
        images=images,
        wrist_pos_world=tips_robot[:, 0].copy(),
        wrist_quat_wxyz=_quat_z(0.1 * t),
        fingertip_force_n=np.abs(rng.standard_normal((S, len(FINGERS)))),
    )


def make_verdict(tsr_success: bool = True, dtw: float = 0.1) -> Verdict:
    return Verdict(
        sr_grasp=True,
        sr_follow=tsr_success,
        ep_m=0.012,
        er_deg=4.5,
        intentions_human=[0, 1, 3, 2, 0],
        intentions_robot=[0, 1, 3, 3, 2, 0],
        dtw_distance=dtw,
        tsr_success=tsr_success,
        fingertip_error_mm=float("nan"),
        stage_seconds={"propose": 1.5, "adapt": 30.0},
        failure_reasons=[] if tsr_success else ["object slipped during lift"],
    )
