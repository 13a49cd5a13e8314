"""Shared fixtures: small light-field models with signed coefficients (setups A and B), and
a model that ``process`` made from the committed lambertian_disk_A dataset."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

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
