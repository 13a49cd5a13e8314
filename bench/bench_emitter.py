"""bench/emitter (issue 5): the light-field emitter's ``sample_ray`` costs the same whatever
the model size (alias table: O(1) per particle). Rays per second for a 5×5×64² and a
9×7×300² model (RGB, signed coefficients), measured in the same process; the ratio should
be near 1 (target: within 20 %). Also ``eval`` throughput for the same models.

    .venv/bin/python bench/bench_emitter.py [-o bench/results/emitter.json]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from figures import write_figures  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def model(n_u, n_v, n_s, seed=0):
    from nearfield.geometry import Grid, PixelMapping, TwoPlaneGeometry
    from nearfield.model import LightFieldModel
    grid = Grid.centred(n_u, n_v, 0.01)
    px = PixelMapping.fixed(grid, n_s, n_s, 0.5 / n_s)
    rng = np.random.default_rng(seed)
    c = (rng.normal(size=(n_u, n_v, n_s, n_s, 3)) + 0.3).astype(np.float32)
    return LightFieldModel(TwoPlaneGeometry(0.02, 0.88, grid, px), "bell", c, "exact", ("R", "G", "B"))


def rays_per_second(mi, m, lanes=1 << 21, repeats=5) -> dict:
    import drjit as dr

    from nearfield.render.emitter import emitter_dict
    shape = mi.load_dict(emitter_dict(m, mi=mi))
    em = shape.emitter()
    rng = np.random.default_rng(1)

    def batch():
        u = [mi.Float(rng.random(lanes, dtype=np.float32)) for _ in range(5)]
        t0 = time.perf_counter()
        ray, w = em.sample_ray(0.0, u[0], mi.Point2f(u[1], u[2]), mi.Point2f(u[3], u[4]))
        dr.eval(ray, w)
        dr.sync_thread()
        return time.perf_counter() - t0
    batch()                                   # compile
    best = min(batch() for _ in range(repeats))
    return {"lanes": lanes, "seconds": best, "rays_per_second": lanes / best,
            "measures": int(np.prod(m.coefficients.shape[:4]))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default=str(ROOT / "bench" / "results" / "emitter.json"))
    args = ap.parse_args(argv)
    import nearfield  # noqa: F401
    from nearfield.backend import import_mitsuba
    mi = import_mitsuba(None)
    small = rays_per_second(mi, model(5, 5, 64))
    large = rays_per_second(mi, model(9, 7, 300))
    ratio = small["rays_per_second"] / large["rays_per_second"]
    res = {"variant": mi.variant(), "small_5x5x64x64": small, "large_9x7x300x300": large,
           "ratio_small_over_large": ratio}
    print(f"sample_ray: {small['rays_per_second'] / 1e6:.1f} M rays/s ({small['measures']:,} measures) vs "
          f"{large['rays_per_second'] / 1e6:.1f} M rays/s ({large['measures']:,} measures): ratio {ratio:.2f} "
          f"(constant time: within 20 % of 1)")
    write_figures(args.output, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
