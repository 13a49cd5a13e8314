"""Every CLI verb given truncated files, NaN pixels, wrong shapes and random bytes:
one line ``error: …`` on stderr (no traceback), exit status 2, and nothing written (the
output file or folder is absent, the input folder unchanged).

Inputs are copies of the committed ci datasets (lambertian_disk_A: float EXR images;
slide_projector_B: LDR PNG brackets, dark frames, flat field, registration shot), a model
that ``process`` made from one, the room scene and the ci configs. Random bytes and
truncation points come from hypothesis (few examples, no deadline: each example runs a verb).
Corruptions that may leave a *valid* file (flipped bytes, random --set values) accept
success too, but then only with exit 0.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nearfield import io
from nearfield.app.cli import main
from nearfield.modelfile import ATTRIBUTE, load_model, save_model

ROOT = Path(__file__).resolve().parents[2]
DATASETS = ROOT / "datasets_synthetic"
CONFIGS = ROOT / "configs"
SCENE = CONFIGS / "scenes" / "room.toml"
# NEARFIELD_FUZZ_EXAMPLES=200 explores further (random, not the fixed default examples)
_FUZZ = int(os.environ.get("NEARFIELD_FUZZ_EXAMPLES", "0"))
FEW = settings(max_examples=_FUZZ or 6, deadline=None, derandomize=not _FUZZ,
               suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


# -- the contract ---------------------------------------------------------------------------

def _snapshot(folder: Path) -> dict:
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def fails_cleanly(args, *, absent=(), unchanged=None, code=2):
    """Run the CLI; assert one-line error on stderr, exit ``code`` (2: bad input; 1: the
    library found the failure while computing, a NumericalError), no traceback, the ``absent``
    paths absent (and no temporary leftovers beside them), ``unchanged`` = (folder,
    snapshot) untouched. Returns the error line."""
    before = {p: sorted(x.name for x in p.parent.iterdir()) if p.parent.exists() else None
              for p in map(Path, absent)}
    r = CliRunner().invoke(main, [str(a) for a in args])
    assert r.exception is None or isinstance(r.exception, SystemExit), \
        f"{args}: {type(r.exception).__name__}: {r.exception}"
    assert r.exit_code == code, (args, r.output)
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), (args, r.stderr)
    assert "Traceback" not in r.output
    for p, names in before.items():
        assert not p.exists(), f"{p} was written"
        if names is not None:
            assert sorted(x.name for x in p.parent.iterdir()) == names, "temporary files left"
    if unchanged is not None:
        folder, snap = unchanged
        assert _snapshot(folder) == snap, f"{folder} changed"
    return lines[0]


def ok_or_fails_cleanly(args, *, absent=()):
    r = CliRunner().invoke(main, [str(a) for a in args])
    assert r.exception is None or isinstance(r.exception, SystemExit), \
        f"{args}: {type(r.exception).__name__}: {r.exception}"
    if r.exit_code == 0:
        return None
    assert r.exit_code == 2, (args, r.output)
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), (args, r.stderr)
    for p in map(Path, absent):
        assert not p.exists(), f"{p} was written"
    return lines[0]


@contextmanager
def scratch():
    with tempfile.TemporaryDirectory(prefix="nf_robust_") as d:
        yield Path(d)


# -- inputs ---------------------------------------------------------------------------------



def _model_variant(good, folder: Path, how: str, rng=None) -> Path:
    """Broken copies of the model file: truncated, random bytes, NaN pixel, wrong shape,
    wrong channel count, header removed."""
    out = folder / f"model_{how}.exr"
    data = good["bytes"]
    # the pixel breaks are made on the mosaic layout (one R, G, B image of all measures)
    mosaic = save_model(load_model(good["model"]), folder / f"mosaic_{how}.exr", layout="mosaic")
    pix = io.read_image(mosaic)
    hdr = {ATTRIBUTE: io.read_image_metadata(mosaic)[ATTRIBUTE]}
    if how == "truncated":
        out.write_bytes(data[: len(data) * 2 // 3])
    elif how == "random":
        out.write_bytes(np.random.default_rng(7).bytes(4096))
    elif how == "nan":
        p = pix.copy()
        p[p.shape[0] // 2, 3, 1] = np.nan
        io.write_image(out, p, attributes=hdr, channel_names=["R", "G", "B"], allow_non_finite=True)
    elif how == "shape":
        io.write_image(out, pix[:, :-3].copy(), attributes=hdr, channel_names=["R", "G", "B"])
    elif how == "channels":
        io.write_image(out, pix[..., :1].copy(), attributes=hdr, channel_names=["Y"])
    elif how == "no_header":
        io.write_image(out, pix)
    return out


MODEL_BREAKS = ["truncated", "random", "nan", "shape", "channels", "no_header"]


# =========================================================================================
# model files: info, evaluate, render (both backends), view
# =========================================================================================

@pytest.mark.parametrize("how", MODEL_BREAKS)
def test_model_consumers_refuse_a_broken_model(good, tmp_path, how):
    bad = _model_variant(good, tmp_path, how)
    msg = fails_cleanly(["info", bad])
    assert str(bad) in msg
    fails_cleanly(["evaluate", bad, "-z", "0.5", "-o", tmp_path / "e.exr"],
                  absent=[tmp_path / "e.exr", tmp_path / "e.png"])
    fails_cleanly(["render", bad, "--scene", SCENE, "--spp", "1", "-o", tmp_path / "r.exr"],
                  absent=[tmp_path / "r.exr", tmp_path / "r.png"])


@pytest.mark.parametrize("how", ["truncated", "random", "nan"])
def test_gpu_verbs_refuse_a_broken_model(good, tmp_path, how):
    bad = _model_variant(good, tmp_path, how)
    fails_cleanly(["render", bad, "--scene", SCENE, "--backend", "gl", "-o", tmp_path / "g.exr"],
                  absent=[tmp_path / "g.exr", tmp_path / "g.png"])
    fails_cleanly(["view", bad, "--headless", "--frames", "1", "--screenshot", tmp_path / "v.png"],
                  absent=[tmp_path / "v.png"])


@FEW
@given(frac=st.floats(0.0, 0.999))
def test_truncated_model_anywhere(good, frac):
    with scratch() as d:
        bad = d / "cut.exr"
        data = good["bytes"]
        bad.write_bytes(data[: int(frac * len(data))])
        fails_cleanly(["info", bad])
        fails_cleanly(["evaluate", bad, "-z", "0.3", "-o", d / "e.exr"], absent=[d / "e.exr"])


@FEW
@given(blob=st.binary(min_size=0, max_size=3000))
def test_random_bytes_as_model(good, blob):
    with scratch() as d:
        bad = d / "blob.exr"
        bad.write_bytes(blob)
        fails_cleanly(["info", bad])
        fails_cleanly(["render", bad, "--scene", SCENE, "--spp", "1", "-o", d / "r.exr"],
                      absent=[d / "r.exr"])


@FEW
@given(pos=st.integers(0, 10 ** 9), byte=st.integers(0, 255))
def test_one_corrupted_byte_in_the_model(good, pos, byte):
    """A changed byte may leave a valid file (a changed pixel value): then info must succeed;
    otherwise (header, compressed block, NaN) a clean error."""
    with scratch() as d:
        data = bytearray(good["bytes"])
        data[pos % len(data)] = byte
        bad = d / "flip.exr"
        bad.write_bytes(bytes(data))
        ok_or_fails_cleanly(["info", bad])


def test_scene_file_broken(good, tmp_path):
    text = SCENE.read_bytes()
    for name, content in (("cut", text[: len(text) // 3]), ("rand", np.random.default_rng(3).bytes(500)),
                          ("empty", b""), ("notes", b"[camera]\nwidth = -3\n")):
        s = tmp_path / f"{name}.toml"
        s.write_bytes(content)
        fails_cleanly(["render", good["model"], "--scene", s, "--spp", "1", "-o", tmp_path / "r.exr"],
                      absent=[tmp_path / "r.exr"])
        fails_cleanly(["view", good["model"], "--scene", s, "--headless", "--frames", "1",
                       "--screenshot", tmp_path / "v.png"], absent=[tmp_path / "v.png"])


def test_render_compare_with_a_broken_reference(good, tmp_path):
    ref = tmp_path / "ref.exr"
    io.write_image(ref, np.zeros((7, 5, 3), np.float32))         # the camera renders 160×120
    fails_cleanly(["render", good["model"], "--scene", SCENE, "--spp", "1", "--compare", ref,
                   "-o", tmp_path / "r.exr"], absent=[tmp_path / "r.exr"])
    ref.write_bytes(b"\x76\x2f\x31\x01" + b"\x00" * 40)              # EXR magic, then nothing
    fails_cleanly(["render", good["model"], "--scene", SCENE, "--spp", "1", "--compare", ref,
                   "-o", tmp_path / "r.exr"], absent=[tmp_path / "r.exr"])


# =========================================================================================
# datasets: process, info, evaluate --truth
# =========================================================================================

def _copy(name: str, d: Path) -> Path:
    out = d / name
    shutil.copytree(DATASETS / name, out)
    return out


def _process_fails(ds: Path, out_dir: Path, code=2):
    snap = _snapshot(ds)
    return fails_cleanly(["process", ds, "-o", out_dir / "m.exr"],
                         absent=[out_dir / "m.exr", out_dir / "m.report.json"], unchanged=(ds, snap), code=code)


@FEW
@given(frac=st.floats(0.0, 0.999), which=st.integers(0, 49))
def test_process_truncated_image(frac, which):
    with scratch() as d:
        ds = _copy("lambertian_disk_A", d)
        f = sorted((ds / "images").glob("*.exr"))[which]
        data = f.read_bytes()
        f.write_bytes(data[: int(frac * len(data))])
        assert f.name in _process_fails(ds, d)


@FEW
@given(blob=st.binary(max_size=2000), which=st.integers(0, 49))
def test_process_random_bytes_image(blob, which):
    with scratch() as d:
        ds = _copy("lambertian_disk_A", d)
        f = sorted((ds / "images").glob("*.exr"))[which]
        f.write_bytes(blob)
        assert f.name in _process_fails(ds, d)


@FEW
@given(row=st.integers(0, 31), col=st.integers(0, 31), ch=st.integers(0, 2),
       value=st.sampled_from([np.nan, np.inf, -np.inf]), which=st.integers(0, 49))
def test_process_non_finite_pixel(row, col, ch, value, which):
    with scratch() as d:
        ds = _copy("lambertian_disk_A", d)
        f = sorted((ds / "images").glob("*.exr"))[which]
        img = io.read_image(f)
        img[row, col, ch] = value
        io.write_image(f, img, allow_non_finite=True)
        assert f.name in _process_fails(ds, d)


@FEW
@given(h=st.integers(1, 40), w=st.integers(1, 40), c=st.sampled_from([1, 2, 3, 4]))
def test_process_image_of_the_wrong_shape(h, w, c):
    with scratch() as d:
        ds = _copy("lambertian_disk_A", d)
        f = ds / "images" / "pos_03_01_negative.exr"
        if (h, w, c) == (32, 32, 3):
            c = 4
        io.write_image(f, np.ones((h, w, c), np.float32))
        assert f.name in _process_fails(ds, d)


@FEW
@given(frac=st.floats(0.0, 0.999))
def test_process_and_info_with_a_truncated_manifest(frac):
    with scratch() as d:
        ds = _copy("lambertian_disk_A", d)
        m = ds / "dataset.json"
        data = m.read_bytes()
        m.write_bytes(data[: int(frac * len(data))])
        assert "dataset.json" in _process_fails(ds, d)
        fails_cleanly(["info", ds])


@FEW
@given(blob=st.binary(max_size=1500))
def test_process_and_info_with_random_bytes_as_manifest(blob):
    with scratch() as d:
        ds = _copy("lambertian_disk_A", d)
        (ds / "dataset.json").write_bytes(blob)
        _process_fails(ds, d)
        fails_cleanly(["info", ds])


_JSON_VALUES = st.recursive(st.none() | st.booleans() | st.integers(-10 ** 6, 10 ** 6)
                            | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=8),
                            lambda inner: st.lists(inner, max_size=4)
                            | st.dictionaries(st.text(max_size=6), inner, max_size=3), max_leaves=8)


def _paths(obj, prefix=()):
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for n, v in enumerate(obj[:3]):
            yield from _paths(v, prefix + (n,))


def _replace_one_manifest_value(ds: Path, data, keep) -> None:
    """Replace the value at one key path of ``ds``/dataset.json (drawn among the paths
    ``keep`` accepts) by any JSON value."""
    doc = json.loads((ds / "dataset.json").read_text())
    path = data.draw(st.sampled_from([p for p in _paths(doc) if p and keep(p)]))
    node = doc
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = data.draw(_JSON_VALUES)
    (ds / "dataset.json").write_text(json.dumps(doc))


@FEW
@given(data=st.data())
def test_process_manifest_with_a_value_replaced(data):
    """Any one value of dataset.json replaced by any JSON value: clean error or success."""
    with scratch() as d:
        ds = _copy("lambertian_disk_A", d)
        _replace_one_manifest_value(ds, data, lambda p: p[0] not in ("truth", "config"))
        ok_or_fails_cleanly(["process", ds, "-o", d / "m.exr"], absent=[d / "m.exr"])


@FEW
@given(data=st.data())
def test_process_setup_b_manifest_with_a_value_replaced(data):
    """Setup B reads camera, screen and calibration blocks (response curve, dark frames,
    flat field, registration markers): any one value replaced → clean error or success."""
    with scratch() as d:
        ds = _copy("slide_projector_B", d)
        _replace_one_manifest_value(ds, data, lambda p: p[0] in ("camera", "screen", "calibration", "filter"))
        ok_or_fails_cleanly(["process", ds, "-o", d / "m.exr"], absent=[d / "m.exr"])


@pytest.mark.parametrize("target, how", [
    ("images/pos_01_02_positive_e1.png", "truncated"),
    ("images/pos_01_02_positive_e1.png", "random"),
    ("images/pos_01_02_positive_e1.png", "shape"),
    ("images/pos_01_02_positive_e1.png", "depth"),
    ("calibration/dark_e0_01.png", "random"),
    ("calibration/flat.exr", "nan"),
    ("calibration/flat.exr", "truncated"),
    ("calibration/registration.png", "random"),
    ("calibration/registration.png", "blank"),
])
def test_process_setup_b_with_a_broken_bracket_or_calibration_shot(tmp_path, target, how):
    ds = _copy("slide_projector_B", tmp_path)
    f = ds / target
    if how == "truncated":
        f.write_bytes(f.read_bytes()[:200])
    elif how == "random":
        f.write_bytes(np.random.default_rng(11).bytes(5000))
    elif how == "shape":
        img = io.read_image(f)
        io.write_image(f, img[:-5, :-2].copy())
    elif how == "depth":
        img = io.read_image(f)
        io.write_image(f, (img.astype(np.uint16) * 257))
    elif how == "nan":
        img = io.read_image(f)
        img[2, 3, 0] = np.nan
        io.write_image(f, img, allow_non_finite=True)
    elif how == "blank":
        img = io.read_image(f)
        io.write_image(f, np.zeros_like(img))
    msg = _process_fails(ds, tmp_path)
    # a bracket is named by its image (the set of brackets of one image), a shot by its file
    name = f.stem.rsplit("_", 1)[0] if f.parent.name == "images" else f.name
    assert name in msg or "marker" in msg, msg


def test_evaluate_with_a_broken_truth_dataset(good, tmp_path):
    ds = _copy("lambertian_disk_A", tmp_path)
    plane = ds / "truth" / "plane_1.exr"
    z = json.loads((ds / "dataset.json").read_text())["truth"]
    zs = [p["z"] for p in z["planes"]] if "planes" in z else None
    for how in ("random", "nan", "shape"):
        if how == "random":
            plane.write_bytes(np.random.default_rng(2).bytes(300))
        elif how == "nan":
            img = np.ones((16, 16, 3), np.float32)
            img[1, 1, 1] = np.nan
            io.write_image(plane, img, allow_non_finite=True)
        else:
            io.write_image(plane, np.ones((5, 3, 3), np.float32))
        fails_cleanly(["evaluate", good["model"], "-z", str(zs[1] if zs else 0.105), "--truth", ds,
                       "-o", tmp_path / "e.exr"], absent=[tmp_path / "e.exr", tmp_path / "e_truth.exr"])


# =========================================================================================
# configs: simulate-acquire, study; filter sets: filters, info
# =========================================================================================

@FEW
@given(frac=st.floats(0.0, 0.999))
def test_simulate_acquire_and_study_with_a_truncated_config(frac):
    with scratch() as d:
        text = (CONFIGS / "lambertian_disk_A.ci.toml").read_bytes()
        base = (CONFIGS / "lambertian_disk_A.toml").read_bytes()
        # a self-contained config (no `extends`), cut anywhere
        whole = base + b"\n" + text.split(b"\n", 1)[1]
        cfg = d / "c.toml"
        cfg.write_bytes(whole[: int(frac * len(whole))])
        # a cut between two tables can leave a valid config: --explain validates it in full
        # without simulating (nothing is written either way)
        ok_or_fails_cleanly(["simulate-acquire", cfg, "--explain", "-o", d / "sim"], absent=[d / "sim"])
        assert not (d / "sim").exists()
        # an acquisition config, whole or cut, is never a study
        fails_cleanly(["study", cfg, "-o", d / "study"], absent=[d / "study"])


@FEW
@given(blob=st.binary(max_size=1500))
def test_simulate_acquire_and_study_with_random_bytes(blob):
    with scratch() as d:
        cfg = d / "c.toml"
        cfg.write_bytes(blob)
        fails_cleanly(["simulate-acquire", cfg, "-o", d / "sim"], absent=[d / "sim"])
        fails_cleanly(["study", cfg, "-o", d / "study"], absent=[d / "study"])


_KEYS = ["grid.n_u", "grid.h", "grid.centre", "setup.d", "setup.z_s", "sensor.n_s", "sensor.pitch",
         "sensor.exposure", "source.radius", "source.radiance", "filter.basis", "filter.tolerance",
         "filter.dual_kind", "simulation.spp", "simulation.seed", "evaluation.planes",
         "evaluation.cells", "effects.sensor_noise"]
_TOML_VALUES = st.one_of(
    st.integers(-10 ** 12, 10 ** 12).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(lambda x: {"nan": "nan", "inf": "inf",
                                                                 "-inf": "-inf"}.get(repr(x), repr(x))),
    st.text(alphabet="abcxyz_ 0.", max_size=6).map(lambda s: json.dumps(s)),
    st.lists(st.floats(-1e30, 1e30), max_size=4).map(lambda v: "[" + ", ".join(map(repr, v)) + "]"),
    st.sampled_from(["true", "[]", "{}", "1e400", "-0.0", "5e-324"]))


@FEW
@given(key=st.sampled_from(_KEYS), value=_TOML_VALUES)
def test_simulate_acquire_with_any_set_value(key, value):
    """--set KEY=<anything>: the config is validated in full by --explain (nothing is
    simulated or written): success, or one clean line naming the problem."""
    with scratch() as d:
        ok_or_fails_cleanly(["simulate-acquire", CONFIGS / "lambertian_disk_A.ci.toml", "--explain",
                             "-o", d / "sim", "--set", f"{key}={value}"], absent=[d / "sim"])
        assert not (d / "sim").exists()


@pytest.mark.parametrize("how", ["truncated", "random", "empty"])
def test_simulate_acquire_with_a_broken_input_file(tmp_path, how):
    cfgs = tmp_path / "configs"
    shutil.copytree(CONFIGS, cfgs, ignore=shutil.ignore_patterns("studies", "scenes"))
    ies = cfgs / "ies" / "downlight_example.ies"
    data = ies.read_bytes()
    ies.write_bytes({"truncated": data[: len(data) // 2], "random": np.random.default_rng(5).bytes(800),
                     "empty": b""}[how])
    msg = fails_cleanly(["simulate-acquire", cfgs / "goniometric_A.ci.toml", "-o", tmp_path / "sim"],
                        absent=[tmp_path / "sim"])
    assert "downlight_example.ies" in msg
    slide = tmp_path / "slide.png"
    slide.write_bytes({"truncated": (ROOT / "datasets_synthetic/slide_projector_B/calibration/registration.png")
                       .read_bytes()[:300], "random": np.random.default_rng(6).bytes(900), "empty": b""}[how])
    msg = fails_cleanly(["simulate-acquire", cfgs / "slide_projector_A.ci.toml", "--set",
                         f'source.slide="{slide}"', "-o", tmp_path / "sim"], absent=[tmp_path / "sim"])
    assert "slide.png" in msg


@FEW
@given(spacing=st.text(max_size=8), grid=st.text(max_size=6))
def test_filters_with_any_spacing_and_grid_text(spacing, grid):
    with scratch() as d:
        ok_or_fails_cleanly(["filters", "--spacing", spacing, "--grid", grid, "--dpi", "40",
                             "-o", d / "f"], absent=[d / "f"])


@FEW
@given(frac=st.floats(0.0, 0.999), blob=st.binary(max_size=600))
def test_info_on_a_broken_filter_set(frac, blob, tmp_path_factory):
    base = tmp_path_factory.getbasetemp() / "filterset"
    if not (base / "filters.json").exists():
        r = CliRunner().invoke(main, ["filters", "--grid", "3x3", "--dpi", "40", "-o", str(base)])
        assert r.exit_code == 0, r.output
    with scratch() as d:
        fs = d / "fs"
        shutil.copytree(base, fs)
        data = (fs / "filters.json").read_bytes()
        (fs / "filters.json").write_bytes(data[: int(frac * len(data))])
        fails_cleanly(["info", fs])
        (fs / "filters.json").write_bytes(blob)
        fails_cleanly(["info", fs])


def test_output_paths_that_cannot_be_written(good, tmp_path):
    """An output under a file (or in a place that cannot hold it): one line naming the
    target, not a traceback naming a temporary file."""
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    msg = fails_cleanly(["process", good["dataset"], "-o", blocker / "m.exr"])
    assert str(blocker / "m.exr") in msg and ".tmp" not in msg
    fails_cleanly(["evaluate", good["model"], "-z", "0.5", "-o", blocker / "e.exr"])
    fails_cleanly(["filters", "--grid", "2x2", "--dpi", "30", "-o", blocker / "f"])
    fails_cleanly(["simulate-acquire", CONFIGS / "lambertian_disk_A.ci.toml", "-o", blocker / "s"])
    assert blocker.read_text() == "x"


@FEW
@given(data=st.data())
def test_evaluate_truth_block_with_a_value_replaced(good, data):
    """The truth block is free-form for process, but evaluate --truth reads it: any value
    replaced gives a clean error (or a valid comparison)."""
    with scratch() as d:
        ds = _copy("lambertian_disk_A", d)
        doc = json.loads((ds / "dataset.json").read_text())
        paths = [p for p in _paths(doc["truth"]["planes"][1]) if p]
        path = data.draw(st.sampled_from(paths))
        node = doc["truth"]["planes"][1]
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = data.draw(_JSON_VALUES)
        (ds / "dataset.json").write_text(json.dumps(doc))
        ok_or_fails_cleanly(["evaluate", good["model"], "-z", "0.105", "--truth", ds, "-o", d / "e.exr"],
                            absent=[d / "e.exr"])


def test_render_with_a_broken_truth_dataset_writes_nothing(good, tmp_path):
    ds = _copy("lambertian_disk_A", tmp_path)
    (ds / "config.toml").write_text("x")
    fails_cleanly(["render", good["model"], "--scene", SCENE, "--spp", "1", "--max-depth", "1",
                   "--truth", ds, "-o", tmp_path / "r.exr"], absent=[tmp_path / "r.exr", tmp_path / "r.png"])
