"""Per-step logging: the object (simulated against reference), fingertips, contacts, errors, the hold."""

from __future__ import annotations

import mujoco
import numpy as np

from pkda_datagen.errors import ExportError
from pkda_datagen.export.rerun.geometry import geom_archetype, geom_name, part, wxyz_to_xyzw
from pkda_datagen.metrics import held_mask
from pkda_datagen.poses import quat_geodesic_rad
from pkda_datagen.records import Episode, Verdict

TIMELINE = "time"
HUMAN_COLOR = (255, 140, 0, 255)
ROBOT_COLOR = (30, 144, 255, 255)
CONTACT_COLOR = (220, 20, 60, 255)
HUMAN_CONTACT_COLOR = (255, 215, 0, 255)


def log_series(rec, times, entity: str, label: str, values: np.ndarray) -> None:
    """One plotted line: ``values`` per step of ``times`` at ``entity``, named ``label``."""
    import rerun as rr

    rec.log(entity, rr.SeriesLines(names=[label]), static=True)
    rec.send_columns(entity, indexes=[times], columns=rr.Scalars.columns(scalars=values))


def find_object_body(
    model: mujoco.MjModel, episode: Episode, object_body: int | str | None
) -> int | None:
    """The object's body id: ``object_body`` (an id or a name) when given, else the free body whose
    position follows ``episode.object_pos_world`` (for models built outside a Scene)."""
    if isinstance(object_body, (int, np.integer)):
        if not 0 < int(object_body) < model.nbody:
            raise ExportError(
                f"Rerun export: object body id {object_body} is not a body of the model"
            )
        return int(object_body)
    if object_body is not None:
        bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, object_body)
        if bid < 0:
            raise ExportError(f"Rerun export: object body '{object_body}' is not in the model")
        return int(bid)
    best, best_err = None, 1e-3
    for jid in range(model.njnt):
        if int(model.jnt_type[jid]) != int(mujoco.mjtJoint.mjJNT_FREE):
            continue
        adr = int(model.jnt_qposadr[jid])
        err = float(
            np.mean(
                np.linalg.norm(
                    episode.sim_qpos[:, adr : adr + 3] - episode.object_pos_world, axis=1
                )
            )
        )
        if err < best_err:
            best, best_err = int(model.jnt_bodyid[jid]), err
    return best


def log_object(
    rec,
    times,
    model: mujoco.MjModel,
    episode: Episode,
    body_geoms: dict[int, list[int]],
    object_body: int | None,
) -> None:
    """``world/object_sim`` and ``world/object_ref`` (axes), a ghost of the object's geoms on the reference,
    the offset line between them, and ``errors/object_pos_m`` / ``errors/object_rot_deg``."""
    import rerun as rr

    S = episode.num_steps
    obj_pos = np.asarray(episode.object_pos_world, dtype=np.float64)
    obj_q = np.asarray(episode.object_quat_wxyz, dtype=np.float64)
    ref_pos = np.asarray(episode.ref_object_pos_world, dtype=np.float64)
    ref_q = np.asarray(episode.ref_object_quat_wxyz, dtype=np.float64)
    for name, pos, quat in (("object_sim", obj_pos, obj_q), ("object_ref", ref_pos, ref_q)):
        rec.send_columns(
            f"world/{name}",
            indexes=[times],
            columns=rr.Transform3D.columns(
                translation=pos.astype(np.float32),
                quaternion=wxyz_to_xyzw(quat).astype(np.float32),
                axis_length=np.full(S, 0.08, dtype=np.float32),
            ),
        )
    if object_body is not None:
        for gid in body_geoms.get(object_body, []):
            arch = geom_archetype(model, gid, alpha_scale=0.35)
            if arch is not None:
                rec.log(f"world/object_ref/{part(geom_name(model, gid))}", arch, static=True)
    rec.log(
        "world/object_offset",
        rr.LineStrips3D.from_fields(colors=[(200, 200, 200, 255)], radii=0.002),
        static=True,
    )
    rec.send_columns(
        "world/object_offset",
        indexes=[times],
        columns=rr.LineStrips3D.columns(
            strips=np.stack([ref_pos, obj_pos], axis=1).astype(np.float32)
        ),
    )
    log_series(
        rec,
        times,
        "errors/object_pos_m",
        "object position error (m)",
        np.linalg.norm(obj_pos - ref_pos, axis=1),
    )
    log_series(
        rec,
        times,
        "errors/object_rot_deg",
        "object rotation error (deg)",
        np.degrees(quat_geodesic_rad(obj_q, ref_q)),
    )


def log_fingertips(rec, times, episode: Episode, entry_id: str) -> None:
    """Human (orange) and robot (blue) fingertips, the error lines between them and the error per finger."""
    import rerun as rr

    S, K = episode.num_steps, len(episode.finger_names)
    human = np.asarray(episode.human_fingertips_world, dtype=np.float64)
    robot = np.asarray(episode.fingertips_world, dtype=np.float64)
    if not K:
        return
    if human.shape != (S, K, 3) or robot.shape != (S, K, 3):
        raise ExportError(
            f"entry '{entry_id}': fingertip arrays have shapes {human.shape} / {robot.shape}, expected ({S}, {K}, 3)"
        )
    for name, pts, color in (("human", human, HUMAN_COLOR), ("robot", robot, ROBOT_COLOR)):
        ent = f"world/fingertips/{name}"
        rec.log(
            ent,
            rr.Points3D.from_fields(colors=[color], radii=0.006, labels=list(episode.finger_names)),
            static=True,
        )
        rec.send_columns(
            ent,
            indexes=[times],
            columns=rr.Points3D.columns(positions=pts.reshape(-1, 3).astype(np.float32)).partition(
                [K] * S
            ),
        )
    rec.log(
        "world/fingertips/error",
        rr.LineStrips3D.from_fields(colors=[(255, 255, 255, 255)], radii=0.0015),
        static=True,
    )
    rec.send_columns(
        "world/fingertips/error",
        indexes=[times],
        columns=rr.LineStrips3D.columns(
            strips=np.stack([robot, human], axis=2).reshape(-1, 2, 3).astype(np.float32)
        ).partition([K] * S),
    )
    err_mm = np.linalg.norm(robot - human, axis=2) * 1000.0
    for k, finger in enumerate(episode.finger_names):
        log_series(
            rec,
            times,
            f"errors/fingertip_mm/{part(finger)}",
            f"{finger} fingertip error (mm)",
            err_mm[:, k],
        )


def log_contacts(
    rec, times, episode: Episode, human_contacts_world: np.ndarray | None, entry_id: str
) -> None:
    """``world/contacts`` (the simulated hand-object contacts per step) and ``world/human_contacts``."""
    import rerun as rr

    S = episode.num_steps
    if episode.contact_points_world:
        if len(episode.contact_points_world) != S:
            raise ExportError(
                f"entry '{entry_id}': 'contact_points_world' holds {len(episode.contact_points_world)} "
                f"steps, expected {S}"
            )
        per_step = [
            np.asarray(c, dtype=np.float32).reshape(-1, 3) for c in episode.contact_points_world
        ]
        rec.log(
            "world/contacts",
            rr.Points3D.from_fields(colors=[CONTACT_COLOR], radii=0.004),
            static=True,
        )
        rec.send_columns(
            "world/contacts",
            indexes=[times],
            columns=rr.Points3D.columns(positions=np.concatenate(per_step, axis=0)).partition(
                [len(c) for c in per_step]
            ),
        )
    if human_contacts_world is None:
        return
    hc = np.asarray(human_contacts_world, dtype=np.float32)
    ent = "world/human_contacts"
    if hc.ndim == 2 and hc.shape[1] == 3:
        rec.log(ent, rr.Points3D(hc, colors=[HUMAN_CONTACT_COLOR], radii=0.004), static=True)
    elif hc.ndim == 3 and hc.shape[0] == S and hc.shape[2] == 3:
        rec.log(
            ent, rr.Points3D.from_fields(colors=[HUMAN_CONTACT_COLOR], radii=0.004), static=True
        )
        rec.send_columns(
            ent,
            indexes=[times],
            columns=rr.Points3D.columns(positions=hc.reshape(-1, 3)).partition([hc.shape[1]] * S),
        )
    else:
        raise ExportError(
            f"entry '{entry_id}': 'human_contacts_world' must be (N, 3) or ({S}, N, 3), got {hc.shape}"
        )


def log_hold(rec, times, episode: Episode, verdict: Verdict, obj_pos: np.ndarray) -> None:
    """Where and why the hold was lost: ``hold/held`` (the judge's held, 0/1), the number of
    hand-object contact points, the grip's margin (``hold/friction_use``, ``hold/opposition_deg``:
    :class:`~pkda_datagen.contacts.Grip`), each finger's normal contact force (N) under
    ``contacts/force_n``,
    and at ``Verdict.drop_time_s`` a red marker on the object (``world/drop``) with a warning."""
    import rerun as rr

    log_series(
        rec,
        times,
        "hold/held",
        "held (judge: hand contact, no table contact)",
        held_mask(episode).astype(np.float64),
    )
    counts = np.array([len(c) for c in episode.contact_points_world], dtype=np.float64)
    if counts.shape[0] == episode.num_steps:
        log_series(rec, times, "hold/contact_points", "hand-object contact points", counts)
    margins = (
        (
            "friction_use",
            "friction-cone use of the hand's contacts (1: sliding)",
            "grip_friction_use",
        ),
        (
            "opposition_deg",
            "thumb against the rest of the hand (deg, 180: opposed)",
            "grip_opposition_deg",
        ),
    )
    for name, label, field_name in margins:
        series = np.asarray(getattr(episode, field_name), dtype=np.float64)
        if series.shape != (episode.num_steps,):
            continue
        known = np.isfinite(series)  # NaN: no contact; plotted as no point
        if known.any():
            at = rr.TimeColumn(TIMELINE, duration=np.asarray(episode.time_s, float)[known])
            log_series(rec, at, f"hold/{name}", label, series[known])
    forces = np.asarray(episode.fingertip_force_n, dtype=np.float64)
    if forces.shape == (episode.num_steps, len(episode.finger_names)):
        for k, finger in enumerate(episode.finger_names):
            log_series(
                rec,
                times,
                f"contacts/force_n/{finger}",
                f"{finger} normal force on the object (N)",
                forces[:, k],
            )
    if np.isfinite(verdict.drop_time_s):
        step = episode.step_at(verdict.drop_time_s)
        rec.set_time(TIMELINE, duration=float(episode.time_s[step]))
        rec.log(
            "world/drop",
            rr.Points3D(
                [obj_pos[step]],
                colors=[(255, 40, 40, 255)],
                radii=0.02,
                labels=[f"hold lost: {verdict.drop_cause}"],
            ),
        )
        rec.log(
            "log",
            rr.TextLog(
                f"hold lost at t={verdict.drop_time_s:.2f} s: {verdict.drop_cause}",
                level=rr.TextLogLevel.WARN,
            ),
        )
