"""Tests for the model file (nearfield.modelfile, DESIGN §9): round trips and load errors."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

import nearfield.io as nio
from nearfield.errors import ConfigError, FormatError
from nearfield.geometry import Grid, PixelMapping, TwoPlaneGeometry
from nearfield.model import LightFieldModel
from nearfield.modelfile import ATTRIBUTE, MODEL_VERSION, float16_scale, load_model, save_model
from nearfield.validation import MODEL_HEADER_SCHEMA, first_error, load_schema

from conftest import deleting as _delete
from conftest import setting


def _set(value, *keys):
    return setting(keys, value)

HALF_REL = 2.0 ** -11  # float16 round-to-nearest: relative error ≤ 2⁻¹¹ for normal numbers


def _model(channels=("R", "G", "B"), kind="exact", setup="A", *, dtype=np.float32, seed=0,
           values=None, basis="bell") -> LightFieldModel:
    g = Grid.centred(3, 2, 0.012, centre=(0.001, -0.002), h_v=0.011)
    if setup == "A":
        px = PixelMapping.moving(g, 5, 4, 0.0015, 0.0013, offset=(1e-4, 0.0))
    else:
        px = PixelMapping.fixed(g, 5, 4, 0.02, centre=(0.003, 0.0))
    geo = TwoPlaneGeometry(0.0125, 0.45, g, px)
    rng = np.random.default_rng(seed)
    shape = (3, 2, 4, 5, len(channels))
    c = rng.standard_normal(shape) if values is None else np.broadcast_to(values, shape)
    pose = np.eye(4)
    pose[:3, 3] = [0.1, -0.2, 1.0 / 3.0]
    pose[:2, :2] = [[np.cos(0.3), -np.sin(0.3)], [np.sin(0.3), np.cos(0.3)]]
    meta = {"dual_kind": "shift_invariant", "tolerance": 1e-4, "dataset": "x/y", "list": [1, 2.5]}
    return LightFieldModel(geo, basis, np.array(c, dtype=dtype), kind, tuple(channels), pose, meta)


def _same_geometry(a: TwoPlaneGeometry, b: TwoPlaneGeometry):
    assert a.z_s == b.z_s and a.d == b.d
    assert a.grid == b.grid
    pa, pb = a.pixels, b.pixels
    assert (pa.n_s, pa.n_t, pa.pitch_s, pa.pitch_t) == (pb.n_s, pb.n_t, pb.pitch_s, pb.pitch_t)
    assert np.array_equal(pa.origins, pb.origins)


# -- round trips ---------------------------------------------------------------------------------

@pytest.mark.parametrize("channels", [("Y",), ("R", "G", "B")])
@pytest.mark.parametrize("kind", ["exact", "shift_invariant"])
@pytest.mark.parametrize("setup_kind", ["A", "B"])
def test_float32_round_trip_is_bit_exact(tmp_path, channels, kind, setup_kind):
    m = _model(channels, kind, setup_kind)
    path = save_model(m, tmp_path / "model.exr")
    assert path == tmp_path / "model.exr"
    back = load_model(path)
    assert back.coefficients.dtype == np.float32
    assert np.array_equal(back.coefficients, m.coefficients)
    assert back.kind == kind and back.channels == channels and back.basis.name == "bell"
    _same_geometry(back.geometry, m.geometry)
    assert np.array_equal(back.pose, m.pose)
    assert back.metadata == m.metadata
    # an ordinary EXR: OpenImageIO sees the mosaic with the model's channel names
    img = nio.read_image(path)
    assert img.shape == (2 * 4, 3 * 5, len(channels))
    # mosaic layout (modelfile docstring): tile (i, j) at rows j·n_t…, columns i·n_s…
    assert np.array_equal(img[1 * 4:2 * 4, 2 * 5:3 * 5], m.coefficients[2, 1])


def test_float64_coefficients_are_stored_as_float32(tmp_path):
    m = _model(dtype=np.float64)
    back = load_model(save_model(m, tmp_path / "m.exr"))
    assert np.array_equal(back.coefficients, m.coefficients.astype(np.float32))


def test_other_basis_round_trips(tmp_path):
    m = _model(basis="cubic")
    assert load_model(save_model(m, tmp_path / "m.exr")).basis.name == "cubic"


def test_half_round_trip(tmp_path):
    m = _model(("R", "G", "B"), dtype=np.float64)
    back = load_model(save_model(m, tmp_path / "half.exr", storage="float16"))
    c = m.coefficients
    # small values are kept in float16's normal range by the power-of-two scale, so the
    # per-element relative error is float16's 2⁻¹¹ (plus a subnormal floor that the
    # scale pushes far below these values)
    big = np.abs(c) > 1e-4 * np.abs(c).max()
    assert np.all(np.abs(back.coefficients - c)[big] <= HALF_REL * np.abs(c)[big])
    header = json.loads(nio.read_image_metadata(tmp_path / "half.exr")[ATTRIBUTE])
    assert header["storage"] == "float16"
    # everywhere: relative 2⁻¹¹ or half a float16 subnormal step (2⁻²⁵) undone by the scale
    floor = 2.0 ** -25 / header["storage_scale"]
    assert np.all(np.abs(back.coefficients - c) <= HALF_REL * np.abs(c) + floor)
    _same_geometry(back.geometry, m.geometry)


def test_float16_is_the_one_storage_name(tmp_path):
    """save_model takes float32 | float16; a header saying ``half`` reads as float16."""
    m = _model(("Y",), dtype=np.float64)
    with pytest.raises(ConfigError, match="'float32' or 'float16'"):
        save_model(m, tmp_path / "x.exr", storage="half")
    path = save_model(m, tmp_path / "f16.exr", storage="float16")
    head = json.loads(nio.read_image_metadata(path)[ATTRIBUTE])
    head["storage"] = head["storage_loss"]["storage"] = "half"
    nio.write_image(tmp_path / "h.exr", nio.read_image(path), attributes={ATTRIBUTE: json.dumps(head)},
                    channel_names=head["channels"])
    assert np.array_equal(load_model(tmp_path / "h.exr").coefficients, load_model(path).coefficients)


@pytest.mark.parametrize("peak", [1e-30, 3.0e-5, 1.0, 16376.0, 16377.0, 65504.0, 2e6, 1e30])
def test_float16_scale_keeps_the_peak_below_65504_with_headroom(peak):
    s = float16_scale(np.array([[0.5 * peak, -peak]]))
    assert s == 2.0 ** round(np.log2(s))
    assert 16376.0 < peak * s <= 32752.0
    assert float16_scale(np.zeros(3)) == 1.0


def test_half_beyond_float16_range_is_scaled_not_clipped(tmp_path):
    rng = np.random.default_rng(8)
    vals = 1e6 * (1 + rng.random((3, 2, 4, 5, 1)))  # up to 2e6 ≫ 65504
    vals[0, 0, 0, 0, 0] = -1.5e6
    m = _model(("Y",), values=vals, dtype=np.float64)
    back = load_model(save_model(m, tmp_path / "big.exr", storage="float16"))
    assert np.all(np.isfinite(back.coefficients))
    rel = np.abs(back.coefficients / m.coefficients - 1)
    assert rel.max() < 1e-3
    assert back.coefficients.min() < 0
    scale = json.loads(nio.read_image_metadata(tmp_path / "big.exr")[ATTRIBUTE])["storage_scale"]
    assert scale < 1 and np.log2(scale) == np.round(np.log2(scale))  # a power of two


def test_bad_storage_and_extension(tmp_path):
    m = _model()
    with pytest.raises(ConfigError, match="storage"):
        save_model(m, tmp_path / "m.exr", storage="int8")
    with pytest.raises(ConfigError, match="exr"):
        save_model(m, tmp_path / "m.png")
    assert list(tmp_path.iterdir()) == []


# -- atomic writes -------------------------------------------------------------------------------

def test_write_leaves_no_temporary_files(tmp_path):
    m = _model()
    save_model(m, tmp_path / "m.exr")
    save_model(_model(seed=1), tmp_path / "m.exr")  # overwrite in place
    assert sorted(os.listdir(tmp_path)) == ["m.exr"]
    assert np.array_equal(load_model(tmp_path / "m.exr").coefficients, _model(seed=1).coefficients)


def test_non_finite_coefficients_write_nothing(tmp_path):
    c = _model().coefficients.copy()
    c[1, 1, 2, 3, 0] = np.nan
    m = _model(values=c)
    with pytest.raises(FormatError, match="coefficients"):
        save_model(m, tmp_path / "m.exr")
    assert list(tmp_path.iterdir()) == []


class _FailingOutput:
    """Wraps a real OIIO ImageOutput: opens (creating the file) then fails the write."""

    def __init__(self, real):
        self._real = real

    def open(self, *args):
        return self._real.open(*args)

    def write_image(self, *args):
        return False

    def close(self):
        return self._real.close()


class _FailingOIIO:
    def __init__(self, real):
        self._real = real

    def __getattr__(self, name):
        return getattr(self._real, name)

    @property
    def ImageOutput(self):
        real = self._real

        class _Factory:
            @staticmethod
            def create(path):
                return _FailingOutput(real.ImageOutput.create(path))
        return _Factory


def test_failing_write_leaves_no_file_and_keeps_the_old_one(tmp_path, monkeypatch):
    import OpenImageIO
    target = tmp_path / "m.exr"
    with monkeypatch.context() as mp:
        mp.setattr(nio, "_oiio", lambda: _FailingOIIO(OpenImageIO))
        with pytest.raises(FormatError, match="write failed"):
            save_model(_model(), target)
    assert list(tmp_path.iterdir()) == []
    save_model(_model(), target)
    before = target.read_bytes()
    with monkeypatch.context() as mp:
        mp.setattr(nio, "_oiio", lambda: _FailingOIIO(OpenImageIO))
        with pytest.raises(FormatError):
            save_model(_model(seed=3), target)
    assert sorted(os.listdir(tmp_path)) == ["m.exr"]
    assert target.read_bytes() == before


# -- load errors ---------------------------------------------------------------------------------

def _saved(tmp_path, **kw) -> Path:
    return save_model(_model(**kw), tmp_path / "model.exr")


def _rewrite(path: Path, mutate=None, *, header: str | None = None, pixels=None) -> None:
    """Rewrite a model file with a hand-made header (JSON text) and/or pixels."""
    doc = json.loads(nio.read_image_metadata(path)[ATTRIBUTE])
    if mutate is not None:
        mutate(doc)
    text = header if header is not None else json.dumps(doc)
    img = nio.read_image(path) if pixels is None else pixels
    nio.write_image(path, img, attributes={ATTRIBUTE: text}, allow_non_finite=True)


def _load_error(path: Path) -> str:
    with pytest.raises(FormatError) as info:
        load_model(path)
    msg = str(info.value)
    assert "\n" not in msg, "errors are one line"
    assert str(path) in msg, "errors name the file"
    return msg


@pytest.mark.parametrize("mutate,key", [
    (_delete("pose"), "pose"),
    (_delete("geometry", "grid", "h_u"), "geometry.grid.h_u"),
    (_delete("geometry", "pixels"), "geometry.pixels"),
    (_delete("storage_scale"), "storage_scale"),
    (_set(1, "extra_key"), "extra_key"),
    (_set(1, "geometry", "grid", "spacing"), "geometry.grid.spacing"),
    (_set(MODEL_VERSION + 1, "version"), "version"),
    (_set("2", "version"), "version"),
    (_set("other-format", "format"), "format"),
    (_set("gaussian", "basis"), "basis"),
    (_set("approximate", "kind"), "kind"),
    (_set([[0.0, 0.0]], "geometry", "pixels", "origins"), "geometry.pixels.origins"),
    (_set(np.zeros((2, 3, 2)).tolist(), "geometry", "pixels", "origins"), "geometry.pixels.origins"),
    (_set(np.eye(3).tolist(), "pose"), "pose"),
    (_set(-0.5, "geometry", "d"), "geometry.d"),
    (_set(0, "geometry", "grid", "n_u"), "geometry.grid.n_u"),
    (_set("big", "geometry", "grid", "h_v"), "geometry.grid.h_v"),
    (_set([], "channels"), "channels"),
    (_set("float8", "storage"), "storage"),
    (_set([1, 2], "metadata"), "metadata"),
])
def test_bad_header_names_file_and_key(tmp_path, mutate, key):
    path = _saved(tmp_path)
    _rewrite(path, mutate)
    assert key in _load_error(path)


def test_nan_in_header_names_file_and_key(tmp_path):
    # A NaN number in the JSON header (json.dumps writes the token NaN) must be reported
    # like any other bad value: one line naming the file and the key (DESIGN §9).
    path = _saved(tmp_path)
    _rewrite(path, _set(float("nan"), "geometry", "z_s"))
    assert "NaN" in nio.read_image_metadata(path)[ATTRIBUTE]
    msg = _load_error(path)
    assert "z_s" in msg


def test_overflowing_number_in_header_names_file_and_key(tmp_path):
    # JSON "1e999" parses as inf without any special token: the reader must reject it.
    path = _saved(tmp_path)
    doc = json.loads(nio.read_image_metadata(path)[ATTRIBUTE])
    doc["geometry"]["z_s"] = "@Z@"
    _rewrite(path, header=json.dumps(doc).replace('"@Z@"', "1e999"))
    assert "geometry.z_s" in _load_error(path)


def test_nan_in_header_origins_is_format_error(tmp_path):
    path = _saved(tmp_path)

    def f(doc):
        doc["geometry"]["pixels"]["origins"][0][0][0] = float("nan")
    _rewrite(path, f)
    _load_error(path)


def test_invalid_json_header(tmp_path):
    path = _saved(tmp_path)
    _rewrite(path, header="{not json")
    assert ATTRIBUTE in _load_error(path)


def test_header_not_an_object(tmp_path):
    path = _saved(tmp_path)
    _rewrite(path, header="[1, 2]")
    _load_error(path)


def test_nan_pixels(tmp_path):
    path = _saved(tmp_path)
    img = nio.read_image(path).copy()
    img[3, 4, 1] = np.nan
    img[0, 0, 0] = np.inf
    _rewrite(path, pixels=img)
    assert "pixels" in _load_error(path)


def test_image_size_mismatch(tmp_path):
    path = _saved(tmp_path)
    img = nio.read_image(path)
    _rewrite(path, pixels=np.ascontiguousarray(img[:, :-1]))
    msg = _load_error(path)
    assert "header" in msg and "14" in msg and "15" in msg


def test_channel_count_mismatch(tmp_path):
    path = _saved(tmp_path)
    img = nio.read_image(path)
    _rewrite(path, pixels=np.ascontiguousarray(img[:, :, :1]))
    _load_error(path)


def test_exr_without_model_header(tmp_path):
    path = tmp_path / "plain.exr"
    nio.write_image(path, np.zeros((4, 4, 3), np.float32))
    assert ATTRIBUTE in _load_error(path)


def test_png_is_not_a_model(tmp_path):
    path = tmp_path / "picture.png"
    nio.write_image(path, np.zeros((4, 4, 3), np.uint8))
    _load_error(path)


def test_missing_file(tmp_path):
    assert "not found" in _load_error(tmp_path / "nothing.exr")


def test_random_bytes(tmp_path):
    path = tmp_path / "noise.exr"
    path.write_bytes(np.random.default_rng(0).bytes(2048))
    _load_error(path)


def test_text_file(tmp_path):
    path = tmp_path / "notes.exr"
    path.write_text("this is not an image\n")
    _load_error(path)


@pytest.mark.parametrize("fraction", [0.03, 0.5, 0.97])
def test_truncated_file(tmp_path, fraction):
    path = _saved(tmp_path)
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * fraction)])
    _load_error(path)


def test_empty_file(tmp_path):
    path = tmp_path / "empty.exr"
    path.write_bytes(b"")
    _load_error(path)


# -- the header schema ---------------------------------------------------------------------------

@pytest.mark.parametrize("storage", ["float32", "float16"])
@pytest.mark.parametrize("kind", ["exact", "shift_invariant"])
def test_written_headers_validate_against_the_published_schema(tmp_path, storage, kind):
    path = save_model(_model(kind=kind, dtype=np.float64), tmp_path / "m.exr", storage=storage)
    header = json.loads(nio.read_image_metadata(path)[ATTRIBUTE])
    assert first_error(header, MODEL_HEADER_SCHEMA) is None
    # every schema property is written, the normalised kind's dual block only for that kind
    assert set(header) == set(load_schema(MODEL_HEADER_SCHEMA)["properties"]) - {"dual"}


def test_ragged_origins_in_a_header_are_refused(tmp_path):
    path = _saved(tmp_path)

    def ragged(doc):
        doc["geometry"]["pixels"]["origins"][1] = [[0.0, 0.0]]
    _rewrite(path, ragged)
    assert _load_error(path) == (f"{path}: geometry.pixels.origins: expected shape 3×2×2 (n_u × n_v × 2), "
                                 "got rows of different lengths")


def test_unknown_key_in_the_header_is_named_with_the_file(tmp_path):
    path = _saved(tmp_path)
    _rewrite(path, _set("W m^-2", "units", "flux"))
    assert _load_error(path) == f"{path}: units.flux: unknown key"
