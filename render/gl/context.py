"""OpenGL contexts for the GPU renderer, and the few raw GL calls moderngl 5.13 lacks.

:func:`create_context` gives a moderngl context of at least GL ``require`` (4.5 by
default): EGL headless when asked or when there is no ``DISPLAY`` (Mesa's llvmpipe on a
machine without a GPU, the driver's EGL on an NVIDIA one), otherwise moderngl's default
standalone context (GLX/WGL). Failure is one :class:`~nearfield.errors.ConfigError` line.

:class:`RawGL` (DESIGN §11): moderngl 5.13 has no depth texture arrays and cannot attach a
texture array to a framebuffer, so the renderer creates its layered shadow-map target
itself — ``glTexImage3D(GL_TEXTURE_2D_ARRAY, GL_DEPTH_COMPONENT32F)`` plus
``glFramebufferTexture`` (a *layered* attachment: one instanced draw whose geometry shader
writes ``gl_Layer`` fills every layer) — through function pointers from
``eglGetProcAddress`` (EGL) or ``glXGetProcAddressARB`` (GLX). The shaders that sample it
declare ``layout(binding = N)`` (assigning a ``sampler2DArrayShadow`` uniform from moderngl
silently fails), and the renderer binds the texture to unit N before each draw.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import functools
import os
import sys

from nearfield.errors import ConfigError

__all__ = ["create_context", "RawGL", "GL_TEXTURE_2D_ARRAY", "import_glfw", "gl_size_limit",
           "check_framebuffer_size"]

GL_TEXTURE0 = 0x84C0
GL_TEXTURE_2D_ARRAY = 0x8C1A
GL_DEPTH_COMPONENT = 0x1902
GL_DEPTH_COMPONENT32F = 0x8CAC
GL_DEPTH_COMPONENT24 = 0x81A6
GL_FLOAT = 0x1406
GL_UNSIGNED_BYTE = 0x1401
GL_RGBA = 0x1908
GL_TEXTURE_MIN_FILTER = 0x2801
GL_TEXTURE_MAG_FILTER = 0x2800
GL_TEXTURE_WRAP_S = 0x2802
GL_TEXTURE_WRAP_T = 0x2803
GL_NEAREST = 0x2600
GL_LINEAR = 0x2601
GL_CLAMP_TO_EDGE = 0x812F
GL_TEXTURE_COMPARE_MODE = 0x884C
GL_TEXTURE_COMPARE_FUNC = 0x884D
GL_COMPARE_REF_TO_TEXTURE = 0x884E
GL_LEQUAL = 0x0203
GL_FRAMEBUFFER = 0x8D40
GL_DEPTH_ATTACHMENT = 0x8D00
GL_FRAMEBUFFER_COMPLETE = 0x8CD5
GL_NONE = 0
GL_UNPACK_ALIGNMENT = 0x0CF5


def create_context(*, headless: bool | None = None, require: int = 450):
    """A moderngl context with GL ≥ ``require`` (e.g. 450 = 4.5).

    ``headless=None`` picks EGL when ``DISPLAY`` is unset, else the default standalone
    context; ``True`` forces EGL, ``False`` forces the default. Raises ConfigError (one
    line) when no context of that version can be created."""
    import moderngl
    if headless is None:
        headless = not os.environ.get("DISPLAY")
    tries = [("egl", {"backend": "egl"})] if headless else [("default", {}), ("egl", {"backend": "egl"})]
    errors = []
    for name, kw in tries:
        try:
            ctx = moderngl.create_standalone_context(require=require, **kw)
        except Exception as e:   # moderngl raises plain Exception with multi-line text
            errors.append(f"{name}: {str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__}")
            continue
        if ctx.version_code < require:
            errors.append(f"{name}: GL {ctx.version_code} < {require}")
            ctx.release()
            continue
        ctx.extra = {"backend": name}
        return ctx
    raise ConfigError(f"no OpenGL {require // 100}.{require % 100 // 10} context "
                      f"({'; '.join(errors)}); on a machine without a GPU install Mesa's EGL (libegl-mesa0)")


def gl_size_limit(ctx) -> int:
    """Largest side [px] of a colour texture, depth renderbuffer and viewport of ``ctx``:
    min(GL_MAX_TEXTURE_SIZE, GL_MAX_RENDERBUFFER_SIZE, GL_MAX_VIEWPORT_DIMS)."""
    info = ctx.info
    sizes = [info.get("GL_MAX_TEXTURE_SIZE"), info.get("GL_MAX_RENDERBUFFER_SIZE")]
    vp = info.get("GL_MAX_VIEWPORT_DIMS")
    sizes += list(vp) if isinstance(vp, (tuple, list)) else [vp]
    known = [int(x) for x in sizes if isinstance(x, (int, float)) and x > 0]
    return min(known) if known else 16384


def check_framebuffer_size(ctx, size, what: str, *, bytes_per_pixel: float = 0.0) -> None:
    """One-line ConfigError naming ``what`` when a ``size`` = (width, height) framebuffer
    exceeds the context's GL limits (:func:`gl_size_limit`) or, with ``bytes_per_pixel``,
    the memory :func:`nearfield.limits.check_memory` allows."""
    w, h = (int(x) for x in size)
    limit = gl_size_limit(ctx)
    if w > limit or h > limit:
        raise ConfigError(f"{what}: {w}×{h} pixels exceed this OpenGL's limit of {limit} per side "
                          f"({ctx.info.get('GL_RENDERER', 'GL')}: GL_MAX_TEXTURE_SIZE / "
                          "GL_MAX_RENDERBUFFER_SIZE / GL_MAX_VIEWPORT_DIMS)")
    if bytes_per_pixel:
        from nearfield.limits import check_memory
        check_memory(f"{what}: {w}×{h} pixels", float(w) * h * bytes_per_pixel)


def import_glfw():
    """The ``glfw`` module (pyGLFW), imported without its start-up probe.

    Unless ``PYGLFW_LIBRARY`` names a library, pyGLFW globs the library directories and
    runs one Python *subprocess* per libglfw it finds to read its version (~0.1 s of CPU
    each, more on a loaded machine). Where the wheel bundles libglfw (``glfw/x11``, or
    ``glfw/wayland`` in a Wayland session or with ``PYGLFW_LIBRARY_VARIANT=wayland``, the
    variant pyGLFW itself prefers) and no system libglfw is installed, this points
    ``PYGLFW_LIBRARY`` at that file first, which pyGLFW loads directly; a
    ``PYGLFW_LIBRARY`` already set, or a system libglfw, is left to pyGLFW."""
    mod = sys.modules.get("glfw")
    if mod is not None:
        return mod
    if not os.environ.get("PYGLFW_LIBRARY") and sys.platform.startswith("linux"):
        lib = _bundled_glfw()
        if lib is not None:
            os.environ["PYGLFW_LIBRARY"] = lib
    import glfw
    return glfw


def _bundled_glfw() -> str | None:
    """The wheel's libglfw.so for pyGLFW's preferred variant, None when absent or when a
    system libglfw exists (pyGLFW would then choose by version)."""
    import importlib.util
    spec = importlib.util.find_spec("glfw")
    if spec is None or not spec.submodule_search_locations:
        return None
    package = list(spec.submodule_search_locations)[0]
    variant = os.environ.get("PYGLFW_LIBRARY_VARIANT", "").lower()
    if variant not in ("x11", "wayland"):
        variant = "wayland" if os.environ.get("XDG_SESSION_TYPE") == "wayland" else "x11"
    path = os.path.join(package, variant, "libglfw.so")
    if not os.path.isfile(path):
        return None
    dirs = ["/usr/lib64", "/usr/local/lib64", "/usr/lib", "/usr/local/lib", "/usr/lib/x86_64-linux-gnu",
            "/usr/lib/aarch64-linux-gnu", os.path.join(sys.prefix, "lib"),
            *os.environ.get("LD_LIBRARY_PATH", "").split(":")]
    for d in dirs:
        try:
            names = os.listdir(d) if d else ()
        except OSError:
            continue
        if any(n.startswith(("libglfw", "glfw")) and ".so" in n for n in names):
            return None
    return path


@functools.lru_cache(maxsize=None)
def _library(name: str, soname: str):
    """ctypes handle of a shared library: its usual soname first (dlopen, no subprocess),
    else ``ctypes.util.find_library`` (which runs ldconfig / the compiler); None if absent."""
    for candidate in (soname, None):
        try:
            return ctypes.CDLL(candidate or ctypes.util.find_library(name) or soname)
        except OSError:
            continue
    return None


def _egl_current() -> bool:
    """Whether an EGL context is current on this thread (then EGL resolves GL names)."""
    lib = _library("EGL", "libEGL.so.1")
    if lib is None:
        return False
    f = lib.eglGetCurrentContext
    f.restype = ctypes.c_void_p
    return bool(f())


def _proc_loader():
    """A function name → address lookup for the current context's GL: eglGetProcAddress
    when an EGL context is current (headless, or a glfw window on the EGL API), else
    glXGetProcAddressARB."""
    if _egl_current():
        get = _library("EGL", "libEGL.so.1").eglGetProcAddress
    else:
        lib = _library("GL", "libGL.so.1")
        if lib is None:
            raise ConfigError("cannot load libGL (libGL.so.1) for the current GL context")
        get = lib.glXGetProcAddressARB
    get.restype = ctypes.c_void_p
    get.argtypes = [ctypes.c_char_p]

    def load(name: str, restype, *argtypes):
        addr = get(name.encode())
        if not addr:
            raise ConfigError(f"OpenGL function {name} not found")
        return ctypes.CFUNCTYPE(restype, *argtypes)(addr)
    return load


class RawGL:
    """The handful of GL 4.5 entry points the renderer needs beyond moderngl."""

    def __init__(self, ctx):
        load = _proc_loader()
        u, i, p, v = ctypes.c_uint, ctypes.c_int, ctypes.c_void_p, None
        self.GenTextures = load("glGenTextures", v, i, ctypes.POINTER(u))
        self.DeleteTextures = load("glDeleteTextures", v, i, ctypes.POINTER(u))
        self.BindTexture = load("glBindTexture", v, u, u)
        self.ActiveTexture = load("glActiveTexture", v, u)
        self.TexImage3D = load("glTexImage3D", v, u, i, i, i, i, i, i, u, u, p)
        self.TexSubImage3D = load("glTexSubImage3D", v, u, i, i, i, i, i, i, i, u, u, p)
        self.TexParameteri = load("glTexParameteri", v, u, u, i)
        self.GenFramebuffers = load("glGenFramebuffers", v, i, ctypes.POINTER(u))
        self.DeleteFramebuffers = load("glDeleteFramebuffers", v, i, ctypes.POINTER(u))
        self.BindFramebuffer = load("glBindFramebuffer", v, u, u)
        self.FramebufferTexture = load("glFramebufferTexture", v, u, u, u, i)
        self.FramebufferTextureLayer = load("glFramebufferTextureLayer", v, u, u, u, i, i)
        self.CheckFramebufferStatus = load("glCheckFramebufferStatus", u, u)
        self.DrawBuffer = load("glDrawBuffer", v, u)
        self.ReadBuffer = load("glReadBuffer", v, u)
        self.PixelStorei = load("glPixelStorei", v, u, i)
        self.GetIntegerv = load("glGetIntegerv", v, u, ctypes.POINTER(i))

    def depth_array(self, size: int, layers: int, *, compare: bool = True, linear: bool = True,
                    bits: int = 32) -> int:
        """A ``size``² × ``layers`` GL_DEPTH_COMPONENT32F texture array (linear or nearest
        filtering; depth comparison ≤ when ``compare``); returns its GL name."""
        name = ctypes.c_uint(0)
        fmt = GL_DEPTH_COMPONENT32F if bits == 32 else GL_DEPTH_COMPONENT24
        self.GenTextures(1, ctypes.byref(name))
        t = GL_TEXTURE_2D_ARRAY
        self.ActiveTexture(GL_TEXTURE0)
        self.BindTexture(t, name.value)
        self.TexImage3D(t, 0, fmt, size, size, layers, 0, GL_DEPTH_COMPONENT, GL_FLOAT, None)
        f = GL_LINEAR if linear else GL_NEAREST
        for k, val in ((GL_TEXTURE_MIN_FILTER, f), (GL_TEXTURE_MAG_FILTER, f),
                       (GL_TEXTURE_WRAP_S, GL_CLAMP_TO_EDGE), (GL_TEXTURE_WRAP_T, GL_CLAMP_TO_EDGE)):
            self.TexParameteri(t, k, val)
        if compare:
            self.TexParameteri(t, GL_TEXTURE_COMPARE_MODE, GL_COMPARE_REF_TO_TEXTURE)
            self.TexParameteri(t, GL_TEXTURE_COMPARE_FUNC, GL_LEQUAL)
        self.BindTexture(t, 0)
        return name.value

    def layered_depth_framebuffer(self, texture: int) -> int:
        """A framebuffer whose depth attachment is every layer of ``texture`` (layered
        rendering: the geometry shader's ``gl_Layer`` picks the layer); no colour."""
        return self._depth_only_framebuffer(
            lambda: self.FramebufferTexture(GL_FRAMEBUFFER, GL_DEPTH_ATTACHMENT, texture, 0),
            "layered shadow framebuffer")

    def layer_framebuffer(self, texture: int, layer: int) -> int:
        """A framebuffer whose depth attachment is layer ``layer`` of ``texture`` (one draw
        per layer; what moderngl cannot attach)."""
        return self._depth_only_framebuffer(
            lambda: self.FramebufferTextureLayer(GL_FRAMEBUFFER, GL_DEPTH_ATTACHMENT, texture, 0, layer),
            "shadow layer framebuffer")

    def _depth_only_framebuffer(self, attach, what: str) -> int:
        """A new framebuffer, ``attach()`` run while it is bound, no colour buffers; the
        previous draw framebuffer binding is restored. ConfigError if incomplete."""
        fbo = ctypes.c_uint(0)
        prev = ctypes.c_int(0)
        self.GetIntegerv(0x8CA6, ctypes.byref(prev))   # GL_DRAW_FRAMEBUFFER_BINDING
        self.GenFramebuffers(1, ctypes.byref(fbo))
        self.BindFramebuffer(GL_FRAMEBUFFER, fbo.value)
        attach()
        self.DrawBuffer(GL_NONE)
        self.ReadBuffer(GL_NONE)
        status = self.CheckFramebufferStatus(GL_FRAMEBUFFER)
        self.BindFramebuffer(GL_FRAMEBUFFER, prev.value)
        if status != GL_FRAMEBUFFER_COMPLETE:
            raise ConfigError(f"{what} incomplete (status 0x{status:x})")
        return fbo.value

    def bind_array(self, unit: int, texture: int) -> None:
        self.ActiveTexture(GL_TEXTURE0 + unit)
        self.BindTexture(GL_TEXTURE_2D_ARRAY, texture)
        self.ActiveTexture(GL_TEXTURE0)

    def write_array_level(self, texture: int, level: int, data, width: int, height: int, layers: int) -> None:
        """Upload RGBA8 ``data`` (layers, height, width, 4) into mip ``level`` of a texture
        array (moderngl's TextureArray.write has no level argument)."""
        import numpy as np
        buf = np.ascontiguousarray(data, dtype=np.uint8)
        self.ActiveTexture(GL_TEXTURE0)
        self.BindTexture(GL_TEXTURE_2D_ARRAY, texture)
        self.PixelStorei(GL_UNPACK_ALIGNMENT, 1)
        self.TexSubImage3D(GL_TEXTURE_2D_ARRAY, level, 0, 0, 0, width, height, layers, GL_RGBA,
                           GL_UNSIGNED_BYTE, buf.ctypes.data_as(ctypes.c_void_p))
        self.BindTexture(GL_TEXTURE_2D_ARRAY, 0)

    def delete_texture(self, texture: int) -> None:
        n = ctypes.c_uint(texture)
        self.DeleteTextures(1, ctypes.byref(n))

    def delete_framebuffer(self, fbo: int) -> None:
        n = ctypes.c_uint(fbo)
        self.DeleteFramebuffers(1, ctypes.byref(n))

    def bind_framebuffer(self, fbo: int) -> None:
        self.BindFramebuffer(GL_FRAMEBUFFER, fbo)
