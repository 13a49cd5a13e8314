"""A noise target for light tracing (simulation.noise > 0 with estimator = "light").

Every image is binned at once, batch after batch (batch b of simulation.rays/16 rays seeded
by b): after the first 16 batches the run goes on to B·(ε_max/noise)² batches, ε_max the
noisiest image's relative error, and again until every image meets the target or
simulation.max_rays rays are traced. The first 16 batches are those of a run without the
target, so the first goal follows from that run's noise exactly; the error of a mean of B
batches falls as 1/√B; a run stopped between two goals resumes to the same bytes."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import nearfield  # noqa: F401  (configures libLLVM before Dr.Jit loads)
from nearfield.acquire.config import load_config

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
CI = CONFIGS / "flashlight_A.ci.toml"
RAYS = ['simulation.estimator="light"', "simulation.rays=32768", "simulation.rotations=32"]


def _acq(*sets):
    from nearfield.acquire.simulate import Acquisition
    return Acquisition(load_config(CI, RAYS + list(sets)))


def _worst(acq, binner) -> float:
    return max(e.relative_noise() for e in binner.images(acq.positions()))


@pytest.fixture(scope="module")
def fixed():
    """The 16 batches alone (no target) and their noisiest image's relative error."""
    acq = _acq()
    binner = acq.binned_images()
    return acq, binner, _worst(acq, binner)


def test_batches_are_added_until_every_image_meets_the_target(fixed):
    _, first, eps16 = fixed
    target = 0.75 * eps16
    acq = _acq(f"simulation.noise={target!r}")
    goals = []
    acq.on_batch = lambda phase, done, planned: goals.append((phase, done, planned))
    got = acq.binned_images()
    # the first goal is 16·(ε16/target)² from the very batches the fixed run binned
    assert goals[15] == ("images", 16, math.ceil(16 * (eps16 / target) ** 2))
    assert [g[1] for g in goals] == list(range(1, got.batches + 1))
    assert got.batches == got.goal >= 29
    assert _worst(acq, got) <= target
    assert acq.light_rays_traced() == got.batches * 32768 // 16
    # the noise fell as 1/√B: the noisiest image within the spread of its own estimate
    # (16 and B batches: a relative error of the error ≈ 1/√(2·15) each)
    ratio = _worst(acq, got) / eps16 * math.sqrt(got.batches / 16)
    assert 0.5 < ratio < 1.5


def test_max_rays_caps_the_batches(fixed):
    _, _, eps16 = fixed
    acq = _acq(f"simulation.noise={0.5 * eps16!r}", "simulation.max_rays=40960")
    got = acq.binned_images()
    assert got.batches == got.goal == 20                  # 40960 rays in batches of 2048
    assert _worst(acq, got) > 0.5 * eps16


def test_a_run_stopped_between_goals_resumes_to_the_same_bytes(fixed, tmp_path, monkeypatch):
    from test_light_rotations import resumed_after_stop
    _, _, eps16 = fixed
    sets = [f"simulation.noise={0.75 * eps16!r}"]
    whole = _acq(*sets).binned_images()
    assert whole.batches > 20

    got = resumed_after_stop(lambda: _acq(*sets), 20, tmp_path, monkeypatch)
    assert (got.batches, got.goal) == (whole.batches, whole.goal)
    assert np.array_equal(got.s1, whole.s1) and np.array_equal(got.s2, whole.s2)


def test_the_dataset_records_the_rays_behind_every_image(tmp_path):
    """simulate-acquire end to end: each image's noise meets the target, the manifest gives
    the rays traced behind it and the cap, and both phases report their batches."""
    from nearfield.acquire.simulate import simulate
    cfg = load_config(CI, RAYS + ["simulation.noise=0.03", 'simulation.truth_estimator="light"',
                                  "evaluation.planes=[0.5]"])
    seen = set()
    res = simulate(cfg, tmp_path / "ds", batch_progress=lambda phase, done, planned: seen.add(phase))
    assert seen == {"images", "truth"}
    images = json.loads((tmp_path / "ds" / "dataset.json").read_text())["truth"]["images"]
    assert images["noise_target"] == 0.03 and images["max_rays"] == 1 << 30
    files = images["files"].values()
    assert len(files) == 50
    assert all(f["noise"] <= 0.03 and f["rays"] == res.rays for f in files)
    assert res.rays % 2048 == 0 and res.rays >= 32768
    assert not (tmp_path / "ds" / "light_batches.npz").exists()


def test_the_target_stays_out_of_configs_without_it():
    d = load_config(CI, RAYS).to_dict()["simulation"]
    assert "max_rays" not in d
    d = load_config(CI, RAYS + ["simulation.noise=0.02"]).to_dict()["simulation"]
    assert d["max_rays"] == 1 << 30 and d["noise"] == 0.02
    assert "max_rays" not in load_config(CI, ["simulation.noise=0.02"]).to_dict()["simulation"]


def test_explain_predicts_the_first_goal(fixed):
    """The pilot with the run's own ray count bins the run's first 16 batches, so it
    predicts the noisiest image's error, and the rays of the first goal, exactly."""
    from nearfield.acquire.planner import _predict_rotated, make_plan
    _, _, eps16 = fixed
    target = 0.75 * eps16
    cfg = load_config(CI, RAYS + [f"simulation.noise={target!r}"])
    pred = _predict_rotated(cfg, make_plan(cfg), 32768)
    assert pred["max_noise"] == pytest.approx(eps16, rel=1e-12)
    assert pred["rays_for_target"] == 2048 * math.ceil(16 * (eps16 / target) ** 2)
    assert not pred["capped"]
    capped = load_config(CI, RAYS + [f"simulation.noise={target!r}", "simulation.max_rays=40960"])
    pred = _predict_rotated(capped, make_plan(capped), 32768)
    assert pred["rays_for_target"] == 40960 and pred["capped"]
