"""One manifest entry through PKDA's stages, as pure steps the runner calls in order.

    source -> propose -> transfer -> judge

Each step takes the previous step's record and returns its own; nothing here
writes files (the runner and ``export/`` do).  ``transfer`` is chosen by the
entry's ``pipeline``:

- ``pkda`` (default): the approach on A_primary up to the pre-grasp, grasp and
  lift with the residual PPO policy (ContactAdapt, :mod:`pkda_datagen.adapt`),
  the rest of the demonstration with the Wrist Trajectory Planner
  (:mod:`pkda_datagen.plan`), recorded as ONE Episode at the control rate;
- ``retarget_only``: open-loop replay of A_primary, the paper's retarget-only
  baseline (Table 1, AnyTeleop row).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from pkda_datagen.demo import Demonstration
from pkda_datagen.hands import HandSpec, load_hand
from pkda_datagen.manifest import Entry, EntrySettings
from pkda_datagen.metrics import judge
from pkda_datagen.objects import object_geometry
from pkda_datagen.propose.control import control_times, fit_min_jerk, primary_control
from pkda_datagen.propose.retarget import Retargeter
from pkda_datagen.records import Episode, Grasp, Proposal, Verdict
from pkda_datagen.scene import Scene, build_scene
from pkda_datagen.sources import load_demonstration


@lru_cache(maxsize=8)
def cached_hand(name_or_path: str) -> HandSpec:
    return load_hand(name_or_path)


@lru_cache(maxsize=8)
def _retargeter(hand: str, retarget_json: str) -> Retargeter:
    from pkda_datagen.propose.retarget import RetargetSettings

    return Retargeter(cached_hand(hand), RetargetSettings.model_validate_json(retarget_json))


def retargeter_for(settings: EntrySettings) -> Retargeter:
    """A Retargeter per (hand, retarget settings), the 8 most recently used kept (bounded)."""
    return _retargeter(settings.hand, settings.retarget.model_dump_json())


def source_stage(entry: Entry) -> Demonstration:
    demo = load_demonstration(entry.source, entry.id)
    if entry.settings.time_scale != 1.0:
        demo = demo.time_scaled(entry.settings.time_scale)
    if entry.settings.max_seconds is not None:
        demo = demo.cropped(int(round(entry.settings.max_seconds * demo.fps)) + 1)
    return demo


def propose_stage(entry: Entry, demo: Demonstration) -> Proposal:
    """Retarget (paper eq. 1-4), clear the object when ``retarget.max_object_penetration_m`` is set
    (ours, :mod:`pkda_datagen.propose.clearance`), then fit, inverse dynamics and sample A_primary
    (A.2)."""
    result = retargeter_for(entry.settings).retarget(demo)
    q = result.q
    max_depth_m = entry.settings.retarget.max_object_penetration_m
    if max_depth_m is not None:
        from pkda_datagen.propose.clearance import clear_object

        mount = set(cached_hand(entry.settings.hand).mount_joints)
        q = clear_object(
            scene_for(entry, demo),
            result.joint_names,
            q,
            demo.object_pos_world,
            demo.object_quat_wxyz,
            [n for n in result.joint_names if n not in mount],
            max_depth_m,
        ).q
    return primary_proposal(
        entry.settings,
        result.joint_names,
        q,
        demo,
        fingertip_error_m=result.fingertip_error_m,
        palm_error_rad=result.palm_error_rad,
        retarget_seconds=result.seconds,
        frames_per_second=result.frames_per_second,
    )


def primary_proposal(
    settings: EntrySettings,
    joint_names: list[str],
    q: np.ndarray,
    demo: Demonstration,
    fingertip_error_m: np.ndarray,
    palm_error_rad: np.ndarray,
    retarget_seconds: float = 0.0,
    frames_per_second: float = float("nan"),
) -> Proposal:
    """The Trajectory Proposer's primary control for a retargeted joint trajectory ``q`` (F, J) at the
    demonstration's frame rate: the minimum-jerk fit, inverse dynamics and A_primary sampled at the
    control rate (paper A.2).  A variant re-proposes its moved trajectory with this."""
    model = retargeter_for(settings).model
    ctl = settings.control
    traj = fit_min_jerk(q, demo.fps, ctl.spline_degree, ctl.jerk_penalty)
    times = control_times(demo.duration_s, ctl.control_rate_hz)
    a_primary, q_control = primary_control(
        model, traj, times, ctl.feedforward, lead_s=ctl.zoh_lead / ctl.control_rate_hz
    )
    actuator_names = [model.actuator(a).name for a in range(model.nu)]
    return Proposal(
        joint_names=list(joint_names),
        q=q,
        demo_fps=demo.fps,
        fingertip_error_m=fingertip_error_m,
        palm_error_rad=palm_error_rad,
        actuator_names=actuator_names,
        a_primary=a_primary,
        q_control=q_control,
        qd_control=traj.qd(times),
        control_rate_hz=float(ctl.control_rate_hz),
        retarget_seconds=retarget_seconds,
        frames_per_second=frames_per_second,
    )


def scene_for(entry: Entry, demo: Demonstration) -> Scene:
    settings = entry.settings
    geometry = object_geometry(
        demo.object_mesh, demo.object_collision_meshes, settings.object, entry.id
    )
    return build_scene(
        cached_hand(settings.hand),
        geometry,
        settings.object,
        settings.sim,
        demo.object_pos_world[0],
        demo.object_quat_wxyz[0],
    )


def rollout_stage(entry: Entry, demo: Demonstration, proposal: Proposal, scene: Scene) -> Episode:
    """Open-loop replay of A_primary with physics (the retarget-only transfer)."""
    from pkda_datagen.rollout import run_episode

    ctrl = primary_in_scene_order(proposal, scene)
    rate = proposal.control_rate_hz
    q0, qd0 = proposal.q_control[0], proposal.qd_control[0]
    return run_episode(
        scene,
        demo,
        ctrl,
        q0,
        qd0,
        rate,
        entry.settings.sim,
        render=entry.settings.export.camera,
        hand_joint_names=proposal.joint_names,
    )


def transfer_stage(
    entry: Entry, demo: Demonstration, proposal: Proposal, scene: Scene, cpus: int | None = None
) -> Episode:
    """The dynamic half of the transfer, by ``entry.settings.pipeline`` (see the module docstring), on
    ``cpus`` cores (None: all of them)."""
    return transfer_stage_with_grasp(entry, demo, proposal, scene, cpus=cpus)[0]


def transfer_stage_with_grasp(
    entry: Entry,
    demo: Demonstration,
    proposal: Proposal,
    scene: Scene,
    on_judged=None,
    cpus: int | None = None,
) -> tuple[Episode, Grasp | None]:
    """:func:`transfer_stage` plus the ContactAdapt record (None for ``retarget_only``); ``on_judged``
    is passed to :func:`pkda_datagen.adapt.transfer.pkda_transfer`."""
    if entry.settings.pipeline == "retarget_only":
        return rollout_stage(entry, demo, proposal, scene), None
    from pkda_datagen.adapt.transfer import pkda_transfer
    from pkda_datagen.variants.robust import (
        candidate_checks,
        training_scenes,
        wants_robust_from_start,
        wants_robust_stop,
    )

    return pkda_transfer(
        entry.settings,
        demo,
        proposal,
        scene,
        primary_in_scene_order(proposal, scene),
        on_judged=on_judged,
        cpus=cpus,
        training_scenes=(
            training_scenes(entry, demo, proposal) if wants_robust_from_start(entry) else None
        ),
        candidate_checks=(
            candidate_checks(entry, demo, proposal) if wants_robust_stop(entry) else None
        ),
    )


def primary_in_scene_order(proposal: Proposal, scene: Scene) -> np.ndarray:
    """A_primary with its columns in the scene model's actuator order."""
    index = {n: i for i, n in enumerate(proposal.actuator_names)}
    return proposal.a_primary[:, [index[n] for n in scene.actuator_names]]


def judge_stage(entry: Entry, demo: Demonstration, episode: Episode) -> Verdict:
    metrics = entry.settings.metrics
    return judge(episode, metrics, tsr_rate_hz=metrics.tsr_rate_for(demo.fps))
