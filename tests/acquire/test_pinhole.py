"""Point sampling (filter.kind = "pinhole"): the acquisition's point samples of a constant
radiance, the interpolation model, and the one-line refusals of bad pinhole configs."""
from __future__ import annotations

import copy

import numpy as np
import pytest

from nearfield.acquire.config import parse_config
from nearfield.acquire.simulate import Acquisition, image_seed, simulate
from nearfield.acquire.transmittance import FilterTransmittance
from nearfield.errors import ConfigError
from nearfield.geometry import Grid, PixelMapping, TwoPlaneGeometry, geometric_term
from nearfield.model import LightFieldModel
from nearfield.process.pipeline import process_dataset

RADIANCE = (1.0, 0.5, 0.25)
DISK_PINHOLE = {
    "source": {"type": "lambertian_disk", "radius": 0.012, "radiance": list(RADIANCE)},
    "setup": {"kind": "A", "z_s": 0.01, "d": 0.05},
    "grid": {"n_u": 3, "n_v": 3, "h": 0.01},
    "filter": {"kind": "pinhole", "aperture": 0.1},
    "sensor": {"n_s": 10, "n_t": 8, "pitch": 0.006},
    "simulation": {"spp": 256, "seed": 3, "truth_spp": 16, "window": "rect"},
    "evaluation": {"planes": [0.05], "cells": 4},
}


def pinhole_config(over=None):
    data = copy.deepcopy(DISK_PINHOLE)
    for k, v in (over or {}).items():
        data.setdefault(k, {}).update(v)
    return parse_config(data, "pinhole.toml")


def gauss(n, a, b):
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (a + b) + 0.5 * (b - a) * x, 0.5 * (b - a) * w


def test_pinhole_transmittance_is_the_hole():
    t = FilterTransmittance.pinhole((0.01, -0.02), (0.01, 0.02), 0.1)
    u = 0.01 + np.array([-0.00051, -0.00049, 0.0, 0.00049, 0.00051])
    assert np.array_equal(t.value(u, np.full(5, -0.02)), [0.0, 1.0, 1.0, 1.0, 0.0])
    v = -0.02 + np.array([-0.00101, 0.00099])      # h_v = 2 cm: half side 1 mm along v
    assert np.array_equal(t.value(np.full(2, 0.01), v), [0.0, 1.0])


def test_pinhole_point_samples_of_a_constant_radiance(tmp_path):
    """A Lambertian disk of constant radiance seen through each hole: the processed
    shift-invariant coefficients E/(A_hole·G(c_ij, centre_kl)) are L times the mean of G over
    hole × pixel divided by G at the centres (computed here by Gauss quadrature), wherever
    every ray from the pixel through the hole meets the disk; elsewhere at most L."""
    cfg = pinhole_config()
    simulate(cfg, tmp_path / "ds")
    model = process_dataset(tmp_path / "ds", tmp_path / "m.exr", model_kind="shift_invariant").model
    assert model.kind == "shift_invariant" and model.basis.name == "tent"
    assert model.metadata["filter_kind"] == "pinhole" and model.metadata["aperture"] == 0.1
    acq = Acquisition(cfg)
    geo, g = acq.geometry, cfg.grid
    a, zs, d, R = cfg.filter.aperture, cfg.setup.z_s, cfg.setup.d, cfg.source.radius
    checked = 0
    for i in range(g.n_u):
        for j in range(g.n_v):
            cu, cv = g.centre(i, j)
            est = acq.irradiance(acq.sensor_receiver(i, j), acq.transmittance(i, j, "signed"),
                                 image_seed(cfg.simulation.seed, i, j, "signed"))
            mean = est.mean.reshape(cfg.sensor.n_t, cfg.sensor.n_s, 3)
            err = est.stderr.reshape(cfg.sensor.n_t, cfg.sensor.n_s, 3)
            es, et = geo.pixels.edges_s(i, j), geo.pixels.edges_t(i, j)
            L = model.coefficients[i, j]
            for l in range(cfg.sensor.n_t):
                for k in range(cfg.sensor.n_s):
                    # corners of the hole and of the pixel: the rays' feet on the disk plane z = 0
                    # are y + (y − x)·z_s/d, extreme at the corners (the map is affine)
                    yu = cu + np.array([-0.5, 0.5]) * a * g.h_u
                    yv = cv + np.array([-0.5, 0.5]) * a * g.h_v
                    xs, xt = es[k:k + 2], et[l:l + 2]
                    fu = yu[:, None] + (yu[:, None] - xs[None, :]) * zs / d
                    fv = yv[:, None] + (yv[:, None] - xt[None, :]) * zs / d
                    inside = np.hypot(np.abs(fu).max(), np.abs(fv).max()) <= R
                    centre_g = geometric_term(cu, cv, xs.mean(), xt.mean(), d)
                    if not inside:
                        # a part of the rays miss the disk: less light, never more (+ 5σ)
                        assert np.all(L[l, k] <= np.array(RADIANCE) * 1.02 + 5 * err[l, k] / (
                            a * a * g.h_u * g.h_v * centre_g)), (i, j, k, l)
                        continue
                    qu, wu = gauss(3, *yu)
                    qv, wv = gauss(3, *yv)
                    qs, ws = gauss(3, *xs)
                    qt, wt = gauss(3, *xt)
                    G = geometric_term(qu[:, None, None, None], qv[None, :, None, None],
                                       qs[None, None, :, None], qt[None, None, None, :], d)
                    W = wu[:, None, None, None] * wv[None, :, None, None] * ws[None, None, :, None] * wt
                    mean_g = float(np.sum(W * G)) / (np.ptp(yu) * np.ptp(yv) * np.ptp(xs) * np.ptp(xt))
                    expect = np.array(RADIANCE) * mean_g / centre_g
                    # 5 standard errors of the image's estimate (as a radiance) + the float32
                    # image file's rounding (2⁻²⁴ relative, a few of them through the scales)
                    sigma = err[l, k] / (a * a * g.h_u * g.h_v * centre_g)
                    assert np.all(np.abs(L[l, k] - expect) <= 5 * sigma + 1e-6 * expect), (i, j, k, l)
                    assert np.all(np.abs(L[l, k] - expect) <= 0.05 * expect)
                    checked += 1
    assert checked >= 0.3 * g.n_u * g.n_v * cfg.sensor.n_s * cfg.sensor.n_t


def test_tent_model_interpolates_bilinear_radiance_exactly():
    """A shift-invariant model with the tent basis and coefficients = samples at the centres
    reconstructs L̂ = Σ L_ijkl φ_ij χ_kl: a radiance bilinear in (u, v) times any function of
    the M cell is reproduced to round-off between the outermost centres."""
    grid = Grid.centred(4, 3, 0.01, centre=(0.002, -0.001))
    px = PixelMapping.fixed(grid, 5, 6, 0.004)
    geo = TwoPlaneGeometry(0.01, 0.2, grid, px)

    def f(u, v):
        return 2.0 + 30.0 * u - 50.0 * v + 4000.0 * u * v

    rng = np.random.default_rng(5)
    cell = rng.uniform(0.5, 2.0, (px.n_t, px.n_s))
    c = grid.centres()                                 # (n_u, n_v, 2)
    coeff = f(c[..., 0], c[..., 1])[:, :, None, None, None] * cell[None, None, :, :, None]
    model = LightFieldModel(geo, "tent", coeff, "shift_invariant", ("Y",))
    u = rng.uniform(grid.u0, grid.u0 + (grid.n_u - 1) * grid.h_u, 500)
    v = rng.uniform(grid.v0, grid.v0 + (grid.n_v - 1) * grid.h_v, 500)
    k = rng.integers(0, px.n_s, 500)
    l = rng.integers(0, px.n_t, 500)
    s = px.origins[0, 0, 0] + (k + rng.uniform(0.05, 0.95, 500)) * px.pitch_s
    t = px.origins[0, 0, 1] + (l + rng.uniform(0.05, 0.95, 500)) * px.pitch_t
    got = model.radiance_uvst(u, v, s, t)[:, 0]
    want = f(u, v) * cell[l, k]
    # float64 round-off of a sum of four products of magnitude ≤ 10
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("over, key", [
    ({"aperture": 0.0}, "filter.aperture"),
    ({"aperture": -0.1}, "filter.aperture"),
    ({"aperture": 1.5}, "filter.aperture"),
    ({"split": True}, "filter.split"),
    ({"basis": "bell"}, "filter.basis"),
])
def test_bad_pinhole_config_is_refused_in_one_line(over, key):
    with pytest.raises(ConfigError) as e:
        pinhole_config({"filter": over})
    msg = str(e.value)
    assert "\n" not in msg and "pinhole.toml" in msg and key in msg, msg


def test_aperture_without_pinhole_is_refused():
    data = copy.deepcopy(DISK_PINHOLE)
    data["filter"] = {"basis": "bell", "split": True, "aperture": 0.1}
    with pytest.raises(ConfigError, match="filter.aperture: only a pinhole"):
        parse_config(data, "pinhole.toml")


def test_pinhole_refuses_normalised_model(tmp_path):
    simulate(pinhole_config({"sensor": {"n_s": 4, "n_t": 4, "pitch": 0.012}}), tmp_path / "ds")
    with pytest.raises(ConfigError, match="normalised needs the printed dual basis"):
        process_dataset(tmp_path / "ds", tmp_path / "m.exr", model_kind="normalised")
