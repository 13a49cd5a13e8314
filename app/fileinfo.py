"""``nearfield info`` for the lighting world's files: IES / EULUMDAT photometry and ray files.

* :func:`describe_photometry` (``.ies``, ``.ldt``): format version, luminous flux ∫ I dω of
  the file's interpolant [lm] beside its rated lamp lumens, peak intensity [cd] and its type C
  direction, the angle grid, the symmetry and the luminous opening.
* :func:`describe_rays` (TM-25 ``.tm25ray`` and the text ray formats): ray count, file size and
  bytes per ray, radiant / luminous flux Σ over the rays beside the header's totals, the box
  of the start points [mm], the spread of the directions (share emitted into z > 0, the
  half-angle holding 50 % / 90 % of the flux about +z), the wavelength range.

* :func:`describe_model_light` (lines of ``info MODEL``): the model's luminous flux and the
  conversion or photometric calibration it is given by (the ``[photometry]`` table of the rig
  file of its dataset, as ``export`` uses it); for a model acquired from a ray file, the ray
  file's size against the model's (the compression ratio) and the model's error against the
  binned rays on every truth plane of the dataset, beside the rays' own noise.

The file readers are the ones the rest of the product uses
(:func:`nearfield.acquire.ies.read_photometric_file`, :func:`nearfield.tm25.read_ray_file`),
so a file ``info`` accepts is one the goniometric and ray-file sources accept; the
errors against the ray set are :func:`nearfield.process.evaluate.evaluate_plane`'s, as
``nearfield evaluate --truth`` prints them.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from nearfield import io
from nearfield.acquire.ies import PHOTOMETRIC_READERS, read_photometric_file
from nearfield.errors import ConfigError, FormatError, NearfieldError
from nearfield.photometry import luminous_calibration, luminous_weights
from nearfield.process.evaluate import evaluate_plane
from nearfield.tm25 import MAGIC, read_ray_file

from .cli_export import model_context

__all__ = ["PHOTOMETRY_SUFFIXES", "RAY_SUFFIXES", "describe_photometry", "describe_rays", "photometry_info",
           "ray_info",
           "flux_half_angles", "is_ray_file", "describe_model_light"]

PHOTOMETRY_SUFFIXES = tuple(PHOTOMETRIC_READERS)
#: suffixes ``info`` reads as ray files (binary TM-25 is also recognised by its magic)
RAY_SUFFIXES = (".tm25ray", ".ray", ".txt", ".dat")


def is_ray_file(path: Path) -> bool:
    """A file with a ray-file suffix (:data:`RAY_SUFFIXES`) or the TM-25 magic, whatever its name."""
    path = Path(path)
    if not path.is_file():
        return False
    if path.suffix.lower() in RAY_SUFFIXES:
        return True
    with open(path, "rb") as f:
        return f.read(len(MAGIC)) == MAGIC


def _angles(a: np.ndarray) -> str:
    steps = np.unique(np.round(np.diff(a), 6)) if a.size > 1 else np.array([])
    step = f"by {steps[0]:g}°" if steps.size == 1 else ("irregular steps" if steps.size else "one angle")
    return f"{a.size} from {a[0]:g}° to {a[-1]:g}°, {step}"


def describe_photometry(path: Path) -> str:
    """Summary of an IES LM-63 or EULUMDAT file (see the module docstring)."""
    return photometry_info(path)[0]


def photometry_info(path: Path) -> tuple[str, dict]:
    """(:func:`describe_photometry`'s text, its figures: ``version``, ``flux_lm``,
    ``rated_lumens`` (None for absolute photometry), ``peak_cd`` with ``peak_gamma_deg`` /
    ``peak_c_deg``, ``gamma_angles`` / ``c_angles`` (counts), ``symmetry``,
    ``opening_m`` (width, length, height) and the shown ``keywords``)."""
    p = read_photometric_file(path)
    cd = np.asarray(p.candela, dtype=np.float64)
    ih, iv = np.unravel_index(int(np.argmax(cd)), cd.shape)
    rated = p.rated_lumens
    flux = p.flux()
    rated_txt = ("absolute photometry (no rated lamp lumens)" if rated is None else
                 f"rated lamp lumens {rated:.6g} lm (file flux / rated = {flux / rated:.4g})"
                 if rated > 0 else "rated lamp lumens 0")
    w, length, h = p.dims
    figures = {"version": p.version, "flux_lm": flux, "rated_lumens": rated, "peak_cd": float(cd.max()),
               "peak_gamma_deg": float(p.vertical_angles[iv]), "peak_c_deg": float(p.horizontal_angles[ih]),
               "gamma_angles": len(p.vertical_angles), "c_angles": len(p.horizontal_angles),
               "symmetry": p.symmetry, "opening_m": [w, length, h],
               "keywords": {k: " ".join(str(p.keywords[k]).split()) for k in SHOWN_KEYWORDS if p.keywords.get(k)}}
    return "\n".join([
        f"photometry        {path} ({p.version})",
        f"flux              {flux:.6g} lm (∫ I dω of the file's bilinear interpolant); {rated_txt}",
        f"peak intensity    {cd.max():.6g} cd at γ = {p.vertical_angles[iv]:g}°, "
        f"C = {p.horizontal_angles[ih]:g}°",
        f"γ angles          {_angles(np.asarray(p.vertical_angles))}",
        f"C angles          {_angles(np.asarray(p.horizontal_angles))}",
        f"symmetry          {p.symmetry}",
        f"luminous opening  {w * 1e3:g} × {length * 1e3:g} × {h * 1e3:g} mm (width × length × height)",
        *_keyword_lines(p.keywords),
    ]), figures


#: keywords shown by :func:`describe_photometry`, in this order (an LDT's report line is TEST)
SHOWN_KEYWORDS = ("TEST", "TESTLAB", "MANUFAC", "LUMCAT", "LUMINAIRE", "LAMP", "FILEGENINFO",
                  "_CLIPPEDFRACTION", "_SYMMETRY", "_LUMINOUSCONVERSION", "_CALIBRATION")


def _keyword_lines(keywords: dict) -> list[str]:
    out = []
    for key in SHOWN_KEYWORDS:
        value = " ".join(str(keywords.get(key, "")).split())
        if value:
            out.append(f"{'[' + key + ']':<17s} {value}")
    return out


def flux_half_angles(directions: np.ndarray, flux: np.ndarray,
                     shares=(0.5, 0.9)) -> list[float]:
    """Half-angles [deg] about +z of the cones holding the given shares of the total flux
    (the flux-weighted quantiles of the polar angle); NaN where the total is not positive."""
    theta = np.degrees(np.arccos(np.clip(directions[:, 2], -1.0, 1.0)))
    order = np.argsort(theta, kind="stable")
    cum = np.cumsum(flux[order], dtype=np.float64)
    total = cum[-1] if cum.size else 0.0
    if not total > 0:
        return [math.nan for _ in shares]
    idx = [min(int(np.searchsorted(cum, s * total)), cum.size - 1) for s in shares]
    return [float(theta[order][i]) for i in idx]


def _flux_line(rays, unit: str, column, header_key: str) -> str | None:
    if column is None:
        return None
    total = float(np.sum(column, dtype=np.float64))
    head = rays.header.get(header_key)
    beside = ""
    if isinstance(head, (int, float)) and math.isfinite(head) and head > 0:
        beside = f" (header {head:.6g} {unit}, Σ/header − 1 = {total / head - 1:+.2e})"
    name = "radiant flux" if unit == "W" else "luminous flux"
    return f"{name:<18s}{total:.6g} {unit} Σ over the rays{beside}"


def describe_rays(path: Path) -> str:
    """Summary of a ray file (see the module docstring)."""
    return ray_info(path)[0]


def ray_info(path: Path) -> tuple[str, dict]:
    """(:func:`describe_rays`'s text, its figures: ``format``, ``rays``, ``bytes``,
    ``radiant_flux_W`` / ``luminous_flux_lm`` (Σ over the rays, None without the column),
    ``start_box_m`` ([[x0, x1], [y0, y1], [z0, z1]]), ``forward_fraction`` (flux share into
    z > 0), ``half_angle_50_deg`` / ``half_angle_90_deg``, ``wavelength_nm`` ([min, max] or None))."""
    rays = read_ray_file(path)
    size = Path(path).stat().st_size
    lo, hi = rays.bounds()
    w = rays.ray_flux
    forward = float(np.sum(w[rays.direction[:, 2] > 0]) / np.sum(w)) if np.sum(w) > 0 else math.nan
    h50, h90 = flux_half_angles(rays.direction, w)
    lines = [
        f"ray file          {path} ({rays.header.get('format', 'ray file')})",
        f"rays              {rays.n:,} ({size:,} bytes, {size / max(rays.n, 1):.1f} bytes per ray)",
        _flux_line(rays, "W", rays.flux, "radiant_flux"),
        _flux_line(rays, "lm", rays.luminous_flux, "luminous_flux"),
        "start points      " + " × ".join(f"[{a * 1e3:.4g}, {b * 1e3:.4g}]" for a, b in zip(lo, hi)) + " mm",
        f"directions        {100 * forward:.2f} % of the flux into z > 0; 50 % within {h50:.3g}°, "
        f"90 % within {h90:.3g}° of +z",
    ]
    if rays.wavelength is not None:
        lines.append(f"wavelength        {rays.wavelength.min():.6g} … {rays.wavelength.max():.6g} nm")
    total = (lambda col: None if col is None else float(np.sum(col, dtype=np.float64)))
    figures = {"format": rays.header.get("format", "ray file"), "rays": rays.n, "bytes": size,
               "radiant_flux_W": total(rays.flux), "luminous_flux_lm": total(rays.luminous_flux),
               "start_box_m": [[float(a), float(b)] for a, b in zip(lo, hi)], "forward_fraction": forward,
               "half_angle_50_deg": h50, "half_angle_90_deg": h90,
               "wavelength_nm": None if rays.wavelength is None else
               [float(rays.wavelength.min()), float(rays.wavelength.max())]}
    return "\n".join(line for line in lines if line is not None), figures


def _luminous_line(path: Path, model, ctx: dict) -> str:
    try:
        weights, conversion = luminous_weights(model.channels, str(path))
    except (ConfigError, FormatError) as e:
        return f"luminous flux     none: {e}"
    net = float(model.flux() @ weights)
    how = conversion
    if ctx["calibration"] is not None and net > 0:
        try:
            scale, how = luminous_calibration(model, ctx["calibration"], net, str(path))
            net *= scale
        except NearfieldError as e:
            how = f"{conversion}; calibration refused: {e}"
    return f"luminous flux     {net:.6g} lm ({how})"


def _ray_source_lines(path: Path, ds: Path) -> list[str]:
    """Compression and accuracy of a model acquired from a ray file (its dataset's truth
    block names the source and holds the binned rays' planes)."""
    try:
        truth = io.read_json(ds / "dataset.json").get("truth") or {}
    except FormatError:
        return []
    src = truth.get("source") or {}
    if src.get("type") != "ray_file" or not isinstance(src.get("path"), str):
        return []
    rays_file = ds / src["path"]
    lines = []
    if rays_file.is_file():
        ratio = rays_file.stat().st_size / path.stat().st_size
        n = (truth.get("rays") or {}).get("file_rays")
        lines.append(f"ray-file source   {rays_file.name}: {n:,} rays, {rays_file.stat().st_size:,} bytes = "
                     f"{ratio:.3g} × this model file" if isinstance(n, int) else
                     f"ray-file source   {rays_file.name}: {ratio:.3g} × this model file")
    return lines


def describe_model_light(path: Path, model) -> list[str]:
    """Lines of ``info MODEL`` about its light: luminous flux and calibration, and for a
    model of a ray file the compression ratio and the error against the binned rays."""
    ctx = model_context(path, model)
    lines = [_luminous_line(path, model, ctx)]
    ds = ctx["dataset"]
    if ds is None or not (ds / "dataset.json").is_file():
        return lines
    ray_lines = _ray_source_lines(path, ds)
    if not ray_lines:
        return lines
    lines += ray_lines
    for plane in ctx["planes"]:
        try:
            ev = evaluate_plane(model, plane["z"], truth=ds)
        except NearfieldError as e:
            lines.append(f"  vs the rays     z = {plane['z']:g} m: {e}")
            continue
        noise = "" if ev.truth_noise is None else f" (the binned rays' own noise {ev.truth_noise:.3g})"
        lines.append(f"  vs the rays     z = {plane['z']:g} m: relative L2 {ev.rel_l2:.3g}{noise}")
    return lines
