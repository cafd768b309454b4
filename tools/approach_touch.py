"""Approach benchmark: how the zero residual (the primary trajectory from the pre-grasp on, no PPO)
first meets the object, per task and hand.

For each entry it plays the grasp phase with the residual policy's output at zero and prints:

- the pre-grasp and end-of-grasp-phase control steps;
- the first step at which the object has moved more than 1 cm in the table plane *relative to the
  demonstration's object* since the pre-grasp (pushed away, not carried along);
- that displacement at the end of the grasp phase;
- each hand body that pressed on the object with more than 2 N before that step, with its largest
  normal force.

A grasp that ContactAdapt must learn from a pushed-away object starts far from its grasp points,
which is how "never CE" failures begin.  No training runs; about 10 s per entry.

    .venv/bin/python tools/approach_touch.py manifests/tcdm40_pkda.yaml --hand leap \\
        --tasks cup_drink1,waterbottle_lift
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field

import mujoco
import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from pkda_datagen.adapt.phases import PhaseController  # noqa: E402
from pkda_datagen.adapt.player import EpisodePlayer  # noqa: E402
from pkda_datagen.contacts import object_contacts  # noqa: E402
from pkda_datagen.rollout import run_controlled  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
from candidates import entry_player, manifest_tasks  # noqa: E402

PUSHED_M = 0.01  # object moved this far in the table plane, relative to the demonstration's
PRESSING_N = 2.0  # a hand body counts as pressing above this normal force


@dataclass
class ApproachTouch:
    """What the zero residual did to the object before and during the grasp phase."""

    pregrasp_step: int
    end_step: int
    pushed_at_step: int | None = None
    pushed_at_end_m: float = float("nan")
    pressing_n: dict[str, float] = field(default_factory=dict)  # hand body -> largest normal force


def _hand_forces_on_object(scene, data: mujoco.MjData) -> dict[str, float]:
    """Normal force (N) of each hand body on the object in this state
    (:func:`~pkda_datagen.contacts.object_contacts` with a hand geom)."""
    model = scene.model
    forces: dict[str, float] = {}
    wrench = np.zeros(6)
    for i, other in object_contacts(scene, data):
        if other not in scene.hand_geoms:
            continue
        mujoco.mj_contactForce(model, data, i, wrench)
        name = model.body(model.geom_bodyid[other]).name.removeprefix("hand/")
        forces[name] = forces.get(name, 0.0) + float(wrench[0])
    return forces


def approach_touch(player: EpisodePlayer) -> ApproachTouch:
    """Play ``player``'s grasp phase with the zero residual and record :class:`ApproachTouch`."""
    if player.task is None:
        raise ValueError("no pre-grasp was found for this entry")
    cfg = player.cfg
    ref_pos = cfg.primary.ref_object_pos_world
    p, g = int(cfg.pregrasp_step), int(cfg.end_step)
    found = ApproachTouch(pregrasp_step=p, end_step=g)
    controller = PhaseController(
        player.task,
        None,
        player.settings.plan.in_mode("keep"),
        ref_pos,
        cfg.primary.ref_object_quat_wxyz,
    )
    start_pos: list[np.ndarray] = []

    def observe_then_act(s: int, data: mujoco.MjData):
        pos = data.xpos[player.scene.object_body].copy()
        if s == p:
            start_pos.append(pos)
        if start_pos and s <= g:
            moved = (pos - start_pos[0])[:2] - (ref_pos[s] - ref_pos[p])[:2]
            pushed_m = float(np.linalg.norm(moved))
            if found.pushed_at_step is None:
                for body, force in _hand_forces_on_object(player.scene, data).items():
                    if force > PRESSING_N:
                        found.pressing_n[body] = max(found.pressing_n.get(body, 0.0), force)
                if pushed_m > PUSHED_M:
                    found.pushed_at_step = s
            if s == g:
                found.pushed_at_end_m = pushed_m
        return controller(s, data)

    run_controlled(
        player.scene,
        player.demo,
        player._start(),
        g + 1,
        observe_then_act,
        player.rate_hz,
        player.settings.sim,
        False,
    )
    return found


def main(argv: list[str] | None = None) -> int:
    args, wanted = manifest_tasks(__doc__, argv)
    print(
        f"{'entry':<24} {'pre-grasp':>9} {'end':>4} {'pushed at':>9} {'pushed m':>8}  "
        f"pressing before it (N)"
    )
    pushed = 0
    for task in wanted:
        _, player = entry_player(args.manifest, task, args.hand, {})
        if player.task is None:
            print(f"{task:<24} no pre-grasp")
            continue
        found = approach_touch(player)
        pushed += found.pushed_at_step is not None
        at = "-" if found.pushed_at_step is None else str(found.pushed_at_step)
        bodies = " ".join(
            f"{b}:{f:.0f}" for b, f in sorted(found.pressing_n.items(), key=lambda kv: -kv[1])
        )
        print(
            f"{task:<24} {found.pregrasp_step:>9} {found.end_step:>4} {at:>9} "
            f"{found.pushed_at_end_m:>8.3f}  {bodies or '-'}",
            flush=True,
        )
    print(f"\npushed more than {PUSHED_M:g} m off the demonstration: {pushed} of {len(wanted)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
