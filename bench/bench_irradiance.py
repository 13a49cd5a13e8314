"""bench/irradiance: time of ``LightFieldModel.irradiance`` (the closed form behind
``evaluate``, the export accuracy report, ``info`` and the study), which sums per point and
measure only the band of cells whose preimage on S meets the basis support, against the
dense path in the same process (``_irradiance_dense``: every cell of every measure for every
point), with the largest difference of the two results relative to the largest |E|; and
the banded path on all CPUs (``threads``, the measures summed in parallel) against one
thread, which must give the same bits.

Cases, 4000 points each (``--points``) on a 0.6 m square: a plane facing S at z = 1 m; the
same for the shift-invariant model; tilted normals (60° off −z, random azimuth: supports
partly behind the surface, the 16² sub-block horizon split); points 1e-3·d above S (bands
spanning most of the sensor). A 7×7 projector-like model of 48² cells (``--model`` for
model files, e.g. the processed slide_projector_A) and a 3×2 model of 4×3 cells (tiny: the
dense sum by design; the ratio must stay ≈ 1).

    .venv/bin/python bench/bench_irradiance.py [--model MODEL.exr ...] [--points 4000] [-o bench/results/irradiance.json]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_gl import synthetic_model  # noqa: E402
from figures import best_time, write_figures  # noqa: E402

from nearfield.model import default_threads  # noqa: E402


def cases(model, n_points: int, seed: int = 0):
    """(name, model, points, normals) of the four cases above."""
    geo = model.geometry
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-0.3, 0.3, (n_points, 2))
    plane = np.column_stack([xy, np.full(n_points, geo.z_s + 0.98)])
    down = np.array([0.0, 0.0, -1.0])
    phi = rng.uniform(0.0, 2 * np.pi, n_points)
    tilt = np.radians(60.0)
    tilted = np.column_stack([np.sin(tilt) * np.cos(phi), np.sin(tilt) * np.sin(phi), np.full(n_points, -np.cos(tilt))])
    near = np.column_stack([0.02 * xy, np.full(n_points, geo.z_s + 1e-3 * geo.d)])
    return [("plane facing S", model, plane, down),
            ("shift-invariant", model.to_shift_invariant(), plane, down),
            ("tilted normals 60°", model, plane, tilted),
            ("points 1e-3·d above S", model, near, down)]


def bench_model(name: str, model, n_points: int, repeat_dense: int = 1) -> dict:
    g, p = model.geometry.grid, model.geometry.pixels
    print(f"{name}: {g.n_u}×{g.n_v} measures of {p.n_s}×{p.n_t} cells, {n_points} points")
    model.irradiance(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0]))   # first call: imports, caches
    rows = {}
    threads = default_threads()
    for case, m, x, n in cases(model, n_points):
        t_one, a = best_time(lambda: m.irradiance(x, n, threads=1), repeat=3)
        t_new, c = best_time(lambda: m.irradiance(x, n, threads=threads), repeat=3)
        t_old, b = best_time(lambda: m._irradiance_dense(x, n), repeat=repeat_dense)
        diff = float(np.abs(a - b).max() / max(float(np.abs(b).max()), 1e-300))
        same = bool(np.array_equal(a, c))
        print(f"  {case:24s} banded {t_one:7.3f} s   dense {t_old:7.3f} s   ratio {t_old / t_one:5.1f}×   "
              f"max relative difference {diff:.1e}\n  {'':24s} {threads} threads {t_new:7.3f} s   "
              f"ratio {t_one / t_new:4.2f}× against 1 thread, same bits: {same}")
        rows[case] = {"banded_s": t_one, "dense_baseline_s": t_old, "ratio": t_old / t_one,
                      "max_relative_difference": diff, "threads": threads, "threaded_s": t_new,
                      "threads_ratio": t_one / t_new, "threads_same_bits": same}
    return {"measures": [g.n_u, g.n_v], "cells": [p.n_s, p.n_t], "points": n_points, "cases": rows}


def tiny_model():
    """3×2 measures of 4×3 cells (the size of the test suite's models)."""
    from nearfield.geometry import Grid, PixelMapping, TwoPlaneGeometry
    from nearfield.model import LightFieldModel
    g = Grid.centred(3, 2, 0.01)
    px = PixelMapping.moving(g, 4, 3, 0.0061, 0.0057)
    c = np.random.default_rng(1).normal(size=(3, 2, 3, 4, 3)) + 0.3
    return LightFieldModel(TwoPlaneGeometry(0.0, 0.04, g, px), "bell", c, "exact")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, action="append", default=[],
                    help="a model file to time as well (repeatable)")
    ap.add_argument("--points", type=int, default=4000)
    ap.add_argument("-o", "--output", type=Path, default=Path(__file__).parent / "results" / "irradiance.json")
    args = ap.parse_args(argv)
    from nearfield.modelfile import load_model
    rows = {"synthetic_7x7_48": bench_model("synthetic projector-like model", synthetic_model(7, 7, cells=48),
                                            args.points)}
    for path in args.model:
        rows[path.name] = bench_model(str(path), load_model(path), args.points)
    rows["tiny_3x2_4x3"] = bench_model("tiny model", tiny_model(), 300, repeat_dense=3)
    write_figures(args.output, {"models": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
