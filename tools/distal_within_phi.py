"""Distal contacts benchmark: how often each distal phalanx is within phi of the object (what r_con
and HT read, paper eq. 7, 10, 11) against how often its bounding sphere merely comes within phi of
an object geom's, over the zero residual's grasp phase, per task and hand.

Until 12927ef ``adapt.env.distal_contacts`` counted every pair that passed the bounding-sphere
test (``mj_geomDistance`` returns its ``distmax`` for a pair farther apart, and it was asked with
``distmax = phi``), so the second count is what r_con and HT read before then.  For each entry it
prints, over the control steps of the grasp phase (the residual at zero):

- the distal-phalanx flags of the bounding-sphere test and of the distance test, summed over the
  steps and fingers, and the steps with HT (thumb plus another finger) under each;
- how far from the object the phalanges the bounding-sphere test alone counted were (median and
  largest surface distance).

No training; a few seconds per entry.

    .venv/bin/python tools/distal_within_phi.py manifests/tcdm40_pkda.yaml --hand allegro \\
        --tasks banana_pass1,mug_drink3
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass

import mujoco
import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from pkda_datagen.adapt.env import (  # noqa: E402
    GraspTask,
    ResidualGraspEnv,
    bounding_sphere_gaps,
    distal_contacts,
)
from pkda_datagen.adapt.reward import have_touched  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
from candidates import entry_player, manifest_tasks  # noqa: E402

FAR_QUERY_M = 1.0  # the surface-distance query's bound: farther than any fingertip we look at


@dataclass
class WithinPhi:
    """Distal-phalanx flags over one grasp phase, by the two tests."""

    steps: int
    sphere_flags: int  # bounding spheres within phi
    phi_flags: int  # surfaces within phi (distal_contacts)
    sphere_ht_steps: int
    phi_ht_steps: int
    sphere_only_m: list[float]  # the surface distance of each flag only the sphere test gave


def _bounding_sphere_flags(task: GraspTask, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
    """Per distal phalanx: whether some geom pair's bounding spheres are within phi, and the
    phalanx's smallest surface distance to the object."""
    model = task.scene.model
    near = np.zeros(len(task.tip_geoms), bool)
    dist = np.full(len(task.tip_geoms), np.inf)
    for k, geoms in enumerate(task.tip_geoms):
        for g1 in geoms:
            gap = bounding_sphere_gaps(model, data, g1, task.object_geoms)
            near[k] |= bool(np.any(gap <= task.phi_m))
            for g2 in task.object_geoms:
                d = mujoco.mj_geomDistance(model, data, int(g1), int(g2), FAR_QUERY_M, None)
                dist[k] = min(dist[k], d)
    return near, dist


def within_phi(task: GraspTask) -> WithinPhi:
    """Play ``task``'s grasp phase with the zero residual and count :class:`WithinPhi`."""
    env = ResidualGraspEnv(task)
    env.reset()
    thumb = task.config.thumb_index
    found = WithinPhi(0, 0, 0, 0, 0, [])
    done = False
    while not done:
        _, _, terminated, truncated, _ = env.step(np.zeros(task.num_actuators, np.float32))
        done = terminated or truncated
        phi = distal_contacts(
            task.scene.model, env.data, task.tip_geoms, task.object_geoms, task.phi_m
        )
        sphere, dist = _bounding_sphere_flags(task, env.data)
        found.steps += 1
        found.sphere_flags += int(sphere.sum())
        found.phi_flags += int(phi.sum())
        found.sphere_ht_steps += have_touched(sphere, thumb)
        found.phi_ht_steps += have_touched(phi, thumb)
        found.sphere_only_m += [float(d) for d in dist[sphere & ~phi]]
    return found


def main(argv: list[str] | None = None) -> int:
    args, wanted = manifest_tasks(__doc__, argv)
    print(
        f"{'entry':<24} {'steps':>5}  distal flags: sphere / phi   HT steps: sphere / phi   "
        "sphere-only flags' distance mm: median / max"
    )
    found: list[WithinPhi] = []
    for task_id in wanted:
        _, player = entry_player(args.manifest, task_id, args.hand, {})
        if player.task is None:
            print(f"{task_id:<24} no pre-grasp")
            continue
        f = within_phi(player.task)
        found.append(f)
        far = np.array(f.sphere_only_m) * 1000.0
        spread = f"{np.median(far):.0f} / {far.max():.0f}" if far.size else "- / -"
        print(
            f"{task_id:<24} {f.steps:>5}  {f.sphere_flags:>13} / {f.phi_flags:<4}  "
            f"{f.sphere_ht_steps:>16} / {f.phi_ht_steps:<4}  {spread:>22}",
            flush=True,
        )
    if found:
        sphere, phi = sum(f.sphere_flags for f in found), sum(f.phi_flags for f in found)
        far = 1000.0 * np.concatenate([np.array(f.sphere_only_m, float) for f in found])
        print(
            f"\nover {len(found)} entries: distal flags {sphere} by the bounding spheres, {phi} "
            f"within phi ({sphere / max(phi, 1):.1f}x); HT steps "
            f"{sum(f.sphere_ht_steps for f in found)} / {sum(f.phi_ht_steps for f in found)}; the "
            f"sphere-only flags' surface distance median {np.median(far) if far.size else 0:.0f} mm"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
