"""bench/export: time of the far field behind ``nearfield export`` (a 73 × 73 type-C grid,
γ 0…180° by 2.5°, C 0…360° by 5°) for a 9×7 projector-like exact model of 96² cells per
measure (and for model files given with --model): LightFieldModel.far_field, which sums
only the band of cells each direction's displaced basis support overlaps and only the
forward directions, against the dense path in the same process — every direction, every
cell of every measure, as one BLAS matrix product per measure (model._contract_cells) —
with the largest relative difference of the two results; then the whole IES text.

    .venv/bin/python bench/bench_export.py [--model MODEL.exr ...] [-o bench/results/export.json]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_gl import synthetic_model  # noqa: E402
from figures import best_time, write_figures  # noqa: E402


def dense_far_field(model, directions) -> np.ndarray:
    """I(ω) [W/sr] of ``model`` by the dense path: for every measure, the cell integrals of
    every direction over all n_s, n_t cells and one BLAS contraction over the whole sensor;
    every direction evaluated, the backward ones zeroed at the end."""
    import nearfield.model as model_module
    w = np.asarray(directions, np.float64).reshape(-1, 3)
    w = w / np.linalg.norm(w, axis=1, keepdims=True)
    geo = model.geometry
    g, px = geo.grid, geo.pixels
    fwd = w[:, 2] > 1e-12
    wz = np.where(fwd, w[:, 2], 1.0)
    du, dv = geo.d * w[:, 0] / wz, geo.d * w[:, 1] / wz
    I = np.zeros((w.shape[0], model.n_channels))
    for i in range(g.n_u):
        for j in range(g.n_v):
            cu, cv = g.centre(i, j)
            es, et = px.edges_s(i, j), px.edges_t(i, j)
            Pu, _ = model._cell_weights(es[None, :-1] - du[:, None], es[None, 1:] - du[:, None], cu, g.h_u)
            Pv, _ = model._cell_weights(et[None, :-1] - dv[:, None], et[None, 1:] - dv[:, None], cv, g.h_v)
            I += model_module._contract_cells(Pu, Pv, model.coefficients[i, j])
    fac = np.where(fwd, geo.d ** 2 / wz ** 3 if model.kind == "exact" else wz, 0.0)
    return (I * fac[:, None]).reshape(np.shape(directions)[:-1] + (model.n_channels,))


def bench_model(name: str, m, dirs) -> dict:
    from nearfield.photometry import candela_grid, ies_text
    m.far_field(dirs[:1])                                   # first call: imports, caches
    t_new, a = best_time(lambda: m.far_field(dirs))
    t_old, b = best_time(lambda: dense_far_field(m, dirs), repeat=1)
    t_ies, _ = best_time(lambda: ies_text(candela_grid(m)))
    diff = float(np.abs(a - b).max() / np.abs(b).max())
    g, p = m.geometry.grid, m.geometry.pixels
    print(f"{name}: {g.n_u}×{g.n_v} measures of {p.n_s}×{p.n_t} cells, "
          f"{dirs.shape[0]}×{dirs.shape[1]} directions")
    print(f"  banded far field   {t_new:8.3f} s")
    print(f"  dense BLAS path    {t_old:8.3f} s   ratio {t_old / t_new:.1f}×   "
          f"max relative difference {diff:.1e}")
    print(f"  whole IES text     {t_ies:8.3f} s")
    return {"measures": [g.n_u, g.n_v], "cells": [p.n_s, p.n_t], "far_field_s": t_new,
            "dense_baseline_s": t_old, "ratio": t_old / t_new, "max_relative_difference": diff,
            "ies_text_s": t_ies}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, action="append", default=[],
                    help="a model file to time as well (repeatable)")
    ap.add_argument("-o", "--output", type=Path, default=Path(__file__).parent / "results" / "export.json")
    args = ap.parse_args(argv)
    from nearfield.modelfile import load_model
    from nearfield.photometry import angle_steps, type_c_directions
    gamma, c = angle_steps()
    dirs = type_c_directions(gamma, c)
    rows = {"synthetic_9x7_96": bench_model("synthetic projector-like model", synthetic_model(9, 7, cells=96), dirs)}
    for path in args.model:
        rows[path.name] = bench_model(str(path), load_model(path), dirs)
    write_figures(args.output, {"directions": int(dirs.shape[0] * dirs.shape[1]), "models": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
