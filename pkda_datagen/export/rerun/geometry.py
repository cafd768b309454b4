"""Scene geometry for the recording: triangle meshes of MuJoCo geoms, which geoms to draw, and the
static logging of every body's geoms under its moving frame.

Mesh geoms use ``model.mesh_vert``/``mesh_face``; planes, spheres, capsules,
ellipsoids, cylinders and boxes are triangulated here. A geom is visible when its
alpha is > 0 and its group is in ``geom_groups`` (MuJoCo's viewer shows groups 0,
1, 2 by default; Allegro puts collision geoms in group 3); in a body that has
visual-only geoms (``contype == conaffinity == 0``) only those are drawn (LEAP
keeps collision boxes in group 0).  Height fields and SDF geoms are skipped; an
infinite plane is drawn 2 m wide.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import mujoco
import numpy as np

from pkda_datagen.poses import quat_wxyz_to_mat

INFINITE_PLANE_HALF_M = 1.0


def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    """MuJoCo/project quaternion order (w, x, y, z) -> Rerun order (x, y, z, w)."""
    q = np.asarray(q, dtype=np.float64)
    return q[..., [1, 2, 3, 0]]


def part(name: str) -> str:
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


def _ring_faces(n_rings: int, n_lon: int) -> np.ndarray:
    """Triangles joining ``n_rings`` consecutive rings of ``n_lon`` vertices each (vertex
    ``i * n_lon + j`` is vertex ``j`` of ring ``i``), two per quad, wrapping around each ring."""
    faces = []
    for i in range(n_rings - 1):
        for j in range(n_lon):
            a = i * n_lon + j
            b = i * n_lon + (j + 1) % n_lon
            c = (i + 1) * n_lon + j
            d = (i + 1) * n_lon + (j + 1) % n_lon
            faces += [(a, c, b), (b, c, d)]
    return np.asarray(faces, dtype=np.uint32)


def _uv_sphere(
    radii: Sequence[float], n_lat: int = 12, n_lon: int = 18
) -> tuple[np.ndarray, np.ndarray]:
    theta = np.linspace(0.0, np.pi, n_lat + 1)
    phi = np.linspace(0.0, 2 * np.pi, n_lon, endpoint=False)
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    unit = np.stack(
        [np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=-1
    ).reshape(-1, 3)
    verts = unit * np.asarray(radii, dtype=np.float64)
    return verts, _ring_faces(n_lat + 1, n_lon)


def _capsule(
    radius: float, half_len: float, n_lat: int = 6, n_lon: int = 18
) -> tuple[np.ndarray, np.ndarray]:
    """Capsule along z: two hemispheres joined by a cylinder (rings share vertices)."""
    rings = []
    for i in range(n_lat + 1):  # top hemisphere, pole to equator
        th = 0.5 * np.pi * i / n_lat
        rings.append((np.sin(th), np.cos(th) * radius + half_len))
    for i in range(n_lat + 1):  # bottom hemisphere, equator to pole
        th = 0.5 * np.pi + 0.5 * np.pi * i / n_lat
        rings.append((np.sin(th), np.cos(th) * radius - half_len))
    phi = np.linspace(0.0, 2 * np.pi, n_lon, endpoint=False)
    verts = np.array(
        [(radius * s * np.cos(p), radius * s * np.sin(p), z) for s, z in rings for p in phi]
    )
    return verts, _ring_faces(len(rings), n_lon)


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
    verts: list[list[float]] = []
    faces: list[tuple[int, int, int]] = []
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


def geom_rgba(model: mujoco.MjModel, gid: int) -> np.ndarray:
    matid = int(model.geom_matid[gid])
    rgba = model.mat_rgba[matid] if matid >= 0 else model.geom_rgba[gid]
    return np.clip(np.asarray(rgba, dtype=np.float64), 0.0, 1.0)


def visible_geoms_by_body(
    model: mujoco.MjModel, geom_groups: Sequence[int] = (0, 1, 2)
) -> dict[int, list[int]]:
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
        if int(model.geom_group[gid]) not in groups or geom_rgba(model, gid)[3] <= 0:
            continue
        candidates.setdefault(int(model.geom_bodyid[gid]), []).append(gid)
    out: dict[int, list[int]] = {}
    for bid, gids in candidates.items():
        visual = [g for g in gids if model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0]
        out[bid] = visual or gids
    return out


def body_name(model: mujoco.MjModel, bid: int) -> str:
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, bid)
    return name if name else ("world" if bid == 0 else f"body_{bid}")


def geom_name(model: mujoco.MjModel, gid: int) -> str:
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, gid)
    return f"geom_{gid}_{name}" if name else f"geom_{gid}"


def kinematics(model: mujoco.MjModel, sim_qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World positions ``(S, nbody, 3)`` and quaternions ``(S, nbody, 4)`` of every body at each step."""
    data = mujoco.MjData(model)
    S = sim_qpos.shape[0]
    xpos, xquat = np.empty((S, model.nbody, 3)), np.empty((S, model.nbody, 4))
    for t in range(S):
        data.qpos[:] = sim_qpos[t]
        mujoco.mj_kinematics(model, data)
        xpos[t], xquat[t] = data.xpos, data.xquat
    return xpos, xquat


def geom_archetype(model: mujoco.MjModel, gid: int, alpha_scale: float = 1.0):
    """Geom ``gid`` as a ``rr.Mesh3D`` in its body's frame (None when it has no triangles)."""
    import rerun as rr

    mesh = geom_mesh(model, gid)
    if mesh is None or len(mesh[1]) == 0:
        return None
    verts, faces = mesh
    verts_body = verts @ quat_wxyz_to_mat(model.geom_quat[gid]).T + model.geom_pos[gid]
    rgba = geom_rgba(model, gid).copy()
    rgba[3] *= alpha_scale
    return rr.Mesh3D(
        vertex_positions=verts_body.astype(np.float32),
        triangle_indices=faces,
        vertex_normals=_vertex_normals(verts_body, faces.astype(np.int64)).astype(np.float32),
        albedo_factor=(rgba * 255).round().astype(np.uint8),
    )


def body_paths(model: mujoco.MjModel) -> dict[int, str]:
    """A unique entity path ``world/bodies/<name>`` per body id."""
    used: set[str] = set()
    paths: dict[int, str] = {}
    for bid in range(model.nbody):
        name = part(body_name(model, bid))
        while name in used:
            name += f"_{bid}"
        used.add(name)
        paths[bid] = f"world/bodies/{name}"
    return paths


def log_scene(
    rec, times, model: mujoco.MjModel, sim_qpos: np.ndarray, body_geoms: dict[int, list[int]]
) -> None:
    """Every drawn geom once, statically, under its body's path, and each moving body's pose per step."""
    import rerun as rr

    xpos, xquat = kinematics(model, sim_qpos)
    paths = body_paths(model)
    for bid, gids in body_geoms.items():
        for gid in gids:
            arch = geom_archetype(model, gid)
            if arch is not None:
                rec.log(f"{paths[bid]}/{part(geom_name(model, gid))}", arch, static=True)
        if bid == 0:
            continue  # world body: identity, nothing moves
        rec.send_columns(
            paths[bid],
            indexes=[times],
            columns=rr.Transform3D.columns(
                translation=xpos[:, bid].astype(np.float32),
                quaternion=wxyz_to_xyzw(xquat[:, bid]).astype(np.float32),
            ),
        )
