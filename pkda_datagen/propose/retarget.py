"""Fingertip retargeting: the nonlinear optimisation of paper eq. 1-4.

For every frame t the robot configuration q_t minimises

    w_f * E_f + w_o * E_o + w_s * E_s

- E_f: squared distances between the human fingertips and the robot fingertip
  points, both in *world* coordinates (the paper's main term);
- E_o: squared geodesic angle between the human and robot palm frames
  (:mod:`pkda_datagen.palm`, paper A.1);
- E_s: ||q_t - q_{t-1}||^2, temporal smoothness.

Solved as damped least squares (Levenberg-Marquardt) on the stacked residuals,
with analytic MuJoCo site Jacobians (``mj_jacSite``), joint limits enforced by
projection after each step, limited fixed tendons (Adroit's J0/J1 couplings)
added as penalty residuals, and each frame warm-started from the previous one.
The first frame is initialised by aligning the robot palm frame with the human
one in closed form.

``variant: finger_wrist_vectors`` is the Table 4 ablation (AnyTeleop/DexMV
style): E_f compares wrist-to-fingertip vectors, and the robot wrist point is
pulled onto the human wrist.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np
from pydantic import BaseModel, ConfigDict
from scipy.spatial.transform import Rotation

from pkda_datagen.demo import FINGER_NAMES, Demonstration
from pkda_datagen.hands import HandSpec
from pkda_datagen.palm import palm_frame, palm_frame_angular_jacobian, so3_log


class RetargetSettings(BaseModel):
    """Weights and solver settings of the retargeting (manifest ``retarget:``)."""

    model_config = ConfigDict(extra="forbid")

    variant: Literal["world_fingertips", "finger_wrist_vectors"] = "world_fingertips"
    w_fingertip: float = 1.0
    w_palm: float = 1.0e-3
    w_smooth: float = 1.0e-3
    w_tendon: float = 10.0
    damping: float = 1.0e-6
    max_iterations: int = 8
    first_frame_iterations: int = 100
    first_frame_restarts: int = 8
    seed: int = 0
    tolerance: float = 1.0e-6


@dataclass
class RetargetResult:
    joint_names: list[str]
    q: np.ndarray                  # (T, D)
    fingertip_error_m: np.ndarray  # (T, K)
    palm_error_rad: np.ndarray     # (T,)
    seconds: float

    @property
    def frames_per_second(self) -> float:
        return self.q.shape[0] / max(self.seconds, 1e-9)


class Retargeter:
    """Retargets Demonstrations onto one hand; builds the floating-hand model once.

    Example::

        hand = load_hand("adroit")
        result = Retargeter(hand, RetargetSettings()).retarget(demo)
    """

    def __init__(self, hand: HandSpec, settings: RetargetSettings | None = None) -> None:
        self.hand = hand
        self.settings = settings or RetargetSettings()
        self.model = hand.compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        if m.nq != m.nv:
            raise ValueError("retargeting expects a hand model with hinge/slide joints only (nq == nv)")
        self.joint_names = [m.joint(j).name for j in range(m.njnt)]
        self.fingers = hand.mapped_fingers
        self.finger_index = [FINGER_NAMES.index(f) for f in self.fingers]
        self.tip_sites = [m.site(hand.tip_site(f)).id for f in self.fingers]
        self.palm_sites = [m.site(hand.palm_site(w)).id for w in ("wrist", "index_mcp", "ring_mcp")]
        limited = m.jnt_limited.astype(bool)
        self.lower = np.where(limited, m.jnt_range[:, 0], -np.inf)
        self.upper = np.where(limited, m.jnt_range[:, 1], np.inf)
        self.tendons = self._fixed_tendons()
        self.mount_dofs = [m.joint(n).id for n in hand.mount_joints]
        self._jac = np.zeros((3, m.nv))

    def _fixed_tendons(self) -> list[tuple[np.ndarray, float, float]]:
        """Limited fixed tendons as (coefficients over dofs, lower, upper)."""
        m = self.model
        out = []
        for t in range(m.ntendon):
            if not m.tendon_limited[t]:
                continue
            coef = np.zeros(m.nv)
            adr, num = m.tendon_adr[t], m.tendon_num[t]
            fixed = True
            for w in range(adr, adr + num):
                if m.wrap_type[w] != mujoco.mjtWrap.mjWRAP_JOINT:
                    fixed = False
                    break
                coef[m.jnt_dofadr[m.wrap_objid[w]]] += m.wrap_prm[w]
            if fixed:
                out.append((coef, float(m.tendon_range[t, 0]), float(m.tendon_range[t, 1])))
        return out

    # ------------------------------------------------------------------------------------
    def _forward(self, q: np.ndarray) -> None:
        self.data.qpos[:] = q
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)

    def _site_jac(self, site_id: int) -> np.ndarray:
        mujoco.mj_jacSite(self.model, self.data, self._jac, None, site_id)
        return self._jac.copy()

    def robot_palm_frame(self) -> np.ndarray:
        p = self.data.site_xpos[self.palm_sites]
        return palm_frame(p[0], p[1], p[2])

    def _residuals(self, q: np.ndarray, q_prev: np.ndarray | None, tips_h: np.ndarray,
                   palm_h: np.ndarray, wrist_h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = self.settings
        self._forward(q)
        res, jac = [], []
        sf, so = np.sqrt(s.w_fingertip), np.sqrt(s.w_palm)
        tips_r = self.data.site_xpos[self.tip_sites]
        palm_pts = self.data.site_xpos[self.palm_sites].copy()
        jac_palm = [self._site_jac(i) for i in self.palm_sites]
        if s.variant == "world_fingertips":
            for k, site in enumerate(self.tip_sites):
                res.append(sf * (tips_r[k] - tips_h[k]))
                jac.append(sf * self._site_jac(site))
        else:
            wrist_r, jac_w = palm_pts[0], jac_palm[0]
            for k, site in enumerate(self.tip_sites):
                res.append(sf * ((tips_r[k] - wrist_r) - (tips_h[k] - wrist_h)))
                jac.append(sf * (self._site_jac(site) - jac_w))
            res.append(sf * (wrist_r - wrist_h))
            jac.append(sf * jac_w)
        frame_r = palm_frame(palm_pts[0], palm_pts[1], palm_pts[2])
        rot_err = so3_log(frame_r @ palm_h.T)
        omega_jac = palm_frame_angular_jacobian(palm_pts[0], palm_pts[1], palm_pts[2], *jac_palm)
        res.append(so * rot_err)
        jac.append(so * omega_jac)
        if q_prev is not None and s.w_smooth > 0:
            ss = np.sqrt(s.w_smooth)
            res.append(ss * (q - q_prev))
            jac.append(ss * np.eye(len(q)))
        if self.tendons:
            st = np.sqrt(s.w_tendon)
            for coef, lo, hi in self.tendons:
                length = coef @ q
                viol = length - hi if length > hi else (length - lo if length < lo else 0.0)
                res.append(np.array([st * viol]))
                jac.append((st * coef if viol != 0.0 else np.zeros_like(coef))[None, :])
        return np.concatenate(res), np.vstack(jac)

    def _solve(self, q: np.ndarray, q_prev: np.ndarray | None, tips_h: np.ndarray, palm_h: np.ndarray,
               wrist_h: np.ndarray, iterations: int) -> np.ndarray:
        s = self.settings
        lam = s.damping
        r, J = self._residuals(q, q_prev, tips_h, palm_h, wrist_h)
        cost = r @ r
        for _ in range(iterations):
            H = J.T @ J
            H[np.diag_indices_from(H)] += lam + 1e-9 * np.diag(H)
            dq = -np.linalg.solve(H, J.T @ r)
            q_new = np.clip(q + dq, self.lower, self.upper)
            r_new, J_new = self._residuals(q_new, q_prev, tips_h, palm_h, wrist_h)
            cost_new = r_new @ r_new
            if cost_new <= cost:
                step = np.linalg.norm(q_new - q)
                q, r, J, cost = q_new, r_new, J_new, cost_new
                lam = max(lam * 0.3, 1e-9)
                if step < s.tolerance:
                    break
            else:
                lam *= 10.0
        return q

    def _cost(self, q, q_prev, tips_h, palm_h, wrist_h) -> float:
        r, _ = self._residuals(q, q_prev, tips_h, palm_h, wrist_h)
        return float(r @ r)

    def solve_first_frame(self, demo: Demonstration, tips_h: np.ndarray) -> np.ndarray:
        """Multi-start solve of frame 0: palm-aligned guesses with varied finger poses.

        Starts: the model's qpos0, the middle of every finger range, then seeded
        uniform samples of the finger joints; the lowest-cost solution wins.
        """
        s = self.settings
        base = self.initial_guess(demo)
        finger = np.ones(self.model.nq, dtype=bool)
        finger[self.mount_dofs] = False
        finite = finger & np.isfinite(self.lower) & np.isfinite(self.upper)
        rng = np.random.default_rng(s.seed)
        starts = [base]
        mid = base.copy()
        mid[finite] = 0.5 * (self.lower[finite] + self.upper[finite])
        starts.append(mid)
        for _ in range(max(0, s.first_frame_restarts - 2)):
            q = base.copy()
            q[finite] = rng.uniform(self.lower[finite], self.upper[finite])
            starts.append(q)
        best, best_cost = base, np.inf
        args = (None, tips_h, demo.palm_rot_world[0], demo.wrist_pos_world[0])
        for q in starts:
            q = self._solve(q, *args, s.first_frame_iterations)
            cost = self._cost(q, *args)
            if cost < best_cost:
                best, best_cost = q, cost
        return best

    def initial_guess(self, demo: Demonstration) -> np.ndarray:
        """qpos0 (clipped) with the mount aligning the robot palm frame to the human one."""
        m = self.model
        q = np.clip(m.qpos0.copy(), self.lower, self.upper)
        q[self.mount_dofs] = 0.0
        self._forward(q)
        frame0 = self.robot_palm_frame()
        rot = demo.palm_rot_world[0] @ frame0.T
        q[self.mount_dofs[3:]] = Rotation.from_matrix(rot).as_euler("XYZ")
        wrist_local = self.data.site_xpos[self.palm_sites[0]].copy()
        q[self.mount_dofs[:3]] = demo.wrist_pos_world[0] - rot @ wrist_local
        return np.clip(q, self.lower, self.upper)

    def retarget(self, demo: Demonstration) -> RetargetResult:
        s = self.settings
        T = demo.num_frames
        tips_all = demo.fingertips_world[:, self.finger_index]
        Q = np.zeros((T, self.model.nq))
        tip_err = np.zeros((T, len(self.fingers)))
        palm_err = np.zeros(T)
        start = time.perf_counter()
        q_prev = None
        for t in range(T):
            if t == 0:
                q = self.solve_first_frame(demo, tips_all[0])
            else:
                q = self._solve(q, q_prev, tips_all[t], demo.palm_rot_world[t], demo.wrist_pos_world[t],
                                s.max_iterations)
            Q[t] = q
            self._forward(q)
            tip_err[t] = np.linalg.norm(self.data.site_xpos[self.tip_sites] - tips_all[t], axis=1)
            rel = self.robot_palm_frame() @ demo.palm_rot_world[t].T
            palm_err[t] = np.linalg.norm(so3_log(rel))
            q_prev = q
        seconds = time.perf_counter() - start
        return RetargetResult(self.joint_names, Q, tip_err, palm_err, seconds)

    def fingertips_at(self, q: np.ndarray) -> np.ndarray:
        """Robot fingertip points (K, 3) in world at configuration q."""
        self._forward(q)
        return self.data.site_xpos[self.tip_sites].copy()

    def palm_at(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(wrist point, palm frame) at configuration q."""
        self._forward(q)
        return self.data.site_xpos[self.palm_sites[0]].copy(), self.robot_palm_frame()
