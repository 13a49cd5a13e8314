"""Printable calibration targets (nearfield/targets.py, the `targets` command in
app/cli_targets.py): true page sizes, the scale bar's length, what the sheets print, the
JSON files, refusals in one line. Detection of the printed targets: tests/process/test_targets_detect.py."""
from __future__ import annotations

import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from click.testing import CliRunner
from matplotlib.backends.backend_agg import FigureCanvasAgg

from nearfield import io
from nearfield.app.cli_targets import parse_screen, targets
from nearfield.camera import charuco_board, registration_markers
from nearfield.errors import ConfigError
from nearfield.process.targets import BOARD_KEYS, board_from_description
from nearfield.targets import (BOARD_FIELDS, MARGIN_MM, PAPERS, SCALE_BAR_MM, board_description,
                               charuco_document, charuco_sheet, plan_targets, registration_layout,
                               registration_sheets, render_sheet, save_sheet)

PT = 25.4 / 72                       # mm per PostScript point (PDF and matplotlib's SVG units)
#: Agg places an edge on a 1/256-pixel grid and stores the covered area in 8 bits: the ink
#: share of a pixel an edge crosses is exact to 1/256 + 1/510
AGG_COVERAGE = 1 / 256 + 1 / 510
SMALL = {"squares_x": 5, "squares_y": 4, "square_length": 0.03, "marker_length": 0.022}
SCREEN = ((-0.3, 0.3), (-0.25, 0.25))
Z_M = 0.9


def _svg_root(path):
    return ET.parse(path).getroot()


def _svg_size_mm(root) -> tuple[float, float]:
    w, h = (float(root.get(k).removesuffix("pt")) for k in ("width", "height"))
    return w * PT, h * PT


def _svg_group_extent_mm(root, gid: str) -> tuple[float, float]:
    """(width, height) [mm] of the paths under the SVG group ``gid``: matplotlib writes
    path coordinates in points of the page."""
    ns = {"svg": "http://www.w3.org/2000/svg"}
    group = root.find(f".//svg:g[@id='{gid}']", ns)
    assert group is not None, gid
    nums = [float(x) for p in group.iter("{http://www.w3.org/2000/svg}path")
            for x in re.findall(r"-?[0-9]*\.?[0-9]+(?:e-?[0-9]+)?", p.get("d"))]
    xy = np.asarray(nums).reshape(-1, 2)
    return (np.ptp(xy[:, 0]) * PT, np.ptp(xy[:, 1]) * PT)


def _pdf_media_box_mm(path) -> tuple[float, float]:
    boxes = re.findall(rb"/MediaBox\s*\[\s*([-0-9. ]+)\]", path.read_bytes())
    assert len(boxes) == 1
    x0, y0, x1, y1 = (float(v) for v in boxes[0].split())
    return (x1 - x0) * PT, (y1 - y0) * PT


@pytest.mark.parametrize("paper", sorted(PAPERS))
def test_pdf_and_svg_pages_have_the_paper_size(tmp_path, paper):
    sheet = charuco_sheet(SMALL, paper)
    expected = PAPERS[paper] if sheet.orientation == "portrait" else PAPERS[paper][::-1]
    assert sheet.size_mm == pytest.approx(expected, abs=1e-12)
    # matplotlib writes the page size in points with 6 decimals: ≤ 1e-6 pt = 3.5e-7 mm
    assert _pdf_media_box_mm(save_sheet(sheet, tmp_path / "s.pdf")) == pytest.approx(expected, abs=1e-5)
    root = _svg_root(save_sheet(sheet, tmp_path / "s.svg"))
    assert _svg_size_mm(root) == pytest.approx(expected, abs=1e-5)
    # the board is drawn true size: its black squares span the board (5 × 4 squares of 30 mm)
    assert _svg_group_extent_mm(root, "charuco-squares") == pytest.approx((150.0, 120.0), abs=1e-4)


def test_scale_bar_has_its_length_in_the_vector_file_and_the_raster(tmp_path):
    sheet = charuco_sheet(SMALL, "A4")
    root = _svg_root(save_sheet(sheet, tmp_path / "s.svg"))
    w, h = _svg_group_extent_mm(root, "scale-bar")
    assert w == pytest.approx(SCALE_BAR_MM, abs=1e-4) and h == pytest.approx(2.0, abs=1e-4)
    # raster at 300 dpi: the ink along a row through the bar, summed, is the bar's length in
    # pixels, to AGG_COVERAGE at each of its two ends
    dpi = 300.0
    img = render_sheet(sheet, dpi)
    A = sheet.raster_transform(dpi)
    x0, y0, x1, y1 = sheet.scale_bar_mm
    row = int(round(A[1, 1] * 0.5 * (y0 + y1) + A[1, 2]))
    c0, c1 = int(A[0, 0] * x0 + A[0, 2]) - 5, int(A[0, 0] * x1 + A[0, 2]) + 5
    ink = (255.0 - img[row, c0:c1]) / 255.0
    assert ink.sum() == pytest.approx(SCALE_BAR_MM / 25.4 * dpi, abs=2 * AGG_COVERAGE)
    # and it lies inside the printable area, as every other mark on the page
    assert x0 >= MARGIN_MM and y1 <= sheet.size_mm[1] - MARGIN_MM


def test_raster_transform_puts_the_board_edges_where_the_page_says():
    """Left and top edges of the board's top-left black square (OpenCV ≥ 4.6 layout): the
    coverage of the pixel holding the edge is the fraction of it right of / below the edge."""
    sheet = charuco_sheet(SMALL, "A4")
    dpi = 200.0
    img = render_sheet(sheet, dpi).astype(np.float64) / 255.0
    A = sheet.raster_transform(dpi)
    bx, by = sheet.board_origin_mm
    u, v = A[0, 0] * bx + A[0, 2], A[1, 1] * by + A[1, 2]
    r, c = int(round(v)) + 10, int(round(u))
    assert 1 - img[r, c] == pytest.approx(c + 0.5 - u, abs=AGG_COVERAGE)   # ink share of pixel c
    r, c = int(round(v)), int(round(u)) + 10
    assert 1 - img[r, c] == pytest.approx(r + 0.5 - v, abs=AGG_COVERAGE)


def _inside_printable(sheet):
    """Every text's extent lies within the page less its printer-safe border."""
    canvas = FigureCanvasAgg(sheet.figure)
    canvas.draw()
    renderer = canvas.get_renderer()
    s = sheet.figure.dpi / 25.4                    # display px per mm
    W, H = sheet.size_mm
    for t in sheet.figure.findobj(lambda a: hasattr(a, "get_text") and hasattr(a, "get_window_extent")):
        if not t.get_text():
            continue
        bb = t.get_window_extent(renderer)
        x0, x1 = bb.x0 / s, bb.x1 / s
        y0, y1 = H - bb.y1 / s, H - bb.y0 / s       # display y is up
        assert x0 >= MARGIN_MM - 0.5 and x1 <= W - MARGIN_MM + 0.5, t.get_text()
        assert y0 >= MARGIN_MM - 0.5 and y1 <= H - MARGIN_MM + 0.5, t.get_text()


def _all_text(sheet) -> str:
    return "\n".join(t.get_text() for t in sheet.figure.findobj(lambda a: hasattr(a, "get_text")) if t.get_text())


def test_charuco_sheet_prints_its_description_inside_the_printable_area():
    sheet = charuco_sheet({**SMALL, "squares_y": 4, "legacy_pattern": True}, "Letter")
    text = _all_text(sheet)
    for needle in ("5 × 4 squares of 30 mm", "markers 22 mm", "DICT_4X4_50", "marker ids 0–9",
                   "LEGACY", "legacy_pattern = true", "Letter", "100 mm"):
        assert needle in text, needle
    _inside_printable(sheet)
    odd = _all_text(charuco_sheet({**SMALL, "squares_y": 5}, "A4"))
    assert "odd row count" in odd and "legacy_pattern = false" in odd
    new = _all_text(charuco_sheet(SMALL, "A4"))
    assert "OpenCV ≥ 4.6, top-left square black" in new


def test_vector_board_matches_opencv_board_image():
    """The filled rectangles are OpenCV's board: sampled at square centres and at marker cell
    centres, the raster agrees with CharucoBoard.generateImage for both layouts."""
    dpi = 100.0
    for legacy in (False, True):
        desc = board_description({**SMALL, "legacy_pattern": legacy})
        sheet = charuco_sheet(desc, "A4")
        img = render_sheet(sheet, dpi)
        A = sheet.raster_transform(dpi)
        board, _, _ = charuco_board(**desc)
        pps = 60                                  # 60 px per 30 mm square: a 6×6 marker cell is 7.33 px
        ref = board.generateImage((5 * pps, 4 * pps), marginSize=0, borderBits=1)
        cell = 22.0 / 6                           # marker cell [mm]
        bx, by = sheet.board_origin_mm
        # every square half a marker cell off its centre (a square's centre is a cell corner of
        # its marker) and the centres of the 6 × 6 cells of the marker in square (0, 1) or (0, 0)
        pts = [((c + 0.5) * 30.0 + cell / 2, (r + 0.5) * 30.0 + cell / 2) for r in range(4) for c in range(5)]
        col0 = 0 if legacy else 1
        pts += [(col0 * 30 + 4 + (j + 0.5) * cell, 4 + (i + 0.5) * cell) for i in range(6) for j in range(6)]
        for x, y in pts:
            u, v = A[0, 0] * (bx + x) + A[0, 2], A[1, 1] * (by + y) + A[1, 2]
            got = img[int(round(v)), int(round(u))] > 127
            want = ref[int(y / 30.0 * pps), int(x / 30.0 * pps)] > 127
            assert got == want, (legacy, x, y)


def test_charuco_json_is_the_board_description_and_its_corners(tmp_path):
    plan = plan_targets({**SMALL, "squares_y": 6, "legacy_pattern": True, "square_length": 0.025,
                         "marker_length": 0.018}, paper="A4")
    doc = plan.charuco_doc
    assert doc["format"] == "nearfield-charuco-board" and doc["version"] == 1
    assert tuple(doc["board"]) == BOARD_KEYS == BOARD_FIELDS
    assert doc["board"]["legacy_pattern"] is True
    board = board_from_description(doc["board"], "charuco.json")   # what process builds from it
    assert board.getLegacyPattern() and board.getChessboardSize() == (5, 6)
    ref = np.asarray(board.getChessboardCorners(), np.float64)[:, :2]   # float32 in OpenCV
    assert np.allclose(doc["corners"], ref, atol=1e-8, rtol=0)
    assert doc["sheet"]["paper"] == "A4" and doc["sheet"]["size_mm"] == list(plan.charuco.size_mm)
    assert charuco_document(doc["board"], plan.charuco) == doc
    plan.write(tmp_path, ("svg",))
    written = plan.write(tmp_path, ("pdf",))       # the svg of the earlier run goes
    assert [p.name for p, _ in written] == ["charuco.pdf", "charuco.json", "charuco.svg"]
    assert written[2][1].startswith("removed")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["charuco.json", "charuco.pdf"]
    assert io.read_json(tmp_path / "charuco.json") == doc


def test_board_too_large_for_the_paper_is_refused_in_one_line():
    with pytest.raises(ConfigError) as e:
        charuco_sheet({}, "A4")                    # the default 7 × 5 board of 40 mm: 280 × 200 mm
    msg = str(e.value)
    assert "\n" not in msg and "280 × 200 mm" in msg and "A4 (210 × 297 mm)" in msg
    with pytest.raises(ConfigError) as e:
        plan_targets({"squares_x": 10, "squares_y": 8}, paper="auto")   # 400 × 320 mm
    msg = str(e.value)
    assert "\n" not in msg and "A4 (210 × 297 mm)" in msg and "A3 (297 × 420 mm)" in msg
    assert plan_targets({}).paper == "A3"          # auto: the default board needs A3
    assert plan_targets(SMALL).paper == "A4"
    with pytest.raises(ConfigError, match=r"^a registration marker of 30[0-9.]* mm needs a page of .*Letter"):
        registration_sheets(registration_layout(((-1.2, 1.2), (-1.0, 1.0)), Z_M), Z_M, paper="Letter")
    with pytest.raises(ConfigError, match="unknown key 'colour'"):
        board_description({"colour": "red"})
    with pytest.raises(ConfigError, match="legacy_pattern must be true or false"):
        board_description({"legacy_pattern": "yes"})
    with pytest.raises(ConfigError, match="plane_z"):
        plan_targets(SMALL, screen=SCREEN)
    with pytest.raises(ConfigError, match="paper must be one of"):
        plan_targets(SMALL, paper="B5")


def test_registration_json_is_the_layout_setup_b_reads():
    plan = plan_targets(SMALL, screen=SCREEN, plane_z=Z_M, n_markers=6, paper="A4")
    doc = plan.registration_doc
    assert doc["format"] == "nearfield-registration-markers" and doc["version"] == 1
    assert doc["plane_z"] == Z_M and doc["dictionary"] == "DICT_4X4_50"
    _, _, ref = registration_markers(SCREEN, Z_M, 6)          # the layout the simulator renders
    assert set(doc["markers"]) == {str(k) for k in ref}
    for k, corners in doc["markers"].items():
        # the checks process/setup_b.py makes of calibration.registration.markers
        c = np.asarray(corners, np.float64)
        assert int(k) >= 0 and c.shape == (4, 2) and np.all(np.isfinite(c))
        assert np.array_equal(c, ref[int(k)][:, :2])
    # every marker on exactly one sheet, sheets listed by file stem
    on_sheets = sorted(i for s in doc["sheets"] for i in s["markers"])
    assert on_sheets == list(range(6)) and [s["file"] for s in doc["sheets"]][0] == "registration_1"
    assert len(plan.registration) == len(doc["sheets"]) >= 2     # 75 mm markers: 2 to an A4 sheet


def test_registration_sheet_prints_id_centre_and_axes():
    markers = registration_layout(SCREEN, Z_M, 4)
    sheets = registration_sheets(markers, Z_M, paper="A3")
    sheet, = sheets
    text = _all_text(sheet)
    for mid, c in markers.items():
        xc, yc = np.asarray(c).mean(axis=0) * 1e3
        assert f"marker {mid} · DICT_4X4_50" in text
        label = next(t.get_text() for t in sheet.figure.findobj(lambda a: getattr(a, "get_gid", lambda: None)()
                                                                 == f"centre-{mid}"))
        x, y = (float(v) for v in re.findall(r"[-+][0-9.]+", label.replace("−", "-")))
        assert (x, y) == pytest.approx((xc, yc), abs=0.005 + 1e-9)    # printed to 0.01 mm
    assert "100 mm" in text and "plane z = 900.0 mm" in text
    _inside_printable(sheet)


def test_sheets_are_reproducible(tmp_path):
    """Two builds of one sheet give the same PDF bytes (no creation date in the file)."""
    a = save_sheet(charuco_sheet(SMALL, "A4"), tmp_path / "a.pdf").read_bytes()
    b = save_sheet(charuco_sheet(SMALL, "A4"), tmp_path / "b.pdf").read_bytes()
    assert a == b
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]   # no temporaries left


def test_parse_screen():
    assert parse_screen("-0.3,0.3,-250mm,25cm") == ((-0.3, 0.3), (-0.25, 0.25))
    for bad in ("1,2,3", "0.3,-0.3,0,1", "a,b,c,d"):
        with pytest.raises(ConfigError, match="--screen"):
            parse_screen(bad)


def test_targets_command_writes_one_line_per_file(tmp_path):
    out = tmp_path / "t"
    r = CliRunner().invoke(targets, ["-o", str(out), "--board", "5x4", "--square", "30mm", "--marker", "22mm",
                                     "--screen", "-0.3,0.3,-0.25,0.25", "--plane-z", "0.9",
                                     "--marker-size", "40mm", "--format", "both"], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    lines = r.output.splitlines()
    files = sorted(p.name for p in out.iterdir())
    assert sorted(line.split()[0].rsplit("/", 1)[-1] for line in lines) == files
    assert files == ["charuco.json", "charuco.pdf", "charuco.svg", "registration.json",
                     "registration_1.pdf", "registration_1.svg"]          # four 40 mm markers: one A4
    assert io.read_json(out / "charuco.json")["board"]["square_length"] == pytest.approx(0.03)
    assert io.read_json(out / "registration.json")["plane_z"] == 0.9


def test_targets_command_refuses_bad_input_before_writing(tmp_path):
    out = tmp_path / "t"
    r = CliRunner().invoke(targets, ["-o", str(out), "--screen", "-0.3,0.3,-0.25,0.25"])
    assert r.exit_code == 2 and "--plane-z" in r.output
    r = CliRunner().invoke(targets, ["-o", str(out), "--paper", "A4"])     # 7 × 5 of 40 mm on A4
    assert isinstance(r.exception, ConfigError) and "\n" not in str(r.exception)
    assert "A4 (210 × 297 mm)" in str(r.exception)
    r = CliRunner().invoke(targets, ["-o", str(out), "--square", "20mm", "--marker", "25mm"])
    assert isinstance(r.exception, ConfigError) and "marker_length" in str(r.exception)
    assert not out.exists()
