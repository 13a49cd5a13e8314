"""bench/simulate: what a simulated acquisition costs at a given accuracy.

(a) The 9×7, split, 300×300 slide-projector acquisition (configs/slide_projector_A.toml)
    at ≤ 1 % per-pixel relative RMS noise (DESIGN §10: against a high-spp reference, over
    pixels ≥ 5 % of the maximum). We measure the noise-vs-spp curve on representative
    images, fit err = a·spp^(−b), and time the whole acquisition; the baseline in the same
    process is the naive estimator (emitter sampling only, independent samples), and the
    ratio printed is the equal-noise speed-up of the planned estimator over it.
(b) Setup B: equal-noise time ratio of the planned estimator (direct + exact projection)
    against a brute-force Mitsuba ``volpath`` render of the full scene (needs
    ``nearfield.acquire.volpath``; bench/volpath_equal_noise.py).

    .venv/bin/python bench/bench_simulate.py [--full] [--part a|b] [-o bench/results/simulate.json]

Figures go to JSON; nothing here is asserted (times are machine-dependent).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from figures import write_figures  # noqa: E402

from nearfield.metrics import relative_l2, relative_rms  # noqa: E402


def rel_rms(est: np.ndarray, ref: np.ndarray, floor: float = 0.05) -> float:
    """Per-pixel relative RMS over pixels ≥ floor·max (the strict reading of 'per-pixel
    relative RMS noise': dim pixels weigh as much as bright ones)."""
    return relative_rms(np.asarray(est, np.float64) - ref, ref, floor)


def rel_rms_global(est: np.ndarray, ref: np.ndarray, floor: float = 0.05) -> float:
    """‖E − E_ref‖₂ / ‖E_ref‖₂ over the same pixels (the error metric of DESIGN §10)."""
    return relative_l2(est, ref, floor)


def fit_power(spps, errs):
    b, loga = np.polyfit(np.log(spps), np.log(errs), 1)
    return float(np.exp(loga)), float(-b)


def part_a(full: bool) -> dict:
    from nearfield.acquire.config import load_config
    from nearfield.acquire.estimator import cell_irradiance
    from nearfield.acquire.simulate import Acquisition
    from nearfield.seeds import image_seed

    cfg = load_config(ROOT / "configs" / "slide_projector_A.toml")
    acq = Acquisition(cfg)
    g = cfg.grid
    probes = [((g.n_u - 1) // 2, (g.n_v - 1) // 2, "positive"), ((g.n_u - 1) // 2, (g.n_v - 1) // 2, "negative"),
              (1, 1, "positive"), (g.n_u - 2, g.n_v - 2, "negative")]
    ref_spp = 4096

    def run(i, j, sign, spp, seed, naive=False):
        rec, t = acq.sensor_receiver(i, j), acq.transmittance(i, j, sign)
        t0 = time.perf_counter()
        est = cell_irradiance(acq.mi, acq.kernel, rec, t, cfg.setup.z_s, spp=spp, seed=seed,
                              sampler="independent" if naive else cfg.simulation.sampler, mis=not naive)
        return est.mean, time.perf_counter() - t0

    curves = {"planned": {}, "naive": {}}
    global_err = {}
    spps = [16, 64, 256, 1024]
    secs = {"planned": 0.0, "naive": 0.0}
    for (i, j, sign) in probes:
        ref, _ = run(i, j, sign, ref_spp, 999)
        run(i, j, sign, 16, 5)                      # compile both kernels outside the timings
        run(i, j, sign, 16, 5, naive=True)
        for kind in ("planned", "naive"):
            for spp in spps:
                est, dt = run(i, j, sign, spp, image_seed(1, i, j, sign, spp), naive=(kind == "naive"))
                curves[kind].setdefault(spp, []).append(rel_rms(est, ref))
                global_err.setdefault(kind, {}).setdefault(spp, []).append(rel_rms_global(est, ref))
                secs[kind] += dt / spp                # seconds per spp per image
    out = {"config": "configs/slide_projector_A.toml", "images": g.n_u * g.n_v * 2,
           "pixels": cfg.sensor.n_s * cfg.sensor.n_t, "reference_spp": ref_spp,
           "cpu_count": os.cpu_count()}
    target = 0.01
    for kind in ("planned", "naive"):
        errs = [float(np.sqrt(np.mean(np.square(curves[kind][s])))) for s in spps]
        a, b = fit_power(spps, errs)
        spp_needed = (a / target) ** (1 / b)
        per_spp = secs[kind] / len(probes) / len(spps)
        out[kind] = {"spp": spps, "rel_rms_noise": errs,
                     "rel_l2_noise": [float(np.sqrt(np.mean(np.square(global_err[kind][s])))) for s in spps],
                     "fit": {"a": a, "b": b},
                     "spp_for_1pct": spp_needed,
                     "seconds_per_image_per_spp": per_spp,
                     "predicted_seconds_full_acquisition_at_1pct": per_spp * spp_needed * out["images"]}
    out["equal_noise_speedup_planned_over_naive"] = (
        out["naive"]["predicted_seconds_full_acquisition_at_1pct"] /
        out["planned"]["predicted_seconds_full_acquisition_at_1pct"])
    # the whole acquisition through the public entry point, at the preset's spp (or at the
    # spp the fit says 1 % needs, with --full)
    import tempfile

    from nearfield.acquire.config import load_config as _load
    from nearfield.acquire.simulate import simulate
    spp_run = int(np.ceil(np.sqrt(out["planned"]["spp_for_1pct"]))) ** 2 if full else cfg.simulation.spp
    cfg_run = _load(ROOT / "configs" / "slide_projector_A.toml",
                    [f"simulation.spp={spp_run}", "evaluation.planes=[3.0]", "evaluation.cells=8"])
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = simulate(cfg_run, Path(tmp) / "ds")
        wall = time.perf_counter() - t0
    strategies = 3   # emitter, filter window, slide guide: one ray each per sample
    out["full_run"] = {"spp": spp_run, "wall_seconds": wall, "samples": res.samples,
                       "samples_per_second": res.samples / wall, "rays_per_second": strategies * res.samples / wall,
                       "expected_rel_rms_noise": out["planned"]["fit"]["a"] * spp_run ** -out["planned"]["fit"]["b"]}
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
        p, n = a["planned"], a["naive"]
        print(f"(a) slide projector A, {a['images']} images × {a['pixels']} px, 1 % per-pixel relative RMS noise")
        for kind, d in (("planned", p), ("naive", n)):
            print(f"    {kind:8s} noise {', '.join(f'{e:.3f}' for e in d['rel_rms_noise'])} at spp {d['spp']}; "
                  f"1 % needs ≈ {d['spp_for_1pct']:.0f} spp → {d['predicted_seconds_full_acquisition_at_1pct']:.0f} s"
                  f" (relative L2 instead: {', '.join(f'{e:.3f}' for e in d['rel_l2_noise'])})")
        print(f"    equal-noise speed-up planned / naive: {a['equal_noise_speedup_planned_over_naive']:.1f}×")
        f = a["full_run"]
        print(f"    whole acquisition at {f['spp']} spp: {f['wall_seconds']:.1f} s, "
              f"{f['samples_per_second'] / 1e6:.1f} M samples/s, {f['rays_per_second'] / 1e6:.1f} M rays/s, "
              f"expected noise {f['expected_rel_rms_noise']:.2%}")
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
