"""Printable calibration targets of a setup-B rig: the ChArUco board that calibrates the
camera's intrinsics and the ArUco registration markers mounted on the screen, as true-size
vector sheets (PDF, SVG) with the JSON files that describe them.

Sheets
------
A sheet is a matplotlib figure whose size in inches is the paper's, with one axes spanning
the page in millimetres: origin at the page's top-left corner, x to the right, y down. One
millimetre on paper is one millimetre in the PDF/SVG and ``dpi/25.4`` pixels in a raster
of the same figure (:func:`render_sheet`, :meth:`Sheet.raster_transform`). Squares and
marker cells are filled rectangles — one compound path per board part or marker, so cells
that touch leave no seam — never a bitmap. Every sheet has a 100 mm scale bar and keeps a
10 mm printer-safe border.

* ChArUco sheet: the board centred on the page, its description (dictionary, squares,
  square and marker lengths, marker ids, chessboard layout) and printing notes.
* Registration sheets: the markers of :func:`nearfield.camera.registration_markers` (the
  layout the simulator renders too), each at true size in a cut-out cell with its id, its
  centre on the screen, tick marks on its centre lines and arrows for the screen's +x and +y
  axes; as many cells per sheet as fit. Printed upright, a marker's right is the screen's
  +x and its down is the screen's +y, seen from the source side (where the camera stands);
  that is the orientation in which the marker's ArUco corners (top-left, top-right,
  bottom-right, bottom-left) land on the corners that ``registration.json`` lists.

Files (:meth:`TargetSet.write`)
-------------------------------
* ``charuco.json``: {"format": "nearfield-charuco-board", "version": 1, "board":
  {squares_x, squares_y, square_length [m], marker_length [m], dictionary, legacy_pattern}
  — the keys a dataset's ``calibration.charuco.board`` takes —, "corners": [[x, y] [m] of
  ChArUco corner id 0, 1, …] in OpenCV's board frame (origin at the board's outer top-left
  corner as printed, x to the right, y down the sheet), "sheet": the paper, its size and
  where the board frame's origin lies on it [mm]}.
* ``registration.json``: {"format": "nearfield-registration-markers", "version": 1,
  "dictionary", "plane_z": z_M [m], "markers": {"id": [[x, y] × 4] [m] on the screen plane,
  ArUco corner order}, "screen_extent" [[x0, x1], [y0, y1]] [m], "marker_size" [m], "sheets":
  [{"file": stem, "markers": [ids]}]} — dictionary, plane_z and markers mean what they mean
  in a dataset's ``calibration.registration`` block.

OpenCV ≥ 4.6 lays out the chessboard of a board with an even number of rows differently
from older OpenCV and calib.io (the *legacy* pattern: top-left square white instead of
black). The sheet and charuco.json say which one a board uses.
"""
from __future__ import annotations

import inspect
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path

import cv2
import numpy as np
from matplotlib import rc_context
from matplotlib.figure import Figure
from matplotlib.patches import PathPatch, Rectangle
from matplotlib.path import Path as MplPath

from nearfield import io
from nearfield.camera import (aruco_dictionary, charuco_board, check_extent, check_number,
                              default_marker_size, registration_markers)
from nearfield.errors import ConfigError
from nearfield.filterpages import PAPERS, SHEET_FORMATS

__all__ = ["PAPERS", "FORMATS", "BOARD_FIELDS", "CHARUCO_FORMAT", "REGISTRATION_FORMAT",
           "MARGIN_MM", "SCALE_BAR_MM", "Sheet", "TargetSet", "board_description",
           "charuco_sheet", "charuco_document", "registration_layout", "registration_sheets",
           "registration_document", "plan_targets", "render_sheet", "save_sheet", "paper_size"]

#: the papers ``paper="auto"`` tries, in this order: the first that holds every sheet
AUTO_PAPERS = ("A4", "A3")
FORMATS = SHEET_FORMATS
#: the keys of a board description, in charuco_board's order (process.targets.BOARD_KEYS)
BOARD_FIELDS = ("squares_x", "squares_y", "square_length", "marker_length", "dictionary",
                "legacy_pattern")
CHARUCO_FORMAT = "nearfield-charuco-board"
REGISTRATION_FORMAT = "nearfield-registration-markers"
VERSION = 1

#: printer-safe border on every side [mm]: most printers leave 3–6 mm unprinted
MARGIN_MM = 10.0
#: white space kept between a target and any text or line [mm]
QUIET_MM = 5.0
#: length of the scale bar [mm] (fits the narrowest paper's printable width, 190 mm)
SCALE_BAR_MM = 100.0
_BAR_HEIGHT_MM = 2.0
#: the scale bar, its ticks and its label take this much of the page's foot [mm]
_BAR_BLOCK_MM = 10.0
#: text: title and body sizes [pt] and their line pitch [mm] (1 pt = 25.4/72 mm)
_TITLE_PT, _BODY_PT = 10.0, 7.5
_TITLE_LINE_MM, _BODY_LINE_MM = 5.5, 3.9
#: the ChArUco sheet's header: a title and three lines of description [mm]
_CHARUCO_HEADER_MM = _TITLE_LINE_MM + 3 * _BODY_LINE_MM + 1.0
#: the registration sheets' header: three lines [mm]
_REGISTRATION_HEADER_MM = 3 * _BODY_LINE_MM + 2.0
#: a registration cell: centre-line ticks, the label block (axis arrows beside six text lines)
_TICK_MM = 6.0
_ARROW_MM = 16.0
_GLYPH_W_MM = 28.0
_TEXT_W_MM = 62.0
_LABEL_H_MM = 6 * _BODY_LINE_MM + 2.0
_INK = "black"


def paper_size(paper: str, orientation: str = "portrait") -> tuple[float, float]:
    """(width, height) [mm] of a paper of :data:`PAPERS` in ``orientation``."""
    name = _paper_name(paper)
    w, h = PAPERS[name]
    if orientation not in ("portrait", "landscape"):
        raise ConfigError(f"orientation must be portrait or landscape, got {orientation!r}")
    return (w, h) if orientation == "portrait" else (h, w)


def _paper_name(paper, *, auto=False) -> str:
    names = {k.lower(): k for k in PAPERS}
    if auto:
        names["auto"] = "auto"
    if not isinstance(paper, str) or paper.lower() not in names:
        raise ConfigError(f"paper must be one of {', '.join(names.values())}, got {paper!r}")
    return names[paper.lower()]


def _mm(metres: float) -> str:
    """A length in metres as millimetres, up to 3 decimals, no trailing zeros."""
    return f"{metres * 1e3:.3f}".rstrip("0").rstrip(".")


def _size(w: float, h: float) -> str:
    return f"{w:.4g} × {h:.4g} mm"


# --------------------------------------------------------------------------------------
# sheets
# --------------------------------------------------------------------------------------

@dataclass
class Sheet:
    """One printable page.

    figure: the matplotlib figure (paper-sized, data units millimetres, y down);
    kind: "charuco" or "registration"; paper, orientation, size_mm (width, height) as
    printed; scale_bar_mm: (x0, y0, x1, y1) of the scale bar's rectangle on the page [mm];
    board_origin_mm: where the board frame's origin lies on the page (ChArUco sheets);
    marker_centres_mm / marker_cells_mm: each marker's centre and its cut-out cell
    (x0, y0, x1, y1) on the page (registration sheets)."""

    figure: Figure
    kind: str
    paper: str
    orientation: str
    size_mm: tuple[float, float]
    scale_bar_mm: tuple[float, float, float, float]
    board_origin_mm: tuple[float, float] | None = None
    marker_centres_mm: dict[int, tuple[float, float]] = field(default_factory=dict)
    marker_cells_mm: dict[int, tuple[float, float, float, float]] = field(default_factory=dict)

    def raster_shape(self, dpi: float) -> tuple[int, int]:
        """(rows, columns) of :func:`render_sheet` at ``dpi``: matplotlib's Agg canvas
        truncates the page's size in pixels to whole pixels."""
        s = float(dpi) / 25.4
        return int(self.size_mm[1] * s), int(self.size_mm[0] * s)

    def raster_transform(self, dpi: float) -> np.ndarray:
        """3×3 map from page millimetres (x, y, 1) to pixel coordinates (u, v) of
        :func:`render_sheet` at ``dpi`` (OpenCV's convention: pixel (r, c) is centred at
        (u, v) = (c, r)). Agg draws the page's top edge at row −(H·s − rows) with
        s = dpi/25.4 px per mm, since it counts rows from the truncated canvas's bottom."""
        s = float(dpi) / 25.4
        rows = self.raster_shape(dpi)[0]
        return np.array([[s, 0.0, -0.5], [0.0, s, -0.5 - (self.size_mm[1] * s - rows)], [0.0, 0.0, 1.0]])


def _new_page(paper: str, orientation: str):
    w, h = paper_size(paper, orientation)
    fig = Figure(figsize=(w / 25.4, h / 25.4), facecolor="white")
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.set_xlim(0.0, w)
    ax.set_ylim(h, 0.0)
    ax.set_autoscale_on(False)
    ax.set_axis_off()
    ax.set_facecolor("white")
    return fig, ax, w, h


def _rects_path(rects) -> MplPath:
    """One compound path of axis-aligned rectangles (x, y, w, h), all wound the same way so
    the nonzero fill of abutting rectangles is their union."""
    verts, codes = [], []
    for x, y, w, h in rects:
        verts += [(x, y), (x + w, y), (x + w, y + h), (x, y + h), (x, y)]
        codes += [MplPath.MOVETO, MplPath.LINETO, MplPath.LINETO, MplPath.LINETO, MplPath.CLOSEPOLY]
    path = MplPath(np.asarray(verts, np.float64).reshape(-1, 2), codes)
    path.should_simplify = False
    return path


def _fill(ax, rects, gid: str) -> None:
    """Filled black rectangles, exact (no pixel snapping, no path simplification)."""
    if not rects:
        return
    patch = PathPatch(_rects_path(rects), facecolor=_INK, edgecolor="none", linewidth=0.0,
                      antialiased=True, snap=False)
    patch.set_gid(gid)
    ax.add_artist(patch)           # the page's limits are fixed: no data-limit update needed


def _marker_bits(dictionary, marker_id: int) -> np.ndarray:
    """(n+2, n+2) bool, True = black cell, row 0 the marker's top: the marker with its
    one-cell black border (OpenCV draws one pixel per cell at this size)."""
    n = dictionary.markerSize
    img = cv2.aruco.generateImageMarker(dictionary, int(marker_id), n + 2, borderBits=1)
    return np.asarray(img) < 128


def _marker_rects(bits: np.ndarray, x0: float, y0: float, cw: float, ch: float):
    """Black runs of each row of ``bits`` as rectangles, the marker's top-left at (x0, y0),
    cells cw × ch [mm]."""
    rects = []
    for r, row in enumerate(bits):
        c = 0
        while c < len(row):
            if row[c]:
                e = c
                while e < len(row) and row[e]:
                    e += 1
                rects.append((x0 + c * cw, y0 + r * ch, (e - c) * cw, ch))
                c = e
            else:
                c += 1
    return rects


def _text(ax, x, y, s, *, size=_BODY_PT, weight="normal", gid=None, ha="left", va="top"):
    t = ax.text(x, y, s, fontsize=size, fontweight=weight, ha=ha, va=va, color=_INK,
                family="DejaVu Sans")
    if gid:
        t.set_gid(gid)
    return t


def _scale_bar(ax, x0: float, y0: float) -> tuple[float, float, float, float]:
    """A SCALE_BAR_MM × 2 mm black bar at (x0, y0) (its top-left), 10 mm ticks under it and
    its label; returns the bar's rectangle (x0, y0, x1, y1) [mm]."""
    _fill(ax, [(x0, y0, SCALE_BAR_MM, _BAR_HEIGHT_MM)], "scale-bar")
    n = int(round(SCALE_BAR_MM / 10.0))
    tw = 0.25
    ticks = [(x0 + 10.0 * k - (tw if k == n else 0.0 if k == 0 else tw / 2), y0 + _BAR_HEIGHT_MM, tw,
              1.5 if k % 5 else 2.5) for k in range(n + 1)]
    _fill(ax, ticks, "scale-ticks")
    _text(ax, x0 + SCALE_BAR_MM + 3.0, y0 + 0.5 * _BAR_HEIGHT_MM,
          f"{SCALE_BAR_MM:g} mm: check this bar with a ruler", va="center", gid="scale-label")
    return x0, y0, x0 + SCALE_BAR_MM, y0 + _BAR_HEIGHT_MM


def _bar_origin(h: float) -> tuple[float, float]:
    return MARGIN_MM, h - MARGIN_MM - _BAR_BLOCK_MM + 1.0


# --------------------------------------------------------------------------------------
# ChArUco board
# --------------------------------------------------------------------------------------

def _board_defaults() -> dict:
    sig = inspect.signature(charuco_board)
    return {k: sig.parameters[k].default for k in BOARD_FIELDS}


def board_description(board: Mapping | None = None, **values) -> dict:
    """A complete, checked board description {squares_x, squares_y, square_length [m],
    marker_length [m], dictionary, legacy_pattern} from a partial one (``board`` and/or
    keyword values; missing keys take :func:`nearfield.camera.charuco_board`'s defaults).
    ConfigError for an unknown key or a value charuco_board refuses."""
    given = dict(board or {})
    given.update(values)
    extra = sorted(set(given) - set(BOARD_FIELDS))
    if extra:
        raise ConfigError(f"board: unknown key {extra[0]!r} (expected {', '.join(BOARD_FIELDS)})")
    desc = {**_board_defaults(), **given}
    charuco_board(**desc)          # every value checked, one-line ConfigError naming it
    return {"squares_x": int(desc["squares_x"]), "squares_y": int(desc["squares_y"]),
            "square_length": float(desc["square_length"]), "marker_length": float(desc["marker_length"]),
            "dictionary": str(desc["dictionary"]), "legacy_pattern": bool(desc["legacy_pattern"])}


def _board_geometry(desc: dict):
    """(board, black squares [(row, col)], markers [(id, row, col)]) of a description: the
    white squares are those OpenCV puts markers in, the others are black."""
    board, _, _ = charuco_board(**desc)
    sx, sy = desc["squares_x"], desc["squares_y"]
    L = desc["square_length"]
    obj = np.asarray(board.getObjPoints(), np.float64).reshape(-1, 4, 3)
    ids = np.asarray(board.getIds()).ravel()
    markers = []
    for mid, c in zip(ids, obj):
        cx, cy = c[:, :2].mean(axis=0) / L
        markers.append((int(mid), int(math.floor(cy)), int(math.floor(cx))))
    white = {(r, c) for _, r, c in markers}
    black = [(r, c) for r in range(sy) for c in range(sx) if (r, c) not in white]
    return board, black, markers


def _layout_text(desc: dict, ids) -> list[str]:
    sx, sy = desc["squares_x"], desc["squares_y"]
    legacy = desc["legacy_pattern"]
    if sy % 2:
        layout = (f"chessboard layout: the same in OpenCV ≥ 4.6 and the legacy one (odd row count); "
                  f"legacy_pattern = {str(legacy).lower()}")
    elif legacy:
        layout = ("chessboard layout: LEGACY (OpenCV < 4.6, calib.io), top-left square white; "
                  "legacy_pattern = true")
    else:
        layout = "chessboard layout: OpenCV ≥ 4.6, top-left square black; legacy_pattern = false"
    return [f"{sx} × {sy} squares of {_mm(desc['square_length'])} mm, markers {_mm(desc['marker_length'])} mm, "
            f"{desc['dictionary']}, marker ids {min(ids)}–{max(ids)}", layout]


def _charuco_needs(desc: dict) -> tuple[float, float, float, float]:
    """(board width, board height, page width needed, page height needed) [mm]."""
    bw, bh = desc["squares_x"] * desc["square_length"] * 1e3, desc["squares_y"] * desc["square_length"] * 1e3
    return (bw, bh, bw + 2 * QUIET_MM + 2 * MARGIN_MM,
            bh + 2 * QUIET_MM + 2 * MARGIN_MM + _CHARUCO_HEADER_MM + _BAR_BLOCK_MM)


def _orientations(need_w: float, need_h: float, paper: str, prefer_landscape: bool):
    """The orientations of ``paper`` whose page holds need_w × need_h mm, preferred first."""
    order = ("landscape", "portrait") if prefer_landscape else ("portrait", "landscape")
    return [o for o in order if paper_size(paper, o)[0] >= need_w and paper_size(paper, o)[1] >= need_h]


class _DoesNotFit(ConfigError):
    """A target larger than the paper; remembers what and how much page it needs, so that
    ``paper="auto"`` can name every paper it tried."""

    def __init__(self, what: str, need_w: float, need_h: float, papers):
        self.what, self.need, self.papers = what, (need_w, need_h), tuple(papers)
        sizes = ", ".join(f"{p} ({_size(*PAPERS[p])})" for p in self.papers)
        super().__init__(f"{what} needs a page of {_size(need_w, need_h)} (with its labels and "
                         f"{MARGIN_MM:g} mm margins), larger than {sizes} in either orientation")


def charuco_sheet(board: Mapping, paper: str = "A4") -> Sheet:
    """The printable sheet of a ChArUco board description (see :func:`board_description`)
    on ``paper`` (:data:`PAPERS`), in the orientation that holds it (landscape first for a
    board wider than tall). ConfigError naming both sizes when it does not fit."""
    desc = board_description(board)
    paper = _paper_name(paper)
    bw, bh, need_w, need_h = _charuco_needs(desc)
    fits = _orientations(need_w, need_h, paper, bw > bh)
    if not fits:
        raise _DoesNotFit(f"ChArUco board {desc['squares_x']}×{desc['squares_y']} of {_mm(desc['square_length'])} mm "
                      f"squares ({_size(bw, bh)})", need_w, need_h, [paper])
    orientation = fits[0]
    fig, ax, w, h = _new_page(paper, orientation)
    board_obj, black, markers = _board_geometry(desc)
    L, m = desc["square_length"] * 1e3, desc["marker_length"] * 1e3
    top = MARGIN_MM + _CHARUCO_HEADER_MM
    free = h - MARGIN_MM - _BAR_BLOCK_MM - top
    bx, by = 0.5 * (w - bw), top + 0.5 * (free - bh)
    _fill(ax, [(bx + c * L, by + r * L, L, L) for r, c in black], "charuco-squares")
    d = board_obj.getDictionary()
    n = d.markerSize + 2
    off = 0.5 * (L - m)
    for mid, r, c in markers:
        _fill(ax, _marker_rects(_marker_bits(d, mid), bx + c * L + off, by + r * L + off, m / n, m / n),
              f"charuco-marker-{mid}")
    ids = [mid for mid, _, _ in markers]
    y = MARGIN_MM
    _text(ax, MARGIN_MM, y, "ChArUco calibration board (camera intrinsics)", size=_TITLE_PT, weight="bold")
    y += _TITLE_LINE_MM
    lines = _layout_text(desc, ids) + [f"{paper} {orientation}: print at 100 % (no 'fit to page') on matte "
                                       f"paper, mount perfectly flat; the bar below must measure "
                                       f"{SCALE_BAR_MM:g} mm"]
    for k, line in enumerate(lines):
        _text(ax, MARGIN_MM, y, line, gid=f"charuco-text-{k}")
        y += _BODY_LINE_MM
    bar = _scale_bar(ax, *_bar_origin(h))
    return Sheet(fig, "charuco", paper, orientation, (w, h), bar, board_origin_mm=(bx, by))


def charuco_document(board: Mapping, sheet: Sheet | None = None) -> dict:
    """charuco.json of a board description: format, version, the complete board block, the
    ChArUco corners [[x, y] m] by id in OpenCV's board frame and, given the sheet, where it
    is printed."""
    desc = board_description(board)
    sx, sy, L = desc["squares_x"], desc["squares_y"], desc["square_length"]
    corners = [[(c + 1) * L, (r + 1) * L] for r in range(sy - 1) for c in range(sx - 1)]
    doc = {"format": CHARUCO_FORMAT, "version": VERSION, "board": desc, "corners": corners}
    if sheet is not None:
        doc["sheet"] = {"paper": sheet.paper, "orientation": sheet.orientation,
                        "size_mm": list(sheet.size_mm), "board_origin_mm": list(sheet.board_origin_mm),
                        "scale_bar_mm": SCALE_BAR_MM}
    return doc


# --------------------------------------------------------------------------------------
# registration markers
# --------------------------------------------------------------------------------------

def registration_layout(screen_extent, plane_z: float, n: int = 4, dictionary: str = "DICT_4X4_50",
                        marker_size: float | None = None) -> dict[int, np.ndarray]:
    """{id: (4, 2) corners (x, y) [m] on the screen plane, ArUco order} of
    :func:`nearfield.camera.registration_markers` (``marker_size`` default
    :func:`nearfield.camera.default_marker_size`)."""
    _, _, corners = registration_markers(screen_extent, plane_z, n, dictionary, marker_size)
    return {int(k): np.asarray(v, np.float64)[:, :2] for k, v in corners.items()}


def _marker_rect_mm(c: np.ndarray) -> tuple[float, float, float, float]:
    """(x centre, y centre, width, height) [mm] of a marker from its ArUco-ordered corners;
    top-left → top-right must run along +x and top-left → bottom-left along +y (a marker
    printed upright, seen from the source side)."""
    c = np.asarray(c, np.float64) * 1e3
    wx, hy = c[1, 0] - c[0, 0], c[3, 1] - c[0, 1]
    if not (wx > 0 and hy > 0 and np.allclose(c[1, 1], c[0, 1]) and np.allclose(c[3, 0], c[0, 0])
            and np.allclose(c[2], [c[1, 0], c[3, 1]])):
        raise ConfigError("registration marker corners must form an axis-aligned square with its top "
                          "edge along +x and its left edge along +y (a camera on the source side)")
    return float(c[:, 0].mean()), float(c[:, 1].mean()), float(wx), float(hy)


def _cell_size(markers: Mapping, dictionary) -> tuple[float, float, float]:
    """(cell width, cell height, pad) [mm] of the registration cells: pad = quiet zone (a
    marker cell, at least QUIET_MM) + centre-line ticks + 1 mm, on each side of the marker."""
    n = dictionary.markerSize + 2
    rects = [_marker_rect_mm(c) for c in markers.values()]
    mw, mh = max(r[2] for r in rects), max(r[3] for r in rects)
    quiet = max(QUIET_MM, min(mw, mh) / n)
    pad = quiet + _TICK_MM + 1.0
    return max(mw + 2 * pad, _GLYPH_W_MM + _TEXT_W_MM), mh + 2 * pad + _LABEL_H_MM, pad


def _per_sheet(paper: str, cw: float, ch: float):
    """[(orientation, columns, rows)] of ``paper`` by cells per sheet, most first (ties: portrait)."""
    out = []
    for o in ("portrait", "landscape"):
        w, h = paper_size(paper, o)
        cols = int((w - 2 * MARGIN_MM) // cw)
        rows = int((h - 2 * MARGIN_MM - _REGISTRATION_HEADER_MM - _BAR_BLOCK_MM) // ch)
        out.append((o, cols, rows))
    return sorted(out, key=lambda t: -(t[1] * t[2]))


def _draw_marker_cell(ax, x0, y0, cw, pad, mid, corners, dictionary, dict_name, plane_z):
    xc, yc, mw, mh = _marker_rect_mm(corners)
    n = dictionary.markerSize + 2
    mx, my = x0 + 0.5 * (cw - mw), y0 + pad
    _fill(ax, _marker_rects(_marker_bits(dictionary, mid), mx, my, mw / n, mh / n), f"marker-{mid}")
    pcx, pcy = mx + 0.5 * mw, my + 0.5 * mh
    quiet = pad - _TICK_MM - 1.0
    tw = 0.3
    ticks = [(pcx - tw / 2, my - quiet - _TICK_MM, tw, _TICK_MM),
             (pcx - tw / 2, my + mh + quiet, tw, _TICK_MM),
             (mx - quiet - _TICK_MM, pcy - tw / 2, _TICK_MM, tw),
             (mx + mw + quiet, pcy - tw / 2, _TICK_MM, tw)]
    _fill(ax, ticks, f"ticks-{mid}")
    ly = my + mh + pad
    ox, oy = x0 + 4.0, ly + 3.0
    for axis, tip, label_at, ha, va in (("x", (ox + _ARROW_MM, oy), (ox + _ARROW_MM + 1.0, oy), "left", "center"),
                                        ("y", (ox, oy + _ARROW_MM), (ox, oy + _ARROW_MM + 0.5), "center", "top")):
        a = ax.annotate("", xy=tip, xytext=(ox, oy), arrowprops=dict(arrowstyle="-|>", color=_INK, lw=0.8,
                                                                     shrinkA=0.0, shrinkB=0.0))
        a.set_gid(f"axis-{axis}-{mid}")
        _text(ax, *label_at, f"+{axis}", size=_BODY_PT, weight="bold", ha=ha, va=va)
    tx = x0 + _GLYPH_W_MM
    lines = [(f"marker {mid} · {dict_name}", "bold", None),
             (f"size {mw:.1f} × {mh:.1f} mm", "normal", None),
             ("centre on the screen:", "normal", None),
             (f"x = {xc:+.2f} mm, y = {yc:+.2f} mm".replace("-", "−"), "bold", f"centre-{mid}"),
             (f"screen plane z = {plane_z * 1e3:.1f} mm", "normal", None),
             ("arrows: the screen's +x and +y axes", "normal", None)]
    for k, (line, weight, gid) in enumerate(lines):
        _text(ax, tx, ly + k * _BODY_LINE_MM, line, weight=weight, gid=gid)
    dash = Rectangle((x0, y0), cw, my + mh + pad + _LABEL_H_MM - y0, fill=False, edgecolor="0.6",
                     linewidth=0.4, linestyle=(0, (3.0, 2.0)), snap=False)
    dash.set_gid(f"cut-{mid}")
    ax.add_artist(dash)
    return (pcx, pcy), (x0, y0, x0 + cw, my + mh + pad + _LABEL_H_MM)


def registration_sheets(markers: Mapping, plane_z: float, dictionary: str = "DICT_4X4_50",
                        paper: str = "A4") -> list[Sheet]:
    """Printable sheets of registration markers {id: (4, 2) corners [m], ArUco order} (as
    :func:`registration_layout` gives): one cut-out cell per marker, as many cells per sheet
    as ``paper`` holds in its better orientation. ConfigError naming the sizes when not even
    one fits."""
    if not isinstance(markers, Mapping) or not markers:
        raise ConfigError("registration markers must be a non-empty mapping id → 4 corners")
    d = aruco_dictionary(dictionary, "markers.dictionary")
    plane_z = check_number("plane", "z", plane_z)
    paper = _paper_name(paper)
    table = {int(k): np.asarray(v, np.float64)[:, :2] for k, v in sorted(markers.items(), key=lambda kv: int(kv[0]))}
    cw, ch, pad = _cell_size(table, d)
    (orientation, cols, rows), *_ = _per_sheet(paper, cw, ch)
    if cols * rows == 0:
        mw = max(_marker_rect_mm(c)[2] for c in table.values())
        raise _DoesNotFit(f"a registration marker of {mw:.4g} mm", cw + 2 * MARGIN_MM,
                      ch + 2 * MARGIN_MM + _REGISTRATION_HEADER_MM + _BAR_BLOCK_MM, [paper])
    per = cols * rows
    ids = list(table)
    chunks = [ids[k:k + per] for k in range(0, len(ids), per)]
    sheets = []
    for s, chunk in enumerate(chunks):
        fig, ax, w, h = _new_page(paper, orientation)
        used_cols = min(cols, len(chunk))
        used_rows = int(math.ceil(len(chunk) / used_cols))
        gx = 0.5 * (w - used_cols * cw)
        top = MARGIN_MM + _REGISTRATION_HEADER_MM
        gy = top + 0.5 * (h - MARGIN_MM - _BAR_BLOCK_MM - top - used_rows * ch)
        header = [(f"Registration markers for the screen · sheet {s + 1} of {len(chunks)} · {dictionary} · "
                   f"{paper} {orientation}", "bold"),
                  ("print at 100 % (no 'fit to page') on matte paper; cut along the dashed lines", "normal"),
                  ("mount flat on the screen, printed side towards the source, centre as stated, arrows "
                   "along the screen's axes", "normal")]
        for k, (line, weight) in enumerate(header):
            _text(ax, MARGIN_MM, MARGIN_MM + k * _BODY_LINE_MM, line, weight=weight)
        sheet = Sheet(fig, "registration", paper, orientation, (w, h), _scale_bar(ax, *_bar_origin(h)))
        for k, mid in enumerate(chunk):
            r, c = divmod(k, used_cols)
            centre, cell = _draw_marker_cell(ax, gx + c * cw, gy + r * ch, cw, pad, mid, table[mid], d,
                                             dictionary, plane_z)
            sheet.marker_centres_mm[mid] = centre
            sheet.marker_cells_mm[mid] = cell
        sheets.append(sheet)
    return sheets


def registration_document(markers: Mapping, plane_z: float, dictionary: str, *, screen_extent=None,
                          marker_size: float | None = None, sheets=None) -> dict:
    """registration.json: format, version, dictionary, plane_z [m] and the markers {"id":
    [[x, y] × 4] [m]} as a dataset's calibration.registration block holds them, plus the
    screen region and marker size they were laid out for and which sheet (file stem) holds
    which markers."""
    doc = {"format": REGISTRATION_FORMAT, "version": VERSION, "dictionary": dictionary,
           "plane_z": float(plane_z),
           "markers": {str(int(k)): np.asarray(v, np.float64)[:, :2].tolist()
                       for k, v in sorted(markers.items(), key=lambda kv: int(kv[0]))}}
    if screen_extent is not None:
        x0, x1, y0, y1 = check_extent(screen_extent, "screen_extent")
        doc["screen_extent"] = [[x0, x1], [y0, y1]]
    if marker_size is not None:
        doc["marker_size"] = float(marker_size)
    if sheets is not None:
        doc["sheets"] = [{"file": stem, "markers": sorted(sh.marker_centres_mm)} for stem, sh in sheets]
    return doc


# --------------------------------------------------------------------------------------
# rasters and files
# --------------------------------------------------------------------------------------

def render_sheet(sheet: Sheet, dpi: float = 300.0) -> np.ndarray:
    """The sheet rendered by matplotlib's Agg at ``dpi``: (rows, columns) uint8 grey,
    255 = paper white, 0 = ink, antialiased by area coverage (the sheets use greys only, so
    the red channel is the grey). Pixel coordinates relate to page millimetres by
    :meth:`Sheet.raster_transform`."""
    dpi = check_number("render", "dpi", dpi, positive=True)
    buf = BytesIO()
    sheet.figure.savefig(buf, format="rgba", dpi=dpi, facecolor="white")
    rows, cols = sheet.raster_shape(dpi)
    a = np.frombuffer(buf.getvalue(), np.uint8)
    if a.size != rows * cols * 4:
        raise ConfigError(f"render: {a.size // 4} pixels from Agg, expected {rows} × {cols} at {dpi:g} dpi")
    return np.ascontiguousarray(a.reshape(rows, cols, 4)[..., 0])


def save_sheet(sheet: Sheet, path, fmt: str | None = None) -> Path:
    """Write a sheet as vector PDF or SVG (``fmt``, default from the suffix) atomically:
    page size = the paper's, no creation date (equal sheets give equal files)."""
    path = Path(path)
    fmt = (fmt or path.suffix.lstrip(".")).lower()
    if fmt not in FORMATS:
        raise ConfigError(f"format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    title = "ChArUco board" if sheet.kind == "charuco" else "registration markers"
    meta = ({"Title": f"nearfield {title}", "Creator": "nearfield", "CreationDate": None} if fmt == "pdf"
            else {"Title": f"nearfield {title}", "Creator": "nearfield", "Date": None})
    with rc_context({"svg.hashsalt": "nearfield-targets", "svg.fonttype": "path"}):
        with io.atomic_path(path) as tmp:
            sheet.figure.savefig(tmp, format=fmt, metadata=meta, facecolor="white")
    return path


@dataclass
class TargetSet:
    """Everything :func:`plan_targets` laid out, checked and drawn, not yet written."""

    paper: str
    charuco: Sheet
    charuco_doc: dict
    registration: list[Sheet]
    registration_doc: dict | None

    def write(self, output, formats=("pdf",)) -> list[tuple[Path, str]]:
        """Write the sheets in ``formats`` and the JSON files into the folder ``output``,
        each atomically; returns [(path, what it is)] in the order written. Sheets of the
        same kind that an earlier run left there and this one does not rewrite (another
        format, a registration sheet number beyond this layout's) are removed afterwards and
        listed as such, so that every sheet in the folder matches its JSON file."""
        formats = _formats(formats)
        out = Path(output)
        written = []
        desc = self.charuco_doc["board"]
        what = (f"ChArUco board {desc['squares_x']}×{desc['squares_y']}, {_mm(desc['square_length'])} mm squares, "
                f"{self.charuco.paper} {self.charuco.orientation}")
        for fmt in formats:
            written.append((save_sheet(self.charuco, out / f"charuco.{fmt}", fmt), what))
        io.write_json(out / "charuco.json", self.charuco_doc)
        written.append((out / "charuco.json", "ChArUco board description and corners [m]"))
        if self.registration_doc is not None:
            for k, sheet in enumerate(self.registration):
                ids = ", ".join(str(i) for i in sorted(sheet.marker_centres_mm))
                for fmt in formats:
                    written.append((save_sheet(sheet, out / f"registration_{k + 1}.{fmt}", fmt),
                                    f"registration marker(s) {ids}, {sheet.paper} {sheet.orientation}"))
            io.write_json(out / "registration.json", self.registration_doc)
            written.append((out / "registration.json", "registration marker corners on the screen [m]"))
        keep = {p.name for p, _ in written}
        stale = [out / f"charuco.{fmt}" for fmt in FORMATS]
        if self.registration_doc is not None:
            stale += [p for p in sorted(out.iterdir()) if _REGISTRATION_SHEET.fullmatch(p.name)]
        for p in stale:
            if p.name not in keep and p.is_file():
                p.unlink()
                written.append((p, "removed: a sheet of an earlier layout"))
        return written


_REGISTRATION_SHEET = re.compile(rf"registration_[0-9]+\.(?:{'|'.join(FORMATS)})")


def _formats(formats) -> tuple[str, ...]:
    if isinstance(formats, str):
        formats = (formats,)
    formats = tuple(str(f).lower() for f in formats)
    bad = [f for f in formats if f not in FORMATS]
    if bad or not formats:
        raise ConfigError(f"format must be one of {', '.join(FORMATS)}, got {bad[0] if bad else 'none'!r}")
    return formats


def plan_targets(board: Mapping | None = None, *, screen=None, plane_z: float | None = None,
                 n_markers: int = 4, marker_dictionary: str | None = None,
                 marker_size: float | None = None, paper: str = "auto") -> TargetSet:
    """Check and lay out every target before anything is written.

    board: a (partial) board description (:func:`board_description`). screen: the screen
    region ((x0, x1), (y0, y1)) [m] the registration markers frame; without it only the
    ChArUco board is made. plane_z: the screen plane's z [m] (needed with ``screen``).
    n_markers (1–8), marker_dictionary (default: the board's), marker_size [m] (default
    :func:`nearfield.camera.default_marker_size`) as :func:`registration_layout`. paper: a
    name of :data:`PAPERS` or "auto" (the first of :data:`AUTO_PAPERS` that holds every
    sheet). One-line ConfigError naming the key or the sizes otherwise."""
    desc = board_description(board)
    name = _paper_name(paper, auto=True)
    markers = size = None
    dictionary = desc["dictionary"] if marker_dictionary is None else marker_dictionary
    if screen is not None:
        if plane_z is None:
            raise ConfigError("plane_z: the screen plane's z [m] is needed for registration.json")
        plane_z = check_number("plane", "z", plane_z)
        size = (default_marker_size(screen) if marker_size is None
                else check_number("markers", "marker_size", marker_size, positive=True))
        markers = registration_layout(screen, plane_z, n_markers, dictionary, size)
    candidates = AUTO_PAPERS if name == "auto" else (name,)
    for k, p in enumerate(candidates):
        try:
            sheet = charuco_sheet(desc, p)
            regs = registration_sheets(markers, plane_z, dictionary, p) if markers is not None else []
            break
        except _DoesNotFit as e:
            if k + 1 == len(candidates):
                raise _DoesNotFit(e.what, *e.need, candidates) from None
    reg_doc = None
    if markers is not None:
        reg_doc = registration_document(markers, plane_z, dictionary, screen_extent=screen, marker_size=size,
                                        sheets=[(f"registration_{k + 1}", s) for k, s in enumerate(regs)])
    return TargetSet(sheet.paper, sheet, charuco_document(desc, sheet), regs, reg_doc)
