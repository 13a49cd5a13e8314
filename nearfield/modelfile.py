"""The model file (DESIGN §9): one OpenEXR image that any HDR viewer opens.

Layout: a mosaic of the n_u × n_v measure images; tile (i, j) occupies rows
[j·n_t, (j+1)·n_t) and columns [i·n_s, (i+1)·n_s); inside a tile, row l ↔ t-index l,
column k ↔ s-index k. Channels are the model's (R, G, B or Y). The metadata is a
JSON string in the header attribute ``nearfield:model`` (version 1), specified by the JSON
Schema ``nearfield/schemas/model-header.schema.json`` (published as ``docs/schemas/``; prose
in ``docs/formats.md``): format, version, kind, basis, channels, units, geometry (the block
``dataset.json`` shares), pose, storage, storage_scale, optional storage_loss, metadata, and
for the ``normalised`` kind ``dual`` (kind, tolerance, regularization of the filters: its
unit-radiance measurements Ḡ are computed from them, :mod:`nearfield.normalisation`).
:func:`load_model` validates the header against it, then checks what the schema cannot say
(image size against the grid and cells, finite pixels, float32-renderable numbers).

Layouts (:data:`LAYOUTS`; the reader tells them apart by the channel names, the header is the
same): ``mosaic`` as above, channels named as the model's (``R``, ``G``, ``B`` or ``Y``): one
picture of every measure side by side; or ``layers``: an n_t × n_s image with one layer per
measure, channels ``i{i}_j{j}.{channel}`` (i, j zero-padded to the digits of n_u − 1 and
n_v − 1, e.g. ``i03_j02.R``), which tev and hdrview list by position, so each measure can be
looked at alone. :func:`save_model` writes ``mosaic`` unless asked; :func:`load_model` reads both.

Storage: ``float32`` (lossless ZIP, bit-exact round trip) or ``float16``.
For float16 storage, values are multiplied by a power of two ``storage_scale``
(:func:`float16_scale`, the rule the GPU renderer's float16 textures use too) chosen so
the largest magnitude fits below float16's 65504 (never clipped silently); the reader
divides it back out. The reader also takes ``half`` for ``float16`` in a header.

Precision of the storage (what is checked, what is reported)
------------------------------------------------------------
* float32: each stored coefficient is the correctly rounded float32 of the float64 one,
  relative error ≤ 2⁻²⁴ of itself (not of the split parts E± it came from), for
  |L| ≥ 2⁻¹²⁶ ≈ 1.2e-38; below that float32 subnormals keep an absolute error ≤ 2⁻¹⁵⁰.
  Values beyond float32's range (≥ 2¹²⁸ ≈ 3.4e38) are a :class:`FormatError`.
* float16: one power-of-two scale s per file puts the largest |L| in [2¹⁴, 2¹⁵] (overflow is
  impossible, and nothing is clipped). Coefficients with |L|·s ≥ 2⁻¹⁴ (≥ 2⁻²⁸ ≈ 3.7e-9
  of the peak) keep float16's relative error 2⁻¹¹; smaller ones become subnormals or 0
  (absolute error ≤ 2⁻²⁵/s ≤ 2⁻³⁹ of the peak). One scale covers about 9 decades at full
  precision, so:

  - a **channel** whose own peak falls below float16's normal range (|peak|·s < 2⁻¹⁴,
    i.e. ≲ 3.7e-9 of the brightest channel, e.g. channels at 1e10 and 1e-10) cannot be
    stored: :func:`save_model` raises :class:`NumericalError` naming the channel, the
    fraction of its non-zero coefficients that would be 0 or subnormal and the relative
    error, and writes nothing (store float32 instead);
  - below that, individual coefficients that underflow are **reported**: the header's
    ``storage_loss`` gives the fractions of non-zero coefficients stored as 0
    (``zero_fraction``) and as subnormals (``subnormal_fraction``), the largest relative
    error of any non-zero coefficient (``max_relative_error``) and the largest error
    relative to its channel's peak (``max_error_relative_to_peak``);
    ``process`` repeats it as a warning in its report. :func:`storage_loss` computes the
    same figures without writing.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from . import io
from .basis import get_basis
from .errors import FormatError, ConfigError, NumericalError
from .geometry import Grid, PixelMapping, TwoPlaneGeometry
from .dual import DUAL_KINDS
from .model import LightFieldModel, check_float32_model
from .normalisation import DualSpec
from .schema import Reader
from .validation import COMMON_SCHEMA, MODEL_HEADER_SCHEMA, shaped_array, validate

__all__ = ["save_model", "load_model", "storage_loss", "float16_scale", "layer_channel_names", "STORAGES",
           "LAYOUTS", "MODEL_FORMAT", "MODEL_VERSION"]

MODEL_FORMAT = "nearfield-model"
MODEL_VERSION = 1
ATTRIBUTE = "nearfield:model"
FLOAT16_MAX = 65504.0
FLOAT16_MIN_NORMAL = 2.0 ** -14
#: storage scales save_model writes (powers of two, exponent clipped to ±1000; the header
#: schema's storage_scale range)
FLOAT16_SCALE_RANGE = (2.0 ** -1000, 2.0 ** 1000)
#: how a model file stores its coefficients
STORAGES = ("float32", "float16")
#: how a model file arranges its measures (module docstring)
LAYOUTS = ("mosaic", "layers")
_LAYER_RE = re.compile(r"^i(\d+)_j(\d+)\.(.+)$")
#: header spellings read as one of :data:`STORAGES`
STORAGE_ALIASES = {"half": "float16"}
#: the geometry block's schema (shared by the model header and dataset.json)
GEOMETRY_SCHEMA = f"{COMMON_SCHEMA}#/$defs/geometry"


def _header(model: LightFieldModel, storage: str, scale: float, loss: dict) -> dict:
    head = {
        "format": MODEL_FORMAT,
        "version": MODEL_VERSION,
        "kind": model.kind,
        "basis": model.basis.name,
        "channels": list(model.channels),
        "units": {"radiance": "W m^-2 sr^-1", "length": "m"},
        "geometry": model.geometry.to_dict(),
        "pose": model.pose.tolist(),
        "storage": storage,
        "storage_scale": scale,
        "storage_loss": {k: v for k, v in loss.items() if not k.startswith("_")},
        "metadata": model.metadata,
    }
    if model.kind == "normalised":
        head["dual"] = model.dual.to_dict()
    return head


def model_dual(doc: dict, source: str) -> DualSpec | None:
    """The :class:`nearfield.normalisation.DualSpec` of a validated header: its ``dual``
    block (written for the normalised kind, which needs it), else the ``dual_kind`` and
    ``tolerance`` that ``process`` records in ``metadata`` (so that an exact or
    shift-invariant file converts to the normalised kind), else None."""
    if "dual" in doc:
        r = Reader(doc["dual"], source, "dual")
        return DualSpec(r.string("kind"), r.number("tolerance", 1e-4), r.number("regularization", 0.0))
    meta = doc.get("metadata")
    if isinstance(meta, dict) and meta.get("dual_kind") in DUAL_KINDS:
        tol = meta.get("tolerance")
        ok = isinstance(tol, (int, float)) and not isinstance(tol, bool) and 0 < tol < 1
        reg = meta.get("regularization", 0.0)
        reg_ok = isinstance(reg, (int, float)) and not isinstance(reg, bool) and reg >= 0
        return DualSpec(meta["dual_kind"], float(tol) if ok else 1e-4, float(reg) if reg_ok else 0.0)
    return None


def float16_scale(values) -> float:
    """The power of two s that float16 storage multiplies ``values`` by: the largest |value|·s
    in (16376, 32752] (half of 65504: headroom for rounding; 1 for all zeros), exponent
    clipped to ±1000. Model files (:func:`save_model`) and the GPU renderer's float16 textures use it."""
    c = np.asarray(values)
    peak = float(np.max(np.abs(c))) if c.size else 0.0
    if peak == 0.0:
        return 1.0
    # largest power of two with peak·scale ≤ 65504/2 (headroom for rounding),
    # and keep small data in float16's normal range (≥ 2^-14) where possible.
    e = int(np.floor(np.log2(FLOAT16_MAX / 2 / peak)))
    return float(2.0 ** np.clip(e, -1000, 1000))


def _quantise(c: np.ndarray, storage: str, what: str):
    """(stored array, scale) for ``storage``; float32 overflow is a FormatError."""
    if storage == "float32":
        with np.errstate(over="ignore"):
            data = c.astype(np.float32)
        if not np.all(np.isfinite(data)):
            raise FormatError(f"{what}: coefficients overflow float32 "
                              f"(max |L| = {float(np.max(np.abs(c))):.4g} ≥ 3.4e38)")
        return data, 1.0
    if storage == "float16":
        scale = float16_scale(c)
        with np.errstate(under="ignore"):
            return (c * scale).astype(np.float16), scale
    raise ConfigError(f"storage must be 'float32' or 'float16', got {storage!r}")


def storage_name(value: str) -> str:
    """The :data:`STORAGES` name of a header's ``storage`` value."""
    return STORAGE_ALIASES.get(value, value)


def storage_loss(coefficients, storage: str = "float16", channels=None, source: str = "model") -> dict:
    """What storing ``coefficients`` (…, C) as ``storage`` loses (see the module docstring).

    Returns ``zero_fraction`` and ``subnormal_fraction`` (of the non-zero coefficients),
    ``max_relative_error`` (over non-zero coefficients, |stored − L|/|L|),
    ``max_error_relative_to_peak`` (max over channels of max|stored − L|/max|L_channel|),
    ``scale`` and, under ``_unfit``, the channels whose peak is not representable in the
    normal range (float16 storage only: these make :func:`save_model` refuse)."""
    c = np.asarray(coefficients, dtype=np.float64)
    data, scale = _quantise(c, storage, source)
    tiny = FLOAT16_MIN_NORMAL if storage == "float16" else float(np.finfo(np.float32).tiny)
    back = data.astype(np.float64) / scale
    nz = c != 0
    n_nz = int(np.count_nonzero(nz))
    stored = np.abs(data.astype(np.float64))
    zero = nz & (stored == 0)
    sub = nz & (stored != 0) & (stored < tiny)
    err = np.abs(back - c)
    rel = float(np.max(err[nz] / np.abs(c[nz]))) if n_nz else 0.0
    C = c.shape[-1] if c.ndim else 1
    names = list(channels) if channels is not None else [str(k) for k in range(C)]
    per_peak, unfit = [], []
    for k in range(C):
        ck = c[..., k]
        peak = float(np.max(np.abs(ck))) if ck.size else 0.0
        if peak == 0:
            per_peak.append(0.0)
            continue
        per_peak.append(float(np.max(err[..., k])) / peak)
        if storage == "float16" and peak * scale < FLOAT16_MIN_NORMAL:
            nzk = ck != 0
            unfit.append({"channel": names[k], "peak": peak,
                          "zero_fraction": float(np.count_nonzero(zero[..., k]) / np.count_nonzero(nzk)),
                          "subnormal_fraction": float(np.count_nonzero(sub[..., k]) / np.count_nonzero(nzk)),
                          "max_relative_error": float(np.max(err[..., k][nzk] / np.abs(ck[nzk])))})
    return {"storage": storage, "scale": scale,
            "zero_fraction": float(np.count_nonzero(zero) / n_nz) if n_nz else 0.0,
            "subnormal_fraction": float(np.count_nonzero(sub) / n_nz) if n_nz else 0.0,
            "max_relative_error": rel,
            "max_error_relative_to_peak": max(per_peak, default=0.0),
            "_unfit": unfit, "_data": data}


def layer_channel_names(n_u: int, n_v: int, channels) -> list[str]:
    """Channel names of the ``layers`` layout, measure (i, j) channel c at index
    (i·n_v + j)·C + c: ``i{i}_j{j}.{c}``, i and j zero-padded (module docstring)."""
    wi, wj = len(str(max(n_u - 1, 0))), len(str(max(n_v - 1, 0)))
    return [f"i{i:0{wi}d}_j{j:0{wj}d}.{c}" for i in range(n_u) for j in range(n_v) for c in channels]


def save_model(model: LightFieldModel, path, *, storage: str = "float32", loss: dict | None = None,
               layout: str = "mosaic") -> Path:
    """Write ``model`` to ``path`` (an .exr) atomically, as one of :data:`LAYOUTS`.

    ``storage='float16'`` refuses (:class:`NumericalError`, nothing written) a model with a
    channel that one float16 scale cannot hold, and records the underflow of individual
    coefficients in the header (``storage_loss``); see the module docstring. ``loss``: the
    :func:`storage_loss` of ``model.coefficients`` for this ``storage``, when the caller
    already computed it (it is not computed again)."""
    path = Path(path)
    if path.suffix.lower() != ".exr":
        raise ConfigError(f"{path}: model files are OpenEXR; use the .exr extension")
    c = model.coefficients
    io.check_finite(c, f"{path}: coefficients")
    if storage not in STORAGES:
        raise ConfigError(f"storage must be 'float32' or 'float16', got {storage!r}")
    if layout not in LAYOUTS:
        raise ConfigError(f"layout must be 'mosaic' or 'layers', got {layout!r}")
    if loss is None or loss.get("storage") != storage or loss["_data"].shape != c.shape:
        loss = storage_loss(c, storage, model.channels, source=str(path))
    if loss["_unfit"]:
        parts = "; ".join(
            f"channel {u['channel']!r} (peak {u['peak']:.3g}): {u['zero_fraction']:.1%} of its non-zero "
            f"coefficients would be stored as 0 and {u['subnormal_fraction']:.1%} as subnormals, "
            f"relative error up to {u['max_relative_error']:.3g}" for u in loss["_unfit"])
        raise NumericalError(
            f"{path}: float16 storage with one scale (2^{int(np.log2(loss['scale']))}, set by the "
            f"peak {float(np.max(np.abs(c))):.3g}) cannot hold {parts}; store float32 instead")
    data, scale = loss["_data"], loss["scale"]
    n_u, n_v, n_t, n_s, C = data.shape
    attrs = {ATTRIBUTE: io.dumps(_header(model, storage, scale, loss))}
    if layout == "layers":
        layers = data.transpose(2, 3, 0, 1, 4).reshape(n_t, n_s, n_u * n_v * C)
        io.write_image(path, layers, attributes=attrs, channel_names=layer_channel_names(n_u, n_v, model.channels))
        return path
    mosaic = data.transpose(1, 2, 0, 3, 4).reshape(n_v * n_t, n_u * n_s, C)
    io.write_image(path, mosaic, attributes=attrs, channel_names=list(model.channels))
    return path


def _from_layers(path: Path, pixels: np.ndarray, names, grid, px, channels) -> np.ndarray | None:
    """(n_u, n_v, n_t, n_s, C) coefficients of a ``layers`` file, or None when the channel
    names are not layer names (a ``mosaic`` file). A layered file must hold every measure's
    every channel once: else a one-line FormatError naming the file."""
    found = [_LAYER_RE.match(n) for n in names]
    if not names or not all(found):
        if any(found):
            bad = next(n for n, m in zip(names, found) if not m)
            raise FormatError(f"{path}: channel {bad!r} is not a layer i<i>_j<j>.<channel> like the others")
        return None
    C = len(channels)
    want = (px.n_t, px.n_s, grid.n_u * grid.n_v * C)
    if pixels.shape != want:
        raise FormatError(f"{path}: layered image is {pixels.shape[1]}×{pixels.shape[0]}×{pixels.shape[2]}, "
                          f"header says {want[1]}×{want[0]}×{want[2]} (n_s × n_t × n_u·n_v·channels)")
    ci = {c: k for k, c in enumerate(channels)}
    out = np.empty((grid.n_u, grid.n_v, px.n_t, px.n_s, C), pixels.dtype)
    seen = set()
    for q, m in enumerate(found):
        i, j, c = int(m.group(1)), int(m.group(2)), m.group(3)
        if i >= grid.n_u or j >= grid.n_v or c not in ci or (i, j, c) in seen:
            raise FormatError(f"{path}: channel {names[q]!r} names no measure of the {grid.n_u}×{grid.n_v} grid "
                              f"and channels {list(channels)} (or repeats one)")
        seen.add((i, j, c))
        out[i, j, :, :, ci[c]] = pixels[:, :, q]
    return out


def table(r: Reader, key: str) -> Reader:
    """``r.sub(key)`` for a required object: JSON null or any non-object is a one-line
    error naming the key (``Reader.sub`` returns None for null)."""
    v = r.raw(key)
    if not isinstance(v, dict):
        r.fail(key, f"expected an object, got {'null' if v is None else type(v).__name__}")
    return r.sub(key)


def geometry_block(data: dict, source: str, where: str = "geometry") -> TwoPlaneGeometry:
    """The geometry block of a document that already passed its schema (a dataset manifest, a
    model header): what remains to check is the shape of ``pixels.origins``, which depends on
    the grid (:class:`FormatError` naming ``source`` and ``where``). Unvalidated data goes
    through :func:`parse_geometry`."""
    g, p = data["grid"], data["pixels"]
    grid = Grid(int(g["n_u"]), int(g["n_v"]), float(g["h_u"]), float(g["h_v"]), float(g["u0"]), float(g["v0"]))
    origins = shaped_array(p["origins"], (grid.n_u, grid.n_v, 2), source, f"{where}.pixels.origins",
                           "n_u × n_v × 2")
    pixels = PixelMapping(int(p["n_s"]), int(p["n_t"]), float(p["pitch_s"]), float(p["pitch_t"]), origins)
    return TwoPlaneGeometry(float(data["z_s"]), float(data["d"]), grid, pixels)


def parse_geometry(data: dict, source: str) -> TwoPlaneGeometry:
    """Geometry block (shared by model and dataset files, ``common.schema.json#/$defs/geometry``):
    validated, then built; one-line :class:`FormatError` naming ``source`` and the key."""
    validate(data, GEOMETRY_SCHEMA, source, where="geometry")
    return geometry_block(data, source)


def load_model(path) -> LightFieldModel:
    """Read and validate a model file; any problem is a one-line :class:`FormatError`.

    Besides the schema, the numbers must be ones a float32 renderer can carry
    (:func:`nearfield.model.check_float32_model`: lengths in 1 nm … 1000 km, radiance and
    flux ≤ 3.4e32), so that ``render`` and ``view`` never get a model they would turn
    into NaN/Inf or black images; the message names the file and the key."""
    path = Path(path)
    pixels, names = io.read_image_and_channels(path)
    meta = io.read_image_metadata(path)
    if ATTRIBUTE not in meta:
        raise FormatError(f"{path}: not a nearfield model (no '{ATTRIBUTE}' header attribute)")
    doc = io.loads_checked(meta[ATTRIBUTE], f"{path}: header '{ATTRIBUTE}'")
    validate(doc, MODEL_HEADER_SCHEMA, path)
    kind = doc["kind"]
    basis = get_basis(doc["basis"])
    channels = tuple(doc["channels"])
    geo = geometry_block(doc["geometry"], str(path))
    pose = np.asarray(doc["pose"], dtype=np.float64)
    storage = storage_name(doc["storage"])
    scale = float(doc["storage_scale"])
    metadata = doc["metadata"]
    g, p = geo.grid, geo.pixels
    data = _from_layers(path, pixels, names, g, p, channels)
    if data is None:
        want = (g.n_v * p.n_t, g.n_u * p.n_s, len(channels))
        if pixels.shape != want:
            raise FormatError(f"{path}: image is {pixels.shape[1]}×{pixels.shape[0]}×{pixels.shape[2]}, "
                              f"header says {want[1]}×{want[0]}×{want[2]}")
        data = pixels.reshape(g.n_v, p.n_t, g.n_u, p.n_s, len(channels)).transpose(2, 0, 1, 3, 4)
    io.check_finite(data, f"{path}: pixels")
    if storage == "float16":
        data = data.astype(np.float64) / scale
    else:
        data = np.ascontiguousarray(data.astype(np.float32, copy=False))
    try:
        dual = model_dual(doc, str(path))
        model = LightFieldModel(geo, basis, data, kind, channels, pose, metadata, dual)
    except ConfigError as e:
        raise FormatError(f"{path}: {e}") from None
    check_float32_model(model, str(path), error=FormatError)
    return model
