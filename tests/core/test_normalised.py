"""The normalised model kind: Ḡ against a direct quadrature, conversions, the model file,
``process --model-kind`` and its ``--shift-invariant`` alias (DESIGN §5; the exactness for
constant radiance through the split filters is in test_projection.py)."""
from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from nearfield.app.cli import main
from nearfield.errors import ConfigError
from nearfield.modelfile import load_model, save_model
from nearfield.normalisation import DualSpec, unit_measurements

from conftest import gauss_nodes, random_model, small_geometry

DISK = Path(__file__).resolve().parents[2] / "datasets_synthetic" / "lambertian_disk_A"


def _direct_unit_measurements(geo, spec):
    """Ḡ by a 4D tensor Gauss rule: order 6 on each half-cell of the dual's grid-unit
    support in (u, v), order 10 on each cell in (s, t) (cells up to 0.5 d wide), G
    evaluated pointwise."""
    g, px = geo.grid, geo.pixels
    du, dv = spec.duals("bell", g.n_u, g.n_v)
    out = np.empty((g.n_u, g.n_v, px.n_t, px.n_s))
    for i in range(g.n_u):
        for j in range(g.n_v):
            a, b = du.extent(i)
            un, uw = gauss_nodes(np.linspace(a, b, int(round(2 * (b - a))) + 1), 6)
            uf = du.value(un, i if du.kind == "finite_grid" else 0) * uw
            a, b = dv.extent(j)
            vn, vw = gauss_nodes(np.linspace(a, b, int(round(2 * (b - a))) + 1), 6)
            vf = dv.value(vn, j if dv.kind == "finite_grid" else 0) * vw
            cu, cv = g.centre(i, j)
            U, V = cu + g.h_u * un, cv + g.h_v * vn
            es, et = px.edges_s(i, j), px.edges_t(i, j)
            sn, sw = gauss_nodes(es, 10)
            tn, tw = gauss_nodes(et, 10)
            R2 = (geo.d ** 2 + (sn[None, None, None, :] - U[:, None, None, None]) ** 2
                  + (tn[None, None, :, None] - V[None, :, None, None]) ** 2)
            val = np.einsum("u,v,uvts,t,s->ts", uf, vf, geo.d ** 2 / R2 ** 2, tw, sw)
            out[i, j] = val.reshape(px.n_t, 10, px.n_s, 10).sum(axis=(1, 3)) / px.cell_area
    return out


@pytest.mark.parametrize("setup, kind", [("A", "shift_invariant"), ("B", "finite_grid")])
def test_unit_measurements_match_a_direct_quadrature(setup, kind):
    geo = small_geometry(setup)
    spec = DualSpec(kind, 1e-3)
    got = unit_measurements(geo, "bell", spec)
    ref = _direct_unit_measurements(geo, spec)
    # both rules converge geometrically (G analytic within d = 2h of the real axis; order 6
    # on pieces ≤ h/2 ~(h/8d)^12 ≈ 4e-15, order 10 on cells ≤ d/2 ~(1/8)^20): 1e-12 leaves
    # room for the summation order
    assert np.max(np.abs(got / ref - 1.0)) < 1e-12
    assert np.all(got > 0)


def test_conversions_keep_the_measurements_and_the_flux():
    m = replace(random_model("A", seed=4), dual=DualSpec("shift_invariant", 1e-4))
    n = m.to_normalised()
    assert n.kind == "normalised" and n.dual == m.dual
    np.testing.assert_allclose(n.measurements(), m.measurements(), rtol=1e-14, atol=0)
    np.testing.assert_allclose(n.flux(), m.flux(), rtol=1e-13)
    np.testing.assert_allclose(n.to_shift_invariant().coefficients, m.to_shift_invariant().coefficients,
                               rtol=1e-13)
    np.testing.assert_allclose(n.to_kind("exact").coefficients, m.coefficients, rtol=1e-13)
    # renderers and samplers get the same reconstruction under the shift-invariant form
    r = n.rendering_model()
    assert r.kind == "shift_invariant" and r.coefficients is n.coefficients
    pts = np.array([[0.001, 0.002, 0.05], [-0.01, 0.004, 0.3]])
    np.testing.assert_array_equal(r.irradiance(pts, [0.0, 0.0, -1.0]), n.irradiance(pts, [0.0, 0.0, -1.0]))
    # Ḡ differs from G at the centres: the normalised coefficients are not the shift-invariant ones
    assert np.max(np.abs(n.coefficients / m.to_shift_invariant().coefficients - 1.0)) > 1e-3


def test_normalised_needs_its_dual():
    m = random_model("B", seed=1)
    with pytest.raises(ConfigError, match="needs its dual"):
        replace(m, kind="normalised")
    with pytest.raises(ConfigError, match="does not record its dual"):
        m.to_normalised()


def test_model_file_round_trip(tmp_path):
    m = replace(random_model("A", seed=2, channels=("R", "G", "B"), dtype=np.float32),
                dual=DualSpec("finite_grid", 1e-4))
    n = m.to_normalised()
    save_model(n, tmp_path / "n.exr", layout="layers")
    back = load_model(tmp_path / "n.exr")
    assert back.kind == "normalised" and back.dual == n.dual
    np.testing.assert_array_equal(back.coefficients, n.coefficients)
    np.testing.assert_allclose(back.unit_measurements, n.unit_measurements, rtol=0, atol=0)
    # files of the other kinds carry no dual block: read as before, the dual taken from the
    # metadata that process writes (dual_kind, tolerance) where it is there
    save_model(replace(m, dual=None, metadata={"dual_kind": "shift_invariant", "tolerance": 1e-3}),
               tmp_path / "e.exr")
    e = load_model(tmp_path / "e.exr")
    assert e.kind == "exact" and e.dual == DualSpec("shift_invariant", 1e-3)
    save_model(replace(m, dual=None), tmp_path / "bare.exr")
    assert load_model(tmp_path / "bare.exr").dual is None


def _run(*args):
    r = CliRunner().invoke(main, [str(a) for a in args])
    return r.exit_code, r.output


@pytest.fixture(scope="module")
def disk(tmp_path_factory):
    ds = tmp_path_factory.mktemp("disk") / "ds"
    shutil.copytree(DISK, ds)
    return ds


@pytest.mark.parametrize("args, kind", [(["--model-kind", "normalised"], "normalised"),
                                        (["--shift-invariant"], "shift_invariant")])
def test_process_model_kind(disk, tmp_path, args, kind):
    out = tmp_path / "m.exr"
    code, text = _run("process", disk, "-o", out, *args)
    assert code == 0, text
    assert load_model(out).kind == kind and f"({kind})" in text


def test_process_model_kind_refusals(disk, tmp_path):
    code, text = _run("process", disk, "-o", tmp_path / "m.exr", "--shift-invariant", "--model-kind", "normalised")
    assert code == 2 and "--shift-invariant (an alias of --model-kind shift_invariant) conflicts with " \
                         "--model-kind normalised" in text, text
    assert not (tmp_path / "m.exr").exists()
    code, text = _run("process", disk, "-o", tmp_path / "m.exr", "--model-kind", "approximate")
    assert code == 2 and "approximate" in text and "normalised" in text, text


def test_evaluate_converts_to_a_kind(disk, tmp_path):
    out = tmp_path / "e.exr"
    assert _run("process", disk, "-o", out)[0] == 0
    errs = {}
    for kind in ("exact", "normalised"):
        code, text = _run("evaluate", out, "-z", "0.105", "--truth", disk, "--model-kind", kind,
                          "-o", tmp_path / f"{kind}.exr")
        assert code == 0 and f"model kind        {kind}" in text, text
        errs[kind] = float(text.rsplit("relative L2 error", 1)[1].strip().rstrip("%"))
    assert errs["exact"] != errs["normalised"]
