"""nearfield.metrics: the noise and error metrics of DESIGN §10, against hand computations."""
import numpy as np
import pytest

from nearfield.metrics import bright_pixels, half_difference_noise, relative_l2, relative_rms


def test_bright_pixels_use_channel_mean_and_floor():
    ref = np.array([[[1.0, 1.0, 1.0], [0.04, 0.04, 0.04], [0.0, 0.3, 0.0]]])   # means 1, .04, .1
    assert bright_pixels(ref).tolist() == [[True, False, True]]
    assert not bright_pixels(np.zeros((2, 2, 3))).any()
    assert not bright_pixels(-np.ones((2, 2, 3))).any()


def test_relative_rms_and_l2_closed_forms():
    ref = np.array([[[1.0], [2.0], [0.01]]])
    err = np.array([[[0.1], [0.1], [5.0]]])       # the dim pixel is left out
    assert relative_rms(err, ref) == pytest.approx(np.sqrt((0.1 ** 2 + 0.05 ** 2) / 2), rel=1e-12)
    assert relative_l2(ref + err, ref) == pytest.approx(np.sqrt(0.02) / np.sqrt(5.0), rel=1e-12)
    assert relative_rms(err, np.zeros_like(ref)) == 0.0 and relative_l2(ref, np.zeros_like(ref)) == 0.0


def test_half_difference_noise_matches_known_sigma():
    """Two independent estimates with relative σ = 2 %: 'single' recovers σ, 'mean' σ/√2,
    within the sampling error of the RMS over n pixels (relative ≈ 1/√(2n))."""
    rng = np.random.default_rng(7)
    n, sigma = 40_000, 0.02
    truth = rng.uniform(1.0, 3.0, size=(n, 1, 3))
    a = truth * (1 + sigma * rng.standard_normal((n, 1, 1)))
    b = truth * (1 + sigma * rng.standard_normal((n, 1, 1)))
    tol = 5 / np.sqrt(2 * n)
    assert half_difference_noise(a, b, of="single") == pytest.approx(sigma, rel=tol)
    assert half_difference_noise(a, b) == pytest.approx(sigma / np.sqrt(2), rel=tol)
    with pytest.raises(ValueError, match="of must be"):
        half_difference_noise(a, b, of="both")
