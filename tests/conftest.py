"""Shared fixtures: small light-field models with signed coefficients (setups A and B), a
model that ``process`` made from the committed lambertian_disk_A dataset, the Mitsuba
module in each variant the tests run in (``mi``), and a headless OpenGL context
(``gl_context``) with the ``gl`` marker that skips where none can be made."""
from __future__ import annotations

import shutil
import sys
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from nearfield import backend
from nearfield.errors import BackendError
from nearfield.geometry import Grid, PixelMapping, TwoPlaneGeometry
from nearfield.model import LightFieldModel

H = 0.01       # grid spacing on S [m]
D = 0.02       # S → M distance [m]


def small_geometry(setup: str, n_u=3, n_v=2, n_s=4, n_t=3) -> TwoPlaneGeometry:
    """Grid and cells chosen so that cell edges are not commensurate with h
    (setup A cells of neighbouring images overlap partially)."""
    grid = Grid.centred(n_u, n_v, H)
    if setup == "A":
        px = PixelMapping.moving(grid, n_s, n_t, 0.0061, 0.0057, offset=(0.0013, -0.0009))
    else:
        px = PixelMapping.fixed(grid, n_s, n_t, 0.0093, 0.0101, centre=(0.0011, -0.0007))
    return TwoPlaneGeometry(0.0, D, grid, px)


def random_model(setup: str, seed: int = 0, kind: str = "exact", channels=("Y",),
                 basis="bell", dtype=np.float64, **kw) -> LightFieldModel:
    geo = small_geometry(setup, **kw)
    g, p = geo.grid, geo.pixels
    rng = np.random.default_rng(seed)
    c = rng.normal(size=(g.n_u, g.n_v, p.n_t, p.n_s, len(channels))) + 0.3
    return LightFieldModel(geo, basis, c.astype(dtype), kind, tuple(channels))


@pytest.fixture(params=["A", "B"])
def setup(request):
    return request.param


def gauss_nodes(breaks: np.ndarray, order: int):
    """Composite Gauss–Legendre nodes/weights on consecutive breakpoints."""
    x, w = np.polynomial.legendre.leggauss(order)
    breaks = np.unique(breaks)
    a, b = breaks[:-1, None], breaks[1:, None]
    nodes = 0.5 * (b - a) * x[None, :] + 0.5 * (a + b)
    weights = 0.5 * (b - a) * w[None, :]
    return nodes.ravel(), weights.ravel()


COMMITTED = Path(__file__).resolve().parents[1] / "datasets_synthetic"


class _Good(dict):
    def __repr__(self):          # hypothesis prints fixtures of failing examples: keep it short
        return f"good({self['model']})"


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """A copy of the committed lambertian_disk_A (``dataset``), the model ``process`` made
    from it (``model``) and that model's bytes (``bytes``). Tests copy before they damage."""
    from nearfield.app.cli import main
    base = tmp_path_factory.mktemp("good")
    ds = base / "ds"
    shutil.copytree(COMMITTED / "lambertian_disk_A", ds)
    r = CliRunner().invoke(main, ["process", str(ds), "-o", str(base / "model.exr")])
    assert r.exit_code == 0, r.output
    return _Good(dataset=ds, model=base / "model.exr", bytes=(base / "model.exr").read_bytes())


# -- Mitsuba variants -----------------------------------------------------------------------

#: The Mitsuba variants the product runs in, so the ones the tests exercise: the JIT RGB
#: variants (the sources' kernels, the direct estimator, the flashlight tracer and the
#: light-field emitter work on Dr.Jit arrays; scalar variants are refused, spectral ones are
#: not simulated). Those this machine cannot run are skipped, as in Mitsuba's own test suite.
MITSUBA_VARIANTS = ("llvm_ad_rgb", "cuda_ad_rgb")


@lru_cache(maxsize=None)
def _variant_problem(name: str) -> str | None:
    """Why the Mitsuba variant ``name`` cannot run here (no CUDA device or driver, no
    libLLVM >= 16: :func:`nearfield.backend.select_variant`'s one-line reason), or None."""
    try:
        backend.select_variant(name)
    except BackendError as e:
        return str(e)
    return None


@pytest.fixture(scope="module", params=MITSUBA_VARIANTS)
def mi(request):
    """The mitsuba module with the variant ``request.param`` set (through
    :func:`nearfield.backend.import_mitsuba`, which also registers the stages' plugins);
    :func:`pytest_runtest_setup` skips the variants this machine cannot run. Module scope:
    a module's tests run in one variant, then the next; afterwards the variant in effect
    before (or the automatic choice) is set again, so tests that only call the library
    keep their usual variant."""
    previous = sys.modules["mitsuba"].variant()   # imported by _variant_problem's check
    yield backend.import_mitsuba(request.param)
    backend.import_mitsuba(previous or backend.select_variant())


# -- OpenGL ---------------------------------------------------------------------------------

#: OpenGL version the GPU renderer and the viewer need (render/gl/context.py, GL 4.5)
GL_REQUIRE = 450


@lru_cache(maxsize=None)
def _gl_problem(require: int, egl: bool) -> str | None:
    """Why no OpenGL context of version ≥ ``require`` (headless EGL when ``egl``) can be
    made here, or None when one can. One probe per session
    (:func:`nearfield.backend.gl_renderer_info`: EGL first, then the default context, in a
    worker thread with a timeout)."""
    info = backend.gl_renderer_info()
    if info is None:
        return "moderngl is not installed (the 'view' extra)"
    if info["error"] is not None:
        return info["error"]
    what = f"{info['renderer']}, OpenGL {info['version']}"
    if egl and info["backend"] != "egl":
        return f"no headless EGL context (only the {info['backend']} one: {what})"
    if info["version_code"] < require:
        return f"OpenGL {require // 100}.{require % 100 // 10} needed, {what} gives {info['version_code']}"
    return None


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    """Tests that use the ``gl_context`` fixture carry the ``gl`` marker (so ``-m "not gl"``
    deselects every test that needs OpenGL)."""
    for item in items:
        if "gl_context" in getattr(item, "fixturenames", ()) and item.get_closest_marker("gl") is None:
            item.add_marker(pytest.mark.gl)


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    """Before any fixture: skip, with the reason, a test whose ``mi`` variant this machine
    cannot run, and a ``gl`` test where no OpenGL context can be made
    (``@pytest.mark.gl(require=330, egl=False)`` relaxes what it needs; default: headless
    EGL, OpenGL 4.5). Skipped here rather than in the fixtures, the reasons fold into one
    summary line each."""
    callspec = getattr(item, "callspec", None)
    if callspec is not None and "mi" in callspec.params:
        problem = _variant_problem(callspec.params["mi"])
        if problem is not None:
            pytest.skip(problem)
    mark = item.get_closest_marker("gl")
    if mark is not None:
        problem = _gl_problem(int(mark.kwargs.get("require", GL_REQUIRE)), bool(mark.kwargs.get("egl", True)))
        if problem is not None:
            pytest.skip(f"needs OpenGL: {problem}")


@pytest.fixture(scope="module")
def gl_context():
    """A headless (EGL) moderngl context with OpenGL ≥ 4.5, one per test module (what one
    module's tests leave bound stays there); its tests carry the ``gl`` marker, so they are
    skipped before this runs where no context can be made."""
    from nearfield.render.gl.context import create_context
    ctx = create_context(headless=True, require=GL_REQUIRE)
    yield ctx
    ctx.release()


def setting(path, value, *, create: bool = False):
    """A document edit for bad-input tests: set the key at ``path`` (a sequence of keys and
    indices) to ``value``; ``create`` makes missing tables on the way."""
    def edit(doc):
        node = doc
        for k in path[:-1]:
            node = node.setdefault(k, {}) if create else node[k]
        node[path[-1]] = value
    return edit


def deleting(*path):
    """A document edit for bad-input tests: delete the key at ``path``."""
    def edit(doc):
        node = doc
        for k in path[:-1]:
            node = node[k]
        del node[path[-1]]
    return edit
