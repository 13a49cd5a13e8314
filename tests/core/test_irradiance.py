"""Irradiance, flux and far field of a model against independent integration (DESIGN §5).

The reference integrates E(x) = ∫_S L̂(y→x) cosθ_y cosθ_x / |x − y|² dA_y with
L̂ from ``LightFieldModel.radiance`` (rays, not the closed form) and composite
Gauss–Legendre between every line where the integrand is non-smooth: the basis
knots and the lines on S whose rays through x cross a cell edge on M. The line
for an edge at s_e is where the line from (s_e, z_s + d) through x meets S.
"""
from __future__ import annotations

import numpy as np
import pytest

from conftest import gauss_nodes, random_model


def _edge_preimages(model, x, axis):
    geo = model.geometry
    g, px = geo.grid, geo.pixels
    edges = px.edges_s if axis == 0 else px.edges_t
    e = np.unique(np.concatenate([edges(i, j) for i in range(g.n_u) for j in range(g.n_v)]))
    zx = x[2] - geo.z_s
    if zx == geo.d:  # x on M: every ray hits x, no cell edge crosses S
        return np.empty(0)
    lam = geo.d / (geo.d - zx)   # point on the line m + λ(x − m) at z = z_s
    return e + lam * (x[axis] - e)


def reference_irradiance(model, x, n, order=4):
    geo = model.geometry
    g = geo.grid
    b = model.basis.support
    lo_u, hi_u = g.u0 - b * g.h_u, g.u0 + (g.n_u - 1 + b) * g.h_u
    lo_v, hi_v = g.v0 - b * g.h_v, g.v0 + (g.n_v - 1 + b) * g.h_v
    ku = np.concatenate([g.u0 + m * g.h_u + g.h_u * model.basis.breakpoints() for m in range(g.n_u)])
    kv = np.concatenate([g.v0 + m * g.h_v + g.h_v * model.basis.breakpoints() for m in range(g.n_v)])
    bu = np.concatenate([ku, _edge_preimages(model, x, 0), [lo_u, hi_u]])
    bv = np.concatenate([kv, _edge_preimages(model, x, 1), [lo_v, hi_v]])
    un, uw = gauss_nodes(np.clip(bu, lo_u, hi_u), order)
    vn, vw = gauss_nodes(np.clip(bv, lo_v, hi_v), order)
    U, V = np.meshgrid(un, vn, indexing="ij")
    y = np.stack([U, V, np.full_like(U, geo.z_s)], axis=-1)
    w = x - y
    r = np.linalg.norm(w, axis=-1)
    dirs = w / r[..., None]
    L = model.radiance(y, dirs)
    cos_y = dirs[..., 2]
    cos_x = np.maximum(0.0, -(dirs @ n))
    return np.einsum("uv,uvc->c", (uw[:, None] * vw[None, :]) * cos_y * cos_x / r ** 2, L)


POINTS = [  # (point, normal): beyond M, between S and M, on M, oblique normal
    ((0.003, 0.001, 0.10), (0.0, 0.0, -1.0)),
    ((0.010, -0.005, 0.05), (0.3, 0.0, -1.0)),
    ((-0.004, 0.002, 0.012), (0.0, 0.2, -1.0)),
    ((0.002, 0.000, 0.02), (0.0, 0.0, -1.0)),
    ((0.030, 0.010, 0.35), (-0.2, -0.1, -1.0)),
]


def _unit(n):
    n = np.asarray(n, float)
    return n / np.linalg.norm(n)


@pytest.mark.parametrize("x,n", POINTS)
def test_exact_irradiance_matches_integration(setup, x, n):
    model = random_model(setup, seed=11)
    absm = random_model(setup, seed=11)
    object.__setattr__(absm, "coefficients", np.abs(model.coefficients))
    x, n = np.asarray(x), _unit(n)
    e = model.irradiance(x, n)
    ref = reference_irradiance(model, x, n)
    scale = reference_irradiance(absm, x, n)  # Σ|contributions|: no cancellation in the bound
    # closed form vs Gauss exact on smooth pieces: agreement to round-off
    assert np.all(np.abs(e - ref) <= 1e-9 * scale + 1e-300), (e, ref)


def test_shift_invariant_irradiance_converges_with_subdivisions(setup):
    model = random_model(setup, seed=2).to_shift_invariant()
    x, n = np.array([0.004, -0.002, 0.03]), _unit((0.1, 0.0, -1.0))
    ref = reference_irradiance(model, x, n, order=6)
    errs = [abs(model.irradiance(x, n, subdivisions=k)[0] - ref[0]) for k in (1, 4, 16)]
    # midpoint rule on the smooth factor 1/r⁴: error falls ~ k⁻²
    assert errs[2] < errs[1] < errs[0]
    assert errs[2] <= 2e-3 * abs(ref[0]) + 1e-3 * np.abs(ref).max()


def test_irradiance_across_the_horizon_is_finite_and_close(setup):
    """Normal nearly parallel to S: the horizon n·(y − x) = 0 cuts the supports."""
    model = random_model(setup, seed=4)
    model_abs = random_model(setup, seed=4)
    object.__setattr__(model_abs, "coefficients", np.abs(model.coefficients))
    x, n = np.array([0.001, 0.0, 0.04]), _unit((1.0, 0.0, -0.05))
    e = model.irradiance(x, n)
    assert np.all(np.isfinite(e))
    ref = reference_irradiance(model, x, n, order=8)
    scale = reference_irradiance(model_abs, x, n, order=8)
    # only the 16×16 sub-blocks the horizon cuts are approximate
    assert abs(e[0] - ref[0]) <= 0.1 * scale[0]


def test_irradiance_behind_or_on_S_is_zero_not_nan(setup):
    model = random_model(setup)
    pts = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -0.1], [0.0, 0.0, 1e-300], [0.0, 0.0, 1e-12]])
    e = model.irradiance(pts, np.array([0.0, 0.0, -1.0]))
    assert np.all(np.isfinite(e))
    assert np.all(e[:2] == 0)


def test_flux_equals_irradiance_integrated_over_a_large_plane(setup):
    """Φ = Σ L h² A against ∫ E over the plane z = 2d that catches every ray (≤ 0.5 %)."""
    model = random_model(setup, seed=7)
    object.__setattr__(model, "coefficients", np.abs(model.coefficients))  # physical: ≥ 0
    geo = model.geometry
    z = geo.z_s + 2 * geo.d
    n = 700
    half = 0.075
    c = (np.arange(n) + 0.5) / n * 2 * half - half
    X, Y = np.meshgrid(c, c, indexing="ij")
    pts = np.stack([X, Y, np.full_like(X, z)], axis=-1).reshape(-1, 3)
    E = model.irradiance(pts, np.array([0.0, 0.0, -1.0]))
    total = E.sum(axis=0) * (2 * half / n) ** 2
    # every ray from the grid's support through M's cells lands inside the square
    assert np.max(np.abs(pts[E[:, 0] > 0, :2])) < half - 2 * half / n
    assert np.allclose(total, model.flux(), rtol=5e-3)


def test_far_field_is_the_limit_of_irradiance(setup):
    model = random_model(setup, seed=9)
    rng = np.random.default_rng(0)
    w = rng.normal(size=(6, 3)) * [0.2, 0.2, 0.0] + [0.0, 0.0, 1.0]
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    R = 1e4
    I = model.far_field(w)
    E = model.irradiance(w * R, -w) * R ** 2
    Iabs = np.abs(model.coefficients).sum() * model.geometry.grid.cell_area  # scale
    assert np.all(np.abs(I - E) <= 1e-4 * np.maximum(np.abs(I), 1e-3 * Iabs))
    assert np.all(model.far_field(np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])) == 0)


def test_radiance_of_exact_model_is_reproduced_pointwise(setup):
    """L̂·G summed over the basis equals Σ L φ χ at a ray inside one cell."""
    model = random_model(setup, seed=1)
    geo = model.geometry
    g, px = geo.grid, geo.pixels
    i, j = 1, 0
    u, v = g.centre(i, j)
    s, t = px.cell_centres(i, j)
    L = model.radiance_uvst(u, v, s[2], t[1]) * geo.geometric_term(u, v, s[2], t[1])
    # at the centre of a bell support only φ_ij = 1 is non-zero (the bell is interpolating)
    assert np.allclose(L, model.coefficients[i, j, 1, 2], rtol=1e-14)
