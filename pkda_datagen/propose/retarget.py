"""Fingertip retargeting: the nonlinear optimisation of paper eq. 1-4.

For every frame t the robot configuration q_t minimises

    w_f * E_f + w_o * E_o + w_s * E_s

- E_f: squared distances between the human fingertips and the robot fingertip
  points, both in *world* coordinates (the paper's main term);
- E_o: squared geodesic angle between the human and robot palm frames
  (:mod:`pkda_datagen.palm`, paper A.1);
- E_s: ||q_t - q_{t-1}||^2, temporal smoothness.

Solver choices:

- Damped least squares (Levenberg-Marquardt) on the stacked residuals, with
  analytic MuJoCo site Jacobians (``mj_jacSite``) written straight into a
  preallocated Jacobian; joint limits enforced by projection after each step.
- Limited fixed tendons (Adroit's J0/J1 couplings) are penalty residuals,
  evaluated as one matrix product.
- E_s has a constant Jacobian (the identity), so it enters the normal equations
  directly (``H += w_s I``) instead of as nv extra residual rows.
- A trial step only runs forward kinematics; Jacobians are computed once a step
  is accepted.  A frame stops early when the step or the relative cost decrease
  falls below the tolerances.
- Each frame is warm-started from the previous one.  Frame 0 starts from the
  closed-form palm alignment plus varied finger poses: every start gets a short
  screening solve, and only the best ones are refined to convergence.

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
from pydantic import BaseModel, ConfigDict, Field

from pkda_datagen.demo import FINGER_NAMES, Demonstration
from pkda_datagen.errors import HandError
from pkda_datagen.hands import HandSpec
from pkda_datagen.palm import palm_angular_map, palm_frame, so3_log
from pkda_datagen.poses import mat_to_euler_xyz


class RetargetSettings(BaseModel):
    """Weights and solver settings of the retargeting (manifest ``retarget:``).

    ``first_frame_restarts`` starts are each solved for
    ``first_frame_screen_iterations``; the ``first_frame_refine`` cheapest are then
    solved on to ``first_frame_iterations``.  ``tolerance`` stops a frame when the
    step norm falls below it, ``cost_tolerance`` when an accepted step lowers the
    cost by less than that fraction.
    """

    model_config = ConfigDict(extra="forbid")

    variant: Literal["world_fingertips", "finger_wrist_vectors"] = "world_fingertips"
    w_fingertip: float = Field(default=1.0, ge=0, le=1e6)
    w_palm: float = Field(default=1.0e-3, ge=0, le=1e6)
    w_smooth: float = Field(default=1.0e-3, ge=0, le=1e6)
    w_tendon: float = Field(default=10.0, ge=0, le=1e6)
    damping: float = Field(default=1.0e-6, ge=0, le=1e3)
    max_iterations: int = Field(default=8, ge=1, le=10_000)
    first_frame_iterations: int = Field(default=100, ge=1, le=100_000)
    first_frame_restarts: int = Field(default=8, ge=1, le=1_000)
    first_frame_screen_iterations: int = Field(default=15, ge=1, le=100_000)
    first_frame_refine: int = Field(default=2, ge=1, le=1_000)
    seed: int = Field(default=0, ge=0, le=2**32 - 1)
    tolerance: float = Field(default=1.0e-6, gt=0, le=1.0)
    cost_tolerance: float = Field(default=1.0e-3, gt=0, le=1.0)
    # ours, off by default (None: the paper's retargeting): after retargeting, move the finger joints
    # of each frame until no hand link is deeper than this in the object at the demonstration's pose
    # (propose.clearance)
    max_object_penetration_m: float | None = Field(default=None, ge=0, le=0.05)


@dataclass
class RetargetResult:
    joint_names: list[str]
    q: np.ndarray  # (T, D)
    fingertip_error_m: np.ndarray  # (T, K)
    palm_error_rad: np.ndarray  # (T,)
    seconds: float

    @property
    def frames_per_second(self) -> float:
        return self.q.shape[0] / max(self.seconds, 1e-9)


@dataclass
class _Target:
    """What one frame's robot configuration should match."""

    tips: np.ndarray  # (K, 3) human fingertips, mapped fingers only
    palm_rot: np.ndarray  # (3, 3) human palm frame
    wrist: np.ndarray  # (3,) human wrist point
    q_prev: np.ndarray | None  # previous frame's solution (E_s), None on frame 0


def fixed_tendon_matrix(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Limited fixed tendons as (coefficients (n, nv), lower (n,), upper (n,)).

    A fixed tendon's length is linear in the joint positions; tendons with any
    non-joint wrap (spatial tendons) are skipped.
    """
    rows, lower, upper = [], [], []
    for t in range(model.ntendon):
        if not model.tendon_limited[t]:
            continue
        adr, num = model.tendon_adr[t], model.tendon_num[t]
        wraps = range(adr, adr + num)
        if any(model.wrap_type[w] != mujoco.mjtWrap.mjWRAP_JOINT for w in wraps):
            continue
        coef = np.zeros(model.nv)
        for w in wraps:
            coef[model.jnt_dofadr[model.wrap_objid[w]]] += model.wrap_prm[w]
        rows.append(coef)
        lower.append(model.tendon_range[t, 0])
        upper.append(model.tendon_range[t, 1])
    if not rows:
        return np.zeros((0, model.nv)), np.zeros(0), np.zeros(0)
    return np.array(rows), np.array(lower), np.array(upper)


class Retargeter:
    """Retargets Demonstrations onto one hand; builds the floating-hand model once.

    Not thread-safe: the MuJoCo data and the residual/Jacobian buffers are reused.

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
            raise HandError(
                f"{hand.yaml_path}: retargeting expects hinge/slide joints only (nq == nv)"
            )
        self.joint_names = [m.joint(j).name for j in range(m.njnt)]
        self.fingers = hand.mapped_fingers
        self.finger_index = [FINGER_NAMES.index(f) for f in self.fingers]
        self.tip_sites = [m.site(hand.tip_site(f)).id for f in self.fingers]
        self.palm_sites = [m.site(hand.palm_site(w)).id for w in ("wrist", "index_mcp", "ring_mcp")]
        limited = m.jnt_limited.astype(bool)
        self.lower = np.where(limited, m.jnt_range[:, 0], -np.inf)
        self.upper = np.where(limited, m.jnt_range[:, 1], np.inf)
        self.tendon_coef, self.tendon_lower, self.tendon_upper = fixed_tendon_matrix(m)
        self.mount_dofs = [m.joint(n).id for n in hand.mount_joints]
        self._allocate()

    # --- buffers ------------------------------------------------------------------------
    def _allocate(self) -> None:
        """Residual layout: fingertips (3K), [wrist (3)], palm rotation (3), tendons (n)."""
        nv, k = self.model.nv, len(self.tip_sites)
        wrist_rows = 3 if self.settings.variant == "finger_wrist_vectors" else 0
        self._tip_rows = slice(0, 3 * k)
        self._wrist_rows = slice(3 * k, 3 * k + wrist_rows)
        start = 3 * k + wrist_rows
        self._palm_rows = slice(start, start + 3)
        self._tendon_rows = slice(start + 3, start + 3 + len(self.tendon_lower))
        size = self._tendon_rows.stop
        self._r = np.zeros(size)
        self._r_trial = np.zeros(size)
        self._J = np.zeros((size, nv))
        self._jac_palm = np.zeros((3, 3, nv))
        self._jac_tip = np.zeros((3, nv))
        self._tendon_active = np.zeros(len(self.tendon_lower), dtype=bool)
        self._diag = np.diag_indices(nv)

    # --- kinematics ---------------------------------------------------------------------
    def _forward(self, q: np.ndarray) -> None:
        self.data.qpos[:] = q
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)

    def robot_palm_frame(self) -> np.ndarray:
        p = self.data.site_xpos[self.palm_sites]
        return palm_frame(p[0], p[1], p[2])

    # --- objective ----------------------------------------------------------------------
    def _evaluate(self, q: np.ndarray, target: _Target, r: np.ndarray) -> float:
        """Forward kinematics at q, residuals into ``r``; returns the total cost."""
        s = self.settings
        self._forward(q)
        xpos = self.data.site_xpos
        sf = np.sqrt(s.w_fingertip)
        tips = xpos[self.tip_sites]
        palm_pts = xpos[self.palm_sites]
        if s.variant == "world_fingertips":
            r[self._tip_rows] = (sf * (tips - target.tips)).ravel()
        else:
            wrist = palm_pts[0]
            r[self._tip_rows] = (sf * ((tips - wrist) - (target.tips - target.wrist))).ravel()
            r[self._wrist_rows] = sf * (wrist - target.wrist)
        frame = palm_frame(palm_pts[0], palm_pts[1], palm_pts[2])
        r[self._palm_rows] = np.sqrt(s.w_palm) * so3_log(frame @ target.palm_rot.T)
        if self.tendon_lower.size:
            length = self.tendon_coef @ q
            viol = np.minimum(length - self.tendon_lower, 0.0) + np.maximum(
                length - self.tendon_upper, 0.0
            )
            self._tendon_active = viol != 0.0
            r[self._tendon_rows] = np.sqrt(s.w_tendon) * viol
        cost = float(r @ r)
        if target.q_prev is not None and s.w_smooth > 0:
            dq = q - target.q_prev
            cost += s.w_smooth * float(dq @ dq)
        return cost

    def _jacobian(self) -> None:
        """Jacobian of the residuals at the last evaluated q (data and tendon state)."""
        s = self.settings
        m, d, J = self.model, self.data, self._J
        sf = np.sqrt(s.w_fingertip)
        for i, site in enumerate(self.palm_sites):
            mujoco.mj_jacSite(m, d, self._jac_palm[i], None, site)
        jac_w = self._jac_palm[0]
        vectors = s.variant == "finger_wrist_vectors"
        for k, site in enumerate(self.tip_sites):
            mujoco.mj_jacSite(m, d, self._jac_tip, None, site)
            J[3 * k : 3 * k + 3] = sf * (self._jac_tip - jac_w) if vectors else sf * self._jac_tip
        if vectors:
            J[self._wrist_rows] = sf * jac_w
        p = d.site_xpos[self.palm_sites]
        # d log(R_r R_h^T) ~ omega for small errors: the palm residual's Jacobian is
        # the palm frame's angular Jacobian, a (3, 9) map of the palm points' Jacobians.
        angular = palm_angular_map(p[0], p[1], p[2])
        J[self._palm_rows] = np.sqrt(s.w_palm) * (angular @ self._jac_palm.reshape(9, -1))
        if self.tendon_lower.size:
            J[self._tendon_rows] = (
                np.sqrt(s.w_tendon) * self.tendon_coef * self._tendon_active[:, None]
            )

    def _step(self, q: np.ndarray, H: np.ndarray, g: np.ndarray) -> np.ndarray:
        """Damped Gauss-Newton step -H^-1 g with the joints held that sit on a limit and
        whose descent direction points out of it (an active set): clipping a full step
        instead distorts it, and the solver then crawls along the limits."""
        held = ((q <= self.lower) & (g > 0.0)) | ((q >= self.upper) & (g < 0.0))
        if not held.any():
            return -np.linalg.solve(H, g)
        free = ~held
        step = np.zeros_like(q)
        step[free] = -np.linalg.solve(H[np.ix_(free, free)], g[free])
        return step

    def _solve(self, q: np.ndarray, target: _Target, iterations: int) -> tuple[np.ndarray, float]:
        """Levenberg-Marquardt from q; returns (solution, its cost)."""
        s = self.settings
        smooth = target.q_prev is not None and s.w_smooth > 0
        lam = s.damping
        cost = self._evaluate(q, target, self._r)
        self._jacobian()
        for _ in range(iterations):
            J, r = self._J, self._r
            H = J.T @ J
            g = J.T @ r
            if smooth:
                H[self._diag] += s.w_smooth
                g += s.w_smooth * (q - target.q_prev)
            H[self._diag] += lam + 1e-9 * H[self._diag]
            q_new = np.clip(q + self._step(q, H, g), self.lower, self.upper)
            cost_new = self._evaluate(q_new, target, self._r_trial)
            if cost_new > cost:
                lam *= 10.0
                continue
            step = float(np.linalg.norm(q_new - q))
            decrease = cost - cost_new
            self._r, self._r_trial = self._r_trial, self._r
            q, cost_old, cost = q_new, cost, cost_new
            lam = max(lam * 0.3, 1e-9)
            if step < s.tolerance or decrease <= s.cost_tolerance * cost_old:
                break
            self._jacobian()
        return q, cost

    # --- frames -------------------------------------------------------------------------
    def _target(self, demo: Demonstration, t: int, q_prev: np.ndarray | None) -> _Target:
        return _Target(
            tips=demo.fingertips_world[t, self.finger_index],
            palm_rot=demo.palm_rot_world[t],
            wrist=demo.wrist_pos_world[t],
            q_prev=q_prev,
        )

    def first_frame_starts(self, demo: Demonstration) -> list[np.ndarray]:
        """Starts for frame 0, all with the palm-aligned mount of :meth:`initial_guess`.

        The model's qpos0, the middle of every finger range, then seeded uniform
        samples of the finger joints (``first_frame_restarts`` in all, at least 1).
        """
        s = self.settings
        base = self.initial_guess(demo)
        finger = np.ones(self.model.nq, dtype=bool)
        finger[self.mount_dofs] = False
        finite = finger & np.isfinite(self.lower) & np.isfinite(self.upper)
        starts = [base]
        if s.first_frame_restarts >= 2:
            mid = base.copy()
            mid[finite] = 0.5 * (self.lower[finite] + self.upper[finite])
            starts.append(mid)
        rng = np.random.default_rng(s.seed)
        for _ in range(s.first_frame_restarts - len(starts)):
            q = base.copy()
            q[finite] = rng.uniform(self.lower[finite], self.upper[finite])
            starts.append(q)
        return starts

    def solve_first_frame(self, demo: Demonstration) -> np.ndarray:
        """Multi-start solve of frame 0: screen every start briefly, refine the best."""
        s = self.settings
        target = self._target(demo, 0, None)
        screen = min(s.first_frame_screen_iterations, s.first_frame_iterations)
        screened = [self._solve(q, target, screen) for q in self.first_frame_starts(demo)]
        screened.sort(key=lambda qc: qc[1])
        refined = [
            self._solve(q, target, s.first_frame_iterations - screen)
            for q, _ in screened[: max(1, s.first_frame_refine)]
        ]
        return min(refined, key=lambda qc: qc[1])[0]

    def initial_guess(self, demo: Demonstration) -> np.ndarray:
        """qpos0 (clipped) with the mount aligning the robot palm frame to the human one."""
        m = self.model
        q = np.clip(m.qpos0.copy(), self.lower, self.upper)
        q[self.mount_dofs] = 0.0
        self._forward(q)
        frame0 = self.robot_palm_frame()
        rot = demo.palm_rot_world[0] @ frame0.T
        # Mount hinges x, y, z in a chain: R = Rx Ry Rz, i.e. intrinsic XYZ Euler angles.
        q[self.mount_dofs[3:]] = mat_to_euler_xyz(rot)
        wrist_local = self.data.site_xpos[self.palm_sites[0]].copy()
        q[self.mount_dofs[:3]] = demo.wrist_pos_world[0] - rot @ wrist_local
        return np.clip(q, self.lower, self.upper)

    def retarget(self, demo: Demonstration) -> RetargetResult:
        s = self.settings
        T = demo.num_frames
        Q = np.zeros((T, self.model.nq))
        tip_err = np.zeros((T, len(self.fingers)))
        palm_err = np.zeros(T)
        start = time.perf_counter()
        q = self.solve_first_frame(demo)
        for t in range(T):
            if t > 0:
                q, _ = self._solve(q, self._target(demo, t, Q[t - 1]), s.max_iterations)
            Q[t] = q
            self._forward(q)
            tip_err[t] = np.linalg.norm(
                self.data.site_xpos[self.tip_sites] - demo.fingertips_world[t, self.finger_index],
                axis=1,
            )
            palm_err[t] = np.linalg.norm(
                so3_log(self.robot_palm_frame() @ demo.palm_rot_world[t].T)
            )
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
