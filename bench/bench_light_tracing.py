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
one run: N·(ε/0.01)² for the probe image that needs the most. Both estimators run as
``simulate-acquire`` runs them (``simulation.estimator = "light"`` and the preset's own).

The slide projector (``--config configs/slide_projector_A.toml``) is analytic, so its rays
are drawn here rather than traced: a point p uniform on the aperture disk and a point q on the
slide at the focus distance D, drawn in proportion to the slide's texel luminance and
uniformly inside the texel, the ray from p toward q carrying L(p, ω)·D²/r⁴·πa²/pdf(q)/N
(two parallel planes, cos θ = D/r at both ends). So every ray carries about the same flux,
and the noise is what the geometry of the dual and the sensor leaves: it tells whether
light tracing could beat the projector's direct estimator.

Probe images: the centre position's positive part and position (1, 1)'s negative part, the
two that the noise-target pilot of ``simulate-acquire --explain`` uses. For each it reports
its lit pixels, the DESIGN §10 noise statistic, and the ray count for 1 %. As a check of the estimator it also reports the power each probe image receives
(green channel) over the sensor: Σ_rays Φ·t against Σ_pixels E·A from the direct estimator (64 spp), which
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


def projector_rays(src, n: int, seed: int):
    """(origins, directions, RGB flux [W]) of ``n`` rays of a SlideProjector (module
    docstring): p uniform on the aperture, q on the slide ∝ its texel luminance."""
    rng = np.random.default_rng(seed)
    a, D, W, H = src.aperture_radius, src.focus_distance, src.image_width, src.image_height
    lum = src.image[::-1].astype(np.float64).mean(axis=2)      # row 0 at −y, as radiance_np
    n_y, n_x = lum.shape
    cdf = np.cumsum(lum.ravel())
    r, th = a * np.sqrt(rng.random(n)), 2.0 * np.pi * rng.random(n)
    p = np.stack([r * np.cos(th), r * np.sin(th), np.zeros(n)], axis=1)
    k = np.minimum(np.searchsorted(cdf, rng.random(n) * cdf[-1], side="right"), lum.size - 1)
    ty, tx = np.divmod(k, n_x)
    q = np.stack([((tx + rng.random(n)) / n_x - 0.5) * W, ((ty + rng.random(n)) / n_y - 0.5) * H,
                  np.full(n, D)], axis=1)
    pdf_q = lum.ravel()[k] / cdf[-1] * (n_x * n_y) / (W * H)
    d = q - p
    r2 = np.einsum("ij,ij->i", d, d)
    w = d / np.sqrt(r2)[:, None]
    flux = src.radiance_np(p, w) * (D * D / (r2 * r2) * math.pi * a * a / pdf_q / n)[:, None]
    return p, w, flux


def measure(config: Path, rays: int, target: float = 0.01) -> dict:
    import dataclasses

    import nearfield  # noqa: F401  (configures libLLVM)
    from nearfield.acquire.config import load_config
    from nearfield.acquire.estimator import cell_irradiance
    from nearfield.acquire.planner import make_plan, predict_noise_target, probe_images
    from nearfield.acquire.raysource import RayBundle, RayTracer
    from nearfield.acquire.simulate import Acquisition

    cfg = load_config(config)
    if cfg.sensor is None:
        raise SystemExit(f"{config}: this benchmark needs a sensor (setup A)")
    direct = Acquisition(cfg)
    if cfg.source.type_name == "slide_projector":
        def trace():
            o, d, f = projector_rays(cfg.source, int(rays), 1)
            return RayTracer(RayBundle(o, d, f, len(o), float(f.sum()), len(o), 0, 0.0))
    else:
        light = Acquisition(dataclasses.replace(cfg, simulation=dataclasses.replace(
            cfg.simulation, estimator="light", noise=0.0, rays=int(rays))))
        if light.plan.estimator != "light":
            raise SystemExit(f"{config}: this benchmark needs a traced source or the slide projector")
        light.kernel.tracer.exit_rays(1 << 16, 0)              # compiles the kernels
        trace = light.light_rays
    g, z_s = cfg.grid, cfg.setup.z_s
    t0 = time.perf_counter()
    tracer = trace()
    trace_s = time.perf_counter() - t0
    probes = probe_images(cfg)
    out = {"config": os.path.relpath(Path(config).resolve(), ROOT), "cpu_count": os.cpu_count(),
           "rays_traced": rays, "rays_leaving": tracer.bundle.n, "trace_seconds": trace_s,
           "rays_per_second": rays / trace_s, "target_noise": target, "probes": []}
    bin_s = []
    for i, j, sign in probes:
        t, rec = direct.transmittance(i, j, sign), direct.sensor_receiver(i, j)
        tracer.irradiance(rec, t, z_s)                            # sorts the crossings once
        # as simulate-acquire bins them: a position's two parts together, per image
        pair = [t, direct.transmittance(i, j, "negative" if sign == "positive" else "positive")]
        dt, (a, _) = best_time(lambda: tracer.irradiance_signs(rec, pair, z_s), 2)
        bin_s.append(dt / 2)
        b = cell_irradiance(direct.mi, direct.kernel, rec, t, z_s, spp=64, seed=5, sampler="multijitter",
                            window=cfg.simulation.window)
        area = rec.pitch[0] * rec.pitch[1]
        m = a.mean.sum(-1)
        lit = m >= 0.05 * m.max()
        eps = a.relative_noise()
        out["probes"].append({
            "image": [i, j, sign], "lit_pixels": int(lit.sum()), "noise": eps,
            "rays_for_target": rays * (eps / target) ** 2,
            # green channel: a ray's channels share its geometry, so their errors correlate
            "power_light_traced_W": float(a.mean[:, 1].sum() * area),
            "power_light_traced_stderr_W": float(math.sqrt((a.stderr[:, 1] ** 2).sum()) * area),
            "power_direct_W": float(b.mean[:, 1].sum() * area),
            "power_direct_stderr_W": float(math.sqrt((b.stderr[:, 1] ** 2).sum()) * area)})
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
                    help="a preset in setup A with a traced source or the slide projector")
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
        print(f"    image {p['image']}: {p['lit_pixels']} lit pixels, "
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
