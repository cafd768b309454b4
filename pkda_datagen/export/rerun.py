"""One Rerun ``.rrd`` recording per manifest entry, for visual QA.

:func:`write_recording` replays an :class:`~pkda_datagen.records.Episode` in
its MuJoCo model and writes, on a timeline ``time`` (seconds, ``duration``):

- ``world/bodies/<body>``: a ``Transform3D`` per step (world pose from
  ``mj_kinematics`` on ``episode.sim_qpos[t]``), under which every visible geom
  of that body is logged once, statically, as a ``Mesh3D`` in the body frame.
  Mesh geoms use ``model.mesh_vert``/``mesh_face``; planes, spheres, capsules,
  ellipsoids, cylinders and boxes are triangulated here. A geom is visible when
  its alpha is > 0 and its group is in ``geom_groups`` (MuJoCo's viewer shows
  groups 0, 1, 2 by default; Allegro puts collision geoms in group 3); in a
  body that has visual-only geoms (``contype == conaffinity == 0``) only those
  are drawn (LEAP keeps collision boxes in group 0).
  Height fields and SDF geoms are skipped. An infinite plane is drawn 2 m wide.
- ``world/object_sim`` and ``world/object_ref``: simulated and reference object
  pose as transforms with axes; when the object body is found (``object_body``
  or auto-detected as the free body whose position follows
  ``episode.object_pos_world``), a translucent copy of its geoms rides on
  ``world/object_ref``. ``world/object_offset``: a line from the reference to
  the simulated object origin.
- ``world/fingertips/human`` (orange) and ``world/fingertips/robot`` (blue)
  points, ``world/fingertips/error`` lines between them; ``world/contacts``:
  the hand-object contact points of each step; ``world/human_contacts``: the
  demonstration's contacts when given (``(N, 3)`` static or ``(S, N, 3)`` per
  step, world metres).
- ``errors/fingertip_mm/<finger>``, ``errors/object_pos_m``,
  ``errors/object_rot_deg``: per-step errors as ``Scalars``.
- ``intentions/human`` and ``intentions/robot``: the label of every TSR window
  as ``Scalars`` at the window's middle, windowed as the judge did it (the
  verdict's TSR rate and ``metrics.tsr_window``/``tsr_step``; see
  :func:`intention_series`); the collapsed sequences the DTW compares are in
  the ``verdict`` document.
- ``verdict``: the Verdict as a Markdown ``TextDocument``; ``log``: a
  ``TextLog`` line with the outcome and any failure reasons at the last step.

Quaternions are wxyz everywhere in the project; they are converted to Rerun's
xyzw only inside this module. Per-step data go through ``send_columns`` (one
call per entity), so a 300-step episode of ~60 bodies takes well under a second.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np

from pkda_datagen.errors import ExportError
from pkda_datagen.metrics import MetricsConfig, held_mask, intention_timeline
from pkda_datagen.records import Episode, Verdict

TIMELINE = "time"
INTENTION_LABELS = {0: "motionless", 1: "lift", 2: "fall", 3: "translation", 4: "tilt", 5: "rotation"}
HUMAN_COLOR = (255, 140, 0, 255)
ROBOT_COLOR = (30, 144, 255, 255)
CONTACT_COLOR = (220, 20, 60, 255)
HUMAN_CONTACT_COLOR = (255, 215, 0, 255)
INFINITE_PLANE_HALF_M = 1.0


# ---------------------------------------------------------------- small helpers
def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    """MuJoCo/project quaternion order (w, x, y, z) -> Rerun order (x, y, z, w)."""
    q = np.asarray(q, dtype=np.float64)
    return q[..., [1, 2, 3, 0]]


def _quat_to_mat(q_wxyz: np.ndarray) -> np.ndarray:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(q_wxyz, dtype=np.float64))
    return mat.reshape(3, 3)


def rotation_error_deg(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    """Geodesic angle between unit quaternions (wxyz), degrees, per row."""
    q_a = np.asarray(q_a, dtype=np.float64)
    q_b = np.asarray(q_b, dtype=np.float64)
    q_a = q_a / np.linalg.norm(q_a, axis=-1, keepdims=True)
    q_b = q_b / np.linalg.norm(q_b, axis=-1, keepdims=True)
    dot = np.clip(np.abs(np.sum(q_a * q_b, axis=-1)), 0.0, 1.0)
    return np.degrees(2.0 * np.arccos(dot))


def _part(name: str) -> str:
    """A safe entity-path part."""
    return re.sub(r"[^A-Za-z0-9_\-]", "_", name) or "_"


def _vertex_normals(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    normals = np.zeros_like(verts)
    if len(faces):
        tri = verts[faces]
        fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        for k in range(3):
            np.add.at(normals, faces[:, k], fn)
    norm = np.linalg.norm(normals, axis=1, keepdims=True)
    return normals / np.where(norm > 1e-12, norm, 1.0)


def _uv_sphere(radii: Sequence[float], n_lat: int = 12, n_lon: int = 18) -> tuple[np.ndarray, np.ndarray]:
    theta = np.linspace(0.0, np.pi, n_lat + 1)
    phi = np.linspace(0.0, 2 * np.pi, n_lon, endpoint=False)
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    verts = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=-1).reshape(-1, 3)
    verts = verts * np.asarray(radii, dtype=np.float64)
    faces = []
    for i in range(n_lat):
        for j in range(n_lon):
            a = i * n_lon + j
            b = i * n_lon + (j + 1) % n_lon
            c = (i + 1) * n_lon + j
            d = (i + 1) * n_lon + (j + 1) % n_lon
            faces += [(a, c, b), (b, c, d)]
    return verts, np.asarray(faces, dtype=np.uint32)


def _capsule(radius: float, half_len: float, n_lat: int = 6, n_lon: int = 18) -> tuple[np.ndarray, np.ndarray]:
    """Capsule along z: two hemispheres joined by a cylinder (rings share vertices)."""
    rings = []
    for i in range(n_lat + 1):  # top hemisphere, pole to equator
        th = 0.5 * np.pi * i / n_lat
        rings.append((np.sin(th), np.cos(th) * radius + half_len))
    for i in range(n_lat + 1):  # bottom hemisphere, equator to pole
        th = 0.5 * np.pi + 0.5 * np.pi * i / n_lat
        rings.append((np.sin(th), np.cos(th) * radius - half_len))
    phi = np.linspace(0.0, 2 * np.pi, n_lon, endpoint=False)
    verts = np.array([(radius * s * np.cos(p), radius * s * np.sin(p), z) for s, z in rings for p in phi])
    faces = []
    for i in range(len(rings) - 1):
        for j in range(n_lon):
            a = i * n_lon + j
            b = i * n_lon + (j + 1) % n_lon
            c = (i + 1) * n_lon + j
            d = (i + 1) * n_lon + (j + 1) % n_lon
            faces += [(a, c, b), (b, c, d)]
    return verts, np.asarray(faces, dtype=np.uint32)


def _cylinder(radius: float, half_len: float, n: int = 24) -> tuple[np.ndarray, np.ndarray]:
    phi = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([radius * np.cos(phi), radius * np.sin(phi)], axis=1)
    top = np.column_stack([ring, np.full(n, half_len)])
    bot = np.column_stack([ring, np.full(n, -half_len)])
    # side (own vertices) + caps (own vertices, with centres) for crisp normals
    verts = np.vstack([top, bot, top, bot, [[0, 0, half_len]], [[0, 0, -half_len]]])
    ct, cb = 4 * n, 4 * n + 1
    faces = []
    for j in range(n):
        k = (j + 1) % n
        faces += [(j, n + j, k), (k, n + j, n + k)]
        faces += [(ct, 2 * n + j, 2 * n + k), (cb, 3 * n + k, 3 * n + j)]
    return verts, np.asarray(faces, dtype=np.uint32)


def _box(half: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    hx, hy, hz = half
    verts, faces = [], []
    for axis in range(3):
        for sign in (1.0, -1.0):
            u, v = [a for a in range(3) if a != axis]
            base = len(verts)
            for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = [0.0, 0.0, 0.0]
                p[axis] = sign
                p[u] = su
                p[v] = sv
                verts.append(p)
            quad = [(base, base + 1, base + 2), (base, base + 2, base + 3)]
            # keep outward winding: flip when (u x v) points against the face normal
            flip = (np.cross(np.eye(3)[u], np.eye(3)[v])[axis] * sign) < 0
            faces += [(a, c, b) if flip else (a, b, c) for a, b, c in quad]
    return np.asarray(verts) * np.array([hx, hy, hz]), np.asarray(faces, dtype=np.uint32)


def geom_mesh(model: mujoco.MjModel, gid: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Triangle mesh of geom ``gid`` in its own frame, or None for unsupported types."""
    gtype = int(model.geom_type[gid])
    size = model.geom_size[gid]
    G = mujoco.mjtGeom
    if gtype == int(G.mjGEOM_MESH):
        mid = int(model.geom_dataid[gid])
        if mid < 0:
            return None
        va, vn = int(model.mesh_vertadr[mid]), int(model.mesh_vertnum[mid])
        fa, fn = int(model.mesh_faceadr[mid]), int(model.mesh_facenum[mid])
        verts = np.asarray(model.mesh_vert[va : va + vn], dtype=np.float64)
        faces = np.asarray(model.mesh_face[fa : fa + fn], dtype=np.uint32)
        return verts, faces
    if gtype == int(G.mjGEOM_SPHERE):
        return _uv_sphere([size[0]] * 3)
    if gtype == int(G.mjGEOM_ELLIPSOID):
        return _uv_sphere(size[:3])
    if gtype == int(G.mjGEOM_CAPSULE):
        return _capsule(float(size[0]), float(size[1]))
    if gtype == int(G.mjGEOM_CYLINDER):
        return _cylinder(float(size[0]), float(size[1]))
    if gtype == int(G.mjGEOM_BOX):
        return _box(size[:3])
    if gtype == int(G.mjGEOM_PLANE):
        hx = float(size[0]) if size[0] > 0 else INFINITE_PLANE_HALF_M
        hy = float(size[1]) if size[1] > 0 else INFINITE_PLANE_HALF_M
        verts = np.array([[-hx, -hy, 0.0], [hx, -hy, 0.0], [hx, hy, 0.0], [-hx, hy, 0.0]])
        return verts, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)
    return None


def _geom_rgba(model: mujoco.MjModel, gid: int) -> np.ndarray:
    matid = int(model.geom_matid[gid])
    rgba = model.mat_rgba[matid] if matid >= 0 else model.geom_rgba[gid]
    return np.clip(np.asarray(rgba, dtype=np.float64), 0.0, 1.0)


def visible_geoms_by_body(model: mujoco.MjModel, geom_groups: Sequence[int] = (0, 1, 2)) -> dict[int, list[int]]:
    """Geoms to draw, per body id.

    A geom is a candidate when its alpha is > 0 and its group is in
    ``geom_groups``. Within a body that has visual-only candidates
    (``contype == conaffinity == 0``), only those are drawn: LEAP keeps its
    collision boxes in group 0 next to its visual meshes, and scene objects
    carry convex hulls next to their visual mesh.
    """
    groups = set(int(g) for g in geom_groups)
    candidates: dict[int, list[int]] = {}
    for gid in range(model.ngeom):
        if int(model.geom_group[gid]) not in groups or _geom_rgba(model, gid)[3] <= 0:
            continue
        candidates.setdefault(int(model.geom_bodyid[gid]), []).append(gid)
    out: dict[int, list[int]] = {}
    for bid, gids in candidates.items():
        visual = [g for g in gids if model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0]
        out[bid] = visual or gids
    return out


def _body_name(model: mujoco.MjModel, bid: int) -> str:
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, bid)
    return name if name else ("world" if bid == 0 else f"body_{bid}")


def _geom_name(model: mujoco.MjModel, gid: int) -> str:
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, gid)
    return f"geom_{gid}_{name}" if name else f"geom_{gid}"


def _find_object_body(model: mujoco.MjModel, episode: Episode, object_body: str | None) -> int | None:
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
        err = float(np.mean(np.linalg.norm(episode.sim_qpos[:, adr : adr + 3] - episode.object_pos_world, axis=1)))
        if err < best_err:
            best, best_err = int(model.jnt_bodyid[jid]), err
    return best


def intention_series(episode: Episode, verdict: Verdict, metrics: MetricsConfig) -> dict[str, tuple]:
    """Per-window intention labels and their times, as the judge windowed them.

    ``{"human": (times_s, labels), "robot": (times_s, labels)}``, from
    :func:`pkda_datagen.metrics.intention_timeline` at the verdict's TSR rate (the
    robot's over the finite part of its trajectory, as the judge codes it).
    """
    rate = verdict.tsr_rate_hz
    if not (isinstance(rate, float) and math.isfinite(rate) and rate > 0):
        rate = float(episode.control_rate_hz)  # a verdict written before the rate was recorded
    t = np.asarray(episode.time_s, dtype=float)
    pos = np.asarray(episode.object_pos_world, dtype=float)
    quat = np.asarray(episode.object_quat_wxyz, dtype=float)
    finite = np.all(np.isfinite(pos), axis=1) & np.all(np.isfinite(quat), axis=1)
    n_ok = int(np.argmin(finite)) if not finite.all() else len(t)
    return {
        "human": intention_timeline(t, episode.ref_object_pos_world, episode.ref_object_quat_wxyz, rate, metrics),
        "robot": intention_timeline(t[:n_ok], pos[:n_ok], quat[:n_ok], rate, metrics),
    }


def _verdict_markdown(entry_id: str, verdict: Verdict) -> str:
    def seq(labels: Sequence[int]) -> str:
        return " ".join(f"{int(a)}:{INTENTION_LABELS.get(int(a), '?')}" for a in labels) or "(empty)"

    hold = ("held through the demonstration" if verdict.sr_follow else
            f"lost at t={verdict.drop_time_s:.2f} s ({verdict.drop_cause})" if verdict.drop_cause else "not grasped")
    lines = [
        f"# {entry_id}",
        "",
        f"- **Success** (SR Grasp, SR Follow and TSR): {verdict.success}",
        f"- **Hold**: {hold}",
        f"- **TSR success**: {verdict.tsr_success} (normalised DTW {verdict.dtw_distance:.3f})",
        f"- **SR Grasp**: {verdict.sr_grasp}",
        f"- **SR Follow**: {verdict.sr_follow}",
        f"- **Ep**: {verdict.ep_m * 100:.2f} cm",
        f"- **Er**: {verdict.er_deg:.2f} deg",
        f"- **fingertip error**: {verdict.fingertip_error_mm:.1f} mm",
        "",
        f"human intentions: {seq(verdict.intentions_human)}",
        "",
        f"robot intentions: {seq(verdict.intentions_robot)}",
    ]
    if verdict.stage_seconds:
        lines += ["", "stage seconds: " + ", ".join(f"{k} {v:.1f}" for k, v in verdict.stage_seconds.items())]
    if verdict.failure_reasons:
        lines += ["", "## failure reasons", *[f"- {r}" for r in verdict.failure_reasons]]
    return "\n".join(lines)


# ---------------------------------------------------------------- main entry
def _log_hold(rec, times, episode: Episode, verdict: Verdict, obj_pos: np.ndarray) -> None:
    """Where and why the hold was lost: ``hold/held`` (the judge's held, 0/1), the number of
    hand-object contact points, each finger's normal contact force (N) under ``contacts/force_n``,
    and at ``Verdict.drop_time_s`` a red marker on the object (``world/drop``) with a warning."""
    import rerun as rr

    rec.log("hold/held", rr.SeriesLines(names=["held (judge: hand contact, no table contact)"]), static=True)
    rec.send_columns("hold/held", indexes=[times], columns=rr.Scalars.columns(
        scalars=held_mask(episode).astype(np.float64)))
    counts = np.array([len(c) for c in episode.contact_points_world], dtype=np.float64)
    if counts.shape[0] == episode.num_steps:
        rec.log("hold/contact_points", rr.SeriesLines(names=["hand-object contact points"]), static=True)
        rec.send_columns("hold/contact_points", indexes=[times], columns=rr.Scalars.columns(scalars=counts))
    forces = np.asarray(episode.fingertip_force_n, dtype=np.float64)
    if forces.shape == (episode.num_steps, len(episode.finger_names)):
        for k, finger in enumerate(episode.finger_names):
            ent = f"contacts/force_n/{finger}"
            rec.log(ent, rr.SeriesLines(names=[f"{finger} normal force on the object (N)"]), static=True)
            rec.send_columns(ent, indexes=[times], columns=rr.Scalars.columns(scalars=forces[:, k]))
    if np.isfinite(verdict.drop_time_s):
        step = episode.step_at(verdict.drop_time_s)
        rec.set_time(TIMELINE, duration=float(episode.time_s[step]))
        rec.log("world/drop", rr.Points3D([obj_pos[step]], colors=[(255, 40, 40, 255)], radii=0.02,
                                          labels=[f"hold lost: {verdict.drop_cause}"]))
        rec.log("log", rr.TextLog(f"hold lost at t={verdict.drop_time_s:.2f} s: {verdict.drop_cause}",
                                  level=rr.TextLogLevel.WARN))


def write_recording(
    path: str | Path,
    model: mujoco.MjModel,
    episode: Episode,
    verdict: Verdict,
    entry_id: str,
    human_contacts_world: np.ndarray | None = None,
    *,
    object_body: str | None = None,
    geom_groups: Sequence[int] = (0, 1, 2),
    metrics: MetricsConfig | None = None,
) -> Path:
    """Write ``episode`` replayed in ``model`` with ``verdict`` to the ``.rrd`` at ``path``."""
    import rerun as rr

    metrics = metrics or MetricsConfig()
    path = Path(path)
    S = episode.num_steps
    if S < 1:
        raise ExportError(f"entry '{entry_id}': cannot record an episode with no steps")
    sim_qpos = np.asarray(episode.sim_qpos, dtype=np.float64)
    if sim_qpos.shape != (S, model.nq):
        raise ExportError(
            f"entry '{entry_id}': episode field 'sim_qpos' has shape {sim_qpos.shape}, "
            f"the model needs ({S}, {model.nq})"
        )
    time_s = np.asarray(episode.time_s, dtype=np.float64)
    path.parent.mkdir(parents=True, exist_ok=True)

    # -- replay kinematics once for every body
    data = mujoco.MjData(model)
    xpos = np.empty((S, model.nbody, 3))
    xquat = np.empty((S, model.nbody, 4))
    for t in range(S):
        data.qpos[:] = sim_qpos[t]
        mujoco.mj_kinematics(model, data)
        xpos[t] = data.xpos
        xquat[t] = data.xquat

    body_geoms = visible_geoms_by_body(model, geom_groups)

    used: set[str] = set()
    body_paths: dict[int, str] = {}
    for bid in range(model.nbody):
        name = _part(_body_name(model, bid))
        while name in used:
            name += f"_{bid}"
        used.add(name)
        body_paths[bid] = f"world/bodies/{name}"

    rec = rr.RecordingStream("pkda-datagen", recording_id=entry_id)
    rec.save(path)
    try:
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        times = rr.TimeColumn(TIMELINE, duration=time_s)

        def geom_archetype(gid: int, alpha_scale: float = 1.0) -> "rr.Mesh3D | None":
            mesh = geom_mesh(model, gid)
            if mesh is None or len(mesh[1]) == 0:
                return None
            verts, faces = mesh
            rot = _quat_to_mat(model.geom_quat[gid])
            verts_body = verts @ rot.T + model.geom_pos[gid]
            rgba = _geom_rgba(model, gid).copy()
            rgba[3] *= alpha_scale
            return rr.Mesh3D(
                vertex_positions=verts_body.astype(np.float32),
                triangle_indices=faces,
                vertex_normals=_vertex_normals(verts_body, faces.astype(np.int64)).astype(np.float32),
                albedo_factor=(rgba * 255).round().astype(np.uint8),
            )

        # -- static geometry + moving body frames
        for bid, gids in body_geoms.items():
            bpath = body_paths[bid]
            for gid in gids:
                arch = geom_archetype(gid)
                if arch is not None:
                    rec.log(f"{bpath}/{_part(_geom_name(model, gid))}", arch, static=True)
            if bid == 0:
                continue  # world body: identity, nothing moves
            rec.send_columns(
                bpath,
                indexes=[times],
                columns=rr.Transform3D.columns(
                    translation=xpos[:, bid].astype(np.float32),
                    quaternion=wxyz_to_xyzw(xquat[:, bid]).astype(np.float32),
                ),
            )

        # -- object: simulated vs reference pose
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
        obj_bid = _find_object_body(model, episode, object_body)
        if obj_bid is not None:
            for gid in body_geoms.get(obj_bid, []):
                arch = geom_archetype(gid, alpha_scale=0.35)
                if arch is not None:
                    rec.log(f"world/object_ref/{_part(_geom_name(model, gid))}", arch, static=True)
        rec.log("world/object_offset", rr.LineStrips3D.from_fields(colors=[(200, 200, 200, 255)], radii=0.002), static=True)
        rec.send_columns(
            "world/object_offset",
            indexes=[times],
            columns=rr.LineStrips3D.columns(strips=np.stack([ref_pos, obj_pos], axis=1).astype(np.float32)),
        )

        # -- fingertips
        human = np.asarray(episode.human_fingertips_world, dtype=np.float64)
        robot = np.asarray(episode.fingertips_world, dtype=np.float64)
        K = len(episode.finger_names)
        if K and human.shape == (S, K, 3) and robot.shape == (S, K, 3):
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
                    columns=rr.Points3D.columns(positions=pts.reshape(-1, 3).astype(np.float32)).partition([K] * S),
                )
            rec.log("world/fingertips/error", rr.LineStrips3D.from_fields(colors=[(255, 255, 255, 255)], radii=0.0015), static=True)
            rec.send_columns(
                "world/fingertips/error",
                indexes=[times],
                columns=rr.LineStrips3D.columns(
                    strips=np.stack([robot, human], axis=2).reshape(-1, 2, 3).astype(np.float32)
                ).partition([K] * S),
            )
            err_mm = np.linalg.norm(robot - human, axis=2) * 1000.0
            for k, finger in enumerate(episode.finger_names):
                ent = f"errors/fingertip_mm/{_part(finger)}"
                rec.log(ent, rr.SeriesLines(names=[f"{finger} fingertip error (mm)"]), static=True)
                rec.send_columns(ent, indexes=[times], columns=rr.Scalars.columns(scalars=err_mm[:, k]))
        elif K:
            raise ExportError(
                f"entry '{entry_id}': fingertip arrays have shapes {human.shape} / {robot.shape}, expected ({S}, {K}, 3)"
            )

        # -- contacts
        if episode.contact_points_world:
            if len(episode.contact_points_world) != S:
                raise ExportError(
                    f"entry '{entry_id}': 'contact_points_world' holds {len(episode.contact_points_world)} steps, expected {S}"
                )
            per_step = [np.asarray(c, dtype=np.float32).reshape(-1, 3) for c in episode.contact_points_world]
            rec.log("world/contacts", rr.Points3D.from_fields(colors=[CONTACT_COLOR], radii=0.004), static=True)
            rec.send_columns(
                "world/contacts",
                indexes=[times],
                columns=rr.Points3D.columns(positions=np.concatenate(per_step, axis=0)).partition(
                    [len(c) for c in per_step]
                ),
            )
        if human_contacts_world is not None:
            hc = np.asarray(human_contacts_world, dtype=np.float32)
            ent = "world/human_contacts"
            if hc.ndim == 2 and hc.shape[1] == 3:
                rec.log(ent, rr.Points3D(hc, colors=[HUMAN_CONTACT_COLOR], radii=0.004), static=True)
            elif hc.ndim == 3 and hc.shape[0] == S and hc.shape[2] == 3:
                rec.log(ent, rr.Points3D.from_fields(colors=[HUMAN_CONTACT_COLOR], radii=0.004), static=True)
                rec.send_columns(
                    ent,
                    indexes=[times],
                    columns=rr.Points3D.columns(positions=hc.reshape(-1, 3)).partition([hc.shape[1]] * S),
                )
            else:
                raise ExportError(
                    f"entry '{entry_id}': 'human_contacts_world' must be (N, 3) or ({S}, N, 3), got {hc.shape}"
                )

        # -- object errors
        rec.log("errors/object_pos_m", rr.SeriesLines(names=["object position error (m)"]), static=True)
        rec.send_columns(
            "errors/object_pos_m",
            indexes=[times],
            columns=rr.Scalars.columns(scalars=np.linalg.norm(obj_pos - ref_pos, axis=1)),
        )
        rec.log("errors/object_rot_deg", rr.SeriesLines(names=["object rotation error (deg)"]), static=True)
        rec.send_columns(
            "errors/object_rot_deg",
            indexes=[times],
            columns=rr.Scalars.columns(scalars=rotation_error_deg(obj_q, ref_q)),
        )

        # -- intentions, one point per judge window at the window's middle
        series = intention_series(episode, verdict, metrics)
        for name, color in (("human", HUMAN_COLOR), ("robot", ROBOT_COLOR)):
            window_times, labels = series[name]
            labels = np.asarray(labels, dtype=np.float64)
            if labels.size == 0:
                continue
            ent = f"intentions/{name}"
            rec.log(
                ent,
                rr.SeriesPoints(names=[f"{name} intention (0 still,1 lift,2 fall,3 transl,4 tilt,5 rot)"], colors=[color]),
                static=True,
            )
            rec.send_columns(
                ent,
                indexes=[rr.TimeColumn(TIMELINE, duration=window_times)],
                columns=rr.Scalars.columns(scalars=labels),
            )

        _log_hold(rec, times, episode, verdict, obj_pos)

        # -- verdict
        rec.log("verdict", rr.TextDocument(_verdict_markdown(entry_id, verdict), media_type=rr.MediaType.MARKDOWN), static=True)
        rec.set_time(TIMELINE, duration=float(time_s[-1]))
        outcome = "TSR success" if verdict.tsr_success else "TSR failure"
        reasons = "; ".join(verdict.failure_reasons)
        rec.log(
            "log",
            rr.TextLog(
                f"{entry_id}: {outcome}, DTW {verdict.dtw_distance:.3f}, Ep {verdict.ep_m:.3f} m, "
                f"Er {verdict.er_deg:.1f} deg" + (f"; {reasons}" if reasons else ""),
                level=rr.TextLogLevel.INFO if verdict.tsr_success else rr.TextLogLevel.WARN,
            ),
        )
    except Exception as exc:
        rec.disconnect()
        path.unlink(missing_ok=True)  # no half-written recording left behind
        if isinstance(exc, ExportError):
            raise
        raise ExportError(f"entry '{entry_id}': writing Rerun recording {path} failed: {exc}") from exc
    rec.flush()
    rec.disconnect()
    return path
