"""The ``ray_file`` source: a ray set light-traced through the virtual rig.

The rays of a uniform Lambertian disk (radius R, radiance L: flux πL·πR², positions uniform
on the disk, directions cosine-distributed, equal flux per ray) are a sample of the analytic
``lambertian_disk`` source, so every image and truth plane of one must agree with the other
within the rays' Poisson noise: per cell or per block, z = (E_rays − E_ref)/σ with σ² the sum
of both estimates' variances, and the mean of z² over n cells is χ²_n/n, of mean 1 and
standard deviation √(2/n); the bounds below are 1 ± 5√(2/n) (≈ 6·10⁻⁷ two-sided). The
reference estimator's stderr is conservative for its stratified samples, which only lowers z².
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math

import numpy as np
import pytest

from nearfield import io
from nearfield.acquire.config import load_config, parse_config
from nearfield.acquire.raysource import pose_matrix, quad_areas, ray_bundle
from nearfield.acquire.simulate import Acquisition, simulate
from nearfield.acquire.sources import RayFile
from nearfield.errors import ConfigError, FormatError
from nearfield.tm25 import RaySet, write_tm25

R_DISK = 0.02
L_DISK = 1.0


def disk_rays(n: int, seed: int = 3, radius: float = R_DISK, radiance: float = L_DISK) -> RaySet:
    rng = np.random.default_rng(seed)
    r, a = radius * np.sqrt(rng.random(n)), 2 * np.pi * rng.random(n)
    pos = np.stack([r * np.cos(a), r * np.sin(a), np.zeros(n)], axis=-1)
    s, b = np.sqrt(rng.random(n)), 2 * np.pi * rng.random(n)          # cosine-weighted
    d = np.stack([s * np.cos(b), s * np.sin(b), np.sqrt(1 - s * s)], axis=-1)
    flux = np.full(n, math.pi * radiance * math.pi * radius ** 2 / n)
    return RaySet(pos, d, flux, None, None, {})


def disk_irradiance(rho, z, radius=R_DISK, radiance=L_DISK):
    """Irradiance of a Lambertian disk on a parallel plane at distance z, radius ρ off axis
    (view factor of a disk to a parallel element): E = (πL/2)(1 − (z² + ρ² − R²)/√((z² + ρ² + R²)² − 4R²ρ²))."""
    a = z * z + rho * rho
    return 0.5 * math.pi * radiance * (1 - (a - radius ** 2) / np.sqrt((a + radius ** 2) ** 2 - 4 * radius ** 2 * rho ** 2))


def chi2_bounds(n: int) -> tuple[float, float]:
    return 1 - 5 * math.sqrt(2 / n), 1 + 5 * math.sqrt(2 / n)


BASE = {"source": {"type": "lambertian_disk", "radius": R_DISK},
        "setup": {"kind": "A", "z_s": 0.005, "d": 0.1},
        "grid": {"n_u": 5, "n_v": 5, "h": 0.012},
        "sensor": {"n_s": 16, "n_t": 16, "pitch": 0.008},
        "simulation": {"spp": 256, "truth_spp": 64},
        "evaluation": {"planes": [0.02, 0.1], "cells": 12}}


@pytest.fixture(scope="module")
def rays():
    return disk_rays(600_000)


def test_setup_a_images_match_the_analytic_disk(rays):
    cfg = parse_config(BASE)
    ref = Acquisition(cfg)
    acq = Acquisition(dataclasses.replace(cfg, source=RayFile.from_rays(rays)))
    for i, j, sign in ((2, 2, "positive"), (2, 2, "negative"), (0, 3, "positive")):
        t = ref.transmittance(i, j, sign)
        a = ref.irradiance(ref.sensor_receiver(i, j), t, 11)
        b = acq.irradiance(acq.sensor_receiver(i, j), t, 0)
        m = a.mean[:, 0]
        keep = m >= 0.05 * m.max()
        z2 = ((b.mean[keep, 0] - m[keep]) ** 2 / (a.stderr[keep, 0] ** 2 + b.stderr[keep, 0] ** 2)).mean()
        assert z2 <= chi2_bounds(int(keep.sum()))[1], (i, j, sign, z2)
        # the total over the image: one number, |z| < 5
        z_sum = (b.mean[:, 0].sum() - m.sum()) / math.sqrt((a.stderr[:, 0] ** 2 + b.stderr[:, 0] ** 2).sum())
        assert abs(z_sum) < 5, (i, j, sign, z_sum)


def test_setup_b_camera_images_match_the_analytic_disk(rays):
    cfg = load_config("configs/lambertian_disk_B.ci.toml", ['source.texture="none"'])
    ref = Acquisition(cfg)
    acq = Acquisition(dataclasses.replace(cfg, source=RayFile.from_rays(rays)))
    rec = ref.camera_receiver()
    area = quad_areas(rec.corners)
    H, W = cfg.camera.model.height, cfg.camera.model.width

    def blocks(x):     # 8×8 camera pixels: enough rays per block for a Gaussian z
        return x.reshape(H // 8, 8, W // 8, 8).sum(axis=(1, 3)).ravel()
    for i, j, sign in ((1, 2, "negative"),):
        t = ref.transmittance(i, j, sign)
        a = ref.irradiance(rec, t, 5, 64)
        b = acq.irradiance(rec, t, 0)
        fa, fb = blocks(a.mean[:, 0] * area), blocks(b.mean[:, 0] * area)
        var = blocks((a.stderr[:, 0] * area) ** 2) + blocks((b.stderr[:, 0] * area) ** 2)
        keep = fa >= 0.05 * fa.max()
        z2 = ((fb[keep] - fa[keep]) ** 2 / var[keep]).mean()
        assert z2 <= chi2_bounds(int(keep.sum()))[1], (i, j, sign, z2)


@pytest.fixture(scope="module")
def ray_file(tmp_path_factory):
    """The disk's rays as a TM-25 file (positions float32 mm) and a config naming it."""
    d = tmp_path_factory.mktemp("rays")
    write_tm25(d / "disk.tm25ray", disk_rays(200_000, seed=5))
    table = json.loads(json.dumps(BASE))
    # 3×3 positions (the filter scales of every position are computed for the manifest)
    table["grid"] = {"n_u": 3, "n_v": 3, "h": 0.02}
    table["sensor"] = {"n_s": 12, "n_t": 12, "pitch": 0.01}
    table["source"] = {"type": "ray_file", "path": "disk.tm25ray", "max_rays": 150_000, "seed": 2}
    return d, table


def _run(d, table, name):
    cfg = parse_config(table, str(d / "config.toml"), d)
    simulate(cfg, d / name)
    return d / name


def _hashes(folder):
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def dataset(ray_file):
    d, table = ray_file
    return _run(d, table, "ds")


def test_truth_binning_matches_the_disk_irradiance_within_poisson_noise(dataset):
    manifest = json.loads((dataset / "dataset.json").read_text())
    truth = manifest["truth"]
    assert truth["radiance"] == "ray set, light-traced"
    rays = truth["rays"]
    assert rays["file_rays"] == 200_000 and rays["used_rays"] == 150_000
    per_ray = rays["forward_flux_W"] / rays["forward_rays"]
    # the subsample keeps the total flux: πL·πR² to the file's float32 rounding
    assert rays["forward_flux_W"] == pytest.approx(math.pi ** 2 * R_DISK ** 2, rel=1e-6)
    g = np.polynomial.legendre.leggauss(4)       # cell means of the closed form, 4×4 Gauss points
    for plane in truth["planes"]:
        assert plane["sampling"] == "cell mean"          # evaluate averages the model over cells
        E = io.read_image(dataset / plane["file"])[..., 0].astype(np.float64)
        (sx, sy), (ps, pt) = plane["origin"], plane["pitch"]
        n_x, n_y = plane["shape"]
        cx = sx + ps * np.arange(n_x)
        cy = sy + pt * np.arange(n_y)
        ref = np.zeros((n_y, n_x))
        for xa, wa in zip(*g):
            for ya, wb in zip(*g):
                X, Y = np.meshgrid(cx + 0.5 * ps * xa, cy + 0.5 * pt * ya)
                ref += 0.25 * wa * wb * disk_irradiance(np.hypot(X, Y), plane["z"])
        # equal-flux rays: a cell's count is Poisson, σ_E = √(E·A·Φ_ray)/A
        area = ps * pt
        sigma = np.sqrt(ref * area * per_ray) / area
        keep = ref >= 0.05 * ref.max()
        z2 = (((E - ref) / sigma)[keep] ** 2).mean()
        lo, hi = chi2_bounds(int(keep.sum()))
        assert lo <= z2 <= hi, (plane["z"], z2)
        assert plane["noise_kind"].startswith("Poisson") and 0 < plane["noise"] < 0.2


def test_same_seed_same_files_another_seed_other_rays(ray_file, dataset):
    d, table = ray_file
    again = _run(d, table, "ds_again")
    assert _hashes(again) == _hashes(dataset)
    assert (dataset / "inputs" / "disk.tm25ray").read_bytes() == (d / "disk.tm25ray").read_bytes()
    other = json.loads(json.dumps(table))
    other["source"]["seed"] = 3
    src2 = parse_config(other, str(d / "config.toml"), d).source
    src1 = parse_config(table, str(d / "config.toml"), d).source
    assert not np.array_equal(src1.bundle.origin, src2.bundle.origin)
    assert src1.bundle.total_flux() == pytest.approx(src2.bundle.total_flux(), rel=1e-12)


def test_resolved_config_reloads_from_the_dataset(dataset):
    cfg = load_config(dataset / "config.toml")
    assert isinstance(cfg.source, RayFile) and cfg.source.path == "inputs/disk.tm25ray"
    assert cfg.source.units == "W" and cfg.source.flux_scale == 1.0 and cfg.source.bundle.kept_rays == 150_000


def test_pose_turns_the_file_axis_onto_z():
    R = pose_matrix((1.0, 0.0, 0.0), 90.0)
    assert np.allclose(R @ [1.0, 0.0, 0.0], [0.0, 0.0, 1.0], atol=1e-15)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-15) and np.linalg.det(R) == pytest.approx(1.0)
    assert np.allclose(pose_matrix((0.0, 0.0, -1.0)) @ [0.0, 0.0, -1.0], [0.0, 0.0, 1.0])
    rays = disk_rays(1000)
    turned = RaySet(rays.position[:, [2, 1, 0]], rays.direction[:, [2, 1, 0]], rays.flux, None, None, {})
    b, unit, scale = ray_bundle(turned, axis=(1.0, 0.0, 0.0), position=(0.0, 0.0, -0.01))
    assert unit == "W" and scale == 1.0 and b.n == 1000
    assert np.allclose(b.origin[:, 2], -0.01) and np.all(b.direction[:, 2] > 0)


def test_luminous_rays_default_to_683_lm_per_watt_and_backward_rays_are_counted():
    rays = disk_rays(1000)
    d = rays.direction.copy()
    d[:100, 2] *= -1
    lum = RaySet(rays.position, d, None, rays.flux * 683.0, None, {})
    b, unit, scale = ray_bundle(lum)
    assert unit == "lm" and scale == pytest.approx(1 / 683)
    assert b.n == 900 and b.backward_rays == 100
    assert b.total_flux() + b.backward_flux == pytest.approx(rays.flux.sum(), rel=1e-12)
    with pytest.raises(ConfigError, match=r"units = 'W'.*no radiant flux column"):
        ray_bundle(lum, units="W")


@pytest.mark.parametrize("edit, match", [
    ({"colour": 1.0}, r"source\.colour: unknown key"),
    ({"path": "missing.tm25ray"}, r"source\.path: ray file .*missing\.tm25ray.* not found"),
    ({"max_rays": -1}, r"source\.max_rays: must be ≥ 0"),
    ({"axis": [0, 0, 0]}, r"source\.axis: must be a non-zero vector"),
    ({"units": "cd"}, r"source\.units: must be one of auto, W, lm"),
    ({"flux_scale": 0}, r"source\.flux_scale: must be > 0"),
])
def test_bad_keys_are_refused_in_one_line(ray_file, edit, match):
    d, table = ray_file
    t = json.loads(json.dumps(table))
    t["source"].update(edit)
    with pytest.raises(ConfigError, match=match) as e:
        parse_config(t, str(d / "config.toml"), d)
    assert "\n" not in str(e.value)


def test_bad_geometry_and_files_are_refused_in_one_line(ray_file, tmp_path):
    d, table = ray_file
    t = json.loads(json.dumps(table))
    t["source"]["position"] = [0.0, 0.0, 0.01]      # the disk now lies beyond S (z_s = 5 mm)
    with pytest.raises(ConfigError, match=r"setup\.z_s = 0\.005 cuts through the source") as e:
        parse_config(t, str(d / "config.toml"), d)
    assert "\n" not in str(e.value)
    (tmp_path / "bad.tm25ray").write_bytes(b"TM25" + bytes(100))
    t = json.loads(json.dumps(table))
    t["source"]["path"] = str(tmp_path / "bad.tm25ray")
    with pytest.raises(FormatError) as e:
        parse_config(t, str(d / "config.toml"), d)
    assert "bad.tm25ray" in str(e.value) and "\n" not in str(e.value)
