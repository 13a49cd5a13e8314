"""bench/light_tracing: what light tracing would cost a traced source's acquisition at 1 %
noise, against the direct estimator's noise-target pilot, in the same process.

The direct estimator draws points y on S for each sensor pixel x and traces the source's
radiance back from y toward x. For the reflector flashlight most of those traces miss the
emitter: from a pixel, only the emitter's direct and mirror images on the cover glass are
bright. Light tracing turns this around. Rays start on the emitter (Mitsuba's
``sample_emitter_ray``), bounce through the reflector and the glass with the BSDFs sampled in
importance mode, and each ray that leaves the source crosses S at y and the sensor at x. There
it adds Φ·t(y) to the pixel it hits, and to every image whose filter is non-zero at y: one
set of rays serves all the images. The per-pixel standard error is the rays' Poisson error,
√Σ(Φt)²/A, as for a ray file (``acquire/raysource.py``), so the rays that 1 % needs follow from
one run: N·(ε/0.01)² for the probe image that needs the most.

Probe images: the centre position's positive part and position (1, 1)'s negative part, the
two that the noise-target pilot of ``simulate-acquire --explain`` uses. For each it reports
the median ray count on its lit pixels, the DESIGN §10 noise statistic, and the ray count
for 1 %. As a check of the estimator it also reports the power each probe image receives
over the sensor: Σ_rays Φ·t against Σ_pixels E·A from the direct estimator (64 spp), which
must agree within their errors. Then it prints the seconds light tracing would need for
the whole acquisition against the pilot's prediction, and their ratio. Those seconds
are the tracing time plus the binning time, each measured here per ray and per ray-image
pair (the binning by the ray-file source's light tracer, which sorts the rays on S once and
finds each image's filter support by a binary search) and scaled to the rays for 1 % and to
all the images. Nothing is asserted.

    .venv/bin/python bench/bench_light_tracing.py [--config configs/flashlight_A.toml]
        [--rays 16777216] [-o bench/results/light_tracing.json]
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from figures import best_time, write_figures  # noqa: E402


def trace_exit_rays(mi, tracer, n: int, seed: int):
    """(origins (m, 3) [m], directions (m, 3), flux (m,) [W]) of the rays of ``n`` emitted
    that leave the source (upward, nothing left to hit), traced forward through its scene."""
    import drjit as dr

    from nearfield.acquire.flashlight import SCENE_UNITS_PER_METRE as S
    scene = tracer.scene
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(seed, n)
    ray, weight, _ = scene.sample_emitter_ray(0.0, sampler.next_1d(), sampler.next_2d(), sampler.next_2d(), True)
    weight = mi.Spectrum(weight)
    active = mi.Bool(True)
    out_o, out_d, out_w = dr.zeros(mi.Point3f, n), dr.zeros(mi.Vector3f, n), dr.zeros(mi.Spectrum, n)
    left = mi.Bool(False)
    ctx = mi.BSDFContext(mi.TransportMode.Importance)
    for _ in range(tracer.max_depth + 1):
        si = scene.ray_intersect(ray, active)
        leaves = active & ~si.is_valid() & (ray.d.z > 0)
        out_o, out_d = dr.select(leaves, ray.o, out_o), dr.select(leaves, ray.d, out_d)
        out_w = dr.select(leaves, weight, out_w)
        left |= leaves
        active &= si.is_valid()
        bs, bw = si.bsdf(ray).sample(ctx, si, sampler.next_1d(active), sampler.next_2d(active), active)
        weight *= bw
        active &= dr.any(weight != 0)
        ray = si.spawn_ray(si.to_world(bs.wo))
    dr.eval(out_o, out_d, out_w, left)
    keep = np.asarray(left)
    o = np.stack([np.asarray(out_o[k], np.float64) for k in range(3)], -1)[keep] / S
    d = np.stack([np.asarray(out_d[k], np.float64) for k in range(3)], -1)[keep]
    # Mitsuba's ray weight is the emitted power in its units (radiance × mm²): ÷ S² for watts
    w = np.stack([np.asarray(out_w[k], np.float64) for k in range(3)], -1)[keep] / (S * S) / n
    return o, d, w


def bin_rays(o, d, flux, transmittance, receiver, z_s: float):
    """(Σ Φt, Σ (Φt)², ray count) per receiver pixel (flat index, RGB sums) of the rays
    (o, d, flux) crossing S at z_s and the receiver grid's plane."""
    a_s = (z_s - o[:, 2]) / d[:, 2]
    a_r = (receiver.z - o[:, 2]) / d[:, 2]
    y = o[:, :2] + a_s[:, None] * d[:, :2]
    x = o[:, :2] + a_r[:, None] * d[:, :2]
    t = transmittance.value(y[:, 0], y[:, 1])
    k = np.floor((x[:, 0] - receiver.origin[0]) / receiver.pitch[0]).astype(np.int64)
    l = np.floor((x[:, 1] - receiver.origin[1]) / receiver.pitch[1]).astype(np.int64)
    ok = (a_s >= 0) & (k >= 0) & (k < receiver.shape[0]) & (l >= 0) & (l < receiver.shape[1]) & (t != 0)
    idx = (l * receiver.shape[0] + k)[ok]
    f = flux[ok] * t[ok, None]
    s1 = np.stack([np.bincount(idx, f[:, c], receiver.count) for c in range(3)], -1)
    s2 = np.stack([np.bincount(idx, f[:, c] ** 2, receiver.count) for c in range(3)], -1)
    return s1, s2, np.bincount(idx, minlength=receiver.count)


def poisson_noise(s1, s2, floor: float = 0.05) -> float:
    """The DESIGN §10 statistic of light-traced cells: RMS over cells ≥ floor·max of the
    relative Poisson error √Σ(Φt)²/ΣΦt (RGB summed)."""
    m, v = s1.sum(-1), s2.sum(-1)
    keep = m >= floor * m.max()
    return float(np.sqrt(np.mean(v[keep] / m[keep] ** 2)))


def measure(config: Path, rays: int, target: float = 0.01) -> dict:
    import nearfield  # noqa: F401  (configures libLLVM)
    from nearfield.acquire.config import load_config
    from nearfield.acquire.estimator import cell_irradiance
    from nearfield.acquire.planner import make_plan, predict_noise_target
    from nearfield.acquire.raysource import RayBundle, RayTracer
    from nearfield.acquire.simulate import Acquisition

    cfg = load_config(config)
    acq = Acquisition(cfg)
    tracer = getattr(acq.kernel, "tracer", None)
    if tracer is None or cfg.sensor is None:
        raise SystemExit(f"{config}: light tracing here needs a traced source on a sensor (setup A)")
    g, z_s = cfg.grid, cfg.setup.z_s
    trace_exit_rays(acq.mi, tracer, 1 << 16, 0)                     # compiles the kernels
    t0 = time.perf_counter()
    o, d, flux = trace_exit_rays(acq.mi, tracer, rays, 1)
    trace_s = time.perf_counter() - t0
    probes = [((g.n_u - 1) // 2, (g.n_v - 1) // 2, "positive"), (min(1, g.n_u - 1), min(1, g.n_v - 1), "negative")]
    out = {"config": os.path.relpath(Path(config).resolve(), ROOT), "cpu_count": os.cpu_count(),
           "rays_traced": rays, "rays_leaving": int(len(o)), "trace_seconds": trace_s,
           "rays_per_second": rays / trace_s, "target_noise": target, "probes": []}
    # the binning cost: the ray-file source's own light tracer (rays sorted by u on S once,
    # each image's filter support found by a binary search), grey flux
    ray_file = RayTracer(RayBundle(o, d, flux.mean(axis=1), len(o), float(flux.sum()), len(o), 0, 0.0))
    bin_s = []
    for i, j, sign in probes:
        t, rec = acq.transmittance(i, j, sign), acq.sensor_receiver(i, j)
        ray_file.irradiance(rec, t, z_s)                          # sorts the crossings once
        bin_s.append(best_time(lambda: ray_file.irradiance(rec, t, z_s), 2)[0])
        s1, s2, count = bin_rays(o, d, flux, t, rec, z_s)
        eps = poisson_noise(s1, s2)
        lit = s1.sum(-1) >= 0.05 * s1.sum(-1).max()
        direct = cell_irradiance(acq.mi, acq.kernel, rec, t, z_s, spp=64, seed=5, sampler="multijitter",
                                 window=cfg.simulation.window)
        area = rec.pitch[0] * rec.pitch[1]
        out["probes"].append({
            "image": [i, j, sign], "median_rays_on_lit_pixels": float(np.median(count[lit])),
            "noise": eps, "rays_for_target": rays * (eps / target) ** 2,
            "power_light_traced_W": float(s1.sum()), "power_light_traced_stderr_W": float(math.sqrt(s2.sum())),
            "power_direct_W": float(direct.mean.sum() * area),
            "power_direct_stderr_W": float(math.sqrt((direct.stderr ** 2).sum()) * area)})
    need = max(p["rays_for_target"] for p in out["probes"])
    images = g.n_u * g.n_v * (2 if cfg.filter.split else 1)
    out["rays_for_target"] = need
    out["bin_seconds_per_ray_image"] = float(np.mean(bin_s)) / rays
    out["light_tracing_trace_seconds"] = need / out["rays_per_second"]
    out["light_tracing_bin_seconds"] = need * images * out["bin_seconds_per_ray_image"]
    out["light_tracing_seconds"] = out["light_tracing_trace_seconds"] + out["light_tracing_bin_seconds"]
    pilot = predict_noise_target(cfg, make_plan(cfg))
    out["direct_predicted_seconds"] = pilot["seconds"] if pilot else None
    out["direct_capped"] = bool(pilot and pilot["capped"])
    if pilot:
        out["speedup_light_tracing_over_direct"] = pilot["seconds"] / out["light_tracing_seconds"]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "flashlight_A.toml",
                    help="a preset with a traced source in setup A")
    ap.add_argument("--rays", type=int, default=1 << 24, help="rays emitted in the timed run")
    ap.add_argument("-o", "--output", default=str(ROOT / "bench" / "results" / "light_tracing.json"))
    args = ap.parse_args(argv)
    if not args.config.is_file():
        ap.error(f"--config {args.config}: no such file")
    if args.rays < 1:
        ap.error(f"--rays {args.rays}: must be ≥ 1")
    res = measure(args.config, args.rays)
    print(f"{res['config']}: {res['rays_traced']:,} rays traced forward in {res['trace_seconds']:.2f} s "
          f"({res['rays_per_second'] / 1e6:.2f} M/s), {res['rays_leaving']:,} leave the source")
    for p in res["probes"]:
        print(f"    image {p['image']}: median {p['median_rays_on_lit_pixels']:.0f} rays on its lit pixels, "
              f"noise {p['noise']:.2%}, 1 % needs {p['rays_for_target']:.3g} rays; power on the sensor "
              f"{p['power_light_traced_W']:.4g} ± {p['power_light_traced_stderr_W']:.2g} W light-traced, "
              f"{p['power_direct_W']:.4g} ± {p['power_direct_stderr_W']:.2g} W direct")
    print(f"    all images at 1 %: {res['rays_for_target']:.3g} rays, ≈ {res['light_tracing_seconds']:.0f} s "
          f"({res['light_tracing_trace_seconds']:.0f} s tracing, {res['light_tracing_bin_seconds']:.0f} s binning "
          f"{res['bin_seconds_per_ray_image'] * 1e9:.0f} ns per ray and image) against ≈ {res['direct_predicted_seconds']:.0f} s for the direct estimator's "
          f"noise target{' (capped at max_spp, above the target)' if res['direct_capped'] else ''}: "
          f"{res.get('speedup_light_tracing_over_direct', float('nan')):.1f}×")
    write_figures(args.output, res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
