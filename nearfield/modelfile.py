"""The model file (DESIGN §9): one OpenEXR image that any HDR viewer opens.

Layout: a mosaic of the n_u × n_v measure images; tile (i, j) occupies rows
[j·n_t, (j+1)·n_t) and columns [i·n_s, (i+1)·n_s); inside a tile, row l ↔ t-index l,
column k ↔ s-index k. Channels are the model's (R, G, B or Y). The metadata is a
JSON string in the header attribute ``nearfield:model`` (schema below, version 1).

Storage: ``float32`` (lossless ZIP, bit-exact round trip) or ``half`` (float16).
For half storage, values are multiplied by a power of two ``storage_scale`` chosen
so the largest magnitude fits below float16's 65504 (never clipped silently); the
reader divides it back out.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from . import io
from .basis import get_basis, basis_names
from .errors import FormatError, ConfigError
from .geometry import Grid, PixelMapping, TwoPlaneGeometry
from .model import MODEL_KINDS, LightFieldModel
from .schema import Reader

__all__ = ["save_model", "load_model", "MODEL_FORMAT", "MODEL_VERSION"]

MODEL_FORMAT = "nearfield-model"
MODEL_VERSION = 1
ATTRIBUTE = "nearfield:model"
FLOAT16_MAX = 65504.0


def _header(model: LightFieldModel, storage: str, scale: float) -> dict:
    return {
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
        "metadata": model.metadata,
    }


def _half_scale(c: np.ndarray) -> float:
    peak = float(np.max(np.abs(c))) if c.size else 0.0
    if peak == 0.0:
        return 1.0
    # largest power of two with peak·scale ≤ 65504/2 (headroom for rounding),
    # and keep small data in float16's normal range (≥ 2^-14) where possible.
    e = int(np.floor(np.log2(FLOAT16_MAX / 2 / peak)))
    return float(2.0 ** np.clip(e, -1000, 1000))


def save_model(model: LightFieldModel, path, *, storage: str = "float32") -> Path:
    """Write ``model`` to ``path`` (an .exr) atomically."""
    path = Path(path)
    if path.suffix.lower() != ".exr":
        raise ConfigError(f"{path}: model files are OpenEXR; use the .exr extension")
    c = model.coefficients
    io.check_finite(c, f"{path}: coefficients")
    if storage == "float32":
        scale = 1.0
        data = c.astype(np.float32)
        if not np.all(np.isfinite(data)):
            raise FormatError(f"{path}: coefficients overflow float32")
    elif storage == "half":
        scale = _half_scale(c.astype(np.float64))
        data = (c.astype(np.float64) * scale).astype(np.float16)
    else:
        raise ConfigError(f"storage must be 'float32' or 'half', got {storage!r}")
    n_u, n_v, n_t, n_s, C = data.shape
    mosaic = data.transpose(1, 2, 0, 3, 4).reshape(n_v * n_t, n_u * n_s, C)
    attrs = {ATTRIBUTE: io.dumps(_header(model, storage, scale))}
    io.write_image(path, mosaic, attributes=attrs, channel_names=list(model.channels))
    return path


def _parse_geometry(r: Reader) -> TwoPlaneGeometry:
    gr = r.sub("grid")
    grid = Grid(gr.integer("n_u", minimum=1), gr.integer("n_v", minimum=1),
                gr.number("h_u", positive=True), gr.number("h_v", positive=True),
                gr.number("u0"), gr.number("v0"))
    gr.done()
    pr = r.sub("pixels")
    pixels = PixelMapping(pr.integer("n_s", minimum=1), pr.integer("n_t", minimum=1),
                          pr.number("pitch_s", positive=True), pr.number("pitch_t", positive=True),
                          pr.array("origins", (grid.n_u, grid.n_v, 2)))
    pr.done()
    geo = TwoPlaneGeometry(r.number("z_s"), r.number("d", positive=True), grid, pixels)
    r.done()
    return geo


def parse_geometry(data: dict, source: str) -> TwoPlaneGeometry:
    """Geometry block (shared by model and dataset files)."""
    return _parse_geometry(Reader(data, source, "geometry"))


def load_model(path) -> LightFieldModel:
    """Read and validate a model file; any problem is a one-line :class:`FormatError`."""
    path = Path(path)
    pixels = io.read_image(path)
    meta = io.read_image_metadata(path)
    if ATTRIBUTE not in meta:
        raise FormatError(f"{path}: not a nearfield model (no '{ATTRIBUTE}' header attribute)")
    doc = io.loads_checked(meta[ATTRIBUTE], f"{path}: header '{ATTRIBUTE}'")
    r = Reader(doc, str(path))
    if r.string("format") != MODEL_FORMAT:
        r.fail("format", f"expected {MODEL_FORMAT!r}")
    version = r.integer("version")
    if version != MODEL_VERSION:
        r.fail("version", f"unsupported version {version} (this nearfield reads {MODEL_VERSION})")
    kind = r.string("kind", choices=MODEL_KINDS)
    basis = get_basis(r.string("basis", choices=basis_names()))
    channels = r.list("channels")
    if not channels or not all(isinstance(c, str) for c in channels):
        r.fail("channels", "expected a non-empty list of channel names")
    units = r.sub("units")
    units.string("radiance")
    units.string("length", choices=("m",))
    units.done()
    geo = _parse_geometry(r.sub("geometry"))
    pose = r.array("pose", (4, 4))
    storage = r.string("storage", choices=("float32", "half"))
    scale = r.number("storage_scale", positive=True)
    metadata = r.raw("metadata")
    if not isinstance(metadata, dict):
        r.fail("metadata", "expected an object")
    r.done()
    g, p = geo.grid, geo.pixels
    want = (g.n_v * p.n_t, g.n_u * p.n_s, len(channels))
    if pixels.shape != want:
        raise FormatError(f"{path}: image is {pixels.shape[1]}×{pixels.shape[0]}×{pixels.shape[2]}, "
                          f"header says {want[1]}×{want[0]}×{want[2]}")
    io.check_finite(pixels, f"{path}: pixels")
    data = pixels.reshape(g.n_v, p.n_t, g.n_u, p.n_s, len(channels)).transpose(2, 0, 1, 3, 4)
    if storage == "half":
        data = data.astype(np.float64) / scale
    else:
        data = np.ascontiguousarray(data.astype(np.float32, copy=False))
    return LightFieldModel(geo, basis, data, kind, tuple(channels), pose, metadata)
