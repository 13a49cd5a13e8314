"""bench/rays: time of the TM-25 ray export behind ``nearfield.sampling.model_rays`` — 1 M
equal-flux rays from max(L̂, 0) of a 9×7 projector-like exact model of 96² cells (and of
model files given with --model) — against a plain numpy pass of the same arithmetic in the
same process: the same proposal and rejection, but the measure drawn by ``Generator.choice``
(a CDF and a binary search per ray instead of the alias table), (u, v) by the library's
generic ``Basis.inverse_cdf`` (Newton to convergence on every piece mask instead of the
tabulated bracket) and f, g by two separate ``radiance_uvst`` passes (instead of one pass over
the packed coefficients). Both give the same clipped fraction within its standard error,
which is printed. Then the TM-25 file of those rays: write, read back, size; and the rays'
binned irradiance against ``model.irradiance`` at one plane.

    .venv/bin/python bench/bench_rays.py [--rays 1000000] [--model MODEL.exr ...] [-o bench/results/rays.json]
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_gl import synthetic_model  # noqa: E402
from figures import write_figures  # noqa: E402


def plain_rays(model, n_rays: int, seed: int = 0) -> dict:
    """The plain numpy pass: same a_n, proposal, bound and rejection as model_rays."""
    geo = model.geometry
    g, px = geo.grid, geo.pixels
    w = np.ones(model.n_channels)
    E = model.measurements()
    a = (np.abs(E) @ w).ravel()
    p = a / a.sum()
    a_model = replace(model, coefficients=a.reshape(E.shape[:4] + (1,)), kind="shift_invariant",
                      channels=("a",))
    e_model = replace(model, coefficients=E, kind="shift_invariant")
    rng = np.random.default_rng(seed)
    kept, n_cand, pos_sum, neg_sum = 0, 0, 0.0, 0.0
    out = []
    while kept < n_rays:
        m = max(1024, int(1.25 * (n_rays - kept) * max(1.0, n_cand / max(kept, 1))))
        idx = rng.choice(a.size, size=m, p=p)
        i, rest = np.divmod(idx, g.n_v * px.n_t * px.n_s)
        j, rest = np.divmod(rest, px.n_t * px.n_s)
        l, k = np.divmod(rest, px.n_s)
        U = rng.random((4, m))
        cu, cv = g.centre(i, j)
        u = cu + g.h_u * model.basis.inverse_cdf(U[0])
        v = cv + g.h_v * model.basis.inverse_cdf(U[1])
        s = px.origins[i, j, 0] + (k + U[2]) * px.pitch_s
        t = px.origins[i, j, 1] + (l + U[3]) * px.pitch_t
        f = e_model.radiance_uvst(u, v, s, t) @ w
        if model.kind == "shift_invariant":
            f = f * geo.geometric_term(u, v, s, t)
        gval = a_model.radiance_uvst(u, v, s, t)[:, 0]
        ratio = np.divide(f, gval, out=np.zeros_like(f), where=gval > 0)
        pos_sum += float(np.maximum(ratio, 0).sum())
        neg_sum += float(np.maximum(-ratio, 0).sum())
        n_cand += m
        take = np.flatnonzero(rng.random(m) < ratio)[: n_rays - kept]
        out.append(np.stack([u[take], v[take], s[take], t[take]], 1))
        kept += take.size
    return {"rays": np.concatenate(out), "clipped_fraction": neg_sum / (pos_sum + neg_sum),
            "n_candidates": n_cand}


def bench_model(name: str, model, n_rays: int) -> dict:
    from nearfield.sampling import model_rays, ray_accuracy
    from nearfield.tm25 import read_ray_file, write_tm25
    model_rays(model, 1000, seed=1)                    # first call: imports, caches
    t = time.perf_counter()
    rays, info = model_rays(model, n_rays, seed=0)
    t_ours = time.perf_counter() - t
    t = time.perf_counter()
    plain = plain_rays(model, n_rays, seed=0)
    t_plain = time.perf_counter() - t
    diff_sigma = abs(plain["clipped_fraction"] - info["clipped_fraction"]) / max(
        info["clipped_fraction_se"] * np.sqrt(2), 1e-300)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "rays.tm25ray"
        t = time.perf_counter()
        write_tm25(path, rays, date="2026-01-01T00:00:00+00:00")
        t_write = time.perf_counter() - t
        size = path.stat().st_size
        t = time.perf_counter()
        back = read_ray_file(path)
        t_read = time.perf_counter() - t
    z = model.geometry.z_s + 3 * model.geometry.d
    t = time.perf_counter()
    acc = ray_accuracy(model, back, [z], bins=24)["planes"][0]
    t_acc = time.perf_counter() - t
    g, p = model.geometry.grid, model.geometry.pixels
    print(f"{name}: {g.n_u}×{g.n_v} measures of {p.n_s}×{p.n_t} cells, {n_rays} rays")
    print(f"  model_rays          {t_ours:8.2f} s   ({n_rays / t_ours / 1e6:.2f} M rays/s, "
          f"acceptance {info['acceptance']:.3f}, clipped {info['clipped_fraction']:.4f} "
          f"± {info['clipped_fraction_se']:.4f})")
    print(f"  plain numpy pass    {t_plain:8.2f} s   ratio {t_plain / t_ours:.1f}×   "
          f"clipped {plain['clipped_fraction']:.4f} ({diff_sigma:.1f} σ apart)")
    print(f"  TM-25 write / read  {t_write:8.2f} s / {t_read:.2f} s, {size / 2**20:.1f} MiB")
    print(f"  binned vs model at z = {z:.3f} m: relative L2 {acc['rel_l2']:.4f} "
          f"(ray noise {acc['noise']:.4f}), {t_acc:.2f} s")
    return {"measures": [g.n_u, g.n_v], "cells": [p.n_s, p.n_t], "rays": n_rays,
            "model_rays_s": t_ours, "plain_numpy_s": t_plain, "ratio": t_plain / t_ours,
            "rays_per_s": n_rays / t_ours, "acceptance": info["acceptance"],
            "clipped_fraction": info["clipped_fraction"], "clipped_fraction_se": info["clipped_fraction_se"],
            "plain_clipped_fraction": plain["clipped_fraction"], "clipped_difference_sigma": diff_sigma,
            "write_s": t_write, "read_s": t_read, "file_bytes": size,
            "accuracy": {"z": z, "rel_l2": acc["rel_l2"], "noise": acc["noise"], "seconds": t_acc}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rays", type=int, default=1_000_000)
    ap.add_argument("--model", type=Path, action="append", default=[],
                    help="a model file to time as well (repeatable)")
    ap.add_argument("-o", "--output", type=Path, default=Path(__file__).parent / "results" / "rays.json")
    args = ap.parse_args(argv)
    from nearfield.modelfile import load_model
    rows = {"synthetic_9x7_96": bench_model("synthetic projector-like model",
                                            synthetic_model(9, 7, cells=96), args.rays)}
    for path in args.model:
        rows[path.name] = bench_model(str(path), load_model(path), args.rays)
    write_figures(args.output, {"models": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
