"""GPU renderer (render/gl): accuracy against Mitsuba's direct lighting and against
the model's exact irradiance, the sRGBE shader codec, determinism, options, the CLI.

Images are tiny (24×18, 32×24) so the whole file stays fast on llvmpipe. The Mitsuba reference
is ``render_model(..., integrator="path", max_depth=2)`` (direct lighting only) as the mean
of two renders with different seeds; its own noise is estimated from their difference:
for independent renders a, b of per-pixel noise σ, ‖a − b‖ ≈ √2·σ·√n and the mean has
noise σ/√2, so rel noise(mean) = ‖a − b‖ / (2‖mean‖) = ‖a − b‖ / ‖a + b‖.
"""
from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from nearfield.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]
SCENES = ROOT / "configs" / "scenes"
DATASETS = ROOT / "datasets_synthetic"

#: spp of each of the two Mitsuba reference renders: the noise of their mean, estimated from
#: their difference (module docstring) and ∝ 1/√spp, must stay ≤ K_TOLERANCE/3 (checked),
#: ≈ 0.56 % on this scene
REF_SPP = 6144
#: the K-sample mode must reach this relative L2 error at the largest K
K_TOLERANCE = 0.02


@pytest.fixture(scope="module")
def projector(tmp_path_factory):
    """The processed model of datasets_synthetic/slide_projector_A (7×7 measures, 48² cells)."""
    from nearfield.modelfile import load_model
    from nearfield.process.pipeline import process_dataset
    ds = tmp_path_factory.mktemp("gl") / "slide_projector_A"
    shutil.copytree(DATASETS / "slide_projector_A", ds)
    path = process_dataset(ds).model_path
    return path, load_model(path)


# The room with the camera beside the projector looking at its slide on the far wall and a
# small cube in the beam (a sharp shadow with a penumbra from the 8 cm wide support).
BEAM = """
extends = "{room}"
[camera]
position = [0.3, 1.5, 0.6]
look_at = [-0.3, 1.3, 3.6]
fov = 28.0
width = 24
height = 18
[[objects]]
name = "occluder"
type = "cube"
translate = [-0.25, 1.25, 2.2]
rotate = [[0, 1, 0, 25]]
scale = [0.05, 0.05, 0.05]
material = {material}
"""


def _beam_scene(tmp_path_factory, material='{ type = "diffuse", reflectance = [0.6, 0.6, 0.6] }', extra=""):
    from nearfield.render.scene import load_scene
    p = tmp_path_factory.mktemp("scene") / "beam.toml"
    p.write_text(BEAM.format(room=(SCENES / "room.toml").as_posix(), material=material) + extra)
    return load_scene(p)


@pytest.fixture(scope="module")
def beam(tmp_path_factory):
    return _beam_scene(tmp_path_factory)


def _reference(model, scene, spp):
    from nearfield.render.mitsuba_render import render_model
    a = render_model(model, scene, integrator="path", max_depth=2, spp=spp, seed=1)
    b = render_model(model, scene, integrator="path", max_depth=2, spp=spp, seed=2)
    return 0.5 * (a + b), float(np.linalg.norm(a - b) / np.linalg.norm(a + b))


@pytest.fixture(scope="module")
def beam_reference(projector, beam):
    return _reference(projector[1], beam, REF_SPP)


def _render(ctx, scene, models, cls=None, **opts):
    """One frame, float64 (H, W, 3)."""
    from nearfield.render.gl.renderer import GLOptions, GLRenderer
    r = (cls or GLRenderer)(ctx, scene, models, options=GLOptions(**opts))
    try:
        r.render()
        return r.image().astype(np.float64)
    finally:
        r.release()


def _rel(img, ref) -> float:
    return float(np.linalg.norm(img - ref) / np.linalg.norm(ref))


# -- accuracy against Mitsuba --------------------------------------------------------------

VARIANTS = {
    "samples K=1": dict(lookup="samples", samples=1),
    "samples K=4": dict(lookup="samples", samples=4),
    "samples K=16": dict(lookup="samples", samples=16),
    "samples K=64 (exact model)": dict(lookup="samples", samples=64),
    "samples K=16 nearest": dict(lookup="samples", samples=16, filtering="nearest"),
    "centre (seed approximation)": dict(lookup="centre"),
    "centre nearest": dict(lookup="centre", filtering="nearest"),
    "footprint": dict(lookup="footprint"),
    "footprint nearest": dict(lookup="footprint", filtering="nearest"),
    "K=16 float16": dict(lookup="samples", samples=16, storage="float16"),
    "K=16 srgbe": dict(lookup="samples", samples=16, storage="srgbe"),
    "K=16 shadows=none": dict(lookup="samples", samples=16, shadows="none"),
    "K=16 shadows=hard": dict(lookup="samples", samples=16, shadows="hard"),
    "K=16 shadows=pcf": dict(lookup="samples", samples=16, shadows="pcf"),
    "K=16 shadows=per_sample": dict(lookup="samples", samples=16, shadows="per_sample"),
    "seed options (centre, nearest, srgbe, hard)": dict(lookup="centre", filtering="nearest",
                                                        storage="srgbe", shadows="hard"),
    "K=16 supersample=1": dict(lookup="samples", samples=16, supersample=1),
}


@pytest.fixture(scope="module")
def beam_table(gl_context, projector, beam, beam_reference):
    """rel L2 of every option variant against the Mitsuba reference (supersample 8 unless
    stated), and of the seed's multi-pass baseline."""
    from nearfield.render.gl.baseline import SeedBaselineRenderer
    ref, _ = beam_reference
    table = {}
    for name, opts in VARIANTS.items():
        opts = {"supersample": 8, **opts}
        table[name] = {"rel_l2": _rel(_render(gl_context, beam, [projector[1]], **opts), ref), "options": opts}
    img = _render(gl_context, beam, [projector[1]], cls=SeedBaselineRenderer, supersample=8)
    table["seed multi-pass baseline"] = {"rel_l2": _rel(img, ref), "options": {"supersample": 8}}
    return table


@pytest.mark.slow   # ~70 s (the Mitsuba reference); make demo checks GL vs Mitsuba direct light on every run
def test_k_samples_converge_to_mitsuba_direct_lighting(beam_table, beam_reference):
    from nearfield.render.gl.renderer import OPTION_CHOICES
    _, noise = beam_reference
    assert noise <= K_TOLERANCE / 3, f"reference noise {noise:.3%} too high to judge {K_TOLERANCE:.0%}"
    assert max(OPTION_CHOICES["samples"]) == 64
    errs = [beam_table[f"samples K={k}" + (" (exact model)" if k == 64 else "")]["rel_l2"] for k in (1, 4, 16, 64)]
    print("K-sample rel L2 vs Mitsuba direct (K = 1, 4, 16, 64):", [f"{e:.3%}" for e in errs],
          f"(reference noise {noise:.3%})")
    assert errs[-1] <= K_TOLERANCE
    # falls with K down to the reference noise (the differences below it are not resolved)
    assert errs[-1] <= errs[0] and errs[1] <= errs[0]


@pytest.mark.slow   # shares the ~70 s Mitsuba reference of the table
def test_every_approximation_is_finite(beam_table):
    """Every option variant renders a finite error against the Mitsuba reference (the table
    itself, with timings, is bench/bench_gl.py's)."""
    assert all(np.isfinite(r["rel_l2"]) for r in beam_table.values())


def test_the_seed_baseline_equals_one_pass(gl_context, projector, beam):
    """The seed's multi-pass structure computes the one-pass image with the seed's options:
    equal to float32 round-off of the summed passes (1e-4 of the image's norm)."""
    from nearfield.render.gl.baseline import SeedBaselineRenderer
    one = _render(gl_context, beam, [projector[1]], supersample=2,
                  **VARIANTS["seed options (centre, nearest, srgbe, hard)"])
    multi = _render(gl_context, beam, [projector[1]], cls=SeedBaselineRenderer, supersample=2)
    assert _rel(multi, one) <= 1e-4


def test_glossy_materials_against_mitsuba(gl_context, projector, tmp_path_factory):
    """roughplastic wall and rough-metal occluder against Mitsuba: within 1 % (the rough
    tables' quadrature) plus 3σ of the reference's noise."""
    extra = """
[[objects]]
name = "glossy panel"
type = "rectangle"
translate = [-0.3, 1.3, 3.55]
scale = [0.35, 0.25, 1.0]
material = { type = "roughplastic", reflectance = [0.3, 0.5, 0.7], alpha = 0.2 }
"""
    scene = _beam_scene(tmp_path_factory, '{ type = "glossy", reflectance = [0.9, 0.8, 0.6], alpha = 0.3 }', extra)
    ref, noise = _reference(projector[1], scene, 1024)
    img = _render(gl_context, scene, [projector[1]], lookup="samples", samples=64, supersample=8)
    err = _rel(img, ref)
    # the BSDFs are Mitsuba's formulas; what differs is the roughplastic tables' quadrature
    # (< 1 % of the diffuse part) and the tessellated ball's normals (not lit here)
    assert err <= 0.01 + 3 * noise


# -- exact irradiance --------------------------------------------------------------------------

PLANE = """
[camera]
position = {cam}
look_at = {at}
fov = {fov}
width = 32
height = 24
[light]
position = [0.0, 0.0, 0.0]
direction = [0.0, 0.0, 1.0]
[[objects]]
type = "rectangle"
translate = {wall}
scale = {scale}
material = {{ type = "diffuse", reflectance = [0.5, 0.5, 0.5] }}
"""


def _pixel_hits(camera, z):
    """World points where the pixel-centre rays of ``camera`` meet the plane z = const."""
    pos = np.asarray(camera.position, float)
    f = np.asarray(camera.look_at, float) - pos
    f /= np.linalg.norm(f)
    left = np.cross(camera.up, f)
    left /= np.linalg.norm(left)
    up = np.cross(f, left)
    W, H = camera.width, camera.height
    t = np.tan(np.radians(camera.fov) / 2)
    X, Y = np.meshgrid((np.arange(W) + 0.5) / W * 2 - 1, 1 - (np.arange(H) + 0.5) / H * 2)
    d = f - left * (X[..., None] * t) + up * (Y[..., None] * t * H / W)
    return pos + d * ((z - pos[2]) / d[..., 2])[..., None]


def _plane_case(name, projector, tmp_path):
    from conftest import random_model
    from nearfield.render.scene import load_scene
    if name.startswith("projector"):
        model = projector[1] if name == "projector" else projector[1].to_shift_invariant()
        z = 3.1
        txt = PLANE.format(cam="[0.1, 0.05, 0.5]", at=f"[0.0, 0.0, {z}]", fov=20.0,
                           wall=f"[0.0, 0.0, {z}]", scale="[1.5, 1.5, 1.0]")
    else:   # a small signed one-channel model, close (α = d/Δz = 0.25, |1 − α| = 0.75)
        model = random_model("A", seed=3, channels=("Y",))
        z = 0.08
        txt = PLANE.format(cam="[0.035, 0.0, 0.0]", at=f"[0.0, 0.0, {z}]", fov=90.0,
                           wall=f"[0.0, 0.0, {z}]", scale="[0.3, 0.3, 1.0]")
    p = tmp_path / f"{name}.toml"
    p.write_text(txt)
    scene = load_scene(p)
    P = _pixel_hits(scene.camera, z)
    M = np.linalg.inv(scene.light @ model.pose)
    Pm = P @ M[:3, :3].T + M[:3, 3]
    nm = np.broadcast_to(M[:3, :3] @ np.array([0.0, 0.0, -1.0]), Pm.shape)
    E = model.irradiance(Pm.reshape(-1, 3), nm.reshape(-1, 3)).reshape(P.shape[:2] + (model.n_channels,))
    if E.shape[-1] == 1:
        E = np.repeat(E, 3, axis=-1)
    return model, scene, 0.5 / np.pi * E


@pytest.mark.parametrize("name", ["projector", "projector_shift_invariant", "signed_small"])
def test_unshadowed_k_samples_equal_model_irradiance(gl_context, projector, tmp_path, name):
    """K-sample irradiance on a plane → LightFieldModel.irradiance (exact to round-off for the
    exact model) as K grows; the error at the largest K stays within the last refinement's
    change (the quadrature error estimate)."""
    model, scene, expected = _plane_case(name, projector, tmp_path)
    assert np.abs(expected).max() > 0
    ks = (1, 4, 16, 64)
    imgs = {k: _render(gl_context, scene, [model], lookup="samples", samples=k, shadows="none") for k in ks}
    errs = [_rel(imgs[k], expected) for k in ks]
    print(name, "K-sample rel L2 vs exact irradiance:", [f"{e:.4%}" for e in errs])
    assert all(b < a for a, b in zip(errs, errs[1:])), errs
    change = _rel(imgs[64], imgs[16]) * np.linalg.norm(imgs[16]) / np.linalg.norm(expected)
    assert errs[-1] <= max(change, 1e-5)
    if name == "signed_small":
        assert (expected < 0).any() and (imgs[64] < 0).any()     # signed: nothing clamped


# -- sRGBE -----------------------------------------------------------------------------------

def test_srgbe_shader_decode_equals_numpy_codec(gl_context):
    from nearfield import srgbe
    from nearfield.render.gl.renderer import compose_shader
    rng = np.random.default_rng(0)
    x = rng.normal(size=(4000, 3)) * np.exp2(rng.integers(-120, 120, size=(4000, 1)))
    x[:8] = 0.0
    x[8] = [1.0, -1.0, 0.0]
    codes = srgbe.encode(x)
    extra = np.stack(np.meshgrid(np.arange(256), [0, 1, 126, 127, 128, 200, 255], indexing="ij"), -1).reshape(-1, 2)
    codes = np.concatenate([codes, np.stack([extra[:, 0], 255 - extra[:, 0], extra[:, 0] // 2 + 1, extra[:, 1]],
                                            -1).astype(np.uint8)])
    n = len(codes)
    W = 64
    H = -(-n // W)
    buf = np.full((H * W, 4), srgbe.CANONICAL_ZERO, np.uint8)
    buf[:n] = codes
    tex = gl_context.texture((W, H), 4, buf.tobytes(), dtype="f1")
    out = gl_context.texture((W, H), 4, dtype="f4")
    fbo = gl_context.framebuffer([out])
    vs = compose_shader("resolve_vs.glsl", {})
    fs = ("#version 450 core\n" + srgbe.GLSL_DECODE +
          "layout(binding = 0) uniform sampler2D t;\nout vec4 o;\n"
          "void main() { o = vec4(srgbe_decode(texelFetch(t, ivec2(gl_FragCoord.xy), 0)), 1.0); }\n")
    prog = gl_context.program(vertex_shader=vs, fragment_shader=fs)
    vao = gl_context.vertex_array(prog, [])
    fbo.use()
    gl_context.viewport = (0, 0, W, H)
    tex.use(0)
    vao.render(vertices=3)
    gl = np.frombuffer(fbo.read(components=4, dtype="f4"), np.float32).reshape(H * W, 4)[:n, :3]
    want = srgbe.decode(codes)
    for o in (vao, prog, fbo, out, tex):
        o.release()
    # GLSL's exp2 may be off by 3 + 2|x| ulp (≤ 3e-5 relative, srgbe.py); e ≤ −125 are denormals
    tiny = np.abs(want) < 2.0 ** -125
    np.testing.assert_allclose(gl[~tiny], want[~tiny], rtol=3e-5, atol=0)
    assert np.all(np.abs(gl[tiny]) <= 2.0 ** -125)
    assert np.all(gl[codes[:, :3] == 128] == 0.0)


@pytest.mark.parametrize("lookup", ["samples", "centre"])
def test_srgbe_decoded_before_filtering_within_codec_bound(gl_context, projector, beam, lookup):
    """|image(sRGBE) − image(float32)| ≤ image of the per-texel codec bound 2^e/510: every
    weight in the shader (filter, quadrature, geometry, visibility, BSDF) is ≥ 0, so the
    image is a positive functional of the texels. Filtering the 8-bit codes before decoding
    would mix exponents and break this by orders of magnitude."""
    from nearfield import srgbe
    model = projector[1] if lookup == "samples" else projector[1].to_shift_invariant()
    base = dict(lookup=lookup, samples=16, supersample=2)
    f32 = _render(gl_context, beam, [model], storage="float32", **base)
    s8 = _render(gl_context, beam, [model], storage="srgbe", **base)
    bound = srgbe.max_abs_error(model.coefficients.astype(np.float64))
    bmodel = replace(model, coefficients=np.repeat(bound[..., None], 3, axis=-1).astype(np.float32))
    b_img = _render(gl_context, beam, [bmodel], storage="float32", **base)
    slack = 1e-5 * np.abs(f32).max()
    diff = np.abs(s8 - f32)
    assert np.all(diff <= b_img + slack), float((diff - b_img).max())
    assert diff.max() > 0      # the codec is actually in the path


# -- renderer behaviour ------------------------------------------------------------------------

def test_repeated_renders_are_bitwise_identical(gl_context, projector, beam):
    from nearfield.render.gl.renderer import GLOptions, GLRenderer
    a = _render(gl_context, beam, [projector[1]], samples=16)
    b = _render(gl_context, beam, [projector[1]], samples=16)
    assert np.array_equal(a, b)
    r = GLRenderer(gl_context, beam, [projector[1]], options=GLOptions(samples=16))
    try:
        r.render()
        c = r.image()
        r.render()
        assert r.shadow_passes == 1          # nothing moved: the shadow maps were reused
        assert np.array_equal(c, r.image()) and np.array_equal(c.astype(np.float64), a)
        # options switch live and back, same frame
        r.set_options(GLOptions(lookup="centre", storage="float16", shadows="hard"))
        r.render()
        assert not np.array_equal(c, r.image())
        r.set_options(GLOptions(samples=16))
        r.render()
        assert np.array_equal(c, r.image())
        # moving the light re-renders the shadows and moves the picture
        M = beam.light.copy()
        M[0, 3] += 0.05
        n = r.shadow_passes
        r.set_light_pose(0, M)
        r.render()
        assert r.shadow_passes == n + 1 and not np.array_equal(c, r.image())
        # camera size change re-allocates the frame buffer
        r.set_camera(replace(beam.camera, width=20, height=10))
        r.render()
        assert r.image().shape == (10, 20, 3)
        np.testing.assert_array_equal(r.measure_image(0, 2, 3), projector[1].coefficients[2, 3])
    finally:
        r.release()


def test_two_models_add_up(gl_context, projector, beam):
    """Several models in one scene: the frame is the sum of the single-model frames
    (shadows are per measure, so nothing couples the models)."""
    from nearfield.render.gl.renderer import GLOptions, GLRenderer
    m = projector[1]
    P2 = beam.light.copy()
    P2[:3, 3] += [0.25, -0.1, 0.2]
    imgs = []
    for models, poses in (([m], [beam.light]), ([m], [P2]), ([m, m], [beam.light, P2])):
        r = GLRenderer(gl_context, beam, models, poses=poses, options=GLOptions(samples=4, supersample=2))
        r.render()
        imgs.append(r.image().astype(np.float64))
        r.release()
    np.testing.assert_allclose(imgs[2], imgs[0] + imgs[1], rtol=1e-5, atol=1e-6 * imgs[2].max())


def test_scene_triangles_match_scene_count():
    from nearfield.render.gl.meshes import scene_batches
    from nearfield.render.scene import load_scene
    for f in ("room.toml", "room_detailed.toml"):
        s = load_scene(SCENES / f)
        assert sum(b.triangles for b in scene_batches(s).values()) == s.triangle_count()


def test_bad_options_give_one_line_errors():
    from nearfield.render.gl.renderer import GLOptions
    for bad, word in ((["lookup=magic"], "magic"), (["samples=5"], "5"), (["nokey"], "nokey"),
                      (["colour=red"], "colour"), (["shadows=per_sample", "lookup=centre"], "per_sample")):
        with pytest.raises(ConfigError) as e:
            GLOptions.parse(bad)
        assert "\n" not in str(e.value) and word in str(e.value)
    assert GLOptions.parse(["lookup=centre", "samples=64"]) == GLOptions(lookup="centre", samples=64)
    d = GLOptions(lookup="footprint", storage="srgbe").defines()
    assert d["LOOKUP_FOOTPRINT"] == "1" and d["STORAGE_SRGBE"] == "1" and d["KA"] == "1"


@pytest.mark.gl
def test_cli_render_gl_writes_exr_and_png(projector, tmp_path):
    from nearfield.app.cli import main
    from nearfield.io import read_image, write_image
    scene = tmp_path / "s.toml"
    scene.write_text(f'extends = "{(SCENES / "room.toml").as_posix()}"\n[camera]\nwidth = 24\nheight = 18\n')
    out = tmp_path / "x.exr"
    run = CliRunner().invoke(main, ["render", str(projector[0]), "--scene", str(scene), "--backend", "gl",
                                    "--option", "lookup=centre", "-o", str(out)])
    assert run.exit_code == 0, run.output
    img = read_image(out)
    assert img.shape[:2] == (18, 24) and out.with_suffix(".png").is_file() and np.abs(img).max() > 0
    ref = tmp_path / "ref.exr"
    write_image(ref, np.asarray(img, np.float32)[..., :3] * 1.1, channel_names=("R", "G", "B"))
    run = CliRunner().invoke(main, ["render", str(projector[0]), "--scene", str(scene), "--backend", "gl",
                                    "--option", "lookup=centre", "-o", str(out), "--compare", str(ref)])
    assert run.exit_code == 0, run.output
    rel = float(run.output.strip().splitlines()[-1].split()[-1].rstrip("%")) / 100
    assert abs(rel - 0.1 / 1.1) < 1e-4
    bad = CliRunner().invoke(main, ["render", str(projector[0]), "--scene", str(scene), "--backend", "gl",
                                    "--option", "storage=int8", "-o", str(out)])
    assert bad.exit_code == 2
    lines = [ln for ln in bad.output.strip().splitlines() if ln]
    assert len(lines) == 1 and "storage" in lines[0] and "int8" in lines[0]


def test_rough_plastic_table_disk_cache(tmp_path, monkeypatch):
    """The start-up cache of the roughplastic tables (``$NEARFIELD_CACHE_DIR``): the first
    call computes and stores exactly the computed float32 table, a later process (the
    in-memory level cleared) reads the file back instead of integrating, an unreadable
    file is recomputed and rewritten, and an empty variable disables the disk level."""
    from nearfield.render.gl import renderer as R
    monkeypatch.setattr(R, "_PLASTIC_TABLES", {})
    monkeypatch.setenv("NEARFIELD_CACHE_DIR", str(tmp_path / "cache"))
    direct = R._rough_plastic_table_uncached(0.3, 1.5)
    first = R.rough_plastic_table(0.3, 1.5)
    assert first.dtype == np.float32 and np.array_equal(first, direct)
    files = list((tmp_path / "cache").glob("rough_plastic_*.npy"))
    assert len(files) == 1 and np.array_equal(np.load(files[0]), direct)
    first[:] = 0                                   # callers get copies
    assert np.array_equal(R.rough_plastic_table(0.3, 1.5), direct)
    # a later process: served from the file (a marker table proves it was read)
    marker = np.linspace(0.5, 0.9, 65).astype(np.float32)
    np.save(files[0], marker)
    R._PLASTIC_TABLES.clear()
    assert np.array_equal(R.rough_plastic_table(0.3, 1.5), marker)
    # a damaged file: recomputed and rewritten
    files[0].write_bytes(b"not a table")
    R._PLASTIC_TABLES.clear()
    assert np.array_equal(R.rough_plastic_table(0.3, 1.5), direct)
    assert np.array_equal(np.load(files[0]), direct)
    # other (alpha, ior): another file; disabled: nothing written
    R.rough_plastic_table(0.3, 1.25)
    assert len(list((tmp_path / "cache").glob("*.npy"))) == 2
    monkeypatch.setenv("NEARFIELD_CACHE_DIR", "")
    assert R.plastic_cache_dir() is None
    R._PLASTIC_TABLES.clear()
    assert np.array_equal(R.rough_plastic_table(0.3, 1.5), direct)
    assert len(list((tmp_path / "cache").glob("*.npy"))) == 2


@pytest.mark.parametrize("draws", ["per_layer", "layered"])
def test_only_the_shadow_program_drawn_with_is_compiled(gl_context, projector, beam, draws):
    """Start-up time: a renderer compiles the shadow program of its own shadow pass only
    (none without shadows), and renders with it."""
    from nearfield.render.gl.renderer import GLOptions, GLRenderer
    small = replace(beam, camera=replace(beam.camera, width=16, height=12))
    r = GLRenderer(gl_context, small, [projector[1]], options=GLOptions(lookup="centre", shadow_size=256),
                   shadow_draws=draws)
    try:
        own, other = ("shadow_prog1", "shadow_prog") if draws == "per_layer" else ("shadow_prog", "shadow_prog1")
        assert own in r._res and other not in r._res
        r.render()
        assert r.shadow_passes == 1 and np.isfinite(r.image()).all() and r.image().max() > 0
        r.set_options(GLOptions(lookup="centre", shadows="none"))
        assert own not in r._res and other not in r._res
        r.render()
        r.set_options(GLOptions(lookup="centre", shadow_size=256))
        assert own in r._res
    finally:
        r.release()
