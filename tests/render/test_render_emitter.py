"""The Mitsuba light-field emitter (render/emitter.py) against the numpy model."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy import stats

from nearfield.basis import basis_names
from nearfield.errors import ConfigError
from nearfield.render import emitter as E

from conftest import random_model

import drjit as dr  # noqa: E402  (after nearfield, through conftest, configured libLLVM)


def _rotation(seed):
    q = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))[0]
    return q * np.sign(np.linalg.det(q))


def _pose(seed=3):
    P = np.eye(4)
    P[:3, :3] = _rotation(seed)
    P[:3, 3] = [0.1, -0.2, 0.3]
    return P


def _emitter(mi, model, to_world=None):
    scene = mi.load_dict({"type": "scene", "source": E.emitter_dict(model, to_world)})
    (em,) = scene.emitters()
    return em


def _f(mi, a):
    return mi.Float(np.asarray(a, np.float32))


def _p3(mi, a):
    a = np.asarray(a, np.float32)
    return mi.Point3f(_f(mi, a[:, 0]), _f(mi, a[:, 1]), _f(mi, a[:, 2]))


def _v3(mi, a):
    a = np.asarray(a, np.float32)
    return mi.Vector3f(_f(mi, a[:, 0]), _f(mi, a[:, 1]), _f(mi, a[:, 2]))


def _world(M, a, w=1.0):
    a = np.asarray(a, np.float64)
    return a @ M[:3, :3].T + (M[:3, 3] if w else 0.0)


def _eval(mi, em, p_world, w_world):
    n = len(p_world)
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.p = _p3(mi, p_world)
    si.sh_frame = mi.Frame3f(_v3(mi, np.tile([0.0, 0.0, 1.0], (n, 1))))
    si.wi = si.sh_frame.to_local(_v3(mi, w_world))
    return np.array(em.eval(si))           # (3, n)


def _random_rays(model, n, seed):
    rng = np.random.default_rng(seed)
    cu, cv, hu, hv = E.support_rectangle(model)
    o = np.stack([cu + hu * rng.uniform(-1, 1, n), cv + hv * rng.uniform(-1, 1, n),
                  np.full(n, model.geometry.z_s)], axis=1)
    w = rng.normal(size=(n, 3))
    w[:, 2] = np.abs(w[:, 2]) + 0.2
    w /= np.linalg.norm(w, axis=1)[:, None]
    return o, w


@pytest.mark.parametrize("kind", ["exact", "shift_invariant"])
@pytest.mark.parametrize("basis", ["bell", "box", "cubic"])
def test_eval_matches_model_radiance(mi, setup, kind, basis):
    model = random_model(setup, seed=5, basis=basis, channels=("R", "G", "B"))
    if kind == "shift_invariant":
        model = model.to_shift_invariant()
    model = replace(model, pose=_pose())
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.5, 0.0]
    em = _emitter(mi, model, T)
    M = T @ model.pose
    o, w = _random_rays(model, 2000, seed=1)
    ref = model.radiance(o, w)                      # model frame
    got = _eval(mi, em, _world(M, o), _world(M, w, 0))
    scale = np.abs(ref).max()
    assert scale > 0
    np.testing.assert_allclose(got.T, ref, atol=2e-5 * scale)
    # light travelling toward −z gets nothing
    back = _eval(mi, em, _world(M, o), _world(M, -w, 0))
    assert np.all(back == 0)


def test_grey_model_renders_grey(mi):
    model = random_model("B", seed=2)
    o, w = _random_rays(model, 100, seed=2)
    got = _eval(mi, _emitter(mi, model), o, w)
    np.testing.assert_array_equal(got[0], got[1])
    np.testing.assert_allclose(got[0], model.radiance(o, w)[:, 0], atol=2e-5 * np.abs(got).max())


@pytest.mark.parametrize("basis", basis_names())
def test_inverse_cdf_matches_basis(mi, basis):
    model = random_model("A", seed=0, basis=basis)
    em = _emitter(mi, model)
    p = np.concatenate([np.linspace(0, 1, 4001), np.geomspace(1e-7, 1e-2, 50),
                        1 - np.geomspace(1e-7, 1e-2, 50)])
    got = np.array(em.inverse_cdf(_f(mi, p)))
    p32 = p.astype(np.float32).astype(np.float64)
    # accuracy in probability (x itself is ill-conditioned where φ → 0 at the support's ends)
    np.testing.assert_allclose(model.basis.cdf(got.astype(np.float64)), p32, atol=2e-6)
    inner = (p32 > 1e-3) & (p32 < 1 - 1e-3)
    np.testing.assert_allclose(got[inner], model.basis.inverse_cdf(p32[inner]), atol=2e-5)
    order = np.argsort(p32[inner], kind="stable")
    assert np.all(np.diff(got[inner][order]) >= 0)


def _dir_samples(mi, em, x, n, seed):
    it = dr.zeros(mi.Interaction3f, n)
    it.p = mi.Point3f(*[float(a) for a in x])
    rng = np.random.default_rng(seed)
    smp = mi.Point2f(_f(mi, rng.random(n)), _f(mi, rng.random(n)))
    ds, wt = em.sample_direction(it, smp)
    return it, ds, np.array(wt), np.array(ds.d).T, np.array(ds.p).T


@pytest.mark.parametrize("x", [(0.003, -0.002, 0.015), (0.03, 0.01, 0.01)])
def test_sample_direction_chi2(mi, setup, x):
    """Sampled points on S follow pdf_direction (converted to area density)."""
    model = random_model(setup, seed=7)
    em = _emitter(mi, model)
    n = 200_000
    it, ds, wt, d, p = _dir_samples(mi, em, x, n, seed=11)
    pdf = np.array(ds.pdf)
    np.testing.assert_allclose(np.array(em.pdf_direction(it, ds)), pdf, rtol=1e-5)
    cu, cv, hu, hv = E.support_rectangle(model)
    nb, sub = 16, 8
    eu = np.linspace(cu - hu, cu + hu, nb + 1)
    ev = np.linspace(cv - hv, cv + hv, nb + 1)
    counts, _, _ = np.histogram2d(p[:, 0], p[:, 1], [eu, ev])
    # area density from pdf_direction at fine midpoints: p_A = pdf·cos/r²
    mu = cu - hu + (np.arange(nb * sub) + 0.5) * (2 * hu / (nb * sub))
    mv = cv - hv + (np.arange(nb * sub) + 0.5) * (2 * hv / (nb * sub))
    U, V = np.meshgrid(mu, mv, indexing="ij")
    y = np.stack([U.ravel(), V.ravel(), np.zeros(U.size)], axis=1)
    vec = y - np.asarray(x)
    dist = np.linalg.norm(vec, axis=1)
    q = dr.zeros(mi.DirectionSample3f, len(y))
    q.p, q.d, q.dist = _p3(mi, y), _v3(mi, vec / dist[:, None]), _f(mi, dist)
    q.n = _v3(mi, np.tile([0.0, 0.0, 1.0], (len(y), 1)))
    itq = dr.zeros(mi.Interaction3f, len(y))
    itq.p = mi.Point3f(*[float(a) for a in x])
    pA = np.array(em.pdf_direction(itq, q)) * (-vec[:, 2] / dist) / dist ** 2
    cell = (2 * hu / (nb * sub)) * (2 * hv / (nb * sub))
    expected = (pA.reshape(nb, sub, nb, sub).sum(axis=(1, 3)) * cell) * n
    assert abs(expected.sum() / n - 1) < 2e-3        # the density integrates to 1
    keep = expected > 5
    assert counts[~keep].sum() <= max(5.0, 2 * expected[~keep].sum() + 10)
    chi2 = ((counts[keep] - expected[keep]) ** 2 / expected[keep]).sum()
    pval = stats.chi2.sf(chi2, keep.sum() - 1)
    assert pval > 1e-3, (chi2, keep.sum())


@pytest.mark.parametrize("kind", ["exact", "shift_invariant"])
def test_sample_direction_irradiance(mi, setup, kind):
    model = random_model(setup, seed=3)
    if kind == "shift_invariant":
        model = model.to_shift_invariant()
    em = _emitter(mi, model)
    pts = [(0.003, -0.002, 0.015), (0.02, 0.01, 0.03), (-0.01, 0.0, 0.005)]
    nrm = np.array([[0, 0, -1.0], [0.3, 0.1, -1], [0, 0.5, -1]])
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    n = 200_000
    for k, (x, nv) in enumerate(zip(pts, nrm)):
        _, _, wt, d, _ = _dir_samples(mi, em, x, n, seed=20 + k)
        f = wt[0] * np.maximum(d @ nv, 0.0)
        ref = model.irradiance(np.asarray(x), nv, subdivisions=16)[0]
        sigma = f.std() / np.sqrt(n)
        assert abs(f.mean() - ref) < 5 * sigma + 1e-5 * abs(ref), (x, f.mean(), ref, sigma)


def _rays(mi, em, n, seed):
    rng = np.random.default_rng(seed)
    r = [_f(mi, rng.random(n)), mi.Point2f(_f(mi, rng.random(n)), _f(mi, rng.random(n))),
         mi.Point2f(_f(mi, rng.random(n)), _f(mi, rng.random(n)))]
    ray, w = em.sample_ray(0.0, *r)
    return np.array(ray.o).T, np.array(ray.d).T, np.array(w)


def test_sample_ray_mean_weight_is_flux(mi, setup):
    model = random_model(setup, seed=4, channels=("R", "G", "B"))
    em = _emitter(mi, model)
    n = 200_000
    _, d, w = _rays(mi, em, n, seed=1)
    assert np.all(d[:, 2] > 0)
    flux = model.flux()
    sigma = w.std(axis=1) / np.sqrt(n)
    assert np.all(np.abs(w.mean(axis=1) - flux) < 5 * sigma + 1e-5 * np.abs(flux)), (w.mean(axis=1), flux)


@pytest.mark.parametrize("kind", ["exact", "shift_invariant"])
def test_sample_ray_irradiance_on_a_plane(mi, setup, kind):
    model = random_model(setup, seed=6)
    if kind == "shift_invariant":
        model = model.to_shift_invariant()
    model = replace(model, pose=_pose(8))
    em = _emitter(mi, model)
    M = model.pose
    n = 400_000
    o, d, w = _rays(mi, em, n, seed=2)
    # back to the model frame, intersect z = z_p
    R, c = M[:3, :3], M[:3, 3]
    o, d = (o - c) @ R, d @ R
    z_p = 0.03
    a = (z_p - o[:, 2]) / d[:, 2]
    hit = o[:, :2] + a[:, None] * d[:, :2]
    nb, half = 6, 0.03
    edges = np.linspace(-half, half, nb + 1)
    area = (edges[1] - edges[0]) ** 2
    ix = np.clip(np.searchsorted(edges, hit[:, 0]) - 1, -1, nb)
    iy = np.clip(np.searchsorted(edges, hit[:, 1]) - 1, -1, nb)
    inside = (ix >= 0) & (ix < nb) & (iy >= 0) & (iy < nb)
    flat = np.where(inside, ix * nb + iy, nb * nb)
    wt = w[0] / (n * area)
    est = np.bincount(flat, wt, nb * nb + 1)[:-1]
    sq = np.bincount(flat, wt ** 2, nb * nb + 1)[:-1]
    sigma = np.sqrt(np.maximum(sq - est ** 2 / n, 0.0))
    # bin averages of model.irradiance (4×4 Gauss points per bin)
    g, gw = np.polynomial.legendre.leggauss(4)
    cen = 0.5 * (edges[:-1] + edges[1:])
    hw = 0.5 * (edges[1] - edges[0])
    X = (cen[:, None] + hw * g[None, :]).ravel()
    PX, PY = np.meshgrid(X, X, indexing="ij")
    pts = np.stack([PX, PY, np.full(PX.shape, z_p)], axis=-1)
    Eirr = model.irradiance(pts, np.array([0.0, 0.0, -1.0]), subdivisions=8)[..., 0]
    W = np.outer(gw, gw) / 4.0
    ref = np.einsum("aibj,ij->ab", Eirr.reshape(nb, 4, nb, 4), W).ravel()
    z = (est - ref) / np.maximum(sigma, 1e-30)
    assert np.all(np.abs(z) < 5.0), np.abs(z).max()
    assert np.abs(ref).max() > 0


def test_zero_model_is_finite(mi):
    model = random_model("A", seed=1)
    model = replace(model, coefficients=np.zeros_like(model.coefficients))
    em = _emitter(mi, model)
    o, w = _random_rays(model, 200, seed=0)
    assert np.all(_eval(mi, em, o, w) == 0)
    it, ds, wt, d, p = _dir_samples(mi, em, (0.0, 0.0, 0.02), 1000, seed=0)
    assert np.all(wt == 0)
    pdf = np.array(ds.pdf)
    assert np.all(np.isfinite(pdf)) and np.all(np.isfinite(p))
    assert np.all(np.isfinite(np.array(em.pdf_direction(it, ds))))
    ro, rd, rw = _rays(mi, em, 1000, seed=0)
    assert np.all(rw == 0) and np.all(np.isfinite(ro)) and np.all(np.isfinite(rd))


def test_emitter_dict_geometry_and_file(mi, tmp_path):
    from nearfield.modelfile import save_model
    model = replace(random_model("B", seed=9, channels=("R", "G", "B")), pose=_pose(1))
    d = E.emitter_dict(model)
    assert d["type"] == "rectangle" and d["emitter"]["type"] == E.PLUGIN_NAME
    Ms = np.array(d["to_world"].matrix)
    Me = np.array(d["emitter"]["to_world"].matrix)
    np.testing.assert_allclose(Me, model.pose, atol=1e-6)
    cu, cv, hu, hv = E.support_rectangle(model)
    g, b = model.geometry.grid, model.basis.support
    assert np.isclose(cu - hu, g.u0 - b * g.h_u) and np.isclose(cv + hv, g.v0 + (g.n_v - 1 + b) * g.h_v)
    corner = Ms @ np.array([1.0, 1.0, 0.0, 1.0])
    np.testing.assert_allclose(corner, model.pose @ [cu + hu, cv + hv, model.geometry.z_s, 1.0], atol=1e-6)
    # a scene built from the model file evaluates like the model
    path = save_model(model, tmp_path / "m.exr")
    d2 = E.emitter_dict(str(path))
    assert d2["emitter"]["model"] == str(path)
    em = _emitter(mi, str(path))
    o, w = _random_rays(model, 300, seed=4)
    ref = model.radiance(o, w)
    got = _eval(mi, em, _world(model.pose, o), _world(model.pose, w, 0))
    np.testing.assert_allclose(got.T, ref, atol=2e-5 * np.abs(ref).max())
    with pytest.raises(ConfigError):
        E.emitter_dict(model, np.diag([2.0, 2.0, 2.0, 1.0]))


def test_alias_table():
    rng = np.random.default_rng(0)
    w = rng.random(50) * (rng.random(50) > 0.3)
    prob, alias, total = E.alias_table(w)
    p = prob / len(w)
    np.add.at(p, alias, (1 - prob) / len(w))
    np.testing.assert_allclose(p, w / w.sum(), atol=1e-12)
    assert total == pytest.approx(w.sum())
    prob, alias, total = E.alias_table(np.zeros(4))
    assert total == 0 and np.all(prob == 1)


def test_direct_render_with_path_integrator(mi):
    """A camera looking straight at the source sees L̂ (path integrator, 1 spp per pixel
    centre, box filter)."""
    model = random_model("B", seed=2, channels=("R", "G", "B"))
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "path", "max_depth": 2},
        "sensor": {"type": "perspective", "fov": 20.0,
                   "to_world": mi.ScalarTransform4f().look_at([0.0, 0.0, 0.2], [0, 0, 0], [0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 64}},
        "source": E.emitter_dict(model)})
    img = np.array(mi.render(scene, seed=1))
    assert np.all(np.isfinite(img)) and np.abs(img).max() > 0
    # mean over the image equals the model's radiance averaged over the same rays
    sensor = scene.sensors()[0]
    rng = np.random.default_rng(0)
    n = 65536
    ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(_f(mi, rng.random(n)), _f(mi, rng.random(n))),
                               mi.Point2f(0.5, 0.5))
    o, dd = np.array(ray.o).T, np.array(ray.d).T
    a = -o[:, 2] / dd[:, 2]
    y = o + a[:, None] * dd
    ref = model.radiance(y, -dd)
    ref = np.where(np.all(np.abs(y[:, :2]) < 1.0, axis=1)[:, None], ref, 0.0).mean(axis=0)
    got = img.reshape(-1, 3).mean(axis=0)
    tol = 5 * np.abs(model.radiance(y, -dd)).std(axis=0) / np.sqrt(16 * 16 * 64) + 1e-6
    assert np.all(np.abs(got - ref) < tol), (got, ref)


def test_plugin_is_registered_by_import_mitsuba(tmp_path):
    """A plain scene dict can name the plugin once nearfield has set the variant."""
    import nearfield
    from nearfield.backend import import_mitsuba
    from nearfield.modelfile import save_model
    from conftest import random_model
    mi = import_mitsuba(None)
    m = random_model("B", channels=("R", "G", "B"))
    path = save_model(m, tmp_path / "m.exr")
    shape = mi.load_dict({"type": "rectangle",
                          "emitter": {"type": "nearfield_lightfield", "model": str(path)}})
    assert shape.emitter() is not None and nearfield.load_model(path).coefficients.shape == m.coefficients.shape


@pytest.mark.parametrize("render_first", [True, False])
def test_importing_the_render_stage_registers_the_plugin(tmp_path, render_first):
    """The core knows no plugin: importing nearfield.render registers it, whether the
    variant is set before or after (a fresh interpreter, so nothing else registered it)."""
    import subprocess
    import sys
    from nearfield.modelfile import save_model
    path = save_model(random_model("B", channels=("R", "G", "B")), tmp_path / "m.exr")
    steps = ["import nearfield.render", "mi = import_mitsuba(None)"]
    code = "\n".join(["from nearfield.backend import import_mitsuba",
                      *(steps if render_first else steps[::-1]),
                      "from nearfield.render.emitter import PLUGIN_NAME",
                      f"shape = mi.load_dict({{'type': 'rectangle', 'emitter': {{'type': PLUGIN_NAME, "
                      f"'model': {str(path)!r}}}}})",
                      "print(type(shape.emitter()).__name__)"])
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "LightFieldEmitter"


def _ld_fraction_below(mi, em, model, kind, spp, groups, seed, fresh_independent=False):
    """Estimate of the flux emitted from u < a (a inside the grid) from ``groups``
    sequences of ``spp`` particles, as Mitsuba's ptracer draws them (sample1, sample2,
    sample3 in that order from the sensor's sampler, one sequence per pixel): (estimate,
    standard deviation of one particle's contribution, a)."""
    g = model.geometry.grid
    a = g.u0 + 0.8 * g.h_u
    smp = mi.load_dict({"type": kind, "sample_count": spp})
    smp.set_samples_per_wavefront(spp)
    smp.seed(seed, groups * spp)
    s1, s2, s3 = smp.next_1d(), smp.next_2d(), smp.next_2d()
    if fresh_independent:
        s1 = _f(mi, np.random.default_rng(seed + 1000).random(groups * spp))
    ray, w = em.sample_ray(0.0, s1, s2, s3)
    u = np.array(ray.o)[0]
    f = np.array(w)[0] * (u < a)
    return float(f.mean()), float(f.std()), a


def test_sample_ray_keeps_low_discrepancy_through_the_choice(mi):
    """The alias remainder placing u keeps ldsampler's stratification through the discrete
    choice: the flux from u < a (exact: Σ L·h²A·F((a − c_i)/h)) from 64 sequences of 256
    particles, over 16 seeds. The independent sampler's relative RMS error is that of
    N = 16384 independent particles, σ/√N with σ their spread: its square over 16 seeds is
    σ²/N · χ²₁₆/16, inside the χ²₁₆ quantiles at 5e-5 and 1 − 5e-5. The requirement on the
    sample reuse: ldsampler's error at least 4× below that (Monte Carlo's 1/√N against a
    stratified sequence's faster rate), and 2.5× below the same ldsampler run with u from a
    fresh number (the next LD dimension, or an independent one). A model of 6 measures:
    the gain needs sequences much longer than the alias table (on a 72-measure model at
    256 spp it shrinks to ~0.5 and reuse ≈ fresh)."""
    model = random_model("A", seed=4, n_s=1, n_t=1)          # signed, 3×2 measures
    g = model.geometry.grid
    ems = {r: mi.load_dict(E.emitter_dict(model, sample_reuse=r)).emitter() for r in (True, False)}
    a = g.u0 + 0.8 * g.h_u
    F = model.basis.cdf((a - g.centre(np.arange(g.n_u), 0)[0]) / g.h_u)
    exact = float((model.coefficients[..., 0].sum(axis=(1, 2, 3)) * F).sum()
                  * g.cell_area * model.geometry.pixels.cell_area)
    spp, groups, seeds = 256, 64, 16

    def rmse(reuse, kind, fresh=False):
        runs = [_ld_fraction_below(mi, ems[reuse], model, kind, spp, groups, s, fresh) for s in range(seeds)]
        e = np.array([r[0] for r in runs])
        return float(np.sqrt(np.mean((e / exact - 1.0) ** 2))), float(np.mean([r[1] for r in runs]))
    (ld, _), (indep, sigma) = rmse(True, "ldsampler"), rmse(True, "independent")
    fresh_ld, fresh_indep = rmse(False, "ldsampler")[0], rmse(False, "ldsampler", fresh=True)[0]
    expected = (sigma / exact) ** 2 / (spp * groups)
    lo, hi = stats.chi2.ppf([5e-5, 1 - 5e-5], seeds) / seeds
    assert lo * expected <= indep ** 2 <= hi * expected, (indep, np.sqrt(expected))
    assert ld < 0.25 * indep, (ld, indep)
    assert ld < 0.4 * min(fresh_ld, fresh_indep), (ld, fresh_ld, fresh_indep)


@pytest.mark.parametrize("kind", ["exact", "shift_invariant"])
def test_integrators_agree_with_zero_energy_measures(mi, kind):
    """A signed RGB model with one all-zero image (a zero-energy measure) lighting a wall
    and a floor: path, volpath and ptracer (max_depth 3, so one interreflection) give
    finite images whose means agree within 5σ (σ from the spread over 4 seeds)."""
    model = random_model("B", seed=8, channels=("R", "G", "B"))
    c = model.coefficients.copy()
    c[0, 0] = 0.0
    model = replace(model, coefficients=c)
    if kind == "shift_invariant":
        model = model.to_shift_invariant()
    T = mi.ScalarTransform4f
    def white(r):
        return {"type": "diffuse", "reflectance": {"type": "rgb", "value": [r, r, r]}}
    means = {}
    for integ in ("path", "volpath", "ptracer"):
        scene = mi.load_dict({
            "type": "scene", "integrator": {"type": integ, "max_depth": 3, "rr_depth": 3},
            "sensor": {"type": "perspective", "fov": 60.0,
                       "to_world": T().look_at([0.06, 0.0, -0.01], [0.0, 0.0, 0.05], [0, 1, 0]),
                       "film": {"type": "hdrfilm", "width": 16, "height": 12, "rfilter": {"type": "box"}},
                       "sampler": {"type": "independent", "sample_count": 64}},
            "wall": {"type": "rectangle", "flip_normals": True, "bsdf": white(0.8),
                     "to_world": T().translate([0, 0, 0.05]).scale(0.1)},
            "floor": {"type": "rectangle", "bsdf": white(0.7),
                      "to_world": T().translate([0, -0.03, 0.05]).rotate([1, 0, 0], -90).scale(0.1)},
            "source": E.emitter_dict(model)})
        m = []
        for s in range(4):
            img = np.array(mi.render(scene, seed=s))
            assert np.all(np.isfinite(img))
            m.append(img.mean())
        means[integ] = (np.mean(m), np.std(m, ddof=1) / 2.0)
    (a, sa) = means["path"]
    assert a > 0 and sa < 0.05 * a, means      # resolves a few-% disagreement
    for integ in ("volpath", "ptracer"):
        b, sb = means[integ]
        assert abs(a - b) < 5 * np.hypot(sa, sb) + 1e-4 * abs(a), (integ, means)
