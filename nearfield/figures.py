"""Every picture the product writes for people: tone mapping, the sRGB encoding, 8-bit PNG
previews of float images, the signed diverging colour map, and matplotlib figures with
axes and colour bars (irradiance maps, signed error maps, polar intensity diagrams).

Previews and figures
--------------------
* A **preview** (``NAME.png`` beside ``NAME.exr``) is the EXR's own pixels, tone-mapped, in
  the same row order (row 0 at the top in both files) and upsampled without interpolation
  (each value a k × k block, k the smallest integer giving ≥ :data:`PREVIEW_MIN_SIDE` pixels
  on the short side), so that tev/hdrview show the EXR as the PNG shows it.
* A **figure** (``NAME_plot.png``) has axes in physical units and a colour bar; it shows the
  same picture as the preview (same orientation: row 0 at the top).

Tone mapping (:func:`tonemap`): linear values × 2^exposure [stops], negatives and values
above 1 clipped, IEC 61966-2-1 sRGB OETF (:func:`srgb_oetf`), rounded to 8 bits. The
automatic exposure (:func:`auto_exposure`) maps the 99th percentile of luminance
(Y = 0.2126 R + 0.7152 G + 0.0722 B, the Rec. 709 / linear-sRGB luminance row; a single
channel is its own luminance) to 1.

Signed quantities (errors, measures with negative lobes) use matplotlib's diverging map
:data:`DIVERGING_CMAP` ("coolwarm", Moreland 2009: perceptually uniform on each side, the
same lightness at equal |value|) centred on zero with a symmetric range ±vmax.

matplotlib is imported inside the functions that need it (its import takes ~0.5 s, which
the command-line start-up should not pay) and used through its object API with the Agg
canvas: no pyplot, no global rc changes, nothing left open. Figures are written atomically
(:func:`nearfield.io.atomic_path`).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from . import io
from .errors import ConfigError

__all__ = ["LUMA", "PREVIEW_MIN_SIDE", "DIVERGING_CMAP", "SEQUENTIAL_CMAP", "srgb_oetf", "luminance",
           "auto_exposure", "tonemap", "upsample_nearest", "signed_colormap", "signed_preview",
           "write_preview", "write_signed_preview", "irradiance_figure", "signed_error_figure",
           "polar_intensity_figure", "polar_planes"]

#: luminance row of the linear sRGB (Rec. 709) primaries
LUMA = (0.2126, 0.7152, 0.0722)
#: short side [pixels] a preview is upsampled to at least (nearest neighbour, integer factor)
PREVIEW_MIN_SIDE = 256
#: matplotlib colour map of signed quantities (centred on zero)
DIVERGING_CMAP = "coolwarm"
#: matplotlib colour map of non-negative scalar maps (irradiance)
SEQUENTIAL_CMAP = "inferno"
#: figure resolution [dots per inch]; the figures are 6.4 × 4.8 in (matplotlib's default)
FIGURE_DPI = 100


def srgb_oetf(x) -> np.ndarray:
    """IEC 61966-2-1 encoding of linear values in [0, 1]: 12.92·x up to 0.0031308, else
    1.055·x^(1/2.4) − 0.055."""
    x = np.asarray(x, np.float64)
    return np.where(x > 0.0031308, 1.055 * np.power(np.maximum(x, 0.0031308), 1 / 2.4) - 0.055, 12.92 * x)


def _channels(image) -> np.ndarray:
    """(H, W, C) float64 of an (H, W) or (H, W, C) image; non-finite values → 0."""
    a = np.asarray(image, np.float64)
    if a.ndim == 2:
        a = a[..., None]
    if a.ndim != 3 or a.shape[-1] < 1:
        raise ConfigError(f"expected an (H, W) or (H, W, C) image, got shape {a.shape}")
    return np.nan_to_num(a, nan=0.0, posinf=0.0, neginf=0.0)


def luminance(image) -> np.ndarray:
    """(H, W) luminance-weighted scalar of an image: Y = :data:`LUMA` · (R, G, B) for three
    or more channels (the first three), the channel itself for one, the mean otherwise.
    Non-finite values count as 0. Same unit as the image."""
    a = _channels(image)
    c = a.shape[-1]
    if c >= 3:
        return a[..., :3] @ np.asarray(LUMA)
    return a[..., 0] if c == 1 else a.mean(axis=-1)


def auto_exposure(image, percentile: float = 99.0) -> float:
    """Exposure [stops] that maps the ``percentile`` of luminance (negatives as 0) to 1;
    0 for a black image."""
    lum = np.maximum(luminance(image), 0.0)
    ref = float(np.percentile(lum, percentile)) if lum.size else 0.0
    return -math.log2(ref) if ref > 0 else 0.0


def tonemap(image, exposure: float | None = None, *, percentile: float = 99.0) -> np.ndarray:
    """uint8 sRGB of a linear image: × 2^``exposure`` (stops; None: :func:`auto_exposure`
    at ``percentile``), clipped to [0, 1] (negatives and NaN to 0), OETF, rounded. Three or
    more channels give (H, W, 3) (the first three), one or two give (H, W) grey (the
    luminance). The numpy twin of the GPU viewer's ``display_fs.glsl``."""
    a = _channels(image)
    if exposure is None:
        exposure = auto_exposure(a, percentile)
    if not math.isfinite(float(exposure)):
        raise ConfigError(f"exposure must be a finite number of stops, got {exposure!r}")
    x = a[..., :3] if a.shape[-1] >= 3 else luminance(a)
    x = x * 2.0 ** float(exposure)
    return np.round(srgb_oetf(np.clip(x, 0.0, 1.0)) * 255.0).astype(np.uint8)


def upsample_nearest(image, min_side: int = PREVIEW_MIN_SIDE) -> np.ndarray:
    """``image`` with each pixel repeated k × k times, k = ⌈min_side / short side⌉ (k = 1
    when the image is already large enough): no interpolation, so every cell stays a
    uniform block and pixel (r, c) of the input is rows [r·k, (r+1)·k), columns
    [c·k, (c+1)·k) of the output."""
    a = np.asarray(image)
    short = min(a.shape[0], a.shape[1])
    if short < 1:
        raise ConfigError(f"cannot upsample an empty image of shape {a.shape}")
    k = max(1, -(-int(min_side) // short))
    return a if k == 1 else np.repeat(np.repeat(a, k, axis=0), k, axis=1)


def _symmetric_range(values, vmax: float | None) -> float:
    v = np.asarray(values, np.float64)
    if vmax is None:
        finite = np.abs(v[np.isfinite(v)])
        vmax = float(finite.max()) if finite.size and finite.max() > 0 else 1.0
    if not (vmax > 0 and math.isfinite(vmax)):
        raise ConfigError(f"vmax must be finite and > 0, got {vmax!r}")
    return float(vmax)


def signed_colormap(values, vmax: float | None = None) -> np.ndarray:
    """Signed values → (…, 3) sRGB-encoded colours in [0, 1] on :data:`DIVERGING_CMAP`:
    −vmax → its low end, 0 → its centre, +vmax → its high end, clipped beyond. The range is
    symmetric: ``vmax`` defaults to max |values| (1 when all are 0 or none is finite);
    non-finite values map to the centre."""
    from matplotlib import colormaps
    v = np.asarray(values, np.float64)
    vmax = _symmetric_range(v, vmax)
    x = np.clip(np.nan_to_num(v / vmax, nan=0.0, posinf=1.0, neginf=-1.0), -1.0, 1.0)
    return np.asarray(colormaps[DIVERGING_CMAP](0.5 + 0.5 * x), np.float64)[..., :3]


def signed_preview(values, vmax: float | None = None) -> np.ndarray:
    """(H, W, 3) uint8 diverging-map picture of signed (H, W) values (or of the luminance
    of an (H, W, C) image), centred on zero, range ±``vmax`` (default max |value|)."""
    v = np.asarray(values, np.float64)
    if v.ndim == 3:
        v = luminance(v) if np.all(np.isfinite(v)) else luminance(np.where(np.isfinite(v), v, np.nan))
    return np.round(signed_colormap(v, vmax) * 255.0).astype(np.uint8)


def write_preview(path, image, exposure: float | None = None, *, min_side: int = PREVIEW_MIN_SIDE) -> Path:
    """Write the 8-bit PNG preview of a linear image (:func:`tonemap` at ``exposure`` stops,
    None: automatic) upsampled by :func:`upsample_nearest`, atomically; returns the path."""
    path = Path(path)
    io.write_image(path, upsample_nearest(tonemap(image, exposure), min_side))
    return path


def write_signed_preview(path, values, vmax: float | None = None, *, min_side: int = PREVIEW_MIN_SIDE) -> Path:
    """Write the PNG of :func:`signed_preview` upsampled by :func:`upsample_nearest`,
    atomically; returns the path."""
    path = Path(path)
    io.write_image(path, upsample_nearest(signed_preview(values, vmax), min_side))
    return path


# -- matplotlib figures ----------------------------------------------------------------

def _figure():
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(6.4, 4.8), dpi=FIGURE_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path) -> Path:
    """Write ``fig`` as PNG atomically and release it."""
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ConfigError(f"{path}: figures are written as PNG; name it *.png")
    try:
        with io.atomic_path(path) as tmp:
            fig.savefig(tmp, format="png", dpi=FIGURE_DPI, metadata={"Software": None})
    finally:
        fig.clear()
    return path


def _extent(origin, pitch, shape) -> tuple[float, float, float, float]:
    """imshow extent (left, right, bottom, top) of cells centred at origin + (k, l)·pitch
    with row 0 drawn at the top: the y axis grows downwards, as in the preview."""
    (x0, y0), (px, py), (n_y, n_x) = origin, pitch, shape
    return (x0 - 0.5 * px, x0 + (n_x - 0.5) * px, y0 + (n_y - 0.5) * py, y0 - 0.5 * py)


def _check_plane(values, origin, pitch, what: str) -> np.ndarray:
    v = np.asarray(values, np.float64)
    if v.ndim == 3:
        v = luminance(v)
    if v.ndim != 2 or v.size == 0:
        raise ConfigError(f"{what}: expected an (n_y, n_x[, C]) plane, got shape {np.shape(values)}")
    if len(origin) != 2 or len(pitch) != 2 or not all(p > 0 for p in pitch):
        raise ConfigError(f"{what}: origin and pitch must be two numbers each (pitch > 0), got {origin}, {pitch}")
    return v


def irradiance_figure(irradiance, origin, pitch, path, *, title: str | None = None,
                      axis_labels=("x [m]", "y [m]"), unit: str = "W/m²") -> Path:
    """A plane's irradiance map as a figure: metre axes (cell (k, l) centred at
    origin + (k·pitch_x, l·pitch_y), row 0 at the top like the preview), a colour bar in
    ``unit``. ``irradiance`` (n_y, n_x) or (n_y, n_x, C) (then its luminance-weighted
    scalar, :func:`luminance`); written atomically as PNG at ``path``."""
    v = _check_plane(irradiance, origin, pitch, str(path))
    fig = _figure()
    ax = fig.add_subplot()
    top = float(np.max(v)) if np.max(v) > 0 else 1.0
    im = ax.imshow(v, cmap=SEQUENTIAL_CMAP, vmin=min(0.0, float(np.min(v))), vmax=top,
                   extent=_extent(origin, pitch, v.shape), interpolation="nearest", origin="upper")
    ax.set_xlabel(axis_labels[0])
    ax.set_ylabel(axis_labels[1])
    ax.set_aspect("equal")
    scalar = "" if np.ndim(irradiance) == 2 or np.shape(irradiance)[-1] == 1 else " (luminance-weighted)"
    fig.colorbar(im, ax=ax, label=f"irradiance{scalar} [{unit}]")
    if title:
        ax.set_title(title)
    return _save(fig, path)


def signed_error_figure(error, origin, pitch, path, *, title: str | None = None,
                        axis_labels=("x [m]", "y [m]"), unit: str = "W/m²", reference: float | None = None) -> Path:
    """A plane's signed error (model − truth) as a figure: :data:`DIVERGING_CMAP` centred on
    zero, symmetric range ±max |error|, metre axes as :func:`irradiance_figure`, a colour bar
    in ``unit``; with ``reference`` (e.g. the truth's peak, same unit) a second scale on the
    colour bar gives the error as a percentage of it. Written atomically as PNG."""
    v = _check_plane(error, origin, pitch, str(path))
    vmax = _symmetric_range(v, None)
    fig = _figure()
    ax = fig.add_subplot()
    im = ax.imshow(v, cmap=DIVERGING_CMAP, vmin=-vmax, vmax=vmax, extent=_extent(origin, pitch, v.shape),
                   interpolation="nearest", origin="upper")
    ax.set_xlabel(axis_labels[0])
    ax.set_ylabel(axis_labels[1])
    ax.set_aspect("equal")
    scalar = "" if np.ndim(error) == 2 or np.shape(error)[-1] == 1 else " (luminance-weighted)"
    bar = fig.colorbar(im, ax=ax, label=f"error{scalar}, model − truth [{unit}]")
    if reference is not None and reference > 0 and math.isfinite(reference):
        ref = float(reference)
        bar.ax.secondary_yaxis("left", functions=(lambda e: 100.0 * e / ref, lambda p: p * ref / 100.0)
                               ).set_ylabel("% of the truth's peak")
    if title:
        ax.set_title(title)
    return _save(fig, path)


def _table_of(source) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(γ [deg], C [deg], candela (n_c, n_γ)) of a :class:`nearfield.photometry.CandelaGrid`,
    an IES/LDT profile (``vertical_angles``, ``horizontal_angles``, ``candela``) or a tuple
    (γ, C, candela)."""
    if hasattr(source, "vertical_angles"):
        g, c, cd = source.vertical_angles, source.horizontal_angles, source.candela
    elif hasattr(source, "gamma"):
        g, c, cd = source.gamma, source.c, source.candela
    elif isinstance(source, (tuple, list)) and len(source) == 3:
        g, c, cd = source
    else:
        raise ConfigError(f"polar diagram: expected a candela grid, an IES/LDT profile or (gamma, C, candela), "
                          f"got {type(source).__name__}")
    g, c, cd = (np.asarray(x, np.float64) for x in (g, c, cd))
    if g.ndim != 1 or c.ndim != 1 or cd.shape != (c.size, g.size) or g.size < 2:
        raise ConfigError(f"polar diagram: candela table of shape {cd.shape} does not match "
                          f"{c.size} C planes × {g.size} γ angles (at least 2)")
    if not (np.all(np.isfinite(cd)) and np.all(np.diff(g) > 0) and np.all(np.diff(c) > 0)):
        raise ConfigError("polar diagram: angles must increase and intensities be finite")
    return g, c, cd


def _plane(c: np.ndarray, cd: np.ndarray, c_target: float) -> np.ndarray:
    """Intensities (n_γ,) of the C plane ``c_target`` [deg] of a type C table whose stored
    planes ``c`` may be one (rotational), 0–90 (quadrant), 0–180 (bilateral about C0–C180),
    90–270 (bilateral about C90–C270) or up to 360° (full); linear between stored planes."""
    t = c_target % 360.0
    if c.size == 1:
        return cd[0]
    lo, hi = float(c[0]), float(c[-1])
    if lo >= 0 and hi <= 90 and hi < 180:           # quadrant: mirror about both planes
        t = 360.0 - t if t > 180 else t
        t = 180.0 - t if t > 90 else t
    elif lo >= 0 and hi <= 180 and hi >= 90 and lo < 90:   # bilateral about C0–C180
        t = 360.0 - t if t > 180 else t
    elif lo >= 90 and hi <= 270:                    # bilateral about C90–C270: I(C) = I(180° − C)
        t = (180.0 - t) % 360.0 if (t < 90 or t > 270) else t
    if hi < 360 and t > hi:                         # full table without its C = 360° copy
        c = np.append(c, 360.0)
        cd = np.vstack([cd, cd[:1]])
    k = int(np.clip(np.searchsorted(c, t), 1, c.size - 1))
    w = 0.0 if c[k] == c[k - 1] else float(np.clip((t - c[k - 1]) / (c[k] - c[k - 1]), 0.0, 1.0))
    return (1 - w) * cd[k - 1] + w * cd[k]


def polar_planes(source) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The C0–C180 and C90–C270 planes of a type C intensity table as polar curves:
    name → (angle [rad] from the nadir γ = 0, counter-clockwise to C0 / C90 side,
    clockwise to C180 / C270 side, intensity [cd]); see :func:`polar_intensity_figure`."""
    g, c, cd = _table_of(source)
    th = np.radians(g)
    out = {}
    for name, a, b in (("C0–C180", 0.0, 180.0), ("C90–C270", 90.0, 270.0)):
        ia, ib = _plane(c, cd, a), _plane(c, cd, b)
        out[name] = (np.concatenate([-th[::-1], th]), np.concatenate([ib[::-1], ia]))
    return out


def polar_intensity_figure(candela_grid_or_profile, path, *, title: str | None = None) -> Path:
    """The polar luminous intensity diagram of a type C table — a model's far field
    (:func:`nearfield.photometry.candela_grid`), an IES/LDT profile or (γ, C, candela) —
    written atomically as PNG at ``path``: the C0–C180 plane (solid) and the C90–C270 plane
    (dashed), γ = 0 (the main emission axis) pointing down, C0 / C90 to the right, radius in
    candela."""
    planes = polar_planes(candela_grid_or_profile)
    fig = _figure()
    ax = fig.add_subplot(projection="polar")
    ax.set_theta_zero_location("S")
    for (name, (th, cd)), style in zip(planes.items(), ("-", "--")):
        ax.plot(th, cd, style, label=name)
    peak = max(float(np.max(cd)) for _, cd in planes.values())
    ax.set_ylim(0.0, peak * 1.05 if peak > 0 else 1.0)
    ax.set_thetagrids(range(0, 360, 30), [f"{min(a, 360 - a)}°" for a in range(0, 360, 30)])
    ax.set_rlabel_position(100.0)
    ax.set_xlabel("luminous intensity [cd]")
    ax.legend(loc="upper right", bbox_to_anchor=(1.25, 1.1))
    if title:
        ax.set_title(title)
    return _save(fig, path)
