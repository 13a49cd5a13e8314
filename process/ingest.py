"""``nearfield dataset init``: a rig file and a captures table become a dataset folder.

What a person has after a session at the rig — ``rig.toml`` (what was measured) and
``captures.csv`` (which file was shot for what, see :mod:`nearfield.rig`) — is checked as a
whole before anything is written, then the photographs are copied into a new dataset folder
(``images/`` for the filter positions, ``calibration/`` for the rest) with the
``dataset.json`` that :func:`nearfield.process.process_dataset` reads, and the rig file and
captures table beside it. The folder appears complete or not at all.

What is read from the files themselves (through :func:`nearfield.io.camera_metadata`):

* the exposure time, where the table leaves it blank; where both give one they must agree
  within ``EXPOSURE_RTOL`` (the table is a person's copy of what the camera recorded);
* the ISO/gain likewise, where both exist;
* the bit depth and the saturation level of integer files: a setup-A sensor declares how
  counts become J/m² (``[sensor] scale``) — integer pixels are never taken as radiometric
  values — and its saturation defaults to the file's white level, so clipped pixels are
  counted even when nobody declares them; a setup-B camera's ``[camera.response] bit_depth``
  must be the files' own.
"""
from __future__ import annotations

import math
import shutil
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nearfield import io
from nearfield.dataset import load_dataset, write_manifest
from nearfield.dual import make_duals
from nearfield.errors import ConfigError, FormatError
from nearfield.filters import split_scales
from nearfield.filterset import load_filter_set
from nearfield.geometry import PixelMapping, TwoPlaneGeometry
from nearfield.rig import SETUP_ROLES, SIGNS, Capture, Rig, read_captures, read_rig

__all__ = ["init_dataset", "InitResult", "EXPOSURE_RTOL"]

#: Largest relative difference between a table's exposure (or gain) and the file's own before
#: the two are called a disagreement: EXIF stores exposure times as rationals and cameras round
#: them to their nominal steps (1/250 s), so a person copying them makes ~1e-4 differences at
#: most; a wrong row differs by a stop (a factor 2) or more.
EXPOSURE_RTOL = 1e-3


@dataclass(frozen=True)
class InitResult:
    folder: Path
    images: int
    calibration_files: int
    manifest: dict


@dataclass(frozen=True)
class _Shot:
    capture: Capture
    dest: str            # path inside the dataset folder
    exposure: float | None
    dtype: np.dtype
    shape: tuple
    white_level: float | None
    black_level: float


def _where(c: Capture, captures: Path) -> str:
    return f"{captures}: line {c.row} ({c.file})"


def _agree(where: str, what: str, table, meta) -> float | None:
    if table is None:
        return meta
    if meta is not None and abs(table - meta) > EXPOSURE_RTOL * max(abs(table), abs(meta)):
        raise ConfigError(f"{where}: {what} {table:g} in the table but {meta:g} in the file's metadata")
    return table


def _inspect(c: Capture, captures: Path, dest: str) -> _Shot:
    where = _where(c, captures)
    if not c.path.is_file():
        raise ConfigError(f"{where}: file not found: {c.path}")
    img, meta = io.read_camera_image(c.path)
    exposure = _agree(where, "exposure", c.exposure, meta.exposure_s)
    _agree(where, "gain (ISO)", c.gain, meta.iso)
    return _Shot(c, dest, exposure, img.dtype, img.shape, meta.white_level, meta.black_level)


def _destinations(caps: list[Capture], captures: Path) -> list[str]:
    """images/NAME for positions and response brackets, calibration/NAME for the rest;
    two captures with one file name would overwrite each other and are refused."""
    seen = {}
    out = []
    for c in caps:
        dest = f"{'images' if c.role in ('position', 'response') else 'calibration'}/{c.path.name}"
        if dest in seen:
            raise ConfigError(f"{_where(c, captures)}: the file name {c.path.name!r} is also used on line "
                              f"{seen[dest]}; give the photographs distinct names")
        seen[dest] = c.row
        out.append(dest)
    return out


def _filter_block(rig: Rig) -> dict:
    """basis, dual_kind, tolerance, split and the (n_u, n_v, 2) max⁺/max⁻ scales of the split
    filters, from the rig's [filter] table or the filters.json it names."""
    g = rig.grid
    f = dict(rig.filter)
    if "file" in f:
        doc = load_filter_set(f["file"])
        where = f["file"]
        if tuple(doc.get("grid", ())) != (g.n_u, g.n_v):
            raise ConfigError(f"{rig.path}: filter.file: {where} was made for a {doc.get('grid')} grid, "
                              f"the rig's [grid] is {g.n_u}×{g.n_v}")
        spacing = float(doc.get("spacing_m", math.nan))
        if not math.isclose(spacing, g.h_u, rel_tol=1e-9) or not math.isclose(spacing, g.h_v, rel_tol=1e-9):
            raise ConfigError(f"{rig.path}: filter.file: {where} was made for h = {spacing:g} m, "
                              f"the rig's [grid] has h = {g.h_u:g} × {g.h_v:g} m")
        f = {"basis": doc["basis"], "dual_kind": doc["dual_kind"],
             "tolerance": doc.get("tolerance") or 1e-4, "regularization": doc.get("regularization", 0.0),
             "split": True}
    du, dv = make_duals(f["basis"], f["dual_kind"], g.n_u, g.n_v, f["tolerance"], f["regularization"])
    scales = split_scales(du, dv, g.n_u, g.n_v)
    if not f["split"] and np.any(scales[..., 1] > 0):
        raise ConfigError(f"{rig.path}: filter.split = false, but the {f['basis']} {f['dual_kind']} dual has "
                          "negative lobes: a printed slide cannot hold them; shoot split filters")
    return {"basis": f["basis"], "dual_kind": f["dual_kind"], "tolerance": f["tolerance"],
            "split": f["split"], "scales": scales.tolist()}


def _check_roles(rig: Rig, caps: list[Capture], captures: Path) -> None:
    allowed = SETUP_ROLES[rig.setup]
    signs = ("positive", "negative") if rig.filter.get("split", True) else ("signed",)
    g = rig.grid
    for c in caps:
        if c.role not in allowed:
            raise ConfigError(f"{_where(c, captures)}: role {c.role!r} is not part of a setup-{rig.setup} "
                              f"acquisition (roles: {', '.join(allowed)})")
        if c.role == "position":
            i, j = c.index
            if not (0 <= i < g.n_u and 0 <= j < g.n_v):
                raise ConfigError(f"{_where(c, captures)}: position ({i}, {j}) is outside the rig's "
                                  f"{g.n_u}×{g.n_v} grid")
            if c.sign not in signs:
                raise ConfigError(f"{_where(c, captures)}: sign {c.sign!r}, but the rig's filters are "
                                  f"{' and '.join(signs)}")
    have = {(c.index, c.sign) for c in caps if c.role == "position"}
    for j in range(g.n_v):
        for i in range(g.n_u):
            for s in signs:
                if ((i, j), s) not in have:
                    raise ConfigError(f"{captures}: no capture of position ({i}, {j}) {s}: every position "
                                      f"of the {g.n_u}×{g.n_v} grid needs {' and '.join(signs)}")


def _need_exposure(shot: _Shot, captures: Path) -> float:
    if shot.exposure is None:
        raise ConfigError(f"{_where(shot.capture, captures)}: no exposure: the file carries none in its "
                          "metadata; give it in the table's exposure column [s]")
    return shot.exposure


def _positions(shots: list[_Shot], captures: Path) -> list[dict]:
    """One image entry per (position, sign): one file, or LDR brackets sorted by exposure."""
    groups = defaultdict(list)
    for s in shots:
        if s.capture.role == "position":
            groups[(s.capture.index[1], s.capture.index[0], s.capture.sign)].append(s)
    out = []
    # in the order the simulator and the guide step the filter: j, then i, then the sign
    rank = {s: n for n, s in enumerate(SIGNS)}
    for (j, i, sign), group in sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][1], rank[kv[0][2]])):
        exps = [_need_exposure(s, captures) for s in group]
        if len(group) == 1:
            out.append({"index": [i, j], "sign": sign, "file": group[0].dest, "exposure": exps[0]})
            continue
        if len(set(exps)) != len(exps):
            raise ConfigError(f"{_where(group[1].capture, captures)}: position ({i}, {j}) {sign} has two "
                              f"captures at exposure {exps[1]:g} s; brackets need distinct exposures")
        order = np.argsort(exps, kind="stable")
        out.append({"index": [i, j], "sign": sign, "brackets": [
            {"file": group[k].dest, "exposure": exps[k]} for k in order]})
    return out


def _sensor_block(rig: Rig, shots: list[_Shot], captures: Path) -> dict:
    s = rig.sensor
    first = next(x for x in shots if x.capture.role == "position")
    integer = first.dtype.kind in "ui"
    for x in shots:
        if (x.dtype.kind in "ui") != integer:
            raise ConfigError(f"{_where(x.capture, captures)}: {x.dtype} pixels, but {first.capture.file} "
                              f"holds {first.dtype}: one sensor writes one kind of file")
    if integer and s["scale"] is None:
        raise ConfigError(f"{rig.path}: sensor.scale: the photographs hold integer counts ({first.dtype}, "
                          f"{first.capture.file}); give J/m² per count (and black_level), integer pixels are "
                          "never taken as radiometric values")
    if not integer and s["scale"] is not None:
        raise ConfigError(f"{rig.path}: sensor.scale is for integer counts, but {first.capture.file} holds "
                          f"{first.dtype} values (J/m² already)")
    saturation = s["saturation"]
    if saturation is None and integer and first.white_level is not None:
        saturation = float(first.white_level)
    black = s["black_level"]
    if black is None:
        black = float(first.black_level) if integer else None
    return {"pixels": [s["n_s"], s["n_t"]], "pitch": [s["pitch"], s["pitch_t"]],
            "units": "counts × scale = J/m^2 (irradiance × exposure)" if integer else
            "J/m^2 (irradiance × exposure)",
            "scale": s["scale"], "black_level": black,
            "saturation": saturation, "angular_exponent": s["angular_exponent"],
            "shot_noise_gain": s["shot_noise_gain"]}


def _manifest_a(rig: Rig, shots: list[_Shot], captures: Path) -> dict:
    s = rig.sensor
    px = PixelMapping.moving(rig.grid, s["n_s"], s["n_t"], s["pitch"], s["pitch_t"], offset=s["offset"])
    geo = TwoPlaneGeometry(rig.z_s, rig.d, rig.grid, px)
    for x in shots:
        if x.shape[:2] != (s["n_t"], s["n_s"]):
            raise ConfigError(f"{_where(x.capture, captures)}: {x.shape[1]}×{x.shape[0]} pixels, but the "
                              f"rig's [sensor] has n_s × n_t = {s['n_s']}×{s['n_t']}")
    images = _positions(shots, captures)
    for e in images:
        if "brackets" in e:
            i, j = e["index"]
            raise ConfigError(f"{captures}: position ({i}, {j}) {e['sign']} has {len(e['brackets'])} rows: "
                              "a setup-A sensor records one exposure per image (list one row each)")
        e["pixel_to_m"] = px.affine(*e["index"])
    m = {"setup": "A", "channels": list(rig.channels), "geometry": geo.to_dict(), "filter": _filter_block(rig),
         "images": images, "sensor": _sensor_block(rig, shots, captures)}
    darks = [{"file": x.dest, "exposure": _need_exposure(x, captures)} for x in shots if x.capture.role == "dark"]
    if darks:
        m["calibration"] = {"dark": darks}
    return m


def _read_target(rig: Rig, key: str, fmt: str) -> dict:
    path = rig.targets.get(key)
    if path is None:
        raise ConfigError(f"{rig.path}: targets.{key}: the {key} captures need the target description "
                          f"that `nearfield targets` wrote ({key}.json)")
    doc = io.read_json(path)
    if doc.get("format") != fmt:
        raise ConfigError(f"{path}: format: expected {fmt!r}, got {doc.get('format')!r}")
    return doc


def _calibration_b(rig: Rig, shots: list[_Shot], captures: Path) -> dict:
    by_role = defaultdict(list)
    for x in shots:
        by_role[x.capture.role].append(x)
    reg = by_role.get("registration", [])
    if len(reg) != 1:
        raise ConfigError(f"{captures}: setup B needs exactly one registration photo of the screen's markers, "
                          f"the table lists {len(reg)}")
    markers = _read_target(rig, "registration", "nearfield-registration-markers")
    if not math.isclose(float(markers["plane_z"]), rig.z_m, rel_tol=1e-9, abs_tol=1e-12):
        raise ConfigError(f"{rig.targets['registration']}: plane_z {markers['plane_z']!r} m, but the rig's "
                          f"screen is at z_s + d = {rig.z_m:g} m")
    cal = {"registration": {"file": reg[0].dest, "plane_z": rig.z_m, "dictionary": markers["dictionary"],
                            "markers": markers["markers"]}}
    if by_role.get("dark"):
        cal["dark"] = [{"file": x.dest, "exposure": _need_exposure(x, captures)} for x in by_role["dark"]]
    flats = by_role.get("flat", [])
    if len(flats) > 1:
        raise ConfigError(f"{_where(flats[1].capture, captures)}: a second flat-field photo; the table may "
                          "list one")
    if flats:
        if "flat_radiance" not in rig.targets:
            raise ConfigError(f"{rig.path}: targets.flat_radiance: the flat-field photo needs the radiance of "
                              "the flat target [W m⁻² sr⁻¹]")
        cal["flat"] = {"file": flats[0].dest, "exposure": _need_exposure(flats[0], captures),
                       "radiance": rig.targets["flat_radiance"]}
    if by_role.get("charuco"):
        board = _read_target(rig, "charuco", "nearfield-charuco-board")
        cal["charuco"] = {"files": [x.dest for x in by_role["charuco"]], "board": board["board"]}
    if by_role.get("response"):
        method = rig.camera["response_method"]
        if method is None:
            raise ConfigError(f"{rig.path}: camera.response_method: the table lists response brackets; say "
                              "how to calibrate them (debevec or robertson)")
        cal["response"] = {"method": method, "brackets": [
            {"file": x.dest, "exposure": _need_exposure(x, captures)} for x in by_role["response"]]}
    elif rig.camera["response_method"] is not None:
        raise ConfigError(f"{rig.path}: camera.response_method is set, but the table lists no response brackets")
    return cal


def _camera_block(rig: Rig, shots: list[_Shot], captures: Path) -> dict:
    c = rig.camera
    first = next(x for x in shots if x.capture.role == "position")
    h, w = first.shape[:2]
    for x in shots:
        if x.shape[:2] != (h, w):
            raise ConfigError(f"{_where(x.capture, captures)}: {x.shape[1]}×{x.shape[0]} pixels, but "
                              f"{first.capture.file} has {w}×{h}: one camera, one image size")
    resp = c["response"]
    if resp is not None:
        for x in shots:
            if x.dtype.kind in "ui" and x.dtype.itemsize * 8 != resp["bit_depth"]:
                raise ConfigError(f"{_where(x.capture, captures)}: {x.dtype.itemsize * 8}-bit file, but "
                                  f"camera.response.bit_depth is {resp['bit_depth']}")
    elif any(x.dtype.kind in "ui" for x in shots if x.capture.role == "position") and not any(
            x.capture.role == "response" for x in shots):
        raise ConfigError(f"{rig.path}: camera.response: the photographs hold camera codes ({first.dtype}); "
                          "give the datasheet curve ([camera.response]) or shoot response brackets")
    kind = "float" if first.dtype.kind == "f" else f"{first.dtype.itemsize * 8}-bit"
    block = {"width": w, "height": h, "format": f"{kind} {first.capture.path.suffix.lstrip('.').upper()}",
             "radiance_gain": c["radiance_gain"], "shot_noise_gain": c["shot_noise_gain"]}
    if resp is not None:
        block["response"] = dict(resp)
    return block


def _manifest_b(rig: Rig, shots: list[_Shot], captures: Path) -> dict:
    sc = rig.screen
    px = PixelMapping.fixed(rig.grid, sc["n_s"], sc["n_t"], sc["pitch"], sc["pitch_t"], centre=sc["centre"])
    geo = TwoPlaneGeometry(rig.z_s, rig.d, rig.grid, px)
    images = _positions(shots, captures)
    return {"setup": "B", "channels": list(rig.channels), "geometry": geo.to_dict(), "filter": _filter_block(rig),
            "images": images, "calibration": _calibration_b(rig, shots, captures),
            "camera": _camera_block(rig, shots, captures),
            "screen": {"albedo": sc["albedo"], "plane_z": rig.z_m, "half_size": list(sc["half_size"])}}


def _copy(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(src, dst)


def init_dataset(rig_path, captures_path, out_dir) -> InitResult:
    """Check ``rig_path`` and ``captures_path`` against each other and the files they name,
    then write the dataset folder ``out_dir`` (which must not exist or be empty). Raises
    ConfigError (one line naming the file, line or key) before writing anything."""
    out = Path(out_dir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ConfigError(f"{out}: output folder exists and is not empty; choose another -o")
    captures = Path(captures_path)
    rig = read_rig(rig_path)
    caps = read_captures(captures)
    _check_roles(rig, caps, captures)
    dests = _destinations(caps, captures)
    shots = [_inspect(c, captures, d) for c, d in zip(caps, dests)]
    manifest = (_manifest_a if rig.setup == "A" else _manifest_b)(rig, shots, captures)
    io.dumps(manifest)               # every value serialisable before the folder is made
    with io.atomic_dir(out) as tmp:
        for x in shots:
            _copy(x.capture.path, tmp / x.dest)
        _copy(rig.path, tmp / "rig.toml")
        _copy(captures, tmp / "captures.csv")
        write_manifest(tmp, manifest)
        try:
            load_dataset(tmp)
        except FormatError as e:     # our own manifest refused: name the inputs, not the temporary
            raise ConfigError(f"{rig.path}: the dataset it describes is not valid: "
                              f"{str(e).replace(str(tmp), str(out))}") from None
    n_img = sum(1 for x in shots if x.capture.role == "position")
    return InitResult(out, n_img, len(shots) - n_img, manifest)
