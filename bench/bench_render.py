"""bench/render: the room scene lit by the slide-projector model against the same
room lit by the true source (relative L2 at equal spp, and the time each takes), and NEE
(`path`) against `ptracer` noise at equal time. Model: the projector at the demo size
(7×7, 96² px), simulated and processed first. 160×120 pixels.

    .venv/bin/python bench/bench_render.py [-o bench/results/render.json]
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from figures import write_figures  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _noise(a, b):
    m = 0.5 * (a + b)
    return float(np.linalg.norm((a - b) / np.sqrt(2)) / np.linalg.norm(m))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default=str(ROOT / "bench" / "results" / "render.json"))
    args = ap.parse_args(argv)
    import nearfield  # noqa: F401
    from nearfield.acquire.config import load_config
    from nearfield.acquire.simulate import simulate
    from nearfield.app.demo import DEMO_SIZE
    from nearfield.process.pipeline import process_dataset
    from nearfield.app.truth_render import render_truth
    from nearfield.render.mitsuba_render import compare, render_model
    from nearfield.render.scene import load_scene

    tmp = tempfile.TemporaryDirectory()
    ds = Path(tmp.name) / "sp"
    simulate(load_config(ROOT / "configs" / "slide_projector_A.toml", DEMO_SIZE), ds)
    model = process_dataset(ds).model
    scene = load_scene(ROOT / "configs" / "scenes" / "room.toml").with_camera(width=160, height=120)
    render_model(model, scene, spp=4, seed=0)           # compile outside the timings
    render_truth(ds, scene, spp=4, seed=0)
    out = {"scene": "configs/scenes/room.toml at 160×120", "model": "slide_projector_A demo size"}
    rows = []
    for spp in (64, 256):
        t0 = time.perf_counter()
        img = render_model(model, scene, spp=spp, seed=1)
        t_model = time.perf_counter() - t0
        t0 = time.perf_counter()
        ref = render_truth(ds, scene, spp=spp, seed=2)
        t_truth = time.perf_counter() - t0
        ref2 = render_truth(ds, scene, spp=spp, seed=3)
        rel, _ = compare(img, ref)
        rows.append({"spp": spp, "rel_l2_model_vs_truth": rel, "truth_noise": _noise(ref, ref2),
                     "seconds_model": t_model, "seconds_truth": t_truth})
        print(f"spp {spp}: model vs truth {rel:.2%} (truth render noise {rows[-1]['truth_noise']:.2%}); "
              f"model {t_model:.1f} s, truth {t_truth:.1f} s", flush=True)
    out["model_vs_truth"] = rows
    eq = {}
    for integ, spp in (("path", 64), ("ptracer", 64)):
        render_model(model, scene, integrator=integ, spp=4, seed=0)
        t0 = time.perf_counter()
        a = render_model(model, scene, integrator=integ, spp=spp, seed=5)
        dt = time.perf_counter() - t0
        b = render_model(model, scene, integrator=integ, spp=spp, seed=6)
        n = _noise(a, b)
        eq[integ] = {"spp": spp, "seconds": dt, "noise": n,
                     "noise_at_1s": n * np.sqrt(dt)}    # noise ∝ 1/√time
        print(f"{integ}: {spp} spp in {dt:.1f} s, relative noise {n:.2%} → {n * np.sqrt(dt):.2%} at 1 s", flush=True)
    out["equal_time"] = eq
    out["ptracer_over_path_noise_at_equal_time"] = eq["ptracer"]["noise_at_1s"] / eq["path"]["noise_at_1s"]
    print(f"noise at equal time, ptracer / path: {out['ptracer_over_path_noise_at_equal_time']:.2f}")
    write_figures(args.output, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
