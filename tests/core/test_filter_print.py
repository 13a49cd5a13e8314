"""Print-ready filter sets (nearfield.filterset, nearfield.filterpages): linear-tagged PNGs at
the print dpi, pages on real paper with a page map in filters.json, the refusal of slides too
large for the paper, and the density-curve encoding's round trip through the print model."""
from __future__ import annotations

import itertools
import json
import re
import xml.etree.ElementTree as ET
import zlib
from collections import Counter

import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image

from nearfield import io
from nearfield.app.cli import main
from nearfield.errors import ConfigError, FormatError
from nearfield.filterpages import (CLEAR_MM, LABEL_MM, MARGIN_MM, PAPERS, Tile, layout_pages,
                                   page_file_names)
from nearfield.filters import PrintModel, SplitFilter
from nearfield.filterset import (ENCODING_CODES, ENCODING_LINEAR, STEP_WEDGE_STEPS, FilterSetSpec,
                                 load_filter_set, read_density_curve, write_filter_set)

PT_PER_MM = 72 / 25.4
SVG = "{http://www.w3.org/2000/svg}"
#: the step wedge of a film recorder: D from 3.0 (code 0) down to 0.05 (code 1)
CURVE = tuple((float(c), float(0.05 + 2.95 * (1 - c) ** 1.8)) for c in np.linspace(0, 1, 11))


@pytest.fixture(scope="module")
def fg_set(tmp_path_factory):
    """Finite-grid bell set, 4×2 positions (16 slides of 60–80 × 40 mm: 8 on an A4 page),
    60 dpi, A4 + PDF."""
    out = tmp_path_factory.mktemp("fg") / "slides"
    spec = FilterSetSpec("bell", "finite_grid", 0.01, (4, 2), 60.0)
    return spec, write_filter_set(spec, out), out


def _chunks(path):
    """(type, data) of every chunk of a PNG file."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    i = 8
    while i < len(data):
        n = int.from_bytes(data[i:i + 4], "big")
        yield data[i + 4:i + 8], data[i + 8:i + 8 + n]
        i += 12 + n


def _pngs(doc):
    names = [f for p in doc["positions"] for f in p["files"].values()]
    return names + [doc["step_wedge"]["file"]]


# -- tags -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("dpi", [127.0, 60.0])
def test_pngs_are_tagged_linear_with_the_print_dpi(tmp_path, fg_set, dpi):
    if dpi == 60.0:
        spec, doc, out = fg_set
    else:       # 127 dpi is exactly 5000 pixels per metre
        spec = FilterSetSpec("bell", dpi=dpi, pdf=False)
        out = tmp_path / "si"
        doc = write_filter_set(spec, out)
    ppm = round(dpi / 0.0254)
    assert doc["png"] == {**doc["png"], "bit_depth": 16, "gamma": 1.0, "dpi": dpi, "pixels_per_metre": ppm}
    for name in _pngs(doc):
        with Image.open(out / name) as im:
            mode, info = im.mode, dict(im.info)
        assert mode == "I;16", name
        assert info["gamma"] == 1.0
        assert "srgb" not in info and "icc_profile" not in info
        # pHYs holds whole pixels per metre: the dpi it gives is within ½ pixel/m (0.0127 dpi)
        assert info["dpi"] == pytest.approx((ppm * 0.0254, ppm * 0.0254), abs=1e-3)
        assert abs(info["dpi"][0] - dpi) <= 0.5 * 0.0254 + 1e-3
        chunks = dict(_chunks(out / name))
        assert not {b"sRGB", b"iCCP", b"cHRM"} & set(chunks)
        assert int.from_bytes(chunks[b"gAMA"], "big") == 100000        # gamma 1.0 × 10^5
        assert chunks[b"pHYs"] == ppm.to_bytes(4, "big") * 2 + b"\x01"  # unit: metre


def test_linear_encoding_holds_the_transmittance(fg_set):
    spec, doc, out = fg_set
    assert doc["encoding"] == ENCODING_LINEAR
    e = next(p for p in doc["positions"] if p["index"] == [1, 1])
    sf = SplitFilter(*spec.duals(), 1, 1)
    r = sf.raster(spec.pixel / spec.spacing)
    for sign, t in (("positive", r.positive), ("negative", r.negative)):
        v = io.read_image(out / e["files"][sign])[:, :, 0] / 65535.0
        assert np.max(np.abs(v - t)) <= 0.5 / 65535 + 1e-12   # one rounding to 16 bits


# -- pages --------------------------------------------------------------------------------------

def _svg_size(path):
    root = ET.parse(path).getroot()
    w, h = (float(root.get(k).removesuffix("mm")) for k in ("width", "height"))
    assert root.get("viewBox") == f"0 0 {w:.3f} {h:.3f}"
    return root, (w, h)


def _pdf_page(path):
    """MediaBox [pt], the image XObjects' (width, height) in pixels, and every image's
    placement (x, y, w, h) [pt, PDF origin bottom-left] from the content stream."""
    data = path.read_bytes()
    box = [float(v) for v in re.search(rb"/MediaBox \[ *([^\]]*)\]", data).group(1).split()]
    sizes = [(int(w), int(h)) for w, h in
             re.findall(rb"/Subtype /Image[^>]*?/Width (\d+) /Height (\d+)", data, re.S)]
    placed = []
    for m in re.finditer(rb"(?<!end)stream\r?\n", data):
        try:
            text = zlib.decompress(data[m.end():data.index(b"endstream", m.end())])
        except zlib.error:
            continue
        # matplotlib: "1 0 0 1 X Y cm W 0 0 -H 0 H cm /In Do" (unit square → the image)
        for g in re.findall(rb"1 0 0 1 (\S+) (\S+) cm (\S+) 0 0 (\S+) 0 (\S+) cm\s*/I\d+ Do", text):
            x, y, w, h_neg, h = (float(v) for v in g)
            assert h_neg == -h
            placed.append((x, y, w, h))
    return box[2:], sizes, placed


def test_pages_are_a4_in_svg_and_pdf(fg_set):
    spec, doc, out = fg_set
    assert doc["paper"] == {"name": "A4", "size_mm": [210.0, 297.0], "orientation": "portrait",
                            "margin_mm": MARGIN_MM}
    assert len(doc["pages"]) >= 2 and doc["page"] == doc["pages"][0]["svg"] == "page_1.svg"
    assert [p["svg"] for p in doc["pages"]] == page_file_names(len(doc["pages"]), ".svg")
    for page in doc["pages"]:
        assert page["size_mm"] == [210.0, 297.0]
        _, size = _svg_size(out / page["svg"])
        assert size == (210.0, 297.0)
        box, _, _ = _pdf_page(out / page["pdf"])
        # matplotlib writes the MediaBox with 10 decimals: 210 mm = 595.2755905512 pt
        assert box == pytest.approx([210 * PT_PER_MM, 297 * PT_PER_MM], abs=1e-6)


@pytest.mark.parametrize("paper", ["A3", "letter"])
def test_other_papers_through_the_cli(tmp_path, paper):
    out = tmp_path / "box"
    r = CliRunner().invoke(main, ["filters", "--basis", "box", "--spacing", "5mm", "--dpi", "50",
                                  "--paper", paper, "-o", str(out)])
    assert r.exit_code == 0, r.output
    doc = load_filter_set(out)
    name = {"A3": "A3", "letter": "Letter"}[paper]
    assert doc["paper"]["name"] == name and doc["page"] == "page.svg"
    want = PAPERS[name]
    assert _svg_size(out / "page.svg")[1] == pytest.approx(want, abs=5e-4)     # %.3f mm
    assert _pdf_page(out / "page.pdf")[0] == pytest.approx([v * PT_PER_MM for v in want], abs=1e-6)
    assert f"1 × {name} portrait" in r.output


def _rects(page):
    """Every bitmap on a page, from the page map: (kind, file, x, y, w, h)."""
    out = [("slide", s["file"], s["x_mm"], s["y_mm"], s["width_mm"], s["height_mm"])
           for s in page["slides"]]
    if "step_wedge" in page:
        w = page["step_wedge"]
        out.append(("step_wedge", w["file"], w["x_mm"], w["y_mm"], w["width_mm"], w["height_mm"]))
    return out


def _inside_and_apart(rects, size, pixel_mm):
    """Each bitmap with its crop marks (CLEAR_MM around) and label band (LABEL_MM above)
    inside the printable area, on the page's pixel grid, none overlapping another."""
    W, H = size
    boxes = []
    for _, f, x, y, w, h in rects:
        box = (x - CLEAR_MM, y - CLEAR_MM - LABEL_MM, x + w + CLEAR_MM, y + h + CLEAR_MM)
        assert box[0] >= MARGIN_MM - 1e-9 and box[1] >= MARGIN_MM - 1e-9, f
        assert box[2] <= W - MARGIN_MM + 1e-9 and box[3] <= H - MARGIN_MM + 1e-9, f
        for v in (x, y):   # a multiple of the pixel pitch, to float rounding of k·p
            assert abs(v / pixel_mm - round(v / pixel_mm)) < 1e-9, f
        boxes.append(box)
    for a, b in itertools.combinations(boxes, 2):
        assert a[2] <= b[0] + 1e-9 or b[2] <= a[0] + 1e-9 or a[3] <= b[1] + 1e-9 or b[3] <= a[1] + 1e-9


def test_every_slide_is_placed_once_inside_the_printable_area(fg_set):
    spec, doc, out = fg_set
    want = Counter((tuple(p["index"]), sign, f) for p in doc["positions"] for sign, f in p["files"].items())
    assert len(want) == 16
    got = Counter((tuple(s["index"]), s["sign"], s["file"]) for pg in doc["pages"] for s in pg["slides"])
    assert got == want
    assert sum("step_wedge" in pg for pg in doc["pages"]) == 1
    for page in doc["pages"]:
        _inside_and_apart(_rects(page), page["size_mm"], spec.pixel * 1e3)
    # the page map's sizes are the PNGs' pixels at the print pitch
    for page in doc["pages"]:
        for _, f, _, _, w, h in _rects(page):
            ny, nx = io.read_image(out / f).shape[:2]
            assert (w, h) == pytest.approx((nx * spec.pixel * 1e3, ny * spec.pixel * 1e3), rel=1e-12)


def test_page_map_is_what_the_svg_and_pdf_draw(fg_set):
    spec, doc, out = fg_set
    for page in doc["pages"]:
        rects = sorted(_rects(page), key=lambda r: r[1])
        root, (W, H) = _svg_size(out / page["svg"])
        drawn = sorted(((im.get("href"), *(float(im.get(k)) for k in ("x", "y", "width", "height")))
                        for im in root.iter(f"{SVG}image")), key=lambda r: r[0])
        assert [d[0] for d in drawn] == [r[1] for r in rects]
        # the SVG writes 4 decimals (≤ 5e-5 mm rounding)
        np.testing.assert_allclose([d[1:] for d in drawn], [r[2:] for r in rects], rtol=0, atol=6e-5)
        texts = [t.text for t in root.iter(f"{SVG}text")]
        for s in page["slides"]:
            assert any(f"{s['sign']} ({s['index'][0]}, {s['index'][1]})" in t for t in texts)
        assert any(f"{spec.spacing * 1e3:g} mm (= h)" in t for t in texts)
        bars = [r for r in root.iter(f"{SVG}rect") if r.get("fill") == "black"]
        assert [float(b.get("width")) for b in bars] == [spec.spacing * 1e3]
        # PDF: every bitmap embedded with the PNG's own pixels, placed at its true size
        box, sizes, placed = _pdf_page(out / page["pdf"])
        pixels = sorted(tuple(io.read_image(out / r[1]).shape[1::-1]) for r in rects)
        assert sorted(sizes) == pixels
        def reading_order(r):
            return round(r[1], 3), round(r[0], 3)
        from_pdf = sorted(((x / PT_PER_MM, (box[1] - y - h) / PT_PER_MM, w / PT_PER_MM, h / PT_PER_MM)
                           for x, y, w, h in placed), key=reading_order)
        # matplotlib writes 10 decimals of points: ≤ 1e-10 pt rounding, far below 1e-6 mm
        np.testing.assert_allclose(from_pdf, sorted((r[2:] for r in rects), key=reading_order),
                                   rtol=0, atol=1e-6)


def test_layout_of_many_random_tiles():
    """Shelf packing of 60 tiles of random sizes (pitch 25.4/300 mm) on each paper: each
    placed once, inside the printable area, on the pixel grid, apart from the others."""
    rng = np.random.default_rng(11)
    p = 25.4 / 300
    tiles = [Tile("slide", f"s{k}.png", (nx, ny), nx * p, ny * p, f"positive ({k}, 0)", (k, 0), "positive")
             for k, (nx, ny) in enumerate(rng.integers(20, 1500, (60, 2)))]
    for paper in PAPERS:
        lay = layout_pages(tiles, paper)
        assert sorted(pl.tile.file for pl in lay.placements) == sorted(t.file for t in tiles)
        assert {pl.page for pl in lay.placements} == set(range(1, lay.pages + 1))
        for k in range(1, lay.pages + 1):
            rects = [("slide", pl.tile.file, pl.x_mm, pl.y_mm, pl.tile.width_mm, pl.tile.height_mm)
                     for pl in lay.on_page(k)]
            _inside_and_apart(rects, lay.size_mm, p)
    # one tall tile fits A4 only in landscape: the whole layout turns
    wide = [Tile("slide", "w.png", (3000, 1500), 3000 * p, 1500 * p, "positive (0, 0)", (0, 0), "positive")]
    assert layout_pages(wide, "A4").orientation == "landscape"


# -- refusal ------------------------------------------------------------------------------------

def test_a_slide_larger_than_the_paper_is_refused_before_anything_is_written(tmp_path):
    # bell support ±5h at h = 30 mm: a 300 mm slide, larger than A4's and A3's printable areas
    spec = FilterSetSpec("bell", spacing=0.03, dpi=40.0)
    with pytest.raises(ConfigError) as e:
        write_filter_set(spec, tmp_path / "big")
    msg = str(e.value)
    ny, nx = SplitFilter(*spec.duals()).raster_shape(spec.pixel / spec.spacing)
    size = f"{nx * spec.pixel * 1e3:.1f} × {ny * spec.pixel * 1e3:.1f} mm"        # 473 px = 300.4 mm
    assert "\n" not in msg and "positive.png" in msg and size in msg and "A4 paper" in msg
    assert not (tmp_path / "big").exists()
    r = CliRunner().invoke(main, ["filters", "--spacing", "30mm", "--dpi", "40", "--paper", "A3",
                                  "-o", str(tmp_path / "big")])
    assert r.exit_code == 2 and len(r.output.strip().splitlines()) == 1
    assert r.output.startswith(f"error: slide positive.png is {size}") and "A3 paper" in r.output
    assert not (tmp_path / "big").exists()
    # one sheet as large as the set takes it
    doc = write_filter_set(FilterSetSpec("bell", spacing=0.03, dpi=40.0, paper="none", pdf=False),
                           tmp_path / "big")
    (page,) = doc["pages"]
    assert page["pdf"] is None and page["size_mm"][0] > 2 * nx * spec.pixel * 1e3
    _inside_and_apart(_rects(page), page["size_mm"], spec.pixel * 1e3)


# -- density curve ---------------------------------------------------------------------------------

@pytest.mark.parametrize("levels", [0, 64])
def test_density_curve_codes_print_the_wanted_transmittance(tmp_path, levels):
    pm = PrintModel.from_density_curve([c for c, _ in CURVE], [d for _, d in CURVE], levels)
    spec = FilterSetSpec("bell", dpi=50.0, print_model=pm, pdf=False)
    out = tmp_path / "curve"
    doc = write_filter_set(spec, out)
    assert doc["encoding"] == ENCODING_CODES
    assert [tuple(p) for p in doc["print_model"]["density_curve"]] == list(CURVE)
    r = SplitFilter(*spec.duals()).raster(spec.pixel / spec.spacing)   # the wanted t±
    step = 1 / 65535
    levels_T = pm.response(np.arange(levels) / (levels - 1)) if levels else None

    def check(code16, t):
        code = code16 / 65535.0
        want = pm.t_min + (pm.t_max - pm.t_min) * t
        printed = pm.apply(code)
        if levels:
            # the printer's nearest level: 16-bit rounding (≤ ½ step) keeps the level, since a
            # level is 65535/63 ≈ 1040 steps wide
            nearest = np.min(np.abs(want[..., None] - levels_T), axis=-1)
            np.testing.assert_allclose(np.abs(printed - want), nearest, rtol=0, atol=1e-15)
        else:
            # the exact inverse, then one rounding to 16 bits: the print is off by at most what
            # half a 16-bit step of code does to the response there
            c = pm.encode(t)
            bound = np.maximum(np.abs(pm.response(c + step / 2) - pm.response(c)),
                               np.abs(pm.response(c - step / 2) - pm.response(c)))
            assert np.all(np.abs(printed - want) <= bound + 1e-12 * want)
            assert np.max(np.abs(printed - want) / want) < 1e-3   # 3 decades over 65535 codes

    for name, t in (("positive.png", r.positive), ("negative.png", r.negative)):
        check(io.read_image(out / name)[:, :, 0].astype(np.float64), t)
    wedge = doc["step_wedge"]
    img = io.read_image(out / wedge["file"])[:, :, 0]
    n = wedge["patch_pixels"]
    codes = img[n // 2, n // 2::n].astype(np.float64)
    assert codes.tolist() == [s["code"] for s in wedge["steps"]]
    check(codes, np.asarray(STEP_WEDGE_STEPS))
    np.testing.assert_allclose([s["transmittance"] for s in wedge["steps"]], pm.apply(codes / 65535),
                               rtol=1e-15)


def test_read_density_curve(tmp_path):
    f = tmp_path / "wedge.csv"
    f.write_text("# step wedge, densitometer\ncode; density\n0; 2.5\n\n0.5 ;0.8  # mid\n1\t0.1\n")
    assert read_density_curve(f) == ((0.0, 2.5), (0.5, 0.8), (1.0, 0.1))
    for text, match in (("0,2\n0.5,x\n1,0.1\n", r"wedge\.csv: line 2: '0\.5,x'"),
                        ("0,2,3\n1,0\n", r"wedge\.csv: line 1"),
                        ("code,density\n0,2\n", r"at least 2")):
        f.write_text(text)
        with pytest.raises(FormatError, match=match):
            read_density_curve(f)


def test_density_curve_on_the_command_line(tmp_path):
    f = tmp_path / "wedge.csv"
    f.write_text("0,2\n0.5,2.2\n1,0.1\n")       # not monotone: the printer cannot be inverted
    runner = CliRunner()
    for extra, match in ((["--density-curve", f], "wedge.csv: density curve densities must"),
                         (["--density-curve", f, "--print-range", "0.01:0.9"], "--print-range and --density-curve")):
        r = runner.invoke(main, ["filters", *map(str, extra), "-o", str(tmp_path / "o")])
        assert r.exit_code == 2 and len(r.output.strip().splitlines()) == 1 and match in r.output, r.output
    assert not (tmp_path / "o").exists()
    f.write_text("\n".join(f"{c},{d}" for c, d in CURVE))
    r = runner.invoke(main, ["filters", "--basis", "box", "--spacing", "5mm", "--dpi", "50",
                             "--density-curve", str(f), "--print-levels", "32", "--no-pdf",
                             "-o", str(tmp_path / "o")])
    assert r.exit_code == 0, r.output
    doc = json.loads((tmp_path / "o" / "filters.json").read_text())
    assert doc["encoding"] == ENCODING_CODES and doc["print_model"]["levels"] == 32
    assert doc["pages"][0]["pdf"] is None and not (tmp_path / "o" / "page.pdf").exists()
    assert ENCODING_CODES in r.output


def test_load_filter_set_needs_its_pages(fg_set, tmp_path):
    import shutil
    _, _, out = fg_set
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    (copy / "page_2.pdf").unlink()
    with pytest.raises(FormatError, match=r"page_2\.pdf: page listed in .*filters\.json is missing"):
        load_filter_set(copy)
