"""process refuses impossible input and warns on implausible input (committed datasets, damaged)."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from nearfield import io
from nearfield.app.cli import main
from nearfield.dataset import load_dataset
from nearfield.errors import FormatError
from nearfield.modelfile import save_model
from nearfield.process.pipeline import process_dataset, read_report, report_path, report_status

ROOT = Path(__file__).resolve().parents[2]
COMMITTED = ROOT / "datasets_synthetic"
NAME = "images/pos_02_02_positive.exr"


def _copy(tmp_path, name="lambertian_disk_A", *, tags: bool = True) -> Path:
    """A committed dataset; ``tags=False`` strips the simulator's position/sign tags, as a
    real rig's photographs have none (mislabelled files are then only a warning)."""
    ds = tmp_path / "ds"
    shutil.copytree(COMMITTED / name, ds)
    if not tags:
        for e in _manifest(ds)["images"]:
            for f in [e["file"]] if "file" in e else [b["file"] for b in e["brackets"]]:
                io.write_image(ds / f, io.read_image(ds / f))
    return ds


def _tags(f: Path) -> dict:
    return {k: v for k, v in io.read_image_metadata(f).items() if k.startswith("nearfield:")}


def _manifest(ds: Path) -> dict:
    return json.loads((ds / "dataset.json").read_text())


def _save_manifest(ds: Path, m: dict) -> None:
    (ds / "dataset.json").write_text(json.dumps(m))


def _refused(ds: Path, *needles: str) -> str:
    """process through the CLI: exit 2, one 'error: ' line containing every needle, nothing written."""
    r = CliRunner().invoke(main, ["process", str(ds)])
    lines = r.output.strip().splitlines()
    assert r.exit_code == 2, r.output
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    for n in needles:
        assert n in lines[0], (n, r.output)
    assert not (ds / "model.exr").exists() and not (ds / "model.report.json").exists()
    return lines[0]


# -- refused: integer counts without a declared scale ------------------------------------

def _write_uint32_exr(path: Path, pixels: np.ndarray) -> None:
    """An EXR of 32-bit unsigned integer channels (EXR has no 16-bit integer type)."""
    import OpenImageIO as oiio
    h, w, c = pixels.shape
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), oiio.ImageSpec(w, h, c, oiio.UINT))
    assert out.write_image(np.ascontiguousarray(pixels, np.uint32))
    out.close()


def _to_png16(ds: Path, m: dict, e: dict, pixels: np.ndarray) -> Path:
    """Replace entry e's image by a 16-bit PNG of ``pixels`` (a raw sensor's counts)."""
    (ds / e["file"]).unlink()
    e["file"] = str(Path(e["file"]).with_suffix(".png"))
    io.write_image(ds / e["file"], pixels.astype(np.uint16))
    return ds / e["file"]


def test_integer_pixels_in_a_float_radiometric_exr_are_refused(tmp_path):
    ds = _copy(tmp_path)
    f = ds / NAME
    img = io.read_image(f)
    _write_uint32_exr(f, np.rint(img / img.max() * 65535))
    assert io.read_image(f).dtype == np.uint32
    _refused(ds, "pos_02_02_positive.exr", "uint32", "sensor.scale")


def test_integer_png_without_a_scale_is_refused(tmp_path):
    ds = _copy(tmp_path)
    m = _manifest(ds)
    e = m["images"][12]
    img = io.read_image(ds / e["file"])
    f = _to_png16(ds, m, e, np.rint(img / img.max() * 65535))
    _save_manifest(ds, m)
    _refused(ds, f.name, "uint16", "sensor.scale")


def test_integer_counts_with_a_declared_scale_give_the_float_model(tmp_path):
    """(counts − black_level)·scale = J/m²: the same model as the float data, to the
    quantisation; pixels at 65535 are counted as saturated."""
    ref = process_dataset(_copy(tmp_path / "a")).model.coefficients
    ds = _copy(tmp_path / "b")
    m = _manifest(ds)
    peak = max(float(io.read_image(ds / e["file"]).max()) for e in m["images"])
    scale, black = peak / 60000.0, 100.0
    for n, e in enumerate(m["images"]):
        counts = np.rint(io.read_image(ds / e["file"]).astype(np.float64) / scale + black)
        if n == 12:
            counts[0, 0, 0] = 65535        # one clipped pixel
        _to_png16(ds, m, e, counts)
    m["sensor"].update({"scale": scale, "black_level": black})
    _save_manifest(ds, m)
    res = process_dataset(ds)
    c = res.model.coefficients
    i, j = m["images"][12]["index"]
    c[i, j] = ref[i, j]                    # the position with the clipped pixel
    assert np.max(np.abs(c - ref)) < 2e-3 * np.max(np.abs(ref))
    assert res.report["saturated_pixels"] == 1 and "1 saturated pixels" in res.report["warnings"]


# -- refused: content that is not what the extension says --------------------------------

def test_png_renamed_exr_is_refused(tmp_path):
    ds = _copy(tmp_path)
    f = ds / NAME
    img = io.read_image(f)
    png = tmp_path / "x.png"
    io.write_image(png, np.clip(img / img.max() * 255, 0, 255).astype(np.uint8))
    shutil.copyfile(png, f)
    _refused(ds, "pos_02_02_positive.exr", "PNG")


# -- refused: one file named twice ----------------------------------------------------------

def test_two_image_entries_naming_one_file_are_refused(tmp_path):
    ds = _copy(tmp_path)
    m = _manifest(ds)
    m["images"][1]["file"] = "images/./../images/" + Path(m["images"][0]["file"]).name
    _save_manifest(ds, m)
    line = _refused(ds, "images[0]", "images[1]", "same file")
    with pytest.raises(FormatError, match=r"images\[0\].*images\[1\]"):
        load_dataset(ds)
    assert line


def test_a_calibration_shot_naming_an_image_file_is_refused(tmp_path):
    ds = _copy(tmp_path)
    m = _manifest(ds)
    m["calibration"] = {"dark": [{"file": m["images"][3]["file"]}]}
    _save_manifest(ds, m)
    _refused(ds, "images[3]", "calibration.dark[0].file")


# -- refused: split images that hold no measurement ----------------------------------------

def test_a_split_image_that_saw_no_light_is_kept(tmp_path):
    """An all-zero image is a filter part that no light reached (small source, border
    position): legitimate, unlike one negative everywhere."""
    ds = _copy(tmp_path)
    m = _manifest(ds)
    f = ds / m["images"][12]["file"]
    io.write_image(f, np.zeros_like(io.read_image(f)), attributes=_tags(f))
    assert process_dataset(ds).model_path.is_file()


@pytest.mark.parametrize("how", ["negative", "denormal", "exposure"])
def test_split_image_without_positive_signal_is_refused(tmp_path, how):
    ds = _copy(tmp_path)
    m = _manifest(ds)
    if how == "exposure":
        m["images"][12]["exposure"] = 1e308
        _save_manifest(ds, m)
    else:
        f = ds / m["images"][12]["file"]
        img = io.read_image(f)
        new = {"negative": -img, "zero": np.zeros_like(img),
               "denormal": (img / img.max() * 1e-40).astype(np.float32)}[how]
        io.write_image(f, new.astype(np.float32))
    _refused(ds, Path(m["images"][12]["file"]).name)


def test_all_images_negative_are_refused(tmp_path):
    ds = _copy(tmp_path)
    for e in _manifest(ds)["images"]:
        io.write_image(ds / e["file"], -io.read_image(ds / e["file"]))
    _refused(ds, "no positive value")


# -- refused: file tags that contradict the manifest ---------------------------------------

@pytest.mark.parametrize("pos, sign", [("3,0", "positive"), ("2,2", "negative")])
def test_file_tags_contradicting_the_manifest_are_refused(tmp_path, pos, sign):
    ds = _copy(tmp_path)
    f = ds / NAME
    io.write_image(f, io.read_image(f), attributes={"nearfield:position": pos, "nearfield:sign": sign})
    _refused(ds, "pos_02_02_positive.exr", "(2, 2, positive)", f"({pos.replace(',', ', ')}, {sign})")


def test_matching_file_tags_pass(tmp_path):
    ds = _copy(tmp_path)
    for e in _manifest(ds)["images"]:
        f = ds / e["file"]
        i, j = e["index"]
        io.write_image(f, io.read_image(f), attributes={"nearfield:position": f"{i},{j}",
                                                        "nearfield:sign": e["sign"]})
    assert process_dataset(ds).model_path.is_file()


def test_ldr_bracket_tags_are_checked(tmp_path):
    ds = _copy(tmp_path, "slide_projector_B")
    e = next(e for e in _manifest(ds)["images"] if e["index"] == [1, 2] and e["sign"] == "negative")
    f = ds / e["brackets"][1]["file"]
    img = io.read_image(f)
    assert img.dtype.kind == "u"                    # legitimately integer codes
    io.write_image(f, img, attributes={"nearfield:position": "2,1", "nearfield:sign": "negative"})
    assert io.read_image_metadata(f)["nearfield:position"] == "2,1"
    _refused(ds, f.name, "(1, 2, negative)", "(2, 1, negative)")


# -- warned: implausible but possible --------------------------------------------------------

def test_a_swapped_pair_is_reported(tmp_path):
    """The centre pair of the disk swapped (32 % error against the truth): its negative image
    no longer fits the positive images (residual 0.66 of the negative energy, 0.05 unswapped)."""
    ds = _copy(tmp_path, tags=False)
    m = _manifest(ds)
    for e in m["images"]:
        if e["index"] == [2, 2]:
            e["sign"] = {"positive": "negative", "negative": "positive"}[e["sign"]]
    _save_manifest(ds, m)
    r = CliRunner().invoke(main, ["process", str(ds)])
    assert r.exit_code == 0, r.output
    assert "position (2, 2) looks like a swapped positive/negative pair" in r.output
    rep = io.read_json(ds / "model.report.json")
    assert rep["pair_consistency"]["suspected_swaps"] == [[2, 2]]


def test_every_pair_swapped_is_reported(tmp_path):
    ds = _copy(tmp_path, tags=False)
    m = _manifest(ds)
    for e in m["images"]:
        e["sign"] = {"positive": "negative", "negative": "positive"}[e["sign"]]
    _save_manifest(ds, m)
    rep = process_dataset(ds).report
    assert any("the scaled negative images carry" in w for w in rep["warnings"]), rep["warnings"]


def test_committed_datasets_raise_no_consistency_warning(tmp_path):
    for name in ("lambertian_disk_A", "goniometric_A"):
        rep = process_dataset(_copy(tmp_path / name, name)).report
        c = rep["pair_consistency"]
        assert c["residual"] < 0.1 and c["suspected_swaps"] == []
        assert c["expected_range"][0] < c["negative_to_positive"] < c["expected_range"][1]
        assert not any("swapped" in w or "identical" in w for w in rep["warnings"]), rep["warnings"]


def test_identical_images_are_reported(tmp_path):
    ds = _copy(tmp_path, tags=False)
    m = _manifest(ds)
    src = ds / m["images"][12]["file"]
    for e in m["images"]:
        if ds / e["file"] != src:
            shutil.copyfile(src, ds / e["file"])
    rep = process_dataset(ds).report
    assert any(f"all {len(m['images'])} images are identical" in w for w in rep["warnings"]), rep["warnings"]


def test_two_identical_images_are_reported(tmp_path):
    ds = _copy(tmp_path, tags=False)
    m = _manifest(ds)
    shutil.copyfile(ds / m["images"][4]["file"], ds / m["images"][7]["file"])
    rep = process_dataset(ds).report
    w = [w for w in rep["warnings"] if "identical" in w]
    assert w and Path(m["images"][4]["file"]).name in w[0] and Path(m["images"][7]["file"]).name in w[0]


# -- model and report in step -----------------------------------------------------------------

def test_a_report_left_from_another_model_is_detected(tmp_path):
    ds = _copy(tmp_path)
    out = tmp_path / "m.exr"
    res = process_dataset(ds, out)
    rep = io.read_json(report_path(out))
    assert rep["model_sha256"] and read_report(out) == rep and report_status(out)[1] == "ok"
    # a second run killed between its model and its report: new model, old report
    save_model(res.model.to_shift_invariant(), out)
    assert read_report(out) is None
    rep2, why = report_status(out)
    assert rep2 is None and "stale" in why and "m.report.json" in why
    out.unlink()
    assert read_report(out) is None


def test_a_swapped_pair_of_tagged_files_is_refused(tmp_path):
    """With the simulator's tags, a swap is not a suspicion but a contradiction."""
    ds = _copy(tmp_path)
    m = _manifest(ds)
    for e in m["images"]:
        if e["index"] == [2, 2]:
            e["sign"] = {"positive": "negative", "negative": "positive"}[e["sign"]]
    _save_manifest(ds, m)
    _refused(ds, "(2, 2, negative)", "(2, 2, positive)")
