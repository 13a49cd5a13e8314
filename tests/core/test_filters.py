"""Tests for split filters, print rasters and the print model (nearfield.filters, DESIGN §4)."""
from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from nearfield.basis import BASES
from nearfield.dual import finite_grid_dual, shift_invariant_dual
from nearfield.errors import ConfigError
from nearfield.filters import PrintModel, SplitFilter, split_filter

EPS = np.finfo(np.float64).eps


def _bell_si() -> SplitFilter:
    return split_filter(shift_invariant_dual("bell", 1e-4))


FILTERS = {
    "bell-si": _bell_si,
    "bell-fg-edge": lambda: split_filter(finite_grid_dual("bell", 5), i=0, j=2),
    "tent-si": lambda: split_filter(shift_invariant_dual("tent", 1e-2)),
    "cubic-si": lambda: split_filter(shift_invariant_dual("cubic", 1e-2)),
    "bell-si-x-fg": lambda: split_filter(shift_invariant_dual("bell", 1e-2),
                                        finite_grid_dual("bell", 3), i=0, j=1),
}


@pytest.fixture(params=sorted(FILTERS))
def sf(request) -> SplitFilter:
    return FILTERS[request.param]()


def _grid(lo, hi, step):
    """Uniform samples on [lo, hi]; extents are multiples of ½, so with step 1/50 the
    grid contains every breakpoint of the registered bases."""
    return np.linspace(lo, hi, int(round((hi - lo) / step)) + 1)


def _refined_peak(sf: SplitFilter, t_index: int, x0: float, y0: float) -> float:
    """Max of t± on a fine grid (step 2e-4) around (x0, y0), breakpoints included: a smooth
    maximum is missed by ≤ ½·|∂²t|·(Δ/2)² ≈ 1e-7, a kink (sampled exactly) not at all."""
    def axis(c, dual, pos):
        br = dual.breakpoints(pos)
        return np.unique(np.concatenate([c + np.linspace(-0.03, 0.03, 301),
                                         br[np.abs(br - c) <= 0.03]]))
    x = axis(x0, sf.dual_u, sf.i)
    y = axis(y0, sf.dual_v, sf.j)
    X, Y = np.meshgrid(x, y)
    return float(sf.transmittance(X, Y)[t_index].max())


# -- split into t⁺ and t⁻ ------------------------------------------------------------------

def test_transmittances_in_range_disjoint_and_peak_one(sf):
    (xa, xb), (ya, yb) = sf.extent
    x, y = _grid(xa, xb, 0.02), _grid(ya, yb, 0.02)
    X, Y = np.meshgrid(x, y)
    tp, tn = sf.transmittance(X, Y)
    assert tp.min() >= 0 and tp.max() <= 1
    assert tn.min() >= 0 and tn.max() <= 1
    assert np.all((tp == 0) | (tn == 0))  # never both non-zero at the same point
    for k, t in enumerate((tp, tn)):
        l, m = np.unravel_index(np.argmax(t), t.shape)
        peak = _refined_peak(sf, k, x[m], y[l])
        assert peak <= 1.0 + 1e-15
        assert peak == pytest.approx(1.0, abs=1e-6)


def test_split_recombines_to_dual(sf):
    # sp·(max(D,0)/sp) − sn·(max(−D,0)/sn): two roundings of |D| ≤ 6 → ≤ 1e-14 absolute.
    (xa, xb), (ya, yb) = sf.extent
    rng = np.random.default_rng(5)
    x = rng.uniform(xa - 0.5, xb + 0.5, 20000)
    y = rng.uniform(ya - 0.5, yb + 0.5, 20000)
    tp, tn = sf.transmittance(x, y)
    d = sf.dual_value(x, y)
    np.testing.assert_allclose(sf.scale_positive * tp - sf.scale_negative * tn, d, rtol=0, atol=1e-14)
    # outside the extent both slides are opaque
    tp, tn = sf.transmittance(np.array([xb + 0.1, xa - 0.1]), np.array([0.0, 0.0]))
    assert np.all(tp == 0) and np.all(tn == 0)


def test_scales_are_products_of_1d_extrema(sf):
    pu, nu = sf.dual_u.extrema(sf.i)
    pv, nv = sf.dual_v.extrema(sf.j)
    assert sf.scale_positive == pytest.approx(max(pu * pv, nu * nv), rel=1e-15)
    assert sf.scale_negative == pytest.approx(max(-pu * nv, -nu * pv), rel=1e-15)
    assert sf.scale_negative > 0


def test_box_has_no_negative_part():
    sf = split_filter(shift_invariant_dual("box", 1e-4))
    assert sf.scale_negative == 0.0
    assert sf.scale_positive == 1.0
    x = np.linspace(-1, 1, 401)
    X, Y = np.meshgrid(x, x)
    tp, tn = sf.transmittance(X, Y)
    assert np.all(tn == 0)
    assert np.array_equal(tp, BASES["box"].value(X) * BASES["box"].value(Y))
    r = sf.raster(0.1)
    assert r.scale_negative == 0.0 and np.all(r.negative == 0)


def test_combine_recovers_near_cancelling_difference():
    # E⁺ and E⁻ agree to 1e-9 relative: the signed result is ~1e-9 of either term. Given
    # float64 inputs, combine must equal the exact value of (sp·E⁺ − sn·E⁻)/h² for those
    # inputs (computed with Fractions) up to the rounding of the two products, i.e.
    # ≤ 4ε·(sp·|E⁺| + sn·|E⁻|)/h² — float64 accuracy. Float32 inputs could not carry it.
    sf = _bell_si()
    sp, sn, h = sf.scale_positive, sf.scale_negative, 0.01
    rng = np.random.default_rng(3)
    en = rng.uniform(1.0, 10.0, 64)
    delta = 1e-9 * rng.choice([-1.0, 1.0], 64) * rng.uniform(0.5, 1.0, 64)
    ep = en * (sn / sp) * (1.0 + delta)
    got = SplitFilter.combine(ep, en, h, sp, sn)
    assert got.dtype == np.float64
    fh2 = Fraction(h) ** 2
    exact = np.array([float((Fraction(sp) * Fraction(a) - Fraction(sn) * Fraction(b)) / fh2)
                      for a, b in zip(ep, en)])
    bound = 4 * EPS * (sp * np.abs(ep) + sn * np.abs(en)) / h ** 2
    assert np.all(np.abs(got - exact) <= bound)
    # relative to the signed result (≥ ½·1e-9 of each term) that is ≤ 8ε/0.5e-9 ≈ 4e-6:
    # the difference is recovered
    assert np.max(np.abs(got - exact) / np.abs(exact)) < 1e-5
    # float32 inputs are promoted before the subtraction (no float32 accumulation)
    got32 = SplitFilter.combine(ep.astype(np.float32), en.astype(np.float32), h, sp, sn)
    assert got32.dtype == np.float64
    want32 = (sp * ep.astype(np.float32).astype(np.float64)
              - sn * en.astype(np.float32).astype(np.float64)) / h ** 2
    np.testing.assert_array_equal(got32, want32)


def test_combine_units():
    # a non-negative filter with scale 1: E = E⁺/h²
    np.testing.assert_allclose(SplitFilter.combine([2.0], [5.0], 0.5, 1.0, 0.0), [8.0])


# -- print rasters -------------------------------------------------------------------------------

def test_raster_converges_with_pixel_size():
    # Pixel averaging of a piecewise polynomial perturbs D by O(pixel²) (midpoint rule),
    # so the printed filter's biorthogonality error falls ~4× per halving, down to the
    # floor of the dual itself (9e-5 for tolerance 1e-4).
    sf = _bell_si()
    errs = [sf.raster(p).biorthogonality_error for p in (0.1, 0.05, 0.02)]
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 1e-3
    assert errs[0] / errs[1] > 3
    assert errs[2] >= sf.dual_u.biorthogonality_error * 0.5


def test_raster_peak_and_symmetry():
    sf = _bell_si()
    r = sf.raster(0.05)
    assert r.positive.max() == 1.0 and r.negative.max() == 1.0
    assert r.positive.min() >= 0 and r.negative.min() >= 0
    assert np.all((r.positive == 0) | (r.negative == 0))
    assert r.pixel == 0.05
    ny, nx = r.positive.shape
    assert ny % 2 == 1 and nx % 2 == 1
    assert r.x0 == pytest.approx(-(nx - 1) / 2 * 0.05) and r.y0 == pytest.approx(-(ny - 1) / 2 * 0.05)
    # the shift-invariant bell dual is even in x and y and the same in both: the raster
    # has the square's symmetries (pixel averages via differences of antiderivatives:
    # round-off only)
    for t in (r.positive, r.negative):
        np.testing.assert_allclose(t, t[::-1, :], rtol=0, atol=1e-13)
        np.testing.assert_allclose(t, t[:, ::-1], rtol=0, atol=1e-13)
        np.testing.assert_allclose(t, t.T, rtol=0, atol=1e-13)


def test_raster_pixels_are_exact_averages():
    # Pixel (l, k) covers x0 + k·p ± p/2, y0 + l·p ± p/2: its value is the average of D,
    # checked by Gauss–Legendre on the pieces (exact for the piecewise quadratic).
    sf = split_filter(finite_grid_dual("bell", 4), i=1, j=0)
    p = 0.3
    r = sf.raster(p)
    D = r.signed()
    t, w = np.polynomial.legendre.leggauss(4)

    def avg(dual, pos, c):
        lo, hi = c - p / 2, c + p / 2
        br = dual.breakpoints(pos)
        pts = np.unique(np.concatenate([[lo, hi], br[(br > lo) & (br < hi)]]))
        return sum(0.5 * (b - a) * np.sum(w * dual.value(0.5 * (b - a) * t + 0.5 * (a + b), pos))
                   for a, b in zip(pts[:-1], pts[1:])) / p

    for l, k in [(0, 0), (3, 5), (D.shape[0] // 2, D.shape[1] // 2), (D.shape[0] - 1, 2)]:
        want = avg(sf.dual_u, sf.i, r.x0 + k * p) * avg(sf.dual_v, sf.j, r.y0 + l * p)
        assert D[l, k] == pytest.approx(want, abs=1e-13)


def test_box_raster_aligned_with_box_is_exact():
    # Pixel 1/5: the 5×5 raster covers [−½, ½]² exactly and every pixel is 1, i.e. the
    # printed filter IS the box ⊗ box, whose biorthogonality error is 0 (round-off).
    sf = split_filter(shift_invariant_dual("box", 1e-4))
    r = sf.raster(0.2)
    assert r.positive.shape == (5, 5)
    np.testing.assert_allclose(r.positive, 1.0, rtol=0, atol=1e-15)
    assert r.biorthogonality_error <= 1e-14


def test_box_raster_misaligned_error_is_the_edge_overlap():
    # Pixel 0.1: 11 pixels with centres −0.5 … 0.5; the two edge pixels are half inside
    # (value ½) and stick out by 0.05. 1D: ⟨D, φ_0⟩ = 0.9 + 2·(½·0.05) = 0.95 and
    # ⟨D, φ_±1⟩ = ½·0.05 = 0.025, so the 2D error is 1 − 0.95² = 0.0975.
    sf = split_filter(shift_invariant_dual("box", 1e-4))
    r = sf.raster(0.1)
    assert r.biorthogonality_error == pytest.approx(1 - 0.95 ** 2, abs=1e-12)


def test_raster_with_print_model():
    # 256 levels: each printed value moves by ≤ half a level, 1/510 of its scale; against
    # ∫|φ_m φ_n| ≤ 1 that adds ≤ (sp + sn)/510 ≈ 4e-3 to the error. So it grows, < 1e-2.
    sf = _bell_si()
    plain = sf.raster(0.02)
    pm = PrintModel(levels=256)
    quant = sf.raster(0.02, pm)
    assert quant.biorthogonality_error > plain.biorthogonality_error
    assert quant.biorthogonality_error < 1e-2
    for t in (quant.positive, quant.negative):
        np.testing.assert_allclose(t * 255, np.round(t * 255), rtol=0, atol=1e-9)
    assert quant.positive.max() == 1.0


@pytest.mark.parametrize("pixel", [0.0, -0.1, float("nan"), float("inf")])
def test_raster_bad_pixel(pixel):
    with pytest.raises(ConfigError, match="pixel"):
        _bell_si().raster(pixel)


# -- print model ----------------------------------------------------------------------------------

@pytest.mark.parametrize("levels", [2, 3, 17, 256])
def test_quantise_levels(levels):
    pm = PrintModel(levels=levels)
    t = np.concatenate([np.linspace(-0.2, 1.2, 1401), np.random.default_rng(4).random(1000)])
    q = pm.quantise(t)
    assert q.min() >= 0 and q.max() <= 1
    steps = q * (levels - 1)
    np.testing.assert_allclose(steps, np.round(steps), rtol=0, atol=1e-12)  # multiples of 1/(L−1)
    inside = (t >= 0) & (t <= 1)
    assert np.max(np.abs(q[inside] - t[inside])) <= 0.5 / (levels - 1) + 1e-15
    assert len(np.unique(np.round(steps))) == levels
    assert np.all(np.diff(pm.quantise(np.sort(t))) >= 0)


def test_continuous_print_model_only_clips():
    pm = PrintModel()
    t = np.array([-0.5, 0.0, 0.3, 1.0, 1.5])
    assert pm.quantise(t).tolist() == [0.0, 0.0, 0.3, 1.0, 1.0]


def test_apply_and_effective_are_inverse():
    pm = PrintModel(t_min=1e-3, t_max=0.9, levels=64)
    t = np.random.default_rng(6).random(1000)
    printed = pm.apply(t)
    assert printed.min() >= 1e-3 - 1e-15 and printed.max() <= 0.9 + 1e-15
    np.testing.assert_allclose(pm.effective(printed), pm.quantise(t), rtol=0, atol=1e-14)
    assert pm.apply(np.array([0.0, 1.0])).tolist() == pytest.approx([1e-3, 0.9])


@pytest.mark.parametrize("kwargs", [
    dict(t_min=-0.1), dict(t_min=0.5, t_max=0.5), dict(t_min=0.6, t_max=0.5), dict(t_max=1.2),
    dict(t_min=float("nan")), dict(levels=1), dict(levels=-3),
    dict(levels=2.5),  # a non-integer number of grey levels is meaningless
])
def test_bad_print_model(kwargs):
    with pytest.raises(ConfigError):
        PrintModel(**kwargs)


# -- density curve ---------------------------------------------------------------------------------

#: a film recorder's step wedge: D falls from 3.0 (code 0) to 0.05 (code 1) along a power law,
#: sampled at 11 codes; in between the model interpolates D linearly in code
CURVE_CODES = np.linspace(0.0, 1.0, 11)
CURVE_DENSITIES = 0.05 + 2.95 * (1.0 - CURVE_CODES) ** 1.8


def _curve_model(levels=0) -> PrintModel:
    return PrintModel.from_density_curve(CURVE_CODES, CURVE_DENSITIES, levels)


def test_density_curve_sets_the_range_and_interpolates_density_in_code():
    pm = _curve_model()
    assert pm.t_min == 10 ** -3.0 and pm.t_max == pytest.approx(10 ** -0.05, rel=1e-15)
    # at the measured codes the response is 10^-D exactly (to the rounding of 10**x)
    np.testing.assert_allclose(pm.response(CURVE_CODES), 10.0 ** -CURVE_DENSITIES, rtol=1e-14)
    # half-way between two measured codes the density is the mean of theirs
    mid = (CURVE_CODES[3] + CURVE_CODES[4]) / 2
    assert -np.log10(pm.apply(np.array([mid])))[0] == pytest.approx(
        (CURVE_DENSITIES[3] + CURVE_DENSITIES[4]) / 2, abs=1e-13)


def test_encode_inverts_a_continuous_density_curve():
    # encode solves response(c) = t_min + (t_max − t_min)·t on the piecewise-linear density:
    # the only error is float64 rounding in log10/interp/10**x, ≤ ~1e-13 relative
    pm = _curve_model()
    t = np.concatenate([[0.0, 1.0], np.random.default_rng(7).random(5000)])
    c = pm.encode(t)
    assert c.min() >= 0.0 and c.max() <= 1.0 and np.all(np.diff(c[np.argsort(t)]) >= 0)
    want = pm.t_min + (pm.t_max - pm.t_min) * t
    np.testing.assert_allclose(pm.apply(c), want, rtol=1e-12, atol=0)
    np.testing.assert_allclose(pm.realised(t), t, rtol=0, atol=1e-11)
    assert pm.encode(np.array([0.0, 1.0])).tolist() == [0.0, 1.0]


@pytest.mark.parametrize("levels", [2, 16, 256])
def test_encode_with_levels_picks_the_nearest_printable_transmittance(levels):
    pm = _curve_model(levels)
    t = np.random.default_rng(8).random(3000)
    c = pm.encode(t)
    steps = c * (levels - 1)
    np.testing.assert_allclose(steps, np.round(steps), rtol=0, atol=1e-12)   # a printer level
    want = pm.t_min + (pm.t_max - pm.t_min) * t
    every = pm.response(np.arange(levels) / (levels - 1))
    best = np.min(np.abs(want[:, None] - every[None, :]), axis=1)
    np.testing.assert_allclose(np.abs(pm.apply(c) - want), best, rtol=0, atol=1e-15)


def test_without_a_curve_encode_is_the_grey_level_and_the_raster_is_unchanged():
    pm = PrintModel(0.01, 0.9, 64)
    t = np.random.default_rng(9).random(1000)
    assert np.array_equal(pm.encode(t), pm.quantise(t))
    assert np.array_equal(pm.realised(t), pm.quantise(t))
    r = _bell_si().raster(0.1, pm)
    assert np.array_equal(r.codes[0], r.positive) and np.array_equal(r.codes[1], r.negative)


def test_raster_through_a_density_curve_holds_codes_and_realised_transmittance():
    sf = _bell_si()
    plain, pm = sf.raster(0.05), _curve_model(256)
    r = sf.raster(0.05, pm)
    for t, code, realised in ((plain.positive, r.codes[0], r.positive),
                              (plain.negative, r.codes[1], r.negative)):
        np.testing.assert_array_equal(code, pm.encode(t))
        np.testing.assert_allclose(realised, pm.effective(pm.apply(code)), rtol=0, atol=1e-15)
        # 256 levels over a 3-decade curve: the nearest level is within half its gap
        gaps = np.diff(pm.response(np.arange(256) / 255))
        assert np.max(np.abs(realised - t)) <= 0.5 * gaps.max() / (pm.t_max - pm.t_min) + 1e-15
    assert r.biorthogonality_error < 1e-1


@pytest.mark.parametrize("codes, densities, match", [
    ([0.0, 0.5], [2.0, 0.1], "from 0 to 1"),
    ([0.0, 0.6, 0.6, 1.0], [2.0, 1.0, 0.9, 0.1], "increase strictly"),
    ([0.0, 0.5, 1.0], [2.0, 2.5, 0.1], "point 1: code 0.5, density 2.5"),
    ([0.0, 1.0], [0.2, -0.1], "≥ 0"),
    ([0.0], [1.0], "at least 2"),
    ([0.0, 1.0], [1.0, float("nan")], "finite"),
])
def test_bad_density_curve(codes, densities, match):
    with pytest.raises(ConfigError, match=match):
        PrintModel.from_density_curve(codes, densities)


def test_density_curve_must_agree_with_the_range():
    with pytest.raises(ConfigError, match="t_min"):
        PrintModel(0.0, 1.0, 0, ((0.0, 2.0), (1.0, 0.0)))
