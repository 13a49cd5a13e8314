"""The recorded part of a truth plane (nearfield.acquire.recorded, evaluate --recorded)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from nearfield.acquire.config import load_config
from nearfield.acquire.recorded import RecordedPlane, recorded_plane
from nearfield.app.cli import main
from nearfield.basis import get_basis
from nearfield.dataset import load_dataset
from nearfield.acquire.recorded import compare_recorded
from nearfield.metrics import plane_relative_l2
from nearfield.process.evaluate import relative_l2 as plane_error
from nearfield.process.evaluate import truth_plane

ROOT = Path(__file__).resolve().parents[2]
DISK = ROOT / "datasets_synthetic" / "lambertian_disk_A"


def _recorded(z):
    ds = load_dataset(DISK)
    cfg = load_config(DISK / "config.toml")
    plane, truth = truth_plane(DISK, z)
    return recorded_plane(cfg, ds.geometry, get_basis(ds.filter["basis"]).support, plane, noise=0.01), truth


def test_far_from_s_the_rig_records_all_the_light():
    # at 1 m = 200 z_S every ray reaching the plane's cells crossed the recorded part of S and
    # M: E_rec = E within E_rec's noise (3σ of the mean over the plane: σ/√cells is far smaller)
    rec, truth = _recorded(1.0)
    assert rec.noise <= 0.01
    assert abs(rec.fraction(truth) - 1.0) <= 3 * rec.noise
    assert rec.fully_recorded(truth).all()


def test_next_to_s_part_of_the_light_passes_outside_what_the_rig_records():
    # at 2 z_S the disk (radius 2 cm) lights the plane through rays that leave S outside the
    # 7×7 grid's supports or miss the sensor: the recorded fraction is well below 1, and
    # cell by cell E_rec never exceeds E beyond its noise
    rec, truth = _recorded(0.01)
    f = rec.fraction(truth)
    assert 0.5 < f < 0.95
    ratio = rec.irradiance.sum(-1) / np.maximum(truth.sum(-1), 1e-300)
    bright = truth.sum(-1) >= 0.05 * truth.sum(-1).max()
    assert np.all(ratio[bright] <= 1 + 5 * max(rec.noise, 0.01))


def test_fully_recorded_cells_and_the_masked_error():
    truth = np.ones((2, 3, 3))
    rec = RecordedPlane(np.stack([np.full((3, 3), 1.0), np.full((3, 3), 0.5)]), noise=0.001, spp=1)
    assert rec.fully_recorded(truth).tolist() == [[True] * 3, [False] * 3]
    assert rec.fraction(truth) == pytest.approx(0.75, rel=1e-15)
    est = truth.copy()
    est[1] *= 2.0                        # wrong only where the light is not fully recorded
    assert plane_relative_l2(est, truth, mask=rec.fully_recorded(truth)) == 0.0
    assert plane_relative_l2(est, truth) == pytest.approx(np.sqrt(0.5), rel=1e-15)   # √(9/18)
    # the three errors are evaluate's plane error: with E_rec = E, the error against the
    # recorded light is the error against the truth, dark cells included
    dark = truth.copy()
    dark[0, 0, 0] = 0.0
    c = compare_recorded(RecordedPlane(dark, noise=0.0, spp=1), dark, est)
    assert c["rel_l2_recorded"] == pytest.approx(plane_error(est, dark), rel=1e-15)
    assert c["rel_l2_fully_recorded"] == pytest.approx(plane_error(est, dark), rel=1e-15)


def test_evaluate_recorded(tmp_path):
    model = tmp_path / "m.exr"
    r = CliRunner().invoke(main, ["-q", "process", str(DISK), "-o", str(model)])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(main, ["evaluate", str(model), "-z", "1.0", "--truth", str(DISK), "--recorded",
                                  "--json", "-o", str(tmp_path / "e.exr")])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert abs(out["recorded_fraction"] - 1.0) <= 3 * out["recorded_noise"]
    # everything recorded: the error on the fully recorded cells is the error
    assert out["fully_recorded_cells"] == out["plane_cells"] == out["cells"][0] * out["cells"][1]
    assert out["rel_l2_fully_recorded"] == pytest.approx(out["rel_l2"], rel=1e-12)
    # the model against the recorded light differs from the error by E_rec's noise at most
    assert abs(out["rel_l2_recorded"] - out["rel_l2"]) <= 3 * out["recorded_noise"]


def test_recorded_needs_a_truth():
    r = CliRunner().invoke(main, ["evaluate", str(DISK / "none.exr"), "-z", "1", "--recorded"])
    assert r.exit_code == 2
    assert "--recorded" in r.stderr and len(r.stderr.strip().splitlines()) == 1
