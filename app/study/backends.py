"""The renderers a study times and compares (:class:`RenderBackend`)."""
from __future__ import annotations

import abc
import os
import statistics
import time

import numpy as np

from nearfield.errors import BackendError, ConfigError, NearfieldError

from .config import RenderChoice


class RenderBackend(abc.ABC):
    """A renderer the study can time and compare. ``available()`` returns None or the
    reason it cannot run; ``render(model, scene, choice, seed)`` returns (image (H, W, 3)
    float64, seconds per image)."""

    name = "?"
    #: process CPU seconds (all threads, :func:`cpu_seconds`) of the span the last
    #: :meth:`render` timed, per image; None when the back end does not measure it
    last_cpu_s: float | None = None

    @abc.abstractmethod
    def available(self) -> str | None:
        """None when the back end can render here, else the reason (one line)."""

    @abc.abstractmethod
    def render(self, model, scene, choice: RenderChoice, seed: int):
        """(image (H, W, 3) float64 radiance, seconds per image)."""


class MitsubaBackend(RenderBackend):
    """Mitsuba global illumination (:func:`nearfield.render.mitsuba_render.render_model`).
    A 1-spp render first compiles the kernels (Dr.Jit JIT, not timed: its cost depends on
    what the process compiled before); the time is the wall clock of the render proper
    (scene load included)."""

    name = "mitsuba"

    def available(self):
        return None

    def render(self, model, scene, choice, seed):
        from nearfield.render.mitsuba_render import render_model
        render_model(model, scene, integrator=choice.integrator, spp=1, max_depth=choice.max_depth,
                     seed=seed)
        t0, c0 = time.perf_counter(), cpu_seconds()
        img = render_model(model, scene, integrator=choice.integrator, spp=choice.spp,
                           max_depth=choice.max_depth, seed=seed)
        self.last_cpu_s = cpu_seconds() - c0
        return img, time.perf_counter() - t0


class GLBackend(RenderBackend):
    """The GPU renderer (:mod:`nearfield.render.gl.renderer`): ``GLRenderer(ctx, scene,
    [model], options=GLOptions(**choice.gl))``; the time is the median wall-clock frame
    time (``FrameTimings.total_ms``) over ``frames`` frames after ``warmup`` frames, the CPU
    time (:attr:`last_cpu_s`) the mean over those frames (a software GL's rasteriser
    threads are the process's own)."""

    name = "gl"

    def __init__(self, frames: int = 10, warmup: int = 2):
        self.frames, self.warmup = frames, warmup
        self._ctx = None
        self._reason = ...

    def available(self):
        if self._reason is ...:
            try:
                from nearfield.render.gl import context as _c  # noqa: F401
                from nearfield.render.gl import renderer as _r  # noqa: F401
                self._reason = None
            except ImportError as e:
                self._reason = f"GPU renderer not available ({e.__class__.__name__}: {e})"
        return self._reason

    def context(self):
        if self._ctx is None:
            from nearfield.render.gl.context import create_context
            self._ctx = create_context(headless=True)
        return self._ctx

    def frame_times(self, model, scene, options: dict, moving: bool = False
                    ) -> tuple[np.ndarray, list[float], list[float]]:
        """(image, static-light ms per frame, moving-light ms per frame — empty unless
        ``moving``): FrameTimings.total_ms of ``frames`` frames after ``warmup``; a moving
        light redoes the shadow maps every frame (``invalidate_shadows``)."""
        from nearfield.render.gl.renderer import GLOptions, GLRenderer
        try:
            opts = GLOptions(**options)
        except TypeError as e:
            raise ConfigError(f"render.gl: {e}") from None
        try:
            r = GLRenderer(self.context(), scene, [model], options=opts)
            try:
                for _ in range(self.warmup):
                    r.render()
                c0 = cpu_seconds()
                ms = [float(r.render().total_ms) for _ in range(self.frames)]
                self.last_cpu_s = (cpu_seconds() - c0) / max(self.frames, 1)
                img = np.asarray(r.image(), np.float64)[..., :3]
                mv = []
                if moving:
                    for _ in range(self.frames):
                        r.invalidate_shadows()
                        mv.append(float(r.render().total_ms))
            finally:
                r.release()
        except NearfieldError:
            raise
        except Exception as e:    # moderngl raises plain Exception (shader compile/link, context)
            first = (str(e).strip().splitlines() or [type(e).__name__])[0]
            raise BackendError(f"GPU renderer failed: {type(e).__name__}: {first}") from None
        return img, ms, mv

    def render(self, model, scene, choice, seed):
        self.last_cpu_s = None
        img, ms, _ = self.frame_times(model, scene, dict(choice.gl))
        return img, statistics.median(ms) / 1000.0


def cpu_seconds() -> float:
    """CPU seconds used so far by this process (every thread: Dr.Jit's and a software GL's
    workers included) and by its waited-for child processes (user + system). Differences
    of it beside the wall clock show how much a step computed, whatever else the shared
    machine was doing."""
    t = os.times()
    return time.process_time() + t.children_user + t.children_system
