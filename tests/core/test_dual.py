"""Tests for dual bases (nearfield.dual, DESIGN §4).

Biorthogonality is checked both through the library's own Gram-based matrix and by
independent Gauss–Legendre quadrature of ⟨φ̃_i, φ_j⟩ on the pieces between breakpoints.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import nearfield.dual as dual_mod
from nearfield.basis import BASES, Basis
from nearfield.dual import (DUAL_KINDS, finite_grid_dual, gram_symbol_bounds, make_dual,
                            shift_invariant_dual)
from nearfield.errors import ConfigError, NumericalError

NAMES = sorted(BASES)
TOLERANCES = (1e-2, 1e-4, 1e-6)


def _gauss_inner(f, g, breaks, nodes: int = 6) -> float:
    """∫ f g by Gauss–Legendre on each piece between consecutive breakpoints; both are
    polynomials of degree ≤ 3 there, so 6 nodes (exact to degree 11) are exact."""
    t, w = np.polynomial.legendre.leggauss(nodes)
    total = 0.0
    for a, b in zip(breaks[:-1], breaks[1:]):
        x = 0.5 * (b - a) * t + 0.5 * (a + b)
        total += 0.5 * (b - a) * float(np.sum(w * f(x) * g(x)))
    return total


def _ls_error(basis: Basis, N: int) -> float:
    """Max-norm biorthogonality error of the least-squares dual with |n| ≤ N, recomputed
    here from the Gram sequence (the construction DESIGN §4 / nearfield.dual describe)."""
    g = basis.gram_sequence()
    K = len(g) - 1
    rows = np.arange(-N - K, N + K + 1)
    cols = np.arange(-N, N + 1)
    lag = np.abs(np.subtract.outer(rows, cols))
    A = np.where(lag <= K, g[np.minimum(lag, K)], 0.0)
    rhs = (rows == 0).astype(float)
    c = np.linalg.lstsq(A, rhs, rcond=None)[0]
    c = 0.5 * (c + c[::-1])
    return float(np.max(np.abs(A @ c - rhs)))


def _wide() -> Basis:
    """A box of width 2 (height ½) on a unit grid: ĝ(ω) = ½ + ½cos ω vanishes at ω = π."""
    return Basis("wide", (-1.0, 1.0), ((0.5,),))


def _dense(d, i: int = 0, per_unit: int = 10_000):
    """Dense samples of φ̃_i over its extent; the grid contains every breakpoint (all are
    multiples of ½ for the registered bases), so kinks are sampled exactly."""
    a, b = d.extent(i)
    x = np.linspace(a, b, int(round((b - a) * per_unit)) + 1)
    return x, d.value(x, i)


# -- finite grid ------------------------------------------------------------------------

@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("n", [1, 2, 5, 9])
def test_finite_grid_biorthogonal(name, n):
    d = finite_grid_dual(BASES[name], n)
    assert d.kind == "finite_grid" and d.n == n
    assert d.coeffs.shape == (n, n)
    assert d.biorthogonality_error <= 1e-12
    B = d.biorthogonality_matrix()
    assert np.max(np.abs(B - np.eye(n))) <= 1e-12
    # the dual of a symmetric Gram matrix is symmetric and mirror-symmetric on the grid
    np.testing.assert_allclose(d.coeffs, d.coeffs.T, rtol=0, atol=1e-12)
    np.testing.assert_allclose(d.coeffs, d.coeffs[::-1, ::-1], rtol=0, atol=1e-12)


def test_finite_grid_bell_by_quadrature():
    # ⟨φ̃_i, φ_j⟩ on the absolute grid X (positions 0..4): φ̃_i(X) = d.value(X − i, i).
    bell = BASES["bell"]
    n = 5
    d = finite_grid_dual(bell, n)
    breaks = np.unique(np.concatenate([np.asarray(bell.breaks) + k for k in range(n)]))
    B = np.array([[_gauss_inner(lambda X, i=i: d.value(X - i, i), lambda X, j=j: bell.value(X - j),
                                breaks) for j in range(n)] for i in range(n)])
    # everything is O(1) and the quadrature is exact: round-off only
    assert np.max(np.abs(B - np.eye(n))) <= 1e-12


def test_finite_grid_box_is_identity():
    d = finite_grid_dual("box", 6)
    assert np.array_equal(d.coeffs, np.eye(6))
    assert d.biorthogonality_error == 0.0


def test_finite_grid_large_cubic_is_fine():
    # The cubic B-spline's symbol ratio (≈ 21) bounds the condition number for every n,
    # so even a large grid stays biorthogonal to round-off.
    cubic = BASES["cubic"]
    lo, hi = gram_symbol_bounds(cubic)
    d = finite_grid_dual(cubic, 300)
    assert d.condition <= hi / lo * (1 + 1e-9)
    assert d.biorthogonality_error <= 1e-12


def test_finite_grid_edge_positions_differ():
    # edge positions get their own filters (DESIGN §4): φ̃_0 is not a shifted φ̃_2
    d = finite_grid_dual("bell", 5)
    x = np.linspace(-1, 1, 201)
    assert np.max(np.abs(d.value(x, 0) - d.value(x, 2))) > 1e-2
    # mirror symmetry of the grid: φ̃_0(x) = φ̃_4(−x)
    np.testing.assert_allclose(d.value(x, 0), d.value(-x, 4), rtol=0, atol=1e-12)
    np.testing.assert_allclose(d.offsets(0), np.arange(5))
    np.testing.assert_allclose(d.offsets(4), np.arange(5) - 4)
    assert d.extent(0) == (-1.0, 5.0)
    with pytest.raises(ConfigError, match="5"):
        d.coefficients(5)


# -- shift invariant ------------------------------------------------------------------------

@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("tol", TOLERANCES)
def test_shift_invariant_meets_tolerance(name, tol):
    d = shift_invariant_dual(BASES[name], tol)
    assert d.kind == "shift_invariant" and d.n is None and d.tolerance == tol
    assert 0 <= d.biorthogonality_error <= tol
    # recomputed error matches the reported one
    assert _ls_error(BASES[name], d.truncation) == pytest.approx(d.biorthogonality_error, abs=1e-13)
    # and the library's biorthogonality matrix on a grid wide enough to see every lag
    K = len(BASES[name].gram_sequence()) - 1
    m = 2 * (d.truncation + K) + 1
    B = d.biorthogonality_matrix(m)
    assert np.max(np.abs(B - np.eye(m))) <= tol
    np.testing.assert_allclose(d.coeffs, d.coeffs[::-1], rtol=0, atol=1e-15)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("tol", TOLERANCES)
def test_shift_invariant_truncation_is_minimal(name, tol):
    b = BASES[name]
    d = shift_invariant_dual(b, tol)
    N = d.truncation
    assert len(d.coeffs) == 2 * N + 1
    if N > 0:
        assert _ls_error(b, N - 1) > tol


@pytest.mark.parametrize("name", NAMES)
def test_shift_invariant_support_grows_as_tolerance_shrinks(name):
    sup = [shift_invariant_dual(BASES[name], t).support for t in TOLERANCES]
    if name == "box":
        assert sup == [0.5, 0.5, 0.5]  # orthonormal: exact at N = 0
    else:
        assert sup[0] < sup[1] < sup[2]


def test_shift_invariant_bell_by_quadrature():
    # ⟨φ̃, φ(· − m)⟩ for every m the filter touches, independently of the Gram matrix.
    bell = BASES["bell"]
    d = shift_invariant_dual(bell, 1e-4)
    errs = []
    for m in range(-d.truncation - 2, d.truncation + 3):
        breaks = np.unique(np.concatenate([d.breakpoints(), np.asarray(bell.breaks) + m]))
        v = _gauss_inner(d.value, lambda x: bell.value(x - m), breaks)
        errs.append(abs(v - (m == 0)))
    assert max(errs) == pytest.approx(d.biorthogonality_error, abs=1e-13)
    assert max(errs) <= 1e-4


def test_box_dual_is_box():
    d = shift_invariant_dual("box", 1e-6)
    assert d.coeffs.tolist() == [1.0]
    assert d.truncation == 0 and d.biorthogonality_error == 0.0
    x = np.linspace(-1, 1, 2001)
    assert np.array_equal(d.value(x), BASES["box"].value(x))
    assert d.extrema() == (1.0, 0.0)
    assert d.zero_crossings().size == 0


def test_bell_dual_regression():
    d = shift_invariant_dual("bell", 1e-4)
    assert d.truncation == 4
    assert d.support == 5.0
    assert d.extent() == (-5.0, 5.0)
    hi, lo = d.extrema()
    # regression values of the current implementation (Gram-based LS dual, N = 4)
    assert hi == pytest.approx(1.36931, abs=1e-4)
    assert lo == pytest.approx(-0.21343, abs=1e-4)
    # independently: dense sampling with step 1e-4 that hits the breakpoints; a smooth
    # maximum is missed by ≤ ½·max|φ̃''|·(Δx/2)² ≈ 1e-8, a kink not at all
    x, v = _dense(d)
    assert hi == pytest.approx(v.max(), abs=1e-6)
    assert lo == pytest.approx(v.min(), abs=1e-6)


CASES = [("bell", "si", 1e-4, 0), ("bell", "si", 1e-2, 0), ("tent", "si", 1e-2, 0),
         ("cubic", "si", 1e-2, 0), ("bell", "fg", 5, 0), ("bell", "fg", 5, 2),
         ("tent", "fg", 4, 1), ("cubic", "fg", 6, 0)]


@pytest.mark.parametrize("name,kind,arg,pos", CASES)
def test_extrema_and_zero_crossings_match_dense_sampling(name, kind, arg, pos):
    b = BASES[name]
    d = shift_invariant_dual(b, arg) if kind == "si" else finite_grid_dual(b, arg)
    hi, lo = d.extrema(pos)
    x, v = _dense(d, pos)
    assert hi == pytest.approx(v.max(), abs=1e-6)
    assert lo == pytest.approx(v.min(), abs=1e-6)
    # sign changes of the dense samples: each bracket [x_k, x_k+1] holds one crossing
    nz = v != 0
    xs, vs = x[nz], v[nz]
    k = np.nonzero(vs[:-1] * vs[1:] < 0)[0]
    zc = d.zero_crossings(pos)
    assert len(zc) == len(k)
    assert np.all((zc >= xs[k] - 1e-12) & (zc <= xs[k + 1] + 1e-12))
    assert np.all(np.abs(d.value(zc, pos)) <= 1e-10)
    if name != "box":
        assert lo < 0  # the duals of the smooth bases have negative lobes (DESIGN §4)


def test_extrema_are_per_filter_once_computed():
    """A finite-grid dual's positions are different filters (each its own extrema, asked in
    any order, twice); a shift-invariant dual is one filter shifted (the same extrema at
    every position, which ``extrema(i)`` answers from one computation)."""
    fg = finite_grid_dual(BASES["bell"], 5)
    first = [fg.extrema(i) for i in (4, 0, 2, 1, 3)]
    assert len(set(first)) > 1
    assert [fg.extrema(i) for i in (4, 0, 2, 1, 3)] == first
    assert [fg._extrema(i) for i in (4, 0, 2, 1, 3)] == first
    with pytest.raises(ConfigError, match="outside the 5-position grid"):
        fg.extrema(5)
    si = shift_invariant_dual(BASES["bell"], 1e-3)
    assert si.extrema(0) == si.extrema(7) == si._extrema(0)
    x = np.linspace(-si.support, si.support, 20001)
    assert si.extrema(3)[0] == pytest.approx(si.value(x, 3).max(), abs=1e-6)


def test_value_and_interval_integral_consistent():
    d = shift_invariant_dual("bell", 1e-4)
    a, b = np.array([-5.0, -0.3]), np.array([5.0, 0.4])
    got = d.interval_integral(a, b)
    want = [_gauss_inner(d.value, lambda x: np.ones_like(x),
                         np.unique(np.concatenate([[lo, hi], [p for p in d.breakpoints() if lo < p < hi]])))
            for lo, hi in zip(a, b)]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-13)
    # ∫φ̃ = Σc_n = 1/ĝ(0) = 1 for a partition of unity (to the truncation error)
    assert got[0] == pytest.approx(1.0, abs=1e-3)


# -- ill-conditioning -----------------------------------------------------------------------

def test_wide_basis_symbol_vanishes():
    lo, hi = gram_symbol_bounds(_wide())
    assert lo == pytest.approx(0.0, abs=1e-12) and hi == pytest.approx(1.0)


@pytest.mark.parametrize("kind", DUAL_KINDS)
def test_ill_conditioned_raises(kind):
    with pytest.raises(NumericalError, match="ill-conditioned|condition") as info:
        make_dual(_wide(), kind, n=5)
    assert "\n" not in str(info.value)
    assert "wide" in str(info.value)


def test_finite_grid_regularized_reports_error():
    d = finite_grid_dual(_wide(), 5, regularization=1e-3)
    assert d.regularization == 1e-3
    assert 0 < d.biorthogonality_error < math.inf
    B = d.biorthogonality_matrix()
    assert np.max(np.abs(B - np.eye(5))) == pytest.approx(d.biorthogonality_error, rel=1e-9)


def test_shift_invariant_regularized_loose_tolerance_reports_error():
    d = shift_invariant_dual(_wide(), 0.2, regularization=1e-3)
    assert d.regularization == 1e-3
    assert 0 < d.biorthogonality_error <= 0.2


def test_shift_invariant_regularized_returns(monkeypatch):
    # DESIGN §4 / nearfield.dual docstring: with regularisation the (non-zero)
    # biorthogonality error is *reported*, never hidden. The Tikhonov solution has an
    # error floor (≈ 0.128 for λ = 1e-3 here) that no truncation can beat, so the
    # default tolerance 1e-4 is unreachable; the call must still return once the error
    # has converged. MAX_TRUNCATION is lowered only to bound this test's runtime
    # (the error settles at its floor by N ≈ 20); a correct implementation never needs more.
    monkeypatch.setattr(dual_mod, "MAX_TRUNCATION", 60)
    d = shift_invariant_dual(_wide(), regularization=1e-3)
    assert d.regularization == 1e-3
    assert 0 < d.biorthogonality_error < math.inf


# -- arguments --------------------------------------------------------------------------------

def test_make_dual_kinds():
    assert make_dual("bell", "shift_invariant", tolerance=1e-2).kind == "shift_invariant"
    assert make_dual("bell", "finite_grid", n=3).n == 3


def test_unknown_kind_is_config_error():
    with pytest.raises(ConfigError, match="sideways"):
        make_dual("bell", "sideways", n=3)


@pytest.mark.parametrize("call", [
    lambda: make_dual("bell", "finite_grid"),
    lambda: finite_grid_dual("bell", 0),
    lambda: finite_grid_dual("bell", 2.5),
    lambda: shift_invariant_dual("bell", 0.0),
    lambda: shift_invariant_dual("bell", 1.5),
    lambda: shift_invariant_dual("nope", 1e-3),
    lambda: shift_invariant_dual("bell", 1e-3).biorthogonality_matrix(),
])
def test_bad_arguments_are_config_errors(call):
    with pytest.raises(ConfigError):
        call()
