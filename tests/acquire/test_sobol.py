"""The Owen-scrambled Sobol' sampler: its points (Joe–Kuo), the net property that survives the
scramble in every cell, uniformity and independence across cells and rounds, determinism, and
the direct estimator driven by it against the independent quadrature."""
from __future__ import annotations

import math

import numpy as np
import pytest

import nearfield  # noqa: F401  (configures libLLVM before Dr.Jit loads)
from nearfield.acquire.sobol import TABLE_DIMENSIONS, SobolSampler, direction_numbers, sobol_points
from nearfield.errors import ConfigError


def _draw(mi, spp, cells, dims, seed=7):
    """(cells, spp, dims) float64 points of one round."""
    s = SobolSampler(mi, spp)
    s.seed(seed, cells * spp)
    cols = [np.asarray(s.next_1d(), np.float64) for _ in range(dims)]
    return np.stack(cols, axis=-1).reshape(cells, spp, dims)


def test_points_are_joe_kuo_sobol():
    """The unscrambled points equal scipy's Sobol' generator (Joe–Kuo 6.21201 numbers) as a set
    of 1024 points in all 16 dimensions (scipy lists them in Gray-code order)."""
    qmc = pytest.importorskip("scipy.stats.qmc")
    ours = sobol_points(1024) / 2.0 ** 32
    ref = qmc.Sobol(d=TABLE_DIMENSIONS, scramble=False).random_base2(10)
    np.testing.assert_array_equal(np.array(sorted(map(tuple, ours))), np.array(sorted(map(tuple, ref))))


def test_direction_numbers_are_a_valid_generator():
    """Each dimension's generator matrix is upper triangular with unit diagonal (m_k is odd:
    digit k of v_k is 1, the later digits 0), so every 1D projection of 2^m points is a
    (0, m, 1)-net."""
    v = direction_numbers().astype(np.int64)
    for k in range(32):
        lowest = v[:, k] & -v[:, k]
        assert np.all(lowest == 1 << (31 - k)), k
    with pytest.raises(ValueError, match="1..16"):
        direction_numbers(17)


@pytest.mark.parametrize("spp", [16, 256])
def test_every_cell_keeps_the_net_after_scrambling(mi, spp):
    """Owen scrambling keeps the net: in every cell, each dimension (table and padded ones)
    has one point in each of the spp intervals of width 1/spp, and dimensions (0, 1) — a
    (0, m, 2)-net — one point in every 2^a × 2^(m−a) box."""
    m = spp.bit_length() - 1
    pts = _draw(mi, spp, cells=6, dims=TABLE_DIMENSIONS + 4)
    for c in range(pts.shape[0]):
        for d in range(pts.shape[2]):
            bins = np.floor(pts[c, :, d] * spp).astype(int)
            assert np.array_equal(np.sort(bins), np.arange(spp)), (c, d)
        for a in range(m + 1):
            i = np.floor(pts[c, :, 0] * 2 ** a).astype(int)
            j = np.floor(pts[c, :, 1] * 2 ** (m - a)).astype(int)
            assert len(set(zip(i, j))) == spp, (c, a)
    # the scramble differs between cells and between dimensions
    assert not np.array_equal(pts[0], pts[1])
    assert not np.array_equal(pts[0, :, 0], pts[0, :, 2])


def test_uniform_unbiased_and_independent_between_cells(mi):
    """Over 4096 cells of 16 points: the per-cell estimate of a discontinuous 4D integral
    (the indicator of Σx < 1.7, exact value by the Irwin–Hall distribution) is unbiased
    within 5 standard errors of the spread between cells (identical scrambles in every cell
    would give no spread and fail); and for a smooth integrand (Π 2x_d, integral 1) the
    spread is far below plain Monte Carlo's σ/√16 (the net stratifies all 4 dimensions)."""
    spp, cells = 16, 4096
    pts = _draw(mi, spp, cells, 4, seed=123)
    s = pts.sum(axis=-1)
    exact = sum((-1) ** k * math.comb(4, k) * (1.7 - k) ** 4 for k in range(2)) / math.factorial(4)
    per_cell = (s < 1.7).mean(axis=1)
    assert per_cell.std() > 0
    assert abs(per_cell.mean() - exact) <= 5 * per_cell.std(ddof=1) / math.sqrt(cells)
    smooth = np.prod(2 * pts, axis=-1).mean(axis=1)
    mc_std = math.sqrt((4 / 3) ** 4 - 1) / math.sqrt(spp)
    assert abs(smooth.mean() - 1.0) <= 5 * smooth.std(ddof=1) / math.sqrt(cells)
    assert smooth.std() < 0.5 * mc_std, (smooth.std(), mc_std)


def test_same_seed_same_points_other_seed_other_points(mi):
    a = _draw(mi, 64, 3, 6, seed=5)
    b = _draw(mi, 64, 3, 6, seed=5)
    c = _draw(mi, 64, 3, 6, seed=6)
    big = _draw(mi, 64, 3, 6, seed=5 + (1 << 40))     # the seed's high bits count too
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c) and not np.array_equal(a, big)
    assert a.min() >= 0.0 and a.max() < 1.0


def test_bad_use(mi):
    with pytest.raises(ValueError, match="power of two"):
        SobolSampler(mi, 48)
    with pytest.raises(RuntimeError, match="seed"):
        SobolSampler(mi, 16).next_1d()


# the direct estimator with the sobol sampler

def test_estimator_rejects_counts_that_are_no_net(mi):
    from nearfield.acquire.estimator import CellGrid, cell_irradiance
    from nearfield.acquire.sources import LambertianDisk
    from nearfield.acquire.transmittance import FilterTransmittance
    g = CellGrid((-0.06, -0.06), (0.02, 0.02), (6, 6), 0.12)
    with pytest.raises(ConfigError, match="power of 2 for the sobol sampler"):
        cell_irradiance(mi, LambertianDisk(radius=0.02).kernel(mi), g, FilterTransmittance.open(), 0.02,
                        spp=48, seed=1, sampler="sobol")


def test_projector_rect_window_with_sobol_is_unbiased_and_less_noisy(mi):
    """configs/slide_projector_A.toml's geometry (sensor at 0.9 m, bell dual, positive part of
    an off-centre filter), 20×20 pixels over the beam and its penumbra, rect window, three
    seeds each: the sobol and multijitter estimates agree (per pixel and summed over the
    pixels, z-scores from their spread between seeds), and sobol's spread is the smaller:
    the slide moves with the point in the pixel, an interaction of the two draws that padded
    2D strata leave unstratified (on the preset's probe images: 0.48 % against 0.63 % at 256
    spp, 1.7× less variance)."""
    from nearfield.acquire.estimator import CellGrid, cell_irradiance
    from nearfield.acquire.sources import SlideProjector
    from nearfield.acquire.transmittance import FilterTransmittance
    from nearfield.dual import make_dual
    from nearfield.filters import split_filter
    sf = split_filter(make_dual("bell", "shift_invariant"))
    ft = FilterTransmittance.for_position(sf, "positive", (0.02, -0.01), (0.01, 0.01))
    k = SlideProjector().kernel(mi)
    g = CellGrid((-0.27, -0.27), (0.027, 0.027), (20, 20), 0.9)
    runs = {s: np.stack([cell_irradiance(mi, k, g, ft, 0.02, spp=256, seed=sd, sampler=s,
                                         window="rect").mean.mean(axis=1) for sd in (31, 32, 33)])
            for s in ("multijitter", "sobol")}
    m = np.mean([r.mean(axis=0) for r in runs.values()], axis=0)
    keep = m >= 0.05 * m.max()
    assert keep.sum() >= 100
    mean = {s: r.mean(axis=0)[keep] for s, r in runs.items()}
    var = {s: r.var(axis=0, ddof=1)[keep] / 3 for s, r in runs.items()}     # of the 3-seed mean
    d, v = mean["sobol"] - mean["multijitter"], var["sobol"] + var["multijitter"]
    assert np.mean(d ** 2 / (v + 1e-300)) < 3.0          # E = 2 for an unbiased pair (t, 2 dof)
    assert abs(d.sum() / math.sqrt(v.sum())) < 5.0
    rel = {s: float(np.mean(var[s] / mean[s] ** 2)) for s in runs}
    assert rel["sobol"] < 0.85 * rel["multijitter"], rel
