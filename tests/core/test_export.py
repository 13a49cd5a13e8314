"""The photometric export against independent readers (photompy for IES, pyldt and photompy
for EULUMDAT, the project's own acquire/ies readers), the analytic Lambertian disk, the
symmetric forms, the calibration, the accuracy report and the banded far field
(nearfield.photometry, nearfield.model.LightFieldModel.far_field, app/cli_export.py)."""
from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from click.testing import CliRunner

from nearfield import Grid, LightFieldModel, PixelMapping, TwoPlaneGeometry, io, save_model
from nearfield.acquire.ies import read_ies, read_ldt
from nearfield.app.cli_export import FORMATS, export_command
from nearfield.errors import ConfigError, FormatError
from nearfield.photometry import (SYMMETRIES, candela_grid, choose_symmetry, far_field_accuracy,
                                  luminous_weights, symmetrise, table_flux, table_intensity,
                                  type_c_directions, write_ies, write_ldt)

from conftest import random_model
from test_rig_photometry import rig_examples

photompy = pytest.importorskip("photompy")
pyldt = pytest.importorskip("pyldt")

# 7 significant digits in the files: each value rounded by ≤ 5e-7 relative
DIGITS = 6e-7


def symmetric_model(mirror_x: bool, mirror_y: bool, seed: int = 0, noise: float = 0.0):
    """An exact RGB model on a grid and a sensor centred on the axis (setup B's fixed
    cells), coefficients random and positive, averaged over the mirrors asked for:
    x → −x (i, k reversed) gives the bilateral-90 symmetry (C → 180° − C), y → −y
    (j, l reversed) the bilateral one (C → 360° − C); then ``noise`` × N(0, 1) added."""
    grid = Grid.centred(4, 3, 0.004)
    geo = TwoPlaneGeometry(0.0, 0.05, grid, PixelMapping.fixed(grid, 24, 20, 0.006, 0.006))
    rng = np.random.default_rng(seed)
    c = rng.uniform(0.2, 1.0, (4, 3, 20, 24, 3))
    if mirror_x:
        c = 0.5 * (c + c[::-1, :, :, ::-1])
    if mirror_y:
        c = 0.5 * (c + c[:, ::-1, ::-1, :])
    c = c + noise * rng.standard_normal(c.shape)
    return LightFieldModel(geo, "bell", c, "exact", ("R", "G", "B"))


def lambertian_disk(n=6, h=0.001, d=0.01, cells=40, pitch=0.01):
    """A uniform Lambertian disk, analytically: a shift-invariant box-basis model whose
    radiance is L0 = 1 W m⁻² sr⁻¹ on the supports (h × h squares) of the positions within
    2.6 h of the centre, on a sensor reaching atan((0.2 − 0.003)/0.01) = 87° off the axis.
    Its far field is L0·A·cosθ exactly up to that angle (A = the supports' area)."""
    grid = Grid.centred(n, n, h)
    geo = TwoPlaneGeometry(0.0, d, grid, PixelMapping.fixed(grid, cells, cells, pitch, pitch))
    c = grid.centres()
    disk = np.hypot(c[..., 0], c[..., 1]) <= 2.6 * h
    coeff = np.broadcast_to(disk[:, :, None, None, None] * 1.0, (n, n, cells, cells, 1)).copy()
    return LightFieldModel(geo, "box", coeff, "shift_invariant", ("Y",)), float(disk.sum()) * h * h


@pytest.fixture(scope="module")
def asym():
    model = random_model("B", seed=3, channels=("R", "G", "B"))
    model = LightFieldModel(model.geometry, model.basis, np.abs(model.coefficients), "exact", model.channels)
    return model, candela_grid(model, source="asym.exr")


def test_independent_readers(asym, tmp_path):
    """IES: photompy and read_ies; LDT: pyldt, photompy and read_ldt. Same candela tables
    (7 digits) and lumens: the project's readers integrate the same bilinear interpolant
    (1e-6: the 7-digit rounding); photompy integrates a band rule instead (each γ node over
    the band halfway to its neighbours), which differs by O(Δγ²·I'') — a few 1e-4 here —
    inside the required 0.5 %."""
    model, grid = asym
    ies, ldt = write_ies(tmp_path / "a.ies", grid), write_ldt(tmp_path / "a.ldt", grid)
    with warnings.catch_warnings():
        warnings.simplefilter("error")               # photompy warns on what it misreads
        pi = photompy.IESFile.read(ies)
        pl = photompy.LDTFile.read(ldt)
    assert np.allclose(pi.photometry.values, grid.candela, rtol=DIGITS, atol=0)
    assert np.array_equal(pi.photometry.thetas, grid.gamma) and np.array_equal(pi.photometry.phis, grid.c)
    assert pi.header.lumens_per_lamp == -1 and pi.header.version.value == "LM-63-2019"
    assert pi.photometry.total_optical_power() == pytest.approx(grid.lumens, rel=0.005)
    assert np.allclose(pl.photometry.values, grid.candela[:-1], rtol=2 * DIGITS, atol=0)
    assert pl.header.total_flux == pytest.approx(grid.lumens, rel=DIGITS)
    # photompy's LDT integral weights the open C range 0 … 360 − ΔC (ends halved), not the
    # periodic circle: off by up to the flux of half a plane at each end, ΔC/360 = 1.4 %
    assert pl.photometry.total_optical_power() == pytest.approx(grid.lumens, rel=0.015)
    py = pyldt.LdtReader.read(ldt)
    assert py.header.lamp_flux == [pytest.approx(grid.lumens, rel=DIGITS)]
    assert np.allclose(np.array(py.intensities) * py.header.lamp_flux[0] / 1000, grid.candela[:-1],
                       rtol=2 * DIGITS, atol=0)
    ours_ies, ours_ldt = read_ies(ies), read_ldt(ldt)
    assert ours_ies.flux() == pytest.approx(grid.lumens, rel=1e-6)
    assert ours_ldt.flux() == pytest.approx(grid.lumens, rel=2e-6)
    w = type_c_directions(grid.gamma, grid.c).reshape(-1, 3)
    assert np.allclose(ours_ldt.intensity_dir(w), ours_ies.intensity_dir(w), rtol=2e-6, atol=1e-12)


def test_lambertian_disk():
    """Lumens within 1 % of π·L·A·683·Y: the interpolant's error at 2.5° (Δγ²/3 = 6e-4 on
    cosγ·sinγ) and the missing cos²(87°) = 0.3 % beyond the sensor's reach; candela within
    1 % of the cosine law at γ ≤ 80° (exact here up to round-off)."""
    model, area = lambertian_disk()
    grid = candela_grid(model, source="disk.exr")
    assert grid.lumens == pytest.approx(np.pi * 1.0 * area * 683.0, rel=0.01)
    sel = grid.gamma <= 80.0
    law = 683.0 * area * np.cos(np.radians(grid.gamma[sel]))
    assert np.max(np.abs(grid.candela[:, sel] / law[None, :] - 1.0)) < 0.01
    assert grid.clipped_fraction == 0.0 and grid.symmetry == "none"
    # point-source illuminance of the table against the model's irradiance: the leading
    # error of a disk of radius a seen from z is (a/z)² (on the axis E = πLa²/(z² + a²));
    # a = √(A/π); twice as far, about a quarter of it
    acc = far_field_accuracy(model, grid, n=9)
    a = np.sqrt(area / np.pi)
    five, ten = acc
    assert five.label == "5 x opening" and five.distance == pytest.approx(5 * 0.006)
    assert five.rel_l2 < (a / five.distance) ** 2
    assert ten.rel_l2 < (a / ten.distance) ** 2 and ten.rel_l2 < 0.5 * five.rel_l2
    # a calibrated table scales the model's irradiance alike: the same relative errors
    cal = candela_grid(model, source="disk.exr", luminous_flux=1234.0)
    assert cal.lumens == pytest.approx(1234.0, rel=1e-12)
    assert np.allclose(cal.candela, grid.candela * 1234.0 / grid.lumens, rtol=1e-12)
    assert "measured luminous flux of 1234 lm" in cal.conversion
    assert far_field_accuracy(model, cal, n=9, multiples=(5.0,))[0].rel_l2 == pytest.approx(five.rel_l2, rel=1e-9)


@pytest.mark.parametrize("mx, my, want", [(True, True, "quadrant"), (False, True, "bilateral"),
                                          (True, False, "bilateral-90"), (False, False, "none")])
def test_auto_symmetry_within_noise(mx, my, want):
    """A model symmetric up to coefficient noise σ: ``auto`` finds its symmetry from σ,
    and no other (the random coefficients are far from any further symmetry)."""
    sigma = 1e-3
    model = symmetric_model(mx, my, noise=sigma)
    grid = candela_grid(model, 5, 10, symmetry="auto", coefficient_std=sigma)
    assert grid.symmetry == want
    assert candela_grid(model, 5, 10, symmetry="auto").symmetry == "none"     # no noise known


def test_far_field_std():
    """σ_I of a table value: far_field_std against the spread of noisy models."""
    sigma = 1e-3
    model = symmetric_model(False, False)
    w = np.array([[0.1, 0.2, 1.0], [-0.3, 0.1, 0.9]])
    sd = model.far_field_std(w, sigma)
    rng = np.random.default_rng(1)
    base = model.coefficients
    samples = [LightFieldModel(model.geometry, model.basis, base + sigma * rng.standard_normal(base.shape),
                               "exact", model.channels).far_field(w)[:, 1] for _ in range(100)]
    # 100 samples: the sample std has relative standard error 1/√200 = 7 %; 4 of them
    assert np.std(samples, axis=0) == pytest.approx(sd, rel=0.28)


@pytest.mark.parametrize("kind", SYMMETRIES)
def test_symmetric_files(kind, tmp_path):
    """Each symmetric form read back by read_ies, read_ldt and pyldt (and photompy's IES
    reader where it follows LM-63) gives the symmetrised table in every direction, with
    the full table's flux; the EULUMDAT Isym and the stored planes are the spec's."""
    model = symmetric_model(False, False, seed=5)
    full = candela_grid(model, 5, 10)
    grid = candela_grid(model, 5, 10, symmetry=kind)
    assert np.allclose(grid.candela, symmetrise(full.candela, kind), rtol=1e-12)
    assert grid.lumens == pytest.approx(full.lumens, rel=1e-12)
    ies, ldt = write_ies(tmp_path / "s.ies", grid), write_ldt(tmp_path / "s.ldt", grid)
    w = type_c_directions(grid.gamma, grid.c)
    for prof in (read_ies(ies), read_ldt(ldt)):
        assert prof.symmetry == kind
        got = prof.intensity_dir(w.reshape(-1, 3)).reshape(w.shape[:2])
        assert np.allclose(got, grid.candela, rtol=2 * DIGITS, atol=1e-12 * grid.peak)
    lines = ldt.read_bytes().decode("latin-1").split("\r\n")
    isym = {"rotational": 1, "bilateral": 2, "bilateral-90": 3, "quadrant": 4}[kind]
    assert int(lines[2]) == isym and int(lines[1]) == (1 if isym == 1 else 3)
    py = pyldt.LdtReader.read(ldt)
    assert np.allclose(np.array(py.intensities) * grid.lumens / 1000, grid.candela[:-1],
                       rtol=2 * DIGITS, atol=1e-9 * grid.peak)
    if kind != "rotational":
        # photompy 0.3.1 reads Mc intensity planes whatever Isym says (EULUMDAT stores
        # Mc2 − Mc1 + 1 of them): it runs out of lines on the spec's symmetric files
        with pytest.raises(Exception, match="Error parsing intensity"):
            photompy.LDTFile.read(ldt)
    if kind == "bilateral-90":
        # photompy 0.3.1 refuses horizontal angles 90 … 270 (LM-63 allows them: bilateral
        # symmetry about the 90–270 plane); docs/export.md says so
        with pytest.raises(Exception, match="malformed"):
            photompy.IESFile.read(ies)
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ph = photompy.IESFile.read(ies)
        assert ph.photometry.total_optical_power() == pytest.approx(grid.lumens, rel=0.005)


def test_symmetry_refusals():
    model = symmetric_model(True, True)
    with pytest.raises(ConfigError, match="--symmetry quadrant: the C step 120° must divide 90°"):
        candela_grid(model, 10, 120, symmetry="quadrant")
    with pytest.raises(ConfigError, match="--symmetry 'left'"):
        candela_grid(model, symmetry="left")
    with pytest.raises(ConfigError, match="--luminous-flux"):
        candela_grid(model, luminous_flux=-3.0)
    t = np.ones((5, 3))
    assert choose_symmetry(t, None) == "none" and choose_symmetry(t, np.zeros_like(t)) == "rotational"


def test_banded_far_field_is_the_dense_sum():
    """far_field against the dense cell sum written here from the basis integrals:
    I(ω) = fac·Σ_ij Σ_kl L_ijkl ∫φ_u ∫φ_v over every cell, with fac = d²/cos³θ (exact model);
    1e-13: sums of up to 10⁴ terms of one sign pattern in another order."""
    model = random_model("A", seed=7, channels=("R", "G", "B"))
    geo = model.geometry
    g, px, basis = geo.grid, geo.pixels, model.basis
    rng = np.random.default_rng(2)
    w = rng.normal(size=(200, 3))
    w[:, 2] = np.abs(w[:, 2]) + 0.05
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    du, dv = geo.d * w[:, 0] / w[:, 2], geo.d * w[:, 1] / w[:, 2]
    want = np.zeros((200, 3))
    for i in range(g.n_u):
        for j in range(g.n_v):
            cu, cv = g.centre(i, j)
            es, et = px.edges_s(i, j), px.edges_t(i, j)
            pu = g.h_u * basis.interval_integral((es[:-1] - du[:, None] - cu) / g.h_u,
                                                 (es[1:] - du[:, None] - cu) / g.h_u)
            pv = g.h_v * basis.interval_integral((et[:-1] - dv[:, None] - cv) / g.h_v,
                                                 (et[1:] - dv[:, None] - cv) / g.h_v)
            want += np.einsum("pk,pl,lkc->pc", pu, pv, model.coefficients[i, j])
    want *= (geo.d ** 2 / w[:, 2] ** 3)[:, None]
    got = model.far_field(w)
    assert np.max(np.abs(got - want)) <= 1e-13 * np.max(np.abs(want))
    back = model.far_field(-w)
    assert np.array_equal(back, np.zeros_like(back))


def test_table_intensity_is_bilinear(asym):
    _, grid = asym
    w = type_c_directions(grid.gamma, grid.c)
    assert np.allclose(table_intensity(grid, w), grid.candela, rtol=1e-12, atol=1e-15)
    mid = type_c_directions(grid.gamma[:-1] + 1.25, grid.c[:-1] + 2.5)
    t = grid.candela
    want = 0.25 * (t[:-1, :-1] + t[1:, :-1] + t[:-1, 1:] + t[1:, 1:])
    assert np.allclose(table_intensity(grid, mid), want, rtol=1e-9, atol=1e-15)
    assert table_flux(grid.gamma, grid.c, grid.candela) == pytest.approx(grid.lumens, rel=1e-12)


def test_cli_report_symmetry_calibration_accuracy(tmp_path):
    """The report beside the model gives the noise for ``--symmetry auto`` and the dataset
    whose truth planes the accuracy is printed on; --luminous-flux calibrates; the IES
    keywords and the LDT report line carry the clipped fraction."""
    sigma = 1e-3
    model = symmetric_model(False, True, noise=sigma)
    mpath = save_model(model, tmp_path / "m.exr")
    ds = tmp_path / "ds"
    ds.mkdir()
    plane = {"z": 0.5, "origin": [-0.1, -0.1], "pitch": [0.05, 0.05], "shape": [4, 4]}
    (ds / "dataset.json").write_text(json.dumps({"truth": {"planes": [plane]}}))
    report = {"noise": {"coefficient_std": sigma, "source": "test noise"}, "dataset": str(ds),
              "model_sha256": io.sha256_file(mpath)}
    (tmp_path / "m.report.json").write_text(json.dumps(report))
    runner = CliRunner()
    res = runner.invoke(export_command, [str(mpath), "--format", "ies", "-o", str(tmp_path / "m.ies"),
                                         "--gamma-step", "5", "--c-step", "10"])
    assert res.exit_code == 0, res.output
    assert "symmetry: bilateral (the most symmetric form within 5 sigma" in res.output
    assert "5 x opening" in res.output and "10 x opening" in res.output
    assert "dataset plane 0 (z = 0.5 m)" in res.output
    prof = read_ies(tmp_path / "m.ies")
    assert prof.symmetry == "bilateral" and "_CLIPPEDFRACTION" in prof.keywords
    res = runner.invoke(export_command, [str(mpath), "--format", "ldt", "-o", str(tmp_path / "m.ldt"),
                                         "--symmetry", "none", "--luminous-flux", "500", "--no-accuracy"])
    assert res.exit_code == 0, res.output
    assert "500 lm" in res.output and "calibrated to a measured luminous flux of 500 lm" in res.output
    assert "opening" not in res.output
    lines = (tmp_path / "m.ldt").read_bytes().decode("latin-1").split("\r\n")
    assert lines[2] == "0" and lines[7].startswith("clipped fraction") and float(lines[28]) == 500.0
    assert read_ldt(tmp_path / "m.ldt").flux() == pytest.approx(500.0, rel=2e-6)
    # a stale report (another model's hash) is not used: full table, and the reason printed
    (tmp_path / "m.report.json").write_text(json.dumps(dict(report, model_sha256="0" * 64)))
    res = runner.invoke(export_command, [str(mpath), "--format", "ies", "-o", str(tmp_path / "n.ies"),
                                         "--gamma-step", "5", "--c-step", "10", "--no-accuracy"])
    assert res.exit_code == 0 and "symmetry: none (full table: no coefficient noise known" in res.output
    assert "stale report" in res.output
    for args, msg in ((["--symmetry", "left"], "--symmetry 'left'"),
                      (["--luminous-flux", "abc"], "--luminous-flux 'abc'"),
                      (["--luminous-flux", "0"], "--luminous-flux '0'")):
        res = runner.invoke(export_command, [str(mpath), "--format", "ies", "-o", str(tmp_path / "x.ies")] + args)
        assert isinstance(res.exception, ConfigError) and msg in str(res.exception), res.output
        assert "\n" not in str(res.exception)
    assert not (tmp_path / "x.ies").exists()
    assert set(FORMATS) == {"ies", "ldt", "tm25"} and FORMATS["ldt"].suffix == ".ldt"
    assert luminous_weights(model.channels)[0].sum() == pytest.approx(683.0)


def test_calibration_from_the_dataset_rig(tmp_path):
    """The [photometry] of the rig.toml in the dataset the model was processed from
    calibrates the export (named by the model header's ``dataset``); --luminous-flux wins."""
    model = symmetric_model(False, False)
    ds = tmp_path / "ds"
    ds.mkdir()
    (ds / "rig.toml").write_text(rig_examples()["A"] + "\n[photometry]\nluminous_flux = 321.0\n")
    model = LightFieldModel(model.geometry, model.basis, model.coefficients, "exact", model.channels,
                            metadata={"dataset": str(ds)})
    mpath = save_model(model, tmp_path / "m.exr")
    runner = CliRunner()
    res = runner.invoke(export_command, [str(mpath), "--format", "ldt", "-o", str(tmp_path / "m.ldt"),
                                         "--gamma-step", "5", "--c-step", "10", "--no-accuracy"])
    assert res.exit_code == 0, res.output
    assert f"calibration: [photometry] of {ds / 'rig.toml'}" in res.output
    assert read_ldt(tmp_path / "m.ldt").flux() == pytest.approx(321.0, rel=2e-6)
    res = runner.invoke(export_command, [str(mpath), "--format", "ies", "-o", str(tmp_path / "m.ies"),
                                         "--gamma-step", "5", "--c-step", "10", "--no-accuracy",
                                         "--luminous-flux", "99"])
    assert res.exit_code == 0 and "calibration: --luminous-flux" in res.output
    assert read_ies(tmp_path / "m.ies").flux() == pytest.approx(99.0, rel=1e-6)
    # a rig that no longer reads: no calibration, and why
    (ds / "rig.toml").write_text(rig_examples()["A"] + "\n[photometry]\nlux = 3.0\n")
    res = runner.invoke(export_command, [str(mpath), "--format", "ies", "-o", str(tmp_path / "n.ies"),
                                         "--gamma-step", "5", "--c-step", "10", "--no-accuracy"])
    assert res.exit_code == 0 and "calibration: none: " in res.output and "photometry.lux" in res.output


def test_screen_luminance_calibration():
    """A luminance L_v read on a Lambertian screen of albedo ρ at (s, t) on M fixes the
    model's luminous illuminance there at π·L_v/ρ: the scale is that over the model's own."""
    model = symmetric_model(False, False)
    geo = model.geometry
    w = luminous_weights(model.channels)[0]
    point = (0.01, -0.005)
    e_model = float(model.irradiance(np.array([*point, geo.z_s + geo.d]), np.array([0.0, 0.0, -1.0])) @ w)
    rho, lv = 0.8, 3.0
    plain = candela_grid(model, 5, 10)
    cal = candela_grid(model, 5, 10, calibration={"screen_luminance": lv, "point": point, "albedo": rho})
    k = np.pi * lv / rho / e_model
    assert cal.calibration_scale == pytest.approx(k, rel=1e-12)
    assert cal.lumens == pytest.approx(k * plain.lumens, rel=1e-12)
    assert "screen luminance of 3 cd/m2" in cal.conversion
    with pytest.raises(FormatError, match="no light to calibrate against"):
        candela_grid(model, 5, 10, calibration={"screen_luminance": lv, "point": (50.0, 0.0), "albedo": rho})
