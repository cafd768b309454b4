"""RL-Configurator (paper Method C): the pre-grasp state and the target object pose.

1. **Pre-grasp.**  A_primary is simulated from the start, as the retarget-only
   rollout does (:func:`pkda_datagen.rollout.run_controlled`), and the full MuJoCo
   state is kept at every control step.  The pre-grasp is "the state where the
   hand and the object are not in contact and the [guiding] tip is closest to the
   corresponding grasp point".  Our reading (the paper is silent on a primary
   trajectory that touches the object and lets go again): candidates are the
   steps *before the first hand-object contact* of the primary trajectory (an
   object already pushed is no longer where the demonstration grasps it), and
   not after the target frame.  Triggering moments (Table 5): ``nearest`` is
   the candidate with the minimum guiding-tip distance; ``distance`` is the first
   candidate whose guiding tip is within ``trigger_distance_m`` (0.05 / 0.1 m in
   the paper); if no candidate comes that close, the nearest one is used and a
   note says so.
2. **Grasp points.**  The demonstration's contact points (object frame), one per
   finger (the mean when a finger has several).  A finger without a contact point
   gets the human fingertip at the demonstration's grasp frame
   (``extra["grasp_frame"]``, else the first frame the object has moved 1 cm),
   expressed in the object frame, so every finger has a point to approach and
   the guiding finger always has one.  Points are mapped to the world with the
   *simulated* object pose of the state they are compared with.
3. **Target.**  ``o_target`` is the reference object pose at the first control
   step deviating ``metrics.target_deviation_m`` (0.1 m) from the initial one
   (:func:`pkda_datagen.metrics.target_frame`).

The selection functions are pure; :func:`configure` runs the simulation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from pkda_datagen.adapt.settings import AdaptSettings
from pkda_datagen.demo import FINGER_NAMES, Demonstration
from pkda_datagen.metrics import MetricsConfig, target_frame
from pkda_datagen.poses import object_to_world, world_to_object
from pkda_datagen.records import Episode
from pkda_datagen.rollout import run_controlled, start_data
from pkda_datagen.scene import Scene, SimSettings

STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION


def demo_grasp_frame(demo: Demonstration, moved_m: float = 0.01) -> int:
    """The demonstration's grasp frame: ``extra["grasp_frame"]``, else the first frame moved ``moved_m``."""
    if "grasp_frame" in demo.extra:
        return int(np.clip(int(demo.extra["grasp_frame"]), 0, demo.num_frames - 1))
    return target_frame(demo.object_pos_world, moved_m)


def grasp_points_obj(demo: Demonstration) -> tuple[np.ndarray, np.ndarray]:
    """Grasp point per finger in the object frame ``(5, 3)`` (thumb..little) and which are contacts ``(5,)``."""
    points = np.zeros((5, 3))
    is_contact = np.zeros(5, dtype=bool)
    g = demo_grasp_frame(demo)
    tips_obj = world_to_object(
        demo.fingertips_world[g], demo.object_pos_world[g], demo.object_quat_wxyz[g]
    )
    for f in range(5):
        mine = demo.contacts_obj[demo.contact_fingers == f]
        if len(mine):
            points[f] = mine.mean(axis=0)
            is_contact[f] = True
        else:
            points[f] = tips_obj[f]
    return points, is_contact


@dataclass(frozen=True)
class PregraspChoice:
    step: int | None
    note: str = ""


def select_pregrasp(
    guide_distance_m: np.ndarray,
    hand_object_contact: np.ndarray,
    last_step: int,
    trigger: str = "nearest",
    trigger_distance_m: float = 0.05,
) -> PregraspChoice:
    """Pre-grasp step of a primary trajectory (see the module docstring).

    ``guide_distance_m (S,)``: guiding fingertip to its grasp point per step;
    ``hand_object_contact (S,)``; candidates are the steps before the first contact
    and at most ``last_step``.  ``trigger``: ``nearest`` or ``distance``.
    """
    d = np.asarray(guide_distance_m, dtype=float)
    contact = np.asarray(hand_object_contact, dtype=bool)
    touched = np.flatnonzero(contact)
    end = int(touched[0]) if touched.size else d.shape[0]
    end = min(end, int(last_step) + 1, d.shape[0])
    if end <= 0:
        return PregraspChoice(
            None, "no pre-grasp found: the hand touches the object from the first step"
        )
    candidates = d[:end]
    nearest = int(np.argmin(candidates))
    if trigger == "nearest":
        return PregraspChoice(nearest)
    if trigger != "distance":
        raise ValueError(f"unknown trigger {trigger!r}; valid: nearest, distance")
    within = np.flatnonzero(candidates <= trigger_distance_m)
    if within.size:
        return PregraspChoice(int(within[0]))
    return PregraspChoice(
        nearest,
        f"guiding tip never within {trigger_distance_m:g} m before contact "
        f"(closest {candidates[nearest]:.3f} m); used the nearest state",
    )


def grasp_fingers(hand_fingers: list[str], is_contact: np.ndarray) -> list[int]:
    """Indices (into the mapped fingers) of those with a human contact point; all when none has one."""
    idx = [k for k, f in enumerate(hand_fingers) if is_contact[FINGER_NAMES.index(f)]]
    return idx or list(range(len(hand_fingers)))


@dataclass
class RLConfig:
    """What the RL-Configurator decided for one task (control steps index the primary trajectory).

    ``pregrasp_state`` is MuJoCo's integration state (:data:`STATE_SPEC`) at
    ``pregrasp_step``; ``end_step`` is the last step the policy controls
    (target step plus ``horizon_margin_s``, capped at the last step).
    """

    pregrasp_step: int | None
    pregrasp_state: np.ndarray | None
    target_step: int
    target_pos_world: np.ndarray
    target_quat_wxyz: np.ndarray
    end_step: int
    grasp_points_obj: np.ndarray  # (K, 3) per mapped finger
    grasp_finger_index: list[int]  # mapped fingers with a human contact point
    guide_index: int  # guiding finger among the mapped fingers
    thumb_index: int
    guide_distance_m: np.ndarray  # (S,) along the primary trajectory
    primary: Episode
    notes: list[str] = field(default_factory=list)

    @property
    def horizon(self) -> int:
        return 0 if self.pregrasp_step is None else self.end_step - self.pregrasp_step


def configure(
    scene: Scene,
    demo: Demonstration,
    a_primary: np.ndarray,
    q_start: np.ndarray,
    qd_start: np.ndarray,
    hand_joint_names: list[str],
    control_rate_hz: float,
    settings: AdaptSettings,
    metrics: MetricsConfig,
    sim: SimSettings,
) -> RLConfig:
    """Simulate A_primary (scene actuator order) and pick the pre-grasp and the target."""
    model = scene.model
    S = a_primary.shape[0]
    states: list[np.ndarray] = []
    size = mujoco.mj_stateSize(model, STATE_SPEC)

    def snapshot(_s: int, data: mujoco.MjData) -> None:
        state = np.empty(size)
        mujoco.mj_getState(model, data, state, STATE_SPEC)
        states.append(state)

    data = start_data(scene, demo, q_start, qd_start, a_primary[0], hand_joint_names)
    primary, _ = run_controlled(
        scene,
        demo,
        data,
        S,
        lambda s, _d: a_primary[s],
        control_rate_hz,
        sim,
        render=False,
        on_step=snapshot,
    )
    fingers = list(scene.hand.mapped_fingers)
    points5, is_contact = grasp_points_obj(demo)
    points = points5[[FINGER_NAMES.index(f) for f in fingers]]
    guide = fingers.index(settings.guiding_finger)
    points_world = object_to_world(
        points[guide][None], primary.object_pos_world, primary.object_quat_wxyz
    )[:, 0]
    guide_dist = np.linalg.norm(primary.fingertips_world[:, guide] - points_world, axis=1)

    target = target_frame(primary.ref_object_pos_world, metrics.target_deviation_m)
    choice = select_pregrasp(
        guide_dist,
        primary.hand_object_contact,
        target,
        settings.trigger,
        settings.trigger_distance_m,
    )
    notes = [choice.note] if choice.note else []
    margin = int(round(settings.horizon_margin_s * control_rate_hz))
    end = min(S - 1, target + margin)
    if choice.step is not None:
        end = max(end, min(S - 1, choice.step + 1))
    return RLConfig(
        pregrasp_step=choice.step,
        pregrasp_state=None
        if choice.step is None or choice.step >= len(states)
        else states[choice.step],
        target_step=target,
        target_pos_world=primary.ref_object_pos_world[target].copy(),
        target_quat_wxyz=primary.ref_object_quat_wxyz[target].copy(),
        end_step=end,
        grasp_points_obj=points,
        grasp_finger_index=grasp_fingers(fingers, is_contact),
        guide_index=guide,
        thumb_index=fingers.index("thumb"),
        guide_distance_m=guide_dist,
        primary=primary,
        notes=notes,
    )
