"""Tests of pkda_datagen.metrics on hand-made trajectories (pure numpy)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from pkda_datagen.metrics import (
    Intention,
    MetricsConfig,
    amplitude_ratio,
    classify_window,
    code_intentions,
    judge,
    normalised_dtw,
    remove_noise_segments,
    summarise,
    target_frame,
    tilt_rotation_rad,
    window_features,
    window_starts,
)
from pkda_datagen.poses import quat_geodesic_rad, resample_pose
from pkda_datagen.records import Episode, Verdict

CFG = MetricsConfig()
BASE = np.array([0.1, 0.2, 0.05])


def quat_x(angle_rad: float) -> np.ndarray:
    return np.array([math.cos(angle_rad / 2), math.sin(angle_rad / 2), 0.0, 0.0])


def quat_z(angle_rad: float) -> np.ndarray:
    return np.array([math.cos(angle_rad / 2), 0.0, 0.0, math.sin(angle_rad / 2)])


def ramp(n_still: int, n_move: int, n_after: int) -> np.ndarray:
    """0 for n_still frames, linear to 1 over n_move frames, then 1 for n_after."""
    return np.concatenate([np.zeros(n_still), np.linspace(0, 1, n_move + 1)[1:], np.ones(n_after)])


def identity(n: int) -> np.ndarray:
    return np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))


# ------------------------------------------------------------------------- geodesic


def test_geodesic_known_quaternions():
    ident = np.array([1.0, 0.0, 0.0, 0.0])
    assert quat_geodesic_rad(ident, ident) == pytest.approx(0.0, abs=1e-6)
    assert quat_geodesic_rad(ident, quat_z(math.radians(60))) == pytest.approx(math.radians(60))
    assert quat_geodesic_rad(ident, quat_x(math.pi)) == pytest.approx(math.pi)
    # q and -q are the same rotation
    assert quat_geodesic_rad(ident, -quat_x(math.radians(30))) == pytest.approx(math.radians(30))
    # relative rotation, not absolute
    assert quat_geodesic_rad(quat_z(0.2), quat_z(0.7)) == pytest.approx(0.5)


def test_geodesic_broadcasts():
    angles = np.radians([0.0, 10.0, 90.0, 170.0])
    qs = np.stack([quat_x(a) for a in angles])
    out = quat_geodesic_rad(np.array([1.0, 0.0, 0.0, 0.0]), qs)
    assert out.shape == (4,)
    np.testing.assert_allclose(out, angles, atol=1e-6)


def test_tilt_rotation_swing_twist():
    tilt, rot = tilt_rotation_rad(np.array([1.0, 0, 0, 0]), quat_x(math.radians(40)))
    assert math.degrees(tilt) == pytest.approx(40.0)
    assert rot == pytest.approx(0.0, abs=1e-9)
    tilt, rot = tilt_rotation_rad(quat_z(0.1), quat_z(0.1 + math.radians(60)))
    assert tilt == pytest.approx(0.0, abs=1e-6)
    assert math.degrees(rot) == pytest.approx(60.0)
    # swing (40 deg about x) after twist (60 deg about z): q = swing * twist
    c, s = math.cos(math.radians(20)), math.sin(math.radians(20))
    c2, s2 = math.cos(math.radians(30)), math.sin(math.radians(30))
    both = np.array([c * c2, s * c2, -s * s2, c * s2])  # quat_x(40deg) * quat_z(60deg)
    tilt, rot = tilt_rotation_rad(np.array([1.0, 0, 0, 0]), both)
    assert math.degrees(tilt) == pytest.approx(40.0)
    assert math.degrees(rot) == pytest.approx(60.0)
    # relative to a rotated start, in the world frame: R_last R_first^T
    tilt, rot = tilt_rotation_rad(quat_z(1.0), _mul(quat_x(math.radians(40)), quat_z(1.0)))
    assert math.degrees(tilt) == pytest.approx(40.0)
    assert rot == pytest.approx(0.0, abs=1e-6)


def _mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


# ------------------------------------------------------------------------- o_target


def test_target_frame_first_deviation():
    z = np.linspace(0.0, 0.3, 31)  # 0.01 m per frame
    pos = np.stack([np.zeros_like(z), np.zeros_like(z), z], axis=1)
    assert target_frame(pos) == 10
    assert target_frame(pos, deviation_m=0.05) == 5


def test_target_frame_falls_back_to_max_deviation():
    x = np.array([0.0, 0.02, 0.05, 0.03, 0.0])
    pos = np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1)
    assert target_frame(pos) == 2


# ------------------------------------------------------------------ intention coding


@pytest.mark.parametrize(
    "name, expected",
    [
        ("motionless", [0]),
        ("lift", [0, 1, 0]),
        ("fall", [0, 2, 0]),
        ("translation", [0, 3, 0]),
        ("tilt", [0, 4, 0]),
        ("rotation", [0, 5, 0]),
    ],
)
def test_code_intentions_single_motions(name, expected):
    s = ramp(10, 40, 10)
    n = s.shape[0]
    still = np.tile(BASE, (n, 1))
    if name == "motionless":
        pos, quat = still, identity(n)
    elif name == "lift":
        pos, quat = BASE + np.outer(s, [0, 0, 0.2]), identity(n)
    elif name == "fall":
        pos, quat = BASE + [0, 0, 0.2] - np.outer(s, [0, 0, 0.2]), identity(n)
    elif name == "translation":
        pos, quat = BASE + np.outer(s, [0.2, 0, 0]), identity(n)
    elif name == "tilt":
        s = ramp(10, 20, 10)  # 2 deg per frame, 18 deg per window
        pos = np.tile(BASE, (s.shape[0], 1))
        quat = np.stack([quat_x(math.radians(40) * x) for x in s])
    else:
        pos, quat = still, np.stack([quat_z(math.radians(60) * x) for x in s])
    assert code_intentions(pos, quat, CFG) == expected


def test_code_intentions_slow_tilt_is_below_threshold():
    s = ramp(10, 40, 10)  # 40 deg over 40 frames: 9 deg per window < 15
    quat = np.stack([quat_x(math.radians(40) * x) for x in s])
    assert code_intentions(np.tile(BASE, (s.shape[0], 1)), quat, CFG) == [0]


def lift_tilt_put_down() -> tuple[np.ndarray, np.ndarray]:
    """Drinking from a cup: rest, lift 0.2 m, pause, tilt 40 deg about x, pause, put down."""
    phases = [
        ("rest", 15),
        ("lift", 40),
        ("rest", 15),
        ("tilt", 20),
        ("rest", 15),
        ("fall", 40),
        ("rest", 15),
    ]
    z, angle = 0.0, 0.0
    pos, quat = [], []
    for kind, n in phases:
        for _ in range(n):
            if kind == "lift":
                z += 0.2 / n
            elif kind == "fall":
                z -= 0.2 / n
            elif kind == "tilt":
                angle += math.radians(40) / n
            pos.append(BASE + [0, 0, z])
            quat.append(quat_x(angle))
    return np.array(pos), np.array(quat)


def test_code_intentions_lift_tilt_put_down():
    pos, quat = lift_tilt_put_down()
    assert code_intentions(pos, quat, CFG) == [0, 1, 0, 4, 0, 2, 0]


def test_code_intentions_dominant_vertical_vs_horizontal():
    n = 10
    s = np.linspace(0, 1, n)
    up_more = BASE + np.outer(s, [0.04, 0.0, 0.05])
    sideways_more = BASE + np.outer(s, [0.05, 0.0, 0.04])
    assert code_intentions(up_more, identity(n), CFG) == [int(Intention.LIFT)]
    assert code_intentions(sideways_more, identity(n), CFG) == [int(Intention.TRANSLATION)]


def test_short_trajectory_is_one_window():
    pos = BASE + np.outer(np.linspace(0, 1, 4), [0, 0, -0.1])
    assert window_starts(4, CFG) == [0]
    assert code_intentions(pos, identity(4), CFG) == [int(Intention.FALL)]
    assert code_intentions(np.zeros((0, 3)), np.zeros((0, 4)), CFG) == []


def test_window_starts_cover_the_end():
    assert window_starts(30, CFG) == [0, 5, 10, 15, 20]
    assert window_starts(23, CFG) == [0, 5, 10, 13]


def test_noise_removal_spike_between_equal_segments():
    labels = [0, 0, 1, 1, 3, 1, 1, 0, 0]
    ratios = [math.inf, math.inf, 3.0, 3.0, 5.0, 3.0, 3.0, math.inf, math.inf]
    assert remove_noise_segments(labels, ratios, CFG) == [0, 1, 0]


def test_noise_removal_low_amplitude_single_window():
    labels = [0, 0, 1, 1, 4, 0, 0]
    low = [math.inf, math.inf, 3.0, 3.0, 1.2, math.inf, math.inf]
    high = [math.inf, math.inf, 3.0, 3.0, 2.0, math.inf, math.inf]
    assert remove_noise_segments(labels, low, CFG) == [0, 1, 0]
    assert remove_noise_segments(labels, high, CFG) == [0, 1, 4, 0]
    # a low two-window segment is kept
    labels2 = [0, 0, 1, 1, 4, 4, 0, 0]
    ratios2 = [math.inf, math.inf, 3.0, 3.0, 1.2, 1.2, math.inf, math.inf]
    assert remove_noise_segments(labels2, ratios2, CFG) == [0, 1, 4, 0]


def test_noise_removal_never_empties():
    assert remove_noise_segments([3], [1.1], CFG) == [3]


def test_amplitude_ratio_uses_governing_feature():
    pos = BASE + np.outer(np.linspace(0, 1, 10), [0.0, 0.0, 0.06])
    (features,) = window_features(pos, identity(10), CFG)
    label = classify_window(features, CFG)
    assert label == int(Intention.LIFT)
    assert amplitude_ratio(label, features, CFG) == pytest.approx(2.0)


def test_low_amplitude_first_window_is_removed():
    # a 0.035 m sideways jolt between frames 4 and 5: only the first window sees it
    pos = np.tile(BASE, (40, 1))
    pos[5:] += [0.035, 0.0, 0.0]
    labels = [classify_window(f, CFG) for f in window_features(pos, identity(40), CFG)]
    assert labels[:2] == [int(Intention.TRANSLATION), int(Intention.MOTIONLESS)]
    assert code_intentions(pos, identity(40), CFG) == [0]  # 0.035 < 1.5 x 0.03
    pos[5:] += [0.035, 0.0, 0.0]  # 0.07 m: a real (if short) translation
    assert code_intentions(pos, identity(40), CFG) == [3, 0]


# ------------------------------------------------------------------------------- DTW


def test_dtw_known_values():
    assert normalised_dtw([1, 4, 2], [1, 4, 2]) == 0.0
    assert normalised_dtw([1, 4, 2], [1, 2]) == pytest.approx(1 / 3)
    assert normalised_dtw([1, 2], [1, 4, 2]) == pytest.approx(1 / 3)
    assert normalised_dtw([1, 4, 2], []) == 1.0
    assert normalised_dtw([], []) == 0.0
    assert normalised_dtw([1], [2]) == 1.0
    assert normalised_dtw([1, 2], [2, 1]) == 1.0  # shortest optimal path, cost 2 over 2 cells
    assert normalised_dtw([0, 1, 4, 2, 0], [0, 1, 2, 0]) == pytest.approx(0.2)
    assert normalised_dtw([0, 1, 0, 4, 0, 2, 0], [0, 1, 2, 0]) == pytest.approx(3 / 7)
    assert normalised_dtw([1, 1, 1, 2], [1, 2]) == 0.0
    # normalised by the warping path (5 cells), not by max(len): 1 / 5, not 1 / 4
    assert normalised_dtw([1, 3, 2, 2], [1, 1, 4, 2]) == pytest.approx(0.2)


# -------------------------------------------------------------------------- resample


def test_resample_round_trip_matches_analytic_motion():
    t = np.arange(0, 201) / 100.0  # 2 s at 100 Hz
    pos = np.stack([0.1 * t, np.zeros_like(t), 0.05 + 0.02 * t], axis=1)
    angle = 0.5 * t  # constant rate about z: slerp is exact
    quat = np.stack([quat_z(a) for a in angle])
    quat[1::2] *= -1.0  # sign flips between samples must not matter
    out = resample_pose(t, pos, quat, 30.0)
    assert out.time_s.shape == (61,)
    np.testing.assert_allclose(np.diff(out.time_s), 1 / 30.0, atol=1e-12)
    ts = out.time_s
    np.testing.assert_allclose(
        out.pos_world, np.stack([0.1 * ts, 0 * ts, 0.05 + 0.02 * ts], 1), atol=1e-12
    )
    expected = np.stack([quat_z(a) for a in 0.5 * ts])
    np.testing.assert_allclose(quat_geodesic_rad(out.quat_wxyz, expected), 0.0, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(out.quat_wxyz, axis=1), 1.0, atol=1e-12)
    # back to 100 Hz reproduces the original on the original grid
    back = resample_pose(out.time_s, out.pos_world, out.quat_wxyz, 100.0)
    n = back.time_s.shape[0]
    np.testing.assert_allclose(back.pos_world, pos[:n], atol=1e-12)
    np.testing.assert_allclose(quat_geodesic_rad(back.quat_wxyz, quat[:n]), 0.0, atol=1e-6)


def test_resample_same_rate_is_identity():
    t = np.arange(0, 50) / 50.0
    pos = np.random.default_rng(0).normal(size=(50, 3))
    quat = np.stack([quat_x(a) for a in np.linspace(0, 2, 50)])
    out = resample_pose(t, pos, quat, 50.0)
    np.testing.assert_allclose(out.pos_world, pos, atol=1e-12)
    np.testing.assert_allclose(out.quat_wxyz, quat, atol=1e-9)


def test_resample_rejects_bad_time():
    with pytest.raises(ValueError):
        resample_pose(np.array([0.0, 0.0]), np.zeros((2, 3)), identity(2), 10.0)
    with pytest.raises(ValueError):
        resample_pose(np.array([0.0, 1.0]), np.zeros((2, 3)), identity(2), 0.0)


# ----------------------------------------------------------------------------- judge

RATE = 100.0


def reference_episode_motion() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """At 100 Hz: rest 0.5 s, lift 0.2 m in 1 s, hold 0.7 s, tilt 40 deg in 0.6 s,
    hold 0.7 s, put down in 1 s, rest 0.6 s."""
    phases = [
        ("rest", 50),
        ("lift", 100),
        ("rest", 70),
        ("tilt", 60),
        ("rest", 70),
        ("fall", 100),
        ("rest", 60),
    ]
    z, angle = 0.0, 0.0
    pos, quat = [], []
    for kind, n in phases:
        for _ in range(n):
            if kind == "lift":
                z += 0.2 / n
            elif kind == "fall":
                z -= 0.2 / n
            elif kind == "tilt":
                angle += math.radians(40) / n
            pos.append(BASE + [0, 0, z])
            quat.append(quat_x(angle))
    pos, quat = np.array(pos), np.array(quat)
    return np.arange(pos.shape[0]) / RATE, pos, quat


def make_episode(obj_pos, obj_quat, ref_pos, ref_quat, hand_contact, table_contact, diverged=False):
    steps = obj_pos.shape[0]
    human_tips = np.zeros((steps, 2, 3)) + [0.0, 0.0, 0.1]
    return Episode(
        control_rate_hz=RATE,
        time_s=np.arange(steps) / RATE,
        joint_names=["j0", "j1"],
        qpos=np.zeros((steps, 2)),
        qvel=np.zeros((steps, 2)),
        actuator_names=["a0", "a1"],
        ctrl=np.zeros((steps, 2)),
        object_pos_world=obj_pos,
        object_quat_wxyz=obj_quat,
        ref_object_pos_world=ref_pos,
        ref_object_quat_wxyz=ref_quat,
        finger_names=["thumb", "index"],
        fingertips_world=human_tips + [0.002, 0.0, 0.0],
        human_fingertips_world=human_tips,
        fingertip_contact=np.zeros((steps, 2), dtype=bool),
        hand_object_contact=hand_contact,
        object_table_contact=table_contact,
        sim_qpos=np.zeros((steps, 9)),
        diverged=diverged,
    )


def success_episode() -> Episode:
    t, ref_pos, ref_quat = reference_episode_motion()
    obj_pos = ref_pos + [0.01, 0.0, 0.0]
    on_table = ref_pos[:, 2] - ref_pos[0, 2] < 1e-3
    hand = t >= 0.4
    return make_episode(obj_pos, ref_quat.copy(), ref_pos, ref_quat, hand, on_table)


def test_judge_success():
    verdict = judge(success_episode(), CFG, tsr_rate_hz=30.0)
    assert verdict.sr_grasp and verdict.sr_follow and verdict.tsr_success
    assert verdict.ep_m == pytest.approx(0.01)
    assert verdict.er_deg == pytest.approx(0.0, abs=1e-3)
    assert verdict.intentions_human == [0, 1, 0, 4, 0, 2, 0]
    assert verdict.intentions_robot == verdict.intentions_human
    assert verdict.dtw_distance == 0.0
    assert verdict.fingertip_error_mm == pytest.approx(2.0)
    assert verdict.failure_reasons == []


def dropped_episode() -> Episode:
    """The object slips out at 1.2 s and falls back onto the table in 0.1 s."""
    t, ref_pos, ref_quat = reference_episode_motion()
    obj_pos = ref_pos.copy()
    drop = int(1.2 * RATE)
    z_drop = obj_pos[drop, 2]
    fall = np.linspace(z_drop, BASE[2], 11)
    obj_pos[drop : drop + 11, 2] = fall
    obj_pos[drop + 11 :, 2] = BASE[2]
    obj_quat = np.tile(ref_quat[0], (t.shape[0], 1))
    hand = (t >= 0.4) & (t < 1.2)
    table = np.abs(obj_pos[:, 2] - BASE[2]) < 1e-3
    return make_episode(obj_pos, obj_quat, ref_pos, ref_quat, hand, table)


def test_judge_drop():
    verdict = judge(dropped_episode(), CFG, 30.0)
    assert verdict.sr_grasp
    assert not verdict.sr_follow
    assert not verdict.tsr_success
    assert verdict.intentions_robot == [0, 1, 2, 0]
    assert verdict.dtw_distance == pytest.approx(3 / 7)
    assert "dropped at t=1.20 s" in verdict.failure_reasons
    assert "TSR DTW 0.43 >= 0.3" in verdict.failure_reasons
    assert not any(r.startswith("never held") for r in verdict.failure_reasons)
    assert verdict.ep_m > 0.05


def test_a_one_step_contact_gap_is_a_drop_only_without_drop_min_s():
    episode = success_episode()
    lifted = np.flatnonzero(episode.ref_object_pos_world[:, 2] - BASE[2] > 0.05)
    gap = int(lifted[len(lifted) // 2])
    episode.hand_object_contact = episode.hand_object_contact.copy()
    episode.hand_object_contact[gap] = False  # no hand geom touches it for one control step
    per_step = judge(episode, CFG, 30.0)
    assert not per_step.sr_follow
    assert f"dropped at t={episode.time_s[gap]:.2f} s" in per_step.failure_reasons
    debounced = CFG.model_copy(update={"drop_min_s": 2.0 / RATE})
    assert judge(episode, debounced, 30.0).sr_follow


def test_a_drop_that_lasts_is_a_drop_with_drop_min_s():
    verdict = judge(dropped_episode(), CFG.model_copy(update={"drop_min_s": 0.04}), 30.0)
    assert not verdict.sr_follow
    assert "dropped at t=1.20 s" in verdict.failure_reasons  # where the lasting gap began


def test_judge_never_grasped():
    t, ref_pos, ref_quat = reference_episode_motion()
    obj_pos = np.tile(ref_pos[0], (t.shape[0], 1))
    steps = t.shape[0]
    verdict = judge(
        make_episode(
            obj_pos, identity(steps), ref_pos, ref_quat, np.ones(steps, bool), np.ones(steps, bool)
        ),
        CFG,
        30.0,
    )
    assert not verdict.sr_grasp and not verdict.sr_follow and not verdict.tsr_success
    assert verdict.intentions_robot == [0]
    assert any(r.startswith("never held within 0.05 m of target") for r in verdict.failure_reasons)


def test_judge_pushing_on_the_table_is_not_holding():
    # the reference slides the object 0.2 m along the table; the simulation pushes it
    # exactly along, always touching the table: never held, so no grasp
    steps = 200
    s = ramp(50, 100, 50)
    ref_pos = BASE + np.outer(s, [0.2, 0.0, 0.0])
    episode = make_episode(
        ref_pos.copy(),
        identity(steps),
        ref_pos,
        identity(steps),
        np.ones(steps, bool),
        np.ones(steps, bool),
    )
    verdict = judge(episode, CFG, 30.0)
    assert not verdict.sr_grasp and not verdict.sr_follow
    assert verdict.tsr_success  # same intentions: [0, 3, 0]
    assert verdict.intentions_robot == [0, 3, 0]
    assert (
        "never held within 0.05 m of target (never held off the table)" in verdict.failure_reasons
    )


def test_judge_diverged_is_no_success():
    episode = success_episode()
    episode.diverged = True
    episode.object_pos_world = episode.object_pos_world.copy()
    episode.object_pos_world[500:] = np.nan
    verdict = judge(episode, CFG, 30.0)
    assert verdict.sr_grasp
    assert not verdict.sr_follow
    assert not verdict.tsr_success
    assert any(r.startswith("simulation diverged at t=") for r in verdict.failure_reasons)
    assert verdict.diverged and verdict.drop_cause == "diverged"
    assert math.isfinite(verdict.ep_m)


def test_judge_lagging_object_fails_follow():
    t, ref_pos, ref_quat = reference_episode_motion()
    obj_pos = ref_pos.copy()
    obj_pos[250:300] += [0.15, 0.0, 0.0]  # held but 0.15 m away from the reference
    on_table = ref_pos[:, 2] - ref_pos[0, 2] < 1e-3
    verdict = judge(
        make_episode(obj_pos, ref_quat.copy(), ref_pos, ref_quat, t >= 0.4, on_table), CFG, 30.0
    )
    assert verdict.sr_grasp and not verdict.sr_follow
    assert any("at t=2.50 s" in r for r in verdict.failure_reasons)


# ------------------------------------------------------------------------- summarise


def test_summarise_rates_and_means():
    def verdict(grasp, follow, tsr, ep, er):
        return Verdict(grasp, follow, ep, er, [0], [0], 0.0, tsr)

    out = summarise(
        [
            verdict(True, True, True, 0.02, 10.0),
            verdict(True, False, False, 0.04, 20.0),
            verdict(False, False, False, 0.30, 90.0),
            verdict(False, False, True, float("nan"), float("nan")),
        ]
    )
    assert out["count"] == 4
    assert out["sr_grasp"] == pytest.approx(50.0)
    assert out["sr_follow"] == pytest.approx(25.0)
    assert out["tsr"] == pytest.approx(50.0)
    assert out["ep_m"] == pytest.approx(0.12)
    assert out["er_deg"] == pytest.approx(40.0)
    assert out["ep_m_grasped"] == pytest.approx(0.03)
    assert out["er_deg_grasped"] == pytest.approx(15.0)
    assert summarise([])["count"] == 0


def test_config_is_frozen_with_paper_defaults():
    cfg = MetricsConfig()
    assert (cfg.tsr_window, cfg.tsr_step) == (10, 5)
    assert cfg.translation_threshold_m == 0.03
    assert cfg.tilt_threshold_deg == 15.0 and cfg.rotation_threshold_deg == 5.0
    assert cfg.dtw_threshold == 0.3 and cfg.grasp_target_tolerance_m == 0.05
    assert cfg.target_deviation_m == 0.1
    with pytest.raises(Exception):
        cfg.dtw_threshold = 0.5  # type: ignore[misc]
    with pytest.raises(ValueError):
        MetricsConfig(tsr_step=0)


def test_judge_object_flung_through_target_is_no_grasp():
    """A brief touch while the object flies past the target is not a grasp (grasp_hold_s)."""
    t, ref_pos, ref_quat = reference_episode_motion()
    target = ref_pos[target_frame(ref_pos, CFG.target_deviation_m)]
    obj_pos = np.tile(target, (t.shape[0], 1))
    obj_pos[:, 0] += np.linspace(-1.0, 1.0, t.shape[0])  # sweeps through the target
    passing = np.abs(obj_pos[:, 0] - target[0]) < 0.02
    table = np.zeros(t.shape[0], dtype=bool)
    flung = judge(
        make_episode(obj_pos, ref_quat.copy(), ref_pos, ref_quat, passing, table), CFG, 30.0
    )
    assert passing.sum() * (1 / RATE) < CFG.grasp_hold_s
    assert not flung.sr_grasp
    held_long = judge(
        make_episode(obj_pos, ref_quat.copy(), ref_pos, ref_quat, np.ones_like(passing), table),
        CFG,
        30.0,
    )
    assert held_long.sr_grasp


# ------------------------------------------------- SR Follow on hand-made object trajectories
# Each is what a person scrubbing the Rerun recording would call a drop (or no grasp at all); the
# product's success (Verdict.success) must be False for every one, whatever TSR says.


def _carried(ref_pos: np.ndarray, ref_quat: np.ndarray, **changes) -> Episode:
    """The success episode with its wrist carrying the reference rigidly (0.1 m above it in the
    object frame), then ``changes`` applied."""
    from pkda_datagen.poses import object_to_world

    episode = success_episode()
    episode.wrist_pos_world = object_to_world(np.array([[0.0, 0.0, 0.1]]), ref_pos, ref_quat)[:, 0]
    episode.wrist_quat_wxyz = ref_quat.copy()
    for name, value in changes.items():
        setattr(episode, name, value)
    return episode


def test_a_carried_object_is_held_and_a_success():
    t, ref_pos, ref_quat = reference_episode_motion()
    verdict = judge(_carried(ref_pos, ref_quat), CFG, 30.0)
    assert verdict.success and verdict.drop_cause == "" and math.isnan(verdict.drop_time_s)


def test_a_drop_that_tsr_forgives_is_no_success():
    # dropped as the put-down starts: it falls faster than the reference, both code lift ... fall
    t, ref_pos, ref_quat = reference_episode_motion()
    obj_pos = ref_pos + [0.01, 0.0, 0.0]
    drop = int(3.0 * RATE)
    obj_pos[drop : drop + 10, 2] = np.linspace(obj_pos[drop, 2], BASE[2], 10)
    obj_pos[drop + 10 :, 2] = BASE[2]
    hand = (t >= 0.4) & (t < 3.0)
    table = np.abs(obj_pos[:, 2] - BASE[2]) < 1e-3
    verdict = judge(
        _carried(
            ref_pos,
            ref_quat,
            object_pos_world=obj_pos,
            hand_object_contact=hand,
            object_table_contact=table,
        ),
        CFG,
        30.0,
    )
    assert (
        verdict.sr_grasp and verdict.tsr_success and verdict.grasped_tsr
    )  # the paper's metric passes
    assert not verdict.sr_follow and not verdict.success
    assert verdict.drop_cause == "dropped" and verdict.drop_time_s == pytest.approx(3.0)


def test_a_slow_slip_in_the_hand_is_caught_while_contact_is_kept():
    # the object slides 6 cm down through the fingers over the hold and tilt, never losing contact and
    # staying within the 0.1 m follow tolerance of the reference
    t, ref_pos, ref_quat = reference_episode_motion()
    obj_pos = ref_pos + [0.01, 0.0, 0.0]
    slide = (t >= 1.5) & (t < 3.0)
    obj_pos[:, 2] -= np.clip((t - 1.5) / 1.5, 0.0, 1.0) * 0.06 * (t >= 1.5)
    verdict = judge(_carried(ref_pos, ref_quat, object_pos_world=obj_pos), CFG, 30.0)
    assert slide.any() and not verdict.sr_follow and not verdict.success
    assert verdict.drop_cause == "slipped"
    assert 1.5 < verdict.drop_time_s < 3.0
    assert any(r.startswith("slipped") for r in verdict.failure_reasons)


def test_a_throw_is_a_drop():
    # released at 1.6 s while the reference is held up, flies 0.4 m sideways and lands on the table
    t, ref_pos, ref_quat = reference_episode_motion()
    obj_pos = ref_pos + [0.01, 0.0, 0.0]
    throw = t >= 1.6
    u = np.clip((t - 1.6) / 0.4, 0.0, 1.0)
    obj_pos[throw, 0] += 0.4 * u[throw]
    obj_pos[throw, 2] = obj_pos[int(1.6 * RATE), 2] * (1 - u[throw]) + BASE[2] * u[throw]
    hand = (t >= 0.4) & (t < 1.6)
    table = t >= 2.0
    verdict = judge(
        _carried(
            ref_pos,
            ref_quat,
            object_pos_world=obj_pos,
            hand_object_contact=hand,
            object_table_contact=table,
        ),
        CFG,
        30.0,
    )
    assert verdict.sr_grasp and not verdict.sr_follow and not verdict.success
    assert verdict.drop_cause == "dropped" and verdict.drop_time_s == pytest.approx(1.6)


def test_an_object_pushed_along_the_table_is_never_grasped():
    # the reference slides 0.3 m across the table; the hand pushes the object along it, table contact kept
    t, ref_pos, ref_quat = reference_episode_motion()
    ref_pos = np.tile(BASE, (t.shape[0], 1)).astype(float)
    ref_pos[:, 0] += np.clip((t - 0.5) / 2.0, 0.0, 1.0) * 0.3
    ref_quat = np.tile(ref_quat[0], (t.shape[0], 1))
    hand = t >= 0.4
    verdict = judge(
        make_episode(
            ref_pos.copy(), ref_quat.copy(), ref_pos, ref_quat, hand, np.ones(t.shape[0], bool)
        ),
        CFG,
        30.0,
    )
    assert verdict.tsr_success  # the intentions match
    assert not verdict.sr_grasp and not verdict.sr_follow and not verdict.success


def test_an_object_thrown_away_after_the_put_down_leaves_the_reference():
    t, ref_pos, ref_quat = reference_episode_motion()
    obj_pos = ref_pos + [0.01, 0.0, 0.0]
    end = int(4.5 * RATE)  # the reference rests on the table again; the object is flung 0.3 m
    obj_pos[end:, 1] += np.linspace(0.0, 0.3, t.shape[0] - end)
    hand = (t >= 0.4) & (t < 4.5)
    verdict = judge(
        _carried(ref_pos, ref_quat, object_pos_world=obj_pos, hand_object_contact=hand), CFG, 30.0
    )
    assert verdict.sr_grasp and not verdict.sr_follow and not verdict.success
    assert verdict.drop_cause == "left_reference" and verdict.drop_time_s > 4.5


def test_an_object_that_fell_off_the_table_ends_the_episode_as_a_drop():
    # flung off the table's edge at 2.0 s; the rollout stopped at 2.3 s with the object below the table,
    # and the steps after it repeat that state (rollout.run_controlled), so Ep stays bounded
    t, ref_pos, ref_quat = reference_episode_motion()
    obj_pos = ref_pos + [0.01, 0.0, 0.0]
    fly = (t >= 2.0) & (t <= 2.3)
    obj_pos[fly, 0] += np.linspace(0.0, 0.9, fly.sum())
    obj_pos[fly, 2] = np.linspace(obj_pos[int(2.0 * RATE), 2], -0.06, fly.sum())
    stop = round(2.3 * RATE)
    obj_pos[stop + 1 :] = obj_pos[stop]
    hand = (t >= 0.4) & (t < 2.0)
    episode = _carried(
        ref_pos,
        ref_quat,
        object_pos_world=obj_pos,
        hand_object_contact=hand,
        stopped_at_s=float(t[stop]),
        stop_reason="object left the table: below it (z -0.060 m)",
    )
    verdict = judge(episode, CFG, 30.0)
    assert episode.fell_off_table and not verdict.diverged
    assert not verdict.sr_follow and not verdict.success and verdict.drop_cause == "dropped"
    assert any(
        r.startswith("object left the table") and "t=2.30 s" in r for r in verdict.failure_reasons
    )
    assert verdict.ep_m < 1.0


def test_summary_reports_success_and_medians_over_the_grasped():
    held = judge(_carried(*reference_episode_motion()[1:]), CFG, 30.0)
    dropped = replace(held, sr_follow=False, ep_m=0.5, er_deg=40.0)
    s = summarise([held, dropped, replace(held, sr_grasp=False, ep_m=9.0)])
    assert s["success"] == pytest.approx(100 / 3) and s["tsr"] == pytest.approx(100.0)
    assert s["ep_m_grasped"] == pytest.approx((held.ep_m + 0.5) / 2)
    assert s["ep_m_grasped_median"] == pytest.approx((held.ep_m + 0.5) / 2)
    assert s["er_deg_grasped_median"] == pytest.approx((held.er_deg + 40.0) / 2)


def test_a_long_object_turning_about_the_grip_is_no_slip():
    from pkda_datagen.metrics import slip_in_wrist_m

    t, ref_pos, ref_quat = reference_episode_motion()
    steps = t.shape[0]
    grip = np.array([0.3, 0.0, 0.2])  # fingertips pinch here, the wrist 0.1 m above
    angle = np.clip((t - 1.0) / 2.0, 0.0, 1.0) * math.radians(40)
    quat = np.array([quat_x(a) for a in angle])
    from pkda_datagen.poses import object_to_world

    # the object's origin sits 0.2 m from the grip along its own y axis; the object turns about the grip
    origin = grip - object_to_world(np.array([[0.0, 0.2, 0.0]]), np.zeros((steps, 3)), quat)[:, 0]
    episode = make_episode(
        origin, quat, ref_pos, ref_quat, np.ones(steps, bool), np.zeros(steps, bool)
    )
    episode.fingertips_world = np.tile(grip, (steps, 2, 1))
    episode.fingertip_contact = np.ones((steps, 2), bool)
    episode.wrist_pos_world = np.tile(grip + [0.0, 0.0, 0.1], (steps, 1))
    episode.wrist_quat_wxyz = np.tile([1.0, 0.0, 0.0, 0.0], (steps, 1))
    slip = slip_in_wrist_m(episode, 0)
    assert slip.max() < 1e-9  # the object origin moved 0.14 m, the grip point not at all
    # the same object sliding 6 cm through the fingers along its y axis is a slip
    episode.object_pos_world = (
        origin
        + object_to_world(np.array([[0.0, 0.06, 0.0]]), np.zeros((steps, 3)), quat)[:, 0]
        * (t >= 2.0)[:, None]
    )
    assert slip_in_wrist_m(episode, 0).max() == pytest.approx(0.06)


def test_an_object_held_above_a_resting_reference_has_not_left_it():
    # after the human puts the object down, the robot still holds it 0.15 m above the resting reference
    t, ref_pos, ref_quat = reference_episode_motion()
    obj_pos = ref_pos + [0.01, 0.0, 0.0]
    late = t >= 4.6
    obj_pos[late, 2] += 0.15
    table = (ref_pos[:, 2] - ref_pos[0, 2] < 1e-3) & ~late
    verdict = judge(
        _carried(ref_pos, ref_quat, object_pos_world=obj_pos, object_table_contact=table), CFG, 30.0
    )
    assert verdict.drop_cause != "left_reference" and verdict.sr_follow
    # let go of up there, 0.15 m from the resting reference, it has left it
    hand = t < 4.6
    verdict = judge(
        _carried(
            ref_pos,
            ref_quat,
            object_pos_world=obj_pos,
            object_table_contact=table,
            hand_object_contact=hand,
        ),
        CFG,
        30.0,
    )
    assert verdict.drop_cause == "left_reference"
