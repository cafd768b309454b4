"""Tiny synthetic data in the documented on-disk layouts (never real licensed data).

The MANO-like model is a rigid toy hand: 16 joints laid out like a flat right
hand (fingers along +x, thumb toward +y, palm normal +z), every vertex skinned
to one joint with weight 1, ``J_regressor`` the mean of each joint's vertices
(so J equals the joint layout exactly), and the five fingertip vertices
(smplx ids 744, 320, 443, 554, 671) placed at the finger ends.  It is written
like the official file: a Python-2-style pickle with ``chumpy.ch.Ch`` objects
for ``shapedirs``/``posedirs`` and a scipy sparse ``J_regressor``.
"""

from __future__ import annotations

import pickle
import sys
import types
from pathlib import Path

import numpy as np
import scipy.sparse
import trimesh

V = 778
PARENTS = np.array([-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14])
JOINTS = np.array(
    [
        [0.0, 0.0, 0.0],
        [0.09, 0.02, 0.0],
        [0.12, 0.02, 0.0],
        [0.14, 0.02, 0.0],  # index
        [0.095, 0.0, 0.0],
        [0.13, 0.0, 0.0],
        [0.155, 0.0, 0.0],  # middle
        [0.08, -0.04, 0.0],
        [0.10, -0.04, 0.0],
        [0.115, -0.04, 0.0],  # little
        [0.09, -0.02, 0.0],
        [0.12, -0.02, 0.0],
        [0.14, -0.02, 0.0],  # ring
        [0.03, 0.04, 0.0],
        [0.05, 0.06, 0.0],
        [0.07, 0.075, 0.0],  # thumb
    ]
)
#: (vertex id, position, distal joint) of the tips, thumb..little.
TIPS = (
    (744, [0.09, 0.085, 0.0], 15),
    (320, [0.16, 0.02, 0.0], 3),
    (443, [0.175, 0.0, 0.0], 6),
    (554, [0.16, -0.02, 0.0], 12),
    (671, [0.13, -0.04, 0.0], 9),
)


def toy_mano_arrays(seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    owner = np.arange(V) % 16
    tip_ids = [t[0] for t in TIPS]
    for vid, _, j in TIPS:
        owner[vid] = j
    offsets = rng.uniform(-0.004, 0.004, (V, 3))
    v = JOINTS[owner] + offsets
    for vid, pos, _ in TIPS:
        v[vid] = pos
    body = np.ones(V, bool)
    body[tip_ids] = False
    reg = np.zeros((16, V))
    for j in range(16):
        members = np.flatnonzero((owner == j) & body)
        v[members] -= (
            v[members].mean(axis=0) - JOINTS[j]
        )  # the mean of each group is exactly the joint
        reg[j, members] = 1.0 / members.size
    weights = np.zeros((V, 16))
    weights[np.arange(V), owner] = 1.0
    comps, _ = np.linalg.qr(rng.normal(size=(45, 45)))
    kintree = np.stack([PARENTS, np.arange(16)]).astype(
        np.uint32
    )  # root parent -> 4294967295 as in the official file
    return {
        "v_template": v,
        "shapedirs": rng.normal(scale=0.002, size=(V, 3, 10)),
        "posedirs": rng.normal(scale=0.0001, size=(V, 3, 135)),
        "J_regressor": reg,
        "weights": weights,
        "kintree_table": kintree,
        "hands_components": comps,
        "hands_mean": rng.normal(scale=0.1, size=45),
        "f": np.array([[i, i + 1, i + 2] for i in range(V - 2)], dtype=np.uint32),
    }


def write_mano_pkl(path: Path, arrays: dict | None = None, chumpy: bool = True) -> dict:
    """Write the toy model like the official pkl (chumpy arrays, sparse regressor) and return its arrays."""
    arrays = toy_mano_arrays() if arrays is None else arrays
    data = dict(arrays)
    data["J_regressor"] = scipy.sparse.csc_matrix(arrays["J_regressor"])
    data["bs_style"], data["bs_type"] = "lbs", "lrotmin"
    fake = None
    if chumpy:
        fake = types.ModuleType("chumpy")
        ch_mod = types.ModuleType("chumpy.ch")

        class Ch:  # what chumpy's Ch pickles: its __dict__ minus _parents/_cache, the value under 'x'
            def __getstate__(self):
                return dict(self.__dict__)

        Ch.__module__, Ch.__qualname__ = "chumpy.ch", "Ch"
        ch_mod.Ch = Ch
        fake.ch = ch_mod
        sys.modules["chumpy"], sys.modules["chumpy.ch"] = fake, ch_mod
        for key in ("shapedirs", "posedirs"):
            obj = Ch()
            obj.__dict__.update(
                {"x": arrays[key], "_dirty_vars": set(), "_itr": None, "_depends_on_deps": {}}
            )
            data[key] = obj
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "wb") as f:
            pickle.dump(data, f, protocol=2)
    finally:
        if fake is not None:
            del sys.modules["chumpy"], sys.modules["chumpy.ch"]
    return arrays


def box_mesh(extents=(0.06, 0.06, 0.10)) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=extents)


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def rigid_hand_joints21(
    arrays: dict, rot: np.ndarray, transl: np.ndarray, template: np.ndarray | None = None
) -> np.ndarray:
    """Expected 21 joints of the toy hand with zero finger pose: R (p - J0) + J0 + transl, OpenPose order."""
    v = arrays["v_template"] if template is None else template
    J = arrays["J_regressor"] @ v
    pts = np.concatenate([J, v[[t[0] for t in TIPS]]])
    order = [0, 13, 14, 15, 16, 1, 2, 3, 17, 4, 5, 6, 18, 10, 11, 12, 19, 7, 8, 9, 20]
    return (pts[order] - J[0]) @ rot.T + J[0] + transl
