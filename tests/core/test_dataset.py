"""Tests for the dataset folder (nearfield.dataset, DESIGN §9)."""
from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

import nearfield.io as nio
from nearfield.dataset import Dataset, load_dataset, write_manifest
from nearfield.dual import shift_invariant_dual
from nearfield.errors import FormatError
from nearfield.filters import split_filter
from nearfield.geometry import Grid, PixelMapping, TwoPlaneGeometry
from nearfield.model import LightFieldModel

N_U, N_V, N_S, N_T = 2, 2, 3, 4


def _geometry(setup: str) -> TwoPlaneGeometry:
    g = Grid.centred(N_U, N_V, 0.01)
    px = (PixelMapping.moving(g, N_S, N_T, 0.002) if setup == "A"
          else PixelMapping.fixed(g, N_S, N_T, 0.004))
    # the geometry block comes from a model, as process → model → simulate would share it
    m = LightFieldModel(TwoPlaneGeometry(0.0, 0.3, g, px), "bell",
                        np.zeros((N_U, N_V, N_T, N_S, 1)), channels=("Y",))
    return m.geometry


def _image(i, j, sign) -> np.ndarray:
    base = 1.0 + i + 10 * j + (0.5 if sign == "negative" else 0.0)
    return (base + np.arange(N_T * N_S, dtype=np.float32).reshape(N_T, N_S) / 100).astype(np.float32)


def _make(root: Path, setup: str = "A", split: bool = True) -> dict:
    """Write a valid dataset into ``root`` and return its manifest (minus format/version)."""
    root.mkdir(parents=True, exist_ok=True)
    geo = _geometry(setup)
    d = shift_invariant_dual("bell", 1e-4)
    sf = split_filter(d)
    scales = np.broadcast_to(np.array(sf.scales), (N_U, N_V, 2))
    images = []
    signs = ("positive", "negative") if split else ("signed",)
    for i in range(N_U):
        for j in range(N_V):
            for sign in signs:
                name = f"img_{i}_{j}_{sign}.exr"
                nio.write_image(root / name, _image(i, j, sign))
                images.append({"index": [i, j], "sign": sign, "file": name, "exposure": 0.5})
    manifest = {
        "setup": setup,
        "channels": ["Y"],
        "geometry": geo.to_dict(),
        "filter": {"basis": "bell", "dual_kind": "shift_invariant", "tolerance": 1e-4,
                   "split": split, "scales": scales},
        "images": images,
        "truth": {"source": "lambertian_disk"},
    }
    write_manifest(root, manifest)
    return manifest


@pytest.fixture
def ds_root(tmp_path) -> Path:
    root = tmp_path / "ds"
    _make(root)
    return root


def _manifest(root: Path) -> dict:
    return json.loads((root / "dataset.json").read_text())


def _write(root: Path, doc: dict) -> None:
    (root / "dataset.json").write_text(json.dumps(doc))


def _error(path, *names) -> str:
    with pytest.raises(FormatError) as info:
        load_dataset(path)
    msg = str(info.value)
    assert "\n" not in msg
    for n in names:
        assert str(n) in msg
    return msg


# -- valid datasets -----------------------------------------------------------------------------

@pytest.mark.parametrize("setup_kind", ["A", "B"])
@pytest.mark.parametrize("split", [True, False])
def test_load_and_read(tmp_path, setup_kind, split):
    root = tmp_path / "ds"
    written = _make(root, setup_kind, split)
    ds = load_dataset(root)
    assert isinstance(ds, Dataset)
    assert ds.root == root and ds.setup == setup_kind and ds.channels == ("Y",)
    assert ds.geometry.to_dict() == json.loads(nio.dumps(written["geometry"]))
    assert ds.filter["basis"] == "bell" and ds.filter["split"] is split
    assert ds.filter["scales"].shape == (N_U, N_V, 2)
    assert ds.truth == {"source": "lambertian_disk"}
    assert len(ds.images) == N_U * N_V * (2 if split else 1)
    for sign in (("positive", "negative") if split else ("signed",)):
        e = ds.entry(1, 0, sign)
        assert e.index == (1, 0) and e.exposures == (0.5,) and not e.bracketed
        img = ds.read(e)
        assert img.shape == (N_T, N_S, 1)
        assert np.array_equal(img[..., 0], _image(1, 0, sign))
    # the manifest path itself works too
    assert load_dataset(root / "dataset.json").setup == setup_kind
    assert sorted(p.name for p in root.iterdir() if p.name.startswith(".")) == []


def test_missing_entry_lookup(ds_root):
    ds = load_dataset(ds_root)
    with pytest.raises(FormatError, match="signed"):
        ds.entry(0, 0, "signed")


def test_brackets(ds_root):
    doc = _manifest(ds_root)
    e = doc["images"][0]
    nio.write_image(ds_root / "b1.png", np.zeros((N_T, N_S), np.uint8))
    nio.write_image(ds_root / "b2.png", np.full((N_T, N_S), 200, np.uint8))
    del e["file"], e["exposure"]
    e["brackets"] = [{"file": "b1.png", "exposure": 0.01}, {"file": "b2.png", "exposure": 0.04}]
    _write(ds_root, doc)
    ds = load_dataset(ds_root)
    entry = ds.entry(*e["index"], e["sign"])
    assert entry.bracketed and entry.exposures == (0.01, 0.04)
    assert ds.read(entry, 1).dtype == np.uint8 and ds.read(entry, 1).max() == 200


# -- errors -------------------------------------------------------------------------------------

def test_missing_manifest(tmp_path):
    _error(tmp_path / "nothing", "dataset.json", "not found")


def test_invalid_json(ds_root):
    (ds_root / "dataset.json").write_text('{"format": "nearfield-dataset", ')
    _error(ds_root, ds_root / "dataset.json", "JSON")


def test_nan_in_manifest(ds_root):
    doc = _manifest(ds_root)
    doc["geometry"]["d"] = float("nan")
    _write(ds_root, doc)  # json.dumps writes the token NaN
    _error(ds_root, ds_root / "dataset.json")


def test_missing_image_file(ds_root):
    (ds_root / "img_1_1_negative.exr").unlink()
    _error(ds_root, "img_1_1_negative.exr", "missing")


def test_duplicate_entry(ds_root):
    doc = _manifest(ds_root)
    doc["images"].append(copy.deepcopy(doc["images"][2]))
    _write(ds_root, doc)
    _error(ds_root, ds_root / "dataset.json", "duplicate")


def test_split_position_with_only_positive(ds_root):
    doc = _manifest(ds_root)
    doc["images"] = [e for e in doc["images"] if not (e["index"] == [1, 0] and e["sign"] == "negative")]
    _write(ds_root, doc)
    _error(ds_root, ds_root / "dataset.json", "[1, 0]", "negative")


def test_position_without_images(ds_root):
    doc = _manifest(ds_root)
    doc["images"] = [e for e in doc["images"] if e["index"] != [0, 1]]
    _write(ds_root, doc)
    _error(ds_root, ds_root / "dataset.json", "[0, 1]")


@pytest.mark.parametrize("index", [[2, 0], [0, -1], [0], [0.5, 1], [True, 0]])
def test_bad_index(ds_root, index):
    doc = _manifest(ds_root)
    doc["images"][3]["index"] = index
    _write(ds_root, doc)
    _error(ds_root, ds_root / "dataset.json", "images[3].index")


@pytest.mark.parametrize("where,key", [
    ((), "colour"), (("images", 0), "gain"), (("filter",), "print"), (("geometry", "grid"), "pitch"),
])
def test_unknown_key(ds_root, where, key):
    doc = _manifest(ds_root)
    d = doc
    for w in where:
        d = d[w]
    d[key] = 1
    _write(ds_root, doc)
    _error(ds_root, ds_root / "dataset.json", key)


@pytest.mark.parametrize("key", ["setup", "geometry", "filter", "images", "channels", "version"])
def test_missing_key(ds_root, key):
    doc = _manifest(ds_root)
    del doc[key]
    _write(ds_root, doc)
    _error(ds_root, ds_root / "dataset.json", key)


@pytest.mark.parametrize("mutate,key", [
    (lambda d: d.update(setup="C"), "setup"),
    (lambda d: d.update(version=2), "version"),
    (lambda d: d["filter"].update(basis="sinc"), "filter.basis"),
    (lambda d: d["filter"].update(dual_kind="exact"), "filter.dual_kind"),
    (lambda d: d["filter"].update(scales=[[1.0, 0.5]]), "filter.scales"),
    (lambda d: d["images"][1].update(sign="both"), "images[1].sign"),
    (lambda d: d["images"][1].update(exposure=-1.0), "images[1].exposure"),
    (lambda d: d["images"][1].update(pixel_to_m=[[1, 0], [0, 1]]), "images[1].pixel_to_m"),
    (lambda d: d.update(truth=[1, 2]), "truth"),
])
def test_bad_values(ds_root, mutate, key):
    doc = _manifest(ds_root)
    mutate(doc)
    _write(ds_root, doc)
    _error(ds_root, ds_root / "dataset.json", key)


def test_path_escaping_folder(ds_root):
    outside = ds_root.parent / "x.exr"
    nio.write_image(outside, _image(0, 0, "positive"))  # exists, so only the escape is wrong
    for name in ("../x.exr", str(outside)):
        doc = _manifest(ds_root)
        doc["images"][0]["file"] = name
        _write(ds_root, doc)
        _error(ds_root, ds_root / "dataset.json", "images[0].file", "outside")


def test_nan_in_image_on_read(ds_root):
    img = _image(0, 1, "positive")
    img[2, 1] = np.nan
    nio.write_image(ds_root / "img_0_1_positive.exr", img, allow_non_finite=True)
    ds = load_dataset(ds_root)  # the manifest is fine; pixels are checked on read
    with pytest.raises(FormatError) as info:
        ds.read(ds.entry(0, 1, "positive"))
    assert "img_0_1_positive.exr" in str(info.value) and "NaN" in str(info.value)


def test_wrong_image_size_on_read_setup_a(ds_root):
    nio.write_image(ds_root / "img_1_1_positive.exr", np.zeros((N_T + 1, N_S), np.float32))
    ds = load_dataset(ds_root)
    with pytest.raises(FormatError) as info:
        ds.read(ds.entry(1, 1, "positive"))
    assert "img_1_1_positive.exr" in str(info.value)
    assert f"{N_S}×{N_T}" in str(info.value)


def test_setup_b_images_may_have_camera_size(tmp_path):
    # Setup B images are camera photographs, resampled into M cells by processing.
    root = tmp_path / "ds"
    _make(root, "B")
    nio.write_image(root / "img_0_0_positive.exr", np.ones((7, 9), np.float32))
    ds = load_dataset(root)
    assert ds.read(ds.entry(0, 0, "positive")).shape == (7, 9, 1)


def test_wrong_channel_count_on_read(ds_root):
    nio.write_image(ds_root / "img_0_0_negative.exr", np.zeros((N_T, N_S, 3), np.float32))
    ds = load_dataset(ds_root)
    with pytest.raises(FormatError, match="channels"):
        ds.read(ds.entry(0, 0, "negative"))


def test_unreadable_image_on_read(ds_root):
    (ds_root / "img_0_0_negative.exr").write_bytes(b"garbage" * 10)
    ds = load_dataset(ds_root)
    with pytest.raises(FormatError, match="img_0_0_negative.exr"):
        ds.read(ds.entry(0, 0, "negative"))


# -- the schema's view of the optional blocks ----------------------------------------------------

def _camera_blocks(doc: dict) -> None:
    doc["camera"] = {"width": 8, "height": 6, "radiance_gain": 10.0,
                     "response": {"bit_depth": 8, "curve": "srgb", "gamma": None}}
    doc["screen"] = {"albedo": 0.8, "plane_z": 0.3, "half_size": [0.1, 0.1]}
    doc["sensor"] = {"scale": None, "black_level": 0, "saturation": None}
    doc["calibration"] = {"flat": {"file": "flat.exr", "exposure": 1.0, "radiance": 0.05}}


def test_documented_optional_blocks_load(ds_root):
    doc = _manifest(ds_root)
    _camera_blocks(doc)
    doc["truth"] = {"anything": [1, {"goes": None}]}
    doc["config"] = {"source": {"type": "x"}}
    _write(ds_root, doc)
    ds = load_dataset(ds_root)
    assert ds.extra["camera"]["response"]["gamma"] is None and ds.extra["screen"]["albedo"] == 0.8
    assert ds.extra["calibration"]["flat"]["radiance"] == 0.05
    assert ds.truth == {"anything": [1, {"goes": None}]}


@pytest.mark.parametrize("mutate,message", [
    (lambda d: d["camera"]["response"].update(bit_depth=12), "camera.response.bit_depth: 12 is not one of 8, 16"),
    (lambda d: d["camera"].update(colour="red"), "camera.colour: unknown key"),
    (lambda d: d["screen"].update(albedo=1.2), "screen.albedo: 1.2 is not ≤ 1"),
    (lambda d: d["sensor"].update(scale=-2.0), "sensor.scale: -2.0 is not > 0"),
    (lambda d: d["calibration"]["flat"].pop("radiance"), "calibration.flat.radiance: missing required key"),
    (lambda d: d["calibration"].update(registration={"file": "r.png", "markers": {}}),
     "calibration.registration.markers: expected at least 1 entry, got 0"),
    (lambda d: d.update(camera=None), "camera: expected an object, got null"),
])
def test_bad_optional_blocks_name_file_and_key(ds_root, mutate, message):
    doc = _manifest(ds_root)
    _camera_blocks(doc)
    mutate(doc)
    _write(ds_root, doc)
    assert _error(ds_root) == f"{ds_root / 'dataset.json'}: {message}"


def test_brackets_and_a_file_in_one_entry_are_refused(ds_root):
    doc = _manifest(ds_root)
    doc["images"][0]["brackets"] = [{"file": "img_0_0_positive.exr", "exposure": 0.01}]
    _write(ds_root, doc)
    _error(ds_root, ds_root / "dataset.json", "images[0].file", "not allowed in an entry with brackets")


def test_integral_numbers_count_as_integers(ds_root):
    """JSON has one number type: 2.0 is the integer 2 (JSON Schema's rule), read as an int."""
    doc = _manifest(ds_root)
    doc["geometry"]["grid"]["n_u"] = float(N_U)
    doc["version"] = 1.0
    doc["images"][0]["index"] = [0.0, 0.0]
    _write(ds_root, doc)
    ds = load_dataset(ds_root)
    assert type(ds.geometry.grid.n_u) is int and ds.images[0].index == (0, 0)
    assert all(type(x) is int for x in ds.images[0].index)


@pytest.mark.parametrize("mutate,message", [
    (lambda d: d["filter"].update(scales=np.ones((N_U, N_V + 1, 2)).tolist()),
     f"filter.scales: expected shape {N_U}×{N_V}×2 (n_u × n_v × 2), got {N_U}×{N_V + 1}×2"),
    (lambda d: d["geometry"]["pixels"].update(origins=[[[0, 0], [0, 0]], [[0, 0]]]),
     f"geometry.pixels.origins: expected shape {N_U}×{N_V}×2 (n_u × n_v × 2), got rows of different lengths"),
    (lambda d: d["images"][3].update(index=[N_U, 0]), f"images[3].index: [{N_U}, 0] outside the {N_U}×{N_V} grid"),
])
def test_shapes_and_indices_are_checked_against_the_grid(ds_root, mutate, message):
    doc = _manifest(ds_root)
    mutate(doc)
    _write(ds_root, doc)
    assert _error(ds_root) == f"{ds_root / 'dataset.json'}: {message}"
