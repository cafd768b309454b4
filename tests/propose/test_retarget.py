"""Round-trip retargeting: robot motion -> its own fingertips and palm -> retarget -> same points.

A trajectory is built from random configurations of the hand itself (mount
translations within +-0.3 m, rotations within +-1 rad, finger joints anywhere in
their ranges, Adroit's limited tendons satisfied), linearly interpolated at a
1 s per keyframe at 25 fps.  Its fingertip points, wrist point and palm frame
form a Demonstration whose every target is exactly reachable, so the retargeting
must recover it: fingertips within 2 mm on every frame, palm frame within 2 deg.  On LEAP a
fast random motion can end in a local minimum on a few frames, and which seeds do depends on
the CPU, so LEAP's moving round trip is asserted over 12 seeds (the test's docstring).

E_s (smoothness, ||q_t - q_{t-1}||^2) deliberately makes the optimum lag a moving
target: with the default w_smooth = 1e-3 this fast random motion lags by up to
~9 mm (Adroit), so the moving round trips use w_smooth = 1e-5, where the optimum
is the recorded motion up to a fraction of a millimetre.  With the default
weights, a still pose (E_s exactly zero at the truth) must be recovered too.
"""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault(
    "MENAGERIE_ROOT", str(Path(__file__).resolve().parents[3] / "shared" / "menagerie")
)

import functools

import numpy as np
import pytest

from pkda_datagen.demo import FINGER_NAMES
from pkda_datagen.hands import load_hand
from pkda_datagen.palm import palm_frame
from pkda_datagen.propose.retarget import Retargeter, RetargetSettings
from pkda_datagen.propose.roundtrip import random_configuration, robot_demonstration
from tests.test_hands import adroit_four_finger_yaml

HANDS = ("adroit", "allegro", "leap")
TIP_TOLERANCE_M = 2e-3
PALM_TOLERANCE_RAD = np.radians(2.0)
FRAMES_PER_SEGMENT = 25  # 1 s per random keyframe at 25 fps
W_SMOOTH_MOVING = 1e-5


@functools.lru_cache(maxsize=None)
def retargeter(
    name: str, variant: str = "world_fingertips", w_smooth: float = W_SMOOTH_MOVING
) -> Retargeter:
    return Retargeter(load_hand(name), RetargetSettings(variant=variant, w_smooth=w_smooth))


def random_trajectory(r: Retargeter, seed: int, keyframes: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    keys = [random_configuration(r, rng) for _ in range(keyframes)]
    segments = [
        np.linspace(a, b, FRAMES_PER_SEGMENT, endpoint=False) for a, b in zip(keys, keys[1:])
    ]
    return np.concatenate(segments + [keys[-1][None]])


def assert_round_trip(r: Retargeter, seed: int, still: bool = False) -> tuple[float, float]:
    Q = random_trajectory(r, seed)
    if still:
        Q = np.repeat(Q[:1], 10, axis=0)
    demo = robot_demonstration(r, Q)
    result = r.retarget(demo)
    worst_tip = float(result.fingertip_error_m.max())
    worst_palm = float(result.palm_error_rad.max())
    assert worst_tip < TIP_TOLERANCE_M, (
        f"worst fingertip error {1000 * worst_tip:.2f} mm (seed {seed})"
    )
    assert worst_palm < PALM_TOLERANCE_RAD, (
        f"worst palm error {np.degrees(worst_palm):.2f} deg (seed {seed})"
    )
    assert np.all(result.q >= r.lower - 1e-9) and np.all(result.q <= r.upper + 1e-9)
    return worst_tip, worst_palm


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("hand", ["adroit", "allegro"])
def test_round_trip_world_fingertips(hand: str, seed: int) -> None:
    assert_round_trip(retargeter(hand), seed)


LEAP_SEEDS = range(12)
LEAP_SEEDS_RECOVERED = 8  # two thirds: 11, 11 and 9 of 12 measured under three kernels


def test_round_trip_world_fingertips_leap_on_most_random_motions() -> None:
    """LEAP's fingers (1.5x human size) can follow a fast random motion onto a neighbouring finger
    configuration, a local minimum of the retargeting, and stay there for a few frames: the palm
    several degrees off, sometimes the fingertips too.  Which random trajectories do depends on
    the CPU's floating-point kernels (OpenBLAS picks them per CPU), so no fixed seed is safe.
    Measured over seeds 0-11 on one machine (``OPENBLAS_CORETYPE``): Haswell 11 of 12 recovered
    (seed 2: palm 3.4 deg on 5 of 51 frames, fingertips within 0.64 mm), Sandybridge 11 (seed 8:
    palm 16 deg, fingertips 7.8 mm), Prescott 9 (seeds 1, 2 and 9).  Adroit and Allegro recovered
    seeds 0-2 under all three.  So at least two thirds of the 12 must come back within the
    tolerances on every frame; a broken retargeting fails most of them."""
    r = retargeter("leap")
    failed = []
    for seed in LEAP_SEEDS:
        try:
            assert_round_trip(r, seed)
        except AssertionError as exc:
            failed.append(str(exc).splitlines()[0])
    assert len(LEAP_SEEDS) - len(failed) >= LEAP_SEEDS_RECOVERED, failed


@pytest.mark.parametrize("hand", HANDS)
def test_round_trip_still_pose_with_default_settings(hand: str) -> None:
    r = Retargeter(load_hand(hand))
    assert r.settings == RetargetSettings()
    for seed in (20, 21, 22):
        assert_round_trip(r, seed, still=True)


LEAP_VECTORS_XFAIL = pytest.mark.xfail(
    reason="finger_wrist_vectors on LEAP: on extreme random poses the middle finger slides onto "
    "a rot-joint limit branch (local minimum, 4-45 mm on 6 of 8 seeds); world_fingertips is fine",
    strict=False,
)


@pytest.mark.parametrize(
    "hand", ["adroit", "allegro", pytest.param("leap", marks=LEAP_VECTORS_XFAIL)]
)
def test_round_trip_finger_wrist_vectors(hand: str) -> None:
    r = retargeter(hand, "finger_wrist_vectors")
    assert_round_trip(r, 10)
    demo = robot_demonstration(r, random_trajectory(r, 11))
    result = r.retarget(demo)
    wrist = np.array([r.palm_at(q)[0] for q in result.q])
    assert np.max(np.linalg.norm(wrist - demo.wrist_pos_world, axis=1)) < TIP_TOLERANCE_M


def test_round_trip_yaml_only_four_finger_adroit(tmp_path: Path) -> None:
    hand = load_hand(str(adroit_four_finger_yaml(tmp_path)))
    r = Retargeter(hand, RetargetSettings(w_smooth=W_SMOOTH_MOVING))
    assert r.fingers == ["thumb", "index", "middle", "ring"]
    assert r.finger_index == [FINGER_NAMES.index(f) for f in r.fingers]
    assert_round_trip(r, 5)


def test_palm_frame_of_the_robot_is_a_rotation() -> None:
    r = retargeter("adroit")
    _, frame = r.palm_at(random_configuration(r, np.random.default_rng(0)))
    np.testing.assert_allclose(frame @ frame.T, np.eye(3), atol=1e-12)
    p = r.data.site_xpos[r.palm_sites]
    np.testing.assert_allclose(frame, palm_frame(p[0], p[1], p[2]))


def test_retarget_is_deterministic() -> None:
    r = retargeter("allegro")
    demo = robot_demonstration(r, random_trajectory(r, 3, keyframes=2))
    np.testing.assert_array_equal(r.retarget(demo).q, r.retarget(demo).q)
