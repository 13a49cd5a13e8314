"""simulate-acquire end to end: physics of the images, split filters, determinism, resume,
and one-line errors for bad configs."""
from __future__ import annotations

import copy
import json
import shutil
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import nearfield
from nearfield import io
from nearfield.acquire.config import parse_config
from nearfield.acquire.simulate import JOURNAL, Acquisition, simulate
from nearfield.acquire.transmittance import FilterTransmittance
from nearfield.app.cli import main
from nearfield.filters import SplitFilter

DISK_A = {
    "source": {"type": "lambertian_disk", "radius": 0.01, "radiance": [1.0, 0.5, 0.25]},
    "setup": {"kind": "A", "z_s": 0.01, "d": 0.05},
    "grid": {"n_u": 3, "n_v": 3, "h": 0.01},
    "filter": {"basis": "bell", "dual_kind": "shift_invariant", "split": True},
    "sensor": {"n_s": 10, "n_t": 8, "pitch": 0.006},
    "simulation": {"spp": 256, "seed": 3, "truth_spp": 64},
    "evaluation": {"planes": [0.05], "cells": 9},
}


def config(over=None, base=DISK_A):
    data = copy.deepcopy(base)
    for k, v in (over or {}).items():
        data.setdefault(k, {}).update(v)
    return parse_config(data, "test.toml")


def gauss(n, a, b):
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (a + b) + 0.5 * (b - a) * x, 0.5 * (b - a) * w


def quadrature_image(cfg, acq, i, j, sign):
    """Independent quadrature of the measurement integral for a Lambertian disk:
    (1/A_px) ∫_px ∫_disk t(y(p, x))·L·cosθ_p cosθ_x / |x − p|² dA_p dA_x, polar Gauss on the
    disk (smooth there), 3×3 Gauss per pixel, the filter evaluated by its numpy reference."""
    src = cfg.source
    t = acq.transmittance(i, j, sign)
    rr, wr = gauss(48, 0.0, src.radius)
    aa, wa = gauss(96, 0.0, 2 * math.pi)
    R, A = np.meshgrid(rr, aa, indexing="ij")
    W = np.outer(wr, wa) * R
    px_, py_ = (R * np.cos(A)).ravel(), (R * np.sin(A)).ravel()
    W = W.ravel()
    px = acq.geometry.pixels
    s_edges, t_edges = px.edges_s(i, j), px.edges_t(i, j)
    zs, zm = cfg.setup.z_s, cfg.z_m
    out = np.zeros((px.n_t, px.n_s))
    for l in range(px.n_t):
        ys, wy = gauss(3, t_edges[l], t_edges[l + 1])
        for k in range(px.n_s):
            xs, wx = gauss(3, s_edges[k], s_edges[k + 1])
            acc = 0.0
            for x, wxx in zip(xs, wx):
                for y, wyy in zip(ys, wy):
                    dx, dy, dz = x - px_, y - py_, zm - src.z
                    r2 = dx * dx + dy * dy + dz * dz
                    cos = dz / np.sqrt(r2)
                    sfrac = (zs - src.z) / dz
                    tu, tv = px_ + dx * sfrac, py_ + dy * sfrac
                    acc += wxx * wyy * np.sum(W * t.value(tu, tv) * cos * cos / r2)
            out[l, k] = acc / (px.pitch_s * px.pitch_t)
    return out[..., None] * np.asarray(src.radiance)


@pytest.fixture(scope="module")
def disk_run(tmp_path_factory):
    cfg = config()
    folder = tmp_path_factory.mktemp("disk") / "ds"
    res = simulate(cfg, folder)
    return cfg, folder, res


def test_setup_a_lambertian_disk_matches_independent_quadrature(disk_run):
    cfg, folder, _ = disk_run
    acq = Acquisition(cfg)
    ds = nearfield.load_dataset(folder)
    from nearfield.seeds import image_seed
    z2 = []
    for (i, j, sign) in [(1, 1, "positive"), (1, 1, "negative"), (0, 2, "positive")]:
        img = ds.read(ds.entry(i, j, sign)).astype(np.float64) / ds.entry(i, j, sign).exposures[0]
        est = acq.irradiance(acq.sensor_receiver(i, j), acq.transmittance(i, j, sign),
                             image_seed(cfg.simulation.seed, i, j, sign))
        px = acq.geometry.pixels
        mean = est.mean.reshape(px.n_t, px.n_s, 3)
        np.testing.assert_allclose(img, mean, rtol=2e-7, atol=1e-30)     # the file is the estimate
        ref = quadrature_image(cfg, acq, i, j, sign)
        se = est.stderr.reshape(px.n_t, px.n_s, 3)
        lit = ref > 0.05 * ref.max()
        z = (img - ref)[lit] / np.maximum(se[lit], 1e-300)
        z2.append(z)
        # the quadrature error (48×96 polar Gauss over kinked filters) is ≪ the MC noise
        assert np.abs(z).max() < 6.0, (i, j, sign, np.abs(z).max())
    z = np.concatenate(z2)
    # stderr is conservative for stratified samples: an unbiased estimator keeps RMS(z) ≲ 1
    assert np.sqrt(np.mean(z ** 2)) < 1.5


def test_rect_window_reaches_the_estimator_and_matches_the_quadrature(disk_run, tmp_path):
    """simulation.window = "rect" (exact separable |t| inside each pixel's footprint) through
    the whole simulate: a different estimate of the same integral — its images differ from
    the default's bit for bit yet agree with the independent quadrature within their noise —
    and the resolved config records the choice."""
    cfg_tile, folder_tile, _ = disk_run
    cfg = config({"simulation": {"window": "rect"}})
    folder = tmp_path / "rect"
    simulate(cfg, folder)
    assert 'window = "rect"' in (folder / "config.toml").read_text()
    acq = Acquisition(cfg)
    ds, ds_tile = nearfield.load_dataset(folder), nearfield.load_dataset(folder_tile)
    from nearfield.seeds import image_seed
    z2 = []
    for (i, j, sign) in [(1, 1, "positive"), (1, 1, "negative"), (0, 2, "positive")]:
        e = ds.entry(i, j, sign)
        img = ds.read(e).astype(np.float64) / e.exposures[0]
        assert not np.array_equal(img, ds_tile.read(ds_tile.entry(i, j, sign)).astype(np.float64)
                                  / e.exposures[0])
        est = acq.irradiance(acq.sensor_receiver(i, j), acq.transmittance(i, j, sign),
                             image_seed(cfg.simulation.seed, i, j, sign))
        px = acq.geometry.pixels
        ref = quadrature_image(cfg, acq, i, j, sign)
        se = est.stderr.reshape(px.n_t, px.n_s, 3)
        lit = ref > 0.05 * ref.max()
        z2.append((img - ref)[lit] / np.maximum(se[lit], 1e-300))
    z = np.concatenate(z2)
    assert np.abs(z).max() < 6.0 and np.sqrt(np.mean(z ** 2)) < 1.5


def test_split_images_combine_to_the_signed_filter(disk_run):
    """E = (max⁺E⁺ − max⁻E⁻)/h² from the dataset's split images equals simulating the signed
    dual directly (a test-only path: no slide can print it). Noise is measured, not assumed:
    stratified samples beat the variance-based standard error, so the tolerance comes from
    the spread between two independent seeds of each estimate."""
    cfg, folder, _ = disk_run
    acq = Acquisition(cfg)
    g = cfg.grid
    i, j = 1, 1
    ds = nearfield.load_dataset(folder)
    sp, sn = ds.filter["scales"][i][j]
    rec = acq.sensor_receiver(i, j)
    px = acq.geometry.pixels

    def run(sign, seed):
        t = acq.transmittance(i, j, sign) if sign != "signed" else FilterTransmittance.for_position(
            acq.split(i, j), "signed", g.centre(i, j), (g.h_u, g.h_v))
        return acq.irradiance(rec, t, seed).mean.reshape(px.n_t, px.n_s, 3)

    ep = ds.read(ds.entry(i, j, "positive")).astype(np.float64)
    en = ds.read(ds.entry(i, j, "negative")).astype(np.float64)
    combined = [SplitFilter.combine(ep, en, g.h_u, sp, sn),
                SplitFilter.combine(run("positive", 7), run("negative", 8), g.h_u, sp, sn)]
    direct = [run("signed", s) / g.h_u ** 2 for s in (11, 12)]
    lit = np.abs(direct[0]) > 0.05 * np.abs(direct[0]).max()
    rms = lambda x: float(np.sqrt(np.mean(x[lit] ** 2)))  # noqa: E731
    noise = math.sqrt(0.5 * rms(combined[0] - combined[1]) ** 2 + 0.5 * rms(direct[0] - direct[1]) ** 2)
    assert rms(combined[0] - direct[0]) < 3.0 * noise
    # the negative part matters: leaving it out is detected far outside the noise
    only_pos = SplitFilter.combine(ep, 0 * en, g.h_u, sp, sn)
    assert rms(only_pos - direct[0]) > 5.0 * noise


def test_truth_plane_meets_its_noise_target(disk_run):
    cfg, folder, _ = disk_run
    ds = nearfield.load_dataset(folder)
    plane = ds.truth["planes"][0]
    assert plane["noise"] <= cfg.simulation.truth_noise
    E = io.read_image(folder / plane["file"]).astype(np.float64)
    # on-axis point irradiance of a uniform Lambertian disk: π L r² / (r² + z²)
    n = plane["shape"][0]
    src = cfg.source
    xs = plane["origin"][0] + np.arange(n) * plane["pitch"][0]
    k = n // 2
    assert abs(xs[k]) < 1e-12                     # odd cell count: the centre cell is on the axis
    # on-axis point irradiance of a uniform Lambertian disk: π L r² / (r² + z²)
    z = plane["z"] - src.z
    exact = math.pi * np.asarray(src.radiance) * src.radius ** 2 / (src.radius ** 2 + z ** 2)
    np.testing.assert_allclose(E[k, k], exact, rtol=4 * cfg.simulation.truth_noise)


def test_same_seed_same_files_and_resume_after_interruption(tmp_path):
    cfg = config({"simulation": {"spp": 16, "truth_spp": 16, "truth_noise": 0.05},
                  "sensor": {"n_s": 6, "n_t": 6}})
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    simulate(cfg, a)
    simulate(cfg, b)
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert files and all((a / f).read_bytes() == (b / f).read_bytes() for f in files)

    seen_partial = []

    def interrupt_after_5(done, total):
        for p in c.rglob("*"):
            if p.is_file() and p.suffix == ".exr":
                if p.name.startswith(".") or ".tmp" in p.name:
                    seen_partial.append(p.name)
                else:
                    io.read_image(p)          # every visible image is complete
        if done == 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        simulate(cfg, c, progress=interrupt_after_5)
    assert not (c / "dataset.json").exists() and (c / JOURNAL).exists()
    assert not seen_partial
    assert not [p for p in c.rglob("*") if ".tmp" in p.name]
    with pytest.raises(nearfield.NearfieldError, match="--resume"):
        simulate(cfg, c)
    res = simulate(cfg, c, resume=True)
    assert res.skipped == 5 and res.computed == len(files) - 5 - 2   # dataset.json, config.toml
    assert all((a / f).read_bytes() == (c / f).read_bytes() for f in files)
    assert not (c / JOURNAL).exists()
    # a different config cannot resume this folder
    other = config({"simulation": {"spp": 36, "truth_spp": 16, "truth_noise": 0.05},
                    "sensor": {"n_s": 6, "n_t": 6}})
    with pytest.raises(nearfield.NearfieldError, match="different config"):
        simulate(other, c, resume=True)


def _cli(tmp_path, text, *args):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    r = CliRunner().invoke(main, ["simulate-acquire", str(p), "-o", str(tmp_path / "out"), *args])
    return r.exit_code, r.output


GOOD = """
[source]
type = "lambertian_disk"
radius = 0.01
[setup]
kind = "A"
z_s = 0.01
d = 0.05
[grid]
n_u = 3
n_v = 3
h = 0.01
[sensor]
n_s = 4
n_t = 4
pitch = 0.01
[simulation]
spp = 4
"""


@pytest.mark.parametrize("edit, key", [
    (("[grid]", "[grid]\ncolour = 3"), "grid.colour"),
    (("d = 0.05", "d = -0.05"), "setup.d"),
    (("n_u = 3", "n_u = 1"), "grid.n_u"),
    (("spp = 4", "spp = 0"), "simulation.spp"),
    (("z_s = 0.01", "z_s = -0.01"), "z_s"),
    (("[sensor]", "[sensor]\npitch_x = 1"), "sensor.pitch_x"),
    (("[setup]", "[effects]\nsparkle = true\n[setup]"), "effects.sparkle"),
    (("[setup]", "[effects]\nspectral = true\n[setup]"), "effects.spectral"),
])
def test_bad_configs_give_one_line_errors_naming_the_key(tmp_path, edit, key):
    code, out = _cli(tmp_path, GOOD.replace(*edit))
    assert code == 2, out
    lines = [ln for ln in out.strip().splitlines() if ln]
    assert len(lines) == 1 and lines[0].startswith("error: ") and key in lines[0], out
    assert not (tmp_path / "out").exists()


def test_explain_prints_the_plan_without_running(tmp_path):
    code, out = _cli(tmp_path, GOOD, "--explain")
    assert code == 0, out
    assert "estimator: direct" in out and "effects off" in out
    assert not (tmp_path / "out").exists()


def test_cli_runs_and_resume_of_a_finished_dataset_is_a_no_op(tmp_path):
    code, out = _cli(tmp_path, GOOD)
    assert code == 0, out
    ds = nearfield.load_dataset(tmp_path / "out")
    assert ds.setup == "A" and len(ds.images) == 18
    assert (tmp_path / "out" / "config.toml").is_file()
    code, out = _cli(tmp_path, GOOD, "--resume")
    assert code == 0 and "0 computed" in out
    code, out = _cli(tmp_path, GOOD)
    assert code == 2 and "already here" in out


def test_setup_b_default_plan_is_projection():
    from nearfield.acquire.config import load_config
    from nearfield.acquire.planner import make_plan
    root = Path(__file__).resolve().parents[2] / "configs"
    for name in ("slide_projector_B.ci.toml", "guide_B.toml", "lambertian_disk_B.ci.toml"):
        plan = make_plan(load_config(root / name, ["effects.camera_distortion=true"]))
        assert (plan.estimator, plan.camera) == ("direct", "projection"), name


@pytest.mark.slow
def test_setup_b_default_plan_is_projection_not_volpath(tmp_path, monkeypatch):
    """The minimal plan never touches the brute force (volpath equality: test_volpath.py);
    the default run checks the plan itself (test_setup_b_default_plan_is_projection) and
    simulates setup B with brackets and distortion in tests/process/test_ingest.py."""
    from nearfield.acquire import volpath
    from nearfield.acquire.config import load_config
    from nearfield.acquire.planner import make_plan

    def forbidden(*a, **k):
        raise AssertionError("the default setup-B plan must not path-trace the camera")
    monkeypatch.setattr(volpath, "render_setup_b", forbidden)
    monkeypatch.setattr(volpath, "setup_b_scene", forbidden)
    root = Path(__file__).resolve().parents[2] / "configs"
    cfg = load_config(root / "slide_projector_B.ci.toml",
                      ["grid.n_u=5", "grid.n_v=5", "camera.width=32", "camera.height=24",
                       "effects.camera_distortion=true",
                       "camera.charuco_views=2", "simulation.spp=4", "simulation.truth_spp=16",
                       "simulation.truth_noise=0.05", "evaluation.cells=8"])
    plan = make_plan(cfg)
    assert (plan.estimator, plan.camera) == ("direct", "projection")
    res = simulate(cfg, tmp_path / "b")
    ds = nearfield.load_dataset(tmp_path / "b")
    assert ds.setup == "B" and len(ds.images) == 50
    e = ds.entry(2, 2, "positive")
    assert e.bracketed and len(e.files) == len(cfg.camera.exposures)
    img = ds.read(e, 1)
    assert img.dtype == np.uint8 and img.shape == (24, 32, 3) and img.max() > 0
    cal = ds.extra["calibration"]
    assert {"dark", "flat", "charuco", "registration"} <= set(cal)
    assert len(cal["registration"]["markers"]) == 4
    c = cfg.camera
    shots = len(c.exposures) * c.dark_frames + 1 + c.charuco_views + 1     # dark, flat, ChArUco, markers
    assert res.computed == 50 + shots + len(ds.truth["planes"])
    assert len(list((tmp_path / "b" / "images").glob("*.png"))) == 50 * len(c.exposures)


def test_stray_light_plans_volpath():
    from nearfield.acquire.config import load_config
    from nearfield.acquire.planner import explain, make_plan
    root = Path(__file__).resolve().parents[2] / "configs"
    cfg = load_config(root / "lambertian_disk_B.ci.toml", ["effects.stray_light=true"])
    plan = make_plan(cfg)
    assert plan.estimator == "volpath" and plan.camera == "path traced"
    assert "stray_light" in explain(cfg, plan)
    with pytest.raises(nearfield.NearfieldError, match="camera_distortion"):
        make_plan(load_config(root / "slide_projector_B.toml", ["effects.stray_light=true"]))


@pytest.mark.slow
def test_stray_light_adds_light_through_volpath(tmp_path):
    from nearfield.acquire.config import load_config
    root = Path(__file__).resolve().parents[2] / "configs"
    over = ["camera.width=24", "camera.height=18", "simulation.spp=64", "simulation.truth_spp=16",
            "simulation.truth_noise=0.2", "evaluation.cells=4", "screen.plate_albedo=0.8",
            "simulation.estimator=volpath"]
    base = simulate(load_config(root / "lambertian_disk_B.ci.toml", over), tmp_path / "a").folder
    stray = simulate(load_config(root / "lambertian_disk_B.ci.toml", over + ["effects.stray_light=true"]),
                     tmp_path / "b").folder
    a = io.read_image(base / "images/pos_02_02_positive.exr").astype(float)
    b = io.read_image(stray / "images/pos_02_02_positive.exr").astype(float)
    assert b.sum() > 1.005 * a.sum()


COMMITTED = Path(__file__).resolve().parents[2] / "datasets_synthetic"


@pytest.mark.parametrize("name", sorted(p.name for p in COMMITTED.iterdir() if (p / "dataset.json").is_file()))
def test_committed_datasets_load_and_match_their_presets(name):
    import tomli_w

    from nearfield.acquire.config import load_config
    ds = nearfield.load_dataset(COMMITTED / name)
    cfg = load_config(COMMITTED.parent / "configs" / f"{name}.ci.toml")
    from nearfield.acquire.simulate import _with_local_inputs
    assert (COMMITTED / name / "config.toml").read_text() == tomli_w.dumps(_with_local_inputs(cfg)[0])
    # the saved config loads from the dataset folder alone (input files travel with it)
    assert load_config(COMMITTED / name / "config.toml").source.to_dict()["type"] == cfg.source.type_name
    assert ds.setup == cfg.setup.kind and len(ds.images) == cfg.grid.n_u * cfg.grid.n_v * 2
    for e in ds.images[:3]:
        assert ds.read(e, 0).size > 0
    assert len(ds.truth["planes"]) == len(cfg.evaluation.planes)


def _compare_module():
    import importlib.util
    spec = importlib.util.spec_from_file_location("nf_compare", COMMITTED / "compare.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_regenerating_a_committed_dataset_agrees_within_the_stated_tolerance(tmp_path):
    """Byte-exact on the machine that made it; another CPU's vector width may change the
    last bits of float32 sums, which compare.py allows (1e-5 of each image's peak)."""
    from nearfield.acquire.config import load_config
    name = "slide_projector_A"
    simulate(load_config(COMMITTED.parent / "configs" / f"{name}.ci.toml"), tmp_path / name)
    assert _compare_module().compare(COMMITTED / name, tmp_path / name) == []


def test_dataset_comparison_allows_last_bit_differences_only(tmp_path):
    cmp = _compare_module()
    a, b = tmp_path / "a", tmp_path / "b"
    shutil.copytree(COMMITTED / "lambertian_disk_A", a)
    shutil.copytree(a, b)
    assert cmp.compare(a, b) == []
    f = sorted((b / "images").glob("*.exr"))[3]
    img = io.read_image(f).astype(np.float64)
    meta = io.read_image_metadata(f)
    tags = {k: v for k, v in meta.items() if k.startswith("nearfield:")}
    peak = np.abs(img).max()
    img[2, 2, 0] += 2e-6 * peak                                 # a few float32 ulps of the peak
    io.write_image(f, img.astype(np.float32), attributes=tags)
    assert cmp.compare(a, b) == []
    img[2, 2, 0] += 5e-5 * peak
    io.write_image(f, img.astype(np.float32), attributes=tags)
    assert [d.split(":")[0] for d in cmp.compare(a, b)] == [str(f.relative_to(b))]
    doc = json.loads((b / "dataset.json").read_text())
    doc["geometry"]["d"] *= 1 + 1e-4
    (b / "dataset.json").write_text(json.dumps(doc))
    assert any(d.startswith("dataset.json: geometry.d") for d in cmp.compare(a, b))
    # a cubature's error estimate is round-off: its digits may differ; a real noise may not
    for x, y, flagged in ((2.6e-16, 2.4e-16, False), (1e-3, 1.001e-3, True)):
        for folder, value in ((a, x), (b, y)):
            doc = json.loads((folder / "dataset.json").read_text())
            doc["truth"]["planes"][0]["noise"] = value
            (folder / "dataset.json").write_text(json.dumps(doc))
        assert any(".noise" in d for d in cmp.compare(a, b)) == flagged


_B_PRESETS = sorted(p.name for p in (Path(__file__).resolve().parents[2] / "configs").glob("*_B*.toml"))


@pytest.mark.parametrize("name", _B_PRESETS)
def test_setup_b_presets_frame_their_registration_markers(name):
    """Processing finds the screen from ≥ 3 of its 4 registration markers (a homography), so
    every shipped setup-B camera must frame at least three of them with a quiet zone: each
    marker's four corners projected inside the image by ≥ 0.5 % of its width (without it
    the ArUco detector misses a marker whose border touches the frame: led_cluster_B at a
    60° field of view and lambertian_disk_B at 85° framed only two, and their processing
    failed after the whole acquisition), each side at least 9.5 pixels (6 modules of a 4×4
    marker: guide_B's 120-pixel camera found its markers of 9.8–16.2 px at 85°, and missed
    those of 8.2 and 8.6 px at 95°)."""
    from nearfield.acquire.config import load_config
    from nearfield.acquire.simulate import Acquisition, screen_markers
    cfg = load_config(Path(__file__).resolve().parents[2] / "configs" / name)
    cam = cfg.camera.model
    _, _, corners = screen_markers(cfg, Acquisition(cfg).geometry.pixels)
    inside = 0
    for c in corners.values():
        uv = cam.project(np.asarray(c, np.float64))
        margin = min(uv[:, 0].min(), uv[:, 1].min(), cam.width - 1 - uv[:, 0].max(),
                     cam.height - 1 - uv[:, 1].max())
        side = min(np.linalg.norm(uv[(k + 1) % 4] - uv[k]) for k in range(4))
        inside += bool(margin >= 0.005 * cam.width and side >= 9.5)
    assert len(corners) == 4 and inside >= 3, (name, inside)
