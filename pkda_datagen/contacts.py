"""Which geoms touch the object in a MuJoCo state: the one reader of ``data.contact`` for the judge.

The rollout recorder (per step, into the Episode) and the ContactAdapt env (per
step, for evaluation) both classify the object's contacts here, and both turn
the flags into "held" with :func:`pkda_datagen.metrics.held_from_contacts`, so
the env's "held" and the judge's are the same predicate on the same contacts.
"""

from __future__ import annotations

from collections.abc import Iterator

import mujoco

from pkda_datagen.scene import Scene


def object_contacts(scene: Scene, data: mujoco.MjData) -> Iterator[tuple[int, int]]:
    """``(contact index, other geom)`` for every active contact that involves the object."""
    for i, (g1, g2) in enumerate(data.contact.geom[: data.ncon]):
        g1, g2 = int(g1), int(g2)
        if g1 in scene.object_geoms:
            yield i, g2
        elif g2 in scene.object_geoms:
            yield i, g1


def hand_and_table_contact(scene: Scene, data: mujoco.MjData) -> tuple[bool, bool]:
    """Whether some hand geom touches the object, and whether the table does."""
    hand = table = False
    for _, other in object_contacts(scene, data):
        table |= other == scene.table_geom
        hand |= other in scene.hand_geoms
    return hand, table
