"""process + evaluate on simulated datasets (setup A)."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import nearfield
from nearfield import io
from nearfield.acquire.config import load_config
from nearfield.acquire.simulate import simulate
from nearfield.app.cli import main
from nearfield.process.evaluate import evaluate_plane
from nearfield.process.pipeline import process_dataset

ROOT = Path(__file__).resolve().parents[2]
COMMITTED = ROOT / "datasets_synthetic"


@pytest.fixture(scope="module")
def disk(tmp_path_factory):
    """A Lambertian disk through a 7×7 bell grid (h = 8 mm), 64² pixels of 4 mm, 256 spp."""
    cfg = load_config(ROOT / "configs" / "lambertian_disk_A.ci.toml",
                      ["grid.n_u=7", "grid.n_v=7", "grid.h=0.008", "simulation.spp=256",
                       "sensor.n_s=64", "sensor.n_t=64", "sensor.pitch=0.004",
                       "evaluation.planes=[0.105, 1.0]", "evaluation.cells=16"])
    folder = tmp_path_factory.mktemp("disk") / "ds"
    simulate(cfg, folder)
    res = process_dataset(folder)
    return cfg, folder, res


def test_lambertian_disk_model_matches_truth_where_the_window_sees(disk):
    cfg, folder, res = disk
    for z in (0.105, 1.0):
        ev = evaluate_plane(res.model, z, truth=folder)
        # 2 % on the region the acquisition records completely (the truth planes)
        assert ev.rel_l2 < 0.02, (z, ev.rel_l2)


def test_model_file_and_report_are_written(disk):
    cfg, folder, res = disk
    m = nearfield.load_model(res.model_path)
    np.testing.assert_array_equal(m.coefficients, res.model.coefficients.astype(np.float32))
    rep = io.read_json(res.report_path)
    assert rep["setup"] == "A" and len(rep["flux_W"]) == 3
    # the flux of the model is the measured flux: ≤ the disk's total π·L·A, and most of it
    total = np.pi * 1.0 * np.pi * cfg.source.radius ** 2
    assert 0.5 * total < rep["flux_W"][0] <= total * 1.01
    assert 0 < rep["negative_coefficients"]["fraction"] < 1


def test_exact_and_shift_invariant_models_differ_and_both_evaluate(disk):
    cfg, folder, res = disk
    si = res.model.to_shift_invariant()
    e_exact = evaluate_plane(res.model, 1.0, truth=folder).rel_l2
    e_si = evaluate_plane(si, 1.0, truth=folder).rel_l2
    assert e_exact < 0.02 and e_si != e_exact


def test_cli_process_and_evaluate(tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(COMMITTED / "lambertian_disk_A", ds)
    r = CliRunner().invoke(main, ["process", str(ds), "-o", str(tmp_path / "m.exr")])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "m.exr").is_file() and (tmp_path / "m.report.json").is_file()
    r = CliRunner().invoke(main, ["evaluate", str(tmp_path / "m.exr"), "-z", "1.0", "--truth", str(ds),
                                  "-o", str(tmp_path / "e.exr")])
    assert r.exit_code == 0, r.output
    last = r.output.strip().splitlines()[-1]
    assert last.startswith("relative L2 error") and float(last.split()[-1].rstrip("%")) < 5
    for f in ("e.exr", "e.png", "e_truth.exr", "e_error.exr", "e_error.png"):
        assert (tmp_path / f).is_file()
    r = CliRunner().invoke(main, ["evaluate", str(tmp_path / "m.exr"), "-z", "0.3"])
    assert r.exit_code == 0 and "irradiance" in r.output


def _broken(tmp_path, how):
    ds = tmp_path / "ds"
    shutil.copytree(COMMITTED / "lambertian_disk_A", ds)
    f = ds / "images" / "pos_01_02_negative.exr"
    if how == "missing":
        f.unlink()
    elif how == "nan":
        img = io.read_image(f)
        img[3, 4, 1] = np.nan
        io.write_image(f, img, allow_non_finite=True)
    elif how == "size":
        io.write_image(f, np.zeros((5, 7, 3), np.float32))
    return ds, f.name


@pytest.mark.parametrize("how", ["missing", "nan", "size"])
def test_bad_input_gives_one_line_naming_the_file_and_writes_nothing(tmp_path, how):
    ds, name = _broken(tmp_path, how)
    r = CliRunner().invoke(main, ["process", str(ds)])
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and name in lines[0], r.output
    assert not (ds / "model.exr").exists() and not (ds / "model.report.json").exists()


@pytest.mark.parametrize("name, bound", [("lambertian_disk_B", 0.03), ("led_cluster_B", 0.06)])
def test_setup_b_committed_dataset_processes_to_an_accurate_model(tmp_path, name, bound):
    """Camera photos → screen radiance → M cells → coefficients; judged on the truth planes
    beyond M (the near-S plane is limited by the coarse ci grid, see the issue notes)."""
    ds = tmp_path / name
    shutil.copytree(COMMITTED / name, ds)
    res = process_dataset(ds)
    cal = res.report["calibration"]
    assert cal["homography_rms_px"] < 1.0
    planes = nearfield.load_dataset(ds).truth["planes"]
    for p in planes[1:]:
        err = evaluate_plane(res.model, p["z"], truth=ds).rel_l2
        assert err < bound, (p["z"], err)


def test_setup_b_brackets_noise_and_vignetting(tmp_path):
    """The projector's B ci dataset: LDR brackets through an sRGB response, noise, dark
    frames, vignetting + flat field. Its error at M (z = 0.11 m) stays within 2.5 points of
    the same source through an ideal setup A of the same size."""
    ds = tmp_path / "b"
    shutil.copytree(COMMITTED / "slide_projector_B", ds)
    res = process_dataset(ds)
    assert res.report["saturated_pixels"] >= 0 and "homography_rms_px" in res.report["calibration"]
    err_b = evaluate_plane(res.model, 0.11, truth=ds).rel_l2
    cfg = load_config(ROOT / "configs" / "slide_projector_A.ci.toml",
                      ["grid.n_u=5", "grid.n_v=5", "grid.h=0.012", "evaluation.planes=[0.11]"])
    a = tmp_path / "a"
    simulate(cfg, a)
    err_a = evaluate_plane(process_dataset(a).model, 0.11, truth=a).rel_l2
    assert err_b < err_a + 0.025, (err_a, err_b)


def test_all_saturated_brackets_are_refused(tmp_path):
    ds = tmp_path / "b"
    shutil.copytree(COMMITTED / "slide_projector_B", ds)
    for f in (ds / "images").glob("pos_02_02_positive_e*.png"):
        img = io.read_image(f)
        io.write_image(f, np.full_like(img, np.iinfo(img.dtype).max))
    r = CliRunner().invoke(main, ["process", str(ds)])
    assert r.exit_code == 2 and "pos_02_02_positive" in r.output and len(r.output.strip().splitlines()) == 1
    assert not (ds / "model.exr").exists()


@pytest.mark.slow
def test_setup_b_every_camera_effect_costs_at_most_two_points(tmp_path):
    """Issue 4: LDR brackets, noise, vignetting, lens distortion (ChArUco intrinsics), off-axis
    camera — the model's error stays within 2 percentage points of an ideal setup B."""
    base = ["grid.n_u=5", "grid.n_v=5", "grid.h=0.012", "screen.n_s=48", "screen.n_t=48", "screen.pitch=0.011",
            "camera.width=480", "camera.height=360", "camera.charuco_views=8", "simulation.spp=16",
            "simulation.truth_spp=64", "evaluation.planes=[0.11]", "evaluation.cells=16"]
    ideal = base + ["effects.exposure_brackets=false", "effects.sensor_noise=false",
                    "effects.camera_vignetting=false", "effects.camera_distortion=false"]
    errs = {}
    for name, over in (("full", base), ("ideal", ideal)):
        cfg = load_config(ROOT / "configs" / "slide_projector_B.toml", over)
        simulate(cfg, tmp_path / name)
        res = process_dataset(tmp_path / name)
        errs[name] = evaluate_plane(res.model, 0.11, truth=tmp_path / name).rel_l2
        if name == "full":
            cal = res.report["calibration"]
            assert cal["reprojection_rms_px"] < 1.0 and cal["homography_rms_px"] < 1.0
    assert errs["full"] < errs["ideal"] + 0.02, errs


def test_tilted_plane_follows_the_cosine_law(disk):
    """At 1 m from a 2 cm disk the light arrives from ±1°: tilting the wall by α scales the
    irradiance at its centre by cos α (to ~1e-3), and the plane must face the source."""
    from nearfield.process.evaluate import evaluate_tilted
    cfg, folder, res = disk
    flat = evaluate_tilted(res.model, (0, 0, 1.0), (0, 0, -1), size=0.02, resolution=3).irradiance[1, 1]
    a = np.radians(30)
    tilt = evaluate_tilted(res.model, (0, 0, 1.0), (np.sin(a), 0, -np.cos(a)), size=0.02,
                           resolution=3).irradiance[1, 1]
    np.testing.assert_allclose(tilt / flat, np.cos(a), rtol=2e-3)
    with pytest.raises(nearfield.NearfieldError, match="face the source"):
        evaluate_tilted(res.model, (0, 0, 1.0), (0, 0, 1), size=0.1)


def test_setup_b_noise_estimate_follows_the_shot_noise_model(tmp_path):
    import json
    ds = tmp_path / "b"
    shutil.copytree(COMMITTED / "slide_projector_B", ds)
    n1 = process_dataset(ds).report["noise"]
    assert n1["coefficient_std"] > 0 and 0 < n1["relative_rms"] < 0.2
    man = json.loads((ds / "dataset.json").read_text())
    man["camera"]["shot_noise_gain"] /= 16          # 16× fewer electrons per signal unit
    (ds / "dataset.json").write_text(json.dumps(man))
    n2 = process_dataset(ds).report["noise"]
    # shot-limited cells: σ grows ≤ 4× (read noise does not change)
    assert 1.5 < n2["relative_rms"] / n1["relative_rms"] <= 4.0 + 1e-9


def _view_factor_rect(x0, x1, y0, y1, d):
    """View factor from a point (origin, facing +z) to the parallel rectangle [x0,x1]×[y0,y1]
    at distance d: signed sum of corner rectangles (Howell's catalogue, case B-3)."""
    def corner(a, b):
        A, B = a / d, b / d
        sa, sb = np.sqrt(1 + A * A), np.sqrt(1 + B * B)
        return np.sign(a) * np.sign(b) * (np.abs(A) / sa * np.arctan(np.abs(B) / sa)
                                          + np.abs(B) / sb * np.arctan(np.abs(A) / sb)) / (2 * np.pi)
    return corner(x1, y1) - corner(x0, y1) - corner(x1, y0) + corner(x0, y0)


@pytest.mark.slow   # ~50 s (7×7 positions of 32² pixels); the flux identity of a model is in tests/core/test_irradiance.py
def test_flux_equals_the_truth_flux_through_the_window(tmp_path):
    """S on the disk (z_S = 0): every ray through y leaves the disk at y, so the flux the
    acquisition records is Σ_ij ∫_disk D_ij(y)·πL·F_ij(y) dA — D the 2D dual (unit grid),
    F_ij the view factor from y to the sensor of position ij (closed form). model.flux()
    must give it within 1 %."""
    from nearfield.acquire.simulate import Acquisition
    cfg = load_config(ROOT / "configs" / "lambertian_disk_A.ci.toml",
                      ["setup.z_s=0.0", "grid.n_u=7", "grid.n_v=7", "grid.h=0.008", "sensor.n_s=32",
                       "sensor.n_t=32", "sensor.pitch=0.008", "evaluation.planes=[0.5]", "evaluation.cells=4"])
    simulate(cfg, tmp_path / "ds")
    flux = process_dataset(tmp_path / "ds").model.flux()
    acq = Acquisition(cfg)
    src, g, px = cfg.source, cfg.grid, acq.geometry.pixels
    x, w = np.polynomial.legendre.leggauss(64)
    r = 0.5 * src.radius * (x + 1)
    wr = 0.5 * src.radius * w * r
    a = np.pi * (x + 1)
    wa = np.pi * w
    R, A = np.meshgrid(r, a, indexing="ij")
    W = np.outer(wr, wa)
    U, V = R * np.cos(A), R * np.sin(A)
    total = 0.0
    for i in range(g.n_u):
        for j in range(g.n_v):
            sf = acq.split(i, j)
            cu, cv = g.centre(i, j)
            D = sf.dual_value((U - cu) / g.h_u, (V - cv) / g.h_v)
            es, et = px.edges_s(i, j), px.edges_t(i, j)
            F = _view_factor_rect(es[0] - U, es[-1] - U, et[0] - V, et[-1] - V, cfg.setup.d)
            total += np.sum(W * D * np.pi * F)
    truth = total * np.asarray(src.radiance)
    np.testing.assert_allclose(flux, truth, rtol=0.01)


def test_setup_a_noise_estimate_matches_repeated_shots(tmp_path):
    """Two noisy recordings of the same light (Poisson shot noise + Gaussian read noise, dark
    frames in the manifest): the spread of their coefficients matches the reported σ."""
    import json
    src = tmp_path / "clean"
    shutil.copytree(COMMITTED / "lambertian_disk_A", src)
    g, sr = 2e5, 2e-5
    Ls = []
    for k in range(2):
        ds = tmp_path / f"noisy{k}"
        shutil.copytree(src, ds)
        rng = np.random.default_rng(100 + k)
        man = json.loads((ds / "dataset.json").read_text())
        for e in man["images"]:
            f = ds / e["file"]
            img = io.read_image(f).astype(np.float64)
            noisy = rng.poisson(np.maximum(img, 0) * g) / g + rng.normal(0, sr, img.shape)
            io.write_image(f, noisy.astype(np.float32))
        shape = io.read_image(ds / man["images"][0]["file"]).shape
        man.setdefault("calibration", {})["dark"] = []
        for n in range(4):
            name = f"calibration/dark_{n}.exr"
            io.write_image(ds / name, rng.normal(0, sr, shape).astype(np.float32))
            man["calibration"]["dark"].append({"file": name, "exposure": 1.0})
        man["sensor"]["shot_noise_gain"] = g
        (ds / "dataset.json").write_text(json.dumps(man))
        res = process_dataset(ds)
        Ls.append(res.model.coefficients.astype(np.float64))
        noise = res.report["noise"]
    m = np.abs(0.5 * (Ls[0] + Ls[1]))
    keep = m >= 0.05 * m.max()
    measured = float(np.sqrt(np.mean((((Ls[0] - Ls[1]) / np.sqrt(2))[keep] / m[keep]) ** 2)))
    assert 0.75 < measured / noise["relative_rms"] < 1.33, (measured, noise)
