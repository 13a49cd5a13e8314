"""The GPU renderer's lightmap cache (render/gl/lightmap.py, ``GLOptions(cache="lightmap")``):
what it reuses is exact (a cached frame equals the frame after the lightmap is recomputed,
bit for bit; a pixel whose surface point is a lightmap sample equals the per-pixel shader
there to float round-off; surfaces shaded per pixel equal the uncached frame's bit for bit),
its resampling error obeys the bound √2·t·G of the module docstring, and every change of
what the light's work depends on recomputes it, while camera moves do not."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
ROOM = ROOT / "configs" / "scenes" / "room.toml"
#: lightmap sample spacing of these tests [mm]: 10 cm keeps the atlas (the room: ~10⁵ texels)
#: and its bake small on llvmpipe
TEXEL_MM = 100


def _model():
    """3×3 exact bell measures of 16² smooth cells (each image shifted with its measure)."""
    from nearfield.geometry import Grid, PixelMapping, TwoPlaneGeometry
    from nearfield.model import LightFieldModel
    g = Grid.centred(3, 3, 0.01)
    px = PixelMapping.moving(g, 16, 16, 0.4 / 16)
    k = np.linspace(-1, 1, 16)
    base = np.exp(-(k[None, :] ** 2 + k[:, None] ** 2))
    c = base[None, None, :, :, None] * np.linspace(0.5, 1.5, 9).reshape(3, 3, 1, 1, 1) * np.array([1.0, 0.8, 0.6])
    return LightFieldModel(TwoPlaneGeometry(0.02, 0.88, g, px), "bell", np.ascontiguousarray(c, np.float32), "exact")


@pytest.fixture(scope="module")
def model():
    return _model()


@pytest.fixture(scope="module")
def room():
    from nearfield.render.scene import load_scene
    return load_scene(ROOM).with_camera(width=48, height=36)


def _opts(**kw):
    from nearfield.render.gl.renderer import GLOptions
    base = dict(lookup="centre", shadow_size=256, cache="lightmap", lightmap_texel=TEXEL_MM)
    return GLOptions(**{**base, **kw})


def _frame(r) -> np.ndarray:
    r.render()
    return r.image()


def _wall_camera(room, n: int, shift: float = 0.0):
    """A camera 1 m in front of the far wall (z = 3.6 m, x ∈ [−2, 2], y ∈ [0, 2.6]) looking
    along +z, 90° field of view, n × n pixels: the image plane is parallel to the wall, so
    the pixel centres hit it on a grid of spacing 2 m / n, at x = −0.05 + shift ±
    (1 − (k + ½)·2/n), y = 1.25 ± (…) [m]; nothing else is in view."""
    from nearfield.render.scene import Camera
    x = -0.05 + shift
    return Camera(position=(x, 1.25, 2.6), look_at=(x, 1.25, 3.6), up=(0.0, 1.0, 0.0), fov=90.0, width=n, height=n)


@pytest.mark.gl
@pytest.mark.parametrize("lookup", [dict(lookup="centre"), dict(lookup="samples", samples=4, shadows="hard")],
                         ids=lambda o: o["lookup"])
def test_cached_frame_equals_the_recomputed_one_and_revisits_are_identical(gl_context, model, room, lookup):
    from nearfield.render.gl.renderer import GLRenderer
    r = GLRenderer(gl_context, room, [model], options=_opts(**lookup))
    try:
        assert r.cache_enabled and r.lightmap_texel <= TEXEL_MM * 1e-3
        first = _frame(r)
        assert r.lightmap_bakes == 1 and first.max() > 0
        cam = room.camera
        r.set_camera(replace(cam, position=(0.0, 1.4, 0.8)))       # orbit away ...
        away = _frame(r)
        r.set_camera(cam)                                           # ... and back
        again = _frame(r)
        assert r.lightmap_bakes == 1 and not np.array_equal(away, first)
        np.testing.assert_array_equal(again, first)
        r.invalidate_cache()                                        # recompute the light's work
        recomputed = _frame(r)
        assert r.lightmap_bakes == 2
        np.testing.assert_array_equal(recomputed, first)
    finally:
        r.release()


@pytest.mark.gl
def test_pixels_on_lightmap_samples_equal_the_per_pixel_shader(gl_context, model, room):
    """20 × 20 pixels 10 cm apart on the far wall, on its lightmap samples (spacing 4 m / 40
    = 2.6 m / 26 = 10 cm, samples on the edges, so at x = −2 + 0.1·i, y = 0.1·j): the cached
    frame equals the uncached one to float round-off. The lookup there returns the sample
    itself; what remains is the float32 round-off of the two ways to the same world point
    (rasterised v_pos vs p0 + u·e1 + v·e2), |δx| ≲ 4·2⁻²⁴·4 m ≈ 1e-6 m, times the radiance's
    gradient G: |δL| ≤ G·1e-6 m, with G measured below on this image (≤ max L / 5 cm here),
    i.e. ≲ 2e-5 of the maximum; the test allows 1e-4. Half a sample off the grid the same
    frames differ by far more (resampling, ~t·G)."""
    from nearfield.render.gl.renderer import GLRenderer
    scene = replace(room, camera=_wall_camera(room, 20))
    imgs = {}
    for cache in ("none", "lightmap"):
        for shift in (0.0, 0.05):
            r = GLRenderer(gl_context, scene, [model], options=_opts(cache=cache))
            try:
                r.set_camera(_wall_camera(room, 20, shift))
                imgs[cache, shift] = _frame(r).astype(np.float64)
            finally:
                r.release()
    ref, top = imgs["none", 0.0], imgs["none", 0.0].max()
    assert top > 0 and (ref.max(axis=-1) > 0.05 * top).mean() > 0.3, "the beam must light the view"
    aligned = np.abs(imgs["lightmap", 0.0] - ref).max() / top
    off = np.abs(imgs["lightmap", 0.05] - imgs["none", 0.05]).max() / top
    assert aligned <= 1e-4, aligned
    assert off > 100 * max(aligned, 1e-7), (off, aligned)


@pytest.mark.gl
def test_resampling_error_is_bounded_by_texel_times_gradient(gl_context, model, room):
    """Unshadowed (the radiance is then Lipschitz: bilinear measure textures, a smooth
    geometric term), 96² pixels 2.1 cm apart on the far wall, off the sample grid: every
    pixel's |cached − per pixel| ≤ √2·t·G (t the lightmap's largest sample spacing, G the
    largest slope of the per-pixel image between neighbouring pixels, per metre; slopes
    between 2.1 cm neighbours are exact for the linear pieces of bilinear texture cells of
    ~9 cm on this wall)."""
    from nearfield.render.gl.renderer import GLRenderer
    n = 96
    cam = _wall_camera(room, n, shift=0.0137)
    imgs = {}
    for cache in ("none", "lightmap"):
        r = GLRenderer(gl_context, replace(room, camera=cam), [model], options=_opts(cache=cache, shadows="none"))
        try:
            imgs[cache] = _frame(r).astype(np.float64)
            if cache == "lightmap":
                t = r.lightmap_atlas.spacing
        finally:
            r.release()
    ref = imgs["none"]
    step = 2.0 / n                                     # metres between pixel centres on the wall
    G = max(np.abs(np.diff(ref, axis=0)).max(), np.abs(np.diff(ref, axis=1)).max()) / step
    err = np.abs(imgs["lightmap"] - ref).max()
    assert G > 0 and err > 0
    assert err <= np.sqrt(2) * t * G, (err, np.sqrt(2) * t * G)


#: what the baked light depends on: each change must recompute it (bake count + 1); the
#: final state must give the frame of a renderer made afresh with it. The changes marked True
#: change this view's frame (the shadow options do not: no shadow edge is in it)
TRIGGERS = {
    "light pose": (None, True),
    "lookup": (dict(lookup="footprint"), True),
    "filtering": (dict(filtering="nearest"), True),
    "shadows": (dict(shadows="hard"), False),
    "storage": (dict(storage="float16"), False),
    "shadow_size": (dict(shadow_size=512), False),
    "lightmap_texel": (dict(lightmap_texel=50), True),
}


def _moved(pose):
    M = np.array(pose, np.float64)
    M[:3, 3] += [0.1, -0.05, 0.0]
    return M


@pytest.mark.gl
def test_every_light_or_option_change_recomputes_and_camera_moves_do_not(gl_context, model, room):
    from nearfield.render.gl.renderer import GLRenderer
    # the diffuse objects only: each option change recompiles one lighting program + the bake's
    room = replace(room, objects=tuple(o for o in room.objects if o.material.type == "diffuse"))
    r = GLRenderer(gl_context, room, [model], options=_opts())
    try:
        prev = _frame(r)
        bakes = r.lightmap_bakes
        for name, (change, visible) in TRIGGERS.items():
            if change is None:
                r.set_light_pose(0, _moved(room.light))
            else:
                r.set_options(replace(r.options, **change))
            img = _frame(r)
            assert r.lightmap_bakes == bakes + 1, name
            assert visible is False or not np.array_equal(img, prev), name
            bakes, prev = r.lightmap_bakes, img
        # what the bake does not depend on: the camera, the sub-pixels, and K where the lookup
        # does not use it (lookup=footprint here); switching the cache off and on again
        for change in (dict(supersample=2), dict(samples=4), dict(cache="none"), dict(cache="lightmap")):
            r.set_options(replace(r.options, **change))
            r.render()
        r.set_camera(replace(room.camera, position=(0.2, 1.2, 0.9)))
        moved = _frame(r)
        assert r.lightmap_bakes == bakes
        # the final state, made afresh: the same frame bit for bit
        fresh = GLRenderer(gl_context, room, [model], poses=[_moved(room.light)], options=r.options)
        try:
            fresh.set_camera(r.camera)
            np.testing.assert_array_equal(_frame(fresh), moved)
        finally:
            fresh.release()
    finally:
        r.release()


@pytest.mark.gl
def test_surfaces_shaded_per_pixel_equal_the_uncached_frame(gl_context, model, room):
    """The glossy ball, the rough-plastic box and the models' S rectangles are shaded per
    pixel with the cache too: with the lightmap overwritten by a marker value, every pixel
    that does not show the marker equals the uncached frame bit for bit."""
    from nearfield.render.gl.renderer import GLRenderer
    from nearfield.render.scene import Camera, light_matrix
    # the light 1.2 m from the glossy ball (radius 0.2 m) aimed at it, the camera beside it
    cam = Camera(position=(0.2, 1.2, 1.2), look_at=(1.0, 0.9, 2.6), up=(0.0, 1.0, 0.0), fov=50.0, width=48, height=36)
    scene = replace(room, camera=cam)
    pose = light_matrix((0.8, 1.0, 1.4), (0.2, -0.1, 1.2), (0.0, 1.0, 0.0))
    r0 = GLRenderer(gl_context, scene, [model], poses=[pose], options=_opts(cache="none"))
    r1 = GLRenderer(gl_context, scene, [model], poses=[pose], options=_opts())
    try:
        ref = _frame(r0)
        _frame(r1)
        W, H = r1.lightmap_size
        r1.lightmap_texture.write(np.full((2 * H, W, 4), 7.0, np.float32).tobytes())   # both sides
        img = _frame(r1)
        assert r1.lightmap_bakes == 1
        per_pixel = (img != 7.0).any(axis=-1)
        lit = per_pixel & (ref.max(axis=-1) > 0)
        assert 0.05 < per_pixel.mean() < 0.95 and lit.sum() >= 20, (per_pixel.mean(), lit.sum())
        np.testing.assert_array_equal(img[per_pixel], ref[per_pixel])
    finally:
        r0.release()
        r1.release()


def test_charts_cover_each_surface_at_the_asked_spacing():
    """Square charts for the room's rectangles and cube faces, triangle charts for the
    spheres; sample spacing ≤ texel; the atlas coordinates of a square chart's corners are
    its corner samples' texel centres; a texel budget too small for the asked spacing gives
    a coarser one."""
    from nearfield.render.gl.lightmap import GUARD, build_atlas
    from nearfield.render.gl.meshes import scene_batches
    from nearfield.render.scene import load_scene
    b = scene_batches(load_scene(ROOM))["diffuse"]
    tris = len(b.vertices) // 3
    a = build_atlas(b.vertices, 0.05, 4096)
    squares = 6 + 2 * 6                        # walls, table and crate faces (the ball: triangles)
    assert a.charts == squares + (tris - 2 * squares)
    assert a.spacing <= 0.05 and a.texel == 0.05
    assert len(a.frame) == len(b.vertices)
    np.testing.assert_array_equal(a.frame[:, :6], b.vertices[:, :6])
    W, H = a.size
    uv = a.frame[:, 6:8] * [W, H]
    assert (uv >= GUARD + 0.5 - 1e-3).all() and (uv[:, 0] <= W - GUARD - 0.5 + 1e-3).all()
    # the floor: 4 m × 3.6 m at 5 cm → 81 × 73 samples; its corners' atlas coordinates
    # differ by (80, 72) texels
    floor = uv[0:6]
    assert np.allclose(floor.max(axis=0) - floor.min(axis=0), [80, 72], atol=1e-3)
    small = build_atlas(b.vertices, 0.05, 4096, budget=20000)
    assert small.texel > 0.05 and small.spacing <= small.texel and np.prod(small.size) <= 20000 * 1.3


@pytest.mark.gl
def test_frames_drawn_straight_into_the_display_target_equal_the_display_pass(model, room):
    """``Viewer.fused_display``: a cached frame whose lightmap lookups and per-pixel lighting
    shaders encode their own radiance (``GLRenderer.render_display``, TONEMAP) has the 8-bit
    codes of the RGBA32F frame through the display pass, bit for bit: both apply the same
    display_encode.glsl to the same float radiance (the RGBA32F store is exact). The
    radiance read after it, and the display pass redone at a new exposure without a new
    frame, are those of the same frame drawn the other way."""
    from nearfield.render.gl.viewer import Viewer
    from nearfield.render.scene import Camera, light_matrix
    # the glossy ball and the rough-plastic box lit and in view (per pixel), a lit wall
    cam = Camera(position=(0.2, 1.2, 1.2), look_at=(1.0, 0.9, 2.6), up=(0.0, 1.0, 0.0), fov=50.0, width=48, height=36)
    pose = light_matrix((0.8, 1.0, 1.4), (0.2, -0.1, 1.2), (0.0, 1.0, 0.0))
    v = Viewer([model], replace(room, camera=cam), options=_opts(), size=(48, 36), headless=True)
    try:
        v.set_light_pose(0, pose)
        v.render_frame()                      # per pixel (the bake deferred); automatic exposure
        assert not v.last_fused and v.exposure is not None
        shown = {}
        for k, turn in enumerate((0.0, 0.0, 0.05)):
            v.orbit.orbit(turn, 0.0)
            for fused in (True, False):
                v.fused_display = fused
                v.controls.moved = True
                v.render_frame()
                assert v.last_fused == fused
                shown[fused] = (v.displayed_image(), v.renderer.image())
            np.testing.assert_array_equal(shown[True][0], shown[False][0])
            np.testing.assert_array_equal(shown[True][1], shown[False][1])
        img, lin = shown[True]
        assert v.renderer.lightmap_bakes == 1
        assert (img.max(axis=-1) > 0).mean() > 0.2 and (img.max(axis=-1) < 255).mean() > 0.2
        assert len(v.renderer._res["pp_tm_vaos"]) >= 1, "per-pixel surfaces in view"
        # a new exposure while nothing moves: the display pass over the frame drawn on demand
        v.continuous = False
        v.fused_display = True
        v.controls.moved = True
        v.render_frame()
        assert v.last_fused
        v.exposure += 1.0
        assert not v.render_frame()           # the renderer did not run again
        v.fused_display = False
        v.continuous = True
        v.render_frame()
        again = v.displayed_image()
        v.exposure -= 1.0
        v.render_frame()
        np.testing.assert_array_equal(v.displayed_image(), img)
        assert not np.array_equal(again, img)
    finally:
        v.release()
