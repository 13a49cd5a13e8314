"""acquire.tabulated: piecewise-constant 2D densities, their float32 CDFs, the Dr.Jit
hierarchical sampler and the realised pdf it reports."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

import nearfield  # noqa: F401  (configures libLLVM before Dr.Jit loads)
from nearfield.acquire.tabulated import Tabulated2D, cdfs

ORIGIN, CELL = (-0.3, 0.1), (0.05, 0.02)
P_CRIT = 1e-4



def _weights(seed=3):
    """Two stacked 7×11 grids with zero rows, zero columns, a subnormal-ish weight and a
    heavy dynamic range."""
    rng = np.random.default_rng(seed)
    w = rng.gamma(0.5, size=(2, 7, 11))
    w[0, 2] = 0.0           # an empty row
    w[1, :, 4] = 0.0        # an empty column
    w[0, 5, 3] = 1e-30      # a weight float32 cannot resolve against the others
    w[1, 6, 10] = 1e3       # one dominant cell
    return w


def _draw(mi, tab, tile, n, seed):
    sample, pdf = tab.kernel(mi)
    rng = np.random.default_rng(seed)
    xi = rng.random((2, n), dtype=np.float32)           # [0, 1) exactly, like a sampler
    tiles = mi.UInt32(np.full(n, tile, np.uint32))
    x, y, p = sample(tiles, mi.Point2f(mi.Float(xi[0]), mi.Float(xi[1])))
    x, y, p = (np.asarray(a, np.float64) for a in (x, y, p))
    p_fn = np.asarray(pdf(tiles, mi.Float(x.astype(np.float32)), mi.Float(y.astype(np.float32))), np.float64)
    return x, y, p, p_fn


def _cells(tab, x, y):
    i = np.floor((x - tab.origin[0]) / tab.cell[0]).astype(np.int64)
    j = np.floor((y - tab.origin[1]) / tab.cell[1]).astype(np.int64)
    return i, j


def test_cdfs_shape_ends_and_empty_rows():
    w = _weights()[0]
    marg, cond = cdfs(w)
    assert marg.dtype == np.float32 and cond.dtype == np.float32
    assert marg.shape == (8,) and cond.shape == (7, 12)
    assert marg[0] == 0.0 and marg[-1] == 1.0
    assert np.all(cond[:, 0] == 0.0) and np.all(cond[:, -1] == 1.0)
    assert np.all(np.diff(marg) >= 0) and np.all(np.diff(cond, axis=1) >= 0)
    assert marg[3] == marg[2]                       # the empty row has no mass
    np.testing.assert_allclose(np.diff(cond[2]), 1.0 / 11, atol=1e-7)   # uniform conditional


def test_pmf_matches_weights_and_sums_to_one():
    w = _weights()
    tab = Tabulated2D.from_weights(w, ORIGIN, CELL)
    assert tab.shape == (11, 7) and tab.marginal.shape == (2, 8) and tab.conditional.shape == (2, 7, 12)
    for t in range(2):
        pmf = tab.pmf(t)
        assert abs(pmf.sum() - 1.0) < 1e-12
        assert np.all(pmf >= 0)
        assert np.all(pmf[w[t] == 0] == 0.0)            # zero weight → never drawn
        # float32 CDFs: each cell probability within a few float32 ulps of the exact one
        np.testing.assert_allclose(pmf, w[t] / w[t].sum(), rtol=0, atol=4 * np.finfo(np.float32).eps)
    # 2D input is a single tile
    single = Tabulated2D.from_weights(w[0], ORIGIN, CELL)
    np.testing.assert_array_equal(single.pmf(0), tab.pmf(0))


@pytest.mark.parametrize("scale", [1e-200, 1e-30, 1.0, 1e200])
def test_realised_pmf_sums_to_one_with_tiny_weights(scale):
    rng = np.random.default_rng(11)
    w = rng.random((9, 13)) * scale
    w[0, 0] = scale * 1e-12                              # unresolvable in float32
    w[4] = 0.0
    tab = Tabulated2D.from_weights(w, (0, 0), (1, 1))
    pmf = tab.pmf(0)
    assert np.all(np.isfinite(pmf))
    assert abs(pmf.sum() - 1.0) < 1e-12
    assert np.all(pmf[4] == 0)
    np.testing.assert_allclose(pmf, w / w.sum(), atol=4 * np.finfo(np.float32).eps)


def test_pdf_integrates_to_one_and_vanishes_outside():
    w = _weights()
    tab = Tabulated2D.from_weights(w, ORIGIN, CELL)
    n_x, n_y = tab.shape
    # the pdf is constant on cells: midpoint quadrature with 3×3 points per cell is exact
    o = (np.arange(3) + 0.5) / 3
    xs = ORIGIN[0] + (np.arange(n_x)[:, None] + o[None, :]).ravel() * CELL[0]
    ys = ORIGIN[1] + (np.arange(n_y)[:, None] + o[None, :]).ravel() * CELL[1]
    X, Y = np.meshgrid(xs, ys)
    for t in range(2):
        integral = tab.pdf(X, Y, t).sum() * CELL[0] * CELL[1] / 9
        assert abs(integral - 1.0) < 1e-12
    eps = 1e-9
    x1, y1 = ORIGIN[0] + n_x * CELL[0], ORIGIN[1] + n_y * CELL[1]
    outside_x = np.array([ORIGIN[0] - eps, x1 + eps, 0.5 * (ORIGIN[0] + x1), 0.5 * (ORIGIN[0] + x1)])
    outside_y = np.array([0.5 * (ORIGIN[1] + y1), 0.5 * (ORIGIN[1] + y1), ORIGIN[1] - eps, y1])
    assert np.all(tab.pdf(outside_x, outside_y, 1) == 0.0)


def test_kernel_pdf_vanishes_outside(mi):
    tab = Tabulated2D.from_weights(np.ones((3, 4)), (0.0, 0.0), (1.0, 1.0))
    _, pdf = tab.kernel(mi)
    x = mi.Float([-0.5, 4.5, 2.0, 2.0, 2.0])
    y = mi.Float([1.0, 1.0, -0.5, 3.5, 1.5])
    np.testing.assert_allclose(np.asarray(pdf(mi.UInt32(0), x, y)), [0, 0, 0, 0, 1 / 12], rtol=1e-6)


@pytest.mark.parametrize("tile", [0, 1])
def test_kernel_samples_follow_pmf(mi, tile):
    """Pearson χ² over the cells (cells with expected count < 5 merged), fixed seed,
    critical value at p = 1e-4."""
    w = _weights()
    tab = Tabulated2D.from_weights(w, ORIGIN, CELL)
    n = 200_000
    x, y, p, p_fn = _draw(mi, tab, tile, n, seed=100 + tile)
    i, j = _cells(tab, x, y)
    n_x, n_y = tab.shape
    assert np.all((i >= 0) & (i < n_x) & (j >= 0) & (j < n_y))
    counts = np.zeros((n_y, n_x))
    np.add.at(counts, (j, i), 1)
    pmf = tab.pmf(tile)
    assert counts[pmf == 0].sum() == 0                  # zero rows/cells never drawn
    assert counts[w[tile] == 0].sum() == 0
    expected = n * pmf.ravel()
    obs = counts.ravel()
    big = expected >= 5
    e_b = np.append(expected[big], expected[~big].sum())
    o_b = np.append(obs[big], obs[~big].sum())
    keep = e_b > 0
    chi2 = (((o_b - e_b) ** 2)[keep] / e_b[keep]).sum()
    dof = keep.sum() - 1
    assert chi2 < stats.chi2.ppf(1 - P_CRIT, dof), (chi2, dof)


@pytest.mark.parametrize("tile", [0, 1])
def test_reported_pdf_is_the_pdf_at_the_sample(mi, tile):
    tab = Tabulated2D.from_weights(_weights(), ORIGIN, CELL)
    x, y, p, p_fn = _draw(mi, tab, tile, 50_000, seed=7 + tile)
    assert np.all(p > 0)
    np.testing.assert_allclose(p_fn, p, rtol=1e-6)                  # Dr.Jit pdf(x) at the sample
    np.testing.assert_allclose(tab.pdf(x, y, tile), p, rtol=1e-5)   # numpy (float64 lookup)


def test_positions_uniform_inside_cells(mi):
    """The remainders place the point uniformly inside its cell (a 1-cell-wide strip in
    x: the x remainder over a row's cells is uniform)."""
    tab = Tabulated2D.from_weights(np.array([[1.0, 3.0]]), (0.0, 0.0), (1.0, 1.0))
    x, y, p, _ = _draw(mi, tab, 0, 100_000, seed=5)
    frac_x, frac_y = x - np.floor(x), y
    for f in (frac_x, frac_y):
        res = stats.kstest(f, "uniform")
        assert res.pvalue > P_CRIT
    np.testing.assert_allclose(np.mean(x >= 1.0), 0.75, atol=5 * np.sqrt(0.75 * 0.25 / 100_000))


def test_stratification_is_kept(mi):
    """Stratified ξ (one per cell of a 64×64 grid) give exactly pmf·N samples per cell of a
    uniform 8×8 density: the inversion is monotone per axis."""
    tab = Tabulated2D.from_weights(np.ones((8, 8)), (0.0, 0.0), (1.0, 1.0))
    sample, _ = tab.kernel(mi)
    g = (np.arange(64) + 0.5) / 64
    X, Y = np.meshgrid(g, g)
    x, y, p = sample(mi.UInt32(0), mi.Point2f(mi.Float(X.ravel().astype(np.float32)),
                                               mi.Float(Y.ravel().astype(np.float32))))
    i = np.floor(np.asarray(x)).astype(int)
    j = np.floor(np.asarray(y)).astype(int)
    counts = np.zeros((8, 8))
    np.add.at(counts, (j, i), 1)
    assert np.all(counts == 64)
    np.testing.assert_allclose(np.asarray(p), 1 / 64, rtol=1e-6)
