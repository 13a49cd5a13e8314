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
"""
from __future__ import annotations

import numpy as np
import pytest

from nearfield.dual import finite_grid_dual, shift_invariant_dual
from nearfield.filters import SplitFilter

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
