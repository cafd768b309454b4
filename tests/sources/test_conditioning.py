"""Track conditioning's rigid palm: the wrist and finger MCPs fitted as one body."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from pkda_datagen.palm import palm_frame
from pkda_datagen.sources.conditioning import PALM_POINTS_21, fit_rigid_palm

T = 80


def _moving_hand(seed: int = 0) -> np.ndarray:
    """21 keypoints whose palm points are one rigid layout turning and moving over ``T`` frames;
    the other keypoints wander freely (they must be left as they are)."""
    rng = np.random.default_rng(seed)
    layout = np.array(  # wrist, index, middle, ring, little MCP (m), a right palm
        [[0.0, 0.0, 0.0], [0.035, 0.09, 0.0], [0.012, 0.095, 0.004], [-0.01, 0.088, 0.002],
         [-0.03, 0.078, -0.003]]
    )  # fmt: skip
    turn = Rotation.from_rotvec(np.linspace(0, 1.2, T)[:, None] * [0.3, 0.8, 0.5])
    shift = np.linspace([0.1, -0.2, 0.3], [0.3, 0.1, 0.45], T)
    kp = rng.normal(scale=0.05, size=(T, 21, 3))
    for t in range(T):
        kp[t, list(PALM_POINTS_21)] = turn[t].apply(layout) + shift[t]
    return kp


def _palm_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ra = palm_frame(a[:, 0], a[:, 5], a[:, 13])
    rb = palm_frame(b[:, 0], b[:, 5], b[:, 13])
    return np.degrees(Rotation.from_matrix(np.einsum("tji,tjk->tik", ra, rb)).magnitude())


def test_a_rigid_palm_is_kept_and_other_keypoints_are_untouched():
    kp = _moving_hand()
    fitted = fit_rigid_palm(kp)
    np.testing.assert_allclose(fitted, kp, atol=1e-12)


def test_independent_jitter_on_the_palm_points_is_averaged_out():
    truth = _moving_hand()
    noisy = truth + np.random.default_rng(1).normal(scale=0.006, size=truth.shape)
    fitted = fit_rigid_palm(noisy)
    palm = list(PALM_POINTS_21)
    others = [k for k in range(21) if k not in palm]
    np.testing.assert_array_equal(fitted[:, others], noisy[:, others])
    err_noisy = np.linalg.norm(noisy[:, palm] - truth[:, palm], axis=-1).mean()
    err_fitted = np.linalg.norm(fitted[:, palm] - truth[:, palm], axis=-1).mean()
    # a 6-dof fit to 5 points x 3 coordinates leaves about sqrt(6 / 15) = 0.63 of the noise
    assert err_fitted < 0.75 * err_noisy, (err_fitted, err_noisy)
    assert _palm_deg(fitted, truth).mean() < 0.8 * _palm_deg(noisy, truth).mean()
