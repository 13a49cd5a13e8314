"""Numbers a float32 renderer or simulation cannot carry, sizes the machine cannot hold and
Ctrl-C: each is one line on stderr naming the file, key and value (exit 2; 130 for an
interrupt), found before any work, and nothing is written."""
from __future__ import annotations

import copy
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from nearfield import io
from nearfield.app.cli import main
from nearfield.modelfile import ATTRIBUTE, save_model

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from conftest import random_model  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs"
SCENES = CONFIGS / "scenes"
DATASETS = ROOT / "datasets_synthetic"
NEARFIELD = Path(sys.executable).with_name("nearfield")


def _lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.strip()]


def _one_error(run, *needles, code=2):
    """exit ``code`` (2: bad input; 1: a failure while running, e.g. a NaN image) and a
    single ``error:`` line on stderr holding every needle."""
    lines = _lines(run.stderr)
    assert run.exit_code == code, run.output
    assert len(lines) == 1 and lines[0].startswith("error: "), run.output
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


# --------------------------------------------------------------------------------------
# model files with header values a float32 kernel cannot represent
# --------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def good_model(tmp_path_factory):
    d = tmp_path_factory.mktemp("models")
    m = random_model("B", channels=("R", "G", "B"), dtype=np.float32)
    path = save_model(m, d / "good.exr")
    return path


def _edited(src: Path, dst: Path, edit, pixels=None) -> Path:
    """``src`` re-saved as ``dst`` with its header changed by ``edit(header)``."""
    px = io.read_image(src) if pixels is None else pixels
    head = json.loads(io.read_image_metadata(src)[ATTRIBUTE])
    head = copy.deepcopy(head)
    edit(head)
    io.write_image(dst, px, attributes={ATTRIBUTE: json.dumps(head)}, channel_names=head["channels"])
    return dst


def _geometry(path, value):
    def edit(h):
        node = h["geometry"]
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = value
    return edit


def _origins(h):
    o = np.array(h["geometry"]["pixels"]["origins"])
    h["geometry"]["pixels"]["origins"] = np.full_like(o, 1e300).tolist()


def _half_scale(h):
    h["storage"], h["storage_scale"] = "half", 5e-324


BAD_HEADERS = {
    "d_big": (_geometry(["d"], 1e300), "geometry.d = 1e+300"),
    "d_tiny": (_geometry(["d"], 1e-300), "geometry.d = 1e-300"),
    "h_big": (_geometry(["grid", "h_u"], 1e300), "geometry.grid.h_u = 1e+300"),
    "h_subnormal": (_geometry(["grid", "h_u"], 5e-324), "geometry.grid.h_u"),
    "origins_big": (_origins, "geometry.pixels.origins = 1e+300"),
    "half_scale_subnormal": (_half_scale, "storage_scale"),
}


@pytest.fixture(scope="module")
def bad_models(good_model, tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    out = {}
    for name, (edit, _) in BAD_HEADERS.items():
        px = io.read_image(good_model)
        if name == "half_scale_subnormal":
            px = px.astype(np.float16)
        out[name] = _edited(good_model, d / f"{name}.exr", edit, px)
    big = np.full_like(io.read_image(good_model), 3.4e38)
    out["coefficients_big"] = _edited(good_model, d / "coefficients_big.exr", lambda h: None, big)
    return out


@pytest.fixture(scope="module")
def small_scene(tmp_path_factory):
    p = tmp_path_factory.mktemp("scene") / "small.toml"
    p.write_text(f'extends = "{(SCENES / "room.toml").as_posix()}"\n[camera]\nwidth = 8\nheight = 6\n')
    return p


@pytest.mark.parametrize("name", [*BAD_HEADERS, "coefficients_big"])
def test_model_out_of_float32_range_is_refused_at_load(bad_models, name):
    from nearfield.errors import FormatError
    from nearfield.modelfile import load_model
    with pytest.raises(FormatError) as e:
        load_model(bad_models[name])
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(str(bad_models[name]))
    want = BAD_HEADERS[name][1] if name in BAD_HEADERS else "coefficients"
    assert want in msg


@pytest.mark.parametrize("name", ["d_big", "h_big", "origins_big", "coefficients_big"])
def test_render_mitsuba_refuses_out_of_range_models(bad_models, small_scene, tmp_path, name):
    out = tmp_path / "img.exr"
    run = CliRunner().invoke(main, ["render", str(bad_models[name]), "--scene", str(small_scene),
                                    "--spp", "1", "-o", str(out)])
    _one_error(run, bad_models[name].name)
    assert not out.exists() and not out.with_suffix(".png").exists()


def test_good_model_still_loads_and_info_names_bad_keys(good_model, bad_models):
    ok = CliRunner().invoke(main, ["info", str(good_model)])
    assert ok.exit_code == 0, ok.output
    line = _one_error(CliRunner().invoke(main, ["info", str(bad_models["d_big"])]), "geometry.d = 1e+300",
                      "float32")
    assert "1e-09 m ≤ d ≤ 1e+06 m" in line


def test_in_memory_model_products_are_bounded():
    """Coefficients each fine in float32 whose products with the geometry overflow:
    peak radiance max|L|·R⁴/d² and the flux-like Σ|E|·h²·A."""
    from nearfield.errors import ConfigError
    from nearfield.model import RENDER_MAX, check_float32_model
    m = random_model("A", channels=("Y",))
    check_float32_model(m)
    from dataclasses import replace
    peak = replace(m, coefficients=m.coefficients * 0 + 1e36)
    with pytest.raises(ConfigError, match="radiance up to"):
        check_float32_model(peak)
    # shift-invariant (no 1/G): every |L| = RENDER_MAX/2, but Σ|E|·h²A ≈ Σ|L|·h²A/d² is not
    from nearfield.geometry import Grid, PixelMapping, TwoPlaneGeometry
    from nearfield.model import LightFieldModel
    grid = Grid.centred(2, 2, 1.0)
    geo = TwoPlaneGeometry(0.0, 0.5, grid, PixelMapping.fixed(grid, 2, 2, 1.0))
    flux = LightFieldModel(geo, "bell", np.full((2, 2, 2, 2, 1), RENDER_MAX / 2), "shift_invariant", ("Y",))
    with pytest.raises(ConfigError, match=r"Σ\|E\|"):
        check_float32_model(flux)
    check_float32_model(replace(flux, coefficients=flux.coefficients / 1e3))


# --------------------------------------------------------------------------------------
# configs: types and ranges, all found by load_config (so --explain too), nothing written
# --------------------------------------------------------------------------------------

DISK_A = CONFIGS / "lambertian_disk_A.ci.toml"
DISK_B_RESOLVED = DATASETS / "lambertian_disk_B" / "config.toml"     # fx/fy, not fov
FLASH_A = CONFIGS / "flashlight_A.ci.toml"

BAD_SETS = [
    (DISK_A, ['simulation.truth_spp="abc"'], "simulation.truth_spp"),
    (DISK_A, ["simulation.truth_spp=nan"], "simulation.truth_spp"),
    (DISK_A, ["simulation.truth_spp=inf"], "simulation.truth_spp"),
    (DISK_A, ["simulation.truth_spp=[1, 2]"], "simulation.truth_spp"),
    (DISK_A, ['source.radiance=["a", "b"]'], "source.radiance"),
    (DISK_A, ["source.radius=5e-324"], "source.radius"),
    (FLASH_A, ["source.opening_radius=1e308"], "source.opening_radius = 1e+308"),
    (DISK_A, ["sensor.exposure=1e308"], "sensor.exposure = 1e+308"),
    (DISK_A, ["sensor.n_s=50000", "sensor.n_t=50000", "sensor.pitch=1e-5"], "sensor.n_s × sensor.n_t"),
    (DISK_A, ["evaluation.cells=1000000"], "evaluation.cells = 1000000"),
    (DISK_B_RESOLVED, ["camera.fx=5e-324"], "camera.fx"),
    (DISK_B_RESOLVED, ["screen.half_size=[-0.3, -0.3]"], "screen.half_size"),
    (DISK_B_RESOLVED, ["camera.exposures=[1e308]"], "camera.exposures"),
]


@pytest.mark.parametrize("config, sets, key", BAD_SETS, ids=[" ".join(s) for _, s, _ in BAD_SETS])
def test_bad_config_values_are_one_line_under_explain(config, sets, key, tmp_path):
    from nearfield.acquire.config import load_config
    from nearfield.errors import ConfigError
    with pytest.raises(ConfigError) as e:
        load_config(config, sets)
    assert "\n" not in str(e.value) and key in str(e.value)
    out = tmp_path / "ds"
    args = ["simulate-acquire", str(config), "-o", str(out)]
    for s in sets:
        args += ["--set", s]
    _one_error(CliRunner().invoke(main, args + ["--explain"]), key, str(config))
    _one_error(CliRunner().invoke(main, args), key)
    assert not out.exists()


def test_good_configs_still_load():
    from nearfield.acquire.config import load_config
    for c in (DISK_A, DISK_B_RESOLVED, FLASH_A, CONFIGS / "slide_projector_B.ci.toml",
              CONFIGS / "goniometric_A.ci.toml", CONFIGS / "led_cluster_B.ci.toml"):
        load_config(c)


# --------------------------------------------------------------------------------------
# rendered images are finite before they are written; Mitsuba's wrapped plugin errors
# --------------------------------------------------------------------------------------

def test_write_render_refuses_non_finite_images(tmp_path):
    from nearfield.errors import NumericalError
    from nearfield.render.mitsuba_render import write_render
    img = np.zeros((3, 4, 3))
    img[1, 2, 0] = np.nan
    out = tmp_path / "x.exr"
    with pytest.raises(NumericalError, match="x.exr"):
        write_render(img, out)
    img[1, 2, 0] = 1e39                  # finite in float64, Inf in the float32 EXR
    with pytest.raises(NumericalError):
        write_render(img, out)
    assert not out.exists() and not out.with_suffix(".png").exists()


def test_cli_render_nan_image_is_one_line_and_writes_nothing(good_model, small_scene, tmp_path, monkeypatch):
    import nearfield.render.mitsuba_render as R
    monkeypatch.setattr(R, "render_model", lambda *a, **k: np.full((6, 8, 3), np.nan))
    out = tmp_path / "img.exr"
    run = CliRunner().invoke(main, ["render", str(good_model), "--scene", str(small_scene), "-o", str(out)])
    _one_error(run, "img.exr", "NaN", code=1)
    assert not out.exists() and not out.with_suffix(".png").exists()


def test_plugin_errors_reach_the_user_unwrapped(mi, bad_models, tmp_path):
    """A NearfieldError raised in the emitter's constructor inside mi.load_dict is re-raised
    as itself by load_scene_dict; the CLI maps Mitsuba's wrapped text too."""
    from nearfield.errors import FormatError
    from nearfield.mitsuba_emitter import load_scene_dict
    from nearfield.render.emitter import register
    register(mi)
    d = {"type": "scene", "lamp": {"type": "rectangle", "emitter": {
        "type": "nearfield_lightfield", "model": str(bad_models["d_big"])}}}
    with pytest.raises(FormatError, match="geometry.d = 1e"):
        load_scene_dict(mi, d)
    with pytest.raises(RuntimeError) as e:
        mi.load_dict(d)
    from nearfield.app.cli import _wrapped_library_error
    assert _wrapped_library_error(e.value).startswith(str(bad_models["d_big"]))


def test_a_refused_plugin_leaves_no_emitter_behind(mi, bad_models, good_model):
    """The half-built emitter of a constructor that raised must not outlive the error: Dr.Jit
    traces every registered emitter in a symbolic call, so a stale one (its attributes never
    set) made every later render of the process fail."""
    from nearfield.errors import FormatError
    from nearfield.mitsuba_emitter import load_scene_dict
    from nearfield.render.emitter import register
    register(mi)
    bad = {"type": "scene", "lamp": {"type": "rectangle", "emitter": {
        "type": "nearfield_lightfield", "model": str(bad_models["d_big"])}}}
    with pytest.raises(FormatError) as kept:        # the error is still held below
        load_scene_dict(mi, bad)
    scene = load_scene_dict(mi, {
        "type": "scene", "integrator": {"type": "path", "max_depth": 2},
        "sensor": {"type": "perspective", "fov": 60, "to_world": mi.ScalarTransform4f().look_at(
            origin=[0, 0, 2], target=[0, 0, 0], up=[0, 1, 0]),
            "film": {"type": "hdrfilm", "width": 8, "height": 8}},
        "lamp": {"type": "rectangle", "emitter": {"type": "nearfield_lightfield", "model": str(good_model)}},
        "floor": {"type": "rectangle", "to_world": mi.ScalarTransform4f().translate([0, 0, -0.5])}})
    img = np.asarray(mi.render(scene, spp=4))
    assert kept.value is not None and np.all(np.isfinite(img))


def test_cli_maps_a_wrapped_plugin_error(good_model, small_scene, tmp_path, monkeypatch):
    import nearfield.render.mitsuba_render as R

    def wrapped(*a, **k):
        raise RuntimeError('[parser.cpp:1718] At dictionary node "x.emitter": failed to instantiate '
                           'plugin: Traceback (most recent call last):\n  File "e.py", line 1, in f\n'
                           "FormatError: m.exr: geometry.d = 1e+300: outside the range")
    monkeypatch.setattr(R, "render_model", wrapped)
    run = CliRunner().invoke(main, ["render", str(good_model), "--scene", str(small_scene),
                                    "-o", str(tmp_path / "i.exr")])
    assert _one_error(run) == "error: m.exr: geometry.d = 1e+300: outside the range"


# --------------------------------------------------------------------------------------
# sizes: memory estimated (and GL limits queried) before allocating
# --------------------------------------------------------------------------------------

def test_evaluate_resolution_and_extent_are_bounded(good_model, tmp_path):
    out = tmp_path / "e.exr"
    base = ["evaluate", str(good_model), "-o", str(out)]
    _one_error(CliRunner().invoke(main, base + ["-z", "1", "--resolution", "100000"]),
               "--resolution 100000", "memory")
    _one_error(CliRunner().invoke(main, base + ["-z", "1.7e308"]), "--distance")
    _one_error(CliRunner().invoke(main, base + ["-z", "1", "--size", "1.7e308"]), "--size")
    assert not out.exists()


@pytest.fixture(scope="module")
def huge_scene(tmp_path_factory):
    p = tmp_path_factory.mktemp("scene") / "huge.toml"
    p.write_text(f'extends = "{(SCENES / "room.toml").as_posix()}"\n[camera]\nwidth = 60000\nheight = 60000\n')
    return p


def test_render_mitsuba_huge_camera_is_refused_before_rendering(good_model, huge_scene, tmp_path):
    out = tmp_path / "h.exr"
    run = CliRunner().invoke(main, ["render", str(good_model), "--scene", str(huge_scene), "-o", str(out)])
    _one_error(run, "huge.toml", "60000 × 60000", "memory")
    assert not out.exists()


def test_gl_huge_sizes_name_the_gl_limit(gl_context, good_model, huge_scene, tmp_path):
    from nearfield.render.gl.context import gl_size_limit
    limit = gl_size_limit(gl_context)
    assert limit >= 1024
    out = tmp_path / "g.exr"
    run = CliRunner().invoke(main, ["render", str(good_model), "--scene", str(huge_scene), "--backend", "gl",
                                    "-o", str(out)])
    _one_error(run, "60000×60000", f"limit of {limit}")
    run = CliRunner().invoke(main, ["view", str(good_model), "--headless", "--frames", "1",
                                    "--window-size", "60000", "60000"])
    _one_error(run, "--window-size", "60000×60000", f"limit of {limit}")
    assert not out.exists()


@pytest.mark.gl
def test_view_screenshot_of_a_nan_frame_writes_nothing(good_model, tmp_path, monkeypatch):
    from nearfield.render.gl.renderer import GLRenderer
    monkeypatch.setattr(GLRenderer, "image", lambda self: np.full((6, 8, 3), np.nan))
    shot = tmp_path / "s.png"
    run = CliRunner().invoke(main, ["view", str(good_model), "--headless", "--frames", "1", "--window-size",
                                    "8", "6", "--exposure", "0", "--screenshot", str(shot)])
    _one_error(run, "s.exr", "NaN", code=1)
    assert not shot.exists() and not shot.with_suffix(".exr").exists()


@pytest.mark.gl
def test_gl_render_refuses_out_of_range_models(bad_models, small_scene, tmp_path):
    out = tmp_path / "g.exr"
    for name in ("h_big", "origins_big", "coefficients_big"):
        run = CliRunner().invoke(main, ["render", str(bad_models[name]), "--scene", str(small_scene),
                                        "--backend", "gl", "-o", str(out)])
        _one_error(run, bad_models[name].name)
        run = CliRunner().invoke(main, ["view", str(bad_models[name]), "--headless", "--frames", "1"])
        _one_error(run, bad_models[name].name)
    assert not out.exists()


# --------------------------------------------------------------------------------------
# CLI: Ctrl-C and numpy warnings on the error path
# --------------------------------------------------------------------------------------

def test_numpy_warnings_do_not_break_the_one_line_error(monkeypatch, tmp_path):
    import nearfield.acquire.config as C
    from nearfield.errors import ConfigError
    real = C.load_config

    def overflowing(*a, **k):
        np.float32(3e38) * np.float32(10)             # RuntimeWarning: overflow
        np.log(np.zeros(1))                           # RuntimeWarning: divide by zero
        raise ConfigError("cfg.toml: sensor.exposure = 1e+308 s: beyond float32")
    monkeypatch.setattr(C, "load_config", overflowing)
    run = CliRunner().invoke(main, ["simulate-acquire", str(DISK_A), "--explain"])
    assert _one_error(run) == "error: cfg.toml: sensor.exposure = 1e+308 s: beyond float32"
    # a successful command still shows its warnings
    monkeypatch.setattr(C, "load_config", lambda *a, **k: (np.float32(3e38) * np.float32(10), real(*a, **k))[1])
    ok = CliRunner().invoke(main, ["simulate-acquire", str(DISK_A), "--explain"])
    assert ok.exit_code == 0 and "RuntimeWarning" in ok.output


def test_interrupt_inside_a_native_import_is_130(monkeypatch, tmp_path):
    """Ctrl-C while Mitsuba's variant loads reaches us as SystemError/ImportError/BackendError
    with the KeyboardInterrupt as cause: still 'interrupted', exit 130."""
    import nearfield.acquire.config as C
    from nearfield.errors import BackendError

    def interrupted(*a, **k):
        try:
            try:
                raise KeyboardInterrupt
            except KeyboardInterrupt as ki:
                raise SystemError("<built-in function __import__> returned a result with an exception set") from ki
        except SystemError as se:
            raise BackendError("cannot set Mitsuba variant 'llvm_ad_rgb': <built-in …>") from se
    monkeypatch.setattr(C, "load_config", interrupted)
    run = CliRunner().invoke(main, ["simulate-acquire", str(DISK_A), "--explain"])
    assert run.exit_code == 130 and _lines(run.stderr) == ["error: interrupted"]
    monkeypatch.setattr(C, "load_config", lambda *a, **k: (_ for _ in ()).throw(KeyboardInterrupt()))
    run = CliRunner().invoke(main, ["simulate-acquire", str(DISK_A), "--explain"])
    assert run.exit_code == 130 and _lines(run.stderr) == ["error: interrupted"]


@pytest.mark.parametrize("delay", [0.5, 0.8, 1.2, 2.0, 3.5])
def test_ctrl_c_is_one_line_and_exit_130(delay, tmp_path):
    """SIGINT to a real simulate-acquire at start-up (imports), while Mitsuba sets its
    variant and while it simulates: 'error: interrupted', exit 130, nothing else. 1024 spp
    keep it simulating past the last delay (the preset's 64 finish in ≈ 3.5 s here)."""
    out = tmp_path / "ds"
    p = subprocess.Popen([str(NEARFIELD), "simulate-acquire", str(DISK_A), "-o", str(out),
                          "--set", "simulation.spp=1024"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env={**os.environ, "TQDM_DISABLE": "1"})
    time.sleep(delay)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert _lines(err) == ["error: interrupted"], err
