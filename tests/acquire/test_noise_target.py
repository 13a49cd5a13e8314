"""The noise target (simulation.noise: rounds merged until the estimated relative error
reaches it) and the deterministic truth planes (closed form, cubature)."""
from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest

from nearfield import io
from nearfield.acquire.config import parse_config
from nearfield.acquire.cubature import cubature_truth, disk_irradiance, polar_irradiance
from nearfield.acquire.estimator import CellGrid, IrradianceEstimate, estimate_to_noise, round_seed
from nearfield.acquire.simulate import Acquisition, simulate
from nearfield.acquire.sources import LambertianDisk, LEDCluster, SlideProjector
from nearfield.acquire.transmittance import FilterTransmittance
from nearfield.errors import ConfigError

DISK_A = {
    "source": {"type": "lambertian_disk", "radius": 0.01, "radiance": [1.0, 0.5, 0.25]},
    "setup": {"kind": "A", "z_s": 0.01, "d": 0.05},
    "grid": {"n_u": 3, "n_v": 3, "h": 0.01},
    "filter": {"basis": "bell", "dual_kind": "shift_invariant", "split": True},
    "sensor": {"n_s": 10, "n_t": 8, "pitch": 0.006},
    "simulation": {"spp": 64, "seed": 3, "noise": 0.03, "window": "rect"},
    "evaluation": {"planes": [0.05], "cells": 9},
}


def config(over=None):
    data = copy.deepcopy(DISK_A)
    for k, v in (over or {}).items():
        data.setdefault(k, {}).update(v)
    return parse_config(data, "test.toml")


def _gaussian_rounds(mu, sigma):
    """estimate(spp, seed): μ plus Gaussian noise of standard deviation σ/√spp per cell,
    drawn from ``seed`` (a stand-in whose true error is known)."""
    calls = []

    def estimate(spp, seed):
        calls.append((spp, seed))
        rng = np.random.default_rng(seed)
        m = mu + sigma / math.sqrt(spp) * rng.standard_normal(mu.shape)
        return IrradianceEstimate(m, np.full(mu.shape, sigma / math.sqrt(spp)), mu.shape[0] * spp, spp)
    return estimate, calls


def test_rounds_reach_the_target_with_an_unbiased_error_estimate():
    mu = np.ones((4000, 3))
    sigma = 0.4                       # one round of 16 spp: 10 % per cell
    est, calls = _gaussian_rounds(mu, sigma)
    out = estimate_to_noise(est, spp=16, seed=7, noise=0.02, max_spp=1 << 14)
    assert out.relative_noise() <= 0.02
    # R rounds of 16: error 0.1/√R; the target needs R ≥ 25, and the prediction from the
    # first two rounds (R·(ε/target)²) lands there in one batch, give or take the estimate's
    # scatter (4000 cells × 3 channels: ~1 % relative)
    assert 25 <= out.rounds <= 27 and out.spp == 16 * out.rounds
    assert [c[1] for c in calls] == [round_seed(7, r) for r in range(out.rounds)]
    true = np.sqrt(np.mean(((out.mean - mu) / mu) ** 2))
    # the spread-of-rounds stderr is unbiased: RMS over 12000 values within ±15 % of the truth
    # (R − 1 ≥ 24 degrees of freedom per value)
    assert abs(out.relative_noise() / true - 1.0) < 0.15
    # the cap: never more than max_spp per cell
    capped = estimate_to_noise(_gaussian_rounds(mu, sigma)[0], spp=16, seed=7, noise=1e-4, max_spp=80)
    assert capped.rounds == 5 and capped.spp == 80
    # noise 0: one round with the image's own seed, exactly what estimate gives
    one, calls = _gaussian_rounds(mu, sigma)
    np.testing.assert_array_equal(estimate_to_noise(one, spp=16, seed=7, noise=0.0, max_spp=64).mean,
                                  one(16, 7).mean)


def test_images_reach_the_noise_target_and_rounds_are_deterministic(tmp_path):
    cfg = config()
    acq = Acquisition(cfg)
    rec, t = acq.sensor_receiver(1, 1), acq.transmittance(1, 1, "positive")
    a = acq.irradiance(rec, t, 11)
    b = acq.irradiance(rec, t, 11)
    assert a.rounds >= 2 and a.relative_noise() <= cfg.simulation.noise
    assert a.mean.tobytes() == b.mean.tobytes() and a.stderr.tobytes() == b.stderr.tobytes()
    res = simulate(cfg, tmp_path / "ds")
    doc = json.loads((tmp_path / "ds" / "dataset.json").read_text())
    files = doc["truth"]["images"]["files"]
    assert doc["truth"]["images"]["noise_target"] == cfg.simulation.noise and len(files) == 18
    assert all(f["noise"] <= cfg.simulation.noise and f["spp"] >= 2 * cfg.simulation.spp for f in files.values())
    assert res.noise["images_mean_relative"] <= cfg.simulation.noise
    # the image file is the merged estimate of those rounds
    name = "images/pos_01_01_positive.exr"
    from nearfield.seeds import image_seed
    est = acq.irradiance(rec, t, image_seed(cfg.simulation.seed, 1, 1, "positive"))
    img = io.read_image(tmp_path / "ds" / name).astype(np.float64)
    px = acq.geometry.pixels
    np.testing.assert_allclose(img, (est.mean * cfg.sensor.exposure).reshape(px.n_t, px.n_s, 3), rtol=1e-6)
    assert files[name]["spp"] == est.spp
    # the truth plane of the untextured disk: its closed form
    plane = doc["truth"]["planes"][0]
    assert plane["method"] == "closed form" and plane["noise"] == 0.0


def test_noise_target_needs_two_rounds_of_spp():
    with pytest.raises(ConfigError, match="simulation.max_spp"):
        config({"simulation": {"noise": 0.01, "spp": 64, "max_spp": 100}})
    with pytest.raises(ConfigError, match="simulation.noise"):
        config({"simulation": {"noise": -0.1}})


def test_disk_closed_form_and_polar_cubature_agree():
    src = LambertianDisk(radius=0.02, z=0.0, radiance=(1.0, 0.5, 0.25))
    r, L = src.radius, np.asarray(src.radiance)
    z = np.array([0.005, 0.02, 0.3])
    on_axis = disk_irradiance(r, 0.0, L, np.stack([0 * z, 0 * z, z], axis=1))
    # on the axis: E = πL·r²/(r² + z²)
    np.testing.assert_allclose(on_axis, math.pi * L * (r * r / (r * r + z * z))[:, None], rtol=1e-13)
    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.uniform(-0.05, 0.05, 200), rng.uniform(-0.05, 0.05, 200),
                           rng.uniform(0.01, 0.2, 200)])
    exact = disk_irradiance(r, 0.0, L, pts)
    # the polar rule on a smooth integrand converges spectrally: order 64 to ~1e-10 of the
    # peak away from the disk's rim (points at z ≥ 1 cm over a 2 cm disk)
    np.testing.assert_allclose(polar_irradiance(src, pts, 64), exact, rtol=0, atol=1e-9 * exact.max())


@pytest.mark.parametrize("source, z", [(SlideProjector(), 0.11), (SlideProjector(), 3.0),
                                       (LEDCluster(), 0.05)])
def test_cubature_truth_agrees_with_monte_carlo_within_its_noise(mi, source, z):
    half = 0.2 if isinstance(source, SlideProjector) else 0.03
    n = 8
    grid = CellGrid((-half, -half), (2 * half / n, 2 * half / n), (n, n), z, jitter=False)
    found = cubature_truth(mi, source, grid.centres().reshape(-1, 3), target=0.003)
    assert found is not None
    E, err, order = found
    assert err <= 0.003
    from nearfield.acquire.estimator import cell_irradiance
    mc = cell_irradiance(mi, source.kernel(mi), grid, FilterTransmittance.open(), 0.02, spp=4096, seed=5)
    # 5 standard errors per cell (80 cells × 3 channels: a false alarm ~1e-4), plus the
    # cubature's own error bound and float32 round-off of the estimator (1e-5 of the peak)
    tol = 5 * mc.stderr + 2 * err * E + 1e-5 * E.max()
    assert np.all(np.abs(mc.mean - E) <= tol)
