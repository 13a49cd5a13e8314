"""Accuracy of acquired models: simulate → process → evaluate against the
truth on every evaluation plane, for presets at two or more grid densities, exact and
shift-invariant models. Not a speed benchmark (it is not run by `make bench`); it writes
bench/results/accuracy_process.json and prints a table.

    .venv/bin/python bench/accuracy_process.py [--only NAME] [--keep DIR]
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from figures import write_figures  # noqa: E402

# (label, preset, overrides): medium sizes that run in minutes on two cores
CASES = [
    ("projector h=10mm 7x7", "slide_projector_A", ["grid.n_u=7", "grid.n_v=7", "sensor.n_s=96", "sensor.n_t=96",
                                                   "sensor.pitch=0.0055", "evaluation.cells=48"]),
    ("projector h=5mm 13x13", "slide_projector_A", ["grid.n_u=13", "grid.n_v=13", "grid.h=0.005", "sensor.n_s=96",
                                                    "sensor.n_t=96", "sensor.pitch=0.0055", "evaluation.cells=48"]),
    ("disk h=12mm 5x5", "lambertian_disk_A", ["grid.n_u=5", "grid.n_v=5", "grid.h=0.012", "sensor.n_s=64",
                                              "sensor.n_t=64", "sensor.pitch=0.004", "evaluation.cells=32"]),
    ("disk h=8mm 7x7", "lambertian_disk_A", ["grid.n_u=7", "grid.n_v=7", "grid.h=0.008", "sensor.n_s=64",
                                             "sensor.n_t=64", "sensor.pitch=0.004", "evaluation.cells=32"]),
    ("flashlight h=8mm 5x5", "flashlight_A", ["grid.n_u=5", "grid.n_v=5", "grid.h=0.008", "sensor.n_s=48",
                                              "sensor.n_t=48", "sensor.pitch=0.005", "simulation.spp=16",
                                              "evaluation.cells=24", "evaluation.planes=[0.05, 0.5]",
                                              "simulation.truth_noise=0.01"]),
    ("flashlight h=5mm 9x9", "flashlight_A", ["sensor.n_s=48", "sensor.n_t=48", "sensor.pitch=0.005",
                                              "simulation.spp=16", "evaluation.cells=24",
                                              "evaluation.planes=[0.05, 0.5]", "simulation.truth_noise=0.01"]),
    ("LED cluster B h=8mm 5x5", "led_cluster_B", ["grid.n_u=5", "grid.n_v=5", "grid.h=0.008", "screen.n_s=64",
                                                  "screen.n_t=64", "screen.pitch=0.00625", "camera.width=320",
                                                  "camera.height=240", "evaluation.cells=32"]),
    ("LED cluster B h=4mm 11x11", "led_cluster_B", ["grid.n_u=11", "grid.n_v=11", "grid.h=0.004", "screen.n_s=64",
                                                  "screen.n_t=64", "screen.pitch=0.00625", "camera.width=320",
                                                  "camera.height=240", "evaluation.cells=32"]),
]


def run_case(label, preset, overrides, folder: Path) -> dict:
    from nearfield.acquire.config import load_config
    from nearfield.acquire.simulate import simulate
    from nearfield.process.evaluate import evaluate_plane
    from nearfield.process.pipeline import process_dataset

    cfg = load_config(ROOT / "configs" / f"{preset}.toml", overrides)
    t0 = time.perf_counter()
    simulate(cfg, folder)
    t_sim = time.perf_counter() - t0
    res = process_dataset(folder)
    out = {"label": label, "preset": preset, "overrides": overrides, "simulate_s": t_sim,
           "process_s": res.seconds, "border_energy_fraction": res.report["border_energy_fraction"],
           "planes": []}
    si = res.model.to_shift_invariant()
    for z in cfg.evaluation.planes:
        t1 = time.perf_counter()
        ev = evaluate_plane(res.model, z, truth=folder)
        ev_si = evaluate_plane(si, z, truth=folder)
        out["planes"].append({"z": z, "rel_l2_exact": ev.rel_l2, "rel_l2_shift_invariant": ev_si.rel_l2,
                              "truth_noise": ev.truth_noise, "evaluate_s": time.perf_counter() - t1})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default=None, help="run the cases whose label contains this text")
    ap.add_argument("--keep", default=None, help="keep the datasets under this folder")
    ap.add_argument("-o", "--output", default=str(ROOT / "bench" / "results" / "accuracy_process.json"))
    args = ap.parse_args(argv)
    import nearfield  # noqa: F401
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(args.keep) if args.keep else Path(tmp)
        for n, (label, preset, over) in enumerate(CASES):
            if args.only and args.only not in label:
                continue
            r = run_case(label, preset, over, base / f"case{n}")
            rows.append(r)
            planes = "  ".join(f"z={p['z']:g}: {p['rel_l2_exact']:.2%} / {p['rel_l2_shift_invariant']:.2%}"
                               for p in r["planes"])
            print(f"{label:24s} exact / shift-invariant  {planes}   (border {r['border_energy_fraction']:.1%}, "
                  f"sim {r['simulate_s']:.0f} s)", flush=True)
    write_figures(args.output, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
