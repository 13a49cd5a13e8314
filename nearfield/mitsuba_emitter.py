"""The base of nearfield's Mitsuba Python emitters (DESIGN §8, §11), and their registration.

Every Python emitter of the product — the synthetic sources of :mod:`nearfield.acquire.volpath`
and the light-field model of :mod:`nearfield.render.emitter` — subclasses the per-variant
class :func:`emitter_base` returns and is registered through :func:`register_emitter`:

* :func:`emitter_base` (once per Mitsuba variant): ``mi.Emitter`` with the plumbing every
  emitter repeats — no differentiable parameters (``traverse`` / ``parameters_changed``),
  no wavelengths to sample in the RGB variants (:meth:`no_wavelengths`,
  ``pdf_wavelengths``), ``to_string`` from a ``LABEL`` and :meth:`describe`, and the
  records of an area emitter: :meth:`direction_to` (a ``DirectionSample3f`` toward a point
  of the emitter, all but its pdf), :meth:`position_sample` and :meth:`spawn_ray` (a ray
  leaving the emitter's own surface, as ``SurfaceInteraction.spawn_ray`` does).
* :func:`register_emitter` (once per variant and plugin name): defines the class and
  registers it with ``mi.register_emitter``. A :class:`~nearfield.errors.NearfieldError`
  raised by a plugin's constructor is remembered, so :func:`load_scene_dict` re-raises it
  as itself (one line) instead of Mitsuba's RuntimeError with a Python traceback inside.

Mitsuba and Dr.Jit are imported by the caller (:func:`nearfield.backend.import_mitsuba`),
and Dr.Jit here only once a variant's base class is defined.
"""
from __future__ import annotations

import threading
import traceback
from typing import Callable

from nearfield.errors import NearfieldError

__all__ = ["emitter_base", "register_emitter", "load_scene_dict", "black_bsdf"]

_lock = threading.Lock()
_BASES: dict[str, type] = {}
_CLASSES: dict[tuple[str, str], type] = {}
_PLUGIN_ERRORS: list[NearfieldError] = []


def black_bsdf() -> dict:
    """A black diffuse BSDF (an emitter's housing: it absorbs what falls back on it)."""
    return {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}}


def emitter_base(mi) -> type:
    """The base class of nearfield's emitters for Mitsuba's current variant (see the module
    docstring). Subclasses set ``LABEL`` and ``m_flags`` and implement the sampling."""
    variant = mi.variant()
    with _lock:
        if variant not in _BASES:
            _BASES[variant] = _define_base(mi)
        return _BASES[variant]


def _define_base(mi) -> type:
    import drjit as dr
    # the variant's wavelength type (Color0f in RGB variants: no wavelengths to sample)
    Wavelength = type(dr.zeros(mi.SurfaceInteraction3f).wavelengths)

    class NearfieldEmitter(mi.Emitter):
        """nearfield's Python emitter plumbing (see :mod:`nearfield.mitsuba_emitter`)."""

        LABEL = "NearfieldEmitter"

        def describe(self) -> dict:
            """Fields shown by ``to_string`` (name → value)."""
            return {}

        def no_wavelengths(self):
            return dr.zeros(Wavelength)

        def direction_to(self, it, p, n, uv):
            """(ds, dist², cos θ_p): the direction sample from ``it`` toward the emitter's
            point ``p`` with normal ``n`` (``ds.pdf`` left for the caller's density)."""
            v = p - it.p
            dist2 = dr.squared_norm(v)
            dist = dr.sqrt(dist2)
            d = v / dr.maximum(dist, 1e-30)
            ds = dr.zeros(mi.DirectionSample3f)
            ds.p, ds.n, ds.uv, ds.time, ds.d, ds.dist = p, n, uv, it.time, d, dist
            ds.delta = mi.Bool(False)
            ds.emitter = mi.EmitterPtr(self)
            return ds, dist2, -dr.dot(d, n)

        def position_sample(self, time, p, n, uv, pdf, delta: bool = False):
            """A ``PositionSample3f`` at ``p`` (normal ``n``, None for a point) of density ``pdf``."""
            ps = dr.zeros(mi.PositionSample3f)
            ps.p, ps.time, ps.uv = p, time, uv
            if n is not None:
                ps.n = n
            ps.pdf = pdf
            ps.delta = mi.Bool(delta)
            return ps

        def spawn_ray(self, p, n, w, time):
            """The ray from ``p`` on the emitter's surface (normal ``n``) in direction ``w``,
            its origin moved off that surface as ``SurfaceInteraction.spawn_ray`` does."""
            o = p + n * ((1.0 + dr.max(dr.abs(p))) * mi.math.RayEpsilon)
            return mi.Ray3f(o, w, time, dr.zeros(Wavelength))

        def point_ray(self, p, w, time):
            """The ray from the point ``p`` in direction ``w`` (a delta-position emitter)."""
            return mi.Ray3f(p, w, time, dr.zeros(Wavelength))

        def pdf_wavelengths(self, wavelengths, active=True):
            return dr.zeros(mi.Color3f)

        def traverse(self, callback):
            pass

        def parameters_changed(self, keys):
            pass

        def to_string(self):
            fields = ", ".join(f"{k}={v}" for k, v in self.describe().items())
            return f"{self.LABEL}[{fields}]"

    return NearfieldEmitter


def register_emitter(mi, name: str, define: Callable[[object, type], type]) -> type:
    """Register (once per variant) the emitter plugin ``name`` whose class is
    ``define(mi, emitter_base(mi))``, and return that class."""
    key = (mi.variant(), name)
    with _lock:
        if key in _CLASSES:
            return _CLASSES[key]
    base = emitter_base(mi)
    with _lock:
        if key not in _CLASSES:
            cls = define(mi, base)
            _CLASSES[key] = cls
            mi.register_emitter(name, lambda props: _instantiate(cls, props))
        return _CLASSES[key]


def _instantiate(cls, props):
    """``cls(props)``, remembering a library error for :func:`load_scene_dict`: Mitsuba's
    parser turns any exception of a plugin constructor into a RuntimeError whose text
    holds the whole Python traceback.

    A constructor that raises after ``mi.Emitter.__init__`` leaves a half-built emitter
    that Dr.Jit has already registered: while the traceback's frames hold it, every later
    symbolic call on an emitter of the process traces it too, and fails on its missing
    attributes. Clearing the frames' locals lets it die at once."""
    try:
        return cls(props)
    except Exception as e:
        traceback.clear_frames(e.__traceback__)
        if isinstance(e, NearfieldError):
            with _lock:
                _PLUGIN_ERRORS.append(e)
        raise


def load_scene_dict(mi, scene_dict: dict):
    """``mi.load_dict(scene_dict)``; a :class:`NearfieldError` raised while one of
    nearfield's emitter plugins was built is re-raised as itself (one line), not as
    Mitsuba's RuntimeError with a traceback inside."""
    with _lock:
        _PLUGIN_ERRORS.clear()
    try:
        return mi.load_dict(scene_dict)
    except RuntimeError:
        with _lock:
            err = _PLUGIN_ERRORS.pop() if _PLUGIN_ERRORS else None
            _PLUGIN_ERRORS.clear()
        if err is not None:
            raise err from None
        raise
