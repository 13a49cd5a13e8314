"""acquire.estimator: the direct cell-irradiance estimator against closed forms and an
independent numpy quadrature, its MIS strategies, samplers, determinism and error bars.

Tolerances: |estimate − reference| ≤ 5·stderr + quadrature error (twice the difference
between two quadrature resolutions) + float32 round-off of the kernel (a few 1e-6 of the
largest value). The stderr the estimator reports is the per-sample one, which is exact
for the independent sampler and conservative for the stratified ones (checked below)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import nearfield  # noqa: F401  (configures libLLVM before Dr.Jit loads)
from nearfield.acquire.estimator import CellGrid, CellQuads, IrradianceEstimate, cell_irradiance
from nearfield.acquire.ies import isotropic_profile
from nearfield.acquire.sources import LED, Goniometric, LambertianDisk, LEDCluster, SlideProjector
from nearfield.acquire.transmittance import FilterTransmittance
from nearfield.dual import make_dual
from nearfield.errors import ConfigError
from nearfield.filters import split_filter

RGB = (1.0, 2.0, 0.5)
Z_S = 0.02
ROUND = 5e-6      # relative float32 round-off allowance of the kernels



@pytest.fixture(scope="module")
def bell():
    return split_filter(make_dual("bell", "shift_invariant"))


def _ft(sf, sign, centre=(0.004, -0.003), h=(0.01, 0.01)):
    return FilterTransmittance.open() if sign == "open" else FilterTransmittance.for_position(sf, sign, centre, h)


# --------------------------------------------------------------------------------------
# independent references
# --------------------------------------------------------------------------------------

def disk_point_irradiance(L, r, rho, z):
    """Closed form: irradiance at distance z, lateral offset ρ, from a Lambertian disk of
    radius r (parallel planes): E = πL/2 · (1 − (z² + ρ² − r²)/√((z² + ρ² + r²)² − 4r²ρ²))."""
    a = z * z + rho * rho
    return 0.5 * math.pi * L * (1 - (a - r * r) / np.sqrt((a + r * r) ** 2 - 4 * r * r * rho * rho))


def quadrature(patches, radiance, t_fn, x, z_s, n_r, n_phi, exponent=0.0):
    """E(x) = Σ_disks ∫ L(p, ω)·t(y)·cosθ_p·cos^{1+a}θ_x / |x − p|² dA_p for receiver points
    x (N, 3) with normal +z: Gauss–Legendre in ρ (weight ρ dρ), midpoint in φ (periodic)."""
    x = np.atleast_2d(np.asarray(x, float))
    gx, gw = np.polynomial.legendre.leggauss(n_r)
    out = np.zeros((len(x), 3))
    for c, n, r in patches:
        c, n = np.asarray(c, float), np.asarray(n, float) / np.linalg.norm(n)
        e1 = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        rho = 0.5 * r * (gx + 1)
        phi = (np.arange(n_phi) + 0.5) * 2 * np.pi / n_phi
        P = (c + rho[:, None, None] * (np.cos(phi)[None, :, None] * e1 + np.sin(phi)[None, :, None] * e2)).reshape(-1, 3)
        W = np.repeat(0.5 * r * gw * rho * 2 * np.pi / n_phi, n_phi)
        for m, xm in enumerate(x):
            d = xm - P
            R2 = (d * d).sum(1)
            w = d / np.sqrt(R2)[:, None]
            cp, cx = np.maximum(w @ n, 0), np.maximum(w[:, 2], 0)
            s = (z_s - P[:, 2]) / w[:, 2]
            t = t_fn(P[:, 0] + w[:, 0] * s, P[:, 1] + w[:, 1] * s)
            out[m] = (radiance(P, w) * (t * cp * cx ** (1 + exponent) / R2 * W)[:, None]).sum(0)
    return out


def quad_with_error(patches, radiance, t_fn, x, z_s, n_r, n_phi, exponent=0.0):
    q1 = quadrature(patches, radiance, t_fn, x, z_s, n_r, n_phi, exponent)
    q2 = quadrature(patches, radiance, t_fn, x, z_s, 2 * n_r, 2 * n_phi, exponent)
    return q2, 2 * np.abs(q2 - q1)


def lambertian(L):
    return lambda P, w: np.where(w[:, 2:3] > 0, np.asarray(L, float), 0.0)


def led_radiance(e: LED):
    n = np.asarray(e.axis, float)
    return lambda P, w: np.asarray(e.radiance) * (np.maximum(w @ n, 0.0) ** e.exponent)[:, None]


def assert_within(est: IrradianceEstimate, ref, qerr=0.0, k=5.0):
    ref = np.asarray(ref, float).reshape(est.mean.shape)
    tol = k * est.stderr + qerr + ROUND * np.abs(ref).max()
    bad = np.abs(est.mean - ref) > tol
    assert not bad.any(), (f"{bad.sum()} of {bad.size} values off: worst "
                           f"{np.max(np.abs(est.mean - ref) / np.maximum(tol, 1e-300)):.3g}× the tolerance")


# --------------------------------------------------------------------------------------
# closed forms
# --------------------------------------------------------------------------------------

@pytest.mark.parametrize("z", [0.03, 0.1, 0.9])
def test_disk_on_axis_open_plate(mi, z):
    r = 0.02
    src = LambertianDisk(radius=r, z=0.0, radiance=RGB)
    g = CellGrid((-1e-3, -1e-3), (2e-3, 2e-3), (1, 1), z, jitter=False)
    est = cell_irradiance(mi, src.kernel(mi), g, FilterTransmittance.open(), min(Z_S, 0.5 * z), spp=1024, seed=2)
    exact = math.pi * np.asarray(RGB) * r * r / (r * r + z * z)
    assert_within(est, exact)
    assert est.samples == 1024
    # stratified disk sampling of a smooth integrand: far better than the error bar
    assert np.all(np.abs(est.mean - exact) <= 1e-3 * exact)


def test_disk_off_axis_matches_quadrature_and_closed_form(mi):
    r, z = 0.02, 0.05
    src = LambertianDisk(radius=r, z=0.003, radiance=RGB)
    g = CellGrid((-0.06, -0.045), (0.015, 0.015), (8, 6), z + 0.003, jitter=False)
    x = g.centres().reshape(-1, 3)
    q, qerr = quad_with_error([((0, 0, 0.003), (0, 0, 1), r)],
                              lambertian(RGB), lambda u, v: np.ones_like(u), x, 0.01, 48, 96)
    closed = disk_point_irradiance(1.0, r, np.hypot(x[:, 0], x[:, 1]), z)[:, None] * np.asarray(RGB)
    np.testing.assert_allclose(q, closed, rtol=1e-9, atol=1e-12)      # the two references agree
    est = cell_irradiance(mi, src.kernel(mi), g, FilterTransmittance.open(), 0.01, spp=256, seed=4)
    assert_within(est, closed, qerr)


def test_cell_average_with_jitter(mi):
    """jitter=True integrates over the cell: compare with Gauss–Legendre of the closed form."""
    r, z = 0.02, 0.04
    src = LambertianDisk(radius=r, radiance=RGB)
    g = CellGrid((-0.05, -0.03), (0.025, 0.02), (4, 3), z, jitter=True)
    gx, gw = np.polynomial.legendre.leggauss(12)
    ref = np.zeros((g.count, 3))
    for l in range(3):
        for k in range(4):
            s = g.origin[0] + (k + 0.5 * (gx + 1)) * g.pitch[0]
            t = g.origin[1] + (l + 0.5 * (gx + 1)) * g.pitch[1]
            S, T = np.meshgrid(s, t)
            W = np.outer(gw, gw) / 4
            ref[l * 4 + k] = (W * disk_point_irradiance(1.0, r, np.hypot(S, T), z)).sum() * np.asarray(RGB)
    est = cell_irradiance(mi, src.kernel(mi), g, FilterTransmittance.open(), 0.01, spp=1024, seed=9)
    assert_within(est, ref)
    centre = cell_irradiance(mi, src.kernel(mi), CellGrid(g.origin, g.pitch, g.shape, z, jitter=False),
                             FilterTransmittance.open(), 0.01, spp=64, seed=9)
    # the point value at the centre is not the cell mean (the test above is not vacuous)
    assert np.max(np.abs(centre.mean - ref) / ref) > 0.01


def _gonio(mi, candela=150.0, position=(0.002, -0.001, -0.01), scale=0.01):
    src = Goniometric("iso.ies", position, scale, (1.0, 0.5, 0.25), isotropic_profile(candela))
    return src, src.kernel(mi)


@pytest.mark.parametrize("sign", ["open", "positive", "signed"])
@pytest.mark.parametrize("a", [0.0, 2.5])
def test_point_source_exact(mi, bell, sign, a):
    """E = I·t(y)·cos^{1+a}θ/r², per receiver point, no noise (delta path)."""
    src, k = _gonio(mi)
    ft = _ft(bell, sign)
    g = CellGrid((-0.4, -0.3), (0.05, 0.05), (16, 12), 0.15, jitter=False)
    est = cell_irradiance(mi, k, g, ft, Z_S, spp=4, seed=1, delta=True, response_exponent=a)
    x = g.centres().reshape(-1, 3)
    p = np.asarray(src.position)
    d = x - p
    r2 = (d * d).sum(1)
    cos = d[:, 2] / np.sqrt(r2)
    s = (Z_S - p[2]) / d[:, 2]
    t = ft.value(p[0] + d[:, 0] * s, p[1] + d[:, 1] * s)
    I = 150.0 * 0.01 * np.asarray(src.color)
    exact = I[None, :] * (t * cos ** (1 + a) / r2)[:, None]
    if sign != "open":
        assert np.mean(np.abs(t) > 0) > 0.2 and np.mean(t == 0) > 0.05   # filter visible and cut
    np.testing.assert_allclose(est.mean, exact, rtol=2e-5, atol=ROUND * np.abs(exact).max())
    # no noise: what stderr shows is the float32 accumulation of Σf² (≲ √ε·|E|)
    assert np.all(est.stderr <= 1e-3 * np.abs(exact).max())


def test_point_source_cell_average(mi):
    """Jittered cells of a point source: mean of I·cosθ/r² over the cell (Gauss–Legendre)."""
    src, k = _gonio(mi, position=(0.0, 0.0, 0.0))
    z = 0.05
    g = CellGrid((-0.04, -0.04), (0.02, 0.02), (4, 4), z, jitter=True)
    gx, gw = np.polynomial.legendre.leggauss(16)
    I = 150.0 * 0.01 * np.asarray(src.color)
    ref = np.zeros((g.count, 3))
    for l in range(4):
        for kk in range(4):
            S, T = np.meshgrid(g.origin[0] + (kk + 0.5 * (gx + 1)) * g.pitch[0],
                               g.origin[1] + (l + 0.5 * (gx + 1)) * g.pitch[1])
            R2 = S * S + T * T + z * z
            ref[l * 4 + kk] = (np.outer(gw, gw) / 4 * z / R2 ** 1.5).sum() * I
    est = cell_irradiance(mi, k, g, FilterTransmittance.open(), Z_S, spp=1024, seed=3, delta=True)
    assert_within(est, ref)


def test_response_exponent_area_source(mi, bell):
    src = LambertianDisk(radius=0.015, radiance=RGB)
    ft = _ft(bell, "positive")
    g = CellGrid((-0.06, -0.06), (0.03, 0.03), (4, 4), 0.08, jitter=False)
    x = g.centres().reshape(-1, 3)
    q, qerr = quad_with_error([((0, 0, 0), (0, 0, 1), 0.015)], lambertian(RGB), ft.value, x, Z_S, 48, 96,
                              exponent=3.0)
    est = cell_irradiance(mi, src.kernel(mi), g, ft, Z_S, spp=484, seed=8, response_exponent=3.0)
    assert_within(est, q, qerr)
    plain = cell_irradiance(mi, src.kernel(mi), g, ft, Z_S, spp=484, seed=8)
    assert np.all(est.mean <= plain.mean + 1e-12) and est.mean.sum() < 0.9 * plain.mean.sum()


# --------------------------------------------------------------------------------------
# MIS: strategies must agree with each other and with the quadrature
# --------------------------------------------------------------------------------------

@pytest.mark.parametrize("sign", ["positive", "negative", "signed"])
def test_split_bell_mis_and_emitter_sampling_agree(mi, bell, sign):
    src = LambertianDisk(radius=0.02, radiance=RGB)
    ft = _ft(bell, sign)
    g = CellGrid((-0.06, -0.06), (0.02, 0.02), (6, 6), 0.12, jitter=False)
    q, qerr = quad_with_error([((0, 0, 0), (0, 0, 1), 0.02)], lambertian(RGB), ft.value,
                              g.centres().reshape(-1, 3), Z_S, 48, 96)
    k = src.kernel(mi)
    a = cell_irradiance(mi, k, g, ft, Z_S, spp=484, seed=5, mis=True)
    b = cell_irradiance(mi, k, g, ft, Z_S, spp=484, seed=6, mis=False)
    assert_within(a, q, qerr)
    assert_within(b, q, qerr)
    # against each other, aggregated over all cells (independent samples per cell)
    diff = (a.mean - b.mean).sum(axis=0)
    assert np.all(np.abs(diff) <= 5 * np.sqrt((a.stderr ** 2 + b.stderr ** 2).sum(axis=0)))
    if sign == "positive":
        # the window strategy pays where the filter cuts the aperture: lower total error bar
        assert (a.stderr ** 2).sum() < (b.stderr ** 2).sum()


@pytest.mark.parametrize("z,guided", [(0.9, False), (0.1, True)])
@pytest.mark.parametrize("sign", ["open", "positive", "negative"])
def test_defocused_projector_matches_quadrature(mi, bell, sign, z, guided):
    """Slide projector (focused at 3 m) with a lamp falloff across the aperture, at 0.9 m
    (emitter and window strategies) and at 0.1 m, where the aperture seen from the receiver
    covers much of the slide and the slide-guided strategy joins the MIS."""
    q, qerr = _projector_against_quadrature(mi, bell, sign, z, guided, 0.1 if z > 0.5 else 0.05, seed=12)
    assert np.max(qerr) < 0.2 * np.max(np.abs(q))      # the reference is informative


def _projector_against_quadrature(mi, bell, sign, z, guided, half, **estimate):
    """The slide projector (focused at 3 m, lamp falloff 0.3) through the bell filter part
    ``sign`` at the centre of 5×5 cells spanning ±``half`` on the plane z: the estimator
    (484 spp, ``estimate`` keywords) within the tolerance of the independent quadrature.
    ``guided``: whether the slide-guided strategy joins the MIS at z. Returns (q, qerr)."""
    src = SlideProjector(lamp_nonuniformity=0.3, radiance=(1.0, 0.8, 1.2))
    k = src.kernel(mi)
    assert k.guide.useful(z) == guided
    ft = _ft(bell, sign)
    g = CellGrid((-half, -half), (0.4 * half, 0.4 * half), (5, 5), z, jitter=False)
    q, qerr = quad_with_error([((0, 0, 0), (0, 0, 1), src.aperture_radius)], src.radiance_np, ft.value,
                              g.centres().reshape(-1, 3), Z_S, 64, 128)
    assert np.abs(q).max() > 0
    est = cell_irradiance(mi, k, g, ft, Z_S, spp=484, **estimate)
    assert_within(est, q, qerr)
    return q, qerr


def test_led_cluster_is_sum_of_its_leds(mi, bell):
    cluster = LEDCluster()
    ft = _ft(bell, "positive")
    g = CellGrid((-0.05, -0.05), (0.02, 0.02), (5, 5), 0.1, jitter=False)
    x = g.centres().reshape(-1, 3)
    whole = cell_irradiance(mi, cluster.kernel(mi), g, ft, Z_S, spp=484, seed=21)
    parts = [cell_irradiance(mi, LEDCluster((e,)).kernel(mi), g, ft, Z_S, spp=256, seed=30 + n)
             for n, e in enumerate(cluster.leds)]
    s_mean = sum(p.mean for p in parts)
    s_var = sum(p.stderr ** 2 for p in parts)
    tol = 5 * np.sqrt(whole.stderr ** 2 + s_var) + ROUND * np.abs(s_mean).max()
    assert np.all(np.abs(whole.mean - s_mean) <= tol)
    # and each LED (tilted, cos^m lobe) against the quadrature
    ref = np.zeros_like(s_mean)
    rerr = np.zeros_like(s_mean)
    for e, p in zip(cluster.leds, parts):
        q, qerr = quad_with_error([(e.position, e.axis, e.radius)], led_radiance(e), ft.value, x, Z_S, 16, 32)
        assert_within(p, q, qerr)
        ref, rerr = ref + q, rerr + qerr
    assert_within(whole, ref, rerr)


# --------------------------------------------------------------------------------------
# samplers, determinism, error bars, receivers
# --------------------------------------------------------------------------------------

def _small_case(mi, bell):
    src = LambertianDisk(radius=0.02)
    return src.kernel(mi), CellGrid((-0.06, -0.06), (0.02, 0.02), (6, 6), 0.12), _ft(bell, "positive")


def test_determinism_and_seed_dependence(mi, bell):
    k, g, ft = _small_case(mi, bell)
    a = cell_irradiance(mi, k, g, ft, Z_S, spp=64, seed=1)
    b = cell_irradiance(mi, k, g, ft, Z_S, spp=64, seed=1)
    c = cell_irradiance(mi, k, g, ft, Z_S, spp=64, seed=2)
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.stderr, b.stderr)
    assert not np.array_equal(a.mean, c.mean)
    assert np.all(np.abs(a.mean - c.mean) <= 5 * np.sqrt(a.stderr ** 2 + c.stderr ** 2) + 1e-12)
    # chunked evaluation: deterministic too, and the same estimate within noise
    d1 = cell_irradiance(mi, k, g, ft, Z_S, spp=64, seed=1, chunk_lanes=64 * 5)
    d2 = cell_irradiance(mi, k, g, ft, Z_S, spp=64, seed=1, chunk_lanes=64 * 5)
    np.testing.assert_array_equal(d1.mean, d2.mean)
    assert not np.array_equal(d1.mean, a.mean)          # chunks get their own seeds
    assert np.all(np.abs(a.mean - d1.mean) <= 5 * np.sqrt(a.stderr ** 2 + d1.stderr ** 2) + 1e-12)
    assert d1.samples == a.samples == 36 * 64


@pytest.mark.parametrize("sampler,lo,hi", [("independent", 0.5, 2.0), ("multijitter", 0.0, 1.5),
                                           ("ldsampler", 0.0, 1.5)])
def test_stderr_matches_spread_between_seeds(mi, bell, sampler, lo, hi):
    """RMS over cells of the spread between 8 seeds vs the reported stderr: equal (within
    sampling error) for independent samples, no larger for the stratified samplers."""
    k, g, ft = _small_case(mi, bell)
    runs = [cell_irradiance(mi, k, g, ft, Z_S, spp=256, seed=s, sampler=sampler) for s in range(8)]
    M = np.stack([r.mean for r in runs])
    S = np.stack([r.stderr for r in runs])
    keep = M.mean(0) > 0.05 * M.mean(0).max()
    ratio = np.sqrt(np.mean(M.std(axis=0, ddof=1)[keep] ** 2) / np.mean((S ** 2).mean(0)[keep]))
    assert lo < ratio < hi, ratio


def test_cell_quads_equal_cell_grid(mi, bell):
    k, g, ft = _small_case(mi, bell)
    c = g.centres()[..., :2].reshape(-1, 2)
    hs, ht = 0.5 * g.pitch[0], 0.5 * g.pitch[1]
    corners = np.stack([c + [-hs, -ht], c + [hs, -ht], c + [hs, ht], c + [-hs, ht]], axis=1)
    quads = CellQuads(corners, g.z)
    assert quads.count == g.count
    np.testing.assert_allclose(np.ravel(quads.box()), np.ravel(g.box()), atol=1e-15)
    a = cell_irradiance(mi, k, g, ft, Z_S, spp=64, seed=3)
    b = cell_irradiance(mi, k, quads, ft, Z_S, spp=64, seed=3)
    # same samples, bilinear map of a rectangle = the affine map: float32 round-off only
    np.testing.assert_allclose(b.mean, a.mean, rtol=1e-4, atol=1e-6 * a.mean.max())


def test_cell_quads_average_over_a_general_quad(mi):
    """A point source under a general quadrilateral cell: the estimate is the mean of E over
    the cell's bilinear parameter square, ∫₀¹∫₀¹ E(x(a, b)) da db (uniform over the camera
    pixel, not over the screen area)."""
    src, k = _gonio(mi, position=(0.0, 0.0, 0.0))
    z = 0.05
    corners = np.array([[[-0.03, -0.02], [0.01, -0.02], [0.03, 0.03], [-0.01, 0.02]]])
    gx, gw = np.polynomial.legendre.leggauss(16)
    A, B = np.meshgrid(0.5 * (gx + 1), 0.5 * (gx + 1))
    w = [(1 - A) * (1 - B), A * (1 - B), A * B, (1 - A) * B]
    X = sum(wi * corners[0, m, 0] for m, wi in enumerate(w))
    Y = sum(wi * corners[0, m, 1] for m, wi in enumerate(w))
    R2 = X * X + Y * Y + z * z
    I = 150.0 * 0.01 * np.asarray(src.color)
    ref = (np.outer(gw, gw) / 4 * z / R2 ** 1.5).sum() * I
    est = cell_irradiance(mi, k, CellQuads(corners, z), FilterTransmittance.open(), Z_S, spp=4096, seed=2,
                          delta=True)
    assert_within(est, ref[None, :])


def test_relative_noise():
    mean = np.array([[1.0, 1.0, 1.0], [2.0, 2.0, 2.0], [0.01, 0.01, 0.01]])
    se = np.array([[0.1, 0.1, 0.1], [0.1, 0.1, 0.1], [1.0, 1.0, 1.0]])
    e = IrradianceEstimate(mean, se, 300)
    # the third cell is below 5 % of the maximum: left out
    assert e.relative_noise() == pytest.approx(math.sqrt((0.1 ** 2 + 0.05 ** 2) / 2))
    assert IrradianceEstimate(np.zeros((2, 3)), np.zeros((2, 3)), 2).relative_noise() == 0.0


@pytest.mark.parametrize("kw,match", [({"spp": 0}, "positive integer"), ({"spp": True}, "positive integer"),
                                      ({"spp": 2.5}, "positive integer"),
                                      ({"spp": 32, "sampler": "ldsampler"}, "power of 4"),
                                      ({"spp": 8, "sampler": "ldsampler"}, "power of 4"),
                                      ({"spp": 32}, r"multiple of ⌊√spp⌋ .*e\.g\. 30 or 35"),
                                      ({"spp": 512}, "multiple of"),
                                      ({"spp": 16, "sampler": "halton"}, "sampler must be one of"),
                                      ({"spp": 48, "sampler": "sobol"}, "power of 2")])
def test_bad_arguments(mi, bell, kw, match):
    k, g, ft = _small_case(mi, bell)
    with pytest.raises(ConfigError, match=match):
        cell_irradiance(mi, k, g, ft, Z_S, seed=1, **kw)


@pytest.mark.parametrize("sampler,spp", [("ldsampler", 16), ("multijitter", 30), ("multijitter", 49),
                                         ("independent", 7)])
def test_valid_sample_counts_run(mi, bell, sampler, spp):
    k, g, ft = _small_case(mi, bell)
    est = cell_irradiance(mi, k, g, ft, Z_S, spp=spp, seed=1, sampler=sampler)
    assert est.mean.shape == (36, 3) and np.all(np.isfinite(est.mean)) and est.samples == 36 * spp


def test_cell_quads_bad_shape(mi, bell):
    k, _, ft = _small_case(mi, bell)
    with pytest.raises(ConfigError, match=r"\(N, 4, 2\)"):
        cell_irradiance(mi, k, CellQuads(np.zeros((3, 3, 2)), 0.1), ft, Z_S, spp=4, seed=1)


def test_cell_grid_geometry():
    g = CellGrid((-0.1, 0.2), (0.01, 0.02), (3, 2), 0.5)
    assert g.count == 6
    assert g.box() == ((-0.1, pytest.approx(-0.07)), (0.2, pytest.approx(0.24)))
    c = g.centres()
    assert c.shape == (2, 3, 3)
    np.testing.assert_allclose(c[1, 2], [-0.075, 0.23, 0.5])


@pytest.mark.slow
@pytest.mark.parametrize("sign", ["positive", "negative"])
def test_printed_filter_projector_high_spp(mi, bell, sign):
    """A printed raster filter with a print model, through the defocused projector, at high
    spp against a fine quadrature (the raster's pixel edges make the integrand discontinuous:
    the quadrature error estimate covers them)."""
    from nearfield.filters import PrintModel
    src = SlideProjector(lamp_nonuniformity=0.2)
    ft = FilterTransmittance.for_position(bell, sign, (0.004, -0.003), (0.01, 0.01), print_pixel=0.05,
                                          print_model=PrintModel(0.01, 0.95, 64))
    g = CellGrid((-0.12, -0.12), (0.06, 0.06), (4, 4), 0.9, jitter=False)
    q, qerr = quad_with_error([((0, 0, 0), (0, 0, 1), src.aperture_radius)], src.radiance_np, ft.value,
                              g.centres().reshape(-1, 3), Z_S, 256, 512)
    est = cell_irradiance(mi, src.kernel(mi), g, ft, Z_S, spp=16384, seed=77)
    assert_within(est, q, qerr)
    assert np.all(est.stderr <= 0.01 * np.abs(q).max())


# --------------------------------------------------------------------------------------
# window = "rect": product sampling of |t| inside each receiver point's footprint on S
# --------------------------------------------------------------------------------------

@pytest.mark.parametrize("z,guided", [(0.9, False), (0.1, True)])
@pytest.mark.parametrize("sign", ["positive", "negative", "signed"])
def test_rect_window_projector_matches_quadrature(mi, bell, sign, z, guided):
    """The rect window strategy (aperture chord ∩ slide pre-image) against the quadrature,
    with the slide's edge inside the grid at 0.9 m (cells beyond ±0.24 m see only part of
    the slide) and the guide joining the MIS at 0.1 m."""
    _projector_against_quadrature(mi, bell, sign, z, guided, 0.3 if z > 0.5 else 0.05, seed=13, window="rect")


def test_rect_window_tilted_leds_and_disk(mi, bell):
    """Several tilted patches (box only, no disk) and one flat Lambertian disk (chord)."""
    ft = _ft(bell, "positive")
    g = CellGrid((-0.05, -0.05), (0.02, 0.02), (5, 5), 0.1, jitter=False)
    x = g.centres().reshape(-1, 3)
    for e in LEDCluster().leds[:2]:
        est = cell_irradiance(mi, LEDCluster((e,)).kernel(mi), g, ft, Z_S, spp=256, seed=40, window="rect")
        q, qerr = quad_with_error([(e.position, e.axis, e.radius)], led_radiance(e), ft.value, x, Z_S, 16, 32)
        assert_within(est, q, qerr)
    whole = cell_irradiance(mi, LEDCluster().kernel(mi), g, ft, Z_S, spp=256, seed=41, window="rect")
    tile = cell_irradiance(mi, LEDCluster().kernel(mi), g, ft, Z_S, spp=256, seed=42)
    tol = 5 * np.sqrt(whole.stderr ** 2 + tile.stderr ** 2) + ROUND * np.abs(tile.mean).max()
    assert np.all(np.abs(whole.mean - tile.mean) <= tol)
    src = LambertianDisk(radius=0.02, radiance=RGB)
    q, qerr = quad_with_error([((0, 0, 0), (0, 0, 1), 0.02)], lambertian(RGB), ft.value, x, Z_S, 48, 96)
    assert_within(cell_irradiance(mi, src.kernel(mi), g, ft, Z_S, spp=256, seed=43, window="rect"), q, qerr)


@pytest.mark.parametrize("sign", ["positive", "negative"])
def test_rect_window_unbiased_against_tile_two_seeds(mi, bell, sign):
    """Setup-A geometry of configs/slide_projector_A.toml (sensor at 0.9 m, h = 1 cm), 12×12
    jittered 1.75 mm pixels spread over the beam and its penumbra: rect and tile estimates
    from two seeds each agree within their error bars (z-scores of the pairwise differences
    per cell and summed over the cells; the reported stderr is conservative for multijitter,
    so |z| ≤ 5 and mean z² ≤ 2 hold for an unbiased pair), and rect has the smaller error
    bars. A pdf off by 3 % in the rect strategy fails the summed z (checked by hand)."""
    k = SlideProjector().kernel(mi)
    ft = _ft(bell, sign, centre=(0.02, -0.01))
    g = CellGrid((-0.27, -0.27), (0.045, 0.045), (12, 12), 0.9)
    runs = {w: [cell_irradiance(mi, k, g, ft, Z_S, spp=1024, seed=s, window=w) for s in (101, 102)]
            for w in ("tile", "rect")}
    _assert_rect_agrees_with_tile_and_is_tighter(runs)


def _assert_rect_agrees_with_tile_and_is_tighter(runs, floor=0.05):
    """``runs`` {"tile": [estimates], "rect": [estimates]} of the same cells from independent
    seeds: every rect–tile pair agrees per cell (|z| ≤ 5, mean z² ≤ 2; the stratified
    samplers' stderr is conservative) and summed over the cells ≥ ``floor`` × the brightest
    (|z| ≤ 5: a bias of a fraction of a per cent shows), and rect's error bars are smaller."""
    m = np.mean([r.mean for rs in runs.values() for r in rs], axis=0)
    keep = m.mean(axis=1) >= floor * m.mean(axis=1).max()
    assert keep.sum() >= 20
    zs, totals = [], []
    for a in runs["rect"]:
        for b in runs["tile"]:
            d, v = (a.mean - b.mean)[keep], (a.stderr ** 2 + b.stderr ** 2)[keep]
            zs.append(d / np.sqrt(v + 1e-300))
            totals.append(np.sum(d / m[keep]) / np.sqrt(np.sum(v / m[keep] ** 2)))
    zs = np.concatenate(zs)
    assert np.abs(zs).max() <= 5.0 and np.mean(zs ** 2) <= 2.0, (np.abs(zs).max(), np.mean(zs ** 2))
    assert np.all(np.abs(totals) <= 5.0), totals
    err = lambda rs: np.mean([(r.stderr[keep] ** 2).sum() for r in rs])  # noqa: E731
    assert err(runs["rect"]) < err(runs["tile"]), (err(runs["rect"]), err(runs["tile"]))


def test_product_window_is_built_once_per_filter(bell):
    """Every round of an image draws from one ProductWindow: ``of`` builds it on the first
    call and answers that object after, with the very tables ``build`` makes; another
    filter (position, sign) gets its own; a printed raster has none."""
    from nearfield.acquire.transmittance import ProductWindow
    ft = _ft(bell, "positive")
    pw = ProductWindow.of(ft)
    assert ProductWindow.of(ft) is pw
    ref = ProductWindow.build(ft)
    np.testing.assert_array_equal(pw.cdf, ref.cdf)
    assert (pw.n, pw.origin, pw.cell, pw.parts, pw.norm) == (ref.n, ref.origin, ref.cell, ref.parts, ref.norm)
    other = ProductWindow.of(_ft(bell, "negative"))
    assert other is not pw and other.parts != pw.parts
    assert ProductWindow.of(FilterTransmittance.open()) is None


def test_product_window_pdf_is_normalised_and_consistent(mi, bell):
    """ProductWindow: the density of the Dr.Jit sampler equals its pdf function at the drawn
    points, matches the numpy reference, and integrates to 1 over the box (no disk)."""
    import drjit as dr

    from nearfield.acquire.transmittance import ProductWindow
    for sign in ("positive", "negative", "signed"):
        ft = _ft(bell, sign)
        pw = ProductWindow.build(ft)
        box = (-0.012, 0.021, -0.03, 0.005)
        sample, pdf = pw.kernel(mi, lambda x: (*(mi.Float(b) for b in box), None))
        n = 4096
        rng = np.random.default_rng(3)
        xi = mi.Point2f(*(mi.Float(rng.random(n).astype(np.float32)) for _ in range(2)))
        x = mi.Point3f(dr.zeros(mi.Float, n), 0.0, 0.1)
        u, v, p = sample(x, xi)
        u, v, p = (np.asarray(a, np.float64) for a in (u, v, p))
        assert np.all((u >= box[0] - 1e-7) & (u <= box[1] + 1e-7) & (v >= box[2] - 1e-7) & (v <= box[3] + 1e-7))
        p2 = np.asarray(pdf(x, mi.Float(u.astype(np.float32)), mi.Float(v.astype(np.float32))), np.float64)
        ok = p2 > 0
        assert ok.mean() > 0.99
        np.testing.assert_allclose(p[ok], p2[ok], rtol=1e-4)
        # float32 lattice indices (Dr.Jit) and float64 ones (numpy) may differ for points
        # within round-off of a cell edge: those few take the neighbour cell's value
        ref = pw.pdf_numpy(u.astype(np.float32), v.astype(np.float32), box)
        assert np.mean(np.abs(p2 - ref) <= 1e-4 * np.abs(ref)) > 0.995
        # ∫ pdf over the box by the midpoint rule on a grid 3× finer than the lattice
        nu = int(round((box[1] - box[0]) / pw.cell[0])) * 3
        nv = int(round((box[3] - box[2]) / pw.cell[1])) * 3
        U, V = np.meshgrid(box[0] + (np.arange(nu) + 0.5) * (box[1] - box[0]) / nu,
                           box[2] + (np.arange(nv) + 0.5) * (box[3] - box[2]) / nv)
        integral = pw.pdf_numpy(U, V, box).mean() * (box[1] - box[0]) * (box[3] - box[2])
        assert abs(integral - 1.0) < 2e-3
        # and samples are ∝ |t| inside the box: the weight t/pdf is constant to the lattice
        w = ft.value(u, v) / p
        assert np.std(w[w > 0]) / np.mean(w[w > 0]) < 0.05


def _midpoint_over_box_disk(fn, box, m=1600):
    """∫ fn over box ∩ disk, box = (u0, u1, v0, v1, (c_u, c_v, R)), by an m × m midpoint rule."""
    U, V = np.meshgrid(box[0] + (np.arange(m) + 0.5) * (box[1] - box[0]) / m,
                       box[2] + (np.arange(m) + 0.5) * (box[3] - box[2]) / m)
    disk = np.hypot(U - box[4][0], V - box[4][1]) <= box[4][2]
    return np.where(disk, fn(U, V), 0.0).mean() * (box[1] - box[0]) * (box[3] - box[2])


def _box_samples(mi, pw, box, n, seed, per_lane):
    """(u, v, pdf of the draw, pdf re-evaluated) of n draws from ``pw`` in ``box`` =
    (u0, u1, v0, v1, (c_u, c_v, R)): one box per lane (the cell loop's tables) or
    ``per_lane`` false: the per-point density (8 slices)."""
    import drjit as dr
    rng = np.random.default_rng(seed)
    xi = mi.Point2f(*(mi.Float(rng.random(n).astype(np.float32)) for _ in range(2)))
    x = mi.Point3f(dr.zeros(mi.Float, n), 0.0, 0.1)
    wide = lambda b: mi.Float(np.full(n, b, np.float32))  # noqa: E731
    lanes = (*(wide(b) for b in box[:4]), tuple(wide(b) for b in box[4]))
    if per_lane:
        sample, pdf = pw.kernel_for_box(mi, lanes)
    else:
        sample, pdf = pw.kernel(mi, lambda _x: lanes)
    u, v, p = sample(x, xi)
    # fresh arrays: the density of the very points just drawn is handed back as drawn
    p2 = pdf(x, mi.Float(np.asarray(u)), mi.Float(np.asarray(v)))
    assert pdf(x, u, v) is p or not per_lane
    return tuple(np.asarray(a, np.float64) for a in (u, v, p, p2))


@pytest.mark.parametrize("sign", ["positive", "negative"])
def test_box_tables_are_unbiased_and_follow_the_chord(mi, bell, sign):
    """The per-lane box tables (64 slices found by bisection) draw inside box ∩ disk with
    the density their pdf reports; E[t/pdf] over the draws is ∫ t over box ∩ disk (a fine
    midpoint rule) within 4 standard errors; and the weight t/pdf, constant where the density
    follows |t|·chord exactly, spreads less than with the per-point box's 8 slices (the
    chord's v mass varies inside a slice, most at the disk's rim: 0.055 against 0.083 for
    the positive part, 0.14 against 1.6 for the negative one)."""
    from nearfield.acquire.transmittance import ProductWindow
    ft = _ft(bell, sign)
    pw = ProductWindow.build(ft)
    # a box wider than its disk: slices at the rim hold a chord that grows from nothing
    box = (-0.03, 0.03, -0.03, 0.03, (0.003, -0.002, 0.014))
    n = 1 << 16
    spread = {}
    for per_lane in (True, False):
        u, v, p, p2 = _box_samples(mi, pw, box, n, 5, per_lane)
        inside = ((u >= box[0] - 1e-7) & (u <= box[1] + 1e-7) & (v >= box[2] - 1e-7) & (v <= box[3] + 1e-7)
                  & (np.hypot(u - box[4][0], v - box[4][1]) <= box[4][2] * (1 + 1e-5)))
        # draws in the δ mass of u beyond the disk find an empty chord: pdf 0, no contribution
        assert inside[p > 0].all() and (p > 0).mean() > 0.99
        ok = p2 > 0
        assert ok.mean() > 0.99
        # a point within round-off of a slice or lattice edge may take its neighbour's value
        assert np.mean(np.abs(p[ok] - p2[ok]) <= 1e-4 * p2[ok]) > 0.999
        w = np.where(p > 0, ft.value(u, v) / np.where(p > 0, p, 1.0), 0.0)
        spread[per_lane] = np.std(w) / np.mean(w)
        if per_lane:
            est, err = w.mean(), w.std() / math.sqrt(n)
    ref = _midpoint_over_box_disk(ft.value, box)
    assert abs(est - ref) < 4 * err + 1e-3 * abs(ref)
    assert spread[True] < 0.8 * spread[False]


def test_box_tables_density_of_the_drawn_branch_with_four_sign_terms(mi, bell):
    """|t| of the unsplit dual has four sign terms. The density handed back with a draw is
    its own term from the numbers the draw used plus the other terms, evaluated only where
    both their cells hold mass, which happens in the lattice cells where a factor changes
    sign. In a box of one such cell in u and one in v every term is positive: the handed-back
    density equals the density function at the point (≥ 99 % of draws to 1e-4; a point
    within float32 round-off of a lattice edge keeps the cell it was drawn in), and
    E[|t|/pdf] is ∫|t| over the box within 4 standard errors; in a wide box as well."""
    from nearfield.acquire.transmittance import ProductWindow
    ft = _ft(bell, "signed")
    pw = ProductWindow.build(ft)
    assert len(pw.parts) == 4
    mass = np.diff(pw.cdf, axis=1)
    iu = int(np.flatnonzero((mass[0] > 0) & (mass[1] > 0))[0])
    iv = int(np.flatnonzero((mass[2] > 0) & (mass[3] > 0))[0])
    u0, v0 = pw.origin[0] + iu * pw.cell[0], pw.origin[1] + iv * pw.cell[1]
    mixed = (u0, u0 + pw.cell[0], v0, v0 + pw.cell[1], (u0, v0, 0.05))
    wide = (-0.03, 0.03, -0.03, 0.03, (0.003, -0.002, 0.014))
    n = 1 << 16
    for box in (mixed, wide):
        u, v, p, p2 = _box_samples(mi, pw, box, n, 9, True)
        ok = p2 > 0
        assert ok.mean() > 0.99 and ((p > 0) == ok).mean() > 0.999
        assert np.mean(np.abs(p[ok] - p2[ok]) <= 1e-4 * p2[ok]) > 0.99
        w = np.where(p > 0, np.abs(ft.value(u, v)) / np.where(p > 0, p, 1.0), 0.0)
        ref = _midpoint_over_box_disk(lambda a, b: np.abs(ft.value(a, b)), box)
        assert abs(w.mean() - ref) < 4 * w.std() / math.sqrt(n) + 1e-3 * ref


def test_rect_window_bad_value_and_config(mi, bell):
    k, g, ft = _small_case(mi, bell)
    with pytest.raises(ConfigError, match="simulation.window"):
        cell_irradiance(mi, k, g, ft, Z_S, spp=16, seed=1, window="disk")
    from pathlib import Path

    from nearfield.acquire.config import load_config
    from nearfield.acquire.planner import make_plan
    cfg_path = Path(__file__).resolve().parents[2] / "configs" / "slide_projector_A.toml"
    rect = load_config(cfg_path)         # the preset asks for rect
    assert rect.simulation.window == "rect" and rect.to_dict()["simulation"]["window"] == "rect"
    assert any('window = "rect"' in r for r in make_plan(rect).reasons)
    tile = load_config(cfg_path, ['simulation.window="tile"'])
    assert tile.simulation.window == "tile" and tile.to_dict()["simulation"]["window"] == "tile"
    assert not any('window = "rect"' in r for r in make_plan(tile).reasons)
    with pytest.raises(ConfigError, match="window"):
        load_config(cfg_path, ['simulation.window="disk"'])


def test_rect_window_printed_filter_falls_back_and_screen_quads(mi, bell):
    """A printed raster is not separable: rect keeps the tile density (identical bits); on
    quadrilateral screen cells (setup B) rect agrees with tile within the error bars."""
    src = SlideProjector()
    k = src.kernel(mi)
    printed = FilterTransmittance.for_position(bell, "positive", (0.004, -0.003), (0.01, 0.01), print_pixel=0.05)
    g = CellGrid((-0.12, -0.12), (0.06, 0.06), (4, 4), 0.9)
    a = cell_irradiance(mi, k, g, printed, Z_S, spp=64, seed=5)
    b = cell_irradiance(mi, k, g, printed, Z_S, spp=64, seed=5, window="rect")
    np.testing.assert_array_equal(a.mean, b.mean)
    ft = _ft(bell, "negative")
    c = g.centres()[..., :2].reshape(-1, 2)
    corners = np.stack([c + [-0.03, -0.02], c + [0.025, -0.03], c + [0.03, 0.03], c + [-0.02, 0.025]], axis=1)
    quads = CellQuads(corners, 0.9)
    t = cell_irradiance(mi, k, quads, ft, Z_S, spp=1024, seed=6)
    r = cell_irradiance(mi, k, quads, ft, Z_S, spp=1024, seed=7, window="rect")
    assert np.all(np.abs(t.mean - r.mean) <= 5 * np.sqrt(t.stderr ** 2 + r.stderr ** 2) + ROUND * t.mean.max())
    assert (r.stderr ** 2).sum() < (t.stderr ** 2).sum()


@pytest.mark.parametrize("centre", [(0.0, 0.0), (0.005, -0.005)])
def test_rect_window_flashlight_unbiased_against_tile(mi, bell, centre):
    """The traced reflector flashlight of configs/flashlight_A.toml (aluminium, cover glass,
    S at 5 mm, sensor at 0.105 m, h = 5 mm): all its light leaves through the glass's top
    disk, so the rect window (|t| inside that disk's footprint) and the tile window give the
    same expectation. Two seeds each, 12×12 pixels over the beam (cells ≥ 1 % of the
    collimated spot's peak): z-scores of the pairwise differences per cell and summed over
    the cells, and rect has the smaller error bars."""
    from nearfield.acquire.config import load_config
    k = load_config(Path(__file__).parents[2] / "configs" / "flashlight_A.toml").source.kernel(mi)
    ft = _ft(bell, "positive", centre=centre, h=(0.005, 0.005))
    g = CellGrid((-0.045, -0.045), (0.0075, 0.0075), (12, 12), 0.105)
    runs = {w: [cell_irradiance(mi, k, g, ft, 0.005, spp=256, seed=s, window=w) for s in (201, 202)]
            for w in ("tile", "rect")}
    _assert_rect_agrees_with_tile_and_is_tighter(runs, floor=0.01)


def test_channel_mean_is_numpys_mean_to_the_bit():
    """The noise statistic's channel mean sums whole columns in numpy's order for 3 channels:
    the same bits as ``mean(axis=-1)`` over values spanning 1e-300 … 1e300 (zeros included);
    other channel counts use numpy's mean."""
    from nearfield.acquire.estimator import _channel_mean
    rng = np.random.default_rng(4)
    a = rng.random((5000, 3)) * 10.0 ** rng.integers(-300, 300, (5000, 3))
    a[::7, 1] = 0.0
    assert np.array_equal(_channel_mean(a), a.mean(axis=-1))
    b = rng.random((50, 4))
    assert np.array_equal(_channel_mean(b), b.mean(axis=-1))
