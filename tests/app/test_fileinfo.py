"""``nearfield info`` of IES / EULUMDAT photometry and ray files (app/fileinfo.py)."""
from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from nearfield.acquire.ies import isotropic_profile, write_ies
from nearfield.app.fileinfo import describe_photometry, describe_rays, flux_half_angles
from nearfield.errors import FormatError
from nearfield.tm25 import RaySet, write_tm25


def _number(text: str, label: str) -> float:
    line = next(ln for ln in text.splitlines() if ln.startswith(label))
    return float(re.search(r"[-+]?\d[\d,]*\.?\d*(?:e[-+]?\d+)?", line[len(label):]).group().replace(",", ""))


def test_isotropic_ies_flux_is_four_pi_candela(tmp_path):
    # an isotropic 100 cd file: ∫ I dω = 4π·100 lm exactly for the bilinear interpolant
    path = tmp_path / "iso.ies"
    write_ies(path, isotropic_profile(100.0, vertical_angles=(0.0, 90.0, 180.0)))
    text = describe_photometry(path)
    # printed with 6 significant digits: half a unit of the last one is ≤ 5e-6 relative
    assert _number(text, "flux") == pytest.approx(400 * math.pi, rel=5e-6)
    assert _number(text, "peak intensity") == pytest.approx(100.0, rel=5e-6)
    assert "rotational" in text


def test_ray_file_totals_and_cone(tmp_path):
    # 1000 equal rays at θ = 10° (all azimuths): 50 % and 90 % of the flux within 10°
    n = 1000
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
    th = math.radians(10.0)
    d = np.stack([math.sin(th) * np.cos(phi), math.sin(th) * np.sin(phi), np.full(n, math.cos(th))], 1)
    rays = RaySet(position=np.zeros((n, 3)), direction=d, flux=np.full(n, 1e-3),
                  luminous_flux=None, wavelength=None, header={})
    path = write_tm25(tmp_path / "cone.tm25ray", rays)
    text = describe_rays(path)
    assert f"{n:,}" in text
    assert _number(text, "radiant flux") == pytest.approx(1.0, rel=5e-6)   # 6 digits printed
    assert "100.00 % of the flux into z > 0" in text
    h50, h90 = flux_half_angles(d, np.full(n, 1e-3))
    assert h50 == pytest.approx(10.0, abs=1e-9) and h90 == pytest.approx(10.0, abs=1e-9)


def test_half_angles_of_a_uniform_hemisphere():
    # uniform in cos θ on the hemisphere: the share within θ is 1 − cos θ → 60° holds 50 %
    rng = np.random.default_rng(3)
    n = 200_000
    z = rng.random(n)
    d = np.stack([np.sqrt(1 - z * z), np.zeros(n), z], 1)
    h50, h90 = flux_half_angles(d, np.ones(n))
    # binomial standard error of the 50 % quantile in cos θ: √(0.25/n) ≈ 1.1e-3 → ≈ 0.08° at 60°
    assert h50 == pytest.approx(60.0, abs=0.5)
    assert h90 == pytest.approx(math.degrees(math.acos(0.1)), abs=0.5)


def test_malformed_ray_file_is_one_line(tmp_path):
    bad = tmp_path / "bad.tm25ray"
    bad.write_bytes(b"TM25" + b"\0" * 10)
    with pytest.raises(FormatError) as e:
        describe_rays(bad)
    assert "\n" not in str(e.value) and str(bad) in str(e.value)


def test_info_command_reads_the_committed_samples():
    from click.testing import CliRunner

    from nearfield.app.cli import main
    root = Path(__file__).resolve().parents[2]
    r = CliRunner().invoke(main, ["info", str(root / "configs/rays/Cyl10k.1.tm25ray")])
    assert r.exit_code == 0, r.output
    assert "10,000 (316,288 bytes" in r.output            # 36 288-byte header + 10 000 × 7 float32
    r = CliRunner().invoke(main, ["info", str(root / "configs/ies/downlight_example.ies")])
    assert r.exit_code == 0 and "LM-63-2002" in r.output and "bilateral" in r.output


def test_info_of_a_ray_file_model_gives_compression_and_accuracy(tmp_path):
    """A model acquired from the committed ray file: info names the ray file, the size ratio
    ray file / model file, and per truth plane the same relative L2 as evaluate --truth."""
    from click.testing import CliRunner

    from nearfield.app.cli import main
    root = Path(__file__).resolve().parents[2]
    ds = tmp_path / "ds"
    run = CliRunner().invoke
    r = run(main, ["simulate-acquire", str(root / "configs/rayfile_A.toml"), "-o", str(ds),
                   "--set", "grid.n_u=3", "--set", "grid.n_v=3", "--set", "evaluation.planes=[0.3]"])
    assert r.exit_code == 0, r.output
    assert run(main, ["process", str(ds)]).exit_code == 0
    r = run(main, ["info", str(ds / "model.exr")])
    assert r.exit_code == 0, r.output
    ratio = (ds / "inputs/Cyl10k.1.tm25ray").stat().st_size / (ds / "model.exr").stat().st_size
    assert f"10,000 rays, 316,288 bytes = {ratio:.3g} × this model file" in r.output
    rel = float(re.search(r"z = 0.3 m: relative L2 ([\d.e+-]+)", r.output).group(1))
    ev = run(main, ["evaluate", str(ds / "model.exr"), "-z", "0.3", "--truth", str(ds), "-o", str(tmp_path / "e.exr")])
    want = float(re.search(r"relative L2 error\s+([\d.]+)%", ev.output).group(1)) / 100
    assert rel == pytest.approx(want, rel=5e-3)          # 3 digits in info, 6 in evaluate
    assert re.search(r"luminous flux\s+[\d.e+]+ lm \(683 lm/W", r.output)


def test_info_of_an_exported_ies_states_conversion_and_clipping(tmp_path):
    from click.testing import CliRunner

    from nearfield import Grid, LightFieldModel, PixelMapping, TwoPlaneGeometry, save_model
    from nearfield.app.cli import main
    grid = Grid.centred(3, 3, 0.002)
    geo = TwoPlaneGeometry(0.0, 0.02, grid, PixelMapping.fixed(grid, 8, 8, 0.004, 0.004))
    c = np.ones((3, 3, 8, 8, 3))
    c[0, 0, 0, 0] = -0.5                      # one negative coefficient: a clipped lobe
    model = save_model(LightFieldModel(geo, "box", c, "exact", ("R", "G", "B")), tmp_path / "m.exr")
    ies = tmp_path / "m.ies"
    assert CliRunner().invoke(main, ["export", str(model), "--format", "ies", "-o", str(ies),
                                     "--no-accuracy"]).exit_code == 0
    r = CliRunner().invoke(main, ["info", str(ies)])
    assert r.exit_code == 0, r.output
    assert "683 lm/W" in r.output and "[_CLIPPEDFRACTION]" in r.output and "LM-63-2019" in r.output


def test_polar_diagrams_of_a_model_and_its_export(tmp_path):
    from click.testing import CliRunner

    from nearfield import Grid, LightFieldModel, PixelMapping, TwoPlaneGeometry, io, save_model
    from nearfield.app.cli import main
    grid = Grid.centred(3, 3, 0.002)
    geo = TwoPlaneGeometry(0.0, 0.02, grid, PixelMapping.fixed(grid, 8, 8, 0.004, 0.004))
    model = save_model(LightFieldModel(geo, "box", np.ones((3, 3, 8, 8, 3)), "exact", ("R", "G", "B")),
                       tmp_path / "m.exr")
    run = CliRunner().invoke
    r = run(main, ["export", str(model), "--format", "ldt", "-o", str(tmp_path / "m.ldt"), "--no-accuracy"])
    assert r.exit_code == 0 and (tmp_path / "m_plot.png").is_file(), r.output
    for src, out in ((model, "model_polar.png"), (tmp_path / "m.ldt", "ldt_polar.png")):
        r = run(main, ["info", str(src), "--plot", str(tmp_path / out)])
        assert r.exit_code == 0, r.output
        img = io.read_image(tmp_path / out)
        assert img.ndim == 3 and min(img.shape[:2]) >= 200 and img.std() > 0    # a drawn figure
    r = run(main, ["info", str(tmp_path / "m.ldt"), "--plot", str(tmp_path / "x.jpg")])
    assert r.exit_code == 2 and "--plot" in r.stderr and not (tmp_path / "x.jpg").exists()
