"""Scene files (render/scene.py), Mitsuba renders of models (render/mitsuba_render.py) and of
their original sources (app/truth_render.py, acquire/truth.py) and the ``nearfield render`` verb."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from nearfield.acquire.truth import RecordedKernel
from nearfield.app.cli import main
from nearfield.app.truth_render import render_truth
from nearfield.errors import ConfigError
from nearfield.io import read_image
from nearfield.render import mitsuba_render as R
from nearfield.render.scene import SPHERE_TRIANGLES, load_scene, mesh_triangle_count

ROOT = Path(__file__).resolve().parents[2]
SCENES = ROOT / "configs" / "scenes"
DATASETS = ROOT / "datasets_synthetic"
F32_EPS = float(np.finfo(np.float32).eps)

#: one-sided Z-tests of the Monte Carlo checks below: a check fails by chance with
#: probability ≤ 3e-5 (normal tail beyond 4σ)
Z = 4.0
#: Relative L2 error a committed ci model must reach in the room against its source's truth
#: render, the render noise removed (:func:`_model_error`). This is a requirement on the
#: model's own, systematic error — the price of its coarse grid and cells — not a Monte Carlo
#: quantity, so no sample count gives it; the noise of its estimate is what the Z·s term of
#: each check allows for.
ROOM_TOL = 0.05
#: the same for the reflector flashlight's 5×5×32² model, whose mirror images the 0.8 mm bulb
#: into structure finer than its cells
FLASHLIGHT_TOL = 0.15
#: relative difference of the image means (model vs truth) a ci model must reach: its flux
#: error in the room, a requirement like ROOM_TOL
MEAN_TOL = 0.05


def _model_error(imgs, refs) -> tuple[float, float]:
    """(ê², s): the squared relative L2 distance ‖M − T‖²/‖T‖² between the expectations M of
    the renders ``imgs`` and T of the renders ``refs``, the render noise removed, and its
    standard error. Pair k (imgs[k], refs[k]) is rendered with seed k: a same-seed pair shares
    its sample sequences, so its difference D_k = Δ + n_k is less noisy than either render.

    Per pixel, with a = (D₀ + D₁)/2 and b = (D₀ − D₁)/2: the noises n₀, n₁ of the two seeds are
    independent with equal variance σ², so E[a²] = Δ² + σ²/2 = E[b²] + Δ², and
    q_p = Σ_channels (a² − b²) is an unbiased estimate of pixel p's Σ Δ². Pixels are
    independent (box pixel filter: each camera sample lands in one pixel), so
    ê² = Σ_p q_p / ‖T̄‖² has the standard error s = √(Σ_p q_p²) / ‖T̄‖² (E[q²] ≥ Var q: s is
    conservative, more so where Δ is large). The norm of the mean reference T̄ exceeds ‖T‖ by
    a fraction of its relative noise² (< 1 % here)."""
    d0, d1 = (np.asarray(i, np.float64) - np.asarray(r, np.float64) for i, r in zip(imgs, refs))
    a, b = 0.5 * (d0 + d1), 0.5 * (d0 - d1)
    q = (a * a - b * b).sum(axis=-1)
    t2 = float(np.sum((0.5 * (np.asarray(refs[0]) + np.asarray(refs[1]))) ** 2))
    return float(q.sum()) / t2, float(np.sqrt(np.sum(q * q))) / t2


def _mean_difference(imgs, refs) -> tuple[float, float]:
    """(δ, s): the relative difference Σā/ΣT̄ of the image sums of the renders ``imgs`` and
    ``refs`` (pairs and seeds as in :func:`_model_error`; ā = (D₀ + D₁)/2), and its standard
    error √(Σ_p b_p²)/ΣT̄ with b_p = Σ_channels (D₀ − D₁)/2: E[b_p²] = Var(Σ_channels ā_p)
    for independent seeds of equal variance, and pixels are independent."""
    d0, d1 = (np.asarray(i, np.float64) - np.asarray(r, np.float64) for i, r in zip(imgs, refs))
    total = float(np.sum(0.5 * (np.asarray(refs[0]) + np.asarray(refs[1]))))
    b = 0.5 * (d0 - d1).sum(axis=-1)
    return float(np.sum(0.5 * (d0 + d1))) / total, float(np.sqrt(np.sum(b * b))) / total


@pytest.fixture(scope="module")
def projector(tmp_path_factory):
    """(dataset copy, processed model file) of datasets_synthetic/slide_projector_A."""
    from nearfield.process.pipeline import process_dataset
    ds = tmp_path_factory.mktemp("render") / "slide_projector_A"
    shutil.copytree(DATASETS / "slide_projector_A", ds)
    return ds, process_dataset(ds).model_path


@pytest.fixture(scope="module")
def small_scene(tmp_path_factory):
    """room.toml at 32×24 pixels (through ``extends``)."""
    p = tmp_path_factory.mktemp("scene") / "small.toml"
    p.write_text(f'extends = "{(SCENES / "room.toml").as_posix()}"\n[camera]\nwidth = 32\nheight = 24\n')
    return p


def _write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


BASE = """
[camera]
position = [0, 1, 0]
look_at = [0, 1, 3]
width = 8
height = 6
[light]
position = [0, 1, 0.5]
direction = [0, 0, 1]
"""


# -- scene files ------------------------------------------------------------------------

def test_room_scenes_load_with_their_triangle_budgets():
    room, detailed = load_scene(SCENES / "room.toml"), load_scene(SCENES / "room_detailed.toml")
    assert abs(room.triangle_count() - 500) <= 100
    assert abs(detailed.triangle_count() - 8000) <= 1600
    assert detailed.triangle_count() == room.triangle_count() + 3 * 2400
    assert len(detailed.objects) == len(room.objects) + 3   # extends keeps the base objects
    assert (room.camera.width, room.camera.height) == (160, 120)
    # the light looks along +z from near the back wall toward the far wall ~3 m away
    L = room.light
    np.testing.assert_allclose(L[:3, :3], np.eye(3), atol=1e-12)
    far = next(o for o in room.objects if o.name == "far wall")
    assert 2.0 < far.to_world[2, 3] - L[2, 3] < 3.5


def test_scene_dict_loads_in_mitsuba(mi):
    s = load_scene(SCENES / "room_detailed.toml")
    d = s.to_mitsuba(mi, {}, integrator="path", max_depth=3, spp=4)
    assert d["sensor"]["film"]["rfilter"] == {"type": "box"}
    scene = mi.load_dict(d)
    assert len(scene.shapes()) == len(s.objects)
    mesh_faces = sum(sh.face_count() for sh in scene.shapes() if sh.is_mesh())
    # rectangles, cubes and the three tori are meshes in Mitsuba (the spheres are exact)
    assert mesh_faces == s.triangle_count() - 2 * SPHERE_TRIANGLES


def test_light_pose_forms(tmp_path):
    a = load_scene(_write(tmp_path, BASE + "up = [0, 1, 0]\n[[objects]]\ntype = 'cube'\n"))
    b = load_scene(_write(tmp_path, BASE.replace("direction = [0, 0, 1]", "look_at = [0, 1, 7]")
                          + "[[objects]]\ntype = 'cube'\n", "b.toml"))
    np.testing.assert_allclose(a.light, b.light)
    m = np.array([[0, 0, 1, 1], [0, 1, 0, 2], [-1, 0, 0, 3], [0, 0, 0, 1.0]])
    text = BASE.split("[light]")[0] + f"[light]\nmatrix = {m.tolist()}\n[[objects]]\ntype = 'sphere'\n"
    np.testing.assert_allclose(load_scene(_write(tmp_path, text, "c.toml")).light, m)
    # look_at with direction: +x axis is up × z, +y completes the frame
    L = load_scene(_write(tmp_path, BASE.replace("direction = [0, 0, 1]", "direction = [1, 0, 0]")
                          + "[[objects]]\ntype = 'cube'\n", "d.toml")).light
    np.testing.assert_allclose(L[:3, 2], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(L[:3, 1], [0, 1, 0], atol=1e-12)


def test_object_transform_and_materials(tmp_path):
    text = BASE + """
[[objects]]
type = "rectangle"
translate = [1, 2, 3]
rotate = [[0, 0, 1, 90]]
scale = [2, 3, 1]
material = { type = "roughplastic", reflectance = [0.1, 0.2, 0.3], alpha = 0.25 }
[[objects]]
type = "sphere"
scale = 0.5
material = { type = "glossy", reflectance = [0.9, 0.9, 0.9], alpha = 0.1 }
"""
    s = load_scene(_write(tmp_path, text))
    M = s.objects[0].to_world
    np.testing.assert_allclose(M @ [1, 0, 0, 1], [1, 4, 3, 1], atol=1e-12)   # x → y, scaled 2
    np.testing.assert_allclose(M @ [0, 1, 0, 1], [-2, 2, 3, 1], atol=1e-12)  # y → −x, scaled 3
    assert s.objects[0].material.to_mitsuba()["bsdf"]["type"] == "roughplastic"
    assert s.objects[1].material.to_mitsuba()["bsdf"]["type"] == "roughconductor"
    np.testing.assert_allclose(np.diag(s.objects[1].to_world)[:3], 0.5)
    assert s.triangle_count() == 2 + SPHERE_TRIANGLES


@pytest.mark.parametrize("extra, key", [
    ("colour = 1\n", "s.toml: colour: unknown key"),
    ("[[objects]]\ntype = 'cube'\nshininess = 3\n", "s.toml: objects[0].shininess: unknown key"),
    ("[[objects]]\ntype = 'cube'\nmaterial = { type = 'diffuse', albedo = 0.5 }\n",
     "s.toml: objects[0].material.albedo: unknown key"),
    ("[[objects]]\ntype = 'cone'\n", "s.toml: objects[0].type: must be one of"),
    ("[[objects]]\ntype = 'cube'\nmaterial = { type = 'diffuse', reflectance = [2, 0, 0] }\n",
     "objects[0].material.reflectance: must lie in [0, 1]"),
    ("[[objects]]\ntype = 'mesh'\nfile = 'missing.obj'\n", "objects[0].file: mesh file"),
    ("[[objects]]\ntype = 'cube'\nrotate = [[0, 0, 1]]\n", "objects[0].rotate[0]: expected"),
    ("", "s.toml: objects: a scene needs at least one object"),
])
def test_strict_errors_name_file_and_key(tmp_path, extra, key):
    with pytest.raises(ConfigError, match=None) as e:
        load_scene(_write(tmp_path, BASE + extra if not extra.startswith("colour") else extra + BASE))
    assert key in str(e.value)


def test_light_and_camera_errors(tmp_path):
    with pytest.raises(ConfigError, match=r"light.look_at: give exactly one"):
        load_scene(_write(tmp_path, BASE + "look_at = [0, 0, 1]\n[[objects]]\ntype = 'cube'\n"))
    bad = BASE.split("[light]")[0] + "[light]\nmatrix = [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n"
    with pytest.raises(ConfigError, match=r"light.matrix: must be rigid"):
        load_scene(_write(tmp_path, bad + "[[objects]]\ntype = 'cube'\n"))
    with pytest.raises(ConfigError, match=r"camera.width: missing required key"):
        load_scene(_write(tmp_path, BASE.replace("width = 8\n", "") + "[[objects]]\ntype = 'cube'\n"))
    with pytest.raises(ConfigError, match="scene file not found"):
        load_scene(tmp_path / "nope.toml")


def test_mesh_triangle_counts(tmp_path):
    assert mesh_triangle_count(SCENES / "meshes" / "torus.obj") == 2400
    obj = _write(tmp_path, "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\nf 1 2 3\n", "q.obj")
    assert mesh_triangle_count(obj) == 3
    ply = tmp_path / "t.ply"
    ply.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
                    b"element face 7\nproperty list uchar int vertex_indices\nend_header\n")
    assert mesh_triangle_count(ply) == 7


def test_make_meshes_reproduces_the_committed_file(tmp_path, monkeypatch):
    import importlib.util
    spec = importlib.util.spec_from_file_location("make_meshes", SCENES / "make_meshes.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    monkeypatch.setattr(mod, "HERE", tmp_path)
    mod.main()
    assert (tmp_path / "meshes" / "torus.obj").read_bytes() == (SCENES / "meshes" / "torus.obj").read_bytes()


# -- renders ----------------------------------------------------------------------------

def test_model_render_is_finite_and_lit(projector, small_scene):
    _, model = projector
    img = R.render_model(model, small_scene, spp=16, seed=0)
    assert img.shape == (24, 32, 3)
    assert np.all(np.isfinite(img))
    assert img.mean() > 0 and img.max() > 10 * img.mean()   # the projected slide stands out
    # signed model: negative (noise) contributions are a small part of the light
    assert -img[img < 0].sum() < 0.05 * img[img > 0].sum()


def _mean_and_sigma(render, n_pass, **kw):
    """Image mean over ``n_pass`` independent passes and its standard error (per-pass spread)."""
    m = np.array([render(seed=s, **kw).mean() for s in range(n_pass)])
    return m.mean(), m.std(ddof=1) / np.sqrt(n_pass)


@pytest.mark.slow
def test_path_and_ptracer_agree(projector, small_scene):
    """Image means of path, volpath and ptracer agree within Z = 4σ with interreflections
    (max_depth 8); σ of each mean is the standard error from the spread of its independent
    passes (16 / 8 / 4 passes of 64 spp), and each σ is held below 1 % of its mean, so no
    difference beyond Z·√2 ≈ 6 % can pass. ptracer runs without Russian roulette (mitsuba_render): Mitsuba's
    roulette scales with the emitter weight, so its particles (weight ≈ flux ≈ 1e-4 W) would
    die past rr_depth and leave a heavy-tailed, biased mean that a spread-based σ can miss;
    the negation test below catches a roulette deterministically."""
    _, model = projector
    kw = dict(spp=64, max_depth=8)

    def render(integ, **k):
        return R.render_model(model, small_scene, integrator=integ, **kw, **k)
    a, sa = _mean_and_sigma(lambda **k: render("path", **k), 16)
    b, sb = _mean_and_sigma(lambda **k: render("ptracer", **k), 8)
    c, sc = _mean_and_sigma(lambda **k: render("volpath", **k), 4)
    assert sb < 0.01 * b and sa < 0.01 * a        # the test resolves a 6 % difference
    assert abs(a - b) < Z * np.hypot(sa, sb), (a, sa, b, sb)
    assert abs(a - c) < Z * np.hypot(sa, sc), (a, sa, c, sc)


def test_signed_model_renders_linearly_with_ptracer(projector, small_scene):
    """A model and its negation give exactly opposite ptracer images at max_depth 8 (same
    seed, same samples: the alias table is over |E|): no roulette drops the negative
    particles (Mitsuba's q = min(max(throughput), 0.95) is < 0 for them). The model is
    scaled to 1 W so that positive particles would survive roulette: with it on, the
    negated image came out 3 % dimmer."""
    _, model_path = projector
    from dataclasses import replace
    from nearfield.modelfile import load_model
    model = load_model(model_path)
    model = replace(model, coefficients=model.coefficients / model.flux().mean())
    neg = replace(model, coefficients=-model.coefficients)
    kw = dict(integrator="ptracer", spp=16, max_depth=8, seed=3)
    a = R.render_model(model, small_scene, **kw)
    b = R.render_model(neg, small_scene, **kw)
    assert a.mean() > 0
    np.testing.assert_allclose(b, -a, rtol=1e-5, atol=1e-6 * np.abs(a).max())


def test_truth_render_matches_model_render(projector, small_scene):
    """Same scene lit by the original slide projector, model and truth rendered with seeds 0
    and 1 (32 spp): the model's error in the room, the render noise removed
    (:func:`_model_error`), is within ROOM_TOL, up to Z times its standard error. A render of
    the wrong pose, scale or slide orientation is off by far more than that noise."""
    ds, model = projector
    truth = [render_truth(ds, small_scene, spp=32, seed=s) for s in (0, 1)]
    img = [R.render_model(model, small_scene, spp=32, seed=s) for s in (0, 1)]
    assert min(t.mean() for t in truth) > 0 and min(i.mean() for i in img) > 0
    e2, s = _model_error(img, truth)
    assert e2 <= ROOM_TOL ** 2 + Z * s, (e2, s)
    np.testing.assert_allclose(R.compare(img[0], truth[0])[1], img[0] - truth[0])


def test_recorded_kernel_keeps_exactly_the_recorded_rays(mi):
    """The mask of render_truth(recorded_only=True), on hand-made rays: S at z = 0, M at
    z = 1, 2×1 positions (h = 0.1, centres u = ∓0.05), support ±0.1·1 (bell). Setup B (one
    screen |s|, |t| ≤ 0.5): S box u ∈ [−0.15, 0.15], |v| ≤ 0.1. Setup A (a 0.2-wide sensor
    centred under each position): a ray through position 0's support that lands under
    position 1's sensor only is not recorded."""
    import drjit as dr
    from nearfield.geometry import Grid, PixelMapping, TwoPlaneGeometry

    class Unit:                                   # radiance 1 everywhere
        def emitted(self, p, index, w, sampler=None, active=True):
            return mi.Color3f(1.0)

    grid = Grid.centred(2, 1, 0.1)
    # (origin on S, point on M) of each ray; expected for B and for A
    rays = [((0.0, 0.0), (0.0, 0.0), True, True),        # on axis
            ((0.14, 0.0), (0.14, 0.0), True, True),      # inside position 1's support (≤ 0.15)
            ((0.16, 0.0), (0.16, 0.0), False, False),    # past every support on S
            ((0.0, 0.11), (0.0, 0.11), False, False),    # past the support in v
            ((0.0, 0.0), (0.49, 0.0), True, False),      # B: on the screen; A: under no sensor
            ((0.0, 0.0), (0.51, 0.0), False, False),     # past the screen
            ((-0.12, 0.0), (0.1, 0.0), True, False)]     # A: only position 0 covers u = −0.12,
    #                                                      but M = 0.1 lies under sensor 1 only
    p0 = mi.Point3f([r[0][0] for r in rays], [r[0][1] for r in rays], 0.0)
    q = mi.Point3f([r[1][0] for r in rays], [r[1][1] for r in rays], 1.0)
    w = dr.normalize(q - p0)
    p = p0 - 0.01 * w                             # the source sits a little before S
    for k, (px, col) in enumerate(((PixelMapping.fixed(grid, 10, 10, 0.1), 2),
                                   (PixelMapping.moving(grid, 2, 2, 0.1), 3))):
        kern = RecordedKernel(mi, Unit(), TwoPlaneGeometry(0.0, 1.0, grid, px), 1.0)
        assert len(kern.boxes) == (1 if k == 0 else 2)
        got = np.asarray(kern.emitted(p, mi.UInt32(0), w).x) > 0.5
        assert got.tolist() == [r[col] for r in rays], ("B", "A")[k]
        back = kern.emitted(p, mi.UInt32(0), -w).x   # rays leaving backwards: never recorded
        assert not np.any(np.asarray(back))


@pytest.fixture(scope="module")
def led(tmp_path_factory):
    """(dataset copy, processed model file) of datasets_synthetic/led_cluster_B."""
    from nearfield.process.pipeline import process_dataset
    ds = tmp_path_factory.mktemp("render") / "led_cluster_B"
    shutil.copytree(DATASETS / "led_cluster_B", ds)
    return ds, process_dataset(ds).model_path


def test_led_room_error_is_the_unrecorded_light(led, projector, small_scene):
    """The LED cluster's room error (~31 % in the study) is light its acquisition never
    saw: the 40 cm screen at 30 cm records ±34°, its cos⁴ lobes and the recessed
    Lambertian LED send 43 % of the flux beyond (numpy Monte Carlo of the source, 2e6 rays
    per LED). Full truth, truth restricted to the recorded rays and model, each rendered
    with seeds 0 and 1 (64 spp):

    * the restricted truth follows the full truth's paths (same seed, the emission of the
      unrecorded rays zeroed), so it is nowhere brighter, up to float32 round-off;
    * against it the model is within ROOM_TOL (noise removed, :func:`_model_error`; a pose
      mismatch between render_model and render_truth would break it), while the full truth
      lies beyond ROOM_TOL from both the model and the restricted truth, by more than Z
      standard errors.

    The recorded share of the room's light (≈ 0.75 here) is not pinned: it depends on where
    the room's walls catch the wide lobes, and nothing independent of this renderer gives
    it; test_recorded_kernel_keeps_exactly_the_recorded_rays checks the restriction ray by
    ray. The slide projector (setup A, per-position sensor boxes) loses nothing to it."""
    ds, model = led
    spp, depth = 64, 8
    full = [render_truth(ds, small_scene, spp=spp, seed=s, max_depth=depth) for s in (0, 1)]
    rec = [render_truth(ds, small_scene, spp=spp, seed=s, max_depth=depth, recorded_only=True)
           for s in (0, 1)]
    img = [R.render_model(model, small_scene, spp=spp, seed=s, max_depth=depth) for s in (0, 1)]
    # a pixel's float32 film sum takes ≤ spp·max_depth non-negative terms: the restricted sum
    # (the same terms, some zeroed) exceeds the full one by at most that many ε of it
    for f, r in zip(full, rec):
        assert np.all(r <= f * (1 + spp * depth * F32_EPS)), float(np.max(r - f))
    e2, s = _model_error(img, rec)
    assert e2 <= ROOM_TOL ** 2 + Z * s, ("model vs recorded", e2, s)
    for name, imgs in (("model", img), ("recorded", rec)):
        e2, s = _model_error(imgs, full)
        assert e2 >= ROOM_TOL ** 2 + Z * s, (name + " vs full", e2, s)
    pds, _ = projector
    p_full = render_truth(pds, small_scene, spp=16, seed=0, max_depth=depth)
    p_rec = render_truth(pds, small_scene, spp=16, seed=0, max_depth=depth, recorded_only=True)
    assert p_full.mean() > 0
    # the same non-negative terms in the same order, every one kept: equal up to round-off
    np.testing.assert_allclose(p_rec, p_full, rtol=16 * depth * F32_EPS, atol=0)
    with pytest.raises(ConfigError, match="recorded_only"):
        render_truth(DATASETS / "flashlight_A", small_scene, spp=1, recorded_only=True)


def test_truth_point_source_and_missing_config(small_scene, tmp_path):
    # the dataset carries its IES file (inputs/), so it renders from the folder alone
    img = render_truth(DATASETS / "goniometric_A", small_scene, spp=4, seed=0, max_depth=2)
    assert np.all(np.isfinite(img)) and img.max() > 0
    with pytest.raises(ConfigError, match="no config.toml"):
        render_truth(small_scene.parent, small_scene, spp=4)


def test_flashlight_truth_matches_its_model(small_scene, tmp_path):
    """The reflector flashlight's own mirror, bulb and glass in the room (ptracer, mm source
    frame) against its processed 5×5×32² model (ptracer), seeds 0 and 1 at 32 spp: the
    model's error in the room, noise removed (:func:`_model_error`), is within
    FLASHLIGHT_TOL, and the image means agree within MEAN_TOL (:func:`_mean_difference`),
    each up to Z standard errors."""
    from nearfield.process.pipeline import process_dataset
    ds = tmp_path / "flashlight_A"
    shutil.copytree(DATASETS / "flashlight_A", ds)
    model = process_dataset(ds).model_path
    spp, depth = 32, 8
    kw = dict(integrator="ptracer", spp=spp, max_depth=depth)
    truth = [render_truth(ds, small_scene, seed=s, **kw) for s in (0, 1)]
    img = [R.render_model(model, small_scene, seed=s, **kw) for s in (0, 1)]
    for t in truth:
        assert np.all(np.isfinite(t)) and t.min() >= 0 and t.mean() > 0
    e2, s = _model_error(img, truth)
    assert e2 <= FLASHLIGHT_TOL ** 2 + Z * s, (e2, s)
    delta, s = _mean_difference(img, truth)
    assert abs(delta) <= MEAN_TOL + Z * s, (delta, s)
    # the default integrator (path) is replaced by ptracer for this source: the same image,
    # up to the order of ptracer's float32 atomic splats into the film, which follows the
    # threads. Reordering a sum of n non-negative float32 terms changes it by a random walk
    # of ~√n·ε of it; n ≤ every splat of the render (spp × pixels × max_depth), Z of those
    c = load_scene(small_scene).camera
    n = spp * c.width * c.height * depth
    again = render_truth(ds, small_scene, spp=spp, seed=0, max_depth=depth)
    np.testing.assert_allclose(again, truth[0], rtol=Z * np.sqrt(n) * F32_EPS, atol=0)


def test_argument_checks_and_compare(projector, small_scene):
    _, model = projector
    with pytest.raises(ConfigError, match="integrator must be one of"):
        R.render_model(model, small_scene, integrator="bdpt")
    with pytest.raises(ConfigError, match="spp must be"):
        R.render_model(model, small_scene, spp=0)
    with pytest.raises(ConfigError, match="shapes"):
        R.compare(np.zeros((2, 2, 3)), np.ones((2, 3, 3)))
    with pytest.raises(ConfigError, match="black"):
        R.compare(np.ones((2, 2, 3)), np.zeros((2, 2, 3)))
    rel, _ = R.compare(np.full((2, 2, 3), 1.1), np.ones((2, 2, 3)))
    assert rel == pytest.approx(0.1)
    png = R.tonemap_srgb(np.array([[[0.0, 0.5, 1.0], [2.0, -1.0, np.nan]]]))
    assert png.dtype == np.uint8 and png.shape == (1, 2, 3)


# -- CLI --------------------------------------------------------------------------------

def test_cli_render_writes_exr_png_and_compares_last(projector, small_scene, tmp_path):
    ds, model = projector
    run = CliRunner().invoke
    out = tmp_path / "a.exr"
    r = run(main, ["render", str(model), "--scene", str(small_scene), "--spp", "8", "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert out.is_file() and out.with_suffix(".png").is_file()
    img = read_image(out)
    assert img.shape == (24, 32, 3) and read_image(out.with_suffix(".png")).dtype == np.uint8
    out2 = tmp_path / "b.exr"
    r = run(main, ["render", str(model), "--scene", str(small_scene), "--spp", "8", "--seed", "1",
                   "--integrator", "ptracer", "--max-depth", "3", "--compare", str(out), "-o", str(out2)])
    assert r.exit_code == 0, r.output
    last = r.output.strip().splitlines()[-1]
    assert last.startswith("relative L2 error ") and last.endswith("%")
    err = read_image(tmp_path / "b_error.exr")
    np.testing.assert_allclose(err, read_image(out2) - img, atol=1e-6)
    r = run(main, ["render", str(model), "--scene", str(small_scene), "--spp", "4", "--truth", str(ds),
                   "-o", str(tmp_path / "t.exr")])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "t_truth.exr").is_file() and (tmp_path / "t_error.exr").is_file()
    assert r.output.strip().splitlines()[-1].startswith("relative L2 error ")


def test_cli_render_errors(projector, small_scene, tmp_path):
    _, model = projector
    run = CliRunner().invoke
    r = run(main, ["render", str(model), "--scene", str(small_scene), "--backend", "gl",
                   "--option", "bogus=1", "-o", str(tmp_path / "x.exr")])
    assert r.exit_code == 2 and "bogus" in r.output, r.output
    assert len(r.output.strip().splitlines()) == 1
    r = run(main, ["render", str(model), "--scene", str(small_scene), "--recorded-only",
                   "-o", str(tmp_path / "x.exr")])
    assert r.exit_code == 2 and "add --truth DATASET" in r.output, r.output
    bad = _write(tmp_path, BASE + "[[objects]]\ntype = 'cube'\nfoo = 1\n")
    r = run(main, ["render", str(model), "--scene", str(bad), "-o", str(tmp_path / "x.exr")])
    assert r.exit_code == 2 and "objects[0].foo: unknown key" in r.output
    assert len(r.output.strip().splitlines()) == 1
    r = run(main, ["render", str(model), "--scene", str(small_scene), "-o", str(tmp_path / "x.png")])
    assert r.exit_code == 2 and "*.exr" in r.output
    assert not (tmp_path / "x.exr").exists()
