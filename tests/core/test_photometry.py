"""IES LM-63-2019 / EULUMDAT export (nearfield.photometry, app/cli_export.py)."""
from __future__ import annotations

import re

import numpy as np
import pytest
from click.testing import CliRunner

from nearfield import Grid, LightFieldModel, PixelMapping, TwoPlaneGeometry, save_model
from nearfield.acquire.ies import IESProfile, read_ies
from nearfield.app.cli_export import export_command
from nearfield.errors import ConfigError, FormatError
from nearfield.photometry import (angle_steps, candela_grid, luminous_weights, table_flux,
                                  type_c_directions, write_ies, write_ldt)

from conftest import random_model

# Lambertian disk: constant radiance L0 = 1 W m⁻² sr⁻¹ over the grid positions within a
# disk, exact model with box basis and coefficients L0·G(c_ij, centre_kl), so
# L̂ = L0·G(c, centre)/G(y, s): constant up to terms second order in the cell pitch p and
# spacing h over d. The sensor (96 cells of p = 5.3 mm, half-width 0.254 m) collects the
# rays out to atan((0.254 − 0.004)/0.04) = 81°.
D, H, N, NS, P = 0.04, 0.002, 4, 96, 0.0053
GAMMA_STEP, C_STEP = 2.5, 15.0


def lambertian_disk() -> LightFieldModel:
    grid = Grid.centred(N, N, H)
    geo = TwoPlaneGeometry(0.0, D, grid, PixelMapping.fixed(grid, NS, NS, P, P, centre=(0.0, 0.0)))
    c = grid.centres()
    disk = np.hypot(c[..., 0], c[..., 1]) <= 1.6 * H
    coeff = geo.centre_geometric_term() * disk[:, :, None, None]
    return LightFieldModel(geo, "box", coeff[..., None], "exact", ("Y",))


@pytest.fixture(scope="module")
def disk():
    model = lambertian_disk()
    return model, candela_grid(model, GAMMA_STEP, C_STEP, source="disk.exr")


def parse_ies(path):
    """Independent minimal LM-63 reader: header, keywords, the numbers after TILT=NONE."""
    lines = path.read_text(encoding="ascii").splitlines()
    assert lines[0] == "IES:LM-63-2019"
    assert all(len(ln) <= 256 for ln in lines)
    tilt = lines.index("TILT=NONE")
    keys = {ln[1:ln.index("]")] for ln in lines[1:tilt]}
    nums = [float(x) for ln in lines[tilt + 1:] for x in ln.replace(",", " ").split()]
    n_lamps, lumens, mult, n_v, n_h, ptype, units = nums[:7]
    width, length, height, ballast, gentype, watts = nums[7:13]
    n_v, n_h = int(n_v), int(n_h)
    rest = nums[13:]
    v, h = np.array(rest[:n_v]), np.array(rest[n_v:n_v + n_h])
    cd = np.array(rest[n_v + n_h:]).reshape(n_h, n_v) * mult
    assert len(rest) == n_v + n_h + n_v * n_h
    return dict(keys=keys, n_lamps=n_lamps, lumens=lumens, ptype=ptype, units=units,
                dims=(width, length, height), ballast=ballast, gentype=gentype, watts=watts,
                v=v, h=h, cd=cd)


def test_luminous_weights():
    w, text = luminous_weights(("R", "G", "B"))
    assert np.allclose(w, 683 * np.array([0.2126, 0.7152, 0.0722]))
    assert "sRGB" in text
    w, _ = luminous_weights(("B", "R", "G"))
    assert np.allclose(w, 683 * np.array([0.0722, 0.2126, 0.7152]))
    assert luminous_weights(("Y",))[0].tolist() == [683.0]
    with pytest.raises(FormatError, match="channels"):
        luminous_weights(("X", "Z"))


def test_angles_and_frame():
    g, c = angle_steps()
    assert (g.size, c.size, g[-1], c[-1]) == (73, 73, 180.0, 360.0)
    d = type_c_directions([0.0, 90.0], [0.0, 90.0])
    assert np.allclose(d[0, 0], [0, 0, 1]) and np.allclose(d[0, 1], [1, 0, 0])
    assert np.allclose(d[1, 1], [0, -1, 0])      # C = 90° along −y, as acquire/ies.py reads it
    for bad in ("0", "-5", "7", "nan", "abc", "120"):
        with pytest.raises(ConfigError, match="--gamma-step") as e:
            angle_steps(bad, 5)
        assert "\n" not in str(e.value)
    with pytest.raises(ConfigError, match="--c-step"):
        angle_steps(2.5, 7)


def test_lambertian_disk_lumens_and_cosine(disk):
    model, grid = disk
    # lumens: the table integral (exact for the bilinear interpolant) against the exact
    # model flux; the interpolant errs by ≈ Δγ²/3 = 6e-4 (trapezoid on cosγ·sinγ) plus at
    # most one γ segment at the sensor's cut-off near 81° (I ≤ cos 80°·I0 over 2.5°:
    # 2π·0.17·I0·0.044/(π·I0) ≈ 1.5 %): 2 % allowed
    lumens = 683.0 * model.flux()[0]
    assert grid.lumens == pytest.approx(lumens, rel=0.02)
    assert grid.clipped_fraction == 0.0
    # cosine law to 80°: L̂ deviates from L0 at second order, (p/d)² = 1.8 %: 3 % allowed
    sel = grid.gamma <= 80.0
    i0 = grid.candela[0, 0]
    ratio = grid.candela[:, sel] / (i0 * np.cos(np.radians(grid.gamma[sel])))[None, :]
    assert np.max(np.abs(ratio - 1.0)) < 0.03
    assert np.all(grid.candela[:, grid.gamma >= 90.0] == 0.0)
    # intensity on axis: L0·area·683 with area = 12 positions of h² (box supports)
    assert i0 == pytest.approx(683.0 * 12 * H * H, rel=0.03)


def test_ies_round_trip(disk, tmp_path):
    _, grid = disk
    path = write_ies(tmp_path / "disk.ies", grid, issue_date="2026-12-17")
    mine = parse_ies(path)
    assert {"TEST", "TESTLAB", "ISSUEDATE", "MANUFAC", "LUMCAT", "LUMINAIRE", "LAMP",
            "FILEGENINFO"} <= mine["keys"]
    assert (mine["n_lamps"], mine["lumens"], mine["ptype"], mine["units"], mine["ballast"],
            mine["gentype"], mine["watts"]) == (1, -1, 1, 2, 1, 1.0001, 0)
    assert mine["dims"] == pytest.approx((N * H, N * H, 0.0))     # box support: n·h
    # 7 significant digits: relative rounding ≤ 5e-7 per value
    assert np.allclose(mine["cd"], grid.candela, rtol=6e-7, atol=0)
    assert np.array_equal(mine["v"], grid.gamma) and np.array_equal(mine["h"], grid.c)
    prof = read_ies(path)
    assert prof.version == "LM-63-2019" and prof.rated_lumens is None
    assert "nearfield" in prof.keywords["FILEGENINFO"] and "clipped" in prof.keywords["FILEGENINFO"]
    assert np.allclose(prof.candela, grid.candela, rtol=6e-7, atol=0)
    assert prof.flux() == pytest.approx(grid.lumens, rel=1e-6)
    assert table_flux(mine["v"], mine["h"], mine["cd"]) == pytest.approx(grid.lumens, rel=1e-6)
    # the reader's frame is the writer's: intensity toward model directions matches
    w = type_c_directions(grid.gamma[:20], grid.c[:-1])
    assert np.allclose(prof.intensity_dir(w.reshape(-1, 3)), grid.candela[:-1, :20].ravel(), rtol=1e-6)


def test_asymmetric_frame_through_reader(tmp_path):
    """An off-centre source: the reader's intensity toward ω equals the model's."""
    model = random_model("B", seed=3, channels=("R", "G", "B"))
    coeff = np.abs(model.coefficients)
    coeff[:, 1:] *= 0.1                      # bright at v < 0 only: asymmetric in y
    model = LightFieldModel(model.geometry, model.basis, coeff, "exact", model.channels)
    grid = candela_grid(model, 10, 10)
    prof = read_ies(write_ies(tmp_path / "a.ies", grid))
    w = np.array([[0.3, 0.4, 0.8], [0.3, -0.4, 0.8], [-0.2, 0.1, 0.9]])
    got = prof.intensity_dir(w)
    want = model.far_field(w) @ luminous_weights(model.channels)[0]
    # bilinear interpolation of a smooth field at 10° steps: a few % away from nodes
    assert got == pytest.approx(want, rel=0.1)
    assert got[0] != pytest.approx(got[1], rel=0.1)          # y and −y differ


def test_negative_lobes_clipped():
    model = random_model("B", seed=1)                     # signed coefficients, ("Y",)
    grid = candela_grid(model, 5, 10)
    dirs = type_c_directions(grid.gamma, grid.c)
    y = 683.0 * model.far_field(dirs.reshape(-1, 3))[:, 0].reshape(dirs.shape[:2])
    assert np.any(y < 0) and np.all(grid.candela >= 0)
    # fluxes of the parts with the project reader's integrator (independent code)
    pos = IESProfile(grid.gamma, grid.c, np.maximum(y, 0)).flux()
    neg = IESProfile(grid.gamma, grid.c, np.maximum(-y, 0)).flux()
    assert grid.lumens == pytest.approx(pos - neg, rel=1e-12)
    assert grid.clipped_fraction == pytest.approx(neg / (pos + neg), rel=1e-12)
    assert 0 < grid.clipped_fraction < 0.5
    neg_model = LightFieldModel(model.geometry, model.basis, -np.abs(model.coefficients),
                                "exact", ("Y",))
    with pytest.raises(FormatError, match="nothing to export"):
        candela_grid(neg_model)


def parse_ldt(path):
    lines = path.read_bytes().decode("latin-1").split("\r\n")[:-1]
    mc, dc, ng, dg = int(lines[3]), float(lines[4]), int(lines[5]), float(lines[6])
    n_sets = int(lines[25])
    base = 26 + 6 * n_sets
    flux = float(lines[28])
    cs = np.array(lines[base + 10:base + 10 + mc], float)
    gs = np.array(lines[base + 10 + mc:base + 10 + mc + ng], float)
    vals = np.array(lines[base + 10 + mc + ng:], float)
    assert vals.size == mc * ng and all(len(ln) <= 78 for ln in lines)
    return dict(ityp=int(lines[1]), isym=int(lines[2]), mc=mc, dc=dc, ng=ng, dg=dg,
                lorl=float(lines[22]), dff=float(lines[21]), sets=n_sets, flux=flux,
                length=float(lines[12]), c=cs, g=gs, cd_klm=vals.reshape(mc, ng))


def test_ldt_layout(disk, tmp_path):
    _, grid = disk
    ldt = parse_ldt(write_ldt(tmp_path / "disk.ldt", grid))
    assert (ldt["isym"], ldt["mc"], ldt["dc"], ldt["ng"], ldt["dg"], ldt["sets"], ldt["lorl"]) == \
           (0, 24, 15.0, 73, 2.5, 1, 100.0)
    assert ldt["flux"] == pytest.approx(grid.lumens, rel=6e-7)          # 7 digits
    assert ldt["dff"] == 100.0 and ldt["length"] == pytest.approx(1000 * N * H)
    assert np.array_equal(ldt["c"], grid.c[:-1]) and np.array_equal(ldt["g"], grid.gamma)
    cd = ldt["cd_klm"] * ldt["flux"] / 1000.0
    assert np.allclose(cd, grid.candela[:-1], rtol=1.2e-6, atol=0)   # two 7-digit roundings
    # Lambertian: I0/Φ = 1/π → 318.3 cd/klm on axis (the second-order deviations above)
    assert ldt["cd_klm"][0, 0] == pytest.approx(1000 / np.pi, rel=0.03)


def test_cli(tmp_path):
    model = random_model("B", seed=2, channels=("R", "G", "B"))
    mpath = save_model(model, tmp_path / "m.exr")
    runner = CliRunner()
    res = runner.invoke(export_command, [str(mpath), "--format", "ies", "-o", str(tmp_path / "m.ies"),
                                         "--gamma-step", "5", "--c-step", "10"])
    assert res.exit_code == 0, res.output
    assert "lm" in res.output and "peak" in res.output and "clipped fraction" in res.output
    assert read_ies(tmp_path / "m.ies").flux() > 0
    res = runner.invoke(export_command, [str(mpath), "--format", "ldt", "-o", str(tmp_path / "m.ldt")])
    assert res.exit_code == 0, res.output
    for args, msg in ((["--format", "dxf", "-o", "x.ies"], "--format"),
                      (["--format", "ies", "-o", "x.ldt"], r"\*\.ies"),
                      (["--format", "ies", "-o", "x.ies", "--gamma-step", "0"], "--gamma-step"),
                      (["--format", "ies", "-o", "x.ies", "--c-step", "7"], "--c-step")):
        res = runner.invoke(export_command, [str(mpath)] + [str(tmp_path / a) if a.startswith("x.") else a
                                                            for a in args])
        assert isinstance(res.exception, ConfigError), res.output
        assert "\n" not in str(res.exception)
        assert re.search(msg, str(res.exception)), str(res.exception)
    res = runner.invoke(export_command, [str(tmp_path / "none.exr"), "--format", "ies", "-o",
                                         str(tmp_path / "n.ies")])
    assert isinstance(res.exception, ConfigError) and "no such model" in str(res.exception)
    assert not (tmp_path / "n.ies").exists() and not (tmp_path / "x.ies").exists()
