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

``captures.csv`` lists the files, one row each, with the columns ``file, role, i, j, sign,
exposure, gain``: role is ``position`` (i, j, sign = positive | negative | signed), ``dark``,
``flat``, ``charuco``, ``registration`` or ``response``; exposure [s] and gain (ISO) may be left
blank when the file's own metadata carries them. Several rows of one position with different
exposures are LDR exposure brackets. File names are relative to the table's folder.

Both files are read strictly: an unknown key, a missing one, a value out of range or a row
that does not parse is a one-line :class:`~nearfield.errors.ConfigError` naming the file, the
key or row and the value.
"""
from __future__ import annotations

import csv
import io as _stdio
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import io
from .basis import basis_names
from .camera import CURVES, SensorResponse
from .dual import DUAL_KINDS
from .errors import ConfigError
from .geometry import Grid
from .schema import Reader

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
    a ``filters.json``, ``file`` (its resolved path) and that file's scales."""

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

    @property
    def folder(self) -> Path:
        return self.path.parent

    @property
    def z_m(self) -> float:
        return self.z_s + self.d


def _filter(r: Reader, folder: Path) -> dict:
    if r.has("file"):
        out = {"file": str(folder / r.string("file"))}
        r.done()
        return out
    out = {"basis": r.string("basis", choices=basis_names()),
           "dual_kind": r.string("dual_kind", choices=DUAL_KINDS),
           "tolerance": r.number("tolerance", 1e-4, positive=True),
           "regularization": r.number("regularization", 0.0, minimum=0.0),
           "split": r.boolean("split", True)}
    r.done()
    return out


def _cells(r: Reader) -> dict:
    n_s, n_t = r.integer("n_s", minimum=1), r.integer("n_t", minimum=1)
    pitch = r.number("pitch", positive=True)
    return {"n_s": n_s, "n_t": n_t, "pitch": pitch, "pitch_t": r.number("pitch_t", pitch, positive=True)}


def _sensor(r: Reader) -> dict:
    out = _cells(r)
    out["offset"] = tuple(r.array("offset", (2,), [0.0, 0.0]).tolist())
    out["scale"] = r.number("scale", None, positive=True) if r.has("scale") else None
    out["black_level"] = r.number("black_level", None, minimum=0.0) if r.has("black_level") else None
    out["saturation"] = r.number("saturation", None, positive=True) if r.has("saturation") else None
    out["angular_exponent"] = r.number("angular_exponent", 0.0, minimum=0.0)
    out["shot_noise_gain"] = r.number("shot_noise_gain", 0.0, minimum=0.0)
    r.done()
    return out


RESPONSE_METHODS = ("debevec", "robertson")


def _camera(r: Reader) -> dict:
    out = {"radiance_gain": r.number("radiance_gain", 1.0, positive=True),
           "shot_noise_gain": r.number("shot_noise_gain", 0.0, minimum=0.0),
           "response_method": (r.string("response_method", choices=RESPONSE_METHODS)
                               if r.has("response_method") else None),
           "response": None}
    resp = r.sub("response", None)
    if resp is not None:
        out["response"] = {"bit_depth": resp.integer("bit_depth", minimum=1),
                           "curve": resp.string("curve", "linear", choices=CURVES),
                           "gamma": resp.number("gamma", 2.2, positive=True),
                           "full_well": resp.number("full_well", 1.0, positive=True),
                           "black_level": resp.number("black_level", 0.0, minimum=0.0)}
        resp.done()
        try:                 # the datasheet curve's own checks (bit depth 8 or 16, black level < 1, …)
            SensorResponse(**out["response"])
        except ConfigError as e:
            resp.fail(None, str(e))
    r.done()
    return out


def _screen(r: Reader) -> dict:
    out = _cells(r)
    out["albedo"] = r.number("albedo", positive=True, maximum=1.0)
    out["centre"] = tuple(r.array("centre", (2,), [0.0, 0.0]).tolist())
    default_half = (0.75 * out["n_s"] * out["pitch"], 0.75 * out["n_t"] * out["pitch_t"])
    out["half_size"] = tuple(r.array("half_size", (2,), list(default_half)).tolist())
    r.done()
    return out


def _targets(r: Reader, folder: Path) -> dict:
    out = {k: str(folder / r.string(k)) for k in ("charuco", "registration") if r.has(k)}
    if r.has("flat_radiance"):
        out["flat_radiance"] = r.number("flat_radiance", positive=True)
    r.done()
    return out


def read_rig(path) -> Rig:
    """Parse and check ``rig.toml`` (see the module docstring)."""
    path = Path(path)
    r = Reader(io.read_toml(path, "rig"), str(path), error=ConfigError)
    if r.string("format", RIG_FORMAT) != RIG_FORMAT:
        r.fail("format", f"expected {RIG_FORMAT!r}")
    if r.integer("version", RIG_VERSION) != RIG_VERSION:
        r.fail("version", f"unsupported version (this nearfield reads {RIG_VERSION})")
    setup = r.string("setup", choices=("A", "B"))
    channels = tuple(r.list("channels", ["R", "G", "B"]))
    if channels not in (("R", "G", "B"), ("Y",)):
        r.fail("channels", f'expected ["R", "G", "B"] or ["Y"], got {list(channels)!r}')
    z_s, d = r.number("z_s", minimum=0.0), r.number("d", positive=True)
    grid = read_grid(r.sub("grid"))
    filt = _filter(r.sub("filter"), path.parent)
    own = {"A": ("sensor",), "B": ("camera", "screen", "targets")}[setup]
    for key in ("sensor", "camera", "screen", "targets"):
        if key not in own and r.has(key):
            r.fail(key, f"a setup-{setup} rig has no [{key}] (setup {'B' if setup == 'A' else 'A'} has)")
    sensor = _sensor(r.sub("sensor")) if setup == "A" else None
    camera = _camera(r.sub("camera", {})) if setup == "B" else None
    screen = _screen(r.sub("screen")) if setup == "B" else None
    targets = _targets(r.sub("targets", {}), path.parent) if setup == "B" else {}
    r.done()
    return Rig(path, setup, channels, z_s, d, grid, filt, sensor, camera, screen, targets)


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
