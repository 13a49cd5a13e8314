"""Model → rays (nearfield.sampling): alias table, inverse CDF, the equal-flux sampler of
max(L̂, 0) against an analytic Lambertian source and against the model's own irradiance."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy import stats

from nearfield import Grid, LightFieldModel, PixelMapping, TwoPlaneGeometry
from nearfield.basis import basis_names, get_basis
from nearfield.errors import ConfigError, FormatError
from nearfield.photometry import luminous_weights
from nearfield.sampling import (InverseCDF, alias_table, bin_centres, binned_irradiance,
                                model_rays, ray_accuracy, sample_alias)
from nearfield.tm25 import read_ray_file, write_tm25

from conftest import random_model

# chi² of independent bins is accepted below its 1 − 1e-4 quantile: a correct sampler
# fails one check in 10⁴ runs (seeds are fixed, so a pass is reproducible)
P_FAIL = 1e-4


def implied(prob, alias):
    """Probability of each index under an alias table (exact, no sampling)."""
    n = prob.size
    return (prob + np.bincount(alias, weights=1.0 - prob, minlength=n)) / n


@pytest.mark.parametrize("weights", [
    np.random.default_rng(0).random(2000),
    np.r_[np.random.default_rng(1).random(40), np.zeros(30), 1e-300 * np.ones(5)],
    np.ones(9), np.random.default_rng(2).random(50) ** 12, np.array([0.0, 3.0]), np.array([1e308, 1e308, 1.0]),
])
def test_alias_table_exact(weights):
    prob, alias, total = alias_table(weights)
    p = implied(prob, alias)
    want = weights / weights.max()
    want = want / want.sum()
    # each implied probability is a sum of O(1) terms of round-off n·eps relative
    assert np.abs(p - want).max() <= 1e-13 * max(1.0, weights.size * want.max())
    assert np.all(p[weights == 0] == 0)                      # zero weights never picked
    assert np.all((prob >= 0) & (prob <= 1))
    with np.errstate(over="ignore"):           # a sum near float64's max is inf (reported)
        assert total == pytest.approx(weights.sum(), rel=1e-12)


def test_alias_table_edges():
    prob, alias, total = alias_table(np.zeros(4))
    assert total == 0 and np.all(prob == 1) and list(alias) == [0, 1, 2, 3]
    for bad in ([], [1.0, -1.0], [np.nan]):
        with pytest.raises(ConfigError):
            alias_table(bad)
    prob, alias, _ = alias_table([1.0, 2.0, 7.0])
    draws = sample_alias(prob, alias, np.random.default_rng(0).random(200000))
    counts = np.bincount(draws, minlength=3)
    chi2 = float(np.sum((counts - 2e5 * np.array([0.1, 0.2, 0.7])) ** 2 / (2e5 * np.array([0.1, 0.2, 0.7]))))
    assert chi2 < stats.chi2.isf(P_FAIL, 2)


@pytest.mark.parametrize("name", basis_names())
def test_inverse_cdf(name):
    basis = get_basis(name)
    inv = InverseCDF(basis)
    rng = np.random.default_rng(0)
    p = np.concatenate([rng.random(20000), 10.0 ** -rng.uniform(1, 15, 500),
                        1 - 10.0 ** -rng.uniform(1, 15, 500), [0.0, 1.0]])
    x = inv(p)
    # F(F⁻¹(p)) = p to a few ulps of 1 (Newton on the exact polynomial piece)
    assert np.abs(basis.cdf(x) - p).max() < 8 * np.finfo(float).eps
    assert x.min() >= basis.breaks[0] and x.max() <= basis.breaks[-1]


# ----------------------------------------------------------------------------------------
# an analytic Lambertian source: radiance L on the grid squares of a disk of radius R

L0, R_DISK, H_DISK, D_DISK = 2.0, 0.02, 0.0025, 0.01


def lambertian_disk():
    """Shift-invariant box-basis model with Lᵃ = L0 on every cell of the positions whose
    centre lies within R_DISK: L̂ = L0 exactly for rays from those h×h squares to the
    sensor (±60 mm, up to 80° off axis at d = 10 mm), 0 elsewhere."""
    n = int(round(2 * R_DISK / H_DISK))
    grid = Grid.centred(n, n, H_DISK)
    px = PixelMapping.fixed(grid, 24, 24, 0.005, 0.005, centre=(0.0, 0.0))
    geo = TwoPlaneGeometry(0.0, D_DISK, grid, px)
    c = grid.centres()
    inside = np.hypot(c[..., 0], c[..., 1]) <= R_DISK
    coeff = np.broadcast_to(L0 * inside[:, :, None, None, None], (n, n, 24, 24, 1)).copy()
    return LightFieldModel(geo, "box", coeff, "shift_invariant", ("Y",)), c[inside], H_DISK


def squares_irradiance(centres, h, x, y, z):
    """E [W/m²] at (x, y, z) on a plane facing the source from Lambertian h×h squares of
    radiance L0 at z = 0: L0·∫∫ z²/(ρ² + z²)² dA, per square by the closed form
    J(a, b) = ½[a/√(a²+z²)·atan(b/√(a²+z²)) + b/√(b²+z²)·atan(a/√(b²+z²))] at its corners."""
    def J(a, b):
        ra, rb = np.sqrt(a * a + z * z), np.sqrt(b * b + z * z)
        return 0.5 * (a / ra * np.arctan(b / ra) + b / rb * np.arctan(a / rb))
    E = np.zeros(np.shape(x))
    for cu, cv in centres:
        x1, x2 = cu - h / 2 - x, cu + h / 2 - x
        y1, y2 = cv - h / 2 - y, cv + h / 2 - y
        E += J(x2, y2) - J(x1, y2) - J(x2, y1) + J(x1, y1)
    return L0 * E


def bin_average(fn, extent, bins, order=3):
    """Average of fn(x, y) over each bin by order² Gauss–Legendre points."""
    g, w = np.polynomial.legendre.leggauss(order)
    xc, yc = bin_centres(extent, bins)
    dx, dy = xc[1] - xc[0], yc[1] - yc[0]
    out = np.zeros((yc.size, xc.size))
    for a, wa in zip(g, w):
        for b, wb in zip(g, w):
            X, Y = np.meshgrid(xc + 0.5 * a * dx, yc + 0.5 * b * dy)
            out += 0.25 * wa * wb * fn(X, Y)
    return out


def test_lambertian_disk_two_planes(tmp_path):
    model, centres, h = lambertian_disk()
    n = 200_000
    rays, info = model_rays(model, n, seed=7)
    # the rays' total is the flux of L̂ = L0 over the squares into the sensor's cone, the
    # candidates' estimate: πL0·A·(1 − cone loss) within its standard error ≪ ray noise
    area = len(centres) * h * h
    assert info["flux_W"] == pytest.approx(np.pi * L0 * area, rel=0.05)
    assert info["clipped_fraction"] == 0
    checked = []
    for z, half in ((0.05, 0.05), (0.15, 0.12)):
        extent = (-half, half, -half, half)
        E, sig = binned_irradiance(rays, z, extent, 12)
        want = bin_average(lambda X, Y: squares_irradiance(centres, h, X, Y, z), extent, 12)
        # the model is exactly Lambertian inside the binned region (every ray from the
        # squares to it crosses M inside the sensor), so only ray noise remains: the
        # normalised residuals are ~N(0, 1) per bin, their squares sum to χ²(bins)
        zscore = (E - want) / sig
        chi2 = float(np.sum(zscore ** 2))
        assert chi2 < stats.chi2.isf(P_FAIL, E.size), (z, chi2)
        # on axis and off axis (the corner bin, ~45° at z = 50 mm) within 4.5 σ each
        assert abs(zscore[6, 6]) < 4.5 and abs(zscore[0, 0]) < 4.5
        # and relative to the analytic value, the noise is what N rays give: σ/E ≈ 1/√n_bin
        n_bin = E[6, 6] * (2 * half / 12) ** 2 / (info["flux_W"] / n)
        assert sig[6, 6] / E[6, 6] == pytest.approx(1 / np.sqrt(n_bin), rel=1e-9)
        checked.append(chi2)
    assert len(checked) == 2
    # through the file: the binned irradiance of the rays read back equals, to float32
    # rounding, the binned irradiance of the rays in memory
    back = read_ray_file(write_tm25(tmp_path / "disk.tm25ray", rays))
    E1, _ = binned_irradiance(rays, 0.05, (-0.05, 0.05, -0.05, 0.05), 12)
    E2, _ = binned_irradiance(back, 0.05, (-0.05, 0.05, -0.05, 0.05), 12)
    assert np.abs(E2 - E1).max() <= 0.01 * E1.max()      # a float32-moved ray may change bin


# ----------------------------------------------------------------------------------------
# signed and positive models

@pytest.fixture(scope="module")
def signed():
    model = random_model("B", seed=4, channels=("R", "G", "B"))
    rays, info = model_rays(model, 60_000, seed=11)
    return model, rays, info


def test_equal_flux_and_kept_flux(signed):
    model, rays, info = signed
    assert rays.n == 60_000
    net_W = float(model.flux().sum())
    net_lm = float(model.flux() @ luminous_weights(model.channels)[0])
    assert np.all(rays.flux == rays.flux[0])                       # equal radiant flux
    assert rays.total_flux("W") == pytest.approx(net_W, rel=1e-12)  # the net flux is kept
    assert rays.total_flux("lm") == pytest.approx(net_lm, rel=1e-12)
    assert info["flux_W"] == pytest.approx(net_W, rel=1e-12)
    assert np.all(rays.luminous_flux >= 0)
    # every ray lies where the model's radiance (radiant sum) is positive: max(L̂, 0)
    L = model.radiance(rays.position, rays.direction).sum(axis=1)
    assert L.min() > 0
    np.testing.assert_allclose(np.linalg.norm(rays.direction, axis=1), 1.0, rtol=1e-15)
    assert np.all(rays.position[:, 2] == model.geometry.z_s)


def test_clipped_fraction_independent_estimate(signed):
    """Φ⁻/(Φ⁺ + Φ⁻) of the sampler against a plain uniform Monte Carlo in (u, v, s, t)."""
    model, _, info = signed
    geo = model.geometry
    (u0, u1), (v0, v1) = geo.grid.support_box(model.basis.support)
    o, px = geo.pixels.origins[0, 0], geo.pixels
    s0, s1, t0, t1 = o[0], o[0] + px.n_s * px.pitch_s, o[1], o[1] + px.n_t * px.pitch_t
    rng = np.random.default_rng(5)
    n = 400_000
    u, v = rng.uniform(u0, u1, n), rng.uniform(v0, v1, n)
    s, t = rng.uniform(s0, s1, n), rng.uniform(t0, t1, n)
    f = model.radiance_uvst(u, v, s, t).sum(axis=1) * geo.geometric_term(u, v, s, t)
    pos, neg = np.maximum(f, 0), np.maximum(-f, 0)
    mp, mn = pos.mean(), neg.mean()
    c = mn / (mp + mn)
    # delta-method standard error of the ratio (pos·neg = 0 per sample)
    se = np.sqrt(((mn / (mp + mn) ** 2) ** 2 * pos.var() + (mp / (mp + mn) ** 2) ** 2 * neg.var()
                  + 2 * (-mn / (mp + mn) ** 2) * (mp / (mp + mn) ** 2) * (-mp * mn)) / n)
    assert 0.05 < info["clipped_fraction"] < 0.5
    assert abs(info["clipped_fraction"] - c) < 4.5 * np.hypot(se, info["clipped_fraction_se"])
    # the exact model's net flux equals Φ⁺ − Φ⁻ of the candidates within their noise
    box = (u1 - u0) * (v1 - v0) * (s1 - s0) * (t1 - t0)
    assert (mp - mn) * box == pytest.approx(float(model.flux().sum()), rel=5 * np.sqrt(f.var() / n) / abs(f.mean()))


def test_seeded(signed):
    model, rays, _ = signed
    again, _ = model_rays(model, 60_000, seed=11)
    np.testing.assert_array_equal(again.position, rays.position)
    np.testing.assert_array_equal(again.direction, rays.direction)
    other, _ = model_rays(model, 1000, seed=12)
    assert not np.array_equal(other.position, rays.position[:1000])


@pytest.mark.parametrize("setup, kind", [("A", "exact"), ("B", "shift_invariant")])
def test_positive_model_matches_irradiance(setup, kind):
    """A positive model's rays binned on two planes match model.irradiance within the ray
    noise (χ² over the bins): proposal, inverse CDF, per-image cells and origins."""
    model = random_model(setup, seed=3, kind=kind, channels=("R", "G", "B"))
    model = replace(model, coefficients=np.abs(model.coefficients))
    rays, info = model_rays(model, 60_000, seed=2)
    assert info["clipped_fraction"] == 0 and info["bound"] >= 1.0
    acc = ray_accuracy(model, rays, [0.1, 0.25], bins=10)
    for plane in acc["planes"]:
        assert plane["chi2"] < stats.chi2.isf(P_FAIL, plane["dof"]), plane
        # the relative L2 error is the noise's, to its own sampling spread (√(2/dof))
        assert plane["rel_l2"] < plane["noise"] * (1 + 4 * np.sqrt(2 / plane["dof"]))


def test_luminous_equal_flux_and_header(tmp_path):
    model = random_model("A", seed=6, channels=("R", "G", "B"))
    model = replace(model, coefficients=np.abs(model.coefficients))
    rays, info = model_rays(model, 5000, seed=1, weights="luminous")
    assert info["equal_flux"] == "lm" and np.all(rays.luminous_flux == rays.luminous_flux[0])
    assert rays.total_flux("W") == pytest.approx(float(model.flux().sum()), rel=1e-12)
    back = read_ray_file(write_tm25(tmp_path / "m.tm25ray", rays))
    assert back.header["radiant_flux"] == np.float32(rays.flux.sum())
    assert back.header["luminous_flux"] == np.float32(rays.luminous_flux.sum())
    assert back.header["flags"]["radiant_flux"] and back.header["flags"]["luminous_flux"]


def test_refusals():
    model = random_model("A", seed=0)
    with pytest.raises(ConfigError, match="n_rays"):
        model_rays(model, 0)
    with pytest.raises(ConfigError, match="weights"):
        model_rays(model, 10, weights=[1.0, 2.0])
    empty = replace(model, coefficients=np.zeros_like(model.coefficients))
    with pytest.raises(FormatError, match="emits nothing"):
        model_rays(empty, 10)
    negative = replace(model, coefficients=-np.abs(model.coefficients))
    with pytest.raises(FormatError, match="not positive"):
        model_rays(negative, 10)
    rays, _ = model_rays(model, 100)
    with pytest.raises(ConfigError, match="extent"):
        binned_irradiance(rays, 0.1, (1, 0, 0, 1), 4)
