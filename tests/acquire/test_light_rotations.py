"""Light tracing with rotated copies (simulation.rotations) and every image binned at once
(:class:`~nearfield.acquire.lightbin.PositionBinner`), and the light-traced truth planes.

The reflector flashlight is invariant under rotations by 2π/mesh_segments about its axis, so
a traced ray rotated so is an equally likely ray: with the copies the images must estimate
what the rays alone estimate, and the spread of the 16 batches must give each pixel's error
although copies of one ray land in neighbouring pixels (correlated). The one-pass binner
must reproduce the image-by-image binner's sums; the batches must resume from a checkpoint
with the same bytes, on any thread count."""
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
LIGHT = ['simulation.estimator="light"']


def _acq(*sets):
    from nearfield.acquire.simulate import Acquisition
    return Acquisition(load_config(CI, LIGHT + list(sets)))


@pytest.fixture(scope="module")
def rotated_pair():
    """Two rotated runs of 2^17 rays × 128 (independent seeds) and one of 2^21 rays alone."""
    a = _acq("simulation.rays=131072", "simulation.rotations=128", "simulation.seed=11")
    b = _acq("simulation.rays=131072", "simulation.rotations=128", "simulation.seed=12")
    plain = _acq("simulation.rays=2097152", "simulation.seed=13")
    return a, b, plain


def _images(acq):
    g = acq.cfg.grid
    return [(i, j, s) for i in range(g.n_u) for j in range(g.n_v) for s in acq.signs]


def test_one_pass_binner_sums_what_each_image_sums():
    """Rotations = 1 through the one-pass binner (two batches of the same rays) against
    :meth:`RayTracer.irradiance_signs` image by image: the same means to float64 round-off
    (different summation order only), every image and sign of the ci preset."""
    acq = _acq("simulation.rays=262144")
    tracer = acq.light_rays()
    z_s, rec0 = acq.cfg.setup.z_s, acq.sensor_receiver(0, 0)
    u, v, s, t, _, phi = tracer._crossings(z_s, rec0.z)
    binner = acq.position_binner()
    half = len(u) // 2
    for sl in (slice(0, half), slice(half, None)):
        binner.add(u[sl], v[sl], s[sl], t[sl], 2.0 * phi.T[sl])     # each half a whole estimate
        binner.end_batch()
    g = acq.cfg.grid
    for i in range(g.n_u):
        for j in range(g.n_v):
            rec = acq.sensor_receiver(i, j)
            ref = tracer.irradiance_signs(rec, [acq.transmittance(i, j, sg) for sg in acq.signs], z_s)
            for sg, r in zip(acq.signs, ref):
                got = binner.image(i, j, sg).mean
                assert np.abs(got - r.mean).max() <= 1e-12 * max(np.abs(r.mean).max(), 1e-300), (i, j, sg)


def _z2(x, y):
    """z² of every pixel at ≥ 5 % of its image's peak (green channel), all images: the
    difference of two runs over their joint standard error."""
    out = []
    for img in _images(x):
        rec = x.sensor_receiver(*img[:2])
        ex = x.image_irradiance(rec, x.transmittance(*img), 0, img)
        ey = y.image_irradiance(rec, y.transmittance(*img), 0, img)
        m = 0.5 * (ex.mean[:, 1] + ey.mean[:, 1])
        lit = m >= 0.05 * m.max()
        var = ex.stderr[lit, 1] ** 2 + ey.stderr[lit, 1] ** 2
        out.append((ex.mean[lit, 1] - ey.mean[lit, 1]) ** 2 / var)
    return np.concatenate(out)


#: The median of z² over n ≈ 800 pixels: χ²₁'s is 0.455 (F(1, 15)'s, with a 16-batch error
#: bar, 0.47); its sampling error 1/(2 f(0.455) √n) ≈ 0.04, so [0.34, 0.60] is ±3σ, and an
#: error bar 20 % off moves it by ×1.44 out of it. The median, not the mean: a pixel's
#: difference and its batch spread grow together when one bright ray falls in it, which
#: pulls the mean of their ratio below 1 for unbiased runs with right error bars.
Z2_MEDIAN = (0.34, 0.60)


def test_rotated_copies_estimate_the_rays_images(rotated_pair):
    """The rotated run against 16× more rays alone (Poisson error bars): the median z² of an
    unbiased pair with right error bars (:data:`Z2_MEDIAN`), over the ≈ 800 lit pixels of
    the ci preset's 50 images."""
    a, _, plain = rotated_pair
    z2 = _z2(a, plain)
    assert len(z2) > 500
    assert Z2_MEDIAN[0] < np.median(z2) < Z2_MEDIAN[1], np.median(z2)


def test_batch_spread_is_the_rotated_runs_error(rotated_pair):
    """Two independent rotated runs differ pixel by pixel as their batch errors say
    (:data:`Z2_MEDIAN`). Copies of one ray share pixels near the axis, so the rays' Poisson
    error √ΣΦ²t² would understate it; the batch spread must not."""
    a, b, _ = rotated_pair
    z2 = _z2(a, b)
    assert Z2_MEDIAN[0] < np.median(z2) < Z2_MEDIAN[1], np.median(z2)


def test_rotations_pay_for_themselves(rotated_pair):
    """128 copies of 2^17 rays give less noise than 2^21 rays alone (16×), on the RMS over
    images: the copies are worth more than 16 rays each on the ci sensor's 8 mm pixels."""
    a, _, plain = rotated_pair
    rms = []
    for acq in (a, plain):
        e = [acq.image_irradiance(acq.sensor_receiver(*img[:2]), acq.transmittance(*img), 0, img).relative_noise()
             for img in _images(acq)]
        rms.append(math.sqrt(np.mean(np.square(e))))
    assert rms[0] < rms[1]


def test_flashlight_mesh_is_invariant_under_its_rotations():
    """The symmetry the copies rely on: rotating the reflector mesh by 2π/mesh_segments maps
    its vertices onto its vertices and its faces onto its faces."""
    from nearfield.acquire.flashlight import FlashlightParams, reflector_mesh
    params = FlashlightParams(mesh_segments=16, mesh_rings=4)
    verts, faces = reflector_mesh(params)
    c, s = math.cos(2 * math.pi / 16), math.sin(2 * math.pi / 16)
    rot = verts @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    # vertex k ↦ its rotated image: the nearest vertex, within round-off
    d = np.linalg.norm(rot[:, None, :] - verts[None, :, :], axis=2)
    image = d.argmin(axis=1)
    assert d.min(axis=1).max() < 1e-12
    mapped = {tuple(sorted(f)) for f in image[faces]}
    assert mapped == {tuple(sorted(f)) for f in faces}
    src = load_config(CI).source
    assert src.rotation_order() == src.params.mesh_segments


def resumed_after_stop(make, stop_at: int, tmp_path, monkeypatch):
    """The binner of a run (``make()``: an Acquisition) interrupted when batch ``stop_at``
    was due, then resumed from its checkpoint by a fresh Acquisition."""
    from nearfield.acquire.simulate import Acquisition
    stopped = make()
    stopped.checkpoint = tmp_path / "batches.npz"
    batches = Acquisition.light_batches

    def interrupted(self, key, first=0, stop=None):
        for b, rays in batches(self, key, first, stop):
            if b == stop_at:
                raise KeyboardInterrupt
            yield b, rays
    monkeypatch.setattr(Acquisition, "light_batches", interrupted)
    with pytest.raises(KeyboardInterrupt):
        stopped.binned_images()
    monkeypatch.setattr(Acquisition, "light_batches", batches)
    resumed = make()
    resumed.checkpoint = tmp_path / "batches.npz"
    return resumed.binned_images()


def test_checkpoint_resumes_with_the_same_bytes(tmp_path, monkeypatch):
    """A run stopped after 5 of the 16 batches and resumed from its checkpoint gives the sums
    of a run that never stopped, bit for bit; so does one on a single thread."""
    import numba

    sets = ["simulation.rays=32768", "simulation.rotations=32"]
    whole = _acq(*sets).binned_images()
    got = resumed_after_stop(lambda: _acq(*sets), 5, tmp_path, monkeypatch)
    assert got.batches == 16
    assert np.array_equal(got.s1, whole.s1) and np.array_equal(got.s2, whole.s2)

    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        one = _acq(*sets).binned_images()
    finally:
        numba.set_num_threads(threads)
    assert np.array_equal(one.s1, whole.s1) and np.array_equal(one.s2, whole.s2)


def test_light_truth_estimates_the_direct_cell_means():
    """The light-traced truth (cell means, 2^18 rays × 128) against the direct estimator's
    cell means (jittered points over each cell, 1024 samples) on the ci preset's first truth
    plane: per-cell z over the cells at ≥ 5 % of the peak, mean z² < 2 (the direct
    estimator's per-sample error bars overstate a stratified estimate's), summed z within 4σ."""
    from nearfield.acquire.estimator import CellGrid
    from nearfield.acquire.simulate import _truth_grid
    from nearfield.acquire.transmittance import FilterTransmittance
    acq = _acq("simulation.rays=262144", "simulation.rotations=128", 'simulation.truth_estimator="light"')
    g0 = _truth_grid(acq, 0)
    est = acq.light_truth([g0])[0]
    cells = CellGrid(g0.origin, g0.pitch, g0.shape, g0.z, jitter=True)
    ref = acq.irradiance(cells, FilterTransmittance.open(), 7, 1024, noise=0.0)
    m = ref.mean[:, 1]
    lit = m >= 0.05 * m.max()
    z = (est.mean[lit, 1] - m[lit]) / np.sqrt(est.stderr[lit, 1] ** 2 + ref.stderr[lit, 1] ** 2)
    assert lit.sum() >= 10
    assert np.mean(z * z) < 2.0
    assert abs(z.sum()) / math.sqrt(lit.sum()) < 4.0


@pytest.mark.parametrize("sets, message", [
    (["simulation.rotations=2"], "simulation.rotations: must be 1 unless simulation.estimator"),
    (LIGHT + ["simulation.rotations=3"], "invariant under rotations by 360°/128 only"),
    (LIGHT + ["simulation.rotations=4", "simulation.rays=1000"], "simulation.rays: must be a multiple of 16"),
    (LIGHT + ["simulation.rotations=4", "effects.print_model=true"], "needs the separable dual filter"),
    (LIGHT + ["simulation.rotations=4", "sensor.pitch=0.003"], "a whole number of sensor pitches"),
])
def test_rotation_options_are_refused_in_one_line(sets, message):
    from nearfield.acquire.simulate import Acquisition
    with pytest.raises(ConfigError) as e:
        cfg = load_config(CI, sets)
        acq = Acquisition(cfg)
        acq.position_binner()
    assert message in str(e.value) and "\n" not in str(e.value)


def test_light_truth_needs_a_traced_source():
    from nearfield.acquire.planner import make_plan
    cfg = load_config(CONFIGS / "lambertian_disk_A.ci.toml", ['simulation.truth_estimator="light"'])
    with pytest.raises(ConfigError, match="truth_estimator = \"light\" traces rays"):
        make_plan(cfg)


def test_rotations_stay_out_of_other_estimators_configs():
    d = load_config(CI).to_dict()["simulation"]
    assert "rotations" not in d and "truth_estimator" not in d and "rays" not in d
    d = load_config(CI, LIGHT + ["simulation.rotations=4"]).to_dict()["simulation"]
    assert d["rotations"] == 4 and "truth_estimator" not in d


def test_plane_sums_bin_every_rotated_copy():
    """The truth planes' binning against numpy on the explicit copies (each rotated ray's
    cell by np.floor, its flux/rotations added by bincount): equal to round-off, and the
    same bytes on one thread as on all."""
    import numba

    from nearfield.acquire.lightbin import plane_sums, rotation_angles
    rng = np.random.default_rng(4)
    n, rot = 5000, 16
    s, t = rng.normal(0.0, 0.01, n), rng.normal(0.0, 0.01, n)
    flux = rng.random((n, 3))
    origin, pitch, shape = (-0.02, -0.015), (0.001, 0.0015), (40, 20)
    got = plane_sums(s, t, flux, origin, pitch, shape, rot)
    c, sn = rotation_angles(rot)
    x, y = (c[None, :] * s[:, None] - sn[None, :] * t[:, None]), (sn[None, :] * s[:, None] + c[None, :] * t[:, None])
    k, l = np.floor((x - origin[0]) / pitch[0]), np.floor((y - origin[1]) / pitch[1])
    ok = (k >= 0) & (k < shape[0]) & (l >= 0) & (l < shape[1])
    cell = (l * shape[0] + k)[ok].astype(np.int64)
    for ch in range(3):
        w = np.repeat(flux[:, ch:ch + 1] / rot, rot, axis=1)[ok]
        np.testing.assert_allclose(got[:, ch], np.bincount(cell, w, minlength=shape[0] * shape[1]), rtol=1e-12,
                                   atol=1e-15)
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        assert np.array_equal(plane_sums(s, t, flux, origin, pitch, shape, rot), got)
    finally:
        numba.set_num_threads(threads)
