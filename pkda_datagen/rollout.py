"""Run a control sequence in the scene with physics and record the Episode.

The hand starts at the first sample of the fitted joint trajectory, the object
at the demonstration's first pose.  At each control step the state is recorded,
then the absolute actuator targets are applied for ``1 / (rate * timestep)``
physics steps.  A NaN state, a MuJoCo instability warning or a joint velocity
above ``sim.divergence_qvel`` stops the rollout and marks it ``diverged``; what
was recorded up to then is kept (padded with the last valid state).
"""

from __future__ import annotations

import mujoco
import numpy as np

from pkda_datagen.demo import FINGER_NAMES, Demonstration
from scipy.spatial.transform import Rotation, Slerp
from pkda_datagen.records import Episode
from pkda_datagen.scene import Scene, SimSettings


def _renderer(scene: Scene, sim: SimSettings) -> mujoco.Renderer:
    scene.model.vis.quality.offsamples = 0
    renderer = mujoco.Renderer(scene.model, sim.image_height, sim.image_width)
    return renderer


def _render(renderer: mujoco.Renderer, data: mujoco.MjData, camera: str) -> np.ndarray:
    renderer.update_scene(data, camera=camera)
    for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
                 mujoco.mjtRndFlag.mjRND_SKYBOX):
        renderer.scene.flags[flag] = 0
    return renderer.render().copy()


def reference_at(demo: Demonstration, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Demonstration object pose and fingertips interpolated at ``times`` (clamped to its span).

    Positions linearly, orientations by slerp (quaternions wxyz).
    """
    t_demo = np.arange(demo.num_frames) / demo.fps
    times_c = np.clip(times, 0.0, t_demo[-1])
    pos = np.stack([np.interp(times_c, t_demo, demo.object_pos_world[:, c]) for c in range(3)], axis=-1)
    slerp = Slerp(t_demo, Rotation.from_quat(demo.object_quat_wxyz[:, [1, 2, 3, 0]]))
    quat = slerp(times_c).as_quat()[:, [3, 0, 1, 2]]
    quat *= np.sign(quat[:, :1] + 1e-12)
    tips = np.stack([
        np.stack([np.interp(times, t_demo, demo.fingertips_world[:, f, c]) for c in range(3)], axis=-1)
        for f in range(5)
    ], axis=1)
    return pos, quat, tips


def run_episode(scene: Scene, demo: Demonstration, ctrl: np.ndarray, q_start: np.ndarray,
                qd_start: np.ndarray, control_rate_hz: float, sim: SimSettings,
                render: bool = True, hand_joint_names: list[str] | None = None) -> Episode:
    """Roll ``ctrl (S, nu)`` out from hand state ``q_start`` (ordered like ``hand_joint_names``)."""
    model = scene.model
    data = mujoco.MjData(model)
    names = hand_joint_names or scene.joint_names
    for value, vel, name in zip(q_start, qd_start, names):
        j = model.joint(name).id
        data.qpos[model.jnt_qposadr[j]] = value
        data.qvel[model.jnt_dofadr[j]] = vel
    oq = scene.object_qpos_adr
    data.qpos[oq:oq + 3] = demo.object_pos_world[0]
    data.qpos[oq + 3:oq + 7] = demo.object_quat_wxyz[0]
    data.ctrl[:] = ctrl[0]
    mujoco.mj_forward(model, data)

    S = ctrl.shape[0]
    substeps = max(1, int(round(1.0 / (control_rate_hz * model.opt.timestep))))
    times = np.arange(S) / control_rate_hz
    ref_pos, ref_quat, human_tips = reference_at(demo, times)
    finger_idx = [FINGER_NAMES.index(f) for f in scene.hand.mapped_fingers]
    K = len(finger_idx)
    D = len(scene.hand_joint_ids)
    rec = {
        "qpos": np.zeros((S, D)), "qvel": np.zeros((S, D)), "ctrl": np.zeros((S, model.nu)),
        "obj_pos": np.zeros((S, 3)), "obj_quat": np.zeros((S, 4)), "tips": np.zeros((S, K, 3)),
        "tip_contact": np.zeros((S, K), bool), "hand_obj": np.zeros(S, bool), "obj_table": np.zeros(S, bool),
        "sim_qpos": np.zeros((S, model.nq)),
    }
    contact_points: list[np.ndarray] = []
    images: list[np.ndarray] = []
    renderer = _renderer(scene, sim) if render else None
    diverged = False
    last = 0
    try:
        for s in range(S):
            _record(scene, data, rec, s)
            contact_points.append(_hand_object_contacts(scene, data, rec, s))
            if renderer is not None:
                images.append(_render(renderer, data, sim.camera_name))
            last = s
            data.ctrl[:] = ctrl[s]
            for _ in range(substeps):
                mujoco.mj_step(model, data)
            if (not np.all(np.isfinite(data.qpos)) or np.abs(data.qvel).max() > sim.divergence_qvel
                    or data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > 0):
                diverged = True
                break
    finally:
        if renderer is not None:
            renderer.close()
    if diverged and last < S - 1:
        for key, arr in rec.items():
            arr[last + 1:] = arr[last]
        contact_points += [contact_points[-1]] * (S - len(contact_points))
        if images:
            images += [images[-1]] * (S - len(images))
    return Episode(
        control_rate_hz=control_rate_hz, time_s=times, joint_names=scene.joint_names,
        qpos=rec["qpos"], qvel=rec["qvel"], actuator_names=scene.actuator_names, ctrl=ctrl.copy(),
        object_pos_world=rec["obj_pos"], object_quat_wxyz=rec["obj_quat"],
        ref_object_pos_world=ref_pos, ref_object_quat_wxyz=ref_quat,
        finger_names=list(scene.hand.mapped_fingers), fingertips_world=rec["tips"],
        human_fingertips_world=human_tips[:, finger_idx], fingertip_contact=rec["tip_contact"],
        hand_object_contact=rec["hand_obj"], object_table_contact=rec["obj_table"], sim_qpos=rec["sim_qpos"],
        contact_points_world=contact_points,
        images={sim.camera_name: np.stack(images)} if images else {}, diverged=diverged,
    )


def _record(scene: Scene, data: mujoco.MjData, rec: dict, s: int) -> None:
    rec["qpos"][s] = data.qpos[scene.hand_qpos_adr]
    rec["qvel"][s] = data.qvel[scene.hand_dof_adr]
    oq = scene.object_qpos_adr
    rec["obj_pos"][s] = data.qpos[oq:oq + 3]
    rec["obj_quat"][s] = data.qpos[oq + 3:oq + 7]
    rec["tips"][s] = data.site_xpos[scene.tip_site_ids]
    rec["sim_qpos"][s] = data.qpos


def _hand_object_contacts(scene: Scene, data: mujoco.MjData, rec: dict, s: int) -> np.ndarray:
    points = []
    n = data.ncon
    geom_pairs = data.contact.geom[:n]
    positions = data.contact.pos[:n]
    for (g1, g2), pos in zip(geom_pairs, positions):
        obj1, obj2 = int(g1) in scene.object_geoms, int(g2) in scene.object_geoms
        if not (obj1 or obj2):
            continue
        other = int(g2) if obj1 else int(g1)
        if other == scene.table_geom:
            rec["obj_table"][s] = True
        elif other in scene.hand_geoms:
            rec["hand_obj"][s] = True
            points.append(pos.copy())
            for k, geoms in enumerate(scene.tip_body_geoms):
                if other in geoms:
                    rec["tip_contact"][s, k] = True
    return np.array(points).reshape(-1, 3)
