"""Printable pages of a filter set: the slide bitmaps tiled at true size onto paper.

Every page is drawn once as a list of primitives in millimetres (origin at the page's
top-left corner, y down) and written twice from that list: as SVG (``width``/``height`` in
mm, the PNGs referenced by relative name) and as PDF through matplotlib (one vector page per
file, each bitmap embedded with its own pixels, unresampled, at its true size).

A page holds, inside its printable area (paper minus :data:`MARGIN_MM` on every side):

* a header line (basis, dual, h, dpi, what the image files encode, page k of N);
* four registration targets (circle and cross) at the corners of the printable area, to
  align pages with each other or check a print's scale in both directions;
* the slides, each with a label above it (sign and grid index) and crop marks at its four
  corners: lines along the slide's edges, :data:`MARK_GAP_MM` outside it, so the cut and the
  true size can be checked; each slide's corner lies on the page's grid of its pixel pitch
  (25.4 mm / dpi from the page's corner), so printing at that dpi needs no resampling;
* a scale bar of length h and a footer line.

Slides are placed in reading order (shelf packing: a row while it fits the width, a page
while rows fit the height): t⁺ and t⁻ of a position follow each other, and their labels name
them, since keeping every pair on one page would cost film. A slide that
does not fit on an empty page, in either orientation, is refused: cutting a slide into
pieces would need sub-pixel alignment of the pieces, which a print cannot promise.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import escape, quoteattr

import numpy as np

from . import io
from .errors import ConfigError

__all__ = ["PAPERS", "PAPER_NAMES", "SHEET_FORMATS", "MARGIN_MM", "Tile", "Placement", "PageLayout", "layout_pages",
           "write_pages", "page_file_names"]

#: Paper sizes, portrait (width, height) in mm: ISO 216 A4/A3, ANSI Letter (8.5 × 11 in).
PAPERS = {"A4": (210.0, 297.0), "A3": (297.0, 420.0), "Letter": (215.9, 279.4)}
#: File formats of true-size sheets (filter pages, calibration targets).
SHEET_FORMATS = ("pdf", "svg")
#: Accepted ``paper`` values: a size above, or "none" (one sheet as large as the content).
PAPER_NAMES = (*PAPERS, "none")
#: Border left empty on every side [mm]: office and photo printers need 3–6 mm; 10 mm also
#: leaves room to hold the sheet.
MARGIN_MM = 10.0
HEADER_MM = 8.0        # band under the top margin: header line between the top targets
FOOTER_MM = 12.0       # band above the bottom margin: scale bar, footer line, bottom targets
LABEL_MM = 6.0         # band above each slide for its label
MARK_GAP_MM = 1.0      # crop marks start this far outside the slide
MARK_LEN_MM = 3.0      # and are this long
CLEAR_MM = MARK_GAP_MM + MARK_LEN_MM   # room around a slide for its crop marks
FONT_MM = 3.5          # label text height (em) [mm]
SMALL_FONT_MM = 3.0    # header and footer
CHAR_MM = 0.6 * FONT_MM  # width of a label character, generous for sans-serif (≈ 0.55 em)
TARGET_R_MM = 2.5      # registration target radius
LINE_MM = 0.1          # crop-mark and target line width
#: Bitmap pixels on one page above which its PDF is not written: matplotlib holds every
#: bitmap as 8-bit RGBA (4 bytes/pixel) plus its palette conversion (≈ 3× that) until the
#: file is closed, so 10^8 pixels is ≈ 1.5 GB of memory.
MAX_PDF_PIXELS = 100_000_000
PT_PER_MM = 72.0 / 25.4


@dataclass(frozen=True)
class Tile:
    """A bitmap to place: ``file`` (PNG in the output folder), its ``pixels`` (nx, ny), its
    true size [mm] and label. ``kind`` is "slide" (with its grid ``index`` and ``sign``) or
    "step_wedge"."""

    kind: str
    file: str
    pixels: tuple[int, int]
    width_mm: float
    height_mm: float
    label: str
    index: tuple[int, int] | None = None
    sign: str | None = None

    @property
    def pixel_mm(self) -> float:
        """The bitmap's pixel pitch [mm] (25.4 / dpi)."""
        return self.width_mm / self.pixels[0]

    @property
    def cell(self) -> tuple[float, float]:
        """(width, height) [mm] the tile takes with its label and crop marks, plus one pixel
        for aligning the bitmap to the page's pixel grid."""
        return (max(self.width_mm, CHAR_MM * len(self.label)) + 2 * CLEAR_MM + self.pixel_mm,
                LABEL_MM + self.height_mm + 2 * CLEAR_MM + self.pixel_mm)


@dataclass(frozen=True)
class Placement:
    """A tile on page ``page`` (1-based), its bitmap's top-left corner at (x_mm, y_mm) from
    the page's top-left corner."""

    tile: Tile
    page: int
    x_mm: float
    y_mm: float


@dataclass(frozen=True)
class PageLayout:
    """Where every tile goes. ``size_mm`` is the (width, height) of every page as placed
    (landscape when ``orientation`` says so)."""

    paper: str
    size_mm: tuple[float, float]
    orientation: str
    pages: int
    placements: tuple[Placement, ...]

    @property
    def printable_mm(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1) of the printable area [mm]."""
        w, h = self.size_mm
        return MARGIN_MM, MARGIN_MM, w - MARGIN_MM, h - MARGIN_MM

    def on_page(self, page: int) -> list[Placement]:
        return [p for p in self.placements if p.page == page]


def page_file_names(pages: int, suffix: str) -> list[str]:
    """``page.svg`` for a single page, else ``page_1.svg`` … ``page_N.svg``."""
    return [f"page{suffix}"] if pages == 1 else [f"page_{k}{suffix}" for k in range(1, pages + 1)]


def _pack(tiles: list[Tile], width: float, height: float | None):
    """Shelf-pack ``tiles`` in reading order on pages of ``width`` × ``height`` mm
    (``height`` None: one page as tall as needed): a row while the width lasts, a page while
    rows fit. Returns ([(page, x, y)] per tile, pages, used height), or the first tile that
    cannot fit on an empty page."""
    x0, x1 = MARGIN_MM, width - MARGIN_MM
    y0 = MARGIN_MM + HEADER_MM
    y1 = math.inf if height is None else height - MARGIN_MM - FOOTER_MM
    out, page, cx, cy, row, bottom = [], 1, x0, y0, 0.0, y0
    for t in tiles:
        cw, ch = t.cell
        if cw > x1 - x0 + 1e-9 or ch > y1 - y0 + 1e-9:
            return t
        if cx + cw > x1 + 1e-9:                      # next row
            cx, cy, row = x0, cy + row, 0.0
        if cy + ch > y1 + 1e-9:                      # next page
            page, cx, cy, row = page + 1, x0, y0, 0.0
        out.append((page, *_on_pixel_grid(t, cx + (cw - t.pixel_mm - t.width_mm) / 2,
                                          cy + LABEL_MM + CLEAR_MM)))
        cx += cw
        row = max(row, ch)
        bottom = max(bottom, cy + ch)
    return out, page, bottom


def _on_pixel_grid(t: Tile, x: float, y: float) -> tuple[float, float]:
    """(x, y) moved right and down, by less than a pixel, onto the page's grid of the tile's
    pixel pitch: a printer that prints the page at the slides' dpi, without scaling, then
    maps every image pixel onto whole printer dots instead of resampling it."""
    p = t.pixel_mm
    return math.ceil(x / p - 1e-9) * p, math.ceil(y / p - 1e-9) * p


def layout_pages(tiles: list[Tile], paper: str, columns: int = 2) -> PageLayout:
    """Place ``tiles`` on ``paper`` (a :data:`PAPERS` name, or "none": one sheet ``columns``
    tiles wide and as tall as needed). Portrait unless a tile fits only in landscape or
    landscape needs fewer pages. A tile that fits neither way is a :class:`ConfigError`
    naming its size and the paper."""
    if paper not in PAPER_NAMES:
        raise ConfigError(f"paper {paper!r}: expected one of {', '.join(PAPER_NAMES)}")
    if not tiles:
        raise ConfigError("nothing to place on the page")
    if paper == "none":
        width = 2 * MARGIN_MM + columns * max(t.cell[0] for t in tiles)
        width = max(width, 2 * MARGIN_MM + max(t.cell[0] for t in tiles))
        placed, pages, bottom = _pack(tiles, width, None)
        height = bottom + FOOTER_MM + MARGIN_MM
        return PageLayout(paper, (width, height), "portrait" if height >= width else "landscape", 1,
                          tuple(Placement(t, *p) for t, p in zip(tiles, placed)))
    w, h = PAPERS[paper]
    tries = {o: _pack(tiles, *size) for o, size in (("portrait", (w, h)), ("landscape", (h, w)))}
    fits = {o: r for o, r in tries.items() if isinstance(r, tuple)}
    if not fits:
        t = tries["portrait"]
        cw, ch = t.cell
        raise ConfigError(
            f"slide {t.file} is {t.width_mm:.1f} × {t.height_mm:.1f} mm ({cw:.1f} × {ch:.1f} mm with "
            f"its label and crop marks) and does not fit on {paper} paper ({w:g} × {h:g} mm, "
            f"{MARGIN_MM:g} mm margins) in either orientation: use a larger --paper or --paper none")
    orient = min(fits, key=lambda o: (fits[o][1], o != "portrait"))
    placed, pages, _ = fits[orient]
    size = (w, h) if orient == "portrait" else (h, w)
    return PageLayout(paper, size, orient, pages, tuple(Placement(t, *p) for t, p in zip(tiles, placed)))


# -- drawing -------------------------------------------------------------------------------

def _page_primitives(layout: PageLayout, page: int, header: str, bar_mm: float) -> list[tuple]:
    """What page ``page`` shows, as ("image", file, x, y, w, h), ("line", x1, y1, x2, y2),
    ("circle", cx, cy, r), ("bar", x, y, w, h) and ("text", x, y, text, size, anchor)."""
    W, H = layout.size_mm
    x0, y0, x1, y1 = layout.printable_mm
    r = TARGET_R_MM
    prims: list[tuple] = []
    for cx, cy in ((x0 + r, y0 + r), (x1 - r, y0 + r), (x0 + r, y1 - r), (x1 - r, y1 - r)):
        prims += [("circle", cx, cy, r), ("line", cx - r - 0.5, cy, cx + r + 0.5, cy),
                  ("line", cx, cy - r - 0.5, cx, cy + r + 0.5)]
    prims.append(("text", x0 + 2 * r + 2, y0 + 4.0, f"{header} — page {page} of {layout.pages}",
                  SMALL_FONT_MM, "start"))
    for p in layout.on_page(page):
        t = p.tile
        x, y, w, h = p.x_mm, p.y_mm, t.width_mm, t.height_mm
        prims.append(("image", t.file, x, y, w, h))
        prims.append(("text", x + w / 2, y - CLEAR_MM - 1.5, t.label, FONT_MM, "middle"))
        g, n = MARK_GAP_MM, MARK_LEN_MM
        for cx, sx in ((x, -1), (x + w, 1)):
            for cy, sy in ((y, -1), (y + h, 1)):
                prims.append(("line", cx + sx * g, cy, cx + sx * (g + n), cy))   # along the edge
                prims.append(("line", cx, cy + sy * g, cx, cy + sy * (g + n)))
    bar_y = y1 - FOOTER_MM + 1.0
    prims.append(("bar", x0, bar_y, bar_mm, 1.5))
    prims.append(("text", x0 + 2 * r + 2, y1 - 1.5,
                  f"bar above: {bar_mm:g} mm (= h). Print at 100 % (no scaling, no fit to page), "
                  "no colour management", SMALL_FONT_MM, "start"))
    return prims


def _svg(layout: PageLayout, prims: list[tuple]) -> str:
    W, H = layout.size_mm
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" xmlns:xlink="http://www.w3.org/1999/xlink" '
           f'width="{W:.3f}mm" height="{H:.3f}mm" viewBox="0 0 {W:.3f} {H:.3f}">',
           f'<rect width="{W:.3f}" height="{H:.3f}" fill="white"/>']
    stroke = f'stroke="black" stroke-width="{LINE_MM:g}" fill="none"'
    for p in prims:
        kind = p[0]
        if kind == "image":
            _, f, x, y, w, h = p
            out.append(f'<image x="{x:.4f}" y="{y:.4f}" width="{w:.4f}" height="{h:.4f}" '
                       f'preserveAspectRatio="none" style="image-rendering:pixelated" '
                       f'href={quoteattr(f)} xlink:href={quoteattr(f)}/>')
        elif kind == "line":
            _, xa, ya, xb, yb = p
            out.append(f'<line x1="{xa:.4f}" y1="{ya:.4f}" x2="{xb:.4f}" y2="{yb:.4f}" {stroke}/>')
        elif kind == "circle":
            _, cx, cy, r = p
            out.append(f'<circle cx="{cx:.4f}" cy="{cy:.4f}" r="{r:.4f}" {stroke}/>')
        elif kind == "bar":
            _, x, y, w, h = p
            out.append(f'<rect x="{x:.4f}" y="{y:.4f}" width="{w:.4f}" height="{h:.4f}" fill="black"/>')
        else:
            _, x, y, text, size, anchor = p
            out.append(f'<text x="{x:.4f}" y="{y:.4f}" font-size="{size:g}" font-family="sans-serif" '
                       f'text-anchor="{anchor}">{escape(text)}</text>')
    out.append("</svg>")
    return "\n".join(out) + "\n"


def _pdf(path: Path, folder: Path, layout: PageLayout, prims: list[tuple]) -> None:
    """The page as a one-page PDF: vector marks and text, each bitmap embedded with its own
    pixels (8-bit grey: the PNG's 16-bit code rounded, round(v/257)) and placed at its true
    size (``interpolation="none"``: matplotlib's vector back ends then embed the array
    unresampled, without the flag that lets viewers smooth it)."""
    # matplotlib takes ≈ 1.5 s to import: loaded only when a page is written
    from matplotlib import rc_context
    from matplotlib.backends.backend_pdf import FigureCanvasPdf
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Rectangle

    W, H = layout.size_mm
    lw = LINE_MM * PT_PER_MM
    # a user's matplotlibrc must not change the page: plain text, embedded TrueType fonts
    # (printer drivers handle them better than Type 3), compressed streams
    with rc_context({"text.usetex": False, "pdf.fonttype": 42, "pdf.compression": 6}):
        fig = Figure(figsize=(W / 25.4, H / 25.4))
        FigureCanvasPdf(fig)
        ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
        ax.set_axis_off()
        ax.set_autoscale_on(False)
        for p in prims:
            kind = p[0]
            if kind == "image":
                _, f, x, y, w, h = p
                code16 = io.read_image(folder / f)[:, :, 0].astype(np.uint32)
                grey = ((code16 + 128) // 257).astype(np.uint8)      # = round(v·255/65535)
                ax.imshow(np.repeat(grey[:, :, None], 3, axis=2), extent=(x, x + w, y + h, y),
                          interpolation="none", origin="upper", aspect="auto")
            elif kind == "line":
                _, xa, ya, xb, yb = p
                ax.plot([xa, xb], [ya, yb], color="black", linewidth=lw, solid_capstyle="butt")
            elif kind == "circle":
                _, cx, cy, r = p
                ax.add_patch(Circle((cx, cy), r, fill=False, edgecolor="black", linewidth=lw))
            elif kind == "bar":
                _, x, y, w, h = p
                ax.add_patch(Rectangle((x, y), w, h, facecolor="black", edgecolor="none"))
            else:
                _, x, y, text, size, anchor = p
                ax.text(x, y, text, fontsize=size * PT_PER_MM, family="sans-serif",
                        ha={"start": "left", "middle": "center"}[anchor], va="baseline")
        ax.set_xlim(0.0, W)
        ax.set_ylim(H, 0.0)
        with io.atomic_path(path) as tmp:
            fig.savefig(tmp, format="pdf", metadata={"Creator": "nearfield", "CreationDate": None})


def write_pages(folder, layout: PageLayout, header: str, bar_mm: float, pdf: bool = True) -> list[dict]:
    """Write every page of ``layout`` into ``folder`` (which holds the tiles' PNGs) as SVG and,
    with ``pdf``, as PDF; returns the page map: per page its files (``pdf`` None when not
    written), size and what it holds where (mm)."""
    folder = Path(folder)
    svgs, pdfs = page_file_names(layout.pages, ".svg"), page_file_names(layout.pages, ".pdf")
    pages = []
    for k in range(1, layout.pages + 1):
        prims = _page_primitives(layout, k, header, bar_mm)
        with io.atomic_path(folder / svgs[k - 1]) as tmp:
            tmp.write_text(_svg(layout, prims))
        here = layout.on_page(k)
        pixels = sum(p.tile.pixels[0] * p.tile.pixels[1] for p in here)
        pdf_name = pdfs[k - 1] if pdf and pixels <= MAX_PDF_PIXELS else None
        if pdf_name:
            _pdf(folder / pdf_name, folder, layout, prims)
        elif pdf:
            warnings.warn(f"{svgs[k - 1]}: no PDF for this page: its bitmaps have "
                          f"{pixels:.3g} pixels (more than {MAX_PDF_PIXELS:.0e}); print the SVG, or "
                          "choose a paper size (--paper A4) to split the set into pages", stacklevel=2)
        entry = {"number": k, "svg": svgs[k - 1], "pdf": pdf_name,
                 "size_mm": [layout.size_mm[0], layout.size_mm[1]], "slides": []}
        for p in here:
            rect = {"x_mm": p.x_mm, "y_mm": p.y_mm, "width_mm": p.tile.width_mm,
                    "height_mm": p.tile.height_mm}
            if p.tile.kind == "slide":
                entry["slides"].append({"index": list(p.tile.index), "sign": p.tile.sign,
                                        "file": p.tile.file, **rect})
            else:
                entry[p.tile.kind] = {"file": p.tile.file, **rect}
        pages.append(entry)
    return pages

