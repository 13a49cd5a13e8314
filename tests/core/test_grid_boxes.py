"""Grid.support_box / Grid.support_boxes / Grid.middle: one rule for the grid's boxes, the
same floating-point values whichever form a caller uses (the simulator's and the model's
float32 checks depend on them bit for bit)."""
from __future__ import annotations

import numpy as np
import pytest

from nearfield.geometry import Grid


@pytest.mark.parametrize("n_u, n_v, h, h_v, centre", [
    (1, 1, 0.01, None, (0.0, 0.0)),
    (9, 7, 0.01, None, (0.0013, -0.0021)),
    (4, 6, 0.0073, 0.0031, (-0.2, 0.35)),
])
@pytest.mark.parametrize("support", [0.5, 1.0, 1.5, 2.0])
def test_support_boxes_equal_support_box_of_each_position(n_u, n_v, h, h_v, centre, support):
    g = Grid.centred(n_u, n_v, h, centre=centre, h_v=h_v)
    boxes = g.support_boxes(support)
    assert boxes.shape == (n_u, n_v, 2, 2)
    for i in range(n_u):
        for j in range(n_v):
            assert tuple(map(tuple, boxes[i, j])) == g.support_box(support, i, j)   # bit for bit
    # the whole grid's box spans the first position's low edges to the last one's high edges
    # (computed from u0 and n_u directly: equal to within one rounding of u0 + (n − 1)·h)
    (u_lo, u_hi), (v_lo, v_hi) = g.support_box(support)
    assert (u_lo, v_lo) == (boxes[0, 0, 0, 0], boxes[0, 0, 1, 0])
    eps = 2 * np.finfo(float).eps * max(abs(u_hi), abs(v_hi), 1.0)
    assert abs(u_hi - boxes[-1, -1, 0, 1]) <= eps and abs(v_hi - boxes[-1, -1, 1, 1]) <= eps


def test_middle_is_the_centre_the_grid_was_made_about():
    g = Grid.centred(9, 7, 0.01, centre=(0.0013, -0.0021))
    (u0, u1), (v0, v1) = g.span_u, g.span_v
    # c − ½(n − 1)h + ½(n − 1)h and ½(u0 + u1): each a few roundings of terms ≤ the span's ends
    ulp = 2 * np.finfo(float).eps * max(abs(u0), abs(u1), abs(v0), abs(v1))
    np.testing.assert_allclose(g.middle, (0.0013, -0.0021), rtol=0, atol=ulp)
    np.testing.assert_allclose(g.middle, (0.5 * (u0 + u1), 0.5 * (v0 + v1)), rtol=0, atol=ulp)
