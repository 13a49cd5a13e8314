"""acquire.sources: the analytic sources' Dr.Jit radiance against numpy references, the
projector's focus and its slide guide, emission bounds, and the config registry."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import nearfield  # noqa: F401  (configures libLLVM before Dr.Jit loads)
from nearfield import io
from nearfield.acquire.estimator import CellGrid, cell_irradiance
from nearfield.acquire.ies import read_ies
from nearfield.acquire.sources import LED, SOURCES, Goniometric, LambertianDisk, LEDCluster  # noqa: I001
from nearfield.acquire.sources import (
                                       ReflectorFlashlight, SlideProjector, make_source, source_names)
from nearfield.acquire.sources import resolution_chart as slide_pattern
from nearfield.acquire.transmittance import FilterTransmittance
from nearfield.errors import ConfigError
from nearfield.schema import Reader

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
IES = "ies/downlight_example.ies"
F32 = float(np.finfo(np.float32).eps)



def _reader(d, source="src.toml"):
    return Reader(d, source, "source", ConfigError)


def _vec(mi, a, cls="Vector3f"):
    a = np.asarray(a, np.float32)
    return getattr(mi, cls)(*[mi.Float(a[:, k]) for k in range(3)])


def _rgb(x):
    x = np.asarray(x, np.float64)
    return x.T if x.ndim == 2 and x.shape[0] == 3 else x


def _random_rays(rng, n, z, spread, target_half):
    """Rays (o, ω) with o on the plane z, aimed at random points of a region near the axis."""
    o = np.stack([rng.uniform(-spread, spread, n), rng.uniform(-spread, spread, n), np.full(n, z)], 1)
    back = np.stack([rng.uniform(-target_half, target_half, n), rng.uniform(-target_half, target_half, n),
                     np.zeros(n)], 1)
    w = o - back
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    return o, w


def _bilinear(img, u, v):
    """Texture lookup with texel centres at (i + ½)/W, clamped edges, image row 0 at the top
    (written independently of the module's own numpy reference)."""
    H, W = img.shape[:2]
    fx = np.clip(u * W - 0.5, 0, W - 1)
    fy = np.clip((1 - v) * H - 0.5, 0, H - 1)     # row 0 = top = largest v
    x0, y0 = np.floor(fx).astype(int), np.floor(fy).astype(int)
    x1, y1 = np.minimum(x0 + 1, W - 1), np.minimum(y0 + 1, H - 1)
    ax, ay = (fx - x0)[:, None], (fy - y0)[:, None]
    return (img[y0, x0] * (1 - ax) + img[y0, x1] * ax) * (1 - ay) + (img[y1, x0] * (1 - ax) + img[y1, x1] * ax) * ay


# --------------------------------------------------------------------------------------
# slide projector
# --------------------------------------------------------------------------------------

def _projector():
    return SlideProjector(aperture_radius=0.025, focus_distance=2.5, image_width=1.0,
                          radiance=(1.5, 1.0, 0.5), lamp_nonuniformity=0.4)


def test_projector_ray_radiance_equals_numpy(mi):
    src = _projector()
    k = src.kernel(mi)
    rng = np.random.default_rng(1)
    o, w = _random_rays(rng, 20000, 0.9, 0.5, 0.03)          # some rays miss the aperture
    p = o - w * (o[:, 2] / w[:, 2])[:, None]
    ref = src.radiance_np(p, w)
    got = _rgb(k.ray_radiance(_vec(mi, o, "Point3f"), _vec(mi, w)))
    # away from the discontinuities (aperture rim, slide border), where float32 may flip a side
    q = p[:, :2] + w[:, :2] * (src.focus_distance / w[:, 2:3])
    rim = np.abs(np.hypot(p[:, 0], p[:, 1]) / src.aperture_radius - 1) < 1e-4
    border = (np.abs(np.abs(q[:, 0]) - 0.5 * src.image_width) < 1e-4) | \
        (np.abs(np.abs(q[:, 1]) - 0.5 * src.image_height) < 1e-4)
    keep = ~(rim | border)
    assert keep.mean() > 0.99
    hit = np.hypot(p[:, 0], p[:, 1]) < src.aperture_radius
    assert 0.2 < hit.mean() < 0.9 and np.all(ref[~hit] == 0)
    np.testing.assert_allclose(got[keep], ref[keep], rtol=0, atol=2e-5 * ref.max())
    # rays travelling towards the source carry nothing
    back = _rgb(k.ray_radiance(_vec(mi, o, "Point3f"), _vec(mi, -w)))
    assert np.all(back == 0)


def test_projector_numpy_radiance_model():
    """radiance_np = L₀·lamp(p)·T(q) with q on the focus plane, T the slide with row 0 at the top."""
    src = _projector()
    rng = np.random.default_rng(2)
    n = 5000
    r = src.aperture_radius * np.sqrt(rng.random(n)) * 0.999
    phi = rng.uniform(0, 2 * np.pi, n)
    p = np.stack([r * np.cos(phi), r * np.sin(phi), np.zeros(n)], 1)
    qx = rng.uniform(-0.55, 0.55, n) * src.image_width
    qy = rng.uniform(-0.55, 0.55, n) * src.image_height
    w = np.stack([qx - p[:, 0], qy - p[:, 1], np.full(n, src.focus_distance)], 1)
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    T = _bilinear(src.image, qx / src.image_width + 0.5, qy / src.image_height + 0.5)
    inside = (np.abs(qx) <= 0.5 * src.image_width) & (np.abs(qy) <= 0.5 * src.image_height)
    lamp = 1 - src.lamp_nonuniformity * (r / src.aperture_radius) ** 2
    expect = T * np.asarray(src.radiance) * (lamp * inside)[:, None]
    np.testing.assert_allclose(src.radiance_np(p, w), expect, atol=1e-12)


def test_projector_slide_orientation(mi):
    """The embedded test pattern: red high on the left (u < 0), green high at the top (v > 0)."""
    src = SlideProjector()
    k = src.kernel(mi)
    D, W, H = src.focus_distance, src.image_width, src.image_height
    q = np.array([[-0.4 * W, 0.15 * H], [0.4 * W, 0.15 * H], [-0.4 * W, -0.15 * H], [0.4 * W, -0.15 * H]])
    o = np.concatenate([q, np.full((4, 1), D)], 1)
    w = o / np.linalg.norm(o, axis=1, keepdims=True)      # chief rays through the lens centre
    L = _rgb(k.ray_radiance(_vec(mi, o, "Point3f"), _vec(mi, w)))
    red, green = L[:, 0], L[:, 1]
    np.testing.assert_allclose(red, [0.9, 0.35, 0.9, 0.35], atol=1e-6)
    np.testing.assert_allclose(green, [0.85, 0.85, 0.4, 0.4], atol=1e-6)


def test_projector_focus_plane_images_the_slide(mi):
    """At z = D every aperture point sends T(q) to q: E(q) = T(q)·E_disk(q) exactly (point
    irradiance), and the cell-averaged pattern correlates with the slide resampled there."""
    src = SlideProjector()
    k = src.kernel(mi)
    D, W, H, a = src.focus_distance, src.image_width, src.image_height, src.aperture_radius
    ns, nt = 48, 32
    point = CellGrid((-W / 2, -H / 2), (W / ns, H / nt), (ns, nt), D, jitter=False)
    est = cell_irradiance(mi, k, point, FilterTransmittance.open(), 0.02, spp=64, seed=1)
    c = point.centres().reshape(-1, 3)
    T = _bilinear(src.image, c[:, 0] / W + 0.5, c[:, 1] / H + 0.5)
    rho2 = c[:, 0] ** 2 + c[:, 1] ** 2
    e_disk = 0.5 * math.pi * (1 - (D * D + rho2 - a * a) / np.sqrt((D * D + rho2 + a * a) ** 2 - 4 * a * a * rho2))
    ref = T * e_disk[:, None]
    assert np.all(np.abs(est.mean - ref) <= 5 * est.stderr + 1e-5 * ref.max())
    # cell averages vs the slide's mean over each cell (4×4 supersampled)
    cells = CellGrid((-W / 2, -H / 2), (W / ns, H / nt), (ns, nt), D, jitter=True)
    avg = cell_irradiance(mi, k, cells, FilterTransmittance.open(), 0.02, spp=64, seed=2).mean.mean(axis=1)
    off = (np.arange(4) + 0.5) / 4
    S, Tt = np.meshgrid((np.arange(ns)[:, None] + off).ravel() / ns, (np.arange(nt)[:, None] + off).ravel() / nt)
    slide = _bilinear(src.image, S.ravel(), Tt.ravel()).mean(axis=1).reshape(nt, 4, ns, 4).mean(axis=(1, 3))
    assert np.corrcoef(avg, slide.ravel())[0, 1] > 0.95
    # out of focus (z = 0.9 m), the same comparison is visibly worse: the focus matters
    near = CellGrid((-W / 2 * 0.3, -H / 2 * 0.3), (0.3 * W / ns, 0.3 * H / nt), (ns, nt), 0.9, jitter=True)
    blur = cell_irradiance(mi, k, near, FilterTransmittance.open(), 0.02, spp=16, seed=3).mean.mean(axis=1)
    assert np.corrcoef(blur, slide.ravel())[0, 1] < np.corrcoef(avg, slide.ravel())[0, 1] - 0.02


def test_slide_guide_pdf_is_consistent_with_its_samples(mi):
    """∫_aperture pdf_A(p | x) dA equals the fraction of guide samples that land in the
    aperture (the rest are rejected): the guide's pdf is normalised as it samples."""
    src = SlideProjector()
    k = src.kernel(mi)
    guide = k.guide
    x_np = np.array([0.05, -0.03, 0.9])
    n = 200_000
    smp = mi.load_dict({"type": "independent"})
    smp.seed(7, n)
    X = mi.Point3f(*[mi.Float(np.full(n, v, np.float32)) for v in x_np])
    p, ok = guide.sample(X, smp)
    ok = np.asarray(ok, bool)
    P = np.stack([np.asarray(p.x), np.asarray(p.y)], 1)
    assert np.all(np.hypot(P[ok, 0], P[ok, 1]) <= src.aperture_radius * (1 + 1e-6))
    accepted = ok.mean()
    # MC integral of the pdf over the aperture with uniform points
    a = src.aperture_radius
    rng = np.random.default_rng(8)
    r, phi = a * np.sqrt(rng.random(n)), rng.uniform(0, 2 * np.pi, n)
    U = mi.Point3f(mi.Float((r * np.cos(phi)).astype(np.float32)), mi.Float((r * np.sin(phi)).astype(np.float32)),
                   mi.Float(np.zeros(n, np.float32)))
    pdf = np.asarray(guide.pdf(X, U), np.float64)
    integral = pdf.mean() * math.pi * a * a
    se = pdf.std() / math.sqrt(n) * math.pi * a * a + math.sqrt(accepted * (1 - accepted) / n)
    assert 0.002 < accepted < 1.0      # at 0.9 m most slide points map outside the lens
    assert abs(integral - accepted) < 5 * se
    # the sampled aperture points favour bright parts of the slide: their radiance exceeds
    # the radiance of uniformly chosen aperture points towards x, on average
    w_s = x_np - np.concatenate([P[ok], np.zeros((ok.sum(), 1))], 1)
    w_s /= np.linalg.norm(w_s, axis=1, keepdims=True)
    pu = np.stack([r * np.cos(phi), r * np.sin(phi), np.zeros(n)], 1)
    w_u = x_np - pu
    w_u /= np.linalg.norm(w_u, axis=1, keepdims=True)
    P3 = np.concatenate([P[ok], np.zeros((ok.sum(), 1))], 1)
    assert src.radiance_np(P3, w_s).mean() > src.radiance_np(pu, w_u).mean()


def test_projector_bounds_contain_every_lit_direction():
    src = _projector()
    b = src.bounds()
    assert (b.cx, b.cy, b.radius, b.z_min, b.z_max) == (0.0, 0.0, src.aperture_radius, 0.0, 0.0)
    # the steepest ray: aperture rim to the opposite slide corner
    half = 0.5 * math.hypot(src.image_width, src.image_height)
    assert math.tan(b.max_angle) == pytest.approx((half + src.aperture_radius) / src.focus_distance)
    rng = np.random.default_rng(3)
    n = 20000
    r = src.aperture_radius * np.sqrt(rng.random(n))
    phi = rng.uniform(0, 2 * np.pi, n)
    p = np.stack([r * np.cos(phi), r * np.sin(phi), np.zeros(n)], 1)
    q = np.stack([rng.uniform(-0.5, 0.5, n) * src.image_width, rng.uniform(-0.5, 0.5, n) * src.image_height,
                  np.full(n, src.focus_distance)], 1)
    w = q - p
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    assert np.all(np.arccos(w[:, 2]) <= b.max_angle + 1e-12)


# --------------------------------------------------------------------------------------
# disk, LEDs, goniometric
# --------------------------------------------------------------------------------------

def test_disk_ray_radiance_plain_and_textured(mi):
    rng = np.random.default_rng(4)
    for texture in ("none", "test_pattern"):
        img = slide_pattern() if texture == "test_pattern" else np.ones((1, 1, 3))
        src = LambertianDisk(radius=0.03, z=-0.01, radiance=(2.0, 1.0, 0.5), texture=texture, image=img)
        k = src.kernel(mi)
        o, w = _random_rays(rng, 10000, 0.2, 0.2, 0.05)
        p = o - w * ((o[:, 2] - src.z) / w[:, 2])[:, None]
        inside = np.hypot(p[:, 0], p[:, 1]) <= src.radius
        T = _bilinear(img, 0.5 * p[:, 0] / src.radius + 0.5, 0.5 * p[:, 1] / src.radius + 0.5)
        ref = T * np.asarray(src.radiance) * inside[:, None]
        got = _rgb(k.ray_radiance(_vec(mi, o, "Point3f"), _vec(mi, w)))
        keep = np.abs(np.hypot(p[:, 0], p[:, 1]) / src.radius - 1) > 1e-4
        # float32 back-trace: p is off by ~8ε·(|o| + travel); the bilinear texture turns that
        # into at most (largest texel jump)·(texels per unit uv)·δuv
        duv = 8 * F32 * 0.5 / (2 * src.radius)
        tol = 2e-5 * ref.max() + float(np.abs(np.diff(img, axis=0)).max(initial=0) + np.abs(np.diff(img, axis=1)).max(initial=0)) \
            * max(img.shape[:2]) * duv * max(src.radiance)
        np.testing.assert_allclose(got[keep], ref[keep], atol=tol)
        assert 0.1 < inside.mean() < 0.9


def test_led_ray_radiance_sums_disks(mi):
    src = LEDCluster()
    k = src.kernel(mi)
    rng = np.random.default_rng(5)
    n = 20000
    m = rng.integers(0, len(src.leds), n)               # aim each ray near one LED
    c = np.array([e.position for e in src.leds])[m]
    r = np.array([e.radius for e in src.leds])[m][:, None]
    o = np.stack([rng.uniform(-0.04, 0.04, n), rng.uniform(-0.04, 0.04, n), np.full(n, 0.05)], 1)
    target = c + np.concatenate([rng.uniform(-2, 2, (n, 2)) * r, np.zeros((n, 1))], 1)
    w = o - target
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    ref = np.zeros((len(o), 3))
    near_rim = np.zeros(len(o), bool)
    for e in src.leds:
        c, n = np.asarray(e.position), np.asarray(e.axis)
        cos = w @ n
        t = ((o - c) @ n) / cos
        p = o - w * t[:, None]
        d = np.linalg.norm(p - c, axis=1)
        hit = (d <= e.radius) & (t >= 0) & (cos > 0)
        near_rim |= np.abs(d / e.radius - 1) < 1e-4
        ref += hit[:, None] * np.asarray(e.radiance) * (np.maximum(cos, 0) ** e.exponent)[:, None]
    got = _rgb(k.ray_radiance(_vec(mi, o, "Point3f"), _vec(mi, w)))
    assert (ref.sum(1) > 0).mean() > 0.1
    np.testing.assert_allclose(got[~near_rim], ref[~near_rim], atol=2e-5 * ref.max())


def test_led_flux_and_emission_pmf(mi):
    e = LED((0.0, 0.0, 0.0), 0.002, (0.0, 0.0, 1.0), 3.0, (1.0, 2.0, 3.0))
    # Φ = L̄·A·∫cos^m θ cosθ dω = L̄·A·2π/(m + 2)
    th = np.linspace(0, np.pi / 2, 20001)
    integral = np.trapezoid(np.cos(th) ** 4 * np.sin(th), th) * 2 * np.pi
    assert e.flux() == pytest.approx(2.0 * math.pi * 0.002 ** 2 * integral, rel=1e-7)
    cl = LEDCluster()
    k = cl.kernel(mi)
    flux = np.array([x.flux() for x in cl.leds])
    np.testing.assert_allclose(k.pmf, flux / flux.sum())
    # sampled points: LED choice ∝ flux, points on the chosen (tilted) disk
    n = 100_000
    smp = mi.load_dict({"type": "independent"})
    smp.seed(3, n)
    p, nrm, inv_pdf, idx = k.sample_emission(smp)
    idx = np.asarray(idx)
    counts = np.bincount(idx, minlength=len(cl.leds))
    assert np.all(np.abs(counts / n - k.pmf) <= 5 * np.sqrt(k.pmf * (1 - k.pmf) / n))
    P = np.stack([np.asarray(p.x), np.asarray(p.y), np.asarray(p.z)], 1)
    for m, e in enumerate(cl.leds):
        sel = idx == m
        d = P[sel] - np.asarray(e.position)
        np.testing.assert_allclose(d @ np.asarray(e.axis), 0, atol=1e-6)
        assert np.all(np.linalg.norm(d, axis=1) <= e.radius * (1 + 1e-5))
        np.testing.assert_allclose(np.asarray(inv_pdf)[sel], math.pi * e.radius ** 2 / k.pmf[m], rtol=1e-6)


def test_led_bounds_contain_every_emitting_point():
    cl = LEDCluster()
    b = cl.bounds()
    rng = np.random.default_rng(6)
    for e in cl.leds:
        n = np.asarray(e.axis)
        e1 = np.cross(n, [1.0, 0, 0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        phi = np.linspace(0, 2 * np.pi, 721)
        r = e.radius * np.sqrt(rng.random(721))
        for rad in (r, np.full(721, e.radius)):
            p = np.asarray(e.position) + rad[:, None] * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
            assert np.all(np.hypot(p[:, 0] - b.cx, p[:, 1] - b.cy) <= b.radius + 1e-12)
            assert np.all(p[:, 2] >= b.z_min - 1e-12) and np.all(p[:, 2] <= b.z_max + 1e-12)
    # the tilted LEDs at z = 0 poke above their centres
    assert b.z_max > 0.0


def test_goniometric_kernel_intensity_matches_profile(mi):
    src = make_source(_reader({"type": "goniometric", "ies": IES, "scale": 0.01, "color": [1.0, 0.5, 0.25],
                               "position": [0.001, 0.002, -0.003]}), CONFIGS)
    assert src.delta and src.bounds().radius == 0.0
    k = src.kernel(mi)
    rng = np.random.default_rng(7)
    w = rng.normal(size=(20000, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    ref = src.intensity_np(w)
    got = _rgb(k.intensity(_vec(mi, w)))
    # table interpolation error bound (from the profile) + float32 angles and texels
    bound = src.profile.table_error_bound(k.N_THETA, k.N_PHI) * src.scale + 5e-6 * ref.max()
    assert np.abs(got - ref).max() <= bound
    assert np.all(got[w[:, 2] < -0.05] == 0)   # nothing into the back hemisphere (downlight)
    np.testing.assert_allclose(np.asarray(k.position.x), 0.001, rtol=1e-6)


# --------------------------------------------------------------------------------------
# registry and configs
# --------------------------------------------------------------------------------------

def test_registry_names():
    assert source_names() == sorted(["slide_projector", "lambertian_disk", "led_cluster", "goniometric",
                                     "reflector_flashlight", "ray_file"])
    assert all(SOURCES[n].type_name == n for n in source_names())
    assert SOURCES["goniometric"].delta and not SOURCES["reflector_flashlight"].analytic
    assert all(SOURCES[n].analytic for n in ("slide_projector", "lambertian_disk", "led_cluster"))


def test_make_source_rejects_unknown_type_and_key():
    with pytest.raises(ConfigError, match=r"src\.toml: source\.type: must be one of .*lambertian_disk.*got 'laser'"):
        make_source(_reader({"type": "laser"}))
    with pytest.raises(ConfigError, match=r"src\.toml: source\.type: missing required key"):
        make_source(_reader({"radius": 0.1}))
    for d, key in [({"type": "lambertian_disk", "radius": 0.01, "colour": 1.0}, "colour"),
                   ({"type": "slide_projector", "focal_length": 1.0}, "focal_length"),
                   ({"type": "goniometric", "ies": IES, "candela": 3}, "candela"),
                   ({"type": "led_cluster", "emitters": [{"position": [0, 0, 0], "radius": 0.001, "size": 1}]},
                    r"emitters\[0\]\.size"),
                   ({"type": "reflector_flashlight", "bulb": 1}, "bulb")]:
        with pytest.raises(ConfigError, match=rf"src\.toml: source\.{key}: unknown key"):
            make_source(_reader(d), CONFIGS)


@pytest.mark.parametrize("d,key,what", [
    ({"type": "lambertian_disk", "radius": -0.01}, "radius", "must be > 0"),
    ({"type": "lambertian_disk", "radiance": [1, -1, 1]}, "radiance", "non-negative"),
    ({"type": "lambertian_disk", "radiance": [1, 1]}, "radiance", "non-negative"),
    ({"type": "slide_projector", "lamp_nonuniformity": 1.5}, "lamp_nonuniformity", "≤ 1"),
    ({"type": "slide_projector", "slide": "missing.png"}, "slide", "not found"),
    ({"type": "goniometric", "ies": "nope.ies"}, "ies", "not found"),
    ({"type": "goniometric", "ies": IES, "position": [0, 0]}, "position", "shape 3"),
    ({"type": "led_cluster", "emitters": []}, "emitters", "at least one emitter"),
    ({"type": "led_cluster", "emitters": [{"position": [0, 0, 0], "radius": 0.001},
                                          {"position": [0, 0, 0], "radius": 0.001, "axis": [0, 0.2, -1]}]},
     r"emitters\[1\]\.axis", r"\+z half-space"),
    ({"type": "led_cluster", "emitters": [{"position": [0, 0, 0], "radius": 0.001, "axis": [0, 0, 0]}]},
     r"emitters\[0\]\.axis", r"\+z half-space"),
    ({"type": "led_cluster", "emitters": [{"radius": 0.001}]}, r"emitters\[0\]\.position", "missing"),
    ({"type": "led_cluster", "emitters": [{"position": [0, 0, 0], "radius": 0.001, "exponent": -1}]},
     r"emitters\[0\]\.exponent", "≥ 0"),
])
def test_source_value_errors_name_the_key(d, key, what):
    with pytest.raises(ConfigError, match=rf"src\.toml: source\.{key}: .*{what}"):
        make_source(_reader(d), CONFIGS)


def test_led_zero_radiance_is_an_error(mi):
    cl = make_source(_reader({"type": "led_cluster", "emitters": [
        {"position": [0, 0, 0], "radius": 0.001, "radiance": 0.0}]}))
    with pytest.raises(ConfigError, match="zero radiance"):
        cl.kernel(mi)


@pytest.mark.parametrize("d", [
    {"type": "slide_projector", "aperture_radius": 0.03, "focus_distance": 2.0, "image_width": 0.8,
     "radiance": [1.0, 0.5, 2.0], "lamp_nonuniformity": 0.25},
    {"type": "lambertian_disk", "radius": 0.05, "z": -0.01, "radiance": 3.0, "texture": "test_pattern"},
    {"type": "led_cluster"},
    {"type": "led_cluster", "emitters": [{"position": [0.01, 0, -0.002], "radius": 0.001, "axis": [0.1, 0, 1],
                                          "exponent": 2.5, "radiance": [1, 2, 3]}]},
    {"type": "goniometric", "ies": IES, "position": [0, 0.01, -0.02], "scale": 0.5, "color": [1, 0.9, 0.8]},
    {"type": "reflector_flashlight"},
])
def test_to_dict_round_trips(d):
    src = make_source(_reader(d), CONFIGS)
    out = src.to_dict()
    again = make_source(_reader(out, "again.toml"), CONFIGS)
    assert again.to_dict() == out
    assert type(again) is type(src) and out["type"] == d["type"]
    if d["type"] != "goniometric":
        assert again == src        # dataclass equality of every parameter
    else:
        assert again.profile.candela.tolist() == read_ies(CONFIGS / IES).candela.tolist()


def test_slide_from_image_file(tmp_path, mi):
    """An 8-bit slide file: full scale is transmittance 1; row 0 is the top of the slide."""
    img = np.zeros((2, 4, 3), np.uint8)
    img[0] = 255            # top row white
    img[1, :, 0] = 51       # bottom row dim red (0.2)
    io.write_image(tmp_path / "slide.png", img)
    grey = np.full((3, 3, 1), 65535, np.uint16)
    io.write_image(tmp_path / "grey.png", grey)
    src = make_source(_reader({"type": "slide_projector", "slide": "slide.png"}), tmp_path)
    assert src.slide == "slide.png" and src.image.shape == (2, 4, 3)
    np.testing.assert_allclose(src.image[0], 1.0)
    np.testing.assert_allclose(src.image[1, :, 0], 0.2)
    k = src.kernel(mi)
    D, H = src.focus_distance, src.image_height
    o = np.array([[0.0, 0.45 * H, D], [0.0, -0.45 * H, D]])
    w = o / np.linalg.norm(o, axis=1, keepdims=True)
    L = _rgb(k.ray_radiance(_vec(mi, o, "Point3f"), _vec(mi, w)))
    np.testing.assert_allclose(L, [[1, 1, 1], [0.2, 0, 0]], atol=1e-6)
    disk = make_source(_reader({"type": "lambertian_disk", "texture": "grey.png"}), tmp_path)
    assert disk.image.shape == (3, 3, 3)
    np.testing.assert_allclose(disk.image, 1.0)


def test_flashlight_source_config_and_bounds():
    src = make_source(_reader({"type": "reflector_flashlight", "cover_glass": False}))
    assert isinstance(src, ReflectorFlashlight) and not src.analytic
    b = src.bounds()
    assert b.radius == src.params.opening_radius and b.z_max == 0.0
    with_glass = make_source(_reader({"type": "reflector_flashlight", "cover_glass": True}))
    assert with_glass.bounds().z_max == with_glass.params.glass_thickness
    with pytest.raises(ConfigError, match=r"src\.toml: source\.reflector_material: must be one of"):
        make_source(_reader({"type": "reflector_flashlight", "reflector_material": "cheese"}))


def test_goniometric_direct_constructor_is_usable(mi):
    """The dataclass itself (used by tests and scripts) with an in-memory profile."""
    from nearfield.acquire.ies import isotropic_profile
    src = Goniometric("iso.ies", (0.0, 0.0, 0.0), 1.0, (1.0, 1.0, 1.0), isotropic_profile(10.0))
    w = np.array([[0, 0, 1.0], [1.0, 0, 0], [0, 0, -1.0], [0.6, 0, 0.8]])
    np.testing.assert_allclose(src.intensity_np(w), 10.0)
    np.testing.assert_allclose(_rgb(src.kernel(mi).intensity(_vec(mi, w))), 10.0, rtol=1e-6)
