"""The projection identity: the whole chain of conventions (DESIGN §4–§5).

For random signed coefficients L of an exact model, we compute each measurement

    E±_ijkl = ∫ t±_ij(u,v) · χ̃_kl(s,t) · G(u,v,s,t) · L̂(u,v,s,t)  du dv ds dt

by an independent numerical integration — the radiance comes from
``LightFieldModel.radiance_uvst`` (the pointwise definition of L̂), the filters from
the *split* transmittances — then combine E = (max⁺E⁺ − max⁻E⁻)/h². Biorthogonality
says E = L. The quadrature is exact for the integrand: in (u, v) it is piecewise
polynomial between the basis knots, the dual's knots and the split's kinks (zero
crossings), where Gauss–Legendre of order 4 integrates degree ≤ 7 exactly; in (s, t)
it is piecewise constant between the union of all images' cell edges.

With a constant radiance L ≡ 1 (:func:`measure_constant`) the integrand is G itself: the
cell integral ∫∫ G ds dt is closed form (the configuration factor of a parallel rectangle
seen from a point, :func:`_rect_g`), the filter integral the same split-filter Gauss rule at
a higher order (G is analytic within d of the real axis). Those measurements are the
unit-radiance Ḡ, and the ``normalised`` model built from them reproduces the constant.
"""
from __future__ import annotations

import numpy as np
import pytest

from dataclasses import replace

from nearfield.dual import finite_grid_dual, shift_invariant_dual
from nearfield.filters import SplitFilter
from nearfield.normalisation import DualSpec

from conftest import gauss_nodes, random_model


def _uv_breaks(model, dual, pos, axis):
    g = model.geometry.grid
    h, origin, n = (g.h_u, g.u0, g.n_u) if axis == 0 else (g.h_v, g.v0, g.n_v)
    c = origin + pos * h
    knots = [origin + m * h + h * model.basis.breakpoints() for m in range(n)]
    lo, hi = dual.extent(pos)
    br = np.concatenate(knots + [c + h * dual.breakpoints(pos), c + h * dual.zero_crossings(pos),
                                 [c + h * lo, c + h * hi]])
    return br[(br >= c + h * lo) & (br <= c + h * hi)]


def _st_pieces(model, i, j, axis):
    """Sub-intervals of image ij's cells cut by every image's cell edges."""
    px = model.geometry.pixels
    g = model.geometry.grid
    edges = px.edges_s if axis == 0 else px.edges_t
    own = edges(i, j)
    allx = np.unique(np.concatenate([edges(m, n) for m in range(g.n_u) for n in range(g.n_v)]))
    br = np.unique(np.concatenate([own, allx[(allx > own[0]) & (allx < own[-1])]]))
    mid, length = 0.5 * (br[1:] + br[:-1]), np.diff(br)
    cell = np.clip(np.searchsorted(own, mid, side="right") - 1, 0, len(own) - 2)
    return mid, length, cell


def measure(model, dual_u, dual_v, i, j):
    """(E⁺, E⁻, max⁺, max⁻) for image ij: arrays (n_t, n_s, C)."""
    g, px = model.geometry.grid, model.geometry.pixels
    sf = SplitFilter(dual_u, dual_v, i, j)
    un, uw = gauss_nodes(_uv_breaks(model, dual_u, i, 0), 4)
    vn, vw = gauss_nodes(_uv_breaks(model, dual_v, j, 1), 4)
    sm, sl, sk = _st_pieces(model, i, j, 0)
    tm, tl, tk = _st_pieces(model, i, j, 1)
    cu, cv = g.centre(i, j)
    tp, tn = sf.transmittance((un[:, None] - cu) / g.h_u, (vn[None, :] - cv) / g.h_v)  # (U, V)
    U, V, T, S = np.meshgrid(un, vn, tm, sm, indexing="ij")
    GL = model.radiance_uvst(U, V, S, T) * model.geometry.geometric_term(U, V, S, T)[..., None]
    # ∫ over (s,t) pieces of each cell, divided by the cell area A_kl (χ̃ = χ/A)
    area = (tl[:, None] * sl[None, :])[None, None, :, :, None]
    cell_sum = np.zeros(GL.shape[:2] + (px.n_t, px.n_s, GL.shape[-1]))
    np.add.at(cell_sum, (slice(None), slice(None), tk[:, None], sk[None, :]), GL * area)
    cell_sum /= px.cell_area
    w = uw[:, None] * vw[None, :]
    Ep = np.einsum("uv,uvlkc->lkc", w * tp, cell_sum)
    En = np.einsum("uv,uvlkc->lkc", w * tn, cell_sum)
    return Ep, En, sf.scale_positive, sf.scale_negative


def recovered(model, dual_u, dual_v):
    g = model.geometry.grid
    out = np.zeros(model.coefficients.shape)
    for i in range(g.n_u):
        for j in range(g.n_v):
            Ep, En, sp, sn = measure(model, dual_u, dual_v, i, j)
            out[i, j] = SplitFilter.combine(Ep, En, 1.0, sp, sn) / g.cell_area
    return out


@pytest.mark.parametrize("basis", ["bell", "tent", "box"])
def test_projection_identity_finite_grid(setup, basis):
    model = random_model(setup, seed=3, basis=basis)
    g = model.geometry.grid
    du, dv = finite_grid_dual(basis, g.n_u), finite_grid_dual(basis, g.n_v)
    E = recovered(model, du, dv)
    L = model.coefficients
    rel = np.max(np.abs(E - L)) / np.max(np.abs(L))
    assert rel <= 1e-6, f"setup {setup}, {basis}: relative error {rel:.3g}"


def test_projection_identity_shift_invariant_within_biorthogonality(setup):
    """With the truncated shift-invariant dual (on a grid larger than the filter,
    interior positions), |E − L| is bounded by Σ_mn |B_im B_jn − δ| · max|L|."""
    model = random_model(setup, seed=5, n_u=3, n_v=2)
    tol = 1e-3
    d = shift_invariant_dual("bell", tol)
    g = model.geometry.grid
    E = recovered(model, d, d)
    L = model.coefficients
    Bu, Bv = d.biorthogonality_matrix(g.n_u), d.biorthogonality_matrix(g.n_v)
    for i in range(g.n_u):
        for j in range(g.n_v):
            dev = np.abs(np.outer(Bu[i], Bv[j]) - np.outer(np.eye(g.n_u)[i], np.eye(g.n_v)[j]))
            bound = dev.sum() * np.max(np.abs(L)) * (1 + 1e-9) + 1e-12
            assert np.max(np.abs(E[i, j] - L[i, j])) <= bound
    assert np.max(np.abs(E - L)) > 0  # the truncation is visible: the test can fail


def _rect_g(a, b, d):
    """∫_0^a ∫_0^b d²/(d² + x² + y²)² dx dy (signed a, b): π times the configuration factor
    from a point to a parallel rectangle at distance d with a corner above it,
    ½[A/√(1+A²)·atan(B/√(1+A²)) + B/√(1+B²)·atan(A/√(1+B²))], A = a/d, B = b/d."""
    A, B = a / d, b / d
    ra, rb = np.sqrt(1 + A * A), np.sqrt(1 + B * B)
    return 0.5 * (A / ra * np.arctan(B / ra) + B / rb * np.arctan(A / rb))


def measure_constant(model, dual_u, dual_v, i, j, order=6):
    """(E⁺, E⁻, max⁺, max⁻) of image ij for a source of radiance 1: arrays (n_t, n_s, 1),
    through the split filters; (s, t) cell integrals of G in closed form."""
    g, px, d = model.geometry.grid, model.geometry.pixels, model.geometry.d
    sf = SplitFilter(dual_u, dual_v, i, j)
    un, uw = gauss_nodes(_uv_breaks(model, dual_u, i, 0), order)
    vn, vw = gauss_nodes(_uv_breaks(model, dual_v, j, 1), order)
    cu, cv = g.centre(i, j)
    tp, tn = sf.transmittance((un[:, None] - cu) / g.h_u, (vn[None, :] - cv) / g.h_v)  # (U, V)
    a = px.edges_s(i, j)[None, :] - un[:, None]                  # (U, n_s + 1)
    b = px.edges_t(i, j)[None, :] - vn[:, None]                  # (V, n_t + 1)
    F = _rect_g(a[:, None, None, :], b[None, :, :, None], d)    # (U, V, n_t + 1, n_s + 1)
    cell = (F[:, :, 1:, 1:] - F[:, :, 1:, :-1] - F[:, :, :-1, 1:] + F[:, :, :-1, :-1]) / px.cell_area
    w = uw[:, None] * vw[None, :]
    Ep = np.einsum("uv,uvlk->lk", w * tp, cell)[..., None]
    En = np.einsum("uv,uvlk->lk", w * tn, cell)[..., None]
    return Ep, En, sf.scale_positive, sf.scale_negative


@pytest.mark.parametrize("setup, dual_kind", [("A", "finite_grid"), ("B", "shift_invariant")])
def test_normalised_model_is_exact_for_constant_radiance(setup, dual_kind):
    """A source of radiance 1 measured through the split filters and combined as ``process``
    does: the normalised model from those measurements has Lⁿ = 1 and L̂ⁿ = 1 on every ray
    from the grid's interior (partition of unity) to a cell, to the quadrature's round-off;
    the exact and shift-invariant models from the same measurements show their errors
    (the bell's interpolation of G, G's variation over a support: d = 2h here)."""
    base = random_model(setup, seed=7, n_u=4, n_v=3)
    spec = DualSpec(dual_kind, 1e-3)
    g = base.geometry.grid
    du, dv = spec.duals(base.basis, g.n_u, g.n_v)
    E = np.zeros(base.coefficients.shape)
    for i in range(g.n_u):
        for j in range(g.n_v):
            Ep, En, sp, sn = measure_constant(base, du, dv, i, j)
            E[i, j] = SplitFilter.combine(Ep, En, 1.0, sp, sn) / g.cell_area
    exact = replace(base, coefficients=E, dual=spec)
    norm = exact.to_normalised()
    # Gauss–Legendre of order 6 on pieces ≤ h/2 of an integrand analytic within d = 2h of
    # the real axis: error ~ (h/8d)^12 ≈ 4e-15; what remains is float64 round-off of sums of
    # ~1e4 terms of mixed sign (the dual's lobes) and of the closed forms: 1e-12 ≈ 1e4 ulp
    assert np.max(np.abs(norm.coefficients - 1.0)) < 1e-12
    # rays from the grid's interior (Σ φ_ij = 1 on [u_1, u_{n−2}], bell support ±h) that end
    # inside the cells of every image whose φ_ij covers their start (there Σ φ χ = 1)
    rng = np.random.default_rng(0)
    n = 4000
    u = rng.uniform(g.u0 + g.h_u, g.u0 + (g.n_u - 2) * g.h_u, n)
    v = rng.uniform(g.v0 + g.h_v, g.v0 + (g.n_v - 2) * g.h_v, n)
    px = base.geometry.pixels
    s = u + rng.uniform(-0.01, 0.01, n)
    t = v + rng.uniform(-0.01, 0.01, n)
    ok = np.ones(n, bool)
    for i in range(g.n_u):
        for j in range(g.n_v):
            cu, cv = g.centre(i, j)
            covers = base.basis.value((u - cu) / g.h_u) * base.basis.value((v - cv) / g.h_v) > 0
            es, et = px.edges_s(i, j), px.edges_t(i, j)
            inside = (s >= es[0]) & (s < es[-1]) & (t >= et[0]) & (t < et[-1])
            ok &= inside | ~covers
    assert ok.sum() >= 200
    u, v, s, t = u[ok], v[ok], s[ok], t[ok]
    err = {k: np.max(np.abs(m.radiance_uvst(u, v, s, t)[..., 0] - 1.0))
           for k, m in (("normalised", norm), ("exact", exact), ("shift_invariant", exact.to_shift_invariant()))}
    assert err["normalised"] < 1e-12, err
    # the other kinds' errors are of order (h/d)²/10 ≈ 2 %, far above any quadrature error
    assert err["exact"] > 1e-3 and err["shift_invariant"] > 1e-3, err
