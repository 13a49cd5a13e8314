"""Printable filter sets: the slides a user with a real rig prints (``nearfield filters``).

Output folder::

    filters.json          description (schema below) — read back by :func:`load_filter_set`
    positive.png          16-bit transmittance t⁺ (shift-invariant dual: one pair for every position)
    negative.png          16-bit t⁻ (absent for a non-negative dual such as the box)
    pos_i{i}_j{j}.png …   per-position pairs for the finite-grid dual
    step_wedge.png        11 patches, wanted transmittance 0, 0.1, … 1, encoded like the slides
    page.svg, page.pdf    the page (``page_1.svg`` … when the set needs several): slides at
                          true size on the chosen paper with labels, crop marks, registration
                          targets and a scale bar of length h (:mod:`nearfield.filterpages`)

Image orientation: column 0 at the smallest u, row 0 at the smallest v, pixel centres
symmetric about the filter position; pixel side 25.4 mm / dpi.

Image encoding: 16-bit grey PNGs tagged as linear (gAMA 1.0, no sRGB chunk) with their
physical resolution (pHYs = the print dpi, stored as whole pixels per metre). Without a
density curve a pixel holds the linear transmittance t (value/65535); with the print model's
density curve it holds the printer code whose print has the transmittance
t_min + (t_max − t_min)·t (:meth:`nearfield.filters.PrintModel.encode`). ``filters.json``
says which (``encoding``).

Pages: ``paper`` A4 (default), A3, Letter, or "none" (one sheet as large as the set).
``filters.json`` ``pages`` lists every page with its files, size and the slides on it
(grid index, sign, file, top-left corner and size in mm from the page's top-left corner).
"""
from __future__ import annotations

import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from . import io
from .dual import DEFAULT_TOLERANCE, DualBasis1D, make_duals
from .errors import ConfigError, FormatError
from .filterpages import MARGIN_MM, PAPER_NAMES, PAPERS, PageLayout, Tile, layout_pages, write_pages
from .filters import PrintModel, RasterFilter, SplitFilter
from .validation import FILTERS_SCHEMA, validate

__all__ = ["FilterSetSpec", "write_filter_set", "load_filter_set", "parse_length", "parse_grid",
           "read_density_curve", "step_wedge_codes", "FILTERSET_FORMAT", "ENCODING_LINEAR",
           "ENCODING_CODES", "STEP_WEDGE_FILE", "STEP_WEDGE_STEPS"]

FILTERSET_FORMAT = "nearfield-filters"
FILTERSET_VERSION = 1
#: Most grid positions per axis a filter set is made for (a finite-grid dual solves an n×n
#: system per axis and writes one slide pair per position).
MAX_GRID = 1000
_UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "um": 1e-6, "in": 0.0254}
#: ``encoding`` of the image files: the linear transmittance, or the printer's codes
ENCODING_LINEAR = "linear transmittance"
ENCODING_CODES = "printer codes through the print model's density curve"
STEP_WEDGE_FILE = "step_wedge.png"
#: wanted transmittances of the step wedge's patches, left to right
STEP_WEDGE_STEPS = tuple(k / 10 for k in range(11))
STEP_WEDGE_PATCH_MM = 6.0      # patch side: a densitometer aperture (1–3 mm) fits well inside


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
    print_model: optional printer density range / grey levels (quantises the PNGs); with a
    density curve the PNGs hold the printer codes that realise the wanted transmittance.
    paper: A4, A3, Letter (pages with the slides tiled at true size) or none (one sheet).
    pdf: also write every page as PDF (matplotlib; 8-bit bitmaps at their own pixels).
    """

    basis: str = "bell"
    dual_kind: str = "shift_invariant"
    spacing: float = 0.01
    grid: tuple[int, int] = (9, 7)
    dpi: float = 1200.0
    tolerance: float = DEFAULT_TOLERANCE
    regularization: float = 0.0
    print_model: PrintModel | None = field(default=None)
    paper: str = "A4"
    pdf: bool = True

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
        names = {n.lower(): n for n in PAPER_NAMES}
        if str(self.paper).lower() not in names:
            raise ConfigError(f"paper {self.paper!r}: expected one of {', '.join(PAPER_NAMES)}")
        object.__setattr__(self, "paper", names[str(self.paper).lower()])

    @property
    def pixel(self) -> float:
        """Printed pixel side [m]."""
        return 0.0254 / self.dpi

    @property
    def encoding(self) -> str:
        """What the image files hold (:data:`ENCODING_LINEAR` or :data:`ENCODING_CODES`)."""
        return ENCODING_CODES if self.print_model and self.print_model.density_curve else ENCODING_LINEAR

    def duals(self) -> tuple[DualBasis1D, DualBasis1D]:
        return make_duals(self.basis, self.dual_kind, *self.grid, self.tolerance, self.regularization)


def read_density_curve(path) -> tuple[tuple[float, float], ...]:
    """A printer's measured step wedge: a text file of ``code, density`` lines (comma,
    semicolon, tab or spaces between), code the fraction of full scale sent (0 … 1), density
    the optical density read from the print (D = −log10 T). Blank lines, ``#`` comments and
    one header line of words are skipped. Checked as a whole by :class:`PrintModel`."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise FormatError(f"{path}: not a text file of 'code, density' lines") from None
    except OSError as e:
        raise FormatError(f"{path}: cannot read the density curve ({e.strerror or e})") from None
    points, header_seen = [], False
    for n, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        fields = [f for f in re.split(r"[,;\t ]+", line) if f]
        try:
            values = [float(f) for f in fields]
        except ValueError:
            if not points and not header_seen:
                header_seen = True
                continue
            raise FormatError(f"{path}: line {n}: {line!r} is not two numbers 'code, density'") from None
        if len(values) != 2 or not all(np.isfinite(values)):
            raise FormatError(f"{path}: line {n}: {line!r} is not two finite numbers 'code, density'")
        points.append((values[0], values[1]))
    if len(points) < 2:
        raise FormatError(f"{path}: a density curve needs at least 2 'code, density' lines, found {len(points)}")
    return tuple(points)


def step_wedge_codes(print_model: PrintModel | None) -> np.ndarray:
    """Codes [0, 1] of the step wedge's patches: :data:`STEP_WEDGE_STEPS` encoded like the
    slides (the wanted transmittance itself, its grey level, or the printer code)."""
    t = np.asarray(STEP_WEDGE_STEPS)
    return t if print_model is None else print_model.encode(t)


def _png(path: Path, codes: np.ndarray, spec: FilterSetSpec) -> None:
    """16-bit grey PNG of ``codes`` in [0, 1], tagged linear (gAMA 1.0) with pHYs = dpi."""
    io.write_image(path, np.round(np.clip(codes, 0.0, 1.0) * 65535.0).astype(np.uint16),
                   attributes={"oiio:ColorSpace": "linear", "XResolution": float(spec.dpi),
                               "YResolution": float(spec.dpi), "ResolutionUnit": "in"})


def _positions(spec: FilterSetSpec):
    if spec.dual_kind == "shift_invariant":
        return [(0, 0, "")]
    return [(i, j, f"_i{i}_j{j}") for j in range(spec.grid[1]) for i in range(spec.grid[0])]


def _label(spec: FilterSetSpec, sign: str, i: int, j: int) -> str:
    mark = {"positive": "t⁺", "negative": "t⁻"}[sign]
    if spec.dual_kind == "shift_invariant":
        return f"{mark} {sign}, every position"
    return f"{mark} {sign} ({i}, {j})"


def _tiles(spec: FilterSetSpec, filters: list[tuple[int, int, str, SplitFilter]]) -> list[Tile]:
    """The bitmaps to place, sized from the rasters' shapes (nothing computed yet)."""
    pixel_h, px_mm = spec.pixel / spec.spacing, spec.pixel * 1e3
    tiles = []
    for i, j, tag, sf in filters:
        ny, nx = sf.raster_shape(pixel_h)
        signs = ("positive", "negative") if sf.scale_negative > 0 else ("positive",)
        tiles += [Tile("slide", f"{sign}{tag}.png", (nx, ny), nx * px_mm, ny * px_mm,
                       _label(spec, sign, i, j), (i, j), sign) for sign in signs]
    n = _wedge_patch_pixels(spec)
    steps = len(STEP_WEDGE_STEPS)
    tiles.append(Tile("step_wedge", STEP_WEDGE_FILE, (steps * n, n), steps * n * px_mm, n * px_mm,
                      "step wedge t = 0, 0.1 … 1"))
    return tiles


def _wedge_patch_pixels(spec: FilterSetSpec) -> int:
    return max(1, int(round(STEP_WEDGE_PATCH_MM / (spec.pixel * 1e3))))


def write_filter_set(spec: FilterSetSpec, out_dir, progress: Callable[[int, int], None] | None = None) -> dict:
    """Compute and write the filter set; returns the ``filters.json`` document.

    The pages are laid out before anything is computed or written, so a slide too large for
    the paper is refused (:class:`ConfigError`) with nothing written."""
    du, dv = spec.duals()
    pixel_h = spec.pixel / spec.spacing
    filters = [(i, j, tag, SplitFilter(du, dv, i, j)) for i, j, tag in _positions(spec)]
    layout = layout_pages(_tiles(spec, filters), spec.paper,
                          columns=2 if spec.dual_kind == "shift_invariant" else 2 * spec.grid[0])
    entries = []
    with io.atomic_dir(out_dir) as tmp:
        for n, (i, j, tag, sf) in enumerate(filters):
            r = sf.raster(pixel_h, spec.print_model)
            entry = _write_position(tmp, sf, r, tag, spec)
            entry["index"] = [i, j]
            entries.append(entry)
            if progress:
                progress(n + 1, len(filters))
        wedge = _write_step_wedge(tmp, spec)
        header = (f"{spec.basis} {spec.dual_kind} dual, h = {spec.spacing * 1e3:g} mm, "
                  f"{spec.dpi:g} dpi, {spec.encoding}")
        pages = write_pages(tmp, layout, header, spec.spacing * 1e3, pdf=spec.pdf)
        doc = _document(spec, du, entries, layout, pages, wedge)
        io.write_json(tmp / "filters.json", doc)
    return doc


def _write_step_wedge(folder: Path, spec: FilterSetSpec) -> dict:
    n = _wedge_patch_pixels(spec)
    codes = step_wedge_codes(spec.print_model)
    _png(folder / STEP_WEDGE_FILE, np.repeat(np.repeat(codes[None, :], n, axis=0), n, axis=1), spec)
    code16 = np.round(np.clip(codes, 0.0, 1.0) * 65535.0).astype(int)
    pm = spec.print_model
    # what the print of each patch should measure: the print model's response to the code
    # sent, or for an ideal printer the code's own linear value
    printed = pm.apply(code16 / 65535.0) if pm else code16 / 65535.0
    steps = [{"t": t, "code": int(c), "transmittance": float(T),
              "density": float(abs(np.log10(T))) if T > 0 else None}
             for t, c, T in zip(STEP_WEDGE_STEPS, code16, printed)]
    return {"file": STEP_WEDGE_FILE, "patch_mm": n * spec.pixel * 1e3, "patch_pixels": n,
            "order": "left to right", "steps": steps}


def _write_position(folder: Path, sf: SplitFilter, r: RasterFilter, tag: str, spec) -> dict:
    names = {"positive": f"positive{tag}.png"}
    code_p, code_n = r.codes
    _png(folder / names["positive"], code_p, spec)
    if sf.scale_negative > 0:
        names["negative"] = f"negative{tag}.png"
        _png(folder / names["negative"], code_n, spec)
    ny, nx = r.positive.shape
    return {"files": names, "scale_positive": sf.scale_positive, "scale_negative": sf.scale_negative,
            "printed": {"scale_positive": r.scale_positive, "scale_negative": r.scale_negative,
                        "biorthogonality_error": r.biorthogonality_error,
                        "pixels": [nx, ny], "size_m": [nx * spec.pixel, ny * spec.pixel]}}


def _document(spec: FilterSetSpec, du: DualBasis1D, entries: list[dict], layout: PageLayout,
              pages: list[dict], wedge: dict) -> dict:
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
        "encoding": spec.encoding,
        "png": {"bit_depth": 16, "gamma": 1.0, "dpi": spec.dpi,
                "pixels_per_metre": int(round(spec.dpi / 0.0254)),
                "value": "code/65535; " + ("the linear transmittance t" if spec.encoding == ENCODING_LINEAR
                                           else "send to the printer unchanged: its print has "
                                                "transmittance t_min + (t_max - t_min)*t")},
        "pdf_images": ("8-bit grey round(code/257) of each PNG's 16-bit code, at the PNG's own pixels "
                       "and true size (print the PNGs where 16 bits matter)") if spec.pdf else None,
        "step_wedge": wedge,
        "paper": {"name": spec.paper, "size_mm": list(PAPERS.get(spec.paper, layout.size_mm)),
                  "orientation": layout.orientation, "margin_mm": MARGIN_MM},
        "page": pages[0]["svg"],
        "pages": pages,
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


def _listed_file(folder: Path, name: str, what: str, source: Path) -> None:
    """A file ``filters.json`` names: inside its folder and present, else one-line FormatError."""
    path = folder / name
    if not path.resolve().is_relative_to(folder.resolve()):
        raise FormatError(f"{source}: {what} {name!r} points outside the filter set's folder")
    if not path.is_file():
        raise FormatError(f"{path}: {what} listed in {source} is missing")


def load_filter_set(path) -> dict:
    """Read ``filters.json`` (folder or file), validated against ``filters.schema.json``
    (:data:`nearfield.validation.FILTERS_SCHEMA`; one-line FormatError naming the JSON path),
    then check what the schema cannot: every file it names (slides, step wedge, pages) inside
    the folder and present, ``page`` the first page's SVG."""
    path = Path(path)
    f = path / "filters.json" if path.is_dir() else path
    doc = io.read_json(f)
    validate(doc, FILTERS_SCHEMA, f)
    folder = f.parent
    for e in doc["positions"]:
        for name in e["files"].values():
            _listed_file(folder, name, "filter image", f)
    if "step_wedge" in doc:
        _listed_file(folder, doc["step_wedge"]["file"], "step wedge", f)
    pages = doc.get("pages", [])
    for page in pages:
        for key in ("svg", "pdf"):
            if page[key] is not None:
                _listed_file(folder, page[key], "page", f)
    if pages and doc["page"] != pages[0]["svg"]:
        raise FormatError(f"{f}: page: {doc['page']!r} is not the first page's SVG {pages[0]['svg']!r}")
    return doc
