"""Mitsuba emitter plugin ``"nearfield_lightfield"``: a light-field model as a light (DESIGN §8).

The model (:class:`~nearfield.model.LightFieldModel`, metres, source frame with S at
z = z_s and M at z = z_s + d) becomes a ``rectangle`` shape covering the support of the
basis on S (grid extent ± basis support) with the Python emitter attached. The
*shape* carries the scaling of the unit square onto that rectangle; the *emitter*
carries only the rigid frame model → world, ``to_world @ model.pose`` (DESIGN §11).
Scene units are metres. Mitsuba users go through the facade :mod:`nearfield.mitsuba`
(``import nearfield.mitsuba`` registers the plugin; docs/mitsuba.md).

``emitter_dict("lamp.exr")`` returns, for a model with pose I and S support
[-0.02, 0.02]² at z_s = 0, the plain dictionary::

    {"type": "rectangle",
     "to_world": ScalarTransform4f(frame @ translate(centre) @ scale(half_u, half_v, 1)),
     "emitter": {"type": "nearfield_lightfield",
                 "model": "lamp.exr",                 # a path, or a registry key
                 "to_world": ScalarTransform4f(frame)}}   # rigid

and :func:`emitter_xml` the same as a Mitsuba 3 XML ``<shape>`` element. Written by hand,
the rectangle must be the support rectangle in the emitter's frame (its four corners at
``to_world @ (centre ± half, z_s)``, :func:`support_rectangle`): the emitter evaluates the
model at the hit point and samples its own rectangle, so a smaller shape loses light and a
larger one disagrees with the emitter's sampling. :func:`check_scene` checks it after
loading (:func:`shape_problem`, to float32 rounding; :func:`nearfield.mitsuba.load_scene`
and the render stage call it): a one-line :class:`~nearfield.errors.ConfigError` giving
both extents. The emitter cannot check by itself in Mitsuba 3.9: ``set_shape`` is not
dispatched to Python, and while a render traces it, Dr.Jit traces every live emitter of
the variant, whose shapes (held by a plain pointer) may be gone.

Variants (:func:`supports_variant`): the JIT variants with RGB or monochrome spectra,
``llvm_ad_rgb``, ``cuda_ad_rgb``, ``llvm_ad_mono``, ``cuda_ad_mono`` (mono: the luminance
Y = 0.212671 R + 0.715160 G + 0.072169 B of a three-channel model, Mitsuba's own RGB →
mono conversion; a one-channel model as it is). The Dr.Jit code needs JIT arrays (no
``scalar_*``), an RGB model has no spectrum (no ``*_spectral``) and no polarisation state
(no ``*_polarized``). In those the name is registered too, as a plugin whose constructor
raises the one line naming the supported variants and the current one
(:func:`register_if_supported`), instead of Mitsuba's "plugin not found" or a crash.

What the plugin computes (Dr.Jit, vectorised; per-model constants are opaque):

* ``eval(si)``: L̂ of the model for light leaving S at ``si.p`` in the direction
  ``si.to_world(si.wi)`` (toward the viewer), 0 for directions with z ≤ 0 in the model
  frame. Sums L_ijkl φ_ij χ_kl over the basis functions covering the point (gathers from
  the coefficient array; φ evaluated from its polynomial pieces; the exact model's 1/G).
  Negative radiance is returned as is (signed models).
* ``sample_direction(it, sample)``: a measure ij is chosen per lane with probability
  P_ij(x) = (1 − ε)·w_ij(x)/Σw + ε/N, w_ij ≈ radiance of measure ij toward x (max of |L|
  over the 3×3 cells around the cell that the ray c_ij → x meets on M, times 1/G for the
  exact model) · cosθ_y/r², ε = 0.1 (N ≤ ~100 positions; the walk is unrolled).
  The uniform is reused, and (u, v) = c_ij + h·(F⁻¹(U₀), F⁻¹(U₁)) with the basis inverse
  CDF. Density on S: p_A(y) = Σ_ij P_ij(x)·φ_ij(y)/(h_u h_v); pdf in solid angle
  p_A·r²/cosθ_y; weight L̂·(cosθ_y/r²)/p_A. ``pdf_direction`` returns the same density.
* ``sample_ray``: an alias table (numpy, O(n) to build, O(1) per sample) over
  a_n = Σ_c |E_n,c| (n = ijkl; E the measurements, proportional to |L_ijkl|·h²·A_kl)
  picks n from ``sample2.x`` (refined below float32 resolution by the otherwise unused
  wavelength sample, in float64; the remainder inside the alias column is reused for u,
  so low-discrepancy samplers stay stratified through the choice), (u, v) from the
  basis inverse CDF, (s, t) uniform in cell kl of image ij (per-image origins) from ``sample3``; the
  ray goes from (u, v, z_s) toward (s, t, z_s + d). Weight per channel:
  L_n,c·h_u h_v A·(Σa/a_n) for the exact model (times G(y, m) for the shift-invariant
  one, whose L̂·G carries the geometric term), so E[weight] = model.flux() (exact) and
  the flux through any receiver is the model's. A normalised model is emitted as
  :meth:`~nearfield.model.LightFieldModel.rendering_model`, the shift-invariant model with
  its coefficients (the same L̂; its a_n = G_n·Σ_c|L_n,c| is only the proposal). The sign rides on the weight. A particle
  reads one record of 2·n_c float32 words at its slot (24 bytes for RGB, 8 for one
  channel): the weights are K·L_n,c/Σ_c|L_n,c| (K = h_u h_v A·Σa; times G(y, m)/G_n for
  the shift-invariant model), so a record holds the first n_c − 1 of those fractions
  for the slot's measure and for its alias, the last channel's sign and a zero flag
  riding in the alias word.
* ``sample_wavelengths(si)`` returns L̂ at ``si.p`` toward ``si.wi`` (the particle
  tracer takes a directly visible emitter's radiance from it, DESIGN §11);
  ``sample_position`` is uniform by area on the rectangle (weight = area).

Models with one channel render grey (Y → RGB); three channels map to RGB.
"""
from __future__ import annotations

import itertools
import math
import threading
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np

from nearfield.backend import import_mitsuba
from nearfield.errors import ConfigError
from nearfield.mitsuba_emitter import register_emitter
from nearfield.model import LightFieldModel, check_float32_model
from nearfield.sampling import alias_table
from nearfield.modelfile import load_model

__all__ = ["register", "register_if_supported", "install_variant_callback", "supports_variant",
           "supported_variants", "variant_problem", "emitter_dict", "emitter_xml", "support_rectangle",
           "model_to_world", "shape_problem", "emitter_shape_problem", "check_scene", "alias_table",
           "PLUGIN_NAME", "EMITTER_LABEL", "MONO_WEIGHTS"]

PLUGIN_NAME = "nearfield_lightfield"
#: ``LABEL`` (and ``to_string`` prefix) of the emitter class, in every variant
EMITTER_LABEL = "NearfieldLightFieldEmitter"
#: R, G, B weights of the luminance a mono variant renders (Mitsuba's ``luminance()``)
MONO_WEIGHTS = (0.212671, 0.715160, 0.072169)
#: fraction of the direction-sampling probability spread uniformly over the measures
DEFENSIVE = 0.1
#: entries of the inverse-CDF table used as the Newton bracket
_TABLE = 1025
_NEWTON = 8
#: alias-table slot index bits of a record's second word (the top four bits are flags)
_ALIAS_MASK = (1 << 28) - 1

_lock = threading.Lock()
_MODELS: dict[str, LightFieldModel] = {}
_KEYS = itertools.count()
_CALLBACK_INSTALLED = False


# --------------------------------------------------------------------------------------
# numpy helpers
# --------------------------------------------------------------------------------------

def support_rectangle(model: LightFieldModel) -> tuple[float, float, float, float]:
    """(centre_u, centre_v, half_u, half_v) of the basis support on S [m]."""
    (lo_u, hi_u), (lo_v, hi_v) = model.geometry.grid.support_box(model.basis.support)
    return 0.5 * (lo_u + hi_u), 0.5 * (lo_v + hi_v), 0.5 * (hi_u - lo_u), 0.5 * (hi_v - lo_v)


def _matrix(m) -> np.ndarray:
    if m is None:
        return np.eye(4)
    if hasattr(m, "matrix"):
        m = m.matrix
    a = np.array(m, dtype=np.float64)
    if a.shape != (4, 4):
        raise ConfigError(f"to_world must be a 4×4 transform, got shape {a.shape}")
    return a


def _check_rigid(M: np.ndarray, what: str) -> None:
    R = M[:3, :3]
    if not (np.allclose(R.T @ R, np.eye(3), atol=1e-6) and np.linalg.det(R) > 0
            and np.allclose(M[3], [0, 0, 0, 1])):
        raise ConfigError(f"{what} must be rigid (rotation + translation; the rectangle "
                          "shape carries the scaling)")


def model_to_world(model: LightFieldModel, to_world=None) -> np.ndarray:
    """The emitter's rigid frame: model frame → world = ``to_world @ model.pose``."""
    M = _matrix(to_world) @ model.pose
    _check_rigid(M, "to_world @ model.pose")
    return M


def _resolve_model(spec) -> LightFieldModel:
    if isinstance(spec, LightFieldModel):
        return spec
    key = str(spec)
    with _lock:
        if key in _MODELS:
            return _MODELS[key]
    return load_model(Path(key))


def _mitsuba(mi):
    if mi is not None:
        return mi
    return import_mitsuba(None)


# --------------------------------------------------------------------------------------
# public API
# --------------------------------------------------------------------------------------

def supports_variant(variant: str | None) -> bool:
    """True for the Mitsuba variants the plugin runs in: JIT (``llvm_*``, ``cuda_*``) with
    RGB or monochrome spectra, unpolarised (see the module docstring)."""
    v = variant or ""
    return v.startswith(("llvm_", "cuda_")) and v.endswith(("_rgb", "_mono"))


def supported_variants(mi) -> list[str]:
    """The installed Mitsuba variants :func:`supports_variant` accepts."""
    return [v for v in mi.variants() if supports_variant(v)]


def variant_problem(mi) -> str | None:
    """None when the plugin runs in ``mi``'s current variant, else the one line saying which
    variants it runs in and which one is set."""
    variant = mi.variant()
    if supports_variant(variant):
        return None
    ok = supported_variants(mi)
    return (f"{PLUGIN_NAME} runs in the Mitsuba variants {', '.join(ok) or 'llvm_ad_rgb, cuda_ad_rgb'}; "
            f"the current variant is {variant or 'none'} (mi.set_variant({(ok or ['llvm_ad_rgb'])[0]!r}) "
            "before loading the scene)")


def register(mi=None):
    """Register the ``"nearfield_lightfield"`` emitter for the current variant (once per
    variant) and return its class; a variant it cannot run in (:func:`variant_problem`) is
    a :class:`ConfigError`. Properties: ``model`` (a model-file path, or a key that
    :func:`emitter_dict` registered for an in-memory model), ``to_world`` (rigid, model
    frame → world), ``sample_reuse`` (bool, default true; false is an ablation of the
    particle sampling) and Mitsuba's ``sampling_weight``. ``import nearfield.mitsuba`` (and
    :func:`nearfield.backend.import_mitsuba` once :mod:`nearfield.render` is imported)
    registers it in every variant that is set (:func:`register_if_supported`)."""
    mi = _mitsuba(mi)
    problem = variant_problem(mi)
    if problem is not None:
        raise ConfigError(problem)
    return register_emitter(mi, PLUGIN_NAME, _define)


def register_if_supported(mi) -> None:
    """Register the plugin in ``mi``'s current variant: the emitter where it runs
    (:func:`register`), elsewhere a plugin of the same name whose constructor raises the
    one-line :func:`variant_problem` (so a scene naming it says why, instead of Mitsuba's
    "plugin not found"). Also installs :func:`install_variant_callback`. No variant set:
    nothing to register yet."""
    install_variant_callback(mi)
    if mi.variant() is None:
        return
    if supports_variant(mi.variant()):
        register(mi)
    else:
        register_emitter(mi, PLUGIN_NAME, _define_refusal)


def _on_variant(old, new) -> None:
    """Mitsuba's variant callback (``mi.set_variant`` calls it with the variant names,
    the new one already set)."""
    import mitsuba
    register_if_supported(mitsuba)


def install_variant_callback(mi) -> None:
    """Have ``mi.set_variant`` register the plugin in every variant set from now on
    (Mitsuba's ``mi.detail.add_variant_callback``); once per process."""
    global _CALLBACK_INSTALLED
    with _lock:
        if _CALLBACK_INSTALLED:
            return
        _CALLBACK_INSTALLED = True
    mi.detail.add_variant_callback(_on_variant)


def _define_refusal(mi, Base):
    problem = variant_problem(mi)

    class UnsupportedVariantEmitter(Base):
        """``nearfield_lightfield`` in a variant it cannot run in: building it is the error."""

        LABEL = "NearfieldLightFieldUnsupported"

        def __init__(self, props):
            raise ConfigError(problem)

    return UnsupportedVariantEmitter


def emitter_dict(model_or_path, to_world=None, *, sampling_weight: float = 1.0,
                 sample_reuse: bool = True, mi=None) -> dict:
    """Scene-dict fragment: a ``rectangle`` covering the model's S support with the
    ``nearfield_lightfield`` emitter attached. ``model_or_path``: a LightFieldModel (kept
    in a module registry under a fresh key for the life of the process) or a model file
    path. ``to_world``: rigid placement (4×4 array or ``ScalarTransform4f``) applied after
    the model's pose. ``sample_reuse=False`` is an ablation of ``sample_ray`` (u from a
    fresh number instead of the alias remainder; see ``sample_ray_local``)."""
    mi = _mitsuba(mi)
    register(mi)
    key, model = _model_key(model_or_path)
    shape, M = _placement(model, to_world)
    T = mi.ScalarTransform4f
    return {"type": "rectangle", "to_world": T(shape.tolist()),
            "emitter": {"type": PLUGIN_NAME, "model": key, "to_world": T(M.tolist()),
                        "sampling_weight": float(sampling_weight),
                        "sample_reuse": bool(sample_reuse)}}


def emitter_xml(model_or_path, to_world=None, *, id: str | None = None,
                sampling_weight: float = 1.0, indent: str = "    ") -> str:
    """The Mitsuba 3 XML of :func:`emitter_dict`: a ``<shape type="rectangle">`` with its
    exact ``to_world`` and the ``<emitter type="nearfield_lightfield">`` inside, with a
    black diffuse BSDF (the housing absorbs what falls back on it), to paste into a
    ``<scene>``. ``model_or_path``: a model file (its path is written as given; Mitsuba
    resolves a relative one against the scene file's folder) or an in-memory model (its
    registry key, valid in this process only). ``id``: the shape's id. Needs no Mitsuba."""
    key, model = _model_key(model_or_path)
    shape, M = _placement(model, to_world)

    def matrix(name, a):
        vals = " ".join(repr(float(x)) for x in np.asarray(a, np.float64).ravel())
        return f'<transform name="{name}"><matrix value="{vals}"/></transform>'

    sid = f' id="{escape(id, {chr(34): "&quot;"})}"' if id else ""
    cu, cv, hu, hv = support_rectangle(model)
    lines = [f"<!-- nearfield light-field model {escape(key)}: S support u {cu - hu:.9g}..{cu + hu:.9g} m, "
             f"v {cv - hv:.9g}..{cv + hv:.9g} m at z_s = {model.geometry.z_s:.9g} m -->",
             f'<shape type="rectangle"{sid}>',
             indent + matrix("to_world", shape),
             indent + '<bsdf type="diffuse"><rgb name="reflectance" value="0, 0, 0"/></bsdf>',
             indent + f'<emitter type="{PLUGIN_NAME}">',
             2 * indent + f'<string name="model" value="{escape(key, {chr(34): "&quot;"})}"/>',
             2 * indent + matrix("to_world", M),
             2 * indent + f'<float name="sampling_weight" value="{float(sampling_weight)!r}"/>',
             indent + "</emitter>",
             "</shape>"]
    return "\n".join(lines) + "\n"


def _model_key(model_or_path) -> tuple[str, LightFieldModel]:
    """(the plugin's ``model`` property, the model): an in-memory model is registered under
    a fresh key, a path is loaded (once per path and process)."""
    if isinstance(model_or_path, LightFieldModel):
        model = model_or_path
        check_float32_model(model, "nearfield_lightfield model")   # load_model checks files
        key = f"nearfield-model:{next(_KEYS)}"
        with _lock:
            _MODELS[key] = model
    else:
        key = str(Path(model_or_path))
        model = _resolve_model(key)
    _colour_map(model)   # fail early on unsupported channel counts
    return key, model


def _placement(model: LightFieldModel, to_world) -> tuple[np.ndarray, np.ndarray]:
    """(the rectangle's to_world, the emitter's rigid frame) of ``model`` placed by ``to_world``."""
    M = model_to_world(model, to_world)
    return M @ _unit_to_support(model), M


def _unit_to_support(model: LightFieldModel) -> np.ndarray:
    """Mitsuba's rectangle [−1, 1]² × {0} → the support rectangle on S, in the model frame."""
    cu, cv, hu, hv = support_rectangle(model)
    return np.array([[hu, 0, 0, cu], [0, hv, 0, cv], [0, 0, 1, model.geometry.z_s], [0, 0, 0, 1.0]])


def _colour_map(model: LightFieldModel) -> list[int]:
    """Model channel feeding R, G, B."""
    if model.n_channels == 1:
        return [0, 0, 0]
    if model.n_channels == 3:
        return [0, 1, 2]
    raise ConfigError(f"nearfield_lightfield renders 1- or 3-channel models, this one has "
                      f"{model.n_channels} ({', '.join(model.channels)})")


# --------------------------------------------------------------------------------------
# the shape the emitter is attached to
# --------------------------------------------------------------------------------------

#: float32 unit round-off: the rectangle's to_world and the emitter's frame are float32
_EPS32 = 2.0 ** -24
#: round-off units allowed per coordinate: a corner is 3 products and 3 sums of float32
#: numbers (≤ 6 roundings), made twice (the shape's matrix, the emitter's frame) and
#: compared (16 > 2·6, with room for the change to the model frame)
_ROUNDINGS = 16


def _tolerance(*arrays) -> float:
    """Absolute float32 round-off bound [m] for corner coordinates made from ``arrays``."""
    scale = max(float(np.max(np.abs(a))) for a in arrays)
    return _ROUNDINGS * _EPS32 * max(scale, 1e-30)


def _extent_text(lo, hi) -> str:
    return " × ".join(f"[{a:.7g}, {b:.7g}]" for a, b in zip(lo, hi))


def _support_corners(model: LightFieldModel, frame: np.ndarray) -> np.ndarray:
    """World corners (4, 3) of the support rectangle under the emitter's ``frame``."""
    unit = np.array([[a, b, 0.0, 1.0] for a in (-1, 1) for b in (-1, 1)])
    return (frame @ _unit_to_support(model) @ unit.T).T[:, :3]


def shape_problem(model: LightFieldModel, frame: np.ndarray, shape_class: str | None,
                  shape_to_world=None) -> str | None:
    """None when the shape fits the model, else one line (without the plugin's name) giving
    both extents. ``frame``: the emitter's rigid model → world; ``shape_class``: Mitsuba's
    class name of the shape (None: no shape); ``shape_to_world``: the rectangle's 4×4,
    whose corners are compared with the support rectangle's in the model frame. Tolerance:
    float32 round-off (:data:`_ROUNDINGS` units of 2⁻²⁴ of the largest coordinate)."""
    cu, cv, hu, hv = support_rectangle(model)
    lo_s, hi_s = np.array([cu - hu, cv - hv]), np.array([cu + hu, cv + hv])
    need = (f"the support rectangle u × v = {_extent_text(lo_s, hi_s)} m at z_s = "
            f"{model.geometry.z_s:.7g} m of the model frame")
    if shape_class is None:
        return f"is not attached to a shape; it needs a rectangle: {need} (emitter_dict / xml_fragment give it)"
    if shape_class != "Rectangle":
        return f"is attached to a {shape_class}; it needs a rectangle: {need}"
    corners = _support_corners(model, frame)
    T = np.asarray(shape_to_world, np.float64).reshape(4, 4)
    unit = np.array([[a, b, 0.0, 1.0] for a in (-1, 1) for b in (-1, 1)])
    world = (T @ unit.T).T[:, :3]
    tol = _tolerance(world, corners)
    local = (np.linalg.inv(frame) @ np.c_[world, np.ones(4)].T).T[:, :3]
    lo, hi = local[:, :2].min(axis=0), local[:, :2].max(axis=0)
    box = np.array([[x, y] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])])
    if not np.all(np.abs(local[:, 2] - model.geometry.z_s) <= tol):
        return (f"has its rectangle at z = {local[:, 2].min():.7g}..{local[:, 2].max():.7g} m "
                f"of the model frame; it needs {need}")
    if not all(np.min(np.max(np.abs(box - p), axis=1)) <= tol for p in local[:, :2]):
        return f"has a rectangle turned against the model's u, v axes; it needs {need}"
    if np.any(np.abs(lo - lo_s) > tol) or np.any(np.abs(hi - hi_s) > tol):
        short = np.any(lo > lo_s + tol) or np.any(hi < hi_s - tol)
        return (f"has a rectangle u × v = {_extent_text(lo, hi)} m; it needs {need} "
                f"({'light outside the rectangle is lost' if short else 'the rectangle is larger than the light'})")
    return None


def emitter_shape_problem(emitter) -> str | None:
    """:func:`shape_problem` of a loaded ``nearfield_lightfield`` emitter and the shape it is
    attached to (the rectangle's to_world read through ``mi.traverse``: outside a render's
    trace only)."""
    import mitsuba as mi
    shape = emitter.get_shape()
    if shape is None or shape.class_name() != "Rectangle":
        return shape_problem(emitter.model, emitter.frame_np, None if shape is None else shape.class_name())
    T = np.array(mi.traverse(shape)["to_world"].matrix, np.float64).reshape(4, 4)
    return shape_problem(emitter.model, emitter.frame_np, "Rectangle", shape_to_world=T)


def check_scene(scene) -> None:
    """ConfigError (one line) unless every ``nearfield_lightfield`` emitter of the loaded
    Mitsuba ``scene`` sits on its model's support rectangle (:func:`shape_problem`)."""
    for em in scene.emitters():
        if getattr(em, "LABEL", None) == EMITTER_LABEL:
            problem = emitter_shape_problem(em)
            if problem is not None:
                raise ConfigError(f"{PLUGIN_NAME} (model {em.model_name}) {problem}")


# --------------------------------------------------------------------------------------
# the plugin
# --------------------------------------------------------------------------------------

def _define(mi, Base):
    import drjit as dr
    Float, Int = mi.Float, mi.Int32

    def op(x):
        return dr.opaque(Float, float(x))

    def poly(x, coeffs):
        out = Float(0.0)
        for c in reversed(list(coeffs)):
            out = out * x + float(c)
        return out

    class LightFieldEmitter(Base):
        """A light-field model on its S rectangle (see :mod:`nearfield.render.emitter`)."""

        LABEL = EMITTER_LABEL

        def __init__(self, props):
            super().__init__(props)
            if "model" not in props:
                raise ConfigError(f"{PLUGIN_NAME}: the string property 'model' (a model file) is missing")
            self.model_name = str(props["model"])
            loaded = _resolve_model(props["model"])
            self.kind = loaded.kind
            # a normalised model renders as the shift-invariant one with its coefficients: the
            # same L̂ = Σ L φ χ; its alias table then uses G(c_ij, centre_kl)·|L| (no Ḡ needed)
            model = loaded.rendering_model()
            M = _matrix(props["to_world"] if "to_world" in props else None)
            _check_rigid(M, "nearfield_lightfield: to_world")
            self.m_flags = mi.EmitterFlags.Surface
            self.model, self.frame_np = model, M
            geo, g, px = model.geometry, model.geometry.grid, model.geometry.pixels
            b = model.basis
            self.exact = model.kind == "exact"
            self.n_u, self.n_v, self.n_s, self.n_t = g.n_u, g.n_v, px.n_s, px.n_t
            self.n_c = model.n_channels
            self.cmap = _colour_map(model)
            self.mono = mi.variant().endswith("_mono")
            self.nb = int(np.ceil(2 * b.support)) + 2
            self.support = b.support
            self.breaks = [float(x) for x in b.breaks]
            self.pieces = [tuple(float(c) for c in p) for p in b.pieces]
            self.anti = [tuple(float(c) for c in a) for a in b._anti]
            # frame
            self._c = [op(M[k, 3]) for k in range(3)]
            self._ax = [[op(M[k, a]) for k in range(3)] for a in range(3)]
            self._zs, self._d = op(geo.z_s), op(geo.d)
            self._u0, self._v0, self._hu, self._hv = op(g.u0), op(g.v0), op(g.h_u), op(g.h_v)
            self._ps, self._pt = op(px.pitch_s), op(px.pitch_t)
            self._inv_h2 = op(1.0 / g.cell_area)
            coeff = np.asarray(model.coefficients, dtype=np.float64)
            self._coef = Float(coeff.ravel().astype(np.float32))
            self._org = Float(px.origins.reshape(-1).astype(np.float32))
            # rectangle (sample_position)
            cu, cv, hu, hv = support_rectangle(model)
            self.rect_np = (cu, cv, hu, hv)
            self.area = 4.0 * hu * hv
            self._rect = [op(cu), op(cv), op(hu), op(hv)]
            self._area = op(self.area)
            # direction sampling: |L| max-filtered over 3×3 cells, per image
            a = np.abs(coeff).sum(axis=-1)                       # (n_u, n_v, n_t, n_s)
            pad = np.pad(a, ((0, 0), (0, 0), (1, 1), (1, 1)))
            mf = np.max([pad[:, :, 1 + dl:1 + dl + self.n_t, 1 + dk:1 + dk + self.n_s]
                         for dl in (-1, 0, 1) for dk in (-1, 0, 1)], axis=0)
            self._wtab = Float(mf.ravel().astype(np.float32))
            self._cent = [(op(cu_), op(cv_), i, j)
                          for i in range(g.n_u) for j in range(g.n_v)
                          for cu_, cv_ in [g.centre(i, j)]]
            # particle emission: alias table over |E_n| (n = ijkl)
            E = np.abs(model.measurements()).sum(axis=-1).ravel()
            prob, alias, total = alias_table(E)
            self._build_records(coeff.reshape(-1, self.n_c), prob, alias)
            # weight scale K = h_u h_v A·Σa: measure n's weight is K·f_n,c (exact model;
            # times G(y, m)/G_n for the shift-invariant one), f_n = L_n/Σ_c|L_n,c|, so that
            # K·f_n,c = L_n,c·h_u h_v A·(Σa/a_n) (a_n = Σ_c|L_n,c| or G_n Σ_c|L_n,c|)
            self._wscale = op(g.cell_area * px.cell_area * total)
            self.n_meas = E.size
            self.reuse = bool(props["sample_reuse"]) if "sample_reuse" in props else True
            # basis inverse CDF bracket table
            tab = b.inverse_cdf(np.linspace(0.0, 1.0, _TABLE))
            self._icdf = Float(tab.astype(np.float32))

        def _build_records(self, coeff, prob, alias):
            """The alias table as one record of 2·n_c float32 words per slot (8 bytes for a
            one-channel model, 24 for RGB), read once per particle at a uniformly random slot.

            A measure's weights are K·f_c with f = L/Σ_c|L_c| (Σ_c|f_c| = 1, see
            ``self._wscale``), so a part of a slot stores the first n_c − 1 fractions and
            the sign of the last (|f_last| = 1 − Σ|f_c|, to float32 round-off of 1).
            Words: [prob (float32), alias | flags (uint32), n_c − 1 fractions of the slot's
            measure, n_c − 1 fractions of its alias]; flags: bit 31 / 29 the last channel of
            the slot's / the alias's measure is negative, bit 30 / 28 that measure is zero
            (all weights 0: a zero measure, or an all-zero model)."""
            n, nc = coeff.shape
            if n > _ALIAS_MASK + 1:
                raise ConfigError(f"nearfield_lightfield: {n} measures exceed the emitter's "
                                  f"{_ALIAS_MASK + 1} alias-table slots")
            mag = np.abs(coeff).sum(axis=1)
            zero = ~(mag > 0)
            f = coeff / np.where(zero, 1.0, mag)[:, None]
            neg = f[:, -1] < 0
            flags = (neg.astype(np.uint32) << 1) | zero.astype(np.uint32)
            words = alias.astype(np.uint32) | (flags << 30) | (flags[alias] << 28)
            self._nfrac = nc - 1
            self._stride = 2 + 2 * self._nfrac
            rec = np.empty((n, self._stride), np.float32)
            rec[:, 0] = prob
            rec[:, 1] = words.view(np.float32)
            rec[:, 2:2 + self._nfrac] = f[:, :-1]
            rec[:, 2 + self._nfrac:] = f[alias, :-1]
            self._records = Float(rec.ravel())

        # -- frames --------------------------------------------------------------------
        def _axis(self, a):
            return mi.Vector3f(*self._ax[a])

        def _to_local_p(self, p):
            q = p - mi.Point3f(*self._c)
            return mi.Point3f(dr.dot(q, self._axis(0)), dr.dot(q, self._axis(1)), dr.dot(q, self._axis(2)))

        def _to_local_v(self, w):
            return mi.Vector3f(dr.dot(w, self._axis(0)), dr.dot(w, self._axis(1)), dr.dot(w, self._axis(2)))

        def _to_world_p(self, u, v):
            return (mi.Point3f(*self._c) + self._axis(0) * u + self._axis(1) * v
                    + self._axis(2) * self._zs)

        def _to_world_v(self, w):
            return self._axis(0) * w.x + self._axis(1) * w.y + self._axis(2) * w.z

        # -- basis ---------------------------------------------------------------------
        def _piecewise(self, x, coeffs, above):
            out = Float(0.0)
            br = self.breaks
            for a, b_, c in zip(br[:-1], br[1:], coeffs):
                out = dr.select((x >= a) & (x < b_), poly(x, c), out)
            return dr.select(x >= br[-1], above, out)

        def phi(self, x):
            return self._piecewise(x, self.pieces, 0.0)

        def cdf(self, x):
            return self._piecewise(x, self.anti, 1.0)

        def inverse_cdf(self, p):
            """Exact inverse CDF to float32: bracket from a table of the exact inverse,
            then safeguarded Newton on the piecewise-polynomial CDF."""
            p = dr.clip(Float(p), 0.0, 1.0)
            x = p * (_TABLE - 1)
            i = dr.minimum(Int(dr.floor(x)), _TABLE - 2)
            f = x - Float(i)
            lo = dr.gather(Float, self._icdf, i)
            hi = dr.gather(Float, self._icdf, i + 1)
            x = dr.fma(f, hi - lo, lo)
            for _ in range(_NEWTON):
                F = self.cdf(x) - p
                hi = dr.select(F > 0, x, hi)
                lo = dr.select(F <= 0, x, lo)
                dF = self.phi(x)
                step = x - F / dr.maximum(dF, 1e-30)
                ok = (dF > 0) & (step >= lo) & (step <= hi)
                x = dr.select(ok, step, 0.5 * (lo + hi))
            return x

        # -- radiance --------------------------------------------------------------------
        def _spectrum(self, channels):
            """The variant's Spectrum of per-channel values: R, G, B (a one-channel model's
            value thrice); mono variants: the luminance (:data:`MONO_WEIGHTS`)."""
            if not self.mono:
                return mi.Color3f(*(channels[c] for c in self.cmap))
            if self.n_c == 1:
                return mi.Spectrum(channels[0])
            y = channels[0] * MONO_WEIGHTS[0] + channels[1] * MONO_WEIGHTS[1] + channels[2] * MONO_WEIGHTS[2]
            return mi.Spectrum(y)

        def _gather_coef(self, base, ok):
            return [dr.gather(Float, self._coef, base + c, ok) for c in range(self.n_c)]

        def _radiance_local(self, y, w, active):
            """L̂ for light leaving S at local (y.x, y.y) in local direction w (any length)."""
            fwd = active & (w.z > 0)
            wz = dr.select(fwd, w.z, 1.0)
            u, v = y.x, y.y
            du, dv = self._d * w.x / wz, self._d * w.y / wz
            s, t = u + du, v + dv
            xu, xv = (u - self._u0) / self._hu, (v - self._v0) / self._hv
            lo_u = Int(dr.floor(xu - self.support))
            lo_v = Int(dr.floor(xv - self.support))
            acc = [Float(0.0) for _ in range(self.n_c)]
            hit = mi.Bool(False)
            for ou in range(self.nb):
                iu = lo_u + ou
                wu = self.phi(xu - Float(iu))
                okU = fwd & (iu >= 0) & (iu < self.n_u) & (wu != 0)
                for ov in range(self.nb):
                    jv = lo_v + ov
                    wv = self.phi(xv - Float(jv))
                    ok = okU & (jv >= 0) & (jv < self.n_v) & (wv != 0)
                    ij = iu * self.n_v + jv
                    os_ = dr.gather(Float, self._org, 2 * ij, ok)
                    ot_ = dr.gather(Float, self._org, 2 * ij + 1, ok)
                    k = Int(dr.floor((s - os_) / self._ps))
                    l = Int(dr.floor((t - ot_) / self._pt))
                    ok &= (k >= 0) & (k < self.n_s) & (l >= 0) & (l < self.n_t)
                    base = ((ij * self.n_t + l) * self.n_s + k) * self.n_c
                    vals = self._gather_coef(base, ok)
                    ww = dr.select(ok, wu * wv, 0.0)
                    hit |= ok
                    for c in range(self.n_c):
                        acc[c] = dr.fma(ww, vals[c], acc[c])
            if self.exact:
                r2 = (self._d * self._d + du * du + dv * dv) / self._d
                # R⁴/d²; rays that meet no cell (grazing: du² may be inf in float32) keep 0,
                # not 0·inf = NaN
                inv_g = dr.select(hit, r2 * r2, 0.0)
                acc = [a * inv_g for a in acc]
            return dr.select(fwd, self._spectrum(acc), 0.0)

        def _radiance_world(self, p, w, active):
            return self._radiance_local(self._to_local_p(p), self._to_local_v(w), active)

        # -- direction sampling ------------------------------------------------------------
        def _measure_probs(self, x):
            """P_ij(x) for every measure (list, in the order of self._cent)."""
            dz = x.z - self._zs
            above = dz > 0
            dzs = dr.select(above, dz, 1.0)
            ws = []
            for cu, cv, i, j in self._cent:
                ex, ey = x.x - cu, x.y - cv
                r2 = ex * ex + ey * ey + dzs * dzs
                s = cu + self._d * ex / dzs
                t = cv + self._d * ey / dzs
                ij = i * self.n_v + j
                org = self.model.geometry.pixels.origins[i, j]
                k = Int(dr.floor((s - float(org[0])) / self._ps))
                l = Int(dr.floor((t - float(org[1])) / self._pt))
                ok = above & (k >= 0) & (k < self.n_s) & (l >= 0) & (l < self.n_t)
                a = dr.gather(Float, self._wtab, (ij * self.n_t + l) * self.n_s + k, ok)
                if self.exact:
                    rm = (self._d * self._d + (s - cu) ** 2 + (t - cv) ** 2) / self._d
                    a = a * rm * rm
                ws.append(dr.select(ok, a * dzs / (r2 * dr.sqrt(r2)), 0.0))
            total = Float(0.0)
            for w in ws:
                total += w
            n = len(ws)
            good = total > 0
            inv = dr.select(good, (1.0 - DEFENSIVE) / dr.select(good, total, 1.0), 0.0)
            eps = dr.select(good, DEFENSIVE / n, 1.0 / n)
            return [dr.fma(w, inv, eps) for w in ws]

        def _area_pdf(self, probs, y):
            p = Float(0.0)
            for P, (cu, cv, _, _) in zip(probs, self._cent):
                p += P * self.phi((y.x - cu) / self._hu) * self.phi((y.y - cv) / self._hv)
            return p * self._inv_h2

        def sample_direction(self, it, sample, active=True):
            x = self._to_local_p(it.p)
            probs = self._measure_probs(x)
            U = Float(sample.x)
            cum = Float(0.0)
            cu_sel, cv_sel, reuse = Float(0.0), Float(0.0), Float(0.0)
            last = len(probs) - 1
            for m, (P, (cu, cv, _, _)) in enumerate(zip(probs, self._cent)):
                hit = (U >= cum) if m == last else ((U >= cum) & (U < cum + P))
                cu_sel = dr.select(hit, cu, cu_sel)
                cv_sel = dr.select(hit, cv, cv_sel)
                reuse = dr.select(hit, (U - cum) / P, reuse)
                cum = cum + P
            reuse = dr.clip(reuse, 0.0, 1.0 - 1e-7)
            u = cu_sel + self._hu * self.inverse_cdf(reuse)
            v = cv_sel + self._hv * self.inverse_cdf(sample.y)
            y = mi.Point3f(u, v, self._zs)
            pA = self._area_pdf(probs, y)
            ds, dist2, cos = self.direction_to(it, self._to_world_p(u, v), self._axis(2), mi.Point2f(u, v))
            ok = active & (cos > 0) & (ds.dist > 0) & (pA > 0)
            ds.pdf = dr.select(ok, pA * dist2 / dr.maximum(cos, 1e-30), 0.0)
            L = self._radiance_local(y, self._to_local_v(-ds.d), ok)
            return ds, dr.select(ok, L / dr.maximum(ds.pdf, 1e-30), 0.0)

        def pdf_direction(self, it, ds, active=True):
            x = self._to_local_p(it.p)
            y = self._to_local_p(ds.p)
            cos = -dr.dot(ds.d, self._axis(2))
            ok = active & (cos > 0)
            pA = self._area_pdf(self._measure_probs(x), y)
            return dr.select(ok, pA * ds.dist * ds.dist / dr.maximum(cos, 1e-30), 0.0)

        def eval_direction(self, it, ds, active=True):
            ok = active & (-dr.dot(ds.d, self._axis(2)) > 0)
            return self._radiance_world(ds.p, -ds.d, ok)

        # -- surface interface --------------------------------------------------------------
        def eval(self, si, active=True):
            return self._radiance_world(si.p, si.to_world(si.wi), active)

        def sample_position(self, time, sample, active=True):
            cu, cv, hu, hv = self._rect
            u = cu + (2.0 * sample.x - 1.0) * hu
            v = cv + (2.0 * sample.y - 1.0) * hv
            ps = self.position_sample(time, self._to_world_p(u, v), self._axis(2), sample,
                                      dr.rcp(mi.Float(self._area)))
            return ps, dr.select(active, mi.Float(self._area), 0.0)

        def pdf_position(self, ps, active=True):
            return dr.select(active, dr.rcp(mi.Float(self._area)), 0.0)

        def sample_ray_local(self, sample1, sample2, sample3):
            """(u, v, s, t, per-channel weight list) of an emitted particle (model frame).

            The alias slot and its keep/alias decision come from ξ = sample2.x, refined
            below float32 resolution by sample1 (the wavelength sample, which an RGB
            emitter does not otherwise need): ξ' = frac(ξ + 2⁻²³·sample1) in float64, so
            the N ≫ 2¹⁰ slots of a large model each get probability 1/N, not a whole number
            of 2⁻²³ steps of the sampler's float32 output. The remainder of ξ' inside the
            chosen column, rescaled to [0, 1), places u (sample reuse): the high bits of
            the sampler's stratified coordinate choose the measure, the low bits the
            position, so a low-discrepancy sequence stays stratified in (measure, u).
            With ``sample_reuse = false`` (an ablation), u comes from sample1 instead and
            the choice from ξ alone."""
            N = self.n_meas
            F64 = mi.Float64
            xi = F64(sample2.x)
            if self.reuse:
                xi = xi + F64(sample1) * (2.0 ** -23)
                xi = xi - dr.floor(xi)
            x = xi * N
            idx = mi.UInt32(dr.clip(Int(dr.floor(x)), 0, N - 1))
            frac = x - F64(idx)
            base = idx * self._stride
            q = F64(dr.gather(Float, self._records, base))
            keep = frac < q
            word = dr.reinterpret_array(mi.UInt32, dr.gather(Float, self._records, base + 1))
            n = dr.select(keep, idx, word & _ALIAS_MASK)
            flags = dr.select(keep, word >> 30, (word >> 28) & 3)
            off = dr.select(keep, 2, 2 + self._nfrac)
            f = [dr.gather(Float, self._records, base + off + c) for c in range(self._nfrac)]
            if self.reuse:
                reuse = Float(dr.select(keep, frac / dr.maximum(q, 1e-300),
                                        (frac - q) / dr.maximum(1.0 - q, 1e-300)))
                reuse = dr.clip(reuse, 0.0, 1.0 - 1e-7)
            else:
                reuse = Float(sample1)
            n = Int(n)
            per_img = self.n_t * self.n_s
            ij = n // per_img
            rem = n - ij * per_img
            l = rem // self.n_s
            k = rem - l * self.n_s
            i = ij // self.n_v
            j = ij - i * self.n_v
            u = self._u0 + self._hu * (Float(i) + self.inverse_cdf(reuse))
            v = self._v0 + self._hv * (Float(j) + self.inverse_cdf(sample2.y))
            os_ = dr.gather(Float, self._org, 2 * ij)
            ot_ = dr.gather(Float, self._org, 2 * ij + 1)
            s = os_ + (Float(k) + sample3.x) * self._ps
            t = ot_ + (Float(l) + sample3.y) * self._pt
            rest = Float(1.0)
            for a in f:
                rest -= dr.abs(a)
            last = dr.maximum(rest, 0.0)
            f.append(dr.select((flags & 2) != 0, -last, last))
            scale = dr.select((flags & 1) != 0, 0.0, self._wscale)
            if not self.exact:
                # G(y, m)/G_n = R_n⁴/R⁴ (G = d²/R⁴; R_n between the centres of measure ij
                # and of cell kl)
                r2 = self._d * self._d + (s - u) ** 2 + (t - v) ** 2
                sc = os_ + (Float(k) + 0.5) * self._ps
                tc = ot_ + (Float(l) + 0.5) * self._pt
                rn2 = (self._d * self._d + (sc - (self._u0 + self._hu * Float(i))) ** 2
                       + (tc - (self._v0 + self._hv * Float(j))) ** 2)
                scale = scale * (rn2 * rn2) / (r2 * r2)
            return u, v, s, t, [a * scale for a in f]

        def sample_ray(self, time, sample1, sample2, sample3, active=True):
            u, v, s, t, w = self.sample_ray_local(sample1, sample2, sample3)
            d = dr.normalize(self._to_world_v(mi.Vector3f(s - u, t - v, self._d)))
            ray = self.spawn_ray(self._to_world_p(u, v), self._axis(2), d, time)
            weight = self._spectrum(w)
            return ray, dr.select(active, weight, 0.0)

        def sample_wavelengths(self, si, sample, active=True):
            # the particle tracer passes the world direction toward the sensor in si.wi
            return self.no_wavelengths(), self._radiance_world(si.p, dr.normalize(si.wi), active)

        def pdf_wavelengths(self, wavelengths, active=True):
            return dr.zeros(mi.Spectrum)

        def bbox(self):
            cu, cv, hu, hv = self.rect_np
            z = self.model.geometry.z_s
            pts = np.array([[cu + a * hu, cv + b * hv, z, 1.0] for a in (-1, 1) for b in (-1, 1)])
            w = (self.frame_np @ pts.T).T[:, :3]
            return mi.ScalarBoundingBox3f(mi.ScalarPoint3f(*w.min(axis=0)),
                                          mi.ScalarPoint3f(*w.max(axis=0)))

        def describe(self):
            g = self.model.geometry
            return {"kind": self.kind, "basis": self.model.basis.name,
                    "grid": f"{g.grid.n_u}x{g.grid.n_v}", "cells": f"{g.pixels.n_s}x{g.pixels.n_t}",
                    "channels": self.n_c}

    return LightFieldEmitter
