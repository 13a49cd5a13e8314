"""Setup B brute-force reference (Mitsuba volpath) against the planned estimate (direct
estimator over the camera pixels' footprints + exact projection L = ρE/π).

Monte Carlo comparisons (DESIGN §10), fixed seeds. Over the lit pixels (planned signal ≥ 5 %
of its maximum; the channel mean of each pixel) let P be the planned image with standard
errors σ_P (the estimator's per-cell estimate; exact with the independent sampler used here) and
V = (V₁ + V₂)/2 the mean of two volpath renders with independent seeds, whose relative
variance is estimated as s_V² = mean(((V₁ − V₂)/P)²)/4. The two estimates are independent,
so with s_P² = mean((σ_P/P)²):

* the mean squared relative difference D² = mean(((V − P)/P)²) has expectation
  s_V² + s_P²; over N ≈ 10²–10³ pixels it concentrates within ≈ √(2/N) ≲ 15 % of that,
  and we allow a factor 1.5 (also covering the noise of the two-seed estimate of s_V²);
* the mean relative difference b = mean((V − P)/P) has standard deviation
  √((s_V² + s_P²)/N); we allow 4 of them.

A 10 % error in the albedo, a filter shifted by h/4, or a flipped image (a projected
slide) each break at least one of the two by a wide margin (tested).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

import nearfield  # noqa: F401  (configures libLLVM before Dr.Jit loads)
from nearfield.acquire import volpath as vp
from nearfield.acquire.ies import read_ies
from nearfield.acquire.sources import Goniometric, LambertianDisk, LEDCluster, SlideProjector
from nearfield.acquire.transmittance import FilterTransmittance
from nearfield.camera import CameraModel
from nearfield.dual import shift_invariant_dual
from nearfield.errors import ConfigError
from nearfield.filters import split_filter

H = 0.01                      # grid spacing on S [m]
Z_S, Z_M = 0.02, 0.3          # plate and screen [m]
ALBEDO = 0.7
PLATE = 0.1                   # plate half size [m]; the bell dual's print spans ±5h
SCREEN = ((-1.5, 1.5), (-1.5, 1.5))
CENTRE = (0.004, -0.003)      # filter position off the axis: a mirrored mask would show
PIXEL = 1 / 32                # print pixel [h]
DISK = LambertianDisk(radius=0.02)
# off-axis camera between the plate and the screen, wide enough to take in the lit spot
CAMERA = CameraModel.from_fov(48, 36, 100.0, position=(0.05, 0.03, 0.04), look_at=(0.0, 0.0, Z_M),
                              up=(0.0, 1.0, 0.0))
NARROW = CameraModel.from_fov(32, 24, 50.0, position=(0.05, 0.03, 0.04), look_at=(0.0, 0.0, Z_M),
                              up=(0.0, 1.0, 0.0))



@pytest.fixture(scope="module")
def split():
    return split_filter(shift_invariant_dual("bell"))


def printed(split, sign="positive", centre=CENTRE):
    return FilterTransmittance.for_position(split, sign, centre, (H, H), print_pixel=PIXEL)


def scene_for(mi, source, t, camera=CAMERA, **kw):
    kw = {"z_s": Z_S, "plate_half_size": PLATE, "z_m": Z_M, "screen_extent": SCREEN,
          "albedo": ALBEDO, "camera": camera, "spp": 16, **kw}
    return vp.setup_b_scene(mi, source, t, **kw)


def planned(mi, source, t, camera=CAMERA, spp=256, seed=3, albedo=ALBEDO, sampler="independent"):
    # independent samples: the estimator's standard errors are then exact, not conservative
    return vp.planned_setup_b(mi, source, t, z_s=Z_S, z_m=Z_M, albedo=albedo, camera=camera,
                              spp=spp, seed=seed, sampler=sampler, with_stderr=True)


def volpath_pair(mi, scene, spp):
    return vp.render_setup_b(mi, scene, spp, 11), vp.render_setup_b(mi, scene, spp, 12)


@dataclass(frozen=True)
class Comparison:
    n: int          # lit pixels
    sv2: float      # relative variance of the mean volpath image (two seeds)
    sp2: float      # relative variance of the planned image
    d2: float       # mean squared relative difference
    bias: float     # mean relative difference

    @property
    def noise2(self) -> float:
        return self.sv2 + self.sp2

    @property
    def spread_ok(self) -> bool:
        return self.d2 <= 1.5 * self.noise2

    @property
    def bias_ok(self) -> bool:
        return abs(self.bias) <= 4.0 * math.sqrt(self.noise2 / self.n)

    @property
    def agrees(self) -> bool:
        return self.spread_ok and self.bias_ok

    def __str__(self):
        return (f"N={self.n} s_V={math.sqrt(self.sv2):.4f} s_P={math.sqrt(self.sp2):.4f} "
                f"D={math.sqrt(self.d2):.4f} (bound {math.sqrt(1.5 * self.noise2):.4f}) "
                f"bias={self.bias:+.4f} (bound {4 * math.sqrt(self.noise2 / self.n):.4f})")


def compare(v1, v2, p, sp) -> Comparison:
    pm, sm = p.mean(-1), sp.mean(-1)
    lit = pm >= 0.05 * pm.max()
    a, b, pm, sm = v1.mean(-1)[lit], v2.mean(-1)[lit], pm[lit], sm[lit]
    v = 0.5 * (a + b)
    rel = (v - pm) / pm
    return Comparison(int(lit.sum()), float(np.mean(((a - b) / pm) ** 2) / 4),
                      float(np.mean((sm / pm) ** 2)), float(np.mean(rel ** 2)), float(np.mean(rel)))


# --------------------------------------------------------------------------------------
# the pieces: camera, plate, emitter
# --------------------------------------------------------------------------------------

def test_mitsuba_camera_casts_the_camera_model_rays(mi):
    """Pose, intrinsics (off-centre principal point, non-square image) and orientation:
    the Mitsuba sensor's ray through film position ((c + ½)/W, (r + ½)/H) is the
    CameraModel's ray through pixel (u, v) = (c, r), and likewise at pixel corners."""
    cam = CameraModel(40, 30, 33.0, 33.0, 17.2, 16.1, position=(0.06, -0.02, 0.05),
                      look_at=(0.01, 0.02, Z_M), up=(0.2, 1.0, 0.1))
    scene = scene_for(mi, DISK, FilterTransmittance.open(), camera=cam)
    sensor = scene.sensors()[0]
    v, u = np.mgrid[0:cam.height + 1:3, 0:cam.width + 1:3].astype(np.float64)
    for off in (0.0, -0.5):            # pixel centres and pixel corners
        px = np.stack([u.ravel() + off, v.ravel() + off], axis=-1)
        _, d = cam.pixel_rays(px)
        film = mi.Point2f(((px[:, 0] + 0.5) / cam.width).astype(np.float32),
                          ((px[:, 1] + 0.5) / cam.height).astype(np.float32))
        ray, _ = sensor.sample_ray(0.0, 0.5, film, mi.Point2f(0.5, 0.5))
        np.testing.assert_allclose(np.array(ray.d).T, d, atol=2e-6)
        np.testing.assert_allclose(np.array(ray.o).T, np.tile(cam.position, (len(px), 1)), atol=2e-4)
    # a world point lands on the pixel CameraModel.project says
    p = np.array([[0.03, 0.05, Z_M]])
    uv = cam.project(p)[0]
    film = mi.Point2f(float((uv[0] + 0.5) / cam.width), float((uv[1] + 0.5) / cam.height))
    ray, _ = sensor.sample_ray(0.0, 0.5, film, mi.Point2f(0.5, 0.5))
    d = np.array(ray.d).ravel()
    o = np.array(ray.o).ravel()
    hit = o + d * (Z_M - o[2]) / d[2]
    np.testing.assert_allclose(hit, p[0], atol=1e-5)


def test_plate_mask_is_the_printed_raster(mi, split):
    """Null transmission of the plate seen by rays = the print raster's transmittance
    (nearest lookup on its own pixel grid, row 0 at the smallest v), opaque elsewhere on
    the plate; rays beyond the plate reach the screen."""
    t = printed(split, "negative")
    scene = scene_for(mi, DISK, t)
    rng = np.random.default_rng(4)
    ny, nx = t.raster.shape
    k = rng.integers(-8, nx + 8, 4000)
    l = rng.integers(-8, ny + 8, 4000)
    jitter = rng.uniform(-0.4, 0.4, (2, 4000))      # stay off pixel edges (float32 rounding)
    u = t.centre[0] + (t.raster_origin[0] + (k + jitter[0]) * t.raster_pixel) * H
    w = t.centre[1] + (t.raster_origin[1] + (l + jitter[1]) * t.raster_pixel) * H
    u = np.concatenate([u, [0.09, -0.095, 0.12, 0.0]])
    w = np.concatenate([w, [-0.09, 0.095, 0.0, -0.13]])
    o = mi.Point3f(u.astype(np.float32), w.astype(np.float32), np.full(len(u), Z_S - 0.005, np.float32))
    ray = mi.Ray3f(o, mi.Vector3f(0.0, 0.0, 1.0))
    si = scene.ray_intersect(ray)
    on_plate = np.abs(np.array(si.t) - 0.005) < 1e-5
    expect_plate = (np.abs(u) < PLATE) & (np.abs(w) < PLATE)
    np.testing.assert_array_equal(on_plate, expect_plate)
    null = np.array(si.bsdf(ray).eval_null_transmission(si))[0]
    np.testing.assert_allclose(null[on_plate], t.value(u, w)[on_plate], atol=1e-6)
    assert np.count_nonzero(null[on_plate] > 0.05) > 100      # the window is really sampled
    np.testing.assert_allclose(np.array(si.t)[~on_plate], Z_M - Z_S + 0.005, rtol=1e-5)


def test_source_emitter_sampling_is_consistent(mi):
    """The Python emitter: sample_direction's pdf = pdf_direction = dist²/(|cos|A), its
    weight = eval_direction/pdf, eval on a ray hit = the kernel's radiance (front only),
    and the estimate ∫ L cos dω of an on-axis point is the disk's exact irradiance."""
    vp.source_emitter_plugin(mi)
    assert vp.source_emitter_plugin(mi) is vp.source_emitter_plugin(mi)
    scene = scene_for(mi, DISK, FilterTransmittance.open())
    em = [e for e in scene.emitters() if "NearfieldSourceEmitter" in str(e)]
    assert len(em) == 1 and em[0].flags() == int(mi.EmitterFlags.Surface)
    em = em[0]
    n = 1 << 16
    rng = np.random.default_rng(1)
    it = mi.Interaction3f()
    d = 0.05
    it.p = mi.Point3f(0.0, 0.0, d)
    sample = mi.Point2f(*rng.random((2, n)).astype(np.float32))
    ds, weight = em.sample_direction(it, sample)
    pdf = np.array(ds.pdf)
    p = np.array(ds.p)
    dist2 = ((p - np.array([[0.0], [0.0], [d]])) ** 2).sum(axis=0)
    cos = d / np.sqrt(dist2)
    np.testing.assert_allclose(pdf, dist2 / (cos * math.pi * DISK.radius ** 2), rtol=1e-4)
    np.testing.assert_allclose(np.array(em.pdf_direction(it, ds)), pdf, rtol=1e-5)
    np.testing.assert_allclose(np.array(weight)[0], np.array(em.eval_direction(it, ds))[0] / pdf, rtol=1e-5)
    r = DISK.radius
    exact = math.pi * r * r / (r * r + d * d)            # coaxial Lambertian disk, L = 1
    est = np.array(weight)[0] * cos                      # cosθ at the receiver (normal −z)
    assert abs(est.mean() - exact) < 4 * est.std() / math.sqrt(n)
    # eval through a ray hit: front face L₀, back face 0
    for z0, dz, want in ((0.1, -1.0, 1.0), (-0.1, 1.0, 0.0)):
        ray = mi.Ray3f(mi.Point3f(0.005, -0.003, z0), mi.Vector3f(0.0, 0.0, dz))
        si = scene.ray_intersect(ray)
        assert np.array(si.t)[0] == pytest.approx(0.1, rel=1e-5)
        np.testing.assert_allclose(np.array(em.eval(si)).ravel(), want, atol=1e-6)


# --------------------------------------------------------------------------------------
# planned = volpath
# --------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def disk_images(mi, split):
    t = printed(split)
    v1, v2 = volpath_pair(mi, scene_for(mi, DISK, t), 1024)
    p, sp = planned(mi, DISK, t, spp=1024)
    return v1, v2, p, sp


def test_planned_equals_volpath_lambertian_disk(disk_images):
    v1, v2, p, sp = disk_images
    assert v1.shape == p.shape == (CAMERA.height, CAMERA.width, 3)
    c = compare(*disk_images)
    assert c.n > 1000, c                 # the lit spot fills most of the frame
    assert c.agrees, c
    assert math.sqrt(c.noise2) < 0.08, c     # and the test has teeth (see below)


def test_comparison_detects_wrong_albedo_and_shifted_filter(mi, split, disk_images):
    v1, v2, p, sp = disk_images
    wrong, swrong = planned(mi, DISK, printed(split), spp=1024, albedo=1.1 * ALBEDO)
    c = compare(v1, v2, wrong, swrong)
    assert not c.bias_ok and not c.spread_ok, c
    shifted, sshift = planned(mi, DISK, printed(split, centre=(CENTRE[0] + H / 4, CENTRE[1])), spp=1024)
    c = compare(v1, v2, shifted, sshift)
    assert not c.agrees, c


def test_planned_equals_volpath_negative_filter(mi, split):
    t = printed(split, "negative")
    c = compare(*volpath_pair(mi, scene_for(mi, DISK, t), 512), *planned(mi, DISK, t, spp=256))
    assert c.agrees, c


def test_planned_equals_volpath_slide_projector(mi, split):
    src = SlideProjector()
    t = printed(split)
    v1, v2 = volpath_pair(mi, scene_for(mi, src, t, camera=NARROW), 512)
    p, sp = planned(mi, src, t, camera=NARROW, spp=256)
    c = compare(v1, v2, p, sp)
    assert c.n > 100, c
    assert c.agrees, c
    # the slide's sharp pattern pins the orientation: flipped images do not match
    for flip in (np.s_[::-1], np.s_[:, ::-1]):
        c = compare(v1[flip], v2[flip], p, sp)
        assert not c.agrees, c


def test_planned_equals_volpath_led_cluster(mi, split):
    """Several patches with tilted normals, cosine-power lobes and flux-weighted
    next-event estimation (sampling_weight = pmf)."""
    src = LEDCluster()
    t = printed(split)
    c = compare(*volpath_pair(mi, scene_for(mi, src, t, camera=NARROW), 256),
                *planned(mi, src, t, camera=NARROW, spp=256))
    assert c.n > 300, c
    assert c.agrees, c


def test_planned_equals_volpath_point_source(mi, split):
    """goniometric: the Python point emitter (delta position) against the estimator's
    closed-form point-source path."""
    path = nearfield.__file__.rsplit("/", 2)[0] + "/configs/ies/downlight_example.ies"
    src = Goniometric(path, (0.0, 0.0, 0.0), 1 / 683, (1.0, 1.0, 1.0), read_ies(path))
    t = printed(split)
    c = compare(*volpath_pair(mi, scene_for(mi, src, t), 64), *planned(mi, src, t, spp=64))
    assert c.n > 100, c
    assert c.agrees, c


def test_stray_light_from_a_grey_plate_adds_light(mi, split, disk_images):
    """plate_albedo > 0: screen → plate → screen bounces (max_depth 6 by default) add a
    few per cent, far beyond the noise; the black plate (default) adds nothing."""
    v1, v2 = volpath_pair(mi, scene_for(mi, DISK, printed(split), plate_albedo=0.5), 1024)
    _, _, p, sp = disk_images
    c = compare(v1, v2, p, sp)
    assert c.bias > 6 * math.sqrt(c.noise2 / c.n), c
    assert 0.005 < c.bias < 0.1, c


def test_particle_tracer_sees_the_source_emitter(mi, split):
    """ptracer: sample_ray (light paths through the mask onto the screen) and
    sample_position / sample_wavelengths (the source seen directly) agree with volpath."""
    t = printed(split)
    scene = scene_for(mi, DISK, t, camera=NARROW, integrator="ptracer", max_depth=3)
    c = compare(*volpath_pair(mi, scene, 1024), *planned(mi, DISK, t, camera=NARROW, spp=256))
    assert c.agrees, c
    look = CameraModel.from_fov(24, 24, 40.0, position=(0.01, 0.005, 0.1), look_at=(0.0, 0.0, 0.0),
                                up=(0.0, 1.0, 0.0))
    sums = {}
    for integ in ("volpath", "ptracer"):
        img = vp.render_setup_b(mi, scene_for(mi, DISK, FilterTransmittance.open(), camera=look,
                                              integrator=integ), 64, 5)
        sums[integ] = img.mean(-1).sum()
    assert sums["volpath"] > 50                     # the disk (L = 1) fills part of the frame
    assert sums["ptracer"] == pytest.approx(sums["volpath"], rel=0.02)


# --------------------------------------------------------------------------------------
# the pitfall and bad inputs
# --------------------------------------------------------------------------------------

def test_path_integrator_is_black_through_the_mask(mi, split, disk_images):
    """DESIGN §11: plain ``path`` blocks shadow rays at the mask, and counts the null
    crossing as a bounce, so at the direct depth the screen is exactly black; more depth
    only brings back the light through BSDF-sampled paths, an order of magnitude noisier
    than volpath's next-event estimation."""
    t = printed(split)
    img = vp.render_setup_b(mi, scene_for(mi, DISK, t, integrator="path"), 256, 1)
    assert img.max() == 0.0
    v1, v2, p, sp = disk_images
    assert v1.max() > 0
    deep = volpath_pair(mi, scene_for(mi, DISK, t, integrator="path", max_depth=6), 256)
    c_path = compare(*deep, p, sp)
    c_vol = compare(v1, v2, p, sp)
    assert c_path.sv2 * 256 > 25 * c_vol.sv2 * 1024, (c_path, c_vol)   # per-sample variance


def test_render_passes_are_deterministic_and_unbiased(mi, split):
    """More samples than ``max_lanes`` → several passes with their own seeds; the same
    seed gives the same image, another seed another one, and the result matches the plan."""
    t = printed(split)
    scene = scene_for(mi, DISK, t, camera=NARROW)
    lanes = NARROW.width * NARROW.height * 100          # 256 spp → passes of 86, 85, 85
    a = vp.render_setup_b(mi, scene, 256, 7, max_lanes=lanes)
    # same seed, same samples (the film's parallel float32 accumulation may differ in order)
    np.testing.assert_allclose(a, vp.render_setup_b(mi, scene, 256, 7, max_lanes=lanes), rtol=1e-5)
    assert not np.allclose(a, vp.render_setup_b(mi, scene, 256, 7), rtol=1e-3)
    c = compare(a, vp.render_setup_b(mi, scene, 256, 8, max_lanes=lanes),
                *planned(mi, DISK, t, camera=NARROW, spp=1024))
    assert c.agrees, c


def test_bad_inputs_raise_config_error(mi, split):
    t = printed(split)
    with pytest.raises(ConfigError, match="signed"):
        scene_for(mi, DISK, printed(split, "signed"))
    with pytest.raises(ConfigError, match="printed"):
        scene_for(mi, DISK, FilterTransmittance.for_position(split, "positive", CENTRE, (H, H)))
    with pytest.raises(ConfigError, match="distortion"):
        scene_for(mi, DISK, t, camera=CameraModel.from_fov(
            48, 36, 100.0, distortion=(0.1, 0.0, 0.0, 0.0), position=(0.05, 0.03, 0.04),
            look_at=(0.0, 0.0, Z_M)))
    with pytest.raises(ConfigError, match="square pixels"):
        scene_for(mi, DISK, t, camera=CameraModel(48, 36, 20.0, 21.0, 23.5, 17.5,
                                                  position=(0.05, 0.03, 0.04), look_at=(0.0, 0.0, Z_M)))
    with pytest.raises(ConfigError, match="beyond the plate"):
        scene_for(mi, DISK, t, plate_half_size=0.03)
    with pytest.raises(ConfigError, match="in front of the screen"):
        scene_for(mi, DISK, t, camera=CameraModel.from_fov(32, 24, 50.0, position=(0.0, 0.0, 0.5),
                                                           look_at=(0.0, 0.0, 0.0)))
    with pytest.raises(ConfigError, match="beyond the plate z_s"):
        scene_for(mi, DISK, t, z_m=0.01)
    with pytest.raises(ConfigError, match="below the plate"):
        scene_for(mi, LambertianDisk(radius=0.02, z=0.03), t)
    with pytest.raises(ConfigError, match="integrator"):
        scene_for(mi, DISK, t, integrator="direct")
    with pytest.raises(ConfigError, match="albedo"):
        scene_for(mi, DISK, t, albedo=1.5)
    with pytest.raises(ConfigError, match="signed"):
        planned(mi, DISK, printed(split, "signed"))
    with pytest.raises(ConfigError, match="spp"):
        vp.render_setup_b(mi, scene_for(mi, DISK, t), 0, 1)


def test_flashlight_merged_scene_matches_planned(mi, split):
    """reflector_flashlight: the flashlight's own objects merged into the scene (built in
    millimetres). volpath reaches the emitter only through BSDF-sampled delta chains (glass,
    mirror) — correct but ~100× noisier per sample — so the particle tracer is the practical
    reference here (its light paths start on the emitter sphere)."""
    from nearfield.acquire.flashlight import FlashlightParams
    from nearfield.acquire.sources import ReflectorFlashlight
    src = ReflectorFlashlight(FlashlightParams(emitter_offset=0.001))
    t = printed(split)
    cam = CameraModel.from_fov(24, 18, 60.0, position=(0.05, 0.03, 0.04), look_at=(0.0, 0.0, Z_M),
                               up=(0.0, 1.0, 0.0))
    scene = scene_for(mi, src, t, camera=cam, integrator="ptracer")
    # the traced radiance is heavy-tailed (rare emitter hits), so per-pixel sample variances
    # understate the planned noise; multijitter's conservative standard errors do not
    c = compare(*volpath_pair(mi, scene, 1024), *planned(mi, src, t, camera=cam, spp=1024,
                                                         sampler="multijitter"))
    assert c.n > 50, c
    assert c.agrees, c


@pytest.mark.slow
def test_planned_equals_volpath_to_a_tenth_of_a_percent(mi, split):
    """No systematic difference at high precision (footprints sampled bilinearly vs the
    camera's projective pixel map, float32 geometry, ray offsets): bias < 0.2 %."""
    t = printed(split)
    c = compare(*volpath_pair(mi, scene_for(mi, DISK, t), 8192), *planned(mi, DISK, t, spp=4096))
    assert c.agrees, c
    assert abs(c.bias) < 0.002, c
