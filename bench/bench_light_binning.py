"""bench/light_binning: binning light-traced rays into every image at once against image by
image, and what a rotated copy of a ray is worth, in one process on the same rays.

The baseline is the image-by-image binner (``RayTracer.irradiance_signs``, a position's two
parts together): each image selects the rays inside its filter's support box and bins them,
so with the shift-invariant dual, whose support covers most of the beam, every image reads
nearly every ray. The one-pass binner (``acquire/lightbin.py``) reads each ray once and adds
its separable products for all positions to its pixel. Both bin the same rays; the bench
checks that their means agree to round-off and prints the ratio of their times, and each
one's nanoseconds per ray and image.

Then the same rays with ``--rotations`` copies each (the flashlight is invariant under
rotations by 2π/mesh_segments): the time per copy, the images' RMS noise (batch spread,
16 batches), and the worth of a copy in independent rays, ε_alone²·N_alone/(ε_rotated²·copies)
with ``--alone`` rays alone (16× ``--rays`` by default, so both noises are low enough for
the 1/√N law): 1 if copies were as good as new rays, less where copies of one ray share
pixels. The closing of a batch (its images' sums and squares) is timed
apart: it costs the same for any number of rays. Nothing is asserted.

    .venv/bin/python bench/bench_light_binning.py [--config configs/flashlight_A.toml]
        [--rays 1048576] [--rotations 128] [--alone N] [-o bench/results/light_binning.json]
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
from figures import best_time, write_figures  # noqa: E402


def _images(acq):
    g = acq.cfg.grid
    return [(i, j) for i in range(g.n_u) for j in range(g.n_v)]


def _crossings(acq, rays: int):
    """(u, v, s, t, flux (N, 3)) of ``rays`` rays traced from ``acq``'s emitter, in a random
    order: the crossings come sorted by u, and contiguous batches must be independent."""
    sim = dataclasses.replace(acq.cfg.simulation, rays=int(rays))
    from nearfield.acquire.simulate import Acquisition
    other = Acquisition(dataclasses.replace(acq.cfg, simulation=sim))
    tracer = other.light_rays()
    cross = tracer._crossings(acq.cfg.setup.z_s, acq.sensor_receiver(0, 0).z)
    order = np.random.default_rng(0).permutation(len(cross[0]))
    return tuple(np.ascontiguousarray(x[order]) for x in cross[:4]) + (np.ascontiguousarray(cross[5][:, order].T),)


def measure(config: Path, rays: int, rotations: int, alone: int) -> dict:
    import nearfield  # noqa: F401  (configures libLLVM)
    from nearfield.acquire.config import load_config
    from nearfield.acquire.lightbin import LIGHT_BATCHES
    from nearfield.acquire.simulate import Acquisition

    cfg = load_config(config)
    sim = dataclasses.replace(cfg.simulation, estimator="light", noise=0.0, rays=int(rays))
    acq = Acquisition(dataclasses.replace(cfg, simulation=sim))
    if cfg.sensor is None:
        raise SystemExit(f"{config}: this benchmark needs a traced source on a sensor (setup A)")
    tracer = acq.light_rays()
    z_s, rec0 = cfg.setup.z_s, acq.sensor_receiver(0, 0)
    # the crossings come sorted by u: a random order makes contiguous batches independent
    cross = tracer._crossings(z_s, rec0.z)
    order = np.random.default_rng(0).permutation(len(cross[0]))
    u, v, s, t = (np.ascontiguousarray(x[order]) for x in cross[:4])
    flux = np.ascontiguousarray(cross[5][:, order].T)
    images = len(_images(acq)) * len(acq.signs)

    def per_image():
        out = {}
        for i, j in _images(acq):
            ts = [acq.transmittance(i, j, sg) for sg in acq.signs]
            for sg, e in zip(acq.signs, tracer.irradiance_signs(acq.sensor_receiver(i, j), ts, z_s)):
                out[(i, j, sg)] = e
        return out
    per_image()                                        # sorts the crossings once
    t_img, ref = best_time(per_image, 1)

    def one_pass(rot=1, batches=2):
        b = acq.position_binner()
        step = -(-len(u) // batches)
        t_add = 0.0
        for lo in range(0, len(u), step):
            sl = slice(lo, lo + step)
            t0 = time.perf_counter()
            b.add(u[sl], v[sl], s[sl], t[sl], batches * flux[sl], rotations=rot)   # each batch a whole estimate
            t_add += time.perf_counter() - t0
            b.end_batch()
        return t_add, b
    one_pass(1, 2)                                     # compiles the kernels (cached on disk after)
    t_one, b1 = min((one_pass(1, 2) for _ in range(2)), key=lambda r: r[0])
    worst = max(float(np.abs(b1.image(i, j, sg).mean - e.mean).max() / max(np.abs(e.mean).max(), 1e-300))
                for (i, j, sg), e in ref.items())
    close = acq.position_binner()
    close.add(u[:16], v[:16], s[:16], t[:16], flux[:16])
    t_close, _ = best_time(close.end_batch, 2)

    t_rot, br = one_pass(rotations, LIGHT_BATCHES)
    eps_rot = [br.image(i, j, sg).relative_noise() for i, j in _images(acq) for sg in acq.signs]
    rms_rot = math.sqrt(np.mean(np.square(eps_rot)))
    copies = br.copies
    # the rays alone at a noise as low: the statistic's 5 % floor follows each image's
    # brightest pixel, which at tens of per cent is mostly noise and flatters the rays alone
    ua, va, sa, ta, fa = _crossings(acq, alone)
    ba = acq.position_binner()
    step = -(-len(ua) // LIGHT_BATCHES)
    for lo in range(0, len(ua), step):
        sl = slice(lo, lo + step)
        ba.add(ua[sl], va[sl], sa[sl], ta[sl], LIGHT_BATCHES * fa[sl])
        ba.end_batch()
    rms_alone = math.sqrt(np.mean(np.square([ba.image(i, j, sg).relative_noise()
                                             for i, j in _images(acq) for sg in acq.signs])))
    return {"config": os.path.relpath(Path(config).resolve(), ROOT), "cpu_count": os.cpu_count(),
            "rays_binned": len(u), "images": images,
            "per_image_seconds": t_img, "one_pass_seconds": t_one,
            "speedup_one_pass_over_per_image": t_img / t_one,
            "per_image_ns_per_ray_image": 1e9 * t_img / (len(u) * images),
            "one_pass_ns_per_ray_image": 1e9 * t_one / (len(u) * images),
            "largest_relative_difference": worst, "close_batch_seconds": t_close,
            "rotations": rotations, "rotated_copies": copies, "rotated_seconds": t_rot,
            "rotated_ns_per_copy": 1e9 * t_rot / copies,
            "alone_rays_binned": len(ua), "rms_noise_alone": rms_alone, "rms_noise_rotated": rms_rot,
            "copy_worth_in_rays": (rms_alone ** 2 * len(ua)) / (rms_rot ** 2 * copies) if rms_rot > 0 else None}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "flashlight_A.toml",
                    help="a preset with a traced source in setup A")
    ap.add_argument("--rays", type=int, default=1 << 20, help="rays traced (a multiple of 16)")
    ap.add_argument("--rotations", type=int, default=128, help="copies of each ray in the rotated run")
    ap.add_argument("--alone", type=int, default=None,
                    help="rays traced for the rays-alone noise (default 16 × --rays)")
    ap.add_argument("-o", "--output", default=str(ROOT / "bench" / "results" / "light_binning.json"))
    args = ap.parse_args(argv)
    if not args.config.is_file():
        ap.error(f"--config {args.config}: no such file")
    if args.rays < 16 or args.rays % 16:
        ap.error(f"--rays {args.rays}: must be a positive multiple of 16")
    if args.rotations < 1:
        ap.error(f"--rotations {args.rotations}: must be ≥ 1")
    alone = 16 * args.rays if args.alone is None else args.alone
    if alone < 16 or alone % 16:
        ap.error(f"--alone {alone}: must be a positive multiple of 16")
    r = measure(args.config, args.rays, args.rotations, alone)
    print(f"{r['config']}: {r['rays_binned']:,} rays into {r['images']} images")
    print(f"    image by image {r['per_image_seconds']:.2f} s ({r['per_image_ns_per_ray_image']:.1f} ns per ray and "
          f"image), one pass {r['one_pass_seconds']:.2f} s ({r['one_pass_ns_per_ray_image']:.2f} ns): "
          f"{r['speedup_one_pass_over_per_image']:.1f}× faster; means agree to {r['largest_relative_difference']:.1e}; "
          f"closing a batch {r['close_batch_seconds']:.2f} s")
    print(f"    × {r['rotations']} rotations: {r['rotated_copies']:,} copies in {r['rotated_seconds']:.1f} s "
          f"({r['rotated_ns_per_copy']:.0f} ns per copy, all images); RMS noise {r['rms_noise_rotated']:.2%}; "
          f"{r['alone_rays_binned']:,} rays alone give {r['rms_noise_alone']:.2%}: a copy is worth "
          f"{r['copy_worth_in_rays']:.2f} rays")
    write_figures(args.output, r)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
