"""What a person measures and shoots at a real rig: the rig file and the captures table.

``rig.toml`` describes the rig (lengths in metres, times in seconds)::

    format = "nearfield-rig"        version = 1
    setup = "A" | "B"               channels = ["R", "G", "B"] | ["Y"]
    z_s = …                         the filter plane S: distance from the source's reference plane
    d = …                           S → M: the bare sensor (A) or the screen (B)
    [grid]    n_u, n_v, h[, h_v][, centre]          filter positions c_ij (as ``nearfield filters``)
    [filter]  basis, dual_kind[, tolerance][, regularization][, split]   or  file = "filters.json"
    [sensor]  (A) n_s, n_t, pitch[, pitch_t][, offset]   the sensor cells around c_ij + offset;
              scale [J/m² per count] for integer files, black_level [counts; default: the
              file's own, e.g. a RAW file's, else 0], saturation [counts, or J/m² for float
              files; default: the file's white level], angular_exponent, shot_noise_gain
    [camera]  (B) radiance_gain, shot_noise_gain, [camera.response] bit_depth, curve, gamma,
              full_well, black_level  (the datasheet curve), response_method = "debevec" |
              "robertson" (calibrate the curve from the ``response`` captures)
    [screen]  (B) albedo, n_s, n_t, pitch[, pitch_t][, centre][, half_size]: the M cells
              processing resamples the photos into and the physical screen
    [targets] (B) charuco = "charuco.json", registration = "registration.json"  (``nearfield
              targets``), flat_radiance = L of the flat-field target [W m⁻² sr⁻¹]
    [photometry] (optional) luminous_flux [lm] or (B) screen_luminance [cd/m²] with point =
              [s, t] on M: a photometric calibration for ``nearfield export``

``captures.csv`` lists the files, one row each, with the columns ``file, role, i, j, sign,
exposure, gain``: role is ``position`` (i, j, sign = positive | negative | signed), ``dark``,
``flat``, ``charuco``, ``registration`` or ``response``; exposure [s] and gain (ISO) may be left
blank when the file's own metadata carries them. Several rows of one position with different
exposures are LDR exposure brackets. File names are relative to the table's folder.

Both files are read strictly: an unknown key, a missing one, a value out of range or a row
that does not parse is a one-line :class:`~nearfield.errors.ConfigError` naming the file, the
key or row and the value. ``rig.toml`` is specified by the JSON Schema ``rig.schema.json``
(:data:`nearfield.validation.RIG_SCHEMA`: every key with its unit, range and default; the
tables of the other setup refused), which :func:`read_rig` validates the parsed TOML against
before anything else; both formats are described in ``docs/formats.md``.
"""
from __future__ import annotations

import csv
import io as _stdio
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import io
from .camera import SensorResponse
from .errors import ConfigError
from .geometry import Grid
from .schema import Reader
from .validation import RIG_SCHEMA, validate

__all__ = ["RIG_FORMAT", "RIG_VERSION", "ROLES", "CAPTURE_COLUMNS", "SIGNS", "Capture", "Rig",
           "read_rig", "read_captures", "write_captures", "read_grid"]

RIG_FORMAT = "nearfield-rig"
RIG_VERSION = 1
ROLES = ("position", "dark", "flat", "charuco", "registration", "response")
CAPTURE_COLUMNS = ("file", "role", "i", "j", "sign", "exposure", "gain")
SIGNS = ("positive", "negative", "signed")
#: the roles each setup can use (setup A: a bare sensor has no screen to register or flatten)
SETUP_ROLES = {"A": ("position", "dark"), "B": ROLES}


def read_grid(r: Reader) -> Grid:
    """The :class:`Grid` of a ``[grid]`` table (n_u, n_v, h; h_v default h; centre default
    [0, 0]: the middle of the grid)."""
    n_u = r.integer("n_u", minimum=1)
    n_v = r.integer("n_v", minimum=1)
    h = r.number("h", positive=True)
    h_v = r.number("h_v", h, positive=True)
    centre = r.array("centre", (2,), [0.0, 0.0])
    r.done()
    return Grid.centred(n_u, n_v, h, tuple(centre), h_v=h_v)


@dataclass(frozen=True)
class Rig:
    """A parsed ``rig.toml``: the tables as checked dicts (see the module docstring).

    ``filter`` holds basis, dual_kind, tolerance, regularization, split and, when the rig names
    a ``filters.json``, ``file`` (its resolved path) and that file's scales. ``photometry`` is
    None or ``{"luminous_flux": lm}`` or ``{"screen_luminance": cd/m², "point": (s, t),
    "albedo": the screen's ρ}`` (setup B)."""

    path: Path
    setup: str
    channels: tuple[str, ...]
    z_s: float
    d: float
    grid: Grid
    filter: dict
    sensor: dict | None
    camera: dict | None
    screen: dict | None
    targets: dict
    photometry: dict | None = None

    @property
    def folder(self) -> Path:
        return self.path.parent

    @property
    def z_m(self) -> float:
        return self.z_s + self.d


RESPONSE_METHODS = ("debevec", "robertson")


def _non_finite(doc, where: str = "") -> tuple[str, float] | None:
    """(key path, value) of the first NaN or infinity in a parsed TOML document, or None:
    TOML has ``nan`` and ``inf``, which a JSON Schema's range keywords let through."""
    if isinstance(doc, float):
        return None if math.isfinite(doc) else (where, doc)
    items = (doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(doc, list) else ())
    for k, v in items:
        bad = _non_finite(v, f"{where}[{k}]" if isinstance(k, int) else f"{where}.{k}" if where else k)
        if bad is not None:
            return bad
    return None


def _pair(table: dict, key: str, default) -> tuple[float, float]:
    return tuple(float(x) for x in table.get(key, default))


def _cells(t: dict) -> dict:
    pitch = float(t["pitch"])
    return {"n_s": int(t["n_s"]), "n_t": int(t["n_t"]), "pitch": pitch,
            "pitch_t": float(t.get("pitch_t", pitch))}


def _optional(t: dict, key: str) -> float | None:
    return float(t[key]) if key in t else None


def _grid(t: dict) -> Grid:
    h = float(t["h"])
    return Grid.centred(int(t["n_u"]), int(t["n_v"]), h, _pair(t, "centre", (0.0, 0.0)),
                        h_v=float(t.get("h_v", h)))


def _filter(t: dict, folder: Path) -> dict:
    if "file" in t:
        return {"file": str(folder / t["file"])}
    return {"basis": t["basis"], "dual_kind": t["dual_kind"], "tolerance": float(t.get("tolerance", 1e-4)),
            "regularization": float(t.get("regularization", 0.0)), "split": bool(t.get("split", True))}


def _sensor(t: dict) -> dict:
    out = _cells(t)
    out["offset"] = _pair(t, "offset", (0.0, 0.0))
    for key in ("scale", "black_level", "saturation"):
        out[key] = _optional(t, key)
    out["angular_exponent"] = float(t.get("angular_exponent", 0.0))
    out["shot_noise_gain"] = float(t.get("shot_noise_gain", 0.0))
    return out


def _camera(t: dict, source: str) -> dict:
    out = {"radiance_gain": float(t.get("radiance_gain", 1.0)),
           "shot_noise_gain": float(t.get("shot_noise_gain", 0.0)),
           "response_method": t.get("response_method"), "response": None}
    if "response" in t:
        r = t["response"]
        out["response"] = {"bit_depth": int(r["bit_depth"]), "curve": r.get("curve", "linear"),
                           "gamma": float(r.get("gamma", 2.2)), "full_well": float(r.get("full_well", 1.0)),
                           "black_level": float(r.get("black_level", 0.0))}
        try:                 # the datasheet curve's own checks, on the curve as a whole
            SensorResponse(**out["response"])
        except ConfigError as e:
            raise ConfigError(f"{source}: camera.response: {e}") from None
    return out


def _screen(t: dict) -> dict:
    out = _cells(t)
    out["albedo"] = float(t["albedo"])
    out["centre"] = _pair(t, "centre", (0.0, 0.0))
    out["half_size"] = _pair(t, "half_size", (0.75 * out["n_s"] * out["pitch"], 0.75 * out["n_t"] * out["pitch_t"]))
    return out


def _targets(t: dict, folder: Path) -> dict:
    out = {k: str(folder / t[k]) for k in ("charuco", "registration") if k in t}
    if "flat_radiance" in t:
        out["flat_radiance"] = float(t["flat_radiance"])
    return out


def _photometry(t: dict | None, screen: dict | None) -> dict | None:
    if t is None:
        return None
    if "luminous_flux" in t:
        return {"luminous_flux": float(t["luminous_flux"])}
    return {"screen_luminance": float(t["screen_luminance"]), "point": _pair(t, "point", None),
            "albedo": float(screen["albedo"])}


def read_rig(path) -> Rig:
    """Parse and check ``rig.toml`` (see the module docstring): the parsed TOML is validated
    against ``rig.schema.json`` first (one-line :class:`ConfigError` naming the file and the key
    path, e.g. ``rig.toml: sensor.pitch: -1 is not > 0``), then the Rig is built from it with
    the schema's defaults; integers may be written ``5`` or ``5.0`` (the schema's integers)."""
    path = Path(path)
    doc = io.read_toml(path, "rig")
    bad = _non_finite(doc)
    if bad is not None:
        raise ConfigError(f"{path}: {bad[0]}: expected a finite number, got {bad[1]!r}")
    validate(doc, RIG_SCHEMA, path, error=ConfigError)
    setup, folder = doc["setup"], path.parent
    channels = tuple(doc.get("channels", ("R", "G", "B")))
    grid = _grid(doc["grid"])
    filt = _filter(doc["filter"], folder)
    if setup == "A":
        return Rig(path, setup, channels, float(doc["z_s"]), float(doc["d"]), grid, filt,
                   _sensor(doc["sensor"]), None, None, {}, _photometry(doc.get("photometry"), None))
    screen = _screen(doc["screen"])
    return Rig(path, setup, channels, float(doc["z_s"]), float(doc["d"]), grid, filt, None,
               _camera(doc.get("camera", {}), str(path)), screen,
               _targets(doc.get("targets", {}), folder), _photometry(doc.get("photometry"), screen))


# --------------------------------------------------------------------------------------
# captures.csv
# --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Capture:
    """One row of ``captures.csv``: ``row`` is its line number in the file (the header is
    line 1); ``path`` the file resolved against the table's folder; exposure [s] and gain
    (ISO) None where the table leaves them blank."""

    row: int
    file: str
    path: Path
    role: str
    index: tuple[int, int] | None
    sign: str | None
    exposure: float | None
    gain: float | None


def _cell_number(where: str, key: str, text: str, *, integer=False) -> float | int | None:
    text = text.strip()
    if not text:
        return None
    try:
        v = int(text) if integer else float(text)
    except ValueError:
        raise ConfigError(f"{where}: {key}: expected {'an integer' if integer else 'a number'}, "
                          f"got {text!r}") from None
    if not np.isfinite(v) or v < 0 or (not integer and v == 0):
        raise ConfigError(f"{where}: {key}: expected a {'non-negative' if integer else 'positive'} "
                          f"finite value, got {text!r}")
    return v


def _capture(where: str, row: int, rec: dict, folder: Path) -> Capture:
    file = (rec.get("file") or "").strip()
    if not file:
        raise ConfigError(f"{where}: file: empty")
    role = (rec.get("role") or "").strip()
    if role not in ROLES:
        raise ConfigError(f"{where}: role: expected one of {', '.join(ROLES)}, got {role!r}")
    i = _cell_number(where, "i", rec.get("i") or "", integer=True)
    j = _cell_number(where, "j", rec.get("j") or "", integer=True)
    sign = (rec.get("sign") or "").strip() or None
    if role == "position":
        if i is None or j is None:
            raise ConfigError(f"{where}: a position row needs i and j")
        if sign not in SIGNS:
            raise ConfigError(f"{where}: sign: expected one of {', '.join(SIGNS)}, got {sign!r}")
        index = (int(i), int(j))
    else:
        if i is not None or j is not None or sign is not None:
            raise ConfigError(f"{where}: i, j and sign are for position rows, not {role!r}")
        index = None
    exposure = _cell_number(where, "exposure", rec.get("exposure") or "")
    gain = _cell_number(where, "gain", rec.get("gain") or "")
    return Capture(row, file, folder / file, role, index, sign, exposure, gain)


def read_captures(path) -> list[Capture]:
    """Parse ``captures.csv`` (see the module docstring); rows in file order."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: captures table not found")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a UTF-8 text file") from None
    reader = csv.DictReader(_stdio.StringIO(text))
    header = [h.strip() for h in (reader.fieldnames or [])]
    missing = [c for c in ("file", "role") if c not in header]
    if missing:
        raise ConfigError(f"{path}: header: missing column {missing[0]!r} (columns: {', '.join(CAPTURE_COLUMNS)})")
    unknown = [c for c in header if c not in CAPTURE_COLUMNS]
    if unknown:
        raise ConfigError(f"{path}: header: unknown column {unknown[0]!r} (columns: {', '.join(CAPTURE_COLUMNS)})")
    reader.fieldnames = header
    out = []
    for rec in reader:
        row = reader.line_num
        if None in rec:
            raise ConfigError(f"{path}: line {row}: more cells than columns")
        if not any((v or "").strip() for v in rec.values()):
            continue
        out.append(_capture(f"{path}: line {row}", row, rec, path.parent))
    if not out:
        raise ConfigError(f"{path}: no captures listed")
    return out


def _cell(v) -> str:
    if v is None:
        return ""
    return repr(float(v)) if isinstance(v, float) else str(v)


def write_captures(path, rows) -> None:
    """Write ``captures.csv`` atomically from dicts with the keys of ``CAPTURE_COLUMNS``
    (missing ones blank); floats keep every digit (repr)."""
    buf = _stdio.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CAPTURE_COLUMNS)
    for r in rows:
        unknown = sorted(set(r) - set(CAPTURE_COLUMNS))
        if unknown:
            raise ConfigError(f"{path}: capture column {unknown[0]!r} is not one of {', '.join(CAPTURE_COLUMNS)}")
        w.writerow([_cell(r.get(c)) for c in CAPTURE_COLUMNS])
    with io.atomic_path(path) as tmp:
        Path(tmp).write_text(buf.getvalue(), encoding="utf-8")
