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
from nearfield.cli import main
from nearfield.modelfile import ATTRIBUTE, save_model

sys.path.insert(0, str(Path(__file__).parent))
from conftest import random_model  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
SCENES = CONFIGS / "scenes"
DATASETS = ROOT / "datasets_synthetic"
NEARFIELD = Path(sys.executable).with_name("nearfield")


def _lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.strip()]


def _one_error(run, *needles):
    """exit 2 and a single ``error:`` line holding every needle."""
    lines = _lines(run.output)
    assert run.exit_code == 2, run.output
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
