"""bench/simulate: what a simulated acquisition costs at a given accuracy.

(a) The 9×7, split, 300×300 slide-projector acquisition (configs/slide_projector_A.toml)
    at ≤ 1 % relative noise per image (the RMS of stderr/mean over pixels ≥ 5 % of the
    image's maximum, DESIGN §10, stderr from the spread of independent rounds: unbiased
    whatever the sampler stratifies). On four representative images, in one process, two
    rounds of 64 spp of the estimator's defaults (window = "tile", multijitter, one
    fixed-spp round) and of the preset's (its window and sampler, rounds merged to
    simulation.noise), timed: after R rounds at
    noise ε an image needs R·(ε/0.01)² rounds, so each estimator's time for 1 % follows, and
    their ratio is the equal-noise speed-up. The truth planes: the cubature's time against
    the Monte Carlo loop's (one pair of truth_spp rounds, scaled by (ε/truth_noise)²).
    ``--full`` also runs the whole preset through ``simulate`` and reports its wall time.
(b) Setup B: equal-noise time ratio of the planned estimator (direct + exact projection)
    against a brute-force Mitsuba ``volpath`` render of the full scene (needs
    ``nearfield.acquire.volpath``; bench/volpath_equal_noise.py).

    .venv/bin/python bench/bench_simulate.py [--full] [--part a|b] [-o bench/results/simulate.json]

Figures go to JSON; nothing here is asserted (times are machine-dependent).
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from figures import write_figures  # noqa: E402

TARGET = 0.01


def _load_avg() -> float | None:
    try:
        return os.getloadavg()[0]
    except OSError:
        return None


def part_a(full: bool) -> dict:
    from nearfield.acquire.config import load_config
    from nearfield.acquire.cubature import cubature_truth
    from nearfield.acquire.estimator import CellGrid, estimate_to_noise
    from nearfield.acquire.simulate import Acquisition, truth_frame
    from nearfield.acquire.transmittance import FilterTransmittance
    from nearfield.metrics import half_difference_noise
    from nearfield.seeds import image_seed

    path = ROOT / "configs" / "slide_projector_A.toml"
    cfg = load_config(path)
    g = cfg.grid
    probes = [((g.n_u - 1) // 2, (g.n_v - 1) // 2, "positive"), ((g.n_u - 1) // 2, (g.n_v - 1) // 2, "negative"),
              (1, 1, "positive"), (g.n_u - 2, g.n_v - 2, "negative")]
    # the baseline: the estimator's defaults (tile window, multijitter, one lane per point)
    kinds = {"today": "tile", "preset": cfg.simulation.window}
    samplers = {"today": "multijitter", "preset": cfg.simulation.sampler}
    acq = {k: Acquisition(dataclasses.replace(cfg, simulation=dataclasses.replace(
        cfg.simulation, window=w, sampler=samplers[k]))) for k, w in kinds.items()}
    spp = cfg.simulation.spp
    out = {"config": "configs/slide_projector_A.toml", "images": g.n_u * g.n_v * 2,
           "pixels": cfg.sensor.n_s * cfg.sensor.n_t, "spp_per_round": spp, "target": TARGET,
           "cpu_count": os.cpu_count(), "load_average_start": _load_avg(), "windows": kinds,
           "samplers": samplers}
    per = {k: [] for k in kinds}
    for i, j, sign in probes:
        for k, a in acq.items():
            rec, t = a.sensor_receiver(i, j), a.transmittance(i, j, sign)
            a.irradiance(rec, t, 5, 16, noise=0.0)          # compile outside the timings
            t0 = time.perf_counter()
            est = estimate_to_noise(lambda n, s: a.irradiance(rec, t, s, n, noise=0.0), spp=spp,
                                    seed=image_seed(1, i, j, sign), noise=math.inf, max_spp=2 * spp)
            dt = time.perf_counter() - t0
            eps = est.relative_noise()
            per[k].append({"image": [i, j, sign], "seconds_two_rounds": dt, "noise_two_rounds": eps,
                           "seconds_for_1pct": dt * (eps / TARGET) ** 2,
                           "spp_for_1pct": 2 * spp * (eps / TARGET) ** 2})
    for k in kinds:
        mean = float(np.mean([p["seconds_for_1pct"] for p in per[k]]))
        out[k] = {"probes": per[k], "predicted_seconds_full_acquisition_at_1pct": mean * out["images"]}
    out["equal_noise_speedup_preset_over_today"] = (
        out["today"]["predicted_seconds_full_acquisition_at_1pct"] /
        out["preset"]["predicted_seconds_full_acquisition_at_1pct"])
    # truth planes: cubature (as simulate runs it) against the Monte Carlo loop it replaces
    a, sim = acq["preset"], cfg.simulation
    truth = []
    for n, z in enumerate(cfg.evaluation.planes):
        cx, cy, hw = truth_frame(cfg, n)          # the truth plane's cells, as simulate lays them
        cells = cfg.evaluation.cells
        grid = CellGrid((cx - hw, cy - hw), (2 * hw / cells,) * 2, (cells, cells), z, jitter=False)
        t0 = time.perf_counter()
        found = cubature_truth(a.mi, cfg.source, grid.centres().reshape(-1, 3), target=sim.truth_noise)
        t_cub = time.perf_counter() - t0
        t0 = time.perf_counter()
        e1 = a.irradiance(grid, FilterTransmittance.open(), 11, sim.truth_spp, noise=0.0)
        e2 = a.irradiance(grid, FilterTransmittance.open(), 12, sim.truth_spp, noise=0.0)
        t_mc = time.perf_counter() - t0
        eps = half_difference_noise(e1.mean, e2.mean)
        truth.append({"z": z, "cubature_seconds": t_cub, "cubature_error": None if found is None else found[1],
                      "cubature_order": None if found is None else found[2],
                      "monte_carlo_predicted_seconds": t_mc * max(1.0, (eps / sim.truth_noise) ** 2),
                      "monte_carlo_noise_first_pair": eps})
    out["truth"] = truth
    if full:
        import tempfile

        from nearfield.acquire.simulate import simulate
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            res = simulate(cfg, Path(tmp) / "ds")
            wall = time.perf_counter() - t0
        out["full_run"] = {"wall_seconds": wall, "samples": res.samples,
                           "mean_noise": res.noise.get("images_mean_relative")}
    out["load_average_end"] = _load_avg()
    return out


def part_b() -> dict:
    try:
        from nearfield.acquire import volpath  # noqa: F401
    except ImportError:
        return {"skipped": "nearfield.acquire.volpath not available"}
    from volpath_equal_noise import measure  # noqa: E402  (kept beside this file)
    return measure()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="run the whole acquisition at the 1 %% spp")
    ap.add_argument("--part", choices=("a", "b", "all"), default="all")
    ap.add_argument("-o", "--output", default=str(ROOT / "bench" / "results" / "simulate.json"))
    args = ap.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).parent))
    import nearfield  # noqa: F401  (configures libLLVM)
    res = {}
    if args.part in ("a", "all"):
        a = part_a(args.full)
        res["a"] = a
        print(f"(a) slide projector A, {a['images']} images × {a['pixels']} px, {a['target']:.0%} relative noise "
              f"(rounds of {a['spp_per_round']} spp; {os.cpu_count()} cores, load {a['load_average_start']:.1f})")
        for kind in ("today", "preset"):
            d = a[kind]
            noises = ", ".join(f"{p['noise_two_rounds']:.2%}" for p in d["probes"])
            print(f"    {kind:7s} window={a['windows'][kind]} {a['samplers'][kind]}: noise after 2 rounds {noises}"
                  f" → {d['predicted_seconds_full_acquisition_at_1pct']:.0f} s for the acquisition at 1 %")
        print(f"    equal-noise speed-up preset / today: {a['equal_noise_speedup_preset_over_today']:.1f}×")
        for t in a["truth"]:
            cub = (f"cubature {t['cubature_seconds']:.1f} s (order {t['cubature_order']}, error {t['cubature_error']:.1e})"
                   if t["cubature_order"] is not None else f"no cubature ({t['cubature_seconds']:.1f} s tried)")
            print(f"    truth z = {t['z']:g} m: {cub}; Monte Carlo to the target ≈ {t['monte_carlo_predicted_seconds']:.0f} s")
        if "full_run" in a:
            f = a["full_run"]
            print(f"    whole acquisition as shipped: {f['wall_seconds']:.0f} s, mean noise {f['mean_noise']:.2%}")
    if args.part in ("b", "all"):
        b = part_b()
        res["b"] = b
        if "skipped" in b:
            print(f"(b) skipped: {b['skipped']}")
        else:
            print(f"(b) setup B equal-noise time ratio volpath / planned: {b['equal_noise_ratio']:.1f}×")
    write_figures(args.output, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
