"""``nearfield view``: an interactive window (or a headless EGL loop) over the GPU renderer.

Each frame: the renderer (:class:`nearfield.render.gl.renderer.GLRenderer`, or the seed's
multi-pass :class:`~nearfield.render.gl.baseline.SeedBaselineRenderer`) draws linear
radiance into its colour texture; the display pass (``shaders/display_*.glsl``) scales it
by 2^exposure, clips to [0, 1] and applies the sRGB OETF into an 8-bit target, which is
copied to the window (a frame drawn from the lightmap cache goes into that target directly,
encoded by its own shaders with the same code: :meth:`GLRenderer.render_display`); the GUI
panel (Dear ImGui through :mod:`.imgui_adapter`) is drawn over it. Screenshots are that tone-mapped target (PNG, no GUI) plus the linear radiance
(EXR, float32, W m⁻² sr⁻¹ per channel as the model stores it). Options with ``cache="auto"``
(the default) render with the renderer's lightmap cache (:mod:`.lightmap`): orbiting the
camera looks the diffuse surfaces' light up instead of recomputing it; moving a light or
changing an option recomputes it; exposure applies after it.

Controls (when the GUI does not take the input): left drag orbits, middle or shift + left
drag pans, the wheel zooms; arrows / PageUp / PageDown move the selected light along its
own x / y / z, shift + arrows turn it (yaw / pitch); 1–9 select the light; R resets the
camera, L the lights; P or F12 writes a screenshot; H hides the panel; Esc quits.

Library code: nothing here prints or exits; :meth:`Viewer.run` returns a
:class:`ViewResult` and reports progress lines through ``report``.
"""
from __future__ import annotations

import dataclasses
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nearfield.errors import BackendError, ConfigError
# the colour map and tone map of every picture the product writes (re-exported: the
# viewer's public helpers)
from nearfield.figures import auto_exposure, signed_colormap, srgb_oetf, tonemap  # noqa: F401

from .context import import_glfw
from .orbit import CameraPath, MouseControls, OrbitCamera, move_light

__all__ = ["Viewer", "ViewResult", "signed_colormap", "tonemap", "auto_exposure", "srgb_oetf",
           "open_window", "has_display", "process_age", "start_gui_import", "NEGATIVE_RGB", "NEUTRAL_RGB",
           "POSITIVE_RGB", "LIGHT_STEP", "LIGHT_TURN"]

#: the ends and centre (sRGB-encoded, 0–1) of the diverging map of signed values,
#: :data:`nearfield.figures.DIVERGING_CMAP` ("coolwarm") at −max, 0, +max
NEGATIVE_RGB = (0.2298057, 0.298717966, 0.753683153)
NEUTRAL_RGB = (0.8674276350862745, 0.864376599772549, 0.8626024620196079)
POSITIVE_RGB = (0.705673158, 0.01555616, 0.150232812)
#: light moves per key press: translation [m] and turn [rad]
LIGHT_STEP = 0.05
LIGHT_TURN = math.radians(2.0)


def process_age() -> float | None:
    """Seconds since this process started (Linux /proc), None where unknown."""
    try:
        with open("/proc/self/stat", encoding="ascii") as f:
            rest = f.read().rsplit(")", 1)[1].split()
        with open("/proc/uptime", encoding="ascii") as f:
            uptime = float(f.read().split()[0])
        return max(uptime - int(rest[19]) / os.sysconf("SC_CLK_TCK"), 0.0)
    except (OSError, ValueError, IndexError):
        return None


def start_gui_import() -> None:
    """Import the GUI's modules (Dear ImGui: ``imgui_bundle``, ~0.1–0.2 s of CPU, mostly
    loading its native library) on a background thread, so that the import overlaps the
    start-up work that releases the GIL (glfw's window and context creation, the shadow-map
    allocation: ctypes calls). Idempotent; a failed import is left to the later
    ``import`` on the main thread, which then raises as usual (Python's import lock makes
    the two imports one)."""
    import sys
    import threading
    global _GUI_IMPORT
    if _GUI_IMPORT is not None or "imgui_bundle" in sys.modules:
        return

    def work():
        try:
            import imgui_bundle.imgui  # noqa: F401
        except Exception:        # reported by the main thread's own import
            pass
    # not a daemon: the interpreter joins it before finalising (exiting during the native
    # module's initialisation — an early error — would crash the process)
    _GUI_IMPORT = threading.Thread(target=work, name="nearfield-gui-import", daemon=False)
    _GUI_IMPORT.start()


_GUI_IMPORT = None


def has_display() -> bool:
    """Whether a window system is reachable (X11 ``DISPLAY`` or ``WAYLAND_DISPLAY``)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


# --------------------------------------------------------------------------------------
# window
# --------------------------------------------------------------------------------------

def open_window(width: int, height: int, title: str = "nearfield view", visible: bool = True):
    """A glfw window with a current OpenGL 4.5 core context and its moderngl context:
    returns ``(window, ctx)``; ``ctx.extra["backend"]`` is "egl" or "glx" (how GL
    functions are looked up). The context is made through EGL where the platform has it
    (it coexists with EGL headless contexts in the same process, which a GLX context
    does not on Mesa), else through the native API (GLX). :class:`BackendError` when no
    window can be made."""
    glfw = import_glfw()
    import moderngl
    ok, why = _quiet_glfw(glfw.init)
    if not ok:
        raise BackendError(f"no window: glfw could not initialise ({why or 'no display'}); use --headless")
    window = None
    for api in (glfw.EGL_CONTEXT_API, glfw.NATIVE_CONTEXT_API):
        glfw.default_window_hints()
        glfw.window_hint(glfw.CONTEXT_VERSION_MAJOR, 4)
        glfw.window_hint(glfw.CONTEXT_VERSION_MINOR, 5)
        glfw.window_hint(glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE)
        glfw.window_hint(glfw.OPENGL_FORWARD_COMPAT, True)
        glfw.window_hint(glfw.CONTEXT_CREATION_API, api)
        glfw.window_hint(glfw.VISIBLE, bool(visible))
        glfw.window_hint(glfw.DEPTH_BITS, 0)
        glfw.window_hint(glfw.STENCIL_BITS, 0)
        window, why = _quiet_glfw(glfw.create_window, int(width), int(height), title, None, None)
        if window:
            break
    if not window:
        glfw.terminate()
        raise BackendError(f"glfw could not create an OpenGL 4.5 core window ({why or 'unknown reason'}); "
                           "use --headless for EGL")
    glfw.make_context_current(window)
    glfw.swap_interval(0)        # no vsync: the fps shown is the renderer's
    egl = glfw.get_window_attrib(window, glfw.CONTEXT_CREATION_API) == glfw.EGL_CONTEXT_API

    class _Loader:               # GL entry points of the window's context, whatever its API
        def load_opengl_function(self, name):
            return glfw.get_proc_address(name) or 0

        def release(self):
            pass

    try:
        moderngl.init_context(_Loader())
        ctx = moderngl.get_context()
        if ctx.version_code < 450:
            raise BackendError(f"the window's OpenGL is {ctx.version_code}, 450 needed")
    except Exception as e:       # moderngl raises its own Error or a plain Exception
        glfw.destroy_window(window)
        glfw.terminate()
        raise BackendError(f"no OpenGL 4.5 context in the window: {str(e).splitlines()[0]}") from None
    ctx.extra = {"backend": "egl" if egl else "glx"}
    return window, ctx


def _quiet_glfw(fn, *args):
    """Call glfw ``fn``: (its result, or None on failure; glfw's last error message or "")
    — errors do not escape as GLFWError warnings or exceptions."""
    import warnings

    glfw = import_glfw()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", glfw.GLFWError)
        try:
            out = fn(*args)
        except glfw.GLFWError as e:
            out, caught = None, [*caught, e]
    msgs = [str(getattr(w, "message", w)) for w in caught]
    return out, (msgs[-1].splitlines()[0] if msgs else "")


# --------------------------------------------------------------------------------------
# the viewer
# --------------------------------------------------------------------------------------

@dataclass
class ViewResult:
    """What a viewing session did: ``first_frame_s`` (since process start where known,
    else since the viewer was created), ``frames`` drawn, mean renderer timings over the
    frames after the first [ms], ``fps`` (frames after the first / their wall time),
    ``size`` the render size [px], ``files`` written (screenshots); the first frame's
    shadow / lighting pass [ms] (shader compilation included), ``averaged`` = frames in the
    means (0: the means are the first frame's)."""
    first_frame_s: float
    first_frame_since: str
    frames: int
    shadow_ms: float
    lighting_ms: float
    total_ms: float
    fps: float
    exposure: float
    gl_renderer: str
    size: tuple[int, int]
    files: list[Path] = field(default_factory=list)
    first_shadow_ms: float = 0.0
    first_lighting_ms: float = 0.0
    averaged: int = 0


class Viewer:
    """An interactive (glfw window) or headless (EGL) viewing session.

    ``models``: loaded :class:`nearfield.LightFieldModel` s, all posed at the scene's light
    at the start; ``scene``: a :class:`nearfield.render.scene.Scene` (the camera starts at
    its camera); ``options``: a ``GLOptions``; ``size``: (width, height) of the view in
    pixels (default: the scene camera's aspect, 640 wide); ``exposure`` [stops] or None
    (automatic from the first frame, :func:`auto_exposure`); ``camera_path``: drives the
    camera at frames 0 … its last keyframe; ``render_scale``: the renderer draws the
    window's framebuffer size × this (0 < s ≤ 1; default 1, or ½ for a window on a software
    GL such as llvmpipe), shown scaled; ``renderer``: "onepass" (GLRenderer) or
    "baseline" (SeedBaselineRenderer); ``screenshot``: where screenshot keys / the end of a
    ``frames``-limited run write (PNG; the EXR goes beside it).
    """

    def __init__(self, models, scene, *, options=None, size=None, headless: bool | None = None,
                 exposure: float | None = None, camera_path: CameraPath | None = None,
                 renderer: str = "onepass", screenshot=None, gui: bool | None = None,
                 render_scale: float | None = None, report=None):
        from .renderer import GLOptions
        self.t_start = time.perf_counter()
        self.models = list(models)
        if not self.models:
            raise ConfigError("view: give at least one model")
        self.scene = scene
        self.options = options if options is not None else GLOptions()
        if renderer not in ("onepass", "baseline"):
            raise ConfigError(f"view: renderer must be onepass or baseline, got {renderer!r}")
        self.renderer_kind = renderer
        self.options = self._resolve_cache(self.options)
        cam = scene.camera
        if size is None:
            size = (640, max(1, round(640 * cam.height / cam.width)))
        w, h = (int(x) for x in size)
        if w < 1 or h < 1:
            raise ConfigError(f"view: window size must be positive, got {w}×{h}")
        self.size = (w, h)
        if render_scale is not None and not 0 < float(render_scale) <= 1:
            raise ConfigError(f"view: render scale must lie in (0, 1], got {render_scale!r}")
        self.render_scale = render_scale
        self.headless = (not has_display()) if headless is None else bool(headless)
        self.gui_enabled = (not self.headless) if gui is None else bool(gui)
        self.exposure = exposure
        self.camera_path = camera_path
        self.screenshot_path = Path(screenshot) if screenshot is not None else None
        self._report = report or (lambda line: None)
        self.orbit = OrbitCamera.from_camera(cam)
        self.controls = MouseControls(self.orbit)
        self.poses = [np.array(scene.light, np.float64) for _ in self.models]
        self.selected = 0
        self.frame = 0
        self.should_close = False
        self.show_gui = True
        #: panel sections open at the start
        self.open_sections = {"Options", "Light pose"}
        self.files: list[Path] = []
        self.window = None
        self._cursor = (0.0, 0.0)
        self._shots = 0
        self._fps = 0.0
        self._last_frame_t: float | None = None
        self._timings = None
        g0 = self.models[0].geometry.grid       # the browser starts at the central measure
        self._browser = {"model": 0, "i": g0.n_u // 2, "j": g0.n_v // 2, "channel": 0, "dirty": True,
                         "vmax": 0.0}
        self._browser_tex = None
        self._browser_ref = None
        self._last_shadow_ms = 0.0
        self._last_bake_ms = 0.0
        self._bake_ms = 0.0
        #: render every frame (benchmarks, headless) or only when something changed (the
        #: window's default: the GUI stays responsive on a slow GL)
        self.continuous = self.headless
        self._dirty = True
        #: cached frames go straight into the 8-bit target (GLRenderer.render_display: the
        #: same codes without the RGBA32F frame and the display pass); False: always the
        #: RGBA32F frame, then the display pass
        self.fused_display = True
        #: whether the last frame the renderer drew went straight into the target
        self.last_fused = False
        if self.gui_enabled:
            start_gui_import()
        self._open_gl()

    # -- GL setup ------------------------------------------------------------------

    def _open_gl(self) -> None:
        import moderngl
        if self.headless:
            from .context import create_context
            self.ctx = create_context(headless=True)
        else:
            self.window, self.ctx = open_window(*self.size, visible=True)
            self._install_callbacks()
        self.gl_renderer = str(self.ctx.info.get("GL_RENDERER", "?"))
        if self.render_scale is None:      # a software GL renders a window at half size
            soft = any(w in self.gl_renderer.lower() for w in ("llvmpipe", "softpipe", "swrast"))
            self.render_scale = 0.5 if soft and not self.headless else 1.0
        self.render_scale = float(self.render_scale)
        from .renderer import compose_shader
        vs = compose_shader("display_vs.glsl", {})
        self._display_prog = self.ctx.program(vertex_shader=vs, fragment_shader=compose_shader("display_fs.glsl", {}))
        self._display_prog["u_radiance"].value = 0
        self._display_vao = self.ctx.vertex_array(self._display_prog, [])
        self._blit_prog = self.ctx.program(vertex_shader=vs,
                                           fragment_shader=compose_shader("display_fs.glsl", {"BLIT": "1"}))
        self._blit_prog["u_radiance"].value = 0
        self._blit_vao = self.ctx.vertex_array(self._blit_prog, [])
        self._fb_size = self._framebuffer_size()
        self._moderngl = moderngl
        self.gui = None
        try:
            # 8-bit target + the renderer's RGBA32F frame, depth and read-back per pixel
            from .context import check_framebuffer_size
            check_framebuffer_size(self.ctx, self.render_size, "view --window-size",
                                   bytes_per_pixel=64)
            self._make_target()
            self.renderer = self._make_renderer()
            self.options = self.renderer.options
            if self.gui_enabled:
                from .imgui_adapter import ImguiAdapter
                self.gui = ImguiAdapter(self.ctx, self._window_size(), self._fb_scale())
        except BaseException:
            self._close_surface()
            raise

    def _make_renderer(self):
        if self.renderer_kind == "baseline":
            from .baseline import SeedBaselineRenderer as cls
        else:
            from .renderer import GLRenderer as cls
        r = cls(self.ctx, self.scene, self.models, poses=[p.copy() for p in self.poses], options=self.options)
        r.set_camera(self.orbit.to_camera(*self.render_size))
        # the frame after a light or option change is drawn per pixel (shown at once, as
        # without the cache); the lightmap is baked when the camera moves or the window idles
        r.defer_bake = True
        return r

    @property
    def render_size(self) -> tuple[int, int]:
        """(width, height) the renderer draws: the framebuffer × ``render_scale``."""
        s = self.render_scale
        return max(1, round(self._fb_size[0] * s)), max(1, round(self._fb_size[1] * s))

    def _framebuffer_size(self) -> tuple[int, int]:
        if self.window is None:
            return self.size
        glfw = import_glfw()
        w, h = glfw.get_framebuffer_size(self.window)
        return max(int(w), 1), max(int(h), 1)

    def _window_size(self) -> tuple[int, int]:
        if self.window is None:
            return self.size
        glfw = import_glfw()
        return tuple(int(x) for x in glfw.get_window_size(self.window))

    def _fb_scale(self) -> tuple[float, float]:
        ww, wh = self._window_size()
        fw, fh = self._fb_size
        return (fw / ww if ww else 1.0, fh / wh if wh else 1.0)

    def _make_target(self) -> None:
        """The tone-mapped 8-bit target of the display pass at the render size (what
        screenshots save), with a depth buffer for the cached frames drawn straight into it
        (:meth:`GLRenderer.render_display`); the window shows it scaled (bilinear)."""
        self._target_tex = self.ctx.texture(self.render_size, 4, dtype="f1")
        self._target_tex.filter = (self._mgl().LINEAR, self._mgl().LINEAR)
        self._target_depth = self.ctx.depth_renderbuffer(self.render_size)
        self._target = self.ctx.framebuffer(color_attachments=[self._target_tex],
                                            depth_attachment=self._target_depth)
        self._shown_scale = None

    @staticmethod
    def _mgl():
        import moderngl
        return moderngl

    def set_render_scale(self, scale: float) -> None:
        """Render at ``scale`` (0 < scale ≤ 1) of the window's framebuffer size."""
        if not 0 < float(scale) <= 1:
            raise ConfigError(f"view: render scale must lie in (0, 1], got {scale!r}")
        self.render_scale = float(scale)
        self._resize(force=True)

    def _resize(self, force: bool = False) -> None:
        fb = self._framebuffer_size()
        if fb == self._fb_size and not force:
            return
        self._fb_size = fb
        for o in (self._target, self._target_tex, self._target_depth):
            o.release()
        self._make_target()
        self.renderer.set_camera(self.orbit.to_camera(*self.render_size))
        self._dirty = True

    # -- input (glfw signatures without the window; the tests call these directly) --

    def _install_callbacks(self) -> None:
        glfw = import_glfw()
        w = self.window
        glfw.set_mouse_button_callback(w, lambda _w, b, a, m: self.on_mouse_button(b, a, m))
        glfw.set_cursor_pos_callback(w, lambda _w, x, y: self.on_cursor(x, y))
        glfw.set_scroll_callback(w, lambda _w, dx, dy: self.on_scroll(dx, dy))
        glfw.set_key_callback(w, lambda _w, k, s, a, m: self.on_key(k, a, m))
        glfw.set_char_callback(w, lambda _w, c: self.on_char(c))

    def _gui_wants_mouse(self) -> bool:
        return self.gui is not None and self.show_gui and self.gui.want_capture_mouse

    def on_mouse_button(self, button: int, action: int, mods: int = 0) -> None:
        glfw = import_glfw()
        pressed = action == glfw.PRESS
        if self.gui is not None:
            self.gui.mouse_button(button, pressed)
        if pressed and self._gui_wants_mouse():
            return
        self.controls.button(button, pressed, *self._cursor, shift=bool(mods & glfw.MOD_SHIFT))

    def on_cursor(self, x: float, y: float) -> None:
        self._cursor = (float(x), float(y))
        if self.gui is not None:
            self.gui.mouse_pos(x, y)
        self.controls.cursor(x, y, self._window_size()[0])

    def on_scroll(self, dx: float, dy: float) -> None:
        if self.gui is not None:
            self.gui.scroll(dx, dy)
        if not self._gui_wants_mouse():
            self.controls.scroll(dy)

    def on_char(self, codepoint: int) -> None:
        if self.gui is not None:
            self.gui.char(codepoint)

    def on_key(self, key: int, action: int, mods: int = 0) -> None:
        glfw = import_glfw()
        if self.gui is not None:
            self.gui.key(key, action != glfw.RELEASE, mods)
        if action == glfw.RELEASE:
            return
        if key == glfw.KEY_ESCAPE:
            self.should_close = True
            return
        # a focused panel keeps ImGui's want_capture_keyboard set; only text editing takes keys
        if self.gui is not None and self.show_gui and self.gui.want_text_input:
            return
        shift = bool(mods & glfw.MOD_SHIFT)
        moves = {glfw.KEY_LEFT: (-1, 0, 0), glfw.KEY_RIGHT: (1, 0, 0), glfw.KEY_UP: (0, 1, 0),
                 glfw.KEY_DOWN: (0, -1, 0), glfw.KEY_PAGE_UP: (0, 0, 1), glfw.KEY_PAGE_DOWN: (0, 0, -1)}
        if key in moves:
            dx, dy, dz = moves[key]
            if shift and dz == 0:     # turn: left/right = yaw about the light's y, up/down = pitch
                self.move_light(self.selected, yaw=-dx * LIGHT_TURN, pitch=-dy * LIGHT_TURN)
            else:
                self.move_light(self.selected, translate=(dx * LIGHT_STEP, dy * LIGHT_STEP, dz * LIGHT_STEP))
        elif glfw.KEY_1 <= key <= glfw.KEY_9 and key - glfw.KEY_1 < len(self.models):
            self.selected = key - glfw.KEY_1
        elif key == glfw.KEY_R:
            self.reset_camera()
        elif key == glfw.KEY_L:
            for n in range(len(self.models)):
                self.set_light_pose(n, self.scene.light)
        elif key in (glfw.KEY_P, glfw.KEY_F12):
            self.take_screenshot()
        elif key == glfw.KEY_H:
            self.show_gui = not self.show_gui

    # -- state changes -------------------------------------------------------------

    def reset_camera(self) -> None:
        self.orbit = OrbitCamera.from_camera(self.scene.camera)
        self.controls.camera = self.orbit
        self.controls.moved = True

    def set_light_pose(self, index: int, pose) -> None:
        """Place light ``index`` (model frame → world, rigid 4×4)."""
        self.poses[index] = np.array(pose, np.float64)
        self.renderer.set_light_pose(index, self.poses[index])
        self._dirty = True

    def move_light(self, index: int, **kw) -> None:
        """:func:`~.orbit.move_light` on light ``index`` (translate, yaw, pitch)."""
        self.set_light_pose(index, move_light(self.poses[index], **kw))

    def _resolve_cache(self, options):
        """``cache="auto"`` is the lightmap here (orbiting reuses the light's work; the
        seed's baseline has no cache)."""
        if options.cache == "auto" and self.renderer_kind == "onepass":
            return dataclasses.replace(options, cache="lightmap")
        return options

    def set_options(self, options) -> None:
        self.renderer.set_options(self._resolve_cache(options))
        self.options = self.renderer.options     # what it runs (the baseline fixes some)
        self._browser["dirty"] = True
        self._dirty = True

    # -- one frame -----------------------------------------------------------------

    def _apply_camera(self) -> None:
        if self.camera_path is not None and self.frame <= self.camera_path.keyframes[-1].frame:
            c = self.camera_path.camera(self.frame, self.scene.camera)
            self.orbit = OrbitCamera.from_camera(c)
            self.controls.camera = self.orbit
            self.controls.moved = True
        if self.controls.moved:
            self.renderer.set_camera(self.orbit.to_camera(*self.render_size))
            self.controls.moved = False
            self._dirty = True
            self._bake_ms = self.renderer.bake()      # orbiting: reuse the light from here on

    def _display(self) -> None:
        """Tone-map the renderer's colour texture into the 8-bit target."""
        mgl = self._moderngl
        self._target.use()
        self.ctx.viewport = (0, 0, *self.render_size)
        self.ctx.disable(mgl.DEPTH_TEST | mgl.CULL_FACE | mgl.BLEND)
        self.ctx.scissor = None
        self.renderer.color_texture.use(0)
        scale = 2.0 ** float(self.exposure)
        self._display_prog["u_scale"].value = scale
        self._display_vao.render(mgl.TRIANGLES, vertices=3)
        self._shown_scale = scale

    def render_frame(self) -> bool:
        """Draw one frame (renderer, display pass, GUI, swap) and count it; returns whether
        the renderer ran (it is skipped when nothing changed, unless ``continuous``)."""
        if self.window is not None:
            self._resize()
        self._apply_camera()
        rendered = self.continuous or self._dirty
        if rendered:
            self._shown_scale = None
            t = None
            if self.fused_display and self.exposure is not None:
                scale = 2.0 ** float(self.exposure)
                t = self.renderer.render_display(self._target, scale)
                if t is not None:
                    self._shown_scale = scale
            self.last_fused = t is not None
            self._timings = t if t is not None else self.renderer.render()
            if self._bake_ms:          # baked before this frame, when the camera moved
                self._timings = dataclasses.replace(self._timings, bake_ms=self._bake_ms,
                                                    total_ms=self._timings.total_ms + self._bake_ms)
                self._bake_ms = 0.0
            if self._timings.shadow_ms > 0:
                self._last_shadow_ms = self._timings.shadow_ms
            if self._timings.bake_ms > 0:
                self._last_bake_ms = self._timings.bake_ms
            self._dirty = False
        if self.exposure is None:
            self.exposure = auto_exposure(self.renderer.image())
        if self._shown_scale != 2.0 ** float(self.exposure):     # the target lacks this frame
            self._display()
        if self.window is not None:
            glfw = import_glfw()
            self.ctx.screen.use()
            self.ctx.viewport = (0, 0, *self._fb_size)
            self.ctx.disable(self._moderngl.DEPTH_TEST | self._moderngl.CULL_FACE | self._moderngl.BLEND)
            self._target_tex.use(0)
            self._blit_vao.render(self._moderngl.TRIANGLES, vertices=3)
            if self.gui is not None and self.show_gui:
                self._draw_gui()
            glfw.swap_buffers(self.window)
        else:
            if self.gui is not None and self.show_gui:    # headless GUI (tests): over the target
                self._target.use()
                self._draw_gui()
                self._shown_scale = None
            self.ctx.finish()
        now = time.perf_counter()
        if self._last_frame_t is not None:
            dt = now - self._last_frame_t
            self._fps = 1.0 / dt if self._fps == 0 else 0.9 * self._fps + 0.1 / max(dt, 1e-9)
        self._last_frame_t = now
        self.frame += 1
        return rendered

    # -- GUI -------------------------------------------------------------------------

    def _draw_gui(self) -> None:
        from imgui_bundle import imgui

        from .renderer import OPTION_CHOICES
        dt = (time.perf_counter() - self._last_frame_t) if self._last_frame_t else 1 / 60
        self.gui.new_frame(dt, self._window_size(), self._fb_scale())
        imgui.set_next_window_pos((8, 8), imgui.Cond_.first_use_ever)
        imgui.set_next_window_size((330, 0), imgui.Cond_.first_use_ever)
        imgui.set_next_window_bg_alpha(0.85)
        expanded, _ = imgui.begin("nearfield view", None)
        if expanded:
            t = self._timings
            if t is not None:
                imgui.text(f"shadow pass   {t.shadow_ms:8.2f} ms (last run {self._last_shadow_ms:.2f})")
                if self.renderer.cache_enabled:
                    imgui.text(f"lightmap bake {t.bake_ms:8.2f} ms (last run {self._last_bake_ms:.2f}, "
                               f"{1e3 * self.renderer.lightmap_texel:.3g} mm)")
                imgui.text(f"lighting pass {t.lighting_ms:8.2f} ms")
                imgui.text(f"total         {t.total_ms:8.2f} ms = {1e3 / max(t.total_ms, 1e-6):6.2f} fps")
            imgui.text(f"display       {self._fps:8.2f} fps")
            _, self.continuous = imgui.checkbox("render every frame", self.continuous)
            rw, rh = self.render_size
            imgui.text(f"{rw}×{rh} px  {self.renderer_kind}  {self.gl_renderer[:22]}")
            scales = [0.25, 0.5, 0.75, 1.0]
            cur = min(range(4), key=lambda k: abs(scales[k] - self.render_scale))
            changed, k = imgui.combo("render scale", cur, [f"{x:g}" for x in scales])
            if changed:
                self.set_render_scale(scales[k])
            def section(name):
                flags = imgui.TreeNodeFlags_.default_open if name in self.open_sections else 0
                return imgui.collapsing_header(name, flags)
            if section("Options"):
                if self.renderer_kind == "baseline":
                    from .baseline import SEED_OPTIONS
                    imgui.text_wrapped(f"baseline: the seed's algorithm fixes {', '.join(SEED_OPTIONS)}")
                self._gui_options(imgui, OPTION_CHOICES)
            if section("Light pose"):
                self._gui_light(imgui)
            if section("Measure images"):
                self._gui_browser(imgui)
            if section("Camera"):
                e, g = self.orbit.eye, self.orbit.target
                imgui.text(f"eye    {e[0]:+.3f} {e[1]:+.3f} {e[2]:+.3f} m")
                imgui.text(f"target {g[0]:+.3f} {g[1]:+.3f} {g[2]:+.3f} m")
                changed, fov = imgui.slider_float("fov [deg]", float(self.orbit.fov), 10.0, 120.0, "%.1f")
                if changed:
                    self.orbit.fov = fov
                    self.controls.moved = True
                if imgui.button("reset camera (R)"):
                    self.reset_camera()
            if imgui.button("screenshot (P)"):
                self.take_screenshot()
            imgui.same_line()
            if imgui.button("quit (Esc)"):
                self.should_close = True
        imgui.end()
        self.gui.render()

    def _gui_options(self, imgui, choices) -> None:
        changed_ev, ev = imgui.drag_float("exposure [EV]", float(self.exposure or 0.0), 0.05, -60.0, 60.0, "%.2f")
        if changed_ev:
            self.exposure = ev
        opts = self.options
        for f in dataclasses.fields(opts):
            value = getattr(opts, f.name)
            if f.name in choices:
                items = list(choices[f.name])
                labels = [str(x) for x in items]
                cur = labels.index(str(value)) if str(value) in labels else 0
                changed, idx = imgui.combo(f.name, cur, labels)
                if changed and items[idx] != value:
                    self.set_options(dataclasses.replace(opts, **{f.name: items[idx]}))
                    opts = self.options
            elif isinstance(value, bool):
                changed, v = imgui.checkbox(f.name, value)
                if changed:
                    self.set_options(dataclasses.replace(opts, **{f.name: v}))
                    opts = self.options
            elif isinstance(value, int):
                changed, v = imgui.input_int(f.name, value)
                if changed and v >= 1:
                    self.set_options(dataclasses.replace(opts, **{f.name: int(v)}))
                    opts = self.options
            else:
                imgui.text(f"{f.name} = {value}")

    def _gui_light(self, imgui) -> None:
        if len(self.models) > 1:
            changed, sel = imgui.slider_int("light", self.selected, 0, len(self.models) - 1)
            if changed:
                self.selected = sel
        P = self.poses[self.selected]
        changed, pos = imgui.drag_float3("position [m]", [float(x) for x in P[:3, 3]], 0.01)
        if changed:
            Q = P.copy()
            Q[:3, 3] = pos
            self.set_light_pose(self.selected, Q)
        z = P[:3, 2]
        imgui.text(f"axis +z {z[0]:+.3f} {z[1]:+.3f} {z[2]:+.3f}")
        for label, kw in (("yaw -", {"yaw": LIGHT_TURN}), ("yaw +", {"yaw": -LIGHT_TURN}),
                          ("pitch -", {"pitch": LIGHT_TURN}), ("pitch +", {"pitch": -LIGHT_TURN})):
            if imgui.button(label):
                self.move_light(self.selected, **kw)
            imgui.same_line()
        if imgui.button("reset (L)"):
            self.set_light_pose(self.selected, self.scene.light)

    def _gui_browser(self, imgui) -> None:
        b = self._browser
        m = self.models[b["model"]]
        g = m.geometry.grid
        if len(self.models) > 1:
            changed, v = imgui.slider_int("model", b["model"], 0, len(self.models) - 1)
            if changed:
                gv = self.models[v].geometry.grid
                b.update(model=v, i=gv.n_u // 2, j=gv.n_v // 2, channel=0, dirty=True)
                m = self.models[v]
                g = m.geometry.grid
        for key, n in (("i", g.n_u), ("j", g.n_v)):
            changed, v = imgui.slider_int(key, b[key], 0, n - 1)
            if changed:
                b[key], b["dirty"] = v, True
        chans = list(m.channels)
        changed, c = imgui.combo("channel", b["channel"], chans)
        if changed:
            b["channel"], b["dirty"] = c, True
        if b["dirty"]:
            self._update_browser()
        ni, nj = self._browser_tex.size
        s = min(240.0 / ni, 240.0 / nj)
        # texture row 0 = t index 0; show t growing upwards
        imgui.image(self._browser_ref, (ni * s, nj * s), (0, 1), (1, 0))
        imgui.text(f"measure ({b['i']}, {b['j']}): ±{b['vmax']:.4g} (blue < 0 < red)")

    def _update_browser(self) -> None:
        b = self._browser
        img = np.asarray(self.renderer.measure_image(b["model"], b["i"], b["j"]), np.float64)
        vals = img[..., min(b["channel"], img.shape[-1] - 1)]
        rgb = signed_colormap(vals)
        finite = np.abs(vals[np.isfinite(vals)])
        b["vmax"] = float(finite.max()) if finite.size else 0.0
        rgba = np.concatenate([np.round(rgb * 255).astype(np.uint8),
                               np.full(rgb.shape[:2] + (1,), 255, np.uint8)], axis=-1)
        h, w = rgba.shape[:2]
        if self._browser_tex is None or self._browser_tex.size != (w, h):
            if self._browser_tex is not None:
                self.gui.unregister_texture(self._browser_tex)
                self._browser_tex.release()
            self._browser_tex = self.ctx.texture((w, h), 4, dtype="f1")
            self._browser_tex.filter = (self._moderngl.NEAREST, self._moderngl.NEAREST)
            self._browser_ref = self.gui.register_texture(self._browser_tex)
        self._browser_tex.write(np.ascontiguousarray(rgba).tobytes())
        b["dirty"] = False

    # -- screenshots -----------------------------------------------------------------

    def displayed_image(self) -> np.ndarray:
        """The tone-mapped frame (H, W, 3) uint8, row 0 at the top (no GUI)."""
        data = self._target.read(components=3, dtype="f1")
        w, h = self.render_size
        return np.frombuffer(data, np.uint8).reshape(h, w, 3)[::-1].copy()

    def take_screenshot(self, path=None) -> list[Path]:
        """Write the displayed frame (PNG) and the linear radiance (EXR beside it, float32);
        the default name is the ``screenshot`` path, numbered after the first."""
        from nearfield import io
        if path is None:
            base = self.screenshot_path or Path("nearfield_view.png")
            path = base if self._shots == 0 else base.with_name(f"{base.stem}_{self._shots:03d}{base.suffix}")
        path = Path(path)
        if path.suffix.lower() != ".png":
            raise ConfigError(f"{path}: screenshots are PNG; name it *.png")
        from nearfield.render.mitsuba_render import check_image
        exr = path.with_suffix(".exr")
        radiance = self.renderer.image()
        check_image(radiance, exr)          # a NaN/Inf frame is refused before either file
        self._shots += 1
        png = self._displayed_png_pixels()
        io.write_image(path, png)
        io.write_image(exr, np.asarray(radiance, np.float32), channel_names=("R", "G", "B"))
        self.files += [path, exr]
        self._report(f"screenshot        {path}, {exr}")
        return [path, exr]

    def _displayed_png_pixels(self) -> np.ndarray:
        if self.window is not None or self.gui is None or not self.show_gui:
            return self.displayed_image()
        # headless with the panel drawn over the target: re-run the display pass (no GUI)
        self._display()
        return self.displayed_image()

    # -- main loop -------------------------------------------------------------------

    def run(self, frames: int | None = None) -> ViewResult:
        """Draw frames until ``frames`` are done (required headless; every frame is then
        rendered, ``continuous``), Esc, or the window closes; a ``screenshot`` path given
        to the viewer is written at the end of a ``frames``-limited run. Returns the
        session's :class:`ViewResult`."""
        if self.headless and frames is None:
            raise ConfigError("view --headless needs --frames N")
        if frames is not None:           # a scripted run measures every frame
            self.continuous = True
        glfw = import_glfw() if self.window is not None else None    # headless: no glfw at all
        first = None
        since = "process start" if process_age() is not None else "viewer start"
        sums = np.zeros(3)
        n = 0
        first_t = None
        t_after_first = None
        while not self.should_close:
            if self.window is not None:
                if self.continuous or self._dirty or self.frame < 3 or self.controls.dragging:
                    glfw.poll_events()
                else:                   # idle: sleep until input (the machine may be shared)
                    if self.renderer.bake_pending:
                        self._last_bake_ms = self.renderer.bake()   # ready for the next orbit
                    glfw.wait_events_timeout(0.5)
                if glfw.window_should_close(self.window):
                    break
            rendered = self.render_frame()
            if first is None:
                age = process_age()
                first = age if age is not None else time.perf_counter() - self.t_start
                self._report(f"first frame       {first:.2f} s after {since} ({self.gl_renderer})")
                t_after_first = time.perf_counter()
                first_t = self._timings
            elif rendered:
                t = self._timings
                sums += (t.shadow_ms, t.lighting_ms, t.total_ms)
                n += 1
            if frames is not None and self.frame >= frames:
                break
        wall = time.perf_counter() - t_after_first if t_after_first is not None else 0.0
        if frames is not None and self.screenshot_path is not None and self.frame >= frames:
            self.take_screenshot(self.screenshot_path if self._shots == 0 else None)
        mean = sums / n if n else np.full(3, np.nan)
        if not n and self._timings is not None:
            t = self._timings
            mean = np.array([t.shadow_ms, t.lighting_ms, t.total_ms])
        return ViewResult(first or 0.0, since, self.frame, *map(float, mean),
                          fps=(n / wall if n and wall > 0 else float("nan")),
                          exposure=float(self.exposure or 0.0), gl_renderer=self.gl_renderer,
                          size=self.render_size, files=list(self.files),
                          first_shadow_ms=float(first_t.shadow_ms) if first_t else 0.0,
                          first_lighting_ms=float(first_t.lighting_ms) if first_t else 0.0, averaged=n)

    def release(self) -> None:
        """Free GL objects, the GUI and the window."""
        if self.gui is not None:
            self.gui.release()
            self.gui = None
        if self._browser_tex is not None:
            self._browser_tex.release()
            self._browser_tex = None
        self.renderer.release()
        for o in (self._display_vao, self._display_prog, self._blit_vao, self._blit_prog,
                  self._target, self._target_tex, self._target_depth):
            o.release()
        self._close_surface()

    def _close_surface(self) -> None:
        """Destroy the window (and glfw), or release the headless context."""
        if self.window is not None:
            glfw = import_glfw()
            glfw.destroy_window(self.window)
            glfw.terminate()
            self.window = None
        else:
            self.ctx.release()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()
