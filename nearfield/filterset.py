"""Printable filter sets: the slides a user with a real rig prints (``nearfield filters``).

Output folder::

    filters.json          description (schema below) — read back by :func:`load_filter_set`
    positive.png          16-bit transmittance t⁺ (shift-invariant dual: one pair for every position)
    negative.png          16-bit t⁻ (absent for a non-negative dual such as the box)
    pos_i{i}_j{j}.png …   per-position pairs for the finite-grid dual
    page.svg              the slides at true physical size with a scale bar

Image orientation: column 0 at the smallest u, row 0 at the smallest v, pixel centres
symmetric about the filter position; pixel side 25.4 mm / dpi.
"""
from __future__ import annotations

import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from . import io
from .dual import DEFAULT_TOLERANCE, DualBasis1D, make_dual
from .errors import ConfigError, FormatError
from .filters import PrintModel, RasterFilter, SplitFilter
from .schema import Reader

__all__ = ["FilterSetSpec", "write_filter_set", "load_filter_set", "parse_length", "parse_grid",
           "FILTERSET_FORMAT"]

FILTERSET_FORMAT = "nearfield-filters"
FILTERSET_VERSION = 1
#: Most grid positions per axis a filter set is made for (a finite-grid dual solves an n×n
#: system per axis and writes one slide pair per position).
MAX_GRID = 1000
_UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "um": 1e-6, "in": 0.0254}


def parse_length(text: str) -> float:
    """'10mm', '1.5 cm', '0.01m', '0.5in' → metres."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(m|cm|mm|um|in)\s*", str(text))
    if not m:
        raise ConfigError(f"cannot read length {text!r}: use a number and a unit (m, cm, mm, um, in)")
    v = float(m.group(1)) * _UNITS[m.group(2)]
    if v <= 0:
        raise ConfigError(f"length {text!r} must be positive")
    return v


def parse_grid(text: str) -> tuple[int, int]:
    """'9x7' → (9, 7)."""
    m = re.fullmatch(r"\s*([0-9]+)\s*[xX×]\s*([0-9]+)\s*", str(text))
    if not m or int(m.group(1)) < 1 or int(m.group(2)) < 1:
        raise ConfigError(f"cannot read grid {text!r}: expected N_UxN_V such as 9x7")
    return int(m.group(1)), int(m.group(2))


@dataclass(frozen=True)
class FilterSetSpec:
    """What to print.

    basis: basis name on S. dual_kind: ``shift_invariant`` or ``finite_grid``.
    spacing: grid spacing h [m]. grid: (n_u, n_v) positions. dpi: print resolution [1/inch].
    tolerance: biorthogonality tolerance of the shift-invariant truncation.
    regularization: Tikhonov λ for ill-conditioned Gram matrices (0: refuse them).
    print_model: optional printer density range / grey levels (quantises the PNGs).
    """

    basis: str = "bell"
    dual_kind: str = "shift_invariant"
    spacing: float = 0.01
    grid: tuple[int, int] = (9, 7)
    dpi: float = 1200.0
    tolerance: float = DEFAULT_TOLERANCE
    regularization: float = 0.0
    print_model: PrintModel | None = field(default=None)

    def __post_init__(self):
        if not (self.dpi > 0 and np.isfinite(self.dpi)):
            raise ConfigError(f"dpi must be positive, got {self.dpi!r}")
        if not (self.spacing > 0 and np.isfinite(self.spacing)):
            raise ConfigError(f"spacing must be positive, got {self.spacing!r}")
        if not (np.isfinite(self.regularization) and self.regularization >= 0):
            raise ConfigError(f"regularization must be a finite number ≥ 0, got {self.regularization!r}")
        n_u, n_v = self.grid
        if max(n_u, n_v) > MAX_GRID:
            raise ConfigError(f"grid {n_u}×{n_v}: at most {MAX_GRID} positions per axis")
        if self.pixel >= self.spacing:
            raise ConfigError(f"print pixel {self.pixel * 1e3:.4g} mm (dpi {self.dpi:g}) is not smaller "
                              f"than the spacing {self.spacing * 1e3:.4g} mm: raise the dpi")

    @property
    def pixel(self) -> float:
        """Printed pixel side [m]."""
        return 0.0254 / self.dpi

    def duals(self) -> tuple[DualBasis1D, DualBasis1D]:
        n_u, n_v = self.grid
        du = make_dual(self.basis, self.dual_kind, n_u, self.tolerance, self.regularization)
        dv = du if (self.dual_kind == "shift_invariant" or n_v == n_u) else \
            make_dual(self.basis, self.dual_kind, n_v, self.tolerance, self.regularization)
        return du, dv


def _png(path: Path, t: np.ndarray) -> None:
    io.write_image(path, np.round(np.clip(t, 0.0, 1.0) * 65535.0).astype(np.uint16))


def _positions(spec: FilterSetSpec):
    if spec.dual_kind == "shift_invariant":
        return [(0, 0, "")]
    return [(i, j, f"_i{i}_j{j}") for j in range(spec.grid[1]) for i in range(spec.grid[0])]


def write_filter_set(spec: FilterSetSpec, out_dir, progress: Callable[[int, int], None] | None = None) -> dict:
    """Compute and write the filter set; returns the ``filters.json`` document."""
    du, dv = spec.duals()
    pixel_h = spec.pixel / spec.spacing
    entries = []
    positions = _positions(spec)
    with io.atomic_dir(out_dir) as tmp:
        for n, (i, j, tag) in enumerate(positions):
            sf = SplitFilter(du, dv, i, j)
            r = sf.raster(pixel_h, spec.print_model)
            entry = _write_position(tmp, sf, r, tag, spec)
            entry["index"] = [i, j]
            entries.append(entry)
            if progress:
                progress(n + 1, len(positions))
        doc = _document(spec, du, entries)
        _write_page(tmp / "page.svg", entries, spec)
        io.write_json(tmp / "filters.json", doc)
    return doc


def _write_position(folder: Path, sf: SplitFilter, r: RasterFilter, tag: str, spec) -> dict:
    names = {"positive": f"positive{tag}.png"}
    _png(folder / names["positive"], r.positive)
    if sf.scale_negative > 0:
        names["negative"] = f"negative{tag}.png"
        _png(folder / names["negative"], r.negative)
    ny, nx = r.positive.shape
    return {"files": names, "scale_positive": sf.scale_positive, "scale_negative": sf.scale_negative,
            "printed": {"scale_positive": r.scale_positive, "scale_negative": r.scale_negative,
                        "biorthogonality_error": r.biorthogonality_error,
                        "pixels": [nx, ny], "size_m": [nx * spec.pixel, ny * spec.pixel]}}


def _document(spec: FilterSetSpec, du: DualBasis1D, entries: list[dict]) -> dict:
    si = spec.dual_kind == "shift_invariant"
    e2d = _biorthogonality_2d(du)
    doc = {
        "format": FILTERSET_FORMAT, "version": FILTERSET_VERSION,
        "basis": spec.basis, "dual_kind": spec.dual_kind,
        "support": du.support,
        "biorthogonality_error": du.biorthogonality_error,
        "biorthogonality_error_2d": e2d,
        "tolerance": spec.tolerance if si else None,
        "truncation": du.truncation,
        "regularization": spec.regularization,
        "condition": du.condition,
        "scale_positive": entries[0]["scale_positive"] if si else
        [[e["scale_positive"] for e in entries if e["index"][0] == i] for i in range(spec.grid[0])],
        "scale_negative": entries[0]["scale_negative"] if si else
        [[e["scale_negative"] for e in entries if e["index"][0] == i] for i in range(spec.grid[0])],
        "spacing_m": spec.spacing, "grid": list(spec.grid), "dpi": spec.dpi, "pixel_m": spec.pixel,
        "print_model": asdict(spec.print_model) if spec.print_model else None,
        "orientation": "column 0 = smallest u, row 0 = smallest v; pixel centres symmetric about the position",
        "combine": "E = (scale_positive*E_pos - scale_negative*E_neg) / h^2 (use printed.* scales for prints)",
        "profile": [[float(x), float(v)] for x, v in du.profile_table],
        "positions": entries,
        "page": "page.svg",
    }
    return doc


def _biorthogonality_2d(du: DualBasis1D) -> float:
    """max |B_im B_jn − δ_im δ_jn| for the tensor-product dual (B = 1D biorthogonality)."""
    n = du.n if du.n is not None else 2 * (du.truncation + int(np.ceil(du.basis.support))) + 3
    B = du.biorthogonality_matrix(n)
    I = np.eye(n)
    if du.n is None:  # interior row of the shift-invariant dual
        row = B[n // 2]
        return float(np.max(np.abs(np.outer(row, row) - np.outer(I[n // 2], I[n // 2]))))
    return float(max(np.max(np.abs(np.outer(B[i], B[j]) - np.outer(I[i], I[j])))
                     for i in range(n) for j in range(n)))


def _write_page(path: Path, entries: list[dict], spec: FilterSetSpec) -> None:
    """An SVG in millimetres: each slide at true size, labelled, and a scale bar of length h."""
    margin, gap, label = 10.0, 6.0, 6.0
    tiles = []
    for e in entries:
        w, h = (1e3 * x for x in e["printed"]["size_m"])
        for sign, f in e["files"].items():
            tiles.append((f, w, h, f"{sign} {tuple(e['index']) if spec.dual_kind == 'finite_grid' else ''}"))
    cols = 2 if spec.dual_kind == "shift_invariant" else min(len(tiles), 2 * spec.grid[0])
    rows = (len(tiles) + cols - 1) // cols
    tw = max(t[1] for t in tiles)
    th = max(t[2] for t in tiles)
    bar = spec.spacing * 1e3
    width = 2 * margin + cols * tw + (cols - 1) * gap
    height = 2 * margin + rows * (th + label) + (rows - 1) * gap + 14.0
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" xmlns:xlink="http://www.w3.org/1999/xlink" '
             f'width="{width:.3f}mm" height="{height:.3f}mm" viewBox="0 0 {width:.3f} {height:.3f}">',
             f'<rect width="{width:.3f}" height="{height:.3f}" fill="white"/>']
    for n, (f, w, h, text) in enumerate(tiles):
        x = margin + (n % cols) * (tw + gap)
        y = margin + (n // cols) * (th + label + gap)
        parts.append(f'<text x="{x:.3f}" y="{y + 4:.3f}" font-size="3.5" font-family="sans-serif">'
                     f'{text.strip()} — {spec.basis} {spec.dual_kind}, h = {bar:g} mm</text>')
        parts.append(f'<image x="{x:.3f}" y="{y + label:.3f}" width="{w:.4f}" height="{h:.4f}" '
                     f'preserveAspectRatio="none" style="image-rendering:pixelated" href="{f}" xlink:href="{f}"/>')
    y = height - margin - 4.0
    parts.append(f'<rect x="{margin:.3f}" y="{y:.3f}" width="{bar:.4f}" height="1.5" fill="black"/>')
    parts.append(f'<text x="{margin + bar + 3:.3f}" y="{y + 1.5:.3f}" font-size="3.5" '
                 f'font-family="sans-serif">{bar:g} mm (= h); print at 100 %, no scaling</text>')
    parts.append("</svg>")
    with io.atomic_path(path) as tmp:
        tmp.write_text("\n".join(parts) + "\n")


def load_filter_set(path) -> dict:
    """Read ``filters.json`` (folder or file) and check its essential keys."""
    path = Path(path)
    f = path / "filters.json" if path.is_dir() else path
    doc = io.read_json(f)
    r = Reader(doc, str(f))
    if r.string("format") != FILTERSET_FORMAT:
        r.fail("format", f"expected {FILTERSET_FORMAT!r}")
    if r.integer("version") != FILTERSET_VERSION:
        r.fail("version", f"unsupported version (this nearfield reads {FILTERSET_VERSION})")
    for key in ("basis", "dual_kind"):
        r.string(key)
    for key in ("support", "biorthogonality_error"):
        r.number(key)
    r.list("profile")
    positions = r.list("positions")
    for n, e in enumerate(positions):
        for name in e.get("files", {}).values():
            if not (f.parent / name).is_file():
                raise FormatError(f"{f.parent / name}: filter image listed in {f} is missing")
    return doc
