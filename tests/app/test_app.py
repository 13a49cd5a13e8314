"""The orchestration layer's own rules: one registry of render back ends, a missing optional
stack as one line naming its extra, the presets as package data (a wheel carries them)."""
from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from nearfield.app.cli import main
from nearfield.app.presets import default_scene, presets_dir
from nearfield.errors import ConfigError
from nearfield.modelfile import save_model
from nearfield.render.backends import (GLBackend, MitsubaBackend, RenderOptions, backend_names,
                                       create_backend)

from conftest import random_model

ROOT = Path(__file__).resolve().parents[2]


def test_the_registry_names_every_back_end_and_refuses_others():
    assert backend_names() == ("mitsuba", "gl")
    assert isinstance(create_backend("mitsuba"), MitsubaBackend)
    gl = create_backend("gl", frames=3, warmup=0)
    assert isinstance(gl, GLBackend) and (gl.frames, gl.warmup) == (3, 0)
    with pytest.raises(ConfigError) as info:
        create_backend("vulkan")
    assert str(info.value) == "render back end 'vulkan': unknown; known: mitsuba, gl"
    assert RenderOptions().spp == 16 and RenderOptions(gl=(("lookup", "centre"),)).gl


@pytest.mark.parametrize("module, backend, extra", [("mitsuba", "mitsuba", "sim"), ("moderngl", "gl", "view")])
def test_a_missing_extra_is_one_line_naming_it(tmp_path, monkeypatch, module, backend, extra):
    model = save_model(random_model("A", channels=("R", "G", "B"), dtype=np.float32), tmp_path / "m.exr")
    monkeypatch.setitem(sys.modules, module, None)       # `import module` fails as if absent
    r = CliRunner().invoke(main, ["render", str(model), "--scene", str(default_scene()), "--backend", backend,
                                  "-o", str(tmp_path / "x.exr")])
    assert r.exit_code == 1, r.output          # the installation lacks a stack: not the user's input
    assert r.stderr == (f"error: nearfield render needs the '{extra}' extra "
                        f"(pip install 'nearfield[{extra}]'): No module named '{module}'\n")
    assert not (tmp_path / "x.exr").exists()


def test_gl_is_unavailable_without_moderngl(monkeypatch):
    import importlib.util
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "moderngl" else real(name, *a))
    assert "No module named 'moderngl'" in GLBackend().available()


def test_the_presets_are_found():
    assert (presets_dir() / "scenes" / "room.toml").is_file()
    assert (presets_dir() / "studies" / "ci.toml").is_file()


def test_a_wheel_carries_the_presets(tmp_path):
    """``pip wheel`` of a copy of the sources (the checkout stays clean): the presets travel as
    package data ``nearfield/configs/…``, beside the orchestration layer."""
    src = tmp_path / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for d in ("nearfield", "acquire", "process", "render", "app", "configs"):
        shutil.copytree(ROOT / d, src / d, ignore=ignore)
    for f in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / f, src / f)
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "-q", "-w", str(tmp_path / "w")],
                       capture_output=True, text=True, timeout=300)
    if r.returncode != 0:
        pytest.skip(f"pip wheel cannot build here (no network or build backend): {r.stderr.strip()[-200:]}")
    names = zipfile.ZipFile(next((tmp_path / "w").glob("nearfield-*.whl"))).namelist()
    for want in ("nearfield/configs/scenes/room.toml", "nearfield/configs/studies/ci.toml",
                 "nearfield/configs/scenes/meshes/torus.obj", "nearfield/app/cli.py",
                 "nearfield/app/study/runner.py", "nearfield/render/backends.py",
                 "nearfield/render/gl/shaders/lighting_fs.glsl"):
        assert want in names, want
    meta = next(n for n in names if n.endswith("METADATA"))
    text = zipfile.ZipFile(next((tmp_path / "w").glob("nearfield-*.whl"))).read(meta).decode()
    assert "Requires-Dist: mitsuba==3.9.1; extra == \"sim\"" in text
    assert "Requires-Dist: moderngl==5.13.0; extra == \"view\"" in text
    base = [ln for ln in text.splitlines() if ln.startswith("Requires-Dist:") and "extra ==" not in ln]
    assert not any(k in ln for ln in base for k in ("mitsuba", "drjit", "moderngl", "glfw", "imgui"))
