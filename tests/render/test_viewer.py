"""`nearfield view` (render/gl/viewer.py, orbit.py, imgui_adapter.py): camera maths, the
signed colour map, the GUI adapter, the headless loop, the window under Xvfb with scripted
input, and the CLI's one-line errors."""
from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from nearfield.errors import ConfigError
from nearfield.render.gl import orbit as O
from nearfield.render.gl.viewer import (NEGATIVE_RGB, NEUTRAL_RGB, POSITIVE_RGB, auto_exposure,
                                        signed_colormap, srgb_oetf, tonemap)

ROOT = Path(__file__).resolve().parents[2]
SCENES = ROOT / "configs" / "scenes"
DATASETS = ROOT / "datasets_synthetic"
RNG = np.random.default_rng(6)


# --------------------------------------------------------------------------------------
# orbit / pan / zoom maths
# --------------------------------------------------------------------------------------

def _cam():
    return O.OrbitCamera([1.5, 1.5, 0.3], [-0.2, 1.2, 3.6], [0, 1, 0], 70.0)


def test_orbit_preserves_distance_and_turns_about_up():
    for _ in range(50):
        c = _cam()
        d0, h0 = c.distance, float((c.eye - c.target) @ c.up)
        daz = RNG.uniform(-3, 3)
        c.orbit(daz, 0.0)
        assert math.isclose(c.distance, d0, rel_tol=1e-12)
        # a pure azimuth turn keeps the height above the target ...
        assert math.isclose(float((c.eye - c.target) @ c.up), h0, rel_tol=1e-9, abs_tol=1e-12)
        # ... and turns the horizontal offset by exactly daz about +up
        a0 = np.array([1.5 + 0.2, 0.0, 0.3 - 3.6])
        a1 = (c.eye - c.target) * [1, 0, 1]
        ang = math.atan2(float(np.cross(a0, a1) @ c.up), float(a0 @ a1))
        assert math.isclose(math.remainder(ang - daz, 2 * math.pi), 0.0, abs_tol=1e-9)
        c.orbit(RNG.uniform(-3, 3), RNG.uniform(-1, 1))
        assert math.isclose(c.distance, d0, rel_tol=1e-12)


def test_elevation_is_clamped_below_the_pole():
    c = _cam()
    c.orbit(0.0, 10.0)
    el = math.asin(float((c.eye - c.target) @ c.up) / c.distance)
    assert math.isclose(el, O.MAX_ELEVATION, rel_tol=1e-9)
    r, u, f = c.view_basis()          # still a valid right-handed frame
    assert np.allclose([r @ u, r @ f, u @ f], 0, atol=1e-12) and np.allclose(np.cross(r, u), -f)


def test_zoom_scales_distance_and_keeps_direction():
    c = _cam()
    d0, f0 = c.distance, c.view_basis()[2]
    c.zoom(0.5)
    assert math.isclose(c.distance, 0.5 * d0, rel_tol=1e-12)
    c.zoom(3.0)
    assert math.isclose(c.distance, 1.5 * d0, rel_tol=1e-12)
    assert np.allclose(c.view_basis()[2], f0, atol=1e-12)
    c.zoom(1e-9)
    assert math.isclose(c.distance, O.MIN_DISTANCE, rel_tol=1e-9)
    with pytest.raises(ValueError):
        c.zoom(0.0)


def test_pan_moves_eye_and_target_together_in_the_image_plane():
    c = _cam()
    e0, t0 = c.eye.copy(), c.target.copy()
    r, u, f = c.view_basis()
    c.pan(0.3, -0.2)
    de, dt = c.eye - e0, c.target - t0
    assert np.allclose(de, dt, atol=1e-15)
    assert np.allclose(de, 0.3 * r - 0.2 * u, atol=1e-12)
    assert abs(de @ f) < 1e-12
    assert np.allclose(c.view_basis()[2], f, atol=1e-12)


def test_mouse_controls_map_drags_and_wheel():
    c = _cam()
    m = O.MouseControls(c, orbit_speed=0.01, zoom_step=0.8)
    d0 = c.distance
    m.button(m.LEFT, True, 100, 100)
    m.cursor(130, 100, 640)                    # drag right 30 px: azimuth −0.3 rad
    m.button(m.LEFT, False, 130, 100)
    ref = _cam()
    ref.orbit(-0.3, 0.0)
    assert np.allclose(c.eye, ref.eye, atol=1e-12) and math.isclose(c.distance, d0, rel_tol=1e-12)
    assert m.moved
    # shift + left drag and middle drag pan: the target moves by pixels × pixel size
    for button, shift in ((m.LEFT, True), (m.MIDDLE, False)):
        t0, s = c.target.copy(), c.pixel_size(640)
        r, u, _ = c.view_basis()
        m.button(button, True, 10, 10, shift=shift)
        m.cursor(20, 30, 640)
        m.button(button, False, 20, 30)
        assert np.allclose(c.target - t0, -10 * s * r + 20 * s * u, atol=1e-12)
    m.cursor(500, 500, 640)                    # no button held: nothing moves
    e0 = c.eye.copy()
    assert np.array_equal(c.eye, e0)
    d1 = c.distance
    m.scroll(2.0)
    assert math.isclose(c.distance, d1 * 0.8 ** 2, rel_tol=1e-12)


def test_move_light_is_rigid_and_in_the_lights_own_frame():
    from nearfield.render.scene import light_matrix
    P = light_matrix([-0.3, 1.3, 0.5], [0.2, -0.1, 1.0], [0, 1, 0])
    Q = O.move_light(P, translate=(0.0, 0.0, 0.5))
    assert np.allclose(Q[:3, 3], P[:3, 3] + 0.5 * P[:3, 2]) and np.allclose(Q[:3, :3], P[:3, :3])
    Q = O.move_light(P, yaw=0.25)
    R = Q[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and math.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(R[:, 1], P[:3, 1], atol=1e-12)          # yaw keeps the light's y axis
    assert math.isclose(float(R[:, 2] @ P[:3, 2]), math.cos(0.25), rel_tol=1e-12)
    Q = O.move_light(P, pitch=-0.1)
    assert np.allclose(Q[:3, 0], P[:3, 0], atol=1e-12)         # pitch keeps its x axis


# --------------------------------------------------------------------------------------
# camera paths
# --------------------------------------------------------------------------------------

def _base_camera():
    from nearfield.render.scene import Camera
    return Camera((0.0, 1.0, 0.0), (0.0, 1.0, 1.0), (0.0, 1.0, 0.0), 60.0, 32, 24)


def test_camera_path_interpolates_linearly_and_holds_outside(tmp_path):
    p = tmp_path / "path.toml"
    p.write_text("[[keyframes]]\nframe = 10\nposition = [2, 1, 0]\nlook_at = [0, 1, 4]\nfov = 40\n"
                 "[[keyframes]]\nframe = 0\nposition = [0, 1, 0]\nlook_at = [0, 1, 2]\n")
    path = O.load_camera_path(p)
    base = _base_camera()
    assert [k.frame for k in path.keyframes] == [0, 10]
    c = path.camera(5, base)
    assert np.allclose(c.position, [1, 1, 0]) and np.allclose(c.look_at, [0, 1, 3])
    assert math.isclose(c.fov, 50.0)              # 60 (scene's, keyframe 0 has none) → 40
    assert (c.width, c.height) == (32, 24)
    assert path.camera(-3, base).position == (0.0, 1.0, 0.0)
    assert path.camera(99, base).position == (2.0, 1.0, 0.0)
    j = tmp_path / "path.json"
    j.write_text(json.dumps([{"frame": 0, "position": [0, 1, 0], "look_at": [0, 1, 2]}]))
    assert O.load_camera_path(j).keyframes[0].look_at == (0.0, 1.0, 2.0)


@pytest.mark.parametrize("text, match", [
    ('[[keyframes]]\nframe = 0\nposition = [0, 1, 0]\nlook_at = [0, 1, 2]\nzoom = 2\n', r"keyframes\[0\]\.zoom: unknown key"),
    ('[[keyframes]]\nframe = 0\nposition = [0, 1, 0]\n', r"keyframes\[0\]\.look_at: missing"),
    ('[[keyframes]]\nframe = 0\nposition = [0, 1]\nlook_at = [0, 1, 2]\n', r"position: expected shape 3"),
    ('[[keyframes]]\nframe = 1\nposition = [0, 1, 0]\nlook_at = [0, 1, 2]\n'
     '[[keyframes]]\nframe = 1\nposition = [0, 2, 0]\nlook_at = [0, 1, 2]\n', r"frame 1 appears twice"),
    ('[[keyframes]]\nframe = -1\nposition = [0, 1, 0]\nlook_at = [0, 1, 2]\n', r"frame: must be ≥ 0"),
    ('keyframes = []\n', r"at least one keyframe"),
    ('frames = 3\n', r"keyframes: missing|frames: unknown"),
])
def test_bad_camera_paths_are_one_line_errors(tmp_path, text, match):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=match) as e:
        O.load_camera_path(p)
    assert str(p) in str(e.value) and "\n" not in str(e.value)


def test_camera_path_file_kinds(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        O.load_camera_path(tmp_path / "none.json")
    (tmp_path / "p.yaml").write_text("x")
    with pytest.raises(ConfigError, match=r"\.toml or \.json"):
        O.load_camera_path(tmp_path / "p.yaml")
    (tmp_path / "p.json").write_text("{")
    with pytest.raises(ConfigError, match="invalid JSON"):
        O.load_camera_path(tmp_path / "p.json")


# --------------------------------------------------------------------------------------
# colour maps, tone map
# --------------------------------------------------------------------------------------

def test_signed_colormap_zero_is_neutral_and_ends_are_symmetric():
    v = np.array([-2.0, -1.0, 0.0, 1.0, 2.0, 5.0, -5.0, np.nan])
    c = signed_colormap(v, vmax=2.0)
    assert np.allclose(c[2], NEUTRAL_RGB) and np.allclose(c[7], NEUTRAL_RGB)
    assert np.allclose(c[0], NEGATIVE_RGB) and np.allclose(c[4], POSITIVE_RGB)
    assert np.allclose(c[5], POSITIVE_RGB) and np.allclose(c[6], NEGATIVE_RGB)      # clipped
    from matplotlib import colormaps
    cmap = colormaps["coolwarm"]                    # the map, at v/(2·vmax) + ½
    assert np.allclose(c[1], cmap(0.25)[:3])
    # default range: symmetric, from max |v| whichever sign holds it
    d = signed_colormap(np.array([[-4.0, 0.0, 1.0]]))
    assert np.allclose(d[0, 0], NEGATIVE_RGB) and np.allclose(d[0, 1], NEUTRAL_RGB)
    assert np.allclose(d[0, 2], cmap(0.625)[:3])
    assert np.allclose(signed_colormap(np.zeros((2, 2))), NEUTRAL_RGB)
    # the two ends are distinguishable from each other and from the neutral
    assert min(np.abs(np.subtract(NEGATIVE_RGB, POSITIVE_RGB)).max(),
               np.abs(np.subtract(NEGATIVE_RGB, NEUTRAL_RGB)).max(),
               np.abs(np.subtract(POSITIVE_RGB, NEUTRAL_RGB)).max()) > 0.3


def test_tonemap_and_auto_exposure():
    assert srgb_oetf(0.0) == 0.0 and math.isclose(float(srgb_oetf(1.0)), 1.0)
    img = np.zeros((2, 2, 3))
    img[0, 0] = 0.25
    img[1, 1] = -1.0
    out = tonemap(img, 2.0)                   # × 4: 0.25 → 1 → 255; negative → 0
    assert out.dtype == np.uint8 and out[0, 0].tolist() == [255] * 3 and out[1, 1].tolist() == [0] * 3
    lum = np.full((10, 10, 3), 0.125)
    assert math.isclose(auto_exposure(lum), 3.0)
    assert auto_exposure(np.zeros((3, 3, 3))) == 0.0


# --------------------------------------------------------------------------------------
# GL: the imgui adapter (headless EGL, no renderer needed)
# --------------------------------------------------------------------------------------

def test_imgui_adapter_draws_where_the_window_is(gl_context):
    from imgui_bundle import imgui

    from nearfield.render.gl.imgui_adapter import ImguiAdapter
    W, H = 320, 240
    fbo = gl_context.simple_framebuffer((W, H))
    a = ImguiAdapter(gl_context, (W, H))
    tex = gl_context.texture((2, 2), 4, bytes([255, 0, 0, 255] * 4))      # a pure-red user image
    ref = a.register_texture(tex)
    try:
        for _ in range(3):                    # ImGui sizes windows on their first frames
            fbo.use()
            fbo.clear(0.0, 0.0, 0.0, 1.0)
            a.new_frame(1 / 60)
            imgui.set_next_window_pos((40, 30))
            imgui.set_next_window_size((160, 120))
            imgui.begin("panel")
            imgui.text("hello")
            imgui.image(ref, (50, 30))
            imgui.end()
            a.render()
        img = np.frombuffer(fbo.read(components=3), np.uint8).reshape(H, W, 3)[::-1]
        assert a.draw_calls >= 2              # font atlas + the user image
        inside, outside = img[32:148, 42:198], np.concatenate([img[:28].ravel(), img[152:].ravel(),
                                                               img[:, :38].ravel(), img[:, 202:].ravel()])
        assert outside.max() == 0             # scissor / geometry stay inside the window
        assert (inside.sum(-1) > 0).mean() > 0.9   # the window background covers its rectangle
        red = (img[..., 0] == 255) & (img[..., 1] == 0) & (img[..., 2] == 0)
        assert red.sum() == 50 * 30           # the image widget, exactly its size
        # input reaches ImGui: hovering the window makes it capture the mouse
        a.mouse_pos(100, 80)
        a.new_frame(1 / 60)
        imgui.set_next_window_pos((40, 30))
        imgui.set_next_window_size((160, 120))
        imgui.begin("panel")
        imgui.end()
        a.render()
        assert a.want_capture_mouse
    finally:
        a.release()
        tex.release()
        fbo.release()


# --------------------------------------------------------------------------------------
# viewer with the GPU renderer
# --------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def projector_model(tmp_path_factory):
    """The processed model of datasets_synthetic/slide_projector_A (a lit room)."""
    from nearfield.process.pipeline import process_dataset
    ds = tmp_path_factory.mktemp("viewer") / "slide_projector_A"
    shutil.copytree(DATASETS / "slide_projector_A", ds)
    return process_dataset(ds).model_path


@pytest.fixture(scope="module")
def room():
    from nearfield.render.scene import load_scene
    return load_scene(SCENES / "room.toml")


SIZE = (96, 72)
#: small shadow maps and a coarse lightmap (the view's default cache: its bake at 10 cm
#: samples is ~100× cheaper than at the default 1 cm)
FAST = ["shadow_size=256", "lightmap_texel=100"]


def _viewer(model_path, scene, **kw):
    from nearfield.modelfile import load_model
    from nearfield.render.gl.renderer import GLOptions
    from nearfield.render.gl.viewer import Viewer
    kw.setdefault("options", GLOptions.parse(FAST))
    return Viewer([load_model(model_path)], scene, size=SIZE, **kw)


@pytest.mark.gl
def test_headless_frames_display_pass_and_screenshot(projector_model, room, tmp_path):
    from nearfield import io
    shot = tmp_path / "shot.png"
    with _viewer(projector_model, room, headless=True, screenshot=shot) as v:
        res = v.run(frames=2)
        assert res.frames == 2 and res.size == SIZE and shot.is_file() and shot.with_suffix(".exr").is_file()
        lin = np.asarray(v.renderer.image(), np.float64)
        # the display shader is the numpy tone map (float → 8 bit rounding: ≤ 1 code value)
        disp = v.displayed_image().astype(int)
        assert np.abs(disp - tonemap(lin, res.exposure)).max() <= 1
    png = io.read_image(shot)
    exr = io.read_image(shot.with_suffix(".exr"))
    assert png.shape == (SIZE[1], SIZE[0], 3) and png.dtype == np.uint8
    assert np.array_equal(png, disp.astype(np.uint8))
    assert np.array_equal(exr, lin.astype(np.float32))
    # a lit room, not a constant image: the bright projection and dark corners both exist
    lum = png.astype(float).mean(-1)
    assert lum.max() >= 200 and np.percentile(lum, 10) < 0.5 * lum.max() and lum.std() > 10


@pytest.mark.gl
def test_headless_camera_path_moves_the_camera(projector_model, room, tmp_path):
    p = tmp_path / "path.json"
    c = room.camera
    p.write_text(json.dumps({"keyframes": [
        {"frame": 0, "position": list(c.position), "look_at": list(c.look_at)},
        {"frame": 2, "position": [-1.5, 1.5, 0.3], "look_at": list(c.look_at), "fov": 50}]}))
    with _viewer(projector_model, room, headless=True, camera_path=O.load_camera_path(p)) as v:
        v.render_frame()
        first = v.displayed_image()
        v.render_frame()
        assert np.allclose(v.orbit.eye, [0.0, 1.5, 0.3]) and math.isclose(v.orbit.fov, 60.0)
        v.render_frame()
        assert np.allclose(v.orbit.eye, [-1.5, 1.5, 0.3]) and math.isclose(v.orbit.fov, 50.0)
        assert not np.array_equal(first, v.displayed_image())


@pytest.mark.gl
def test_light_keys_move_the_pose_and_change_the_frame(projector_model, room):
    import glfw

    from nearfield.modelfile import load_model
    from nearfield.render.gl.renderer import GLOptions
    from nearfield.render.gl.viewer import Viewer
    m = load_model(projector_model)
    with Viewer([m, m], room, size=SIZE, headless=True, options=GLOptions.parse(FAST)) as v:
        v.on_key(glfw.KEY_2, glfw.PRESS)                                 # select the second light
        v.on_key(glfw.KEY_UP, glfw.PRESS)
        assert v.selected == 1 and np.array_equal(v.poses[0], room.light)
        assert np.allclose(v.poses[1][:3, 3], room.light[:3, 3] + 0.05 * room.light[:3, 1])
        assert np.allclose(v.renderer.light_pose(1), v.poses[1])
        v.on_key(glfw.KEY_1, glfw.PRESS)
        v.on_key(glfw.KEY_3, glfw.PRESS)                                 # no third light: ignored
        assert v.selected == 0
    with _viewer(projector_model, room, headless=True) as v:
        v.render_frame()
        before = v.renderer.image().copy()
        P0 = v.poses[0].copy()
        v.on_key(glfw.KEY_PAGE_UP, glfw.PRESS)
        assert np.allclose(v.poses[0][:3, 3], P0[:3, 3] + 0.05 * P0[:3, 2])
        v.on_key(glfw.KEY_RIGHT, glfw.PRESS, glfw.MOD_SHIFT)            # yaw
        assert not np.allclose(v.poses[0][:3, 2], P0[:3, 2])
        v.render_frame()
        assert not np.array_equal(before, v.renderer.image())
        v.on_key(glfw.KEY_L, glfw.PRESS)
        assert np.array_equal(v.poses[0], room.light)
        v.on_key(glfw.KEY_ESCAPE, glfw.PRESS)
        assert v.should_close


@pytest.mark.gl
def test_orbiting_reuses_the_lightmap_and_light_moves_recompute_it(projector_model, room):
    """The view's default cache (``cache=auto`` is the lightmap here; the seed's baseline has
    none, test_cli_headless_run_writes_the_screenshot): the first frame and the frame after
    a light move are drawn per pixel (exactly the uncached frame), the next camera move bakes
    the lightmap, further camera moves and exposure changes draw from it."""
    from dataclasses import replace

    import glfw

    from nearfield.render.gl.renderer import GLOptions
    opts = GLOptions.parse(["lookup=centre", *FAST])
    assert opts.cache == "auto"
    with _viewer(projector_model, room, headless=True, options=opts, exposure=0.0) as v:
        r = v.renderer
        assert v.options.cache == "lightmap" and r.cache_enabled
        v.render_frame()
        first = r.image().copy()
        assert r.lightmap_bakes == 0 and r.bake_pending
        r.set_options(replace(r.options, cache="none"))             # the same frame without the cache
        r.render()
        np.testing.assert_array_equal(r.image(), first)
        r.set_options(replace(r.options, cache="lightmap"))
        for k in range(3):
            v.orbit.orbit(0.05, 0.01)
            v.controls.moved = True
            v.render_frame()
            assert r.lightmap_bakes == 1 and (v._timings.bake_ms > 0) == (k == 0)
        v.exposure = 1.5
        v.render_frame()
        assert r.lightmap_bakes == 1 and v._timings.bake_ms == 0.0
        assert not np.array_equal(first, r.image())
        v.on_key(glfw.KEY_LEFT, glfw.PRESS)
        v.render_frame()
        assert r.lightmap_bakes == 1 and r.bake_pending
        v.orbit.orbit(0.05, 0.0)
        v.controls.moved = True
        v.render_frame()
        assert r.lightmap_bakes == 2 and not r.bake_pending


@pytest.mark.gl
def test_panel_offers_every_option_and_switches_it_live(projector_model, room, monkeypatch):
    """The panel (drawn headless over the target) has one combo per GLOptions field with
    exactly OPTION_CHOICES; picking a value in it switches the renderer; the measure
    browser shows the signed colour map of renderer.measure_image."""
    import dataclasses

    from imgui_bundle import imgui

    from nearfield.render.gl.renderer import OPTION_CHOICES, GLOptions
    with _viewer(projector_model, room, headless=True, gui=True, exposure=None) as v:
        v.open_sections |= {"Measure images", "Camera"}
        v.render_frame()
        v.render_frame()                                 # ImGui lays windows out on frame 2
        tone = tonemap(v.renderer.image(), v.exposure).astype(int)
        with_panel = v.displayed_image().astype(int)     # headless: the panel is drawn over it
        assert np.abs(with_panel - tone).max() > 32
        clean = v._displayed_png_pixels().astype(int)    # what screenshots save: no panel
        assert np.abs(clean - tone).max() <= 1
        seen, real_combo = {}, imgui.combo
        pick = {"filtering": "nearest"}

        def combo(label, current, items, *a):
            seen[label] = list(items)
            if label in pick and items[current] != pick[label]:
                return True, items.index(pick[label])
            return real_combo(label, current, items, *a)
        monkeypatch.setattr(imgui, "combo", combo)
        v.render_frame()
        for f in dataclasses.fields(GLOptions):
            assert seen[f.name] == [str(x) for x in OPTION_CHOICES[f.name]], f.name
        assert v.renderer.options.filtering == "nearest" and v.options == v.renderer.options
        assert v._dirty                                  # the next frame re-renders
        # the browser texture: the central measure through the signed colour map
        b = v._browser
        assert (b["i"], b["j"]) == (3, 3)
        vals = np.asarray(v.renderer.measure_image(0, 3, 3), np.float64)[..., b["channel"]]
        tex = np.frombuffer(v._browser_tex.read(), np.uint8).reshape(*vals.shape, 4)[..., :3]
        assert np.array_equal(tex, np.round(signed_colormap(vals) * 255).astype(np.uint8))
        assert b["vmax"] == np.abs(vals).max() > 0
        # input over the panel goes to ImGui: a press there does not start an orbit; a
        # focused panel still lets the light keys through (only text editing takes keys)
        import glfw
        v.on_cursor(30, 5)
        v.render_frame()
        assert v.gui.want_capture_mouse
        v.on_mouse_button(glfw.MOUSE_BUTTON_LEFT, glfw.PRESS)
        assert not v.controls.dragging
        v.render_frame()
        v.on_mouse_button(glfw.MOUSE_BUTTON_LEFT, glfw.RELEASE)
        v.render_frame()
        p0 = v.poses[0].copy()
        v.on_key(glfw.KEY_PAGE_DOWN, glfw.PRESS)
        assert np.allclose(v.poses[0][:3, 3], p0[:3, 3] - 0.05 * p0[:3, 2])


# --------------------------------------------------------------------------------------
# the window, under Xvfb
# --------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def xvfb():
    """A private X server (Xvfb -displayfd), DISPLAY set for the module's tests."""
    exe = shutil.which("Xvfb")
    if exe is None:
        pytest.skip("Xvfb is not installed (apt-get install xvfb)")
    r, w = os.pipe()
    proc = subprocess.Popen([exe, "-displayfd", str(w), "-screen", "0", "640x480x24", "-nolisten", "tcp"],
                            pass_fds=(w,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(w)
    with os.fdopen(r) as f:
        number = f.readline().strip()
    if not number:
        proc.kill()
        proc.wait()
        pytest.skip("Xvfb did not start")
    old = os.environ.get("DISPLAY")
    os.environ["DISPLAY"] = f":{number}"
    yield os.environ["DISPLAY"]
    if old is None:
        os.environ.pop("DISPLAY", None)
    else:
        os.environ["DISPLAY"] = old
    proc.terminate()
    proc.wait(timeout=10)


@pytest.mark.gl
def test_window_takes_scripted_input_and_matches_the_headless_frame(xvfb, projector_model, room, tmp_path):
    import glfw

    from nearfield import io
    shot = tmp_path / "window.png"
    with _viewer(projector_model, room, headless=False, screenshot=shot, render_scale=1.0) as v:
        assert v.window is not None and v.gui is not None
        W, H = v._window_size()
        assert (W, H) == SIZE
        v.render_frame()                        # the panel is up (and drawn over the window)
        v.show_gui = False                      # the panel would cover a 96×72 window
        d0 = v.orbit.distance
        x, y = 60.0, 40.0
        v.on_cursor(x, y)
        v.on_mouse_button(glfw.MOUSE_BUTTON_LEFT, glfw.PRESS, 0)
        v.on_cursor(x + 20, y + 10)             # orbit: azimuth −0.1, elevation +0.05 rad
        v.on_mouse_button(glfw.MOUSE_BUTTON_LEFT, glfw.RELEASE, 0)
        ref = O.OrbitCamera.from_camera(room.camera)
        ref.orbit(-20 * v.controls.orbit_speed, 10 * v.controls.orbit_speed)
        assert np.allclose(v.orbit.eye, ref.eye, atol=1e-12) and math.isclose(v.orbit.distance, d0)
        v.on_scroll(0.0, 1.0)                   # zoom in one notch
        assert math.isclose(v.orbit.distance, d0 * v.controls.zoom_step, rel_tol=1e-12)
        v.render_frame()
        v.on_key(glfw.KEY_P, glfw.PRESS)        # the screenshot key
        assert shot.is_file() and shot.with_suffix(".exr").is_file()
        eye, target, exposure = v.orbit.eye.copy(), v.orbit.target.copy(), v.exposure
        v.on_key(glfw.KEY_ESCAPE, glfw.PRESS)
        assert v.should_close
        glfw.set_window_size(v.window, 64, 40)  # a resize re-sizes the target and the camera
        for _ in range(50):
            glfw.poll_events()
            if glfw.get_framebuffer_size(v.window) == (64, 40):
                break
        v.render_frame()
        assert v.render_size == (64, 40) and v.renderer.image().shape == (40, 64, 3)
        assert v.displayed_image().shape == (40, 64, 3)
    win = io.read_image(shot).astype(float)
    cam = room.camera.__class__(tuple(eye), tuple(target), room.camera.up, room.camera.fov, *SIZE)
    with _viewer(projector_model, room.with_camera(position=cam.position, look_at=cam.look_at),
                 headless=True, exposure=exposure) as h:
        h.renderer.bake()           # the window's frames after the orbit came from the lightmap
        h.render_frame()
        head = h.displayed_image().astype(float)
    assert win.std() > 10 and win.max() >= 128          # lit, not constant
    rel = np.linalg.norm(win - head) / np.linalg.norm(head)
    # same camera, renderer, options and exposure: only driver rounding may differ between a
    # window context and EGL (a few pixels at shadow edges); llvmpipe gives identical bytes
    assert rel < 0.01 and np.abs(win - head).mean() < 0.5, rel


# --------------------------------------------------------------------------------------
# the CLI
# --------------------------------------------------------------------------------------

def _run(*args):
    from nearfield.app.cli import main
    r = CliRunner().invoke(main, ["view", *[str(a) for a in args]])
    return r.exit_code, r.output


@pytest.mark.parametrize("renderer", ["onepass", "baseline"])
@pytest.mark.gl
def test_cli_headless_run_writes_the_screenshot(projector_model, tmp_path, renderer):
    from nearfield import io
    shot = tmp_path / "cli.png"
    code, out = _run(projector_model, "--scene", SCENES / "room.toml", "--headless", "--frames", "2",
                     "--window-size", "64", "48", "--option", "shadow_size=256", "--option", "lightmap_texel=100",
                     "--screenshot", shot,
                     "--renderer", renderer)
    assert code == 0, out
    assert shot.is_file() and "first frame" in out and "ms/frame" in out and "64×48" in out
    png = io.read_image(shot)
    assert png.shape == (48, 64, 3) and png.std() > 5
    assert ("lookup=centre" in out) and ("storage=srgbe" in out) == (renderer == "baseline")
    assert ("cache=none" if renderer == "baseline" else "cache=lightmap") in out


@pytest.mark.gl
def test_cli_starts_with_the_centre_lookup_unless_asked(projector_model):
    args = ["--headless", "--frames", "1", "--window-size", "32", "24", "--option", "shadow_size=256",
            "--option", "lightmap_texel=100"]
    code, out = _run(projector_model, *args)
    assert code == 0 and "lookup=centre" in out, out
    code, out = _run(projector_model, *args, "--option", "samples=4")
    assert code == 0 and "lookup=samples" in out and "samples=4" in out, out


@pytest.mark.parametrize("args, match", [
    (["{missing}"], "not found|no such"),
    (["{model}", "--option", "shadows=fuzzy"], "shadows"),
    (["{model}", "--option", "nonsense"], "nonsense"),
    (["{model}", "--camera-path", "{badpath}"], r"keyframes\[0\]\.zoom: unknown key"),
    (["{model}", "--frames", "0"], "--frames 0"),
    (["{model}", "--window-size", "0", "10"], "--window-size"),
    (["{model}", "--screenshot", "x.jpg"], r"\.png"),
    (["{model}", "--scene", "{missing}"], "not found"),
])
def test_cli_bad_input_is_one_line_and_nonzero(projector_model, tmp_path, args, match):
    bad = tmp_path / "bad.toml"
    bad.write_text('[[keyframes]]\nframe = 0\nposition = [0, 1, 0]\nlook_at = [0, 1, 2]\nzoom = 2\n')
    fill = {"model": projector_model, "missing": tmp_path / "missing.exr", "badpath": bad}
    args = [a.format(**fill) for a in args]
    code, out = _run(*args, "--headless", *([] if "--frames" in args else ["--frames", "1"]))
    assert code != 0
    lines = [line for line in out.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), out
    import re
    assert re.search(match, lines[0]), lines[0]


def test_cli_headless_without_frames_is_an_error(projector_model):
    code, out = _run(projector_model, "--headless")
    assert code != 0 and out.strip().startswith("error: ") and "--frames" in out


def test_cli_unreachable_display_is_one_line(projector_model, monkeypatch):
    monkeypatch.setenv("DISPLAY", ":65000")          # no X server there
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    code, out = _run(projector_model, "--frames", "1")
    lines = [line for line in out.splitlines() if line.strip()]
    assert code != 0 and len(lines) == 1 and lines[0].startswith("error: no window"), out


# --------------------------------------------------------------------------------------
# start-up work (the viewer opens in ≤ 3 s on a 2-core machine)
# --------------------------------------------------------------------------------------

_STARTUP_PROBE = r"""
import json, os, subprocess, sys
spawned = []
_popen = subprocess.Popen.__init__
def record(self, args, *a, **k):
    spawned.append(args if isinstance(args, str) else [str(x) for x in args])
    return _popen(self, args, *a, **k)
subprocess.Popen.__init__ = record
from nearfield.app.cli import main
try:
    main(sys.argv[1:], standalone_mode=False)
finally:
    headless = {"glfw": "glfw" in sys.modules, "imgui": "imgui_bundle" in sys.modules}
    from nearfield.render.gl.context import import_glfw
    g = import_glfw()
    print("PROBE " + json.dumps({"headless": headless, "library": g._glfw._name,
                                 "env": os.environ.get("PYGLFW_LIBRARY"),
                                 "python_children": [c for c in spawned if sys.executable in c]}))
"""


@pytest.mark.gl
def test_headless_start_imports_no_window_or_gui_modules_and_glfw_spawns_nothing(
        projector_model, tmp_path):
    """A headless run loads neither glfw nor Dear ImGui; importing glfw through
    ``import_glfw`` loads the wheel's libglfw directly (pyGLFW's version probe runs a
    Python subprocess per library it finds otherwise)."""
    import sys

    from nearfield.render.gl.context import _bundled_glfw
    env = {k: v for k, v in os.environ.items() if k != "PYGLFW_LIBRARY"}
    env.pop("DISPLAY", None)
    res = subprocess.run([sys.executable, "-c", _STARTUP_PROBE, "view", str(projector_model), "--headless",
                          "--frames", "1", "--window-size", "32", "24", "--option", "shadow_size=256",
                          "--option", "lightmap_texel=100"],
                         capture_output=True, text=True, env=env, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    probe = json.loads(res.stdout.split("PROBE ", 1)[1])
    assert probe["headless"] == {"glfw": False, "imgui": False}
    bundled = _bundled_glfw()
    if bundled is not None:
        assert probe["env"] == bundled and os.path.samefile(probe["library"], bundled)
        assert probe["python_children"] == []


def test_exit_while_the_gui_modules_import_is_clean():
    """The background ImGui import is joined at exit: an error right after it started (a
    missing model) exits with the error's status, not a crash in the native module's
    initialisation (SIGSEGV / abort)."""
    import sys
    # the exit lands in the native initialisation for delays of a few 10 ms here (a daemon
    # thread crashed 4 in 6 such exits); several delays cover a faster or slower machine
    code = ("import sys, time; from nearfield.render.gl.viewer import start_gui_import; "
            "start_gui_import(); time.sleep(float(sys.argv[1])); print('error: early', file=sys.stderr); "
            "sys.exit(2)")
    for delay in (0.0, 0.01, 0.02, 0.03, 0.05, 0.08):
        res = subprocess.run([sys.executable, "-c", code, str(delay)], capture_output=True, text=True,
                             timeout=120)
        assert res.returncode == 2 and res.stderr.strip() == "error: early", (delay, res.stderr[-500:])
