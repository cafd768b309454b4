"""Wrist Trajectory Planner: frames, composition order and the mount's Euler chain."""

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pkda_datagen.hands import load_hand
from pkda_datagen.plan import (
    PlannerSettings,
    WristTrajectoryPlanner,
    mount_joints,
    mount_pose,
    object_pose_matrix,
    pose_inverse,
    tracked_mount_joints,
)


def quat(rot: Rotation) -> np.ndarray:
    return rot.as_quat()[[3, 0, 1, 2]]


def test_mount_pose_matches_the_compiled_mount_chain():
    hand = load_hand("adroit")
    model = hand.compile()
    data = mujoco.MjData(model)
    q = np.array([0.1, -0.2, 0.3, 0.4, -0.7, 1.2])
    for name, value in zip(hand.mount_joints, q):
        data.qpos[model.jnt_qposadr[model.joint(name).id]] = value
    mujoco.mj_kinematics(model, data)
    body = model.body("wrist_mount").id
    T = mount_pose(q)
    np.testing.assert_allclose(data.xpos[body], T[:3, 3], atol=1e-12)
    np.testing.assert_allclose(data.xmat[body].reshape(3, 3), T[:3, :3], atol=1e-12)
    np.testing.assert_allclose(mount_joints(T, q), q, atol=1e-9)


def test_mount_joints_stay_on_the_branch_nearest_the_previous_target():
    q = np.array([0, 0, 0, 3.1, 0.2, -3.1])
    T = mount_pose(q)
    near = mount_joints(T, q + np.array([0, 0, 0, 0.01, 0, -0.01]))
    np.testing.assert_allclose(near, q, atol=1e-9)
    wrapped = mount_joints(T, np.array([0, 0, 0, 3.1 + 2 * np.pi, 0.2, -3.1]))
    np.testing.assert_allclose(wrapped[3], 3.1 + 2 * np.pi, atol=1e-9)
    np.testing.assert_allclose(mount_pose(wrapped), T, atol=1e-9)


def _rotation_error_deg(q_mount: np.ndarray, T: np.ndarray) -> float:
    return float(
        np.degrees(Rotation.from_matrix(T[:3, :3] @ mount_pose(q_mount)[:3, :3].T).magnitude())
    )


def test_tracked_mount_joints_are_the_exact_branch_away_from_the_singularity():
    previous = np.array([0.1, -0.2, 0.3, 0.3, -0.5, 1.0])
    step = np.array([0.01, 0.0, -0.02, 0.03, -0.02, 0.04])
    T = mount_pose(previous + step)
    exact = mount_joints(T, previous)
    np.testing.assert_allclose(tracked_mount_joints(T, previous, None), exact)
    np.testing.assert_allclose(tracked_mount_joints(T, previous, 1e-4), exact, atol=1e-7)
    damped = tracked_mount_joints(T, previous, 0.1)
    np.testing.assert_allclose(damped[:3], exact[:3])  # the translation is exact
    # a lag of about damping^2 of the step, not more
    assert np.abs(damped[3:] - exact[3:]).max() < 0.03 * np.abs(step[3:]).max()


def test_tracked_mount_joints_do_not_jump_near_the_singularity_and_catch_up():
    # the y hinge near -90 deg: a 4.8 deg turn of the wrist moves the exact x and z hinges 0.6 rad
    previous = np.array([0.0, 0.0, 0.0, -0.622, -1.509, -2.224])
    T = mount_pose(np.array([0.0, 0.0, 0.0, -1.242, -1.525, -2.768]))
    exact = mount_joints(T, previous)
    assert np.abs(exact[3:] - previous[3:]).max() > 0.5
    q = tracked_mount_joints(T, previous, 0.1)
    assert np.abs(q[3:] - previous[3:]).max() < 0.15
    assert _rotation_error_deg(q, T) < _rotation_error_deg(previous, T)
    for _ in range(50):  # the target held: the hinges reach it over the next steps
        q = tracked_mount_joints(T, q, 0.1)
    assert _rotation_error_deg(q, T) < 0.05


def test_wrist_keeps_its_pose_relative_to_the_object():
    rng = np.random.default_rng(1)
    S = 40
    rots = Rotation.from_rotvec(np.linspace(0, 1, S)[:, None] * np.array([0.3, -0.5, 0.9]))
    ref_pos = np.stack([np.linspace(0, 0.2, S), np.zeros(S), np.linspace(0.05, 0.3, S)], 1)
    ref_quat = np.stack([quat(r) for r in rots])
    g = 5
    o_grasp = object_pose_matrix(
        ref_pos[g], ref_quat[g]
    )  # simulated object exactly on the reference
    T_grasp = mount_pose(np.concatenate([rng.normal(size=3) * 0.1, rng.normal(size=3)]))
    planner = WristTrajectoryPlanner(
        ref_pos, ref_quat, 50.0, g, T_grasp, o_grasp, PlannerSettings(blend_s=0.0)
    )
    relative = pose_inverse(o_grasp) @ T_grasp
    for t in (g, 12, 30, S - 1):
        T_t = planner.wrist_pose(t)
        np.testing.assert_allclose(
            pose_inverse(object_pose_matrix(ref_pos[t], ref_quat[t])) @ T_t, relative, atol=1e-9
        )
    np.testing.assert_allclose(planner.wrist_pose(g), T_grasp, atol=1e-9)
    # the paper's form o_t (T_grasp^-1 o_grasp)^-1
    t = 20
    paper = object_pose_matrix(ref_pos[t], ref_quat[t]) @ np.linalg.inv(
        np.linalg.inv(T_grasp) @ o_grasp
    )
    np.testing.assert_allclose(planner.wrist_pose(t), paper, atol=1e-9)


def test_handover_offset_is_blended_out():
    S = 60
    ref_pos = np.stack([np.zeros(S), np.zeros(S), np.linspace(0.0, 0.3, S)], 1)
    ref_quat = np.tile([1.0, 0, 0, 0], (S, 1))
    g = 10
    o_sim = object_pose_matrix(
        ref_pos[g] + np.array([0.02, 0, -0.01]), ref_quat[g]
    )  # lags the reference
    T_grasp = mount_pose(np.array([0.05, 0.0, 0.2, 0.0, 1.0, 0.0]))
    planner = WristTrajectoryPlanner(
        ref_pos, ref_quat, 50.0, g, T_grasp, o_sim, PlannerSettings(blend_s=0.2)
    )
    np.testing.assert_allclose(
        planner.wrist_pose(g), T_grasp, atol=1e-12
    )  # continuous at the hand-over
    after = g + 10  # 0.2 s at 50 Hz: the paper's formula from here on
    paper = object_pose_matrix(ref_pos[after], ref_quat[after]) @ pose_inverse(o_sim) @ T_grasp
    np.testing.assert_allclose(planner.wrist_pose(after), paper, atol=1e-12)
    half = (
        g + 5
    )  # half way through the blend, half the offset (identity rotations: a pure translation)
    paper_half = object_pose_matrix(ref_pos[half], ref_quat[half]) @ pose_inverse(o_sim) @ T_grasp
    np.testing.assert_allclose(
        planner.wrist_pose(half)[:3, 3] - paper_half[:3, 3], [0.01, 0.0, -0.005], atol=1e-12
    )
    with pytest.raises(Exception):
        PlannerSettings(blend_s=-1)


def _held_object(
    planner: WristTrajectoryPlanner, T_grasp: np.ndarray, o_grasp: np.ndarray, t: int
) -> np.ndarray:
    """The object pose the planned wrist pose implies, the grasp (o_grasp^-1 T_grasp) held fixed."""
    return planner.wrist_pose(t) @ pose_inverse(T_grasp) @ o_grasp


def test_rotation_offset_kept_or_blended_out():
    S = 60
    g = 10
    rots = Rotation.from_rotvec(
        np.linspace(0, 1, S)[:, None] * np.array([0.0, 0.8, 0.4])
    )  # tilt and turn
    ref_pos = np.stack([np.linspace(0, 0.1, S), np.zeros(S), np.linspace(0.0, 0.3, S)], 1)
    ref_quat = np.stack([quat(r) for r in rots])
    grasp_rot = rots[g] * Rotation.from_rotvec([2.5, 0.0, 0.0])  # held ~143 deg off the reference
    o_sim = object_pose_matrix(ref_pos[g] + np.array([0.01, 0.0, -0.01]), quat(grasp_rot))
    T_grasp = mount_pose(np.array([0.05, 0.0, 0.2, 0.3, 0.2, 0.1]))
    kept = WristTrajectoryPlanner(
        ref_pos,
        ref_quat,
        50.0,
        g,
        T_grasp,
        o_sim,
        PlannerSettings(blend_s=0.2, rotation_offset="keep"),
    )
    blended = WristTrajectoryPlanner(
        ref_pos,
        ref_quat,
        50.0,
        g,
        T_grasp,
        o_sim,
        PlannerSettings(blend_s=0.2, rotation_offset="blend"),
    )
    for planner in (kept, blended):
        np.testing.assert_allclose(
            planner.wrist_pose(g), T_grasp, atol=1e-12
        )  # continuous at the hand-over
    for t in (g + 10, 35, S - 1):  # after the blend: on the reference's position either way
        ref = object_pose_matrix(ref_pos[t], ref_quat[t])
        for planner in (kept, blended):
            np.testing.assert_allclose(
                _held_object(planner, T_grasp, o_sim, t)[:3, 3], ref[:3, 3], atol=1e-12
            )
        # blend: on the reference's orientation; keep: the reference's world-frame rotation since the hand-over
        np.testing.assert_allclose(
            _held_object(blended, T_grasp, o_sim, t)[:3, :3], ref[:3, :3], atol=1e-12
        )
        turned = ref[:3, :3] @ rots[g].as_matrix().T
        np.testing.assert_allclose(
            _held_object(kept, T_grasp, o_sim, t)[:3, :3], turned @ o_sim[:3, :3], atol=1e-12
        )
    with pytest.raises(Exception):
        PlannerSettings(rotation_offset="snap")


def _still_reference(S: int, g: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A reference object resting at the origin, the simulated one held 120 deg off it about z at
    the hand-over step ``g``, and a wrist 0.2 m above: ``(ref_pos, ref_quat, o_sim, T_grasp)``."""
    ref_pos = np.zeros((S, 3))
    ref_quat = np.tile([1.0, 0, 0, 0], (S, 1))
    o_sim = object_pose_matrix(ref_pos[g], quat(Rotation.from_rotvec([0.0, 0.0, np.radians(120)])))
    T_grasp = mount_pose(np.array([0.0, 0.0, 0.2, 0.0, 0.0, 0.0]))
    return ref_pos, ref_quat, o_sim, T_grasp


def test_partial_turns_out_its_share_of_the_rotation_offset():
    S = 60
    g = 10
    ref_pos, ref_quat, o_sim, T_grasp = _still_reference(S, g)

    def offset_deg(fraction: float, t: int, **kw) -> float:
        settings = PlannerSettings(
            blend_s=0.2, rotation_offset="partial", partial_turn_fraction=fraction, **kw
        )
        planner = WristTrajectoryPlanner(ref_pos, ref_quat, 50.0, g, T_grasp, o_sim, settings)
        np.testing.assert_allclose(planner.wrist_pose(g), T_grasp, atol=1e-12)
        held = _held_object(planner, T_grasp, o_sim, t)
        return float(np.degrees(Rotation.from_matrix(held[:3, :3]).magnitude()))

    assert offset_deg(0.5, g + 5) == pytest.approx(90.0, abs=1e-6)  # half of the 0.2 s blend
    for t in (g + 10, S - 1):  # after the blend: the share not turned out remains
        assert offset_deg(0.5, t) == pytest.approx(60.0, abs=1e-6)
        assert offset_deg(0.25, t) == pytest.approx(90.0, abs=1e-6)
    # the turn-rate limit applies to the share turned: 60 deg at 60 deg/s takes 1 s
    assert offset_deg(0.5, g + 25, max_turn_deg_s=60.0) == pytest.approx(90.0, abs=1e-6)
    assert offset_deg(0.5, g + 50, max_turn_deg_s=60.0) == pytest.approx(60.0, abs=1e-6)
    for bad in (0.0, 1.0):
        with pytest.raises(Exception):
            PlannerSettings(partial_turn_fraction=bad)
    with pytest.raises(Exception):
        PlannerSettings(judged_modes=[])
    with pytest.raises(Exception):
        PlannerSettings(judged_modes=["keep", "judged"])


def test_slow_blend_turns_the_whole_offset_out_over_slow_blend_s():
    S = 120
    g = 10
    ref_pos, ref_quat, o_sim, T_grasp = _still_reference(S, g)
    o_sim = o_sim.copy()
    o_sim[:3, 3] = [0.02, 0.0, 0.0]  # 2 cm off the reference's position as well

    def planner(mode: str) -> WristTrajectoryPlanner:
        settings = PlannerSettings(blend_s=0.2, slow_blend_s=1.0, rotation_offset=mode)
        return WristTrajectoryPlanner(ref_pos, ref_quat, 50.0, g, T_grasp, o_sim, settings)

    def offset(p: WristTrajectoryPlanner, t: int) -> tuple[float, float]:
        held = _held_object(p, T_grasp, o_sim, t)
        return (
            float(np.degrees(Rotation.from_matrix(held[:3, :3]).magnitude())),
            float(np.linalg.norm(held[:3, 3] - ref_pos[t])),
        )

    slow, fast = planner("slow_blend"), planner("blend")
    np.testing.assert_allclose(slow.wrist_pose(g), T_grasp, atol=1e-12)
    assert slow.turned_fraction() == 1.0 and slow.turn_s() == pytest.approx(1.0)
    assert offset(fast, g + 10) == pytest.approx((0.0, 0.0), abs=1e-6)  # blend: done in 0.2 s
    deg, m = offset(slow, g + 25)  # half of slow_blend's 1 s: half the angle and half the position
    assert deg == pytest.approx(60.0, abs=1e-6) and m == pytest.approx(0.01, abs=1e-9)
    assert offset(slow, g + 50) == pytest.approx((0.0, 0.0), abs=1e-6)
    with pytest.raises(Exception):
        PlannerSettings(slow_blend_s=-1.0)


def test_turn_rate_limit_turns_a_large_offset_out_at_that_rate():
    S = 200
    g = 10
    rate_hz = 50.0
    ref_pos, ref_quat, o_sim, T_grasp = _still_reference(S, g)

    def planner(o_grasp: np.ndarray = o_sim, **kw) -> WristTrajectoryPlanner:
        settings = PlannerSettings(blend_s=0.2, rotation_offset="blend", **kw)
        return WristTrajectoryPlanner(ref_pos, ref_quat, rate_hz, g, T_grasp, o_grasp, settings)

    def offset_deg(p: WristTrajectoryPlanner, t: int) -> float:
        held = _held_object(p, T_grasp, o_sim, t)
        return float(np.degrees(Rotation.from_matrix(held[:3, :3]).magnitude()))

    fast, limited = planner(), planner(max_turn_deg_s=60.0)
    assert limited.offset_angle_deg == pytest.approx(120.0)
    assert fast.turn_s() == pytest.approx(0.2) and limited.turn_s() == pytest.approx(2.0)
    assert offset_deg(fast, g + 10) == pytest.approx(0.0, abs=1e-6)  # 120 deg in 0.2 s
    for t in (g, g + 25, g + 50, g + 100):  # 60 deg/s: 1.2 deg a step, done after 2 s
        assert offset_deg(limited, t) == pytest.approx(max(0.0, 120.0 - 1.2 * (t - g)), abs=1e-6)
    small = planner(
        object_pose_matrix(ref_pos[g], quat(Rotation.from_rotvec([0.0, 0.0, np.radians(6)]))),
        max_turn_deg_s=60.0,
    )
    assert small.turn_s() == pytest.approx(0.2)  # within the rate already: blend_s unchanged
    with pytest.raises(Exception):
        PlannerSettings(max_turn_deg_s=0)


def test_accel_limited_step_bounds_the_acceleration_and_catches_up_without_overshoot():
    from pkda_datagen.plan import accel_limited_step

    dt, a_max = 0.02, 4.0
    cmd, vel = np.zeros(3), np.array([0.4, 0.0, 0.0])
    speed = np.array(
        [0.7, 0.0, 0.0]
    )  # the target runs faster than the command and starts 3 cm ahead
    cmds, vels = [], [vel]
    for k in range(200):
        target = np.array([0.03, 0.0, 0.0]) + speed * dt * (k + 1)
        cmd, vel = accel_limited_step(cmd, vel, target, speed, a_max, dt)
        cmds.append(cmd - target)
        vels.append(vel)
    accel = np.linalg.norm(np.diff(np.array(vels), axis=0), axis=1) / dt
    assert accel.max() <= a_max + 1e-9
    lag = np.array(cmds)[:, 0]
    assert abs(lag[-1]) < 1e-6  # caught up
    assert lag.max() < 0.5e-3  # never more than discretisation ahead of the target
    np.testing.assert_allclose(vels[-1], speed, atol=1e-6)


def test_in_mode_sets_a_played_mode_and_rejects_an_unknown_one_by_name():
    settings = PlannerSettings(blend_s=0.4)
    slow = settings.in_mode("slow_blend")
    assert slow.rotation_offset == "slow_blend" and slow.blend_s == 0.4
    assert settings.rotation_offset == "judged"  # the original is left as it was
    with pytest.raises(ValueError, match="'slowblend'.*keep, partial, blend, slow_blend"):
        settings.in_mode("slowblend")
    with pytest.raises(ValueError, match="unknown planner mode 'judged'"):
        settings.in_mode("judged")  # judged is a choice among modes, not a mode to play
