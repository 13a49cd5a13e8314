"""bench/export: time of the far field behind ``nearfield export`` (a 73 × 73 type-C grid,
γ 0…180° by 2.5°, C 0…360° by 5°) for a 9×7 projector-like exact model of 96² cells per
measure: the BLAS contraction of LightFieldModel.far_field against the direct four-index
einsum of the same sums, in the same process (and the IES/LDT writing after it).

    .venv/bin/python bench/bench_export.py [-o bench/results/export.json]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_gl import synthetic_model  # noqa: E402
from figures import write_figures  # noqa: E402


def _timed(fn, repeat: int = 3):
    best, out = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path, default=Path(__file__).parent / "results" / "export.json")
    args = ap.parse_args(argv)
    import nearfield.model as model_module
    from nearfield.photometry import angle_steps, candela_grid, ies_text, type_c_directions
    m = synthetic_model(9, 7, cells=96)
    gamma, c = angle_steps()
    dirs = type_c_directions(gamma, c)
    t_new, a = _timed(lambda: m.far_field(dirs))
    blas = model_module._contract_cells
    model_module._contract_cells = lambda Pu, Pv, cc: np.einsum("pk,pl,lkc->pc", Pu, Pv, np.asarray(cc, np.float64))
    try:
        t_old, b = _timed(lambda: m.far_field(dirs), repeat=1)
    finally:
        model_module._contract_cells = blas
    t_ies, _ = _timed(lambda: ies_text(candela_grid(m)))
    diff = float(np.abs(a - b).max() / np.abs(b).max())
    print(f"far field, {dirs.shape[0]}×{dirs.shape[1]} directions, 9×7 measures of 96² cells")
    print(f"  BLAS contraction   {t_new:8.3f} s")
    print(f"  four-index einsum  {t_old:8.3f} s   ratio {t_old / t_new:.1f}×   max relative difference {diff:.1e}")
    print(f"  whole IES text     {t_ies:8.3f} s")
    write_figures(args.output, {"directions": int(dirs.shape[0] * dirs.shape[1]), "measures": [9, 7], "cells": 96,
                                "far_field_s": t_new, "einsum_baseline_s": t_old, "ratio": t_old / t_new,
                                "max_relative_difference": diff, "ies_text_s": t_ies})
    return 0


if __name__ == "__main__":
    sys.exit(main())
