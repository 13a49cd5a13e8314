"""The CLI verbs of the foundation: filters, info; bad input → one line, exit ≠ 0, nothing written."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner

from nearfield import io
from nearfield.app.cli import main
from nearfield.modelfile import save_model

from conftest import random_model


def run(*args):
    r = CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)
    return r.exit_code, r.output, getattr(r, "stderr", "")


def test_filters_writes_the_printable_set(tmp_path):
    out = tmp_path / "f"
    code, text, _ = run("filters", "--basis", "bell", "--spacing", "10mm", "--grid", "9x7",
                        "--dpi", "150", "-o", out)
    assert code == 0, text
    doc = json.loads((out / "filters.json").read_text())
    for key in ("basis", "dual_kind", "support", "biorthogonality_error", "scale_positive",
                "scale_negative", "profile"):
        assert key in doc
    assert doc["basis"] == "bell" and doc["dual_kind"] == "shift_invariant"
    assert doc["biorthogonality_error"] <= 1e-4
    assert doc["support"] == 5.0
    prof = np.asarray(doc["profile"])
    assert prof.shape[1] == 2 and np.all(np.diff(prof[:, 0]) > 0)
    # max⁺ of the 2D dual is the square of the 1D peak (at the centre)
    assert np.isclose(doc["scale_positive"], prof[:, 1].max() ** 2, rtol=1e-6)
    pos = io.read_image(out / "positive.png")
    neg = io.read_image(out / "negative.png")
    assert pos.dtype == np.uint16 and pos.max() == 65535 and neg.max() == 65535
    # true size: 2·support·h at 150 dpi
    assert abs(pos.shape[1] * 0.0254 / 150 - 2 * 5 * 0.01) <= 0.0254 / 150
    svg = (out / "page.svg").read_text()
    assert 'mm"' in svg and "positive.png" in svg
    code, text, _ = run("info", out)
    assert code == 0 and "bell" in text


def test_filters_finite_grid_writes_one_pair_per_position(tmp_path):
    out = tmp_path / "fg"
    code, text, _ = run("filters", "--dual", "finite_grid", "--grid", "3x2", "--dpi", "100", "-o", out)
    assert code == 0, text
    doc = json.loads((out / "filters.json").read_text())
    assert len(doc["positions"]) == 6
    assert doc["biorthogonality_error"] <= 1e-12
    assert np.asarray(doc["scale_positive"]).shape == (3, 2)
    for p in doc["positions"]:
        for f in p["files"].values():
            assert (out / f).is_file()


@pytest.mark.parametrize("args,needle", [
    (["--basis", "nope"], "nope"),
    (["--spacing", "ten"], "ten"),
    (["--grid", "9by7"], "9by7"),
    (["--spacing", "-3mm"], "-3mm"),
    (["--dpi", "0"], "dpi"),
    (["--print-range", "0.5:0.2"], "t_min"),
    (["--print-levels", "1"], "levels"),
])
def test_filters_bad_options_fail_cleanly(tmp_path, args, needle):
    out = tmp_path / "bad"
    r = CliRunner().invoke(main, ["filters", *args, "-o", str(out)])
    assert r.exit_code != 0
    lines = [l for l in r.output.splitlines() if l.strip()]
    assert len(lines) >= 1 and needle in r.output
    assert not out.exists()
    assert not any(p.name.startswith(".bad") for p in tmp_path.iterdir())


def test_info_on_a_model(tmp_path):
    m = random_model("A", channels=("R", "G", "B"), dtype=np.float32)
    save_model(m, tmp_path / "m.exr")
    code, text, _ = run("info", tmp_path / "m.exr")
    assert code == 0 and "exact" in text and "flux" in text
    assert "storage           float32, scale 1;" in text


def test_info_shows_what_half_storage_lost(tmp_path):
    """One coefficient 2^-40 below the peak: with the scale that keeps the peak in float16
    it lands below the smallest subnormal (2^-24) and is stored as 0; info says so."""
    m = random_model("A", channels=("Y",), dtype=np.float32)
    c = m.coefficients.astype(np.float64).copy()
    c.flat[0] = np.max(np.abs(c)) * 2.0 ** -40
    from dataclasses import replace
    save_model(replace(m, coefficients=c), tmp_path / "h.exr", storage="float16")
    code, text, _ = run("info", tmp_path / "h.exr")
    line = next(l for l in text.splitlines() if l.startswith("storage"))
    assert code == 0 and line.startswith("storage           float16, scale ")
    frac = 1 / np.count_nonzero(c)
    assert f"{100 * frac:.3g} % of non-zero coefficients stored as 0" in line, line
    assert "max relative error 1;" in line or line.endswith("max relative error 1"), line


@pytest.mark.parametrize("content", [b"", b"\x00garbage" * 50, b"v/1\x01" + np.random.default_rng(0).bytes(300)])
def test_info_on_bad_files_is_one_line(tmp_path, content):
    p = tmp_path / "broken.exr"
    p.write_bytes(content)
    r = CliRunner().invoke(main, ["info", str(p)])
    assert r.exit_code == 2
    assert r.output.strip().startswith("error:") and len(r.output.strip().splitlines()) == 1
    assert str(p) in r.output


def test_info_missing_path(tmp_path):
    r = CliRunner().invoke(main, ["info", str(tmp_path / "nothing")])
    assert r.exit_code == 2 and "no such file" in r.output


def test_info_system_reports_backends():
    code, text, _ = run("info", "--system")
    assert code == 0
    assert "variant" in text and "libllvm" in text and "gl.renderer" in text


def test_console_script_help_runs():
    r = subprocess.run([sys.executable, "-m", "nearfield.app.cli", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "filters" in r.stdout and "info" in r.stdout


def test_info_system_rejects_an_unknown_variant():
    r = CliRunner().invoke(main, ["info", "--system", "--variant", "nonsense_rgb"])
    assert r.exit_code == 2 and "nonsense_rgb" in r.output
