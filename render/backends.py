"""The renderers, by name: ``mitsuba`` (global illumination) and ``gl`` (the GPU renderer).

One interface (:class:`RenderBackend`): ``render(model, scene, options, seed)`` renders a
model (a :class:`~nearfield.model.LightFieldModel` or a model file) in a
:class:`~nearfield.render.scene.Scene` and returns ``(image, seconds)`` — the (H, W, 3)
float64 linear radiance and the wall-clock seconds of what the back end times (a
Mitsuba render; a GL frame) — and leaves :attr:`~RenderBackend.last_cpu_s` (process CPU
seconds of that span, :func:`cpu_seconds`) and :attr:`~RenderBackend.last_description` (one
line: what was rendered and how) beside it. :func:`create_backend` makes one by name; the
command line, the demo and the study all render through it. A Mitsuba XML scene
(:class:`~nearfield.render.xml_scene.XmlScene`) renders with ``mitsuba`` only; ``gl``
refuses it in one line.
"""
from __future__ import annotations

import abc
import importlib.util
import os
import statistics
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nearfield.cluster import cluster_description
from nearfield.errors import BackendError, ConfigError, NearfieldError
from nearfield.modelfile import load_model

from . import mitsuba_render
from .xml_scene import XmlScene, is_xml_scene

__all__ = ["RenderOptions", "RenderBackend", "MitsubaBackend", "GLBackend", "BACKENDS",
           "backend_names", "create_backend", "cpu_seconds"]


@dataclass(frozen=True)
class RenderOptions:
    """What a render asks of its back end. spp: Mitsuba samples per pixel. integrator:
    path | volpath | ptracer. max_depth: longest Mitsuba path (2 = direct light only).
    gl: the GPU renderer's options — (key, value) pairs of :class:`GLOptions` fields, or a
    GLOptions. variant: the Mitsuba variant (None: automatic)."""

    spp: int = 16
    integrator: str = "path"
    max_depth: int = 8
    gl: object = ()
    variant: str | None = None


def cpu_seconds() -> float:
    """CPU seconds used so far by this process (every thread: Dr.Jit's and a software GL's
    workers included) and by its waited-for child processes (user + system). Differences
    of it beside the wall clock show how much a step computed, whatever else the shared
    machine was doing."""
    t = os.times()
    return time.process_time() + t.children_user + t.children_system


class RenderBackend(abc.ABC):
    """A named renderer. ``available()`` returns None or the reason it cannot run here;
    ``render(model, scene, options, seed)`` returns (image (H, W, 3) float64, seconds)."""

    name = "?"
    #: process CPU seconds (all threads, :func:`cpu_seconds`) of the span the last
    #: :meth:`render` timed, per image; None when the back end does not measure it
    last_cpu_s: float | None = None
    #: one line on the last :meth:`render`: renderer, settings, timing
    last_description: str = ""

    @abc.abstractmethod
    def available(self) -> str | None:
        """None when the back end can render here, else the reason (one line)."""

    @abc.abstractmethod
    def render(self, model, scene, options: RenderOptions, seed: int):
        """(image (H, W, 3) float64 radiance, seconds)."""

    def release(self) -> None:
        """Free what the back end holds (a GL context); it can render again afterwards."""


class MitsubaBackend(RenderBackend):
    """Mitsuba global illumination (:func:`nearfield.render.mitsuba_render.render_model`).
    ``warmup``: a 1-spp render first compiles the kernels (Dr.Jit JIT, not timed: its cost
    depends on what the process compiled before); the time is the wall clock of the render
    proper (scene load included). ``progress(done, total)``: called per pass. ``client``: a
    ``distributed.Client`` whose workers render the passes (``render_model``'s ``client``)."""

    name = "mitsuba"

    def __init__(self, warmup: bool = True, progress=None, client=None):
        self.warmup, self.progress, self.client = warmup, progress, client

    def available(self):
        return None

    def render(self, model, scene, options, seed):
        o = options
        kw = dict(integrator=o.integrator, max_depth=o.max_depth, seed=seed, variant=o.variant)
        if self.warmup and self.client is None:     # workers compile in their own processes
            mitsuba_render.render_model(model, scene, spp=1, **kw)
        t0, c0 = time.perf_counter(), cpu_seconds()
        img = mitsuba_render.render_model(model, scene, spp=o.spp, progress=self.progress, client=self.client, **kw)
        self.last_cpu_s = cpu_seconds() - c0
        where = f", {cluster_description(self.client)}" if self.client is not None else ""
        self.last_description = f"mitsuba {o.integrator}, {o.spp} spp, max depth {o.max_depth}, seed {seed}{where}"
        return img, time.perf_counter() - t0


def _gl_modules():
    """(context, renderer, baseline) modules of the GPU renderer, loaded when a GL back end
    first needs them (moderngl and the meshes' loader come with them)."""
    from .gl import baseline, context, renderer
    return context, renderer, baseline


class GLBackend(RenderBackend):
    """The GPU renderer (:mod:`nearfield.render.gl.renderer`; ``renderer="baseline"``: the
    seed's multi-pass :class:`~nearfield.render.gl.baseline.SeedBaselineRenderer`). The
    time is the median wall-clock frame time (``FrameTimings.total_ms``) over ``frames``
    frames after ``warmup`` untimed ones (``warmup=0``: the first frame, shader compilation
    included), the CPU time (:attr:`last_cpu_s`) the mean over those frames (a software GL's
    rasteriser threads are the process's own). ``headless``: as
    :func:`~nearfield.render.gl.context.create_context` (None: EGL without a DISPLAY). A
    failure of the GL library itself is a :class:`BackendError`; a missing moderngl (the
    ``view`` extra) is its ImportError (``available()`` gives the reason beforehand)."""

    name = "gl"

    def __init__(self, frames: int = 10, warmup: int = 2, renderer: str = "onepass",
                 headless: bool | None = True):
        self.frames, self.warmup, self.renderer, self.headless = frames, warmup, renderer, headless
        self._ctx = None
        self._reason = ...
        #: GL_RENDERER of the context, the resolved GLOptions and the first timed frame's
        #: FrameTimings of the last render
        self.last_info: dict = {}

    def available(self):
        if self._reason is ...:
            try:
                _gl_modules()
                if importlib.util.find_spec("moderngl") is None:
                    raise ModuleNotFoundError("No module named 'moderngl'", name="moderngl")
                self._reason = None
            except ImportError as e:
                self._reason = f"GPU renderer not available ({e.__class__.__name__}: {e})"
        return self._reason

    def context(self):
        if self._ctx is None:
            self._ctx = _gl_modules()[0].create_context(headless=self.headless)
        return self._ctx

    def release(self) -> None:
        if self._ctx is not None:
            self._ctx.release()
            self._ctx = None

    def options(self, gl):
        """The GLOptions of ``gl`` (a GLOptions, or (key, value) pairs / a dict of its fields)."""
        GLOptions = _gl_modules()[1].GLOptions
        if isinstance(gl, GLOptions):
            return gl
        try:
            return GLOptions(**dict(gl))
        except TypeError as e:
            raise ConfigError(f"render.gl: {e}") from None

    def frame_times(self, model, scene, gl, moving: bool = False
                    ) -> tuple[np.ndarray, list[float], list[float]]:
        """(image, static-light ms per frame, moving-light ms per frame — empty unless
        ``moving``): FrameTimings.total_ms of ``frames`` frames after ``warmup``; a moving
        light redoes the shadow maps every frame (``invalidate_shadows``)."""
        if isinstance(scene, XmlScene) or (isinstance(scene, (str, Path)) and is_xml_scene(scene)):
            where = scene.path if isinstance(scene, XmlScene) else scene
            raise ConfigError(f"{where}: a Mitsuba XML scene renders with the mitsuba back end only "
                              "(--backend mitsuba); the GPU renderer reads TOML scenes")
        _, R, B = _gl_modules()
        cls = B.SeedBaselineRenderer if self.renderer == "baseline" else R.GLRenderer
        opts = self.options(gl)
        if isinstance(model, (str, Path)):
            model = load_model(model)
        try:
            r = cls(self.context(), scene, [model], options=opts)
            try:
                return self._frames(r, moving)
            finally:
                r.release()
        except (NearfieldError, ImportError):
            raise
        except Exception as e:    # moderngl raises plain Exception (shader compile/link, context)
            first = (str(e).strip().splitlines() or [type(e).__name__])[0]
            raise BackendError(f"GPU renderer failed: {type(e).__name__}: {first}") from None

    def _frames(self, r, moving: bool):
        for _ in range(self.warmup):
            r.render()
        c0 = cpu_seconds()
        timings = [r.render() for _ in range(self.frames)]
        self.last_cpu_s = (cpu_seconds() - c0) / max(self.frames, 1)
        img = np.asarray(r.image(), np.float64)[..., :3]
        self.last_info = {"gl_renderer": self.context().info["GL_RENDERER"], "options": r.options,
                          "first": timings[0]}
        mv = []
        if moving:
            for _ in range(self.frames):
                r.invalidate_shadows()
                mv.append(float(r.render().total_ms))
        return img, [float(t.total_ms) for t in timings], mv

    def render(self, model, scene, options, seed):
        self.last_cpu_s = None
        img, ms, _ = self.frame_times(model, scene, options.gl)
        self.last_description = self._describe()
        return img, statistics.median(ms) / 1000.0

    def _describe(self) -> str:
        o, t = self.last_info["options"], self.last_info["first"]
        frame = "first frame" if self.warmup == 0 else f"frame {self.warmup + 1}"
        compile_note = ", incl. compile" if self.warmup == 0 else ""
        return (f"gl {self.renderer} ({self.last_info['gl_renderer']}), lookup={o.lookup}, "
                f"filtering={o.filtering}, samples={o.samples}, shadows={o.shadows}, storage={o.storage}, "
                f"shadow_size={o.shadow_size}, supersample={o.supersample}; {frame} "
                f"{t.total_ms:.0f} ms (shadow {t.shadow_ms:.0f}, lighting {t.lighting_ms:.0f}{compile_note})")


#: the back ends by name
BACKENDS: dict[str, type[RenderBackend]] = {"mitsuba": MitsubaBackend, "gl": GLBackend}


def backend_names() -> tuple[str, ...]:
    return tuple(BACKENDS)


def create_backend(name: str, **settings) -> RenderBackend:
    """The back end ``name`` with its constructor's ``settings``; an unknown name is a
    one-line ConfigError naming the known ones."""
    cls = BACKENDS.get(name)
    if cls is None:
        raise ConfigError(f"render back end {name!r}: unknown; known: {', '.join(BACKENDS)}")
    return cls(**settings)
