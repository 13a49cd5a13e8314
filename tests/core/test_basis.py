"""Tests for the 1D reconstruction bases (nearfield.basis, DESIGN §4).

Every check is made against an independent computation (scipy quadrature, the seed's
closed-form bell, the box ⊛ tent construction, a seeded Monte Carlo test) rather than
against the piecewise-polynomial tables the module is built from.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest
from scipy import integrate, stats

from nearfield.basis import BASES, Basis, basis_names, get_basis
from nearfield.errors import ConfigError

EPS = np.finfo(np.float64).eps
NAMES = sorted(BASES)
CONTINUOUS = [n for n in NAMES if n != "box"]


@pytest.fixture(params=NAMES)
def basis(request) -> Basis:
    return BASES[request.param]


def _quad(f, a: float, b: float, breaks) -> float:
    """∫_a^b f by scipy's own Gauss–Legendre (fixed_quad, 8 nodes: exact to degree 15),
    split at the breakpoints so each call sees one polynomial of degree ≤ 4."""
    pts = np.unique(np.concatenate([[a, b], [x for x in breaks if a < x < b]]))
    return float(sum(integrate.fixed_quad(f, lo, hi, n=8)[0] for lo, hi in zip(pts[:-1], pts[1:])))


# -- registry ---------------------------------------------------------------------

def test_registry_names():
    assert {"box", "bell"} <= set(BASES)
    assert basis_names() == sorted(BASES)
    for name in BASES:
        assert get_basis(name) is BASES[name]
        assert BASES[name].name == name


def test_unknown_basis_is_config_error_naming_it():
    with pytest.raises(ConfigError, match="no-such-basis") as info:
        get_basis("no-such-basis")
    assert "\n" not in str(info.value)


# -- partition of unity, integral, support, symmetry --------------------------------

def test_partition_of_unity(basis):
    # Σ_n φ(x − n) = 1 exactly in exact arithmetic; a handful of O(1) terms in float64 → ≤ 1e-14.
    x = np.concatenate([np.linspace(-3.0, 3.0, 6001), np.random.default_rng(0).uniform(-3, 3, 2000)])
    k = np.arange(-8, 9)
    total = basis.value(x[:, None] - k[None, :]).sum(axis=1)
    np.testing.assert_allclose(total, 1.0, rtol=0, atol=1e-14)


def test_unit_integral(basis):
    # Closed form from the pieces and scipy quadrature: both are exact up to round-off.
    assert basis.integral == pytest.approx(1.0, abs=1e-14)
    s = basis.support
    assert _quad(basis.value, -s - 1.0, s + 1.0, basis.breaks) == pytest.approx(1.0, abs=1e-13)
    assert float(basis.cdf(np.array(s + 1.0))) == 1.0
    assert float(basis.cdf(np.array(-s - 1.0))) == 0.0


def test_support(basis):
    s = basis.support
    assert s == max(-basis.breaks[0], basis.breaks[-1])
    outside = np.concatenate([np.linspace(s, s + 3, 301), np.linspace(-s - 3, -s, 301)])
    assert np.all(basis.value(outside[1:-1]) == 0.0)
    assert np.all(basis.value(np.array([s, s + 1e-9, -s - 1e-9])) == 0.0)
    # ... and φ is non-zero just inside both ends
    assert basis.value(np.array(s - 1e-3)) > 0
    assert basis.value(np.array(-s + 1e-3)) > 0
    inside = np.linspace(-s, s, 2001)[1:-1]
    assert np.all(basis.value(inside) > 0)  # all registered bases are positive on their support


def test_symmetry(basis):
    # φ(−x) = φ(x). Random points avoid the box's half-open ends (a measure-zero asymmetry).
    x = np.random.default_rng(1).uniform(-3, 3, 5000)
    np.testing.assert_allclose(basis.value(-x), basis.value(x), rtol=0, atol=1e-15)


def test_box_is_half_open():
    box = BASES["box"]
    assert box.value(np.array([-0.5, 0.0, 0.5 - 1e-15, 0.5])).tolist() == [1.0, 1.0, 1.0, 0.0]


# -- continuity ---------------------------------------------------------------------

@pytest.mark.parametrize("name", CONTINUOUS)
def test_value_continuity(name):
    # A jump would show as |φ(b−δ) − φ(b+δ)| = O(1); continuity gives ≤ 2δ·max|φ'| ≤ 4δ here.
    b = BASES[name]
    delta = 1e-9
    for x in b.breaks:
        left, mid, right = b.value(np.array([x - delta, x, x + delta]))
        assert abs(left - right) <= 4 * delta + 1e-15
        assert abs(mid - right) <= 4 * delta + 1e-15


@pytest.mark.parametrize("name", ["bell", "cubic"])
def test_derivative_continuity(name):
    # bell and the cubic B-spline are C¹: one-sided differences agree to O(δ·max|φ''|) = O(δ).
    b = BASES[name]
    delta = 1e-6
    for x in b.breaks:
        v = b.value(np.array([x - 2 * delta, x - delta, x, x + delta, x + 2 * delta]))
        d_left = (v[2] - v[0]) / (2 * delta)
        d_right = (v[4] - v[2]) / (2 * delta)
        assert abs(d_left - d_right) <= 1e-4


def test_box_jumps():
    box = BASES["box"]
    assert box.value(np.array(-0.5 - 1e-12)) == 0.0 and box.value(np.array(-0.5)) == 1.0


# -- antiderivative and moment --------------------------------------------------------

def test_antiderivative_matches_quadrature(basis):
    s = basis.support
    xs = np.concatenate([np.linspace(-s - 0.5, s + 0.5, 23), np.asarray(basis.breaks)])
    got = basis.antiderivative(xs)
    want = np.array([_quad(basis.value, -s - 1.0, x, basis.breaks) for x in xs])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-13)


def test_moment_matches_quadrature(basis):
    s = basis.support
    xs = np.concatenate([np.linspace(-s - 0.5, s + 0.5, 23), np.asarray(basis.breaks)])
    got = basis.moment(xs)
    want = np.array([_quad(lambda t: t * basis.value(t), -s - 1.0, x, basis.breaks) for x in xs])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-13)
    # symmetric φ: the first moment vanishes over the whole line
    assert float(basis.moment(np.array(s + 1.0))) == pytest.approx(0.0, abs=1e-14)


def test_interval_integrals(basis):
    a = np.array([-0.3, 0.2, -5.0])
    b = np.array([0.7, -0.1, 5.0])
    got = basis.interval_integral(a, b)
    want = [np.sign(hi - lo) * _quad(basis.value, min(lo, hi), max(lo, hi), basis.breaks)
            for lo, hi in zip(a, b)]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-13)
    got_m = basis.interval_moment(a, b)
    want_m = [np.sign(hi - lo) * _quad(lambda t: t * basis.value(t), min(lo, hi), max(lo, hi),
                                      basis.breaks) for lo, hi in zip(a, b)]
    np.testing.assert_allclose(got_m, want_m, rtol=0, atol=1e-13)


# -- the seed's bell ------------------------------------------------------------------

def _bell_formula(x):
    ax = np.abs(x)
    return np.where(ax <= 0.5, 1 - 2 * x ** 2, np.where(ax <= 1.0, 2 * (ax - 1) ** 2, 0.0))


def test_bell_matches_seed_formula():
    bell = BASES["bell"]
    pts = np.array([0.0, 0.1, -0.25, 0.5, -0.5, 0.6, -0.75, 0.99, 1.0, -1.0, 1.5])
    np.testing.assert_allclose(bell.value(pts), _bell_formula(pts), rtol=0, atol=1e-15)
    assert bell.value(np.array(0.0)) == 1.0
    assert bell.value(np.array(0.5)) == pytest.approx(0.5, abs=1e-15)
    x = np.random.default_rng(2).uniform(-1.5, 1.5, 10000)
    np.testing.assert_allclose(bell.value(x), _bell_formula(x), rtol=0, atol=1e-15)


def test_bell_is_box_convolved_with_half_width_tent():
    # (box ⊛ t)(x) = T(x + ½) − T(x − ½), T the CDF of the half-width-½ tent t(y) = 2·tent(2y),
    # i.e. T(y) = tent.cdf(2y). Closed forms on both sides → agreement to round-off.
    tent = BASES["tent"]
    bell = BASES["bell"]
    x = np.linspace(-1.5, 1.5, 3001)
    conv = tent.cdf(2 * (x + 0.5)) - tent.cdf(2 * (x - 0.5))
    np.testing.assert_allclose(bell.value(x), conv, rtol=0, atol=1e-14)


def _bins(basis: Basis, n_bins: int = 50) -> np.ndarray:
    """Fixed, roughly equiprobable bin edges (rounded to 1e-3) spanning the support."""
    s = basis.support
    edges = np.round(basis.inverse_cdf(np.linspace(0, 1, n_bins + 1)), 3)
    edges[0], edges[-1] = -s, s
    return np.unique(edges)


@lru_cache(maxsize=None)
def _sampler_output(name: str, n: int = 200_000) -> np.ndarray:
    """inverse_cdf of fixed-seed uniform numbers (computed once, shared by the tests)."""
    out = BASES[name].inverse_cdf(np.random.default_rng(2003).random(n))
    out.setflags(write=False)
    return out


def _chi2_pvalue(samples: np.ndarray, basis: Basis, edges: np.ndarray) -> float:
    probs = np.diff(basis.cdf(edges))  # exact bin probabilities
    counts, _ = np.histogram(samples, bins=edges)
    expected = probs * samples.size
    assert expected.min() >= 5, "chi-square needs ≥ 5 expected counts per bin"
    assert counts.sum() == samples.size
    chi2 = float(np.sum((counts - expected) ** 2 / expected))
    return float(stats.chi2.sf(chi2, df=len(probs) - 1))


def test_bell_sampler_matches_box_plus_half_tent():
    # x = U0 + (U1 + U2)/2 with U_k uniform on [−½, ½] samples the bell exactly (DESIGN §4).
    # Both the convolution construction and the inverse-CDF sampler must pass a
    # chi-square test against the bell's CDF, and agree with each other (two-sample KS).
    bell = BASES["bell"]
    n = 200_000
    u = np.random.default_rng(11).random((3, n)) - 0.5
    conv = u[0] + 0.5 * (u[1] + u[2])
    edges = _bins(bell)
    assert _chi2_pvalue(conv, bell, edges) > 1e-3
    assert stats.ks_2samp(_sampler_output("bell"), conv).pvalue > 1e-3


# -- inverse CDF -----------------------------------------------------------------------

def test_inverse_cdf_inverts_cdf(basis):
    s = basis.support
    x = np.linspace(-s, s, 20001)[1:-1]
    phi = basis.value(x)
    back = basis.inverse_cdf(basis.cdf(x))
    err = np.abs(back - x)
    # dx = dp/φ(x): a p carrying a few ulps of error moves x by ~ε/φ(x). Where φ ≥ 1e-2
    # that is ≪ 1e-12 and we demand 1e-12; in the thin tails we demand the conditioning bound.
    strong = phi >= 1e-2
    assert err[strong].max() <= 1e-12
    tail = (phi >= 1e-8) & ~strong
    assert np.all(err[tail] <= 1e-12 + 32 * EPS / phi[tail])


def test_cdf_inverts_inverse_cdf(basis):
    # p → x → p is well conditioned everywhere (dp = φ dx, φ bounded): 1e-12 throughout.
    p = np.concatenate([np.linspace(0, 1, 20001), [1e-300, 1e-17, 1e-12, 1 - 1e-12, 1 - 1e-16]])
    x = basis.inverse_cdf(p)
    s = basis.support
    assert np.all((x >= -s) & (x <= s))
    np.testing.assert_allclose(basis.cdf(x), p, rtol=0, atol=1e-12)


def test_inverse_cdf_is_monotone(basis):
    # Monotone so that stratified / low-discrepancy inputs stay stratified (DESIGN §8);
    # dense p with the piece boundaries (knots of the CDF) included.
    knots = basis.cdf(np.asarray(basis.breaks))
    p = np.unique(np.concatenate([np.linspace(0, 1, 100001), knots, knots + 1e-15, knots - 1e-15]))
    p = p[(p >= 0) & (p <= 1)]
    x = basis.inverse_cdf(p)
    assert np.all(np.diff(x) >= 0)
    # sample() is the same map (a different batch may differ by round-off only)
    np.testing.assert_allclose(basis.sample(p[:10]), x[:10], rtol=0, atol=1e-14)


def test_inverse_cdf_of_knots(basis):
    # At the CDF value of an interior breakpoint the inverse lands on that breakpoint.
    inner = np.asarray(basis.breaks[1:-1])
    np.testing.assert_allclose(basis.inverse_cdf(basis.cdf(inner)), inner, rtol=0, atol=1e-12)
    assert float(basis.inverse_cdf(np.array(0.5))) == pytest.approx(0.0, abs=1e-14)


def test_sampler_chi_square(basis):
    # 200 000 inverse-CDF samples of fixed-seed uniform numbers, ~50 equiprobable bins with
    # exact probabilities from the CDF; a correct sampler fails p > 1e-3 one time in 1000
    # (and with a fixed seed the outcome is deterministic).
    samples = _sampler_output(basis.name)
    assert np.all(np.abs(samples) <= basis.support)
    assert _chi2_pvalue(samples, basis, _bins(basis)) > 1e-3


def test_sampler_detects_a_wrong_density():
    # The chi-square test above has power: bell samples judged against the tent's CDF fail.
    bell, tent = BASES["bell"], BASES["tent"]
    assert _chi2_pvalue(_sampler_output("bell"), tent, _bins(tent)) < 1e-10


# -- Gram sequence -----------------------------------------------------------------------

def test_gram_sequence_matches_quadrature(basis):
    g = basis.gram_sequence()
    s = basis.support
    for k, gk in enumerate(g):
        breaks = np.concatenate([basis.breaks, np.asarray(basis.breaks) + k])
        want = _quad(lambda x: basis.value(x) * basis.value(x - k), -s, s + k, breaks)
        assert gk == pytest.approx(want, abs=1e-13)
    # Σ_k g_k (two-sided) = ∫φ · Σφ(·−k) = ∫φ = 1 by the partition of unity
    assert g[0] + 2 * g[1:].sum() == pytest.approx(1.0, abs=1e-14)
    assert len(g) - 1 <= int(np.ceil(2 * s))
