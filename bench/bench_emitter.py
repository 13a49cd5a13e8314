"""bench/emitter: the light-field emitter's ``sample_ray`` costs the same whatever
the model size (alias table: O(1) per particle). Rays per second for a 5×5×64² and a
9×7×300² model (RGB, signed coefficients), timed interleaved in the same process (medians
of 9 rounds); the ratio should be near 1 (target: within 20 %).

The emitter reads one alias-table record per particle, at a uniformly random slot: 2·n_c
float32 words, 24 bytes for RGB (prob, alias and flags, two weight fractions of the slot's
measure and two of its alias's); for the large model that is a random read into a 130 MiB
table (vs 2.3 MiB, mostly cache-resident). The same rounds therefore also time a pure Dr.Jit
gather of the same four record fields (prob, alias word, two fractions) at random slots of
tables of exactly those sizes
(``gather_bound``): its extra cost per lane for the large table, ``delta_ns``, is what any
sampler that reads one random record per particle pays on this machine, and
``ratio_if_not_overlapped`` = (t_small + delta) / t_small is the sampler's ratio when that
read is the only size-dependent cost and the CPU does not hide it behind other work (what a
kernel whose work depends on the record gets: each packet of lanes waits for its gather).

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


def _table_bytes(m) -> int:
    """Bytes of the emitter's alias-table records (one float32 prob, one uint32 alias and
    flags, n_c − 1 weight fractions of the slot's measure and n_c − 1 of its alias's, per
    slot ijkl)."""
    return int(np.prod(m.coefficients.shape[:4])) * 4 * 2 * m.n_channels


def _gather_timer(mi, n, stride, fields, lanes):
    """A callable timing a pure gather of one random record per lane [s]: a table of ``n``
    records of ``stride`` float32 each; each lane draws a uniform slot (from a float32
    uniform, as the sampler does) and reads the first ``fields`` entries of its record (one
    cache line for records of ≤ 64 aligned bytes), summed so that nothing is optimised
    away."""
    import drjit as dr
    rng = np.random.default_rng(2)
    table = mi.Float(rng.random(n * stride, dtype=np.float32))
    dr.eval(table)

    def batch():
        xi = mi.Float(rng.random(lanes, dtype=np.float32))
        dr.eval(xi)
        t0 = time.perf_counter()
        base = dr.minimum(mi.UInt32(xi * n), n - 1) * stride
        acc = dr.gather(mi.Float, table, base)
        for c in range(1, fields):
            acc += dr.gather(mi.Float, table, base + c)
        dr.eval(acc)
        dr.sync_thread()
        return time.perf_counter() - t0
    batch()
    return batch


def _record_timer(mi, m, lanes, record_bytes=None):
    """Pure gather of the emitter's record for model ``m`` (prob, alias word and n_c − 1
    fractions of a 2 n_c-float record), or of a record of ``record_bytes`` per slot (all its
    fields read) — what another record size would bound the cost at."""
    n = int(np.prod(m.coefficients.shape[:4]))
    if record_bytes is None:
        return _gather_timer(mi, n, 2 * m.n_channels, 1 + m.n_channels, lanes)
    return _gather_timer(mi, n, record_bytes // 4, record_bytes // 4, lanes)


def interleaved(mi, models: dict, lanes=1 << 21, rounds=9, shrink=(32, 16, 8)) -> dict:
    """Rays/s per model, timing one launch of each model in turn for ``rounds`` rounds (so
    that the shared machine's slow spells hit both alike) and taking medians; also the
    median of the per-round ratios to the first model. Each round also times the pure
    gather bound of each model's table (see the module docstring): ``gather_bound``, and
    the same bound for the last model with records of ``shrink`` bytes per slot
    (``gather_bound_shrunk``: 32 bytes is the record of prob, alias and both parts' three
    float32 weights; the first model's own-record gather is the reference)."""
    timers = {k: _timer(mi, m, lanes) for k, m in models.items()}
    gtimers = {k: _record_timer(mi, m, lanes) for k, m in models.items()}
    last = list(models)[-1]
    shrunk = {b: _record_timer(mi, models[last], lanes, b) for b in shrink}
    stimes = {b: [] for b in shrink}
    times = {k: [] for k in models}
    gtimes = {k: [] for k in models}
    for _ in range(rounds):
        for k, f in timers.items():
            times[k].append(f())
        for k, f in gtimers.items():
            gtimes[k].append(f())
        for b, f in shrunk.items():
            stimes[b].append(f())
    first = next(iter(models))
    out = {}
    for k, m in models.items():
        t = np.array(times[k])
        out[k] = {"lanes": lanes, "median_seconds": float(np.median(t)),
                  "rays_per_second": lanes / float(np.median(t)),
                  "measures": int(np.prod(m.coefficients.shape[:4])),
                  "table_bytes": _table_bytes(m),
                  "median_ratio_to_first": float(np.median(t / np.array(times[first])))}
    t0, g0 = np.array(times[first]), np.array(gtimes[first])
    bound = {}
    for k in models:
        t, g = np.array(times[k]), np.array(gtimes[k])
        delta = (g - g0) / lanes                       # per round [s/lane]
        bound[k] = {"gather_ns_per_lane": 1e9 * float(np.median(g)) / lanes,
                    "delta_ns": 1e9 * float(np.median(delta)),
                    "sample_ray_delta_ns": 1e9 * float(np.median((t - t0) / lanes)),
                    "gather_ratio_to_first": float(np.median(g / g0)),
                    "ratio_if_not_overlapped": float(np.median((t0 + delta * lanes) / t0))}
    out["gather_bound"] = bound
    out["gather_bound_shrunk"] = {
        f"{last}_{b}_byte_records": {
            "table_bytes": int(np.prod(models[last].coefficients.shape[:4])) * b,
            "gather_ns_per_lane": 1e9 * float(np.median(stimes[b])) / lanes,
            "delta_ns": 1e9 * float(np.median(np.array(stimes[b]) - g0)) / lanes,
            "ratio_if_not_overlapped": float(np.median((t0 + np.array(stimes[b]) - g0) / t0))}
        for b in shrink}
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
    gb = res["gather_bound"]["large_9x7x300x300"]
    print(f"pure gather of one random record: {res['gather_bound']['small_5x5x64x64']['gather_ns_per_lane']:.1f} "
          f"vs {gb['gather_ns_per_lane']:.1f} ns/lane (+{gb['delta_ns']:.1f} ns; sample_ray +"
          f"{gb['sample_ray_delta_ns']:.1f} ns): one random read alone puts the ratio at "
          f"{gb['ratio_if_not_overlapped']:.2f} when not overlapped")
    res["ratio_bound_if_not_overlapped"] = gb["ratio_if_not_overlapped"]
    print("  with other record sizes (same slots): " + ", ".join(
        f"{v['table_bytes'] / 2**20:.0f} MiB +{v['delta_ns']:.1f} ns → {v['ratio_if_not_overlapped']:.2f}"
        for v in res["gather_bound_shrunk"].values()))
    write_figures(args.output, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
