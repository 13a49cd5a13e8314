"""Against a truth binned from rays (each value its cell's mean) the model is averaged over
each cell at its 2 × 2 Gauss–Legendre points: exact for bicubic variation, where the centre
value is off by (p²/24)·∇²E."""
from __future__ import annotations

import numpy as np
import pytest

from nearfield.process.evaluate import CELL_NODES, _plane_irradiance


class _Polynomial:
    """A stand-in model: E(x, y) = x³y + 2x²y² − y³ + 1 on every channel [W m⁻²]."""

    def irradiance(self, pts, normal):
        x, y = pts[..., 0], pts[..., 1]
        e = x ** 3 * y + 2 * x ** 2 * y ** 2 - y ** 3 + 1.0
        return np.repeat(e[..., None], 3, axis=-1)


def _exact_cell_means(origin, pitch, shape):
    """∫∫ E over each cell / its area, from the antiderivative (x⁴y²/8 + 2x³y³/9 − xy⁴/4 + xy)."""
    def F(x, y):
        return x ** 4 * y ** 2 / 8 + 2 * x ** 3 * y ** 3 / 9 - x * y ** 4 / 4 + x * y
    xs = origin[0] + np.arange(shape[0]) * pitch[0]
    ys = origin[1] + np.arange(shape[1]) * pitch[1]
    X, Y = np.meshgrid(xs, ys)
    x0, x1, y0, y1 = X - pitch[0] / 2, X + pitch[0] / 2, Y - pitch[1] / 2, Y + pitch[1] / 2
    return (F(x1, y1) - F(x0, y1) - F(x1, y0) + F(x0, y0)) / (pitch[0] * pitch[1])


def test_cell_mean_is_exact_for_bicubic_variation():
    origin, pitch, shape = (-0.3, -0.2), (0.1, 0.05), (7, 9)
    got = _plane_irradiance(_Polynomial(), origin, pitch, shape, 0.5, cell_mean=True)
    want = _exact_cell_means(origin, pitch, shape)
    np.testing.assert_allclose(got[..., 1], want, rtol=1e-12, atol=1e-14)
    centre = _plane_irradiance(_Polynomial(), origin, pitch, shape, 0.5, cell_mean=False)
    # the centre values differ from the means by the curvature term, which is not zero here
    assert np.abs(centre[..., 1] - want).max() > 1e-5
    assert CELL_NODES == pytest.approx((-0.5 / np.sqrt(3), 0.5 / np.sqrt(3)))


def test_truth_planes_say_whether_they_are_cell_means():
    from nearfield.process.evaluate import _is_cell_mean
    assert _is_cell_mean({"sampling": "cell mean"})
    # datasets written before the key: their method or quantity says it
    assert _is_cell_mean({"method": "light tracing, cell means"})
    assert _is_cell_mean({"quantity": "irradiance W/m^2 on a surface facing the source (normal −z), the rays "
                                      "binned over each cell (cell mean)"})
    assert not _is_cell_mean({"method": "monte carlo", "quantity": "irradiance W/m^2"})
