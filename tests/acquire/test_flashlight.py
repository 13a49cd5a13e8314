"""reflector_flashlight: mesh geometry, parameter checks and the traced radiance against
physics computed here independently (an exact-paraboloid ray tracer in numpy, the Fresnel
equations, energy conservation)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import nearfield  # noqa: F401  (configures libLLVM before Dr.Jit loads)
from nearfield.acquire import flashlight as fl
from nearfield.acquire.flashlight import FlashlightParams, FlashlightTracer, reflector_mesh
from nearfield.errors import BackendError, ConfigError
from nearfield.schema import config_reader

MIRROR = FlashlightParams(reflector_material="none", cover_glass=False)



@pytest.fixture(scope="module")
def mirror(mi):
    return FlashlightTracer(MIRROR, mi)


# --------------------------------------------------------------------------- #
# Independent reference: exact paraboloid, perfect mirror, spherical black-body emitter
# --------------------------------------------------------------------------- #


def trace_exact(p: FlashlightParams, o, d, max_bounces=10):
    """Trace rays o + t d, t > 0 (metres, no glass) through the exact paraboloid mirror
    (for the radiance leaving along ω, trace d = −ω).

    Returns (hit, margin, bounces): whether the ray reaches the emitter, the smallest
    |distance of closest approach to the emitter centre − emitter radius| over the
    segments travelled (how robust the verdict is to small geometric errors), and the
    number of reflections before the verdict."""
    f, zv, a, c = p.focal_length, p.vertex_z, p.emitter_radius, p.emitter_centre
    o = np.array(o, dtype=np.float64)
    d = np.array(d, dtype=np.float64)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    n = len(o)
    hit = np.zeros(n, bool)
    done = np.zeros(n, bool)
    margin = np.full(n, np.inf)
    bounces = np.zeros(n, int)
    for _ in range(max_bounces + 1):
        # x² + y² = 4 f (z − z_v):  A t² + B t + C = 0
        A = d[:, 0] ** 2 + d[:, 1] ** 2
        B = 2 * (o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1]) - 4 * f * d[:, 2]
        C = o[:, 0] ** 2 + o[:, 1] ** 2 - 4 * f * (o[:, 2] - zv)
        with np.errstate(divide="ignore", invalid="ignore"):
            disc = np.sqrt(np.maximum(B * B - 4 * A * C, 0.0))
            q = -0.5 * (B + np.copysign(disc, B))
            roots = np.stack([q / A, C / q, -C / B], -1)
            roots[A > 1e-14, 2] = np.nan
            roots[A <= 1e-14, :2] = np.nan
        z_at = o[:, 2:3] + roots * d[:, 2:3]
        real = (B * B - 4 * A * C >= 0) | (A <= 1e-14)
        ok = (roots > 1e-9) & (z_at <= 1e-12) & real[:, None]   # NaN compares False
        t_par = np.where(ok, roots, np.inf).min(axis=1)
        # closest approach to the emitter centre on [0, t_par]
        oc = o - c
        tc = np.clip(-(oc * d).sum(1), 0.0, t_par)
        dist = np.linalg.norm(oc + tc[:, None] * d, axis=1)
        live = ~done
        margin[live] = np.minimum(margin[live], np.abs(dist - a)[live])
        h = live & (dist < a)
        hit |= h
        done |= h
        done |= live & ~np.isfinite(t_par)
        live = ~done
        if not live.any():
            break
        x = o[live] + t_par[live, None] * d[live]
        nrm = np.stack([-2 * x[:, 0], -2 * x[:, 1], np.full(len(x), 4 * f)], -1)
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        dl = d[live]
        d[live] = dl - 2 * (dl * nrm).sum(1, keepdims=True) * nrm
        o[live] = x
        bounces[live] += 1
    return hit, margin, bounces


def fresnel_conductor(cos_i, eta, k):
    """Unpolarised reflectance of a conductor of complex IOR eta + i k (from vacuum)."""
    n2 = (np.asarray(eta) + 1j * np.asarray(k)) ** 2
    cos_i = np.asarray(cos_i)[..., None]
    sin2 = 1 - cos_i ** 2
    root = np.sqrt(n2 - sin2)
    rs = (cos_i - root) / (cos_i + root)
    rp = (n2 * cos_i - root) / (n2 * cos_i + root)
    return 0.5 * (abs(rs) ** 2 + abs(rp) ** 2)


def paraxial_rays(p, radii, n_phi=5, z=0.0):
    phi = np.arange(n_phi) * 2 * np.pi / n_phi + 0.3
    r, ph = np.meshgrid(radii, phi, indexing="ij")
    o = np.stack([r * np.cos(ph), r * np.sin(ph), np.full(r.shape, z)], -1).reshape(-1, 3)
    return o, np.tile([0.0, 0.0, 1.0], (len(o), 1))


# --------------------------------------------------------------------------- #
# Mesh
# --------------------------------------------------------------------------- #


def test_mesh_is_the_paraboloid_cut_at_the_opening():
    p = FlashlightParams(mesh_rings=9, mesh_segments=13)
    v, faces = reflector_mesh(p)
    r2 = v[:, 0] ** 2 + v[:, 1] ** 2
    assert np.abs(r2 - 4 * p.focal_length * (v[:, 2] - p.vertex_z)).max() < 1e-9 * p.opening_radius ** 2
    assert v.shape == (1 + 9 * 13, 3) and faces.shape == (13 * (2 * 9 - 1), 3)
    assert np.allclose(v[0], [0, 0, p.vertex_z]) and v[:, 2].max() == 0.0
    rim = v[-13:]
    assert np.all(rim[:, 2] == 0.0)
    assert np.allclose(np.hypot(rim[:, 0], rim[:, 1]), p.opening_radius, rtol=1e-14)
    assert p.vertex_z == pytest.approx(-p.opening_radius ** 2 / (4 * p.focal_length))
    assert p.focus_z == pytest.approx(p.vertex_z + p.focal_length)


def test_mesh_faces_point_inward_and_mesh_is_watertight():
    p = FlashlightParams(mesh_rings=7, mesh_segments=11)
    v, faces = reflector_mesh(p)
    a, b, c = (v[faces[:, i]] for i in range(3))
    n = np.cross(b - a, c - a)
    assert np.all(np.linalg.norm(n, axis=1) > 0)            # no degenerate faces
    centroid = (a + b + c) / 3
    inward = fl.reflector_normals(p, centroid)
    assert np.all((n * inward).sum(1) > 0)
    assert np.all((n * (p.emitter_centre - centroid)).sum(1) > 0)   # faces see the emitter
    # every directed edge once; every edge shared by two faces in opposite directions,
    # except the rim (the opening), which is the only boundary
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    assert len({tuple(e) for e in directed}) == len(directed)
    und, counts = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
    boundary = und[counts == 1]
    assert set(counts) <= {1, 2} and len(boundary) == 11
    assert np.all(v[boundary.ravel(), 2] == 0.0)
    assert len(v) - len(und) + len(faces) == 1              # a disk: Euler characteristic 1


# --------------------------------------------------------------------------- #
# Parameters
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize("kw, field", [
    ({"emitter_radius": 0.004}, "emitter_radius"),                    # reaches the reflector
    ({"emitter_radius": 0.0035, "focal_length": 0.003}, "emitter_radius"),
    ({"emitter_offset": 0.0045}, "emitter_offset"),                   # sticks out of z = 0
    ({"emitter_offset": -0.0041}, "emitter_offset"),                  # below the vertex
    ({"opening_radius": 0.0008}, "opening_radius"),                   # smaller than the emitter
    ({"focal_length": 0.006}, "emitter_radius"),                      # focus in the opening plane
    ({"focal_length": -0.004}, "focal_length"),
    ({"focal_length": True}, "focal_length"),
    ({"opening_radius": float("nan")}, "opening_radius"),
    ({"emitter_radiance": (1.0, 2.0)}, "emitter_radiance"),
    ({"emitter_radiance": (1.0, -1.0, 0.0)}, "emitter_radiance"),
    ({"reflector_material": "Unobtainium"}, "reflector_material"),
    ({"roughness": -0.1}, "roughness"),
    ({"glass_thickness": 0.0}, "glass_thickness"),
    ({"glass_ior": 0.9}, "glass_ior"),
    ({"cover_glass": "yes"}, "cover_glass"),
    ({"mesh_rings": 1}, "mesh_rings"),
    ({"mesh_segments": 6.0}, "mesh_segments"),
    ({"max_depth": 0}, "max_depth"),
])
def test_bad_params_name_the_field(kw, field):
    with pytest.raises(ConfigError) as exc:
        FlashlightParams(**kw)
    msg = str(exc.value)
    assert msg.startswith(field + ":") and "\n" not in msg


def test_config_round_trip_and_strictness():
    p = FlashlightParams(emitter_offset=0.001, roughness=0.1, mesh_rings=8, glass_ior=2)
    assert p.glass_ior == 2.0 and isinstance(p.glass_ior, float)
    assert FlashlightParams.from_config(config_reader(p.to_dict(), "f.toml")) == p
    assert FlashlightParams.from_config(config_reader({}, "f.toml")) == FlashlightParams()
    with pytest.raises(ConfigError, match=r"^f\.toml: colour: unknown key"):
        FlashlightParams.from_config(config_reader({"colour": 1}, "f.toml"))
    with pytest.raises(ConfigError, match=r"^f\.toml: emitter_radius: emitter does not fit"):
        FlashlightParams.from_config(config_reader({"emitter_radius": 0.0045}, "f.toml"))
    with pytest.raises(ConfigError, match=r"^f\.toml: max_depth: expected an integer"):
        FlashlightParams.from_config(config_reader({"max_depth": 2.5}, "f.toml"))


def test_scalar_variants_are_refused():
    class FakeMi:
        @staticmethod
        def variant():
            return "scalar_rgb"

    with pytest.raises(BackendError, match="JIT RGB"):
        FlashlightTracer(MIRROR, FakeMi)


def test_exit_aperture(mi, mirror):
    centre, radius, z = mirror.exit_aperture
    assert np.array_equal(centre, [0, 0, 0]) and radius == MIRROR.opening_radius and z == 0.0
    glass = FlashlightTracer(replace(MIRROR, cover_glass=True), mi)
    centre, radius, z = glass.exit_aperture
    assert z == MIRROR.glass_thickness and np.array_equal(centre, [0, 0, z])


# --------------------------------------------------------------------------- #
# Radiance
# --------------------------------------------------------------------------- #


def test_focused_mirror_images_the_emitter_to_infinity(mirror):
    """Paraxial rays leaving the opening outside the emitter's shadow see L_e · R, R = 1."""
    p = MIRROR
    o, d = paraxial_rays(p, np.linspace(1.2 * p.emitter_radius, 0.97 * p.opening_radius, 9))
    hit, margin, bounces = trace_exact(p, o, -d)
    assert hit.all() and (bounces == 1).all()
    L = mirror.radiance_numpy(o, d, spp=2)
    assert np.allclose(L, p.emitter_radiance, rtol=1e-5, atol=0)
    # still imaged a little off axis (within the emitter's angular radius seen from the rim)
    tilt = 0.5 * p.emitter_radius / (p.opening_radius + p.focal_length)
    d2 = np.tile([np.sin(tilt), 0, np.cos(tilt)], (len(o), 1))
    assert np.allclose(mirror.radiance_numpy(o, d2, spp=1), p.emitter_radiance, rtol=1e-5)


def test_direct_view_of_the_emitter_is_its_radiance(mirror):
    p = MIRROR
    o = np.array([[0, 0, 0], [0.004, 0, 0], [0, -0.007, 0], [0.006, 0.006, 0]], float)
    d = o - p.emitter_centre                     # leaving the source straight from the emitter
    L = mirror.radiance_numpy(o, d, spp=3)
    assert np.array_equal(L, np.tile(np.float32(p.emitter_radiance), (4, 1)))   # exactly


def _rays_through_opening(rng, n, area, polar):
    """``n`` rays (o, d) leaving the reflector's opening (z = 0) toward +z: o uniform over
    the annulus r² ∈ opening radius² · [area[0], area[1]], d at the polar angle that
    ``polar(rng, n)`` gives as (sin θ, cos θ), uniform in azimuth (drawn in that order)."""
    r = MIRROR.opening_radius * np.sqrt(rng.uniform(*area, n))
    ph = rng.uniform(0, 2 * np.pi, n)
    o = np.stack([r * np.cos(ph), r * np.sin(ph), np.zeros(n)], -1)
    sin_t, cos_t = polar(rng, n)
    ps = rng.uniform(0, 2 * np.pi, n)
    return o, np.stack([sin_t * np.cos(ps), sin_t * np.sin(ps), cos_t], -1)


def test_large_angle_rays_that_miss_emitter_and_image_are_dark(mirror):
    p = MIRROR

    def steep(rng, n):
        th = np.radians(rng.uniform(35, 80, n))
        return np.sin(th), np.cos(th)
    o, d = _rays_through_opening(np.random.default_rng(1), 400, (0.05, 0.95), steep)
    hit, margin, _ = trace_exact(p, o, -d)
    keep = ~hit & (margin > 0.05 * p.emitter_radius)
    assert keep.sum() > 200
    L = mirror.radiance_numpy(o[keep], d[keep], spp=1)
    assert np.all(L == 0)


def test_agrees_with_exact_paraboloid_tracer(mirror):
    """Random rays through the opening: emitter seen (after any number of reflections)
    exactly when the exact-paraboloid tracer says so."""
    p = MIRROR
    n = 4000

    def near_axial(rng, n):
        cos_t = rng.uniform(0.3, 1.0, n) ** 0.25          # favour near-axial directions
        return np.sqrt(1 - cos_t ** 2), cos_t
    o, d = _rays_through_opening(np.random.default_rng(2), n, (0, 0.98), near_axial)
    hit, margin, bounces = trace_exact(p, o, -d)
    keep = (margin > 0.02 * p.emitter_radius) & (bounces <= 4)
    assert keep.sum() > 0.9 * n and hit[keep].sum() > 100
    assert set(bounces[keep & hit]) == {0, 1} and (bounces[keep] >= 2).any()  # direct, imaged
    L = mirror.radiance_numpy(o[keep], d[keep], spp=1)
    want = np.where(hit[keep, None], np.asarray(p.emitter_radiance), 0.0)
    assert np.allclose(L, want, rtol=1e-5, atol=0)


def test_aluminium_reflector_follows_fresnel(mi):
    p = replace(MIRROR, reflector_material="Al")
    tracer = FlashlightTracer(p, mi)
    sp = mi.traverse(tracer.scene)
    eta = np.array(sp["reflector.bsdf.eta.value"]).ravel()
    k = np.array(sp["reflector.bsdf.k.value"]).ravel()
    radii = np.linspace(1.2 * p.emitter_radius, 0.95 * p.opening_radius, 7)
    o, d = paraxial_rays(p, radii, n_phi=3)
    r = np.hypot(o[:, 0], o[:, 1])
    cos_i = 2 * p.focal_length / np.sqrt(r ** 2 + 4 * p.focal_length ** 2)  # n·z at the hit
    want = fresnel_conductor(cos_i, eta, k) * p.emitter_radiance
    assert 0.85 < (want / p.emitter_radiance).min() and (want / p.emitter_radiance).max() < 0.95
    L = tracer.radiance_numpy(o, d, spp=1)
    assert np.allclose(L, want, rtol=2e-4)
    assert np.all(L[-3:] < L[:3])     # steeper incidence near the rim reflects less


def test_cover_glass_transmits_two_fresnel_interfaces(mi):
    p = replace(MIRROR, cover_glass=True)
    tracer = FlashlightTracer(p, mi)
    o, d = paraxial_rays(p, np.linspace(1.5 * p.emitter_radius, 0.95 * p.opening_radius, 8),
                         n_phi=2, z=p.exit_z)
    spp = 512
    L = tracer.radiance_numpy(o, d, spp=spp, seed=5) / p.emitter_radiance
    rf = ((p.glass_ior - 1) / (p.glass_ior + 1)) ** 2
    t = (1 - rf) ** 2 / (1 - rf ** 2)          # two interfaces + incoherent inner reflections
    sigma = np.sqrt(t * (1 - t) / (len(o) * spp))
    assert np.allclose(L.mean(0), t, atol=4 * sigma, rtol=0)
    assert 1 - L.mean() > 15 * sigma and abs(t - (1 - rf) ** 2) < 0.002
    # the direct view through the glass drops by the same factor
    o = np.array([[0.0, 0.0, p.exit_z]])
    Ld = tracer.radiance_numpy(o, o - p.emitter_centre, spp=4096, seed=6) / p.emitter_radiance
    assert np.allclose(Ld, t, atol=4 * np.sqrt(t * (1 - t) / 4096))


def beam_spread(tracer, p):
    """Radiance-weighted mean angle from +z and largest lit angle, over opening points
    whose direct view of the emitter lies well outside the 25° cone scanned."""
    radii = np.linspace(0.005, 0.011, 4)
    pts, _ = paraxial_rays(p, radii, n_phi=6)
    th = np.radians(np.linspace(0, 25, 51))
    ps = np.arange(24) * 2 * np.pi / 24
    T, PS = np.meshgrid(th, ps, indexing="ij")
    dirs = np.stack([np.sin(T) * np.cos(PS), np.sin(T) * np.sin(PS), np.cos(T)], -1).reshape(-1, 3)
    o = np.repeat(pts, len(dirs), axis=0)
    d = np.tile(dirs, (len(pts), 1))
    to_emitter = o - p.emitter_centre
    cos_direct = (to_emitter * d).sum(1) / np.linalg.norm(to_emitter, axis=1)
    half = np.arcsin(p.emitter_radius / np.linalg.norm(to_emitter, axis=1))
    assert np.all(np.arccos(np.clip(cos_direct, -1, 1)) > half + np.radians(5))
    L = tracer.radiance_numpy(o, d, spp=1)[:, 1]
    # solid-angle weights sinθ on the (θ, φ) grid
    w = L * np.sin(np.tile(T.ravel(), len(pts)))
    theta = np.tile(T.ravel(), len(pts))
    return (w * theta).sum() / w.sum(), theta[L > 0].max()


def test_defocus_widens_the_beam(mi, mirror):
    mean0, max0 = beam_spread(mirror, MIRROR)
    p = replace(MIRROR, emitter_offset=0.002)
    mean1, max1 = beam_spread(FlashlightTracer(p, mi), p)
    assert np.degrees(max0) < 15        # focused: within the emitter's angular size
    assert mean1 > 1.5 * mean0 and max1 > max0 + np.radians(5)


def test_rough_reflector_scatters_light_off_the_beam(mi, mirror):
    p = replace(MIRROR, roughness=0.3)
    o, _ = paraxial_rays(p, [0.006, 0.009], n_phi=4)
    th = np.radians(20)
    d = np.tile([np.sin(th), 0, np.cos(th)], (len(o), 1))
    assert np.all(mirror.radiance_numpy(o, d, spp=1) == 0)
    L = FlashlightTracer(p, mi).radiance_numpy(o, d, spp=256, seed=1)
    assert np.all(L.mean(0) > 0.01 * np.asarray(p.emitter_radiance))
    assert np.all(L.mean(0) < np.asarray(p.emitter_radiance))


def test_same_seed_same_result(mi):
    tracer = FlashlightTracer(FlashlightParams(roughness=0.2), mi)
    o, d = paraxial_rays(tracer.params, [0.003, 0.008], n_phi=3, z=tracer.params.exit_z)
    a = tracer.radiance_numpy(o, d, spp=16, seed=11)
    b = tracer.radiance_numpy(o, d, spp=16, seed=11)
    c = tracer.radiance_numpy(o, d, spp=16, seed=12)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_emitted_power_is_conserved_by_a_perfect_mirror(mirror):
    """Power leaving the opening = power the emitter radiates, less what the mirror sends
    back onto the (black) emitter, estimated independently by forward tracing."""
    p = MIRROR
    rng = np.random.default_rng(3)
    n = 100_000
    # forward: uniform points on the sphere, cosine-distributed directions about the normal
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    u = rng.random((n, 2))
    tang = np.cross(nrm, [0.0, 0.0, 1.0]) + np.cross(nrm, [1.0, 0.0, 0.0]) * 1e-3
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    bit = np.cross(nrm, tang)
    s = np.sqrt(u[:, 0])
    w = (s * np.cos(2 * np.pi * u[:, 1]))[:, None] * tang + (s * np.sin(2 * np.pi * u[:, 1]))[:, None] * bit \
        + np.sqrt(1 - u[:, 0])[:, None] * nrm
    start = p.emitter_centre + nrm * p.emitter_radius * (1 + 1e-9)
    back, _, _ = trace_exact(p, start, w)
    returned = back.mean()
    want = p.emitter_power * (1 - returned)
    power, err = mirror.emitted_power_estimate(n=1 << 18, seed=4)
    assert np.all(np.abs(power - want) < 5 * err + 5 * np.sqrt(returned / n) * p.emitter_power)
    assert np.all(err < 0.03 * power)


def test_path_depth_needed_for_the_designed_beam(mi):
    """Mitsuba's max_depth counts every interface: with glass the collimated beam
    (two glass faces + one reflection) needs depth 4, the direct view 3."""
    p = replace(MIRROR, cover_glass=True)
    assert p.designed_depth == 4 and MIRROR.designed_depth == 2
    o = np.array([[0.006, 0.0, p.exit_z], [0.0, 0.0, p.exit_z]])
    d = np.tile([0.0, 0.0, 1.0], (2, 1))
    low = FlashlightTracer(p, mi, max_depth=p.designed_depth - 1).radiance_numpy(o, d, spp=64)
    ok = FlashlightTracer(p, mi, max_depth=p.designed_depth).radiance_numpy(o, d, spp=64)
    low, ok = low / p.emitter_radiance, ok / p.emitter_radiance     # ≈ 0.92 through glass
    assert np.all(low[0] == 0) and np.all(low[1] > 0.8) and np.all(ok > 0.8)


def test_drjit_radiance_with_default_sampler_and_mask(mi, mirror):
    o = mi.Point3f([0.006, 0.006], [0.0, 0.0], [0.0, 0.0])
    d = mi.Vector3f([0.0, 0.0], [0.0, 0.0], [2.0, 2.0])      # normalised inside
    L = np.array(mirror.radiance(o, d, active=mi.Bool([True, False])))
    assert L.shape == (3, 2)
    assert np.allclose(L[:, 0], MIRROR.emitter_radiance, rtol=1e-6) and np.all(L[:, 1] == 0)
