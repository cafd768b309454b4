"""Run a control sequence in the scene with physics and record the Episode.

The hand starts at the first sample of the fitted joint trajectory, the object
at the demonstration's first pose.  At each control step the state is recorded,
then the absolute actuator targets are applied for ``1 / (rate * timestep)``
physics steps.  A NaN state, a MuJoCo instability warning, a joint velocity
above ``sim.divergence_qvel`` or an object faster than
``sim.divergence_object_speed_m_s`` stops the rollout and marks it ``diverged``; an
object that leaves the table, below ``sim.fallen_below_z_m`` (the table top is
z = 0) or outside its footprint ``sim.table_half_size_m`` out of the hand's reach
(``sim.out_of_reach_m``), stops it too.  What was recorded up to then is
kept (padded with the last valid state), and ``Episode.stopped_at_s`` /
``stop_reason`` say when and why.

MuJoCo's own warnings ("Nan, Inf or huge value in QACC ...") are taken from
its C handler (:func:`mujoco.set_mju_user_warning`) when this module is
imported: they no longer reach stdout or a ``MUJOCO_LOG.TXT`` in the working
directory, they go to the ``pkda_datagen.mujoco`` logger (debug level), and the last one
becomes the stop reason of the rollout that raised it.

Reusable pieces (the PKDA pipeline composes them with its own controllers):

- :func:`start_data`: the MjData at the start state;
- :func:`step_control`: one control period, returns whether it diverged;
- :func:`step_and_check`: that, plus the object's own checks (launched, left the table);
- :class:`EpisodeRecorder`: records one step at a time and builds the Episode;
- :func:`run_controlled`: the loop, with a controller ``(step, data) -> ctrl``;
- :func:`run_episode`: :func:`run_controlled` for a fixed control sequence.
"""

from __future__ import annotations

import logging
from typing import Callable

import mujoco
import numpy as np

from pkda_datagen.contacts import grip, object_contacts
from pkda_datagen.demo import FINGER_NAMES, Demonstration
from pkda_datagen.offscreen import OffscreenRenderer, render_frame
from pkda_datagen.poses import interpolate_points, interpolate_pose
from pkda_datagen.records import FELL_OFF_TABLE, Episode
from pkda_datagen.scene import Scene, SimSettings

Controller = Callable[[int, mujoco.MjData], np.ndarray]

_LOG = logging.getLogger("pkda_datagen.mujoco")
_last_warning: list[str] = [""]
_INSTABILITY_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADCTRL,
)


def _on_mujoco_warning(message: str) -> None:
    _last_warning[0] = message
    _LOG.debug("%s", message)  # debug: without logging set up, Python prints warnings to stderr


mujoco.set_mju_user_warning(_on_mujoco_warning)


def _renderer(scene: Scene, sim: SimSettings) -> OffscreenRenderer:
    return OffscreenRenderer(scene.model, sim.image_height, sim.image_width)


def reference_at(
    demo: Demonstration, times: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Demonstration object pose and fingertips interpolated at ``times`` (clamped to its span).

    Positions linearly, orientations by slerp (quaternions wxyz, w >= 0):
    :func:`pkda_datagen.poses.interpolate_pose`.
    """
    t_demo = np.arange(demo.num_frames) / demo.fps
    pos, quat = interpolate_pose(t_demo, demo.object_pos_world, demo.object_quat_wxyz, times)
    quat *= np.sign(quat[:, :1] + 1e-12)
    tips = interpolate_points(t_demo, demo.fingertips_world, times)
    return pos, quat, tips


def substeps_for(scene: Scene, control_rate_hz: float) -> int:
    return max(1, int(round(1.0 / (control_rate_hz * scene.model.opt.timestep))))


def start_data(
    scene: Scene,
    demo: Demonstration,
    q_start: np.ndarray,
    qd_start: np.ndarray,
    ctrl0: np.ndarray,
    hand_joint_names: list[str] | None = None,
) -> mujoco.MjData:
    """MjData with the hand at ``q_start``/``qd_start`` (by joint name) and the object at rest at its first pose."""
    model = scene.model
    data = mujoco.MjData(model)
    names = hand_joint_names or scene.joint_names
    for value, vel, name in zip(q_start, qd_start, names):
        j = model.joint(name).id
        data.qpos[model.jnt_qposadr[j]] = value
        data.qvel[model.jnt_dofadr[j]] = vel
    oq = scene.object_qpos_adr
    data.qpos[oq : oq + 3] = demo.object_pos_world[0]
    data.qpos[oq + 3 : oq + 7] = demo.object_quat_wxyz[0]
    data.ctrl[:] = ctrl0
    mujoco.mj_forward(model, data)
    return data


def divergence(data: mujoco.MjData, sim: SimSettings) -> str | None:
    """Why the simulation in ``data`` has diverged, in words (None: it has not)."""
    if any(data.warning[w].number > 0 for w in _INSTABILITY_WARNINGS):
        return f"simulation diverged (MuJoCo: {_last_warning[0] or 'instability warning'})"
    if not np.all(np.isfinite(data.qpos)):
        return "simulation diverged (non-finite qpos)"
    qvel_max = float(np.abs(data.qvel).max()) if data.qvel.size else 0.0
    if qvel_max > sim.divergence_qvel:
        return f"simulation diverged (joint velocity {qvel_max:.3g} > sim.divergence_qvel {sim.divergence_qvel:g})"
    return None


def step_control(
    model: mujoco.MjModel, data: mujoco.MjData, ctrl: np.ndarray, substeps: int, sim: SimSettings
) -> str | None:
    """Hold ``ctrl`` for one control period; the divergence reason when the simulation diverged, else None.

    A state that did not diverge is left forwarded (``mj_forward``): ``mj_step`` computes positions,
    contacts and sites at the start of its last substep, so without it the contacts a recording,
    the judge and the ContactAdapt env read lagged the state by one substep (mug_drink3's
    retarget-only rollout: 21 of 197 steps with contact flags that were not those of the recorded
    state).  ``mj_forward`` does not change the dynamics (the same warm start, bit for bit).
    """
    data.ctrl[:] = ctrl
    for _ in range(substeps):
        mujoco.mj_step(model, data)
    reason = divergence(data, sim)
    if reason is None:
        mujoco.mj_forward(model, data)
    return reason


def object_launched(scene: Scene, data: mujoco.MjData, sim: SimSettings) -> str | None:
    """The divergence reason when the object moves faster than ``sim.divergence_object_speed_m_s``
    (None: it does not).

    A solver blow-up can launch the object at a speed far below ``sim.divergence_qvel`` yet far
    above anything a hand does (LEAP knife_chop1: 2 m in one 20 ms control step, about 100 m/s,
    with no MuJoCo warning), so the object's own speed has a bound of its own.
    """
    dof = scene.object_dof_adr
    # a free joint's first three dofs: the linear velocity, in the world frame
    speed = float(np.linalg.norm(data.qvel[dof : dof + 3]))
    if speed > sim.divergence_object_speed_m_s:
        return (
            f"simulation diverged (object speed {speed:.3g} m/s > "
            f"sim.divergence_object_speed_m_s {sim.divergence_object_speed_m_s:g})"
        )
    return None


def step_and_check(
    scene: Scene, data: mujoco.MjData, ctrl: np.ndarray, substeps: int, sim: SimSettings
) -> tuple[str | None, bool]:
    """One control period of a judged rollout, then why it must stop (None: it goes on) and whether
    that is a divergence: the simulation (:func:`step_control`, :func:`object_launched`) or the
    object having left the table (:func:`fell_off_table`, not a divergence)."""
    reason = step_control(scene.model, data, ctrl, substeps, sim) or object_launched(
        scene, data, sim
    )
    diverged = reason is not None
    return reason or fell_off_table(scene, data, sim), diverged


def fell_off_table(scene: Scene, data: mujoco.MjData, sim: SimSettings) -> str | None:
    """The stop reason when the object has left the table (None: it has not).

    Left means below ``sim.fallen_below_z_m`` (fallen off an edge), or past the table's edge
    out of the hand's reach: outside its footprint (``sim.table_half_size_m`` about the origin,
    where the scene centres it) and more than ``sim.out_of_reach_m`` from the wrist mount, so
    nothing holds it up.  The hand may carry an object past the edge (15 of the 95 GRAB
    demonstrations take it out of the 0.8 m footprint), so an object near the hand goes on,
    even through a step with no contact.  Without this test an object flung at a speed under
    ``sim.divergence_qvel`` flew on for seconds and added hundreds of metres to Ep.
    """
    pos = data.xpos[scene.object_body]
    x, y, z = (float(v) for v in pos)
    if z < sim.fallen_below_z_m:
        return f"{FELL_OFF_TABLE}: below it (z {z:.3f} m < sim.fallen_below_z_m {sim.fallen_below_z_m:g} m)"
    if sim.over_table(x, y):
        return None
    from_wrist_m = float(np.linalg.norm(pos - data.xpos[scene.wrist_body]))
    if from_wrist_m > sim.out_of_reach_m:
        hx, hy = sim.table_half_size_m
        return (
            f"{FELL_OFF_TABLE}: past its edge, out of reach (x {x:.3f}, y {y:.3f} m outside "
            f"sim.table_half_size_m ({hx:g}, {hy:g}) m, {from_wrist_m:.2f} m from the wrist "
            f"> sim.out_of_reach_m {sim.out_of_reach_m:g} m)"
        )
    return None


class EpisodeRecorder:
    """Records a rollout one control step at a time (state *before* the step's control)."""

    def __init__(
        self,
        scene: Scene,
        demo: Demonstration,
        num_steps: int,
        control_rate_hz: float,
        sim: SimSettings,
        render: bool = False,
    ) -> None:
        self.scene, self.sim, self.rate = scene, sim, control_rate_hz
        model = scene.model
        S = num_steps
        self.times = np.arange(S) / control_rate_hz
        self.ref_pos, self.ref_quat, human_tips = reference_at(demo, self.times)
        finger_idx = [FINGER_NAMES.index(f) for f in scene.hand.mapped_fingers]
        self.human_tips = human_tips[:, finger_idx]
        K = len(finger_idx)
        D = len(scene.hand_joint_ids)
        self.rec = {
            "qpos": np.zeros((S, D)),
            "qvel": np.zeros((S, D)),
            "ctrl": np.zeros((S, model.nu)),
            "obj_pos": np.zeros((S, 3)),
            "obj_quat": np.zeros((S, 4)),
            "tips": np.zeros((S, K, 3)),
            "tip_contact": np.zeros((S, K), bool),
            "hand_obj": np.zeros(S, bool),
            "obj_table": np.zeros(S, bool),
            "sim_qpos": np.zeros((S, model.nq)),
            "wrist_pos": np.zeros((S, 3)),
            "wrist_quat": np.zeros((S, 4)),
            "tip_force": np.zeros((S, K)),
            "friction_use": np.full(S, np.nan),
            "opposition_deg": np.full(S, np.nan),
        }
        fingers = list(scene.hand.mapped_fingers)
        thumb = fingers.index("thumb") if "thumb" in fingers else -1
        self.thumb_geoms = (  # none: every contact counts as "the rest of the hand"
            set(scene.tip_body_geoms[thumb]) if 0 <= thumb < len(scene.tip_body_geoms) else set()
        )
        self.contact_points: list[np.ndarray] = []
        self.images: list[np.ndarray] = []
        self.renderer = _renderer(scene, sim) if render else None
        self.last = -1

    @property
    def num_steps(self) -> int:
        return int(self.times.shape[0])

    def record(self, data: mujoco.MjData, s: int) -> None:
        _record(self.scene, data, self.rec, s)
        self.contact_points.append(_hand_object_contacts(self.scene, data, self.rec, s))
        held = grip(self.scene, data, self.thumb_geoms)
        self.rec["friction_use"][s] = held.friction_use
        self.rec["opposition_deg"][s] = held.opposition_deg
        if self.renderer is not None:
            self.images.append(render_frame(self.renderer, data, self.sim.camera_name))
        self.last = s

    def set_ctrl(self, s: int, ctrl: np.ndarray) -> None:
        self.rec["ctrl"][s] = ctrl

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None

    def finish(
        self, diverged: bool, failure_hints: list[str] | None = None, stop_reason: str = ""
    ) -> Episode:
        """The Episode; steps after an early stop (``stop_reason``) repeat the last recorded state."""
        self.close()
        S, last, rec = self.num_steps, self.last, self.rec
        if last < S - 1:
            for arr in rec.values():
                arr[last + 1 :] = arr[last]
            self.contact_points += [self.contact_points[-1]] * (S - len(self.contact_points))
            if self.images:
                self.images += [self.images[-1]] * (S - len(self.images))
        scene = self.scene
        return Episode(
            control_rate_hz=self.rate,
            time_s=self.times,
            joint_names=scene.joint_names,
            qpos=rec["qpos"],
            qvel=rec["qvel"],
            actuator_names=scene.actuator_names,
            ctrl=rec["ctrl"],
            object_pos_world=rec["obj_pos"],
            object_quat_wxyz=rec["obj_quat"],
            ref_object_pos_world=self.ref_pos,
            ref_object_quat_wxyz=self.ref_quat,
            finger_names=list(scene.hand.mapped_fingers),
            fingertips_world=rec["tips"],
            human_fingertips_world=self.human_tips,
            fingertip_contact=rec["tip_contact"],
            hand_object_contact=rec["hand_obj"],
            object_table_contact=rec["obj_table"],
            sim_qpos=rec["sim_qpos"],
            contact_points_world=self.contact_points,
            images={self.sim.camera_name: np.stack(self.images)} if self.images else {},
            diverged=diverged,
            failure_hints=list(failure_hints or []),
            wrist_pos_world=rec["wrist_pos"],
            wrist_quat_wxyz=rec["wrist_quat"],
            fingertip_force_n=rec["tip_force"],
            grip_friction_use=rec["friction_use"],
            grip_opposition_deg=rec["opposition_deg"],
            stopped_at_s=float(self.times[last]) if stop_reason else float("nan"),
            stop_reason=stop_reason,
        )


def run_controlled(
    scene: Scene,
    demo: Demonstration,
    data: mujoco.MjData,
    num_steps: int,
    controller: Controller,
    control_rate_hz: float,
    sim: SimSettings,
    render: bool = False,
    on_step: Callable[[int, mujoco.MjData], None] | None = None,
    execution_noise: Callable[[int, np.ndarray], np.ndarray] | None = None,
) -> tuple[Episode, bool]:
    """Record ``num_steps`` control steps from ``data``; ``controller(s, data)`` gives step s's targets.

    ``on_step(s, data)`` is called after step s is recorded and before its control is
    applied (e.g. to snapshot the state).  ``execution_noise(s, ctrl)``, when given, is what the
    hand executes instead of the controller's ``ctrl``; the episode still records ``ctrl``
    (:mod:`pkda_datagen.variants.noise`).  Returns the Episode (without failure hints)
    and whether it diverged.  The rollout stops early when the simulation diverges or the
    object leaves the table (:func:`fell_off_table`); the Episode says why.
    """
    substeps = substeps_for(scene, control_rate_hz)
    recorder = EpisodeRecorder(scene, demo, num_steps, control_rate_hz, sim, render)
    diverged, stop_reason = False, ""
    try:
        for s in range(num_steps):
            recorder.record(data, s)
            if on_step is not None:
                on_step(s, data)
            ctrl = np.asarray(controller(s, data), dtype=float)
            recorder.set_ctrl(s, ctrl)
            executed = ctrl if execution_noise is None else execution_noise(s, ctrl)
            reason, diverged = step_and_check(scene, data, executed, substeps, sim)
            if reason is not None:
                stop_reason = reason
                if (
                    s + 1 < num_steps and not diverged
                ):  # record the state that fell: the last valid one
                    recorder.record(data, s + 1)
                    recorder.set_ctrl(s + 1, ctrl)
                break
    finally:
        recorder.close()
    if stop_reason:
        recorder.rec["ctrl"][recorder.last + 1 :] = recorder.rec["ctrl"][recorder.last]
    return recorder.finish(diverged, stop_reason=stop_reason), diverged


def run_episode(
    scene: Scene,
    demo: Demonstration,
    ctrl: np.ndarray,
    q_start: np.ndarray,
    qd_start: np.ndarray,
    control_rate_hz: float,
    sim: SimSettings,
    render: bool = True,
    hand_joint_names: list[str] | None = None,
) -> Episode:
    """Roll ``ctrl (S, nu)`` out from hand state ``q_start`` (ordered like ``hand_joint_names``)."""
    data = start_data(scene, demo, q_start, qd_start, ctrl[0], hand_joint_names)
    episode, _ = run_controlled(
        scene, demo, data, ctrl.shape[0], lambda s, _d: ctrl[s], control_rate_hz, sim, render
    )
    episode.ctrl = ctrl.copy()
    return episode


def _record(scene: Scene, data: mujoco.MjData, rec: dict, s: int) -> None:
    rec["qpos"][s] = data.qpos[scene.hand_qpos_adr]
    rec["qvel"][s] = data.qvel[scene.hand_dof_adr]
    oq = scene.object_qpos_adr
    rec["obj_pos"][s] = data.qpos[oq : oq + 3]
    rec["obj_quat"][s] = data.qpos[oq + 3 : oq + 7]
    rec["tips"][s] = data.site_xpos[scene.tip_site_ids]
    rec["sim_qpos"][s] = data.qpos
    rec["wrist_pos"][s] = data.xpos[scene.wrist_body]
    rec["wrist_quat"][s] = data.xquat[scene.wrist_body]


def _hand_object_contacts(scene: Scene, data: mujoco.MjData, rec: dict, s: int) -> np.ndarray:
    """Contact flags of step ``s`` into ``rec``; the hand-object contact points (world) returned."""
    points = []
    wrench = np.zeros(6)
    for i, other in object_contacts(scene, data):
        if other == scene.table_geom:
            rec["obj_table"][s] = True
        elif other in scene.hand_geoms:
            rec["hand_obj"][s] = True
            points.append(data.contact.pos[i].copy())
            for k, geoms in enumerate(scene.tip_body_geoms):
                if other in geoms:
                    rec["tip_contact"][s, k] = True
                    mujoco.mj_contactForce(scene.model, data, i, wrench)
                    rec["tip_force"][s, k] += abs(
                        float(wrench[0])
                    )  # normal component, contact frame
    return np.array(points).reshape(-1, 3)
