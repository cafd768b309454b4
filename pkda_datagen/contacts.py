"""Which geoms touch the object in a MuJoCo state: the one reader of ``data.contact`` for the judge.

The rollout recorder (per step, into the Episode) and the ContactAdapt env (per
step, for evaluation) both classify the object's contacts here, and both turn
the flags into "held" with :func:`pkda_datagen.metrics.held_from_contacts`, so
the env's "held" and the judge's are the same predicate on the same contacts.

:func:`grip` says how much margin a hold has (ours, a diagnostic; the paper's metrics do not
use it): how close the hand's contacts are to sliding (the friction-cone use) and whether the
thumb pushes against the rest of the hand (the opposition angle).  A grip whose contacts sit at
the edge of their friction cones slides under the next extra load; ``docs/hold.md`` measures it
on the candidates that lose the object.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import mujoco
import numpy as np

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


@dataclass(frozen=True)
class Grip:
    """How the hand holds the object in one state (see :func:`grip`).

    ``friction_use``: the share of the friction the hand-object contacts can give that they use,
    ``sum |tangential force| / sum (mu * normal force)``: 1 when every contact is at the edge of its
    friction cone (the grip slides), lower when some contacts hold with margin; NaN without
    contact.  ``opposition_deg``: the angle between the summed normal force of the
    thumb's distal phalanx on the object and that of every other hand geom, 180 for forces that
    push straight against each other (an antipodal pinch), NaN unless both push.
    """

    friction_use: float
    opposition_deg: float


def grip(scene: Scene, data: mujoco.MjData, thumb_geoms: set[int]) -> Grip:
    """The :class:`Grip` of the hand-object contacts in ``data`` (``thumb_geoms``: the geoms of the
    thumb's distal phalanx, e.g. ``scene.tip_body_geoms[thumb]``).

    Forces from ``mj_contactForce`` (normal first, in the contact frame); the friction
    coefficient is the contact's sliding one.
    """
    wrench = np.zeros(6)
    used = available = 0.0
    thumb, rest = np.zeros(3), np.zeros(3)
    for i, other in object_contacts(scene, data):
        if other not in scene.hand_geoms:
            continue
        mujoco.mj_contactForce(scene.model, data, i, wrench)
        normal = float(wrench[0])
        if normal <= 0.0:
            continue
        used += float(np.linalg.norm(wrench[1:3]))
        available += float(data.contact.friction[i][0]) * normal
        # the contact normal points from geom1 to geom2; orient it from the object to the hand
        sign = 1.0 if int(data.contact.geom[i][0]) in scene.object_geoms else -1.0
        push = sign * normal * np.asarray(data.contact.frame[i][:3], dtype=float)
        if other in thumb_geoms:
            thumb += push
        else:
            rest += push
    n_thumb, n_rest = float(np.linalg.norm(thumb)), float(np.linalg.norm(rest))
    opposition = float("nan")
    if n_thumb > 0 and n_rest > 0:
        cos = float(np.clip(thumb @ rest / (n_thumb * n_rest), -1.0, 1.0))
        opposition = float(np.degrees(np.arccos(cos)))
    use = float("nan") if available <= 0 else used / available
    return Grip(friction_use=use, opposition_deg=opposition)
