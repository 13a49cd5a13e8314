"""The real-rig path: photos + rig.toml + captures.csv → ``dataset init`` → ``process``.

The simulator's ``--as-photos`` output is what a rig leaves on disk (camera files with their
exposure metadata, no dataset.json, no truth); turned into a dataset by ``dataset init`` and
processed it must give the model that processing the simulated dataset directly gives: to
float rounding once the 16-bit quantisation of the exported counts is accounted for (setup
A), to the float32 rounding of the flat shot's exposure in its EXR header (setup B: the
camera's own codes are exported losslessly and the calibration is recomputed from the same
shots)."""
from __future__ import annotations

import csv
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from nearfield import io
from nearfield.acquire.config import load_config
from nearfield.acquire.photos import write_photos
from nearfield.acquire.simulate import simulate
from nearfield.app.cli import main
from nearfield.camera import SensorResponse
from nearfield.errors import ConfigError
from nearfield.modelfile import load_model
from nearfield.process.ingest import init_dataset
from nearfield.process.pipeline import process_dataset
from nearfield.rig import read_captures, read_rig

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs"
COMMITTED = ROOT / "datasets_synthetic"

# setup B at the smallest camera whose ChArUco views are found in every shot (160×120 finds
# none of the 6), with 16-bit LDR brackets, lens distortion, vignetting and sensor noise
# (dark frames) on
B_SETTINGS = ["grid.n_u=3", "grid.n_v=3", "grid.h=0.02", "effects.exposure_brackets=true",
              "effects.camera_distortion=true", "effects.camera_vignetting=true", "effects.sensor_noise=true",
              "camera.charuco_views=6",
              "camera.exposures=[0.25, 1.0, 4.0]", "camera.response.bit_depth=16", "camera.width=240",
              "camera.height=180", "simulation.spp=16", "simulation.truth_spp=16",
              "simulation.truth_noise=0.05", "evaluation.cells=4"]


def _rel_max(a, b) -> float:
    b = np.asarray(b, np.float64)
    return float(np.max(np.abs(np.asarray(a, np.float64) - b)) / np.max(np.abs(b)))


def _dequantised(dataset: Path, photos: Path, out: Path) -> Path:
    """A copy of the simulated ``dataset`` whose images hold what the exported counts mean,
    (counts − black_level)·scale as float32: processing it and processing the photos differ
    only by float32 rounding, so the comparison isolates what ``dataset init`` does."""
    shutil.copytree(dataset, out)
    s = read_rig(photos / "rig.toml").sensor
    for f in (out / "images").glob("*.exr"):
        counts = io.read_image(photos / "photos" / f"{f.stem}.tif").astype(np.float64)
        io.write_image(f, ((counts - s["black_level"]) * s["scale"]).astype(np.float32),
                       attributes=io.read_image_metadata(f))
    return out


# float32 holds the dequantised pixels to 2⁻²⁴ ≈ 6e-8 relative; processing sums a few dozen
# of them per coefficient with split-filter weights (s⁺ + s⁻)/(s⁺ − s⁻) ≈ 1.4: 1e-6 of the
# peak coefficient is far above that rounding and far below the 16-bit quantisation (8e-6)
ROUND_OFF = 1e-6


# --------------------------------------------------------------------------------------
# setup A: the committed lambertian_disk_A dataset as photographs
# --------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def photos_a(tmp_path_factory):
    base = tmp_path_factory.mktemp("photos_a")
    cfg = load_config(COMMITTED / "lambertian_disk_A" / "config.toml")
    return write_photos(COMMITTED / "lambertian_disk_A", base / "photos", cfg)


def test_photos_are_what_a_rig_leaves(photos_a):
    names = {p.relative_to(photos_a).as_posix() for p in photos_a.rglob("*") if p.is_file()}
    assert {"rig.toml", "captures.csv"} <= names
    assert not any(n.endswith("dataset.json") or n.startswith("truth") for n in names)
    img, tags = io.read_image_and_attributes(photos_a / "photos" / "pos_02_02_positive.tif",
                                             ("nearfield:position", "ExposureTime"))
    assert img.dtype == np.uint16
    assert "nearfield:position" not in tags            # a camera writes no filter position
    assert io.camera_metadata(photos_a / "photos" / "pos_02_02_positive.tif").exposure_s == 1.0
    rows = read_captures(photos_a / "captures.csv")
    assert len(rows) == 50 and all(r.exposure is None for r in rows)   # exposures come from the files


def test_setup_a_round_trip_matches_the_simulated_dataset(photos_a, tmp_path):
    res = init_dataset(photos_a / "rig.toml", photos_a / "captures.csv", tmp_path / "ds")
    assert res.images == 50
    out = process_dataset(tmp_path / "ds", tmp_path / "m.exr")
    ref = process_dataset(_dequantised(COMMITTED / "lambertian_disk_A", photos_a, tmp_path / "q"),
                          tmp_path / "q.exr")
    assert _rel_max(out.model.coefficients, ref.model.coefficients) < ROUND_OFF
    assert out.report["saturated_pixels"] == 0


def test_integer_photos_without_a_scale_are_refused_in_one_line(photos_a, tmp_path):
    rig = (photos_a / "rig.toml").read_text()
    bad = tmp_path / "photos"
    shutil.copytree(photos_a, bad)
    (bad / "rig.toml").write_text("\n".join(l for l in rig.splitlines() if not l.startswith("scale")) + "\n")
    with pytest.raises(ConfigError, match=r"sensor\.scale.*integer counts") as e:
        init_dataset(bad / "rig.toml", bad / "captures.csv", tmp_path / "ds")
    assert "\n" not in str(e.value)
    assert not (tmp_path / "ds").exists()


def test_a_disagreeing_exposure_is_an_error(photos_a, tmp_path):
    bad = tmp_path / "photos"
    shutil.copytree(photos_a, bad)
    lines = (bad / "captures.csv").read_text().splitlines()
    head = lines[0].split(",")
    cells = lines[5].split(",")
    cells[head.index("exposure")] = "0.5"                  # the file says 1 s
    lines[5] = ",".join(cells)
    (bad / "captures.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(ConfigError, match=r"line 6 .*exposure 0\.5 in the table but 1 in the file"):
        init_dataset(bad / "rig.toml", bad / "captures.csv", tmp_path / "ds")


def test_saturation_comes_from_the_bit_depth(photos_a, tmp_path):
    """Nobody declares a saturation level: pixels at the 16-bit maximum are still counted."""
    bad = tmp_path / "photos"
    shutil.copytree(photos_a, bad)
    f = bad / "photos" / "pos_02_02_positive.tif"
    img = io.read_image(f)
    img[:3, :2] = 65535
    io.write_image(f, img, attributes={"ExposureTime": 1.0})
    init_dataset(bad / "rig.toml", bad / "captures.csv", tmp_path / "ds")
    rep = process_dataset(tmp_path / "ds", tmp_path / "m.exr").report
    assert rep["saturated_pixels"] == 3 * 2 * img.shape[2]


def test_setup_a_refuses_two_rows_of_one_image(photos_a, tmp_path):
    bad = tmp_path / "photos"
    shutil.copytree(photos_a, bad)
    io.write_image(bad / "photos" / "again.tif", io.read_image(bad / "photos" / "pos_01_01_negative.tif"),
                   attributes={"ExposureTime": 2.0})              # a second exposure of one image
    with open(bad / "captures.csv", "a") as f:
        f.write("photos/again.tif,position,1,1,negative,,\n")
    with pytest.raises(ConfigError, match=r"position \(1, 1\) negative has 2 rows"):
        init_dataset(bad / "rig.toml", bad / "captures.csv", tmp_path / "ds")


def test_missing_position_and_unknown_keys_are_named(photos_a, tmp_path):
    bad = tmp_path / "photos"
    shutil.copytree(photos_a, bad)
    lines = (bad / "captures.csv").read_text().splitlines()
    (bad / "captures.csv").write_text("\n".join(l for l in lines if "pos_03_01_negative" not in l) + "\n")
    with pytest.raises(ConfigError, match=r"no capture of position \(3, 1\) negative"):
        init_dataset(bad / "rig.toml", bad / "captures.csv", tmp_path / "ds")
    (bad / "rig.toml").write_text((photos_a / "rig.toml").read_text() + "\n[extra]\nx = 1\n")
    with pytest.raises(ConfigError, match=r"rig\.toml: extra: unknown key"):
        read_rig(bad / "rig.toml")


def test_cli_as_photos_then_dataset_init(tmp_path):
    """The whole real path through the command line on a tiny setup-A rig: --as-photos,
    dataset init, process; the same seed as a direct simulation gives the same model."""
    sets = ["grid.n_u=3", "grid.n_v=3", "grid.h=0.02", "sensor.n_s=8", "sensor.n_t=8", "sensor.pitch=0.02",
            "simulation.spp=4", "simulation.truth_spp=16", "simulation.truth_noise=0.2", "evaluation.cells=4",
            "evaluation.planes=[1.0]"]
    args = [x for s in sets for x in ("--set", s)]
    cfg = CONFIGS / "lambertian_disk_A.ci.toml"
    r = CliRunner().invoke(main, ["simulate-acquire", str(cfg), "-o", str(tmp_path / "p"), "--as-photos", *args])
    assert r.exit_code == 0, r.output
    assert not (tmp_path / "p.simulation").exists() and not (tmp_path / "p" / "dataset.json").exists()
    r = CliRunner().invoke(main, ["dataset", "init", str(tmp_path / "p" / "rig.toml"),
                                  str(tmp_path / "p" / "captures.csv"), "-o", str(tmp_path / "ds")])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(main, ["process", str(tmp_path / "ds"), "-o", str(tmp_path / "m.exr")])
    assert r.exit_code == 0, r.output
    simulate(load_config(cfg, sets), tmp_path / "direct")
    direct = process_dataset(_dequantised(tmp_path / "direct", tmp_path / "p", tmp_path / "q"),
                             tmp_path / "direct.exr").model
    assert _rel_max(load_model(tmp_path / "m.exr").coefficients, direct.coefficients) < ROUND_OFF
    r = CliRunner().invoke(main, ["dataset", "init", str(tmp_path / "p" / "rig.toml"),
                                  str(tmp_path / "p" / "captures.csv"), "-o", str(tmp_path / "ds")])
    assert r.exit_code == 2 and "not empty" in r.output


# --------------------------------------------------------------------------------------
# setup B: LDR brackets, distortion (ChArUco), vignetting (flat), registration markers
# --------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def simulated_b(tmp_path_factory):
    base = tmp_path_factory.mktemp("sim_b")
    cfg = load_config(CONFIGS / "lambertian_disk_B.ci.toml", B_SETTINGS)
    simulate(cfg, base / "ds")
    photos = write_photos(base / "ds", base / "photos", cfg)
    return base / "ds", photos


def test_setup_b_round_trip_matches_the_simulated_dataset(simulated_b, tmp_path):
    ds, photos = simulated_b
    with open(photos / "captures.csv", newline="") as f:
        roles = [r["role"] for r in csv.DictReader(f)]
    assert {"position", "dark", "flat", "charuco", "registration"} == set(roles)
    init_dataset(photos / "rig.toml", photos / "captures.csv", tmp_path / "ds")
    a = process_dataset(ds, tmp_path / "direct.exr")
    b = process_dataset(tmp_path / "ds", tmp_path / "photos.exr")
    assert a.report["calibration"]["reprojection_rms_px"] < 0.5       # the board was found
    assert b.report["calibration"]["reprojection_rms_px"] == a.report["calibration"]["reprojection_rms_px"]
    # the same codes and the same calibration shots; the one number that changes is the flat
    # shot's exposure, which travels in the EXR header's float32 expTime (2⁻²⁴ relative) and
    # scales the whole model through the flat-field gain
    assert _rel_max(b.model.coefficients, a.model.coefficients) < 2.0 ** -23


def test_setup_b_response_calibrated_from_brackets(simulated_b, tmp_path):
    """The camera curve calibrated from exposure brackets of a static scene (Debevec), as a
    person without the datasheet would shoot them: a grey ramp photographed at six exposures
    one stop apart through the camera's own 16-bit curve. The report gives the fit's
    residual; the model stays within the calibration's own error of the datasheet-curve
    model."""
    ds, photos = simulated_b
    shoot = tmp_path / "photos"
    shutil.copytree(photos, shoot)
    rig = read_rig(shoot / "rig.toml")
    camera = SensorResponse(**rig.camera["response"])
    h, w = io.read_image(shoot / "photos" / "registration.tif").shape[:2]
    ramp = np.broadcast_to(np.geomspace(1e-3, 1.0, w)[None, :, None], (h, w, 3))
    with open(shoot / "captures.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    for n, t in enumerate(0.5 ** np.arange(6)):
        name = f"photos/response_{n}.tif"
        codes = camera.encode(np.minimum(ramp * t * camera.full_well * 4, camera.full_well))
        io.write_image(shoot / name, codes, attributes={"ExposureTime": float(t)})
        rows.append({"file": name, "role": "response"})
    with open(shoot / "captures.csv", "w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=["file", "role", "i", "j", "sign", "exposure", "gain"])
        wr.writeheader()
        wr.writerows(rows)
    text = (shoot / "rig.toml").read_text().replace("[camera]\n", '[camera]\nresponse_method = "debevec"\n')
    (shoot / "rig.toml").write_text(text)
    init_dataset(shoot / "rig.toml", shoot / "captures.csv", tmp_path / "ds")
    cal = process_dataset(tmp_path / "ds", tmp_path / "cal.exr")
    ref = process_dataset(ds, tmp_path / "ref.exr")
    resp = cal.report["calibration"]["response"]
    assert resp["method"] == "debevec" and resp["brackets"] == 6 and resp["absolute"]
    # noise-free 16-bit codes of a linear curve: the knot fit recovers it to ~0.2 % over the
    # codes (tests/process/test_response.py) and to ≤ 1 % at the lowest ones, where the dark
    # parts of the split images lie; the model, linear in the curve, moves by no more than that
    err = float(np.linalg.norm(cal.model.coefficients - ref.model.coefficients)
                / np.linalg.norm(ref.model.coefficients))
    assert resp["residual_log_rms"] < 0.01 and err < 0.01, (resp, err)
