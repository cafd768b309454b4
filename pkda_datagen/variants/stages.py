"""A variant entry's pipeline stages, made from its source entry's artifacts (never retrained).

    source   the source demonstration moved rigidly           (variants.make)
    propose  the source's joint trajectory moved, re-proposed (pipeline.primary_proposal)
    transfer pkda: the stored residual policy closed loop, then the Wrist Trajectory Planner
             along the moved object trajectory (adapt.transfer.replay_grasp);
             retarget_only: A_primary open loop
    judge    the entry's judge, against the moved reference (pipeline.judge_stage)

The worker calls these for an entry with ``Entry.variant`` set; the driver hands it the source
entry's ``source``, ``propose`` and ``grasp`` artifacts (:data:`PARENT_ARTIFACTS`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import numpy as np

from pkda_datagen.adapt.configure import demo_grasp_frame
from pkda_datagen.demo import Demonstration
from pkda_datagen.errors import PkdaError
from pkda_datagen.manifest import Entry
from pkda_datagen.poses import RigidMotion
from pkda_datagen.records import Episode, Grasp, Proposal
from pkda_datagen.scene import Scene
from pkda_datagen.variants.make import moved_joint_trajectory, perturb_scene, variant_demonstration
from pkda_datagen.variants.noise import ExecutionNoise, actuator_noise_std
from pkda_datagen.variants.settings import EXECUTION_NOISE_STREAM, VariantParams, variant_rng

#: The source entry's artifacts a variant is made from, as the worker's ``cached`` keys.
PARENT_ARTIFACTS = {"source": "parent_source", "propose": "parent_propose", "grasp": "parent_grasp"}


class VariantError(PkdaError):
    """A variant cannot be made: its source entry's artifacts are missing."""


def params_of(entry: Entry) -> VariantParams:
    if entry.variant is None:
        raise ValueError(f"entry {entry.id!r} is not a variant")
    return entry.variant


def parent_bytes(entry: Entry, cached: Mapping[str, bytes], stage: str) -> bytes:
    """The source entry's ``stage`` artifact, or a :class:`VariantError` saying why there is none."""
    key = PARENT_ARTIFACTS[stage]
    if key not in cached:
        raise VariantError(
            f"variant {entry.id!r}: its source entry {entry.parent_id!r} has no {stage} artifact "
            "(it failed before that stage or has not run); run the source entry first"
        )
    return cached[key]


def variant_source_stage(entry: Entry, parent_demo: Demonstration) -> Demonstration:
    return variant_demonstration(parent_demo, params_of(entry))


def approach_end_s(
    parent_demo: Demonstration, grasp: Grasp | None, control_rate_hz: float
) -> float:
    """When the hand's start offset has faded out: the source's pre-grasp, else the demonstration's
    grasp frame (no pre-grasp, or the retarget-only pipeline)."""
    if grasp is not None and grasp.pregrasp_step is not None:
        return float(grasp.pregrasp_step) / control_rate_hz
    return demo_grasp_frame(parent_demo) / parent_demo.fps


def variant_propose_stage(
    entry: Entry,
    parent_demo: Demonstration,
    parent_proposal: Proposal,
    grasp: Grasp | None,
    demo: Demonstration,
) -> Proposal:
    """The source's retargeting moved with the variant (see :mod:`pkda_datagen.variants.make`)."""
    from pkda_datagen.pipeline import cached_hand, primary_proposal

    params = params_of(entry)
    if not params.moves_object and not params.moves_hand:
        return parent_proposal
    q = moved_joint_trajectory(
        parent_proposal.q,
        parent_proposal.joint_names,
        cached_hand(entry.settings.hand).mount_joints,
        params.object_motion(parent_demo.object_pos_world[0]),
        np.asarray(params.hand_offset_m),
        parent_demo.fps,
        approach_end_s(parent_demo, grasp, parent_proposal.control_rate_hz),
        entry.settings.plan.mount_ik_damping,
    )
    return primary_proposal(
        entry.settings,
        parent_proposal.joint_names,
        q,
        demo,
        fingertip_error_m=parent_proposal.fingertip_error_m,
        palm_error_rad=parent_proposal.palm_error_rad,
    )


def variant_scene(entry: Entry, demo: Demonstration) -> Scene:
    """The entry's scene around the moved object, with the variant's mass, friction and gains."""
    from pkda_datagen.pipeline import scene_for

    scene = scene_for(entry, demo)
    perturb_scene(scene, params_of(entry))
    return scene


def variant_inputs(
    entry: Entry,
    params: VariantParams,
    parent_demo: Demonstration,
    parent_proposal: Proposal,
    grasp: Grasp | None,
) -> tuple[Entry, Demonstration, Proposal, Scene]:
    """Variant ``params`` of the source ``entry``, made as its variant entry is: that entry, its
    moved demonstration, its re-proposed approach and its perturbed scene (for a variant drawn
    outside the manifest: the gym environment's resets, the robust residual's scenes)."""
    variant = dataclasses.replace(entry, variant=params, parent_id=entry.id)
    demo = variant_source_stage(variant, parent_demo)
    proposal = variant_propose_stage(variant, parent_demo, parent_proposal, grasp, demo)
    return variant, demo, proposal, variant_scene(variant, demo)


def variant_transfer_stage(
    entry: Entry, demo: Demonstration, proposal: Proposal, scene: Scene, grasp: Grasp | None
) -> Episode:
    """The variant's episode: the stored grasp replayed closed loop (``pkda``; ``grasp`` from the
    source entry), or A_primary open loop (``retarget_only``)."""
    from pkda_datagen.pipeline import primary_in_scene_order, rollout_stage

    if entry.settings.pipeline == "retarget_only":
        return rollout_stage(entry, demo, proposal, scene)
    if grasp is None:
        raise VariantError(
            f"variant {entry.id!r}: its source entry {entry.parent_id!r} kept no learned grasp "
            "(grasp artifact); run the source entry with the pkda pipeline first"
        )
    from pkda_datagen.adapt.transfer import replay_grasp

    if grasp.variant_model is not None:  # the robust residual (variants.robust_env_steps)
        grasp = dataclasses.replace(grasp, model=grasp.variant_model)
    return replay_grasp(
        entry.settings,
        demo,
        proposal,
        scene,
        primary_in_scene_order(proposal, scene),
        grasp,
        fine_tune_env_steps=entry.settings.variants.fine_tune_env_steps,
        source_motion=moved_by(demo),
        make_noise=noise_maker(entry, scene, proposal.control_rate_hz),
    )


def noise_maker(entry: Entry, scene: Scene, control_rate_hz: float):
    """A maker of the variant's execution noise, each made afresh from the variant's own stream (so
    every played episode of it sees the same disturbance), or None when both
    ``execution_noise_rad`` and ``execution_noise_m`` are 0."""
    settings = entry.settings.variants
    if not settings.execution_noise_on:
        return None
    index = params_of(entry).index
    source_id = entry.parent_id or entry.id
    try:
        std = actuator_noise_std(
            scene.model, settings.execution_noise_rad, settings.execution_noise_m
        )
    except ValueError as e:
        raise VariantError(f"variant {entry.id!r}: variants.execution_noise_rad: {e}") from e

    def make() -> ExecutionNoise:
        return ExecutionNoise(
            std=std,
            correlation_s=settings.execution_noise_correlation_s,
            ctrl_range=scene.model.actuator_ctrlrange,
            control_rate_hz=control_rate_hz,
            rng=variant_rng(settings, source_id, index, EXECUTION_NOISE_STREAM),
        )

    return make


def moved_by(demo: Demonstration) -> RigidMotion | None:
    """The motion that moved the source demonstration into ``demo`` (its ``extra["moved_by"]``),
    None for an unmoved one."""
    moved = demo.extra.get("moved_by")
    if moved is None:
        return None
    return RigidMotion(np.asarray(moved["rot_world"]), np.asarray(moved["trans_world_m"]))
