"""simulation.estimator = "light": rays traced forward from the reflector flashlight's
emitter (importance transport), binned through each image's filter onto its pixels.

It must estimate what the direct estimator estimates (the same irradiance behind the same
filter): per-pixel z-scores of the difference, with both estimators' own error bars, are
those of an unbiased pair, and the power each image receives agrees within 4σ. The rays
carry the power the backward tracer measures leaving the exit disk. The same seed gives
the same rays; the config refuses what the estimator cannot do, in one line."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import nearfield  # noqa: F401  (configures libLLVM before Dr.Jit loads)
from nearfield.acquire.config import load_config
from nearfield.errors import ConfigError

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
CI = CONFIGS / "flashlight_A.ci.toml"
LIGHT = ['simulation.estimator="light"', "simulation.rays=4194304"]


@pytest.fixture(scope="module")
def acquisitions():
    from nearfield.acquire.simulate import Acquisition
    light = Acquisition(load_config(CI, LIGHT))
    direct = Acquisition(load_config(CI, ["simulation.spp=256", 'simulation.window="rect"']))
    return light, direct


@pytest.mark.parametrize("image", [(2, 2, "positive"), (2, 2, "negative"), (0, 1, "positive"), (4, 3, "negative")])
def test_light_tracing_estimates_the_direct_irradiance(acquisitions, image):
    """Centre and edge filters, both signs, the ci preset's 32² sensor, green channel: over
    the pixels at ≥ 5 % of the image's peak, mean z² of an unbiased pair is ≈ 1 (the direct
    estimator's per-sample error bars overstate a stratified round's, so lower; < 3 leaves
    room for the 12–32 pixels' own spread), the summed z within 4σ; the images' powers
    agree within 4 of their joint standard errors; light tracing's error is the smaller
    (4 M rays)."""
    light, direct = acquisitions
    i, j, sign = image
    t, rec = light.transmittance(i, j, sign), light.sensor_receiver(i, j)
    a = light.image_irradiance(rec, t, 0)
    b = direct.irradiance(rec, t, 5, noise=0.0)
    # one channel: a ray's (or a path's) three channels share its geometry, so their errors
    # are correlated and a sum over channels would need their covariance
    g = 1
    m = b.mean[:, g]
    lit = m > 0.05 * m.max()
    assert lit.sum() >= 10
    var = a.stderr[:, g] ** 2 + b.stderr[:, g] ** 2
    z = (a.mean[:, g] - m)[lit] / np.sqrt(var[lit])
    assert np.mean(z * z) < 3.0
    assert abs(z.sum()) / math.sqrt(lit.sum()) < 4.0
    assert abs(a.mean[:, g].sum() - m.sum()) < 4.0 * math.sqrt(var.sum())
    assert a.relative_noise() < b.relative_noise()
    assert np.all(a.mean >= 0)


def test_exit_rays_carry_the_power_leaving_the_source(acquisitions):
    """Σ of the exit rays' flux against the backward tracer's estimate of the power through
    the exit disk (π·A·mean L over cosine-distributed directions): equal within 4σ of both."""
    light, _ = acquisitions
    tracer = light.kernel.tracer
    o, d, flux = tracer.exit_rays(1 << 20, 3)
    power, err = tracer.emitted_power_estimate(1 << 21, 4)      # ±0.5 %
    # the rays' own error: √(Σ Φ²·n − (ΣΦ)²)/… of n one-ray estimates of the power
    n = 1 << 20
    per_ray = np.zeros((n, 3))
    per_ray[:len(flux)] = flux * n
    ray_err = per_ray.std(axis=0, ddof=1) / math.sqrt(n)
    np.testing.assert_array_less(np.abs(flux.sum(axis=0) - power), 4 * np.hypot(err, ray_err))
    centre, radius, z = tracer.exit_aperture
    assert np.all(np.abs(o[:, 2] - z) <= 1e-5) and np.all(np.hypot(o[:, 0], o[:, 1]) <= radius + 1e-5)
    assert np.all(d[:, 2] > 0) and np.allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-6)


def test_same_seed_same_rays(acquisitions):
    light, _ = acquisitions
    tracer = light.kernel.tracer
    a, b, c = (tracer.exit_rays(1 << 16, s, max_lanes=1 << 14) for s in (7, 7, 8))
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0][:100], c[0][:100])


@pytest.mark.parametrize("sets,key", [
    (['simulation.estimator="light"', "simulation.noise=0.01", "simulation.rays=1000"], "simulation.rays: must be a multiple of 16"),
    (['simulation.estimator="light"', "simulation.noise=0.01", "simulation.max_rays=1024"], "simulation.max_rays: must be ≥"),
    (['simulation.estimator="light"', "simulation.rays=0"], "simulation.rays"),
])
def test_bad_light_settings_are_one_line(sets, key):
    with pytest.raises(ConfigError, match=key) as e:
        load_config(CI, sets)
    assert "\n" not in str(e.value)


def test_light_needs_a_traced_source():
    from nearfield.acquire.planner import make_plan
    cfg = load_config(CONFIGS / "lambertian_disk_A.ci.toml", ['simulation.estimator="light"'])
    with pytest.raises(ConfigError, match='simulation.estimator = "light".*lambertian_disk'):
        make_plan(cfg)


def test_ray_count_is_in_the_resolved_config_only_for_light():
    """simulation.rays means nothing to the other estimators: it stays out of their resolved
    configs, so the datasets and study points made before it keep their configs and keys."""
    assert "rays" not in load_config(CI).to_dict()["simulation"]
    assert load_config(CI, LIGHT).to_dict()["simulation"]["rays"] == 4194304


def test_both_parts_binned_together_are_the_parts_binned_alone(acquisitions):
    """Where rays are binned, a position's two parts are binned from one selection of rays
    and one dual product (and the second kept for its own call): the same arrays, bit for
    bit, as each part binned alone, in either order; parts of different positions fall
    back to one by one."""
    light, _ = acquisitions
    rec = light.sensor_receiver(1, 3)
    tp, tn = light.transmittance(1, 3, "positive"), light.transmittance(1, 3, "negative")
    alone = [light.image_irradiance(rec, t, 0) for t in (tp, tn)]
    for first, second, (a, b) in (("positive", "negative", (0, 1)), ("negative", "positive", (1, 0))):
        t_first = tp if first == "positive" else tn
        t_second = tn if first == "positive" else tp
        got_first = light.image_irradiance(rec, t_first, 0, (1, 3, first))
        got_second = light.image_irradiance(rec, t_second, 0, (1, 3, second))
        for got, ref in ((got_first, alone[a]), (got_second, alone[b])):
            np.testing.assert_array_equal(got.mean, ref.mean)
            np.testing.assert_array_equal(got.stderr, ref.stderr)
            assert got.samples == ref.samples
    tracer = light.light_rays()
    mixed = [tp, light.transmittance(2, 3, "negative")]
    for got, t in zip(tracer.irradiance_signs(rec, mixed, light.cfg.setup.z_s), mixed):
        np.testing.assert_array_equal(got.mean, tracer.irradiance(rec, t, light.cfg.setup.z_s).mean)


def test_light_pilot_predicts_the_images_noise(acquisitions):
    """--explain's light pilot with simulation.rays = its own ray count traces the run's very
    rays (the same seed), so its noise for each probe image is that image's, exactly, and
    the rays it asks for 1 % follow as N·(ε/1 %)²; the predicted time is positive."""
    from nearfield.acquire.planner import PILOT_RAYS, make_plan, predict_light
    light, _ = acquisitions
    cfg = load_config(CI, ['simulation.estimator="light"', f"simulation.rays={PILOT_RAYS}"])
    pred = predict_light(cfg, make_plan(cfg))
    assert pred is not None and pred["seconds"] > 0 and len(pred["probes"]) == 2
    for p in pred["probes"]:
        i, j, sign = p["image"]
        est = light.image_irradiance(light.sensor_receiver(i, j), light.transmittance(i, j, sign), 0)
        assert p["noise"] == pytest.approx(est.relative_noise(), rel=1e-12)
        assert p["rays_for_1pct"] == pytest.approx(PILOT_RAYS * (p["noise"] / 0.01) ** 2, rel=1e-12)
    assert predict_light(load_config(CI), make_plan(load_config(CI))) is None


def test_explain_points_a_traced_source_to_light_tracing():
    from nearfield.acquire.planner import explain, make_plan
    cfg = load_config(CI)
    text = explain(cfg, make_plan(cfg))
    assert 'light tracing: this traced source can be light-traced' in text
    assert "simulation.rotations=128" in text
    disk = load_config(CONFIGS / "lambertian_disk_A.ci.toml")
    assert "light tracing:" not in explain(disk, make_plan(disk))
