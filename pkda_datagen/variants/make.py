"""A variant's demonstration, approach and scene, made from its source entry's (no retargeting).

- :func:`variant_demonstration`: the source demonstration moved rigidly with the object's start
  pose (fingertips, wrist, palm frame and object trajectory alike;
  :meth:`~pkda_datagen.demo.Demonstration.moved_rigidly`), so every hand-object relation is kept.
- :func:`moved_joint_trajectory`: the source's retargeted joint trajectory for that demonstration.
  A rigid motion of the whole interaction moves only the wrist: the mount's pose is composed with
  the motion and turned back into the mount's six joints (:func:`~pkda_datagen.plan.tracked_mount_joints`
  with the entry's ``plan.mount_ik_damping``, so a turn that takes the wrist near the mount's
  singularity does not make its hinges jump), the finger joints stay as retargeted.  So
  the approach is re-proposed (fit, inverse dynamics, A_primary) without solving the retargeting
  again.  The hand's start offset is added to the mount translation and faded out (smoothstep) by
  the source's pre-grasp, so the hand starts elsewhere and still reaches the demonstrated approach.
- :func:`perturb_scene`: object mass, friction and actuator gains scaled in the compiled model.

A variant whose parameters are all nominal gets the source's arrays unchanged (not recomputed),
so its episode is the source's, bit for bit.
"""

from __future__ import annotations

import numpy as np

from pkda_datagen.demo import Demonstration
from pkda_datagen.plan import mount_joints, pose_matrix, tracked_mount_joints
from pkda_datagen.poses import RigidMotion, euler_xyz_to_mat
from pkda_datagen.scene import Scene
from pkda_datagen.variants.settings import VariantParams


def variant_demonstration(demo: Demonstration, params: VariantParams) -> Demonstration:
    """The source demonstration moved with the variant's object start pose (itself when unmoved)."""
    if not params.moves_object:
        return demo
    return demo.moved_rigidly(params.object_motion(demo.object_pos_world[0]))


def smoothstep_fade(time_s: np.ndarray, end_s: float) -> np.ndarray:
    """1 at t = 0 falling smoothly (zero slope at both ends) to 0 at ``end_s``, 0 after."""
    if end_s <= 0:
        return np.zeros_like(np.asarray(time_s, dtype=float))
    u = np.clip(np.asarray(time_s, dtype=float) / end_s, 0.0, 1.0)
    return 1.0 - u * u * (3.0 - 2.0 * u)


def moved_joint_trajectory(
    q: np.ndarray,
    joint_names: list[str],
    mount_joint_names: list[str],
    motion: RigidMotion,
    hand_offset_m: np.ndarray,
    fps: float,
    fade_end_s: float,
    mount_ik_damping: float | None,
) -> np.ndarray:
    """Joint trajectory ``q (F, J)`` (columns ``joint_names``) with the wrist moved by ``motion`` and
    offset at the start by ``hand_offset_m`` (world, faded out by ``fade_end_s``); see the module
    docstring.  The mount joints are ``mount_joint_names`` (tx, ty, tz, rx, ry, rz), by name;
    ``mount_ik_damping`` is the entry's ``plan.mount_ik_damping`` (None: the exact Euler angles)."""
    missing = [n for n in mount_joint_names if n not in joint_names]
    if missing:
        raise ValueError(
            f"the joint trajectory has no mount joint(s) {missing}; its joints: {joint_names}"
        )
    cols = [joint_names.index(n) for n in mount_joint_names]
    out = np.array(q, dtype=float, copy=True)
    mount = out[:, cols]
    if not np.array_equal(motion.rot_world, np.eye(3)) or np.any(motion.trans_world_m != 0):
        rot = motion.rot_world @ euler_xyz_to_mat(mount[:, 3:6])
        pos = motion.points(mount[:, :3])
        moved = np.empty_like(mount)
        # the start pose exactly (on the branch nearest the source's), then tracked frame by frame
        moved[0] = mount_joints(pose_matrix(pos[0], rot[0]), mount[0])
        for f in range(1, mount.shape[0]):
            moved[f] = tracked_mount_joints(
                pose_matrix(pos[f], rot[f]), moved[f - 1], mount_ik_damping
            )
        mount = moved
    offset = np.asarray(hand_offset_m, dtype=float)
    if np.any(offset != 0):
        fade = smoothstep_fade(np.arange(mount.shape[0]) / fps, fade_end_s)
        mount[:, :3] += fade[:, None] * offset
    out[:, cols] = mount
    return out


def perturb_scene(scene: Scene, params: VariantParams) -> None:
    """Scale the object's mass, the contact friction and the actuator gains of ``scene`` in place.

    - mass: the object body's mass and inertia by ``mass_scale`` (same shape, denser);
    - friction: every geom's friction coefficients by ``friction_scale``.  A contact's friction is
      the larger of its two geoms', so scaling every geom scales each contact's friction exactly
      (the hand's and the table's geoms differ from the object's, so scaling only the object's
      would change nothing below 1);
    - gains: each position actuator's stiffness by ``gain_scale`` and its damping by the square
      root (the damping ratio is kept).  A_primary's feed-forward was computed for the nominal
      gains, so the servos now track it with another error, as a mis-identified robot would.
    """
    model = scene.model
    if params.mass_scale != 1.0:
        model.body_mass[scene.object_body] *= params.mass_scale
        model.body_inertia[scene.object_body] *= params.mass_scale
    if params.friction_scale != 1.0:
        model.geom_friction[:] *= params.friction_scale
    if params.gain_scale != 1.0:
        model.actuator_gainprm[:, 0] *= params.gain_scale
        model.actuator_biasprm[:, 1] *= params.gain_scale
        model.actuator_biasprm[:, 2] *= np.sqrt(params.gain_scale)
