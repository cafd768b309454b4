"""``pkda-datagen check-hand hands/NAME.yaml``: validate a hand description.

Checks, each reported as one line with what was measured:

1. the YAML validates and the MJCF compiles on the floating wrist, every
   body/site name resolves (a wrong name fails with the valid names listed);
2. each fingertip point lies at the distal end of its finger: projected on the
   direction from the finger's first joint to the point, no geometry of the
   fingertip link reaches more than ``tip_slack_m`` beyond the point, and the
   point is within ``tip_slack_m`` of that geometry;
3. the hand holds its pose for 2 s under gravity with its targets at the
   initial pose (wrist drift and worst finger joint drift);
4. round-trip retargeting of random still poses recovers the fingertips within
   2 mm.

Example::

    pkda-datagen check-hand hands/allegro.yaml
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from pkda_datagen.errors import HandError, PkdaError
from pkda_datagen.hands import HandSpec, load_hand


@dataclass
class Check:
    name: str
    ok: bool
    detail: str

    def line(self) -> str:
        return f"[{'PASS' if self.ok else 'FAIL'}] {self.name}: {self.detail}"


@dataclass(frozen=True)
class CheckLimits:
    tip_slack_m: float = 0.015
    hold_seconds: float = 2.0
    hold_wrist_drift_m: float = 0.005
    hold_finger_drift_rad: float = 0.1
    round_trip_tip_m: float = 0.002


def _geom_points_world(model: mujoco.MjModel, data: mujoco.MjData, geom: int) -> np.ndarray:
    """Vertices (meshes) or box corners of a geom's bounding extent, in world."""
    if model.geom_type[geom] == mujoco.mjtGeom.mjGEOM_MESH:
        mesh = model.geom_dataid[geom]
        adr, num = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
        local = model.mesh_vert[adr : adr + num]
    else:
        half = model.geom_aabb[geom][3:]
        center = model.geom_aabb[geom][:3]
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        local = center + signs * half
    rot = data.geom_xmat[geom].reshape(3, 3)
    return local @ rot.T + data.geom_xpos[geom]


def _fingertip_checks(hand: HandSpec, model: mujoco.MjModel, limits: CheckLimits) -> list[Check]:
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    checks = []
    for finger in hand.mapped_fingers:
        site = model.site(hand.tip_site(finger)).id
        body = int(model.site_bodyid[site])
        link = body if model.body_jntnum[body] else int(model.body_parentid[body])
        bodies = {link} | {
            c
            for c in range(model.nbody)
            if model.body_parentid[c] == link and not model.body_jntnum[c]
        }
        geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] in bodies]
        point = data.site_xpos[site]
        # the finger's first joint: walk up while the parent chain has joints and is not the palm/mount
        chain, b = [], link
        while b > 0 and model.body_jntnum[b] and not model.body(b).name.endswith(("wrist", "palm")):
            chain.append(b)
            b = int(model.body_parentid[b])
        root = chain[-1] if chain else link
        origin = data.xanchor[model.body_jntadr[root]]
        direction = point - origin
        length = np.linalg.norm(direction)
        if not geoms or length < 1e-6:
            checks.append(
                Check(
                    f"fingertip {finger}", False, f"link {model.body(link).name!r} has no geometry"
                )
            )
            continue
        direction /= length
        pts = np.vstack([_geom_points_world(model, data, g) for g in geoms])
        beyond = float(np.max((pts - point) @ direction))
        gap = float(np.min(np.linalg.norm(pts - point, axis=1)))
        ok = beyond <= limits.tip_slack_m and gap <= limits.tip_slack_m
        checks.append(
            Check(
                f"fingertip {finger}",
                ok,
                f"{hand.tip_site(finger)} on {model.body(body).name}: geometry extends {1000 * beyond:.1f} mm beyond "
                f"the point, nearest geometry {1000 * gap:.1f} mm away (limit {1000 * limits.tip_slack_m:.0f} mm)",
            )
        )
    return checks


def _hold_check(hand: HandSpec, model: mujoco.MjModel, limits: CheckLimits) -> Check:
    data = mujoco.MjData(model)
    lower, upper = model.jnt_range[:, 0], model.jnt_range[:, 1]
    limited = model.jnt_limited.astype(bool)
    q0 = np.where(limited, np.clip(model.qpos0, lower, upper), model.qpos0)
    mount = [model.joint(n).id for n in hand.mount_joints]
    q0[mount[:3]] = [0.0, 0.0, 0.5]  # well above anything
    data.qpos[:] = q0
    mujoco.mj_forward(model, data)
    for a in range(model.nu):
        if model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT:
            data.ctrl[a] = data.qpos[model.jnt_qposadr[model.actuator_trnid[a, 0]]]
    start = data.qpos.copy()
    worst_wrist = worst_finger = 0.0
    for _ in range(int(limits.hold_seconds / model.opt.timestep)):
        mujoco.mj_step(model, data)
        if not np.all(np.isfinite(data.qpos)):
            return Check("hold under gravity", False, "simulation diverged")
        worst_wrist = max(
            worst_wrist, float(np.linalg.norm(data.qpos[mount[:3]] - start[mount[:3]]))
        )
        finger = np.ones(model.nq, bool)
        finger[mount] = False
        worst_finger = max(worst_finger, float(np.abs(data.qpos[finger] - start[finger]).max()))
    ok = worst_wrist <= limits.hold_wrist_drift_m and worst_finger <= limits.hold_finger_drift_rad
    return Check(
        "hold under gravity",
        ok,
        f"{limits.hold_seconds:g} s: wrist drift {1000 * worst_wrist:.2f} mm (limit "
        f"{1000 * limits.hold_wrist_drift_m:.0f}), worst finger joint {worst_finger:.3f} rad "
        f"(limit {limits.hold_finger_drift_rad:g})",
    )


def _round_trip_check(hand: HandSpec, limits: CheckLimits) -> Check:
    from pkda_datagen.propose.retarget import Retargeter
    from pkda_datagen.propose.roundtrip import still_pose_errors

    tip, palm = still_pose_errors(Retargeter(hand))
    return Check(
        "round-trip retargeting",
        tip <= limits.round_trip_tip_m,
        f"worst fingertip {1000 * tip:.3f} mm (limit {1000 * limits.round_trip_tip_m:g}), "
        f"worst palm {np.degrees(palm):.2f} deg over 3 random poses",
    )


def check_hand(name_or_path: str, limits: CheckLimits | None = None) -> list[Check]:
    limits = limits or CheckLimits()
    try:
        hand = load_hand(name_or_path)
        model = hand.compile()
    except PkdaError as exc:
        return [Check("model and names", False, str(exc))]
    except ValueError as exc:  # MuJoCo compile errors
        return [Check("model and names", False, f"{name_or_path}: MJCF does not compile: {exc}")]
    checks = [
        Check(
            "model and names",
            True,
            f"{hand.model_file.name}: nq {model.nq}, nu {model.nu}, fingers {', '.join(hand.mapped_fingers)}"
            + (
                f" (left out: {', '.join(hand.config.fingers_left_out)})"
                if hand.config.fingers_left_out
                else ""
            ),
        )
    ]
    checks += _fingertip_checks(hand, model, limits)
    checks.append(_hold_check(hand, model, limits))
    checks.append(_round_trip_check(hand, limits))
    return checks


def main(paths: list[str]) -> int:
    failed = 0
    for path in paths:
        print(f"check-hand {path}")
        for check in check_hand(path):
            print("  " + check.line())
            failed += not check.ok
    return 1 if failed else 0


__all__ = ["Check", "CheckLimits", "check_hand", "main", "HandError"]
