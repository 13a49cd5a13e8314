"""``nearfield export --format tm25``: a model's light as a TM-25 ray file (app/cli_export.py
over nearfield.sampling.model_rays and nearfield.tm25.write_tm25)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from click.testing import CliRunner

from nearfield import Grid, LightFieldModel, PixelMapping, TwoPlaneGeometry, save_model
from nearfield.app.cli_export import export_command
from nearfield.errors import ConfigError
from nearfield.tm25 import read_ray_file

N = 20_000


def lambertian_squares(tmp_path):
    """An exact RGB box-basis model: radiance (1, 2, 0.5) W m⁻² sr⁻¹ into every cell of M
    from the 4 central positions of a 4 × 4 grid, 0 elsewhere."""
    grid = Grid.centred(4, 4, 0.002)
    geo = TwoPlaneGeometry(0.0, 0.02, grid, PixelMapping.fixed(grid, 16, 16, 0.004, 0.004))
    c = np.zeros((4, 4, 16, 16, 3))
    c[1:3, 1:3] = [1.0, 2.0, 0.5]
    model = LightFieldModel(geo, "box", c, "exact", ("R", "G", "B"))
    return model, save_model(model, tmp_path / "sq.exr")


def _export(path, out, *args):
    return CliRunner().invoke(export_command, [str(path), "--format", "tm25", "-o", str(out),
                                               "--rays", str(N), *args])


def test_rays_carry_the_model_flux_and_reproduce(tmp_path):
    model, path = lambertian_squares(tmp_path)
    res = _export(path, tmp_path / "a.tm25ray", "--seed", "3")
    assert res.exit_code == 0, res.output
    rays = read_ray_file(tmp_path / "a.tm25ray")
    assert rays.n == N
    # equal flux per ray, the sum the model's radiant flux (Σ over R, G, B) up to float32 rays
    assert np.ptp(rays.flux) <= 1e-6 * rays.flux[0]
    assert rays.total_flux("W") == pytest.approx(float(model.flux().sum()), rel=1e-5)
    # luminous column: 683 lm/W × (0.2126 R + 0.7152 G + 0.0722 B) of the model's flux
    lm = 683.0 * float(model.flux() @ np.array([0.2126, 0.7152, 0.0722]))
    assert rays.total_flux("lm") == pytest.approx(lm, rel=1e-5)
    assert np.all(rays.direction[:, 2] > 0)
    assert "clipped fraction of flux 0" in rays.header["description"]
    # the accuracy report: 5× and 10× the opening, relative L2 beside the ray noise
    assert "5 x opening" in res.output and "ray noise" in res.output
    # same seed, same rays (the header's creation date aside)
    assert _export(path, tmp_path / "b.tm25ray", "--seed", "3", "--no-accuracy").exit_code == 0
    a, b = (tmp_path / "a.tm25ray").read_bytes(), (tmp_path / "b.tm25ray").read_bytes()
    date = slice(28, 56)        # 4.7.1: magic, version, method, Φv, Φe (4 bytes each), N (8), date (28)
    assert a[:date.start] == b[:date.start] and a[date.stop:] == b[date.stop:]


def test_luminous_flux_calibration_scales_the_luminous_column(tmp_path):
    _, path = lambertian_squares(tmp_path)
    res = _export(path, tmp_path / "c.tm25ray", "--luminous-flux", "250", "--no-accuracy")
    assert res.exit_code == 0, res.output
    rays = read_ray_file(tmp_path / "c.tm25ray")
    assert rays.total_flux("lm") == pytest.approx(250.0, rel=1e-5)
    assert "calibrated to a measured luminous flux of 250 lm" in res.output


def test_ray_accuracy_within_the_ray_noise(tmp_path):
    # the binned rays differ from the model by their own noise only: rel_l2² ≈ noise² with a
    # relative spread √(2/bins) ≈ 0.06 for 24² bins; allow 1.5× the noise in L2
    _, path = lambertian_squares(tmp_path)
    res = _export(path, tmp_path / "d.tm25ray")
    assert res.exit_code == 0, res.output
    rows = [ln.split() for ln in res.output.splitlines() if "x opening" in ln]
    assert len(rows) == 2
    for row in rows:
        rel, noise = float(row[-4]), float(row[-1].rstrip(")"))
        assert math.isfinite(rel) and rel <= 1.5 * noise, row


def test_wrong_suffix_is_refused_before_anything_is_written(tmp_path):
    _, path = lambertian_squares(tmp_path)
    res = _export(path, tmp_path / "e.ies")
    assert isinstance(res.exception, ConfigError) and "*.tm25ray" in str(res.exception)
    assert not (tmp_path / "e.ies").exists()
