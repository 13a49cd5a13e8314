"""Tests for the two-plane geometry (nearfield.geometry, DESIGN §3)."""
from __future__ import annotations

import numpy as np
import pytest

from nearfield.errors import ConfigError
from nearfield.geometry import Grid, PixelMapping, TwoPlaneGeometry, geometric_term


def test_geometric_term_from_vectors():
    # G = cosθ_S·cosθ_M / R², the cosines taken against the planes' common normal +z,
    # computed here from explicit 3D vectors (a formula independent of d²/R⁴).
    rng = np.random.default_rng(0)
    z_s, d = 0.3, 0.9
    u, v, s, t = rng.uniform(-1, 1, (4, 500))
    p_s = np.stack([u, v, np.full_like(u, z_s)], axis=-1)
    p_m = np.stack([s, t, np.full_like(s, z_s + d)], axis=-1)
    ray = p_m - p_s
    R = np.linalg.norm(ray, axis=-1)
    n = np.array([0.0, 0.0, 1.0])
    cos_s = ray @ n / R
    cos_m = ray @ n / R  # the planes are parallel
    want = cos_s * cos_m / R ** 2
    np.testing.assert_allclose(geometric_term(u, v, s, t, d), want, rtol=1e-13, atol=0)
    geo = TwoPlaneGeometry(z_s, d, Grid.centred(2, 2, 0.1),
                           PixelMapping.fixed(Grid.centred(2, 2, 0.1), 3, 3, 0.1))
    np.testing.assert_allclose(geo.geometric_term(u, v, s, t), want, rtol=1e-13, atol=0)
    # on axis G = 1/d²
    assert geometric_term(0.2, -0.1, 0.2, -0.1, d) == pytest.approx(1 / d ** 2, rel=1e-15)


def test_grid_centred():
    g = Grid.centred(4, 3, 0.5, centre=(1.0, -2.0))
    c = g.centres()
    assert c.shape == (4, 3, 2)
    np.testing.assert_allclose(c.reshape(-1, 2).mean(axis=0), [1.0, -2.0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(c[1, 0] - c[0, 0], [0.5, 0.0])
    np.testing.assert_allclose(c[0, 1] - c[0, 0], [0.0, 0.5])
    assert (g.u0, g.v0) == (1.0 - 0.75, -2.0 - 0.5)
    assert g.shape == (4, 3) and g.cell_area == 0.25
    u, v = g.centre(3, 2)
    assert (u, v) == pytest.approx((1.75, -1.5))
    g2 = Grid.centred(2, 5, 0.1, h_v=0.2)
    assert g2.h_v == 0.2 and g2.centres()[0, :, 1].mean() == pytest.approx(0.0, abs=1e-15)
    assert g2.cell_area == pytest.approx(0.02)


def test_moving_mapping_follows_filter():
    # Setup A: cell (k, l) of image ij lies at c_ij + o_kl.
    g = Grid.centred(3, 2, 0.01, centre=(0.05, -0.02))
    px = PixelMapping.moving(g, 8, 6, 0.001, offset=(0.002, 0.0))
    c = g.centres()
    base = px.origins - c
    np.testing.assert_allclose(base, np.broadcast_to(base[0, 0], base.shape), rtol=0, atol=1e-15)
    for i in range(3):
        for j in range(2):
            s, t = px.cell_centres(i, j)
            assert s.shape == (8,) and t.shape == (6,)
            # the sensor's centre is c_ij + offset
            assert s.mean() == pytest.approx(c[i, j, 0] + 0.002, abs=1e-15)
            assert t.mean() == pytest.approx(c[i, j, 1], abs=1e-15)
            np.testing.assert_allclose(np.diff(s), 0.001, rtol=1e-9)


def test_fixed_mapping_is_constant():
    # Setup B: one cell grid on the screen for every image.
    g = Grid.centred(3, 2, 0.01)
    px = PixelMapping.fixed(g, 10, 4, 0.02, 0.03, centre=(0.1, 0.2))
    assert px.origins.shape == (3, 2, 2)
    assert np.all(px.origins == px.origins[0, 0])
    np.testing.assert_allclose(px.origins[0, 0], [0.1 - 0.1, 0.2 - 0.06])
    s, t = px.cell_centres(2, 1)
    np.testing.assert_allclose(s, 0.0 + (np.arange(10) + 0.5) * 0.02)
    np.testing.assert_allclose(t, 0.14 + (np.arange(4) + 0.5) * 0.03)
    assert px.cell_area == pytest.approx(0.02 * 0.03)


def test_edges_and_affine():
    g = Grid.centred(2, 2, 0.01)
    px = PixelMapping.moving(g, 4, 3, 0.5e-3)
    es, et = px.edges_s(1, 0), px.edges_t(1, 0)
    assert len(es) == 5 and len(et) == 4
    s, t = px.cell_centres(1, 0)
    np.testing.assert_allclose(s, 0.5 * (es[:-1] + es[1:]))
    np.testing.assert_allclose(t, 0.5 * (et[:-1] + et[1:]))
    A = np.array(px.affine(1, 0))
    corner = A @ np.array([2, 1, 1])
    np.testing.assert_allclose(corner, [es[2], et[1]])


def test_centre_geometric_term():
    g = Grid.centred(2, 3, 0.02)
    px = PixelMapping.moving(g, 4, 5, 0.01)
    geo = TwoPlaneGeometry(0.0, 0.5, g, px)
    G = geo.centre_geometric_term()
    assert G.shape == (2, 3, 5, 4)
    i, j, l, k = 1, 2, 3, 0
    u, v = g.centre(i, j)
    s, t = px.cell_centres(i, j)
    assert G[i, j, l, k] == pytest.approx(geometric_term(u, v, s[k], t[l], 0.5), rel=1e-15)


def test_to_dict_round_trip():
    g = Grid.centred(2, 3, 0.02, centre=(0.1, 0.0))
    px = PixelMapping.moving(g, 4, 5, 0.01)
    geo = TwoPlaneGeometry(0.25, 0.5, g, px)
    d = geo.to_dict()
    assert d["z_s"] == 0.25 and d["d"] == 0.5
    g2 = Grid(**d["grid"])
    assert g2 == g
    px2 = PixelMapping(**{**d["pixels"], "origins": np.asarray(d["pixels"]["origins"])})
    assert np.array_equal(px2.origins, px.origins)


# -- validation --------------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs", [
    dict(n_u=0), dict(n_v=-1), dict(n_u=2.5), dict(h_u=-0.1), dict(h_v=0.0),
    dict(h_u=float("nan")), dict(h_v=float("inf")),
])
def test_bad_grid(kwargs):
    base = dict(n_u=2, n_v=2, h_u=0.1, h_v=0.1, u0=0.0, v0=0.0)
    with pytest.raises(ConfigError):
        Grid(**{**base, **kwargs})


def test_bad_centred_grid():
    with pytest.raises(ConfigError, match="n_u"):
        Grid.centred(0, 2, 0.1)
    with pytest.raises(ConfigError, match="h_u"):
        Grid.centred(2, 2, -0.1)


def _origins(n_u=2, n_v=2):
    return np.zeros((n_u, n_v, 2))


@pytest.mark.parametrize("kwargs", [
    dict(n_s=0), dict(n_t=-2), dict(n_s=1.5), dict(pitch_s=0.0), dict(pitch_t=-1e-3),
    dict(pitch_s=float("nan")),
    dict(origins=np.full((2, 2, 2), np.nan)),
    dict(origins=np.array([[[0.0, np.inf]]])),
    dict(origins=np.zeros((2, 2, 3))),
    dict(origins=np.zeros((2, 2))),
])
def test_bad_pixel_mapping(kwargs):
    base = dict(n_s=3, n_t=3, pitch_s=1e-3, pitch_t=1e-3, origins=_origins())
    with pytest.raises(ConfigError):
        PixelMapping(**{**base, **kwargs})


@pytest.mark.parametrize("z_s,d,grid_n", [
    (float("nan"), 0.5, 2), (0.0, 0.0, 2), (0.0, -0.5, 2), (0.0, float("inf"), 2),
    (0.0, 0.5, 3),  # mapping built for a 2×2 grid, grid is 3×2
])
def test_bad_two_plane_geometry(z_s, d, grid_n):
    px = PixelMapping(3, 3, 1e-3, 1e-3, _origins())
    with pytest.raises(ConfigError):
        TwoPlaneGeometry(z_s, d, Grid(grid_n, 2, 0.1, 0.1, 0.0, 0.0), px)
