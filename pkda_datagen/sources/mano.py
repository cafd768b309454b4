"""MANO hand model forward kinematics in numpy, from the user's own ``MANO_{RIGHT,LEFT}.pkl``.

The MANO model is licensed (registration at https://mano.is.tue.mpg.de,
non-commercial use) and is never shipped: its path comes from the manifest
entry's ``mano_model`` field or the ``PKDA_MANO_DIR`` environment variable
(a ``.pkl`` file, or a folder holding ``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl``,
e.g. ``mano_v1_2/models``).

Conventions (FORMATS.md section 5 and the smplx ``lbs`` it describes):

- **Layout** of the pkl: ``v_template (778,3)``, ``shapedirs (778,3,10)``,
  ``posedirs (778,3,135)``, ``J_regressor (16,778)`` (scipy sparse in the official
  file), ``weights (778,16)``, ``kintree_table (2,16)`` (row 0 = parents, root's
  parent is ``2**32-1``), ``hands_components (45,45)``, ``hands_mean (45,)``, ``f``.
- **chumpy.** The official file pickles some arrays as ``chumpy.ch.Ch`` objects
  (Python 2 pickle).  :class:`_ManoUnpickler` maps every ``chumpy`` class to
  :class:`_ChumpyStandIn`, which keeps the pickled ``__dict__``; the value of a
  leaf ``Ch`` is its ``x`` entry.  ``numpy.core`` is mapped to ``numpy._core`` for
  numpy 2, and the pickle is read with ``encoding="latin1"``.  No chumpy needed.
- **Pose.** ``global_orient (3,)`` axis-angle of the wrist, ``hand_pose`` either
  45 axis-angle values (15 joints x 3, MANO native joint order) or ``n <= 45``
  PCA coefficients (``hand_pose_aa = pca @ hands_components[:n]``).  Unless
  ``flat_hand_mean`` the pkl's ``hands_mean`` is added to the 45 finger values
  (smplx's ``flat_hand_mean=False``, HOLD and DexYCB; GRAB and TACO use True).
- **Shape.** ``betas (<=10,)``; or a personalised ``v_template`` (GRAB's subject
  ``sN_rhand.ply``), which replaces the model's template (betas then usually 0).
- **Skinning** as smplx ``lbs``: ``v_shaped = v_template + shapedirs @ betas``,
  ``J = J_regressor @ v_shaped``, pose blend shapes from ``(R_i - I)`` of the 15
  finger joints, rotations about the joints along ``kintree_table``, linear blend
  skinning, then ``+ transl``.  Units: metres.  The wrist (joint 0) does not move
  with ``global_orient`` (rotation about J0), so wrist = ``J0(shape) + transl``.
- **Joints.** MANO's 16 native joints: 0 wrist, 1-3 index, 4-6 middle,
  7-9 little, 10-12 ring, 13-15 thumb.  Fingertips are vertices
  :data:`TIP_VERTEX_IDS` = smplx's / HOLD's ``[744, 320, 443, 554, 671]``
  (thumb, index, middle, ring, little; manopth uses ``[745, 317, 444, 556, 673]``,
  :data:`TIP_VERTEX_IDS_MANOPTH`, a few mm away).  :data:`OPENPOSE_ORDER`
  reorders 16 joints + 5 tips into the 21-point order of manopth, DexYCB, TACO
  and MediaPipe: wrist, thumb mcp/pip/dip/tip, index x4, middle x4, ring x4,
  little x4; tips at ``[4, 8, 12, 16, 20]``.
- Not corrected: the known sign error of ``shapedirs[:, 0, :]`` in some copies
  of ``MANO_LEFT.pkl`` (smplx patches it); the sources here use the right hand.
"""

from __future__ import annotations

import functools
import os
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from pkda_datagen.errors import SourceError
from pkda_datagen.poses import rotvec_to_mat

MANO_URL = "https://mano.is.tue.mpg.de"
MANO_ENV = "PKDA_MANO_DIR"
NUM_JOINTS = 16
TIP_VERTEX_IDS: tuple[int, ...] = (744, 320, 443, 554, 671)
TIP_VERTEX_IDS_MANOPTH: tuple[int, ...] = (745, 317, 444, 556, 673)
#: 16 native joints + 5 tips (indices 16..20 = thumb..little tips) -> OpenPose-like 21-point order.
OPENPOSE_ORDER: tuple[int, ...] = (
    0,
    13,
    14,
    15,
    16,
    1,
    2,
    3,
    17,
    4,
    5,
    6,
    18,
    10,
    11,
    12,
    19,
    7,
    8,
    9,
    20,
)
#: 21 hand keypoints as capture tools give them -> the sources' order (MediaPipe's: wrist; thumb CMC, MCP,
#: IP, tip; index MCP, PIP, DIP, tip; middle; ring; little).  ``mano``: the 16 MANO joints then the tips.
KEYPOINT_ORDERS: dict[str, tuple[int, ...]] = {
    "mediapipe": tuple(range(21)),
    "mano": OPENPOSE_ORDER,
}
TIPS_21: tuple[int, ...] = (4, 8, 12, 16, 20)
WRIST_21, INDEX_MCP_21, RING_MCP_21 = 0, 5, 13
REQUIRED_KEYS: tuple[str, ...] = (
    "v_template",
    "shapedirs",
    "posedirs",
    "J_regressor",
    "weights",
    "kintree_table",
    "hands_components",
    "hands_mean",
    "f",
)
Side = Literal["right", "left"]


# ----------------------------------------------------------------------------- loading without chumpy


class _ChumpyStandIn:
    """Stands in for any chumpy class while unpickling: keeps the pickled state."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self._args = args

    def __setstate__(self, state: Any) -> None:
        self.__dict__["_state"] = state

    def value(self, key: str) -> np.ndarray:
        state = self.__dict__.get("_state")
        if isinstance(state, dict) and "x" in state:
            x = state["x"]
            return x.value(key) if isinstance(x, _ChumpyStandIn) else np.asarray(x)
        raise ValueError(
            f"key {key!r} is a chumpy expression, not a plain chumpy array (no 'x' in its state)"
        )


class _ManoUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        if module == "chumpy" or module.startswith("chumpy."):
            return _ChumpyStandIn
        if module.startswith("numpy.core") and int(np.__version__.split(".")[0]) >= 2:
            module = "numpy._core" + module[len("numpy.core") :]
        if module.startswith("scipy.sparse.") and name.endswith("_matrix"):
            module = "scipy.sparse"  # old private modules (scipy.sparse.csc) may be gone
        return super().find_class(module, name)


def _as_array(value: Any, key: str) -> np.ndarray:
    if isinstance(value, _ChumpyStandIn):
        return value.value(key)
    if hasattr(value, "toarray"):  # scipy sparse
        return np.asarray(value.toarray())
    return np.asarray(value)


@dataclass(frozen=True)
class ManoModel:
    """The arrays of one MANO pkl, as float64 numpy."""

    path: Path
    side: Side
    v_template: np.ndarray  # (778, 3)
    shapedirs: np.ndarray  # (778, 3, B)
    posedirs: np.ndarray  # (778, 3, 135)
    j_regressor: np.ndarray  # (16, 778)
    weights: np.ndarray  # (778, 16)
    parents: np.ndarray  # (16,), parents[0] = -1
    hands_components: np.ndarray  # (45, 45)
    hands_mean: np.ndarray  # (45,)
    faces: np.ndarray  # (F, 3)

    @property
    def num_vertices(self) -> int:
        return int(self.v_template.shape[0])


def read_mano_pkl(path: Path, side: Side = "right", entry_id: str = "") -> ManoModel:
    """Read a MANO pkl (official chumpy pickle or a plain-numpy one); no chumpy needed."""
    where = f"entry {entry_id!r}: " if entry_id else ""
    try:
        with open(path, "rb") as f:
            raw = _ManoUnpickler(f, encoding="latin1").load()
    except (
        Exception
    ) as exc:  # pickle raises assorted types on a damaged file (see sources.common.read_checked)
        raise SourceError(
            f"{where}MANO model {path} could not be read: {type(exc).__name__}: {str(exc)[:300]}"
        ) from exc
    if not isinstance(raw, dict):
        raise SourceError(f"{where}MANO model {path} holds a {type(raw).__name__}, expected a dict")
    missing = [k for k in REQUIRED_KEYS if k not in raw]
    if missing:
        raise SourceError(f"{where}MANO model {path} lacks key(s) {missing}")
    try:
        arr = {k: _as_array(raw[k], k) for k in REQUIRED_KEYS}
    except ValueError as exc:
        raise SourceError(f"{where}MANO model {path}: {exc}") from exc
    V = arr["v_template"].shape[0] if arr["v_template"].ndim == 2 else -1
    J = NUM_JOINTS
    checks = {
        "v_template": arr["v_template"].ndim == 2 and arr["v_template"].shape[1] == 3,
        "shapedirs": arr["shapedirs"].ndim == 3 and arr["shapedirs"].shape[:2] == (V, 3),
        "posedirs": arr["posedirs"].shape == (V, 3, (J - 1) * 9),
        "J_regressor": arr["J_regressor"].shape == (J, V),
        "weights": arr["weights"].shape == (V, J),
        "kintree_table": arr["kintree_table"].shape == (2, J),
        "hands_components": arr["hands_components"].shape == (45, 45),
        "hands_mean": arr["hands_mean"].reshape(-1).shape == (45,),
        "f": arr["f"].ndim == 2 and arr["f"].shape[1] == 3,
    }
    bad = [k for k, ok in checks.items() if not ok]
    if bad:
        shapes = ", ".join(f"{k} {arr[k].shape}" for k in bad)
        raise SourceError(f"{where}MANO model {path}: unexpected shape(s): {shapes}")
    if V <= max(max(TIP_VERTEX_IDS), max(TIP_VERTEX_IDS_MANOPTH)):
        raise SourceError(
            f"{where}MANO model {path}: {V} vertices, fewer than the fingertip vertex ids need"
        )
    parents = arr["kintree_table"][0].astype(np.int64)
    parents[0] = -1
    if np.any(parents[1:] < 0) or np.any(parents[1:] >= np.arange(1, J)):
        raise SourceError(
            f"{where}MANO model {path}: kintree_table parents {parents.tolist()} are not a tree in order"
        )
    f64 = {
        k: np.asarray(arr[k], dtype=np.float64)
        for k in REQUIRED_KEYS
        if k not in ("kintree_table", "f")
    }
    return ManoModel(
        path=path,
        side=side,
        v_template=f64["v_template"],
        shapedirs=f64["shapedirs"],
        posedirs=f64["posedirs"],
        j_regressor=f64["J_regressor"],
        weights=f64["weights"],
        parents=parents,
        hands_components=f64["hands_components"],
        hands_mean=f64["hands_mean"].reshape(45),
        faces=np.asarray(arr["f"], dtype=np.int64),
    )


def resolve_mano_file(mano_model: Path | None, side: Side, entry_id: str) -> Path:
    """The MANO pkl for ``side``: ``mano_model`` (file or folder), else ``$PKDA_MANO_DIR``.

    Raises a SourceError naming the entry, where to get MANO and how to point at it.
    """
    fname = f"MANO_{side.upper()}.pkl"
    how = (
        f"MANO is licensed and not shipped: register at {MANO_URL}, download 'Models & Code' "
        f"(mano_v1_2), then set the entry's source field 'mano_model' to {fname} or to the folder "
        f"holding it (mano_v1_2/models), or set the environment variable {MANO_ENV} to that folder"
    )
    if mano_model is not None:
        cand = Path(os.path.expanduser(str(mano_model)))
        origin = "field 'source.mano_model'"
    elif os.environ.get(MANO_ENV):
        cand = Path(os.path.expanduser(os.environ[MANO_ENV]))
        origin = f"environment variable {MANO_ENV}"
    else:
        raise SourceError(
            f"entry {entry_id!r}: this source needs the MANO hand model ({fname}), and none is set. {how}"
        )
    path = cand / fname if cand.is_dir() else cand
    if not path.is_file():
        raise SourceError(
            f"entry {entry_id!r}: MANO model file {path} (from {origin}) does not exist. {how}"
        )
    return path


@functools.lru_cache(maxsize=4)
def _cached_model(path: str, side: Side, mtime: float) -> ManoModel:
    return read_mano_pkl(Path(path), side)


def load_mano(mano_model: Path | None, side: Side, entry_id: str) -> ManoModel:
    """Resolve and read (cached per file and mtime) the MANO model of ``side``."""
    path = resolve_mano_file(mano_model, side, entry_id)
    try:
        return _cached_model(str(path.resolve()), side, path.stat().st_mtime)
    except SourceError as exc:
        raise SourceError(f"entry {entry_id!r}: {exc}") from exc


# ----------------------------------------------------------------------------- forward kinematics


@dataclass(frozen=True)
class ManoOutput:
    """Posed MANO hand per frame, metres, in the frame of ``transl`` / ``global_orient``."""

    vertices: np.ndarray  # (T, V, 3)
    joints16: np.ndarray  # (T, 16, 3) native order
    joints21: np.ndarray  # (T, 21, 3) OpenPose-like order (tips at 4, 8, 12, 16, 20)

    @property
    def fingertips(self) -> np.ndarray:
        """(T, 5, 3) thumb, index, middle, ring, little."""
        return self.joints21[:, list(TIPS_21)]


def finger_pose_axis_angle(
    model: ManoModel, hand_pose: np.ndarray, flat_hand_mean: bool
) -> np.ndarray:
    """(T, 45) finger axis-angles from 45 full-pose values or n <= 45 PCA coefficients per frame."""
    hand_pose = np.atleast_2d(np.asarray(hand_pose, dtype=np.float64))
    n = hand_pose.shape[1]
    if n == 45:
        aa = hand_pose.copy()
    elif 0 < n < 45:
        aa = hand_pose @ model.hands_components[:n]
    else:
        raise ValueError(
            f"hand_pose must have 45 axis-angle values or 1..44 PCA coefficients per frame, got {n}"
        )
    return aa if flat_hand_mean else aa + model.hands_mean


def forward(
    model: ManoModel,
    global_orient: np.ndarray,
    finger_pose_aa: np.ndarray,
    betas: np.ndarray | None = None,
    transl: np.ndarray | None = None,
    v_template: np.ndarray | None = None,
    tip_vertex_ids: tuple[int, ...] = TIP_VERTEX_IDS,
) -> ManoOutput:
    """Pose MANO: ``global_orient (T,3)``, ``finger_pose_aa (T,45)`` (mean already added, see
    :func:`finger_pose_axis_angle`), ``betas (B,)`` or ``(T,B)``, ``transl (T,3)``; smplx ``lbs``."""
    go = np.atleast_2d(np.asarray(global_orient, dtype=np.float64))
    fp = np.atleast_2d(np.asarray(finger_pose_aa, dtype=np.float64))
    T = go.shape[0]
    if go.shape != (T, 3) or fp.shape != (T, 45):
        raise ValueError(
            f"global_orient must be (T, 3) and finger pose (T, 45), got {go.shape} and {fp.shape}"
        )
    template = model.v_template if v_template is None else np.asarray(v_template, dtype=np.float64)
    if template.shape != model.v_template.shape:
        raise ValueError(
            f"v_template must have shape {model.v_template.shape}, got {template.shape}"
        )
    nb = model.shapedirs.shape[2]
    b = np.zeros((T, nb))
    if betas is not None:
        betas = np.asarray(betas, dtype=np.float64)
        betas = np.broadcast_to(betas, (T, betas.shape[-1])) if betas.ndim == 1 else betas
        k = min(nb, betas.shape[1])
        b[:, :k] = betas[:, :k]
    v_shaped = template[None] + np.einsum("vcb,tb->tvc", model.shapedirs, b)  # (T, V, 3)
    joints = np.einsum("jv,tvc->tjc", model.j_regressor, v_shaped)  # (T, 16, 3)

    pose = np.concatenate([go, fp], axis=1).reshape(T * NUM_JOINTS, 3)
    rots = rotvec_to_mat(pose).reshape(T, NUM_JOINTS, 3, 3)
    pose_feature = (rots[:, 1:] - np.eye(3)).reshape(T, -1)  # (T, 135)
    v_posed = v_shaped + np.einsum("vck,tk->tvc", model.posedirs, pose_feature)

    # Global transforms G_j = G_parent @ [R_j | J_j - J_parent].
    rel = joints.copy()
    rel[:, 1:] -= joints[:, model.parents[1:]]
    local = np.zeros((T, NUM_JOINTS, 4, 4))
    local[:, :, :3, :3] = rots
    local[:, :, :3, 3] = rel
    local[:, :, 3, 3] = 1.0
    glob = np.empty_like(local)
    glob[:, 0] = local[:, 0]
    for j in range(1, NUM_JOINTS):
        glob[:, j] = glob[:, model.parents[j]] @ local[:, j]
    posed_joints = glob[:, :, :3, 3].copy()
    # Skinning transforms A_j = G_j @ [I | -J_j].
    skin = glob.copy()
    skin[:, :, :3, 3] -= np.einsum("tjab,tjb->tja", glob[:, :, :3, :3], joints)
    per_vertex = np.einsum("vj,tjab->tvab", model.weights, skin)
    verts = np.einsum("tvab,tvb->tva", per_vertex[:, :, :3, :3], v_posed) + per_vertex[:, :, :3, 3]
    if transl is not None:
        tr = np.asarray(transl, dtype=np.float64).reshape(T, 1, 3)
        verts = verts + tr
        posed_joints = posed_joints + tr
    tips = verts[:, list(tip_vertex_ids)]
    j21 = np.concatenate([posed_joints, tips], axis=1)[:, list(OPENPOSE_ORDER)]
    return ManoOutput(vertices=verts, joints16=posed_joints, joints21=j21)


def rest_wrist(
    model: ManoModel, betas: np.ndarray | None = None, v_template: np.ndarray | None = None
) -> np.ndarray:
    """J0 (3,) of the shaped rest hand: the wrist joint before ``transl`` (TACO's hand_trans - this = transl)."""
    template = model.v_template if v_template is None else np.asarray(v_template, dtype=np.float64)
    v = template.copy()
    if betas is not None:
        betas = np.asarray(betas, dtype=np.float64).reshape(-1)
        k = min(model.shapedirs.shape[2], betas.size)
        v = v + model.shapedirs[:, :, :k] @ betas[:k]
    return model.j_regressor[0] @ v


__all__ = [
    "ManoModel",
    "ManoOutput",
    "read_mano_pkl",
    "resolve_mano_file",
    "load_mano",
    "forward",
    "finger_pose_axis_angle",
    "rest_wrist",
    "TIP_VERTEX_IDS",
    "TIP_VERTEX_IDS_MANOPTH",
    "OPENPOSE_ORDER",
    "TIPS_21",
    "MANO_URL",
    "MANO_ENV",
]
