"""bench/emitter (issue 5): the light-field emitter's ``sample_ray`` costs the same whatever
the model size (alias table: O(1) per particle). Rays per second for a 5×5×64² and a
9×7×300² model (RGB, signed coefficients), timed interleaved in the same process (medians
of 9 rounds); the ratio should be near 1 (target: within 20 %).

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


def _timer(mi, m, lanes):
    """A callable timing one ``sample_ray`` launch of ``lanes`` particles [s] (compiled)."""
    import drjit as dr

    from nearfield.render.emitter import emitter_dict
    em = mi.load_dict(emitter_dict(m, mi=mi)).emitter()
    rng = np.random.default_rng(1)

    def batch():
        u = [mi.Float(rng.random(lanes, dtype=np.float32)) for _ in range(5)]
        dr.eval(u)
        t0 = time.perf_counter()
        ray, w = em.sample_ray(0.0, u[0], mi.Point2f(u[1], u[2]), mi.Point2f(u[3], u[4]))
        dr.eval(ray, w)
        dr.sync_thread()
        return time.perf_counter() - t0
    batch()                                   # compile
    return batch


def interleaved(mi, models: dict, lanes=1 << 21, rounds=9) -> dict:
    """Rays/s per model, timing one launch of each model in turn for ``rounds`` rounds (so
    that the shared machine's slow spells hit both alike) and taking medians; also the
    median of the per-round ratios to the first model."""
    timers = {k: _timer(mi, m, lanes) for k, m in models.items()}
    times = {k: [] for k in models}
    for _ in range(rounds):
        for k, f in timers.items():
            times[k].append(f())
    first = next(iter(models))
    out = {}
    for k, m in models.items():
        t = np.array(times[k])
        out[k] = {"lanes": lanes, "median_seconds": float(np.median(t)),
                  "rays_per_second": lanes / float(np.median(t)),
                  "measures": int(np.prod(m.coefficients.shape[:4])),
                  "table_bytes": int(np.prod(m.coefficients.shape[:4])) * 4 * (2 + 2 * m.n_channels),
                  "median_ratio_to_first": float(np.median(t / np.array(times[first])))}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default=str(ROOT / "bench" / "results" / "emitter.json"))
    args = ap.parse_args(argv)
    import nearfield  # noqa: F401
    from nearfield.backend import import_mitsuba
    mi = import_mitsuba(None)
    res = interleaved(mi, {"small_5x5x64x64": model(5, 5, 64), "large_9x7x300x300": model(9, 7, 300)})
    small, large = res["small_5x5x64x64"], res["large_9x7x300x300"]
    ratio = large["median_ratio_to_first"]           # t_large / t_small = rays/s small / large
    res.update({"variant": mi.variant(), "ratio_small_over_large": ratio})
    print(f"sample_ray: {small['rays_per_second'] / 1e6:.1f} M rays/s ({small['measures']:,} measures, "
          f"{small['table_bytes'] / 2**20:.0f} MiB table) vs {large['rays_per_second'] / 1e6:.1f} M rays/s "
          f"({large['measures']:,} measures, {large['table_bytes'] / 2**20:.0f} MiB): median ratio {ratio:.2f} "
          f"(constant time: within 20 % of 1)")
    write_figures(args.output, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
