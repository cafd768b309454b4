"""The palm frame (paper A.1): proper rotations, its angular Jacobian, and so3_log."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pkda_datagen.palm import palm_frame, palm_frame_angular_jacobian, so3_log


def _points(
    rng: np.random.Generator, n: int | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    shape = (3,) if n is None else (n, 3)
    return rng.normal(size=shape), rng.normal(size=shape), rng.normal(size=shape)


def test_palm_frame_is_a_proper_rotation_single_and_batched() -> None:
    rng = np.random.default_rng(0)
    batch = palm_frame(*_points(rng, 50))
    assert batch.shape == (50, 3, 3)
    eye = np.broadcast_to(np.eye(3), batch.shape)
    np.testing.assert_allclose(batch @ np.swapaxes(batch, -1, -2), eye, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(batch), 1.0, atol=1e-12)
    w, i, r = _points(np.random.default_rng(1), 4)
    single = np.stack([palm_frame(w[k], i[k], r[k]) for k in range(4)])
    np.testing.assert_allclose(single, palm_frame(w, i, r), atol=1e-14)


def test_palm_frame_axes_follow_the_definition() -> None:
    wrist, index, ring = np.zeros(3), np.array([0.02, 0.1, 0.0]), np.array([-0.02, 0.1, 0.0])
    frame = palm_frame(wrist, index, ring)
    np.testing.assert_allclose(frame[:, 0], [1, 0, 0], atol=1e-12)  # radial: ring -> index
    np.testing.assert_allclose(frame[:, 1], [0, 1, 0], atol=1e-12)  # distal: wrist -> MCPs
    np.testing.assert_allclose(frame[:, 2], [0, 0, 1], atol=1e-12)  # normal: radial x distal


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_angular_jacobian_matches_finite_differences(seed: int) -> None:
    rng = np.random.default_rng(seed)
    points = np.stack(_points(rng))
    jacs = rng.normal(size=(3, 3, 7))
    analytic = palm_frame_angular_jacobian(*points, *jacs)
    h = 1e-6
    for j in range(7):
        plus = palm_frame(*(points + h * jacs[:, :, j]))
        minus = palm_frame(*(points - h * jacs[:, :, j]))
        numeric = so3_log(plus @ minus.T) / (2 * h)
        np.testing.assert_allclose(analytic[:, j], numeric, atol=1e-6)


@pytest.mark.parametrize(
    "angle", [0.0, 1e-9, 1e-4, 0.5, 2.0, 3.0, np.pi - 1e-3, np.pi - 1e-6, np.pi - 1e-9, np.pi]
)
def test_so3_log_matches_scipy_rotvec(angle: float) -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        rot = Rotation.from_rotvec(angle * axis)
        ours = so3_log(rot.as_matrix())
        if np.pi - angle < 1e-12:  # exactly pi: both signs are the same rotation
            assert np.linalg.norm(ours) == pytest.approx(np.pi, abs=1e-9)
            np.testing.assert_allclose(
                Rotation.from_rotvec(ours).as_matrix(), rot.as_matrix(), atol=1e-9
            )
            continue
        np.testing.assert_allclose(ours, rot.as_rotvec(), atol=1e-7)
