"""The frame statistics from histograms equal the ones from sorting every pixel."""

from __future__ import annotations

import numpy as np
import pytest

from pkda_datagen.export.videos import QUANTILES, _downsampled, frame_statistics


def _by_sorting(frames: np.ndarray) -> dict[str, np.ndarray]:
    pixels = np.concatenate([_downsampled(f).reshape(-1, 3) for f in frames]).astype(np.float64)
    stats = {
        "min": pixels.min(axis=0),
        "max": pixels.max(axis=0),
        "mean": pixels.mean(axis=0),
        "std": pixels.std(axis=0),
        "count": np.array([pixels.shape[0]]),
    }
    for q, value in zip(QUANTILES, np.quantile(pixels, QUANTILES, axis=0)):
        stats[f"q{int(round(q * 100)):02d}"] = value
    return stats


@pytest.mark.parametrize("shape", [(7, 24, 32, 3), (3, 320, 480, 3), (2, 1, 1, 3)])
def test_histogram_statistics_equal_sorted_ones(shape):
    rng = np.random.default_rng(sum(shape))
    frames = rng.integers(0, 256, size=shape, dtype=np.uint8)
    frames[:, : max(1, shape[1] // 3)] = 17  # a flat band, as a table top gives
    frames[..., 2] //= 4  # channels with different ranges
    ours, reference = frame_statistics(frames), _by_sorting(frames)
    assert sorted(ours) == sorted(reference)
    for name in ("min", "max", "count"):
        np.testing.assert_array_equal(ours[name], reference[name])
    np.testing.assert_allclose(ours["mean"], reference["mean"], rtol=1e-14)
    np.testing.assert_allclose(ours["std"], reference["std"], rtol=1e-9, atol=1e-12)
    for q in QUANTILES:
        key = f"q{int(round(q * 100)):02d}"
        np.testing.assert_allclose(ours[key], reference[key], rtol=1e-12, err_msg=key)
