"""Every EXR we write shows the same picture as its PNG preview (row 0 at the top in both,
display window = data window), and carries its geometry and units as header attributes."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

from nearfield import figures, io
from nearfield.process.evaluate import PlaneEvaluation, plane_frame, write_evaluation
from nearfield.render.mitsuba_render import look_at_matrix, render_attributes, write_render
from nearfield.render.scene import load_scene

ROOT = Path(__file__).resolve().parents[2]

#: an asymmetric mark: an "L" in the top-left corner of a 12 × 20 grid (rows × columns) —
#: its vertical bar at column 1, rows 1…6, its foot along row 6, columns 1…4 — and a single
#: dim cell near the bottom-right corner; no flip or transpose maps it onto itself
SHAPE = (12, 20)


def _mark() -> np.ndarray:
    a = np.zeros(SHAPE)
    a[1:7, 1] = 1.0
    a[6, 1:5] = 1.0
    a[10, 17] = 0.3
    return a


def _exr_spec(path: Path):
    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    try:
        return inp.spec()
    finally:
        inp.close()


def _blocks(png: np.ndarray, shape) -> np.ndarray:
    """The value at the centre of each k × k block of an upsampled preview."""
    k = png.shape[0] // shape[0]
    assert png.shape[:2] == (shape[0] * k, shape[1] * k)
    return png[k // 2::k, k // 2::k]


def _check_windows(path: Path, shape) -> None:
    spec = _exr_spec(path)
    assert (spec.x, spec.y, spec.width, spec.height) == (0, 0, shape[1], shape[0])
    assert (spec.full_x, spec.full_y, spec.full_width, spec.full_height) == (0, 0, shape[1], shape[0])


def _lit(a: np.ndarray) -> np.ndarray:
    return a > 0.5 * a.max()


def test_evaluation_exr_and_png_show_the_same_picture(tmp_path):
    mark = _mark()
    E = mark[..., None] * np.array([1.0, 0.9, 0.8]) + 0.01   # W/m², RGB
    truth = E.copy()
    truth[1, 1] *= 1.5                                         # an error of known sign and place
    ev = PlaneEvaluation(2.5, (-0.19, -0.11), (0.02, 0.02), E, truth, 0.003, 0.1)
    files = write_evaluation(ev, tmp_path / "ev.exr")
    names = [p.name for p in files]
    assert names == ["ev.exr", "ev.png", "ev_plot.png", "ev_truth.exr", "ev_truth.png", "ev_error.exr",
                     "ev_error.png", "ev_error_plot.png"]
    for stem in ("ev", "ev_truth"):
        exr = io.read_image(tmp_path / f"{stem}.exr")
        png = io.read_image(tmp_path / f"{stem}.png")
        _check_windows(tmp_path / f"{stem}.exr", SHAPE)
        # readable size: ≥ 256 px on the short side, an integer nearest-neighbour factor
        assert min(png.shape[:2]) >= figures.PREVIEW_MIN_SIDE and png.shape[0] % SHAPE[0] == 0
        small = _blocks(png, SHAPE)
        # same row order: EXR row 0 = the plane's smallest y (the array as given) = PNG top;
        # the PNG is the EXR's own pixels tone-mapped (the truth's peak → 1), pixel for pixel
        assert np.array_equal(_lit(exr[..., 1]), _lit(mark))
        assert np.array_equal(small, figures.tonemap(exr, -np.log2(truth.max())))
        assert small[2, 1, 1] > small[10, 17, 1] > small[0, 0, 1] == small[10, 2, 1]
    # the signed error preview: the one cell where model < truth is the blue end, at the same place
    err = io.read_image(tmp_path / "ev_error.exr")
    assert np.argmin(err[..., 1]) == np.ravel_multi_index((1, 1), SHAPE)
    small = _blocks(io.read_image(tmp_path / "ev_error.png"), SHAPE).astype(int)
    blue = np.round(np.asarray(figures.signed_colormap(np.array([-1.0]), 1.0))[0] * 255)
    assert np.abs(small[1, 1] - blue).max() <= 1
    centre = np.round(np.asarray(figures.signed_colormap(np.array([0.0]), 1.0))[0] * 255)
    assert np.abs(small[5, 10] - centre).max() <= 1


def test_evaluation_metadata(tmp_path):
    E = _mark()[..., None] + 0.01
    ev = PlaneEvaluation(2.5, (-0.19, -0.11), (0.02, 0.03), E, 0.5 * E, 0.004, 0.75)
    write_evaluation(ev, tmp_path / "ev.exr", plots=False)
    # float32 attributes: relative rounding ≤ 2⁻²⁴ of each value
    tol = dict(rtol=2.0 ** -23, atol=0.0)
    for stem, quantity in (("ev", "irradiance"), ("ev_truth", "irradiance_truth"),
                           ("ev_error", "irradiance_error")):
        a = io.read_image_metadata(tmp_path / f"{stem}.exr")
        assert a["nearfield:quantity"] == quantity and a["nearfield:unit"] == "W/m^2"
        assert a["nearfield:frame"] == "source"
        np.testing.assert_allclose(a["nearfield:plane_origin"], (-0.19, -0.11, 2.5), **tol)
        np.testing.assert_allclose(a["nearfield:plane_pitch"], (0.02, 0.03), **tol)
        np.testing.assert_allclose(a["nearfield:plane_z"], 2.5, **tol)
        assert tuple(a["nearfield:plane_normal"]) == (0.0, 0.0, -1.0)
        assert tuple(a["nearfield:plane_column_axis"]) == (1.0, 0.0, 0.0)
        assert tuple(a["nearfield:plane_row_axis"]) == (0.0, 1.0, 0.0)
        assert "row 0 at the top" in a["nearfield:row_order"]
        np.testing.assert_allclose(a["nearfield:truth_noise"], 0.004, **tol)
        assert ("nearfield:rel_l2" in a) == (quantity != "irradiance_truth")
    np.testing.assert_allclose(io.read_image_metadata(tmp_path / "ev_error.exr")["nearfield:rel_l2"], 0.75, **tol)
    assert not list(tmp_path.glob("*_plot.png"))


def test_tilted_plane_axes_match_the_parallel_plane():
    a, b, n = plane_frame((0.0, 0.0, -1.0))
    assert np.allclose(a, (1, 0, 0)) and np.allclose(b, (0, 1, 0))
    t = np.radians(25.0)
    a, b, n = plane_frame((np.sin(t), 0.3, -np.cos(t)))
    # seen from the source (looking along −n): a to the right, b down, a × b = −n
    assert np.allclose(np.cross(a, b), -n) and abs(a @ b) < 1e-12 and a[0] > 0.9


def test_render_exr_and_png_agree_and_carry_the_camera(tmp_path):
    scene = load_scene(ROOT / "configs" / "scenes" / "room.toml")
    img = np.full(SHAPE + (3,), 0.02)
    img[_mark() > 0] = (1.0, 0.5, 0.25)
    attrs = render_attributes(scene, spp=16, integrator="path", seed=7, max_depth=6, light="m.exr")
    files = write_render(img, tmp_path / "r.exr", attributes=attrs, exposure=0.0)
    assert [p.name for p in files] == ["r.exr", "r.png"]
    exr, png = io.read_image(files[0]), io.read_image(files[1])
    _check_windows(files[0], SHAPE)
    assert png.shape == exr.shape and np.array_equal(_lit(png[..., 0].astype(float)), _lit(exr[..., 0]))
    assert np.array_equal(png, figures.tonemap(img, 0.0))
    a = io.read_image_metadata(files[0])
    assert a["nearfield:unit"] == "W m^-2 sr^-1" and a["nearfield:quantity"] == "radiance"
    assert (a["nearfield:spp"], a["nearfield:integrator"], a["nearfield:seed"], a["nearfield:max_depth"]) == (
        16, "path", 7, 6)
    assert a["nearfield:light"] == "m.exr" and a["nearfield:scene"].endswith("room.toml")
    c = scene.camera
    m = np.asarray(a["nearfield:camera_to_world"], np.float64).reshape(4, 4)
    np.testing.assert_allclose(m, look_at_matrix(c.position, c.look_at, c.up), rtol=2.0 ** -23, atol=1e-7)
    d = np.subtract(c.look_at, c.position)
    np.testing.assert_allclose(m[:3, 2], d / np.linalg.norm(d), atol=1e-6)     # viewing direction
    np.testing.assert_allclose(m[:3, 3], c.position, rtol=2.0 ** -23)
    assert np.isclose(np.linalg.det(m[:3, :3]), 1.0, atol=1e-6)               # a rotation
    assert a["nearfield:camera_fov"] == pytest.approx(c.fov, rel=2.0 ** -23)
    assert tuple(a["nearfield:camera_film"]) == (c.width, c.height)


def _grid_model(n_u=11, n_v=3, channels=("R", "G", "B")):
    from nearfield.geometry import Grid, PixelMapping, TwoPlaneGeometry
    from nearfield.model import LightFieldModel
    g = Grid.centred(n_u, n_v, 0.01)
    geo = TwoPlaneGeometry(0.01, 0.3, g, PixelMapping.moving(g, 5, 4, 0.002, 0.002))
    c = np.random.default_rng(3).standard_normal((n_u, n_v, 4, 5, len(channels))).astype(np.float32)
    return LightFieldModel(geo, "bell", c, "exact", tuple(channels), np.eye(4), {})


@pytest.mark.parametrize("channels", [("R", "G", "B"), ("Y",), ("B", "G", "R")])
def test_layered_model_lists_measures_by_position_and_loads(tmp_path, channels):
    from nearfield.errors import FormatError
    from nearfield.modelfile import layer_channel_names, load_model, save_model
    m = _grid_model(channels=channels)
    path = save_model(m, tmp_path / "m.exr", layout="layers")
    pixels, names = io.read_image_and_channels(path)
    # one layer per measure, named by its grid position (i zero-padded to 2 digits for n_u = 11)
    layers = sorted({n.rsplit(".", 1)[0] for n in names})
    assert len(layers) == 11 * 3 and layers[0] == "i00_j0" and layers[-1] == "i10_j2"
    assert pixels.shape == (4, 5, 11 * 3 * len(channels))
    k = names.index(f"i07_j1.{channels[0]}")
    assert np.array_equal(pixels[..., k], m.coefficients[7, 1, :, :, 0])      # rows t, columns s
    back = load_model(path)
    assert back.channels == channels and np.array_equal(back.coefficients, m.coefficients)
    assert layer_channel_names(11, 3, channels)[len(channels)] == f"i00_j1.{channels[0]}"
    # a layered file missing a measure is refused in one line naming the file
    bad = tmp_path / "bad.exr"
    keep = [n for n in names if not n.startswith("i10_j2.")]
    io.write_image(bad, pixels[..., [names.index(n) for n in keep]], channel_names=keep,
                   attributes={"nearfield:model": io.read_image_metadata(path)["nearfield:model"]})
    with pytest.raises(FormatError, match="bad.exr: layered image"):
        load_model(bad)
