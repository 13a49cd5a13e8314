"""bench/estimator: equal-noise speed-up of simulation.window = "rect" over the default
"tile" window strategy of the direct estimator, of the sobol sampler over multijitter (both
with the rect window, one lane per point), and of the sobol sampler's cell loop over one lane
per point (its footprint shared by a pixel's points, dark pixels left out), on a reduced
slide-projector run.

Reduced run: configs/slide_projector_A.toml (9×7 split, 300×300 sensor at 0.9 m; another
preset with ``--config``, e.g. led_cluster_B.toml: its camera pixels in setup B), but only
the four probe images bench_simulate.py uses — centre ±, (1, 1)+ and (n_u−2, n_v−2)− — at
spp 16, 64, 256. Noise per image is the DESIGN §10 per-pixel relative RMS over pixels ≥ 5 %
of the maximum, estimated from two seeds without a reference: E[(a − b)²]/2 is the
variance of one estimate, so rms((a − b)/√2 / ((a + b)/2)). The RMS over the four images is
fitted as a·spp^(−b) per strategy, the spp each needs for 1 % follows, times the measured
seconds per image per spp (second run of each pair, compiled kernels; with ``--repeat`` N
the fastest of N runs of that seed) give the predicted
time of the whole 126-image acquisition; the ratios printed are time_tile / time_rect and
time_rect / time_rect_sobol_points and time_rect_sobol_points / time_rect_sobol at
equal noise. All run in the same process, interleaved per
image (the machine is shared: ratios, not absolute times, are the result). Nothing is
asserted.

    .venv/bin/python bench/bench_estimator.py [--config configs/led_cluster_B.toml] [--spp 16,64,256]
        [--repeat 3] [-o bench/results/estimator.json]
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

#: (key, window, sampler, loop, slices) of each strategy compared; loop: the sobol sampler's
#: cell loop (one lane per pixel, the footprint shared by its points, dark pixels left out) or
#: one lane per point (the footprint per point); slices: the u-slices of a cell's box
#: (transmittance.BOX_SLICES: None its default, 0 the 8 of a per-point box)
STRATEGIES = (("tile", "tile", "multijitter", False, None), ("rect", "rect", "multijitter", False, None),
              ("rect_sobol_points", "rect", "sobol", False, None),
              ("rect_sobol_slices8", "rect", "sobol", True, 0), ("rect_sobol", "rect", "sobol", True, None))


#: (figure, slower strategy, faster strategy) of the equal-noise ratios printed
SPEEDUPS = (("equal_noise_speedup_rect_over_tile", "tile", "rect"),
            ("equal_noise_speedup_sobol_over_multijitter", "rect", "rect_sobol_points"),
            ("equal_noise_speedup_cell_loop_over_points", "rect_sobol_points", "rect_sobol"),
            ("equal_noise_speedup_box_tables_over_8_slices", "rect_sobol_slices8", "rect_sobol"),
            ("equal_noise_speedup_preset_over_tile", "tile", "rect_sobol"))


def two_seed_noise(a: np.ndarray, b: np.ndarray, floor: float = 0.05) -> float:
    """Per-pixel relative RMS noise of one estimate from two independent ones (N, 3)."""
    m = 0.5 * (a + b).mean(axis=-1)
    d = (a - b).mean(axis=-1)
    keep = m >= floor * m.max()
    return float(np.sqrt(np.mean(d[keep] ** 2 / 2.0 / m[keep] ** 2)))


def measure(spps=(16, 64, 256), target=0.01, config: Path = ROOT / "configs" / "slide_projector_A.toml",
            strategies=STRATEGIES, repeat: int = 1) -> dict:
    import nearfield  # noqa: F401  (configures libLLVM)
    from nearfield.acquire.config import load_config
    from nearfield.acquire.estimator import cell_irradiance
    from nearfield.acquire import transmittance
    from nearfield.acquire.simulate import Acquisition

    cfg = load_config(config)
    acq = Acquisition(cfg)
    g = cfg.grid
    camera = acq.camera_receiver() if cfg.setup.kind == "B" else None
    probes = [((g.n_u - 1) // 2, (g.n_v - 1) // 2, "positive"), ((g.n_u - 1) // 2, (g.n_v - 1) // 2, "negative"),
              (1, 1, "positive"), (g.n_u - 2, g.n_v - 2, "negative")]
    noise = {key: {s: [] for s in spps} for key, *_ in strategies}
    secs = {key: 0.0 for key, *_ in strategies}
    for (i, j, sign) in probes:
        rec, t = camera or acq.sensor_receiver(i, j), acq.transmittance(i, j, sign)

        def run(window, sampler, loop, slices, spp, seed):
            default = transmittance.BOX_SLICES
            transmittance.BOX_SLICES = default if slices is None else slices
            try:
                t0 = time.perf_counter()
                est = cell_irradiance(acq.mi, acq.kernel, rec, t, cfg.setup.z_s, spp=spp, seed=seed,
                                      sampler=sampler, window=window, loop=loop)
                return est.mean, time.perf_counter() - t0
            finally:
                transmittance.BOX_SLICES = default
        for spp in spps:
            for key, *how in strategies:
                a, _ = run(*how, spp, 1000 + spp)     # compiles this spp's kernel
                b, dt = run(*how, spp, 2000 + spp)
                # the same seed again: the same work, so the fastest of the runs is the time
                # least disturbed by the machine's other load
                dt = min([dt] + [run(*how, spp, 2000 + spp)[1] for _ in range(repeat - 1)])
                noise[key][spp].append(two_seed_noise(a, b))
                secs[key] += dt / spp
    out = {"config": os.path.relpath(Path(config).resolve(), ROOT), "probes": [list(p) for p in probes],
           "images_full_run": g.n_u * g.n_v * 2, "pixels": (camera or acq.sensor_receiver(0, 0)).count,
           "cpu_count": os.cpu_count(), "spp": list(spps), "target_noise": target, "timing_repeats": repeat}
    for w, window, sampler, loop, slices in strategies:
        per_image = {s: noise[w][s] for s in spps}
        rms = [float(np.sqrt(np.mean(np.square(noise[w][s])))) for s in spps]
        b, loga = np.polyfit(np.log(spps), np.log(rms), 1)
        a, b = float(np.exp(loga)), float(-b)
        spp_1 = (a / target) ** (1 / b)
        per_spp = secs[w] / len(probes) / len(spps)
        out[w] = {"window": window, "sampler": sampler, "cell_loop": loop,
                  "box_slices": transmittance.BOX_SLICES if slices is None else slices, "rel_rms_noise": rms, "per_probe_noise": {str(s): v for s, v in per_image.items()},
                  "fit": {"a": a, "b": b}, "spp_for_target": spp_1,
                  "seconds_per_image_per_spp": per_spp,
                  "predicted_seconds_full_acquisition": per_spp * spp_1 * out["images_full_run"]}
    for name, a, b in SPEEDUPS:
        if a in out and b in out:
            out[name] = out[a]["predicted_seconds_full_acquisition"] / out[b]["predicted_seconds_full_acquisition"]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spp", default="16,64,256", help="comma-separated sample counts (multijitter-valid)")
    ap.add_argument("--strategies", default=",".join(k for k, *_ in STRATEGIES),
                    help="comma-separated subset of " + ", ".join(k for k, *_ in STRATEGIES))
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "slide_projector_A.toml",
                    help="the preset whose probe images are timed (setup A or B)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="time each image this many times (the same seed) and keep the fastest")
    ap.add_argument("-o", "--output", default=None,
                    help="JSON figures (default bench/results/estimator.json, estimator_<preset>.json for another)")
    args = ap.parse_args(argv)
    if not args.config.is_file():
        ap.error(f"--config {args.config}: no such file")
    if args.repeat < 1:
        ap.error(f"--repeat {args.repeat}: must be at least 1")
    stem = args.config.stem
    output = args.output or str(ROOT / "bench" / "results" /
                                ("estimator.json" if stem == "slide_projector_A" else f"estimator_{stem}.json"))
    known = {k: st for st in STRATEGIES for k in [st[0]]}
    picked = [k for k in args.strategies.split(",") if k]
    if not picked or any(k not in known for k in picked):
        ap.error(f"--strategies {args.strategies}: choose from {', '.join(known)}")
    res = measure(tuple(int(s) for s in args.spp.split(",")), config=args.config,
                  strategies=tuple(known[k] for k in picked), repeat=args.repeat)
    print(f"{res['config']}, {len(res['probes'])} probe images × {res['pixels']} px "
          f"(prediction for all {res['images_full_run']} images at 1 % per-pixel relative RMS noise)")
    for w, window, sampler, loop, _slices in (st for st in STRATEGIES if st[0] in res):
        d = res[w]
        how = f"cell loop, {d['box_slices'] or 8} slices" if loop else "per point"
        print(f"    window={window:4s} {sampler:11s} {how:22s} noise {', '.join(f'{e:.4f}' for e in d['rel_rms_noise'])} at spp {res['spp']}; "
              f"fit {d['fit']['a']:.3g}·spp^-{d['fit']['b']:.2f}; 1 % needs ≈ {d['spp_for_target']:.0f} spp, "
              f"{d['seconds_per_image_per_spp'] * 1e3:.2f} ms/image/spp → {d['predicted_seconds_full_acquisition']:.0f} s")
    ratios = [f"{a} → {b}: {res[name]:.2f}×" for name, a, b in SPEEDUPS if name in res]
    if ratios:
        print("    equal-noise speed-up " + "; ".join(ratios))
    write_figures(output, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
