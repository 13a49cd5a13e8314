"""Ray files: IES TM-25-13 binary ray sets and the text ray formats of the public TM-25 tool
set (LightTools ASCII ray data, Zemax text source files, plain 7/8-column tables).

**Units and frame.** A :class:`RaySet` holds positions in metres, unit direction vectors,
radiant flux per ray in W and/or luminous flux per ray in lm, wavelengths in nm, all float64.
TM-25 stores positions in millimetres as little-endian float32: the reader multiplies by
10⁻³, the writer by 10³ and rounds to float32. A float32 value survives the float64
division and multiplication by 1000 unchanged (both roundings are far below a float32 ulp),
so writer → reader → writer reproduces the file bit for bit, and reader → writer → reader
the arrays. Ray files carry no frame of their own: the coordinates are taken as given, in
the source frame of the project (DESIGN §3: +z the main emission axis).

**TM-25-13 binary layout** (all little-endian; section numbers of the standard):

=====================  ======  ============================================================
block                  bytes   content
=====================  ======  ============================================================
4.7.1 file header        256   "TM25", int32 version (2013), int32 creation method (0 sim.,
                               1 measured), float32 Φ_v [lm], float32 Φ_e [W], uint64 N,
                               char[28] ISO-8601 date, int32 start position, int32 spectrum
                               type (0–4), float32 λ, λ_min, λ_max [nm], int32 number of
                               spectral tables, int32 number of additional columns, int32
                               size of the additional text [bytes], 168 reserved bytes
4.7.2 known-data flags    32   int32 × 8: position (1), direction (1), radiant flux,
                               wavelength, luminous flux, Stokes, tristimulus, spectrum index
4.7.3 description      36000   9 × 1000 UTF-32 characters: name, manufacturer, model creator,
                               ray-file creator, equipment, camera, light-source operation,
                               additional information, data reference (NUL-padded)
4.7.4 spectral tables      —   per table int32 n, then n × (float32 λ, float32 weight);
                               the block is padded with zeros to a multiple of 32 bytes
4.7.5 column labels  512 × m   UTF-32 names of the m additional columns
4.7.6 text                 —   UTF-32 text of the size given in the header
rays              4 × N × k    float32 per ray: x y z [mm], kx ky kz, then the flagged
                               columns in this order: Φ_e [W], λ [nm], Φ_v [lm], S1 S2 S3
                               and the polarisation-ellipse axis (6, Stokes flag), X and Z
                               (tristimulus flag), spectrum index, the m additional columns
=====================  ======  ============================================================

The fixed part is 36 288 bytes. The reader refuses, in one line naming the file, a wrong
magic or version, a truncated header, flags other than 0/1, a ray count whose data does not
fill the rest of the file exactly, NaN/inf values, zero-length directions, negative fluxes and
non-positive wavelengths. Directions whose squared length is off 1 by more than 10 float32
epsilons are normalised (``header["normalised_directions"]`` counts them); unit ones are kept
bit for bit.

**Text formats** (:func:`read_ray_file` picks by content): LightTools ASCII ray data
(``lt_`` keys, ``lt_length_units``, ``lt_datatype`` radiant_power|luminous_power,
``lt_color_info`` wavelength|none, rays between ``lt_startofdata`` and ``lt_endofdata``,
positions relative to ``lt_data_origin``, wavelengths in nm); Zemax text source files (a
first line of integers, the first the number of rays that follow, kept in
``header["zemax_header"]``; then x y z [mm] l m n flux [W] [λ in µm], read as the tool set's
Zemax-text reader does: positions in mm, whatever the other integers say); otherwise any table of 7 or 8 numbers per line (x y z in mm,
kx ky kz, radiant flux in W, optional λ in nm) after and before free-text lines, the rule of
the tool set's generic reader. The tool set's binary ``.ray`` files are read too: LightTools
binary ("LTRF" header, length units, rays of 7/8 float32, "LTRFEND") and Zemax binary source
files (identifier 1010, dimension units 0 m, 1 in, 2 cm, 3 ft, 4 mm; λ in µm).
"""
from __future__ import annotations

import datetime as _dt
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import ConfigError, FormatError
from .io import atomic_path

MAGIC = b"TM25"
VERSION = 2013
MM = 1e-3                 # metres per millimetre
HEADER_BYTES = 256        # 4.7.1
FLAG_BYTES = 32           # 4.7.2
TEXT_CHARS = 1000         # one 4.7.3 field, UTF-32 characters
LABEL_BYTES = 512         # one 4.7.5 column label
FIXED_BYTES = HEADER_BYTES + FLAG_BYTES + 9 * 4 * TEXT_CHARS   # 36 288

_HEADER = np.dtype([
    ("magic", "S4"), ("version", "<i4"), ("creation_method", "<i4"),
    ("luminous_flux", "<f4"), ("radiant_flux", "<f4"), ("n_rays", "<u8"),
    ("date", "S28"), ("start_position", "<i4"), ("spectrum_type", "<i4"),
    ("wavelength", "<f4"), ("wavelength_min", "<f4"), ("wavelength_max", "<f4"),
    ("n_spectra", "<i4"), ("n_additional", "<i4"), ("text_bytes", "<i4"),
    ("reserved", "V168"),
])
assert _HEADER.itemsize == HEADER_BYTES

#: 4.7.2 flags, in file order.
FLAGS = ("position", "direction", "radiant_flux", "wavelength", "luminous_flux",
         "stokes", "tristimulus", "spectrum_index")
#: Columns each optional flag adds, in file order (names of the public tool set).
FLAG_COLUMNS = {
    "radiant_flux": ("phi",),
    "wavelength": ("lambda",),
    "luminous_flux": ("Tri_Y",),
    "stokes": ("S1", "S2", "S3", "PolEllipseX", "PolEllipseY", "PolEllipseZ"),
    "tristimulus": ("Tri_X", "Tri_Z"),
    "spectrum_index": ("spectrumIdx",),
}
_EXTRA_FLAGS = {c: f for f in ("stokes", "tristimulus", "spectrum_index") for c in FLAG_COLUMNS[f]}
#: 4.7.3 description fields, in file order.
TEXT_FIELDS = ("name", "manufacturer", "model_creator", "rayfile_creator", "equipment",
               "camera", "light_source_operation", "additional_info", "data_reference")
#: Header keys :func:`write_tm25` accepts (besides ``description``).
WRITABLE = TEXT_FIELDS + ("creation_method", "date", "start_position", "spectrum_type",
                          "wavelength", "spectra", "column_names")
_EPS32 = float(np.finfo(np.float32).eps)
_UNIT_TOL = 10 * _EPS32   # |k·k − 1| above this: the direction is normalised (float32 rounding)


@dataclass(frozen=True, eq=False)
class RaySet:
    """N rays: start points [m], unit directions, flux per ray (radiant [W] and/or luminous
    [lm]), optional wavelength [nm]; ``header`` holds the file's header fields (snake_case),
    ``extra`` any further columns by name (Stokes, tristimulus, spectrum index, additional)."""
    position: np.ndarray
    direction: np.ndarray
    flux: np.ndarray | None
    luminous_flux: np.ndarray | None
    wavelength: np.ndarray | None
    header: dict
    path: Path | None = None
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        src = str(self.path) if self.path is not None else "ray set"
        pos = np.ascontiguousarray(self.position, dtype=np.float64)
        dirs = np.ascontiguousarray(self.direction, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 3 or dirs.shape != pos.shape:
            raise FormatError(f"{src}: position and direction must both be (N, 3), "
                              f"got {pos.shape} and {dirs.shape}")
        n = pos.shape[0]
        object.__setattr__(self, "position", pos)
        object.__setattr__(self, "direction", dirs)
        for name in ("flux", "luminous_flux", "wavelength"):
            a = getattr(self, name)
            if a is not None:
                a = np.ascontiguousarray(a, dtype=np.float64)
                if a.shape != (n,):
                    raise FormatError(f"{src}: {name} must have shape ({n},), got {a.shape}")
                object.__setattr__(self, name, a)
        if self.flux is None and self.luminous_flux is None:
            raise FormatError(f"{src}: a ray set needs a radiant or a luminous flux column")
        extra = {}
        for name, a in dict(self.extra).items():
            a = np.ascontiguousarray(a, dtype=np.float64)
            if a.shape != (n,):
                raise FormatError(f"{src}: column {name!r} must have shape ({n},), got {a.shape}")
            extra[str(name)] = a
        object.__setattr__(self, "extra", extra)
        object.__setattr__(self, "header", dict(self.header))
        if self.path is not None:
            object.__setattr__(self, "path", Path(self.path))

    @property
    def n(self) -> int:
        """Number of rays."""
        return int(self.position.shape[0])

    @property
    def flux_unit(self) -> str:
        """Unit of :attr:`ray_flux`: "W" when a radiant flux column is present, else "lm"."""
        return "W" if self.flux is not None else "lm"

    @property
    def ray_flux(self) -> np.ndarray:
        """Flux per ray in :attr:`flux_unit`: the radiant column if present, else the luminous one."""
        return self.flux if self.flux is not None else self.luminous_flux

    def total_flux(self, unit: str | None = None) -> float:
        """Σ flux over the rays, in ``unit`` ("W" or "lm"; default :attr:`flux_unit`)."""
        unit = self.flux_unit if unit is None else unit
        col = {"W": self.flux, "lm": self.luminous_flux}.get(unit, False)
        if col is False:
            raise ConfigError(f"total_flux: unit {unit!r}: expected 'W' or 'lm'")
        if col is None:
            raise FormatError(f"{self.path or 'ray set'}: no {'radiant' if unit == 'W' else 'luminous'} "
                              "flux column")
        return float(np.sum(col))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(min xyz, max xyz) of the start points [m]."""
        if self.n == 0:
            raise FormatError(f"{self.path or 'ray set'}: no rays")
        return self.position.min(axis=0), self.position.max(axis=0)


# ----------------------------------------------------------------------------------------
# checks shared by readers and writer

def _check_rays(src: str, pos, dirs, columns: dict, *, normalise: bool) -> tuple[np.ndarray, int]:
    """Refuse non-finite values, zero directions, negative flux and non-positive wavelengths
    (FormatError naming ``src``, the ray and the column); return the directions (normalised
    where |k·k − 1| > 10 float32 eps if ``normalise``) and how many were normalised."""
    named = {"x": pos[:, 0], "y": pos[:, 1], "z": pos[:, 2],
             "kx": dirs[:, 0], "ky": dirs[:, 1], "kz": dirs[:, 2], **columns}
    for name, a in named.items():
        bad = ~np.isfinite(a)
        if bad.any():
            i = int(np.argmax(bad))
            raise FormatError(f"{src}: ray {i}: column {name} is {a[i]} (values must be finite)")
    k2 = np.einsum("ij,ij->i", dirs, dirs)
    zero = k2 == 0.0
    if zero.any():
        raise FormatError(f"{src}: ray {int(np.argmax(zero))}: zero direction vector")
    for name, what in (("phi", "radiant flux"), ("Tri_Y", "luminous flux")):
        a = columns.get(name)
        if a is not None and (a < 0).any():
            i = int(np.argmax(a < 0))
            raise FormatError(f"{src}: ray {i}: negative {what} {a[i]:g}")
    lam = columns.get("lambda")
    if lam is not None and (lam <= 0).any():
        i = int(np.argmax(lam <= 0))
        raise FormatError(f"{src}: ray {i}: wavelength {lam[i]:g} nm is not positive")
    off = np.abs(k2 - 1.0) > _UNIT_TOL
    count = int(off.sum())
    if count and normalise:
        dirs = dirs.copy()
        dirs[off] /= np.sqrt(k2[off])[:, None]
    elif count:
        i = int(np.argmax(off))
        raise FormatError(f"{src}: ray {i}: direction is not a unit vector (|k|² = {k2[i]:.9g})")
    return dirs, count


def _utf32(raw: bytes) -> str:
    chars = np.frombuffer(raw, dtype="<u4")
    nul = np.flatnonzero(chars == 0)
    chars = chars[: nul[0]] if nul.size else chars
    try:
        return chars.astype("<u4").tobytes().decode("utf-32-le")
    except UnicodeDecodeError:
        return "".join(chr(c) if c < 0x110000 and not 0xD800 <= c < 0xE000 else "\ufffd" for c in chars)


def _nan_or(x) -> float | None:
    x = float(x)
    return None if math.isnan(x) else x


# ----------------------------------------------------------------------------------------
# TM-25 binary reader

def _read_tm25(path: Path) -> RaySet:
    src = str(path)
    size = path.stat().st_size
    with open(path, "rb") as f:
        fixed = f.read(FIXED_BYTES)
        if len(fixed) >= 4 and fixed[:4] != MAGIC:
            raise FormatError(f"{src}: not a TM-25 ray file (magic {fixed[:4]!r}, expected b'TM25')")
        if len(fixed) < FIXED_BYTES:
            raise FormatError(f"{src}: truncated TM-25 header ({len(fixed)} of {FIXED_BYTES} bytes)")
        h = np.frombuffer(fixed, dtype=_HEADER, count=1)[0]
        if int(h["version"]) != VERSION:
            raise FormatError(f"{src}: TM-25 version {int(h['version'])} (this reader knows {VERSION})")
        flag_values = np.frombuffer(fixed, dtype="<i4", count=8, offset=HEADER_BYTES)
        flags = {}
        for name, v in zip(FLAGS, flag_values):
            if v not in (0, 1):
                raise FormatError(f"{src}: {name} flag is {int(v)} (must be 0 or 1)")
            flags[name] = bool(v)
        if not (flags["position"] and flags["direction"]):
            raise FormatError(f"{src}: position and direction flags must be 1")
        if not (flags["radiant_flux"] or flags["luminous_flux"]):
            raise FormatError(f"{src}: neither the radiant nor the luminous flux flag is set")
        header: dict = {"format": "TM-25", "version": int(h["version"]),
                        "creation_method": int(h["creation_method"])}
        for key in ("luminous_flux", "radiant_flux"):
            v = float(h[key])
            if v < 0:
                raise FormatError(f"{src}: header {key} is negative ({v:g})")
            header[key] = _nan_or(v)
        n_rays = int(h["n_rays"])
        header.update(n_rays=n_rays, date=h["date"].split(b"\0")[0].decode("ascii", "replace"),
                      start_position=int(h["start_position"]), spectrum_type=int(h["spectrum_type"]),
                      wavelength=_nan_or(h["wavelength"]), wavelength_min=_nan_or(h["wavelength_min"]),
                      wavelength_max=_nan_or(h["wavelength_max"]), flags=flags)
        if not 0 <= header["spectrum_type"] <= 4:
            raise FormatError(f"{src}: spectrum type {header['spectrum_type']} (must be 0 to 4)")
        n_spectra, n_add, text_bytes = int(h["n_spectra"]), int(h["n_additional"]), int(h["text_bytes"])
        for key, v in (("number of spectral tables", n_spectra), ("number of additional columns", n_add)):
            if v < 0:
                raise FormatError(f"{src}: {key} is negative ({v})")
        if text_bytes < 0 or text_bytes % 4:
            raise FormatError(f"{src}: additional text size {text_bytes} is not a non-negative multiple of 4")
        off = HEADER_BYTES + FLAG_BYTES
        for name in TEXT_FIELDS:
            header[name] = _utf32(fixed[off: off + 4 * TEXT_CHARS])
            off += 4 * TEXT_CHARS
        spectra, spec_bytes = [], 0
        for t in range(n_spectra):
            raw = f.read(4)
            if len(raw) < 4:
                raise FormatError(f"{src}: truncated header in spectral table {t + 1}")
            npairs = int(np.frombuffer(raw, "<i4")[0])
            if npairs <= 0 or 8 * npairs > size:
                raise FormatError(f"{src}: spectral table {t + 1} has {npairs} pairs")
            raw = f.read(8 * npairs)
            if len(raw) < 8 * npairs:
                raise FormatError(f"{src}: truncated header in spectral table {t + 1}")
            pairs = np.frombuffer(raw, "<f4").reshape(npairs, 2).astype(np.float64)
            spectra.append({"wavelength": pairs[:, 0].tolist(), "weight": pairs[:, 1].tolist()})
            spec_bytes += 4 + 8 * npairs
        pad = (-spec_bytes) % 32
        if len(f.read(pad)) < pad:
            raise FormatError(f"{src}: truncated header in the spectral table padding")
        labels = f.read(LABEL_BYTES * n_add)
        if len(labels) < LABEL_BYTES * n_add:
            raise FormatError(f"{src}: truncated header in the additional column labels")
        names = [_utf32(labels[i * LABEL_BYTES:(i + 1) * LABEL_BYTES]) for i in range(n_add)]
        text = f.read(text_bytes)
        if len(text) < text_bytes:
            raise FormatError(f"{src}: truncated header in the additional text block")
        header.update(spectra=spectra, column_names=names, description=_utf32(text))
        data_offset = f.tell()
    columns = ["x", "y", "z", "kx", "ky", "kz"]
    for flag, cols in FLAG_COLUMNS.items():
        if flags[flag]:
            columns.extend(cols)
    columns.extend(names)
    if len(set(columns)) != len(columns):
        raise FormatError(f"{src}: duplicate column names {columns[6:]}")
    k = len(columns)
    expected = n_rays * k * 4
    if size - data_offset != expected:
        raise FormatError(f"{src}: header says {n_rays} rays × {k} columns = {expected} bytes of ray "
                          f"data, the file holds {size - data_offset}")
    if n_rays == 0:
        raise FormatError(f"{src}: header says 0 rays")
    header.update(columns=columns, data_offset=data_offset, file_bytes=size)
    data = np.fromfile(path, dtype="<f4", count=n_rays * k, offset=data_offset).reshape(n_rays, k)
    return _rayset(src, path, data, columns, header, scale=MM)


def _rayset(src: str, path: Path, data: np.ndarray, columns: list, header: dict, *, scale: float,
            wavelength_scale: float = 1.0) -> RaySet:
    """RaySet from an (N, k) float array with named columns (x y z kx ky kz first)."""
    col = {name: data[:, i].astype(np.float64) for i, name in enumerate(columns[6:], start=6)}
    pos = data[:, 0:3].astype(np.float64)
    dirs = data[:, 3:6].astype(np.float64)
    dirs, normalised = _check_rays(src, pos, dirs, col, normalise=True)
    header["normalised_directions"] = normalised
    pos *= scale   # float64 x·10⁻³: exact inverse of the writer's ×10³ after float32 rounding
    lam = col.pop("lambda", None)
    if lam is not None and wavelength_scale != 1.0:
        lam = lam * wavelength_scale
    return RaySet(position=pos, direction=dirs, flux=col.pop("phi", None),
                  luminous_flux=col.pop("Tri_Y", None), wavelength=lam, header=header,
                  path=path, extra=col)


# ----------------------------------------------------------------------------------------
# text readers

_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_NUMERIC_LINE = re.compile(rf"^\s*{_NUMBER}(?:[\s,;]+{_NUMBER})*\s*$")
_LT_UNITS = {"millimeters": 1e-3, "millimetres": 1e-3, "mm": 1e-3, "centimeters": 1e-2,
             "centimetres": 1e-2, "cm": 1e-2, "meters": 1.0, "metres": 1.0, "m": 1.0,
             "inches": 0.0254, "in": 0.0254, "feet": 0.3048, "ft": 0.3048,
             "microns": 1e-6, "micrometers": 1e-6, "nanometers": 1e-9}


def _table(src: str, lines: list[tuple[int, str]]) -> np.ndarray:
    """Parse numbered text lines of equal column count (7 or 8) into an (N, k) float64 array."""
    rows = [(no, line.replace(",", " ").replace(";", " ").split()) for no, line in lines]
    k = len(rows[0][1])
    if k not in (7, 8):
        raise FormatError(f"{src}: line {rows[0][0]}: {k} numbers per ray (expected 7 or 8: "
                          "x y z kx ky kz flux [wavelength])")
    for no, r in rows:
        if len(r) != k:
            raise FormatError(f"{src}: line {no}: {len(r)} numbers, the first ray line has {k}")
    return np.array([r for _, r in rows], dtype=np.float64).reshape(len(rows), k)


def _read_lighttools_text(src: str, path: Path, lines: list[str]) -> RaySet:
    keys: dict = {}
    start = end = None
    for i, line in enumerate(lines):
        s = line.strip()
        if s == "lt_startofdata":
            start = i + 1
        elif s == "lt_endofdata":
            end = i
            break
        elif start is None and s.startswith("lt_") and ":" in s:
            k, v = s.split(":", 1)
            keys[k.strip()] = v.strip()
        elif start is None and s.startswith("dataname:"):
            keys["dataname"] = s.split(":", 1)[1].strip()
    if start is None:
        raise FormatError(f"{src}: LightTools ray data without lt_startofdata")
    if end is None:
        raise FormatError(f"{src}: LightTools ray data without lt_endofdata (truncated?)")
    units = keys.get("lt_length_units", "millimeters").lower()
    if units not in _LT_UNITS:
        raise FormatError(f"{src}: lt_length_units {units!r} is not a length unit")
    datatype = keys.get("lt_datatype", "radiant_power").lower()
    if datatype not in ("radiant_power", "luminous_power"):
        raise FormatError(f"{src}: lt_datatype {datatype!r} (expected radiant_power or luminous_power)")
    if keys.get("lt_far_field_data", "no").lower() not in ("no", "0", "false"):
        raise FormatError(f"{src}: far-field ray data (lt_far_field_data) has no start points")
    color = keys.get("lt_color_info", "none").lower()
    if color not in ("none", "wavelength"):
        raise FormatError(f"{src}: lt_color_info {color!r} (expected none or wavelength)")
    rows = [(i + 1, lines[i]) for i in range(start, end) if lines[i].strip()]
    if not rows:
        raise FormatError(f"{src}: no rays between lt_startofdata and lt_endofdata")
    data = _table(src, rows)
    want = 8 if color == "wavelength" else 7
    if data.shape[1] != want:
        raise FormatError(f"{src}: lt_color_info {color} needs {want} numbers per ray, found {data.shape[1]}")
    try:
        origin = np.array([float(v) for v in keys.get("lt_data_origin", "0 0 0").split()], dtype=np.float64)
    except ValueError:
        origin = np.zeros(0)
    if origin.shape != (3,):
        raise FormatError(f"{src}: lt_data_origin {keys.get('lt_data_origin')!r} is not three numbers")
    data[:, 0:3] += origin
    columns = ["x", "y", "z", "kx", "ky", "kz", "phi" if datatype == "radiant_power" else "Tri_Y"]
    if want == 8:
        columns.append("lambda")
    total_key = "lt_radiant_flux" if datatype == "radiant_power" else "lt_luminous_flux"
    header = {"format": "LightTools ASCII", "n_rays": data.shape[0], "keys": keys,
              "length_unit": units, "file_bytes": path.stat().st_size, "columns": columns}
    if total_key in keys:
        try:
            header["stated_flux"] = float(keys[total_key])
        except ValueError:
            raise FormatError(f"{src}: {total_key} {keys[total_key]!r} is not a number") from None
    return _rayset(src, path, data, columns, header, scale=_LT_UNITS[units])


def _read_plain_text(src: str, path: Path, lines: list[str]) -> RaySet:
    numeric = [(i + 1, line) for i, line in enumerate(lines) if _NUMERIC_LINE.match(line)]
    if not numeric:
        raise FormatError(f"{src}: no ray lines (7 or 8 numbers each) found")
    first_no, first = numeric[0]
    head = first.replace(",", " ").split()
    zemax = None
    try:
        vals = [float(v) for v in head]
        if (len(vals) >= 2 and vals[0] >= 1 and vals[0] == int(vals[0]) and vals[0] == len(numeric) - 1
                and all(v == int(v) for v in vals[1:])):
            zemax = int(vals[0])
    except ValueError:
        pass
    if zemax is not None:
        rows = numeric[1:]
        if not rows:
            raise FormatError(f"{src}: Zemax text source file with no rays")
        data = _table(src, rows)
        columns = ["x", "y", "z", "kx", "ky", "kz", "phi"] + (["lambda"] if data.shape[1] == 8 else [])
        header = {"format": "Zemax text", "n_rays": data.shape[0], "zemax_header": head,
                  "file_bytes": path.stat().st_size, "columns": columns}
        return _rayset(src, path, data, columns, header, scale=MM,
                       wavelength_scale=1e3)   # Zemax wavelengths are in µm
    # a run of ray lines between free-text lines: the first numeric line starts it
    block = []
    for no, line in numeric:
        if block and no != block[-1][0] + 1:
            if any(lines[j].strip() for j in range(block[-1][0], no - 1)):
                raise FormatError(f"{src}: line {no}: ray lines after a text line (one table expected)")
        block.append((no, line))
    data = _table(src, block)
    columns = ["x", "y", "z", "kx", "ky", "kz", "phi"] + (["lambda"] if data.shape[1] == 8 else [])
    header = {"format": "text table", "n_rays": data.shape[0], "file_bytes": path.stat().st_size,
              "columns": columns,
              "text": "\n".join(l for l in lines if l.strip() and not _NUMERIC_LINE.match(l))}
    return _rayset(src, path, data, columns, header, scale=MM)


def _read_text(path: Path) -> RaySet:
    src = str(path)
    raw = path.read_bytes()
    if b"\0" in raw[:4096]:
        raise FormatError(f"{src}: binary content that is not a TM-25 ray file (no 'TM25' magic)")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    lines = text.splitlines()
    if any(l.strip().startswith("lt_startofdata") or l.strip().startswith("lt_rdf_version") for l in lines):
        return _read_lighttools_text(src, path, lines)
    return _read_plain_text(src, path, lines)


# ----------------------------------------------------------------------------------------
# binary .ray files of the tool set: LightTools binary and Zemax binary source files

#: LightTools LengthUnits → metres (0 "system" is taken as mm, the tool set's default)
_LTB_UNITS = {0: 1e-3, 1: 1e-3, 2: 1e-2, 3: 1.0, 4: 0.0254, 5: 0.3048, 6: 1e-6, 7: 1e-9}
_LTB_HEADER = np.dtype([("signature", "S4"), ("major", "<u4"), ("minor", "<u4"), ("data_type", "<u4"),
                        ("far_field", "<u4"), ("color_info", "<u4"), ("length_units", "<u4"),
                        ("origin", "<f4", 3), ("flux", "<f4")])
_LTB_END = b"LTRFEND"
#: Zemax DimensionUnits → metres (0 m, 1 in, 2 cm, 3 ft, 4 mm)
_ZMX_UNITS = {0: 1.0, 1: 0.0254, 2: 1e-2, 3: 0.3048, 4: 1e-3}
_ZMX_HEADER = np.dtype([("identifier", "<i4"), ("n_rays", "<u4"), ("description", "S100"),
                        ("source_flux", "<f4"), ("rayset_flux", "<f4"), ("wavelength", "<f4"),
                        ("angles", "<f4", 4), ("dimension_units", "<u4"), ("location", "<f4", 3),
                        ("rotation", "<f4", 3), ("scale", "<f4", 3), ("unused", "<f4", 4),
                        ("ray_format_type", "<i4"), ("flux_type", "<i4"), ("reserved", "<i4", 2)])
_ZMX_ID = 1010


def _read_lighttools_binary(path: Path, raw: bytes) -> RaySet:
    """LightTools binary ray data: a 44-byte header ("LTRF", version, data type 0 radiometric /
    1 photometric, far-field flag, colour info 0 none / 2 wavelength [nm], length units,
    origin, flux), float32 rays of 7 or 8 numbers, the end mark "LTRFEND"."""
    src = str(path)
    hs = _LTB_HEADER.itemsize
    if len(raw) < hs + len(_LTB_END):
        raise FormatError(f"{src}: truncated LightTools binary ray file ({len(raw)} bytes)")
    h = np.frombuffer(raw, _LTB_HEADER, count=1)[0]
    if int(h["major"]) == 3:
        raise FormatError(f"{src}: LightTools ray files with polarisation (version 3) are not supported")
    if int(h["far_field"]) != 0:
        raise FormatError(f"{src}: far-field LightTools ray data has no start points")
    color, dtype, units = int(h["color_info"]), int(h["data_type"]), int(h["length_units"])
    if color not in (0, 2):
        raise FormatError(f"{src}: LightTools colour info {color} (0 none or 2 wavelength supported)")
    if dtype not in (0, 1):
        raise FormatError(f"{src}: LightTools data type {dtype} (0 radiometric, 1 photometric)")
    if units not in _LTB_UNITS:
        raise FormatError(f"{src}: LightTools length units {units} (0 to 7)")
    if raw[-len(_LTB_END):] != _LTB_END:
        raise FormatError(f"{src}: no LTRFEND end mark (truncated LightTools binary ray file?)")
    k = 8 if color == 2 else 7
    body = len(raw) - hs - len(_LTB_END)
    if body <= 0 or body % (4 * k):
        raise FormatError(f"{src}: {body} bytes of ray data are not whole rays of {k} float32")
    data = np.frombuffer(raw, "<f4", count=body // 4, offset=hs).reshape(-1, k).astype(np.float64)
    data[:, 0:3] += h["origin"].astype(np.float64)
    columns = ["x", "y", "z", "kx", "ky", "kz", "phi" if dtype == 0 else "Tri_Y"] + (["lambda"] if k == 8 else [])
    header = {"format": "LightTools binary", "n_rays": data.shape[0], "version": int(h["major"]),
              "length_units": units, "stated_flux": float(h["flux"]), "file_bytes": len(raw),
              "columns": columns}
    return _rayset(src, path, data, columns, header, scale=_LTB_UNITS[units])


def _read_zemax_binary(path: Path, raw: bytes) -> RaySet:
    """Zemax binary source file: a 208-byte header (identifier 1010, ray count, description,
    fluxes, dimension units, ray format 0 flux only / 2 spectral, flux type 0 W / 1 lm), then
    float32 rays x y z l m n flux [λ in µm]."""
    src = str(path)
    hs = _ZMX_HEADER.itemsize
    if len(raw) < hs:
        raise FormatError(f"{src}: truncated Zemax binary source file ({len(raw)} bytes)")
    h = np.frombuffer(raw, _ZMX_HEADER, count=1)[0]
    fmt, ftype, units = int(h["ray_format_type"]), int(h["flux_type"]), int(h["dimension_units"])
    if fmt not in (0, 2):
        raise FormatError(f"{src}: Zemax ray format type {fmt} (0 flux only or 2 spectral)")
    if ftype not in (0, 1) or (fmt == 2 and ftype != 0):
        raise FormatError(f"{src}: Zemax flux type {ftype} (0 watts, 1 lumens for flux-only files)")
    if units not in _ZMX_UNITS:
        raise FormatError(f"{src}: Zemax dimension units {units} (0 m, 1 in, 2 cm, 3 ft, 4 mm)")
    k = 8 if fmt == 2 else 7
    n = int(h["n_rays"])
    if n == 0 or len(raw) - hs != 4 * k * n:
        raise FormatError(f"{src}: header says {n} rays × {k} columns = {4 * k * n} bytes of ray data, "
                          f"the file holds {len(raw) - hs}")
    data = np.frombuffer(raw, "<f4", count=n * k, offset=hs).reshape(n, k).astype(np.float64)
    columns = ["x", "y", "z", "kx", "ky", "kz", "phi" if ftype == 0 else "Tri_Y"] + (["lambda"] if k == 8 else [])
    header = {"format": "Zemax binary", "n_rays": n, "dimension_units": units,
              "description": h["description"].split(b"\0")[0].decode("latin-1"),
              "stated_flux": float(h["rayset_flux"]), "file_bytes": len(raw), "columns": columns}
    return _rayset(src, path, data, columns, header, scale=_ZMX_UNITS[units], wavelength_scale=1e3)


def read_ray_file(path) -> RaySet:
    """Read a ray file: TM-25 binary (recognised by its "TM25" magic, any extension; a
    ``.tm25ray`` file without it is refused), LightTools or Zemax binary, or one of the text
    formats in the module docstring. Raises FormatError (one line naming the file) on malformed content."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            magic = f.read(4)
    except FileNotFoundError:
        raise FormatError(f"{path}: no such ray file") from None
    except OSError as e:
        raise FormatError(f"{path}: cannot read ray file: {e.strerror or e}") from None
    if magic == MAGIC or path.suffix.lower() == ".tm25ray":
        return _read_tm25(path)
    if magic == b"LTRF":
        return _read_lighttools_binary(path, path.read_bytes())
    if len(magic) == 4 and int(np.frombuffer(magic, "<i4")[0]) == _ZMX_ID:
        return _read_zemax_binary(path, path.read_bytes())
    return _read_text(path)


# ----------------------------------------------------------------------------------------
# TM-25 binary writer

def _text_field(value, key: str, chars: int) -> bytes:
    s = "" if value is None else str(value)
    if len(s) > chars:
        raise ConfigError(f"TM-25 header {key}: {len(s)} characters (at most {chars})")
    try:
        b = s.encode("utf-32-le")
    except UnicodeEncodeError:
        raise ConfigError(f"TM-25 header {key}: text is not encodable as UTF-32") from None
    return b + b"\0" * (4 * chars - len(b))


def _date_now() -> str:
    """ISO 8601 UTC date of the file; SOURCE_DATE_EPOCH (reproducible builds) fixes it."""
    epoch = os.environ.get("SOURCE_DATE_EPOCH")
    t = (_dt.datetime.fromtimestamp(int(epoch), _dt.timezone.utc) if epoch and epoch.isdigit()
         else _dt.datetime.now(_dt.timezone.utc))
    return t.replace(microsecond=0).isoformat()


def _f32_sum(a) -> float:
    return float(np.float32(np.sum(a, dtype=np.float64))) if a is not None else float("nan")


def tm25_encode(rays: RaySet, *, description: str = "", **header) -> tuple[bytes, np.ndarray]:
    """The TM-25 header bytes and the (N, k) little-endian float32 ray table for ``rays``.
    Header keys (:data:`WRITABLE`) default to those in ``rays.header``; the header fluxes
    are the float32 sums of the ray columns (NaN for a column that is absent)."""
    unknown = sorted(set(header) - set(WRITABLE))
    if unknown:
        raise ConfigError(f"TM-25 header: unknown key {unknown[0]!r} (known: {', '.join(WRITABLE)})")
    given = {k: v for k, v in rays.header.items() if k in WRITABLE}
    given.update(header)
    src = str(rays.path) if rays.path is not None else "ray set"
    columns = {"phi": rays.flux, "Tri_Y": rays.luminous_flux, "lambda": rays.wavelength}
    columns = {k: v for k, v in columns.items() if v is not None}
    columns.update(rays.extra)
    _check_rays(src, rays.position, rays.direction, columns, normalise=False)
    flags = dict.fromkeys(FLAGS, False)
    flags.update(position=True, direction=True, radiant_flux=rays.flux is not None,
                 wavelength=rays.wavelength is not None, luminous_flux=rays.luminous_flux is not None)
    for name in rays.extra:
        if name in _EXTRA_FLAGS:
            flags[_EXTRA_FLAGS[name]] = True
    for flag in ("stokes", "tristimulus", "spectrum_index"):
        missing = [c for c in FLAG_COLUMNS[flag] if c not in rays.extra]
        if flags[flag] and missing:
            raise ConfigError(f"TM-25 columns: {flag} needs {', '.join(FLAG_COLUMNS[flag])}; "
                              f"missing {', '.join(missing)}")
    additional = [c for c in rays.extra if c not in _EXTRA_FLAGS]
    if "column_names" in header and list(header["column_names"]) != additional:
        raise ConfigError(f"TM-25 header column_names {list(header['column_names'])} do not match "
                          f"the additional columns {additional}")
    order = ["x", "y", "z", "kx", "ky", "kz"]
    for flag, cols in FLAG_COLUMNS.items():
        if flags[flag]:
            order.extend(cols)
    order.extend(additional)
    spectrum_type = int(given.get("spectrum_type", 2 if flags["wavelength"] else 0))
    if not 0 <= spectrum_type <= 4:
        raise ConfigError(f"TM-25 header spectrum_type: {spectrum_type} (must be 0 to 4)")
    if spectrum_type == 2 and not flags["wavelength"]:
        raise ConfigError("TM-25 header spectrum_type: 2 (wavelength per ray) needs a wavelength column")
    wavelength = given.get("wavelength")
    wavelength = float("nan") if wavelength is None else float(wavelength)
    if spectrum_type == 1 and not wavelength > 0:
        raise ConfigError(f"TM-25 header wavelength: {wavelength} (spectrum_type 1 needs a positive "
                          "single wavelength in nm)")
    spectra = list(given.get("spectra") or [])
    if spectrum_type in (3, 4) and not spectra:
        raise ConfigError(f"TM-25 header spectra: spectrum_type {spectrum_type} needs spectral tables")
    creation = int(given.get("creation_method", 0))
    if creation not in (0, 1):
        raise ConfigError(f"TM-25 header creation_method: {creation} (0 simulation, 1 measurement)")
    date = str(given.get("date") or _date_now())
    try:
        date_b = date.encode("ascii")
    except UnicodeEncodeError:
        raise ConfigError(f"TM-25 header date: {date!r} is not ASCII") from None
    if len(date_b) > 28:
        raise ConfigError(f"TM-25 header date: {date!r} longer than 28 characters")
    lam_min = lam_max = float("nan")
    if rays.wavelength is not None:
        lam_min, lam_max = float(rays.wavelength.min()), float(rays.wavelength.max())
    n = rays.n
    h = np.zeros(1, dtype=_HEADER)
    h["magic"], h["version"], h["creation_method"] = MAGIC, VERSION, creation
    h["luminous_flux"] = _f32_sum(rays.luminous_flux)
    h["radiant_flux"] = _f32_sum(rays.flux)
    h["n_rays"], h["date"] = n, date_b
    h["start_position"] = int(given.get("start_position", 0))
    h["spectrum_type"], h["wavelength"] = spectrum_type, wavelength
    h["wavelength_min"], h["wavelength_max"] = lam_min, lam_max
    h["n_spectra"], h["n_additional"] = len(spectra), len(additional)
    text = _text_field(description or "", "description", len(description or ""))
    text += b"\0" * ((-len(text)) % 32)
    h["text_bytes"] = len(text)
    parts = [h.tobytes(), np.array([flags[f] for f in FLAGS], dtype="<i4").tobytes()]
    parts += [_text_field(given.get(k, ""), k, TEXT_CHARS) for k in TEXT_FIELDS]
    spec = b""
    for t, table in enumerate(spectra):
        lam = np.asarray(table.get("wavelength", []), dtype="<f4")
        wt = np.asarray(table.get("weight", []), dtype="<f4")
        if lam.ndim != 1 or lam.shape != wt.shape or lam.size == 0 or (lam <= 0).any() or (wt < 0).any():
            raise ConfigError(f"TM-25 header spectra[{t}]: needs equal-length positive wavelengths "
                              "and non-negative weights")
        spec += np.int32(lam.size).astype("<i4").tobytes() + np.stack([lam, wt], 1).astype("<f4").tobytes()
    parts.append(spec + b"\0" * ((-len(spec)) % 32))
    parts += [_text_field(c, f"column_names[{c}]", LABEL_BYTES // 4) for c in additional]
    parts.append(text)
    table = np.empty((n, len(order)), dtype="<f4")
    table[:, 0:3] = rays.position / MM
    table[:, 3:6] = rays.direction
    for j, name in enumerate(order[6:], start=6):
        table[:, j] = columns[name]
    if not np.isfinite(table).all():
        raise ConfigError(f"{src}: values overflow float32 in the TM-25 ray table")
    return b"".join(parts), table


def write_tm25(path, rays: RaySet, *, description: str = "", **header) -> Path:
    """Write ``rays`` as an IES TM-25-13 binary ray file, atomically (temporary name, fsync,
    rename). ``description`` goes into the additional text block (4.7.6); ``header`` sets
    the :data:`WRITABLE` fields (text fields, creation_method 0/1, date, start_position,
    spectrum_type, wavelength, spectra, column_names), which default to ``rays.header``.
    Everything is checked before the file is opened. Returns the path written."""
    path = Path(path)
    head, table = tm25_encode(rays, description=description, **header)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(head)
            table.tofile(f)
    return path
