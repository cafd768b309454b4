"""Planned penetration benchmark: how deep the primary trajectory's fingers sink into the object, per
task and hand, with no physics.

For each entry it places the hand at the primary control's joint targets (``q_control``, what the
position servos aim at) and the object at the demonstration's pose, step by step from the pre-grasp
to the end of the grasp phase, and prints:

- per mapped finger, the first step after the pre-grasp at which its fingertip link touches the
  object, and the deepest penetration of that link over the window (mm, positive inside);
- the deepest penetration of any hand link, and its median over the steps with any contact.

A finger planned 15 mm inside the object presses it hard as soon as it arrives, whatever the other
fingers do (``docs/hold.md``).  Compare a manifest with ``retarget.max_object_penetration_m`` set
(``propose.clearance``) against one without.  No training and no simulation; a second or two per entry.

    .venv/bin/python tools/planned_penetration.py manifests/tcdm40_pkda.yaml --hand leap \\
        --tasks cup_drink1,mug_drink3
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass

import mujoco
import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from pkda_datagen.contacts import object_contacts  # noqa: E402
from pkda_datagen.scene import Scene  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
from candidates import entry_stages, manifest_tasks  # noqa: E402


@dataclass
class PlannedPenetration:
    """What the primary trajectory plans between the pre-grasp and the end of the grasp phase."""

    pregrasp_step: int
    end_step: int
    fingers: list[str]
    first_touch_step: list[int | None]  # steps after the pre-grasp; None: never touches
    finger_depth_m: list[float]  # deepest penetration of each fingertip link (0: none)
    deepest_m: float  # of any hand link
    median_m: float  # of the per-step deepest, over the steps with a contact


def _link_depths(scene: Scene, data: mujoco.MjData) -> tuple[list[float], float]:
    """Deepest penetration of each fingertip link, and of any hand link, after collision."""
    per_finger = [0.0] * len(scene.tip_body_geoms)
    deepest = 0.0
    for i, other in object_contacts(scene, data):
        if other not in scene.hand_geoms:
            continue
        depth = -float(data.contact[i].dist)
        deepest = max(deepest, depth)
        for k, geoms in enumerate(scene.tip_body_geoms):
            if other in geoms:
                per_finger[k] = max(per_finger[k], depth)
    return per_finger, deepest


def planned_penetration(manifest: str, entry_id: str, hand: str) -> PlannedPenetration | None:
    """:class:`PlannedPenetration` of one entry (None when it has no pre-grasp)."""
    _, proposal, player = entry_stages(manifest, entry_id, hand, {})
    if player.task is None:
        return None
    scene, cfg = player.scene, player.cfg
    model = scene.model
    data = mujoco.MjData(model)
    column = {n: i for i, n in enumerate(proposal.joint_names)}
    q_scene = proposal.q_control[:, [column[n] for n in scene.joint_names]]
    p, g = int(cfg.pregrasp_step), int(cfg.end_step)
    fingers = list(scene.hand.mapped_fingers)
    first: list[int | None] = [None] * len(fingers)
    finger_depth = [0.0] * len(fingers)
    per_step = []
    a = scene.object_qpos_adr
    for s in range(p, g + 1):
        data.qpos[scene.hand_qpos_adr] = q_scene[s]
        data.qpos[a : a + 3] = cfg.primary.ref_object_pos_world[s]
        data.qpos[a + 3 : a + 7] = cfg.primary.ref_object_quat_wxyz[s]
        mujoco.mj_kinematics(model, data)
        mujoco.mj_collision(model, data)
        depths, deepest = _link_depths(scene, data)
        if deepest > 0.0:
            per_step.append(deepest)
        for k, depth in enumerate(depths):
            if depth > 0.0 and first[k] is None:
                first[k] = s - p
            finger_depth[k] = max(finger_depth[k], depth)
    return PlannedPenetration(
        pregrasp_step=p,
        end_step=g,
        fingers=fingers,
        first_touch_step=first,
        finger_depth_m=finger_depth,
        deepest_m=max(per_step, default=0.0),
        median_m=float(np.median(per_step)) if per_step else 0.0,
    )


def main(argv: list[str] | None = None) -> int:
    args, wanted = manifest_tasks(__doc__, argv)
    print(
        f"{'entry':<24} {'pre':>4} {'end':>4} {'deepest mm':>10} {'median mm':>9}  "
        "per finger: first touch (steps after the pre-grasp) / deepest mm"
    )
    deepest, medians = [], []
    for task in wanted:
        found = planned_penetration(args.manifest, task, args.hand)
        if found is None:
            print(f"{task:<24} no pre-grasp")
            continue
        deepest.append(found.deepest_m)
        medians.append(found.median_m)
        fingers = " ".join(
            f"{f}:{'-' if t is None else t}/{1000 * d:.0f}"
            for f, t, d in zip(found.fingers, found.first_touch_step, found.finger_depth_m)
        )
        print(
            f"{task:<24} {found.pregrasp_step:>4} {found.end_step:>4} "
            f"{1000 * found.deepest_m:>10.1f} {1000 * found.median_m:>9.1f}  {fingers}",
            flush=True,
        )
    if deepest:
        print(
            f"\nover {len(deepest)} entries: deepest planned penetration median "
            f"{1000 * float(np.median(deepest)):.1f} mm, per-step median (median over entries) "
            f"{1000 * float(np.median(medians)):.1f} mm"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
